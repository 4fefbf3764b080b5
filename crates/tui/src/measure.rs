//! Figures for the `bench` subcommand: the time of one full interface draw
//! and the bytes one new camera frame costs the terminal link, measured
//! on the default scene (seed 1) in the middle of an alignment.

use crate::app::App;
use crate::bandwidth::{CountingWriter, draw_synchronized};
use crate::driver::{Stats, Update, interactive_loop, step_update};
use crate::image_view::RenderMode;
use crate::layout;
use crate::stretch::StretchParams;
use crate::theme::Theme;
use ratatui::backend::{CrosstermBackend, TestBackend};
use ratatui::layout::Rect;
use ratatui::{Terminal, TerminalOptions, Viewport};
use smfcouple_core::acquire::{AcquireConfig, AutoSelect, Command};
use smfcouple_core::sim::scene::Scene;
use std::time::Instant;

/// Updates of a seeded default-scene run: the star selected at frame 5 and
/// confirmed at frame 10, `n` frames in all.
pub fn sample_updates(n: usize) -> Vec<Update> {
    let Ok(mut cl) = interactive_loop(Scene::default(), 1, AcquireConfig::default()) else {
        return Vec::new();
    };
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let mut msgs = Vec::new();
        if k == 5 {
            msgs.extend(crate::driver::messages(
                &cl.command(Command::SelectAuto(AutoSelect::Brightest)),
            ));
        }
        if k == 10 {
            msgs.extend(crate::driver::messages(&cl.command(Command::Confirm)));
        }
        out.push(step_update(&mut cl, msgs, Stats::default()));
    }
    out
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median milliseconds of one full draw at `size` (each draw a new frame
/// into a fresh buffer, so nothing is reused from the previous one but the
/// level map computed when the frame arrived).
pub fn render_ms(size: (u16, u16), mode: RenderMode, reps: usize) -> f64 {
    let updates = sample_updates(60);
    let mut app = App::new(Theme::default(), true, mode);
    for u in updates.iter().take(50) {
        app.on_update(u.clone());
    }
    let Ok(mut term) = Terminal::new(TestBackend::new(size.0, size.1));
    let mut times = Vec::with_capacity(reps);
    for k in 0..reps.max(1) {
        app.on_update(updates[50 + k % 10].clone());
        let t = Instant::now();
        let _ = term.draw(|f| layout::draw(&mut app, f));
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    median(times)
}

/// Bytes the crossterm backend writes for one new camera frame at `size`
/// (the whole interface, synchronized-update brackets included): the
/// median over `frames` consecutive frames of an alignment.
pub fn bytes_per_frame(size: (u16, u16), mode: RenderMode, frames: usize) -> u64 {
    bytes_per_frame_with(size, mode, App::default_stretch(), frames)
}

/// [`bytes_per_frame`] with another display stretch (e.g. zscale).
pub fn bytes_per_frame_with(
    size: (u16, u16),
    mode: RenderMode,
    stretch: StretchParams,
    frames: usize,
) -> u64 {
    let updates = sample_updates(40 + frames + 1);
    let mut app = App::new(Theme::default(), true, mode);
    app.stretch = stretch;
    let counter = CountingWriter::default();
    let Ok(mut term) = Terminal::with_options(
        CrosstermBackend::new(counter.clone()),
        TerminalOptions {
            viewport: Viewport::Fixed(Rect::new(0, 0, size.0, size.1)),
        },
    ) else {
        return 0;
    };
    let mut counts = Vec::new();
    for (k, u) in updates.into_iter().enumerate() {
        app.on_update(u);
        let before = counter.bytes();
        if draw_synchronized(&mut term, |f| layout::draw(&mut app, f)).is_err() {
            return 0;
        }
        if k > 40 {
            counts.push((counter.bytes() - before) as f64);
        }
    }
    median(counts) as u64
}
