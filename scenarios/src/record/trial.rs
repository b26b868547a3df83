//! One trial's recorder: the static scene, then the loop's ticks, frames, decisions and safety
//! events as buffered series.

use std::sync::Arc;

use controllers::episode::{EpisodeObserver, TickRecord};
use controllers::safety::{SafetyAction, SafetyEvent};
use controllers::{Decision, Frame, GoalJudge, Imager};
use nalgebra::{Isometry3, Point3};
use phantoms::anatomy::Group;
use phantoms::goals::{GoalTolerances, Task};
use phantoms::render::ProbeConfig;
use phantoms::Phantom;
use rerun::{AsComponents, RecordingStream};
use robot_models::KinematicModel;
use sim::{BModeImager, PhantomJudge, SharedTwin};

use super::config::{
    sanitize, trial_root, RecordRates, BLOCK_WALL, FORCE_ARROW_M_PER_N, SETPOINT_HZ,
};
use super::images::{preview_probe, texture_rgb};
use super::rows::{due, log_row, log_static, timepoint, warn_once, Blocks};
use super::scene::{
    capsule_mesh, f32x3, link_visuals, mesh_of, skin_mesh, structure_style, transform, LinkEntity,
    CHAIN_PIECES,
};

/// What a trial's recorder is told about the trial.
pub struct TrialInfo<'a> {
    pub index: u32,
    pub seed: u64,
    pub subject: &'a str,
    pub scenario: &'a str,
    pub goal_names: &'a [String],
    pub model: Arc<KinematicModel>,
    pub probe: &'a ProbeConfig,
}

impl<'a> TrialInfo<'a> {
    /// What trial `world` of `scenario` tells its recorder (the same for a twin trial and a
    /// trial on the arm, which is planned from the same world).
    pub fn of(
        world: &'a crate::trial::TrialWorld,
        scenario: &'a crate::scenario::Scenario,
        ctx: &'a crate::trial::CampaignContext,
        probe: &'a ProbeConfig,
    ) -> Self {
        TrialInfo {
            index: world.index,
            seed: world.seed,
            subject: &world.subject,
            scenario: &scenario.name,
            goal_names: &ctx.goal_names,
            model: ctx.model.clone(),
            probe,
        }
    }
}

/// Ground truth only the twin has: the twin itself, the phantom and the goal judge.
pub struct TwinTruth {
    pub twin: SharedTwin,
    pub phantom: Arc<Phantom>,
    pub base_from_phantom: Isometry3<f64>,
    pub task: Task,
    pub tolerances: GoalTolerances,
}

/// The [`EpisodeObserver`] that logs one trial.
///
/// On the loop's thread it only appends numbers and strings to per-entity buffers (and, on the
/// twin, renders a frame at `twin_image_hz`); every `block_s` of trial time the buffers go out
/// as one chunk per entity, so the stream's threads wake a few times per simulated second
/// rather than once per value.
pub struct TrialRecorder {
    stream: RecordingStream,
    rates: RecordRates,
    root: String,
    model: Arc<KinematicModel>,
    links: Vec<LinkEntity>,
    truth: Option<TwinTruth>,
    judge: Option<PhantomJudge>,
    /// Renders frames on the twin when the loop does not (a policy that ignores images).
    imager: Option<BModeImager>,
    /// The loop delivers frames: log those, render none.
    frames_arrive: bool,
    next_image_s: f64,
    goal_names: Vec<String>,
    /// Decisions so far (the `step` timeline).
    step: u64,
    goal_index: Option<usize>,
    next_tick_s: f64,
    next_pose_s: f64,
    frames_seen: u64,
    images_logged: u64,
    block_start_s: f64,
    block_wall: std::time::Instant,
    ticks_seen: u64,
    blocks: Blocks,
    last_lift: Option<[f32; 3]>,
    last_setpoint: Option<f64>,
    next_setpoint_s: f64,
    next_truth_s: f64,
    next_texture_s: f64,
    image_path: String,
    plane_path: String,
}

