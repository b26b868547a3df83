//! Checkpoints: `<name>.safetensors` (weights) + `<name>.toml` (config).
//!
//! Loading checks every name and shape before copying anything, so a file from another model or
//! an older layout is refused with the list of parameters that are missing, unexpected or of the
//! wrong shape, instead of tch's first-name-not-found. Files written by PyTorch
//! (`safetensors.torch.save_file(model.state_dict(), ...)`) load as long as the names are the
//! documented ones (see `vae.rs` and `cdit.rs`); f16/bf16/f64 tensors are converted to the
//! variable's kind.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::{de::DeserializeOwned, Serialize};
use tch::{nn::VarStore, Tensor};

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: cannot read safetensors: {message}")]
    Safetensors { path: PathBuf, message: String },
    #[error("{path}: invalid TOML config: {message}")]
    Toml { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Config { path: PathBuf, message: String },
    #[error("{path}: weights do not match the model: {}", describe_mismatch(.missing, .unexpected, .wrong_shape))]
    Mismatch {
        path: PathBuf,
        /// Parameters the model has and the file lacks.
        missing: Vec<String>,
        /// Tensors in the file the model has no parameter for.
        unexpected: Vec<String>,
        /// (name, model shape, file shape).
        wrong_shape: Vec<(String, Vec<i64>, Vec<i64>)>,
    },
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
}

fn describe_mismatch(
    missing: &[String],
    unexpected: &[String],
    wrong_shape: &[(String, Vec<i64>, Vec<i64>)],
) -> String {
    const SHOW: usize = 8;
    let mut parts = Vec::new();
    let list = |v: &[String]| {
        let mut s = v.iter().take(SHOW).cloned().collect::<Vec<_>>().join(", ");
        if v.len() > SHOW {
            s.push_str(&format!(", ... ({} more)", v.len() - SHOW));
        }
        s
    };
    if !missing.is_empty() {
        parts.push(format!("missing {} [{}]", missing.len(), list(missing)));
    }
    if !unexpected.is_empty() {
        parts.push(format!(
            "unexpected {} [{}]",
            unexpected.len(),
            list(unexpected)
        ));
    }
    if !wrong_shape.is_empty() {
        let s = wrong_shape
            .iter()
            .take(SHOW)
            .map(|(n, want, got)| format!("{n}: model {want:?}, file {got:?}"))
            .collect::<Vec<_>>()
            .join(", ");
        parts.push(format!("wrong shape {} [{s}]", wrong_shape.len()));
    }
    parts.join("; ")
}

/// `dir/name`, `dir/name.safetensors` or `dir/name.toml` -> (weights, config) paths.
pub fn checkpoint_paths(path: &Path) -> (PathBuf, PathBuf) {
    let stem = match path.extension().and_then(|e| e.to_str()) {
        Some("safetensors") | Some("toml") => path.with_extension(""),
        _ => path.to_path_buf(),
    };
    let mut w = stem.clone().into_os_string();
    w.push(".safetensors");
    let mut c = stem.into_os_string();
    c.push(".toml");
    (PathBuf::from(w), PathBuf::from(c))
}

