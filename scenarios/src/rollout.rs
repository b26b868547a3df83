//! Rollout fidelity of the world-model imager in the closed loop, measured against the twin.
//!
//! Only a twin can measure it: it knows the true image at every pose. A scenario whose imager is
//! the world model (`imager = { kind = "world_model" }`) runs its closed-loop trials with a
//! [`RolloutObserver`] beside the loop. For every new frame the loop's imager gives, the
//! observer renders the twin's own B-mode frame at the same moment (its own "eye", as
//! [`crate::strip::FrameStrip`] has), box-averages it to the model's size, and scores the loop's
//! frame against it (SSIM, PSNR), next to the frozen-frame control: the last true frame the
//! model saw (the last bootstrap frame), held for the rest of the trial. A world model that
//! does not beat that control has learned nothing about motion.
//!
//! The loop is untouched: the observer reads the twin, never the loop's imager, noise streams or
//! decisions, so a trial runs exactly as it does in a campaign (same seeds, same frames).
//!
//! Trials run on a rayon pool of their own (one per core by default); each trial is seeded by
//! its index and the world model evaluates every request alone ([`worldmodel::imager`]), so the
//! report does not depend on the number of threads, only its wall time does.

use std::time::Instant;

use anyhow::{anyhow, Result};
use controllers::episode::EpisodeObserver;
use controllers::seed::stream_seed;
use controllers::{Decision, Frame, Imager, Observation, Policy, PortError};
use phantoms::render::ProbeConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sim::BModeImager;
use thiserror::Error;
use worldmodel::imager::resize_frame;
use worldmodel::metrics::{psnr, ssim, to_unit};

use crate::scenario::{ImagerSpec, Scenario};
use crate::trial::{build_policy, build_world, policy_seed, run_in_world_with_policy};
use crate::trial::{CampaignContext, TrialWorld};
use crate::validate::{validate_threads, validate_trials};

/// Trial times (s since the trial's first frame) the strip shows, where the first trial has a
/// frame near them.
pub const STRIP_TIMES_S: [f64; 5] = [0.0, 1.0, 5.0, 10.0, 30.0];
/// A strip column needs a frame at most this far from its time (a trial that ended at 24 s has
/// no 30 s column).
pub const STRIP_TOLERANCE_S: f64 = 0.5;
/// The Done-when: the world-model frames stay at this SSIM or above at every second.
pub const SSIM_FLOOR: f64 = 0.3;
/// PSNR of identical frames (the bootstrap frames are the true frames): a finite stand-in for
/// infinity, so means and JSON stay numbers.
pub const PSNR_CAP_DB: f64 = 100.0;

/// Why a scenario cannot be measured.
#[derive(Debug, Error)]
pub enum RolloutError {
    #[error(
        "{origin}: imager.kind = \"{kind}\"; `eval rollout` measures the world-model imager \
         against the twin's B-mode frames, so the scenario must set imager = {{ kind = \
         \"world_model\", checkpoint = ... }} (e.g. scenarios/carotid_wm_imager.toml)"
    )]
    NotWorldModel { origin: String, kind: &'static str },
    #[error(
        "{0}: `eval rollout` needs the in-process twin (no [arm] driver = \"realman\", no \
         [faults.link]): only the twin knows the true image at every pose"
    )]
    NotInProcess(String),
    #[error("--max-time-s {0}: expected a finite number of seconds > 0")]
    MaxTime(f64),
}

/// How to run the measurement.
#[derive(Clone, Debug)]
pub struct RolloutOptions {
    pub trials: u32,
    /// Campaign seed: trial `i` is the campaign's trial `i` under this seed.
    pub seed: u64,
    /// Overrides the scenario's `episode.max_time_s` (policy time from the first decision).
    pub max_time_s: Option<f64>,
    /// Keep the probe moving after the policy's last goal instead of ending the trial there:
    /// the policy's final stop is replaced by random moves (as the random baseline makes) until
    /// the time budget, so every trial covers every second. The motion after the last goal is
    /// then not the policy's.
    pub keep_moving: bool,
    /// Worker threads for the trials (0 = one per core).
    pub threads: usize,
}

