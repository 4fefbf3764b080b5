//! Live charts (paper Fig. 5): the star–fiber separation in pixels (with
//! the MFD figure in the title) and the normalized coupling R(t) with its
//! 10-sample moving average, over a sliding time window.

use crate::tui::app::{App, Sample};
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::Style;
use ratatui::symbols::Marker;
use ratatui::text::Span;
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

/// The time window `[t0, t1]` the charts show.
fn window(app: &App) -> (f64, f64) {
    let t1 = app.history.back().map_or(0.0, |s| s.t);
    let t1 = t1.max(app.chart_window);
    (t1 - app.chart_window, t1)
}

fn time_axis<'a>(app: &App, t0: f64, t1: f64) -> Axis<'a> {
    Axis::default()
        .bounds([t0, t1])
        .style(Style::default().fg(app.theme.slots.muted))
        .labels(vec![
            Span::raw(format!("{t0:.0}")),
            Span::raw(format!("{t1:.0} s")),
        ])
}

/// The separation chart.
pub fn render_separation(app: &App, area: Rect, buf: &mut Buffer) {
    let s = &app.theme.slots;
    let (t0, t1) = window(app);
    let pts = series(app, t0, |x| x.sep_px);
    let ymax = pts.iter().map(|p| p.1).fold(0.0f64, f64::max);
    // Round the top up to a "nice" figure so the axis does not flicker.
    let top = [2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0]
        .into_iter()
        .find(|&v| v >= ymax)
        .unwrap_or(ymax.ceil());
    let last = app.history.back().map_or(f64::NAN, |x| x.sep_px);
    let title = if last.is_finite() {
        format!(" separation {last:.2} px · {:.3} MFD ", last / app.mfd)
    } else {
        " separation ".to_string()
    };
    let data = [Dataset::default()
        .marker(Marker::Braille)
        .graph_type(GraphType::Line)
        .style(Style::default().fg(s.plot_separation))
        .data(&pts)];
    Chart::new(data.to_vec())
        .block(
            Block::default()
                .borders(Borders::ALL)
                .border_style(Style::default().fg(s.border))
                .title(Span::styled(title, Style::default().fg(s.plot_separation))),
        )
        .x_axis(time_axis(app, t0, t1))
        .y_axis(
            Axis::default()
                .bounds([0.0, top])
                .style(Style::default().fg(s.muted))
                .labels(vec![Span::raw("0"), Span::raw(format!("{top:.0}"))]),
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
    let title = if last.is_finite() {
        format!(" R(t)  avg10 {last:.3} ")
    } else {
        " R(t) ".to_string()
    };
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
        .block(
            Block::default()
                .borders(Borders::ALL)
                .border_style(Style::default().fg(s.border))
                .title(Span::styled(title, Style::default().fg(s.plot_r))),
        )
        .x_axis(time_axis(app, t0, t1))
        .y_axis(
            Axis::default()
                .bounds([0.0, 1.0])
                .style(Style::default().fg(s.muted))
                .labels(vec![Span::raw("0"), Span::raw("1")]),
        )
        .legend_position(None)
        .render(area, buf);
}
