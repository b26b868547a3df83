//! Shards: one slice of a campaign's trials, run by one task of a batch system.
//!
//! A campaign of `N` trials is cut into `count` contiguous blocks of trial indices, as equal as
//! they can be (the first `N % count` blocks hold one trial more). Trial `i` keeps its index and
//! its seed whichever shard runs it (`run::run_trial` seeds from the campaign seed and the
//! index), so its record is the same bit for bit; `sonotwin merge` puts the blocks back together.
//!
//! Contiguous blocks rather than a stride: a failed task's trials are one range, and its rerun
//! command names one shard.
//!
//! Batch systems hand each task an index in the environment; [`from_env`] reads the ones in use
//! (Slurm job arrays, Kubernetes Indexed Jobs, AWS Batch array jobs).

use std::fmt;
use std::ops::Range;

use serde::{Deserialize, Serialize};

/// Shard `index` of `count` (0-based, `index < count`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: u32,
    pub count: u32,
}

/// A shard that cannot be: `I/N` badly written, `I >= N`, or more shards than trials.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ShardError {
    #[error("{what} = {given:?}: expected I/N with whole numbers 0 <= I < N, e.g. 2/8")]
    Syntax { what: String, given: String },
    #[error("{what} = {index}/{count}: the index must be below the count (shards are 0..{count})")]
    IndexNotBelowCount {
        what: String,
        index: u32,
        count: u32,
    },
    #[error("{what} = 0 shards: expected at least 1")]
    NoShards { what: String },
    #[error(
        "{what}: {count} shards for {trials} trials would leave shards with no trial; \
         expected at most {trials} shards"
    )]
    MoreShardsThanTrials {
        what: String,
        count: u32,
        trials: u32,
    },
    #[error("{var} = {value:?}: expected a whole number ({why})")]
    EnvNumber {
        var: &'static str,
        value: String,
        why: &'static str,
    },
    #[error(
        "{var} = {index} is set, but not how many tasks there are: set {COUNT_VAR} to the \
         number of tasks, or pass --shard I/N"
    )]
    EnvNoCount { var: &'static str, index: u32 },
}

/// The count for batch systems that hand out only an index (Kubernetes, AWS Batch); the
/// manifests `sonotwin slurm` writes set it.
pub const COUNT_VAR: &str = "SONOTWIN_SHARD_COUNT";

impl Shard {
    /// Parses `I/N` (`what` names the flag or variable in errors).
    pub fn parse(what: &str, text: &str) -> Result<Shard, ShardError> {
        let syntax = || ShardError::Syntax {
            what: what.to_string(),
            given: text.to_string(),
        };
        let (i, n) = text.trim().split_once('/').ok_or_else(syntax)?;
        let index: u32 = i.trim().parse().map_err(|_| syntax())?;
        let count: u32 = n.trim().parse().map_err(|_| syntax())?;
        Shard::new(what, index, count)
    }

    /// Checks `index < count` and `count >= 1`.
    pub fn new(what: &str, index: u32, count: u32) -> Result<Shard, ShardError> {
        if count == 0 {
            return Err(ShardError::NoShards {
                what: what.to_string(),
            });
        }
        if index >= count {
            return Err(ShardError::IndexNotBelowCount {
                what: what.to_string(),
                index,
                count,
            });
        }
        Ok(Shard { index, count })
    }

    /// Refuses more shards than `trials` (a shard with no trial is a task that does nothing and
    /// a part file that says nothing).
    pub fn check_trials(&self, what: &str, trials: u32) -> Result<(), ShardError> {
        if self.count > trials {
            return Err(ShardError::MoreShardsThanTrials {
                what: what.to_string(),
                count: self.count,
                trials,
            });
        }
        Ok(())
    }

    /// The trial indices of this shard in a campaign of `trials`: block `index` of `count`
    /// nearly equal contiguous blocks.
    pub fn trials(&self, trials: u32) -> Range<u32> {
        let (n, k, i) = (
            u64::from(trials),
            u64::from(self.count),
            u64::from(self.index),
        );
        // Block i starts at floor(i * n / k): sizes differ by at most one, and the blocks tile
        // 0..n exactly. u64: i * n cannot overflow for u32 inputs.
        let start = (i * n / k) as u32;
        let end = ((i + 1) * n / k) as u32;
        start..end
    }

