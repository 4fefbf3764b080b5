//! The stage link's wire protocol: JSON lines over TCP.
//!
//! One request per line from the client, one reply per line from the
//! server, in order, on one connection (no pipelining is needed: the client
//! waits for each reply, with a timeout, and drops the connection when one
//! does not come, so a late reply can never be taken for the next one).
//! Lines end with `\n` and are at most [`MAX_LINE`] bytes; positions are
//! 0-based camera pixels of the science fiber, velocities pixels per second,
//! times seconds.
//!
//! Requests (`op` names the request):
//!
//! | request | example line | reply |
//! |---|---|---|
//! | hello | `{"op":"hello","client":"smfcouple"}` | `hello` |
//! | velocity | `{"op":"velocity","vx":12.5,"vy":-3.0}` | `velocity` (as applied: clipped to the speed limit, outward components at a travel limit removed) |
//! | move | `{"op":"move","x":120.0,"y":131.5}` | `moving` (or `error` `out_of_travel`) |
//! | stop | `{"op":"stop"}` | `stopped` |
//! | position | `{"op":"position","t":1.25}` (`t` optional) | `position` |
//! | status | `{"op":"status"}` | `status` |
//! | heartbeat | `{"op":"heartbeat"}` | `heartbeat` |
//!
//! `t` in `position` is the camera's frame time. A server on the client
//! clock (`--clock client`) advances its stage model to that time before
//! answering, so a simulated run is reproducible whatever the wall-clock
//! speed; a server on the wall clock (the default) ignores it.
//!
//! Replies (`reply` names the reply):
//!
//! - `{"reply":"hello","server":"smfcouple-stage","protocol":2,"travel_min":0.0,"travel_max":255.0,"max_speed":200.0,"x":110.0,"y":140.0}`
//! - `{"reply":"velocity","vx":12.5,"vy":-3.0}`
//! - `{"reply":"moving","x":120.0,"y":131.5}`
//! - `{"reply":"stopped","x":110.2,"y":139.9}`
//! - `{"reply":"position","x":110.6,"y":139.8,"vx":12.5,"vy":-3.0,"t":1.25}`
//! - `{"reply":"status","x":110.6,"y":139.8,"vx":12.5,"vy":-3.0,"t":1.25,"watchdog_s":0.25,"watchdog_tripped":false,"clients":2}`
//! - `{"reply":"heartbeat"}`
//! - `{"reply":"error","kind":"malformed","detail":"not JSON: expected value at line 1 column 1"}`
//!
//! Error kinds: `malformed` (not a JSON object with a string `op`, or a
//! line cut short by the end of the connection), `too_long` (a line over
//! the server's line limit; the connection is closed), `unknown_op`,
//! `invalid` (a known request with missing, extra or non-finite fields, or
//! a frame time `t` that is not acceptable on the client clock: not finite,
//! going back, or stepping further than the server's maximum step),
//! `out_of_travel` (a move target outside the travel range), `busy`
//! (another client controls the stage), `not_controller` (a motion request
//! before `hello`), `timeout` (no complete line within the heartbeat
//! timeout; the connection is closed). Other errors leave the connection
//! open; the server goes on with the next line.
//!
//! One client controls the stage at a time: the one whose `hello` was
//! answered with `hello`. While it is connected, a `hello` from anyone else
//! is answered at once with `busy`, and that connection is served read-only
//! (`status`, `heartbeat`, and `position` without advancing the stage).
//! Motion requests (`velocity`, `move`, `stop`, `position` with `t` on the
//! client clock) come only from the controller.
//!
//! Safety on the server side: every connection must send a complete line
//! within the heartbeat timeout (`watchdog_s`) or it is closed; when the
//! controller falls silent that long the watchdog stops the stage (motion
//! is integrated only up to the last line plus `watchdog_s`, however late
//! the server itself notices) and its connection is closed. The stage also
//! stops when its controller disconnects.

use serde::{Deserialize, Serialize};
use tokio::io::{AsyncBufRead, AsyncBufReadExt};

/// Protocol version sent in `hello` (2: one controller, `hello` first).
pub const PROTOCOL: u32 = 2;

/// The longest line either side accepts, bytes (newline excluded).
pub const MAX_LINE: usize = 64 * 1024;

/// A client request.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum Request {
    Hello {
        #[serde(default)]
        client: String,
    },
    Velocity {
        vx: f64,
        vy: f64,
    },
    Move {
        x: f64,
        y: f64,
    },
    Stop {},
    Position {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        t: Option<f64>,
    },
    Status {},
    Heartbeat {},
}

impl Request {
    /// The request's `op` name on the wire.
    pub fn op(&self) -> &'static str {
        match self {
            Request::Hello { .. } => "hello",
            Request::Velocity { .. } => "velocity",
            Request::Move { .. } => "move",
            Request::Stop {} => "stop",
            Request::Position { .. } => "position",
            Request::Status {} => "status",
            Request::Heartbeat {} => "heartbeat",
        }
    }
}

