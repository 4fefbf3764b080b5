//! The screen: the acquisition image as large as the terminal allows
//! (its colour bar under it, the pixel readout on its bottom border), the
//! side panel and the two live charts on the right, a footer with the
//! newest message and the key hints of the current phase, and the open
//! [`Modal`] overlay (the `?` help, the event log, the FITS header) over
//! everything. [`draw`] is the whole picture from the [`App`] state; it
//! works on any ratatui backend (tests use `TestBackend`).

use crate::app::{App, Modal};
use crate::image_view::{ColorBar, ImageView, Viewport};
use crate::keys;
use crate::{charts, panel};
use ratatui::Frame;
use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Clear, Paragraph, Widget, Wrap};
use smfcouple_core::acquire::{Level, Phase};

/// The smallest terminal the interface draws in, (columns, rows).
pub const MIN_SIZE: (u16, u16) = (80, 24);
/// Width of the side panel and charts column.
pub const SIDE_WIDTH: u16 = 38;

/// The areas of one screen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Areas {
    pub image: Rect,
    pub panel: Rect,
    pub separation: Rect,
    pub coupling: Rect,
    /// The receiver's chart, when the run has a receiver.
    pub receiver: Option<Rect>,
    pub footer: Rect,
}

/// Split the screen (`None` when it is too small).
pub fn areas(area: Rect) -> Option<Areas> {
    areas_with(area, false)
}

/// Split the screen, with a third chart for the receiver when `receiver`.
pub fn areas_with(area: Rect, receiver: bool) -> Option<Areas> {
    if area.width < MIN_SIZE.0 || area.height < MIN_SIZE.1 {
        return None;
    }
    let [body, footer] = Layout::vertical([Constraint::Min(1), Constraint::Length(2)]).areas(area);
    let [image, side] =
        Layout::horizontal([Constraint::Min(1), Constraint::Length(SIDE_WIDTH)]).areas(body);
    let charts = if receiver { 3 } else { 2 };
    let chart_h = ((side.height as i32 - 19).max(10) / charts) as u16;
    let [panel, separation, coupling, rx] = Layout::vertical([
        Constraint::Min(panel::STATUS_LINES + 3),
        Constraint::Length(chart_h),
        Constraint::Length(chart_h),
        Constraint::Length(if receiver { chart_h } else { 0 }),
    ])
    .areas(side);
    Some(Areas {
        image,
        panel,
        separation,
        coupling,
        receiver: receiver.then_some(rx),
        footer,
    })
}

/// Draw the whole interface.
pub fn draw(app: &mut App, f: &mut Frame) {
    let area = f.area();
    draw_buffer(app, area, f.buffer_mut());
}

/// Draw the whole interface into `buf` over `area`.
pub fn draw_buffer(app: &mut App, area: Rect, buf: &mut Buffer) {
    let Some(a) = areas_with(area, !app.receiver.is_empty()) else {
        too_small(app, area, buf);
        app.image_map = None;
        return;
    };
    draw_image(app, a.image, buf);
    panel::render(app, a.panel, buf);
    charts::render_separation(app, a.separation, buf);
    charts::render_coupling(app, a.coupling, buf);
    if let Some(r) = a.receiver {
        charts::render_receiver(app, r, buf);
    }
    footer(app, a.footer, buf);
    // Over everything, the overlay that is open (the quit question is on
    // the footer, the frame number typed on the panel).
    match app.modal {
        Modal::Log { scroll } => log_pane(app, scroll, area, buf),
        Modal::Header { scroll } => crate::header_view::render(app, scroll, area, buf),
        Modal::Help { scroll } => help(app, scroll, area, buf),
        Modal::None | Modal::QuitQuestion | Modal::Jump(_) => {}
    }
    app.dirty = false;
    app.image_dirty = false;
}

