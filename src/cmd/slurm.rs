//! `sonotwin slurm SCENARIO --trials N [--tasks T] [--submit]`: writes a Slurm job array (and a
//! Kubernetes Indexed Job) that runs the campaign in shards, plus the dependent merge job; with
//! `--submit`, submits them with `sbatch`. See [`scenarios::cluster`].

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};

use scenarios::cluster::{
    check_sbatch_value, default_tasks, ArrayJob, FEW_TRIALS_PER_TASK, MAX_ARRAY_TASKS,
};
use scenarios::scenario::Scenario;
use scenarios::shard::Shard;

#[derive(clap::Args)]
pub struct SlurmArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Trials of the whole campaign (default: the scenario's).
    #[arg(long)]
    pub trials: Option<u32>,
    /// Campaign seed (default: the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Array tasks, one shard each (default: about 500 trials per task).
    #[arg(long)]
    pub tasks: Option<u32>,
    /// CPUs per task (the shard's worker threads).
    #[arg(long, default_value_t = 1)]
    pub cpus: u32,
    /// Slurm partition (`#SBATCH --partition`).
    #[arg(long)]
    pub partition: Option<String>,
    /// Time limit per task (`#SBATCH --time`, e.g. 02:00:00).
    #[arg(long)]
    pub time: Option<String>,
    /// A further `#SBATCH` option for both jobs, e.g. --sbatch-arg=--qos=short (repeatable).
    #[arg(long = "sbatch-arg", value_name = "OPTION", allow_hyphen_values = true)]
    pub sbatch_args: Vec<String>,
    /// Folder for the scripts, logs/ and parts/ (default: slurm-NAME-seedS); must be new or
    /// empty.
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// The sonotwin binary the tasks run (default: this one), on the cluster's shared file
    /// system.
    #[arg(long)]
    pub bin: Option<PathBuf>,
    /// Container image for the Kubernetes manifest.
    #[arg(long, default_value = "sonotwin:latest")]
    pub image: String,
    /// Submit the array and the merge job with `sbatch`.
    #[arg(long)]
    pub submit: bool,
    /// First run this many of the campaign's trials on one thread here, and print the
    /// measured trials per second per core with what the campaign (and a 10^5-trial one) costs
    /// on 1, 16 and 1000 such cores: a guide for --tasks and --time.
    #[arg(long, value_name = "TRIALS")]
    pub estimate: Option<u32>,
    /// Check and (with --estimate) measure, but write no file.
    #[arg(long, conflicts_with = "submit")]
    pub dry_run: bool,
}

/// Trials per second per core, measured on `sample` of the campaign's trials on one thread.
fn estimate(scenario: &Scenario, sample: u32, seed: u64, trials: u32, tasks: u32) -> Result<()> {
    scenarios::validate::validate_trials("--estimate", sample)?;
    let opts = scenarios::campaign::CampaignOptions {
        trials: sample.min(trials),
        seed,
        progress: true,
        threads: 1,
        shard: None,
    };
    let r = scenarios::campaign::run_campaign(scenario, &opts)?;
    let n = r.trials.len().max(1) as f64;
    let per_trial_s = r.wall_time_s / n;
    println!(
        "measured: {} trials of `{}` on one thread in {:.1} s: {:.3} s per trial, {:.2} trials/s \
         per core",
        r.trials.len(),
        scenario.name,
        r.wall_time_s,
        per_trial_s,
        1.0 / per_trial_s.max(1e-12)
    );
    println!("{}", cost_table(per_trial_s, trials));
    let per_task = trials.div_ceil(tasks);
    println!(
        "each of the {tasks} tasks: up to {per_task} trials, ~{} on one such CPU (give --time a \
         margin: cluster cores differ)",
        duration(f64::from(per_task) * per_trial_s)
    );
    Ok(())
}

