//! The results store from the command line: the flags every campaign command takes to append its
//! run, where the store is when none is named, and what a stored run carries beside its results
//! (time, software version, the policy's checkpoint hash). See [`scenarios::store`].

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use scenarios::results::CampaignResults;
use scenarios::scenario::Scenario;
use scenarios::store::{checkpoint_hash, ResultsStore, RunMeta, STORE_FILE_NAME};

/// The environment variable naming the results store when `--store` does not.
pub const STORE_ENV: &str = "SONOTWIN_STORE";

/// Where a run is appended.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct StoreFlags {
    /// Append this run to this results store (SQLite; a folder means its sonotwin-runs.sqlite).
    /// Default: $SONOTWIN_STORE, else sonotwin-runs.sqlite beside --out (a regular file); a run
    /// with neither is not stored.
    #[arg(long, value_name = "FILE")]
    pub store: Option<PathBuf>,
    /// Do not append this run to any results store.
    #[arg(long, conflicts_with = "store")]
    pub no_store: bool,
}

/// A store named on the command line or by the environment: a folder means the store file in it.
fn named(path: &Path) -> PathBuf {
    if path.is_dir() {
        path.join(STORE_FILE_NAME)
    } else {
        path.to_path_buf()
    }
}

fn from_env() -> Option<PathBuf> {
    std::env::var_os(STORE_ENV)
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
}

impl StoreFlags {
    /// The store this run goes to, if any: `--store`, `$SONOTWIN_STORE`, beside `out`.
    pub fn path(&self, out: Option<&Path>) -> Option<PathBuf> {
        if self.no_store {
            return None;
        }
        if let Some(p) = self.store.as_deref() {
            return Some(named(p));
        }
        if let Some(p) = from_env() {
            return Some(named(&p));
        }
        // Beside a results file only: `--out /dev/null` or a FIFO has no folder of results.
        let file_like = |o: &&Path| std::fs::metadata(o).map_or(true, |m| m.is_file());
        out.filter(file_like).map(|o| {
            o.parent()
                .filter(|d| !d.as_os_str().is_empty())
                .unwrap_or(Path::new("."))
                .join(STORE_FILE_NAME)
        })
    }

    /// Opens (creating) the store before any work, so a path that is not a store costs no
    /// campaign.
    pub fn open(&self, out: Option<&Path>) -> Result<Option<RunStore>> {
        match self.path(out) {
            None => Ok(None),
            Some(p) => Ok(Some(RunStore::open(&p)?)),
        }
    }
}

/// The store that commands about stored runs (`history`, `regress`, `import`) use: `--store`,
/// `$SONOTWIN_STORE`, else `results/sonotwin-runs.sqlite` (where the README's main job stores).
pub fn named_or_default(store: Option<&Path>) -> PathBuf {
    store
        .map(named)
        .or_else(|| from_env().map(|p| named(&p)))
        .unwrap_or_else(|| Path::new("results").join(STORE_FILE_NAME))
}

/// [`named_or_default`], which must exist: reading never creates a store.
pub fn open_for_reading(store: Option<&Path>) -> Result<ResultsStore> {
    let path = named_or_default(store);
    if !path.is_file() {
        anyhow::bail!(
            "no results store at {}: runs are stored in sonotwin-runs.sqlite beside their --out \
             file (or in --store / ${STORE_ENV}); name it with --store",
            path.display()
        );
    }
    Ok(ResultsStore::open(&path)?)
}

/// `sonotwin`'s version as stored with a run: the package version and the commit it was built
/// from (`build.rs`; "unknown" outside a git checkout).
pub fn software_version() -> String {
    format!(
        "{} ({})",
        env!("CARGO_PKG_VERSION"),
        option_env!("SONOTWIN_GIT_COMMIT").unwrap_or("unknown")
    )
}

/// Now, as the store keeps times.
pub fn now_unix_s() -> i64 {
    jiff::Timestamp::now().as_second()
}

/// An open store that campaign commands append to.
pub struct RunStore {
    store: ResultsStore,
}

impl RunStore {
    /// Opens (creating) the store at `path`.
    pub fn open(path: &Path) -> Result<RunStore> {
        Ok(RunStore {
            store: ResultsStore::open(path)?,
        })
    }

    /// Appends one campaign run of `scenario` (its checkpoints hashed as the policy) and says
    /// where it went.
    pub fn append(
        &mut self,
        results: &CampaignResults,
        scenario: Option<&Scenario>,
        source: Option<&Path>,
    ) -> Result<i64> {
        let policy_hash = match scenario {
            Some(s) => checkpoint_hash(&s.checkpoint_files())?,
            None => None,
        };
        self.append_meta(
            results,
            RunMeta {
                recorded_unix_s: now_unix_s(),
                software_version: software_version(),
                policy_hash,
                source: source.map(|p| p.display().to_string()),
            },
        )
    }

    /// Appends one run with `meta` and says where it went; its id in the store.
    pub fn append_meta(&mut self, results: &CampaignResults, meta: RunMeta) -> Result<i64> {
        let id = self.store.append(results, &meta).with_context(|| {
            format!(
                "appending the run to the results store {} failed",
                self.store.path().display()
            )
        })?;
        println!(
            "stored: run #{id} of {} in {} (sonotwin history --store {})",
            results.scenario,
            self.store.path().display(),
            self.store.path().display()
        );
        Ok(id)
    }

    pub fn path(&self) -> &Path {
        self.store.path()
    }
}
