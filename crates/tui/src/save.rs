//! Saving what the observer sees (`S`), for the night log or a report:
//! the screen as text with its colours (ANSI escape sequences,
//! `screen_NNNNN.ans`, shown again by `cat` or `less -R`), the screen as
//! a picture (`screen_NNNNN.png`, one block of pixels per cell) and the
//! frame shown as FITS (`frame_NNNNN.fits`, with the keys a recording
//! gives it), NNNNN being its frame number. A name already taken gets
//! `_1`, `_2`, … (the same for all three), so nothing is overwritten.
//!
//! The interface state only asks for it ([`crate::app::Request::Save`]);
//! the terminal loop calls [`save`], which draws the screen afresh from the
//! state into a buffer of the terminal's size and writes the files.
//!
//! In the picture each cell is its background with its glyph in its
//! foreground colour, drawn with the embedded DejaVu Sans Mono. Block
//! elements are drawn as rectangles, not glyphs, since they are the image:
//! a half-block `▀` cell is its upper half in the foreground colour and
//! its lower half in the background colour; braille cells are their dots;
//! box-drawing lines join from cell to cell.

use crate::app::App;
use crate::colormap::{ANSI16, xterm256_rgb};
use crate::layout;
use plotters::prelude::*;
use plotters::style::Color as _;
use plotters::style::FontStyle;
use ratatui::buffer::{Buffer, Cell};
use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier};
use smfcouple_core::acquire::Level;
use smfcouple_io::fits::{FitsError, WriteOptions, writable_keys, write_frame};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Once;

/// Pixels per terminal cell in the picture, (across, down).
pub const CELL_PX: (u32, u32) = (8, 16);

/// The font family the picture's glyphs are drawn in.
const FONT: &str = "smfcouple-mono";

/// Why a file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum SaveError {
    #[error("no frame to save yet")]
    NoFrame,
    #[error("{path}: cannot write: {reason}")]
    Write { path: String, reason: String },
    #[error("{path}: cannot draw the figure: {reason}")]
    Picture { path: String, reason: String },
    #[error(transparent)]
    Fits(#[from] FitsError),
}

/// The three files of one save.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SavePaths {
    pub ansi: PathBuf,
    pub png: PathBuf,
    pub fits: PathBuf,
}

/// The first free set of names in `dir` for frame `index`.
pub fn free_paths(dir: &Path, index: u64) -> SavePaths {
    let paths = |suffix: String| SavePaths {
        ansi: dir.join(format!("screen_{index:05}{suffix}.ans")),
        png: dir.join(format!("screen_{index:05}{suffix}.png")),
        fits: dir.join(format!("frame_{index:05}{suffix}.fits")),
    };
    let taken = |p: &SavePaths| p.ansi.exists() || p.png.exists() || p.fits.exists();
    let mut n = 0u32;
    loop {
        let p = paths(if n == 0 {
            String::new()
        } else {
            format!("_{n}")
        });
        if !taken(&p) || n == u32::MAX {
            return p;
        }
        n += 1;
    }
}

/// The screen as it is drawn now, into a buffer over `area`, leaving the
/// display's own bookkeeping (what needs drawing, frames shown) as it was.
pub fn screen(app: &mut App, area: Rect) -> Buffer {
    let kept = (app.dirty, app.image_dirty, app.shown, app.last_drawn);
    let mut buf = Buffer::empty(area);
    layout::draw_buffer(app, area, &mut buf);
    (app.dirty, app.image_dirty, app.shown, app.last_drawn) = kept;
    buf
}

/// What one save wrote, and what it could not.
#[derive(Debug, Default)]
pub struct Saved {
    pub written: Vec<PathBuf>,
    pub failed: Vec<String>,
}

impl Saved {
    /// The message line's words: the files written and where, and any
    /// failure.
    pub fn message(&self, dir: &Path) -> (Level, String) {
        let names: Vec<String> = self
            .written
            .iter()
            .map(|p| {
                p.file_name()
                    .map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into())
            })
            .collect();
        let mut text = if names.is_empty() {
            "nothing saved".to_string()
        } else {
            format!("saved {} in {}", names.join(", "), dir.display())
        };
        for f in &self.failed {
            text.push_str(" · ");
            text.push_str(f);
        }
        let level = if self.failed.is_empty() {
            Level::Info
        } else {
            Level::Error
        };
        (level, text)
    }
}

