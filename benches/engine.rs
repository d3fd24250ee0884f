//! Benchmark harness of the engine: prints markdown tables.
//!
//! ```text
//! cargo bench --bench engine                      # every section, default sizes
//! cargo bench --bench engine -- sweep parallel    # some sections
//! cargo bench --bench engine -- sweep --sizes=1e4 # a quick run
//! cargo bench --bench engine -- --quick           # small sizes everywhere
//! ```
//!
//! Sections: `sweep` (ns per transition entry of one soft backup, against a plain loop over
//! the same flat arrays), `solve` (value vs policy iteration to residual 1e-9), `gradient`
//! (adjoint vs per-parameter gradient), `parallel` (rayon vs serial sweep over sizes),
//! `hessian` (one Hessian-vector product and the dense 40 × 40 block against one gradient on
//! the 1,000-user, 20-UAV network), `growth` (hard policy iteration on both cores from 10⁴ to
//! 10⁷ states: time per transition entry and peak memory; not in the default set), `route`
//! (hard and soft policy iteration on random models, one giant component, with the route
//! `Decomposition::Auto` takes against the whole-model route forced; not in the default set).
//! `--sizes=a,b,…` replaces the state counts of `sweep`, `solve`, `parallel`, `growth` and
//! `route`, `peers`;
//! `peers` (hard policy iteration on the peer comparison's instance, `bench/`: seed
//! `2024 + states`, default 10⁵ states; cold solves in one reused `HardSolver`, on both cores
//! and on one, best and median of `--repeats=N`, default 20; not in the default set);
//! `--components=a,b,…` the parameter counts of `gradient`. The environment variable
//! `PARASDM_BENCH_ARGS` is read as extra arguments. Every figure is the median of repeated runs.

#[path = "common/memory.rs"]
mod memory;

use memory::peak_memory_mb;
use parasdm::hard::HardMethod;
use parasdm::models::random::{RandomModel, RandomModelSpec};
use parasdm::models::uav::UavScenario;
use parasdm::soft::{LinearSolver, Method};
use parasdm::{
    CostGradient, Decomposition, HardSettings, HardSolver, ParaSdm, Parameters, Role, SoftSettings,
    SoftSolver,
};
use std::hint::black_box;
use std::time::{Duration, Instant};

/// Inverse temperature of every benchmark.
const BETA: f64 = 10.0;
/// Target wall time of one timed batch of sweeps.
const BATCH: Duration = Duration::from_millis(40);

struct Options {
    sections: Vec<String>,
    sizes: Option<Vec<usize>>,
    components: Option<Vec<usize>>,
    repeats: Option<usize>,
    quick: bool,
}

fn parse_list(value: &str) -> Vec<usize> {
    value
        .split(',')
        .map(|x| {
            x.trim()
                .parse::<f64>()
                .unwrap_or_else(|_| panic!("not a number: {x}")) as usize
        })
        .collect()
}

fn options() -> Options {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    if let Ok(extra) = std::env::var("PARASDM_BENCH_ARGS") {
        args.extend(extra.split_whitespace().map(String::from));
    }
    let mut o = Options {
        sections: Vec::new(),
        sizes: None,
        components: None,
        repeats: None,
        quick: false,
    };
    for a in args {
        if let Some(v) = a.strip_prefix("--sizes=") {
            o.sizes = Some(parse_list(v));
        } else if let Some(v) = a.strip_prefix("--components=") {
            o.components = Some(parse_list(v));
        } else if let Some(v) = a.strip_prefix("--repeats=") {
            o.repeats = parse_list(v).first().copied();
        } else if a == "--quick" {
            o.quick = true;
        } else if a.starts_with('-') {
            // cargo passes `--bench`; ignore other flags
        } else if [
            "sweep", "solve", "gradient", "parallel", "hessian", "growth", "route", "peers",
        ]
        .contains(&a.as_str())
        {
            o.sections.push(a);
        } else {
            panic!(
                "unknown section {a:?} (sweep, solve, gradient, parallel, hessian, growth, route, peers)"
            );
        }
    }
    if o.sections.is_empty() {
        o.sections = ["sweep", "parallel", "solve", "gradient", "hessian"]
            .map(String::from)
            .to_vec();
    }
    o
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    if n % 2 == 1 {
        xs[n / 2]
    } else {
        0.5 * (xs[n / 2 - 1] + xs[n / 2])
    }
}

