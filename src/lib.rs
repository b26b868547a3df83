//! The Sonotwin application: scenario files, trial wiring, campaigns and reports, and the CLI's
//! subcommands. The binary (`src/main.rs`) only parses arguments and dispatches here, so the
//! end-to-end tests in `tests/` drive exactly what users run.

pub mod baselines;
pub mod calibrate;
pub mod campaign;
pub mod cluster;
pub mod cmd;
pub mod dataset;
pub mod faults;
pub mod interrupt;
pub mod learned;
pub mod merge;
pub mod output;
pub mod policies;
pub mod policy_table;
pub mod record;
pub mod report;
pub mod safety_report;
pub mod scenario;
pub mod shard;
pub mod suite;
pub mod trial;
