//! Supervised training of the visual policy on labelled decisions, and the offline metrics that
//! can fail (each next to the baseline it must beat).
//!
//! Loss per row: cross-entropy of the joint `(axis, bin)` distribution against the soft target
//! ([`super::data::soft_target`]), a stop binary cross-entropy weighted by N_neg / N_pos over the
//! rows outside the ignored band, and a small regression of the goal's error terms.

use std::time::Instant;

use controllers::seed::stream_seed;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{nn, nn::OptimizerConfig, Kind, Reduction, Tensor};

use super::data::{soft_target, Flattened, StopLabel, VisualDataset};
use super::model::VisualModel;
use super::net::{joint_log_probs, AUX_DIM};
use super::VisualError;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub epochs: usize,
    pub batch_size: usize,
    pub lr: f64,
    pub weight_decay: f64,
    /// Weight of the stop loss and the auxiliary regression.
    pub stop_weight: f64,
    pub aux_weight: f64,
    /// Soft-label mass shared among near-equal candidates, and what counts as near-equal.
    pub soft_spread: f32,
    pub tie_margin: f32,
    /// Cap on the stop loss's positive weight (N_neg / N_pos).
    pub max_pos_weight: f64,
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            epochs: 6,
            batch_size: 64,
            lr: 1e-3,
            weight_decay: 1e-4,
            stop_weight: 1.0,
            aux_weight: 0.1,
            soft_spread: 0.2,
            tie_margin: 0.02,
            max_pos_weight: 30.0,
            seed: 2026,
        }
    }
}

impl TrainConfig {
    pub fn validate(&self) -> Result<(), VisualError> {
        let bad = |m: String| Err(VisualError::Config(m));
        if self.epochs == 0 || self.epochs > 10_000 {
            return bad(format!("epochs = {}: expected 1..=10000", self.epochs));
        }
        if self.batch_size == 0 || self.batch_size > 65_536 {
            return bad(format!(
                "batch_size = {}: expected 1..=65536",
                self.batch_size
            ));
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(format!("lr = {}: expected > 0", self.lr));
        }
        if !(0.0..1.0).contains(&self.soft_spread) {
            return bad(format!(
                "soft_spread = {}: expected [0, 1)",
                self.soft_spread
            ));
        }
        Ok(())
    }
}

