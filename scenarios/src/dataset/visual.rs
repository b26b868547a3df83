//! `sonotwin dataset visual`: labelled decisions for the visual policy
//! (`worldmodel::visual`), recorded in the closed loop.
//!
//! Each trajectory is a trial of the scenario (its calibration, control, safety and decision
//! rate) on a training person, from a start spread `start_scale` times wider than the
//! scenario's. The driver is the descent expert with noise injected (a random moving action
//! with probability `noise`: DART, Laskey et al. 2017), or, in DAgger rounds, the visual
//! learner for `learner_share` of its segments. Whoever drives, the *clean* descent expert
//! labels every decision from the state actually visited, and the row keeps exactly what the
//! learner sees in the loop: the frame the loop captured and the measured motion. Stops that
//! are not on the goal are ignored (the goal stays active); after the last goal the trajectory
//! ends (no re-walking of goals).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{anyhow, bail, Context, Result};
use controllers::episode::{run_episode, EpisodePorts, ImageCapture, NoObserver};
use controllers::protocol::PrematureStop;
use controllers::seed::stream_seed;
use controllers::{Axis, Bin, Decision, GoalJudge, Observation, Policy, PortError};
use phantoms::render::ProbeConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use sim::BModeImager;
use worldmodel::visual::features::frame_pixels;
use worldmodel::visual::{
    step_motion, Step, StopBand, VisualDataset, VisualPolicy, VisualPolicyOptions,
};

use crate::policies::{random_moving, DescentExpert, DescentExpertConfig, DescentLabel};
use crate::scenario::{PolicySpec, Scenario, SubjectSelection};
use crate::trial::{build_world, CampaignContext};

#[derive(Clone, Debug, PartialEq)]
pub struct VisualCollectConfig {
    /// The scenario whose loop is recorded (task, calibration, control, decision rate, starts).
    pub scenario: PathBuf,
    pub out: PathBuf,
    pub trajectories: usize,
    /// Time budget of a trajectory (it ends earlier once every goal is reached).
    pub seconds: f64,
    /// Which people: `"train"` or `"generated:SEED:COUNT"` (never the held-out ones).
    pub subjects: String,
    /// Start offsets this many times the scenario's.
    pub start_scale: f64,
    /// Probability of a random moving action per expert decision.
    pub noise: f64,
    /// Probability that the driver, where it could stop, takes a small random step instead:
    /// the goal region gets visited (and labelled "stop") rather than left at first touch.
    pub linger: f64,
    /// DAgger: a visual checkpoint that drives `learner_share` of the segments.
    pub learner: Option<PathBuf>,
    pub learner_share: f64,
    pub segment_s: f64,
    pub seed: u64,
    pub threads: usize,
    pub progress: bool,
    pub force: bool,
}

impl Default for VisualCollectConfig {
    fn default() -> Self {
        VisualCollectConfig {
            scenario: PathBuf::from("scenarios/carotid.toml"),
            out: PathBuf::from("data/visual_carotid"),
            trajectories: 120,
            seconds: 60.0,
            subjects: "generated:7000000:120".into(),
            start_scale: 1.5,
            noise: 0.3,
            linger: 0.8,
            learner: None,
            learner_share: 0.5,
            segment_s: 1.0,
            seed: 7,
            threads: 0,
            progress: true,
            force: false,
        }
    }
}

impl VisualCollectConfig {
    pub fn validate(&self) -> Result<()> {
        if self.trajectories == 0 || self.trajectories > 100_000 {
            bail!("--trajectories {}: expected 1..=100000", self.trajectories);
        }
        if !(self.seconds.is_finite() && self.seconds >= 1.0 && self.seconds <= 3600.0) {
            bail!("--seconds {}: expected 1..=3600", self.seconds);
        }
        if !(self.start_scale.is_finite() && self.start_scale > 0.0 && self.start_scale <= 5.0) {
            bail!(
                "--start-scale {}: expected 0 < scale <= 5",
                self.start_scale
            );
        }
        for (name, p) in [
            ("--noise", self.noise),
            ("--linger", self.linger),
            ("--learner-share", self.learner_share),
        ] {
            if !(0.0..=1.0).contains(&p) {
                bail!("{name} {p}: expected a probability in [0, 1]");
            }
        }
        if !(self.segment_s.is_finite() && self.segment_s > 0.0) {
            bail!("--segment-s {}: expected > 0", self.segment_s);
        }
        if self.subjects == "test" || self.subjects == "all" {
            bail!(
                "--subjects {}: the data trains the policy; use \"train\" or \"generated:SEED:COUNT\", never the held-out people",
                self.subjects
            );
        }
        Ok(())
    }
}

