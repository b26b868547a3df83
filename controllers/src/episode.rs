//! The closed-loop episode: one trial, given the ports.
//!
//! The same function runs on the twin and on the real arm. Two rates interleave on one clock:
//! the control tick (hybrid controller -> safety monitor -> arm, e.g. 250 Hz), and the policy step
//! (capture a frame, decide, queue a motion, e.g. 30 Hz). In the twin, waiting on the clock steps
//! the physics; on hardware it sleeps.
//!
//! A trial runs through four stages, each in its own module with its own state:
//!
//! - tare (`tare`): the arm holds still in free air while the F/T offset is averaged; an offset
//!   that says the probe already touches something ends the trial before it starts.
//! - settle (`settle`): force control alone brings the probe to its contact setpoint before the
//!   policy sees a frame.
//! - scan (`scan`): the policy steps at its rate, the control tick follows its motions, and the
//!   budgets and the goal protocol decide the end.
//! - finish (`finish`): the probe lifts off the skin and the arm stops, whatever ended the trial.
//!
//! The first three share the control tick: every tick senses the ports, runs the tare's part, the
//! policy step when one is due, the control target, the safety monitor's gate and the books, in
//! that order, and each stage's part does nothing outside its window. [`run_episode`] owns that
//! order; the stages own their state. Shared types live in `types`, which every stage imports,
//! so no stage imports another.

mod finish;
mod forces;
mod scan;
mod settle;
mod tare;
mod types;

#[cfg(test)]
mod fakes;

pub use types::{
    EndReason, EpisodeConfig, EpisodeObserver, EpisodeOutcome, EpisodePorts, EpisodeSetup,
    ForceStats, ImageCapture, NoObserver, TickRecord,
};

use crate::ft::{contact_on_probe, normal_force_n};
use crate::kinematics::{Kinematics, ToolParameters};
use crate::ports::{ArmState, Clock, ForceTorqueSensor, PortError, StopKind, WrenchSample, JOINTS};
use crate::safety::{Gate, MonitorMode, Rule, SafeArm, SafetyAction, SafetyInputs};
use crate::wrench::Wrench;
use finish::LoopEnd;
use forces::ForceLog;
use scan::{Scan, ScanPorts, Step};
use settle::ForceControl;
use tare::Tare;

/// Runs one trial to its end. Port failures end the trial (safely) rather than erroring, so a
/// campaign always gets a record; only a broken configuration is an `Err`.
pub fn run_episode(
    ports: EpisodePorts<'_>,
    setup: &EpisodeSetup<'_>,
    observer: &mut dyn EpisodeObserver,
) -> Result<EpisodeOutcome, String> {
    setup.episode.validate()?;
    setup.safety.validate()?;
    setup.control.validate().map_err(|e| e.to_string())?;
    let mut trial = match Trial::start(ports, setup, observer)? {
        Start::Running(trial) => trial,
        Start::Failed(outcome) => return Ok(outcome),
    };
    while trial.end.is_none() {
        let sensed = trial.sense();
        let tared = trial.tare(&sensed);
        let scan_fault = trial.scan(&sensed);
        let proposal = trial.settle(&sensed, &tared, scan_fault);
        let gate = trial.gate(&sensed, &tared, &proposal);
        trial.book(&sensed, &tared, &gate);
        trial.next_tick();
    }
    Ok(trial.finish())
}

/// How a trial starts: running, or over at its first arm read.
// Built once per trial and matched at once: its size costs one move, a box would buy nothing.
#[allow(clippy::large_enum_variant)]
enum Start<'a> {
    Running(Trial<'a>),
    Failed(EpisodeOutcome),
}

/// The loop's running state: the ports the tick itself uses, the four stages, and what the tick
/// carries from one to the next.
struct Trial<'a> {
    kinematics: &'a dyn Kinematics,
    tool: ToolParameters,
    lift_off_at_end: bool,
    setpoint_n: Option<f64>,
    safe: SafeArm<'a>,
    ft: &'a mut dyn ForceTorqueSensor,
    clock: &'a mut dyn Clock,
    observer: &'a mut dyn EpisodeObserver,
    tare: Tare,
    control: ForceControl,
    scan: Scan<'a>,
    forces: ForceLog,
    /// The control period, seconds.
    period_s: f64,
    /// The trial clock's first reading: ticks are due at `start_s + n * period_s`.
    start_s: f64,
    ticks: u64,
    end: Option<EndReason>,
    /// Safety events already handed to the observer.
    events_seen: usize,
    /// The last arm state read, for a lift-off whose own read fails.
    last_state: ArmState,
}

/// What one tick read from the ports.
struct Sensed {
    now_s: f64,
    state: Result<ArmState, PortError>,
    sample: Result<WrenchSample, PortError>,
    /// The contact wrench on the probe before the tare (zero without both readings).
    raw_contact: Wrench,
    /// The monitor was armed: the loop, not the monitor, drives the arm on this tick.
    armed: bool,
}

