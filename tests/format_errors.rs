//! A table of malformed model files, one defect each, and the problem (JSON path and reason)
//! each must produce; plus a file with many defects at once, all of which must be reported.

use parasdm::format::{self, FormatError, Problem};
use serde_json::{json, Value};

/// A small valid tabular model (independent of the files in `models/`).
///
/// states: 0 user, 1 relay (manipulable), 2 relay2, 3 base (terminal);
/// transitions: 0 user-hop→relay, 1 user-direct→base, 2 relay-hop→{relay2, base},
/// 3 relay-direct→base, 4 relay2-direct→base.
fn base() -> Value {
    json!({
        "format": "parasdm/1",
        "kind": "tabular",
        "name": "base",
        "discount": 1.0,
        "states": [
            {"name": "user", "parameters": [0.0, 0.0]},
            {"name": "relay", "parameters": [3.0, 1.0], "role": "manipulable"},
            {"name": "relay2", "parameters": [6.0, 0.0]},
            {"name": "base", "parameters": [10.0, 0.0], "terminal": true}
        ],
        "actions": [{"name": "hop"}, {"name": "direct"}],
        "transitions": [
            {"from": "user", "action": "hop", "to": [{"state": "relay", "prob": 1.0}],
             "cost": [{"squared_distance": {"between": ["from", "to"]}}]},
            {"from": "user", "action": "direct", "to": [{"state": "base", "prob": 1.0}],
             "cost": [{"squared_distance": {"between": ["from", "to"]}}]},
            {"from": "relay", "action": "hop",
             "to": [{"state": "relay2", "prob": 0.5}, {"state": "base", "prob": 0.5}],
             "cost": [{"distance": {"between": ["from", "to"]}}]},
            {"from": "relay", "action": "direct", "to": [{"state": "base", "prob": 1.0}],
             "cost": [{"constant": 1.0}, {"squared_distance": {"between": ["from", "to"], "weight": 2.0}}]},
            {"from": "relay2", "action": "direct", "to": [{"state": "base", "prob": 1.0}]}
        ],
        "solver": {"beta": 1.0}
    })
}

/// Sets the value at a JSON pointer (creating object keys; `-` appends to an array).
fn set(doc: &mut Value, pointer: &str, value: Value) {
    let (parent, key) = pointer.rsplit_once('/').unwrap();
    let target = doc
        .pointer_mut(parent)
        .unwrap_or_else(|| panic!("no {parent}"));
    match target {
        Value::Object(map) => {
            map.insert(key.to_string(), value);
        }
        Value::Array(items) if key == "-" => items.push(value),
        Value::Array(items) => items[key.parse::<usize>().unwrap()] = value,
        _ => panic!("cannot set {pointer}"),
    }
}

fn remove(doc: &mut Value, pointer: &str) {
    let (parent, key) = pointer.rsplit_once('/').unwrap();
    doc.pointer_mut(parent)
        .and_then(Value::as_object_mut)
        .unwrap()
        .remove(key);
}

fn problems_of(text: &str) -> Vec<Problem> {
    match format::parse(text).and_then(|m| m.build().map(|_| ())) {
        Ok(()) => Vec::new(),
        Err(e @ FormatError::Io { .. }) => panic!("unexpected {e}"),
        Err(e) => e.problems().to_vec(),
    }
}

#[test]
fn the_base_model_is_valid() {
    let text = serde_json::to_string_pretty(&base()).unwrap();
    assert_eq!(problems_of(&text), Vec::new());
}

type Defect = fn(&mut Value);