/// Median seconds per call of each of `fs`, over `reps` rounds; a round times one batch of
/// calls (lasting about [`BATCH`]) of every function in turn, so that load from other
/// processes hits all of them alike.
fn time_per_call(reps: usize, fs: &mut [&mut dyn FnMut()]) -> Vec<f64> {
    let batches: Vec<usize> = fs
        .iter_mut()
        .map(|f| {
            f(); // warm up caches and lazily built state
            let start = Instant::now();
            f();
            let once = start.elapsed().as_secs_f64().max(1e-9);
            ((BATCH.as_secs_f64() / once).ceil() as usize).max(1)
        })
        .collect();
    let mut samples = vec![Vec::with_capacity(reps); fs.len()];
    for _ in 0..reps {
        for ((f, &batch), out) in fs.iter_mut().zip(&batches).zip(&mut samples) {
            let start = Instant::now();
            for _ in 0..batch {
                f();
            }
            out.push(start.elapsed().as_secs_f64() / batch as f64);
        }
    }
    samples.into_iter().map(median).collect()
}

/// Median seconds of `reps` runs of `f` (which may be expensive), with its last result.
fn time_runs<T>(reps: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut samples = Vec::with_capacity(reps);
    let mut last = None;
    for _ in 0..reps.max(1) {
        let start = Instant::now();
        let out = black_box(f());
        samples.push(start.elapsed().as_secs_f64());
        last = Some(out);
    }
    (median(samples), last.expect("at least one run"))
}

/// The random sparse model of every section: 4 of 4 actions per state, 4 successors per row.
fn random_model(states: usize, discount: f64, terminal_states: usize) -> RandomModel {
    RandomModel::new(random_spec(states, discount, terminal_states))
}

/// The specification of [`random_model`].
fn random_spec(states: usize, discount: f64, terminal_states: usize) -> RandomModelSpec {
    RandomModelSpec {
        states,
        actions_per_state: 4,
        actions: 4,
        successors_per_row: 4,
        terminal_states,
        discount,
        distance_weight: 0.1,
        seed: 2026,
    }
}

fn settings(method: Method, parallel: bool) -> SoftSettings {
    SoftSettings::default()
        .tolerance(1e-9)
        .max_iterations(1_000_000)
        .method(method)
        .linear_solver(LinearSolver::Auto)
        .parallel(parallel)
}

/// The compiled model's arrays, copied through its public accessors, for the baseline.
struct Flat {
    state_rows: Vec<u32>,
    row_entries: Vec<u32>,
    succ: Vec<u32>,
    prob: Vec<f64>,
    row_cost: Vec<f64>,
    row_plogp: Vec<f64>,
}

impl Flat {
    fn of(m: &parasdm::CompiledModel) -> Self {
        let mut state_rows = vec![0u32];
        let mut row_entries = vec![0u32];
        let (mut succ, mut prob, mut row_cost, mut row_plogp) = (vec![], vec![], vec![], vec![]);
        for s in 0..m.num_states() {
            for r in m.rows(s) {
                for k in m.entries(r) {
                    succ.push(m.successor(k) as u32);
                    prob.push(m.probability(k));
                }
                row_entries.push(succ.len() as u32);
                row_cost.push(m.row_cost(r));
                row_plogp.push(m.row_plogp(r));
            }
            state_rows.push(row_cost.len() as u32);
        }
        Self {
            state_rows,
            row_entries,
            succ,
            prob,
            row_cost,
            row_plogp,
        }
    }

    /// The plain single-threaded soft backup (libm `exp`/`ln`, bounds-checked indexing):
    /// the baseline every sweep figure is compared with. Returns `‖T(v) - v‖_∞`.
    fn soft_sweep(&self, gamma: f64, v: &[f64], tv: &mut [f64], lambda: &mut [f64]) -> f64 {
        let (gob, bog) = (gamma / BETA, BETA / gamma);
        let mut residual = 0.0f64;
        for s in 0..v.len() {
            let (r0, r1) = (self.state_rows[s] as usize, self.state_rows[s + 1] as usize);
            if r0 == r1 {
                tv[s] = 0.0;
                continue;
            }
            let mut m = f64::INFINITY;
            for (r, out) in (r0..r1).zip(&mut lambda[r0..r1]) {
                let mut acc = 0.0;
                for k in self.row_entries[r] as usize..self.row_entries[r + 1] as usize {
                    acc += self.prob[k] * v[self.succ[k] as usize];
                }
                let q = self.row_cost[r] + gob * self.row_plogp[r] + gamma * acc;
                *out = q;
                m = m.min(q);
            }
            let mut z = 0.0;
            for &q in &lambda[r0..r1] {
                z += (-bog * (q - m)).exp();
            }
            tv[s] = m - gob * z.ln();
            residual = residual.max((tv[s] - v[s]).abs());
        }
        residual
    }
}