/// After each optimiser step.
pub struct TrainProgress {
    pub epoch: usize,
    pub step: usize,
    pub total_steps: usize,
    pub loss: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainReport {
    pub rows: usize,
    pub steps: usize,
    pub epoch_loss: Vec<f64>,
    pub pos_weight: f64,
    pub wall_s: f64,
}

/// Per-row training targets.
struct Targets {
    soft: Vec<f32>,
    stop: Vec<f32>,
    stop_mask: Vec<f32>,
    aux: Vec<f32>,
}

fn targets(f: &Flattened<'_>, cfg: &TrainConfig) -> Targets {
    let n = f.len();
    let mut t = Targets {
        soft: Vec::with_capacity(n * 30),
        stop: Vec::with_capacity(n),
        stop_mask: Vec::with_capacity(n),
        aux: Vec::with_capacity(n * AUX_DIM),
    };
    for s in &f.steps {
        t.soft
            .extend_from_slice(&soft_target(s, cfg.soft_spread, cfg.tie_margin));
        let (y, m) = match s.stop {
            StopLabel::Stop => (1.0, 1.0),
            StopLabel::Move => (0.0, 1.0),
            StopLabel::Ignore => (0.0, 0.0),
        };
        t.stop.push(y);
        t.stop_mask.push(m);
        t.aux.extend_from_slice(&s.aux);
    }
    t
}

fn gather(v: &[f32], rows: &[usize], width: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(rows.len() * width);
    for &i in rows {
        out.extend_from_slice(&v[i * width..(i + 1) * width]);
    }
    out
}

/// Trains `model` on `data` with `cfg`; `progress` after every step.
pub fn train(
    model: &mut VisualModel,
    data: &[&VisualDataset],
    cfg: &TrainConfig,
    progress: &mut dyn FnMut(&TrainProgress),
) -> Result<TrainReport, VisualError> {
    cfg.validate()?;
    for d in data {
        if d.goal_count != model.goal_count {
            return Err(VisualError::Data(format!(
                "a dataset has {} goals ({}), the model {} ({})",
                d.goal_count, d.task, model.goal_count, model.task
            )));
        }
    }
    let flat = Flattened::new(data, &model.config.features);
    if flat.is_empty() {
        return Err(VisualError::Data("no rows to train on".into()));
    }
    let t = targets(&flat, cfg);
    let pos = t
        .stop
        .iter()
        .zip(&t.stop_mask)
        .filter(|(y, m)| **y > 0.5 && **m > 0.5)
        .count();
    let neg = t.stop_mask.iter().filter(|m| **m > 0.5).count() - pos;
    let pos_weight = if pos == 0 {
        1.0
    } else {
        (neg as f64 / pos as f64).clamp(1.0, cfg.max_pos_weight)
    };
    let device = model.device();
    let mut opt = nn::AdamW {
        wd: cfg.weight_decay,
        ..Default::default()
    }
    .build(&model.vs, cfg.lr)?;
    let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, "visual_order"));
    model
        .net
        .seed_dropout(stream_seed(cfg.seed, "visual_dropout"));
    let steps_per_epoch = flat.len().div_ceil(cfg.batch_size);
    let total = steps_per_epoch * cfg.epochs;
    let started = Instant::now();
    let mut order: Vec<usize> = (0..flat.len()).collect();
    let mut epoch_loss = Vec::new();
    let pw = Tensor::from_slice(&[pos_weight as f32]).to_device(device);
    let mut step = 0;
    for epoch in 0..cfg.epochs {
        order.shuffle(&mut rng);
        let mut sum = 0.0;
        for rows in order.chunks(cfg.batch_size) {
            // Cosine decay to a tenth of the rate.
            let frac = step as f64 / total.max(1) as f64;
            opt.set_lr(cfg.lr * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * frac).cos())));
            let (image, vector) = flat.inputs(rows, device);
            let b = rows.len() as i64;
            let soft = Tensor::from_slice(&gather(&t.soft, rows, 30))
                .view([b, 30])
                .to_device(device);
            let stop = Tensor::from_slice(&gather(&t.stop, rows, 1)).to_device(device);
            let mask = Tensor::from_slice(&gather(&t.stop_mask, rows, 1)).to_device(device);
            let aux = Tensor::from_slice(&gather(&t.aux, rows, AUX_DIM))
                .view([b, AUX_DIM as i64])
                .to_device(device);
            let out = model.forward(&image, &vector, true);
            let action = -(joint_log_probs(&out) * &soft)
                .sum_dim_intlist(1, false, Kind::Float)
                .mean(Kind::Float);
            let stop_l = out.stop_logits.binary_cross_entropy_with_logits(
                &stop,
                Some(&mask),
                Some(&pw),
                Reduction::Sum,
            ) / mask.sum(Kind::Float).clamp_min(1.0);
            let aux_l = out.aux.mse_loss(&aux, Reduction::Mean);
            let loss = &action + cfg.stop_weight * &stop_l + cfg.aux_weight * &aux_l;
            opt.backward_step(&loss);
            let l = loss.double_value(&[]);
            sum += l;
            step += 1;
            progress(&TrainProgress {
                epoch,
                step,
                total_steps: total,
                loss: l,
            });
        }
        epoch_loss.push(sum / steps_per_epoch as f64);
    }
    model.history.push(format!(
        "trained {} epochs on {} rows ({}), lr {}, batch {}, seed {}",
        cfg.epochs,
        flat.len(),
        data.iter()
            .map(|d| d.source.as_str())
            .collect::<Vec<_>>()
            .join(" + "),
        cfg.lr,
        cfg.batch_size,
        cfg.seed
    ));
    Ok(TrainReport {
        rows: flat.len(),
        steps: step,
        epoch_loss,
        pos_weight,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// Offline metrics on labelled decisions, each next to what a policy without skill would get.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct OfflineMetrics {
    pub rows: usize,
    /// Rows where the labeller moves.
    pub moving_rows: usize,
    pub axis_accuracy: f64,
    /// Mean of the per-axis recalls over the axes the labels use.
    pub balanced_axis_accuracy: f64,
    /// Axis accuracy of always answering the most frequent axis.
    pub majority_axis_rate: f64,
    /// Axis and bin both right.
    pub action_accuracy: f64,
    /// Share of moving rows where the policy's `(axis, bin)` reduces the true distance.
    pub improving_share: f64,
    /// The same share for a uniformly random moving candidate (expected value).
    pub random_improving_share: f64,
    /// Stop at probability >= `stop_threshold`, on rows outside the ignored band.
    pub stop_threshold: f64,
    pub stop_precision: f64,
    pub stop_recall: f64,
    pub stop_positives: usize,
    /// Label counts per axis (moving rows).
    pub axis_counts: [usize; 6],
}

/// Evaluates `model` on `data` (batched, no gradients).
pub fn evaluate(
    model: &VisualModel,
    data: &[&VisualDataset],
    stop_threshold: f64,
) -> Result<OfflineMetrics, VisualError> {
    let flat = Flattened::new(data, &model.config.features);
    let device = model.device();
    let mut m = OfflineMetrics {
        rows: flat.len(),
        stop_threshold,
        ..Default::default()
    };
    let mut per_axis = [(0usize, 0usize); 6];
    let (mut axis_ok, mut action_ok, mut improving, mut random_improving) = (0, 0, 0, 0.0);
    let (mut tp, mut fp, mut fn_) = (0usize, 0usize, 0usize);
    let rows: Vec<usize> = (0..flat.len()).collect();
    for chunk in rows.chunks(256) {
        let (image, vector) = flat.inputs(chunk, device);
        let (joint, stop_p) = tch::no_grad(|| {
            let out = model.forward(&image, &vector, false);
            (joint_log_probs(&out), out.stop_logits.sigmoid())
        });
        // Never z: it belongs to the force controller (as in the policy).
        let joint = Vec::<f32>::try_from(joint.to_device(tch::Device::Cpu).flatten(0, -1))?;
        let stop_p = Vec::<f32>::try_from(stop_p.to_device(tch::Device::Cpu))?;
        for (j, &i) in chunk.iter().enumerate() {
            let s = flat.steps[i];
            let (pa, pb) = best_action(&joint[j * 30..(j + 1) * 30]);
            let p_stop = f64::from(stop_p[j]);
            match s.stop {
                StopLabel::Stop => {
                    m.stop_positives += 1;
                    if p_stop >= stop_threshold {
                        tp += 1;
                    } else {
                        fn_ += 1;
                    }
                }
                StopLabel::Move => {
                    if p_stop >= stop_threshold {
                        fp += 1;
                    }
                }
                StopLabel::Ignore => {}
            }
            if s.bin == 2 {
                continue;
            }
            m.moving_rows += 1;
            let a = usize::from(s.axis);
            m.axis_counts[a] += 1;
            per_axis[a].0 += 1;
            if pa == a {
                axis_ok += 1;
                per_axis[a].1 += 1;
                if pb == usize::from(s.bin) {
                    action_ok += 1;
                }
            }
            let g = s.gains[pa * 5 + pb];
            if g.is_finite() && g > 0.0 {
                improving += 1;
            }
            let scored: Vec<f32> = s.gains.iter().copied().filter(|g| g.is_finite()).collect();
            if !scored.is_empty() {
                random_improving +=
                    scored.iter().filter(|g| **g > 0.0).count() as f64 / scored.len() as f64;
            }
        }
    }
    let share = |k: f64, n: usize| if n == 0 { 0.0 } else { k / n as f64 };
    m.axis_accuracy = share(axis_ok as f64, m.moving_rows);
    m.action_accuracy = share(action_ok as f64, m.moving_rows);
    m.improving_share = share(improving as f64, m.moving_rows);
    m.random_improving_share = share(random_improving, m.moving_rows);
    m.majority_axis_rate = share(
        *m.axis_counts.iter().max().unwrap_or(&0) as f64,
        m.moving_rows,
    );
    let used: Vec<f64> = per_axis
        .iter()
        .filter(|(n, _)| *n > 0)
        .map(|(n, ok)| *ok as f64 / *n as f64)
        .collect();
    m.balanced_axis_accuracy = if used.is_empty() {
        0.0
    } else {
        used.iter().sum::<f64>() / used.len() as f64
    };
    m.stop_precision = share(tp as f64, tp + fp);
    m.stop_recall = share(tp as f64, tp + fn_);
    Ok(m)
}

/// The most likely moving `(axis, bin)` from joint log-probabilities (z and `none` excluded).
pub fn best_action(joint: &[f32]) -> (usize, usize) {
    let mut best = (0, 0, f32::NEG_INFINITY);
    for a in 0..6 {
        if a == 2 {
            continue;
        }
        for b in [0, 1, 3, 4] {
            let v = joint[a * 5 + b];
            if v > best.2 {
                best = (a, b, v);
            }
        }
    }
    (best.0, best.1)
}
