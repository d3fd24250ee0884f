//! `parasdm simulate` run as a built binary on small `uav_network` files.

mod common;

use common::cli::{assert_json_close, code, json_of, parasdm, scratch, stderr, write};
use parasdm::format::{self, ModelFile};
use serde_json::{json, Value};

/// The report the library writes for the `uav_network` file `path` (its own parse, compile
/// and closed loop, the steps `parasdm simulate` runs), as JSON text parsed back, with the
/// wall-clock times of the steps removed.
fn library_report(path: &str) -> Value {
    let parsed = format::load(path).unwrap();
    let ModelFile::UavNetwork(spec) = &parsed else {
        panic!("{path} is not a uav_network file");
    };
    let model = spec.compile().unwrap();
    let settings = format::simulation_settings_from(spec.solver.as_ref());
    let sim = parasdm::dynamics::Simulator::new(&model)
        .settings(settings)
        .constraints(model.constraints())
        .run()
        .unwrap();
    let mut report = format::simulation_report(&model, &sim);
    report.model = parsed.name().map(str::to_string);
    without_wall_times(serde_json::from_str(&serde_json::to_string(&report).unwrap()).unwrap())
}

/// `report` without the steps' `wall_time` (the only field that differs between two runs).
fn without_wall_times(mut report: Value) -> Value {
    for step in report["steps"].as_array_mut().unwrap() {
        assert!(step["wall_time"].as_f64().unwrap() >= 0.0, "{step}");
        step.as_object_mut().unwrap().remove("wall_time");
    }
    report
}

/// Six users walking to waypoints and stopping at t = 0.5, two UAVs away from the optimum,
/// adaptive steps, no speed limit: α ≤ 0 is not promised while users walk, but 𝒱 decreases
/// once they stop.
fn stop_at() -> Value {
    json!({
        "format": "parasdm/1", "kind": "uav_network", "name": "six-users",
        "generate": {"users": 6, "uavs": 2, "seed": 4, "motion": {"stop_at": {"stop_time": 0.5, "speed": 0.5}}},
        "placement": "spread",
        "solver": {"beta": 20.0, "law": "lyapunov", "k0": 1.0, "horizon": 1.0, "output_interval": 0.25, "speed_limit": 5.0}
    })
}

#[test]
fn simulate_writes_steps_frames_and_stop() {
    let dir = scratch("stop-at");
    let file = write(&dir, "stop-at.json", &stop_at());
    let v = json_of(&parasdm(&["simulate", &file, "--quiet"]));
    // every step, frame and counter is the library's own closed loop of the same file
    assert_json_close(&without_wall_times(v.clone()), &library_report(&file), 1e-9);
    assert_eq!(v["model"], "six-users");
    assert_eq!(v["stop"]["kind"], "horizon");
    let steps = v["steps"].as_array().unwrap();
    assert!(steps.len() > 3);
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
        "solver": {"beta": 20.0, "law": "lyapunov", "horizon": 20.0, "output_interval": 1.0}
    });
    let dir = scratch("fly-away");
    let file = write(&dir, "fly-away.json", &doc);
    let out = parasdm(&["simulate", &file, "--quiet"]);
    let v = json_of(&out);
    let stop = &v["stop"];
    assert_eq!(stop["kind"], "blow_up", "{stop}");
    assert!(
        stderr(&out).contains("warning: the run stopped at t = "),
        "{}",
        stderr(&out)
    );
    // the stop, the steps and the frames are the library's own closed loop of the same file
    assert_json_close(&without_wall_times(v.clone()), &library_report(&file), 1e-9);
    let number = |key: &str| stop[key].as_f64().unwrap();
    let (t, alpha, f, u) = (
        number("t"),
        number("alpha"),
        number("grad_norm"),
        number("control_norm"),
    );
    assert!(t > 0.0 && t < 20.0, "{stop}");
    assert_eq!(v["guarantee_voided"], false);
    // the base outruns the law: α > 0, and ‖u‖ is the law's K₀‖F‖ + (α + √(α² + ‖F‖⁴))/‖F‖
    // (K₀ = 1) past the default bound 1e6, or the adaptive step collapsed trying to follow it
    assert!(alpha > 0.0, "{stop}");
    let law = f + (alpha + alpha.hypot(f * f)) / f;
    assert!(
        (u - law).abs() <= 1e-9 * law,
        "‖u‖ = {u}, the law gives {law}"
    );
    let reason = stop["reason"].as_str().unwrap();
    if reason.contains("exceeds") {
        assert!(u > 1e6, "{stop}");
    } else {
        assert!(reason.contains("adaptive step collapsed"), "{reason}");
    }
    // the prescribed motions, in closed form: the users stand, the base flies at (0, −3)
    for frame in v["frames"].as_array().unwrap() {
        let t = frame["t"].as_f64().unwrap();
        assert_eq!(frame["users"], json!([[0.0, 0.0], [1.0, 0.0]]));
        let base = &frame["base"];
        assert_eq!(base[0].as_f64(), Some(0.5));
        let y = base[1].as_f64().unwrap();
        assert!(
            (y - (-2.0 - 3.0 * t)).abs() <= 1e-9 * (1.0 + t),
            "t = {t}: {base}"
        );
    }
}

#[test]
fn the_bundled_fly_away_model_blows_up() {
    let out = parasdm(&["simulate", "models/uav-fly-away.json", "--quiet"]);
    assert_eq!(json_of(&out)["stop"]["kind"], "blow_up");
}

