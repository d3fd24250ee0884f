//! # parasdm: parameterized sequential decision-making problems
//!
//! A **para-SDM** is a Markov decision process whose costs (and whose states and actions) carry
//! parameters that move: relays, UAVs, facilities. The crate solves the *maximum-entropy*
//! (soft) Bellman equation of such a model, differentiates its value with respect to every
//! parameter by one adjoint solve, and uses that gradient to place the parameters (annealing,
//! static problems) or to steer them in time (a Lyapunov feedback law, dynamic problems).
//!
//! # The model
//!
//! You describe a model by implementing [`ParaSdm`] ([`mod@model`]):
//!
//! * states `s ∈ 0..N`, some of them **terminal** (cost-free, value 0, nothing leaves them);
//! * actions `a ∈ 0..M` with an **admissible set** `A(s)` per state;
//! * sparse transition probabilities `p(s'|s,a)` (each row sums to 1);
//! * [`Parameters`]: a block `ζ_s` per state and `η_a` per action, each with a [`Role`]:
//!   `Fixed`, `Prescribed` (moves by a law the model gives,
//!   [`ParaSdm::prescribed_velocity`]) or `Manipulable` (found by the engine);
//! * a cost `c(s,a,s'; ζ, η)` and its gradient ([`ParaSdm::cost_gradient`], written into a
//!   [`CostGradient`]);
//! * a discount `0 < γ ≤ 1`; the solvers add an inverse temperature `β > 0`.
//!
//! The figure of merit is the free energy `𝒱 = Σ_s ρ_s V*(s)` (weights
//! [`ParaSdm::state_weight`], default 1; the Lyapunov function of the dynamic problems),
//! reported as [`FixedPoint::free_energy`].
//!
//! A model that wraps another one and changes a few of its methods (other weights, other
//! initial parameters, a cost added) writes every other method with
//! [`forward_para_sdm!`].
//!
//! # What each solver computes
//!
//! **Soft Bellman** ([`SoftSolver`], [`mod@soft`]; compiled sparse form [`CompiledModel`]):
//!
//! $$\Lambda(s,a) = \sum_{s'} p(s'|s,a)\Big[c(s,a,s') + \frac\gamma\beta\log p(s'|s,a) +
//!   \gamma V(s')\Big],\qquad
//!   V(s) = -\frac\gamma\beta\log\sum_{a\in A(s)} e^{-\frac\beta\gamma\Lambda(s,a)},$$
//!
//! evaluated with the per-state minimum of `Λ` subtracted (no overflow at large β), and the
//! **Gibbs policy** `μ(a|s) ∝ exp(-(β/γ) Λ(s,a))` ([`FixedPoint::policy`], one entry per
//! admissible row, see [`CompiledModel::rows`]). [`soft::Method::ValueIteration`] iterates
//! the map (a γ-contraction); [`soft::Method::PolicyIteration`] (the default) is Newton's
//! method on it: exact **policy evaluation** `(I - γP_μ)V = r_μ` (sparse LU or
//! Jacobi-preconditioned BiCGSTAB, [`soft::LinearSolver`]), then Gibbs improvement. As β → ∞
//! the soft fixed point tends to the classical one, computed directly by [`solve_hard`]
//! ([`mod@hard`]: Howard policy iteration, modified policy iteration or value iteration; with
//! γ < 1 all three drop the actions that MacQueen's bounds
//! `V + min(TV - V)/(1-γ) ≤ V* ≤ TV + γ max(TV - V)/(1-γ)` prove non-optimal,
//! [`HardSettings::action_elimination`]; policy iteration evaluates by deflated Jacobi or
//! Gauss–Seidel sweeps, [`hard::SweepOrder`]). To solve one model repeatedly (its parameters
//! moving between solves), [`HardSolver`] keeps the buffers, the policy evaluator and the
//! last solution as the next warm start, as [`SoftSolver`] does for the soft fixed point.
//!
//! **Gradients**: with `b_θ(s) = Σ_{a,s''} μ(a|s) p(s''|s,a) ∂c/∂θ`, the envelope theorem
//! gives `(I - γP_μ) G_θ = b_θ` for `G_θ = ∂V*/∂θ`; the **adjoint** [`SoftSolver::gradient`]
//! solves `(I - γP_μ)ᵀ w = ρ` once and returns `∂𝒱/∂θ = Σ_s w(s) b_θ(s)` for every
//! component, [`SoftSolver::gradient_per_parameter`] is the one-solve-per-component
//! reference, and [`SoftSolver::directional_derivative`] the forward form. A solver keeps its
//! last solution, and all of these are taken at it (a change of β, parameters or settings
//! drops it: [`Error::NoSolution`] until the next solve). [`SoftSolver::hessian`] gives
//! second derivatives: Hessian-vector products `(∇²𝒱) d` by a second-order adjoint (one
//! forward and one transposed solve per product with the factorisation of `I - γP_μ`), the
//! dense block over the manipulable components, the mixed product with the prescribed
//! velocities, and conjugate gradients by products.
//!
//! **Control laws** ([`dynamics::ControlLaw`]): with `F` the gradient over the manipulable
//! blocks, `G` over the prescribed ones, `κ` their prescribed velocities, `α = Gᵀκ`,
//! `H = ∂²𝒱/∂θ₂²` and `M = ∂²𝒱/∂θ₂∂θ₁`, the default **tracking law**
//! ([`dynamics::tracking()`], docs/math.md §8)
//!
//! $$u = -(H + \lambda I)^{-1}(M\kappa + K F), \qquad \frac{dF}{dt} = -K F \ (\lambda = 0),$$
//!
//! keeps the manipulable parameters on the moving optimum (a Levenberg–Marquardt shift `λ`
//! where `H` is not safely positive definite), optionally sampled every `h`
//! ([`dynamics::Sampling`]); the paper's **Lyapunov law** ([`dynamics::feedback`], §4)
//!
//! $$u(F) = -\Big[K_0 + \frac{\alpha + \sqrt{\alpha^2 + (F^\top F)^2}}{F^\top F}\Big]F,
//!   \qquad \frac{d\mathcal V}{dt} = -K_0F^\top F - \sqrt{\alpha^2 + (F^\top F)^2} \le -|\alpha|,$$
//!
//! makes `𝒱` decrease instead. [`Simulator`] integrates `θ̇ = [κ; u]`, re-solving the soft
//! fixed point at every evaluation ([`dynamics::Dynamics`] holds the prescribed laws).
//!
//! **Annealing** ([`Annealer`], [`mod@anneal`]): minimise `𝒱` over the manipulable parameters
//! while β grows geometrically (`β ← τβ`), warm-starting each β, with a weighted-centroid or
//! a gradient update, and a small perturbation so coincident facilities can split at phase
//! transitions. The result reports the **hard** cost of the arg-min policy at the final
//! parameters.
//!
//! **Capacity** ([`mod@capacity`]): linear constraints on the policy, e.g. a capacity on a
//! state's expected inflow `Σ_{s,a} p(r|s,a) μ(a|s) ≤ c_r`; the constrained policy solves
//! `min_μ Σ μΛ + (γ/β) Σ μ log μ` subject to them (dual Newton or Clarabel's exponential cone),
//! has the Gibbs form with price-shifted costs, and [`ConstrainedSolver`] iterates it to a
//! constrained fixed point with an exact implicit gradient.
//!
//! # Driving the solvers
//!
//! [`SoftSolver`] and [`ConstrainedSolver`] share one interface, [`FixedPointSolver`] (a
//! solve, the kept solution and what is computed at it). The two drivers run on it, set up
//! builder-style and started by `run()`, with constraints as one more option:
//!
//! * [`Annealer::new`]`(&model).settings(..).constraints(..).start(..).observer(..).run()`
//!   gives an [`AnnealResult`];
//! * [`Simulator::new`]`(&model).settings(..).constraints(..).observer(..).run()` gives a
//!   [`Simulation`].
//!
//! Every settings struct has sane defaults and chainable setters
//! (`SoftSettings::default().tolerance(1e-12)`) and checks itself (`validate`). Every
//! failure is an [`Error`] naming what is involved; [`Error::category`] sorts them into
//! model faults, bad settings, bad calls, divergence and solves that did not converge.
//!
//! Bundled models live in [`models`] (small cells and UAV relays, clustering with **action**
//! parameters, also with moving points for dynamic clustering / coverage, seeded instances);
//! a JSON model and settings format is in [`format`](mod@format), and SVG pictures in
//! [`render`].
//!
//! # Quick start
//!
//! One user reaches a base at 0 through one of two relays whose positions are manipulable
//! parameters; the cost is the squared hop length.
//!
//! ```
//! use parasdm::{Annealer, CostGradient, ParaSdm, Parameters, Role, SoftSettings, SoftSolver};
//!
//! /// States: 0 = user at x = 3, 1 and 2 = relays, 3 = base at x = 0 (terminal).
//! /// Action a = 0, 1: hop to relay a (from the user); action 2: hop to the base.
//! struct TwoRelays;
//!
//! impl ParaSdm for TwoRelays {
//!     fn num_states(&self) -> usize { 4 }
//!     fn num_actions(&self) -> usize { 3 }
//!     fn discount(&self) -> f64 { 1.0 }
//!     fn is_terminal(&self, s: usize) -> bool { s == 3 }
//!     fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
//!         if s == 0 { out.extend([0, 1]) } else { out.push(2) }
//!     }
//!     fn transitions(&self, _s: usize, a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
//!         out.push((if a == 2 { 3 } else { 1 + a }, 1.0));
//!     }
//!     fn parameters(&self) -> Parameters {
//!         let mut p = Parameters::new(4, 1, 3, 0); // a 1-d position per state
//!         p.as_mut_slice().copy_from_slice(&[3.0, 0.5, 2.8, 0.0]);
//!         p.set_state_role(1, Role::Manipulable);
//!         p.set_state_role(2, Role::Manipulable);
//!         p
//!     }
//!     fn cost(&self, s: usize, _a: usize, next: usize, p: &Parameters) -> f64 {
//!         (p.zeta(s)[0] - p.zeta(next)[0]).powi(2)
//!     }
//!     fn cost_gradient(&self, s: usize, _a: usize, next: usize, p: &Parameters,
//!                      g: &mut CostGradient) {
//!         let d = 2.0 * (p.zeta(s)[0] - p.zeta(next)[0]);
//!         g.add_zeta(s, &[d]);
//!         g.add_zeta(next, &[-d]);
//!     }
//! }
//!
//! let mut solver = SoftSolver::new(&TwoRelays, 100.0, SoftSettings::default())?;
//! let solution = solver.solve()?;
//! // the user's hard cost is min(2.5² + 0.5², 0.2² + 2.8²) = 6.5; at β = 100 the soft value
//! // is below it by a negligible entropy bonus
//! assert!(solution.fixed_point.values[0] <= 6.5 && solution.fixed_point.values[0] > 6.5 - 1e-9);
//! // ∂𝒱/∂θ for every parameter component by one adjoint solve
//! let gradient = solver.gradient()?;
//! // 𝒱 = V(user) + V(relay 1) + V(relay 2) + 0; with the user routed through relay 1 at x₁,
//! // ∂𝒱/∂x₁ = -2(3 - x₁) + 2x₁ (user's path) + 2x₁ (relay 1's own hop) = -3 at x₁ = 0.5
//! assert!((gradient[1] + 3.0).abs() < 1e-9);
//!
//! // place the relays: deterministic annealing of 𝒱 over their positions. The user's relay
//! // minimises (3 - x)² + x² + x² (its own hop counts too) at x = 1, the idle one settles on
//! // the base: hard cost 4 + 1 + 1 = 6
//! let placed = Annealer::new(&TwoRelays).run()?;
//! assert!((placed.hard.cost - 6.0).abs() < 1e-6, "{}", placed.hard.cost);
//! # Ok::<(), parasdm::Error>(())
//! ```
//!
//! Runnable programs: `examples/lossy_relay.rs` (a model written from scratch, with stochastic
//! hops and a finite-difference check of the gradient), `small_cells.rs`, `moving_uavs.rs`,
//! `clustering.rs`, `capacity.rs`, and `export_mdp.rs` (the peer comparison in `bench/`).
//!
//! # Choosing the numbers
//!
//! * **β** sets the exploration temperature in units of cost: the soft value is below the
//!   hard one by at most `(γ/β) log|A|` per step (plus the transition entropy), so β ≫
//!   `log|A| / (cost scale)` is "nearly hard" and β ≪ that is "nearly uniform". Costs of
//!   order 1 to 100 (squared distances on a 10 × 10 square) want β from about 1e-2 to 1e3.
//!   To compare with a classical solver, β of 1e8–1e9 makes the difference ~1e-8.
//! * **τ** ([`anneal::AnnealSettings::growth`]): 1.1–1.5 follows phase transitions closely
//!   (more β steps, each cheap thanks to warm starts); 2 is faster but can skip a split.
//!   Start `beta_min` below the first phase transition (≈ `1 / (2 · largest variance)` for
//!   squared distances) and end `beta_max` where the hard cost no longer changes.
//! * **K** ([`dynamics::ControlLaw::Tracking`]): `‖F‖` decays like `e^{-Kt}`; `K Δt` well
//!   below 1 for fixed steps. The default 10 suits the bundled Δt = 0.01.
//! * **K0** ([`dynamics::ControlLaw::Lyapunov`]): the decrease rate `d𝒱/dt ≤ -K0 FᵀF`; a
//!   larger K0 converges faster but makes the closed loop stiffer. 1 is a sane default.
//! * **time step**: the closed loop is stiff. Prefer [`dynamics::Integrator::Adaptive`] (error
//!   control plus a check that `𝒱` does not rise); a fixed Euler step of 0.01 with K0 = 1
//!   already chatters on the 40-user UAV model, 1e-4 does not. With a speed limit use a
//!   fixed-step integrator (the saturated law switches direction as `F` crosses 0).
//!
//! # Failure modes and what to do
//!
//! * **Divergence at small β with γ = 1** ([`Error::Divergence`]): with relay cycles the path
//!   entropy beats the cost and `V → -∞`. Raise β above the critical value, or use γ < 1
//!   (e.g. [`models::relay::RelayNetwork::with_discount`]); annealing raises its starting β
//!   on its own and says so in [`anneal::AnnealResult::notes`]. Coincident relays close
//!   zero-cost cycles that diverge at *every* β: start them apart.
//! * **The law's blow-up** ([`dynamics::Stop::BlowUp`]): when the prescribed motion pushes the
//!   cost up (α > 0) while `F → 0`, `‖u‖ ≈ 2α/‖F‖` grows without bound (e.g. the base flies
//!   away). Set [`dynamics::SimulationSettings::speed_limit`] (this voids the decrease
//!   guarantee, reported in [`dynamics::Simulation::guarantee_voided`]) or start the
//!   manipulable parameters away from a stationary point.
//! * **The law sliding** (a flagged [`dynamics::Stop::BlowUp`] after
//!   [`dynamics::SimulationSettings::max_steps`] steps): when the manipulable parameters track
//!   moving ones exactly (e.g. a facility following a walking blob), α flips sign around 0 as
//!   `F ≈ 0` and adaptive steps shrink to ~1e-7. Use a fixed-step integrator there.
//! * **Capacity infeasibility** ([`Error::InfeasibleConstraints`],
//!   [`Error::NearlyInfeasibleConstraints`]): the total capacity is below the demand that must
//!   flow, or no strictly feasible policy exists. The error names the constraints: raise them
//!   or allow more routes (e.g. a direct hop to the base).
//! * **Slow or stalled solves** ([`Error::NotConverged`], [`Error::ConicSolver`]): value
//!   iteration at γ near 1 needs `O(1/(1-γ))` sweeps, use policy iteration; a Clarabel stall on
//!   the capacity program is avoided by the default [`capacity::PolicyRoute::Fast`] route.
//! * **Hard policies that cycle** ([`Error::HardPolicyCycles`]): with γ = 1 the arg-min policy
//!   may loop forever on a zero-cost cycle; raise β or break the cycle.
// `!(x <= y)` is used on purpose throughout: it is also true when x is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
#![warn(missing_docs)]
mod macros;

pub mod anneal;
pub mod capacity;
pub mod dynamics;
mod engine;
mod error;
pub mod format;
mod gradient;
pub mod hard;
pub mod model;
pub mod models;
pub mod render;
pub mod soft;
mod solver;

pub use anneal::{AnnealResult, AnnealSettings, Annealer};
pub use capacity::{
    ConstrainedSettings, ConstrainedSolution, ConstrainedSolver, Constraint, PolicySettings,
};
pub use dynamics::{Simulation, SimulationSettings, Simulator};
pub use error::{DivergenceCause, Error, ErrorCategory, Result, Subjects};
pub use gradient::hessian;
pub use hard::{solve_hard, HardEvaluation, HardSettings, HardSolution, HardSolver};
pub use model::{CompiledModel, CostGradient, Owner, ParaSdm, Parameters, Role};
pub use soft::{Decomposition, FixedPoint, SoftSettings, SoftSolution, SoftSolver};
pub use solver::FixedPointSolver;
