//! The acquisition-image widget: writes the camera frame straight into a
//! ratatui `Buffer` as half-block or braille cells, with overlays.
//!
//! - Half-block (default): '▀' with fg = upper pixel and bg = lower pixel,
//!   1×2 dots per cell; in most fonts the dots are square.
//! - Braille: U+2800 + dot bits, 2×4 dots per cell, one colour per cell
//!   (the brightest lit dot's). A dot is lit when its display value passes
//!   a threshold, or an ordered (Bayer) dither pattern for extended light.
//!   Unlit cells are blank, so a dark noisy background costs little on the
//!   wire: the low-bandwidth mode.
//! - With [`ColorDepth::Mono`] (NO_COLOR, `TERM=dumb`) half-block cells
//!   become shade glyphs (' ░▒▓█') and overlays are drawn as half-block
//!   glyphs; with [`ColorDepth::Ansi8`] the same, the overlays in colour.
//!
//! Orientation: by default the image is shown as ds9 shows FITS data,
//! **y up**: image row 0 (FITS row 1) is at the bottom of the view.
//! [`Viewport::y_up`] = false puts row 0 at the top (array order).
//!
//! Zoom is in dots per image pixel: ≥ 1 magnifies (nearest pixel), < 1
//! bins (mean or max over the pixels under each dot). The pan point
//! [`Viewport::center`] is the image position shown at the centre of the
//! widget. [`ViewMap`] converts image pixels to cells and back, the latter
//! for mouse clicks and the pointer's pixel readout.
//!
//! [`ColorBar`] is the legend beside it: the colormap from the low to the
//! high display limit through the stretch, the limits written in ADU.

use crate::colormap::{ColorDepth, ColorLut};
use crate::overlay::{Mark, OverlayColors};
use crate::stretch::LevelMap;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier};
use ratatui::widgets::{StatefulWidget, Widget};
use smfcouple_core::frame::{Image, Point};

/// How image pixels become terminal cells.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RenderMode {
    /// 1×2 dots per cell, full colour: the default.
    HalfBlock,
    /// 2×4 dots per cell, one colour per cell: low bandwidth.
    Braille(Dither),
}

/// Default number of display levels (colours per colormap).
pub const DEFAULT_LEVELS: u8 = 24;

/// Default [`DotMemory`] deadband, in levels, for live views: with the
/// defaults (zscale, 24 levels) a new noisy 256×256 frame fitted into
/// 160×48 half-block cells costs about 15 KB on average (31 KB at most
/// over ten frames), where an exact redraw costs about 145 KB; see
/// [`crate::bandwidth`].
pub const DEFAULT_DEADBAND: u8 = 3;

impl RenderMode {
    /// Braille with the default threshold: 0.6 of the display range, about
    /// 2.5σ above the sky with zscale limits, so sky noise stays dark and
    /// the stars show.
    pub const BRAILLE: RenderMode = RenderMode::Braille(Dither::Threshold(0.6));

    /// Dots per cell, (across, down).
    pub fn dots_per_cell(self) -> (u16, u16) {
        match self {
            RenderMode::HalfBlock => (1, 2),
            RenderMode::Braille(_) => (2, 4),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            RenderMode::HalfBlock => "half-block",
            RenderMode::Braille(_) => "braille",
        }
    }
}

/// When a braille dot is lit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Dither {
    /// Lit when the normalized display value is at least this (0..1).
    Threshold(f32),
    /// Lit when the value exceeds a 2×4 Bayer-matrix threshold.
    Ordered,
}

/// How pixels are combined when a dot covers several (zoom < 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Binning {
    Mean,
    /// Keeps single hot or undersampled pixels visible.
    Max,
}

/// Zoom, pan and orientation of the view.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Viewport {
    /// Dots per image pixel.
    pub zoom: f64,
    /// Image position at the centre of the widget, pixels.
    pub center: Point,
    /// ds9 orientation (row 0 at the bottom) when true, the default.
    pub y_up: bool,
    pub binning: Binning,
}

impl Viewport {
    /// The smallest zoom drawn (1/64: a 16k-pixel image in 256 dots).
    pub const MIN_ZOOM: f64 = 1.0 / 64.0;
    /// The largest zoom drawn (64 dots per pixel).
    pub const MAX_ZOOM: f64 = 64.0;

    /// Zoom 1 centred on an `nx`×`ny` image, ds9 orientation.
    pub fn centered(nx: usize, ny: usize) -> Self {
        Self {
            zoom: 1.0,
            center: Point::new((nx as f64 - 1.0) / 2.0, (ny as f64 - 1.0) / 2.0),
            y_up: true,
            binning: Binning::Mean,
        }
    }

