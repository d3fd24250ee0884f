//! Second-order sensitivities of `𝒱 = Σ_s ρ_s V*(s)` at the soft fixed point (docs/math.md §8).
//!
//! The adjoint gradient (docs/math.md §3, §9) is `∂𝒱/∂θ = Σ_{s,a} w(s) μ(a|s) g(s,a)` with
//! `(I - γP_μ)ᵀ w = ρ` and `g(s,a) = ∂Λ(s,a)/∂θ` at fixed `V`:
//! `g = Σ_{s'} [p ∂c + ∂p (c + (γ/β) log p + γ V(s'))]` (the `∂p` part only for the rows that
//! [depend on the parameters](crate::ParaSdm::transitions_depend_on_parameters)).
//! Differentiating it along a direction `d` in θ-space (forward over adjoint) gives the
//! Hessian-vector product in two linear solves with the same matrix `I - γP_μ`:
//!
//! 1. forward: the change of the values, `(I - γP_μ) V̇ = Σ_a μ(a|s) g(s,a)·d`;
//! 2. the change of the Gibbs policy `μ ∝ exp(-(β/γ) Λ)`:
//!    `Λ̇(s,a) = g(s,a)·d + γ Σ_{s'} p(s'|s,a) V̇(s')` and
//!    `μ̇(a|s) = -(β/γ) μ(a|s) (Λ̇(s,a) - Σ_{a'} μ(a'|s) Λ̇(s,a'))`;
//! 3. adjoint: the change of the occupancy, `(I - γP_μ)ᵀ ẇ = γ Ṗ_μᵀ w` with
//!    `Ṗ_μ(s,s') = Σ_a μ̇(a|s) p(s'|s,a) + μ(a|s) ṗ(s'|s,a)`, `ṗ = ∂p·d`;
//! 4. assembly, with `ġ(s,a)` the change of `g` along `d` (θ and `V` moving):
//!
//! $$(\nabla^2\mathcal V)\,d = \sum_{s,a}\big[\dot w(s)\,\mu(a|s) + w(s)\,\dot\mu(a|s)\big]
//!   \,g(s,a) + w(s)\,\mu(a|s)\,\dot g(s,a),$$
//!
//! $$\dot g = \sum_{s'} \Big[p\,(\partial^2 c\,d) + \dot p\,\partial c
//!   + \partial p\,\Big(\dot c + \frac{\gamma}{\beta}\frac{\dot p}{p} + \gamma\dot V(s')\Big)
//!   + (\partial^2 p\,d)\Big(c + \frac{\gamma}{\beta}\log p + \gamma V(s')\Big)\Big].$$
//!
//! `ġ` needs the cost's own curvature along `d`
//! ([`ParaSdm::cost_hessian_vector`](crate::ParaSdm::cost_hessian_vector)) and, for rows that
//! depend on θ, the second derivative of their probabilities contracted with the factors
//! ([`ParaSdm::transition_hessian_row`](crate::ParaSdm::transition_hessian_row)); where a
//! model supplies neither, see [`CurvatureRoute`]. The other terms come from the per-entry
//! `∂c` and `∂p` of the dependent rows, read once when the operator is built.
//!
//! [`SoftSolver::hessian`] assembles and factors `I - γP_μ` once; every product of the
//! [`Hessian`] it returns re-uses that factorisation.
//! For the tracking law (docs/math.md §8), with θ₂ the manipulable and θ₁ the prescribed
//! components, it gives the dense block `H = ∂²𝒱/∂θ₂²` ([`Hessian::manipulable_block`]), the
//! mixed product `M κ = (∂²𝒱/∂θ₂∂θ₁) κ` ([`Hessian::mixed_product`]) and conjugate gradients
//! on `(H + λI) x = b` by products ([`Hessian::solve_manipulable`]).
//!
//! These are derivatives of the unconstrained soft fixed point of [`SoftSolver`]; the
//! capacity-constrained policies of [`crate::capacity`] are not covered.

use crate::error::{at_least_one, positive_finite, Error, Result};
use crate::macros::setters;
use crate::model::compiled::{CompiledModel, Curvature};
use crate::model::params::{CostGradient, Owner, Parameters, Role};
use crate::soft::{linear_tolerance, FixedPoint, SoftSolver};
use faer::linalg::solvers::Solve;
use faer::{Mat, Side};

use super::{check_direction, occupancy_gradient, transition_terms};

/// Step of the central differences of the cost gradient, in units of `max(1, ‖θ‖_∞)`, for a
/// direction scaled to `‖d‖_∞ = 1`: about `ε^{1/3}`, which balances the truncation error
/// `O(h²)` against the rounding error `O(ε/h)` (both about 1e-11 relative).
pub const CURVATURE_STEP: f64 = 6e-6;

/// Rows whose policy weight `μ(a|s)` is at most this are left out of the batch of
/// [`Hessian::manipulable_block_and_mixed`]: every term a row adds is proportional to its
/// weight, so theirs lie some 10 orders of magnitude below the linear solves' tolerance (at
/// β = 10 most of a user's 21 routes have `μ < 10⁻⁴⁰`).
pub const NEGLIGIBLE_WEIGHT: f64 = 1e-20;

/// How the cost's curvature `Σ w μ (∂²c̄) d` of the last product was obtained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CurvatureRoute {
    /// From the model's [`cost_hessian_vector`](crate::ParaSdm::cost_hessian_vector) or its
    /// [`squared_distance_terms`](crate::ParaSdm::squared_distance_terms), and (for rows that
    /// depend on θ) its [`transition_hessian_row`](crate::ParaSdm::transition_hessian_row),
    /// exactly.
    Exact,
    /// By central differences of [`cost_gradient`](crate::ParaSdm::cost_gradient),
    /// `(∇c(θ + h d̂) - ∇c(θ - h d̂)) / 2h` with `d̂ = d/‖d‖_∞` and `h` =
    /// [`CURVATURE_STEP`]` · max(1, ‖θ‖_∞)` (reported as `step`): some transition supplies
    /// neither, or the product asked for includes components (of prescribed or fixed blocks,
    /// along a direction that moves them) where squared-distance terms leave the rest of the
    /// cost's curvature unknown. Or, where some parameter-dependent row supplies no
    /// [`transition_hessian_row`](crate::ParaSdm::transition_hessian_row), the same central
    /// differences of every dependent row's
    /// [`transition_gradient_row`](crate::ParaSdm::transition_gradient_row) (its factors held
    /// fixed): local, two row products per row, no solve.
    CentralDifferences {
        /// The displacement `h` of θ in the max norm.
        step: f64,
    },
}

impl CurvatureRoute {
    /// The less exact of two routes (the larger step).
    fn worst(self, other: Self) -> Self {
        match (self, other) {
            (Self::Exact, r) | (r, Self::Exact) => r,
            (Self::CentralDifferences { step: a }, Self::CentralDifferences { step: b }) => {
                Self::CentralDifferences { step: a.max(b) }
            }
        }
    }
}

