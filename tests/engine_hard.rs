//! The hard solvers' routes against each other: value iteration, Howard policy iteration with
//! exact (LU) evaluations, policy iteration with inexact deflated-sweep evaluations (the
//! iterative route, Jacobi, Gauss–Seidel and the two mixed), modified policy iteration, and the
//! BiCGSTAB policy evaluation (soft solves and occupancies with `LinearSolver::Krylov` against
//! `SparseLu`), with action elimination against value iteration that keeps every action; and
//! a reused [`HardSolver`] against one-off solves; and models whose absorbing states are
//! written as self-loops rather than as terminal states (the array form of other MDP
//! libraries) against the same models with those states terminal.

use parasdm::hard::{HardMethod, SweepOrder};
use parasdm::models::random::{RandomModel, RandomModelSpec};
use parasdm::soft::{Decomposition, LinearSolver, Method};
use parasdm::{
    solve_hard, CompiledModel, CostGradient, Error, HardSettings, HardSolver, ParaSdm, Parameters,
    SoftSettings, SoftSolver,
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

/// `inner` with some states made absorbing: `stay_cost[s] = Some(c)` gives state `s` (terminal
/// in `inner` or not) the actions `0..num_actions`, each staying with probability 1 at cost
/// `c · (1 + a)`.
struct SelfLoops {
    inner: RandomModel,
    stay_cost: Vec<Option<f64>>,
}

impl SelfLoops {
    /// `inner` with its terminal states written as zero-cost self-loops.
    fn for_terminals(inner: RandomModel) -> Self {
        let stay_cost = (0..inner.num_states())
            .map(|s| inner.is_terminal(s).then_some(0.0))
            .collect();
        Self { inner, stay_cost }
    }
}

impl ParaSdm for SelfLoops {
    fn num_states(&self) -> usize {
        self.inner.num_states()
    }
    fn num_actions(&self) -> usize {
        self.inner.num_actions()
    }
    fn discount(&self) -> f64 {
        self.inner.discount()
    }
    fn is_terminal(&self, s: usize) -> bool {
        self.stay_cost[s].is_none() && self.inner.is_terminal(s)
    }
    fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
        match self.stay_cost[s] {
            Some(_) => out.extend(0..self.num_actions()),
            None => self.inner.admissible_actions(s, out),
        }
    }
    fn transitions(&self, s: usize, a: usize, p: &Parameters, out: &mut Vec<(usize, f64)>) {
        match self.stay_cost[s] {
            Some(_) => out.push((s, 1.0)),
            None => self.inner.transitions(s, a, p, out),
        }
    }
    fn parameters(&self) -> Parameters {
        self.inner.parameters()
    }
    fn cost(&self, s: usize, a: usize, next: usize, p: &Parameters) -> f64 {
        match self.stay_cost[s] {
            Some(c) => c * (1 + a) as f64,
            None => self.inner.cost(s, a, next, p),
        }
    }
    fn cost_gradient(&self, s: usize, a: usize, n: usize, p: &Parameters, g: &mut CostGradient) {
        if self.stay_cost[s].is_none() {
            self.inner.cost_gradient(s, a, n, p, g);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    /// With some states absorbing (self-loops at zero or positive cost), every hard route
    /// reaches value iteration's V*, and an absorbing state's value is `min_a c/(1 − γ)`.
    #[test]
    fn hard_routes_agree_with_absorbing_self_loops(spec in spec(), stays in proptest::collection::vec(prop_oneof![3 => Just(None), 1 => Just(Some(0.0)), 1 => (0.1f64..2.0).prop_map(Some)], 300), sweeps in 1usize..30) {
        let inner = RandomModel::new(RandomModelSpec { terminal_states: 1, ..spec });
        let n = inner.num_states();
        let model = SelfLoops { inner, stay_cost: stays[..n].to_vec() };
        let compiled = CompiledModel::new(&model).unwrap();
        let vi = solve_hard(&compiled, &hard(HardMethod::ValueIteration, LinearSolver::Auto).action_elimination(false)).unwrap();
        let gamma = spec.discount;
        for (s, c) in model.stay_cost.iter().enumerate() {
            if let Some(c) = c {
                let exact = c / (1.0 - gamma);
                prop_assert!((vi.evaluation.values[s] - exact).abs() <= 1e-9 * (1.0 + exact), "state {s}");
            }
        }
        for order in [SweepOrder::Jacobi, SweepOrder::GaussSeidel, SweepOrder::Auto] {
            for parallel in [false, true] {
                let settings = hard(HardMethod::PolicyIteration, LinearSolver::Krylov).sweep_order(order).parallel(parallel);
                let pi = solve_hard(&compiled, &settings).unwrap();
                let d = max_rel(&pi.evaluation.values, &vi.evaluation.values);
                prop_assert!(d <= 1e-9, "{order:?} PI is {d:e} off value iteration");
                // a reused solver after a warm start rewrites rows in place: the same V*
                let mut solver = HardSolver::new(&model, settings).unwrap();
                solver.set_warm_start(&vec![1.0; n]).unwrap();
                let warm = solver.solve().unwrap();
                let d = max_rel(&warm.evaluation.values, &vi.evaluation.values);
                prop_assert!(d <= 1e-9, "{order:?} warm PI is {d:e} off value iteration");
            }
        }
        for (name, settings) in [("LU policy iteration", hard(HardMethod::PolicyIteration, LinearSolver::SparseLu)), ("modified policy iteration", hard(HardMethod::ModifiedPolicyIteration, LinearSolver::Auto).partial_sweeps(sweeps))] {
            let sol = solve_hard(&compiled, &settings).unwrap();
            let d = max_rel(&sol.evaluation.values, &vi.evaluation.values);
            prop_assert!(d <= 1e-9, "{name} is {d:e} off value iteration");
        }
    }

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

/// An absorbing zero-cost state written as self-loops costs hard policy iteration nothing: the
/// same improvement steps and values as the same model with that state terminal (swept as a
/// row, its error shrank by only γ per sweep, and on 10⁵ states policy iteration took 16
/// steps instead of 10).
#[test]
fn self_loops_cost_policy_iteration_no_more_than_a_terminal_state() {
    let inner = RandomModel::new(RandomModelSpec {
        states: 20_000,
        terminal_states: 1,
        discount: 0.95,
        seed: 2024,
        ..Default::default()
    });
    for parallel in [false, true] {
        let settings = HardSettings::default()
            .method(HardMethod::PolicyIteration)
            .parallel(parallel)
            .tolerance(1e-9);
        let terminal = solve_hard(&CompiledModel::new(&inner).unwrap(), &settings).unwrap();
        let model = SelfLoops::for_terminals(inner.clone());
        let looping = solve_hard(&CompiledModel::new(&model).unwrap(), &settings).unwrap();
        assert_eq!(
            looping.iterations, terminal.iterations,
            "parallel {parallel}"
        );
        let d = max_rel(&looping.evaluation.values, &terminal.evaluation.values);
        assert!(d <= 1e-12, "parallel {parallel}: {d:e}");
    }
}
