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
//! Parallel trials share one [`WorldModelServer`]: a pool of worker threads, each owning a copy
//! of the model, that evaluate the requests of every trial one at a time. A request carries its
//! own seed and is always evaluated alone, at batch 1 on one intra-op thread, so a trial's frames
//! are the same bit for bit whichever worker served it and whatever other trials ran beside it.
//! (Batching requests into one forward was faster per frame on one thread, but the BLAS picks
//! kernels by matrix size: on some CPUs a trial's frames then changed with the number of trials
//! that happened to share its batch, which made campaign results depend on timing.)

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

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

/// How the server samples.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ServerConfig {
    pub sampler: Sampler,
}

/// Counters of a running server.
#[derive(Debug, Default)]
pub struct ServerStats {
    pub predictions: AtomicU64,
    pub encodes: AtomicU64,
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

/// The worker threads that own the world model copies and serve every trial's requests.
pub struct WorldModelServer {
    tx: Option<Sender<Request>>,
    workers: Vec<JoinHandle<()>>,
    /// One clone per live client: the workers are joined on drop only when none is left.
    clients: Arc<()>,
    shape: ModelShape,
    stats: Arc<ServerStats>,
}

impl WorldModelServer {
    /// One worker per model (load the same checkpoint once per worker: a libtorch tensor is
    /// not shared across threads). Refuses an empty list and models of different shapes.
    pub fn start(models: Vec<WorldModel>, config: ServerConfig) -> Result<Self, PortError> {
        let first = models
            .first()
            .ok_or_else(|| port_error("world model server: expected at least one model"))?;
        let shape = ModelShape {
            image_px: first.image_px(),
            context_frames: first.context_frames(),
        };
        for m in &models {
            let s = ModelShape {
                image_px: m.image_px(),
                context_frames: m.context_frames(),
            };
            if s != shape {
                return Err(port_error(format!(
                    "world model server: models of different shapes ({shape:?} and {s:?})"
                )));
            }
        }
        let (tx, rx) = mpsc::channel();
        let rx = Arc::new(Mutex::new(rx));
        let stats = Arc::new(ServerStats::default());
        let mut workers = Vec::with_capacity(models.len());
        for (i, model) in models.into_iter().enumerate() {
            let (rx, stats) = (rx.clone(), stats.clone());
            let worker = std::thread::Builder::new()
                .name(format!("world-model-{i}"))
                .spawn(move || work(model, config, &rx, &stats))
                .map_err(|e| port_error(format!("world model worker thread: {e}")))?;
            workers.push(worker);
        }
        Ok(WorldModelServer {
            tx: Some(tx),
            workers,
            clients: Arc::new(()),
            shape,
            stats,
        })
    }

    pub fn client(&self) -> WorldModelClient {
        WorldModelClient {
            tx: self.tx.clone(),
            shape: self.shape,
            _alive: self.clients.clone(),
        }
    }

    pub fn shape(&self) -> ModelShape {
        self.shape
    }

    /// Worker threads serving requests.
    pub fn workers(&self) -> usize {
        self.workers.len()
    }

