//! The tracking law's branch search (docs/math.md §8): on a clustering instance with two
//! known branches of local optima, the search finds the strictly lower one, the law flies
//! there within the speed limit and then tracks it; with a margin larger than the gap it
//! stays; the record counts the switch and its steps. The branches are checked against the
//! closed-form centroids of their clusters, not against the search's own output.

mod common;

use common::cli::{code, json_of, parasdm, scratch, stderr, write};
use parasdm::dynamics::{
    BranchSearch, ControlLaw, Dynamics, Integrator, Simulation, SimulationSettings, Simulator,
};
use parasdm::models::clustering::Clustering;
use parasdm::{Error, ParaSdm, Role, SoftSettings, SoftSolver};

const BETA: f64 = 1.0;
const LIMIT: f64 = 2.0;
const STEP: f64 = 0.02;

/// Three clusters on the x axis: three points at x = -5, one at 0 (walking slowly up), one
/// at 5; two facilities. Two branches of local optima: A = {L | M, R} (one facility at -5,
/// one at the centroid of M and R, hard cost about 12.5) and B = {L, M | R} (at -3.75 and
/// 5, about 18.75). The facilities start on B.
fn two_branches() -> Clustering {
    let points = [
        [-5.0, 0.0],
        [-5.0, 0.2],
        [-5.0, -0.2],
        [0.0, 0.0],
        [5.0, 0.0],
    ];
    let walk = Dynamics::ConstantVelocity {
        velocity: vec![0.0, 0.05],
    };
    Clustering::with_facilities(&points, vec![[-3.75, 0.0], [5.0, 0.0]])
        .unwrap()
        .with_motion(vec![None, None, None, Some(walk), None])
        .unwrap()
}

fn settings(search: Option<BranchSearch>) -> SimulationSettings {
    SimulationSettings::default()
        .beta(BETA)
        .horizon(2.0)
        .output_interval(STEP)
        .integrator(Integrator::Rk4 { step: STEP })
        .speed_limit(Some(LIMIT))
        .law(ControlLaw::Tracking {
            gain: 10.0,
            sampling: None,
        })
        .branch_search(search)
}

fn run(model: &Clustering, search: Option<BranchSearch>) -> Simulation {
    Simulator::new(model)
        .settings(settings(search))
        .run()
        .unwrap()
}

/// The facilities' positions in a frame's parameters.
fn facilities(model: &Clustering, theta: &[f64]) -> Vec<[f64; 2]> {
    let mut params = model.parameters();
    params.as_mut_slice().copy_from_slice(theta);
    model.facility_positions(&params)
}

/// `𝒱` at θ, from a fresh solve.
fn free_energy(model: &Clustering, theta: &[f64]) -> f64 {
    let mut solver = SoftSolver::new(model, BETA, SoftSettings::default()).unwrap();
    let mut params = model.parameters();
    params.as_mut_slice().copy_from_slice(theta);
    solver.set_parameters(&params).unwrap();
    solver.solve().unwrap().as_ref().free_energy
}

/// The largest move of a facility between consecutive frames (one per RK4 step).
fn fastest_move(model: &Clustering, sim: &Simulation) -> f64 {
    sim.frames
        .windows(2)
        .flat_map(|w| {
            let (a, b) = (
                facilities(model, &w[0].parameters),
                facilities(model, &w[1].parameters),
            );
            a.into_iter()
                .zip(b)
                .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
                .collect::<Vec<_>>()
        })
        .fold(0.0, f64::max)
}