/// The dense Hessian block `H = ∂²𝒱/∂θ₂²` over the manipulable components, from
/// [`Hessian::manipulable_block`].
#[derive(Debug, Clone)]
pub struct DenseHessian {
    /// `H`, symmetrised: `(H + Hᵀ)/2` of the products `H e_j`. Rows and columns follow
    /// [`components`](Self::components).
    pub matrix: Mat<f64>,
    /// The θ index of each row and column (the manipulable components, in θ order).
    pub components: Vec<usize>,
    /// `max_ij |H_ij - H_ji| / max_ij |H_ij|` of the products before symmetrising (0 in
    /// exact arithmetic; the linear solves' and rounding errors show here).
    pub asymmetry: f64,
    /// How the cost curvature was obtained (the least exact over the columns).
    pub route: CurvatureRoute,
}

impl DenseHessian {
    /// Solves `(H + λI) x = rhs` by a dense Cholesky factorisation, `λ = shift ≥ 0`.
    ///
    /// Fails with [`Error::NotPositiveDefinite`] if `H + λI` is not positive definite.
    pub fn solve(&self, rhs: &[f64], shift: f64) -> Result<Vec<f64>> {
        let n = self.components.len();
        check_block_system(rhs, n, shift)?;
        let shifted = Mat::from_fn(n, n, |i, j| {
            self.matrix[(i, j)] + if i == j { shift } else { 0.0 }
        });
        let llt = shifted
            .llt(Side::Lower)
            .map_err(|e| Error::NotPositiveDefinite {
                components: n,
                shift,
                reason: format!("the Cholesky factorisation failed ({e:?})"),
            })?;
        let x = llt.solve(Mat::from_fn(n, 1, |i, _| rhs[i]));
        Ok((0..n).map(|i| x[(i, 0)]).collect())
    }
}

/// `H` (unsymmetrised) and, if asked for, `Mκ`, from one batch of products.
type BlockAndMixed = (Mat<f64>, Option<Vec<f64>>);

/// Settings of [`Hessian::solve_manipulable`] (conjugate gradients).
///
/// ```
/// let settings = parasdm::hessian::CgSettings::default().tolerance(1e-12);
/// assert!(settings.validate().is_ok());
/// assert!(settings.max_iterations(0).validate().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct CgSettings {
    /// Stop when `‖b - (H + λI) x‖₂ ≤ tolerance · ‖b‖₂` (recurrence residual).
    pub tolerance: f64,
    /// Cap on iterations (one Hessian-vector product each).
    pub max_iterations: usize,
}

impl Default for CgSettings {
    fn default() -> Self {
        Self {
            tolerance: 1e-10,
            max_iterations: 1000,
        }
    }
}

setters!(CgSettings {
    tolerance: f64,
    max_iterations: usize,
});

impl CgSettings {
    /// Checks every setting: a positive finite tolerance and at least one iteration.
    pub fn validate(&self) -> Result<()> {
        positive_finite("tolerance", self.tolerance)?;
        at_least_one("max_iterations", self.max_iterations)
    }
}

/// The result of [`Hessian::solve_manipulable`].
#[derive(Debug, Clone, PartialEq)]
pub struct CgSolution {
    /// `x` with `(H + λI) x ≈ b`, over the manipulable components.
    pub solution: Vec<f64>,
    /// Iterations (Hessian-vector products) performed.
    pub iterations: usize,
    /// Final `‖b - (H + λI) x‖₂ / ‖b‖₂` (recurrence residual; 0 for `b = 0`).
    pub residual: f64,
}

/// Sparse vectors over θ, one per row or entry: vector `i` is the pairs
/// `(θ, value)` `start[i]..start[i + 1]`, sorted by component, repeats summed.
struct SparseVectors {
    start: Vec<usize>,
    entries: Vec<(usize, f64)>,
}

/// The sparse gradients `g(s,a) = ∂Λ(s,a)/∂θ` (at fixed `V`) of every row the policy takes
/// (with a weight above [`NEGLIGIBLE_WEIGHT`]; the others' terms are that many orders of
/// magnitude smaller): read from the model once, when the operator is built, so that steps 1
/// and 4 of a product are a sparse product and a sparse transposed product.
type RowGradients = SparseVectors;

impl SparseVectors {
    fn empty() -> Self {
        Self {
            start: vec![0],
            entries: Vec::new(),
        }
    }

    /// Closes the vector recorded since the last one (`pairs` are all the entries).
    fn close(start: &mut Vec<usize>, pairs: &mut Vec<(usize, f64)>) {
        merge_repeats(pairs, start[start.len() - 1]);
        start.push(pairs.len());
    }

    /// `g(s,a)` of every row, [`RowGradients`].
    fn row_gradients(model: &CompiledModel, point: &FixedPoint) -> Result<Self> {
        let Self {
            mut start,
            mut entries,
        } = Self::empty();
        let mut sink = CostGradient::record(model.parameters(), &mut entries);
        model.for_each_bellman_gradient(
            &mut sink,
            |r| {
                if point.policy[r] > NEGLIGIBLE_WEIGHT {
                    1.0
                } else {
                    0.0
                }
            },
            |_, sink| {
                if let Some(pairs) = sink.recorded() {
                    Self::close(&mut start, pairs);
                }
            },
            transition_terms(model, point),
        )?;
        Ok(Self { start, entries })
    }

    fn row(&self, r: usize) -> &[(usize, f64)] {
        &self.entries[self.start[r]..self.start[r + 1]]
    }

    /// `v_r·x`.
    fn dot(&self, r: usize, x: &[f64]) -> f64 {
        self.row(r).iter().map(|&(c, g)| g * x[c]).sum()
    }

    /// `out += weight v_r`.
    fn add_scaled(&self, r: usize, weight: f64, out: &mut [f64]) {
        for &(c, g) in self.row(r) {
            out[c] += weight * g;
        }
    }
}

/// The per-entry `∂c(s,a,s')/∂θ` and `∂p(s'|s,a)/∂θ` of the parameter-dependent rows the
/// policy takes (weight above [`NEGLIGIBLE_WEIGHT`]), read once when the operator is built:
/// the terms `ṗ ∂c + ∂p (ċ + (γ/β) ṗ/p + γ V̇)` of `ġ` and the `μ ṗ` of `Ṗ_μ` (module docs).
struct DependentEntries {
    /// The rows, ascending.
    rows: Vec<usize>,
    /// The entries of `rows[i]` are items `first[i]..first[i + 1]`, in the compiled order.
    first: Vec<usize>,
    cost: SparseVectors,
    prob: SparseVectors,
}

