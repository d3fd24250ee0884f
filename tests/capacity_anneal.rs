//! Annealing on the capacity-constrained fixed point (`anneal_constrained`): monotone at
//! every β, capacities held at the result, and equal to plain annealing where nothing binds.

mod common;

use parasdm::anneal::{
    anneal, anneal_constrained, AnnealResult, AnnealSettings, AnnealStep, ParameterUpdate,
};
use parasdm::capacity::{ConstrainedSolution, Constraint, LinearTerm, PolicySettings};
use parasdm::models::clustering::Clustering;
use parasdm::models::instances::uniform;
use parasdm::models::relay::{spread_out, RelayNetwork};
use parasdm::{CompiledModel, ParaSdm, Role};

/// `Σ_i μ(a|i) ≤ cap` for every facility `a` of a clustering model.
fn facility_caps(points: usize, facilities: usize, cap: f64) -> Vec<Constraint> {
    (0..facilities)
        .map(|a| Constraint::Linear {
            terms: (0..points)
                .map(|i| LinearTerm {
                    state: i,
                    action: a,
                    weight: 1.0,
                })
                .collect(),
            bound: cap,
        })
        .collect()
}

/// `anneal_constrained` from the model's own parameters, fast route.
fn constrained(
    model: &dyn ParaSdm,
    caps: &[Constraint],
    settings: &AnnealSettings,
) -> AnnealResult<ConstrainedSolution> {
    anneal_constrained(
        model,
        None,
        caps,
        PolicySettings::default(),
        settings,
        &mut |_| {},
    )
    .unwrap()
}

/// Every step of the log: the parameter update does not raise the constrained 𝒱.
fn assert_monotone(log: &[AnnealStep]) {
    for s in log {
        assert!(
            s.free_energy <= s.free_energy_start + 1e-9 * (1.0 + s.free_energy_start.abs()),
            "β = {}: 𝒱 rose from {} to {}",
            s.beta,
            s.free_energy_start,
            s.free_energy
        );
    }
}

/// The loads `Σ w(s,a) μ(a|s)` / `Σ p(r|s,a) μ(a|s)` recomputed from the policy and the model
/// at the final parameters, against each bound.
fn assert_constraints_hold(
    model: &dyn ParaSdm,
    result: &AnnealResult<ConstrainedSolution>,
    constraints: &[Constraint],
) {
    let mut compiled = CompiledModel::new(model).unwrap();
    compiled.set_parameters(&result.parameters).unwrap();
    let mu = &result.solution.fixed_point.policy;
    for (j, c) in constraints.iter().enumerate() {
        let (load, bound) = match c {
            Constraint::Capacity { state, capacity } => {
                (common::inflow(&compiled, mu, *state), *capacity)
            }
            Constraint::Linear { terms, bound } => {
                let mut load = 0.0;
                for t in terms {
                    let r = compiled.row_of(t.state, t.action).unwrap();
                    load += t.weight * mu[r];
                }
                (load, *bound)
            }
        };
        assert!(
            load <= bound + 1e-6,
            "constraint {j}: load {load} > {bound}"
        );
        assert!((load - result.solution.loads[j]).abs() < 1e-9);
    }
}

#[test]
fn constrained_clustering_is_monotone_and_feasible() {
    let points = uniform(24, 10.0, 5);
    let model = Clustering::new(&points, 3).unwrap();
    // unconstrained, the facilities' loads are uneven; a cap of 8.4 (24/3 + 5%) evens them
    let caps = facility_caps(points.len(), 3, 8.4);
    let settings = AnnealSettings::default();
    let free = anneal(&model, &settings).unwrap();
    let result = constrained(&model, &caps, &settings);
    assert_monotone(&result.log);
    assert_constraints_hold(&model, &result, &caps);
    assert!(
        result.solution.prices.iter().any(|&p| p > 0.0),
        "no capacity binds: {:?}",
        result.solution.loads
    );
    // the constrained optimum costs more than the unconstrained one
    assert!(
        result.solution.fixed_point.free_energy >= free.solution.fixed_point.free_energy - 1e-9
    );
}

#[test]
fn constrained_relay_gradient_route_is_monotone_and_feasible() {
    let users = uniform(12, 10.0, 3);
    let model = RelayNetwork::new(&users, spread_out(&users, 3), [5.0, -3.0], 1.0, Role::Fixed)
        .unwrap()
        .with_discount(0.9);
    let caps: Vec<Constraint> = (0..3)
        .map(|j| Constraint::Capacity {
            state: model.relay_state(j),
            capacity: 4.5,
        })
        .collect();
    let settings = AnnealSettings {
        beta_min: 1e-2,
        beta_max: 1e2,
        update: ParameterUpdate::Gradient,
        max_parameter_iterations: 30,
        ..AnnealSettings::default()
    };
    let result = constrained(&model, &caps, &settings);
    assert_eq!(result.update, ParameterUpdate::Gradient);
    assert_monotone(&result.log);
    assert_constraints_hold(&model, &result, &caps);
    assert!(result.solution.prices.iter().any(|&p| p > 0.0));
}

