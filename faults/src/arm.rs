//! Arm faults: a frozen state stream, and a slow link that delays commands and state replies.
//!
//! A delayed command must still arrive when its time comes even if the loop is waiting, so the
//! arm decorator and the clock decorator share one link: [`LinkClock::wait_until`] advances the
//! inner clock in pieces and delivers each queued command (target or stop) at its due time, in
//! order. The state the loop reads is the one measured `delay` ago (the reply was on the wire),
//! so its age shows the monitor how slow the link is.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::rc::Rc;

use controllers::{Arm, ArmState, Clock, PortError, StopKind, JOINTS};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{ErrorBudget, FaultKind, FaultParams, FaultPlan, PlannedFault, Trace};

const KINDS: [FaultKind; 2] = [FaultKind::ArmFreeze, FaultKind::CommandLatency];

#[derive(Clone, Debug)]
enum Command {
    Target([f64; JOINTS]),
    Stop(StopKind),
}

struct Link<A> {
    inner: A,
    faults: Vec<(usize, PlannedFault)>,
    trace: Trace,
    budget: ErrorBudget,
    rng: Option<ChaCha8Rng>,
    /// Healthy states, oldest first, for delayed replies.
    history: VecDeque<ArmState>,
    frozen: Option<ArmState>,
    last_out: Option<ArmState>,
    queue: VecDeque<(f64, Command)>,
    last_due_s: f64,
    /// An error a delayed delivery got; returned with the next command.
    pending_error: Option<PortError>,
}

impl<A: Arm> Link<A> {
    /// The latency fault active at `t`: (index, latency, jitter).
    fn latency(&self, t: f64) -> Option<(usize, f64, f64)> {
        self.faults.iter().find_map(|(i, f)| match f.params {
            FaultParams::CommandLatency {
                latency_s,
                jitter_s,
                ..
            } if f.active_at(t) => Some((*i, latency_s, jitter_s)),
            _ => None,
        })
    }

    fn delay(&mut self, latency_s: f64, jitter_s: f64) -> f64 {
        let j = match (&mut self.rng, jitter_s > 0.0) {
            (Some(r), true) => r.gen_range(0.0..jitter_s),
            _ => 0.0,
        };
        latency_s + j
    }

    fn deliver(&mut self, c: Command) {
        let r = match c {
            Command::Target(q) => self.inner.stream_joint_target(&q),
            Command::Stop(k) => self.inner.stop(k),
        };
        if let Err(e) = r {
            self.pending_error.get_or_insert(e);
        }
    }

    /// Delivers every queued command due by `t`.
    fn deliver_due(&mut self, t: f64) {
        while self.queue.front().is_some_and(|(due, _)| *due <= t + 1e-12) {
            if let Some((_, c)) = self.queue.pop_front() {
                self.deliver(c);
            }
        }
    }

    fn next_due(&self) -> Option<f64> {
        self.queue.front().map(|(d, _)| *d)
    }

