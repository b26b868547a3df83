//! Action ranking: does the world model know which motion took the probe from the context to
//! the target frame?
//!
//! For each window, K candidate actions (the true one and K-1 others) are scored by the model's
//! denoising error on the true target, `E_{t, eps} |eps_theta(x_t, t, context, a, dt) - eps|^2`,
//! the diffusion loss that bounds the target's likelihood under `a` (the "diffusion classifier"
//! reading of a conditional diffusion model). Every candidate of a window sees the same diffusion
//! steps and the same noise draws, so the comparison is paired and its variance is small; the
//! lowest error is the model's choice.
//!
//! This needs no sampling (a forward pass per candidate and draw, no DDIM chain), so it is cheap
//! enough for a CI test, and it reads exactly what the issue asks: a model that ignores its action
//! scores every candidate the same and ranks the true action at chance. Ties are counted as a
//! random tie-break would on average, so a cut action input gives exactly the chance rate, never
//! more.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::diffusion::gaussian;
use crate::embed::action_tensor;
use crate::world_model::{WorldModel, WorldModelError};

/// How candidates are scored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RankingConfig {
    /// Candidates per window, the true action included (chance top-1 is 1 / K).
    pub candidates: usize,
    /// Diffusion steps (with one noise draw each) averaged per candidate.
    pub draws: usize,
    /// The draws use steps in `[min_step_frac, max_step_frac)` of the schedule, stratified. Near
    /// the end of the schedule little of the target is left to tell candidates apart; on the
    /// ranking test's world the first 30 % separated them best (top-1 0.66 against 0.59 for
    /// 10-70 % and 0.43 for 30-90 %, same model and draws), hence the default.
    pub min_step_frac: f64,
    pub max_step_frac: f64,
    /// Seed of the noise draws and of the distractor choice.
    pub seed: u64,
}

impl Default for RankingConfig {
    fn default() -> Self {
        Self {
            candidates: 8,
            draws: 8,
            min_step_frac: 0.0,
            max_step_frac: 0.3,
            seed: 0,
        }
    }
}

impl RankingConfig {
    fn validate(&self) -> Result<(), WorldModelError> {
        if self.candidates < 2 || self.draws < 1 {
            return Err(WorldModelError::Input(format!(
                "action ranking needs >= 2 candidates and >= 1 draw, got {} and {}",
                self.candidates, self.draws
            )));
        }
        if !(0.0 <= self.min_step_frac
            && self.min_step_frac < self.max_step_frac
            && self.max_step_frac <= 1.0)
        {
            return Err(WorldModelError::Input(format!(
                "action ranking step range [{}, {}) must lie in [0, 1] and be non-empty",
                self.min_step_frac, self.max_step_frac
            )));
        }
        Ok(())
    }
}

/// Top-k rates of the true action among K candidates, next to chance.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RankingScore {
    pub windows: usize,
    pub candidates: usize,
    /// Share of windows where the true action scores best (ties shared out).
    pub top1: f64,
    /// Share of windows where it is among the best three.
    pub top3: f64,
    /// Mean rank of the true action (1 = best).
    pub mean_rank: f64,
}

impl RankingScore {
    /// Chance top-1: 1 / K.
    pub fn chance_top1(&self) -> f64 {
        1.0 / self.candidates.max(1) as f64
    }
    /// Chance top-3: min(3, K) / K.
    pub fn chance_top3(&self) -> f64 {
        3.0_f64.min(self.candidates as f64) / self.candidates.max(1) as f64
    }
    /// Top-1 over its chance rate (1.0 = no better than guessing).
    pub fn top1_over_chance(&self) -> f64 {
        self.top1 / self.chance_top1()
    }

    /// Merges the scores of two disjoint sets of windows (same K).
    pub fn merged(&self, other: &RankingScore) -> RankingScore {
        let n = self.windows + other.windows;
        if n == 0 {
            return *self;
        }
        let w = |a: f64, b: f64| (a * self.windows as f64 + b * other.windows as f64) / n as f64;
        RankingScore {
            windows: n,
            candidates: self.candidates.max(other.candidates),
            top1: w(self.top1, other.top1),
            top3: w(self.top3, other.top3),
            mean_rank: w(self.mean_rank, other.mean_rank),
        }
    }
}

/// Where the true candidate lands among `errors` (lower is better), as a random tie-break gives
/// it on average: (P(rank <= 1), P(rank <= 3), expected rank).
pub fn rank_of_true(errors: &[f64], true_index: usize) -> (f64, f64, f64) {
    let e = errors[true_index];
    let less = errors.iter().filter(|&&x| x < e).count() as f64;
    let ties = errors
        .iter()
        .enumerate()
        .filter(|&(i, &x)| i != true_index && x == e)
        .count() as f64;
    // The true action's position is uniform over less+1 ..= less+ties+1.
    let within = |k: f64| ((k - less) / (ties + 1.0)).clamp(0.0, 1.0);
    (within(1.0), within(3.0), less + 1.0 + ties / 2.0)
}

