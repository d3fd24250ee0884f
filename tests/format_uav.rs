//! The `uav_network` kind: compilation, validation with JSON paths, placement, settings.

use parasdm::dynamics::frame_by_frame::hard_cost_at;
use parasdm::dynamics::{ControlLaw, Integrator};
use parasdm::format::{self, ModelFile, NamedModel, UavNetworkModel};
use parasdm::{ParaSdm, Role, SoftSettings};
use serde_json::{json, Value};

fn file(doc: &Value) -> UavNetworkModel {
    match format::parse(&doc.to_string()).unwrap_or_else(|e| panic!("{e}")) {
        ModelFile::UavNetwork(m) => m,
        other => panic!("wrong kind {}", other.kind()),
    }
}

fn explicit() -> Value {
    json!({
        "format": "parasdm/1", "kind": "uav_network",
        "users": [
            {"position": [0.0, 0.0], "dynamics": {"constant_velocity": {"velocity": [0.5, 0.0]}}},
            {"position": [4.0, 0.0]},
            {"position": [0.0, 4.0], "dynamics": {"circular": {"center": [2.0, 2.0], "angular_speed": 0.1}}}
        ],
        "base": {"position": [2.0, -3.0], "dynamics": {"constant_velocity": {"velocity": [0.0, 0.1]}}},
        "uav_positions": [[1.0, 1.0], [3.0, 1.0]],
        "solver": {"beta": 5.0, "law": "lyapunov", "k0": 2.0, "horizon": 3.0, "integrator": "rk4", "time_step": 0.005, "speed_limit": 1.5}
    })
}

#[test]
fn an_explicit_file_compiles_with_roles_names_and_motion() {
    let model = file(&explicit()).compile().unwrap();
    assert_eq!(model.num_states(), 3 + 2 + 1);
    assert_eq!(model.num_actions(), 3);
    assert_eq!(model.state_name(0), "user-1");
    assert_eq!(model.state_name(3), "uav-1");
    assert_eq!(model.state_name(5), "base");
    assert_eq!(model.action_name(2), "to-base");
    assert!(model.is_terminal(5));
    let p = model.parameters();
    assert_eq!(p.state_role(0), Role::Prescribed);
    assert_eq!(p.state_role(3), Role::Manipulable);
    assert_eq!(p.state_role(5), Role::Prescribed);
    assert_eq!(p.zeta(4), &[3.0, 1.0]);
    // the motion laws reach the engine: user 1 walks right, user 2 stands, the base climbs
    let mut v = vec![0.0; p.len()];
    model.prescribed_velocity(&p, 0.0, &mut v);
    assert_eq!(&v[p.zeta_offset(0)..p.zeta_offset(0) + 2], &[0.5, 0.0]);
    assert_eq!(&v[p.zeta_offset(1)..p.zeta_offset(1) + 2], &[0.0, 0.0]);
    // circular about (2, 2) at ω = 0.1 from (0, 4): ẋ = -ω (y - 2), ẏ = ω (x - 2)
    let o = p.zeta_offset(2);
    assert!((v[o] + 0.2).abs() < 1e-12 && (v[o + 1] + 0.2).abs() < 1e-12);
    assert_eq!(&v[p.zeta_offset(5)..p.zeta_offset(5) + 2], &[0.0, 0.1]);
}

#[test]
fn solver_section_maps_to_simulation_settings() {
    let m = file(&explicit());
    let s = format::simulation_settings_from(m.solver.as_ref());
    assert_eq!(s.law, ControlLaw::Lyapunov { k0: 2.0 });
    assert_eq!(s.horizon, 3.0);
    assert_eq!(s.output_interval, 3.0 / 20.0);
    assert_eq!(s.speed_limit, Some(1.5));
    assert_eq!(s.integrator, Integrator::Rk4 { step: 0.005 });
    assert_eq!(s.beta, 5.0);
    let defaults = format::simulation_settings_from(None);
    assert!(matches!(defaults.integrator, Integrator::Adaptive { .. }));
    assert_eq!(defaults.speed_limit, None);
}

