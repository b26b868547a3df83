//! `sonotwin run SCENARIO`: a campaign with tables on stdout and JSON results.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::deploy;
use super::report as report_cmd;
use super::store::{RunStore, StoreFlags};
use crate::output::OutputPath;
use scenarios::campaign::{check, run_campaign_recorded, CampaignOptions};
use scenarios::deploy::{DeployOptions, RealmanSpec};
use scenarios::policy_table::{policy_table, subject_table, with_baselines, PolicyRow};
use scenarios::record::{CampaignLayout, RecordRates, RecordTargets, Recording};
use scenarios::report::{safety_table, success_table, CampaignResults};
use scenarios::scenario::{ArmSpec, Scenario};
use scenarios::shard::Shard;

#[derive(clap::Args)]
pub struct RunArgs {
    /// Scenario file (TOML), e.g. scenarios/carotid.toml.
    pub scenario: PathBuf,
    /// Number of trials (default: the scenario's).
    #[arg(long)]
    pub trials: Option<u32>,
    /// Campaign seed (default: the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Write the results JSON here (atomically).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Exit non-zero when a pass threshold of the scenario fails.
    #[arg(long)]
    pub check: bool,
    /// Worker threads (default: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Record every trial to this Rerun file (.rrd; open it with `rerun FILE`).
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Record to a newly started Rerun viewer (the `rerun` 0.36.3 CLI).
    #[arg(long)]
    pub spawn: bool,
    /// Record to a running Rerun viewer (default URL rerun+http://127.0.0.1:9876/proxy).
    #[arg(long, value_name = "URL", num_args = 0..=1,
          default_missing_value = "rerun+http://127.0.0.1:9876/proxy")]
    pub connect: Option<String>,
    /// Recorded link/probe/anatomy transform rate, Hz of trial time.
    #[arg(long, default_value_t = RecordRates::default().links_hz)]
    pub record_links_hz: f64,
    /// Recorded F/T, contact-force and setpoint rate, Hz of trial time.
    #[arg(long, default_value_t = RecordRates::default().scalars_hz)]
    pub record_scalars_hz: f64,
    /// Record every n-th B-mode frame the loop captures (1 = every policy step).
    #[arg(long, default_value_t = RecordRates::default().image_every)]
    pub record_image_every: u32,
    /// On the twin, when the policy ignores images (the loop renders none): B-mode frames the
    /// recorder renders itself per second of trial time.
    #[arg(long, default_value_t = RecordRates::default().twin_image_hz)]
    pub record_image_hz: f64,
    /// Pixels per side of those frames (256: the probe's own image, ~5x the cost of 128).
    #[arg(long, default_value_t = RecordRates::default().twin_image_px)]
    pub record_image_px: usize,
    /// Also run the baselines on the same trials (descent expert, random, random / hold /
    /// learned motion with an oracle stop, expert motion with the learned stop) and print one
    /// table; the scenario's own policy is the first row, broken down per subject.
    #[arg(long)]
    pub baselines: bool,
    /// With --baselines: also run this scenario's policy (its own calibration, decision rate
    /// and control) on the same trials: same task, subjects, start spread and seed, else it is
    /// refused. Repeat for several, e.g. the paper's latent policy and the scripted expert.
    #[arg(long = "with", value_name = "SCENARIO")]
    pub with: Vec<PathBuf>,
    /// Run only shard I of N: the I-th of N nearly equal blocks of the trial indices (0-based),
    /// each trial with the index and seed it has in the whole campaign; `sonotwin merge` puts
    /// the parts together. Without it, a batch system's task index is used when set
    /// (SLURM_ARRAY_TASK_ID, JOB_COMPLETION_INDEX or AWS_BATCH_JOB_ARRAY_INDEX with
    /// SONOTWIN_SHARD_COUNT).
    #[arg(long, value_name = "I/N", conflicts_with = "no_shard")]
    pub shard: Option<String>,
    /// Run every trial even inside a batch array (ignore its task index).
    #[arg(long)]
    pub no_shard: bool,
    /// Write the campaign's report to this folder at the end (index.html, figures as SVG and
    /// PNG; see `sonotwin report`). With --baselines, every row side by side.
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    #[command(flatten)]
    pub store: StoreFlags,
    /// On a real arm (`[arm] driver = "realman"`): the session folder (new or empty; default
    /// `sessions/<scenario>-<UTC time>`).
    #[arg(long, value_name = "DIR")]
    pub session: Option<PathBuf>,
    #[command(flatten)]
    pub arm: deploy::ArmFlags,
}

