//! The command line end to end: the subcommands' outputs, their JSON shapes
//! and their messages on bad input.

use std::path::Path;
use std::process::{Command, Output};

fn smf(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_smfcouple"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn json(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", stderr(o));
    serde_json::from_str(&stdout(o)).unwrap_or_else(|e| panic!("{e}: {}", stdout(o)))
}

#[test]
fn detect_without_hot_pixel_fix_is_exactly_blob_log() {
    let refs: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string("tests/fixtures/parity/blob_log_reference.json").unwrap(),
    )
    .unwrap();
    let case = &refs["cases"][0];
    assert_eq!(case["frame"], "single_0.fits");
    let p = &case["params"];
    let v = json(&smf(&[
        "detect",
        "tests/fixtures/parity/single_0.fits",
        "--no-hot-pixel-fix",
        "--json",
        "--min-sigma",
        &p["min_sigma"].to_string(),
        "--max-sigma",
        &p["max_sigma"].to_string(),
        "--num-sigma",
        &p["num_sigma"].to_string(),
        "--threshold",
        &p["threshold"].to_string(),
    ]));
    let got: Vec<(u64, u64, f64)> = v["blobs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| {
            (
                b["y"].as_u64().unwrap(),
                b["x"].as_u64().unwrap(),
                b["sigma"].as_f64().unwrap(),
            )
        })
        .collect();
    let want: Vec<(u64, u64, f64)> = case["blobs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| {
            (
                b[0].as_f64().unwrap() as u64,
                b[1].as_f64().unwrap() as u64,
                b[2].as_f64().unwrap(),
            )
        })
        .collect();
    // detect lists the blobs brightest first; blob_log's order is by
    // response: compare them by position.
    let (mut got, mut want) = (got, want);
    got.sort_by_key(|g| (g.0, g.1));
    want.sort_by_key(|w| (w.0, w.1));
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(&want) {
        assert_eq!((g.0, g.1), (w.0, w.1));
        assert!((g.2 - w.2).abs() < 1e-5);
    }
    assert_eq!(v["hot_pixels"].as_array().unwrap().len(), 0);
}

#[test]
fn detect_fixes_hot_pixels_and_writes_ds9_regions() {
    let dir = tempfile::tempdir().unwrap();
    let reg = dir.path().join("blobs.reg");
    let v = json(&smf(&[
        "detect",
        "tests/fixtures/parity/single_0.fits",
        "--json",
        "--threshold",
        "100",
        "--regions",
        reg.to_str().unwrap(),
    ]));
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string("tests/fixtures/parity/truth.json").unwrap())
            .unwrap();
    // Every hot pixel of the truth file corrected, and only spots left.
    assert_eq!(
        v["hot_pixels"].as_array().unwrap().len(),
        truth["single_0"]["hot_pixels"].as_array().unwrap().len()
    );
    let blobs = v["blobs"].as_array().unwrap();
    assert_eq!(blobs.len(), 4, "{blobs:?}");
    let text = std::fs::read_to_string(&reg).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("# Region file format: DS9 version 4.1"));
    // 1-based: the first blob's centroid + 1.
    let (x, y) = (
        blobs[0]["centroid_x"].as_f64().unwrap(),
        blobs[0]["centroid_y"].as_f64().unwrap(),
    );
    assert!(
        text.contains(&format!("circle({:.3},{:.3},", x + 1.0, y + 1.0)),
        "{text}"
    );
    assert_eq!(text.matches("circle(").count(), 4);
}