impl RolloutOptions {
    /// The scenario's own trial count and seed, its episode length, one thread per core.
    pub fn of(scenario: &Scenario) -> Self {
        RolloutOptions {
            trials: scenario.trials,
            seed: scenario.seed,
            max_time_s: None,
            keep_moving: false,
            threads: 0,
        }
    }
}

/// One distinct frame of the loop, scored against the twin.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RolloutFrame {
    /// Seconds since the trial's first frame (its first decision, where `max_time_s` starts).
    pub time_s: f64,
    /// Sampled by the world model; `false` for the bootstrap frames (true B-mode frames).
    pub generated: bool,
    /// The loop's frame against the twin's B-mode frame at the same pose.
    pub wm_ssim: f64,
    pub wm_psnr_db: f64,
    /// The frozen-frame control (the last bootstrap frame) against the same B-mode frame; during
    /// the bootstrap, the frame itself (the newest true frame the model saw).
    pub frozen_ssim: f64,
    pub frozen_psnr_db: f64,
}

/// One trial's series.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RolloutTrial {
    pub index: u32,
    pub seed: u64,
    pub subject: String,
    /// How the loop ended (`completed`, `time_budget`, ...).
    pub end: String,
    pub goals_reached: usize,
    /// Trial time of the last frame.
    pub last_frame_s: f64,
    pub bootstrap_frames: usize,
    pub generated_frames: usize,
    /// Every distinct frame, in order (a frame the imager repeated because the loop asked
    /// faster than the model's frame interval is counted once).
    pub frames: Vec<RolloutFrame>,
}

/// The generated frames of every trial in one second of trial time, `[second, second + 1)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RolloutBin {
    pub second: u32,
    /// Trials with a generated frame in this second: fewer than the run's trials where trials
    /// ended early (the expert reached its goals).
    pub trials: u32,
    pub frames: u32,
    /// Means over every generated frame of the second, of every trial.
    pub wm_ssim: f64,
    pub frozen_ssim: f64,
    pub wm_psnr_db: f64,
    pub frozen_psnr_db: f64,
}

impl RolloutBin {
    pub fn gain_ssim(&self) -> f64 {
        self.wm_ssim - self.frozen_ssim
    }
}

/// One column of the strip: the first trial's world-model frame and the B-mode frame at the same
/// moment, nearest to `target_s`. Both are `width x height` 8-bit grey PNG in base64.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StripCell {
    pub target_s: f64,
    pub time_s: f64,
    pub generated: bool,
    pub width: usize,
    pub height: usize,
    pub wm_png_base64: String,
    pub bmode_png_base64: String,
}

/// What `sonotwin eval rollout` prints and writes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RolloutReport {
    pub scenario: String,
    pub scenario_file: Option<String>,
    pub checkpoint: String,
    pub seed: u64,
    pub trial_count: u32,
    pub max_time_s: f64,
    pub keep_moving: bool,
    pub image_px: usize,
    pub context_frames: usize,
    pub frame_interval_s: f64,
    pub ddim_steps: usize,
    /// Seconds with generated frames, in order (bootstrap frames are in no bin: they are the
    /// true frames).
    pub bins: Vec<RolloutBin>,
    /// The world model's mean SSIM is above the frozen control's in every bin.
    pub beats_frozen_every_second: bool,
    /// The lowest bin mean of the world model's SSIM.
    pub min_wm_ssim: Option<f64>,
    pub ssim_floor: f64,
    /// Every bin's world-model mean is at or above [`SSIM_FLOOR`].
    pub above_floor_every_second: bool,
    pub generated_frames: u64,
    /// Wall time of the trials (not of loading the models), and the world model's frames per
    /// wall second over it: the whole loop's throughput (physics, the observer's B-mode eye and
    /// the model together, `threads` trials at a time), not the model's alone.
    pub wall_time_s: f64,
    pub wm_frames_per_s: f64,
    pub threads: usize,
    pub strip: Vec<StripCell>,
    pub trials: Vec<RolloutTrial>,
}