/// The request names, for telling an unknown `op` from a bad known one.
pub const OPS: [&str; 7] = [
    "hello",
    "velocity",
    "move",
    "stop",
    "position",
    "status",
    "heartbeat",
];

/// What went wrong with a request.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorKind {
    Malformed,
    TooLong,
    UnknownOp,
    Invalid,
    OutOfTravel,
    Busy,
    NotController,
    Timeout,
}

/// A server reply.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "reply", rename_all = "snake_case", deny_unknown_fields)]
pub enum Reply {
    Hello {
        server: String,
        protocol: u32,
        travel_min: f64,
        travel_max: f64,
        max_speed: f64,
        x: f64,
        y: f64,
    },
    Velocity {
        vx: f64,
        vy: f64,
    },
    Moving {
        x: f64,
        y: f64,
    },
    Stopped {
        x: f64,
        y: f64,
    },
    Position {
        x: f64,
        y: f64,
        vx: f64,
        vy: f64,
        t: f64,
    },
    Status {
        x: f64,
        y: f64,
        vx: f64,
        vy: f64,
        t: f64,
        watchdog_s: f64,
        watchdog_tripped: bool,
        clients: u64,
    },
    Heartbeat,
    Error {
        kind: ErrorKind,
        detail: String,
    },
}

impl Reply {
    pub fn error(kind: ErrorKind, detail: impl Into<String>) -> Self {
        Reply::Error {
            kind,
            detail: detail.into(),
        }
    }

    /// The reply as one line, newline included.
    pub fn to_line(&self) -> String {
        let mut s = serde_json::to_string(self).unwrap_or_else(|e| {
            format!(r#"{{"reply":"error","kind":"invalid","detail":"unencodable reply: {e}"}}"#)
        });
        s.push('\n');
        s
    }
}

impl Request {
    /// The request as one line, newline included.
    pub fn to_line(&self) -> String {
        // Requests hold only numbers and plain strings: encoding cannot fail,
        // but a failure would still give a line the server refuses politely.
        let mut s = serde_json::to_string(self).unwrap_or_else(|_| "{}".to_string());
        s.push('\n');
        s
    }

    /// Parse one line, telling malformed, unknown and invalid requests
    /// apart (the reply to each names what was expected).
    pub fn parse(line: &[u8]) -> Result<Request, Reply> {
        let text = std::str::from_utf8(line)
            .map_err(|e| Reply::error(ErrorKind::Malformed, format!("not UTF-8: {e}")))?;
        let value: serde_json::Value = serde_json::from_str(text)
            .map_err(|e| Reply::error(ErrorKind::Malformed, format!("not JSON: {e}")))?;
        let Some(op) = value.get("op").and_then(|v| v.as_str()) else {
            return Err(Reply::error(
                ErrorKind::Malformed,
                "expected a JSON object with a string field \"op\"",
            ));
        };
        if !OPS.contains(&op) {
            return Err(Reply::error(
                ErrorKind::UnknownOp,
                format!("unknown op '{op}': expected one of {}", OPS.join(", ")),
            ));
        }
        let op = op.to_string();
        let req: Request = serde_json::from_value(value)
            .map_err(|e| Reply::error(ErrorKind::Invalid, format!("op '{op}': {e}")))?;
        req.check_finite()?;
        Ok(req)
    }

    fn check_finite(&self) -> Result<(), Reply> {
        let nums: Vec<(&str, f64)> = match self {
            Request::Velocity { vx, vy } => vec![("vx", *vx), ("vy", *vy)],
            Request::Move { x, y } => vec![("x", *x), ("y", *y)],
            Request::Position { t: Some(t) } => vec![("t", *t)],
            _ => Vec::new(),
        };
        match nums.iter().find(|(_, v)| !v.is_finite()) {
            Some((name, v)) => Err(Reply::error(
                ErrorKind::Invalid,
                format!("field '{name}' is {v}: expected a finite number"),
            )),
            None => Ok(()),
        }
    }
}

/// How reading one line ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LineRead {
    /// A whole line is in the buffer (newline removed).
    Line,
    /// The line is longer than the limit: reading stopped there, the rest
    /// of it is left unread (the caller closes the connection).
    TooLong,
    /// The connection ended before any byte of a new line.
    Eof,
    /// The connection ended in the middle of a line (kept in the buffer).
    Truncated,
}

