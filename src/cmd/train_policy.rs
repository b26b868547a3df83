//! `sonotwin train policy --stage 1|2`: the goal-conditioned axis/bin/stop policy.

use std::path::PathBuf;

use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use worldmodel::data::Group;
use worldmodel::pipeline::{new_policy, policy_data, policy_windows};
use worldmodel::policy::{train_stage1, train_stage2, PolicyConfig, PolicyModel};
use worldmodel::world_model::WorldModel;

use super::training::{bar, load_dataset, set_threads};

#[derive(Args, Debug)]
pub struct PolicyArgs {
    /// 1: supervised on the dataset; 2: actor-critic with the frozen world model as simulator
    /// (continues the stage-1 checkpoint given with --init, or --out).
    #[arg(long)]
    pub stage: u8,
    #[arg(long)]
    pub data: PathBuf,
    /// More training trajectories (repeat the flag), e.g. `sonotwin dataset dagger` data; their
    /// train split is added to --data's (the goal bank and tau_k come from all training data,
    /// tau_k's held-out examples from --data). Each keeps its latent cache in its own folder.
    #[arg(long = "extra-data")]
    pub extra_data: Vec<PathBuf>,
    /// The world model (its frozen VAE makes the latents; stage 2 also rolls it).
    #[arg(long)]
    pub wm: PathBuf,
    /// carotid or thyroid: which directed trajectories and goals.
    #[arg(long)]
    pub task: String,
    /// Checkpoint to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Stage 2: the stage-1 checkpoint to start from (default: --out).
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Policy config TOML (default: the tiny CPU config; `paper` for the paper's).
    #[arg(long)]
    pub config: Option<String>,
    /// The paper's ablation: no goal conditioning.
    #[arg(long)]
    pub no_goal: bool,
    /// Do not feed the previous actions to the network (see `NetConfig::action_history`).
    #[arg(long)]
    pub no_action_history: bool,
    /// Override the config's epochs.
    #[arg(long)]
    pub epochs: Option<usize>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Action calibration (default: the shipped scenarios/calibration/neck.toml).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Stage 2: rollouts start every this many frames of the training trajectories (each
    /// rollout step is a world-model sample, so every frame would take hours on a CPU).
    #[arg(long, default_value_t = 30)]
    pub start_stride: usize,
    /// Stage 2: DDIM steps of each world-model rollout step (the cost of stage 2).
    #[arg(long, default_value_t = 2)]
    pub sim_ddim_steps: usize,
    #[arg(long, default_value_t = 1)]
    pub torch_threads: i32,
}

pub(crate) fn task_group(task: &str) -> Result<Group> {
    match task {
        "carotid" => Ok(Group::Carotid),
        "thyroid" => Ok(Group::Thyroid),
        other => bail!("--task {other:?}: expected carotid or thyroid"),
    }
}

fn config(a: &PolicyArgs) -> Result<PolicyConfig> {
    let mut c = match a.config.as_deref() {
        None | Some("tiny") => PolicyConfig::tiny(),
        Some("paper") => PolicyConfig::paper(),
        Some(path) => PolicyConfig::load(std::path::Path::new(path))?,
    };
    if a.no_goal {
        c.net.goal_conditioning = false;
    }
    if a.no_action_history {
        c.net.action_history = false;
    }
    if let Some(e) = a.epochs {
        c.stage1.epochs = e;
        c.stage2.epochs = e;
    }
    if let Some(s) = a.seed {
        c.stage1.seed = s;
        c.stage2.seed = s;
    }
    Ok(c)
}

pub fn run(a: PolicyArgs) -> Result<()> {
    set_threads(a.torch_threads);
    let group = task_group(&a.task)?;
    let data = load_dataset(&a.data)?;
    let device = worldmodel::default_device();
    let mut wm = WorldModel::load(&a.wm, device)
        .with_context(|| format!("--wm: loading world model {}", a.wm.display()))?;
    wm.sampler = worldmodel::diffusion::Sampler::Ddim {
        steps: a.sim_ddim_steps.max(1),
        eta: 0.0,
    };
    let cache = a
        .cache
        .clone()
        .unwrap_or_else(|| a.data.join("latent_cache"));
    let mut pdata = policy_data(&data, &wm, group, &cache, &mut |_, _| {})?;
    for dir in &a.extra_data {
        let extra = load_dataset(dir)?;
        let more = policy_data(
            &extra,
            &wm,
            group,
            &dir.join("latent_cache"),
            &mut |_, _| {},
        )
        .with_context(|| format!("--extra-data {}", dir.display()))?;
        println!(
            "{}: {} more {} training trajectories",
            dir.display(),
            more.train.len(),
            a.task
        );
        pdata.goal_count = pdata.goal_count.max(more.goal_count);
        pdata.train.extend(more.train);
    }
    let t0 = std::time::Instant::now();
    match a.stage {
        1 => {
            let cal_path = a
                .calibration
                .clone()
                .unwrap_or_else(scenarios::scenario::default_calibration_path);
            let text = std::fs::read_to_string(&cal_path)
                .with_context(|| format!("--calibration {}", cal_path.display()))?;
            let calibration =
                toml::from_str(&text).map_err(|e| anyhow!("{}: {e}", cal_path.display()))?;
            let (mut model, taus) = new_policy(
                &pdata,
                &data,
                config(&a)?,
                calibration,
                wm.config.cdit.latent_px as usize,
                device,
            )?;
            for t in &taus {
                println!(
                    "goal {}: tau {:.4} (true positives {:.2} of {}, false positives {:.2} of {})",
                    t.goal + 1,
                    t.tau,
                    t.true_positive_rate,
                    t.positives,
                    t.false_positive_rate,
                    t.negatives
                );
            }
            let windows = policy_windows(&model, &pdata.train)?;
            let pb = bar(0, 0, "policy stage 1");
            let report = train_stage1(&mut model, &windows, &mut |p| {
                pb.set_length(p.total_steps as u64);
                pb.set_position(p.step as u64);
                if p.step % 20 == 0 {
                    pb.set_message(format!("epoch {} loss {:.4}", p.epoch + 1, p.loss));
                }
            })?;
            pb.finish_and_clear();
            model.history.push(format!(
                "stage 1: {} epochs, {} steps on {} windows of {}{} ({}), {:.1} s",
                report.epochs,
                report.steps,
                windows.len(),
                a.data.display(),
                a.extra_data
                    .iter()
                    .map(|d| format!(" + {}", d.display()))
                    .collect::<String>(),
                a.task,
                report.seconds
            ));
            model.save(&a.out)?;
            let losses: Vec<String> = report
                .epoch_loss
                .iter()
                .map(|l| format!("{l:.4}"))
                .collect();
            println!(
                "stage 1: {} steps in {:.1} s ({:.0} samples/s), epoch losses [{}]; wrote {}",
                report.steps,
                report.seconds,
                report.samples_per_s,
                losses.join(", "),
                a.out.display()
            );
        }
        2 => {
            let init = a.init.clone().unwrap_or_else(|| a.out.clone());
            let mut model = PolicyModel::load(&init, device)
                .with_context(|| format!("loading the stage-1 policy {}", init.display()))?;
            let c = config(&a)?;
            if a.epochs.is_some() {
                model.config.stage2.epochs = c.stage2.epochs;
            }
            if a.seed.is_some() {
                model.config.stage2.seed = c.stage2.seed;
            }
            let starts = worldmodel::policy::PolicyDataset::new(
                &pdata.train,
                &model.calibration,
                model.config.net.context_frames,
                model.config.net.horizon,
                a.start_stride.max(1),
            )?;
            let pb = bar(0, 0, "policy stage 2");
            let report = train_stage2(&mut model, &wm, &starts, &mut |p| {
                pb.set_length(p.total_updates as u64);
                pb.set_position(p.update as u64);
                pb.set_message(format!(
                    "epoch {} reward {:.3} successes {} premature {}",
                    p.epoch + 1,
                    p.mean_reward,
                    p.successes,
                    p.premature
                ));
            })?;
            pb.finish_and_clear();
            model.history.push(format!(
                "stage 2: {} epochs, {} updates in the world model {}, {:.1} s",
                report.epochs,
                report.updates,
                a.wm.display(),
                report.seconds
            ));
            model.save(&a.out)?;
            let rewards: Vec<String> = report
                .epoch_mean_reward
                .iter()
                .map(|r| format!("{r:.3}"))
                .collect();
            println!(
                "stage 2: {} updates in {:.1} s, epoch mean rewards [{}], {} successful stops, {} premature; wrote {}",
                report.updates,
                report.seconds,
                rewards.join(", "),
                report.successes,
                report.premature,
                a.out.display()
            );
        }
        s => bail!("--stage {s}: expected 1 or 2"),
    }
    tracing::info!("train policy: {:.1} s", t0.elapsed().as_secs_f64());
    Ok(())
}
