//! The workspace's floors, as ARCHITECTURE.md draws them: each crate's
//! manifest lists only the floors below it, and the pure core none of the
//! shell's crates (tokio, the terminal's, cfitsio's, the XML reader). Cargo
//! itself then refuses an upward import; this test keeps the manifests so.

use std::path::Path;

/// The direct dependencies of a member's manifest (normal ones, not dev).
fn deps(member: &str) -> Vec<String> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(member)
        .join("Cargo.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let manifest: toml::Table = toml::from_str(&text).unwrap();
    manifest
        .get("dependencies")
        .and_then(|d| d.as_table())
        .map(|d| d.keys().cloned().collect())
        .unwrap_or_default()
}

#[test]
fn each_floor_depends_only_on_the_floors_below() {
    let floors = [
        ("crates/core", vec![]),
        ("crates/io", vec!["smfcouple-core"]),
        ("crates/runtime", vec!["smfcouple-core", "smfcouple-io"]),
        (
            "crates/tui",
            vec!["smfcouple-core", "smfcouple-io", "smfcouple-runtime"],
        ),
    ];
    for (member, below) in floors {
        let ours: Vec<String> = deps(member)
            .into_iter()
            .filter(|d| d.starts_with("smfcouple"))
            .collect();
        assert_eq!(
            ours, below,
            "{member} lists floors other than those below it"
        );
    }
    let app = deps(".");
    for floor in [
        "smfcouple-core",
        "smfcouple-io",
        "smfcouple-runtime",
        "smfcouple-tui",
    ] {
        assert!(
            app.iter().any(|d| d == floor),
            "the application uses {floor}"
        );
    }
}

#[test]
fn the_core_has_no_io_clock_or_terminal_crates() {
    let shell = [
        "tokio",
        "crossterm",
        "ratatui",
        "fitsio",
        "quick-xml",
        "signal-hook",
    ];
    for d in deps("crates/core") {
        assert!(
            !shell.contains(&d.as_str()),
            "smfcouple-core depends on {d}"
        );
    }
    // Nor does the io floor know the terminal or the async runtime.
    for d in deps("crates/io") {
        assert!(
            !["tokio", "crossterm", "ratatui"].contains(&d.as_str()),
            "smfcouple-io depends on {d}"
        );
    }
    for d in deps("crates/runtime") {
        assert!(
            !["crossterm", "ratatui"].contains(&d.as_str()),
            "smfcouple-runtime depends on {d}"
        );
    }
}

/// The core reads no file and no clock: no `std::fs`, `SystemTime::now`
/// or `Instant::now` in its sources (tests excepted).
#[test]
fn the_core_reads_no_file_and_no_clock() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("crates/core/src");
    let mut stack = vec![root];
    let mut found = Vec::new();
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            let text = std::fs::read_to_string(&p).unwrap();
            // Only the code before a file's test module.
            let code = text.split("#[cfg(test)]").next().unwrap_or("");
            for bad in ["std::fs", "SystemTime::now", "Instant::now", "File::open"] {
                if code.contains(bad) {
                    found.push(format!("{}: {bad}", p.display()));
                }
            }
        }
    }
    assert!(found.is_empty(), "{found:#?}");
}
