//! Issue 17 item 5: corrupt weights must not load. Real shipped checkpoints, copied to a temporary
//! folder and damaged there (NaN, inf, one flipped byte), go through the real loaders; every
//! shipped checkpoint carries checksums that verify.

use std::path::{Path, PathBuf};

use tch::{Device, Kind, Tensor};
use worldmodel::checkpoint::{
    checkpoint_paths, checksums_toml, read_tensors, write_tensors, CheckpointError,
};
use worldmodel::policy::{PolicyError, PolicyModel};
use worldmodel::vae::VaeModel;
use worldmodel::visual::{VisualError, VisualModel};
use worldmodel::world_model::WorldModel;

/// Marks the start of the table `write_config` appends (see `checksums_toml`).
const SUMS_START: &str = "\n\n# SHA-256 of each tensor";

fn shipped_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../checkpoints")
}

/// Copies `checkpoints/<name>.{safetensors,toml}` into `dir`; returns the copy's stem.
fn copy_shipped(name: &str, dir: &Path) -> PathBuf {
    let (w, c) = checkpoint_paths(&shipped_dir().join(name));
    let stem = dir.join(name);
    let (w2, c2) = checkpoint_paths(&stem);
    std::fs::copy(w, w2).unwrap();
    std::fs::copy(c, c2).unwrap();
    stem
}

/// The config text without its checksums table: a checkpoint written before checksums existed.
fn config_without_sums(config: &Path) -> String {
    let text = std::fs::read_to_string(config).unwrap();
    match text.find(SUMS_START) {
        Some(i) => text[..i + 1].to_string(),
        None => text,
    }
}

/// What `write_config` writes after the weights changed: the same config, fresh sums (the case of
/// a run that diverged and was saved as usual).
fn resum(stem: &Path) {
    let (w, c) = checkpoint_paths(stem);
    let text = config_without_sums(&c) + &checksums_toml(&w).unwrap();
    std::fs::write(c, text).unwrap();
}

fn drop_sums(stem: &Path) {
    let (_, c) = checkpoint_paths(stem);
    let text = config_without_sums(&c);
    std::fs::write(c, text).unwrap();
}

/// Sets element `index` of tensor `name` of the copy's weights to `value` and rewrites the file.
fn poke(stem: &Path, name: &str, index: usize, value: f32) {
    let (w, _) = checkpoint_paths(stem);
    drop_sums(stem); // read the copy unverified; the caller decides what the TOML says after
    let mut named = read_tensors(&w).unwrap();
    let (_, t) = named.iter_mut().find(|(n, _)| n == name).unwrap();
    assert_eq!(t.kind(), Kind::Float, "{name}");
    let mut v: Vec<f32> = Vec::try_from(&t.view([-1])).unwrap();
    v[index] = value;
    *t = Tensor::from_slice(&v).view(t.size().as_slice());
    write_tensors(&w, &named).unwrap();
}

fn visual_err(e: VisualError) -> CheckpointError {
    match e {
        VisualError::Files(c) => c,
        other => panic!("not a checkpoint error: {other}"),
    }
}

fn policy_err(e: PolicyError) -> CheckpointError {
    match e {
        PolicyError::Files(c) => c,
        other => panic!("not a checkpoint error: {other}"),
    }
}

#[test]
fn nan_weight_is_refused_naming_file_and_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let stem = copy_shipped("visual_carotid", dir.path());
    poke(&stem, "net.axis.weight", 5, f32::NAN);
    resum(&stem); // the sums agree: only the values are wrong
    let e = visual_err(
        VisualModel::load(&stem, Device::Cpu)
            .err()
            .expect("NaN loaded"),
    );
    let (w, _) = checkpoint_paths(&stem);
    assert_eq!(
        e.to_string(),
        format!("{}: tensor `net.axis.weight` has 1 NaN value", w.display())
    );
    assert!(matches!(
        e,
        CheckpointError::NonFinite {
            nan: 1,
            inf: 0,
            others: 0,
            ..
        }
    ));
}

#[test]
fn nan_weight_in_a_checkpoint_without_checksums_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let stem = copy_shipped("visual_carotid", dir.path());
    poke(&stem, "net.axis.bias", 0, f32::NAN);
    drop_sums(&stem);
    let e = visual_err(
        VisualModel::load(&stem, Device::Cpu)
            .err()
            .expect("NaN loaded"),
    );
    assert!(
        e.to_string()
            .ends_with("visual_carotid.safetensors: tensor `net.axis.bias` has 1 NaN value"),
        "{e}"
    );
}

#[test]
fn inf_weight_is_refused_naming_the_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let stem = copy_shipped("policy_carotid", dir.path());
    poke(&stem, "net.axis_head.weight", 3, f32::INFINITY);
    resum(&stem);
    let e = policy_err(
        PolicyModel::load(&stem, Device::Cpu)
            .err()
            .expect("inf loaded"),
    );
    assert!(
        e.to_string().ends_with(
            "policy_carotid.safetensors: tensor `net.axis_head.weight` has 1 infinite value"
        ),
        "{e}"
    );
}

#[test]
fn inf_in_the_goal_bank_is_refused() {
    // The goal bank is not a variable: the policy loader takes it out before `copy_into`.
    let dir = tempfile::tempdir().unwrap();
    let stem = copy_shipped("policy_carotid", dir.path());
    poke(&stem, "goal_bank.samples", 0, f32::NEG_INFINITY);
    drop_sums(&stem);
    let e = policy_err(
        PolicyModel::load(&stem, Device::Cpu)
            .err()
            .expect("inf loaded"),
    );
    assert!(
        e.to_string()
            .contains("tensor `goal_bank.samples` has 1 infinite value"),
        "{e}"
    );
}