/// (what, defect, expected path, expected words in the message)
const SEMANTIC: &[(&str, Defect, &str, &str)] = &[
    (
        "probabilities sum to 0.97",
        |d| set(d, "/transitions/1/to/0/prob", json!(0.97)),
        "transitions[1].to",
        "sum to 0.97, not 1",
    ),
    (
        "probabilities sum above 1",
        |d| set(d, "/transitions/2/to/1/prob", json!(0.6)),
        "transitions[2].to",
        "sum to 1.1",
    ),
    (
        "negative probability",
        |d| set(d, "/transitions/2/to/1/prob", json!(-0.5)),
        "transitions[2].to[1].prob",
        "-0.5 is negative",
    ),
    (
        "probability above 1",
        |d| set(d, "/transitions/0/to/0/prob", json!(1.5)),
        "transitions[0].to[0].prob",
        "exceeds 1",
    ),
    (
        "unknown source state",
        |d| set(d, "/transitions/0/from", json!("usr")),
        "transitions[0].from",
        "unknown state `usr` (did you mean `user`?)",
    ),
    (
        "unknown successor",
        |d| set(d, "/transitions/3/to/0/state", json!("moon")),
        "transitions[3].to[0].state",
        "unknown state `moon`",
    ),
    (
        "unknown action",
        |d| set(d, "/transitions/4/action", json!("teleport")),
        "transitions[4].action",
        "unknown action `teleport`",
    ),
    (
        "duplicate state name",
        |d| {
            set(
                d,
                "/states/-",
                json!({"name": "relay2", "terminal": true, "parameters": [1.0, 1.0]}),
            )
        },
        "states[4].name",
        "duplicate state name `relay2` (already used by states[2])",
    ),
    (
        "duplicate action name",
        |d| set(d, "/actions/-", json!({"name": "hop"})),
        "actions[2].name",
        "duplicate action name `hop`",
    ),
    (
        "empty state name",
        |d| {
            set(
                d,
                "/states/-",
                json!({"name": " ", "terminal": true, "parameters": [1.0, 1.0]}),
            )
        },
        "states[4].name",
        "must not be empty",
    ),
    (
        "parameter dimension mismatch",
        |d| set(d, "/states/2/parameters", json!([6.0, 0.0, 1.0])),
        "states[2].parameters",
        "has 3 parameters but the first state has 2",
    ),
    (
        "action parameter dimension mismatch",
        |d| {
            set(d, "/actions/0/parameters", json!([1.0]));
            set(d, "/actions/1/parameters", json!([1.0, 2.0]));
        },
        "actions[1].parameters",
        "has 2 parameters but the first action has 1",
    ),
    (
        "negative discount",
        |d| set(d, "/discount", json!(-0.5)),
        "discount",
        "(0, 1]",
    ),
    (
        "discount above 1",
        |d| set(d, "/discount", json!(1.5)),
        "discount",
        "γ = 1.5",
    ),
    (
        "zero discount",
        |d| set(d, "/discount", json!(0.0)),
        "discount",
        "(0, 1]",
    ),
    (
        "non-terminal state without transitions",
        |d| {
            set(
                d,
                "/states/-",
                json!({"name": "orphan", "parameters": [1.0, 1.0]}),
            )
        },
        "states[4]",
        "state `orphan` is not terminal but has no transitions",
    ),
    (
        "transition out of a terminal state",
        |d| {
            set(
                d,
                "/transitions/-",
                json!({"from": "base", "action": "hop", "to": [{"state": "user", "prob": 1.0}]}),
            )
        },
        "transitions[5].from",
        "state `base` is terminal",
    ),
    (
        "two rows for one pair",
        |d| {
            set(
                d,
                "/transitions/-",
                json!({"from": "user", "action": "hop", "to": [{"state": "base", "prob": 1.0}]}),
            )
        },
        "transitions[5]",
        "already has a row at transitions[0]",
    ),
    (
        "successor listed twice",
        |d| set(d, "/transitions/2/to/0/state", json!("base")),
        "transitions[2].to[1].state",
        "listed twice",
    ),
    (
        "empty successor list",
        |d| set(d, "/transitions/4/to", json!([])),
        "transitions[4].to",
        "at least one successor",
    ),
    (
        "distance of an endpoint to itself",
        |d| {
            set(
                d,
                "/transitions/0/cost/0/squared_distance/between",
                json!(["to", "to"]),
            )
        },
        "transitions[0].cost[0].squared_distance.between",
        "both ends are `to`",
    ),
    (
        "distance to an action without parameters",
        |d| {
            set(
                d,
                "/transitions/2/cost/0/distance/between",
                json!(["from", "action"]),
            )
        },
        "transitions[2].cost[0].distance.between",
        "dimension mismatch: `from` has 2 parameters and `action` has 0",
    ),
    (
        "zero smoothing length",
        |d| set(d, "/transitions/2/cost/0/distance/epsilon", json!(0.0)),
        "transitions[2].cost[0].distance.epsilon",
        "ε = 0 must be positive",
    ),
    (
        "prescribed block without dynamics",
        |d| set(d, "/states/0/role", json!("prescribed")),
        "states[0].dynamics",
        "prescribed but has no `dynamics`",
    ),
    (
        "dynamics on a manipulable block",
        |d| {
            set(
                d,
                "/states/1/dynamics",
                json!({"constant_velocity": {"velocity": [1.0, 0.0]}}),
            )
        },
        "states[1].dynamics",
        "only prescribed blocks have dynamics",
    ),
    (
        "velocity of the wrong length",
        |d| {
            set(d, "/states/0/role", json!("prescribed"));
            set(
                d,
                "/states/0/dynamics",
                json!({"constant_velocity": {"velocity": [1.0]}}),
            );
        },
        "states[0].dynamics.constant_velocity.velocity",
        "has 1 entries but the block has 2 components",
    ),
    (
        "matrix of the wrong shape",
        |d| {
            set(d, "/states/0/role", json!("prescribed"));
            set(
                d,
                "/states/0/dynamics",
                json!({"linear": {"a": [[0.0, 1.0], [1.0]]}}),
            );
        },
        "states[0].dynamics.linear.a[1]",
        "has 1 entries",
    ),
    (
        "waypoint times going back",
        |d| {
            set(d, "/states/0/role", json!("prescribed"));
            set(
                d,
                "/states/0/dynamics",
                json!({"waypoints": {"points": [
            {"t": 0.0, "position": [0.0, 0.0]}, {"t": 2.0, "position": [1.0, 0.0]}, {"t": 1.0, "position": [2.0, 0.0]}]}}),
            );
        },
        "states[0].dynamics.waypoints.points[2].t",
        "increase strictly: 1 follows 2",
    ),
    (
        "a single waypoint",
        |d| {
            set(d, "/states/0/role", json!("prescribed"));
            set(
                d,
                "/states/0/dynamics",
                json!({"waypoints": {"points": [{"t": 0.0, "position": [0.0, 0.0]}]}}),
            );
        },
        "states[0].dynamics.waypoints.points",
        "at least 2 waypoints",
    ),
    (
        "manipulable action without parameters",
        |d| set(d, "/actions/0/role", json!("manipulable")),
        "actions[0].role",
        "a manipulable block needs parameters, but action `hop` has none",
    ),
    (
        "negative weight",
        |d| set(d, "/states/0/weight", json!(-1.0)),
        "states[0].weight",
        "ρ = -1 must be finite and non-negative",
    ),
    (
        "zero β in the solver section",
        |d| set(d, "/solver/beta", json!(0.0)),
        "solver.beta",
        "β must be a positive finite number",
    ),
    (
        "zero iteration cap",
        |d| set(d, "/solver/max_iterations", json!(0)),
        "solver.max_iterations",
        "at least 1",
    ),
    (
        "annealing factor below 1",
        |d| {
            set(
                d,
                "/solver/annealing",
                json!({"beta_start": 0.1, "beta_end": 10.0, "factor": 0.5}),
            )
        },
        "solver.annealing.factor",
        "τ must be finite and > 1",
    ),
    (
        "no path to a terminal state (γ = 1)",
        |d| {
            set(
                d,
                "/states/-",
                json!({"name": "trap", "parameters": [0.0, 0.0]}),
            );
            set(
                d,
                "/transitions/-",
                json!({"from": "trap", "action": "hop", "to": [{"state": "trap", "prob": 1.0}], "cost": [{"constant": 1.0}]}),
            );
        },
        "states[4]",
        "no policy reaches a terminal state from state `trap`",
    ),
    (
        "no actions",
        |d| set(d, "/actions", json!([])),
        "actions",
        "at least one action",
    ),
];