impl DependentEntries {
    /// `∂p_k` as the row's [`transition_gradient_row`](crate::ParaSdm::transition_gradient_row)
    /// with the factor 1 on entry `k` and 0 on the others (a model may override the row form
    /// only).
    fn new(model: &CompiledModel, policy: &[f64]) -> Result<Self> {
        let rows: Vec<usize> = (0..model.num_rows())
            .filter(|&r| model.row_depends_on_parameters(r) && policy[r] > NEGLIGIBLE_WEIGHT)
            .collect();
        let (mut cost, mut prob) = (SparseVectors::empty(), SparseVectors::empty());
        let mut first = vec![0];
        let layout = model.parameters();
        let (mut successors, mut factors) = (Vec::new(), Vec::new());
        for &r in &rows {
            let (s, a) = (model.row_state(r), model.row_action(r));
            successors.clear();
            successors.extend(model.entries(r).map(|k| model.successor(k)));
            for (i, &next) in successors.iter().enumerate() {
                let mut sink = CostGradient::record(layout, &mut cost.entries);
                model.model().cost_gradient(s, a, next, layout, &mut sink);
                let cost_fault = sink.take_fault();
                factors.clear();
                factors.resize(successors.len(), 0.0);
                factors[i] = 1.0;
                let mut sink = CostGradient::record(layout, &mut prob.entries);
                model.model().transition_gradient_row(
                    s,
                    a,
                    &successors,
                    &factors,
                    layout,
                    &mut sink,
                );
                if let Some(reason) = cost_fault.or_else(|| sink.take_fault()) {
                    return Err(Error::BadGradient {
                        state: s,
                        action: a,
                        next,
                        reason,
                    });
                }
                SparseVectors::close(&mut cost.start, &mut cost.entries);
                SparseVectors::close(&mut prob.start, &mut prob.entries);
            }
            first.push(cost.start.len() - 1);
        }
        Ok(Self {
            rows,
            first,
            cost,
            prob,
        })
    }
}

/// Sorts `pairs[first..]` by component and sums the repeats of each component.
fn merge_repeats(pairs: &mut Vec<(usize, f64)>, first: usize) {
    pairs[first..].sort_unstable_by_key(|&(c, _)| c);
    let mut kept = first;
    for i in first..pairs.len() {
        if kept > first && pairs[kept - 1].0 == pairs[i].0 {
            pairs[kept - 1].1 += pairs[i].1;
        } else {
            pairs[kept] = pairs[i];
            kept += 1;
        }
    }
    pairs.truncate(kept);
}

/// Which components of a product its caller reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Rows {
    All,
    /// The components of manipulable blocks only (the others are left unspecified).
    Manipulable,
}

/// Buffers of one product, allocated once per [`Hessian`].
struct Work {
    /// The direction scaled to `‖d‖_∞ = 1`.
    unit: Vec<f64>,
    /// `∂c̄(s,a)·d` per row.
    slope: Vec<f64>,
    /// `Λ̇` per row, then `μ̇`.
    mu_dot: Vec<f64>,
    rhs: Vec<f64>,
    v_dot: Vec<f64>,
    w_dot: Vec<f64>,
    /// The product.
    out: Vec<f64>,
    /// `Σ w μ (∂²c̄) d`, then with the transitions' `Σ w μ (∂²p d) f`.
    curvature: Vec<f64>,
    /// `Σ w μ (∂²p d) f` of the parameter-dependent rows.
    transition_curvature: Vec<f64>,
    /// The cost gradient at `θ - h d` (central differences).
    backward: Vec<f64>,
    /// `θ ± h d` (central differences).
    probe: Parameters,
    terms: Vec<(Owner, Owner, f64)>,
}

/// The Hessian of `𝒱` with respect to θ at a soft fixed point, as an operator (see the
/// module docs). Holds the solver (whose policy evaluator keeps the factorisation of
/// `I - γP_μ`), the occupancy `w` and the rows' cost gradients `∂c̄(s,a)`; each product costs
/// one forward and one transposed solve with that factorisation, two sparse products with the
/// cost gradients and one pass over the transitions' cost curvature.
pub struct Hessian<'s, 'm> {
    solver: &'s mut SoftSolver<'m>,
    point: FixedPoint,
    occupancy: Vec<f64>,
    row_gradients: RowGradients,
    dependent: DependentEntries,
    manipulable: Vec<usize>,
    prescribed: Vec<usize>,
    /// Whether each θ component belongs to a manipulable block.
    is_manipulable: Vec<bool>,
    route: CurvatureRoute,
    work: Work,
}

impl std::fmt::Debug for Hessian<'_, '_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Hessian")
            .field("beta", &self.point.beta)
            .field("components", &self.is_manipulable.len())
            .field("manipulable", &self.manipulable.len())
            .field("route", &self.route)
            .finish()
    }
}

impl<'m> SoftSolver<'m> {
    /// The Hessian of `𝒱` at the solution: assembles and factors `I - γP_μ` and solves for
    /// the occupancy once; every product of the returned operator re-uses both. Fails with
    /// [`Error::NoSolution`] before a solve.
    ///
    /// One user (prescribed, at `x`) reaches the base (at `z`) directly or through one UAV
    /// (manipulable, at `y`); the product is the derivative of the adjoint gradient:
    ///
    /// ```
    /// use parasdm::models::relay::RelayNetwork;
    /// use parasdm::{SoftSettings, SoftSolver};
    /// let net = RelayNetwork::uav(&[[0.0, 0.0]], vec![None], [4.0, 0.0], None, vec![[2.0, 1.0]])?;
    /// let (beta, settings) = (0.5, SoftSettings::default());
    /// let mut solver = SoftSolver::new(&net, beta, settings)?;
    /// solver.solve()?;
    /// let d = [0.0, 0.0, 0.3, -0.4, 0.0, 0.0]; // move the UAV
    /// let hd = solver.hessian()?.product(&d)?;
    ///
    /// // central difference of the gradient along d
    /// let h = 1e-5;
    /// let mut grad_at = |t: f64| -> parasdm::Result<Vec<f64>> {
    ///     let mut p = solver.model().parameters().clone();
    ///     p.as_mut_slice().iter_mut().zip(&d).for_each(|(x, di)| *x += t * di);
    ///     let mut moved = SoftSolver::new(&net, beta, settings)?;
    ///     moved.set_parameters(&p)?;
    ///     moved.solve()?;
    ///     moved.gradient()
    /// };
    /// let (plus, minus) = (grad_at(h)?, grad_at(-h)?);
    /// for i in 0..d.len() {
    ///     let fd = (plus[i] - minus[i]) / (2.0 * h);
    ///     assert!((hd[i] - fd).abs() <= 1e-6 * (1.0 + fd.abs()));
    /// }
    /// # Ok::<(), parasdm::Error>(())
    /// ```
    pub fn hessian(&mut self) -> Result<Hessian<'_, 'm>> {
        let point = self.solution()?.fixed_point.clone();
        self.hessian_at(&point)
    }

