//! A seeded generator of random sparse para-SDMs, for tests and benchmarks.
//!
//! States carry 2-d positions ζ_s and actions a scalar η_a; the cost of a transition is
//!
//! $$c(s,a,s') = b_{s a s'} + w\,\lVert \zeta_s - \zeta_{s'} \rVert^2 + \eta_a^2,$$
//!
//! with a random base cost `b ∈ [0.1, 1.1)` and weight `w` ([`RandomModelSpec::distance_weight`]);
//! its gradient and its (constant) second derivative are exact.
//! Successors are drawn uniformly (a random sparse graph: the hard case for a direct LU),
//! except that the first successor of every row lies *ahead* (a higher index, terminal states
//! last): every policy then reaches a terminal state, so models with γ = 1 are proper.

use crate::model::geometry::squared_distance;
use crate::model::params::{CostGradient, Owner, Parameters, Role};
use crate::model::ParaSdm;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Shape of a random model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RandomModelSpec {
    /// Number of states (the last `terminal_states` are terminal).
    pub states: usize,
    /// Admissible actions per non-terminal state (drawn from `actions` without repetition).
    pub actions_per_state: usize,
    /// Total number of actions `M ≥ actions_per_state`.
    pub actions: usize,
    /// Successors per `(s, a)` row (with repetition merged by the engine).
    pub successors_per_row: usize,
    /// Terminal states (at least 1 when `discount = 1`).
    pub terminal_states: usize,
    /// Discount γ.
    pub discount: f64,
    /// Weight `w` of the squared distance in the cost (0 for a parameter-free cost).
    pub distance_weight: f64,
    /// Seed of the generator.
    pub seed: u64,
}

impl Default for RandomModelSpec {
    fn default() -> Self {
        Self {
            states: 100,
            actions_per_state: 4,
            actions: 4,
            successors_per_row: 4,
            terminal_states: 1,
            discount: 0.95,
            distance_weight: 0.1,
            seed: 0,
        }
    }
}

/// A random sparse para-SDM (see the module docs).
///
/// ```
/// use parasdm::models::random::{RandomModel, RandomModelSpec};
/// let model = RandomModel::new(RandomModelSpec { states: 50, seed: 7, ..Default::default() });
/// let solution = parasdm::SoftSolver::new(&model, 1.0, Default::default())?.solve()?.clone();
/// let scale = solution.fixed_point.values.iter().fold(1.0f64, |m, v| m.max(v.abs()));
/// assert!(solution.fixed_point.residual <= 1e-10 * scale);
/// # Ok::<(), parasdm::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct RandomModel {
    spec: RandomModelSpec,
    /// Admissible actions of state `s`: `actions[s * k .. (s+1) * k]`.
    actions: Vec<u32>,
    /// Successors of row `(s, i)`: `succ[(s * k + i) * m ..][..m]`.
    succ: Vec<u32>,
    prob: Vec<f64>,
    base: Vec<f64>,
    params: Parameters,
}

