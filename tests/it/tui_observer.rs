//! What the observer keeps of a night: the screen saved as text with its
//! colours and as a PNG picture, the frame shown saved as FITS (`S`), and
//! the header overlay (`h`) of a replayed frame read from its file.

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::Color;
use smfcouple::commands::headless::build_replay;
use smfcouple::core::acquire::{AcquireConfig, Level};
use smfcouple::core::closed_loop::{ClosedLoop, Script};
use smfcouple::core::sim::scene::Scene;
use smfcouple::io::archive::Archive;
use smfcouple::io::fits::scene_keys;
use smfcouple::io::fits::{
    FrameLocation, frame_header, read_frame_keys, read_frames, read_location_header,
};
use smfcouple::tui::app::{App, Request};
use smfcouple::tui::driver::{Control, Stats, interactive_loop, step_update};
use smfcouple::tui::header_view;
use smfcouple::tui::image_view::RenderMode;
use smfcouple::tui::layout;
use smfcouple::tui::replay::{Replayer, Source};
use smfcouple::tui::save::{self, CELL_PX};
use smfcouple::tui::style_map::buffer_text;
use smfcouple::tui::theme::Theme;
use std::path::Path;

const W: u16 = 120;
const H: u16 = 40;

fn press(app: &mut App, c: char) -> Vec<Request> {
    let m = if c.is_ascii_uppercase() {
        KeyModifiers::SHIFT
    } else {
        KeyModifiers::NONE
    };
    app.handle_key(&KeyEvent::new(KeyCode::Char(c), m))
}

/// The default scene a few frames in, drawn once as the terminal shows it.
fn live_app() -> (ClosedLoop, App, Buffer) {
    let scene = Scene::default();
    let mut cl = interactive_loop(scene.clone(), 1, AcquireConfig::default()).unwrap();
    let mut app = App::new(Theme::default(), true, RenderMode::HalfBlock);
    app.scene_keys = scene_keys(&scene);
    for _ in 0..4 {
        let u = step_update(&mut cl, Vec::new(), Stats::default());
        app.on_update(u);
    }
    let mut term = Terminal::new(TestBackend::new(W, H)).unwrap();
    term.draw(|f| layout::draw(&mut app, f)).unwrap();
    let buf = term.backend().buffer().clone();
    (cl, app, buf)
}

fn rgb(c: Color) -> (u8, u8, u8) {
    match c {
        Color::Rgb(r, g, b) => (r, g, b),
        other => panic!("{other:?} is not a true colour"),
    }
}

/// The screen saved is the screen shown, and saving it leaves the
/// display's bookkeeping alone.
#[test]
fn the_saved_screen_is_the_screen_shown() {
    let (_cl, mut app, shown) = live_app();
    let before = (app.dirty, app.shown, app.last_drawn);
    let buf = save::screen(&mut app, Rect::new(0, 0, W, H));
    assert_eq!(buf, shown);
    assert_eq!((app.dirty, app.shown, app.last_drawn), before);
}

/// The text file: the screen's characters with the theme's colours as
/// 24-bit escape sequences, one line per row, each ending in a reset.
#[test]
fn the_text_file_has_the_screen_and_its_colours() {
    let (_cl, app, buf) = live_app();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("screen.ans");
    save::write_ansi(&buf, &path).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(text.lines().count(), H as usize);
    assert!(text.lines().all(|l| l.ends_with("\x1b[0m")));
    let s = &app.theme.slots;
    for (what, c) in [("border", s.border), ("text", s.text), ("muted", s.muted)] {
        let (r, g, b) = rgb(c);
        assert!(
            text.contains(&format!("38;2;{r};{g};{b}")),
            "{what} {c:?} not in the text"
        );
    }
    // Without the escape sequences, the characters of the screen.
    let mut plain = String::new();
    let mut in_esc = false;
    for ch in text.chars() {
        match (in_esc, ch) {
            (false, '\x1b') => in_esc = true,
            (true, 'm') => in_esc = false,
            (true, _) => {}
            (false, c) => plain.push(c),
        }
    }
    assert_eq!(plain, buffer_text(&buf));
    assert!(plain.contains("sequence"));
}

