//! Preflight: before a deployment touches anyone, connect and check that the controller, the
//! tool, the sensor, the workspace and the link are what the scenario assumes. Each check is a
//! row of a pass/fail table; `sonotwin preflight` prints it and exits non-zero on any failure,
//! and `sonotwin run` on a real arm runs it first and refuses to start on a failure.

use std::time::{Duration, Instant};

use controllers::JOINTS;
use drivers::realman::RealmanClient;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use phantoms::goals;
use robot_models::{FrameId, IkOptions, KinematicModel, RM65B_NECK_HOME_DEG};

use super::config::RealmanSpec;
pub use super::info::{PreflightReport, PreflightRow};
use crate::scenario::Scenario;
use crate::trial::CampaignContext;

/// Standard gravity, for the probe's weight on the sensor.
const G_M_S2: f64 = 9.80665;

/// The probe's pose in the flange frame and its payload, as the scenario expects the controller
/// to have them (the scenario's `tool_*` and `payload_kg`, else the RM65-B model's probe).
pub fn expected_tool(spec: &RealmanSpec, model: &KinematicModel) -> (Isometry3<f64>, f64) {
    let model_tool = model.flange_from_probe();
    let pose = match (spec.tool_xyz_mm, spec.tool_rpy_deg) {
        (None, None) => model_tool,
        (xyz, rpy) => {
            let t = xyz
                .map(|v| Vector3::from(v) * 1e-3)
                .unwrap_or(model_tool.translation.vector);
            let r = rpy
                .map(|[r, p, y]| {
                    UnitQuaternion::from_euler_angles(
                        r.to_radians(),
                        p.to_radians(),
                        y.to_radians(),
                    )
                })
                .unwrap_or(model_tool.rotation);
            Isometry3::from_parts(Translation3::from(t), r)
        }
    };
    (
        pose,
        spec.payload_kg.unwrap_or_else(|| model.tool_mass_kg()),
    )
}

/// Runs every check over `client` (connected, not streaming). The arm must be still and the
/// probe in free air (the operator's part; the served twin starts so).
pub fn run_preflight(
    client: &mut RealmanClient,
    spec: &RealmanSpec,
    scenario: &Scenario,
    ctx: &CampaignContext,
) -> PreflightReport {
    let mut report = PreflightReport {
        controller_version: client.software_info().product_version.clone(),
        ..PreflightReport::default()
    };
    check_version(&mut report, spec);
    check_errors(&mut report, client);
    check_joint_limits(&mut report, client, &ctx.model);
    check_tool(&mut report, client, spec, &ctx.model);
    check_tare(&mut report, client, spec, &ctx.model);
    check_reach(&mut report, spec, scenario, ctx);
    check_timing(&mut report, client, spec);
    report
}

fn check_version(report: &mut PreflightReport, spec: &RealmanSpec) {
    let want = spec
        .preflight
        .expect_version
        .clone()
        .unwrap_or_else(|| "RM65".into());
    let v = report.controller_version.clone();
    report.row(
        "controller version",
        v.starts_with(&want),
        v,
        format!("starts with \"{want}\""),
    );
}

