//! Rerun recordings read back with the matching CLI and Python reader (rerun-sdk 0.36.3):
//! `sonotwin run --record` writes every trial's entities on the `sim_time` and `step` timelines
//! with row counts that follow the trial's own record; recording changes no result; safety
//! events are logged; a campaign killed outright leaves a readable file.
//!
//! The CLI comes from `scripts/install_rerun.sh` (CI runs it first). Without it these tests print
//! a loud SKIPPED message and pass, unless `SONOTWIN_REQUIRE_RERUN=1` (set by `.ci/run`), where a
//! missing CLI fails them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use faults::Adversary;
use scenarios::record::{
    record_trial, trial_root, CampaignLayout, RecordRates, RecordTargets, SETPOINT_HZ,
};
use scenarios::scenario::{PolicySpec, Scenario};
use scenarios::trial::CampaignContext;
use serde::Deserialize;

const RERUN_VERSION: &str = "0.36.3";

/// The `rerun` CLI of the right version, or `None` after saying loudly why the test is skipped
/// (a panic instead under `SONOTWIN_REQUIRE_RERUN=1`).
fn rerun_cli() -> Option<PathBuf> {
    let mut candidates: Vec<PathBuf> = Vec::new();
    if let Some(p) = std::env::var_os("SONOTWIN_RERUN") {
        candidates.push(PathBuf::from(p));
    }
    if let Some(home) = std::env::var_os("HOME") {
        candidates.push(
            Path::new(&home)
                .join(".cache/sonotwin")
                .join(format!("rerun-sdk-{RERUN_VERSION}"))
                .join("bin/rerun"),
        );
    }
    candidates.push(PathBuf::from("rerun"));
    for c in candidates {
        let Ok(out) = Command::new(&c).arg("--version").output() else {
            continue;
        };
        if String::from_utf8_lossy(&out.stdout).contains(RERUN_VERSION) {
            return Some(c);
        }
    }
    let missing = format!(
        "the Rerun CLI {RERUN_VERSION} is not installed; run scripts/install_rerun.sh (or set \
         SONOTWIN_RERUN) to read the recordings back"
    );
    if std::env::var("SONOTWIN_REQUIRE_RERUN").as_deref() == Ok("1") {
        panic!("{missing}. SONOTWIN_REQUIRE_RERUN=1: failing instead of skipping");
    }
    eprintln!("\n*** SKIPPED: {missing} ***\n");
    None
}

/// The Python interpreter next to the CLI (the venv's), for `rerun.experimental.RrdReader`.
fn python_of(cli: &Path) -> PathBuf {
    let sibling = cli.with_file_name("python");
    if sibling.is_file() {
        sibling
    } else {
        PathBuf::from("python3")
    }
}

/// `rerun rrd verify`; `footer`: also require the footer (an index the writer adds when it
/// closes the file, which a killed process never writes).
fn verify(cli: &Path, rrd: &Path, footer: bool) {
    let out = Command::new(cli)
        .args([
            "rrd",
            "verify",
            "--check-footers",
            if footer { "true" } else { "false" },
        ])
        .arg(rrd)
        .output()
        .expect("run rerun rrd verify");
    assert!(
        out.status.success(),
        "rerun rrd verify {} failed:\n{}{}",
        rrd.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// What the Python reader finds per entity of the recording store.
#[derive(Debug, Deserialize)]
struct EntitySummary {
    rows: u64,
    static_rows: u64,
    timelines: Vec<String>,
    components: Vec<String>,
    /// Largest `sim_time` of a temporal row, seconds.
    max_sim_time_s: Option<f64>,
}

const SUMMARY_PY: &str = r#"
import json, sys
import pyarrow as pa
import pyarrow.compute as pc
from rerun.experimental import RrdReader

out = {}
for c in RrdReader(sys.argv[1]).stream().to_chunks():
    e = out.setdefault(c.entity_path, {"rows": 0, "static_rows": 0, "timelines": set(),
                                       "components": set(), "max_sim_time_s": None})
    if c.is_static:
        e["static_rows"] += c.num_rows
    else:
        e["rows"] += c.num_rows
    e["timelines"].update(c.timeline_names)
    rb = c.to_record_batch()
    for f in rb.schema:
        comp = (f.metadata or {}).get(b"rerun:component") or (f.metadata or {}).get(b"component")
        if comp:
            e["components"].add(comp.decode())
    if "sim_time" in rb.schema.names and c.num_rows > 0:
        m = pc.max(rb.column("sim_time").cast(pa.int64())).as_py() / 1e9
        e["max_sim_time_s"] = m if e["max_sim_time_s"] is None else max(e["max_sim_time_s"], m)
for e in out.values():
    e["timelines"] = sorted(e["timelines"])
    e["components"] = sorted(e["components"])
print(json.dumps(out))
"#;

fn summarise(cli: &Path, rrd: &Path) -> BTreeMap<String, EntitySummary> {
    let out = Command::new(python_of(cli))
        .arg("-c")
        .arg(SUMMARY_PY)
        .arg(rrd)
        .output()
        .expect("run the Python reader");
    assert!(
        out.status.success(),
        "reading {} with rerun.experimental.RrdReader failed:\n{}",
        rrd.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("reader summary is JSON")
}

fn entity<'a>(s: &'a BTreeMap<String, EntitySummary>, path: &str) -> &'a EntitySummary {
    s.get(path).unwrap_or_else(|| {
        panic!(
            "entity {path} missing; the recording has: {:?}",
            s.keys().collect::<Vec<_>>()
        )
    })
}

fn sonotwin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_sonotwin"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn scenario(file: &str) -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(file);
    Scenario::load(&path).expect("shipped scenario loads")
}

