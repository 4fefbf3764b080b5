//! The INDI protocol's messages (INDI white paper, protocol version 1.7):
//! a stream of top-level XML elements, one per message, with no root.
//!
//! `Reader` turns a byte stream into [`Message`]s and `Message::to_xml`
//! writes one back. Both sides of the bus use them: the client (the camera
//! source and the stages) and the simulator's driver (`smfcouple-indi`).
//! A stream is input from the network: every element is bounded in size
//! (a BLOB included), a malformed one ends the stream with an error that
//! says what was wrong, and nothing here panics on what a peer sends.

use base64::Engine;
use quick_xml::events::{BytesStart, Event};
use std::collections::HashMap;
use std::io::{BufReader, Read};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The protocol version this side speaks.
pub const PROTOCOL_VERSION: &str = "1.7";

/// Largest element a reader takes, bytes (a 2048×2048 f32 frame in base64
/// is 22 MB): a peer cannot make the reader buffer without bound.
pub const MAX_ELEMENT_BYTES: usize = 64 << 20;

#[derive(Debug, thiserror::Error)]
pub enum IndiError {
    #[error("INDI stream: {0}")]
    Io(#[from] std::io::Error),
    #[error("INDI stream: malformed XML: {0}")]
    Xml(String),
    #[error("INDI stream: element <{element}> is over {limit} bytes")]
    TooLarge { element: String, limit: usize },
    #[error("INDI stream: elements nested more than {limit} deep in <{element}>")]
    TooDeep { element: String, limit: usize },
    #[error("INDI <{element}>: attribute '{attr}' {expected}")]
    Attribute {
        element: String,
        attr: &'static str,
        expected: &'static str,
    },
    #[error("INDI {device}.{property}.{member}: '{value}' is not a number")]
    Number {
        device: String,
        property: String,
        member: String,
        value: String,
    },
    #[error("INDI BLOB {device}.{property}.{member}: {what}")]
    Blob {
        device: String,
        property: String,
        member: String,
        what: String,
    },
}

impl IndiError {
    /// Whether the stream is still in step after this error: one complete
    /// element was bad (a value that does not parse, a missing or invalid
    /// attribute, a BLOB that does not decode), and the next element can
    /// be read. A peer answers such an element, it does not hang up.
    pub fn is_element(&self) -> bool {
        matches!(
            self,
            IndiError::Number { .. } | IndiError::Attribute { .. } | IndiError::Blob { .. }
        )
    }
}

/// The deepest nesting of elements read (INDI's messages nest two deep:
/// a vector and its members).
pub const MAX_DEPTH: usize = 16;

/// The kinds of property vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kind {
    Text,
    Number,
    Switch,
    Light,
    Blob,
}

impl Kind {
    /// The name in element names: `def{Number}Vector`, `one{Number}`.
    pub fn tag(self) -> &'static str {
        match self {
            Kind::Text => "Text",
            Kind::Number => "Number",
            Kind::Switch => "Switch",
            Kind::Light => "Light",
            Kind::Blob => "BLOB",
        }
    }
    fn from_tag(s: &str) -> Option<Kind> {
        Some(match s {
            "Text" => Kind::Text,
            "Number" => Kind::Number,
            "Switch" => Kind::Switch,
            "Light" => Kind::Light,
            "BLOB" => Kind::Blob,
            _ => return None,
        })
    }
}

/// A property's (or a light's) state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PropState {
    #[default]
    Idle,
    Ok,
    Busy,
    Alert,
}

impl PropState {
    pub fn as_str(self) -> &'static str {
        match self {
            PropState::Idle => "Idle",
            PropState::Ok => "Ok",
            PropState::Busy => "Busy",
            PropState::Alert => "Alert",
        }
    }
    fn parse(s: &str) -> Option<PropState> {
        Some(match s {
            "Idle" => PropState::Idle,
            "Ok" => PropState::Ok,
            "Busy" => PropState::Busy,
            "Alert" => PropState::Alert,
            _ => return None,
        })
    }
}