/// Scores the loop's frames against the twin (see the module docs). Attach to one trial.
pub struct RolloutObserver {
    eye: BModeImager,
    context_frames: usize,
    /// Strip targets still to fill (empty: this trial carries no strip).
    strip_targets: Vec<f64>,
    strip: Vec<Option<StripCandidate>>,
    first_time_s: Option<f64>,
    last_time_s: Option<f64>,
    /// The last bootstrap frame, in [0, 1].
    frozen: Option<Vec<f32>>,
    frames: Vec<RolloutFrame>,
    /// The first thing that went wrong (the observer cannot fail the loop).
    error: Option<String>,
}

struct StripCandidate {
    target_s: f64,
    time_s: f64,
    generated: bool,
    px: usize,
    wm: Vec<u8>,
    bmode: Vec<u8>,
}

impl RolloutObserver {
    /// An observer of `world`'s loop, whose imager bootstraps `context_frames` true frames;
    /// `strip` keeps the frames for the strip.
    pub fn new(world: &TrialWorld, context_frames: usize, strip: bool) -> Result<Self> {
        // The loop's B-mode imager's probe (trial.rs): the frames the model was bootstrapped
        // from are this eye's frames.
        let eye = BModeImager::new(
            world.twin.clone(),
            world.phantom.clone(),
            ProbeConfig::default(),
            world.base_from_phantom,
        )
        .map_err(|e| anyhow!("the rollout's B-mode eye: {e}"))?;
        let strip_targets = if strip {
            STRIP_TIMES_S.to_vec()
        } else {
            Vec::new()
        };
        Ok(RolloutObserver {
            eye,
            context_frames,
            strip: strip_targets.iter().map(|_| None).collect(),
            strip_targets,
            first_time_s: None,
            last_time_s: None,
            frozen: None,
            frames: Vec::new(),
            error: None,
        })
    }

    /// The frames scored so far, or the first error.
    pub fn finish(self) -> Result<(Vec<RolloutFrame>, Vec<StripCell>)> {
        if let Some(e) = self.error {
            anyhow::bail!("{e}");
        }
        let mut cells = Vec::new();
        for c in self.strip.into_iter().flatten() {
            let png = |pixels: &[u8]| {
                crate::strip::png_base64(&Frame {
                    time_s: c.time_s,
                    width: c.px,
                    height: c.px,
                    pixels: pixels.to_vec(),
                })
                .ok_or_else(|| anyhow!("the strip frame at {:.2} s did not encode", c.time_s))
            };
            cells.push(StripCell {
                target_s: c.target_s,
                time_s: c.time_s,
                generated: c.generated,
                width: c.px,
                height: c.px,
                wm_png_base64: png(&c.wm)?,
                bmode_png_base64: png(&c.bmode)?,
            });
        }
        Ok((self.frames, cells))
    }

    fn score(&mut self, frame: &Frame) -> Result<(), String> {
        let px = frame.width;
        if frame.height != px || frame.pixels.len() != px * px {
            return Err(format!(
                "the loop's frame is {}x{} ({} bytes); expected a square world-model frame",
                frame.width,
                frame.height,
                frame.pixels.len()
            ));
        }
        let truth = self
            .eye
            .capture()
            .map_err(|e| format!("the rollout's B-mode eye: {e}"))?;
        // As the imager resizes its bootstrap frames (box averages: 256 -> 64 px).
        let truth = resize_frame(&truth, px);
        let first = *self.first_time_s.get_or_insert(frame.time_s);
        let time_s = round_to(frame.time_s - first, 4);
        let generated = self.frames.len() >= self.context_frames;
        let (wm, b) = (to_unit(&frame.pixels), to_unit(&truth));
        if !generated {
            self.frozen = Some(wm.clone());
        }
        let frozen = self.frozen.as_ref().unwrap_or(&wm);
        let metric = |e: worldmodel::metrics::MetricsError| format!("scoring a frame: {e}");
        let wm_ssim = ssim(&wm, &b, px, px).map_err(metric)?;
        let wm_psnr_db = psnr(&wm, &b, px, px).map_err(metric)?.min(PSNR_CAP_DB);
        let frozen_ssim = ssim(frozen, &b, px, px).map_err(metric)?;
        let frozen_psnr_db = psnr(frozen, &b, px, px).map_err(metric)?.min(PSNR_CAP_DB);
        self.frames.push(RolloutFrame {
            time_s,
            generated,
            wm_ssim: round_to(wm_ssim, 4),
            wm_psnr_db: round_to(wm_psnr_db, 3),
            frozen_ssim: round_to(frozen_ssim, 4),
            frozen_psnr_db: round_to(frozen_psnr_db, 3),
        });
        for (k, &target_s) in self.strip_targets.iter().enumerate() {
            let dist = (time_s - target_s).abs();
            let better = match &self.strip[k] {
                Some(c) => dist < (c.time_s - target_s).abs(),
                None => dist <= STRIP_TOLERANCE_S,
            };
            if better {
                self.strip[k] = Some(StripCandidate {
                    target_s,
                    time_s,
                    generated,
                    px,
                    wm: frame.pixels.clone(),
                    bmode: truth.clone(),
                });
            }
        }
        Ok(())
    }
}

