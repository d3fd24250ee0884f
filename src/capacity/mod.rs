//! Capacity-constrained policies (docs/math.md §7).
//!
//! A capacity `c_r` on a state `r` limits its expected one-step inflow, and general rows
//! bound any linear function of the policy:
//!
//! $$\sum_{s,a} p(r|s,a)\,\mu(a|s) \le c_r, \qquad \sum_{s,a} w(s,a)\,\mu(a|s) \le b .$$
//!
//! Write every constraint as `Σ_{s,a} g_j(s,a) μ(a|s) ≤ b_j` ([`Constraint`]).
//!
//! # The constrained policy at given Λ
//!
//! [`ConstrainedPolicySolver`] solves the convex program
//!
//! $$\min_\mu\ \sum_{s,a}\mu(a|s)\Lambda(s,a) + \frac\gamma\beta\sum_{s,a}\mu(a|s)\log\mu(a|s)
//! \quad\text{s.t.}\quad \textstyle\sum_a\mu(a|s)=1,\ \mu\ge0,\ \sum g_j\mu\le b_j .$$
//!
//! Its optimum has the Gibbs form with shifted costs,
//! `μ(a|s) ∝ exp(-(β/γ)(Λ(s,a) + Σ_j λ_j g_j(s,a)))`, with prices `λ_j ≥ 0` and complementary
//! slackness `λ_j (Σ g_j μ - b_j) = 0`. Only *coupled* states (two or more actions, a row in
//! some constraint) enter the program; the others keep the plain Gibbs policy. Before
//! solving, every shifted cost is reduced per state, `a(s,a) = (Λ(s,a) - min_a Λ(s,·))/τ`
//! with `τ = γ/β`, and every constraint row is scaled to unit largest coefficient, so both
//! routes see O(1)…O(β) numbers and no exponent is positive. Two routes:
//!
//! * [`PolicyRoute::Fast`]: projected Newton on the concave dual over the few prices,
//!   `φ(u) = -Σ_s log Σ_a exp(-a(s,a) - (G̃ᵀu)(s,a)) - uᵀh̃` (scaled prices `u = λσ/τ`), with
//!   an Armijo backtracking line search. Warm-started from the last prices (rescaled when β
//!   changes); a cold start at large β, where `φ` is almost piecewise linear and Newton
//!   steps are poor, anneals instead: stages at `τ f` with `f` falling tenfold per stage
//!   from `max a / 30` to 1, each warm-starting the next;
//! * [`PolicyRoute::Clarabel`]: the exponential-cone program (`t ≥ μ log μ ⟺
//!   (-t, μ, 1) ∈ K_exp`, simplex rows in the zero cone, constraints in the nonnegative
//!   cone), whose multipliers are the prices. An interior-point μ is accurate only to about
//!   the square root of the duality gap at large β, so by default its prices are *polished*
//!   by the same dual Newton method ([`PolicySettings::polish`]); with the polish off the
//!   raw Clarabel μ is returned. A stall (`InsufficientProgress`, `NumericalError`,
//!   `MaxIterations`) is [`Error::ConicSolver`](crate::Error::ConicSolver), naming the status
//!   and the problem size.
//!
//! # Feasibility
//!
//! Whether some policy satisfies the constraints does not depend on Λ, so it is checked once,
//! when the solver is built: first the cheap bounds (each row's least achievable load
//! `Σ_s min_a g_j(s,a)`, and the least total inflow into the capacity states against the
//! total capacity), then the LP `max m s.t. Σ_a μ = 1, μ ≥ 0, G̃μ + m ≤ h̃`. A negative
//! margin is [`Error::InfeasibleConstraints`](crate::Error::InfeasibleConstraints); a margin
//! below [`PolicySettings::min_margin`] (no strictly feasible policy, unbounded prices) is
//! [`Error::NearlyInfeasibleConstraints`](crate::Error::NearlyInfeasibleConstraints). Both
//! name the constraints involved.
//!
//! # The constrained fixed point
//!
//! [`ConstrainedSolver`] iterates `Λ(V_k) → μ_k (constrained) → F(V_k) = V_{μ_k}` from
//! `(I - γP_{μ_k}) V_{μ_k} = r_{μ_k}` until `‖F(V_k) - V_k‖_∞ ≤ tolerance`, from the
//! unconstrained soft fixed point, with the prices warm-started. Unlike unconstrained soft
//! policy iteration this map is not a Newton step: the coupled improvement can make it
//! oscillate (slowly, or without converging) along a dominant mode, so the update is an
//! Anderson(1) secant step `V ← (1-θ)F(V_k) + θF(V_{k-1})`, `θ` minimising
//! `‖(1-θ)g_k + θg_{k-1}‖₂` with `g = F(V) - V` (a damped plain step after a blow-up; a
//! stalled secant restarts from the start with plain steps `V ← V + g/2`). The returned
//! values are `F(V_k)`, the exact value of the returned policy.
//!
//! # Gradient: the envelope argument does not hold exactly
//!
//! At the fixed point `V = T_μ V`, `μ = argmin_{μ∈C} Σ_s (T_μ V)(s)`. Differentiating,
//! `(I - γP_μ) dV = b_θ dθ + Σ_s Σ_a ∂_{μ(a|s)}(T_μV)(s) dμ(a|s)`, and stationarity gives
//! `∂_{μ(a|s)}(T_μ V)(s) = -q(s,a) - ν_s` with the price shift `q = Σ_j λ_j g_j` and `ν_s`
//! the simplex multiplier (which drops out since `Σ_a dμ(a|s) = 0`). So
//!
//! $$\frac{d\mathcal V}{d\theta} = \underbrace{\textstyle\sum_s w(s)\, b_\theta(s)}_{\text{envelope}}
//! \;-\; \sum_s w(s)\sum_a q(s,a)\,\frac{d\mu(a|s)}{d\theta},\qquad (I-\gamma P_\mu)^\top w = \rho .$$
//!
//! Along the active constraints `Σ_{s,a} g_j dμ = 0`, so the correction vanishes when the
//! occupancy `w` is constant over the coupled states (e.g. users with equal weights that
//! nothing flows into), but not in general. [`ConstrainedSolver::gradient`] therefore uses
//! the exact implicit derivative: with `K = (1/τ) diag_s(diag μ_s - μ_s μ_sᵀ)` (the Gibbs
//! Jacobian), `E` the row-to-successor transition matrix, `G_A` the active rows and
//! `dμ = -K(B dθ + γE dV + G_Aᵀ dλ_A)`, the fixed point and `G_A dμ = 0` give the bordered
//! system
//!
//! $$\begin{pmatrix} I - \gamma\sum_r \omega_r E_r & -S\,\mathrm{diag}(q) K G_A^\top \\
//!   -\gamma G_A K E & -G_A K G_A^\top\end{pmatrix}
//!   \begin{pmatrix} dV \\ d\lambda_A\end{pmatrix} =
//!   \begin{pmatrix} S(\mathrm{diag}\,\mu + \mathrm{diag}(q) K) \\ G_A K\end{pmatrix} B\,d\theta,
//! \qquad \omega = \mu + Kq,$$
//!
//! (`S` sums rows into their state, `B` stacks `Σ_{s'} p ∂c/∂θ` per row), solved by its
//! adjoint: `|A| + 1` transposed solves with the sparse block (the same pattern as
//! `I - γP_μ`, assembled by the policy evaluator) and a dense `|A| × |A|` Schur complement.
//! It assumes strict complementarity (every active price positive); tests check it against
//! central finite differences of `𝒱`.

mod conic;
mod constraints;
mod dual;
mod fixed_point;
mod policy;

pub use constraints::{Constraint, LinearTerm};
pub use fixed_point::{ConstrainedSettings, ConstrainedSolution, ConstrainedSolver};
pub use policy::{
    ConstrainedPolicy, ConstrainedPolicySolver, PolicyRoute, PolicySettings, PolicyStatus,
};
