//! The hard solvers' routes against each other: value iteration, Howard policy iteration with
//! exact (LU) evaluations, policy iteration with inexact deflated-sweep evaluations (the
//! iterative route, Jacobi, Gauss–Seidel and the two mixed), modified policy iteration, and the
//! BiCGSTAB policy evaluation (soft solves and occupancies with `LinearSolver::Krylov` against
//! `SparseLu`), with action elimination against value iteration that keeps every action; and
//! a reused [`HardSolver`] against one-off solves.

use parasdm::hard::{HardMethod, SweepOrder};
use parasdm::models::random::{RandomModel, RandomModelSpec};
use parasdm::soft::{Decomposition, LinearSolver, Method};
use parasdm::{
    solve_hard, CompiledModel, Error, HardSettings, HardSolver, SoftSettings, SoftSolver,
};
use proptest::prelude::*;

fn spec() -> impl Strategy<Value = RandomModelSpec> {
    (
        20usize..300,
        1usize..5,
        1usize..5,
        prop_oneof![Just(0.5), Just(0.9), Just(0.95), Just(0.99)],
        0usize..3,
        any::<u64>(),
    )
        .prop_map(
            |(states, k, m, discount, terminal_states, seed)| RandomModelSpec {
                states,
                actions_per_state: k,
                actions: k + 1,
                successors_per_row: m,
                terminal_states,
                discount,
                distance_weight: 0.3,
                seed,
            },
        )
}

fn hard(method: HardMethod, linear_solver: LinearSolver) -> HardSettings {
    HardSettings::default()
        .method(method)
        .linear_solver(linear_solver)
        .tolerance(1e-12)
}

/// `max_s |a_s - b_s| / (1 + |b_s|)`.
fn max_rel(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / (1.0 + y.abs()))
        .fold(0.0, f64::max)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    /// Every hard route reaches the same V* (Bellman residual 1e-12, so each is within
    /// 1e-12 / (1 - γ) ≤ 1e-10 of it) and a policy of the same cost.
    #[test]
    fn hard_routes_agree(spec in spec(), sweeps in 1usize..30) {
        let model = RandomModel::new(spec);
        let compiled = CompiledModel::new(&model).unwrap();
        // the reference keeps every action; the others drop the ones proven non-optimal
        let vi = solve_hard(&compiled, &(hard(HardMethod::ValueIteration, LinearSolver::Auto)).action_elimination(false)).unwrap();
        let vi_eliminating = solve_hard(&compiled, &hard(HardMethod::ValueIteration, LinearSolver::Auto)).unwrap();
        let exact = solve_hard(&compiled, &hard(HardMethod::PolicyIteration, LinearSolver::SparseLu)).unwrap();
        let inexact = solve_hard(&compiled, &(hard(HardMethod::PolicyIteration, LinearSolver::Krylov)).sweep_order(SweepOrder::Jacobi)).unwrap();
        let gauss_seidel = solve_hard(&compiled, &(hard(HardMethod::PolicyIteration, LinearSolver::Krylov)).sweep_order(SweepOrder::GaussSeidel)).unwrap();
        // Auto: Jacobi for the inexact evaluations and Gauss–Seidel for the final one (on more
        // than one rayon thread)
        let mixed = solve_hard(&compiled, &hard(HardMethod::PolicyIteration, LinearSolver::Krylov)).unwrap();
        let mpi = solve_hard(&compiled, &(hard(HardMethod::ModifiedPolicyIteration, LinearSolver::Auto)).partial_sweeps(sweeps)).unwrap();
        prop_assert_eq!(vi.eliminated_actions, 0);
        for (name, sol) in [("eliminating value iteration", &vi_eliminating), ("LU policy iteration", &exact), ("inexact policy iteration", &inexact), ("Gauss-Seidel policy iteration", &gauss_seidel), ("Auto-order policy iteration", &mixed), ("modified policy iteration", &mpi)] {
            let d = max_rel(&sol.evaluation.values, &vi.evaluation.values);
            prop_assert!(d <= 1e-9, "{name} is {d:e} off value iteration");
            prop_assert!(sol.residual <= 1e-12, "{name}: residual {}", sol.residual);
            prop_assert!((sol.evaluation.cost - vi.evaluation.cost).abs() <= 1e-9 * (1.0 + vi.evaluation.cost.abs()));
        }
        // the inexact evaluations cost no more improvement steps than the text-book count
        // plus a few for the tolerance, and modified PI no fewer than Howard's
        for sol in [&inexact, &gauss_seidel, &mixed] {
            prop_assert!(sol.iterations <= exact.iterations + 6, "{} vs {}", sol.iterations, exact.iterations);
        }
        // (both on the whole model: by components the counts add up per component)
        let mpi_whole = solve_hard(&compiled, &(hard(HardMethod::ModifiedPolicyIteration, LinearSolver::Auto)).partial_sweeps(sweeps).decomposition(Decomposition::WholeModel)).unwrap();
        prop_assert!(mpi_whole.iterations + 1 >= exact.iterations);
    }

    /// Soft policy iteration and the occupancy (a transposed solve) by BiCGSTAB on the compact
    /// policy matrix agree with the sparse LU.
    #[test]
    fn krylov_agrees_with_lu(spec in spec(), beta in 1.0f64..100.0) {
        let model = RandomModel::new(spec);
        let run = |linear_solver| {
            let mut solver = SoftSolver::new(&model, beta, SoftSettings::default().tolerance(1e-12).method(Method::PolicyIteration).linear_solver(linear_solver)).unwrap();
            let sol = solver.solve().unwrap().clone();
            let w = solver.occupancy().unwrap();
            let h = solver.hard_evaluation().unwrap();
            (sol, w, h)
        };
        let (lu, w_lu, h_lu) = run(LinearSolver::SparseLu);
        let (kr, w_kr, h_kr) = run(LinearSolver::Krylov);
        prop_assert!(max_rel(&kr.fixed_point.values, &lu.fixed_point.values) <= 1e-9);
        prop_assert!(max_rel(&w_kr, &w_lu) <= 1e-8);
        prop_assert!(max_rel(&h_kr.values, &h_lu.values) <= 1e-9);
    }
}

