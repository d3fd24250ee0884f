//! Capacity-constrained policies: hand-checkable instances, the two routes against each
//! other, infeasible and near-infeasible sets, and the gradient against finite differences.

mod common;

use common::busiest_capacities as random_capacities;
use common::strategies::random_spec;
use parasdm::capacity::{
    ConstrainedPolicySolver, ConstrainedSettings, ConstrainedSolver, Constraint, LinearTerm,
    PolicyRoute, PolicySettings,
};
use parasdm::models::random::{RandomModel, RandomModelSpec};
use parasdm::{
    CompiledModel, CostGradient, Error, ParaSdm, Parameters, Role, SoftSettings, SoftSolver,
};
use proptest::prelude::*;

/// Users `0..u` pick a relay `u..u+k` (actions `0..k`) or, if `direct`, the base (action
/// `k`); relays go to the base (action `k`). Costs are squared distances; the relays'
/// positions are manipulable, the users' prescribed.
struct Star {
    users: Vec<[f64; 2]>,
    relays: Vec<[f64; 2]>,
    base: [f64; 2],
    direct: bool,
    weights: Vec<f64>,
    gamma: f64,
}

impl Star {
    fn new(users: &[[f64; 2]], relays: &[[f64; 2]], direct: bool) -> Self {
        Self {
            users: users.to_vec(),
            relays: relays.to_vec(),
            base: [0.0, 0.0],
            direct,
            weights: vec![1.0; users.len() + relays.len() + 1],
            gamma: 1.0,
        }
    }
    fn u(&self) -> usize {
        self.users.len()
    }
    fn k(&self) -> usize {
        self.relays.len()
    }
    fn relay(&self, j: usize) -> usize {
        self.u() + j
    }
    fn base_state(&self) -> usize {
        self.u() + self.k()
    }
}

impl ParaSdm for Star {
    fn num_states(&self) -> usize {
        self.u() + self.k() + 1
    }
    fn num_actions(&self) -> usize {
        self.k() + 1
    }
    fn discount(&self) -> f64 {
        self.gamma
    }
    fn is_terminal(&self, s: usize) -> bool {
        s == self.base_state()
    }
    fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
        if s < self.u() {
            out.extend(0..self.k());
            if self.direct {
                out.push(self.k());
            }
        } else {
            out.push(self.k());
        }
    }
    fn transitions(&self, _s: usize, a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
        out.push((
            if a < self.k() {
                self.relay(a)
            } else {
                self.base_state()
            },
            1.0,
        ));
    }
    fn parameters(&self) -> Parameters {
        let mut p = Parameters::new(self.num_states(), 2, self.num_actions(), 0);
        for (s, x) in self.users.iter().chain(&self.relays).enumerate() {
            p.zeta_mut(s).copy_from_slice(x);
        }
        p.zeta_mut(self.base_state()).copy_from_slice(&self.base);
        for j in 0..self.k() {
            p.set_state_role(self.relay(j), Role::Manipulable);
        }
        for s in 0..self.u() {
            p.set_state_role(s, Role::Prescribed);
        }
        p
    }
    fn cost(&self, s: usize, _a: usize, next: usize, p: &Parameters) -> f64 {
        let (x, y) = (p.zeta(s), p.zeta(next));
        (x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2)
    }
    fn cost_gradient(
        &self,
        s: usize,
        _a: usize,
        next: usize,
        p: &Parameters,
        g: &mut CostGradient,
    ) {
        let (x, y) = (p.zeta(s), p.zeta(next));
        let d = [2.0 * (x[0] - y[0]), 2.0 * (x[1] - y[1])];
        g.add_zeta(s, &d);
        g.add_zeta(next, &[-d[0], -d[1]]);
    }
    fn state_weight(&self, s: usize) -> f64 {
        self.weights[s]
    }
}