#[test]
fn every_problem_is_reported_with_its_path() {
    let mut doc = explicit();
    doc["users"][0]["position"] = json!([0.0, 0.0, 1.0]);
    doc["users"][1]["dynamics"] = json!({"constant_velocity": {"velocity": [1.0]}});
    doc["uavs"] = json!(3);
    doc["solver"]["output_interval"] = json!(0.0);
    let err = file(&doc).compile().unwrap_err();
    let paths: Vec<&str> = err.problems().iter().map(|p| p.path.as_str()).collect();
    for expected in [
        "users[0].position",
        "users[1].dynamics",
        "uavs",
        "solver.output_interval",
    ] {
        assert!(
            paths.iter().any(|p| p.starts_with(expected)),
            "{expected} missing from {paths:?}"
        );
    }
    // generate excludes the explicit fields; its own fields are checked
    let doc = json!({
        "format": "parasdm/1", "kind": "uav_network",
        "users": [{"position": [0.0, 0.0]}], "uavs": 2,
        "generate": {"users": 5, "uavs": 0, "seed": 1, "side": -1.0, "motion": {"stop_at": {"stop_time": 0.0, "speed": 1.0}}}
    });
    let err = file(&doc).compile().unwrap_err();
    let paths: Vec<&str> = err.problems().iter().map(|p| p.path.as_str()).collect();
    assert_eq!(
        paths,
        [
            "users",
            "uavs",
            "generate.uavs",
            "generate.side",
            "generate.motion.stop_at.stop_time"
        ]
    );
    // neither a base nor UAVs
    let doc =
        json!({"format": "parasdm/1", "kind": "uav_network", "users": [{"position": [0.0, 0.0]}]});
    let err = file(&doc).compile().unwrap_err();
    let paths: Vec<&str> = err.problems().iter().map(|p| p.path.as_str()).collect();
    assert_eq!(paths, ["base", ""]);
    // unknown fields stop the parse with their path
    let mut doc = explicit();
    doc["base"]["speed"] = json!(1.0);
    let err = format::parse(&doc.to_string()).unwrap_err();
    assert_eq!(err.problems()[0].path, "base.speed");
    assert!(err.problems()[0].message.contains("speed"));
}

#[test]
fn annealed_placement_beats_the_spread_start() {
    let doc = |placement: &str| {
        json!({
            "format": "parasdm/1", "kind": "uav_network", "placement": placement,
            "generate": {"users": 16, "uavs": 3, "seed": 9, "motion": {"random": {"speed": 0.3}}}
        })
    };
    let annealed = file(&doc("anneal")).compile().unwrap();
    let spread = file(&doc("spread")).compile().unwrap();
    let beta = 1e4;
    let hard = SoftSettings::default().max_iterations(20_000);
    let cost = |m: &dyn ParaSdm| hard_cost_at(m, m.parameters().as_slice(), beta, hard).unwrap();
    let (a, s) = (cost(annealed.as_sdm()), cost(spread.as_sdm()));
    assert!(a < s, "annealed {a} vs spread {s}");
    // same users either way
    let (pa, ps) = (annealed.parameters(), spread.parameters());
    assert_eq!(pa.zeta(0), ps.zeta(0));
}

#[test]
fn checking_a_file_does_not_anneal_its_placement() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/uav-network.json"
    ))
    .unwrap();
    let parsed = format::parse(&text).unwrap();
    let (checked, unannealed) = parsed.check().unwrap();
    assert!(unannealed);
    let built = parsed.build().unwrap();
    let (c, b) = (checked.as_sdm().parameters(), built.as_sdm().parameters());
    let n = checked.as_sdm().num_states();
    let users: Vec<&[f64]> = (0..n)
        .filter(|&s| c.state_role(s) == Role::Prescribed && !checked.as_sdm().is_terminal(s))
        .map(|s| c.zeta(s))
        .collect();
    let uavs: Vec<usize> = (0..n)
        .filter(|&s| c.state_role(s) == Role::Manipulable)
        .collect();
    assert_eq!(uavs.len(), 4);
    for &j in &uavs {
        // checked: each UAV starts on a user (farthest-point spread); built: annealed off them
        assert!(users.contains(&c.zeta(j)), "UAV {j} at {:?}", c.zeta(j));
        assert!(!users.contains(&b.zeta(j)), "UAV {j} at {:?}", b.zeta(j));
    }
    // a file with explicit positions has nothing to anneal
    let (_, unannealed) = format::parse(&explicit().to_string())
        .unwrap()
        .check()
        .unwrap();
    assert!(!unannealed);
}
