//! Themes: TOML files with a palette of named colours, the semantic slots
//! every part of the interface draws with, and the default colormap.
//!
//! ```toml
//! description = "..."
//! colormap = "grey"          # grey | viridis | inferno | red
//! monochrome = false         # true: no colour at all (NO_COLOR)
//! [palette]
//! red = "#ff4040"            # "#rrggbb" or an xterm-256 index
//! [slots]
//! candidate = "red"          # a palette name, "#rrggbb", 0..255 or "reset"
//! ```
//!
//! The built-in themes (`themes/*.toml`) are embedded in the binary. A user
//! file `NAME.toml` in the user theme directory
//! (`$XDG_CONFIG_HOME/smfcouple/themes`, see [`user_theme_dir`]) overrides
//! the built-in of the same name. Slots a file leaves out take the
//! `default` theme's colours. An unknown key or a bad colour is an error
//! naming the file and the key. NO_COLOR is passed in as a flag and selects
//! the monochrome theme.

use crate::colormap::{ColorDepth, ColorLut, Colormap, for_depth};
use crate::overlay::OverlayColors;
use ratatui::style::Color;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The built-in themes: (name, TOML text).
pub const BUILTIN: [(&str, &str); 5] = [
    ("default", include_str!("../../../themes/default.toml")),
    (
        "high-contrast",
        include_str!("../../../themes/high-contrast.toml"),
    ),
    (
        "colorblind",
        include_str!("../../../themes/colorblind.toml"),
    ),
    (
        "monochrome",
        include_str!("../../../themes/monochrome.toml"),
    ),
    ("night", include_str!("../../../themes/night.toml")),
];

/// Everything that can go wrong loading a theme.
#[derive(Debug, thiserror::Error)]
pub enum ThemeError {
    /// Not TOML, an unknown key, or a value of the wrong type.
    #[error("theme file {file}, line {line}: {message}")]
    Parse {
        file: String,
        line: usize,
        message: String,
    },
    /// A colour that is not `#rrggbb`, a palette name, 0..255 or "reset".
    #[error("theme file {file}: key `{key}`: {message}")]
    BadColor {
        file: String,
        key: String,
        message: String,
    },
    #[error(
        "theme file {file}: unknown colormap `{value}` (expected grey, viridis, inferno or red)"
    )]
    BadColormap { file: String, value: String },
    #[error("theme file {file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("unknown theme `{name}` (built-in themes: {builtin}; user themes: {user})")]
    Unknown {
        name: String,
        builtin: String,
        user: String,
    },
}

/// The semantic colour slots.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slots {
    pub candidate: Color,
    pub target: Color,
    pub reference: Color,
    pub fiber: Color,
    pub companion: Color,
    pub selection: Color,
    pub plot_separation: Color,
    pub plot_r: Color,
    pub plot_r_avg: Color,
    pub text: Color,
    pub muted: Color,
    pub warning: Color,
    pub error: Color,
    pub border: Color,
    pub background: Color,
}

