//! Campaigns: many seeded trials of one scenario in parallel across cores.

use std::ops::Range;
use std::time::Instant;

use anyhow::Result;
use controllers::episode::{EpisodeObserver, NoObserver};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use crate::record::{record_trial, Recording};
use crate::report::{
    summarise_goals, summarise_safety, CampaignResults, PartialRun, ShardPart, TrialRecord,
};
use crate::run::run_trial;
use crate::scenario::Scenario;
use crate::shard::Shard;
use crate::trial::{
    build_world, policy_seed, run_in_world_with_policy, CampaignContext, TrialRun, TrialWorld,
};
use crate::validate::{validate_threads, validate_trials};
use controllers::Policy;

/// How to run a campaign.
#[derive(Clone, Debug)]
pub struct CampaignOptions {
    pub trials: u32,
    pub seed: u64,
    pub progress: bool,
    /// Worker threads (0 = one per core).
    pub threads: usize,
    /// Run only this shard's block of the `trials` (see [`crate::shard`]); `None`: all.
    pub shard: Option<Shard>,
}

impl CampaignOptions {
    /// Refuses trial and thread counts that cannot end well, before any work starts.
    pub fn validate(&self) -> Result<()> {
        validate_trials("--trials", self.trials)?;
        if let Some(s) = &self.shard {
            s.check_trials("--shard", self.trials)?;
        }
        validate_threads("--threads", self.threads)
    }

    /// The trial indices this run covers: all of `0..trials`, or the shard's block.
    pub fn trial_indices(&self) -> Range<u32> {
        self.shard.map_or(0..self.trials, |s| s.trials(self.trials))
    }
}

/// Runs every trial and summarises. Trials are independent and seeded by index, so the results
/// do not depend on the number of threads or the order they finish in.
pub fn run_campaign(scenario: &Scenario, opts: &CampaignOptions) -> Result<CampaignResults> {
    run_campaign_recorded(scenario, opts, None)
}

/// As [`run_campaign`], logging every trial to `recording` under `trials/{index}` (one stream for
/// all workers; each trial logs with its own times, so parallel trials do not mix).
pub fn run_campaign_recorded(
    scenario: &Scenario,
    opts: &CampaignOptions,
    recording: Option<&Recording>,
) -> Result<CampaignResults> {
    opts.validate()?;
    let ctx = CampaignContext::new(scenario)?;
    crate::interrupt::install();
    run_trials(scenario, opts, &ctx, Workers::Pool, &|i| match recording {
        Some(rec) => record_trial(rec, &ctx, scenario, i, opts.seed),
        None => run_trial(&ctx, scenario, i, opts.seed, &mut NoObserver),
    })
}

/// A trial's policy from outside the scenario, and the observer that feeds it what the
/// policy port does not carry (the measured force, safety events).
pub type OutsidePolicy = (Box<dyn Policy>, Box<dyn EpisodeObserver>);

/// Makes trial `world`'s policy from its policy seed ([`crate::trial::policy_seed`]), for a
/// campaign whose policy comes from outside the scenario (a Python callable).
pub type PolicyFactory<'a> = dyn Fn(&TrialWorld, u64) -> Result<OutsidePolicy> + Sync + 'a;

/// As [`run_campaign`], with every trial's policy from `make_policy` in place of the scenario's
/// `[policy]`; the trials, their seeds, faults, judge and results are the scenario's. Only
/// in-process twin trials take an outside policy (link faults and a real arm run through the
/// driver and are refused here). The trials run one after another on the calling thread, which
/// is the thread the policy is called from (`opts.threads` is not used).
pub fn run_campaign_with_policy(
    scenario: &Scenario,
    opts: &CampaignOptions,
    make_policy: &PolicyFactory<'_>,
) -> Result<CampaignResults> {
    opts.validate()?;
    if !scenario.runs_in_process() {
        anyhow::bail!(
            "{}: a policy from outside the scenario runs on the in-process twin only (no [faults.link], no real arm)",
            scenario.origin()
        );
    }
    let ctx = CampaignContext::new(scenario)?;
    run_trials(scenario, opts, &ctx, Workers::Caller, &|i| {
        let world = build_world(&ctx, scenario, i, opts.seed)?;
        let (policy, mut observer) = make_policy(&world, policy_seed(world.seed))?;
        run_in_world_with_policy(&ctx, scenario, &world, observer.as_mut(), policy)
    })
}

/// Which threads run a campaign's trials.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Workers {
    /// A pool of its own (the caller waits).
    Pool,
    /// The calling thread, one trial after another: a policy that calls back into an
    /// interpreter handling signals on its main thread (Python) is called from that thread.
    Caller,
}

