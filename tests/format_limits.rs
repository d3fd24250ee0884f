//! Sizes a model file may ask for, checked before anything is allocated: counts that make no
//! sense, transition estimates beyond the cap (which an environment variable moves),
//! coordinates whose squared distances would overflow. Each is a problem with its JSON path,
//! answered at once (a model this large would otherwise abort on a failed allocation).

mod common;

use common::cli::{parasdm_with_env, scratch, stderr};
use parasdm::format::{self, FormatError, Problem};
use serde_json::{json, Value};

/// The problems of a file, or none if it compiles.
fn problems_of(doc: &Value) -> Vec<Problem> {
    match format::parse(&doc.to_string()).and_then(|m| m.build().map(|_| ())) {
        Ok(()) => Vec::new(),
        Err(e @ FormatError::Io { .. }) => panic!("unexpected {e}"),
        Err(e) => e.problems().to_vec(),
    }
}

/// Asserts exactly one problem, at `path`, whose message has every one of `words`.
fn assert_problem(doc: &Value, path: &str, words: &[&str]) {
    let problems = problems_of(doc);
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert_eq!(problems[0].path, path, "{problems:?}");
    for w in words {
        assert!(
            problems[0].message.contains(w),
            "`{w}` not in {:?}",
            problems[0]
        );
    }
}

fn generated(users: u64, uavs: u64) -> Value {
    json!({
        "format": "parasdm/1", "kind": "uav_network",
        "generate": {"users": users, "uavs": uavs, "seed": 1, "side": 10.0, "motion": {"random": {"speed": 0.5}}},
        "placement": "spread"
    })
}

#[test]
fn a_billion_users_is_refused_by_its_transition_estimate() {
    assert_problem(
        &generated(1_000_000_000, 4),
        "generate.users",
        &[
            "5000000020 transitions",
            "limit of 50000000",
            "PARASDM_MAX_TRANSITIONS",
        ],
    );
    // the same shape within the cap compiles
    assert!(problems_of(&generated(50, 4)).is_empty());
}

#[test]
fn more_uavs_cells_or_facilities_than_users_or_points_is_an_error() {
    // 2^32 UAVs (which would also have needed a 34 GB capacity table)
    assert_problem(
        &generated(40, 4_294_967_296),
        "generate.uavs",
        &["4294967296 UAVs for 40 users"],
    );
    let cells = json!({
        "format": "parasdm/1", "kind": "small_cells",
        "users": [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], "base": [5.0, 5.0], "cells": 1_000_000
    });
    assert_problem(&cells, "cells", &["1000000 cells for 3 users"]);
    let clustering = json!({
        "format": "parasdm/1", "kind": "clustering",
        "points": [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], "k": 100_000
    });
    assert_problem(&clustering, "k", &["100000 facilities for 3 points"]);
}

#[test]
fn coordinates_whose_squares_overflow_are_named() {
    let mut doc = generated(40, 4);
    doc["generate"]["side"] = json!(1e300);
    assert_problem(&doc, "generate.side", &["1e300", "overflow"]);
    let explicit = json!({
        "format": "parasdm/1", "kind": "uav_network",
        "users": [{"position": [0.0, 0.0]}, {"position": [4.0, 0.0]}],
        "base": {"position": [2.0, -3.0]},
        "uav_positions": [[1e200, 1.0]]
    });
    assert_problem(&explicit, "uav_positions[0][0]", &["1e200", "rescale"]);
}

#[test]
fn the_transition_cap_moves_with_its_environment_variable() {
    let dir = scratch("limits");
    let file = dir.join("net.json");
    std::fs::write(&file, generated(200, 4).to_string()).unwrap();
    let path = file.to_str().unwrap();
    // 204 states × 5 successors = 1020 transitions
    let o = parasdm_with_env(&["validate", path], &[("PARASDM_MAX_TRANSITIONS", "1019")]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("more than the limit of 1019"),
        "{}",
        stderr(&o)
    );
    let o = parasdm_with_env(&["validate", path], &[("PARASDM_MAX_TRANSITIONS", "1020")]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let o = parasdm_with_env(&["validate", path], &[("PARASDM_MAX_TRANSITIONS", "many")]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("not a count"), "{}", stderr(&o));
}
