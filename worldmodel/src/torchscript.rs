//! TorchScript policies: a `torch.jit` module exported from PyTorch (traced or scripted) called
//! on the loop's documented inputs, so a policy trained in Python runs in the Rust loop as it is.
//!
//! # The interface (version 1)
//!
//! `forward(frames, motions, goal)` with
//! - `frames`: `float32 [1, K, P, P]`, the `K` newest B-mode frames, oldest first, grey in
//!   `[0, 1]`, resized to `P x P` (box-averaged where the size divides, else nearest-sampled).
//!   At a trial's start, before `K` frames exist, the oldest is repeated.
//! - `motions`: `float32 [1, K - 1, 6]`, the probe's measured motion between consecutive frames
//!   in the probe frame: `x, y, z` in metres, `rx, ry, rz` in radians (zero where padded).
//! - `goal`: `int64 [1]`, the active goal's index (0-based, in the task's order).
//!
//! It returns the three heads, either as a tuple `(axis_logits [1, 6], bin_logits [1, 5],
//! stop_logit [1] or [1, 1])` or concatenated into one `float32 [1, 12]` (axis, bin, stop: what
//! a module traced from Rust returns, since a traced method exports one value): axes in the order
//! `x, y, z, rx, ry, rz`, bins `large -, small -, none, small +, large +`.
//! The decision: stop when `sigmoid(stop_logit) >= stop_threshold`, else the most likely axis
//! and bin. `K` and `P` come from the scenario (`context_frames`, `image_px`).
//!
//! Loading runs the module once on zeros of these shapes, so a module with other inputs or
//! outputs is refused before the first trial with an error naming the input or output.

use std::path::{Path, PathBuf};

use controllers::primitives::{Axis, Bin};
use controllers::{Decision, Observation, Policy, PortError};
use tch::{CModule, Device, IValue, Kind, Tensor};
use thiserror::Error;

/// What the scenario says about the module's inputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TorchScriptOptions {
    pub context_frames: usize,
    pub image_px: usize,
    pub stop_threshold: f64,
}

/// A module that cannot be used, and why.
#[derive(Debug, Error)]
pub enum TorchScriptError {
    #[error("{file}: cannot load it as a TorchScript module: {detail}")]
    Load { file: String, detail: String },
    #[error("{file}: forward(frames {frames:?} float32, motions {motions:?} float32, goal [1] int64) failed: {detail} (see worldmodel::torchscript for the interface)")]
    Inputs {
        file: String,
        frames: [i64; 4],
        motions: [i64; 3],
        detail: String,
    },
    #[error("{file}: output {output}: {detail} (expected a tuple (axis_logits [1, 6], bin_logits [1, 5], stop_logit [1]) or one [1, 12] tensor)")]
    Output {
        file: String,
        output: &'static str,
        detail: String,
    },
    #[error("{field} = {value}: {expected}")]
    Option {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
}

/// A TorchScript module as the loop's policy.
pub struct TorchScriptPolicy {
    module: CModule,
    file: String,
    options: TorchScriptOptions,
}

/// The three heads of one call.
struct Heads {
    axis: Vec<f32>,
    bin: Vec<f32>,
    stop: f32,
}

impl TorchScriptPolicy {
    /// Loads `file` on the CPU and checks it against the interface.
    pub fn load(file: &Path, options: TorchScriptOptions) -> Result<Self, TorchScriptError> {
        check_options(&options)?;
        let name = file.display().to_string();
        let module =
            CModule::load_on_device(file, Device::Cpu).map_err(|e| TorchScriptError::Load {
                file: name.clone(),
                detail: first_line(&e.to_string()),
            })?;
        let policy = TorchScriptPolicy {
            module,
            file: name,
            options,
        };
        let k = options.context_frames;
        let p = options.image_px;
        let frames = Tensor::zeros(
            [1, k as i64, p as i64, p as i64],
            (Kind::Float, Device::Cpu),
        );
        let motions = Tensor::zeros([1, k as i64 - 1, 6], (Kind::Float, Device::Cpu));
        policy.call(frames, motions, 0)?;
        Ok(policy)
    }

    pub fn file(&self) -> &str {
        &self.file
    }

