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
//! colours are skipped because users redefine them).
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

/// Nearest xterm-256 index (16..=255) to an RGB colour, by squared RGB
/// distance over the colour cube (16..=231) and the grey ramp (232..=255,
/// levels 8, 18, ..., 238).
pub fn nearest_xterm256(r: u8, g: u8, b: u8) -> u8 {
    let nearest_cube = |c: u8| -> usize {
        (0..6)
            .min_by_key(|&i| (CUBE[i] as i32 - c as i32).abs())
            .unwrap_or(0)
    };
    let d2 = |(r2, g2, b2): (u8, u8, u8)| -> i32 {
        let dr = r as i32 - r2 as i32;
        let dg = g as i32 - g2 as i32;
        let db = b as i32 - b2 as i32;
        dr * dr + dg * dg + db * db
    };
    let (ir, ig, ib) = (nearest_cube(r), nearest_cube(g), nearest_cube(b));
    let cube_idx = 16 + 36 * ir + 6 * ig + ib;
    let cube_d = d2((CUBE[ir], CUBE[ig], CUBE[ib]));
    // Grey ramp: level 8 + 10k, k = 0..24; pick k nearest the mean.
    let mean = (r as i32 + g as i32 + b as i32) / 3;
    let k = ((mean - 8 + 5) / 10).clamp(0, 23);
    let gl = (8 + 10 * k) as u8;
    let grey_d = d2((gl, gl, gl));
    if grey_d < cube_d {
        (232 + k) as u8
    } else {
        cube_idx as u8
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
    /// The xterm 256-colour table.
    Indexed256,
    /// No colour at all (NO_COLOR): the widget draws shades with glyphs.
    Mono,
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
        let colors = (0..levels)
            .map(|k| {
                let (r, g, b) = cmap.rgb(k as f32 / (levels - 1) as f32);
                match depth {
                    ColorDepth::TrueColor => Color::Rgb(r, g, b),
                    ColorDepth::Indexed256 => Color::Indexed(nearest_xterm256(r, g, b)),
                    ColorDepth::Mono => Color::Reset,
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
}