    /// The shard whose block holds trial `trial` of `trials` (`None` past the end).
    pub fn holding(trial: u32, trials: u32, count: u32) -> Option<Shard> {
        if trial >= trials || count == 0 {
            return None;
        }
        (0..count)
            .map(|index| Shard { index, count })
            .find(|s| s.trials(trials).contains(&trial))
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// A shard read from a batch system's environment, and where it was read from (for the line
/// `sonotwin run` prints, so a user sees which variables it obeyed).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EnvShard {
    pub shard: Shard,
    /// e.g. `SLURM_ARRAY_TASK_ID=2, SLURM_ARRAY_TASK_COUNT=4`.
    pub source: String,
}

fn number(var: &'static str, value: &str, why: &'static str) -> Result<u32, ShardError> {
    value.trim().parse().map_err(|_| ShardError::EnvNumber {
        var,
        value: value.to_string(),
        why,
    })
}

/// The shard a batch system assigned this process, read through `get` (`std::env::var` in the
/// application, a map in tests). First match wins:
///
/// - Slurm job arrays: `SLURM_ARRAY_TASK_ID`, counted by `SLURM_ARRAY_TASK_COUNT`, else by
///   `SLURM_ARRAY_TASK_MIN` / `_MAX` (and `_STEP`): `--array=1-8` is shards 0..8 as well.
/// - Kubernetes Indexed Jobs: `JOB_COMPLETION_INDEX`, counted by [`COUNT_VAR`].
/// - AWS Batch array jobs: `AWS_BATCH_JOB_ARRAY_INDEX`, counted by [`COUNT_VAR`].
///
/// `Ok(None)` when none is set.
pub fn from_env(get: impl Fn(&str) -> Option<String>) -> Result<Option<EnvShard>, ShardError> {
    if let Some(id) = get("SLURM_ARRAY_TASK_ID") {
        let id = number("SLURM_ARRAY_TASK_ID", &id, "the array task's id")?;
        let min = match get("SLURM_ARRAY_TASK_MIN") {
            Some(v) => number("SLURM_ARRAY_TASK_MIN", &v, "the array's first id")?,
            None => 0,
        };
        let step = match get("SLURM_ARRAY_TASK_STEP") {
            Some(v) => number("SLURM_ARRAY_TASK_STEP", &v, "the array's id step")?.max(1),
            None => 1,
        };
        let (count, counted_by) = match (get("SLURM_ARRAY_TASK_COUNT"), get("SLURM_ARRAY_TASK_MAX"))
        {
            (Some(c), _) => (
                number("SLURM_ARRAY_TASK_COUNT", &c, "the number of array tasks")?,
                format!("SLURM_ARRAY_TASK_COUNT={}", c.trim()),
            ),
            (None, Some(max)) => {
                let max = number("SLURM_ARRAY_TASK_MAX", &max, "the array's last id")?;
                (
                    max.saturating_sub(min) / step + 1,
                    format!("SLURM_ARRAY_TASK_MIN={min}, SLURM_ARRAY_TASK_MAX={max}"),
                )
            }
            (None, None) => {
                return Err(ShardError::EnvNoCount {
                    var: "SLURM_ARRAY_TASK_ID",
                    index: id,
                })
            }
        };
        let index = id.saturating_sub(min) / step;
        let shard = Shard::new("SLURM_ARRAY_TASK_ID", index, count)?;
        return Ok(Some(EnvShard {
            shard,
            source: format!("SLURM_ARRAY_TASK_ID={id}, {counted_by}"),
        }));
    }
    for var in ["JOB_COMPLETION_INDEX", "AWS_BATCH_JOB_ARRAY_INDEX"] {
        let Some(v) = get(var) else { continue };
        let index = number(var, &v, "the task's index")?;
        let Some(c) = get(COUNT_VAR) else {
            return Err(ShardError::EnvNoCount { var, index });
        };
        let count = number(COUNT_VAR, &c, "the number of tasks")?;
        let shard = Shard::new(var, index, count)?;
        return Ok(Some(EnvShard {
            shard,
            source: format!("{var}={index}, {COUNT_VAR}={count}"),
        }));
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn env(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let m: HashMap<String, String> = pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        move |k| m.get(k).cloned()
    }

    #[test]
    fn blocks_tile_the_trials_exactly_and_differ_in_size_by_at_most_one() {
        for trials in [1u32, 2, 7, 10, 200, 1001] {
            for count in 1..=trials.min(13) {
                let mut next = 0;
                let mut sizes = Vec::new();
                for index in 0..count {
                    let r = Shard { index, count }.trials(trials);
                    assert_eq!(r.start, next, "{index}/{count} of {trials}");
                    next = r.end;
                    sizes.push(r.len());
                }
                assert_eq!(next, trials);
                let (lo, hi) = (sizes.iter().min().unwrap(), sizes.iter().max().unwrap());
                assert!(hi - lo <= 1 && *lo >= 1, "{sizes:?}");
            }
        }
        assert_eq!(Shard { index: 1, count: 4 }.trials(200), 50..100);
        assert_eq!(
            Shard::holding(149, 200, 4),
            Some(Shard { index: 2, count: 4 })
        );
        assert_eq!(Shard::holding(200, 200, 4), None);
    }

    #[test]
    fn parse_accepts_i_of_n_and_names_what_is_wrong() {
        assert_eq!(
            Shard::parse("--shard", "2/8"),
            Ok(Shard { index: 2, count: 8 })
        );
        for bad in ["2", "a/8", "2/", "-1/4", "2/8/1"] {
            let e = Shard::parse("--shard", bad).unwrap_err();
            assert!(matches!(e, ShardError::Syntax { .. }), "{bad}: {e}");
            assert!(e.to_string().starts_with("--shard = "), "{e}");
        }
        let e = Shard::parse("--shard", "4/4").unwrap_err();
        assert_eq!(
            e.to_string(),
            "--shard = 4/4: the index must be below the count (shards are 0..4)"
        );
        assert!(matches!(
            Shard::parse("--shard", "0/0"),
            Err(ShardError::NoShards { .. })
        ));
        let e = Shard { index: 0, count: 5 }
            .check_trials("--shard", 4)
            .unwrap_err();
        assert!(e.to_string().contains("expected at most 4 shards"), "{e}");
    }

    #[test]
    fn slurm_arrays_are_read_by_count_or_by_min_and_max() {
        let s = from_env(env(&[
            ("SLURM_ARRAY_TASK_ID", "2"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ]))
        .unwrap()
        .unwrap();
        assert_eq!(s.shard, Shard { index: 2, count: 4 });
        assert_eq!(s.source, "SLURM_ARRAY_TASK_ID=2, SLURM_ARRAY_TASK_COUNT=4");
        // --array=1-8: ids 1..=8 are shards 0..8.
        let s = from_env(env(&[
            ("SLURM_ARRAY_TASK_ID", "1"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_MAX", "8"),
        ]))
        .unwrap()
        .unwrap();
        assert_eq!(s.shard, Shard { index: 0, count: 8 });
        // --array=0-6:2: ids 0, 2, 4, 6.
        let s = from_env(env(&[
            ("SLURM_ARRAY_TASK_ID", "4"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "6"),
            ("SLURM_ARRAY_TASK_STEP", "2"),
        ]))
        .unwrap()
        .unwrap();
        assert_eq!(s.shard, Shard { index: 2, count: 4 });
        let e = from_env(env(&[("SLURM_ARRAY_TASK_ID", "x")])).unwrap_err();
        assert!(
            e.to_string().starts_with("SLURM_ARRAY_TASK_ID = \"x\""),
            "{e}"
        );
        let e = from_env(env(&[("SLURM_ARRAY_TASK_ID", "3")])).unwrap_err();
        assert!(matches!(e, ShardError::EnvNoCount { .. }), "{e}");
    }

    #[test]
    fn index_only_systems_need_the_count_variable() {
        assert_eq!(from_env(env(&[])), Ok(None));
        for var in ["JOB_COMPLETION_INDEX", "AWS_BATCH_JOB_ARRAY_INDEX"] {
            let e = from_env(env(&[(var, "3")])).unwrap_err();
            assert!(e.to_string().contains(COUNT_VAR), "{e}");
            let s = from_env(env(&[(var, "3"), (COUNT_VAR, "10")]))
                .unwrap()
                .unwrap();
            assert_eq!(
                s.shard,
                Shard {
                    index: 3,
                    count: 10
                }
            );
            assert_eq!(s.source, format!("{var}=3, {COUNT_VAR}=10"));
            assert!(from_env(env(&[(var, "10"), (COUNT_VAR, "10")])).is_err());
        }
        // Slurm first where several are set.
        let s = from_env(env(&[
            ("JOB_COMPLETION_INDEX", "1"),
            (COUNT_VAR, "2"),
            ("SLURM_ARRAY_TASK_ID", "0"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ]))
        .unwrap()
        .unwrap();
        assert_eq!(s.shard, Shard { index: 0, count: 3 });
    }
}