#[test]
fn the_search_finds_the_lower_branch_and_the_law_flies_there_within_the_speed_limit() {
    let model = two_branches();
    let sim = run(&model, Some(BranchSearch::every(0.1)));
    // one switch, at the first search, to a branch lower by about 12.5/18.75 - 1
    assert_eq!(sim.branch_switches.len(), 1, "{:?}", sim.branch_switches);
    let switch = sim.branch_switches[0];
    assert!((switch.t - 0.1).abs() < 1e-9, "switched at {}", switch.t);
    assert!(
        switch.gain > 5.0 && switch.gain < 7.5,
        "gain {}",
        switch.gain
    );
    // the flight: every step within the speed limit, so the far facility (2.5 from its
    // position on B to A's) arrives no sooner than 2.5 / LIMIT after the switch
    assert!(fastest_move(&model, &sim) <= LIMIT * STEP * (1.0 + 1e-9));
    let arrival = arrival(&model, &sim);
    assert!(
        arrival >= switch.t + 2.45 / LIMIT - 1e-9,
        "arrived at {arrival}"
    );
    let flagged = sim.steps.iter().filter(|s| s.branch_switching).count();
    assert_eq!(flagged, sim.switching_steps);
    assert!(sim.switching_steps > 0);
    // the transfer is one run of steps right after the switch, flown at the limit
    let first = sim.steps.iter().position(|s| s.branch_switching).unwrap();
    assert!(sim.steps[first..first + sim.switching_steps]
        .iter()
        .all(|s| s.branch_switching));
    assert!(sim.steps[first].saturated);
    // at the end: on branch A, the facilities at the centroids of {L} and {M, R} (β = 1 puts
    // a weight below e^-6 on the other facility: centroids to about 1e-2)
    let last = sim.frames.last().unwrap();
    let mut end = facilities(&model, &last.parameters);
    end.sort_by(|p, q| p[0].total_cmp(&q[0]));
    let m_y = 0.05 * last.t;
    let expected = [[-5.0, 0.0], [2.5, 0.5 * m_y]];
    for (p, q) in end.iter().zip(&expected) {
        assert!(
            (p[0] - q[0]).hypot(p[1] - q[1]) < 2e-2,
            "{end:?} vs {expected:?}"
        );
    }
    // and tracked there: F small, 𝒱 below the start's branch at the same time
    assert!(sim.steps.last().unwrap().grad_norm < 1e-3);
    let mut on_b = last.parameters.clone();
    let layout = model.parameters();
    let comps = layout.components_with(Role::Manipulable);
    for (&i, x) in comps.iter().zip([-3.75, 0.0, 5.0, 0.0]) {
        on_b[i] = x;
    }
    assert!(free_energy(&model, &last.parameters) < free_energy(&model, &on_b) - 5.0);
}

#[test]
fn with_a_margin_above_the_gap_the_law_stays_on_its_branch() {
    let model = two_branches();
    // the gap is a third of 𝒱 on B: a margin of a half never switches
    let sim = run(&model, Some(BranchSearch::every(0.1).margin(0.5)));
    assert!(sim.branch_switches.is_empty());
    assert_eq!(sim.switching_steps, 0);
    assert!(sim.steps.iter().all(|s| !s.branch_switching));
    // the same run as without the search
    let plain = run(&model, None);
    let (a, b) = (sim.frames.last().unwrap(), plain.frames.last().unwrap());
    let gap = a
        .parameters
        .iter()
        .zip(&b.parameters)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(gap < 1e-12, "{gap}");
    let end = facilities(&model, &a.parameters);
    assert!((end[1][0] - 5.0).abs() < 1e-2, "{end:?}");
}

/// When the far facility (from 5 on branch B to 2.5 on A) is first within 0.05 of A's.
fn arrival(model: &Clustering, sim: &Simulation) -> f64 {
    sim.frames
        .iter()
        .find(|f| (facilities(model, &f.parameters)[1][0] - 2.5).abs() < 0.05)
        .map(|f| f.t)
        .expect("the far facility never reached branch A")
}

