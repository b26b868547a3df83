//! What a Python policy sees at a decision: the loop's observation, plus what the policy port
//! does not carry (the measured normal force, the safety events since the last decision), fed
//! by an observer on the same trial.

use std::cell::RefCell;
use std::rc::Rc;

use controllers::episode::{EpisodeObserver, TickRecord};
use controllers::safety::SafetyEvent;
use controllers::{Frame, GroundTruth, Observation};

/// The observer's side: updated every tick, read at every decision (same thread).
#[derive(Default)]
pub struct Feed {
    normal_force_n: f64,
    events: Vec<SafetyEvent>,
}

impl Feed {
    /// The safety events since they were last taken.
    pub fn take_events(&mut self) -> Vec<SafetyEvent> {
        std::mem::take(&mut self.events)
    }
}

/// Shared between a trial's observer and its policy.
pub type SharedFeed = Rc<RefCell<Feed>>;

/// The trial's observer: keeps the latest measured normal force and the safety events.
pub struct FeedObserver(pub SharedFeed);

impl EpisodeObserver for FeedObserver {
    fn on_tick(&mut self, tick: &TickRecord<'_>) {
        self.0.borrow_mut().normal_force_n = tick.normal_force_n;
    }
    fn on_safety_event(&mut self, event: &SafetyEvent) {
        self.0.borrow_mut().events.push(event.clone());
    }
}

/// One decision's inputs, owned (it crosses threads to the Python side).
#[derive(Clone, Debug)]
pub struct Point {
    /// Decisions taken before this one in the trial.
    pub step: u64,
    pub time_s: f64,
    /// The newest frame; `None` when the loop captured none (a policy that asked for no images).
    pub frame: Option<Frame>,
    /// The measured relative motion since the last decision (probe frame; m and rad, as
    /// `RelativeMotion`: translation then scaled axis); zeros at the first.
    pub motion: [f64; 6],
    /// The measured normal force at the last control tick (N, tared, along the beam).
    pub normal_force_n: f64,
    pub goal_index: usize,
    pub goal_count: usize,
    /// The twin's ground truth for the active goal (privileged).
    pub truth: Option<GroundTruth>,
    /// Safety events since the last decision.
    pub safety_events: Vec<SafetyEvent>,
}

impl Point {
    /// The point of `obs`, taking the feed's events.
    pub fn new(step: u64, obs: &Observation<'_>, feed: &SharedFeed) -> Point {
        let mut feed = feed.borrow_mut();
        Point {
            step,
            time_s: obs.time_s,
            frame: obs.images.last().cloned(),
            motion: obs.actions.last().map_or([0.0; 6], |m| m.0),
            normal_force_n: feed.normal_force_n,
            goal_index: obs.goal_index,
            goal_count: obs.goal_count,
            truth: obs.privileged.clone(),
            safety_events: feed.take_events(),
        }
    }
}