impl EpisodeObserver for RolloutObserver {
    fn wants_frames(&self) -> bool {
        true
    }

    fn on_frame(&mut self, frame: &Frame, _goal_index: usize) {
        // The imager hands back its last frame (same capture time) when asked sooner than its
        // frame interval: one frame, counted once.
        if self.error.is_some() || self.last_time_s == Some(frame.time_s) {
            return;
        }
        self.last_time_s = Some(frame.time_s);
        if let Err(e) = self.score(frame) {
            self.error = Some(e);
        }
    }
}

/// `v` to `decimals` places (the nearest double to the decimal, so the JSON stays short).
fn round_to(v: f64, decimals: i32) -> f64 {
    let scale = 10f64.powi(decimals);
    (v * scale).round() / scale
}

/// The policy's own moves until its last goal; then, instead of its final stop, random moves
/// until the time budget ([`RolloutOptions::keep_moving`]).
struct KeepMoving {
    inner: Box<dyn Policy>,
    rng: ChaCha8Rng,
    after_goals: bool,
}

impl Policy for KeepMoving {
    fn reset(&mut self) {
        self.inner.reset();
        self.after_goals = false;
    }

    fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError> {
        if !self.after_goals {
            let d = self.inner.decide(obs)?;
            if !(d.stop && obs.goal_index + 1 == obs.goal_count) {
                return Ok(d);
            }
            self.after_goals = true;
        }
        Ok(crate::policies::random_moving(&mut self.rng))
    }

    fn wants_ground_truth(&self) -> bool {
        self.inner.wants_ground_truth()
    }

    fn wants_images(&self) -> bool {
        self.inner.wants_images()
    }
}

/// Refuses a scenario that is not a world-model imager on the in-process twin.
pub fn check_scenario(scenario: &Scenario) -> Result<(), RolloutError> {
    if !matches!(scenario.imager, ImagerSpec::WorldModel { .. }) {
        return Err(RolloutError::NotWorldModel {
            origin: scenario.origin(),
            kind: scenario.imager.label(),
        });
    }
    if !scenario.runs_in_process() {
        return Err(RolloutError::NotInProcess(scenario.origin()));
    }
    Ok(())
}

