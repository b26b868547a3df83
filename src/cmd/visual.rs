//! `sonotwin dataset visual`, `sonotwin train visual`, `sonotwin eval visual`: the visual policy's
//! data, training and offline metrics (`worldmodel::visual`).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::ProgressBar;
use worldmodel::visual::{
    evaluate, train, OfflineMetrics, TrainConfig, VisualConfig, VisualDataset, VisualModel,
};

use scenarios::dataset::{collect_visual, VisualCollectConfig};
use scenarios::scenario::Scenario;

#[derive(Args, Debug)]
pub struct CollectArgs {
    /// The scenario whose loop is recorded (task, calibration, control, decision rate, starts).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Output folder (created; must be empty unless --force).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = VisualCollectConfig::default().trajectories)]
    pub trajectories: usize,
    /// Time budget per trajectory (it ends once every goal is reached).
    #[arg(long, default_value_t = VisualCollectConfig::default().seconds)]
    pub seconds: f64,
    /// People: "train" or "generated:SEED:COUNT" (new people from the phantom generator).
    #[arg(long, default_value_t = VisualCollectConfig::default().subjects)]
    pub subjects: String,
    /// Start offsets this many times the scenario's.
    #[arg(long, default_value_t = VisualCollectConfig::default().start_scale)]
    pub start_scale: f64,
    /// Probability of a random moving action per expert decision (DART noise).
    #[arg(long, default_value_t = VisualCollectConfig::default().noise)]
    pub noise: f64,
    /// Probability of a small random step instead of a stop the driver could make.
    #[arg(long, default_value_t = VisualCollectConfig::default().linger)]
    pub linger: f64,
    /// DAgger: this visual checkpoint drives --learner-share of the segments.
    #[arg(long)]
    pub learner: Option<PathBuf>,
    #[arg(long, default_value_t = VisualCollectConfig::default().learner_share)]
    pub learner_share: f64,
    #[arg(long, default_value_t = VisualCollectConfig::default().segment_s)]
    pub segment_s: f64,
    #[arg(long, default_value_t = VisualCollectConfig::default().seed)]
    pub seed: u64,
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Replace the visual dataset already in --out.
    #[arg(long)]
    pub force: bool,
    #[arg(long)]
    pub quiet: bool,
}

pub fn collect(a: CollectArgs) -> Result<()> {
    let cfg = VisualCollectConfig {
        scenario: a.scenario,
        out: a.out,
        trajectories: a.trajectories,
        seconds: a.seconds,
        subjects: a.subjects,
        start_scale: a.start_scale,
        noise: a.noise,
        linger: a.linger,
        learner: a.learner,
        learner_share: a.learner_share,
        segment_s: a.segment_s,
        seed: a.seed,
        threads: a.threads,
        progress: !a.quiet,
        force: a.force,
    };
    let r = collect_visual(&cfg)?;
    let learner = if cfg.learner.is_some() {
        format!(
            "; learner drove {:.1} % of decisions, agreed with the labeller at {:.1} %",
            100.0 * r.learner_share,
            100.0 * r.agreement
        )
    } else {
        String::new()
    };
    println!(
        "{}: {} trajectories ({} reached every goal, {} skipped: start out of reach), {} decisions, {} stop positives{learner}; {:.1} s wall",
        cfg.out.display(),
        r.trajectories,
        r.completed,
        r.skipped,
        r.steps,
        r.stop_positives,
        r.wall_s
    );
    Ok(())
}

#[derive(Args, Debug)]
pub struct TrainVisualArgs {
    /// Visual datasets (repeat the flag: DART data, then each DAgger round's).
    #[arg(long = "data", required = true)]
    pub data: Vec<PathBuf>,
    /// The scenario whose calibration the labels were scored with (the loop's).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Checkpoint to write (`<out>.safetensors` + `<out>.toml`).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue from this checkpoint instead of a fresh network.
    #[arg(long)]
    pub init: Option<PathBuf>,
    #[arg(long, default_value_t = TrainConfig::default().epochs)]
    pub epochs: usize,
    #[arg(long, default_value_t = TrainConfig::default().batch_size)]
    pub batch: usize,
    #[arg(long, default_value_t = TrainConfig::default().lr)]
    pub lr: f64,
    #[arg(long, default_value_t = TrainConfig::default().seed)]
    pub seed: u64,
    /// A tiny network (tests and smoke runs).
    #[arg(long)]
    pub tiny: bool,
    /// Decisions between a frame and the one it is differenced with (new networks only).
    #[arg(long, default_value_t = worldmodel::visual::FeatureConfig::default().diff_lag)]
    pub diff_lag: usize,
    /// Decisions of measured motion summed into the motion cue (new networks only).
    #[arg(long, default_value_t = worldmodel::visual::FeatureConfig::default().motion_window)]
    pub motion_window: usize,
    /// Held-out visual dataset for the offline metrics after training.
    #[arg(long)]
    pub eval: Option<PathBuf>,
    /// Intra-op threads of libtorch.
    #[arg(long, default_value_t = 2)]
    pub torch_threads: i32,
    /// Replace an existing checkpoint at --out.
    #[arg(long)]
    pub force: bool,
    #[arg(long)]
    pub quiet: bool,
}

fn load_all(paths: &[PathBuf]) -> Result<Vec<VisualDataset>> {
    paths
        .iter()
        .map(|p| VisualDataset::load(p).with_context(|| format!("--data {}", p.display())))
        .collect()
}