    /// [`hessian`](Self::hessian) at `point`, a fixed point of this solver at its present
    /// parameters and β.
    pub(crate) fn hessian_at(&mut self, point: &FixedPoint) -> Result<Hessian<'_, 'm>> {
        let occupancy = self.occupancy_at(&point.policy, &point.values)?;
        let point = point.clone();
        let model = self.model();
        let row_gradients = RowGradients::row_gradients(model, &point)?;
        let dependent = DependentEntries::new(model, &point.policy)?;
        let layout = model.parameters();
        let (n, rows, p) = (model.num_states(), model.num_rows(), layout.len());
        let manipulable = layout.components_with(Role::Manipulable);
        let prescribed = layout.components_with(Role::Prescribed);
        let mut is_manipulable = vec![false; p];
        manipulable.iter().for_each(|&c| is_manipulable[c] = true);
        let work = Work {
            unit: vec![0.0; p],
            slope: vec![0.0; rows],
            mu_dot: vec![0.0; rows],
            rhs: vec![0.0; n],
            v_dot: vec![0.0; n],
            w_dot: vec![0.0; n],
            out: vec![0.0; p],
            curvature: vec![0.0; p],
            transition_curvature: vec![0.0; p],
            backward: vec![0.0; p],
            probe: layout.clone(),
            terms: Vec::new(),
        };
        Ok(Hessian {
            solver: self,
            point,
            occupancy,
            row_gradients,
            dependent,
            manipulable,
            prescribed,
            is_manipulable,
            route: CurvatureRoute::Exact,
            work,
        })
    }

    /// One Hessian-vector product `(∇²𝒱) d` over all of θ at the solution (see
    /// [`hessian`](Self::hessian), which amortises the factorisation over several products).
    pub fn hessian_vector(&mut self, direction: &[f64]) -> Result<Vec<f64>> {
        self.hessian()?.product(direction)
    }
}

impl Hessian<'_, '_> {
    /// The θ indices of the manipulable components, in θ order: the rows and columns of
    /// [`manipulable_block`](Self::manipulable_block) and the layout of the vectors of
    /// [`mixed_product`](Self::mixed_product) and [`solve_manipulable`](Self::solve_manipulable).
    pub fn manipulable_components(&self) -> &[usize] {
        &self.manipulable
    }

    /// How the cost curvature of the last product (or block) was obtained.
    pub fn curvature_route(&self) -> CurvatureRoute {
        self.route
    }

    /// `∂𝒱/∂θ` for every component, from the occupancy already solved for (no new solve).
    pub fn gradient(&self) -> Result<Vec<f64>> {
        occupancy_gradient(self.solver.model(), &self.point, &self.occupancy)
    }

    /// `(∇²𝒱) d` over all of θ; `direction` is laid out like θ.
    pub fn product(&mut self, direction: &[f64]) -> Result<Vec<f64>> {
        self.apply(direction, Rows::All)?;
        Ok(self.work.out.clone())
    }

    /// `H = ∂²𝒱/∂θ₂²` over the manipulable components, symmetrised (the asymmetry is
    /// reported): the `m` products `H e_j` in one batch (see
    /// [`manipulable_block_and_mixed`](Self::manipulable_block_and_mixed)).
    pub fn manipulable_block(&mut self) -> Result<DenseHessian> {
        Ok(self.block_columns(None)?.0)
    }

    /// [`manipulable_block`](Self::manipulable_block) and
    /// [`mixed_product`](Self::mixed_product)`(kappa)` together, the `m + 1` products in one
    /// batch: each pass over the rows (the forward right-hand side, `Λ̇` and `μ̇`, the adjoint
    /// right-hand side, the assembly) carries all `m + 1` directions at once, the two solves
    /// per direction re-use the one factorisation, and the cost curvature along `e_j` visits
    /// only the rows whose cost gradient touches component `j` (a transition's cost curvature
    /// lies in the blocks its [`cost_gradient`](crate::ParaSdm::cost_gradient) writes). Where
    /// a transition supplies no exact curvature the products are taken one by one, with the
    /// central differences of [`CurvatureRoute::CentralDifferences`]; so they are where some
    /// row the policy takes depends on θ.
    ///
    /// ```
    /// use parasdm::models::relay::RelayNetwork;
    /// use parasdm::dynamics::Dynamics;
    /// use parasdm::{ParaSdm, SoftSettings, SoftSolver};
    /// let user_motion = vec![Some(Dynamics::ConstantVelocity { velocity: vec![0.5, 0.0] }), None];
    /// let net = RelayNetwork::uav(&[[0.0, 0.0], [0.0, 1.0]], user_motion, [4.0, 0.0], None,
    ///                             vec![[2.0, 1.0], [1.0, -1.0]])?;
    /// let mut solver = SoftSolver::new(&net, 0.5, SoftSettings::default())?;
    /// solver.solve()?;
    /// let mut kappa = vec![0.0; net.parameters().len()];
    /// net.prescribed_velocity(&net.parameters(), 0.0, &mut kappa);
    /// let mut hessian = solver.hessian()?;
    /// let (block, m_kappa) = hessian.manipulable_block_and_mixed(&kappa)?;
    /// // the same products one at a time
    /// let single = hessian.mixed_product(&kappa)?;
    /// for (a, b) in m_kappa.iter().zip(&single) {
    ///     assert!((a - b).abs() <= 1e-9 * (1.0 + b.abs()));
    /// }
    /// let mut e0 = vec![0.0; kappa.len()];
    /// e0[block.components[0]] = 1.0;
    /// let column = hessian.product(&e0)?;
    /// for (i, &c) in block.components.iter().enumerate() {
    ///     assert!((block.matrix[(i, 0)] - column[c]).abs() <= 1e-9 * (1.0 + column[c].abs()));
    /// }
    /// # Ok::<(), parasdm::Error>(())
    /// ```
    pub fn manipulable_block_and_mixed(
        &mut self,
        kappa: &[f64],
    ) -> Result<(DenseHessian, Vec<f64>)> {
        let (block, mixed) = self.block_columns(Some(kappa))?;
        Ok((block, mixed.unwrap_or_default()))
    }

    /// `H` and, for `kappa`, `Mκ`: in one batch, or one product at a time where some
    /// transition supplies no exact curvature.
    fn block_columns(&mut self, kappa: Option<&[f64]>) -> Result<(DenseHessian, Option<Vec<f64>>)> {
        let p = self.is_manipulable.len();
        if let Some(kappa) = kappa {
            check_direction(kappa, p)?;
        }
        let components = self.manipulable.clone();
        let m = components.len();
        let (h, mixed, route) = match self.batch(kappa)? {
            Some((h, mixed)) => (h, mixed, CurvatureRoute::Exact),
            None => {
                let mut h = Mat::<f64>::zeros(m, m);
                let mut unit = vec![0.0; p];
                let mut route = CurvatureRoute::Exact;
                for (j, &cj) in components.iter().enumerate() {
                    unit[cj] = 1.0;
                    self.apply(&unit, Rows::Manipulable)?;
                    unit[cj] = 0.0;
                    route = route.worst(self.route);
                    for (i, &ci) in components.iter().enumerate() {
                        h[(i, j)] = self.work.out[ci];
                    }
                }
                let mixed = kappa.map(|k| self.mixed_product(k)).transpose()?;
                (h, mixed, route.worst(self.route))
            }
        };
        let (mut largest, mut skew) = (0.0f64, 0.0f64);
        for j in 0..m {
            for i in 0..m {
                largest = largest.max(h[(i, j)].abs());
                skew = skew.max((h[(i, j)] - h[(j, i)]).abs());
            }
        }
        let matrix = Mat::from_fn(m, m, |i, j| 0.5 * (h[(i, j)] + h[(j, i)]));
        self.route = route;
        Ok((
            DenseHessian {
                matrix,
                components,
                asymmetry: if largest > 0.0 { skew / largest } else { 0.0 },
                route,
            },
            mixed,
        ))
    }