/// What a client may do with a property.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Perm {
    Ro,
    Wo,
    #[default]
    Rw,
}

impl Perm {
    pub fn as_str(self) -> &'static str {
        match self {
            Perm::Ro => "ro",
            Perm::Wo => "wo",
            Perm::Rw => "rw",
        }
    }
}

/// How the switches of a vector go together.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Rule {
    #[default]
    OneOfMany,
    AtMostOne,
    AnyOfMany,
}

impl Rule {
    pub fn as_str(self) -> &'static str {
        match self {
            Rule::OneOfMany => "OneOfMany",
            Rule::AtMostOne => "AtMostOne",
            Rule::AnyOfMany => "AnyOfMany",
        }
    }
}

/// Whether a client receives BLOBs on a connection.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlobMode {
    Never,
    Also,
    Only,
}

/// One member's value.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    Text(String),
    /// A number with, in a definition, its range, step and printf format.
    Number {
        value: f64,
        min: f64,
        max: f64,
        step: f64,
        format: String,
    },
    Switch(bool),
    Light(PropState),
    /// A BLOB's bytes (decoded from base64) and format, e.g. ".fits".
    Blob {
        format: String,
        data: Vec<u8>,
    },
}

impl Value {
    /// A number as set or commanded (no range).
    pub fn number(v: f64) -> Value {
        Value::Number {
            value: v,
            min: 0.0,
            max: 0.0,
            step: 0.0,
            format: "%g".into(),
        }
    }
    pub fn as_number(&self) -> Option<f64> {
        match self {
            Value::Number { value, .. } => Some(*value),
            _ => None,
        }
    }
    pub fn as_switch(&self) -> Option<bool> {
        match self {
            Value::Switch(on) => Some(*on),
            _ => None,
        }
    }
    pub fn as_text(&self) -> Option<&str> {
        match self {
            Value::Text(s) => Some(s),
            _ => None,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Member {
    pub name: String,
    pub label: Option<String>,
    pub value: Value,
}

impl Member {
    pub fn new(name: &str, value: Value) -> Member {
        Member {
            name: name.into(),
            label: None,
            value,
        }
    }
    pub fn labelled(name: &str, label: &str, value: Value) -> Member {
        Member {
            name: name.into(),
            label: Some(label.into()),
            value,
        }
    }
}

/// A property vector, as defined, set or commanded.
#[derive(Clone, Debug, PartialEq)]
pub struct Vector {
    pub kind: Kind,
    pub device: String,
    pub name: String,
    pub label: Option<String>,
    pub group: Option<String>,
    pub state: PropState,
    pub perm: Perm,
    pub rule: Rule,
    /// Worst-case time to apply a new value, seconds.
    pub timeout: f64,
    pub timestamp: Option<String>,
    pub message: Option<String>,
    pub members: Vec<Member>,
}

impl Vector {
    pub fn new(kind: Kind, device: &str, name: &str, members: Vec<Member>) -> Vector {
        Vector {
            kind,
            device: device.into(),
            name: name.into(),
            label: None,
            group: None,
            state: PropState::Idle,
            perm: Perm::Rw,
            rule: Rule::OneOfMany,
            timeout: 0.0,
            timestamp: None,
            message: None,
            members,
        }
    }
    pub fn member(&self, name: &str) -> Option<&Member> {
        self.members.iter().find(|m| m.name == name)
    }
    pub fn number(&self, name: &str) -> Option<f64> {
        self.member(name).and_then(|m| m.value.as_number())
    }
    pub fn switch(&self, name: &str) -> Option<bool> {
        self.member(name).and_then(|m| m.value.as_switch())
    }
    /// Take the values of `update`'s members (a `set` or `new` message),
    /// keeping the definition's ranges and labels, and its state and
    /// message.
    pub fn apply(&mut self, update: &Vector) {
        self.state = update.state;
        if update.message.is_some() {
            self.message.clone_from(&update.message);
        }
        if update.timestamp.is_some() {
            self.timestamp.clone_from(&update.timestamp);
        }
        for u in &update.members {
            if let Some(m) = self.members.iter_mut().find(|m| m.name == u.name) {
                match (&mut m.value, &u.value) {
                    (Value::Number { value, .. }, Value::Number { value: v, .. }) => *value = *v,
                    (slot, v) => *slot = v.clone(),
                }
            }
        }
    }
}

/// One INDI message.
#[derive(Clone, Debug, PartialEq)]
pub enum Message {
    /// `<getProperties>`: ask for the definitions (of a device, of one
    /// property).
    GetProperties {
        version: String,
        device: Option<String>,
        name: Option<String>,
    },
    /// `<def*Vector>`: a property exists, with these members.
    Def(Vector),
    /// `<set*Vector>`: a device's new values.
    Set(Vector),
    /// `<new*Vector>`: a client asks for new values.
    New(Vector),
    /// `<delProperty>`: a property (or, without a name, a device) is gone.
    Del {
        device: String,
        name: Option<String>,
        message: Option<String>,
    },
    /// `<message>`: a line for the operator.
    Message {
        device: Option<String>,
        message: String,
    },
    /// `<enableBLOB>`: whether this connection receives BLOBs.
    EnableBlob {
        device: String,
        name: Option<String>,
        mode: BlobMode,
    },
}

/// `<`, `&`, `>` and quotes as entities.
fn esc(s: &str) -> std::borrow::Cow<'_, str> {
    quick_xml::escape::escape(s)
}

fn attr(out: &mut String, name: &str, value: &str) {
    out.push(' ');
    out.push_str(name);
    out.push_str("=\"");
    out.push_str(&esc(value));
    out.push('"');
}

/// A number as text: the shortest form that reads back to the same f64
/// (INDI peers read numbers with `atof`/`strtod`).
fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        // No peer reads "inf"; the nearest finite value keeps the message
        // well formed.
        format!("{}", if v > 0.0 { f64::MAX } else { f64::MIN })
    }
}