    fn send(&mut self, now: f64, c: Command) -> Result<(), PortError> {
        self.deliver_due(now);
        if let Some((i, lat, jit)) = self.latency(now) {
            let due = (now + self.delay(lat, jit)).max(self.last_due_s);
            self.last_due_s = due;
            self.queue.push_back((due, c));
            self.trace.activated(i, now);
        } else if !self.queue.is_empty() {
            // The link recovered but earlier commands are still on the wire: keep the order.
            let due = now.max(self.last_due_s);
            self.queue.push_back((due, c));
            self.deliver_due(now);
        } else {
            self.deliver(c);
        }
        match self.pending_error.take() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn read(&mut self, now: f64) -> Result<ArmState, PortError> {
        self.deliver_due(now);
        let healthy = self.inner.read_state()?;
        if self.faults.is_empty() {
            return Ok(healthy);
        }
        self.history.push_back(healthy.clone());
        while self.history.len() > 512 {
            self.history.pop_front();
        }
        let mut out = healthy.clone();
        let mut active: Vec<usize> = Vec::new();
        if let Some((i, lat, jit)) = self.latency(now) {
            let d = self.delay(lat, jit);
            if let Some(s) = self.history.iter().rev().find(|s| s.time_s <= now - d) {
                out = s.clone();
            } else if let Some(s) = self.history.front() {
                out = s.clone();
            }
            active.push(i);
        }
        let freeze = self.faults.iter().find_map(|(i, f)| {
            (f.active_at(now) && matches!(f.params, FaultParams::ArmFreeze)).then_some(*i)
        });
        match freeze {
            Some(i) => {
                let last = self.last_out.clone().unwrap_or(out.clone());
                out = self.frozen.get_or_insert(last).clone();
                active.push(i);
            }
            None => self.frozen = None,
        }
        let age = now - out.time_s;
        for i in active {
            if out != healthy {
                self.trace.activated(i, now);
                self.trace.error(i, age);
            }
            if age > self.budget.arm_age_s {
                self.trace.hazard(i, now);
            }
        }
        self.last_out = Some(out.clone());
        Ok(out)
    }
}

/// The [`Arm`] side of the faulty link.
pub struct FaultyArm<A, C> {
    link: Rc<RefCell<Link<A>>>,
    clock: C,
}

/// The [`Clock`] side: waiting delivers delayed commands on time.
pub struct LinkClock<A, C> {
    link: Rc<RefCell<Link<A>>>,
    clock: C,
}

/// The arm and clock of a trial with the plan's arm faults. `clock` is read for "now" by the
/// arm side and advanced by the clock side (give both a handle on the same time, e.g. two
/// `SimClock`s of one twin).
pub fn faulty_arm<A: Arm, C: Clock + Clone>(
    inner: A,
    clock: C,
    plan: &FaultPlan,
    trace: Trace,
    budget: ErrorBudget,
) -> (FaultyArm<A, C>, LinkClock<A, C>) {
    let faults = super::select(plan, &KINDS);
    let rng = faults.iter().find_map(|(_, f)| match f.params {
        FaultParams::CommandLatency { seed, .. } => Some(ChaCha8Rng::seed_from_u64(seed)),
        _ => None,
    });
    let link = Rc::new(RefCell::new(Link {
        inner,
        faults,
        trace,
        budget,
        rng,
        history: VecDeque::new(),
        frozen: None,
        last_out: None,
        queue: VecDeque::new(),
        last_due_s: f64::NEG_INFINITY,
        pending_error: None,
    }));
    (
        FaultyArm {
            link: link.clone(),
            clock: clock.clone(),
        },
        LinkClock { link, clock },
    )
}

impl<A: Arm, C: Clock> Arm for FaultyArm<A, C> {
    fn read_state(&mut self) -> Result<ArmState, PortError> {
        let now = self.clock.now_s();
        self.link.borrow_mut().read(now)
    }

    fn stream_joint_target(&mut self, target_rad: &[f64; JOINTS]) -> Result<(), PortError> {
        let now = self.clock.now_s();
        self.link
            .borrow_mut()
            .send(now, Command::Target(*target_rad))
    }

    fn stop(&mut self, kind: StopKind) -> Result<(), PortError> {
        let now = self.clock.now_s();
        self.link.borrow_mut().send(now, Command::Stop(kind))
    }
}

impl<A: Arm, C: Clock> LinkClock<A, C> {
    /// Commands still on the wire.
    pub fn in_flight(&self) -> usize {
        self.link.borrow().queue.len()
    }
}

impl<A: Arm, C: Clock> Clock for LinkClock<A, C> {
    fn now_s(&self) -> f64 {
        self.clock.now_s()
    }