fn settings(route: PolicyRoute) -> ConstrainedSettings {
    ConstrainedSettings::default()
        .soft(SoftSettings::default().tolerance(1e-10).max_iterations(200))
        .policy(PolicySettings::default().route(route))
}

fn capacity(state: usize, c: f64) -> Constraint {
    Constraint::Capacity { state, capacity: c }
}

/// Two users, one UAV of capacity `c`, users may go to the base directly.
fn two_users() -> Star {
    Star::new(&[[1.0, 1.0], [1.0, -1.0]], &[[1.0, 0.0]], true)
}

/// Checks the KKT conditions of a constrained solution against its own Λ and prices:
/// primal feasibility, complementary slackness, and the Gibbs form with shifted costs.
fn assert_kkt(
    model: &CompiledModel,
    caps: &[(usize, f64)],
    sol_policy: &[f64],
    lambda: &[f64],
    prices: &[f64],
    beta: f64,
) {
    let tau = model.gamma() / beta;
    for (j, &(r, c)) in caps.iter().enumerate() {
        let load: f64 = (0..model.num_rows())
            .map(|row| {
                model
                    .entries(row)
                    .filter(|&k| model.successor(k) == r)
                    .map(|k| model.probability(k) * sol_policy[row])
                    .sum::<f64>()
            })
            .sum();
        assert!(
            load <= c + 1e-6,
            "constraint {j}: load {load} > capacity {c}"
        );
        assert!(prices[j] >= 0.0);
        assert!(
            prices[j] * (c - load) <= 1e-6 * (1.0 + prices[j]),
            "complementary slackness {j}: price {} slack {}",
            prices[j],
            c - load
        );
    }
    for s in 0..model.num_states() {
        let rows = model.rows(s);
        if rows.is_empty() {
            continue;
        }
        let shifted: Vec<f64> = rows
            .clone()
            .map(|row| {
                let q: f64 = caps
                    .iter()
                    .zip(prices)
                    .map(|(&(r, _), p)| {
                        p * model
                            .entries(row)
                            .filter(|&k| model.successor(k) == r)
                            .map(|k| model.probability(k))
                            .sum::<f64>()
                    })
                    .sum();
                lambda[row] + q
            })
            .collect();
        let m = shifted.iter().copied().fold(f64::INFINITY, f64::min);
        let z: f64 = shifted.iter().map(|x| (-(x - m) / tau).exp()).sum();
        for (i, row) in rows.enumerate() {
            let gibbs = (-(shifted[i] - m) / tau).exp() / z;
            assert!(
                (gibbs - sol_policy[row]).abs() <= 1e-8,
                "state {s} row {row}: μ = {} but the Gibbs form gives {gibbs}",
                sol_policy[row]
            );
        }
    }
}

#[test]
fn slack_capacity_equals_unconstrained_gibbs() {
    let model = two_users();
    for beta in [0.5, 5.0, 50.0, 1e3] {
        let soft = SoftSolver::new(&model, beta, SoftSettings::default().tolerance(1e-10))
            .unwrap()
            .solve()
            .unwrap()
            .clone();
        for route in [PolicyRoute::Fast, PolicyRoute::Clarabel] {
            let caps = [capacity(model.relay(0), 5.0)];
            let sol = ConstrainedSolver::new(&model, &caps, beta, settings(route))
                .unwrap()
                .solve()
                .unwrap()
                .clone();
            assert_eq!(sol.prices, vec![0.0], "β = {beta}, {route:?}");
            for (a, b) in sol.fixed_point.policy.iter().zip(&soft.fixed_point.policy) {
                assert!(
                    (a - b).abs() <= 1e-8,
                    "β = {beta}, {route:?}: μ {a} vs Gibbs {b}"
                );
            }
            for (a, b) in sol.fixed_point.values.iter().zip(&soft.fixed_point.values) {
                assert!((a - b).abs() <= 1e-8, "β = {beta}, {route:?}: V {a} vs {b}");
            }
        }
    }
}