impl Message {
    /// The message as one XML element, newline-terminated.
    pub fn to_xml(&self) -> String {
        let mut o = String::new();
        match self {
            Message::GetProperties {
                version,
                device,
                name,
            } => {
                o.push_str("<getProperties");
                attr(&mut o, "version", version);
                if let Some(d) = device {
                    attr(&mut o, "device", d);
                }
                if let Some(n) = name {
                    attr(&mut o, "name", n);
                }
                o.push_str("/>");
            }
            Message::Def(v) => vector(&mut o, "def", v),
            Message::Set(v) => vector(&mut o, "set", v),
            Message::New(v) => vector(&mut o, "new", v),
            Message::Del {
                device,
                name,
                message,
            } => {
                o.push_str("<delProperty");
                attr(&mut o, "device", device);
                if let Some(n) = name {
                    attr(&mut o, "name", n);
                }
                if let Some(m) = message {
                    attr(&mut o, "message", m);
                }
                o.push_str("/>");
            }
            Message::Message { device, message } => {
                o.push_str("<message");
                if let Some(d) = device {
                    attr(&mut o, "device", d);
                }
                attr(&mut o, "timestamp", &timestamp());
                attr(&mut o, "message", message);
                o.push_str("/>");
            }
            Message::EnableBlob { device, name, mode } => {
                o.push_str("<enableBLOB");
                attr(&mut o, "device", device);
                if let Some(n) = name {
                    attr(&mut o, "name", n);
                }
                o.push('>');
                o.push_str(match mode {
                    BlobMode::Never => "Never",
                    BlobMode::Also => "Also",
                    BlobMode::Only => "Only",
                });
                o.push_str("</enableBLOB>");
            }
        }
        o.push('\n');
        o
    }
}

/// The time now as INDI writes it (UTC, ISO 8601 without a zone).
pub fn timestamp() -> String {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    smfcouple_core::time::indi_timestamp(now.as_secs() as i64, now.subsec_millis())
}