/// The picture: 8×16 pixels a cell; a half-block image cell is its
/// foreground colour above and its background colour below; a text cell
/// has its background and some pixels of its glyph's colour.
#[test]
fn the_picture_shows_every_cell_in_its_colours() {
    let (_cl, app, buf) = live_app();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("screen.png");
    save::write_png(&buf, &path, save::default_colors(&app)).unwrap();
    let img = image::open(&path).unwrap().to_rgb8();
    if let Ok(keep) = std::env::var("KEEP_PNG") {
        std::fs::copy(&path, keep).unwrap();
    }
    assert_eq!(
        img.dimensions(),
        (W as u32 * CELL_PX.0, H as u32 * CELL_PX.1)
    );
    assert_eq!(img.dimensions(), (960, 640));
    let px = |x: u32, y: u32| {
        let p = img.get_pixel(x, y);
        (p[0], p[1], p[2])
    };
    // An image cell whose halves differ.
    let area = app.image_map.unwrap().area;
    let (cx, cy) = (area.x..area.x + area.width)
        .flat_map(|x| (area.y..area.y + area.height).map(move |y| (x, y)))
        .find(|&(x, y)| {
            let c = &buf[(x, y)];
            c.symbol() == "▀" && c.fg != c.bg
        })
        .expect("a half-block cell");
    let c = &buf[(cx, cy)];
    let (x0, y0) = (cx as u32 * 8, cy as u32 * 16);
    for (dx, dy) in [(0, 0), (4, 3), (7, 7)] {
        assert_eq!(px(x0 + dx, y0 + dy), rgb(c.fg), "upper half of {cx},{cy}");
    }
    for (dx, dy) in [(0, 8), (4, 12), (7, 15)] {
        assert_eq!(px(x0 + dx, y0 + dy), rgb(c.bg), "lower half of {cx},{cy}");
    }
    // A letter of the panel's title: its background and its glyph.
    let (tx, ty) = (0..W)
        .flat_map(|x| (0..H).map(move |y| (x, y)))
        .find(|&(x, y)| buf[(x, y)].symbol() == "q" && x > area.x + area.width)
        .expect("the q of 'sequence'");
    let t = &buf[(tx, ty)];
    let fg = rgb(t.fg);
    let cell: Vec<(u8, u8, u8)> = (0..8)
        .flat_map(|dx| (0..16).map(move |dy| (dx, dy)))
        .map(|(dx, dy)| px(tx as u32 * 8 + dx, ty as u32 * 16 + dy))
        .collect();
    let bg = save::rgb_of(t.bg, false, save::default_colors(&app));
    assert_eq!(cell[0], bg);
    // Antialiased: the glyph's pixels are those nearer its colour than
    // the background.
    let d = |a: (u8, u8, u8), b: (u8, u8, u8)| {
        let e = |x: u8, y: u8| (x as i32 - y as i32).pow(2);
        e(a.0, b.0) + e(a.1, b.1) + e(a.2, b.2)
    };
    let inked = cell.iter().filter(|&&p| d(p, fg) < d(p, bg)).count();
    assert!((3..64).contains(&inked), "{inked} pixels of the glyph");
}

