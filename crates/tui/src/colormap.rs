//! Colormaps: normalized display values (0..1) to terminal colours.
//!
//! Viridis and inferno are tabulated here at 17 evenly spaced anchors,
//! sampled from the published matplotlib definitions (van der Walt & Smith,
//! 2015) and rounded to 8 bits, and interpolated linearly in RGB between
//! anchors; at 24 or fewer display levels the interpolation error is below
//! one 8-bit step almost everywhere.
//!
//! Terminals without true colour get the nearest entry of the xterm 256-
//! colour table (the 6×6×6 cube and the 24-step grey ramp; the 16 system
//! colours are skipped because users redefine them), or of the 16 or 8
//! ANSI colours, nearest by the CIE94 colour difference in CIELAB: a
//! plain RGB distance turns inferno's dark indigo into a brighter navy,
//! out of the colormap's order of lightness. The depth follows the
//! terminal ([`ColorDepth::detect`]).
//!
//! A [`ColorLut`] holds one colour per display level, so the widget does a
//! table lookup per pixel.

use ratatui::style::Color;

/// The colormaps the image view offers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Colormap {
    Grey,
    Viridis,
    Inferno,
    /// Black to a dim red (the night theme's: dark adaptation survives
    /// red light of low brightness).
    Red,
}

/// The brightest red of [`Colormap::Red`].
const RED_MAX: f32 = 176.0;

const VIRIDIS: [[u8; 3]; 17] = [
    [68, 1, 84],
    [72, 24, 106],
    [71, 45, 123],
    [66, 64, 134],
    [59, 82, 139],
    [51, 99, 141],
    [44, 114, 142],
    [38, 130, 142],
    [33, 145, 140],
    [31, 160, 136],
    [40, 174, 128],
    [63, 188, 115],
    [94, 201, 98],
    [132, 212, 75],
    [173, 220, 48],
    [216, 226, 25],
    [253, 231, 37],
];

const INFERNO: [[u8; 3]; 17] = [
    [0, 0, 4],
    [11, 7, 36],
    [33, 12, 74],
    [61, 9, 101],
    [87, 16, 110],
    [113, 25, 110],
    [138, 34, 106],
    [163, 44, 97],
    [188, 55, 84],
    [210, 70, 68],
    [228, 90, 49],
    [241, 115, 29],
    [249, 142, 9],
    [252, 172, 17],
    [249, 203, 53],
    [242, 234, 105],
    [252, 255, 164],
];

impl Colormap {
    pub const ALL: [Colormap; 4] = [
        Colormap::Grey,
        Colormap::Viridis,
        Colormap::Inferno,
        Colormap::Red,
    ];

    /// The colour of normalized value `v` (clamped to 0..1; NaN → black).
    pub fn rgb(self, v: f32) -> (u8, u8, u8) {
        let v = if v.is_nan() { 0.0 } else { v.clamp(0.0, 1.0) };
        match self {
            Colormap::Grey => {
                let g = (v * 255.0).round() as u8;
                (g, g, g)
            }
            Colormap::Viridis => interpolate(&VIRIDIS, v),
            Colormap::Inferno => interpolate(&INFERNO, v),
            Colormap::Red => ((v * RED_MAX).round() as u8, 0, 0),
        }
    }

    /// Name as written in theme files and status lines.
    pub fn name(self) -> &'static str {
        match self {
            Colormap::Grey => "grey",
            Colormap::Viridis => "viridis",
            Colormap::Inferno => "inferno",
            Colormap::Red => "red",
        }
    }

    /// Parse a name (`grey`/`gray`, `viridis`, `inferno`, `red`).
    pub fn from_name(name: &str) -> Option<Colormap> {
        match name.to_ascii_lowercase().as_str() {
            "grey" | "gray" => Some(Colormap::Grey),
            "viridis" => Some(Colormap::Viridis),
            "inferno" => Some(Colormap::Inferno),
            "red" => Some(Colormap::Red),
            _ => None,
        }
    }

    /// The next colormap in the operator's cycle.
    pub fn cycle(self) -> Colormap {
        match self {
            Colormap::Grey => Colormap::Viridis,
            Colormap::Viridis => Colormap::Inferno,
            Colormap::Inferno => Colormap::Red,
            Colormap::Red => Colormap::Grey,
        }
    }
}