/// An INDI time stamp (`YYYY-MM-DDThh:mm:ss[.fff]`, UTC) as seconds since
/// 1970; `None` for anything else.
pub fn parse_timestamp(s: &str) -> Option<f64> {
    smfcouple_core::time::parse_iso(s)
}

fn vector(o: &mut String, verb: &str, v: &Vector) {
    let tag = format!("{verb}{}Vector", v.kind.tag());
    o.push('<');
    o.push_str(&tag);
    attr(o, "device", &v.device);
    attr(o, "name", &v.name);
    let def = verb == "def";
    if def {
        attr(o, "label", v.label.as_deref().unwrap_or(&v.name));
        attr(o, "group", v.group.as_deref().unwrap_or("Main"));
    }
    if verb != "new" {
        attr(o, "state", v.state.as_str());
    }
    if def && !matches!(v.kind, Kind::Light) {
        attr(o, "perm", v.perm.as_str());
    }
    if def && v.kind == Kind::Switch {
        attr(o, "rule", v.rule.as_str());
    }
    if !matches!(v.kind, Kind::Light) {
        attr(o, "timeout", &num(v.timeout));
    }
    attr(
        o,
        "timestamp",
        &v.timestamp.clone().unwrap_or_else(timestamp),
    );
    if let Some(m) = &v.message {
        attr(o, "message", m);
    }
    o.push_str(">\n");
    for m in &v.members {
        let mtag = if def {
            format!("def{}", v.kind.tag())
        } else {
            format!("one{}", v.kind.tag())
        };
        o.push_str("  <");
        o.push_str(&mtag);
        attr(o, "name", &m.name);
        if def {
            attr(o, "label", m.label.as_deref().unwrap_or(&m.name));
        }
        match &m.value {
            Value::Text(s) => {
                o.push('>');
                o.push_str(&esc(s));
            }
            Value::Number {
                value,
                min,
                max,
                step,
                format,
            } => {
                if def {
                    attr(o, "format", format);
                    attr(o, "min", &num(*min));
                    attr(o, "max", &num(*max));
                    attr(o, "step", &num(*step));
                }
                o.push('>');
                o.push_str(&num(*value));
            }
            Value::Switch(on) => {
                o.push('>');
                o.push_str(if *on { "On" } else { "Off" });
            }
            Value::Light(s) => {
                o.push('>');
                o.push_str(s.as_str());
            }
            Value::Blob { format, data } => {
                if def {
                    o.push('>');
                } else {
                    attr(o, "size", &data.len().to_string());
                    attr(o, "format", format);
                    // No "enclen": indiserver 1.9.9 (Debian's) passes on no
                    // BLOB of more than about 64 kB that carries one.
                    let text = base64::engine::general_purpose::STANDARD.encode(data);
                    o.push('>');
                    o.push_str(&text);
                }
            }
        }
        o.push_str("</");
        o.push_str(&mtag);
        o.push_str(">\n");
    }
    o.push_str("</");
    o.push_str(&tag);
    o.push('>');
}

/// Counts the bytes read since the last top-level element began, so that
/// no element can grow without bound.
struct Counted<R> {
    inner: R,
    count: Arc<AtomicUsize>,
}

impl<R: Read> Read for Counted<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.count.fetch_add(n, Ordering::Relaxed);
        Ok(n)
    }
}

/// Reads INDI messages from a byte stream (a socket, a driver's stdin).
pub struct Reader<R: Read> {
    xml: quick_xml::Reader<BufReader<Counted<R>>>,
    count: Arc<AtomicUsize>,
    buf: Vec<u8>,
    limit: usize,
}

/// An element being read: its name, attributes, text and children.
#[derive(Debug, Default)]
struct Element {
    name: String,
    attrs: HashMap<String, String>,
    text: String,
    children: Vec<Element>,
}