/// `S` asks the terminal loop to save; the save writes the three files
/// into the save directory, the FITS file reads back as the frame shown,
/// and a second save takes new names.
#[test]
fn the_save_key_writes_the_screen_and_the_frame() {
    let (_cl, mut app, _) = live_app();
    assert_eq!(press(&mut app, 'S'), vec![Request::Save]);
    let dir = tempfile::tempdir().unwrap();
    app.save_dir = Some(dir.path().join("night"));
    let saved = save::save(&mut app, Rect::new(0, 0, W, H)).unwrap();
    assert!(saved.failed.is_empty(), "{:?}", saved.failed);
    let night = dir.path().join("night");
    let names = ["screen_00003.ans", "screen_00003.png", "frame_00003.fits"];
    assert_eq!(
        saved.written,
        names.iter().map(|n| night.join(n)).collect::<Vec<_>>()
    );
    let (level, text) = saved.message(&night);
    assert_eq!(level, Level::Info);
    assert_eq!(
        text,
        format!(
            "saved screen_00003.ans, screen_00003.png, frame_00003.fits in {}",
            night.display()
        )
    );
    // The FITS file is the frame, with the scene's keys.
    let frame = app.frame.clone().unwrap();
    let back = read_frames(night.join("frame_00003.fits")).unwrap();
    assert_eq!(back.len(), 1);
    let mut meta = back[0].meta.clone();
    assert!(
        meta.source
            .take()
            .unwrap()
            .to_string()
            .ends_with("frame_00003.fits[HDU 0]")
    );
    let mut want = frame.meta.clone();
    want.source = None;
    assert_eq!(meta, want);
    assert_eq!(back[0].image, frame.image);
    assert_eq!(back[0].fields, frame.fields);
    let keys = read_frame_keys(night.join("frame_00003.fits")).unwrap();
    assert_eq!(keys, app.scene_keys);
    // What the live header view shows is what the file holds after its
    // structural keys: the same cards in the same order, the same values.
    let shown = frame_header(&frame, &app.scene_keys);
    let file = read_location_header(&FrameLocation {
        path: night.join("frame_00003.fits").display().to_string(),
        hdu: 0,
        plane: None,
    })
    .unwrap();
    // cfitsio's two COMMENT cards name the FITS standard.
    let structural = [
        "SIMPLE", "BITPIX", "NAXIS", "NAXIS1", "NAXIS2", "EXTEND", "COMMENT",
    ];
    let file: Vec<_> = file
        .into_iter()
        .filter(|c| !structural.contains(&c.name.as_str()))
        .collect();
    assert_eq!(
        file.iter().map(|c| &c.name).collect::<Vec<_>>(),
        shown.iter().map(|c| &c.name).collect::<Vec<_>>()
    );
    for (f, s) in file.iter().zip(&shown) {
        let num = |v: &str| v.replace('D', "E").parse::<f64>().ok();
        match (num(&f.value), num(&s.value)) {
            (Some(a), Some(b)) => assert_eq!(a, b, "{}", f.name),
            _ => assert_eq!(f.value, s.value, "{}", f.name),
        }
        assert_eq!(f.comment, s.comment, "{}", f.name);
    }
    // Nothing is overwritten.
    let again = save::save(&mut app, Rect::new(0, 0, W, H)).unwrap();
    assert_eq!(again.written[0], night.join("screen_00003_1.ans"));
    assert_eq!(again.written[2], night.join("frame_00003_1.fits"));
    // No frame yet: nothing to save.
    let mut empty = App::new(Theme::default(), true, RenderMode::HalfBlock);
    assert!(save::save(&mut empty, Rect::new(0, 0, W, H)).is_err());
}

/// A replayed frame's header is read from its file, structural keys
/// included, and follows the frame when it changes.
#[test]
fn the_header_of_a_replayed_frame_comes_from_its_file() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-frames/single");
    let archive = Archive::open(dir.to_str().unwrap()).unwrap();
    let scene = Scene::preset("single").unwrap();
    let rl = build_replay(
        &archive,
        &scene,
        AcquireConfig::default(),
        Script::default(),
    )
    .unwrap();
    let mut r = Replayer::new(Source::Archive(archive), rl);
    let mut app = App::new(Theme::default(), true, RenderMode::HalfBlock);
    app.on_update(r.seek(7).unwrap());
    assert!(header_view::due(&app).is_none(), "closed: nothing to read");
    assert!(press(&mut app, 'h').is_empty());
    let origin = app.frame.as_ref().unwrap().meta.source.clone().unwrap();
    let source = origin.location().cloned().unwrap();
    assert!(
        source.to_string().ends_with("frame_00007.fits[HDU 1]"),
        "{source}"
    );
    assert_eq!(header_view::due(&app), Some(source.clone()));
    let mut term = Terminal::new(TestBackend::new(140, 44)).unwrap();
    term.draw(|f| layout::draw(&mut app, f)).unwrap();
    let text = buffer_text(term.backend().buffer());
    assert!(text.contains("reading the header…"), "{text}");
    // What the terminal loop does between draws.
    header_view::refresh(&mut app);
    assert!(header_view::due(&app).is_none());
    let fh = app.file_header.clone().unwrap();
    let cards = fh.cards.unwrap();
    let value = |name: &str| {
        cards
            .iter()
            .find(|c| c.name == name)
            .map(|c| c.value.clone())
    };
    // The sample frames are tile-compressed: the file's HDU is the
    // compressed image's table, as `fitsheader` shows it.
    assert_eq!(cards[0].name, "XTENSION");
    assert_eq!(value("XTENSION").as_deref(), Some("'BINTABLE'"));
    assert_eq!(value("ZIMAGE").as_deref(), Some("T"));
    assert_eq!(value("FRAMENUM").as_deref(), Some("7"));
    let f = app.frame.clone().unwrap();
    let date = f.meta.date_obs.clone().unwrap();
    assert_eq!(value("DATE-OBS"), Some(format!("'{date}'")));
    term.draw(|fr| layout::draw(&mut app, fr)).unwrap();
    let text = buffer_text(term.backend().buffer());
    assert!(text.contains("FITS header of "), "{text}");
    assert!(text.contains("XTENSION= 'BINTABLE'"), "{text}");
    assert!(text.contains("ZIMAGE  =                    T"), "{text}");
    assert!(text.contains(&format!("FRAMENUM= {:>20}", 7)), "{text}");
    assert!(text.contains(&format!("DATE-OBS= '{date}'")), "{text}");
    // The next frame: its own file's header is due.
    let u = r.control(Control::Replay(
        smfcouple::tui::replay::ReplayControl::Step(1),
    ));
    app.on_update(u.unwrap().unwrap());
    let next = header_view::due(&app).unwrap();
    assert!(
        next.to_string().ends_with("frame_00008.fits[HDU 1]"),
        "{next}"
    );
    header_view::refresh(&mut app);
    term.draw(|fr| layout::draw(&mut app, fr)).unwrap();
    let text = buffer_text(term.backend().buffer());
    assert!(text.contains(&format!("FRAMENUM= {:>20}", 8)), "{text}");
    // A file that cannot be read says why.
    let bad = header_view::read(&FrameLocation {
        path: "gone.fits".into(),
        hdu: 0,
        plane: None,
    });
    assert!(bad.cards.unwrap_err().contains("gone.fits"));
}

