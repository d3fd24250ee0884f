//! Policy constraints in `parasdm/1`: the tabular `constraints` section and the per-UAV
//! `capacity` of `uav_network` files — hand-checked solves, one-defect files with their JSON
//! paths, infeasible sets named, round trips, and the constrained UAV simulation from JSON.

mod common;

use parasdm::capacity::{ConstrainedSettings, ConstrainedSolver, Constraint, PolicyRoute};
use parasdm::dynamics::simulate_constrained;
use parasdm::format::{self, FormatError, ModelFile, Problem};
use parasdm::{CompiledModel, ParaSdm, Parameters};
use serde_json::{json, Value};

/// Two users (`u1`, `u2`) reach the base through a relay (cost 1, then 0.5) or directly (cost
/// 3); the relay has capacity 1. Hand-solved at any β: the relay is full, each user sends half
/// its traffic through it, the price is `Λ(direct) - Λ(relay) = 3 - 1.5`.
fn tabular() -> Value {
    let mut doc = common::two_users_json();
    doc["constraints"] = json!({
        "capacities": [{"state": "relay", "capacity": 1.0}],
        "linear": [{"terms": [{"state": "u1", "action": "direct"}, {"state": 1, "action": "direct"}], "bound": 1.5}]
    });
    doc
}

fn uav() -> Value {
    json!({
        "format": "parasdm/1", "kind": "uav_network", "name": "capped",
        "generate": {"users": 12, "uavs": 3, "seed": 2, "motion": {"random": {"speed": 0.5}}},
        "placement": "anneal",
        "capacity": 3.5,
        "solver": {"beta": 10.0, "integrator": "rk4", "time_step": 0.02, "horizon": 0.4,
                   "output_interval": 0.1, "speed_limit": 2.0,
                   "annealing": {"beta_start": 1.0, "beta_end": 1000.0, "factor": 1.5}}
    })
}

fn set(doc: &mut Value, pointer: &str, value: Value) {
    let (parent, key) = pointer.rsplit_once('/').unwrap();
    match doc.pointer_mut(parent).unwrap() {
        Value::Object(map) => {
            map.insert(key.to_string(), value);
        }
        Value::Array(items) if key == "-" => items.push(value),
        Value::Array(items) => items[key.parse::<usize>().unwrap()] = value,
        _ => panic!("cannot set {pointer}"),
    }
}

fn problems_of(doc: &Value) -> Vec<Problem> {
    match format::parse(&doc.to_string()).and_then(|m| m.build().map(|_| ())) {
        Ok(()) => Vec::new(),
        Err(e @ FormatError::Io { .. }) => panic!("unexpected {e}"),
        Err(e) => e.problems().to_vec(),
    }
}

#[test]
fn tabular_constraints_solve_to_the_hand_answer_on_both_routes() {
    let model = format::parse(&tabular().to_string())
        .unwrap()
        .build()
        .unwrap();
    assert_eq!(model.constraints().len(), 2);
    assert_eq!(model.constraint_label(0), "constraints.capacities[0]");
    assert_eq!(model.constraint_label(1), "constraints.linear[0]");
    assert_eq!(
        model.constraints()[1],
        Constraint::Linear {
            terms: vec![
                parasdm::capacity::LinearTerm {
                    state: 0,
                    action: 1,
                    weight: 1.0
                },
                parasdm::capacity::LinearTerm {
                    state: 1,
                    action: 1,
                    weight: 1.0
                },
            ],
            bound: 1.5,
        }
    );
    let settings = format::settings_from(None);
    let settings = parasdm::SoftSettings {
        beta: 20.0,
        ..settings
    };
    for route in [PolicyRoute::Fast, PolicyRoute::Clarabel] {
        let policy = parasdm::capacity::PolicySettings {
            route,
            ..Default::default()
        };
        let report = format::solve_report_with(model.as_ref(), settings, policy).unwrap();
        let records = report.constraints.as_ref().unwrap();
        assert_eq!(records[0].state.as_deref(), Some("relay"));
        assert!((records[0].load - 1.0).abs() < 1e-9, "{route:?}");
        assert!((records[0].price - 1.5).abs() < 1e-9, "{route:?}");
        // the direct row carries load 1 ≤ 1.5: slack, no price
        assert!((records[1].load - 1.0).abs() < 1e-9 && records[1].price == 0.0);
        assert!(records.iter().all(|r| r.excess <= 1e-9));
        let mu = report.policy.get("u1").unwrap();
        assert!((mu.get("via-relay").unwrap() - 0.5).abs() < 1e-9);
        let v = report.value.get("u1").unwrap();
        assert!((v - (2.25 - (2f64).ln() / 20.0)).abs() < 1e-9, "{v}");
    }
}