impl TrialRecorder {
    pub(super) fn new(
        stream: &RecordingStream,
        rates: &RecordRates,
        info: &TrialInfo<'_>,
        truth: Option<TwinTruth>,
    ) -> TrialRecorder {
        let root = trial_root(info.index);
        let model = info.model.clone();
        let links: Vec<LinkEntity> = model
            .links_in_tree_order()
            .iter()
            .filter(|&&id| !model.link(id).visual.is_empty())
            .map(|&id| LinkEntity {
                path: format!("{root}/world/arm/{}", sanitize(&model.link(id).name)),
                id,
            })
            .collect();
        let judge = truth.as_ref().map(|t| {
            PhantomJudge::new(
                t.twin.clone(),
                t.phantom.clone(),
                t.task,
                t.tolerances.clone(),
                t.base_from_phantom,
            )
        });
        let preview = preview_probe(info.probe, rates.twin_image_px);
        let imager = truth.as_ref().and_then(|t| {
            BModeImager::new(
                t.twin.clone(),
                t.phantom.clone(),
                preview.clone(),
                t.base_from_phantom,
            )
            .ok()
        });
        let blocks = Blocks::new(&root, &links);
        let mut r = TrialRecorder {
            stream: stream.clone(),
            rates: rates.clone(),
            image_path: format!("{root}/image/bmode"),
            plane_path: format!("{root}/world/probe/image_plane"),
            root,
            model,
            links,
            truth,
            judge,
            imager,
            frames_arrive: false,
            next_image_s: f64::NEG_INFINITY,
            goal_names: info.goal_names.to_vec(),
            step: 0,
            goal_index: None,
            next_tick_s: f64::NEG_INFINITY,
            next_pose_s: f64::NEG_INFINITY,
            frames_seen: 0,
            images_logged: 0,
            block_start_s: 0.0,
            block_wall: std::time::Instant::now(),
            ticks_seen: 0,
            blocks,
            last_lift: None,
            last_setpoint: None,
            next_setpoint_s: f64::NEG_INFINITY,
            next_truth_s: f64::NEG_INFINITY,
            next_texture_s: f64::NEG_INFINITY,
        };
        r.log_scene(info);
        r
    }

    fn path(&self, rel: &str) -> String {
        format!("{}/{rel}", self.root)
    }

