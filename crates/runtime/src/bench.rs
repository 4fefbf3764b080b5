//! The runtime's `bench` keys: the pipeline latency at 1 kHz in process
//! (frame produced → stage command issued), and the round trip of one
//! request to `stage-server` over loopback.

use super::server::{ServerConfig, ServerHandle};
use super::stage::{LinkTimeouts, Stage, TcpStage};
use super::{RunReport, Runtime, RuntimeConfig, Source, StageLink, spawn_counting_display};
use smfcouple_core::acquire::AcquireConfig;
use smfcouple_core::closed_loop::{ClosedLoop, Script};
use smfcouple_core::frame::Frame;
use smfcouple_core::sim::scene::Scene;
use smfcouple_core::sim::simulator::Simulator;
use std::collections::HashMap;
use std::time::{Duration, Instant};

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

fn percentile(mut v: Vec<f64>, q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    v[i.min(v.len() - 1)]
}

/// Latency figures of one run, ms.
#[derive(Clone, Debug, PartialEq)]
pub struct Latency {
    pub p50: f64,
    pub p99: f64,
    /// Latency minus the core's own time on that frame: what the runtime
    /// (channels, scheduling, queueing) adds.
    pub overhead_p50: f64,
    pub overhead_p99: f64,
    /// The core's time per frame (`Acquisition::frame`).
    pub core_p50: f64,
    pub core_p99: f64,
    pub commands: usize,
    pub late_frames: u64,
    pub frames_dropped: u64,
}

fn latency_of(rep: &RunReport, warmup: u64) -> Latency {
    let core: HashMap<u64, f64> = rep.core_ms.iter().copied().collect();
    let lat: Vec<(u64, f64)> = rep
        .latencies_ms
        .iter()
        .copied()
        .filter(|(k, _)| *k >= warmup)
        .collect();
    let ms: Vec<f64> = lat.iter().map(|(_, m)| *m).collect();
    let over: Vec<f64> = lat
        .iter()
        .map(|(k, m)| m - core.get(k).copied().unwrap_or(0.0))
        .collect();
    let core_ms: Vec<f64> = rep
        .core_ms
        .iter()
        .filter(|(k, _)| *k >= warmup)
        .map(|(_, m)| *m)
        .collect();
    Latency {
        p50: percentile(ms.clone(), 0.5),
        p99: percentile(ms, 0.99),
        overhead_p50: percentile(over.clone(), 0.5),
        overhead_p99: percentile(over, 0.99),
        core_p50: percentile(core_ms.clone(), 0.5),
        core_p99: percentile(core_ms, 0.99),
        commands: lat.len(),
        late_frames: rep.late_frames,
        frames_dropped: rep.frames_dropped(),
    }
}

async fn run_paced(source: Source, frames: usize) -> anyhow::Result<RunReport> {
    let cfg = RuntimeConfig {
        frames,
        paced_hz: Some(1000.0),
        lockstep: false,
        keep_rows: false,
        script: Script::default(),
        stage: StageLink::InProcess,
        ..RuntimeConfig::default()
    };
    let run = Runtime::start(source, cfg).await?;
    let shown = spawn_counting_display(&run);
    let rep = run.finish().await?;
    shown.abort();
    Ok(rep)
}

/// The simulator itself paced at 1 kHz with 1 ms frames, in-process stage,
/// `frames` frames, the first `warmup` not counted.
pub fn pipeline_latency_sim(frames: usize, warmup: u64) -> anyhow::Result<Latency> {
    let mut scene = Scene::preset("single").ok_or_else(|| anyhow::anyhow!("no single preset"))?;
    // A 1 kHz camera: 1 ms frames.
    scene.frame_period = 1e-3;
    let sim = Simulator::new(scene, 3)?;
    let rep = runtime()?.block_on(run_paced(Source::Simulator(Box::new(sim)), frames))?;
    Ok(latency_of(&rep, warmup))
}

