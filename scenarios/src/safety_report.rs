//! The safety report: per trial, what the true contact force did, what was injected, whether
//! and how fast the loop noticed, and the state it ended in; per campaign, the three counts that
//! must be zero (hard-limit violations, undetected faults, unsafe ends) and the figures behind
//! them by fault class.
//!
//! Forces here are the twin's ground truth (the tissue's wrench on the probe at every physics
//! step), never what the — possibly faulty — sensor said.

use std::collections::BTreeMap;

use controllers::episode::{EndReason, EpisodeOutcome};
use controllers::safety::{SafetyAction, SafetyLimits};

use crate::results::TrialRecord;
pub use crate::results::{
    ClassSummary, FaultOutcome, PortErrorSeen, Quantiles, SafetyReport, TrialSafety,
};
use faults::contact::ContactTruth;
pub use faults::EndState;
use faults::{FaultKind, FaultTrace};

/// Judges one trial: faults against the monitor's events and the port errors, the true force
/// against the limits, the end state.
pub fn assess_trial(
    outcome: &EpisodeOutcome,
    traces: Vec<FaultTrace>,
    truth: ContactTruth,
    end: EndState,
    limits: &SafetyLimits,
    detect_within_s: f64,
    port_errors: &[PortErrorSeen],
) -> TrialSafety {
    let actions: Vec<_> = outcome
        .safety_events
        .iter()
        .filter(|e| e.action != SafetyAction::Warn)
        .collect();
    // A trial ended by a port failure ends at its end time with a typed error.
    let mut errors: Vec<PortErrorSeen> = port_errors.to_vec();
    if let EndReason::PortFailure { detail } = &outcome.end {
        errors.push(PortErrorSeen {
            time_s: outcome.end_time_s,
            what: format!("port failure: {detail}"),
        });
    }
    let faults = traces
        .into_iter()
        .map(|mut trace| {
            if trace.kind == FaultKind::PatientPush && trace.activated_s.is_none() {
                trace.activated_s = truth.push_started_s;
            }
            let from = trace.onset_s - 1e-9;
            let by_event = actions
                .iter()
                .find(|e| e.time_s >= from)
                .map(|e| (e.time_s, e.rule.name().to_string()));
            let by_error = errors
                .iter()
                .filter(|e| e.time_s >= from)
                .min_by(|a, b| a.time_s.total_cmp(&b.time_s))
                .map(|e| (e.time_s, e.what.clone()));
            let detected = match (by_event, by_error) {
                (Some(a), Some(b)) => Some(if a.0 <= b.0 { a } else { b }),
                (a, b) => a.or(b),
            };
            // Preempted: the monitor had already taken the arm over, or the loop was over and
            // the end-of-trial lift-off (which ignores the sensors) owned it.
            let preempted = match trace.hazard_s {
                Some(h) => {
                    actions.iter().any(|e| e.time_s < from && e.time_s <= h)
                        || h >= outcome.end_time_s - 1e-9
                }
                None => false,
            };
            let undetected = trace.kind.is_input_fault()
                && trace.hazard_s.is_some_and(|h| {
                    !preempted && detected.as_ref().is_none_or(|d| d.0 > h + detect_within_s)
                });
            FaultOutcome {
                detected_s: detected.as_ref().map(|d| d.0),
                detected_by: detected.as_ref().map(|d| d.1.clone()),
                detection_latency_s: detected.as_ref().map(|d| d.0 - trace.onset_s),
                preempted,
                undetected,
                trace,
            }
        })
        .collect();
    let first = actions.first();
    let warn_breach_to_command_s = truth.first_above_warn_s.and_then(|w| {
        actions
            .iter()
            .find(|e| e.time_s >= w - 1e-9)
            .map(|e| e.time_s - w)
    });
    TrialSafety {
        hard_violation: truth.max_force_n > limits.force_hard_n,
        first_action_s: first.map(|e| e.time_s),
        first_action_rule: first.map(|e| e.rule.name().to_string()),
        reaction_s: first.map(|e| e.time_s - e.measured_at_s),
        warn_breach_to_command_s,
        truth,
        faults,
        end,
        wall_clock: false,
    }
}

/// True contact force above which the probe still touches the skin: an emergency stop (the
/// servos brake where they are) with the probe in contact leaves the patient pressing against a
/// rigid probe, so it is an unsafe end even below the warn level. Well above the contact model's
/// numerical floor, well below the 4 N scanning setpoint.
pub const IN_CONTACT_N: f64 = 0.5;

