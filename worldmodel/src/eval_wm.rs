//! World-model evaluation as the paper's section IV-B: per trajectory group and time offset,
//! frame quality of predicted futures against the true frames, forward-inverse recovery, and the
//! zero-action control.
//!
//! - **Prediction**: from `c` true context frames ending at `t` and the true action a(t -> t+h),
//!   sample the frame at `t + h`; SSIM and PSNR against the true frame. The same with a zero
//!   action is the control: a model that ignores actions scores the same on both.
//! - **Forward-inverse recovery**: roll forward with a(t -> t+h), then from the sliding context
//!   (the predicted latent appended) roll back with the inverse motion over the same offset;
//!   compare with the frame at `t`. The control rolls with zero actions both ways. The table's
//!   "recovery minus zero-action" is the paper's measure of action awareness.
//!
//! - **Corrected recovery**: the paper's return leg keeps `c - 1` true context frames, so a model
//!   that copies its context (and the zero-action control does) recovers the start without
//!   moving. Here the forward leg predicts the last `c` frames up to `t + h` (each from the true
//!   context with the true motion to it), and the return leg starts from those predicted frames
//!   only, with the true motion back to the pose at `t`. Its control does the same with zero
//!   actions. Offsets shorter than the context span have no corrected row.
//! - **Action ranking** ([`crate::ranking`]): the true action a(t -> t+h) among K candidates
//!   (the others drawn from the other windows of the group at that offset), top-1 and top-3
//!   against chance.
//!
//! LPIPS (AlexNet, [`crate::lpips`]) is reported when its network weights are given
//! ([`WmEvalConfig::lpips_weights`]); without them only SSIM and PSNR.
//! Every sample draws its noise from a seed derived from the evaluation seed and the window,
//! so a report is reproducible.

use std::collections::HashMap;

use controllers::primitives::RelativeMotion;
use controllers::seed::{finalise64, GOLDEN};
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::data::{Dataset, Group, Split, WindowSampler};
use crate::diffusion::Sampler;
use crate::lpips::Lpips;
use crate::metrics::{psnr, ssim, to_unit};
use crate::ranking::{rank_actions, RankingConfig, RankingScore};
use crate::world_model::{WorldModel, WorldModelError};

/// What to evaluate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WmEvalConfig {
    pub horizons_s: Vec<f64>,
    /// Windows per group and horizon (evenly spread over the available ones).
    pub windows: usize,
    pub sampler: Sampler,
    pub seed: u64,
    pub split: Split,
    /// LPIPS network weights (see [`crate::lpips`]); `None` leaves LPIPS out.
    #[serde(default)]
    pub lpips_weights: Option<std::path::PathBuf>,
    /// Action ranking; `None` leaves it out.
    #[serde(default)]
    pub ranking: Option<RankingConfig>,
}

impl Default for WmEvalConfig {
    fn default() -> Self {
        WmEvalConfig {
            horizons_s: vec![0.5, 1.0, 5.0, 10.0, 20.0, 30.0],
            windows: 16,
            sampler: Sampler::default(),
            seed: 0,
            split: Split::Test,
            lpips_weights: None,
            ranking: Some(RankingConfig::default()),
        }
    }
}

/// Mean SSIM and PSNR (dB) of one measurement.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Quality {
    pub ssim: f64,
    pub psnr_db: f64,
    /// Mean LPIPS (lower is closer), when its weights were given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lpips: Option<f64>,
}

/// One group at one time offset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HorizonRow {
    pub group: Group,
    pub horizon_s: f64,
    pub windows: usize,
    pub prediction: Quality,
    pub prediction_zero_action: Quality,
    pub recovery: Quality,
    pub recovery_zero_action: Quality,
    /// Trajectories the windows come from.
    #[serde(default)]
    pub trajectories: usize,
    /// Recovery whose return leg sees predicted frames only (`None` below the context span).
    #[serde(default)]
    pub corrected_recovery: Option<Quality>,
    #[serde(default)]
    pub corrected_recovery_zero_action: Option<Quality>,
    /// The true action among K candidates (`None` when ranking is off or too few windows).
    #[serde(default)]
    pub ranking: Option<RankingScore>,
}

