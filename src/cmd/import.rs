//! `sonotwin import RESULTS.json...`: results files written before the store existed, or on
//! another machine, appended to the results store (each file one run, in one transaction).

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};

use scenarios::report::read_results;
use scenarios::store::RunMeta;

#[derive(clap::Args)]
pub struct ImportArgs {
    /// Results files of `sonotwin run --out` or `sonotwin merge --out`.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// The results store (default: $SONOTWIN_STORE, else results/sonotwin-runs.sqlite; created
    /// when absent).
    #[arg(long, value_name = "FILE")]
    pub store: Option<PathBuf>,
}

/// When the file was last written: the run's time, as near as the file tells it.
fn modified_unix_s(path: &Path) -> Option<i64> {
    let t = std::fs::metadata(path).ok()?.modified().ok()?;
    let s = t.duration_since(std::time::UNIX_EPOCH).ok()?.as_secs();
    i64::try_from(s).ok()
}

pub fn run(a: ImportArgs) -> Result<()> {
    // Every file is read and checked before the first is stored: all or nothing on bad input.
    let mut runs = Vec::new();
    for f in &a.files {
        let r = read_results(f)?;
        if r.shard.is_some() {
            bail!(
                "{} holds one shard of a campaign: merge the parts (sonotwin merge) and import \
                 the merged file",
                f.display()
            );
        }
        runs.push((f, r));
    }
    let mut store =
        super::store::RunStore::open(&super::store::named_or_default(a.store.as_deref()))?;
    for (f, r) in &runs {
        store.append_meta(
            r,
            RunMeta {
                recorded_unix_s: modified_unix_s(f).unwrap_or_else(super::store::now_unix_s),
                software_version: "unknown (imported)".into(),
                policy_hash: None,
                source: Some(f.display().to_string()),
            },
        )?;
    }
    Ok(())
}