    /// Everything that does not change during the trial.
    fn log_scene(&mut self, info: &TrialInfo<'_>) {
        let s = &self.stream;
        let root = &self.root;
        log_static(
            s,
            &format!("{root}/world"),
            &rerun::ViewCoordinates::RIGHT_HAND_Z_UP(),
        );
        log_static(
            s,
            &format!("{root}/info"),
            &rerun::TextDocument::from_markdown(format!(
                "# Trial {}\n\n- scenario: `{}`\n- subject: `{}`\n- trial seed: `{}`\n- goals: {}\n",
                info.index,
                info.scenario,
                info.subject,
                info.seed,
                info.goal_names.join(" -> ")
            )),
        );
        for link in &self.links {
            if let Some(batches) = link_visuals(&self.model.link(link.id).visual) {
                if let Err(e) = s.log_serialized_batches(link.path.as_str(), true, batches) {
                    warn_once(&format!("recording {}: {e}", link.path));
                }
            }
        }
        // The probe TCP and its image plane: a quad in the probe's x-z plane, columns along +x,
        // rows along +z (depth), as conventions.md defines the image.
        let probe = format!("{root}/world/probe");
        log_static(s, &probe, &rerun::TransformAxes3D::new(0.02));
        // The lens footprint (the close-up leaves the probe housing out: it hides the plane).
        if let Some(face) = self.model.probe_face() {
            let (hx, hy) = (face.half_length_x_m as f32, face.half_width_y_m as f32);
            log_static(
                s,
                &format!("{probe}/face"),
                &rerun::LineStrips3D::new([[
                    [-hx, -hy, 0.0],
                    [hx, -hy, 0.0],
                    [hx, hy, 0.0],
                    [-hx, hy, 0.0],
                    [-hx, -hy, 0.0],
                ]])
                .with_colors([rerun::Color::from_rgb(30, 30, 30)])
                .with_radii([0.0008f32]),
            );
        }
        let half = (info.probe.aperture_m() / 2.0) as f32;
        let depth = info.probe.depth_m as f32;
        log_static(
            s,
            &format!("{probe}/image_plane"),
            &rerun::Mesh3D::new([
                [-half, 0.0, 0.0],
                [half, 0.0, 0.0],
                [half, 0.0, depth],
                [-half, 0.0, depth],
            ])
            .with_triangle_indices([[0, 1, 2], [0, 2, 3]])
            .with_vertex_normals([[0.0, -1.0, 0.0]; 4])
            .with_vertex_texcoords([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
            .with_face_rendering(rerun::components::MeshFaceRendering::DoubleSided),
        );
        // Until the first frame: a dark plane.
        log_row(
            s,
            &format!("{probe}/image_plane"),
            timepoint(0.0, 0),
            &rerun::Mesh3D::update_fields().with_albedo_texture(
                rerun::ImageFormat::rgb8([2, 2]),
                rerun::components::ImageBuffer::from(vec![20u8; 12]),
            ),
        );
        let contact: Vec<_> = rerun::Points3D::update_fields()
            .with_colors([rerun::Color::from_rgb(255, 230, 0)])
            .with_radii([0.0035f32])
            .as_serialized_batches()
            .into_iter()
            .chain(
                rerun::Arrows3D::update_fields()
                    .with_colors([rerun::Color::from_rgb(255, 200, 0)])
                    .with_radii([0.0025f32])
                    .as_serialized_batches(),
            )
            .collect();
        let contact_path = format!("{root}/world/contact");
        if let Err(e) = s.log_serialized_batches(contact_path.as_str(), true, contact) {
            warn_once(&format!("recording {contact_path}: {e}"));
        }
        // Series styles.
        let series = |rel: &str, names: &[&str], colors: &[[u8; 3]]| {
            log_static(
                s,
                &format!("{root}/{rel}"),
                &rerun::SeriesLines::new()
                    .with_names(names.iter().map(|n| n.to_string()))
                    .with_colors(
                        colors
                            .iter()
                            .map(|c| rerun::Color::from_rgb(c[0], c[1], c[2])),
                    ),
            );
        };
        let xyz = [[230, 60, 60], [60, 180, 60], [60, 110, 230]];
        series("force/ft/force_n", &["fx (N)", "fy (N)", "fz (N)"], &xyz);
        series(
            "force/ft/torque_nm",
            &["tx (N m)", "ty (N m)", "tz (N m)"],
            &xyz,
        );
        series(
            "force/contact/force_n",
            &["normal (N)", "|F| (N)"],
            &[[240, 140, 20], [150, 150, 150]],
        );
        series(
            "force/contact/setpoint_n",
            &["setpoint (N)"],
            &[[40, 40, 200]],
        );
        series("goal/index", &["active goal"], &[[120, 120, 120]]);
        series(
            "goal/distance",
            &["goal distance (tolerances)"],
            &[[200, 40, 160]],
        );
        if self.truth.is_some() {
            self.log_phantom();
            log_static(
                s,
                &format!("{root}/world/goal"),
                &rerun::TransformAxes3D::new(0.03),
            );
            log_static(
                s,
                &format!("{root}/world/goal/image_plane"),
                &rerun::LineStrips3D::new([[
                    [-half, 0.0, 0.0],
                    [half, 0.0, 0.0],
                    [half, 0.0, depth],
                    [-half, 0.0, depth],
                    [-half, 0.0, 0.0],
                ]])
                .with_colors([rerun::Color::from_rgb(60, 230, 120)])
                .with_radii([0.0006f32]),
            );
        }
    }

    /// The anatomy as meshes at rest; its motion is logged as transforms of `anatomy` (rigid)
    /// and `anatomy/larynx` (swallowing).
    fn log_phantom(&self) {
        let Some(t) = &self.truth else { return };
        let s = &self.stream;
        let phantom_path = self.path("world/phantom");
        log_static(s, &phantom_path, &transform(&t.base_from_phantom));
        let skin = skin_mesh(&t.phantom.anatomy().skin);
        log_static(
            s,
            &format!("{phantom_path}/anatomy/skin"),
            &skin
                .with_albedo_factor(rerun::Rgba32::from_unmultiplied_rgba(235, 190, 160, 40))
                .with_face_rendering(rerun::components::MeshFaceRendering::Front),
        );
        for st in &t.phantom.anatomy().structures {
            let Some((name, color)) = structure_style(st.kind) else {
                continue;
            };
            let group = st.group;
            let mut verts: Vec<[f32; 3]> = Vec::new();
            let mut tris: Vec<[u32; 3]> = Vec::new();
            // Long chains of overlapping pieces (vessels, trachea, spine) are drawn without
            // their rounded caps, which the neighbours hide: a third of the vertices.
            let cap_rings = if st.pieces.len() > CHAIN_PIECES { 0 } else { 2 };
            for piece in &st.pieces {
                capsule_mesh(piece, cap_rings, &mut verts, &mut tris);
            }
            if tris.is_empty() {
                continue;
            }
            let sub = match group {
                Group::Static => "anatomy",
                Group::Laryngeal => "anatomy/larynx",
            };
            log_static(
                s,
                &format!("{phantom_path}/{sub}/{name}"),
                &mesh_of(verts, tris).with_albedo_factor(color),
            );
        }
    }

    /// Links, probe, anatomy motion, contact point and force arrow, at `links_hz`.
    fn record_poses(&mut self, tick: &TickRecord<'_>, state: &controllers::ArmState) {
        let (t, step) = (tick.time_s, self.step);
        let seg = self.model.segment_poses(&state.joint_positions_rad);
        for (k, l) in self.links.iter().enumerate() {
            let pose = seg[self.model.link_segment(l.id)] * self.model.link_offset(l.id);
            self.blocks.poses[k].push(t, step, &pose);
        }
        let probe_k = self.links.len();
        self.blocks.poses[probe_k].push(t, step, &state.tcp_pose);

        // The force the probe applies to the tissue (the opposite of the contact wrench on the
        // probe), in base axes, drawn outside the tissue with its tip on the contact point.
        let force_base = state.tcp_pose.rotation * (-tick.contact.force_n);
        let arrow = force_base * FORCE_ARROW_M_PER_N;
        let tcp = Point3::from(state.tcp_pose.translation.vector);
        let (point, touching) = match &self.truth {
            Some(truth) => {
                let phantom = &truth.phantom;
                self.blocks.anatomy.push(t, step, &phantom.anatomy_pose(t));
                let lift = f32x3(&phantom.group_offset(Group::Laryngeal, t));
                if self.last_lift != Some(lift) {
                    self.last_lift = Some(lift);
                    self.blocks.larynx.push(
                        t,
                        step,
                        &Isometry3::translation(
                            f64::from(lift[0]),
                            f64::from(lift[1]),
                            f64::from(lift[2]),
                        ),
                    );
                }
                let c = *truth.twin.borrow().last_contact();
                (c.contact_point_base.unwrap_or(tcp), c.in_contact)
            }
            None => (tcp, tick.normal_force_n > 0.2),
        };
        self.blocks.contact.push(
            t,
            step,
            touching.then(|| {
                (
                    f32x3(&point.coords),
                    f32x3(&(point.coords - arrow)),
                    f32x3(&arrow),
                )
            }),
        );
    }

    fn goal_name(&self, k: usize) -> String {
        self.goal_names
            .get(k)
            .cloned()
            .unwrap_or_else(|| format!("goal {}", k + 1))
    }

    /// Per policy step: the active goal, its ground truth, and (twin, when the loop renders no
    /// frames) a frame of our own.
    fn policy_step(&mut self, time_s: f64, step: u64, goal_index: usize) {
        if self.goal_index != Some(goal_index) {
            self.goal_index = Some(goal_index);
            let text = format!("goal {}: {}", goal_index + 1, self.goal_name(goal_index));
            self.blocks
                .decisions
                .push(time_s, step, text, rerun::TextLogLevel::INFO);
        }
        let truth_due = due(&mut self.next_truth_s, time_s, self.rates.truth_hz);
        if truth_due {
            self.blocks
                .goal_index
                .push(time_s, step, &[goal_index as f64 + 1.0]);
        }
        if let Some(judge) = self.judge.as_mut().filter(|_| truth_due) {
            if let Some(gt) = judge.ground_truth(goal_index) {
                self.blocks
                    .goal_distance
                    .push(time_s, step, &[gt.goal_distance]);
                self.blocks.goal_pose.push(time_s, step, &gt.goal_tcp_pose);
            }
        }
        if !self.frames_arrive && due(&mut self.next_image_s, time_s, self.rates.twin_image_hz) {
            let frame = self.imager.as_mut().and_then(|im| im.capture().ok());
            if let Some(frame) = frame {
                self.log_frame(&frame);
            }
        }
    }

    /// The B-mode image, and at most at `texture_hz` the image plane's texture (rows: a few
    /// per second, each a frame).
    fn log_frame(&mut self, frame: &Frame) {
        if frame.pixels.len() != frame.width * frame.height {
            return;
        }
        let tp = timepoint(frame.time_s, self.step);
        log_row(
            &self.stream,
            &self.image_path,
            tp.clone(),
            &rerun::Image::from_l8(
                frame.pixels.clone(),
                [frame.width as u32, frame.height as u32],
            ),
        );
        if due(
            &mut self.next_texture_s,
            frame.time_s,
            self.rates.texture_hz,
        ) {
            let (rgb, w, h) = texture_rgb(frame, self.rates.texture_px);
            log_row(
                &self.stream,
                &self.plane_path,
                tp,
                &rerun::Mesh3D::update_fields().with_albedo_texture(
                    rerun::ImageFormat::rgb8([w as u32, h as u32]),
                    rerun::components::ImageBuffer::from(rgb),
                ),
            );
        }
        self.images_logged += 1;
    }

    /// Sends what is buffered (the end of a trial; also on drop).
    pub fn finish(&mut self) {
        self.blocks.send(&self.stream);
    }
}

impl Drop for TrialRecorder {
    fn drop(&mut self) {
        self.blocks.send(&self.stream);
    }
}

impl EpisodeObserver for TrialRecorder {
    fn on_tick(&mut self, tick: &TickRecord<'_>) {
        let t = tick.time_s;
        if due(&mut self.next_tick_s, t, self.rates.scalars_hz) {
            let b = &mut self.blocks;
            if let Some(ft) = tick.ft {
                let (f, m) = (ft.wrench.force_n, ft.wrench.torque_nm);
                b.ft_force.push(t, self.step, &[f.x, f.y, f.z]);
                b.ft_torque.push(t, self.step, &[m.x, m.y, m.z]);
                b.contact_force.push(
                    t,
                    self.step,
                    &[tick.normal_force_n, tick.contact.force_n.norm()],
                );
            }
            if let Some(sp) = tick.setpoint_n {
                // A setpoint rarely changes: a sample when it does and at SETPOINT_HZ.
                let changed = self.last_setpoint != Some(sp);
                if due(&mut self.next_setpoint_s, t, SETPOINT_HZ) || changed {
                    self.last_setpoint = Some(sp);
                    b.setpoint.push(t, self.step, &[sp]);
                }
            }
        }
        if let Some(state) = tick.state {
            if due(&mut self.next_pose_s, t, self.rates.links_hz) {
                self.record_poses(tick, state);
            }
        }
        // Every 4th tick is often enough to look at the wall clock.
        if t - self.block_start_s >= self.rates.block_s
            || (self.ticks_seen % 4 == 0 && self.block_wall.elapsed() >= BLOCK_WALL)
        {
            self.blocks.send(&self.stream);
            self.block_start_s = t;
            self.block_wall = std::time::Instant::now();
        }
        self.ticks_seen += 1;
    }

    fn wants_frames(&self) -> bool {
        // On the twin the recorder renders its own frames at `twin_image_hz` (the loop then
        // renders none for a policy that does not look at images); elsewhere it logs the loop's.
        self.imager.is_none()
    }

    fn on_frame(&mut self, frame: &Frame, _goal_index: usize) {
        self.frames_arrive = true;
        self.frames_seen += 1;
        if (self.frames_seen - 1) % u64::from(self.rates.image_every) == 0 {
            self.log_frame(frame);
        }
    }

    fn on_decision(&mut self, time_s: f64, step: u64, decision: &Decision, goal_index: usize) {
        self.policy_step(time_s, step, goal_index);
        let (text, level) = if decision.stop {
            (
                format!(
                    "step {step}: STOP (goal {} {} reached?)",
                    goal_index + 1,
                    self.goal_name(goal_index)
                ),
                rerun::TextLogLevel::WARN,
            )
        } else {
            (
                format!(
                    "step {step}: {} {} (goal {})",
                    decision.axis.name(),
                    decision.bin.name(),
                    goal_index + 1
                ),
                rerun::TextLogLevel::DEBUG,
            )
        };
        self.blocks.decisions.push(time_s, step, text, level);
        self.step = step + 1;
    }

    fn on_safety_event(&mut self, event: &SafetyEvent) {
        let level = match event.action {
            SafetyAction::Warn => rerun::TextLogLevel::WARN,
            SafetyAction::Retract | SafetyAction::Stop => rerun::TextLogLevel::ERROR,
        };
        self.blocks
            .safety
            .push(event.time_s, self.step, format!("safety: {event}"), level);
    }
}
