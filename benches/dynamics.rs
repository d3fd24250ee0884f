//! Benchmark harness of the dynamic para-SDM: prints markdown tables.
//!
//! ```text
//! cargo bench --bench dynamics                    # every section, full size
//! cargo bench --bench dynamics -- --quick         # every section, small (< 1 minute)
//! cargo bench --bench dynamics -- compare step    # some sections
//! RAYON_NUM_THREADS=1 cargo bench --bench dynamics -- step
//! ```
//!
//! Sections:
//! * `compare`: the control law against the frame-by-frame baseline on the UAV scenario
//!   (40 users, 4 UAVs, seeded random walks, UAVs from the annealed t = 0 solution, speed
//!   limit 2, RK4 with Δt = 0.01, 200 output times 0.02 apart): wall time, hard cost at every
//!   output time, largest per-frame UAV jump;
//! * `monotone`: the adaptive simulation of the StopAt scenario (users stop at t = 0.5, UAVs
//!   away from the optimum, speed limit 5 while they walk): accepted steps where 𝒱 rose (relative
//!   tolerance 1e-9) and ‖F‖ final / initial;
//! * `step`: one control step (warm-started Bellman solve, adjoint, u) for 1,000 users and
//!   20 UAVs (`--step-sizes=users:uavs,...` for others, e.g. `100:20,1000:20,10000:20,100000:100`
//!   for the growth table; past 10,000 users only the components route runs), with the time
//!   per transition entry, the process's peak resident memory after each size and the
//!   median of each phase (moving θ, solve, gradient, law);
//! * `city`: annealing the t = 0 snapshot of a large UAV scenario (`--city=users:uavs,...`,
//!   default 100,000 users and 100 UAVs, 10,000 and 20 with `--quick`; run with one rayon
//!   thread): wall time, β steps,
//!   parameter rounds, hard cost and the process's peak resident memory;
//! * `rain`: the UAV network in moving rain (`models/uav-rain.json`: parameter-dependent
//!   transitions, a drifting rain cell) under the file's tracking law against frame-by-frame
//!   re-annealing at the same output times: wall time and hard cost at every output time.
//!
//! `--quick` uses 20 output times in `compare`, a horizon of 2 in `monotone`, at least 5
//! steps in `step` (at least 30 without it; small models get more, up to 0.2 s or 1,000
//! steps) and frames every 1.5 (11) in `rain`.

#[path = "common/memory.rs"]
mod memory;

use memory::peak_memory_mb;
use parasdm::anneal::{AnnealSettings, Annealer};
use parasdm::dynamics::feedback;
use parasdm::dynamics::frame_by_frame::{frame_by_frame, hard_cost_at, matched_jump};
use parasdm::dynamics::{ControlLaw, Integrator, SimulationSettings, Simulator, Stop};
use parasdm::models::uav::{UavMotion, UavScenario};
use parasdm::Decomposition;
use parasdm::{ParaSdm, Role, SoftSettings, SoftSolver};
use std::time::Instant;

struct Options {
    sections: Vec<String>,
    quick: bool,
    /// `(users, UAVs)` of the `step` section.
    step_sizes: Vec<(usize, usize)>,
    /// `(users, UAVs)` of the `city` section.
    city_sizes: Vec<(usize, usize)>,
}

/// `users:uavs,...` as pairs (malformed pairs left out).
fn size_pairs(list: &str) -> Vec<(usize, usize)> {
    list.split(',')
        .filter_map(|pair| {
            let (users, uavs) = pair.split_once(':')?;
            Some((users.trim().parse().ok()?, uavs.trim().parse().ok()?))
        })
        .collect()
}

