//! The TUI rendering layer: stretch limits, viewport mapping, the image
//! widget (snapshots of glyphs and colours), themes and bandwidth.

use ndarray::Array2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::Color;
use ratatui::widgets::Widget;
use smfcouple::core::frame::{Image, Point};
use smfcouple::tui::bandwidth::{ProbeSetup, draw_synchronized, probe, probe_sequence};
use smfcouple::tui::colormap::{ColorDepth, ColorLut, Colormap};
use smfcouple::tui::image_view::{
    DEFAULT_DEADBAND, DEFAULT_LEVELS, Dither, ImageView, RenderMode, ViewMap, Viewport,
};
use smfcouple::tui::overlay::Mark;
use smfcouple::tui::stretch::{LevelMap, Limits, Stretch, StretchParams, ZScaleParams, zscale};
use smfcouple::tui::style_map::{buffer_style_map, buffer_text};
use smfcouple::tui::theme::{SLOT_NAMES, Theme, ThemeError, no_color_requested, user_theme_dir};

// ---------------------------------------------------------------- images

/// A 32-bit integer hash (multiply-xorshift), reproducible in any language.
fn hash(x: u32) -> u32 {
    let mut h = x.wrapping_mul(0x9E37_79B1);
    h ^= h >> 15;
    h = h.wrapping_mul(0x85EB_CA77);
    h ^= h >> 13;
    h
}

/// The zscale reference image: 200×150, bias 100, σ = 10 noise (sum of
/// four hashed uniforms), three Gaussian stars (σ = 2 px), a NaN and a hot
/// pixel. The same image was built in numpy for astropy's ZScaleInterval.
fn zscale_image_a() -> Image {
    let (w, h) = (200usize, 150usize);
    let mut a = Array2::from_shape_fn((h, w), |(y, x)| {
        let s: f64 = (0..4)
            .map(|k| (hash(((y * w + x) * 4 + k) as u32) & 0xFFFF) as f64 / 65536.0)
            .sum();
        let mut v = 100.0 + 10.0 * (s - 2.0) * 3f64.sqrt();
        for (cx, cy, amp) in [
            (50.3, 40.7, 3000.0),
            (120.0, 90.5, 800.0),
            (170.2, 20.1, 15000.0),
        ] {
            let r2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
            v += amp * (-r2 / (2.0 * 4.0)).exp();
        }
        v as f32
    });
    a[[10, 10]] = f32::NAN;
    a[[77, 123]] = 60000.0;
    a
}

/// A 31×17 ramp 3x + 0.5y with two outliers (fewer pixels than samples).
fn zscale_image_b() -> Image {
    let mut a = Array2::from_shape_fn((17, 31), |(y, x)| (3.0 * x as f64 + 0.5 * y as f64) as f32);
    a[[5, 5]] = 1e4;
    a[[6, 20]] = -500.0;
    a
}

/// A seeded camera frame: bias 100, Gaussian read noise σ, Gaussian stars
/// (x, y, peak) with σ = 1.6 px.
fn camera_frame(nx: usize, ny: usize, seed: u64, noise: f64, stars: &[(f64, f64, f64)]) -> Image {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = Normal::new(0.0, noise).expect("valid sigma");
    Array2::from_shape_fn((ny, nx), |(y, x)| {
        let mut v = 100.0 + n.sample(&mut rng);
        for &(cx, cy, amp) in stars {
            let r2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
            v += amp * (-r2 / (2.0 * 1.6 * 1.6)).exp();
        }
        v as f32
    })
}

// ---------------------------------------------------------------- zscale

#[test]
fn zscale_matches_astropy() {
    // Reference values: astropy.visualization.ZScaleInterval (astropy 8.0)
    // on the same float32 images.
    let p = ZScaleParams::default();
    let cases = [
        (zscale_image_a(), p, 70.61967468261719, 162.89091398852682),
        (
            zscale_image_a(),
            ZScaleParams { contrast: 0.1, ..p },
            70.61967468261719,
            257.34463268860225,
        ),
        (zscale_image_b(), p, -136.70747385042793, 236.12508815462968),
        (
            zscale_image_b(),
            ZScaleParams { contrast: 0.1, ..p },
            -415.26868462606984,
            516.8127203865741,
        ),
    ];
    for (img, params, lo, hi) in cases {
        let (l, h) = zscale(&img, &params);
        assert!((l as f64 - lo).abs() < 1e-3, "lo {l} vs {lo}");
        assert!((h as f64 - hi).abs() < 1e-3, "hi {h} vs {hi}");
    }
    // The limits bracket the sky (100 ± a few σ) and ignore the stars,
    // the hot pixel and the NaN: what ds9's zscale shows.
    let (l, h) = Limits::ZScale(p).compute(&zscale_image_a());
    assert!(l < 80.0 && h > 140.0 && h < 170.0, "{l} {h}");
}

// ---------------------------------------------------------------- viewport

