//! `sonotwin merge PARTS... --out results.json`: the part files of a sharded campaign as one
//! campaign's results, with the tables a single run prints (see [`scenarios::merge`]).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};

use crate::output::OutputPath;
use scenarios::report::read_results;

#[derive(clap::Args)]
pub struct MergeArgs {
    /// Part files (`sonotwin run --shard I/N --out ...`), or folders whose `*.json` are parts.
    #[arg(required = true)]
    pub parts: Vec<PathBuf>,
    /// Write the merged results JSON here (atomically; not one of the parts).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub store: super::store::StoreFlags,
}

pub fn run(a: MergeArgs) -> Result<()> {
    let out = OutputPath::check_optional("--out", a.out.as_deref())?;
    let mut store = a.store.open(a.out.as_deref())?;
    let files = scenarios::merge::part_files(&a.parts).context("listing the part files")?;
    if files.is_empty() {
        bail!(
            "no part files in {}: expected results files of `sonotwin run --shard I/N`",
            a.parts
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if let Some(out) = &out {
        let target = std::fs::canonicalize(out.path()).ok();
        if let Some(f) = files
            .iter()
            .find(|f| target.is_some() && std::fs::canonicalize(f).ok() == target)
        {
            bail!(
                "--out {} is one of the parts ({}): writing the merge there would lose that \
                 part; name another file",
                out.path().display(),
                f.display()
            );
        }
    }
    let parts = files
        .iter()
        .map(|f| read_results(f).map(|r| (f.clone(), r)))
        .collect::<Result<Vec<_>>>()?;
    // The scenario the shards ran, where the parts name it and it still loads: its checkpoints
    // are the stored run's policy.
    let scenario = parts
        .iter()
        .find_map(|(_, r)| r.shard.as_ref()?.scenario_file.clone())
        .and_then(|f| scenarios::scenario::Scenario::load(std::path::Path::new(&f)).ok());
    let merged = scenarios::merge::merge(parts)?;
    println!(
        "merged {} parts of {} shard(s): {} trials of {} (seed {})",
        merged.parts,
        merged.shards,
        merged.results.trials.len(),
        merged.results.scenario,
        merged.results.seed
    );
    if merged.cpus.len() > 1 {
        println!(
            "note: the parts ran on {} CPU models ({}). Learned models' arithmetic (MKL, \
             oneDNN) picks its kernels by the CPU's instruction set, so records of a learned \
             policy or imager may differ in the last digits from a run on one model; pin the \
             array to one CPU type (--sbatch-arg=--constraint=...) to compare them bit for bit",
            merged.cpus.len(),
            merged.cpus.join("; ")
        );
    }
    crate::cmd::run::print_results(&merged.results);
    if let Some(out) = &out {
        out.write_json(&merged.results)?;
        println!("results: {}", out.path().display());
    }
    if let Some(store) = &mut store {
        store.append(&merged.results, scenario.as_ref(), a.out.as_deref())?;
    }
    Ok(())
}
