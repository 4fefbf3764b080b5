//! The one key table of the operator interface: every binding's
//! keys, the action it triggers, its help text and the phases in which it
//! applies. Dispatch ([`action_for`]), the footer hints ([`footer_hints`])
//! and the `?` help overlay ([`help_lines`]) are all read from [`KEYS`], so
//! they cannot disagree.

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use smfcouple_core::acquire::Phase;

/// What a key asks the interface to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Action {
    /// Quit; while the loop is closed, only once confirmed.
    Quit,
    /// Close the help or cancel a question; never quits.
    Escape,
    Help,
    /// Show or hide the event log pane.
    Log,
    NextCandidate,
    PrevCandidate,
    /// Select the highlighted candidate; on the selected one, confirm.
    SelectOrConfirm,
    RaiseThreshold,
    LowerThreshold,
    RaiseMinRadius,
    LowerMinRadius,
    RaiseMaxRadius,
    LowerMaxRadius,
    ToggleRefs,
    /// Start the alignment loop, or stop it when it runs.
    ToggleAlign,
    Abort,
    Pause,
    RenderMode,
    Stretch,
    Limits,
    Colormap,
    ZoomIn,
    ZoomOut,
    PanLeft,
    PanRight,
    PanUp,
    PanDown,
    ResetView,
    /// The pixel readout's crosshair on/off (while on, the arrows move it).
    Crosshair,
    Theme,
    /// Replay: the next / previous recorded frame.
    NextFrame,
    PrevFrame,
    /// Replay: the first / last frame.
    FirstFrame,
    LastFrame,
    /// Replay: type a frame number, Enter jumps to it.
    JumpToFrame,
    /// Replay: playback speed ×2 / ÷2.
    Faster,
    Slower,
    /// Replay: write the overlays as a ds9 region file beside the frame.
    WriteRegions,
    /// Show or hide the current frame's FITS header.
    Header,
    /// Save the screen (text with colours, PNG) and the frame (FITS).
    Save,
    /// Centre and zoom on the target; again to fit the whole image.
    CentreOnTarget,
    /// Pointing maintenance: camera → scan → dither → scan+dither.
    Maintenance,
    /// Scan the fiber about its offset now.
    ScanNow,
    /// The receiver chart's time window: 1, 5, 30, 60 minutes.
    ReceiverWindow,
}

/// One key: a code and whether Ctrl is held (Shift is carried by the
/// character itself: 'T' is Shift-t).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Key {
    pub code: KeyCode,
    pub ctrl: bool,
}

const fn ch(c: char) -> Key {
    Key {
        code: KeyCode::Char(c),
        ctrl: false,
    }
}

const fn code(code: KeyCode) -> Key {
    Key { code, ctrl: false }
}

const fn ctrl(c: char) -> Key {
    Key {
        code: KeyCode::Char(c),
        ctrl: true,
    }
}

impl Key {
    /// How the key is written in the footer and the help overlay.
    pub fn label(self) -> String {
        let base = match self.code {
            KeyCode::Char(' ') => "Space".to_string(),
            KeyCode::Char(c) => c.to_string(),
            KeyCode::Esc => "Esc".into(),
            KeyCode::Enter => "Enter".into(),
            KeyCode::Tab => "Tab".into(),
            KeyCode::BackTab => "S-Tab".into(),
            KeyCode::Up => "↑".into(),
            KeyCode::Down => "↓".into(),
            KeyCode::Left => "←".into(),
            KeyCode::Right => "→".into(),
            other => format!("{other:?}"),
        };
        if self.ctrl {
            format!("Ctrl-{base}")
        } else {
            base
        }
    }

    /// The key event a terminal sends for this key.
    pub fn event(self) -> KeyEvent {
        let mut m = KeyModifiers::empty();
        if self.ctrl {
            m |= KeyModifiers::CONTROL;
        }
        if let KeyCode::Char(c) = self.code
            && c.is_ascii_uppercase()
        {
            m |= KeyModifiers::SHIFT;
        }
        if self.code == KeyCode::BackTab {
            m |= KeyModifiers::SHIFT;
        }
        KeyEvent::new(self.code, m)
    }

    /// Whether a terminal key event is this key.
    pub fn matches(self, ev: &KeyEvent) -> bool {
        let ev_ctrl = ev.modifiers.contains(KeyModifiers::CONTROL);
        ev_ctrl == self.ctrl && ev.code == self.code
    }
}