/// Denoising errors `[B][K]` of `candidates[i]` (SI actions) for window `i`'s `context`
/// `[B, c, C, h, w]` and `target` `[B, C, h, w]` latents at offsets `dt_s`.
pub fn candidate_errors(
    model: &WorldModel,
    context: &Tensor,
    target: &Tensor,
    candidates: &[Vec<[f64; 6]>],
    dt_s: &[f64],
    config: &RankingConfig,
) -> Result<Vec<Vec<f64>>, WorldModelError> {
    config.validate()?;
    let b = target.size().first().copied().unwrap_or(0) as usize;
    if candidates.len() != b || dt_s.len() != b || context.size().first() != Some(&(b as i64)) {
        return Err(WorldModelError::Input(format!(
            "action ranking: {b} targets, {} contexts, {} candidate lists, {} offsets",
            context.size().first().copied().unwrap_or(0),
            candidates.len(),
            dt_s.len()
        )));
    }
    let k = config.candidates;
    if let Some(i) = candidates.iter().position(|c| c.len() != k) {
        return Err(WorldModelError::Input(format!(
            "action ranking: window {i} has {} candidates, expected {k}",
            candidates[i].len()
        )));
    }
    if b == 0 {
        return Ok(Vec::new());
    }
    let d = model.device;
    let kk = k as i64;
    let ctx = context.to_device(d).to_kind(Kind::Float);
    let x0 = target.to_device(d).to_kind(Kind::Float);
    let flat: Vec<[f64; 6]> = candidates.iter().flatten().copied().collect();
    let actions = action_tensor(&flat, &model.config.action_scales, d);
    let dts: Vec<f32> = dt_s
        .iter()
        .flat_map(|&t| std::iter::repeat_n(t as f32, k))
        .collect();
    let dts = Tensor::from_slice(&dts).to_device(d);
    let steps = model.diffusion.train_steps() as f64;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut total = Tensor::zeros([b as i64 * kk], (Kind::Float, d));
    tch::no_grad(|| {
        // The context tokens do not depend on the action: embed once, repeat per candidate.
        let tokens = model
            .cdit
            .embed_context(&ctx)
            .repeat_interleave_self_int(kk, 0, None);
        let x0k = x0.repeat_interleave_self_int(kk, 0, None);
        for draw in 0..config.draws {
            let frac = config.min_step_frac
                + (config.max_step_frac - config.min_step_frac) * (draw as f64 + rng.gen::<f64>())
                    / config.draws as f64;
            let t = ((frac * steps) as i64).clamp(0, steps as i64 - 1);
            // One noise draw per window, shared by its K candidates.
            let noise = gaussian(&mut rng, &x0.size(), d).repeat_interleave_self_int(kk, 0, None);
            let tt = Tensor::full([b as i64 * kk], t, (Kind::Int64, d));
            let x_t = model.diffusion.q_sample(&x0k, &tt, &noise);
            let eps = model
                .cdit
                .forward_embedded(&x_t, &tt, &tokens, &actions, &dts);
            let err = (eps - &noise).square().flatten(1, -1).mean_dim(
                [1i64].as_slice(),
                false,
                Kind::Float,
            );
            total += err;
        }
    });
    let total = Vec::<f64>::try_from(total.to_kind(Kind::Double).to_device(tch::Device::Cpu))?;
    Ok(total
        .chunks(k)
        .map(|c| c.iter().map(|x| x / config.draws as f64).collect())
        .collect())
}

/// Scores the true actions `truth[i]` of windows against K-1 distractors each, drawn without
/// replacement from `pool` (other windows' actions, e.g. the held-out set's marginal), skipping
/// any equal to the truth. The true action's slot is random too, so an order bias cannot help.
pub fn rank_actions(
    model: &WorldModel,
    context: &Tensor,
    target: &Tensor,
    truth: &[[f64; 6]],
    dt_s: &[f64],
    pool: &[[f64; 6]],
    config: &RankingConfig,
) -> Result<RankingScore, WorldModelError> {
    config.validate()?;
    let k = config.candidates;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x5eed_0fd1_57ac_c0de);
    let mut lists = Vec::with_capacity(truth.len());
    let mut slots = Vec::with_capacity(truth.len());
    for (i, a) in truth.iter().enumerate() {
        let others: Vec<[f64; 6]> = pool.iter().filter(|p| *p != a).copied().collect();
        if others.len() < k - 1 {
            return Err(WorldModelError::Input(format!(
                "action ranking: window {i} has {} distinct distractors in the pool, {} needed",
                others.len(),
                k - 1
            )));
        }
        let mut list: Vec<[f64; 6]> = others.choose_multiple(&mut rng, k - 1).copied().collect();
        let slot = rng.gen_range(0..k);
        list.insert(slot, *a);
        lists.push(list);
        slots.push(slot);
    }
    let errors = candidate_errors(model, context, target, &lists, dt_s, config)?;
    Ok(score(&errors, &slots, k))
}

