//! The two TOML files of a dataset: `dataset.toml` (the manifest) and each trajectory's
//! `meta.toml`. Unknown keys are rejected, so a typo never silently becomes a default.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::error::DataError;

/// The `format` value of every manifest.
pub const FORMAT_NAME: &str = "sonotwin-trajectories";
/// The format version this code reads and writes.
pub const FORMAT_VERSION: u32 = 1;

/// The paper's three trajectory groups.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Group {
    /// Target-directed scans toward the carotid goals.
    Carotid,
    /// Target-directed scans toward the thyroid goals.
    Thyroid,
    /// Random sweeps: less constrained exploration of the neck.
    Random,
}

impl Group {
    pub const ALL: [Group; 3] = [Group::Carotid, Group::Thyroid, Group::Random];

    pub fn name(self) -> &'static str {
        match self {
            Group::Carotid => "carotid",
            Group::Thyroid => "thyroid",
            Group::Random => "random",
        }
    }

    /// Whether the trajectories of this group steer toward goals (and so carry goal arrivals).
    pub fn is_directed(self) -> bool {
        !matches!(self, Group::Random)
    }
}

/// Split by person: a subject's trajectories are all in one split.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Test,
}

impl Split {
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Test => "test",
        }
    }
}

/// Goal `goal` (0-based index into the task's ordered goals) was reached at frame `frame`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalArrival {
    pub goal: usize,
    pub frame: usize,
}

/// `<root>/<id>/meta.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryMeta {
    /// The folder name; letters, digits, `_`, `-` and `.` only.
    pub id: String,
    /// The person (or phantom subject) scanned.
    pub subject: String,
    pub split: Split,
    pub group: Group,
    /// The scanning protocol (`"carotid"`, `"thyroid"`), if any; random sweeps name the region
    /// they started in.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task: Option<String>,
    /// Nominal frame rate (the time stamps in `poses.csv` are what counts).
    pub frame_rate_hz: f64,
    /// Frames are `image_px` x `image_px`.
    pub image_px: usize,
    /// Number of frames (= rows of `poses.csv` = first dimension of `frames.npy`).
    pub frame_count: usize,
    /// Seed that generated the trajectory (0 for real recordings). TOML integers are signed
    /// 64-bit, so seeds above `i64::MAX` are written as a decimal string; both forms are read.
    #[serde(default, with = "seed_serde")]
    pub seed: u64,
    /// Free text: how the trajectory was made (generator command, recording session, ...).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub source: String,
    /// Names of the task's goals in protocol order (goal indices point into this list).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub goal_names: Vec<String>,
    /// Frames where goals were reached, in time order; a goal can appear again when the scan
    /// repeats its protocol.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub goal_arrivals: Vec<GoalArrival>,
}

/// `<root>/dataset.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetManifest {
    /// Always [`FORMAT_NAME`].
    pub format: String,
    /// [`FORMAT_VERSION`].
    pub version: u32,
    /// Every trajectory's frames are `image_px` x `image_px`.
    pub image_px: usize,
    /// Every trajectory's nominal frame rate.
    pub frame_rate_hz: f64,
    /// Free text: how the dataset was made.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub source: String,
    /// Trajectory folder names, in load order.
    pub trajectories: Vec<String>,
}

impl DatasetManifest {
    pub fn new(image_px: usize, frame_rate_hz: f64, trajectories: Vec<String>) -> Self {
        DatasetManifest {
            format: FORMAT_NAME.into(),
            version: FORMAT_VERSION,
            image_px,
            frame_rate_hz,
            source: String::new(),
            trajectories,
        }
    }

    /// Checks everything a manifest can get wrong on its own.
    pub fn validate(&self, path: &Path) -> Result<(), DataError> {
        if self.format != FORMAT_NAME {
            return Err(DataError::field(
                path,
                "format",
                format!("{:?}: expected {FORMAT_NAME:?}", self.format),
            ));
        }
        if self.version != FORMAT_VERSION {
            return Err(DataError::field(
                path,
                "version",
                format!(
                    "{}: this build reads version {FORMAT_VERSION}",
                    self.version
                ),
            ));
        }
        check_image_px(path, self.image_px)?;
        check_rate(path, self.frame_rate_hz)?;
        let mut seen = std::collections::HashSet::new();
        for (i, id) in self.trajectories.iter().enumerate() {
            check_id(path, &format!("trajectories[{i}]"), id)?;
            if !seen.insert(id.as_str()) {
                return Err(DataError::field(
                    path,
                    format!("trajectories[{i}]"),
                    format!("{id:?} is listed twice: expected unique folder names"),
                ));
            }
        }
        Ok(())
    }
}