/// (name, absolute byte range in the file) of every tensor, from the safetensors header.
fn tensor_ranges(bytes: &[u8]) -> Vec<(String, usize, usize)> {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let mut out: Vec<(String, usize, usize)> = header
        .iter()
        .filter(|(k, _)| *k != "__metadata__")
        .map(|(k, v)| {
            let off = v["data_offsets"].as_array().unwrap();
            let a = off[0].as_u64().unwrap() as usize;
            let b = off[1].as_u64().unwrap() as usize;
            (k.clone(), 8 + n + a, 8 + n + b)
        })
        .collect();
    out.sort();
    out
}

#[test]
fn a_flipped_bit_is_refused_by_checksum_naming_the_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let stem = copy_shipped("policy_carotid", dir.path());
    let (w, c) = checkpoint_paths(&stem);
    let mut bytes = std::fs::read(&w).unwrap();
    let (name, a, b) = tensor_ranges(&bytes)
        .into_iter()
        .max_by_key(|(_, a, b)| b - a)
        .unwrap();
    // The lowest mantissa byte of an f32 in the middle of the largest tensor: the value stays
    // finite and nearly the same, so only the checksum can tell.
    let at = a + ((b - a) / 2) / 4 * 4;
    bytes[at] ^= 0x01;
    std::fs::write(&w, &bytes).unwrap();
    let e = policy_err(
        PolicyModel::load(&stem, Device::Cpu)
            .err()
            .expect("flip loaded"),
    );
    assert_eq!(
        e.to_string(),
        format!(
            "{}: checksum mismatch for tensor `{name}` (sums in {}): the file is corrupt or was \
             changed after it was written",
            w.display(),
            c.display()
        )
    );
    match e {
        CheckpointError::ChecksumMismatch { tensor, others, .. } => {
            assert_eq!((tensor, others), (name, 0))
        }
        other => panic!("{other}"),
    }
}

#[test]
fn a_checkpoint_without_checksums_still_loads() {
    let dir = tempfile::tempdir().unwrap();
    let stem = copy_shipped("visual_carotid", dir.path());
    drop_sums(&stem);
    VisualModel::load(&stem, Device::Cpu).expect("an old checkpoint loads, with a warning");
}

/// The kind a checkpoint TOML declares (`kind`, or `model.kind` for the world model).
fn kind_of(config: &Path) -> String {
    let t: toml::Table = toml::from_str(&std::fs::read_to_string(config).unwrap()).unwrap();
    let k = t
        .get("kind")
        .or_else(|| t.get("model").and_then(|m| m.get("kind")))
        .and_then(|k| k.as_str())
        .unwrap_or_else(|| panic!("{}: no kind", config.display()));
    k.to_string()
}

fn shipped_checkpoints() -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(shipped_dir())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
        .collect();
    out.sort();
    out
}

#[test]
fn every_shipped_checkpoint_has_checksums_that_verify() {
    let shipped = shipped_checkpoints();
    assert!(shipped.len() >= 17, "{shipped:?}");
    for w in shipped {
        let (_, c) = checkpoint_paths(&w);
        let text = std::fs::read_to_string(&c).unwrap_or_else(|e| panic!("{}: {e}", c.display()));
        // The table is exactly what this build computes from the file's bytes.
        let sums = checksums_toml(&w).unwrap();
        assert!(
            text.ends_with(&sums),
            "{}: no [checksums] table matching {} (run the ignored test \
             add_checksums_to_shipped_checkpoints after replacing weights)",
            c.display(),
            w.display()
        );
        read_tensors(&w).unwrap_or_else(|e| panic!("{e}"));
        // And each loads through its own loader (whose config refuses unknown fields).
        let loaded = match kind_of(&c).as_str() {
            "vae" => VaeModel::load(&w, Device::Cpu)
                .map(|_| ())
                .map_err(|e| e.to_string()),
            "world_model" => WorldModel::load(&w, Device::Cpu)
                .map(|_| ())
                .map_err(|e| e.to_string()),
            "policy" => PolicyModel::load(&w, Device::Cpu)
                .map(|_| ())
                .map_err(|e| e.to_string()),
            "visual_policy" => VisualModel::load(&w, Device::Cpu)
                .map(|_| ())
                .map_err(|e| e.to_string()),
            other => panic!("{}: unknown kind {other}", c.display()),
        };
        loaded.unwrap_or_else(|e| panic!("{}: {e}", w.display()));
    }
}

#[test]
fn write_then_load_round_trips_with_checksums() {
    let dir = tempfile::tempdir().unwrap();
    let (shipped_w, _) = checkpoint_paths(&shipped_dir().join("visual_carotid"));
    let model = VisualModel::load(&shipped_w, Device::Cpu).unwrap();
    let stem = dir.path().join("again");
    model.save(&stem).unwrap();
    let (w, c) = checkpoint_paths(&stem);
    assert!(std::fs::read_to_string(&c)
        .unwrap()
        .contains("\n[checksums]\n"));
    VisualModel::load(&stem, Device::Cpu).unwrap();
    let a = read_tensors(&shipped_w).unwrap();
    let b = read_tensors(&w).unwrap();
    assert_eq!(a.len(), b.len());
    for ((na, ta), (nb, tb)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        assert!(ta.equal(tb), "{na} differs");
    }
}