#[test]
fn viewport_round_trip_within_a_pixel() {
    let area = Rect::new(3, 2, 80, 30);
    let (nx, ny) = (120usize, 90usize);
    for mode in [RenderMode::HalfBlock, RenderMode::BRAILLE] {
        for zoom in [1.0, 2.0] {
            for y_up in [true, false] {
                let view = Viewport {
                    zoom,
                    center: Point::new(60.3, 44.8),
                    y_up,
                    ..Viewport::centered(nx, ny)
                };
                let map = ViewMap::new(area, mode, view, (nx, ny));
                let (dx, dy) = mode.dots_per_cell();
                let mut hits = 0;
                for k in 0..400u32 {
                    let p = Point::new(
                        (hash(2 * k) % 1000) as f64 / 1000.0 * (nx - 1) as f64,
                        (hash(2 * k + 1) % 1000) as f64 / 1000.0 * (ny - 1) as f64,
                    );
                    // Dot coordinates invert exactly.
                    let (u, v) = map.image_to_dot(p);
                    let q = map.dot_to_image(u, v);
                    assert!(p.dist(q) < 1e-9);
                    let Some((c, r)) = map.image_to_cell(p) else {
                        continue;
                    };
                    hits += 1;
                    let q = map
                        .cell_to_image(c, r)
                        .expect("a cell showing p shows the image");
                    // A cell spans dx/zoom × dy/zoom pixels: its centre is
                    // within half of that of any point it shows.
                    assert!(
                        (q.x - p.x).abs() <= 0.5 * dx as f64 / zoom + 1e-9,
                        "{mode:?} z{zoom} {p:?} {q:?}"
                    );
                    assert!(
                        (q.y - p.y).abs() <= 0.5 * dy as f64 / zoom + 1e-9,
                        "{mode:?} z{zoom} {p:?} {q:?}"
                    );
                    if mode == RenderMode::HalfBlock {
                        assert!(p.dist(q) <= 1.2, "half-block round trip {p:?} {q:?}");
                    }
                }
                assert!(hits > 30, "{mode:?} z{zoom}: only {hits} points visible");
                // The centre of the view is the pan point.
                let mid =
                    map.dot_to_image(map.dot_size().0 as f64 / 2.0, map.dot_size().1 as f64 / 2.0);
                assert!(mid.dist(view.center) < 1e-9);
            }
        }
    }
    // ds9 orientation: row 0 at the bottom, x to the right.
    let map = ViewMap::new(
        area,
        RenderMode::HalfBlock,
        Viewport::fit(nx, ny, area, RenderMode::HalfBlock),
        (nx, ny),
    );
    let (c0, r0) = map.image_to_cell(Point::new(10.0, 0.0)).unwrap();
    let (c1, r1) = map.image_to_cell(Point::new(100.0, 89.0)).unwrap();
    assert!(r0 > r1 && c1 > c0, "y up: ({c0},{r0}) ({c1},{r1})");
    // Outside the widget and outside the image: no position.
    assert_eq!(map.cell_to_image(0, 0), None);
    // The fitted image fills the area: the top-left cell shows the last
    // row's first pixels.
    let tl = map.cell_to_image(3, 2).expect("top-left cell");
    assert!(tl.x < 1.0 && tl.y > 87.5, "{tl:?}");
}

// ---------------------------------------------------------------- widget

/// The snapshot scene: a 40×48 px frame, two stars (one a binary with a
/// faint companion), three reference spots around a fiber at (22, 24).
fn scene() -> (Image, Vec<Mark>) {
    let stars = [
        (12.3, 34.6, 900.0),
        (16.0, 38.0, 300.0),
        (30.2, 10.4, 500.0),
        (22.0, 31.0, 400.0),
        (16.0, 20.5, 400.0),
        (28.0, 20.5, 400.0),
    ];
    let img = camera_frame(40, 48, 7, 4.0, &stars);
    let marks = vec![
        Mark::candidate(Point::new(12.3, 34.6), 3.0).with_label("0"),
        Mark::candidate(Point::new(30.2, 10.4), 3.0).with_label("1"),
        Mark::selection(Point::new(12.3, 34.6), 3.0),
        Mark::companion(Point::new(16.0, 38.0)),
        Mark::centroid(Point::new(12.5, 34.4)),
        Mark::reference(Point::new(22.0, 31.0), 2.5),
        Mark::reference(Point::new(16.0, 20.5), 2.5),
        Mark::reference(Point::new(28.0, 20.5), 2.5),
        Mark::fiber(Point::new(22.0, 24.0)),
    ];
    (img, marks)
}

fn render_scene(mode: RenderMode, cmap: Colormap, depth: ColorDepth, levels: u8) -> Buffer {
    let (img, marks) = scene();
    let area = Rect::new(0, 0, 40, 24);
    let stretch = StretchParams {
        limits: Limits::ZScale(ZScaleParams::default()),
        stretch: Stretch::Linear,
    };
    let lm = LevelMap::for_image(&img, &stretch, levels);
    let lut = ColorLut::new(cmap, levels, depth);
    let theme = Theme::default();
    let view = Viewport::fit(img.ncols(), img.nrows(), area, mode);
    let mut buf = Buffer::empty(area);
    ImageView::new(&img, &lm, &lut, view, mode)
        .marks(&marks)
        .colors(theme.overlay_colors())
        .render(area, &mut buf);
    buf
}

#[test]
fn snapshot_half_block() {
    let buf = render_scene(
        RenderMode::HalfBlock,
        Colormap::Grey,
        ColorDepth::TrueColor,
        6,
    );
    insta::assert_snapshot!("half_block_text", buffer_text(&buf));
    insta::assert_snapshot!("half_block_styles", buffer_style_map(&buf));
}

#[test]
fn snapshot_braille() {
    let buf = render_scene(
        RenderMode::BRAILLE,
        Colormap::Viridis,
        ColorDepth::TrueColor,
        6,
    );
    insta::assert_snapshot!("braille_text", buffer_text(&buf));
    insta::assert_snapshot!("braille_styles", buffer_style_map(&buf));
}

