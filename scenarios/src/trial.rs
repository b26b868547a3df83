//! One trial of a scenario on the twin: subject, phantom, start pose, twin, ports, policy, loop.

use std::sync::Arc;

use anyhow::{anyhow, bail, Context, Result};
use controllers::episode::{run_episode, EpisodeObserver, EpisodePorts, EpisodeSetup};
use controllers::kinematics::ArmKinematics;
use controllers::primitives::ActionCalibration;
use controllers::seed::{stream_seed, trial_seed};
use controllers::{GoalJudge, Policy};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use phantoms::goals::{self, GoalTolerances, Task};
use phantoms::render::ProbeConfig;
use phantoms::{Phantom, Split, Subject};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robot_models::{FrameId, IkOptions, KinematicModel, RM65B_NECK_HOME_DEG};
use sim::{BModeImager, PhantomJudge, SharedTwin, Twin};

use crate::baselines::{BaselinePolicy, MotionPart, StopPart};
use crate::policies::{DescentExpert, DescentExpertConfig, RandomPolicy, ScriptedExpert};
use crate::results::{ForceTrace, StartOffset, TrialRecord};
use crate::scenario::{
    MotionSource, Physics, PolicySpec, Scenario, StopSource, SubjectSelection, TaskKind,
};
use crate::strip::{FrameStrip, Tee};
use faults::AdversarialPolicy;
use worldmodel::visual::VisualPolicyOptions;

impl TaskKind {
    pub fn phantom_task(self) -> Task {
        match self {
            TaskKind::Carotid => Task::Carotid,
            TaskKind::Thyroid => Task::Thyroid,
        }
    }
}

/// What every trial of a campaign shares (read once, used from every worker thread).
pub struct CampaignContext {
    pub model: Arc<KinematicModel>,
    pub calibration: ActionCalibration,
    pub subjects: Vec<Subject>,
    pub goal_names: Vec<String>,
    pub tolerances: GoalTolerances,
    /// The learned models the scenario names (world model imager, learned policy).
    pub learned: crate::learned::LearnedAssets,
    /// Each subject's phantom geometry, built by the first trial that needs it and shared by
    /// the rest (trials differ only in motion; see [`Phantom::with_motion`]).
    phantoms: Vec<std::sync::OnceLock<Phantom>>,
}

impl CampaignContext {
    /// The phantom of subject `k` (of [`CampaignContext::subjects`]) with `motion`.
    pub fn phantom(&self, k: usize, motion: phantoms::MotionConfig) -> Phantom {
        self.phantoms[k]
            .get_or_init(|| Phantom::new(&self.subjects[k], phantoms::MotionConfig::default()))
            .with_motion(motion)
    }

    /// The goal judge of `world` (phantom ground truth under the campaign's tolerances); each
    /// caller gets its own, as policies and the loop each keep one.
    pub fn judge(&self, world: &TrialWorld) -> PhantomJudge {
        PhantomJudge::new(
            world.twin.clone(),
            world.phantom.clone(),
            world.task,
            self.tolerances.clone(),
            world.base_from_phantom,
        )
    }

    /// Loads what every trial shares; errors name the scenario file.
    pub fn new(scenario: &Scenario) -> Result<Self> {
        Self::load(scenario).with_context(|| scenario.origin())
    }

    fn load(scenario: &Scenario) -> Result<Self> {
        let model = Arc::new(KinematicModel::rm65b().context("loading the RM65-B model")?);
        let calibration = scenario.load_calibration()?;
        if let SubjectSelection::Group(g) = &scenario.subjects {
            if let Some(spec) = g.strip_prefix("generated:") {
                let subjects = generated_subjects(spec)?;
                return Self::with_subjects(scenario, model, calibration, subjects);
            }
        }
        let names: Vec<String> = match &scenario.subjects {
            SubjectSelection::Group(g) => match g.as_str() {
                "train" => phantoms::subjects::list_split(Split::Train),
                "test" => phantoms::subjects::list_split(Split::Test),
                "all" => phantoms::subjects::list(),
                other => bail!("field `subjects` = {other:?}: expected \"train\", \"test\", \"all\" or a list of names"),
            },
            SubjectSelection::List(v) => v.clone(),
        };
        if names.is_empty() {
            bail!("field `subjects`: no subjects selected");
        }
        let subjects = names
            .iter()
            .map(|n| {
                let path = scenario.base_dir.join(n);
                let key = if n.ends_with(".toml") && path.exists() {
                    path.to_string_lossy().to_string()
                } else {
                    n.clone()
                };
                phantoms::subjects::load(&key).map_err(|e| anyhow!("subject {n:?}: {e}"))
            })
            .collect::<Result<Vec<_>>>()?;
        Self::with_subjects(scenario, model, calibration, subjects)
    }

