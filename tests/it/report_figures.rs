//! The figures of `report`: Fig. 1 says which realization it shows and
//! agrees with the table, and has colour bars; the R axis label renders
//! with the embedded font; a dashed series has a dashed legend entry; error
//! bars on a log axis stop at the axis, marked, where they go beyond it.
//! The SVG output is checked as text.

use ndarray::Array2;
use plotters::prelude::*;
use smfcouple::commands::report::{fig1_images, fig1_title};
use smfcouple::core::contamination::ContaminationPoint;
use smfcouple::core::sim::ao::{AoSetup, AoStats, ao_experiment};
use smfcouple::core::telemetry::TelemetryRow;
use smfcouple::plot::{self, LogErrorBar, log_error_bar};
use std::path::Path;

fn svg(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap()
}

/// The points of every `<polyline>` with this stroke colour.
fn polylines(svg: &str, stroke: &str) -> Vec<Vec<(i32, i32)>> {
    svg.lines()
        .filter(|l| l.starts_with("<polyline") && l.contains(&format!("stroke=\"{stroke}\"")))
        .map(points)
        .collect()
}

/// The `points="x,y x,y …"` of one element.
fn points(line: &str) -> Vec<(i32, i32)> {
    let s = line.split("points=\"").nth(1).unwrap();
    let s = &s[..s.find('"').unwrap()];
    s.split_whitespace()
        .map(|p| {
            let (x, y) = p.split_once(',').unwrap();
            (x.parse().unwrap(), y.parse().unwrap())
        })
        .collect()
}

/// The value of attribute `name` in one element.
fn attr(line: &str, name: &str) -> i32 {
    let s = line.split(&format!(" {name}=\"")).nth(1).unwrap();
    s[..s.find('"').unwrap()].parse().unwrap()
}

/// The `<text>` element whose content is `content` (the SVG backend puts
/// the content on the line after the tag).
fn text_tag<'a>(svg: &'a str, content: &str) -> Option<&'a str> {
    let lines: Vec<&str> = svg.lines().collect();
    lines
        .windows(2)
        .find(|w| w[0].starts_with("<text") && w[1] == content)
        .map(|w| w[0])
}

#[test]
fn fig1_title_says_one_realization_and_gives_the_tables_mean() {
    let stats = AoStats {
        on_axis_mean: 0.4859,
        on_axis_std: 0.1536,
        image_max_mean: 0.6871,
        mean_psf_peak: 0.4859,
    };
    let t = fig1_title("AO on, D/r0' = 2", 0.011, &stats, 20);
    let lines: Vec<&str> = t.lines().collect();
    assert_eq!(lines.len(), 2, "{t}");
    assert!(lines[0].starts_with("AO on, D/r0' = 2"), "{t}");
    assert!(lines[0].contains("one realization (1 of 20)"), "{t}");
    assert!(lines[1].contains("on-axis 0.0110"), "{t}");
    assert!(lines[1].contains("mean of 20: 0.4859 ± 0.1536"), "{t}");
}

#[test]
fn fig1_images_are_the_first_realization_of_the_table() {
    let setup = AoSetup::default();
    let seed = 3;
    let img = fig1_images(&setup, 11.0, 2.0, seed);
    let one = ao_experiment(&setup, 11.0, 2.0, 1, seed);
    // One realization: its mean is that realization's value.
    assert_eq!(img.off_on_axis, one.off.on_axis_mean);
    assert_eq!(img.on_on_axis, one.on.on_axis_mean);
    let n = setup.size / 2;
    assert_eq!(img.off.dim(), (n, n));
    assert_eq!(img.on.dim(), (n, n));
}