pub fn train_visual(a: TrainVisualArgs) -> Result<()> {
    tch::set_num_threads(a.torch_threads.max(1));
    let scenario = Scenario::load(&a.scenario)?;
    let ctx_cal = scenario.load_calibration()?;
    let (weights, _) = worldmodel::checkpoint::checkpoint_paths(&a.out);
    if weights.exists() && !a.force && a.init.as_deref() != Some(a.out.as_path()) {
        bail!(
            "--out {}: a checkpoint is already there; pass --force to replace it",
            a.out.display()
        );
    }
    let data = load_all(&a.data)?;
    let task = scenario.task.phantom_task();
    for (d, p) in data.iter().zip(&a.data) {
        if d.task != task.name() {
            bail!(
                "--data {}: a {} dataset, the scenario is {}",
                p.display(),
                d.task,
                task.name()
            );
        }
    }
    let device = worldmodel::default_device();
    let mut model = match &a.init {
        Some(p) => {
            VisualModel::load(p, device).with_context(|| format!("--init {}", p.display()))?
        }
        None => {
            let mut cfg = VisualConfig {
                seed: a.seed,
                features: worldmodel::visual::FeatureConfig {
                    diff_lag: a.diff_lag,
                    motion_window: a.motion_window,
                },
                ..VisualConfig::default()
            };
            if a.tiny {
                cfg.net = worldmodel::visual::net::VisualNetConfig::tiny();
            }
            VisualModel::new(cfg, task.name(), task.goal_count(), ctx_cal.clone(), device)?
        }
    };
    if model.calibration != ctx_cal {
        bail!("--init: the checkpoint's calibration differs from the scenario's");
    }
    let cfg = TrainConfig {
        epochs: a.epochs,
        batch_size: a.batch,
        lr: a.lr,
        seed: a.seed,
        ..TrainConfig::default()
    };
    let refs: Vec<&VisualDataset> = data.iter().collect();
    let rows: usize = refs.iter().map(|d| d.len()).sum();
    eprintln!(
        "training the visual policy ({} parameters) on {rows} decisions, {} epochs",
        model.parameters(),
        cfg.epochs
    );
    let bar = if a.quiet {
        ProgressBar::hidden()
    } else {
        super::training::bar(0, 0, "train visual")
    };
    let mut ema = None::<f64>;
    let report = train(&mut model, &refs, &cfg, &mut |p| {
        bar.set_length(p.total_steps as u64);
        bar.set_position(p.step as u64);
        let e = ema.map_or(p.loss, |e| 0.98 * e + 0.02 * p.loss);
        ema = Some(e);
        if p.step % 20 == 0 {
            bar.set_message(format!("epoch {} loss {e:.3}", p.epoch + 1));
        }
    })?;
    bar.finish_and_clear();
    model.save(&a.out)?;
    println!(
        "{}: {} steps on {} decisions in {:.0} s; loss per epoch {}; stop positive weight {:.1}",
        a.out.display(),
        report.steps,
        report.rows,
        report.wall_s,
        report
            .epoch_loss
            .iter()
            .map(|l| format!("{l:.3}"))
            .collect::<Vec<_>>()
            .join(" "),
        report.pos_weight
    );
    if let Some(e) = &a.eval {
        let held = VisualDataset::load(e).with_context(|| format!("--eval {}", e.display()))?;
        let m = evaluate(&model, &[&held], 0.8)?;
        print!("{}", metrics_table(&[(a.out.display().to_string(), m)]));
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct EvalVisualArgs {
    /// Visual checkpoints (repeat the flag).
    #[arg(long = "model", required = true)]
    pub models: Vec<PathBuf>,
    /// Held-out visual dataset(s).
    #[arg(long = "data", required = true)]
    pub data: Vec<PathBuf>,
    #[arg(long, default_value_t = 0.8)]
    pub stop_threshold: f64,
    /// Write the metrics as JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, default_value_t = 2)]
    pub torch_threads: i32,
}

pub fn eval_visual(a: EvalVisualArgs) -> Result<()> {
    let out = crate::output::OutputPath::check_optional("--out", a.out.as_deref())?;
    tch::set_num_threads(a.torch_threads.max(1));
    let data = load_all(&a.data)?;
    let refs: Vec<&VisualDataset> = data.iter().collect();
    let mut rows = Vec::new();
    for p in &a.models {
        let model = VisualModel::load(p, worldmodel::default_device())
            .with_context(|| format!("--model {}", p.display()))?;
        rows.push((
            p.display().to_string(),
            evaluate(&model, &refs, a.stop_threshold)?,
        ));
    }
    print!("{}", metrics_table(&rows));
    if let Some(out) = &out {
        let json: Vec<serde_json::Value> = rows
            .iter()
            .map(|(n, m)| serde_json::json!({ "model": n, "metrics": m }))
            .collect();
        out.write_json(&json)?;
    }
    Ok(())
}

/// Offline metrics, each next to its no-skill baseline.
pub fn metrics_table(rows: &[(String, OfflineMetrics)]) -> String {
    let mut s = String::from(
        "model | decisions | axis acc (majority) | balanced axis acc | action acc | improving (random) | stop P / R @ thr\n",
    );
    for (name, m) in rows {
        s.push_str(&format!(
            "{name} | {} | {:.3} ({:.3}) | {:.3} | {:.3} | {:.3} ({:.3}) | {:.3} / {:.3} @ {:.2} ({} positives)\n",
            m.rows,
            m.axis_accuracy,
            m.majority_axis_rate,
            m.balanced_axis_accuracy,
            m.action_accuracy,
            m.improving_share,
            m.random_improving_share,
            m.stop_precision,
            m.stop_recall,
            m.stop_threshold,
            m.stop_positives
        ));
    }
    s
}
