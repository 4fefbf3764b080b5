//! A client of an INDI server: one TCP connection, a reader thread that
//! keeps every property the server defines (and the newest BLOBs), and
//! requests written from any thread.
//!
//! The shell's camera source and stages sit on it; waiting is done with a
//! deadline on a condition variable, never by sleeping a guessed time. A
//! device whose driver dies is seen as its properties being deleted (or
//! never defined): callers say so as a lost link.

use super::xml::{BlobMode, IndiError, Kind, Member, Message, Reader, Value, Vector};
use std::collections::{BTreeSet, HashMap, VecDeque};
use std::io::Write;
use std::net::{Shutdown, TcpStream, ToSocketAddrs};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The port indiserver listens on unless told otherwise.
pub const DEFAULT_PORT: u16 = 7624;

/// BLOBs kept for a reader that has not taken them, newest last.
const MAX_QUEUED_BLOBS: usize = 4;

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("INDI address '{0}': expected indi://HOST[:PORT]/DEVICE (spaces in the device as %20)")]
    BadAddress(String),
    #[error("INDI server {server}: cannot connect: {reason}")]
    Connect { server: String, reason: String },
    #[error("INDI server {server}: connection lost: {reason}")]
    Lost { server: String, reason: String },
    #[error("INDI {device}: {what} within {secs} s{hint}")]
    Timeout {
        device: String,
        what: String,
        secs: f64,
        hint: String,
    },
    #[error("INDI {device}.{property}: {what}")]
    Device {
        device: String,
        property: String,
        what: String,
    },
    #[error(transparent)]
    Protocol(#[from] IndiError),
}

/// `indi://HOST[:PORT]/DEVICE`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Address {
    pub host: String,
    pub port: u16,
    pub device: String,
}

impl Address {
    pub fn parse(s: &str) -> Result<Address, ClientError> {
        let bad = || ClientError::BadAddress(s.to_string());
        let rest = s.strip_prefix("indi://").ok_or_else(bad)?;
        let (server, device) = rest.split_once('/').ok_or_else(bad)?;
        let (host, port) = match server.rsplit_once(':') {
            Some((h, p)) => (h, p.parse::<u16>().map_err(|_| bad())?),
            None => (server, DEFAULT_PORT),
        };
        let device = percent_decode(device).ok_or_else(bad)?;
        if host.is_empty() || device.trim().is_empty() || port == 0 {
            return Err(bad());
        }
        Ok(Address {
            host: host.to_string(),
            port,
            device,
        })
    }

    pub fn server(&self) -> String {
        format!("{}:{}", self.host, self.port)
    }
}

impl std::fmt::Display for Address {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "indi://{}/{}", self.server(), self.device)
    }
}

/// `%20` and the like as the bytes they stand for.
fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = s.get(i + 1..i + 3)?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

/// A BLOB as received.
#[derive(Clone, Debug)]
pub struct Blob {
    pub device: String,
    pub property: String,
    pub member: String,
    pub format: String,
    pub data: Vec<u8>,
    /// When the reader had all of it.
    pub at: Instant,
    /// The device's time stamp on it (UTC, as INDI writes it).
    pub timestamp: Option<String>,
}

/// What the reader thread keeps.
#[derive(Default)]
pub struct State {
    props: HashMap<(String, String), Vector>,
    devices: BTreeSet<String>,
    blobs: VecDeque<Blob>,
    /// The devices' messages, newest last (at most 100).
    pub messages: VecDeque<String>,
    /// Elements on the bus that did not parse (any client's or device's:
    /// indiserver echoes each client's `new*Vector` to the others), skipped
    /// with the connection kept; the newest reasons are in `messages`.
    pub skipped: u64,
    closed: Option<String>,
}

impl State {
    pub fn property(&self, device: &str, name: &str) -> Option<&Vector> {
        self.props.get(&(device.to_string(), name.to_string()))
    }

