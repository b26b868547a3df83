//! `sonotwin._native`: the twin's closed loop behind a Python interface. The `sonotwin` Python
//! package (`python/sonotwin/`) builds the Gymnasium environments and `evaluate` on it.
//!
//! - [`env`]: one trial at a time as a stepped environment; `step_many` steps several at once
//!   with the GIL released.
//! - [`evaluate`]: a scenario's campaign with a Python policy in the loop.
//! - [`expert`]: the scripted expert as a Python policy (the Python path checked against Rust).
//! - [`labels`]: behaviour-cloning labels of recorded motions, as the loop labels them.
//!
//! Every trial runs through the same `scenarios` code as `sonotwin run`, so its seeds, loop and
//! records are the campaign's.

pub mod action;
pub mod convert;
pub mod env;
pub mod episode;
pub mod evaluate;
pub mod expert;
pub mod feed;
pub mod labels;

use pyo3::prelude::*;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<env::Env>()?;
    m.add_class::<expert::Expert>()?;
    m.add_function(wrap_pyfunction!(env::step_many, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(labels::label_motions, m)?)?;
    m.add("ACTION_COUNT", action::ACTION_COUNT)?;
    m.add("GOAL_BONUS", env::GOAL_BONUS)?;
    m.add("STOP_PENALTY", env::STOP_PENALTY)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
