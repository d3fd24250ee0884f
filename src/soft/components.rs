//! The soft fixed point component by component (docs/math.md §10).
//!
//! In the order of the support graph's strongly connected components (sinks first) every
//! successor outside a component `C` is already solved, so `C`'s values solve a soft Bellman
//! equation of their own, with the solved values as constants:
//!
//! * a **trivial** component (one state, no self-loop) is one exact backup
//!   `V(s) = -(γ/β) log Σ_a e^{-(β/γ)Λ(s,a)}`, done for a whole run of them at once (the
//!   layered schedule of the `components` module: the vectorised sweep on their contiguous
//!   rows, which also gives their Gibbs policy);
//! * a **cyclic** one is solved by soft policy iteration restricted to `C`: Gibbs improvement,
//!   then the exact evaluation `(I - γP_μ)_{CC} V_C = r_μ + γ P_μ(C, ·) V` outside `C`, by the
//!   LU of the block (dense up to `DENSE_BLOCK_MAX` states). With γ < 1, a Newton iteration
//!   that stops improving finishes by value iteration on `C`; [`Method::ValueIteration`]
//!   runs value iteration on every component.
//!
//! With γ = 1 each cyclic component gets the whole-model route's divergence tests: a value
//! past the runaway bound, or a converged policy that stays in `C` more than
//! `MAX_EXPECTED_STEPS` steps per state of the model, `(I - P_μ)_{CC} L = 1`, is
//! [`Error::Divergence`] naming a state of `C`.

use super::flows::{BlockFactors, Flows, NoTerms};
use super::{
    runaway_index, FixedPoint, Method, SoftSolution, SoftSolver, DISCOUNTED_STALL_STEPS,
    DRIFT_WINDOW, MAX_EXPECTED_STEPS, STALL_STEPS,
};
use crate::engine::bellman;
use crate::engine::block_triangular::BlockFactor;
use crate::engine::components::{Components, Step};
use crate::error::{Error, Result};

/// What the components' solves add up to.
#[derive(Default)]
struct Tally {
    /// Single-state backups.
    backups: usize,
    /// Most policy-iteration steps (or value-iteration sweeps) of one component.
    iterations: usize,
    /// Largest final residual.
    residual: f64,
    /// `max(1, |V|)` over the states solved so far: the magnitude a component's `Λ` is
    /// computed with, which scales its stopping threshold (as `‖T(V)‖_∞` does for the whole
    /// model).
    scale: f64,
    /// The runaway bound of γ = 1, computed when a value first exceeds its floor `1e6`
    /// (it costs a pass over the rows, and most solves never need it).
    bound: Option<f64>,
}

