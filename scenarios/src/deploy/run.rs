//! A deployment session: the scenario's campaign through the RealMan driver, one trial at a
//! time in real time, with the same loop and safety monitor as on the twin.
//!
//! The order of stages, per session: check the session folder, connect, preflight (refuse to
//! move on any failure), then per trial: plan the start pose from the scenario's model, move
//! there with the probe lifted, wait for the operator, run the loop (recording as it goes),
//! record the trial, and decide what comes next after a safety stop or a lost link.

use std::path::PathBuf;
use std::rc::Rc;
use std::time::Instant;

use anyhow::{anyhow, bail, Context, Result};
use controllers::episode::{run_episode, EndReason, EpisodeObserver, EpisodePorts};
use drivers::realman::RealmanClient;
use drivers::WallClock;

use super::approach::{back_off, move_to_start};
use super::config::{AfterSafetyStop, BetweenTrials, OnLinkLoss, RealmanSpec};
use super::info::DeploymentInfo;
use super::judges::SharedConsole;
use super::ports::{trial_kit, SharedRecorder, TrialKit};
use super::preflight::{run_preflight, PreflightReport};
use super::session::{create_session_dir, write_json_atomic};
use crate::campaign::ResultsHeader;
use crate::report::{CampaignResults, PartialRun, TrialRecord};
use crate::scenario::{ArmSpec, Scenario};
use crate::trial::{build_world, CampaignContext, LoopParts};

/// How to run a session.
pub struct DeployOptions<'a> {
    pub trials: u32,
    pub seed: u64,
    /// The session folder (new or empty).
    pub session: PathBuf,
    pub console: SharedConsole,
    /// Also log every trial to Rerun (what the loop saw: no twin truth on a real arm).
    pub recording: Option<&'a crate::record::Recording>,
}

/// The results of a session (also written to `SESSION/results.json`).
pub struct SessionOutcome {
    pub results: CampaignResults,
    /// `false` when preflight failed and nothing moved (`results` then holds no trials).
    pub preflight_passed: bool,
}

fn realman_spec(scenario: &Scenario) -> Result<&RealmanSpec> {
    match &scenario.arm {
        ArmSpec::Realman(spec) => Ok(spec),
        ArmSpec::Twin => bail!(
            "{}: [arm] driver = \"twin\": a deployment session needs driver = \"realman\"",
            scenario.origin()
        ),
    }
}

/// Connects to the controller. The session's clock is the driver's and the loop's.
pub fn connect(spec: &RealmanSpec, clock: WallClock) -> Result<RealmanClient> {
    RealmanClient::connect(spec.driver_config(), clock)
        .map_err(|e| anyhow!("[arm] addr = \"{}\": {e}", spec.addr))
}

/// Connects and runs preflight only (`sonotwin preflight`).
pub fn preflight_only(scenario: &Scenario) -> Result<PreflightReport> {
    let spec = realman_spec(scenario)?;
    let ctx = CampaignContext::new(scenario)?;
    let mut client = connect(spec, WallClock::start_now())?;
    let report = run_preflight(&mut client, spec, scenario, &ctx);
    client.close();
    Ok(report)
}

