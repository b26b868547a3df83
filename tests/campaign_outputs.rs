//! What `sonotwin run` does with output paths, counts and signals that could cost a user their
//! files or their results (issue 17): `--out` never replaces what it points at, every output is
//! checked before the first trial, trial and thread counts are bounded, and Ctrl-C keeps the
//! trials that finished.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

mod cli_support;
use cli_support::{sonotwin, text};

/// A campaign of short expert trials (1 s of simulated time each).
fn tiny_scenario(dir: &Path, trials: u32) -> PathBuf {
    let path = dir.join("tiny.toml");
    std::fs::write(
        &path,
        format!(
            "name = \"tiny\"\ntask = \"carotid\"\ntrials = {trials}\nseed = 11\nsubjects = \"test\"\n\n\
             [episode]\nmax_time_s = 1.0\n"
        ),
    )
    .expect("write scenario");
    path
}

/// The run failed with `needle` in its error and ran no trial (no table was printed).
fn refused_before_any_trial(out: &Output, needle: &str) {
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(out.status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(stderr.contains(needle), "expected {needle:?} in:\n{stderr}");
    assert!(!stdout.contains("Goal 1"), "a campaign ran:\n{stdout}");
}

#[test]
fn out_naming_a_folder_a_path_under_a_file_or_proc_is_refused_before_the_campaign() {
    let dir = tempfile::tempdir().expect("tempdir");
    let s = tiny_scenario(dir.path(), 2);
    let s = s.to_str().expect("utf-8");
    let folder = dir.path().join("results");
    std::fs::create_dir(&folder).expect("mkdir");
    let out = sonotwin(&[
        "run",
        s,
        "--quiet",
        "--out",
        folder.to_str().expect("utf-8"),
    ]);
    refused_before_any_trial(&out, "is a directory");
    assert_eq!(
        std::fs::read_dir(&folder).expect("dir").count(),
        0,
        "nothing left in the folder"
    );
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .expect("dir")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");

    let file = dir.path().join("a_file");
    std::fs::write(&file, "keep me").expect("write");
    let under = file.join("x.json");
    let out = sonotwin(&["run", s, "--quiet", "--out", under.to_str().expect("utf-8")]);
    refused_before_any_trial(&out, "is a file, not a folder");
    assert_eq!(std::fs::read_to_string(&file).expect("read"), "keep me");

    let out = sonotwin(&["run", s, "--quiet", "--out", "/proc/x.json"]);
    refused_before_any_trial(&out, "cannot create files in /proc");

    let rrd = folder.to_str().expect("utf-8");
    let out = sonotwin(&["run", s, "--quiet", "--record", rrd]);
    refused_before_any_trial(&out, "--record");
}

#[cfg(unix)]
#[test]
fn out_writes_through_a_fifo_follows_a_symlink_and_keeps_the_mode() {
    use std::io::Read;
    use std::os::unix::fs::{FileTypeExt, PermissionsExt};
    let dir = tempfile::tempdir().expect("tempdir");
    let s = tiny_scenario(dir.path(), 1);
    let s = s.to_str().expect("utf-8");

    // A FIFO stays a FIFO and its reader gets the results (the old rename put a regular file
    // in its place, as it would have over a device node).
    let fifo = dir.path().join("pipe");
    let made = Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .expect("mkfifo runs");
    assert!(made.success());
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || {
            let mut text = String::new();
            std::fs::File::open(&fifo)
                .expect("open the fifo")
                .read_to_string(&mut text)
                .expect("read the fifo");
            text
        })
    };
    let out = sonotwin(&["run", s, "--quiet", "--out", fifo.to_str().expect("utf-8")]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let got = reader.join().expect("reader");
    let json: serde_json::Value = serde_json::from_str(&got).expect("results through the fifo");
    assert_eq!(json["scenario"], "tiny");
    let kind = std::fs::symlink_metadata(&fifo).expect("meta").file_type();
    assert!(kind.is_fifo(), "the FIFO was replaced: {kind:?}");

    // A symlink stays a link; the file it names gets the results and keeps its mode.
    let real = dir.path().join("real.json");
    std::fs::write(&real, "old").expect("write");
    std::fs::set_permissions(&real, std::fs::Permissions::from_mode(0o600)).expect("chmod");
    let link = dir.path().join("link.json");
    std::os::unix::fs::symlink(&real, &link).expect("symlink");
    let out = sonotwin(&["run", s, "--quiet", "--out", link.to_str().expect("utf-8")]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(std::fs::symlink_metadata(&link)
        .expect("meta")
        .file_type()
        .is_symlink());
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&real).expect("read")).expect("json");
    assert_eq!(json["trials"].as_array().map(Vec::len), Some(1));
    assert!(json["partial"].is_null(), "a complete run is not partial");
    let mode = std::fs::metadata(&real).expect("meta").permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);
}