/// Runs `opts.trials` closed-loop trials of `scenario` with a [`RolloutObserver`] on each and
/// summarises them. `on_trial` is called as each trial finishes (any order; for progress).
pub fn run_rollout(
    scenario: &Scenario,
    opts: &RolloutOptions,
    on_trial: &(dyn Fn(&RolloutTrial) + Sync),
) -> Result<RolloutReport> {
    check_scenario(scenario)?;
    validate_trials("--trials", opts.trials)?;
    validate_threads("--threads", opts.threads)?;
    let mut scenario = scenario.clone();
    if let Some(t) = opts.max_time_s {
        if !(t.is_finite() && t > 0.0) {
            return Err(RolloutError::MaxTime(t).into());
        }
        scenario.episode.max_time_s = t;
    }
    let scenario = &scenario;
    let ctx = CampaignContext::new(scenario)?;
    let wm = ctx
        .learned
        .world_model
        .as_ref()
        .ok_or_else(|| anyhow!("{}: the world model did not load", scenario.origin()))?;
    let shape = wm.server.shape();
    let (checkpoint, ddim_steps) = match &scenario.imager {
        ImagerSpec::WorldModel {
            checkpoint,
            ddim_steps,
            ..
        } => (scenario.resolve(checkpoint), *ddim_steps),
        _ => unreachable!("checked above"),
    };
    tracing::info!(
        scenario = %scenario.name,
        trials = opts.trials,
        max_time_s = scenario.episode.max_time_s,
        "rollout fidelity: world-model frames against the twin's B-mode"
    );
    let one = |index: u32| -> Result<(RolloutTrial, Vec<StripCell>)> {
        let world = build_world(&ctx, scenario, index, opts.seed)?;
        let mut observer = RolloutObserver::new(&world, shape.context_frames, index == 0)?;
        let seed = policy_seed(world.seed);
        let mut policy = build_policy(&scenario.policy, &ctx, Some(&world), seed)?;
        if opts.keep_moving {
            policy = Box::new(KeepMoving {
                inner: policy,
                rng: ChaCha8Rng::seed_from_u64(stream_seed(seed, "keep_moving")),
                after_goals: false,
            });
        }
        let run = run_in_world_with_policy(&ctx, scenario, &world, &mut observer, policy)?;
        let (frames, strip) = observer
            .finish()
            .map_err(|e| anyhow!("trial {index}: {e:#}"))?;
        let generated_frames = frames.iter().filter(|f| f.generated).count();
        let trial = RolloutTrial {
            index,
            seed: world.seed,
            subject: world.subject.clone(),
            end: crate::store::end_reason_name(&run.record.outcome.end).to_string(),
            goals_reached: run
                .record
                .outcome
                .goals
                .iter()
                .take_while(|g| g.is_some())
                .count(),
            last_frame_s: frames.last().map_or(0.0, |f| f.time_s),
            bootstrap_frames: frames.len() - generated_frames,
            generated_frames,
            frames,
        };
        on_trial(&trial);
        Ok((trial, strip))
    };
    let threads = match opts.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    };
    let started = Instant::now();
    let runs: Vec<Result<(RolloutTrial, Vec<StripCell>)>> = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?
        .install(|| (0..opts.trials).into_par_iter().map(one).collect());
    let wall_time_s = started.elapsed().as_secs_f64();
    let mut trials = Vec::with_capacity(runs.len());
    let mut strip = Vec::new();
    for r in runs {
        let (t, s) = r?;
        if t.index == 0 {
            strip = s;
        }
        trials.push(t);
    }
    let bins = bins(&trials, scenario.episode.max_time_s);
    let generated_frames: u64 = trials.iter().map(|t| t.generated_frames as u64).sum();
    let min_wm_ssim = bins.iter().map(|b| b.wm_ssim).min_by(f64::total_cmp);
    Ok(RolloutReport {
        scenario: scenario.name.clone(),
        scenario_file: scenario.source.as_ref().map(|p| p.display().to_string()),
        checkpoint: checkpoint.display().to_string(),
        seed: opts.seed,
        trial_count: opts.trials,
        max_time_s: scenario.episode.max_time_s,
        keep_moving: opts.keep_moving,
        image_px: shape.image_px,
        context_frames: shape.context_frames,
        frame_interval_s: wm.frame_interval_s,
        ddim_steps,
        beats_frozen_every_second: !bins.is_empty()
            && bins.iter().all(|b| b.wm_ssim > b.frozen_ssim),
        above_floor_every_second: min_wm_ssim.is_some_and(|m| m >= SSIM_FLOOR),
        min_wm_ssim,
        ssim_floor: SSIM_FLOOR,
        bins,
        generated_frames,
        wall_time_s,
        wm_frames_per_s: generated_frames as f64 / wall_time_s.max(1e-9),
        threads,
        strip,
        trials,
    })
}