/// Runs the session. Bad settings, an unusable session folder, a failed connection and a failed
/// preflight are errors before anything moves.
pub fn run_session(scenario: &Scenario, opts: &DeployOptions<'_>) -> Result<SessionOutcome> {
    let spec = realman_spec(scenario)?;
    let ctx = CampaignContext::new(scenario)?;
    let created = !opts.session.exists();
    create_session_dir(&opts.session)?;
    let console = &opts.console;
    let clock = WallClock::start_now();
    let started = Instant::now();
    let mut client = match connect(spec, clock) {
        Ok(c) => c,
        Err(e) => {
            // Nothing happened: leave no trace of a session that never started.
            if created {
                let _ = std::fs::remove_dir(&opts.session);
            }
            return Err(e);
        }
    };
    if let Some(src) = &scenario.source {
        std::fs::copy(src, opts.session.join("scenario.toml"))
            .with_context(|| format!("copying {} into the session", src.display()))?;
    }
    let preflight = run_preflight(&mut client, spec, scenario, &ctx);
    console.borrow_mut().say(&format!(
        "preflight ({}):\n{}",
        spec.addr,
        preflight.table()
    ));
    let mut info = DeploymentInfo {
        driver: "realman".into(),
        addr: spec.addr.clone(),
        controller_version: preflight.controller_version.clone(),
        judge: scenario.judge.label().into(),
        imager: scenario.imager.label().into(),
        session: opts.session.display().to_string(),
        preflight: preflight.clone(),
        notes: Vec::new(),
    };
    let header = ResultsHeader::of(scenario, opts.seed, &ctx.goal_names);
    let finish = |trials: Vec<TrialRecord>, partial: Option<PartialRun>, info: &DeploymentInfo| {
        let mut results =
            header.results(trials, Vec::new(), started.elapsed().as_secs_f64(), partial);
        results.deployment = Some(info.clone());
        write_json_atomic(&opts.session.join("results.json"), &results).map(|_| results)
    };
    write_json_atomic(&opts.session.join("session.json"), &info)?;
    if !preflight.passed() {
        client.close();
        let failed = preflight.failures().join(", ");
        info.notes.push(format!("preflight failed: {failed}"));
        let results = finish(
            Vec::new(),
            Some(PartialRun {
                trials_requested: opts.trials,
                trials_finished: 0,
                reason: format!("preflight failed: {failed}"),
            }),
            &info,
        )?;
        return Ok(SessionOutcome {
            results,
            preflight_passed: false,
        });
    }
    let (mut arm, mut ft, mut shared) = client.split();
    let parts = LoopParts::new(&ctx, scenario);
    let setup = parts.setup(&ctx, scenario);
    let mut trials: Vec<TrialRecord> = Vec::new();
    let mut dataset_ids: Vec<String> = Vec::new();
    // Why the session ended early, if it did.
    let mut ending: Option<String> = None;
    crate::interrupt::install();
    for index in 0..opts.trials {
        if crate::interrupt::requested() {
            ending = Some("interrupted by a signal (Ctrl-C or SIGTERM)".into());
            break;
        }
        // The plan: the trial's start pose from the scenario's model of the subject and its
        // seed, exactly as the twin campaign draws it (the planning twin is never run).
        let world = build_world(&ctx, scenario, index, opts.seed)
            .with_context(|| format!("trial {index}: planning its start pose"))?;
        let start_q = world.twin.borrow().joint_positions();
        if let Err(e) = move_to_start(&shared, &ctx, spec, &start_q) {
            let lost = shared.borrow().link_lost().map(str::to_string);
            let why = format!("trial {index}: {e:#}");
            console.borrow_mut().say(&why);
            info.notes.push(why.clone());
            match lost {
                Some(_) if spec.on_link_loss == OnLinkLoss::Reconnect => {
                    if let Some(c) = reconnect(spec, scenario, &ctx, clock, console)? {
                        (arm, ft, shared) = c.split();
                        continue;
                    }
                }
                _ => {}
            }
            ending = Some(why);
            break;
        }
        if spec.between_trials == BetweenTrials::Wait {
            let answer = console.borrow_mut().ask(&format!(
                "trial {index} of {}: the probe is at the start pose. Enter starts it, \"abort\" ends the session:",
                opts.trials
            ));
            if matches!(answer.as_deref(), Some("abort") | None) {
                info.notes
                    .push(format!("operator ended the session before trial {index}"));
                ending = Some(format!("ended by the operator before trial {index}"));
                break;
            }
        }
        let kit = shared
            .borrow_mut()
            .begin_trial()
            .map_err(|e| anyhow!("re-enabling the arm: {e}"))
            .and_then(|()| trial_kit(scenario, spec, &ctx, &opts.session, console, &world, clock));
        let TrialKit {
            recorder,
            mut imager,
            mut judge,
            mut policy,
        } = match kit {
            Ok(k) => k,
            Err(e) => {
                let why = format!("trial {index}: {e:#}");
                console.borrow_mut().say(&why);
                info.notes.push(why.clone());
                ending = Some(why);
                break;
            }
        };
        let mut loop_clock = clock;
        let mut session_log = SharedRecorder(recorder.clone());
        let probe = phantoms::render::ProbeConfig::default();
        let mut rerun = opts.recording.map(|rec| {
            rec.trial(&crate::record::TrialInfo::of(
                &world, scenario, &ctx, &probe,
            ))
        });
        let mut both;
        let observer: &mut dyn EpisodeObserver = match rerun.as_mut() {
            Some(r) => {
                both = crate::strip::Tee {
                    first: &mut session_log,
                    second: r,
                };
                &mut both
            }
            None => &mut session_log,
        };
        let outcome = run_episode(
            EpisodePorts {
                arm: &mut arm,
                ft: &mut ft,
                clock: &mut loop_clock,
                imager: imager.as_mut(),
                policy: &mut policy,
                judge: &mut judge,
            },
            &setup,
            observer,
        );
        drop((session_log, judge, imager));
        if let Some(r) = rerun.as_mut() {
            r.finish();
        }
        let recorder = Rc::try_unwrap(recorder)
            .map_err(|_| anyhow!("trial {index}: the recorder is still shared"))?
            .into_inner();
        let outcome = match outcome {
            Ok(o) => o,
            Err(e) => {
                recorder.abandon(&e.to_string());
                let why = format!("trial {index} could not run: {e}");
                info.notes.push(why.clone());
                ending = Some(why);
                break;
            }
        };
        let mut record = TrialRecord::new(
            index,
            world.seed,
            world.subject.clone(),
            &ctx.goal_names,
            outcome,
        );
        record.start = Some(world.start.clone());
        record.sim_time_s = record.outcome.end_time_s;
        let meta = super::dataset::trajectory_meta(
            index,
            &world.subject,
            scenario.task,
            &ctx.goal_names,
            scenario.episode.policy_rate_hz,
            format!(
                "sonotwin deployment session {} on {} ({})",
                opts.session.display(),
                spec.addr,
                info.controller_version
            ),
        );
        if let Some(t) = recorder.finish(&record, meta)? {
            super::dataset::append(&opts.session, &t, &mut dataset_ids)?;
        }
        if let Some(rec) = opts.recording {
            rec.log_outcome(&record, record.outcome.end_time_s);
        }
        console
            .borrow_mut()
            .say(&trial_line(&record, &ctx.goal_names));
        let end = record.outcome.end.clone();
        trials.push(record);
        let _ = finish(trials.clone(), None, &info)?;
        // What comes next.
        let lost = shared.borrow().link_lost().map(str::to_string);
        if let Some(detail) = lost {
            let why = format!(
                "trial {index}: link to the controller lost ({detail}); the loop stopped and the controller holds its last target"
            );
            console.borrow_mut().say(&why);
            info.notes.push(why.clone());
            if spec.on_link_loss == OnLinkLoss::Reconnect && index + 1 < opts.trials {
                if let Some(c) = reconnect(spec, scenario, &ctx, clock, console)? {
                    (arm, ft, shared) = c.split();
                    continue;
                }
            }
            ending = Some(why);
            break;
        }
        if let EndReason::SafetyStop { rule } = &end {
            let why = format!("trial {index} ended on a safety stop ({rule}); the arm is stopped");
            console.borrow_mut().say(&why);
            info.notes.push(why.clone());
            let last = index + 1 == opts.trials;
            let go_on = !last
                && match spec.after_safety_stop {
                    AfterSafetyStop::Continue => true,
                    AfterSafetyStop::Abort => false,
                    AfterSafetyStop::Wait => operator_resumes(console),
                };
            if go_on {
                info.notes
                    .push(format!("resumed after the safety stop of trial {index}"));
                // A controller error that ended the trial must be cleared before the arm moves.
                if let Err(e) = shared.borrow_mut().clear_system_errors() {
                    console
                        .borrow_mut()
                        .say(&format!("clearing the controller's errors: {e}"));
                }
            } else if !last {
                ending = Some(format!("{why}; session ended"));
                break;
            }
        }
    }
    shared.borrow_mut().end_streaming();
    let partial = ending.map(|reason| PartialRun {
        trials_requested: opts.trials,
        trials_finished: trials.len() as u32,
        reason,
    });
    let results = finish(trials, partial, &info)?;
    Ok(SessionOutcome {
        results,
        preflight_passed: true,
    })
}