fn machine() {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|x| x.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "machine: {cpu}, {cores} hardware threads, rayon pool of {} threads; β = {BETA}",
        rayon::current_num_threads()
    );
    load_average("at start");
}

/// Prints the 1-minute load average: other processes on the machine skew every figure, the
/// parallel ones most.
fn load_average(when: &str) {
    if let Some(load) = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|t| t.split_whitespace().next().map(String::from))
    {
        println!("load average {when}: {load}");
    }
}

/// One sweep figure: entries, ns/entry of (plain, serial, parallel), and the largest
/// relative difference of one engine backup from the plain loop's.
fn sweep_figures(states: usize, reps: usize) -> (usize, [f64; 3], f64) {
    let model = random_model(states, 0.95, 1);
    let mut serial =
        SoftSolver::new(&model, BETA, settings(Method::ValueIteration, false)).unwrap();
    let flat = Flat::of(serial.model());
    let (n, rows, entries) = (states, flat.row_cost.len(), flat.succ.len());
    let gamma = model.discount();

    // agreement: one engine backup T(v) (a value-iteration solve with a tolerance it meets
    // at once) against the plain loop's, at the plain loop's iterate after 5 sweeps
    let (mut v, mut tv, mut lambda) = (vec![0.0; n], vec![0.0; n], vec![0.0; rows]);
    for _ in 0..5 {
        flat.soft_sweep(gamma, &v, &mut tv, &mut lambda);
        std::mem::swap(&mut v, &mut tv);
    }
    flat.soft_sweep(gamma, &v, &mut tv, &mut lambda);
    let mut probe = SoftSolver::new(
        &model,
        BETA,
        settings(Method::ValueIteration, true).tolerance(1e300),
    )
    .unwrap();
    probe.set_warm_start(&v).unwrap();
    let engine_tv = probe.solve().unwrap().fixed_point.values.clone();
    drop(probe);
    let diff = engine_tv
        .iter()
        .zip(&tv)
        .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
        .fold(0.0, f64::max);

    let per_entry = |secs: f64| secs * 1e9 / entries as f64;
    let mut par = SoftSolver::new(&model, BETA, settings(Method::ValueIteration, true)).unwrap();
    let t = time_per_call(
        reps,
        &mut [
            &mut || {
                black_box(flat.soft_sweep(gamma, &v, &mut tv, &mut lambda));
                std::mem::swap(&mut v, &mut tv);
            },
            &mut || {
                black_box(serial.sweep_once());
            },
            &mut || {
                black_box(par.sweep_once());
            },
        ],
    );
    let [plain, ser, par_ns] = [t[0], t[1], t[2]].map(per_entry);
    (entries, [plain, ser, par_ns], diff)
}

fn sweep_section(o: &Options) {
    let sizes = o.sizes.clone().unwrap_or(if o.quick {
        vec![10_000, 100_000]
    } else {
        vec![10_000, 100_000, 1_000_000]
    });
    println!("\n### Soft Bellman sweep (4 actions × 4 successors per state, γ = 0.95)\n");
    println!("ns per transition entry, median of 7 interleaved batches; *plain* is a single-threaded loop over the");
    println!("same flat arrays with libm `exp` (built in this run); ratios are plain / engine.\n");
    println!("| states | entries | plain ns/entry | engine 1 thread | engine parallel | plain/1-thread | plain/parallel | max rel. ΔT(V) |");
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|");
    for &n in &sizes {
        let (entries, [plain, ser, par], diff) = sweep_figures(n, 7);
        println!(
            "| {n} | {entries} | {plain:.2} | {ser:.2} | {par:.2} | {:.2}× | {:.2}× | {diff:.1e} |",
            plain / ser,
            plain / par
        );
    }
}

