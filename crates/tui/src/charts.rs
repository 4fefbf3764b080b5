//! Live charts (paper Fig. 5): the star–fiber separation in pixels (with
//! the MFD figure in the title) and the normalized coupling R(t) with its
//! 10-sample moving average. The time axis spans the data: the whole
//! approach from the first frame, then a window of `App::chart_window`
//! seconds that scrolls. Every axis carries its unit; R's chart names its
//! two series in its title, in their colours.

use crate::app::{App, Sample};
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::Style;
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Borders, Chart, Dataset, GraphType, Widget};

/// Points of one series inside the time window (non-finite values left
/// out, so the chart shows gaps where the loop knew nothing).
fn series(app: &App, t0: f64, f: fn(&Sample) -> f64) -> Vec<(f64, f64)> {
    app.history
        .iter()
        .filter(|s| s.t >= t0)
        .map(|s| (s.t, f(s)))
        .filter(|p| p.1.is_finite())
        .collect()
}

/// The shortest time span the charts show, seconds (the first frames).
const MIN_SPAN: f64 = 1.0;

/// The time window `[t0, t1]` the charts show: from the first sample kept,
/// or the last `chart_window` seconds once there are more.
pub fn window(app: &App) -> (f64, f64) {
    let (Some(first), Some(last)) = (app.history.front(), app.history.back()) else {
        return (0.0, MIN_SPAN);
    };
    let t0 = first.t.max(last.t - app.chart_window);
    (t0, last.t.max(t0 + MIN_SPAN))
}

/// A time label: tenths of a second on short spans.
fn seconds(t: f64, span: f64) -> String {
    if span < 10.0 {
        format!("{t:.1} s")
    } else {
        format!("{t:.0} s")
    }
}

/// Rows under which a chart is drawn compact: a top border only and the
/// time span in the title instead of under the axis, so that an 80×24
/// terminal still shows three rows of data.
const COMPACT_BELOW: u16 = 8;

fn compact(area: Rect) -> bool {
    area.height < COMPACT_BELOW
}

fn time_axis<'a>(app: &App, t0: f64, t1: f64, compact: bool) -> Axis<'a> {
    let axis = Axis::default()
        .bounds([t0, t1])
        .style(Style::default().fg(app.theme.slots.muted));
    if compact {
        return axis;
    }
    axis.labels(vec![
        Span::raw(seconds(t0, t1 - t0)),
        Span::raw(seconds(t1, t1 - t0)),
    ])
}

/// The chart's frame: all borders, or the top one alone when compact.
fn frame<'a>(app: &App, area: Rect, title: Line<'a>) -> Block<'a> {
    Block::default()
        .borders(if compact(area) {
            Borders::TOP
        } else {
            Borders::ALL
        })
        .border_style(Style::default().fg(app.theme.slots.border))
        .title(title)
}

/// The time span, for a compact chart's title.
fn span_note(area: Rect, t0: f64, t1: f64) -> String {
    if compact(area) {
        format!(
            "· {}–{} ",
            seconds(t0, t1 - t0).trim_end_matches(" s"),
            seconds(t1, t1 - t0)
        )
    } else {
        String::new()
    }
}

/// The top of the separation axis: the largest value in view rounded up
/// to 1, 2 or 5 × 10^k pixels, so the axis neither flickers nor wastes
/// rows (at least 0.5 px).
pub fn nice_top(ymax: f64) -> f64 {
    let y = ymax.max(0.5);
    let p = 10f64.powf(y.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * p)
        .find(|&v| v >= y * (1.0 - 1e-12))
        .unwrap_or(10.0 * p)
}