/// (what, defect, expected path, words in the message)
type Defect = fn(&mut Value);
const DEFECTS: &[(&str, Defect, &str, &str)] = &[
    (
        "unknown capacity state",
        |d| set(d, "/constraints/capacities/0/state", json!("relais")),
        "constraints.capacities[0].state",
        "unknown state `relais`",
    ),
    (
        "capacity state index out of range",
        |d| set(d, "/constraints/capacities/0/state", json!(7)),
        "constraints.capacities[0].state",
        "index 7 is out of range",
    ),
    (
        "negative capacity",
        |d| set(d, "/constraints/capacities/0/capacity", json!(-2.0)),
        "constraints.capacities[0].capacity",
        "finite number ≥ 0, got -2",
    ),
    (
        "unknown linear-term state",
        |d| set(d, "/constraints/linear/0/terms/0/state", json!("u3")),
        "constraints.linear[0].terms[0].state",
        "unknown state `u3`",
    ),
    (
        "unknown linear-term action",
        |d| set(d, "/constraints/linear/0/terms/1/action", json!("fly")),
        "constraints.linear[0].terms[1].action",
        "unknown action `fly`",
    ),
    (
        "inadmissible linear-term action",
        |d| {
            set(
                d,
                "/constraints/linear/0/terms/1",
                json!({"state": "relay", "action": "via-relay"}),
            )
        },
        "constraints.linear[0].terms[1]",
        "not admissible in state `relay`",
    ),
    (
        "empty linear row",
        |d| set(d, "/constraints/linear/0/terms", json!([])),
        "constraints.linear[0].terms",
        "at least one term",
    ),
    (
        "infeasible capacity set",
        |d| {
            set(
                d,
                "/constraints/capacities/-",
                json!({"state": "base", "capacity": 1.5}),
            )
        },
        "constraints",
        "constraints.capacities[1] (capacity 1.5 of `base`)",
    ),
    (
        "infeasible linear row",
        |d| set(d, "/constraints/linear/0/bound", json!(0.5)),
        "constraints",
        "infeasible",
    ),
];

/// Applies each defect to a fresh `doc()` and checks the single problem it must produce.
fn assert_defects(doc: impl Fn() -> Value, defects: &[(&str, Defect, &str, &str)]) {
    for (what, defect, path, words) in defects {
        let mut d = doc();
        defect(&mut d);
        let problems = problems_of(&d);
        assert_eq!(problems.len(), 1, "{what}: {problems:?}");
        assert_eq!(problems[0].path, *path, "{what}: {}", problems[0]);
        assert!(
            problems[0].message.contains(words),
            "{what}: `{}` lacks `{words}`",
            problems[0].message
        );
    }
}

#[test]
fn each_tabular_defect_is_reported_at_its_path() {
    assert_eq!(problems_of(&tabular()), Vec::new());
    assert_defects(tabular, DEFECTS);
}

#[test]
fn a_relay_row_bound_below_its_forced_load_names_that_row() {
    // Σ μ(direct|u) ≤ 0.5 forces ≥ 1.5 through the relay of capacity 1: the pair is
    // infeasible together, each alone is not
    let mut doc = tabular();
    set(&mut doc, "/constraints/linear/0/bound", json!(0.5));
    let problems = problems_of(&doc);
    let message = &problems[0].message;
    assert!(
        message.contains("constraints.capacities[0]") && message.contains("constraints.linear[0]"),
        "{message}"
    );
}

const UAV_DEFECTS: &[(&str, Defect, &str, &str)] = &[
    (
        "negative uniform capacity",
        |d| set(d, "/capacity", json!(-1.0)),
        "capacity",
        "finite number ≥ 0, got -1",
    ),
    (
        "wrong number of capacities",
        |d| set(d, "/capacity", json!([3.0, 4.0])),
        "capacity",
        "2 capacities for 3 UAVs",
    ),
    (
        "negative per-UAV capacity",
        |d| set(d, "/capacity", json!([3.0, -4.0, 5.0])),
        "capacity[1]",
        "got -4",
    ),
    (
        "zero capacities leave no strictly feasible policy",
        |d| set(d, "/capacity", json!(0.0)),
        "capacity",
        "nearly infeasible",
    ),
];