/// The phases a binding applies in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum When {
    Always,
    /// While the operator chooses the target (detecting, target selected).
    Choosing,
    /// Before the closed loop (detecting, target selected, references on).
    BeforeLoop,
    /// Once the references are identified (identified, aligning, holding,
    /// safe).
    Loop,
    /// Any phase but detecting.
    Sequence,
    /// Replaying a recording (any phase); not bound on the simulator.
    Replay,
}

impl When {
    pub fn applies(self, phase: &Phase) -> bool {
        match self {
            When::Always => true,
            When::Choosing => matches!(phase, Phase::Detecting | Phase::TargetSelected),
            When::BeforeLoop => matches!(
                phase,
                Phase::Detecting | Phase::TargetSelected | Phase::ReferencesOn
            ),
            When::Loop => matches!(
                phase,
                Phase::Identified | Phase::Aligning | Phase::Holding | Phase::Safe(_)
            ),
            When::Sequence => !matches!(phase, Phase::Detecting),
            When::Replay => true,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            When::Always => "always",
            When::Choosing => "choosing",
            When::BeforeLoop => "before loop",
            When::Loop => "loop",
            When::Sequence => "sequence",
            When::Replay => "replay",
        }
    }
}

/// One row of the key table.
#[derive(Clone, Copy, Debug)]
pub struct Binding {
    pub keys: &'static [Key],
    pub action: Action,
    /// A word or two for the footer.
    pub hint: &'static str,
    /// The help overlay's line.
    pub help: &'static str,
    pub when: When,
    /// Shown in the footer when it applies.
    pub footer: bool,
}

const fn row(
    keys: &'static [Key],
    action: Action,
    hint: &'static str,
    help: &'static str,
    when: When,
    footer: bool,
) -> Binding {
    Binding {
        keys,
        action,
        hint,
        help,
        when,
        footer,
    }
}

use Action as A;
use When as W;

