//! The HTML viewer without a browser: every bundled model makes a page through the CLI, and the
//! data the page embeds decodes (by its documented layout) to exactly the report's frames,
//! steps, capacities and annealing path; optional layers and bad reports.

mod viewer_page;

use std::path::Path;

use parasdm::render::animation::{Animation, NodeKind, Zone};
use parasdm::render::html;
use proptest::prelude::*;
use serde_json::{json, Value};
use viewer_page::{
    annealed_models, dynamic_models, embedded, f64s, i32s, recorded_positions, report_with_layers,
    run, scratch, xy,
};

/// The node names of a page, and the index of `name`.
fn index_of(data: &Value, name: &str) -> i32 {
    data["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .position(|n| n["name"] == name)
        .map_or(-1, |i| i as i32)
}

/// Checks a simulation page's frames and steps against its JSON report, number for number.
fn check_simulation(file: &Path, report: &Value, data: &Value) {
    let frames = report["frames"].as_array().unwrap();
    let routes = if frames[0].get("assignment").is_some() {
        "assignment"
    } else {
        "routes"
    };
    let nodes = data["nodes"].as_array().unwrap();
    let n = nodes.len();
    assert_eq!(n, recorded_positions(file, report, &frames[0]).0.len());
    let f = frames.len();
    assert_eq!(data["frames"]["count"], f);
    let at = f64s(&data["frames"]["at"]);
    let value = f64s(&data["frames"]["value"]);
    let positions = f64s(&data["frames"]["positions"]);
    let next = i32s(&data["frames"]["next"]);
    assert_eq!(positions.len(), f * n * 2);
    assert_eq!(next.len(), f * n);
    for (k, frame) in frames.iter().enumerate() {
        assert_eq!(at[k], frame["t"].as_f64().unwrap(), "frame {k}: t");
        assert_eq!(
            value[k],
            frame["free_energy"].as_f64().unwrap(),
            "frame {k}: 𝒱"
        );
        let (expected, _) = recorded_positions(file, report, frame);
        for (i, p) in expected.iter().enumerate() {
            let o = 2 * (k * n + i);
            assert_eq!(
                [positions[o], positions[o + 1]],
                *p,
                "{}: frame {k}, node {i}",
                file.display()
            );
        }
        for (from, to) in frame[routes].as_object().unwrap() {
            let s = index_of(data, from) as usize;
            assert_eq!(
                next[k * n + s],
                index_of(data, to.as_str().unwrap()),
                "frame {k}: {from}"
            );
        }
        let routed = frame[routes].as_object().unwrap().len();
        let unrouted = next[k * n..(k + 1) * n]
            .iter()
            .filter(|&&t| t == -1)
            .count();
        assert_eq!(
            routed + unrouted,
            n,
            "frame {k}: every node routed or terminal"
        );
    }
    // tabular runs: V*(s) of every node, the rain cells as discs as opaque as their attenuation
    if frames[0].get("value").is_some() {
        let values = f64s(&data["frames"]["node_values"]);
        assert_eq!(values.len(), f * n);
        for (k, frame) in frames.iter().enumerate() {
            for (i, node) in nodes.iter().enumerate() {
                let name = node["name"].as_str().unwrap();
                assert_eq!(values[k * n + i], frame["value"][name].as_f64().unwrap());
            }
        }
    }
    for (k, frame) in frames.iter().enumerate() {
        let drawn = data["frames"]["environment"][k].as_array().unwrap();
        let recorded = frame["environment"]
            .as_array()
            .map_or(&[][..], |l| l.as_slice());
        assert_eq!(drawn.len(), recorded.len(), "frame {k}: environment");
        for (d, r) in drawn.iter().zip(recorded) {
            assert_eq!(d["shape"], "disc");
            assert_eq!(d["name"], r["name"]);
            assert_eq!(d["centre"], r["centre"]);
            assert_eq!(d["radius"], r["radius"]);
            assert_eq!(d["opacity"], r["attenuation"]);
        }
    }
    // capacities: [load, bound, price] of each constrained node
    if let Some(list) = frames[0].get("constraints") {
        let constrained: Vec<i32> = data["constrained"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_i64().unwrap() as i32)
            .collect();
        let c = constrained.len();
        assert_eq!(c, list.as_array().unwrap().len());
        let caps = f64s(&data["frames"]["capacities"]);
        assert_eq!(caps.len(), f * c * 3);
        for (k, frame) in frames.iter().enumerate() {
            for (j, record) in frame["constraints"].as_array().unwrap().iter().enumerate() {
                assert_eq!(
                    constrained[j],
                    index_of(data, record["state"].as_str().unwrap())
                );
                let o = 3 * (k * c + j);
                assert_eq!(caps[o], record["load"].as_f64().unwrap());
                assert_eq!(caps[o + 1], record["bound"].as_f64().unwrap());
                assert_eq!(caps[o + 2], record["price"].as_f64().unwrap());
            }
        }
    } else {
        assert!(data["frames"]["capacities"].is_null());
    }
    // the step curves
    let steps = report["steps"].as_array().unwrap();
    let series = data["series"].as_array().unwrap();
    for (name, key) in [
        ("𝒱", "free_energy"),
        ("‖F‖", "grad_norm"),
        ("‖u‖", "control_norm"),
    ] {
        let s = series.iter().find(|s| s["name"] == name).expect(name);
        let expected: Vec<f64> = steps.iter().map(|r| r[key].as_f64().unwrap()).collect();
        let times: Vec<f64> = steps.iter().map(|r| r["t"].as_f64().unwrap()).collect();
        assert_eq!(f64s(&s["y"]), expected, "{name}");
        assert_eq!(f64s(&s["x"]), times, "{name}");
    }
    let saturated = steps.iter().filter(|r| r["saturated"] == true).count();
    let marks = data["marks"].as_array().unwrap();
    match marks.iter().find(|m| m["name"] == "saturated") {
        Some(m) => {
            assert_eq!(f64s(&m["x"]).len(), saturated);
            assert_eq!(m["of"], steps.len());
        }
        None => assert_eq!(saturated, 0),
    }
    let stopped = report["stop"]["kind"] != "horizon";
    assert_eq!(
        data["events"].as_array().unwrap().len(),
        usize::from(stopped)
    );
}

#[test]
fn every_bundled_dynamic_model_makes_a_page_of_its_frames() {
    let dir = scratch("dynamic");
    let models = dynamic_models();
    let names: Vec<String> = models
        .iter()
        .map(|p| p.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    for expected in [
        "uav-network",
        "uav-capacity",
        "coverage-moving",
        "uav-fly-away",
        "uav-rain",
    ] {
        assert!(
            names.iter().any(|n| n == expected),
            "{expected} is bundled: {names:?}"
        );
    }
    for file in &models {
        let (report, page) = run("simulate", file, &dir, &[]);
        let text = std::fs::read_to_string(&page).unwrap();
        assert!(text.starts_with("<!DOCTYPE html>"));
        for remote in ["http://", "https://", "//cdn", "src=\""] {
            assert!(
                !text.contains(remote),
                "{}: the page loads nothing ({remote})",
                file.display()
            );
        }
        let data = embedded(&text);
        assert_eq!(data["format"], html::PAGE_FORMAT);
        assert_eq!(data["title"], report["model"]);
        check_simulation(file, &report, &data);
    }
}

#[test]
fn annealing_pages_show_the_path_over_beta() {
    let dir = scratch("anneal");
    let models = annealed_models();
    assert!(models.len() >= 3, "{models:?}");
    for file in &models {
        let (report, page) = run("solve", file, &dir, &[]);
        let data = embedded(&std::fs::read_to_string(&page).unwrap());
        assert_eq!(data["axis"], "log_beta");
        let log = report["anneal_log"].as_array().unwrap();
        let f = log.len();
        assert_eq!(data["frames"]["count"], f, "{}", file.display());
        let at = f64s(&data["frames"]["at"]);
        let positions = f64s(&data["frames"]["positions"]);
        let next = i32s(&data["frames"]["next"]);
        let nodes = data["nodes"].as_array().unwrap();
        let n = nodes.len();
        // the manipulable blocks in layout order, as the report lists them
        let relays: Vec<&str> = report["gradient"]
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        for (k, step) in log.iter().enumerate() {
            assert_eq!(at[k], step["beta"].as_f64().unwrap().log10());
            // every frame but the last: the β step's manipulable positions; the last: the
            // final parameters
            for (name, _) in report["gradient"].as_object().unwrap() {
                let i = index_of(&data, name) as usize;
                assert_eq!(nodes[i]["kind"], "relay");
                let o = 2 * (k * n + i);
                let shown = [positions[o], positions[o + 1]];
                let expected = if k + 1 == f {
                    xy(&report["parameters"][name])
                } else {
                    let flat = step["manipulable"].as_array().unwrap();
                    let j = relays.iter().position(|r| r == name).unwrap();
                    [
                        flat[2 * j].as_f64().unwrap(),
                        flat[2 * j + 1].as_f64().unwrap(),
                    ]
                };
                assert_eq!(shown, expected, "{}: step {k}, {name}", file.display());
            }
            let routed = next[k * n..(k + 1) * n].iter().any(|&t| t != -2);
            assert_eq!(routed, k + 1 == f, "routes are known at the final β only");
        }
        // every source's first hop on the last frame is a relay or the sink it routes to
        for (i, node) in nodes.iter().enumerate() {
            if node["kind"] == "source" {
                let t = next[(f - 1) * n + i];
                assert!(
                    t >= 0,
                    "{}: {} has a first hop",
                    file.display(),
                    node["name"]
                );
            }
        }
        let events = data["events"].as_array().unwrap();
        let transitions = report["phase_transitions"].as_array().unwrap();
        assert_eq!(events.len(), transitions.len());
        for (e, p) in events.iter().zip(transitions) {
            assert_eq!(
                e["at"].as_f64().unwrap(),
                p["beta"].as_f64().unwrap().log10()
            );
        }
    }
}

#[test]
fn a_solve_at_one_beta_is_one_frame_of_its_parameters() {
    let dir = scratch("one-beta");
    let (report, page) = run(
        "solve",
        &viewer_page::model("relay-chain.json"),
        &dir,
        &["--beta", "1"],
    );
    assert!(report.get("anneal_log").is_none());
    let data = embedded(&std::fs::read_to_string(&page).unwrap());
    assert_eq!(data["frames"]["count"], 1);
    assert!(data["series"].as_array().unwrap().is_empty());
    // no routes in such a report: positions only, at the given parameters
    assert!(report.get("routes").is_none());
    assert!(i32s(&data["frames"]["next"]).iter().all(|&t| t == -2));
    let positions = f64s(&data["frames"]["positions"]);
    for (name, p) in report["parameters"].as_object().unwrap() {
        let i = index_of(&data, name);
        if i >= 0 {
            let i = i as usize;
            assert_eq!([positions[2 * i], positions[2 * i + 1]], xy(p), "{name}");
        }
    }
    let values = f64s(&data["frames"]["node_values"]);
    assert_eq!(
        values[index_of(&data, "user") as usize],
        report["value"]["user"].as_f64().unwrap()
    );
}

#[test]
fn optional_layers_are_read_and_embedded() {
    let animation = Animation::from_report_json(&report_with_layers().to_string()).unwrap();
    assert_eq!(
        animation.zones[0],
        Zone::Disc {
            name: "no-fly".into(),
            centre: [2.0, 1.0],
            radius: 0.3
        }
    );
    assert!(matches!(&animation.zones[1], Zone::Polygon { vertices, .. } if vertices.len() == 3));
    assert_eq!(
        animation.frames[1].environment,
        vec![Zone::Disc {
            name: "rain".into(),
            centre: [1.5, 2.0],
            radius: 0.8
        }]
    );
    let names: Vec<&str> = animation.series.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "𝒱",
            "‖F‖",
            "‖u‖",
            "tracking error: grad_norm",
            "tracking error: to_optimum"
        ]
    );
    assert_eq!(animation.marks.len(), 1);
    assert_eq!(
        (
            animation.marks[0].name.as_str(),
            animation.marks[0].x.as_slice()
        ),
        ("hessian_regularised", &[0.5][..])
    );
    let kinds: Vec<NodeKind> = animation.nodes.iter().map(|n| n.kind).collect();
    assert_eq!(kinds.iter().filter(|k| **k == NodeKind::Relay).count(), 2);
    let data = embedded(&html::page(&animation));
    assert_eq!(data["zones"][0]["shape"], "disc");
    assert_eq!(
        data["frames"]["environment"][1][0]["centre"],
        json!([1.5, 2.0])
    );
    let uav2 = index_of(&data, "uav-2") as usize;
    assert_eq!(
        i32s(&data["frames"]["next"])[uav2],
        index_of(&data, "uav-1")
    );
}

