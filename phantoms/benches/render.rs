//! B-mode frame cost: `cargo bench -p phantoms --bench render -- --warm-up-time 1 --measurement-time 3`.
//! Prints ms per 256x256 frame and frames/s for the standard views, single thread.

use std::time::Instant;

use criterion::{black_box, criterion_group, Criterion};
use phantoms::goals::{self, Task};
use phantoms::render::{BModeRenderer, ProbeConfig};
use phantoms::{subjects, MotionConfig, Phantom};

fn views() -> Vec<(&'static str, Task, usize)> {
    vec![
        ("carotid_transverse", Task::Carotid, 0),
        ("carotid_longitudinal", Task::Carotid, 1),
        ("thyroid_transverse", Task::Thyroid, 2),
        ("thyroid_longitudinal", Task::Thyroid, 3),
    ]
}

fn bench(c: &mut Criterion) {
    let subject = subjects::load("s01").expect("shipped subject");
    let phantom = Phantom::new(&subject, MotionConfig::all_on());
    let mut renderer = BModeRenderer::new(ProbeConfig::default()).expect("default probe");
    let mut group = c.benchmark_group("render_256x256");
    for (name, task, k) in views() {
        let pose = goals::target_pose(&phantom, task, k, 0.0);
        let mut t = 0.0;
        group.bench_function(name, |b| {
            b.iter(|| {
                t += 1.0 / 30.0;
                black_box(renderer.render(&phantom, &pose, 0.002, t))
            })
        });
    }
    group.finish();
}

/// A plain timing summary in the units the project tracks.
fn summary() {
    let subject = subjects::load("s01").expect("shipped subject");
    let t0 = Instant::now();
    let phantom = Phantom::new(&subject, MotionConfig::all_on());
    println!(
        "\nPhantom::new (anatomy, stiffness map; lobe sections on first use): {:.1} ms",
        t0.elapsed().as_secs_f64() * 1e3
    );
    let mut renderer = BModeRenderer::new(ProbeConfig::default()).expect("default probe");
    println!("B-mode renderer, 256x256, one thread, motion on:");
    for (name, task, k) in views() {
        let pose = goals::target_pose(&phantom, task, k, 0.0);
        for i in 0..20 {
            black_box(renderer.render(&phantom, &pose, 0.002, i as f64 * 0.033));
        }
        let n = 300;
        let mut best = f64::MAX;
        let mut total = 0.0;
        for i in 0..n {
            let t0 = Instant::now();
            black_box(renderer.render(&phantom, &pose, 0.002, i as f64 * 0.033));
            let dt = t0.elapsed().as_secs_f64();
            best = best.min(dt);
            total += dt;
        }
        let mean = total / n as f64;
        println!(
            "  {name:<22} {:.3} ms/frame (best {:.3}), {:.0} frames/s",
            mean * 1e3,
            best * 1e3,
            1.0 / mean
        );
    }
}

criterion_group!(benches, bench);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    summary();
}
