//! Sharded campaigns through the CLI, without a batch system: `run --shard I/N` (and the batch
//! system's task index in the environment), `merge`, and `slurm`'s files. The merged results must
//! equal the single-process run's, record for record and summary for summary (wall time aside).

mod cli_support;

use std::path::Path;
use std::process::Command;

use cli_support::{sonotwin, text};
use scenarios::report::{read_results, CampaignResults};

const SCENARIO: &str = "scenarios/carotid.toml";
const TRIALS: &str = "12";

/// `r` with its wall time zeroed: the only field a merge may not reproduce.
fn timeless(mut r: CampaignResults) -> CampaignResults {
    r.wall_time_s = 0.0;
    r
}

fn run_ok(args: &[&str]) -> String {
    let out = sonotwin(args);
    assert!(
        out.status.success(),
        "sonotwin {args:?} failed:\n{}{}",
        text(&out.stdout),
        text(&out.stderr)
    );
    text(&out.stdout) + &text(&out.stderr)
}

/// `sonotwin ARGS`, which must fail: its stderr.
fn refused(args: &[&str]) -> String {
    let out = sonotwin(args);
    assert!(!out.status.success(), "sonotwin {args:?} succeeded");
    text(&out.stderr)
}

fn path(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

#[test]
fn shards_merged_equal_the_single_run_and_a_missing_shard_is_rerun_by_the_printed_command() {
    let dir = tempfile::tempdir().unwrap();
    let single = dir.path().join("single.json");
    run_ok(&[
        "run",
        SCENARIO,
        "--trials",
        TRIALS,
        "--quiet",
        "--out",
        path(&single),
    ]);
    let parts = dir.path().join("parts");
    std::fs::create_dir(&parts).unwrap();
    // Shards 0 and 2 by flag, shard 1 by a Slurm array's environment; one thread and two, so
    // the records cannot depend on the thread count either.
    for (i, threads) in [(0, "1"), (2, "2")] {
        let out = parts.join(format!("shard-{i}.json"));
        let said = run_ok(&[
            "run",
            SCENARIO,
            "--trials",
            TRIALS,
            "--shard",
            &format!("{i}/3"),
            "--threads",
            threads,
            "--quiet",
            "--out",
            path(&out),
        ]);
        assert!(said.contains(&format!("shard {i}/3: trials")), "{said}");
    }
    let merged = dir.path().join("merged.json");
    // Shard 1 missing: the merge names it and prints the command that reruns it.
    let err = refused(&["merge", path(&parts), "--out", path(&merged)]);
    assert!(
        err.contains("4 of the campaign's 12 trials are in no part"),
        "{err}"
    );
    assert!(err.contains("shard 1/3 (trials 4..8): 4 missing"), "{err}");
    assert!(
        !merged.exists(),
        "a failed merge wrote {}",
        merged.display()
    );
    let command = err
        .lines()
        .map(str::trim)
        .find(|l| l.starts_with("sonotwin run "))
        .unwrap_or_else(|| panic!("no rerun command in:\n{err}"))
        .to_string();
    assert!(
        command.contains("--shard 1/3") && command.contains("--seed 2026"),
        "{command}"
    );
    // Run exactly that command, as a user pastes it, inside a Slurm array task's environment
    // that says otherwise: the printed --shard wins over the environment.
    let rerun = Command::new("sh")
        .arg("-c")
        .arg(command.replacen("sonotwin", env!("CARGO_BIN_EXE_sonotwin"), 1) + " --quiet")
        .env("SLURM_ARRAY_TASK_ID", "0")
        .env("SLURM_ARRAY_TASK_COUNT", "3")
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    assert!(rerun.status.success(), "{command}: {}", text(&rerun.stderr));
    let said = run_ok(&["merge", path(&parts), "--out", path(&merged)]);
    assert!(
        said.contains("merged 3 parts of 3 shard(s): 12 trials"),
        "{said}"
    );
    assert!(said.contains("Goal 1 (bifurcation_transverse)"), "{said}");
    let single = read_results(&single).unwrap();
    let merged = read_results(&merged).unwrap();
    assert_eq!(single.trials.len(), 12);
    assert!(single.scenario_hash.is_some() && single.shard.is_none());
    assert_eq!(timeless(merged), timeless(single));
}

#[test]
fn the_batch_systems_task_index_selects_the_shard_and_the_run_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("by-env.json");
    let out = Command::new(env!("CARGO_BIN_EXE_sonotwin"))
        .args([
            "run",
            SCENARIO,
            "--trials",
            "6",
            "--quiet",
            "--out",
            path(&a),
        ])
        .env("SLURM_ARRAY_TASK_ID", "3")
        .env("SLURM_ARRAY_TASK_MIN", "1")
        .env("SLURM_ARRAY_TASK_MAX", "3")
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let err = text(&out.stderr);
    assert!(
        err.contains(
            "shard 2/3 from SLURM_ARRAY_TASK_ID=3, SLURM_ARRAY_TASK_MIN=1, SLURM_ARRAY_TASK_MAX=3"
        ),
        "{err}"
    );
    let by_env = read_results(&a).unwrap();
    let part = by_env.shard.clone().expect("a shard part");
    assert_eq!(
        (part.index, part.count, part.first_trial, part.end_trial),
        (2, 3, 4, 6)
    );
    assert_eq!(
        by_env.trials.iter().map(|t| t.trial).collect::<Vec<_>>(),
        vec![4, 5]
    );
    // The same shard by flag is the same file, wall time aside.
    let b = dir.path().join("by-flag.json");
    run_ok(&[
        "run",
        SCENARIO,
        "--trials",
        "6",
        "--shard",
        "2/3",
        "--quiet",
        "--out",
        path(&b),
    ]);
    assert_eq!(timeless(read_results(&b).unwrap()), timeless(by_env));
    // An index without a count is refused before any trial runs, naming what to set.
    let out = Command::new(env!("CARGO_BIN_EXE_sonotwin"))
        .args(["run", SCENARIO, "--trials", "6", "--quiet"])
        .env("JOB_COMPLETION_INDEX", "1")
        .env_remove("SONOTWIN_SHARD_COUNT")
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        text(&out.stderr).contains("set SONOTWIN_SHARD_COUNT"),
        "{}",
        text(&out.stderr)
    );
}

