//! `bench`: the project's own benchmark, medians over repeated runs of each
//! stage of the pipeline (criterion in `benches/` measures the same
//! kernels with its statistics). `--json` prints one flat object, key →
//! median.

use crate::commands::progress::Progress;
use crate::core::acquire::AcquireConfig;
use crate::core::closed_loop::{ClosedLoop, Script};
use crate::core::contamination::{ContaminationSetup, contamination};
use crate::core::coupling;
use crate::core::detect::{self, HotPixelParams, HotPixels, LogParams, RoiParams, remeasure};
use crate::core::frame::Point;
use crate::core::sim::scene::Scene;
use crate::core::sim::simulator::Simulator;
use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Print one JSON object: key → median.
    #[arg(long)]
    pub json: bool,
    /// Run only the keys containing this text.
    #[arg(long)]
    pub only: Option<String>,
    /// Scale the repetition counts (e.g. 0.2 for a quick look).
    #[arg(long, default_value_t = 1.0)]
    pub scale: f64,
    /// No progress on stderr (there is none when stderr is not a
    /// terminal).
    #[arg(long, short)]
    pub quiet: bool,
}

/// Median of `reps` timings of `f`, in milliseconds (after one warm-up).
pub fn median_ms(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..reps.max(1))
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn reps(n: usize, scale: f64) -> usize {
    ((n as f64 * scale).round() as usize).max(3)
}

/// Run the benchmarks (all, or those whose key contains `only`).
pub fn measure(only: Option<&str>, scale: f64) -> anyhow::Result<BTreeMap<String, f64>> {
    measure_with(only, scale, &Progress::new(0, "", true))
}

