//! The terminal shell around the interface: raw mode, the alternate
//! screen and mouse capture on entry, and the terminal restored on every
//! way out (normal return, error, panic through a panic hook, and
//! SIGTERM, SIGHUP — the SSH session dropped — or SIGINT from outside,
//! which end the run as `q` does: the stage is stopped). The
//! event loop reads keys, clicks and resizes, takes the driver's updates
//! (all of them, for the charts) and draws only when something changed,
//! new camera frames at most [`MAX_FPS`] times a second, each draw inside
//! a synchronized update.

use crate::tui::app::{App, Request};
use crate::tui::bandwidth::draw_synchronized;
use crate::tui::driver::{Control, Link};
use crate::tui::layout;
use crossterm::event::{
    self, DisableMouseCapture, EnableMouseCapture, Event, KeyEventKind, MouseButton, MouseEventKind,
};
use crossterm::execute;
use crossterm::terminal::{
    EnterAlternateScreen, LeaveAlternateScreen, disable_raw_mode, enable_raw_mode,
};
use ratatui::Terminal;
use ratatui::backend::CrosstermBackend;
use std::io::{self, Stdout};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::TryRecvError;
use std::time::{Duration, Instant};

/// The most image redraws per second.
pub const MAX_FPS: f64 = 30.0;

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

/// The first stop signal received, if any.
fn stop_signal() -> Option<&'static str> {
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
    pub terminal: Terminal<CrosstermBackend<Stdout>>,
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
        let mut out = io::stdout();
        if let Err(e) = execute!(out, EnterAlternateScreen, EnableMouseCapture) {
            restore();
            return Err(e);
        }
        let terminal = match Terminal::new(CrosstermBackend::new(out)) {
            Ok(t) => t,
            Err(e) => {
                restore();
                return Err(e);
            }
        };
        let mut s = Session { terminal };
        let _ = s.terminal.hide_cursor();
        let _ = s.terminal.clear();
        Ok(s)
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        restore();
    }
}

/// Run the interface on `link` until the operator quits (then
/// [`Control::Quit`] is sent; the caller joins the source).
pub fn run(mut app: App, link: &Link) -> io::Result<()> {
    stop_flags();
    let mut session = Session::start()?;
    let min_image_gap = Duration::from_secs_f64(1.0 / MAX_FPS);
    let mut last_draw = Instant::now() - min_image_gap;
    let result = (|| -> io::Result<()> {
        loop {
            if PANICKED.load(Ordering::SeqCst) {
                return Err(io::Error::other("stopped after a panic"));
            }
            if let Some(sig) = stop_signal() {
                let _ = link.control.send(Control::Quit);
                return Err(io::Error::other(format!(
                    "stopped by {sig}: the stage was told to stop"
                )));
            }
            // Input first.
            let wait = if app.dirty {
                min_image_gap.saturating_sub(last_draw.elapsed())
            } else {
                Duration::from_millis(10)
            };
            if event::poll(wait)? {
                loop {
                    let reqs = match event::read()? {
                        Event::Key(k) if k.kind != KeyEventKind::Release => app.handle_key(&k),
                        Event::Mouse(m) if m.kind == MouseEventKind::Down(MouseButton::Left) => {
                            app.click(m.column, m.row)
                        }
                        Event::Mouse(m) if m.kind == MouseEventKind::ScrollUp => {
                            app.scroll(m.column, m.row, true);
                            Vec::new()
                        }
                        Event::Mouse(m) if m.kind == MouseEventKind::ScrollDown => {
                            app.scroll(m.column, m.row, false);
                            Vec::new()
                        }
                        Event::Resize(..) => {
                            app.dirty = true;
                            app.image_dirty = true;
                            Vec::new()
                        }
                        _ => Vec::new(),
                    };
                    for r in reqs {
                        let c = match r {
                            Request::Quit => {
                                let _ = link.control.send(Control::Quit);
                                return Ok(());
                            }
                            Request::Command(c) => Control::Command(c),
                            Request::Pause(p) => Control::Pause(p),
                            Request::Replay(r) => Control::Replay(r),
                            Request::WriteRegions => {
                                match crate::tui::replay::write_overlay_regions(&app) {
                                    Ok(path) => app.push_message(
                                        crate::core::acquire::Level::Info,
                                        format!("regions written to {}", path.display()),
                                    ),
                                    Err(e) => {
                                        app.push_message(crate::core::acquire::Level::Error, e)
                                    }
                                }
                                continue;
                            }
                        };
                        if link.control.send(c).is_err() {
                            return Err(io::Error::other("the frame source stopped"));
                        }
                    }
                    if !event::poll(Duration::ZERO)? {
                        break;
                    }
                }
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
            let due = !app.image_dirty || last_draw.elapsed() >= min_image_gap;
            if app.dirty && due && !PANICKED.load(Ordering::SeqCst) {
                draw_synchronized(&mut session.terminal, |f| layout::draw(&mut app, f))?;
                last_draw = Instant::now();
            }
        }
    })();
    drop(session);
    result
}