#[test]
fn huge_trial_and_thread_counts_are_refused_with_a_bound() {
    let dir = tempfile::tempdir().expect("tempdir");
    let s = tiny_scenario(dir.path(), 2);
    let s = s.to_str().expect("utf-8");
    let out = sonotwin(&["run", s, "--quiet", "--trials", "1000000000"]);
    refused_before_any_trial(&out, "expected at most 100000 trials");
    let out = sonotwin(&["run", s, "--quiet", "--threads", "100000"]);
    refused_before_any_trial(
        &out,
        "--threads = 100000: expected 0 (one per core) or 1..=",
    );
    // The same bound holds for the file's own field, naming the file.
    let big = tiny_scenario(dir.path(), 1_000_000_000);
    let out = sonotwin(&["run", big.to_str().expect("utf-8"), "--quiet"]);
    refused_before_any_trial(&out, "field `trials` = 1000000000");
    assert!(
        text(&out.stderr).contains("tiny.toml"),
        "{}",
        text(&out.stderr)
    );
}

/// Ctrl-C in the middle of a campaign: no new trial starts, the running ones finish, and what
/// finished is written, marked partial, with a non-zero exit. Each kept trial is the trial a
/// complete run gives at that index.
#[cfg(unix)]
#[test]
fn ctrl_c_keeps_the_trials_that_finished_marked_partial() {
    let dir = tempfile::tempdir().expect("tempdir");
    let s = tiny_scenario(dir.path(), 2000);
    let results = dir.path().join("partial.json");
    let mut child = Command::new(env!("CARGO_BIN_EXE_sonotwin"))
        .args([
            "run",
            s.to_str().expect("utf-8"),
            "--quiet",
            "--threads",
            "1",
            "--out",
            results.to_str().expect("utf-8"),
        ])
        .env("RUST_LOG", "scenarios=info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("sonotwin starts");
    // The signal goes after the handler is in place (the campaign's first log line says so),
    // however slow the machine is; then a moment for a few trials, far too short for 2000.
    let stderr = child.stderr.take().expect("stderr");
    let (started_tx, started_rx) = std::sync::mpsc::channel();
    let stderr_reader = std::thread::spawn(move || {
        let mut all = String::new();
        for line in std::io::BufRead::lines(std::io::BufReader::new(stderr)) {
            let line = line.unwrap_or_default();
            if line.contains("campaign started") {
                let _ = started_tx.send(());
            }
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    started_rx
        .recv_timeout(Duration::from_secs(300))
        .expect("the campaign starts");
    std::thread::sleep(Duration::from_secs(2));
    let killed = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(killed.success());
    let started = Instant::now();
    let out = child.wait_with_output().expect("sonotwin ends");
    let stdout = text(&out.stdout);
    let stderr = stderr_reader.join().expect("stderr reader");
    assert_eq!(out.status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(
        started.elapsed() < Duration::from_secs(120),
        "the campaign did not stop"
    );
    assert!(stderr.contains("interrupted"), "{stderr}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&results).expect("partial results written"))
            .expect("json");
    let trials = json["trials"].as_array().expect("trials");
    assert_eq!(json["partial"]["trials_requested"], 2000);
    assert_eq!(
        json["partial"]["trials_finished"].as_u64(),
        Some(trials.len() as u64)
    );
    assert!(trials.len() < 2000, "{} trials ran", trials.len());
    assert!(
        stdout.contains("Goal 1"),
        "the tables of what finished: {stdout}"
    );
    if let Some(first) = trials.iter().find(|t| t["trial"] == 0) {
        let full = dir.path().join("one.json");
        let out = sonotwin(&[
            "run",
            s.to_str().expect("utf-8"),
            "--quiet",
            "--trials",
            "1",
            "--out",
            full.to_str().expect("utf-8"),
        ]);
        assert!(out.status.success(), "{}", text(&out.stderr));
        let one: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&full).expect("read")).expect("json");
        assert_eq!(
            first, &one["trials"][0],
            "trial 0 differs from a complete run's"
        );
    }
}

#[test]
fn errors_found_after_parsing_name_the_scenario_file_in_plain_words() {
    let dir = tempfile::tempdir().expect("tempdir");
    let write = |name: &str, extra: &str| {
        let p = dir.path().join(name);
        std::fs::write(
            &p,
            format!("name = \"x\"\ntask = \"carotid\"\nseed = 1\n{extra}"),
        )
        .expect("write");
        p
    };
    let p = write("nobody.toml", "subjects = [\"nobody\"]\n");
    let out = sonotwin(&["run", p.to_str().expect("utf-8"), "--quiet"]);
    refused_before_any_trial(&out, "nobody.toml");
    assert!(text(&out.stderr).contains("unknown subject `nobody`"));
    let p = write(
        "arm.toml",
        "[arm]\ndriver = \"realman\"\naddr = \"127.0.0.1:8080\"\n",
    );
    let out = sonotwin(&["run", p.to_str().expect("utf-8"), "--quiet"]);
    refused_before_any_trial(&out, "arm.toml");
    let stderr = text(&out.stderr);
    assert!(
        stderr.contains("driver = \"realman\"") && !stderr.contains("Realman {"),
        "no Rust debug output: {stderr}"
    );
}
