//! Autonomy-aware clustering: facility location where the points do not always go where they
//! are told, and where they end up depends on where the facilities are (docs/math.md §9).
//!
//! States are the points `x_i` (fixed ζ) and one terminal *arrival* state per facility;
//! actions are the K facilities, with manipulable positions `y_j = η_j`. A point told to go to
//! facility `j` arrives at `k` with probability
//!
//! $$p(k\mid i, j) = \begin{cases} 1 - \varepsilon & k = j,\\
//!   \varepsilon\,\dfrac{e^{u_k}}{\sum_{l \ne j} e^{u_l}} & k \ne j,\end{cases}
//!   \qquad u_k = -\frac{a\,\lVert y_j - y_k\rVert^2 + b\,\lVert x_i - y_k\rVert^2}{T},$$
//!
//! and pays `c(i, j, k) = ‖x_i − y_k‖²` for the facility it reaches (γ = 1). So the
//! transitions move with the facilities. With `ε = 0` this is the plain
//! [`Clustering`](crate::models::clustering::Clustering) model.
//!
//! (A tabular file can state the same transitions with its `softmax` expression; this model
//! builds instances from point sets, takes each row's ∂p product in one pass
//! ([`ParaSdm::transition_gradient_row`]) and offers the variant below.)
//!
//! The gradient of `p` is exact; [`AutonomyClustering::without_transition_gradient`] keeps the
//! transitions moving with the facilities but drops `∂p/∂θ` from every gradient (the
//! transitions are treated as constant where the parameters are optimised), for comparison.

use crate::error::{Error, Result};
use crate::model::geometry::squared_distance;
use crate::model::params::{CostGradient, Owner, Parameters, Role};
use crate::models::instances::centroid;
use crate::ParaSdm;

/// How a point strays from the facility it is told to go to (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Autonomy {
    /// `ε ∈ [0, 1]`: the probability of arriving elsewhere.
    pub epsilon: f64,
    /// `a ≥ 0`: weight of the distance from the assigned facility, `‖y_j − y_k‖²`.
    pub facility_weight: f64,
    /// `b ≥ 0`: weight of the distance from the point, `‖x_i − y_k‖²`.
    pub point_weight: f64,
    /// `T > 0`: the softmax temperature.
    pub temperature: f64,
}

impl Default for Autonomy {
    /// `ε = 0.3`, `a = 1`, `b = 0`, `T = 1` (the reference environment's defaults).
    fn default() -> Self {
        Self {
            epsilon: 0.3,
            facility_weight: 1.0,
            point_weight: 0.0,
            temperature: 1.0,
        }
    }
}

/// Points, K facilities and the [`Autonomy`] of the points (see the module docs).
///
/// ```
/// use parasdm::models::autonomy::{Autonomy, AutonomyClustering};
/// use parasdm::{ParaSdm, SoftSolver};
/// let points = [[0.0, 0.0], [1.0, 0.0], [5.0, 5.0]];
/// let model = AutonomyClustering::with_facilities(&points, vec![[0.5, 0.0], [5.0, 4.0]], Autonomy::default())?;
/// let mut solver = SoftSolver::new(&model, 1.0, Default::default())?;
/// solver.solve()?;
/// let gradient = solver.gradient()?; // includes ∂p/∂η: the transitions move with η
/// assert_eq!(gradient.len(), model.parameters().len());
/// # Ok::<(), parasdm::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct AutonomyClustering {
    points: Vec<[f64; 2]>,
    facilities: Vec<[f64; 2]>,
    autonomy: Autonomy,
    /// Whether `∂p/∂θ` enters the gradients.
    transition_gradient: bool,
}

impl AutonomyClustering {
    /// `k` facilities, all starting at the centroid of `points` (annealing splits them).
    pub fn new(points: &[[f64; 2]], k: usize, autonomy: Autonomy) -> Result<Self> {
        Self::with_facilities(points, vec![centroid(points); k], autonomy)
    }

