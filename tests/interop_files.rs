//! Sonotwin's files read by the field's own Python packages (issue 24): every shipped checkpoint
//! with `safetensors` (numpy), the results file of `sonotwin run --out` against its JSON Schema
//! (`schema/results-v1.json`) with `jsonschema`, and the dataset format's numpy snippet
//! (`worldmodel/src/data/mod.rs`) on a dataset `sonotwin dataset generate` has just written.
//!
//! The packages come from `scripts/install_interop.sh`; see `interop_support` for what happens
//! when they are missing (skip locally, fail in CI).

mod interop_support;

use std::path::{Path, PathBuf};
use std::process::Command;

use interop_support as sup;
use serde_json::Value;

const SCRIPT: &str = "tests/python/interop_files.py";
const SCHEMA: &str = "schema/results-v1.json";

fn script(python: &Path, args: &[&str]) -> Value {
    let out = sup::run_ok(
        Command::new(python)
            .arg(sup::repo().join(SCRIPT))
            .args(args)
            .current_dir(sup::repo()),
        "",
    );
    serde_json::from_slice(&out.stdout).expect("the script prints one JSON object")
}

/// The `[checksums]` table of a checkpoint TOML: tensor name -> (dtype, shape).
fn checksums(toml_path: &Path) -> Vec<(String, String, Vec<u64>)> {
    let text = std::fs::read_to_string(toml_path).unwrap();
    let doc: toml::Table = toml::from_str(&text).unwrap();
    let table = doc["checksums"].as_table().expect("[checksums]");
    table
        .iter()
        .map(|(name, v)| {
            let shape = v["shape"]
                .as_array()
                .unwrap()
                .iter()
                .map(|d| d.as_integer().unwrap() as u64)
                .collect();
            (
                name.clone(),
                v["dtype"].as_str().unwrap().to_string(),
                shape,
            )
        })
        .collect()
}

fn shipped_checkpoints() -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(sup::repo().join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
        .collect();
    files.sort();
    files
}

#[test]
fn every_shipped_checkpoint_loads_with_python_safetensors() {
    let Some(python) = sup::python(&["safetensors", "numpy"]) else {
        return;
    };
    let v = script(&python, &["safetensors", "checkpoints"]);
    let report = v["safetensors"].as_object().unwrap();
    let files = shipped_checkpoints();
    for must in ["vae_tiny.safetensors", "wm_tiny.safetensors"] {
        assert!(files.iter().any(|f| f.ends_with(must)), "{must}: {files:?}");
    }
    assert_eq!(report.len(), files.len(), "{report:?}");
    for f in &files {
        let name = f.file_name().unwrap().to_str().unwrap();
        let sums = checksums(&f.with_extension("toml"));
        let r = &report[name];
        assert_eq!(r["tensors"], sums.len(), "{name}");
        let params: u64 = sums.iter().map(|(_, _, s)| s.iter().product::<u64>()).sum();
        assert_eq!(r["parameters"], params, "{name}");
    }
    eprintln!("python safetensors read {} checkpoints", files.len());
}

#[test]
fn the_readme_numpy_lines_load_the_vae() {
    let Some(python) = sup::python(&["safetensors", "numpy"]) else {
        return;
    };
    let v = script(
        &python,
        &["snippet", "checkpoints/README.md", "safetensors.numpy"],
    );
    let sums = checksums(&sup::repo().join("checkpoints/vae_tiny.toml"));
    let (_, dtype, shape) = sums
        .iter()
        .find(|(n, _, _)| n == "decoder.conv_in.weight")
        .unwrap();
    assert_eq!(dtype, "F32");
    let shape: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let expected = format!("{} ({})", sums.len(), shape.join(", "));
    assert_eq!(v["stdout"].as_str().unwrap().trim(), expected);
}

/// `sonotwin run SCENARIO --trials N --out DIR/OUT`: the results file the binary writes.
fn run_campaign(dir: &Path, scenario: &Path, trials: &str, out: &str) -> PathBuf {
    let path = dir.join(out);
    let run = sup::sonotwin()
        .args(["run", scenario.to_str().unwrap(), "--trials", trials])
        .args(["--out", path.to_str().unwrap(), "--quiet"])
        .current_dir(sup::repo())
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    path
}

fn write_json(path: &Path, v: &Value) -> String {
    std::fs::write(path, serde_json::to_string_pretty(v).unwrap()).unwrap();
    path.to_str().unwrap().to_string()
}

