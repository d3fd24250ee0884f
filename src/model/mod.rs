//! The [`ParaSdm`] trait: what a user implements to describe a model; its [`Parameters`] (a
//! block per state, per action and per named environment block, each with a [`Role`]); and
//! the [`CompiledModel`] the solvers read it through.

pub(crate) mod compiled;
pub(crate) mod distances;
pub mod exclusion;
mod forward;
pub mod geometry;
pub(crate) mod params;

pub use compiled::CompiledModel;
pub use exclusion::{Exclusion, ExclusionConstraint, Zone};
pub use params::{CostGradient, Owner, Parameters, Role};

/// The factor `f_k` of successor `next` in the row products
/// [`ParaSdm::transition_gradient_row`] and [`ParaSdm::transition_hessian_row`] are given
/// (0 if `next` is not listed).
pub(crate) fn factor_of(successors: &[usize], factors: &[f64], next: usize) -> f64 {
    successors
        .iter()
        .position(|&t| t == next)
        .map_or(0.0, |i| factors[i])
}

/// A parameterized sequential decision-making problem (docs/math.md §1).
///
/// States are `0..num_states()`, actions `0..num_actions()`. The engine reads the structure
/// (admissible actions, successor sets) once, when it [compiles](crate::CompiledModel::new)
/// the model, and re-evaluates [`cost`](Self::cost) (and the probabilities of
/// [parameter-dependent rows](Self::transitions_depend_on_parameters)) only when the
/// parameters change.
///
/// A three-state chain `0 → 1 → 2 (terminal)` with unit costs:
///
/// ```
/// use parasdm::{CostGradient, ParaSdm, Parameters};
///
/// struct Chain;
/// impl ParaSdm for Chain {
///     fn num_states(&self) -> usize { 3 }
///     fn num_actions(&self) -> usize { 1 }
///     fn discount(&self) -> f64 { 1.0 }
///     fn is_terminal(&self, s: usize) -> bool { s == 2 }
///     fn admissible_actions(&self, _s: usize, out: &mut Vec<usize>) { out.push(0) }
///     fn transitions(&self, s: usize, _a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
///         out.push((s + 1, 1.0))
///     }
///     fn cost(&self, _s: usize, _a: usize, _next: usize, _p: &Parameters) -> f64 { 1.0 }
///     fn cost_gradient(&self, _s: usize, _a: usize, _n: usize, _p: &Parameters, _g: &mut CostGradient) {}
/// }
///
/// let solution = parasdm::SoftSolver::new(&Chain, 1.0, Default::default())?.solve()?.clone();
/// assert!((solution.fixed_point.values[0] - 2.0).abs() < 1e-9);
/// # Ok::<(), parasdm::Error>(())
/// ```
pub trait ParaSdm {
    /// Number of states `N`.
    fn num_states(&self) -> usize;

    /// Number of actions `M`.
    fn num_actions(&self) -> usize;

    /// Discount factor `0 < γ ≤ 1`.
    fn discount(&self) -> f64;

    /// Whether `s` is a cost-free terminal state δ: `V(δ) = 0`, nothing leaves it.
    fn is_terminal(&self, s: usize) -> bool;

    /// Pushes the admissible actions `A(s)` of a non-terminal state onto `out` (given empty).
    fn admissible_actions(&self, s: usize, out: &mut Vec<usize>);

    /// Pushes the successors `(s', p(s'|s,a; θ))` of an admissible pair onto `out` (given
    /// empty). Each row must sum to one.
    ///
    /// The engine reads every row once, at the parameters of
    /// [`parameters`](Self::parameters), and fixes its successors then (entries with `p = 0`
    /// are dropped, except in rows that
    /// [depend on the parameters](Self::transitions_depend_on_parameters)). A
    /// parameter-dependent row is read again whenever θ moves; it must list successors of its
    /// compiled row only, and stay on the simplex (docs/math.md §9).
    fn transitions(&self, s: usize, a: usize, params: &Parameters, out: &mut Vec<(usize, f64)>);