#[test]
fn a_lower_transfer_gain_flies_the_transfer_below_the_limit() {
    let model = two_branches();
    let fast = run(&model, Some(BranchSearch::every(0.1)));
    let slow = run(
        &model,
        Some(BranchSearch::every(0.1).transfer_gain(Some(0.5))),
    );
    assert_eq!(slow.branch_switches.len(), 1);
    let first = |sim: &Simulation| sim.steps.iter().position(|s| s.branch_switching).unwrap();
    // K = 10: u = K (x - θ₂) asks 25 for the far facility 2.5 away, cut to the limit;
    // K = 0.5 asks 1.25, below it: over the first switching step the distance e to A's
    // position shrinks by e (1 - e^{-0.5 Δt}) ≈ 0.025, not by LIMIT Δt = 0.04
    assert!(fast.steps[first(&fast)].saturated);
    assert!(slow
        .steps
        .iter()
        .all(|s| !(s.branch_switching && s.saturated)));
    let far = |sim: &Simulation, k: usize| facilities(&model, &sim.frames[k].parameters)[1];
    let k = first(&slow);
    let (a, b) = (far(&slow, k), far(&slow, k + 1));
    let moved = (a[0] - b[0]).hypot(a[1] - b[1]);
    let expected = (a[0] - 2.5).abs() * (1.0 - (-0.5 * STEP).exp());
    assert!((moved - expected).abs() < 2e-3, "{moved} vs {expected}");
}

#[test]
fn relocations_alone_find_the_lower_branch() {
    let model = two_branches();
    let sim = run(&model, Some(BranchSearch::every(0.1).anneal(false)));
    assert_eq!(sim.branch_switches.len(), 1);
    let mut end = facilities(&model, &sim.frames.last().unwrap().parameters);
    end.sort_by(|p, q| p[0].total_cmp(&q[0]));
    assert!(
        (end[0][0] + 5.0).abs() < 2e-2 && (end[1][0] - 2.5).abs() < 2e-2,
        "{end:?}"
    );
}

#[test]
fn the_branch_search_is_refused_outside_the_continuous_tracking_law() {
    let search = Some(BranchSearch::every(0.1));
    let lyapunov = settings(search).law(ControlLaw::Lyapunov { k0: 1.0 });
    assert!(matches!(
        lyapunov.validate(),
        Err(Error::InvalidSetting {
            name: "branch_search",
            ..
        })
    ));
    assert!(settings(Some(BranchSearch::every(-1.0)))
        .validate()
        .is_err());
    assert!(settings(Some(BranchSearch::every(0.1).margin(f64::NAN)))
        .validate()
        .is_err());
    assert!(
        settings(Some(BranchSearch::every(0.1).transfer_gain(Some(0.0))))
            .validate()
            .is_err()
    );
    assert!(settings(search).validate().is_ok());
}

/// A `uav_network` file with the given `solver` section.
fn uav_file(solver: serde_json::Value) -> String {
    serde_json::json!({
        "format": "parasdm/1", "kind": "uav_network", "name": "two-uavs",
        "generate": {"users": 6, "uavs": 2, "seed": 4, "motion": {"random": {"speed": 0.5}}},
        "placement": "spread",
        "solver": solver
    })
    .to_string()
}

#[test]
fn the_file_format_reads_the_branch_search_and_names_bad_fields_by_path() {
    use parasdm::format::{self, ModelFile};
    let text = uav_file(
        serde_json::json!({"branch_search": {"period": 0.2, "margin": 1e-3, "anneal": false, "transfer_gain": 4.0}}),
    );
    let ModelFile::UavNetwork(spec) = format::parse(&text).unwrap() else {
        panic!("not a uav_network file");
    };
    let settings = format::simulation_settings_from(spec.solver.as_ref());
    let search = settings.branch_search.expect("the file's branch search");
    assert_eq!(
        (
            search.period,
            search.margin,
            search.anneal,
            search.relocations
        ),
        (0.2, 1e-3, false, true)
    );
    assert_eq!(search.transfer_gain, Some(4.0));
    assert!(settings.validate().is_ok());
    for (solver, path) in [
        (
            serde_json::json!({"branch_search": {"period": 0.1, "margin": -1.0}}),
            "solver.branch_search.margin",
        ),
        (
            serde_json::json!({"branch_search": {"period": 0.0}}),
            "solver.branch_search.period",
        ),
        (
            serde_json::json!({"branch_search": {"period": 0.1, "transfer_gain": -2.0}}),
            "solver.branch_search.transfer_gain",
        ),
        (
            serde_json::json!({"law": "lyapunov", "branch_search": {"period": 0.1}}),
            "solver.branch_search",
        ),
        (
            serde_json::json!({"sampling_period": 0.1, "branch_search": {"period": 0.1}}),
            "solver.branch_search",
        ),
    ] {
        let ModelFile::UavNetwork(spec) = format::parse(&uav_file(solver.clone())).unwrap() else {
            panic!("not a uav_network file");
        };
        let error = spec.compile().unwrap_err().to_string();
        assert!(error.contains(path), "{solver}: {error}");
    }
}