    fn call(
        &self,
        frames: Tensor,
        motions: Tensor,
        goal: usize,
    ) -> Result<Heads, TorchScriptError> {
        let _guard = tch::no_grad_guard();
        let shapes = (frames.size(), motions.size());
        let goal = Tensor::from_slice(&[goal as i64]);
        let out = self
            .module
            .forward_is(&[
                IValue::Tensor(frames),
                IValue::Tensor(motions),
                IValue::Tensor(goal),
            ])
            .map_err(|e| TorchScriptError::Inputs {
                file: self.file.clone(),
                frames: [shapes.0[0], shapes.0[1], shapes.0[2], shapes.0[3]],
                motions: [shapes.1[0], shapes.1[1], shapes.1[2]],
                detail: first_line(&e.to_string()),
            })?;
        let bad = |output: &'static str, detail: String| TorchScriptError::Output {
            file: self.file.clone(),
            output,
            detail,
        };
        let items = match out {
            IValue::Tuple(items) | IValue::GenericList(items) => items,
            IValue::Tensor(t) => {
                // One tensor: the three heads side by side.
                let size = t.size();
                if t.numel() != 12 || size.first() != Some(&1) {
                    return Err(bad(
                        "0",
                        format!(
                            "one tensor of shape {size:?} instead of [1, 12] or a tuple of three"
                        ),
                    ));
                }
                let flat = t.to_kind(Kind::Float).view([1, 12]);
                vec![
                    IValue::Tensor(flat.narrow(1, 0, 6)),
                    IValue::Tensor(flat.narrow(1, 6, 5)),
                    IValue::Tensor(flat.narrow(1, 11, 1)),
                ]
            }
            other => return Err(bad("0", format!("{} instead of a tuple", kind_of(&other)))),
        };
        if items.len() != 3 {
            return Err(bad(
                "count",
                format!("{} outputs instead of 3", items.len()),
            ));
        }
        let head = |i: usize, name: &'static str, n: usize| -> Result<Vec<f32>, TorchScriptError> {
            let IValue::Tensor(t) = &items[i] else {
                return Err(bad(
                    name,
                    format!("{} instead of a tensor", kind_of(&items[i])),
                ));
            };
            let size = t.size();
            if t.numel() != n || size.first() != Some(&1) {
                return Err(bad(name, format!("shape {size:?}, expected [1, {n}]")));
            }
            let v = Vec::<f32>::try_from(t.to_kind(Kind::Float).flatten(0, -1))
                .map_err(|e| bad(name, e.to_string()))?;
            if v.iter().any(|x| !x.is_finite()) {
                return Err(bad(name, format!("non-finite values {v:?}")));
            }
            Ok(v)
        };
        Ok(Heads {
            axis: head(0, "0 (axis_logits)", 6)?,
            bin: head(1, "1 (bin_logits)", 5)?,
            stop: head(2, "2 (stop_logit)", 1)?[0],
        })
    }

    /// The documented inputs from an observation.
    fn inputs(&self, obs: &Observation<'_>) -> Result<(Tensor, Tensor), PortError> {
        let k = self.options.context_frames;
        let p = self.options.image_px;
        let Some(oldest) = obs.images.first() else {
            return Err(PortError::Other {
                port: "torchscript policy",
                detail: "no frame to decide on (the policy looks at images)".into(),
            });
        };
        let newest = &obs.images[obs.images.len().saturating_sub(k)..];
        let mut pixels: Vec<f32> = Vec::with_capacity(k * p * p);
        let pad = k - newest.len();
        let first = crate::imager::resize_frame(newest.first().unwrap_or(oldest), p);
        for _ in 0..pad {
            pixels.extend(first.iter().map(|v| f32::from(*v) / 255.0));
        }
        for f in newest {
            pixels.extend(
                crate::imager::resize_frame(f, p)
                    .iter()
                    .map(|v| f32::from(*v) / 255.0),
            );
        }
        let mut motions: Vec<f32> = vec![0.0; (k - 1) * 6];
        let recent = &obs.actions[obs.actions.len().saturating_sub(k - 1)..];
        let offset = (k - 1) - recent.len();
        for (i, m) in recent.iter().enumerate() {
            for (d, v) in m.0.iter().enumerate() {
                motions[(offset + i) * 6 + d] = *v as f32;
            }
        }
        let frames = Tensor::from_slice(&pixels).reshape([1, k as i64, p as i64, p as i64]);
        let motions = Tensor::from_slice(&motions).reshape([1, k as i64 - 1, 6]);
        Ok((frames, motions))
    }
}