fn interpolate(table: &[[u8; 3]], v: f32) -> (u8, u8, u8) {
    let pos = v * (table.len() - 1) as f32;
    let i = (pos.floor() as usize).min(table.len() - 2);
    let f = pos - i as f32;
    let mix = |c: usize| {
        let a = table[i][c] as f32;
        let b = table[i + 1][c] as f32;
        (a + f * (b - a)).round() as u8
    };
    (mix(0), mix(1), mix(2))
}

/// The six levels of each axis of the xterm 6×6×6 colour cube.
const CUBE: [u8; 6] = [0, 95, 135, 175, 215, 255];

/// CIELAB (D65) of an sRGB colour: the space colour differences are
/// judged in (CIE 15:2004).
fn lab((r, g, b): (u8, u8, u8)) -> [f64; 3] {
    let lin = |c: u8| {
        let c = c as f64 / 255.0;
        if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        }
    };
    let (r, g, b) = (lin(r), lin(g), lin(b));
    let x = (0.4124 * r + 0.3576 * g + 0.1805 * b) / 0.95047;
    let y = 0.2126 * r + 0.7152 * g + 0.0722 * b;
    let z = (0.0193 * r + 0.1192 * g + 0.9505 * b) / 1.08883;
    let f = |t: f64| {
        if t > 216.0 / 24389.0 {
            t.cbrt()
        } else {
            (24389.0 / 27.0 * t + 16.0) / 116.0
        }
    };
    let (fx, fy, fz) = (f(x), f(y), f(z));
    [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
}

/// Squared CIE94 colour difference (graphic-arts weights) of `want` and
/// `got`, both in CIELAB: lightness, chroma and hue errors as the eye
/// weighs them, where plain RGB distance lets a dark indigo become a
/// brighter navy and breaks the colormap's order of lightness.
pub fn delta_e94_sq(want: [f64; 3], got: [f64; 3]) -> f64 {
    let dl = want[0] - got[0];
    let c1 = want[1].hypot(want[2]);
    let c2 = got[1].hypot(got[2]);
    let dc = c1 - c2;
    let (da, db) = (want[1] - got[1], want[2] - got[2]);
    let dh2 = (da * da + db * db - dc * dc).max(0.0);
    let sc = 1.0 + 0.045 * c1;
    let sh = 1.0 + 0.015 * c1;
    dl * dl + (dc / sc).powi(2) + dh2 / (sh * sh)
}

/// CIELAB of an sRGB colour (for colour differences, see [`delta_e94_sq`]).
pub fn rgb_lab(rgb: (u8, u8, u8)) -> [f64; 3] {
    lab(rgb)
}

/// The xterm-256 entries 16..=255 (the 16 system colours are left out:
/// users redefine them) with their CIELAB values.
fn xterm256_lab() -> &'static [(u8, [f64; 3])] {
    static TABLE: std::sync::OnceLock<Vec<(u8, [f64; 3])>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        (16..=255u8)
            .filter_map(|i| xterm256_rgb(i).map(|rgb| (i, lab(rgb))))
            .collect()
    })
}

/// Nearest xterm-256 index (16..=255) to an RGB colour: the least CIE94
/// difference over the colour cube (16..=231) and the grey ramp
/// (232..=255).
pub fn nearest_xterm256(r: u8, g: u8, b: u8) -> u8 {
    nearest_xterm256_from(r, g, b, f64::NEG_INFINITY)
}

/// [`nearest_xterm256`] among the entries of lightness L* ≥ `min_l` (a
/// colormap's levels are chosen in order, so that they stay in order of
/// lightness); the nearest of all when none is that light.
fn nearest_xterm256_from(r: u8, g: u8, b: u8, min_l: f64) -> u8 {
    let want = lab((r, g, b));
    let by_difference = |x: &&(u8, [f64; 3]), y: &&(u8, [f64; 3])| {
        delta_e94_sq(want, x.1).total_cmp(&delta_e94_sq(want, y.1))
    };
    let table = xterm256_lab();
    table
        .iter()
        .filter(|e| e.1[0] >= min_l)
        .min_by(by_difference)
        .or_else(|| table.iter().min_by(by_difference))
        .map_or(16, |e| e.0)
}