#[test]
fn slack_capacity_raw_clarabel_policy_is_gibbs() {
    // without the polish, Clarabel's own μ must still match the Gibbs policy
    let model = two_users();
    let compiled = CompiledModel::new(&model).unwrap();
    let beta = 2.0;
    let soft = SoftSolver::new(&model, beta, SoftSettings::default().tolerance(1e-10))
        .unwrap()
        .solve()
        .unwrap()
        .clone();
    let policy = PolicySettings::default()
        .route(PolicyRoute::Clarabel)
        .polish(false)
        .conic_tolerance(1e-10);
    let mut solver =
        ConstrainedPolicySolver::new(&compiled, &[capacity(model.relay(0), 5.0)], policy).unwrap();
    let sol = solver
        .solve(&compiled, &soft.fixed_point.lambda, beta)
        .unwrap();
    for (a, b) in sol.policy.iter().zip(&soft.fixed_point.policy) {
        // an interior-point μ is accurate to about the square root of its gap
        assert!((a - b).abs() <= 1e-5, "raw Clarabel μ {a} vs Gibbs {b}");
    }
    assert!(sol.prices[0] <= 1e-6);
}

#[test]
fn two_users_one_uav_split_evenly() {
    // symmetric users: Λ(uav) = 1 + 1 = 2 (hop to the UAV, then UAV to the base), Λ(base) = 2
    // + ... : users at (1, ±1), UAV at (1, 0), base at the origin: Λ(uav) = 1 + 1 = 2,
    // Λ(base) = 2; move the UAV closer to make it preferred
    let mut model = two_users();
    model.relays[0] = [0.5, 0.0];
    // Λ(uav) = |(1,1)-(0.5,0)|² + |(0.5,0)|² = 1.25 + 0.25 = 1.5 ; Λ(base) = 2
    for route in [PolicyRoute::Fast, PolicyRoute::Clarabel] {
        for beta in [10.0, 1e2, 1e4, 1e5] {
            let caps = [capacity(model.relay(0), 1.0)];
            let mut solver = ConstrainedSolver::new(&model, &caps, beta, settings(route)).unwrap();
            let sol = solver.solve().unwrap().clone();
            assert!(
                (sol.fixed_point.policy[0] - 0.5).abs() < 1e-9,
                "{route:?} β = {beta}: μ = {}",
                sol.fixed_point.policy[0]
            );
            assert!(
                (sol.prices[0] - 0.5).abs() < 1e-9,
                "{route:?} β = {beta}: λ = {}",
                sol.prices[0]
            );
            assert!((sol.loads[0] - 1.0).abs() < 1e-9);
            // V(user) = Σ μ (Λ + τ log μ) = 1.5·0.5 + 2·0.5 - τ log 2
            let expected = 1.75 - (2f64).ln() / beta;
            assert!(
                (sol.fixed_point.values[0] - expected).abs() < 1e-9,
                "{} vs {expected}",
                sol.fixed_point.values[0]
            );
            let compiled = solver.model();
            assert_kkt(
                compiled,
                &[(model.relay(0), 1.0)],
                &sol.fixed_point.policy,
                &sol.fixed_point.lambda,
                &sol.prices,
                beta,
            );
        }
    }
}

