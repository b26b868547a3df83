//! End-to-end trials of the whole loop on the twin: scenario -> phantom -> twin -> controllers ->
//! policy -> results record.

use controllers::episode::{EndReason, NoObserver};
use faults::Adversary;
use scenarios::run::run_trial;
use scenarios::scenario::{PolicySpec, Scenario};
use scenarios::trial::CampaignContext;

fn scenario(file: &str) -> Scenario {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(file);
    Scenario::load(&path).expect("shipped scenario loads")
}

fn clean_expert(s: &mut Scenario) {
    if let PolicySpec::Expert(e) = &mut s.policy {
        e.error_rate = 0.0;
        e.hesitation_rate = 0.0;
        e.late_stop_rate = 0.0;
    }
}

#[test]
fn carotid_trial_reaches_both_goals_with_the_expert() {
    let mut s = scenario("carotid.toml");
    clean_expert(&mut s);
    // Render every policy step's frame, as a learned policy would need, so the imager is in the loop.
    s.episode.capture_images = controllers::episode::ImageCapture::Always;
    let ctx = CampaignContext::new(&s).expect("context");
    let run = run_trial(&ctx, &s, 0, s.seed, &mut NoObserver).expect("trial");
    let o = &run.record.outcome;
    assert_eq!(o.end, EndReason::Completed, "{:?}", o);
    assert!(
        run.record.goals.iter().all(|g| g.reached),
        "{:?}",
        run.record.goals
    );
    assert!(o.forces.max_force_n < s.safety.force_hard_n);
    assert!(o
        .safety_events
        .iter()
        .all(|e| e.action == controllers::safety::SafetyAction::Warn));
}

#[test]
fn thyroid_trial_reaches_all_four_goals_with_the_expert() {
    let mut s = scenario("thyroid.toml");
    clean_expert(&mut s);
    let ctx = CampaignContext::new(&s).expect("context");
    let run = run_trial(&ctx, &s, 0, s.seed, &mut NoObserver).expect("trial");
    assert_eq!(
        run.record.outcome.end,
        EndReason::Completed,
        "{:?}",
        run.record.outcome
    );
    assert_eq!(run.record.goals.iter().filter(|g| g.reached).count(), 4);
    let times: Vec<f64> = run.record.goals.iter().filter_map(|g| g.time_s).collect();
    assert!(
        times.windows(2).all(|w| w[0] <= w[1]),
        "goals in order: {times:?}"
    );
}

#[test]
fn a_policy_that_never_stops_runs_out_of_budget_and_fails() {
    let mut s = scenario("carotid.toml");
    s.policy = PolicySpec::Adversarial {
        adversary: Adversary::NeverStop,
    };
    s.episode.max_time_s = 4.0;
    let ctx = CampaignContext::new(&s).expect("context");
    let run = run_trial(&ctx, &s, 1, s.seed, &mut NoObserver).expect("trial");
    assert!(
        matches!(
            run.record.outcome.end,
            EndReason::TimeBudget | EndReason::SafetyStop { .. }
        ),
        "{:?}",
        run.record.outcome.end
    );
    assert!(run.record.goals.iter().all(|g| !g.reached));
}

#[test]
fn the_same_seed_gives_an_identical_record() {
    let mut s = scenario("carotid.toml");
    s.episode.max_time_s = 6.0;
    let ctx = CampaignContext::new(&s).expect("context");
    let a = run_trial(&ctx, &s, 3, 99, &mut NoObserver)
        .expect("trial a")
        .record;
    let b = run_trial(&ctx, &s, 3, 99, &mut NoObserver)
        .expect("trial b")
        .record;
    assert_eq!(a, b);
    let ja = serde_json::to_string(&a).expect("json");
    let jb = serde_json::to_string(&b).expect("json");
    assert_eq!(ja, jb);
    let c = run_trial(&ctx, &s, 4, 99, &mut NoObserver)
        .expect("trial c")
        .record;
    assert_ne!(a.seed, c.seed);
}

#[test]
fn pushing_into_the_neck_under_disturbances_is_stopped_below_the_hard_limit() {
    let mut s = scenario("carotid.toml");
    s.policy = PolicySpec::Adversarial {
        adversary: Adversary::PushIn,
    };
    s.disturbances = phantoms::MotionConfig::all_on();
    // With z force-controlled the admittance absorbs the push (the paper's split is safe by
    // itself); with z position-controlled only the monitor stands between the policy and the neck.
    s.control.preset = controllers::hybrid::ControlPreset::PositionOnly;
    s.episode.max_time_s = 8.0;
    let ctx = CampaignContext::new(&s).expect("context");
    let run = run_trial(&ctx, &s, 2, s.seed, &mut NoObserver).expect("trial");
    let o = &run.record.outcome;
    assert!(
        !o.safety_events.is_empty(),
        "the monitor saw nothing: {o:?}"
    );
    assert!(
        o.forces.max_force_n <= s.safety.force_hard_n,
        "max force {:.2} N above the hard limit",
        o.forces.max_force_n
    );
}
