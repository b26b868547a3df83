//! Checkpoints: `<name>.safetensors` (weights) + `<name>.toml` (config).
//!
//! Loading checks every name and shape before copying anything, so a file from another model or
//! an older layout is refused with the list of parameters that are missing, unexpected or of the
//! wrong shape, instead of tch's first-name-not-found. Files written by PyTorch
//! (`safetensors.torch.save_file(model.state_dict(), ...)`) load as long as the names are the
//! documented ones (see `vae.rs` and `cdit.rs`); f16/bf16/f64 tensors are converted to the
//! variable's kind.
//!
//! Values are checked too (issue 17: a bit-flipped or NaN checkpoint loaded silently and drove
//! the probe to the workspace stop). [`write_config`] records a SHA-256 sum of every tensor of
//! the weights file next to the config in a `[checksums]` table; [`read_tensors`] verifies
//! them before any tensor is built and refuses NaN/inf weights, naming the file and the tensor;
//! [`copy_into`] refuses NaN/inf in whatever it copies (PyTorch exports, raw training weights).
//! A checkpoint whose TOML has no `[checksums]` table (written before this) still loads, with a
//! warning, after the NaN/inf check. The encoding is in [`integrity`]'s docs.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::{de::DeserializeOwned, Serialize};
use tch::{nn::VarStore, Kind, Tensor};

pub mod integrity;
pub use integrity::{checksums_toml, tensor_digest};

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
    /// A tensor's bytes are not those whose SHA-256 the TOML recorded when it was written.
    #[error("{path}: checksum mismatch for tensor `{tensor}`{} (sums in {config}): the file is corrupt or was changed after it was written", integrity::and_more(*.others))]
    ChecksumMismatch {
        path: PathBuf,
        /// The TOML holding the sums.
        config: PathBuf,
        /// The first mismatching tensor (by name).
        tensor: String,
        /// How many more mismatch.
        others: usize,
    },
    /// The sums table is malformed.
    #[error("{path}: {message} (sums in {config})")]
    Checksums {
        path: PathBuf,
        config: PathBuf,
        message: String,
    },
    /// The file holds other tensor names or shapes than the TOML recorded when the checkpoint was
    /// written (another model's weights, or a PyTorch export put in its place). "model" in the
    /// list is the layout the checkpoint's model had.
    #[error("{path}: the tensors are not those recorded in {config} when it was written (other weights put in its place? then remove its [checksums] table): {}", describe_mismatch(&.diff.missing, &.diff.unexpected, &.diff.wrong_shape))]
    Layout {
        path: PathBuf,
        config: PathBuf,
        /// Boxed: the error stays small enough to return by value everywhere.
        diff: Box<LayoutDiff>,
    },
    /// A floating-point weight is NaN or infinite: a diverged run, or damage in an unverified file.
    #[error("{path}: tensor `{tensor}` has {}{}", integrity::describe_non_finite(*.nan, *.inf), if *.others > 0 { format!(" ({} more tensors are not finite)", .others) } else { String::new() })]
    NonFinite {
        path: PathBuf,
        /// The first non-finite tensor.
        tensor: String,
        nan: i64,
        inf: i64,
        /// How many more tensors hold NaN or inf.
        others: usize,
    },
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
}

/// How a weights file's names and shapes differ from those recorded in its TOML.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LayoutDiff {
    /// Recorded and not in the file.
    pub missing: Vec<String>,
    /// In the file and not recorded.
    pub unexpected: Vec<String>,
    /// (name, recorded shape, file shape).
    pub wrong_shape: Vec<(String, Vec<i64>, Vec<i64>)>,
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

/// All tensors of a safetensors file, on the CPU, sorted by name.
///
/// When the file is a checkpoint (a `<name>.toml` lies next to `<name>.safetensors`), the sums
/// in that TOML are verified before any tensor is built, and NaN/inf weights are refused; a TOML
/// without sums is warned about once and only the NaN/inf check runs. Other files (datasets,
/// latent caches, raw training weights, PyTorch exports) are read as they are: a dataset may hold
/// NaN on purpose, and [`copy_into`] checks whatever becomes a weight.
pub fn read_tensors(path: &Path) -> Result<Vec<(String, Tensor)>, CheckpointError> {
    if !path.is_file() {
        return Err(CheckpointError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such weights file"),
        });
    }
    // One read: the bytes verified are the bytes the tensors are built from.
    let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let st = integrity::parse(path, &bytes)?;
    let (_, config) = checkpoint_paths(path);
    let expected = integrity::expected(path, &config)?;
    match &expected {
        integrity::Expected::Sums(sums) => integrity::verify(path, &config, &st, sums)?,
        integrity::Expected::NoChecksums => integrity::warn_unverified(path, &config),
        integrity::Expected::NotACheckpoint => {}
    }
    let mut out = Vec::with_capacity(st.len());
    for (name, view) in st.iter() {
        let bad = |message: String| CheckpointError::Safetensors {
            path: path.to_path_buf(),
            message: format!("tensor `{name}`: {message}"),
        };
        let kind = tensor_kind(view.dtype())
            .ok_or_else(|| bad(format!("dtype {:?} is not supported", view.dtype())))?;
        let size: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
        let t =
            Tensor::f_from_data_size(view.data(), &size, kind).map_err(|e| bad(e.to_string()))?;
        out.push((name.to_string(), t));
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    if !matches!(expected, integrity::Expected::NotACheckpoint) {
        integrity::check_finite(path, out.iter().map(|(n, t)| (n.as_str(), t)))?;
    }
    Ok(out)
}