#[test]
fn each_uav_capacity_defect_is_reported_at_its_path() {
    let spread = || {
        let mut doc = uav();
        set(&mut doc, "/placement", json!("spread"));
        doc
    };
    assert_eq!(problems_of(&spread()), Vec::new());
    assert_defects(spread, UAV_DEFECTS);
}

#[test]
fn constraints_round_trip_through_json() {
    for doc in [tabular(), uav()] {
        let parsed = format::parse(&doc.to_string()).unwrap();
        let again = format::parse(&parsed.to_json()).unwrap();
        assert_eq!(parsed, again);
    }
    let ModelFile::UavNetwork(m) = format::parse(&uav().to_string()).unwrap() else {
        panic!("wrong kind")
    };
    assert_eq!(m.capacity, Some(format::UavCapacity::Uniform(3.5)));
}

/// `Σ_{s,a} p(r|s,a) μ(a|s)` for every capacity, from a policy and the model's transitions.
fn inflows(
    model: &dyn ParaSdm,
    params: &Parameters,
    policy: &[f64],
    caps: &[Constraint],
) -> Vec<f64> {
    let mut compiled = CompiledModel::new(model).unwrap();
    compiled.set_parameters(params).unwrap();
    caps.iter()
        .map(|c| {
            let Constraint::Capacity { state, .. } = c else {
                panic!("capacities only")
            };
            common::inflow(&compiled, policy, *state)
        })
        .collect()
}

#[test]
fn the_constrained_uav_simulation_from_json_keeps_every_capacity() {
    let ModelFile::UavNetwork(spec) = format::parse(&uav().to_string()).unwrap() else {
        panic!("wrong kind")
    };
    let model = spec.compile().unwrap();
    let caps = model.constraints().to_vec();
    assert_eq!(caps.len(), 3);
    let settings = format::simulation_settings_from(spec.solver.as_ref());
    let sim = simulate_constrained(&model, &settings, &caps).unwrap();
    assert!(!sim.steps.is_empty());
    for s in &sim.steps {
        let excess = s.constraint_excess.unwrap();
        assert!(excess <= 1e-6, "t = {}: excess {excess}", s.t);
    }
    // every frame: a cold constrained solve at its parameters, loads recomputed from μ and p
    let mut solver = ConstrainedSolver::new(
        &model,
        ConstrainedSettings {
            soft: settings.soft,
            ..Default::default()
        },
        &caps,
    )
    .unwrap();
    let mut params = model.parameters();
    let mut bound = false;
    for f in &sim.frames {
        params.as_mut_slice().copy_from_slice(&f.parameters);
        solver.set_parameters(&params).unwrap();
        solver.clear_warm_start();
        let sol = solver.solve().unwrap().clone();
        let loads = inflows(&model, &params, &sol.fixed_point.policy, &caps);
        for (j, (load, c)) in loads.iter().zip(&caps).enumerate() {
            let Constraint::Capacity { capacity, .. } = c else {
                unreachable!()
            };
            assert!(*load <= capacity + 1e-6, "t = {}: UAV {j} load {load}", f.t);
            assert!(
                (load - f.loads[j]).abs() < 1e-6,
                "t = {}: reported {}",
                f.t,
                f.loads[j]
            );
            // prices need not be unique (two full UAVs sharing one undecided user), but the
            // reported ones satisfy complementary slackness
            assert!(f.prices[j] >= 0.0);
            if f.prices[j] > 1e-8 {
                assert!(
                    (load - capacity).abs() <= 1e-6,
                    "t = {}: priced UAV {j} slack",
                    f.t
                );
            }
        }
        // 𝒱 is unique: the cold solve agrees with the simulation's
        assert!(
            (sol.fixed_point.free_energy - f.free_energy).abs()
                <= 1e-8 * f.free_energy.abs().max(1.0),
            "t = {}: {} vs {}",
            f.t,
            sol.fixed_point.free_energy,
            f.free_energy
        );
        bound |= f.prices.iter().any(|&p| p > 0.0);
    }
    assert!(
        bound,
        "the capacities never bind: the test would prove nothing"
    );
    // the report carries the same numbers
    let report = format::simulation_report(&model, &sim);
    assert!(report.max_constraint_excess.unwrap() <= 1e-6);
    let first = report.frames[0].constraints.as_ref().unwrap();
    assert_eq!(first[0].name, "uav-1");
    assert_eq!(first[0].bound, 3.5);
}
