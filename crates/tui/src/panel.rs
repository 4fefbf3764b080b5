//! The side panel: the sequence state, the detection thresholds, the
//! target's filtered centroid, the fiber, the separation in pixels and MFD,
//! in a binary the companion's separation (pixels, MFD, λ/D), η and R,
//! the frame counters, and the candidate list (brightest first, with
//! brightness and radius) with the highlight and the selection.

use crate::app::{App, Modal};
use crate::driver::ReplayInfo;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Paragraph, Widget};
use smfcouple_core::acquire::Phase;

/// Lines of the status part (without the candidate list).
pub const STATUS_LINES: u16 = 10;

/// The colour the phase is written in.
pub fn phase_color(app: &App, phase: &Phase) -> Color {
    let s = &app.theme.slots;
    match phase {
        Phase::Holding => s.reference,
        Phase::Aligning | Phase::Identified => s.target,
        Phase::Safe(_) => s.warning,
        Phase::Failed(_) => s.error,
        _ => s.text,
    }
}

/// A position 0-based and as FITS counts it (from 1): `x,y FITS x+1,y+1`.
fn fmt_both(p: Option<smfcouple_core::frame::Point>) -> String {
    match p {
        Some(p) if p.x.is_finite() && p.y.is_finite() => format!(
            "{:.1},{:.1} FITS {:.1},{:.1}",
            p.x,
            p.y,
            p.x + 1.0,
            p.y + 1.0
        ),
        _ => "—".into(),
    }
}

fn fmt_num(v: f64, prec: usize) -> String {
    if v.is_finite() {
        format!("{v:.prec$}")
    } else {
        "—".into()
    }
}

