//! The `h` overlay: the FITS header of the frame shown, one card a line,
//! over the screen like the `?` help (↑/↓ scroll it, `h` or Esc close it,
//! no other key passes through: [`crate::app::App`]'s key dispatch).
//!
//! A replayed frame came from a file: the overlay shows its HDU's cards
//! as the file has them, structural keys included. Reading them is the
//! terminal loop's work, not the interface state's ([`App`] stays free of
//! I/O): [`due`] says which frame's header is wanted and [`refresh`] reads
//! it; while the overlay is open it follows the frame shown. A live frame
//! has no file: the overlay shows the keys the recorder writes for it
//! ([`smfcouple_io::fits::frame_header`]: the frame layout's keys, then the
//! scene's), so what is seen is what a recording of this frame holds.
//! The data, free of the interface state, is [`crate::fits_header`]'s.

use crate::app::{App, Modal};
pub use crate::fits_header::{FileHeader, read};
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::{Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Clear, Paragraph, Widget};
use smfcouple_io::fits::{FrameLocation, HeaderCard};

/// The source whose header the open overlay needs and does not have: a
/// replayed frame's file and HDU (`None` while closed, on a live source,
/// or when the header shown is the frame's).
pub fn due(app: &App) -> Option<FrameLocation> {
    if !matches!(app.modal, Modal::Header { .. }) || app.replay.is_none() {
        return None;
    }
    let source = app.frame.as_ref()?.meta.source.as_ref()?.location()?;
    match &app.file_header {
        Some(h) if &h.source == source => None,
        _ => Some(source.clone()),
    }
}

/// Reads the header [`due`] asks for, if any, into the state (the
/// terminal loop calls it between draws).
pub fn refresh(app: &mut App) {
    if let Some(source) = due(app) {
        app.file_header = Some(read(&source));
        app.dirty = true;
    }
}

/// What the overlay shows: its title and its cards, or a line saying why
/// there are none.
pub fn contents(app: &App) -> (String, Result<Vec<HeaderCard>, String>) {
    app.header_contents()
}

/// Lines of the overlay (cards, or the one line saying why there are
/// none).
pub fn line_count(app: &App) -> usize {
    crate::fits_header::line_count(&contents(app))
}

/// Draws the overlay over `area`, `scroll` lines scrolled past.
pub fn render(app: &App, scroll: usize, area: Rect, buf: &mut Buffer) {
    let s = &app.theme.slots;
    let (title, cards) = contents(app);
    let lines: Vec<(String, String, String)> = match cards {
        Ok(c) if !c.is_empty() => c.iter().map(HeaderCard::parts).collect(),
        Ok(_) => vec![(String::new(), "no keys".into(), String::new())],
        Err(why) => vec![(String::new(), why, String::new())],
    };
    let widest = lines
        .iter()
        .map(|(a, b, c)| a.chars().count() + b.chars().count() + c.chars().count() + 1)
        .max()
        .unwrap_or(0);
    let h = (lines.len() as u16 + 2).min(area.height);
    let rows = h.saturating_sub(2) as usize;
    let max_scroll = lines.len().saturating_sub(rows);
    let scroll = scroll.min(max_scroll);
    let title = if max_scroll > 0 {
        format!(
            " {title}: {}–{} of {} (↑/↓ scroll, h to close) ",
            scroll + 1,
            scroll + rows,
            lines.len()
        )
    } else {
        format!(" {title} (h to close) ")
    };
    let want = widest.max(title.chars().count()) + 3;
    let w = (want.min(u16::MAX as usize) as u16).min(area.width.saturating_sub(2));
    let r = Rect::new(
        area.x + (area.width - w) / 2,
        area.y + (area.height - h) / 2,
        w,
        h,
    );
    Clear.render(r, buf);
    let block = Block::default()
        .borders(Borders::ALL)
        .border_style(Style::default().fg(s.selection))
        .title(Span::styled(title, Style::default().fg(s.selection)));
    let text: Vec<Line> = lines
        .into_iter()
        .skip(scroll)
        .map(|(name, value, comment)| {
            Line::from(vec![
                Span::styled(
                    format!(" {name}"),
                    Style::default()
                        .fg(s.selection)
                        .add_modifier(Modifier::BOLD),
                ),
                Span::styled(value, Style::default().fg(s.text)),
                Span::styled(comment, Style::default().fg(s.muted)),
            ])
        })
        .collect();
    Paragraph::new(text).block(block).render(r, buf);
}