impl Element {
    fn get(&self, a: &str) -> Option<&str> {
        self.attrs.get(a).map(String::as_str)
    }
    fn need(&self, a: &'static str) -> Result<&str, IndiError> {
        self.get(a).ok_or_else(|| IndiError::Attribute {
            element: self.name.clone(),
            attr: a,
            expected: "is missing",
        })
    }
}

fn element(e: &BytesStart<'_>) -> Result<Element, IndiError> {
    let name = e.name().into_inner().to_string();
    let mut attrs = HashMap::new();
    for a in e.attributes() {
        let a = a.map_err(|err| IndiError::Xml(format!("<{name}>: {err}")))?;
        let key = a.key.into_inner().to_string();
        let value = a
            .normalized_value(quick_xml::XmlVersion::Implicit1_0)
            .map_err(|err| IndiError::Xml(format!("<{name} {key}>: {err}")))?
            .into_owned();
        attrs.insert(key, value);
    }
    Ok(Element {
        name,
        attrs,
        ..Element::default()
    })
}

/// The character an entity reference (`amp`, `#60`, `#x3C`) stands for.
fn entity(name: &str) -> Option<char> {
    Some(match name {
        "lt" => '<',
        "gt" => '>',
        "amp" => '&',
        "quot" => '"',
        "apos" => '\'',
        _ => {
            let n = name.strip_prefix('#')?;
            let code = match n.strip_prefix('x') {
                Some(h) => u32::from_str_radix(h, 16).ok()?,
                None => n.parse().ok()?,
            };
            char::from_u32(code)?
        }
    })
}

impl<R: Read> Reader<R> {
    pub fn new(inner: R) -> Self {
        Self::with_limit(inner, MAX_ELEMENT_BYTES)
    }

    pub fn with_limit(inner: R, limit: usize) -> Self {
        let count = Arc::new(AtomicUsize::new(0));
        let counted = Counted {
            inner,
            count: count.clone(),
        };
        let mut xml = quick_xml::Reader::from_reader(BufReader::with_capacity(1 << 16, counted));
        xml.config_mut().trim_text(false);
        Self {
            xml,
            count,
            buf: Vec::new(),
            limit,
        }
    }

    /// The next message; `Ok(None)` at the end of the stream. Elements this
    /// side does not know (e.g. `pingRequest`) are skipped. After an error
    /// for which [`IndiError::is_element`] holds, reading can go on.
    pub fn next_message(&mut self) -> Result<Option<Message>, IndiError> {
        loop {
            match self.next_element()? {
                None => return Ok(None),
                Some(e) => {
                    if let Some(m) = message(e)? {
                        return Ok(Some(m));
                    }
                }
            }
        }
    }

    fn check(&self, name: &str) -> Result<(), IndiError> {
        // What the BufReader holds ahead is counted too: at most its
        // capacity more than the element itself.
        if self.count.load(Ordering::Relaxed) > self.limit + (1 << 16)
            || self.buf.capacity() > self.limit
        {
            return Err(IndiError::TooLarge {
                element: name.to_string(),
                limit: self.limit,
            });
        }
        Ok(())
    }