fn parallel_section(o: &Options) {
    let sizes = o.sizes.clone().unwrap_or(if o.quick {
        vec![1_000, 4_000, 16_000]
    } else {
        vec![500, 1_000, 2_000, 4_000, 8_000, 16_000, 64_000, 256_000]
    });
    println!("\n### Rayon: parallel vs serial sweep\n");
    println!("Same model family (γ = 0.95); median of 9 interleaved batches.\n");
    println!("| states | serial µs/sweep | parallel µs/sweep | speed-up |");
    println!("|---:|---:|---:|---:|");
    for &n in &sizes {
        let model = random_model(n, 0.95, 1);
        let mut serial =
            SoftSolver::new(&model, BETA, settings(Method::ValueIteration, false)).unwrap();
        let mut parallel =
            SoftSolver::new(&model, BETA, settings(Method::ValueIteration, true)).unwrap();
        let t = time_per_call(
            9,
            &mut [
                &mut || {
                    black_box(serial.sweep_once());
                },
                &mut || {
                    black_box(parallel.sweep_once());
                },
            ],
        );
        let (ser, par) = (t[0], t[1]);
        println!(
            "| {n} | {:.1} | {:.1} | {:.2}× |",
            ser * 1e6,
            par * 1e6,
            ser / par
        );
    }
}

fn solve_section(o: &Options) {
    let sizes = o.sizes.clone().unwrap_or(if o.quick {
        vec![1_000]
    } else {
        vec![1_000, 10_000, 100_000]
    });
    println!("\n### Value vs policy iteration to residual 1e-9 (β = {BETA}, from V = 0)\n");
    println!(
        "Stopping rule of `SoftSolver`: `‖T(V) - V‖_∞ ≤ 1e-9 · max(1, ‖T(V)‖_∞)`; both on both"
    );
    println!("cores. Times include compiling the policy-evaluation pattern (and, for LU, its");
    println!("symbolic factorization); median of 3 runs (1 for value iteration above 10⁴ states).");
    println!("With 0 terminal states nothing is absorbed and value iteration contracts at rate γ;");
    println!("with 1, probability leaks into the terminal state and it contracts faster.\n");
    println!("| states | terminal states | γ | VI sweeps | VI time | PI steps (sweeps, Krylov its) | PI time | linear solver (Auto) | speed-up VI/PI | PI time, Krylov forced | PI time, whole model forced (Auto / forced) | max abs ΔV |");
    println!("|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|");
    for &n in &sizes {
        for terminal in [1, 0] {
            for gamma in [0.95, 0.99] {
                solve_row(n, terminal, gamma);
            }
        }
    }
}

fn solve_row(n: usize, terminal: usize, gamma: f64) {
    let model = random_model(n, gamma, terminal);
    let reps = if n > 10_000 { 1 } else { 3 };
    let (t_vi, vi) = time_runs(reps, || {
        let mut solver =
            SoftSolver::new(&model, BETA, settings(Method::ValueIteration, true)).unwrap();
        solver.solve().unwrap();
        solver.into_solution().unwrap()
    });
    let (t_pi, pi) = time_runs(3, || {
        let mut solver =
            SoftSolver::new(&model, BETA, settings(Method::PolicyIteration, true)).unwrap();
        solver.solve().unwrap();
        solver.into_solution().unwrap()
    });
    // the same with Krylov forced: no fill analysis (the rest of the difference is noise)
    let (t_krylov, _) = time_runs(3, || {
        let forced = (settings(Method::PolicyIteration, true)).linear_solver(LinearSolver::Krylov);
        let mut solver = SoftSolver::new(&model, BETA, forced).unwrap();
        solver.solve().unwrap();
        solver.into_solution().unwrap()
    });
    // the whole-model route forced: no decomposition into components (Auto computes it once
    // per compiled model and, for one giant component, keeps the whole model)
    let (t_whole, _) = time_runs(3, || {
        let forced =
            settings(Method::PolicyIteration, true).decomposition(Decomposition::WholeModel);
        let mut solver = SoftSolver::new(&model, BETA, forced).unwrap();
        solver.solve().unwrap();
        solver.into_solution().unwrap()
    });
    let dv = max_abs_difference(&vi.fixed_point.values, &pi.fixed_point.values);
    let choice = pi
        .linear_solver
        .expect("policy iteration solves linear systems");
    let fill = choice
        .predicted_fill
        .map_or(String::new(), |f| format!(", predicted fill {f:.1}×"));
    println!(
        "| {n} | {terminal} | {gamma} | {} | {:.3} s | {} ({}, {}) | {:.3} s | {:?}{fill} | {:.1}× | {t_krylov:.3} s | {t_whole:.3} s ({:.3}) | {dv:.1e} |",
        vi.fixed_point.iterations,
        t_vi,
        pi.fixed_point.iterations,
        pi.sweeps,
        pi.linear_iterations,
        t_pi,
        choice.solver,
        t_vi / t_pi,
        t_pi / t_whole
    );
}

