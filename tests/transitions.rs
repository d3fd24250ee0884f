//! Parameter-dependent transitions (docs/math.md §9): gradients with the ∂p terms against
//! per-parameter solves and central finite differences, the in-place refresh against a model
//! compiled fresh at the new parameters, and the typed error of a row off the simplex.

use parasdm::models::random::{RandomModel, RandomModelSpec};
use parasdm::models::random_transitions::{PerSuccessor, RandomTransitionModel};
use parasdm::soft::{LinearSolver, Method};
use parasdm::{
    CompiledModel, CostGradient, Error, HardSettings, HardSolver, ParaSdm, Parameters, Role,
    SoftSettings, SoftSolver,
};
use proptest::prelude::*;

mod common;
use common::strategies::random_spec;
use common::{central_difference, At};

fn spec() -> impl Strategy<Value = (RandomModelSpec, f64, f64)> {
    (
        random_spec(5..25, 1..4, 2..5, &[0.5, 0.9, 0.98]),
        0.3f64..1.0,
        prop_oneof![Just(0.0), Just(6.0), Just(14.0)],
    )
}

fn settings() -> SoftSettings {
    SoftSettings::default()
        .tolerance(1e-13)
        .method(Method::PolicyIteration)
        .linear_solver(LinearSolver::SparseLu)
}

const BETA: f64 = 3.0;

