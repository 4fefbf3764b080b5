//! The operator interface driven frame by frame without a terminal: the
//! paper's Fig. 3 walkthrough (a–f) as text and colour snapshots, the key
//! table against the help overlay, mouse selection, the too-small screen
//! and the theme files.

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;
use smfcouple::core::acquire::{AcquireConfig, Command, Phase, SafeCause};
use smfcouple::core::closed_loop::ClosedLoop;
use smfcouple::core::sim::scene::Scene;
use smfcouple::tui::app::{App, Modal, Request};
use smfcouple::tui::driver::{Stats, interactive_loop, messages, step_update};
use smfcouple::tui::image_view::RenderMode;
use smfcouple::tui::keys::{self, Action, KEYS, Key};
use smfcouple::tui::layout;
use smfcouple::tui::style_map::{buffer_style_map, buffer_text};
use smfcouple::tui::theme::Theme;

const W: u16 = 120;
const H: u16 = 40;

/// The default scene, seed 1, with the operator at the keyboard.
struct Rig {
    cl: ClosedLoop,
    app: App,
    term: Terminal<TestBackend>,
}

impl Rig {
    fn new(mode: RenderMode) -> Rig {
        // The paper's walkthrough starts from blob_log's usual 30 ADU, a
        // crowded candidate list the operator then thins (Fig. 3a–b).
        let mut cfg = AcquireConfig::default();
        cfg.detect.threshold = 30.0;
        let cl = interactive_loop(Scene::default(), 1, cfg).unwrap();
        let app = App::new(Theme::default(), true, mode);
        Rig {
            cl,
            app,
            term: Terminal::new(TestBackend::new(W, H)).unwrap(),
        }
    }

    /// The walkthrough up to holding: two Enters on the brightest star.
    fn holding() -> Rig {
        let mut r = Rig::new(RenderMode::HalfBlock);
        r.step(3);
        r.press(enter());
        r.step(2);
        r.press(enter());
        r.step_until(400, |p| *p == Phase::Holding);
        assert_eq!(r.app.phase(), Phase::Holding);
        r
    }

    fn step(&mut self, n: usize) {
        for _ in 0..n {
            let k = self.cl.sim.frame_index() + 1;
            let stats = Stats {
                produced: k,
                processed: k,
                display_dropped: 0,
                fps: 20.0,
            };
            let u = step_update(&mut self.cl, Vec::new(), stats);
            self.app.on_update(u);
        }
    }

    /// Step until `done` holds for the app's phase, at most `max` frames.
    fn step_until(&mut self, max: usize, done: impl Fn(&Phase) -> bool) -> usize {
        for k in 0..max {
            if done(&self.app.phase()) {
                return k;
            }
            self.step(1);
        }
        panic!("phase {:?} after {max} frames", self.app.phase());
    }

    /// A key press; commands go straight to the sequence.
    fn press(&mut self, ev: KeyEvent) -> Vec<Request> {
        let reqs = self.app.handle_key(&ev);
        self.forward(&reqs);
        reqs
    }

    fn forward(&mut self, reqs: &[Request]) {
        for r in reqs {
            if let Request::Command(c) = r {
                for (l, m) in messages(&self.cl.command(c.clone())) {
                    self.app.push_message(l, m);
                }
            }
        }
    }

    fn draw(&mut self) -> Buffer {
        self.term.draw(|f| layout::draw(&mut self.app, f)).unwrap();
        self.term.backend().buffer().clone()
    }
}

fn key(c: char) -> KeyEvent {
    let m = if c.is_ascii_uppercase() {
        KeyModifiers::SHIFT
    } else {
        KeyModifiers::NONE
    };
    KeyEvent::new(KeyCode::Char(c), m)
}

fn esc() -> KeyEvent {
    KeyEvent::new(KeyCode::Esc, KeyModifiers::NONE)
}

fn enter() -> KeyEvent {
    KeyEvent::new(KeyCode::Enter, KeyModifiers::NONE)
}

/// A style map in which image cells (grey half-blocks) are written as
/// their mean grey level 0-9 and every other style (overlays, text,
/// borders) gets a letter and a legend line: the overlay and panel colours
/// are checked exactly and the image coarsely, within the 62 letters.
fn style_map_image(buf: &Buffer) -> String {
    use ratatui::style::{Color, Modifier};
    let grey = |c: Color| match c {
        Color::Rgb(r, g, b) if r == g && g == b => Some(r as u32),
        _ => None,
    };
    let letters: Vec<char> = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ"
        .chars()
        .collect();
    let mut styles: Vec<String> = Vec::new();
    let mut out = String::new();
    let a = buf.area;
    for y in a.y..a.y + a.height {
        for x in a.x..a.x + a.width {
            let c = &buf[(x, y)];
            if let (Some(f), Some(b)) = (grey(c.fg), grey(c.bg))
                && c.modifier == Modifier::empty()
                && (c.symbol() == "▀" || c.symbol() == " ")
            {
                out.push(char::from_digit((f + b) * 10 / 512, 10).unwrap());
                continue;
            }
            // Half overlay, half image: the image half is shown as "img".
            let name = |col: Color| match grey(col) {
                Some(_) if c.symbol() == "▀" => "img".to_string(),
                _ => format!("{col:?}"),
            };
            let key = format!("fg={} bg={} mod={:?}", name(c.fg), name(c.bg), c.modifier);
            let i = styles.iter().position(|k| *k == key).unwrap_or_else(|| {
                styles.push(key);
                styles.len() - 1
            });
            out.push(letters.get(i).copied().unwrap_or('?'));
        }
        out.push('\n');
    }
    out.push_str("legend:\n");
    for (i, k) in styles.iter().enumerate() {
        out.push_str(&format!(
            "  {} {k}\n",
            letters.get(i).copied().unwrap_or('?')
        ));
    }
    out
}

fn snap(name: &str, buf: &Buffer) {
    insta::assert_snapshot!(format!("{name}_text"), buffer_text(buf));
    insta::assert_snapshot!(format!("{name}_styles"), style_map_image(buf));
}

fn phase_name(r: &Rig) -> &'static str {
    r.app.phase().name()
}

/// The paper's Fig. 3 walkthrough on the default scene, seed 1, zoomed
/// ×4 from the fit onto the middle of the frame. The operator only raises
/// the threshold, presses Enter on the default highlight (the brightest
/// candidate: the star) and Enter again; the rest is automatic.
#[test]
fn walkthrough_screens_a_to_f() {
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(5);
    r.draw();
    r.press(key('+'));
    r.press(key('+'));

    // a: candidates in red, references off.
    let s = r.app.snapshot.clone().unwrap();
    let n0 = s.candidates.len();
    assert_eq!(s.phase, Phase::Detecting);
    assert!(!s.refs_on);
    assert!(n0 >= 5, "{n0} candidates");
    // The brightest candidate (the default highlight) is the star.
    let star = r.cl.sim.star_positions()[0];
    assert!(s.candidates[0].centroid.dist(star) < 2.0);
    assert_eq!(r.app.highlight, 0);
    let buf = r.draw();
    snap("walkthrough_a", &buf);

    // b: the minimum intensity raised three times: fewer candidates.
    let t0 = s.params.threshold;
    for _ in 0..3 {
        r.press(key('T'));
    }
    r.step(1);
    let s = r.app.snapshot.clone().unwrap();
    assert!((s.params.threshold - t0 * 1.25f64.powi(3)).abs() < 1e-9);
    let n1 = s.candidates.len();
    assert!(n1 < n0 && n1 >= 1, "candidates {n0} -> {n1}");
    assert!(s.candidates[0].centroid.dist(star) < 2.0);
    let buf = r.draw();
    assert!(buffer_text(&buf).contains(&format!("{:.1} ADU", t0 * 1.25f64.powi(3))));
    snap("walkthrough_b", &buf);

    // c: Enter selects the highlighted star; its filtered centroid (cyan +).
    let reqs = r.press(enter());
    assert_eq!(
        reqs,
        vec![Request::Command(smfcouple::core::acquire::Command::Select(
            0
        ))]
    );
    r.step(3);
    let s = r.app.snapshot.clone().unwrap();
    assert_eq!(s.phase, Phase::TargetSelected);
    let t = s.target.clone().unwrap();
    assert!(
        t.filtered.dist(star) < 1.5,
        "centroid {:?} star {star:?}",
        t.filtered
    );
    let buf = r.draw();
    snap("walkthrough_c", &buf);

    // d: Enter again confirms: the references go on.
    let reqs = r.press(enter());
    assert_eq!(
        reqs,
        vec![Request::Command(smfcouple::core::acquire::Command::Confirm)]
    );
    let k = r.step_until(20, |p| *p == Phase::ReferencesOn);
    r.step(1);
    assert!(r.app.snapshot.as_ref().unwrap().refs_on);
    println!("references on after {k} frames");
    let buf = r.draw();
    snap("walkthrough_d", &buf);

    // e: references identified: lime circles and the fiber X.
    let k = r.step_until(40, |p| matches!(p, Phase::Identified | Phase::Aligning));
    println!("identified after {k} more frames");
    let s = r.app.snapshot.clone().unwrap();
    let fiber = s.fiber.unwrap();
    let truth = r.cl.sim.stage().position();
    assert!(fiber.dist(truth) < 2.0, "fiber {fiber:?} true {truth:?}");
    let sep0 = s.separation.unwrap();
    assert!((30.0..40.0).contains(&sep0), "separation {sep0}");
    let buf = r.draw();
    snap("walkthrough_e", &buf);

    // f: aligned and holding.
    let k = r.step_until(400, |p| *p == Phase::Holding);
    println!("holding after {k} more frames");
    r.step(10);
    assert_eq!(phase_name(&r), "holding");
    let s = r.app.snapshot.clone().unwrap();
    assert!(s.separation.unwrap() < 1.0, "separation {:?}", s.separation);
    let buf = r.draw();
    snap("walkthrough_f", &buf);
}