/// What a collection did.
#[derive(Clone, Debug)]
pub struct VisualCollectReport {
    pub trajectories: usize,
    /// Trajectories skipped because their widened start is out of the arm's reach.
    pub skipped: usize,
    pub steps: usize,
    pub stop_positives: usize,
    /// Trajectories that reached every goal.
    pub completed: usize,
    /// Share of decisions the learner drove, and where it agreed with the labeller.
    pub learner_share: f64,
    pub agreement: f64,
    pub wall_s: f64,
}

/// Drives with the noisy expert or the learner, and keeps the clean expert's label of every
/// decision.
struct CollectPolicy {
    labeller: DescentExpert,
    learner: Option<VisualPolicy>,
    noise: f64,
    linger: f64,
    learner_share: f64,
    segment_steps: u32,
    left_in_segment: u32,
    learner_drives: bool,
    band: StopBand,
    rng: ChaCha8Rng,
    rows: Vec<Step>,
    learner_steps: u64,
    agreed: u64,
}

fn row(
    label: &DescentLabel,
    obs: &Observation<'_>,
    first: bool,
    band: &StopBand,
) -> Result<Step, PortError> {
    let frame = obs.images.last().ok_or(PortError::Other {
        port: "policy",
        detail: "collection needs a frame at every decision".into(),
    })?;
    let d = label.answer.decision;
    let (axis, bin) = if d.stop {
        (Axis::X, Bin::None)
    } else {
        (d.axis, d.bin)
    };
    let mut gains = [f32::NAN; 30];
    for a in Axis::ALL {
        for b in Bin::ALL {
            let g = label.scores.gain(a, b);
            if g.is_finite() {
                gains[a.index() * 5 + b.index()] = g as f32;
            }
        }
    }
    let mut aux = [0f32; 4];
    for (slot, t) in aux.iter_mut().zip(&label.verdict.terms) {
        *slot = (t.error / t.tolerance).clamp(-5.0, 5.0) as f32;
    }
    Ok(Step {
        pixels: frame_pixels(frame),
        motion: step_motion(obs, first),
        goal: obs.goal_index as u8,
        axis: axis.index() as u8,
        bin: bin.index() as u8,
        stop: band.label(label.verdict.reached, label.verdict.distance),
        distance: label.verdict.distance as f32,
        gains,
        aux,
    })
}

impl Policy for CollectPolicy {
    fn reset(&mut self) {
        if let Some(l) = &mut self.learner {
            l.reset();
        }
    }

    fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError> {
        let label = self.labeller.label(obs.goal_index)?;
        let first = self.rows.is_empty();
        self.rows.push(row(&label, obs, first, &self.band)?);
        let answer = label.answer.decision;
        // The learner decides at every step, driving or not, so its history is its own.
        let proposal = match &mut self.learner {
            Some(l) => Some(l.decide(obs)?),
            None => None,
        };
        if self.left_in_segment == 0 {
            self.learner_drives = proposal.is_some() && self.rng.gen_bool(self.learner_share);
            self.left_in_segment = self.segment_steps;
        }
        self.left_in_segment -= 1;
        if let Some(p) = proposal {
            let same = p.stop == answer.stop
                && (answer.stop || (p.axis == answer.axis && p.bin == answer.bin));
            self.agreed += u64::from(same);
            if self.learner_drives {
                self.learner_steps += 1;
                return Ok(p);
            }
        }
        if answer.stop {
            if self.linger > 0.0 && self.rng.gen::<f64>() < self.linger {
                return Ok(small_random(&mut self.rng));
            }
            return Ok(answer);
        }
        if self.noise > 0.0 && self.rng.gen::<f64>() < self.noise {
            return Ok(random_moving(&mut self.rng));
        }
        Ok(answer)
    }
}

