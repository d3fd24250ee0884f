//! Deterministic annealing for static para-SDMs (docs/math.md §6): [`Annealer`].
//!
//! Minimise `𝒱(θ₂) = Σ_s ρ_s V*_β(s; θ)` over the manipulable parameters θ₂ while β grows
//! geometrically, `β ← τβ` from `beta_min` to `beta_max`. At every β:
//!
//! 1. solve the soft fixed point (warm-started from the previous β);
//! 2. move θ₂ to a stationary point of `𝒱` at that β, by one of
//!    * the **centroid** update, for costs that are sums of weighted squared distances
//!      ([`ParaSdm::squared_distance_terms`](crate::ParaSdm::squared_distance_terms)): with the flows
//!      `ν(s,a,s') = w(s) μ(a|s) p(s'|s,a)` (`w` the occupancy, [`FixedPointSolver::occupancy`](crate::FixedPointSolver::occupancy))
//!      held fixed, `𝒱` is the quadratic `Σ ν c(θ) + const`, minimised block by block by
//!      `θ_j ← Σ_i ν_i w_i θ_{other(i)} / Σ_i ν_i w_i` (Gauss–Seidel), then the policy is
//!      re-solved; each round cannot increase `𝒱` since `𝒱(θ') = min_μ F(μ, θ') ≤ F(μ, θ')
//!      ≤ F(μ, θ) = 𝒱(θ)`;
//!    * the **gradient** route, for any model: steepest descent on the adjoint gradient
//!      with an Armijo backtracking line search (so `𝒱` decreases at every accepted step);
//! 3. record β, 𝒱, the hard cost, `‖∂𝒱/∂θ₂‖`, the parameter move and the number of distinct
//!    manipulable positions (a change marks a phase transition);
//! 4. let coincident facilities split before the next β (not before the last β, so that the
//!    result is a converged stationary point at `beta_max`): with [`Splitting::MassConstrained`]
//!    (centroid models) coincident copies are parked out of play and a facility takes one
//!    back, split along its principal direction, when it passes its critical β
//!    `1/(2λ_max)`; the β step is shortened to land just past the next critical β (module
//!    `split`); only the facilities that stand alone get the small seeded kick. With
//!    [`Splitting::Random`] every manipulable component gets the kick;
//! 5. finally, after `beta_max` (centroid models, [`AnnealSettings::hard_polish`]): Lloyd rounds on the
//!    hard cost to a stationary point at rounding level, then facility relocation
//!    (`split::relocate`), each move kept only where the hard cost falls;
//! 6. if a relocation was kept, the annealed allocation of facilities was not the best: anneal
//!    again from the relocated parameters just past the receiver's critical β, polish once
//!    more, and keep the end of lower hard cost ([`AnnealSettings::resume_after_relocation`]).
//!
//! With γ = 1 a too small β makes the free energy diverge; the driver then raises β by τ
//! until the fixed point is finite, and says so in [`AnnealResult::notes`]. With transitions
//! that depend on the parameters the path entropy can pull θ₂ where the hard cost is poor
//! and flat (links out of range): the driver then raises the first β by τ while the
//! parameter update there raises the hard cost of the start (docs/math.md §6, "the start with
//! moving transitions"), and says so in the notes too.
//!
//! The loop runs on any [`FixedPointSolver`](crate::FixedPointSolver): the plain soft fixed
//! point, or with [`Annealer::constraints`] the capacity-constrained one.

mod anderson;
mod annealer;
mod centroid;
mod descent;
mod polish;
mod record;
mod settings;
mod split;

pub use annealer::Annealer;
pub use record::{AnnealResult, AnnealStep, PhaseTransition};
pub use settings::{AnnealSettings, ParameterUpdate, Splitting};