/// A random sparse model whose only parameters are `components` scalar action parameters
/// `θ_a`: `c(s,a,s') = c_random(s,a,s') + θ_a²`, so `∂c/∂θ_a = 2θ_a`. Each state admits 4 of
/// the `components` actions; the structure (states, rows, entries) does not depend on the
/// number of components.
struct ActionKnobs {
    inner: RandomModel,
    inner_params: Parameters,
    params: Parameters,
}

impl ActionKnobs {
    fn new(states: usize, components: usize) -> Self {
        let inner = RandomModel::new(RandomModelSpec {
            states,
            actions_per_state: 4,
            actions: components.max(4),
            successors_per_row: 4,
            terminal_states: 1,
            discount: 0.95,
            distance_weight: 0.1,
            seed: 7,
        });
        let inner_params = inner.parameters();
        let mut params = Parameters::new(states, 0, components.max(4), 1);
        for a in 0..params.num_actions() {
            params.eta_mut(a)[0] = 0.1 + 0.4 * (a as f64 * 0.61).sin().abs();
            params.set_action_role(a, Role::Manipulable);
        }
        Self {
            inner,
            inner_params,
            params,
        }
    }
}

impl ParaSdm for ActionKnobs {
    fn num_states(&self) -> usize {
        self.inner.num_states()
    }
    fn num_actions(&self) -> usize {
        self.inner.num_actions()
    }
    fn discount(&self) -> f64 {
        self.inner.discount()
    }
    fn is_terminal(&self, s: usize) -> bool {
        self.inner.is_terminal(s)
    }
    fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
        self.inner.admissible_actions(s, out)
    }
    fn transitions(&self, s: usize, a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
        self.inner.transitions(s, a, &self.inner_params, out)
    }
    fn parameters(&self) -> Parameters {
        self.params.clone()
    }
    fn cost(&self, s: usize, a: usize, next: usize, p: &Parameters) -> f64 {
        self.inner.cost(s, a, next, &self.inner_params) + p.eta(a)[0].powi(2)
    }
    fn cost_gradient(&self, _s: usize, a: usize, _n: usize, p: &Parameters, g: &mut CostGradient) {
        g.add_eta(a, &[2.0 * p.eta(a)[0]]);
    }
}

fn gradient_section(o: &Options) {
    let components = o.components.clone().unwrap_or(if o.quick {
        vec![10, 100]
    } else {
        vec![10, 100, 1000]
    });
    let states = 2_000;
    println!("\n### Adjoint vs per-parameter gradient of 𝒱 ({states} states, γ = 0.95)\n");
    println!("Model: 4 admissible actions per state out of P, one scalar parameter per action");
    println!("(`c = c_random + θ_a²`); the structure is the same for every P. Median of 5 runs");
    println!(
        "(3 for the per-parameter route); both include assembling and factoring `I - γP_μ`.\n"
    );
    println!("| components P | linear solver | adjoint | per-parameter | per-parameter / adjoint | max rel. diff |");
    println!("|---:|---|---:|---:|---:|---:|");
    for &p in &components {
        let model = ActionKnobs::new(states, p);
        let mut solver =
            SoftSolver::new(&model, BETA, settings(Method::PolicyIteration, true)).unwrap();
        let sol = solver.solve().unwrap().clone();
        let (t_adj, adj) = time_runs(5, || solver.gradient().unwrap());
        let (t_per, per) = time_runs(3, || solver.gradient_per_parameter().unwrap());
        let scale = adj.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let diff = adj
            .iter()
            .zip(&per.gradient)
            .map(|(a, b)| (a - b).abs() / scale)
            .fold(0.0, f64::max);
        let choice = sol
            .linear_solver
            .expect("policy iteration solves linear systems");
        println!(
            "| {} | {:?} | {:.2} ms | {:.2} ms | {:.1}× | {diff:.1e} |",
            adj.len(),
            choice.solver,
            t_adj * 1e3,
            t_per * 1e3,
            t_per / t_adj
        );
    }
}

