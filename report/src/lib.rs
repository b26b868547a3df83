//! The campaign report: one self-contained `index.html` (every figure inline as SVG, frame
//! strips as PNG data URLs, no network) plus each figure as SVG and PNG under `figures/`, for
//! papers and slides.
//!
//! The stages, in order: [`input`] reads and checks the runs (before anything is drawn),
//! [`figures`] draws each figure once per backend with plotters, [`html`] lays out the page,
//! and [`write_report`] puts it all in a fresh folder beside the target and swaps it in, so
//! the target holds either the previous report or the whole new one, never half of one.

pub mod figures;
pub mod html;
pub mod input;

use std::path::{Path, PathBuf};

use thiserror::Error;

pub use input::{check_runs, read_runs, ReportInput, ReportRun};

/// The file that marks a folder as a Sonotwin report, so a later report may replace it
/// (and nothing else is ever replaced).
pub const MARKER: &str = ".sonotwin-report";

#[derive(Debug, Error)]
pub enum ReportError {
    #[error("{file}: {why}")]
    Input { file: PathBuf, why: String },
    #[error("no runs to report: give at least one results file")]
    NoRuns,
    #[error("runs of different tasks: {0}")]
    MixedTasks(String),
    #[error(
        "--out {0}: exists and is not a Sonotwin report (no {MARKER} inside); choose a new or \
         empty folder, or an earlier report's folder, so nothing of yours is overwritten"
    )]
    NotAReport(PathBuf),
    #[error("--out {path}: {why}")]
    Out { path: PathBuf, why: String },
    #[error("drawing figure {figure}: {why}")]
    Draw { figure: &'static str, why: String },
}

/// What [`write_report`] wrote.
#[derive(Clone, Debug)]
pub struct Written {
    pub index: PathBuf,
    pub figures: Vec<PathBuf>,
}

/// Checks that a report may be written to `out`: a new path, an empty folder or an earlier
/// report, with a parent folder that exists. Call it before a campaign, so a bad `--report`
/// costs no trials.
pub fn check_out_dir(out: &Path) -> Result<(), ReportError> {
    let err = |why: String| ReportError::Out {
        path: out.to_path_buf(),
        why,
    };
    match std::fs::symlink_metadata(out) {
        Ok(m) if m.is_dir() => {
            let empty = std::fs::read_dir(out)
                .map_err(|e| err(format!("cannot read it: {e}")))?
                .next()
                .is_none();
            if !empty && !out.join(MARKER).is_file() {
                return Err(ReportError::NotAReport(out.to_path_buf()));
            }
        }
        Ok(_) => return Err(err("exists and is not a folder".into())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(err(format!("cannot look at it: {e}"))),
    }
    let parent = parent_of(out);
    if !parent.is_dir() {
        return Err(err(format!(
            "its parent folder {} does not exist",
            parent.display()
        )));
    }
    Ok(())
}

fn parent_of(out: &Path) -> PathBuf {
    match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Draws every figure and writes the report to `out` (see the module doc for the order).
pub fn write_report(input: &ReportInput, out: &Path) -> Result<Written, ReportError> {
    if input.runs.is_empty() {
        return Err(ReportError::NoRuns);
    }
    check_out_dir(out)?;
    let figures = figures::Kind::ALL
        .iter()
        .map(|&k| {
            figures::render(k, input).map_err(|e| ReportError::Draw {
                figure: k.id(),
                why: e.0,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let page = html::page(input, &figures, out);
    let err = |why: String| ReportError::Out {
        path: out.to_path_buf(),
        why,
    };
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "report".into());
    let parent = parent_of(out);
    let staging = tempfile::Builder::new()
        .prefix(&format!(".{name}.writing-"))
        .tempdir_in(&parent)
        .map_err(|e| err(format!("cannot make a folder beside it: {e}")))?;
    let fig_dir = staging.path().join("figures");
    std::fs::create_dir(&fig_dir).map_err(|e| err(e.to_string()))?;
    let mut written = Vec::new();
    for f in &figures {
        for (ext, bytes) in [("svg", f.svg.as_bytes()), ("png", f.png.as_slice())] {
            let rel = PathBuf::from("figures").join(format!("{}.{ext}", f.kind.id()));
            std::fs::write(staging.path().join(&rel), bytes)
                .map_err(|e| err(format!("writing {}: {e}", rel.display())))?;
            written.push(out.join(rel));
        }
    }
    std::fs::write(staging.path().join("index.html"), page)
        .map_err(|e| err(format!("writing index.html: {e}")))?;
    std::fs::write(
        staging.path().join(MARKER),
        "written by `sonotwin report`; a later report may replace this folder\n",
    )
    .map_err(|e| err(e.to_string()))?;
    swap_in(staging, out).map_err(err)?;
    Ok(Written {
        index: out.join("index.html"),
        figures: written,
    })
}

/// Moves the finished `staging` folder to `out`, replacing an earlier report (or an empty
/// folder) there: the old one is moved aside first and removed only once the new one is in.
fn swap_in(staging: tempfile::TempDir, out: &Path) -> Result<(), String> {
    let parent = parent_of(out);
    let aside = if out.exists() {
        let old = tempfile::Builder::new()
            .prefix(".report.old-")
            .tempdir_in(&parent)
            .map_err(|e| format!("cannot make a folder beside it: {e}"))?
            .keep();
        let old_report = old.join("report");
        std::fs::rename(out, &old_report)
            .map_err(|e| format!("cannot move the earlier report aside: {e}"))?;
        Some((old, old_report))
    } else {
        None
    };
    let staged = staging.keep();
    if let Err(e) = std::fs::rename(&staged, out) {
        // Put the earlier report back; the new one stays beside it for a look.
        if let Some((_, old_report)) = &aside {
            let _ = std::fs::rename(old_report, out);
        }
        return Err(format!(
            "cannot move the new report into place ({e}); it is in {}",
            staged.display()
        ));
    }
    if let Some((old, _)) = aside {
        let _ = std::fs::remove_dir_all(old);
    }
    Ok(())
}