/// Every key of the table is in the help overlay, and every help line,
/// read back from the screen, dispatches to the action of its row.
#[test]
fn help_overlay_lists_every_key_and_every_line_dispatches() {
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(1);
    r.press(key('?'));
    assert!(matches!(r.app.modal, Modal::Help { .. }));
    let buf = r.draw();
    let text = buffer_text(&buf);
    insta::assert_snapshot!("help_overlay_text", text.clone());
    for b in KEYS.iter().filter(|b| b.when != keys::When::Replay) {
        let label = keys::keys_label(b);
        assert!(
            text.lines()
                .any(|l| l.contains(&label) && l.contains(b.help)),
            "{label} ({}) not in the help",
            b.help
        );
    }
    // Parse the overlay: each line inside the box is "keys  help".
    let top = text
        .lines()
        .find(|l| l.contains("keys (? to close)"))
        .unwrap();
    let left = top.chars().position(|c| c == '┌').unwrap();
    let mut seen = 0;
    for line in text.lines() {
        let Some(row) = KEYS
            .iter()
            .filter(|b| b.when != keys::When::Replay)
            .find(|b| line.contains(b.help))
        else {
            continue;
        };
        let inner: String = line.chars().skip(left + 1).collect();
        let first = inner.split_whitespace().next().unwrap();
        for label in first.split('/') {
            let k: Key = keys::parse_label(label).unwrap_or_else(|| panic!("label {label}"));
            assert_eq!(
                keys::action_for(&k.event()),
                Some(row.action),
                "{label} in '{line}'"
            );
        }
        seen += 1;
    }
    // The replay keys are in the help of a replay only.
    let live = KEYS.iter().filter(|b| b.when != keys::When::Replay);
    assert_eq!(seen, live.count());
    // ? again closes it.
    r.press(key('?'));
    assert!(!matches!(r.app.modal, Modal::Help { .. }));
}

#[test]
fn key_table_has_no_key_twice_and_real_events_dispatch() {
    let mut all: Vec<Key> = Vec::new();
    for b in KEYS {
        for k in b.keys {
            assert!(!all.contains(k), "{} bound twice", k.label());
            all.push(*k);
        }
    }
    // What terminals send: Ctrl-C, Esc, a shifted letter, BackTab.
    let ev = |c, m| KeyEvent::new(c, m);
    assert_eq!(
        keys::action_for(&ev(KeyCode::Char('c'), KeyModifiers::CONTROL)),
        Some(Action::Quit)
    );
    assert_eq!(
        keys::action_for(&ev(KeyCode::Char('c'), KeyModifiers::NONE)),
        Some(Action::Colormap)
    );
    assert_eq!(
        keys::action_for(&ev(KeyCode::Esc, KeyModifiers::NONE)),
        Some(Action::Escape)
    );
    assert_eq!(
        keys::action_for(&ev(KeyCode::Char('T'), KeyModifiers::SHIFT)),
        Some(Action::RaiseThreshold)
    );
    assert_eq!(
        keys::action_for(&ev(KeyCode::BackTab, KeyModifiers::SHIFT)),
        Some(Action::PrevCandidate)
    );
    // The footer shows the phase's keys: selection while choosing, the
    // alignment toggle once the loop runs.
    let f = keys::footer_hints(&Phase::Detecting);
    assert!(f.iter().any(|(_, h)| *h == "select/confirm"));
    assert!(!f.iter().any(|(_, h)| *h == "align"));
    let f = keys::footer_hints(&Phase::Aligning);
    assert!(f.iter().any(|(_, h)| *h == "align"));
    assert!(!f.iter().any(|(_, h)| *h == "select/confirm"));
}

#[test]
fn highlight_moves_over_candidates_and_keys_outside_their_phase_are_refused() {
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(2);
    let n = r.app.snapshot.as_ref().unwrap().candidates.len();
    assert!(n >= 3);
    r.press(key('j'));
    assert_eq!(r.app.highlight, 1);
    r.press(KeyEvent::new(KeyCode::Tab, KeyModifiers::NONE));
    assert_eq!(r.app.highlight, 2);
    r.press(key('k'));
    r.press(KeyEvent::new(KeyCode::Up, KeyModifiers::NONE));
    assert_eq!(r.app.highlight, 0);
    r.press(KeyEvent::new(KeyCode::Up, KeyModifiers::NONE));
    assert_eq!(r.app.highlight, n - 1, "wraps round");
    // 'a' (alignment) means nothing before identification.
    let reqs = r.press(key('a'));
    assert!(reqs.is_empty());
    assert!(r.app.messages.back().unwrap().1.contains("not available"));
    // The view keys act at once and always.
    r.draw();
    r.press(key('b'));
    assert_eq!(r.app.mode, RenderMode::BRAILLE);
    assert_eq!(r.app.stretch.stretch.name(), "log");
    r.press(key('s'));
    assert_eq!(r.app.stretch.stretch.name(), "asinh");
    r.press(key('z'));
    assert!(matches!(
        r.app.stretch.limits,
        smfcouple::tui::stretch::Limits::ZScale(_)
    ));
    r.press(key('c'));
    assert_eq!(r.app.colormap.name(), "viridis");
    let z = r.app.current_view().zoom;
    r.press(key('+'));
    assert!((r.app.current_view().zoom - 2.0 * z).abs() < 1e-12);
    r.press(key('0'));
    assert!(r.app.view.is_none());
    assert_eq!(r.press(key('q')), vec![Request::Quit]);
}

/// A click on a blob selects it; a click on empty sky does nothing.
#[test]
fn mouse_click_selects_the_blob_under_it() {
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(3);
    r.draw();
    r.press(key('+'));
    r.press(key('+'));
    r.draw();
    let s = r.app.snapshot.clone().unwrap();
    let map = r.app.image_map.unwrap();
    let k = 2;
    let (col, row) = map.image_to_cell(s.candidates[k].centroid).unwrap();
    let reqs = r.app.click(col, row);
    assert_eq!(
        reqs,
        vec![Request::Command(smfcouple::core::acquire::Command::Select(
            k
        ))]
    );
    assert_eq!(r.app.highlight, k);
    r.forward(&reqs);
    r.step(1);
    assert_eq!(r.app.phase(), Phase::TargetSelected);
    // Far from every candidate, and outside the image.
    let empty = map
        .image_to_cell(smfcouple::core::frame::Point::new(100.0, 100.0))
        .unwrap();
    assert!(r.app.click(empty.0, empty.1).is_empty());
    assert!(r.app.click(W - 2, 3).is_empty());
    // The wheel zooms about the pointer: the point under it stays put.
    let z = r.app.current_view().zoom;
    let (col, row) = map.image_to_cell(s.candidates[0].centroid).unwrap();
    let before = map.cell_to_image(col, row).unwrap();
    r.app.scroll(col, row, true);
    r.draw();
    let map2 = r.app.image_map.unwrap();
    assert!((map2.view.zoom - 2.0 * z).abs() < 1e-9);
    let after = map2.cell_to_image(col, row).unwrap();
    assert!(after.dist(before) < 1.0, "{before:?} -> {after:?}");
}

