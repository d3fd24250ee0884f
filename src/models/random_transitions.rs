//! Random models whose transition probabilities depend on the parameters, for tests and
//! benchmarks of the ∂p terms (docs/math.md §9).
//!
//! [`RandomTransitionModel`] takes a [`RandomModel`] (its states, actions, successor sets and
//! costs), adds a 2-d environment block ξ ("wind") and re-weights a share of its rows by a
//! softmax over the row's successors:
//!
//! $$p(s'|s,a;\theta) = \frac{p_0(s'|s,a)\, e^{\ell(s')}}{\sum_{s''} p_0(s''|s,a)\, e^{\ell(s'')}},
//!   \qquad \ell(s') = b(s') + u(s')\cdot(\zeta_s + \xi) + v(s')\,\eta_a,$$
//!
//! with pseudo-random `u ∈ [-1, 1]²`, `v ∈ [-1, 1]` and an offset `b` that is `-depth` for
//! about one successor in four (those probabilities come close to 0: `e^{-depth}` relative)
//! and 0 otherwise. The derivatives are exact: `∂p_j = p_j (∂ℓ_j - Σ_i p_i ∂ℓ_i)`.

use crate::model::params::{CostGradient, Owner, Parameters, Role};
use crate::model::{factor_of, ParaSdm};
use crate::models::random::RandomModel;

/// The widest row [`RandomTransitionModel`] re-weights (wider rows keep their probabilities).
pub const MAX_SOFTMAX_ROW: usize = 16;

/// A [`RandomModel`] with parameter-dependent rows (see the module docs).
///
/// ```
/// use parasdm::models::random::{RandomModel, RandomModelSpec};
/// use parasdm::models::random_transitions::RandomTransitionModel;
/// let base = RandomModel::new(RandomModelSpec { states: 30, seed: 3, ..Default::default() });
/// let model = RandomTransitionModel::new(base, 0.5, 8.0, parasdm::Role::Manipulable);
/// let mut solver = parasdm::SoftSolver::new(&model, 2.0, Default::default())?;
/// solver.solve()?;
/// let gradient = solver.gradient()?;
/// let wind = model.parameters().environment_offset(0);
/// assert!(gradient[wind].abs() + gradient[wind + 1].abs() > 0.0);
/// # use parasdm::ParaSdm;
/// # Ok::<(), parasdm::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct RandomTransitionModel {
    base: RandomModel,
    /// Rows `(s, a)` with `hash(s, a) < share` depend on θ.
    share: f64,
    depth: f64,
    /// Whether the re-weighted rows are declared parameter-dependent (else they are read
    /// once, at the initial θ: the same model with its transitions frozen).
    declared: bool,
    params: Parameters,
}