/// Saves the screen (`area`, the terminal's size) and the frame shown
/// into the app's save directory (the current directory unless set),
/// creating it if needed.
pub fn save(app: &mut App, area: Rect) -> Result<Saved, SaveError> {
    let frame = app.frame.clone().ok_or(SaveError::NoFrame)?;
    let dir = app.save_dir.clone().unwrap_or_else(|| PathBuf::from("."));
    std::fs::create_dir_all(&dir).map_err(|e| SaveError::Write {
        path: dir.display().to_string(),
        reason: e.to_string(),
    })?;
    let paths = free_paths(&dir, frame.meta.index);
    let buf = screen(app, area);
    let mut saved = Saved::default();
    let mut note = |path: &Path, r: Result<(), SaveError>| match r {
        Ok(()) => saved.written.push(path.to_path_buf()),
        Err(e) => saved.failed.push(e.to_string()),
    };
    note(&paths.ansi, write_ansi(&buf, &paths.ansi));
    note(&paths.png, write_png(&buf, &paths.png, default_colors(app)));
    let opts = WriteOptions {
        extra_keys: writable_keys(&app.scene_keys),
        ..WriteOptions::default()
    };
    note(
        &paths.fits,
        write_frame(&paths.fits, &frame, &opts).map_err(SaveError::from),
    );
    Ok(saved)
}

/// The SGR parameters of a colour, as foreground (`fg`) or background.
fn sgr_color(c: Color, fg: bool, out: &mut String) {
    let base = if fg { 30 } else { 40 };
    let _ = match c {
        Color::Reset => write!(out, ";{}", base + 9),
        Color::Rgb(r, g, b) => write!(out, ";{};2;{r};{g};{b}", base + 8),
        Color::Indexed(i) => write!(out, ";{};5;{i}", base + 8),
        named => {
            let k = ANSI16.iter().position(|(n, _)| *n == named).unwrap_or(7);
            if k < 8 {
                write!(out, ";{}", base + k)
            } else {
                write!(out, ";{}", base + 60 + (k - 8))
            }
        }
    };
}

/// The escape sequence that sets a cell's style from scratch.
fn sgr(cell: &Cell) -> String {
    let mut s = String::from("\x1b[0");
    for (m, code) in [
        (Modifier::BOLD, 1),
        (Modifier::DIM, 2),
        (Modifier::ITALIC, 3),
        (Modifier::UNDERLINED, 4),
        (Modifier::REVERSED, 7),
        (Modifier::CROSSED_OUT, 9),
    ] {
        if cell.modifier.contains(m) {
            let _ = write!(s, ";{code}");
        }
    }
    sgr_color(cell.fg, true, &mut s);
    sgr_color(cell.bg, false, &mut s);
    s.push('m');
    s
}

/// The buffer as text with its colours: one line per row, a style escape
/// sequence wherever the style changes, every line ending in a reset.
pub fn buffer_ansi(buf: &Buffer) -> String {
    let a = buf.area;
    let mut out = String::with_capacity(a.area() as usize * 8);
    for y in a.y..a.y + a.height {
        let mut last: Option<String> = None;
        for x in a.x..a.x + a.width {
            let cell = &buf[(x, y)];
            let style = sgr(cell);
            if last.as_ref() != Some(&style) {
                out.push_str(&style);
                last = Some(style);
            }
            out.push_str(cell.symbol());
        }
        out.push_str("\x1b[0m\n");
    }
    out
}

/// Writes [`buffer_ansi`] to `path`.
pub fn write_ansi(buf: &Buffer, path: &Path) -> Result<(), SaveError> {
    std::fs::write(path, buffer_ansi(buf)).map_err(|e| SaveError::Write {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// The colours a terminal shows for `Reset`: (foreground, background).
pub type DefaultColors = ((u8, u8, u8), (u8, u8, u8));

/// The theme's text and background colours where they are colours, else
/// light grey on black.
pub fn default_colors(app: &App) -> DefaultColors {
    let s = &app.theme.slots;
    let fg = rgb_of(s.text, true, ((229, 229, 229), (0, 0, 0)));
    let bg = rgb_of(s.background, false, ((229, 229, 229), (0, 0, 0)));
    (fg, bg)
}

/// The RGB value of a terminal colour (`Reset` is the default colour of
/// the foreground or background).
pub fn rgb_of(c: Color, fg: bool, defaults: DefaultColors) -> (u8, u8, u8) {
    match c {
        Color::Reset => {
            if fg {
                defaults.0
            } else {
                defaults.1
            }
        }
        Color::Rgb(r, g, b) => (r, g, b),
        Color::Indexed(i) => xterm256_rgb(i).unwrap_or_else(|| ANSI16[(i % 16) as usize].1),
        named => ANSI16
            .iter()
            .find(|(n, _)| *n == named)
            .map_or(defaults.0, |(_, rgb)| *rgb),
    }
}

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded fonts are valid TrueType; a failure only leaves the
        // glyphs out.
        let _ =
            plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans_mono::regular());
        let _ = plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans_mono::bold());
    });
}