#[test]
fn snapshot_braille_ordered_256() {
    let buf = render_scene(
        RenderMode::Braille(Dither::Ordered),
        Colormap::Inferno,
        ColorDepth::Indexed256,
        6,
    );
    insta::assert_snapshot!("braille_ordered_text", buffer_text(&buf));
    insta::assert_snapshot!("braille_ordered_styles", buffer_style_map(&buf));
}

#[test]
fn snapshot_monochrome() {
    let buf = render_scene(RenderMode::HalfBlock, Colormap::Grey, ColorDepth::Mono, 6);
    insta::assert_snapshot!("mono_half_block_text", buffer_text(&buf));
    for cell in buf.content() {
        assert_eq!(
            (cell.fg, cell.bg),
            (Color::Reset, Color::Reset),
            "NO_COLOR: no colour anywhere"
        );
    }
}

#[test]
fn overlays_take_theme_colours() {
    let buf = render_scene(
        RenderMode::HalfBlock,
        Colormap::Grey,
        ColorDepth::TrueColor,
        6,
    );
    let t = Theme::default();
    let count = |c: Color| {
        buf.content()
            .iter()
            .filter(|x| x.fg == c || x.bg == c)
            .count()
    };
    for (slot, c) in [
        ("candidate", t.slots.candidate),
        ("target", t.slots.target),
        ("reference", t.slots.reference),
        ("companion", t.slots.companion),
        ("selection", t.slots.selection),
    ] {
        assert!(count(c) >= 4, "{slot} drawn in {c:?}: {} cells", count(c));
    }
    // The label "0" sits to the right of candidate 0, in its colour.
    let label = buf
        .content()
        .iter()
        .find(|c| c.symbol() == "0")
        .expect("label 0");
    assert_eq!(label.fg, t.slots.candidate);
}

#[test]
fn zoom_below_one_bins_and_nan_is_background() {
    let mut img = Array2::from_elem((64, 64), 0.0f32);
    img[[10, 10]] = 100.0;
    img[[20, 20]] = f32::NAN;
    img[[20, 21]] = f32::NAN;
    img[[21, 20]] = f32::NAN;
    img[[21, 21]] = f32::NAN;
    let area = Rect::new(0, 0, 16, 16);
    let lm = LevelMap::new(0.0, 100.0, Stretch::Linear, 5);
    let lut = ColorLut::new(Colormap::Grey, 5, ColorDepth::TrueColor);
    // Zoom 1/2: each dot covers 2×2 pixels.
    let mut view = Viewport {
        zoom: 0.5,
        center: Point::new(12.0, 12.0),
        ..Viewport::centered(64, 64)
    };
    for (binning, expect) in [
        (
            smfcouple::tui::image_view::Binning::Mean,
            Color::Rgb(64, 64, 64),
        ), // 25 → level 1
        (
            smfcouple::tui::image_view::Binning::Max,
            Color::Rgb(255, 255, 255),
        ),
    ] {
        view.binning = binning;
        let w = ImageView::new(&img, &lm, &lut, view, RenderMode::HalfBlock);
        let mut buf = Buffer::empty(area);
        w.render(area, &mut buf);
        // One half-cell shows the bright pixel's 2×2 block; the NaN block
        // and the space left of the image are background (Reset); all else
        // is dark.
        let halves: Vec<Color> = buf.content().iter().flat_map(|c| [c.fg, c.bg]).collect();
        let lit: Vec<&Color> = halves
            .iter()
            .filter(|&&c| c != Color::Rgb(0, 0, 0) && c != Color::Reset)
            .collect();
        assert_eq!(lit, [&expect], "{binning:?}");
        // The view spans x = -4..28, y = -20..44: 2 dot columns left of the
        // image and 10 dot rows below it (2·32 + 10·16 − 2·10 = 204), plus
        // the NaN block's dot.
        let reset = halves.iter().filter(|&&c| c == Color::Reset).count();
        assert_eq!(reset, 204 + 1, "{binning:?}");
    }
}

// ---------------------------------------------------------------- themes

#[test]
fn every_theme_file_parses() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("themes");
    let mut names = Vec::new();
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        assert_eq!(
            p.extension().unwrap(),
            "toml",
            "only themes in themes/: {p:?}"
        );
        let t = Theme::load(p.to_str().unwrap(), None, false).unwrap_or_else(|e| panic!("{e}"));
        // Every built-in sets every slot itself (no reliance on defaults).
        let text = std::fs::read_to_string(&p).unwrap();
        for slot in SLOT_NAMES {
            assert!(
                text.contains(&format!("\n{slot} = ")),
                "{p:?} lacks slot {slot}"
            );
        }
        names.push(t.name.clone());
        // The embedded copy is the same theme.
        let b = Theme::builtin(&t.name).expect("embedded").unwrap();
        assert_eq!(
            (b.slots, b.colormap, b.monochrome),
            (t.slots, t.colormap, t.monochrome)
        );
    }
    names.sort();
    assert_eq!(
        names,
        [
            "colorblind",
            "default",
            "high-contrast",
            "monochrome",
            "night"
        ]
    );
    let d = Theme::default();
    assert_eq!(d.slots.candidate, Color::Rgb(0xff, 0x40, 0x40));
    assert_eq!(d.slots.reference, Color::Rgb(0x32, 0xff, 0x32));
    // The colour-blind theme's image is grey: its overlays stand out.
    assert_eq!(
        Theme::builtin("colorblind").unwrap().unwrap().colormap,
        Colormap::Grey
    );
}