fn options() -> Options {
    let mut o = Options {
        sections: Vec::new(),
        quick: false,
        step_sizes: vec![(1000, 20)],
        city_sizes: Vec::new(),
    };
    for arg in std::env::args().skip(1) {
        if let Some(list) = arg.strip_prefix("--step-sizes=") {
            o.step_sizes = size_pairs(list);
            continue;
        }
        if let Some(list) = arg.strip_prefix("--city=") {
            o.city_sizes = size_pairs(list);
            continue;
        }
        match arg.as_str() {
            "--quick" => o.quick = true,
            "--bench" => {}
            s if !s.starts_with('-') => o.sections.push(s.to_string()),
            other => eprintln!("ignoring unknown argument {other}"),
        }
    }
    if o.city_sizes.is_empty() {
        o.city_sizes = vec![if o.quick {
            (10_000, 20)
        } else {
            (100_000, 100)
        }];
    }
    o
}

fn stats(x: &[f64]) -> (f64, f64, f64) {
    let mean = x.iter().sum::<f64>() / x.len().max(1) as f64;
    let min = x.iter().copied().fold(f64::INFINITY, f64::min);
    let max = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (mean, min, max)
}

/// One control-law run of `compare`.
struct LawRun {
    name: String,
    wall: f64,
    steps: usize,
    solves: usize,
    frames: Vec<(f64, Vec<f64>)>,
    voided: bool,
}

fn compare(o: &Options) -> parasdm::Result<()> {
    let outputs = if o.quick { 20 } else { 200 };
    let interval = 0.02;
    let anneal_settings = AnnealSettings::default();
    let scenario = UavScenario::default(); // 40 users, 4 UAVs, random walks ≤ 0.5, seed 1
                                           // the UAVs start at the annealed solution of the frozen t = 0 snapshot
    let snapshot = scenario.snapshot()?;
    let placed = Annealer::new(&snapshot).settings(anneal_settings).run()?;
    let model = scenario
        .build()?
        .with_relays(snapshot.relay_positions(&placed.parameters));
    let speed_limit = 2.0;
    let mut runs = Vec::new();
    for (name, integrator) in [
        ("RK4, Δt = 0.01", Integrator::Rk4 { step: 0.01 }),
        ("RK4, Δt = Δt_out", Integrator::Rk4 { step: interval }),
        ("Euler, Δt = Δt_out", Integrator::Euler { step: interval }),
    ] {
        let settings = SimulationSettings::default()
            .law(ControlLaw::Lyapunov { k0: 1.0 })
            .horizon(outputs as f64 * interval)
            .output_interval(interval)
            .integrator(integrator)
            .speed_limit(Some(speed_limit))
            .beta(10.0)
            .soft(SoftSettings::default());
        let clock = Instant::now();
        let sim = Simulator::new(&model).settings(settings).run()?;
        let wall = clock.elapsed().as_secs_f64();
        if sim.stop != Stop::Horizon {
            println!("control law ({name}) stopped early: {:?}", sim.stop);
        }
        runs.push(LawRun {
            name: name.to_string(),
            wall,
            steps: sim.steps.len(),
            solves: sim.evaluations,
            frames: sim
                .frames
                .iter()
                .map(|f| (f.t, f.parameters.clone()))
                .collect(),
            voided: sim.guarantee_voided,
        });
    }
    // users and base move at constant velocity: every integrator gives the same snapshots
    let clock = Instant::now();
    let baseline = frame_by_frame(&model, &runs[0].frames, &anneal_settings)?;
    let fbf_time = clock.elapsed().as_secs_f64();
    // hard cost of both, evaluated the same way: arg-min policy of the soft solution at β_max
    let (beta, hard) = (anneal_settings.beta_max, anneal_settings.soft);
    let fbf_cost = baseline
        .iter()
        .map(|b| hard_cost_at(&model, &b.parameters, beta, hard))
        .collect::<parasdm::Result<Vec<f64>>>()?;
    let fbf_jump = baseline.iter().map(|b| b.jump).fold(0.0, f64::max);
    let blocks: Vec<std::ops::Range<usize>> = model
        .parameters()
        .blocks()
        .filter(|(_, r, _)| *r == Role::Manipulable)
        .map(|(_, _, r)| r)
        .collect();
    let positions =
        |p: &[f64]| -> Vec<Vec<f64>> { blocks.iter().map(|b| p[b.clone()].to_vec()).collect() };
    println!(
        "\n### Control law vs frame-by-frame (40 users, 4 UAVs, {outputs} output times, Δt_out = {interval}, speed limit {speed_limit})\n"
    );
    println!("| method | wall time (s) | Bellman solves | wall-time ratio frame-by-frame / this | mean hard cost | hard-cost ratio to frame-by-frame: mean | worst (at t) | largest per-frame UAV jump |");
    println!("|---|---|---|---|---|---|---|---|");
    println!(
        "| frame-by-frame (annealing) | {fbf_time:.3} | {} annealing runs | 1 | {:.4} | 1 | 1 | {fbf_jump:.4} |",
        baseline.len(),
        stats(&fbf_cost).0
    );
    for run in &runs {
        let cost = run
            .frames
            .iter()
            .map(|f| hard_cost_at(&model, &f.1, beta, hard))
            .collect::<parasdm::Result<Vec<f64>>>()?;
        let ratio: Vec<f64> = cost.iter().zip(&fbf_cost).map(|(a, b)| a / b).collect();
        let worst = (0..ratio.len())
            .max_by(|&i, &j| ratio[i].total_cmp(&ratio[j]))
            .unwrap_or(0);
        // the control law keeps UAV labels: plain max_j ‖Δy_j‖ (checked against the matching)
        let jump = run
            .frames
            .windows(2)
            .map(|w| {
                let (a, b) = (positions(&w[0].1), positions(&w[1].1));
                a.iter()
                    .zip(&b)
                    .map(|(x, y)| ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2)).sqrt())
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        let matched = run
            .frames
            .windows(2)
            .map(|w| matched_jump(&positions(&w[0].1), &positions(&w[1].1)))
            .fold(0.0, f64::max);
        println!(
            "| control law, {} | {:.4} | {} ({} steps) | {:.0} | {:.4} | {:.4} | {:.4} (t = {:.2}) | {jump:.4} (matched {matched:.4}; bound ‖u‖Δt_out = {:.4}) |",
            run.name,
            run.wall,
            run.solves,
            run.steps,
            fbf_time / run.wall,
            stats(&cost).0,
            stats(&ratio).0,
            ratio[worst],
            run.frames[worst].0,
            speed_limit * interval
        );
        if !run.voided {
            println!("(the speed limit never bound in the run above)");
        }
    }
    println!("\nThe speed limit voids the decrease guarantee in both control-law runs (it binds: the UAVs start at the static optimum, F = 0, while α > 0).");
    Ok(())
}