impl TrajectoryMeta {
    /// Checks the fields on their own (the loader then checks them against the other files).
    pub fn validate(&self, path: &Path) -> Result<(), DataError> {
        check_id(path, "id", &self.id)?;
        if self.subject.trim().is_empty() {
            return Err(DataError::field(
                path,
                "subject",
                "empty: expected the subject's name",
            ));
        }
        check_image_px(path, self.image_px)?;
        check_rate(path, self.frame_rate_hz)?;
        if self.frame_count == 0 {
            return Err(DataError::field(
                path,
                "frame_count",
                "0: expected at least one frame",
            ));
        }
        let mut last = 0usize;
        for (i, a) in self.goal_arrivals.iter().enumerate() {
            let field = format!("goal_arrivals[{i}]");
            if a.frame >= self.frame_count {
                return Err(DataError::field(
                    path,
                    format!("{field}.frame"),
                    format!(
                        "{}: expected a frame index below frame_count = {}",
                        a.frame, self.frame_count
                    ),
                ));
            }
            if a.frame < last {
                return Err(DataError::field(
                    path,
                    format!("{field}.frame"),
                    format!("{}: expected arrivals in time order (>= {last})", a.frame),
                ));
            }
            last = a.frame;
            if !self.goal_names.is_empty() && a.goal >= self.goal_names.len() {
                return Err(DataError::field(
                    path,
                    format!("{field}.goal"),
                    format!(
                        "{}: expected a goal index below {} (the length of goal_names)",
                        a.goal,
                        self.goal_names.len()
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// A `u64` as a TOML integer when it fits, else as a decimal string.
mod seed_serde {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &u64, s: S) -> Result<S::Ok, S::Error> {
        match i64::try_from(*v) {
            Ok(i) => s.serialize_i64(i),
            Err(_) => s.serialize_str(&v.to_string()),
        }
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Repr {
        Int(i64),
        Text(String),
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
        match Repr::deserialize(d)? {
            Repr::Int(i) => u64::try_from(i)
                .map_err(|_| serde::de::Error::custom(format!("seed {i}: expected >= 0"))),
            Repr::Text(t) => t.trim().parse().map_err(|_| {
                serde::de::Error::custom(format!("seed {t:?}: expected an unsigned 64-bit integer"))
            }),
        }
    }
}

fn check_image_px(path: &Path, px: usize) -> Result<(), DataError> {
    if !(8..=4096).contains(&px) || px % 8 != 0 {
        return Err(DataError::field(
            path,
            "image_px",
            format!("{px}: expected a multiple of 8 in 8..=4096 (the VAE down-samples by 8)"),
        ));
    }
    Ok(())
}

fn check_rate(path: &Path, hz: f64) -> Result<(), DataError> {
    if !(hz.is_finite() && hz > 0.0 && hz <= 1000.0) {
        return Err(DataError::field(
            path,
            "frame_rate_hz",
            format!("{hz}: expected 0 < rate <= 1000"),
        ));
    }
    Ok(())
}

/// Trajectory ids are folder names: no separators, no `..`, nothing a shell would mangle.
fn check_id(path: &Path, field: &str, id: &str) -> Result<(), DataError> {
    let ok = !id.is_empty()
        && id.len() <= 128
        && !id.starts_with('.')
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'));
    if !ok {
        return Err(DataError::field(
            path,
            field,
            format!(
                "{id:?}: expected a folder name of letters, digits, '_', '-' or '.' (not starting with '.')"
            ),
        ));
    }
    Ok(())
}

/// Reads and parses a TOML file into `T` (unknown keys are the type's business).
pub(crate) fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, DataError> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    toml::from_str(&text).map_err(|e| DataError::Toml {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

pub(crate) fn write_toml<T: Serialize>(path: &Path, value: &T) -> Result<(), DataError> {
    let text = toml::to_string(value).map_err(|e| DataError::Toml {
        path: path.to_path_buf(),
        message: format!("cannot serialise: {e}"),
    })?;
    std::fs::write(path, text).map_err(|e| DataError::io(path, e))
}