#[test]
fn too_small_terminal_says_so() {
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(1);
    let mut term = Terminal::new(TestBackend::new(60, 12)).unwrap();
    term.draw(|f| layout::draw(&mut r.app, f)).unwrap();
    let text = buffer_text(term.backend().buffer());
    assert!(text.contains("Terminal too small"), "{text}");
    assert!(text.contains("60×12 cells; smfcouple needs at least 80×24."));
    insta::assert_snapshot!("too_small_text", text);
    // Once large enough, the full screen is back.
    let text = buffer_text(&r.draw());
    assert!(text.contains("sequence") && !text.contains("too small"));
}

#[test]
fn braille_walkthrough_end_screen() {
    let mut r = Rig::new(RenderMode::BRAILLE);
    r.step(3);
    r.press(enter());
    r.step(2);
    r.press(enter());
    r.step_until(400, |p| *p == Phase::Holding);
    r.draw();
    r.press(key('+'));
    r.press(key('+'));
    let buf = r.draw();
    // Braille cells carry one colour each: the plain style map fits.
    insta::assert_snapshot!("braille_holding_text", buffer_text(&buf));
    insta::assert_snapshot!("braille_holding_styles", buffer_style_map(&buf));
}

/// A binary's companion is drawn with its own mark, not as a red circle.
#[test]
fn binary_companion_gets_its_own_mark() {
    use smfcouple::tui::overlay::Role;
    let scene = Scene::preset("binary").unwrap();
    let cl = interactive_loop(scene, 1, AcquireConfig::default()).unwrap();
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.cl = cl;
    r.step(3);
    let marks = r.app.marks();
    let comp = r.cl.sim.star_positions()[1];
    let m: Vec<_> = marks.iter().filter(|m| m.role == Role::Companion).collect();
    assert_eq!(m.len(), 1, "{marks:?}");
    assert!(m[0].at.dist(comp) < 3.0);
    assert!(
        !marks
            .iter()
            .any(|k| k.role == Role::Candidate && k.at.dist(comp) < 3.0)
    );
}

/// Without true colour every colour on screen is an xterm-256 index; with
/// the monochrome theme (NO_COLOR) there is no colour at all.
#[test]
fn colour_fallbacks_256_and_monochrome() {
    use ratatui::style::Color;
    for (theme, truecolor) in [(Theme::default(), false), (Theme::monochrome(), true)] {
        let mono = theme.monochrome;
        let mut r = Rig::new(RenderMode::HalfBlock);
        r.app = App::new(theme, truecolor, RenderMode::HalfBlock);
        r.step(3);
        r.press(enter());
        r.step(2);
        let buf = r.draw();
        for c in buf.content() {
            for col in [c.fg, c.bg] {
                if mono {
                    assert!(matches!(col, Color::Reset), "{col:?}");
                } else {
                    assert!(matches!(col, Color::Indexed(_) | Color::Reset), "{col:?}");
                }
            }
        }
        if mono {
            // Shades stand for the image, glyphs for the overlays.
            let text = buffer_text(&buf);
            assert!(text.contains('░') || text.contains('▒'));
        }
    }
}

/// The colour depth follows TERM: with 16 or 8 colours every colour on
/// screen is an ANSI name (8: only the basic eight, the image in glyph
/// shades, the overlays still in colour); `dumb` draws no colour.
#[test]
fn colour_depth_follows_the_terminal() {
    use ratatui::style::Color;
    use smfcouple::tui::colormap::ColorDepth;
    let basic = [
        Color::Black,
        Color::Red,
        Color::Green,
        Color::Yellow,
        Color::Blue,
        Color::Magenta,
        Color::Cyan,
        Color::Gray,
    ];
    for term in ["xterm", "linux", "vt100", "dumb"] {
        let depth = ColorDepth::detect(Some(term), None);
        let mut r = Rig::new(RenderMode::HalfBlock);
        r.app = App::with_depth(Theme::default(), depth, RenderMode::HalfBlock);
        r.step(3);
        r.press(enter());
        r.step(2);
        let buf = r.draw();
        let mut colours = std::collections::BTreeSet::new();
        for c in buf.content() {
            for col in [c.fg, c.bg] {
                match (depth, col) {
                    (_, Color::Reset) => {}
                    (ColorDepth::Ansi16, Color::Rgb(..) | Color::Indexed(_)) => {
                        panic!("{term}: {col:?}")
                    }
                    (ColorDepth::Ansi8, c) if !basic.contains(&c) => panic!("{term}: {col:?}"),
                    (ColorDepth::Mono, c) => panic!("{term}: {c:?}"),
                    _ => {
                        colours.insert(format!("{col:?}"));
                    }
                }
            }
        }
        let text = buffer_text(&buf);
        match depth {
            ColorDepth::Ansi16 => assert!(colours.len() >= 5, "{term}: {colours:?}"),
            ColorDepth::Ansi8 => {
                // Shades for the image, colours for the marks and text.
                assert!(text.contains('░') || text.contains('▒'), "{term}");
                assert!(
                    colours.contains("Red") && colours.len() >= 3,
                    "{term}: {colours:?}"
                );
            }
            ColorDepth::Mono => assert!(colours.is_empty()),
            d => panic!("{term}: {d:?}"),
        }
    }
}

/// In the colour-blind theme every overlay colour stands out from the
/// image's colormap: CIE76 ΔE ≥ 25 from each of its 24 levels.
#[test]
fn colour_blind_overlays_stand_out_from_the_image() {
    use ratatui::style::Color;
    use smfcouple::tui::colormap::rgb_lab;
    let theme = Theme::builtin("colorblind").unwrap().unwrap();
    let s = &theme.slots;
    for (name, c) in [
        ("candidate", s.candidate),
        ("target", s.target),
        ("reference", s.reference),
        ("fiber", s.fiber),
        ("companion", s.companion),
        ("selection", s.selection),
    ] {
        let Color::Rgb(r, g, b) = c else {
            panic!("{name}: {c:?}")
        };
        let want = rgb_lab((r, g, b));
        let nearest = (0..24)
            .map(|k| {
                let l = rgb_lab(theme.colormap.rgb(k as f32 / 23.0));
                ((want[0] - l[0]).powi(2) + (want[1] - l[1]).powi(2) + (want[2] - l[2]).powi(2))
                    .sqrt()
            })
            .fold(f64::INFINITY, f64::min);
        assert!(
            nearest >= 25.0,
            "{name} {c:?}: ΔE {nearest:.1} from the {:?} colormap",
            theme.colormap
        );
    }
}

/// A live frame's age is shown; once it is older than three frame periods
/// (at least 1 s) the panel and the image title say STALE, so that a
/// picture of the fiber on the star is not believed over a collapsing η.
#[test]
fn the_age_of_the_frame_shown_and_stale_data() {
    use std::time::{Duration, Instant};
    let mut r = Rig::holding();
    let base = Instant::now();
    r.app.frame_made = Some(base);
    r.app.observe_clock(base + Duration::from_millis(30));
    let text = buffer_text(&r.draw());
    assert!(text.contains("age      0.03 s"), "{text}");
    assert!(!text.contains("STALE"));
    r.app.dirty = false;
    r.app.observe_clock(base + Duration::from_millis(5000));
    assert!(r.app.dirty, "stale data is drawn at once");
    let text = buffer_text(&r.draw());
    assert!(text.contains("age      STALE 5.0 s"), "{text}");
    assert!(text.contains("image, η and R are 5.0 s old"), "{text}");
    assert!(
        text.lines().next().unwrap().contains("STALE 5.0 s"),
        "{text}"
    );
    // A new frame is fresh again.
    r.step(1);
    let text = buffer_text(&r.draw());
    assert!(!text.contains("STALE"), "{text}");
    // A replay (no wall-clock time) shows no age.
    assert!(
        !text.contains("\nage      ") && !text.contains("│age      "),
        "{text}"
    );
}

#[test]
fn theme_key_cycles_the_themes() {
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.app.themes = ["default", "high-contrast", "colorblind"]
        .iter()
        .map(|n| Theme::builtin(n).unwrap().unwrap())
        .collect();
    r.step(1);
    r.press(key('y'));
    assert_eq!(r.app.theme.name, "high-contrast");
    r.press(key('y'));
    r.press(key('y'));
    assert_eq!(r.app.theme.name, "default");
    assert!(r.app.messages.back().unwrap().1.contains("theme: default"));
}