    /// Zoom by `factor` keeping image position `anchor` where it is on
    /// screen (the pan point moves towards it), e.g. a mouse-wheel zoom at
    /// the pointer. The zoom stays within the drawable range.
    pub fn zoom_about(&mut self, factor: f64, anchor: Point) {
        if !(factor.is_finite() && factor > 0.0) {
            return;
        }
        let old = self.zoom;
        let new = (old * factor).clamp(Self::MIN_ZOOM, Self::MAX_ZOOM);
        // anchor − centre scales by old/new so the anchor keeps its dot.
        let k = old / new;
        self.center = anchor + (self.center - anchor) * k;
        self.zoom = new;
    }

    /// The next zoom step up (×2; powers of two keep pixels on whole dots).
    pub fn zoom_in(&mut self) {
        self.zoom_about(2.0, self.center);
    }

    /// The next zoom step down (÷2).
    pub fn zoom_out(&mut self) {
        self.zoom_about(0.5, self.center);
    }

    /// Pan by a number of terminal cells, right and down on screen (the
    /// arrow keys), whatever the orientation.
    pub fn pan_cells(&mut self, right: i32, down: i32, mode: RenderMode) {
        let (dx, dy) = mode.dots_per_cell();
        self.center.x += right as f64 * dx as f64 / self.zoom;
        let dy_img = down as f64 * dy as f64 / self.zoom;
        self.center.y += if self.y_up { -dy_img } else { dy_img };
    }

    /// The largest zoom at which the whole image fits the area.
    pub fn fit(nx: usize, ny: usize, area: Rect, mode: RenderMode) -> Self {
        let (dx, dy) = mode.dots_per_cell();
        let w = (area.width * dx) as f64;
        let h = (area.height * dy) as f64;
        let zoom = (w / nx.max(1) as f64).min(h / ny.max(1) as f64);
        Self {
            zoom: if zoom > 0.0 { zoom } else { 1.0 },
            ..Self::centered(nx, ny)
        }
    }
}

/// The mapping between image pixels, dots and terminal cells for one
/// widget area. Dot `(i, j)` is column `i`, row `j` from the top-left of
/// the area and spans the continuous range `i..i+1`, `j..j+1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewMap {
    pub area: Rect,
    pub mode: RenderMode,
    pub view: Viewport,
    /// Image size (columns, rows).
    pub image_size: (usize, usize),
}

impl ViewMap {
    /// The mapping for `view` in `area`. The zoom is clamped to
    /// [`Viewport::MIN_ZOOM`]..=[`Viewport::MAX_ZOOM`] and a non-finite pan
    /// point is replaced by the image centre, so any input gives a usable
    /// view.
    pub fn new(
        area: Rect,
        mode: RenderMode,
        mut view: Viewport,
        image_size: (usize, usize),
    ) -> Self {
        view.zoom = if view.zoom.is_finite() {
            view.zoom.clamp(Viewport::MIN_ZOOM, Viewport::MAX_ZOOM)
        } else {
            1.0
        };
        if !(view.center.x.is_finite() && view.center.y.is_finite()) {
            view.center = Viewport::centered(image_size.0, image_size.1).center;
        }
        Self {
            area,
            mode,
            view,
            image_size,
        }
    }

    /// Width and height of the dot grid.
    pub fn dot_size(&self) -> (usize, usize) {
        let (dx, dy) = self.mode.dots_per_cell();
        (
            self.area.width as usize * dx as usize,
            self.area.height as usize * dy as usize,
        )
    }

    /// Image position of a continuous dot coordinate.
    pub fn dot_to_image(&self, u: f64, v: f64) -> Point {
        let (w, h) = self.dot_size();
        let z = self.view.zoom;
        let x = self.view.center.x + (u - w as f64 / 2.0) / z;
        let dy = (v - h as f64 / 2.0) / z;
        let y = if self.view.y_up {
            self.view.center.y - dy
        } else {
            self.view.center.y + dy
        };
        Point::new(x, y)
    }

    /// Continuous dot coordinate of an image position (inverse of
    /// [`ViewMap::dot_to_image`]). A pixel centre maps to a dot centre
    /// whenever the zoom is an integer.
    pub fn image_to_dot(&self, p: Point) -> (f64, f64) {
        let (w, h) = self.dot_size();
        let z = self.view.zoom;
        let u = (p.x - self.view.center.x) * z + w as f64 / 2.0;
        let dy = (p.y - self.view.center.y) * z;
        let v = if self.view.y_up { -dy } else { dy } + h as f64 / 2.0;
        (u, v)
    }

