//! The loaded arm: chain, limits, link geometry, and the tool stack at the flange.

use nalgebra::{Isometry3, Unit, Vector3};

use crate::error::ModelError;
use crate::frames::{FrameId, LinkId};
use crate::geometry::{LinkShape, ProbeFace, RigidInertia};

/// Number of actuated joints on the base-to-probe chain.
pub const DOF: usize = 6;

/// URDF link names that the conventions' frames are read from.
pub const FLANGE_LINK: &str = "flange";
pub const SENSOR_LINK: &str = "sensor";
pub const PROBE_LINK: &str = "probe";

/// The shipped RM65-B + F/T sensor + probe URDF.
pub const RM65B_URDF: &str = include_str!("../rm65b/rm65b.urdf");

/// A neck-scanning start configuration of the shipped model, degrees: the probe points straight
/// down at (0.35, 0, 0.20) m in `base` with its array along base +y, elbow up, wrist clear of
/// singularities. A good IK seed for the neck workspace.
pub const RM65B_NECK_HOME_DEG: [f64; DOF] = [0.0, -36.36, -34.35, 0.0, -109.28, -90.0];

/// Limits of one joint, SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimit {
    /// `-inf` for continuous joints.
    pub lower_rad: f64,
    /// `+inf` for continuous joints.
    pub upper_rad: f64,
    pub max_speed_rad_s: f64,
    pub max_accel_rad_s2: f64,
}

impl JointLimit {
    pub fn contains(&self, q_rad: f64) -> bool {
        q_rad >= self.lower_rad && q_rad <= self.upper_rad
    }
    pub fn clamp(&self, q_rad: f64) -> f64 {
        q_rad.clamp(self.lower_rad, self.upper_rad)
    }
}

/// One actuated joint: `pre` takes the previous segment frame to the joint frame, then the joint
/// rotates by q about `axis` (in the joint frame). The child link frame is the rotated joint frame.
#[derive(Clone, Debug)]
pub(crate) struct ChainJoint {
    pub name: String,
    pub pre: Isometry3<f64>,
    pub axis: Unit<Vector3<f64>>,
    pub axis_is_z: bool,
}

/// Where a link sits: `segment` actuated joints above it (0 = base), at a fixed `offset`
/// from that segment's frame.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LinkPlacement {
    pub segment: usize,
    pub offset: Isometry3<f64>,
}

/// What the URDF says about one link.
#[derive(Clone, Debug)]
pub struct LinkInfo {
    pub name: String,
    /// Mass properties in the link frame.
    pub inertia: RigidInertia,
    pub collision: Vec<LinkShape>,
    pub visual: Vec<LinkShape>,
    /// Name of the joint whose child this link is (`None` for the root).
    pub parent_joint: Option<String>,
    /// Name of that joint's parent link (`None` for the root).
    pub parent_link: Option<String>,
}

/// A serial arm loaded from URDF, with the conventions' `flange`, `sensor` and `probe` frames.
///
/// Immutable after loading and `Send + Sync`, so one model can be shared (`Arc`) between the
/// twin, the controllers and the drivers.
#[derive(Clone, Debug)]
pub struct KinematicModel {
    name: String,
    links: Vec<LinkInfo>,
    placement: Vec<LinkPlacement>,
    /// Links parents-first.
    order: Vec<LinkId>,
    pub(crate) chain: [ChainJoint; DOF],
    limits: [JointLimit; DOF],
    /// flange, sensor, probe.
    frames: [LinkId; 3],
    tool: RigidInertia,
    probe_face: Option<ProbeFace>,
}

impl KinematicModel {
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn from_parts(
        name: String,
        links: Vec<LinkInfo>,
        placement: Vec<LinkPlacement>,
        order: Vec<LinkId>,
        chain: [ChainJoint; DOF],
        limits: [JointLimit; DOF],
        frames: [LinkId; 3],
        tool: RigidInertia,
        probe_face: Option<ProbeFace>,
    ) -> Self {
        Self {
            name,
            links,
            placement,
            order,
            chain,
            limits,
            frames,
            tool,
            probe_face,
        }
    }

    /// The URDF robot name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Names of the six actuated joints, base first.
    pub fn joint_names(&self) -> [&str; DOF] {
        std::array::from_fn(|k| self.chain[k].name.as_str())
    }

    /// Position, speed and acceleration limits of the six joints.
    pub fn joint_limits(&self) -> &[JointLimit; DOF] {
        &self.limits
    }

    /// `(lower, upper)` position limits, radians.
    pub fn joint_position_limits_rad(&self) -> [(f64, f64); DOF] {
        std::array::from_fn(|k| (self.limits[k].lower_rad, self.limits[k].upper_rad))
    }

    pub fn max_joint_speed_rad_s(&self) -> [f64; DOF] {
        std::array::from_fn(|k| self.limits[k].max_speed_rad_s)
    }

    pub fn max_joint_accel_rad_s2(&self) -> [f64; DOF] {
        std::array::from_fn(|k| self.limits[k].max_accel_rad_s2)
    }

