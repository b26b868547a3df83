//! Integrity of checkpoint weights: a SHA-256 sum per tensor in the checkpoint's TOML, checked
//! before any weight is used, and a check that every floating-point weight is finite.
//!
//! Why (issue 17): a weight file with a flipped bit, or one saved from a run that diverged to
//! NaN/inf, has the right names and shapes, so it passed every check `copy_into` makes; the policy
//! then answered the same axis on every frame and drove the probe to the workspace stop. The sums
//! catch changed bytes (and name the tensor, so one knows what broke), the finite check catches
//! weights that were bad when they were written and old checkpoints without sums.
//!
//! The sum of one tensor is SHA-256 over, in this order (so that PyTorch can reproduce it, see
//! `checkpoints/README.md`):
//! 1. the name's length in bytes as u64 little endian, then the name (UTF-8);
//! 2. the dtype's length as u64 little endian, then the dtype as the safetensors header spells it
//!    (`F32`, `F16`, `BF16`, `U8`, ...);
//! 3. the number of dimensions as u64 little endian, then each dimension as u64 little endian;
//! 4. the tensor's bytes exactly as they lie in the file's data section.
//!
//! Length prefixes make the encoding unambiguous: no two (name, dtype, shape, data) give the same
//! byte stream. The sums live in the TOML's last table, `[checksums]`, one line per tensor:
//! `"name" = { dtype = "F32", shape = [16, 1, 3, 3], sha256 = "<64 hex digits>" }`. The dtype and
//! shape are there so that a file with other names or shapes (a different model, a PyTorch
//! export dropped over the weights) is reported as such, listing what is missing, extra or
//! reshaped, and only a change of the bytes themselves as a checksum mismatch.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use safetensors::SafeTensors;
use sha2::{Digest, Sha256};
use tch::{Kind, Tensor};

use super::CheckpointError;

/// The TOML table that holds the sums.
pub(super) const TABLE: &str = "checksums";
/// The keys of one entry.
const KEYS: [&str; 3] = ["dtype", "shape", "sha256"];

/// What the TOML recorded for one tensor when the checkpoint was written.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(super) struct Recorded {
    pub dtype: String,
    pub shape: Vec<usize>,
    pub sha256: String,
}

