//! Policies the application offers besides learned ones: the scripted expert and the descent
//! expert (twin only: they steer on phantom ground truth) and a uniformly random policy (the
//! adversarial ones are the `faults` crate's `adversary`). The baselines that pair one motion
//! source with another stop are in [`crate::baselines`].

use controllers::descent::{self, Answer, CandidateScores, DescentConfig, Distance};
use controllers::primitives::ActionCalibration;
use controllers::{Axis, Bin, Decision, GoalJudge, Observation, Policy, PortError, RelativeMotion};
use phantoms::goals::{GoalTerm, GoalVerdict};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sim::PhantomJudge;

/// How the scripted expert behaves.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExpertConfig {
    /// Probability of a wrong (random) axis/bin at a step, like a sonographer's slip.
    pub error_rate: f64,
    /// Probability of a hesitation (a `none` step).
    pub hesitation_rate: f64,
    /// Standard deviation of the expert's perception of the remaining motion, as a fraction of
    /// each axis's calibration scale.
    pub perception_noise: f64,
    /// Probability per step of missing that the goal is reached (a late stop).
    pub late_stop_rate: f64,
    /// Remaining normalised motion above which the expert uses `large` steps.
    pub large_above: f64,
    /// Remaining normalised motion below which an axis is considered done.
    pub done_below: f64,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        ExpertConfig {
            error_rate: 0.05,
            hesitation_rate: 0.05,
            perception_noise: 0.15,
            late_stop_rate: 0.2,
            large_above: 3.0,
            done_below: 0.3,
        }
    }
}

impl ExpertConfig {
    pub fn validate(&self) -> Result<(), String> {
        for (name, p) in [
            ("error_rate", self.error_rate),
            ("hesitation_rate", self.hesitation_rate),
            ("late_stop_rate", self.late_stop_rate),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(format!(
                    "policy.expert.{name} = {p}: expected a probability in [0, 1]"
                ));
            }
        }
        if !(self.perception_noise >= 0.0 && self.perception_noise.is_finite()) {
            return Err("policy.expert.perception_noise: expected a finite value >= 0".into());
        }
        if !(self.large_above > self.done_below && self.done_below >= 0.0) {
            return Err("policy.expert: expected 0 <= done_below < large_above".into());
        }
        Ok(())
    }
}

/// Steers along the dominant normalised axis of the remaining motion to the goal pose, on the
/// axes a probe can move without breaking contact (z is left to the force controller).
pub struct ScriptedExpert {
    config: ExpertConfig,
    calibration: ActionCalibration,
    rng: ChaCha8Rng,
}