/// A cell's colours as drawn: foreground and background, swapped when
/// reversed.
fn cell_rgb(cell: &Cell, defaults: DefaultColors) -> (RGBColor, RGBColor) {
    let (mut fg, mut bg) = (
        rgb_of(cell.fg, true, defaults),
        rgb_of(cell.bg, false, defaults),
    );
    if cell.modifier.contains(Modifier::REVERSED) {
        std::mem::swap(&mut fg, &mut bg);
    }
    (RGBColor(fg.0, fg.1, fg.2), RGBColor(bg.0, bg.1, bg.2))
}

/// `a` and `b` mixed, `t` of `a`.
fn mix(a: RGBColor, b: RGBColor, t: f64) -> RGBColor {
    let m = |x: u8, y: u8| (x as f64 * t + y as f64 * (1.0 - t)).round() as u8;
    RGBColor(m(a.0, b.0), m(a.1, b.1), m(a.2, b.2))
}

/// How a cell's symbol is drawn.
enum Shape {
    Blank,
    /// Rectangles in the foreground colour: (x, y, width, height) in
    /// eighths of the cell's width and sixteenths of its height.
    Blocks(Vec<(u32, u32, u32, u32)>),
    /// The whole cell in foreground mixed into background, the fraction
    /// of foreground given (shade glyphs).
    Shade(f64),
    Glyph,
}

fn shape(symbol: &str) -> Shape {
    let mut chars = symbol.chars();
    let (Some(c), None) = (chars.next(), chars.next()) else {
        return if symbol.trim().is_empty() {
            Shape::Blank
        } else {
            Shape::Glyph
        };
    };
    match c {
        ' ' | '\u{2800}' => Shape::Blank,
        '▀' => Shape::Blocks(vec![(0, 0, 8, 8)]),
        '▄' => Shape::Blocks(vec![(0, 8, 8, 8)]),
        '█' => Shape::Blocks(vec![(0, 0, 8, 16)]),
        '▌' => Shape::Blocks(vec![(0, 0, 4, 16)]),
        '▐' => Shape::Blocks(vec![(4, 0, 4, 16)]),
        '─' | '│' | '┌' | '┐' | '└' | '┘' | '├' | '┤' | '┬' | '┴' | '┼' | '╭' | '╮' | '╰' | '╯' =>
        {
            // Light box drawing: one-pixel lines from the centre to the
            // sides named, joined across cells.
            let (up, down, left, right) = match c {
                '─' => (false, false, true, true),
                '│' => (true, true, false, false),
                '┌' | '╭' => (false, true, false, true),
                '┐' | '╮' => (false, true, true, false),
                '└' | '╰' => (true, false, false, true),
                '┘' | '╯' => (true, false, true, false),
                '├' => (true, true, false, true),
                '┤' => (true, true, true, false),
                '┬' => (false, true, true, true),
                '┴' => (true, false, true, true),
                _ => (true, true, true, true),
            };
            let mut r = Vec::new();
            if up {
                r.push((3, 0, 1, 8));
            }
            if down {
                r.push((3, 7, 1, 9));
            }
            if left {
                r.push((0, 7, 4, 1));
            }
            if right {
                r.push((3, 7, 5, 1));
            }
            Shape::Blocks(r)
        }
        '░' => Shape::Shade(0.25),
        '▒' => Shape::Shade(0.5),
        '▓' => Shape::Shade(0.75),
        '\u{2801}'..='\u{28FF}' => {
            // Dots 1-2-3-7 down the left column, 4-5-6-8 down the right.
            let bits = c as u32 - 0x2800;
            let at = [
                (0, 0),
                (0, 1),
                (0, 2),
                (1, 0),
                (1, 1),
                (1, 2),
                (0, 3),
                (1, 3),
            ];
            Shape::Blocks(
                at.iter()
                    .enumerate()
                    .filter(|(k, _)| bits & (1 << k) != 0)
                    .map(|(_, &(col, row))| (col * 4 + 1, row * 4 + 1, 2, 2))
                    .collect(),
            )
        }
        _ => Shape::Glyph,
    }
}

