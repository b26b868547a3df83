//! Faults of the RealMan link, injected by the protocol server (`drivers`' `FaultConfig`):
//! disconnect, silence (a hung controller), dropped and late replies, latency with jitter, a
//! controller error code, frozen force data. A trial with `[faults.link]` runs through the
//! driver: the twin (with the phantom, the renderer and the judge beside it) is served over the
//! protocol on loopback, the loop talks to it with `RealmanClient` on the wall clock. Such
//! trials take their simulated time in wall time and are not bit-reproducible (the wall clock
//! decides when replies arrive); everything else about them is seeded.

use crate::{bad_config, Result};
use drivers::realman::server::FaultConfig;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{FaultKind, FaultParams, PlannedFault, Range};

/// Which link fault a trial gets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkFault {
    Disconnect,
    Silence,
    DroppedReplies,
    LateReplies,
    Latency,
    ControllerError,
    FrozenForce,
}

impl LinkFault {
    pub fn kind(self) -> FaultKind {
        match self {
            LinkFault::Disconnect => FaultKind::LinkDisconnect,
            LinkFault::Silence => FaultKind::LinkSilence,
            LinkFault::DroppedReplies => FaultKind::LinkDroppedReplies,
            LinkFault::LateReplies => FaultKind::LinkLateReplies,
            LinkFault::Latency => FaultKind::LinkLatency,
            LinkFault::ControllerError => FaultKind::LinkControllerError,
            LinkFault::FrozenForce => FaultKind::LinkFrozenForce,
        }
    }
}

/// `[faults.link]`: one of `kinds` per trial (drawn uniformly), with these parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkFaultConfig {
    pub kinds: Vec<LinkFault>,
    /// Seconds after the client connected (disconnect, silence, error, frozen force).
    pub onset_s: Range,
    pub drop_probability: f64,
    pub late_probability: f64,
    pub late_extra_ms: f64,
    pub latency_ms: Range,
    pub jitter_ms: Range,
    /// The controller error to report (0x1007: joint overspeed; the vendor's table).
    pub error_code: u16,
    /// The client's settings that decide detection (see `drivers::realman::RealmanConfig`).
    pub reply_timeout_s: f64,
    pub stream_period_s: f64,
    pub frozen_force_samples: u32,
}

impl Default for LinkFaultConfig {
    fn default() -> Self {
        LinkFaultConfig {
            kinds: vec![
                LinkFault::Disconnect,
                LinkFault::Silence,
                LinkFault::DroppedReplies,
                LinkFault::LateReplies,
                LinkFault::Latency,
                LinkFault::ControllerError,
                LinkFault::FrozenForce,
            ],
            onset_s: [2.0, 4.0],
            drop_probability: 0.05,
            late_probability: 0.05,
            late_extra_ms: 120.0,
            latency_ms: [5.0, 80.0],
            jitter_ms: [0.0, 10.0],
            error_code: 0x1007,
            reply_timeout_s: 0.05,
            stream_period_s: 0.01,
            frozen_force_samples: 50,
        }
    }
}

impl LinkFaultConfig {
    pub fn validate(&self) -> Result<()> {
        if self.kinds.is_empty() {
            bad_config!("faults.link.kinds: expected at least one link fault");
        }
        super::check_range("link.onset_s", self.onset_s, 0.0, 1e6)?;
        super::check_range("link.latency_ms", self.latency_ms, 0.0, 5000.0)?;
        super::check_range("link.jitter_ms", self.jitter_ms, 0.0, 5000.0)?;
        super::check_p("link.drop_probability", self.drop_probability)?;
        super::check_p("link.late_probability", self.late_probability)?;
        if !(self.late_extra_ms.is_finite() && self.late_extra_ms >= 0.0) {
            bad_config!(
                "faults.link.late_extra_ms = {}: expected >= 0",
                self.late_extra_ms
            );
        }
        if !(self.reply_timeout_s > 0.0 && self.reply_timeout_s <= 5.0) {
            bad_config!(
                "faults.link.reply_timeout_s = {}: expected 0 < t <= 5",
                self.reply_timeout_s
            );
        }
        if !(0.002..=0.1).contains(&self.stream_period_s) {
            bad_config!(
                "faults.link.stream_period_s = {}: expected 0.002..=0.1 s",
                self.stream_period_s
            );
        }
        Ok(())
    }

    /// One trial's link fault. Its onset is in seconds after the client connects (the server's
    /// fault clock); the trial shifts it onto its own time axis once connected.
    /// `cycle`: take the kinds in turn by trial index (else drawn uniformly).
    pub(super) fn plan(&self, rng: &mut ChaCha8Rng, cycle: Option<u32>) -> PlannedFault {
        let pick = rng.gen_range(0..self.kinds.len());
        let which = self.kinds[cycle.map_or(pick, |i| i as usize % self.kinds.len())];
        let onset = super::draw(rng, self.onset_s);
        let mut c = FaultConfig {
            seed: rng.gen(),
            error_code: self.error_code,
            ..FaultConfig::default()
        };
        let start = match which {
            LinkFault::Disconnect => {
                c.disconnect_after_s = Some(onset);
                onset
            }
            LinkFault::Silence => {
                c.silence_after_s = Some(onset);
                onset
            }
            LinkFault::ControllerError => {
                c.error_after_s = Some(onset);
                onset
            }
            LinkFault::FrozenForce => {
                c.freeze_force_after_s = Some(onset);
                onset
            }
            LinkFault::DroppedReplies => {
                c.drop_probability = self.drop_probability;
                0.0
            }
            LinkFault::LateReplies => {
                c.late_probability = self.late_probability;
                c.late_extra_ms = self.late_extra_ms;
                0.0
            }
            LinkFault::Latency => {
                c.latency_ms = super::draw(rng, self.latency_ms);
                c.jitter_ms = super::draw(rng, self.jitter_ms);
                0.0
            }
        };
        PlannedFault {
            kind: which.kind(),
            onset_s: start,
            end_s: None,
            params: FaultParams::Link { config: c },
        }
    }
}
