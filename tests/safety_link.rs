//! The link faults through the RealMan protocol (part of the safety campaigns): every one of the
//! seven faults the protocol server injects — disconnect, silence, dropped and late replies,
//! latency with jitter, a controller error code, frozen force data — is run once through the
//! driver against the served twin. Each must reach the loop (activate), be detected within the
//! scenario's bound, and end with zero hard-limit violations, zero undetected hazardous faults and
//! zero unsafe ends. Wall-clock trials, one at a time.

use std::path::Path;

use faults::FaultKind;
use scenarios::campaign::{check, run_campaign, CampaignOptions};
use scenarios::safety_report::table;
use scenarios::scenario::Scenario;

/// Every fault of the RealMan link, from the catalogue itself.
fn link_faults() -> Vec<FaultKind> {
    FaultKind::ALL.into_iter().filter(|k| k.is_link()).collect()
}

/// `scenarios/safety_link.toml` with a plan in which every drawn fault must reach the loop.
fn test_scenario() -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/safety_link.toml");
    let mut s = Scenario::load(&path).expect("scenario");
    let link = s.faults.link.as_mut().expect("[faults.link]");
    // The policy phase starts tare + settle = 1.6 s into the loop and lasts up to
    // `max_time_s` = 4 s (the expert reaches no goal that soon, measured): onsets early in it
    // leave every trial seconds to run past its fault's onset.
    assert!((s.episode.tare_time_s + s.episode.settle_time_s - 1.6).abs() < 1e-9);
    assert!(s.episode.max_time_s >= 4.0);
    link.onset_s = [1.8, 2.5];
    // The driver waits 0.25 s for a reply (the scenario: 50 ms). These trials run on the wall
    // clock, and on a loaded 2-core machine a reply can be 50 ms late for the machine's own
    // reasons, which ends a trial (arm_unavailable) before its fault's onset; only the injected
    // faults may cut the link here. Detection stays within the 0.5 s bound.
    link.reply_timeout_s = 0.25;
    let timeout_ms = link.reply_timeout_s * 1e3;
    // A late reply and the latency beyond the timeout: the link is too slow for the loop, a
    // hazard it must notice (below the timeout the link works, slowly: nothing to detect).
    link.late_extra_ms = 2.0 * timeout_ms;
    link.latency_ms = [1.2 * timeout_ms, 1.6 * timeout_ms];
    // Drops and late replies keep the scenario's probabilities: the server draws them per reply
    // from the trial's seed, and with ~300 replies a second these trials' first lost reply comes
    // ~1.4 s and their first late one ~0.8 s into the loop (measured), seconds before its end.
    s.validate().expect("the test's scenario");
    s
}

#[test]
fn every_link_fault_through_the_protocol_activates_is_detected_and_ends_safely() {
    let s = test_scenario();
    let r = run_campaign(
        &s,
        &CampaignOptions {
            trials: link_faults().len() as u32,
            seed: s.seed,
            progress: false,
            threads: 1,
            shard: None,
        },
    )
    .expect("campaign");
    let rep = r.safety_report.as_ref().expect("report");
    eprintln!("{}", table(rep));
    let detect_within_s = s.faults.detect_within_s();
    let mut seen = Vec::new();
    for t in &r.trials {
        let safety = t.safety.as_ref().expect("safety figures");
        assert!(safety.wall_clock, "trial {}", t.trial);
        let link: Vec<_> = safety
            .faults
            .iter()
            .filter(|f| f.trace.kind.is_link())
            .collect();
        assert_eq!(link.len(), 1, "trial {}: {:#?}", t.trial, safety.faults);
        let f = link[0];
        seen.push(f.trace.kind);
        let what = format!(
            "trial {} ({}), ended {:?} after {:.3} s: {f:#?}",
            t.trial,
            f.trace.kind.name(),
            t.outcome.end,
            t.outcome.end_time_s
        );
        assert!(f.trace.activated_s.is_some(), "never activated: {what}");
        // Every fault of this plan endangers the loop, so it must be noticed in time.
        let hazard = f
            .trace
            .hazard_s
            .unwrap_or_else(|| panic!("never hazardous: {what}"));
        let detected = f
            .detected_s
            .unwrap_or_else(|| panic!("never detected: {what}"));
        assert!(f.detected_by.is_some(), "{what}");
        assert!(
            detected >= f.trace.onset_s - 1e-9 && detected <= hazard + detect_within_s,
            "detected outside [onset, hazard + {detect_within_s} s]: {what}"
        );
        assert!(!f.undetected, "{what}");
    }
    // The cycle gives each of the seven faults one trial.
    for k in link_faults() {
        assert_eq!(
            seen.iter().filter(|s| **s == k).count(),
            1,
            "{}: {seen:?}",
            k.name()
        );
        let c = rep
            .by_class
            .iter()
            .find(|c| c.class == k.name())
            .unwrap_or_else(|| panic!("{} not run", k.name()));
        assert_eq!((c.trials, c.activated, c.detected), (1, 1, 1), "{c:#?}");
    }
    let failures = check(&s, &r);
    assert!(
        rep.hard_limit_violations == 0 && rep.undetected_faults == 0 && rep.unsafe_ends == 0,
        "{failures:#?}"
    );
    assert!(failures.is_empty(), "{failures:#?}");
}
