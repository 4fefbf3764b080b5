//! Puts the git commit the binary is built from into `--version`
//! (`SMFCOUPLE_VERSION`), when it is built from the project's own work
//! tree; otherwise the version is the package's alone.

#![allow(
    clippy::print_stdout,
    reason = "a build script speaks to cargo on stdout"
)]

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    let text = String::from_utf8_lossy(&out.stdout).trim().to_string();
    (out.status.success() && !text.is_empty()).then_some(text)
}

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    let version = std::env::var("CARGO_PKG_VERSION").unwrap_or_default();
    let manifest = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default();
    // Only this package's own repository: not a repository the sources
    // happen to sit in (a vendored copy, a registry checkout).
    let ours = git(&["rev-parse", "--show-toplevel"]).is_some_and(|top| {
        std::fs::canonicalize(&top).ok() == std::fs::canonicalize(&manifest).ok()
    });
    let commit = if ours {
        git(&["rev-parse", "--short=12", "HEAD"])
    } else {
        None
    };
    let full = match &commit {
        Some(c) => {
            // Rebuild when HEAD moves: a new commit or another branch.
            if let Some(dir) = git(&["rev-parse", "--git-dir"]) {
                let head = format!("{dir}/HEAD");
                if std::path::Path::new(&head).exists() {
                    println!("cargo:rerun-if-changed={head}");
                }
            }
            // Only files that exist: cargo reruns a build script whose
            // watched file is missing at every build (a fresh clone may
            // have no packed-refs, a packed ref no loose file).
            if let (Some(common), Some(head)) = (
                git(&["rev-parse", "--git-common-dir"]),
                git(&["rev-parse", "--symbolic-full-name", "HEAD"]),
            ) {
                // The ref's folder too: a commit on a packed ref writes a
                // new loose file there.
                let folder = std::path::Path::new(&format!("{common}/{head}"))
                    .parent()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default();
                for file in [
                    format!("{common}/{head}"),
                    format!("{common}/packed-refs"),
                    folder,
                ] {
                    if !file.is_empty() && std::path::Path::new(&file).exists() {
                        println!("cargo:rerun-if-changed={file}");
                    }
                }
            }
            let date = git(&["log", "-1", "--format=%cs"]).unwrap_or_default();
            format!("{version} (commit {c} {date})").replace(" )", ")")
        }
        None => version,
    };
    println!("cargo:rustc-env=SMFCOUPLE_VERSION={full}");
}