/// A small random step on a moving axis (lingering inside a goal).
fn small_random(rng: &mut ChaCha8Rng) -> Decision {
    let d = random_moving(rng);
    let bin = if matches!(d.bin, Bin::LargeNeg | Bin::SmallNeg) {
        Bin::SmallNeg
    } else {
        Bin::SmallPos
    };
    Decision { bin, ..d }
}

/// The scenario as the collection runs it.
fn collect_scenario(cfg: &VisualCollectConfig) -> Result<Scenario> {
    let mut s = Scenario::load(&cfg.scenario)
        .with_context(|| format!("--scenario {}", cfg.scenario.display()))?;
    s.subjects = SubjectSelection::Group(cfg.subjects.clone());
    s.trials = cfg.trajectories as u32;
    s.episode.max_time_s = cfg.seconds;
    s.episode.max_steps = (cfg.seconds * s.episode.policy_rate_hz) as u64 + 10;
    s.episode.premature_stop = PrematureStop::Ignore;
    s.episode.capture_images = ImageCapture::Always;
    for v in [
        &mut s.start.x_mm,
        &mut s.start.y_mm,
        &mut s.start.rx_deg,
        &mut s.start.ry_deg,
        &mut s.start.rz_deg,
    ] {
        *v *= cfg.start_scale;
    }
    // The collector builds its own policies; nothing of the scenario's is loaded.
    s.policy = PolicySpec::Descent(DescentExpertConfig::default());
    s.validate()?;
    Ok(s)
}

/// Refuses to write over anything but an earlier visual dataset (and that only with `force`).
fn prepare_out(out: &Path, force: bool) -> Result<()> {
    let Some(entries) = super::existing_entries(out, force, "a visual dataset")? else {
        return Ok(());
    };
    let ours = ["dataset.toml", "steps.safetensors"];
    if let Some(other) = entries.iter().find(|p| {
        !p.file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| ours.contains(&n))
    }) {
        bail!(
            "--out {}: holds {}, which is not part of a visual dataset; --force only replaces visual datasets",
            out.display(),
            other.display()
        );
    }
    Ok(())
}