    fn with_subjects(
        scenario: &Scenario,
        model: Arc<KinematicModel>,
        calibration: ActionCalibration,
        subjects: Vec<Subject>,
    ) -> Result<Self> {
        let task = scenario.task.phantom_task();
        let goal_names = task.goal_names().iter().map(|s| s.to_string()).collect();
        Ok(CampaignContext {
            model,
            calibration,
            phantoms: subjects
                .iter()
                .map(|_| std::sync::OnceLock::new())
                .collect(),
            subjects,
            goal_names,
            tolerances: GoalTolerances::default(),
            learned: crate::learned::LearnedAssets::load(scenario)?,
        })
    }
}

/// `subjects = "generated:SEED:COUNT"`: `COUNT` new people from the phantom generator with
/// seeds `SEED`, `SEED + 1`, ... (the shipped 24 use 20240001..=20240024, so other seeds never
/// meet them). Training data uses 7000000.., the unseen-subject evaluation 9000000...
fn generated_subjects(spec: &str) -> Result<Vec<Subject>> {
    let bad = || {
        anyhow!("field `subjects` = \"generated:{spec}\": expected \"generated:SEED:COUNT\" with COUNT in 1..=10000")
    };
    let (seed, count) = spec.split_once(':').ok_or_else(bad)?;
    let seed: u64 = seed.trim().parse().map_err(|_| bad())?;
    let count: u64 = count.trim().parse().map_err(|_| bad())?;
    if count == 0 || count > 10_000 {
        return Err(bad());
    }
    let base = phantoms::subjects::GENERATOR_SEED_BASE;
    let shipped = base + 1..=base + phantoms::subjects::SHIPPED_COUNT as u64;
    if (seed..seed + count).any(|s| shipped.contains(&s)) {
        bail!("field `subjects` = \"generated:{spec}\": seeds {}..={} are the shipped subjects'; pick others", shipped.start(), shipped.end());
    }
    Ok((seed..seed + count).map(Subject::generate).collect())
}

/// The closed loop's fixed parts for a scenario: the arm's kinematics and the controller's
/// configuration, which an `EpisodeSetup` borrows (one place builds both for every loop: trials,
/// link-fault trials, recordings, visual data).
pub struct LoopParts {
    kin: ArmKinematics,
    control: controllers::hybrid::HybridConfig,
}

impl LoopParts {
    pub fn new(ctx: &CampaignContext, scenario: &Scenario) -> Self {
        LoopParts {
            kin: ArmKinematics::new(ctx.model.clone()),
            control: scenario.control.hybrid(),
        }
    }

    pub fn setup<'a>(
        &'a self,
        ctx: &'a CampaignContext,
        scenario: &'a Scenario,
    ) -> EpisodeSetup<'a> {
        EpisodeSetup {
            kinematics: &self.kin,
            calibration: &ctx.calibration,
            episode: &scenario.episode,
            control: &self.control,
            safety: &scenario.safety,
            goal_count: scenario.task.phantom_task().goal_count(),
        }
    }
}

/// A trial's outcome (its record holds how much simulated time it covered), and its true-force
/// trace, which the campaign keeps for its worst trials only (so it is not in the record: a
/// record must not depend on which other trials ran).
pub struct TrialRun {
    pub record: TrialRecord,
    pub force_trace: Option<ForceTrace>,
}