    /// The terminal cell (absolute column, row) showing image position `p`,
    /// or `None` when it is outside the widget.
    pub fn image_to_cell(&self, p: Point) -> Option<(u16, u16)> {
        let (u, v) = self.image_to_dot(p);
        let (dx, dy) = self.mode.dots_per_cell();
        let (c, r) = ((u / dx as f64).floor(), (v / dy as f64).floor());
        if c < 0.0 || r < 0.0 || c >= self.area.width as f64 || r >= self.area.height as f64 {
            return None;
        }
        Some((self.area.x + c as u16, self.area.y + r as u16))
    }

    /// The image position at the centre of terminal cell (`col`, `row`)
    /// (absolute coordinates, as mouse events report them), or `None` when
    /// the cell is outside the widget or shows no part of the image. A cell
    /// on the image's edge gives its centre clamped to the image.
    pub fn cell_to_image(&self, col: u16, row: u16) -> Option<Point> {
        if col < self.area.x
            || row < self.area.y
            || col >= self.area.x + self.area.width
            || row >= self.area.y + self.area.height
        {
            return None;
        }
        let (dx, dy) = self.mode.dots_per_cell();
        let u = ((col - self.area.x) as f64 + 0.5) * dx as f64;
        let v = ((row - self.area.y) as f64 + 0.5) * dy as f64;
        let p = self.dot_to_image(u, v);
        // Half the cell's extent in image pixels.
        let (hx, hy) = (
            0.5 * dx as f64 / self.view.zoom,
            0.5 * dy as f64 / self.view.zoom,
        );
        let (nx, ny) = (self.image_size.0 as f64, self.image_size.1 as f64);
        let overlaps =
            p.x + hx > -0.5 && p.x - hx < nx - 0.5 && p.y + hy > -0.5 && p.y - hy < ny - 0.5;
        overlaps.then(|| Point::new(p.x.clamp(-0.5, nx - 0.5), p.y.clamp(-0.5, ny - 0.5)))
    }

    /// The image pixel (column, row) under terminal cell (`col`, `row`):
    /// the one nearest the cell's centre ([`ViewMap::cell_to_image`]), or
    /// `None` when the cell shows no part of the image. A half-block cell
    /// shows two pixel rows at zoom 1 and more when binned: the pixel is
    /// one of them.
    pub fn cell_to_pixel(&self, col: u16, row: u16) -> Option<(usize, usize)> {
        let p = self.cell_to_image(col, row)?;
        let (nx, ny) = self.image_size;
        if nx == 0 || ny == 0 {
            return None;
        }
        let px = |v: f64, n: usize| v.round().clamp(0.0, (n - 1) as f64) as usize;
        Some((px(p.x, nx), px(p.y, ny)))
    }

    /// For each dot column (or row), the range of image pixels it samples;
    /// empty when it falls outside the image.
    fn pixel_ranges(&self, n_dots: usize, n_pix: usize, axis_y: bool) -> Vec<(usize, usize)> {
        let z = self.view.zoom;
        let half = 0.5 / z;
        (0..n_dots)
            .map(|d| {
                let c = d as f64 + 0.5;
                let p = if axis_y {
                    self.dot_to_image(0.5, c).y
                } else {
                    self.dot_to_image(c, 0.5).x
                };
                let (lo, hi) = if z >= 1.0 {
                    let k = p.round();
                    (k, k + 1.0)
                } else {
                    // Pixels whose centres fall under the dot's footprint.
                    ((p - half).ceil(), (p + half).ceil())
                };
                let lo = lo.max(0.0);
                let hi = hi.min(n_pix as f64);
                if hi <= lo {
                    (0, 0)
                } else {
                    (lo as usize, hi as usize)
                }
            })
            .collect()
    }
}

/// What the previous draw showed, for conditional replenishment: a dot
/// keeps its displayed level until the new frame's level differs from it
/// by more than `deadband` levels. Sky noise then stops repainting every
/// cell each frame (the terminal diff sends nothing for a cell that did
/// not change) while stars, moves and real changes come through at once.
/// The memory is cleared whenever the area, mode, zoom, pan, orientation,
/// stretch or number of levels changes (call [`DotMemory::clear`] after
/// anything else that should repaint exactly, e.g. new fixed limits).
/// `deadband = 0` shows every frame exactly.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DotMemory {
    pub deadband: u8,
    key: Option<MemoryKey>,
    shown: Vec<u8>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct MemoryKey {
    area: Rect,
    mode: RenderMode,
    zoom: f64,
    center: Point,
    y_up: bool,
    levels: u8,
    stretch: &'static str,
}