fn monotone(o: &Options) -> parasdm::Result<()> {
    let horizon = if o.quick { 2.0 } else { 6.0 };
    let scenario = UavScenario {
        motion: UavMotion::StopAt {
            stop_time: 0.5,
            speed: 0.5,
        },
        ..UavScenario::default()
    };
    let model = scenario.build()?;
    let settings = SimulationSettings::default()
        .law(ControlLaw::Lyapunov { k0: 1.0 })
        .horizon(horizon)
        .output_interval(0.25)
        // while the users walk α > 0 and F → 0 would demand unbounded speed (docs/math.md §4)
        .speed_limit(Some(5.0))
        .beta(10.0)
        .soft(SoftSettings::default());
    let clock = Instant::now();
    let sim = Simulator::new(&model).settings(settings).run()?;
    let wall = clock.elapsed().as_secs_f64();
    let rose = |filter: &dyn Fn(&parasdm::dynamics::StepRecord) -> bool| {
        let mut count = 0;
        let mut total = 0;
        let mut prev: Option<f64> = None;
        for s in &sim.steps {
            if let Some(p) = prev {
                if filter(s) {
                    total += 1;
                    if s.free_energy > p + 1e-9 * p.abs() {
                        count += 1;
                    }
                }
            }
            prev = Some(s.free_energy);
        }
        (count, total)
    };
    let (all_rose, all) = rose(&|_| true);
    let (free_rose, free) = rose(&|s| !s.saturated);
    let (calm_rose, calm) = rose(&|s| s.alpha <= 0.0 && !s.saturated);
    let f0 = sim.steps.first().map_or(f64::NAN, |s| s.grad_norm);
    let f1 = sim.steps.last().map_or(f64::NAN, |s| s.grad_norm);
    println!("\n### Monotone 𝒱 (StopAt: 40 users, 4 UAVs, users stop at t = 0.5, adaptive, horizon {horizon})\n");
    println!("| accepted steps | 𝒱 rose (all) | 𝒱 rose (unsaturated) | 𝒱 rose (unsaturated, α ≤ 0) | rejected | ‖F‖ initial | ‖F‖ final | final / initial | wall time (s) | stop |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    println!(
        "| {} | {all_rose} of {all} | {free_rose} of {free} | {calm_rose} of {calm} | {} | {f0:.3e} | {f1:.3e} | {:.2e} | {wall:.3} | {:?} |",
        sim.steps.len(),
        sim.rejected,
        f1 / f0,
        sim.stop
    );
    Ok(())
}

