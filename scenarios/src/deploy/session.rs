//! The recorded session: everything a deployment run saw, written as it happens so that a power
//! cut loses at most a second of it.
//!
//! ```text
//! SESSION/
//!   session.json         scenario, its hash, controller version, judge, imager, preflight
//!   scenario.toml        the scenario file as it was run
//!   results.json         the results so far (rewritten after every trial, atomically)
//!   trial-000/
//!     log.jsonl          one line per control tick (pose, joints, wrench, normal force),
//!                        decision, safety event and stop, in loop time
//!     clip/frames.csv    every frame the loop captured, in the replay format, timed from the
//!     clip/frames/*.png  trial's first frame (`[imager] kind = "replay", clip = ".../clip"`)
//!     stops.jsonl        each stop of the policy: goal, frame, verdict and who gave it
//!     trial.json         the trial's record, when it ended
//!   dataset/             every finished trial as a world-model trajectory (`deploy::dataset`;
//!                        `sonotwin dataset info SESSION/dataset`)
//! ```
//!
//! Writers are buffered and flushed at least once a second of wall time (and at the end of each
//! trial), so the data on disk is never more than a second behind the loop.

use std::cell::RefCell;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use controllers::episode::{EpisodeObserver, TickRecord};
use controllers::safety::SafetyEvent;
use controllers::{Decision, Frame};
use drivers::imaging::ClipWriter;
use serde::{Deserialize, Serialize};
use serde_json::json;