    /// Whether the row `(s, a)`'s probabilities depend on θ (the paper's Ξ). Default: `false`
    /// (read once). A `true` row is refreshed when the parameters move, and its
    /// [`transition_gradient`](Self::transition_gradient) enters every first-order gradient.
    fn transitions_depend_on_parameters(&self, s: usize, a: usize) -> bool {
        let _ = (s, a);
        false
    }

    /// Adds `∂p(s'|s,a; θ)/∂θ` to `grad` (through [`CostGradient::add_zeta`],
    /// [`CostGradient::add_eta`], [`CostGradient::add_environment`], …), for a successor
    /// `next` of a row that [depends on the parameters](Self::transitions_depend_on_parameters).
    /// Summed over a row's successors the derivatives vanish (`Σ_s' p = 1` for every θ).
    /// Default: nothing (the probabilities are taken as constant).
    fn transition_gradient(
        &self,
        s: usize,
        a: usize,
        next: usize,
        params: &Parameters,
        grad: &mut CostGradient,
    ) {
        let _ = (s, a, next, params, grad);
    }

    /// Adds the row's vector-Jacobian product `Σ_k factors[k] ∂p(successors[k]|s,a; θ)/∂θ`
    /// to `grad`, for a row that [depends on the parameters](Self::transitions_depend_on_parameters);
    /// `successors` are the row's compiled successors (distinct), `factors` one weight per
    /// successor. This is the form every first-order gradient asks for (docs/math.md §9).
    ///
    /// Default: one [`transition_gradient`](Self::transition_gradient) per successor, its
    /// weight scaled by the factor. A model whose row probabilities share work (a softmax, a
    /// normalisation) overrides it to take the whole row at once: for
    /// `p_k = e^{ℓ_k} / Σ_i e^{ℓ_i}` the product is `Σ_k p_k (f_k - Σ_i p_i f_i) ∂ℓ_k/∂θ`,
    /// linear in the row's length where the per-successor form is quadratic.
    fn transition_gradient_row(
        &self,
        s: usize,
        a: usize,
        successors: &[usize],
        factors: &[f64],
        params: &Parameters,
        grad: &mut CostGradient,
    ) {
        let weight = grad.weight();
        for (&next, &factor) in successors.iter().zip(factors) {
            grad.set_weight(weight * factor);
            self.transition_gradient(s, a, next, params, grad);
        }
        grad.set_weight(weight);
    }

    /// Adds the directional derivative of the row's vector-Jacobian product along `direction`
    /// (laid out like `params`), with the factors held fixed,
    ///
    /// $$\sum_k f_k\,\Big(\frac{\partial^2 p(s'_k|s,a;\theta)}{\partial\theta^2}\Big)\,d,$$
    ///
    /// to `grad` and returns `true`; or returns `false` without touching `grad` (the
    /// default). Hessian-vector products of `𝒱` for a row that
    /// [depends on the parameters](Self::transitions_depend_on_parameters) need it
    /// ([`gradient::hessian`](crate::gradient::hessian), docs/math.md §9). Where a row returns
    /// `false` the engine takes, for the whole product, central differences of
    /// [`transition_gradient_row`](Self::transition_gradient_row) along the direction (the same
    /// factors, θ ± h d̂: cheap and local, two row products per row, reported as
    /// [`CurvatureRoute::CentralDifferences`](crate::gradient::hessian::CurvatureRoute)).
    #[allow(clippy::too_many_arguments)]
    fn transition_hessian_row(
        &self,
        s: usize,
        a: usize,
        successors: &[usize],
        factors: &[f64],
        params: &Parameters,
        direction: &[f64],
        grad: &mut CostGradient,
    ) -> bool {
        let _ = (s, a, successors, factors, params, direction, grad);
        false
    }

    /// Layout, roles and initial values of the parameters. Default: none.
    fn parameters(&self) -> Parameters {
        Parameters::none(self.num_states(), self.num_actions())
    }

    /// Transition cost `c(s, a, s'; ζ, η)`.
    fn cost(&self, s: usize, a: usize, next: usize, params: &Parameters) -> f64;

