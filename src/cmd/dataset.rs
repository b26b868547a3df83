//! `sonotwin dataset generate|info`: trajectory datasets from the twin for the world model and
//! the policy (format: `worldmodel::data`).

use std::path::PathBuf;

use anyhow::Result;
use worldmodel::data::{Dataset, Split};

use scenarios::dataset::{dagger, dir_size, generate, DaggerConfig, GenerateConfig, SubjectChoice};

#[derive(clap::Args)]
pub struct DatasetArgs {
    #[command(subcommand)]
    pub command: DatasetCommand,
}

#[derive(clap::Subcommand)]
pub enum DatasetCommand {
    /// Record carotid-directed, thyroid-directed and random-sweep trajectories on the twin.
    Generate(GenerateArgs),
    /// DAgger data: the learned policy of a learned scenario drives (in turns with the expert)
    /// on training subjects, and the expert's answer at every frame becomes its label.
    Dagger(DaggerArgs),
    /// Labelled decisions for the visual policy: the noisy descent expert (or a visual learner)
    /// drives, the clean descent expert labels every decision.
    Visual(super::visual::CollectArgs),
    /// Validate a dataset and print its counts, size and action scales.
    Info(InfoArgs),
}

#[derive(clap::Args)]
pub struct DaggerArgs {
    /// A learned scenario (`[policy] kind = "learned"`): learner, task, starts, control.
    #[arg(long)]
    pub scenario: PathBuf,
    /// The learner's policy checkpoint instead of the scenario's (one scenario, every round).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Output folder (created; must be empty unless --force).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 16)]
    pub trajectories: usize,
    /// Length of each trajectory, seconds of trial time.
    #[arg(long, default_value_t = 45.0)]
    pub seconds: f64,
    /// Probability that the learner drives a segment (the rest the expert drives).
    #[arg(long, default_value_t = 0.7)]
    pub learner_share: f64,
    /// Length of a driving segment, seconds.
    #[arg(long, default_value_t = 1.0)]
    pub segment_s: f64,
    /// Frame size (square) of the recorded frames.
    #[arg(long, default_value_t = 64)]
    pub image_px: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Worker threads (default: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Replace the dataset already in --out.
    #[arg(long)]
    pub force: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(clap::Args)]
pub struct GenerateArgs {
    /// Output folder (created; must be empty unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Trajectories in each of the three groups.
    #[arg(long, default_value_t = GenerateConfig::default().trajectories_per_group)]
    pub trajectories_per_group: usize,
    /// Length of each trajectory, seconds of trial time.
    #[arg(long, default_value_t = GenerateConfig::default().seconds)]
    pub seconds: f64,
    /// Recorded frames per second.
    #[arg(long, default_value_t = GenerateConfig::default().frame_rate_hz)]
    pub frame_rate_hz: f64,
    /// Frame size (square): the 256 px B-mode frame box-averaged down to this.
    #[arg(long, default_value_t = GenerateConfig::default().image_px)]
    pub image_px: usize,
    #[arg(long, default_value_t = GenerateConfig::default().seed)]
    pub seed: u64,
    /// Which subjects: train (train split only), test (held-out only), all (a quarter test).
    #[arg(long, value_enum, default_value_t = SubjectChoice::All)]
    pub subjects: SubjectChoice,
    /// Worker threads (default: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Replace the dataset already in --out.
    #[arg(long)]
    pub force: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(clap::Args)]
pub struct InfoArgs {
    /// Dataset folder (holding dataset.toml).
    pub dir: PathBuf,
}

pub fn run(a: DatasetArgs) -> Result<()> {
    match a.command {
        DatasetCommand::Generate(g) => run_generate(g),
        DatasetCommand::Dagger(d) => run_dagger(d),
        DatasetCommand::Visual(v) => super::visual::collect(v),
        DatasetCommand::Info(i) => run_info(i),
    }
}

fn run_dagger(a: DaggerArgs) -> Result<()> {
    let cfg = DaggerConfig {
        scenario: a.scenario,
        policy: a.policy,
        out: a.out,
        trajectories: a.trajectories,
        seconds: a.seconds,
        learner_share: a.learner_share,
        segment_s: a.segment_s,
        image_px: a.image_px,
        seed: a.seed,
        threads: a.threads,
        progress: !a.quiet,
        force: a.force,
    };
    let r = dagger(&cfg)?;
    println!(
        "{}: {} trajectories, {} frames, {} goal arrivals, {} stop labels; learner drove {:.1} % of steps, proposed the expert's answer at {:.1} %; {:.1} s wall",
        r.root.display(),
        r.trajectories,
        r.frames,
        r.arrivals,
        r.stop_labels,
        100.0 * r.learner_step_share,
        100.0 * r.agreement,
        r.wall_s
    );
    Ok(())
}

fn run_generate(a: GenerateArgs) -> Result<()> {
    let cfg = GenerateConfig {
        out: a.out,
        trajectories_per_group: a.trajectories_per_group,
        seconds: a.seconds,
        frame_rate_hz: a.frame_rate_hz,
        image_px: a.image_px,
        seed: a.seed,
        subjects: a.subjects,
        threads: a.threads,
        progress: !a.quiet,
        force: a.force,
    };
    let r = generate(&cfg)?;
    println!(
        "{}: {} trajectories, {} frames, {:.1} MB, {:.1} s wall",
        r.root.display(),
        r.trajectories,
        r.frames,
        r.bytes as f64 / 1e6,
        r.wall_s
    );
    for (id, end) in &r.early_ends {
        println!("  note: {id} ended before --seconds: {end:?}");
    }
    let dataset = Dataset::load(&r.root)?;
    print_info(&dataset, r.bytes);
    Ok(())
}

fn run_info(a: InfoArgs) -> Result<()> {
    let dataset = Dataset::load(&a.dir)?;
    let bytes = dir_size(&a.dir)?;
    println!("{}", a.dir.display());
    print_info(&dataset, bytes);
    Ok(())
}

/// Counts per group and split, totals, and the action scales training will use.
pub fn print_info(d: &Dataset, bytes: u64) {
    println!(
        "format v{}, {} px, {} Hz{}",
        d.manifest.version,
        d.image_px(),
        d.frame_rate_hz(),
        if d.manifest.source.is_empty() {
            String::new()
        } else {
            format!("\nsource: {}", d.manifest.source)
        }
    );
    println!(
        "{:<9} {:<6} {:>5} {:>8} {:>12} {:>9}",
        "group", "split", "traj", "frames", "avg horizon", "arrivals"
    );
    for (g, s, sum) in d.summary() {
        println!(
            "{:<9} {:<6} {:>5} {:>8} {:>10.1} s {:>9}",
            g.name(),
            s.name(),
            sum.trajectories,
            sum.frames,
            sum.duration_s / sum.trajectories as f64,
            sum.goal_arrivals
        );
    }
    println!(
        "total     {:>12} {:>8}   {:.1} MB on disk",
        d.trajectories.len(),
        d.frame_count(),
        bytes as f64 / 1e6
    );
    let s = d.action_scales();
    let over = if d.split(Split::Train).next().is_some() {
        "train split"
    } else {
        "all trajectories: no train split"
    };
    println!(
        "action scales (RMS of one-frame steps, {over}): x {:.3} y {:.3} z {:.3} mm, rx {:.3} ry {:.3} rz {:.3} deg",
        s[0] * 1e3,
        s[1] * 1e3,
        s[2] * 1e3,
        s[3].to_degrees(),
        s[4].to_degrees(),
        s[5].to_degrees()
    );
    println!("  SI: {s:?}");
}
