//! The terminal shell around the interface: raw mode, the alternate
//! screen and mouse capture on entry, and the terminal restored on every
//! way out (normal return, error, panic through a panic hook, and
//! SIGTERM, SIGHUP — the SSH session dropped — or SIGINT from outside,
//! which end the run as `q` does: the stage is stopped). The
//! event loop reads keys, clicks, pointer motion and resizes, takes the
//! driver's updates (all of them, for the charts) and draws only when
//! something changed, new camera frames at most [`MAX_FPS`] times a
//! second, each draw inside a synchronized update.
//!
//! Losing the terminal is losing the operator. crossterm 0.29
//! never returns from `event::poll` once its tty is gone (a dead tty stays
//! readable while `read` gives 0 or EIO, and its read loop retries), so
//! the terminal is read on a thread of its own and the event loop never
//! waits on crossterm: it waits on that thread's channel, at most 10 ms at
//! a time, and between waits it checks the stop signals and polls the
//! terminal for a hang-up itself. A hang-up, an input error or a failed
//! draw ends the run as [`Ended::TerminalLost`]: the caller stops the stage
//! and exits non-zero.
//!
//! Output never blocks the loop either: a terminal that stops reading (a
//! frozen SSH client, XOFF) would otherwise stall a write for ever, and
//! with it the checks above. Each frame is rendered into a buffer and
//! handed to a writer thread; while that thread is still writing the
//! previous frame no new one is drawn (the display skips, as it may), and
//! the way out waits for it at most [`EXIT_WRITE_WAIT`].

use crate::app::{App, Request};
use crate::bandwidth::draw_synchronized;
use crate::driver::{Control, Link};
use crate::layout;
use crossterm::event::{self, DisableMouseCapture, EnableMouseCapture, Event, KeyEventKind};
use crossterm::execute;
use crossterm::terminal::{
    EnterAlternateScreen, LeaveAlternateScreen, disable_raw_mode, enable_raw_mode,
};
use ratatui::Terminal;
use ratatui::backend::CrosstermBackend;
use std::io;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::TryRecvError;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

/// The most image redraws per second.
pub const MAX_FPS: f64 = 30.0;

/// How long the way out waits for the terminal to take its last bytes
/// (restoring it, the final message) before it gives up on it.
pub const EXIT_WRITE_WAIT: Duration = Duration::from_millis(300);

/// Terminal output through a writer thread (see the module notes): bytes
/// are gathered by `write` and handed over whole by [`TermOut::commit`].
/// A cheap handle: the terminal's backend writes through one clone, the
/// event loop commits through another.
#[derive(Clone)]
pub struct TermOut {
    shared: Arc<OutShared>,
}

struct OutShared {
    buf: std::sync::Mutex<Vec<u8>>,
    tx: mpsc::SyncSender<Vec<u8>>,
    /// Bytes handed over and not yet written.
    busy: AtomicBool,
    /// The first write error (the terminal is gone).
    failed: std::sync::Mutex<Option<String>>,
}