/// The key table. No key appears twice (a test checks it).
pub const KEYS: &[Binding] = &[
    row(
        &[code(KeyCode::Down), ch('j'), code(KeyCode::Tab)],
        A::NextCandidate,
        "next",
        "highlight the next (fainter) candidate",
        W::Choosing,
        true,
    ),
    row(
        &[code(KeyCode::Up), ch('k'), code(KeyCode::BackTab)],
        A::PrevCandidate,
        "prev",
        "highlight the previous (brighter) candidate",
        W::Choosing,
        true,
    ),
    row(
        &[code(KeyCode::Enter)],
        A::SelectOrConfirm,
        "select/confirm",
        "select the highlighted candidate; again to confirm it",
        W::Choosing,
        true,
    ),
    row(
        &[ch('T')],
        A::RaiseThreshold,
        "threshold",
        "raise the minimum intensity (fewer candidates)",
        W::Always,
        true,
    ),
    row(
        &[ch('t')],
        A::LowerThreshold,
        "",
        "lower the minimum intensity (more candidates)",
        W::Always,
        true,
    ),
    row(
        &[ch('R')],
        A::RaiseMinRadius,
        "min radius",
        "raise the minimum radius",
        W::BeforeLoop,
        true,
    ),
    row(
        &[ch('r')],
        A::LowerMinRadius,
        "",
        "lower the minimum radius",
        W::BeforeLoop,
        true,
    ),
    row(
        &[ch('M')],
        A::RaiseMaxRadius,
        "max radius",
        "raise the maximum radius",
        W::BeforeLoop,
        true,
    ),
    row(
        &[ch('m')],
        A::LowerMaxRadius,
        "",
        "lower the maximum radius",
        W::BeforeLoop,
        true,
    ),
    row(
        &[ch('f')],
        A::ToggleRefs,
        "refs",
        "reference fibers on/off (before confirming)",
        W::Choosing,
        false,
    ),
    row(
        &[ch('a')],
        A::ToggleAlign,
        "align",
        "start/stop the alignment loop",
        W::Loop,
        true,
    ),
    row(
        &[ch('d')],
        A::Maintenance,
        "maintenance",
        "pointing maintenance: camera / scan / dither / scan+dither",
        W::Loop,
        false,
    ),
    row(
        &[ch('o')],
        A::ScanNow,
        "scan",
        "scan the fiber for the coupling optimum now (holding, scan on)",
        W::Loop,
        false,
    ),
    row(
        &[ch('e')],
        A::ReceiverWindow,
        "receiver",
        "receiver chart window: 1 / 5 / 30 / 60 min",
        W::Always,
        false,
    ),
    row(
        &[ch('x')],
        A::Abort,
        "abort",
        "abort: stop the stage, references off, back to detecting",
        W::Sequence,
        true,
    ),
    row(
        &[ch(' ')],
        A::Pause,
        "pause",
        "pause/resume the frames",
        W::Always,
        true,
    ),
    row(
        &[ch('b')],
        A::RenderMode,
        "braille",
        "render mode: half-block / braille",
        W::Always,
        false,
    ),
    row(
        &[ch('s')],
        A::Stretch,
        "stretch",
        "stretch: linear / log / asinh / sqrt",
        W::Always,
        false,
    ),
    row(
        &[ch('z')],
        A::Limits,
        "limits",
        "limits: zscale / min-max",
        W::Always,
        false,
    ),
    row(
        &[ch('c')],
        A::Colormap,
        "colormap",
        "colormap: grey / viridis / inferno",
        W::Always,
        false,
    ),
    row(
        &[ch('+'), ch('=')],
        A::ZoomIn,
        "zoom",
        "zoom in",
        W::Always,
        false,
    ),
    row(&[ch('-')], A::ZoomOut, "", "zoom out", W::Always, false),
    row(&[ch('H')], A::PanLeft, "", "pan left", W::Always, false),
    row(&[ch('L')], A::PanRight, "", "pan right", W::Always, false),
    row(&[ch('K')], A::PanUp, "", "pan up", W::Always, false),
    row(&[ch('J')], A::PanDown, "", "pan down", W::Always, false),
    row(
        &[ch('0')],
        A::ResetView,
        "",
        "fit the whole image",
        W::Always,
        false,
    ),
    row(
        &[ch('p')],
        A::Crosshair,
        "crosshair",
        "pixel crosshair on/off; ←↓↑→ move it 1 px, Shift+arrow 10 px",
        W::Always,
        false,
    ),
    row(
        &[ch('y')],
        A::Theme,
        "theme",
        "next theme",
        W::Always,
        false,
    ),
    row(
        &[code(KeyCode::Right), ch('.')],
        A::NextFrame,
        "frame",
        "next frame",
        W::Replay,
        true,
    ),
    row(
        &[code(KeyCode::Left), ch(',')],
        A::PrevFrame,
        "",
        "previous frame",
        W::Replay,
        true,
    ),
    row(
        &[ch('g')],
        A::FirstFrame,
        "first/last",
        "first frame",
        W::Replay,
        true,
    ),
    row(&[ch('G')], A::LastFrame, "", "last frame", W::Replay, true),
    row(
        &[ch(':')],
        A::JumpToFrame,
        "goto",
        "jump to frame N (type N, then Enter)",
        W::Replay,
        true,
    ),
    row(
        &[ch(']')],
        A::Faster,
        "speed",
        "play faster (×2)",
        W::Replay,
        true,
    ),
    row(
        &[ch('[')],
        A::Slower,
        "",
        "play slower (÷2)",
        W::Replay,
        true,
    ),
    row(
        &[ch('w')],
        A::WriteRegions,
        "regions",
        "write the overlays as a ds9 region file beside the frame",
        W::Replay,
        false,
    ),
    row(
        &[ch('h')],
        A::Header,
        "header",
        "show/hide the frame's FITS header keys",
        W::Always,
        false,
    ),
    row(
        &[ch('S')],
        A::Save,
        "save",
        "save the screen (.ans, .png) and the frame (.fits)",
        W::Always,
        false,
    ),
    row(
        &[ch('C')],
        A::CentreOnTarget,
        "centre",
        "centre and zoom on the target (8 MFD across); again to fit",
        W::Always,
        false,
    ),
    row(
        &[ch('?')],
        A::Help,
        "help",
        "show/hide this help",
        W::Always,
        true,
    ),
    row(
        &[ch('l')],
        A::Log,
        "log",
        "show/hide the event log (UTC: state changes, alarms, commands)",
        W::Always,
        false,
    ),
    row(
        &[code(KeyCode::Esc)],
        A::Escape,
        "close",
        "close the help, the log or the header, cancel a question (never quits)",
        W::Always,
        false,
    ),
    row(
        &[ch('q'), ctrl('c')],
        A::Quit,
        "quit",
        "quit (the stage is stopped; asks first while the loop is closed)",
        W::Always,
        true,
    ),
];