    /// The batch of [`manipulable_block_and_mixed`](Self::manipulable_block_and_mixed): the
    /// four steps of the module docs for the directions `e_j` of the manipulable components
    /// and, with `kappa`, the prescribed velocities (scaled to `‖·‖_∞ = 1` like every
    /// direction of a product), each state's or row's `k` values contiguous. `None` when some
    /// transition has no exact curvature, and for models whose transitions depend on θ (their
    /// products carry the per-entry terms of [`DependentEntries`], taken one by one).
    fn batch(&mut self, kappa: Option<&[f64]>) -> Result<Option<BlockAndMixed>> {
        if !self.dependent.rows.is_empty() {
            return Ok(None);
        }
        let m = self.manipulable.len();
        let p = self.is_manipulable.len();
        let mut along = vec![0.0; p];
        let mut along_scale = 0.0f64;
        if let Some(kappa) = kappa {
            for &c in &self.prescribed {
                along[c] = kappa[c];
                along_scale = along_scale.max(kappa[c].abs());
            }
        }
        let moves = along_scale > 0.0;
        if moves {
            along.iter_mut().for_each(|x| *x /= along_scale);
        }
        let k = m + usize::from(moves);
        let mut column_of = vec![usize::MAX; p];
        for (j, &c) in self.manipulable.iter().enumerate() {
            column_of[c] = j;
        }
        let slopes = BatchSlopes::new(&self.row_gradients, &column_of, moves.then_some(&along[..]));
        let policy = &self.point.policy;
        let w = &self.occupancy;
        let model = self.solver.model();
        let (n, gamma) = (model.num_states(), model.gamma());
        let beta_over_gamma = self.point.beta / gamma;
        // out[i k + j] = (∇²𝒱 d_j) at manipulable component i
        let mut out = vec![0.0; m * k];
        // 1. forward: (I - γP_μ) V̇_j = Σ_a μ ∂c̄·d_j
        let mut rhs = vec![0.0; n * k];
        for (s, b) in rhs.chunks_exact_mut(k).enumerate() {
            for r in model.rows(s).filter(|&r| policy[r] > NEGLIGIBLE_WEIGHT) {
                slopes.add(r, policy[r], b);
            }
        }
        let v_dot = Self::solve_columns(self.solver, &rhs, k, false)?;
        // 2. Λ̇ and μ̇ row by row, with Σ_a μ Λ̇ = V̇(s) (the forward equation); the adjoint
        // right-hand side γ Ṗ_μᵀ w and Σ w μ̇ ∂c̄ along
        let model = self.solver.model();
        let mut mu_dot = vec![0.0; k];
        rhs.fill(0.0);
        for s in 0..n {
            let own = &v_dot[s * k..][..k];
            for r in model.rows(s).filter(|&r| policy[r] > NEGLIGIBLE_WEIGHT) {
                for (x, v) in mu_dot.iter_mut().zip(own) {
                    *x = -v;
                }
                slopes.add(r, 1.0, &mut mu_dot);
                for e in model.entries(r) {
                    let ahead = &v_dot[model.successor(e) * k..][..k];
                    axpy(gamma * model.probability(e), ahead, &mut mu_dot);
                }
                let scale = -beta_over_gamma * policy[r];
                mu_dot.iter_mut().for_each(|x| *x *= scale);
                for e in model.entries(r) {
                    let target = &mut rhs[model.successor(e) * k..][..k];
                    axpy(gamma * w[s] * model.probability(e), &mu_dot, target);
                }
                slopes.assemble(r, w[s], &mu_dot, &mut out);
            }
        }
        // 3. adjoint: (I - γP_μ)ᵀ ẇ_j = γ Ṗ_μᵀ w, then 4. Σ ẇ μ ∂c̄
        let w_dot = Self::solve_columns(self.solver, &rhs, k, true)?;
        let model = self.solver.model();
        for (s, ws) in w_dot.chunks_exact(k).enumerate() {
            // nothing flows into a source state: its ẇ is 0
            if ws.iter().all(|&x| x == 0.0) {
                continue;
            }
            for r in model.rows(s).filter(|&r| policy[r] > NEGLIGIBLE_WEIGHT) {
                slopes.assemble(r, policy[r], ws, &mut out);
            }
        }
        // the cost curvature Σ w μ (∂²c̄) d_j
        if !self.squared_distance_curvature(&column_of, &along, k, &mut out)? {
            let found = self.curvature_by_columns(&column_of, &along, k, &mut out)?;
            if found == Curvature::Missing {
                return Ok(None);
            }
        }
        let h = Mat::from_fn(m, m, |i, j| out[i * k + j]);
        let mixed = kappa.map(|_| {
            (0..m)
                .map(|i| {
                    if moves {
                        along_scale * out[i * k + m]
                    } else {
                        0.0
                    }
                })
                .collect()
        });
        Ok(Some((h, mixed)))
    }

    /// Adds the cost curvature of the batch to `out` from the squared-distance terms of every
    /// transition, in one pass: a term `c = v ‖θ_A - θ_B‖²` has `(∂²c d)_A = 2v (d_A - d_B)`
    /// and `(∂²c d)_B = -2v (d_A - d_B)`, exact on the manipulable components the batch
    /// reads (docs/math.md §8). `false` (and `out` untouched) if some transition declares
    /// none.
    fn squared_distance_curvature(
        &mut self,
        column_of: &[usize],
        along: &[f64],
        k: usize,
        out: &mut [f64],
    ) -> Result<bool> {
        let policy = &self.point.policy;
        let w = &self.occupancy;
        let model = self.solver.model();
        let layout = model.parameters();
        let terms = &mut self.work.terms;
        // (weight, A, B) of every term, A and B the blocks' first components and their length
        let mut found = Vec::new();
        for r in (0..model.num_rows()).filter(|&r| policy[r] > NEGLIGIBLE_WEIGHT) {
            let (s, a) = (model.row_state(r), model.row_action(r));
            let weight = w[s] * policy[r];
            if weight == 0.0 {
                continue;
            }
            for e in model.entries(r) {
                terms.clear();
                if !model
                    .model()
                    .squared_distance_terms(s, a, model.successor(e), terms)
                {
                    return Ok(false);
                }
                for &(first, second, v) in terms.iter() {
                    let (Some(ra), Some(rb)) =
                        (layout.block_range(first), layout.block_range(second))
                    else {
                        return Ok(false);
                    };
                    if ra.len() != rb.len() {
                        return Ok(false);
                    }
                    found.push((2.0 * v * weight * model.probability(e), ra, rb));
                }
            }
        }
        let m = self.manipulable.len();
        for (scale, ra, rb) in found {
            for (ca, cb) in ra.zip(rb) {
                // d_A - d_B over the k directions: unit columns and the κ column
                let (ia, ib) = (column_of[ca], column_of[cb]);
                let along_gap = along[ca] - along[cb];
                for (row, sign) in [(ia, scale), (ib, -scale)] {
                    if row == usize::MAX {
                        continue;
                    }
                    let target = &mut out[row * k..][..k];
                    if ia != usize::MAX {
                        target[ia] += sign;
                    }
                    if ib != usize::MAX {
                        target[ib] -= sign;
                    }
                    if k > m {
                        target[m] += sign * along_gap;
                    }
                }
            }
        }
        Ok(true)
    }

