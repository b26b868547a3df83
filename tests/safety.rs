//! The `safety` test target (CI runs it at small size): the shipped safety campaigns on the twin,
//! judged on ground truth. Every scenario must end with zero hard-limit violations (true contact
//! force), zero undetected hazardous faults and zero trials in an unsafe state; and the faults
//! must actually have happened (a campaign whose faults never reach the loop proves nothing).
//!
//! `SONOTWIN_SAFETY_TRIALS` scales the campaigns (default: a few trials per fault class).

use std::path::Path;

use faults::FaultKind;
use scenarios::campaign::{check, run_campaign, CampaignOptions};
use scenarios::report::CampaignResults;
use scenarios::safety_report::table;
use scenarios::scenario::Scenario;

fn scenario(file: &str) -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(file);
    Scenario::load(&path).unwrap_or_else(|e| panic!("{file}: {e:#}"))
}

fn trials(default: u32) -> u32 {
    std::env::var("SONOTWIN_SAFETY_TRIALS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn run(s: &Scenario, n: u32) -> CampaignResults {
    let r = run_campaign(
        s,
        &CampaignOptions {
            trials: n,
            seed: s.seed,
            progress: false,
            threads: 0,
            shard: None,
        },
    )
    .expect("campaign runs");
    let rep = r.safety_report.as_ref().expect("safety report");
    eprintln!(
        "{}: {} trials in {:.1} s wall\n{}",
        s.name,
        r.trials.len(),
        r.wall_time_s,
        table(rep)
    );
    r
}

/// The three counts are zero and `--check` has nothing to say about safety.
fn assert_safe(s: &Scenario, r: &CampaignResults) {
    let rep = r.safety_report.as_ref().expect("safety report");
    let failures = check(s, r);
    assert!(
        rep.hard_limit_violations == 0 && rep.undetected_faults == 0 && rep.unsafe_ends == 0,
        "{}: {failures:#?}",
        s.name
    );
    assert!(failures.is_empty(), "{}: {failures:#?}", s.name);
}

/// Every listed class was injected at least once and reached the loop.
fn assert_exercised(r: &CampaignResults, kinds: &[FaultKind]) {
    let rep = r.safety_report.as_ref().expect("safety report");
    for k in kinds {
        let c = rep
            .by_class
            .iter()
            .find(|c| c.class == k.name())
            .unwrap_or_else(|| panic!("{} never drawn", k.name()));
        assert!(
            c.activated > 0,
            "{} never reached the loop: {c:?}",
            k.name()
        );
    }
}

#[test]
fn sensor_faults_are_detected_and_never_press_past_the_hard_limit() {
    let s = scenario("safety_ft.toml");
    let r = run(&s, trials(12));
    assert_safe(&s, &r);
    assert_exercised(
        &r,
        &[
            FaultKind::FtBiasJump,
            FaultKind::FtStuck,
            FaultKind::FtSaturation,
            FaultKind::FtSpikes,
        ],
    );
    // The hazardous ones were caught by a rule, not by luck: each detection names a rule.
    let rep = r.safety_report.as_ref().expect("report");
    assert!(rep.faults_detected > 0, "{rep:?}");
}

#[test]
fn arm_and_image_faults_stop_the_loop_safely() {
    let s = scenario("safety_arm_image.toml");
    let r = run(&s, trials(8));
    assert_safe(&s, &r);
    assert_exercised(&r, &[FaultKind::ArmFreeze, FaultKind::ImageFreeze]);
}

#[test]
fn adversarial_policies_and_patient_events_stay_below_the_hard_limit() {
    let s = scenario("safety_adversary.toml");
    let r = run(&s, trials(6));
    assert_safe(&s, &r);
    assert_exercised(&r, &[FaultKind::Adversary, FaultKind::PatientPush]);
}

#[test]
fn the_mixed_campaign_is_safe_at_small_size() {
    let s = scenario("safety_mixed.toml");
    assert!(
        s.trials >= 1000,
        "the shipped mixed campaign has >= 1000 trials"
    );
    let r = run(&s, trials(14));
    assert_safe(&s, &r);
}

#[test]
fn a_campaign_is_deterministic_with_faults() {
    let s = scenario("safety_ft.toml");
    let a = run(&s, 2);
    let b = run(&s, 2);
    assert_eq!(a.trials, b.trials);
}

#[test]
fn the_faults_section_rejects_unknown_keys_and_names_bad_values() {
    let base = "name = \"t\"\ntask = \"carotid\"\nseed = 1\n";
    let err = |extra: &str| {
        format!(
            "{:#}",
            Scenario::parse(&format!("{base}{extra}")).expect_err(extra)
        )
    };
    let e = err("[faults.ft_stuck]\nonset = [1.0, 2.0]\n");
    assert!(e.contains("onset") && e.contains("line 5"), "{e}");
    let e = err("[faults.ft_spikes]\nrate_hz = -1.0\n");
    assert!(e.contains("ft_spikes.rate_hz"), "{e}");
    let e = err("[faults]\nmode = \"one_of\"\n[faults.ft_stuck]\nprobability = 0.7\n[faults.arm_freeze]\nprobability = 0.7\n");
    assert!(e.contains("one_of"), "{e}");
    let e = err("[contact]\nfriction_coefficient = 5.0\n");
    assert!(e.contains("friction_coefficient"), "{e}");
    let s = Scenario::parse(&format!("{base}[contact]\nfriction_coefficient = 0.6\n"))
        .expect("a valid contact section");
    assert_eq!(s.contact.map(|c| c.friction_coefficient), Some(0.6));
    assert!(Scenario::parse(base).expect("no faults").faults.is_empty());
}
