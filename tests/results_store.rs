//! The results store end to end: `sonotwin run --out` and `merge --out` append their runs,
//! `history` and `regress` read them back, `regress` fails on a planted drop and passes on a
//! rerun of the same seed, and two processes appending at once lose nothing.

mod cli_support;

use std::path::Path;
use std::process::{Command, Output};

use cli_support::{sonotwin, succeeds, text};
use scenarios::report::{read_results, summarise_goals, CampaignResults};
use scenarios::store::{ResultsStore, RunFilter};

/// The shipped carotid expert (it reaches both goals), a few trials.
const SCENARIO: &str = "scenarios/carotid.toml";

fn campaign(out: &Path, trials: &str) -> String {
    succeeds(&[
        "run",
        SCENARIO,
        "--quiet",
        "--trials",
        trials,
        "--seed",
        "17",
        "--out",
        out.to_str().expect("utf-8"),
    ])
}

/// Shard `index` of 2 of a 2-trial campaign, written to `out`; its stdout.
fn shard_part(out: &Path, index: u32) -> String {
    succeeds(&[
        "run",
        SCENARIO,
        "--quiet",
        "--trials",
        "2",
        "--shard",
        &format!("{index}/2"),
        "--out",
        out.to_str().expect("utf-8"),
    ])
}

/// Asserts the exit code, showing both streams when it differs; returns (stdout, stderr).
fn exits(out: &Output, code: i32) -> (String, String) {
    let (o, e) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(out.status.code(), Some(code), "{o}{e}");
    (o, e)
}

/// `results` with every goal of every trial unreached, its summaries recomputed: a policy that
/// stopped working.
fn planted_drop(results: &CampaignResults) -> CampaignResults {
    let mut r = results.clone();
    for t in &mut r.trials {
        for g in &mut t.goals {
            g.reached = false;
            g.step = None;
            g.time_s = None;
        }
    }
    let names: Vec<String> = r.goals.iter().map(|g| g.name.clone()).collect();
    r.goals = summarise_goals(&r.trials, &names);
    r
}

#[test]
fn runs_land_in_the_store_and_history_and_regress_read_them_back() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let store_path = d.join("sonotwin-runs.sqlite");
    let store_arg = d.to_str().expect("utf-8");
    let a = d.join("a.json");
    let stdout = campaign(&a, "6");
    assert!(stdout.contains("stored: run #1 of carotid in"), "{stdout}");
    assert!(store_path.is_file(), "the store sits beside --out");
    let b = d.join("b.json");
    assert!(campaign(&b, "6").contains("stored: run #2"));
    let first = read_results(&a).expect("a.json");
    assert!(
        first.goals.iter().all(|g| g.successes > 0),
        "the baseline must be able to drop: {:?}",
        first.goals
    );

    // history reads back what the results files say.
    let json: serde_json::Value =
        serde_json::from_str(&succeeds(&["history", "--store", store_arg, "--json"]))
            .expect("history --json");
    let runs = json.as_array().expect("runs");
    assert_eq!(runs.len(), 2);
    assert_eq!(runs[0]["id"], 1);
    assert_eq!(runs[0]["seed"], 17);
    assert_eq!(runs[0]["trials"], 6);
    assert_eq!(
        runs[0]["scenario_hash"],
        first.scenario_hash.clone().expect("hash")
    );
    assert_eq!(
        runs[0]["goals"],
        serde_json::to_value(&first.goals).expect("goals")
    );
    assert!(
        runs[0]["policy_hash"].is_null(),
        "the expert has no checkpoint"
    );
    assert!(runs[0]["software_version"]
        .as_str()
        .expect("version")
        .starts_with(env!("CARGO_PKG_VERSION")));
    let table = succeeds(&["history", "--store", store_arg, "--scenario", SCENARIO]);
    assert!(table.contains("#1") && table.contains("#2"), "{table}");
    assert!(
        table.contains("first") && table.contains("+0.00"),
        "{table}"
    );

    // A rerun of the same seed is the same campaign: no drop.
    let out = sonotwin(&["regress", "--store", store_arg, "--baseline", "previous"]);
    let (o, _) = exits(&out, 0);
    assert!(o.contains("no significant drop against baseline #1"));

    // A planted drop fails the gate, naming the goals.
    let planted = d.join("planted.json");
    std::fs::write(
        &planted,
        serde_json::to_string(&planted_drop(&first)).expect("json"),
    )
    .expect("write");
    let stdout = succeeds(&[
        "import",
        "--store",
        store_arg,
        planted.to_str().expect("utf-8"),
    ]);
    assert!(stdout.contains("stored: run #3"), "{stdout}");
    let out = sonotwin(&[
        "regress",
        "--store",
        store_arg,
        "--scenario",
        SCENARIO,
        "--baseline",
        "#1",
    ]);
    let (o, e) = exits(&out, 1);
    assert!(o.contains("DROP"), "{o}");
    assert!(
        e.contains("regression: 2 goal(s) dropped significantly against baseline #1"),
        "{e}"
    );
    // Judged against the planted run, the real one is better, not a drop.
    let out = sonotwin(&[
        "regress",
        "--store",
        store_arg,
        "--run",
        "2",
        "--baseline",
        "3",
    ]);
    let (o, _) = exits(&out, 0);
    assert!(o.contains("better"));
}

