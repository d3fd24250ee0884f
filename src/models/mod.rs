//! Bundled models, each a [`ParaSdm`](crate::ParaSdm) implementation.
//!
//! * [`relay`]: users that route packets through relays (small cells, UAVs) to a base station;
//! * [`clustering`]: points served by facilities (deterministic-annealing clustering);
//! * [`instances`]: seeded instance generators for both;
//! * [`uav`]: seeded moving-UAV scenarios (the paper's Simulation section).

pub mod baselines;
pub mod clustering;
pub mod instances;
pub mod random;
pub mod relay;
pub mod uav;