/// At 80×24 the help does not fit: its title says which lines show and
/// the arrows scroll it to the last key; nothing else moves meanwhile.
#[test]
fn the_help_scrolls_when_it_does_not_fit() {
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(3);
    let draw = |r: &mut Rig| {
        let mut term = Terminal::new(TestBackend::new(80, 24)).unwrap();
        term.draw(|f| layout::draw(&mut r.app, f)).unwrap();
        buffer_text(term.backend().buffer())
    };
    r.press(key('?'));
    let n = keys::help_lines_for(false).len();
    let text = draw(&mut r);
    assert!(
        text.contains(&format!("keys 1–22 of {n} (↑/↓ scroll")),
        "{text}"
    );
    let last = keys::help_lines_for(false).last().unwrap().clone();
    let last_words: String = last
        .split_whitespace()
        .skip(1)
        .take(3)
        .collect::<Vec<_>>()
        .join(" ");
    assert!(
        !text.contains(&last_words),
        "{last_words:?} already in\n{text}"
    );
    let highlight = r.app.highlight;
    for _ in 0..n {
        r.press(KeyEvent::new(KeyCode::Down, KeyModifiers::NONE));
    }
    assert_eq!(
        r.app.highlight, highlight,
        "the arrows moved the candidate list"
    );
    let text = draw(&mut r);
    assert!(text.contains(&last_words), "{last_words:?} not in\n{text}");
    assert!(text.contains(&format!("of {n} (↑/↓ scroll")));
    r.press(esc());
    assert_eq!(r.app.modal, Modal::None);
    // Closed, it opens again at the top.
    r.press(key('?'));
    assert_eq!(r.app.modal, Modal::Help { scroll: 0 });
}

/// The night theme: every drawn cell of the holding screen, image and
/// overlays included, is a dim red on black (no green or blue to speak
/// of, red at most 200 of 255).
#[test]
fn the_night_theme_is_dim_red_everywhere() {
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.app.themes = vec![Theme::builtin("night").unwrap().unwrap()];
    r.press(key('y'));
    assert_eq!(r.app.theme.name, "night");
    assert_eq!(r.app.colormap.name(), "red");
    r.step(3);
    r.press(enter());
    r.step(2);
    r.press(enter());
    r.step_until(400, |p| *p == Phase::Holding);
    let buf = r.draw();
    let dim_red = |c: ratatui::style::Color| match c {
        ratatui::style::Color::Rgb(red, g, b) => {
            red <= 200 && u16::from(g) * 4 <= u16::from(red).max(1) * 2 && b <= red / 4 + 1
        }
        ratatui::style::Color::Reset | ratatui::style::Color::Black => true,
        _ => false,
    };
    let mut drawn = 0;
    for y in 0..H {
        for x in 0..W {
            let c = &buf[(x, y)];
            if c.symbol() == " " {
                assert!(dim_red(c.bg), "({x}, {y}) background {:?}", c.bg);
                continue;
            }
            drawn += 1;
            assert!(
                dim_red(c.fg) && dim_red(c.bg),
                "({x}, {y}) {:?}: {:?} on {:?}",
                c.symbol(),
                c.fg,
                c.bg
            );
        }
    }
    assert!(drawn > 1000, "{drawn}");
}

/// Positions on the panel are 0-based and FITS (1-based), each named.
#[test]
fn the_panel_shows_positions_0_based_and_as_fits_counts_them() {
    let mut r = Rig::holding();
    let f = r.app.snapshot.as_ref().unwrap().fiber.unwrap();
    let want = format!(
        "fiber  {:.1},{:.1} FITS {:.1},{:.1}",
        f.x,
        f.y,
        f.x + 1.0,
        f.y + 1.0
    );
    let text = buffer_text(&r.draw());
    assert!(text.contains(&want), "{want} not in\n{text}");
}

/// Reference marks: solid circles where measured on the frame, dotted
/// where only predicted.
#[test]
fn predicted_references_look_different_from_measured_ones() {
    use smfcouple::tui::overlay::{Role, Shape};
    let mut r = Rig::holding();
    let refs = |r: &Rig| -> Vec<Shape> {
        r.app
            .marks()
            .into_iter()
            .filter(|m| m.role == Role::Reference)
            .map(|m| m.shape)
            .collect()
    };
    assert_eq!(
        r.app.snapshot.as_ref().unwrap().tracked_by_measurement,
        Some(true)
    );
    assert!(refs(&r).iter().all(|s| matches!(s, Shape::Circle { .. })));
    assert_eq!(refs(&r).len(), 3);
    r.app.snapshot.as_mut().unwrap().tracked_by_measurement = Some(false);
    assert!(refs(&r).iter().all(|s| matches!(s, Shape::Dotted { .. })));
}

/// The bell: silent through a normal acquisition, once when the stage
/// link goes down while holding (a safe stop), once when the camera is
/// lost, never with the bell off.
#[test]
fn the_bell_rings_once_for_what_needs_the_observer() {
    let mut r = Rig::holding();
    r.step(3);
    assert!(
        !r.app.take_bell(),
        "the bell rang during a normal acquisition"
    );
    r.cl.command(Command::StageLinkDown("connection reset".into()));
    r.step(1);
    assert!(r.app.take_bell());
    assert!(!r.app.take_bell(), "once per event");
    r.step(3);
    assert!(!r.app.take_bell());
    r.cl.command(Command::StageLinkUp);
    r.step_until(200, |p| *p == Phase::Holding);
    assert!(!r.app.take_bell());
    // With --no-bell: the same event, no bell.
    r.app.bell = false;
    r.cl.command(Command::StageLinkDown("connection reset".into()));
    r.step(1);
    assert!(!r.app.take_bell());
}

/// The footer always shows `? help` and `q quit`, in every phase, at 80×24
/// (the documented minimum), 120×40 and 200×60; the other hints that fit
/// whole come before them.
#[test]
fn the_footer_always_shows_help_and_quit() {
    let mut r = Rig::new(RenderMode::HalfBlock);
    let footer = |r: &mut Rig, w: u16, h: u16| {
        let mut term = Terminal::new(TestBackend::new(w, h)).unwrap();
        term.draw(|f| layout::draw(&mut r.app, f)).unwrap();
        let text = buffer_text(term.backend().buffer());
        text.lines().nth(h as usize - 1).unwrap_or("").to_string()
    };
    let mut seen = Vec::new();
    let mut check = |r: &mut Rig| {
        for (w, h) in [(80, 24), (120, 40), (200, 60)] {
            let line = footer(r, w, h);
            assert!(
                line.contains("? help") && line.contains("q quit"),
                "{:?} at {w}×{h}: {line:?}",
                r.app.phase()
            );
            assert!(!line.trim_end().ends_with("q qu"), "{line:?}");
        }
        seen.push(r.app.phase());
    };
    r.step(3);
    check(&mut r);
    r.press(enter());
    r.step(1);
    check(&mut r);
    r.press(enter());
    r.step_until(30, |p| *p == Phase::ReferencesOn);
    check(&mut r);
    r.step_until(400, |p| *p == Phase::Aligning);
    check(&mut r);
    r.step_until(400, |p| *p == Phase::Holding);
    check(&mut r);
    assert_eq!(seen.len(), 5);
}

/// Holding `t` down has a floor: once a search finds more candidates than
/// the list keeps (noise), the threshold is not lowered further and says
/// why; the list keeps the brightest, and the panel says how many it found.
#[test]
fn lowering_the_threshold_stops_where_noise_fills_the_list() {
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(2);
    for _ in 0..60 {
        r.press(key('t'));
        r.step(1);
    }
    let sn = r.app.snapshot.clone().unwrap();
    let floor = sn.params.threshold;
    println!("threshold {floor:.2} ADU, {} found", sn.candidates_found);
    assert!(floor > 1.0, "{floor}");
    assert!(sn.candidates.len() <= 100);
    assert!(sn.candidates_found > 100, "{}", sn.candidates_found);
    assert!(
        r.app
            .messages
            .iter()
            .any(|(_, m)| m.starts_with("threshold kept at")),
        "{:?}",
        r.app.messages
    );
    for _ in 0..10 {
        r.press(key('t'));
        r.step(1);
    }
    assert_eq!(r.app.snapshot.as_ref().unwrap().params.threshold, floor);
    let text = buffer_text(&r.draw());
    assert!(
        text.contains(&format!(
            "candidates 100 of {}",
            r.app.snapshot.as_ref().unwrap().candidates_found
        )),
        "{text}"
    );
    assert!(text.contains("LoG ≥"));
    // Raising it again brings the list back.
    for _ in 0..30 {
        r.press(key('T'));
    }
    r.step(1);
    assert!(r.app.snapshot.as_ref().unwrap().candidates_found <= 100);
}

