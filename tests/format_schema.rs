//! The JSON Schema: a committed snapshot (so a format change is a visible diff) and checks
//! with the independent `jsonschema` validator that it accepts and rejects what it should.
//!
//! After a deliberate change to the format, regenerate the snapshot with
//! `UPDATE_SNAPSHOTS=1 cargo test --test format_schema` (or
//! `cargo run -- schema > tests/snapshots/schema.json`) and commit the diff.

use std::path::PathBuf;

use parasdm::format;
use serde_json::{json, Value};

fn snapshot_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/snapshots/schema.json")
}

#[test]
fn schema_matches_the_snapshot() {
    let current = format::schema_json();
    let path = snapshot_path();
    if std::env::var_os("UPDATE_SNAPSHOTS").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, &current).unwrap();
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    if committed != current {
        let first = committed
            .lines()
            .zip(current.lines())
            .position(|(a, b)| a != b)
            .unwrap_or(committed.lines().count().min(current.lines().count()));
        panic!(
            "the generated JSON Schema differs from {} (first difference at line {}).\n\
             If the format change is deliberate, regenerate it with\n    \
             UPDATE_SNAPSHOTS=1 cargo test --test format_schema\n\
             and commit the diff.",
            path.display(),
            first + 1
        );
    }
}

#[test]
fn schema_is_draft_2020_12() {
    let schema = format::schema();
    assert_eq!(
        schema["$schema"],
        "https://json-schema.org/draft/2020-12/schema"
    );
    assert!(jsonschema::draft202012::meta::is_valid(&schema));
}

fn valid_doc() -> Value {
    json!({
        "format": "parasdm/1", "kind": "tabular", "discount": 0.9,
        "states": [{"name": "a", "parameters": [0.0]}, {"name": "b", "terminal": true, "parameters": [1.0]}],
        "actions": [{"name": "go"}],
        "transitions": [{"from": "a", "action": "go", "to": [{"state": "b", "prob": 1.0}],
                         "cost": [{"constant": 1.0}, {"distance": {"between": ["from", "to"], "epsilon": 0.01}}]}],
        "solver": {"beta": 2.0, "method": "value_iteration",
                   "annealing": {"beta_start": 0.1, "beta_end": 100.0, "factor": 2.0}}
    })
}

#[test]
fn the_validator_accepts_valid_files_and_rejects_malformed_ones() {
    let validator = jsonschema::validator_for(&format::schema()).unwrap();
    assert!(validator.is_valid(&valid_doc()));
    // each edit breaks the shape; the schema and the parser must both reject it
    type Edit = fn(&mut Value);
    let edits: [(&str, Edit); 9] = [
        ("unknown top-level field", |d| d["colour"] = json!("red")),
        ("unknown state field", |d| {
            d["states"][0]["colour"] = json!(1)
        }),
        ("missing discount", |d| {
            d.as_object_mut().unwrap().remove("discount");
        }),
        ("wrong format", |d| d["format"] = json!("parasdm/2")),
        ("wrong kind", |d| d["kind"] = json!("uav")),
        ("unknown role", |d| {
            d["states"][0]["role"] = json!("movable")
        }),
        ("probability as text", |d| {
            d["transitions"][0]["to"][0]["prob"] = json!("1")
        }),
        ("unknown cost term", |d| {
            d["transitions"][0]["cost"][0] = json!({"linear": 1.0})
        }),
        ("three endpoints", |d| {
            d["transitions"][0]["cost"][1]["distance"]["between"] = json!(["from", "to", "to"])
        }),
    ];
    for (what, edit) in edits {
        let mut doc = valid_doc();
        edit(&mut doc);
        assert!(!validator.is_valid(&doc), "schema accepted: {what}");
        assert!(
            format::parse(&doc.to_string()).is_err(),
            "parser accepted: {what}"
        );
    }
    // out-of-range probabilities are caught by both too (the parser in validation)
    let mut doc = valid_doc();
    doc["transitions"][0]["to"][0]["prob"] = json!(1.5);
    assert!(!validator.is_valid(&doc));
    assert!(format::parse(&doc.to_string()).unwrap().build().is_err());
}
