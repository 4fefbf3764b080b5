//! The interface on the runtime's tasks: the live simulator (its stage in
//! process or a `stage-server` over TCP) behind the same [`Link`] the
//! interface reads, so `run` has the runtime's guarantees: every frame
//! reaches the core and the telemetry (and the recording), the display may
//! skip, a lost stage link puts the core in a safe state that the panel
//! shows as an alarm, and the loop resumes when the link is back.
//!
//! Two threads join the runtime to the [`Link`]: the forwarder passes each
//! [`Observed`] frame on as an [`Update`] with the runtime's counters, the
//! controller passes the interface's [`Control`]s on (commands to the core,
//! pause and quit to the source).

use crate::driver::{Control, Link, QUEUE, Stats, Update};
use smfcouple_core::sim::simulator::Simulator;
use smfcouple_runtime::{
    Counters, Observed, RunReport, Runtime, RuntimeConfig, RuntimeError, Source, SourceControl,
};
use std::sync::Arc;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A running runtime with the interface's ends of its [`Link`].
pub struct Live {
    pub link: Link,
    tokio: tokio::runtime::Runtime,
    run: Option<Runtime>,
    threads: Vec<JoinHandle<()>>,
}

impl Live {
    /// Start the runtime on `sim` with `cfg` (its `observe` queue is set
    /// here) on a tokio runtime of its own.
    pub fn start(sim: Simulator, cfg: RuntimeConfig) -> Result<Live, RuntimeError> {
        Self::start_source(Source::Simulator(Box::new(sim)), cfg)
    }

    /// [`Live::start`] over any source (an INDI camera).
    pub fn start_source(source: Source, mut cfg: RuntimeConfig) -> Result<Live, RuntimeError> {
        let tokio = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(|e| RuntimeError::Task("tokio", e.to_string()))?;
        cfg.observe = Some(QUEUE);
        let mut run = tokio.block_on(Runtime::start(source, cfg))?;
        let observed = run
            .observed
            .take()
            .ok_or_else(|| RuntimeError::Task("interface", "no frames to observe".into()))?;
        let (utx, urx) = mpsc::sync_channel(1);
        let (ctx, crx) = mpsc::channel();
        let counters = run.counters.clone();
        let forwarder = std::thread::spawn(move || forward(observed, utx, counters));
        let commands = run.commands.clone();
        let control = run.control.clone();
        let controller = std::thread::spawn(move || {
            for c in crx {
                match c {
                    Control::Command(c) => {
                        if commands.send(c).is_err() {
                            break;
                        }
                    }
                    Control::Pause(p) => control.pause(p),
                    Control::Quit => break,
                    Control::End(why) => {
                        control.stop_because(&why);
                        break;
                    }
                    Control::Replay(_) => {}
                }
            }
            // Quit, or the interface is gone: end the run.
            control.stop();
        });
        Ok(Live {
            link: Link {
                updates: urx,
                control: ctx,
            },
            tokio,
            run: Some(run),
            threads: vec![forwarder, controller],
        })
    }

    /// The run's pause and stop switches.
    pub fn control(&self) -> Option<Arc<SourceControl>> {
        self.run.as_ref().map(|r| r.control.clone())
    }

    /// The run's frame counters.
    pub fn counters(&self) -> Option<Arc<Counters>> {
        self.run.as_ref().map(|r| r.counters.clone())
    }

    /// End the run (the stage is stopped) and wait for everything to
    /// drain: the telemetry and the recording are complete after this.
    /// `reason`: why the run was ended from outside (the operator lost, a
    /// signal), the last entry of its event log.
    pub fn finish(mut self, reason: Option<&str>) -> Result<RunReport, RuntimeError> {
        let Some(run) = self.run.take() else {
            return Err(RuntimeError::Task("interface", "finished twice".into()));
        };
        match reason {
            Some(why) => run.control.stop_because(why),
            None => run.control.stop(),
        }
        let Live {
            link,
            tokio,
            threads,
            ..
        } = self;
        drop(link);
        let rep = tokio.block_on(run.finish());
        for t in threads {
            let _ = t.join();
        }
        rep
    }
}

/// Pass every observed frame on, with the counters, until either side
/// hangs up.
fn forward(observed: Receiver<Observed>, tx: SyncSender<Update>, c: Arc<Counters>) {
    let mut window = (Instant::now(), 0u64);
    let mut fps = 0.0;
    loop {
        let o = match observed.recv_timeout(Duration::from_millis(100)) {
            Ok(o) => o,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => return,
        };
        let processed = Counters::get(&c.processed);
        let el = window.0.elapsed();
        if el >= Duration::from_secs(1) {
            fps = (processed - window.1) as f64 / el.as_secs_f64();
            window = (Instant::now(), processed);
        }
        let stats = Stats {
            produced: Counters::get(&c.produced),
            processed,
            display_dropped: Counters::get(&c.display_dropped),
            fps,
        };
        let u = Update {
            frame: o.frame,
            snapshot: o.snapshot,
            telemetry: o.row,
            messages: o.messages,
            stats,
            replay: None,
            made: Some(o.at),
            backfill: Vec::new(),
        };
        if tx.send(u).is_err() {
            return;
        }
    }
}
