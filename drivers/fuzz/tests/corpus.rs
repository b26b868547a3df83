//! Replays the fuzz corpus on stable: every file of `corpus/protocol/` (the committed seeds, plus
//! whatever a local `cargo fuzz run` added) and of `artifacts/protocol/` (crashes `cargo fuzz`
//! saved, if any) goes through the fuzz target's body. CI runs this where no nightly toolchain
//! is available for `cargo fuzz`.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

fn files(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut v: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    v.sort();
    v
}

#[test]
fn every_corpus_input_and_artifact_replays_cleanly() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let corpus = files(&root.join("corpus/protocol"));
    // The committed seeds: real commands and replies of every kind, a whole session, and
    // hostile input (garbage, invalid UTF-8, oversized and split lines).
    assert!(
        corpus.len() >= 40,
        "only {} inputs in corpus/protocol",
        corpus.len()
    );
    let artifacts = files(&root.join("artifacts/protocol"));
    let mut failed = Vec::new();
    for path in corpus.iter().chain(&artifacts) {
        let data = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        if catch_unwind(AssertUnwindSafe(|| drivers_fuzz::protocol(&data))).is_err() {
            failed.push(path.display().to_string());
        }
    }
    assert!(
        failed.is_empty(),
        "inputs that break an invariant: {failed:#?}"
    );
}
