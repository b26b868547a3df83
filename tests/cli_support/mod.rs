//! Running the built `sonotwin` binary as a user does, for the end-to-end CLI tests.

use std::io::Write;
use std::process::{Command, Output, Stdio};

/// `sonotwin ARGS`, waited for, with the user's `RUST_LOG` removed so log lines do not depend on
/// the shell the tests run from.
pub fn sonotwin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sonotwin"))
        .args(args)
        .env_remove("RUST_LOG")
        .output()
        .expect("sonotwin runs")
}

/// Output bytes as text.
pub fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// `sonotwin ARGS`, which must succeed: its stdout (both streams shown when it fails).
#[allow(dead_code)] // not every test crate that includes this module calls it
pub fn succeeds(args: &[&str]) -> String {
    let out = sonotwin(args);
    assert!(
        out.status.success(),
        "sonotwin {args:?} failed:\n{}\n{}",
        text(&out.stdout),
        text(&out.stderr)
    );
    text(&out.stdout)
}

/// `sonotwin ARGS` with `input` typed on its stdin, waited for.
#[allow(dead_code)] // not every test crate that includes this module calls it
pub fn typing(args: &[&str], input: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_sonotwin"))
        .args(args)
        .env_remove("RUST_LOG")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("sonotwin starts");
    child
        .stdin
        .take()
        .expect("stdin is piped")
        .write_all(input.as_bytes())
        .expect("stdin takes the input");
    child.wait_with_output().expect("sonotwin runs")
}
