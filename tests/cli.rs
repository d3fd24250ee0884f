//! The `parasdm` binary: exit codes, outputs and messages, checked against values computed
//! here by hand.

mod common;

use common::cli::{code, parasdm, root, scratch, stderr, stdout, write};
use serde_json::{json, Value};

/// a --x--> b --x--> c (terminal) with costs 1 and 1; a --y--> c with cost 3; γ = 1.
fn tiny() -> Value {
    json!({
        "format": "parasdm/1", "kind": "tabular", "name": "tiny", "discount": 1.0,
        "states": [{"name": "a"}, {"name": "b"}, {"name": "c", "terminal": true}],
        "actions": [{"name": "x"}, {"name": "y"}],
        "transitions": [
            {"from": "a", "action": "x", "to": [{"state": "b", "prob": 1.0}], "cost": [{"constant": 1.0}]},
            {"from": "a", "action": "y", "to": [{"state": "c", "prob": 1.0}], "cost": [{"constant": 3.0}]},
            {"from": "b", "action": "x", "to": [{"state": "c", "prob": 1.0}], "cost": [{"constant": 1.0}]}
        ],
        "solver": {"beta": 2.0}
    })
}

#[test]
fn schema_prints_the_generated_schema() {
    let o = parasdm(&["schema"]);
    assert_eq!(code(&o), 0);
    let printed: Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(printed, parasdm::format::schema());
}

#[test]
fn validate_prints_a_summary_whose_counts_match_the_file() {
    for file in ["models/relay-chain.json", "models/lossy-relay.json"] {
        let o = parasdm(&["validate", file]);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
        let out = stdout(&o);
        assert_eq!(out.lines().count(), 1, "{out}");
        // count independently from the JSON
        let doc: Value =
            serde_json::from_str(&std::fs::read_to_string(root().join(file)).unwrap()).unwrap();
        let states = doc["states"].as_array().unwrap();
        let terminal = states.iter().filter(|s| s["terminal"] == true).count();
        let manipulable: usize = states
            .iter()
            .filter(|s| s["role"] == "manipulable")
            .map(|s| s["parameters"].as_array().unwrap().len())
            .sum();
        let expected = format!(
            "{} states ({terminal} terminal), {} actions, {} transitions",
            states.len(),
            doc["actions"].as_array().unwrap().len(),
            doc["transitions"].as_array().unwrap().len()
        );
        assert!(out.starts_with(&format!("ok: {file} (tabular): ")), "{out}");
        assert!(out.contains(&expected), "{out} lacks {expected}");
        assert!(
            out.contains(&format!("manipulable {manipulable} (")),
            "{out}"
        );
    }
}

#[test]
fn validate_lists_every_problem_with_its_path_and_exits_1() {
    let dir = scratch("validate-bad");
    let mut doc = tiny();
    doc["discount"] = json!(-0.5);
    doc["transitions"][0]["to"][0]["prob"] = json!(0.97);
    doc["transitions"][2]["to"][0]["state"] = json!("d");
    let file = write(&dir, "bad.json", &doc);
    let o = parasdm(&["validate", &file]);
    assert_eq!(code(&o), 1);
    assert_eq!(stdout(&o), "");
    let err = stderr(&o);
    assert!(err.contains("3 problems"), "{err}");
    for line in [
        "discount: the discount γ = -0.5 must lie in (0, 1]",
        "transitions[0].to: probabilities sum to 0.97, not 1",
        "transitions[2].to[0].state: unknown state `d`",
    ] {
        assert!(
            err.lines().any(|l| l.trim().starts_with(line)),
            "`{line}` missing in:\n{err}"
        );
    }
}

#[test]
fn validate_reports_parse_errors_with_line_and_column() {
    let dir = scratch("validate-parse");
    let path = dir.join("typo.json");
    let text = serde_json::to_string_pretty(&tiny()).unwrap().replacen(
        "\"terminal\": true",
        "\"terminl\": true",
        1,
    );
    std::fs::write(&path, &text).unwrap();
    let line = text[..text.find("\"terminl\"").unwrap()]
        .matches('\n')
        .count()
        + 1;
    let o = parasdm(&["validate", path.to_str().unwrap()]);
    assert_eq!(code(&o), 1);
    let err = stderr(&o);
    assert!(
        err.contains(&format!("states[2].terminl (line {line}, column")),
        "{err}"
    );
    assert!(err.contains("unknown field `terminl`"), "{err}");
}