/// Projected wall time of `trials` (and of 10^5) on 1, 16 and 1000 cores at `per_trial_s` each:
/// the per-core rate times the cores, never below one trial's time; no queueing counted.
pub fn cost_table(per_trial_s: f64, trials: u32) -> String {
    const BIG: u32 = 100_000;
    let sizes: Vec<u32> = if trials == BIG {
        vec![BIG]
    } else {
        vec![trials, BIG]
    };
    let rows: Vec<Vec<String>> = [1u32, 16, 1000]
        .iter()
        .map(|&cores| {
            let t = |n: u32| (f64::from(n) / f64::from(cores)).ceil().max(1.0) * per_trial_s;
            let mut row = vec![cores.to_string()];
            row.extend(sizes.iter().map(|&n| duration(t(n))));
            row
        })
        .collect();
    let headers: Vec<String> = std::iter::once("Cores".to_string())
        .chain(sizes.iter().map(|n| format!("{n} trials")))
        .collect();
    let headers: Vec<&str> = headers.iter().map(String::as_str).collect();
    format!(
        "projected from the measured per-core rate (cores as fast as this one, no queueing; \
         10^5 trials = {:.1} core-hours):\n{}",
        f64::from(BIG) * per_trial_s / 3600.0,
        scenarios::report::table(&headers, &rows)
    )
}

/// `s` seconds for people: 42 s, 3.5 min, 2.1 h.
fn duration(s: f64) -> String {
    if s < 10.0 {
        format!("{s:.1} s")
    } else if s < 120.0 {
        format!("{s:.0} s")
    } else if s < 7200.0 {
        format!("{:.1} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}

pub fn run(a: SlurmArgs) -> Result<()> {
    // Everything is checked before the first file is written.
    let scenario = Scenario::load(&a.scenario)?;
    let trials = a.trials.unwrap_or(scenario.trials);
    scenarios::validate::validate_trials("--trials", trials)?;
    let seed = a.seed.unwrap_or(scenario.seed);
    let tasks = a.tasks.unwrap_or_else(|| default_tasks(trials));
    if tasks > MAX_ARRAY_TASKS {
        bail!(
            "--tasks {tasks}: expected at most {MAX_ARRAY_TASKS} (Slurm's default MaxArraySize \
             is 1001); give each task more trials"
        );
    }
    Shard::new("--tasks", 0, tasks)?.check_trials("--tasks", trials)?;
    if a.cpus == 0 {
        bail!("--cpus 0: expected at least 1 CPU per task");
    }
    for (what, v) in [("--partition", &a.partition), ("--time", &a.time)] {
        if let Some(v) = v {
            check_sbatch_value(what, v).map_err(anyhow::Error::msg)?;
        }
    }
    for v in &a.sbatch_args {
        check_sbatch_value("--sbatch-arg", v).map_err(anyhow::Error::msg)?;
        if !v.starts_with("--") {
            bail!("--sbatch-arg {v:?}: expected a long sbatch option, e.g. --qos=short");
        }
    }
    let scenario_abs = std::fs::canonicalize(&a.scenario)
        .with_context(|| format!("cannot resolve {}", a.scenario.display()))?;
    let bin = match &a.bin {
        Some(b) => std::fs::canonicalize(b)
            .with_context(|| format!("--bin {}: no such file", b.display()))?,
        None => std::env::current_exe().context("cannot tell where this sonotwin binary is")?,
    };
    let dir = a
        .dir
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("slurm-{}-seed{seed}", scenario.name)));
    if !a.dry_run {
        refuse_non_empty(&dir)?;
    }
    if let Some(sample) = a.estimate {
        estimate(&scenario, sample, seed, trials, tasks)?;
    }
    if a.dry_run {
        println!(
            "dry run: would write {} with {tasks} array tasks of up to {} trials",
            dir.display(),
            trials.div_ceil(tasks)
        );
        return Ok(());
    }
    prepare_dir(&dir)?;
    let dir = std::fs::canonicalize(&dir)?;
    let job = ArrayJob {
        name: scenario.name.clone(),
        seed,
        trials,
        tasks,
        cpus_per_task: a.cpus,
        bin,
        scenario: scenario_abs,
        dir: dir.clone(),
        scenario_in_image: a.scenario.display().to_string(),
        partition: a.partition.clone(),
        time: a.time.clone(),
        sbatch_args: a.sbatch_args.clone(),
        image: a.image.clone(),
    };
    for sub in ["parts", "logs"] {
        std::fs::create_dir_all(dir.join(sub))
            .with_context(|| format!("cannot create {}", dir.join(sub).display()))?;
    }
    for (name, text, exec) in job.files() {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))?;
        if exec {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755))?;
        }
    }
    let per = trials.div_ceil(tasks);
    println!(
        "{}: {trials} trials of `{}` (seed {seed}) as {tasks} array tasks of up to {per} trials, \
         {} CPU(s) each",
        dir.display(),
        scenario.name,
        a.cpus
    );
    println!("  array.sbatch      the job array (task I runs shard I/{tasks})");
    println!("  merge.sbatch      the merge job: parts/ -> results.json");
    println!("  submit.sh         submits both (the merge waits for every task: afterany)");
    println!("  indexed-job.yaml  the same shards as a Kubernetes Indexed Job");
    if per < FEW_TRIALS_PER_TASK && tasks > 1 {
        println!(
            "note: {per} trials per task; schedulers limit how fast jobs start, so tasks of \
             hundreds of trials use a cluster better (fewer --tasks)"
        );
    }
    if a.submit {
        submit(&dir)?;
    } else {
        println!("submit: {}", dir.join("submit.sh").display());
    }
    Ok(())
}

