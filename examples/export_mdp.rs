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
//! * `terminal.u32`: the terminal states;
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
//! With `PARASDM_EXPORT_MODELS` (model files, comma separated) the given files are exported
//! instead, each at its initial parameters into `PARASDM_EXPORT_DIR/model{i}/` (the header
//! adds the state and action names), and the export is read back as a round trip: the arrays
//! become the tabular file `roundtrip.json` (constant probabilities, each row's expected
//! cost as a constant), which is loaded and compiled again and must give the same arrays
//! (rewards to 1e-12 relative) and the same hard values (to 1e-9); the load, export and
//! re-import times are printed. Policy constraints (capacities) and what the probabilities and
//! costs depended on are not part of the array form, so they are not exported.
//!
//! A parasdm method that fails or misses the reference by more than 1e-6 makes the program
//! fail, unless `PARASDM_EXPORT_KEEP_GOING` is set (the bench script sets it, and reports the
//! failure in its table).
//!
//! Run: `cargo run --release --example export_mdp` (the bench script sets the env vars).
// `!(x <= y)` is used on purpose (as in the crate): it is also true when x is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use parasdm::format::{ActionSpec, CostTerm, ModelFile, StateSpec, TabularModel, TransitionSpec};
use parasdm::hard::HardMethod;
use parasdm::models::random::{RandomModel, RandomModelSpec};
use parasdm::soft::Method;
use parasdm::{solve_hard, CompiledModel, HardSettings, HardSolver, SoftSettings, SoftSolver};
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