/// Records `cfg.trajectories` trajectories into `cfg.out`.
pub fn collect_visual(cfg: &VisualCollectConfig) -> Result<VisualCollectReport> {
    cfg.validate()?;
    let scenario = collect_scenario(cfg)?;
    let started = Instant::now();
    tch::set_num_threads(1);
    let mut ctx = CampaignContext::new(&scenario)?;
    if let Some(l) = &cfg.learner {
        let path = std::path::absolute(l).with_context(|| format!("--learner {}", l.display()))?;
        worldmodel::visual::VisualModel::load(&path, tch::Device::Cpu)
            .with_context(|| format!("--learner {}", path.display()))?;
        ctx.learned.visual = Some(path);
    }
    prepare_out(&cfg.out, cfg.force)?;
    let rate = scenario.episode.policy_rate_hz;
    let segment_steps = (cfg.segment_s * rate).round().max(1.0) as u32;
    let bar = super::trajectory_bar(cfg.progress, "visual", cfg.trajectories);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.threads)
        .build()?;
    // A trajectory whose widened start the arm cannot reach is skipped (the same ones for the
    // same seed); more than a tenth skipped means the widening is wrong for this set-up.
    type Out = Option<(Vec<Step>, bool, u64, u64)>;
    let results: Vec<Result<Out>> = pool.install(|| {
        (0..cfg.trajectories)
            .into_par_iter()
            .map(|i| {
                let r = (|| -> Result<Out> {
                    let world = match build_world(&ctx, &scenario, i as u32, cfg.seed) {
                        Ok(w) => w,
                        Err(e) if format!("{e:#}").contains("not reachable") => {
                            tracing::warn!("trajectory {i} skipped: {e:#}");
                            return Ok(None);
                        }
                        Err(e) => return Err(e),
                    };
                    let learner = match &cfg.learner {
                        Some(_) => Some(
                            ctx.learned
                                .visual_policy(&ctx.calibration, VisualPolicyOptions::default())?,
                        ),
                        None => None,
                    };
                    let mut policy = CollectPolicy {
                        labeller: DescentExpert::new(
                            DescentExpertConfig::default(),
                            ctx.calibration.clone(),
                            ctx.judge(&world),
                            0,
                        ),
                        learner,
                        noise: cfg.noise,
                        linger: cfg.linger,
                        learner_share: cfg.learner_share,
                        segment_steps,
                        left_in_segment: 0,
                        learner_drives: false,
                        band: StopBand::default(),
                        rng: ChaCha8Rng::seed_from_u64(stream_seed(world.seed, "collect")),
                        rows: Vec::new(),
                        learner_steps: 0,
                        agreed: 0,
                    };
                    let shared = &world.twin;
                    let (mut arm, mut ft, mut clock) = sim::ports(shared);
                    let mut imager = BModeImager::new(
                        shared.clone(),
                        world.phantom.clone(),
                        ProbeConfig::default(),
                        world.base_from_phantom,
                    )
                    .map_err(|e| anyhow!("{e}"))?;
                    let mut judge = ctx.judge(&world);
                    let parts = crate::trial::LoopParts::new(&ctx, &scenario);
                    let setup = parts.setup(&ctx, &scenario);
                    let outcome = run_episode(
                        EpisodePorts {
                            arm: &mut arm,
                            ft: &mut ft,
                            clock: &mut clock,
                            imager: &mut imager,
                            policy: &mut policy,
                            judge: &mut judge as &mut dyn GoalJudge,
                        },
                        &setup,
                        &mut NoObserver,
                    )
                    .map_err(|e| anyhow!("trajectory {i}: {e}"))?;
                    let completed = outcome.goals.iter().all(Option::is_some);
                    Ok(Some((
                        policy.rows,
                        completed,
                        policy.learner_steps,
                        policy.agreed,
                    )))
                })();
                bar.inc(1);
                r
            })
            .collect()
    });
    bar.finish_and_clear();
    let mut data = VisualDataset {
        task: scenario.task.phantom_task().name().to_string(),
        goal_count: scenario.task.phantom_task().goal_count(),
        source: format!(
            "sonotwin dataset visual --scenario {} --trajectories {} --seconds {} --subjects {} --start-scale {} --noise {} --linger {}{} --seed {}",
            cfg.scenario.display(),
            cfg.trajectories,
            cfg.seconds,
            cfg.subjects,
            cfg.start_scale,
            cfg.noise,
            cfg.linger,
            cfg.learner
                .as_ref()
                .map(|l| format!(" --learner {} --learner-share {} --segment-s {}", l.display(), cfg.learner_share, cfg.segment_s))
                .unwrap_or_default(),
            cfg.seed
        ),
        trajectories: Vec::new(),
    };
    let (mut completed, mut learner_steps, mut agreed, mut skipped) = (0, 0, 0, 0usize);
    for r in results {
        let Some((rows, done, l, a)) = r? else {
            skipped += 1;
            continue;
        };
        completed += usize::from(done);
        learner_steps += l;
        agreed += a;
        if !rows.is_empty() {
            data.trajectories.push(rows);
        }
    }
    if skipped * 10 > cfg.trajectories {
        bail!(
            "{skipped} of {} trajectories start out of the arm's reach: lower --start-scale",
            cfg.trajectories
        );
    }
    let features = worldmodel::visual::FeatureConfig::default();
    data.save(&cfg.out, &features)
        .with_context(|| format!("writing {}", cfg.out.display()))?;
    let steps = data.len();
    let stop_positives = data
        .trajectories
        .iter()
        .flatten()
        .filter(|s| s.stop == worldmodel::visual::StopLabel::Stop)
        .count();
    let share = |k: u64| {
        if steps == 0 {
            0.0
        } else {
            k as f64 / steps as f64
        }
    };
    Ok(VisualCollectReport {
        trajectories: data.trajectories.len(),
        skipped,
        steps,
        stop_positives,
        completed,
        learner_share: share(learner_steps),
        agreement: if cfg.learner.is_some() {
            share(agreed)
        } else {
            0.0
        },
        wall_s: started.elapsed().as_secs_f64(),
    })
}