/// Draw the panel into `area`.
pub fn render(app: &App, area: Rect, buf: &mut Buffer) {
    let s = &app.theme.slots;
    let label = Style::default().fg(s.muted);
    let text = Style::default().fg(s.text);
    let block = Block::default()
        .borders(Borders::ALL)
        .border_style(Style::default().fg(s.border))
        .title(Span::styled(" sequence ", text));
    let inner = block.inner(area);
    block.render(area, buf);
    let phase = app.phase();
    let kv = |k: &str, v: String, style: Style| {
        Line::from(vec![
            Span::styled(format!("{k:<9}"), label),
            Span::styled(v, style),
        ])
    };
    let mut lines = Vec::new();
    let mut state = phase.name().replace('_', " ");
    if app.paused {
        state.push_str(" (paused)");
    }
    lines.push(kv(
        "state",
        state,
        Style::default()
            .fg(phase_color(app, &phase))
            .add_modifier(Modifier::BOLD),
    ));
    if let Phase::Safe(why) | Phase::Failed(why) = &phase {
        lines.push(Line::from(Span::styled(
            format!("  {why}"),
            Style::default().fg(s.warning),
        )));
    }
    let snap = app.snapshot.as_ref();
    if let Some(r) = &app.replay {
        replay_lines(app, r, &kv, text, inner.width as usize, &mut lines);
    } else {
        let (frame, t) = snap.map_or((0, 0.0), |s| (s.frame, s.t));
        lines.push(kv(
            "frame",
            format!("{frame}  t {t:.2} s  {:.1} fps", app.stats.fps),
            text,
        ));
        // Which to believe when the picture and the figures disagree: the
        // age of what is drawn, and a warning once it is stale.
        match (app.stale_age(), app.frame_age) {
            (Some(age), _) => {
                lines.push(kv(
                    "age",
                    format!("STALE {age:.1} s"),
                    Style::default().fg(s.error).add_modifier(Modifier::BOLD),
                ));
                lines.push(Line::from(Span::styled(
                    format!("  image, η and R are {age:.1} s old"),
                    Style::default().fg(s.warning),
                )));
            }
            (None, Some(age)) => lines.push(kv("age", format!("{age:.2} s"), text)),
            (None, None) => {}
        }
        lines.push(kv(
            "frames",
            format!(
                "{} made · {} processed",
                app.stats.produced, app.stats.processed
            ),
            text,
        ));
        // The display may skip frames (never the sequence or telemetry).
        lines.push(kv(
            "display",
            format!(
                "{} shown · {} dropped",
                app.shown, app.stats.display_dropped
            ),
            text,
        ));
    }
    if let Some(sn) = snap {
        let p = &sn.params;
        let r2 = std::f64::consts::SQRT_2;
        lines.push(kv(
            "LoG ≥",
            format!(
                "{:.1} ADU  r {:.2}–{:.2} px",
                p.threshold,
                p.min_sigma * r2,
                p.max_sigma * r2
            ),
            text,
        ));
        let link = if sn.stage_link_up {
            Span::styled("up", text)
        } else {
            Span::styled(
                "DOWN",
                Style::default().fg(s.error).add_modifier(Modifier::BOLD),
            )
        };
        lines.push(Line::from(vec![
            Span::styled(format!("{:<9}", "refs"), label),
            Span::styled(if sn.refs_on { "on " } else { "off" }, text),
            Span::styled("   stage link ", label),
            link,
        ]));
        // Positions are 0-based pixels on screen; the FITS keys (FIBERX/Y)
        // and ds9 count from 1: both are shown, each named.
        for (name, p, fg) in [
            ("target", sn.target.as_ref().map(|t| t.filtered), s.target),
            ("fiber", sn.fiber, s.fiber),
        ] {
            lines.push(Line::from(vec![
                Span::styled(format!("{name:<7}"), label),
                Span::styled(fmt_both(p), Style::default().fg(fg)),
            ]));
        }
        let sep = sn.separation.unwrap_or(f64::NAN);
        lines.push(kv(
            "sep",
            format!("{} px  {} MFD", fmt_num(sep, 2), fmt_num(sep / app.mfd, 3)),
            Style::default().fg(s.plot_separation),
        ));
        // A binary: how far the companion is, in λ/D where the sampling
        // is known.
        if let Some(c) = crate::neighbour::companion_separation(app) {
            let ld = c
                .lambda_d
                .map_or(String::new(), |l| format!(" {} λ/D", fmt_num(l, 2)));
            lines.push(kv(
                "comp",
                format!("{} px {} MFD{ld}", fmt_num(c.px, 1), fmt_num(c.mfd, 2)),
                Style::default().fg(s.companion),
            ));
        }
        let row = app.last_row.as_ref();
        let g = |f: fn(&smfcouple_core::telemetry::TelemetryRow) -> f64| row.map_or(f64::NAN, f);
        lines.push(kv(
            "η  R",
            format!(
                "{}  {}  avg10 {}",
                fmt_num(g(|r| r.eta), 3),
                fmt_num(g(|r| r.r), 3),
                fmt_num(g(|r| r.r_avg10), 3)
            ),
            Style::default().fg(s.plot_r),
        ));
        let rot = g(|r| r.rotation);
        if rot.is_finite() {
            lines.push(kv("sky rot", format!("{rot:.2}°"), text));
        }
        if crate::keys::When::Loop.applies(&phase) {
            let m = &sn.maintenance;
            let doing = if m.activity == "idle" {
                m.modes.name().to_string()
            } else {
                format!("{} · {}", m.modes.name(), m.activity)
            };
            lines.push(kv("maint", doing, text));
            if m.modes != Default::default() || m.offset != Default::default() {
                lines.push(kv(
                    "offset",
                    format!("({:.2}, {:.2}) px", m.offset.x, m.offset.y),
                    text,
                ));
            }
            if let Some(r) = m.last_reading {
                let level = m.level.map_or(String::new(), |l| format!(" · {l:.3e}/s"));
                lines.push(kv("receiver", format!("{:.3e}{level}", r.counts), text));
            }
            let title = match sn.tracked_by_measurement {
                Some(true) => "references (measured)",
                Some(false) => "references (predicted)",
                None => "references",
            };
            lines.push(Line::from(Span::styled(title, label)));
            for (k, p) in sn.references.iter().flatten().enumerate() {
                lines.push(Line::from(Span::styled(
                    format!("  {}  ({:>5.1},{:>5.1})", k + 1, p.x, p.y),
                    Style::default().fg(s.reference),
                )));
            }
            let v = sn.velocity;
            lines.push(kv(
                "stage v",
                format!("({:.1}, {:.1}) px/s", v.x, v.y),
                text,
            ));
            lines.push(kv("hot px", format!("{}", sn.hot_pixels), text));
        } else {
            candidate_list(app, sn, &phase, inner.height, &mut lines);
        }
    } else {
        lines.push(Line::from(Span::styled(
            "waiting for the first frame…",
            label,
        )));
    }
    Paragraph::new(lines).render(inner, buf);
}