/// All tensors of a safetensors file, on the CPU.
pub fn read_tensors(path: &Path) -> Result<Vec<(String, Tensor)>, CheckpointError> {
    if !path.is_file() {
        return Err(CheckpointError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such weights file"),
        });
    }
    Tensor::read_safetensors(path).map_err(|e| CheckpointError::Safetensors {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Writes named tensors (moved to the CPU, contiguous) as safetensors, creating the folder.
pub fn write_tensors(path: &Path, named: &[(String, Tensor)]) -> Result<(), CheckpointError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| CheckpointError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let cpu: Vec<(String, Tensor)> = named
        .iter()
        .map(|(n, t)| {
            (
                n.clone(),
                t.detach().to_device(tch::Device::Cpu).contiguous(),
            )
        })
        .collect();
    Tensor::write_safetensors(&cpu, path).map_err(|e| CheckpointError::Safetensors {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// The variables of several var stores with a prefix each, sorted by name.
pub fn named_variables(stores: &[(&str, &VarStore)]) -> Vec<(String, Tensor)> {
    let mut out: Vec<(String, Tensor)> = stores
        .iter()
        .flat_map(|(prefix, vs)| {
            vs.variables()
                .into_iter()
                .map(move |(n, t)| (format!("{prefix}{n}"), t))
        })
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

/// Checks that `tensors` holds exactly the parameters of the prefixed `stores` (names and shapes)
/// and only then copies them in. Every tensor must belong to one store's prefix.
pub fn copy_into(
    stores: &[(&str, &VarStore)],
    tensors: Vec<(String, Tensor)>,
    path: &Path,
) -> Result<(), CheckpointError> {
    let mut wanted: BTreeMap<String, (usize, String, Tensor)> = BTreeMap::new();
    for (i, (prefix, vs)) in stores.iter().enumerate() {
        for (n, t) in vs.variables() {
            wanted.insert(format!("{prefix}{n}"), (i, n, t));
        }
    }
    let mut file: HashMap<String, Tensor> = HashMap::new();
    let mut unexpected = Vec::new();
    for (n, t) in tensors {
        if wanted.contains_key(&n) {
            file.insert(n, t);
        } else {
            unexpected.push(n);
        }
    }
    unexpected.sort();
    let mut missing = Vec::new();
    let mut wrong_shape = Vec::new();
    for (name, (_, _, var)) in &wanted {
        match file.get(name) {
            None => missing.push(name.clone()),
            Some(t) if t.size() != var.size() => {
                wrong_shape.push((name.clone(), var.size(), t.size()))
            }
            Some(_) => {}
        }
    }
    if !(missing.is_empty() && unexpected.is_empty() && wrong_shape.is_empty()) {
        return Err(CheckpointError::Mismatch {
            path: path.to_path_buf(),
            missing,
            unexpected,
            wrong_shape,
        });
    }
    tch::no_grad(|| -> Result<(), CheckpointError> {
        for (name, (_, _, mut var)) in wanted {
            let src = &file[&name];
            var.f_copy_(&src.to_kind(var.kind()).to_device(var.device()))?;
        }
        Ok(())
    })
}

/// Saves the prefixed stores' variables to one safetensors file.
pub fn save_stores(stores: &[(&str, &VarStore)], path: &Path) -> Result<(), CheckpointError> {
    write_tensors(path, &named_variables(stores))
}

/// Loads one safetensors file into the prefixed stores (checked; see [`copy_into`]).
pub fn load_stores(stores: &[(&str, &VarStore)], path: &Path) -> Result<(), CheckpointError> {
    let tensors = read_tensors(path)?;
    copy_into(stores, tensors, path)
}

pub fn write_config<T: Serialize>(path: &Path, config: &T) -> Result<(), CheckpointError> {
    let text = toml::to_string(config).map_err(|e| CheckpointError::Toml {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| CheckpointError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    std::fs::write(path, text).map_err(|source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// What is wrong with a checkpoint TOML's `kind` and `version` for a loader of `want_kind`
/// version `want_version` (`None`: nothing).
pub fn kind_version_mismatch(
    kind: &str,
    version: u32,
    want_kind: &str,
    want_version: u32,
) -> Option<String> {
    if kind != want_kind {
        Some(format!("kind = {kind:?}, expected {want_kind:?}"))
    } else if version != want_version {
        Some(format!("version = {version}, expected {want_version}"))
    } else {
        None
    }
}

pub fn read_config<T: DeserializeOwned>(path: &Path) -> Result<T, CheckpointError> {
    let text = std::fs::read_to_string(path).map_err(|source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    toml::from_str(&text).map_err(|e| CheckpointError::Toml {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// FNV-1a over the names, shapes and f32 values of the stores' variables: a stable key for
/// caches that depend on the weights (the latent cache depends on the VAE).
pub fn weights_hash(stores: &[(&str, &VarStore)]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for b in bytes {
            h ^= *b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for (name, t) in named_variables(stores) {
        eat(name.as_bytes());
        for d in t.size() {
            eat(&d.to_le_bytes());
        }
        let flat = t
            .detach()
            .to_device(tch::Device::Cpu)
            .to_kind(tch::Kind::Float)
            .contiguous()
            .view([-1]);
        let v: Vec<f32> = Vec::<f32>::try_from(&flat).unwrap_or_default();
        for x in v {
            eat(&x.to_le_bytes());
        }
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{nn, Device, Kind};

    fn store() -> VarStore {
        let vs = VarStore::new(Device::Cpu);
        let root = vs.root();
        let _ = nn::linear(&root / "a", 3, 2, Default::default());
        let _ = root.var(
            "pos_embed",
            &[2, 4],
            nn::Init::Randn {
                mean: 0.0,
                stdev: 1.0,
            },
        );
        vs
    }

    #[test]
    fn round_trip_is_bit_exact() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.safetensors");
        let a = store();
        save_stores(&[("m.", &a)], &p).unwrap();
        let b = store();
        load_stores(&[("m.", &b)], &p).unwrap();
        for (n, t) in a.variables() {
            let u = &b.variables()[&n];
            assert!(t.equal(u), "{n} differs");
        }
    }

    #[test]
    fn mismatches_name_the_parameter() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.safetensors");
        let named = vec![
            (
                "a.weight".to_string(),
                Tensor::zeros([2, 3], (Kind::Float, Device::Cpu)),
            ),
            (
                "a.bias".to_string(),
                Tensor::zeros([5], (Kind::Float, Device::Cpu)),
            ),
            (
                "extra".to_string(),
                Tensor::zeros([1], (Kind::Float, Device::Cpu)),
            ),
        ];
        write_tensors(&p, &named).unwrap();
        let e = load_stores(&[("", &store())], &p).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("missing 1 [pos_embed]"), "{msg}");
        assert!(msg.contains("unexpected 1 [extra]"), "{msg}");
        assert!(msg.contains("a.bias: model [2], file [5]"), "{msg}");
        match e {
            CheckpointError::Mismatch { missing, .. } => assert_eq!(missing, vec!["pos_embed"]),
            other => panic!("{other}"),
        }
    }

    #[test]
    fn paths_from_any_of_the_three_spellings() {
        for p in ["x/m", "x/m.safetensors", "x/m.toml"] {
            let (w, c) = checkpoint_paths(Path::new(p));
            assert_eq!(w, Path::new("x/m.safetensors"));
            assert_eq!(c, Path::new("x/m.toml"));
        }
    }
}
