//! A TorchScript module traced in the test runs as the policy of `sonotwin run`
//! (`[policy] kind = "torchscript"`), and what it returns is what the loop does.

mod cli_support;

use std::path::Path;

use cli_support::{sonotwin, succeeds, text};
use serde_json::Value;
use tch::{Kind, Tensor};
use worldmodel::torchscript::{trace_to_file, TorchScriptOptions};

const OPTS: TorchScriptOptions = TorchScriptOptions {
    context_frames: 4,
    image_px: 32,
    stop_threshold: 0.5,
};

/// A module whose heads are constants built from its inputs (tch's tracer keeps operations on
/// the inputs, see `trace_to_file`): `axis` and `bin` chosen, `stop` on or off.
fn constant_module(path: &Path, axis: usize, bin: usize, stop: bool) {
    trace_to_file(path, &OPTS, &mut |frames, motions, goal| {
        // Zero, but computed from every input, so the traced graph reads them all.
        let zero = (frames.mean(Kind::Float) + motions.mean(Kind::Float)).view([1, 1]) * 0.0
            + goal.to_kind(Kind::Float).view([1, 1]) * 0.0;
        let hot = |n: usize, k: usize| {
            let parts: Vec<Tensor> = (0..n)
                .map(|i| &zero + if i == k { 5.0 } else { 0.0 })
                .collect();
            Tensor::cat(&parts, 1)
        };
        let stop = &zero + if stop { 10.0 } else { -10.0 };
        (hot(6, axis), hot(5, bin), stop)
    })
    .expect("traced");
}

fn scenario(dir: &Path, module: &str) -> String {
    let path = dir.join(format!("{module}.toml"));
    std::fs::write(
        &path,
        format!(
            "name = \"ts\"\ntask = \"carotid\"\ntrials = 2\nseed = 4\nsubjects = \"test\"\n\
             [policy]\nkind = \"torchscript\"\nfile = \"{module}.pt\"\ncontext_frames = 4\nimage_px = 32\n\
             [episode]\nmax_time_s = 3.0\n"
        ),
    )
    .unwrap();
    path.display().to_string()
}

fn run(dir: &Path, module: &str) -> Value {
    let out = dir.join(format!("{module}.json"));
    succeeds(&[
        "run",
        &scenario(dir, module),
        "--quiet",
        "--no-store",
        "--out",
        &out.display().to_string(),
    ]);
    serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap()
}

#[test]
fn a_traced_module_drives_sonotwin_run() {
    let dir = tempfile::tempdir().unwrap();
    // Always stop: every trial ends at its first decision, on a premature stop of goal 1.
    constant_module(&dir.path().join("stopper.pt"), 0, 2, true);
    let r = run(dir.path(), "stopper");
    for t in r["trials"].as_array().unwrap() {
        let o = &t["outcome"];
        assert_eq!(o["stops"], 1, "{o}");
        assert_eq!(o["steps"], 1, "{o}");
        assert_eq!(o["end"]["kind"], "premature_stop", "{o}");
    }
    // Never stop, always `large +` on y: every decision moves along y until the budget ends.
    constant_module(&dir.path().join("walker.pt"), 1, 4, false);
    let r = run(dir.path(), "walker");
    for t in r["trials"].as_array().unwrap() {
        let o = &t["outcome"];
        let steps = o["steps"].as_u64().unwrap();
        assert!(steps > 10, "{o}");
        assert_eq!(o["axis_counts"][1].as_u64(), Some(steps), "{o}");
        assert_eq!(o["stops"], 0, "{o}");
    }
}

#[test]
fn a_file_that_is_not_a_module_is_refused_before_the_first_trial() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("junk.pt"), b"not a module").unwrap();
    let out = sonotwin(&[
        "run",
        &scenario(dir.path(), "junk"),
        "--quiet",
        "--no-store",
    ]);
    let err = text(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("policy.file") && err.contains("cannot load it as a TorchScript module"),
        "{err}"
    );
    assert!(!err.contains("trial 0"), "refused before any trial: {err}");
}