/// The tick's contact after the tare stage.
struct Tared {
    /// The tick is inside the tare window.
    taring: bool,
    contact: Wrench,
    normal_force_n: f64,
}

/// What the tick proposes to the safety monitor.
struct Proposal {
    target_q: Option<[f64; JOINTS]>,
    /// An outside fault for the monitor to retract on instead.
    fault: Option<Rule>,
}

impl<'a> Trial<'a> {
    /// Takes the ports, reads the arm's first state and sets every stage up from it. The policy
    /// is reset before the clock's first reading, as a trial's first act.
    fn start<'p: 'a, 's: 'a>(
        ports: EpisodePorts<'p>,
        setup: &EpisodeSetup<'s>,
        observer: &'a mut dyn EpisodeObserver,
    ) -> Result<Start<'a>, String> {
        let EpisodePorts {
            arm,
            ft,
            clock,
            imager,
            policy,
            judge,
        } = ports;
        let cfg = setup.episode;
        let mut safe = SafeArm::new(arm, setup.safety.clone());
        policy.reset();
        let start_s = clock.now_s();
        let first = match safe.read_state() {
            Ok(s) => s,
            Err(e) => {
                return Ok(Start::Failed(finish::not_started(
                    &mut safe,
                    &e,
                    setup.goal_count,
                )))
            }
        };
        let control = ForceControl::new(setup.control, &first).map_err(|e| e.to_string())?;
        let period_s = control.period_s();
        let tare = Tare::new(start_s, cfg);
        let scan_start_s = tare.end_s() + cfg.settle_time_s;
        let setpoint_n = setup.control.normal_force_setpoint_n();
        let forces = ForceLog::new(
            scan_start_s,
            setpoint_n,
            cfg.force_band_n,
            setup.safety.force_warn_n,
            period_s,
        );
        let capture = cfg.capture_images == ImageCapture::Always
            || policy.wants_images()
            || observer.wants_frames();
        let scan = Scan::new(
            ScanPorts {
                imager,
                policy,
                judge,
            },
            setup.calibration,
            cfg,
            scan_start_s,
            setup.goal_count,
            capture,
        );
        Ok(Start::Running(Trial {
            kinematics: setup.kinematics,
            tool: setup.kinematics.tool(),
            lift_off_at_end: cfg.lift_off_at_end,
            setpoint_n,
            safe,
            ft,
            clock,
            observer,
            tare,
            control,
            scan,
            forces,
            period_s,
            start_s,
            ticks: 0,
            end: None,
            events_seen: 0,
            last_state: first,
        }))
    }

    /// Reads the clock, the arm and the sensor (in that order: the readings are stamped after
    /// the tick's time), and the contact wrench they give.
    fn sense(&mut self) -> Sensed {
        let now_s = self.clock.now_s();
        let state = self.safe.read_state();
        let sample = self.ft.read_wrench();
        if let Ok(s) = &state {
            self.last_state = s.clone();
        }
        let raw_contact = match (&state, &sample) {
            (Ok(s), Ok(w)) => contact_on_probe(
                &w.wrench,
                &self.kinematics.sensor_pose(&s.joint_positions_rad),
                &self.tool,
            ),
            _ => Wrench::ZERO,
        };
        Sensed {
            now_s,
            state,
            sample,
            raw_contact,
            armed: *self.safe.monitor().mode() == MonitorMode::Armed,
        }
    }

    /// The tare stage's part: books the tick's contact and removes the offset from it. A refused
    /// offset ends the trial.
    fn tare(&mut self, sensed: &Sensed) -> Tared {
        let taring =
            match self
                .tare
                .on_tick(sensed.now_s, &sensed.raw_contact, sensed.sample.is_ok())
            {
                Ok(taring) => taring,
                Err(end) => {
                    self.end = Some(end);
                    false
                }
            };
        let contact = self.tare.remove(&sensed.raw_contact);
        Tared {
            taring,
            normal_force_n: normal_force_n(&contact),
            contact,
        }
    }

    /// The scan stage's part: the policy step, when one is due and the loop drives the arm. Not
    /// once the trial has ended this tick (an aborted tare must not meet a decision). Returns
    /// the fault of a step that found no frame.
    fn scan(&mut self, sensed: &Sensed) -> Option<Rule> {
        let Ok(state) = &sensed.state else {
            return None;
        };
        if self.end.is_some() || !sensed.armed || !self.scan.is_due(sensed.now_s) {
            return None;
        }
        match self.scan.step(sensed.now_s, &state.tcp_pose, self.observer) {
            Step::Move(motion) => self.control.follow(&motion),
            Step::Stop(end) => {
                self.control.clear_motion();
                self.end = end;
            }
            Step::NoFrame => return Some(Rule::ImageUnavailable),
            Step::End(end) => self.end = Some(end),
        }
        None
    }

    /// The settle stage's part, the control target: the tare's hold, or the hybrid controller
    /// while the loop drives the arm. A controller that fails takes the monitor's retract, and
    /// names it over a missing frame (both retract).
    fn settle(&mut self, sensed: &Sensed, tared: &Tared, scan_fault: Option<Rule>) -> Proposal {
        let drives = sensed.armed && self.end.is_none() && sensed.state.is_ok();
        let tick = self
            .control
            .tick(self.kinematics, tared.taring, drives, &tared.contact);
        if let Some(r) = tick.refusal {
            self.safe
                .note_refusal(sensed.now_s, r.rule, r.value, r.bound);
        }
        Proposal {
            target_q: tick.target_q,
            fault: tick.fault.or(scan_fault),
        }
    }

    /// The safety monitor's verdict on the proposal, carried out on the arm, and its new events
    /// handed to the observer. A port error ends the trial (the arm was told to stop).
    fn gate(&mut self, sensed: &Sensed, tared: &Tared, proposal: &Proposal) -> Gate {
        let gate = if let (Some(rule), Ok(s)) = (proposal.fault, &sensed.state) {
            self.safe.trip(self.kinematics, s, sensed.now_s, rule)
        } else {
            let inputs = SafetyInputs {
                now_s: sensed.now_s,
                arm: sensed.state.as_ref(),
                ft: sensed.sample.as_ref(),
                contact: tared.contact,
                period_s: self.period_s,
            };
            self.safe
                .command(self.kinematics, &inputs, proposal.target_q.as_ref())
        };
        let gate = match gate {
            Ok(g) => g,
            Err(e) => {
                self.end.get_or_insert(EndReason::PortFailure {
                    detail: e.to_string(),
                });
                Gate::Stop(StopKind::Emergency)
            }
        };
        for e in &self.safe.monitor().events()[self.events_seen..] {
            self.observer.on_safety_event(e);
        }
        self.events_seen = self.safe.monitor().events().len();
        gate
    }

    /// The force statistics (ticks with a sample) and the observer's tick.
    fn book(&mut self, sensed: &Sensed, tared: &Tared, gate: &Gate) {
        if sensed.sample.is_ok() {
            self.forces
                .book(sensed.now_s, &tared.contact, tared.normal_force_n);
        }
        self.observer.on_tick(&TickRecord {
            time_s: sensed.now_s,
            state: sensed.state.as_ref().ok(),
            ft: sensed.sample.as_ref().ok(),
            contact: &tared.contact,
            normal_force_n: tared.normal_force_n,
            setpoint_n: self.setpoint_n,
            gate,
        });
    }

    /// Ends the trial where the monitor stopped the arm (named after its last rule that did
    /// more than warn), and otherwise waits for the next tick.
    fn next_tick(&mut self) {
        if *self.safe.monitor().mode() == MonitorMode::Stopped && self.end.is_none() {
            let rule = self
                .safe
                .monitor()
                .events()
                .iter()
                .rev()
                .find(|e| e.action != SafetyAction::Warn)
                .map(|e| e.rule.name().to_string())
                .unwrap_or_else(|| "unknown".into());
            self.end = Some(EndReason::SafetyStop { rule });
        }
        self.ticks += 1;
        if self.end.is_none() {
            let due_s = self.start_s + self.ticks as f64 * self.period_s;
            if let Err(e) = self.clock.wait_until(due_s) {
                self.end = Some(EndReason::PortFailure {
                    detail: e.to_string(),
                });
            }
        }
    }

    /// The finish stage, and the outcome. The trial's end time is taken before the lift-off:
    /// it is the trial's, not the arm's way to rest.
    fn finish(mut self) -> EpisodeOutcome {
        let end_time_s = self.clock.now_s();
        tracing::debug!(
            min_dexterity_m = self.control.min_dexterity_m(),
            "episode ended"
        );
        let end = self.end.take().unwrap_or(EndReason::Completed);
        let at = LoopEnd {
            kinematics: self.kinematics,
            lift_off: self.lift_off_at_end,
            period_s: self.period_s,
            start_s: self.start_s,
            ticks: self.ticks,
            last_state: &self.last_state,
        };
        let end = finish::bring_to_rest(&mut self.safe, self.clock, self.ft, &at, end);
        EpisodeOutcome {
            goals: self.scan.arrivals().to_vec(),
            steps: self.scan.steps(),
            policy_time_s: (end_time_s - self.scan.start_s()).max(0.0),
            end_time_s: end_time_s - self.start_s,
            end,
            forces: self.forces.summary(),
            safety_events: self.safe.monitor().events().to_vec(),
            axis_counts: self.scan.axis_counts(),
            stops: self.scan.stops(),
            commands_sent: self.safe.commands_sent(),
        }
    }
}

#[cfg(test)]
#[path = "episode_tests.rs"]
mod tests;
