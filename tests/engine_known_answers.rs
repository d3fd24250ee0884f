//! Tiny models solved by hand.

mod common;

use common::Table;
use parasdm::{
    CostGradient, LinearSolver, Method, ParaSdm, Parameters, Role, SoftSettings, SoftSolver,
};

fn solve(model: &dyn ParaSdm, beta: f64, method: Method) -> parasdm::SoftSolution {
    let settings = SoftSettings {
        beta,
        tolerance: 1e-12,
        method,
        ..Default::default()
    };
    let mut solver = SoftSolver::new(model, settings).unwrap();
    solver.solve().unwrap();
    solver.into_solution().unwrap()
}

const METHODS: [Method; 3] = [
    Method::Auto,
    Method::ValueIteration,
    Method::PolicyIteration,
];

#[test]
fn three_state_chain_costs_one_per_hop() {
    let chain = Table::new(3, 1, 1.0, &[2])
        .row(0, 0, &[(1, 1.0)], 1.0)
        .row(1, 0, &[(2, 1.0)], 1.0);
    for method in METHODS {
        for beta in [0.01, 1.0, 1e4] {
            let sol = solve(&chain, beta, method);
            assert_eq!(sol.fixed_point.values.len(), 3);
            assert!(
                (sol.fixed_point.values[0] - 2.0).abs() < 1e-12,
                "{method:?} β={beta}: {:?}",
                sol.fixed_point.values
            );
            assert!((sol.fixed_point.values[1] - 1.0).abs() < 1e-12);
            assert_eq!(sol.fixed_point.values[2], 0.0);
            assert!((sol.fixed_point.free_energy - 3.0).abs() < 1e-12);
        }
    }
}

#[test]
fn two_parallel_routes_give_the_log_sum_exp() {
    // V = -(1/β) log(e^{-β} + e^{-3β}), μ(route 1) = 1/(1 + e^{-2β})
    let model = Table::new(2, 2, 1.0, &[1])
        .row(0, 0, &[(1, 1.0)], 1.0)
        .row(0, 1, &[(1, 1.0)], 3.0);
    for method in METHODS {
        for beta in [0.1, 2.0, 50.0, 800.0] {
            let sol = solve(&model, beta, method);
            // stable closed form: 1 - (1/β) log(1 + e^{-2β})
            let exact = 1.0 - (-2.0 * beta).exp().ln_1p() / beta;
            assert!(
                (sol.fixed_point.values[0] - exact).abs() < 1e-12,
                "β={beta}: {} vs {exact}",
                sol.fixed_point.values[0]
            );
            let mu0 = 1.0 / (1.0 + (-2.0 * beta).exp());
            assert!((sol.fixed_point.policy[0] - mu0).abs() < 1e-12);
            assert!(
                sol.fixed_point.values[0].is_finite()
                    && sol.fixed_point.policy.iter().all(|p| p.is_finite())
            );
        }
    }
}

#[test]
fn stochastic_row_pays_the_log_p_term() {
    // one action, 50/50 to two terminals, cost 1: Λ = 1 + (γ/β)(2 · ½ log ½) = 1 - (γ/β) log 2
    let model = Table::new(3, 1, 0.9, &[1, 2]).row(0, 0, &[(1, 0.5), (2, 0.5)], 1.0);
    for beta in [0.5, 3.0] {
        let sol = solve(&model, beta, Method::Auto);
        let exact = 1.0 - 0.9 / beta * 2f64.ln();
        assert!((sol.fixed_point.values[0] - exact).abs() < 1e-12);
    }
}

