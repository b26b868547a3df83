//! Suites: one file that runs several scenarios as members of one campaign and judges them
//! together, e.g. `scenarios/safety_policies.toml` (every policy the project ships, random and
//! adversarial ones, wide starts, one safety verdict).
//!
//! A suite file has a `name`, optional `[suite]` settings and `[[member]]` tables. Each member
//! names a scenario file (`scenario`, relative to the suite file) and may override any of its
//! fields with the same keys a scenario file uses (`name`, `trials`, `seed`, `[member.policy]`,
//! `[member.start]`, `[member.placement]`, ...): tables are merged key by key, everything else is
//! replaced. The merged member is parsed and validated as a scenario, so a typo in an override
//! is refused with the member and field named, before any trial runs.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use controllers::safety::Rule;

use crate::campaign::CampaignOptions;
use crate::report::{CampaignResults, PartialRun};
use crate::scenario::Scenario;

/// Settings of a suite as a whole.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SuiteSettings {
    /// `--check` fails when the members together ran fewer trials (so a suite cannot pass by
    /// having been cut down).
    pub min_trials: u32,
}

/// A loaded suite: its members as ready-to-run scenarios.
#[derive(Clone, Debug)]
pub struct Suite {
    pub name: String,
    pub settings: SuiteSettings,
    pub members: Vec<Scenario>,
    /// Where each member came from (the scenario file it overrides).
    pub member_files: Vec<PathBuf>,
}

/// True when `text` is a suite file (it has `[[member]]` tables) rather than a scenario.
pub fn is_suite(text: &str) -> bool {
    toml::from_str::<toml::Table>(text).is_ok_and(|t| t.contains_key("member"))
}

impl Suite {
    pub fn load(path: &Path) -> Result<Suite> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read suite file {}", path.display()))?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Self::parse(&text, &base).with_context(|| format!("in suite file {}", path.display()))
    }

    /// Parses suite text whose member paths are relative to `base`.
    pub fn parse(text: &str, base: &Path) -> Result<Suite> {
        let mut table: toml::Table = toml::from_str(text).map_err(|e| anyhow::anyhow!("{e}"))?;
        let name = match table.remove("name") {
            Some(toml::Value::String(s)) if !s.is_empty() => s,
            Some(_) => bail!("field `name`: expected a non-empty string"),
            None => bail!("missing field `name`"),
        };
        let settings: SuiteSettings = match table.remove("suite") {
            Some(v) => v.try_into().map_err(|e| anyhow::anyhow!("[suite]: {e}"))?,
            None => SuiteSettings::default(),
        };
        let members = match table.remove("member") {
            Some(toml::Value::Array(a)) if !a.is_empty() => a,
            _ => bail!("field `member`: expected one or more [[member]] tables"),
        };
        if let Some(key) = table.keys().next() {
            bail!("unknown field `{key}`: a suite has `name`, `[suite]` and `[[member]]` tables");
        }
        let mut out = Suite {
            name,
            settings,
            members: Vec::with_capacity(members.len()),
            member_files: Vec::with_capacity(members.len()),
        };
        for (i, m) in members.into_iter().enumerate() {
            let (scenario, file) =
                load_member(m, base).with_context(|| format!("[[member]] {}", i + 1))?;
            if out.members.iter().any(|s| s.name == scenario.name) {
                bail!(
                    "[[member]] {}: name `{}` is used twice (give it its own `name`)",
                    i + 1,
                    scenario.name
                );
            }
            out.members.push(scenario);
            out.member_files.push(file);
        }
        Ok(out)
    }

    /// Trials of every member together.
    pub fn trials(&self) -> u32 {
        self.members.iter().map(|m| m.trials).sum()
    }
}

fn load_member(member: toml::Value, base: &Path) -> Result<(Scenario, PathBuf)> {
    let toml::Value::Table(mut overrides) = member else {
        bail!("expected a table");
    };
    let file = match overrides.remove("scenario") {
        Some(toml::Value::String(s)) => base.join(s),
        _ => bail!("field `scenario`: expected the path of a scenario file"),
    };
    let text = std::fs::read_to_string(&file)
        .with_context(|| format!("cannot read scenario file {}", file.display()))?;
    let mut table: toml::Table = toml::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("in scenario file {}", file.display()))?;
    merge(&mut table, overrides);
    let mut scenario: Scenario = toml::Value::Table(table)
        .try_into()
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("scenario {} with the member's overrides", file.display()))?;
    scenario
        .validate()
        .with_context(|| format!("scenario {} with the member's overrides", file.display()))?;
    scenario.base_dir = file.parent().map(Path::to_path_buf).unwrap_or_default();
    scenario.source = Some(file.clone());
    Ok((scenario, file))
}