#[test]
fn asymmetric_binding_satisfies_kkt_on_both_routes() {
    let model = Star::new(
        &[[1.0, 1.0], [0.2, -1.3], [-0.7, 0.4], [1.5, 0.1]],
        &[[0.6, 0.3], [0.1, -0.6]],
        true,
    );
    let caps_list = [(model.relay(0), 0.8), (model.relay(1), 1.1)];
    let caps: Vec<Constraint> = caps_list.iter().map(|&(r, c)| capacity(r, c)).collect();
    for beta in [1.0, 30.0, 1e3, 1e4] {
        let mut results = Vec::new();
        for route in [PolicyRoute::Fast, PolicyRoute::Clarabel] {
            let mut solver = ConstrainedSolver::new(&model, &caps, beta, settings(route)).unwrap();
            let sol = solver.solve().unwrap().clone();
            assert!(
                sol.prices.iter().any(|&p| p > 0.0),
                "β = {beta}: nothing binds"
            );
            assert_kkt(
                solver.model(),
                &caps_list,
                &sol.fixed_point.policy,
                &sol.fixed_point.lambda,
                &sol.prices,
                beta,
            );
            results.push(sol);
        }
        for (a, b) in results[0]
            .fixed_point
            .policy
            .iter()
            .zip(&results[1].fixed_point.policy)
        {
            assert!((a - b).abs() < 1e-8, "β = {beta}: fast {a} vs Clarabel {b}");
        }
        for (a, b) in results[0]
            .fixed_point
            .values
            .iter()
            .zip(&results[1].fixed_point.values)
        {
            assert!((a - b).abs() < 1e-8 * (1.0 + a.abs()));
        }
    }
}

#[test]
fn warm_started_beta_sweep_keeps_kkt() {
    // the annealing pattern: one solver, β raised geometrically, prices carried over
    let model = Star::new(
        &[
            [1.0, 1.0],
            [0.2, -1.3],
            [-0.7, 0.4],
            [1.5, 0.1],
            [0.9, -0.2],
        ],
        &[[0.6, 0.3], [0.1, -0.6]],
        false,
    );
    let caps_list = [(model.relay(0), 2.2), (model.relay(1), 3.1)];
    let caps: Vec<Constraint> = caps_list.iter().map(|&(r, c)| capacity(r, c)).collect();
    for route in [PolicyRoute::Fast, PolicyRoute::Clarabel] {
        let mut solver = ConstrainedSolver::new(&model, &caps, 0.5, settings(route)).unwrap();
        let mut beta = 0.5;
        while beta <= 1e5 {
            solver.set_beta(beta).unwrap();
            let sol = solver.solve().unwrap().clone();
            assert_kkt(
                solver.model(),
                &caps_list,
                &sol.fixed_point.policy,
                &sol.fixed_point.lambda,
                &sol.prices,
                beta,
            );
            if beta >= 1e4 {
                assert!(
                    sol.prices.iter().any(|&p| p > 0.0),
                    "nothing binds at β = {beta}"
                );
            }
            beta *= 4.0;
        }
    }
}

#[test]
fn general_linear_rows_bind_with_their_prices() {
    let model = two_users();
    let compiled = CompiledModel::new(&model).unwrap();
    // μ(base | user 0) ≤ 0.1 while the base is attractive
    let row = Constraint::Linear {
        terms: vec![LinearTerm {
            state: 0,
            action: 1,
            weight: 2.0,
        }],
        bound: 0.2,
    };
    let lambda = vec![1.0, 0.5, 1.0, 0.5, 1.0];
    for route in [PolicyRoute::Fast, PolicyRoute::Clarabel] {
        let mut solver = ConstrainedPolicySolver::new(
            &compiled,
            std::slice::from_ref(&row),
            PolicySettings::default().route(route),
        )
        .unwrap();
        let sol = solver.solve(&compiled, &lambda, 4.0).unwrap();
        let r = compiled.row_of(0, 1).unwrap();
        assert!(
            (sol.policy[r] - 0.1).abs() < 1e-9,
            "{route:?}: μ = {}",
            sol.policy[r]
        );
        // Gibbs with the shift 2λ on row (0, base): 0.1/0.9 = exp(-4(0.5 + 2λ - 1))
        let price = ((0.9f64 / 0.1).ln() / 4.0 + 0.5) / 2.0;
        assert!(
            (sol.prices[0] - price).abs() < 1e-9,
            "{route:?}: λ = {} vs {price}",
            sol.prices[0]
        );
    }
}