/// The generated frames of `trials` per second of trial time. The loop takes frames in
/// `[0, max_time_s)`; one that its clock arithmetic lets in a hair before the budget ends (and
/// that rounds to `max_time_s` here) belongs to the last second, not to a second of its own.
pub fn bins(trials: &[RolloutTrial], max_time_s: f64) -> Vec<RolloutBin> {
    let last_second = (max_time_s.ceil().max(1.0) as u32) - 1;
    #[derive(Default)]
    struct Sum {
        trials: u32,
        frames: u32,
        sums: [f64; 4],
    }
    let mut sums: std::collections::BTreeMap<u32, Sum> = Default::default();
    for t in trials {
        let mut seen = std::collections::BTreeSet::new();
        for f in t.frames.iter().filter(|f| f.generated) {
            let second = (f.time_s.max(0.0).floor() as u32).min(last_second);
            let s = sums.entry(second).or_default();
            if seen.insert(second) {
                s.trials += 1;
            }
            s.frames += 1;
            for (acc, v) in
                s.sums
                    .iter_mut()
                    .zip([f.wm_ssim, f.frozen_ssim, f.wm_psnr_db, f.frozen_psnr_db])
            {
                *acc += v;
            }
        }
    }
    sums.into_iter()
        .map(|(second, s)| {
            let mean = |k: usize| s.sums[k] / f64::from(s.frames);
            RolloutBin {
                second,
                trials: s.trials,
                frames: s.frames,
                wm_ssim: mean(0),
                frozen_ssim: mean(1),
                wm_psnr_db: mean(2),
                frozen_psnr_db: mean(3),
            }
        })
        .collect()
}

impl RolloutReport {
    /// One row per second.
    pub fn table(&self) -> String {
        let mut s = String::new();
        s.push_str("Second | Trials | Frames | WM SSIM | Frozen SSIM | WM - frozen | WM PSNR (dB) | Frozen PSNR (dB)\n");
        s.push_str("-------+--------+--------+---------+-------------+-------------+--------------+-----------------\n");
        for b in &self.bins {
            s.push_str(&format!(
                "{:>6} | {:>6} | {:>6} | {:>7.3} | {:>11.3} | {:>+11.3} | {:>12.2} | {:>16.2}\n",
                format!("{}-{}", b.second, b.second + 1),
                b.trials,
                b.frames,
                b.wm_ssim,
                b.frozen_ssim,
                b.gain_ssim(),
                b.wm_psnr_db,
                b.frozen_psnr_db,
            ));
        }
        s
    }

    /// The verdict lines under the table.
    pub fn summary(&self) -> String {
        let yes = |b: bool| if b { "yes" } else { "no" };
        let full = self
            .bins
            .iter()
            .filter(|b| b.trials == self.trial_count)
            .count();
        let mut s = format!(
            "beats the frozen frame at every second: {}; min WM SSIM (per-second mean) {}; SSIM >= {:.1} at every second: {}\n",
            yes(self.beats_frozen_every_second),
            self.min_wm_ssim.map_or("-".into(), |m| format!("{m:.3}")),
            self.ssim_floor,
            yes(self.above_floor_every_second),
        );
        s.push_str(&format!(
            "{} trials of up to {:.0} s ({} seconds covered by all {} trials; ends: {}); {} frames generated, {:.1} world-model frames/s over {:.1} s wall on {} threads (whole loop: physics, B-mode eye, model)\n",
            self.trials.len(),
            self.max_time_s,
            full,
            self.trial_count,
            self.end_counts(),
            self.generated_frames,
            self.wm_frames_per_s,
            self.wall_time_s,
            self.threads,
        ));
        s
    }