impl DotMemory {
    pub fn new(deadband: u8) -> Self {
        Self {
            deadband,
            ..Self::default()
        }
    }

    /// Forget what was shown (the next draw is exact).
    pub fn clear(&mut self) {
        self.key = None;
        self.shown.clear();
    }

    /// Replace `lv` by the remembered levels where the change is within
    /// the deadband, and remember the result.
    fn apply(&mut self, key: MemoryKey, lv: &mut [u8]) {
        if self.key != Some(key) || self.shown.len() != lv.len() {
            self.key = Some(key);
            self.shown = lv.to_vec();
            return;
        }
        let d = self.deadband;
        for (new, old) in lv.iter_mut().zip(self.shown.iter_mut()) {
            let special = *new >= LevelMap::MAX_LEVELS || *old >= LevelMap::MAX_LEVELS;
            if !special && new.abs_diff(*old) <= d {
                *new = *old;
            } else {
                *old = *new;
            }
        }
    }
}

/// The level given to dots outside the image (drawn as background).
const OUTSIDE: u8 = u8::MAX;

/// The image widget. Build one per draw; it borrows everything.
#[derive(Clone, Copy, Debug)]
pub struct ImageView<'a> {
    pub image: &'a Image,
    /// Display quantization for this frame (limits and stretch).
    pub levels: &'a LevelMap,
    /// One colour per level (resampled if its size differs from the
    /// number of levels).
    pub lut: &'a ColorLut,
    pub view: Viewport,
    pub mode: RenderMode,
    pub marks: &'a [Mark],
    pub colors: OverlayColors,
}

/// 2×4 Bayer thresholds for ordered braille dither, `[row][col]`.
const BAYER_2X4: [[f32; 2]; 4] = [
    [0.5 / 8.0, 4.5 / 8.0],
    [6.5 / 8.0, 2.5 / 8.0],
    [1.5 / 8.0, 5.5 / 8.0],
    [7.5 / 8.0, 3.5 / 8.0],
];

/// Braille dot bits, `[row][col]` (Unicode dot numbering 1-8).
const BRAILLE_BITS: [[u8; 2]; 4] = [[0x01, 0x08], [0x02, 0x10], [0x04, 0x20], [0x40, 0x80]];

const SHADES: [&str; 5] = [" ", "░", "▒", "▓", "█"];

impl<'a> ImageView<'a> {
    pub fn new(
        image: &'a Image,
        levels: &'a LevelMap,
        lut: &'a ColorLut,
        view: Viewport,
        mode: RenderMode,
    ) -> Self {
        Self {
            image,
            levels,
            lut,
            view,
            mode,
            marks: &[],
            colors: OverlayColors::default(),
        }
    }

    pub fn marks(mut self, marks: &'a [Mark]) -> Self {
        self.marks = marks;
        self
    }

    pub fn colors(mut self, colors: OverlayColors) -> Self {
        self.colors = colors;
        self
    }

    /// The pixel ↔ cell mapping this widget uses in `area`.
    pub fn map(&self, area: Rect) -> ViewMap {
        ViewMap::new(
            area,
            self.mode,
            self.view,
            (self.image.ncols(), self.image.nrows()),
        )
    }