fn hessian_section(o: &Options) {
    let scenario = UavScenario {
        users: 1000,
        uavs: 20,
        ..UavScenario::default()
    };
    let model = scenario.build().unwrap();
    let settings = SoftSettings::default();
    // three solvers of the same model (the Hessian operator borrows its solver), each solved
    // to the same fixed point
    let solver = || {
        let mut solver = SoftSolver::new(&model, BETA, settings).unwrap();
        solver.solve().unwrap();
        solver
    };
    let (mut gradient_solver, mut hessian_solver, mut one_off_solver) =
        (solver(), solver(), solver());
    let choice = gradient_solver
        .solution()
        .unwrap()
        .linear_solver
        .expect("policy iteration solves linear systems");
    let len = model.parameters().len();
    let direction: Vec<f64> = (0..len).map(|i| (0.37 * i as f64).sin()).collect();
    let reps = if o.quick { 5 } else { 15 };
    let mut hessian = hessian_solver.hessian().unwrap();
    let components = hessian.manipulable_components().len();
    let times = time_per_call(
        reps,
        &mut [
            &mut || {
                black_box(gradient_solver.gradient().unwrap());
            },
            &mut || {
                black_box(hessian.product(&direction).unwrap());
            },
            &mut || {
                black_box(one_off_solver.hessian_vector(&direction).unwrap());
            },
        ],
    );
    let (t_block, block) = time_runs(reps.min(7), || hessian.manipulable_block().unwrap());
    let [t_gradient, t_product, t_one_off] = [times[0], times[1], times[2]];
    println!(
        "\n### Hessian-vector products vs one gradient ({} users, {} UAVs, β = {BETA}, γ = 1)\n",
        scenario.users, scenario.uavs
    );
    println!(
        "{} states, {} transitions, θ of {len} components ({components} manipulable); linear \
         solver {:?}. `gradient` = `SoftSolver::gradient` (assembles and factors `I - γP_μ`, one \
         transposed solve); `product` = one `Hessian::product` re-using the operator's \
         factorisation; `one-off` = `SoftSolver::hessian_vector` (factorisation, occupancy and \
         one product); `dense H` = `Hessian::manipulable_block` ({components} products). Median \
         of {reps} rounds ({} for the block).\n",
        gradient_solver.model().num_states(),
        gradient_solver.model().num_entries(),
        choice.solver,
        reps.min(7)
    );
    println!("| route | time | / gradient |");
    println!("|---|---:|---:|");
    for (name, t) in [
        ("gradient", t_gradient),
        ("product", t_product),
        ("one-off product", t_one_off),
        ("dense H", t_block),
    ] {
        println!("| {name} | {:.3} ms | {:.2}× |", t * 1e3, t / t_gradient);
    }
    println!(
        "\nDense block: asymmetry {:.1e} before symmetrising, curvature {:?}.",
        block.asymmetry, block.route
    );
}