    fn apply(&mut self, m: Message) {
        match m {
            Message::Def(v) => {
                self.devices.insert(v.device.clone());
                self.props.insert((v.device.clone(), v.name.clone()), v);
            }
            Message::Set(v) => {
                if v.kind == Kind::Blob {
                    for mem in &v.members {
                        if let Value::Blob { format, data } = &mem.value {
                            if self.blobs.len() >= MAX_QUEUED_BLOBS {
                                self.blobs.pop_front();
                            }
                            self.blobs.push_back(Blob {
                                device: v.device.clone(),
                                property: v.name.clone(),
                                member: mem.name.clone(),
                                format: format.clone(),
                                data: data.clone(),
                                at: Instant::now(),
                                timestamp: v.timestamp.clone(),
                            });
                        }
                    }
                    if let Some(p) = self.props.get_mut(&(v.device.clone(), v.name.clone())) {
                        p.state = v.state;
                    }
                } else if let Some(p) = self.props.get_mut(&(v.device.clone(), v.name.clone())) {
                    p.apply(&v);
                }
                if let Some(msg) = v.message {
                    self.message(format!("{}: {msg}", v.device));
                }
            }
            Message::Del { device, name, .. } => match name {
                Some(n) => {
                    self.props.remove(&(device, n));
                }
                None => {
                    self.props.retain(|(d, _), _| *d != device);
                    self.devices.remove(&device);
                }
            },
            Message::Message { device, message } => {
                self.message(match device {
                    Some(d) => format!("{d}: {message}"),
                    None => message,
                });
            }
            Message::GetProperties { .. } | Message::New(_) | Message::EnableBlob { .. } => {}
        }
    }

    fn message(&mut self, m: String) {
        if self.messages.len() >= 100 {
            self.messages.pop_front();
        }
        self.messages.push_back(m);
    }
}

type Shared = Arc<(Mutex<State>, Condvar)>;

fn guard(s: &Shared) -> MutexGuard<'_, State> {
    s.0.lock().unwrap_or_else(|e| e.into_inner())
}

/// One connection to an INDI server.
pub struct Client {
    server: String,
    stream: Mutex<TcpStream>,
    shared: Shared,
    reader: Option<JoinHandle<()>>,
}

/// The socket's reading half, acknowledging at once what it receives.
/// indiserver writes a frame's BLOB in several pieces without `TCP_NODELAY`:
/// with the kernel's delayed acknowledgement (40 ms on Linux) its last piece
/// waits for the acknowledgement of the one before, and each frame arrives
/// 40 ms late. Linux forgets `TCP_QUICKACK` after a while, so it is set
/// again before each read.
struct QuickAck(TcpStream);

impl std::io::Read for QuickAck {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        #[cfg(target_os = "linux")]
        {
            use std::os::fd::AsRawFd;
            let on: libc::c_int = 1;
            // SAFETY: a valid socket descriptor and an int option of the
            // size given; a failure only leaves the default behaviour.
            unsafe {
                libc::setsockopt(
                    self.0.as_raw_fd(),
                    libc::IPPROTO_TCP,
                    libc::TCP_QUICKACK,
                    (&on as *const libc::c_int).cast(),
                    std::mem::size_of::<libc::c_int>() as libc::socklen_t,
                );
            }
        }
        self.0.read(buf)
    }
}

