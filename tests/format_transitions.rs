//! Tabular files with environment blocks and probability expressions (docs/math.md §9): the
//! bundled rain model's gradient (every block, the rain cell's included) against central
//! finite differences of the free energy, a softmax row likewise, and the JSON paths of bad
//! rows.

mod common;

use common::curvature::{assert_close, fd_product, products, random_vector, WithoutRowCurvature};
use parasdm::format::{self, FormatError, ModelFile};
use parasdm::hessian::CurvatureRoute;
use parasdm::{ParaSdm, Parameters, SoftSettings, SoftSolver};
use serde_json::{json, Value};

const BETA: f64 = 2.0;

fn compile(doc: &Value) -> Result<format::TabularSdm, FormatError> {
    match format::parse(&doc.to_string())? {
        ModelFile::Tabular(t) => t.compile(),
        _ => panic!("not a tabular file"),
    }
}

fn rain_model() -> format::TabularSdm {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/models/uav-rain.json");
    match format::load(path).unwrap() {
        ModelFile::Tabular(t) => t.compile().unwrap(),
        _ => panic!("uav-rain.json is tabular"),
    }
}

/// Checks the adjoint gradient of `model` against central differences on every component.
fn check_gradient(model: &dyn ParaSdm, at: &Parameters) {
    let settings = SoftSettings::default().tolerance(1e-13);
    let mut solver = SoftSolver::new(model, BETA, settings).unwrap();
    solver.set_parameters(at).unwrap();
    solver.solve().unwrap();
    let adjoint = solver.gradient().unwrap();
    let per_parameter = solver.gradient_per_parameter().unwrap().gradient;
    let scale = adjoint.iter().fold(1.0f64, |m, g| m.max(g.abs()));
    let h = 1e-5;
    for i in 0..at.len() {
        assert!((adjoint[i] - per_parameter[i]).abs() <= 1e-9 * scale);
        let mut energy = |x: f64| {
            let mut p = at.clone();
            p.as_mut_slice()[i] += x;
            solver.set_parameters(&p).unwrap();
            solver.solve().unwrap().fixed_point.free_energy
        };
        let fd = (energy(h) - energy(-h)) / (2.0 * h);
        assert!(
            (fd - adjoint[i]).abs() <= 1e-6 * scale,
            "θ{i}: finite difference {fd} vs adjoint {}",
            adjoint[i]
        );
    }
}

#[test]
fn the_rain_model_has_exact_gradients_inside_and_outside_the_cell() {
    let model = rain_model();
    let params = model.parameters();
    let rain = params.environment_index("rain").unwrap();
    assert_eq!(params.environment(rain).len(), 4);
    assert!((0..model.num_states()).any(|s| model.transitions_depend_on_parameters(s, 0)));
    check_gradient(&model, &params);
    // the cell over the first user's links: the rain terms dominate
    let mut wet = params.clone();
    let user = model.state_index("user-1").unwrap();
    let z = wet.zeta(user).to_vec();
    wet.environment_mut(rain)[..2].copy_from_slice(&[z[0] + 0.5, z[1] - 0.3]);
    check_gradient(&model, &wet);
}

#[test]
fn rain_over_a_link_lowers_its_success() {
    let model = rain_model();
    let params = model.parameters();
    let rain = params.environment_index("rain").unwrap();
    let user = model.state_index("user-1").unwrap();
    let uav = model.state_index("uav-1").unwrap();
    let mut solver = SoftSolver::new(&model, BETA, SoftSettings::default()).unwrap();
    solver.solve().unwrap();
    let compiled = solver.model();
    let r = compiled.row_of(user, 0).unwrap();
    let hop = |c: &parasdm::CompiledModel| {
        c.entries(r)
            .find(|&k| c.successor(k) == uav)
            .map(|k| c.probability(k))
            .unwrap()
    };
    let dry = hop(compiled);
    let mut wet = params.clone();
    let mid: Vec<f64> = (0..2)
        .map(|i| 0.5 * (params.zeta(user)[i] + params.zeta(uav)[i]))
        .collect();
    wet.environment_mut(rain)[..2].copy_from_slice(&mid);
    solver.set_parameters(&wet).unwrap();
    solver.solve().unwrap();
    let wet_hop = hop(solver.model());
    // centred on the link's midpoint: exp(−d²/R²) (1 − α σ(r/2w)), R = 4, w = 0.3 in the file
    let (r, alpha) = (params.environment(rain)[2], params.environment(rain)[3]);
    let d2: f64 = (0..2)
        .map(|i| (params.zeta(user)[i] - params.zeta(uav)[i]).powi(2))
        .sum();
    let sigma = 1.0 / (1.0 + (-r / (2.0 * 0.3)).exp());
    let expected = (-d2 / 16.0).exp() * (1.0 - alpha * sigma);
    assert!(
        (wet_hop - expected).abs() < 1e-12,
        "{wet_hop} vs {expected}"
    );
    assert!(wet_hop < 0.5 * dry && (dry - (-d2 / 16.0).exp()).abs() < 1e-3);
}

