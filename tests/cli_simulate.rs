//! `parasdm simulate` run as a built binary on small `uav_network` files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::{json, Value};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_parasdm"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("parasdm-cli-simulate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn write_model(name: &str, doc: &Value) -> PathBuf {
    let path = scratch(name);
    std::fs::write(&path, serde_json::to_string_pretty(doc).unwrap()).unwrap();
    path
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("the binary runs")
}

fn json_of(out: &Output) -> Value {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not JSON ({e}); stderr: {}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

/// Six users walking to waypoints and stopping at t = 0.5, two UAVs away from the optimum,
/// adaptive steps, no speed limit: α ≤ 0 is not promised while users walk, but 𝒱 decreases
/// once they stop.
fn stop_at() -> Value {
    json!({
        "format": "parasdm/1", "kind": "uav_network", "name": "six-users",
        "generate": {"users": 6, "uavs": 2, "seed": 4, "motion": {"stop_at": {"stop_time": 0.5, "speed": 0.5}}},
        "placement": "spread",
        "solver": {"beta": 20.0, "k0": 1.0, "horizon": 1.0, "output_interval": 0.25, "speed_limit": 5.0}
    })
}

#[test]
fn simulate_writes_steps_frames_and_stop() {
    let file = write_model("stop-at.json", &stop_at());
    let out = run(&["simulate", file.to_str().unwrap(), "--quiet"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = json_of(&out);
    assert_eq!(v["model"], "six-users");
    assert_eq!(v["stop"]["kind"], "horizon");
    assert!(v["guarantee_voided"].is_boolean());
    let steps = v["steps"].as_array().unwrap();
    assert!(steps.len() > 3);
    for key in [
        "t",
        "step",
        "free_energy",
        "grad_norm",
        "alpha",
        "control_norm",
        "vdot_predicted",
        "vdot_realised",
        "sweeps",
        "wall_time",
        "saturated",
    ] {
        assert!(steps[0].get(key).is_some(), "missing step key {key}");
    }
    let last_t = steps.last().unwrap()["t"].as_f64().unwrap();
    assert!((last_t - 1.0).abs() < 1e-9, "ends at {last_t}");
    // 𝒱 never rises on an unsaturated accepted step
    for w in steps.windows(2) {
        if !w[1]["saturated"].as_bool().unwrap() {
            let (a, b) = (
                w[0]["free_energy"].as_f64().unwrap(),
                w[1]["free_energy"].as_f64().unwrap(),
            );
            assert!(
                b <= a + 1e-9 * a.abs(),
                "𝒱 rose at t = {}: {a} → {b}",
                w[1]["t"]
            );
        }
    }
    let frames = v["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 5); // t = 0, 0.25, 0.5, 0.75, 1
    for f in frames {
        assert_eq!(f["users"].as_array().unwrap().len(), 6);
        assert_eq!(f["uavs"].as_array().unwrap().len(), 2);
        assert_eq!(f["base"].as_array().unwrap().len(), 2);
        let routes = f["routes"].as_object().unwrap();
        assert_eq!(routes.len(), 8, "every user and UAV has a next hop");
        assert!(routes
            .values()
            .all(|n| n == "base" || n.as_str().unwrap().starts_with("uav-")));
    }
    // users moved by their waypoints, then stopped
    assert_ne!(frames[0]["users"], frames[2]["users"]);
    assert_eq!(frames[2]["users"], frames[4]["users"]);
}

#[test]
fn the_base_flying_away_is_a_flagged_stop_with_exit_0() {
    let doc = json!({
        "format": "parasdm/1", "kind": "uav_network",
        "users": [{"position": [0.0, 0.0]}, {"position": [1.0, 0.0]}],
        "base": {"position": [0.5, -2.0], "dynamics": {"constant_velocity": {"velocity": [0.0, -3.0]}}},
        "uav_positions": [[0.5, -1.0]],
        "solver": {"beta": 20.0, "horizon": 20.0, "output_interval": 1.0}
    });
    let file = write_model("fly-away.json", &doc);
    let out = run(&["simulate", file.to_str().unwrap(), "--quiet"]);
    assert!(out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("warning:"), "{stderr}");
    let v = json_of(&out);
    let stop = &v["stop"];
    assert_eq!(stop["kind"], "blow_up", "{stop}");
    assert!(stop["t"].as_f64().unwrap() < 20.0);
    assert!(stop["alpha"].as_f64().unwrap() > 0.0);
    assert!(stop["grad_norm"].as_f64().is_some());
    assert!(stop["control_norm"].as_f64().is_some());
    assert!(!stop["reason"].as_str().unwrap().is_empty());
    assert_eq!(v["guarantee_voided"], false);
}

#[test]
fn the_bundled_fly_away_model_blows_up() {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/uav-fly-away.json");
    let out = run(&["simulate", file.to_str().unwrap(), "--quiet"]);
    assert!(out.status.success());
    assert_eq!(json_of(&out)["stop"]["kind"], "blow_up");
}

#[test]
fn svg_and_csv_are_written() {
    let file = write_model("svg.json", &stop_at());
    let (svg, csv, json_out) = (
        scratch("net.svg"),
        scratch("steps.csv"),
        scratch("out.json"),
    );
    let out = run(&[
        "simulate",
        file.to_str().unwrap(),
        "--quiet",
        "--horizon",
        "0.5",
        "--svg",
        svg.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
        "--out",
        json_out.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.stdout.is_empty(), "--out sends the JSON to the file");
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json_out).unwrap()).unwrap();
    let steps = report["steps"].as_array().unwrap();
    // the CSV holds the same records
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[0], "t");
    assert!(header.contains(&"free_energy") && header.contains(&"grad_norm"));
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), steps.len());
    let last: f64 = rows
        .last()
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!((last - 0.5).abs() < 1e-9, "--horizon 0.5 ends at {last}");
    // the network picture: well-formed XML, one user marker per user per panel (3 panels)
    let picture = std::fs::read_to_string(&svg).unwrap();
    let doc = roxmltree::Document::parse(&picture).expect("well-formed SVG");
    assert_eq!(doc.root_element().tag_name().name(), "svg");
    let users = doc
        .descendants()
        .filter(|n| n.tag_name().name() == "polygon" && n.attribute("class") == Some("user"))
        .count();
    assert_eq!(users, 3 * 6);
    let uavs = doc
        .descendants()
        .filter(|n| n.attribute("class") == Some("uav"))
        .count();
    assert_eq!(uavs, 3 * 2);
    // and the 𝒱 / ‖F‖ plot next to it
    let plot = svg.with_file_name("net-lyapunov.svg");
    let plot = std::fs::read_to_string(plot).unwrap();
    let doc = roxmltree::Document::parse(&plot).expect("well-formed SVG");
    assert_eq!(
        doc.descendants()
            .filter(|n| n.tag_name().name() == "polyline")
            .count(),
        2
    );
}

#[test]
fn bad_input_is_a_typed_error_not_a_panic() {
    // a validation problem: exit 1 with the JSON path
    let mut doc = stop_at();
    doc["generate"]["users"] = json!(0);
    doc["solver"]["speed_limit"] = json!(-1.0);
    let file = write_model("bad.json", &doc);
    let out = run(&["simulate", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("generate.users"), "{stderr}");
    assert!(stderr.contains("solver.speed_limit"), "{stderr}");
    // another kind: exit 1
    let chain = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/relay-chain.json");
    let out = run(&["simulate", chain.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    // a bad horizon: usage error
    let file = write_model("ok.json", &stop_at());
    let out = run(&["simulate", file.to_str().unwrap(), "--horizon", "-1"]);
    assert_eq!(out.status.code(), Some(2));
    // an unknown field: exit 1 with its path
    let mut doc = stop_at();
    doc["uav_speed"] = json!(3);
    let file = write_model("unknown.json", &doc);
    let out = run(&["simulate", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("uav_speed"));
}