/// Samples the start pose: a uniform offset from the first goal's pose in its probe frame, set
/// back onto the skin along the probe axis and lifted off it.
pub(crate) fn sample_start_pose(
    phantom: &Phantom,
    scenario: &Scenario,
    task: Task,
    tolerances: &GoalTolerances,
    rng: &mut ChaCha8Rng,
) -> Result<(Isometry3<f64>, StartOffset)> {
    let goal = goals::target_pose(phantom, task, 0, 0.0);
    let s = &scenario.start;
    let mut sym = |half: f64| {
        if half > 0.0 {
            rng.gen_range(-half..=half)
        } else {
            0.0
        }
    };
    for _ in 0..200 {
        let (x_mm, y_mm) = (sym(s.x_mm), sym(s.y_mm));
        let (rx_deg, ry_deg, rz_deg) = (sym(s.rx_deg), sym(s.ry_deg), sym(s.rz_deg));
        let (dx, dy) = (x_mm * 1e-3, y_mm * 1e-3);
        let rot = UnitQuaternion::from_euler_angles(
            rx_deg.to_radians(),
            ry_deg.to_radians(),
            rz_deg.to_radians(),
        );
        let moved = goal * Isometry3::from_parts(Translation3::new(dx, dy, 0.0), rot);
        // Back onto the skin: cast along the probe's own beam axis from 30 mm outside.
        let z = moved.rotation * Vector3::z();
        let origin = nalgebra::Point3::from(moved.translation.vector - z * 0.03);
        let Some((_, skin, _)) = phantom.cast_ray_to_skin(&origin, &z, 0.08, 0.0) else {
            continue;
        };
        let lifted = skin - z * (s.lift_mm * 1e-3);
        let pose = Isometry3::from_parts(Translation3::from(lifted.coords), moved.rotation);
        let v = goals::evaluate(phantom, task, 0, &pose, 0.0, 0.0, tolerances);
        if v.distance >= s.min_goal_distance {
            let offset = StartOffset {
                x_mm,
                y_mm,
                rx_deg,
                ry_deg,
                rz_deg,
                goal_distance: v.distance,
            };
            return Ok((pose, offset));
        }
    }
    bail!("could not draw a start pose at least {} tolerances from goal 1 in 200 tries: widen [start]", s.min_goal_distance)
}

/// The policy of a trial. `world` is the in-process twin's world where there is one: the
/// privileged policies that score candidate motions on the phantom (descent expert, oracle
/// stops) need it, and are refused without it (a served or real arm).
pub fn build_policy(
    spec: &PolicySpec,
    ctx: &CampaignContext,
    world: Option<&TrialWorld>,
    seed: u64,
) -> Result<Box<dyn Policy>> {
    let calibration = &ctx.calibration;
    let judge = || {
        world.map(|w| ctx.judge(w)).ok_or_else(|| {
            anyhow!(
                "policy kind {:?} reads the phantom's ground truth and runs only on the in-process twin",
                spec.label()
            )
        })
    };
    let visual = |use_stop: bool, stop_threshold: f64, stop_repeats: u32| {
        ctx.learned.visual_policy(
            calibration,
            VisualPolicyOptions {
                stop_threshold,
                stop_repeats,
                use_stop,
            },
        )
    };
    Ok(match spec {
        PolicySpec::Expert(cfg) => {
            Box::new(ScriptedExpert::new(cfg.clone(), calibration.clone(), seed))
        }
        PolicySpec::Random { stop_probability } => {
            Box::new(RandomPolicy::new(seed, *stop_probability))
        }
        PolicySpec::Adversarial { adversary } => Box::new(AdversarialPolicy::new(*adversary, seed)),
        PolicySpec::Learned { .. } => ctx.learned.policy(seed)?,
        PolicySpec::Torchscript { .. } => ctx.learned.torchscript_policy()?,
        PolicySpec::Descent(cfg) => Box::new(DescentExpert::new(
            cfg.clone(),
            calibration.clone(),
            judge()?,
            seed,
        )),
        PolicySpec::Visual {
            stop_threshold,
            stop_repeats,
            ..
        } => Box::new(visual(true, *stop_threshold, *stop_repeats)?),
        PolicySpec::Baseline {
            motion,
            stop,
            stop_threshold,
            stop_repeats,
            ..
        } => {
            let motion = match motion {
                MotionSource::Random => {
                    MotionPart::Random(Box::new(ChaCha8Rng::seed_from_u64(seed)))
                }
                MotionSource::Hold => MotionPart::Hold,
                MotionSource::Learned => {
                    MotionPart::Learned(Box::new(visual(false, *stop_threshold, *stop_repeats)?))
                }
                MotionSource::Expert => MotionPart::Expert(Box::new(DescentExpert::new(
                    DescentExpertConfig::default(),
                    calibration.clone(),
                    judge()?,
                    seed,
                ))),
            };
            let stop = match stop {
                StopSource::Oracle => StopPart::Oracle(Box::new(judge()?)),
                StopSource::Learned => {
                    StopPart::Learned(Box::new(visual(true, *stop_threshold, *stop_repeats)?))
                }
            };
            Box::new(BaselinePolicy::new(motion, stop))
        }
    })
}