/// The shard this run covers: `--shard`, else the batch system's task index (said on stderr,
/// so the log shows which variables were obeyed), else none.
fn resolve_shard(a: &RunArgs) -> Result<Option<Shard>> {
    if let Some(text) = &a.shard {
        return Ok(Some(Shard::parse("--shard", text)?));
    }
    if a.no_shard {
        return Ok(None);
    }
    let found = scenarios::shard::from_env(|k| std::env::var(k).ok())
        .context("reading the batch system's task index (pass --no-shard to run every trial)")?;
    Ok(found.map(|e| {
        eprintln!(
            "shard {} from {} (pass --no-shard to run every trial)",
            e.shard, e.source
        );
        e.shard
    }))
}

/// The tables every campaign prints, and the figures line.
pub(crate) fn print_results(results: &CampaignResults) {
    println!("{}", success_table(results));
    println!("{}", safety_table(results));
    if let Some(report) = &results.safety_report {
        println!("{}", scenarios::safety_report::table(report));
    }
    println!(
        "{} trials: {:.1} s simulated in {:.1} s wall ({:.1}x real time)",
        results.trials.len(),
        results.sim_time_s,
        results.wall_time_s,
        results.sim_time_s / results.wall_time_s.max(1e-9)
    );
}

pub fn run(a: RunArgs) -> Result<()> {
    let text = std::fs::read_to_string(&a.scenario)
        .with_context(|| format!("cannot read scenario file {}", a.scenario.display()))?;
    if scenarios::suite::is_suite(&text) {
        return run_suite(a);
    }
    let mut scenario = Scenario::load(&a.scenario)?;
    a.arm.apply(&mut scenario)?;
    if matches!(scenario.arm, scenarios::scenario::ArmSpec::Realman(_)) {
        return run_on_arm(&a, &scenario);
    }
    if a.session.is_some() {
        bail!(
            "--session records a run on a real arm; {} runs on the twin",
            scenario.origin()
        );
    }
    let shard = resolve_shard(&a)?;
    let opts = CampaignOptions {
        trials: a.trials.unwrap_or(scenario.trials),
        seed: a.seed.unwrap_or(scenario.seed),
        progress: !a.quiet,
        threads: a.threads,
        shard,
    };
    opts.validate()?;
    if let Some(s) = shard {
        let r = s.trials(opts.trials);
        eprintln!(
            "shard {s}: trials {}..{} of {} (seed {})",
            r.start, r.end, opts.trials, opts.seed
        );
    }
    // Every output is checked before the first trial, so a bad path costs no campaign.
    let out = OutputPath::check_optional("--out", a.out.as_deref())?;
    OutputPath::check_optional("--record", a.record.as_deref())?;
    if let Some(dir) = &a.report {
        if shard.is_some() {
            bail!("--report: one shard is not a campaign; merge the parts, then `sonotwin report` the merge");
        }
        report::check_out_dir(dir)?;
    }
    // One shard is not a campaign: its merge is what gets stored.
    let mut store = if shard.is_some() {
        None
    } else {
        a.store.open(a.out.as_deref())?
    };
    if !a.with.is_empty() && !a.baselines {
        bail!("--with adds rows to the --baselines table; pass --baselines too");
    }
    if a.baselines {
        if shard.is_some() {
            bail!("--baselines runs several campaigns; shard the scenario without it");
        }
        if a.record.is_some() || a.spawn || a.connect.is_some() || a.check {
            bail!("--baselines runs several campaigns: record or --check the scenario without it");
        }
        let others = a
            .with
            .iter()
            .map(|p| same_trials(&scenario, p))
            .collect::<Result<Vec<_>>>()?;
        return run_with_baselines(
            &scenario,
            &others,
            &opts,
            out.as_ref(),
            store.as_mut(),
            a.report.as_deref(),
        );
    }
    let recording = open_recording(
        &a,
        format!("{} (seed {})", scenario.name, opts.seed),
        opts.trial_indices().collect(),
    )?;
    let results = run_campaign_recorded(&scenario, &opts, recording.as_ref())?;
    finish_recording(recording.as_ref(), a.record.as_deref())?;
    print_results(&results);
    write_outputs(&a, &scenario, &results, out.as_ref(), store.as_mut())?;
    interrupted(results.partial.as_ref())?;
    if a.check {
        if shard.is_some() {
            println!("check: judged on this shard's trials only; merge the parts and check those");
        }
        report_check(&check(&scenario, &results))?;
    }
    Ok(())
}

