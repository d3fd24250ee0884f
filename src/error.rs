//! The crate's error type: every way a model, a setting, a call or a solve can fail, and
//! [`ErrorCategory`], which of these four it is.

use thiserror::Error;

/// Everything that can go wrong while compiling or solving a para-SDM.
///
/// Every variant names the states, actions or settings involved so that a user can act on
/// the message; none of them is ever replaced by a `NaN` or an infinity in a result.
/// [`Error::category`] sorts them into model faults, bad settings, bad calls, divergence and
/// solves that did not converge:
///
/// ```
/// use parasdm::{Error, ErrorCategory, SoftSettings, SoftSolver};
/// # use parasdm::{CostGradient, ParaSdm, Parameters};
/// # struct Hop;
/// # impl ParaSdm for Hop {
/// #     fn num_states(&self) -> usize { 2 }
/// #     fn num_actions(&self) -> usize { 1 }
/// #     fn discount(&self) -> f64 { 1.0 }
/// #     fn is_terminal(&self, s: usize) -> bool { s == 1 }
/// #     fn admissible_actions(&self, _: usize, out: &mut Vec<usize>) { out.push(0) }
/// #     fn transitions(&self, _: usize, _: usize, _: &Parameters, out: &mut Vec<(usize, f64)>) { out.push((1, 1.0)) }
/// #     fn cost(&self, _: usize, _: usize, _: usize, _: &Parameters) -> f64 { 1.0 }
/// #     fn cost_gradient(&self, _: usize, _: usize, _: usize, _: &Parameters, _: &mut CostGradient) {}
/// # }
/// let bad_beta = SoftSolver::new(&Hop, -1.0, SoftSettings::default()).unwrap_err();
/// assert_eq!(bad_beta.category(), ErrorCategory::Settings);
/// let mut solver = SoftSolver::new(&Hop, 1.0, SoftSettings::default())?;
/// assert_eq!(solver.gradient().unwrap_err(), Error::NoSolution);
/// assert_eq!(Error::NoSolution.category(), ErrorCategory::Usage);
/// # Ok::<(), parasdm::Error>(())
/// ```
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
    /// An argument of a call does not fit the solver or the model (a warm start of the
    /// wrong length, non-finite values, a row vector of the wrong size).
    #[error("invalid argument `{name}`: {reason}")]
    InvalidArgument {
        /// The argument's name.
        name: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A model (or the data a bundled model is built from) is malformed in a way no more
    /// specific variant names: a negative state weight, a network without users, a model
    /// too large for the 32-bit indices.
    #[error("invalid model ({what}): {reason}")]
    InvalidModel {
        /// What part of the model.
        what: &'static str,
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
    /// A parameter-dependent row left the probability simplex when the parameters moved (a
    /// negative or non-finite probability, a successor outside the compiled row, or a sum
    /// off one); the engine never renormalises such a row (docs/math.md §9).
    #[error("the transitions of (state {state}, action {action}) at {parameters}: {reason}")]
    TransitionOffSimplex {
        /// Source state.
        state: usize,
        /// Action.
        action: usize,
        /// What is wrong with the row.
        reason: String,
        /// The parameter values the row was evaluated at (ζ of the state, η of the action and
        /// every environment block).
        parameters: String,
    },
    /// A computation does not cover this model; `instead` names the route that does.
    #[error("{what} are not supported; {instead}")]
    Unsupported {
        /// What is not supported.
        what: &'static str,
        /// What to use instead.
        instead: &'static str,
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
    /// The free energy runs away to `-∞` (or overflows); [`DivergenceCause`] says why.
    #[error("the free energy diverges at β = {}: V({state}) ran away to {value:.3e} ({cause})", Compact(*beta))]
    Divergence {
        /// The inverse temperature at which it happened.
        beta: f64,
        /// The state whose value ran away the most.
        state: usize,
        /// Its last value.
        value: f64,
        /// Why: entropy below a critical β, a closed loop of non-positive cost, overflow, or
        /// capacity limits.
        cause: DivergenceCause,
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
    /// The Hessian block of `𝒱` over the manipulable components, plus the shift `λI`, is not
    /// positive definite (near a route switch or a facility split, or with a block that
    /// serves nobody): a solve with it needs a larger shift (docs/math.md §8).
    #[error("the Hessian of 𝒱 over the {components} manipulable components plus λ = {shift:.3e} is not positive definite: {reason}; solve with a larger shift λ")]
    NotPositiveDefinite {
        /// Manipulable components in the block.
        components: usize,
        /// The shift `λ` the solve used.
        shift: f64,
        /// Where it showed (a Cholesky pivot, a conjugate-gradient direction).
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
    /// An exclusion constraint is malformed ([`crate::model::exclusion`]): a non-positive
    /// radius, a polygon that is not convex or is degenerate, a negative minimum separation,
    /// or a manipulable block that is not a planar position.
    #[error("invalid exclusion constraint{}: {reason}", zone.map(|z| format!(" (zone {z})")).unwrap_or_default())]
    InvalidExclusion {
        /// The zone, by its index in the list given (`None`: the separation or the layout).
        zone: Option<usize>,
        /// What is wrong with it.
        reason: String,
    },
    /// Positions violate an exclusion constraint (a start inside a no-fly zone, two positions
    /// closer than the minimum separation).
    #[error("exclusion constraint violated: {constraint}, by {depth:.3e}")]
    Excluded {
        /// The worst violated constraint.
        constraint: crate::model::exclusion::ExclusionConstraint,
        /// By how much (a length).
        depth: f64,
    },
    /// The projection onto the exclusion constraints' feasible set did not reach it
    /// (overlapping zones that trap a position, more positions than fit).
    #[error("the projection onto the exclusion constraints did not reach feasibility in {rounds} rounds: {constraint} is still violated by {depth:.3e}")]
    ExclusionUnreachable {
        /// The worst constraint left violated.
        constraint: crate::model::exclusion::ExclusionConstraint,
        /// By how much (a length).
        depth: f64,
        /// Rounds performed.
        rounds: usize,
    },
}

/// The kind of an [`Error`](enum@Error), for callers that react by kind rather than by variant (a
/// language binding raising one exception class per kind, a command line choosing its exit
/// code).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum ErrorCategory {
    /// The model, its parameter layout or its constraints are malformed or infeasible: fix
    /// the model.
    Model,
    /// A setting (β included) is out of range: fix the settings.
    Settings,
    /// A call does not fit: an argument of the wrong size or not finite, or a quantity asked
    /// of a solver that has no solution at its present β, parameters and settings.
    Usage,
    /// The problem has no finite answer at these parameters and β: the free energy runs
    /// away to `-∞`, or the deterministic policy cycles forever (γ = 1).
    Divergence,
    /// A solve stopped before reaching its tolerance: an iteration cap, a failed linear
    /// solve, a stalled dual Newton method or conic solver.
    NotConverged,
}

impl Error {
    /// Which kind of failure this is.
    pub fn category(&self) -> ErrorCategory {
        match self {
            Error::Empty
            | Error::InvalidDiscount { .. }
            | Error::InvalidModel { .. }
            | Error::IndexOutOfRange { .. }
            | Error::NoAdmissibleAction { .. }
            | Error::DuplicateAction { .. }
            | Error::InvalidProbability { .. }
            | Error::ProbabilitiesDoNotSumToOne { .. }
            | Error::TransitionOffSimplex { .. }
            | Error::TerminalUnreachable { .. }
            | Error::NonFiniteCost { .. }
            | Error::BadGradient { .. }
            | Error::ParameterMismatch { .. }
            | Error::InvalidConstraint { .. }
            | Error::InfeasibleConstraints { .. }
            | Error::NearlyInfeasibleConstraints { .. }
            | Error::InvalidExclusion { .. }
            | Error::Excluded { .. }
            | Error::ExclusionUnreachable { .. } => ErrorCategory::Model,
            Error::InvalidBeta { .. } | Error::InvalidSetting { .. } => ErrorCategory::Settings,
            Error::InvalidArgument { .. } | Error::NoSolution | Error::Unsupported { .. } => {
                ErrorCategory::Usage
            }
            Error::Divergence { .. } | Error::HardPolicyCycles { .. } => ErrorCategory::Divergence,
            Error::NotConverged { .. }
            | Error::LinearSolve { .. }
            | Error::DualNotConverged { .. }
            | Error::ConicSolver { .. }
            | Error::NotPositiveDefinite { .. } => ErrorCategory::NotConverged,
        }
    }
}

/// The states and actions an [`Error`](enum@Error) names by their index, in the order its
/// message names them, without repeats: for a caller that knows their names (a model file's
/// state and action names, see `format::NamedModel`).
///
/// ```
/// use parasdm::{Error, Subjects};
/// let e = Error::NonFiniteCost { state: 3, action: 1, next: 5, value: f64::INFINITY };
/// assert_eq!(e.subjects(), Subjects { states: vec![3, 5], actions: vec![1] });
/// assert!(Error::NoSolution.subjects().is_empty());
/// ```
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Subjects {
    /// State indices.
    pub states: Vec<usize>,
    /// Action indices.
    pub actions: Vec<usize>,
}

impl Subjects {
    /// Whether the error names no state and no action.
    pub fn is_empty(&self) -> bool {
        self.states.is_empty() && self.actions.is_empty()
    }

    /// The lists in order, each index kept at its first place (a loop can hold every state of
    /// the model, so repeats are found by a set, not by scanning the list).
    fn of(states: &[usize], actions: &[usize]) -> Self {
        fn first_places(list: &[usize]) -> Vec<usize> {
            let mut seen = std::collections::HashSet::with_capacity(list.len());
            list.iter().copied().filter(|&i| seen.insert(i)).collect()
        }
        Self {
            states: first_places(states),
            actions: first_places(actions),
        }
    }
}

impl Error {
    /// The states and actions this error names by index ([`Subjects`]). An index that is out
    /// of range ([`Error::IndexOutOfRange`]) names nothing.
    pub fn subjects(&self) -> Subjects {
        match self {
            Error::NoAdmissibleAction { state }
            | Error::TerminalUnreachable { state }
            | Error::HardPolicyCycles { state } => Subjects::of(&[*state], &[]),
            Error::DuplicateAction { state, action }
            | Error::ProbabilitiesDoNotSumToOne { state, action, .. }
            | Error::TransitionOffSimplex { state, action, .. } => {
                Subjects::of(&[*state], &[*action])
            }
            Error::InvalidProbability {
                state,
                action,
                next,
                ..
            }
            | Error::NonFiniteCost {
                state,
                action,
                next,
                ..
            }
            | Error::BadGradient {
                state,
                action,
                next,
                ..
            } => Subjects::of(&[*state, *next], &[*action]),
            Error::Divergence { state, cause, .. } => match cause {
                DivergenceCause::NonPositiveCycle { states } => {
                    let mut all = vec![*state];
                    all.extend(states);
                    Subjects::of(&all, &[])
                }
                DivergenceCause::Overflow {
                    state: s, action, ..
                } => Subjects::of(&[*state, *s], &[*action]),
                DivergenceCause::Entropy | DivergenceCause::Constraints => {
                    Subjects::of(&[*state], &[])
                }
            },
            Error::Empty
            | Error::InvalidDiscount { .. }
            | Error::InvalidBeta { .. }
            | Error::InvalidSetting { .. }
            | Error::InvalidArgument { .. }
            | Error::InvalidModel { .. }
            | Error::IndexOutOfRange { .. }
            | Error::ParameterMismatch { .. }
            | Error::NotConverged { .. }
            | Error::NoSolution
            | Error::LinearSolve { .. }
            | Error::NotPositiveDefinite { .. }
            | Error::InvalidConstraint { .. }
            | Error::InfeasibleConstraints { .. }
            | Error::NearlyInfeasibleConstraints { .. }
            | Error::ConicSolver { .. }
            | Error::DualNotConverged { .. }
            | Error::InvalidExclusion { .. }
            | Error::Excluded { .. }
            | Error::ExclusionUnreachable { .. }
            | Error::Unsupported { .. } => Subjects::default(),
        }
    }
}

/// Why the soft values ran away ([`Error::Divergence`]).
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum DivergenceCause {
    /// γ = 1 with cycles: below a critical β the path entropy of the cycles outweighs their
    /// cost; a larger β has a finite free energy.
    Entropy,
    /// γ = 1 and these non-terminal states can be kept forever at a non-positive cost per
    /// step (each has an action of expected cost ≤ 0 that stays among them): the free energy
    /// diverges at every β.
    NonPositiveCycle {
        /// The states of the loop (increasing).
        states: Vec<usize>,
    },
    /// A cost so large that the values leave the range of doubles; no β helps.
    Overflow {
        /// The state of the largest cost.
        state: usize,
        /// Its action.
        action: usize,
        /// The cost.
        cost: f64,
    },
    /// The capacity limits leave every policy a never-terminating share at this β (γ = 1).
    Constraints,
}

impl std::fmt::Display for DivergenceCause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DivergenceCause::Entropy => {
                write!(f, "γ = 1 with cycles whose path entropy outweighs their cost; raise β above the critical value")
            }
            DivergenceCause::NonPositiveCycle { states } => {
                const SHOWN: usize = 8;
                let list: Vec<String> = states.iter().take(SHOWN).map(|s| s.to_string()).collect();
                let more = if states.len() > SHOWN {
                    format!(" and {} more", states.len() - SHOWN)
                } else {
                    String::new()
                };
                let noun = if states.len() == 1 { "state" } else { "states" };
                write!(
                    f,
                    "γ = 1 and {noun} {}{more} can loop forever at no positive cost, so it diverges at every β; give every cycle a positive cost or use a discount below 1",
                    list.join(", ")
                )
            }
            DivergenceCause::Overflow { state, action, cost } => write!(
                f,
                "the cost {} of action {action} in state {state} makes the values overflow the range of doubles at every β; rescale the costs",
                Compact(*cost)
            ),
            DivergenceCause::Constraints => write!(
                f,
                "γ = 1 and the capacity limits leave no policy that terminates at this β; raise the capacities or β"
            ),
        }
    }
}