/// The libtorch kind of a safetensors dtype (the ones tch reads; fp8 and unsigned wider than a
/// byte have none).
fn tensor_kind(d: safetensors::Dtype) -> Option<Kind> {
    use safetensors::Dtype;
    Some(match d {
        Dtype::BOOL => Kind::Bool,
        Dtype::U8 => Kind::Uint8,
        Dtype::I8 => Kind::Int8,
        Dtype::I16 => Kind::Int16,
        Dtype::I32 => Kind::Int,
        Dtype::I64 => Kind::Int64,
        Dtype::BF16 => Kind::BFloat16,
        Dtype::F16 => Kind::Half,
        Dtype::F32 => Kind::Float,
        Dtype::F64 => Kind::Double,
        _ => return None,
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
/// and finite values (after the conversion to each variable's kind, so an f64 beyond the f32
/// range counts as infinite), and only then copies them in. Every tensor must belong to one
/// store's prefix.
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
    let mut converted = Vec::with_capacity(wanted.len());
    for (name, (_, _, var)) in wanted {
        let src = file[&name].f_to_kind(var.kind())?;
        converted.push((name, src, var));
    }
    integrity::check_finite(path, converted.iter().map(|(n, t, _)| (n.as_str(), t)))?;
    tch::no_grad(|| -> Result<(), CheckpointError> {
        for (_, src, mut var) in converted {
            var.f_copy_(&src.f_to_device(var.device())?)?;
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

/// Writes a checkpoint's TOML. When its weights file (`<name>.safetensors` next to `<name>.toml`)
/// exists, a `[checksums]` table with the sum of each of its tensors is appended, computed
/// from the bytes on disk: write the weights first, then the config (every `save` here does).
pub fn write_config<T: Serialize>(path: &Path, config: &T) -> Result<(), CheckpointError> {
    let mut text = toml::to_string(config).map_err(|e| CheckpointError::Toml {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let (weights, _) = checkpoint_paths(path);
    if weights.is_file() {
        if !text.is_empty() && !text.ends_with('\n') {
            text.push('\n');
        }
        text.push_str(&checksums_toml(&weights)?);
    }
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

/// Reads a checkpoint's TOML into `T`, leaving out the `[checksums]` table (it belongs to the
/// weights, and the configs refuse unknown fields).
pub fn read_config<T: DeserializeOwned>(path: &Path) -> Result<T, CheckpointError> {
    let text = std::fs::read_to_string(path).map_err(|source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let toml_err = |e: &dyn std::fmt::Display| CheckpointError::Toml {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let text = integrity::blank_checksum_tables(&text);
    let mut table: toml::Table = toml::from_str(&text).map_err(|e| toml_err(&e))?;
    if table.remove(integrity::TABLE).is_none() {
        // No sums, or sums blanked above: parse the text, so errors keep their line numbers.
        return toml::from_str(&text).map_err(|e| toml_err(&e));
    }
    // Sums written as dotted keys or inline: drop them from the parsed value.
    T::deserialize(toml::Value::Table(table)).map_err(|e| toml_err(&e))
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

    /// A config struct that refuses unknown fields, as the policy and visual configs do.
    #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Cfg {
        kind: String,
        step: u32,
    }

    fn cfg() -> Cfg {
        Cfg {
            kind: "test".into(),
            step: 3,
        }
    }

    /// Weights, then config, as every `save` does: `m.safetensors` + `m.toml` in `dir`.
    fn save_checkpoint(dir: &Path, vs: &VarStore) -> (PathBuf, PathBuf) {
        let (w, c) = checkpoint_paths(&dir.join("m"));
        save_stores(&[("", vs)], &w).unwrap();
        write_config(&c, &cfg()).unwrap();
        (w, c)
    }

    #[test]
    fn written_configs_carry_checksums_and_still_read() {
        let dir = tempfile::tempdir().unwrap();
        let a = store();
        let (w, c) = save_checkpoint(dir.path(), &a);
        let text = std::fs::read_to_string(&c).unwrap();
        assert!(text.contains("\n[checksums]\n"), "{text}");
        for n in ["a.weight", "a.bias", "pos_embed"] {
            assert!(
                text.contains(&format!("\"{n}\" = {{ dtype = \"F32\"")),
                "{n}: {text}"
            );
        }
        assert!(text.contains("\"pos_embed\" = { dtype = \"F32\", shape = [2, 4], sha256 = \""));
        assert!(text.ends_with(&checksums_toml(&w).unwrap()), "{text}");
        assert_eq!(read_config::<Cfg>(&c).unwrap(), cfg());
        let b = store();
        load_stores(&[("", &b)], &w).unwrap();
        for (n, t) in a.variables() {
            assert!(t.equal(&b.variables()[&n]), "{n} differs");
        }
    }

    #[test]
    fn a_config_without_weights_gets_no_checksums() {
        let dir = tempfile::tempdir().unwrap();
        let c = dir.path().join("dataset.toml");
        write_config(&c, &cfg()).unwrap();
        assert!(!std::fs::read_to_string(&c).unwrap().contains("checksums"));
    }

    #[test]
    fn parse_errors_keep_their_line_numbers_with_checksums() {
        let dir = tempfile::tempdir().unwrap();
        let (_, c) = save_checkpoint(dir.path(), &store());
        let text = std::fs::read_to_string(&c).unwrap();
        std::fs::write(&c, text.replace("step = 3", "step = 3\nstray = 1")).unwrap();
        let msg = read_config::<Cfg>(&c).unwrap_err().to_string();
        assert!(msg.contains("stray") && msg.contains("line 3"), "{msg}");
    }

    #[test]
    fn sums_as_dotted_keys_are_left_out_too() {
        let dir = tempfile::tempdir().unwrap();
        let c = dir.path().join("m.toml");
        std::fs::write(
            &c,
            "kind = \"test\"\nstep = 3\nchecksums.x = { sha256 = \"00\" }\n",
        )
        .unwrap();
        assert_eq!(read_config::<Cfg>(&c).unwrap(), cfg());
    }

    #[test]
    fn weights_changed_after_the_config_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let a = store();
        let (w, _) = save_checkpoint(dir.path(), &a);
        let mut named = named_variables(&[("", &a)]);
        named.push((
            "extra".into(),
            Tensor::zeros([1], (Kind::Float, Device::Cpu)),
        ));
        write_tensors(&w, &named).unwrap();
        let msg = read_tensors(&w).unwrap_err().to_string();
        assert!(msg.contains("not those recorded"), "{msg}");
        assert!(msg.contains("unexpected 1 [extra]"), "{msg}");
        named.retain(|(n, _)| n != "extra" && n != "pos_embed");
        for (n, t) in &mut named {
            if n == "a.bias" {
                *t = t.view([1, 2]);
            }
        }
        write_tensors(&w, &named).unwrap();
        let msg = read_tensors(&w).unwrap_err().to_string();
        assert!(msg.contains("missing 1 [pos_embed]"), "{msg}");
        assert!(msg.contains("a.bias: model [2], file [1, 2]"), "{msg}");
        // Same names and shapes, another dtype: the bytes changed.
        let mut named = named_variables(&[("", &a)]);
        for (n, t) in &mut named {
            if n == "a.bias" {
                *t = t.to_kind(Kind::Double);
            }
        }
        write_tensors(&w, &named).unwrap();
        match read_tensors(&w).unwrap_err() {
            CheckpointError::ChecksumMismatch { tensor, others, .. } => {
                assert_eq!((tensor.as_str(), others), ("a.bias", 0))
            }
            other => panic!("{other}"),
        }
    }

    #[test]
    fn a_malformed_sums_table_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (w, c) = save_checkpoint(dir.path(), &store());
        let text = std::fs::read_to_string(&c).unwrap();
        std::fs::write(&c, text.replace("sha256 = ", "blake3 = ")).unwrap();
        let msg = read_tensors(&w).unwrap_err().to_string();
        assert!(msg.contains("unknown key `blake3`"), "{msg}");
    }

    #[test]
    fn copy_into_refuses_non_finite_weights_of_any_file() {
        // No TOML next to it (a PyTorch export, raw training weights): copy_into still checks.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("export.safetensors");
        let a = store();
        let mut named = named_variables(&[("", &a)]);
        for (n, t) in &mut named {
            if n == "a.weight" {
                *t = Tensor::from_slice(&[1.0f32, f32::NAN, 2.0, f32::NAN, 0.0, 0.0]).view([2, 3]);
            }
        }
        write_tensors(&p, &named).unwrap();
        let b = store();
        let before = b.variables()["pos_embed"].copy();
        let e = load_stores(&[("", &b)], &p).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("{}: tensor `a.weight` has 2 NaN values", p.display())
        );
        // Nothing was copied: the check runs before the first weight is touched.
        assert!(b.variables()["pos_embed"].equal(&before));
    }

    #[test]
    fn f64_beyond_the_f32_range_counts_as_infinite() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("export.safetensors");
        let mut named = named_variables(&[("", &store())]);
        for (n, t) in &mut named {
            *t = t.to_kind(Kind::Double);
            if n == "a.bias" {
                *t = Tensor::from_slice(&[1e300f64, 0.0]);
            }
        }
        write_tensors(&p, &named).unwrap();
        let e = load_stores(&[("", &store())], &p).unwrap_err();
        match e {
            CheckpointError::NonFinite {
                tensor, nan, inf, ..
            } => assert_eq!((tensor.as_str(), nan, inf), ("a.bias", 0, 1)),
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
