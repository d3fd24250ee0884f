//! Property tests over random small models: each compares two independent routes.

mod common;

use common::strategies::random_spec;
use parasdm::hard::HardMethod;
use parasdm::models::random::RandomModel;
use parasdm::soft::{LinearSolver, Method};
use parasdm::{solve_hard, CompiledModel, HardSettings, ParaSdm, SoftSettings, SoftSolver};
use proptest::prelude::*;

fn settings(method: Method, linear: LinearSolver) -> SoftSettings {
    SoftSettings::default()
        .tolerance(1e-12)
        .method(method)
        .linear_solver(linear)
}

/// β large enough for γ = 1 random models (all costs ≥ 0.1) to keep the free energy finite.
const BETA: f64 = 8.0;

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn policy_rows_sum_to_one(spec in random_spec(5..40, 1..4, 1..4, &[0.5, 0.9, 0.99, 1.0]), beta in 1.0f64..200.0) {
        let model = RandomModel::new(spec);
        let mut solver = SoftSolver::new(&model, beta, settings(Method::PolicyIteration, LinearSolver::Auto)).unwrap();
        let sol = solver.solve().unwrap().clone();
        let compiled = solver.model();
        for s in 0..compiled.num_states() {
            let rows = compiled.rows(s);
            if rows.is_empty() { continue; }
            let sum: f64 = rows.clone().map(|r| sol.fixed_point.policy[r]).sum();
            prop_assert!((sum - 1.0).abs() < 1e-12, "state {s}: Σμ = {sum}");
            prop_assert!(rows.clone().all(|r| sol.fixed_point.policy[r] >= 0.0 && sol.fixed_point.policy[r] <= 1.0));
        }
        prop_assert!(sol.fixed_point.values.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn value_and_policy_iteration_agree(spec in random_spec(5..40, 1..4, 1..4, &[0.5, 0.9, 0.99, 1.0])) {
        let model = RandomModel::new(spec);
        let vi = SoftSolver::new(&model, BETA, settings(Method::ValueIteration, LinearSolver::Auto)).unwrap().solve().unwrap().clone();
        for linear in [LinearSolver::SparseLu, LinearSolver::Krylov] {
            let pi = SoftSolver::new(&model, BETA, settings(Method::PolicyIteration, linear)).unwrap().solve().unwrap().clone();
            for (a, b) in vi.fixed_point.values.iter().zip(&pi.fixed_point.values) {
                prop_assert!((a - b).abs() <= 1e-9 * (1.0 + a.abs()), "VI {a} vs PI ({linear:?}) {b}");
            }
            // Newton: a handful of steps where value iteration needs many sweeps
            prop_assert!(pi.fixed_point.iterations <= 25, "PI took {} steps ({:?})", pi.fixed_point.iterations, pi.method);
        }
    }

    #[test]
    fn adjoint_matches_per_parameter_and_finite_differences(spec in random_spec(5..40, 1..4, 1..4, &[0.5, 0.9, 0.99, 1.0])) {
        let model = RandomModel::new(spec);
        let mut solver = SoftSolver::new(&model, BETA, settings(Method::PolicyIteration, LinearSolver::SparseLu)).unwrap();
        solver.solve().unwrap();
        let adjoint = solver.gradient().unwrap();
        let reference = solver.gradient_per_parameter().unwrap();
        let scale = adjoint.iter().fold(0.0f64, |m, g| m.max(g.abs())).max(1e-300);
        for (a, r) in adjoint.iter().zip(&reference.gradient) {
            prop_assert!((a - r).abs() <= 1e-8 * scale, "adjoint {a} vs per-parameter {r}");
        }
        // central finite differences of 𝒱 on a few components
        let base = model.parameters();
        let h = 1e-5;
        for theta in (0..base.len()).step_by(1 + base.len() / 6) {
            let mut plus = base.clone();
            plus.as_mut_slice()[theta] += h;
            let mut minus = base.clone();
            minus.as_mut_slice()[theta] -= h;
            solver.set_parameters(&plus).unwrap();
            let fp = solver.solve().unwrap().fixed_point.free_energy;
            solver.set_parameters(&minus).unwrap();
            let fm = solver.solve().unwrap().fixed_point.free_energy;
            let fd = (fp - fm) / (2.0 * h);
            prop_assert!((fd - adjoint[theta]).abs() <= 1e-5 * (1.0 + adjoint[theta].abs()),
                "θ{theta}: finite difference {fd} vs adjoint {}", adjoint[theta]);
        }
    }

    #[test]
    fn directional_derivative_matches_value_jacobian(spec in random_spec(5..40, 1..4, 1..4, &[0.5, 0.9, 0.99, 1.0]), seed in any::<u64>()) {
        let model = RandomModel::new(spec);
        let mut solver = SoftSolver::new(&model, BETA, settings(Method::PolicyIteration, LinearSolver::Auto)).unwrap();
        solver.solve().unwrap();
        let p = model.parameters().len();
        let direction: Vec<f64> = (0..p).map(|i| ((i as u64 + 1).wrapping_mul(seed | 1) % 1000) as f64 / 500.0 - 1.0).collect();
        let dv = solver.directional_derivative(&direction).unwrap();
        let jac = solver.gradient_per_parameter().unwrap().value_jacobian;
        for s in 0..dv.len() {
            let expected: f64 = (0..p).map(|t| jac[(s, t)] * direction[t]).sum();
            prop_assert!((dv[s] - expected).abs() <= 1e-8 * (1.0 + expected.abs()));
        }
    }

    #[test]
    fn large_beta_approaches_the_hard_optimum(spec in random_spec(5..40, 1..4, 1..4, &[0.5, 0.9, 0.99, 1.0])) {
        let model = RandomModel::new(spec);
        let compiled = CompiledModel::new(&model).unwrap();
        let hard = solve_hard(&compiled, &HardSettings::default()).unwrap();
        let hard_vi = solve_hard(&compiled, &HardSettings::default().method(HardMethod::ValueIteration).tolerance(1e-12)).unwrap();
        let mut previous_gap = f64::INFINITY;
        for beta in [1e2, 1e3, 1e4] {
            let mut solver = SoftSolver::new(&model, beta, settings(Method::PolicyIteration, LinearSolver::Auto).tolerance(1e-10)).unwrap();
            let sol = solver.solve().unwrap().clone();
            let gap = sol.fixed_point.values.iter().zip(&hard.evaluation.values).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            // V_soft ≤ V_hard, and the gap shrinks like 1/β
            prop_assert!(sol.fixed_point.values.iter().zip(&hard.evaluation.values).all(|(a, b)| *a <= b + 1e-9));
            prop_assert!(gap <= previous_gap + 1e-12, "gap {gap} did not shrink (was {previous_gap})");
            previous_gap = gap;
            if beta == 1e4 {
                let eval = solver.hard_evaluation().unwrap();
                prop_assert!((eval.cost - hard.evaluation.cost).abs() <= 1e-6 * (1.0 + hard.evaluation.cost.abs()));
                // μ* is nearly deterministic where the optimal action is unique by a margin
                let c = solver.model();
                for s in 0..c.num_states() {
                    let rows: Vec<_> = c.rows(s).collect();
                    if rows.len() < 2 { continue; }
                    let mut q: Vec<f64> = rows.iter().map(|&r| sol.fixed_point.lambda[r]).collect();
                    q.sort_by(f64::total_cmp);
                    if q[1] - q[0] > 1e-2 {
                        let best = rows.iter().copied().min_by(|&a, &b| sol.fixed_point.lambda[a].total_cmp(&sol.fixed_point.lambda[b])).unwrap();
                        prop_assert!(sol.fixed_point.policy[best] > 1.0 - 1e-6);
                    }
                }
            }
        }
        for (a, b) in hard.evaluation.values.iter().zip(&hard_vi.evaluation.values) {
            prop_assert!((a - b).abs() <= 1e-8 * (1.0 + a.abs()), "hard PI {a} vs hard VI {b}");
        }
    }
}