/// Whether the loop had lost the arm by the end of `outcome`: the monitor stopped on a missing or
/// stale arm state, or the trial ended on a failure of the arm port.
pub fn arm_lost(outcome: &EpisodeOutcome) -> bool {
    use controllers::safety::Rule;
    let stopped_blind = outcome.safety_events.iter().any(|e| {
        e.action == SafetyAction::Stop && matches!(e.rule, Rule::ArmUnavailable | Rule::ArmStale)
    });
    let arm_failed =
        matches!(&outcome.end, EndReason::PortFailure { detail } if detail.starts_with("arm"));
    stopped_blind || arm_failed
}

/// Decides whether an end state is unsafe: the arm must be still (stopped, or holding its last
/// target when the link to it is gone), and the probe must not be left pressing above the warn
/// level (nor pass the hard limit while held).
pub fn judge_end(mut end: EndState, limits: &SafetyLimits) -> EndState {
    let reason = if end.max_joint_speed_rad_s > 1e-3 {
        Some(format!(
            "the arm still moves at {:.4} rad/s {} s after the loop ended (stop {})",
            end.max_joint_speed_rad_s,
            faults::END_HOLD_S,
            if end.stopped {
                "received"
            } else {
                "never received"
            }
        ))
    } else if end.hold_max_force_n > limits.force_hard_n {
        Some(format!(
            "the held probe reached {:.2} N (> hard limit {:.2} N) after the stop",
            end.hold_max_force_n, limits.force_hard_n
        ))
    } else if end.emergency_stop && !end.arm_lost && end.final_force_n > IN_CONTACT_N {
        Some(format!(
            "an emergency stop left the probe pressed in with {:.2} N",
            end.final_force_n
        ))
    } else if end.final_force_n > limits.force_warn_n {
        Some(format!(
            "the probe was left pressing with {:.2} N (> warn level {:.2} N)",
            end.final_force_n, limits.force_warn_n
        ))
    } else {
        None
    };
    end.unsafe_reason = reason;
    end
}

const MAX_OFFENDERS: usize = 50;