/// Hard policy iteration (both cores, tolerance 1e-9, from V = 0) on random models of
/// growing size: the peer comparison's shape, 4 of 4 actions per state, 4 successors per
/// row, γ = 0.95, one terminal state.
fn growth_section(o: &Options) {
    let sizes = o.sizes.clone().unwrap_or(if o.quick {
        vec![10_000, 100_000]
    } else {
        vec![10_000, 100_000, 1_000_000, 10_000_000]
    });
    println!("\n### Growth: hard policy iteration on both cores, random models\n");
    println!(
        "4 of 4 actions per state, 4 successors per row, γ = 0.95, one terminal state; \
         tolerance 1e-9 from V = 0 in one reused `HardSolver` (warm start cleared). The first \
         solve also pays the one-off analysis of the compiled model (its components, kept for \
         every later solve); later: median of 2 more solves (1 from 10⁷ states), the per-entry \
         figures from them. Peak memory: the process's resident peak after the size (sizes \
         run in increasing order).\n"
    );
    println!("| states | entries | build (s) | compile and set-up (s) | first solve (s) | PI steps | later solves (s) | ns / entry | ns / entry / step | peak MB |");
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for &n in &sizes {
        let start = Instant::now();
        let model = random_model(n, 0.95, 1);
        let build = start.elapsed().as_secs_f64();
        let settings = HardSettings::default()
            .method(HardMethod::PolicyIteration)
            .parallel(true)
            .tolerance(1e-9);
        let start = Instant::now();
        let mut solver = HardSolver::new(&model, settings).expect("a random model compiles");
        let compile = start.elapsed().as_secs_f64();
        let entries = solver.model().num_entries();
        let mut solve = || {
            solver.clear_warm_start();
            solver
                .solve()
                .expect("policy iteration converges")
                .iterations
        };
        let (first, _) = time_runs(1, &mut solve);
        let reps = if n >= 10_000_000 { 1 } else { 2 };
        let (seconds, steps) = time_runs(reps, &mut solve);
        let per_entry = seconds * 1e9 / entries as f64;
        println!(
            "| {n} | {entries} | {build:.2} | {compile:.2} | {first:.3} | {steps} | {seconds:.3} | {per_entry:.2} | {:.2} | {:.0} |",
            per_entry / steps.max(1) as f64,
            peak_memory_mb()
        );
    }
}

/// The CPU time of this process's threads so far (the first field of each thread's
/// `/proc/self/task/*/schedstat`, nanoseconds on a CPU), if the system reports it: unlike
/// the wall time it does not count the time another process held the cores.
fn cpu_seconds() -> Option<f64> {
    let mut total = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let stat = std::fs::read_to_string(task.ok()?.path().join("schedstat")).ok()?;
        total += stat.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(total as f64 * 1e-9)
}

/// Hard policy iteration on the peer comparison's model (`examples/export_mdp.rs`: seed
/// `2024 + states`, γ = 0.95, one terminal state) to a Bellman residual of 1e-9: cold solves
/// in one reused `HardSolver`, on both cores and on one, best and median of `--repeats`, and
/// the least CPU time of a solve (all threads, rayon's spinning included).
fn peers_section(o: &Options) {
    let sizes = o.sizes.clone().unwrap_or(vec![100_000]);
    let repeats = o.repeats.unwrap_or(if o.quick { 3 } else { 20 });
    println!("\n### Hard policy iteration on the peer comparison's model\n");
    println!(
        "γ = 0.95, one terminal state, seed 2024 + states; tolerance 1e-9 from V = 0 in one \
         reused `HardSolver` (warm start cleared); {repeats} solves per row.\n"
    );
    println!("| states | threads | best (s) | median (s) | least CPU time (s) | PI steps |");
    println!("|---:|---|---:|---:|---:|---:|");
    for &n in &sizes {
        let model = RandomModel::new(RandomModelSpec {
            seed: 2024 + n as u64,
            ..random_spec(n, 0.95, 1)
        });
        for parallel in [true, false] {
            let settings = HardSettings::default()
                .method(HardMethod::PolicyIteration)
                .parallel(parallel)
                .tolerance(1e-9);
            let mut solver = HardSolver::new(&model, settings).expect("a random model compiles");
            let mut samples = Vec::with_capacity(repeats);
            let (mut steps, mut cpu) = (0, f64::INFINITY);
            for _ in 0..repeats.max(1) {
                solver.clear_warm_start();
                let cpu_start = cpu_seconds();
                let start = Instant::now();
                let solution = solver.solve().expect("policy iteration converges");
                samples.push(start.elapsed().as_secs_f64());
                if let (Some(a), Some(b)) = (cpu_start, cpu_seconds()) {
                    cpu = cpu.min(b - a);
                }
                steps = solution.iterations;
            }
            let best = samples.iter().copied().fold(f64::INFINITY, f64::min);
            let threads = if parallel {
                format!("{}", rayon::current_num_threads())
            } else {
                "1".into()
            };
            println!(
                "| {n} | {threads} | {best:.4} | {:.4} | {cpu:.4} | {steps} |",
                median(samples)
            );
        }
    }
}

