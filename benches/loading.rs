//! Loading large tabular model files: parse and validate/compile times for files of about
//! 1, 10 and 100 MB (a noisy chain: from each state `next` moves on with probability 0.9
//! and back with 0.1, `jump` skips one state for a constant), per MB, and the soft solve of
//! the loaded model beside the same chain implemented in Rust, with the values compared.
//!
//! `cargo bench --bench loading -- [MB ...] [--write=DIR]` (default `1 10 100`); with
//! `--write` each generated file is also written to `DIR/chain-<MB>MB.json`, e.g. for the
//! round trip through the peers' array form:
//! `PARASDM_EXPORT_MODELS=DIR/chain-100MB.json cargo run --release --example export_mdp`.

use std::time::Instant;

use parasdm::{CostGradient, ParaSdm, Parameters, SoftSettings, SoftSolver};

/// The chain of `n` states (the last terminal) as a tabular model file.
fn chain_text(n: usize) -> String {
    let mut s = String::with_capacity(n * 360);
    s.push_str(r#"{"format": "parasdm/1", "kind": "tabular", "name": "chain", "discount": 0.99, "states": ["#);
    for i in 0..n {
        if i > 0 {
            s.push_str(", ");
        }
        let terminal = if i + 1 == n {
            r#", "terminal": true"#
        } else {
            ""
        };
        s.push_str(&format!(
            r#"{{"name": "s{i}", "parameters": [{i}.0, 0.0]{terminal}}}"#
        ));
    }
    s.push_str(r#"], "actions": [{"name": "next"}, {"name": "jump"}], "transitions": ["#);
    for i in 0..n - 1 {
        if i > 0 {
            s.push_str(", ");
        }
        let (next, back, skip) = (i + 1, i.saturating_sub(1), (i + 2).min(n - 1));
        s.push_str(&format!(
            r#"{{"from": "s{i}", "action": "next", "to": [{{"state": "s{next}", "prob": 0.9}}, {{"state": "s{back}", "prob": 0.1}}], "cost": [{{"squared_distance": {{"between": ["from", "to"]}}}}]}}, {{"from": "s{i}", "action": "jump", "to": [{{"state": "s{skip}", "prob": 1.0}}], "cost": [{{"constant": 5.0}}]}}"#
        ));
    }
    s.push_str("]}");
    s
}

/// The same chain as a Rust model (state `i` at `(i, 0)`, all parameters fixed).
struct Chain(usize);

impl ParaSdm for Chain {
    fn num_states(&self) -> usize {
        self.0
    }
    fn num_actions(&self) -> usize {
        2
    }
    fn discount(&self) -> f64 {
        0.99
    }
    fn is_terminal(&self, s: usize) -> bool {
        s + 1 == self.0
    }
    fn admissible_actions(&self, _s: usize, out: &mut Vec<usize>) {
        out.extend([0, 1]);
    }
    fn transitions(&self, s: usize, a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
        if a == 0 {
            // from state 0 the step back is a self-loop
            out.push((s + 1, 0.9));
            out.push((s.saturating_sub(1), 0.1));
        } else {
            out.push(((s + 2).min(self.0 - 1), 1.0));
        }
    }
    fn parameters(&self) -> Parameters {
        let mut p = Parameters::new(self.0, 2, 2, 0);
        for i in 0..self.0 {
            p.zeta_mut(i)[0] = i as f64;
        }
        p
    }
    fn cost(&self, s: usize, a: usize, next: usize, _p: &Parameters) -> f64 {
        if a == 0 {
            let d = s as f64 - next as f64;
            d * d
        } else {
            5.0
        }
    }
    // every parameter is fixed: no gradient to add
    fn cost_gradient(&self, _: usize, _: usize, _: usize, _: &Parameters, _: &mut CostGradient) {}
}

/// Peak resident memory of this process so far, in MB (Linux `VmHWM`).
fn peak_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|k| k.parse::<f64>().ok())
            })
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() {
    let sizes: Vec<f64> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let write_dir =
        std::env::args().find_map(|a| a.strip_prefix("--write=").map(std::path::PathBuf::from));
    let sizes = if sizes.is_empty() {
        vec![1.0, 10.0, 100.0]
    } else {
        sizes
    };
    let per_state = chain_text(1000).len() as f64 / 1000.0;
    println!("| file MB | states | parse s | validate + compile s | MB/s | soft solve (file) s | soft solve (Rust) s | max |ΔV| | peak MB |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for mb in sizes {
        let n = ((mb * 1e6 / per_state) as usize).max(3);
        let text = chain_text(n);
        if let Some(dir) = &write_dir {
            std::fs::create_dir_all(dir).expect("the --write directory can be created");
            let path = dir.join(format!("chain-{mb}MB.json"));
            std::fs::write(&path, &text).expect("the chain file can be written");
            println!("wrote {}", path.display());
        }
        let t = Instant::now();
        let parsed = parasdm::format::parse(&text).expect("the chain parses");
        let parse = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let built = parsed.build().expect("the chain is valid");
        let build = t.elapsed().as_secs_f64();
        let solve = |m: &dyn ParaSdm| {
            let t = Instant::now();
            let mut solver = SoftSolver::new(m, 1.0, SoftSettings::default()).expect("solver");
            let values = solver.solve().expect("solves").fixed_point.values.clone();
            (t.elapsed().as_secs_f64(), values)
        };
        let (file_solve, file_values) = solve(built.as_sdm());
        let rust = Chain(n);
        let (rust_solve, rust_values) = solve(&rust);
        let gap = file_values
            .iter()
            .zip(&rust_values)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let size = text.len() as f64 / 1e6;
        println!(
            "| {size:.1} | {n} | {parse:.2} | {build:.2} | {:.0} | {file_solve:.2} | {rust_solve:.2} | {gap:.1e} | {:.0} |",
            size / (parse + build),
            peak_mb()
        );
    }
}
