//! The campaign engine: what a scenario file says, how a trial is wired from it (twin, phantom,
//! imager, policy, faults), how a campaign runs its trials (threads, shards, interrupts), and
//! what comes out (results, the safety report, text tables, Rerun recordings, datasets).
//!
//! The data path, top to bottom: [`scenario`] parses and checks a file; [`trial`] builds the
//! campaign's shared context and one trial's world; [`run`] runs a trial in-process or through
//! the driver ([`link_trial`], over [`station`]); [`campaign`] runs many and summarises them with
//! [`report`] and [`safety_report`] into the [`results`] format; [`merge`] joins shards; [`store`]
//! keeps every run in a results store (SQLite), and [`history`] reads runs over time from it;
//! [`rollout`] measures the world-model imager's closed-loop frames against the twin's B-mode.
//!
//! It depends on the library crates (`controllers`, `sim`, `phantoms`, `drivers`, `worldmodel`,
//! `faults`) and must never import the application (`sonotwin`'s CLI): commands parse
//! arguments, call in here and print.

pub mod baselines;
pub mod calibrate;
pub mod campaign;
pub mod cluster;
pub mod dataset;
pub mod deploy;
pub mod evaluator;
pub mod history;
pub mod interrupt;
pub mod learned;
pub mod link_trial;
pub mod merge;
pub mod policies;
pub mod policy_table;
pub mod record;
pub mod report;
pub mod results;
pub mod rollout;
pub mod run;
pub mod safety_report;
pub mod scenario;
pub mod shard;
pub mod station;
pub mod store;
pub mod strip;
pub mod suite;
pub mod trial;
pub mod validate;