/// The binding a key event triggers, whatever the phase.
pub fn binding_for(ev: &KeyEvent) -> Option<&'static Binding> {
    KEYS.iter().find(|b| b.keys.iter().any(|k| k.matches(ev)))
}

/// The action a key event triggers, whatever the phase.
pub fn action_for(ev: &KeyEvent) -> Option<Action> {
    binding_for(ev).map(|b| b.action)
}

/// With the crosshair on, the arrows move it instead of doing what their
/// rows say: (right, up) on the screen, in image pixels, 10 with Shift;
/// `None` for any other key (Ctrl-arrows included).
pub fn crosshair_step(ev: &KeyEvent) -> Option<(i64, i64)> {
    if ev.modifiers.contains(KeyModifiers::CONTROL) {
        return None;
    }
    let n = if ev.modifiers.contains(KeyModifiers::SHIFT) {
        10
    } else {
        1
    };
    match ev.code {
        KeyCode::Left => Some((-n, 0)),
        KeyCode::Right => Some((n, 0)),
        KeyCode::Up => Some((0, n)),
        KeyCode::Down => Some((0, -n)),
        _ => None,
    }
}

/// The keys of a binding as written in the help: labels joined by '/'.
pub fn keys_label(b: &Binding) -> String {
    b.keys
        .iter()
        .map(|k| k.label())
        .collect::<Vec<_>>()
        .join("/")
}

/// Footer hints for `phase`: (first key label, hint) of every footer
/// binding that applies; bindings without a hint of their own (the second
/// half of a raise/lower pair) join the previous one's key.
pub fn footer_hints(phase: &Phase) -> Vec<(String, &'static str)> {
    footer_hints_for(phase, false)
}

/// Footer hints for `phase`, with the replay keys when `replay`.
pub fn footer_hints_for(phase: &Phase, replay: bool) -> Vec<(String, &'static str)> {
    let mut out: Vec<(String, &'static str)> = Vec::new();
    for b in KEYS
        .iter()
        .filter(|b| b.footer && b.when.applies(phase) && (replay || b.when != When::Replay))
    {
        let key = b.keys[0].label();
        if b.hint.is_empty() {
            if let Some(last) = out.last_mut() {
                last.0.push('/');
                last.0.push_str(&key);
            }
        } else {
            out.push((key, b.hint));
        }
    }
    out
}

/// Width of the key column in the help overlay.
pub const HELP_KEY_WIDTH: usize = 16;

/// The help overlay's lines, one per binding: keys, help text, phases.
pub fn help_lines() -> Vec<String> {
    help_lines_for(false)
}

/// The help overlay's lines, with the replay keys when `replay`.
pub fn help_lines_for(replay: bool) -> Vec<String> {
    KEYS.iter()
        .filter(|b| replay || b.when != When::Replay)
        .map(|b| {
            let when = if b.when == When::Always {
                String::new()
            } else {
                format!("  [{}]", b.when.name())
            };
            format!(
                "{:<w$}{}{}",
                keys_label(b),
                b.help,
                when,
                w = HELP_KEY_WIDTH
            )
        })
        .collect()
}

/// Parse one key label of the help overlay back into a key.
pub fn parse_label(label: &str) -> Option<Key> {
    if let Some(rest) = label.strip_prefix("Ctrl-") {
        let k = parse_label(rest)?;
        return Some(Key { ctrl: true, ..k });
    }
    let c = match label {
        "Space" => KeyCode::Char(' '),
        "Esc" => KeyCode::Esc,
        "Enter" => KeyCode::Enter,
        "Tab" => KeyCode::Tab,
        "S-Tab" => KeyCode::BackTab,
        "↑" => KeyCode::Up,
        "↓" => KeyCode::Down,
        "←" => KeyCode::Left,
        "→" => KeyCode::Right,
        s => {
            let mut it = s.chars();
            let c = it.next()?;
            if it.next().is_some() {
                return None;
            }
            KeyCode::Char(c)
        }
    };
    Some(code(c))
}
