//! Pointing maintenance: keeping the fiber where it couples best, not just
//! on the camera's centroid, over a long observation (the paper's next
//! step, §4: "feedback from a receiver that monitors SMF injection in real
//! time").
//!
//! The camera's target point and the fiber's coupling optimum differ by
//! non-common-path aberrations, chromatic and refraction offsets. The loop
//! steers the fiber to the camera's target point plus an *offset*, which
//! the receiver's readings correct:
//!
//! - `scan` (as REACH/SCExAO do): a grid or spiral of small offsets around
//!   the current one, the receiver averaged at each, a 2-D Gaussian fitted
//!   to flux against the fiber's measured position (a weighted least-squares
//!   quadratic in ln F), the offset moved to its peak; repeated while the
//!   peak moves by more than half the scan radius (a series that does not
//!   settle keeps the mean of its later fits). It runs on the first
//!   lock, on demand, when the receiver's level falls by a set fraction
//!   below the level after the last scan, and at a set interval.
//! - `dither`: a small circular modulation of the fiber about the offset
//!   and lock-in demodulation of the receiver's flux against the fiber's
//!   measured displacement (which carries the loop's own lag and damping):
//!   the regression gives ∇F, and for a Gaussian coupling
//!   ln F = ln F₀ − 4|u − u*|²/MFD², so (MFD²/8)·∇ln F = u* − u, and the
//!   offset moves towards the optimum with the servo's time constant.
//!
//! The modes combine: a scan on lock finds the offset fast, the dither then
//! follows its drift. Scans and modulation run only while holding; the
//! offset stays in the setpoint while aligning. It never exceeds
//! `max_offset`, and the loop's speed and travel limits and its safe states
//! are untouched: this only moves the setpoint. All times are seconds.

use crate::frame::{Point, Reading};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Which maintenance runs besides holding the camera's target point.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Modes {
    pub scan: bool,
    pub dither: bool,
}

impl Modes {
    /// `camera`, `scan`, `dither` or `scan+dither`.
    pub fn name(self) -> &'static str {
        match (self.scan, self.dither) {
            (false, false) => "camera",
            (true, false) => "scan",
            (false, true) => "dither",
            (true, true) => "scan+dither",
        }
    }

    /// The next in the order the interface's key steps through.
    pub fn next(self) -> Modes {
        match (self.scan, self.dither) {
            (false, false) => Modes {
                scan: true,
                dither: false,
            },
            (true, false) => Modes {
                scan: false,
                dither: true,
            },
            (false, true) => Modes {
                scan: true,
                dither: true,
            },
            (true, true) => Modes::default(),
        }
    }
}

impl std::str::FromStr for Modes {
    type Err = String;
    /// `camera`, or `scan`, `dither` joined by `+` or `,`.
    fn from_str(s: &str) -> Result<Self, String> {
        let mut m = Modes::default();
        for part in s.split(['+', ',']).map(str::trim) {
            match part {
                "camera" => {}
                "scan" => m.scan = true,
                "dither" => m.dither = true,
                _ => {
                    return Err(format!(
                        "bad maintenance '{s}': expected camera, scan, dither or scan+dither"
                    ));
                }
            }
        }
        Ok(m)
    }
}

/// The scan's pattern of offsets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pattern {
    /// A square grid walked row by row, alternating direction.
    #[default]
    Grid,
    /// An Archimedean spiral out from the centre, two turns.
    Spiral,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScanConfig {
    pub pattern: Pattern,
    /// Points of the pattern (a grid takes the nearest odd square).
    pub points: usize,
    /// Half-width of the grid or the spiral's outer radius, pixels.
    pub radius: f64,
    /// Time at each point, seconds.
    pub dwell: f64,
    /// The first part of the dwell, while the fiber moves there, is not
    /// averaged, seconds.
    pub settle: f64,
    /// Scan when the loop first locks.
    pub on_lock: bool,
    /// Scan again when the receiver's level falls this fraction below the
    /// level after the last scan (0: never).
    pub drop: f64,
    /// Scan again this long after the last scan ended whatever the level
    /// says, seconds (0: never): a slow drift the level hides in its
    /// noise, or a scan that settled on a poor point, does not last.
    pub interval: f64,
    /// Time constant of the receiver's level, seconds; the level after a
    /// scan is its mean over this time.
    pub monitor_time: f64,
    /// Scans in a row while the peak keeps moving.
    pub iterations: usize,
}