#[test]
fn missing_files_are_io_errors() {
    let o = parasdm(&["validate", "no/such/file.json"]);
    assert_eq!(code(&o), 4);
    assert!(
        stderr(&o).contains("cannot read no/such/file.json"),
        "{}",
        stderr(&o)
    );
    let o = parasdm(&["solve", "no/such/file.json"]);
    assert_eq!(code(&o), 4);
}

#[test]
fn usage_errors_exit_2() {
    for args in [
        &[][..],
        &["frobnicate"],
        &["validate"],
        &["solve"],
        &["solve", "models/relay-chain.json", "--beta", "hot"],
        &["solve", "models/relay-chain.json", "--method", "magic"],
    ] {
        let o = parasdm(args);
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
    }
    // a β the engine refuses is a usage error too
    let o = parasdm(&["solve", "models/relay-chain.json", "--beta=-1"]);
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("β = -1"), "{}", stderr(&o));
}

#[test]
fn help_documents_the_exit_codes() {
    for args in [
        &["--help"][..],
        &["solve", "--help"],
        &["validate", "--help"],
    ] {
        let o = parasdm(args);
        assert_eq!(code(&o), 0);
        let out = stdout(&o);
        assert!(out.contains("Exit codes:"), "{out}");
        assert!(out.contains("3  solver failure"), "{out}");
    }
}

