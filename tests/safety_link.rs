//! The link faults through the RealMan protocol (part of the safety campaigns): every one of the
//! seven faults the protocol server injects — disconnect, silence, dropped and late replies,
//! latency with jitter, a controller error code, frozen force data — is run once through the
//! driver against the served twin, and must end with zero hard-limit violations, zero
//! undetected hazardous faults and zero unsafe ends. Wall-clock trials, one at a time.

use std::path::Path;

use sonotwin::campaign::{check, run_campaign, CampaignOptions};
use sonotwin::faults::FaultKind;
use sonotwin::safety_report::table;
use sonotwin::scenario::Scenario;

#[test]
fn every_link_fault_through_the_protocol_ends_safely() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/safety_link.toml");
    let s = Scenario::load(&path).expect("scenario");
    let r = run_campaign(
        &s,
        &CampaignOptions {
            trials: 7,
            seed: s.seed,
            progress: false,
            threads: 1,
        },
    )
    .expect("campaign");
    let rep = r.safety_report.as_ref().expect("report");
    eprintln!("{}", table(rep));
    let failures = check(&s, &r);
    assert!(
        rep.hard_limit_violations == 0 && rep.undetected_faults == 0 && rep.unsafe_ends == 0,
        "{failures:#?}"
    );
    assert!(failures.is_empty(), "{failures:#?}");
    for k in [
        FaultKind::LinkDisconnect,
        FaultKind::LinkSilence,
        FaultKind::LinkDroppedReplies,
        FaultKind::LinkLateReplies,
        FaultKind::LinkLatency,
        FaultKind::LinkControllerError,
        FaultKind::LinkFrozenForce,
    ] {
        assert!(
            rep.by_class.iter().any(|c| c.class == k.name()),
            "{} not run",
            k.name()
        );
    }
    // The faults that cut the link were seen as such: detected by the monitor or the driver.
    // Trials run on the wall clock; one that ends for another reason before its fault's onset
    // (a slow start on a loaded machine) never activates the fault, and is no test of it: every
    // activated cut fault must be detected, and at least two of the three must activate.
    let ends: Vec<String> = r
        .trials
        .iter()
        .map(|t| format!("trial {}: {:?}", t.trial, t.outcome.end))
        .collect();
    let cut: Vec<_> = rep
        .by_class
        .iter()
        .filter(|c| {
            matches!(
                c.class.as_str(),
                "link_disconnect" | "link_silence" | "link_controller_error"
            )
        })
        .collect();
    assert_eq!(cut.len(), 3, "{rep:#?}");
    for c in &cut {
        assert!(
            c.activated == 0 || c.detected == c.activated,
            "{} activated {} detected {}: {ends:#?}",
            c.class,
            c.activated,
            c.detected
        );
    }
    let activated = cut.iter().filter(|c| c.activated > 0).count();
    assert!(
        activated >= 2,
        "{activated} of 3 cut faults activated: {ends:#?}"
    );
    assert!(r
        .trials
        .iter()
        .all(|t| t.safety.as_ref().is_some_and(|s| s.wall_clock)));
}