#[test]
fn a_shard_is_not_stored_and_its_merge_is() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let part = |i: u32| {
        let p = d.join(format!("part{i}.json"));
        let stdout = shard_part(&p, i);
        assert!(!stdout.contains("stored:"), "{stdout}");
        p
    };
    let (p0, p1) = (part(0), part(1));
    assert!(!d.join("sonotwin-runs.sqlite").exists());
    let merged = d.join("merged").join("all.json");
    std::fs::create_dir(d.join("merged")).expect("mkdir");
    let stdout = succeeds(&[
        "merge",
        p0.to_str().expect("utf-8"),
        p1.to_str().expect("utf-8"),
        "--out",
        merged.to_str().expect("utf-8"),
    ]);
    assert!(stdout.contains("stored: run #1"), "{stdout}");
    let store = ResultsStore::open(&d.join("merged/sonotwin-runs.sqlite")).expect("store");
    let runs = store.runs(&RunFilter::default()).expect("runs");
    assert_eq!(runs.len(), 1);
    assert_eq!(runs[0].trials, 2);
    assert_eq!(
        store.results(runs[0].id).expect("results"),
        read_results(&merged).expect("merged")
    );
}

#[test]
fn two_processes_appending_at_once_lose_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let one = d.join("one.json");
    campaign(&one, "2");
    let store_path = d.join("shared.sqlite");
    const EACH: usize = 25;
    let spawn = || {
        let mut args = vec![
            "import".to_string(),
            "--store".into(),
            store_path.display().to_string(),
        ];
        args.extend(std::iter::repeat_n(one.display().to_string(), EACH));
        Command::new(env!("CARGO_BIN_EXE_sonotwin"))
            .args(&args)
            .env_remove("RUST_LOG")
            .output()
    };
    let (a, b) = std::thread::scope(|s| {
        let a = s.spawn(spawn);
        let b = s.spawn(spawn);
        (
            a.join().expect("thread").expect("sonotwin runs"),
            b.join().expect("thread").expect("sonotwin runs"),
        )
    });
    for out in [&a, &b] {
        assert!(out.status.success(), "{}", text(&out.stderr));
    }
    let store = ResultsStore::open(&store_path).expect("store");
    let runs = store.runs(&RunFilter::default()).expect("runs");
    assert_eq!(runs.len(), 2 * EACH, "runs lost");
    let mut ids: Vec<i64> = runs.iter().map(|r| r.id).collect();
    ids.dedup();
    assert_eq!(ids.len(), 2 * EACH);
    let expected = read_results(&one).expect("one.json");
    for r in &runs {
        assert_eq!(r.goals, expected.goals, "run #{}", r.id);
        assert_eq!(store.results(r.id).expect("results"), expected);
    }
}