/// Two quick Enters (the second before any frame says the target is
/// selected) select and confirm; the footer asks for the second. Tab in
/// between picks another candidate to select instead.
#[test]
fn a_quick_double_enter_confirms() {
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(3);
    assert!(matches!(
        r.press(enter()).as_slice(),
        [Request::Command(Command::Select(_))]
    ));
    assert!(buffer_text(&r.draw()).contains("Enter again to confirm"));
    // No frame in between: the phase on screen is still detecting.
    assert_eq!(r.app.phase(), Phase::Detecting);
    assert_eq!(r.press(enter()), vec![Request::Command(Command::Confirm)]);
    assert!(!buffer_text(&r.draw()).contains("Enter again to confirm"));
    r.step_until(200, |p| *p == Phase::Holding);
    assert_eq!(r.app.phase(), Phase::Holding);
    // Tab after the first Enter: the next Enter selects the new one.
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(3);
    r.press(enter());
    r.press(KeyEvent::new(KeyCode::Tab, KeyModifiers::NONE));
    assert!(matches!(
        r.press(enter()).as_slice(),
        [Request::Command(Command::Select(_))]
    ));
}

/// `f` before confirming used to leave the sequence waiting forever for
/// frames without the references: confirming switches them off for the
/// sky frames, then on, and the loop closes.
#[test]
fn references_on_before_confirming_is_no_dead_end() {
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(3);
    r.press(enter());
    r.step(2);
    r.press(key('f'));
    r.step(3);
    assert!(r.app.snapshot.as_ref().unwrap().refs_on);
    r.press(enter());
    assert!(
        r.app
            .messages
            .iter()
            .any(|(_, m)| m.contains("references off for the sky frames")),
        "{:?}",
        r.app.messages
    );
    let k = r.step_until(400, |p| *p == Phase::Holding);
    assert_eq!(r.app.phase(), Phase::Holding, "after {k} frames");
}

/// Esc only closes: pressed on the help while holding it closes the help
/// and the loop goes on; with the help open no key reaches the sequence
/// (Enter under it selected a target before).
#[test]
fn esc_never_quits_and_keys_do_not_pass_through_the_help() {
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(3);
    // Enter under the help selects nothing.
    assert_eq!(r.press(key('?')), vec![]);
    assert!(matches!(r.app.modal, Modal::Help { .. }));
    assert_eq!(r.press(enter()), vec![]);
    assert_eq!(r.app.phase(), Phase::Detecting);
    assert!(matches!(r.app.modal, Modal::Help { .. }));
    assert!(
        r.app
            .messages
            .back()
            .unwrap()
            .1
            .contains("? or Esc closes it")
    );
    assert_eq!(r.press(esc()), vec![]);
    assert!(!matches!(r.app.modal, Modal::Help { .. }));
    // Now Enter selects.
    assert!(matches!(
        r.press(enter()).as_slice(),
        [Request::Command(Command::Select(_))]
    ));
    r.step(2);
    r.press(enter());
    r.step_until(400, |p| *p == Phase::Holding);
    r.press(key('?'));
    assert_eq!(r.press(esc()), vec![]);
    assert!(!matches!(r.app.modal, Modal::Help { .. }));
    assert_eq!(r.press(esc()), vec![]);
    r.step(5);
    assert_eq!(r.app.phase(), Phase::Holding);
}

/// q while the loop is closed asks first, says what quitting does, and
/// quits on y or a second q; any other key stays. Before the loop closes,
/// q quits at once.
#[test]
fn quitting_while_holding_asks_first() {
    let mut r = Rig::holding();
    assert_eq!(r.press(key('q')), vec![]);
    let q = r.app.quit_question().unwrap();
    assert!(
        q.starts_with("QUIT while holding? the stage is stopped"),
        "{q}"
    );
    let buf = r.draw();
    assert!(buffer_text(&buf).contains("QUIT while holding?"));
    let cell = &buf[(2, H - 2)];
    assert_eq!(cell.fg, Theme::default().slots.warning);
    assert!(cell.modifier.contains(ratatui::style::Modifier::REVERSED));
    // Any other key stays (and does nothing else: 't' is not a threshold
    // step here).
    let before = r.app.snapshot.as_ref().unwrap().params.threshold;
    assert_eq!(r.press(key('t')), vec![]);
    assert!(r.app.quit_question().is_none());
    r.step(1);
    assert_eq!(r.app.snapshot.as_ref().unwrap().params.threshold, before);
    assert_eq!(r.app.phase(), Phase::Holding);
    // q then y, and q twice, quit; so does Ctrl-C twice.
    r.press(key('q'));
    assert_eq!(r.press(key('y')), vec![Request::Quit]);
    r.press(key('q'));
    assert_eq!(r.press(key('q')), vec![Request::Quit]);
    let ctrl_c = KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL);
    r.press(ctrl_c);
    assert_eq!(r.press(ctrl_c), vec![Request::Quit]);
    // Before the loop closes nothing is at stake: q quits at once.
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(2);
    assert_eq!(r.press(key('q')), vec![Request::Quit]);
}

/// The camera lost while holding (an INDI driver gone): the alarm says so
/// in the error style, the stage is stopped, and frames coming again clear
/// it and resume the loop.
#[test]
fn camera_lost_alarm_until_frames_come_again() {
    let mut r = Rig::holding();
    let why = "camera indi://127.0.0.1:7624/smfcouple Camera: the device is gone from the server";
    let fx = r.cl.command(Command::CameraDown(why.into()));
    assert!(fx.contains(&smfcouple::core::acquire::Effect::StopStage));
    for (l, m) in messages(&fx) {
        r.app.push_message(l, m);
    }
    r.app.snapshot = Some(r.cl.acq.snapshot().clone());
    let alarm = layout::alarm(&r.app).unwrap();
    assert_eq!(
        alarm,
        format!("CAMERA LOST · stage stopped until frames come again · {why}")
    );
    let buf = r.draw();
    assert!(buffer_text(&buf).contains("CAMERA LOST · stage stopped"));
    let cell = &buf[(2, H - 2)];
    assert_eq!(cell.fg, Theme::default().slots.error);
    assert!(cell.modifier.contains(ratatui::style::Modifier::REVERSED));
    for (l, m) in messages(&r.cl.command(Command::CameraUp)) {
        r.app.push_message(l, m);
    }
    r.step(1);
    assert!(layout::alarm(&r.app).is_none());
    r.step_until(100, |p| *p == Phase::Holding);
}

/// The stage link lost while holding: the footer shows the alarm (what
/// happened, that nothing moves, that the loop comes back by itself), the
/// panel says DOWN and the phase is safe with the reason; once the link is
/// back the alarm goes and the loop resumes.
#[test]
fn stage_link_alarm_while_down_and_gone_when_back() {
    let mut r = Rig::holding();
    let why = "stage link to tcp://127.0.0.1:7001 lost: connection refused";
    for (l, m) in messages(&r.cl.command(Command::StageLinkDown(why.into()))) {
        r.app.push_message(l, m);
    }
    r.step(1);
    let s = r.app.snapshot.clone().unwrap();
    assert!(!s.stage_link_up);
    assert_eq!(
        s.phase,
        Phase::Safe(SafeCause::StageLinkDown {
            why: Some(why.into())
        })
    );
    assert_eq!(s.velocity, smfcouple::core::frame::Point::default());
    let alarm = layout::alarm(&r.app).unwrap();
    assert_eq!(
        alarm,
        format!("STAGE LINK DOWN · no motion until it is back · {why}")
    );
    let buf = r.draw();
    let text = buffer_text(&buf);
    assert!(text.contains(&alarm));
    assert!(text.contains("stage link DOWN"));
    // The alarm line: bold, reversed, the theme's error colour.
    let y = H - 2;
    let cell = &buf[(2, y)];
    assert_eq!(cell.fg, Theme::default().slots.error);
    assert!(cell.modifier.contains(ratatui::style::Modifier::REVERSED));
    assert!(cell.modifier.contains(ratatui::style::Modifier::BOLD));
    snap("stage_link_alarm", &buf);

    for (l, m) in messages(&r.cl.command(Command::StageLinkUp)) {
        r.app.push_message(l, m);
    }
    r.step(1);
    assert!(layout::alarm(&r.app).is_none());
    let text = buffer_text(&r.draw());
    assert!(!text.contains("STAGE LINK DOWN"));
    assert!(
        r.app
            .messages
            .iter()
            .any(|(_, m)| m == "stage link restored: loop resumed")
    );
    r.step_until(200, |p| *p == Phase::Holding);
}