/// The separation chart.
pub fn render_separation(app: &App, area: Rect, buf: &mut Buffer) {
    let s = &app.theme.slots;
    let (t0, t1) = window(app);
    let pts = series(app, t0, |x| x.sep_px);
    let ymax = pts.iter().map(|p| p.1).fold(0.0f64, f64::max);
    let top = nice_top(ymax);
    let last = app.history.back().map_or(f64::NAN, |x| x.sep_px);
    let title = if last.is_finite() {
        format!(
            " separation {last:.2} px · {:.3} MFD {}",
            last / app.mfd,
            span_note(area, t0, t1)
        )
    } else {
        format!(" separation {}", span_note(area, t0, t1))
    };
    let data = [Dataset::default()
        .marker(Marker::Braille)
        .graph_type(GraphType::Line)
        .style(Style::default().fg(s.plot_separation))
        .data(&pts)];
    Chart::new(data.to_vec())
        .block(frame(
            app,
            area,
            Line::from(Span::styled(title, Style::default().fg(s.plot_separation))),
        ))
        .x_axis(time_axis(app, t0, t1, compact(area)))
        .y_axis(
            Axis::default()
                .bounds([0.0, top])
                .style(Style::default().fg(s.muted))
                .labels(vec![
                    Span::raw("0 px"),
                    Span::raw(if top < 1.0 {
                        format!("{top:.1} px")
                    } else {
                        format!("{top:.0} px")
                    }),
                ]),
        )
        .render(area, buf);
}

/// The R(t) chart: R per frame as dots, its 10-sample average as a line.
pub fn render_coupling(app: &App, area: Rect, buf: &mut Buffer) {
    let s = &app.theme.slots;
    let (t0, t1) = window(app);
    let r = series(app, t0, |x| x.r);
    let avg = series(app, t0, |x| x.r_avg);
    let last = app.history.back().map_or(f64::NAN, |x| x.r_avg);
    // The legend: each series' mark in its own colour.
    let mut title = vec![
        Span::styled(" R(t) ", Style::default().fg(s.plot_r)),
        Span::styled("• R", Style::default().fg(s.plot_r)),
        Span::styled("  ⠤ avg10", Style::default().fg(s.plot_r_avg)),
    ];
    if last.is_finite() {
        title.push(Span::styled(
            format!(" {last:.3} "),
            Style::default().fg(s.plot_r_avg),
        ));
    }
    if compact(area) {
        title.push(Span::styled(
            span_note(area, t0, t1),
            Style::default().fg(s.muted),
        ));
    }
    let data = vec![
        Dataset::default()
            .name("R")
            .marker(Marker::Dot)
            .graph_type(GraphType::Scatter)
            .style(Style::default().fg(s.plot_r))
            .data(&r),
        Dataset::default()
            .name("avg10")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(s.plot_r_avg))
            .data(&avg),
    ];
    Chart::new(data)
        .block(frame(app, area, Line::from(title)))
        .x_axis(time_axis(app, t0, t1, compact(area)))
        .y_axis(
            Axis::default()
                .bounds([0.0, 1.0])
                .style(Style::default().fg(s.muted))
                .labels(vec![Span::raw("R 0"), Span::raw("R 1")]),
        )
        .legend_position(None)
        .render(area, buf);
}