/// The timed control steps of one route: whole steps (sorted), the median of each phase
/// (moving θ, the solve, the gradient, the law), mean Bellman backups, transition entries.
struct StepTimes {
    times: Vec<f64>,
    phases: [f64; 4],
    sweeps: f64,
    entries: usize,
}

/// Times of at least `reps` warm-started control steps (after a cold one) on `model` by
/// `route`, more on small models: steps go on until they took [`STEP_MIN_SECONDS`] in all or
/// [`STEP_MAX_REPS`] were timed (the first steps after the cold one are the slowest, and a
/// median of a few of them overstates the time of a small model's step).
fn step_times(
    model: &parasdm::models::relay::RelayNetwork,
    route: Decomposition,
    reps: usize,
) -> parasdm::Result<StepTimes> {
    let settings = SoftSettings::default().decomposition(route);
    let mut solver = SoftSolver::new(model, 10.0, settings)?;
    let entries = solver.model().num_entries();
    let mut params = model.parameters();
    let manipulable = params.components_with(Role::Manipulable);
    let prescribed = params.components_with(Role::Prescribed);
    let mut theta_dot = vec![0.0; params.len()];
    let dt = STEP_DT;
    let mut times = Vec::new();
    let mut phases: [Vec<f64>; 4] = Default::default();
    let mut sweeps = Vec::new();
    let mut total = 0.0;
    for rep in 0.. {
        if rep > reps && (total >= STEP_MIN_SECONDS || rep > STEP_MAX_REPS) {
            break;
        }
        let clock = Instant::now();
        solver.set_parameters(&params)?;
        let moved = clock.elapsed().as_secs_f64();
        let sweeps_of_solve = solver.solve()?.sweeps;
        let solved = clock.elapsed().as_secs_f64();
        let grad = solver.gradient()?;
        let differentiated = clock.elapsed().as_secs_f64();
        theta_dot.iter_mut().for_each(|v| *v = 0.0);
        model.prescribed_velocity(&params, rep as f64 * dt, &mut theta_dot);
        let alpha: f64 = prescribed.iter().map(|&i| grad[i] * theta_dot[i]).sum();
        let f: Vec<f64> = manipulable.iter().map(|&i| grad[i]).collect();
        let mut u = vec![0.0; f.len()];
        feedback(&f, alpha, 1.0, &mut u);
        let elapsed = clock.elapsed().as_secs_f64();
        let split = [
            moved,
            solved - moved,
            differentiated - solved,
            elapsed - differentiated,
        ];
        for (&i, ui) in manipulable.iter().zip(&u) {
            theta_dot[i] = *ui;
        }
        for (x, v) in params.as_mut_slice().iter_mut().zip(&theta_dot) {
            *x += dt * v;
        }
        if rep > 0 {
            // the first solve is cold
            total += elapsed;
            times.push(elapsed);
            sweeps.push(sweeps_of_solve as f64);
            for (phase, t) in phases.iter_mut().zip(split) {
                phase.push(t);
            }
        }
    }
    times.sort_by(f64::total_cmp);
    let median = |x: &mut Vec<f64>| {
        x.sort_by(f64::total_cmp);
        x[x.len() / 2]
    };
    Ok(StepTimes {
        times,
        phases: phases.each_mut().map(median),
        sweeps: stats(&sweeps).0,
        entries,
    })
}

