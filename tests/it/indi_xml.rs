//! The INDI messages: what a peer writes reads back the same, INDI's own
//! forms (sexagesimal numbers, entities, base64 split over lines) are
//! understood, and hostile streams end with an error that says why.

use smfcouple::io::indi::xml::{
    BlobMode, IndiError, Kind, MAX_DEPTH, Member, Message, PropState, Reader, Value, Vector,
    parse_all, parse_number,
};

#[test]
fn messages_read_back_as_written() {
    let mut num = Vector::new(
        Kind::Number,
        "smfcouple Stage",
        "STAGE_POSITION",
        vec![
            Member::labelled("X", "x <px> & \"y\"", Value::number(12.5)),
            Member::new("Y", Value::number(-3.0e-7)),
        ],
    );
    num.state = PropState::Busy;
    let blob = Vector::new(
        Kind::Blob,
        "smfcouple Camera",
        "CCD1",
        vec![Member::new(
            "CCD1",
            Value::Blob {
                format: ".fits".into(),
                data: (0..=255u8).cycle().take(10_001).collect(),
            },
        )],
    );
    let msgs = [
        Message::GetProperties {
            version: "1.7".into(),
            device: Some("smfcouple Camera".into()),
            name: None,
        },
        Message::Set(num.clone()),
        Message::New(num),
        Message::Set(blob),
        Message::EnableBlob {
            device: "smfcouple Camera".into(),
            name: None,
            mode: BlobMode::Also,
        },
        Message::Del {
            device: "smfcouple Stage".into(),
            name: Some("STAGE_POSITION".into()),
            message: None,
        },
    ];
    let text: String = msgs.iter().map(Message::to_xml).collect();
    let back = parse_all(text.as_bytes()).unwrap();
    assert_eq!(back.len(), msgs.len());
    for (a, b) in msgs.iter().zip(&back) {
        match (a, b) {
            (Message::Set(x), Message::Set(y)) | (Message::New(x), Message::New(y)) => {
                assert_eq!(x.device, y.device);
                assert_eq!(x.name, y.name);
                assert_eq!(x.members.len(), y.members.len());
                for (m, n) in x.members.iter().zip(&y.members) {
                    assert_eq!(m.name, n.name);
                    match (&m.value, &n.value) {
                        (Value::Number { value: p, .. }, Value::Number { value: q, .. }) => {
                            assert_eq!(p.to_bits(), q.to_bits())
                        }
                        (p, q) => assert_eq!(p, q),
                    }
                }
            }
            (a, b) => assert_eq!(a, b),
        }
    }
    if let Message::Set(v) = &back[1] {
        assert_eq!(v.state, PropState::Busy);
    }
}

#[test]
fn a_definition_from_a_c_driver_is_understood() {
    // As INDI's C drivers write them: a declaration, sexagesimal numbers
    // with a %m format, base64 in 72-character lines, a character entity.
    let text = br#"<?xml version="1.0"?>
<defNumberVector device="Telescope Simulator" name="EQUATORIAL_EOD_COORD" label="Eq. Coordinates" group="Main Control" state="Idle" perm="rw" timeout="60" timestamp="2026-12-15T10:00:00">
    <defNumber name="RA" label="RA (hh:mm:ss)" format="%010.6m" min="0" max="24" step="0">
      12:30:00
    </defNumber>
    <defNumber name="DEC" label="DEC (dd:mm:ss)" format="%010.6m" min="-90" max="90" step="0">
-45:15:36
    </defNumber>
</defNumberVector>
<message device="Telescope Simulator" timestamp="2026-12-15T10:00:00" message="Tracking &#x26; slewing &lt;ok&gt;"/>
<setBLOBVector device="CCD Simulator" name="CCD1" state="Ok" timeout="60" timestamp="2026-12-15T10:00:01">
<oneBLOB name="CCD1" size="5" format=".fits" len="8">
aGVs
bG8=
</oneBLOB>
</setBLOBVector>
<pingRequest uid="1"/>
"#;
    let m = parse_all(text).unwrap();
    assert_eq!(m.len(), 3, "{m:?}");
    let Message::Def(v) = &m[0] else {
        panic!("{m:?}")
    };
    assert_eq!(v.number("RA"), Some(12.5));
    assert!((v.number("DEC").unwrap() - (-45.26)).abs() < 1e-12);
    assert_eq!(v.timeout, 60.0);
    let Message::Message { message, .. } = &m[1] else {
        panic!()
    };
    assert_eq!(message, "Tracking & slewing <ok>");
    let Message::Set(b) = &m[2] else { panic!() };
    assert_eq!(
        b.members[0].value,
        Value::Blob {
            format: ".fits".into(),
            data: b"hello".to_vec()
        }
    );
}

#[test]
fn time_stamps_read_back() {
    use smfcouple::io::indi::xml::{parse_timestamp, timestamp};
    assert_eq!(parse_timestamp("1970-01-01T00:00:00"), Some(0.0));
    assert_eq!(
        parse_timestamp("2026-12-15T10:00:00.250"),
        Some(1_797_328_800.25)
    );
    assert_eq!(
        parse_timestamp("2024-02-29T23:59:59"),
        Some(1_709_251_199.0)
    );
    assert_eq!(parse_timestamp("2024-13-01T00:00:00"), None);
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    let back = parse_timestamp(&timestamp()).unwrap();
    assert!((back - now).abs() < 1.0, "{back} vs {now}");
}

