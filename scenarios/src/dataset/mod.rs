//! `sonotwin dataset generate`: trajectory datasets from the twin for the world model and the
//! policy, in the paper's three groups (section III), written in the format of
//! `worldmodel::data` (see its module docs).
//!
//! - **carotid** / **thyroid**: target-directed scans. A scripted expert on phantom ground truth
//!   (with its slips, hesitations, perception noise and late stops, jittered per trajectory)
//!   steers toward each goal of the task in order; where it stops on a goal, that frame is the
//!   goal's arrival. After the last goal it starts the protocol again, so the probe keeps moving
//!   for the whole trajectory and long horizons (the paper evaluates up to 30 s) exist.
//! - **random**: sweeps between random waypoints around both tasks' views (offsets of up to
//!   15 mm lateral, 20 mm elevational, 10 deg tilt, 25 deg about the beam) with a noisy expert
//!   that slips a quarter of the time: less constrained exploration, no goals.
//!
//! Every trajectory runs the same closed loop as a campaign trial (twin, F/T, hybrid force
//! control on the normal axis, safety monitor) on one subject: training subjects for the train
//! split, held-out subjects (every fourth person) for the test split. Frames are recorded at a
//! fixed rate of trial time from the policy's first step on: the renderer's 256 px B-mode frame
//! at the true probe pose, box-averaged to `image_px`, the true probe pose in the phantom frame,
//! and the contact wrench on the probe.
//!
//! With `--subjects all`, trajectory `i` of group `g` (carotid 0, thyroid 1, random 2) is in the
//! test split when `(3 i + g) mod 4 == 1`: a quarter of the data, every group represented from 4
//! trajectories per group on (with 1 per group, the thyroid scan is the test one). Subjects are
//! used in turn within each split.
//!
//! Each trajectory depends only on the seed and its own index: the same seed gives the same
//! files bit for bit, whatever the thread count.

mod dagger;
mod recorder;
mod run;
mod steer;
mod visual;

pub use dagger::{dagger, labelling_expert, DaggerConfig, DaggerPolicy, DaggerReport};
pub use recorder::{box_downsample_into, FrameRecorder};
pub use run::{record, run_trajectory, RecordSpec, RecordingPolicy, RunSummary};
pub use steer::{ArrivalEvent, SteeringPolicy, SweepConfig};
pub use visual::{collect_visual, VisualCollectConfig, VisualCollectReport};

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{anyhow, bail, Context, Result};
use controllers::episode::EndReason;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use worldmodel::data::{
    write_manifest, write_trajectory, Dataset, DatasetManifest, Group, Split, MANIFEST_FILE,
};

use crate::scenario::Scenario;
use crate::trial::CampaignContext;

/// The B-mode renderer's frame size; `image_px` must divide it.
pub const RENDER_PX: usize = 256;

/// Which subjects trajectories are recorded on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SubjectChoice {
    /// Training subjects only (every trajectory in the train split).
    Train,
    /// Held-out subjects only (every trajectory in the test split).
    Test,
    /// Both: a quarter of the trajectories on held-out subjects.
    All,
}

#[derive(Clone, Debug, PartialEq)]
pub struct GenerateConfig {
    pub out: PathBuf,
    pub trajectories_per_group: usize,
    /// Length of each trajectory (seconds of policy time).
    pub seconds: f64,
    pub frame_rate_hz: f64,
    pub image_px: usize,
    pub seed: u64,
    pub subjects: SubjectChoice,
    /// Worker threads (0: one per core).
    pub threads: usize,
    pub progress: bool,
    /// Replace an existing dataset in `out`.
    pub force: bool,
}

impl Default for GenerateConfig {
    fn default() -> Self {
        GenerateConfig {
            out: PathBuf::from("data/twin"),
            trajectories_per_group: 6,
            seconds: 40.0,
            frame_rate_hz: 10.0,
            image_px: 64,
            seed: 2026,
            subjects: SubjectChoice::All,
            threads: 0,
            progress: true,
            force: false,
        }
    }
}

impl GenerateConfig {
    pub fn validate(&self) -> Result<()> {
        if self.trajectories_per_group == 0 || self.trajectories_per_group > 10_000 {
            bail!(
                "--trajectories-per-group {}: expected 1..=10000",
                self.trajectories_per_group
            );
        }
        if !(self.seconds.is_finite() && self.seconds >= 0.5 && self.seconds <= 3600.0) {
            bail!("--seconds {}: expected 0.5..=3600", self.seconds);
        }
        if !(self.frame_rate_hz.is_finite()
            && self.frame_rate_hz > 0.0
            && self.frame_rate_hz <= 50.0)
        {
            bail!(
                "--frame-rate-hz {}: expected 0 < rate <= 50 (the control loop runs at 250 Hz)",
                self.frame_rate_hz
            );
        }
        if self.image_px < 8 || self.image_px % 8 != 0 || RENDER_PX % self.image_px != 0 {
            bail!(
                "--image-px {}: expected 8, 16, 32, 64, 128 or 256 (a multiple of 8 dividing the renderer's {RENDER_PX} px)",
                self.image_px
            );
        }
        Ok(())
    }
}