/// Large enough for the parallel kernels (several chunks of states): the parallel and serial
/// solves give bit-identical values (per-chunk partial results are combined in chunk order;
/// policy iteration with either sweep order), and modified policy iteration with zero partial
/// sweeps is value iteration.
#[test]
fn parallel_is_bit_identical_to_serial() {
    let model = RandomModel::new(RandomModelSpec {
        states: 20_000,
        terminal_states: 1,
        discount: 0.95,
        seed: 7,
        ..Default::default()
    });
    let compiled = CompiledModel::new(&model).unwrap();
    for (method, sweep_order) in [
        (HardMethod::PolicyIteration, SweepOrder::Jacobi),
        (HardMethod::PolicyIteration, SweepOrder::GaussSeidel),
        (HardMethod::ModifiedPolicyIteration, SweepOrder::Auto),
        (HardMethod::ValueIteration, SweepOrder::Auto),
    ] {
        let run = |parallel| {
            solve_hard(
                &compiled,
                &HardSettings::default()
                    .method(method)
                    .parallel(parallel)
                    .sweep_order(sweep_order)
                    .tolerance(1e-10),
            )
            .unwrap()
        };
        let (a, b) = (run(true), run(false));
        assert_eq!(
            a.evaluation.values, b.evaluation.values,
            "{method:?} {sweep_order:?}"
        );
        assert_eq!(a.iterations, b.iterations);
    }
    let vi = solve_hard(
        &compiled,
        &HardSettings::default()
            .method(HardMethod::ValueIteration)
            .tolerance(1e-10),
    )
    .unwrap();
    let mpi0 = solve_hard(
        &compiled,
        &HardSettings::default()
            .method(HardMethod::ModifiedPolicyIteration)
            .partial_sweeps(0)
            .tolerance(1e-10),
    )
    .unwrap();
    assert_eq!(vi.evaluation.values, mpi0.evaluation.values);
    assert_eq!(vi.iterations, mpi0.iterations);
}

