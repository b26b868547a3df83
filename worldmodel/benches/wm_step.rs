//! World-model inference cost at the tiny config: ms per denoising step (one CDiT forward) and
//! frames/s of a whole prediction (DDIM with 1/5/10/50 steps + VAE decode), for 1 and 20 batched
//! trials. Criterion's "thrpt" line for `predict_frame` is frames/s.
//!
//! `cargo bench -p worldmodel --bench wm_step -- --warm-up-time 1 --measurement-time 3`
//! Threads: libtorch's default, or `WM_BENCH_THREADS=n`. `WM_BENCH_CONFIG=s|b|l|xl` benches a
//! bigger CDiT (256 px, 32x32 latents; random weights), e.g. on a GPU host.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use tch::{Device, Kind, Tensor};
use worldmodel::config::{CditConfig, VaeConfig, WorldModelConfig};
use worldmodel::diffusion::Sampler;
use worldmodel::world_model::WorldModel;

fn model() -> WorldModel {
    if let Some(n) = std::env::var("WM_BENCH_THREADS")
        .ok()
        .and_then(|s| s.parse::<i32>().ok())
    {
        tch::set_num_threads(n);
    }
    tch::manual_seed(0);
    let mut c = WorldModelConfig::tiny([0.01, 0.01, 0.01, 0.1, 0.1, 0.1]);
    if let Some(cd) = std::env::var("WM_BENCH_CONFIG")
        .ok()
        .and_then(|n| CditConfig::preset(&n))
    {
        c.image_px = cd.latent_px * 8;
        c.cdit = cd;
        c.vae = VaeConfig::stable_diffusion();
        c.vae.scaling_factor = 0.18215;
    }
    let device = worldmodel::default_device();
    let m = WorldModel::random(c, device).expect("bench config is valid");
    // Non-zero modulation so the forward is not trivially zero (cost is the same either way).
    tch::no_grad(|| {
        for (n, mut t) in m.cdit_vs.variables() {
            if n.contains("adaLN") || n.contains("final_layer") {
                let r = t.randn_like() * 0.02;
                t.copy_(&r);
            }
        }
    });
    println!(
        "device {:?}, threads {}, CDiT hidden {} depth {} ({} params), image {} px",
        device,
        tch::get_num_threads(),
        m.config.cdit.hidden,
        m.config.cdit.depth,
        worldmodel::cdit::parameter_count(&m.cdit_vs),
        m.config.image_px
    );
    m
}

fn bench(c: &mut Criterion) {
    let m = model();
    let cfg = m.config.cdit.clone();
    let d = m.device;
    let s = cfg.latent_px;
    let mut g = c.benchmark_group("denoise_step");
    g.sample_size(10);
    for b in [1i64, 20] {
        let ctx = Tensor::randn([b, cfg.context_frames, 4, s, s], (Kind::Float, d));
        let x = Tensor::randn([b, 4, s, s], (Kind::Float, d));
        let t = Tensor::full([b], 500, (Kind::Int64, d));
        let a = Tensor::randn([b, 6], (Kind::Float, d));
        let dt = Tensor::full([b], 0.1, (Kind::Float, d));
        let tokens = tch::no_grad(|| m.cdit.embed_context(&ctx));
        g.bench_with_input(BenchmarkId::new("batch", b), &b, |bch, _| {
            bch.iter(|| {
                let y = tch::no_grad(|| m.cdit.forward_embedded(&x, &t, &tokens, &a, &dt));
                black_box(y.double_value(&[0, 0, 0, 0]))
            })
        });
    }
    g.finish();

    let mut g = c.benchmark_group("predict_frame");
    g.sample_size(10);
    for b in [1usize, 20] {
        let ctx = Tensor::randn([b as i64, cfg.context_frames, 4, s, s], (Kind::Float, d));
        let acts = vec![[0.002, 0.0, 0.0, 0.0, 0.0, 0.05]; b];
        let dts = vec![0.1; b];
        g.throughput(Throughput::Elements(b as u64));
        for steps in [1usize, 5, 10, 50] {
            let sampler = Sampler::Ddim { steps, eta: 0.0 };
            g.bench_with_input(
                BenchmarkId::new(format!("ddim{steps}"), format!("batch{b}")),
                &steps,
                |bch, _| {
                    bch.iter(|| {
                        let z = m
                            .predict_latent(&ctx, &acts, &dts, sampler, 1)
                            .expect("valid inputs");
                        black_box(m.decode_frames(&z))
                    })
                },
            );
        }
    }
    g.finish();
    if d != Device::Cpu {
        tch::Cuda::synchronize(0);
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