impl ScriptedExpert {
    pub fn new(config: ExpertConfig, calibration: ActionCalibration, seed: u64) -> Self {
        ScriptedExpert {
            config,
            calibration,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    fn gauss(&mut self) -> f64 {
        // Box-Muller: keeps the dependency list short and the stream deterministic.
        let u1: f64 = self.rng.gen_range(f64::EPSILON..1.0);
        let u2: f64 = self.rng.gen();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

fn random_decision(rng: &mut ChaCha8Rng) -> Decision {
    Decision {
        axis: Axis::ALL[rng.gen_range(0..6)],
        bin: Bin::ALL[rng.gen_range(0..5)],
        stop: false,
    }
}

impl Policy for ScriptedExpert {
    fn wants_ground_truth(&self) -> bool {
        true
    }

    fn wants_images(&self) -> bool {
        false
    }

    fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError> {
        let gt = obs.privileged.as_ref().ok_or(PortError::Other {
            port: "policy",
            detail: "the scripted expert needs the twin's ground truth (privileged channel)".into(),
        })?;
        if gt.goal_reached && self.rng.gen::<f64>() >= self.config.late_stop_rate {
            return Ok(Decision {
                axis: Axis::X,
                bin: Bin::None,
                stop: true,
            });
        }
        if self.rng.gen::<f64>() < self.config.error_rate {
            return Ok(random_decision(&mut self.rng));
        }
        let none = Decision {
            axis: Axis::X,
            bin: Bin::None,
            stop: false,
        };
        if self.rng.gen::<f64>() < self.config.hesitation_rate {
            return Ok(none);
        }
        let remaining = RelativeMotion::between(&gt.true_tcp_pose, &gt.goal_tcp_pose);
        let mut n = self.calibration.normalise(&remaining);
        n[Axis::Z.index()] = 0.0;
        for v in n.iter_mut() {
            *v += self.config.perception_noise * self.gauss();
        }
        n[Axis::Z.index()] = 0.0;
        let (best, mag) = n
            .iter()
            .enumerate()
            .map(|(d, v)| (d, v.abs()))
            .fold((0, 0.0), |acc, x| if x.1 > acc.1 { x } else { acc });
        if mag < self.config.done_below {
            return Ok(none);
        }
        let positive = n[best] > 0.0;
        let bin = match (mag >= self.config.large_above, positive) {
            (true, true) => Bin::LargePos,
            (true, false) => Bin::LargeNeg,
            (false, true) => Bin::SmallPos,
            (false, false) => Bin::SmallNeg,
        };
        Ok(Decision {
            axis: Axis::ALL[best],
            bin,
            stop: false,
        })
    }
}

/// Uniformly random axis and bin, stopping with a fixed probability: the floor any learned policy
/// must clear.
pub struct RandomPolicy {
    rng: ChaCha8Rng,
    stop_probability: f64,
}

impl RandomPolicy {
    pub fn new(seed: u64, stop_probability: f64) -> Self {
        RandomPolicy {
            rng: ChaCha8Rng::seed_from_u64(seed),
            stop_probability,
        }
    }
}

impl Policy for RandomPolicy {
    fn wants_images(&self) -> bool {
        false
    }

    fn decide(&mut self, _obs: &Observation<'_>) -> Result<Decision, PortError> {
        if self.rng.gen::<f64>() < self.stop_probability {
            return Ok(Decision {
                axis: Axis::X,
                bin: Bin::None,
                stop: true,
            });
        }
        Ok(random_decision(&mut self.rng))
    }
}

/// The descent expert's settings (`[policy] kind = "descent"`): the labeller's rules
/// (`controllers::descent`) plus DART-style noise for data collection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DescentExpertConfig {
    /// Stop once the goal is reached below this distance (1.0 = the tolerance).
    pub stop_below: f64,
    /// Least improvement of the distance that counts.
    pub min_gain: f64,
    /// Rotations only while the rotational part of the distance is above this.
    pub rotation_term_above: f64,
    /// Translations first only while the translational part is above this.
    pub translation_term_above: f64,
    /// Turn about the beam rather than rock where that gains at least this share as much.
    pub beam_rotation_preference: f64,
    /// Probability per decision of a uniformly random moving action instead of the answer
    /// (noise injection while collecting data; 0 in campaigns).
    pub random_action_rate: f64,
}

impl Default for DescentExpertConfig {
    fn default() -> Self {
        let d = DescentConfig::default();
        DescentExpertConfig {
            stop_below: d.stop_below,
            min_gain: d.min_gain,
            rotation_term_above: d.rotation_term_above,
            translation_term_above: d.translation_term_above,
            beam_rotation_preference: d.beam_rotation_preference,
            random_action_rate: 0.0,
        }
    }
}

impl DescentExpertConfig {
    pub fn descent(&self) -> DescentConfig {
        DescentConfig {
            stop_below: self.stop_below,
            min_gain: self.min_gain,
            rotation_term_above: self.rotation_term_above,
            translation_term_above: self.translation_term_above,
            beam_rotation_preference: self.beam_rotation_preference,
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        self.descent()
            .validate()
            .map_err(|e| format!("policy.{}", e.trim_start_matches("descent.")))?;
        if !(0.0..=1.0).contains(&self.random_action_rate) {
            return Err(format!(
                "policy.random_action_rate = {}: expected a probability in [0, 1]",
                self.random_action_rate
            ));
        }
        Ok(())
    }
}

/// Terms the labeller leaves out of its distance: the contact term belongs to the force
/// controller (z is never proposed).
const UNDESCENDED_TERMS: [&str; 1] = ["contact"];
/// Above this turn error (about the beam, to a longitudinal view) the labeller turns first.
pub const TURN_FIRST_RAD: f64 = 15.0 * std::f64::consts::PI / 180.0;

/// Terms that only rotations change.
const ROTATIONAL_TERMS: [&str; 3] = ["tilt", "rotation", "approach"];
/// Terms the probe's x / y translations change most.
const TRANSLATIONAL_TERMS: [&str; 3] = ["lateral", "height", "out_of_plane"];

/// The descent distance of a set of goal terms: the verdict's distance without the contact term.
pub fn descent_distance(terms: &[GoalTerm]) -> Distance {
    let (mut total, mut rot, mut trans) = (0.0, 0.0, 0.0);
    for t in terms {
        if UNDESCENDED_TERMS.contains(&t.name) {
            continue;
        }
        let v = (t.error / t.tolerance).powi(2);
        total += v;
        if ROTATIONAL_TERMS.contains(&t.name) {
            rot += v;
        }
        if TRANSLATIONAL_TERMS.contains(&t.name) {
            trans += v;
        }
    }
    Distance {
        total: total.sqrt(),
        rotational: rot.sqrt(),
        translational: trans.sqrt(),
    }
}

/// The labeller's view of one decision: its answer, every candidate's score and the verdict.
#[derive(Clone, Debug)]
pub struct DescentLabel {
    pub answer: Answer,
    pub scores: CandidateScores,
    pub verdict: GoalVerdict,
}

/// Greedy descent of the active goal's distance over the action primitives, on the twin's
/// ground truth (it scores each candidate motion from the true probe pose against the goal at
/// the present instant). The labeller the visual policy learns from, and its upper bound.
pub struct DescentExpert {
    config: DescentExpertConfig,
    descent: DescentConfig,
    calibration: ActionCalibration,
    judge: PhantomJudge,
    rng: ChaCha8Rng,
}

impl DescentExpert {
    pub fn new(
        config: DescentExpertConfig,
        calibration: ActionCalibration,
        judge: PhantomJudge,
        seed: u64,
    ) -> Self {
        DescentExpert {
            descent: config.descent(),
            config,
            calibration,
            judge,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// The clean answer for goal `goal_index` at the twin's present state.
    pub fn label(&self, goal_index: usize) -> Result<DescentLabel, PortError> {
        let (pose, indentation_m, time_s) = self.judge.probe_in_phantom();
        let goal = self.judge.goal_instant(goal_index, time_s)?;
        let (phantom, tol) = (self.judge.phantom(), self.judge.tolerances());
        let verdict = goal.verdict(phantom, &pose, indentation_m, tol);
        let scores = descent::score(&pose, &self.calibration, |p| {
            descent_distance(&goal.terms(phantom, p, indentation_m, tol))
        });
        let mut answer = descent::answer(&scores, verdict.reached, &self.descent);
        // The turn to a longitudinal view is planned: seen from a transverse pose the
        // longitudinal terms are ill-defined (the axis's inclination in an image it barely
        // lies in), and the tilt they also hold is the same for either turning direction, so
        // greedy steps there rock the probe or turn it the mirrored way. Inside
        // `TURN_FIRST_RAD` the descent takes over.
        if let Some(turn) = goal.turn_error(&pose) {
            if turn.abs() > TURN_FIRST_RAD {
                let bin = if turn > 0.0 {
                    Bin::LargePos
                } else {
                    Bin::LargeNeg
                };
                answer = Answer {
                    decision: Decision {
                        axis: Axis::Rz,
                        bin,
                        stop: false,
                    },
                    gain: scores.gain(Axis::Rz, bin),
                };
            }
        }
        Ok(DescentLabel {
            answer,
            scores,
            verdict,
        })
    }

    /// Whether the goal is reached now (the oracle stop of the baselines).
    pub fn reached(&mut self, goal_index: usize) -> Result<bool, PortError> {
        self.judge.judge(goal_index).map(|v| v.reached)
    }
}

/// A uniformly random moving action (never z, never `none`).
pub fn random_moving(rng: &mut ChaCha8Rng) -> Decision {
    Decision {
        axis: descent::MOVING_AXES[rng.gen_range(0..descent::MOVING_AXES.len())],
        bin: descent::MOVING_BINS[rng.gen_range(0..descent::MOVING_BINS.len())],
        stop: false,
    }
}

impl Policy for DescentExpert {
    fn wants_images(&self) -> bool {
        false
    }

    fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError> {
        let label = self.label(obs.goal_index)?;
        tracing::debug!(
            time_s = obs.time_s,
            goal = obs.goal_index,
            distance = label.scores.now.total,
            translational = label.scores.now.translational,
            rotational = label.scores.now.rotational,
            reached = label.verdict.reached,
            axis = label.answer.decision.axis.name(),
            bin = label.answer.decision.bin.name(),
            stop = label.answer.decision.stop,
            gain = label.answer.gain,
            terms = ?label
                .verdict
                .terms
                .iter()
                .map(|t| format!("{}={:.2}", t.name, t.error / t.tolerance))
                .collect::<Vec<_>>(),
            "descent"
        );
        if self.config.random_action_rate > 0.0
            && self.rng.gen::<f64>() < self.config.random_action_rate
        {
            return Ok(random_moving(&mut self.rng));
        }
        Ok(label.answer.decision)
    }
}
