//! Seeded scenarios for the paper's moving multi-UAV network (its Simulation section).
//!
//! Users start uniformly in `[0, side]²` and move by seeded laws; the aerial base station
//! starts below the square; the UAVs start at the static annealed solution of t = 0 (users and
//! base frozen), as in the paper.

use crate::anneal::{anneal, AnnealSettings};
use crate::dynamics::motion::{Dynamics, Waypoint};
use crate::error::Result;
use crate::model::params::Role;
use crate::models::instances::uniform;
use crate::models::relay::{spread_out, RelayNetwork};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How the users and the base move; `"motion"` of a `uav_network` file's `generate` section.
#[derive(
    Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum UavMotion {
    /// Users walk with seeded constant velocities of at most `speed`; the base drifts slowly.
    Random {
        /// Largest user speed (≥ 0).
        speed: f64,
    },
    /// Users walk to seeded waypoints, arriving at `stop_time`, then stand still; base fixed.
    StopAt {
        /// Time (> 0) at which every user has stopped.
        stop_time: f64,
        /// Largest user speed (≥ 0) before that.
        speed: f64,
    },
    /// Users still; the base station flies away with speed `speed` (no bounded control can
    /// keep 𝒱 from rising: the law's blow-up).
    BaseFliesAway {
        /// Speed of the base (≥ 0).
        speed: f64,
    },
}

/// A scenario: sizes, seed, motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UavScenario {
    /// Number of users.
    pub users: usize,
    /// Number of UAVs.
    pub uavs: usize,
    /// Side of the square the users start in.
    pub side: f64,
    /// Seed.
    pub seed: u64,
    /// Motion law.
    pub motion: UavMotion,
}

impl Default for UavScenario {
    fn default() -> Self {
        Self {
            users: 40,
            uavs: 4,
            side: 10.0,
            seed: 1,
            motion: UavMotion::Random { speed: 0.5 },
        }
    }
}

impl UavScenario {
    /// Builds the network, placing the UAVs by annealing the frozen t = 0 snapshot (as in the
    /// paper) or, with `anneal_settings = None`, at users picked by farthest-point sampling.
    ///
    /// Started at the static optimum, `F = 0` while moving users make α > 0: the law then
    /// demands unbounded speed at once (docs/math.md §4), so such runs need a speed limit.
    pub fn build(&self, anneal_settings: Option<&AnnealSettings>) -> Result<RelayNetwork> {
        let users = uniform(self.users, self.side, self.seed);
        let base = [0.5 * self.side, -0.3 * self.side];
        let static_net = RelayNetwork::new(
            &users,
            spread_out(&users, self.uavs),
            base,
            1.0,
            Role::Fixed,
        )?;
        let uavs = match anneal_settings {
            Some(settings) => {
                static_net.relay_positions(&anneal(&static_net, settings)?.parameters)
            }
            None => spread_out(&users, self.uavs),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ 0x9e37_79b9_7f4a_7c15);
        let mut direction = || {
            let angle = std::f64::consts::TAU * rng.random::<f64>();
            let r = rng.random::<f64>();
            [r * angle.cos(), r * angle.sin()]
        };
        let (user_motion, base_motion) = match self.motion {
            UavMotion::Random { speed } => (
                users
                    .iter()
                    .map(|_| {
                        let d = direction();
                        Some(Dynamics::ConstantVelocity {
                            velocity: vec![speed * d[0], speed * d[1]],
                        })
                    })
                    .collect(),
                Some(Dynamics::ConstantVelocity {
                    velocity: vec![0.1 * speed, 0.0],
                }),
            ),
            UavMotion::StopAt { stop_time, speed } => (
                users
                    .iter()
                    .map(|u| {
                        let d = direction();
                        let goal = vec![
                            u[0] + speed * stop_time * d[0],
                            u[1] + speed * stop_time * d[1],
                        ];
                        Some(Dynamics::Waypoints {
                            points: vec![
                                Waypoint {
                                    t: 0.0,
                                    position: u.to_vec(),
                                },
                                Waypoint {
                                    t: stop_time,
                                    position: goal,
                                },
                            ],
                        })
                    })
                    .collect(),
                None,
            ),
            UavMotion::BaseFliesAway { speed } => (
                vec![None; users.len()],
                Some(Dynamics::ConstantVelocity {
                    velocity: vec![0.0, -speed],
                }),
            ),
        };
        RelayNetwork::uav(&users, user_motion, base, base_motion, uavs)
    }
}