/// The 16 ANSI colours as ratatui names them, with xterm's default RGB
/// values (what a 16- or 8-colour terminal is assumed to show).
pub const ANSI16: [(Color, (u8, u8, u8)); 16] = [
    (Color::Black, (0, 0, 0)),
    (Color::Red, (205, 0, 0)),
    (Color::Green, (0, 205, 0)),
    (Color::Yellow, (205, 205, 0)),
    (Color::Blue, (0, 0, 238)),
    (Color::Magenta, (205, 0, 205)),
    (Color::Cyan, (0, 205, 205)),
    (Color::Gray, (229, 229, 229)),
    (Color::DarkGray, (127, 127, 127)),
    (Color::LightRed, (255, 0, 0)),
    (Color::LightGreen, (0, 255, 0)),
    (Color::LightYellow, (255, 255, 0)),
    (Color::LightBlue, (92, 92, 255)),
    (Color::LightMagenta, (255, 0, 255)),
    (Color::LightCyan, (0, 255, 255)),
    (Color::White, (255, 255, 255)),
];

/// The nearest of the first `n` ANSI colours (16, or the 8 basic ones) to
/// an RGB colour, by CIE94 difference.
pub fn nearest_ansi(r: u8, g: u8, b: u8, n: usize) -> Color {
    let want = lab((r, g, b));
    ANSI16[..n.min(16)]
        .iter()
        .min_by(|x, y| delta_e94_sq(want, lab(x.1)).total_cmp(&delta_e94_sq(want, lab(y.1))))
        .map_or(Color::Reset, |e| e.0)
}

/// A colour as the terminal of `depth` can show it: true colour as is,
/// else the nearest entry of its table; `Reset` for a monochrome one.
pub fn for_depth(c: Color, depth: ColorDepth) -> Color {
    let rgb = match c {
        Color::Rgb(r, g, b) => Some((r, g, b)),
        Color::Indexed(i) => xterm256_rgb(i),
        _ => None,
    };
    match (depth, rgb) {
        (ColorDepth::Mono, _) => Color::Reset,
        (ColorDepth::TrueColor, _) | (_, None) => c,
        (ColorDepth::Indexed256, Some((r, g, b))) => Color::Indexed(nearest_xterm256(r, g, b)),
        (ColorDepth::Ansi16, Some((r, g, b))) => nearest_ansi(r, g, b, 16),
        (ColorDepth::Ansi8, Some((r, g, b))) => nearest_ansi(r, g, b, 8),
    }
}

/// The RGB value of an xterm-256 index 16..=255 (system colours 0..16 are
/// terminal-defined and reported as `None`).
pub fn xterm256_rgb(index: u8) -> Option<(u8, u8, u8)> {
    match index {
        0..=15 => None,
        16..=231 => {
            let i = index as usize - 16;
            Some((CUBE[i / 36], CUBE[(i / 6) % 6], CUBE[i % 6]))
        }
        _ => {
            let g = 8 + 10 * (index - 232);
            Some((g, g, g))
        }
    }
}

/// Whether `COLORTERM` (passed in by the caller) announces 24-bit colour
/// (`truecolor` or `24bit`, as terminals set it).
pub fn truecolor_from_colorterm(colorterm: Option<&str>) -> bool {
    colorterm.is_some_and(|v| {
        let v = v.to_ascii_lowercase();
        v == "truecolor" || v == "24bit"
    })
}

/// What colours the terminal can show.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ColorDepth {
    /// 24-bit RGB (`COLORTERM=truecolor`).
    TrueColor,
    /// The xterm 256-colour table (`TERM=*-256color`).
    Indexed256,
    /// The 16 ANSI colours (`TERM=xterm`, `*-16color`, …).
    Ansi16,
    /// The 8 basic ANSI colours (`TERM=linux`, `vt100`, `screen`, …): the
    /// image is drawn in shades with glyphs, the overlays in colour.
    Ansi8,
    /// No colour at all (`TERM=dumb`, NO_COLOR): the widget draws shades
    /// with glyphs.
    Mono,
}