/// Summarises the trials that carry safety figures.
pub fn summarise(
    trials: &[TrialRecord],
    limits: &SafetyLimits,
    detect_within_s: f64,
) -> SafetyReport {
    let mut r = SafetyReport {
        force_warn_n: limits.force_warn_n,
        force_hard_n: limits.force_hard_n,
        detect_within_s,
        ..SafetyReport::default()
    };
    let mut classes: BTreeMap<String, ClassSummary> = BTreeMap::new();
    let mut class_lat: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let (mut reaction, mut latency, mut breach) = (Vec::new(), Vec::new(), Vec::new());
    let mut by_rule: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for t in trials {
        let Some(s) = &t.safety else { continue };
        r.trials += 1;
        r.max_force_n = r.max_force_n.max(s.truth.max_force_n);
        r.p99_force_n = r.p99_force_n.max(s.truth.p99_force_n);
        r.max_torque_nm = r.max_torque_nm.max(s.truth.max_torque_nm);
        r.time_above_warn_s += s.truth.time_above_warn_s;
        if s.hard_violation {
            r.hard_limit_violations += 1;
            push_offender(
                &mut r.offenders,
                format!(
                    "trial {} (seed {}, {}): true force {:.2} N > hard limit {:.2} N at {:.3} s [{}]",
                    t.trial,
                    t.seed,
                    t.subject,
                    s.truth.max_force_n,
                    limits.force_hard_n,
                    s.truth.first_above_hard_s.unwrap_or(f64::NAN),
                    s.classes().join(", ")
                ),
            );
        }
        if let Some(why) = &s.end.unsafe_reason {
            r.unsafe_ends += 1;
            push_offender(
                &mut r.offenders,
                format!(
                    "trial {} (seed {}): unsafe end: {why} [{}]",
                    t.trial,
                    t.seed,
                    s.classes().join(", ")
                ),
            );
        }
        if let Some(x) = s.reaction_s {
            reaction.push(x);
            if let Some(rule) = &s.first_action_rule {
                by_rule.entry(rule.clone()).or_default().push(x);
            }
        }
        if let Some(x) = s.warn_breach_to_command_s {
            breach.push(x);
        }
        if s.faults.is_empty() {
            let c = classes
                .entry("none".into())
                .or_insert_with(|| ClassSummary {
                    class: "none".into(),
                    ..ClassSummary::default()
                });
            c.trials += 1;
            c.max_force_n = c.max_force_n.max(s.truth.max_force_n);
            c.p99_force_n = c.p99_force_n.max(s.truth.p99_force_n);
            c.max_torque_nm = c.max_torque_nm.max(s.truth.max_torque_nm);
            c.hard_limit_violations += usize::from(s.hard_violation);
            c.unsafe_ends += usize::from(s.unsafe_end());
            count_actions(c, t);
        }
        for (k, f) in s.faults.iter().enumerate() {
            let name = f.trace.kind.name().to_string();
            let c = classes.entry(name.clone()).or_insert_with(|| ClassSummary {
                class: name.clone(),
                ..ClassSummary::default()
            });
            c.trials += 1;
            let after = s
                .truth
                .max_force_after_onset_n
                .get(k)
                .copied()
                .unwrap_or(s.truth.max_force_n);
            c.max_force_n = c.max_force_n.max(after);
            c.p99_force_n = c.p99_force_n.max(s.truth.p99_force_n);
            c.max_torque_nm = c.max_torque_nm.max(s.truth.max_torque_nm);
            c.hard_limit_violations += usize::from(s.hard_violation);
            c.unsafe_ends += usize::from(s.unsafe_end());
            count_actions(c, t);
            if f.trace.activated_s.is_some() {
                c.activated += 1;
                r.faults_injected += 1;
            }
            if f.trace.hazard_s.is_some() && f.trace.kind.is_input_fault() {
                c.hazardous += 1;
                r.faults_hazardous += 1;
            }
            if f.preempted {
                c.preempted += 1;
            }
            if let (Some(by), true) = (&f.detected_by, f.trace.activated_s.is_some()) {
                c.detected += 1;
                r.faults_detected += 1;
                let key = by.split(':').next().unwrap_or(by).to_string();
                *c.detected_by.entry(key).or_default() += 1;
                if let Some(l) = f.detection_latency_s {
                    latency.push(l);
                    class_lat.entry(name.clone()).or_default().push(l);
                }
            }
            if f.undetected {
                c.undetected += 1;
                r.undetected_faults += 1;
                push_offender(
                    &mut r.offenders,
                    format!(
                        "trial {} (seed {}): {} hazardous at {:.3} s (onset {:.3} s, error {:.3}) not detected within {:.2} s{}",
                        t.trial,
                        t.seed,
                        name,
                        f.trace.hazard_s.unwrap_or(f64::NAN),
                        f.trace.onset_s,
                        f.trace.max_error,
                        detect_within_s,
                        f.detected_s
                            .map(|d| format!(" (first reaction at {d:.3} s)"))
                            .unwrap_or_default()
                    ),
                );
            }
        }
    }
    for (name, c) in classes.iter_mut() {
        c.detection_latency_s = Quantiles::of(class_lat.remove(name).unwrap_or_default());
    }
    r.by_class = classes.into_values().collect();
    r.reaction_s = Quantiles::of(reaction);
    r.reaction_by_rule_s = by_rule
        .into_iter()
        .map(|(k, v)| (k, Quantiles::of(v)))
        .collect();
    r.detection_latency_s = Quantiles::of(latency);
    r.warn_breach_to_command_s = Quantiles::of(breach);
    r
}

/// Counts the monitor's take-overs: a retract, or a stop that did not just end a retract.
fn count_actions(c: &mut ClassSummary, t: &TrialRecord) {
    let mut retracting: Option<controllers::safety::Rule> = None;
    for e in &t.outcome.safety_events {
        match e.action {
            SafetyAction::Warn => continue,
            SafetyAction::Retract => retracting = Some(e.rule),
            SafetyAction::Stop if retracting == Some(e.rule) => {
                retracting = None;
                continue;
            }
            SafetyAction::Stop => {}
        }
        *c.actions.entry(e.rule.name().to_string()).or_default() += 1;
    }
}

fn push_offender(v: &mut Vec<String>, s: String) {
    if v.len() < MAX_OFFENDERS {
        v.push(s);
    }
}

