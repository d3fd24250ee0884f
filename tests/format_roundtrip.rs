//! Round trips: a model built in Rust, serialised and re-read, is the same model and solves to
//! the same numbers; the prescribed dynamics and the cost-term gradients against hand values
//! and finite differences.

use parasdm::format::{
    self, ActionSpec, CostTerm, Dynamics, Endpoint, ModelFile, SolverSection, StateSpec,
    TabularModel, TransitionSpec, Waypoint,
};
use parasdm::{ParaSdm, Role, SoftSettings};

use Endpoint::{Action, From, To};

fn prescribed(name: &str, x: Vec<f64>, dynamics: Dynamics) -> StateSpec {
    let mut s = StateSpec::new(name).with_parameters(x, Role::Prescribed);
    s.dynamics = Some(dynamics);
    s
}

/// Every feature of the tabular kind at least once.
fn model() -> TabularModel {
    let mut m = TabularModel::new(0.9);
    m.name = Some("round-trip".into());
    m.description = Some("built in Rust".into());
    m.states = vec![
        prescribed(
            "walker",
            vec![0.0, 0.0],
            Dynamics::ConstantVelocity {
                velocity: vec![1.0, 0.0],
            },
        ),
        prescribed(
            "spinner",
            vec![2.0, 1.0],
            Dynamics::Circular {
                center: [1.0, 1.0],
                angular_speed: 2.0,
            },
        ),
        prescribed(
            "linear",
            vec![2.0, 3.0],
            Dynamics::Linear {
                a: vec![vec![0.0, 1.0], vec![-1.0, 0.0]],
                b: Some(vec![1.0, 0.0]),
            },
        ),
        prescribed(
            "tour",
            vec![0.0, 0.0],
            Dynamics::Waypoints {
                points: vec![
                    Waypoint {
                        t: 0.0,
                        position: vec![0.0, 0.0],
                    },
                    Waypoint {
                        t: 2.0,
                        position: vec![4.0, 2.0],
                    },
                    Waypoint {
                        t: 3.0,
                        position: vec![4.0, 2.0],
                    },
                ],
            },
        ),
        StateSpec::new("relay").with_parameters(vec![3.0, -1.0], Role::Manipulable),
        StateSpec::new("base")
            .with_parameters(vec![8.0, 0.5], Role::Fixed)
            .terminal(),
    ];
    m.states[4].weight = Some(0.5);
    m.actions = vec![
        ActionSpec {
            parameters: vec![1.0, 1.0],
            role: Role::Manipulable,
            ..ActionSpec::new("beam")
        },
        ActionSpec {
            parameters: vec![0.0, 0.0],
            role: Role::Prescribed,
            dynamics: Some(Dynamics::ConstantVelocity {
                velocity: vec![0.0, -1.0],
            }),
            ..ActionSpec::new("shout")
        },
    ];
    let sq = |x, y, w| CostTerm::squared_distance(x, y, w);
    let d = |x, y, w, e| CostTerm::distance(x, y, w, e);
    m.transitions = vec![];
    for from in ["walker", "spinner", "linear", "tour"] {
        m.transitions.push(TransitionSpec::new(
            from,
            "beam",
            &[("relay", 0.7), (from, 0.3)],
            vec![sq(From, Action, 0.5), d(Action, To, 1.0, 1e-3)],
        ));
        m.transitions.push(TransitionSpec::new(
            from,
            "shout",
            &[("base", 0.6), ("relay", 0.4)],
            vec![CostTerm::Constant(2.0), d(From, To, 0.3, 1e-6)],
        ));
    }
    m.transitions.push(TransitionSpec::new(
        "relay",
        "beam",
        &[("base", 1.0)],
        vec![sq(To, From, 1.0), sq(Action, From, 0.25)],
    ));
    m.transitions.push(TransitionSpec::new(
        "relay",
        "shout",
        &[("base", 0.5), ("relay", 0.5)],
        vec![d(From, To, 2.0, 0.1)],
    ));
    m.solver = Some(SolverSection {
        beta: Some(1.5),
        tolerance: Some(1e-12),
        ..Default::default()
    });
    m
}

#[test]
fn rust_model_round_trips_through_json_and_solves_identically() {
    let original = ModelFile::from(model());
    let text = original.to_json();
    let reread = format::parse(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
    assert_eq!(reread, original);
    let settings = format::settings_from(original.solver());
    assert_eq!(settings.beta, 1.5);
    let a = format::solve_report(original.build().unwrap().as_ref(), settings).unwrap();
    let b = format::solve_report(reread.build().unwrap().as_ref(), settings).unwrap();
    assert_eq!(a, b, "identical numbers, bit for bit");
    assert!(a.free_energy.is_finite());
    assert_eq!(
        a.gradient
            .0
            .iter()
            .map(|(n, _)| n.as_str())
            .collect::<Vec<_>>(),
        ["relay", "beam"]
    );
    // the re-read text serialises to the same text again
    assert_eq!(reread.to_json(), text);
}

#[test]
fn bundled_models_round_trip() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "json") {
            let m = format::load(&path).unwrap();
            assert_eq!(
                format::parse(&m.to_json()).unwrap(),
                m,
                "{}",
                path.display()
            );
        }
    }
}

