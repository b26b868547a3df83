//! Acceptance of deployment on the real arm, against the twin served by `sonotwin serve-rm65
//! --scenario` on loopback (its station serves the scanner's frames and the twin's verdicts):
//! `sonotwin run scenarios/carotid_rm65.toml` runs preflight, then its trials through the
//! RealMan driver, one at a time in real time, recording the session.
//!
//! Stated tolerance against the direct twin (`--on-twin`: the same trials and seeds in
//! process): the same goals reached in every trial, and each goal's arrival step within 10 % or
//! 30 steps (1 s at the 30 Hz decision rate) of the direct run's. The driver run is paced by the
//! wall clock, streams at 10 ms and quantises to the protocol's 0.001 units, so the two are not
//! bit-identical.
//!
//! These tests run the loop in real time, so they run one at a time (a second real-time loop
//! on the same two cores would make both late).

mod cli_support;
mod interop_support;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use cli_support::{sonotwin, text};

use serde_json::Value;

static REAL_TIME: Mutex<()> = Mutex::new(());

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The shipped deployment scenario with `from` replaced by `to`, written into `dir`.
fn shipped_with(dir: &Path, name: &str, from: &str, to: &str) -> String {
    let shipped = std::fs::read_to_string(scenario()).unwrap();
    assert!(shipped.contains(from), "the shipped scenario says {from}");
    let path = dir.join(name);
    std::fs::write(&path, shipped.replace(from, to)).unwrap();
    path.display().to_string()
}

fn scenario() -> String {
    repo()
        .join("scenarios/carotid_rm65.toml")
        .display()
        .to_string()
}

/// A running `serve-rm65 --scenario`: the controller's and the station's addresses.
struct Served {
    child: Child,
    addr: String,
    station: String,
}

impl Served {
    fn start(scenario: &str, extra: &[&str], report: &Path) -> Served {
        let mut child = Command::new(env!("CARGO_BIN_EXE_sonotwin"))
            .args([
                "serve-rm65",
                "--scenario",
                scenario,
                "--addr",
                "127.0.0.1:0",
            ])
            .arg("--report")
            .arg(report)
            .args(extra)
            .env_remove("RUST_LOG")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("sonotwin runs");
        let mut lines = BufReader::new(child.stdout.take().expect("stdout")).lines();
        let mut next = |prefix: &str| {
            let line = lines
                .next()
                .expect("serve-rm65 prints its addresses")
                .expect("stdout");
            line.strip_prefix(prefix)
                .unwrap_or_else(|| panic!("unexpected line {line:?}"))
                .to_string()
        };
        let addr = next("serve-rm65: listening on ");
        let station = next("serve-rm65: station on ");
        Served {
            child,
            addr,
            station,
        }
    }

    /// `run SCENARIO` against this twin, recording into `session`, storing nothing.
    fn run_args(&self, scenario: &str, session: &Path) -> Vec<String> {
        let mut args: Vec<String> = vec!["run".into(), scenario.into()];
        args.extend(self.args());
        args.extend([
            "--session".into(),
            session.display().to_string(),
            "--no-store".into(),
        ]);
        args
    }

    fn args(&self) -> [String; 4] {
        [
            "--arm-addr".into(),
            self.addr.clone(),
            "--station".into(),
            self.station.clone(),
        ]
    }