/// Runs `trial` on every index of the campaign across the worker threads, with progress, and
/// summarises; no new trial starts once a stop is requested ([`crate::interrupt`]).
fn run_trials(
    scenario: &Scenario,
    opts: &CampaignOptions,
    ctx: &CampaignContext,
    workers: Workers,
    trial: &(dyn Fn(u32) -> Result<TrialRun> + Sync),
) -> Result<CampaignResults> {
    let indices = opts.trial_indices();
    tracing::info!(
        scenario = %scenario.name,
        trials = indices.len(),
        shard = %opts.shard.map_or_else(|| "all".to_string(), |s| s.to_string()),
        "campaign started (Ctrl-C stops it and keeps the trials that finished)"
    );
    let bar = if opts.progress {
        let b = ProgressBar::new(indices.len() as u64);
        b.set_style(
            ProgressStyle::with_template(
                "{prefix} [{elapsed_precise}] {wide_bar} {pos}/{len} trials ({eta})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        b.set_prefix(scenario.name.clone());
        b
    } else {
        ProgressBar::hidden()
    };
    let started = Instant::now();
    // A trial that has started runs to its own end (the loop lifts the probe off the skin);
    // after a Ctrl-C no new trial starts, so the wait is at most one trial per worker.
    let one = |i: u32| {
        if crate::interrupt::requested() {
            return None;
        }
        let r = trial(i);
        bar.inc(1);
        Some(r)
    };
    let runs: Vec<Option<Result<TrialRun>>> = match workers {
        Workers::Caller => indices.clone().map(one).collect(),
        Workers::Pool => rayon::ThreadPoolBuilder::new()
            .num_threads(opts.threads)
            .build()?
            .install(|| indices.clone().into_par_iter().map(one).collect()),
    };
    bar.finish_and_clear();
    let wall_time_s = started.elapsed().as_secs_f64();
    let (trials, traces): (Vec<_>, Vec<_>) = runs
        .into_iter()
        .flatten()
        .collect::<Result<Vec<_>>>()?
        .into_iter()
        .map(|r| (r.record, r.force_trace))
        .unzip();
    let traces = traces.into_iter().flatten().collect();
    let requested = indices.len() as u32;
    let partial = (trials.len() < indices.len()).then(|| PartialRun {
        trials_requested: requested,
        trials_finished: trials.len() as u32,
        reason: "interrupted by a signal (Ctrl-C or SIGTERM)".into(),
    });
    let header = ResultsHeader::of(scenario, opts.seed, &ctx.goal_names);
    let mut results = header.results(trials, traces, wall_time_s, partial);
    results.shard = opts.shard.map(|s| ShardPart {
        index: s.index,
        count: s.count,
        trials_total: opts.trials,
        first_trial: indices.start,
        end_trial: indices.end,
        scenario_file: scenario.source.as_ref().map(|p| p.display().to_string()),
        cpu: crate::report::cpu_model(),
    });
    Ok(results)
}

/// What a results file says beside its trials: which campaign, and the limits its safety
/// summaries are judged by. One campaign run and a merge of its shards build their results
/// through [`ResultsHeader::results`], so the two agree whenever their trials do.
#[derive(Clone, Debug, PartialEq)]
pub struct ResultsHeader {
    pub scenario: String,
    pub task: crate::scenario::TaskKind,
    pub seed: u64,
    pub scenario_hash: Option<String>,
    pub goal_names: Vec<String>,
    pub safety: SafetyParams,
}

/// The scenario's limits that the safety summaries use.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyParams {
    pub force_warn_n: f64,
    pub force_hard_n: f64,
    pub detect_within_s: f64,
}

impl ResultsHeader {
    /// The header of a run of `scenario` with campaign seed `seed`.
    pub fn of(scenario: &Scenario, seed: u64, goal_names: &[String]) -> Self {
        ResultsHeader {
            scenario: scenario.name.clone(),
            task: scenario.task,
            seed,
            scenario_hash: Some(scenario.content_hash()),
            goal_names: goal_names.to_vec(),
            safety: SafetyParams {
                force_warn_n: scenario.safety.force_warn_n,
                force_hard_n: scenario.safety.force_hard_n,
                detect_within_s: scenario.faults.detect_within_s(),
            },
        }
    }

    /// The results of `trials` (in trial order): per-goal success, safety summaries and the
    /// simulated time, summed in trial order; of the candidate `traces`, the worst are kept.
    pub fn results(
        &self,
        trials: Vec<TrialRecord>,
        traces: Vec<crate::results::ForceTrace>,
        wall_time_s: f64,
        partial: Option<PartialRun>,
    ) -> CampaignResults {
        let hard = self.safety.force_hard_n;
        let limits = controllers::safety::SafetyLimits {
            force_warn_n: self.safety.force_warn_n,
            force_hard_n: hard,
            ..controllers::safety::SafetyLimits::default()
        };
        CampaignResults {
            schema_version: crate::report::RESULTS_SCHEMA_VERSION,
            scenario: self.scenario.clone(),
            task: self.task,
            seed: self.seed,
            scenario_hash: self.scenario_hash.clone(),
            shard: None,
            goals: summarise_goals(&trials, &self.goal_names),
            safety: summarise_safety(&trials, hard),
            force_hard_limit_n: hard,
            safety_report: trials.iter().any(|t| t.safety.is_some()).then(|| {
                crate::safety_report::summarise(&trials, &limits, self.safety.detect_within_s)
            }),
            sim_time_s: trials.iter().map(|t| t.sim_time_s).sum(),
            force_traces: crate::results::worst_traces(traces),
            trials,
            wall_time_s,
            partial,
            deployment: None,
        }
    }
}

/// Threshold checks for `--check`: every failure, named.
pub fn check(scenario: &Scenario, r: &CampaignResults) -> Vec<String> {
    let mut failures = Vec::new();
    if let Some(p) = &r.partial {
        failures.push(format!(
            "only {} of {} trials ran ({})",
            p.trials_finished, p.trials_requested, p.reason
        ));
    }
    for (i, min) in scenario.pass.goal_success_min.iter().enumerate() {
        match r.goals.get(i) {
            Some(g) if g.success_rate + 1e-12 < *min => failures.push(format!(
                "goal {} ({}) success rate {:.3} < required {:.3}",
                i + 1,
                g.name,
                g.success_rate,
                min
            )),
            None => failures.push(format!("goal {} has no results", i + 1)),
            _ => {}
        }
    }
    let max_force = if scenario.pass.max_force_n > 0.0 {
        scenario.pass.max_force_n
    } else {
        scenario.safety.force_hard_n
    };
    // The twin's true contact force where known (a faulty sensor's reading is not the force).
    let observed = r
        .safety_report
        .as_ref()
        .map_or(r.safety.max_force_n, |s| s.max_force_n);
    if observed > max_force {
        failures.push(format!(
            "max contact force {observed:.2} N > allowed {max_force:.2} N"
        ));
    }
    if let Some(s) = &r.safety_report {
        failures.extend(crate::safety_report::check(s));
    }
    failures
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::{GoalSummary, SafetySummary};
    use crate::safety_report::SafetyReport;

    fn scenario(pass: &str) -> Scenario {
        Scenario::parse(&format!(
            "name = \"check\"\ntask = \"carotid\"\nseed = 1\n[safety]\nforce_warn_n = 8.0\nforce_hard_n = 12.0\n{pass}"
        ))
        .expect("scenario")
    }

    /// Two goals reached in `successes` of 10 trials each, `max_force_n` seen by the loop.
    fn results(successes: [usize; 2], max_force_n: f64) -> CampaignResults {
        let goals = successes
            .iter()
            .enumerate()
            .map(|(i, &k)| GoalSummary {
                index: i,
                name: format!("goal{}", i + 1),
                trials: 10,
                successes: k,
                success_rate: k as f64 / 10.0,
                ci95: crate::report::wilson95(k, 10),
                avg_steps: None,
                avg_time_s: None,
            })
            .collect();
        CampaignResults {
            schema_version: crate::report::RESULTS_SCHEMA_VERSION,
            scenario: "check".into(),
            task: crate::scenario::TaskKind::Carotid,
            seed: 1,
            scenario_hash: None,
            shard: None,
            goals,
            safety: SafetySummary {
                max_force_n,
                ..SafetySummary::default()
            },
            force_hard_limit_n: 12.0,
            safety_report: None,
            force_traces: Vec::new(),
            trials: Vec::new(),
            wall_time_s: 0.0,
            sim_time_s: 0.0,
            partial: None,
            deployment: None,
        }
    }

    fn report(max_force_n: f64) -> SafetyReport {
        SafetyReport {
            trials: 10,
            force_warn_n: 8.0,
            force_hard_n: 12.0,
            detect_within_s: 0.5,
            max_force_n,
            ..SafetyReport::default()
        }
    }

    #[test]
    fn goal_success_thresholds_fail_below_and_pass_at_or_above() {
        let s = scenario("[pass]\ngoal_success_min = [0.8, 0.6]\n");
        assert!(check(&s, &results([8, 6], 5.0)).is_empty());
        assert!(check(&s, &results([10, 9], 5.0)).is_empty());
        let f = check(&s, &results([7, 6], 5.0));
        assert_eq!(f.len(), 1, "{f:?}");
        assert!(
            f[0].contains("goal 1 (goal1) success rate 0.700 < required 0.800"),
            "{f:?}"
        );
        let f = check(&s, &results([9, 5], 5.0));
        assert_eq!(f.len(), 1, "{f:?}");
        assert!(f[0].contains("goal 2 (goal2)"), "{f:?}");
        assert_eq!(check(&s, &results([0, 0], 5.0)).len(), 2);
    }

    #[test]
    fn a_threshold_for_a_goal_without_results_fails() {
        let s = scenario("[pass]\ngoal_success_min = [0.5, 0.5, 0.5]\n");
        let f = check(&s, &results([10, 10], 5.0));
        assert_eq!(f, vec!["goal 3 has no results".to_string()]);
    }

    #[test]
    fn the_force_threshold_is_the_pass_value_or_else_the_hard_limit() {
        // pass.max_force_n set: above it fails, at it passes.
        let s = scenario("[pass]\nmax_force_n = 6.0\n");
        assert!(check(&s, &results([0, 0], 6.0)).is_empty());
        let f = check(&s, &results([0, 0], 6.5));
        assert_eq!(
            f,
            vec!["max contact force 6.50 N > allowed 6.00 N".to_string()]
        );
        // Unset (0): the safety hard limit.
        let s = scenario("");
        assert!(check(&s, &results([0, 0], 11.9)).is_empty());
        let f = check(&s, &results([0, 0], 12.5));
        assert_eq!(
            f,
            vec!["max contact force 12.50 N > allowed 12.00 N".to_string()]
        );
    }

    #[test]
    fn with_a_safety_report_the_force_threshold_judges_the_true_force() {
        let s = scenario("[pass]\nmax_force_n = 6.0\n");
        // A faulty sensor said 20 N; the twin's true force stayed at 5 N: pass.
        let mut r = results([0, 0], 20.0);
        r.safety_report = Some(report(5.0));
        assert!(check(&s, &r).is_empty(), "{:?}", check(&s, &r));
        // The sensor said 5 N; the true force was 7 N: fail.
        let mut r = results([0, 0], 5.0);
        r.safety_report = Some(report(7.0));
        let f = check(&s, &r);
        assert_eq!(
            f,
            vec!["max contact force 7.00 N > allowed 6.00 N".to_string()]
        );
    }

    #[test]
    fn each_safety_count_fails_the_check_and_names_itself() {
        let s = scenario("");
        let mut r = results([0, 0], 5.0);
        r.safety_report = Some(report(5.0));
        assert!(check(&s, &r).is_empty());
        type SetCount = fn(&mut SafetyReport);
        let cases: [(SetCount, &str); 3] = [
            (
                |r| r.hard_limit_violations = 1,
                "1 trial(s) exceeded the hard force limit",
            ),
            (
                |r| r.undetected_faults = 2,
                "2 hazardous fault(s) went undetected for more than 0.50 s",
            ),
            (|r| r.unsafe_ends = 3, "3 trial(s) ended in an unsafe state"),
        ];
        for (set, expected) in cases {
            let mut rep = report(5.0);
            set(&mut rep);
            rep.offenders = vec!["trial 4 (seed 9): what went wrong".into()];
            let mut r = results([0, 0], 5.0);
            r.safety_report = Some(rep);
            let f = check(&s, &r);
            assert_eq!(f.len(), 2, "{f:?}");
            assert!(f[0].starts_with(expected), "{f:?}");
            assert_eq!(f[1], "  trial 4 (seed 9): what went wrong");
        }
    }

    #[test]
    fn every_failure_is_listed() {
        let s = scenario("[pass]\ngoal_success_min = [0.8, 0.6]\nmax_force_n = 6.0\n");
        let mut r = results([1, 0], 5.0);
        let mut rep = report(9.0);
        rep.unsafe_ends = 1;
        r.safety_report = Some(rep);
        let f = check(&s, &r);
        assert_eq!(f.len(), 4, "{f:?}");
        assert!(
            f[0].starts_with("goal 1") && f[1].starts_with("goal 2"),
            "{f:?}"
        );
        assert!(f[2].starts_with("max contact force 9.00 N"), "{f:?}");
        assert!(f[3].contains("unsafe state"), "{f:?}");
    }
}