#[test]
fn results_of_sonotwin_run_validate_against_the_json_schema() {
    let Some(python) = sup::python(&["jsonschema"]) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("tiny.toml");
    std::fs::write(
        &scenario,
        "name = \"tiny\"\ntask = \"carotid\"\ntrials = 2\nseed = 5\nsubjects = \"test\"\n\
         policy = { kind = \"expert\" }\n\n[episode]\nmax_time_s = 1.5\n",
    )
    .unwrap();
    let tiny = run_campaign(dir.path(), &scenario, "2", "tiny.json");
    // A fault campaign: injected F/T faults and what the monitor made of them in every record.
    let faults = run_campaign(
        dir.path(),
        &sup::repo().join("scenarios/safety_ft.toml"),
        "2",
        "faults.json",
    );
    let results: Value = serde_json::from_str(&std::fs::read_to_string(&tiny).unwrap()).unwrap();
    assert_eq!(results["trials"].as_array().unwrap().len(), 2);
    assert_eq!(results["schema_version"], 1, "the writer names its schema");

    // Valid variants the format allows: a partial run, a file that names its schema version,
    // a file written before `partial` and `schema_version` existed.
    let mut partial = results.clone();
    partial["partial"] = serde_json::json!({
        "trials_requested": 4, "trials_finished": 2, "reason": "interrupted by a signal"
    });
    let mut versioned = results.clone();
    versioned["schema_version"] = 1.into();
    let mut older = results.clone();
    older.as_object_mut().unwrap().remove("partial");
    older.as_object_mut().unwrap().remove("schema_version");
    older.as_object_mut().unwrap().remove("scenario_hash");
    for t in older["trials"].as_array_mut().unwrap() {
        t.as_object_mut().unwrap().remove("sim_time_s");
    }
    // A shard's part file (`run --shard 1/2`).
    assert!(
        results["scenario_hash"].is_string(),
        "the writer names its scenario"
    );
    let mut sharded = results.clone();
    sharded["shard"] = serde_json::json!({
        "index": 1, "count": 2, "trials_total": 4, "first_trial": 2, "end_trial": 4,
        "scenario_file": "scenarios/tiny.toml"
    });

    // Invalid ones the schema must refuse.
    let mut no_trials = results.clone();
    no_trials.as_object_mut().unwrap().remove("trials");
    let mut bad_end = results.clone();
    bad_end["trials"][0]["outcome"]["end"] = serde_json::json!({"kind": "exploded"});
    let mut bad_partial = results.clone();
    bad_partial["partial"] = serde_json::json!({"trials_requested": "4"});
    let mut extra_key = results.clone();
    extra_key["sucess_rate"] = 1.0.into();
    let mut bad_hash = results.clone();
    bad_hash["scenario_hash"] = "not-a-sha256".into();
    let mut bad_shard = sharded.clone();
    bad_shard["shard"]["count"] = 0.into();
    let mut bad_axes = results.clone();
    bad_axes["trials"][0]["outcome"]["axis_counts"] = serde_json::json!([1, 2, 3]);

    let d = dir.path();
    let files = vec![
        tiny.to_str().unwrap().to_string(),
        faults.to_str().unwrap().to_string(),
        write_json(&d.join("partial.json"), &partial),
        write_json(&d.join("versioned.json"), &versioned),
        write_json(&d.join("older.json"), &older),
        write_json(&d.join("sharded.json"), &sharded),
        write_json(&d.join("bad_hash.invalid.json"), &bad_hash),
        write_json(&d.join("bad_shard.invalid.json"), &bad_shard),
        write_json(&d.join("no_trials.invalid.json"), &no_trials),
        write_json(&d.join("bad_end.invalid.json"), &bad_end),
        write_json(&d.join("bad_partial.invalid.json"), &bad_partial),
        write_json(&d.join("extra_key.invalid.json"), &extra_key),
        write_json(&d.join("bad_axes.invalid.json"), &bad_axes),
    ];
    let mut args = vec!["schema", SCHEMA];
    args.extend(files.iter().map(String::as_str));
    let v = script(&python, &args);
    eprintln!("{} {}", v["validator"], v["jsonschema"]);
    let checked = v["files"].as_object().unwrap();
    assert_eq!(checked.len(), files.len());
    for (name, r) in checked {
        assert_eq!(
            r["valid"].as_bool().unwrap(),
            !name.ends_with(".invalid.json"),
            "{name}: {r}"
        );
    }
    let faults: Value = serde_json::from_str(&std::fs::read_to_string(&faults).unwrap()).unwrap();
    assert!(
        faults["trials"]
            .as_array()
            .unwrap()
            .iter()
            .any(|t| !t["safety"]["faults"].as_array().unwrap().is_empty()),
        "the fault campaign's records carry fault outcomes for the schema to check"
    );
}

#[test]
fn the_dataset_numpy_snippet_reads_a_generated_dataset() {
    let Some(python) = sup::python(&["numpy"]) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let gen = sup::sonotwin()
        .args(["dataset", "generate", "--out", root.to_str().unwrap()])
        .args(["--trajectories-per-group", "1", "--seconds", "2"])
        .args(["--frame-rate-hz", "5", "--image-px", "32", "--quiet"])
        .current_dir(sup::repo())
        .output()
        .unwrap();
    assert!(
        gen.status.success(),
        "{}",
        String::from_utf8_lossy(&gen.stderr)
    );
    let manifest: toml::Table =
        toml::from_str(&std::fs::read_to_string(root.join("dataset.toml")).unwrap()).unwrap();
    let ids: Vec<&str> = manifest["trajectories"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(ids.len(), 3);
    for id in ids {
        let v = script(
            &python,
            &[
                "snippet",
                "worldmodel/src/data/mod.rs",
                "np.genfromtxt",
                root.to_str().unwrap(),
                id,
            ],
        );
        let n = v["meta"]["frame_count"].as_u64().unwrap();
        assert!(n > 0, "{id}: {v}");
        assert_eq!(v["meta"]["id"], id);
        assert_eq!(v["frames"]["dtype"], "uint8", "{id}");
        assert_eq!(v["frames"]["shape"], serde_json::json!([n, 32, 32]), "{id}");
        assert_eq!(v["xyz"]["shape"], serde_json::json!([n, 3]), "{id}");
        assert_eq!(v["quat_xyzw"]["shape"], serde_json::json!([n, 4]), "{id}");
        assert!(v["max_quat_norm_error"].as_f64().unwrap() < 1e-3, "{id}");
        assert_eq!(v["t_strictly_increasing"], true, "{id}");
    }
}
