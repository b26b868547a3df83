//! Policy cost: one closed-loop decision (network forward at B = 1, goal features cached, as
//! `LearnedPolicy::decide` runs it) and one stage-1 optimiser step (forward + backward + AdamW at
//! the config's batch), at the tiny config (8 x 8 latents) and the paper-sized one (32 x 32).
//!
//! `cargo bench -p worldmodel --bench policy_step -- --warm-up-time 1 --measurement-time 3`
//! Threads: `POLICY_BENCH_THREADS=n` (default 1: tiny tensors gain nothing from more).

use std::hint::black_box;

use controllers::primitives::ActionCalibration;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use tch::nn::OptimizerConfig;
use tch::{nn, Device, Kind, Tensor};
use worldmodel::policy::train::stage1_loss;
use worldmodel::policy::{GoalBank, PolicyBatch, PolicyConfig, PolicyModel};

fn calibration() -> ActionCalibration {
    let scales = [1e-3, 1e-3, 1e-3, 0.01, 0.01, 0.01];
    ActionCalibration {
        scales,
        none_below: [0.2; 6],
        large_from: [0.7; 6],
        small_step: scales.map(|s| 0.45 * s),
        large_step: scales,
    }
}

fn model(cfg: PolicyConfig) -> PolicyModel {
    let n = &cfg.net;
    let px = n.latent_px as i64;
    let j = n.goal_samples as i64;
    tch::manual_seed(0);
    let bank = GoalBank::new(
        Tensor::randn([4, j, 4, px, px], (Kind::Float, Device::Cpu)),
        vec![0.05; 4],
    )
    .expect("bank");
    PolicyModel::new(cfg, calibration(), bank, Device::Cpu).expect("model")
}

fn batch(cfg: &PolicyConfig, b: i64) -> PolicyBatch {
    let n = &cfg.net;
    let (c, h, px) = (
        n.context_frames as i64,
        n.horizon as i64,
        n.latent_px as i64,
    );
    let opts = (Kind::Float, Device::Cpu);
    PolicyBatch {
        latents: Tensor::randn([b, c, 4, px, px], opts),
        prev_actions: Tensor::randn([b, c, 6], opts),
        goal_index: Tensor::randint(4, [b, h], (Kind::Int64, Device::Cpu)),
        axis: Tensor::randint(6, [b, h], (Kind::Int64, Device::Cpu)),
        bin: Tensor::randint(5, [b, h], (Kind::Int64, Device::Cpu)),
        stop: Tensor::zeros([b, h], opts),
        valid: Tensor::ones([b, h], opts),
        goal_end: Tensor::full([b], 4, (Kind::Int64, Device::Cpu)),
    }
}

fn bench(c: &mut Criterion) {
    let threads = std::env::var("POLICY_BENCH_THREADS")
        .ok()
        .and_then(|s| s.parse::<i32>().ok())
        .unwrap_or(1);
    tch::set_num_threads(threads);
    for (name, cfg) in [
        ("tiny", PolicyConfig::tiny()),
        ("paper", PolicyConfig::paper()),
    ] {
        let m = model(cfg.clone());
        let gf = tch::no_grad(|| m.net.goal_features(&m.bank));
        let one = batch(&cfg, 1);
        let mut g = c.benchmark_group(format!("policy_{name}"));
        if name == "paper" {
            // A paper-sized step takes about a second on a CPU.
            g.sample_size(10);
        }
        g.throughput(Throughput::Elements(1));
        g.bench_function("decide_forward_b1", |bch| {
            bch.iter(|| {
                tch::no_grad(|| {
                    black_box(m.net.forward_with_goals(
                        &one.latents,
                        &one.prev_actions,
                        gf.as_ref(),
                        &one.goal_index,
                        false,
                    ))
                })
            })
        });
        let b = cfg.stage1.micro_batch as i64;
        let train = batch(&cfg, b);
        let mut opt = nn::adamw(0.9, 0.999, cfg.stage1.weight_decay)
            .build(&m.vs, cfg.stage1.lr)
            .expect("optimiser");
        g.throughput(Throughput::Elements(b as u64));
        g.bench_function(format!("stage1_step_b{b}"), |bch| {
            bch.iter(|| {
                let out = m.forward(&train, true);
                let (loss, _) = stage1_loss(&out, &train, &cfg.stage1);
                opt.backward_step(&loss);
            })
        });
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
