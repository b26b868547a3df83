//! Policy training (paper section II-C, Fig. predictor b and c).
//!
//! Stage 1 imitates demonstrations: L_sup = l_axis CE_axis + l_bin CE_bin + l_stop CE_stop, with
//! the axis and bin losses on non-stop steps and the stop loss over the whole horizon.
//! Stage 2 fine-tunes the same network as an actor-critic on a frozen latent simulator (the world
//! model): sample axis, bin and stop; if not stopping, map (axis, bin) to a bounded relative
//! motion with the calibration's inverse map and roll one step; reward
//! R = alpha (d_t - d_{t+1}) - beta d_{t+1} + R_stop - lambda_a |a|_1 - lambda_s |a - a_prev|_1;
//! advantage R + gamma V(x_{t+1}) - V(x_t) weights the log-probabilities of the sampled choices,
//! and the value head regresses R + gamma V(x_{t+1}).

use std::time::Instant;

use controllers::primitives::{Axis, Bin};
use controllers::seed::stream_seed;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::nn::OptimizerConfig;
use tch::{nn, Kind, Tensor};

use super::checkpoint::PolicyModel;
use super::config::Stage1Config;
use super::dataset::{PolicyBatch, PolicyDataset};
use super::net::PolicyOutput;
use super::{PolicyError, AXES, BINS};

/// A frozen model of latent dynamics: the next latent after applying relative motions.
pub trait LatentSimulator {
    /// `context [B, c, C, h, w]` (oldest first), one SI relative motion per batch element (probe
    /// frame, `[x, y, z (m), rx, ry, rz (rad)]`), time offset `dt_s`; returns `[B, C, h, w]`.
    fn step(&self, context: &Tensor, actions: &[[f64; AXES]], dt_s: f64) -> Tensor;
}

/// One optimiser step of stage 1.
#[derive(Clone, Debug)]
pub struct Stage1Progress {
    pub epoch: usize,
    pub step: usize,
    pub total_steps: usize,
    pub loss: f64,
    pub axis_loss: f64,
    pub bin_loss: f64,
    pub stop_loss: f64,
}

#[derive(Clone, Debug)]
pub struct Stage1Report {
    pub epochs: usize,
    pub steps: usize,
    /// Mean total loss of each epoch.
    pub epoch_loss: Vec<f64>,
    pub seconds: f64,
    pub steps_per_s: f64,
    pub samples_per_s: f64,
}

/// The three parts of L_sup for a batch, and the weighted sum (with gradient).
pub fn stage1_loss(
    out: &PolicyOutput,
    batch: &PolicyBatch,
    cfg: &Stage1Config,
) -> (Tensor, [f64; 3]) {
    let valid = &batch.valid;
    let moving = valid * (1.0 - &batch.stop);
    let masked_mean = |per_step: &Tensor, mask: &Tensor| {
        (per_step * mask).sum(Kind::Float) / mask.sum(Kind::Float).clamp_min(1.0)
    };
    let axis_nll = -out
        .axis_logits
        .log_softmax(-1, Kind::Float)
        .gather(2, &batch.axis.unsqueeze(-1), false)
        .squeeze_dim(-1);
    let size = out.bin_logits.size();
    let idx = batch
        .axis
        .view([size[0], size[1], 1, 1])
        .expand([size[0], size[1], 1, BINS as i64], false);
    let bin_nll = -out
        .bin_logits
        .gather(2, &idx, false)
        .squeeze_dim(2)
        .log_softmax(-1, Kind::Float)
        .gather(2, &batch.bin.unsqueeze(-1), false)
        .squeeze_dim(-1);
    let s = &out.stop_logits;
    let pos: Tensor = &batch.stop * cfg.stop_pos_weight * s.log_sigmoid();
    let neg: Tensor = (1.0 - &batch.stop) * (-s).log_sigmoid();
    let stop_nll = -(pos + neg);
    let la = masked_mean(&axis_nll, &moving);
    let lb = masked_mean(&bin_nll, &moving);
    let ls = masked_mean(&stop_nll, valid);
    let parts = [
        la.double_value(&[]),
        lb.double_value(&[]),
        ls.double_value(&[]),
    ];
    let total = la * cfg.l_axis + lb * cfg.l_bin + ls * cfg.l_stop;
    (total, parts)
}