    /// Display level of every dot, row-major (`OUTSIDE` off the image).
    fn dot_levels(&self, map: &ViewMap) -> Vec<u8> {
        let (w, h) = map.dot_size();
        let (ny, nx) = self.image.dim();
        let xs = map.pixel_ranges(w, nx, false);
        let ys = map.pixel_ranges(h, ny, true);
        let mut out = vec![OUTSIDE; w * h];
        let std = self.image.as_standard_layout();
        let Some(data) = std.as_slice() else {
            return out;
        };
        if map.view.zoom >= 1.0 {
            // Each dot shows one pixel; neighbouring dots often show the same
            // one, so look each level up once per run.
            for j in 0..h {
                let (y0, y1) = ys[j];
                if y1 == y0 {
                    continue;
                }
                if j > 0 && ys[j - 1] == ys[j] {
                    out.copy_within((j - 1) * w..j * w, j * w);
                    continue;
                }
                let row = &data[y0 * nx..(y0 + 1) * nx];
                let row_out = &mut out[j * w..(j + 1) * w];
                let mut last = (usize::MAX, OUTSIDE);
                for (o, &(x0, x1)) in row_out.iter_mut().zip(&xs) {
                    if x1 == x0 {
                        continue;
                    }
                    if last.0 != x0 {
                        last = (x0, self.levels.level(row[x0]));
                    }
                    *o = last.1;
                }
            }
            return out;
        }
        // Binning: accumulate every image row under a dot row, per dot column.
        let mut sum = vec![0.0f32; w];
        let mut count = vec![0u32; w];
        let mut max = vec![f32::NEG_INFINITY; w];
        for j in 0..h {
            let (y0, y1) = ys[j];
            if y1 == y0 {
                continue;
            }
            sum.fill(0.0);
            count.fill(0);
            max.fill(f32::NEG_INFINITY);
            for y in y0..y1 {
                let row = &data[y * nx..(y + 1) * nx];
                for (i, &(x0, x1)) in xs.iter().enumerate() {
                    for &v in &row[x0..x1] {
                        if !v.is_nan() {
                            sum[i] += v;
                            count[i] += 1;
                            max[i] = max[i].max(v);
                        }
                    }
                }
            }
            let row_out = &mut out[j * w..(j + 1) * w];
            for (i, o) in row_out.iter_mut().enumerate() {
                let (x0, x1) = xs[i];
                if x1 == x0 {
                    continue;
                }
                let v = match (count[i], self.view.binning) {
                    (0, _) => f32::NAN,
                    (n, Binning::Mean) => sum[i] / n as f32,
                    (_, Binning::Max) => max[i],
                };
                *o = self.levels.level(v);
            }
        }
        out
    }

    /// Overlay layer: for each dot, 0 or 1 + index of the mark drawn there
    /// (later marks over earlier ones).
    fn overlay_layer(&self, map: &ViewMap) -> Vec<u16> {
        let (w, h) = map.dot_size();
        let mut layer = vec![0u16; w * h];
        let mut dots = Vec::new();
        for (k, mark) in self.marks.iter().enumerate() {
            if !(mark.at.x.is_finite() && mark.at.y.is_finite()) {
                continue;
            }
            let (cu, cv) = map.image_to_dot(mark.at);
            dots.clear();
            mark.dots(cu, cv, map.view.zoom, &mut dots);
            for &(i, j) in &dots {
                if i >= 0 && j >= 0 && (i as usize) < w && (j as usize) < h {
                    layer[j as usize * w + i as usize] = (k + 1).min(u16::MAX as usize) as u16;
                }
            }
        }
        layer
    }

    /// The colour of every level, plus the background for NaN and off-image
    /// dots ([`palette`]).
    fn palette(&self) -> [Color; 256] {
        palette(self.levels, self.lut, self.colors.background)
    }

    fn render_half_block(&self, map: &ViewMap, buf: &mut Buffer, lv: &[u8], ov: &[u16]) {
        let area = map.area;
        let (w, _) = map.dot_size();
        let mono = self.lut.depth().glyph_shades();
        let n1 = (self.levels.levels() - 1) as f32;
        let pal = self.palette();
        let buf_w = buf.area.width as usize;
        let (bx, by) = (
            (area.x - buf.area.x) as usize,
            (area.y - buf.area.y) as usize,
        );
        for r in 0..area.height as usize {
            let start = (by + r) * buf_w + bx;
            let cells = &mut buf.content[start..start + area.width as usize];
            let (upper, lower) = (&lv[2 * r * w..], &lv[(2 * r + 1) * w..]);
            let (ov_u, ov_l) = (&ov[2 * r * w..], &ov[(2 * r + 1) * w..]);
            for (c, cell) in cells.iter_mut().enumerate() {
                let (mu, ml) = (ov_u[c], ov_l[c]);
                cell.modifier = Modifier::empty();
                if mono {
                    // 8 colours: the overlays keep theirs over the shades.
                    let mark = mu.max(ml);
                    let fg = if mark > 0 && self.lut.depth() != ColorDepth::Mono {
                        self.colors.role(self.marks[mark as usize - 1].role)
                    } else {
                        Color::Reset
                    };
                    cell.set_fg(fg).set_bg(Color::Reset);
                    let sym = match (mu > 0, ml > 0) {
                        (true, true) => "█",
                        (true, false) => "▀",
                        (false, true) => "▄",
                        (false, false) => {
                            let val = |l: u8| {
                                if l >= LevelMap::MAX_LEVELS {
                                    0.0
                                } else {
                                    l as f32 / n1
                                }
                            };
                            let m = 0.5 * (val(upper[c]) + val(lower[c]));
                            SHADES[((m * 4.0).round() as usize).min(4)]
                        }
                    };
                    cell.set_symbol(sym);
                    continue;
                }
                let fg = if mu > 0 {
                    self.colors.role(self.marks[mu as usize - 1].role)
                } else {
                    pal[upper[c] as usize]
                };
                let bg = if ml > 0 {
                    self.colors.role(self.marks[ml as usize - 1].role)
                } else {
                    pal[lower[c] as usize]
                };
                // The terminal's own colours cannot be asked for as the
                // upper half's foreground: a background of `Reset` (off the
                // image, the margins) would show in the default foreground,
                // bright bars beside the image. Such halves are drawn as
                // the terminal's background instead.
                let (sym, fg, bg) = match (fg == Color::Reset, bg == Color::Reset) {
                    (false, _) => ("▀", fg, bg),
                    (true, false) => ("▄", bg, Color::Reset),
                    (true, true) => (" ", Color::Reset, Color::Reset),
                };
                if cell.symbol() != sym {
                    cell.set_symbol(sym);
                }
                cell.fg = fg;
                cell.bg = bg;
            }
        }
    }

