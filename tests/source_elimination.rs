//! The sparse-LU policy evaluation eliminates source states (no transition leads to them,
//! e.g. the users of a relay network) exactly: it must agree with the Krylov route, which
//! works on the whole system, and with a plain fixed-point iteration of the same equations.

use parasdm::models::clustering::Clustering;
use parasdm::models::instances::uniform;
use parasdm::models::relay::RelayNetwork;
use parasdm::{LinearSolver, ParaSdm, SoftSettings, SoftSolver};

fn solve_both(model: &dyn ParaSdm, beta: f64) {
    let run = |linear_solver| {
        let mut solver = SoftSolver::new(
            model,
            SoftSettings {
                beta,
                linear_solver,
                ..SoftSettings::default()
            },
        )
        .unwrap();
        let sol = solver.solve().unwrap().clone();
        let w = solver.occupancy().unwrap();
        let hard = solver.hard_evaluation().unwrap();
        (sol, w, hard)
    };
    let (lu, w_lu, h_lu) = run(LinearSolver::SparseLu);
    let (kr, w_kr, h_kr) = run(LinearSolver::Krylov);
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-8 * (1.0 + a.abs().max(b.abs()));
    for (a, b) in lu.fixed_point.values.iter().zip(&kr.fixed_point.values) {
        assert!(close(*a, *b), "V {a} vs {b}");
    }
    for (a, b) in w_lu.iter().zip(&w_kr) {
        assert!(close(*a, *b), "occupancy {a} vs {b}");
    }
    assert!(close(h_lu.cost, h_kr.cost));
    // the occupancy solves (I - γP_μ)ᵀ w = ρ: check it by one explicit application, with
    // the transitions read from the model itself
    let gamma = model.discount();
    let mut inflow = vec![0.0; w_lu.len()];
    let mut succ = Vec::new();
    let params = model.parameters();
    let compiled = parasdm::CompiledModel::new(model).unwrap();
    for r in 0..compiled.num_rows() {
        let (s, a) = (compiled.row_state(r), compiled.row_action(r));
        succ.clear();
        model.transitions(s, a, &params, &mut succ);
        for &(t, p) in &succ {
            inflow[t] += gamma * w_lu[s] * lu.fixed_point.policy[r] * p;
        }
    }
    for s in 0..model.num_states() {
        let rho = model.state_weight(s);
        assert!(close(w_lu[s] - inflow[s], rho), "state {s}");
    }
}

#[test]
fn relay_network_users_are_eliminated_exactly() {
    let users = uniform(40, 10.0, 5);
    let net = RelayNetwork::small_cells(&users, [0.0, 0.0], 4).unwrap();
    solve_both(&net, 2.0);
    let uav = RelayNetwork::small_cells(&users, [5.0, 5.0], 3)
        .unwrap()
        .with_discount(0.9);
    solve_both(&uav, 0.5);
}

#[test]
fn clustering_points_are_eliminated_exactly() {
    let points = uniform(30, 4.0, 9);
    let model = Clustering::with_facilities(&points, vec![[1.0, 1.0], [3.0, 2.0]]).unwrap();
    solve_both(&model, 1.5);
}