/// After a campaign or session: its Rerun recording flushed, and where it is.
fn finish_recording(recording: Option<&Recording>, file: Option<&Path>) -> Result<()> {
    if let Some(rec) = recording {
        rec.flush()?;
        if let Some(path) = file {
            println!(
                "recording: {} (open with `rerun {}`)",
                path.display(),
                path.display()
            );
        }
    }
    Ok(())
}

/// What one run writes besides its tables: `--out`, its row in the store, `--report`.
fn write_outputs(
    a: &RunArgs,
    scenario: &Scenario,
    results: &CampaignResults,
    out: Option<&OutputPath>,
    mut store: Option<&mut RunStore>,
) -> Result<()> {
    if let Some(out) = out {
        out.write_json(results)?;
        println!("results: {}", out.path().display());
    }
    let store_id = match store.as_deref_mut() {
        Some(store) => Some(store.append(results, Some(scenario), a.out.as_deref())?),
        None => None,
    };
    if let Some(dir) = &a.report {
        let run =
            report_cmd::this_build(scenario.name.clone(), results, a.out.as_deref(), store_id);
        let recordings = a.record.iter().cloned().collect();
        report_cmd::write(
            vec![run],
            &report_cmd::store_of(store.as_deref()),
            recordings,
            dir,
        )?;
    }
    Ok(())
}

/// `sonotwin run` of a deployment scenario.
fn run_on_arm(a: &RunArgs, scenario: &Scenario) -> Result<()> {
    let spec: &RealmanSpec = match &scenario.arm {
        ArmSpec::Realman(s) => s,
        ArmSpec::Twin => bail!("{}: not a deployment scenario", scenario.origin()),
    };
    let refused = [
        (a.baselines || !a.with.is_empty(), "--baselines / --with"),
        (a.shard.is_some(), "--shard"),
        (
            a.threads > 1,
            "--threads (one arm runs one trial at a time)",
        ),
    ];
    if let Some((_, what)) = refused.iter().find(|(on, _)| *on) {
        bail!(
            "{}: [arm] driver = \"realman\" ({}) runs one trial at a time on the arm; {what} does not apply",
            scenario.origin(),
            spec.addr
        );
    }
    let out = OutputPath::check_optional("--out", a.out.as_deref())?;
    OutputPath::check_optional("--record", a.record.as_deref())?;
    if let Some(dir) = &a.report {
        report::check_out_dir(dir)?;
    }
    let mut store = a.store.open(a.out.as_deref())?;
    let session = a
        .session
        .clone()
        .unwrap_or_else(|| deploy::default_session_dir(scenario));
    let trials = a.trials.unwrap_or(scenario.trials);
    let seed = a.seed.unwrap_or(scenario.seed);
    let recording = open_recording(
        a,
        format!("{} on {} (seed {seed})", scenario.name, spec.addr),
        (0..trials).collect(),
    )?;
    let opts = DeployOptions {
        trials,
        seed,
        session: session.clone(),
        console: deploy::terminal(),
        recording: recording.as_ref(),
    };
    scenarios::validate::validate_trials("--trials", opts.trials)?;
    eprintln!(
        "deployment: {} trial(s) of {} through the RealMan driver at {}; session {}",
        opts.trials,
        scenario.name,
        spec.addr,
        session.display()
    );
    let outcome = scenarios::deploy::run_session(scenario, &opts)?;
    let results = outcome.results;
    finish_recording(recording.as_ref(), a.record.as_deref())?;
    if !outcome.preflight_passed {
        bail!(
            "preflight failed ({}); nothing moved. The table above names each failing row; `sonotwin preflight --scenario {}` checks again",
            results
                .deployment
                .as_ref()
                .map(|d| d.preflight.failures().join(", "))
                .unwrap_or_default(),
            scenario.source.as_deref().unwrap_or(Path::new("F")).display()
        );
    }
    print_results(&results);
    println!("session: {}", session.display());
    write_outputs(a, scenario, &results, out.as_ref(), store.as_mut())?;
    if let Some(p) = &results.partial {
        bail!(
            "session ended early: {} ({} of {} trials finished; the tables, {} and any --out file hold those, marked \"partial\")",
            p.reason,
            p.trials_finished,
            p.trials_requested,
            session.join("results.json").display()
        );
    }
    Ok(())
}