/// Refuses a `dir` that holds anything: it is the user's and is not overwritten.
fn refuse_non_empty(dir: &Path) -> Result<()> {
    match std::fs::read_dir(dir) {
        Ok(mut entries) => {
            if entries.next().is_some() {
                bail!(
                    "--dir {}: exists and is not empty; name a new folder (nothing in it is \
                     overwritten)",
                    dir.display()
                );
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotADirectory => {
            bail!("--dir {}: is a file; expected a folder", dir.display())
        }
        Err(e) => Err(e).with_context(|| format!("--dir {}: cannot read it", dir.display())),
    }
}

/// Creates `dir` (checked by [`refuse_non_empty`] before any work).
fn prepare_dir(dir: &Path) -> Result<()> {
    refuse_non_empty(dir)?;
    std::fs::create_dir_all(dir)
        .with_context(|| format!("--dir {}: cannot create it", dir.display()))
}

/// `sbatch --parsable`, returning the job id.
fn sbatch(args: &[&str], dir: &Path) -> Result<String> {
    let out = Command::new("sbatch")
        .args(args)
        .current_dir(dir)
        .output()
        .map_err(|e| {
            anyhow::anyhow!(
                "cannot run sbatch ({e}): is this a Slurm submit host? The scripts are in {}; \
                 submit them there with submit.sh",
                dir.display()
            )
        })?;
    if !out.status.success() {
        bail!(
            "sbatch {} failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let id = text.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        bail!(
            "sbatch {} printed {text:?}, expected a job id",
            args.join(" ")
        );
    }
    Ok(id)
}

fn submit(dir: &Path) -> Result<()> {
    let array = sbatch(&["--parsable", "array.sbatch"], dir)?;
    let dep = format!("--dependency=afterany:{array}");
    let merge = sbatch(&["--parsable", &dep, "merge.sbatch"], dir).with_context(|| {
        format!(
            "the array is submitted as job {array}; submit the merge by hand: \
             cd {} && sbatch {dep} merge.sbatch",
            dir.display()
        )
    })?;
    println!("submitted: array job {array}, merge job {merge}");
    println!(
        "watch: squeue -j {array},{merge}; results: {}",
        dir.join("results.json").display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cost_table_divides_the_per_core_time_by_the_cores_down_to_one_trial() {
        // 0.2 s per trial: 2000 trials are 400 s on one core, 25 s on 16, 0.4 s on 1000
        // (two trials each); 10^5 are 20000 s = 5.6 h on one core.
        let t = cost_table(0.2, 2000);
        assert!(t.contains("10^5 trials = 5.6 core-hours"), "{t}");
        let row = |cores: &str| {
            t.lines()
                .find(|l| l.split('|').next().map(str::trim) == Some(cores))
                .unwrap_or_else(|| panic!("no row {cores} in {t}"))
                .to_string()
        };
        assert!(
            row("1").contains("6.7 min") && row("1").contains("5.6 h"),
            "{t}"
        );
        assert!(
            row("16").contains("25 s") && row("16").contains("20.8 min"),
            "{t}"
        );
        assert!(
            row("1000").contains("0.4 s") && row("1000").contains("20 s"),
            "{t}"
        );
        assert_eq!(cost_table(0.2, 100_000).matches("100000 trials").count(), 1);
    }
}