impl ColorDepth {
    /// The depth a terminal announces: `COLORTERM=truecolor|24bit` → 24-bit;
    /// `TERM` ending in `256color` → 256, `16color` or an xterm-like
    /// emulator → 16; `dumb` or no TERM → none; any other TERM (linux,
    /// vt100, screen, tmux) → 8. (NO_COLOR is the monochrome theme.)
    pub fn detect(term: Option<&str>, colorterm: Option<&str>) -> ColorDepth {
        let term = term.unwrap_or("").to_ascii_lowercase();
        if term.is_empty() || term == "dumb" {
            return ColorDepth::Mono;
        }
        if truecolor_from_colorterm(colorterm) {
            return ColorDepth::TrueColor;
        }
        if term.contains("256color") || term.contains("direct") {
            return ColorDepth::Indexed256;
        }
        let xterm_like = [
            "xterm",
            "rxvt",
            "konsole",
            "gnome",
            "alacritty",
            "kitty",
            "foot",
        ]
        .iter()
        .any(|t| term.starts_with(t));
        if term.contains("16color") || xterm_like {
            return ColorDepth::Ansi16;
        }
        ColorDepth::Ansi8
    }

    /// Whether the image is drawn in glyph shades rather than colours.
    pub fn glyph_shades(self) -> bool {
        matches!(self, ColorDepth::Mono | ColorDepth::Ansi8)
    }
}

/// One terminal colour per display level.
#[derive(Clone, Debug, PartialEq)]
pub struct ColorLut {
    colors: Vec<Color>,
    depth: ColorDepth,
}

impl ColorLut {
    /// Colours for `levels` evenly spaced normalized values 0..=1.
    pub fn new(cmap: Colormap, levels: u8, depth: ColorDepth) -> Self {
        let levels = levels.clamp(2, 255);
        // 256 colours: each level no darker than the one below it.
        let mut floor = f64::NEG_INFINITY;
        let colors = (0..levels)
            .map(|k| {
                let (r, g, b) = cmap.rgb(k as f32 / (levels - 1) as f32);
                match depth {
                    ColorDepth::TrueColor => Color::Rgb(r, g, b),
                    ColorDepth::Indexed256 => {
                        let i = nearest_xterm256_from(r, g, b, floor);
                        floor = xterm256_rgb(i).map_or(floor, |c| lab(c)[0]);
                        Color::Indexed(i)
                    }
                    ColorDepth::Ansi16 => nearest_ansi(r, g, b, 16),
                    ColorDepth::Ansi8 | ColorDepth::Mono => Color::Reset,
                }
            })
            .collect();
        Self { colors, depth }
    }

    /// The colour of a level (levels past the end, e.g. NaN, give `Reset`).
    #[inline]
    pub fn get(&self, level: u8) -> Color {
        self.colors
            .get(level as usize)
            .copied()
            .unwrap_or(Color::Reset)
    }

    pub fn depth(&self) -> ColorDepth {
        self.depth
    }

    pub fn len(&self) -> usize {
        self.colors.len()
    }

