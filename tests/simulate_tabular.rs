//! `parasdm simulate` on tabular files: the rain model's frames against an independent
//! library run, the prescribed motion of the rain cell, the feedback laws lowering 𝒱, and a
//! file in which nothing moves.

mod common;

use common::cli::{bundled_json, code, json_of, parasdm, scratch, stderr, write};
use parasdm::dynamics::{ControlLaw, Simulation, SimulationSettings, Simulator};
use parasdm::format::{self, ModelFile, TabularSdm};
use parasdm::ParaSdm;
use serde_json::Value;

const RAIN: &str = "models/uav-rain.json";

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("{v} is not a number"))
}

/// The rain model compiled by the library, and its closed loop with the settings written out
/// here (those of `examples/uav_rain.rs`: β = 2, the tracking law with K = 2, to t = 15,
/// frames every 1.5), not read from the file's `solver` section.
fn library_run() -> (TabularSdm, Simulation) {
    let ModelFile::Tabular(file) = format::load(RAIN).unwrap() else {
        panic!("{RAIN} is tabular");
    };
    let model = file.compile().unwrap();
    let settings = SimulationSettings::default()
        .beta(2.0)
        .law(ControlLaw::Tracking {
            gain: 2.0,
            sampling: None,
        })
        .horizon(15.0)
        .output_interval(1.5);
    let sim = Simulator::new(&model).settings(settings).run().unwrap();
    (model, sim)
}