/// Results JSON, the parts these tests compare.
#[derive(Debug, Deserialize, PartialEq)]
struct Results {
    trials: Vec<serde_json::Value>,
}

fn results(path: &Path) -> Results {
    serde_json::from_slice(&std::fs::read(path).expect("results file")).expect("results JSON")
}

fn run_ok(cmd: &mut Command) {
    let out = cmd.output().expect("start sonotwin");
    assert!(
        out.status.success(),
        "sonotwin failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn recorded_campaign_holds_every_trial_on_both_timelines_and_changes_no_result() {
    let Some(cli) = rerun_cli() else { return };
    let dir = tempfile::tempdir().expect("tempdir");
    let rrd = dir.path().join("trials.rrd");
    let recorded = dir.path().join("recorded.json");
    let plain = dir.path().join("plain.json");
    run_ok(
        sonotwin()
            .args(["run", "scenarios/carotid.toml", "--trials", "2", "--quiet"])
            .args([
                "--record".as_ref(),
                rrd.as_os_str(),
                "--out".as_ref(),
                recorded.as_os_str(),
            ]),
    );
    run_ok(
        sonotwin()
            .args([
                "run",
                "scenarios/carotid.toml",
                "--trials",
                "2",
                "--quiet",
                "--out",
            ])
            .arg(&plain),
    );
    // The recorder only reads: the trials' records are identical, bit for bit.
    let (rec, base) = (results(&recorded), results(&plain));
    assert_eq!(rec, base, "recording changed a trial's result");

    verify(&cli, &rrd, true);
    let s = summarise(&cli, &rrd);
    let model = robot_models::KinematicModel::rm65b().expect("model");
    let rates = RecordRates::default();
    for (i, t) in rec.trials.iter().enumerate() {
        let root = format!("/{}", trial_root(i as u32));
        let o = &t["outcome"];
        let steps = o["steps"].as_u64().expect("steps");
        let end_s = o["end_time_s"].as_f64().expect("end_time_s");
        let policy_s = o["policy_time_s"].as_f64().expect("policy_time_s");
        assert!(steps > 10, "trial {i} took {steps} steps");

        // Every temporal entity is on exactly the two timelines.
        for (path, e) in s.iter().filter(|(p, e)| p.starts_with(&root) && e.rows > 0) {
            assert_eq!(e.timelines, ["sim_time", "step"], "{path}");
            let m = e.max_sim_time_s.expect("temporal rows carry sim_time");
            assert!(
                m <= end_s + 1e-6,
                "{path}: row at {m} s after the end {end_s} s"
            );
        }

        // Arm links: the URDF's visual primitives (static) on the link entity, moved by the
        // link's transform at the link rate (no row while a link holds still).
        let pose_rows = end_s * rates.links_hz;
        for l in model.links().iter().filter(|l| !l.visual.is_empty()) {
            let p = format!("{root}/world/arm/{}", l.name);
            let e = entity(&s, &p);
            assert_eq!(e.static_rows, 1, "{p}: its shapes");
            assert!(
                e.components.iter().any(|c| c.starts_with("Capsules3D:")
                    || c.starts_with("Cylinders3D:")
                    || c.starts_with("Boxes3D:")),
                "{p}: {:?}",
                e.components
            );
            assert!(
                e.rows >= 1 && e.rows as f64 <= pose_rows + 2.0,
                "{p}: {} transform rows for {end_s} s at {} Hz",
                e.rows,
                rates.links_hz
            );
        }
        assert_eq!(
            entity(&s, &format!("{root}/world/arm/base_link")).rows,
            1,
            "the base never moves"
        );
        for name in ["Link1", "ft_sensor_body", "probe_body"] {
            let e = entity(&s, &format!("{root}/world/arm/{name}"));
            assert!(
                e.rows as f64 > 0.5 * pose_rows,
                "{name}: {} rows, the arm moves most of the time",
                e.rows
            );
        }
        let probe = entity(&s, &format!("{root}/world/probe"));
        assert!(probe.rows as f64 > 0.5 * pose_rows && probe.rows as f64 <= pose_rows + 2.0);

        // Contact point and force arrow at the link rate, on one entity.
        let contact = entity(&s, &format!("{root}/world/contact"));
        assert!(
            (contact.rows as f64 - pose_rows).abs() <= 2.0,
            "{} contact rows",
            contact.rows
        );
        for c in ["Points3D:positions", "Arrows3D:vectors", "Arrows3D:origins"] {
            assert!(contact.components.iter().any(|x| x == c), "{c}");
        }

        // Anatomy meshes, static, under the phantom's (moving) anatomy frame.
        for a in [
            "skin",
            "carotid_left",
            "carotid_right",
            "jugular_left",
            "jugular_right",
            "vertebra",
            "larynx/thyroid_lobe_left",
            "larynx/thyroid_lobe_right",
            "larynx/thyroid_isthmus",
            "larynx/trachea",
        ] {
            let e = entity(&s, &format!("{root}/world/phantom/anatomy/{a}"));
            assert!(e.static_rows == 1 && e.rows == 0, "{a}");
            assert!(
                e.components.iter().any(|c| c == "Mesh3D:vertex_positions"),
                "{a}: {:?}",
                e.components
            );
        }

        // F/T and contact force at scalars_hz from the first tick; the setpoint at SETPOINT_HZ.
        let samples = end_s * rates.scalars_hz;
        for series in [
            "force/ft/force_n",
            "force/ft/torque_nm",
            "force/contact/force_n",
        ] {
            let e = entity(&s, &format!("{root}/{series}"));
            assert!(
                (e.rows as f64 - samples).abs() <= 3.0,
                "{series}: {} rows for {end_s} s at {} Hz",
                e.rows,
                rates.scalars_hz
            );
            assert!(e.components.iter().any(|c| c == "Scalars:scalars"));
            assert!(
                e.components.iter().any(|c| c == "SeriesLines:names"),
                "{series}: named series"
            );
        }
        let setpoint = entity(&s, &format!("{root}/force/contact/setpoint_n"));
        assert!(
            (setpoint.rows as f64 - end_s * SETPOINT_HZ).abs() <= 2.0,
            "{} setpoint rows for {end_s} s at {SETPOINT_HZ} Hz",
            setpoint.rows
        );

        // One text per decision, one per goal made active; ground truth at truth_hz.
        let decisions = entity(&s, &format!("{root}/log/decisions"));
        let goals = t["goals"].as_array().expect("goals");
        let reached = goals
            .iter()
            .filter(|g| g["reached"].as_bool() == Some(true))
            .count();
        // The active goal is announced at the first step and after each goal reached.
        let goals_activated = (reached + 1).min(goals.len()) as u64;
        assert_eq!(
            decisions.rows,
            steps + goals_activated,
            "decisions + goal changes"
        );
        let truth_rows = policy_s * rates.truth_hz;
        for e in ["goal/distance", "goal/index"] {
            let rows = entity(&s, &format!("{root}/{e}")).rows as f64;
            assert!(
                (rows - truth_rows).abs() <= 2.0,
                "{e}: {rows} rows for {policy_s} s at {} Hz",
                rates.truth_hz
            );
        }
        // The goal pose holds still while its goal is active (a static patient): one row each.
        let goal_poses = entity(&s, &format!("{root}/world/goal")).rows;
        assert_eq!(goal_poses, goals_activated, "goal pose rows");
        assert_eq!(entity(&s, &format!("{root}/log/trial")).rows, 1);
        assert!(!s.contains_key(&format!("{root}/log/safety")), "no events");

        // Images: the expert ignores them, so the recorder renders its own at twin_image_hz.
        let images = entity(&s, &format!("{root}/image/bmode")).rows as f64;
        let expected = (policy_s * rates.twin_image_hz).min(steps as f64);
        assert!(
            (images - expected).abs() <= 2.0,
            "{images} images for {policy_s} s at {} Hz",
            rates.twin_image_hz
        );
        let plane = entity(&s, &format!("{root}/world/probe/image_plane"));
        let textures = (policy_s * rates.texture_hz).min(images).ceil();
        assert!(
            (plane.rows as f64 - (textures + 1.0)).abs() <= 1.0,
            "{} texture rows for {images} images",
            plane.rows
        );
        assert!(plane
            .components
            .iter()
            .any(|c| c == "Mesh3D:albedo_texture_buffer"));
    }
}

#[test]
fn safety_events_are_logged_one_row_each() {
    let Some(cli) = rerun_cli() else { return };
    let mut s = scenario("carotid.toml");
    s.policy = PolicySpec::Adversarial {
        adversary: Adversary::PushIn,
    };
    // As in closed_loop.rs: position-controlled z and a moving patient, so only the monitor
    // stands between the push and the neck; the anatomy moves (rigid motion, swallowing).
    s.disturbances = phantoms::MotionConfig::all_on();
    s.control.preset = controllers::hybrid::ControlPreset::PositionOnly;
    s.episode.max_time_s = 8.0;
    let ctx = CampaignContext::new(&s).expect("context");
    let dir = tempfile::tempdir().expect("tempdir");
    let rrd = dir.path().join("push.rrd");
    let rec = scenarios::record::Recording::open(
        &RecordTargets {
            file: Some(rrd.clone()),
            ..RecordTargets::default()
        },
        &CampaignLayout {
            name: "push-in".into(),
            trials: vec![2],
            camera: None,
        },
        RecordRates::default(),
    )
    .expect("open recording");
    let run = record_trial(&rec, &ctx, &s, 2, s.seed).expect("trial");
    rec.flush().expect("flush");
    drop(rec);
    let events = &run.record.outcome.safety_events;
    assert!(!events.is_empty(), "pushing in trips the monitor");

    verify(&cli, &rrd, true);
    let sum = summarise(&cli, &rrd);
    let safety = entity(&sum, "/trials/2/log/safety");
    assert_eq!(safety.rows, events.len() as u64);
    assert!(safety.components.iter().any(|c| c == "TextLog:level"));
    let last = events.last().expect("an event").time_s;
    assert!((safety.max_sim_time_s.expect("times") - last).abs() < 1e-6);
    // The phantom moves: its anatomy transform has rows, and so has the larynx (swallowing).
    let anatomy = entity(&sum, "/trials/2/world/phantom/anatomy");
    assert!(anatomy.rows > 10, "{} anatomy poses", anatomy.rows);
    assert!(entity(&sum, "/trials/2/world/phantom/anatomy/larynx").rows >= 1);
}

#[test]
fn a_campaign_killed_mid_run_leaves_a_readable_file() {
    let Some(cli) = rerun_cli() else { return };
    let dir = tempfile::tempdir().expect("tempdir");
    let rrd = dir.path().join("killed.rrd");
    let mut child = sonotwin()
        .args([
            "run",
            "scenarios/carotid.toml",
            "--trials",
            "6",
            "--threads",
            "1",
            "--quiet",
        ])
        .arg("--record")
        .arg(&rrd)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start sonotwin");
    // Kill (SIGKILL: no unwinding, no flush) once the file holds a few megabytes: trial 0 is
    // well under way or done, and later trials are still to come.
    let started = Instant::now();
    loop {
        let size = std::fs::metadata(&rrd).map(|m| m.len()).unwrap_or(0);
        if size > 3_000_000 {
            break;
        }
        if let Ok(Some(status)) = child.try_wait() {
            panic!("sonotwin ended ({status}) before it could be killed");
        }
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "the recording never grew"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().expect("kill");
    let status = child.wait().expect("wait");
    assert!(!status.success(), "killed, not finished");

    // Readable as it is (all but the footer), and `rerun rrd optimize` makes a complete file.
    verify(&cli, &rrd, false);
    let fixed = dir.path().join("optimized.rrd");
    let out = Command::new(&cli)
        .args(["rrd", "optimize"])
        .arg(&rrd)
        .arg("-o")
        .arg(&fixed)
        .output()
        .expect("run rerun rrd optimize");
    assert!(
        out.status.success(),
        "rerun rrd optimize: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    verify(&cli, &fixed, true);
    let s = summarise(&cli, &rrd);
    // What reached the file is whole: the F/T series of trial 0 has a row for every tick up to
    // its last sample, and its static scene is there.
    let ft = entity(&s, "/trials/0/force/ft/force_n");
    let last = ft.max_sim_time_s.expect("temporal rows");
    assert!(last > 1.0, "only {last} s of trial 0 reached the file");
    assert!(
        (ft.rows as f64 - last * RecordRates::default().scalars_hz).abs() <= 2.0,
        "{} rows up to {last} s: a hole in the series",
        ft.rows
    );
    entity(&s, "/trials/0/world/phantom/anatomy/skin");
    entity(&s, "/trials/0/world/arm/Link1");
    // The campaign did not get to its last trial.
    assert!(!s.contains_key("/trials/5/log/trial"));
}
