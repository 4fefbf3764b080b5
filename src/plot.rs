//! Figures as PNG or SVG (plotters): the paper's Fig. 1 (AO off/on images,
//! each with its colour bar), Fig. 5 (separation and R(t) against time) and
//! Fig. 7 (contamination against separation). The format follows the file's
//! extension. Text uses the embedded DejaVu Sans, so no system font is
//! needed. The bitmap backend draws every glyph at the pen position, so a
//! combining mark lands beside its letter: labels use no combining marks.

use crate::core::contamination::ContaminationPoint;
use crate::core::telemetry::TelemetryRow;
use ndarray::Array2;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

#[derive(Debug, thiserror::Error)]
#[error("{path}: cannot draw the figure: {reason}")]
pub struct PlotError {
    pub path: String,
    pub reason: String,
}

/// The label of Fig. 5's R axis. The best η over the trial grid is η̂_max
/// in the text; its combining circumflex would land beside the η in the
/// PNG, so the figure writes ηₘₐₓ (precomposed subscript letters, which
/// the embedded font has).
pub const R_AXIS_LABEL: &str = "R(t) = η / ηₘₐₓ";

/// Label of the intensity axis of each Fig. 1 colour bar.
pub const COLOUR_BAR_LABEL: &str = "intensity / diffraction-limited peak";

/// Steps of the gradient of each Fig. 1 colour bar.
pub const COLOUR_BAR_STEPS: usize = 128;

/// Dash and gap (pixels) of dashed series and of their legend entries.
const DASH: (u32, u32) = (6, 4);

/// Length (pixels) of a legend entry's line: three dashes of [`DASH`].
const LEGEND_LEN: i32 = 26;

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded font is valid TrueType; a failure only leaves text out.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// Draw with `f` into an SVG or PNG file chosen by the extension.
fn with_backend(
    path: &Path,
    size: (u32, u32),
    f: impl Fn(DrawingArea<SVGBackend, Shift>) -> Result<(), String>,
    g: impl Fn(DrawingArea<BitMapBackend, Shift>) -> Result<(), String>,
) -> Result<(), PlotError> {
    register_font();
    let err = |reason: String| PlotError {
        path: path.display().to_string(),
        reason,
    };
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("svg") => f(SVGBackend::new(path, size).into_drawing_area()).map_err(err),
        Some("png") => g(BitMapBackend::new(path, size).into_drawing_area()).map_err(err),
        _ => Err(err("the file name must end in .svg or .png".into())),
    }
}

fn e2s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// One ±σ error bar as a log axis can show it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LogErrorBar {
    /// Lower end drawn: mean − σ, or the axis minimum when clipped.
    pub low: f64,
    /// Upper end drawn: mean + σ, or the axis maximum when clipped.
    pub high: f64,
    /// mean − σ is below the axis minimum (always so when it is ≤ 0,
    /// which no log axis reaches).
    pub low_clipped: bool,
    /// mean + σ is above the axis maximum.
    pub high_clipped: bool,
}

/// The part of `mean ± sd` that a log axis from `axis.0` (> 0) to `axis.1`
/// can show. `None` when the mean itself is not on the axis (≤ 0, not
/// finite or out of range): there is no bar to draw. A negative or
/// non-finite `sd` counts as 0.
pub fn log_error_bar(mean: f64, sd: f64, axis: (f64, f64)) -> Option<LogErrorBar> {
    let (lo, hi) = axis;
    let on_axis = mean.is_finite() && lo > 0.0 && lo <= mean && mean <= hi;
    if !on_axis {
        return None;
    }
    let sd = if sd.is_finite() { sd.max(0.0) } else { 0.0 };
    let (a, b) = (mean - sd, mean + sd);
    Some(LogErrorBar {
        low: a.max(lo),
        high: b.min(hi),
        low_clipped: a < lo,
        high_clipped: b > hi,
    })
}