/// A loaded theme.
#[derive(Clone, Debug, PartialEq)]
pub struct Theme {
    pub name: String,
    pub description: String,
    pub colormap: Colormap,
    /// No colour anywhere: the widget draws shades with glyphs.
    pub monochrome: bool,
    pub slots: Slots,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ThemeFile {
    description: Option<String>,
    colormap: Option<String>,
    monochrome: Option<bool>,
    #[serde(default)]
    palette: BTreeMap<String, toml::Value>,
    #[serde(default)]
    slots: SlotsFile,
}

macro_rules! slots_file {
    ($($name:ident),* $(,)?) => {
        #[derive(Deserialize, Default)]
        #[serde(deny_unknown_fields)]
        struct SlotsFile {
            $($name: Option<toml::Value>,)*
        }

        /// The slot names, in file order.
        pub const SLOT_NAMES: &[&str] = &[$(stringify!($name)),*];

        fn resolve_slots(
            f: &SlotsFile,
            base: &Slots,
            palette: &BTreeMap<String, Color>,
            file: &str,
        ) -> Result<Slots, ThemeError> {
            Ok(Slots {
                $($name: match &f.$name {
                    None => base.$name,
                    Some(v) => slot_color(v, palette, file, concat!("slots.", stringify!($name)))?,
                },)*
            })
        }
    };
}

slots_file!(
    candidate,
    target,
    reference,
    fiber,
    companion,
    selection,
    plot_separation,
    plot_r,
    plot_r_avg,
    text,
    muted,
    warning,
    error,
    border,
    background,
);

/// Parse `#rrggbb`.
fn parse_hex(s: &str) -> Option<Color> {
    let h = s.strip_prefix('#')?;
    if h.len() != 6 || !h.chars().all(|c| c.is_ascii_hexdigit()) {
        return None;
    }
    let byte = |i: usize| u8::from_str_radix(&h[i..i + 2], 16).ok();
    Some(Color::Rgb(byte(0)?, byte(2)?, byte(4)?))
}

fn index_color(v: &toml::Value) -> Option<Result<Color, String>> {
    let i = v.as_integer()?;
    Some(
        u8::try_from(i)
            .map(Color::Indexed)
            .map_err(|_| format!("colour index {i} is outside 0..255")),
    )
}

/// A palette entry: `#rrggbb` or an xterm-256 index.
fn palette_color(v: &toml::Value, file: &str, key: &str) -> Result<Color, ThemeError> {
    let bad = |message: String| ThemeError::BadColor {
        file: file.to_string(),
        key: key.to_string(),
        message,
    };
    if let Some(r) = index_color(v) {
        return r.map_err(bad);
    }
    match v.as_str() {
        Some(s) => parse_hex(s).ok_or_else(|| {
            bad(format!(
                "`{s}` is not a colour (expected \"#rrggbb\" or 0..255)"
            ))
        }),
        None => Err(bad(format!(
            "expected \"#rrggbb\" or 0..255, found {}",
            v.type_str()
        ))),
    }
}

/// A slot value: a palette name, `#rrggbb`, an index or "reset".
fn slot_color(
    v: &toml::Value,
    palette: &BTreeMap<String, Color>,
    file: &str,
    key: &str,
) -> Result<Color, ThemeError> {
    let bad = |message: String| ThemeError::BadColor {
        file: file.to_string(),
        key: key.to_string(),
        message,
    };
    if let Some(r) = index_color(v) {
        return r.map_err(bad);
    }
    let Some(s) = v.as_str() else {
        return Err(bad(format!(
            "expected a palette name, \"#rrggbb\", 0..255 or \"reset\", found {}",
            v.type_str()
        )));
    };
    if s.starts_with('#') {
        return parse_hex(s)
            .ok_or_else(|| bad(format!("`{s}` is not a colour (expected \"#rrggbb\")")));
    }
    if s == "reset" {
        return Ok(Color::Reset);
    }
    palette.get(s).copied().ok_or_else(|| {
        let names: Vec<&str> = palette.keys().map(String::as_str).collect();
        bad(format!(
            "`{s}` is not a palette colour (palette: {})",
            if names.is_empty() {
                "empty".to_string()
            } else {
                names.join(", ")
            }
        ))
    })
}

/// 1-based line of a byte offset.
fn line_of(text: &str, offset: usize) -> usize {
    text.as_bytes()[..offset.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

impl Theme {
    /// Parse theme text; `file` names it in errors, `name` is its name.
    /// Slots left out take `base`'s colours.
    pub fn parse_with_base(
        text: &str,
        file: &str,
        name: &str,
        base: &Slots,
    ) -> Result<Theme, ThemeError> {
        let raw: ThemeFile = toml::from_str(text).map_err(|e| ThemeError::Parse {
            file: file.to_string(),
            line: e.span().map(|s| line_of(text, s.start)).unwrap_or(0),
            message: e.message().trim().to_string(),
        })?;
        let mut palette = BTreeMap::new();
        for (k, v) in &raw.palette {
            palette.insert(k.clone(), palette_color(v, file, &format!("palette.{k}"))?);
        }
        let slots = resolve_slots(&raw.slots, base, &palette, file)?;
        let colormap = match &raw.colormap {
            None => Colormap::Grey,
            Some(s) => Colormap::from_name(s).ok_or_else(|| ThemeError::BadColormap {
                file: file.to_string(),
                value: s.clone(),
            })?,
        };
        Ok(Theme {
            name: name.to_string(),
            description: raw.description.unwrap_or_default(),
            colormap,
            monochrome: raw.monochrome.unwrap_or(false),
            slots,
        })
    }

    /// Parse theme text over the default theme's slots.
    pub fn parse(text: &str, file: &str, name: &str) -> Result<Theme, ThemeError> {
        Self::parse_with_base(text, file, name, &Theme::default().slots)
    }

    /// A built-in theme by name.
    pub fn builtin(name: &str) -> Option<Result<Theme, ThemeError>> {
        BUILTIN
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(n, text)| Self::parse(text, &format!("themes/{n}.toml"), n))
    }

    /// The monochrome theme (what NO_COLOR selects).
    pub fn monochrome() -> Theme {
        match Self::builtin("monochrome") {
            Some(Ok(t)) => t,
            _ => Theme {
                name: "monochrome".into(),
                description: String::new(),
                colormap: Colormap::Grey,
                monochrome: true,
                slots: Slots::all(Color::Reset),
            },
        }
    }

    /// Load a theme: a path (anything containing a path separator or ending
    /// in `.toml`), else a name looked up first in `user_dir` and then among
    /// the built-ins. `no_color` (the caller reads NO_COLOR) gives the
    /// monochrome theme whatever was asked for.
    pub fn load(
        name_or_file: &str,
        user_dir: Option<&Path>,
        no_color: bool,
    ) -> Result<Theme, ThemeError> {
        if no_color {
            return Ok(Self::monochrome());
        }
        let is_path = name_or_file.contains(std::path::MAIN_SEPARATOR)
            || name_or_file.contains('/')
            || name_or_file.ends_with(".toml");
        if is_path {
            let path = Path::new(name_or_file);
            let name = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| name_or_file.to_string());
            return Self::load_file(path, &name);
        }
        if let Some(dir) = user_dir {
            let path = dir.join(format!("{name_or_file}.toml"));
            if path.is_file() {
                return Self::load_file(&path, name_or_file);
            }
        }
        match Self::builtin(name_or_file) {
            Some(r) => r,
            None => Err(ThemeError::Unknown {
                name: name_or_file.to_string(),
                builtin: BUILTIN
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", "),
                user: match user_dir {
                    Some(d) => d.display().to_string(),
                    None => "none".to_string(),
                },
            }),
        }
    }