fn check_options(o: &TorchScriptOptions) -> Result<(), TorchScriptError> {
    if !(2..=64).contains(&o.context_frames) {
        return Err(TorchScriptError::Option {
            field: "policy.context_frames",
            value: o.context_frames.to_string(),
            expected: "2..=64 (the motions input holds K - 1 steps)",
        });
    }
    if !(8..=512).contains(&o.image_px) {
        return Err(TorchScriptError::Option {
            field: "policy.image_px",
            value: o.image_px.to_string(),
            expected: "8..=512",
        });
    }
    if !(o.stop_threshold > 0.0 && o.stop_threshold < 1.0) {
        return Err(TorchScriptError::Option {
            field: "policy.stop_threshold",
            value: o.stop_threshold.to_string(),
            expected: "a probability in (0, 1)",
        });
    }
    Ok(())
}

fn argmax(v: &[f32]) -> usize {
    v.iter()
        .enumerate()
        .fold((0, f32::NEG_INFINITY), |best, (i, x)| {
            if *x > best.1 {
                (i, *x)
            } else {
                best
            }
        })
        .0
}

fn kind_of(v: &IValue) -> &'static str {
    match v {
        IValue::Tensor(_) => "a tensor",
        IValue::Tuple(_) => "a tuple",
        IValue::GenericList(_) | IValue::TensorList(_) => "a list",
        IValue::GenericDict(_) => "a dict",
        IValue::None => "None",
        _ => "a value",
    }
}

fn first_line(s: &str) -> String {
    s.lines()
        .find(|l| !l.trim().is_empty())
        .unwrap_or(s)
        .trim()
        .to_string()
}

impl Policy for TorchScriptPolicy {
    fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError> {
        let (frames, motions) = self.inputs(obs)?;
        let heads = self
            .call(frames, motions, obs.goal_index)
            .map_err(|e| PortError::Other {
                port: "torchscript policy",
                detail: e.to_string(),
            })?;
        let p_stop = 1.0 / (1.0 + (-f64::from(heads.stop)).exp());
        let axis = Axis::from_index(argmax(&heads.axis)).unwrap_or(Axis::X);
        let bin = Bin::from_index(argmax(&heads.bin)).unwrap_or(Bin::None);
        Ok(Decision {
            axis,
            bin,
            stop: p_stop >= self.options.stop_threshold,
        })
    }
}

/// What a traced function returns: axis logits, bin logits, stop logit.
pub type Heads3 = (Tensor, Tensor, Tensor);

