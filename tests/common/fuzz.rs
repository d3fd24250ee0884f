//! A structured fuzzer of model files: mutations of the bundled models (bytes, JSON trees,
//! extreme numbers, huge counts, swapped types), each run in-process through load → validate
//! → solve → simulate under small work caps. A case passes when it ends in a typed error or a
//! finite result; a panic or a non-finite number in a result is a finding.

use std::panic::{catch_unwind, AssertUnwindSafe};

use parasdm::dynamics::Simulator;
use parasdm::format::{self, ModelFile};
use parasdm::SoftSolver;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

/// The bundled model files, by name and text.
pub fn seeds() -> Vec<(String, String)> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/models");
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .expect("the models/ directory")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    files
        .into_iter()
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read_to_string(&p).unwrap())
        })
        .collect()
}

/// Values a mutation writes in place of a JSON node: extreme and degenerate numbers, huge
/// counts, and every other JSON type.
fn replacement(rng: &mut ChaCha8Rng) -> Value {
    let choices = [
        json!(0),
        json!(-1),
        json!(0.0),
        json!(-0.0),
        json!(1e308),
        json!(-1e308),
        json!(1e-308),
        json!(5e-324),
        json!(1e200),
        json!(4_294_967_296u64),
        json!(1_000_000_000u64),
        json!(100_000),
        json!(u64::MAX),
        json!(0.5),
        json!(""),
        json!("x"),
        json!(null),
        json!(true),
        json!([]),
        json!([1.0]),
        json!({}),
    ];
    choices[rng.random_range(0..choices.len())].clone()
}

/// The `k`-th node of `v` in pre-order (`0` is `v` itself), mutably: found as a path of
/// child positions first, then followed.
fn node_at(v: &mut Value, k: usize) -> &mut Value {
    let mut path = Vec::new();
    let (mut here, mut k) = (&*v, k);
    while k > 0 {
        k -= 1;
        let children: Vec<&Value> = match here {
            Value::Array(a) => a.iter().collect(),
            Value::Object(o) => o.values().collect(),
            _ => break,
        };
        let Some((i, c)) = children.into_iter().enumerate().find(|(_, c)| {
            let s = count_nodes(c);
            let inside = k < s;
            if !inside {
                k -= s;
            }
            inside
        }) else {
            break;
        };
        path.push(i);
        here = c;
    }
    let mut node = v;
    for i in path {
        node = match node {
            Value::Array(a) => &mut a[i],
            Value::Object(o) => o.values_mut().nth(i).expect("a child found above"),
            other => other,
        };
    }
    node
}

fn count_nodes(v: &Value) -> usize {
    1 + match v {
        Value::Array(a) => a.iter().map(count_nodes).sum(),
        Value::Object(o) => o.values().map(count_nodes).sum(),
        _ => 0,
    }
}

/// One mutation of `text`: a byte edit (a third of the cases) or one to three tree edits
/// (replace a node, delete an object key or array element, duplicate an array element).
pub fn mutate(text: &str, rng: &mut ChaCha8Rng) -> String {
    if rng.random_range(0..3) == 0 {
        let mut bytes = text.as_bytes().to_vec();
        for _ in 0..rng.random_range(1..4) {
            let at = rng.random_range(0..bytes.len().max(1));
            match rng.random_range(0..3) {
                0 if !bytes.is_empty() => {
                    bytes.remove(at.min(bytes.len() - 1));
                }
                1 => {
                    const NOISE: &[u8] = b"{}[],:\"0-e9 \xff";
                    bytes.insert(at.min(bytes.len()), NOISE[rng.random_range(0..NOISE.len())]);
                }
                _ if !bytes.is_empty() => {
                    let i = at.min(bytes.len() - 1);
                    bytes[i] ^= 1 << rng.random_range(0..8);
                }
                _ => {}
            }
        }
        return String::from_utf8_lossy(&bytes).into_owned();
    }
    let Ok(mut doc) = serde_json::from_str::<Value>(text) else {
        return text.to_string();
    };
    for _ in 0..rng.random_range(1..4) {
        let n = count_nodes(&doc);
        let k = rng.random_range(1..n.max(2));
        let what = rng.random_range(0..4);
        let node = node_at(&mut doc, k);
        match (what, node) {
            (1, Value::Object(o)) if !o.is_empty() => {
                let key = o.keys().nth(rng.random_range(0..o.len())).cloned();
                if let Some(key) = key {
                    o.remove(&key);
                }
            }
            (2, Value::Array(a)) if !a.is_empty() => {
                a.remove(rng.random_range(0..a.len()));
            }
            (3, Value::Array(a)) if !a.is_empty() => {
                let copy = a[rng.random_range(0..a.len())].clone();
                a.push(copy);
            }
            (_, node) => *node = replacement(rng),
        }
    }
    doc.to_string()
}