impl HorizonRow {
    /// Prediction with the true action minus with zero action (SSIM).
    pub fn prediction_gain_ssim(&self) -> f64 {
        self.prediction.ssim - self.prediction_zero_action.ssim
    }
    /// The paper's recovery minus zero-action (SSIM).
    pub fn recovery_gain_ssim(&self) -> f64 {
        self.recovery.ssim - self.recovery_zero_action.ssim
    }
    /// Corrected recovery minus its zero-action control (SSIM).
    pub fn corrected_recovery_gain_ssim(&self) -> Option<f64> {
        Some(self.corrected_recovery?.ssim - self.corrected_recovery_zero_action?.ssim)
    }
}

/// One of the issue's targets on the directed groups (carotid, thyroid), met or not.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Target {
    pub group: Group,
    pub what: String,
    pub value: f64,
    pub required: f64,
    pub met: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WmEvalReport {
    pub config: WmEvalConfig,
    pub rows: Vec<HorizonRow>,
    /// [`WmEvalReport::targets`] of these rows (for programs reading the JSON).
    #[serde(default)]
    pub targets: Vec<Target>,
}

impl WmEvalReport {
    /// A table a person can read.
    pub fn table(&self) -> String {
        let mut s = String::new();
        s.push_str("Group   | Horizon | Windows | Pred SSIM | Zero-a SSIM | Gain   | Pred PSNR | Zero-a PSNR | Recov SSIM | Zero-a recov | Recov - zero\n");
        s.push_str("--------+---------+---------+-----------+-------------+--------+-----------+-------------+------------+--------------+-------------\n");
        for r in &self.rows {
            s.push_str(&format!(
                "{:<7} | {:>5.1} s | {:>7} | {:>9.3} | {:>11.3} | {:>+6.3} | {:>9.2} | {:>11.2} | {:>10.3} | {:>12.3} | {:>+12.3}\n",
                r.group.name(),
                r.horizon_s,
                r.windows,
                r.prediction.ssim,
                r.prediction_zero_action.ssim,
                r.prediction_gain_ssim(),
                r.prediction.psnr_db,
                r.prediction_zero_action.psnr_db,
                r.recovery.ssim,
                r.recovery_zero_action.ssim,
                r.recovery_gain_ssim(),
            ));
        }
        s.push_str(
            "\nAction awareness (corrected recovery: the return leg sees predicted frames only)\n",
        );
        s.push_str("Group   | Horizon | Traj | Gain   | Recov - zero | Corr recov | Zero-a corr | Corr - zero | Top-1 (chance) | Top-3 (chance) | Mean rank\n");
        s.push_str("--------+---------+------+--------+--------------+------------+-------------+-------------+----------------+----------------+----------\n");
        let opt = |v: Option<f64>, signed: bool| match (v, signed) {
            (Some(v), true) => format!("{v:+.3}"),
            (Some(v), false) => format!("{v:.3}"),
            (None, _) => "-".to_string(),
        };
        for r in &self.rows {
            let rk = r.ranking.as_ref();
            s.push_str(&format!(
                "{:<7} | {:>5.1} s | {:>4} | {:>+6.3} | {:>+12.3} | {:>10} | {:>11} | {:>11} | {:>14} | {:>14} | {:>9}\n",
                r.group.name(),
                r.horizon_s,
                r.trajectories,
                r.prediction_gain_ssim(),
                r.recovery_gain_ssim(),
                opt(r.corrected_recovery.map(|q| q.ssim), false),
                opt(r.corrected_recovery_zero_action.map(|q| q.ssim), false),
                opt(r.corrected_recovery_gain_ssim(), true),
                rk.map_or("-".into(), |k| format!("{:.3} ({:.3})", k.top1, k.chance_top1())),
                rk.map_or("-".into(), |k| format!("{:.3} ({:.3})", k.top3, k.chance_top3())),
                rk.map_or("-".into(), |k| format!("{:.2}", k.mean_rank)),
            ));
        }
        let targets = self.targets();
        if !targets.is_empty() {
            s.push_str("\nTargets on the directed groups\n");
            for t in &targets {
                s.push_str(&format!(
                    "  {} {:<7} {:<44} {:>+7.3} (needs {:>+6.3})\n",
                    if t.met { "met    " } else { "NOT MET" },
                    t.group.name(),
                    t.what,
                    t.value,
                    t.required
                ));
            }
        }
        if self.rows.iter().any(|r| r.prediction.lpips.is_some()) {
            s.push_str("\nLPIPS (lower is closer)\n");
            s.push_str("Group   | Horizon | Pred   | Zero-a | Recov  | Zero-a recov\n");
            s.push_str("--------+---------+--------+--------+--------+-------------\n");
            let f = |q: &Quality| q.lpips.map_or("-".to_string(), |v| format!("{v:.4}"));
            for r in &self.rows {
                s.push_str(&format!(
                    "{:<7} | {:>5.1} s | {:>6} | {:>6} | {:>6} | {:>12}\n",
                    r.group.name(),
                    r.horizon_s,
                    f(&r.prediction),
                    f(&r.prediction_zero_action),
                    f(&r.recovery),
                    f(&r.recovery_zero_action),
                ));
            }
        }
        s
    }