fn close(a: f64, b: f64, what: &str) {
    assert!(
        (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
        "{what}: {a} against {b}"
    );
}

#[test]
fn the_rain_model_simulates_as_the_library_does() {
    let dir = scratch("tabular-rain");
    let csv = dir.join("steps.csv");
    let out = parasdm(&["simulate", RAIN, "--quiet", "--csv", csv.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let report = json_of(&out);
    let (model, sim) = library_run();
    let params = model.parameters();
    assert_eq!(report["model"], "uav-rain");
    assert_eq!(report["stop"]["kind"], "horizon");
    assert_eq!(report["roles"]["uav-1"], "manipulable");
    assert_eq!(report["roles"]["rain"], "prescribed");
    // steps: 𝒱, ‖F‖ and ‖u‖ of every accepted step
    let steps = report["steps"].as_array().unwrap();
    assert_eq!(steps.len(), sim.steps.len());
    for (s, r) in steps.iter().zip(&sim.steps) {
        close(f(&s["t"]), r.t, "t");
        close(f(&s["free_energy"]), r.free_energy, "𝒱");
        close(f(&s["grad_norm"]), r.grad_norm, "‖F‖");
        close(f(&s["control_norm"]), r.control_norm, "‖u‖");
    }
    assert_eq!(
        std::fs::read_to_string(&csv).unwrap().lines().count(),
        steps.len() + 1
    );
    // frames: every block by name, V*(s) and the most likely action of every state
    let frames = report["frames"].as_array().unwrap();
    assert_eq!(frames.len(), sim.frames.len());
    assert_eq!(frames.len(), 11, "t = 0, 1.5, …, 15");
    let file = bundled_json("uav-rain.json");
    for (row, frame) in frames.iter().zip(&sim.frames) {
        close(f(&row["t"]), frame.t, "frame time");
        close(f(&row["free_energy"]), frame.free_energy, "frame 𝒱");
        for (owner, _, range) in params.blocks() {
            let name = model.owner_name(owner);
            let block = row["parameters"][name].as_array().unwrap();
            assert_eq!(block.len(), range.len(), "{name}");
            for (v, &x) in block.iter().zip(&frame.parameters[range]) {
                close(f(v), x, name);
            }
        }
        for (s, name) in model.state_names().iter().enumerate() {
            close(f(&row["value"][name]), frame.values[s], "V*");
            let action = frame.routes[s].map(|a| model.action_names()[a].as_str());
            assert_eq!(row["policy"][name].as_str(), action, "{name}");
            // the first hop is the successor of that action's row other than the state
            // itself (each row of the file: the intended successor, and "rest" staying)
            let hop = action.and_then(|a| {
                file["transitions"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .find(|t| t["from"] == name.as_str() && t["action"] == a)
                    .and_then(|t| {
                        t["to"]
                            .as_array()
                            .unwrap()
                            .iter()
                            .map(|to| to["state"].as_str().unwrap())
                            .find(|to| to != name)
                    })
            });
            assert_eq!(
                row["routes"][name].as_str(),
                hop,
                "{name} at t = {}",
                frame.t
            );
        }
    }
    // the rain cell drifts at its prescribed velocity (0.4, 0), radius and attenuation kept,
    // and the frame's disc is that block
    for row in frames {
        let t = f(&row["t"]);
        let rain = &row["parameters"]["rain"];
        for (c, want) in [-3.0 + 0.4 * t, 0.0, 1.5, 0.8].into_iter().enumerate() {
            close(f(&rain[c]), want, "rain cell");
        }
        let disc = &row["environment"][0];
        assert_eq!(disc["name"], "rain");
        assert_eq!(
            disc["centre"],
            Value::Array(rain.as_array().unwrap()[..2].to_vec())
        );
        assert_eq!(
            (&disc["radius"], &disc["attenuation"]),
            (&rain[2], &rain[3])
        );
        // user-1 circles the origin at radius 3 (integrated, not exact)
        let user = row["parameters"]["user-1"].as_array().unwrap();
        let radius = f(&user[0]).hypot(f(&user[1]));
        assert!((radius - 3.0).abs() < 1e-4, "user-1 at radius {radius}");
    }
    // the UAVs moved: the law steers them
    let (first, last) = (&frames[0]["parameters"], &frames[10]["parameters"]);
    assert_ne!(first["uav-1"], last["uav-1"]);
}

/// The rain model with nothing prescribed (users and the cell stand still) and the UAVs
/// away from their optimum.
fn still_rain() -> Value {
    let mut doc = bundled_json("uav-rain.json");
    for list in ["states", "environment"] {
        for block in doc[list].as_array_mut().unwrap() {
            let block = block.as_object_mut().unwrap();
            if block.get("role").is_some_and(|r| r == "prescribed") {
                block.remove("role");
                block.remove("dynamics");
            }
        }
    }
    doc
}

#[test]
fn the_feedback_laws_lower_the_free_energy_of_the_still_rain_model() {
    let dir = scratch("tabular-still");
    let file = write(&dir, "still.json", &still_rain());
    // the Lyapunov law: d𝒱/dt = −K0 ‖F‖² with nothing prescribed, so 𝒱 never rises
    let out = parasdm(&[
        "simulate",
        &file,
        "--quiet",
        "--law",
        "lyapunov",
        "--k0",
        "1",
        "--horizon",
        "5",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let report = json_of(&out);
    let steps = report["steps"].as_array().unwrap();
    assert!(steps.len() > 3);
    for w in steps.windows(2) {
        let (a, b) = (f(&w[0]["free_energy"]), f(&w[1]["free_energy"]));
        assert!(
            b <= a + 1e-9 * a.abs(),
            "𝒱 rose at t = {}: {a} → {b}",
            w[1]["t"]
        );
    }
    let frames = report["frames"].as_array().unwrap();
    let (v0, v1) = (
        f(&frames[0]["free_energy"]),
        f(&frames.last().unwrap()["free_energy"]),
    );
    assert!(v1 < v0 - 1e-3, "𝒱 from {v0} to {v1}");
    // the tracking law: ‖F‖ decays like e^(−K t) (K = 2, to t = 3: by e^−6 ≈ 2.5e-3)
    let out = parasdm(&["simulate", &file, "--quiet", "--horizon", "3"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let report = json_of(&out);
    let steps = report["steps"].as_array().unwrap();
    let (g0, g1) = (
        f(&steps[0]["grad_norm"]),
        f(&steps.last().unwrap()["grad_norm"]),
    );
    assert!(g1 < 1e-2 * g0, "‖F‖ from {g0} to {g1}");
    let frames = report["frames"].as_array().unwrap();
    assert!(f(&frames.last().unwrap()["free_energy"]) < f(&frames[0]["free_energy"]));
}

#[test]
fn a_tabular_file_in_which_nothing_moves_is_a_clear_error() {
    let dir = scratch("tabular-fixed");
    let mut doc = still_rain();
    for block in doc["states"].as_array_mut().unwrap() {
        block.as_object_mut().unwrap().remove("role");
    }
    let file = write(&dir, "fixed.json", &doc);
    let out = parasdm(&["simulate", &file, "--quiet"]);
    assert_eq!(code(&out), 1, "{}", stderr(&out));
    let err = stderr(&out);
    assert!(err.contains("nothing moves"), "{err}");
    assert!(
        err.contains("prescribed") && err.contains("manipulable"),
        "says what to add: {err}"
    );
    assert!(out.stdout.is_empty(), "no empty run is written");
    // the same file solves
    assert!(parasdm(&["solve", &file, "--beta", "2", "--quiet"])
        .status
        .success());
    // the library says the same, as a typed error
    let ModelFile::Tabular(spec) = format::parse(&doc.to_string()).unwrap() else {
        panic!("tabular");
    };
    let err = spec.compile_for_simulation().unwrap_err();
    assert!(err.to_string().contains("nothing moves"), "{err}");
}

#[test]
fn the_svg_draws_the_states_with_positions() {
    let dir = scratch("tabular-svg");
    let svg = dir.join("rain.svg");
    let out = parasdm(&[
        "simulate",
        RAIN,
        "--quiet",
        "--horizon",
        "3",
        "--svg",
        svg.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let picture = std::fs::read_to_string(&svg).unwrap();
    let doc = roxmltree::Document::parse(&picture).expect("well-formed SVG");
    let count = |class: &str| {
        doc.descendants()
            .filter(|n| n.attribute("class") == Some(class))
            .count()
    };
    // three panels: three users (not manipulable, not terminal), two UAVs (manipulable)
    assert_eq!(count("user"), 3 * 3);
    assert_eq!(count("uav"), 3 * 2);
    assert!(
        picture.contains("manipulable state"),
        "legend names the relays"
    );
}