    /// Adds the cost curvature of the batch to `out` one direction at a time from the
    /// model's products, each over the rows whose cost gradient touches the direction (a
    /// transition's cost curvature lies in the blocks its gradient writes).
    fn curvature_by_columns(
        &mut self,
        column_of: &[usize],
        along: &[f64],
        k: usize,
        out: &mut [f64],
    ) -> Result<Curvature> {
        let m = self.manipulable.len();
        let policy = &self.point.policy;
        let w = &self.occupancy;
        let grads = &self.row_gradients;
        let model = self.solver.model();
        let mut touching: Vec<Vec<usize>> = vec![Vec::new(); k];
        for r in (0..model.num_rows()).filter(|&r| policy[r] > 0.0) {
            let mut along_touched = false;
            for &(c, _) in grads.row(r) {
                if column_of[c] != usize::MAX {
                    touching[column_of[c]].push(r);
                }
                along_touched |= along[c] != 0.0;
            }
            if along_touched && k > m {
                touching[m].push(r);
            }
        }
        let weight = |r: usize| w[model.row_state(r)] * policy[r];
        let work = &mut self.work;
        let mut route = Curvature::Supplied;
        for (j, rows) in touching.iter().enumerate() {
            let direction = if j < m {
                work.unit.fill(0.0);
                work.unit[self.manipulable[j]] = 1.0;
                &work.unit
            } else {
                along
            };
            work.curvature.fill(0.0);
            let mut sink = CostGradient::accumulate(model.parameters(), &mut work.curvature);
            let found = model.for_each_cost_curvature(
                rows.iter().copied(),
                &mut sink,
                weight,
                direction,
                &mut work.terms,
            )?;
            if found == Curvature::Missing {
                return Ok(found);
            }
            if found == Curvature::SquaredDistances {
                route = found;
            }
            for (i, &c) in self.manipulable.iter().enumerate() {
                out[i * k + j] += work.curvature[c];
            }
        }
        Ok(route)
    }

    /// Solves `(I - γP_μ) x_j = b_j` (or the transpose) for the `k` right-hand sides held
    /// state by state in `rhs` (`rhs[s k + j]`), with the solver's factorisation; the
    /// solutions laid out the same way.
    fn solve_columns(
        solver: &mut SoftSolver<'_>,
        rhs: &[f64],
        k: usize,
        transpose: bool,
    ) -> Result<Vec<f64>> {
        let (gamma, tolerance) = (solver.model().gamma(), solver.settings().tolerance);
        let (_, evaluator) = solver.model_and_evaluator()?;
        let mut solved = vec![0.0; rhs.len()];
        evaluator.solve_many(
            rhs,
            &mut solved,
            k,
            transpose,
            gamma * NEGLIGIBLE_WEIGHT,
            |column| linear_tolerance(tolerance, gamma, column),
        )?;
        Ok(solved)
    }

    /// `M κ = (∂²𝒱/∂θ₂∂θ₁) κ` over the manipulable components: one product along the
    /// prescribed velocities. `kappa` is laid out like θ (as
    /// [`ParaSdm::prescribed_velocity`](crate::ParaSdm::prescribed_velocity) writes it); only
    /// its prescribed components are read.
    pub fn mixed_product(&mut self, kappa: &[f64]) -> Result<Vec<f64>> {
        let p = self.is_manipulable.len();
        check_direction(kappa, p)?;
        let mut direction = vec![0.0; p];
        for &c in &self.prescribed {
            direction[c] = kappa[c];
        }
        self.apply(&direction, Rows::Manipulable)?;
        Ok(self.manipulable.iter().map(|&c| self.work.out[c]).collect())
    }

    /// Solves `(H + λI) x = rhs` over the manipulable components by conjugate gradients, one
    /// Hessian-vector product per iteration (`λ = shift ≥ 0`, e.g. a Levenberg–Marquardt
    /// shift). CG needs `H + λI ≻ 0`: a search direction `p` with `pᵀ(H + λI)p ≤ 0` stops it
    /// with [`Error::NotPositiveDefinite`]; no convergence within
    /// [`CgSettings::max_iterations`] is [`Error::NotConverged`].
    pub fn solve_manipulable(
        &mut self,
        rhs: &[f64],
        shift: f64,
        settings: &CgSettings,
    ) -> Result<CgSolution> {
        let m = self.manipulable.len();
        check_block_system(rhs, m, shift)?;
        settings.validate()?;
        let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let b_norm = norm(rhs);
        let mut x = vec![0.0; m];
        if b_norm == 0.0 {
            return Ok(CgSolution {
                solution: x,
                iterations: 0,
                residual: 0.0,
            });
        }
        let mut r = rhs.to_vec();
        let mut dir = r.clone();
        let mut rr = b_norm * b_norm;
        let mut embedded = vec![0.0; self.is_manipulable.len()];
        let mut q = vec![0.0; m];
        for it in 1..=settings.max_iterations {
            for (&c, &di) in self.manipulable.iter().zip(&dir) {
                embedded[c] = di;
            }
            self.apply(&embedded, Rows::Manipulable)?;
            for ((qi, &c), &di) in q.iter_mut().zip(&self.manipulable).zip(&dir) {
                *qi = self.work.out[c] + shift * di;
            }
            let curvature: f64 = dir.iter().zip(&q).map(|(a, b)| a * b).sum();
            if !(curvature > 0.0) {
                return Err(Error::NotPositiveDefinite {
                    components: m,
                    shift,
                    reason: format!(
                        "conjugate-gradient direction {it} has pᵀ(H + λI)p = {curvature:.3e} \
                         (‖p‖² = {:.3e})",
                        norm(&dir).powi(2)
                    ),
                });
            }
            let alpha = rr / curvature;
            for i in 0..m {
                x[i] += alpha * dir[i];
                r[i] -= alpha * q[i];
            }
            let rr_next: f64 = r.iter().map(|v| v * v).sum();
            let residual = rr_next.sqrt() / b_norm;
            if residual <= settings.tolerance {
                return Ok(CgSolution {
                    solution: x,
                    iterations: it,
                    residual,
                });
            }
            let beta = rr_next / rr;
            rr = rr_next;
            for (di, ri) in dir.iter_mut().zip(&r) {
                *di = ri + beta * *di;
            }
        }
        Err(Error::NotConverged {
            method: "conjugate gradients",
            iterations: settings.max_iterations,
            residual: rr.sqrt() / b_norm,
            tolerance: settings.tolerance,
        })
    }

