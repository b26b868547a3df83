//! The world model as an evaluator of policies: the same campaign twice per policy, once with
//! the B-mode renderer as the imager and once with the world model, the twin judging the goals
//! both times; then how well the world-model success rates track the B-mode ones (Pearson and
//! Spearman over the policies).
//!
//! Only a policy that looks at the frames can tell the imagers apart: the scripted and descent
//! experts, random motion and the oracle baselines get the same trials either way (same seeds,
//! same twin), so they pin the correlation's ends without testing the world model. The report
//! gives the correlation over all rows and over the rows that see images, and says which is
//! which.

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

use crate::campaign::{run_campaign, CampaignOptions};
use crate::results::CampaignResults;
use crate::scenario::{ImagerSpec, Scenario};

/// One policy, both imagers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvaluatorRow {
    pub policy: String,
    pub scenario: String,
    pub privileged: bool,
    pub sees_images: bool,
    pub trials: usize,
    /// Per-goal success rate with the B-mode imager, in goal order.
    pub bmode: Vec<f64>,
    /// The same with the world-model imager.
    pub world_model: Vec<f64>,
    pub wall_bmode_s: f64,
    pub wall_world_model_s: f64,
}

impl EvaluatorRow {
    /// Success at the last goal (every goal reached in order), B-mode imager.
    pub fn final_bmode(&self) -> f64 {
        self.bmode.last().copied().unwrap_or(0.0)
    }
    /// Success at the last goal, world-model imager.
    pub fn final_world_model(&self) -> f64 {
        self.world_model.last().copied().unwrap_or(0.0)
    }
}

/// Pearson and Spearman correlation of final success over a set of rows.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Agreement {
    pub rows: usize,
    /// `None` when either column is constant (no correlation is defined).
    pub pearson: Option<f64>,
    pub spearman: Option<f64>,
    /// Mean |world model - B-mode| final success.
    pub mean_abs_gap: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvaluatorReport {
    pub scenario: String,
    pub world_model: String,
    pub goals: Vec<String>,
    pub trials: u32,
    pub seed: u64,
    pub rows: Vec<EvaluatorRow>,
    pub all: Agreement,
    /// Over the rows whose policy sees the frames.
    pub image_policies: Agreement,
}

/// Pearson's r, `None` for fewer than 2 points or a constant column.
pub fn pearson(x: &[f64], y: &[f64]) -> Option<f64> {
    let n = x.len().min(y.len());
    if n < 2 {
        return None;
    }
    let mean = |v: &[f64]| v[..n].iter().sum::<f64>() / n as f64;
    let (mx, my) = (mean(x), mean(y));
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let (dx, dy) = (x[i] - mx, y[i] - my);
        sxy += dx * dy;
        sxx += dx * dx;
        syy += dy * dy;
    }
    (sxx > 1e-15 && syy > 1e-15).then(|| sxy / (sxx * syy).sqrt())
}

/// Ranks from 1, ties given their mean rank.
fn ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut out = vec![0.0; v.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
            j += 1;
        }
        let r = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            out[k] = r;
        }
        i = j + 1;
    }
    out
}

/// Spearman's rho: Pearson's r of the (tie-averaged) ranks.
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    pearson(&ranks(x), &ranks(y))
}

fn agreement<'a>(rows: impl Iterator<Item = &'a EvaluatorRow>) -> Agreement {
    let (b, w): (Vec<f64>, Vec<f64>) = rows
        .map(|r| (r.final_bmode(), r.final_world_model()))
        .unzip();
    let gap = b.iter().zip(&w).map(|(a, c)| (a - c).abs()).sum::<f64>() / b.len().max(1) as f64;
    Agreement {
        rows: b.len(),
        pearson: pearson(&b, &w),
        spearman: spearman(&b, &w),
        mean_abs_gap: gap,
    }
}

/// The scenario with its imager replaced.
fn with_imager(s: &Scenario, imager: &ImagerSpec) -> Scenario {
    let mut s = s.clone();
    s.imager = imager.clone();
    s
}

fn rates(r: &CampaignResults) -> Vec<f64> {
    r.goals.iter().map(|g| g.success_rate).collect()
}