/// The Rerun recording the flags ask for (`--record`, `--spawn`, `--connect`), if any.
pub(crate) fn open_recording(
    a: &RunArgs,
    name: String,
    trials: Vec<u32>,
) -> Result<Option<Recording>> {
    let targets = RecordTargets {
        file: a.record.clone(),
        spawn: a.spawn,
        connect: a.connect.clone(),
    };
    if targets.is_empty() {
        return Ok(None);
    }
    let rates = RecordRates {
        links_hz: a.record_links_hz,
        scalars_hz: a.record_scalars_hz,
        image_every: a.record_image_every,
        twin_image_hz: a.record_image_hz,
        twin_image_px: a.record_image_px,
        // A live viewer wants the loop as it happens; a file, few and large chunks.
        block_s: if a.spawn || a.connect.is_some() {
            0.25
        } else {
            RecordRates::default().block_s
        },
        ..RecordRates::default()
    };
    let layout = CampaignLayout {
        name,
        trials,
        camera: None,
    };
    Ok(Some(Recording::open(&targets, &layout, rates)?))
}

/// After an interrupted campaign has written what finished: say so and exit non-zero.
fn interrupted(partial: Option<&scenarios::report::PartialRun>) -> Result<()> {
    if let Some(p) = partial {
        bail!(
            "{}: {} of {} trials finished; the tables and any --out file hold only those \
             (marked \"partial\" in the JSON)",
            p.reason,
            p.trials_finished,
            p.trials_requested
        );
    }
    Ok(())
}

/// `--check`'s verdict: every failure on stderr and an error, or the all-clear.
fn report_check(failures: &[String]) -> Result<()> {
    if !failures.is_empty() {
        for f in failures {
            eprintln!("check failed: {f}");
        }
        bail!("{} threshold(s) failed", failures.len());
    }
    println!("check: all thresholds pass");
    Ok(())
}

/// Loads `path` and checks that its trials are `main`'s: same task, subjects and start spread.
fn same_trials(main: &Scenario, path: &std::path::Path) -> Result<Scenario> {
    let s = Scenario::load(path).with_context(|| format!("--with {}", path.display()))?;
    let what = if s.task != main.task {
        Some("task")
    } else if s.subjects != main.subjects {
        Some("subjects")
    } else if s.start != main.start {
        Some("[start]")
    } else if s.placement != main.placement || s.disturbances != main.disturbances {
        Some("[placement] or [disturbances]")
    } else {
        None
    };
    if let Some(field) = what {
        bail!(
            "--with {}: its {field} differs from {}'s, so its trials would not be the same trials",
            path.display(),
            main.name
        );
    }
    Ok(s)
}

