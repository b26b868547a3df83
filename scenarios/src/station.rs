//! The twin behind the RealMan protocol: the twin's ports served by the protocol server as a
//! controller backend, with a sidecar context (the trial's imager and judge, which must live
//! beside the twin on the server thread). `sonotwin serve-rm65`, link-fault trials and the
//! driver's end-to-end tests all stand the twin up this way.

use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{Context, Result};
use controllers::kinematics::{ArmKinematics, Kinematics};
use drivers::realman::server::{
    self, ControllerBackend, PortBackend, PortBackendConfig, ServerConfig, Tap, TapRecord,
    TappedBackend,
};

/// The controller's backend over a twin that the caller built (with whatever contact model and
/// start pose its trial needs): the twin's ports, the controllers' kinematics for `movel`, and the
/// probe as the controller's tool frame. Build it on the server thread (the twin is not `Send`).
pub fn twin_port_backend(
    shared: &sim::SharedTwin,
    model: Arc<robot_models::KinematicModel>,
) -> PortBackend<sim::SimArm, sim::SimFt, sim::SimClock> {
    let (arm, ft, clock) = sim::ports(shared);
    let kin: Arc<dyn Kinematics> = Arc::new(ArmKinematics::new(model.clone()));
    let config = PortBackendConfig {
        tool_name: "sonotwin_probe".into(),
        flange_from_tool: model.flange_from_probe(),
        payload_kg: model.tool_mass_kg(),
        ..PortBackendConfig::default()
    };
    PortBackend::new(arm, ft, clock, Some(kin), config)
}

/// The twin as the controller's backend: the RM65-B model, its physics twin at the neck home
/// pose in free air, served by [`twin_port_backend`].
pub fn twin_backend(seed: u64) -> Result<Box<dyn ControllerBackend>> {
    let model =
        Arc::new(robot_models::KinematicModel::rm65b().context("loading the RM65-B model")?);
    let mut twin = sim::Twin::new(
        model.clone(),
        sim::TwinConfig::default(),
        Box::new(sim::NoContact),
        seed,
    )
    .context("building the twin")?;
    let home = robot_models::RM65B_NECK_HOME_DEG.map(f64::to_radians);
    twin.set_joint_positions(&home)
        .context("placing the twin at its home pose")?;
    let shared = sim::share(twin);
    Ok(Box::new(twin_port_backend(&shared, model)))
}

/// A twin served over the RealMan protocol together with a sidecar context `X` built beside it
/// on the server thread (for example the B-mode imager and the phantom judge of a trial, which
/// must see the twin): the client-side loop talks to the arm through `RealmanClient` at
/// `server.addr()` and to `X` through `RemoteImager` / `RemoteJudge` over `sidecar`.
pub struct TwinStation<X> {
    pub server: server::ServerHandle,
    pub sidecar: server::SidecarHandle<X>,
}

/// Starts a [`TwinStation`]. `build` runs on the server thread and returns the twin (already at
/// its start pose), the model it was built from, and the sidecar context. `tap` records what is
/// served, with frame times on the given epoch.
pub fn serve_twin_station<X, F>(
    config: ServerConfig,
    tap: Option<(Tap, Instant)>,
    build: F,
) -> Result<TwinStation<X>>
where
    X: 'static,
    F: FnOnce() -> Result<(sim::SharedTwin, Arc<robot_models::KinematicModel>, X), String>
        + Send
        + 'static,
{
    let (sidecar, jobs) = server::sidecar_channel::<X>();
    let server = server::spawn(config, move || {
        let (twin, model, context) = build()?;
        let backend = twin_port_backend(&twin, model);
        let (tap, epoch) =
            tap.unwrap_or_else(|| (Arc::new(Mutex::new(TapRecord::default())), Instant::now()));
        let tapped = TappedBackend::with_epoch(backend, tap, epoch);
        Ok(server::Sidecar::new(tapped, context, jobs))
    })?;
    Ok(TwinStation { server, sidecar })
}

/// What lives beside the served twin of a scenario on the server thread: the scanner (the
/// B-mode renderer at the twin's true probe pose) and the phantom judge.
pub struct ScenarioStation {
    imager: sim::BModeImager,
    judge: sim::PhantomJudge,
}