/// The mean top-1 / top-3 / rank of the true slots.
pub fn score(errors: &[Vec<f64>], true_slots: &[usize], candidates: usize) -> RankingScore {
    let n = errors.len();
    let (mut t1, mut t3, mut r) = (0.0, 0.0, 0.0);
    for (e, &s) in errors.iter().zip(true_slots) {
        let (a, b, c) = rank_of_true(e, s);
        t1 += a;
        t3 += b;
        r += c;
    }
    let m = n.max(1) as f64;
    RankingScore {
        windows: n,
        candidates,
        top1: t1 / m,
        top3: t3 / m,
        mean_rank: r / m,
    }
}

/// The test the issue asks for, as a function so a test can show it fails: top-1 must reach
/// `min_over_chance` times chance.
pub fn check_uses_action(score: &RankingScore, min_over_chance: f64) -> Result<(), String> {
    if score.windows == 0 {
        return Err("action ranking scored no window".into());
    }
    if score.top1_over_chance() >= min_over_chance {
        Ok(())
    } else {
        Err(format!(
            "the true action is ranked first in {:.1} % of {} windows among {} candidates: {:.2}x chance ({:.1} %), below the {min_over_chance}x required; the model does not use its action",
            100.0 * score.top1,
            score.windows,
            score.candidates,
            score.top1_over_chance(),
            100.0 * score.chance_top1()
        ))
    }
}