fn assert_infeasible(result: Result<ConstrainedSolver<'_>, Error>, names: &[&str]) {
    match result {
        Err(Error::InfeasibleConstraints {
            constraints,
            excess,
        }) => {
            assert!(excess > 0.0 && excess.is_finite(), "excess {excess}");
            for n in names {
                assert!(constraints.contains(n), "{constraints:?} does not name {n}");
            }
        }
        Err(e) => panic!("wrong error: {e}"),
        Ok(_) => panic!("accepted infeasible constraints"),
    }
}

#[test]
fn infeasible_capacities_are_named() {
    // users must use a UAV: two users, one UAV of capacity 1.5
    let single = Star::new(&[[1.0, 1.0], [1.0, -1.0]], &[[1.0, 0.0]], false);
    let caps = [capacity(single.relay(0), 1.5)];
    assert_infeasible(
        ConstrainedSolver::new(&single, &caps, 10.0, settings(PolicyRoute::Fast)),
        &["capacity of state 2"],
    );
    // two UAVs whose total capacity is below the two users' flow
    let pair = Star::new(&[[1.0, 1.0], [1.0, -1.0]], &[[1.0, 0.0], [0.0, 1.0]], false);
    let caps = [capacity(pair.relay(0), 0.8), capacity(pair.relay(1), 0.9)];
    assert_infeasible(
        ConstrainedSolver::new(&pair, &caps, 10.0, settings(PolicyRoute::Clarabel)),
        &["total capacity", "state 2", "state 3"],
    );
    // jointly infeasible rows that pass the single-row bounds (found by the LP)
    let model = two_users();
    let rows = [
        Constraint::Linear {
            terms: vec![LinearTerm {
                state: 0,
                action: 0,
                weight: 1.0,
            }],
            bound: 0.3,
        },
        Constraint::Linear {
            terms: vec![LinearTerm {
                state: 0,
                action: 1,
                weight: 1.0,
            }],
            bound: 0.3,
        },
    ];
    assert_infeasible(
        ConstrainedSolver::new(&model, &rows, 10.0, settings(PolicyRoute::Fast)),
        &["#0", "#1"],
    );
}

#[test]
fn clarabel_stall_is_a_typed_error() {
    let model = two_users();
    let compiled = CompiledModel::new(&model).unwrap();
    let settings = PolicySettings::default().route(PolicyRoute::Clarabel);
    let mut solver =
        ConstrainedPolicySolver::new(&compiled, &[capacity(model.relay(0), 1.0)], settings)
            .unwrap();
    // two interior-point iterations cannot reach the tolerance
    solver
        .set_settings(settings.conic_max_iterations(2))
        .unwrap();
    match solver.solve(&compiled, &[1.0, 2.0, 1.0, 2.0, 1.0], 10.0) {
        Err(Error::ConicSolver {
            status,
            states,
            rows,
            constraints,
            ..
        }) => {
            assert_eq!(status, "MaxIterations");
            assert_eq!((states, rows, constraints), (2, 4, 1));
        }
        other => panic!("expected a Clarabel stall, got {other:?}"),
    }
}

#[test]
fn invalid_constraints_are_rejected() {
    let model = two_users();
    let bad = [
        capacity(99, 1.0),
        capacity(2, f64::NAN),
        Constraint::Linear {
            terms: vec![LinearTerm {
                state: 2,
                action: 0,
                weight: 1.0,
            }],
            bound: 1.0,
        },
        Constraint::Linear {
            terms: vec![LinearTerm {
                state: 0,
                action: 0,
                weight: f64::INFINITY,
            }],
            bound: 1.0,
        },
        Constraint::Linear {
            terms: vec![],
            bound: f64::NAN,
        },
    ];
    for c in bad {
        match ConstrainedSolver::new(
            &model,
            std::slice::from_ref(&c),
            10.0,
            settings(PolicyRoute::Fast),
        ) {
            Err(Error::InvalidConstraint { index: 0, .. }) => {}
            other => panic!("{c:?}: {:?}", other.map(|_| ())),
        }
    }
}