/// Runs every policy scenario of `policies` (same task) with the B-mode imager and with
/// `world_model` (an [`ImagerSpec::WorldModel`]), on the same trials, and compares.
pub fn run_evaluator(
    policies: &[Scenario],
    world_model: &ImagerSpec,
    opts: &CampaignOptions,
    progress: &mut dyn FnMut(usize, usize, &str),
) -> Result<EvaluatorReport> {
    let ImagerSpec::WorldModel { checkpoint, .. } = world_model else {
        bail!(
            "the evaluator's second imager must be a world model, got {}",
            world_model.label()
        );
    };
    let Some(first) = policies.first() else {
        bail!("the evaluator needs at least one policy");
    };
    if let Some(s) = policies.iter().find(|s| s.task != first.task) {
        bail!(
            "{}: task {:?} differs from {}'s {:?}; the evaluator compares policies on one task",
            s.origin(),
            s.task,
            first.origin(),
            first.task
        );
    }
    let runs: Vec<(Scenario, Scenario)> = policies
        .iter()
        .map(|s| {
            (
                with_imager(s, &ImagerSpec::Bmode),
                with_imager(s, world_model),
            )
        })
        .collect();
    for (b, w) in &runs {
        b.validate()?;
        w.validate()?;
        if !b.runs_in_process() {
            bail!(
                "{}: the evaluator runs on the in-process twin (no [faults.link], no real arm)",
                b.origin()
            );
        }
    }
    let total = 2 * runs.len();
    let mut rows = Vec::new();
    let mut goals = Vec::new();
    for (i, (b, w)) in runs.iter().enumerate() {
        let label = b.policy.label();
        progress(2 * i, total, &format!("{label}, B-mode"));
        let rb = run_campaign(b, opts)?;
        progress(2 * i + 1, total, &format!("{label}, world model"));
        let rw = run_campaign(w, opts)?;
        if crate::interrupt::requested() {
            bail!("interrupted by a signal: the evaluator table needs every campaign");
        }
        goals = rb.goals.iter().map(|g| g.name.clone()).collect();
        rows.push(EvaluatorRow {
            policy: label,
            scenario: b.name.clone(),
            privileged: b.policy.privileged(),
            sees_images: b.policy.sees_images(),
            trials: rb.trials.len(),
            bmode: rates(&rb),
            world_model: rates(&rw),
            wall_bmode_s: rb.wall_time_s,
            wall_world_model_s: rw.wall_time_s,
        });
    }
    progress(total, total, "done");
    Ok(EvaluatorReport {
        scenario: first.name.clone(),
        world_model: checkpoint.display().to_string(),
        goals,
        trials: opts.trials,
        seed: opts.seed,
        all: agreement(rows.iter()),
        image_policies: agreement(rows.iter().filter(|r| r.sees_images)),
        rows,
    })
}