#[test]
fn theme_errors_name_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let p = write(
        "typo.toml",
        "colormap = \"grey\"\n[slots]\ncandidate = \"#ff0000\"\ncandidat = \"#00ff00\"\n",
    );
    let e = Theme::load(p.to_str().unwrap(), None, false).unwrap_err();
    assert!(matches!(e, ThemeError::Parse { line: 4, .. }), "{e:?}");
    assert_eq!(
        e.to_string(),
        format!(
            "theme file {}, line 4: unknown field `candidat`, expected one of `candidate`, `target`, \
             `reference`, `fiber`, `companion`, `selection`, `plot_separation`, `plot_r`, `plot_r_avg`, \
             `text`, `muted`, `warning`, `error`, `border`, `background`",
            p.display()
        )
    );
    let p = write("top.toml", "colour_map = \"grey\"\n");
    let e = Theme::load(p.to_str().unwrap(), None, false).unwrap_err();
    assert!(
        e.to_string().starts_with(&format!(
            "theme file {}, line 1: unknown field `colour_map`",
            p.display()
        )),
        "{e}"
    );

    let p = write("badhex.toml", "[slots]\ncandidate = \"#12345z\"\n");
    let e = Theme::load(p.to_str().unwrap(), None, false).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "theme file {}: key `slots.candidate`: `#12345z` is not a colour (expected \"#rrggbb\")",
            p.display()
        )
    );
    let p = write(
        "badname.toml",
        "[palette]\nred = \"#ff0000\"\n[slots]\nfiber = \"lime\"\n",
    );
    let e = Theme::load(p.to_str().unwrap(), None, false).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "theme file {}: key `slots.fiber`: `lime` is not a palette colour (palette: red)",
            p.display()
        )
    );
    let p = write("badpal.toml", "[palette]\nred = \"crimson\"\n");
    let e = Theme::load(p.to_str().unwrap(), None, false).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "theme file {}: key `palette.red`: `crimson` is not a colour (expected \"#rrggbb\" or 0..255)",
            p.display()
        )
    );
    let p = write("badidx.toml", "[slots]\ntext = 300\n");
    let e = Theme::load(p.to_str().unwrap(), None, false).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "theme file {}: key `slots.text`: colour index 300 is outside 0..255",
            p.display()
        )
    );

    let e = Theme::load("nosuch", Some(dir.path()), false).unwrap_err();
    assert!(e.to_string().starts_with("unknown theme `nosuch` (built-in themes: default, high-contrast, colorblind, monochrome"), "{e}");
}

#[test]
fn user_themes_override_and_no_color_gives_monochrome() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("default.toml"),
        "[slots]\ncandidate = 196\ntarget = \"#010203\"\n",
    )
    .unwrap();
    std::fs::write(dir.path().join("night.toml"), "colormap = \"inferno\"\n").unwrap();
    let t = Theme::load("default", Some(dir.path()), false).unwrap();
    assert_eq!(t.slots.candidate, Color::Indexed(196));
    assert_eq!(t.slots.target, Color::Rgb(1, 2, 3));
    // Slots left out fall back to the built-in default.
    assert_eq!(t.slots.reference, Theme::default().slots.reference);
    assert_eq!(
        Theme::load("night", Some(dir.path()), false)
            .unwrap()
            .colormap,
        Colormap::Inferno
    );
    assert_eq!(
        Theme::available(Some(dir.path())),
        [
            "default",
            "high-contrast",
            "colorblind",
            "monochrome",
            "night"
        ]
    );
    // Without the user directory the built-in is used.
    assert_eq!(
        Theme::load("default", None, false).unwrap(),
        Theme::default()
    );

    // NO_COLOR: whatever was asked for, no colour.
    let m = Theme::load("high-contrast", Some(dir.path()), true).unwrap();
    assert!(m.monochrome);
    assert_eq!(m.color_depth(ColorDepth::TrueColor), ColorDepth::Mono);
    let o = m.overlay_colors();
    for c in [
        o.candidate,
        o.target,
        o.reference,
        o.fiber,
        o.companion,
        o.selection,
        o.background,
    ] {
        assert_eq!(c, Color::Reset);
    }
    assert_eq!(
        Theme::default().color_depth(ColorDepth::Indexed256),
        ColorDepth::Indexed256
    );
    assert_eq!(
        Theme::default().to_256().slots.candidate,
        Color::Indexed(203)
    );

    assert_eq!(
        user_theme_dir(Some("/cfg"), Some("/home/u")),
        Some(std::path::PathBuf::from("/cfg/smfcouple/themes"))
    );
    assert_eq!(
        user_theme_dir(None, Some("/home/u")),
        Some(std::path::PathBuf::from("/home/u/.config/smfcouple/themes"))
    );
    assert_eq!(user_theme_dir(None, None), None);
    assert!(no_color_requested(Some("1")));
    assert!(!no_color_requested(Some("")));
    assert!(!no_color_requested(None));
}

// ---------------------------------------------------------------- bandwidth