/// A point `p` told to go to facility `f1` ends at `f1` with 1 − ε, else at one of the
/// facilities by a softmax of distances; facilities are manipulable.
fn softmax_file(epsilon: f64) -> Value {
    let share = json!({ "to": "f1", "a": 1.0, "b": 0.5, "temperature": 0.7, "weight": epsilon });
    json!({
        "format": "parasdm/1", "kind": "tabular", "discount": 0.9,
        "states": [
            { "name": "p", "parameters": [0.0, 0.0] },
            { "name": "f1", "parameters": [1.0, 0.5], "role": "manipulable" },
            { "name": "f2", "parameters": [-0.5, 1.0], "role": "manipulable" },
            { "name": "sink", "parameters": [0.0, 0.0], "terminal": true }
        ],
        "actions": [{ "name": "go-f1" }, { "name": "go-f2" }, { "name": "stop" }],
        "environment": [{ "name": "wind", "parameters": [0.2], "role": "manipulable" }],
        "transitions": [
            { "from": "p", "action": "go-f1",
              "to": [
                { "state": "f1", "p": "rest" },
                { "state": "f2", "p": { "softmax": share } },
                { "state": "sink", "p": { "softmax": share } }
              ],
              "cost": [{ "squared_distance": { "between": ["from", "to"] } }] },
            { "from": "p", "action": "go-f2",
              "to": [{ "state": "f2", "prob": 1.0 }],
              "cost": [{ "squared_distance": { "between": ["from", "to"] } }, { "constant": 0.3 }] },
            { "from": "f1", "action": "stop", "to": [{ "state": "sink", "prob": 1.0 }],
              "cost": [{ "constant": 0.1 }] },
            { "from": "f2", "action": "stop", "to": [{ "state": "sink", "prob": 1.0 }],
              "cost": [{ "constant": 0.1 }] }
        ]
    })
}

#[test]
fn a_softmax_row_has_exact_gradients() {
    let model = compile(&softmax_file(0.4)).unwrap();
    let params = model.parameters();
    assert_eq!(params.environment_index("wind"), Some(0));
    let mut row = Vec::new();
    model.transitions(0, 0, &params, &mut row);
    let sum: f64 = row.iter().map(|(_, p)| p).sum();
    assert!((sum - 1.0).abs() < 1e-15, "{row:?}");
    // the autonomy-aware environment: p(k) = ε σ_k for k ≠ f1, p(f1) = 1 − ε + ε σ_f1, σ a
    // softmax of −(‖p − y_k‖² + 0.5 ‖y_f1 − y_k‖²)/0.7 over f1, f2 and the sink
    let y = [[1.0, 0.5], [-0.5, 1.0], [0.0, 0.0]];
    let logit = |k: usize| {
        let d = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
        -(d([0.0, 0.0], y[k]) + 0.5 * d(y[0], y[k])) / 0.7
    };
    let z: f64 = (0..3).map(|k| logit(k).exp()).sum();
    let sigma = |k: usize| logit(k).exp() / z;
    let expected = [1.0 - 0.4 + 0.4 * sigma(0), 0.4 * sigma(1), 0.4 * sigma(2)];
    for (i, (_, p)) in row.iter().enumerate() {
        assert!((p - expected[i]).abs() < 1e-14, "{row:?} vs {expected:?}");
    }
    check_gradient(&model, &params);
}

#[test]
fn a_softmax_row_has_exact_second_derivatives() {
    // the rest (the intended facility) and the softmax entries, at ε = 0.4
    let model = compile(&softmax_file(0.4)).unwrap();
    let len = model.parameters().len();
    for seed in 0..3 {
        let d = random_vector(len, seed);
        let (hv, route) = products(&model, BETA, &[&d]);
        assert_eq!(route, CurvatureRoute::Exact);
        let fd = fd_product(&model, BETA, &d, 1e-3);
        assert_close(&hv[0], &fd, 1e-6, "softmax row: H d vs finite differences");
        let (differenced, _) = products(&WithoutRowCurvature(&model), BETA, &[&d]);
        assert_close(
            &differenced[0],
            &hv[0],
            1e-7,
            "softmax row: exact vs differenced",
        );
    }
}

