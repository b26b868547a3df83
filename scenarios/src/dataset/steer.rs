//! The policies that drive the probe while a trajectory is recorded.
//!
//! Both wrap the scripted expert and feed it a target of their own instead of the loop's goal
//! protocol, so a trajectory never ends early on a final stop: directed scans walk the task's
//! goals in order and start the protocol again after the last one (a re-scan), random sweeps
//! steer toward random waypoints around the neck with a noisy, slip-prone expert. A stop the
//! expert calls is turned into a goal arrival (directed) or a new waypoint (sweep); the loop
//! only ever sees motions and holds.

use std::sync::Arc;

use controllers::{
    Axis, Bin, Decision, GoalJudge, GroundTruth, Observation, Policy, PortError, RelativeMotion,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use phantoms::goals::{self, Task};
use phantoms::Phantom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::{PhantomJudge, SharedTwin};

use crate::policies::{ExpertConfig, ScriptedExpert};

/// A goal reached during a directed scan: goal index and the simulated time of the stop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArrivalEvent {
    pub goal: usize,
    pub time_s: f64,
}

/// Random-sweep waypoints: offsets from a goal pose of either task, in that pose's probe frame.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepConfig {
    pub x_m: f64,
    pub y_m: f64,
    pub tilt_rad: f64,
    pub rz_rad: f64,
    /// A waypoint counts as reached within these (x/y, rotations); z is the force controller's.
    pub reach_m: f64,
    pub reach_rad: f64,
    /// A waypoint not reached in this long is replaced (it may lie where the probe cannot go).
    pub give_up_s: f64,
}

impl Default for SweepConfig {
    fn default() -> Self {
        SweepConfig {
            x_m: 0.015,
            y_m: 0.02,
            tilt_rad: 10f64.to_radians(),
            rz_rad: 25f64.to_radians(),
            reach_m: 0.003,
            reach_rad: 3f64.to_radians(),
            give_up_s: 8.0,
        }
    }
}

enum Target {
    Goals {
        judge: PhantomJudge,
        goal_count: usize,
        active: usize,
    },
    Sweep(Box<Sweep>),
}

struct Sweep {
    twin: SharedTwin,
    phantom: Arc<Phantom>,
    base_from_phantom: Isometry3<f64>,
    config: SweepConfig,
    rng: ChaCha8Rng,
    /// The waypoint (base frame) and when it was drawn.
    waypoint: Option<(Isometry3<f64>, f64)>,
}

/// The recording policy (see the module docs).
pub struct SteeringPolicy {
    expert: ScriptedExpert,
    target: Target,
    arrivals: Vec<ArrivalEvent>,
    waypoints: u32,
}

impl SteeringPolicy {
    /// Walks the goals of `judge`'s task in order, again and again.
    pub fn directed(expert: ScriptedExpert, judge: PhantomJudge, task: Task) -> Self {
        SteeringPolicy {
            expert,
            target: Target::Goals {
                judge,
                goal_count: task.goal_count(),
                active: 0,
            },
            arrivals: Vec::new(),
            waypoints: 0,
        }
    }

    /// Sweeps between random waypoints drawn from `seed`.
    pub fn sweep(
        expert: ScriptedExpert,
        twin: SharedTwin,
        phantom: Arc<Phantom>,
        base_from_phantom: Isometry3<f64>,
        config: SweepConfig,
        seed: u64,
    ) -> Self {
        SteeringPolicy {
            expert,
            target: Target::Sweep(Box::new(Sweep {
                twin,
                phantom,
                base_from_phantom,
                config,
                rng: ChaCha8Rng::seed_from_u64(seed),
                waypoint: None,
            })),
            arrivals: Vec::new(),
            waypoints: 0,
        }
    }

    /// The goals reached so far, in time order.
    pub fn arrivals(&self) -> &[ArrivalEvent] {
        &self.arrivals
    }

    /// Waypoints a sweep has used.
    pub fn waypoints(&self) -> u32 {
        self.waypoints
    }