    /// Facilities starting at the given positions.
    pub fn with_facilities(
        points: &[[f64; 2]],
        facilities: Vec<[f64; 2]>,
        autonomy: Autonomy,
    ) -> Result<Self> {
        let invalid = |reason: String| Error::InvalidModel {
            what: "autonomy-aware clustering",
            reason,
        };
        if points.is_empty() || facilities.is_empty() {
            return Err(invalid("needs at least one point and one facility".into()));
        }
        if let Some(i) = points
            .iter()
            .chain(&facilities)
            .position(|p| !(p[0].is_finite() && p[1].is_finite()))
        {
            return Err(invalid(format!("coordinate {i} is not finite")));
        }
        let Autonomy {
            epsilon,
            facility_weight,
            point_weight,
            temperature,
        } = autonomy;
        if !((0.0..=1.0).contains(&epsilon)
            && facility_weight >= 0.0
            && facility_weight.is_finite()
            && point_weight >= 0.0
            && point_weight.is_finite()
            && temperature > 0.0
            && temperature.is_finite())
        {
            return Err(invalid(format!(
                "{autonomy:?}: needs ε ∈ [0, 1], finite weights a, b ≥ 0 and a finite T > 0"
            )));
        }
        Ok(Self {
            points: points.to_vec(),
            facilities,
            autonomy,
            transition_gradient: true,
        })
    }

    /// The same model with `∂p/∂θ` left out of every gradient (the transitions still move
    /// with the facilities: values and costs are the true ones).
    pub fn without_transition_gradient(&self) -> Self {
        Self {
            transition_gradient: false,
            ..self.clone()
        }
    }

    /// The points.
    pub fn points(&self) -> &[[f64; 2]] {
        &self.points
    }

    /// The autonomy of the points.
    pub fn autonomy(&self) -> Autonomy {
        self.autonomy
    }

    /// Number of facilities.
    pub fn num_facilities(&self) -> usize {
        self.facilities.len()
    }

    /// Facility positions in a parameter vector of this model.
    pub fn facility_positions(&self, params: &Parameters) -> Vec<[f64; 2]> {
        (0..self.facilities.len())
            .map(|a| [params.eta(a)[0], params.eta(a)[1]])
            .collect()
    }

    /// The expected hard cost of facility positions `y`: each point told to go to the facility
    /// of least expected cost, `Σ_i min_j Σ_k p(k|i,j) ‖x_i − y_k‖²`.
    pub fn expected_hard_cost(&self, facilities: &[[f64; 2]]) -> f64 {
        let k_count = facilities.len();
        with_scratch(k_count, |probs, _| {
            self.points
                .iter()
                .map(|x| {
                    (0..k_count)
                        .map(|j| {
                            self.arrival(x, |k| &facilities[k][..], j, probs);
                            probs
                                .iter()
                                .zip(facilities)
                                .map(|(p, y)| p * squared_distance(x, y))
                                .sum::<f64>()
                        })
                        .fold(f64::INFINITY, f64::min)
                })
                .sum()
        })
    }

    /// The arrival state of facility `k`.
    fn arrival_state(&self, k: usize) -> usize {
        self.points.len() + k
    }

    /// `out[k] = p(k | x, j)` for facility positions `y(k)` (`out` has one slot per
    /// facility): the softmax over `k ≠ j` with its largest exponent subtracted.
    fn arrival<'y>(&self, x: &[f64], y: impl Fn(usize) -> &'y [f64], j: usize, out: &mut [f64]) {
        let Autonomy {
            epsilon,
            facility_weight,
            point_weight,
            temperature,
        } = self.autonomy;
        if out.len() == 1 {
            out[0] = 1.0;
            return;
        }
        let mut top = f64::NEG_INFINITY;
        for (k, o) in out.iter_mut().enumerate() {
            *o = -(facility_weight * squared_distance(y(j), y(k))
                + point_weight * squared_distance(x, y(k)))
                / temperature;
            if k != j {
                top = top.max(*o);
            }
        }
        let mut total = 0.0;
        for (k, o) in out.iter_mut().enumerate() {
            *o = if k == j { 0.0 } else { (*o - top).exp() };
            total += *o;
        }
        for (k, o) in out.iter_mut().enumerate() {
            *o = if k == j {
                1.0 - epsilon
            } else {
                epsilon * *o / total
            };
        }
    }
}

/// Facilities up to which the per-row scratch lives on the stack.
const STACK_FACILITIES: usize = 32;

/// Calls `f` with `n` zeroed scratch slices, on the stack for `n ≤ STACK_FACILITIES`.
fn with_scratch<R>(n: usize, f: impl FnOnce(&mut [f64], &mut [f64]) -> R) -> R {
    if n <= STACK_FACILITIES {
        let (mut a, mut b) = ([0.0; STACK_FACILITIES], [0.0; STACK_FACILITIES]);
        f(&mut a[..n], &mut b[..n])
    } else {
        f(&mut vec![0.0; n], &mut vec![0.0; n])
    }
}