    fn render_braille(
        &self,
        map: &ViewMap,
        buf: &mut Buffer,
        lv: &[u8],
        ov: &[u16],
        dither: Dither,
    ) {
        let area = map.area;
        let (w, _) = map.dot_size();
        let n1 = (self.levels.levels() - 1) as f32;
        let mono = self.lut.depth().glyph_shades();
        let pal = self.palette();
        // Lit-dot decision per level, once per draw.
        let nl = self.levels.levels() as usize;
        let lit_at = |dj: usize, di: usize| -> Vec<bool> {
            (0..nl)
                .map(|l| {
                    let v = l as f32 / n1;
                    match dither {
                        Dither::Threshold(t) => v >= t,
                        Dither::Ordered => v > BAYER_2X4[dj][di],
                    }
                })
                .collect()
        };
        // For each level, the braille bits of the dot positions it lights.
        let mut lit_mask = vec![0u8; nl];
        for (dj, bit_row) in BRAILLE_BITS.iter().enumerate() {
            for (di, &bit) in bit_row.iter().enumerate() {
                for (m, lit) in lit_mask.iter_mut().zip(lit_at(dj, di)) {
                    if lit {
                        *m |= bit;
                    }
                }
            }
        }
        let buf_w = buf.area.width as usize;
        let (bx, by) = (
            (area.x - buf.area.x) as usize,
            (area.y - buf.area.y) as usize,
        );
        for r in 0..area.height as usize {
            let start = (by + r) * buf_w + bx;
            let cells = &mut buf.content[start..start + area.width as usize];
            let lv_rows: [&[u8]; 4] =
                std::array::from_fn(|dj| &lv[(4 * r + dj) * w..(4 * r + dj + 1) * w]);
            let ov_rows: [&[u16]; 4] =
                std::array::from_fn(|dj| &ov[(4 * r + dj) * w..(4 * r + dj + 1) * w]);
            for (c, cell) in cells.iter_mut().enumerate() {
                let (mut bits, mut obits, mut top_mark, mut brightest) = (0u8, 0u8, 0u16, 0u8);
                for (dj, bit_row) in BRAILLE_BITS.iter().enumerate() {
                    let (lrow, orow) = (
                        &lv_rows[dj][2 * c..2 * c + 2],
                        &ov_rows[dj][2 * c..2 * c + 2],
                    );
                    for di in 0..2 {
                        let bit = bit_row[di];
                        let o = orow[di];
                        if o > 0 {
                            obits |= bit;
                            top_mark = top_mark.max(o);
                        }
                        let l = lrow[di] as usize;
                        if l < nl && lit_mask[l] & bit != 0 {
                            bits |= bit;
                            brightest = brightest.max(l as u8);
                        }
                    }
                }
                cell.set_bg(self.colors.background);
                cell.modifier = Modifier::empty();
                if obits != 0 {
                    let role = self.marks[top_mark as usize - 1].role;
                    // The selection ring also stands out without colour.
                    if role == crate::overlay::Role::Selection {
                        cell.modifier = Modifier::BOLD;
                    }
                    let fg = if self.lut.depth() == ColorDepth::Mono {
                        Color::Reset
                    } else {
                        self.colors.role(role)
                    };
                    cell.set_char(braille(obits)).set_fg(fg);
                } else if bits != 0 {
                    let fg = if mono {
                        Color::Reset
                    } else {
                        pal[brightest as usize]
                    };
                    cell.set_char(braille(bits)).set_fg(fg);
                } else {
                    cell.set_symbol(" ").set_fg(Color::Reset);
                }
            }
        }
    }

