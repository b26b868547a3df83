//! `sonotwin report RESULTS.json... --out DIR`: the campaign report (one self-contained HTML
//! page, each figure also as SVG and PNG), and the wiring `run --report DIR` shares: the results
//! store for the trend and each run's build, the machine, the time.

use std::path::{Path, PathBuf};

use anyhow::Result;

use report::{ReportInput, ReportRun};
use scenarios::store::{ResultsStore, RunFilter, StoredRun, STORE_FILE_NAME};

#[derive(clap::Args)]
pub struct ReportArgs {
    /// Results files: a campaign's results, a `run --baselines` table or a suite's results of
    /// one task. Their runs are shown side by side in the order given, the first as the
    /// baseline of the change table.
    #[arg(required = true, value_name = "RESULTS.json")]
    pub results: Vec<PathBuf>,
    /// The report's folder: index.html and figures/*.svg|png. A new or empty folder, or an
    /// earlier report's (replaced whole); anything else is refused.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// The results store the trend and each run's build come from (default: $SONOTWIN_STORE,
    /// else sonotwin-runs.sqlite beside the first results file, else
    /// results/sonotwin-runs.sqlite). Only read.
    #[arg(long, value_name = "FILE")]
    pub store: Option<PathBuf>,
    /// A Rerun recording (.rrd) of these runs to link from the page (repeatable).
    #[arg(long = "rrd", value_name = "FILE")]
    pub recordings: Vec<PathBuf>,
}

pub fn run(a: ReportArgs) -> Result<()> {
    // Every input is read and checked, and the folder too, before anything is drawn.
    report::check_out_dir(&a.out)?;
    let mut runs = Vec::new();
    for path in &a.results {
        runs.extend(report::read_runs(path)?);
    }
    for rrd in &a.recordings {
        if !rrd.is_file() {
            anyhow::bail!("--rrd {}: no such file", rrd.display());
        }
    }
    let store = a.store.clone().or_else(|| {
        let beside = a.results[0]
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .join(STORE_FILE_NAME);
        (std::env::var_os(super::store::STORE_ENV).is_none() && beside.is_file()).then_some(beside)
    });
    let store = super::store::named_or_default(store.as_deref());
    write(runs, &store, a.recordings, &a.out)
}

/// A run this build has just made (the campaign commands' `--report`).
pub fn this_build(
    label: String,
    results: &scenarios::results::CampaignResults,
    source: Option<&Path>,
    store_id: Option<i64>,
) -> ReportRun {
    ReportRun {
        label,
        results: results.clone(),
        source: source.map(Path::to_path_buf),
        software_version: Some(super::store::software_version()),
        store_id,
    }
}

/// The store a report of a campaign reads its trend from: the one the campaign was stored in,
/// else the one `history` reads.
pub fn store_of(store: Option<&super::store::RunStore>) -> PathBuf {
    store.map_or_else(
        || super::store::named_or_default(None),
        |s| s.path().to_path_buf(),
    )
}

/// Fills in what the store knows of `runs` (each run's build and id, the first run's trend),
/// draws the report into `out` and says where it is.
pub fn write(
    mut runs: Vec<ReportRun>,
    store_path: &Path,
    recordings: Vec<PathBuf>,
    out: &Path,
) -> Result<()> {
    report::check_runs(&mut runs)?;
    let (trend, trend_source) = match open_existing(store_path)? {
        None => (
            Vec::new(),
            format!("no results store at {}", store_path.display()),
        ),
        Some(store) => {
            for run in runs.iter_mut() {
                if let Some(stored) = find_stored(&store, run)? {
                    run.store_id.get_or_insert(stored.id);
                    run.software_version.get_or_insert(stored.software_version);
                }
            }
            let mut trend = store.runs(&RunFilter {
                scenario_hash: runs[0].results.scenario_hash.clone(),
                complete_only: true,
                limit: Some(50),
                ..RunFilter::default()
            })?;
            trend.reverse();
            (trend, format!("results store {}", store_path.display()))
        }
    };
    let input = ReportInput {
        runs,
        trend,
        trend_source,
        recordings,
        generated_by: format!("sonotwin {}", super::store::software_version()),
        machine: machine(),
        generated_at: jiff::Timestamp::now()
            .round(jiff::Unit::Second)?
            .to_string(),
    };
    let written = report::write_report(&input, out)?;
    println!(
        "report: {} ({} figures, each also as SVG and PNG in {}); open it in a browser",
        written.index.display(),
        written.figures.len() / 2,
        out.join("figures").display()
    );
    Ok(())
}

/// The store at `path` when there is one (a report never creates a store).
fn open_existing(path: &Path) -> Result<Option<ResultsStore>> {
    if !path.is_file() {
        return Ok(None);
    }
    Ok(Some(ResultsStore::open(path)?))
}

/// The stored run that is `run`: same scenario hash, seed and trial count, and the same wall
/// time to the bit (which no two campaigns share).
fn find_stored(store: &ResultsStore, run: &ReportRun) -> Result<Option<StoredRun>> {
    let Some(hash) = run.results.scenario_hash.clone() else {
        return Ok(None);
    };
    let candidates = store.runs(&RunFilter {
        scenario_hash: Some(hash),
        ..RunFilter::default()
    })?;
    Ok(candidates.into_iter().find(|s| {
        s.seed == run.results.seed
            && s.trials as usize == run.results.trials.len()
            && s.wall_time_s.to_bits() == run.results.wall_time_s.to_bits()
    }))
}

/// This machine, as the provenance names it.
fn machine() -> String {
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    format!(
        "{} ({cores} cores)",
        scenarios::results::cpu_model().unwrap_or_else(|| "unknown CPU".into())
    )
}
