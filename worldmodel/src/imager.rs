//! The learned world model as the loop's image renderer: [`WorldModelImager`] implements the
//! controllers' `Imager` port.
//!
//! The physics twin (or the real arm) says where the probe is; the world model says what the
//! scanner would show there. The context is bootstrapped from another imager (the B-mode
//! renderer, or a recorded clip) for the model's first `c` frames; after that each frame is
//! sampled from the context latents, the relative probe motion actually made since the previous
//! frame (force-control motion on z/rz included: it is the measured pose, not the commanded
//! action) and the time offset, autoregressively with a sliding context.
//!
//! Frames are made at the model's training frame spacing (`frame_interval_s`): a capture less
//! than three quarters of it after the last frame returns that frame unchanged (same capture
//! time), as a scanner at that frame rate would.
//!
//! Parallel trials share one [`WorldModelServer`]: a thread that owns the model and gathers
//! the requests that arrive together into one batched forward. Each request carries its own
//! seed and the sampler draws each element's noise from that seed alone
//! ([`WorldModel::predict_latent_seeded`]), so a trial's frames do not depend on which other
//! trials shared its batches.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use controllers::primitives::RelativeMotion;
use controllers::{Frame, Imager, PortError};
use nalgebra::Isometry3;
use tch::{Device, Tensor};

use crate::diffusion::Sampler;
use crate::world_model::WorldModel;

/// Where the probe is: the twin's true probe pose, or the real arm's measured TCP pose.
pub trait ProbePoseSource {
    /// (time s since trial start, probe pose in any fixed frame).
    fn probe_pose(&mut self) -> Result<(f64, Isometry3<f64>), PortError>;
}

/// How the server batches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServerConfig {
    /// Most requests in one forward.
    pub max_batch: usize,
    /// After the first request of a batch, how long to wait for others.
    pub gather_wait: Duration,
    pub sampler: Sampler,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            max_batch: 32,
            gather_wait: Duration::from_millis(2),
            sampler: Sampler::default(),
        }
    }
}

/// Counters of a running server.
#[derive(Debug, Default)]
pub struct ServerStats {
    pub batches: AtomicU64,
    pub predictions: AtomicU64,
    pub encodes: AtomicU64,
}

impl ServerStats {
    /// Mean predictions per forward so far.
    pub fn mean_batch(&self) -> f64 {
        let b = self.batches.load(Ordering::Relaxed);
        if b == 0 {
            0.0
        } else {
            self.predictions.load(Ordering::Relaxed) as f64 / b as f64
        }
    }
}

type Reply<T> = Sender<Result<T, String>>;

enum Request {
    Encode {
        pixels: Vec<u8>,
        reply: Reply<Tensor>,
    },
    Predict {
        /// `[c, 4, h, w]` on the CPU.
        context: Tensor,
        action: [f64; 6],
        dt_s: f64,
        seed: u64,
        reply: Reply<(Tensor, Vec<u8>)>,
    },
}

/// What a client needs to know about the model without touching it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelShape {
    pub image_px: usize,
    pub context_frames: usize,
}

/// The thread that owns the world model and batches requests from every trial.
pub struct WorldModelServer {
    tx: Option<Sender<Request>>,
    thread: Option<JoinHandle<()>>,
    shape: ModelShape,
    stats: Arc<ServerStats>,
}

impl WorldModelServer {
    pub fn start(model: WorldModel, config: ServerConfig) -> Result<Self, PortError> {
        let shape = ModelShape {
            image_px: model.image_px(),
            context_frames: model.context_frames(),
        };
        let (tx, rx) = mpsc::channel();
        let stats = Arc::new(ServerStats::default());
        let s = stats.clone();
        let thread = std::thread::Builder::new()
            .name("world-model".into())
            .spawn(move || serve(model, config, rx, &s))
            .map_err(|e| PortError::Other {
                port: "imager",
                detail: format!("world model server thread: {e}"),
            })?;
        Ok(WorldModelServer {
            tx: Some(tx),
            thread: Some(thread),
            shape,
            stats,
        })
    }

    pub fn client(&self) -> WorldModelClient {
        WorldModelClient {
            tx: self.tx.clone(),
            shape: self.shape,
        }
    }

    pub fn shape(&self) -> ModelShape {
        self.shape
    }