#[test]
fn each_semantic_defect_is_reported_with_its_path() {
    let mut failures = Vec::new();
    for (what, defect, path, words) in SEMANTIC {
        let mut doc = base();
        defect(&mut doc);
        let text = serde_json::to_string_pretty(&doc).unwrap();
        let problems = problems_of(&text);
        let hit = problems
            .iter()
            .any(|p| p.path == *path && p.message.contains(words));
        if !hit {
            failures.push(format!(
                "{what}: expected `{path}: …{words}…`, got {problems:#?}"
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Where a one-defect file should produce exactly one problem, it does (no cascades).
#[test]
fn single_defects_do_not_cascade() {
    for (what, defect, _, _) in SEMANTIC {
        if *what == "no actions" {
            continue; // every row then names an unknown action, as it should
        }
        let mut doc = base();
        defect(&mut doc);
        let problems = problems_of(&serde_json::to_string_pretty(&doc).unwrap());
        assert_eq!(problems.len(), 1, "{what}: {problems:#?}");
    }
}

/// Line (1-based) of the first occurrence of `needle` in `text`.
fn line_of(text: &str, needle: &str) -> usize {
    let at = text
        .find(needle)
        .unwrap_or_else(|| panic!("`{needle}` not in the text"));
    text[..at].matches('\n').count() + 1
}

/// (what, text edit, expected path, words in the message, a snippet on the reported line)
type TextDefect = fn(String) -> String;
const PARSE: &[(&str, TextDefect, &str, &str, Option<&str>)] = &[
    (
        "unknown field",
        |t| {
            t.replacen(
                "\"name\": \"relay\",",
                "\"name\": \"relay\", \"colour\": \"red\",",
                1,
            )
        },
        "states[1].colour",
        "unknown field `colour`",
        Some("\"colour\""),
    ),
    (
        "wrong type",
        |t| t.replacen("\"prob\": 1.0", "\"prob\": \"half\"", 1),
        "transitions[0].to[0].prob",
        "invalid type: string \"half\", expected f64",
        Some("\"half\""),
    ),
    (
        "unknown cost term",
        |t| {
            t.replacen(
                "{\n          \"constant\": 1.0\n        }",
                "{\"linear\": 1.0}",
                1,
            )
        },
        "transitions[3].cost[0]",
        "unknown variant `linear`",
        Some("\"linear\""),
    ),
    (
        "unknown role",
        |t| t.replacen("\"manipulable\"", "\"movable\"", 1),
        "states[1].role",
        "unknown variant `movable`",
        Some("\"movable\""),
    ),
    (
        "unknown endpoint",
        |t| t.replacen("\"from\",\n", "\"source\",\n", 1),
        "transitions[0].cost[0].squared_distance.between[0]",
        "unknown variant `source`",
        Some("\"source\""),
    ),
    (
        "missing state name",
        |t| t.replacen("\"name\": \"relay2\",", "", 1),
        "states[2]",
        "missing field `name`",
        None,
    ),
    (
        "missing discount",
        |t| t.replacen("\"discount\": 1.0,", "", 1),
        "",
        "missing field `discount`",
        None,
    ),
    (
        "syntax error",
        |t| t.replacen("\"kind\": \"tabular\",", "\"kind\": \"tabular\",,", 1),
        "",
        "key must be a string",
        Some(",,"),
    ),
    (
        "truncated file",
        |t| t[..t.len() - 3].to_string(),
        "transitions",
        "EOF while parsing a list",
        None,
    ),
    (
        "wrong format version",
        |t| t.replacen("parasdm/1", "parasdm/2", 1),
        "format",
        "unsupported format \"parasdm/2\"",
        None,
    ),
    (
        "missing format",
        |t| t.replacen("\"format\": \"parasdm/1\",", "", 1),
        "format",
        "missing field `format`",
        None,
    ),
    (
        "unknown kind",
        |t| t.replacen("\"tabular\"", "\"zeppelin_fleet\"", 1),
        "kind",
        "unknown model kind \"zeppelin_fleet\"; known kinds: tabular",
        None,
    ),
    (
        "missing kind",
        |t| t.replacen("\"kind\": \"tabular\",", "", 1),
        "kind",
        "missing field `kind`",
        None,
    ),
    (
        "not an object",
        |_| "[1, 2]".to_string(),
        "",
        "a model file is a JSON object",
        None,
    ),
    (
        "number out of range",
        |t| t.replacen("\"discount\": 1.0", "\"discount\": 1e999", 1),
        "discount",
        "number out of range: the magnitude exceeds the largest double",
        Some("1e999"),
    ),
    (
        "NaN",
        |t| t.replacen("\"prob\": 1.0", "\"prob\": NaN", 1),
        "transitions[0].to[0].prob",
        "JSON has no NaN or infinity",
        Some("NaN"),
    ),
    (
        "negative infinity",
        |t| t.replacen("3.0,", "-Infinity,", 1),
        "states[1].parameters[0]",
        "JSON has no NaN or infinity",
        Some("-Infinity"),
    ),
    (
        "a large negative exponent overflows nothing",
        |t| t.replacen("\"beta\": 1.0", "\"beta\": -1e309", 1),
        "solver.beta",
        "number out of range",
        Some("-1e309"),
    ),
];

#[test]
fn each_parse_defect_is_reported_with_its_path_and_line() {
    let mut failures = Vec::new();
    for (what, edit, path, words, snippet) in PARSE {
        let original = serde_json::to_string_pretty(&base()).unwrap();
        let text = edit(original.clone());
        assert_ne!(text, original, "{what}: the edit did not apply");
        let err = match format::parse(&text) {
            Ok(_) => {
                failures.push(format!("{what}: parsed"));
                continue;
            }
            Err(e) => e,
        };
        let FormatError::Parse(p) = &err else {
            failures.push(format!("{what}: not a parse error: {err}"));
            continue;
        };
        if p.path != *path || !p.message.contains(words) {
            failures.push(format!("{what}: expected `{path}: …{words}…`, got {p:?}"));
        }
        if let Some(snippet) = snippet {
            let line = line_of(&text, snippet);
            if p.location.map(|(l, _)| l) != Some(line) {
                failures.push(format!(
                    "{what}: expected line {line}, got {:?}",
                    p.location
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn every_problem_of_a_file_is_reported() {
    let mut doc = base();
    set(&mut doc, "/discount", json!(-1.0));
    set(&mut doc, "/transitions/1/to/0/prob", json!(0.97));
    set(&mut doc, "/transitions/0/from", json!("nobody"));
    set(&mut doc, "/transitions/3/action", json!("fly"));
    set(&mut doc, "/states/2/parameters", json!([1.0]));
    set(&mut doc, "/actions/-", json!({"name": "direct"}));
    remove(&mut doc, "/solver");
    let problems = problems_of(&serde_json::to_string(&doc).unwrap());
    let paths: Vec<&str> = problems.iter().map(|p| p.path.as_str()).collect();
    for expected in [
        "discount",
        "transitions[1].to",
        "transitions[0].from",
        "transitions[3].action",
        "states[2].parameters",
        "actions[2].name",
    ] {
        assert!(
            paths.contains(&expected),
            "{expected} missing from {paths:?}"
        );
    }
    assert_eq!(problems.len(), 6, "{problems:#?}");
    // the error's Display lists them all, one per line
    let err = format::parse(&serde_json::to_string(&doc).unwrap())
        .unwrap()
        .build()
        .unwrap_err();
    let shown = err.to_string();
    assert!(shown.starts_with("6 problems found:"), "{shown}");
    assert_eq!(shown.lines().count(), 7, "{shown}");
}

#[test]
fn bad_inputs_never_panic() {
    // every prefix of a valid file is rejected with a problem, never a panic
    let text = serde_json::to_string(&base()).unwrap();
    for cut in (0..text.len()).step_by(7) {
        if !text.is_char_boundary(cut) {
            continue;
        }
        assert!(format::parse(&text[..cut]).is_err());
    }
    assert!(problems_of("").len() == 1);
    assert!(problems_of("null").len() == 1);
}

/// An engine error's state and action indices are named by the file's names, at most
/// `NAMED_SUBJECTS` of each; an index out of range is not named.
#[test]
fn engine_errors_are_named_by_the_files_names() {
    use parasdm::{DivergenceCause, Error};
    let model = format::parse(&base().to_string()).unwrap().build().unwrap();
    let cost = Error::NonFiniteCost {
        state: 0,
        action: 0,
        next: 1,
        value: f64::INFINITY,
    };
    let names = model.name_subjects(&cost).unwrap();
    assert!(
        names.starts_with(r#"state 0 is "user", state 1 is "relay", action 0 is "#),
        "{names}"
    );
    // the state of the message first, then the loop's (without repeating it)
    let many = Error::Divergence {
        beta: 1.0,
        state: 2,
        value: -1e300,
        cause: DivergenceCause::NonPositiveCycle {
            states: (0..20).map(|i| i % 4).chain([99]).collect(),
        },
    };
    let names = model.name_subjects(&many).unwrap();
    assert_eq!(
        names,
        r#"state 2 is "relay2", state 0 is "user", state 1 is "relay", state 3 is "base""#
    );
    // more states than are named: the rest counted
    let states: Vec<Value> = (0..12)
        .map(|i| json!({"name": format!("s{i}"), "terminal": i == 11}))
        .collect();
    let chain: Vec<Value> = (0..11)
        .map(|i| json!({"from": format!("s{i}"), "action": "go", "to": [{"state": format!("s{}", i + 1), "prob": 1.0}]}))
        .collect();
    let doc = json!({"format": "parasdm/1", "kind": "tabular", "discount": 1.0,
        "states": states, "actions": [{"name": "go"}], "transitions": chain});
    let long = format::parse(&doc.to_string()).unwrap().build().unwrap();
    let cycle = Error::Divergence {
        beta: 1.0,
        state: 0,
        value: -1e300,
        cause: DivergenceCause::NonPositiveCycle {
            states: (0..11).collect(),
        },
    };
    let names = long.name_subjects(&cycle).unwrap();
    assert!(
        names.starts_with(r#"state 0 is "s0", state 1 is "s1""#)
            && names.ends_with(r#"state 7 is "s7", 3 more states"#),
        "{names}"
    );
    assert_eq!(model.name_subjects(&Error::NoSolution), None);
    assert_eq!(
        model.name_subjects(&Error::IndexOutOfRange {
            what: "state",
            index: 7,
            len: 4
        }),
        None
    );
}