#[test]
fn bad_shards_and_bad_merges_are_refused_with_what_was_expected() {
    let dir = tempfile::tempdir().unwrap();
    for (shard, expected) in [
        ("3/3", "--shard = 3/3: the index must be below the count"),
        ("1/x", "--shard = \"1/x\": expected I/N"),
        ("0/7", "7 shards for 6 trials"),
    ] {
        let err = refused(&[
            "run", SCENARIO, "--trials", "6", "--shard", shard, "--quiet",
        ]);
        assert!(err.contains(expected), "{shard}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    let p0 = dir.path().join("p0.json");
    let p1 = dir.path().join("p1.json");
    run_ok(&[
        "run",
        SCENARIO,
        "--trials",
        "4",
        "--shard",
        "0/2",
        "--quiet",
        "--out",
        path(&p0),
    ]);
    run_ok(&[
        "run",
        SCENARIO,
        "--trials",
        "4",
        "--shard",
        "1/2",
        "--seed",
        "7",
        "--quiet",
        "--out",
        path(&p1),
    ]);
    let err = refused(&["merge", path(&p0), path(&p1)]);
    assert!(err.contains("the seed is 7, but"), "{err}");
    assert!(err.contains("p1.json") && err.contains("p0.json"), "{err}");
    // --out over a part would lose it.
    let before = std::fs::read(&p0).unwrap();
    let err = refused(&["merge", path(&p0), "--out", path(&p0)]);
    assert!(err.contains("is one of the parts"), "{err}");
    assert_eq!(std::fs::read(&p0).unwrap(), before);
    // A whole campaign is not a part.
    let whole = dir.path().join("whole.json");
    run_ok(&[
        "run",
        SCENARIO,
        "--trials",
        "2",
        "--quiet",
        "--out",
        path(&whole),
    ]);
    let out = sonotwin(&["merge", path(&whole)]);
    assert!(text(&out.stderr).contains("holds a whole campaign, not a shard"));
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let err = refused(&["merge", path(&empty)]);
    assert!(err.contains("no part files in"), "{err}");
}

#[test]
fn slurm_writes_the_array_the_merge_job_and_an_indexed_job_and_keeps_what_was_there() {
    let dir = tempfile::tempdir().unwrap();
    let job = dir.path().join("job");
    let said = run_ok(&[
        "slurm",
        SCENARIO,
        "--trials",
        "200",
        "--tasks",
        "4",
        "--partition",
        "debug",
        "--time",
        "00:30:00",
        "--dir",
        path(&job),
    ]);
    assert!(
        said.contains("as 4 array tasks of up to 50 trials"),
        "{said}"
    );
    assert!(said.contains("note: 50 trials per task"), "{said}");
    for f in [
        "array.sbatch",
        "merge.sbatch",
        "submit.sh",
        "indexed-job.yaml",
    ] {
        assert!(job.join(f).is_file(), "{f}");
    }
    assert!(job.join("parts").is_dir() && job.join("logs").is_dir());
    let array = std::fs::read_to_string(job.join("array.sbatch")).unwrap();
    assert!(array.contains("#SBATCH --array=0-3\n"), "{array}");
    assert!(array.contains("#SBATCH --partition=debug\n"), "{array}");
    assert!(
        array.contains("--trials 200 --seed 2026 --shard"),
        "{array}"
    );
    // The scripts name this binary and the scenario by absolute path (tasks start elsewhere).
    assert!(array.contains(env!("CARGO_BIN_EXE_sonotwin")), "{array}");
    let scenario = std::fs::canonicalize(SCENARIO).unwrap();
    assert!(array.contains(scenario.to_str().unwrap()), "{array}");
    // A second run into the same folder would overwrite the first's: refused, files kept.
    let before = std::fs::read(job.join("array.sbatch")).unwrap();
    let err = refused(&["slurm", SCENARIO, "--tasks", "2", "--dir", path(&job)]);
    assert!(err.contains("exists and is not empty"), "{err}");
    assert_eq!(std::fs::read(job.join("array.sbatch")).unwrap(), before);
    // --estimate measures a few trials here and projects; --dry-run writes nothing.
    let other = dir.path().join("other");
    let said = run_ok(&[
        "slurm",
        SCENARIO,
        "--trials",
        "1000",
        "--estimate",
        "2",
        "--dry-run",
        "--dir",
        path(&other),
    ]);
    assert!(
        said.contains("measured: 2 trials of `carotid` on one thread"),
        "{said}"
    );
    assert!(said.contains("| 1000 trials | 100000 trials"), "{said}");
    assert!(said.contains("dry run: would write"), "{said}");
    assert!(!other.exists());
    // Bad values are refused before any file is written.
    for (args, expected) in [
        (vec!["--tasks", "0"], "expected at least 1"),
        (
            vec!["--trials", "10", "--tasks", "11"],
            "11 shards for 10 trials",
        ),
        (vec!["--tasks", "5000"], "expected at most 1000"),
        (
            vec!["--time", "1:00\nrm -rf ~"],
            "expected a non-empty value on one line",
        ),
        (
            vec!["--sbatch-arg", "qos=short"],
            "expected a long sbatch option",
        ),
    ] {
        let mut a = vec!["slurm", SCENARIO, "--dir", path(&other)];
        a.extend(args.iter().copied());
        let err = refused(&a);
        assert!(err.contains(expected), "{args:?}: {err}");
        assert!(!other.exists(), "{args:?} wrote {}", other.display());
    }
}