impl Client {
    /// Connect within `timeout` and start reading. Nothing is asked for
    /// yet: see [`Client::watch`].
    pub fn connect(host: &str, port: u16, timeout: Duration) -> Result<Client, ClientError> {
        let server = format!("{host}:{port}");
        let err = |reason: String| ClientError::Connect {
            server: server.clone(),
            reason,
        };
        let addrs: Vec<_> = (host, port)
            .to_socket_addrs()
            .map_err(|e| err(e.to_string()))?
            .collect();
        let mut last = String::from("no address");
        let mut stream = None;
        for a in addrs {
            match TcpStream::connect_timeout(&a, timeout) {
                Ok(s) => {
                    stream = Some(s);
                    break;
                }
                Err(e) => last = e.to_string(),
            }
        }
        let stream = stream.ok_or_else(|| err(last))?;
        let _ = stream.set_nodelay(true);
        // A server that stops reading cannot hold a writer for long.
        stream
            .set_write_timeout(Some(Duration::from_secs(2)))
            .map_err(|e| err(e.to_string()))?;
        let read_half = stream.try_clone().map_err(|e| err(e.to_string()))?;
        let shared: Shared = Arc::default();
        let sh = shared.clone();
        let reader = std::thread::Builder::new()
            .name("indi-reader".into())
            .spawn(move || {
                let mut r = Reader::new(QuickAck(read_half));
                let why = loop {
                    match r.next_message() {
                        Ok(Some(m)) => {
                            guard(&sh).apply(m);
                            sh.1.notify_all();
                        }
                        Ok(None) => break "the server closed the connection".to_string(),
                        // One bad element (an unparsable number another
                        // client sent, a BLOB that does not decode): the
                        // stream is still in step; say so and read on.
                        Err(e) if e.is_element() => {
                            let mut st = guard(&sh);
                            st.skipped += 1;
                            st.message(format!("skipped: {e}"));
                        }
                        Err(e) => break e.to_string(),
                    }
                };
                guard(&sh).closed = Some(why);
                sh.1.notify_all();
            })
            .map_err(|e| err(e.to_string()))?;
        Ok(Client {
            server,
            stream: Mutex::new(stream),
            shared,
            reader: Some(reader),
        })
    }

    pub fn server(&self) -> &str {
        &self.server
    }

    /// Why the connection ended, once it has.
    pub fn closed(&self) -> Option<String> {
        guard(&self.shared).closed.clone()
    }

    /// How many elements on the bus did not parse and were skipped (the
    /// connection kept).
    pub fn skipped(&self) -> u64 {
        guard(&self.shared).skipped
    }

    fn lost(&self, reason: String) -> ClientError {
        ClientError::Lost {
            server: self.server.clone(),
            reason,
        }
    }

    pub fn send(&self, m: &Message) -> Result<(), ClientError> {
        if let Some(why) = self.closed() {
            return Err(self.lost(why));
        }
        let text = m.to_xml();
        let mut s = self.stream.lock().unwrap_or_else(|e| e.into_inner());
        s.write_all(text.as_bytes())
            .and_then(|_| s.flush())
            .map_err(|e| self.lost(e.to_string()))
    }

    /// Ask for `device`'s properties (and its BLOBs, with `blobs`).
    pub fn watch(&self, device: &str, blobs: bool) -> Result<(), ClientError> {
        self.send(&Message::GetProperties {
            version: super::xml::PROTOCOL_VERSION.into(),
            device: Some(device.into()),
            name: None,
        })?;
        if blobs {
            self.send(&Message::EnableBlob {
                device: device.into(),
                name: None,
                mode: BlobMode::Also,
            })?;
        }
        Ok(())
    }

    /// A copy of a property as last heard of.
    pub fn property(&self, device: &str, name: &str) -> Option<Vector> {
        guard(&self.shared).property(device, name).cloned()
    }

    /// The devices the server has defined properties for.
    pub fn devices(&self) -> Vec<String> {
        guard(&self.shared).devices.iter().cloned().collect()
    }