fn unpoisoned<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl TermOut {
    fn start() -> io::Result<TermOut> {
        let (tx, rx) = mpsc::sync_channel::<Vec<u8>>(1);
        let shared = Arc::new(OutShared {
            buf: std::sync::Mutex::new(Vec::with_capacity(1 << 16)),
            tx,
            busy: AtomicBool::new(false),
            failed: std::sync::Mutex::new(None),
        });
        let st = shared.clone();
        std::thread::Builder::new()
            .name("terminal-output".into())
            .spawn(move || {
                use std::io::Write;
                for bytes in rx {
                    let mut out = io::stdout().lock();
                    let r = out.write_all(&bytes).and_then(|_| out.flush());
                    drop(out);
                    if let Err(e) = r {
                        *unpoisoned(&st.failed) = Some(e.to_string());
                        st.busy.store(false, Ordering::SeqCst);
                        return;
                    }
                    st.busy.store(false, Ordering::SeqCst);
                }
            })?;
        Ok(TermOut { shared })
    }

    /// The writer is still writing what it was given last.
    pub fn busy(&self) -> bool {
        self.shared.busy.load(Ordering::SeqCst)
    }

    /// The terminal refused a write (with the error's words).
    pub fn failed(&self) -> Option<String> {
        unpoisoned(&self.shared.failed).clone()
    }

    /// Hand what was gathered to the writer. Never waits: callers check
    /// [`TermOut::busy`] before drawing, so the hand-over slot is free;
    /// if it is not, the bytes stay gathered for the next commit.
    pub fn commit(&self) {
        if self.busy() {
            return;
        }
        let mut buf = unpoisoned(&self.shared.buf);
        if buf.is_empty() {
            return;
        }
        self.shared.busy.store(true, Ordering::SeqCst);
        let bytes = std::mem::replace(&mut *buf, Vec::with_capacity(1 << 16));
        if let Err(e) = self.shared.tx.try_send(bytes) {
            self.shared.busy.store(false, Ordering::SeqCst);
            match e {
                mpsc::TrySendError::Full(b) | mpsc::TrySendError::Disconnected(b) => *buf = b,
            }
        }
    }

    /// Commit and wait until the writer is done, at most `limit`; whether
    /// everything was written.
    pub fn drain(&self, limit: Duration) -> bool {
        let t0 = Instant::now();
        loop {
            if !self.busy() {
                self.commit();
                if !self.busy() {
                    return unpoisoned(&self.shared.buf).is_empty() && self.failed().is_none();
                }
            }
            if t0.elapsed() >= limit || self.failed().is_some() {
                return false;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

impl io::Write for TermOut {
    fn write(&mut self, b: &[u8]) -> io::Result<usize> {
        unpoisoned(&self.shared.buf).extend_from_slice(b);
        Ok(b.len())
    }
    /// Gathering only: [`TermOut::commit`] hands the frame over whole.
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// Set by the panic hook: a thread panicked and the terminal was restored,
/// so the event loop must not draw again.
static PANICKED: AtomicBool = AtomicBool::new(false);

/// The signals that end the interface cleanly, with their names.
const STOP_SIGNALS: [(i32, &str); 3] = [
    (signal_hook::consts::SIGTERM, "SIGTERM"),
    (signal_hook::consts::SIGHUP, "SIGHUP"),
    (signal_hook::consts::SIGINT, "SIGINT"),
];

/// Flags raised by [`STOP_SIGNALS`] (registered once per process).
fn stop_flags() -> &'static [(std::sync::Arc<AtomicBool>, &'static str)] {
    static FLAGS: std::sync::OnceLock<Vec<(std::sync::Arc<AtomicBool>, &'static str)>> =
        std::sync::OnceLock::new();
    FLAGS.get_or_init(|| {
        STOP_SIGNALS
            .iter()
            .filter_map(|&(sig, name)| {
                let flag = std::sync::Arc::new(AtomicBool::new(false));
                signal_hook::flag::register(sig, flag.clone())
                    .ok()
                    .map(|_| (flag, name))
            })
            .collect()
    })
}

/// Register the stop signals' flags now (idempotent): from then on
/// SIGTERM, SIGHUP and SIGINT no longer kill the process but are seen by
/// the next [`stop_signal`] check, so the stage is stopped first.
pub fn catch_stop_signals() {
    stop_flags();
}

/// The first stop signal received, if any.
pub fn stop_signal() -> Option<&'static str> {
    stop_flags()
        .iter()
        .find(|(f, _)| f.load(Ordering::SeqCst))
        .map(|(_, name)| *name)
}

/// Put the terminal back as it was (safe to call more than once).
pub fn restore() {
    let _ = disable_raw_mode();
    let _ = execute!(
        io::stdout(),
        DisableMouseCapture,
        LeaveAlternateScreen,
        crossterm::cursor::Show
    );
}

/// Restores the terminal when dropped: every return path, errors
/// included. Panics are covered by the hook [`Session::start`] installs.
pub struct Session {
    pub terminal: Terminal<CrosstermBackend<TermOut>>,
    pub out: TermOut,
}

impl Session {
    /// Enter raw mode, the alternate screen and mouse capture.
    pub fn start() -> io::Result<Session> {
        let previous = std::panic::take_hook();
        // Any thread's panic (the interface's or the frame source's)
        // restores the terminal first, so the message lands on the normal
        // screen.
        std::panic::set_hook(Box::new(move |info| {
            PANICKED.store(true, Ordering::SeqCst);
            restore();
            previous(info);
        }));
        enable_raw_mode()?;
        let mut out = TermOut::start()?;
        if let Err(e) = execute!(out, EnterAlternateScreen, EnableMouseCapture) {
            restore();
            return Err(e);
        }
        out.commit();
        let terminal = match Terminal::new(CrosstermBackend::new(out.clone())) {
            Ok(t) => t,
            Err(e) => {
                restore();
                return Err(e);
            }
        };
        let mut s = Session { terminal, out };
        let _ = s.terminal.hide_cursor();
        let _ = s.terminal.clear();
        s.out.commit();
        Ok(s)
    }
}

impl Drop for Session {
    /// Put the terminal back through the writer thread, waiting for it at
    /// most [`EXIT_WRITE_WAIT`]: a terminal that takes nothing any more is
    /// left as it is rather than hanging the way out.
    fn drop(&mut self) {
        let _ = disable_raw_mode();
        let mut out = self.out.clone();
        if out.drain(EXIT_WRITE_WAIT) {
            let _ = execute!(
                out,
                DisableMouseCapture,
                LeaveAlternateScreen,
                crossterm::cursor::Show
            );
            out.drain(EXIT_WRITE_WAIT);
        }
    }
}

/// How the interface ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ended {
    /// The operator quit (`q`).
    Quit,
    /// A stop signal arrived (its name).
    Signal(&'static str),
    /// The terminal went away (hang-up, end of input, an I/O error): the
    /// operator is gone. The text says what was seen.
    TerminalLost(String),
}

impl Ended {
    /// The line for stderr and the event log, or `None` for a plain quit.
    pub fn reason(&self) -> Option<String> {
        match self {
            Ended::Quit => None,
            Ended::Signal(s) => Some(format!("stopped by {s}: the stage was told to stop")),
            Ended::TerminalLost(why) => {
                Some(format!("operator lost ({why}): the stage was told to stop"))
            }
        }
    }
}

/// Whether the controlling terminal (standard input or output, where they
/// are terminals) has hung up or become invalid. A zero-timeout `poll(2)`,
/// so it never waits and reads nothing.
pub fn terminal_hung_up() -> Option<String> {
    for (fd, name) in [(0, "standard input"), (1, "standard output")] {
        // SAFETY: isatty and poll on a plain descriptor number with a
        // one-element array that lives on the stack for the call.
        if unsafe { libc::isatty(fd) } != 1 {
            continue;
        }
        let mut p = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let n = unsafe { libc::poll(&mut p, 1, 0) };
        if n > 0 && p.revents & (libc::POLLHUP | libc::POLLERR | libc::POLLNVAL) != 0 {
            return Some(format!("the terminal on {name} hung up"));
        }
    }
    None
}

/// Read terminal events on a thread of its own (see the module notes).
/// The thread ends after the first error; it may also spin inside
/// crossterm on a dead tty until the process exits, which the event loop
/// does not wait for.
fn spawn_input() -> io::Result<Receiver<io::Result<Event>>> {
    let (tx, rx) = mpsc::sync_channel(256);
    std::thread::Builder::new()
        .name("terminal-input".into())
        .spawn(move || {
            loop {
                let ev = event::read();
                let failed = ev.is_err();
                if tx.send(ev).is_err() || failed {
                    return;
                }
            }
        })?;
    Ok(rx)
}

/// Run the interface on `link` until the operator quits, a stop signal
/// arrives or the terminal is lost; [`Control::Quit`] is sent in every
/// case (the caller then joins the source, which stops the stage).
pub fn run(mut app: App, link: &Link) -> io::Result<Ended> {
    catch_stop_signals();
    let mut session = Session::start()?;
    let input = spawn_input()?;
    let min_image_gap = Duration::from_secs_f64(1.0 / MAX_FPS);
    let mut last_draw = Instant::now() - min_image_gap;
    let result = (|| -> io::Result<Ended> {
        loop {
            if PANICKED.load(Ordering::SeqCst) {
                return Err(io::Error::other("stopped after a panic"));
            }
            if let Some(sig) = stop_signal() {
                return Ok(Ended::Signal(sig));
            }
            if let Some(why) = terminal_hung_up() {
                return Ok(Ended::TerminalLost(why));
            }
            // Input first.
            let wait = if app.dirty {
                min_image_gap.saturating_sub(last_draw.elapsed())
            } else {
                Duration::from_millis(10)
            };
            let mut next = match input.recv_timeout(wait.min(Duration::from_millis(10))) {
                Ok(ev) => Some(ev),
                Err(RecvTimeoutError::Timeout) => None,
                Err(RecvTimeoutError::Disconnected) => {
                    return Ok(Ended::TerminalLost("terminal input ended".into()));
                }
            };
            while let Some(ev) = next.take() {
                let ev = match ev {
                    Ok(ev) => ev,
                    Err(e) => {
                        return Ok(Ended::TerminalLost(format!("reading the terminal: {e}")));
                    }
                };
                let reqs = match ev {
                    Event::Key(k) if k.kind != KeyEventKind::Release => app.handle_key(&k),
                    // Mouse capture turns on any-event tracking, so motion
                    // is reported too: the pixel readout follows it.
                    Event::Mouse(m) => app.handle_mouse(&m),
                    Event::Resize(..) => {
                        app.dirty = true;
                        app.image_dirty = true;
                        Vec::new()
                    }
                    _ => Vec::new(),
                };
                for r in reqs {
                    let c = match r {
                        Request::Quit => return Ok(Ended::Quit),
                        Request::Command(c) => Control::Command(c),
                        Request::Pause(p) => Control::Pause(p),
                        Request::Replay(r) => Control::Replay(r),
                        Request::WriteRegions => {
                            match crate::replay::write_overlay_regions(&app) {
                                Ok(path) => app.push_message(
                                    smfcouple_core::acquire::Level::Info,
                                    format!("regions written to {}", path.display()),
                                ),
                                Err(e) => {
                                    app.push_message(smfcouple_core::acquire::Level::Error, e)
                                }
                            }
                            continue;
                        }
                        Request::Save => {
                            use smfcouple_core::acquire::Level;
                            let dir = app.save_dir.clone().unwrap_or_else(|| ".".into());
                            let (level, text) = match session.terminal.size() {
                                Ok(s) => {
                                    let area = ratatui::layout::Rect::new(0, 0, s.width, s.height);
                                    match crate::save::save(&mut app, area) {
                                        Ok(saved) => saved.message(&dir),
                                        Err(e) => (Level::Error, e.to_string()),
                                    }
                                }
                                Err(e) => (Level::Error, format!("not saved: {e}")),
                            };
                            app.push_message(level, text);
                            continue;
                        }
                    };
                    if link.control.send(c).is_err() {
                        return Err(io::Error::other("the frame source stopped"));
                    }
                }
                next = input.try_recv().ok();
            }
            // Every update, for the charts; the image shows the newest.
            loop {
                match link.updates.try_recv() {
                    Ok(u) => app.on_update(u),
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => {
                        return Err(io::Error::other("the frame source stopped"));
                    }
                }
            }
            // The header overlay of a replayed frame reads its file.
            crate::header_view::refresh(&mut app);
            app.observe_clock(Instant::now());
            app.wall = Some(std::time::SystemTime::now());
            if let Some(e) = session.out.failed() {
                // Nothing can be shown any more: the operator is gone.
                return Ok(Ended::TerminalLost(format!("writing to the terminal: {e}")));
            }
            let due = !app.image_dirty || last_draw.elapsed() >= min_image_gap;
            // A terminal still taking the last frame gets no new one yet.
            let free = !session.out.busy();
            if app.dirty && due && free && !PANICKED.load(Ordering::SeqCst) {
                if let Err(e) =
                    draw_synchronized(&mut session.terminal, |f| layout::draw(&mut app, f))
                {
                    return Ok(Ended::TerminalLost(format!("drawing: {e}")));
                }
                if app.take_bell() {
                    // BEL: the observer may be looking elsewhere.
                    use std::io::Write;
                    if let Err(e) = session.terminal.backend_mut().write_all(b"\x07") {
                        return Ok(Ended::TerminalLost(format!("ringing the bell: {e}")));
                    }
                }
                session.out.commit();
                last_draw = Instant::now();
            }
        }
    })();
    // Whatever ended the loop, the source is told to stop (the stage with
    // it), with the reason where there is one, before anything else.
    let _ = link.control.send(match &result {
        Ok(Ended::Quit) => Control::Quit,
        Ok(ended) => Control::End(ended.reason().unwrap_or_default()),
        Err(e) => Control::End(format!("the interface failed: {e}")),
    });
    drop(session);
    result
}
