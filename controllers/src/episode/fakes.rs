//! Small fake ports for the episode's tests, on the ideal Cartesian arm (`crate::testing`): a
//! clock that jumps to each deadline, a servo that is exactly where it was told, a live F/T
//! sensor in free air, and a scripted policy, imager and judge. The loop-level tests and each
//! stage's unit tests share them.

use std::cell::Cell;
use std::rc::Rc;

use nalgebra::Vector3;

use crate::ports::{
    Arm, ArmState, Clock, Decision, ForceTorqueSensor, Frame, GoalJudge, GoalVerdict, Imager,
    Observation, Policy, PortError, StopKind, WrenchSample, JOINTS,
};
use crate::primitives::{Axis, Bin};
use crate::testing::state_at;
use crate::wrench::Wrench;

/// Trial time shared by the fakes: the clock advances it, the arm and the sensor stamp their
/// readings with it.
#[derive(Clone, Default)]
pub struct Time(pub Rc<Cell<f64>>);

impl Time {
    pub fn now(&self) -> f64 {
        self.0.get()
    }
    pub fn set(&self, time_s: f64) {
        self.0.set(time_s);
    }
}

pub struct FakeClock {
    pub time: Time,
    /// Waits for this time or later fail.
    pub fail_from_s: Option<f64>,
}

impl FakeClock {
    /// A clock on `time` that never fails.
    pub fn new(time: &Time) -> FakeClock {
        FakeClock {
            time: time.clone(),
            fail_from_s: None,
        }
    }
}

impl Clock for FakeClock {
    fn now_s(&self) -> f64 {
        self.time.now()
    }
    fn wait_until(&mut self, time_s: f64) -> Result<(), PortError> {
        if self.fail_from_s.is_some_and(|f| time_s >= f) {
            return Err(PortError::Fault {
                port: "clock",
                detail: "timer died".into(),
            });
        }
        if time_s > self.time.now() {
            self.time.0.set(time_s);
        }
        Ok(())
    }
}

/// An ideal servo: it is at its last target, measured now; after a stop it ignores targets.
pub struct FakeArm {
    pub time: Time,
    pub q: [f64; JOINTS],
    pub targets: u64,
    pub stops: Vec<StopKind>,
    /// What `stop` answers (the stop is still booked in `stops`).
    pub stop_error: Option<PortError>,
    /// Every state read fails (a link that is down from the start).
    pub read_error: Option<PortError>,
    pub stopped: bool,
}

impl FakeArm {
    /// A working arm at `q`.
    pub fn new(time: &Time, q: [f64; JOINTS]) -> FakeArm {
        FakeArm {
            time: time.clone(),
            q,
            targets: 0,
            stops: Vec::new(),
            stop_error: None,
            read_error: None,
            stopped: false,
        }
    }
}

impl Arm for FakeArm {
    fn read_state(&mut self) -> Result<ArmState, PortError> {
        if let Some(e) = &self.read_error {
            return Err(e.clone());
        }
        Ok(state_at(self.q, self.time.now()))
    }
    fn stream_joint_target(&mut self, target_rad: &[f64; JOINTS]) -> Result<(), PortError> {
        if !self.stopped {
            self.q = *target_rad;
            self.targets += 1;
        }
        Ok(())
    }
    fn stop(&mut self, kind: StopKind) -> Result<(), PortError> {
        self.stops.push(kind);
        self.stopped = true;
        match &self.stop_error {
            Some(e) => Err(e.clone()),
            None => Ok(()),
        }
    }
}

/// A live sensor in free air: a constant offset (the bias a tare removes) plus a few hundredths
/// of a newton of deterministic noise, so the stuck-sensor rule never sees a repeat.
pub struct FakeFt {
    pub time: Time,
    pub offset_n: f64,
    pub reads: u64,
}

impl FakeFt {
    /// A sensor with a bias of `offset_n` pressing along the probe.
    pub fn new(time: &Time, offset_n: f64) -> FakeFt {
        FakeFt {
            time: time.clone(),
            offset_n,
            reads: 0,
        }
    }
}

impl ForceTorqueSensor for FakeFt {
    fn read_wrench(&mut self) -> Result<WrenchSample, PortError> {
        let noise = 0.01 * (self.reads % 3) as f64;
        self.reads += 1;
        Ok(WrenchSample {
            time_s: self.time.now(),
            wrench: Wrench::new(
                Vector3::new(0.0, 0.0, -(self.offset_n + noise)),
                Vector3::zeros(),
            ),
            overloaded: false,
        })
    }
}

#[derive(Default)]
pub struct FakeImager {
    pub captures: u64,
    /// Captures from this index on fail (a frozen or lost video stream).
    pub fail_from: Option<u64>,
}

impl FakeImager {
    /// A stream that never fails.
    pub fn new() -> FakeImager {
        FakeImager {
            captures: 0,
            fail_from: None,
        }
    }
}

impl Imager for FakeImager {
    fn capture(&mut self) -> Result<Frame, PortError> {
        let n = self.captures;
        self.captures += 1;
        if self.fail_from.is_some_and(|f| n >= f) {
            return Err(PortError::Timeout {
                port: "imager",
                timeout_s: 0.1,
            });
        }
        Ok(Frame {
            time_s: 0.0,
            width: 2,
            height: 2,
            pixels: vec![0; 4],
        })
    }
}

/// Always the same motion; says stop on every `stop_every`-th decision.
pub struct ScriptedPolicy {
    pub axis: Axis,
    pub bin: Bin,
    pub stop_every: Option<u64>,
    pub decisions: u64,
    pub resets: u32,
    /// The active goal of each observation.
    pub goals_seen: Vec<usize>,
}

impl ScriptedPolicy {
    /// Always `axis` and `bin`, never a stop.
    pub fn new(axis: Axis, bin: Bin) -> ScriptedPolicy {
        ScriptedPolicy {
            axis,
            bin,
            stop_every: None,
            decisions: 0,
            resets: 0,
            goals_seen: Vec::new(),
        }
    }
}

impl Policy for ScriptedPolicy {
    fn reset(&mut self) {
        self.resets += 1;
    }
    fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError> {
        self.decisions += 1;
        self.goals_seen.push(obs.goal_index);
        Ok(Decision {
            axis: self.axis,
            bin: self.bin,
            stop: self.stop_every.is_some_and(|n| self.decisions % n == 0),
        })
    }
}

pub struct FakeJudge {
    pub verdict: GoalVerdict,
    pub judged: Vec<usize>,
}

impl FakeJudge {
    /// The same verdict on every goal.
    pub fn new(reached: bool, distance: f64) -> FakeJudge {
        FakeJudge {
            verdict: GoalVerdict { reached, distance },
            judged: Vec::new(),
        }
    }
}

impl GoalJudge for FakeJudge {
    fn judge(&mut self, goal_index: usize) -> Result<GoalVerdict, PortError> {
        self.judged.push(goal_index);
        Ok(self.verdict)
    }
}

/// The action calibration the loop tests share: 0.5 mm / 0.005 rad small steps, twice that large.
pub fn calibration() -> crate::primitives::ActionCalibration {
    crate::primitives::ActionCalibration {
        scales: [1.0; 6],
        none_below: [0.2; 6],
        large_from: [0.7; 6],
        small_step: [0.0005, 0.0005, 0.0005, 0.005, 0.005, 0.005],
        large_step: [0.001, 0.001, 0.001, 0.01, 0.01, 0.01],
    }
}