/// Writes `data` as the raw little-endian array `dir/name`, each value encoded by `to_le`.
fn write_raw<T: Copy, const N: usize>(
    dir: &Path,
    name: &str,
    data: &[T],
    to_le: fn(T) -> [u8; N],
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
    let hard = |method, parallel| {
        HardSettings::default()
            .method(method)
            .parallel(parallel)
            .tolerance(1e-9)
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
        solver.set_settings(settings)?;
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
        LARGE_BETA,
        SoftSettings::default()
            .method(Method::PolicyIteration)
            .tolerance(1e-9),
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
    let reference = read_raw(dir, "v_ref.f64", f64::from_le_bytes)
        .map_err(|e| format!("{}: {e} (export first)", dir.join("v_ref.f64").display()))?;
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

/// An MDP in the peers' array form: the state-action rows, terminal states as zero-reward
/// self-loops under every action (see the module documentation for the files).
#[derive(Debug, PartialEq)]
struct Exported {
    states: usize,
    actions: usize,
    discount: f64,
    s_idx: Vec<u32>,
    a_idx: Vec<u32>,
    ptr: Vec<u64>,
    succ: Vec<u32>,
    prob: Vec<f64>,
    reward: Vec<f64>,
    terminal: Vec<u32>,
}

impl Exported {
    /// The rows of `compiled` at its current parameters.
    fn from_compiled(compiled: &CompiledModel) -> Self {
        let (n, actions) = (compiled.num_states(), compiled.num_actions());
        let mut e = Exported {
            states: n,
            actions,
            discount: compiled.gamma(),
            s_idx: Vec::new(),
            a_idx: Vec::new(),
            ptr: vec![0],
            succ: Vec::new(),
            prob: Vec::new(),
            reward: Vec::new(),
            terminal: Vec::new(),
        };
        for s in 0..n {
            if compiled.is_terminal(s) {
                e.terminal.push(s as u32);
                for a in 0..actions {
                    e.s_idx.push(s as u32);
                    e.a_idx.push(a as u32);
                    e.succ.push(s as u32);
                    e.prob.push(1.0);
                    e.reward.push(0.0);
                    e.ptr.push(e.succ.len() as u64);
                }
                continue;
            }
            for r in compiled.rows(s) {
                e.s_idx.push(s as u32);
                e.a_idx.push(compiled.row_action(r) as u32);
                for k in compiled.entries(r) {
                    e.succ.push(compiled.successor(k) as u32);
                    e.prob.push(compiled.probability(k));
                }
                e.reward.push(-compiled.row_cost(r));
                e.ptr.push(e.succ.len() as u64);
            }
        }
        e
    }

    /// Writes the arrays into `dir` (`header` gets the sizes and is written by the caller).
    fn write(&self, dir: &Path, reference: &[f64]) -> std::io::Result<()> {
        std::fs::create_dir_all(dir)?;
        write_raw(dir, "s.u32", &self.s_idx, u32::to_le_bytes)?;
        write_raw(dir, "a.u32", &self.a_idx, u32::to_le_bytes)?;
        write_raw(dir, "ptr.u64", &self.ptr, u64::to_le_bytes)?;
        write_raw(dir, "succ.u32", &self.succ, u32::to_le_bytes)?;
        write_raw(dir, "prob.f64", &self.prob, f64::to_le_bytes)?;
        write_raw(dir, "reward.f64", &self.reward, f64::to_le_bytes)?;
        write_raw(dir, "terminal.u32", &self.terminal, u32::to_le_bytes)?;
        write_raw(dir, "v_ref.f64", reference, f64::to_le_bytes)
    }

    /// Reads back the arrays [`Exported::write`] wrote into `dir` (sizes from `header.json`).
    fn read(dir: &Path) -> Result<Self, Box<dyn std::error::Error>> {
        let header: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("header.json"))?)?;
        let field = |name: &str| {
            header[name]
                .as_f64()
                .ok_or_else(|| format!("{}: no number {name:?}", dir.display()))
        };
        Ok(Exported {
            states: field("states")? as usize,
            actions: field("actions")? as usize,
            discount: field("discount")?,
            s_idx: read_raw(dir, "s.u32", u32::from_le_bytes)?,
            a_idx: read_raw(dir, "a.u32", u32::from_le_bytes)?,
            ptr: read_raw(dir, "ptr.u64", u64::from_le_bytes)?,
            succ: read_raw(dir, "succ.u32", u32::from_le_bytes)?,
            prob: read_raw(dir, "prob.f64", f64::from_le_bytes)?,
            reward: read_raw(dir, "reward.f64", f64::from_le_bytes)?,
            terminal: read_raw(dir, "terminal.u32", u32::from_le_bytes)?,
        })
    }

    /// The arrays as a tabular model file: one transition row per exported non-terminal row,
    /// its successors with constant probabilities and the row's expected cost `-reward` as a
    /// constant (the values and the policy are those of the exported model; what the costs
    /// and probabilities depended on is not exported).
    fn to_tabular(&self, state_names: &[String], action_names: &[String]) -> TabularModel {
        let mut file = TabularModel::new(self.discount);
        file.states = state_names.iter().map(StateSpec::new).collect();
        for &s in &self.terminal {
            file.states[s as usize].terminal = true;
        }
        file.actions = action_names.iter().map(ActionSpec::new).collect();
        for (r, (&s, &a)) in self.s_idx.iter().zip(&self.a_idx).enumerate() {
            if file.states[s as usize].terminal {
                continue;
            }
            let (lo, hi) = (self.ptr[r] as usize, self.ptr[r + 1] as usize);
            let to: Vec<(&str, f64)> = (lo..hi)
                .map(|k| (state_names[self.succ[k] as usize].as_str(), self.prob[k]))
                .collect();
            file.transitions.push(TransitionSpec::new(
                &state_names[s as usize],
                &action_names[a as usize],
                &to,
                vec![CostTerm::Constant(-self.reward[r])],
            ));
        }
        file
    }

    /// The header of an export: sizes, file names and what the caller adds in `extra`.
    fn header(&self, extra: serde_json::Value) -> serde_json::Value {
        let mut header = serde_json::json!({
            "states": self.states,
            "actions": self.actions,
            "rows": self.s_idx.len(),
            "entries": self.succ.len(),
            "discount": self.discount,
        });
        if let (Some(h), Some(x)) = (header.as_object_mut(), extra.as_object()) {
            h.extend(x.clone());
        }
        header
    }
}

/// Reads the raw little-endian array `dir/name` of `N`-byte values, decoded by `from_le`.
fn read_raw<T, const N: usize>(
    dir: &Path,
    name: &str,
    from_le: fn([u8; N]) -> T,
) -> std::io::Result<Vec<T>> {
    let bytes = std::fs::read(dir.join(name))?;
    Ok(bytes
        .chunks_exact(N)
        .map(|b| from_le(b.try_into().expect("chunks of N bytes")))
        .collect())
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
    let reference = solve_hard(&compiled, &HardSettings::default().tolerance(1e-12))?
        .evaluation
        .values;
    let runs = timed_runs(&model, &reference, repeats)?;
    let exported = Exported::from_compiled(&compiled);
    exported.write(dir, &reference)?;
    let header = exported.header(serde_json::json!({
        "seed": spec.seed,
        "compile_seconds": compile_seconds,
        "parasdm": runs_json(&runs),
    }));
    std::fs::write(
        dir.join("header.json"),
        serde_json::to_string_pretty(&header)?,
    )?;
    Ok(runs)
}