    /// `completed: 7, time_budget: 3`.
    fn end_counts(&self) -> String {
        let mut counts: std::collections::BTreeMap<&str, usize> = Default::default();
        for t in &self.trials {
            *counts.entry(t.end.as_str()).or_default() += 1;
        }
        counts
            .iter()
            .map(|(k, n)| format!("{k}: {n}"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn shipped(name: &str) -> Scenario {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("..")
            .join("scenarios")
            .join(name);
        Scenario::load(&path).expect("shipped scenario loads")
    }

    fn short(trials: u32, max_time_s: f64, threads: usize) -> RolloutOptions {
        let s = shipped("carotid_wm_imager.toml");
        RolloutOptions {
            trials,
            max_time_s: Some(max_time_s),
            threads,
            ..RolloutOptions::of(&s)
        }
    }

    #[test]
    fn a_short_rollout_of_the_shipped_world_model_is_scored_frame_by_frame() {
        tch::set_num_threads(1);
        let s = shipped("carotid_wm_imager.toml");
        let opts = short(1, 2.5, 1);
        let done = std::sync::atomic::AtomicU32::new(0);
        let r = run_rollout(&s, &opts, &|_| {
            done.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        })
        .expect("rollout");
        assert_eq!(done.into_inner(), 1);
        assert_eq!((r.trial_count, r.trials.len()), (1, 1));
        assert_eq!((r.image_px, r.context_frames), (64, 4));
        let t = &r.trials[0];
        // The first `context_frames` distinct frames are the bootstrap, the rest generated, one
        // per policy step at 30 Hz (no repeats counted).
        assert_eq!(t.bootstrap_frames, 4);
        assert!(t.frames[..4].iter().all(|f| !f.generated));
        assert!(t.frames[4..].iter().all(|f| f.generated));
        assert!(
            (60..=80).contains(&t.generated_frames),
            "{} generated frames in 2.5 s",
            t.generated_frames
        );
        assert!(t.frames.windows(2).all(|w| w[0].time_s < w[1].time_s));
        assert_eq!(t.frames[0].time_s, 0.0);
        assert!(t.last_frame_s <= 2.5, "{}", t.last_frame_s);
        // The eye sees what the loop's imager was bootstrapped from: the same frames.
        for f in &t.frames[..4] {
            assert_eq!(f.wm_ssim, 1.0, "{f:?}");
            assert_eq!(f.wm_psnr_db, PSNR_CAP_DB, "{f:?}");
            assert_eq!(f.frozen_ssim, 1.0, "{f:?}");
        }
        for f in &t.frames {
            for v in [f.wm_ssim, f.frozen_ssim] {
                assert!((-1.0..=1.0).contains(&v), "{f:?}");
            }
            assert!(f.wm_psnr_db.is_finite() && f.frozen_psnr_db.is_finite());
        }
        // The frozen control is the last bootstrap frame: exact at first, then it drifts.
        assert!(t.frames[4..].iter().any(|f| f.frozen_ssim < 1.0));
        // Bins: seconds 0, 1, 2 in order (the last one half), generated frames only.
        let seconds: Vec<u32> = r.bins.iter().map(|b| b.second).collect();
        assert_eq!(seconds, vec![0, 1, 2]);
        assert!(r.bins[2].frames < r.bins[1].frames);
        assert_eq!(
            r.bins.iter().map(|b| b.frames as usize).sum::<usize>(),
            t.generated_frames
        );
        assert!(r.bins.iter().all(|b| b.trials == 1));
        assert_eq!(r.generated_frames, t.generated_frames as u64);
        assert_eq!(
            r.min_wm_ssim,
            r.bins.iter().map(|b| b.wm_ssim).min_by(f64::total_cmp)
        );
        // The strip: 0 s (a bootstrap frame) and 1 s; 5, 10 and 30 s are past the trial.
        let targets: Vec<f64> = r.strip.iter().map(|c| c.target_s).collect();
        assert_eq!(targets, vec![0.0, 1.0]);
        assert!(!r.strip[0].generated && r.strip[1].generated);
        assert!((r.strip[1].time_s - 1.0).abs() < 0.05);
        assert!(r.table().lines().count() == 2 + r.bins.len());
        assert!(r
            .summary()
            .contains("beats the frozen frame at every second"));
    }

    #[test]
    fn a_rollout_is_the_same_on_one_thread_or_two() {
        tch::set_num_threads(1);
        let s = shipped("carotid_wm_imager.toml");
        // With the final-stop wrapper in the loop too (the expert does not reach its last goal
        // in 1 s, so it only passes the expert's moves on).
        let opts = |threads| RolloutOptions {
            keep_moving: true,
            ..short(2, 1.0, threads)
        };
        let a = run_rollout(&s, &opts(1), &|_| {}).expect("rollout");
        let b = run_rollout(&s, &opts(2), &|_| {}).expect("rollout again");
        let measured = |r: &RolloutReport| {
            serde_json::to_string(&(&r.trials, &r.bins, &r.strip)).expect("json")
        };
        assert_eq!(measured(&a), measured(&b));
        assert_ne!(a.trials[0].frames, a.trials[1].frames, "trials differ");
    }

    #[test]
    fn a_b_mode_scenario_is_refused_naming_its_imager_kind() {
        let s = shipped("carotid.toml");
        let e = run_rollout(&s, &RolloutOptions::of(&s), &|_| {}).expect_err("refused");
        let e = format!("{e:#}");
        assert!(e.contains("imager.kind = \"bmode\""), "{e}");
        assert!(e.contains("carotid.toml"), "{e}");
    }

    #[test]
    fn keep_moving_replaces_only_the_final_stop() {
        struct Script(Vec<Decision>);
        impl Policy for Script {
            fn decide(&mut self, _obs: &Observation<'_>) -> Result<Decision, PortError> {
                Ok(self.0.remove(0))
            }
        }
        let mv = Decision {
            axis: controllers::Axis::X,
            bin: controllers::Bin::SmallPos,
            stop: false,
        };
        let stop = Decision { stop: true, ..mv };
        let mut p = KeepMoving {
            inner: Box::new(Script(vec![mv, stop, mv, stop])),
            rng: ChaCha8Rng::seed_from_u64(1),
            after_goals: false,
        };
        let obs = |goal_index| Observation {
            time_s: 0.0,
            images: &[],
            actions: &[],
            goal_index,
            goal_count: 2,
            privileged: None,
        };
        assert_eq!(p.decide(&obs(0)).unwrap(), mv);
        assert!(p.decide(&obs(0)).unwrap().stop, "goal 1's stop stays");
        assert_eq!(p.decide(&obs(1)).unwrap(), mv);
        for _ in 0..20 {
            assert!(
                !p.decide(&obs(1)).unwrap().stop,
                "after the last goal: moves"
            );
        }
    }

    #[test]
    fn bins_average_generated_frames_per_second_and_count_trials() {
        let f = |time_s, generated, wm_ssim| RolloutFrame {
            time_s,
            generated,
            wm_ssim,
            wm_psnr_db: 20.0,
            frozen_ssim: 0.1,
            frozen_psnr_db: 10.0,
        };
        let trial = |frames| RolloutTrial {
            index: 0,
            seed: 0,
            subject: "s".into(),
            end: "completed".into(),
            goals_reached: 2,
            last_frame_s: 0.0,
            bootstrap_frames: 1,
            generated_frames: 0,
            frames,
        };
        let trials = [
            trial(vec![
                f(0.0, false, 1.0),
                f(0.5, true, 0.5),
                f(1.2, true, 0.3),
            ]),
            trial(vec![
                f(0.0, false, 1.0),
                f(0.9, true, 0.7),
                f(2.0, true, 0.1),
            ]),
        ];
        let b = bins(&trials, 2.0);
        assert_eq!(b.len(), 2);
        assert_eq!((b[0].second, b[0].trials, b[0].frames), (0, 2, 2));
        assert!((b[0].wm_ssim - 0.6).abs() < 1e-12);
        // The frame at the budget's end (2.0 s of 2.0 s) counts in the last second.
        assert_eq!((b[1].second, b[1].trials, b[1].frames), (1, 2, 2));
        assert!((b[1].wm_ssim - 0.2).abs() < 1e-12);
        assert!((b[1].gain_ssim() - 0.1).abs() < 1e-12);
    }
}