    /// `work.out = (∇²𝒱) d`, exact on the components `rows` asks for (see the module docs for
    /// the four steps); the product is computed for `d/‖d‖_∞` and scaled back, so the linear
    /// solves' tolerances and the finite-difference step are relative to the direction.
    fn apply(&mut self, direction: &[f64], rows: Rows) -> Result<()> {
        check_direction(direction, self.is_manipulable.len())?;
        let scale = direction.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        self.work.out.fill(0.0);
        self.route = CurvatureRoute::Exact;
        if scale == 0.0 {
            return Ok(());
        }
        for (u, d) in self.work.unit.iter_mut().zip(direction) {
            *u = d / scale;
        }
        self.first_order_terms()?;
        self.route = self.curvature_term(rows)?;
        let work = &mut self.work;
        for (o, c) in work.out.iter_mut().zip(&work.curvature) {
            *o = scale * (*o + c);
        }
        Ok(())
    }

    /// Steps 1–3 and the first part of step 4: `work.out = Σ (ẇ μ + w μ̇) ∂c̄` along
    /// `work.unit`.
    fn first_order_terms(&mut self) -> Result<()> {
        let policy = &self.point.policy;
        let w = &self.occupancy;
        let grads = &self.row_gradients;
        let beta_over_gamma = self.point.beta / self.solver.model().gamma();
        let tolerance = self.solver.settings().tolerance;
        let work = &mut self.work;
        let model = self.solver.model();
        let gamma = model.gamma();
        // 1. ∂c̄(s,a)·d per row (rows the policy never takes have none, and μ̇ = 0)
        for s in 0..model.num_states() {
            work.rhs[s] = 0.0;
            for r in model.rows(s) {
                work.slope[r] = grads.dot(r, &work.unit);
                work.rhs[s] += policy[r] * work.slope[r];
            }
        }
        // forward: (I - γP_μ) V̇ = Σ_a μ ∂c̄·d
        let tol = linear_tolerance(tolerance, gamma, &work.rhs);
        work.v_dot.copy_from_slice(&work.rhs);
        {
            let (_, evaluator) = self.solver.model_and_evaluator()?;
            evaluator.solve(&work.rhs, &mut work.v_dot, false, tol)?;
        }
        let model = self.solver.model();
        // 2. Λ̇ = ∂c̄·d + γ Σ p V̇, μ̇ = -(β/γ) μ (Λ̇ - Σ_a' μ Λ̇), and the right-hand side of
        // 3., γ Ṗ_μᵀ w, scattered along
        work.rhs.fill(0.0);
        for (s, &occupancy) in w.iter().enumerate() {
            let mut mean = 0.0;
            for r in model.rows(s) {
                let ahead: f64 = model
                    .entries(r)
                    .map(|k| model.probability(k) * work.v_dot[model.successor(k)])
                    .sum();
                work.mu_dot[r] = work.slope[r] + gamma * ahead;
                mean += policy[r] * work.mu_dot[r];
            }
            for r in model.rows(s) {
                work.mu_dot[r] = -beta_over_gamma * policy[r] * (work.mu_dot[r] - mean);
                let flow = gamma * occupancy * work.mu_dot[r];
                if flow != 0.0 {
                    for k in model.entries(r) {
                        work.rhs[model.successor(k)] += flow * model.probability(k);
                    }
                }
            }
        }
        // the dependent rows: γ w μ ṗ into the same right-hand side, and
        // w μ (ṗ ∂c + ∂p (ċ + (γ/β) ṗ/p + γ V̇)) of ġ into the product
        let dependent = &self.dependent;
        let gamma_over_beta = gamma / self.point.beta;
        for (i, &r) in dependent.rows.iter().enumerate() {
            let weight = w[model.row_state(r)] * policy[r];
            for (j, k) in (dependent.first[i]..dependent.first[i + 1]).zip(model.entries(r)) {
                let next = model.successor(k);
                let p_dot = dependent.prob.dot(j, &work.unit);
                let c_dot = dependent.cost.dot(j, &work.unit);
                work.rhs[next] += gamma * weight * p_dot;
                let p = model.probability(k);
                // at p = 0 also ∂p = 0 (p ≥ 0 around θ): the entropy term is dropped
                let entropy = if p > 0.0 {
                    gamma_over_beta * p_dot / p
                } else {
                    0.0
                };
                let factor = c_dot + entropy + gamma * work.v_dot[next];
                dependent.cost.add_scaled(j, weight * p_dot, &mut work.out);
                dependent.prob.add_scaled(j, weight * factor, &mut work.out);
            }
        }
        // 3. adjoint: (I - γP_μ)ᵀ ẇ = γ Ṗ_μᵀ w
        let tol = linear_tolerance(tolerance, gamma, &work.rhs);
        work.w_dot.copy_from_slice(&work.rhs);
        {
            let (_, evaluator) = self.solver.model_and_evaluator()?;
            evaluator.solve(&work.rhs, &mut work.w_dot, true, tol)?;
        }
        // 4. Σ (ẇ μ + w μ̇) ∂c̄
        let model = self.solver.model();
        for (r, (&mu, &mu_dot)) in policy.iter().zip(&work.mu_dot).enumerate() {
            let s = model.row_state(r);
            let weight = work.w_dot[s] * mu + w[s] * mu_dot;
            if weight != 0.0 {
                grads.add_scaled(r, weight, &mut work.out);
            }
        }
        Ok(())
    }

    /// `work.curvature = Σ w μ ġ` less its first-order parts along `work.unit`: the cost's
    /// `Σ w μ p (∂²c) d` and the dependent rows' `Σ w μ (∂²p d) f`, each exactly where the model
    /// allows it, else by central differences (the less exact route is returned).
    fn curvature_term(&mut self, rows: Rows) -> Result<CurvatureRoute> {
        let cost = self.cost_curvature(rows)?;
        let transitions = self.transition_curvature()?;
        let work = &mut self.work;
        for (c, t) in work.curvature.iter_mut().zip(&work.transition_curvature) {
            *c += t;
        }
        Ok(cost.worst(transitions))
    }