/// The event log (`l`): every state change, alarm and operator command
/// with its UTC time, in the pane (scrollable, nothing passes through it)
/// and in the run's log file.
#[test]
fn the_event_log_pane_and_file() {
    use smfcouple::tui::event_log::OperatorLog;
    use std::time::{Duration, SystemTime};
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("operator.log");
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.app.log = OperatorLog::to_file(&file).unwrap();
    // 2026-12-15 22:00:00 UTC, the clock the terminal loop reads.
    r.app.wall = Some(SystemTime::UNIX_EPOCH + Duration::from_secs(1_797_372_000));
    r.step(3);
    r.press(enter());
    r.step(2);
    r.press(enter());
    r.step_until(400, |p| *p == Phase::Holding);
    let why = "stage link to tcp://127.0.0.1:7001 lost: connection refused";
    for (l, m) in messages(&r.cl.command(Command::StageLinkDown(why.into()))) {
        r.app.push_message(l, m);
    }
    r.step(1);
    let lines: Vec<String> = r.app.log.entries().iter().map(|e| e.line()).collect();
    let has = |want: &str| lines.iter().any(|l| l.contains(want));
    assert!(
        lines
            .iter()
            .all(|l| l.starts_with("2026-12-15 22:00:00.0Z ")),
        "{lines:#?}"
    );
    assert!(
        has("info  operator (detecting): select the highlighted candidate"),
        "{lines:#?}"
    );
    assert!(has("info  operator (target selected): "), "{lines:#?}");
    assert!(has("references identified"), "{lines:#?}");
    assert!(
        has("ERROR ALARM at frame ") && has(&format!("stopped safe: stage link down: {why}")),
        "{lines:#?}"
    );
    // The file has the same lines, as they happened.
    let text = std::fs::read_to_string(&file).unwrap();
    assert_eq!(text.lines().collect::<Vec<_>>(), lines);

    // The pane: the newest entry at the bottom, its UTC time, and the
    // file it also goes to.
    r.press(key('l'));
    assert!(matches!(r.app.modal, Modal::Log { .. }));
    let screen = buffer_text(&r.draw());
    assert!(screen.contains("event log: "), "{screen}");
    assert!(screen.contains("22:00:00.0Z ALARM at frame"), "{screen}");
    assert!(screen.contains("also in "), "{screen}");
    // Nothing passes through: Enter and x do nothing but say so.
    assert!(r.press(enter()).is_empty());
    assert!(r.press(key('x')).is_empty());
    assert_eq!(
        r.app.messages.back().unwrap().1,
        "the event log is open: l or Esc closes it"
    );
    // ↑ scrolls back: the newest line leaves the pane.
    for _ in 0..3 {
        r.press(KeyEvent::new(KeyCode::Up, KeyModifiers::NONE));
    }
    assert_eq!(r.app.modal, Modal::Log { scroll: 3 });
    let screen = buffer_text(&r.draw());
    assert!(!screen.contains("ALARM at frame"), "{screen}");
    r.press(esc());
    assert!(!matches!(r.app.modal, Modal::Log { .. }));
    // The pane's own keys were not logged as commands.
    assert_eq!(r.app.log.len(), lines.len());
}

/// No state is a dead end: the footer starts with the key that moves the
/// sequence on, or says what the step waits for (with its progress).
#[test]
fn every_state_shows_its_next_step() {
    let footer = |r: &mut Rig| -> String {
        let text = buffer_text(&r.draw());
        text.lines().last().unwrap_or("").to_string()
    };
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(3);
    assert!(
        footer(&mut r).starts_with(" Enter select the highlighted star"),
        "{}",
        footer(&mut r)
    );
    r.press(enter());
    r.step(1);
    assert!(
        footer(&mut r).starts_with(" Enter again to confirm"),
        "{}",
        footer(&mut r)
    );
    r.press(enter());
    r.step(1);
    let f = footer(&mut r);
    assert!(
        f.starts_with(" waiting for sky frames before the references go on: "),
        "{f}"
    );
    assert!(f.contains(" of 4"), "{f}");
    r.step_until(50, |p| *p == Phase::ReferencesOn);
    assert!(
        footer(&mut r).starts_with(" waiting for frames with the references lit: "),
        "{}",
        footer(&mut r)
    );
    r.step_until(50, |p| *p == Phase::Aligning);
    assert!(
        footer(&mut r).starts_with(" waiting for the fiber within 1.0 px of the star for 0.25 s")
    );
    r.step_until(400, |p| *p == Phase::Holding);
    assert!(!footer(&mut r).contains("waiting"), "{}", footer(&mut r));
    r.press(key(' '));
    assert!(
        footer(&mut r).starts_with(" Space resume the frames"),
        "{}",
        footer(&mut r)
    );
    // The essentials stay at 80 columns, however long the step.
    r.press(key(' '));
    r.press(key('x'));
    r.step(1);
    let mut small = Rig::new(RenderMode::HalfBlock);
    small.term = Terminal::new(TestBackend::new(80, 24)).unwrap();
    small.step(3);
    small.press(enter());
    small.step(1);
    small.press(enter());
    small.step_until(50, |p| *p == Phase::ReferencesOn);
    let f = footer(&mut small);
    assert!(f.contains("? help") && f.contains("q quit"), "{f}");
}

fn arrow(code: KeyCode, shift: bool) -> KeyEvent {
    let m = if shift {
        KeyModifiers::SHIFT
    } else {
        KeyModifiers::NONE
    };
    KeyEvent::new(code, m)
}

fn moved(col: u16, row: u16) -> crossterm::event::MouseEvent {
    crossterm::event::MouseEvent {
        kind: crossterm::event::MouseEventKind::Moved,
        column: col,
        row,
        modifiers: KeyModifiers::NONE,
    }
}

/// The text of screen row `y`.
fn row_text(buf: &Buffer, y: u16) -> String {
    (buf.area.x..buf.area.x + buf.area.width)
        .map(|x| buf[(x, y)].symbol())
        .collect()
}

/// The pointer's readout: a Moved event over the image reads out the
/// pixel the view's map puts under that cell, with the frame's value
/// there, on the image's bottom border; off the image it goes.
#[test]
fn pointer_motion_reads_out_the_pixel_under_it() {
    use smfcouple::tui::image_view::adu_label;
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(3);
    r.draw();
    r.press(key('+'));
    r.press(key('+'));
    r.draw();
    let map = r.app.image_map.unwrap();
    let star = r.app.snapshot.as_ref().unwrap().candidates[0].centroid;
    let (col, row) = map.image_to_cell(star).unwrap();
    assert!(r.app.handle_mouse(&moved(col, row)).is_empty());
    let (x, y) = r.app.readout.unwrap();
    assert_eq!(Some((x, y)), map.cell_to_pixel(col, row));
    // The pixel nearest the cell's centre, and within a pixel of the star.
    let c = map.cell_to_image(col, row).unwrap();
    assert!((x as f64 - c.x).abs() <= 0.5 && (y as f64 - c.y).abs() <= 0.5);
    assert!((x as f64 - star.x).abs() <= 1.5 && (y as f64 - star.y).abs() <= 1.5);
    let v = r.app.frame.as_ref().unwrap().image[[y, x]];
    assert_eq!(r.app.readout_value(), Some((x, y, v)));
    let want = format!("{x},{y} FITS {},{} · {} ADU", x + 1, y + 1, adu_label(v));
    println!("{want}");
    let buf = r.draw();
    let a = layout::areas(buf.area).unwrap();
    let bottom = row_text(&buf, a.image.y + a.image.height - 1);
    assert!(bottom.contains(&want), "{bottom}");
    // The star's pixel is bright (the star peaks at thousands of ADU).
    assert!(v > 1000.0, "{v}");
    // A new frame: the same pixel, the new frame's value.
    r.step(1);
    let v2 = r.app.frame.as_ref().unwrap().image[[y, x]];
    assert_eq!(r.app.readout_value(), Some((x, y, v2)));
    // The next cell to the right: the next pixel or the same (zoom 1.1).
    r.app.handle_mouse(&moved(col + 2, row));
    let (x2, y2) = r.app.readout.unwrap();
    assert!(x2 > x && x2 <= x + 2 && y2 == y, "{x},{y} -> {x2},{y2}");
    // Off the image (the panel): no readout, nothing on the border.
    r.app.handle_mouse(&moved(W - 5, 3));
    assert_eq!(r.app.readout, None);
    let buf = r.draw();
    assert!(!row_text(&buf, a.image.y + a.image.height - 1).contains("FITS"));
    assert!(
        r.app
            .marks()
            .iter()
            .all(|m| m.shape != smfcouple::tui::overlay::Shape::Crosshair { arm: 2.0 })
    );
}