#[test]
fn bad_reports_name_the_json_path() {
    let mut r = report_with_layers();
    r["frames"][1]["uavs"] = json!([[1.0, 1.0]]);
    let e = Animation::from_report_json(&r.to_string()).unwrap_err();
    assert_eq!(e.path, "frames[1].uavs");
    let mut r = report_with_layers();
    r["frames"][0]["routes"]["user-1"] = json!("uav-9");
    let e = Animation::from_report_json(&r.to_string()).unwrap_err();
    assert_eq!(e.path, "frames[0].routes.user-1");
    assert!(e.message.contains("uav-9"), "{e}");
    let mut r = report_with_layers();
    r["zones"][1] = json!({"square": 1});
    assert_eq!(
        Animation::from_report_json(&r.to_string())
            .unwrap_err()
            .path,
        "zones[1]"
    );
    let mut r = report_with_layers();
    r["frames"][1]["t"] = json!(-1.0);
    assert_eq!(
        Animation::from_report_json(&r.to_string())
            .unwrap_err()
            .path,
        "frames[1].t"
    );
    let mut r = report_with_layers();
    r["steps"][0]["grad_norm"] = json!("big");
    assert_eq!(
        Animation::from_report_json(&r.to_string())
            .unwrap_err()
            .path,
        "steps[0].grad_norm"
    );
    let solve = r#"{"beta": 0, "free_energy": 1, "value": {}, "gradient": {}, "parameters": {"a": [0, 0]}}"#;
    assert_eq!(Animation::from_report_json(solve).unwrap_err().path, "beta");
    let e = Animation::from_report_json("{\"frames\": []}").unwrap_err();
    assert_eq!(e.path, "frames");
    assert!(Animation::from_report_json("not json").is_err());
}