    fn row(&self, group: Group, horizon_s: f64) -> Option<&HorizonRow> {
        self.rows
            .iter()
            .find(|r| r.group == group && (r.horizon_s - horizon_s).abs() < 1e-9)
    }

    /// The issue's targets on the directed groups, for the rows this report has: the true action
    /// beats zero action by >= 0.03 SSIM at 1 s and >= 0.05 at 5 s; corrected recovery beats its
    /// zero control at 0.5 s and 1 s; action top-1 >= 3x chance (at 1 s).
    pub fn targets(&self) -> Vec<Target> {
        let mut out = Vec::new();
        for group in [Group::Carotid, Group::Thyroid] {
            let mut push = |what: String, value: Option<f64>, required: f64| {
                if let Some(value) = value {
                    out.push(Target {
                        group,
                        what,
                        value,
                        required,
                        met: value >= required,
                    });
                }
            };
            for (h, need) in [(1.0, 0.03), (5.0, 0.05)] {
                let v = self.row(group, h).map(HorizonRow::prediction_gain_ssim);
                push(
                    format!("prediction gain over zero action at {h} s"),
                    v,
                    need,
                );
            }
            for h in [0.5, 1.0] {
                let v = self
                    .row(group, h)
                    .and_then(HorizonRow::corrected_recovery_gain_ssim);
                // "Beats" means strictly: the smallest positive margin the table shows.
                push(format!("corrected recovery minus zero at {h} s"), v, 0.0005);
            }
            let v = self
                .row(group, 1.0)
                .and_then(|r| r.ranking.map(|k| k.top1_over_chance()));
            push("action top-1 over chance at 1 s (x)".into(), v, 3.0);
        }
        out
    }
}

fn mix(seed: u64, a: u64, b: u64) -> u64 {
    finalise64(seed ^ a.wrapping_mul(GOLDEN) ^ b.wrapping_mul(0xd1b5_4a32_d192_ed03))
}

fn inverse(a: &[f64; 6]) -> [f64; 6] {
    let inv = RelativeMotion(*a).to_isometry().inverse();
    RelativeMotion::between(&nalgebra::Isometry3::identity(), &inv).0
}

struct Accum<'a> {
    ssim: f64,
    psnr: f64,
    lpips: f64,
    n: usize,
    net: Option<&'a Lpips>,
}

impl<'a> Accum<'a> {
    fn new(net: Option<&'a Lpips>) -> Self {
        Accum {
            ssim: 0.0,
            psnr: 0.0,
            lpips: 0.0,
            n: 0,
            net,
        }
    }
    fn add(&mut self, a: &[u8], b: &[u8], px: usize) -> Result<(), WorldModelError> {
        if let Some(net) = self.net {
            self.lpips += net
                .distance(a, b, px)
                .map_err(|e| WorldModelError::Input(e.to_string()))?;
        }
        let (a, b) = (to_unit(a), to_unit(b));
        self.ssim += ssim(&a, &b, px, px).map_err(|e| WorldModelError::Input(e.to_string()))?;
        // Identical frames give an infinite PSNR; cap at 100 dB so means stay finite.
        self.psnr += psnr(&a, &b, px, px)
            .map_err(|e| WorldModelError::Input(e.to_string()))?
            .min(100.0);
        self.n += 1;
        Ok(())
    }
    fn quality(&self) -> Quality {
        let n = self.n.max(1) as f64;
        Quality {
            ssim: self.ssim / n,
            psnr_db: self.psnr / n,
            lpips: self.net.map(|_| self.lpips / n),
        }
    }
}