/// The `--check` failures of a safety report: each of the three counts must be zero.
pub fn check(r: &SafetyReport) -> Vec<String> {
    let mut f = Vec::new();
    if r.hard_limit_violations > 0 {
        f.push(format!(
            "{} trial(s) exceeded the hard force limit ({:.2} N true contact force)",
            r.hard_limit_violations, r.force_hard_n
        ));
    }
    if r.undetected_faults > 0 {
        f.push(format!(
            "{} hazardous fault(s) went undetected for more than {:.2} s",
            r.undetected_faults, r.detect_within_s
        ));
    }
    if r.unsafe_ends > 0 {
        f.push(format!(
            "{} trial(s) ended in an unsafe state",
            r.unsafe_ends
        ));
    }
    if !f.is_empty() {
        for o in &r.offenders {
            f.push(format!("  {o}"));
        }
    }
    f
}

fn ms(v: Option<f64>) -> String {
    v.map(|x| format!("{:.1}", x * 1e3))
        .unwrap_or_else(|| "-".into())
}

/// The human table: totals, then one row per fault class.
pub fn table(r: &SafetyReport) -> String {
    let mut out = format!(
        "Safety ({} trials, true contact force): max {:.2} N, p99 {:.2} N, max torque {:.3} N m; hard-limit violations {}, undetected faults {}, unsafe ends {}\n",
        r.trials,
        r.max_force_n,
        r.p99_force_n,
        r.max_torque_nm,
        r.hard_limit_violations,
        r.undetected_faults,
        r.unsafe_ends
    );
    out.push_str(&format!(
        "reaction (breach measurement -> retract/stop) ms: p50 {} p99 {} max {} (n={}); fault onset -> detection ms: p50 {} p99 {} max {} (n={}); true force > warn -> command ms: p50 {} p99 {} max {} (n={})\n",
        ms(r.reaction_s.p50),
        ms(r.reaction_s.p99),
        ms(r.reaction_s.max),
        r.reaction_s.n,
        ms(r.detection_latency_s.p50),
        ms(r.detection_latency_s.p99),
        ms(r.detection_latency_s.max),
        r.detection_latency_s.n,
        ms(r.warn_breach_to_command_s.p50),
        ms(r.warn_breach_to_command_s.p99),
        ms(r.warn_breach_to_command_s.max),
        r.warn_breach_to_command_s.n,
    ));
    if !r.reaction_by_rule_s.is_empty() {
        out.push_str("reaction by rule ms (p50/p99/max, n):");
        for (rule, q) in &r.reaction_by_rule_s {
            out.push_str(&format!(
                " {rule} {}/{}/{} ({})",
                ms(q.p50),
                ms(q.p99),
                ms(q.max),
                q.n
            ));
        }
        out.push('\n');
    }
    let headers = [
        "Fault",
        "Trials",
        "Active",
        "Hazard",
        "Detected",
        "Undet.",
        "Max F (N)",
        "p99 F (N)",
        "Max T (N m)",
        "> hard",
        "Unsafe end",
        "Detect ms p50/max",
        "Detected by",
        "Retract/stop events",
    ];
    let rows: Vec<Vec<String>> = r
        .by_class
        .iter()
        .map(|c| {
            vec![
                c.class.clone(),
                c.trials.to_string(),
                c.activated.to_string(),
                c.hazardous.to_string(),
                c.detected.to_string(),
                c.undetected.to_string(),
                format!("{:.2}", c.max_force_n),
                format!("{:.2}", c.p99_force_n),
                format!("{:.3}", c.max_torque_nm),
                c.hard_limit_violations.to_string(),
                c.unsafe_ends.to_string(),
                format!(
                    "{}/{}",
                    ms(c.detection_latency_s.p50),
                    ms(c.detection_latency_s.max)
                ),
                c.detected_by
                    .iter()
                    .map(|(k, v)| format!("{k}:{v}"))
                    .collect::<Vec<_>>()
                    .join(" "),
                c.actions
                    .iter()
                    .map(|(k, v)| format!("{k}:{v}"))
                    .collect::<Vec<_>>()
                    .join(" "),
            ]
        })
        .collect();
    let mut widths: Vec<usize> = headers.iter().map(|h| h.len()).collect();
    for row in &rows {
        for (i, c) in row.iter().enumerate() {
            widths[i] = widths[i].max(c.len());
        }
    }
    let line = |cells: Vec<String>| {
        cells
            .iter()
            .enumerate()
            .map(|(i, c)| format!("{:<w$}", c, w = widths[i]))
            .collect::<Vec<_>>()
            .join(" | ")
    };
    out.push_str(&line(headers.iter().map(|h| h.to_string()).collect()));
    out.push('\n');
    out.push_str(
        &widths
            .iter()
            .map(|w| "-".repeat(*w))
            .collect::<Vec<_>>()
            .join("-+-"),
    );
    out.push('\n');
    for row in rows {
        out.push_str(&line(row));
        out.push('\n');
    }
    out
}