impl RandomModel {
    /// Draws a model. Roles: every third state's position is manipulable, every third
    /// (offset one) prescribed (moving with a fixed random velocity), the rest fixed; action
    /// parameters are manipulable.
    pub fn new(spec: RandomModelSpec) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
        let (n, k, m) = (spec.states, spec.actions_per_state, spec.successors_per_row);
        let k = k.min(spec.actions).max(1);
        let mut actions = Vec::with_capacity(n * k);
        let mut pool: Vec<u32> = (0..spec.actions as u32).collect();
        for _ in 0..n {
            for i in 0..k {
                let j = rng.random_range(i..pool.len());
                pool.swap(i, j);
            }
            actions.extend_from_slice(&pool[..k]);
        }
        let rows = n * k;
        let mut succ = Vec::with_capacity(rows * m);
        let mut prob = Vec::with_capacity(rows * m);
        let mut base = Vec::with_capacity(rows * m);
        let mut weights = vec![0.0; m];
        for row in 0..rows {
            let s = (row / k) as u32;
            let mut total = 0.0;
            for w in weights.iter_mut() {
                *w = 0.05 + rng.random::<f64>();
                total += *w;
            }
            for (j, w) in weights.iter().enumerate() {
                let ahead = (s + 1).min(n as u32 - 1);
                succ.push(if j == 0 {
                    rng.random_range(ahead..n as u32)
                } else {
                    rng.random_range(0..n as u32)
                });
                prob.push(w / total);
                base.push(0.1 + rng.random::<f64>());
            }
        }
        let mut params = Parameters::new(n, 2, spec.actions, 1);
        for s in 0..n {
            let x = [rng.random::<f64>(), rng.random::<f64>()];
            params.zeta_mut(s).copy_from_slice(&x);
            params.set_state_role(
                s,
                match s % 3 {
                    0 => Role::Manipulable,
                    1 => Role::Prescribed,
                    _ => Role::Fixed,
                },
            );
        }
        for a in 0..spec.actions {
            params.eta_mut(a)[0] = 0.5 * (rng.random::<f64>() - 0.5);
            params.set_action_role(a, Role::Manipulable);
        }
        Self {
            spec: RandomModelSpec {
                actions_per_state: k,
                ..spec
            },
            actions,
            succ,
            prob,
            base,
            params,
        }
    }

    /// The spec it was drawn from.
    pub fn spec(&self) -> &RandomModelSpec {
        &self.spec
    }

    fn row_index(&self, s: usize, a: usize) -> Option<usize> {
        let k = self.spec.actions_per_state;
        self.actions[s * k..(s + 1) * k]
            .iter()
            .position(|&x| x as usize == a)
            .map(|i| s * k + i)
    }

    /// Successors and probabilities of the row `(s, a)`, if `a` is admissible in `s`.
    pub(crate) fn row(&self, s: usize, a: usize) -> Option<(&[u32], &[f64])> {
        let m = self.spec.successors_per_row;
        self.row_index(s, a).map(|r| {
            (
                &self.succ[r * m..(r + 1) * m],
                &self.prob[r * m..(r + 1) * m],
            )
        })
    }

    /// Base cost `b(s, a, s')` (the first matching successor of the row).
    fn base_cost(&self, s: usize, a: usize, next: usize) -> f64 {
        let m = self.spec.successors_per_row;
        self.row_index(s, a)
            .and_then(|r| {
                (r * m..(r + 1) * m)
                    .find(|&j| self.succ[j] as usize == next)
                    .map(|j| self.base[j])
            })
            .unwrap_or(0.0)
    }
}

impl ParaSdm for RandomModel {
    fn num_states(&self) -> usize {
        self.spec.states
    }
    fn num_actions(&self) -> usize {
        self.spec.actions
    }
    fn discount(&self) -> f64 {
        self.spec.discount
    }
    fn is_terminal(&self, s: usize) -> bool {
        s + self.spec.terminal_states >= self.spec.states
    }
    fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
        let k = self.spec.actions_per_state;
        out.extend(self.actions[s * k..(s + 1) * k].iter().map(|&a| a as usize));
    }
    fn transitions(&self, s: usize, a: usize, _params: &Parameters, out: &mut Vec<(usize, f64)>) {
        if let Some((succ, prob)) = self.row(s, a) {
            out.extend(succ.iter().zip(prob).map(|(&t, &p)| (t as usize, p)));
        }
    }
    fn parameters(&self) -> Parameters {
        self.params.clone()
    }
    fn cost(&self, s: usize, a: usize, next: usize, p: &Parameters) -> f64 {
        let d2 = squared_distance(p.zeta(s), p.zeta(next));
        self.base_cost(s, a, next) + self.spec.distance_weight * d2 + p.eta(a)[0].powi(2)
    }
    fn cost_gradient(
        &self,
        s: usize,
        a: usize,
        next: usize,
        p: &Parameters,
        grad: &mut CostGradient,
    ) {
        if s != next {
            let (x, y) = (Owner::State(s), Owner::State(next));
            let w = self.spec.distance_weight;
            grad.add_squared_distance(x, p.zeta(s), y, p.zeta(next), w);
        }
        grad.add_eta(a, &[2.0 * p.eta(a)[0]]);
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
        let w = self.spec.distance_weight;
        if s != next {
            out.add_squared_distance_curvature(Owner::State(s), Owner::State(next), w, direction);
        }
        out.add_eta(a, &[2.0 * direction[p.eta_offset(a)]]);
        true
    }
    fn prescribed_velocity(&self, p: &Parameters, _t: f64, velocity: &mut [f64]) {
        for s in (0..self.spec.states).filter(|&s| p.state_role(s) == Role::Prescribed) {
            let o = p.zeta_offset(s);
            velocity[o] = (s as f64 * 0.37).sin();
            velocity[o + 1] = (s as f64 * 0.73).cos();
        }
    }
}
