//! End to end on a toy task: a bright bar in the frame sits where the probe is relative to the
//! goal (two goals, 5 mm apart, so the goal index matters); a descent labeller on the true
//! offset labels noisy demonstrations; the tiny network trains; the policy then runs the toy
//! loop through the `Policy` port and must beat random motion with an oracle stop.

use controllers::primitives::ActionCalibration;
use controllers::{Axis, Bin, Frame, Observation, Policy, RelativeMotion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::data::{Step, StopBand, VisualDataset};
use super::features::{frame_pixels, IMAGE_PX};
use super::model::{VisualConfig, VisualModel};
use super::net::VisualNetConfig;
use super::policy::{step_motion, VisualPolicy, VisualPolicyOptions};
use super::train::{evaluate, train, TrainConfig};

fn calibration() -> ActionCalibration {
    ActionCalibration {
        scales: [1e-3, 1e-3, 3e-4, 0.014, 0.014, 0.014],
        none_below: [0.15; 6],
        large_from: [0.65; 6],
        small_step: [3e-4, 3e-4, 1e-4, 0.0044, 0.0044, 0.0044],
        large_step: [1e-3, 1e-3, 3e-4, 0.014, 0.014, 0.014],
    }
}

/// Goal centres (mm of probe x) and the tolerance.
const GOALS_MM: [f64; 2] = [0.0, 5.0];
const TOL_MM: f64 = 1.5;

/// The frame at probe position `x_mm`: a bar at the column of the anatomy, which moves opposite
/// to the probe, plus fixed speckle.
fn frame(x_mm: f64, time_s: f64) -> Frame {
    let px = IMAGE_PX;
    let col = (px as f64 / 2.0 - x_mm * 2.0).round() as i64;
    let mut pixels = vec![0u8; px * px];
    for r in 0..px {
        for c in 0..px {
            let speckle = ((r * 31 + c * 17) % 23) as u8 * 3;
            let bar = if (c as i64 - col).abs() <= 1 { 180 } else { 0 };
            pixels[r * px + c] = speckle.saturating_add(bar);
        }
    }
    Frame {
        time_s,
        width: px,
        height: px,
        pixels,
    }
}

fn distance(x_mm: f64, goal: usize) -> f64 {
    (x_mm - GOALS_MM[goal]).abs() / TOL_MM
}

/// The descent labeller of the toy: the x step that reduces the distance most; stop inside.
fn label(x_mm: f64, goal: usize, cal: &ActionCalibration) -> (Axis, Bin, bool, [f32; 30]) {
    let d0 = distance(x_mm, goal);
    let mut gains = [f32::NAN; 30];
    let mut best = (Bin::None, f64::NEG_INFINITY);
    for bin in [Bin::LargeNeg, Bin::SmallNeg, Bin::SmallPos, Bin::LargePos] {
        let dx = cal.motion(Axis::X, bin).0[0] * 1e3;
        let g = d0 - distance(x_mm + dx, goal);
        gains[bin.index()] = g as f32;
        if g > best.1 {
            best = (bin, g);
        }
    }
    if d0 < 0.6 {
        return (Axis::X, Bin::None, true, gains);
    }
    (Axis::X, best.0, false, gains)
}

fn step_world(x_mm: &mut f64, d: controllers::Decision, cal: &ActionCalibration) -> RelativeMotion {
    let m = cal.motion(d.axis, d.bin);
    *x_mm += m.0[0] * 1e3;
    m
}

/// Noisy-expert demonstrations labelled by the clean labeller.
fn demonstrations(episodes: usize, seed: u64) -> VisualDataset {
    let cal = calibration();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let band = StopBand::default();
    let mut data = VisualDataset {
        task: "toy".into(),
        goal_count: 2,
        source: "toy".into(),
        trajectories: Vec::new(),
    };
    for _ in 0..episodes {
        let goal = rng.gen_range(0..2);
        let mut x = GOALS_MM[goal] + rng.gen_range(-9.0..9.0);
        let mut rows = Vec::new();
        let mut last: Option<RelativeMotion> = None;
        for k in 0..40 {
            let (axis, bin, stop, gains) = label(x, goal, &cal);
            let actions: Vec<RelativeMotion> = last.into_iter().collect();
            let images = [frame(x, k as f64 * 0.1)];
            let obs = Observation {
                time_s: 0.0,
                images: &images,
                actions: &actions,
                goal_index: goal,
                goal_count: 2,
                privileged: None,
            };
            let d = distance(x, goal);
            rows.push(Step {
                pixels: frame_pixels(&images[0]),
                motion: step_motion(&obs, k == 0),
                goal: goal as u8,
                axis: axis.index() as u8,
                bin: bin.index() as u8,
                stop: band.label(true, d),
                distance: d as f32,
                gains,
                aux: [
                    ((x - GOALS_MM[goal]) / TOL_MM).clamp(-5.0, 5.0) as f32,
                    0.0,
                    0.0,
                    0.0,
                ],
            });
            if stop && rng.gen_bool(0.3) {
                break;
            }
            let decision = if rng.gen_bool(0.3) {
                controllers::Decision {
                    axis: Axis::X,
                    bin: [Bin::LargeNeg, Bin::SmallNeg, Bin::SmallPos, Bin::LargePos]
                        [rng.gen_range(0..4)],
                    stop: false,
                }
            } else {
                controllers::Decision {
                    axis,
                    bin,
                    stop: false,
                }
            };
            last = Some(step_world(&mut x, decision, &cal));
        }
        data.trajectories.push(rows);
    }
    data
}

/// Runs `policy` from `starts` and counts the episodes that stop inside the goal.
fn success_rate(policy: &mut dyn Policy, starts: &[(usize, f64)], oracle_stop: bool) -> f64 {
    let cal = calibration();
    let mut ok = 0;
    for &(goal, x0) in starts {
        policy.reset();
        let mut x = x0;
        let mut last: Option<RelativeMotion> = None;
        for k in 0..60 {
            let actions: Vec<RelativeMotion> = last.into_iter().collect();
            let images = [frame(x, k as f64 * 0.1)];
            let obs = Observation {
                time_s: k as f64 * 0.1,
                images: &images,
                actions: &actions,
                goal_index: goal,
                goal_count: 2,
                privileged: None,
            };
            let d = policy.decide(&obs).expect("decide");
            let inside = distance(x, goal) <= 1.0;
            if (oracle_stop && inside) || d.stop {
                ok += usize::from(inside);
                break;
            }
            last = Some(step_world(&mut x, d, &cal));
        }
    }
    ok as f64 / starts.len() as f64
}

struct RandomMotion(ChaCha8Rng);
impl Policy for RandomMotion {
    fn decide(
        &mut self,
        _obs: &Observation<'_>,
    ) -> Result<controllers::Decision, controllers::PortError> {
        Ok(controllers::Decision {
            axis: Axis::X,
            bin: [Bin::LargeNeg, Bin::SmallNeg, Bin::SmallPos, Bin::LargePos]
                [self.0.gen_range(0..4)],
            stop: false,
        })
    }
}

#[test]
fn tiny_visual_policy_learns_the_toy_task_and_beats_its_baselines() {
    tch::set_num_threads(1);
    let train_set = demonstrations(160, 1);
    let held_out = demonstrations(30, 2);
    let mut model = VisualModel::new(
        VisualConfig {
            net: VisualNetConfig::tiny(),
            ..VisualConfig::default()
        },
        "toy",
        2,
        calibration(),
        tch::Device::Cpu,
    )
    .unwrap();
    // The weights and dropout masks are a function of the seeds alone (`crate::seeded`); before,
    // they came from libtorch's global generator, so this test's outcome depended on what the
    // other tests drew meanwhile (0.70 in a full run, >= 0.8 alone). Deterministic now, it is
    // still marginal across seeds: with model and training seeds 1-5 at 8 epochs, 3 of 5 reach
    // 0.8 (the others 0.65 and 0.75); the default seeds do (at 4 epochs they reached 0.75).
    let cfg = TrainConfig {
        epochs: 8,
        batch_size: 32,
        lr: 3e-3,
        ..TrainConfig::default()
    };
    let report = train(&mut model, &[&train_set], &cfg, &mut |_| {}).unwrap();
    assert!(
        report.epoch_loss.last() < report.epoch_loss.first(),
        "{report:?}"
    );
    let m = evaluate(&model, &[&held_out], 0.8).unwrap();
    assert!(
        m.improving_share > m.random_improving_share + 0.3,
        "offline: {m:?}"
    );
    assert!(
        m.axis_accuracy >= m.majority_axis_rate - 1e-9,
        "only x is labelled: {m:?}"
    );

    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let starts: Vec<(usize, f64)> = (0..30)
        .map(|_| {
            let g = rng.gen_range(0..2);
            (g, GOALS_MM[g] + rng.gen_range(-8.0..8.0))
        })
        .filter(|(g, x)| distance(*x, *g) > 1.5)
        .collect();
    let mut learned = VisualPolicy::new(model, VisualPolicyOptions::default());
    let learned_rate = success_rate(&mut learned, &starts, false);
    let random_rate = success_rate(
        &mut RandomMotion(ChaCha8Rng::seed_from_u64(4)),
        &starts,
        true,
    );
    assert!(
        learned_rate >= 0.8 && learned_rate > random_rate + 0.2,
        "learned {learned_rate:.2} vs random motion + oracle stop {random_rate:.2}"
    );
}
