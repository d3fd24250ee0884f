//! `parasdm solve` and `parasdm simulate` on files with constraints, run as a built binary:
//! the bundled capacity-limited UAV network keeps every capacity at every step, reports
//! prices and loads, and re-assigns users compared with the same network without capacities.

mod common;

use common::cli::{bundled_json, json_of, parasdm, scratch};
use serde_json::{json, Value};

/// First-hop UAV (`uav-j`) of every user in a frame, `None` for direct-to-base.
fn first_hops(frame: &Value) -> Vec<Option<String>> {
    let routes = frame["routes"].as_object().unwrap();
    (1..)
        .map(|i| format!("user-{i}"))
        .take_while(|u| routes.contains_key(u))
        .map(|u| {
            let next = routes[&u].as_str().unwrap();
            next.starts_with("uav-").then(|| next.to_string())
        })
        .collect()
}

#[test]
fn the_bundled_capacity_model_keeps_every_capacity_at_every_step() {
    let out = parasdm(&["simulate", "models/uav-capacity.json", "--quiet"]);
    let report = json_of(&out);
    assert_eq!(report["stop"]["kind"], "horizon");
    let steps = report["steps"].as_array().unwrap();
    assert!(steps.len() >= 100);
    for s in steps {
        let excess = s["constraint_excess"].as_f64().unwrap();
        assert!(excess <= 1e-6, "t = {}: excess {excess}", s["t"]);
    }
    assert!(report["max_constraint_excess"].as_f64().unwrap() <= 1e-6);
    let frames = report["frames"].as_array().unwrap();
    let mut priced = 0;
    for f in frames {
        let caps = f["constraints"].as_array().unwrap();
        assert_eq!(caps.len(), 4);
        for (j, c) in caps.iter().enumerate() {
            assert_eq!(c["name"], format!("uav-{}", j + 1));
            assert_eq!(c["state"], format!("uav-{}", j + 1));
            let (load, bound, price) = (
                c["load"].as_f64().unwrap(),
                c["bound"].as_f64().unwrap(),
                c["price"].as_f64().unwrap(),
            );
            assert_eq!(bound, 12.0);
            assert!(load <= bound + 1e-6, "t = {}: {c}", f["t"]);
            assert!(price >= 0.0);
            // complementary slackness: a price only on a full UAV
            if price > 1e-8 {
                assert!((load - bound).abs() <= 1e-6, "t = {}: {c}", f["t"]);
                priced += 1;
            }
        }
        // the load of a UAV counts every state whose next hop enters it (routes are the
        // constrained policy's most probable actions, so they can only approximate the
        // expected load: each full UAV is within one state of its capacity)
        let routes = f["routes"].as_object().unwrap();
        for (j, c) in caps.iter().enumerate() {
            let name = format!("uav-{}", j + 1);
            let count = routes
                .values()
                .filter(|v| v.as_str() == Some(&name))
                .count() as f64;
            let load = c["load"].as_f64().unwrap();
            assert!(
                (count - load).abs() <= 1.0 + 1e-6,
                "{name}: {count} routes, load {load}"
            );
        }
    }
    assert!(priced > 0, "no capacity binds: the model shows nothing");
}

#[test]
fn capacities_re_assign_users_compared_with_the_free_network() {
    let dir = scratch("free");
    let mut free = bundled_json("uav-capacity.json");
    free.as_object_mut().unwrap().remove("capacity");
    let path = dir.join("free.json");
    std::fs::write(&path, free.to_string()).unwrap();
    let free = json_of(&parasdm(&[
        "simulate",
        path.to_str().unwrap(),
        "--quiet",
        "--horizon",
        "0.1",
    ]));
    let capped = json_of(&parasdm(&[
        "simulate",
        "models/uav-capacity.json",
        "--quiet",
        "--horizon",
        "0.1",
    ]));
    assert!(free["frames"][0].get("constraints").is_none());
    // without capacities some UAV takes more than 12 next hops at t = 0
    let routes = free["frames"][0]["routes"].as_object().unwrap();
    let busiest = (1..=4)
        .map(|j| {
            let name = format!("uav-{j}");
            routes
                .values()
                .filter(|v| v.as_str() == Some(&name))
                .count()
        })
        .max()
        .unwrap();
    assert!(
        busiest > 12,
        "the free network's busiest UAV takes {busiest}"
    );
    let moved = first_hops(&free["frames"][0])
        .iter()
        .zip(first_hops(&capped["frames"][0]))
        .filter(|(a, b)| **a != *b)
        .count();
    assert!(moved > 0);
}

#[test]
fn both_routes_agree_on_the_bundled_model() {
    let run = |route: &str| {
        json_of(&parasdm(&[
            "simulate",
            "models/uav-capacity.json",
            "--quiet",
            "--horizon",
            "0.05",
            "--route",
            route,
        ]))
    };
    let (fast, clarabel) = (run("fast"), run("clarabel"));
    for (a, b) in fast["frames"]
        .as_array()
        .unwrap()
        .iter()
        .zip(clarabel["frames"].as_array().unwrap())
    {
        let (va, vb) = (
            a["free_energy"].as_f64().unwrap(),
            b["free_energy"].as_f64().unwrap(),
        );
        assert!((va - vb).abs() <= 1e-7 * va.abs(), "𝒱 {va} vs {vb}");
        for (ca, cb) in a["constraints"]
            .as_array()
            .unwrap()
            .iter()
            .zip(b["constraints"].as_array().unwrap())
        {
            let (la, lb) = (ca["load"].as_f64().unwrap(), cb["load"].as_f64().unwrap());
            assert!((la - lb).abs() <= 1e-6, "{ca} vs {cb}");
        }
    }
}

/// Two users share a relay of capacity `capacity` or go directly to the base (cost 3
/// against 1 + 0.5); the base takes at most 3.
fn two_users(capacity: f64) -> Value {
    let mut doc = common::two_users_json();
    doc["constraints"] = json!({"capacities": [
        {"state": "relay", "capacity": capacity}, {"state": "base", "capacity": 3.0}]});
    doc
}

#[test]
fn solve_reports_loads_and_prices_and_names_infeasible_capacities() {
    let dir = scratch("solve");
    let path = dir.join("two.json");
    std::fs::write(&path, two_users(1.0).to_string()).unwrap();
    for route in ["fast", "clarabel"] {
        let report = json_of(&parasdm(&[
            "solve",
            path.to_str().unwrap(),
            "--route",
            route,
        ]));
        let caps = report["constraints"].as_array().unwrap();
        assert_eq!(caps[0]["name"], "constraints.capacities[0]");
        assert!((caps[0]["load"].as_f64().unwrap() - 1.0).abs() < 1e-9);
        assert!((caps[0]["price"].as_f64().unwrap() - 1.5).abs() < 1e-9);
        // the base takes the relay's unit and one user's: 2 ≤ 3, no price
        assert!((caps[1]["load"].as_f64().unwrap() - 2.0).abs() < 1e-9);
        assert_eq!(caps[1]["price"].as_f64().unwrap(), 0.0);
    }
    // the relay must pass its own unit to the base: base capacity 3 with a relay of capacity
    // 2.5 is fine, but a base capacity below 1 + (2 - relay) is not
    let mut bad = two_users(0.5);
    bad["constraints"]["capacities"][1]["capacity"] = json!(2.2);
    let path = dir.join("bad.json");
    std::fs::write(&path, bad.to_string()).unwrap();
    let out = parasdm(&["solve", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("infeasible")
            && err.contains("constraints.capacities[0]")
            && err.contains("constraints.capacities[1]"),
        "{err}"
    );
}