/// One [`HardSolver`] runs every method in turn, three times each: every cold solve repeats
/// the one-off `solve_hard` exactly (the buffers it keeps carry nothing from one solve into the
/// next, whichever method ran before). After the parameters move, a warm solve reaches the
/// values of a cold one (both within `tolerance / (1 - γ)` of V*) in fewer steps.
#[test]
fn a_reused_hard_solver_repeats_one_off_solves_and_warm_starts() {
    let model = RandomModel::new(RandomModelSpec {
        states: 20_000,
        terminal_states: 1,
        discount: 0.95,
        seed: 11,
        ..Default::default()
    });
    let compiled = CompiledModel::new(&model).unwrap();
    let settings = |method| HardSettings::default().method(method).tolerance(1e-10);
    let methods = [
        HardMethod::PolicyIteration,
        HardMethod::ModifiedPolicyIteration,
        HardMethod::ValueIteration,
    ];
    let one_off: Vec<_> = methods
        .iter()
        .map(|&m| solve_hard(&compiled, &settings(m)).unwrap())
        .collect();
    let mut solver = HardSolver::new(&model, settings(HardMethod::PolicyIteration)).unwrap();
    for _ in 0..3 {
        for (&method, expected) in methods.iter().zip(&one_off) {
            solver.set_settings(settings(method)).unwrap();
            solver.clear_warm_start();
            assert_eq!(&solver.solve().unwrap(), expected, "{method:?}");
        }
    }
    // every position moves by its own small step (a common shift would leave the costs,
    // which depend on distances, unchanged)
    let base = solver.model().parameters().clone();
    let mut moved = base.clone();
    for s in 0..moved.num_states() {
        moved.zeta_mut(s)[0] += 0.02 * ((s % 7) as f64 / 7.0 - 0.5);
    }
    let max_diff = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    };
    for (method, before) in methods.into_iter().zip(&one_off) {
        solver.set_settings(settings(method)).unwrap();
        // solved at the old parameters (the solver's matrix then holds their costs), moved,
        // solved warm: against a cold solve at the new parameters
        solver.set_parameters(&base).unwrap();
        solver.clear_warm_start();
        solver.solve().unwrap();
        solver.set_parameters(&moved).unwrap();
        let warm = solver.solve().unwrap().clone();
        solver.clear_warm_start();
        let cold = solver.solve().unwrap().clone();
        let d = max_diff(&warm.evaluation.values, &cold.evaluation.values);
        assert!(
            d <= 2.0 * 1e-10 / 0.05,
            "{method:?}: warm is {d:e} off cold"
        );
        assert!(warm.residual <= 1e-10);
        let shift = max_diff(&cold.evaluation.values, &before.evaluation.values);
        assert!(shift > 1e-4, "the move left the values ({shift:e})");
        assert!(
            warm.iterations < cold.iterations,
            "{method:?}: warm {} steps, cold {}",
            warm.iterations,
            cold.iterations
        );
    }
    // a warm start of the wrong length or with a NaN is refused
    for bad in [vec![0.0; 3], vec![f64::NAN; 20_000]] {
        assert!(matches!(
            solver.set_warm_start(&bad),
            Err(Error::InvalidArgument {
                name: "warm start",
                ..
            })
        ));
    }
}

/// With γ = 1 a warm start is ignored (policy iteration starts from a proper policy), so a
/// warm solve is the cold one.
#[test]
fn an_undiscounted_hard_solver_ignores_the_warm_start() {
    let model = RandomModel::new(RandomModelSpec {
        states: 500,
        terminal_states: 2,
        discount: 1.0,
        seed: 3,
        ..Default::default()
    });
    let mut solver = HardSolver::new(&model, HardSettings::default()).unwrap();
    let cold = solver.solve().unwrap().clone();
    let warm = solver.solve().unwrap().clone();
    assert_eq!(warm, cold);
    assert_eq!(
        cold,
        solve_hard(solver.model(), &HardSettings::default()).unwrap()
    );
}

/// Soft policy iteration at a very large β (where Newton's fast region is only ~γ/β wide and
/// the solve may finish by value iteration) converges, and its values lie within the
/// entropy bound `(γ/β) ln|A| / (1 - γ)` below the hard optimum.
#[test]
fn soft_policy_iteration_at_huge_beta_meets_the_hard_optimum() {
    for seed in 0..4 {
        let model = RandomModel::new(RandomModelSpec {
            states: 3_000,
            terminal_states: 1,
            discount: 0.95,
            seed,
            ..Default::default()
        });
        let compiled = CompiledModel::new(&model).unwrap();
        let hard = solve_hard(&compiled, &HardSettings::default().tolerance(1e-12)).unwrap();
        let beta = 1e9;
        let mut solver = SoftSolver::new(
            &model,
            beta,
            SoftSettings::default()
                .tolerance(1e-11)
                .method(Method::PolicyIteration),
        )
        .unwrap();
        let sol = solver.solve().unwrap().clone();
        assert_eq!(sol.method, Method::PolicyIteration);
        let bound = 0.95 / beta * 4f64.ln() / 0.05;
        for (soft, exact) in sol.fixed_point.values.iter().zip(&hard.evaluation.values) {
            assert!(
                *soft <= exact + 1e-9 && *soft >= exact - bound - 1e-9,
                "seed {seed}: soft {soft} vs hard {exact}"
            );
        }
    }
}