fn optimizer(vs: &nn::VarStore, lr: f64, weight_decay: f64) -> Result<nn::Optimizer, PolicyError> {
    Ok(nn::adamw(0.9, 0.999, weight_decay).build(vs, lr)?)
}

/// Stage 1: supervised training on `data` with `model.config.stage1`; `progress` is called after
/// every optimiser step.
pub fn train_stage1(
    model: &mut PolicyModel,
    data: &PolicyDataset,
    progress: &mut dyn FnMut(&Stage1Progress),
) -> Result<Stage1Report, PolicyError> {
    let cfg = model.config.stage1.clone();
    check_data(model, data)?;
    let mut opt = optimizer(&model.vs, cfg.lr, cfg.weight_decay)?;
    let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, "policy_stage1_order"));
    model
        .net
        .seed_dropout(stream_seed(cfg.seed, "policy_stage1_dropout"));
    let device = model.device();
    let steps_per_epoch = data.len().div_ceil(cfg.batch_size);
    let total = steps_per_epoch * cfg.epochs;
    let started = Instant::now();
    let mut step = 0;
    let mut epoch_loss = Vec::with_capacity(cfg.epochs);
    let mut order: Vec<usize> = (0..data.len()).collect();
    for epoch in 0..cfg.epochs {
        order.shuffle(&mut rng);
        let mut sum = 0.0;
        for chunk in order.chunks(cfg.batch_size) {
            opt.zero_grad();
            let mut parts_sum = [0.0; 3];
            let mut loss_sum = 0.0;
            for micro in chunk.chunks(cfg.micro_batch) {
                let batch = data.batch(micro, device);
                let out = model.forward(&batch, true);
                let (loss, parts) = stage1_loss(&out, &batch, &cfg);
                let w = micro.len() as f64 / chunk.len() as f64;
                (loss * w).backward();
                for (s, p) in parts_sum.iter_mut().zip(parts) {
                    *s += p * w;
                }
                loss_sum +=
                    w * (cfg.l_axis * parts[0] + cfg.l_bin * parts[1] + cfg.l_stop * parts[2]);
            }
            if cfg.grad_clip_norm > 0.0 {
                opt.clip_grad_norm(cfg.grad_clip_norm);
            }
            opt.step();
            step += 1;
            sum += loss_sum;
            progress(&Stage1Progress {
                epoch,
                step,
                total_steps: total,
                loss: loss_sum,
                axis_loss: parts_sum[0],
                bin_loss: parts_sum[1],
                stop_loss: parts_sum[2],
            });
        }
        epoch_loss.push(sum / steps_per_epoch.max(1) as f64);
    }
    let seconds = started.elapsed().as_secs_f64();
    model.history.push(format!(
        "stage1: {} epochs, {step} steps, {} windows, final epoch loss {:.4}",
        cfg.epochs,
        data.len(),
        epoch_loss.last().copied().unwrap_or(f64::NAN)
    ));
    Ok(Stage1Report {
        epochs: cfg.epochs,
        steps: step,
        epoch_loss,
        seconds,
        steps_per_s: step as f64 / seconds.max(1e-9),
        samples_per_s: (step * cfg.batch_size) as f64 / seconds.max(1e-9),
    })
}

fn check_data(model: &PolicyModel, data: &PolicyDataset) -> Result<(), PolicyError> {
    let n = &model.config.net;
    if data.context_frames() != n.context_frames || data.horizon() != n.horizon {
        return Err(PolicyError::Data(format!(
            "dataset windows have c = {}, H = {}; the network expects c = {}, H = {}",
            data.context_frames(),
            data.horizon(),
            n.context_frames,
            n.horizon
        )));
    }
    let s = data.latent_shape();
    if s != [
        n.latent_channels as i64,
        n.latent_px as i64,
        n.latent_px as i64,
    ] {
        return Err(PolicyError::Data(format!(
            "dataset latents are {s:?}, the network expects [{}, {}, {}]",
            n.latent_channels, n.latent_px, n.latent_px
        )));
    }
    Ok(())
}