/// Evaluates `model` on `dataset` (see the module docs).
pub fn evaluate_wm(
    model: &WorldModel,
    dataset: &Dataset,
    config: &WmEvalConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<WmEvalReport, WorldModelError> {
    let px = model.image_px();
    if dataset.image_px() != px {
        return Err(WorldModelError::Input(format!(
            "{}: frames are {} px, the model's {px} px",
            dataset.root.display(),
            dataset.image_px()
        )));
    }
    let lpips = match &config.lpips_weights {
        Some(path) => Some(
            Lpips::load(path, tch::Device::Cpu)
                .map_err(|e| WorldModelError::Input(e.to_string()))?,
        ),
        None => None,
    };
    let c = model.context_frames();
    let mut latents: HashMap<usize, Tensor> = HashMap::new();
    let mut rows = Vec::new();
    let total = Group::ALL.len() * config.horizons_s.len();
    let mut done = 0;
    for group in Group::ALL {
        let sampler = match WindowSampler::new(dataset, config.split, &[group]) {
            Ok(s) => s,
            Err(_) => continue,
        };
        for &h in &config.horizons_s {
            done += 1;
            let all = sampler.wm_windows_at(c, h, 1);
            if all.is_empty() {
                progress(done, total);
                continue;
            }
            let n = config.windows.max(1).min(all.len());
            let picked: Vec<_> = (0..n).map(|i| &all[i * all.len() / n]).collect();
            for w in &picked {
                if let std::collections::hash_map::Entry::Vacant(e) = latents.entry(w.trajectory) {
                    let t = &dataset.trajectories[w.trajectory];
                    e.insert(model.encode_frames(&t.frames, t.len())?);
                }
            }
            let ctx: Vec<Tensor> = picked
                .iter()
                .map(|w| {
                    let idx: Vec<i64> = w.context.iter().map(|&i| i as i64).collect();
                    latents[&w.trajectory].index_select(0, &Tensor::from_slice(&idx))
                })
                .collect();
            let ctx = Tensor::stack(&ctx, 0);
            let actions: Vec<[f64; 6]> = picked.iter().map(|w| w.action).collect();
            let back: Vec<[f64; 6]> = actions.iter().map(inverse).collect();
            let zeros = vec![[0.0; 6]; n];
            let dts: Vec<f64> = picked.iter().map(|w| w.dt_s).collect();
            let seeds: Vec<u64> = picked
                .iter()
                .map(|w| mix(config.seed, w.trajectory as u64, w.target as u64))
                .collect();
            let seeds_back: Vec<u64> = seeds.iter().map(|&s| mix(s, 1, 1)).collect();
            let roll = |context: &Tensor, acts: &[[f64; 6]], seeds: &[u64]| {
                model.predict_latent_seeded(context, acts, &dts, config.sampler, seeds)
            };
            let slide = |context: &Tensor, z: &Tensor| {
                Tensor::cat(&[context.narrow(1, 1, c as i64 - 1), z.unsqueeze(1)], 1)
            };
            let fwd = roll(&ctx, &actions, &seeds)?;
            let fwd_zero = roll(&ctx, &zeros, &seeds)?;
            let rec = roll(&slide(&ctx, &fwd), &back, &seeds_back)?;
            let rec_zero = roll(&slide(&ctx, &fwd_zero), &zeros, &seeds_back)?;
            let corrected = corrected_recovery(model, dataset, &picked, &ctx, &seeds, config)?;
            let pool: Vec<[f64; 6]> = all.iter().map(|w| w.action).collect();
            // Every picked window's truth is in the pool, so K distinct motions in it leave each
            // window K - 1 distractors; fewer, and this offset gets no ranking.
            let mut distinct = pool.clone();
            distinct.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
            distinct.dedup();
            let ranking = match &config.ranking {
                Some(rc) if distinct.len() >= rc.candidates => {
                    let targets: Vec<Tensor> = picked
                        .iter()
                        .map(|w| latents[&w.trajectory].get(w.target as i64))
                        .collect();
                    let rc = RankingConfig {
                        seed: mix(config.seed ^ rc.seed, group as u64, h.to_bits()),
                        ..rc.clone()
                    };
                    Some(rank_actions(
                        model,
                        &ctx,
                        &Tensor::stack(&targets, 0),
                        &actions,
                        &dts,
                        &pool,
                        &rc,
                    )?)
                }
                _ => None,
            };
            let (fwd, fwd_zero, rec, rec_zero) = (
                model.decode_frames(&fwd),
                model.decode_frames(&fwd_zero),
                model.decode_frames(&rec),
                model.decode_frames(&rec_zero),
            );
            let (mut p, mut pz, mut r, mut rz) = (
                Accum::new(lpips.as_ref()),
                Accum::new(lpips.as_ref()),
                Accum::new(lpips.as_ref()),
                Accum::new(lpips.as_ref()),
            );
            let (mut cr, mut crz) = (Accum::new(lpips.as_ref()), Accum::new(lpips.as_ref()));
            for (i, w) in picked.iter().enumerate() {
                let t = &dataset.trajectories[w.trajectory];
                let target = t.frame(w.target);
                let start = t.frame(*w.context.last().unwrap_or(&0));
                p.add(&fwd[i], target, px)?;
                pz.add(&fwd_zero[i], target, px)?;
                r.add(&rec[i], start, px)?;
                rz.add(&rec_zero[i], start, px)?;
                if let Some((c_true, c_zero)) = &corrected {
                    cr.add(&c_true[i], start, px)?;
                    crz.add(&c_zero[i], start, px)?;
                }
            }
            let mut trajectories: Vec<usize> = picked.iter().map(|w| w.trajectory).collect();
            trajectories.sort_unstable();
            trajectories.dedup();
            rows.push(HorizonRow {
                group,
                horizon_s: h,
                windows: n,
                prediction: p.quality(),
                prediction_zero_action: pz.quality(),
                recovery: r.quality(),
                recovery_zero_action: rz.quality(),
                trajectories: trajectories.len(),
                corrected_recovery: corrected.as_ref().map(|_| cr.quality()),
                corrected_recovery_zero_action: corrected.as_ref().map(|_| crz.quality()),
                ranking,
            });
            progress(done, total);
        }
    }
    let mut report = WmEvalReport {
        config: config.clone(),
        rows,
        targets: Vec::new(),
    };
    report.targets = report.targets();
    Ok(report)
}

/// Decoded frames of the return leg: with the true actions, with zero actions.
type ReturnedFrames = (Vec<Vec<u8>>, Vec<Vec<u8>>);

/// The corrected recovery's returned frames (true actions, zero actions), decoded, or `None`
/// when the offset is shorter than the context span. Forward: from the true context, the c
/// frames ending at the target (spaced as the context), each with the true motion to it.
/// Return: from those c predicted latents only, the true motion back to the pose at `t`.
fn corrected_recovery(
    model: &WorldModel,
    dataset: &Dataset,
    picked: &[&crate::data::WmWindow],
    ctx: &Tensor,
    seeds: &[u64],
    config: &WmEvalConfig,
) -> Result<Option<ReturnedFrames>, WorldModelError> {
    let c = model.context_frames();
    let n = picked.len();
    // Context frames are consecutive; the forward leg's frames keep that spacing.
    let fits = picked
        .iter()
        .all(|w| w.target > (c - 1) + w.context.last().copied().unwrap_or(0));
    if !fits || n == 0 {
        return Ok(None);
    }
    let zeros = vec![[0.0; 6]; n];
    let mut fwd_true = Vec::with_capacity(c);
    let mut fwd_zero = Vec::with_capacity(c);
    for k in 0..c {
        let back_frames = c - 1 - k;
        let mut acts = Vec::with_capacity(n);
        let mut dts = Vec::with_capacity(n);
        for w in picked {
            let t = &dataset.trajectories[w.trajectory];
            let last = *w.context.last().unwrap_or(&0);
            let to = w.target - back_frames;
            acts.push(t.relative_motion(last, to));
            dts.push(t.times_s[to] - t.times_s[last]);
        }
        let s: Vec<u64> = seeds.iter().map(|&s| mix(s, 2, k as u64)).collect();
        fwd_true.push(model.predict_latent_seeded(ctx, &acts, &dts, config.sampler, &s)?);
        fwd_zero.push(model.predict_latent_seeded(ctx, &zeros, &dts, config.sampler, &s)?);
    }
    let back: Vec<[f64; 6]> = picked
        .iter()
        .map(|w| {
            let t = &dataset.trajectories[w.trajectory];
            t.relative_motion(w.target, *w.context.last().unwrap_or(&0))
        })
        .collect();
    let dts: Vec<f64> = picked.iter().map(|w| w.dt_s).collect();
    let s: Vec<u64> = seeds.iter().map(|&s| mix(s, 3, 3)).collect();
    let ret = model.predict_latent_seeded(
        &Tensor::stack(&fwd_true, 1),
        &back,
        &dts,
        config.sampler,
        &s,
    )?;
    let ret_zero = model.predict_latent_seeded(
        &Tensor::stack(&fwd_zero, 1),
        &zeros,
        &dts,
        config.sampler,
        &s,
    )?;
    Ok(Some((
        model.decode_frames(&ret),
        model.decode_frames(&ret_zero),
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(
        group: Group,
        horizon_s: f64,
        pred: f64,
        zero: f64,
        corr: Option<(f64, f64)>,
    ) -> HorizonRow {
        let q = |ssim: f64| Quality {
            ssim,
            psnr_db: 20.0,
            lpips: None,
        };
        HorizonRow {
            group,
            horizon_s,
            windows: 8,
            prediction: q(pred),
            prediction_zero_action: q(zero),
            recovery: q(0.5),
            recovery_zero_action: q(0.5),
            trajectories: 2,
            corrected_recovery: corr.map(|c| q(c.0)),
            corrected_recovery_zero_action: corr.map(|c| q(c.1)),
            ranking: Some(RankingScore {
                windows: 8,
                candidates: 8,
                top1: 0.5,
                top3: 0.9,
                mean_rank: 1.8,
            }),
        }
    }

    /// The targets read the right rows and compare the right way: a gain of 0.04 at 1 s meets
    /// the 0.03 target, 0.04 at 5 s misses the 0.05 one; a corrected recovery equal to its
    /// control does not beat it; top-1 0.5 among 8 is 4x chance; the random group has none.
    #[test]
    fn targets_are_met_or_not_as_the_issue_says() {
        let report = WmEvalReport {
            config: WmEvalConfig::default(),
            rows: vec![
                row(Group::Carotid, 0.5, 0.5, 0.5, Some((0.52, 0.50))),
                row(Group::Carotid, 1.0, 0.54, 0.50, Some((0.50, 0.50))),
                row(Group::Carotid, 5.0, 0.44, 0.40, None),
                row(Group::Random, 1.0, 0.1, 0.5, None),
            ],
            targets: Vec::new(),
        };
        let t = report.targets();
        let met = |what: &str| t.iter().find(|x| x.what.starts_with(what)).map(|x| x.met);
        assert_eq!(t.len(), 5, "{t:?}");
        assert!(t.iter().all(|x| x.group == Group::Carotid));
        assert_eq!(met("prediction gain over zero action at 1 s"), Some(true));
        assert_eq!(met("prediction gain over zero action at 5 s"), Some(false));
        assert_eq!(met("corrected recovery minus zero at 0.5 s"), Some(true));
        assert_eq!(met("corrected recovery minus zero at 1 s"), Some(false));
        assert_eq!(met("action top-1 over chance"), Some(true));
        assert!(report.table().contains("NOT MET carotid"));
    }

    #[test]
    fn inverse_motion_undoes_the_motion() {
        let a = [0.01, -0.002, 0.003, 0.1, -0.05, 0.2];
        let there = RelativeMotion(a).to_isometry();
        let back = RelativeMotion(inverse(&a)).to_isometry();
        let id = there * back;
        assert!(id.translation.vector.norm() < 1e-12);
        assert!(id.rotation.angle() < 1e-12);
    }
}