/// Draws the buffer into `area`, [`CELL_PX`] per cell: backgrounds and
/// blocks first, then the glyphs over them (an antialiased glyph may
/// reach a pixel into its neighbour).
fn draw_cells<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    buf: &Buffer,
    defaults: DefaultColors,
) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let (cw, ch) = (CELL_PX.0 as i32, CELL_PX.1 as i32);
    let (sx, sy) = (cw as f64 / 8.0, ch as f64 / 16.0);
    let b = buf.area;
    let mut glyphs = Vec::new();
    for y in 0..b.height {
        for x in 0..b.width {
            let cell = &buf[(b.x + x, b.y + y)];
            let (fg, bg) = cell_rgb(cell, defaults);
            let (x0, y0) = (x as i32 * cw, y as i32 * ch);
            let shape = shape(cell.symbol());
            let fill = match shape {
                Shape::Shade(t) => mix(fg, bg, t),
                _ => bg,
            };
            // The bitmap fills rectangles up to, not including, the far
            // corner.
            area.draw(&Rectangle::new(
                [(x0, y0), (x0 + cw, y0 + ch)],
                fill.filled(),
            ))
            .map_err(e)?;
            match shape {
                Shape::Blocks(rects) => {
                    for (rx, ry, rw, rh) in rects {
                        let px = |v: u32, s: f64| (v as f64 * s).round() as i32;
                        let (ax, ay) = (x0 + px(rx, sx), y0 + px(ry, sy));
                        let (bx, by) = (x0 + px(rx + rw, sx), y0 + px(ry + rh, sy));
                        area.draw(&Rectangle::new([(ax, ay), (bx, by)], fg.filled()))
                            .map_err(e)?;
                    }
                }
                Shape::Glyph => glyphs.push((x0, y0, fg, cell)),
                _ => {}
            }
        }
    }
    // DejaVu Sans Mono at this size advances 8 px a character and its
    // ascent is 0.8 of the size; the font draws with the baseline half a
    // size below the given point.
    let size = ch as f64 * 0.94;
    for (x0, y0, fg, cell) in glyphs {
        let style = if cell.modifier.contains(Modifier::BOLD) {
            FontStyle::Bold
        } else {
            FontStyle::Normal
        };
        let font = FontDesc::new(FontFamily::Name(FONT), size, style).color(&fg);
        let top = y0 + (size * 0.8 - size / 2.0).round() as i32;
        area.draw_text(cell.symbol(), &font, (x0, top)).map_err(e)?;
    }
    Ok(())
}

/// The picture's size in pixels for a buffer.
pub fn png_size(buf: &Buffer) -> (u32, u32) {
    (
        buf.area.width as u32 * CELL_PX.0,
        buf.area.height as u32 * CELL_PX.1,
    )
}

/// Writes the buffer as a PNG picture, [`CELL_PX`] per cell; `Reset`
/// colours are `defaults`.
pub fn write_png(buf: &Buffer, path: &Path, defaults: DefaultColors) -> Result<(), SaveError> {
    register_font();
    let err = |reason: String| SaveError::Picture {
        path: path.display().to_string(),
        reason,
    };
    let size = png_size(buf);
    if size.0 == 0 || size.1 == 0 {
        return Err(err("the screen has no cells".into()));
    }
    let root = BitMapBackend::new(path, size).into_drawing_area();
    draw_cells(&root, buf, defaults).map_err(err)?;
    root.present().map_err(|e| err(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn braille_dots_and_blocks() {
        let Shape::Blocks(r) = shape("▀") else {
            panic!()
        };
        assert_eq!(r, vec![(0, 0, 8, 8)]);
        // ⡇: dots 1, 2, 3 and 7, the whole left column.
        let Shape::Blocks(r) = shape("\u{2847}") else {
            panic!()
        };
        assert_eq!(r.len(), 4);
        assert!(r.iter().all(|&(x, _, _, _)| x == 1));
        assert!(matches!(shape(" "), Shape::Blank));
        assert!(matches!(shape("η"), Shape::Glyph));
    }

    #[test]
    fn escape_sequences_of_colours() {
        let mut s = String::new();
        sgr_color(Color::Rgb(1, 2, 3), true, &mut s);
        sgr_color(Color::Indexed(200), false, &mut s);
        sgr_color(Color::LightRed, true, &mut s);
        sgr_color(Color::Reset, false, &mut s);
        assert_eq!(s, ";38;2;1;2;3;48;5;200;91;49");
    }
}