    fn load_file(path: &Path, name: &str) -> Result<Theme, ThemeError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ThemeError::Io {
            file: file.clone(),
            source,
        })?;
        Self::parse(&text, &file, name)
    }

    /// Names of all themes: built-ins, then user files not shadowing one.
    pub fn available(user_dir: Option<&Path>) -> Vec<String> {
        let mut names: Vec<String> = BUILTIN.iter().map(|(n, _)| n.to_string()).collect();
        if let Some(Ok(rd)) = user_dir.map(std::fs::read_dir) {
            let mut user: Vec<String> = rd
                .filter_map(|e| e.ok())
                .filter_map(|e| {
                    let p = e.path();
                    if p.extension()? != "toml" {
                        return None;
                    }
                    Some(p.file_stem()?.to_string_lossy().into_owned())
                })
                .filter(|n| !names.contains(n))
                .collect();
            user.sort();
            names.extend(user);
        }
        names
    }

    /// The colour depth to draw with on a terminal of depth `terminal`
    /// (a monochrome theme draws none).
    pub fn color_depth(&self, terminal: ColorDepth) -> ColorDepth {
        if self.monochrome {
            ColorDepth::Mono
        } else {
            terminal
        }
    }

    /// The image colour table for this theme's colormap (or `cmap`), at
    /// `levels` levels, for a terminal of depth `terminal`.
    pub fn lut(&self, cmap: Option<Colormap>, levels: u8, terminal: ColorDepth) -> ColorLut {
        ColorLut::new(
            cmap.unwrap_or(self.colormap),
            levels,
            self.color_depth(terminal),
        )
    }

    /// The theme with every slot replaced by the nearest colour a terminal
    /// of depth `terminal` shows (unchanged for true colour).
    pub fn for_depth(&self, terminal: ColorDepth) -> Theme {
        let mut t = self.clone();
        if terminal == ColorDepth::Mono {
            t.monochrome = true;
        }
        t.slots = t.slots.map(|c| for_depth(c, terminal));
        t
    }

    /// The theme for a 256-colour terminal.
    pub fn to_256(&self) -> Theme {
        self.for_depth(ColorDepth::Indexed256)
    }

    /// The colours the image widget needs.
    pub fn overlay_colors(&self) -> OverlayColors {
        let s = &self.slots;
        OverlayColors {
            candidate: s.candidate,
            target: s.target,
            reference: s.reference,
            fiber: s.fiber,
            companion: s.companion,
            selection: s.selection,
            background: s.background,
        }
    }
}

