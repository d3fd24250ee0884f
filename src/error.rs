//! The crate's error type: every way a model, a setting or a solve can fail.

use thiserror::Error;

/// Everything that can go wrong while compiling or solving a para-SDM.
///
/// Every variant names the states, actions or settings involved so that a user can act on
/// the message; none of them is ever replaced by a `NaN` or an infinity in a result.
#[derive(Debug, Error, Clone, PartialEq)]
#[non_exhaustive]
pub enum Error {
    /// The model has no states.
    #[error("the model has no states")]
    Empty,
    /// The discount factor is outside `(0, 1]`.
    #[error("discount γ = {gamma} is outside (0, 1]")]
    InvalidDiscount {
        /// The offending discount factor.
        gamma: f64,
    },
    /// The inverse temperature is not a positive finite number.
    #[error("inverse temperature β = {beta} must be positive and finite")]
    InvalidBeta {
        /// The offending β.
        beta: f64,
    },
    /// A solver setting is out of range.
    #[error("invalid setting `{name}`: {reason}")]
    InvalidSetting {
        /// The setting's name.
        name: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A state or action index returned by the model is out of range.
    #[error("{what} index {index} is out of range (the model has {len})")]
    IndexOutOfRange {
        /// `"state"` or `"action"`.
        what: &'static str,
        /// The offending index.
        index: usize,
        /// How many there are.
        len: usize,
    },
    /// A non-terminal state has no admissible action.
    #[error("state {state} is not terminal but has no admissible action")]
    NoAdmissibleAction {
        /// The state.
        state: usize,
    },
    /// An action is listed twice among the admissible actions of a state.
    #[error("action {action} is listed twice among the admissible actions of state {state}")]
    DuplicateAction {
        /// The state.
        state: usize,
        /// The repeated action.
        action: usize,
    },
    /// A transition probability is negative or not finite.
    #[error("p({next} | {state}, {action}) = {prob} is not a probability")]
    InvalidProbability {
        /// Source state.
        state: usize,
        /// Action.
        action: usize,
        /// Successor state.
        next: usize,
        /// The offending value.
        prob: f64,
    },
    /// The transition probabilities of a row do not sum to one.
    #[error("transition probabilities of (state {state}, action {action}) sum to {sum}, not 1")]
    ProbabilitiesDoNotSumToOne {
        /// Source state.
        state: usize,
        /// Action.
        action: usize,
        /// The row's sum.
        sum: f64,
    },
    /// With `γ = 1`, no policy leads this state to a terminal state, so every value is infinite.
    #[error("with γ = 1, no policy reaches a terminal state from state {state}")]
    TerminalUnreachable {
        /// A state from which no terminal state can be reached.
        state: usize,
    },
    /// The deterministic (arg-min) policy never reaches a terminal state from a state (γ = 1).
    #[error("the hard (arg-min) policy cycles forever from state {state} (γ = 1): its cost is infinite; raise β or break the zero-cost cycle")]
    HardPolicyCycles {
        /// A state on or leading into the cycle.
        state: usize,
    },
    /// The model returned a cost that is not finite.
    #[error("the model returned a non-finite cost c({state}, {action}, {next}) = {value}")]
    NonFiniteCost {
        /// Source state.
        state: usize,
        /// Action.
        action: usize,
        /// Successor state.
        next: usize,
        /// The offending value.
        value: f64,
    },
    /// The model returned a gradient that is not finite or has the wrong length.
    #[error("the model returned a bad cost gradient for ({state}, {action}, {next}): {reason}")]
    BadGradient {
        /// Source state.
        state: usize,
        /// Action.
        action: usize,
        /// Successor state.
        next: usize,
        /// What was wrong.
        reason: String,
    },
    /// A parameter vector does not match the model's layout.
    #[error("parameter vector mismatch: {reason}")]
    ParameterMismatch {
        /// What does not match.
        reason: String,
    },
    /// The free energy runs away to `-∞`: the path entropy outweighs the cost.
    #[error("the free energy diverges at β = {beta}: V({state}) ran away to {value:.3e} (γ = 1 with cycles; raise β above the critical value)")]
    Divergence {
        /// The inverse temperature at which it happened.
        beta: f64,
        /// The state whose value ran away the most.
        state: usize,
        /// Its last value.
        value: f64,
    },
    /// The solver hit its iteration cap before the Bellman residual reached the tolerance.
    #[error("{method} did not converge in {iterations} iterations: Bellman residual {residual:.3e} > tolerance {tolerance:.1e}")]
    NotConverged {
        /// Which solver.
        method: &'static str,
        /// Iterations performed.
        iterations: usize,
        /// The last residual.
        residual: f64,
        /// The requested tolerance.
        tolerance: f64,
    },
    /// A quantity computed at a solution (a gradient, an occupancy, a hard evaluation) was
    /// asked of a solver that has none at its present β, parameters and settings.
    #[error(
        "the solver has no solution at its present β, parameters and settings: call solve() first"
    )]
    NoSolution,
    /// A linear solve of the policy evaluation system failed.
    #[error("policy evaluation failed: {reason}")]
    LinearSolve {
        /// What the linear solver reported.
        reason: String,
    },
    /// A policy constraint is malformed (docs/math.md §7): an index out of range, an action not
    /// admissible in its state, or a coefficient or bound that is not finite.
    #[error("policy constraint {index} is invalid: {reason}")]
    InvalidConstraint {
        /// Position of the constraint in the list given.
        index: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// No policy satisfies the constraints: even the least achievable load exceeds the bound.
    #[error("the policy constraints are infeasible ({constraints}): the least achievable load exceeds the bound by {excess:.3e}")]
    InfeasibleConstraints {
        /// The constraints involved, by name (e.g. `capacity of state 3 (c = 1)`).
        constraints: String,
        /// By how much the least achievable load exceeds the bound (in the constraint's units,
        /// after normalising each row to unit largest coefficient).
        excess: f64,
    },
    /// The constraints admit (almost) no strictly feasible policy: the prices would be
    /// unbounded and the Gibbs form cannot represent the optimum.
    #[error("the policy constraints are nearly infeasible ({constraints}): the largest achievable slack is {margin:.3e}, below the minimum {min_margin:.1e}")]
    NearlyInfeasibleConstraints {
        /// The constraints involved, by name.
        constraints: String,
        /// The largest achievable least slack `max_μ min_j (b_j - g_j μ)` (normalised rows).
        margin: f64,
        /// The setting it fell below.
        min_margin: f64,
    },
    /// The conic solver (Clarabel) stopped without a solution of the required accuracy.
    #[error("Clarabel stopped with status {status} after {iterations} iterations on the constrained-policy program ({states} coupled states, {rows} policy variables, {constraints} constraints)")]
    ConicSolver {
        /// Clarabel's status (`InsufficientProgress`, `NumericalError`, `MaxIterations`, ...).
        status: String,
        /// Interior-point iterations performed.
        iterations: u32,
        /// Coupled states in the program.
        states: usize,
        /// Policy variables μ(a|s) in the program.
        rows: usize,
        /// Linear constraint rows in the program.
        constraints: usize,
    },
    /// The dual Newton method for the constrained policy stopped before the KKT residual
    /// reached the tolerance.
    #[error("the dual Newton method for the constrained policy stalled after {iterations} iterations: KKT residual {residual:.3e} > tolerance {tolerance:.1e}")]
    DualNotConverged {
        /// Newton iterations performed.
        iterations: usize,
        /// The last KKT residual (largest constraint violation or complementarity gap).
        residual: f64,
        /// The requested tolerance.
        tolerance: f64,
    },
}

/// Shorthand for results of this crate.
pub type Result<T> = std::result::Result<T, Error>;