#[test]
fn prescribed_velocities_match_hand_values() {
    let sdm = model().compile().unwrap();
    let p = sdm.parameters();
    let mut v = vec![0.0; p.len()];
    let block = |v: &[f64], s: usize| v[p.zeta_offset(s)..p.zeta_offset(s) + 2].to_vec();
    sdm.prescribed_velocity(&p, 1.0, &mut v);
    assert_eq!(block(&v, 0), [1.0, 0.0]); // constant velocity
    assert_eq!(block(&v, 1), [0.0, 2.0]); // ω J (x − c) = 2·J·(1, 0)
    assert_eq!(block(&v, 2), [4.0, -2.0]); // A (2, 3) + b = (3, −2) + (1, 0)
    assert_eq!(block(&v, 3), [2.0, 1.0]); // ((4, 2) − (0, 0)) / 2
    assert_eq!(block(&v, 4), [0.0, 0.0]); // manipulable: untouched
    let shout = p.eta_offset(1);
    assert_eq!(v[shout..shout + 2], [0.0, -1.0]); // a prescribed action block
    let beam = p.eta_offset(0);
    assert_eq!(v[beam..beam + 2], [0.0, 0.0]);
    for (t, expected) in [
        (2.5, [0.0, 0.0]),
        (5.0, [0.0, 0.0]),
        (-1.0, [0.0, 0.0]),
        (0.0, [2.0, 1.0]),
    ] {
        let mut v = vec![0.0; p.len()];
        sdm.prescribed_velocity(&p, t, &mut v);
        assert_eq!(block(&v, 3), expected, "waypoints at t = {t}");
    }
}

#[test]
fn cost_terms_match_hand_values() {
    let sdm = model().compile().unwrap();
    let p = sdm.parameters();
    let (walker, relay, base) = (0, 4, 5);
    let (beam, shout) = (0, 1);
    // walker (0,0), beam η = (1,1), relay (3,−1):
    // 0.5 ‖(0,0) − (1,1)‖² + √(‖(1,1) − (3,−1)‖² + 1e-6)
    let c = sdm.cost(walker, beam, relay, &p);
    assert!(
        (c - (0.5 * 2.0 + (8.0f64 + 1e-6).sqrt())).abs() < 1e-12,
        "{c}"
    );
    // relay → base with beam: ‖(8,0.5) − (3,−1)‖² + 0.25 ‖(1,1) − (3,−1)‖²
    let c = sdm.cost(relay, beam, base, &p);
    assert!((c - (25.0 + 2.25 + 0.25 * 8.0)).abs() < 1e-12, "{c}");
    // relay self-loop with shout: 2 √(0 + 0.1²)
    let c = sdm.cost(relay, shout, relay, &p);
    assert!((c - 0.2).abs() < 1e-12, "{c}");
}

/// ∂𝒱/∂θ from `parasdm solve` against central differences of 𝒱 (each perturbed model
/// rebuilt from its description), for the manipulable state and action blocks.
#[test]
fn gradients_match_finite_differences_of_the_free_energy() {
    let settings = SoftSettings {
        beta: 1.5,
        tolerance: 1e-13,
        ..Default::default()
    };
    let free_energy = |m: &TabularModel| {
        let sdm = m.compile().unwrap();
        format::solve_report(&sdm, settings).unwrap().free_energy
    };
    let base = model();
    let report = format::solve_report(&base.compile().unwrap(), settings).unwrap();
    let h = 1e-6;
    type Field = fn(&mut TabularModel) -> &mut Vec<f64>;
    let cases: [(&str, Field); 2] = [
        ("relay", |m| &mut m.states[4].parameters),
        ("beam", |m| &mut m.actions[0].parameters),
    ];
    for (owner, field) in cases {
        let g = report.gradient.get(owner).unwrap();
        for (i, gi) in g.iter().enumerate() {
            let mut plus = base.clone();
            field(&mut plus)[i] += h;
            let mut minus = base.clone();
            field(&mut minus)[i] -= h;
            let fd = (free_energy(&plus) - free_energy(&minus)) / (2.0 * h);
            assert!(
                (gi - fd).abs() <= 1e-6 * (1.0 + fd.abs()),
                "∂𝒱/∂{owner}[{i}] = {gi}, finite difference {fd}"
            );
        }
    }
}

#[test]
fn model_file_implements_deserialize_directly() {
    let text = ModelFile::from(model()).to_json();
    let m: ModelFile = serde_json::from_str(&text).unwrap();
    assert_eq!(m, ModelFile::from(model()));
    assert_eq!(m.kind(), "tabular");
    let err = serde_json::from_str::<ModelFile>(&text.replacen("\"tabular\"", "\"uav\"", 1))
        .unwrap_err()
        .to_string();
    assert!(err.contains("unknown model kind `uav`"), "{err}");
    let err = serde_json::from_str::<ModelFile>(&text.replacen("\"name\"", "\"nom\"", 1))
        .unwrap_err()
        .to_string();
    assert!(err.contains("unknown field `nom`"), "{err}");
}
