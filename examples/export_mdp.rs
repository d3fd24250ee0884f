//! Exports seeded random sparse MDPs for the peer comparison in `bench/` and times parasdm's
//! own solvers on them: hard policy iteration (on 2 threads and on 1), hard modified policy
//! iteration (20 sweeps per improvement), hard value iteration, all to a Bellman residual of
//! 1e-9, and soft policy iteration at β = 1e9.
//!
//! For every size `N` (env `PARASDM_EXPORT_SIZES`, comma separated, default `1000`) it draws a
//! [`RandomModel`] (4 actions per state, 4 successors per row, γ = 0.95, one terminal state),
//! and writes into `PARASDM_EXPORT_DIR/n{N}/` (default: a directory under the system temp dir):
//!
//! * `s.u32`, `a.u32`: state and action of each of the `L` state-action rows;
//! * `ptr.u64` (`L + 1`), `succ.u32`, `prob.f64`: the rows of `p(s'|s,a)` in CSR form;
//! * `reward.f64`: `-Σ_s' p(s'|s,a) c(s,a,s')` per row (the peers maximise reward);
//! * `v_ref.f64`: the reference values, parasdm's hard policy iteration run to a Bellman
//!   residual of 1e-12 (so within 1e-12 / (1 - γ) = 2e-11 of V*);
//! * `header.json`: sizes, file names and parasdm's timings.
//!
//! All arrays are raw little-endian. The terminal state (absorbing, zero cost in parasdm) is
//! exported with every action as a zero-reward self-loop, so every state has the same actions
//! (pymdptoolbox needs that) and its value is 0 for every peer as well.
//!
//! Each timing is the shortest of `PARASDM_EXPORT_REPEATS` runs (default 1), each a cold solve
//! (from `V = 0`) in one reused solver ([`HardSolver`] with its warm start cleared, and
//! [`SoftSolver`] likewise), as a user solving repeatedly would run them.
//!
//! With `PARASDM_EXPORT_RETIME` set, nothing is written: the models already exported to
//! `PARASDM_EXPORT_DIR` are drawn again and re-timed against their `v_ref.f64`, and each
//! size's runs are printed as one JSON line `{"states": N, "parasdm": [...]}` (the bench
//! script interleaves such rounds with the peers' runs).
//!
//! A parasdm method that fails or misses the reference by more than 1e-6 makes the program
//! fail, unless `PARASDM_EXPORT_KEEP_GOING` is set (the bench script sets it, and reports the
//! failure in its table).
//!
//! Run: `cargo run --release --example export_mdp` (the bench script sets the env vars).
// `!(x <= y)` is used on purpose (as in the crate): it is also true when x is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use parasdm::models::random::{RandomModel, RandomModelSpec};
use parasdm::{
    solve_hard, CompiledModel, HardMethod, HardSettings, HardSolver, Method, SoftSettings,
    SoftSolver,
};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// β of the "soft policy iteration at large β" row: the soft values are within
/// `(γ/β) log(4·4) / (1 - γ) ≈ 5e-8` of the hard ones.
const LARGE_BETA: f64 = 1e9;

/// One timed parasdm run, as recorded in the header.
struct Run {
    method: &'static str,
    seconds: f64,
    iterations: usize,
    max_abs_diff: f64,
    /// Why the run failed (its other fields are then meaningless).
    error: Option<String>,
}

impl Run {
    /// The run of `method` that took `seconds` and ended in `outcome`: its iterations and
    /// values, compared with `reference`, or its error.
    fn new(
        method: &'static str,
        seconds: f64,
        outcome: Result<(usize, &[f64]), &parasdm::Error>,
        reference: &[f64],
    ) -> Self {
        let (iterations, max_abs_diff, error) = match outcome {
            Ok((iterations, values)) => (iterations, max_abs_diff(values, reference), None),
            Err(e) => (0, f64::NAN, Some(e.to_string())),
        };
        Run {
            method,
            seconds,
            iterations,
            max_abs_diff,
            error,
        }
    }
}

fn write_raw<T: Copy>(
    dir: &Path,
    name: &str,
    data: &[T],
    to_le: impl Fn(T) -> Vec<u8>,
) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(dir.join(name))?);
    for &x in data {
        f.write_all(&to_le(x))?;
    }
    f.flush()
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Runs `solve` `repeats` times (at least once); returns the shortest wall time and the
/// result of the last run (the peers' times are best-of-repeats as well).
fn best_of<T>(repeats: usize, mut solve: impl FnMut() -> T) -> (f64, T) {
    let mut timed = || {
        let t = Instant::now();
        let result = solve();
        (t.elapsed().as_secs_f64(), result)
    };
    let (mut best, mut result) = timed();
    for _ in 1..repeats {
        let (seconds, again) = timed();
        (best, result) = (best.min(seconds), again);
    }
    (best, result)
}