    fn next_element(&mut self) -> Result<Option<Element>, IndiError> {
        let mut stack: Vec<Element> = Vec::new();
        // Bytes already buffered ahead belong to this element's budget.
        self.count
            .store(self.xml.get_ref().buffer().len(), Ordering::Relaxed);
        loop {
            self.buf.clear();
            let ev = self
                .xml
                .read_event_into(&mut self.buf)
                .map_err(|e| IndiError::Xml(e.to_string()))?;
            match ev {
                Event::Start(s) => {
                    let e = element(&s)?;
                    if stack.len() >= MAX_DEPTH {
                        return Err(IndiError::TooDeep {
                            element: stack.first().map_or(e.name.clone(), |t| t.name.clone()),
                            limit: MAX_DEPTH,
                        });
                    }
                    stack.push(e);
                }
                Event::Empty(s) => {
                    let e = element(&s)?;
                    match stack.last_mut() {
                        Some(parent) => parent.children.push(e),
                        None => return Ok(Some(e)),
                    }
                }
                Event::End(_) => {
                    let Some(done) = stack.pop() else {
                        return Err(IndiError::Xml("a closing tag with no opening one".into()));
                    };
                    match stack.last_mut() {
                        Some(parent) => parent.children.push(done),
                        None => return Ok(Some(done)),
                    }
                }
                Event::Text(t) => {
                    if let Some(top) = stack.last_mut() {
                        top.text.push_str(&t[..]);
                    }
                }
                Event::CData(t) => {
                    if let Some(top) = stack.last_mut() {
                        top.text.push_str(&t[..]);
                    }
                }
                Event::GeneralRef(r) => {
                    if let Some(top) = stack.last_mut() {
                        let name = r[..].to_string();
                        match entity(&name) {
                            Some(c) => top.text.push(c),
                            None => {
                                return Err(IndiError::Xml(format!("unknown entity &{name};")));
                            }
                        }
                    }
                }
                Event::Eof => {
                    if let Some(open) = stack.first() {
                        return Err(IndiError::Xml(format!(
                            "the stream ended inside <{}>",
                            open.name
                        )));
                    }
                    return Ok(None);
                }
                Event::Decl(_) | Event::PI(_) | Event::Comment(_) | Event::DocType(_) => {}
            }
            if let Some(top) = stack.first() {
                self.check(&top.name)?;
            }
        }
    }
}

fn blob_mode(s: &str) -> Option<BlobMode> {
    Some(match s.trim() {
        "Never" => BlobMode::Never,
        "Also" => BlobMode::Also,
        "Only" => BlobMode::Only,
        _ => return None,
    })
}

/// A number as INDI peers write it: decimal, or sexagesimal
/// (`-12:30:15.5`, `12 30`, `12;30`).
pub fn parse_number(s: &str) -> Option<f64> {
    let s = s.trim();
    if let Ok(v) = s.parse::<f64>() {
        return v.is_finite().then_some(v);
    }
    let neg = s.starts_with('-');
    let body = s.trim_start_matches(['-', '+']);
    let mut total = 0.0;
    let mut scale = 1.0;
    let mut parts = 0;
    for p in body.split([':', ' ', ';']).filter(|p| !p.is_empty()) {
        let v: f64 = p.parse().ok()?;
        if !v.is_finite() || v < 0.0 {
            return None;
        }
        total += v / scale;
        scale *= 60.0;
        parts += 1;
        if parts > 3 {
            return None;
        }
    }
    (parts > 0).then_some(if neg { -total } else { total })
}