impl ParaSdm for AutonomyClustering {
    fn num_states(&self) -> usize {
        self.points.len() + self.facilities.len()
    }
    fn num_actions(&self) -> usize {
        self.facilities.len()
    }
    fn discount(&self) -> f64 {
        1.0
    }
    fn is_terminal(&self, s: usize) -> bool {
        s >= self.points.len()
    }
    fn admissible_actions(&self, _s: usize, out: &mut Vec<usize>) {
        out.extend(0..self.facilities.len());
    }
    fn transitions_depend_on_parameters(&self, _s: usize, _a: usize) -> bool {
        true
    }
    fn transitions(&self, s: usize, a: usize, p: &Parameters, out: &mut Vec<(usize, f64)>) {
        with_scratch(self.facilities.len(), |probs, _| {
            self.arrival(p.zeta(s), |k| p.eta(k), a, probs);
            out.extend(
                probs
                    .iter()
                    .enumerate()
                    .map(|(k, &q)| (self.arrival_state(k), q)),
            );
        })
    }
    fn transition_gradient(
        &self,
        s: usize,
        a: usize,
        next: usize,
        p: &Parameters,
        grad: &mut CostGradient,
    ) {
        self.transition_gradient_row(s, a, &[next], &[1.0], p, grad);
    }
    /// `Σ_k f_k ∂p_k = ε Σ_{k≠j} σ_k (f_k − f̄) ∂u_k`, `f̄ = Σ_{k≠j} σ_k f_k` (the `k = j`
    /// entry, `1 − ε`, does not move).
    fn transition_gradient_row(
        &self,
        s: usize,
        a: usize,
        successors: &[usize],
        factors: &[f64],
        p: &Parameters,
        grad: &mut CostGradient,
    ) {
        let k_count = self.facilities.len();
        if !self.transition_gradient || k_count == 1 || self.autonomy.epsilon == 0.0 {
            return;
        }
        with_scratch(k_count, |probs, f| {
            self.arrival(p.zeta(s), |k| p.eta(k), a, probs);
            for (&next, &factor) in successors.iter().zip(factors) {
                if let Some(k) = next.checked_sub(self.points.len()).filter(|&k| k < k_count) {
                    f[k] += factor;
                }
            }
            let Autonomy {
                epsilon,
                facility_weight,
                point_weight,
                temperature,
            } = self.autonomy;
            // σ_k = p_k / ε off the assigned facility
            let mean: f64 = (0..k_count)
                .filter(|&k| k != a)
                .map(|k| probs[k] / epsilon * f[k])
                .sum();
            let (x, yj) = (p.zeta(s), p.eta(a));
            for k in (0..k_count).filter(|&k| k != a) {
                let c = probs[k] * (f[k] - mean);
                if c == 0.0 {
                    continue;
                }
                // ∂u_k = −(a ∂‖y_j − y_k‖² + b ∂‖x_i − y_k‖²)/T
                let yk = p.eta(k);
                let (wa, wb) = (
                    -c * facility_weight / temperature,
                    -c * point_weight / temperature,
                );
                grad.add_squared_distance(Owner::Action(a), yj, Owner::Action(k), yk, wa);
                grad.add_squared_distance(Owner::State(s), x, Owner::Action(k), yk, wb);
            }
        })
    }
    fn parameters(&self) -> Parameters {
        let mut p = Parameters::new(self.num_states(), 2, self.num_actions(), 2);
        for (i, x) in self.points.iter().enumerate() {
            p.zeta_mut(i).copy_from_slice(x);
        }
        for (a, y) in self.facilities.iter().enumerate() {
            p.eta_mut(a).copy_from_slice(y);
            p.set_action_role(a, Role::Manipulable);
        }
        p
    }
    fn cost(&self, s: usize, _a: usize, next: usize, p: &Parameters) -> f64 {
        let k = next - self.points.len();
        squared_distance(p.zeta(s), p.eta(k))
    }
    fn cost_gradient(
        &self,
        s: usize,
        _a: usize,
        next: usize,
        p: &Parameters,
        grad: &mut CostGradient,
    ) {
        let k = next - self.points.len();
        grad.add_squared_distance(Owner::Action(k), p.eta(k), Owner::State(s), p.zeta(s), 1.0);
    }
    fn cost_hessian_vector(
        &self,
        s: usize,
        _a: usize,
        next: usize,
        _p: &Parameters,
        direction: &[f64],
        out: &mut CostGradient,
    ) -> bool {
        let k = next - self.points.len();
        out.add_squared_distance_curvature(Owner::State(s), Owner::Action(k), 1.0, direction);
        true
    }
}