#[test]
fn simulate_writes_frames_that_detect_reads() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("seq");
    let o = smf(&[
        "simulate",
        "--frames",
        "3",
        "--seed",
        "4",
        "--out",
        out.to_str().unwrap(),
        "--dtype",
        "u16",
        "--compress",
        "--refs-on-at",
        "2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("wrote 3 frames"));
    for k in 0..3 {
        assert!(out.join(format!("frame_{k:05}.fits")).exists());
    }
    let detect = |k: usize| {
        let f = out.join(format!("frame_{k:05}.fits"));
        json(&smf(&[
            "detect",
            f.to_str().unwrap(),
            "--json",
            "--threshold",
            "1200",
        ]))
    };
    let (off, on) = (detect(0), detect(2));
    let n_off = off["blobs"].as_array().unwrap().len();
    let n_on = on["blobs"].as_array().unwrap().len();
    assert!(n_off >= 1);
    assert_eq!(
        n_on,
        n_off + 3,
        "three reference spots appear: {n_off} → {n_on}"
    );
}

#[test]
fn headless_json_has_the_summary_keys_and_telemetry_every_frame() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("run.csv");
    let v = json(&smf(&[
        "headless",
        "--frames",
        "90",
        "--seed",
        "2",
        "--telemetry",
        csv.to_str().unwrap(),
        "--json",
    ]));
    for key in [
        "frames",
        "locked_at_frame",
        "initial_separation_mfd",
        "final_separation_mfd",
        "r_mean_last50",
        "final_state",
        "frames_dropped",
    ] {
        assert!(v.get(key).is_some(), "missing {key}: {v}");
    }
    assert_eq!(v["frames"], 90);
    assert_eq!(v["frames_dropped"], 0);
    // Without a display there is nothing to count as shown.
    assert!(v.get("frames_shown").is_none(), "{v}");
    let text = std::fs::read_to_string(&csv).unwrap();
    let header = text.lines().next().unwrap();
    for col in [
        "frame",
        "t",
        "state",
        "star_x",
        "star_y",
        "fiber_x",
        "fiber_y",
        "separation_px",
        "separation_mfd",
        "eta",
        "eta_max",
        "r",
        "r_avg10",
    ] {
        assert!(header.split(',').any(|c| c == col), "missing column {col}");
    }
    assert_eq!(text.lines().count(), 91, "a row per frame");
}

#[test]
fn ao_json_has_the_fig1_keys() {
    let v = json(&smf(&["ao", "--realizations", "6", "--json"]));
    assert_eq!(v["d_over_r0"], 11.0);
    for side in ["off", "on"] {
        for key in [
            "on_axis_mean",
            "on_axis_std",
            "image_max_mean",
            "mean_psf_peak",
        ] {
            assert!(v[side][key].is_number(), "{side}.{key}: {v}");
        }
    }
    let (off, on) = (
        v["off"]["on_axis_mean"].as_f64().unwrap(),
        v["on"]["on_axis_mean"].as_f64().unwrap(),
    );
    assert!(off < 0.06 && on > 0.3, "off {off} on {on}");
}