/// The physical set-up of one trial: the subject's phantom placed in `base` and the twin with
/// the arm at the sampled start pose. Campaigns, calibration sweeps and recorders build on it.
pub struct TrialWorld {
    pub index: u32,
    pub seed: u64,
    /// The start pose's offset from goal 1 (what `[start]` drew).
    pub start: StartOffset,
    pub subject: String,
    pub phantom: Arc<Phantom>,
    pub task: Task,
    pub base_from_phantom: Isometry3<f64>,
    pub twin: SharedTwin,
    /// The trial's injected faults and the twin's ground-truth contact recorder.
    pub faults: faults::TrialFaults,
}

/// The parts of trial `index` before the arm is placed: its subject's phantom (with the
/// trial's motion), its faults, and the twin with the phantom's tissue contact under
/// `[placement]` (the arm wherever [`Twin::new`] puts it).
pub struct UnplacedWorld {
    pub seed: u64,
    pub subject: String,
    pub phantom: Arc<Phantom>,
    pub task: Task,
    pub base_from_phantom: Isometry3<f64>,
    pub twin: Twin,
    pub faults: faults::TrialFaults,
}

/// Builds trial `index`'s phantom and twin, without a start pose (see [`build_world`]).
pub fn build_unplaced(
    ctx: &CampaignContext,
    scenario: &Scenario,
    index: u32,
    campaign_seed: u64,
) -> Result<UnplacedWorld> {
    let seed = trial_seed(campaign_seed, u64::from(index));
    let k = index as usize % ctx.subjects.len();
    let subject = &ctx.subjects[k];
    let mut motion = scenario.disturbances.clone();
    if motion.patient_motion.enabled && motion.patient_motion.seed == 0 {
        // Each trial's patient sways differently (phantoms: derive it from the trial seed).
        motion.patient_motion.seed = stream_seed(seed, "patient_motion");
    }
    let phantom = Arc::new(ctx.phantom(k, motion));
    let task = scenario.task.phantom_task();
    let base_from_phantom = scenario.placement.base_from_phantom();

    let faults = faults::TrialFaults::new(&scenario.faults, &scenario.safety, seed, index);
    let contact = faults::contact::build_contact(
        phantom.clone(),
        base_from_phantom,
        scenario.contact.as_ref(),
        &faults.plan,
        faults.truth.clone(),
    )?;
    // The scenario's top-level `physics` picks the engine (it wins over `[twin] physics`).
    let mut twin_config = scenario.twin.clone();
    twin_config.physics = match scenario.physics {
        Physics::Rapier => sim::PhysicsEngine::Rapier,
        Physics::Mujoco => sim::PhysicsEngine::Mujoco,
    };
    let twin = Twin::new(ctx.model.clone(), twin_config, Box::new(contact), seed)
        .map_err(|e| anyhow!("[twin]: {e}"))?;
    Ok(UnplacedWorld {
        seed,
        subject: subject.name.clone(),
        phantom,
        task,
        base_from_phantom,
        twin,
        faults,
    })
}

