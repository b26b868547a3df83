//! Hardware side of Sonotwin: everything that talks to real devices, plus the pieces that let the
//! twin pretend to be one.
//!
//! - [`realman`]: the RealMan RM65 JSON/TCP protocol — typed messages and a bounded line codec,
//!   a client that implements the `controllers` ports ([`realman::RealmanClient`]), and a server
//!   that speaks the controller's side of the protocol over any port set
//!   ([`realman::server`]), with fault injection for safety tests.
//! - [`station`]: the side channel beside the served twin for what the controller protocol does
//!   not carry — B-mode frames at the twin's true probe pose and its goal verdicts and ground
//!   truth — with a server over any [`station::StationService`] and the loop's `Imager` and
//!   `GoalJudge` over its client.
//! - [`clock`]: the wall clock for hardware runs.
//! - [`rig`]: a small kinematic RM65 implementing the ports, for protocol tests and benchmarks.
//! - [`imaging`]: `Imager`s for deployment — replay of a recorded clip and a V4L2 capture device
//!   (feature `v4l2`), sharing one frame pipeline with frozen/missing stream detection.
//!
//! It implements `controllers`' ports for hardware and imports `controllers` only: never the twin,
//! the phantom, the world model or the campaign engine (the twin reaches the protocol server
//! through `scenarios::station`).

pub mod clock;
pub mod imaging;
pub mod realman;
pub mod rig;
pub mod station;

pub use clock::WallClock;