impl EvaluatorReport {
    /// The table a person reads.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let last = self.goals.last().cloned().unwrap_or_default();
        s.push_str(&format!(
            "Policy                                    | Sees images | Trials | B-mode: all goals | World model: all goals | WM - B-mode | Wall B / WM (s)\n{}\n",
            "------------------------------------------+-------------+--------+-------------------+------------------------+-------------+----------------"
        ));
        for r in &self.rows {
            let name = if r.privileged {
                format!("{} [privileged]", r.policy)
            } else {
                r.policy.clone()
            };
            s.push_str(&format!(
                "{:<41} | {:<11} | {:>6} | {:>17.2} | {:>22.2} | {:>+11.2} | {:>6.0} / {:<6.0}\n",
                name,
                if r.sees_images { "yes" } else { "no" },
                r.trials,
                r.final_bmode(),
                r.final_world_model(),
                r.final_world_model() - r.final_bmode(),
                r.wall_bmode_s,
                r.wall_world_model_s,
            ));
        }
        let f = |v: Option<f64>| {
            v.map_or("undefined (a constant column)".to_string(), |v| {
                format!("{v:+.3}")
            })
        };
        s.push_str(&format!(
            "\n\"all goals\" is success at the last goal ({last}), every goal reached in order.\nAgreement of world-model with B-mode success:\n  all {} policies:          Pearson {}, Spearman {}, mean |gap| {:.3}\n  the {} that see images:  Pearson {}, Spearman {}, mean |gap| {:.3}\n",
            self.all.rows,
            f(self.all.pearson),
            f(self.all.spearman),
            self.all.mean_abs_gap,
            self.image_policies.rows,
            f(self.image_policies.pearson),
            f(self.image_policies.spearman),
            self.image_policies.mean_abs_gap,
        ));
        s.push_str("Policies that do not look at the frames get the same trials with either imager, so they agree by construction: the second line is the test of the world model.\n");
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn correlations_match_hand_values() {
        let x = [0.0, 0.25, 0.5, 1.0];
        let y = [0.1, 0.2, 0.6, 0.9];
        let r = pearson(&x, &y).unwrap();
        // By hand: sxy 0.4625, sxx 0.546875, syy 0.41.
        assert!(
            (r - 0.4625 / (0.546875f64 * 0.41).sqrt()).abs() < 1e-12,
            "{r}"
        );
        assert_eq!(spearman(&x, &y), Some(1.0));
        assert_eq!(spearman(&x, &[0.9, 0.6, 0.2, 0.1]), Some(-1.0));
        assert_eq!(
            pearson(&x, &[0.5; 4]),
            None,
            "a constant column has no correlation"
        );
        assert_eq!(pearson(&[1.0], &[2.0]), None);
        // Ties take their mean rank.
        assert_eq!(ranks(&[0.0, 1.0, 0.0, 0.5]), vec![1.5, 4.0, 1.5, 3.0]);
    }

    /// Two policies of the shipped visual scenario, one short trial each, both imagers: the
    /// descent expert (blind to frames) gets the same trial either way, the visual policy is
    /// flagged as the one that sees images, and the report carries both rows.
    #[test]
    fn a_blind_policy_agrees_by_construction_and_the_visual_one_is_flagged() {
        tch::set_num_threads(1);
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut visual =
            Scenario::load(&root.join("scenarios/carotid_visual.toml")).expect("scenario");
        visual.episode.max_time_s = 3.0;
        let mut descent = visual.clone();
        descent.policy = crate::scenario::PolicySpec::Descent(Default::default());
        let wm = ImagerSpec::WorldModel {
            checkpoint: root.join("checkpoints/wm_tiny"),
            frame_rate_hz: 30.0,
            ddim_steps: 2,
            workers: 1,
        };
        let opts = CampaignOptions {
            trials: 1,
            seed: 5,
            progress: false,
            threads: 1,
            shard: None,
        };
        let mut calls = Vec::new();
        let r = run_evaluator(&[descent, visual], &wm, &opts, &mut |i, n, _| {
            calls.push((i, n))
        })
        .expect("evaluator");
        assert_eq!(calls, vec![(0, 4), (1, 4), (2, 4), (3, 4), (4, 4)]);
        assert_eq!(r.rows.len(), 2);
        assert_eq!(r.goals.len(), 2);
        let (d, v) = (&r.rows[0], &r.rows[1]);
        assert!(!d.sees_images && d.privileged && v.sees_images && !v.privileged);
        assert_eq!(
            d.bmode, d.world_model,
            "a blind policy's trial does not depend on the imager"
        );
        assert_eq!((d.trials, v.trials), (1, 1));
        assert_eq!((r.all.rows, r.image_policies.rows), (2, 1));
        assert_eq!(r.image_policies.pearson, None, "one row has no correlation");
        let table = r.table();
        assert!(
            table.contains("descent expert [privileged]") && table.contains("visual (learned)"),
            "{table}"
        );
        let json = serde_json::to_string(&r).expect("json");
        let back: EvaluatorReport = serde_json::from_str(&json).expect("round trip");
        assert_eq!(back, r);
    }

    #[test]
    fn a_second_imager_that_is_not_a_world_model_is_refused() {
        let s = Scenario::parse("name = \"t\"\ntask = \"carotid\"\nseed = 1\n").expect("scenario");
        let opts = CampaignOptions {
            trials: 1,
            seed: 1,
            progress: false,
            threads: 1,
            shard: None,
        };
        let e = run_evaluator(&[s], &ImagerSpec::Bmode, &opts, &mut |_, _, _| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains("must be a world model, got bmode"), "{e}");
    }
}