#[test]
fn numbers_in_every_form_indi_writes() {
    assert_eq!(parse_number(" 1.5e3 "), Some(1500.0));
    assert_eq!(parse_number("-12:30"), Some(-12.5));
    assert_eq!(parse_number("12 30 36"), Some(12.51));
    assert_eq!(parse_number("nan"), None);
    assert_eq!(parse_number("inf"), None);
    assert_eq!(parse_number("1:2:3:4"), None);
    assert_eq!(parse_number("twelve"), None);
}

#[test]
fn hostile_streams_end_with_the_reason() {
    // A number that is not one names the device, property and member.
    let e = parse_all(
        br#"<setNumberVector device="D" name="P"><oneNumber name="X">1e400x</oneNumber></setNumberVector>"#,
    )
    .unwrap_err();
    assert_eq!(e.to_string(), "INDI D.P.X: '1e400x' is not a number");
    // Truncated inside an element.
    let e =
        parse_all(br#"<setNumberVector device="D" name="P"><oneNumber name="X">1"#).unwrap_err();
    assert!(
        e.to_string().contains("ended inside <setNumberVector>"),
        "{e}"
    );
    // No device.
    let e = parse_all(br#"<setSwitchVector name="P"/>"#).unwrap_err();
    assert_eq!(
        e.to_string(),
        "INDI <setSwitchVector>: attribute 'device' is missing"
    );
    // A BLOB that is not base64.
    let e = parse_all(
        br#"<setBLOBVector device="C" name="CCD1"><oneBLOB name="CCD1" format=".fits">@@@@</oneBLOB></setBLOBVector>"#,
    )
    .unwrap_err();
    assert!(matches!(e, IndiError::Blob { .. }), "{e}");
    // An element larger than the limit, however it arrives: the reader
    // stops reading instead of buffering it all.
    let mut huge = br#"<setBLOBVector device="C" name="CCD1"><oneBLOB name="CCD1">"#.to_vec();
    huge.extend(std::iter::repeat_n(b'A', 4 << 20));
    let mut r = Reader::with_limit(&huge[..], 1 << 20);
    let e = r.next_message().unwrap_err();
    assert!(matches!(e, IndiError::TooLarge { .. }), "{e}");
    // Elements this side does not know are skipped; so is text between
    // elements.
    let m = parse_all(b"junk <pingRequest uid='x'/> <getProperties version='1.7'/>").unwrap();
    assert_eq!(m.len(), 1);
}

/// A bad element leaves the stream in step: the reader says what was wrong
/// and reads the next message, as a driver or client must to survive one
/// bad number on the bus. What breaks the stream (malformed XML, nesting
/// past the bound) is not recoverable.
#[test]
fn a_bad_element_is_skipped_and_the_next_one_read() {
    let stream = br#"<newNumberVector device="D" name="P"><oneNumber name="X">abc</oneNumber></newNumberVector>
<newNumberVector name="Q"><oneNumber name="X">1</oneNumber></newNumberVector>
<newSwitchVector device="D" name="S" state="Weird"><oneSwitch name="On">On</oneSwitch></newSwitchVector>
<setBLOBVector device="C" name="CCD1"><oneBLOB name="CCD1" format=".fits">@@@@</oneBLOB></setBLOBVector>
<getProperties version="1.7"/>"#;
    let mut r = Reader::new(&stream[..]);
    let mut errors = Vec::new();
    let mut messages = Vec::new();
    loop {
        match r.next_message() {
            Ok(Some(m)) => messages.push(m),
            Ok(None) => break,
            Err(e) => {
                assert!(e.is_element(), "{e}");
                errors.push(e.to_string());
            }
        }
    }
    assert_eq!(errors.len(), 4, "{errors:?}");
    assert_eq!(errors[0], "INDI D.P.X: 'abc' is not a number");
    assert_eq!(
        errors[1],
        "INDI <newNumberVector>: attribute 'device' is missing"
    );
    assert!(errors[2].contains("'state'"), "{}", errors[2]);
    assert!(
        errors[3].starts_with("INDI BLOB C.CCD1.CCD1:"),
        "{}",
        errors[3]
    );
    assert!(
        matches!(messages[..], [Message::GetProperties { .. }]),
        "{messages:?}"
    );

    // Three million nested elements: refused at the bound, without
    // buffering the rest.
    let mut deep = Vec::new();
    for _ in 0..3_000_000 {
        deep.extend_from_slice(b"<a>");
    }
    let e = Reader::new(&deep[..]).next_message().unwrap_err();
    assert!(
        matches!(
            e,
            IndiError::TooDeep {
                limit: MAX_DEPTH,
                ..
            }
        ),
        "{e}"
    );
    assert!(!e.is_element());
}

/// The client keeps its connection through a bad element on the bus (an
/// unparsable number, as another client's echoed `newNumberVector` can
/// carry): it counts it, says why, and reads what follows.
#[test]
fn the_client_keeps_its_connection_through_a_bad_element() {
    use smfcouple::io::indi::client::Client;
    use std::io::Write;
    use std::time::Duration;
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
    let server = std::thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        s.write_all(
            br#"<newNumberVector device="D" name="P"><oneNumber name="X">abc</oneNumber></newNumberVector>
<defNumberVector device="D" name="Q" state="Ok" perm="rw"><defNumber name="X" format="%g" min="0" max="1" step="0">0.5</defNumber></defNumberVector>
"#,
        )
        .unwrap();
        let _ = done_rx.recv_timeout(Duration::from_secs(30));
    });
    let client = Client::connect("127.0.0.1", port, Duration::from_secs(5)).unwrap();
    let q = client
        .wait_property("D", "Q", Duration::from_secs(10))
        .unwrap();
    assert_eq!(q.name, "Q");
    assert_eq!(client.closed(), None);
    assert_eq!(client.skipped(), 1);
    done_tx.send(()).unwrap();
    server.join().unwrap();
}