/// The header view's cards print as FITS writes them, and a frame's
/// location reads back into its file, HDU and plane.
#[test]
fn header_cards_and_frame_locations() {
    use smfcouple::io::fits::{FrameLocation, HeaderCard, HeaderKey, KeyValue, format_value};
    assert_eq!(format_value(&KeyValue::F64(0.05)), "0.05");
    assert_eq!(format_value(&KeyValue::F64(3.0)), "3.0");
    assert_eq!(format_value(&KeyValue::F64(2.5e-7)), "2.5E-7");
    assert_eq!(format_value(&KeyValue::Str("it's".into())), "'it''s   '");
    assert_eq!(format_value(&KeyValue::Bool(false)), "F");
    for v in [0.05, 101.37, -2.5e-7, 6.02e23, 1.0 / 3.0] {
        let text = format_value(&KeyValue::F64(v));
        assert_eq!(text.parse::<f64>().unwrap(), v, "{text}");
    }
    let card = HeaderCard::of_key(&HeaderKey::new("EXPTIME", 0.05, "exposure time (s)"));
    assert_eq!(
        card.to_string(),
        "EXPTIME =                 0.05 / exposure time (s)"
    );
    let card = HeaderCard::of_key(&HeaderKey::new("DATE-OBS", "2024-01-01", "UTC"));
    assert_eq!(card.to_string(), "DATE-OBS= '2024-01-01'         / UTC");
    let comment = HeaderCard {
        name: "COMMENT".into(),
        value: String::new(),
        comment: "a note".into(),
    };
    assert_eq!(comment.to_string(), "COMMENT a note");

    let loc = |s: &str| FrameLocation::parse(s).map(|l| (l.path, l.hdu, l.plane));
    assert_eq!(
        loc("run/f.fits[HDU 0]"),
        Some(("run/f.fits".into(), 0, None))
    );
    assert_eq!(
        loc("cube.fits plane 3"),
        Some(("cube.fits".into(), 0, Some(3)))
    );
    assert_eq!(
        loc("my plane 2.fits[HDU 3] plane 1"),
        Some(("my plane 2.fits".into(), 3, Some(1)))
    );
    assert_eq!(
        loc("my plane 2.fits[HDU 0]"),
        Some(("my plane 2.fits".into(), 0, None))
    );
    assert_eq!(loc("simulator scene single seed 1"), None);
    assert_eq!(loc("f.fits[HDU x]"), None);
    assert_eq!(loc("[HDU 0]"), None);
    // Written and read back: every form round-trips.
    for (hdu, plane) in [(0, None), (2, None), (0, Some(4)), (3, Some(1))] {
        let l = FrameLocation {
            path: "a dir/my plane 2.fits".into(),
            hdu,
            plane,
        };
        assert_eq!(FrameLocation::parse(&l.to_string()), Some(l.clone()), "{l}");
    }
}