/// The seeded benchmark model with `n` states.
fn benchmark_model(n: usize) -> RandomModel {
    RandomModel::new(RandomModelSpec {
        states: n,
        actions_per_state: 4,
        actions: 4,
        successors_per_row: 4,
        terminal_states: 1,
        discount: 0.95,
        distance_weight: 0.1,
        seed: 2024 + n as u64,
    })
}

/// Times parasdm's methods on `model` (each the best of `repeats` cold solves, in one reused
/// solver) and compares their values with `reference`.
fn timed_runs(
    model: &RandomModel,
    reference: &[f64],
    repeats: usize,
) -> Result<Vec<Run>, Box<dyn std::error::Error>> {
    let mut runs = Vec::new();
    let hard = |method, parallel| HardSettings {
        method,
        parallel,
        tolerance: 1e-9,
        ..Default::default()
    };
    let mut solver = HardSolver::new(model, hard(HardMethod::PolicyIteration, true))?;
    for (method, settings) in [
        ("parasdm hard PI", hard(HardMethod::PolicyIteration, true)),
        (
            "parasdm hard PI (1 thread)",
            hard(HardMethod::PolicyIteration, false),
        ),
        (
            "parasdm hard MPI",
            hard(HardMethod::ModifiedPolicyIteration, true),
        ),
        ("parasdm hard VI", hard(HardMethod::ValueIteration, true)),
    ] {
        solver.set_settings(settings);
        let solve = || {
            solver.clear_warm_start();
            solver.solve()
        };
        let (seconds, outcome) = best_of(repeats, solve);
        let outcome = outcome
            .as_ref()
            .map(|sol| (sol.iterations, &sol.evaluation.values[..]));
        runs.push(Run::new(method, seconds, outcome, reference));
    }
    let mut soft = SoftSolver::new(
        model,
        SoftSettings {
            beta: LARGE_BETA,
            method: Method::PolicyIteration,
            tolerance: 1e-9,
            ..Default::default()
        },
    )?;
    let method = "parasdm soft PI (beta=1e9)";
    let (seconds, solved) = best_of(repeats, || {
        soft.clear_warm_start();
        soft.solve().map(|_| ())
    });
    // the solver keeps the solution of its last run
    let kept = solved.and_then(|()| soft.solution());
    let outcome = kept
        .as_ref()
        .map(|sol| (sol.fixed_point.iterations, &sol.fixed_point.values[..]));
    runs.push(Run::new(method, seconds, outcome, reference));
    Ok(runs)
}

/// The runs as recorded in the header (and printed by the timing-only mode).
fn runs_json(runs: &[Run]) -> serde_json::Value {
    serde_json::Value::Array(
        runs.iter()
            .map(|r| {
                serde_json::json!({
                    "method": r.method,
                    "seconds": r.seconds,
                    "iterations": r.iterations,
                    "max_abs_diff": if r.error.is_some() { None } else { Some(r.max_abs_diff) },
                    "error": r.error,
                })
            })
            .collect(),
    )
}

/// Re-times parasdm on the model with `n` states exported to `dir` (its reference values
/// read back from there) and prints the runs as one JSON line.
fn retime(n: usize, dir: &Path, repeats: usize) -> Result<(), Box<dyn std::error::Error>> {
    let bytes = std::fs::read(dir.join("v_ref.f64"))
        .map_err(|e| format!("{}: {e} (export first)", dir.join("v_ref.f64").display()))?;
    let reference: Vec<f64> = bytes
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
        .collect();
    if reference.len() != n {
        return Err(format!(
            "{} holds {} values, not {n}",
            dir.display(),
            reference.len()
        )
        .into());
    }
    let runs = timed_runs(&benchmark_model(n), &reference, repeats)?;
    println!(
        "{}",
        serde_json::json!({ "states": n, "parasdm": runs_json(&runs) })
    );
    Ok(())
}