/// A pseudo-random number in `[0, 1)` from three indices and a salt (splitmix64).
fn unit_hash(s: usize, a: usize, next: usize, salt: u64) -> f64 {
    let mut x = (s as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (a as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (next as u64).wrapping_mul(0x1656_67B1_9E37_79F9)
        ^ salt;
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^= x >> 31;
    (x >> 11) as f64 / (1u64 << 53) as f64
}

impl RandomTransitionModel {
    /// Re-weights about `share ∈ [0, 1]` of `base`'s rows; `depth ≥ 0` is how far (in log
    /// units) the offset successors sit below the others; `wind` is the role of ξ.
    pub fn new(base: RandomModel, share: f64, depth: f64, wind: Role) -> Self {
        let mut params = base.parameters();
        // a fresh layout has no environment block yet, so the name is free
        let _ = params.add_environment("wind", &[0.1, -0.2], wind);
        Self {
            base,
            share,
            depth,
            declared: true,
            params,
        }
    }

    /// The same model with its transitions frozen at the initial θ: the engine reads them
    /// once and the gradients hold them constant.
    pub fn frozen(&self) -> Self {
        Self {
            declared: false,
            ..self.clone()
        }
    }

    fn reweighted(&self, s: usize, a: usize) -> bool {
        unit_hash(s, a, 0, 5) < self.share
    }

    /// The model it re-weights.
    pub fn base(&self) -> &RandomModel {
        &self.base
    }

    fn logit_slope(s: usize, a: usize, next: usize) -> [f64; 3] {
        let u = |salt| 2.0 * unit_hash(s, a, next, salt) - 1.0;
        [u(1), u(2), u(3)]
    }

    /// `ℓ(s')` at θ.
    fn logit(&self, s: usize, a: usize, next: usize, p: &Parameters) -> f64 {
        let [u0, u1, v] = Self::logit_slope(s, a, next);
        let (zeta, xi) = (p.zeta(s), p.environment(0));
        let offset = if unit_hash(s, a, next, 4) < 0.25 {
            -self.depth
        } else {
            0.0
        };
        offset + u0 * (zeta[0] + xi[0]) + u1 * (zeta[1] + xi[1]) + v * p.eta(a)[0]
    }

    /// The base row and its re-weighted probabilities, on the stack; `None` for a row too
    /// wide to re-weight.
    fn softmax_row(
        &self,
        s: usize,
        a: usize,
        p: &Parameters,
    ) -> Option<([(usize, f64); MAX_SOFTMAX_ROW], usize)> {
        let (succ, prob) = self.base.row(s, a)?;
        if succ.len() > MAX_SOFTMAX_ROW {
            return None;
        }
        let mut out = [(0, 0.0); MAX_SOFTMAX_ROW];
        let mut top = f64::NEG_INFINITY;
        for (i, &next) in succ.iter().enumerate() {
            let l = self.logit(s, a, next as usize, p);
            out[i] = (next as usize, l);
            top = top.max(l);
        }
        let mut total = 0.0;
        for (e, &p0) in out.iter_mut().zip(prob) {
            e.1 = p0 * (e.1 - top).exp();
            total += e.1;
        }
        out[..succ.len()].iter_mut().for_each(|e| e.1 /= total);
        Some((out, succ.len()))
    }
}

impl RandomTransitionModel {
    /// Adds `Σ_j weight(s'_j, p_j) ∂ℓ_j/∂θ` over the row's re-weighted successors.
    fn add_logit_combination(
        s: usize,
        a: usize,
        row: &[(usize, f64)],
        weight: impl Fn(usize, f64) -> f64,
        grad: &mut CostGradient,
    ) {
        let mut d = [0.0; 3];
        for &(t, pt) in row {
            let w = weight(t, pt);
            let slope = Self::logit_slope(s, a, t);
            for c in 0..3 {
                d[c] += w * slope[c];
            }
        }
        grad.add_zeta(s, &d[..2]);
        grad.add_block(Owner::Environment(0), &d[..2]);
        grad.add_eta(a, &d[2..]);
    }
}

impl ParaSdm for RandomTransitionModel {
    fn num_states(&self) -> usize {
        self.base.num_states()
    }
    fn num_actions(&self) -> usize {
        self.base.num_actions()
    }
    fn discount(&self) -> f64 {
        self.base.discount()
    }
    fn is_terminal(&self, s: usize) -> bool {
        self.base.is_terminal(s)
    }
    fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
        self.base.admissible_actions(s, out)
    }
    fn transitions_depend_on_parameters(&self, s: usize, a: usize) -> bool {
        self.declared && self.reweighted(s, a)
    }
    fn transitions(&self, s: usize, a: usize, p: &Parameters, out: &mut Vec<(usize, f64)>) {
        match self.softmax_row(s, a, p) {
            Some((row, len)) if self.reweighted(s, a) => out.extend_from_slice(&row[..len]),
            _ => self.base.transitions(s, a, p, out),
        }
    }
    fn transition_gradient(
        &self,
        s: usize,
        a: usize,
        next: usize,
        p: &Parameters,
        grad: &mut CostGradient,
    ) {
        let Some((row, len)) = self.softmax_row(s, a, p) else {
            return;
        };
        // ∂p_j = p_j (∂ℓ_j - Σ_i p_i ∂ℓ_i), summed over the entries of `next`
        let mut mean = [0.0; 3];
        let mut own = [0.0; 3];
        let mut p_next = 0.0;
        for &(t, pt) in &row[..len] {
            let slope = Self::logit_slope(s, a, t);
            for c in 0..3 {
                mean[c] += pt * slope[c];
            }
            if t == next {
                p_next += pt;
                own = slope;
            }
        }
        let d: [f64; 3] = std::array::from_fn(|c| p_next * (own[c] - mean[c]));
        grad.add_zeta(s, &d[..2]);
        grad.add_block(Owner::Environment(0), &d[..2]);
        grad.add_eta(a, &d[2..]);
    }
    /// The whole row at once: `Σ_j f_j ∂p_j = Σ_j p_j (f_j - f̄) ∂ℓ_j`, `f̄ = Σ_i p_i f_i`.
    fn transition_gradient_row(
        &self,
        s: usize,
        a: usize,
        successors: &[usize],
        factors: &[f64],
        p: &Parameters,
        grad: &mut CostGradient,
    ) {
        let Some((row, len)) = self.softmax_row(s, a, p) else {
            return;
        };
        let row = &row[..len];
        let factor = |next: usize| factor_of(successors, factors, next);
        let mean: f64 = row.iter().map(|&(t, pt)| pt * factor(t)).sum();
        Self::add_logit_combination(s, a, row, |t, pt| pt * (factor(t) - mean), grad);
    }
    /// Exact: ℓ is linear in θ, so along `d` with `ℓ̇_j = ∂ℓ_j·d`,
    /// `ṗ_j = p_j (ℓ̇_j - Σ_i p_i ℓ̇_i)` and the product's change is
    /// `Σ_j [ṗ_j (f_j - f̄) - p_j Σ_i ṗ_i f_i] ∂ℓ_j`.
    fn transition_hessian_row(
        &self,
        s: usize,
        a: usize,
        successors: &[usize],
        factors: &[f64],
        p: &Parameters,
        direction: &[f64],
        grad: &mut CostGradient,
    ) -> bool {
        let Some((row, len)) = self.softmax_row(s, a, p) else {
            // a row too wide to re-weight keeps its constant probabilities
            return true;
        };
        let row = &row[..len];
        let factor = |next: usize| factor_of(successors, factors, next);
        let (zeta, wind, eta) = (p.zeta_offset(s), p.environment_offset(0), p.eta_offset(a));
        let logit_dot = |t: usize| {
            let [u0, u1, v] = Self::logit_slope(s, a, t);
            u0 * (direction[zeta] + direction[wind])
                + u1 * (direction[zeta + 1] + direction[wind + 1])
                + v * direction[eta]
        };
        let mean_dot: f64 = row.iter().map(|&(t, pt)| pt * logit_dot(t)).sum();
        let p_dot = |t: usize, pt: f64| pt * (logit_dot(t) - mean_dot);
        let mean: f64 = row.iter().map(|&(t, pt)| pt * factor(t)).sum();
        let mean_change: f64 = row.iter().map(|&(t, pt)| p_dot(t, pt) * factor(t)).sum();
        let weight = |t, pt| p_dot(t, pt) * (factor(t) - mean) - pt * mean_change;
        Self::add_logit_combination(s, a, row, weight, grad);
        true
    }
    fn parameters(&self) -> Parameters {
        self.params.clone()
    }
    fn cost(&self, s: usize, a: usize, next: usize, p: &Parameters) -> f64 {
        self.base.cost(s, a, next, p)
    }
    fn cost_gradient(
        &self,
        s: usize,
        a: usize,
        next: usize,
        p: &Parameters,
        grad: &mut CostGradient,
    ) {
        self.base.cost_gradient(s, a, next, p, grad)
    }
    fn cost_hessian_vector(
        &self,
        s: usize,
        a: usize,
        next: usize,
        p: &Parameters,
        direction: &[f64],
        out: &mut CostGradient,
    ) -> bool {
        self.base.cost_hessian_vector(s, a, next, p, direction, out)
    }
    fn prescribed_velocity(&self, p: &Parameters, t: f64, velocity: &mut [f64]) {
        self.base.prescribed_velocity(p, t, velocity);
        if p.environment_role(0) == Role::Prescribed {
            let o = p.environment_offset(0);
            velocity[o] = 0.3;
            velocity[o + 1] = -0.1;
        }
    }
    fn state_weight(&self, s: usize) -> f64 {
        self.base.state_weight(s)
    }
}

/// A [`RandomTransitionModel`] seen without its row-level
/// [`transition_gradient_row`](ParaSdm::transition_gradient_row): the engine takes the trait's
/// default, one per-successor [`transition_gradient`](ParaSdm::transition_gradient) per entry
/// (each re-evaluating its row's softmax). The reference route for the row-level product,
/// and its cost in the benchmark.
#[derive(Debug, Clone, Copy)]
pub struct PerSuccessor<'a>(pub &'a RandomTransitionModel);

impl ParaSdm for PerSuccessor<'_> {
    crate::forward_para_sdm!(0, except transition_gradient_row, transition_hessian_row,
        cost_hessian_vector);
}
