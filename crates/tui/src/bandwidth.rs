//! What a frame costs on the wire, and synchronized draws.
//!
//! ratatui sends only the cells that changed since the last draw, and
//! crossterm re-sends a colour only when it differs from the previous
//! cell's. [`probe`] renders two frames through a real `CrosstermBackend`
//! into a byte counter and reports the bytes of the second draw: what one
//! new camera frame costs an SSH link; [`probe_sequence`] does the same
//! over a sequence. Every draw is wrapped in a synchronized update (DEC
//! mode 2026) so slow links do not tear.
//!
//! Measured (tests/it/tui_render.rs) at 160×48 cells on noisy 256×256 frames
//! (σ = 5 ADU, three stars), zoom to fit, grey, true colour, bytes per new
//! frame, mean / max over nine frames:
//!
//! | setting                                   |   mean |    max |
//! |-------------------------------------------|-------:|-------:|
//! | half-block, zscale, defaults (deadband 3) | 14 905 | 30 640 |
//! | same, 256 colours                         | 10 590 | 21 123 |
//! | half-block, zscale, exact (deadband 0)    |143 959 |155 928 |
//! | half-block, min/max + asinh, exact        | 44 218 | 71 211 |
//! | braille, zscale, threshold 0.6, defaults  |  9 563 | 12 622 |
//! | braille, zscale, threshold 0.6, exact     | 10 856 | 14 268 |
//! | braille, zscale, ordered dither, exact    | 93 067 | 94 160 |
//!
//! A noisy sky under zscale changes nearly every cell each frame; the
//! deadband of [`DotMemory`] (keep a dot's level until it moves by more
//! than 3 of 24 levels) is what brings half-block under 60 KB.

use crate::colormap::ColorLut;
use crate::image_view::{DotMemory, ImageView, RenderMode, Viewport};
use crate::overlay::{Mark, OverlayColors};
use crate::stretch::{LevelMap, StretchParams};
use crossterm::terminal::{BeginSynchronizedUpdate, EndSynchronizedUpdate};
use ratatui::backend::{Backend, CrosstermBackend};
use ratatui::layout::Rect;
use ratatui::{Frame, Terminal, TerminalOptions, Viewport as TermViewport};
use smfcouple_core::frame::Image;
use std::io::{self, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// A writer that counts and discards what it is given; clones share the
/// count, so one clone can be handed to the terminal and the other read.
#[derive(Clone, Debug, Default)]
pub struct CountingWriter {
    bytes: Arc<AtomicU64>,
}

impl CountingWriter {
    /// Bytes written so far.
    pub fn bytes(&self) -> u64 {
        self.bytes.load(Ordering::Relaxed)
    }
}

impl Write for CountingWriter {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.bytes.fetch_add(buf.len() as u64, Ordering::Relaxed);
        Ok(buf.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// Draw one frame inside a synchronized update: the terminal shows the
/// whole frame at once. Works with any crossterm-backed terminal.
pub fn draw_synchronized<W: Write>(
    terminal: &mut Terminal<CrosstermBackend<W>>,
    render: impl FnOnce(&mut Frame),
) -> io::Result<()> {
    crossterm::queue!(terminal.backend_mut(), BeginSynchronizedUpdate)?;
    terminal.draw(render)?;
    crossterm::queue!(terminal.backend_mut(), EndSynchronizedUpdate)?;
    Backend::flush(terminal.backend_mut())
}

/// How the probe renders the frames.
#[derive(Clone, Debug)]
pub struct ProbeSetup {
    /// Terminal size, cells (columns, rows); the image fills it.
    pub size: (u16, u16),
    pub mode: RenderMode,
    pub stretch: StretchParams,
    pub lut: ColorLut,
    /// Number of display levels.
    pub levels: u8,
    /// `None`: zoom to fit the image.
    pub view: Option<Viewport>,
    pub marks: Vec<Mark>,
    /// Conditional-replenishment deadband in levels (0: exact frames).
    pub deadband: u8,
}

impl ProbeSetup {
    /// The default display settings (zscale, grey, 24 levels, deadband 3,
    /// zoom to fit, no marks) at `size` in `mode`.
    pub fn defaults(size: (u16, u16), mode: RenderMode) -> Self {
        use crate::colormap::{ColorDepth, Colormap};
        use crate::image_view::{DEFAULT_DEADBAND, DEFAULT_LEVELS};
        Self {
            size,
            mode,
            stretch: StretchParams::default(),
            lut: ColorLut::new(Colormap::Grey, DEFAULT_LEVELS, ColorDepth::TrueColor),
            levels: DEFAULT_LEVELS,
            view: None,
            marks: Vec::new(),
            deadband: DEFAULT_DEADBAND,
        }
    }
}

/// Bytes sent for each draw.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BandwidthReport {
    /// The first, full draw.
    pub first: u64,
    /// The next frame: the diff against the first.
    pub next: u64,
}

/// Render `prev` then `next` into a counting crossterm terminal and return
/// the bytes of each draw (synchronized-update brackets included).
pub fn probe(prev: &Image, next: &Image, setup: &ProbeSetup) -> io::Result<BandwidthReport> {
    let counts = probe_sequence(&[prev, next], setup)?;
    Ok(BandwidthReport {
        first: counts[0],
        next: counts[1],
    })
}

/// Render a sequence of frames into one counting terminal (one
/// [`DotMemory`] carried across them, as a live view would) and return the
/// bytes of every draw.
pub fn probe_sequence(frames: &[&Image], setup: &ProbeSetup) -> io::Result<Vec<u64>> {
    let (w, h) = setup.size;
    let area = Rect::new(0, 0, w, h);
    let counter = CountingWriter::default();
    let backend = CrosstermBackend::new(counter.clone());
    let mut term = Terminal::with_options(
        backend,
        TerminalOptions {
            viewport: TermViewport::Fixed(area),
        },
    )?;
    let mut memory = DotMemory::new(setup.deadband);
    let mut counts = Vec::with_capacity(frames.len());
    for img in frames {
        let levels = LevelMap::for_image(img, &setup.stretch, setup.levels);
        let view = setup
            .view
            .unwrap_or_else(|| Viewport::fit(img.ncols(), img.nrows(), area, setup.mode));
        let widget = ImageView::new(img, &levels, &setup.lut, view, setup.mode)
            .marks(&setup.marks)
            .colors(OverlayColors::default());
        let before = counter.bytes();
        draw_synchronized(&mut term, |f| {
            f.render_stateful_widget(widget, f.area(), &mut memory)
        })?;
        counts.push(counter.bytes() - before);
    }
    Ok(counts)
}
