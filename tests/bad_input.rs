//! Bad input as a user gives it to the built binary (issue 17): the kinematics streams report each
//! bad line in place and go on, joints outside the URDF limits and absurd poses are refused,
//! `compare` refuses runs of different tasks unless forced, `render --goal` numbers goals from 1,
//! and log lines carry no colour codes when stderr is not a terminal.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod cli_support;
use cli_support::{sonotwin, text, typing};

fn json_lines(out: &Output) -> Vec<serde_json::Value> {
    text(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("`{l}` is not JSON: {e}")))
        .collect()
}

#[test]
fn fk_stream_reports_each_bad_line_in_place_and_goes_on() {
    let input = "0,0,0,0,0,0\n1,2,x,4,5,6\n\n# a comment\n400,0,0,0,0,0\n0,10,0,0,0,0\n";
    let out = typing(&["fk"], input);
    let stderr = text(&out.stderr);
    assert!(!out.status.success(), "a bad line must fail the run");
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 4, "one output line per input line: {lines:?}");
    assert!(lines[0]["position_m"].is_array(), "{lines:?}");
    assert_eq!(lines[1]["line"], 2, "{lines:?}");
    assert!(lines[1]["error"].as_str().unwrap().contains("not a number"));
    assert_eq!(lines[2]["line"], 5, "{lines:?}");
    let e = lines[2]["error"].as_str().unwrap();
    assert!(
        e.contains("joint 1") && e.contains("400°") && e.contains("178°"),
        "{e}"
    );
    assert!(
        lines[3]["position_m"].is_array(),
        "the stream goes on: {lines:?}"
    );
    assert!(
        stderr.contains("2 of 4 input line(s) were bad (line 2, 5)"),
        "{stderr}"
    );
    // A clean stream exits zero.
    let out = typing(&["fk"], "0,0,0,0,0,0\n0,10,0,0,0,0\n");
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(json_lines(&out).len(), 2);
}

#[test]
fn fk_of_a_joint_outside_its_limit_fails_naming_joint_value_and_limit() {
    let out = sonotwin(&["fk", "--deg", "400,0,0,0,0,0"]);
    let stderr = text(&out.stderr);
    assert!(!out.status.success(), "{}", text(&out.stdout));
    assert!(
        out.stdout.is_empty(),
        "no pose for it: {}",
        text(&out.stdout)
    );
    assert!(
        stderr.contains("--deg")
            && stderr.contains("joint 1")
            && stderr.contains("400°")
            && stderr.contains("[-178°, 178°]"),
        "{stderr}"
    );
    let out = sonotwin(&["fk", "--deg", "0,0,0,0,0,-361"]);
    assert!(
        text(&out.stderr).contains("joint 6"),
        "{}",
        text(&out.stderr)
    );
    // At the limit is fine.
    let out = sonotwin(&["fk", "--deg", "178,-130,135,-178,128,360"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
}

#[test]
fn ik_refuses_a_seed_outside_the_limits_instead_of_clamping_it() {
    let out = sonotwin(&[
        "ik",
        "--seed-deg",
        "400,0,0,0,0,0",
        "--pose",
        "0.3,0,0.3,3.14159,0,0",
    ]);
    let stderr = text(&out.stderr);
    assert!(!out.status.success(), "{}", text(&out.stdout));
    assert!(out.stdout.is_empty(), "{}", text(&out.stdout));
    assert!(
        stderr.contains("--seed-deg") && stderr.contains("joint 1") && stderr.contains("400°"),
        "{stderr}"
    );
}

#[test]
fn ik_refuses_absurd_poses_as_bad_input_not_unreachable() {
    let out = sonotwin(&["ik", "--pose", "1e308,0,0,0,0,0"]);
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert!(!out.status.success());
    assert!(
        !stdout.contains("unreachable") && !stdout.contains("null"),
        "{stdout}"
    );
    assert!(
        stderr.contains("--pose") && stderr.contains("position x"),
        "{stderr}"
    );
    // Degrees for radians in the rotation vector.
    let out = sonotwin(&["ik", "--pose", "0.3,0,0.3,180,0,0"]);
    assert!(
        text(&out.stderr).contains("full turn"),
        "{}",
        text(&out.stderr)
    );
    // In a stream: an error line in place, the next line still answered.
    let fk = sonotwin(&["fk", "--deg", "0,-36.36,-34.35,0,-109.28,-90"]);
    assert!(fk.status.success(), "{}", text(&fk.stderr));
    let good = text(&fk.stdout);
    let out = typing(&["ik"], &format!("1e308,0,0,0,0,0\n{good}"));
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 2, "{lines:?}");
    assert_eq!(lines[0]["line"], 1);
    assert!(lines[0]["error"].as_str().unwrap().contains("position x"));
    assert!(lines[1]["joints_deg"].is_array(), "{lines:?}");
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("1 of 2 input line(s) were bad"));
}

