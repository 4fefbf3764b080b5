//! The run's event log: every change of the sequence's state, with the
//! frame and frame time it happened at and, for `safe` and `failed`, why
//! (a fault's reason reaches stderr, the telemetry and the JSON
//! summary). Built from the phase after each frame, so it is the same
//! whatever drives the core; the shell adds the run's own end (the
//! operator lost, a signal) with [`EventLog::end`].

use crate::acquire::Phase;
#[cfg(test)]
use crate::acquire::SafeCause;
use serde::{Deserialize, Serialize};

/// One change of state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// The frame after which the state was new.
    pub frame: u64,
    /// That frame's time, seconds.
    pub t: f64,
    pub from: String,
    pub to: String,
    /// Why, where the state has a reason (safe, failed, the run's end).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

impl Event {
    /// One line for a log: `frame 68 t 3.400 s: aligning → holding`, with
    /// `(reason)` where there is one.
    pub fn line(&self) -> String {
        let mut s = format!(
            "frame {} t {:.3} s: {} → {}",
            self.frame, self.t, self.from, self.to
        );
        if let Some(r) = &self.reason {
            s.push_str(&format!(" ({r})"));
        }
        s
    }
}

/// The state's reason in the operator's words, if it has one.
pub fn reason_of(p: &Phase) -> Option<String> {
    match p {
        Phase::Safe(r) | Phase::Failed(r) => Some(r.to_string()),
        _ => None,
    }
}

/// Most events a log keeps (a run that flaps between states for an hour
/// must not grow without bound); later ones are counted.
pub const MAX_EVENTS: usize = 10_000;

/// Follows the phase frame after frame and keeps its changes.
#[derive(Clone, Debug)]
pub struct EventLog {
    last: Phase,
    last_frame: (u64, f64),
    pub events: Vec<Event>,
    /// Events past [`MAX_EVENTS`], not kept.
    pub overflow: u64,
}

impl Default for EventLog {
    fn default() -> Self {
        Self {
            last: Phase::Detecting,
            last_frame: (0, 0.0),
            events: Vec::new(),
            overflow: 0,
        }
    }
}

impl EventLog {
    /// The phase after frame `frame` at time `t`: an event if it changed
    /// (a new reason in the same state counts as a change).
    pub fn observe(&mut self, frame: u64, t: f64, phase: &Phase) -> Option<&Event> {
        self.last_frame = (frame, t);
        if *phase == self.last {
            return None;
        }
        let e = Event {
            frame,
            t,
            from: self.last.name().to_string(),
            to: phase.name().to_string(),
            reason: reason_of(phase),
        };
        self.last = phase.clone();
        self.push(e)
    }

    /// The run ended for `reason` (the operator was lost, a signal, the
    /// stage link stayed down too long): the state goes to `stopped`.
    pub fn end(&mut self, reason: &str) -> Option<&Event> {
        let (frame, t) = self.last_frame;
        let e = Event {
            frame,
            t,
            from: self.last.name().to_string(),
            to: "stopped".into(),
            reason: Some(reason.to_string()),
        };
        self.push(e)
    }

    fn push(&mut self, e: Event) -> Option<&Event> {
        if self.events.len() >= MAX_EVENTS {
            self.overflow += 1;
            return None;
        }
        self.events.push(e);
        self.events.last()
    }

    /// The current state's reason, if it has one.
    pub fn reason(&self) -> Option<String> {
        reason_of(&self.last)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn changes_are_kept_with_their_reasons() {
        let mut log = EventLog::default();
        assert!(log.observe(0, 0.0, &Phase::Detecting).is_none());
        assert!(log.observe(1, 0.05, &Phase::TargetSelected).is_some());
        let near = crate::frame::Point { x: 1.0, y: 2.0 };
        log.observe(2, 0.10, &Phase::Safe(SafeCause::TargetLost { near }));
        // Same state, new reason: a new event.
        let down = || SafeCause::StageLinkDown {
            why: Some("refused".into()),
        };
        log.observe(3, 0.15, &Phase::Safe(down()));
        log.observe(4, 0.20, &Phase::Safe(down()));
        log.end("operator lost");
        let e = &log.events;
        assert_eq!(e.len(), 4);
        assert_eq!(
            (e[0].from.as_str(), e[0].to.as_str()),
            ("detecting", "target_selected")
        );
        assert_eq!(e[1].reason.as_deref(), Some("target lost near (1.0, 2.0)"));
        assert_eq!(e[2].frame, 3);
        assert_eq!(e[3].to, "stopped");
        assert_eq!(e[3].frame, 4);
        assert_eq!(
            e[1].line(),
            "frame 2 t 0.100 s: target_selected → safe (target lost near (1.0, 2.0))"
        );
    }

    #[test]
    fn the_log_is_bounded() {
        let mut log = EventLog::default();
        for k in 0..(MAX_EVENTS as u64 + 10) {
            let p = if k % 2 == 0 {
                Phase::Aligning
            } else {
                Phase::Holding
            };
            log.observe(k, k as f64, &p);
        }
        assert_eq!(log.events.len(), MAX_EVENTS);
        assert_eq!(log.overflow, 10);
    }
}