/// A replay's lines: position and speed, the frame's time and the header
/// keys that matter (EXPTIME, REFSON, FIBERX/FIBERY as written, 1-based),
/// and what the sequence would send on this frame.
fn replay_lines<'a>(
    app: &App,
    r: &ReplayInfo,
    kv: &dyn Fn(&str, String, Style) -> Line<'a>,
    text: Style,
    width: usize,
    lines: &mut Vec<Line<'a>>,
) {
    let play = if r.playing { "▶" } else { "❚❚" };
    let watch = match (r.watching, r.following) {
        (true, true) if r.skipped > 0 => format!("  following ({} skipped)", r.skipped),
        (true, true) => "  following".to_string(),
        (true, false) => "  watching (all)".to_string(),
        _ => String::new(),
    };
    let last = r.len.saturating_sub(1);
    let pos = match &app.modal {
        Modal::Jump(typed) => format!("goto {typed}_ (of 0–{last})"),
        _ => format!("{}/{last}  {play} {}×{watch}", r.position, r.speed),
    };
    lines.push(kv("frame", pos, text));
    if let Some((at, to)) = r.seeking {
        // Stepping back re-runs the sequence from the first frame.
        lines.push(kv(
            "seeking",
            format!("frame {to}: {at} of {} re-processed…", to + 1),
            Style::default().fg(app.theme.slots.warning),
        ));
    }
    let Some(f) = &app.frame else { return };
    let m = &f.meta;
    lines.push(kv(
        "time",
        format!("t {:.3} s  EXPTIME {:.3} s", m.t, m.exptime),
        text,
    ));
    let refson = match m.refs_on {
        Some(true) => "T",
        Some(false) => "F",
        None => "—",
    };
    let fiber = m.fiber.map_or("—".to_string(), |p| {
        format!("{:.2}/{:.2}", p.x + 1.0, p.y + 1.0)
    });
    lines.push(kv("REFSON", format!("{refson}  FIBERX/Y {fiber}"), text));
    let send = if r.would_send.is_empty() {
        "—".to_string()
    } else {
        r.would_send.join("; ")
    };
    // Wrapped under its label, not cut: every command is worth reading.
    let room = width.saturating_sub(9).max(8);
    let mut first = true;
    for chunk in wrap_words(&format!("send {send}"), room) {
        lines.push(kv(if first { "would" } else { "" }, chunk, text));
        first = false;
    }
}

/// `text` in lines of at most `width` characters, broken at spaces where
/// it can be (a word longer than a line is split).
fn wrap_words(text: &str, width: usize) -> Vec<String> {
    let width = width.max(1);
    let mut out = Vec::new();
    let mut line = String::new();
    for word in text.split(' ') {
        let mut word = word.to_string();
        loop {
            let have = line.chars().count();
            let need = word.chars().count() + usize::from(have > 0);
            if have + need <= width {
                if have > 0 {
                    line.push(' ');
                }
                line.push_str(&word);
                break;
            }
            if have > 0 {
                out.push(std::mem::take(&mut line));
                continue;
            }
            // A word longer than a line.
            let head: String = word.chars().take(width).collect();
            word = word.chars().skip(width).collect();
            out.push(head);
            if word.is_empty() {
                break;
            }
        }
    }
    if !line.is_empty() {
        out.push(line);
    }
    out
}

/// The candidate list, brightest first, scrolled to keep the highlight in
/// view.
fn candidate_list(
    app: &App,
    sn: &smfcouple_core::acquire::Snapshot,
    phase: &Phase,
    height: u16,
    lines: &mut Vec<Line<'static>>,
) {
    let s = &app.theme.slots;
    // The list's intensity is the blob's mean in its disc, not the
    // detection threshold's LoG response: named apart.
    let count = if sn.candidates_found > sn.candidates.len() {
        format!("{} of {}", sn.candidates.len(), sn.candidates_found)
    } else {
        format!("{}", sn.candidates.len())
    };
    lines.push(Line::from(Span::styled(
        format!("candidates {count:<7} mean ADU r px"),
        Style::default().fg(s.muted),
    )));
    let room = (height as usize).saturating_sub(lines.len());
    let first = app.highlight.saturating_sub(room.saturating_sub(1));
    for (k, b) in sn.candidates.iter().enumerate().skip(first).take(room) {
        let hl = k == app.highlight && crate::keys::When::Choosing.applies(phase);
        let sel = Some(k) == sn.selected && sn.target.is_some();
        let mark = match (hl, sel) {
            (true, true) => ">*",
            (true, false) => "> ",
            (false, true) => " *",
            _ => "  ",
        };
        let mut style = Style::default().fg(if sel { s.target } else { s.candidate });
        if hl {
            style = style.fg(s.selection).add_modifier(Modifier::BOLD);
        }
        lines.push(Line::from(Span::styled(
            format!(
                "{mark}{k:>2} ({:>5.1},{:>5.1}) {:>7.0} {:>4.1}",
                b.centroid.x, b.centroid.y, b.brightness, b.radius
            ),
            style,
        )));
    }
}

#[cfg(test)]
mod tests {
    use super::wrap_words;

    #[test]
    fn long_lines_wrap_at_spaces_and_nothing_is_lost() {
        let t = "send velocity (12.34, -5.67) px/s; references on; stop the stage now";
        let lines = wrap_words(t, 27);
        assert!(lines.iter().all(|l| l.chars().count() <= 27), "{lines:?}");
        assert_eq!(lines.join(" "), t);
        assert_eq!(wrap_words("abcdefghij", 4), ["abcd", "efgh", "ij"]);
    }
}