#[test]
fn an_fk_error_line_piped_into_ik_stays_an_error_line() {
    let fk = typing(&["fk"], "400,0,0,0,0,0\n0,-36.36,-34.35,0,-109.28,-90\n");
    assert!(!fk.status.success());
    let out = typing(&["ik"], &text(&fk.stdout));
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 2, "{lines:?}");
    let e = lines[0]["error"].as_str().unwrap();
    assert!(e.contains("line 1") && e.contains("400°"), "{e}");
    assert!(lines[1]["joints_deg"].is_array(), "{lines:?}");
    assert!(!out.status.success());
}

/// A results file as `sonotwin run` writes it, with no trials (what `compare` reads).
fn results_file(dir: &Path, scenario: &str, task: &str, goals: &[(&str, usize)]) -> PathBuf {
    let goals: Vec<serde_json::Value> = goals
        .iter()
        .enumerate()
        .map(|(i, (name, k))| {
            serde_json::json!({
                "index": i, "name": name, "trials": 20, "successes": k,
                "success_rate": *k as f64 / 20.0, "ci95": [0.0, 1.0],
                "avg_steps": null, "avg_time_s": null,
            })
        })
        .collect();
    let v = serde_json::json!({
        "scenario": scenario, "task": task, "seed": 1, "goals": goals,
        "safety": {
            "max_force_n": 5.0, "p99_force_n": 4.0, "max_torque_nm": 0.1,
            "mean_time_outside_band_s": 0.0, "time_above_warn_s": 0.0, "warn_events": 0,
            "retracts": 0, "stops": 0, "hard_limit_violations": 0,
            "trials_ended_by_safety": 0, "events_by_rule": {},
        },
        "force_hard_limit_n": 12.0, "trials": [], "wall_time_s": 1.0, "sim_time_s": 1.0,
    });
    let path = dir.join(format!("{scenario}.json"));
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    path
}