    pub fn stats(&self) -> &ServerStats {
        &self.stats
    }
}

impl Drop for WorldModelServer {
    fn drop(&mut self) {
        // The thread ends once every client is gone too; clients outliving the server keep it
        // alive until they drop.
        self.tx = None;
        if let Some(t) = self.thread.take() {
            if std::sync::Arc::strong_count(&self.stats) == 2 {
                let _ = t.join();
            }
        }
    }
}

fn serve(model: WorldModel, config: ServerConfig, rx: Receiver<Request>, stats: &ServerStats) {
    let _guard = tch::no_grad_guard();
    let mut pending: Option<Request> = None;
    loop {
        let first = match pending.take() {
            Some(r) => r,
            None => match rx.recv() {
                Ok(r) => r,
                Err(_) => return,
            },
        };
        match first {
            Request::Encode { pixels, reply } => {
                stats.encodes.fetch_add(1, Ordering::Relaxed);
                let r = model
                    .encode_frames(&pixels, 1)
                    .map(|z| z.get(0).to_device(Device::Cpu))
                    .map_err(|e| e.to_string());
                let _ = reply.send(r);
            }
            predict @ Request::Predict { .. } => {
                let mut batch = vec![predict];
                while batch.len() < config.max_batch.max(1) {
                    match rx.recv_timeout(config.gather_wait) {
                        Ok(r @ Request::Predict { .. }) => batch.push(r),
                        Ok(other) => {
                            pending = Some(other);
                            break;
                        }
                        Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => {
                            break
                        }
                    }
                }
                run_batch(&model, config.sampler, batch, stats);
            }
        }
    }
}

fn run_batch(model: &WorldModel, sampler: Sampler, batch: Vec<Request>, stats: &ServerStats) {
    let mut contexts = Vec::with_capacity(batch.len());
    let mut actions = Vec::with_capacity(batch.len());
    let mut dts = Vec::with_capacity(batch.len());
    let mut seeds = Vec::with_capacity(batch.len());
    let mut replies = Vec::with_capacity(batch.len());
    for r in batch {
        if let Request::Predict {
            context,
            action,
            dt_s,
            seed,
            reply,
        } = r
        {
            contexts.push(context);
            actions.push(action);
            dts.push(dt_s);
            seeds.push(seed);
            replies.push(reply);
        }
    }
    stats.batches.fetch_add(1, Ordering::Relaxed);
    stats
        .predictions
        .fetch_add(replies.len() as u64, Ordering::Relaxed);
    let ctx = Tensor::stack(&contexts, 0);
    let out = model
        .predict_latent_seeded(&ctx, &actions, &dts, sampler, &seeds)
        .map(|z| {
            let frames = model.decode_frames(&z);
            (z.to_device(Device::Cpu), frames)
        });
    match out {
        Ok((z, frames)) => {
            for (i, (reply, pixels)) in replies.into_iter().zip(frames).enumerate() {
                let _ = reply.send(Ok((z.get(i as i64), pixels)));
            }
        }
        Err(e) => {
            let msg = e.to_string();
            for reply in replies {
                let _ = reply.send(Err(msg.clone()));
            }
        }
    }
}

/// A trial's handle on the shared server.
#[derive(Clone)]
pub struct WorldModelClient {
    tx: Option<Sender<Request>>,
    shape: ModelShape,
}

fn port_error(detail: impl Into<String>) -> PortError {
    PortError::Other {
        port: "imager",
        detail: detail.into(),
    }
}

impl WorldModelClient {
    pub fn shape(&self) -> ModelShape {
        self.shape
    }

    fn call<T>(&self, make: impl FnOnce(Reply<T>) -> Request) -> Result<T, PortError> {
        let tx = self
            .tx
            .as_ref()
            .ok_or_else(|| port_error("world model server stopped"))?;
        let (reply, rx) = mpsc::channel();
        tx.send(make(reply))
            .map_err(|_| port_error("world model server stopped"))?;
        rx.recv()
            .map_err(|_| port_error("world model server dropped a request"))?
            .map_err(|e| port_error(format!("world model: {e}")))
    }

    /// Scaled latent `[4, h, w]` of one `px x px` frame.
    pub fn encode(&self, pixels: Vec<u8>) -> Result<Tensor, PortError> {
        self.call(|reply| Request::Encode { pixels, reply })
    }