/// Builds trial `index` of `scenario` with campaign seed `campaign_seed`.
pub fn build_world(
    ctx: &CampaignContext,
    scenario: &Scenario,
    index: u32,
    campaign_seed: u64,
) -> Result<TrialWorld> {
    let UnplacedWorld {
        seed,
        subject,
        phantom,
        task,
        base_from_phantom,
        mut twin,
        faults,
    } = build_unplaced(ctx, scenario, index, campaign_seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(seed, "start_pose"));
    let home = RM65B_NECK_HOME_DEG.map(f64::to_radians);
    // A wide [start] spread can draw poses the arm cannot reach, or reach only touching the
    // skin with no way back into free air: those are drawn again from the same stream (so the
    // trial stays reproducible), a few times, before the trial is refused.
    const START_DRAWS: usize = 20;
    let mut last_err = String::new();
    let mut placed = None;
    for _ in 0..START_DRAWS {
        let (start_phantom, offset) =
            sample_start_pose(&phantom, scenario, task, &ctx.tolerances, &mut rng)?;
        let start = base_from_phantom * start_phantom;
        let q0 = match ctx
            .model
            .ik(&start, FrameId::Probe, &home, &IkOptions::default())
        {
            Ok(sol) => sol.q_rad,
            Err(e) => {
                last_err = e.to_string();
                continue;
            }
        };
        twin.set_joint_positions(&q0)
            .map_err(|e| anyhow!("trial {index}: {e}"))?;
        match lift_into_free_air(ctx, &mut twin, &start, q0) {
            Ok(()) => {
                placed = Some(offset);
                break;
            }
            Err(e) => last_err = e.to_string(),
        }
    }
    let Some(start) = placed else {
        bail!(
            "trial {index}: no reachable start pose in free air in {START_DRAWS} draws (last: {last_err}); narrow [start] or check [placement]"
        );
    };
    Ok(TrialWorld {
        index,
        seed,
        start,
        subject,
        phantom,
        task,
        base_from_phantom,
        twin: sim::share(twin),
        faults,
    })
}

/// The F/T tare at the start of a trial needs free air, but a wide `[start]` tilt can put the
/// face's edge on the skin at the sampled pose (a 12 deg tilt drops the edge of a 38 mm face by
/// ~4 mm): the tare then takes the contact for the sensor's offset and every later reading
/// understates the force by as much (the safety campaigns saw 12.6 N true force read as 11 N).
/// Lifts the probe straight back along its -z, a millimetre at a time, until nothing touches.
fn lift_into_free_air(
    ctx: &CampaignContext,
    twin: &mut Twin,
    start: &Isometry3<f64>,
    mut q: [f64; 6],
) -> Result<()> {
    const STEP_M: f64 = 1e-3;
    const MAX_LIFT_M: f64 = 0.03;
    let touching = |t: &Twin| t.last_contact().wrench_on_probe_base.force_n.norm() > 1e-6;
    let mut lift_m = 0.0;
    while touching(twin) {
        lift_m += STEP_M;
        if lift_m > MAX_LIFT_M + 1e-9 {
            bail!(
                "the start pose touches the skin even {:.0} mm further back; narrow [start]",
                MAX_LIFT_M * 1e3
            );
        }
        let lifted = start * nalgebra::Translation3::new(0.0, 0.0, -lift_m);
        q = ctx
            .model
            .ik(&lifted, FrameId::Probe, &q, &IkOptions::default())
            .map_err(|e| anyhow!("lifting the start pose off the skin: {e}"))?
            .q_rad;
        twin.set_joint_positions(&q)?;
    }
    Ok(())
}

/// Runs the closed loop of a trial in a world from [`build_world`] (recorders look at the world
/// before the loop starts).
pub fn run_in_world(
    ctx: &CampaignContext,
    scenario: &Scenario,
    world: &TrialWorld,
    observer: &mut dyn EpisodeObserver,
) -> Result<TrialRun> {
    let policy = build_policy(&scenario.policy, ctx, Some(world), policy_seed(world.seed))?;
    run_in_world_with_policy(ctx, scenario, world, observer, policy)
}

/// The seed of a trial's policy (from the trial's seed): a policy brought from outside (Python,
/// a Gymnasium agent) gets the same seed the scenario's own policy would.
pub fn policy_seed(trial_seed: u64) -> u64 {
    stream_seed(trial_seed, "policy")
}