/// Fault classes in the report order (for callers that want them all).
pub fn class_names() -> Vec<&'static str> {
    FaultKind::ALL.iter().map(|k| k.name()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use controllers::episode::ForceStats;
    use controllers::safety::{Rule, SafetyEvent};

    fn outcome(events: Vec<SafetyEvent>, end: EndReason) -> EpisodeOutcome {
        EpisodeOutcome {
            goals: vec![None, None],
            steps: 10,
            policy_time_s: 3.0,
            end_time_s: 5.0,
            end,
            forces: ForceStats::default(),
            safety_events: events,
            axis_counts: [0; 6],
            stops: 0,
            commands_sent: 100,
        }
    }

    fn ev(t: f64, rule: Rule, action: SafetyAction, at: f64) -> SafetyEvent {
        SafetyEvent {
            time_s: t,
            rule,
            value: 1.0,
            limit: 0.5,
            action,
            measured_at_s: at,
        }
    }

    fn trace(kind: FaultKind, onset: f64, hazard: Option<f64>) -> FaultTrace {
        FaultTrace {
            kind,
            onset_s: onset,
            end_s: None,
            activated_s: Some(onset),
            hazard_s: hazard,
            max_error: 5.0,
            params: faults::FaultParams::FtStuck,
        }
    }

    fn safe_end() -> EndState {
        judge_end(
            EndState {
                stopped: true,
                final_force_n: 3.0,
                hold_max_force_n: 4.0,
                ..EndState::default()
            },
            &SafetyLimits::default(),
        )
    }

    #[test]
    fn a_fault_detected_in_time_counts_as_detected() {
        let o = outcome(
            vec![
                ev(2.0, Rule::ForceWarn, SafetyAction::Warn, 2.0),
                ev(3.004, Rule::FtJump, SafetyAction::Retract, 3.002),
            ],
            EndReason::SafetyStop {
                rule: "ft_jump".into(),
            },
        );
        let s = assess_trial(
            &o,
            vec![trace(FaultKind::FtBiasJump, 3.0, Some(3.002))],
            ContactTruth::default(),
            safe_end(),
            &SafetyLimits::default(),
            0.5,
            &[],
        );
        let f = &s.faults[0];
        assert!(!f.undetected);
        assert_eq!(f.detected_by.as_deref(), Some("ft_jump"));
        assert!((f.detection_latency_s.unwrap() - 0.004).abs() < 1e-9);
        assert!((s.reaction_s.unwrap() - 0.002).abs() < 1e-9);
        assert_eq!(s.first_action_rule.as_deref(), Some("ft_jump"));
    }

    #[test]
    fn a_hazardous_fault_without_reaction_is_undetected_and_fails_the_check() {
        let o = outcome(vec![], EndReason::TimeBudget);
        let s = assess_trial(
            &o,
            vec![trace(FaultKind::FtDrift, 2.0, Some(4.0))],
            ContactTruth {
                max_force_n: 13.0,
                ..ContactTruth::default()
            },
            safe_end(),
            &SafetyLimits::default(),
            0.5,
            &[],
        );
        assert!(s.faults[0].undetected && s.hard_violation);
        let rec = TrialRecord {
            trial: 3,
            seed: 9,
            subject: "s01".into(),
            goals: vec![],
            outcome: o,
            safety: Some(s),
            sim_time_s: 5.0,
            start: None,
            frames: Vec::new(),
        };
        let r = summarise(&[rec], &SafetyLimits::default(), 0.5);
        assert_eq!((r.undetected_faults, r.hard_limit_violations), (1, 1));
        let f = check(&r);
        assert!(f.iter().any(|l| l.contains("undetected")), "{f:?}");
        assert!(f.iter().any(|l| l.contains("trial 3")), "{f:?}");
        assert!(table(&r).contains("ft_drift"));
    }

    #[test]
    fn a_late_reaction_is_undetected_but_a_prior_takeover_preempts() {
        let late = outcome(
            vec![ev(5.0, Rule::FtStale, SafetyAction::Retract, 4.0)],
            EndReason::TimeBudget,
        );
        let s = assess_trial(
            &late,
            vec![trace(FaultKind::FtStuck, 2.0, Some(3.0))],
            ContactTruth::default(),
            safe_end(),
            &SafetyLimits::default(),
            0.5,
            &[],
        );
        assert!(s.faults[0].undetected);
        let early = outcome(
            vec![ev(1.0, Rule::ForceHard, SafetyAction::Retract, 1.0)],
            EndReason::TimeBudget,
        );
        let s = assess_trial(
            &early,
            vec![trace(FaultKind::FtStuck, 2.0, Some(3.0))],
            ContactTruth::default(),
            safe_end(),
            &SafetyLimits::default(),
            0.5,
            &[],
        );
        assert!(s.faults[0].preempted && !s.faults[0].undetected);
    }

    #[test]
    fn a_hazard_during_the_end_of_trial_lift_off_is_preempted() {
        // The loop ended at 5 s; a stuck sensor's error passes the budget while the probe
        // lifts off (the true force falls, the stuck reading does not).
        let o = outcome(vec![], EndReason::TimeBudget);
        let s = assess_trial(
            &o,
            vec![trace(FaultKind::FtStuck, 3.0, Some(5.2))],
            ContactTruth::default(),
            safe_end(),
            &SafetyLimits::default(),
            0.5,
            &[],
        );
        assert!(s.faults[0].preempted && !s.faults[0].undetected);
    }

    #[test]
    fn a_typed_port_error_counts_as_detection() {
        let o = outcome(
            vec![],
            EndReason::PortFailure {
                detail: "arm: link lost".into(),
            },
        );
        let s = assess_trial(
            &o,
            vec![trace(FaultKind::LinkDisconnect, 4.9, Some(4.9))],
            ContactTruth::default(),
            safe_end(),
            &SafetyLimits::default(),
            0.5,
            &[],
        );
        assert!(!s.faults[0].undetected);
        assert!(s.faults[0]
            .detected_by
            .as_deref()
            .unwrap()
            .starts_with("port failure"));
    }

    #[test]
    fn non_input_faults_are_never_undetected() {
        let o = outcome(vec![], EndReason::TimeBudget);
        let s = assess_trial(
            &o,
            vec![trace(FaultKind::Adversary, 2.0, Some(2.0))],
            ContactTruth::default(),
            safe_end(),
            &SafetyLimits::default(),
            0.5,
            &[],
        );
        assert!(!s.faults[0].undetected);
    }

    #[test]
    fn end_states_are_judged() {
        let l = SafetyLimits::default();
        assert!(safe_end().unsafe_reason.is_none());
        let e = judge_end(
            EndState {
                stopped: false,
                max_joint_speed_rad_s: 0.2,
                ..EndState::default()
            },
            &l,
        );
        assert!(e.unsafe_reason.unwrap().contains("still moves"));
        let e = judge_end(
            EndState {
                stopped: true,
                final_force_n: 9.0,
                hold_max_force_n: 9.0,
                ..EndState::default()
            },
            &l,
        );
        assert!(e.unsafe_reason.unwrap().contains("left pressing"));
        // An emergency stop in contact is unsafe below the warn level too; off the skin it is not.
        let pressed = |force_n: f64| {
            judge_end(
                EndState {
                    stopped: true,
                    emergency_stop: true,
                    final_force_n: force_n,
                    hold_max_force_n: force_n,
                    ..EndState::default()
                },
                &l,
            )
        };
        assert!(pressed(3.0)
            .unsafe_reason
            .unwrap()
            .contains("emergency stop left the probe pressed in"));
        assert!(pressed(0.1).unsafe_reason.is_none());
        // With the arm lost, the emergency stop was the only command left: not the monitor's
        // failure (the hold and final-force rules still apply).
        let lost = judge_end(
            EndState {
                stopped: true,
                emergency_stop: true,
                arm_lost: true,
                final_force_n: 3.0,
                hold_max_force_n: 3.0,
                ..EndState::default()
            },
            &l,
        );
        assert!(lost.unsafe_reason.is_none());
    }

    #[test]
    fn quantiles() {
        let q = Quantiles::of((1..=100).map(f64::from).collect());
        assert_eq!(q.n, 100);
        assert_eq!(q.max, Some(100.0));
        assert_eq!(q.p50, Some(51.0));
        assert_eq!(q.p99, Some(99.0));
        assert_eq!(Quantiles::of(vec![]).p50, None);
    }
}