#[test]
fn contamination_json_and_report_files() {
    let v = json(&smf(&[
        "contamination",
        "--separations",
        "2:6:2",
        "--realizations",
        "4",
        "--json",
    ]));
    let a = v.as_array().unwrap();
    assert_eq!(a.len(), 3);
    assert_eq!(a[0]["separation_mfd"], 2.0);
    assert!(a[0]["mean"].as_f64().unwrap() > a[2]["mean"].as_f64().unwrap());
    let dir = tempfile::tempdir().unwrap();
    let o = smf(&["report", "--out", dir.path().to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in [
        "fig1_ao.png",
        "fig1_ao.svg",
        "fig5_acquisition.png",
        "fig5_acquisition.svg",
        "fig7_contamination.png",
        "fig7_contamination.svg",
        "report.md",
    ] {
        let p = dir.path().join(f);
        assert!(Path::new(&p).exists(), "{f}");
        assert!(std::fs::metadata(&p).unwrap().len() > 500, "{f} is empty");
    }
    let md = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
    assert!(
        md.contains("## Fig. 5") && md.contains("holding from: frame"),
        "{md}"
    );
}

#[test]
fn bad_input_gets_a_message_naming_what_is_wrong() {
    let o = smf(&["detect", "no/such/frame.fits"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("no/such/frame.fits: no such file"),
        "{}",
        stderr(&o)
    );

    let o = smf(&[
        "detect",
        "tests/fixtures/parity/single_0.fits",
        "--num-sigma",
        "0",
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("invalid detection parameter num_sigma = 0"),
        "{}",
        stderr(&o)
    );

    let o = smf(&["headless", "--scene", "nosuch.toml"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("nosuch.toml"), "{}", stderr(&o));

    let o = smf(&["headless", "--select", "biggest"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("expected brightest, index:K or nearest:X,Y"),
        "{}",
        stderr(&o)
    );

    let o = smf(&["contamination", "--separations", "1:x:2"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("START:STOP:STEP"), "{}", stderr(&o));
}

/// `detect FILE | head -1`: the reader goes away after one line while
/// detect is still writing (4,000 blobs at threshold 1, more than a pipe
/// holds). The process ends quietly with status 0, as ripgrep does, with
/// no panic and no backtrace. Five times: it used to panic in 9 of 20.
#[test]
fn a_closed_stdout_ends_detect_quietly() {
    use std::io::{BufRead, BufReader};
    let frame = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-frames/single/frame_00000.fits");
    for _ in 0..5 {
        let mut child = Command::new(env!("CARGO_BIN_EXE_smfcouple"))
            .args(["detect", frame.to_str().unwrap(), "--threshold", "1"])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut first = String::new();
        {
            let mut out = BufReader::new(child.stdout.take().unwrap());
            out.read_line(&mut first).unwrap();
        }
        let o = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!first.is_empty());
        assert!(!err.contains("panicked"), "{err}");
        assert_ne!(o.status.code(), Some(101), "{err}");
        assert!(o.status.success(), "{:?}: {err}", o.status);
    }
}

/// Exit codes of headless: 0 holding at the end, 2 the acquisition did not
/// lock (the summary is printed all the same), 3 safe or failed (tested in
/// headless_safety.rs).
#[test]
fn headless_exit_codes_say_whether_it_locked() {
    let o = smf(&["headless", "--frames", "200", "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(json(&o)["final_state"], "holding");
    let o = smf(&["headless", "--frames", "20", "--json"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o)
            .contains("the acquisition did not lock: the run ended references on after 20 frames")
            || stderr(&o).contains(
                "the acquisition did not lock: the run ended target selected after 20 frames"
            ),
        "{}",
        stderr(&o)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["frames"], 20);
}

/// Every option of every subcommand has a help line (a bare default is
/// not one).
#[test]
fn every_option_has_a_help_line() {
    // Every subcommand the top-level help lists, their own subcommands,
    // and the bare command (which takes run's options).
    let mut subs: Vec<Vec<String>> = vec![vec![]];
    let mut i = 0;
    while i < subs.len() {
        let mut args = subs[i].clone();
        args.push("--help".into());
        let o = smf(&args.iter().map(String::as_str).collect::<Vec<_>>());
        for name in subcommands(&stdout(&o)) {
            let mut s = subs[i].clone();
            s.push(name);
            subs.push(s);
        }
        i += 1;
    }
    let names: Vec<String> = subs.iter().map(|s| s.join(" ")).collect();
    for want in [
        "run",
        "headless",
        "stage-server",
        "scene show",
        "theme list",
        "man",
    ] {
        assert!(names.iter().any(|n| n == want), "{want} not in {names:?}");
    }
    let mut missing = Vec::new();
    for sub in &subs {
        let mut args: Vec<&str> = sub.iter().map(String::as_str).collect();
        args.push("--help");
        let sub = sub.join(" ");
        let o = smf(&args);
        assert!(o.status.success(), "{sub}: {}", stderr(&o));
        let text = stdout(&o);
        let lines: Vec<&str> = text.lines().collect();
        for (i, l) in lines.iter().enumerate() {
            let t = l.trim_start();
            // An option line: `--long` or `-s, --long` (not a possible
            // value's `- name: …`).
            let option = t.starts_with("--") || (t.starts_with('-') && t.get(2..4) == Some(", "));
            if !(l.starts_with("  ") && option) {
                continue;
            }
            // The flag and its value name, then the help inline or on the
            // next line.
            let flag = t
                .split_whitespace()
                .find(|w| w.starts_with("--"))
                .unwrap_or(t);
            let inline = t
                .split("  ")
                .skip(1)
                .map(str::trim)
                .find(|s| !s.is_empty())
                .unwrap_or("");
            let next = lines.get(i + 1).map_or("", |n| n.trim());
            let help = if inline.is_empty() { next } else { inline };
            if help.is_empty()
                || help.starts_with('[')
                || (inline.is_empty() && help.starts_with('-'))
            {
                missing.push(format!("{sub} {flag}"));
            }
        }
    }
    assert!(missing.is_empty(), "options without help: {missing:?}");
}

/// The subcommands a `--help` lists under `Commands:` (not `help`).
fn subcommands(help: &str) -> Vec<String> {
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|n| *n != "help")
        .map(String::from)
        .collect()
}

#[test]
fn version_names_the_commit_it_was_built_from() {
    let o = smf(&["--version"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    let dir = env!("CARGO_MANIFEST_DIR");
    let git = Command::new("git")
        .args(["-C", dir, "rev-parse", "--short=12", "HEAD"])
        .output();
    let version = env!("CARGO_PKG_VERSION");
    match git {
        Ok(g) if g.status.success() => {
            let commit = String::from_utf8_lossy(&g.stdout).trim().to_string();
            assert!(
                text.starts_with(&format!("smfcouple {version} (commit {commit} ")),
                "{text}"
            );
        }
        // Built outside a git work tree: the package version alone.
        _ => assert_eq!(text.trim(), format!("smfcouple {version}")),
    }
}

#[test]
fn completions_and_the_manual_page() {
    for (shell, want) in [
        ("bash", "complete -F _smfcouple"),
        ("zsh", "#compdef smfcouple"),
        ("fish", "complete -c smfcouple"),
    ] {
        let o = smf(&["completions", shell]);
        assert!(o.status.success(), "{shell}: {}", stderr(&o));
        let text = stdout(&o);
        assert!(text.contains(want), "{shell}: {want} not in the script");
        for sub in ["headless", "replay", "stage-server", "record-dtype"] {
            assert!(text.contains(sub), "{shell}: {sub} not completed");
        }
    }
    let o = smf(&["completions", "tcsh"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("invalid value 'tcsh'"),
        "{}",
        stderr(&o)
    );
    let o = smf(&["man"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let man = stdout(&o);
    assert!(man.contains(".TH smfcouple 1"), "{man}");
    assert!(man.contains("headless") && man.contains(r"stage\-server"));
}

#[test]
fn the_bare_command_takes_runs_options() {
    // Parsed (the scene is looked up), not refused as an unexpected
    // argument; a terminal is never opened on a bad scene.
    let o = smf(&[
        "--scene",
        "no-such-scene",
        "--seed",
        "3",
        "--theme",
        "night",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert_eq!(
        stderr(&o).trim(),
        "smfcouple: cannot read scene file no-such-scene: no such file (and not a preset: single, binary, crossing, fourier, long, long-binary)"
    );
    // Options before a subcommand are the bare command's, not the
    // subcommand's: clap says so.
    let o = smf(&["--scene", "binary", "headless"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("cannot be used with"), "{}", stderr(&o));
}

#[test]
fn run_takes_every_recording_option_headless_takes() {
    let options = |sub: &str| -> Vec<String> {
        stdout(&smf(&[sub, "--help"]))
            .lines()
            .filter_map(|l| l.split_whitespace().next())
            .filter(|w| w.starts_with("--record"))
            .map(String::from)
            .collect()
    };
    let run = options("run");
    assert_eq!(run, options("headless"));
    for want in [
        "--record",
        "--record-dtype",
        "--record-compress",
        "--record-no-fields",
        "--record-window",
    ] {
        assert!(run.iter().any(|o| o == want), "{want} not in {run:?}");
    }
    // The README's line is parsed (the scene is what fails here).
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let o = smf(&[
        "run",
        "--record",
        rec.to_str().unwrap(),
        "--record-dtype",
        "u16",
        "--record-compress",
        "--scene",
        "no-such-scene",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("cannot read scene file no-such-scene"));
}

#[test]
fn scene_show_prints_a_preset_a_scene_file_can_start_from() {
    use smfcouple::core::sim::scene::Scene;
    let dir = tempfile::tempdir().unwrap();
    for name in ["single", "binary", "crossing", "fourier", "long"] {
        let o = smf(&["scene", "show", name]);
        assert!(o.status.success(), "{}", stderr(&o));
        let text = stdout(&o);
        assert_eq!(
            Scene::from_toml_str(&text).unwrap(),
            Scene::preset(name).unwrap()
        );
        // The file runs as the preset does.
        let file = dir.path().join(format!("{name}.toml"));
        std::fs::write(&file, &text).unwrap();
        let from_file = json(&smf(&[
            "headless",
            "--scene",
            file.to_str().unwrap(),
            "--frames",
            "90",
            "--json",
        ]));
        let preset = json(&smf(&[
            "headless", "--scene", name, "--frames", "90", "--json",
        ]));
        assert_eq!(
            from_file["initial_separation_mfd"],
            preset["initial_separation_mfd"]
        );
        assert_eq!(
            from_file["final_separation_mfd"],
            preset["final_separation_mfd"]
        );
    }
    let single = stdout(&smf(&["scene", "show", "single"]));
    assert!(
        single.contains(
            "# [companion]\n# Separation from the target, pixels.\n# separation = 30.0\n"
        )
    );
    let list = stdout(&smf(&["scene", "list"]));
    assert_eq!(list.lines().count(), 6, "{list}");
    assert!(
        list.lines().all(|l| l.split_whitespace().count() > 3),
        "{list}"
    );
    let o = smf(&["scene", "show", "nope"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("nope: no such file (and not a preset"));
}

#[test]
fn theme_show_prints_the_theme_file() {
    let o = smf(&["theme", "show", "default"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("themes/default.toml");
    assert_eq!(stdout(&o), std::fs::read_to_string(file).unwrap());
    // Every slot is explained in the default theme.
    let text = stdout(&o);
    let lines: Vec<&str> = text.lines().collect();
    let slots = lines.iter().position(|l| *l == "[slots]").unwrap();
    for (i, l) in lines.iter().enumerate().skip(slots + 1) {
        if l.contains(" = ") {
            assert!(
                lines[i - 1].starts_with("# "),
                "slot without a comment: {l}"
            );
        }
    }
    let home = tempfile::tempdir().unwrap();
    let themes = home.path().join("smfcouple/themes");
    std::fs::create_dir_all(&themes).unwrap();
    std::fs::write(themes.join("mine.toml"), "description = \"Mine\"\n").unwrap();
    let list = Command::new(env!("CARGO_BIN_EXE_smfcouple"))
        .args(["theme", "list"])
        .env("XDG_CONFIG_HOME", home.path())
        .output()
        .unwrap();
    let list = stdout(&list);
    for name in [
        "default",
        "high-contrast",
        "colorblind",
        "monochrome",
        "night",
    ] {
        assert!(list.contains(&format!("{name:<14} built-in")), "{list}");
    }
    assert!(list.contains("mine           user      Mine"), "{list}");
    let o = smf(&["theme", "show", "nope"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("nope"), "{}", stderr(&o));
}

#[test]
fn globs_take_classes_and_alternatives() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-frames/single");
    let frames = |pattern: &str| {
        let path = dir.join(pattern);
        let o = smf(&["headless", "--fits", path.to_str().unwrap(), "--json"]);
        let v: serde_json::Value = serde_json::from_str(&stdout(&o))
            .unwrap_or_else(|e| panic!("{pattern}: {e}: {}", stderr(&o)));
        v["frames"].as_u64().unwrap()
    };
    assert_eq!(frames("frame_0000[0-4].fits"), 5);
    assert_eq!(frames("frame_0000{1,3}.fits"), 2);
    assert_eq!(frames("frame_0001?.fits"), 10);
    let o = smf(&["headless", "--fits", "sample-frames/[0-4.fits"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("unclosed character class") && stderr(&o).contains("{a,b}"),
        "{}",
        stderr(&o)
    );
}

fn readme() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).unwrap()
}

#[test]
fn the_readme_scene_example_is_a_valid_scene() {
    use smfcouple::core::sim::scene::Scene;
    let text = readme();
    let block = text
        .split("```toml\n")
        .nth(1)
        .and_then(|b| b.split("```").next())
        .expect("a toml block in the README");
    let scene = Scene::from_toml_str(block).unwrap();
    assert_eq!(scene.name, "wide-binary");
    assert_eq!(scene.frame_period, 0.02);
    let c = scene.companion.expect("a companion");
    assert_eq!((c.separation, c.flux_ratio), (45.0, 0.3));
}

#[test]
fn the_readme_examples_write_under_out() {
    // Every path an example writes to is under the ignored out/ folder.
    let text = readme();
    let writes = [
        "--out",
        "--telemetry",
        "--plot",
        "--regions",
        "--state",
        "--guider-calibration",
        "--record",
        "--csv",
    ];
    let mut checked = 0;
    for line in text.lines() {
        let words: Vec<&str> = line.split_whitespace().collect();
        for (i, w) in words.iter().enumerate() {
            if writes.contains(w)
                && let Some(path) = words.get(i + 1)
            {
                let path = path.trim_matches(['`', '|', '"']);
                if path.is_empty() || path.chars().all(|c| c.is_ascii_uppercase()) {
                    continue; // a placeholder such as DIR or FILE
                }
                assert!(path.starts_with("out/"), "{w} {path} in: {line}");
                checked += 1;
            }
        }
        if line.contains("> ") && line.contains("cargo run") && !line.contains("completions") {
            let target = line
                .rsplit("> ")
                .next()
                .unwrap()
                .trim_matches(['`', '|', ' ']);
            assert!(target.starts_with("out/"), "{line}");
        }
    }
    assert!(checked >= 6, "only {checked} example paths found");
    let ignore =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join(".gitignore")).unwrap();
    assert!(ignore.lines().any(|l| l == "/out/"), "{ignore}");
}

/// `--help` lists every preset and every built-in theme, from the code's
/// own tables (a preset or theme added later appears without a doc edit).
#[test]
fn help_lists_every_preset_and_theme() {
    use smfcouple::core::sim::scene::PRESETS;
    use smfcouple::tui::theme::BUILTIN;
    for sub in ["run", "headless", "simulate"] {
        // Long help: the short one folds long lines the same way, but the
        // long form keeps each option's text on as few lines as clap allows.
        let text = stdout(&smf(&[sub, "--help"])).replace('\n', " ");
        let text = text.split_whitespace().collect::<Vec<_>>().join(" ");
        for p in PRESETS {
            assert!(
                text.contains(p),
                "{sub} --help does not name the preset {p}"
            );
        }
    }
    for sub in ["run", "replay"] {
        let text = stdout(&smf(&[sub, "--help"]));
        let text = text.split_whitespace().collect::<Vec<_>>().join(" ");
        for (name, _) in BUILTIN {
            assert!(
                text.contains(name),
                "{sub} --help does not name the theme {name}"
            );
        }
    }
}

/// A reader that closes the pipe early (`| head -1`) ends the command
/// quietly with status 0: the result writer takes a closed pipe as the end.
/// The read end is closed before the command writes anything (a headless
/// run prints only when it is done), so every write meets a closed pipe.
#[test]
fn a_closed_pipe_ends_a_command_quietly() {
    use std::io::Read;
    use std::process::Stdio;
    for args in [
        vec!["headless", "--frames", "30"],
        vec!["headless", "--frames", "30", "--json"],
        vec!["scene", "list"],
    ] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_smfcouple"))
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .stdin(Stdio::null())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let mut err = String::new();
        child
            .stderr
            .take()
            .unwrap()
            .read_to_string(&mut err)
            .unwrap();
        let status = child.wait().unwrap();
        assert!(status.success(), "{args:?}: {status:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(!err.contains("Broken pipe"), "{args:?}: {err}");
    }
}
