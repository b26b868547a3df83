//! One Gymnasium episode = one trial of the scenario, run by the same loop as `sonotwin run`
//! on a thread of its own. The loop calls its policy port at every decision; here that port
//! hands the decision point to the environment and waits for the agent's action, so
//! `Env.step` is one turn of a rendezvous and the loop, its seeds and its records are exactly
//! those of a campaign trial.

use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::sync::Arc;
use std::thread::JoinHandle;

use controllers::safety::SafetyEvent;
use controllers::{Decision, Observation, Policy, PortError};
use scenarios::results::TrialRecord;
use scenarios::scenario::Scenario;
use scenarios::trial::{build_world, policy_seed, run_in_world_with_policy, CampaignContext};

use crate::feed::{Feed, FeedObserver, Point, SharedFeed};

/// Which trial an episode is, once its world is built.
#[derive(Clone, Debug)]
pub struct TrialInfo {
    pub index: u32,
    pub campaign_seed: u64,
    pub trial_seed: u64,
    pub policy_seed: u64,
    pub subject: String,
}

/// What the loop's thread says.
pub enum Event {
    Started(TrialInfo),
    Decide(Box<Point>),
    /// The trial is over: its record (as `sonotwin run` writes it) and the safety events after
    /// the last decision (a safety stop's own), or why it could not run.
    Done(Box<Result<Finished, String>>),
}

/// A finished trial.
pub struct Finished {
    pub record: TrialRecord,
    /// Safety events after the last decision (a safety stop's own event among them).
    pub late_events: Vec<SafetyEvent>,
}

/// A running trial: the two ends of the rendezvous and its thread.
pub struct Episode {
    to_loop: Option<SyncSender<Decision>>,
    from_loop: Option<Receiver<Event>>,
    thread: Option<JoinHandle<()>>,
}

/// The loop's policy port: every decision goes to the environment and back.
struct RendezvousPolicy {
    feed: SharedFeed,
    to_env: SyncSender<Event>,
    from_env: Receiver<Decision>,
    steps: u64,
}

fn closed() -> PortError {
    PortError::Other {
        port: "policy",
        detail: "the environment was reset or closed mid-trial".into(),
    }
}

impl Policy for RendezvousPolicy {
    fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError> {
        let point = Point::new(self.steps, obs, &self.feed);
        self.steps += 1;
        self.to_env
            .send(Event::Decide(Box::new(point)))
            .map_err(|_| closed())?;
        self.from_env.recv().map_err(|_| closed())
    }
    fn wants_ground_truth(&self) -> bool {
        true
    }
}

impl Episode {
    /// Starts trial `index` of campaign seed `campaign_seed` on a new thread.
    pub fn start(
        ctx: Arc<CampaignContext>,
        scenario: Arc<Scenario>,
        index: u32,
        campaign_seed: u64,
    ) -> Result<Episode, String> {
        let (to_env, from_loop) = sync_channel(1);
        let (to_loop, from_env) = sync_channel(1);
        let thread = std::thread::Builder::new()
            .name(format!("sonotwin-trial-{index}"))
            .spawn(move || {
                let result = run(&ctx, &scenario, index, campaign_seed, &to_env, from_env);
                let _ = to_env.send(Event::Done(Box::new(result)));
            })
            .map_err(|e| format!("cannot start the trial's thread: {e}"))?;
        Ok(Episode {
            to_loop: Some(to_loop),
            from_loop: Some(from_loop),
            thread: Some(thread),
        })
    }

    /// Hands the loop the agent's decision.
    pub fn send(&self, decision: Decision) -> Result<(), String> {
        self.to_loop
            .as_ref()
            .and_then(|t| t.send(decision).ok())
            .ok_or_else(|| "the trial is over: reset the environment".to_string())
    }

    /// The loop's next event (blocks while the twin runs to the next decision).
    pub fn recv(&self) -> Event {
        match self.from_loop.as_ref().map(Receiver::recv) {
            Some(Ok(event)) => event,
            _ => Event::Done(Box::new(Err(
                "the trial's thread ended without a word".into()
            ))),
        }
    }
}

impl Drop for Episode {
    /// Ends a trial still running: its policy port sees the channels close, the loop ends the
    /// trial as a port failure (lifting the probe off, as after any failure) and the thread
    /// returns.
    fn drop(&mut self) {
        self.to_loop.take();
        self.from_loop.take();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn run(
    ctx: &CampaignContext,
    scenario: &Scenario,
    index: u32,
    campaign_seed: u64,
    to_env: &SyncSender<Event>,
    from_env: Receiver<Decision>,
) -> Result<Finished, String> {
    let world = build_world(ctx, scenario, index, campaign_seed).map_err(|e| format!("{e:#}"))?;
    let info = TrialInfo {
        index,
        campaign_seed,
        trial_seed: world.seed,
        policy_seed: policy_seed(world.seed),
        subject: world.subject.clone(),
    };
    to_env
        .send(Event::Started(info))
        .map_err(|_| "the environment was reset or closed".to_string())?;
    let feed = SharedFeed::new(Feed::default().into());
    let policy = RendezvousPolicy {
        feed: feed.clone(),
        to_env: to_env.clone(),
        from_env,
        steps: 0,
    };
    let mut observer = FeedObserver(feed.clone());
    let record = run_in_world_with_policy(ctx, scenario, &world, &mut observer, Box::new(policy))
        .map_err(|e| format!("{e:#}"))?
        .record;
    let late_events = feed.borrow_mut().take_events();
    Ok(Finished {
        record,
        late_events,
    })
}