#[test]
fn svg_and_csv_are_written() {
    let dir = scratch("svg");
    let file = write(&dir, "svg.json", &stop_at());
    let (svg, csv, json_out) = (
        dir.join("net.svg"),
        dir.join("steps.csv"),
        dir.join("out.json"),
    );
    let out = parasdm(&[
        "simulate",
        &file,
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
    assert!(out.status.success(), "{}", stderr(&out));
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
    let dir = scratch("bad-input");
    let file = write(&dir, "bad.json", &doc);
    let out = parasdm(&["simulate", &file]);
    assert_eq!(code(&out), 1);
    let err = stderr(&out);
    assert!(err.contains("generate.users"), "{err}");
    assert!(err.contains("solver.speed_limit"), "{err}");
    // another kind: exit 1
    let out = parasdm(&["simulate", "models/small-cells-100.json"]);
    assert_eq!(code(&out), 1);
    assert!(stderr(&out).contains("`small_cells`"), "{}", stderr(&out));
    // a bad horizon: usage error
    let file = write(&dir, "ok.json", &stop_at());
    let out = parasdm(&["simulate", &file, "--horizon", "-1"]);
    assert_eq!(code(&out), 2);
    // an unknown field: exit 1 with its path
    let mut doc = stop_at();
    doc["uav_speed"] = json!(3);
    let file = write(&dir, "unknown.json", &doc);
    let out = parasdm(&["simulate", &file]);
    assert_eq!(code(&out), 1);
    assert!(stderr(&out).contains("uav_speed"));
}

#[test]
fn the_bundled_no_fly_model_reports_its_zones_and_margins() {
    let dir = scratch("no-fly");
    let svg = dir.join("no-fly.svg");
    let out = parasdm(&[
        "simulate",
        "models/uav-no-fly.json",
        "--quiet",
        "--horizon",
        "0.3",
        "--svg",
        svg.to_str().unwrap(),
    ]);
    assert_eq!(code(&out), 0, "{}", stderr(&out));
    let report = json_of(&out);
    assert_eq!(report["zones"].as_array().unwrap().len(), 2);
    assert_eq!(report["zones"][0]["disc"]["radius"], 1.5);
    assert_eq!(report["exclusion"]["violations"], 0);
    assert_eq!(report["exclusion"]["min_separation"], 1.0);
    let steps = report["steps"].as_array().unwrap();
    assert!(steps
        .iter()
        .all(|s| s["exclusion_margin"].as_f64().unwrap() >= -1e-9));
    // the worst margin is the least of the steps' margins
    let least = steps
        .iter()
        .map(|s| s["exclusion_margin"].as_f64().unwrap())
        .fold(f64::INFINITY, f64::min);
    assert_eq!(report["exclusion"]["worst_margin"].as_f64().unwrap(), least);
    let picture = std::fs::read_to_string(&svg).unwrap();
    assert_eq!(picture.matches("class=\"zone\"").count(), 2 * 3);
}

/// `--law` switches the file's law (dropping the other law's gains), the records say which
/// law ran, and a gain of the law not run is an error: in the file at its JSON path, on the
/// command line as a usage error.
#[test]
fn the_law_is_chosen_by_file_and_flags() {
    let dir = scratch("laws");
    let mut doc = stop_at();
    let solver = doc["solver"].as_object_mut().unwrap();
    solver.remove("law");
    solver.remove("k0");
    let file = write(&dir, "laws.json", &doc);
    let tracking = json_of(&parasdm(&[
        "simulate",
        &file,
        "--quiet",
        "--horizon",
        "0.5",
    ]));
    let steps = tracking["steps"].as_array().unwrap();
    assert!(steps.iter().all(|s| s["tracking_error"].is_number()));
    let lyapunov = parasdm(&[
        "simulate",
        &file,
        "--quiet",
        "--horizon",
        "0.5",
        "--law",
        "lyapunov",
        "--k0",
        "2",
    ]);
    let lyapunov = json_of(&lyapunov);
    let steps = lyapunov["steps"].as_array().unwrap();
    assert!(steps
        .iter()
        .all(|s| s["tracking_error"].is_null() && s["hessian_regularised"] == false));

    let out = parasdm(&["simulate", &file, "--quiet", "--k0", "2"]);
    assert_eq!(code(&out), 2);
    assert!(stderr(&out).contains("--law lyapunov"), "{}", stderr(&out));
    let out = parasdm(&[
        "simulate", &file, "--quiet", "--law", "lyapunov", "--gain", "3",
    ]);
    assert_eq!(code(&out), 2);

    doc["solver"]["k0"] = json!(1.0);
    let bad = write(&dir, "k0-without-law.json", &doc);
    let out = parasdm(&["simulate", &bad, "--quiet"]);
    assert_ne!(code(&out), 0);
    assert!(stderr(&out).contains("solver.k0"), "{}", stderr(&out));
    // the flag switching the law drops the file's gain of the other one
    let lyapunov_file = write(&dir, "lyapunov.json", &stop_at());
    let switched = parasdm(&[
        "simulate",
        &lyapunov_file,
        "--quiet",
        "--horizon",
        "0.5",
        "--law",
        "tracking",
    ]);
    assert_eq!(code(&switched), 0, "{}", stderr(&switched));
    assert!(json_of(&switched)["steps"][0]["tracking_error"].is_number());
}