/// How far behind the loop the files may fall.
pub const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// Makes written files durable off the loop's thread: `fsync` costs milliseconds a file, which
/// the real-time loop must not wait for. Each second the recorder hands over what it wrote
/// since the last time (its flushed log, the clip's index, the new frames); the thread syncs
/// them, so a power cut loses at most about a second.
struct Syncer {
    tx: Option<std::sync::mpsc::Sender<Vec<PathBuf>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Syncer {
    fn spawn() -> Syncer {
        let (tx, rx) = std::sync::mpsc::channel::<Vec<PathBuf>>();
        let thread = std::thread::Builder::new()
            .name("session-sync".into())
            .spawn(move || {
                for batch in rx {
                    for path in batch {
                        let synced = File::open(&path).and_then(|f| f.sync_data());
                        if let Err(e) = synced {
                            tracing::warn!("session: cannot sync {}: {e}", path.display());
                        }
                    }
                }
            })
            .ok();
        Syncer {
            tx: Some(tx),
            thread,
        }
    }

    fn sync(&self, paths: Vec<PathBuf>) {
        if let Some(tx) = &self.tx {
            let _ = tx.send(paths);
        }
    }

    /// Waits until everything handed over is synced.
    fn finish(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Creates the session folder: a new path or an empty folder; anything else is refused, so an
/// earlier session is never written over.
pub fn create_session_dir(dir: &Path) -> Result<()> {
    if dir.exists() {
        let empty = std::fs::read_dir(dir)
            .with_context(|| format!("--session {}", dir.display()))?
            .next()
            .is_none();
        if !dir.is_dir() || !empty {
            bail!(
                "--session {}: exists and is not an empty folder; sessions are never written over (pick a new path)",
                dir.display()
            );
        }
    }
    std::fs::create_dir_all(dir)
        .with_context(|| format!("--session {}: cannot create", dir.display()))
}

/// Writes `value` as pretty JSON to `path` through a temporary file beside it (a power cut
/// leaves the old file or the new one, never half of one).
pub fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let tmp = path.with_extension("json.partial");
    let text = serde_json::to_vec_pretty(value)?;
    {
        let mut f = File::create(&tmp).with_context(|| format!("writing {}", tmp.display()))?;
        f.write_all(&text)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}

/// One stop of the policy as recorded: what the judge was shown and what it said.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecordedStop {
    pub trial: u32,
    /// The goal the policy stopped for (0-based).
    pub goal: usize,
    /// Loop time of the stop.
    pub time_s: f64,
    /// The frame at the stop, relative to the session folder (`None`: no frame was captured).
    pub frame: Option<String>,
    /// The verdict the loop acted on, and who gave it (`served`, `operator`, `record`: the
    /// policy's word, to be labelled with `sonotwin label`).
    pub reached: bool,
    pub judge: String,
}

/// The last frame the loop captured, shared between the recorder (which sees every frame) and
/// the judges that show it (the loop captures before it asks the judge).
pub type LastFrame = Rc<RefCell<Option<Frame>>>;

/// The writers of one trial.
pub struct TrialRecorder {
    dir: PathBuf,
    rel: String,
    log: BufWriter<File>,
    stops: BufWriter<File>,
    clip: Option<ClipWriter>,
    last_frame: LastFrame,
    last_flush: Instant,
    error: Option<String>,
    syncer: Syncer,
    /// Files written since the last hand-over to the syncer.
    unsynced: Vec<PathBuf>,
    /// The trial as a world-model trajectory (`deploy::dataset`).
    trajectory: super::dataset::TrajectoryCollector,
    /// `(goal, loop time)` of every stop the judge accepted.
    accepted: Vec<(usize, f64)>,
    /// Loop time of the trial's first frame: the clip's times count from it, so that it replays
    /// from the start of a trial (`[imager] kind = "replay"`).
    clip_t0_s: Option<f64>,
}

fn pose7(p: &nalgebra::Isometry3<f64>) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    [t.x, t.y, t.z, q.w, q.i, q.j, q.k]
}

/// A number JSON can hold (`null` for NaN and infinities).
fn num(v: f64) -> serde_json::Value {
    serde_json::Number::from_f64(v).map_or(serde_json::Value::Null, serde_json::Value::Number)
}

impl TrialRecorder {
    /// Creates `SESSION/trial-NNN/`. `base_from_phantom` is the scenario's nominal placement
    /// (for the trajectory's poses in the phantom frame).
    pub fn create(
        session: &Path,
        trial: u32,
        last_frame: LastFrame,
        base_from_phantom: nalgebra::Isometry3<f64>,
    ) -> Result<Self> {
        let rel = format!("trial-{trial:03}");
        let dir = session.join(&rel);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let open = |name: &str| -> Result<BufWriter<File>> {
            let p = dir.join(name);
            Ok(BufWriter::new(
                File::create(&p).with_context(|| format!("creating {}", p.display()))?,
            ))
        };
        let clip = ClipWriter::create(dir.join("clip")).map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(TrialRecorder {
            log: open("log.jsonl")?,
            stops: open("stops.jsonl")?,
            clip: Some(clip),
            dir,
            rel,
            last_frame,
            last_flush: Instant::now(),
            error: None,
            syncer: Syncer::spawn(),
            unsynced: Vec::new(),
            trajectory: super::dataset::TrajectoryCollector::new(base_from_phantom),
            accepted: Vec::new(),
            clip_t0_s: None,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Where stop frames go (`trial-NNN/stops/`), and that path relative to the session.
    pub fn stop_frame_path(&self, goal: usize, count: usize) -> (PathBuf, String) {
        let name = format!("stops/stop-{count:02}-goal-{}.png", goal + 1);
        (self.dir.join(&name), format!("{}/{name}", self.rel))
    }

    /// A stop frame saved by the judge, to be synced with the rest.
    pub fn saved(&mut self, path: PathBuf) {
        self.unsynced.push(path);
    }

    pub fn record_stop(&mut self, stop: &RecordedStop) {
        if stop.reached {
            self.accepted.push((stop.goal, stop.time_s));
        }
        let line = serde_json::to_string(stop).unwrap_or_default();
        let r = writeln!(self.stops, "{line}").and_then(|_| self.stops.flush());
        self.note(r);
        self.line(json!({"kind": "stop", "t": num(stop.time_s), "goal": stop.goal, "reached": stop.reached, "judge": stop.judge}));
    }

    fn line(&mut self, v: serde_json::Value) {
        let r = writeln!(self.log, "{v}");
        self.note(r);
        self.flush_if_due();
    }

    fn note(&mut self, r: std::io::Result<()>) {
        if let Err(e) = r {
            if self.error.is_none() {
                tracing::error!(dir = %self.dir.display(), "session recording failed: {e}");
                self.error = Some(e.to_string());
            }
        }
    }

    fn flush_if_due(&mut self) {
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.flush();
        }
    }

    /// Flushes every writer to the operating system and hands the files to the syncer.
    pub fn flush(&mut self) {
        self.last_flush = Instant::now();
        let r = self.log.flush().and_then(|_| self.stops.flush());
        self.note(r);
        if let Some(c) = self.clip.as_mut() {
            if let Err(e) = c.flush() {
                self.note(Err(std::io::Error::other(e.to_string())));
            }
        }
        let mut batch = std::mem::take(&mut self.unsynced);
        batch.extend(
            ["log.jsonl", "stops.jsonl", "clip/frames.csv"]
                .iter()
                .map(|f| self.dir.join(f)),
        );
        self.syncer.sync(batch);
    }

    /// A trial that could not run: what was recorded is flushed and kept, with the reason in
    /// `error.txt` instead of a `trial.json`.
    pub fn abandon(mut self, reason: &str) {
        self.flush();
        if let Some(c) = self.clip.take() {
            let _ = c.finish();
        }
        self.syncer.finish();
        if let Err(e) = std::fs::write(self.dir.join("error.txt"), format!("{reason}\n")) {
            tracing::error!("{}: cannot write error.txt: {e}", self.dir.display());
        }
    }

    /// Writes `trial.json` and closes the trial's files (the first write error, if any); the
    /// trial as a trajectory with `meta` (`None`: fewer than two frames).
    pub fn finish(
        mut self,
        record: &crate::results::TrialRecord,
        meta: worldmodel::data::TrajectoryMeta,
    ) -> Result<Option<worldmodel::data::Trajectory>> {
        self.flush();
        if let Some(c) = self.clip.take() {
            c.finish().map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        self.syncer.finish();
        write_json_atomic(&self.dir.join("trial.json"), record)?;
        if let Some(e) = self.error.take() {
            bail!("recording {}: {e}", self.dir.display());
        }
        Ok(self.trajectory.finish(meta, &self.accepted))
    }
}

impl EpisodeObserver for TrialRecorder {
    fn wants_frames(&self) -> bool {
        true
    }

    fn on_tick(&mut self, tick: &TickRecord<'_>) {
        self.trajectory.on_tick(tick);
        let state = tick
            .state
            .map(|s| json!({"q": s.joint_positions_rad, "tcp": pose7(&s.tcp_pose)}));
        let wrench = tick.ft.map(|f| f.wrench.to_array());
        self.line(json!({
            "kind": "tick",
            "t": num(tick.time_s),
            "arm": state,
            "wrench": wrench,
            "normal_n": num(tick.normal_force_n),
            "setpoint_n": tick.setpoint_n.map(num),
        }));
    }

    fn on_frame(&mut self, frame: &Frame, goal_index: usize) {
        *self.last_frame.borrow_mut() = Some(frame.clone());
        self.trajectory.on_frame(frame);
        let t0 = *self.clip_t0_s.get_or_insert(frame.time_s);
        let rebased = Frame {
            time_s: frame.time_s - t0,
            ..frame.clone()
        };
        if let Some(c) = self.clip.as_mut() {
            match c.push(&rebased) {
                Ok(path) => self.unsynced.push(path),
                // A frame out of order (a replayed clip restarting) is skipped, not fatal.
                Err(e) => tracing::warn!(
                    "session clip: frame at {:.3} s not recorded: {e}",
                    frame.time_s
                ),
            }
        }
        self.line(json!({"kind": "frame", "t": num(frame.time_s), "goal": goal_index}));
    }

    fn on_decision(&mut self, time_s: f64, step: u64, d: &Decision, goal_index: usize) {
        self.line(json!({
            "kind": "decision",
            "t": num(time_s),
            "step": step,
            "axis": format!("{:?}", d.axis),
            "bin": format!("{:?}", d.bin),
            "stop": d.stop,
            "goal": goal_index,
        }));
    }

    fn on_safety_event(&mut self, event: &SafetyEvent) {
        let v = serde_json::to_value(event).unwrap_or(serde_json::Value::Null);
        self.line(json!({"kind": "safety", "event": v}));
    }
}

/// Saves a frame as an 8-bit grey PNG.
pub fn save_frame_png(path: &Path, frame: &Frame) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(
        BufWriter::new(file),
        frame.width as u32,
        frame.height as u32,
    );
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header()?;
    w.write_image_data(&frame.pixels)?;
    w.finish()?;
    Ok(())
}