/// A top-level element as a message; `None` for one this side ignores.
fn message(e: Element) -> Result<Option<Message>, IndiError> {
    let name = e.name.as_str();
    if name == "getProperties" {
        return Ok(Some(Message::GetProperties {
            version: e.get("version").unwrap_or(PROTOCOL_VERSION).to_string(),
            device: e.get("device").map(str::to_string),
            name: e.get("name").map(str::to_string),
        }));
    }
    if name == "delProperty" {
        return Ok(Some(Message::Del {
            device: e.need("device")?.to_string(),
            name: e.get("name").map(str::to_string),
            message: e.get("message").map(str::to_string),
        }));
    }
    if name == "message" {
        return Ok(Some(Message::Message {
            device: e.get("device").map(str::to_string),
            message: e.get("message").unwrap_or_default().to_string(),
        }));
    }
    if name == "enableBLOB" {
        let mode = blob_mode(&e.text).ok_or_else(|| IndiError::Attribute {
            element: e.name.clone(),
            attr: "content",
            expected: "is not Never, Also or Only",
        })?;
        return Ok(Some(Message::EnableBlob {
            device: e.need("device")?.to_string(),
            name: e.get("name").map(str::to_string),
            mode,
        }));
    }
    let (verb, rest) = match name.get(..3) {
        Some(v @ ("def" | "set" | "new")) => (v, &name[3..]),
        _ => return Ok(None),
    };
    let Some(kind) = rest.strip_suffix("Vector").and_then(Kind::from_tag) else {
        return Ok(None);
    };
    let device = e.need("device")?.to_string();
    let pname = e.need("name")?.to_string();
    let bad = |attr: &'static str, expected: &'static str| IndiError::Attribute {
        element: e.name.clone(),
        attr,
        expected,
    };
    let state = match e.get("state") {
        None => PropState::Idle,
        Some(s) => {
            PropState::parse(s).ok_or_else(|| bad("state", "is not Idle, Ok, Busy or Alert"))?
        }
    };
    let perm = match e.get("perm") {
        None | Some("rw") => Perm::Rw,
        Some("ro") => Perm::Ro,
        Some("wo") => Perm::Wo,
        Some(_) => return Err(bad("perm", "is not ro, wo or rw")),
    };
    let rule = match e.get("rule") {
        None | Some("OneOfMany") => Rule::OneOfMany,
        Some("AtMostOne") => Rule::AtMostOne,
        Some("AnyOfMany") => Rule::AnyOfMany,
        Some(_) => return Err(bad("rule", "is not OneOfMany, AtMostOne or AnyOfMany")),
    };
    let timeout = e
        .get("timeout")
        .and_then(parse_number)
        .unwrap_or(0.0)
        .max(0.0);
    let member_tag = if verb == "def" {
        format!("def{}", kind.tag())
    } else {
        format!("one{}", kind.tag())
    };
    let mut members = Vec::new();
    for c in &e.children {
        if c.name != member_tag {
            continue;
        }
        let mname = c.need("name")?.to_string();
        let text = c.text.trim();
        let value = match kind {
            Kind::Text => Value::Text(c.text.clone()),
            Kind::Number => {
                let value = parse_number(text).ok_or_else(|| IndiError::Number {
                    device: device.clone(),
                    property: pname.clone(),
                    member: mname.clone(),
                    value: text.chars().take(40).collect(),
                })?;
                let range = |a: &str| c.get(a).and_then(parse_number).unwrap_or(0.0);
                Value::Number {
                    value,
                    min: range("min"),
                    max: range("max"),
                    step: range("step"),
                    format: c.get("format").unwrap_or("%g").to_string(),
                }
            }
            Kind::Switch => Value::Switch(text == "On"),
            Kind::Light => Value::Light(PropState::parse(text).unwrap_or_default()),
            Kind::Blob => {
                if verb == "def" {
                    Value::Blob {
                        format: String::new(),
                        data: Vec::new(),
                    }
                } else {
                    let blob_err = |what: String| IndiError::Blob {
                        device: device.clone(),
                        property: pname.clone(),
                        member: mname.clone(),
                        what,
                    };
                    let clean: Vec<u8> =
                        text.bytes().filter(|b| !b.is_ascii_whitespace()).collect();
                    let data = base64::engine::general_purpose::STANDARD
                        .decode(&clean)
                        .map_err(|err| blob_err(format!("not base64: {err}")))?;
                    Value::Blob {
                        format: c.get("format").unwrap_or_default().to_string(),
                        data,
                    }
                }
            }
        };
        members.push(Member {
            name: mname,
            label: c.get("label").map(str::to_string),
            value,
        });
    }
    let v = Vector {
        kind,
        device,
        name: pname,
        label: e.get("label").map(str::to_string),
        group: e.get("group").map(str::to_string),
        state,
        perm,
        rule,
        timeout,
        timestamp: e.get("timestamp").map(str::to_string),
        message: e.get("message").map(str::to_string),
        members,
    };
    Ok(Some(match verb {
        "def" => Message::Def(v),
        "set" => Message::Set(v),
        _ => Message::New(v),
    }))
}

/// Read every message of `bytes` (for tests and one-shot decoding).
pub fn parse_all(bytes: &[u8]) -> Result<Vec<Message>, IndiError> {
    let mut r = Reader::new(bytes);
    let mut out = Vec::new();
    while let Some(m) = r.next_message()? {
        out.push(m);
    }
    Ok(out)
}