impl SoftSolver<'_> {
    /// Solves component by component (see the module docs), from `warm` if given.
    pub(super) fn solve_by_components(&mut self, warm: Option<&[f64]>) -> Result<SoftSolution> {
        let comps = self.model.components();
        match warm {
            Some(w) => self.v.copy_from_slice(w),
            None => self.v.fill(0.0),
        }
        let t = self.temperature();
        let mut tally = Tally {
            scale: 1.0,
            ..Tally::default()
        };
        for &step in comps.schedule() {
            let (first, end) = match step {
                Step::Cyclic(c) => {
                    self.solve_cyclic(&comps, c as usize, warm.is_some(), &mut tally)?;
                    continue;
                }
                Step::Trivial { first, end } => (first as usize, end as usize),
            };
            // every successor of the run is final: one exact backup of all its states
            let rows = self.model.rows_ref().state_rows;
            let (r0, r1) = (rows[first] as usize, rows[end] as usize);
            let out = bellman::BackupOut {
                values: &mut self.tv[first..end],
                lambda: &mut self.lambda[r0..r1],
                policy: Some(&mut self.policy[r0..r1]),
            };
            bellman::soft_backup_states(
                &self.model,
                t,
                &self.v,
                first..end,
                out,
                self.settings.parallel,
            );
            let values = &self.tv[first..end];
            if let Some(i) = values.iter().position(|x| !x.is_finite()) {
                return Err(self.divergence_in(&[(first + i) as u32], &[values[i]]));
            }
            tally.scale = values.iter().fold(tally.scale, |m, x| m.max(x.abs()));
            self.v[first..end].copy_from_slice(values);
            tally.backups += end - first;
        }
        // the runs' backups gave their policy; the cyclic components' from their Λ and V
        for &step in comps.schedule() {
            if let Step::Cyclic(c) = step {
                self.gibbs_component(comps.states(c as usize), true);
            }
        }
        let method = match self.settings.method {
            Method::ValueIteration => Method::ValueIteration,
            _ => Method::PolicyIteration,
        };
        Ok(SoftSolution {
            fixed_point: self.fixed_point(tally.iterations, tally.residual),
            sweeps: tally.backups.div_ceil(self.model.num_states().max(1)),
            linear_iterations: 0,
            method,
            linear_solver: None,
        })
    }

    /// The occupancy `w = (I - γP_π)⁻ᵀ ρ` of the row policy `policy` (as
    /// [`occupancy_at`](Self::occupancy_at)), by components without assembling `I - γP_π`
    /// (docs/math.md §10; the `flows` module). `at_solution` says that `policy` is the
    /// solution's: the block factors of its cyclic components are then those the solve
    /// left, or kept for the next call.
    pub(crate) fn occupancy_by_components(
        &mut self,
        policy: &[f64],
        values: &[f64],
        at_solution: bool,
    ) -> Result<Vec<f64>> {
        let mut fresh = BlockFactors::default();
        let factors = if at_solution {
            &mut self.block_factors
        } else {
            &mut fresh
        };
        let flows = Flows {
            model: &self.model,
            policy,
            parallel: self.settings.parallel,
        };
        let w = flows.run(factors, &mut self.flow_scratch, &NoTerms, &mut [])?;
        self.check_occupancy(&w, values)?;
        Ok(w)
    }

    /// The adjoint gradient `∂𝒱/∂θ` of the solution `point` in the same pass as its
    /// occupancy (docs/math.md §3, §10), when the model's costs are squared distances with a
    /// constant rest ([`CompiledModel::squared_distance_gradient`]'s condition): `None`
    /// otherwise, or should a component come out non-finite (the caller's per-transition
    /// route then names the transition at fault).
    pub(crate) fn gradient_by_components(
        &mut self,
        point: &FixedPoint,
    ) -> Result<Option<Vec<f64>>> {
        if !self.model.model().squared_distance_rest_is_constant() {
            return Ok(None);
        }
        let Some(terms) = self.model.squared_distances()? else {
            return Ok(None);
        };
        let Self {
            model,
            settings,
            block_factors,
            flow_scratch,
            ..
        } = self;
        let x = model.parameters().as_slice();
        let mut grad = vec![0.0; x.len()];
        let flows = Flows {
            model,
            policy: &point.policy,
            parallel: settings.parallel,
        };
        let (factors, scratch) = (block_factors, flow_scratch);
        let w = match terms.dim() {
            1 => flows.run(factors, scratch, &terms.entry_gradient::<1>(x), &mut grad),
            2 => flows.run(factors, scratch, &terms.entry_gradient::<2>(x), &mut grad),
            3 => flows.run(factors, scratch, &terms.entry_gradient::<3>(x), &mut grad),
            _ => flows.run(factors, scratch, &terms.entry_gradient::<0>(x), &mut grad),
        }?;
        self.check_occupancy(&w, &point.values)?;
        Ok(grad.iter().all(|g| g.is_finite()).then_some(grad))
    }

    /// [`Error::Divergence`] naming the state of `states` whose value (in `values`, same
    /// order) is non-finite or else largest in magnitude.
    fn divergence_in(&self, states: &[u32], values: &[f64]) -> Error {
        let i = runaway_index(values);
        Error::Divergence {
            beta: self.beta,
            state: states[i] as usize,
            value: values[i],
            cause: self.divergence_cause(),
        }
    }

    /// The values `tv` of component `c`'s states, in its order.
    fn component_values(&self, states: &[u32]) -> Vec<f64> {
        states.iter().map(|&s| self.tv[s as usize]).collect()
    }

    /// Solves cyclic component `c` into `v` and `tv` (its final values in both), `lambda` and
    /// its rows of the log policy: from the present `v` when `warm`, and from the uniform
    /// policy's values when that fails or there is no warm start.
    fn solve_cyclic(
        &mut self,
        comps: &Components,
        c: usize,
        warm: bool,
        tally: &mut Tally,
    ) -> Result<()> {
        let states = comps.states(c);
        let value_iteration = self.settings.method == Method::ValueIteration;
        if self.exact_existence {
            // γ = 1, deterministic: the partition function decides divergence exactly and
            // gives the values, which the iteration then only polishes
            match self.partition_component(comps, c, warm) {
                Ok(()) => return self.iterate_component(comps, c, value_iteration, tally),
                Err(Error::LinearSolve { .. }) => {}
                Err(e) => return Err(e),
            }
        }
        if warm {
            let start: Vec<f64> = states.iter().map(|&s| self.v[s as usize]).collect();
            match self.iterate_component(comps, c, value_iteration, tally) {
                Ok(()) => return Ok(()),
                Err(Error::Divergence { .. } | Error::LinearSolve { .. })
                | Err(Error::NotConverged { .. }) => {
                    for (&s, &x) in states.iter().zip(&start) {
                        self.v[s as usize] = x;
                    }
                }
                Err(e) => return Err(e),
            }
        }
        let undiscounted = self.model.gamma() == 1.0;
        let started = if undiscounted {
            self.evaluate_component_uniform(comps, c)
        } else {
            states.iter().for_each(|&s| self.v[s as usize] = 0.0);
            Ok(())
        };
        match started.and_then(|_| self.iterate_component(comps, c, value_iteration, tally)) {
            // from the proper uniform policy, a singular evaluation or a stall at γ = 1 is V
            // running away
            Err(Error::LinearSolve { .. } | Error::NotConverged { .. }) if undiscounted => {
                let values = self.component_values(states);
                Err(self.divergence_in(states, &values))
            }
            other => other,
        }
    }

    /// Newton (or, with `value_iteration`, value iteration) on component `c` from the present
    /// `v` (see the module docs).
    fn iterate_component(
        &mut self,
        comps: &Components,
        c: usize,
        value_iteration: bool,
        tally: &mut Tally,
    ) -> Result<()> {
        let states = comps.states(c);
        let s = self.settings;
        let undiscounted = self.model.gamma() == 1.0;
        let (mut best, mut stalled) = (f64::INFINITY, 0);
        let mut checkpoint: Vec<f64> = Vec::new();
        let mut sweeping = value_iteration;
        // value iteration at γ = 1: the values at the start of the present drift window
        let mut window: (Vec<f64>, f64) = (Vec::new(), f64::INFINITY);
        for it in 0..=s.max_iterations {
            let residual = self.backup_component(states);
            tally.backups += states.len();
            let values = self.component_values(states);
            // (the bound is at least 1e6: below that no value can pass it)
            let runaway = undiscounted && values.iter().any(|x| x.abs() > 1e6) && {
                let bound = *tally.bound.get_or_insert_with(|| self.runaway_bound());
                values.iter().any(|x| x.abs() > bound)
            };
            if runaway || values.iter().any(|x| !x.is_finite()) {
                return Err(self.divergence_in(states, &values));
            }
            let scale = values.iter().fold(tally.scale, |m, x| m.max(x.abs()));
            if residual <= s.tolerance * scale {
                for &st in states {
                    self.v[st as usize] = self.tv[st as usize];
                }
                tally.iterations = tally.iterations.max(it);
                tally.residual = tally.residual.max(residual);
                tally.scale = scale;
                if undiscounted {
                    self.check_component_terminates(comps, c)?;
                }
                return Ok(());
            }
            if it > 0 && residual < best {
                (best, stalled) = (residual, 0);
                checkpoint.clear();
                checkpoint.extend(states.iter().map(|&st| self.v[st as usize]));
            } else if it > 0 {
                stalled += 1;
            }
            if !sweeping && !undiscounted && stalled >= DISCOUNTED_STALL_STEPS {
                // Newton overshoots (very large β): value iteration from the best iterate
                for (&st, &x) in states.iter().zip(&checkpoint) {
                    self.v[st as usize] = x;
                }
                sweeping = true;
                continue;
            }
            if it == s.max_iterations || (!sweeping && stalled >= STALL_STEPS) {
                return Err(Error::NotConverged {
                    method: if sweeping {
                        Method::ValueIteration.name()
                    } else {
                        Method::PolicyIteration.name()
                    },
                    iterations: it,
                    residual,
                    tolerance: s.tolerance,
                });
            }
            if sweeping && undiscounted && it % DRIFT_WINDOW == 0 {
                // a divergent γ = 1 iteration drifts down at a constant rate (as in the
                // whole-model value iteration)
                let drift = window
                    .0
                    .iter()
                    .zip(&values)
                    .map(|(w, v)| w - v)
                    .fold(0.0, f64::max);
                let window_sweeps = DRIFT_WINDOW as f64;
                if residual >= 0.9 * window.1 && drift >= 0.5 * window_sweeps * residual {
                    return Err(self.divergence_in(states, &values));
                }
                window = (values, residual);
            }
            for &st in states {
                self.v[st as usize] = self.tv[st as usize];
            }
            if !sweeping {
                self.gibbs_component(states, false);
                self.evaluate_component(comps, c)?;
            }
        }
        unreachable!("the loop returns at its last iteration")
    }

    /// γ = 1 and one successor per row: the exact values of cyclic component `c` from its
    /// partition function (the whole-model form is the `partition` module's). With
    /// `Z'(s) = e^{-β(V(s) - h(s))}` for reference values `h`,
    ///
    /// `Z'(s) = Σ_{a: σ ∈ C} K'(s,a) Z'(σ) + Σ_{a: σ ∉ C} e^{-β(c(s,a) + V(σ) - h(s))}`,
    /// `K'(s,a) = e^{-β(c(s,a) + h(σ) - h(s))}`,
    ///
    /// and a finite fixed point exists iff `(I - K')_{CC} x = 1` has a positive solution. The
    /// reference is the warm start (when `warm`; only its successes are trusted), else the
    /// hard optimum of `C` with the values outside fixed (0 if that has none); a reference
    /// that scales a weight past 1e6 is a [`Error::LinearSolve`]. Leaves the values in `v`.
    fn partition_component(&mut self, comps: &Components, c: usize, warm: bool) -> Result<()> {
        let states = comps.states(c);
        if warm {
            let h: Vec<f64> = states.iter().map(|&s| self.v[s as usize]).collect();
            if let Ok(true) = self.partition_with(comps, c, &h) {
                return Ok(());
            }
        }
        let saved: Vec<f64> = states.iter().map(|&s| self.v[s as usize]).collect();
        self.hard_rows.resize(
            self.model.num_states(),
            crate::engine::policy_matrix::NO_ROW,
        );
        let settings = crate::hard::HardSettings::default();
        let hard = crate::hard::components::policy_iteration(
            &self.model,
            comps,
            c,
            &settings,
            &mut self.v,
            &mut self.hard_rows,
        );
        let h: Vec<f64> = match hard {
            Ok(_) => states.iter().map(|&s| self.v[s as usize]).collect(),
            Err(_) => vec![0.0; states.len()],
        };
        for (&s, &x) in states.iter().zip(&saved) {
            self.v[s as usize] = x;
        }
        if self.partition_with(comps, c, &h)? {
            return Ok(());
        }
        Err(Error::Divergence {
            beta: self.beta,
            state: states[0] as usize,
            value: f64::NEG_INFINITY,
            cause: self.divergence_cause(),
        })
    }

    /// [`partition_component`](Self::partition_component) with the reference `h` (in the
    /// component's order): `false` where the system has no positive solution (the free
    /// energy diverges; the caller names the cause, which costs a pass over the model, only
    /// when it reports it).
    fn partition_with(&mut self, comps: &Components, c: usize, h: &[f64]) -> Result<bool> {
        let states = comps.states(c);
        let beta = self.beta;
        let mut exits = Vec::with_capacity(states.len());
        let mut too_large = false;
        for (&s, &hs) in states.iter().zip(h) {
            let mut b = 0.0;
            for r in self.model.rows(s as usize) {
                let next = self.model.successor(self.model.entries(r).start);
                let cost = self.model.row_cost(r);
                if comps.component_of(next) == c {
                    let w = (-beta * (cost + h[comps.local(next)] - hs)).exp();
                    too_large |= !(w <= 1e6);
                    self.policy[r] = w;
                } else {
                    b += (-beta * (cost + self.v[next] - hs)).exp();
                }
            }
            too_large |= !(b <= 1e300);
            exits.push(b);
        }
        if too_large {
            return Err(Error::LinearSolve {
                reason: "the reference values scale the partition function out of range".into(),
            });
        }
        let factor = BlockFactor::new(&self.model, comps, c, &self.policy)?;
        let mut x = vec![1.0; states.len()];
        factor.solve_in_place(&mut x, false);
        factor.solve_in_place(&mut exits, false);
        let positive = |y: &[f64]| y.iter().all(|v| *v > 0.0 && v.is_finite());
        if !(positive(&x) && positive(&exits)) {
            return Ok(false);
        }
        for ((&s, &hs), &z) in states.iter().zip(h).zip(&exits) {
            self.v[s as usize] = hs - z.ln() / beta;
        }
        Ok(true)
    }

    /// `tv = T(v)` and `lambda = Λ(v)` on `states`; returns `max |T(v) - v|` over them.
    fn backup_component(&mut self, states: &[u32]) -> f64 {
        let t = self.temperature();
        let mut worst = 0.0f64;
        for &s in states {
            let s = s as usize;
            let value = bellman::soft_backup_state(&self.model, t, &self.v, s, &mut self.lambda);
            self.tv[s] = value;
            worst = crate::engine::max_nan(worst, (value - self.v[s]).abs());
        }
        worst
    }

    /// The Gibbs policy of `lambda` and `tv` on the rows of `states`: `log μ` (or `μ` when
    /// `exponentiate`) into `policy`.
    fn gibbs_component(&mut self, states: &[u32], exponentiate: bool) {
        let bog = self.temperature().beta_over_gamma;
        for &s in states {
            let s = s as usize;
            for r in self.model.rows(s) {
                let log_mu = -bog * (self.lambda[r] - self.tv[s]);
                self.policy[r] = if exponentiate { log_mu.exp() } else { log_mu };
            }
        }
    }

    /// `v_C ← V_μ` on component `c` for the uniform policy `μ(a|s) = 1/|A(s)|`.
    fn evaluate_component_uniform(&mut self, comps: &Components, c: usize) -> Result<()> {
        for &s in comps.states(c) {
            let rows = self.model.rows(s as usize);
            let share = (1.0 / rows.len().max(1) as f64).ln();
            for r in rows {
                self.policy[r] = share;
            }
        }
        self.evaluate_component(comps, c)
    }

    /// Evaluates the policy whose logarithm is in `policy` (turned into μ in place) on
    /// component `c`: `(I - γP_μ)_{CC} v_C = r_μ + γ P_μ(C, ·) v` outside `C`.
    fn evaluate_component(&mut self, comps: &Components, c: usize) -> Result<()> {
        let t = self.temperature();
        let states = comps.states(c);
        let mut rhs = Vec::with_capacity(states.len());
        for &s in states {
            let mut r_mu = 0.0;
            for r in self.model.rows(s as usize) {
                let log_mu = self.policy[r];
                let mu = log_mu.exp();
                self.policy[r] = mu;
                let outside: f64 = self
                    .model
                    .entries(r)
                    .filter(|&k| comps.component_of(self.model.successor(k)) != c)
                    .map(|k| self.model.probability(k) * self.v[self.model.successor(k)])
                    .sum();
                r_mu += mu
                    * (self.model.row_cost(r)
                        + t.gamma_over_beta * (self.model.row_plogp(r) + log_mu)
                        + t.gamma * outside);
            }
            rhs.push(r_mu);
        }
        BlockFactor::new(&self.model, comps, c, &self.policy)?.solve_in_place(&mut rhs, false);
        if let Some(i) = rhs.iter().position(|x| !x.is_finite()) {
            return Err(Error::LinearSolve {
                reason: format!(
                    "the policy-evaluation system of a component is singular: V({}) = {}",
                    states[i], rhs[i]
                ),
            });
        }
        for (&s, &x) in states.iter().zip(&rhs) {
            self.v[s as usize] = x;
        }
        Ok(())
    }

    /// With γ = 1: the expected number of steps the solved Gibbs policy stays in component
    /// `c`, `(I - P_μ)_{CC} L = 1`, is at most `MAX_EXPECTED_STEPS` per state of the model,
    /// else V is running away ([`Error::Divergence`] naming a state of `c`).
    fn check_component_terminates(&mut self, comps: &Components, c: usize) -> Result<()> {
        let states = comps.states(c);
        self.gibbs_component(states, true);
        let mut steps = vec![1.0; states.len()];
        let factor = BlockFactor::new(&self.model, comps, c, &self.policy)?;
        factor.solve_in_place(&mut steps, false);
        // the block at the component's final policy: the occupancy and gradient at the
        // solution reuse it
        self.block_factors.insert(c as u32, factor);
        let limit = MAX_EXPECTED_STEPS * self.model.num_states() as f64;
        if steps.iter().all(|x| x.abs() <= limit) {
            Ok(())
        } else {
            let values = self.component_values(states);
            Err(self.divergence_in(states, &values))
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::error::{DivergenceCause, Error};
    use crate::models::relay::RelayNetwork;
    use crate::{Decomposition, Role, SoftSettings, SoftSolver};

    fn cause(solver: &mut SoftSolver) -> DivergenceCause {
        match solver.solve() {
            Err(Error::Divergence { cause, .. }) => cause,
            other => panic!("expected a divergence, got {other:?}"),
        }
    }

    /// Two coincident relays hop to each other at cost 0, a loop of non-positive cost that
    /// diverges at every β: the diagnosis names it; switched off, the divergence is still
    /// reported but without it; switched on again, named again.
    #[test]
    fn divergences_name_their_cause_unless_the_diagnosis_is_off() {
        let relays = vec![[1.0, 0.0], [1.0, 0.0]];
        let net = RelayNetwork::new(&[[0.0, 0.0]], relays, [3.0, 0.0], 1.0, Role::Fixed).unwrap();
        let settings = SoftSettings::default().decomposition(Decomposition::Components);
        let mut solver = SoftSolver::new(&net, 2.0, settings).unwrap();
        let named = cause(&mut solver);
        assert!(
            matches!(named, DivergenceCause::NonPositiveCycle { .. }),
            "{named:?}"
        );
        solver.set_divergence_diagnosis(false);
        assert_eq!(cause(&mut solver), DivergenceCause::Entropy);
        solver.set_divergence_diagnosis(true);
        assert_eq!(cause(&mut solver), named);
    }
}