/// Pre-rendered frames cycled at 1 kHz (the source costs a copy, not a
/// simulation): a closed-loop recording of the default scene (200 frames,
/// star fields dropped) played once, then its holding part (frames
/// 100–199) over and over. The stage is an in-process `StageModel`.
pub fn pipeline_latency_cycled(frames: usize, warmup: u64) -> anyhow::Result<Latency> {
    let scene = Scene::preset("single").ok_or_else(|| anyhow::anyhow!("no single preset"))?;
    let period = scene.frame_period;
    let mut cl = ClosedLoop::new(scene, 3, AcquireConfig::default(), Script::default())?;
    let recording: Vec<Frame> = (0..200)
        .map(|_| {
            let (mut f, _) = cl.step();
            f.fields.clear();
            f
        })
        .collect();
    let source = Source::Cycle {
        frames: recording,
        repeat_from: 100,
        period,
    };
    let rep = runtime()?.block_on(run_paced(source, frames))?;
    Ok(latency_of(&rep, warmup))
}

/// `pipeline_latency_p99_ms` of `bench`: pre-rendered frames cycled at
/// 1 kHz through the whole runtime (3000 frames, the first 500 left out).
pub fn pipeline_latency_p99_ms() -> anyhow::Result<f64> {
    Ok(pipeline_latency_cycled(3000, 500)?.p99)
}

/// Round trip of `position` requests to a stage server over loopback TCP,
/// ms: (median, p99) over `n` requests after a warm-up.
pub fn stage_roundtrip(n: usize) -> anyhow::Result<(f64, f64)> {
    runtime()?.block_on(async {
        let server = ServerHandle::bind("127.0.0.1:0", ServerConfig::default()).await?;
        let mut st = TcpStage::new(
            &server.addr().to_string(),
            LinkTimeouts {
                request: Duration::from_secs(1),
                ..LinkTimeouts::default()
            },
        )?;
        st.connect().await?;
        for _ in 0..100 {
            st.position(0.0).await?;
        }
        let mut t = Vec::with_capacity(n);
        for _ in 0..n {
            let t0 = Instant::now();
            st.position(0.0).await?;
            t.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        drop(st);
        server.kill().await;
        Ok((percentile(t.clone(), 0.5), percentile(t, 0.99)))
    })
}

/// `stage_roundtrip_ms` of `bench`: median over 2000 requests.
pub fn stage_roundtrip_ms() -> anyhow::Result<f64> {
    Ok(stage_roundtrip(2000)?.0)
}

/// Resident memory of this process, MB (Linux `/proc/self/statm`; NaN
/// where it cannot be read).
pub fn rss_mb() -> f64 {
    let page = 4096.0;
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1)?.parse::<f64>().ok())
        .map_or(f64::NAN, |pages| pages * page / 1e6)
}

/// `soak_rss_growth_mb`: the default scene through the runtime, unpaced
/// in lock-step (the headless run's own set-up: telemetry summarized row
/// by row, no rows or timings kept), resident memory at frame `at` and at
/// frame `frames`; returns the growth between them, MB. A run that holds
/// its memory grows by next to nothing once warm.
pub fn soak_rss_growth(at: u64, frames: usize) -> anyhow::Result<(f64, f64, f64)> {
    let scene = Scene::preset("single").ok_or_else(|| anyhow::anyhow!("no single preset"))?;
    let sim = Simulator::new(scene, 5)?;
    let cfg = RuntimeConfig {
        frames,
        keep_rows: false,
        keep_timings: false,
        ..RuntimeConfig::default()
    };
    let (early, late) = runtime()?.block_on(async move {
        let run = Runtime::start(Source::Simulator(Box::new(sim)), cfg).await?;
        let shown = spawn_counting_display(&run);
        let counters = run.counters.clone();
        // Sample when the core passes `at` and just before the last frame
        // (the run still under way, nothing torn down), without slowing it.
        let last = (frames as u64).saturating_sub(10).max(at);
        let sampler = tokio::spawn(async move {
            let mut early = None;
            loop {
                let k = super::Counters::get(&counters.processed);
                if early.is_none() && k >= at {
                    early = Some(rss_mb());
                }
                if k >= last {
                    return (early.unwrap_or(f64::NAN), rss_mb());
                }
                tokio::time::sleep(Duration::from_millis(2)).await;
            }
        });
        let rep = run.finish().await?;
        shown.abort();
        let (early, late) = sampler.await.unwrap_or((f64::NAN, f64::NAN));
        anyhow::ensure!(rep.processed == frames as u64, "the soak run lost frames");
        Ok::<_, anyhow::Error>((early, late))
    })?;
    Ok((late - early, early, late))
}