/// Read one line into `buf` (cleared first), never holding more than `max`
/// bytes: reading stops as soon as a line outgrows the limit, so a hostile
/// peer cannot make either side allocate without bound.
pub async fn read_line_bounded<R: AsyncBufRead + Unpin>(
    r: &mut R,
    buf: &mut Vec<u8>,
    max: usize,
) -> std::io::Result<LineRead> {
    buf.clear();
    loop {
        let avail = r.fill_buf().await?;
        if avail.is_empty() {
            return Ok(if buf.is_empty() {
                LineRead::Eof
            } else {
                LineRead::Truncated
            });
        }
        let (chunk, done) = match avail.iter().position(|&b| b == b'\n') {
            Some(i) => (i, true),
            None => (avail.len(), false),
        };
        // A trailing '\r' does not count towards the limit.
        let cr = usize::from(done && chunk > 0 && avail[chunk - 1] == b'\r');
        if buf.len() + chunk - cr > max {
            buf.clear();
            return Ok(LineRead::TooLong);
        }
        buf.extend_from_slice(&avail[..chunk]);
        r.consume(if done { chunk + 1 } else { chunk });
        if done {
            if buf.last() == Some(&b'\r') {
                buf.pop();
            }
            return Ok(LineRead::Line);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_round_trip_and_errors_are_told_apart() {
        let reqs = [
            Request::Hello { client: "x".into() },
            Request::Velocity { vx: 1.5, vy: -2.0 },
            Request::Move { x: 3.0, y: 4.0 },
            Request::Stop {},
            Request::Position { t: Some(0.25) },
            Request::Position { t: None },
            Request::Status {},
            Request::Heartbeat {},
        ];
        for r in reqs {
            let line = r.to_line();
            assert!(line.ends_with('\n'));
            assert_eq!(Request::parse(line.trim_end().as_bytes()), Ok(r));
        }
        let kind = |s: &str| match Request::parse(s.as_bytes()) {
            Err(Reply::Error { kind, .. }) => Some(kind),
            _ => None,
        };
        assert_eq!(kind("garbage"), Some(ErrorKind::Malformed));
        assert_eq!(
            kind(r#"{"op":"velocity","vx":1"#),
            Some(ErrorKind::Malformed)
        );
        assert_eq!(kind(r#"[1,2]"#), Some(ErrorKind::Malformed));
        assert_eq!(kind(r#"{"op":"fly"}"#), Some(ErrorKind::UnknownOp));
        assert_eq!(
            kind(r#"{"op":"velocity","vx":1}"#),
            Some(ErrorKind::Invalid)
        );
        assert_eq!(
            kind(r#"{"op":"stop","speed":3}"#),
            Some(ErrorKind::Invalid),
            "extra fields are refused"
        );
        // JSON has no infinities: an out-of-range number is not JSON at all.
        assert_eq!(
            kind(r#"{"op":"move","x":1e999,"y":0}"#),
            Some(ErrorKind::Malformed)
        );
        assert_eq!(
            kind(r#"{"op":"move","x":"1","y":0}"#),
            Some(ErrorKind::Invalid)
        );
        assert_eq!(
            Request::parse(br#"{"op":"stop"}"#),
            Ok(Request::Stop {}),
            "the documented example parses"
        );
    }

    #[test]
    fn replies_match_the_documented_lines() {
        let r = Reply::Position {
            x: 110.6,
            y: 139.8,
            vx: 12.5,
            vy: -3.0,
            t: 1.25,
        };
        assert_eq!(
            r.to_line(),
            "{\"reply\":\"position\",\"x\":110.6,\"y\":139.8,\"vx\":12.5,\"vy\":-3.0,\"t\":1.25}\n"
        );
        assert_eq!(Reply::Heartbeat.to_line(), "{\"reply\":\"heartbeat\"}\n");
        let back: Reply = serde_json::from_str(r.to_line().trim_end()).unwrap();
        assert_eq!(back, r);
    }

    #[tokio::test]
    async fn bounded_lines_stop_at_the_limit() {
        let read_all = |data: Vec<u8>| async move {
            let mut r = tokio::io::BufReader::with_capacity(16, &data[..]);
            let mut buf = Vec::new();
            let mut got = Vec::new();
            loop {
                let k = read_line_bounded(&mut r, &mut buf, 50).await.unwrap();
                got.push((k, String::from_utf8_lossy(&buf).to_string()));
                if k != LineRead::Line {
                    break;
                }
            }
            got
        };
        let mut data = b"short\nnext\r\n".to_vec();
        data.extend(std::iter::repeat_n(b'a', 50));
        data.extend_from_slice(b"\r\ntail");
        assert_eq!(
            read_all(data).await,
            vec![
                (LineRead::Line, "short".into()),
                (LineRead::Line, "next".into()),
                (LineRead::Line, "a".repeat(50)),
                (LineRead::Truncated, "tail".into()),
            ]
        );
        // 51 bytes: refused without reading on to the newline.
        let mut data = std::iter::repeat_n(b'a', 51).collect::<Vec<u8>>();
        data.extend_from_slice(b"\nnext\n");
        assert_eq!(
            read_all(data).await,
            vec![(LineRead::TooLong, String::new())]
        );
        assert_eq!(
            read_all(Vec::new()).await,
            vec![(LineRead::Eof, String::new())]
        );
    }
}