/// One update of stage 2.
#[derive(Clone, Debug)]
pub struct Stage2Progress {
    pub epoch: usize,
    pub update: usize,
    pub total_updates: usize,
    /// Mean reward of this update's B transitions.
    pub mean_reward: f64,
    pub actor_loss: f64,
    pub value_loss: f64,
    /// Stops with d_t < tau_k so far (the goal advanced).
    pub successes: usize,
    /// Stops with d_t >= tau_k so far (the episode ended).
    pub premature: usize,
}

#[derive(Clone, Debug)]
pub struct Stage2Report {
    pub epochs: usize,
    pub updates: usize,
    /// Mean reward per transition in each epoch.
    pub epoch_mean_reward: Vec<f64>,
    /// Mean progress d_t - d_{t+1} toward the active goal per moving step, each epoch.
    pub epoch_mean_progress: Vec<f64>,
    pub successes: usize,
    pub premature: usize,
    /// Episodes that reached their task's last goal.
    pub completed: usize,
    pub seconds: f64,
    pub updates_per_s: f64,
}

/// One parallel rollout environment.
struct Env {
    context: Tensor,
    history: Tensor,
    goal: i64,
    goal_end: i64,
}

fn env_from(data: &PolicyDataset, window: usize) -> Env {
    let b = data.batch(&[window], tch::Device::Cpu);
    Env {
        context: b.latents.get(0),
        history: b.prev_actions.get(0),
        goal: b.goal_index.int64_value(&[0, 0]),
        goal_end: b.goal_end.int64_value(&[0]),
    }
}

fn sample_index(rng: &mut ChaCha8Rng, probs: &[f64]) -> usize {
    let u: f64 = rng.gen::<f64>() * probs.iter().sum::<f64>();
    let mut acc = 0.0;
    for (i, p) in probs.iter().enumerate() {
        acc += p;
        if u < acc {
            return i;
        }
    }
    probs.len() - 1
}