/// The scenario's policy, every baseline and the `others`' policies on the same trials, in one
/// table.
fn run_with_baselines(
    scenario: &Scenario,
    others: &[Scenario],
    opts: &CampaignOptions,
    out: Option<&OutputPath>,
    mut store: Option<&mut RunStore>,
    report_dir: Option<&std::path::Path>,
) -> Result<()> {
    let mut runs: Vec<(Scenario, bool)> = with_baselines(scenario)
        .into_iter()
        .map(|s| (s, false))
        .collect();
    runs.extend(others.iter().cloned().map(|s| (s, true)));
    for (s, _) in &runs {
        s.validate()?;
    }
    let mut rows = Vec::new();
    let mut stored = Vec::new();
    let mut partial = None;
    for (s, other) in runs {
        if scenarios::interrupt::requested() {
            break;
        }
        let results = scenarios::campaign::run_campaign(&s, opts)?;
        partial = partial.or(results.partial.clone());
        stored.push(s.clone());
        rows.push(PolicyRow {
            policy: if other {
                format!("{} ({})", s.policy.label(), s.name)
            } else {
                s.policy.label()
            },
            privileged: s.policy.privileged(),
            results,
        });
    }
    if rows.is_empty() {
        bail!("interrupted by a signal before the first campaign finished: nothing to report");
    }
    println!("{}", policy_table(&rows));
    println!(
        "{} per subject:\n{}",
        rows[0].policy,
        subject_table(&rows[0].results)
    );
    println!("{}", safety_table(&rows[0].results));
    let wall: f64 = rows.iter().map(|r| r.results.wall_time_s).sum();
    println!(
        "{} policies x {} trials in {wall:.1} s wall",
        rows.len(),
        opts.trials
    );
    if let Some(out) = out {
        out.write_json(&rows)?;
        println!("results: {}", out.path().display());
    }
    // Each row is a campaign of its own policy (its own scenario hash), stored as its own run.
    let mut ids = vec![None; rows.len()];
    if let Some(store) = store.as_deref_mut() {
        for ((row, s), id) in rows.iter().zip(&stored).zip(ids.iter_mut()) {
            *id = Some(store.append(&row.results, Some(s), out.map(|o| o.path()))?);
        }
    }
    if let Some(dir) = report_dir {
        let runs = rows
            .iter()
            .zip(ids)
            .map(|(row, id)| {
                report_cmd::this_build(row.policy.clone(), &row.results, out.map(|o| o.path()), id)
            })
            .collect();
        report_cmd::write(
            runs,
            &report_cmd::store_of(store.as_deref()),
            Vec::new(),
            dir,
        )?;
    }
    interrupted(partial.as_ref())
}

/// `sonotwin run SUITE`: every member's campaign, one table, one verdict.
fn run_suite(a: RunArgs) -> Result<()> {
    let suite = scenarios::suite::Suite::load(&a.scenario)?;
    if a.seed.is_some()
        || a.shard.is_some()
        || a.baselines
        || !a.with.is_empty()
        || a.record.is_some()
        || a.spawn
        || a.connect.is_some()
        || a.report.is_some()
    {
        bail!(
            "{} is a suite: its members set their own seeds; --seed, --shard, --baselines, --with, recording and --report apply to single scenarios (report a suite's results of one task with `sonotwin report`)",
            a.scenario.display()
        );
    }
    if let Some(n) = a.trials {
        scenarios::validate::validate_trials("--trials", n)?;
    }
    scenarios::validate::validate_threads("--threads", a.threads)?;
    let out = OutputPath::check_optional("--out", a.out.as_deref())?;
    let mut store = a.store.open(a.out.as_deref())?;
    let opts = CampaignOptions {
        trials: 0,
        seed: 0,
        progress: !a.quiet,
        threads: a.threads,
        shard: None,
    };
    let results = scenarios::suite::run_suite(&suite, a.trials, &opts)?;
    println!("{}", scenarios::suite::suite_table(&suite, &results));
    println!(
        "{} members, {} trials in {:.1} s wall",
        results.members.len(),
        results.trials(),
        results.wall_time_s
    );
    if let Some(out) = &out {
        out.write_json(&results)?;
        println!("results: {}", out.path().display());
    }
    // Each member is a campaign of its own scenario, stored as its own run.
    if let Some(store) = &mut store {
        for (member, s) in results.members.iter().zip(&suite.members) {
            store.append(member, Some(s), a.out.as_deref())?;
        }
    }
    interrupted(results.partial.as_ref())?;
    if a.check {
        report_check(&scenarios::suite::check_suite(&suite, &results))?;
    }
    Ok(())
}