#[test]
fn solve_writes_the_soft_solution_computed_by_hand() {
    let dir = scratch("solve-tiny");
    let file = write(&dir, "tiny.json", &tiny());
    let out = dir.join("out.json");
    let o = parasdm(&["solve", &file, "--out", out.to_str().unwrap()]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(stdout(&o), "");
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    // exactly the fields of a one-β solve (docs/cli.md), nothing else
    let mut keys: Vec<&str> = r.as_object().unwrap().keys().map(String::as_str).collect();
    keys.sort_unstable();
    assert_eq!(
        keys,
        [
            "beta",
            "free_energy",
            "gradient",
            "hard_cost",
            "hard_policy",
            "iterations",
            "model",
            "parameters",
            "policy",
            "residual",
            "value"
        ]
    );
    assert_eq!(r["model"], "tiny");
    // β = 2 from the file, γ = 1: V(b) = 1, V(a) = −½ log(e^{−2·2} + e^{−2·3})
    let beta = 2.0f64;
    let vb = 1.0;
    let va = -((-beta * (1.0 + vb)).exp() + (-beta * 3.0f64).exp()).ln() / beta;
    assert_eq!(r["beta"], 2.0);
    let close = |v: &Value, x: f64| (v.as_f64().unwrap() - x).abs() < 1e-12;
    assert!(close(&r["value"]["a"], va), "{}", r["value"]);
    assert!(close(&r["value"]["b"], vb));
    assert!(close(&r["value"]["c"], 0.0));
    assert!(close(&r["free_energy"], va + vb), "{}", r["free_energy"]);
    let mu_x = 1.0 / (1.0 + (-beta * (3.0 - 2.0)).exp());
    assert!(close(&r["policy"]["a"]["x"], mu_x));
    assert!(close(&r["policy"]["a"]["y"], 1.0 - mu_x));
    assert!(close(&r["policy"]["b"]["x"], 1.0));
    assert_eq!(r["policy"]["c"], json!({}));
    // hard policy a→x→c: costs 2 from a and 1 from b
    assert!(close(&r["hard_cost"], 3.0));
    assert_eq!(r["gradient"], json!({}));
    assert_eq!(r["parameters"], json!({}));
    assert_eq!(r["hard_policy"], json!({"a": "x", "b": "x", "c": null}));
    // the iteration count and the residual are those of the library's own solve of the file
    let parsed = parasdm::format::load(&file).unwrap();
    let model = parsed.build().unwrap();
    let settings = parasdm::format::settings_from(parsed.solver());
    let beta = parasdm::format::beta_from(parsed.solver());
    let mut solver = parasdm::SoftSolver::new(model.as_sdm(), beta, settings).unwrap();
    let solution = &solver.solve().unwrap().fixed_point;
    assert_eq!(r["iterations"], solution.iterations);
    let residual = r["residual"].as_f64().unwrap();
    assert!(
        (residual - solution.residual).abs() <= 1e-15 * solution.residual,
        "{residual} vs {}",
        solution.residual
    );
    assert!(residual <= settings.tolerance, "{residual}");

    // --beta overrides the file, and without --out the JSON goes to stdout
    let o = parasdm(&["solve", &file, "--beta", "0.5"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let r: Value = serde_json::from_str(&stdout(&o)).unwrap();
    let beta = 0.5f64;
    let va = -((-beta * 2.0).exp() + (-beta * 3.0f64).exp()).ln() / beta;
    assert_eq!(r["beta"], 0.5);
    assert!(close(&r["value"]["a"], va));
}

#[test]
fn solve_reports_gradients_of_manipulable_blocks_by_owner() {
    // a (0) → r (1, manipulable) → c (3, terminal), squared hop lengths, one action:
    // 𝒱 = V(a) + V(r) = r² + 2 (3 − r)², ∂𝒱/∂r = 2r − 4 (3 − r) = −6 at r = 1
    let dir = scratch("solve-gradient");
    let doc = json!({
        "format": "parasdm/1", "kind": "tabular", "discount": 1.0,
        "states": [
            {"name": "a", "parameters": [0.0]},
            {"name": "r", "parameters": [1.0], "role": "manipulable"},
            {"name": "c", "parameters": [3.0], "terminal": true}
        ],
        "actions": [{"name": "send"}],
        "transitions": [
            {"from": "a", "action": "send", "to": [{"state": "r", "prob": 1.0}],
             "cost": [{"squared_distance": {"between": ["from", "to"]}}]},
            {"from": "r", "action": "send", "to": [{"state": "c", "prob": 1.0}],
             "cost": [{"squared_distance": {"between": ["to", "from"]}}]}
        ]
    });
    let file = write(&dir, "grad.json", &doc);
    let o = parasdm(&["solve", &file, "--beta", "3"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let r: Value = serde_json::from_str(&stdout(&o)).unwrap();
    let g = r["gradient"]["r"][0].as_f64().unwrap();
    assert!((g + 6.0).abs() < 1e-9, "{g}");
    assert_eq!(r["gradient"].as_object().unwrap().len(), 1);
    assert_eq!(r["parameters"], json!({"a": [0.0], "r": [1.0], "c": [3.0]}));
    assert!((r["free_energy"].as_f64().unwrap() - 9.0).abs() < 1e-9);
}

#[test]
fn solver_failures_exit_3() {
    // γ = 1, a free self-loop next to the exit: the path entropy wins, V → −∞
    let dir = scratch("solve-diverge");
    let doc = json!({
        "format": "parasdm/1", "kind": "tabular", "discount": 1.0,
        "states": [{"name": "a"}, {"name": "end", "terminal": true}],
        "actions": [{"name": "stay"}, {"name": "leave"}],
        "transitions": [
            {"from": "a", "action": "stay", "to": [{"state": "a", "prob": 1.0}]},
            {"from": "a", "action": "leave", "to": [{"state": "end", "prob": 1.0}], "cost": [{"constant": 1.0}]}
        ]
    });
    let file = write(&dir, "diverge.json", &doc);
    // (value iteration detects the run-away; see the report on policy iteration)
    let o = parasdm(&[
        "solve",
        &file,
        "--beta",
        "0.5",
        "--method",
        "value-iteration",
    ]);
    assert_eq!(code(&o), 3, "stdout {} stderr {}", stdout(&o), stderr(&o));
    assert_eq!(stdout(&o), "");
    assert!(stderr(&o).contains("diverges at β = 0.5"), "{}", stderr(&o));
    // the state the message names by index, by its name in the file
    assert!(
        stderr(&o).contains("  where state 0 is \"a\""),
        "{}",
        stderr(&o)
    );

    // an iteration cap too small for the tolerance
    let o = parasdm(&[
        "solve",
        "models/lossy-relay.json",
        "--method",
        "value-iteration",
        "--max-iterations",
        "3",
    ]);
    assert_eq!(code(&o), 3, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("did not converge in 3 iterations"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn unwritable_output_is_an_io_error() {
    let o = parasdm(&[
        "solve",
        "models/relay-chain.json",
        "--out",
        "no/such/dir/out.json",
    ]);
    assert_eq!(code(&o), 4, "{}", stderr(&o));
}

#[test]
fn models_lists_each_bundled_file() {
    let o = parasdm(&["models"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let out = stdout(&o);
    let dir = root().join("models");
    let mut stems: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .map(|p| p.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    stems.sort();
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), stems.len(), "{out}");
    for (line, stem) in lines.iter().zip(&stems) {
        assert!(line.starts_with(stem.as_str()), "{line}");
        let file = root().join(format!("models/{stem}.json"));
        let doc: Value = serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap();
        let kind = doc["kind"].as_str().unwrap();
        assert!(line.contains(kind), "{line}");
        assert!(line.contains(" states ("), "{line}");
    }

    let dir = scratch("models-dir");
    write(&dir, "good.json", &tiny());
    let mut bad = tiny();
    bad["discount"] = json!(2.0);
    write(&dir, "bad.json", &bad);
    std::fs::write(dir.join("notes.txt"), "not a model").unwrap();
    let o = parasdm(&["models", "--dir", dir.to_str().unwrap()]);
    assert_eq!(code(&o), 1);
    let out = stdout(&o);
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 2, "{out}");
    assert!(
        lines[0].starts_with("bad ") && lines[0].contains("INVALID"),
        "{out}"
    );
    assert!(
        lines[1].starts_with("good") && lines[1].contains("3 states (1 terminal)"),
        "{out}"
    );
}

/// One user at (0,0), base at (2,0), one cell: the cell belongs at the midpoint (1,0), where
/// the route user → cell → base costs 1 + 1 = 2 (direct: 4).
fn one_cell() -> Value {
    json!({
        "format": "parasdm/1", "kind": "small_cells", "name": "one-cell",
        "users": [[0.0, 0.0]], "base": [2.0, 0.0], "cell_positions": [[0.3, 0.8]],
        "solver": {"annealing": {"beta_start": 0.01, "beta_end": 1000.0, "factor": 1.5}}
    })
}

#[test]
fn solve_anneals_models_with_manipulable_parameters() {
    let dir = scratch("solve-anneal");
    let file = write(&dir, "one-cell.json", &one_cell());
    let o = parasdm(&["solve", &file]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    // stderr is not a terminal here: no progress bar
    assert_eq!(stderr(&o), "");
    let r: Value = serde_json::from_str(&stdout(&o)).unwrap();
    let cell = r["parameters"]["cell-1"].as_array().unwrap();
    assert!((cell[0].as_f64().unwrap() - 1.0).abs() < 1e-3, "{cell:?}");
    assert!(cell[1].as_f64().unwrap().abs() < 1e-3, "{cell:?}");
    assert!((r["hard_cost"].as_f64().unwrap() - 2.0).abs() < 1e-3);
    assert_eq!(r["routes"]["user-1"], "cell-1");
    assert_eq!(r["routes"]["cell-1"], "base");
    assert_eq!(r["routes"]["base"], Value::Null);
    assert_eq!(r["hard_policy"]["user-1"], "to-cell-1");
    assert_eq!(r["beta"], 1000.0);
    assert_eq!(r["beta_start"], 0.01);
    // β from 0.01 to 1000 by 1.5, the last step clipped to 1000: ⌈log(1e5)/log 1.5⌉ + 1 records
    let log = r["anneal_log"].as_array().unwrap();
    let steps = ((1e5f64).ln() / 1.5f64.ln()).ceil() as usize + 1;
    assert_eq!(log.len(), steps);
    let betas: Vec<f64> = log.iter().map(|s| s["beta"].as_f64().unwrap()).collect();
    assert!(betas.windows(2).all(|w| w[1] > w[0]), "{betas:?}");
    for s in log {
        // the parameter step never raises 𝒱 (up to rounding)
        let (a, b) = (
            s["free_energy_start"].as_f64().unwrap(),
            s["free_energy"].as_f64().unwrap(),
        );
        assert!(b <= a + 1e-9 * (1.0 + a.abs()), "{s}");
        assert_eq!(s["distinct_positions"], 1);
    }
    assert_eq!(r["phase_transitions"], json!([]));
    // --quiet changes nothing on stdout
    let q = parasdm(&["solve", &file, "--quiet"]);
    assert_eq!(code(&q), 0);
    let rq: Value = serde_json::from_str(&stdout(&q)).unwrap();
    assert_eq!(rq["hard_cost"], r["hard_cost"]);
}

/// A lossy hop that fails more often than it succeeds (and is retried): its route is the
/// hop's target, not the state itself, although staying is the likelier outcome.
#[test]
fn solve_routes_name_the_hop_of_a_lossy_link_not_the_retry() {
    let doc = json!({
        "format": "parasdm/1", "kind": "tabular", "name": "lossy-hop", "discount": 0.9,
        "states": [
            { "name": "user", "parameters": [0.0, 0.0] },
            { "name": "relay", "parameters": [0.5, 0.5], "role": "manipulable" },
            { "name": "base", "parameters": [2.0, 0.0], "terminal": true }
        ],
        "actions": [{ "name": "send" }],
        "transitions": [
            { "from": "user", "action": "send",
              "to": [{ "state": "relay", "prob": 0.3 }, { "state": "user", "prob": 0.7 }],
              "cost": [{ "squared_distance": { "between": ["from", "to"] } }] },
            { "from": "relay", "action": "send",
              "to": [{ "state": "base", "prob": 0.4 }, { "state": "relay", "prob": 0.6 }],
              "cost": [{ "squared_distance": { "between": ["from", "to"] } }] }
        ],
        "solver": {"annealing": {"beta_start": 0.1, "beta_end": 100.0, "factor": 2.0}}
    });
    let dir = scratch("solve-lossy-routes");
    let file = write(&dir, "lossy-hop.json", &doc);
    let o = parasdm(&["solve", &file]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let r: Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(r["routes"]["user"], "relay", "{}", r["routes"]);
    assert_eq!(r["routes"]["relay"], "base", "{}", r["routes"]);
    assert_eq!(r["routes"]["base"], Value::Null);
}

#[test]
fn solve_with_beta_keeps_the_parameters_as_given() {
    let dir = scratch("solve-anneal-beta");
    let file = write(&dir, "one-cell.json", &one_cell());
    let o = parasdm(&["solve", &file, "--beta", "2"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let r: Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(r["parameters"]["cell-1"], json!([0.3, 0.8]));
    assert!(r.get("anneal_log").is_none());
    // hard route through the cell: |(0.3,0.8)|² + |(1.7,-0.8)|² = 0.73 + 3.53 = 4.26 > 4
    assert_eq!(r["hard_policy"]["user-1"], "to-base");
    assert!((r["hard_cost"].as_f64().unwrap() - 4.0).abs() < 1e-9);
}

#[test]
fn bad_bundled_files_report_every_problem_with_its_path() {
    let dir = scratch("bundled-bad");
    let mut doc = one_cell();
    doc["users"] = json!([[0.0, 0.0, 1.0], [0.0, 1.0]]);
    doc["base"] = json!([2.0]);
    doc["cells"] = json!(0);
    let file = write(&dir, "bad-cells.json", &doc);
    let o = parasdm(&["validate", &file]);
    assert_eq!(code(&o), 1);
    let err = stderr(&o);
    for path in ["users[0]:", "base:", "cells:"] {
        assert!(err.contains(path), "{path} missing in {err}");
    }
    let clustering = json!({
        "format": "parasdm/1", "kind": "clustering",
        "points": [[0.0, 0.0], [1.0]], "k": 2, "facilities": [[0.0, 0.0]], "extra": 1
    });
    let file = write(&dir, "unknown-field.json", &clustering);
    let o = parasdm(&["validate", &file]);
    assert_eq!(code(&o), 1);
    assert!(
        stderr(&o).contains("unknown field `extra`"),
        "{}",
        stderr(&o)
    );
    let mut clustering = clustering;
    clustering.as_object_mut().unwrap().remove("extra");
    let file = write(&dir, "bad-clustering.json", &clustering);
    let o = parasdm(&["validate", &file]);
    assert_eq!(code(&o), 1);
    let err = stderr(&o);
    assert!(err.contains("points[1]:"), "{err}");
    assert!(err.contains("k: k = 2 but `facilities` lists 1"), "{err}");
}