    fn ground_truth(&mut self, now_s: f64) -> Result<GroundTruth, PortError> {
        match &mut self.target {
            Target::Goals { judge, active, .. } => {
                judge.ground_truth(*active).ok_or(PortError::Other {
                    port: "policy",
                    detail: format!("no ground truth for goal {active}"),
                })
            }
            Target::Sweep(sweep) => {
                let Sweep {
                    twin,
                    phantom,
                    base_from_phantom,
                    config,
                    rng,
                    waypoint,
                } = sweep.as_mut();
                let current = twin.borrow().true_probe_pose();
                let stale = waypoint.is_none_or(|(_, since)| now_s - since > config.give_up_s);
                if stale {
                    let w = draw_waypoint(phantom, config, rng);
                    *waypoint = Some((*base_from_phantom * w, now_s));
                    self.waypoints += 1;
                }
                let (goal, _) = waypoint.expect("drawn above");
                let a = RelativeMotion::between(&current, &goal).0;
                let reached = a[0].abs() < config.reach_m
                    && a[1].abs() < config.reach_m
                    && a[3..].iter().all(|r| r.abs() < config.reach_rad);
                Ok(GroundTruth {
                    goal_distance: (a[0].hypot(a[1])) / config.reach_m,
                    goal_reached: reached,
                    true_tcp_pose: current,
                    goal_tcp_pose: goal,
                })
            }
        }
    }

    /// The expert called a stop: record it and move the target on.
    fn on_stop(&mut self, now_s: f64) {
        match &mut self.target {
            Target::Goals {
                goal_count, active, ..
            } => {
                self.arrivals.push(ArrivalEvent {
                    goal: *active,
                    time_s: now_s,
                });
                *active = (*active + 1) % *goal_count;
            }
            Target::Sweep(sweep) => sweep.waypoint = None,
        }
    }
}

/// A waypoint in the phantom frame: a random goal pose of either task, moved in its probe frame.
fn draw_waypoint(phantom: &Phantom, c: &SweepConfig, rng: &mut ChaCha8Rng) -> Isometry3<f64> {
    let task = if rng.gen_bool(0.5) {
        Task::Carotid
    } else {
        Task::Thyroid
    };
    let k = rng.gen_range(0..task.goal_count());
    let anchor = goals::target_pose(phantom, task, k, 0.0);
    let mut sym = |h: f64| rng.gen_range(-h..=h);
    let offset = Isometry3::from_parts(
        Translation3::new(sym(c.x_m), sym(c.y_m), 0.0),
        UnitQuaternion::from_euler_angles(sym(c.tilt_rad), sym(c.tilt_rad), sym(c.rz_rad)),
    );
    anchor * offset
}

impl Policy for SteeringPolicy {
    fn wants_images(&self) -> bool {
        false
    }

    fn reset(&mut self) {
        self.expert.reset();
    }

    fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError> {
        let gt = self.ground_truth(obs.time_s)?;
        let seen = Observation {
            privileged: Some(gt),
            ..obs.clone()
        };
        let d = self.expert.decide(&seen)?;
        if d.stop {
            self.on_stop(obs.time_s);
            return Ok(Decision {
                axis: Axis::X,
                bin: Bin::None,
                stop: false,
            });
        }
        Ok(d)
    }
}

/// The expert of a directed scan: the scenario defaults with per-trajectory jitter, so the
/// dataset holds careful and sloppy operators.
pub fn directed_expert(rng: &mut ChaCha8Rng) -> ExpertConfig {
    ExpertConfig {
        error_rate: rng.gen_range(0.02..0.10),
        hesitation_rate: rng.gen_range(0.02..0.12),
        perception_noise: rng.gen_range(0.10..0.25),
        late_stop_rate: rng.gen_range(0.1..0.4),
        ..ExpertConfig::default()
    }
}

/// The expert of a random sweep: noisy and slip-prone.
pub fn sweep_expert(rng: &mut ChaCha8Rng) -> ExpertConfig {
    ExpertConfig {
        error_rate: rng.gen_range(0.2..0.35),
        hesitation_rate: rng.gen_range(0.02..0.08),
        perception_noise: rng.gen_range(0.3..0.6),
        late_stop_rate: 0.0,
        ..ExpertConfig::default()
    }
}