/// Euler step of the control-step benchmark.
const STEP_DT: f64 = 1e-3;
/// The least time the timed steps of one size take in all (see [`step_times`]).
const STEP_MIN_SECONDS: f64 = 0.2;
/// The most steps timed for one size (the users and the UAVs move on with every step).
const STEP_MAX_REPS: usize = 1000;

fn step(o: &Options) -> parasdm::Result<()> {
    let reps = if o.quick { 5 } else { 30 };
    println!(
        "\n### One control step (β = 10, warm-started, Euler Δt = {STEP_DT}, {} threads)\n",
        rayon::current_num_threads()
    );
    println!("| users | UAVs | route | steps | median (ms) | mean (ms) | min (ms) | max (ms) | mean Bellman backups | median / components route | entries | median ns / entry | peak MB | median move / solve / gradient / law (ms) |");
    println!("|---:|---:|---|---|---|---|---|---|---|---|---:|---:|---:|---|");
    for &(users, uavs) in &o.step_sizes {
        let scenario = UavScenario {
            users,
            uavs,
            motion: UavMotion::Random { speed: 0.5 },
            ..UavScenario::default()
        };
        let model = scenario.build()?;
        let mut first = None;
        let routes: &[Decomposition] = if users <= 10_000 {
            &[Decomposition::Components, Decomposition::WholeModel]
        } else {
            &[Decomposition::Components]
        };
        for &route in routes {
            let reps = if users > 10_000 { reps.min(10) } else { reps };
            let StepTimes {
                times,
                phases,
                sweeps,
                entries,
            } = step_times(&model, route, reps)?;
            let (mean, min, max) = stats(&times);
            let median = times[times.len() / 2];
            let base = *first.get_or_insert(median);
            let [moving, solving, gradient, law] = phases.map(|t| 1e3 * t);
            println!(
                "| {users} | {uavs} | {route:?} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {sweeps:.1} | {:.2} | {entries} | {:.1} | {:.0} | {moving:.3} / {solving:.3} / {gradient:.3} / {law:.3} |",
                times.len(),
                1e3 * median,
                1e3 * mean,
                1e3 * min,
                1e3 * max,
                median / base,
                1e9 * median / entries as f64,
                peak_memory_mb()
            );
        }
    }
    Ok(())
}

/// Annealing of the t = 0 snapshot of the `--city` scenarios.
fn city(o: &Options) -> parasdm::Result<()> {
    println!(
        "\n### Annealing a large UAV scenario's t = 0 snapshot (default settings, {} threads)\n",
        rayon::current_num_threads()
    );
    println!("| users | UAVs | transition entries | build (s) | anneal (s) | β steps | parameter rounds | hard cost | peak MB |");
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for &(users, uavs) in &o.city_sizes {
        let clock = Instant::now();
        let scenario = UavScenario {
            users,
            uavs,
            motion: UavMotion::Random { speed: 0.5 },
            ..UavScenario::default()
        };
        let snapshot = scenario.snapshot()?;
        let build = clock.elapsed().as_secs_f64();
        let entries = parasdm::CompiledModel::new(&snapshot)?.num_entries();
        let clock = Instant::now();
        let placed = Annealer::new(&snapshot)
            .settings(AnnealSettings::default())
            .run()?;
        let seconds = clock.elapsed().as_secs_f64();
        let rounds: usize = placed.log.iter().map(|s| s.parameter_iterations).sum();
        println!(
            "| {users} | {uavs} | {entries} | {build:.2} | {seconds:.1} | {} | {rounds} | {:.4} | {:.0} |",
            placed.log.len(),
            placed.hard.cost,
            peak_memory_mb()
        );
    }
    Ok(())
}

