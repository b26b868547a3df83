//! The closed loop on both physics backends: the same carotid (and thyroid) trial (same subject,
//! start pose, seeds and expert) on `rapier` and on `mujoco` reaches the same goals in about the
//! same time,
//! with the same contact-force picture; the probe paths agree closely until the policy's
//! image-driven decisions part (a sub-millimetre difference can change one decision, after
//! which the two runs are different scans of the same neck).
//!
//! The sim-level cross-checks (joint trajectory, press on the compliant box) are in
//! `sim/tests/physics_crosscheck.rs`.

use controllers::episode::{EpisodeObserver, TickRecord};
use nalgebra::Isometry3;
use scenarios::run::run_trial;
use scenarios::scenario::{Physics, PolicySpec, Scenario};
use scenarios::trial::{build_world, CampaignContext, TrialRun};
use sim::PhysicsEngine;

fn scenario(file: &str) -> Scenario {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(file);
    let mut s = Scenario::load(&path).expect("shipped scenario loads");
    if let PolicySpec::Expert(e) = &mut s.policy {
        e.error_rate = 0.0;
        e.hesitation_rate = 0.0;
        e.late_stop_rate = 0.0;
    }
    s
}

/// Probe pose and normal force at every control tick.
#[derive(Default)]
struct Path {
    time_s: Vec<f64>,
    tcp: Vec<Isometry3<f64>>,
    normal_force_n: Vec<f64>,
}

impl EpisodeObserver for Path {
    fn on_tick(&mut self, tick: &TickRecord<'_>) {
        if let Some(s) = tick.state {
            self.time_s.push(tick.time_s);
            self.tcp.push(s.tcp_pose);
            self.normal_force_n.push(tick.normal_force_n);
        }
    }
}

fn run(file: &str, engine: PhysicsEngine, index: u32) -> (TrialRun, Path) {
    let mut s = scenario(file);
    s.twin.physics = engine;
    s.physics = match engine {
        PhysicsEngine::Rapier => Physics::Rapier,
        PhysicsEngine::Mujoco => Physics::Mujoco,
    };
    // Campaigns that do not take `physics = "mujoco"` yet still run it from the [twin] table.
    let ctx = CampaignContext::new(&s).or_else(|_| {
        let mut rapier = s.clone();
        rapier.physics = Physics::Rapier;
        CampaignContext::new(&rapier)
    });
    let ctx = ctx.expect("context");
    // The trial really runs on the engine asked for.
    let world = build_world(&ctx, &s, index, s.seed).expect("world");
    assert_eq!(world.twin.borrow().physics(), engine);
    let mut path = Path::default();
    let run = run_trial(&ctx, &s, index, s.seed, &mut path).expect("trial");
    (run, path)
}

/// Compares trial `index` across the engines; returns how long the probe paths stay within
/// 0.5 mm and the largest normal-force difference until then.
fn compare(file: &str, index: u32) {
    let (ra, pa) = run(file, PhysicsEngine::Rapier, index);
    let (rb, pb) = run(file, PhysicsEngine::Mujoco, index);
    let (a, b) = (&ra.record, &rb.record);
    let reached = |r: &scenarios::report::TrialRecord| {
        r.goals
            .iter()
            .map(|g| (g.name.clone(), g.reached))
            .collect::<Vec<_>>()
    };
    // Where the two paths part: the first tick with the probes more than 0.5 mm apart.
    let n = pa.tcp.len().min(pb.tcp.len());
    let d_m: Vec<f64> = (0..n)
        .map(|i| (pa.tcp[i].translation.vector - pb.tcp[i].translation.vector).norm())
        .collect();
    let part = d_m.iter().position(|d| *d > 0.5e-3).unwrap_or(n);
    let df_max = (0..part)
        .map(|i| (pa.normal_force_n[i] - pb.normal_force_n[i]).abs())
        .fold(0.0, f64::max);
    let d_max = d_m[..part].iter().copied().fold(0.0, f64::max);
    let part_s = pa.time_s[part.saturating_sub(1)];
    let (fa, fb) = (&a.outcome.forces, &b.outcome.forces);
    println!(
        "{file} trial {index} ({}): {:?} / {:?}; goals {:?} / {:?}",
        a.subject,
        a.outcome.end,
        b.outcome.end,
        a.goals.iter().map(|g| g.time_s).collect::<Vec<_>>(),
        b.goals.iter().map(|g| g.time_s).collect::<Vec<_>>()
    );
    println!(
        "  probe paths within 0.5 mm until {part_s:.2} s of {:.2} s (max {:.3} mm), normal force within {df_max:.3} N until then",
        a.outcome.end_time_s,
        d_max * 1e3
    );
    println!(
        "  rapier / mujoco: max force {:.3} / {:.3} N, mean normal {:.3} / {:.3} N, outside band {:.2} / {:.2} s",
        fa.max_force_n,
        fb.max_force_n,
        fa.mean_normal_force_n,
        fb.mean_normal_force_n,
        fa.time_outside_band_s,
        fb.time_outside_band_s
    );
    assert_eq!(a.outcome.end, b.outcome.end, "trial {index}: end reason");
    assert_eq!(reached(a), reached(b), "trial {index}: goal verdicts");
    for (ga, gb) in a.goals.iter().zip(&b.goals) {
        if let (Some(ta), Some(tb)) = (ga.time_s, gb.time_s) {
            assert!(
                (ta - tb).abs() <= 2.0,
                "trial {index}: {} at {ta} / {tb} s",
                ga.name
            );
        }
    }
    assert!(
        (fa.max_force_n - fb.max_force_n).abs() < 0.5
            && (fa.mean_normal_force_n - fb.mean_normal_force_n).abs() < 0.2,
        "trial {index}: force statistics"
    );
    // Until the first goal, the loop sees the same images on both: the paths must not part.
    if let Some(t1) = a.goals[0].time_s {
        assert!(
            part_s >= t1,
            "trial {index}: paths parted at {part_s} s, before goal 1 at {t1} s"
        );
    }
    assert!(
        df_max < 0.2,
        "trial {index}: normal force differs by {df_max} N on the common path"
    );
}

#[test]
fn carotid_trials_give_the_same_verdicts_on_both_engines() {
    for index in 0..2 {
        compare("carotid.toml", index);
    }
}

#[test]
fn a_thyroid_trial_gives_the_same_verdicts_on_both_engines() {
    compare("thyroid.toml", 0);
}