fn problem_paths(e: FormatError) -> Vec<String> {
    match e {
        FormatError::Invalid(problems) => problems.into_iter().map(|p| p.path).collect(),
        other => panic!("expected validation problems, got {other}"),
    }
}

#[test]
fn bad_rows_are_named_by_their_json_path() {
    // shares that leave nothing for the rest: 1 − ε is negative
    let mut doc = softmax_file(0.4);
    doc["transitions"][0]["to"][0]["p"] = json!({ "constant": 0.9 });
    let paths = problem_paths(compile(&doc).unwrap_err());
    assert_eq!(paths, vec!["transitions[0].to".to_string()], "{paths:?}");
    // an unknown rain cell, a cell of the wrong length, two rests
    let mut doc = softmax_file(0.4);
    doc["transitions"][1]["to"] = json!([
        { "state": "f2", "p": { "link": { "between": ["from", "to"], "range": 2.0, "rain": "cloud" } } },
        { "state": "p", "p": "rest" }
    ]);
    let paths = problem_paths(compile(&doc).unwrap_err());
    assert_eq!(paths, vec!["transitions[1].to[0].p.link.rain".to_string()]);
    doc["transitions"][1]["to"][0]["p"]["link"]["rain"] = json!("wind");
    let paths = problem_paths(compile(&doc).unwrap_err());
    assert_eq!(paths, vec!["transitions[1].to[0].p.link.rain".to_string()]);
    doc["transitions"][1]["to"][0]["p"] = json!("rest");
    let paths = problem_paths(compile(&doc).unwrap_err());
    assert_eq!(paths, vec!["transitions[1].to[1].p".to_string()]);
}

#[test]
fn environment_blocks_are_checked() {
    let mut doc = softmax_file(0.4);
    doc["environment"] = json!([
        { "name": "wind", "parameters": [0.2], "role": "prescribed" },
        { "name": "p", "parameters": [] }
    ]);
    let paths = problem_paths(compile(&doc).unwrap_err());
    assert_eq!(
        paths,
        vec![
            "environment[0].dynamics".to_string(),
            "environment[1].name".to_string(),
            "environment[1].parameters".to_string()
        ],
        "{paths:?}"
    );
}

/// `F = ∂𝒱/∂θ₂` at θ from a fresh solve.
fn manipulable_gradient(model: &dyn ParaSdm, theta: &[f64]) -> Vec<f64> {
    let settings = SoftSettings::default().tolerance(1e-13);
    let mut solver = SoftSolver::new(model, BETA, settings).unwrap();
    let mut p = solver.model().parameters().clone();
    p.as_mut_slice().copy_from_slice(theta);
    solver.set_parameters(&p).unwrap();
    solver.solve().unwrap();
    let g = solver.gradient().unwrap();
    p.components_with(parasdm::Role::Manipulable)
        .iter()
        .map(|&i| g[i])
        .collect()
}

/// Under the tracking law `dF/dt = -K F` while the rain cell drifts: `H` and `Mκ` come from
/// central differences of the adjoint gradient (its ∂p terms included); `F` at each frame
/// is re-solved from scratch, not taken from the run.
#[test]
fn the_tracking_law_follows_the_rain() {
    use parasdm::dynamics::{ControlLaw, Integrator, SimulationSettings, Simulator, Stop};
    let model = rain_model();
    let gain = 2.0;
    let settings = SimulationSettings::default()
        .beta(BETA)
        .law(ControlLaw::Tracking {
            gain,
            sampling: None,
        })
        .horizon(0.6)
        .output_interval(0.1)
        .integrator(Integrator::Rk4 { step: 0.01 });
    let sim = Simulator::new(&model).settings(settings).run().unwrap();
    assert_eq!(sim.stop, Stop::Horizon, "{:?}", sim.stop);
    let rain = model.parameters().environment_offset(0);
    let first = &sim.frames[0].parameters;
    let last = &sim.frames.last().unwrap().parameters;
    // the frames record the environment block, which drifts at its velocity 0.4
    assert!((last[rain] - first[rain] - 0.4 * 0.6).abs() < 1e-9);
    let f0 = manipulable_gradient(&model, first);
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!(norm(&f0) > 1e-2, "start away from the optimum: {f0:?}");
    for frame in &sim.frames {
        let f = manipulable_gradient(&model, &frame.parameters);
        let decay = (-gain * frame.t).exp();
        let off: Vec<f64> = f.iter().zip(&f0).map(|(a, b)| a - b * decay).collect();
        assert!(
            norm(&off) <= 1e-5 * norm(&f0),
            "t = {}: F = {f:?}, expected {:?}",
            frame.t,
            f0.iter().map(|b| b * decay).collect::<Vec<_>>()
        );
    }
}