    /// Adds `∂c(s, a, s'; ζ, η)/∂θ` to `grad` through [`CostGradient::add_zeta`] and
    /// [`CostGradient::add_eta`], one call per block the cost depends on. A model without
    /// prescribed or manipulable parameters leaves this empty.
    fn cost_gradient(
        &self,
        s: usize,
        a: usize,
        next: usize,
        params: &Parameters,
        grad: &mut CostGradient,
    );

    /// Adds the cost's second derivative along `direction` (laid out like `params`),
    /// `(∂²c(s, a, s'; ζ, η)/∂θ²) d`, to `out` through [`CostGradient::add_zeta`],
    /// [`CostGradient::add_eta`] or [`CostGradient::add_squared_distance_curvature`], and
    /// returns `true`; or returns `false` without touching `out` (the default). Hessian-vector
    /// products of `𝒱` ([`gradient::hessian`](crate::gradient::hessian), docs/math.md §8) need
    /// it; when a transition returns `false` the engine uses, for the whole product:
    ///
    /// 1. the [`squared_distance_terms`](Self::squared_distance_terms) of every transition, if
    ///    each one declares them: exact on the components of manipulable blocks for every
    ///    direction, and everywhere for directions that move manipulable blocks only (the
    ///    rest `c₀` of the cost is free of manipulable parameters, so its curvature lies in the
    ///    other components, where it is unknown);
    /// 2. otherwise (or for a full product along a direction that moves prescribed or fixed
    ///    blocks of such a model) central differences of [`cost_gradient`](Self::cost_gradient)
    ///    along the direction, see [`CurvatureRoute`](crate::gradient::hessian::CurvatureRoute).
    fn cost_hessian_vector(
        &self,
        s: usize,
        a: usize,
        next: usize,
        params: &Parameters,
        direction: &[f64],
        out: &mut CostGradient,
    ) -> bool {
        let _ = (s, a, next, params, direction, out);
        false
    }

    /// Writes the prescribed velocities `θ̇ = [φ₁; ψ₁](ζ, η, t)` into `velocity` (zeroed, laid
    /// out like `params`); only components of [`Role::Prescribed`]
    /// blocks are read. Default: nothing moves.
    fn prescribed_velocity(&self, params: &Parameters, t: f64, velocity: &mut [f64]) {
        let _ = (params, t, velocity);
    }

    /// If the cost is `c(s,a,s') = c₀(s,a,s') + Σ_i w_i ‖θ_{A_i} - θ_{B_i}‖²` with `c₀` free of
    /// manipulable parameters, pushes the terms `(A_i, B_i, w_i)` onto `out` and returns `true`.
    /// Annealing then moves manipulable blocks by the exact weighted-centroid update instead
    /// of gradient steps. Default: `false` (no such structure is claimed).
    fn squared_distance_terms(
        &self,
        s: usize,
        a: usize,
        next: usize,
        out: &mut Vec<(Owner, Owner, f64)>,
    ) -> bool {
        let _ = (s, a, next, out);
        false
    }

    /// Whether the rest `c₀` of every cost beyond its
    /// [`squared_distance_terms`](Self::squared_distance_terms) is a constant, free of every
    /// parameter (not only of the manipulable ones), so that the cost's gradient is that of
    /// its terms alone, `2 w_i (θ_{A_i} - θ_{B_i})` on block `A_i` and its negative on `B_i`.
    /// The engine then computes the gradient's cost part, and the costs after any move of θ,
    /// from the compiled terms in one pass over flat arrays instead of one
    /// [`cost_gradient`](Self::cost_gradient) and one [`cost`](Self::cost) call per
    /// transition. Read only when every transition declares its terms; checked once per
    /// compiled model at a perturbed θ (a rest that moves is an [`Error::InvalidModel`]).
    /// Default: `false`.
    ///
    /// [`Error::InvalidModel`]: crate::Error::InvalidModel
    fn squared_distance_rest_is_constant(&self) -> bool {
        false
    }

    /// Weight `ρ_s ≥ 0` of state `s` in the Lyapunov function `𝒱 = Σ_s ρ_s V*(s)`. Default 1.
    fn state_weight(&self, s: usize) -> f64 {
        let _ = s;
        1.0
    }
}