    /// SIGTERM, and the report it writes on the way out.
    fn stop(mut self, report: &Path) -> Value {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let t = Instant::now();
        while self.child.try_wait().expect("wait").is_none() {
            assert!(
                t.elapsed() < Duration::from_secs(30),
                "serve-rm65 did not stop"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        read_json(report)
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn read_json(path: &Path) -> Value {
    let s = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&s).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Validates a results file against `schema/results-v1.json` with the field's `jsonschema`.
fn matches_the_schema(results: &Path) {
    let Some(python) = interop_support::python(&["jsonschema"]) else {
        return;
    };
    let o = Command::new(python)
        .args([
            "-c",
            "import json, sys, jsonschema; jsonschema.validate(json.load(open(sys.argv[2])), json.load(open(sys.argv[1])))",
        ])
        .arg(repo().join("schema/results-v1.json"))
        .arg(results)
        .output()
        .expect("python runs");
    assert!(
        o.status.success(),
        "{}: {}",
        results.display(),
        text(&o.stderr)
    );
}

fn run(args: &[String]) -> std::process::Output {
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    sonotwin(&args)
}

/// `(reached, step)` of every goal of every trial.
fn verdicts(results: &Value) -> Vec<Vec<(bool, Option<u64>)>> {
    results["trials"]
        .as_array()
        .expect("trials")
        .iter()
        .map(|t| {
            t["goals"]
                .as_array()
                .expect("goals")
                .iter()
                .map(|g| (g["reached"].as_bool().expect("reached"), g["step"].as_u64()))
                .collect()
        })
        .collect()
}

fn lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

#[test]
fn a_session_through_the_served_twin_matches_the_direct_twin() {
    let _one = REAL_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let served = Served::start(&scenario(), &[], &dir.path().join("serve.json"));
    let session = dir.path().join("session");
    let out = dir.path().join("deployed.json");
    let mut args: Vec<String> = vec!["run".into(), scenario()];
    args.extend(served.args());
    args.extend([
        "--session".into(),
        session.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--no-store".into(),
    ]);
    let o = run(&args);
    let (stdout, stderr) = (text(&o.stdout), text(&o.stderr));
    assert!(o.status.success(), "{stdout}\n{stderr}");
    // Preflight ran first and passed, every row.
    assert!(
        stderr.contains("link timing") && !stderr.contains("FAIL"),
        "{stderr}"
    );
    // The success table, marked with its judge, and the results JSON.
    assert!(stdout.contains("Goal 2 (longitudinal)"), "{stdout}");
    assert!(
        stdout.contains("goals judged by: the served twin"),
        "{stdout}"
    );
    let deployed = read_json(&out);
    assert_eq!(deployed["trials"].as_array().unwrap().len(), 2);
    assert!(deployed["partial"].is_null(), "{}", deployed["partial"]);
    let d = &deployed["deployment"];
    assert_eq!(d["controller_version"], "RM65-B");
    assert_eq!(d["judge"], "served");
    assert!(d["preflight"]["rows"]
        .as_array()
        .unwrap()
        .iter()
        .all(|r| r["passed"] == true));
    assert_eq!(
        deployed["scenario_hash"].as_str().map(str::len),
        Some(64),
        "{}",
        deployed["scenario_hash"]
    );
    // The results file, deployment included, is what the schema says.
    matches_the_schema(&out);
    // The recorded session: results, every trial's log, frames, stops and record.
    assert_eq!(read_json(&session.join("results.json")), deployed);
    for t in 0..2 {
        let trial = session.join(format!("trial-{t:03}"));
        let log = lines(&trial.join("log.jsonl"));
        let ticks = log.iter().filter(|l| l["kind"] == "tick").count();
        let decisions = log.iter().filter(|l| l["kind"] == "decision").count();
        assert!(
            ticks > 1000 && decisions > 100,
            "{ticks} ticks, {decisions} decisions"
        );
        let frames = std::fs::read_to_string(trial.join("clip/frames.csv")).unwrap();
        assert!(
            frames.lines().count() > 100,
            "{} frame rows",
            frames.lines().count()
        );
        let stops = lines(&trial.join("stops.jsonl"));
        assert!(stops.iter().all(|s| s["judge"] == "served"));
        let shown = stops[0]["frame"].as_str().expect("a stop frame");
        assert!(session.join(shown).is_file(), "{shown}");
        assert!(trial.join("trial.json").is_file());
    }
    // A recorded clip replays as a session's images: a short session on trial 0's clip (random
    // motion, every stop accepted) sees the recorded frames, byte for byte.
    let clip = session.join("trial-000/clip");
    let replay = dir.path().join("replay.toml");
    std::fs::write(
        &replay,
        format!(
            "name = \"carotid_replay\"\ntask = \"carotid\"\ntrials = 1\nseed = 3\nsubjects = [\"s04\"]\n\
             [arm]\ndriver = \"realman\"\naddr = \"127.0.0.1:1\"\napproach_speed_percent = 30\n\
             between_trials = \"continue\"\n[imager]\nkind = \"replay\"\nclip = \"{}\"\n\
             [judge]\nkind = \"record\"\n[policy]\nkind = \"random\"\nstop_probability = 0.0\n\
             [episode]\nmax_time_s = 4.0\n",
            clip.display()
        ),
    )
    .unwrap();
    let replayed = dir.path().join("replayed");
    let o = run(&[
        "run".into(),
        replay.display().to_string(),
        "--arm-addr".into(),
        served.addr.clone(),
        "--session".into(),
        replayed.display().to_string(),
        "--no-store".into(),
    ]);
    assert!(
        o.status.success(),
        "{}\n{}",
        text(&o.stdout),
        text(&o.stderr)
    );
    let seen = replayed.join("trial-000/clip/frames");
    let first = std::fs::read(seen.join("000000.png")).expect("a replayed frame was recorded");
    let recorded: Vec<Vec<u8>> = std::fs::read_dir(clip.join("frames"))
        .unwrap()
        .map(|e| std::fs::read(e.unwrap().path()).unwrap())
        .collect();
    assert!(
        recorded.contains(&first),
        "the replayed session's first frame is one of the clip's"
    );
    // Every trial is also a world-model trajectory, loadable as a dataset.
    let info = cli_support::succeeds(&[
        "dataset",
        "info",
        &session.join("dataset").display().to_string(),
    ]);
    assert!(
        info.lines()
            .any(|l| l.starts_with("total") && l.split_whitespace().nth(1) == Some("2")),
        "{info}"
    );
    served.stop(&dir.path().join("serve.json"));

    // The same trials on the twin in process.
    let direct_out = dir.path().join("direct.json");
    let o = run(&[
        "run".into(),
        scenario(),
        "--on-twin".into(),
        "--quiet".into(),
        "--out".into(),
        direct_out.display().to_string(),
        "--no-store".into(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let direct = read_json(&direct_out);
    let (a, b) = (verdicts(&deployed), verdicts(&direct));
    assert!(
        b.iter().flatten().any(|(reached, _)| *reached),
        "the direct run must reach goals for the comparison to mean anything: {b:?}"
    );
    for (t, (ga, gb)) in a.iter().zip(&b).enumerate() {
        for (k, ((ra, sa), (rb, sb))) in ga.iter().zip(gb).enumerate() {
            assert_eq!(ra, rb, "trial {t} goal {k}: deployed {a:?} vs direct {b:?}");
            if let (Some(sa), Some(sb)) = (sa, sb) {
                let tol = (*sb as f64 * 0.1).max(30.0);
                assert!(
                    (*sa as f64 - *sb as f64).abs() <= tol,
                    "trial {t} goal {k}: step {sa} vs {sb} (tolerance {tol})"
                );
            }
        }
    }
}

#[test]
fn a_link_cut_mid_trial_ends_the_session_safely_and_keeps_what_was_recorded() {
    let _one = REAL_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("serve.json");
    // Preflight takes ~2.5 s and the move to the start ~9 s; the first trial ~20 s after that.
    // The cut at 24 s leaves room for a machine that runs the twin up to ~1.5x slower.
    let served = Served::start(&scenario(), &["--disconnect-after-s", "24"], &report);
    let session = dir.path().join("session");
    let args = served.run_args(&scenario(), &session);
    let started = Instant::now();
    let o = run(&args);
    let (stdout, stderr) = (text(&o.stdout), text(&o.stderr));
    // on_link_loss = "abort": the session ends, non-zero, with the fault named.
    assert!(!o.status.success(), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("link to the controller lost"),
        "the message names the fault:\n{stderr}"
    );
    assert!(
        started.elapsed() < Duration::from_secs(40),
        "it stopped at the cut"
    );
    let results = read_json(&session.join("results.json"));
    let partial = &results["partial"];
    assert!(
        partial["reason"]
            .as_str()
            .unwrap()
            .contains("link to the controller lost"),
        "{partial}"
    );
    assert_eq!(partial["trials_finished"], 1, "{partial}");
    // The trial cut short is recorded, ended by the lost arm, with nothing before the cut lost:
    // the log runs to within a second (the flush period) of the loop's end.
    let trial = &results["trials"][0];
    let end = trial["outcome"]["end"].to_string();
    assert!(end.contains("arm") || end.contains("Safety"), "{end}");
    let end_s = trial["outcome"]["end_time_s"].as_f64().unwrap();
    assert!(end_s > 2.0, "the cut came mid-trial: {end_s} s");
    let log = lines(&session.join("trial-000/log.jsonl"));
    let ticks: Vec<f64> = log
        .iter()
        .filter(|l| l["kind"] == "tick")
        .filter_map(|l| l["t"].as_f64())
        .collect();
    let (first, last) = (ticks[0], *ticks.last().unwrap());
    assert!(
        last - first >= end_s - 1.0,
        "log spans {:.2} s of a {end_s:.2} s trial",
        last - first
    );
    assert!(
        !session.join("trial-001").exists(),
        "no trial after the cut"
    );
    // The arm is left in a safe state: the controller holds the last target, the force on the
    // sensor (probe weight and contact) below the warn level plus the weight.
    let served_report = served.stop(&report);
    let f = served_report["final_force_n"]
        .as_array()
        .expect("final force")
        .iter()
        .take(3)
        .map(|v| v.as_f64().unwrap().powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(f < 8.0 + 4.0, "{f} N on the sensor after the cut");
}

/// Preflight against a served twin set up wrong: the failing row is named, and `run` refuses
/// to move.
#[test]
fn preflight_fails_naming_the_row_on_a_wrong_payload_an_unreachable_placement_and_a_jittery_link() {
    let _one = REAL_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    // A placement 1.5 m from the base: out of the RM65-B's 0.61 m reach.
    let far = dir.path().join("far.toml");
    let text_in = std::fs::read_to_string(scenario()).unwrap();
    std::fs::write(
        &far,
        format!("{text_in}\n[placement]\norigin_m = [1.5, -0.08, 0.07]\n"),
    )
    .unwrap();
    let far = far.display().to_string();
    let cases: [(&str, &[&str], &str, &str); 3] = [
        ("payload", &["--payload-kg", "0.9"], "payload", "0.900 kg"),
        ("placement", &[], "reach", "unreachable"),
        (
            "jitter",
            &[
                "--latency-ms",
                "20",
                "--jitter-ms",
                "15",
                "--fault-seed",
                "7",
            ],
            "link timing",
            "round trip",
        ),
    ];
    for (case, flags, row, measured) in cases {
        let file = if case == "placement" {
            far.clone()
        } else {
            scenario()
        };
        let served = Served::start(&file, flags, &dir.path().join(format!("{case}.json")));
        let mut args: Vec<String> = vec!["preflight".into(), "--scenario".into(), file.clone()];
        args.extend(served.args());
        let o = run(&args);
        let (stdout, stderr) = (text(&o.stdout), text(&o.stderr));
        assert!(!o.status.success(), "{case}: preflight passed:\n{stdout}");
        let failed: Vec<&str> = stdout.lines().filter(|l| l.contains("FAIL")).collect();
        assert_eq!(failed.len(), 1, "{case}: exactly one row fails:\n{stdout}");
        assert!(
            failed[0].starts_with(row) && failed[0].contains(measured),
            "{case}: {failed:?}"
        );
        assert!(
            stderr.contains(&format!("preflight failed: {row}")),
            "{case}: {stderr}"
        );
        if case == "payload" {
            // `run` runs preflight first and refuses to start: no trial is recorded.
            let session = dir.path().join("refused");
            let mut args: Vec<String> = vec!["run".into(), file.clone()];
            args.extend(served.args());
            args.extend([
                "--session".into(),
                session.display().to_string(),
                "--no-store".into(),
            ]);
            let o = run(&args);
            assert!(!o.status.success());
            assert!(
                text(&o.stderr).contains("preflight failed (payload); nothing moved"),
                "{}",
                text(&o.stderr)
            );
            assert!(!session.join("trial-000").exists());
            let r = read_json(&session.join("results.json"));
            assert_eq!(r["trials"].as_array().unwrap().len(), 0);
        }
    }
}

/// `sonotwin ARGS` with `stdin` typed in.
fn run_typing(args: &[String], stdin: &str) -> std::process::Output {
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    cli_support::typing(&args, stdin)
}

/// A random policy that stops often, judged by `judge`: one short trial.
fn judged_scenario(dir: &Path, judge: &str) -> String {
    let path = dir.join(format!("{judge}.toml"));
    std::fs::write(
        &path,
        format!(
            "name = \"carotid_{judge}\"\ntask = \"carotid\"\ntrials = 1\nseed = 11\nsubjects = [\"s04\"]\n\
             [arm]\ndriver = \"realman\"\naddr = \"127.0.0.1:1\"\nstation = \"127.0.0.1:1\"\n\
             approach_speed_percent = 30\nbetween_trials = \"continue\"\n\
             [imager]\nkind = \"served\"\n[judge]\nkind = \"{judge}\"\n\
             [policy]\nkind = \"random\"\nstop_probability = 0.2\n\
             [episode]\nmax_time_s = 10.0\n"
        ),
    )
    .unwrap();
    path.display().to_string()
}

#[test]
fn the_operator_judges_at_the_terminal_and_a_recorded_session_is_labelled_afterwards() {
    let _one = REAL_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let operator = judged_scenario(dir.path(), "operator");
    let served = Served::start(&operator, &[], &dir.path().join("serve.json"));
    // The operator rejects the first stop: a premature stop ends the trial, nothing reached.
    let session = dir.path().join("operator-session");
    let rrd = dir.path().join("operator.rrd");
    let mut args: Vec<String> = vec!["run".into(), operator];
    args.extend(served.args());
    args.extend([
        "--session".into(),
        session.display().to_string(),
        "--no-store".into(),
        "--record".into(),
        rrd.display().to_string(),
    ]);
    let o = run_typing(&args, "maybe\nn\n");
    let (stdout, stderr) = (text(&o.stdout), text(&o.stderr));
    assert!(o.status.success(), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("is the goal plane in view? [y/n]"),
        "{stderr}"
    );
    assert!(stderr.contains("\"maybe\": answer y or n"), "{stderr}");
    assert!(
        stdout.contains("goals judged by: the operator at each stop"),
        "{stdout}"
    );
    // With --record the trial also went to Rerun (an RRD file: its magic, and more than a
    // header; tests/record_rrd.rs reads recordings back with the Rerun CLI).
    let bytes = std::fs::read(&rrd).expect("the recording");
    assert!(
        bytes.starts_with(b"RRF2") && bytes.len() > 10_000,
        "{} bytes",
        bytes.len()
    );
    assert!(
        stdout.contains(&format!("recording: {}", rrd.display())),
        "{stdout}"
    );
    let stops = lines(&session.join("trial-000/stops.jsonl"));
    assert_eq!(stops.len(), 1, "{stops:?}");
    assert_eq!(
        (&stops[0]["judge"], &stops[0]["reached"]),
        (&"operator".into(), &false.into())
    );
    let shown = session.join(stops[0]["frame"].as_str().expect("the frame shown"));
    assert!(shown.is_file(), "{}", shown.display());
    let r = read_json(&session.join("results.json"));
    assert!(r["trials"][0]["goals"]
        .as_array()
        .unwrap()
        .iter()
        .all(|g| g["reached"] == false));
    // A verdict without a distance (null) still reads back and validates.
    matches_the_schema(&session.join("results.json"));

    // Recorded: every stop accepted (two stops finish the carotid protocol), labelled later.
    let record = judged_scenario(dir.path(), "record");
    let session = dir.path().join("record-session");
    let args = served.run_args(&record, &session);
    let o = run(&args);
    assert!(
        o.status.success(),
        "{}\n{}",
        text(&o.stdout),
        text(&o.stderr)
    );
    let r = read_json(&session.join("results.json"));
    assert_eq!(r["deployment"]["judge"], "record");
    let outcome = &r["trials"][0]["outcome"];
    assert!(
        r["trials"][0]["goals"]
            .as_array()
            .unwrap()
            .iter()
            .all(|g| g["reached"] == true),
        "every stop accepted, so both goals: {} after {} stops, safety events {}",
        outcome["end"],
        outcome["stops"],
        outcome["safety_events"]
    );
    assert_eq!(lines(&session.join("trial-000/stops.jsonl")).len(), 2);
    // The labeller confirms goal 1 and rejects goal 2.
    let o = run_typing(&["label".into(), session.display().to_string()], "y\nn\n");
    let stdout = text(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", text(&o.stderr));
    assert!(
        stdout.contains("goals judged by: operator (labelled)"),
        "{stdout}"
    );
    let labelled = read_json(&session.join("results-labelled.json"));
    let rates: Vec<f64> = labelled["goals"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g["success_rate"].as_f64().unwrap())
        .collect();
    assert_eq!(rates, vec![1.0, 0.0]);
    assert_eq!(
        read_json(&session.join("labels.json"))
            .as_array()
            .unwrap()
            .len(),
        2
    );
    matches_the_schema(&session.join("results-labelled.json"));
    // Input that ends before every stop is labelled writes nothing new.
    std::fs::remove_file(session.join("labels.json")).unwrap();
    let o = run_typing(&["label".into(), session.display().to_string()], "y\n");
    assert!(!o.status.success());
    assert!(!session.join("labels.json").exists());
}

#[test]
fn bad_deployment_input_is_refused_before_anything_moves() {
    let dir = tempfile::tempdir().unwrap();
    let refused = |args: &[&str], want: &str| {
        let o = sonotwin(args);
        let err = text(&o.stderr);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(err.contains(want), "{args:?}: {err}");
    };
    let s = scenario();
    refused(
        &["run", &s, "--baselines"],
        "--baselines / --with does not apply",
    );
    refused(&["run", &s, "--shard", "0/2"], "--shard does not apply");
    refused(
        &["run", "scenarios/carotid.toml", "--session", "x"],
        "--session records a run on a real arm",
    );
    refused(
        &["run", "scenarios/carotid.toml", "--arm-addr", "127.0.0.1:1"],
        "runs on the twin",
    );
    // A session folder that holds something is never written over.
    let used = dir.path().join("used");
    std::fs::create_dir(&used).unwrap();
    std::fs::write(used.join("notes.txt"), "mine").unwrap();
    let used_arg = used.display().to_string();
    refused(
        &[
            "run",
            &s,
            "--arm-addr",
            "127.0.0.1:1",
            "--session",
            &used_arg,
        ],
        "sessions are never written over",
    );
    assert_eq!(
        std::fs::read_to_string(used.join("notes.txt")).unwrap(),
        "mine"
    );
    // Nobody listening: the address is named, and no session folder is left behind.
    let fresh = dir.path().join("fresh");
    let fresh_arg = fresh.display().to_string();
    refused(
        &[
            "run",
            &s,
            "--arm-addr",
            "127.0.0.1:1",
            "--session",
            &fresh_arg,
        ],
        "[arm] addr = \"127.0.0.1:1\"",
    );
    assert!(!fresh.exists());
    refused(
        &["preflight", "--scenario", &s, "--arm-addr", "127.0.0.1:1"],
        "cannot connect to 127.0.0.1:1",
    );
}

#[test]
fn a_safety_stop_leaves_the_arm_stopped_until_the_operator_decides() {
    let _one = REAL_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    // The shipped scenario, waiting for the operator after a safety stop.
    let wait = shipped_with(
        dir.path(),
        "wait.toml",
        "after_safety_stop = \"continue\"",
        "after_safety_stop = \"wait\"",
    );
    // The controller reports a system error 18 s after connecting: early in trial 0.
    let report = dir.path().join("serve.json");
    let served = Served::start(&wait, &["--error-after-s", "18"], &report);
    let session = dir.path().join("session");
    let args = served.run_args(&wait, &session);
    let o = run_typing(&args, "later\nabort\n");
    let stderr = text(&o.stderr);
    assert!(!o.status.success(), "{stderr}");
    assert!(
        stderr.contains("trial 0 ended on a safety stop") && stderr.contains("the arm is stopped"),
        "{stderr}"
    );
    assert_eq!(
        stderr.matches("type \"resume\" to go on").count(),
        2,
        "asked until it got an answer it knows:\n{stderr}"
    );
    let results = read_json(&session.join("results.json"));
    let reason = results["partial"]["reason"].as_str().unwrap().to_string();
    assert!(
        reason.contains("safety stop") && reason.contains("session ended"),
        "{reason}"
    );
    assert!(!session.join("trial-001").exists());
    // On the controller: the loop's stop, and no motion command after it (trial 0's approach
    // was two joint moves and one line).
    let served_report = served.stop(&report);
    let s = &served_report["served"];
    assert_eq!(s["stops"], serde_json::json!(["Emergency"]), "{s}");
    assert_eq!(s["movej_goals_rad"].as_array().unwrap().len(), 2, "{s}");
    assert_eq!(s["movel_goals"], 1, "{s}");
}

#[test]
fn with_on_link_loss_reconnect_the_session_connects_again_and_goes_on() {
    let _one = REAL_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let file = shipped_with(
        dir.path(),
        "reconnect.toml",
        "on_link_loss = \"abort\"",
        "on_link_loss = \"reconnect\"",
    );
    // Every connection is cut 18 s after it was made: a few seconds into each trial.
    let served = Served::start(
        &file,
        &["--disconnect-after-s", "18"],
        &dir.path().join("serve.json"),
    );
    let session = dir.path().join("session");
    let args = served.run_args(&file, &session);
    let o = run(&args);
    let stderr = text(&o.stderr);
    assert!(
        stderr.contains("reconnecting (on_link_loss = \"reconnect\")"),
        "{stderr}"
    );
    // The cut left the probe on the skin: it backs off before preflight checks the sensor in
    // free air.
    assert!(
        stderr.contains("preflight after reconnecting (the probe backed off 30 mm first)"),
        "{stderr}"
    );
    // Both trials ran, each cut short by its connection's cut; the last cut ends the session.
    let results = read_json(&session.join("results.json"));
    let trials = results["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 2, "{}", results["partial"]);
    for t in trials {
        let end = t["outcome"]["end"].to_string();
        assert!(end.contains("link lost") || end.contains("arm"), "{end}");
    }
    assert!(!o.status.success());
    assert!(session.join("trial-001/log.jsonl").is_file());
}