    /// Wait up to `timeout` for `f` to find something in the state; `Ok(None)`
    /// when the time ran out, an error when the connection ended.
    pub fn wait<T>(
        &self,
        timeout: Duration,
        mut f: impl FnMut(&mut State) -> Option<T>,
    ) -> Result<Option<T>, ClientError> {
        let deadline = Instant::now() + timeout;
        let mut g = guard(&self.shared);
        loop {
            if let Some(t) = f(&mut g) {
                return Ok(Some(t));
            }
            if let Some(why) = g.closed.clone() {
                return Err(self.lost(why));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            g = self
                .shared
                .1
                .wait_timeout(g, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// Wait for `device` to define `name`; the error lists the devices the
    /// server does have, so that a misspelt name is plain.
    pub fn wait_property(
        &self,
        device: &str,
        name: &str,
        timeout: Duration,
    ) -> Result<Vector, ClientError> {
        match self.wait(timeout, |s| s.property(device, name).cloned())? {
            Some(v) => Ok(v),
            None => {
                let known = self.devices();
                Err(ClientError::Timeout {
                    device: device.into(),
                    what: format!("no property {name}"),
                    secs: timeout.as_secs_f64(),
                    hint: if known.iter().any(|d| d == device) {
                        String::new()
                    } else if known.is_empty() {
                        " (the server has no device)".into()
                    } else {
                        format!(" (the server has: {})", known.join(", "))
                    },
                })
            }
        }
    }

    /// Take the oldest queued BLOB of `device`.
    pub fn take_blob(&self, device: &str, timeout: Duration) -> Result<Option<Blob>, ClientError> {
        self.wait(timeout, |s| {
            let i = s.blobs.iter().position(|b| b.device == device)?;
            s.blobs.remove(i)
        })
    }

    /// Drop the BLOBs queued for `device`.
    pub fn clear_blobs(&self, device: &str) {
        guard(&self.shared).blobs.retain(|b| b.device != device);
    }

    fn new_vector(
        &self,
        kind: Kind,
        device: &str,
        name: &str,
        members: Vec<Member>,
    ) -> Result<(), ClientError> {
        self.send(&Message::New(Vector::new(kind, device, name, members)))
    }

    pub fn set_numbers(
        &self,
        device: &str,
        name: &str,
        values: &[(&str, f64)],
    ) -> Result<(), ClientError> {
        let members = values
            .iter()
            .map(|(n, v)| Member::new(n, Value::number(*v)))
            .collect();
        self.new_vector(Kind::Number, device, name, members)
    }

    pub fn set_switches(
        &self,
        device: &str,
        name: &str,
        values: &[(&str, bool)],
    ) -> Result<(), ClientError> {
        let members = values
            .iter()
            .map(|(n, on)| Member::new(n, Value::Switch(*on)))
            .collect();
        self.new_vector(Kind::Switch, device, name, members)
    }

    /// Connect `device` (its standard CONNECTION switch) unless it is, and
    /// wait until it says it is.
    pub fn connect_device(&self, device: &str, timeout: Duration) -> Result<(), ClientError> {
        let conn = self.wait_property(device, "CONNECTION", timeout)?;
        if conn.switch("CONNECT") == Some(true) {
            return Ok(());
        }
        self.set_switches(
            device,
            "CONNECTION",
            &[("CONNECT", true), ("DISCONNECT", false)],
        )?;
        let done = self.wait(timeout, |s| {
            let c = s.property(device, "CONNECTION")?;
            match (c.switch("CONNECT"), c.state) {
                (Some(true), super::xml::PropState::Ok | super::xml::PropState::Idle) => {
                    Some(Ok(()))
                }
                (_, super::xml::PropState::Alert) => Some(Err(c
                    .message
                    .clone()
                    .unwrap_or_else(|| "the device refused to connect".into()))),
                _ => None,
            }
        })?;
        match done {
            Some(Ok(())) => Ok(()),
            Some(Err(what)) => Err(ClientError::Device {
                device: device.into(),
                property: "CONNECTION".into(),
                what,
            }),
            None => Err(ClientError::Timeout {
                device: device.into(),
                what: "not connected".into(),
                secs: timeout.as_secs_f64(),
                hint: String::new(),
            }),
        }
    }
}

impl Drop for Client {
    fn drop(&mut self) {
        let s = self.stream.lock().unwrap_or_else(|e| e.into_inner());
        let _ = s.shutdown(Shutdown::Both);
        drop(s);
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
    }
}
