//! Merging the part files of a sharded campaign back into one campaign's results.
//!
//! The parts must be shards of one campaign: the same scenario (by [`Scenario::content_hash`]),
//! seed, trial count and goals. Their trials are put in trial order and summarised by the same
//! function a single run uses ([`ResultsHeader::results`]), so a merge of complete shards equals
//! the single-process run record for record, summaries included (wall time aside: a merge holds
//! the sum of its parts' wall times, the campaign's cost rather than its elapsed time).
//!
//! A trial found twice is refused with both files named; missing trials are refused with the
//! shards that hold them and the exact command that reruns each.
//!
//! [`Scenario::content_hash`]: crate::scenario::Scenario::content_hash

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::campaign::{ResultsHeader, SafetyParams};
use crate::report::{CampaignResults, ShardPart, TrialRecord};
use crate::shard::Shard;

/// Why parts cannot be merged, with the files named.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error("no part files to merge: expected results files of `sonotwin run --shard I/N`")]
    NoParts,
    #[error(
        "{file}: holds a whole campaign, not a shard (no \"shard\" field); merge takes the \
         part files of `sonotwin run --shard I/N` (or of a batch array)"
    )]
    NotAShard { file: PathBuf },
    #[error(
        "{file}: written before results carried a scenario hash, so it cannot be checked to \
         be a part of {first}'s campaign; rerun that shard with this build"
    )]
    NoHash { file: PathBuf, first: PathBuf },
    #[error("{file}: {what} is {theirs}, but {first} has {ours}: not parts of one campaign")]
    Mismatch {
        file: PathBuf,
        first: PathBuf,
        what: &'static str,
        theirs: String,
        ours: String,
    },
    #[error(
        "{file}: holds trial {trial}, outside its shard {shard}'s trials {first}..{end}: the \
         file is not what `--shard` wrote"
    )]
    OutsideShard {
        file: PathBuf,
        trial: u32,
        shard: Shard,
        first: u32,
        end: u32,
    },
    #[error("trial {trial} is in two parts, {a} and {b}: merge each shard once")]
    Duplicate { trial: u32, a: PathBuf, b: PathBuf },
    #[error("{}", missing_message(.missing, *.trials_total, .reruns))]
    Missing {
        /// Missing trial indices.
        missing: Vec<u32>,
        trials_total: u32,
        /// One rerun per shard that holds missing trials.
        reruns: Vec<Rerun>,
    },
}

/// A shard to run again, and the command that does it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rerun {
    pub shard: Shard,
    /// Trials of that shard found in no part.
    pub missing: u32,
    /// Its trials.
    pub first: u32,
    pub end: u32,
    pub command: String,
}

fn missing_message(missing: &[u32], trials_total: u32, reruns: &[Rerun]) -> String {
    let mut s = format!(
        "{} of the campaign's {trials_total} trials are in no part",
        missing.len()
    );
    for r in reruns {
        s.push_str(&format!(
            "\n  shard {} (trials {}..{}): {} missing; rerun it with\n    {}",
            r.shard, r.first, r.end, r.missing, r.command
        ));
    }
    s.push_str("\nthen merge again with its part among the others");
    s
}

/// What the merge found, for the lines `sonotwin merge` prints above the tables.
#[derive(Clone, Debug, PartialEq)]
pub struct Merged {
    pub results: CampaignResults,
    pub parts: usize,
    /// The shard count of the parts (the first part's where they differ).
    pub shards: u32,
    /// The CPU models the parts ran on, each once, in the order first met.
    pub cpus: Vec<String>,
}

