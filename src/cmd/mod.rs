//! One module per subcommand; each owns its argument struct.

pub mod calibrate;
pub mod compare;
pub mod dataset;
pub mod demo;
pub mod deploy;
pub mod eval;
pub mod history;
pub mod import;
pub mod kinematics;
pub mod merge;
pub mod rank;
pub mod regress;
pub mod render;
pub mod report;
pub mod rollout;
pub mod run;
pub mod serve;
pub mod slurm;
pub mod store;
pub mod train;
pub mod train_policy;
pub mod training;
pub mod visual;