/// After a safety stop: the arm stays stopped until the operator types `resume` (or `abort`, or
/// the input ends).
fn operator_resumes(console: &SharedConsole) -> bool {
    let prompt = "  type \"resume\" to go on with the next trial, \"abort\" to end:";
    loop {
        match console.borrow_mut().ask(prompt).as_deref() {
            Some("resume") => return true,
            Some("abort") | None => return false,
            Some(_) => {}
        }
    }
}

/// Connects again after a lost link; preflight runs again, and a failure ends the session.
fn reconnect(
    spec: &RealmanSpec,
    scenario: &Scenario,
    ctx: &CampaignContext,
    clock: WallClock,
    console: &SharedConsole,
) -> Result<Option<RealmanClient>> {
    console
        .borrow_mut()
        .say("reconnecting (on_link_loss = \"reconnect\")");
    let mut client = match connect(spec, clock) {
        Ok(c) => c,
        Err(e) => {
            console
                .borrow_mut()
                .say(&format!("reconnect failed: {e:#}"));
            return Ok(None);
        }
    };
    // The cut may have left the probe on the skin; preflight's F/T row needs free air. Backing
    // off along the probe axis is the move that is safe from anywhere.
    if let Err(e) = back_off(&mut client, spec) {
        console
            .borrow_mut()
            .say(&format!("after reconnecting: {e:#}"));
        return Ok(None);
    }
    let report = run_preflight(&mut client, spec, scenario, ctx);
    console.borrow_mut().say(&format!(
        "preflight after reconnecting (the probe backed off {} mm first):\n{}",
        spec.retract_mm,
        report.table()
    ));
    Ok(report.passed().then_some(client))
}

/// One line per finished trial, for the operator.
fn trial_line(r: &TrialRecord, goal_names: &[String]) -> String {
    let reached = r.goals.iter().filter(|g| g.reached).count();
    format!(
        "trial {}: {reached}/{} goals ({}), {:?}, max force {:.2} N, {:.1} s",
        r.trial,
        goal_names.len(),
        r.goals
            .iter()
            .map(|g| if g.reached { "+" } else { "-" })
            .collect::<String>(),
        r.outcome.end,
        r.outcome.forces.max_force_n,
        r.outcome.end_time_s
    )
}