/// Merges `parts` (each with the file it came from). See the module docs for what is checked.
pub fn merge(parts: Vec<(PathBuf, CampaignResults)>) -> Result<Merged, MergeError> {
    let Some((first_path, first)) = parts.first() else {
        return Err(MergeError::NoParts);
    };
    let first_path = first_path.clone();
    let first_shard = shard_of(&first_path, first)?.clone();
    let first_hash = first
        .scenario_hash
        .clone()
        .ok_or_else(|| MergeError::NoHash {
            file: first_path.clone(),
            first: first_path.clone(),
        })?;
    let goal_names = |r: &CampaignResults| r.goals.iter().map(|g| g.name.clone()).collect();
    let header = ResultsHeader {
        scenario: first.scenario.clone(),
        task: first.task,
        seed: first.seed,
        scenario_hash: Some(first_hash.clone()),
        goal_names: goal_names(first),
        safety: SafetyParams {
            force_warn_n: 0.0,
            force_hard_n: first.force_hard_limit_n,
            detect_within_s: 0.0,
        },
    };
    let mut safety_limits: Option<(f64, f64, PathBuf)> = None;
    let mut by_trial: BTreeMap<u32, (usize, TrialRecord)> = BTreeMap::new();
    let mut wall_time_s = 0.0;
    let mut traces = Vec::new();
    let mut cpus: Vec<String> = Vec::new();
    let n_parts = parts.len();
    let paths: Vec<PathBuf> = parts.iter().map(|(p, _)| p.clone()).collect();
    for (k, (path, part)) in parts.into_iter().enumerate() {
        let shard = shard_of(&path, &part)?.clone();
        let mismatch = |what, theirs: String, ours: String| MergeError::Mismatch {
            file: path.clone(),
            first: first_path.clone(),
            what,
            theirs,
            ours,
        };
        match &part.scenario_hash {
            None => {
                return Err(MergeError::NoHash {
                    file: path.clone(),
                    first: first_path.clone(),
                })
            }
            Some(h) if *h != first_hash => {
                return Err(mismatch("the scenario hash", h.clone(), first_hash.clone()))
            }
            Some(_) => {}
        }
        let checks: [(&'static str, String, String); 6] = [
            (
                "the results format version",
                part.schema_version.to_string(),
                header_version(),
            ),
            (
                "the scenario",
                part.scenario.clone(),
                header.scenario.clone(),
            ),
            (
                "the task",
                part.task.name().to_string(),
                header.task.name().to_string(),
            ),
            ("the seed", part.seed.to_string(), header.seed.to_string()),
            (
                "the campaign's trial count",
                shard.trials_total.to_string(),
                first_shard.trials_total.to_string(),
            ),
            (
                "the goal list",
                goal_names(&part).join(", "),
                header.goal_names.join(", "),
            ),
        ];
        for (what, theirs, ours) in checks {
            if theirs != ours {
                return Err(mismatch(what, theirs, ours));
            }
        }
        if part.force_hard_limit_n.to_bits() != header.safety.force_hard_n.to_bits() {
            return Err(mismatch(
                "the hard force limit",
                format!("{} N", part.force_hard_limit_n),
                format!("{} N", header.safety.force_hard_n),
            ));
        }
        if let Some(r) = &part.safety_report {
            match &safety_limits {
                None => safety_limits = Some((r.force_warn_n, r.detect_within_s, path.clone())),
                Some((warn, within, from)) => {
                    if (*warn, *within) != (r.force_warn_n, r.detect_within_s) {
                        return Err(MergeError::Mismatch {
                            file: path.clone(),
                            first: from.clone(),
                            what: "the safety report's warn limit and detection bound",
                            theirs: format!("{} N, {} s", r.force_warn_n, r.detect_within_s),
                            ours: format!("{warn} N, {within} s"),
                        });
                    }
                }
            }
        }
        wall_time_s += part.wall_time_s;
        traces.extend(part.force_traces.iter().cloned());
        if let Some(cpu) = &shard.cpu {
            if !cpus.contains(cpu) {
                cpus.push(cpu.clone());
            }
        }
        for t in part.trials {
            if !(shard.first_trial..shard.end_trial).contains(&t.trial) {
                return Err(MergeError::OutsideShard {
                    file: path.clone(),
                    trial: t.trial,
                    shard: shard.shard(),
                    first: shard.first_trial,
                    end: shard.end_trial,
                });
            }
            if let Some((other, _)) = by_trial.get(&t.trial) {
                return Err(MergeError::Duplicate {
                    trial: t.trial,
                    a: paths[*other].clone(),
                    b: path.clone(),
                });
            }
            by_trial.insert(t.trial, (k, t));
        }
    }
    let total = first_shard.trials_total;
    let missing: Vec<u32> = (0..total).filter(|i| !by_trial.contains_key(i)).collect();
    if !missing.is_empty() {
        let reruns = reruns(&missing, &first_shard, header.seed, &first_path);
        return Err(MergeError::Missing {
            missing,
            trials_total: total,
            reruns,
        });
    }
    let mut header = header;
    if let Some((warn, within, _)) = safety_limits {
        header.safety.force_warn_n = warn;
        header.safety.detect_within_s = within;
    }
    let trials = by_trial.into_values().map(|(_, t)| t).collect();
    Ok(Merged {
        results: header.results(trials, traces, wall_time_s, None),
        parts: n_parts,
        shards: first_shard.count,
        cpus,
    })
}

fn header_version() -> String {
    crate::report::RESULTS_SCHEMA_VERSION.to_string()
}

fn shard_of<'a>(path: &Path, r: &'a CampaignResults) -> Result<&'a ShardPart, MergeError> {
    r.shard.as_ref().ok_or_else(|| MergeError::NotAShard {
        file: path.to_path_buf(),
    })
}