#[test]
fn compare_refuses_runs_of_different_tasks_unless_forced() {
    let dir = tempfile::tempdir().unwrap();
    let carotid = results_file(
        dir.path(),
        "carotid",
        "carotid",
        &[("bifurcation_transverse", 18), ("longitudinal", 14)],
    );
    let thyroid = results_file(
        dir.path(),
        "thyroid",
        "thyroid",
        &[
            ("lobe_centred_transverse", 20),
            ("cranial_until_disappears", 16),
            ("largest_transverse_section", 15),
            ("longitudinal", 13),
        ],
    );
    let (c, t) = (carotid.to_str().unwrap(), thyroid.to_str().unwrap());
    let out = sonotwin(&["compare", c, t]);
    let stderr = text(&out.stderr);
    assert!(!out.status.success(), "{}", text(&out.stdout));
    assert!(out.stdout.is_empty(), "{}", text(&out.stdout));
    assert!(
        stderr.contains("task Carotid vs Thyroid")
            && stderr.contains("goals [bifurcation_transverse, longitudinal] vs [lobe_centred")
            && stderr.contains("--force"),
        "{stderr}"
    );

    let out = sonotwin(&["compare", c, t, "--force"]);
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let first = stdout.lines().next().unwrap_or_default();
    assert!(
        first.starts_with("warning: ") && first.contains("task Carotid vs Thyroid"),
        "{stdout}"
    );
    // Matched by name: only `longitudinal` is in both; no carotid goal under a thyroid name.
    let row = |label: &str| {
        stdout
            .lines()
            .find(|l| l.starts_with(label))
            .unwrap_or_else(|| panic!("no row {label}: {stdout}"))
            .to_string()
    };
    assert!(row("Goal 1 (bifurcation_transverse)").contains("only in old"));
    assert!(row("Goal 1 (lobe_centred_transverse)").contains("only in new"));
    let l = row("Goal 2→4 (longitudinal)");
    assert!(l.contains("14/20") && l.contains("13/20"), "{l}");

    // As JSON: stdout is the JSON document, the warning on stderr.
    let out = sonotwin(&["compare", c, t, "--force", "--json"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let rows: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(rows.as_array().unwrap().len(), 5, "{rows}");
    assert!(rows[0]["new"].is_null() && rows[0]["change_ci95"].is_null());
    assert!(text(&out.stderr).contains("warning: "));
}

#[test]
fn compare_of_two_scenarios_of_one_task_notes_the_names() {
    let dir = tempfile::tempdir().unwrap();
    let goals = [("bifurcation_transverse", 18), ("longitudinal", 14)];
    let a = results_file(dir.path(), "carotid", "carotid", &goals);
    let b = results_file(dir.path(), "carotid_learned", "carotid", &goals);
    let out = sonotwin(&["compare", a.to_str().unwrap(), b.to_str().unwrap()]);
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        stdout.starts_with("note: scenario \"carotid\"") && stdout.contains("carotid_learned"),
        "{stdout}"
    );
    assert!(stdout.contains("no significant change"), "{stdout}");
    // A renamed goal list of the same task is refused too.
    let c = results_file(
        dir.path(),
        "renamed",
        "carotid",
        &[("bifurcation", 18), ("longitudinal", 14)],
    );
    let out = sonotwin(&["compare", a.to_str().unwrap(), c.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(
        text(&out.stderr).contains(
            "goals [bifurcation_transverse, longitudinal] vs [bifurcation, longitudinal]"
        ),
        "{}",
        text(&out.stderr)
    );
}

#[test]
fn render_numbers_goals_from_one_and_refuses_others_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("img.png");
    for (goal, expect) in [
        ("carotid:0", "goal 0 of carotid: expected 1..=2"),
        ("carotid:9", "goal 9 of carotid: expected 1..=2"),
        ("thyroid:5", "goal 5 of thyroid: expected 1..=4"),
    ] {
        // A subject that does not exist: the goal is refused before the subject is looked for.
        let out = sonotwin(&[
            "render",
            "--subject",
            "no_such_subject",
            "--goal",
            goal,
            "--out",
            png.to_str().unwrap(),
        ]);
        let stderr = text(&out.stderr);
        assert!(!out.status.success(), "{goal}");
        assert!(stderr.contains(expect), "{goal}: {stderr}");
        assert!(!stderr.contains("18446744073709551615"), "{stderr}");
        assert!(!png.exists());
    }
}

#[test]
fn log_lines_carry_no_colour_codes_when_stderr_is_piped() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("tiny.toml");
    std::fs::write(
        &scenario,
        "name = \"tiny\"\ntask = \"carotid\"\ntrials = 1\nseed = 11\nsubjects = \"test\"\n\
         policy = { kind = \"expert\" }\n\n[episode]\nmax_time_s = 0.5\n",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_sonotwin"))
        .args(["run", scenario.to_str().unwrap(), "--quiet"])
        .arg("--out")
        .arg(dir.path().join("r.json"))
        .env("RUST_LOG", "debug")
        .env_remove("NO_COLOR")
        .output()
        .expect("sonotwin runs");
    let stderr = text(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("DEBUG"), "the run logs at debug: {stderr}");
    assert!(
        !stderr.contains("\x1b["),
        "colour codes in piped logs: {stderr:?}"
    );
}
