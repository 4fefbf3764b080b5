//! Criterion benchmarks of the pipeline's kernels, the same stages the
//! `bench` subcommand reports: one simulated frame, full detection, the ROI
//! re-measure, the coupling figures, one closed-loop frame through the core
//! and one full TUI draw.

#![allow(
    clippy::expect_used,
    reason = "a benchmark whose set-up fails stops there, saying what failed"
)]

use criterion::{Criterion, criterion_group, criterion_main};
use smfcouple::core::acquire::AcquireConfig;
use smfcouple::core::closed_loop::{ClosedLoop, Script};
use smfcouple::core::coupling;
use smfcouple::core::detect::{self, HotPixelParams, HotPixels, LogParams, RoiParams, remeasure};
use smfcouple::core::frame::Point;
use smfcouple::core::sim::scene::Scene;
use smfcouple::core::sim::simulator::Simulator;
use std::hint::black_box;

fn scene() -> Scene {
    Scene::preset("single").expect("the single preset exists")
}

fn simulate(c: &mut Criterion) {
    let mut sim = Simulator::new(scene(), 1).expect("valid scene");
    sim.set_refs(true);
    c.bench_function("simulate_frame", |b| b.iter(|| black_box(sim.step())));
}

fn detection(c: &mut Criterion) {
    let mut sim = Simulator::new(scene(), 2).expect("valid scene");
    sim.set_refs(true);
    let frame = sim.step();
    let params = LogParams::default();
    let mut hot = HotPixels::new(HotPixelParams::default()).expect("valid");
    c.bench_function("detect_full", |b| {
        b.iter(|| black_box(detect::detect(&frame.image, &params, Some(&mut hot)).ok()))
    });
    let mut targets: Vec<(Point, f64)> = sim
        .reference_positions()
        .iter()
        .map(|&p| (p, 1.6))
        .collect();
    targets.push((sim.star_positions()[0], 2.7));
    let roi = RoiParams::default();
    c.bench_function("detect_roi", |b| {
        b.iter(|| black_box(remeasure(&frame.image, &targets, &roi)))
    });
    let field = &frame.fields[0];
    let star = field.position;
    c.bench_function("coupling", |b| {
        b.iter(|| {
            black_box(coupling::coupling(
                field,
                star + Point::new(0.7, -0.4),
                star,
                9.0,
            ))
        })
    });
}

fn track(c: &mut Criterion) {
    let mut cl = ClosedLoop::new(scene(), 3, AcquireConfig::default(), Script::default())
        .expect("valid scene");
    for _ in 0..120 {
        cl.step();
    }
    let frames: Vec<_> = (0..32).map(|_| cl.sim.step()).collect();
    let mut k = 0;
    c.bench_function("track_frame", |b| {
        b.iter(|| {
            k = (k + 1) % frames.len();
            black_box(cl.acq.frame(&frames[k]))
        })
    });
}

fn render(c: &mut Criterion) {
    use ratatui::{Terminal, backend::TestBackend};
    use smfcouple::tui::{app::App, image_view::RenderMode, layout, theme::Theme};
    let updates = smfcouple::tui::measure::sample_updates(60);
    let mut app = App::new(Theme::default(), true, RenderMode::HalfBlock);
    for u in &updates {
        app.on_update(u.clone());
    }
    let Ok(mut term) = Terminal::new(TestBackend::new(200, 60));
    c.bench_function("render_200x60", |b| {
        b.iter(|| black_box(term.draw(|f| layout::draw(&mut app, f)).is_ok()))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = simulate, detection, track, render
}
criterion_main!(benches);