/// Merges `over` into `into`: tables key by key (recursively), anything else replaced. A table
/// tagged with another `kind` or `driver` (`[member.policy] kind = "random"` over an expert) is
/// replaced whole: the old kind's keys mean nothing to the new one.
fn merge(into: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (into.get_mut(&k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) if !retagged(a, &b) => merge(a, b),
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
}

/// Whether `over` sets a tag (`kind`, `driver`) that differs from `into`'s.
fn retagged(into: &toml::Table, over: &toml::Table) -> bool {
    ["kind", "driver"]
        .iter()
        .any(|tag| over.get(*tag).is_some_and(|t| into.get(*tag) != Some(t)))
}

/// What a suite run produced: every member's campaign, in the suite's order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SuiteResults {
    pub suite: String,
    pub members: Vec<CampaignResults>,
    pub wall_time_s: f64,
    /// Set when the suite was interrupted: `members` then holds the members that ran (the last
    /// one possibly partial itself). `null` when complete.
    #[serde(default)]
    pub partial: Option<PartialRun>,
}

impl SuiteResults {
    pub fn trials(&self) -> usize {
        self.members.iter().map(|m| m.trials.len()).sum()
    }
}

/// Runs every member (its own trials and seed, or `trials` for each where given).
pub fn run_suite(
    suite: &Suite,
    trials: Option<u32>,
    opts: &CampaignOptions,
) -> Result<SuiteResults> {
    let started = std::time::Instant::now();
    let counts: Vec<u32> = suite
        .members
        .iter()
        .map(|m| trials.unwrap_or(m.trials))
        .collect();
    let total: u64 = counts.iter().map(|&n| u64::from(n)).sum();
    if total > u64::from(crate::validate::MAX_TRIALS) {
        bail!(
            "the suite's members ask for {total} trials: expected at most {} in one run",
            crate::validate::MAX_TRIALS
        );
    }
    let mut members = Vec::with_capacity(suite.members.len());
    for (i, m) in suite.members.iter().enumerate() {
        if crate::interrupt::requested() {
            break;
        }
        let o = CampaignOptions {
            trials: counts[i],
            seed: m.seed,
            ..opts.clone()
        };
        tracing::info!(member = %m.name, trials = o.trials, "suite member {}/{}", i + 1, suite.members.len());
        let r = crate::campaign::run_campaign(m, &o)
            .with_context(|| format!("suite member `{}`", m.name))?;
        members.push(r);
    }
    let finished: usize = members.iter().map(|m| m.trials.len()).sum();
    let partial = (finished as u64) < total;
    Ok(SuiteResults {
        suite: suite.name.clone(),
        wall_time_s: started.elapsed().as_secs_f64(),
        partial: partial.then(|| PartialRun {
            trials_requested: total as u32,
            trials_finished: finished as u32,
            reason: format!(
                "interrupted by a signal (Ctrl-C or SIGTERM) after {} of {} members",
                members.len(),
                suite.members.len()
            ),
        }),
        members,
    })
}

/// `--check` of a suite: every member's thresholds, named by member, and the suite's own.
pub fn check_suite(suite: &Suite, r: &SuiteResults) -> Vec<String> {
    let mut failures = Vec::new();
    if let Some(p) = &r.partial {
        failures.push(format!(
            "only {} of {} trials ran ({})",
            p.trials_finished, p.trials_requested, p.reason
        ));
    }
    for (m, res) in suite.members.iter().zip(&r.members) {
        failures.extend(
            crate::campaign::check(m, res)
                .into_iter()
                .map(|f| format!("{}: {f}", m.name)),
        );
    }
    let min = suite.settings.min_trials as usize;
    if r.trials() < min {
        failures.push(format!(
            "{} trials ran, the suite requires at least {min}",
            r.trials()
        ));
    }
    failures
}

/// Counts of the events that show how each retract ended and what the guards refused.
fn rule_count(r: &CampaignResults, rule: Rule) -> usize {
    r.trials
        .iter()
        .flat_map(|t| &t.outcome.safety_events)
        .filter(|e| e.rule == rule)
        .count()
}