/// Stage 2: actor-critic fine-tuning with `sim` as the frozen world model, starting rollouts from
/// the windows of `starts`, with `model.config.stage2`.
pub fn train_stage2<S: LatentSimulator + ?Sized>(
    model: &mut PolicyModel,
    sim: &S,
    starts: &PolicyDataset,
    progress: &mut dyn FnMut(&Stage2Progress),
) -> Result<Stage2Report, PolicyError> {
    let cfg = model.config.stage2.clone();
    check_data(model, starts)?;
    let k = model.bank.goal_count();
    let tau: Vec<f64> = if cfg.tau_k.is_empty() {
        model.bank.tau().to_vec()
    } else {
        cfg.tau_k.clone()
    };
    if tau.len() != k {
        return Err(PolicyError::config(
            "stage2.tau_k",
            format!("{} values", tau.len()),
            "expected one threshold per goal of the bank (or none: the bank's)",
        ));
    }
    if let Some((i, t)) = tau.iter().enumerate().find(|(_, t)| !t.is_finite()) {
        return Err(PolicyError::Data(format!(
            "tau_{i} = {t}: calibrate the goal bank's thresholds (GoalBank::calibrate_tau) or set stage2.tau_k"
        )));
    }
    let device = model.device();
    let b = cfg.batch_size;
    let h = model.config.net.horizon as i64;
    let cal = model.calibration.clone();
    let mut opt = optimizer(&model.vs, cfg.lr, cfg.weight_decay)?;
    let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, "policy_stage2_actions"));
    let mut start_rng = ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, "policy_stage2_starts"));
    model
        .net
        .seed_dropout(stream_seed(cfg.seed, "policy_stage2_dropout"));
    let rollouts = starts.len().div_ceil(b);
    let total = cfg.epochs * rollouts * cfg.rollout_steps;
    let started = Instant::now();
    let (mut update, mut successes, mut premature, mut completed) = (0, 0, 0, 0);
    let mut epoch_mean_reward = Vec::with_capacity(cfg.epochs);
    let mut epoch_mean_progress = Vec::with_capacity(cfg.epochs);
    let mut order: Vec<usize> = (0..starts.len()).collect();
    for epoch in 0..cfg.epochs {
        order.shuffle(&mut start_rng);
        let (mut reward_sum, mut reward_n) = (0.0, 0usize);
        let (mut progress_sum, mut progress_n) = (0.0, 0usize);
        for r in 0..rollouts {
            let mut envs: Vec<Env> = (0..b)
                .map(|i| env_from(starts, order[(r * b + i) % order.len()]))
                .collect();
            for _ in 0..cfg.rollout_steps {
                let ctx = Tensor::stack(
                    &envs
                        .iter()
                        .map(|e| e.context.shallow_clone())
                        .collect::<Vec<_>>(),
                    0,
                )
                .to_device(device);
                let hist = Tensor::stack(
                    &envs
                        .iter()
                        .map(|e| e.history.shallow_clone())
                        .collect::<Vec<_>>(),
                    0,
                )
                .to_device(device);
                let goals: Vec<i64> = envs.iter().map(|e| e.goal).collect();
                let goal_t = Tensor::from_slice(&goals).to_device(device);
                let gi = goal_t.unsqueeze(1).repeat([1, h]);
                let out = model.forward_state(&ctx, &hist, &gi, true);
                let axis_logp = out.axis_logits.select(1, 0).log_softmax(-1, Kind::Float);
                let bin_logp = out.bin_logits.select(1, 0).log_softmax(-1, Kind::Float);
                let stop_logit = out.stop_logits.select(1, 0);
                let p_stop: Vec<f64> = Vec::<f64>::try_from(
                    stop_logit
                        .sigmoid()
                        .detach()
                        .to_kind(Kind::Double)
                        .to_device(tch::Device::Cpu),
                )?;
                let p_axis: Vec<f64> = Vec::<f64>::try_from(
                    axis_logp
                        .exp()
                        .detach()
                        .to_kind(Kind::Double)
                        .to_device(tch::Device::Cpu)
                        .flatten(0, -1),
                )?;
                let p_bin: Vec<f64> = Vec::<f64>::try_from(
                    bin_logp
                        .exp()
                        .detach()
                        .to_kind(Kind::Double)
                        .to_device(tch::Device::Cpu)
                        .flatten(0, -1),
                )?;
                let mut stop = vec![false; b];
                let mut axis = vec![0i64; b];
                let mut bin = vec![2i64; b];
                for i in 0..b {
                    stop[i] = rng.gen::<f64>() < p_stop[i];
                    let a = sample_index(&mut rng, &p_axis[i * AXES..(i + 1) * AXES]);
                    let o = (i * AXES + a) * BINS;
                    axis[i] = a as i64;
                    bin[i] = sample_index(&mut rng, &p_bin[o..o + BINS]) as i64;
                }
                // Log-probabilities of the sampled choices (axis and bin only count when moving).
                let stop_f: Vec<f32> = stop.iter().map(|s| if *s { 1.0 } else { 0.0 }).collect();
                let stop_t = Tensor::from_slice(&stop_f).to_device(device);
                let axis_t = Tensor::from_slice(&axis).to_device(device).unsqueeze(1);
                let bin_t = Tensor::from_slice(&bin).to_device(device).unsqueeze(1);
                let lp_stop = &stop_t * stop_logit.log_sigmoid()
                    + (1.0 - &stop_t) * (-&stop_logit).log_sigmoid();
                let lp_axis = axis_logp.gather(1, &axis_t, false).squeeze_dim(1);
                let chosen_bins = bin_logp
                    .gather(
                        1,
                        &axis_t
                            .unsqueeze(2)
                            .expand([b as i64, 1, BINS as i64], false),
                        false,
                    )
                    .squeeze_dim(1);
                let lp_bin = chosen_bins.gather(1, &bin_t, false).squeeze_dim(1);
                let logp = &lp_stop + (1.0 - &stop_t) * (lp_axis + lp_bin);
                let ent_axis = -(axis_logp.exp() * &axis_logp).sum_dim_intlist(
                    [1i64].as_slice(),
                    false,
                    Kind::Float,
                );
                let ent_bin = -(chosen_bins.exp() * &chosen_bins).sum_dim_intlist(
                    [1i64].as_slice(),
                    false,
                    Kind::Float,
                );
                let ps = stop_logit.sigmoid();
                let ent_pos: Tensor = &ps * stop_logit.log_sigmoid();
                let ent_neg: Tensor = (1.0 - &ps) * (-&stop_logit).log_sigmoid();
                let ent_stop = -(ent_pos + ent_neg);
                let entropy: Tensor = ent_stop + (1.0 - &ps) * (ent_axis + ent_bin);

                // Roll the simulator for the environments that move.
                let (next_latent, d_t, d_next) = tch::no_grad(|| {
                    let last = ctx.select(1, -1);
                    let d_t = model.bank.distance(&last, &goal_t);
                    let moving: Vec<i64> = (0..b as i64).filter(|i| !stop[*i as usize]).collect();
                    let mut next = last.copy();
                    if !moving.is_empty() {
                        let motions: Vec<[f64; AXES]> = moving
                            .iter()
                            .map(|&i| {
                                let i = i as usize;
                                cal.motion(Axis::ALL[axis[i] as usize], Bin::ALL[bin[i] as usize])
                                    .0
                            })
                            .collect();
                        let idx = Tensor::from_slice(&moving).to_device(device);
                        let rolled = sim.step(&ctx.index_select(0, &idx), &motions, cfg.dt_s);
                        let _ = next.index_copy_(
                            0,
                            &idx,
                            &rolled.to_device(device).to_kind(Kind::Float),
                        );
                    }
                    let d_next = model.bank.distance(&next, &goal_t);
                    (next, d_t, d_next)
                });
                let d_t: Vec<f64> =
                    Vec::<f64>::try_from(d_t.to_kind(Kind::Double).to_device(tch::Device::Cpu))?;
                let d_next: Vec<f64> =
                    Vec::<f64>::try_from(d_next.to_kind(Kind::Double).to_device(tch::Device::Cpu))?;

                // Rewards and transitions.
                let mut reward = vec![0f32; b];
                let mut terminal = vec![0f32; b];
                let next_cpu = next_latent.to_device(tch::Device::Cpu);
                for i in 0..b {
                    let a_norm = if stop[i] {
                        [0.0; AXES]
                    } else {
                        cal.normalise(
                            &cal.motion(Axis::ALL[axis[i] as usize], Bin::ALL[bin[i] as usize]),
                        )
                    };
                    let prev: Vec<f64> =
                        Vec::<f64>::try_from(envs[i].history.get(-1).to_kind(Kind::Double))?;
                    let l1: f64 = a_norm.iter().map(|v| v.abs()).sum();
                    let smooth: f64 = a_norm.iter().zip(&prev).map(|(a, p)| (a - p).abs()).sum();
                    let k_i = envs[i].goal as usize;
                    if !stop[i] {
                        progress_sum += d_t[i] - d_next[i];
                        progress_n += 1;
                    }
                    let mut r_stop = 0.0;
                    if stop[i] {
                        if d_t[i] < tau[k_i] {
                            r_stop = cfg.r_succ;
                            successes += 1;
                            envs[i].goal += 1;
                            if envs[i].goal >= envs[i].goal_end {
                                completed += 1;
                                terminal[i] = 1.0;
                            }
                        } else {
                            r_stop = -cfg.r_prem;
                            premature += 1;
                            if cfg.premature_stop_ends_rollout {
                                terminal[i] = 1.0;
                            }
                        }
                    }
                    reward[i] = (cfg.alpha * (d_t[i] - d_next[i]) - cfg.beta * d_next[i] + r_stop
                        - cfg.lambda_a * l1
                        - cfg.lambda_s * smooth) as f32;
                    let c = envs[i].context.size()[0];
                    envs[i].context = Tensor::cat(
                        &[
                            envs[i].context.narrow(0, 1, c - 1),
                            next_cpu.get(i as i64).unsqueeze(0),
                        ],
                        0,
                    );
                    let a_t = Tensor::from_slice(&a_norm.map(|v| v as f32)).unsqueeze(0);
                    envs[i].history = Tensor::cat(&[envs[i].history.narrow(0, 1, c - 1), a_t], 0);
                    if envs[i].goal >= envs[i].goal_end {
                        // Keep the index valid for the bootstrap forward; the value is masked.
                        envs[i].goal = envs[i].goal_end - 1;
                    }
                }
                let reward_t = Tensor::from_slice(&reward).to_device(device);
                let terminal_t = Tensor::from_slice(&terminal).to_device(device);
                let v_next = tch::no_grad(|| {
                    let ctx = Tensor::stack(
                        &envs
                            .iter()
                            .map(|e| e.context.shallow_clone())
                            .collect::<Vec<_>>(),
                        0,
                    )
                    .to_device(device);
                    let hist = Tensor::stack(
                        &envs
                            .iter()
                            .map(|e| e.history.shallow_clone())
                            .collect::<Vec<_>>(),
                        0,
                    )
                    .to_device(device);
                    let goals: Vec<i64> = envs.iter().map(|e| e.goal).collect();
                    let gi = Tensor::from_slice(&goals)
                        .to_device(device)
                        .unsqueeze(1)
                        .repeat([1, h]);
                    model.forward_state(&ctx, &hist, &gi, false).value
                });
                let bootstrap: Tensor = (1.0 - &terminal_t) * v_next * cfg.gamma;
                let target = (&reward_t + bootstrap).detach();
                let advantage = (&target - out.value.detach()).detach();
                let actor = -(&advantage * &logp).mean(Kind::Float);
                let value_loss = (&out.value - &target).square().mean(Kind::Float);
                let loss = &actor + cfg.value_coef * &value_loss
                    - cfg.entropy_coef * entropy.mean(Kind::Float);
                opt.zero_grad();
                loss.backward();
                if cfg.grad_clip_norm > 0.0 {
                    opt.clip_grad_norm(cfg.grad_clip_norm);
                }
                opt.step();
                update += 1;
                let mean_r = reward.iter().map(|r| *r as f64).sum::<f64>() / b as f64;
                reward_sum += mean_r * b as f64;
                reward_n += b;
                progress(&Stage2Progress {
                    epoch,
                    update,
                    total_updates: total,
                    mean_reward: mean_r,
                    actor_loss: actor.double_value(&[]),
                    value_loss: value_loss.double_value(&[]),
                    successes,
                    premature,
                });
                for (i, t) in terminal.iter().enumerate() {
                    if *t > 0.0 {
                        envs[i] = env_from(starts, start_rng.gen_range(0..starts.len()));
                    }
                }
            }
        }
        epoch_mean_reward.push(reward_sum / reward_n.max(1) as f64);
        epoch_mean_progress.push(progress_sum / progress_n.max(1) as f64);
    }
    let seconds = started.elapsed().as_secs_f64();
    model.history.push(format!(
        "stage2: {} epochs, {update} updates, successes {successes}, premature {premature}, completed {completed}",
        cfg.epochs
    ));
    Ok(Stage2Report {
        epochs: cfg.epochs,
        updates: update,
        epoch_mean_reward,
        epoch_mean_progress,
        successes,
        premature,
        completed,
        seconds,
        updates_per_s: update as f64 / seconds.max(1e-9),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::config::PolicyConfig;
    use crate::policy::testutil::{synthetic_trajectories, ToyWorld};
    use tch::Device;

    fn tiny_model(world: &ToyWorld) -> PolicyModel {
        let cfg = PolicyConfig::tiny();
        PolicyModel::new(cfg, world.cal.clone(), world.bank(4, 7), Device::Cpu).unwrap()
    }

    #[test]
    fn stage1_loss_decreases_on_learnable_labels() {
        let world = ToyWorld::new(8, 21);
        let trajs = synthetic_trajectories(&world, 8, 22);
        let mut model = tiny_model(&world);
        model.config.stage1.epochs = 12;
        let data = PolicyDataset::new(&trajs, &model.calibration, 4, 4, 1).unwrap();
        let mut seen = 0;
        let report = train_stage1(&mut model, &data, &mut |p| {
            assert!(p.loss.is_finite());
            seen += 1;
        })
        .unwrap();
        assert_eq!(seen, report.steps);
        let first = report.epoch_loss[0];
        let last = *report.epoch_loss.last().unwrap();
        assert!(
            last < 0.7 * first,
            "loss {first} -> {last}: {:?}",
            report.epoch_loss
        );
        let m = crate::policy::eval::evaluate(&model, &data, 64, false).unwrap();
        eprintln!(
            "stage1 tiny: {} windows, {:.1} steps/s, losses {:?}, {m:?}",
            data.len(),
            report.steps_per_s,
            report.epoch_loss
        );
    }

    /// Stage 2 from an untrained network raises the mean reward (fewer premature stops, more
    /// progress). Tiny RL is seed-sensitive: of six initial weights (seeds 0-5), four raise the
    /// reward by more than 0.1 in eight epochs and two do not (measured), so the claim is that
    /// most do. The weights come from the seed alone ([`crate::seeded`]), so the count is the
    /// same whatever other tests run beside this one.
    #[test]
    fn stage2_mean_reward_rises_on_toy_world() {
        let world = ToyWorld::new(8, 31);
        let trajs = synthetic_trajectories(&world, 2, 32);
        let mut rose = Vec::new();
        for seed in 0..6 {
            let mut cfg = PolicyConfig::tiny();
            cfg.stage1.seed = seed;
            cfg.stage2.epochs = 8;
            cfg.stage2.lr = 1e-3;
            let mut model =
                PolicyModel::new(cfg, world.cal.clone(), world.bank(4, 7), Device::Cpu).unwrap();
            let data = PolicyDataset::new(&trajs, &model.calibration, 4, 4, 1).unwrap();
            let report = train_stage2(&mut model, &world, &data, &mut |p| {
                assert!(p.mean_reward.is_finite() && p.value_loss.is_finite());
            })
            .unwrap();
            let r = &report.epoch_mean_reward;
            eprintln!(
                "stage2 tiny, seed {seed}: {:.1} updates/s, rewards {r:?}, progress {:?}, successes {}, premature {}",
                report.updates_per_s, report.epoch_mean_progress, report.successes, report.premature
            );
            rose.push(r.last().unwrap() > &(r[0] + 0.1));
        }
        let n = rose.iter().filter(|r| **r).count();
        assert!(n >= 3, "{n} of 6 raised the mean reward: {rose:?}");
    }

    /// One fixed start, one goal: the best action does not depend on the latent, so a correct
    /// actor-critic must turn the initial random walk into progress toward the goal. Tiny RL is
    /// seed-sensitive (of these six worlds, four learn the best move and two settle short of it,
    /// measured), so the claim is that most learn to move toward the goal. The initial weights
    /// come from the seed alone ([`crate::seeded`]): the count does not depend on what other
    /// tests run beside this one.
    #[test]
    fn stage2_learns_to_move_toward_the_goal() {
        let mut learned = Vec::new();
        for world_seed in [61, 62, 63, 64, 65, 66] {
            let mut world = ToyWorld::new(8, world_seed);
            world.goals = vec![[0.0; AXES]];
            let trajs = vec![world.walk_from([1.2, 0.0, 0.0, 0.0, 0.0, 0.0])];
            let mut cfg = PolicyConfig::tiny();
            cfg.stage2.epochs = 60;
            cfg.stage2.lr = 1e-3;
            cfg.stage2.rollout_steps = 4;

            let bank = world.bank(4, 7);
            let mut model = PolicyModel::new(cfg, world.cal.clone(), bank, Device::Cpu).unwrap();
            let data = PolicyDataset::new(&trajs, &model.calibration, 4, 4, 1).unwrap();
            let report = train_stage2(&mut model, &world, &data, &mut |_| {}).unwrap();
            let p = &report.epoch_mean_progress;
            let n = p.len();
            let early: f64 = p[..5].iter().sum::<f64>() / 5.0;
            let late: f64 = p[n - 5..].iter().sum::<f64>() / 5.0;
            eprintln!(
                "stage2 fixed start, world {world_seed}: progress early {early:.5} late {late:.5} (best 0.0156), {} updates, {} successes",
                report.updates, report.successes
            );
            // The best move (large -x) gains 0.25 / 16 = 0.0156 per step.
            learned.push(late > 0.008 && late > early + 0.008);
        }
        let n = learned.iter().filter(|l| **l).count();
        assert!(
            n >= 3,
            "{n} of 6 worlds learned to move toward the goal: {learned:?}"
        );
    }

    /// The seed decides the weights: the same seeds give identical weights after stage 1 (with
    /// dropout on) and stage 2 while another thread reseeds and draws from libtorch's global
    /// generator the whole time; other seeds give other weights.
    #[test]
    fn training_with_the_same_seed_gives_the_same_weights_whatever_else_runs() {
        use std::sync::atomic::{AtomicBool, Ordering};
        let world = ToyWorld::new(8, 51);
        let trajs = synthetic_trajectories(&world, 2, 52);
        let train = |seed: u64| {
            let mut cfg = PolicyConfig::tiny();
            cfg.net.dropout = 0.2;
            cfg.stage1.seed = seed;
            cfg.stage1.epochs = 2;
            cfg.stage2.seed = seed;
            cfg.stage2.epochs = 1;
            cfg.stage2.rollout_steps = 4;
            let mut model =
                PolicyModel::new(cfg, world.cal.clone(), world.bank(4, 7), Device::Cpu).unwrap();
            let data = PolicyDataset::new(&trajs, &model.calibration, 4, 4, 1).unwrap();
            train_stage1(&mut model, &data, &mut |_| {}).unwrap();
            train_stage2(&mut model, &world, &data, &mut |_| {}).unwrap();
            model
        };
        let stop = AtomicBool::new(false);
        let (a, b, c) = std::thread::scope(|s| {
            s.spawn(|| {
                let mut i = 0;
                while !stop.load(Ordering::Relaxed) {
                    tch::manual_seed(i);
                    let _ = Tensor::randn([32, 32], (Kind::Float, Device::Cpu)).dropout(0.5, true);
                    i += 1;
                }
            });
            let runs = (train(3), train(3), train(4));
            stop.store(true, Ordering::Relaxed);
            runs
        });
        let (b, c) = (b.vs.variables(), c.vs.variables());
        let mut differ = 0;
        for (name, t) in a.vs.variables() {
            assert!(t.equal(&b[&name]), "{name}");
            differ += usize::from(!t.equal(&c[&name]));
        }
        assert!(differ > 10, "{differ} variables differ with another seed");
    }

    #[test]
    fn stage2_refuses_uncalibrated_thresholds() {
        let world = ToyWorld::new(8, 41);
        let trajs = synthetic_trajectories(&world, 1, 42);
        let mut model = tiny_model(&world);
        model.bank.set_tau(vec![f64::INFINITY; 2]).unwrap();
        let data = PolicyDataset::new(&trajs, &model.calibration, 4, 4, 1).unwrap();
        let e = train_stage2(&mut model, &world, &data, &mut |_| {}).unwrap_err();
        assert!(e.to_string().contains("calibrate"), "{e}");
    }
}