/// The station's service: each request runs on the server thread through the sidecar, between
/// two protocol messages, so it sees the arm as the last reply described it.
struct SidecarService {
    handle: server::SidecarHandle<ScenarioStation>,
    timeout_s: f64,
}

fn sidecar_error(port: &'static str, e: server::SidecarError) -> controllers::PortError {
    match e {
        server::SidecarError::Timeout(timeout_s) => {
            controllers::PortError::Timeout { port, timeout_s }
        }
        server::SidecarError::Gone => controllers::PortError::Disconnected {
            port,
            detail: "the served twin has stopped".into(),
        },
    }
}

impl drivers::station::StationService for SidecarService {
    fn frame(&mut self) -> Result<controllers::Frame, controllers::PortError> {
        self.handle
            .call(self.timeout_s, |s| {
                controllers::Imager::capture(&mut s.imager)
            })
            .map_err(|e| sidecar_error("station imager", e))?
    }

    fn judge(
        &mut self,
        goal_index: usize,
    ) -> Result<controllers::GoalVerdict, controllers::PortError> {
        self.handle
            .call(self.timeout_s, move |s| {
                controllers::GoalJudge::judge(&mut s.judge, goal_index)
            })
            .map_err(|e| sidecar_error("station judge", e))?
    }

    fn truth(&mut self, goal_index: usize) -> Option<controllers::GroundTruth> {
        self.handle
            .call(self.timeout_s, move |s| {
                controllers::GoalJudge::ground_truth(&mut s.judge, goal_index)
            })
            .ok()
            .flatten()
    }
}

/// How `serve-rm65 --scenario` stands the scenario's twin up.
#[derive(Clone, Debug, Default)]
pub struct ScenarioServeOptions {
    /// The payload the controller reports instead of the model's probe (a wrong tool
    /// configuration, for preflight's tests).
    pub payload_kg: Option<f64>,
}

/// The served twin of a deployment scenario: its first subject's phantom placed by
/// `[placement]`, with tissue contact, the arm at the neck home pose in free air, the probe as
/// the controller's tool; and the station's
/// service for frames and verdicts. The backend must be served on this thread (the twin is not
/// `Send`); the service may go to any thread.
pub fn scenario_backend(
    scenario: &crate::scenario::Scenario,
    options: &ScenarioServeOptions,
) -> Result<(
    Box<dyn ControllerBackend>,
    Box<dyn drivers::station::StationService>,
)> {
    let ctx = crate::trial::CampaignContext::new(scenario)?;
    // Trial 0's patient, without its start pose: a served twin must stand up even where the
    // scenario's start poses are out of reach (preflight is there to say so).
    let world = crate::trial::build_unplaced(&ctx, scenario, 0, scenario.seed)
        .context("building the served twin")?;
    let mut twin = world.twin;
    let home = robot_models::RM65B_NECK_HOME_DEG.map(f64::to_radians);
    twin.set_joint_positions(&home)
        .context("placing the twin at its home pose")?;
    if twin.last_contact().wrench_on_probe_base.force_n.norm() > 1e-6 {
        anyhow::bail!(
            "the served twin: the probe touches the skin at the neck home pose; move [placement] away from the arm"
        );
    }
    let twin = sim::share(twin);
    let imager = sim::BModeImager::new(
        twin.clone(),
        world.phantom.clone(),
        phantoms::render::ProbeConfig::default(),
        world.base_from_phantom,
    )
    .map_err(|e| anyhow::anyhow!("the served scanner: {e}"))?;
    let judge = sim::PhantomJudge::new(
        twin.clone(),
        world.phantom.clone(),
        world.task,
        ctx.tolerances.clone(),
        world.base_from_phantom,
    );
    let mut backend = twin_port_backend(&twin, ctx.model.clone());
    if let Some(kg) = options.payload_kg {
        backend.set_payload_kg(kg);
    }
    let (handle, jobs) = server::sidecar_channel::<ScenarioStation>();
    let sidecar = server::Sidecar::new(backend, ScenarioStation { imager, judge }, jobs);
    Ok((
        Box::new(sidecar),
        Box::new(SidecarService {
            handle,
            timeout_s: 2.0,
        }),
    ))
}
