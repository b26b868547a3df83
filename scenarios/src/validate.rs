//! Limits on what one run takes (trial and thread counts), checked where they are read: from a
//! scenario field, a flag or a suite, before any work starts.

use anyhow::{bail, Result};

/// The most trials one run takes. Each finished trial is kept in memory until the results are
/// written (a few kB each); beyond this, split the campaign into shards with their own seeds or
/// trial ranges.
pub const MAX_TRIALS: u32 = 100_000;

/// Worker threads beyond this many per core only add contention (trials are CPU-bound).
pub const MAX_THREADS_PER_CORE: usize = 4;

/// `what` (a flag or a field) = `trials` must be in `1..=MAX_TRIALS`.
pub fn validate_trials(what: &str, trials: u32) -> Result<()> {
    if trials == 0 {
        bail!("{what} = 0: expected at least 1 trial");
    }
    if trials > MAX_TRIALS {
        bail!(
            "{what} = {trials}: expected at most {MAX_TRIALS} trials in one run (results are \
             kept in memory until written); split larger campaigns into runs with other seeds"
        );
    }
    Ok(())
}

/// `what` (a flag or a field) = `threads` must be 0 (one per core) or at most
/// [`MAX_THREADS_PER_CORE`] per core.
pub fn validate_threads(what: &str, threads: usize) -> Result<()> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let max = (cores * MAX_THREADS_PER_CORE).max(8);
    if threads > max {
        bail!(
            "{what} = {threads}: expected 0 (one per core) or 1..={max} on this machine \
             ({cores} cores); more threads than that only contend for the cores"
        );
    }
    Ok(())
}
