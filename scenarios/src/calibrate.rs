//! Fitting the action-primitive calibration from data (paper, section II-C: "bin boundaries
//! calibrated from the training set").
//!
//! The data are human-like freehand probe trajectories on the training subjects: from a start
//! drawn like a trial's, through each goal of the task in order, with minimum-jerk segments whose
//! durations follow the distance at sonographer speeds (~8 mm/s, ~5 deg/s) with random tempo, plus
//! hand tremor. They are sampled at the policy rate, turned into relative motions a(t -> t+1) in
//! the probe frame exactly as the world-model dataset does, and fitted by
//! [`ActionCalibration::fit`]. Real recordings in the dataset format can replace these.

use anyhow::{bail, Result};
use controllers::primitives::{ActionCalibration, RelativeMotion};
use controllers::seed::{stream_seed, trial_seed};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use phantoms::goals;
use phantoms::Phantom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::scenario::{Scenario, SubjectSelection};
use crate::trial::{sample_start_pose, CampaignContext};

/// Sonographer-like speeds and tremor of the synthetic trajectories.
#[derive(Clone, Debug)]
pub struct SweepConfig {
    pub trials: u32,
    pub seed: u64,
    pub rate_hz: f64,
    pub speed_m_s: f64,
    pub angular_speed_rad_s: f64,
    /// Tremor: standard deviation per sample (m, rad).
    pub tremor_m: f64,
    pub tremor_rad: f64,
}

impl Default for SweepConfig {
    fn default() -> Self {
        SweepConfig {
            trials: 40,
            seed: 7,
            rate_hz: 30.0,
            speed_m_s: 0.008,
            angular_speed_rad_s: 5f64.to_radians(),
            tremor_m: 2e-5,
            tremor_rad: 2e-4,
        }
    }
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
    let u2: f64 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Minimum-jerk interpolation between two poses, `s` in [0, 1].
fn min_jerk(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let u = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
    let t = a.translation.vector.lerp(&b.translation.vector, u);
    let r = a.rotation.slerp(&b.rotation, u);
    Isometry3::from_parts(Translation3::from(t), r)
}

/// The relative motions of one trajectory through every goal of the scenario's task.
fn trajectory_motions(
    phantom: &Phantom,
    scenario: &Scenario,
    ctx: &CampaignContext,
    cfg: &SweepConfig,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<RelativeMotion>> {
    let task = scenario.task.phantom_task();
    let (mut pose, _) = sample_start_pose(phantom, scenario, task, &ctx.tolerances, rng)?;
    let dt = 1.0 / cfg.rate_hz;
    let mut samples = vec![pose];
    for k in 0..task.goal_count() {
        let goal = goals::target_pose(phantom, task, k, 0.0);
        let rel = pose.inverse() * goal;
        let lin = rel.translation.vector.norm();
        let ang = rel.rotation.angle();
        let tempo = rng.gen_range(0.7..1.6);
        let duration = (lin / cfg.speed_m_s)
            .max(ang / cfg.angular_speed_rad_s)
            .max(0.5)
            * tempo;
        let n = (duration / dt).ceil() as usize;
        for i in 1..=n {
            let p = min_jerk(&pose, &goal, i as f64 / n as f64);
            let shake = Isometry3::from_parts(
                Translation3::new(cfg.tremor_m * gauss(rng), cfg.tremor_m * gauss(rng), 0.0),
                UnitQuaternion::from_scaled_axis(Vector3::new(
                    cfg.tremor_rad * gauss(rng),
                    cfg.tremor_rad * gauss(rng),
                    cfg.tremor_rad * gauss(rng),
                )),
            );
            samples.push(p * shake);
        }
        // A pause at the goal, as a sonographer holds a standard plane.
        let hold = (rng.gen_range(0.3..1.0) / dt) as usize;
        for _ in 0..hold {
            samples.push(goal);
        }
        pose = goal;
    }
    Ok(samples
        .windows(2)
        .map(|w| RelativeMotion::between(&w[0], &w[1]))
        .collect())
}

/// Collects motions from every scenario (on its training subjects) and fits a calibration.
pub fn fit_calibration(
    scenarios: &[Scenario],
    cfg: &SweepConfig,
) -> Result<(ActionCalibration, usize)> {
    let mut motions = Vec::new();
    for base in scenarios {
        let mut s = base.clone();
        s.subjects = SubjectSelection::Group("train".into());
        let ctx = CampaignContext::new(&s)?;
        for i in 0..cfg.trials {
            let seed = trial_seed(cfg.seed, u64::from(i));
            let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(seed, "calibration_sweep"));
            let k = i as usize % ctx.subjects.len();
            let phantom = ctx.phantom(k, phantoms::MotionConfig::default());
            motions.extend(trajectory_motions(&phantom, &s, &ctx, cfg, &mut rng)?);
        }
    }
    if motions.is_empty() {
        bail!("no motions collected");
    }
    let cal = ActionCalibration::fit(&motions)?;
    Ok((cal, motions.len()))
}
