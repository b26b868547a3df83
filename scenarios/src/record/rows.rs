//! Rows and buffered time series: the time points every row carries, single rows, and the
//! per-entity buffers a trial sends as one chunk each.

use nalgebra::Isometry3;
use rerun::log::{PendingRow, TimeColumn};
use rerun::{AsComponents, RecordingStream, TimeCell, TimePoint};

use super::config::{SIM_TIME, STEP};
use super::scene::{quaternion, translation, LinkEntity};

pub(super) fn timepoint(time_s: f64, step: u64) -> TimePoint {
    TimePoint::default()
        .with_index(SIM_TIME, TimeCell::from_duration_nanos(nanos(time_s)))
        .with_index(STEP, TimeCell::from_sequence(step as i64))
}

fn nanos(time_s: f64) -> i64 {
    (time_s * 1e9).round() as i64
}

pub(super) fn log_row<AS: ?Sized + AsComponents>(
    stream: &RecordingStream,
    path: &str,
    tp: TimePoint,
    what: &AS,
) {
    let row = PendingRow::from_iter(tp, what.as_serialized_batches());
    stream.record_row(path.into(), row, false);
}

pub(super) fn log_static<AS: ?Sized + AsComponents>(
    stream: &RecordingStream,
    path: &str,
    what: &AS,
) {
    if let Err(e) = stream.log_static(path, what) {
        warn_once(&format!("recording {path}: {e}"));
    }
}

pub(super) fn warn_once(message: &str) {
    static WARNED: std::sync::Once = std::sync::Once::new();
    WARNED.call_once(|| tracing::warn!("{message} (further recording errors are not reported)"));
}

/// Time columns of a buffered block.
#[derive(Default)]
struct Times {
    time_s: Vec<f64>,
    step: Vec<i64>,
}

impl Times {
    fn push(&mut self, time_s: f64, step: u64) {
        self.time_s.push(time_s);
        self.step.push(step as i64);
    }
    fn len(&self) -> usize {
        self.time_s.len()
    }
    fn columns(&self) -> [TimeColumn; 2] {
        [
            TimeColumn::new_duration_secs(SIM_TIME, self.time_s.iter().copied()),
            TimeColumn::new_sequence(STEP, self.step.iter().copied()),
        ]
    }
    fn clear(&mut self) {
        self.time_s.clear();
        self.step.clear();
    }
}

/// Whether a sample is due at `t` on a `rate_hz` schedule, advancing `next` if so: samples land
/// on the schedule's grid (no drift from ticks that miss it slightly), and a schedule that falls
/// behind (a gap in the calls) restarts rather than bursting.
pub(super) fn due(next: &mut f64, t: f64, rate_hz: f64) -> bool {
    if t + 1e-9 < *next {
        return false;
    }
    let period = 1.0 / rate_hz;
    *next = if next.is_finite() {
        (*next + period).max(t - period)
    } else {
        t + period
    };
    true
}

/// Sends one block of rows of `path` as a chunk.
fn send_block<I>(
    stream: &RecordingStream,
    path: &str,
    times: &Times,
    columns: rerun::SerializationResult<I>,
) where
    I: Iterator<Item = rerun::SerializedComponentColumn>,
{
    match columns {
        Ok(cols) => {
            if let Err(e) = stream.send_columns(path, times.columns(), cols) {
                warn_once(&format!("recording {path}: {e}"));
            }
        }
        Err(e) => warn_once(&format!("recording {path}: {e}")),
    }
}

/// A buffered series of scalars (`width` values per row: a multi-line plot).
pub(super) struct ScalarSeries {
    path: String,
    width: usize,
    times: Times,
    values: Vec<f64>,
}

impl ScalarSeries {
    fn new(path: String, width: usize) -> Self {
        ScalarSeries {
            path,
            width,
            times: Times::default(),
            values: Vec::new(),
        }
    }
    pub(super) fn push(&mut self, time_s: f64, step: u64, values: &[f64]) {
        debug_assert_eq!(values.len(), self.width);
        self.times.push(time_s, step);
        self.values.extend_from_slice(values);
    }
    fn send(&mut self, stream: &RecordingStream) {
        let n = self.times.len();
        if n == 0 {
            return;
        }
        let cols = rerun::Scalars::new(self.values.iter().copied())
            .columns(std::iter::repeat_n(self.width, n));
        send_block(stream, &self.path, &self.times, cols);
        self.times.clear();
        self.values.clear();
    }
}

/// A buffered series of transforms (translation, optionally rotation). A pose equal to the
/// last one logged (in f32) adds no row: a transform holds until the next one.
pub(super) struct PoseSeries {
    path: String,
    times: Times,
    translations: Vec<[f32; 3]>,
    rotations: Option<Vec<rerun::Quaternion>>,
    last: Option<([f32; 3], [f32; 4])>,
}

impl PoseSeries {
    fn new(path: String, rotations: bool) -> Self {
        PoseSeries {
            path,
            times: Times::default(),
            translations: Vec::new(),
            rotations: rotations.then(Vec::new),
            last: None,
        }
    }
    pub(super) fn push(&mut self, time_s: f64, step: u64, pose: &Isometry3<f64>) {
        let (tr, q) = (translation(pose), quaternion(&pose.rotation));
        if self.last == Some((tr, q.xyzw())) {
            return;
        }
        self.last = Some((tr, q.xyzw()));
        self.times.push(time_s, step);
        self.translations.push(tr);
        if let Some(r) = &mut self.rotations {
            r.push(q);
        }
    }
    fn send(&mut self, stream: &RecordingStream) {
        if self.times.len() == 0 {
            return;
        }
        let mut t = rerun::Transform3D::update_fields()
            .with_many_translation(self.translations.iter().copied());
        if let Some(r) = &self.rotations {
            t = t.with_many_quaternion(r.iter().copied());
        }
        send_block(stream, &self.path, &self.times, t.columns_of_unit_batches());
        self.times.clear();
        self.translations.clear();
        if let Some(r) = &mut self.rotations {
            r.clear();
        }
    }
}