    pub fn stats(&self) -> &ServerStats {
        &self.stats
    }
}

impl Drop for WorldModelServer {
    fn drop(&mut self) {
        // The workers end once every client is gone too; clients outliving the server keep
        // them alive until they drop, so join only when none is left (else they detach).
        self.tx = None;
        if Arc::strong_count(&self.clients) == 1 {
            for w in self.workers.drain(..) {
                let _ = w.join();
            }
        }
    }
}

/// A worker: takes the next request of any trial and evaluates it alone.
fn work(
    model: WorldModel,
    config: ServerConfig,
    rx: &Mutex<Receiver<Request>>,
    stats: &ServerStats,
) {
    // One intra-op thread (OpenMP's thread count is per thread): a frame's arithmetic must not
    // depend on the machine's core count, and the workers are the parallelism.
    tch::set_num_threads(1);
    let _guard = tch::no_grad_guard();
    loop {
        let request = match rx.lock() {
            Ok(rx) => rx.recv(),
            Err(_) => return, // another worker panicked holding the queue
        };
        match request {
            Ok(r) => serve(&model, config.sampler, r, stats),
            Err(_) => return,
        }
    }
}

fn serve(model: &WorldModel, sampler: Sampler, request: Request, stats: &ServerStats) {
    match request {
        Request::Encode { pixels, reply } => {
            stats.encodes.fetch_add(1, Ordering::Relaxed);
            let r = model
                .encode_frames(&pixels, 1)
                .map(|z| z.get(0).to_device(Device::Cpu))
                .map_err(|e| e.to_string());
            let _ = reply.send(r);
        }
        Request::Predict {
            context,
            action,
            dt_s,
            seed,
            reply,
        } => {
            stats.predictions.fetch_add(1, Ordering::Relaxed);
            let r = model
                .predict_latent_seeded(&context.unsqueeze(0), &[action], &[dt_s], sampler, &[seed])
                .map(|z| {
                    let pixels = model.decode_frames(&z).swap_remove(0);
                    (z.get(0).to_device(Device::Cpu), pixels)
                })
                .map_err(|e| e.to_string());
            let _ = reply.send(r);
        }
    }
}

/// A trial's handle on the shared server.
#[derive(Clone)]
pub struct WorldModelClient {
    tx: Option<Sender<Request>>,
    shape: ModelShape,
    _alive: Arc<()>,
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
        let server = WorldModelServer::start(vec![tiny_model()], ServerConfig::default()).unwrap();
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
                .wait_timeout_while(arrived, std::time::Duration::from_secs(60), |a| *a < self.n)
                .unwrap();
            assert!(
                !t.timed_out(),
                "hang guard: a trial never reached the rendezvous"
            );
        }
    }

    #[test]
    fn a_trial_gets_the_same_frames_alone_or_beside_others_on_any_worker() {
        // One set of weights for every run (tch's global seed is shared with parallel tests).
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("wm");
        tiny_model().save(&path).unwrap();
        const CAPTURES: usize = 8;
        // One trial per seed, all at once, on `workers` workers; each trial's frames in order.
        let run = |seeds: &[u64], workers: usize| -> Vec<Vec<Vec<u8>>> {
            let trials = seeds.len();
            let models = (0..workers)
                .map(|_| WorldModel::load(&path, Device::Cpu).unwrap())
                .collect();
            let server = WorldModelServer::start(models, ServerConfig::default()).unwrap();
            assert_eq!(server.workers(), workers);
            let c = server.shape().context_frames;
            assert!(c < CAPTURES, "the trials get past the bootstrap");
            // Every trial has its context encoded before any asks for a prediction, so the
            // trials' predictions interleave on the workers.
            let bootstrapped = Rendezvous::new(trials);
            let clients: Vec<_> = (0..trials).map(|_| server.client()).collect();
            let out = std::thread::scope(|s| {
                let handles: Vec<_> = clients
                    .into_iter()
                    .zip(seeds)
                    .map(|(client, &seed)| {
                        let bootstrapped = &bootstrapped;
                        s.spawn(move || {
                            let clock = Rc::new(Cell::new(0.0));
                            let mut im = WorldModelImager::new(
                                client,
                                Box::new(Sliding(clock.clone())),
                                Box::new(Gradient(clock.clone())),
                                ImagerConfig {
                                    frame_interval_s: 0.1,
                                    seed,
                                },
                            )
                            .unwrap();
                            let mut frames = Vec::new();
                            for i in 0..CAPTURES {
                                if i == c {
                                    bootstrapped.wait();
                                }
                                clock.set(i as f64 * 0.1);
                                frames.push(im.capture().unwrap().pixels);
                            }
                            assert_eq!(im.generated_frames(), (CAPTURES - c) as u64);
                            frames
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().unwrap())
                    .collect::<Vec<_>>()
            });
            let predictions = server.stats().predictions.load(Ordering::Relaxed);
            assert_eq!(predictions, (trials * (CAPTURES - c)) as u64);
            out
        };
        let seeds = [7, 8, 9];
        let together = run(&seeds, 2);
        for (k, frames) in together.iter().enumerate() {
            let alone = &run(&seeds[k..=k], 1)[0];
            assert_eq!(frames.len(), alone.len());
            for (i, (a, b)) in alone.iter().zip(frames).enumerate() {
                let diff = a
                    .iter()
                    .zip(b)
                    .map(|(x, y)| (i32::from(*x) - i32::from(*y)).abs())
                    .max()
                    .unwrap();
                assert_eq!(diff, 0, "trial {k} frame {i}: max pixel difference {diff}");
            }
        }
        assert_ne!(together[0], together[1], "trials with other seeds differ");
    }

    #[test]
    fn a_server_refuses_no_models() {
        let err = WorldModelServer::start(Vec::new(), ServerConfig::default())
            .err()
            .expect("no models");
        assert!(err.to_string().contains("at least one model"), "{err}");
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