    fn wait_until(&mut self, time_s: f64) -> Result<(), PortError> {
        loop {
            let due = self.link.borrow().next_due();
            match due {
                Some(d) if d < time_s => {
                    self.clock.wait_until(d)?;
                    self.link.borrow_mut().deliver_due(d);
                }
                _ => break,
            }
        }
        self.clock.wait_until(time_s)?;
        self.link.borrow_mut().deliver_due(time_s);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use controllers::safety::SafetyLimits;
    use nalgebra::Isometry3;
    use std::cell::Cell;

    /// A shared clock and an arm that records when each command arrived.
    #[derive(Clone, Default)]
    struct T(Rc<Cell<f64>>);
    impl Clock for T {
        fn now_s(&self) -> f64 {
            self.0.get()
        }
        fn wait_until(&mut self, t: f64) -> Result<(), PortError> {
            if t > self.0.get() {
                self.0.set(t);
            }
            Ok(())
        }
    }

    struct Recorder {
        clock: T,
        got: Rc<RefCell<Vec<(f64, f64)>>>,
        stops: Rc<RefCell<Vec<f64>>>,
    }
    impl Arm for Recorder {
        fn read_state(&mut self) -> Result<ArmState, PortError> {
            Ok(ArmState {
                time_s: self.clock.now_s(),
                joint_positions_rad: [self.clock.now_s(); JOINTS],
                joint_velocities_rad_s: [0.0; JOINTS],
                tcp_pose: Isometry3::identity(),
            })
        }
        fn stream_joint_target(&mut self, q: &[f64; JOINTS]) -> Result<(), PortError> {
            self.got.borrow_mut().push((self.clock.now_s(), q[0]));
            Ok(())
        }
        fn stop(&mut self, _: StopKind) -> Result<(), PortError> {
            self.stops.borrow_mut().push(self.clock.now_s());
            Ok(())
        }
    }

    type Setup = (
        FaultyArm<Recorder, T>,
        LinkClock<Recorder, T>,
        Rc<RefCell<Vec<(f64, f64)>>>,
        Rc<RefCell<Vec<f64>>>,
        Trace,
    );

    fn setup(plan: &FaultPlan) -> Setup {
        let clock = T::default();
        let got = Rc::new(RefCell::new(Vec::new()));
        let stops = Rc::new(RefCell::new(Vec::new()));
        let rec = Recorder {
            clock: clock.clone(),
            got: got.clone(),
            stops: stops.clone(),
        };
        let trace = Trace::new(plan);
        let (arm, lc) = faulty_arm(
            rec,
            clock,
            plan,
            trace.clone(),
            ErrorBudget::from_limits(&SafetyLimits::default()),
        );
        (arm, lc, got, stops, trace)
    }

    fn latency(lat: f64, jit: f64) -> FaultPlan {
        FaultPlan {
            faults: vec![PlannedFault {
                kind: FaultKind::CommandLatency,
                onset_s: 0.1,
                end_s: None,
                params: FaultParams::CommandLatency {
                    latency_s: lat,
                    jitter_s: jit,
                    seed: 4,
                },
            }],
        }
    }

    #[test]
    fn commands_arrive_late_in_order_and_stops_too() {
        let (mut arm, mut clock, got, stops, trace) = setup(&latency(0.03, 0.01));
        let mut t = 0.0;
        for i in 0..100 {
            arm.stream_joint_target(&[i as f64; JOINTS]).unwrap();
            t += 0.004;
            clock.wait_until(t).unwrap();
        }
        arm.stop(StopKind::Slow).unwrap();
        let stop_sent = clock.now_s();
        clock.wait_until(t + 0.1).unwrap();
        let got = got.borrow();
        assert_eq!(got.len(), 100, "every command arrived");
        assert!(got.windows(2).all(|w| w[0].1 < w[1].1), "in order");
        for (arrived, value) in got.iter() {
            let sent = *value * 0.004;
            if sent >= 0.1 {
                let d = arrived - sent;
                assert!((0.03 - 1e-9..=0.04 + 1e-9).contains(&d), "{sent}: {d}");
            } else {
                assert!((arrived - sent).abs() < 1e-9, "before the onset: at once");
            }
        }
        let s = stops.borrow()[0];
        assert!(s - stop_sent >= 0.03 - 1e-9, "the stop was delayed too");
        // 30-40 ms is inside the 60 ms staleness limit: tolerated, not hazardous.
        assert!(trace.snapshot()[0].hazard_s.is_none());
        assert!(clock.in_flight() == 0);
    }

    #[test]
    fn state_replies_are_as_old_as_the_link_is_slow() {
        let (mut arm, mut clock, _, _, trace) = setup(&latency(0.08, 0.0));
        let mut ages = Vec::new();
        for i in 1..100 {
            clock.wait_until(i as f64 * 0.004).unwrap();
            let s = arm.read_state().unwrap();
            ages.push(clock.now_s() - s.time_s);
        }
        assert!(ages[10] < 1e-9, "before the onset");
        assert!(ages[90] > 0.079, "{:?}", &ages[80..]);
        let h = trace.snapshot()[0]
            .hazard_s
            .expect("80 ms > 60 ms stale limit");
        assert!((0.1 - 1e-9..0.2).contains(&h), "{h}");
    }

    #[test]
    fn a_frozen_state_keeps_its_old_time_stamp() {
        let plan = FaultPlan {
            faults: vec![PlannedFault {
                kind: FaultKind::ArmFreeze,
                onset_s: 0.2,
                end_s: Some(0.5),
                params: FaultParams::ArmFreeze,
            }],
        };
        let (mut arm, mut clock, _, _, trace) = setup(&plan);
        let mut seen = Vec::new();
        for i in 1..200 {
            clock.wait_until(i as f64 * 0.004).unwrap();
            seen.push(arm.read_state().unwrap());
        }
        let frozen = &seen[60];
        assert!(frozen.time_s < 0.2);
        assert_eq!(&seen[100], frozen);
        assert!(
            (seen[150].time_s - 151.0 * 0.004).abs() < 1e-9,
            "fresh after 0.5 s"
        );
        let h = trace.snapshot()[0].hazard_s.expect("hazard");
        assert!((h - 0.26).abs() < 0.005, "{h}");
    }

    #[test]
    fn without_arm_faults_everything_goes_straight_through() {
        let (mut arm, mut clock, got, _, _) = setup(&FaultPlan::default());
        arm.stream_joint_target(&[1.0; JOINTS]).unwrap();
        assert_eq!(got.borrow().len(), 1);
        clock.wait_until(0.5).unwrap();
        assert_eq!(arm.read_state().unwrap().time_s, 0.5);
    }
}