/// The receiver chart: its readings over its own window
/// (`App::receiver_window`, minutes), averaged into at most two points a
/// column so an hour of 10 Hz readings draws as fast as a minute.
pub fn render_receiver(app: &App, area: Rect, buf: &mut Buffer) {
    let s = &app.theme.slots;
    let Some(&(t1, _)) = app.receiver.back() else {
        return;
    };
    let t0 = t1 - app.receiver_window;
    let cols = (area.width.max(8) as usize) * 2;
    let dt = app.receiver_window / cols as f64;
    let mut pts: Vec<(f64, f64)> = Vec::with_capacity(cols);
    let (mut sum, mut n, mut bucket) = (0.0, 0usize, None);
    for &(t, c) in app.receiver.iter().filter(|r| r.0 >= t0) {
        let b = ((t - t0) / dt).floor() as i64;
        if bucket.is_some_and(|k| k != b) && n > 0 {
            let k = bucket.unwrap_or(b) as f64;
            pts.push((t0 + (k + 0.5) * dt, sum / n as f64));
            (sum, n) = (0.0, 0);
        }
        bucket = Some(b);
        sum += c;
        n += 1;
    }
    if let Some(k) = bucket
        && n > 0
    {
        pts.push((t0 + (k as f64 + 0.5) * dt, sum / n as f64));
    }
    let top = nice_top(pts.iter().map(|p| p.1).fold(0.0f64, f64::max));
    let last = app.receiver.back().map_or(f64::NAN, |r| r.1);
    let mut title = vec![Span::styled(
        format!(" receiver {} ", short(last)),
        Style::default().fg(s.plot_r_avg),
    )];
    if let Some(m) = app.snapshot.as_ref().map(|s| &s.maintenance) {
        title.push(Span::styled(
            format!("· {} ", m.modes.name()),
            Style::default().fg(s.muted),
        ));
    }
    title.push(Span::styled(
        format!("· {:.0} min ", app.receiver_window / 60.0),
        Style::default().fg(s.muted),
    ));
    let data = vec![
        Dataset::default()
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(s.plot_r_avg))
            .data(&pts),
    ];
    let minutes = |t: f64| format!("{:.1} min", t / 60.0);
    let mut x = Axis::default()
        .bounds([t0, t1])
        .style(Style::default().fg(s.muted));
    if !compact(area) {
        x = x.labels(vec![
            Span::raw(minutes(t0.max(0.0))),
            Span::raw(minutes(t1)),
        ]);
    }
    Chart::new(data)
        .block(frame(app, area, Line::from(title)))
        .x_axis(x)
        .y_axis(
            Axis::default()
                .bounds([0.0, top])
                .style(Style::default().fg(s.muted))
                .labels(vec![Span::raw("0"), Span::raw(short(top))]),
        )
        .legend_position(None)
        .render(area, buf);
}

/// Counts in three figures: 950, 1.2k, 3.4M.
fn short(v: f64) -> String {
    if !v.is_finite() {
        return "–".into();
    }
    let a = v.abs();
    if a >= 1e6 {
        format!("{:.2}M", v / 1e6)
    } else if a >= 1e3 {
        format!("{:.1}k", v / 1e3)
    } else {
        format!("{v:.0}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image_view::RenderMode;
    use crate::theme::Theme;

    fn app_with(times: &[f64]) -> App {
        let mut app = App::new(Theme::default(), true, RenderMode::HalfBlock);
        for &t in times {
            app.history.push_back(Sample {
                t,
                sep_px: 1.0,
                sep_mfd: 0.1,
                eta: 0.5,
                r: 0.9,
                r_avg: 0.9,
            });
        }
        app
    }

    #[test]
    fn the_time_axis_spans_the_approach_then_scrolls() {
        let approach: Vec<f64> = (0..56).map(|k| k as f64 * 0.05).collect();
        assert_eq!(window(&app_with(&approach)), (0.0, 2.75));
        let long: Vec<f64> = (0..600).map(|k| k as f64 * 0.05).collect();
        let (t0, t1) = window(&app_with(&long));
        assert!(
            (t0 - 9.95).abs() < 1e-9 && (t1 - 29.95).abs() < 1e-9,
            "{t0} {t1}"
        );
        // A replay that starts late starts its axis there.
        assert_eq!(window(&app_with(&[5.0])), (5.0, 6.0));
        assert_eq!(window(&app_with(&[])), (0.0, 1.0));
    }

    #[test]
    fn the_separation_axis_scales_to_the_data() {
        for (y, top) in [
            (35.0, 50.0),
            (0.3, 0.5),
            (1.2, 2.0),
            (0.0, 0.5),
            (100.0, 100.0),
            (7.0, 10.0),
        ] {
            assert_eq!(nice_top(y), top, "{y}");
        }
    }
}