/// One trajectory to record.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectoryPlan {
    pub id: String,
    pub group: Group,
    /// Index within its group.
    pub index: usize,
    pub split: Split,
    pub subject: String,
    /// Trial index for `build_world`: picks the subject (`index % subjects`) and the seed.
    pub world_index: u32,
}

/// The trajectories of a dataset, in file order (interleaved by group).
pub fn plan(cfg: &GenerateConfig, ctx: &CampaignContext) -> Result<Vec<TrajectoryPlan>> {
    let n_subjects = ctx.subjects.len();
    let in_split = |s: phantoms::Split| -> Vec<usize> {
        (0..n_subjects)
            .filter(|&k| ctx.subjects[k].split == s)
            .collect()
    };
    let train = in_split(phantoms::Split::Train);
    let test = in_split(phantoms::Split::Test);
    let mut used = [0usize; 2];
    let mut out = Vec::new();
    for i in 0..cfg.trajectories_per_group {
        for (g, group) in Group::ALL.into_iter().enumerate() {
            let j = 3 * i + g;
            let split = match cfg.subjects {
                SubjectChoice::Train => Split::Train,
                SubjectChoice::Test => Split::Test,
                SubjectChoice::All if j % 4 == 1 => Split::Test,
                SubjectChoice::All => Split::Train,
            };
            let (pool, k) = match split {
                Split::Train => (&train, 0),
                Split::Test => (&test, 1),
            };
            if pool.is_empty() {
                bail!("no {} subjects to record on", split.name());
            }
            let pos = pool[used[k] % pool.len()];
            used[k] += 1;
            let world_index = u32::try_from(j * n_subjects + pos)
                .map_err(|_| anyhow!("too many trajectories"))?;
            out.push(TrajectoryPlan {
                id: format!("{}_{i:03}", group.name()),
                group,
                index: i,
                split,
                subject: ctx.subjects[pos].name.clone(),
                world_index,
            });
        }
    }
    Ok(out)
}

/// The scenario a trajectory runs in: the campaign defaults, the task whose views the probe
/// starts near (random sweeps alternate between the two), and the episode length.
pub fn scenario_for(cfg: &GenerateConfig, plan: &TrajectoryPlan) -> Result<Scenario> {
    let task = match plan.group {
        Group::Carotid => "carotid",
        Group::Thyroid => "thyroid",
        Group::Random if plan.index % 2 == 0 => "carotid",
        Group::Random => "thyroid",
    };
    let mut s = Scenario::parse(&format!(
        "name = \"dataset\"\ntask = \"{task}\"\nseed = {}\nsubjects = \"all\"\n",
        cfg.seed
    ))?;
    s.episode.max_time_s = cfg.seconds;
    s.episode.max_steps = (cfg.seconds * s.episode.policy_rate_hz * 2.0) as u64 + 100;
    s.validate()?;
    Ok(s)
}

/// What `generate` did.
#[derive(Clone, Debug)]
pub struct GenerateReport {
    pub root: PathBuf,
    pub trajectories: usize,
    pub frames: usize,
    pub bytes: u64,
    pub wall_s: f64,
    /// Trajectories whose loop ended otherwise than on the time budget (id, reason).
    pub early_ends: Vec<(String, EndReason)>,
    pub action_scales: [f64; 6],
}