/// How a case ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Refused by the loader or the validation, with a typed error.
    Rejected,
    /// Built, then the solve or the simulation failed with a typed error.
    Failed,
    /// Solved (and simulated where the kind moves) to finite numbers.
    Finished,
}

/// Load → validate → solve (at most 300 iterations) → simulate (a 0.05-long run of at most
/// 200 steps, for the kinds that move). `Err` describes a finding.
pub fn run_case(text: &str) -> Result<Outcome, String> {
    let file = match format::parse(text) {
        Ok(f) => f,
        Err(e) => return nonempty(e.to_string(), Outcome::Rejected),
    };
    let model = match file.build() {
        Ok(m) => m,
        Err(e) => return nonempty(e.to_string(), Outcome::Rejected),
    };
    let beta = format::beta_from(file.solver());
    let settings = format::settings_from(file.solver()).max_iterations(300);
    let mut solver = match SoftSolver::new(model.as_sdm(), beta, settings) {
        Ok(s) => s,
        Err(e) => return nonempty(e.to_string(), Outcome::Failed),
    };
    match solver.solve() {
        Ok(sol) => {
            let fp = &sol.fixed_point;
            finite("values", &fp.values)?;
            finite("policy", &fp.policy)?;
            finite("free energy", &[fp.free_energy])?;
        }
        Err(e) => return nonempty(e.to_string(), Outcome::Failed),
    }
    match solver.gradient() {
        Ok(g) => finite("gradient", &g)?,
        Err(e) => return nonempty(e.to_string(), Outcome::Failed),
    }
    let moves = matches!(file, ModelFile::UavNetwork(_) | ModelFile::Clustering(_));
    if moves {
        let sim = format::simulation_settings_from(file.solver())
            .horizon(0.05)
            .output_interval(0.05)
            .max_steps(200);
        match Simulator::new(model.as_sdm())
            .settings(sim)
            .constraints(model.constraints())
            .run()
        {
            Ok(run) => {
                for f in &run.frames {
                    finite("frame parameters", &f.parameters)?;
                }
                let energies: Vec<f64> = run.steps.iter().map(|s| s.free_energy).collect();
                finite("step free energies", &energies)?;
            }
            Err(e) => return nonempty(e.to_string(), Outcome::Failed),
        }
    }
    Ok(Outcome::Finished)
}

/// A typed error must say something.
fn nonempty(message: String, outcome: Outcome) -> Result<Outcome, String> {
    if message.trim().is_empty() {
        Err("an error with an empty message".into())
    } else {
        Ok(outcome)
    }
}

/// `Err` naming the first non-finite entry of `xs` (called `what`).
pub fn finite(what: &str, xs: &[f64]) -> Result<(), String> {
    match xs.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(format!("{what}[{i}] = {} in a result", xs[i])),
    }
}

/// Tallies of a fuzz run, and its findings (the mutated text and what went wrong).
#[derive(Debug, Default)]
pub struct Tally {
    pub rejected: usize,
    pub failed: usize,
    pub finished: usize,
    pub findings: Vec<(String, String)>,
    /// The longest case: its seconds and its mutated file.
    pub slowest: (f64, String),
}

/// Runs `cases` seeded mutations spread over the bundled models (a panic is caught and
/// recorded as a finding), with models capped at 20,000 transitions.
pub fn fuzz(seed: u64, cases: usize) -> Tally {
    // the work cap of a case: huge counts are refused by the transition limit (the bundled
    // models have at most 4,000 transitions) instead of annealing for minutes
    std::env::set_var("PARASDM_MAX_TRANSITIONS", "20000");
    let seeds = seeds();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut tally = Tally::default();
    for case in 0..cases {
        let (name, text) = &seeds[case % seeds.len()];
        let mutated = mutate(text, &mut rng);
        // a file to hold the case being run: what a hang leaves behind
        if let Some(path) = std::env::var_os("PARASDM_FUZZ_TRACE") {
            let _ = std::fs::write(path, &mutated);
        }
        let start = std::time::Instant::now();
        let outcome = catch_unwind(AssertUnwindSafe(|| run_case(&mutated)));
        let secs = start.elapsed().as_secs_f64();
        if secs > tally.slowest.0 {
            tally.slowest = (secs, format!("{name}: {mutated}"));
        }
        match outcome {
            Ok(Ok(Outcome::Rejected)) => tally.rejected += 1,
            Ok(Ok(Outcome::Failed)) => tally.failed += 1,
            Ok(Ok(Outcome::Finished)) => tally.finished += 1,
            Ok(Err(finding)) => tally.findings.push((format!("{name}: {mutated}"), finding)),
            Err(_) => tally
                .findings
                .push((format!("{name}: {mutated}"), "panic".into())),
        }
    }
    tally
}