fn check_errors(report: &mut PreflightReport, client: &mut RealmanClient) {
    let expected = "no system error (a stopped or faulted controller reports one)".to_string();
    match client.read_arm_report() {
        Ok((_, errors)) => report.row(
            "controller errors",
            errors.is_empty(),
            if errors.is_empty() {
                "none".into()
            } else {
                errors
                    .iter()
                    .map(|c| c.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            },
            expected,
        ),
        Err(e) => report.unmeasured("controller errors", e, expected),
    }
}

/// The controller must allow at least the range the model plans with (to 0.5 deg).
fn check_joint_limits(
    report: &mut PreflightReport,
    client: &mut RealmanClient,
    model: &KinematicModel,
) {
    let expected = "controller's range covers the model's (0.5 deg)".to_string();
    let (min, max) = match client.read_joint_limits() {
        Ok(l) => l,
        Err(e) => return report.unmeasured("joint limits", e, expected),
    };
    let slack = 0.5f64.to_radians();
    let narrower: Vec<String> = model
        .joint_position_limits_rad()
        .iter()
        .enumerate()
        .filter(|(k, (lo, hi))| min[*k] > lo + slack || max[*k] < hi - slack)
        .map(|(k, (lo, hi))| {
            format!(
                "joint {}: [{:.1}, {:.1}] vs model [{:.1}, {:.1}] deg",
                k + 1,
                min[k].to_degrees(),
                max[k].to_degrees(),
                lo.to_degrees(),
                hi.to_degrees()
            )
        })
        .collect();
    let measured = if narrower.is_empty() {
        "all 6 joints cover the model".into()
    } else {
        narrower.join("; ")
    };
    report.row("joint limits", narrower.is_empty(), measured, expected);
}

fn check_tool(
    report: &mut PreflightReport,
    client: &mut RealmanClient,
    spec: &RealmanSpec,
    model: &KinematicModel,
) {
    let (want_pose, want_kg) = expected_tool(spec, model);
    let p = &spec.preflight;
    let (frame, payload_kg, _com) = match client.read_tool_frame() {
        Ok(t) => t,
        Err(e) => {
            report.unmeasured("tool frame", &e, "the scenario's tool".into());
            return report.unmeasured("payload", e, format!("{want_kg:.3} kg"));
        }
    };
    let dp_mm = (frame.pose.translation.vector - want_pose.translation.vector).norm() * 1e3;
    let dr_deg = frame
        .pose
        .rotation
        .angle_to(&want_pose.rotation)
        .to_degrees();
    let name_ok = frame.name == spec.tool_name;
    report.row(
        "tool frame",
        name_ok && dp_mm <= p.tool_tolerance_mm && dr_deg <= p.tool_tolerance_deg,
        format!("\"{}\", {dp_mm:.2} mm / {dr_deg:.2} deg off", frame.name),
        format!(
            "\"{}\" within {} mm / {} deg",
            spec.tool_name, p.tool_tolerance_mm, p.tool_tolerance_deg
        ),
    );
    report.row(
        "payload",
        (payload_kg - want_kg).abs() <= p.payload_tolerance_kg,
        format!("{payload_kg:.3} kg"),
        format!("{want_kg:.3} +- {} kg", p.payload_tolerance_kg),
    );
}

/// In free air the sensor carries only the probe: the magnitude of its force, less the probe's
/// weight, is the sensor's offset; its spread is the noise.
fn check_tare(
    report: &mut PreflightReport,
    client: &mut RealmanClient,
    spec: &RealmanSpec,
    model: &KinematicModel,
) {
    let p = &spec.preflight;
    let weight_n = model.tool_mass_kg() * G_M_S2;
    let expected = format!(
        "| |F| - probe weight {weight_n:.2} N | <= {} N, spread <= {} N",
        p.tare_max_n, p.tare_noise_max_n
    );
    let mut mags = Vec::new();
    let mut last_time = f64::NEG_INFINITY;
    let started = Instant::now();
    while mags.len() < 20 && started.elapsed() < Duration::from_secs(3) {
        match client.read_wrench_sample() {
            Ok(s) => {
                // Only fresh samples: reads between polls repeat the last one.
                if s.time_s > last_time {
                    last_time = s.time_s;
                    mags.push(s.wrench.force_n.norm());
                }
            }
            Err(e) => return report.unmeasured("F/T in free air", e, expected),
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    if mags.len() < 2 {
        return report.unmeasured(
            "F/T in free air",
            "fewer than 2 fresh samples in 3 s",
            expected,
        );
    }
    let n = mags.len() as f64;
    let mean = mags.iter().sum::<f64>() / n;
    let spread = (mags.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    let offset = (mean - weight_n).abs();
    report.row(
        "F/T in free air",
        offset <= p.tare_max_n && spread <= p.tare_noise_max_n,
        format!(
            "|F| {mean:.2} N: offset {offset:.2} N, spread {spread:.3} N ({} samples)",
            mags.len()
        ),
        expected,
    );
}

/// Every pose the scenario can ask for — the corners of its `[start]` box and each goal of its
/// subjects, under its `[placement]` — has an IK solution with every joint at least the margin
/// inside its limits.
fn check_reach(
    report: &mut PreflightReport,
    spec: &RealmanSpec,
    scenario: &Scenario,
    ctx: &CampaignContext,
) {
    let margin = spec.preflight.reach_margin_deg.to_radians();
    let expected = format!(
        "start box corners and every goal reachable, joints >= {} deg inside limits",
        spec.preflight.reach_margin_deg
    );
    let task = scenario.task.phantom_task();
    let base_from_phantom = scenario.placement.base_from_phantom();
    let home = RM65B_NECK_HOME_DEG.map(f64::to_radians);
    let limits = ctx.model.joint_position_limits_rad();
    let s = &scenario.start;
    let mut poses: Vec<(String, Isometry3<f64>)> = Vec::new();
    for (k, subject) in ctx.subjects.iter().enumerate() {
        let phantom = ctx.phantom(k, phantoms::MotionConfig::default());
        for g in 0..task.goal_count() {
            let goal = goals::target_pose(&phantom, task, g, 0.0);
            poses.push((
                format!("{} goal {}", subject.name, g + 1),
                base_from_phantom * goal,
            ));
        }
        let goal1 = goals::target_pose(&phantom, task, 0, 0.0);
        for (sx, sy, sz) in [
            (-1.0, -1.0, -1.0),
            (1.0, -1.0, 1.0),
            (-1.0, 1.0, 1.0),
            (1.0, 1.0, -1.0),
        ] {
            let rot = UnitQuaternion::from_euler_angles(
                (sx * s.rx_deg).to_radians(),
                (sy * s.ry_deg).to_radians(),
                (sz * s.rz_deg).to_radians(),
            );
            let corner = goal1
                * Isometry3::from_parts(
                    Translation3::new(sx * s.x_mm * 1e-3, sy * s.y_mm * 1e-3, -0.01),
                    rot,
                );
            poses.push((
                format!("{} start corner", subject.name),
                base_from_phantom * corner,
            ));
        }
    }
    let mut worst: Option<(String, f64)> = None;
    let mut failed: Vec<String> = Vec::new();
    for (name, pose) in &poses {
        match ctx
            .model
            .ik(pose, FrameId::Probe, &home, &IkOptions::default())
        {
            Ok(sol) => {
                let inside = (0..JOINTS)
                    .map(|j| (sol.q_rad[j] - limits[j].0).min(limits[j].1 - sol.q_rad[j]))
                    .fold(f64::INFINITY, f64::min);
                if inside < margin {
                    failed.push(format!(
                        "{name}: {:.1} deg from a limit",
                        inside.to_degrees()
                    ));
                }
                if worst.as_ref().is_none_or(|(_, w)| inside < *w) {
                    worst = Some((name.clone(), inside));
                }
            }
            Err(e) => failed.push(format!("{name}: {e}")),
        }
    }
    let measured = match (failed.first(), &worst) {
        (Some(first), _) => format!(
            "{} of {} unreachable, e.g. {first}",
            failed.len(),
            poses.len()
        ),
        (None, Some((name, inside))) => format!(
            "{} poses, closest to a limit: {name} at {:.1} deg",
            poses.len(),
            inside.to_degrees()
        ),
        (None, None) => "no poses".into(),
    };
    report.row(
        "reach",
        failed.is_empty() && !poses.is_empty(),
        measured,
        expected,
    );
}

/// Streams the arm's own position for `timing_s` while reading its state: the request round
/// trip and the streaming period, p50 / p99.
fn check_timing(report: &mut PreflightReport, client: &mut RealmanClient, spec: &RealmanSpec) {
    let p = &spec.preflight;
    let expected = format!(
        "round trip p99 <= {} ms, stream period p99 <= {} ms",
        p.max_round_trip_p99_ms, p.max_stream_period_p99_ms
    );
    let hold = match client.read_arm_state() {
        Ok(s) => s.joint_positions_rad,
        Err(e) => return report.unmeasured("link timing", e, expected),
    };
    let mut rtts_ms = Vec::new();
    let mut errors = 0u32;
    let started = Instant::now();
    while started.elapsed().as_secs_f64() < p.timing_s {
        if let Err(e) = client.set_stream_target(&hold) {
            client.pause_streaming();
            return report.unmeasured("link timing", e, expected);
        }
        let t = Instant::now();
        match client.read_arm_report() {
            Ok(_) => rtts_ms.push(t.elapsed().as_secs_f64() * 1e3),
            Err(_) => errors += 1,
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    client.pause_streaming();
    let stream = client.stream_timing();
    rtts_ms.sort_by(f64::total_cmp);
    let q = |v: &[f64], f: f64| drivers::realman::timing::quantile_sorted(v, f);
    let (rtt50, rtt99) = (q(&rtts_ms, 0.5), q(&rtts_ms, 0.99));
    let (s50, s99) = (stream.p50_s * 1e3, stream.p99_s * 1e3);
    let passed = !rtts_ms.is_empty()
        && errors == 0
        && rtt99 <= p.max_round_trip_p99_ms
        && s99 <= p.max_stream_period_p99_ms;
    report.row(
        "link timing",
        passed,
        format!(
            "round trip p50 {rtt50:.1} / p99 {rtt99:.1} ms ({} requests, {errors} lost); stream p50 {s50:.1} / p99 {s99:.1} ms",
            rtts_ms.len()
        ),
        expected,
    );
}