fn draw_image(app: &mut App, area: Rect, buf: &mut Buffer) {
    let s = &app.theme.slots;
    let block = Block::default()
        .borders(Borders::ALL)
        .border_style(Style::default().fg(s.border));
    let inner = block.inner(area);
    // The last row for the colour bar when there is room for both.
    let (inner, bar) = if inner.height >= 2 {
        let [image, bar] =
            Layout::vertical([Constraint::Min(1), Constraint::Length(1)]).areas(inner);
        (image, Some(bar))
    } else {
        (inner, None)
    };
    let frame = app.frame.clone();
    let view = frame.as_ref().map(|f| {
        app.view
            .unwrap_or_else(|| Viewport::fit(f.nx(), f.ny(), inner, app.mode))
    });
    let title = format!(
        " camera{} · {} · {} {} · {}{} ",
        app.snapshot
            .as_ref()
            .map_or(String::new(), |s| format!(" frame {}", s.frame)),
        app.mode.name(),
        match app.stretch.limits {
            crate::stretch::Limits::ZScale(_) => "zscale",
            crate::stretch::Limits::MinMax => "min-max",
            crate::stretch::Limits::Percentile { .. } => "percentile",
            crate::stretch::Limits::Manual { .. } => "fixed",
        },
        app.stretch.stretch.name(),
        app.colormap.name(),
        view.map_or(String::new(), |v| format!(" · zoom {:.2}", v.zoom)),
    );
    let mut spans = vec![Span::styled(title, Style::default().fg(s.text))];
    if let Some(age) = app.stale_age() {
        spans.push(Span::styled(
            format!(" STALE {age:.1} s "),
            Style::default().fg(s.error).add_modifier(Modifier::BOLD),
        ));
    }
    let mut block = block.title(Line::from(spans));
    if let Some(r) = app.readout_text() {
        block = block.title_bottom(Span::styled(
            format!(" {r} "),
            Style::default().fg(s.selection),
        ));
    }
    block.render(area, buf);
    let (Some(frame), Some(view), Some(levels)) = (frame, view, app.levels.as_ref()) else {
        Paragraph::new(Span::styled(
            "waiting for the camera…",
            Style::default().fg(s.muted),
        ))
        .render(inner, buf);
        return;
    };
    let marks = app.marks();
    let widget = ImageView::new(&frame.image, levels, &app.lut, view, app.mode)
        .marks(&marks)
        .colors(app.theme.overlay_colors());
    app.image_map = Some(widget.map(inner));
    ratatui::widgets::StatefulWidget::render(&widget, inner, buf, &mut app.memory);
    if let Some(bar) = bar {
        let mut cb = ColorBar::new(levels, &app.lut);
        cb.label = Style::default().fg(s.muted);
        cb.background = app.theme.overlay_colors().background;
        cb.render(bar, buf);
    }
    if app.last_drawn != Some(frame.meta.index) {
        app.last_drawn = Some(frame.meta.index);
        app.shown += 1;
    }
}

fn footer(app: &App, area: Rect, buf: &mut Buffer) {
    let s = &app.theme.slots;
    let [msg, hints] = Layout::vertical([Constraint::Length(1), Constraint::Length(1)]).areas(area);
    if let Some(q) = app.quit_question() {
        let style = Style::default()
            .fg(s.warning)
            .add_modifier(Modifier::BOLD | Modifier::REVERSED);
        Paragraph::new(Span::styled(format!(" {q} "), style)).render(msg, buf);
    } else if let Some(alarm) = alarm(app) {
        // Reversed as well as coloured, so it stands out in monochrome.
        let style = Style::default()
            .fg(s.error)
            .add_modifier(Modifier::BOLD | Modifier::REVERSED);
        Paragraph::new(Span::styled(format!(" {alarm} "), style)).render(msg, buf);
    } else if let Some((level, text)) = app.messages.back() {
        let fg = match level {
            Level::Info => s.text,
            Level::Warn => s.warning,
            Level::Error => s.error,
        };
        Paragraph::new(Span::styled(format!(" {text}"), Style::default().fg(fg))).render(msg, buf);
    }
    let mut spans = vec![Span::raw(" ")];
    // The step that moves the sequence on, or what it waits for, first;
    // never so long that `? help` and `q quit` are cut.
    if let Some((key, what)) = next_step(app) {
        let room = (hints.width as usize).saturating_sub(18);
        if let Some(k) = key {
            spans.push(Span::styled(
                k,
                Style::default()
                    .fg(s.selection)
                    .add_modifier(Modifier::BOLD),
            ));
            spans.push(Span::raw(" "));
        }
        let used = key.map_or(0, |k| k.chars().count() + 1);
        let what: String = what.chars().take(room.saturating_sub(used + 2)).collect();
        spans.push(Span::styled(
            format!("{what}  "),
            Style::default().fg(s.text).add_modifier(Modifier::BOLD),
        ));
    }
    for (key, hint) in fitting_hints(
        keys::footer_hints_for(&app.phase(), app.replay.is_some()),
        (hints.width as usize).saturating_sub(spans.iter().map(|s| s.width()).sum()),
    ) {
        spans.push(Span::styled(
            key,
            Style::default()
                .fg(s.selection)
                .add_modifier(Modifier::BOLD),
        ));
        spans.push(Span::styled(
            format!(" {hint}  "),
            Style::default().fg(s.muted),
        ));
    }
    Paragraph::new(Line::from(spans)).render(hints, buf);
}