#[test]
fn the_cli_flags_set_the_branch_search_and_refuse_it_outside_the_continuous_law() {
    let dir = scratch("branch-search-flags");
    let solver = serde_json::json!({
        "horizon": 0.3, "integrator": "rk4", "time_step": 0.05, "output_interval": 0.05,
        "speed_limit": 2.0
    });
    let doc: serde_json::Value = serde_json::from_str(&uav_file(solver)).unwrap();
    let file = write(&dir, "two-uavs.json", &doc);
    let run = json_of(&parasdm(&[
        "simulate",
        &file,
        "--quiet",
        "--branch-search",
        "0.1",
        "--branch-margin",
        "1e-3",
        "--branch-transfer-gain",
        "5",
    ]));
    assert_eq!(run["stop"]["kind"], "horizon");
    let steps = run["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 6);
    // the flag is present only where a step flew a transfer
    assert!(steps
        .iter()
        .all(|s| s["branch_switching"].is_null() || s["branch_switching"] == true));
    for (flags, needle) in [
        (vec!["--branch-margin", "0.1"], "--branch-search"),
        (vec!["--branch-transfer-gain", "5"], "--branch-search"),
        (
            vec!["--branch-search", "0.1", "--branch-transfer-gain", "-1"],
            "transfer_gain",
        ),
        (
            vec!["--branch-search", "0.1", "--law", "lyapunov"],
            "continuous tracking law",
        ),
        (
            vec!["--branch-search", "0.1", "--sampling-period", "0.1"],
            "continuous tracking law",
        ),
        (
            vec!["--branch-search", "0.1", "--no-branch-search"],
            "--no-branch-search",
        ),
    ] {
        let mut args = vec!["simulate", file.as_str(), "--quiet"];
        args.extend(&flags);
        let out = parasdm(&args);
        assert_eq!(code(&out), 2, "{flags:?}");
        assert!(stderr(&out).contains(needle), "{flags:?}: {}", stderr(&out));
    }
    // a file's search under another law: the run goes without it and says so
    let searching = serde_json::json!({
        "horizon": 0.1, "integrator": "rk4", "time_step": 0.05, "output_interval": 0.05,
        "branch_search": {"period": 0.1}
    });
    let doc: serde_json::Value = serde_json::from_str(&uav_file(searching)).unwrap();
    let file = write(&dir, "two-uavs-searching.json", &doc);
    for flags in [vec!["--law", "lyapunov"], vec!["--sampling-period", "0.05"]] {
        let mut args = vec!["simulate", file.as_str(), "--quiet"];
        args.extend(&flags);
        let out = parasdm(&args);
        assert_eq!(code(&out), 0, "{flags:?}: {}", stderr(&out));
        assert!(
            stderr(&out).contains("goes without it"),
            "{flags:?}: {}",
            stderr(&out)
        );
        assert!(json_of(&out)["steps"]
            .as_array()
            .unwrap()
            .iter()
            .all(|s| s["branch_switching"].is_null()));
    }
    // the same file under its own law: no note
    let out = parasdm(&["simulate", file.as_str(), "--quiet"]);
    assert_eq!(code(&out), 0, "{}", stderr(&out));
    assert!(
        !stderr(&out).contains("goes without it"),
        "{}",
        stderr(&out)
    );
}