/// Bytes of each new frame after the first, over a 10-frame sequence of
/// 256×256 noisy frames (σ = 5 ADU, three stars) drawn at 160×48 cells.
fn sequence_bytes(
    mode: RenderMode,
    stretch: StretchParams,
    depth: ColorDepth,
    levels: u8,
    deadband: u8,
) -> (u64, u64, u64) {
    let stars = [
        (80.3, 100.6, 3000.0),
        (150.0, 60.2, 1500.0),
        (190.4, 170.5, 800.0),
    ];
    let frames: Vec<Image> = (0..10)
        .map(|k| camera_frame(256, 256, 100 + k, 5.0, &stars))
        .collect();
    let refs: Vec<&Image> = frames.iter().collect();
    let setup = ProbeSetup {
        size: (160, 48),
        mode,
        stretch,
        lut: ColorLut::new(Colormap::Grey, levels, depth),
        levels,
        view: None,
        marks: vec![
            Mark::candidate(Point::new(80.3, 100.6), 3.0),
            Mark::fiber(Point::new(120.0, 120.0)),
        ],
        deadband,
    };
    let c = probe_sequence(&refs, &setup).unwrap();
    let next = &c[1..];
    (
        c[0],
        next.iter().sum::<u64>() / next.len() as u64,
        *next.iter().max().unwrap(),
    )
}

#[test]
fn bandwidth_per_new_frame() {
    let zscale = StretchParams::default();
    let asinh = StretchParams {
        limits: Limits::MinMax,
        stretch: Stretch::ASINH,
    };
    let tc = ColorDepth::TrueColor;
    let (lv, db) = (DEFAULT_LEVELS, DEFAULT_DEADBAND);
    let rows = [
        (
            "half-block zscale, defaults",
            RenderMode::HalfBlock,
            zscale,
            tc,
            lv,
            db,
        ),
        (
            "half-block zscale, 256 colours, defaults",
            RenderMode::HalfBlock,
            zscale,
            ColorDepth::Indexed256,
            lv,
            db,
        ),
        (
            "half-block zscale, exact (deadband 0)",
            RenderMode::HalfBlock,
            zscale,
            tc,
            lv,
            0,
        ),
        (
            "half-block minmax+asinh, exact",
            RenderMode::HalfBlock,
            asinh,
            tc,
            lv,
            0,
        ),
        (
            "braille zscale, threshold 0.6, defaults",
            RenderMode::BRAILLE,
            zscale,
            tc,
            lv,
            db,
        ),
        (
            "braille zscale, threshold 0.6, exact",
            RenderMode::BRAILLE,
            zscale,
            tc,
            lv,
            0,
        ),
        (
            "braille zscale, ordered dither, exact",
            RenderMode::Braille(Dither::Ordered),
            zscale,
            tc,
            lv,
            0,
        ),
    ];
    eprintln!("bytes at 160x48 per 256x256 frame: first draw / mean next / max next");
    let mut got = Vec::new();
    for (name, mode, st, depth, lv, db) in rows {
        let r = sequence_bytes(mode, st, depth, lv, db);
        eprintln!("  {name:44} {:>7} {:>7} {:>7}", r.0, r.1, r.2);
        got.push(r);
    }
    // Targets: ≤ 60 KB half-block, ≤ 25 KB braille per new frame, with the
    // default settings.
    assert!(got[0].2 <= 60_000, "half-block {:?}", got[0]);
    assert!(got[1].2 <= 60_000, "half-block 256 {:?}", got[1]);
    assert!(got[4].2 <= 25_000, "braille {:?}", got[4]);
    assert!(got[5].2 <= 25_000, "braille exact {:?}", got[5]);
    // The deadband is what makes zscale affordable: exact frames repaint
    // nearly every cell.
    assert!(got[2].1 > 3 * got[0].1, "{:?} vs {:?}", got[2], got[0]);
    // Every draw is one synchronized update: DEC 2026 set ... reset.
    let (a, b) = (
        camera_frame(64, 64, 1, 5.0, &[]),
        camera_frame(64, 64, 2, 5.0, &[]),
    );
    let setup = ProbeSetup {
        size: (20, 10),
        mode: RenderMode::HalfBlock,
        stretch: zscale,
        lut: ColorLut::new(Colormap::Grey, 8, tc),
        levels: 8,
        view: None,
        marks: vec![],
        deadband: 0,
    };
    let r = probe(&a, &b, &setup).unwrap();
    assert!(r.first > 20 * 10 * 3 && r.next > 0, "{r:?}");
    // The two-frame probe at the defaults agrees with the sequence figures.
    let stars = [
        (80.3, 100.6, 3000.0),
        (150.0, 60.2, 1500.0),
        (190.4, 170.5, 800.0),
    ];
    let (a, b) = (
        camera_frame(256, 256, 11, 5.0, &stars),
        camera_frame(256, 256, 12, 5.0, &stars),
    );
    let r = probe(
        &a,
        &b,
        &ProbeSetup::defaults((160, 48), RenderMode::HalfBlock),
    )
    .unwrap();
    eprintln!("  probe(prev, next), half-block defaults: {r:?}");
    assert!(r.next <= 60_000, "{r:?}");
    let r = probe(
        &a,
        &b,
        &ProbeSetup::defaults((160, 48), RenderMode::BRAILLE),
    )
    .unwrap();
    eprintln!("  probe(prev, next), braille defaults: {r:?}");
    assert!(r.next <= 25_000, "{r:?}");
}