/// Fig. 7: contamination (log scale) against separation in MFD, with the
/// ±1σ spread over realizations as error bars. A bar whose end is off the
/// axis (mean − σ ≤ 0 always is) stops at the axis with an arrowhead.
pub fn contamination(
    path: &Path,
    points: &[ContaminationPoint],
    flux_ratio: f64,
) -> Result<(), PlotError> {
    with_backend(
        path,
        (800, 560),
        |r| draw_contamination(r, points, flux_ratio),
        |r| draw_contamination(r, points, flux_ratio),
    )
}

fn draw_contamination<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    points: &[ContaminationPoint],
    flux_ratio: f64,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(e2s)?;
    let pos: Vec<&ContaminationPoint> = points
        .iter()
        .filter(|p| p.mean > 0.0 && p.mean.is_finite())
        .collect();
    let lo = pos.iter().map(|p| p.mean).fold(f64::INFINITY, f64::min);
    let lo = if lo.is_finite() { lo.max(1e-12) } else { 1e-6 };
    let hi = pos
        .iter()
        .map(|p| p.mean + p.std)
        .fold(0.0, f64::max)
        .max(lo * 10.0);
    // Room for the positive lower ends, down to two decades below the
    // smallest mean; the rest are clipped.
    let low_ends = pos
        .iter()
        .map(|p| p.mean - p.std)
        .filter(|v| *v > 0.0)
        .fold(lo, f64::min);
    let axis = ((low_ends / 1.5).min(lo / 3.0).max(lo / 100.0), hi * 3.0);
    let xmax = points.iter().map(|p| p.separation_mfd).fold(1.0, f64::max);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("Companion contamination (flux ratio {flux_ratio})"),
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..xmax * 1.05, (axis.0..axis.1).log_scale())
        .map_err(e2s)?;
    chart
        .configure_mesh()
        .x_desc("separation / MFD")
        .y_desc("companion F·η over the target's (mean)")
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .draw()
        .map_err(e2s)?;
    let bars: Vec<(f64, LogErrorBar)> = pos
        .iter()
        .filter_map(|p| log_error_bar(p.mean, p.std, axis).map(|b| (p.separation_mfd, b)))
        .collect();
    let style = BLUE.stroke_width(1);
    chart
        .draw_series(
            bars.iter()
                .map(|&(x, b)| PathElement::new(vec![(x, b.low), (x, b.high)], style)),
        )
        .map_err(e2s)?;
    // Caps on the ends that are really there.
    let ends = bars.iter().flat_map(|&(x, b)| {
        [(b.low, b.low_clipped), (b.high, b.high_clipped)]
            .into_iter()
            .filter(|&(_, clipped)| !clipped)
            .map(move |(y, _)| (x, y))
    });
    chart
        .draw_series(ends.map(|c| EmptyElement::at(c) + PathElement::new([(-3, 0), (3, 0)], style)))
        .map_err(e2s)?;
    // An arrowhead at the axis where a bar goes on beyond it.
    let arrow = |tip: (f64, f64), down: bool| {
        let d = if down { -7 } else { 7 };
        EmptyElement::at(tip) + Polygon::new(vec![(-4, d), (4, d), (0, 0)], BLUE.filled())
    };
    let clipped = bars.iter().flat_map(|&(x, b)| {
        [
            (b.low, b.low_clipped, true),
            (b.high, b.high_clipped, false),
        ]
        .into_iter()
        .filter(|&(_, c, _)| c)
        .map(move |(y, _, down)| arrow((x, y), down))
    });
    let any_clipped = bars.iter().any(|(_, b)| b.low_clipped || b.high_clipped);
    let s = chart.draw_series(clipped).map_err(e2s)?;
    if any_clipped {
        s.label("mean − σ below the axis minimum, or ≤ 0")
            .legend(|(x, y)| {
                let m = x + LEGEND_LEN / 2;
                Polygon::new(
                    vec![(m - 4, y - 4), (m + 4, y - 4), (m, y + 3)],
                    BLUE.filled(),
                )
            });
    }
    chart
        .draw_series(LineSeries::new(
            pos.iter().map(|p| (p.separation_mfd, p.mean)),
            &BLUE,
        ))
        .map_err(e2s)?
        .label("mean over the realizations, ±1σ")
        .legend(|(x, y)| {
            EmptyElement::at((x + LEGEND_LEN / 2, y))
                + PathElement::new([(-LEGEND_LEN / 2, 0), (LEGEND_LEN / 2, 0)], BLUE)
                + Circle::new((0, 0), 3, BLUE.filled())
        });
    chart
        .draw_series(
            pos.iter()
                .map(|p| Circle::new((p.separation_mfd, p.mean), 3, BLUE.filled())),
        )
        .map_err(e2s)?;
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .legend_area_size(LEGEND_LEN + 8)
        .border_style(BLACK)
        .background_style(WHITE.mix(0.8))
        .draw()
        .map_err(e2s)?;
    root.present().map_err(e2s)?;
    Ok(())
}