#[test]
fn names_in_a_report_cannot_close_the_script() {
    let mut r = report_with_layers();
    r["model"] = json!("</script><script>alert(1)</script>");
    let page = html::report_page(&r.to_string()).unwrap();
    assert_eq!(
        page.matches("</script>").count(),
        2,
        "only the page's own two scripts close"
    );
    assert_eq!(
        embedded(&page)["title"],
        "</script><script>alert(1)</script>"
    );
}

proptest! {
    /// Any finite positions, including extreme magnitudes and signed zeros, come back bit for
    /// bit.
    #[test]
    fn packed_positions_decode_exactly(
        frames in proptest::collection::vec(
            proptest::collection::vec((prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO,
                                       prop::num::f64::NORMAL | prop::num::f64::ZERO), 3),
            1..6)
    ) {
        let rows: Vec<Value> = frames.iter().enumerate().map(|(k, p)| json!({
            "t": k as f64, "lyapunov": 1.0, "facilities": [[p[0].0, p[0].1]],
            "points": [[p[1].0, p[1].1], [p[2].0, p[2].1]],
            "assignment": {"point-1": "facility-1", "point-2": "facility-1"}})).collect();
        let report = json!({"stop": {"kind": "horizon"}, "steps": [], "frames": rows});
        let data = embedded(&html::report_page(&report.to_string()).unwrap());
        let positions = f64s(&data["frames"]["positions"]);
        for (k, p) in frames.iter().enumerate() {
            // node order: points, then facilities
            let expected = [p[1].0, p[1].1, p[2].0, p[2].1, p[0].0, p[0].1];
            for (i, e) in expected.iter().enumerate() {
                prop_assert_eq!(positions[6 * k + i].to_bits(), e.to_bits());
            }
        }
    }
}
