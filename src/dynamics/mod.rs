//! Dynamic para-SDMs: steer the manipulable parameters by a control law ([`ControlLaw`]: the
//! tracking law of [`tracking()`], continuous or sampled, or the Lyapunov law `u(F)` of
//! [`feedback`]) while the prescribed ones move ([`Dynamics`]), recomputing the soft policy
//! along the way (docs/math.md §4, §5, §8): [`Simulator`].
//!
//! The state is the full parameter vector θ with `θ̇ = [φ₁; ψ₁; u]` (fixed blocks still).
//! Every evaluation of the right-hand side solves the fixed point at θ (warm-started from the
//! last one; with constraints the constrained one of [`crate::capacity`]), takes its
//! gradient (and for the tracking law the Hessian block `H` and `Mκ`), forms `F`, `α = Gᵀκ`
//! and the law's control `u`, then applies the speed limit (under the tracking law by raising
//! its shift, [`tracking_within`]; otherwise per block). Integrators:
//!
//! * [`Integrator::Adaptive`]: the Bogacki–Shampine 3(2) pair with error control; a step is
//!   accepted only if its local error is within tolerance **and**, under the Lyapunov law,
//!   the realised `𝒱` did not rise (the closed loop is stiff: docs/math.md §4);
//! * [`Integrator::Euler`] and [`Integrator::Rk4`]: fixed steps, for comparison.
//!
//! When the law demands ever larger speeds (α > 0 while `F → 0`: nothing can keep `𝒱`
//! from rising) the run stops with [`Stop::BlowUp`], naming t, α and ‖F‖. An optional
//! per-block speed limit saturates `u`; the result then says the guarantee is void. A
//! saturated law switches direction as `F` crosses 0, so an error-controlled step chatters
//! there: use a fixed-step integrator with a speed limit.
//!
//! [`LocalOptimizer`] finds the exact local optimum the tracking law follows (damped Newton
//! at frozen prescribed parameters, with or without constraints). With a [`BranchSearch`]
//! ([`SimulationSettings::branch_search`]) the tracking law looks for lower branches of local
//! optima at intervals and flies to them at bounded speed.
//!
//! With the `test-helpers` feature, `frame_by_frame` holds the reference the law is measured
//! against in the benchmarks: re-annealing every frame from scratch.

mod branch;
mod field;
#[cfg(any(test, feature = "test-helpers"))]
pub mod frame_by_frame;
mod integrator;
pub(crate) mod law;
pub(crate) mod motion;
mod optimum;
mod record;
mod settings;
mod simulator;
pub(crate) mod tracking;

pub use branch::{BranchSearch, BranchSwitch, SAME_BRANCH};
pub use law::{feedback, ControlLaw, Sampling, DEFAULT_TRACKING_GAIN};
pub use motion::{Dynamics, Waypoint};
pub use optimum::{LocalOptimizer, LocalOptimum};
pub use record::{Frame, Simulation, StepRecord, Stop};
pub use settings::{Integrator, SimulationSettings};
pub use simulator::Simulator;
pub use tracking::{tracking, tracking_within, TrackingStep, RIDGE};