    /// The next latent and its decoded frame from `context` `[c, 4, h, w]`.
    pub fn predict(
        &self,
        context: Tensor,
        action: [f64; 6],
        dt_s: f64,
        seed: u64,
    ) -> Result<(Tensor, Vec<u8>), PortError> {
        self.call(|reply| Request::Predict {
            context,
            action,
            dt_s,
            seed,
            reply,
        })
    }
}

/// Appends `frame` averaged over `f x f` boxes down to `px x px` (`f` = frame size / `px`, an
/// integer: averaging whole boxes keeps the speckle statistics honest). The dataset generator
/// and the imagers share it, so the model sees frames made the way its training frames were.
pub fn box_downsample_into(frame: &Frame, px: usize, out: &mut Vec<u8>) -> Result<(), String> {
    if px == 0 || frame.width % px != 0 || frame.height % px != 0 {
        return Err(format!(
            "image_px = {px}: expected a divisor of the renderer's {}x{} frame",
            frame.width, frame.height
        ));
    }
    let fx = frame.width / px;
    let fy = frame.height / px;
    let area = (fx * fy) as u32;
    for r in 0..px {
        for c in 0..px {
            let mut sum = 0u32;
            for y in r * fy..(r + 1) * fy {
                let row = &frame.pixels[y * frame.width + c * fx..y * frame.width + (c + 1) * fx];
                sum += row.iter().map(|v| u32::from(*v)).sum::<u32>();
            }
            out.push(((sum + area / 2) / area) as u8);
        }
    }
    Ok(())
}

/// A frame at `px x px`: box-averaged when its size divides, else nearest-sampled.
pub fn resize_frame(frame: &Frame, px: usize) -> Vec<u8> {
    if frame.width == px && frame.height == px {
        return frame.pixels.clone();
    }
    let mut out = Vec::with_capacity(px * px);
    if box_downsample_into(frame, px, &mut out).is_ok() {
        return out;
    }
    out.clear();
    for r in 0..px {
        for c in 0..px {
            let sr = (r * frame.height / px).min(frame.height - 1);
            let sc = (c * frame.width / px).min(frame.width - 1);
            out.push(frame.pixels[sr * frame.width + sc]);
        }
    }
    out
}

/// Settings of one trial's imager.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImagerConfig {
    /// The model's training frame spacing: a new frame at most this often.
    pub frame_interval_s: f64,
    /// Seed of this trial's sampling noise (frame `i` uses a stream derived from it and `i`).
    pub seed: u64,
}

/// The world model behind the `Imager` port (see the module docs).
pub struct WorldModelImager {
    client: WorldModelClient,
    pose: Box<dyn ProbePoseSource>,
    bootstrap: Box<dyn Imager>,
    config: ImagerConfig,
    context: VecDeque<Tensor>,
    last: Option<(f64, Isometry3<f64>, Frame)>,
    generated: u64,
}

impl WorldModelImager {
    pub fn new(
        client: WorldModelClient,
        pose: Box<dyn ProbePoseSource>,
        bootstrap: Box<dyn Imager>,
        config: ImagerConfig,
    ) -> Result<Self, PortError> {
        if !(config.frame_interval_s.is_finite() && config.frame_interval_s > 0.0) {
            return Err(port_error(format!(
                "world model imager frame_interval_s = {}: expected > 0",
                config.frame_interval_s
            )));
        }
        Ok(WorldModelImager {
            client,
            pose,
            bootstrap,
            config,
            context: VecDeque::new(),
            last: None,
            generated: 0,
        })
    }

    /// Frames sampled by the world model so far (bootstrap frames not counted).
    pub fn generated_frames(&self) -> u64 {
        self.generated
    }

    fn frame_seed(&self) -> u64 {
        controllers::seed::finalise64(
            self.config.seed ^ self.generated.wrapping_mul(controllers::seed::GOLDEN),
        )
    }
}

