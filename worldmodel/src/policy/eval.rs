//! The paper's Table II metrics: active-axis accuracy and the five-bin accuracy of each motion
//! dimension (x, y, z, rx, ry, rz), plus stop accuracy / precision / recall.
//!
//! Counting rule: every valid horizon step of every window is one prediction. Axis accuracy and
//! bin accuracy count non-stop steps only (the motion is masked at a goal arrival, as in the
//! loss). The bin accuracy of dimension d is over the steps whose labelled dominant axis is d,
//! comparing the predicted bin of that axis (argmax of `bin_logits[.., d, :]`) with the label.

use serde::{Deserialize, Serialize};
use tch::{Device, Kind};

use super::checkpoint::PolicyModel;
use super::dataset::PolicyDataset;
use super::{PolicyError, AXES};

/// A prediction at one horizon step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StepPrediction {
    pub axis: usize,
    /// Predicted bin of every axis.
    pub bins: [usize; AXES],
    pub stop: bool,
}

/// The label of one horizon step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StepTruth {
    pub axis: usize,
    pub bin: usize,
    pub stop: bool,
}

/// Table II metrics (`None` where nothing was counted).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyMetrics {
    /// Horizon steps evaluated.
    pub steps: usize,
    /// Non-stop steps (counted for axis and bin accuracy).
    pub motion_steps: usize,
    pub axis_accuracy: Option<f64>,
    /// x, y, z, rx, ry, rz.
    pub bin_accuracy: [Option<f64>; AXES],
    /// Steps whose labelled axis is each dimension.
    pub bin_counts: [usize; AXES],
    pub stop_accuracy: Option<f64>,
    pub stop_precision: Option<f64>,
    pub stop_recall: Option<f64>,
}

fn ratio(n: usize, d: usize) -> Option<f64> {
    (d > 0).then(|| n as f64 / d as f64)
}

/// The metrics of known predictions against labels (same length).
pub fn metrics_from_steps(preds: &[StepPrediction], truth: &[StepTruth]) -> PolicyMetrics {
    assert_eq!(preds.len(), truth.len(), "one prediction per label");
    let (mut motion, mut axis_ok) = (0, 0);
    let mut bin_ok = [0usize; AXES];
    let mut bin_n = [0usize; AXES];
    let (mut stop_ok, mut tp, mut fp, mut fneg) = (0, 0, 0, 0);
    for (p, t) in preds.iter().zip(truth) {
        if p.stop == t.stop {
            stop_ok += 1;
        }
        match (p.stop, t.stop) {
            (true, true) => tp += 1,
            (true, false) => fp += 1,
            (false, true) => fneg += 1,
            _ => {}
        }
        if t.stop {
            continue;
        }
        motion += 1;
        if p.axis == t.axis {
            axis_ok += 1;
        }
        bin_n[t.axis] += 1;
        if p.bins[t.axis] == t.bin {
            bin_ok[t.axis] += 1;
        }
    }
    let mut bin_accuracy = [None; AXES];
    for d in 0..AXES {
        bin_accuracy[d] = ratio(bin_ok[d], bin_n[d]);
    }
    PolicyMetrics {
        steps: preds.len(),
        motion_steps: motion,
        axis_accuracy: ratio(axis_ok, motion),
        bin_accuracy,
        bin_counts: bin_n,
        stop_accuracy: ratio(stop_ok, preds.len()),
        stop_precision: ratio(tp, tp + fp),
        stop_recall: ratio(tp, tp + fneg),
    }
}