#[test]
fn non_binding_capacities_anneal_like_the_unconstrained_problem() {
    let points = uniform(20, 10.0, 9);
    let model = Clustering::new(&points, 3).unwrap();
    // every facility may serve every point: the rows never bind
    let caps = facility_caps(points.len(), 3, 25.0);
    let settings = AnnealSettings::default();
    let free = anneal(&model, &settings).unwrap();
    let result = constrained(&model, &caps, &settings);
    assert!(result.solution.prices.iter().all(|&p| p == 0.0));
    assert_eq!(result.log.len(), free.log.len());
    let scale = 10.0;
    for (a, b) in result
        .parameters
        .as_slice()
        .iter()
        .zip(free.parameters.as_slice())
    {
        assert!((a - b).abs() <= 1e-6 * scale, "{a} vs {b}");
    }
    assert!((result.hard.cost - free.hard.cost).abs() <= 1e-8 * free.hard.cost.abs());
    for (c, f) in result.log.iter().zip(&free.log) {
        assert!((c.free_energy - f.free_energy).abs() <= 1e-7 * (1.0 + f.free_energy.abs()));
    }
}

#[test]
fn infeasible_capacities_fail_before_annealing_naming_them() {
    let points = uniform(10, 10.0, 2);
    let model = Clustering::new(&points, 2).unwrap();
    let caps = facility_caps(points.len(), 2, 4.0); // 8 < 10 points
    let err = anneal_constrained(
        &model,
        None,
        &caps,
        PolicySettings::default(),
        &AnnealSettings::default(),
        &mut |_| panic!("annealing must not start"),
    )
    .unwrap_err();
    let text = err.to_string();
    assert!(text.contains("#0") && text.contains("#1"), "{text}");
}

/// At the constrained annealed placement of a UAV snapshot (several full UAVs, prices that
/// need not be unique), the exact implicit gradient matches central differences of 𝒱.
#[test]
fn gradient_at_an_annealed_capacity_limited_placement_matches_finite_differences() {
    use parasdm::capacity::{ConstrainedSettings, ConstrainedSolver};
    use parasdm::models::uav::UavScenario;
    let net = UavScenario {
        users: 12,
        uavs: 3,
        seed: 2,
        ..Default::default()
    }
    .build(None)
    .unwrap();
    let snapshot = RelayNetwork::new(
        net.users(),
        spread_out(net.users(), 3),
        net.base(),
        1.0,
        Role::Fixed,
    )
    .unwrap();
    let caps: Vec<Constraint> = (0..3)
        .map(|j| Constraint::Capacity {
            state: snapshot.relay_state(j),
            capacity: 3.5,
        })
        .collect();
    let settings = AnnealSettings {
        beta_min: 1.0,
        beta_max: 1e3,
        ..AnnealSettings::default()
    };
    let placed = constrained(&snapshot, &caps, &settings);
    let mut solver = ConstrainedSolver::new(
        &snapshot,
        ConstrainedSettings {
            soft: parasdm::SoftSettings {
                beta: 10.0,
                tolerance: 1e-14,
                ..Default::default()
            },
            ..Default::default()
        },
        &caps,
    )
    .unwrap();
    solver.set_parameters(&placed.parameters).unwrap();
    let sol = solver.solve().unwrap().clone();
    let binding = sol.prices.iter().filter(|&&p| p > 0.0).count();
    assert!(binding >= 2, "{:?} {:?}", sol.loads, sol.prices);
    let grad = solver.gradient().unwrap();
    let h = 1e-4;
    let mut scale = 1.0f64;
    let mut err = 0.0f64;
    for i in placed.parameters.components_with(Role::Manipulable) {
        let mut f = [0.0; 2];
        for (k, sign) in [1.0, -1.0].into_iter().enumerate() {
            let mut p = placed.parameters.clone();
            p.as_mut_slice()[i] += sign * h;
            solver.set_parameters(&p).unwrap();
            f[k] = solver.solve().unwrap().fixed_point.free_energy;
        }
        let fd = (f[0] - f[1]) / (2.0 * h);
        scale = scale.max(fd.abs());
        err = err.max((fd - grad[i]).abs());
    }
    assert!(
        err <= 1e-5 * scale,
        "gradient off by {err:e} (scale {scale:e})"
    );
}
