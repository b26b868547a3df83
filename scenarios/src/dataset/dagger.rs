//! `sonotwin dataset dagger`: data on the learned policy's own states, labelled by the expert
//! (DAgger, Ross, Gordon and Bagnell 2011).
//!
//! A policy cloned from demonstrations only ever saw the expert's states; in the loop its small
//! mistakes take it where the expert never went, and a policy that sees its own previous actions
//! learns that repeating them is almost always right (the "copycat" failure: it locks onto one
//! axis until a joint limit). The twin can do what a patient study cannot: let the learner drive
//! and ask the privileged expert, at every state visited, what it would do there.
//!
//! Each trajectory runs the learned scenario's closed loop (its start distribution, control and
//! safety) on a *training* subject. In segments of `segment_s` the learner drives with
//! probability `learner_share`, otherwise a clean expert (no slips, hesitations, perception
//! noise or late stops) does; at every policy step the clean expert's answer for the active goal
//! becomes the frame's label (`labels.csv`), stop = the goal is reached. A stop only advances
//! the goal when the goal really is reached; after the last goal the protocol starts again, as
//! in the directed scans. Frames are recorded at the policy rate so each frame has its decision.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use controllers::seed::stream_seed;
use controllers::{Axis, Bin, Decision, GoalJudge, Observation, Policy, PortError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use sim::PhantomJudge;
use worldmodel::data::{
    write_manifest, write_trajectory, Dataset, DatasetManifest, FrameLabel, Group, Split,
};

use super::run::{record, RecordSpec, RecordingPolicy};
use super::steer::ArrivalEvent;
use super::RENDER_PX;
use crate::policies::{ExpertConfig, ScriptedExpert};
use crate::scenario::{PolicySpec, Scenario, SubjectSelection, TaskKind};
use crate::trial::{build_world, CampaignContext};

/// The expert whose answers label the frames: the scripted expert without its human faults.
pub fn labelling_expert() -> ExpertConfig {
    ExpertConfig {
        error_rate: 0.0,
        hesitation_rate: 0.0,
        perception_noise: 0.0,
        late_stop_rate: 0.0,
        ..ExpertConfig::default()
    }
}

/// Drives with the learner or the expert in turns, and keeps the expert's answer at every step.
pub struct DaggerPolicy {
    learner: Box<dyn Policy>,
    expert: ScriptedExpert,
    judge: PhantomJudge,
    goal_count: usize,
    active: usize,
    learner_share: f64,
    segment_steps: u32,
    left_in_segment: u32,
    learner_drives: bool,
    rng: ChaCha8Rng,
    answers: Vec<(f64, FrameLabel)>,
    arrivals: Vec<ArrivalEvent>,
    /// Policy steps the learner drove, and all policy steps.
    pub learner_steps: u64,
    pub steps: u64,
    /// Stops the learner called away from the goal (held, not advanced).
    pub learner_false_stops: u64,
    /// Steps where the learner proposed the expert's answer.
    pub agreed: u64,
}

impl DaggerPolicy {
    pub fn new(
        learner: Box<dyn Policy>,
        expert: ScriptedExpert,
        judge: PhantomJudge,
        goal_count: usize,
        learner_share: f64,
        segment_steps: u32,
        seed: u64,
    ) -> Self {
        DaggerPolicy {
            learner,
            expert,
            judge,
            goal_count,
            active: 0,
            learner_share,
            segment_steps: segment_steps.max(1),
            left_in_segment: 0,
            learner_drives: false,
            rng: ChaCha8Rng::seed_from_u64(seed),
            answers: Vec::new(),
            arrivals: Vec::new(),
            learner_steps: 0,
            steps: 0,
            learner_false_stops: 0,
            agreed: 0,
        }
    }

    fn hold() -> Decision {
        Decision {
            axis: Axis::X,
            bin: Bin::None,
            stop: false,
        }
    }
}

impl RecordingPolicy for DaggerPolicy {
    fn arrivals(&self) -> &[ArrivalEvent] {
        &self.arrivals
    }

    fn answers(&self) -> Option<&[(f64, FrameLabel)]> {
        Some(&self.answers)
    }
}

impl Policy for DaggerPolicy {
    fn reset(&mut self) {
        self.learner.reset();
        self.expert.reset();
    }

    fn wants_images(&self) -> bool {
        self.learner.wants_images()
    }

    fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError> {
        if self.left_in_segment == 0 {
            self.learner_drives = self.rng.gen_bool(self.learner_share);
            self.left_in_segment = self.segment_steps;
        }
        self.left_in_segment -= 1;
        let gt = self
            .judge
            .ground_truth(self.active)
            .ok_or(PortError::Other {
                port: "policy",
                detail: format!("no ground truth for goal {}", self.active),
            })?;
        let reached = gt.goal_reached;
        let answer = self.expert.decide(&Observation {
            privileged: Some(gt),
            ..obs.clone()
        })?;
        // The learner decides at every step, driving or not, so its frame and action history
        // is the one it would have had.
        let proposal = self.learner.decide(&Observation {
            goal_index: self.active,
            goal_count: self.goal_count,
            privileged: None,
            ..obs.clone()
        })?;
        self.answers.push((
            obs.time_s,
            FrameLabel {
                goal: Some(self.active),
                axis: answer.axis.index() as u8,
                bin: answer.bin.index() as u8,
                stop: answer.stop,
            },
        ));
        self.steps += 1;
        if proposal.stop == answer.stop
            && (answer.stop || (proposal.axis == answer.axis && proposal.bin == answer.bin))
        {
            self.agreed += 1;
        }
        let executed = if self.learner_drives {
            self.learner_steps += 1;
            proposal
        } else {
            answer
        };
        if executed.stop {
            if reached {
                self.arrivals.push(ArrivalEvent {
                    goal: self.active,
                    time_s: obs.time_s,
                });
                self.active = (self.active + 1) % self.goal_count;
            } else {
                self.learner_false_stops += 1;
            }
            return Ok(Self::hold());
        }
        Ok(executed)
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct DaggerConfig {
    /// A learned scenario (`[policy] kind = "learned"`): the learner, the task, the start
    /// distribution, control and safety.
    pub scenario: PathBuf,
    /// The learner's checkpoint instead of the scenario's (a path from the working folder), so
    /// one scenario serves every DAgger round.
    pub policy: Option<PathBuf>,
    pub out: PathBuf,
    pub trajectories: usize,
    pub seconds: f64,
    /// Probability that the learner drives a segment (DAgger's 1 - beta).
    pub learner_share: f64,
    /// Length of a driving segment, seconds.
    pub segment_s: f64,
    pub image_px: usize,
    pub seed: u64,
    pub threads: usize,
    pub progress: bool,
    pub force: bool,
}

impl DaggerConfig {
    pub fn validate(&self) -> Result<()> {
        if self.trajectories == 0 || self.trajectories > 10_000 {
            bail!("--trajectories {}: expected 1..=10000", self.trajectories);
        }
        if !(self.seconds.is_finite() && self.seconds >= 0.5 && self.seconds <= 3600.0) {
            bail!("--seconds {}: expected 0.5..=3600", self.seconds);
        }
        if !(0.0..=1.0).contains(&self.learner_share) {
            bail!(
                "--learner-share {}: expected a probability in [0, 1]",
                self.learner_share
            );
        }
        if !(self.segment_s.is_finite() && self.segment_s > 0.0) {
            bail!("--segment-s {}: expected > 0", self.segment_s);
        }
        if self.image_px < 8 || self.image_px % 8 != 0 || RENDER_PX % self.image_px != 0 {
            bail!(
                "--image-px {}: expected a multiple of 8 dividing {RENDER_PX}",
                self.image_px
            );
        }
        Ok(())
    }
}

/// What `dagger` did.
#[derive(Clone, Debug)]
pub struct DaggerReport {
    pub root: PathBuf,
    pub trajectories: usize,
    pub frames: usize,
    pub arrivals: usize,
    /// Share of policy steps the learner drove.
    pub learner_step_share: f64,
    /// Frames where the expert's answer is a stop.
    pub stop_labels: usize,
    /// Share of policy steps where the learner's proposal (driving or not) was the expert's
    /// answer (same stop; same axis and bin when moving): on-policy accuracy.
    pub agreement: f64,
    pub wall_s: f64,
}

/// The learned scenario, turned to training subjects and `seconds` per trajectory.
fn dagger_scenario(cfg: &DaggerConfig) -> Result<Scenario> {
    let mut s = Scenario::load(&cfg.scenario)
        .with_context(|| format!("--scenario {}", cfg.scenario.display()))?;
    if !matches!(s.policy, PolicySpec::Learned { .. }) {
        bail!(
            "--scenario {}: [policy] kind must be \"learned\" (the learner DAgger asks about)",
            cfg.scenario.display()
        );
    }
    if let (Some(p), PolicySpec::Learned { checkpoint, .. }) = (&cfg.policy, &mut s.policy) {
        *checkpoint =
            std::path::absolute(p).with_context(|| format!("--policy {}", p.display()))?;
    }
    // Never record on held-out people: the data trains the policy.
    s.subjects = SubjectSelection::Group("train".into());
    s.trials = cfg.trajectories as u32;
    s.episode.max_time_s = cfg.seconds;
    s.episode.max_steps = (cfg.seconds * s.episode.policy_rate_hz * 2.0) as u64 + 100;
    s.validate()?;
    Ok(s)
}

fn task_group(task: TaskKind) -> Group {
    match task {
        TaskKind::Carotid => Group::Carotid,
        TaskKind::Thyroid => Group::Thyroid,
    }
}

/// Records `cfg.trajectories` DAgger trajectories into `cfg.out`.
pub fn dagger(cfg: &DaggerConfig) -> Result<DaggerReport> {
    cfg.validate()?;
    let scenario = dagger_scenario(cfg)?;
    let started = Instant::now();
    tch::set_num_threads(1);
    // Loads the learner (and names a bad checkpoint) before anything is written.
    let ctx = CampaignContext::new(&scenario)?;
    super::prepare_out(&cfg.out, cfg.force)?;
    let group = task_group(scenario.task);
    let rate = scenario.episode.policy_rate_hz;
    let segment_steps = (cfg.segment_s * rate).round().max(1.0) as u32;
    let learner = match &scenario.policy {
        PolicySpec::Learned { checkpoint, .. } => scenario.resolve(checkpoint),
        _ => cfg.scenario.clone(),
    };
    let bar = super::trajectory_bar(cfg.progress, "dagger", cfg.trajectories);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.threads)
        .build()?;
    let results: Vec<Result<(String, [u64; 3], usize)>> = pool.install(|| {
        (0..cfg.trajectories)
            .into_par_iter()
            .map(|i| {
                let r = (|| {
                    let id = format!("dagger_{}_{i:03}", group.name());
                    let world = build_world(&ctx, &scenario, i as u32, cfg.seed)?;
                    let judge = ctx.judge(&world);
                    let mut policy = DaggerPolicy::new(
                        ctx.learned.policy(stream_seed(world.seed, "learner"))?,
                        ScriptedExpert::new(
                            labelling_expert(),
                            ctx.calibration.clone(),
                            stream_seed(world.seed, "policy"),
                        ),
                        judge,
                        world.task.goal_count(),
                        cfg.learner_share,
                        segment_steps,
                        stream_seed(world.seed, "dagger"),
                    );
                    let spec = RecordSpec {
                        id: &id,
                        group,
                        split: Split::Train,
                        frame_rate_hz: rate,
                        image_px: cfg.image_px,
                        source: format!(
                            "sonotwin dataset dagger: learner {} driving {:.0} % of {:.2} s segments, clean expert labels (seed {}, trajectory {i})",
                            learner.display(),
                            100.0 * cfg.learner_share,
                            cfg.segment_s,
                            cfg.seed
                        ),
                    };
                    let (t, _) = record(&ctx, &scenario, &world, &spec, &mut policy)?;
                    write_trajectory(&cfg.out, &t).with_context(|| format!("writing {id}"))?;
                    let stops = t
                        .labels
                        .as_ref()
                        .map_or(0, |l| l.iter().filter(|f| f.stop).count());
                    Ok((
                        id,
                        [policy.learner_steps, policy.steps, policy.agreed],
                        stops,
                    ))
                })();
                bar.inc(1);
                r
            })
            .collect()
    });
    bar.finish_and_clear();
    let mut ids = Vec::new();
    let (mut counts, mut stop_labels) = ([0u64; 3], 0usize);
    for r in results {
        let (id, c, st) = r?;
        ids.push(id);
        for (total, v) in counts.iter_mut().zip(c) {
            *total += v;
        }
        stop_labels += st;
    }
    let [learner, steps, agreed] = counts;
    let share = |k: u64| {
        if steps == 0 {
            0.0
        } else {
            k as f64 / steps as f64
        }
    };
    let mut manifest = DatasetManifest::new(cfg.image_px, rate, ids);
    manifest.source = format!(
        "sonotwin dataset dagger --scenario {}{} --trajectories {} --seconds {} --learner-share {} --segment-s {} --image-px {} --seed {}",
        cfg.scenario.display(),
        cfg.policy
            .as_ref()
            .map(|p| format!(" --policy {}", p.display()))
            .unwrap_or_default(),
        cfg.trajectories,
        cfg.seconds,
        cfg.learner_share,
        cfg.segment_s,
        cfg.image_px,
        cfg.seed
    );
    write_manifest(&cfg.out, &manifest)?;
    let dataset = Dataset::load(&cfg.out)?;
    let arrivals = dataset
        .trajectories
        .iter()
        .map(|t| t.meta.goal_arrivals.len())
        .sum();
    Ok(DaggerReport {
        root: cfg.out.clone(),
        trajectories: dataset.trajectories.len(),
        frames: dataset.frame_count(),
        arrivals,
        learner_step_share: share(learner),
        stop_labels,
        agreement: share(agreed),
        wall_s: started.elapsed().as_secs_f64(),
    })
}