    /// `work.transition_curvature = Σ w μ Σ_k f_k (∂²p_k d)` over the dependent rows along
    /// `work.unit`, `f = c + (γ/β) log p + γ V`: from the model's
    /// [`transition_hessian_row`](crate::ParaSdm::transition_hessian_row), else by central
    /// differences of the rows' `Σ_k f_k ∂p_k` at `θ ± h d̂` (the factors held fixed).
    fn transition_curvature(&mut self) -> Result<CurvatureRoute> {
        let work = &mut self.work;
        work.transition_curvature.fill(0.0);
        let rows = &self.dependent.rows;
        if rows.is_empty() {
            return Ok(CurvatureRoute::Exact);
        }
        let (policy, w) = (&self.point.policy, &self.occupancy);
        let model = self.solver.model();
        let weight = |r: usize| w[model.row_state(r)] * policy[r];
        let terms = transition_terms(model, &self.point);
        let found = {
            let mut sink =
                CostGradient::accumulate(model.parameters(), &mut work.transition_curvature);
            model.for_each_transition_curvature(
                rows.iter().copied(),
                &mut sink,
                weight,
                terms,
                &work.unit,
            )?
        };
        if found == Curvature::Supplied {
            return Ok(CurvatureRoute::Exact);
        }
        let theta = model.parameters().as_slice();
        let step = central_step(theta);
        for (sign, target) in [
            (1.0, &mut work.transition_curvature),
            (-1.0, &mut work.backward),
        ] {
            displace(&mut work.probe, theta, &work.unit, sign * step);
            target.fill(0.0);
            let mut sink = CostGradient::accumulate(model.parameters(), target);
            model.for_each_transition_gradient_at(
                rows.iter().copied(),
                &work.probe,
                &mut sink,
                weight,
                terms,
            )?;
        }
        for (c, b) in work.transition_curvature.iter_mut().zip(&work.backward) {
            *c = (*c - b) / (2.0 * step);
        }
        Ok(CurvatureRoute::CentralDifferences { step })
    }

    /// `work.curvature = Σ w μ p (∂²c) d` along `work.unit`, exactly where the model allows it
    /// for the components `rows` asks for, else by central differences of the gradient.
    fn cost_curvature(&mut self, rows: Rows) -> Result<CurvatureRoute> {
        let policy = &self.point.policy;
        let w = &self.occupancy;
        let model = self.solver.model();
        let weight = |r: usize| w[model.row_state(r)] * policy[r];
        let work = &mut self.work;
        work.curvature.fill(0.0);
        let found = {
            let mut sink = CostGradient::accumulate(model.parameters(), &mut work.curvature);
            model.for_each_cost_curvature(
                0..model.num_rows(),
                &mut sink,
                weight,
                &work.unit,
                &mut work.terms,
            )?
        };
        let moves_others = || {
            work.unit
                .iter()
                .zip(&self.is_manipulable)
                .any(|(d, &m)| !m && *d != 0.0)
        };
        let exact = match found {
            Curvature::Supplied => true,
            Curvature::SquaredDistances => rows == Rows::Manipulable || !moves_others(),
            Curvature::Missing => false,
        };
        if exact {
            return Ok(CurvatureRoute::Exact);
        }
        let theta = model.parameters().as_slice();
        let step = central_step(theta);
        for (sign, target) in [(1.0, &mut work.curvature), (-1.0, &mut work.backward)] {
            displace(&mut work.probe, theta, &work.unit, sign * step);
            target.fill(0.0);
            let mut sink = CostGradient::accumulate(model.parameters(), target);
            model.for_each_cost_gradient_at(&work.probe, &mut sink, weight, |_, _| {})?;
        }
        for (c, b) in work.curvature.iter_mut().zip(&work.backward) {
            *c = (*c - b) / (2.0 * step);
        }
        Ok(CurvatureRoute::CentralDifferences { step })
    }
}

/// The step `h` = [`CURVATURE_STEP`]` · max(1, ‖θ‖_∞)` of the central differences.
fn central_step(theta: &[f64]) -> f64 {
    CURVATURE_STEP * theta.iter().fold(1.0f64, |m, x| m.max(x.abs()))
}

/// `probe = θ + x d`.
fn displace(probe: &mut Parameters, theta: &[f64], direction: &[f64], x: f64) {
    for ((p, t), d) in probe.as_mut_slice().iter_mut().zip(theta).zip(direction) {
        *p = t + x * d;
    }
}

/// `y += a x`.
fn axpy(a: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// The rows' cost gradients as a batch of products reads them: per row, the entries
/// `(j, ∂c̄/∂θ_j)` on the manipulable components (`j` their column) and the slope `∂c̄·κ̂`
/// along the scaled prescribed velocities.
struct BatchSlopes {
    start: Vec<usize>,
    entries: Vec<(usize, f64)>,
    along: Option<Vec<f64>>,
    /// The column of the κ direction (`m`).
    along_column: usize,
}

impl BatchSlopes {
    fn new(grads: &RowGradients, column_of: &[usize], along: Option<&[f64]>) -> Self {
        let rows = grads.start.len() - 1;
        let mut start = Vec::with_capacity(rows + 1);
        let mut entries = Vec::new();
        start.push(0);
        for r in 0..rows {
            entries.extend(
                grads
                    .row(r)
                    .iter()
                    .filter(|&&(c, _)| column_of[c] != usize::MAX)
                    .map(|&(c, g)| (column_of[c], g)),
            );
            start.push(entries.len());
        }
        let along = along.map(|d| (0..rows).map(|r| grads.dot(r, d)).collect());
        let along_column = column_of.iter().filter(|&&j| j != usize::MAX).count();
        Self {
            start,
            entries,
            along,
            along_column,
        }
    }

    /// `out_j += weight ∂c̄(r)·d_j` for the batch's directions.
    fn add(&self, r: usize, weight: f64, out: &mut [f64]) {
        for &(j, g) in &self.entries[self.start[r]..self.start[r + 1]] {
            out[j] += weight * g;
        }
        if let Some(along) = &self.along {
            out[self.along_column] += weight * along[r];
        }
    }

    /// Row `i` of `out` (`k` columns) `+= weight ∂c̄(r)_i values` for every manipulable
    /// component `i` row `r`'s cost touches.
    fn assemble(&self, r: usize, weight: f64, values: &[f64], out: &mut [f64]) {
        let k = values.len();
        for &(i, g) in &self.entries[self.start[r]..self.start[r + 1]] {
            axpy(weight * g, values, &mut out[i * k..][..k]);
        }
    }
}

/// Checks a right-hand side over `n` manipulable components and a shift `λ ≥ 0`.
fn check_block_system(rhs: &[f64], n: usize, shift: f64) -> Result<()> {
    if !(shift >= 0.0 && shift.is_finite()) {
        return Err(Error::InvalidArgument {
            name: "shift",
            reason: format!("λ = {shift} must be finite and non-negative"),
        });
    }
    if rhs.len() != n || rhs.iter().any(|x| !x.is_finite()) {
        return Err(Error::InvalidArgument {
            name: "rhs",
            reason: format!(
                "right-hand side needs {n} finite values (one per manipulable component), got {}",
                rhs.len()
            ),
        });
    }
    Ok(())
}
