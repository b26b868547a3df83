//! `sonotwin serve-rm65` as a user runs it (issue 17): stopped with Ctrl-C / SIGTERM it closes
//! its client with a notice, prints its summary and writes `--report` marked
//! `"stopped_by": "signal"`; `--idle-timeout-s` frees the slot from a silent client; a
//! `--report` that cannot be written fails before serving; the default address is loopback.
//!
//! Each test spawns the built binary on an ephemeral loopback port. Wall-clock limits are hang
//! guards only.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde_json::Value;

const HANG_GUARD: Duration = Duration::from_secs(60);

struct Server {
    child: Child,
    addr: String,
    stderr: Option<JoinHandle<String>>,
}

impl Server {
    /// `serve-rm65 --addr 127.0.0.1:0` with `extra`; waits for its "listening on" line.
    fn start(extra: &[&str]) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_sonotwin"))
            .args(["serve-rm65", "--addr", "127.0.0.1:0"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("sonotwin runs");
        let mut stderr = child.stderr.take().expect("stderr");
        let stderr = Some(std::thread::spawn(move || {
            let mut s = String::new();
            let _ = stderr.read_to_string(&mut s);
            s
        }));
        let mut line = String::new();
        BufReader::new(child.stdout.take().expect("stdout"))
            .read_line(&mut line)
            .expect("the server prints its address");
        let addr = line
            .trim()
            .strip_prefix("serve-rm65: listening on ")
            .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
            .to_string();
        Server {
            child,
            addr,
            stderr,
        }
    }

    fn signal(&self, name: &str) {
        let status = Command::new("kill")
            .arg(format!("-{name}"))
            .arg(self.child.id().to_string())
            .status()
            .expect("kill runs");
        assert!(status.success(), "kill -{name}: {status}");
    }

    /// Waits for the exit; returns its status and everything it wrote to stderr.
    fn wait(mut self) -> (ExitStatus, String) {
        let t = Instant::now();
        let status = loop {
            if let Some(status) = self.child.try_wait().expect("wait") {
                break status;
            }
            if t.elapsed() > HANG_GUARD {
                let _ = self.child.kill();
                panic!("hang guard: serve-rm65 did not exit");
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        let stderr = self
            .stderr
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        (status, stderr)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        // Only a test that failed half-way gets here with the child running.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn connect(addr: &str) -> TcpStream {
    let s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_millis(50)))
        .expect("timeout");
    s
}

/// Reads complete lines until `n` arrived or the peer closed; returns them and whether it closed.
fn read_lines(s: &mut TcpStream, n: usize) -> (Vec<String>, bool) {
    let deadline = Instant::now() + HANG_GUARD;
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    loop {
        let text = String::from_utf8_lossy(&buf).into_owned();
        let mut lines: Vec<String> = text.split("\r\n").map(str::to_string).collect();
        lines.pop();
        if lines.len() >= n {
            return (lines, false);
        }
        assert!(Instant::now() < deadline, "hang guard: {lines:?}");
        match s.read(&mut chunk) {
            Ok(0) => return (lines, true),
            Ok(k) => buf.extend_from_slice(&chunk[..k]),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => return (lines, true),
        }
    }
}

fn ask(s: &mut TcpStream, command: &str) -> String {
    s.write_all(format!("{{\"command\":\"{command}\"}}\r\n").as_bytes())
        .expect("write");
    let (lines, closed) = read_lines(s, 1);
    assert!(!closed && lines.len() == 1, "{lines:?}");
    lines[0].clone()
}

fn read_report(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).expect("the report was written");
    serde_json::from_str(&text).expect("the report is JSON")
}

/// Nothing but the report in its folder: the atomic write left no temporary file.
fn only_the_report_in(dir: &Path) {
    let names: Vec<String> = std::fs::read_dir(dir)
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec!["report.json".to_string()]);
}

#[test]
fn ctrl_c_closes_the_client_prints_the_summary_and_writes_the_report() {
    let dir = tempfile::tempdir().expect("tempdir");
    let report = dir.path().join("report.json");
    // The default backend: the physics twin.
    let server = Server::start(&["--report", report.to_str().expect("utf-8 path")]);
    let mut client = connect(&server.addr);
    assert!(ask(&mut client, "get_current_arm_state").contains("current_arm_state"));
    server.signal("INT");
    // The client is told, then the connection closes.
    let (said, closed) = read_lines(&mut client, usize::MAX);
    assert!(closed);
    assert_eq!(said.len(), 1, "{said:?}");
    assert!(
        said[0].contains("\"command\":\"shutdown\"") && said[0].contains("server is stopping"),
        "{said:?}"
    );
    let (status, stderr) = server.wait();
    assert!(status.success(), "{status}; stderr:\n{stderr}");
    assert!(
        stderr.contains("serve-rm65: stopped by signal: 1 session(s)"),
        "{stderr}"
    );
    assert!(stderr.contains("report written to"), "{stderr}");
    let r = read_report(&report);
    assert_eq!(r["stopped_by"], "signal", "{r}");
    assert_eq!(r["backend"], "twin", "{r}");
    assert_eq!(r["stats"]["sessions"], 1, "{r}");
    assert_eq!(r["stats"]["session_ends"], serde_json::json!(["Shutdown"]));
    assert!(r["final_joint_rad"].is_array(), "{r}");
    only_the_report_in(dir.path());
}