    /// Labels in their role colour, beside their marks: right of the mark
    /// (and of a selection ring), else left, else on the row above or
    /// below. No label covers another (one free cell between them on a
    /// row); a label with no free place is left out, and marks earlier in
    /// the list (the brightest candidates) are placed first.
    fn render_labels(&self, map: &ViewMap, buf: &mut Buffer) {
        let (dx, dy) = self.mode.dots_per_cell();
        let area = map.area;
        // Placed labels: (row, first column, last column).
        let mut taken: Vec<(i64, i64, i64)> = Vec::new();
        for mark in self.marks {
            let Some(label) = &mark.label else { continue };
            if !(mark.at.x.is_finite() && mark.at.y.is_finite()) {
                continue;
            }
            let (cu, cv) = map.image_to_dot(mark.at);
            let reach = mark.extent_dots(map.view.zoom) + 4.0;
            let len = label.chars().count() as i64;
            let right = ((cu + reach) / dx as f64).ceil();
            let left = ((cu - reach) / dx as f64).floor() - len as f64 + 1.0;
            let row = (cv / dy as f64).floor();
            let beside = (cu / dx as f64).floor();
            let above = ((cv - reach) / dy as f64).floor();
            let below = ((cv + reach) / dy as f64).ceil();
            let places = [
                (row, right),
                (row, left),
                (above, beside),
                (below, beside),
                (above, right),
                (below, right),
                (above, left),
                (below, left),
            ];
            let fits = |(r, c): (f64, f64)| {
                if !(r.is_finite() && c.is_finite()) {
                    return None;
                }
                let (r, c) = (r as i64, c as i64);
                let inside = r >= 0
                    && r < i64::from(area.height)
                    && c >= 0
                    && c + len <= i64::from(area.width);
                let free = taken
                    .iter()
                    .all(|&(tr, a, b)| tr != r || c + len < a || c > b + 1);
                (inside && free).then_some((r, c))
            };
            let Some((r, c)) = places.into_iter().find_map(fits) else {
                continue;
            };
            taken.push((r, c, c + len - 1));
            let fg = if self.lut.depth() == ColorDepth::Mono {
                Color::Reset
            } else {
                self.colors.role(mark.role)
            };
            for (k, ch) in label.chars().enumerate() {
                let col = c as usize + k;
                if let Some(cell) = buf.cell_mut((area.x + col as u16, area.y + r as u16)) {
                    cell.set_char(ch)
                        .set_fg(fg)
                        .set_bg(self.colors.background)
                        .modifier = Modifier::BOLD;
                }
            }
        }
    }
}

/// The colour of every level of `levels`, plus `background` for NaN and
/// off-image dots, indexed by level (any index past the levels is
/// background). A table with a different number of colours than levels is
/// resampled.
fn palette(levels: &LevelMap, lut: &ColorLut, background: Color) -> [Color; 256] {
    let mut pal = [background; 256];
    let n = levels.levels() as usize;
    let m = lut.len();
    for (l, p) in pal.iter_mut().enumerate().take(n) {
        if m > 0 {
            let k = if m == n {
                l
            } else {
                (l * (m - 1) + (n - 1) / 2) / (n - 1)
            };
            *p = lut.get(k as u8);
        }
    }
    pal
}

/// An ADU value as the colour bar and the readout write it: one decimal,
/// exponent form past a million, "NaN" for a blank pixel.
pub fn adu_label(v: f32) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v.is_finite() && v.abs() < 1e6 {
        format!("{v:.1}")
    } else {
        format!("{v:.3e}")
    }
}

/// The colour bar: one row, the low display limit in ADU on the left, the
/// high one on the right, and between them the colormap as the image
/// draws it: cell `i` of `w` shows the level of ADU `lo + i/(w − 1)·(hi −
/// lo)`, so the first cell is the colormap's first colour, the last its
/// last, and the stretch shows in how the colours run (a log stretch
/// brightens quickly). Half-block cells in any render mode (it is a
/// legend); glyph shades where the image is drawn in them.
#[derive(Clone, Copy, Debug)]
pub struct ColorBar<'a> {
    pub levels: &'a LevelMap,
    pub lut: &'a ColorLut,
    /// The labels' style.
    pub label: ratatui::style::Style,
    pub background: Color,
}

impl<'a> ColorBar<'a> {
    /// The fewest colour cells drawn between the labels; a narrower area
    /// gets the colours alone.
    pub const MIN_STRIP: u16 = 4;

