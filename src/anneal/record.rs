//! What annealing reports: one record per β step, the phase transitions and the result.

use serde::Serialize;

use super::ParameterUpdate;
use crate::hard::HardEvaluation;
use crate::model::params::Parameters;
use crate::soft::FixedPoint;

/// One line of the per-β log (serialised as a row of `parasdm solve`'s `anneal_log`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AnnealStep {
    /// β of this step.
    pub beta: f64,
    /// `𝒱` at this β before the parameter update.
    pub free_energy_start: f64,
    /// `𝒱` after the parameter update.
    pub free_energy: f64,
    /// Hard cost of the arg-min policy (`None` where it cycles forever, γ = 1).
    pub hard_cost: Option<f64>,
    /// `‖∂𝒱/∂θ₂‖₂` after the update (`None` where the occupancy cannot be resolved because
    /// the parameters sit at a critical point of γ = 1 relay cycles).
    pub gradient_norm: Option<f64>,
    /// `‖Δθ₂‖₂` over this β's rounds.
    pub parameter_move: f64,
    /// Parameter rounds or line-search steps taken.
    pub parameter_iterations: usize,
    /// Distinct manipulable positions (not counting parked copies).
    pub distinct_positions: usize,
    /// Coincident copies taken out of play before this β ([`Splitting::MassConstrained`](super::Splitting::MassConstrained)).
    pub copies_parked: usize,
    /// Facilities split with a parked copy before this β ([`Splitting::MassConstrained`](super::Splitting::MassConstrained)).
    pub facilities_split: usize,
    /// The manipulable components `θ₂` after the update, in layout order (the annealing
    /// path: where the facilities or relays stand at this β).
    pub manipulable: Vec<f64>,
}

/// A change in the number of distinct manipulable positions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PhaseTransition {
    /// β at which the new count was first seen.
    pub beta: f64,
    /// Count before.
    pub from: usize,
    /// Count after.
    pub to: usize,
}

/// What an [`Annealer`](super::Annealer) found.
#[derive(Debug, Clone)]
pub struct AnnealResult {
    /// Final parameters.
    pub parameters: Parameters,
    /// The fixed point at `beta_max` and the final parameters (the constrained one with
    /// constraints).
    pub solution: FixedPoint,
    /// With constraints: the load `Σ g_j μ` of every constraint at `solution`; empty without.
    pub loads: Vec<f64>,
    /// With constraints: the price `λ_j ≥ 0` of every constraint at `solution`; empty without.
    pub prices: Vec<f64>,
    /// `∂𝒱/∂θ` at `solution`, every component (`None` where it cannot be resolved: γ = 1 at a
    /// critical point, as [`AnnealStep::gradient_norm`]).
    pub gradient: Option<Vec<f64>>,
    /// The deterministic policy (routes) and its hard cost at the final parameters: the
    /// solution's arg-min routes (with constraints, its most probable actions), or with the
    /// hard polish the best routes found there (without constraints: the optimal ones).
    pub hard: HardEvaluation,
    /// Per-β log.
    pub log: Vec<AnnealStep>,
    /// Where the number of distinct positions changed.
    pub phase_transitions: Vec<PhaseTransition>,
    /// The β annealing actually started from.
    pub beta_start: f64,
    /// The update rule used.
    pub update: ParameterUpdate,
    /// Things the driver decided on its own (e.g. a raised starting β).
    pub notes: Vec<String>,
}