#[test]
fn sigterm_without_a_client_also_writes_the_report() {
    let dir = tempfile::tempdir().expect("tempdir");
    let report = dir.path().join("report.json");
    let server = Server::start(&[
        "--backend",
        "rig",
        "--report",
        report.to_str().expect("utf-8 path"),
    ]);
    server.signal("TERM");
    let (status, stderr) = server.wait();
    assert!(status.success(), "{status}; stderr:\n{stderr}");
    let r = read_report(&report);
    assert_eq!(r["stopped_by"], "signal", "{r}");
    assert_eq!(r["stats"]["sessions"], 0, "{r}");
    only_the_report_in(dir.path());
}

#[test]
fn a_stop_by_duration_is_reported_as_such() {
    let dir = tempfile::tempdir().expect("tempdir");
    let report = dir.path().join("report.json");
    // An existing report is replaced whole.
    std::fs::write(&report, "old").expect("write");
    let server = Server::start(&[
        "--backend",
        "rig",
        "--duration-s",
        "0.3",
        "--report",
        report.to_str().expect("utf-8 path"),
    ]);
    let (status, stderr) = server.wait();
    assert!(status.success(), "{status}; stderr:\n{stderr}");
    assert!(stderr.contains("stopped by --duration-s"), "{stderr}");
    assert_eq!(read_report(&report)["stopped_by"], "duration");
    only_the_report_in(dir.path());
}

#[test]
fn idle_timeout_flag_drops_a_silent_client_and_frees_the_slot() {
    let dir = tempfile::tempdir().expect("tempdir");
    let report = dir.path().join("report.json");
    let server = Server::start(&[
        "--backend",
        "rig",
        "--idle-timeout-s",
        "0.3",
        "--report",
        report.to_str().expect("utf-8 path"),
    ]);
    let connected = Instant::now();
    let mut silent = connect(&server.addr);
    let (said, closed) = read_lines(&mut silent, usize::MAX);
    assert!(closed && said.is_empty(), "{said:?}");
    assert!(connected.elapsed() >= Duration::from_millis(300));
    // The slot is free: the next client is served, not told busy.
    let mut next = connect(&server.addr);
    assert!(ask(&mut next, "get_joint_degree").contains("joint"));
    server.signal("INT");
    let (status, stderr) = server.wait();
    assert!(status.success(), "{status}; stderr:\n{stderr}");
    assert!(stderr.contains("idle timeout"), "{stderr}");
    let r = read_report(&report);
    assert_eq!(r["idle_timeout_s"], 0.3, "{r}");
    assert_eq!(r["stats"]["sessions"], 2, "{r}");
    assert_eq!(r["stats"]["refused_busy"], 0, "{r}");
    assert_eq!(
        r["stats"]["session_ends"],
        serde_json::json!(["Idle", "Shutdown"])
    );
}

#[test]
fn a_second_client_is_told_busy() {
    let server = Server::start(&["--backend", "rig"]);
    let mut first = connect(&server.addr);
    assert!(ask(&mut first, "get_joint_degree").contains("joint"));
    let mut second = connect(&server.addr);
    let (said, closed) = read_lines(&mut second, usize::MAX);
    assert!(closed);
    assert_eq!(said.len(), 1, "{said:?}");
    let v: Value = serde_json::from_str(&said[0]).expect("one JSON line");
    assert_eq!(v["command"], "connect");
    assert!(
        v["error"]
            .as_str()
            .is_some_and(|e| e.starts_with("busy: ") && e.contains("silent for 60 s")),
        "{v}"
    );
    assert!(ask(&mut first, "get_joint_degree").contains("joint"));
    server.signal("INT");
    let (status, _) = server.wait();
    assert!(status.success());
}

#[test]
fn help_states_the_loopback_default_and_the_idle_bound() {
    let out = Command::new(env!("CARGO_BIN_EXE_sonotwin"))
        .args(["serve-rm65", "--help"])
        .output()
        .expect("sonotwin runs");
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    assert!(help.contains("[default: 127.0.0.1:8080]"), "{help}");
    assert!(help.contains("--idle-timeout-s"), "{help}");
    assert!(help.contains("[default: 60]"), "{help}");
}

#[test]
fn bad_flags_fail_before_serving() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("a-file");
    std::fs::write(&file, "x").expect("write");
    let under_a_file = file.join("report.json");
    let cases: [(Vec<&str>, &str); 3] = [
        (
            vec!["--report", dir.path().to_str().expect("utf-8")],
            "is a directory",
        ),
        (
            vec!["--report", under_a_file.to_str().expect("utf-8")],
            "is a file, not a folder",
        ),
        (vec!["--idle-timeout-s=-1"], "--idle-timeout-s -1"),
    ];
    for (args, expected) in cases {
        // --duration-s: a server that wrongly starts serving ends, and the test fails, not hangs.
        let out = Command::new(env!("CARGO_BIN_EXE_sonotwin"))
            .args(["serve-rm65", "--addr", "127.0.0.1:0", "--backend", "rig"])
            .args(["--duration-s", "5"])
            .args(&args)
            .output()
            .expect("sonotwin runs");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}");
        assert!(stderr.contains(expected), "{args:?}: {stderr}");
        // Refused before listening: nothing was served.
        assert!(
            !String::from_utf8_lossy(&out.stdout).contains("listening"),
            "{args:?}"
        );
    }
}