#[test]
fn draws_are_synchronized_updates() {
    use ratatui::Terminal;
    use ratatui::backend::CrosstermBackend;
    use std::sync::{Arc, Mutex};
    #[derive(Clone, Default)]
    struct Sink(Arc<Mutex<Vec<u8>>>);
    impl std::io::Write for Sink {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    let sink = Sink::default();
    let area = Rect::new(0, 0, 10, 4);
    let mut term = Terminal::with_options(
        CrosstermBackend::new(sink.clone()),
        ratatui::TerminalOptions {
            viewport: ratatui::Viewport::Fixed(area),
        },
    )
    .unwrap();
    draw_synchronized(&mut term, |f| {
        f.render_widget(ratatui::widgets::Paragraph::new("hi"), f.area())
    })
    .unwrap();
    let out = String::from_utf8(sink.0.lock().unwrap().clone()).unwrap();
    assert!(out.starts_with("\x1b[?2026h"), "{out:?}");
    assert!(out.ends_with("\x1b[?2026l"), "{out:?}");
    assert!(out.contains("hi"));
}

#[test]
fn bad_view_and_marks_do_not_break_a_draw() {
    let (img, _) = scene();
    let area = Rect::new(0, 0, 30, 12);
    let lm = LevelMap::for_image(&img, &StretchParams::default(), 8);
    let lut = ColorLut::new(Colormap::Grey, 8, ColorDepth::TrueColor);
    let marks = vec![
        Mark::candidate(Point::new(f64::NAN, 3.0), 3.0).with_label("nan"),
        Mark::candidate(Point::new(10.0, 10.0), 1e12),
        Mark::fiber(Point::new(f64::INFINITY, 0.0)),
        Mark::centroid(Point::new(-1e300, 1e300)),
    ];
    for zoom in [0.0, -3.0, 1e-12, 1e12, f64::NAN, f64::INFINITY] {
        for mode in [RenderMode::HalfBlock, RenderMode::BRAILLE] {
            let view = Viewport {
                zoom,
                center: Point::new(f64::NAN, 2.0),
                ..Viewport::centered(40, 48)
            };
            let w = ImageView::new(&img, &lm, &lut, view, mode).marks(&marks);
            let mut buf = Buffer::empty(Rect::new(0, 0, 25, 10)); // smaller than the area
            w.render(area, &mut buf);
            let map = w.map(area);
            assert!(map.view.zoom.is_finite() && map.view.zoom > 0.0);
            let _ = map.cell_to_image(5, 5);
        }
    }
    // Empty and all-NaN images.
    let empty = Array2::<f32>::zeros((0, 0));
    let nan = Array2::from_elem((8, 8), f32::NAN);
    for im in [&empty, &nan] {
        let lm = LevelMap::for_image(im, &StretchParams::default(), 8);
        let mut buf = Buffer::empty(area);
        ImageView::new(
            im,
            &lm,
            &lut,
            Viewport::centered(8, 8),
            RenderMode::HalfBlock,
        )
        .render(area, &mut buf);
        assert!(
            buf.content()
                .iter()
                .all(|c| c.fg == Color::Reset && c.bg == Color::Reset)
        );
    }
    // A stretch parameter without an inverse falls back to linear.
    let m = LevelMap::new(0.0, 10.0, Stretch::Log { a: -1.0 }, 11);
    assert_eq!(m.level(5.0), 5);
}

#[test]
fn zoom_about_keeps_the_anchor_and_pan_follows_the_screen() {
    let area = Rect::new(0, 0, 60, 20);
    let mode = RenderMode::HalfBlock;
    let mut v = Viewport::centered(100, 80);
    let anchor = Point::new(70.0, 20.0);
    let before = ViewMap::new(area, mode, v, (100, 80)).image_to_dot(anchor);
    v.zoom_about(3.0, anchor);
    assert_eq!(v.zoom, 3.0);
    let after = ViewMap::new(area, mode, v, (100, 80)).image_to_dot(anchor);
    assert!((before.0 - after.0).abs() < 1e-9 && (before.1 - after.1).abs() < 1e-9);
    v.zoom_in();
    assert_eq!(v.zoom, 6.0);
    v.zoom_out();
    v.zoom_out();
    assert_eq!(v.zoom, 1.5);
    for _ in 0..20 {
        v.zoom_in();
    }
    assert_eq!(v.zoom, Viewport::MAX_ZOOM);
    // Pan one cell right and one down: the content moves left and up, so
    // the point that was one cell right/down is now at the old position.
    let mut v = Viewport::centered(100, 80);
    for y_up in [true, false] {
        v.y_up = y_up;
        let m0 = ViewMap::new(area, mode, v, (100, 80));
        let target = m0.cell_to_image(31, 11).unwrap();
        let mut w = v;
        w.pan_cells(1, 1, mode);
        let m1 = ViewMap::new(area, mode, w, (100, 80));
        assert!(
            m1.cell_to_image(30, 10).unwrap().dist(target) < 1e-9,
            "y_up {y_up}"
        );
    }
}

#[test]
fn the_terminal_shows_what_the_buffer_holds() {
    // Play the bytes of a live sequence (conditional replenishment on)
    // into a terminal emulator: after each frame the emulated screen must
    // equal the widget's own rendering of what the memory kept.
    use ratatui::Terminal;
    use ratatui::backend::CrosstermBackend;
    use smfcouple::tui::image_view::DotMemory;
    use std::sync::{Arc, Mutex};
    #[derive(Clone, Default)]
    struct Sink(Arc<Mutex<Vec<u8>>>);
    impl std::io::Write for Sink {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    let (w, h) = (48u16, 16u16);
    let area = Rect::new(0, 0, w, h);
    let sink = Sink::default();
    let mut term = Terminal::with_options(
        CrosstermBackend::new(sink.clone()),
        ratatui::TerminalOptions {
            viewport: ratatui::Viewport::Fixed(area),
        },
    )
    .unwrap();
    let nz = |n: u16| std::num::NonZeroU16::new(n).unwrap();
    let mut vt = vt100::Parser::new(nz(h), nz(w), 0);
    let mut memory = DotMemory::new(DEFAULT_DEADBAND);
    let lut = ColorLut::new(Colormap::Viridis, 24, ColorDepth::TrueColor);
    for (k, mode) in [
        RenderMode::HalfBlock,
        RenderMode::HalfBlock,
        RenderMode::BRAILLE,
        RenderMode::BRAILLE,
    ]
    .into_iter()
    .enumerate()
    {
        let img = camera_frame(
            64,
            48,
            50 + k as u64,
            5.0,
            &[(20.0 + k as f64, 30.0, 900.0)],
        );
        let lm = LevelMap::for_image(&img, &StretchParams::default(), 24);
        let view = Viewport::fit(64, 48, area, mode);
        let marks = [Mark::candidate(Point::new(20.0 + k as f64, 30.0), 3.0).with_label("0")];
        let widget = ImageView::new(&img, &lm, &lut, view, mode).marks(&marks);
        let mut expected = Buffer::empty(area);
        draw_synchronized(&mut term, |f| {
            f.render_stateful_widget(widget, f.area(), &mut memory);
            expected = f.buffer_mut().clone();
        })
        .unwrap();
        vt.process(&std::mem::take(&mut *sink.0.lock().unwrap()));
        let to_vt = |c: Color| match c {
            Color::Reset => vt100::Color::Default,
            Color::Rgb(r, g, b) => vt100::Color::Rgb(r, g, b),
            Color::Indexed(i) => vt100::Color::Idx(i),
            other => panic!("unexpected colour {other:?}"),
        };
        for y in 0..h {
            for x in 0..w {
                let want = &expected[(x, y)];
                let got = vt.screen().cell(y, x).unwrap();
                // A cell never written reads "", one written blank " ".
                let got_sym = if got.contents().is_empty() {
                    " "
                } else {
                    got.contents()
                };
                assert_eq!(got_sym, want.symbol(), "frame {k} cell ({x},{y})");
                assert_eq!(got.fgcolor(), to_vt(want.fg), "frame {k} fg ({x},{y})");
                assert_eq!(got.bgcolor(), to_vt(want.bg), "frame {k} bg ({x},{y})");
            }
        }
    }
}

/// Every mark on a dark, flat field, so the shapes read directly.
fn render_marks(mode: RenderMode) -> Buffer {
    let img = Array2::<f32>::zeros((24, 36));
    let area = Rect::new(0, 0, 36, 12);
    let lm = LevelMap::new(0.0, 1.0, Stretch::Linear, 8);
    let lut = ColorLut::new(Colormap::Grey, 8, ColorDepth::TrueColor);
    let marks = [
        Mark::candidate(Point::new(7.0, 12.0), 4.0).with_label("0"),
        Mark::selection(Point::new(7.0, 12.0), 4.0),
        Mark::centroid(Point::new(7.0, 12.0)),
        Mark::reference(Point::new(21.0, 17.0), 2.5),
        Mark::fiber(Point::new(21.0, 7.0)),
        Mark::companion(Point::new(31.0, 12.0)).with_label("B"),
    ];
    let view = Viewport::fit(36, 24, area, mode);
    let mut buf = Buffer::empty(area);
    ImageView::new(&img, &lm, &lut, view, mode)
        .marks(&marks)
        .colors(Theme::default().overlay_colors())
        .render(area, &mut buf);
    buf
}

/// The margins beside an image narrower than its panel are the theme's
/// background, not half-blocks in the terminal's default foreground.
#[test]
fn margins_are_background_not_bright_bars() {
    let img = Array2::from_shape_fn((24, 12), |(y, x)| (x + y) as f32);
    let area = Rect::new(0, 0, 40, 12);
    let lm = LevelMap::new(0.0, 40.0, Stretch::Linear, 8);
    let lut = ColorLut::new(Colormap::Grey, 8, ColorDepth::TrueColor);
    let view = Viewport::fit(12, 24, area, RenderMode::HalfBlock);
    let mut buf = Buffer::empty(area);
    ImageView::new(&img, &lm, &lut, view, RenderMode::HalfBlock)
        .colors(Theme::default().overlay_colors())
        .render(area, &mut buf);
    let mut margin = 0;
    for y in 0..area.height {
        for x in 0..area.width {
            let c = &buf[(x, y)];
            assert!(
                !(c.fg == Color::Reset && c.symbol() != " "),
                "cell ({x}, {y}): {:?} in the terminal's default foreground",
                c.symbol()
            );
            if c.symbol() == " " {
                margin += 1;
            }
        }
    }
    // An image 12 px wide in 40 columns: at least 20 columns of margin.
    assert!(margin >= 20 * 12, "{margin} margin cells");
}

/// Crowded candidates: labels never overlap (each run of label cells is
/// one whole label, each label at most once), they go around their marks,
/// and those with no room are left out, the first marks placed first.
#[test]
fn crowded_labels_never_overlap() {
    let img = Array2::<f32>::zeros((24, 36));
    let area = Rect::new(0, 0, 36, 12);
    let lm = LevelMap::new(0.0, 1.0, Stretch::Linear, 8);
    let lut = ColorLut::new(Colormap::Grey, 8, ColorDepth::TrueColor);
    // Twelve candidates 2 px apart on one row, labelled 10..21.
    let marks: Vec<Mark> = (0..12)
        .map(|k| {
            Mark::candidate(Point::new(6.0 + 2.0 * k as f64, 12.0), 0.5)
                .with_label((10 + k).to_string())
        })
        .collect();
    for mode in [RenderMode::HalfBlock, RenderMode::BRAILLE] {
        let view = Viewport::fit(36, 24, area, mode);
        let mut buf = Buffer::empty(area);
        ImageView::new(&img, &lm, &lut, view, mode)
            .marks(&marks)
            .colors(Theme::default().overlay_colors())
            .render(area, &mut buf);
        let mut runs = Vec::new();
        for y in 0..area.height {
            let mut run = String::new();
            for x in 0..=area.width {
                let c = (x < area.width).then(|| &buf[(x, y)]);
                match c {
                    Some(c) if c.modifier.contains(ratatui::style::Modifier::BOLD) => {
                        run.push_str(c.symbol())
                    }
                    _ => {
                        if !run.is_empty() {
                            runs.push(std::mem::take(&mut run));
                        }
                    }
                }
            }
        }
        let labels: Vec<String> = (10..22).map(|k: i32| k.to_string()).collect();
        for r in &runs {
            assert!(
                labels.contains(r),
                "{mode:?}: label cells {r:?} in {runs:?}"
            );
        }
        let mut seen = runs.clone();
        seen.sort();
        seen.dedup();
        assert_eq!(seen.len(), runs.len(), "{runs:?}");
        // The first (brightest) mark always gets its label.
        assert!(runs.contains(&"10".to_string()), "{mode:?}: {runs:?}");
        assert!(runs.len() >= 4, "{mode:?}: {runs:?}");
    }
}

#[test]
fn snapshot_marks() {
    let hb = render_marks(RenderMode::HalfBlock);
    insta::assert_snapshot!("marks_half_block_styles", buffer_style_map(&hb));
    let br = render_marks(RenderMode::BRAILLE);
    insta::assert_snapshot!("marks_braille_text", buffer_text(&br));
    insta::assert_snapshot!("marks_braille_styles", buffer_style_map(&br));
}

#[test]
fn a_colour_table_of_another_size_is_resampled() {
    let img = Array2::from_shape_fn((4, 5), |(_, x)| x as f32);
    let lm = LevelMap::new(0.0, 4.0, Stretch::Linear, 5);
    let lut = ColorLut::new(Colormap::Grey, 3, ColorDepth::TrueColor); // 0, 128, 255
    let area = Rect::new(0, 0, 5, 2);
    let view = Viewport {
        y_up: false,
        ..Viewport::centered(5, 4)
    };
    let mut buf = Buffer::empty(area);
    ImageView::new(&img, &lm, &lut, view, RenderMode::HalfBlock).render(area, &mut buf);
    let row: Vec<Color> = (0..5).map(|x| buf[(x, 0)].fg).collect();
    let g = |v| Color::Rgb(v, v, v);
    assert_eq!(row, [g(0), g(128), g(128), g(255), g(255)]);
}

/// The colour bar alone: over 0..230 ADU with 24 linear levels and a
/// 30-cell row, the labels "0.0" and "230.0 ADU" take 5 and 11 cells and
/// the 14 cells between run through the levels in order, 0 first and 23
/// last, each cell the level of ADU 230·i/13; in glyph shades (8 colours,
/// NO_COLOR) from ' ' to '█'; in a row too narrow for the labels, the
/// colours alone.
#[test]
fn colour_bar_cells_and_labels() {
    use smfcouple::tui::image_view::ColorBar;
    let levels = LevelMap::new(0.0, 230.0, Stretch::Linear, 24);
    let lut = ColorLut::new(Colormap::Grey, 24, ColorDepth::TrueColor);
    let bar = ColorBar::new(&levels, &lut);
    let area = Rect::new(0, 0, 30, 1);
    let mut buf = Buffer::empty(area);
    (&bar).render(area, &mut buf);
    let text = buffer_text(&buf);
    assert!(text.starts_with(" 0.0 ▀"), "{text}");
    assert!(text.trim_end().ends_with("▀ 230.0 ADU"), "{text}");
    let strip = bar.strip(area);
    assert_eq!((strip.x, strip.width), (5, 14));
    let want: Vec<u8> = (0..14)
        .map(|i| levels.level(230.0 * i as f32 / 13.0))
        .collect();
    let got: Vec<u8> = (0..14).map(|i| bar.level_at(i, 14)).collect();
    assert_eq!(got, want);
    assert_eq!((got[0], got[13]), (0, 23));
    assert!(got.windows(2).all(|p| p[0] <= p[1]));
    for (i, &l) in got.iter().enumerate() {
        let c = &buf[(5 + i as u16, 0)];
        assert_eq!((c.fg, c.bg), (lut.get(l), lut.get(l)), "cell {i}");
    }
    // Glyph shades.
    let mono = ColorLut::new(Colormap::Grey, 24, ColorDepth::Mono);
    let mut buf = Buffer::empty(area);
    (&ColorBar::new(&levels, &mono)).render(area, &mut buf);
    let cells: Vec<&str> = (5..19).map(|x| buf[(x, 0)].symbol()).collect();
    assert_eq!((cells[0], cells[13]), (" ", "█"), "{cells:?}");
    assert!(cells.iter().all(|c| [" ", "░", "▒", "▓", "█"].contains(c)));
    assert!(buf.content().iter().all(|c| c.fg == Color::Reset));
    // Too narrow for the labels: 12 cells of colour, no text.
    let narrow = Rect::new(0, 0, 12, 1);
    let mut buf = Buffer::empty(narrow);
    (&bar).render(narrow, &mut buf);
    assert_eq!(bar.strip(narrow), narrow);
    assert_eq!(buffer_text(&buf).trim_end(), "▀".repeat(12));
}
