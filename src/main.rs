//! `sonotwin`: the command-line application that wires the twin, the drivers and the models to
//! the closed loop.

use anyhow::Result;
use clap::{Parser, Subcommand};

use sonotwin::cmd;

#[derive(Parser)]
#[command(
    name = "sonotwin",
    version,
    about = "Digital-twin testbed for robotic neck ultrasound"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Forward kinematics: joint sets in degrees (stdin or --deg) to poses as JSON lines.
    Fk(cmd::kinematics::FkArgs),
    /// Inverse kinematics: poses to joint sets in degrees.
    Ik(cmd::kinematics::IkArgs),
    /// Scripted motion of the physics twin, printing joints, pose and wrench.
    Demo(cmd::demo::DemoArgs),
    /// Render one B-mode image of a phantom subject at a probe pose.
    Render(cmd::render::RenderArgs),
    /// Serve the twin over the RealMan RM65 JSON/TCP controller protocol (or, with
    /// --bench-client, measure the driver's streaming period on loopback).
    #[command(name = "serve-rm65")]
    ServeRm65(cmd::serve::ServeArgs),
    /// Run a scenario campaign: trials in parallel, success and safety tables, JSON results
    /// (on a real arm: a recorded session, one trial at a time, after preflight).
    Run(cmd::run::RunArgs),
    /// Connect to a real arm (or a served twin) and check it against a deployment scenario:
    /// controller version, joint limits, tool and payload, F/T in free air, reach, errors,
    /// link timing. Non-zero on any failure.
    Preflight(cmd::deploy::PreflightArgs),
    /// Give the verdicts of a session recorded with `[judge] kind = "record"`, stop by stop.
    Label(cmd::deploy::LabelArgs),
    /// Merge the part files of a sharded campaign (`run --shard I/N`) into one campaign's
    /// results, refusing missing or duplicated trials.
    Merge(cmd::merge::MergeArgs),
    /// Write (and with --submit, submit) a Slurm job array that runs a campaign in shards, its
    /// merge job, and a Kubernetes Indexed Job of the same shards.
    Slurm(cmd::slurm::SlurmArgs),
    /// Compare two results files goal by goal, with confidence intervals.
    Compare(cmd::compare::CompareArgs),
    /// The runs in the results store (every `run --out` and `merge --out` lands there), with
    /// success per goal and its change from the previous run of the scenario.
    History(cmd::history::HistoryArgs),
    /// The latest stored run against a baseline run; exits non-zero on a significant drop.
    Regress(cmd::regress::RegressArgs),
    /// Append existing results files to the results store.
    Import(cmd::import::ImportArgs),
    /// Write the report of results files: one self-contained HTML page with figures (success
    /// with intervals, goals, force, safety, frames, the stored trend), each also SVG and PNG.
    Report(cmd::report::ReportArgs),
    /// Fit the action-primitive calibration (bin boundaries, scales, steps) from sweeps.
    Calibrate(cmd::calibrate::CalibrateArgs),
    /// Trajectory datasets for the world model: generate on the twin, or inspect.
    Dataset(cmd::dataset::DatasetArgs),
    /// Train the learned models: the VAE, the world model, the policy.
    Train(cmd::train::TrainArgs),
    /// Evaluate the learned models (world model: paper section IV-B; policy: Table II).
    Eval(cmd::eval::EvalArgs),
}

/// Whether log lines on stderr may carry ANSI colour codes: only on a terminal (piped into a file
/// or another program the codes are garbage in the text), and never with `NO_COLOR` set to a
/// non-empty value (<https://no-color.org>).
fn log_colours() -> bool {
    use std::io::IsTerminal;
    let no_color = std::env::var_os("NO_COLOR").is_some_and(|v| !v.is_empty());
    std::io::stderr().is_terminal() && !no_color
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(log_colours())
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Fk(a) => cmd::kinematics::fk(a),
        Command::Ik(a) => cmd::kinematics::ik(a),
        Command::Demo(a) => cmd::demo::run(a),
        Command::Render(a) => cmd::render::run(a),
        Command::ServeRm65(a) => cmd::serve::run(a),
        Command::Run(a) => cmd::run::run(a),
        Command::Preflight(a) => cmd::deploy::preflight(a),
        Command::Label(a) => cmd::deploy::label(a),
        Command::Merge(a) => cmd::merge::run(a),
        Command::Slurm(a) => cmd::slurm::run(a),
        Command::Compare(a) => cmd::compare::run(a),
        Command::History(a) => cmd::history::run(a),
        Command::Regress(a) => cmd::regress::run(a),
        Command::Import(a) => cmd::import::run(a),
        Command::Report(a) => cmd::report::run(a),
        Command::Calibrate(a) => cmd::calibrate::run(a),
        Command::Dataset(a) => cmd::dataset::run(a),
        Command::Train(a) => cmd::train::run(a),
        Command::Eval(a) => cmd::eval::run(a),
    }
}