/// Traces `f` (frames, motions, goal) → (axis, bin, stop) into a TorchScript file at `path`,
/// with the interface's input shapes, returning the heads as one `[1, 12]` tensor: for tests and
/// examples that have no Python. tch's tracer keeps the operations on the inputs and scalar
/// constants, not tensors made inside `f` (they come back as zeros): build everything from the
/// inputs.
pub fn trace_to_file(
    path: &Path,
    options: &TorchScriptOptions,
    f: &mut dyn FnMut(&Tensor, &Tensor, &Tensor) -> Heads3,
) -> Result<PathBuf, TorchScriptError> {
    let k = options.context_frames as i64;
    let p = options.image_px as i64;
    let inputs = [
        Tensor::zeros([1, k, p, p], (Kind::Float, Device::Cpu)),
        Tensor::zeros([1, k - 1, 6], (Kind::Float, Device::Cpu)),
        Tensor::zeros([1], (Kind::Int64, Device::Cpu)),
    ];
    let name = path.display().to_string();
    let module = CModule::create_by_tracing("policy", "forward", &inputs, &mut |xs| {
        let (a, b, c) = f(&xs[0], &xs[1], &xs[2]);
        vec![Tensor::cat(&[a, b, c.view([1, 1])], 1)]
    })
    .map_err(|e| TorchScriptError::Load {
        file: name.clone(),
        detail: e.to_string(),
    })?;
    module.save(path).map_err(|e| TorchScriptError::Load {
        file: name,
        detail: e.to_string(),
    })?;
    Ok(path.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;
    use controllers::primitives::RelativeMotion;
    use controllers::Frame;

    const OPTS: TorchScriptOptions = TorchScriptOptions {
        context_frames: 3,
        image_px: 16,
        stop_threshold: 0.5,
    };

    /// Axis y for goal 1 (x otherwise), bin `large +` when the probe moved along +x, and a stop
    /// on bright frames: every input reaches the decision.
    fn reading_module(dir: &Path) -> PathBuf {
        trace_to_file(
            &dir.join("policy.pt"),
            &OPTS,
            &mut |frames, motions, goal| {
                let g = goal.to_kind(Kind::Float).view([1, 1]);
                let zero = &g * 0.0;
                let axis = Tensor::cat(&[&zero, &g, &zero, &zero, &zero, &zero], 1);
                let moved_x = motions.select(2, 0).sum(Kind::Float).view([1, 1]) * 1000.0;
                let bin = Tensor::cat(&[&zero, &zero, &(&zero + 0.5), &zero, &moved_x], 1);
                let stop = (frames.mean(Kind::Float) - 0.5).view([1, 1]) * 20.0;
                (axis, bin, stop)
            },
        )
        .expect("traced")
    }

    fn frame(level: u8) -> Frame {
        Frame {
            time_s: 0.0,
            width: 32,
            height: 32,
            pixels: vec![level; 32 * 32],
        }
    }

    fn decide(p: &mut TorchScriptPolicy, level: u8, goal: usize, dx_m: f64) -> Decision {
        let images = vec![frame(level), frame(level)];
        let actions = vec![RelativeMotion([dx_m, 0.0, 0.0, 0.0, 0.0, 0.0])];
        p.decide(&Observation {
            time_s: 0.0,
            images: &images,
            actions: &actions,
            goal_index: goal,
            goal_count: 2,
            privileged: None,
        })
        .expect("a decision")
    }

    #[test]
    fn a_traced_module_decides_from_frames_motions_and_goal() {
        let dir = tempfile::tempdir().unwrap();
        let mut p = TorchScriptPolicy::load(&reading_module(dir.path()), OPTS).unwrap();
        let d = decide(&mut p, 10, 0, 0.0);
        assert_eq!((d.axis, d.bin, d.stop), (Axis::X, Bin::None, false));
        let d = decide(&mut p, 10, 1, 0.002);
        assert_eq!((d.axis, d.bin, d.stop), (Axis::Y, Bin::LargePos, false));
        assert!(decide(&mut p, 250, 0, 0.0).stop, "bright frames stop");
    }

    #[test]
    fn modules_off_the_interface_are_refused_naming_what_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let err = |path: &Path| {
            TorchScriptPolicy::load(path, OPTS)
                .err()
                .expect("refused")
                .to_string()
        };
        // Heads of the right sizes load.
        let two = trace_to_file(&d.join("two.pt"), &OPTS, &mut |f, _, _| {
            let z = f.mean(Kind::Float).view([1, 1]);
            (z.repeat([1, 6]), z.repeat([1, 5]), z.repeat([1, 1]))
        })
        .unwrap();
        assert!(TorchScriptPolicy::load(&two, OPTS).is_ok());
        // Axis logits of the wrong size.
        let narrow = trace_to_file(&d.join("narrow.pt"), &OPTS, &mut |f, _, _| {
            let z = f.mean(Kind::Float).view([1, 1]);
            (z.repeat([1, 5]), z.repeat([1, 5]), z.repeat([1, 1]))
        })
        .unwrap();
        let e = err(&narrow);
        assert!(e.contains("output 0: one tensor of shape [1, 11]"), "{e}");
        // A module with other inputs (two, not three) fails the check call, which names them.
        let inputs = [
            Tensor::zeros([1, 3, 16, 16], (Kind::Float, Device::Cpu)),
            Tensor::zeros([1, 2, 6], (Kind::Float, Device::Cpu)),
        ];
        let m = CModule::create_by_tracing("policy", "forward", &inputs, &mut |xs| {
            vec![(xs[0].mean(Kind::Float) + xs[1].mean(Kind::Float))
                .view([1, 1])
                .repeat([1, 12])]
        })
        .unwrap();
        let two_inputs = d.join("two_inputs.pt");
        m.save(&two_inputs).unwrap();
        let e = err(&two_inputs);
        assert!(
            e.contains("forward(frames [1, 3, 16, 16] float32, motions [1, 2, 6] float32, goal [1] int64) failed"),
            "{e}"
        );
        // Not a TorchScript file at all.
        let junk = d.join("junk.pt");
        std::fs::write(&junk, b"not a module").unwrap();
        let e = err(&junk);
        assert!(e.contains("cannot load it as a TorchScript module"), "{e}");
        // Options out of range are named.
        let e = TorchScriptPolicy::load(
            &two,
            TorchScriptOptions {
                context_frames: 1,
                ..OPTS
            },
        )
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("policy.context_frames = 1"), "{e}");
    }
}
