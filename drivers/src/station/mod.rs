//! The station: a side channel beside the served arm for what the controller protocol does not
//! carry — the scanner's B-mode frames and the goal-plane judge.
//!
//! On the real setup the ultrasound scanner and the person who judges whether a goal plane was
//! reached are not part of the arm's controller. When `sonotwin serve-rm65` serves the twin, the
//! twin must play both, at its true probe pose, for a deployment run in another process: the
//! station is a second TCP port that does so. The in-process equivalent is
//! [`RemoteImager`](crate::realman::server::RemoteImager) /
//! [`RemoteJudge`](crate::realman::server::RemoteJudge); this is the same over a socket.
//!
//! - [`protocol`]: the wire format (a small spec in its module doc).
//! - [`server`]: [`StationServer`] serves any [`StationService`] (the application implements it
//!   over the twin).
//! - [`client`]: [`StationClient`], and the loop's ports over it: [`ServedImager`] and
//!   [`ServedJudge`].

pub mod client;
pub mod protocol;
pub mod server;

pub use client::{
    ServedImager, ServedJudge, SharedStationClient, StationClient, StationClientConfig,
    StationError, IMAGER_PORT, JUDGE_PORT,
};
pub use server::{bind, StationConfig, StationServer, StationService};

#[cfg(test)]
pub(crate) mod testing {
    //! A station over a fixed test double, on loopback.

    use std::net::SocketAddr;

    use nalgebra::{Isometry3, Vector3};

    use super::*;
    use controllers::{Frame, GoalVerdict, GroundTruth, PortError};

    pub const WIDTH: usize = 64;
    pub const HEIGHT: usize = 48;
    /// The time the double stamps its frames with.
    pub const FRAME_TIME_S: f64 = 12.5;

    /// Pixel `(col, row)` of the double's frames.
    pub fn gradient(col: usize, row: usize) -> u8 {
        ((col * 3 + row * 5) % 256) as u8
    }

    pub fn true_pose() -> Isometry3<f64> {
        Isometry3::new(
            Vector3::new(0.312_345_678_9, -0.101_010_101, 0.456_789),
            Vector3::new(0.123_456_789, -1.1, 0.7),
        )
    }

    pub fn goal_pose() -> Isometry3<f64> {
        Isometry3::new(
            Vector3::new(0.3, -0.12, 0.41),
            Vector3::new(-2.0, 0.333_333_333_333, 0.1),
        )
    }

    /// Goal 0: reached at 0.25 with truth; goal 1: not reached at 3.5, no truth; goal 2: NaN
    /// distance with NaN truth distance; goal 3: the judge fails.
    pub struct TestService;

    impl StationService for TestService {
        fn frame(&mut self) -> Result<Frame, PortError> {
            let mut pixels = Vec::with_capacity(WIDTH * HEIGHT);
            for row in 0..HEIGHT {
                pixels.extend((0..WIDTH).map(|col| gradient(col, row)));
            }
            Ok(Frame {
                time_s: FRAME_TIME_S,
                width: WIDTH,
                height: HEIGHT,
                pixels,
            })
        }

        fn judge(&mut self, goal_index: usize) -> Result<GoalVerdict, PortError> {
            match goal_index {
                0 => Ok(GoalVerdict {
                    reached: true,
                    distance: 0.25,
                }),
                1 => Ok(GoalVerdict {
                    reached: false,
                    distance: 3.5,
                }),
                2 => Ok(GoalVerdict {
                    reached: false,
                    distance: f64::NAN,
                }),
                _ => Err(PortError::Fault {
                    port: "phantom judge",
                    detail: format!("no goal {goal_index}"),
                }),
            }
        }

        fn truth(&mut self, goal_index: usize) -> Option<GroundTruth> {
            let distance = match goal_index {
                0 => 0.25,
                2 => f64::NAN,
                _ => return None,
            };
            Some(GroundTruth {
                goal_distance: distance,
                goal_reached: goal_index == 0,
                true_tcp_pose: true_pose(),
                goal_tcp_pose: goal_pose(),
            })
        }
    }

    /// A station over [`TestService`] on a free loopback port.
    pub fn station(config: StationConfig) -> StationServer {
        let listener = bind(SocketAddr::from(([127, 0, 0, 1], 0))).unwrap();
        StationServer::spawn(listener, Box::new(TestService), config).unwrap()
    }

    pub fn quick_client() -> StationClientConfig {
        StationClientConfig {
            connect_timeout_s: 1.0,
            reply_timeout_s: 1.0,
            ..StationClientConfig::default()
        }
    }
}