/// The keyboard crosshair (p): starts on the pixel at the centre of the
/// view, the arrows move it one image pixel (Shift: ten), up on the screen
/// being +y in ds9's orientation; j/k still move the candidate highlight
/// and H J K L still pan; it is drawn as a mark and p again removes it.
#[test]
fn the_crosshair_moves_by_pixels_and_reads_out() {
    use smfcouple::tui::overlay::{Role, Shape};
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(3);
    r.draw();
    assert!(r.press(key('p')).is_empty());
    assert!(r.app.crosshair);
    // The fit view of the 256×256 frame is centred on (127.5, 127.5).
    assert_eq!(r.app.readout, Some((128, 128)));
    let highlight = r.app.highlight;
    for _ in 0..3 {
        r.press(arrow(KeyCode::Right, false));
    }
    for _ in 0..2 {
        r.press(arrow(KeyCode::Up, false));
    }
    r.press(arrow(KeyCode::Right, true));
    r.press(arrow(KeyCode::Down, true));
    r.press(arrow(KeyCode::Left, false));
    assert_eq!(r.app.readout, Some((140, 120)));
    assert_eq!(r.app.highlight, highlight, "the arrows moved the highlight");
    let v = r.app.frame.as_ref().unwrap().image[[120, 140]];
    assert_eq!(r.app.readout_value(), Some((140, 120, v)));
    let want = format!(
        "140,120 FITS 141,121 · {} ADU",
        smfcouple::tui::image_view::adu_label(v)
    );
    println!("{want}");
    let buf = r.draw();
    assert!(buffer_text(&buf).contains(&want));
    // The mark: on the pixel, its arms in the selection colour beside it.
    let marks = r.app.marks();
    let m = marks.last().unwrap();
    assert_eq!((m.at.x, m.at.y), (140.0, 120.0));
    assert!(matches!(m.shape, Shape::Crosshair { .. }) && m.role == Role::Selection);
    let map = r.app.image_map.unwrap();
    let (col, row) = map
        .image_to_cell(smfcouple::core::frame::Point::new(140.0, 120.0))
        .unwrap();
    let gold = Theme::default().slots.selection;
    let near = (col.saturating_sub(3)..=col + 3)
        .flat_map(|c| (row.saturating_sub(2)..=row + 2).map(move |rw| (c, rw)))
        .filter(|&p| buf[p].fg == gold || buf[p].bg == gold)
        .count();
    assert!(near >= 4, "{near} crosshair cells");
    // j still moves the highlight; the crosshair stays.
    r.press(key('j'));
    assert_eq!(r.app.highlight, highlight + 1);
    assert_eq!(r.app.readout, Some((140, 120)));
    // At the image's edge it stops.
    for _ in 0..30 {
        r.press(arrow(KeyCode::Up, true));
    }
    assert_eq!(r.app.readout, Some((140, 255)));
    // Zoomed in, a crosshair leaving the screen pans the view after it.
    r.press(key('+'));
    r.press(key('+'));
    r.press(key('+'));
    r.draw();
    for _ in 0..8 {
        r.press(arrow(KeyCode::Left, true));
    }
    assert_eq!(r.app.readout, Some((60, 255)));
    r.draw();
    let map = r.app.image_map.unwrap();
    assert!(
        map.image_to_cell(smfcouple::core::frame::Point::new(60.0, 255.0))
            .is_some()
    );
    // H still pans (the view moves, the crosshair does not).
    let c0 = r.app.current_view().center;
    r.press(key('H'));
    assert!(r.app.current_view().center.x < c0.x);
    assert_eq!(r.app.readout, Some((60, 255)));
    // p again: off, and the arrows move the highlight again.
    r.press(key('p'));
    assert!(!r.app.crosshair && r.app.readout.is_none());
    assert!(
        !r.app
            .marks()
            .iter()
            .any(|m| matches!(m.shape, Shape::Crosshair { .. }))
    );
    let h = r.app.highlight;
    r.press(arrow(KeyCode::Down, false));
    assert_eq!(r.app.highlight, h + 1);
}

/// The colour bar under the image: its cells run from the colormap's first
/// colour to its last, in order, and its labels are the display limits in
/// ADU, for min-max and zscale limits, log and linear stretches and two
/// colormaps, at 120×40 and at 80×24.
#[test]
fn the_colour_bar_shows_the_colormap_between_the_limits() {
    use ratatui::layout::Rect;
    use ratatui::style::Color;
    use smfcouple::tui::image_view::{ColorBar, adu_label};
    use smfcouple::tui::stretch::Limits;
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.step(3);
    for (w, h, setup) in [
        (W, H, ""),
        (80, 24, ""),
        (W, H, "z"),
        (80, 24, "c"),
        (W, H, "s"),
    ] {
        for k in setup.chars() {
            r.press(key(k));
        }
        let mut term = Terminal::new(TestBackend::new(w, h)).unwrap();
        term.draw(|f| layout::draw(&mut r.app, f)).unwrap();
        let buf = term.backend().buffer().clone();
        let a = layout::areas(buf.area).unwrap();
        let y = a.image.y + a.image.height - 2;
        let row = Rect::new(a.image.x + 1, y, a.image.width - 2, 1);
        let levels = r.app.levels.clone().unwrap();
        let bar = ColorBar::new(&levels, &r.app.lut);
        let strip = bar.strip(row);
        assert!(strip.width >= 20, "{w}×{h}: {strip:?}");
        // The labels: the limits the stretch uses now.
        let (lo, hi) = levels.limits();
        let frame = r.app.frame.clone().unwrap();
        assert_eq!((lo, hi), r.app.stretch.limits.compute(&frame.image));
        let text = row_text(&buf, y);
        let inside: String = text
            .chars()
            .skip(row.x as usize)
            .take(row.width as usize)
            .collect();
        assert!(
            inside.starts_with(&format!(" {} ", adu_label(lo))),
            "{w}×{h}: {inside}"
        );
        assert!(
            inside.ends_with(&format!(" {} ADU ", adu_label(hi))),
            "{w}×{h}: {inside}"
        );
        // The cells: the colormap's first colour, then never back, to its
        // last.
        let cmap = r.app.colormap;
        let rgb = |t: f32| {
            let (r, g, b) = cmap.rgb(t);
            Color::Rgb(r, g, b)
        };
        let colours: Vec<Color> = (strip.x..strip.x + strip.width)
            .map(|x| buf[(x, y)].fg)
            .collect();
        assert_eq!(colours[0], rgb(0.0), "{w}×{h} {}", cmap.name());
        assert_eq!(
            *colours.last().unwrap(),
            rgb(1.0),
            "{w}×{h} {}",
            cmap.name()
        );
        let index = |c: &Color| (0..r.app.lut.len()).position(|k| r.app.lut.get(k as u8) == *c);
        let idx: Vec<usize> = colours.iter().map(|c| index(c).unwrap()).collect();
        assert!(idx.windows(2).all(|p| p[0] <= p[1]), "{idx:?}");
        assert_eq!((idx[0], *idx.last().unwrap()), (0, r.app.lut.len() - 1));
        for x in strip.x..strip.x + strip.width {
            assert_eq!(buf[(x, y)].symbol(), "▀");
            assert_eq!(buf[(x, y)].fg, buf[(x, y)].bg);
        }
        println!(
            "{w}×{h} {} {} {}: {inside}",
            match r.app.stretch.limits {
                Limits::ZScale(_) => "zscale",
                _ => "min-max",
            },
            r.app.stretch.stretch.name(),
            cmap.name()
        );
    }
}

/// At 80×24 (the documented minimum) both charts keep three rows of data:
/// they are drawn compact (a top border, the time span in the title).
#[test]
fn the_charts_keep_rows_at_80_by_24() {
    let mut r = Rig::holding();
    r.term = Terminal::new(TestBackend::new(80, 24)).unwrap();
    r.step(10);
    let text = buffer_text(&r.draw());
    let lines: Vec<&str> = text.lines().collect();
    let side = |l: &str| l.chars().skip(42).collect::<String>();
    let sep = lines
        .iter()
        .position(|l| side(l).contains("separation"))
        .unwrap();
    let rt = lines.iter().position(|l| side(l).contains("R(t)")).unwrap();
    assert!(side(lines[sep]).contains("· 0.0–"), "{}", lines[sep]);
    // Three data rows and the axis line between the two titles.
    assert_eq!(rt - sep - 1, 4, "{text}");
    assert!(
        lines[rt + 1..rt + 4].iter().all(|l| side(l).contains('│')),
        "{text}"
    );
    assert!(
        lines
            .iter()
            .any(|l| l.contains("? help") && l.contains("q quit"))
    );
}