/// Fig. 5: star–fiber separation (MFD) and R(t) with its 10-sample average
/// against time.
pub fn acquisition(path: &Path, rows: &[TelemetryRow], mfd: f64) -> Result<(), PlotError> {
    with_backend(
        path,
        (900, 620),
        |r| draw_acquisition(r, rows, mfd),
        |r| draw_acquisition(r, rows, mfd),
    )
}

fn draw_acquisition<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    rows: &[TelemetryRow],
    mfd: f64,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(e2s)?;
    let (top, bottom) = root.split_vertically(300);
    let tmax = rows.last().map_or(1.0, |r| r.t).max(0.1);
    let smax = rows
        .iter()
        .map(|r| r.separation_mfd)
        .filter(|v| v.is_finite())
        .fold(0.5, f64::max);
    let line =
        |c: RGBColor| move |(x, y): (i32, i32)| PathElement::new([(x, y), (x + LEGEND_LEN, y)], c);
    let mut c1 = ChartBuilder::on(&top)
        .caption(
            format!("Closed-loop acquisition (MFD = {mfd} px)"),
            ("sans-serif", 22),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..tmax, 0.0..smax * 1.1)
        .map_err(e2s)?;
    c1.configure_mesh()
        .y_desc("separation / MFD")
        .axis_desc_style(("sans-serif", 15))
        .draw()
        .map_err(e2s)?;
    c1.draw_series(LineSeries::new(
        rows.iter()
            .filter(|r| r.separation_mfd.is_finite())
            .map(|r| (r.t, r.separation_mfd)),
        &BLUE,
    ))
    .map_err(e2s)?
    .label("separation")
    .legend(line(BLUE));
    c1.configure_series_labels()
        .legend_area_size(LEGEND_LEN + 8)
        .border_style(BLACK)
        .background_style(WHITE.mix(0.8))
        .draw()
        .map_err(e2s)?;
    let mut c2 = ChartBuilder::on(&bottom)
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..tmax, 0.0..1.05)
        .map_err(e2s)?;
    c2.configure_mesh()
        .x_desc("t / s")
        .y_desc(R_AXIS_LABEL)
        // Large enough for the subscript letters of ηₘₐₓ to read.
        .axis_desc_style(("sans-serif", 15))
        .draw()
        .map_err(e2s)?;
    let orange = RGBColor(230, 120, 20);
    c2.draw_series(LineSeries::new(
        rows.iter().filter(|r| r.r.is_finite()).map(|r| (r.t, r.r)),
        &orange,
    ))
    .map_err(e2s)?
    .label("R(t)")
    .legend(line(orange));
    let dashed = RED.stroke_width(2);
    c2.draw_series(DashedLineSeries::new(
        rows.iter()
            .filter(|r| r.r_avg10.is_finite())
            .map(|r| (r.t, r.r_avg10)),
        DASH.0,
        DASH.1,
        dashed,
    ))
    .map_err(e2s)?
    .label("10-sample average")
    .legend(move |(x, y)| {
        DashedPathElement::new([(x, y), (x + LEGEND_LEN, y)], DASH.0, DASH.1, dashed)
    });
    c2.configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .legend_area_size(LEGEND_LEN + 8)
        .border_style(BLACK)
        .background_style(WHITE.mix(0.8))
        .draw()
        .map_err(e2s)?;
    root.present().map_err(e2s)?;
    Ok(())
}