/// The step that moves the sequence on in its current state (the key and
/// what it does), or what the state waits for when no key is needed: no
/// state is a dead end. `None` while holding (the goal).
pub fn next_step(app: &App) -> Option<(Option<&'static str>, String)> {
    if app.paused {
        return Some((Some("Space"), "resume the frames".into()));
    }
    let snap = app.snapshot.as_ref()?;
    let waiting = snap
        .waiting_for
        .as_ref()
        .map(|w| format!("waiting for {w}"));
    match &snap.phase {
        Phase::Detecting if snap.candidates.is_empty() => Some((
            Some("t"),
            "lower the minimum intensity: no candidate yet".into(),
        )),
        Phase::Detecting => Some((Some("Enter"), "select the highlighted star".into())),
        Phase::TargetSelected => match waiting {
            Some(w) => Some((None, w)),
            None if app.select_sent => Some((Some("Enter"), "again to confirm".into())),
            None => Some((Some("Enter"), "confirm the target".into())),
        },
        Phase::Identified => Some((Some("a"), "start the alignment loop".into())),
        Phase::Failed(_) => Some((Some("x"), "back to detecting".into())),
        Phase::Holding => None,
        _ => waiting.map(|w| (None, w)),
    }
}

/// The footer's hints that fit in `width` cells: help and quit always
/// (they come last in the key table), the others in table order as long
/// as they fit whole.
pub fn fitting_hints(
    all: Vec<(String, &'static str)>,
    width: usize,
) -> Vec<(String, &'static str)> {
    let cells = |h: &(String, &str)| h.0.chars().count() + h.1.chars().count() + 3;
    let essential = |h: &(String, &str)| matches!(h.1, "help" | "quit");
    let mut left = width.saturating_sub(all.iter().filter(|h| essential(h)).map(cells).sum());
    all.into_iter()
        .filter(|h| {
            if essential(h) {
                return true;
            }
            let c = cells(h);
            if c <= left {
                left -= c;
                true
            } else {
                // Later ones that fit still go in, so a long hint does not
                // hide every short one after it.
                false
            }
        })
        .collect()
}

/// The alarm line while the stage link is down or the camera is lost: what
/// happened and what the tool does about it (the core commands no motion
/// until it is back, then resumes the loop by itself).
pub fn alarm(app: &App) -> Option<String> {
    let snap = app.snapshot.as_ref()?;
    use smfcouple_core::acquire::{Phase, SafeCause};
    if let Phase::Safe(SafeCause::CameraLost { why }) = &snap.phase {
        return Some(format!(
            "CAMERA LOST · stage stopped until frames come again · {why}"
        ));
    }
    if snap.stage_link_up {
        return None;
    }
    Some(match &snap.phase {
        // The essentials first: a narrow terminal cuts the reason.
        Phase::Safe(SafeCause::StageLinkDown { why: Some(why) }) => {
            format!("STAGE LINK DOWN · no motion until it is back · {why}")
        }
        _ => "STAGE LINK DOWN · no motion commanded · reconnecting".to_string(),
    })
}

/// The event log pane: the newest entries at the bottom, UTC times, the
/// level in colour; ↑/↓ scroll back.
fn log_pane(app: &App, scroll: usize, area: Rect, buf: &mut Buffer) {
    let s = &app.theme.slots;
    let w = area.width.saturating_sub(4).max(10).min(area.width);
    let h = area.height.saturating_sub(4).max(3).min(area.height);
    let r = Rect::new(
        area.x + (area.width - w) / 2,
        area.y + (area.height - h) / 2,
        w,
        h,
    );
    Clear.render(r, buf);
    let rows = h.saturating_sub(2) as usize;
    let n = app.log.len();
    let back = scroll.min(n.saturating_sub(1));
    let end = n - back.min(n);
    let start = end.saturating_sub(rows);
    let file = app
        .log
        .path()
        .map_or(String::new(), |p| format!(" · also in {}", p.display()));
    let title = format!(
        " event log: {}–{} of {n} (↑/↓ scroll, l to close){file} ",
        if n == 0 { 0 } else { start + 1 },
        end
    );
    let block = Block::default()
        .borders(Borders::ALL)
        .border_style(Style::default().fg(s.selection))
        .title(Span::styled(title, Style::default().fg(s.selection)));
    let text: Vec<Line> = app
        .log
        .entries()
        .iter()
        .skip(start)
        .take(end - start)
        .map(|e| {
            let colour = match e.level {
                Level::Info => s.text,
                Level::Warn => s.warning,
                Level::Error => s.error,
            };
            let utc = if e.utc.is_empty() {
                "—".to_string()
            } else {
                e.utc.clone()
            };
            Line::from(vec![
                Span::styled(format!(" {utc} "), Style::default().fg(s.muted)),
                Span::styled(e.text.clone(), Style::default().fg(colour)),
            ])
        })
        .collect();
    Paragraph::new(text).block(block).render(r, buf);
}

/// The help overlay: one line per key-table row.
fn help(app: &App, scroll: usize, area: Rect, buf: &mut Buffer) {
    let s = &app.theme.slots;
    let lines = keys::help_lines_for(app.replay.is_some());
    let w = (lines.iter().map(|l| l.chars().count()).max().unwrap_or(0) as u16 + 4)
        .min(area.width.saturating_sub(2));
    let h = (lines.len() as u16 + 2).min(area.height);
    let r = Rect::new(
        area.x + (area.width - w) / 2,
        area.y + (area.height - h) / 2,
        w,
        h,
    );
    Clear.render(r, buf);
    // Scrolled when it does not fit: the title says where and how.
    let rows = h.saturating_sub(2) as usize;
    let max_scroll = lines.len().saturating_sub(rows);
    let scroll = scroll.min(max_scroll);
    let title = if max_scroll > 0 {
        format!(
            " keys {}–{} of {} (↑/↓ scroll, ? to close) ",
            scroll + 1,
            scroll + rows,
            lines.len()
        )
    } else {
        " keys (? to close) ".to_string()
    };
    let block = Block::default()
        .borders(Borders::ALL)
        .border_style(Style::default().fg(s.selection))
        .title(Span::styled(title, Style::default().fg(s.selection)));
    let text: Vec<Line> = lines
        .into_iter()
        .skip(scroll)
        .map(|l| {
            let (k, rest) = l.split_at(
                l.char_indices()
                    .nth(keys::HELP_KEY_WIDTH)
                    .map_or(l.len(), |(i, _)| i),
            );
            Line::from(vec![
                Span::styled(
                    format!(" {k}"),
                    Style::default()
                        .fg(s.selection)
                        .add_modifier(Modifier::BOLD),
                ),
                Span::styled(rest.to_string(), Style::default().fg(s.text)),
            ])
        })
        .collect();
    Paragraph::new(text).block(block).render(r, buf);
}

/// The too-small screen: what the size is and what is needed.
fn too_small(app: &App, area: Rect, buf: &mut Buffer) {
    let s = &app.theme.slots;
    let text = vec![
        Line::from(Span::styled(
            "Terminal too small",
            Style::default().fg(s.warning).add_modifier(Modifier::BOLD),
        )),
        Line::from(Span::styled(
            format!(
                "{}×{} cells; smfcouple needs at least {}×{}.",
                area.width, area.height, MIN_SIZE.0, MIN_SIZE.1
            ),
            Style::default().fg(s.text),
        )),
        Line::from(Span::styled(
            "Enlarge the window, or press q to quit.",
            Style::default().fg(s.muted),
        )),
    ];
    Clear.render(area, buf);
    Paragraph::new(text)
        .wrap(Wrap { trim: true })
        .render(area, buf);
}