#[test]
fn near_infeasible_capacities_error_or_solve_without_nan() {
    // users must pick one of two UAVs; total capacity 2 + ε
    let model = Star::new(&[[1.0, 1.0], [1.0, -1.0]], &[[1.0, 0.0], [0.0, 1.0]], false);
    for eps in [0.0, 1e-12, 1e-6, 1e-3] {
        let caps = [
            capacity(model.relay(0), 1.0 + eps / 2.0),
            capacity(model.relay(1), 1.0 + eps / 2.0),
        ];
        for route in [PolicyRoute::Fast, PolicyRoute::Clarabel] {
            for beta in [1.0, 1e3, 1e5] {
                match ConstrainedSolver::new(&model, &caps, beta, settings(route)) {
                    Err(Error::NearlyInfeasibleConstraints { margin, .. }) => {
                        assert!(eps <= 1e-9, "ε = {eps}: rejected with margin {margin}");
                    }
                    Err(e) => panic!("ε = {eps}: wrong error {e}"),
                    Ok(mut solver) => {
                        assert!(eps > 1e-9, "ε = {eps} accepted");
                        match solver.solve() {
                            Ok(sol) => {
                                assert!(sol
                                    .fixed_point
                                    .values
                                    .iter()
                                    .chain(&sol.fixed_point.policy)
                                    .chain(&sol.prices)
                                    .all(|x| x.is_finite()));
                                for (l, c) in sol.loads.iter().zip(&caps) {
                                    let Constraint::Capacity { capacity, .. } = c else {
                                        unreachable!()
                                    };
                                    assert!(*l <= capacity + 1e-6);
                                }
                            }
                            Err(Error::ConicSolver { .. } | Error::DualNotConverged { .. }) => {}
                            Err(e) => panic!("ε = {eps}, β = {beta}, {route:?}: {e}"),
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn tiny_capacity_pins_the_policy_with_a_finite_price() {
    // users strongly prefer the UAV, whose capacity ε squeezes μ(uav|user) towards 0: the
    // price grows like τ log(1/ε) and stays finite until the margin falls below min_margin
    let mut model = two_users();
    model.relays[0] = [0.5, 0.0];
    for eps in [0.0, 1e-12, 1e-6, 1e-3] {
        for route in [PolicyRoute::Fast, PolicyRoute::Clarabel] {
            for beta in [1.0, 1e2, 1e4] {
                let caps = [capacity(model.relay(0), eps)];
                match ConstrainedSolver::new(&model, &caps, beta, settings(route)) {
                    Err(Error::NearlyInfeasibleConstraints { constraints, .. }) => {
                        assert!(eps < 1e-9, "ε = {eps} rejected");
                        assert!(constraints.contains("capacity of state 2"), "{constraints}");
                    }
                    Err(e) => panic!("ε = {eps}: wrong error {e}"),
                    Ok(mut solver) => {
                        assert!(eps >= 1e-9, "ε = {eps} accepted");
                        let sol = solver.solve().unwrap().clone();
                        assert!(
                            sol.loads[0] <= eps + 1e-10,
                            "{route:?} β = {beta}: load {} > {eps}",
                            sol.loads[0]
                        );
                        assert!(sol.prices[0].is_finite() && sol.prices[0] > 0.0);
                        assert!(sol
                            .fixed_point
                            .values
                            .iter()
                            .chain(&sol.fixed_point.policy)
                            .all(|x| x.is_finite()));
                        assert_kkt(
                            solver.model(),
                            &[(model.relay(0), eps)],
                            &sol.fixed_point.policy,
                            &sol.fixed_point.lambda,
                            &sol.prices,
                            beta,
                        );
                    }
                }
            }
        }
    }
}

/// Central finite differences of 𝒱 over the manipulable and prescribed components.
fn finite_difference(
    model: &dyn ParaSdm,
    beta: f64,
    s: ConstrainedSettings,
    caps: &[Constraint],
    h: f64,
) -> (Vec<f64>, Vec<f64>) {
    let mut solver = ConstrainedSolver::new(model, caps, beta, s).unwrap();
    solver.solve().unwrap();
    let grad = solver.gradient().unwrap();
    let base = model.parameters();
    let mut fd = vec![0.0; base.len()];
    for (theta, d) in fd.iter_mut().enumerate() {
        if base.as_slice()[theta] == 0.0 && grad[theta] == 0.0 {
            continue;
        }
        let mut f = [0.0; 2];
        for (i, sign) in [1.0, -1.0].into_iter().enumerate() {
            let mut p = base.clone();
            p.as_mut_slice()[theta] += sign * h;
            solver.set_parameters(&p).unwrap();
            f[i] = solver.solve().unwrap().fixed_point.free_energy;
        }
        *d = (f[0] - f[1]) / (2.0 * h);
    }
    (grad, fd)
}

fn assert_close(grad: &[f64], fd: &[f64], tol: f64) {
    let scale = fd.iter().map(|x| x.abs()).fold(1.0, f64::max);
    for (theta, (g, f)) in grad.iter().zip(fd).enumerate() {
        assert!(
            (g - f).abs() <= tol * scale,
            "θ{theta}: gradient {g} vs finite difference {f}"
        );
    }
}

#[test]
fn gradient_matches_finite_differences_with_binding_capacities() {
    let mut model = Star::new(
        &[[1.0, 1.0], [0.2, -1.3], [-0.7, 0.4], [1.5, 0.1]],
        &[[0.6, 0.3], [0.1, -0.6]],
        true,
    );
    // unequal weights: the envelope argument fails here (see the module docs)
    model.weights = vec![1.0, 3.0, 0.5, 2.0, 1.0, 1.0, 0.0];
    model.gamma = 0.9;
    let caps = [capacity(model.relay(0), 0.8), capacity(model.relay(1), 1.1)];
    for (beta, route) in [
        (3.0, PolicyRoute::Fast),
        (30.0, PolicyRoute::Fast),
        (30.0, PolicyRoute::Clarabel),
    ] {
        let mut solver = ConstrainedSolver::new(&model, &caps, beta, settings(route)).unwrap();
        let prices = solver.solve().unwrap().prices.clone();
        assert!(prices.iter().any(|&p| p > 0.0), "β = {beta}: nothing binds");
        let (grad, fd) = finite_difference(&model, beta, settings(route), &caps, 1e-4);
        assert_close(&grad, &fd, 1e-6);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]

    #[test]
    fn clarabel_and_fast_routes_agree(spec in random_spec(5..30, 2..4, 1..4, &[0.9, 1.0]), beta in prop_oneof![Just(2.0f64), Just(20.0), Just(1e3), Just(1e4)], fraction in 0.3f64..0.95, count in 1usize..4) {
        let model = RandomModel::new(spec);
        let Some(caps) = random_capacities(&model, beta.min(20.0), fraction, count) else { return Ok(()) };
        let compiled = CompiledModel::new(&model).unwrap();
        // Λ from the unconstrained fixed point at a moderate β, the policy at β
        let soft = SoftSolver::new(&model, 20.0, SoftSettings::default().tolerance(1e-10)).unwrap().solve().unwrap().clone();
        let mut sols = Vec::new();
        for (route, polish) in [(PolicyRoute::Fast, true), (PolicyRoute::Clarabel, true), (PolicyRoute::Clarabel, false)] {
            let settings = PolicySettings::default().route(route).polish(polish).conic_tolerance(1e-10);
            let mut solver = match ConstrainedPolicySolver::new(&compiled, &caps, settings) {
                Ok(s) => s,
                Err(Error::InfeasibleConstraints { .. } | Error::NearlyInfeasibleConstraints { .. }) => return Ok(()),
                Err(e) => panic!("{e}"),
            };
            sols.push(solver.solve(&compiled, &soft.fixed_point.lambda, beta).unwrap());
        }
        for (a, b) in sols[0].policy.iter().zip(&sols[1].policy) {
            prop_assert!((a - b).abs() < 1e-8, "fast {} vs polished Clarabel {}", a, b);
        }
        // a price moves μ only through rows whose probability may be tiny, so it is pinned
        // less tightly than μ (error ≈ KKT tolerance / curvature)
        for (a, b) in sols[0].prices.iter().zip(&sols[1].prices) {
            prop_assert!((a - b).abs() < 1e-4 * (1e-3 + a.abs()), "prices {} vs {}", a, b);
        }
        // the raw interior-point policy: agreement to the accuracy an IPM reaches
        let raw_tol = if beta <= 20.0 { 1e-4 } else { 1e-3 };
        for (a, b) in sols[0].policy.iter().zip(&sols[2].policy) {
            prop_assert!((a - b).abs() < raw_tol, "fast {} vs raw Clarabel {}", a, b);
        }
        for (j, c) in caps.iter().enumerate() {
            let Constraint::Capacity { capacity, .. } = c else { unreachable!() };
            prop_assert!(sols[0].loads[j] <= capacity + 1e-9 * (1.0 + capacity));
        }
    }

    #[test]
    fn constrained_gradient_matches_finite_differences(spec in random_spec(5..30, 2..4, 1..4, &[0.9, 1.0]), fraction in 0.5f64..0.9) {
        let model = RandomModel::new(RandomModelSpec { states: spec.states.min(15), ..spec });
        let beta = 8.0;
        let Some(caps) = random_capacities(&model, beta, fraction, 2) else { return Ok(()) };
        let s = settings(PolicyRoute::Fast);
        match ConstrainedSolver::new(&model, &caps, beta, s) {
            Err(Error::InfeasibleConstraints { .. } | Error::NearlyInfeasibleConstraints { .. }) => return Ok(()),
            Err(e) => panic!("{e}"),
            Ok(_) => {}
        }
        let (grad, fd) = finite_difference(&model, beta, s, &caps, 1e-4);
        assert_close(&grad, &fd, 1e-5);
    }
}

/// A γ = 1 model with deterministic hops where the Anderson secant of the outer iteration
/// stalls on a floor of `‖F(V) - V‖` (found by the property test below): the restart with
/// plain damped steps reaches the fixed point, whose gradient matches finite differences.
#[test]
fn stalled_secant_restarts_and_reaches_the_fixed_point() {
    let model = RandomModel::new(RandomModelSpec {
        states: 12,
        actions_per_state: 3,
        actions: 4,
        successors_per_row: 1,
        terminal_states: 2,
        discount: 1.0,
        distance_weight: 0.3,
        seed: 6865631089349893449,
    });
    let beta = 8.0;
    let caps = random_capacities(&model, beta, 0.5480294972993964, 2).unwrap();
    let s = settings(PolicyRoute::Fast);
    let mut solver = ConstrainedSolver::new(&model, &caps, beta, s).unwrap();
    let sol = solver.solve().unwrap().clone();
    // restarted: more outer iterations than the secant's stall allowance
    assert!(
        sol.fixed_point.iterations > 30,
        "{}",
        sol.fixed_point.iterations
    );
    let bounds: Vec<(usize, f64)> = caps
        .iter()
        .map(|c| match c {
            Constraint::Capacity { state, capacity } => (*state, *capacity),
            _ => unreachable!(),
        })
        .collect();
    assert_kkt(
        solver.model(),
        &bounds,
        &sol.fixed_point.policy,
        &sol.fixed_point.lambda,
        &sol.prices,
        beta,
    );
    let (grad, fd) = finite_difference(&model, beta, s, &caps, 1e-4);
    assert_close(&grad, &fd, 1e-5);
}