    pub fn new(levels: &'a LevelMap, lut: &'a ColorLut) -> Self {
        Self {
            levels,
            lut,
            label: ratatui::style::Style::default(),
            background: Color::Reset,
        }
    }

    /// The two labels: the low limit, and the high one with its unit.
    pub fn labels(&self) -> (String, String) {
        let (lo, hi) = self.levels.limits();
        (adu_label(lo), format!("{} ADU", adu_label(hi)))
    }

    /// Where the colour cells go in `area` (its first row, between the
    /// labels when they fit).
    pub fn strip(&self, area: Rect) -> Rect {
        let (lo, hi) = self.labels();
        let (a, b) = (lo.chars().count() as u16 + 2, hi.chars().count() as u16 + 2);
        if area.width >= a + b + Self::MIN_STRIP {
            Rect::new(area.x + a, area.y, area.width - a - b, area.height.min(1))
        } else {
            Rect::new(area.x, area.y, area.width, area.height.min(1))
        }
    }

    /// The level shown in cell `i` of a strip `w` cells wide.
    pub fn level_at(&self, i: u16, w: u16) -> u8 {
        let (lo, hi) = self.levels.limits();
        let t = if w > 1 {
            i.min(w - 1) as f32 / (w - 1) as f32
        } else {
            1.0
        };
        // The ends exactly at the limits (no rounding past them).
        let v = if i == 0 {
            lo
        } else if i + 1 >= w {
            hi
        } else {
            lo + (hi - lo) * t
        };
        self.levels.level(v)
    }
}

impl Widget for &ColorBar<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let area = area.intersection(buf.area);
        if area.is_empty() {
            return;
        }
        let strip = self.strip(area);
        if strip.x > area.x {
            let (lo, hi) = self.labels();
            buf.set_string(area.x + 1, area.y, &lo, self.label);
            let hx = strip.x + strip.width + 1;
            buf.set_string(hx, area.y, &hi, self.label);
        }
        let shades = self.lut.depth().glyph_shades();
        let pal = palette(self.levels, self.lut, self.background);
        let n1 = (self.levels.levels() - 1) as f32;
        for i in 0..strip.width {
            let l = self.level_at(i, strip.width);
            let Some(cell) = buf.cell_mut((strip.x + i, strip.y)) else {
                continue;
            };
            cell.modifier = Modifier::empty();
            if shades {
                let k = ((l as f32 / n1 * 4.0).round() as usize).min(4);
                cell.set_symbol(SHADES[k])
                    .set_fg(Color::Reset)
                    .set_bg(Color::Reset);
            } else {
                let c = pal[l as usize];
                cell.set_symbol("▀").set_fg(c).set_bg(c);
            }
        }
    }
}

fn braille(bits: u8) -> char {
    char::from_u32(0x2800 + bits as u32).unwrap_or(' ')
}

impl Widget for ImageView<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        self.draw(area, buf, None);
    }
}

impl Widget for &ImageView<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        self.draw(area, buf, None);
    }
}

/// With a [`DotMemory`]: conditional replenishment against the last draw.
impl StatefulWidget for &ImageView<'_> {
    type State = DotMemory;
    fn render(self, area: Rect, buf: &mut Buffer, memory: &mut DotMemory) {
        self.draw(area, buf, Some(memory));
    }
}

impl StatefulWidget for ImageView<'_> {
    type State = DotMemory;
    fn render(self, area: Rect, buf: &mut Buffer, memory: &mut DotMemory) {
        self.draw(area, buf, Some(memory));
    }
}

impl ImageView<'_> {
    fn draw(&self, area: Rect, buf: &mut Buffer, memory: Option<&mut DotMemory>) {
        let area = area.intersection(buf.area);
        if area.is_empty() {
            return;
        }
        let map = self.map(area);
        let mut lv = self.dot_levels(&map);
        if let Some(m) = memory {
            let key = MemoryKey {
                area,
                mode: self.mode,
                zoom: map.view.zoom,
                center: map.view.center,
                y_up: self.view.y_up,
                levels: self.levels.levels(),
                stretch: self.levels.stretch().name(),
            };
            m.apply(key, &mut lv);
        }
        let ov = self.overlay_layer(&map);
        match self.mode {
            RenderMode::HalfBlock => self.render_half_block(&map, buf, &lv, &ov),
            RenderMode::Braille(d) => self.render_braille(&map, buf, &lv, &ov, d),
        }
        self.render_labels(&map, buf);
    }
}