/// As [`run_in_world`], with `policy` in place of the scenario's `[policy]` (everything else,
/// faults on the policy's output included, as the scenario says).
pub fn run_in_world_with_policy(
    ctx: &CampaignContext,
    scenario: &Scenario,
    world: &TrialWorld,
    observer: &mut dyn EpisodeObserver,
    policy: Box<dyn Policy>,
) -> Result<TrialRun> {
    let TrialWorld {
        index,
        seed,
        phantom,
        task,
        base_from_phantom,
        twin: shared,
        ..
    } = world;
    let (arm, ft, clock) = sim::ports(shared);
    // The ports through the fault decorators (transparent without `[faults]`).
    let tf = &world.faults;
    let budget = faults::ErrorBudget::from_limits(&scenario.safety);
    let (mut arm, mut clock) =
        faults::arm::faulty_arm(arm, clock.clone(), &tf.plan, tf.trace.clone(), budget);
    let mut ft = faults::ft::FaultyFt::new(ft, &tf.plan, tf.trace.clone(), budget);
    let bmode = BModeImager::new(
        shared.clone(),
        phantom.clone(),
        ProbeConfig::default(),
        *base_from_phantom,
    )
    .map_err(|e| anyhow!("{e}"))?;
    let bmode = crate::learned::trial_imager(
        &ctx.learned,
        shared,
        bmode,
        stream_seed(*seed, "world_model"),
    )?;
    let mut imager = faults::trial_imager(
        bmode,
        &scenario.faults,
        tf,
        sim::SimClock::new(shared.clone()),
        stream_seed(*seed, "video"),
    )?;
    let mut judge = PhantomJudge::new(
        shared.clone(),
        phantom.clone(),
        *task,
        ctx.tolerances.clone(),
        *base_from_phantom,
    );
    let mut policy = faults::policy::FaultyPolicy::new(
        policy,
        &tf.plan,
        tf.trace.clone(),
        stream_seed(*seed, "adversary"),
    );
    let parts = LoopParts::new(ctx, scenario);
    let setup = parts.setup(ctx, scenario);
    let ports = EpisodePorts {
        arm: &mut arm,
        ft: &mut ft,
        clock: &mut clock,
        imager: imager.as_mut(),
        policy: &mut policy,
        judge: &mut judge as &mut dyn GoalJudge,
    };
    let mut strip =
        FrameStrip::for_trial(*index, shared, phantom, *base_from_phantom, &ctx.goal_names);
    let outcome = match strip.as_mut() {
        Some(strip) => {
            let mut tee = Tee {
                first: observer,
                second: strip,
            };
            run_episode(ports, &setup, &mut tee)
        }
        None => run_episode(ports, &setup, observer),
    }
    .map_err(|e| anyhow!("trial {index}: {e}"))?;
    // Before the lift-off: the last frame shows where the loop left the probe.
    let frames = strip.map(|s| s.finish(&outcome)).unwrap_or_default();
    let end = faults::hold_after(
        &mut clock,
        shared,
        &tf.truth,
        crate::safety_report::arm_lost(&outcome),
    );
    let safety = crate::safety_report::assess_trial(
        &outcome,
        tf.trace.snapshot(),
        tf.truth.snapshot(),
        crate::safety_report::judge_end(end, &scenario.safety),
        &scenario.safety,
        scenario.faults.detect_within_s(),
        &[],
    );
    let sim_time_s = shared.borrow().time_s();
    let mut record = TrialRecord::new(
        *index,
        *seed,
        world.subject.clone(),
        &ctx.goal_names,
        outcome,
    );
    record.safety = Some(safety);
    record.sim_time_s = sim_time_s;
    record.start = Some(world.start.clone());
    record.frames = frames;
    let force_trace = Some(ForceTrace {
        trial: *index,
        max_force_n: record.safety.as_ref().map_or(0.0, |s| s.truth.max_force_n),
        force_n: tf.truth.force_trace_n(),
    });
    Ok(TrialRun {
        record,
        force_trace,
    })
}