/// Scalar fixed point of `V = -(γ/β) log(e^{-(β/γ)(1 + γV)} + e^{-(β/γ) 5})` by bisection.
fn loop_or_exit_by_bisection(gamma: f64, beta: f64) -> f64 {
    let k = beta / gamma;
    let f = |v: f64| {
        let (a, b) = (1.0 + gamma * v, 5.0);
        let m = a.min(b);
        m - ((-k * (a - m)).exp() + (-k * (b - m)).exp()).ln() / k - v
    };
    let (mut lo, mut hi) = (-100.0, 100.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if f(mid) > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[test]
fn discounted_self_loop_matches_a_scalar_fixed_point() {
    // state 0: loop (cost 1, back to 0) or exit (cost 5): hard optimum 1/(1-γ) = 2 at γ = ½
    let model = Table::new(2, 2, 0.5, &[1])
        .row(0, 0, &[(0, 1.0)], 1.0)
        .row(0, 1, &[(1, 1.0)], 5.0);
    for method in METHODS {
        for beta in [0.3, 4.0, 1e3] {
            let sol = solve(&model, beta, method);
            let exact = loop_or_exit_by_bisection(0.5, beta);
            assert!(
                (sol.fixed_point.values[0] - exact).abs() < 1e-10,
                "{method:?} β={beta}: {} vs {exact}",
                sol.fixed_point.values[0]
            );
        }
    }
    let mut solver = SoftSolver::new(
        &model,
        SoftSettings {
            beta: 1e3,
            ..Default::default()
        },
    )
    .unwrap();
    solver.solve().unwrap();
    let hard = solver.hard_evaluation().unwrap();
    assert_eq!(hard.policy[0], Some(0));
    assert!((hard.values[0] - 2.0).abs() < 1e-12);
}

/// One user at x (manipulable) sends to a fixed base at 0 through a relay at y (manipulable)
/// or directly; costs are squared distances.
struct OneRelay;

impl ParaSdm for OneRelay {
    fn num_states(&self) -> usize {
        3 // user, relay, base
    }
    fn num_actions(&self) -> usize {
        2 // hop to relay, hop to base
    }
    fn discount(&self) -> f64 {
        1.0
    }
    fn is_terminal(&self, s: usize) -> bool {
        s == 2
    }
    fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
        match s {
            0 => out.extend([0, 1]),
            _ => out.push(1),
        }
    }
    fn transitions(&self, _s: usize, a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
        out.push((a + 1, 1.0));
    }
    fn parameters(&self) -> Parameters {
        let mut p = Parameters::new(3, 1, 2, 0);
        p.zeta_mut(0)[0] = 2.0;
        p.zeta_mut(1)[0] = 0.7;
        p.set_state_role(1, Role::Manipulable);
        p
    }
    fn cost(&self, s: usize, _a: usize, next: usize, p: &Parameters) -> f64 {
        (p.zeta(s)[0] - p.zeta(next)[0]).powi(2)
    }
    fn cost_gradient(
        &self,
        s: usize,
        _a: usize,
        next: usize,
        p: &Parameters,
        g: &mut CostGradient,
    ) {
        let d = 2.0 * (p.zeta(s)[0] - p.zeta(next)[0]);
        g.add_zeta(s, &[d]);
        g.add_zeta(next, &[-d]);
    }
}

#[test]
fn relay_gradient_has_a_closed_form() {
    // V(relay) = y², V(user) = -(1/β) log(e^{-β((2-y)² + y²)} + e^{-4β}); 𝒱 = V(user) + V(relay)
    let (x, y, beta) = (2.0f64, 0.7f64, 1.5f64);
    let via = (x - y).powi(2) + y * y;
    let direct = x * x;
    let mu_via = 1.0 / (1.0 + (-beta * (direct - via)).exp());
    let d_via_dy = -2.0 * (x - y) + 2.0 * y;
    let d_free_dy = mu_via * d_via_dy + 2.0 * y;
    let d_free_dx = mu_via * 2.0 * (x - y) + (1.0 - mu_via) * 2.0 * x;
    for linear in [LinearSolver::SparseLu, LinearSolver::Krylov] {
        let mut solver = SoftSolver::new(
            &OneRelay,
            SoftSettings {
                beta,
                linear_solver: linear,
                ..Default::default()
            },
        )
        .unwrap();
        solver.solve().unwrap();
        let g = solver.gradient().unwrap();
        assert!(
            (g[1] - d_free_dy).abs() < 1e-10,
            "{linear:?}: {} vs {d_free_dy}",
            g[1]
        );
        assert!((g[0] - d_free_dx).abs() < 1e-10);
        // the base moves the other way from the sum of both
        assert!((g[2] + g[0] + g[1]).abs() < 1e-10);
    }
}