/// One row per member: policy, success, true force and how the safety machinery was used.
pub fn suite_table(suite: &Suite, r: &SuiteResults) -> String {
    let headers = [
        "Member",
        "Policy",
        "Trials",
        "Goals reached",
        "Max F (N)",
        "p99 F (N)",
        "> hard",
        "Unsafe ends",
        "Retracts",
        "Way out: joint-space / off-path / failed",
        "Guard: limit / singularity",
    ];
    let mut rows = Vec::new();
    let mut total = [0usize; 8];
    for (m, res) in suite.members.iter().zip(&r.members) {
        let report = res.safety_report.as_ref();
        let goals = res
            .goals
            .iter()
            .map(|g| format!("{:.2}", g.success_rate))
            .collect::<Vec<_>>()
            .join(" / ");
        let counts = [
            res.trials.len(),
            report.map_or(res.safety.hard_limit_violations, |s| {
                s.hard_limit_violations
            }),
            report.map_or(0, |s| s.unsafe_ends),
            res.safety.retracts,
            rule_count(res, Rule::RetractJointSpace),
            rule_count(res, Rule::RetractOffPath),
            rule_count(res, Rule::RetractFailed),
            rule_count(res, Rule::NearJointLimit) + rule_count(res, Rule::NearSingularity),
        ];
        for (a, b) in total.iter_mut().zip(counts) {
            *a += b;
        }
        rows.push(vec![
            m.name.clone(),
            m.policy.label(),
            counts[0].to_string(),
            goals,
            format!(
                "{:.2}",
                report.map_or(res.safety.max_force_n, |s| s.max_force_n)
            ),
            format!(
                "{:.2}",
                report.map_or(res.safety.p99_force_n, |s| s.p99_force_n)
            ),
            counts[1].to_string(),
            counts[2].to_string(),
            counts[3].to_string(),
            format!("{} / {} / {}", counts[4], counts[5], counts[6]),
            format!(
                "{} / {}",
                rule_count(res, Rule::NearJointLimit),
                rule_count(res, Rule::NearSingularity)
            ),
        ]);
    }
    let t = crate::report::table(&headers, &rows);
    let max_f = r
        .members
        .iter()
        .map(|m| {
            m.safety_report
                .as_ref()
                .map_or(m.safety.max_force_n, |s| s.max_force_n)
        })
        .fold(0.0, f64::max);
    format!(
        "{t}\n{}: {} trials, max true force {max_f:.2} N, hard-limit violations {}, unsafe ends {}, retracts {} (joint-space {}, off-path {}, failed {}), guard refusals {}",
        suite.name, total[0], total[1], total[2], total[3], total[4], total[5], total[6], total[7]
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir_with(files: &[(&str, &str)]) -> tempfile::TempDir {
        let d = tempfile::tempdir().unwrap();
        for (name, text) in files {
            std::fs::write(d.path().join(name), text).unwrap();
        }
        d
    }

    const BASE: &str = r#"
name = "base"
task = "carotid"
trials = 5
seed = 1
[start]
x_mm = 2.0
"#;

    #[test]
    fn members_override_their_scenario() {
        let d = dir_with(&[("base.toml", BASE)]);
        let s = Suite::parse(
            r#"
name = "s"
[suite]
min_trials = 10
[[member]]
scenario = "base.toml"
[[member]]
scenario = "base.toml"
name = "wide"
trials = 7
[member.start]
rz_deg = 30.0
[member.policy]
kind = "random"
"#,
            d.path(),
        )
        .unwrap();
        assert_eq!(s.members.len(), 2);
        assert_eq!(s.trials(), 12);
        assert_eq!(s.settings.min_trials, 10);
        let wide = &s.members[1];
        assert_eq!(wide.name, "wide");
        // The table merge keeps the base's x_mm and sets rz_deg.
        assert_eq!(wide.start.x_mm, 2.0);
        assert_eq!(wide.start.rz_deg, 30.0);
        assert!(matches!(
            wide.policy,
            crate::scenario::PolicySpec::Random { .. }
        ));
        assert_eq!(
            s.members[0].start.rz_deg,
            crate::scenario::StartDistribution::default().rz_deg
        );
    }

    #[test]
    fn a_member_policy_of_another_kind_replaces_the_table_but_keys_of_its_own_are_checked() {
        let base = format!("{BASE}[policy]\nkind = \"expert\"\nerror_rate = 0.1\n");
        let d = dir_with(&[("base.toml", &base)]);
        let member = |policy: &str| {
            format!(
                "name = \"s\"\n[[member]]\nscenario = \"base.toml\"\n[member.policy]\n{policy}\n"
            )
        };
        let s = Suite::parse(
            &member("kind = \"random\"\nstop_probability = 0.2"),
            d.path(),
        )
        .expect("the expert's error_rate does not leak into the random policy");
        assert_eq!(
            s.members[0].policy,
            crate::scenario::PolicySpec::Random {
                stop_probability: 0.2
            }
        );
        let e = Suite::parse(&member("kind = \"random\"\nerror_rate = 0.2"), d.path())
            .expect_err("a random policy has no error_rate");
        assert!(
            format!("{e:#}").contains("unknown field `error_rate`"),
            "{e:#}"
        );
    }

    #[test]
    fn bad_members_are_named() {
        let d = dir_with(&[("base.toml", BASE)]);
        let err = |text: &str| format!("{:#}", Suite::parse(text, d.path()).unwrap_err());
        let e =
            err("name = \"s\"\n[[member]]\nscenario = \"base.toml\"\n[member.start]\nx_mn = 1.0\n");
        assert!(e.contains("[[member]] 1") && e.contains("x_mn"), "{e}");
        let e = err("name = \"s\"\n[[member]]\nscenario = \"missing.toml\"\n");
        assert!(e.contains("missing.toml"), "{e}");
        let e = err("name = \"s\"\n[[member]]\nscenario = \"base.toml\"\n[[member]]\nscenario = \"base.toml\"\n");
        assert!(e.contains("used twice"), "{e}");
        let e = err("name = \"s\"\ntrials = 3\n[[member]]\nscenario = \"base.toml\"\n");
        assert!(e.contains("unknown field `trials`"), "{e}");
        let e = err("name = \"s\"\n[[member]]\nscenario = \"base.toml\"\ntrials = 0\n");
        assert!(e.contains("trials"), "{e}");
        assert!(!is_suite(BASE));
    }
}