#[test]
fn fig1_has_a_colour_bar_beside_each_image() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fig1.svg");
    let off = Array2::from_shape_fn((2, 3), |(y, x)| (y * 3 + x) as f32 * 0.01);
    let on = Array2::from_shape_fn((2, 3), |(y, x)| (y * 3 + x) as f32 * 0.1);
    let stats = AoStats::default();
    let (a, b) = (
        fig1_title("AO off", 0.0, &stats, 2),
        fig1_title("AO on", 0.5, &stats, 2),
    );
    plot::image_pair(&path, (&off, &a), (&on, &b)).unwrap();
    let s = svg(&path);
    // The background, 6 pixels per image and the gradient of each bar.
    let rects = s.lines().filter(|l| l.starts_with("<rect")).count();
    assert_eq!(rects, 1 + 2 * (6 + plot::COLOUR_BAR_STEPS));
    assert_eq!(s.matches(plot::COLOUR_BAR_LABEL).count(), 2);
    // Each bar's axis reaches its image's maximum (0.05 and 0.50).
    assert!(text_tag(&s, "0.05").is_some());
    assert!(text_tag(&s, "0.50").is_some());
    assert_eq!(s.matches("one realization (1 of 2)").count(), 2);
}

/// The ink plotters draws for `text` with the embedded font.
fn ink(text: &str) -> Vec<u8> {
    plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
        .ok()
        .unwrap();
    let mut buf = vec![255u8; 80 * 80 * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (80, 80)).into_drawing_area();
        root.draw(&Text::new(text, (10, 10), ("sans-serif", 40)))
            .unwrap();
        root.present().unwrap();
    }
    buf
}

#[test]
fn r_axis_label_renders_with_the_embedded_font() {
    let label = plot::R_AXIS_LABEL;
    // The bitmap text puts a combining mark beside its letter.
    let combining: Vec<char> = label
        .chars()
        .filter(|c| ('\u{300}'..='\u{36f}').contains(c))
        .collect();
    assert!(
        combining.is_empty(),
        "combining marks {combining:?} in {label}"
    );
    // Every character has a glyph, not the font's missing-glyph box.
    let missing = ink("\u{10fffd}");
    for c in label.chars() {
        assert_ne!(
            ink(&c.to_string()),
            missing,
            "no glyph for {c:?} in {label}"
        );
    }
    // η and the maximum's subscript are there.
    assert!(label.contains('η') && label.contains("ₘₐₓ"), "{label}");
}

fn row(k: u64) -> TelemetryRow {
    let t = k as f64 * 0.05;
    let r = (t / 5.0).min(1.0);
    TelemetryRow {
        frame: k,
        t,
        state: smfcouple::core::acquire::State::Detecting,
        star_x: 0.0,
        star_y: 0.0,
        fiber_x: 0.0,
        fiber_y: 0.0,
        separation_px: 0.0,
        separation_mfd: 4.0 - r * 3.9,
        eta: 0.5 * r,
        eta_max: 0.5,
        r,
        // Rising, so no dash of the series itself is horizontal.
        r_avg10: 0.9 * r,
        true_fiber_x: 0.0,
        true_fiber_y: 0.0,
        vx: 0.0,
        vy: 0.0,
        refs_on: true,
        tracking: String::new(),
        candidates: 0,
        hot_pixels: 0,
        rotation: f64::NAN,
        injected: f64::NAN,
        contamination: f64::NAN,
        receiver: f64::NAN,
        offset_x: 0.0,
        offset_y: 0.0,
        maintenance: String::new(),
    }
}

#[test]
fn fig5_dashed_average_has_a_dashed_legend_entry_and_the_r_label() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fig5.svg");
    let rows: Vec<TelemetryRow> = (0..100).map(row).collect();
    plot::acquisition(&path, &rows, 9.0).unwrap();
    let s = svg(&path);
    assert!(text_tag(&s, plot::R_AXIS_LABEL).is_some());
    let tag = text_tag(&s, "10-sample average").unwrap();
    let (tx, ty) = (attr(tag, "x"), attr(tag, "y"));
    // The legend entry: red strokes left of the label, level with it.
    let entry: Vec<Vec<(i32, i32)>> = polylines(&s, "#FF0000")
        .into_iter()
        .filter(|p| {
            p.iter()
                .all(|&(x, y)| x < tx && x > tx - 50 && y >= ty && y <= ty + 15)
        })
        .collect();
    assert!(
        entry.len() >= 2,
        "the legend line is one stroke, not dashes: {entry:?}"
    );
    let y = entry[0][0].1;
    assert!(entry.iter().flatten().all(|&(_, yy)| yy == y), "{entry:?}");
}