    /// Whether every joint is within its position limits.
    pub fn within_limits(&self, q_rad: &[f64; DOF]) -> bool {
        q_rad
            .iter()
            .zip(&self.limits)
            .all(|(q, l)| q.is_finite() && l.contains(*q))
    }

    /// Clamps every joint into its position limits.
    pub fn clamp_to_limits(&self, q_rad: &[f64; DOF]) -> [f64; DOF] {
        std::array::from_fn(|k| self.limits[k].clamp(q_rad[k]))
    }

    /// All links, in URDF order (index = [`LinkId::index`]).
    pub fn links(&self) -> &[LinkInfo] {
        &self.links
    }

    pub fn link(&self, id: LinkId) -> &LinkInfo {
        &self.links[id.0]
    }

    /// Links parents-first (the root first).
    pub fn links_in_tree_order(&self) -> &[LinkId] {
        &self.order
    }

    pub fn link_id(&self, name: &str) -> Option<LinkId> {
        self.links.iter().position(|l| l.name == name).map(LinkId)
    }

    /// The frame of a link by name: `flange`, `sensor` and `probe` map to their named frames.
    pub fn frame_by_name(&self, name: &str) -> Result<FrameId, ModelError> {
        match name {
            FLANGE_LINK => Ok(FrameId::Flange),
            SENSOR_LINK => Ok(FrameId::Sensor),
            PROBE_LINK => Ok(FrameId::Probe),
            _ => self
                .link_id(name)
                .map(FrameId::Link)
                .ok_or_else(|| ModelError::MissingFrame {
                    name: name.to_string(),
                    purpose: "requested frame",
                }),
        }
    }

    /// Number of actuated joints above a link (0 for the base, 6 for the flange and the tool):
    /// the link moves rigidly with the child of joint `segment` (1-based).
    pub fn link_segment(&self, id: LinkId) -> usize {
        self.placement[id.0].segment
    }

    /// `segment_from_link`: the link's fixed pose in its segment frame.
    pub fn link_offset(&self, id: LinkId) -> Isometry3<f64> {
        self.placement[id.0].offset
    }

    pub(crate) fn frame_link(&self, frame: FrameId) -> LinkId {
        match frame {
            FrameId::Flange => self.frames[0],
            FrameId::Sensor => self.frames[1],
            FrameId::Probe => self.frames[2],
            FrameId::Link(id) => id,
        }
    }

    pub(crate) fn frame_placement(&self, frame: FrameId) -> LinkPlacement {
        self.placement[self.frame_link(frame).0]
    }

    /// The fixed pose of frame `b` in frame `a` when both move with the same segment.
    fn fixed_between(&self, a: FrameId, b: FrameId) -> Isometry3<f64> {
        let pa = self.frame_placement(a);
        let pb = self.frame_placement(b);
        debug_assert_eq!(pa.segment, pb.segment);
        pa.offset.inverse() * pb.offset
    }

    /// `flange_from_sensor`: the measuring frame in the flange frame (fixed).
    pub fn flange_from_sensor(&self) -> Isometry3<f64> {
        self.fixed_between(FrameId::Flange, FrameId::Sensor)
    }

    /// `sensor_from_probe`: the TCP in the measuring frame (fixed).
    pub fn sensor_from_probe(&self) -> Isometry3<f64> {
        self.fixed_between(FrameId::Sensor, FrameId::Probe)
    }

    /// `flange_from_probe`: the tool transform a controller is configured with.
    pub fn flange_from_probe(&self) -> Isometry3<f64> {
        self.fixed_between(FrameId::Flange, FrameId::Probe)
    }

    /// Mass properties of everything the F/T sensor carries (the sensor's tool-side half, the
    /// clamp and the probe), in the `sensor` frame. Gravity compensation subtracts
    /// `mass * g` acting at `com_m`.
    pub fn tool_inertia(&self) -> RigidInertia {
        self.tool
    }

    pub fn tool_mass_kg(&self) -> f64 {
        self.tool.mass_kg
    }

    /// Centre of mass of the carried tool, `sensor` frame, metres.
    pub fn tool_com_in_sensor_m(&self) -> Vector3<f64> {
        self.tool.com_m
    }

    /// The probe face footprint (from the URDF's `probe_face` collision box), if the URDF has one.
    pub fn probe_face(&self) -> Option<ProbeFace> {
        self.probe_face
    }

    /// The static load the carried tool puts on the sensor, in the `sensor` frame: force
    /// `m g` and torque `com x m g` (what the sensor reads at rest with no contact and no bias).
    /// `sensor_rotation_base` is the sensor frame's orientation in `base`; `gravity_base_m_s2`
    /// is gravity in `base` (e.g. `(0, 0, -9.81)`).
    pub fn tool_gravity_load_in_sensor(
        &self,
        sensor_rotation_base: &nalgebra::UnitQuaternion<f64>,
        gravity_base_m_s2: &Vector3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let g_s = sensor_rotation_base.inverse() * gravity_base_m_s2;
        let f = g_s * self.tool.mass_kg;
        (f, self.tool.com_m.cross(&f))
    }
}