/// What exporting a model file and reading it back took, and how close the round trip came.
pub struct RoundTrip {
    pub states: usize,
    pub rows: usize,
    pub load_seconds: f64,
    pub export_seconds: f64,
    pub reimport_seconds: f64,
    pub max_abs_diff: f64,
}

/// Exports the model file `path` at its initial parameters into `dir`, reads the arrays back,
/// writes them as the tabular file `dir/roundtrip.json`, loads that file and checks that it
/// compiles to the same arrays (rewards to 1e-12 relative) and the same hard values (1e-9).
pub fn round_trip(path: &Path, dir: &Path) -> Result<RoundTrip, Box<dyn std::error::Error>> {
    let t = Instant::now();
    let built = parasdm::format::load(path)?.build()?;
    let compiled = CompiledModel::new(built.as_sdm())?;
    let load_seconds = t.elapsed().as_secs_f64();
    let hard = HardSettings::default().tolerance(1e-12);
    let reference = solve_hard(&compiled, &hard)?.evaluation.values;

    let t = Instant::now();
    let exported = Exported::from_compiled(&compiled);
    exported.write(dir, &reference)?;
    let state_names: Vec<String> = (0..compiled.num_states())
        .map(|s| built.state_name(s).to_string())
        .collect();
    let action_names: Vec<String> = (0..compiled.num_actions())
        .map(|a| built.action_name(a).to_string())
        .collect();
    let header = exported.header(serde_json::json!({
        "source": path.display().to_string(),
        "state_names": state_names,
        "action_names": action_names,
    }));
    std::fs::write(dir.join("header.json"), serde_json::to_string(&header)?)?;
    let export_seconds = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let read = Exported::read(dir)?;
    let file = read.to_tabular(&state_names, &action_names);
    let copy = dir.join("roundtrip.json");
    std::fs::write(&copy, ModelFile::from(file).to_json())?;
    let rebuilt = parasdm::format::load(&copy)?.build()?;
    let recompiled = CompiledModel::new(rebuilt.as_sdm())?;
    let reimport_seconds = t.elapsed().as_secs_f64();

    let again = Exported::from_compiled(&recompiled);
    let same_rows = (again.s_idx == exported.s_idx)
        && (again.a_idx == exported.a_idx)
        && (again.ptr == exported.ptr)
        && (again.succ == exported.succ)
        && (again.prob == exported.prob)
        && (again.terminal == exported.terminal);
    let reward_gap = again
        .reward
        .iter()
        .zip(&exported.reward)
        .map(|(x, y)| (x - y).abs() / y.abs().max(1.0))
        .fold(0.0, f64::max);
    if !same_rows || !(reward_gap <= 1e-12) {
        return Err(format!(
            "{}: the round trip changed the model (same rows: {same_rows}, reward gap {reward_gap:.1e})",
            path.display()
        )
        .into());
    }
    let values = solve_hard(&recompiled, &hard)?.evaluation.values;
    let max_abs_diff = max_abs_diff(&values, &reference);
    if !(max_abs_diff <= 1e-9) {
        return Err(format!(
            "{}: the round trip's values are {max_abs_diff:.1e} off",
            path.display()
        )
        .into());
    }
    Ok(RoundTrip {
        states: compiled.num_states(),
        rows: exported.s_idx.len(),
        load_seconds,
        export_seconds,
        reimport_seconds,
        max_abs_diff,
    })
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
    if let Ok(models) = std::env::var("PARASDM_EXPORT_MODELS") {
        println!(
            "{:>9} {:>9} {:>8} {:>8} {:>9} {:>11}  file",
            "states", "rows", "load s", "export s", "reimport s", "max|ΔV|"
        );
        for (i, path) in models.split(',').map(str::trim).enumerate() {
            let dir = root.join(format!("model{i}"));
            let r = round_trip(Path::new(path), &dir)?;
            println!(
                "{:>9} {:>9} {:>8.3} {:>8.3} {:>9.3} {:>11.1e}  {path} -> {}",
                r.states,
                r.rows,
                r.load_seconds,
                r.export_seconds,
                r.reimport_seconds,
                r.max_abs_diff,
                dir.display()
            );
        }
        if temporary {
            std::fs::remove_dir_all(&root)?;
        }
        return Ok(());
    }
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