/// `h` shows the frame's FITS header over the screen: on a live source
/// the keys the recorder writes for the frame (its own, then the scene's),
/// with the frame's values. Nothing passes through; ↓ scrolls, h closes.
#[test]
fn the_header_overlay_shows_the_frames_keys() {
    use smfcouple::io::fits::scene_keys;
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.app.scene_keys = scene_keys(&Scene::default());
    r.step(5);
    r.draw();
    r.press(key('h'));
    assert!(matches!(r.app.modal, Modal::Header { .. }));
    let text = buffer_text(&r.draw());
    let f = r.app.frame.clone().unwrap();
    assert_eq!(f.meta.index, 4);
    assert!(
        text.contains("FITS keys the recorder writes for frame 4"),
        "{text}"
    );
    assert!(text.contains(&format!("FRAMENUM= {:>20}", 4)), "{text}");
    assert!(text.contains("EXPTIME =                 0.05"), "{text}");
    assert_eq!(f.meta.exptime, 0.05);
    let date = f.meta.date_obs.clone().unwrap();
    assert!(
        text.contains(&format!("DATE-OBS= '{date}'")),
        "{date} in {text}"
    );
    assert!(text.contains("SAMPLING=                  6.3"), "{text}");
    // The keys do not pass through: Enter selects nothing.
    assert!(r.press(enter()).is_empty());
    assert_eq!(r.app.phase(), Phase::Detecting);
    assert_eq!(
        r.app.messages.back().unwrap().1,
        "the header is open: h or Esc closes it"
    );
    // ↓ scrolls the cards, the candidate highlight stays.
    let highlight = r.app.highlight;
    r.press(KeyEvent::new(KeyCode::Down, KeyModifiers::NONE));
    assert_eq!(
        (&r.app.modal, r.app.highlight),
        (&Modal::Header { scroll: 1 }, highlight)
    );
    // A new frame: the header follows it.
    r.step(1);
    let text = buffer_text(&r.draw());
    assert!(text.contains(&format!("FRAMENUM= {:>20}", 5)), "{text}");
    r.press(key('h'));
    assert!(!matches!(r.app.modal, Modal::Header { .. }));
    r.press(key('h'));
    r.press(esc());
    assert!(!matches!(r.app.modal, Modal::Header { .. }));
}

/// `C` centres the view on the target's filtered centroid (on the
/// highlighted candidate before there is a target) at the zoom that shows
/// 8 MFD across the image area; `C` again, or `0`, fits the whole image.
#[test]
fn centre_key_centres_and_zooms_on_the_target() {
    use smfcouple::tui::centre::{MFD_ACROSS, target_point};
    for mode in [RenderMode::HalfBlock, RenderMode::BRAILLE] {
        let mut r = Rig::new(mode);
        r.step(3);
        r.draw();
        let area = r.app.image_map.unwrap().area;
        // 120×40 cells: an image area of 80×35 cells (a row for the colour
        // bar), 80×70 half-block dots (160×140 braille): 70 / (8 × 9 px)
        // = 0.97 dots per pixel, 2 in braille (rounded).
        assert_eq!((area.width, area.height), (80, 35));
        let (dx, dy) = mode.dots_per_cell();
        let side = (area.width * dx).min(area.height * dy) as f64;
        // Whole dots per pixel from one up; below, the exact zoom.
        let z = side / (MFD_ACROSS * r.app.mfd);
        let want = if z >= 1.0 { z.round() } else { z };
        assert_eq!(
            want,
            if mode == RenderMode::HalfBlock {
                70.0 / 72.0
            } else {
                2.0
            }
        );
        let centre_cell = (area.x + area.width / 2, area.y + area.height / 2);

        // Before a target: the highlighted candidate.
        let cand = r.app.snapshot.as_ref().unwrap().candidates[r.app.highlight].centroid;
        assert_eq!(
            target_point(r.app.snapshot.as_ref(), r.app.highlight),
            Some(cand)
        );
        r.press(key('C'));
        let v = r.app.view.unwrap();
        assert_eq!((v.zoom, v.center), (want, cand));
        r.draw();
        let map = r.app.image_map.unwrap();
        assert_eq!(map.image_to_cell(cand), Some(centre_cell));
        // Again: the whole image.
        r.press(key('C'));
        assert!(r.app.view.is_none());

        // With a target: its filtered centroid.
        r.press(enter());
        r.step(3);
        r.draw();
        let t = r.app.snapshot.as_ref().unwrap().target.clone().unwrap();
        r.press(key('C'));
        assert_eq!(r.app.view.unwrap().center, t.filtered);
        let text = buffer_text(&r.draw());
        assert!(
            text.lines()
                .next()
                .unwrap()
                .contains(&format!("zoom {want:.2}")),
            "{text}"
        );
        let map = r.app.image_map.unwrap();
        assert_eq!(map.image_to_cell(t.filtered), Some(centre_cell));
        r.press(key('0'));
        assert!(r.app.view.is_none());
    }
}

/// In a binary, once the target is chosen, the panel gives the
/// companion's separation in px, MFD and λ/D: 30 px at 6.3 px per λ/D
/// (4.76 λ/D) with a 9 px MFD (3.33 MFD), within the centroids' noise.
#[test]
fn a_binary_shows_the_companion_separation() {
    use smfcouple::io::fits::scene_keys;
    let scene = Scene::preset("binary").unwrap();
    let comp = scene.companion.clone().unwrap();
    assert_eq!((comp.separation, scene.sampling), (30.0, 6.3));
    let cl = interactive_loop(scene.clone(), 1, AcquireConfig::default()).unwrap();
    let mut r = Rig::new(RenderMode::HalfBlock);
    r.cl = cl;
    r.app.scene_keys = scene_keys(&scene);
    r.step(3);
    let line = |r: &mut Rig| {
        buffer_text(&r.draw()).lines().find_map(|l| {
            let i = l.find("comp     ")?;
            Some(l[i + 9..].split('│').next().unwrap().trim().to_string())
        })
    };
    // No target yet: no line.
    assert_eq!(line(&mut r), None);
    r.press(enter());
    r.step(2);
    assert_eq!(r.app.phase(), Phase::TargetSelected);
    let got = line(&mut r).expect("a comp line once the target is chosen");
    let v: Vec<f64> = got
        .split_whitespace()
        .filter_map(|w| w.parse().ok())
        .collect();
    assert!(got.ends_with("λ/D") && v.len() == 3, "{got}");
    let (px, mfd, ld) = (v[0], v[1], v[2]);
    assert!((px - 30.0).abs() < 1.0, "{got}");
    assert!((mfd - 30.0 / 9.0).abs() < 0.12, "{got}");
    assert!((ld - 30.0 / 6.3).abs() < 0.16, "{got}");
    // The figures are one separation in three units (as printed: px to
    // 0.1, the others to 0.01).
    assert!(
        (mfd - px / 9.0).abs() < 0.015 && (ld - px / 6.3).abs() < 0.015,
        "{got}"
    );
    // Without the sampling (a replay whose files do not say it): px and
    // MFD only.
    r.app.scene_keys.retain(|k| k.name != "SAMPLING");
    let got = line(&mut r).unwrap();
    assert!(got.ends_with("MFD") && !got.contains("λ/D"), "{got}");
}

/// The hour's scene: the sky's rotation and the maintenance in the panel,
/// `d` cycling the maintenance (a command to the sequence), `o` asking for
/// a scan, and the receiver's chart with its own window (`e`).
#[test]
fn long_observation_panel_receiver_chart_and_maintenance_keys() {
    let mut cfg = AcquireConfig::default();
    cfg.detect.threshold = 300.0;
    let scene = Scene::preset("long").unwrap();
    let cl = interactive_loop(scene, 1, cfg).unwrap();
    let mut r = Rig {
        cl,
        app: App::new(Theme::default(), true, RenderMode::HalfBlock),
        term: Terminal::new(TestBackend::new(W, H)).unwrap(),
    };
    r.step(3);
    r.press(enter());
    r.step(2);
    r.press(enter());
    r.step_until(400, |p| *p == Phase::Holding);
    // camera → scan: the scan starts at once since the loop holds.
    let reqs = r.press(key('d'));
    assert!(
        matches!(&reqs[..], [Request::Command(Command::SetMaintenance(m))] if m.scan && !m.dither),
        "{reqs:?}"
    );
    r.press(key('o'));
    r.step(30);
    let m = &r.app.snapshot.as_ref().unwrap().maintenance;
    assert!(m.activity.starts_with("scan "), "{}", m.activity);
    assert!(!r.app.receiver.is_empty());
    assert_eq!(r.app.receiver_window, 300.0);
    r.press(key('e'));
    assert_eq!(r.app.receiver_window, 1800.0);
    let buf = r.draw();
    let text = buffer_text(&buf);
    assert!(text.contains("sky rot "), "{text}");
    assert!(text.contains("maint    scan · scan "), "{text}");
    assert!(text.contains(" receiver "), "{text}");
    assert!(text.contains("· 30 min "), "{text}");
    insta::assert_snapshot!("long_observation_text", text);
    insta::assert_snapshot!("long_observation_styles", buffer_style_map(&buf));
}