/// The hex SHA-256 of one tensor (see the module docs for what goes in).
pub fn tensor_digest(name: &str, dtype: &str, shape: &[usize], data: &[u8]) -> String {
    let mut h = Sha256::new();
    h.update((name.len() as u64).to_le_bytes());
    h.update(name.as_bytes());
    h.update((dtype.len() as u64).to_le_bytes());
    h.update(dtype.as_bytes());
    h.update((shape.len() as u64).to_le_bytes());
    for d in shape {
        h.update((*d as u64).to_le_bytes());
    }
    h.update(data);
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// The dtype as the safetensors header spells it (`Dtype`'s variant names are those strings).
fn dtype_name(d: safetensors::Dtype) -> String {
    format!("{d:?}")
}

/// The record of every tensor of a parsed safetensors file, by name.
pub(super) fn records(st: &SafeTensors<'_>) -> BTreeMap<String, Recorded> {
    st.iter()
        .map(|(name, v)| {
            let dtype = dtype_name(v.dtype());
            let sha256 = tensor_digest(name, &dtype, v.shape(), v.data());
            let shape = v.shape().to_vec();
            let r = Recorded {
                dtype,
                shape,
                sha256,
            };
            (name.to_string(), r)
        })
        .collect()
}

/// Parses a safetensors file's bytes, the error naming the file.
pub(super) fn parse<'a>(path: &Path, bytes: &'a [u8]) -> Result<SafeTensors<'a>, CheckpointError> {
    SafeTensors::deserialize(bytes).map_err(|e| CheckpointError::Safetensors {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// The `[checksums]` table for the weights file at `weights`, as TOML text to append to
/// its config (starting with a blank line, ending with a newline). Used by `write_config` for
/// every checkpoint it writes, and once to add sums to the shipped checkpoints without touching
/// their weights.
pub fn checksums_toml(weights: &Path) -> Result<String, CheckpointError> {
    let bytes = std::fs::read(weights).map_err(|source| CheckpointError::Io {
        path: weights.to_path_buf(),
        source,
    })?;
    let st = parse(weights, &bytes)?;
    let mut out = String::from(
        "\n# SHA-256 of each tensor's name, dtype, shape and data in the .safetensors file, checked\n\
         # on load (checkpoints/README.md). Remove this table after replacing the weights.\n",
    );
    out.push_str(&format!("[{TABLE}]\n"));
    for (name, r) in records(&st) {
        // A TOML basic string is a valid (quoted) key, whatever the name holds.
        let shape: Vec<String> = r.shape.iter().map(|d| d.to_string()).collect();
        out.push_str(&format!(
            "{} = {{ dtype = {}, shape = [{}], sha256 = \"{}\" }}\n",
            toml::Value::String(name),
            toml::Value::String(r.dtype),
            shape.join(", "),
            r.sha256
        ));
    }
    Ok(out)
}

/// What the config next to a weights file says about its sums.
pub(super) enum Expected {
    /// No config next to the file: not a checkpoint of ours (a dataset, a latent cache, raw
    /// training weights, a PyTorch export). Nothing to verify.
    NotACheckpoint,
    /// A config without `[checksums]`: written before sums existed.
    NoChecksums,
    /// What was recorded, by tensor name.
    Sums(BTreeMap<String, Recorded>),
}

/// Reads the sums recorded in `config` (the TOML next to the weights at `weights`).
pub(super) fn expected(weights: &Path, config: &Path) -> Result<Expected, CheckpointError> {
    if !config.is_file() {
        return Ok(Expected::NotACheckpoint);
    }
    let text = std::fs::read_to_string(config).map_err(|source| CheckpointError::Io {
        path: config.to_path_buf(),
        source,
    })?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| CheckpointError::Toml {
        path: config.to_path_buf(),
        message: e.to_string(),
    })?;
    let Some(section) = table.get(TABLE) else {
        return Ok(Expected::NoChecksums);
    };
    let bad = |message: String| CheckpointError::Checksums {
        path: weights.to_path_buf(),
        config: config.to_path_buf(),
        message,
    };
    let Some(section) = section.as_table() else {
        return Err(bad(format!("`{TABLE}` is not a table")));
    };
    let mut out = BTreeMap::new();
    for (name, v) in section {
        // Anything unexpected is refused rather than skipped: skipping would load unverified
        // weights from a file that says it can be verified.
        let entry = |what: &str| bad(format!("`{TABLE}.\"{name}\"`: {what}, found {v}"));
        let want = "expected { dtype = \"..\", shape = [..], sha256 = \"<64 hex digits>\" }";
        let Some(t) = v.as_table() else {
            return Err(entry(want));
        };
        if let Some(k) = t.keys().find(|k| !KEYS.contains(&k.as_str())) {
            return Err(entry(&format!("unknown key `{k}` ({want})")));
        }
        let dtype = t.get("dtype").and_then(|d| d.as_str());
        let shape = t.get("shape").and_then(|s| s.as_array()).and_then(|a| {
            a.iter()
                .map(|d| d.as_integer().and_then(|d| usize::try_from(d).ok()))
                .collect::<Option<Vec<usize>>>()
        });
        let sha256 = t
            .get("sha256")
            .and_then(|h| h.as_str())
            .filter(|h| h.len() == 64 && h.bytes().all(|b| b.is_ascii_hexdigit()));
        let (Some(dtype), Some(shape), Some(sha256)) = (dtype, shape, sha256) else {
            return Err(entry(want));
        };
        let r = Recorded {
            dtype: dtype.to_string(),
            shape,
            sha256: sha256.to_ascii_lowercase(),
        };
        out.insert(name.clone(), r);
    }
    Ok(Expected::Sums(out))
}

/// Checks every tensor of `st` against what was recorded: first the same names and shapes (else
/// [`CheckpointError::Layout`], listing the differences as a model mismatch does), then the same
/// dtype and bytes (else [`CheckpointError::ChecksumMismatch`]).
pub(super) fn verify(
    weights: &Path,
    config: &Path,
    st: &SafeTensors<'_>,
    recorded: &BTreeMap<String, Recorded>,
) -> Result<(), CheckpointError> {
    let got = records(st);
    let dims = |s: &[usize]| s.iter().map(|&d| d as i64).collect::<Vec<i64>>();
    let missing: Vec<String> = recorded
        .keys()
        .filter(|n| !got.contains_key(*n))
        .cloned()
        .collect();
    let unexpected: Vec<String> = got
        .keys()
        .filter(|n| !recorded.contains_key(*n))
        .cloned()
        .collect();
    let wrong_shape: Vec<(String, Vec<i64>, Vec<i64>)> = got
        .iter()
        .filter_map(|(n, g)| {
            let r = recorded.get(n)?;
            (r.shape != g.shape).then(|| (n.clone(), dims(&r.shape), dims(&g.shape)))
        })
        .collect();
    if !(missing.is_empty() && unexpected.is_empty() && wrong_shape.is_empty()) {
        return Err(CheckpointError::Layout {
            path: weights.to_path_buf(),
            config: config.to_path_buf(),
            diff: Box::new(super::LayoutDiff {
                missing,
                unexpected,
                wrong_shape,
            }),
        });
    }
    let differ: Vec<String> = got
        .iter()
        .filter(|(n, g)| recorded.get(*n) != Some(*g))
        .map(|(n, _)| n.clone())
        .collect();
    if let Some((first, others)) = differ.split_first() {
        return Err(CheckpointError::ChecksumMismatch {
            path: weights.to_path_buf(),
            config: config.to_path_buf(),
            tensor: first.clone(),
            others: others.len(),
        });
    }
    Ok(())
}

/// Warns once per weights file per process that it was loaded without sums (a campaign loads the
/// same policy for every trial; one line is enough).
pub(super) fn warn_unverified(weights: &Path, config: &Path) {
    static WARNED: OnceLock<Mutex<HashSet<PathBuf>>> = OnceLock::new();
    let first = WARNED
        .get_or_init(Default::default)
        .lock()
        .map(|mut set| set.insert(weights.to_path_buf()))
        .unwrap_or(true);
    if first {
        tracing::warn!(
            "{}: no [{TABLE}] table in {}: the weights are loaded unverified (checked only for \
             NaN/inf); re-save the checkpoint to add checksums",
            weights.display(),
            config.display()
        );
    }
}

/// " (and N more)" for N > 0.
pub(super) fn and_more(n: usize) -> String {
    if n == 0 {
        String::new()
    } else {
        format!(" (and {n} more)")
    }
}

/// "3 NaN values", "1 infinite value", "2 NaN and 5 infinite values".
pub(super) fn describe_non_finite(nan: i64, inf: i64) -> String {
    let plural = |n: i64| if n == 1 { "value" } else { "values" };
    match (nan, inf) {
        (n, 0) => format!("{n} NaN {}", plural(n)),
        (0, i) => format!("{i} infinite {}", plural(i)),
        (n, i) => format!("{n} NaN and {i} infinite {}", plural(i)),
    }
}

/// Refuses NaN and ±inf in any floating-point tensor of `named`, naming the first such tensor
/// (in the order given) and counting the others. Integer and bool tensors cannot hold either.
pub(super) fn check_finite<'a>(
    path: &Path,
    named: impl IntoIterator<Item = (&'a str, &'a Tensor)>,
) -> Result<(), CheckpointError> {
    let mut bad: Vec<(String, i64, i64)> = Vec::new();
    for (name, t) in named {
        if !matches!(
            t.kind(),
            Kind::Half | Kind::BFloat16 | Kind::Float | Kind::Double
        ) {
            continue;
        }
        let nan = t.f_isnan()?.f_sum(Kind::Int64)?.f_int64_value(&[])?;
        let inf = t.f_isinf()?.f_sum(Kind::Int64)?.f_int64_value(&[])?;
        if nan > 0 || inf > 0 {
            bad.push((name.to_string(), nan, inf));
        }
    }
    match bad.split_first() {
        None => Ok(()),
        Some(((tensor, nan, inf), others)) => Err(CheckpointError::NonFinite {
            path: path.to_path_buf(),
            tensor: tensor.clone(),
            nan: *nan,
            inf: *inf,
            others: others.len(),
        }),
    }
}

