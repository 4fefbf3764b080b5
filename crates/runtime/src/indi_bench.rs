//! The INDI figures of `bench`: frames of the simulator's driver through a
//! real indiserver on loopback, 256×256 windows of 16-bit pixels (the
//! driver's `SIM_FRAMES` set as a camera sends them: no star fields).
//!
//! `indi_frame_ms` is the time from the driver stamping a frame's BLOB (at
//! the end of its exposure, when it sends it) to the frame decoded by the
//! project's FITS reader, as the core receives it; `indi_fps_max` is the
//! rate the camera source sustains with zero-length exposures, the next
//! one asked for as each frame arrives. The bench starts its own
//! indiserver on a free port and stops it; where indiserver is not
//! installed it says so and gives no figure.

use smfcouple_io::fits::{FitsReader, ReadOptions};
use smfcouple_io::indi::camera::{CameraOptions, IndiCamera, Shot};
use smfcouple_io::indi::client::{Address, Client};
use smfcouple_io::indi::xml::parse_timestamp;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

const CAMERA: &str = "smfcouple Camera";

/// An indiserver of the bench's own with the simulator's driver.
struct Server {
    child: Child,
    port: u16,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The driver binary beside this one.
fn driver() -> anyhow::Result<std::path::PathBuf> {
    let me = std::env::current_exe()?;
    let d = me.with_file_name("smfcouple-indi");
    anyhow::ensure!(
        d.exists(),
        "{} is missing: build the INDI driver with `cargo build --release --bins`",
        d.display()
    );
    Ok(d)
}

fn start() -> anyhow::Result<Option<Server>> {
    let found = Command::new("indiserver")
        .arg("-h")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok();
    if !found {
        return Ok(None);
    }
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let child = Command::new("indiserver")
        .args([
            "-p",
            &port.to_string(),
            "-u",
            &format!("smfcouple-bench-{port}"),
        ])
        .arg(driver()?)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    let server = Server { child, port };
    let deadline = Instant::now() + Duration::from_secs(10);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        anyhow::ensure!(Instant::now() < deadline, "indiserver did not listen");
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(Some(server))
}

fn now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// (`indi_frame_ms` median over `n` frames, `indi_fps_max` over `secs`
/// seconds); `None` where indiserver is not installed.
pub fn indi_figures(n: usize, secs: f64) -> anyhow::Result<Option<(f64, f64)>> {
    let Some(server) = start()? else {
        return Ok(None);
    };
    let t = Duration::from_secs(5);
    let window = (0u32, 0u32, 256u32, 256u32);
    // Latency: one exposure at a time.
    let c = Client::connect("127.0.0.1", server.port, t)?;
    c.watch(CAMERA, true)?;
    c.connect_device(CAMERA, t)?;
    c.wait_property(CAMERA, "CCD_FRAME", t)?;
    // A camera's frames: 16-bit pixels, without the simulator's star fields.
    c.set_switches(
        CAMERA,
        "SIM_FRAMES",
        &[("STAR_FIELDS", false), ("U16_PIXELS", true)],
    )?;
    c.set_numbers(
        CAMERA,
        "CCD_FRAME",
        &[("X", 0.0), ("Y", 0.0), ("WIDTH", 256.0), ("HEIGHT", 256.0)],
    )?;
    let mut lat = Vec::with_capacity(n);
    for k in 0..n + 20 {
        c.set_numbers(CAMERA, "CCD_EXPOSURE", &[("CCD_EXPOSURE_VALUE", 0.0)])?;
        let b = c
            .take_blob(CAMERA, t)?
            .ok_or_else(|| anyhow::anyhow!("no frame within 5 s"))?;
        let stamped = b.timestamp.as_deref().and_then(parse_timestamp);
        let mut r = FitsReader::from_bytes("bench frame", b.data, &ReadOptions::default())?;
        let f = r.read_frame(0)?;
        anyhow::ensure!(
            f.image.dim() == (256, 256),
            "the window came back {:?}",
            f.image.dim()
        );
        if k >= 20
            && let Some(s) = stamped
        {
            lat.push((now_s() - s) * 1e3);
        }
    }
    drop(c);
    anyhow::ensure!(!lat.is_empty(), "the driver's BLOBs carry no time stamp");
    lat.sort_by(f64::total_cmp);
    let median = lat[lat.len() / 2];
    // Rate: the camera source as a run uses it.
    let addr = Address::parse(&format!("indi://127.0.0.1:{}/{}", server.port, CAMERA))?;
    let mut cam = IndiCamera::new(
        addr,
        CameraOptions {
            exposure: 0.0,
            window: Some(window),
            ..CameraOptions::default()
        },
    );
    let mut frames = 0u64;
    let mut t0 = None;
    while t0.is_none_or(|t: Instant| t.elapsed().as_secs_f64() < secs) {
        match cam.next_frame() {
            Shot::Frame(_) => {
                // The clock starts at the first frame (connecting is not
                // part of the rate).
                if t0.is_none() {
                    t0 = Some(Instant::now());
                } else {
                    frames += 1;
                }
            }
            Shot::Problem(p) => anyhow::bail!("{p}"),
            Shot::Down(d) => anyhow::bail!("{d}"),
        }
    }
    let fps = frames as f64 / t0.map_or(1.0, |t| t.elapsed().as_secs_f64());
    drop(server);
    Ok(Some((median, fps)))
}
