//! parasdm
// `!(x <= y)` is used on purpose throughout: it is also true when x is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
mod bellman;
pub mod compiled;
pub mod error;
pub mod evaluation;
pub mod model;
pub mod motion;
pub mod params;
mod partition;

pub use compiled::CompiledModel;
pub use error::{Error, Result};
pub use evaluation::{LinearSolver, LinearSolverChoice};
pub use model::ParaSdm;
pub use params::{CostGradient, Owner, Parameters, Role};
pub mod solver;
pub use solver::{Method, SoftSettings, SoftSolution, SoftSolver};
pub mod gradient;
pub use gradient::ParameterSensitivity;
pub mod hard;
pub use hard::{solve_hard, HardEvaluation, HardMethod, HardSettings, HardSolution};
pub mod anneal;
pub mod baselines;
pub mod capacity;
pub mod format;
pub mod models;
pub mod random;
pub use capacity::{
    ConstrainedPolicy, ConstrainedPolicySolver, ConstrainedSettings, ConstrainedSolution,
    ConstrainedSolver, Constraint, PolicyRoute, PolicySettings,
};
pub mod control;
pub mod simulate;
