//! Bundled models, each a [`ParaSdm`](crate::ParaSdm) implementation.
//!
//! * [`relay`]: users that route packets through relays (small cells, UAVs) to a base station;
//! * [`clustering`]: points served by facilities (deterministic-annealing clustering);
//! * [`autonomy`]: clustering where points stray from their facility with probabilities that
//!   move with the facilities (autonomy-aware clustering);
//! * [`instances`]: seeded instance generators for both;
//! * [`uav`]: seeded moving-UAV scenarios (the paper's Simulation section).
//!
//! With the `test-helpers` feature (the crate's own tests and benchmarks), `random` holds
//! seeded random sparse models, `random_transitions` such models with parameter-dependent
//! rows, and `baselines` the classical methods annealing is measured
//! against (k-means, shortest paths, local descent).

pub mod autonomy;
#[cfg(any(test, feature = "test-helpers"))]
pub mod baselines;
pub mod clustering;
pub mod instances;
#[cfg(any(test, feature = "test-helpers"))]
pub mod random;
#[cfg(any(test, feature = "test-helpers"))]
pub mod random_transitions;
pub mod relay;
pub mod uav;
