//! What the training and evaluation commands share: libtorch's thread count, loading a dataset
//! with its path in the error, and the progress bar with loss and samples/s.

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use worldmodel::data::Dataset;

pub(crate) fn set_threads(n: i32) {
    if n > 0 {
        tch::set_num_threads(n);
    }
}

pub(crate) fn load_dataset(path: &std::path::Path) -> Result<Dataset> {
    Dataset::load(path).with_context(|| format!("loading dataset {}", path.display()))
}

/// A bar showing loss and samples/s.
pub(crate) fn bar(total: u64, done: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(total);
    pb.set_style(
        ProgressStyle::with_template(&format!(
            "{what} {{bar:30}} {{pos}}/{{len}} {{msg}} [{{elapsed_precise}} < {{eta_precise}}]"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb.set_position(done);
    pb
}