/// Evaluates `model` on every window of `data` (greedy predictions, stop when p > 0.5). With
/// `first_step_only`, only horizon step 0 counts (what the closed loop executes).
pub fn evaluate(
    model: &PolicyModel,
    data: &PolicyDataset,
    batch_size: usize,
    first_step_only: bool,
) -> Result<PolicyMetrics, PolicyError> {
    let mut preds = Vec::new();
    let mut truth = Vec::new();
    let device = model.device();
    let indices: Vec<usize> = (0..data.len()).collect();
    let cpu = |t: tch::Tensor| t.to_device(Device::Cpu).to_kind(Kind::Int64).flatten(0, -1);
    for chunk in indices.chunks(batch_size.max(1)) {
        let batch = data.batch(chunk, device);
        let out = tch::no_grad(|| model.forward(&batch, false));
        let h = out.axis_logits.size()[1] as usize;
        let pa = Vec::<i64>::try_from(cpu(out.axis_logits.argmax(-1, false)))?;
        let pb = Vec::<i64>::try_from(cpu(out.bin_logits.argmax(-1, false)))?;
        let ps = Vec::<i64>::try_from(cpu(out.stop_logits.gt(0.0)))?;
        let ta = Vec::<i64>::try_from(cpu(batch.axis))?;
        let tb = Vec::<i64>::try_from(cpu(batch.bin))?;
        let ts = Vec::<i64>::try_from(cpu(batch.stop.gt(0.5)))?;
        let tv = Vec::<i64>::try_from(cpu(batch.valid.gt(0.5)))?;
        for i in 0..chunk.len() {
            let steps = if first_step_only { 1 } else { h };
            for s in 0..steps {
                let j = i * h + s;
                if tv[j] == 0 {
                    continue;
                }
                let mut bins = [0usize; AXES];
                for (d, b) in bins.iter_mut().enumerate() {
                    *b = pb[j * AXES + d] as usize;
                }
                preds.push(StepPrediction {
                    axis: pa[j] as usize,
                    bins,
                    stop: ps[j] != 0,
                });
                truth.push(StepTruth {
                    axis: ta[j] as usize,
                    bin: tb[j] as usize,
                    stop: ts[j] != 0,
                });
            }
        }
    }
    Ok(metrics_from_steps(&preds, &truth))
}

impl PolicyMetrics {
    /// The header of a Markdown table in the layout of the paper's Table II.
    pub fn table_header() -> String {
        "| Target | Method | Goal plane | Axis | x bin | y bin | z bin | rx bin | ry bin | rz bin | Stop |\n\
         |---|---|---|---|---|---|---|---|---|---|---|"
            .to_string()
    }

    /// One Table II row.
    pub fn table_row(&self, target: &str, method: &str, goal_plane: bool) -> String {
        let f = |v: Option<f64>| v.map(|x| format!("{x:.3}")).unwrap_or_else(|| "N/A".into());
        let bins: Vec<String> = self.bin_accuracy.iter().map(|v| f(*v)).collect();
        format!(
            "| {target} | {method} | {} | {} | {} | {} |",
            if goal_plane { "yes" } else { "no" },
            f(self.axis_accuracy),
            bins.join(" | "),
            f(self.stop_accuracy)
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(axis: usize, bin: usize, stop: bool) -> StepPrediction {
        let mut bins = [2; AXES];
        bins[axis] = bin;
        StepPrediction { axis, bins, stop }
    }

    fn t(axis: usize, bin: usize, stop: bool) -> StepTruth {
        StepTruth { axis, bin, stop }
    }

    #[test]
    fn metrics_on_known_predictions() {
        let preds = [
            p(0, 4, false), // axis ok, x bin ok
            p(0, 3, false), // axis ok, x bin wrong
            p(1, 1, false), // axis wrong (label rz); predicted rz bin = 2 = label -> rz ok
            p(5, 0, false), // axis ok, rz bin ok
            p(0, 2, true),  // stop ok (tp)
            p(0, 2, true),  // false stop on a motion step: axis ok, x bin ok
            p(0, 2, false), // missed stop
        ];
        let truth = [
            t(0, 4, false),
            t(0, 4, false),
            t(5, 2, false),
            t(5, 0, false),
            t(3, 1, true),
            t(0, 2, false),
            t(2, 0, true),
        ];
        let m = metrics_from_steps(&preds, &truth);
        assert_eq!(m.steps, 7);
        assert_eq!(m.motion_steps, 5);
        assert_eq!(m.axis_accuracy, Some(4.0 / 5.0));
        assert_eq!(m.bin_accuracy[0], Some(2.0 / 3.0));
        assert_eq!(m.bin_accuracy[5], Some(1.0));
        assert_eq!(m.bin_accuracy[1], None);
        assert_eq!(m.bin_counts, [3, 0, 0, 0, 0, 2]);
        assert_eq!(m.stop_accuracy, Some(5.0 / 7.0));
        assert_eq!(m.stop_precision, Some(0.5));
        assert_eq!(m.stop_recall, Some(0.5));
        let row = m.table_row("Carotid", "Supervised only", true);
        assert!(row.contains("| 0.800 | 0.667 | N/A |"), "{row}");
    }
}
