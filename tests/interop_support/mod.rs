//! Finding the field's own tools for the interop tests (tests/interop_*.rs).
//!
//! `scripts/install_interop.sh` (run by `scripts/setup.sh`) installs them. A missing tool makes a
//! test print a loud SKIPPED message and pass, unless `SONOTWIN_REQUIRE_INTEROP=1` (set by
//! `.ci/run`) or `CI` is set, where it fails the test instead.

#![allow(dead_code)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// Whether a missing tool must fail the test instead of skipping it.
pub fn required() -> bool {
    std::env::var("SONOTWIN_REQUIRE_INTEROP").as_deref() == Ok("1")
        || std::env::var_os("CI").is_some_and(|v| !v.is_empty())
}

/// Says loudly why a test is skipped, or panics when the tools are required.
pub fn missing(what: &str) {
    let msg = format!(
        "{what}; run scripts/install_interop.sh (scripts/setup.sh does) to install the interop \
         tools"
    );
    if required() {
        panic!("{msg}. SONOTWIN_REQUIRE_INTEROP=1 or CI set: failing instead of skipping");
    }
    eprintln!("\n*** SKIPPED: {msg} ***\n");
}

/// The repository root (this package's manifest folder).
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The interop venv's Python (`$SONOTWIN_INTEROP_PYTHON`, then `$SONOTWIN_INTEROP_VENV/bin/python`,
/// then `~/.cache/sonotwin/interop-python/bin/python`) if it imports `modules`; `None` after
/// [`missing`] otherwise.
pub fn python(modules: &[&str]) -> Option<PathBuf> {
    let mut candidates: Vec<PathBuf> = Vec::new();
    if let Some(p) = std::env::var_os("SONOTWIN_INTEROP_PYTHON") {
        candidates.push(PathBuf::from(p));
    }
    if let Some(v) = std::env::var_os("SONOTWIN_INTEROP_VENV") {
        candidates.push(Path::new(&v).join("bin/python"));
    }
    if let Some(home) = std::env::var_os("HOME") {
        candidates.push(Path::new(&home).join(".cache/sonotwin/interop-python/bin/python"));
    }
    let import = format!("import {}", modules.join(", "));
    for c in &candidates {
        let ok = Command::new(c)
            .args(["-c", &import])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if ok {
            return Some(c.clone());
        }
    }
    missing(&format!(
        "no Python with {} found (looked at {candidates:?})",
        modules.join(", ")
    ));
    None
}

/// `check_urdf` on PATH, or `None` after [`missing`].
pub fn check_urdf() -> Option<PathBuf> {
    let found = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|d| d.join("check_urdf"))
            .find(|p| p.is_file())
    });
    if found.is_none() {
        missing("urdfdom's check_urdf is not on PATH (Debian package liburdfdom-tools)");
    }
    found
}

/// Runs `cmd` with `stdin` fed to it; panics with its stderr when it fails.
pub fn run_ok(cmd: &mut Command, stdin: &str) -> Output {
    let mut child = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The `sonotwin` binary of this build.
pub fn sonotwin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sonotwin"))
}