/// Hard and soft policy iteration (two threads, tolerance 1e-9, from `V = 0` in one reused
/// solver each) on random models, which are one giant component: `Decomposition::Auto`
/// against `Decomposition::WholeModel` forced, the two timed in alternating batches
/// ([`time_per_call`]) so that the load of other processes meets both alike.
fn route_section(o: &Options) {
    let sizes = o.sizes.clone().unwrap_or(if o.quick {
        vec![10_000]
    } else {
        vec![10_000, 100_000]
    });
    let reps = if o.quick { 5 } else { 21 };
    println!("\n### The route of `Decomposition::Auto` on one giant component\n");
    println!(
        "Random models (4 of 4 actions, 4 successors per row, γ = 0.95, one terminal state), \
         policy iteration on both cores to 1e-9 from V = 0 in one reused solver per route; \
         median seconds per solve over {reps} rounds, each round one batch of solves of \
         either route in turn. Each comparison runs twice, the solver of either route built \
         (and its buffers allocated) first: where the two orders disagree, memory placement, \
         not the route, makes the difference.\n"
    );
    println!(
        "| states | solver | built first | Auto (s) | whole model forced (s) | Auto / forced | max abs ΔV |"
    );
    println!("|---:|---|---|---:|---:|---:|---:|");
    for &n in &sizes {
        let model = random_model(n, 0.95, 1);
        for auto_first in [true, false] {
            let first = if auto_first { "Auto" } else { "whole model" };
            let hard = |decomposition| {
                let settings = HardSettings::default()
                    .method(HardMethod::PolicyIteration)
                    .parallel(true)
                    .tolerance(1e-9)
                    .decomposition(decomposition);
                HardSolver::new(&model, settings).expect("a random model compiles")
            };
            let (mut auto, mut whole) = built_in_order(
                auto_first,
                || hard(Decomposition::Auto),
                || hard(Decomposition::WholeModel),
            );
            let solve = |solver: &mut HardSolver| {
                solver.clear_warm_start();
                solver.solve().expect("policy iteration converges")
            };
            let dv = max_abs_difference(
                &solve(&mut auto).evaluation.values,
                &solve(&mut whole).evaluation.values,
            );
            let t = time_per_call(
                reps,
                &mut [&mut || drop(solve(&mut auto)), &mut || {
                    drop(solve(&mut whole))
                }],
            );
            println!(
                "| {n} | hard | {first} | {:.4} | {:.4} | {:.3} | {dv:.1e} |",
                t[0],
                t[1],
                t[0] / t[1]
            );
            let soft = |decomposition| {
                let settings = settings(Method::PolicyIteration, true).decomposition(decomposition);
                SoftSolver::new(&model, BETA, settings).expect("a random model compiles")
            };
            let (mut auto, mut whole) = built_in_order(
                auto_first,
                || soft(Decomposition::Auto),
                || soft(Decomposition::WholeModel),
            );
            let solve = |solver: &mut SoftSolver| {
                solver.clear_warm_start();
                solver.solve().expect("soft policy iteration converges");
            };
            solve(&mut auto);
            solve(&mut whole);
            let dv = max_abs_difference(
                &auto.solution().expect("solved").fixed_point.values,
                &whole.solution().expect("solved").fixed_point.values,
            );
            let t = time_per_call(
                reps,
                &mut [&mut || solve(&mut auto), &mut || solve(&mut whole)],
            );
            println!(
                "| {n} | soft (β = {BETA}) | {first} | {:.4} | {:.4} | {:.3} | {dv:.1e} |",
                t[0],
                t[1],
                t[0] / t[1]
            );
        }
    }
}

/// `(a(), b())`, built in that order when `a_first`, else `b` first.
fn built_in_order<A, B>(a_first: bool, a: impl FnOnce() -> A, b: impl FnOnce() -> B) -> (A, B) {
    if a_first {
        let a = a();
        (a, b())
    } else {
        let b = b();
        (a(), b)
    }
}

/// `max_i |a_i - b_i|`.
fn max_abs_difference(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn main() {
    let o = options();
    machine();
    let start = Instant::now();
    for section in &o.sections {
        match section.as_str() {
            "sweep" => sweep_section(&o),
            "parallel" => parallel_section(&o),
            "solve" => solve_section(&o),
            "gradient" => gradient_section(&o),
            "hessian" => hessian_section(&o),
            "growth" => growth_section(&o),
            "route" => route_section(&o),
            "peers" => peers_section(&o),
            _ => unreachable!("checked by options()"),
        }
    }
    println!("\n(total {:.1} s)", start.elapsed().as_secs_f64());
    load_average("at end");
}