#[test]
fn log_error_bar_clips_a_lower_end_at_or_below_zero() {
    let axis = (1e-6, 1e-1);
    assert_eq!(
        log_error_bar(1e-3, 2e-3, axis),
        Some(LogErrorBar {
            low: 1e-6,
            high: 3e-3,
            low_clipped: true,
            high_clipped: false,
        })
    );
    // Exactly zero is no more drawable than below.
    let b = log_error_bar(1e-3, 1e-3, axis).unwrap();
    assert!(b.low_clipped && b.low == 1e-6);
    // Positive but under the axis minimum: clipped too.
    let b = log_error_bar(2e-6, 1.5e-6, axis).unwrap();
    assert!(b.low_clipped && b.low == 1e-6);
    // Within the axis: as is.
    let b = log_error_bar(1e-3, 5e-4, axis).unwrap();
    assert_eq!((b.low, b.high), (5e-4, 1.5e-3));
    assert!(!b.low_clipped && !b.high_clipped);
    // Over the top.
    let b = log_error_bar(5e-2, 1e-1, axis).unwrap();
    assert!(b.high_clipped && b.high == 1e-1);
    // A bad σ is no spread; a mean off the axis is no bar.
    let b = log_error_bar(1e-3, f64::NAN, axis).unwrap();
    assert_eq!((b.low, b.high), (1e-3, 1e-3));
    assert_eq!(log_error_bar(0.0, 1e-3, axis), None);
    assert_eq!(log_error_bar(-1e-3, 1e-3, axis), None);
    assert_eq!(log_error_bar(f64::NAN, 1e-3, axis), None);
    assert_eq!(log_error_bar(1.0, 1e-3, axis), None);
}

#[test]
fn fig7_marks_clipped_error_bars_and_caps_only_real_ends() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fig7.svg");
    // Every third point spreads below zero.
    let pts: Vec<ContaminationPoint> = (2..=20)
        .map(|k| {
            let x = 0.5 * k as f64;
            let mean = 0.1 * (-x).exp();
            let f = if k % 3 == 0 { 1.4 } else { 0.6 };
            ContaminationPoint {
                separation_mfd: x,
                mean,
                std: mean * f,
            }
        })
        .collect();
    let clipped = (2..=20).filter(|k| k % 3 == 0).count();
    plot::contamination(&path, &pts, 1.0).unwrap();
    let s = svg(&path);
    let arrows: Vec<Vec<(i32, i32)>> = s
        .lines()
        .filter(|l| l.starts_with("<polygon") && l.contains("fill=\"#0000FF\""))
        .map(points)
        .collect();
    // One arrowhead per clipped bar, and one in the legend.
    assert_eq!(arrows.len(), clipped + 1, "{arrows:?}");
    let tips: Vec<(i32, i32)> = arrows.iter().map(|a| a[2]).collect();
    let bottom = tips[0].1;
    assert!(tips[..clipped].iter().all(|t| t.1 == bottom), "{tips:?}");
    let blue = polylines(&s, "#0000FF");
    // Nothing blue below the axis bottom.
    assert!(blue.iter().flatten().all(|&(_, y)| y <= bottom));
    // Caps: a short level stroke at each end that is really there.
    let caps = blue
        .iter()
        .filter(|p| p.len() == 2 && p[0].1 == p[1].1 && (p[1].0 - p[0].0).abs() == 6)
        .count();
    assert_eq!(caps, 2 * pts.len() - clipped);
    // No cap at the axis bottom.
    assert!(
        !blue
            .iter()
            .any(|p| p.len() == 2 && p[0].1 == bottom && p[1].1 == bottom)
    );
}