impl Imager for WorldModelImager {
    fn capture(&mut self) -> Result<Frame, PortError> {
        let (t, pose) = self.pose.probe_pose()?;
        let shape = self.client.shape();
        if let Some((t_last, _, frame)) = &self.last {
            // Three quarters of the interval: a 30 Hz loop on a 1 kHz clock ticks at 33 and
            // 34 ms, and a strict test would skip every 33 ms tick.
            if t - t_last < 0.75 * self.config.frame_interval_s {
                return Ok(frame.clone());
            }
        }
        let frame = if self.context.len() < shape.context_frames {
            let f = self.bootstrap.capture()?;
            let pixels = resize_frame(&f, shape.image_px);
            let z = self.client.encode(pixels.clone())?;
            self.context.push_back(z);
            Frame {
                time_s: t,
                width: shape.image_px,
                height: shape.image_px,
                pixels,
            }
        } else {
            let (t_last, pose_last, _) = self
                .last
                .as_ref()
                .ok_or_else(|| port_error("world model imager: context without a last pose"))?;
            let action = RelativeMotion::between(pose_last, &pose).0;
            let dt_s = t - t_last;
            let views: Vec<&Tensor> = self.context.iter().collect();
            let ctx = Tensor::stack(&views, 0);
            let (z, pixels) = self.client.predict(ctx, action, dt_s, self.frame_seed())?;
            self.generated += 1;
            self.context.push_back(z);
            while self.context.len() > shape.context_frames {
                self.context.pop_front();
            }
            Frame {
                time_s: t,
                width: shape.image_px,
                height: shape.image_px,
                pixels,
            }
        };
        self.last = Some((t, pose, frame.clone()));
        Ok(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::WorldModelConfig;
    use nalgebra::{Translation3, UnitQuaternion};
    use std::cell::Cell;
    use std::rc::Rc;

    /// A probe sliding along +x at 10 mm/s, clocked by the test.
    struct Sliding(Rc<Cell<f64>>);
    impl ProbePoseSource for Sliding {
        fn probe_pose(&mut self) -> Result<(f64, Isometry3<f64>), PortError> {
            let t = self.0.get();
            Ok((
                t,
                Isometry3::from_parts(
                    Translation3::new(0.01 * t, 0.0, 0.0),
                    UnitQuaternion::identity(),
                ),
            ))
        }
    }

    /// A gradient image that shifts with time (stands in for the B-mode renderer).
    struct Gradient(Rc<Cell<f64>>);
    impl Imager for Gradient {
        fn capture(&mut self) -> Result<Frame, PortError> {
            let t = self.0.get();
            let px = 64;
            let pixels = (0..px * px)
                .map(|i| (((i % px) as f64 * 3.0 + t * 50.0) as u32 % 256) as u8)
                .collect();
            Ok(Frame {
                time_s: t,
                width: px,
                height: px,
                pixels,
            })
        }
    }

    fn tiny_model() -> WorldModel {
        let mut cfg = WorldModelConfig::tiny([0.001, 0.001, 0.001, 0.01, 0.01, 0.01]);
        cfg.image_px = 32;
        cfg.cdit.latent_px = 4;
        cfg.cdit.hidden = 32;
        cfg.cdit.depth = 1;
        tch::manual_seed(3);
        WorldModel::random(cfg, Device::Cpu).expect("tiny model")
    }

    fn imager(server: &WorldModelServer, clock: &Rc<Cell<f64>>, seed: u64) -> WorldModelImager {
        WorldModelImager::new(
            server.client(),
            Box::new(Sliding(clock.clone())),
            Box::new(Gradient(clock.clone())),
            ImagerConfig {
                frame_interval_s: 0.1,
                seed,
            },
        )
        .expect("imager")
    }

    #[test]
    fn bootstraps_then_generates_at_the_frame_interval() {
        let server = WorldModelServer::start(tiny_model(), ServerConfig::default()).unwrap();
        let clock = Rc::new(Cell::new(0.0));
        let mut im = imager(&server, &clock, 1);
        let c = server.shape().context_frames;
        let mut distinct = 0;
        let mut last_time = -1.0;
        for i in 0..(3 * (c + 3)) {
            clock.set(i as f64 / 30.0);
            let f = im.capture().unwrap();
            assert_eq!((f.width, f.height), (32, 32));
            if f.time_s != last_time {
                distinct += 1;
                last_time = f.time_s;
            }
        }
        // One new frame per 0.1 s: c bootstrapped, the rest sampled.
        assert_eq!(distinct, c + 3);
        assert_eq!(im.generated_frames(), 3);
        assert_eq!(server.stats().encodes.load(Ordering::Relaxed), c as u64);
    }

    /// A barrier for `n` threads that fails after a minute instead of hanging when one of them
    /// never arrives (it panicked).
    struct Rendezvous {
        arrived: std::sync::Mutex<usize>,
        all: std::sync::Condvar,
        n: usize,
    }

    impl Rendezvous {
        fn new(n: usize) -> Self {
            Rendezvous {
                arrived: std::sync::Mutex::new(0),
                all: std::sync::Condvar::new(),
                n,
            }
        }

        fn wait(&self) {
            let mut arrived = self.arrived.lock().unwrap();
            *arrived += 1;
            self.all.notify_all();
            let (_arrived, t) = self
                .all
                .wait_timeout_while(arrived, Duration::from_secs(60), |a| *a < self.n)
                .unwrap();
            assert!(
                !t.timed_out(),
                "hang guard: a trial never reached the rendezvous"
            );
        }
    }

    #[test]
    fn a_trial_gets_the_same_frames_alone_or_batched_with_others() {
        // One set of weights for both runs (tch's global seed is shared with parallel tests).
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("wm");
        tiny_model().save(&path).unwrap();
        const CAPTURES: usize = 8;
        let run = |parallel: usize| -> Vec<u8> {
            // Batches of exactly `parallel`: the server gathers until the batch is full (the
            // gather wait is only a hang guard), and every trial has its context encoded before
            // any asks for a prediction (the barrier), so nothing on a loaded machine can split
            // a batch or let an encode break one up.
            let server = WorldModelServer::start(
                WorldModel::load(&path, Device::Cpu).unwrap(),
                ServerConfig {
                    max_batch: parallel,
                    gather_wait: Duration::from_secs(60),
                    ..ServerConfig::default()
                },
            )
            .unwrap();
            let c = server.shape().context_frames;
            assert!(c < CAPTURES, "the trials get past the bootstrap");
            let bootstrapped = Rendezvous::new(parallel);
            let clients: Vec<_> = (0..parallel).map(|_| server.client()).collect();
            let out = std::thread::scope(|s| {
                let handles: Vec<_> = clients
                    .into_iter()
                    .enumerate()
                    .map(|(k, client)| {
                        let bootstrapped = &bootstrapped;
                        s.spawn(move || {
                            let clock = Rc::new(Cell::new(0.0));
                            let mut im = WorldModelImager::new(
                                client,
                                Box::new(Sliding(clock.clone())),
                                Box::new(Gradient(clock.clone())),
                                ImagerConfig {
                                    frame_interval_s: 0.1,
                                    seed: 7 + k as u64,
                                },
                            )
                            .unwrap();
                            let mut last = Vec::new();
                            for i in 0..CAPTURES {
                                if i == c {
                                    bootstrapped.wait();
                                }
                                clock.set(i as f64 * 0.1);
                                last = im.capture().unwrap().pixels;
                            }
                            assert_eq!(im.generated_frames(), (CAPTURES - c) as u64);
                            last
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().unwrap())
                    .collect::<Vec<_>>()
            });
            // Every prediction step of the trials was one forward of all of them.
            let stats = server.stats();
            let predictions = stats.predictions.load(Ordering::Relaxed);
            assert_eq!(predictions, (parallel * (CAPTURES - c)) as u64);
            assert_eq!(stats.batches.load(Ordering::Relaxed), (CAPTURES - c) as u64);
            assert_eq!(stats.mean_batch(), parallel as f64, "requests were batched");
            out[0].clone()
        };
        let alone = run(1);
        let batched = run(3);
        let diff = alone
            .iter()
            .zip(&batched)
            .map(|(a, b)| (i32::from(*a) - i32::from(*b)).abs())
            .max()
            .unwrap();
        assert_eq!(diff, 0, "max pixel difference {diff}");
    }

    #[test]
    fn resize_box_averages() {
        let f = Frame {
            time_s: 0.0,
            width: 4,
            height: 4,
            pixels: (0..16).map(|i| (i * 10) as u8).collect(),
        };
        let r = resize_frame(&f, 2);
        assert_eq!(r, vec![25, 45, 105, 125]);
    }
}