impl Slots {
    /// Every slot the same colour.
    pub fn all(c: Color) -> Slots {
        Slots {
            candidate: c,
            target: c,
            reference: c,
            fiber: c,
            companion: c,
            selection: c,
            plot_separation: c,
            plot_r: c,
            plot_r_avg: c,
            text: c,
            muted: c,
            warning: c,
            error: c,
            border: c,
            background: c,
        }
    }

    /// Apply `f` to every slot.
    pub fn map(self, f: impl Fn(Color) -> Color) -> Slots {
        Slots {
            candidate: f(self.candidate),
            target: f(self.target),
            reference: f(self.reference),
            fiber: f(self.fiber),
            companion: f(self.companion),
            selection: f(self.selection),
            plot_separation: f(self.plot_separation),
            plot_r: f(self.plot_r),
            plot_r_avg: f(self.plot_r_avg),
            text: f(self.text),
            muted: f(self.muted),
            warning: f(self.warning),
            error: f(self.error),
            border: f(self.border),
            background: f(self.background),
        }
    }
}

impl Default for Theme {
    /// The embedded `default` theme (its parse is covered by the tests; the
    /// fallback below only guards against a broken build).
    fn default() -> Self {
        let fallback = OverlayColors::default();
        let base = Slots {
            candidate: fallback.candidate,
            target: fallback.target,
            reference: fallback.reference,
            fiber: fallback.fiber,
            companion: fallback.companion,
            selection: fallback.selection,
            plot_separation: Color::Rgb(95, 175, 255),
            plot_r: Color::Rgb(255, 175, 0),
            plot_r_avg: Color::Rgb(255, 255, 255),
            text: Color::Rgb(208, 208, 208),
            muted: Color::Rgb(128, 128, 128),
            warning: Color::Rgb(255, 175, 0),
            error: Color::Rgb(255, 95, 95),
            border: Color::Rgb(95, 95, 135),
            background: Color::Reset,
        };
        Theme::parse_with_base(BUILTIN[0].1, "themes/default.toml", "default", &base).unwrap_or(
            Theme {
                name: "default".into(),
                description: String::new(),
                colormap: Colormap::Grey,
                monochrome: false,
                slots: base,
            },
        )
    }
}

/// Whether NO_COLOR asks for no colour: set and not empty (no-color.org).
/// The caller passes the variable's value in.
pub fn no_color_requested(no_color: Option<&str>) -> bool {
    no_color.is_some_and(|v| !v.is_empty())
}

/// The user theme directory, `$XDG_CONFIG_HOME/smfcouple/themes`, else
/// `$HOME/.config/smfcouple/themes`. The caller passes the environment
/// values in so this stays a pure function.
pub fn user_theme_dir(xdg_config_home: Option<&str>, home: Option<&str>) -> Option<PathBuf> {
    let base = match xdg_config_home.filter(|s| !s.is_empty()) {
        Some(x) => PathBuf::from(x),
        None => PathBuf::from(home.filter(|s| !s.is_empty())?).join(".config"),
    };
    Some(base.join("smfcouple").join("themes"))
}