/// The asinh stretch of the Fig. 1 images and their colour bars: `v` over
/// `vmax` to 0..=1, so the halo shows beside the core.
pub fn stretch(v: f64, vmax: f64) -> f64 {
    const A: f64 = 50.0;
    ((v / vmax * A).asinh() / A.asinh()).clamp(0.0, 1.0)
}

/// Fig. 1: two images side by side, in units of the diffraction-limited
/// peak, each on its own colour scale (0 to its maximum, asinh-stretched)
/// shown by the colour bar beside it. A title may have several lines.
pub fn image_pair(
    path: &Path,
    left: (&Array2<f32>, &str),
    right: (&Array2<f32>, &str),
) -> Result<(), PlotError> {
    with_backend(
        path,
        (1120, 540),
        |r| draw_image_pair(r, [left, right]),
        |r| draw_image_pair(r, [left, right]),
    )
}

fn draw_image_pair<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    panels: [(&Array2<f32>, &str); 2],
) -> Result<(), String> {
    /// Width (pixels) of a colour bar with its axis.
    const BAR: u32 = 96;
    root.fill(&WHITE).map_err(e2s)?;
    for (area, (img, title)) in root.split_evenly((1, 2)).iter().zip(panels) {
        let mut body = area.clone();
        for line in title.lines() {
            body = body.titled(line, ("sans-serif", 17)).map_err(e2s)?;
        }
        let (w, _) = body.dim_in_pixel();
        let (img_area, bar_area) = body.split_horizontally(w.saturating_sub(BAR));
        let (ny, nx) = img.dim();
        let vmax = img.iter().cloned().fold(1e-12f32, f32::max) as f64;
        let colour = |v: f64| inferno(stretch(v, vmax));
        let mut chart = ChartBuilder::on(&img_area)
            .margin(8)
            .build_cartesian_2d(0..nx, 0..ny)
            .map_err(e2s)?;
        chart
            .draw_series(img.indexed_iter().map(|((y, x), &v)| {
                Rectangle::new(
                    [(x, ny - 1 - y), (x + 1, ny - y)],
                    colour(v as f64).filled(),
                )
            }))
            .map_err(e2s)?;
        // The same margins top and bottom as the image, so the two align.
        let mut bar = ChartBuilder::on(&bar_area)
            .margin(8)
            .margin_left(2)
            .right_y_label_area_size(BAR as i32 - 30)
            .build_cartesian_2d(0.0..1.0, 0.0..vmax)
            .map_err(e2s)?;
        bar.configure_mesh()
            .disable_mesh()
            .disable_x_axis()
            .y_desc(COLOUR_BAR_LABEL)
            // The default sizes follow the area, tiny for a strip this narrow.
            .label_style(("sans-serif", 13))
            .axis_desc_style(("sans-serif", 13))
            .set_tick_mark_size(LabelAreaPosition::Right, 5)
            .y_label_formatter(&|v| format!("{v:.2}"))
            .draw()
            .map_err(e2s)?;
        let step = vmax / COLOUR_BAR_STEPS as f64;
        bar.draw_series((0..COLOUR_BAR_STEPS).map(|k| {
            let (v0, v1) = (k as f64 * step, (k + 1) as f64 * step);
            Rectangle::new([(0.0, v0), (1.0, v1)], colour(0.5 * (v0 + v1)).filled())
        }))
        .map_err(e2s)?;
    }
    root.present().map_err(e2s)?;
    Ok(())
}

/// The inferno colormap of the interface, as a plotters colour.
fn inferno(t: f64) -> RGBColor {
    let (r, g, b) = smfcouple_tui::colormap::Colormap::Inferno.rgb(t.clamp(0.0, 1.0) as f32);
    RGBColor(r, g, b)
}