fn model_of((spec, share, depth): (RandomModelSpec, f64, f64)) -> RandomTransitionModel {
    RandomTransitionModel::new(RandomModel::new(spec), share, depth, Role::Manipulable)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn adjoint_matches_per_parameter_and_finite_differences(spec in spec()) {
        let model = model_of(spec);
        let mut solver = SoftSolver::new(&model, BETA, settings()).unwrap();
        prop_assume!(solver.model().transitions_depend_on_parameters());
        solver.solve().unwrap();
        let adjoint = solver.gradient().unwrap();
        let reference = solver.gradient_per_parameter().unwrap().gradient;
        let scale = adjoint.iter().fold(0.0f64, |m, g| m.max(g.abs()));
        for (i, (a, r)) in adjoint.iter().zip(&reference).enumerate() {
            prop_assert!((a - r).abs() <= 1e-9 * scale, "θ{i}: adjoint {a} vs per-parameter {r}");
        }
        let base = model.parameters();
        let wind = base.environment_offset(0);
        // every component of the wind and of the first action, a few of the states
        let picked: Vec<usize> = (0..base.len())
            .filter(|&i| i >= wind || i == base.eta_offset(0) || i % 7 == 0)
            .collect();
        for i in picked {
            let fd = central_difference(&mut solver, &base, i, 1e-5);
            prop_assert!((fd - adjoint[i]).abs() <= 1e-6 * scale.max(1.0),
                "θ{i}: finite difference {fd} vs adjoint {} (scale {scale})", adjoint[i]);
        }
    }

    #[test]
    fn directional_derivative_matches_finite_differences_of_values(spec in spec(), seed in any::<u64>()) {
        let model = model_of(spec);
        let mut solver = SoftSolver::new(&model, BETA, settings()).unwrap();
        solver.solve().unwrap();
        let base = model.parameters();
        let d: Vec<f64> = (0..base.len())
            .map(|i| ((i as u64 + 1).wrapping_mul(seed | 1) % 1000) as f64 / 500.0 - 1.0)
            .collect();
        let dv = solver.directional_derivative(&d).unwrap();
        let h = 1e-5;
        let mut values_at = |x: f64| {
            let mut p = base.clone();
            p.as_mut_slice().iter_mut().zip(&d).for_each(|(t, di)| *t += x * di);
            solver.set_parameters(&p).unwrap();
            solver.solve().unwrap().fixed_point.values.clone()
        };
        let (plus, minus) = (values_at(h), values_at(-h));
        let scale = dv.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        for s in 0..dv.len() {
            let fd = (plus[s] - minus[s]) / (2.0 * h);
            prop_assert!((dv[s] - fd).abs() <= 1e-6 * scale, "state {s}: {} vs {fd}", dv[s]);
        }
    }

    #[test]
    fn refreshed_probabilities_match_a_fresh_compile(spec in spec(), shift in -1.0f64..1.0) {
        let model = model_of(spec);
        let mut moved = model.parameters();
        let wind = moved.environment_offset(0);
        moved.as_mut_slice()[wind] += shift;
        moved.as_mut_slice()[0] -= 0.5 * shift;
        let mut compiled = CompiledModel::new(&model).unwrap();
        compiled.set_parameters(&moved).unwrap();
        let fresh_model = At(&model, moved.clone());
        let fresh = CompiledModel::new(&fresh_model).unwrap();
        prop_assert_eq!(compiled.num_entries(), fresh.num_entries());
        for k in 0..fresh.num_entries() {
            prop_assert_eq!(compiled.successor(k), fresh.successor(k));
            prop_assert!((compiled.probability(k) - fresh.probability(k)).abs() <= 1e-15);
        }
        for r in 0..fresh.num_rows() {
            prop_assert!((compiled.row_plogp(r) - fresh.row_plogp(r)).abs() <= 1e-14);
            prop_assert!((compiled.row_cost(r) - fresh.row_cost(r)).abs() <= 1e-12);
        }
        // the soft and hard solvers moved to θ agree with those built at θ
        let mut soft = SoftSolver::new(&model, BETA, settings()).unwrap();
        soft.solve().unwrap();
        soft.set_parameters(&moved).unwrap();
        let v = soft.solve().unwrap().fixed_point.values.clone();
        let mut soft_fresh = SoftSolver::new(&fresh_model, BETA, settings()).unwrap();
        let w = soft_fresh.solve().unwrap().fixed_point.values.clone();
        let scale = w.iter().fold(1.0f64, |m, x| m.max(x.abs()));
        for s in 0..v.len() {
            prop_assert!((v[s] - w[s]).abs() <= 1e-10 * scale);
        }
        let mut hard = HardSolver::new(&model, HardSettings::default()).unwrap();
        hard.solve().unwrap();
        hard.set_parameters(&moved).unwrap();
        let h = hard.solve().unwrap().evaluation.values;
        let hf = HardSolver::new(&fresh_model, HardSettings::default()).unwrap().solve().unwrap().evaluation.values;
        for s in 0..h.len() {
            prop_assert!((h[s] - hf[s]).abs() <= 1e-9 * scale, "hard V({s}) {} vs {}", h[s], hf[s]);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// The model's row-at-once vector-Jacobian product against the trait's default built from
    /// its per-successor derivatives, in the adjoint gradient and in a directional derivative.
    #[test]
    fn row_transition_gradient_matches_the_per_successor_default(spec in spec(), seed in any::<u64>()) {
        let model = model_of(spec);
        let per_entry = PerSuccessor(&model);
        let mut row = SoftSolver::new(&model, BETA, settings()).unwrap();
        let mut entry = SoftSolver::new(&per_entry, BETA, settings()).unwrap();
        prop_assume!(row.model().transitions_depend_on_parameters());
        row.solve().unwrap();
        entry.solve().unwrap();
        let (g_row, g_entry) = (row.gradient().unwrap(), entry.gradient().unwrap());
        let scale = g_entry.iter().fold(1.0f64, |m, g| m.max(g.abs()));
        for (i, (a, b)) in g_row.iter().zip(&g_entry).enumerate() {
            prop_assert!((a - b).abs() <= 1e-12 * scale, "θ{i}: row {a} vs per successor {b}");
        }
        let d: Vec<f64> = (0..g_row.len())
            .map(|i| ((i as u64 + 3).wrapping_mul(seed | 1) % 997) as f64 / 498.5 - 1.0)
            .collect();
        let (d_row, d_entry) = (row.directional_derivative(&d).unwrap(), entry.directional_derivative(&d).unwrap());
        let scale = d_entry.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        for (s, (a, b)) in d_row.iter().zip(&d_entry).enumerate() {
            prop_assert!((a - b).abs() <= 1e-12 * scale, "state {s}: row {a} vs per successor {b}");
        }
    }
}

/// Two states and a terminal: from 0 the move reaches the terminal state with `p = θ` (the
/// environment block) and falls back to 1 otherwise; 1 goes to the terminal state surely.
struct Leaky;

impl ParaSdm for Leaky {
    fn num_states(&self) -> usize {
        3
    }
    fn num_actions(&self) -> usize {
        1
    }
    fn discount(&self) -> f64 {
        1.0
    }
    fn is_terminal(&self, s: usize) -> bool {
        s == 2
    }
    fn admissible_actions(&self, _s: usize, out: &mut Vec<usize>) {
        out.push(0)
    }
    fn transitions_depend_on_parameters(&self, s: usize, _a: usize) -> bool {
        s == 0
    }
    fn transitions(&self, s: usize, _a: usize, p: &Parameters, out: &mut Vec<(usize, f64)>) {
        if s == 0 {
            let q = p.environment(0)[0];
            out.extend([(2, q), (1, 1.0 - q)]);
        } else {
            out.push((2, 1.0));
        }
    }
    fn transition_gradient(
        &self,
        s: usize,
        _a: usize,
        n: usize,
        _p: &Parameters,
        g: &mut CostGradient,
    ) {
        if s == 0 {
            g.add_environment(0, &[if n == 2 { 1.0 } else { -1.0 }]);
        }
    }
    fn parameters(&self) -> Parameters {
        let mut p = Parameters::none(3, 1);
        p.add_environment("success", &[1.0], Role::Manipulable)
            .unwrap();
        p
    }
    fn cost(&self, s: usize, _a: usize, _n: usize, _p: &Parameters) -> f64 {
        [1.0, 5.0][s]
    }
    fn cost_gradient(&self, _: usize, _: usize, _: usize, _: &Parameters, _: &mut CostGradient) {}
}

#[test]
fn a_row_off_the_simplex_is_a_typed_error_and_the_parameters_stay() {
    let mut solver = SoftSolver::new(&Leaky, 1.0, SoftSettings::default()).unwrap();
    let mut p = Leaky.parameters();
    p.environment_mut(0)[0] = 1.25;
    let err = solver.set_parameters(&p).unwrap_err();
    match &err {
        Error::TransitionOffSimplex {
            state,
            action,
            parameters,
            ..
        } => {
            assert_eq!((*state, *action), (0, 0));
            assert!(parameters.contains("success = [1.25]"), "{parameters}");
        }
        other => panic!("expected TransitionOffSimplex, got {other:?}"),
    }
    assert_eq!(solver.model().parameters().environment(0), &[1.0]);
    // the zero entry of the dependent row was kept: moving into the interior works
    p.environment_mut(0)[0] = 0.5;
    solver.set_parameters(&p).unwrap();
    let v = solver.solve().unwrap().fixed_point.values.clone();
    // V(1) = 5 and V(0) = 1 + 0.5 · 5 + entropy (β = 1, γ = 1): (1/β) Σ p log p = -ln 2
    assert!(
        (v[0] - (1.0 + 2.5 - std::f64::consts::LN_2)).abs() < 1e-9,
        "{v:?}"
    );
    // ∂V(0)/∂θ = -V(1) + (γ/β) log(θ/(1-θ)) = -5 at θ = 1/2
    let g = solver.gradient().unwrap();
    assert!((g[0] + 5.0).abs() < 1e-9, "{g:?}");
}