/// The rain model under its file's law against frame-by-frame re-annealing.
fn rain(o: &Options) -> parasdm::Result<()> {
    use parasdm::format::{self, ModelFile};
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/models/uav-rain.json");
    let (file, model) = match format::load(path) {
        Ok(ModelFile::Tabular(file)) => match file.compile_for_simulation() {
            Ok(model) => (file, model),
            Err(e) => {
                println!("\nrain: {e}");
                return Ok(());
            }
        },
        other => {
            let kind = other.map(|f| f.kind().to_string());
            println!("\nrain: {path} is not a tabular file: {kind:?}");
            return Ok(());
        }
    };
    let interval = if o.quick { 1.5 } else { 0.25 };
    let settings = format::simulation_settings_from(file.solver.as_ref()).output_interval(interval);
    let clock = Instant::now();
    let sim = format::simulator(&model, &settings).run()?;
    let law_time = clock.elapsed().as_secs_f64();
    let frames: Vec<(f64, Vec<f64>)> = sim
        .frames
        .iter()
        .map(|f| (f.t, f.parameters.clone()))
        .collect();
    let anneal_settings = format::anneal_settings_from(file.solver.as_ref());
    let clock = Instant::now();
    let baseline = frame_by_frame(&model, &frames, &anneal_settings)?;
    let fbf_time = clock.elapsed().as_secs_f64();
    let (beta, hard) = (anneal_settings.beta_max, anneal_settings.soft);
    let law_cost = frames
        .iter()
        .map(|f| hard_cost_at(&model, &f.1, beta, hard))
        .collect::<parasdm::Result<Vec<f64>>>()?;
    let fbf_cost = baseline
        .iter()
        .map(|b| hard_cost_at(&model, &b.parameters, beta, hard))
        .collect::<parasdm::Result<Vec<f64>>>()?;
    let gap: Vec<f64> = law_cost
        .iter()
        .zip(&fbf_cost)
        .map(|(a, b)| 100.0 * (a - b) / b)
        .collect();
    let (mean_gap, min_gap, max_gap) = stats(&gap);
    println!(
        "\n### UAV network in moving rain: {} (β = {}) vs frame-by-frame ({} output times, Δt_out = {interval}, {:?})\n",
        settings.law, settings.beta, frames.len(), sim.stop
    );
    println!("| method | wall time (s) | Bellman solves | wall-time ratio frame-by-frame / this | mean hard cost | hard-cost gap to frame-by-frame (%): mean | min | max |");
    println!("|---|---|---|---|---|---|---|---|");
    println!(
        "| frame-by-frame (annealing) | {fbf_time:.3} | {} annealing runs | 1 | {:.4} | 0 | 0 | 0 |",
        baseline.len(),
        stats(&fbf_cost).0
    );
    println!(
        "| control law | {law_time:.4} | {} ({} steps) | {:.3} | {:.4} | {mean_gap:+.3} | {min_gap:+.3} | {max_gap:+.3} |",
        sim.evaluations,
        sim.steps.len(),
        fbf_time / law_time,
        stats(&law_cost).0
    );
    Ok(())
}

fn main() {
    let o = options();
    let wants = |s: &str| o.sections.is_empty() || o.sections.iter().any(|x| x == s);
    type Section = fn(&Options) -> parasdm::Result<()>;
    let sections: [(&str, Section); 5] = [
        ("compare", compare),
        ("monotone", monotone),
        ("step", step),
        ("city", city),
        ("rain", rain),
    ];
    for (name, run) in sections {
        if wants(name) {
            if let Err(e) = run(&o) {
                println!("\n{name}: failed: {e}");
            }
        }
    }
}