/// The shards (of the parts' count) that hold the `missing` trials, each with its command.
fn reruns(missing: &[u32], like: &ShardPart, seed: u64, first_path: &Path) -> Vec<Rerun> {
    let mut out: Vec<Rerun> = Vec::new();
    for &m in missing {
        let Some(shard) = Shard::holding(m, like.trials_total, like.count) else {
            continue;
        };
        if let Some(r) = out.iter_mut().find(|r| r.shard == shard) {
            r.missing += 1;
            continue;
        }
        let range = shard.trials(like.trials_total);
        let scenario = like
            .scenario_file
            .clone()
            .unwrap_or_else(|| "SCENARIO".to_string());
        let out_path = first_path
            .parent()
            .unwrap_or(Path::new(""))
            .join(format!("shard-{}.json", shard.index));
        out.push(Rerun {
            shard,
            missing: 1,
            first: range.start,
            end: range.end,
            command: format!(
                "sonotwin run {} --trials {} --seed {seed} --shard {shard} --out {}",
                shell_word(&scenario),
                like.trials_total,
                shell_word(&out_path.display().to_string())
            ),
        });
    }
    out
}

/// `s` as one shell word: as it is when it holds only safe characters, else single-quoted.
pub fn shell_word(s: &str) -> String {
    let safe = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+=:,@%".contains(c));
    if safe {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// The part files named by `inputs`: files as given, and every `*.json` in a folder (in name
/// order), so that `sonotwin merge parts/` takes a whole array's output.
pub fn part_files(inputs: &[PathBuf]) -> std::io::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut in_dir: Vec<PathBuf> = std::fs::read_dir(p)?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x == "json") && f.is_file())
                .collect();
            in_dir.sort();
            files.extend(in_dir);
        } else {
            files.push(p.clone());
        }
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::tests::results_with;

    fn record(trial: u32) -> TrialRecord {
        use controllers::episode::{EndReason, EpisodeOutcome, ForceStats};
        use controllers::protocol::GoalArrival;
        let reached = trial % 2 == 0;
        let outcome = EpisodeOutcome {
            goals: vec![reached.then_some(GoalArrival {
                goal_index: 0,
                step: 3,
                time_s: 0.1,
                distance: 0.5,
            })],
            steps: 10,
            policy_time_s: 3.0,
            end_time_s: 5.0,
            end: EndReason::StepBudget,
            forces: ForceStats::default(),
            safety_events: vec![],
            axis_counts: [0; 6],
            stops: 0,
            commands_sent: 100,
        };
        let mut r = TrialRecord::new(
            trial,
            100 + u64::from(trial),
            "s01".into(),
            &["a".into()],
            outcome,
        );
        r.sim_time_s = 1.0 + f64::from(trial) / 8.0;
        r
    }

    /// Shard `index` of `count` over `total` trials, holding those of `trials` in its block.
    fn part(index: u32, count: u32, total: u32) -> (PathBuf, CampaignResults) {
        let s = Shard { index, count };
        let range = s.trials(total);
        let mut r = results_with("c", "carotid", &[("a", 0)]);
        r.scenario_hash = Some("ab".repeat(32));
        r.trials = range.clone().map(record).collect();
        r.wall_time_s = 1.0;
        r.shard = Some(ShardPart {
            index,
            count,
            trials_total: total,
            first_trial: range.start,
            end_trial: range.end,
            scenario_file: Some("scenarios/c.toml".into()),
            cpu: Some(format!("cpu {}", index % 2)),
        });
        (PathBuf::from(format!("parts/shard-{index}.json")), r)
    }

    #[test]
    fn complete_parts_merge_in_trial_order_whatever_order_they_come_in() {
        let m = merge(vec![part(2, 3, 10), part(0, 3, 10), part(1, 3, 10)]).unwrap();
        let r = &m.results;
        assert_eq!((m.parts, m.shards), (3, 3));
        assert_eq!(m.cpus, vec!["cpu 0".to_string(), "cpu 1".to_string()]);
        assert_eq!(
            r.trials.iter().map(|t| t.trial).collect::<Vec<_>>(),
            (0..10).collect::<Vec<_>>()
        );
        assert_eq!(r.goals[0].trials, 10);
        assert_eq!(r.goals[0].successes, 5);
        assert_eq!(r.shard, None);
        assert_eq!(r.wall_time_s, 3.0);
        let sum: f64 = (0..10).map(|i| 1.0 + i as f64 / 8.0).sum();
        assert_eq!(r.sim_time_s, sum);
    }

    #[test]
    fn a_missing_shard_is_named_with_the_command_that_reruns_it() {
        let e = merge(vec![part(0, 4, 200), part(3, 4, 200), part(1, 4, 200)]).unwrap_err();
        let text = e.to_string();
        assert!(
            text.starts_with("50 of the campaign's 200 trials"),
            "{text}"
        );
        assert!(
            text.contains("shard 2/4 (trials 100..150): 50 missing"),
            "{text}"
        );
        assert!(
            text.contains(
                "sonotwin run scenarios/c.toml --trials 200 --seed 1 --shard 2/4 --out \
                 parts/shard-2.json"
            ),
            "{text}"
        );
        // A shard that lost some trials (an interrupted part) is named as well.
        let (p, mut r) = part(2, 4, 200);
        r.trials.truncate(10);
        let e = merge(vec![
            part(0, 4, 200),
            part(1, 4, 200),
            (p, r),
            part(3, 4, 200),
        ])
        .unwrap_err();
        assert!(
            e.to_string()
                .contains("shard 2/4 (trials 100..150): 40 missing"),
            "{e}"
        );
    }

    #[test]
    fn duplicates_and_parts_of_other_campaigns_are_refused_with_the_files_named() {
        let e = merge(vec![part(0, 2, 10), part(1, 2, 10), part(1, 2, 10)]).unwrap_err();
        assert!(matches!(e, MergeError::Duplicate { trial: 5, .. }), "{e}");
        assert!(e.to_string().contains("parts/shard-1.json"), "{e}");

        let (p, mut other) = part(1, 2, 10);
        other.scenario_hash = Some("cd".repeat(32));
        let e = merge(vec![part(0, 2, 10), (p, other)]).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("parts/shard-1.json: the scenario hash is cdcd"),
            "{e}"
        );
        let (p, mut other) = part(1, 2, 10);
        other.seed = 7;
        let e = merge(vec![part(0, 2, 10), (p, other)]).unwrap_err();
        assert!(
            e.to_string()
                .contains("the seed is 7, but parts/shard-0.json has 1"),
            "{e}"
        );
        let e = merge(vec![part(0, 2, 10), part(1, 2, 12)]).unwrap_err();
        assert!(e.to_string().contains("trial count is 12"), "{e}");
        let (p, mut whole) = part(0, 1, 10);
        whole.shard = None;
        assert!(matches!(
            merge(vec![(p, whole)]),
            Err(MergeError::NotAShard { .. })
        ));
        let (p, mut old) = part(0, 1, 10);
        old.scenario_hash = None;
        assert!(matches!(
            merge(vec![(p, old)]),
            Err(MergeError::NoHash { .. })
        ));
        assert!(matches!(merge(vec![]), Err(MergeError::NoParts)));
        let (p, mut r) = part(0, 2, 10);
        r.trials.push(record(7));
        let e = merge(vec![(p, r), part(1, 2, 10)]).unwrap_err();
        assert!(
            matches!(e, MergeError::OutsideShard { trial: 7, .. }),
            "{e}"
        );
    }

    #[test]
    fn shell_words_are_quoted_only_when_needed() {
        assert_eq!(shell_word("scenarios/a-b_1.toml"), "scenarios/a-b_1.toml");
        assert_eq!(shell_word("my runs/a.toml"), "'my runs/a.toml'");
        assert_eq!(shell_word("it's"), r"'it'\''s'");
    }
}