impl Default for ScanConfig {
    fn default() -> Self {
        Self {
            pattern: Pattern::Spiral,
            points: 12,
            radius: 0.8,
            dwell: 2.5,
            settle: 0.3,
            on_lock: true,
            drop: 0.03,
            interval: 300.0,
            monitor_time: 30.0,
            iterations: 4,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DitherConfig {
    /// Radius of the circular modulation, pixels.
    pub radius: f64,
    /// Its frequency, Hz (well inside the stage loop's bandwidth).
    pub frequency: f64,
    /// Time constant of the lock-in's averages, seconds.
    pub demod_time: f64,
    /// Time constant of the offset's servo, seconds.
    pub servo_time: f64,
}

impl Default for DitherConfig {
    fn default() -> Self {
        Self {
            radius: 0.5,
            frequency: 0.5,
            demod_time: 6.0,
            servo_time: 10.0,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MaintainConfig {
    pub modes: Modes,
    pub scan: ScanConfig,
    pub dither: DitherConfig,
    /// The largest offset from the camera's target point, pixels.
    pub max_offset: f64,
    /// Divide the receiver's flux by the camera's core brightness of the
    /// target in the same frames: the seeing's and the sky's changes of
    /// flux and Strehl cancel, and what is left is the fiber's alignment.
    pub normalize: bool,
}

impl Default for MaintainConfig {
    fn default() -> Self {
        Self {
            modes: Modes::default(),
            scan: ScanConfig::default(),
            dither: DitherConfig::default(),
            max_offset: 9.0,
            normalize: true,
        }
    }
}

impl MaintainConfig {
    /// The first setting out of range: (field, value, what is expected).
    pub fn check(&self) -> Option<(&'static str, f64, &'static str)> {
        let s = &self.scan;
        let d = &self.dither;
        let pos = |v: f64| v.is_finite() && v > 0.0;
        [
            (
                "maintain.scan.radius",
                s.radius,
                pos(s.radius),
                "a positive radius in pixels",
            ),
            (
                "maintain.scan.dwell",
                s.dwell,
                pos(s.dwell),
                "a positive time in seconds",
            ),
            (
                "maintain.scan.settle",
                s.settle,
                s.settle.is_finite() && s.settle >= 0.0 && s.settle < s.dwell,
                "a time in seconds, 0 or more and shorter than the dwell",
            ),
            (
                "maintain.scan.points",
                s.points as f64,
                (6..=100).contains(&s.points),
                "6 to 100 points (a 2-D Gaussian has 6 parameters)",
            ),
            (
                "maintain.scan.drop",
                s.drop,
                (0.0..1.0).contains(&s.drop),
                "a fraction from 0 to 1",
            ),
            (
                "maintain.scan.iterations",
                s.iterations as f64,
                (2..=20).contains(&s.iterations),
                "2 to 20 scans in a series (a move is confirmed by the next scan)",
            ),
            (
                "maintain.scan.monitor_time",
                s.monitor_time,
                pos(s.monitor_time),
                "a positive time in seconds",
            ),
            (
                "maintain.scan.interval",
                s.interval,
                s.interval.is_finite() && s.interval >= 0.0,
                "a time in seconds, 0 (never) or more",
            ),
            (
                "maintain.dither.radius",
                d.radius,
                pos(d.radius),
                "a positive radius in pixels",
            ),
            (
                "maintain.dither.frequency",
                d.frequency,
                pos(d.frequency),
                "a positive frequency in Hz",
            ),
            (
                "maintain.dither.demod_time",
                d.demod_time,
                pos(d.demod_time),
                "a positive time in seconds",
            ),
            (
                "maintain.dither.servo_time",
                d.servo_time,
                pos(d.servo_time),
                "a positive time in seconds",
            ),
            (
                "maintain.max_offset",
                self.max_offset,
                pos(self.max_offset),
                "a positive distance in pixels",
            ),
        ]
        .into_iter()
        .find(|c| !c.2)
        .map(|(f, v, _, e)| (f, v, e))
    }
}

/// The scan's offsets around 0, in the order they are visited (the centre
/// first), every step short enough that the loop stays locked.
pub fn pattern(cfg: &ScanConfig) -> Vec<Point> {
    match cfg.pattern {
        Pattern::Grid => {
            let side = ((cfg.points as f64).sqrt().round() as usize).max(3) | 1;
            let h = (side / 2) as i64;
            let step = cfg.radius / h as f64;
            let mut v = vec![Point::default()];
            for (row, j) in (-h..=h).enumerate() {
                let cols: Vec<i64> = if row % 2 == 0 {
                    (-h..=h).collect()
                } else {
                    (-h..=h).rev().collect()
                };
                for i in cols {
                    if i != 0 || j != 0 {
                        v.push(Point::new(i as f64 * step, j as f64 * step));
                    }
                }
            }
            v
        }
        Pattern::Spiral => {
            let n = cfg.points.max(7);
            let turns = 2.0 * std::f64::consts::TAU;
            (0..n)
                .map(|k| {
                    let f = k as f64 / (n - 1) as f64;
                    let a = f * turns;
                    Point::new(a.cos(), a.sin()) * (cfg.radius * f)
                })
                .collect()
        }
    }
}

/// A 2-D Gaussian fitted to (position, flux) samples: ln F as a quadratic,
/// weighted by F² (the variance of ln F is σ²/F²). `None` when fewer than
/// six samples are positive, the system is singular, or the fit has no
/// maximum (its curvature is not negative in every direction).
pub fn fit_gaussian(samples: &[(Point, f64)]) -> Option<(Point, f64)> {
    let good: Vec<&(Point, f64)> = samples.iter().filter(|(_, f)| *f > 0.0).collect();
    if good.len() < 6 {
        return None;
    }
    // Centred and scaled for conditioning.
    let n = good.len() as f64;
    let c = good.iter().fold(Point::default(), |a, (p, _)| a + *p) * (1.0 / n);
    let scale = good
        .iter()
        .map(|(p, _)| (*p - c).norm())
        .fold(0.0f64, f64::max)
        .max(1e-9);
    let mut a = [[0.0f64; 6]; 6];
    let mut b = [0.0f64; 6];
    for (p, f) in &good {
        let d = (*p - c) * (1.0 / scale);
        let row = [1.0, d.x, d.y, d.x * d.x, d.x * d.y, d.y * d.y];
        let w = f * f;
        let y = f.ln();
        for i in 0..6 {
            for j in 0..6 {
                a[i][j] += w * row[i] * row[j];
            }
            b[i] += w * row[i] * y;
        }
    }
    let k = solve6(a, b)?;
    // ∇ = 0: [2k3 k4; k4 2k5] d = −[k1; k2].
    let (hxx, hxy, hyy) = (2.0 * k[3], k[4], 2.0 * k[5]);
    let det = hxx * hyy - hxy * hxy;
    if !(hxx < 0.0 && det > 0.0) {
        return None;
    }
    let dx = (-k[1] * hyy + k[2] * hxy) / det;
    let dy = (-k[2] * hxx + k[1] * hxy) / det;
    let peak = k[0] + k[1] * dx + k[2] * dy + k[3] * dx * dx + k[4] * dx * dy + k[5] * dy * dy;
    let at = c + Point::new(dx, dy) * scale;
    (at.x.is_finite() && at.y.is_finite() && peak.is_finite()).then(|| (at, peak.exp()))
}

/// Gaussian elimination with partial pivoting.
fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> Option<[f64; 6]> {
    let norm = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    for col in 0..6 {
        let piv = (col..6).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() <= 1e-12 * norm {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for r in col + 1..6 {
            let f = a[r][col] / a[col][col];
            let pivot_row = a[col];
            for (x, p) in a[r].iter_mut().zip(pivot_row).skip(col) {
                *x -= f * p;
            }
            b[r] -= f * b[col];
        }
    }
    let mut x = [0.0f64; 6];
    for r in (0..6).rev() {
        let s: f64 = (r + 1..6).map(|k| a[r][k] * x[k]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    Some(x)
}

/// What maintenance is doing, for the interface and the telemetry.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaintainView {
    pub modes: Modes,
    /// The offset from the camera's target point, pixels.
    pub offset: Point,
    /// `idle`, `scan k/n`, `dither` (and the scan's when both run).
    pub activity: String,
    /// Scans done.
    pub scans: usize,
    /// The receiver's level (time-averaged flux), counts per second.
    pub level: Option<f64>,
    /// The level after the last scan, counts per second.
    pub reference: Option<f64>,
    /// The last reading, counts.
    pub last_reading: Option<Reading>,
}

#[derive(Clone, Debug)]
struct Scan {
    centre: Point,
    points: Vec<Point>,
    k: usize,
    t_point: f64,
    /// Per point: Σ flux rate, Σ measured position, readings.
    sums: Vec<(f64, Point, usize)>,
    iteration: usize,
    /// The centres of this series of scans and the flux measured at each.
    history: Vec<(Point, f64)>,
    /// The peaks this series' scans fitted.
    peaks: Vec<Point>,
}

/// EWMA moments for the lock-in.
#[derive(Clone, Debug, Default)]
struct Moments {
    w: f64,
    f: f64,
    u: Point,
    fu: Point,
    uxx: f64,
    uxy: f64,
    uyy: f64,
}

/// The maintenance state machine: frames' fiber positions and receiver
/// readings in, the setpoint out.
#[derive(Clone, Debug)]
pub struct Maintainer {
    cfg: MaintainConfig,
    mfd: f64,
    offset: Point,
    scan: Option<Scan>,
    scans: usize,
    /// Fiber − camera target point of recent frames, and the target's
    /// core brightness on the camera: (t, position, brightness).
    recent: VecDeque<(f64, Point, f64)>,
    /// The receiver's rate, time-averaged (shown), counts per second.
    level: Option<f64>,
    /// The same of the flux the alignment is judged by (normalized when
    /// `normalize`), since the hold began: what the drop trigger watches.
    watch: Option<f64>,
    /// (sum, weight) of the judged flux since the last scan ended, and
    /// when it ended.
    after_scan: Option<(f64, f64, f64)>,
    /// The judged flux's level after the last scan.
    reference: Option<f64>,
    /// When the last reading came (the dither waits for readings).
    last_reading_t: Option<f64>,
    /// When the last scan series ended.
    last_scan_end: Option<f64>,
    moments: Moments,
    /// Time of the dither's first reading in this hold.
    dither_since: Option<f64>,
    holding: bool,
    ever_held: bool,
    last_reading: Option<Reading>,
    now: f64,
}

impl Maintainer {
    pub fn new(cfg: MaintainConfig, mfd: f64) -> Self {
        Self {
            cfg,
            mfd,
            offset: Point::default(),
            scan: None,
            scans: 0,
            recent: VecDeque::new(),
            level: None,
            watch: None,
            after_scan: None,
            reference: None,
            last_reading_t: None,
            last_scan_end: None,
            moments: Moments::default(),
            dither_since: None,
            holding: false,
            ever_held: false,
            last_reading: None,
            now: 0.0,
        }
    }

    pub fn modes(&self) -> Modes {
        self.cfg.modes
    }

    /// Change the modes; a scan under way stops when scanning is switched
    /// off (the offset stays).
    pub fn set_modes(&mut self, m: Modes) {
        self.cfg.modes = m;
        if !m.scan {
            self.abort_scan();
        }
        if !m.dither {
            self.moments = Moments::default();
            self.dither_since = None;
        }
    }

    pub fn offset(&self) -> Point {
        self.offset
    }

    /// Forget the offset (a new target).
    pub fn reset(&mut self) {
        let (cfg, mfd) = (self.cfg.clone(), self.mfd);
        *self = Self::new(cfg, mfd);
    }

    /// Start a scan now (while holding; otherwise at the next hold).
    pub fn request_scan(&mut self) -> Result<(), &'static str> {
        if !self.holding {
            return Err("a scan needs the loop holding");
        }
        if self.scan.is_none() {
            self.start_scan(self.offset, 0);
        }
        Ok(())
    }

    /// Whether a scan is under way.
    pub fn scanning(&self) -> bool {
        self.scan.is_some()
    }

    /// Where the fiber should be relative to the camera's target point at
    /// `t`: the offset, plus the scan's point or the dither's modulation
    /// while holding.
    pub fn setpoint(&self, t: f64) -> Point {
        if !self.holding {
            return self.offset;
        }
        if let Some(s) = &self.scan {
            return s.centre + s.points[s.k];
        }
        if self.cfg.modes.dither && self.readings_coming(t) {
            return self.offset + self.modulation(t);
        }
        self.offset
    }

    /// Whether readings arrive: one within the last two seconds, or within
    /// two of their own exposures (without them a modulation would cost
    /// coupling for nothing).
    fn readings_coming(&self, t: f64) -> bool {
        match (self.last_reading_t, self.last_reading) {
            (Some(tr), Some(r)) => t - tr <= 2.0f64.max(2.0 * r.exposure),
            _ => false,
        }
    }

    /// The scan's clock at `t`, before the setpoint is read for this
    /// frame: the next point once the dwell is over, the fit after the
    /// last. Returns the scan's result when it ends.
    pub fn tick(&mut self, t: f64) -> Option<String> {
        self.now = t;
        if let Some(s) = self.scan.as_mut()
            && t - s.t_point >= self.cfg.scan.dwell * (1.0 - 1e-9)
        {
            s.k += 1;
            s.t_point = t;
            if s.k == s.points.len() {
                return Some(self.finish_scan());
            }
        }
        None
    }

    fn modulation(&self, t: f64) -> Point {
        let d = &self.cfg.dither;
        let a = std::f64::consts::TAU * d.frequency * t;
        Point::new(a.cos(), a.sin()) * d.radius
    }

    /// One frame at `t`: whether the loop holds, and the fiber's measured
    /// position relative to the camera's target point. Returns a message
    /// when something the operator should know happened.
    pub fn frame(
        &mut self,
        t: f64,
        holding: bool,
        fiber_rel: Option<(Point, f64)>,
    ) -> Option<String> {
        self.now = t;
        let mut news = None;
        if holding != self.holding {
            self.holding = holding;
            if !holding {
                // Aligning again or safe: no scan, no modulation.
                if self.scan.is_some() {
                    news = Some("scan stopped: the loop left holding; offset kept".to_string());
                }
                self.abort_scan();
                self.moments = Moments::default();
                self.dither_since = None;
            } else {
                // The level before the hold saw the fiber off the star.
                self.watch = None;
                if self.cfg.modes.scan && self.cfg.scan.on_lock && !self.ever_held {
                    self.start_scan(self.offset, 0);
                    news = Some("holding: scanning for the coupling optimum".into());
                }
            }
            self.ever_held |= holding;
        }
        if let Some((p, b)) = fiber_rel {
            self.recent.push_back((t, p, b));
            while self.recent.len() > 1 && self.recent.front().is_some_and(|f| f.0 < t - 5.0) {
                self.recent.pop_front();
            }
        }
        news
    }

    /// The fiber's mean measured position and the target's mean core
    /// brightness over a reading's integration.
    fn during(&self, r: &Reading) -> Option<(Point, f64)> {
        let t0 = r.t - r.exposure;
        let (mut sum, mut b, mut n) = (Point::default(), 0.0, 0usize);
        for (t, p, br) in &self.recent {
            if *t >= t0 - 1e-9 && *t < r.t - 1e-9 {
                sum = sum + *p;
                b += br;
                n += 1;
            }
        }
        if n > 0 {
            Some((sum * (1.0 / n as f64), b / n as f64))
        } else {
            self.recent.back().map(|x| (x.1, x.2))
        }
    }

    /// A receiver reading. Returns a message when a scan is triggered.
    pub fn reading(&mut self, r: Reading) -> Option<String> {
        self.last_reading = Some(r);
        self.last_reading_t = Some(r.t);
        if !(r.exposure > 0.0 && r.counts.is_finite()) {
            return None;
        }
        let rate = r.counts / r.exposure;
        let during = self.during(&r);
        // What the alignment is judged by: the rate, or the rate over the
        // camera's core brightness of the same frames.
        let flux = match during {
            Some((_, b)) if self.cfg.normalize && b > 0.0 => rate / b,
            Some(_) if self.cfg.normalize => return None,
            _ => rate,
        };
        // The levels: EWMAs in seconds.
        let a = 1.0 - (-r.exposure / self.cfg.scan.monitor_time).exp();
        let ewma = |old: Option<f64>, v: f64| Some(old.map_or(v, |l| l + a * (v - l)));
        self.level = ewma(self.level, rate);
        if !self.holding {
            return None;
        }
        self.watch = ewma(self.watch, flux);
        let pos = during.map(|d| d.0);
        if let Some(s) = self.scan.as_mut() {
            let start = s.t_point + self.cfg.scan.settle;
            let end = s.t_point + self.cfg.scan.dwell;
            if r.t - r.exposure >= start - 1e-9
                && r.t <= end + 1e-9
                && let Some(p) = pos
            {
                let e = &mut s.sums[s.k];
                e.0 += flux;
                e.1 = e.1 + p;
                e.2 += 1;
            }
            return None;
        }
        let mut news = None;
        if let Some((sum, w, t_end)) = self.after_scan.as_mut() {
            *sum += flux * r.exposure;
            *w += r.exposure;
            if r.t - *t_end >= self.cfg.scan.monitor_time {
                let reference = *sum / *w;
                self.reference = Some(reference);
                // The watched level restarts from it: the scan's own dip
                // is not a drop.
                self.watch = Some(reference);
                self.after_scan = None;
            }
        } else if self.cfg.modes.scan
            && self.cfg.scan.interval > 0.0
            && self
                .last_scan_end
                .is_some_and(|t| r.t - t >= self.cfg.scan.interval)
        {
            self.start_scan(self.offset, 0);
            return Some(format!(
                "{:.0} s since the last scan: scanning",
                self.cfg.scan.interval
            ));
        } else if self.cfg.modes.scan
            && self.cfg.scan.drop > 0.0
            && let (Some(l), Some(rf)) = (self.watch, self.reference)
            && l < (1.0 - self.cfg.scan.drop) * rf
        {
            news = Some(format!(
                "receiver level {:.0}% below its level after the last scan: scanning",
                100.0 * (1.0 - l / rf)
            ));
            self.start_scan(self.offset, 0);
            return news;
        }
        if self.cfg.modes.dither
            && let Some(p) = pos
        {
            self.demodulate(r, flux, p - self.offset);
        }
        news
    }

    fn demodulate(&mut self, r: Reading, f: f64, u: Point) {
        let d = self.cfg.dither.clone();
        let since = *self.dither_since.get_or_insert(r.t);
        let a = 1.0 - (-r.exposure / d.demod_time).exp();
        let m = &mut self.moments;
        let mix = |old: f64, new: f64| old + a * (new - old);
        m.w = mix(m.w, 1.0);
        m.f = mix(m.f, f);
        m.u = Point::new(mix(m.u.x, u.x), mix(m.u.y, u.y));
        m.fu = Point::new(mix(m.fu.x, f * u.x), mix(m.fu.y, f * u.y));
        m.uxx = mix(m.uxx, u.x * u.x);
        m.uxy = mix(m.uxy, u.x * u.y);
        m.uyy = mix(m.uyy, u.y * u.y);
        // Averages debiased for the start (weights sum to m.w).
        if r.t - since < d.demod_time || m.w <= 0.0 || m.f <= 0.0 {
            return;
        }
        let w = m.w;
        let (mf, mu) = (m.f / w, m.u * (1.0 / w));
        let cxx = m.uxx / w - mu.x * mu.x;
        let cxy = m.uxy / w - mu.x * mu.y;
        let cyy = m.uyy / w - mu.y * mu.y;
        let cfx = m.fu.x / w - mf * mu.x;
        let cfy = m.fu.y / w - mf * mu.y;
        let det = cxx * cyy - cxy * cxy;
        // The modulation must be visible in the measured motion.
        let floor = (0.1 * d.radius * d.radius).powi(2);
        if det.is_nan() || det <= floor || mf <= 0.0 {
            return;
        }
        let gx = (cyy * cfx - cxy * cfy) / det;
        let gy = (cxx * cfy - cxy * cfx) / det;
        // (MFD²/8) ∇ln F is the way to the optimum.
        let toward = Point::new(gx, gy) * (self.mfd * self.mfd / 8.0 / mf);
        let mut step = toward * (r.exposure / d.servo_time);
        let cap = 0.5 * d.radius;
        if step.norm() > cap {
            step = step * (cap / step.norm());
        }
        self.offset = self.clamp(self.offset + step);
    }

    fn clamp(&self, p: Point) -> Point {
        let n = p.norm();
        if n > self.cfg.max_offset {
            p * (self.cfg.max_offset / n)
        } else {
            p
        }
    }

    fn start_scan(&mut self, centre: Point, iteration: usize) {
        self.start_series(centre, iteration, (Vec::new(), Vec::new()));
    }

    fn start_series(
        &mut self,
        centre: Point,
        iteration: usize,
        (history, peaks): (Vec<(Point, f64)>, Vec<Point>),
    ) {
        let points = pattern(&self.cfg.scan);
        self.scan = Some(Scan {
            centre,
            sums: vec![(0.0, Point::default(), 0); points.len()],
            points,
            k: 0,
            t_point: self.now,
            iteration,
            history,
            peaks,
        });
        self.after_scan = None;
    }

    fn abort_scan(&mut self) {
        self.scan = None;
    }

    fn finish_scan(&mut self) -> String {
        let Some(mut s) = self.scan.take() else {
            return String::new();
        };
        // The pattern starts at its centre: the flux there.
        if let Some(c) = s.sums.first().filter(|c| c.2 > 0) {
            s.history.push((s.centre, c.0 / c.2 as f64));
        }
        let samples: Vec<(Point, f64)> = s
            .sums
            .iter()
            .filter(|e| e.2 > 0)
            .map(|e| (e.1 * (1.0 / e.2 as f64), e.0 / e.2 as f64))
            .collect();
        if samples.len() < s.points.len() / 2 {
            // No receiver, or one too slow for the dwell: nothing to fit.
            self.offset = s.history.first().map_or(s.centre, |h| h.0);
            self.last_scan_end = Some(self.now);
            return format!(
                "scan failed: readings at {} of {} points (a receiver whose readings fit in {:.1} s is needed); offset kept at ({:.2}, {:.2}) px",
                samples.len(),
                s.points.len(),
                self.cfg.scan.dwell - self.cfg.scan.settle,
                self.offset.x,
                self.offset.y
            );
        }
        let best = samples
            .iter()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|x| x.0);
        let r = self.cfg.scan.radius;
        let (peak, how) = match fit_gaussian(&samples) {
            // A peak far outside the pattern is an extrapolation: go no
            // further than the pattern's edge in its direction.
            Some((p, _)) => {
                let d = p - s.centre;
                let lim = 1.5 * r;
                let p = if d.norm() > lim {
                    s.centre + d * (lim / d.norm())
                } else {
                    p
                };
                (p, "Gaussian fit")
            }
            None => match best {
                Some(b) => (b, "best point (no Gaussian maximum)"),
                None => (s.centre, "no readings"),
            },
        };
        let peak = self.clamp(peak);
        self.scans += 1;
        s.peaks.push(peak);
        let moved = (peak - s.centre).norm();
        if moved > 0.5 * r {
            if s.iteration + 1 < self.cfg.scan.iterations {
                self.offset = peak;
                let it = s.iteration + 1;
                self.start_series(peak, it, (s.history, s.peaks));
                return format!(
                    "scan {}: peak moved {moved:.2} px ({how}); scanning again about it",
                    self.scans
                );
            }
            // Still moving after the last scan of the series: the fits
            // scatter about the optimum by more than the pattern's radius;
            // their mean (the first left out, it came from afar) is kept.
            let later = &s.peaks[1.min(s.peaks.len() - 1)..];
            let mean =
                later.iter().fold(Point::default(), |a, p| a + *p) * (1.0 / later.len() as f64);
            self.offset = self.clamp(mean);
            self.after_scan = Some((0.0, 0.0, self.now));
            self.last_scan_end = Some(self.now);
            return format!(
                "scan {}: the peak did not settle in {} scans; offset ({:.2}, {:.2}) px, the mean of the last {} fits",
                self.scans,
                self.cfg.scan.iterations,
                self.offset.x,
                self.offset.y,
                later.len()
            );
        }
        self.offset = peak;
        self.after_scan = Some((0.0, 0.0, self.now));
        self.last_scan_end = Some(self.now);
        format!(
            "scan {}: offset ({:.2}, {:.2}) px from the camera's target point ({how})",
            self.scans, self.offset.x, self.offset.y
        )
    }

    pub fn view(&self) -> MaintainView {
        let activity = match (&self.scan, self.cfg.modes.dither && self.holding) {
            (Some(s), _) => format!("scan {}/{}", s.k + 1, s.points.len()),
            (None, true) => "dither".into(),
            (None, false) => "idle".into(),
        };
        MaintainView {
            modes: self.cfg.modes,
            offset: self.offset,
            activity,
            scans: self.scans,
            level: self.level,
            reference: self.reference,
            last_reading: self.last_reading,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_gaussian_is_fitted_exactly() {
        let c = Point::new(0.7, -0.4);
        let s: Vec<(Point, f64)> = pattern(&ScanConfig::default())
            .into_iter()
            .map(|p| (p, 1000.0 * (-4.0 * (p - c).norm().powi(2) / 81.0).exp()))
            .collect();
        let (at, a) = fit_gaussian(&s).expect("a maximum");
        assert!(at.dist(c) < 1e-9, "{at:?}");
        assert!((a - 1000.0).abs() < 1e-6, "{a}");
        // A bowl and a saddle have no maximum.
        let bowl: Vec<(Point, f64)> = s
            .iter()
            .map(|(p, _)| (*p, (4.0 * p.norm().powi(2) / 81.0).exp()))
            .collect();
        assert!(fit_gaussian(&bowl).is_none());
        let saddle: Vec<(Point, f64)> = s
            .iter()
            .map(|(p, _)| (*p, ((p.x * p.x - p.y * p.y) / 9.0).exp()))
            .collect();
        assert!(fit_gaussian(&saddle).is_none());
    }

    #[test]
    fn patterns_step_gently_and_start_at_the_centre() {
        for pattern_kind in [Pattern::Grid, Pattern::Spiral] {
            let cfg = ScanConfig {
                pattern: pattern_kind,
                points: 13,
                ..ScanConfig::default()
            };
            let p = pattern(&cfg);
            assert_eq!(p[0], Point::default());
            let widest = p.iter().map(|q| q.norm()).fold(0.0, f64::max);
            assert!(widest <= cfg.radius * 1.415, "{widest}");
            let longest = p.windows(2).map(|w| w[0].dist(w[1])).fold(0.0, f64::max);
            assert!(longest <= 1.42 * cfg.radius, "{pattern_kind:?}: {longest}");
        }
        let grid = ScanConfig {
            pattern: Pattern::Grid,
            points: 9,
            ..ScanConfig::default()
        };
        assert_eq!(pattern(&grid).len(), 9);
        assert_eq!(pattern(&ScanConfig::default()).len(), 12);
    }

    #[test]
    fn modes_parse_and_cycle() {
        let m: Modes = "scan+dither".parse().unwrap_or_default();
        assert!(m.scan && m.dither);
        assert_eq!("camera".parse::<Modes>(), Ok(Modes::default()));
        assert!("spin".parse::<Modes>().is_err());
        let mut k = Modes::default();
        let names: Vec<&str> = (0..4)
            .map(|_| {
                k = k.next();
                k.name()
            })
            .collect();
        assert_eq!(names, ["scan", "dither", "scan+dither", "camera"]);
    }

    /// An ideal plant: the fiber is exactly at the setpoint; the flux is a
    /// Gaussian of the distance to the optimum.
    fn run(modes: Modes, optimum: Point, seconds: f64) -> Maintainer {
        let cfg = MaintainConfig {
            modes,
            ..MaintainConfig::default()
        };
        let mut m = Maintainer::new(cfg, 9.0);
        let dt = 0.05;
        for k in 0..(seconds / dt) as usize {
            let t = k as f64 * dt;
            m.tick(t);
            let p = m.setpoint(t);
            m.frame(t, true, Some((p, 1.0)));
            let f = 1e4 * (-4.0 * (p - optimum).norm().powi(2) / 81.0).exp();
            m.reading(Reading {
                t: t + dt,
                exposure: dt,
                counts: f * dt,
            });
        }
        m
    }

    #[test]
    fn scan_and_dither_find_the_optimum() {
        let opt = Point::new(1.9, -0.6);
        let s = run(
            Modes {
                scan: true,
                dither: false,
            },
            opt,
            150.0,
        );
        assert!(s.offset().dist(opt) < 0.05, "scan: {:?}", s.offset());
        let d = run(
            Modes {
                scan: false,
                dither: true,
            },
            opt,
            120.0,
        );
        assert!(d.offset().dist(opt) < 0.1, "dither: {:?}", d.offset());
        let c = run(Modes::default(), opt, 20.0);
        assert_eq!(c.offset(), Point::default());
    }

    #[test]
    fn without_readings_nothing_moves_for_nothing() {
        // No receiver: the dither does not modulate, a scan fails and
        // keeps the offset, and no reference is set.
        let cfg = MaintainConfig {
            modes: Modes {
                scan: true,
                dither: true,
            },
            ..MaintainConfig::default()
        };
        let mut m = Maintainer::new(cfg, 9.0);
        let mut said = Vec::new();
        for k in 0..800 {
            let t = k as f64 * 0.05;
            said.extend(m.tick(t));
            let p = m.setpoint(t);
            if !m.scanning() {
                assert_eq!(p, Point::default(), "t {t}");
            }
            said.extend(m.frame(t, true, Some((p, 1.0))));
        }
        assert!(
            said.iter()
                .any(|s| s.starts_with("scan failed: readings at 0 of 12 points")),
            "{said:?}"
        );
        assert_eq!(m.offset(), Point::default());
        assert!(m.view().reference.is_none());
    }
}
