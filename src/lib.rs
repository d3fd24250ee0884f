//! parasdm
mod bellman;
pub mod compiled;
pub mod error;
pub mod evaluation;
pub mod model;
pub mod params;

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
pub mod format;
pub mod random;