    pub fn is_empty(&self) -> bool {
        self.colors.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_and_midpoints() {
        assert_eq!(Colormap::Grey.rgb(0.0), (0, 0, 0));
        assert_eq!(Colormap::Grey.rgb(1.0), (255, 255, 255));
        assert_eq!(Colormap::Viridis.rgb(0.0), (68, 1, 84));
        assert_eq!(Colormap::Viridis.rgb(1.0), (253, 231, 37));
        // matplotlib viridis(0.5) = (33, 145, 140).
        assert_eq!(Colormap::Viridis.rgb(0.5), (33, 145, 140));
        assert_eq!(Colormap::Inferno.rgb(1.0), (252, 255, 164));
        assert_eq!(Colormap::Inferno.rgb(f32::NAN), (0, 0, 4));
    }

    #[test]
    fn colorterm() {
        assert!(truecolor_from_colorterm(Some("truecolor")));
        assert!(truecolor_from_colorterm(Some("24bit")));
        assert!(!truecolor_from_colorterm(Some("")));
        assert!(!truecolor_from_colorterm(None));
    }

    #[test]
    fn xterm_nearest() {
        assert_eq!(nearest_xterm256(0, 0, 0), 16);
        assert_eq!(nearest_xterm256(255, 255, 255), 231);
        assert_eq!(nearest_xterm256(255, 0, 0), 196);
        assert_eq!(nearest_xterm256(128, 128, 128), 244); // grey 128
        assert_eq!(nearest_xterm256(95, 135, 175), 67);
        for i in 16..=255u8 {
            let (r, g, b) = xterm256_rgb(i).unwrap();
            let j = nearest_xterm256(r, g, b);
            assert_eq!(xterm256_rgb(j), Some((r, g, b)), "{i} -> {j}");
        }
    }

    #[test]
    fn the_depth_follows_the_terminal() {
        use ColorDepth::*;
        for (term, colorterm, want) in [
            (Some("xterm-256color"), Some("truecolor"), TrueColor),
            (Some("tmux-256color"), Some("24bit"), TrueColor),
            (Some("xterm-256color"), None, Indexed256),
            (Some("screen-256color"), None, Indexed256),
            (Some("xterm"), None, Ansi16),
            (Some("rxvt-16color"), None, Ansi16),
            (Some("linux"), None, Ansi8),
            (Some("vt100"), None, Ansi8),
            (Some("screen"), None, Ansi8),
            (Some("dumb"), Some("truecolor"), Mono),
            (None, None, Mono),
        ] {
            assert_eq!(
                ColorDepth::detect(term, colorterm),
                want,
                "{term:?} {colorterm:?}"
            );
        }
    }

    #[test]
    fn quantized_colormaps_keep_their_order_of_lightness() {
        // At the display's 24 levels, in 256 colours: each level's colour
        // is no darker than the one below, and near the
        // true colour (CIE94 ≤ 16: the cube has no level between 0 and 95).
        for cmap in Colormap::ALL {
            let lut = ColorLut::new(cmap, 24, ColorDepth::Indexed256);
            let mut last = -1.0;
            for k in 0..24u8 {
                let Color::Indexed(i) = lut.get(k) else {
                    panic!("{cmap:?} level {k}: not indexed");
                };
                let got = lab(xterm256_rgb(i).unwrap());
                let want = lab(cmap.rgb(k as f32 / 23.0));
                assert!(
                    got[0] >= last,
                    "{cmap:?} level {k}: L* {} after {last}",
                    got[0]
                );
                let de = delta_e94_sq(want, got).sqrt();
                assert!(de <= 16.0, "{cmap:?} level {k}: ΔE94 {de:.1}");
                last = got[0];
            }
        }
        // The dark end of inferno is not lifted to a brighter colour: a
        // plain RGB distance took level 2, (20, 9, 51), to grey 28 (L* 10.6)
        // and level 3 to navy (L* 7.4), darker again.
        let lut = ColorLut::new(Colormap::Inferno, 24, ColorDepth::Indexed256);
        let l = |k: u8| match lut.get(k) {
            Color::Indexed(i) => lab(xterm256_rgb(i).unwrap())[0],
            _ => f64::NAN,
        };
        assert!(l(2) < 7.0 && l(2) <= l(3), "L* {} then {}", l(2), l(3));
    }

    #[test]
    fn sixteen_and_eight_colours() {
        assert_eq!(nearest_ansi(255, 64, 64, 16), Color::LightRed);
        assert_eq!(nearest_ansi(255, 64, 64, 8), Color::Red);
        assert_eq!(nearest_ansi(0, 229, 255, 16), Color::LightCyan);
        assert_eq!(nearest_ansi(50, 255, 50, 8), Color::Green);
        assert_eq!(nearest_ansi(128, 128, 128, 16), Color::DarkGray);
        let lut = ColorLut::new(Colormap::Grey, 24, ColorDepth::Ansi16);
        assert_eq!(lut.get(0), Color::Black);
        assert_eq!(lut.get(23), Color::White);
        // 8 colours: the image is drawn in glyph shades.
        let lut = ColorLut::new(Colormap::Inferno, 24, ColorDepth::Ansi8);
        assert!(lut.depth().glyph_shades() && lut.get(10) == Color::Reset);
        assert_eq!(
            for_depth(Color::Rgb(255, 64, 64), ColorDepth::Mono),
            Color::Reset
        );
        assert_eq!(for_depth(Color::Reset, ColorDepth::Ansi8), Color::Reset);
    }
}