/// Zeroes the CDiT's action embedding (its MLP's output layer), so the action input has no
/// effect: what a regression that drops the action from the conditioning does.
pub fn cut_action_input(model: &WorldModel) {
    tch::no_grad(|| {
        for (name, mut t) in model.cdit_vs.variables() {
            if name.starts_with("y_embedder.mlp.2.") {
                let _ = t.zero_();
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::wm::tests::{blob, micro_trainer};
    use crate::train::wm::WmBatch;
    use std::time::Instant;

    #[test]
    fn ties_share_the_credit_and_ranks_count_from_one() {
        assert_eq!(rank_of_true(&[1.0, 2.0, 3.0], 0), (1.0, 1.0, 1.0));
        assert_eq!(rank_of_true(&[1.0, 2.0, 3.0, 4.0], 3), (0.0, 0.0, 4.0));
        // All equal among 8: exactly chance (1/8, 3/8), expected rank 4.5.
        let (t1, t3, r) = rank_of_true(&[0.5; 8], 5);
        assert!((t1 - 0.125).abs() < 1e-12 && (t3 - 0.375).abs() < 1e-12 && r == 4.5);
        // One better, two tied with the truth: the truth is 2nd or 3rd, half each.
        let (t1, t3, r) = rank_of_true(&[0.1, 0.5, 0.5, 0.9], 1);
        assert_eq!((t1, t3, r), (0.0, 1.0, 2.5));
    }

    /// Training steps of the micro model: about 15 s on one core. In the sweep that chose them
    /// (the same world, other draws and seeds) the true action ranked first 0.27-0.34 of the
    /// time after 300 steps, below the 3x bar, and 0.59-0.78 after 600; this test's ranking
    /// gives 0.53.
    const STEPS: u64 = 600;
    const MIN_OVER_CHANCE: f64 = 3.0;
    /// The eight compass moves of 1.5 latent px: the probe windows' motions and the candidates.
    const MOVE_PX: f64 = 1.5;

    fn compass() -> Vec<[f64; 6]> {
        (0..8)
            .map(|k| {
                let a = k as f64 * std::f64::consts::FRAC_PI_4;
                // Normalised as the world's actions: 2 latent px = 1.
                [
                    MOVE_PX * a.cos() / 2.0,
                    MOVE_PX * a.sin() / 2.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ]
            })
            .collect()
    }

    /// A generated world for the ranking test: the context holds a blob at the centre of the
    /// 8x8 latent, the target the blob moved by the action (dx, dy) latent px (action = d / 2).
    /// Moves are drawn uniformly in [-2, 2]^2, or from `moves` when given (then the index too).
    fn centred_blobs(
        rng: &mut ChaCha8Rng,
        b: usize,
        moves: Option<&[[f64; 6]]>,
    ) -> (WmBatch, Vec<usize>) {
        let (mut ctx, mut tgt, mut act, mut which) = (Vec::new(), Vec::new(), Vec::new(), vec![]);
        let still = blob(4.0, 4.0);
        for _ in 0..b {
            for _ in 0..4 {
                ctx.extend_from_slice(&still);
            }
            let a = match moves {
                Some(m) => {
                    let k = rng.gen_range(0..m.len());
                    which.push(k);
                    m[k]
                }
                None => [
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ],
            };
            tgt.extend(blob(4.0 + 2.0 * a[0], 4.0 + 2.0 * a[1]));
            act.extend(a.map(|v| v as f32));
        }
        let b = b as i64;
        let batch = WmBatch {
            context: Tensor::from_slice(&ctx).view([b, 4, 4, 8, 8]),
            target: Tensor::from_slice(&tgt).view([b, 4, 8, 8]),
            action: Tensor::from_slice(&act).view([b, 6]),
            dt_s: Tensor::full([b], 0.2, (Kind::Float, tch::Device::Cpu)),
        };
        (batch, which)
    }

    /// Trains the micro world model on the centred-blob world, the actions zeroed in every batch
    /// when `cut_in_training`.
    fn trained(cut_in_training: bool) -> WorldModel {
        let mut trainer = micro_trainer(STEPS);
        trainer.config.lr = 2e-3;
        let mut src = |rng: &mut ChaCha8Rng, b: usize| {
            let (mut batch, _) = centred_blobs(rng, b, None);
            if cut_in_training {
                batch.action = batch.action.zeros_like();
            }
            Ok(batch)
        };
        trainer.run(&mut src, None, &mut |_| {}).expect("training");
        trainer.model
    }

    /// 128 held-out windows whose motion is one of the compass moves, ranked among all eight.
    fn compass_ranking(model: &WorldModel) -> RankingScore {
        let moves = compass();
        let (probe, truth) = centred_blobs(&mut ChaCha8Rng::seed_from_u64(7), 128, Some(&moves));
        let candidates = vec![moves; truth.len()];
        let config = RankingConfig {
            seed: 7,
            ..Default::default()
        };
        let dts = vec![0.2; truth.len()];
        let errors = candidate_errors(
            model,
            &probe.context,
            &probe.target,
            &candidates,
            &dts,
            &config,
        )
        .expect("ranking");
        score(&errors, &truth, config.candidates)
    }

    /// The CI test: a micro world model trained for seconds on a generated world ranks
    /// the true action first among 8 at >= 3x chance; cutting the action input from the same
    /// model (its action embedding zeroed) makes the same check fail, at exactly chance.
    #[test]
    fn the_true_action_ranks_first_and_cutting_the_action_fails_the_check() {
        let t0 = Instant::now();
        let model = trained(false);
        let score = compass_ranking(&model);
        cut_action_input(&model);
        let cut = compass_ranking(&model);
        eprintln!(
            "top-1 / top-3 among 8 (chance 0.125 / 0.375), {} windows: trained {:.3} / {:.3} (mean rank {:.2}); action cut {:.3} / {:.3} ({:.1} s)",
            score.windows,
            score.top1,
            score.top3,
            score.mean_rank,
            cut.top1,
            cut.top3,
            t0.elapsed().as_secs_f64()
        );
        check_uses_action(&score, MIN_OVER_CHANCE).unwrap();
        assert!(
            score.top3 > score.top1 && score.mean_rank < 2.5,
            "{score:?}"
        );
        let e = check_uses_action(&cut, MIN_OVER_CHANCE).unwrap_err();
        assert!(e.contains("does not use its action"), "{e}");
        assert!(
            (cut.top1 - 0.125).abs() < 1e-9 && (cut.top3 - 0.375).abs() < 1e-9,
            "a cut action ties every candidate: exactly chance, got {cut:?}"
        );
    }

    /// The same training with the action cut from every batch (what a data pipeline that drops
    /// the action does) fails the check too.
    #[test]
    fn a_model_trained_without_actions_fails_the_check() {
        let score = compass_ranking(&trained(true));
        eprintln!(
            "trained without actions: top-1 {:.3}, top-3 {:.3}",
            score.top1, score.top3
        );
        check_uses_action(&score, MIN_OVER_CHANCE).unwrap_err();
    }

    #[test]
    fn bad_inputs_are_named() {
        let model = micro_trainer(1).model;
        let (probe, _) = centred_blobs(&mut ChaCha8Rng::seed_from_u64(1), 2, None);
        let cfg = RankingConfig {
            candidates: 1,
            ..Default::default()
        };
        let one = vec![vec![[0.0; 6]]; 2];
        let e = candidate_errors(&model, &probe.context, &probe.target, &one, &[0.2; 2], &cfg)
            .unwrap_err();
        assert!(e.to_string().contains(">= 2 candidates"), "{e}");
        let e = rank_actions(
            &model,
            &probe.context,
            &probe.target,
            &[[0.0; 6], [1.0; 6]],
            &[0.2, 0.2],
            &[[0.0; 6], [0.5; 6]],
            &RankingConfig::default(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("distinct distractors"), "{e}");
    }
}