/// Generates the dataset of `cfg` into `cfg.out`.
pub fn generate(cfg: &GenerateConfig) -> Result<GenerateReport> {
    cfg.validate()?;
    prepare_out(&cfg.out, cfg.force)?;
    let started = Instant::now();
    let base = scenario_for(
        cfg,
        &TrajectoryPlan {
            id: String::new(),
            group: Group::Carotid,
            index: 0,
            split: Split::Train,
            subject: String::new(),
            world_index: 0,
        },
    )?;
    let ctx = CampaignContext::new(&base)?;
    let plans = plan(cfg, &ctx)?;
    let bar = trajectory_bar(cfg.progress, "dataset", plans.len());
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.threads)
        .build()?;
    let results: Vec<Result<(String, usize, EndReason)>> = pool.install(|| {
        plans
            .par_iter()
            .map(|p| {
                let r = (|| {
                    let scenario = scenario_for(cfg, p)?;
                    let (t, summary) = run_trajectory(&ctx, &scenario, cfg, p)?;
                    write_trajectory(&cfg.out, &t)
                        .with_context(|| format!("writing trajectory {}", p.id))?;
                    Ok((p.id.clone(), t.len(), summary.end))
                })();
                bar.inc(1);
                if let Ok((id, n, _)) = &r {
                    bar.set_message(format!("{id}: {n} frames"));
                }
                r
            })
            .collect()
    });
    bar.finish_and_clear();
    let mut early_ends = Vec::new();
    let mut ids = Vec::with_capacity(results.len());
    for r in results {
        let (id, _, end) = r?;
        if !matches!(end, EndReason::TimeBudget | EndReason::StepBudget) {
            tracing::warn!("trajectory {id} ended early: {end:?}");
            early_ends.push((id.clone(), end));
        }
        ids.push(id);
    }
    let mut manifest = DatasetManifest::new(cfg.image_px, cfg.frame_rate_hz, ids);
    manifest.source = format!(
        "sonotwin dataset generate --trajectories-per-group {} --seconds {} --frame-rate-hz {} --image-px {} --seed {} --subjects {}",
        cfg.trajectories_per_group,
        cfg.seconds,
        cfg.frame_rate_hz,
        cfg.image_px,
        cfg.seed,
        match cfg.subjects {
            SubjectChoice::Train => "train",
            SubjectChoice::Test => "test",
            SubjectChoice::All => "all",
        }
    );
    write_manifest(&cfg.out, &manifest)?;
    // Read back through the validating loader: what training will see.
    let dataset = Dataset::load(&cfg.out)?;
    Ok(GenerateReport {
        root: cfg.out.clone(),
        trajectories: dataset.trajectories.len(),
        frames: dataset.frame_count(),
        bytes: dir_size(&cfg.out)?,
        wall_s: started.elapsed().as_secs_f64(),
        early_ends,
        action_scales: dataset.action_scales(),
    })
}

/// Refuses to mix datasets: `out` must be empty or missing, or (with `force`) hold a dataset or
/// trajectory folders of one; then the manifest and every folder holding a `meta.toml` are
/// removed first (nothing else is touched).
pub(crate) fn prepare_out(out: &Path, force: bool) -> Result<()> {
    let Some(entries) = existing_entries(out, force, "a dataset")? else {
        return Ok(());
    };
    let manifest = out.join(MANIFEST_FILE);
    let is_trajectory = |p: &Path| p.is_dir() && p.join(worldmodel::data::META_FILE).is_file();
    if let Some(other) = entries
        .iter()
        .find(|p| **p != manifest && !is_trajectory(p))
    {
        bail!(
            "--out {}: holds {}, which is not part of a dataset; --force only replaces datasets",
            out.display(),
            other.display()
        );
    }
    for p in &entries {
        if is_trajectory(p) {
            std::fs::remove_dir_all(p).with_context(|| format!("cannot remove {}", p.display()))?;
        }
    }
    if manifest.exists() {
        std::fs::remove_file(&manifest)
            .with_context(|| format!("cannot remove {}", manifest.display()))?;
    }
    Ok(())
}

/// The entries of an output folder that is about to be written: `None` where it was missing
/// (then created) or empty; an error where it is not a folder, or holds anything and `force` is
/// off (`what` names what `--force` would replace).
pub(crate) fn existing_entries(
    out: &Path,
    force: bool,
    what: &str,
) -> Result<Option<Vec<PathBuf>>> {
    if !out.exists() {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        return Ok(None);
    }
    if !out.is_dir() {
        bail!("--out {}: not a folder", out.display());
    }
    let entries: Vec<PathBuf> = std::fs::read_dir(out)
        .with_context(|| format!("cannot read {}", out.display()))?
        .map(|e| e.map(|e| e.path()))
        .collect::<std::io::Result<_>>()?;
    if entries.is_empty() {
        return Ok(None);
    }
    if !force {
        let holds = if out.join(MANIFEST_FILE).exists() {
            " (it holds a dataset)"
        } else {
            ""
        };
        bail!(
            "--out {}: not empty{holds}; pass --force to replace {what} there",
            out.display()
        );
    }
    Ok(Some(entries))
}

/// The progress bar of a recording command (hidden with `--quiet`).
pub(crate) fn trajectory_bar(show: bool, label: &str, len: usize) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let b = ProgressBar::new(len as u64);
    b.set_style(
        ProgressStyle::with_template(&format!(
            "{label} [{{elapsed_precise}}] {{wide_bar}} {{pos}}/{{len}} trajectories ({{eta}}) {{msg}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    b
}

/// Bytes of all files under `dir`.
pub fn dir_size(dir: &Path) -> Result<u64> {
    let mut total = 0;
    for e in std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))? {
        let e = e?;
        let m = e.metadata()?;
        total += if m.is_dir() {
            dir_size(&e.path())?
        } else {
            m.len()
        };
    }
    Ok(total)
}
