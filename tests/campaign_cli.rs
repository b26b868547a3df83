//! `sonotwin run` as a user runs it: `--check` decides the exit code, and a campaign's records do
//! not depend on `--threads`.

use std::path::{Path, PathBuf};

mod cli_support;
use cli_support::{sonotwin, text};

/// A two-trial carotid campaign of short trials (2.6 s of simulated time each).
fn tiny_scenario(dir: &Path, name: &str, policy: &str, pass: &str) -> PathBuf {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(
        &path,
        format!(
            "name = \"{name}\"\ntask = \"carotid\"\ntrials = 2\nseed = 11\nsubjects = \"test\"\n\
             policy = {policy}\n\n[episode]\nmax_time_s = 1.0\n\n[pass]\n{pass}\n"
        ),
    )
    .unwrap();
    path
}

#[test]
fn check_exits_zero_when_every_threshold_passes() {
    let dir = tempfile::tempdir().unwrap();
    let s = tiny_scenario(
        dir.path(),
        "passes",
        "{ kind = \"expert\" }",
        "goal_success_min = [0.0, 0.0]\nmax_force_n = 0.0   # the hard limit",
    );
    let out = sonotwin(&["run", s.to_str().unwrap(), "--check", "--quiet"]);
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("check: all thresholds pass"), "{stdout}");
    assert!(!stderr.contains("check failed"), "{stderr}");
    // Without --check the same run exits zero too, and says nothing about thresholds.
    let out = sonotwin(&["run", s.to_str().unwrap(), "--quiet"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(!text(&out.stdout).contains("check:"));
}

#[test]
fn check_exits_non_zero_and_names_each_failed_threshold() {
    let dir = tempfile::tempdir().unwrap();
    // A policy that never stops reaches no goal (a goal counts when the policy stops at it), and
    // the probe in contact at the 4 N setpoint is above a 0.5 N force threshold.
    let s = tiny_scenario(
        dir.path(),
        "fails",
        "{ kind = \"adversarial\", adversary = \"never_stop\" }",
        "goal_success_min = [0.5]\nmax_force_n = 0.5",
    );
    let out = sonotwin(&["run", s.to_str().unwrap(), "--check", "--quiet"]);
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert!(!out.status.success(), "{stdout}\n{stderr}");
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains(
            "check failed: goal 1 (bifurcation_transverse) success rate 0.000 < required 0.500"
        ),
        "{stderr}"
    );
    assert!(
        stderr.contains("check failed: max contact force") && stderr.contains("> allowed 0.50 N"),
        "{stderr}"
    );
    assert!(stderr.contains("threshold(s) failed"), "{stderr}");
    assert!(!stdout.contains("all thresholds pass"), "{stdout}");
    // The same failing campaign without --check is not an error.
    let out = sonotwin(&["run", s.to_str().unwrap(), "--quiet"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
}

/// Runs `scenario` (shipped, under `scenarios/`) for `trials` trials with 1 and with 2 worker
/// threads and compares the results files. Only `wall_time_s`, the campaign's wall-clock
/// duration, may differ: trial records have no wall-clock field (their times are the twin's
/// simulated clock; only link-fault trials through the protocol server run on the wall clock,
/// and they run one at a time whatever `--threads` says).
fn same_records_whatever_the_thread_count(scenario: &str, trials: u32) {
    let dir = tempfile::tempdir().unwrap();
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(scenario);
    let run = |threads: u32| -> serde_json::Value {
        let out = dir.path().join(format!("t{threads}.json"));
        let o = sonotwin(&[
            "run",
            path.to_str().unwrap(),
            "--trials",
            &trials.to_string(),
            "--threads",
            &threads.to_string(),
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(
            o.status.success(),
            "{scenario} --threads {threads}: {}",
            text(&o.stderr)
        );
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap()
    };
    let (mut one, mut two) = (run(1), run(2));
    let records = |v: &serde_json::Value| v["trials"].as_array().expect("trials").clone();
    let (a, b) = (records(&one), records(&two));
    assert_eq!(a.len(), trials as usize);
    assert_eq!(b.len(), trials as usize);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x["trial"], y["trial"]);
        assert!(
            x == y,
            "{scenario}: trial {} differs between --threads 1 and 2:\n{x:#}\n---\n{y:#}",
            x["trial"]
        );
        assert!(
            x["safety"]["wall_clock"] != true,
            "{scenario}: a wall-clock trial"
        );
    }
    for v in [&mut one, &mut two] {
        let o = v.as_object_mut().unwrap();
        assert!(o.remove("wall_time_s").is_some());
    }
    assert_eq!(one, two, "{scenario}: the summaries differ");
}

/// Faults of every class, disturbances on, the noisy expert: the campaign's random streams.
#[test]
fn a_fault_campaign_gives_the_same_records_whatever_the_thread_count() {
    same_records_whatever_the_thread_count("safety_mixed.toml", 6);
}

/// The learned visual policy (libtorch in every trial, in parallel).
#[test]
fn a_learned_policy_campaign_gives_the_same_records_whatever_the_thread_count() {
    same_records_whatever_the_thread_count("carotid_visual.toml", 4);
}

/// A suite (`[[member]]` tables over scenario files): `--check` judges every member and the
/// suite's own trial count, and names the member that failed.
#[test]
fn a_suite_checks_every_member_and_its_trial_count() {
    let dir = tempfile::tempdir().unwrap();
    tiny_scenario(
        dir.path(),
        "base",
        "{ kind = \"expert\" }",
        "goal_success_min = [0.0, 0.0]",
    );
    let suite = |min_trials: u32, second_min: f64| {
        let path = dir
            .path()
            .join(format!("suite_{min_trials}_{second_min}.toml"));
        std::fs::write(
            &path,
            format!(
                "name = \"tiny_suite\"\n[suite]\nmin_trials = {min_trials}\n\n\
                 [[member]]\nscenario = \"base.toml\"\n\n\
                 [[member]]\nscenario = \"base.toml\"\nname = \"pushy\"\ntrials = 3\n\
                 policy = {{ kind = \"adversarial\", adversary = \"push_in\" }}\n\
                 [member.pass]\ngoal_success_min = [{second_min}, 0.0]\n"
            ),
        )
        .unwrap();
        path
    };
    let out_json = dir.path().join("suite.json");
    let ok = suite(5, 0.0);
    let out = sonotwin(&[
        "run",
        ok.to_str().unwrap(),
        "--check",
        "--quiet",
        "--out",
        out_json.to_str().unwrap(),
    ]);
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("tiny_suite: 5 trials"), "{stdout}");
    assert!(stdout.contains("check: all thresholds pass"), "{stdout}");
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out_json).unwrap()).unwrap();
    let members = results["members"].as_array().expect("members");
    assert_eq!(members.len(), 2);
    assert_eq!(members[1]["scenario"], "pushy");
    assert_eq!(members[1]["trials"].as_array().unwrap().len(), 3);

    // A member's threshold and the suite's own trial count fail by name.
    let bad = suite(6, 0.5);
    let out = sonotwin(&["run", bad.to_str().unwrap(), "--check", "--quiet"]);
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("check failed: pushy: goal 1"), "{stderr}");
    assert!(
        stderr.contains("5 trials ran, the suite requires at least 6"),
        "{stderr}"
    );
    assert!(!stderr.contains("check failed: base:"), "{stderr}");
}