/// `text` with the `[checksums...]` tables blanked out (lines kept, so a parse error elsewhere
/// keeps its line number), for configs read into structs that refuse unknown fields. A table
/// written some other way (dotted keys, inline) stays; the caller removes it from the parsed
/// value instead.
pub(super) fn blank_checksum_tables(text: &str) -> String {
    let mut inside = false;
    let mut out = String::with_capacity(text.len());
    for line in text.split_inclusive('\n') {
        let t = line.trim_start();
        if t.starts_with('[') {
            let header = t.trim_start_matches('[').trim_start();
            inside = header
                .strip_prefix(TABLE)
                .is_some_and(|rest| rest.trim_start().starts_with([']', '.']));
        }
        if inside {
            if line.ends_with('\n') {
                out.push('\n');
            }
        } else {
            out.push_str(line);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digest_covers_name_dtype_shape_and_data() {
        let base = tensor_digest("a", "F32", &[2], &[0; 8]);
        assert_eq!(base.len(), 64);
        assert_ne!(base, tensor_digest("b", "F32", &[2], &[0; 8]));
        assert_ne!(base, tensor_digest("a", "I32", &[2], &[0; 8]));
        assert_ne!(base, tensor_digest("a", "F32", &[1, 2], &[0; 8]));
        assert_ne!(
            base,
            tensor_digest("a", "F32", &[2], &[0, 0, 0, 0, 0, 0, 0, 1])
        );
        // Known answer, so a change of the encoding cannot go unnoticed (the README's Python
        // recipe gives the same hex).
        assert_eq!(
            tensor_digest("w", "F32", &[1], &1.0f32.to_le_bytes()),
            "49edad58a2cfec4b3dd50ec78b2b9c42f88096551ccbf0c719a2cb166cc513ab"
        );
    }

    #[test]
    fn blanking_keeps_lines_and_other_tables() {
        let text =
            "kind = \"x\"\n[a]\nb = 1\n\n[checksums.sha256]\n\"a.w\" = \"00\"\n[ after ]\nc = 2\n";
        let out = blank_checksum_tables(text);
        assert_eq!(out.lines().count(), text.lines().count());
        assert!(!out.contains("a.w"), "{out}");
        assert!(out.contains("[ after ]\nc = 2"), "{out}");
        assert!(out.contains("[a]\nb = 1"), "{out}");
    }

    #[test]
    fn non_finite_counts_read_well() {
        assert_eq!(describe_non_finite(3, 0), "3 NaN values");
        assert_eq!(describe_non_finite(1, 0), "1 NaN value");
        assert_eq!(describe_non_finite(0, 1), "1 infinite value");
        assert_eq!(describe_non_finite(2, 5), "2 NaN and 5 infinite values");
    }
}
