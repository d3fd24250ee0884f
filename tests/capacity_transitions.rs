//! Capacity constraints on models whose transition probabilities depend on the parameters
//! (docs/math.md §7, §9): the constrained gradient against central finite differences of the
//! constrained solve, and the constrained fixed point moved to θ against one built at θ.

use parasdm::capacity::{ConstrainedSettings, ConstrainedSolver, Constraint, PolicySettings};
use parasdm::models::random::{RandomModel, RandomModelSpec};
use parasdm::models::random_transitions::RandomTransitionModel;
use parasdm::{Error, ParaSdm, Role, SoftSettings};
use proptest::prelude::*;
use proptest::strategy::ValueTree;

mod common;
use common::strategies::random_spec;
use common::{busiest_capacities, central_difference, At};

const BETA: f64 = 8.0;

fn settings() -> ConstrainedSettings {
    ConstrainedSettings::default()
        .soft(SoftSettings::default().tolerance(1e-11).max_iterations(300))
        .policy(PolicySettings::default())
}

fn spec() -> impl Strategy<Value = (RandomModelSpec, f64, f64)> {
    (
        random_spec(5..15, 2..4, 2..4, &[0.9, 1.0]),
        0.5f64..1.0,
        prop_oneof![Just(0.0), Just(6.0)],
    )
}

fn model_of((spec, share, depth): (RandomModelSpec, f64, f64)) -> RandomTransitionModel {
    RandomTransitionModel::new(RandomModel::new(spec), share, depth, Role::Manipulable)
}

/// A constrained solver of `model` under `caps`, solved, with some price positive; `None`
/// where the capacities are (nearly) infeasible or none binds.
fn binding_solver<'m>(
    model: &'m dyn ParaSdm,
    caps: &[Constraint],
) -> Option<ConstrainedSolver<'m>> {
    let mut solver = match ConstrainedSolver::new(model, caps, BETA, settings()) {
        Err(Error::InfeasibleConstraints { .. } | Error::NearlyInfeasibleConstraints { .. }) => {
            return None
        }
        other => other.unwrap(),
    };
    let sol = solver.solve().ok()?;
    sol.prices.iter().any(|&p| p > 1e-6).then_some(solver)
}

/// The instances of the tests below: sizes, discounts, shares, depths and capacity fractions
/// drawn from a seeded stream (each test asserts that enough of them bind).
fn instances() -> Vec<((RandomModelSpec, f64, f64), f64, f64)> {
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let strategy = (spec(), 0.5f64..0.9, -0.6f64..0.6);
    (0..24)
        .map(|_| strategy.new_tree(&mut runner).unwrap().current())
        .collect()
}

#[test]
fn constrained_gradient_with_moving_transitions_matches_finite_differences() {
    let mut checked = 0;
    for (spec, fraction, _) in instances() {
        let model = model_of(spec);
        let Some(caps) = busiest_capacities(&model, BETA, fraction, 2) else {
            continue;
        };
        let Some(mut solver) = binding_solver(&model, &caps) else {
            continue;
        };
        if !solver.model().transitions_depend_on_parameters() {
            continue;
        }
        let gradient = solver.gradient().unwrap();
        let base = model.parameters();
        let scale = gradient.iter().fold(1.0f64, |m, g| m.max(g.abs()));
        for (i, g) in gradient.iter().enumerate() {
            let fd = central_difference(&mut solver, &base, i, 1e-5);
            assert!(
                (fd - g).abs() <= 1e-5 * scale,
                "{spec:?}: θ{i}: finite difference {fd} vs gradient {g} (scale {scale})"
            );
        }
        checked += 1;
    }
    assert!(
        checked >= 8,
        "only {checked} instances with binding capacities"
    );
}

#[test]
fn constrained_fixed_point_moved_to_theta_equals_one_built_at_theta() {
    let mut checked = 0;
    for (spec, fraction, shift) in instances() {
        let model = model_of(spec);
        let Some(caps) = busiest_capacities(&model, BETA, fraction, 2) else {
            continue;
        };
        let Some(mut solver) = binding_solver(&model, &caps) else {
            continue;
        };
        let mut moved = model.parameters();
        let wind = moved.environment_offset(0);
        moved.as_mut_slice()[wind] += shift;
        moved.as_mut_slice()[wind + 1] -= 0.5 * shift;
        let fresh_model = At(&model, moved.clone());
        let mut fresh = match ConstrainedSolver::new(&fresh_model, &caps, BETA, settings()) {
            Err(
                Error::InfeasibleConstraints { .. } | Error::NearlyInfeasibleConstraints { .. },
            ) => {
                // the move must then be refused too, and leave the solver where it was
                assert!(solver.set_parameters(&moved).is_err());
                assert_eq!(solver.model().parameters(), &model.parameters());
                continue;
            }
            other => other.unwrap(),
        };
        solver.set_parameters(&moved).unwrap();
        let a = solver.solve().unwrap().clone();
        let b = fresh.solve().unwrap().clone();
        let scale = b
            .fixed_point
            .values
            .iter()
            .fold(1.0f64, |m, v| m.max(v.abs()));
        for (s, (x, y)) in a
            .fixed_point
            .values
            .iter()
            .zip(&b.fixed_point.values)
            .enumerate()
        {
            assert!(
                (x - y).abs() <= 1e-8 * scale,
                "V({s}): moved {x} vs fresh {y}"
            );
        }
        for (r, (x, y)) in a
            .fixed_point
            .policy
            .iter()
            .zip(&b.fixed_point.policy)
            .enumerate()
        {
            assert!((x - y).abs() <= 1e-7, "μ row {r}: moved {x} vs fresh {y}");
        }
        // primal feasibility and complementary slackness at θ, loads counted afresh from the
        // probabilities of the model compiled at θ
        let compiled = fresh.model();
        for (j, c) in caps.iter().enumerate() {
            let Constraint::Capacity { state, capacity } = *c else {
                unreachable!()
            };
            let load: f64 = (0..compiled.num_rows())
                .map(|r| {
                    compiled
                        .entries(r)
                        .filter(|&k| compiled.successor(k) == state)
                        .map(|k| compiled.probability(k) * a.fixed_point.policy[r])
                        .sum::<f64>()
                })
                .sum();
            assert!(
                load <= capacity + 1e-7 * (1.0 + capacity),
                "load {load} > {capacity}"
            );
            assert!((load - a.loads[j]).abs() <= 1e-9 * (1.0 + capacity));
            assert!(a.prices[j] >= 0.0);
            assert!(
                a.prices[j] * (capacity - load) <= 1e-6 * (1.0 + a.prices[j]),
                "complementary slackness {j}: price {} slack {}",
                a.prices[j],
                capacity - load
            );
        }
        checked += 1;
    }
    assert!(
        checked >= 8,
        "only {checked} instances with binding capacities"
    );
}