/// Draws, solves and exports the model with `n` states; returns parasdm's timed runs, each
/// the best of `repeats`.
fn export(n: usize, dir: &Path, repeats: usize) -> Result<Vec<Run>, Box<dyn std::error::Error>> {
    let model = benchmark_model(n);
    let spec = *model.spec();
    let t = Instant::now();
    let compiled = CompiledModel::new(&model)?;
    let compile_seconds = t.elapsed().as_secs_f64();
    // the reference: policy iteration to a Bellman residual of 1e-12 (values within 2e-11)
    let reference = solve_hard(
        &compiled,
        &HardSettings {
            tolerance: 1e-12,
            ..Default::default()
        },
    )?
    .evaluation
    .values;
    let runs = timed_runs(&model, &reference, repeats)?;

    // the state-action rows, terminal states as zero-reward self-loops under every action
    let actions = model.spec().actions;
    let (mut s_idx, mut a_idx, mut ptr) = (Vec::new(), Vec::new(), vec![0u64]);
    let (mut succ, mut prob, mut reward) = (Vec::new(), Vec::new(), Vec::new());
    for s in 0..n {
        if compiled.is_terminal(s) {
            for a in 0..actions {
                s_idx.push(s as u32);
                a_idx.push(a as u32);
                succ.push(s as u32);
                prob.push(1.0f64);
                reward.push(0.0f64);
                ptr.push(succ.len() as u64);
            }
            continue;
        }
        for r in compiled.rows(s) {
            s_idx.push(s as u32);
            a_idx.push(compiled.row_action(r) as u32);
            for k in compiled.entries(r) {
                succ.push(compiled.successor(k) as u32);
                prob.push(compiled.probability(k));
            }
            reward.push(-compiled.row_cost(r));
            ptr.push(succ.len() as u64);
        }
    }
    std::fs::create_dir_all(dir)?;
    write_raw(dir, "s.u32", &s_idx, |x| x.to_le_bytes().to_vec())?;
    write_raw(dir, "a.u32", &a_idx, |x| x.to_le_bytes().to_vec())?;
    write_raw(dir, "ptr.u64", &ptr, |x| x.to_le_bytes().to_vec())?;
    write_raw(dir, "succ.u32", &succ, |x| x.to_le_bytes().to_vec())?;
    write_raw(dir, "prob.f64", &prob, |x| x.to_le_bytes().to_vec())?;
    write_raw(dir, "reward.f64", &reward, |x| x.to_le_bytes().to_vec())?;
    write_raw(dir, "v_ref.f64", &reference, |x| x.to_le_bytes().to_vec())?;
    let header = serde_json::json!({
        "states": n,
        "actions": actions,
        "rows": s_idx.len(),
        "entries": succ.len(),
        "discount": spec.discount,
        "seed": spec.seed,
        "compile_seconds": compile_seconds,
        "parasdm": runs_json(&runs),
    });
    std::fs::write(
        dir.join("header.json"),
        serde_json::to_string_pretty(&header)?,
    )?;
    Ok(runs)
}

/// Exports the sizes in `PARASDM_EXPORT_SIZES` and prints parasdm's timings.
pub fn main() -> Result<(), Box<dyn std::error::Error>> {
    let sizes: Vec<usize> = std::env::var("PARASDM_EXPORT_SIZES")
        .unwrap_or_else(|_| "1000".into())
        .split(',')
        .map(|s| s.trim().parse())
        .collect::<Result<_, _>>()?;
    let given = std::env::var_os("PARASDM_EXPORT_DIR").map(PathBuf::from);
    let temporary = given.is_none();
    let keep_going = std::env::var_os("PARASDM_EXPORT_KEEP_GOING").is_some();
    let repeats = match std::env::var("PARASDM_EXPORT_REPEATS") {
        Ok(r) => r
            .parse::<usize>()
            .map_err(|e| format!("PARASDM_EXPORT_REPEATS={r:?}: {e}"))?,
        Err(_) => 1,
    };
    let root = given.unwrap_or_else(|| {
        std::env::temp_dir().join(format!("parasdm-export-{}", std::process::id()))
    });
    if std::env::var_os("PARASDM_EXPORT_RETIME").is_some() {
        for n in sizes {
            retime(n, &root.join(format!("n{n}")), repeats)?;
        }
        return Ok(());
    }
    println!(
        "{:>9}  {:<28} {:>10} {:>6} {:>12}",
        "states", "method", "seconds", "iters", "max|V-Vref|"
    );
    for n in sizes {
        let dir = root.join(format!("n{n}"));
        let runs = export(n, &dir, repeats)?;
        for r in &runs {
            match &r.error {
                None => println!(
                    "{n:>9}  {:<28} {:>10.4} {:>6} {:>12.2e}",
                    r.method, r.seconds, r.iterations, r.max_abs_diff
                ),
                Some(e) => println!("{n:>9}  {:<28} {:>10.4} failed: {e}", r.method, r.seconds),
            }
        }
        // a run that fails or disagrees with the reference is an error, unless the caller
        // (the bench script) asked to record it and go on
        for r in &runs {
            if r.error.is_some() || !(r.max_abs_diff <= 1e-6) {
                let message = format!(
                    "{} at {n} states failed or is {} off the reference",
                    r.method, r.max_abs_diff
                );
                if keep_going {
                    println!("warning: {message}");
                } else {
                    return Err(message.into());
                }
            }
        }
        println!("{n:>9}  exported to {}", dir.display());
    }
    if temporary {
        std::fs::remove_dir_all(&root)?;
    }
    Ok(())
}