#[test]
fn a_store_path_that_is_not_a_store_is_refused_before_the_campaign() {
    let dir = tempfile::tempdir().expect("tempdir");
    let notes = dir.path().join("notes.txt");
    let body = "not a database\n".repeat(100);
    std::fs::write(&notes, &body).expect("write");
    let out = sonotwin(&[
        "run",
        SCENARIO,
        "--quiet",
        "--trials",
        "1",
        "--store",
        notes.to_str().expect("utf-8"),
    ]);
    let (o, e) = exits(&out, 1);
    assert!(e.contains("notes.txt"), "{e}");
    assert!(!o.contains("Goal 1"), "a campaign ran:\n{o}");
    assert_eq!(std::fs::read_to_string(&notes).expect("read"), body);
    // Reading a store that is not there names where it looked and creates nothing.
    let missing = dir.path().join("nowhere.sqlite");
    let out = sonotwin(&["history", "--store", missing.to_str().expect("utf-8")]);
    let (_, e) = exits(&out, 1);
    assert!(e.contains("nowhere.sqlite"), "{e}");
    assert!(!missing.exists());
}

/// SHA-256 over each file's length and bytes, in order: what the store promises to keep as the
/// policy hash, computed here independently of it.
fn contents_hash(files: &[&str]) -> String {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    for f in files {
        let bytes = std::fs::read(f).expect("checkpoint file");
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(&bytes);
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn a_learned_policy_run_is_stored_with_its_checkpoints_contents_hash() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("visual.json");
    let stdout = succeeds(&[
        "run",
        "scenarios/carotid_visual.toml",
        "--quiet",
        "--trials",
        "1",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(stdout.contains("stored: run #1"), "{stdout}");
    let store = ResultsStore::open(&dir.path().join("sonotwin-runs.sqlite")).expect("store");
    let runs = store.runs(&RunFilter::default()).expect("runs");
    // The scenario names the checkpoint by its stem: weights and config are both hashed.
    assert_eq!(
        runs[0].policy_hash.as_deref(),
        Some(
            contents_hash(&[
                "checkpoints/visual_carotid.safetensors",
                "checkpoints/visual_carotid.toml"
            ])
            .as_str()
        )
    );
}

#[test]
fn import_refuses_shard_parts_and_regress_refuses_interrupted_runs() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let store_arg = d.join("s.sqlite");
    let store_arg = store_arg.to_str().expect("utf-8");
    let part = d.join("part.json");
    shard_part(&part, 0);
    let whole = d.join("whole.json");
    campaign(&whole, "2");
    // One bad file among good ones: nothing is stored, not even the store file.
    let out = sonotwin(&[
        "import",
        "--store",
        store_arg,
        whole.to_str().expect("utf-8"),
        part.to_str().expect("utf-8"),
    ]);
    let (_, e) = exits(&out, 1);
    assert!(e.contains("part.json") && e.contains("shard"), "{e}");
    assert!(!Path::new(store_arg).exists());
    // A run cut short by Ctrl-C is kept, marked partial, and never judged.
    let mut cut = read_results(&whole).expect("whole.json");
    cut.trials.truncate(1);
    cut.partial = Some(scenarios::results::PartialRun {
        trials_requested: 2,
        trials_finished: 1,
        reason: "interrupted by a signal".into(),
    });
    let cut_path = d.join("cut.json");
    std::fs::write(&cut_path, serde_json::to_string(&cut).expect("json")).expect("write");
    succeeds(&[
        "import",
        "--store",
        store_arg,
        whole.to_str().expect("utf-8"),
        cut_path.to_str().expect("utf-8"),
    ]);
    let out = sonotwin(&["regress", "--store", store_arg, "--baseline", "1"]);
    let (_, e) = exits(&out, 1);
    assert!(e.contains("run #2 is partial"), "{e}");
    let table = succeeds(&["history", "--store", store_arg]);
    assert!(table.contains("1 (partial)"), "{table}");
}
