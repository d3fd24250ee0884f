//! Every bundled model file validates against the generated JSON Schema (checked by the
//! independent `jsonschema` crate), builds, and solves to the numbers an independent
//! reference implementation computes straight from the JSON text.

use std::path::PathBuf;

use parasdm::format::{self, solve_report, SolveReport};
use serde_json::Value;

fn model_files() -> Vec<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("models/ exists")
        .map(|e| e.expect("readable entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    files
}

#[test]
fn there_are_at_least_two_tabular_models() {
    let files = model_files();
    assert!(files.len() >= 2, "models/: {files:?}");
    let tabular = files
        .iter()
        .filter(|f| {
            format::load(f)
                .map(|m| m.kind() == "tabular")
                .unwrap_or(false)
        })
        .count();
    assert!(tabular >= 2);
}

#[test]
fn every_model_validates_against_the_schema() {
    let schema = format::schema();
    let validator = jsonschema::validator_for(&schema).expect("the schema compiles");
    for file in model_files() {
        let text = std::fs::read_to_string(&file).unwrap();
        let instance: Value = serde_json::from_str(&text).unwrap();
        let errors: Vec<String> = validator
            .iter_errors(&instance)
            .map(|e| format!("{} at {}", e, e.instance_path))
            .collect();
        assert!(errors.is_empty(), "{}: {errors:#?}", file.display());
    }
}

#[test]
fn every_model_builds_and_solves() {
    for file in model_files() {
        let parsed = format::load(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        let built = parsed
            .build()
            .unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        let settings = format::settings_from(parsed.solver());
        let beta = format::beta_from(parsed.solver());
        let report = solve_report(built.as_ref(), beta, settings)
            .unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        assert!(report.free_energy.is_finite());
        for (state, actions) in &report.policy.0 {
            if actions.0.is_empty() {
                continue;
            }
            let sum: f64 = actions.0.iter().map(|(_, p)| p).sum();
            assert!(
                (sum - 1.0).abs() < 1e-12,
                "{}: {state}: {sum}",
                file.display()
            );
        }
        assert!(report.hard_cost.is_some_and(f64::is_finite));
    }
}

/// (from, action, [(to, p)], cost terms)
type Row = (usize, usize, Vec<(usize, f64)>, Vec<Value>);

/// An independent reading of a tabular file: plain `serde_json::Value` access, its own cost
/// terms and a plain soft value iteration (docs/math.md §2).
struct Reference {
    gamma: f64,
    terminal: Vec<bool>,
    weight: Vec<f64>,
    zeta: Vec<Vec<f64>>,
    eta: Vec<Vec<f64>>,
    manipulable: Vec<usize>,
    names: Vec<String>,
    actions: Vec<String>,
    rows: Vec<Row>,
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .map(|a| a.iter().map(|x| x.as_f64().unwrap()).collect())
        .unwrap_or_default()
}

impl Reference {
    fn new(doc: &Value) -> Self {
        let states = doc["states"].as_array().unwrap();
        let names: Vec<String> = states
            .iter()
            .map(|s| s["name"].as_str().unwrap().to_string())
            .collect();
        let actions: Vec<String> = doc["actions"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a["name"].as_str().unwrap().to_string())
            .collect();
        let idx = |n: &Value| names.iter().position(|x| x == n.as_str().unwrap()).unwrap();
        let aidx = |n: &Value| {
            actions
                .iter()
                .position(|x| x == n.as_str().unwrap())
                .unwrap()
        };
        let rows = doc["transitions"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| {
                let to = t["to"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| (idx(&x["state"]), x["prob"].as_f64().unwrap()))
                    .collect();
                let cost = t["cost"].as_array().cloned().unwrap_or_default();
                (idx(&t["from"]), aidx(&t["action"]), to, cost)
            })
            .collect();
        Self {
            gamma: doc["discount"].as_f64().unwrap(),
            terminal: states
                .iter()
                .map(|s| s["terminal"].as_bool().unwrap_or(false))
                .collect(),
            weight: states
                .iter()
                .map(|s| s["weight"].as_f64().unwrap_or(1.0))
                .collect(),
            zeta: states.iter().map(|s| floats(&s["parameters"])).collect(),
            eta: doc["actions"]
                .as_array()
                .unwrap()
                .iter()
                .map(|a| floats(&a["parameters"]))
                .collect(),
            manipulable: states
                .iter()
                .enumerate()
                .filter(|(_, s)| s["role"] == "manipulable")
                .map(|(i, _)| i)
                .collect(),
            names,
            actions,
            rows,
        }
    }

    fn cost(&self, zeta: &[Vec<f64>], s: usize, a: usize, t: usize, terms: &[Value]) -> f64 {
        let vec_of = |e: &Value| -> &Vec<f64> {
            match e.as_str().unwrap() {
                "from" => &zeta[s],
                "to" => &zeta[t],
                "action" => &self.eta[a],
                other => panic!("endpoint {other}"),
            }
        };
        let dist2 = |term: &Value| {
            let b = term["between"].as_array().unwrap();
            let (x, y) = (vec_of(&b[0]), vec_of(&b[1]));
            x.iter().zip(y).map(|(a, b)| (a - b).powi(2)).sum::<f64>()
        };
        terms
            .iter()
            .map(|term| {
                if let Some(c) = term.get("constant") {
                    c.as_f64().unwrap()
                } else if let Some(t) = term.get("squared_distance") {
                    t["weight"].as_f64().unwrap_or(1.0) * dist2(t)
                } else if let Some(t) = term.get("distance") {
                    let eps = t["epsilon"].as_f64().unwrap_or(1e-6);
                    t["weight"].as_f64().unwrap_or(1.0) * (dist2(t) + eps * eps).sqrt()
                } else {
                    panic!("unknown term {term}")
                }
            })
            .sum()
    }

    /// Λ of every row at values `v`.
    fn lambda(&self, zeta: &[Vec<f64>], beta: f64, v: &[f64]) -> Vec<f64> {
        self.rows
            .iter()
            .map(|(s, a, to, terms)| {
                to.iter()
                    .filter(|(_, p)| *p > 0.0)
                    .map(|&(t, p)| {
                        p * (self.cost(zeta, *s, *a, t, terms)
                            + self.gamma / beta * p.ln()
                            + self.gamma * v[t])
                    })
                    .sum()
            })
            .collect()
    }

    /// Soft value iteration to a 1e-13 fixed point: (V, μ per row).
    fn solve(&self, zeta: &[Vec<f64>], beta: f64) -> (Vec<f64>, Vec<f64>) {
        let n = self.terminal.len();
        let mut v = vec![0.0; n];
        let k = beta / self.gamma;
        for _ in 0..200_000 {
            let lam = self.lambda(zeta, beta, &v);
            let mut next = vec![0.0; n];
            for (s, slot) in next.iter_mut().enumerate() {
                if self.terminal[s] {
                    continue;
                }
                let mine: Vec<f64> = (0..self.rows.len())
                    .filter(|&r| self.rows[r].0 == s)
                    .map(|r| lam[r])
                    .collect();
                let m = mine.iter().cloned().fold(f64::INFINITY, f64::min);
                let z: f64 = mine.iter().map(|l| (-k * (l - m)).exp()).sum();
                *slot = m - z.ln() / k;
            }
            let delta = next
                .iter()
                .zip(&v)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            v = next;
            if delta < 1e-13 {
                break;
            }
        }
        let lam = self.lambda(zeta, beta, &v);
        let mu = (0..self.rows.len())
            .map(|r| {
                let s = self.rows[r].0;
                let mine: Vec<f64> = (0..self.rows.len())
                    .filter(|&q| self.rows[q].0 == s)
                    .map(|q| lam[q])
                    .collect();
                let m = mine.iter().cloned().fold(f64::INFINITY, f64::min);
                let z: f64 = mine.iter().map(|l| (-k * (l - m)).exp()).sum();
                (-k * (lam[r] - m)).exp() / z
            })
            .collect();
        (v, mu)
    }

    fn free_energy(&self, zeta: &[Vec<f64>], beta: f64) -> f64 {
        let (v, _) = self.solve(zeta, beta);
        v.iter().zip(&self.weight).map(|(v, w)| v * w).sum()
    }

    /// Expected cost of the arg-min policy of the soft Λ (iterated policy evaluation).
    fn hard_cost(&self, beta: f64) -> f64 {
        let (v, _) = self.solve(&self.zeta, beta);
        let lam = self.lambda(&self.zeta, beta, &v);
        let n = self.terminal.len();
        let mut choice = vec![None; n];
        for (r, row) in self.rows.iter().enumerate() {
            let s = row.0;
            if choice[s].is_none_or(|q: usize| lam[r] < lam[q]) {
                choice[s] = Some(r);
            }
        }
        let mut vh = vec![0.0; n];
        for _ in 0..200_000 {
            let mut next = vec![0.0; n];
            for s in 0..n {
                if let Some(r) = choice[s] {
                    let (_, a, to, terms) = &self.rows[r];
                    next[s] = to
                        .iter()
                        .map(|&(t, p)| {
                            p * (self.cost(&self.zeta, s, *a, t, terms) + self.gamma * vh[t])
                        })
                        .sum();
                }
            }
            let delta = next
                .iter()
                .zip(&vh)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            vh = next;
            if delta < 1e-13 {
                break;
            }
        }
        vh.iter().zip(&self.weight).map(|(v, w)| v * w).sum()
    }
}

fn report_for(file: &PathBuf) -> (Value, SolveReport, f64) {
    let text = std::fs::read_to_string(file).unwrap();
    let doc: Value = serde_json::from_str(&text).unwrap();
    let parsed = format::parse(&text).unwrap();
    let built = parsed.build().unwrap();
    let settings = format::settings_from(parsed.solver());
    let beta = format::beta_from(parsed.solver());
    let report = solve_report(built.as_ref(), beta, settings).unwrap();
    (doc, report, beta)
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn every_tabular_model_matches_the_reference_implementation() {
    for file in model_files() {
        let (doc, report, beta) = report_for(&file);
        // the reference reads constant probabilities; files with probability expressions
        // are checked against finite differences in tests/format_transitions.rs
        let expressions = doc["transitions"].as_array().is_some_and(|rows| {
            rows.iter()
                .flat_map(|t| t["to"].as_array().into_iter().flatten())
                .any(|x| x.get("p").is_some())
        });
        if doc["kind"] != "tabular" || expressions {
            continue;
        }
        let name = file.display();
        let reference = Reference::new(&doc);
        let (v, mu) = reference.solve(&reference.zeta, beta);
        for (s, state) in reference.names.iter().enumerate() {
            let got = *report.value.get(state).unwrap();
            assert!(
                close(got, v[s], 1e-9),
                "{name}: V({state}) = {got}, reference {}",
                v[s]
            );
        }
        for (r, (s, a, _, _)) in reference.rows.iter().enumerate() {
            let got = *report
                .policy
                .get(&reference.names[*s])
                .and_then(|m| m.get(&reference.actions[*a]))
                .unwrap();
            assert!(
                (got - mu[r]).abs() < 1e-9,
                "{name}: μ row {r}: {got} vs {}",
                mu[r]
            );
        }
        let fe = reference.free_energy(&reference.zeta, beta);
        assert!(
            close(report.free_energy, fe, 1e-9),
            "{name}: 𝒱 {} vs {fe}",
            report.free_energy
        );
        let hard = reference.hard_cost(beta);
        let got = report.hard_cost.unwrap();
        assert!(close(got, hard, 1e-9), "{name}: hard cost {got} vs {hard}");

        // gradient: central finite differences of the reference 𝒱
        assert_eq!(
            report.gradient.0.len(),
            reference.manipulable.len(),
            "{name}"
        );
        for &s in &reference.manipulable {
            let g = report.gradient.get(&reference.names[s]).unwrap();
            for (i, gi) in g.iter().enumerate() {
                let h = 1e-5;
                let mut plus = reference.zeta.clone();
                plus[s][i] += h;
                let mut minus = reference.zeta.clone();
                minus[s][i] -= h;
                let fd = (reference.free_energy(&plus, beta) - reference.free_energy(&minus, beta))
                    / (2.0 * h);
                assert!(
                    close(*gi, fd, 1e-5),
                    "{name}: ∂𝒱/∂ζ[{}][{i}] = {gi}, finite difference {fd}",
                    reference.names[s]
                );
            }
        }
    }
}

/// The relay chain by hand: at β = 1, γ = 1 with deterministic rows,
/// V(s) = −log Σ_a exp(−Λ(s,a)) and Λ = c + V(next).
#[test]
fn relay_chain_values_by_hand() {
    let file = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/relay-chain.json");
    let (_, report, beta) = report_for(&file);
    assert_eq!(beta, 1.0);
    let softmin = |l: &[f64]| -l.iter().map(|x| (-x).exp()).sum::<f64>().ln();
    // positions: user (0,0), relay-1 (3,1), relay-2 (6,-1), base (10,0)
    let v2 = 16.0 + 1.0; // |relay-2 − base|²
    let v1 = softmin(&[9.0 + 4.0 + 0.5 + v2, 49.0 + 1.0]);
    let vu = softmin(&[10.0 + 0.5 + v1, 36.0 + 1.0 + 0.5 + v2, 100.0]);
    assert!((report.value.get("relay-2").unwrap() - v2).abs() < 1e-9);
    assert!((report.value.get("relay-1").unwrap() - v1).abs() < 1e-9);
    assert!((report.value.get("user").unwrap() - vu).abs() < 1e-9);
    assert!((report.free_energy - (vu + v1 + v2)).abs() < 1e-9);
    // the hard policy user → relay-1 → relay-2 → base costs 10.5 + 13.5 + 17 from the user
    let hard = (10.5 + 13.5 + 17.0) + (13.5 + 17.0) + 17.0;
    assert!((report.hard_cost.unwrap() - hard).abs() < 1e-9);
}