/// A buffered text log.
pub(super) struct TextSeries {
    path: String,
    times: Times,
    texts: Vec<String>,
    levels: Vec<&'static str>,
}

impl TextSeries {
    fn new(path: String) -> Self {
        TextSeries {
            path,
            times: Times::default(),
            texts: Vec::new(),
            levels: Vec::new(),
        }
    }
    pub(super) fn push(&mut self, time_s: f64, step: u64, text: String, level: &'static str) {
        self.times.push(time_s, step);
        self.texts.push(text);
        self.levels.push(level);
    }
    fn send(&mut self, stream: &RecordingStream) {
        if self.times.len() == 0 {
            return;
        }
        let log = rerun::TextLog::update_fields()
            .with_many_text(self.texts.drain(..))
            .with_many_level(self.levels.drain(..));
        send_block(
            stream,
            &self.path,
            &self.times,
            log.columns_of_unit_batches(),
        );
        self.times.clear();
    }
}

/// The contact point and force arrow: one or no instance per row (none after lift-off).
pub(super) struct ContactSeries {
    path: String,
    times: Times,
    lengths: Vec<usize>,
    points: Vec<[f32; 3]>,
    origins: Vec<[f32; 3]>,
    vectors: Vec<[f32; 3]>,
}

impl ContactSeries {
    pub(super) fn push(
        &mut self,
        time_s: f64,
        step: u64,
        contact: Option<([f32; 3], [f32; 3], [f32; 3])>,
    ) {
        self.times.push(time_s, step);
        match contact {
            Some((p, o, v)) => {
                self.lengths.push(1);
                self.points.push(p);
                self.origins.push(o);
                self.vectors.push(v);
            }
            None => self.lengths.push(0),
        }
    }
    fn send(&mut self, stream: &RecordingStream) {
        if self.times.len() == 0 {
            return;
        }
        // Point and arrow on one entity: one chunk.
        let lengths = self.lengths.clone();
        let points = rerun::Points3D::update_fields()
            .with_positions(self.points.drain(..))
            .columns(lengths.clone());
        let arrows = rerun::Arrows3D::update_fields()
            .with_origins(self.origins.drain(..))
            .with_vectors(self.vectors.drain(..))
            .columns(lengths);
        send_block(
            stream,
            &self.path,
            &self.times,
            points.and_then(|p| arrows.map(|a| p.chain(a))),
        );
        self.times.clear();
        self.lengths.clear();
    }
}

/// Everything a trial buffers between sends.
pub(super) struct Blocks {
    pub(super) ft_force: ScalarSeries,
    pub(super) ft_torque: ScalarSeries,
    pub(super) contact_force: ScalarSeries,
    pub(super) setpoint: ScalarSeries,
    /// Links (in `TrialRecorder::links` order), then the probe TCP.
    pub(super) poses: Vec<PoseSeries>,
    pub(super) anatomy: PoseSeries,
    pub(super) larynx: PoseSeries,
    pub(super) contact: ContactSeries,
    pub(super) goal_index: ScalarSeries,
    pub(super) goal_distance: ScalarSeries,
    pub(super) goal_pose: PoseSeries,
    pub(super) decisions: TextSeries,
    pub(super) safety: TextSeries,
}

impl Blocks {
    pub(super) fn new(root: &str, links: &[LinkEntity]) -> Blocks {
        let p = |rel: &str| format!("{root}/{rel}");
        let mut poses: Vec<PoseSeries> = links
            .iter()
            .map(|l| PoseSeries::new(l.path.clone(), true))
            .collect();
        poses.push(PoseSeries::new(p("world/probe"), true));
        Blocks {
            ft_force: ScalarSeries::new(p("force/ft/force_n"), 3),
            ft_torque: ScalarSeries::new(p("force/ft/torque_nm"), 3),
            contact_force: ScalarSeries::new(p("force/contact/force_n"), 2),
            setpoint: ScalarSeries::new(p("force/contact/setpoint_n"), 1),
            poses,
            anatomy: PoseSeries::new(p("world/phantom/anatomy"), true),
            larynx: PoseSeries::new(p("world/phantom/anatomy/larynx"), false),
            contact: ContactSeries {
                path: p("world/contact"),
                times: Times::default(),
                lengths: Vec::new(),
                points: Vec::new(),
                origins: Vec::new(),
                vectors: Vec::new(),
            },
            goal_index: ScalarSeries::new(p("goal/index"), 1),
            goal_distance: ScalarSeries::new(p("goal/distance"), 1),
            goal_pose: PoseSeries::new(p("world/goal"), true),
            decisions: TextSeries::new(p("log/decisions")),
            safety: TextSeries::new(p("log/safety")),
        }
    }

    pub(super) fn send(&mut self, s: &RecordingStream) {
        self.ft_force.send(s);
        self.ft_torque.send(s);
        self.contact_force.send(s);
        self.setpoint.send(s);
        for p in &mut self.poses {
            p.send(s);
        }
        self.anatomy.send(s);
        self.larynx.send(s);
        self.contact.send(s);
        self.goal_index.send(s);
        self.goal_distance.send(s);
        self.goal_pose.send(s);
        self.decisions.send(s);
        self.safety.send(s);
    }
}