/// [`measure`], saying on `progress` which benchmark runs.
pub fn measure_with(
    only: Option<&str>,
    scale: f64,
    progress: &Progress,
) -> anyhow::Result<BTreeMap<String, f64>> {
    let want = |k: &str| {
        let w = only.is_none_or(|o| k.contains(o));
        if w {
            progress.set_message(k.to_string());
        }
        w
    };
    let mut out = BTreeMap::new();
    let scene = Scene::preset("single").ok_or_else(|| anyhow::anyhow!("no single preset"))?;

    if want("simulate_frame_ms") {
        let mut sim = Simulator::new(scene.clone(), 1)?;
        sim.set_refs(true);
        out.insert(
            "simulate_frame_ms".into(),
            median_ms(reps(300, scale), || {
                black_box(sim.step());
            }),
        );
    }

    // The Fourier model with exposure averaging as its default sets it, and
    // with one sample a frame: their difference over the sub-steps is the
    // cost of one.
    for (key, step) in [
        ("simulate_frame_fourier_ms", None),
        ("simulate_frame_fourier_1_ms", Some(f64::INFINITY)),
    ] {
        if want(key) {
            let mut s =
                Scene::preset("fourier").ok_or_else(|| anyhow::anyhow!("no fourier preset"))?;
            if let Some(st) = step {
                s.turbulence.exposure_step = Some(st.min(s.frame_period));
            }
            let mut sim = Simulator::new(s, 1)?;
            sim.set_refs(true);
            out.insert(
                key.into(),
                median_ms(reps(300, scale), || {
                    black_box(sim.step());
                }),
            );
            if step.is_none() {
                out.insert("fourier_substeps".into(), sim.substeps() as f64);
            }
        }
    }

    let mut sim = Simulator::new(scene.clone(), 2)?;
    sim.set_refs(true);
    let frame = sim.step();
    let params = LogParams::default();
    if want("detect_full_ms") {
        let mut hot = HotPixels::new(HotPixelParams::default())?;
        out.insert(
            "detect_full_ms".into(),
            median_ms(reps(200, scale), || {
                black_box(detect::detect(&frame.image, &params, Some(&mut hot)).ok());
            }),
        );
    }
    if want("detect_roi_ms") {
        let mut targets: Vec<(Point, f64)> = sim
            .reference_positions()
            .iter()
            .map(|&p| (p, 1.6))
            .collect();
        targets.push((sim.star_positions()[0], 2.7));
        let roi = RoiParams::default();
        out.insert(
            "detect_roi_ms".into(),
            median_ms(reps(2000, scale), || {
                black_box(remeasure(&frame.image, &targets, &roi));
            }),
        );
    }
    if want("coupling_ms")
        && let Some(field) = frame.fields.first()
    {
        let star = field.position;
        let fiber = star + Point::new(0.7, -0.4);
        out.insert(
            "coupling_ms".into(),
            median_ms(reps(2000, scale), || {
                black_box(coupling::coupling(field, fiber, star, 9.0));
            }),
        );
    }
    if want("track_frame_ms") {
        // Bring a closed loop to holding, then time the core alone on the
        // following frames (the simulation is outside the timing).
        let mut cl = ClosedLoop::new(
            scene.clone(),
            3,
            AcquireConfig::default(),
            Script::default(),
        )?;
        for _ in 0..120 {
            cl.step();
        }
        let n = reps(200, scale);
        let mut t = Vec::with_capacity(n);
        for _ in 0..n {
            let frame = cl.sim.step();
            let t0 = Instant::now();
            let fx = cl.acq.frame(&frame);
            t.push(t0.elapsed().as_secs_f64() * 1e3);
            ClosedLoop::apply(&mut cl.sim, &fx);
        }
        t.sort_by(f64::total_cmp);
        out.insert("track_frame_ms".into(), t[t.len() / 2]);
    }
    if want("headless_200_s") {
        let ms = median_ms(reps(5, scale), || {
            if let Ok(mut cl) = ClosedLoop::new(
                scene.clone(),
                1,
                AcquireConfig::default(),
                Script::default(),
            ) {
                black_box(cl.run(200));
            }
        });
        out.insert("headless_200_s".into(), ms / 1e3);
    }
    if want("observation_1h_s") {
        // The hour of `--scene long` with scan and dither, unpaced, the
        // simulation and the telemetry included, as `headless --duration
        // 3600` runs it in lock-step. One run (it is long); below scale 1
        // a part of the hour, scaled to the whole.
        let long = Scene::preset("long").ok_or_else(|| anyhow::anyhow!("no long preset"))?;
        let per_hour = (3600.0 / long.frame_period).round();
        let part = scale.clamp(0.01, 1.0);
        let mut cfg = AcquireConfig::default();
        cfg.maintain.modes = crate::core::maintain::Modes {
            scan: true,
            dither: true,
        };
        let mut cl = ClosedLoop::new(long, 1, cfg, Script::default())?;
        let mut summary = crate::core::telemetry::SummaryBuilder::default();
        let t0 = Instant::now();
        for _ in 0..(per_hour * part) as usize {
            let (_, row) = cl.step();
            summary.push(&row);
        }
        black_box(summary.finish(0));
        out.insert("observation_1h_s".into(), t0.elapsed().as_secs_f64() / part);
    }
    if want("contamination_s") {
        let seps: Vec<f64> = (0..20).map(|k| 0.5 + 0.5 * k as f64).collect();
        let setup = ContaminationSetup::default();
        let ms = median_ms(reps(5, scale), || {
            black_box(contamination(&setup, &seps, |_, _| {}).ok());
        });
        out.insert("contamination_s".into(), ms / 1e3);
    }
    if want("render_ms") {
        out.insert(
            "render_ms".into(),
            crate::tui::measure::render_ms(
                (200, 60),
                crate::tui::image_view::RenderMode::HalfBlock,
                reps(50, scale),
            ),
        );
    }
    for (key, mode) in [
        (
            "bytes_per_frame_halfblock",
            crate::tui::image_view::RenderMode::HalfBlock,
        ),
        (
            "bytes_per_frame_braille",
            crate::tui::image_view::RenderMode::BRAILLE,
        ),
    ] {
        if want(key) {
            let b = crate::tui::measure::bytes_per_frame((160, 48), mode, reps(30, scale));
            out.insert(key.into(), b as f64);
        }
    }
    // The runtime at 1 kHz: one run gives the median, the p99 and the
    // runtime's own share (latency minus the core's time on the frame).
    // The runtime's figures need servers and processes of their own: one
    // that cannot be measured here is left out with the reason, and every
    // figure measured before or after it is still reported.
    let left_out = |keys: &str, e: anyhow::Error| {
        progress.println(&format!("{keys}: left out: {e:#}"));
    };
    if want("pipeline_latency_p99_ms") || want("pipeline_latency_median_ms") {
        match crate::runtime::bench::pipeline_latency_cycled(3000, 500) {
            Ok(l) => {
                out.insert("pipeline_latency_p99_ms".into(), l.p99);
                out.insert("pipeline_latency_median_ms".into(), l.p50);
                out.insert("pipeline_latency_overhead_median_ms".into(), l.overhead_p50);
                out.insert("pipeline_latency_overhead_p99_ms".into(), l.overhead_p99);
            }
            Err(e) => left_out("pipeline_latency_*", e),
        }
    }
    if want("pipeline_latency_sim_p99_ms") {
        match crate::runtime::bench::pipeline_latency_sim(3000, 1000) {
            Ok(l) => {
                out.insert("pipeline_latency_sim_p99_ms".into(), l.p99);
                out.insert("pipeline_latency_sim_median_ms".into(), l.p50);
            }
            Err(e) => left_out("pipeline_latency_sim_*", e),
        }
    }
    if want("soak_rss_growth_mb") {
        // Resident memory at 30,000 frames minus at 5,000 (scale shortens
        // the run, never below 10,000 frames).
        let frames = ((30_000.0 * scale.min(1.0)) as usize).max(10_000);
        match crate::runtime::bench::soak_rss_growth(5_000, frames) {
            Ok((growth, _, _)) => {
                out.insert("soak_rss_growth_mb".into(), growth);
            }
            Err(e) => left_out("soak_rss_growth_mb", e),
        }
    }
    if want("stage_roundtrip_ms") || want("stage_roundtrip_p99_ms") {
        match crate::runtime::bench::stage_roundtrip(2000) {
            Ok((median, p99)) => {
                out.insert("stage_roundtrip_ms".into(), median);
                out.insert("stage_roundtrip_p99_ms".into(), p99);
            }
            Err(e) => left_out("stage_roundtrip_*", e),
        }
    }
    if want("indi_frame_ms") || want("indi_fps_max") {
        let n = ((200.0 * scale.min(1.0)) as usize).max(50);
        match crate::runtime::indi_bench::indi_figures(n, 3.0 * scale.clamp(0.3, 1.0)) {
            Ok(Some((ms, fps))) => {
                out.insert("indi_frame_ms".into(), ms);
                out.insert("indi_fps_max".into(), fps);
            }
            Ok(None) => left_out(
                "indi_frame_ms, indi_fps_max",
                anyhow::anyhow!("indiserver is not installed (apt-get install indi-bin)"),
            ),
            Err(e) => left_out("indi_frame_ms, indi_fps_max", e),
        }
    }
    Ok(out)
}

pub fn run(a: &Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.scale.is_finite() && a.scale > 0.0,
        "--scale must be a positive number, got {}",
        a.scale
    );
    let progress = Progress::spinner("{spinner} bench: {msg} · {elapsed}", a.quiet);
    let res = measure_with(a.only.as_deref(), a.scale, &progress)?;
    progress.finish();
    if a.json {
        crate::outln!("{}", serde_json::to_string(&res)?);
    } else {
        crate::outln!("{:<28} {:>12}", "benchmark", "median");
        for (k, v) in &res {
            crate::outln!("{k:<28} {v:>12.4}");
        }
    }
    Ok(())
}