/// A number for a message: plain decimals between 1e-4 and 1e15 in magnitude (and 0),
/// scientific notation beyond, so that `1e-300` does not print as 300 digits.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Compact(pub(crate) f64);

impl std::fmt::Display for Compact {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let a = self.0.abs();
        if a == 0.0 || !a.is_finite() || (1e-4..1e15).contains(&a) {
            write!(f, "{}", self.0)
        } else {
            write!(f, "{:e}", self.0)
        }
    }
}

/// `Ok` if the setting `name` has a positive finite `value`.
pub(crate) fn positive_finite(name: &'static str, value: f64) -> Result<()> {
    if value > 0.0 && value.is_finite() {
        Ok(())
    } else {
        Err(Error::InvalidSetting {
            name,
            reason: format!("{value} must be positive and finite"),
        })
    }
}

/// `Ok` if the iteration cap `name` allows at least one iteration.
pub(crate) fn at_least_one(name: &'static str, count: usize) -> Result<()> {
    if count >= 1 {
        Ok(())
    } else {
        Err(Error::InvalidSetting {
            name,
            reason: "must be at least 1".into(),
        })
    }
}

/// Shorthand for results of this crate.
pub type Result<T> = std::result::Result<T, Error>;

#[cfg(test)]
mod tests {
    use super::Compact;

    #[test]
    fn extreme_numbers_print_compactly() {
        assert_eq!(Compact(2.5).to_string(), "2.5");
        assert_eq!(Compact(0.0).to_string(), "0");
        assert_eq!(Compact(1e-300).to_string(), "1e-300");
        assert_eq!(Compact(-1.5e308).to_string(), "-1.5e308");
        assert_eq!(Compact(123456.0).to_string(), "123456");
    }
}
