//! Benchmark harness of the tracking law (docs/math.md §8): prints markdown tables.
//!
//! ```text
//! cargo bench --bench tracking                  # every section
//! cargo bench --bench tracking -- laws step     # some sections
//! cargo bench --bench tracking -- --quick       # fewer samples and repetitions
//! cargo bench --bench tracking -- laws --model=models/coverage-moving.json
//! ```
//!
//! Sections:
//! * `laws`: both laws on `models/uav-network.json` (40 users, 4 UAVs, RK4 Δt = 0.01, speed
//!   limit 2, horizon 4) against the exact local optimum (`LocalOptimizer`: damped Newton to
//!   ‖F‖ ≤ 1e-12 at 1,000 sample times, each from the last): share of saturated steps, median ‖F‖ for
//!   t ≥ 0.5, each UAV's flown length `Σ‖Δθ‖` over the RK4 steps (frames at every step)
//!   against the optimum's path length, mean hard cost at the 0.1 frames; a run that starts
//!   away from the optimum (the first law's first ‖F‖ ≤ 1e-3 after t = 0.5) is compared from
//!   that time on; `--model=FILE` runs another model file (its own step, horizon and speed
//!   limit; with policy constraints the optimum is that of the constrained `𝒱`, the hard cost
//!   that of the constrained policy's most probable actions, and the table adds each law's
//!   worst constraint excess); `--samples=N` takes the optimum at N + 1 sample times;
//!   `--branch` adds each tracking law with a branch search every 0.1 (`dynamics::BranchSearch`;
//!   `--branch-margin=M`, `--branch-transfer-gain=K`, `--branch-starts=anneal|relocations`),
//!   with its switches, the figures outside the transfers and the path of the branches it
//!   follows;
//! * `bound`: what any law under the speed limit could reach on the file of `laws`: the
//!   frames 0.1 apart with each UAV's move between frames at most 0.1 × the speed limit (a
//!   relaxation every speed-limited path satisfies, the first frame the annealed start),
//!   minimising the frames' mean `𝒱` at the file's β (`--bound-beta=B`: at β = B instead)
//!   by projected gradient, from the Newton reference's frames projected and from the
//!   tracking run's; their mean hard cost against the Newton reference's, and the frames where
//!   the gaps are;
//! * `step`: one control step (warm-started Bellman solve, adjoint, and for the tracking law
//!   the dense `H`, `Mκ` and the solve) for 1,000 users and 20 UAVs on one thread, both laws;
//! * `sampled`: the sampled-data law on a smooth instance (6 users on circles and lines, one
//!   UAV): error at the samples against Newton's optimum for h ∈ {0.2, 0.1, 0.05, 0.025},
//!   with and without prediction, and the log–log slopes.

use parasdm::capacity::Constraint;
use parasdm::dynamics::frame_by_frame::hard_cost_at;
use parasdm::dynamics::{
    feedback, tracking, BranchSearch, ControlLaw, Dynamics, Integrator, LocalOptimizer, Sampling,
    Simulation, SimulationSettings, Simulator, Stop,
};
use parasdm::models::relay::RelayNetwork;
use parasdm::models::uav::{UavMotion, UavScenario};
use parasdm::{
    format, ConstrainedSettings, ConstrainedSolver, ParaSdm, Role, SoftSettings, SoftSolver,
};
use std::time::Instant;

struct Options {
    sections: Vec<String>,
    quick: bool,
    /// `--gain=K`: the tracking law's gains compared in `laws` (default: the file's).
    gains: Vec<f64>,
    /// `--model=FILE`: the model file of `laws` (default: `models/uav-network.json`).
    model: Option<String>,
    /// `--samples=N`: the exact optimum's sample times in `laws` and `bound` (default 1,000).
    samples: Option<usize>,
    /// `--bound-beta=B`: the β of `bound`'s objective (default: the file's).
    bound_beta: Option<f64>,
    /// `--branch`: a row of `laws` for each tracking law with a branch search every 0.1
    /// (`--branch-margin=M`: its margin; `--branch-transfer-gain=K`: the transfer's gain;
    /// `--branch-starts=anneal|relocations`: one kind of candidates only).
    branch: Option<BranchSearch>,
}

fn options() -> Options {
    let mut o = Options {
        sections: Vec::new(),
        quick: false,
        gains: Vec::new(),
        model: None,
        samples: None,
        bound_beta: None,
        branch: None,
    };
    for arg in std::env::args().skip(1) {
        match arg.as_str() {
            "--quick" => o.quick = true,
            "--bench" => {}
            s if s.starts_with("--gain=") => match s["--gain=".len()..].parse() {
                Ok(k) => o.gains.push(k),
                Err(_) => eprintln!("ignoring {s}: not a number"),
            },
            s if s.starts_with("--samples=") => match s["--samples=".len()..].parse() {
                Ok(n) if n > 0 => o.samples = Some(n),
                _ => eprintln!("ignoring {s}: not a positive count"),
            },
            s if s.starts_with("--bound-beta=") => match s["--bound-beta=".len()..].parse() {
                Ok(b) if b > 0.0 => o.bound_beta = Some(b),
                _ => eprintln!("ignoring {s}: not a positive number"),
            },
            s if s.starts_with("--model=") => o.model = Some(s["--model=".len()..].to_string()),
            "--branch" => o.branch = Some(o.branch.unwrap_or(BranchSearch::every(0.1))),
            s if s.starts_with("--branch-margin=") => match s["--branch-margin=".len()..].parse() {
                Ok(m) => o.branch = Some(o.branch.unwrap_or(BranchSearch::every(0.1)).margin(m)),
                Err(_) => eprintln!("ignoring {s}: not a number"),
            },
            s if s.starts_with("--branch-transfer-gain=") => {
                match s["--branch-transfer-gain=".len()..].parse() {
                    Ok(k) => {
                        let search = o.branch.unwrap_or(BranchSearch::every(0.1));
                        o.branch = Some(search.transfer_gain(Some(k)));
                    }
                    Err(_) => eprintln!("ignoring {s}: not a number"),
                }
            }
            s if s.starts_with("--branch-starts=") => {
                let search = o.branch.unwrap_or(BranchSearch::every(0.1));
                o.branch = match &s["--branch-starts=".len()..] {
                    "anneal" => Some(search.relocations(false)),
                    "relocations" => Some(search.anneal(false)),
                    other => {
                        eprintln!("ignoring --branch-starts={other}: anneal or relocations");
                        Some(search)
                    }
                };
            }
            s if !s.starts_with('-') => o.sections.push(s.to_string()),
            other => eprintln!("ignoring unknown argument {other}"),
        }
    }
    o
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn median(mut x: Vec<f64>) -> f64 {
    x.sort_by(f64::total_cmp);
    x.get(x.len() / 2).copied().unwrap_or(f64::NAN)
}

/// The prescribed components at `t`, linear between the frames (exact for the constant
/// velocities of `models/uav-network.json`; within O(Δt²) of other motions).
fn prescribed_at(sim: &Simulation, t: f64) -> Vec<f64> {
    let frames = &sim.frames;
    let k = frames
        .windows(2)
        .position(|w| t <= w[1].t)
        .unwrap_or(frames.len() - 2);
    let (a, b) = (&frames[k], &frames[k + 1]);
    let s = ((t - a.t) / (b.t - a.t)).clamp(0.0, 1.0);
    a.parameters
        .iter()
        .zip(&b.parameters)
        .map(|(x, y)| x + s * (y - x))
        .collect()
}

/// `(t, θ)` at sample times.
type Samples = Vec<(f64, Vec<f64>)>;

/// The exact local optimum along `sim`'s prescribed motion: [`LocalOptimizer`] at `samples + 1`
/// times evenly over `span`, from `start` at the first and from the last optimum at each
/// next. Returns the `(t, θ)` samples and the worst final `‖F‖`.
fn newton_path(
    model: &dyn ParaSdm,
    constraints: &[Constraint],
    beta: f64,
    sim: &Simulation,
    start: &[f64],
    (t0, t1): (f64, f64),
    samples: usize,
) -> parasdm::Result<(Samples, f64)> {
    let prescribed = model.parameters().components_with(Role::Prescribed);
    let mut newton = LocalOptimizer::new(model, constraints, beta)?;
    let mut optimum = Vec::with_capacity(samples + 1);
    let mut worst_residual = 0.0f64;
    let mut x = start.to_vec();
    for k in 0..=samples {
        let t = t0 + (t1 - t0) * k as f64 / samples as f64;
        let at = prescribed_at(sim, t);
        for &i in &prescribed {
            x[i] = at[i];
        }
        let found = newton.optimum(&x)?;
        worst_residual = worst_residual.max(found.residual);
        x = found.parameters;
        optimum.push((t, x.clone()));
    }
    Ok((optimum, worst_residual))
}

/// The hard cost of the laws' table at θ: the cost of the arg-min policy of the soft solution
/// at a large β; under policy constraints, of the constrained solution's most probable
/// actions at that β (its solver kept, warm-started along a trajectory).
struct HardCost<'m> {
    model: &'m dyn ParaSdm,
    beta: f64,
    constrained: Option<ConstrainedSolver<'m>>,
}

impl<'m> HardCost<'m> {
    fn new(model: &'m dyn ParaSdm, constraints: &[Constraint], beta: f64) -> parasdm::Result<Self> {
        let constrained = if constraints.is_empty() {
            None
        } else {
            Some(ConstrainedSolver::new(
                model,
                constraints,
                beta,
                ConstrainedSettings::default(),
            )?)
        };
        Ok(Self {
            model,
            beta,
            constrained,
        })
    }

    fn at(&mut self, theta: &[f64]) -> parasdm::Result<f64> {
        let Some(solver) = self.constrained.as_mut() else {
            return hard_cost_at(self.model, theta, self.beta, SoftSettings::default());
        };
        let mut p = self.model.parameters();
        p.as_mut_slice().copy_from_slice(theta);
        solver.set_parameters(&p)?;
        solver.solve()?;
        Ok(solver.hard_evaluation()?.cost)
    }
}

/// The model file of `laws` and `bound` (`--model=FILE`, default `models/uav-network.json`):
/// its path, the file and the built model.
fn model_file(
    o: &Options,
) -> parasdm::Result<(String, format::ModelFile, Box<dyn format::NamedModel>)> {
    let default = concat!(env!("CARGO_MANIFEST_DIR"), "/models/uav-network.json");
    let path = o.model.as_deref().unwrap_or(default);
    let invalid = |e: format::FormatError| parasdm::Error::InvalidArgument {
        name: "model file",
        reason: e.to_string(),
    };
    let file = format::load(path).map_err(invalid)?;
    let built = file.build().map_err(invalid)?;
    Ok((path.to_string(), file, built))
}

fn laws(o: &Options) -> parasdm::Result<()> {
    let (path, file, built) = model_file(o)?;
    let path = path.as_str();
    let constraints = built.constraints();
    let model = built.as_sdm();
    let base = format::simulation_settings_from(file.solver());
    let dt: f64 = match base.integrator {
        Integrator::Rk4 { step } | Integrator::Euler { step } => step,
        Integrator::Adaptive { .. } => 0.01,
    };
    let layout = model.parameters();
    let blocks: Vec<std::ops::Range<usize>> = layout
        .blocks()
        .filter(|(_, r, _)| *r == Role::Manipulable)
        .map(|(_, _, r)| r)
        .collect();
    let mut rows = Vec::new();
    let mut laws: Vec<ControlLaw> = o
        .gains
        .iter()
        .map(|&gain| ControlLaw::Tracking {
            gain,
            sampling: None,
        })
        .collect();
    if laws.is_empty() {
        laws.push(base.law);
    }
    laws.push(ControlLaw::Lyapunov { k0: 1.0 });
    let mut runs: Vec<(String, SimulationSettings)> = laws
        .iter()
        .map(|&law| (law.to_string(), base.law(law).branch_search(None)))
        .collect();
    // with `--branch`, each tracking law once more with the search
    for &law in laws
        .iter()
        .filter(|l| matches!(l, ControlLaw::Tracking { .. }))
    {
        let Some(search) = o.branch else { break };
        runs.push((
            format!(
                "{law}, branch search every {} (margin {:e}{}{}{})",
                search.period,
                search.margin,
                search
                    .transfer_gain
                    .map_or(String::new(), |k| format!(", transfer gain {k}")),
                if search.anneal { ", annealing" } else { "" },
                if search.relocations {
                    ", relocations"
                } else {
                    ""
                }
            ),
            base.law(law).branch_search(Some(search)),
        ));
    }
    for (label, settings) in runs {
        let settings = settings.output_interval(dt);
        let clock = Instant::now();
        let sim = Simulator::new(model)
            .settings(settings)
            .constraints(constraints)
            .run()?;
        let wall = clock.elapsed().as_secs_f64();
        if sim.stop != Stop::Horizon {
            println!("{label} stopped early: {:?}", sim.stop);
        }
        rows.push((label, settings.law, sim, wall));
    }
    // the comparison starts at t0 = 0, or, when the first law's run starts away from the
    // optimum (its first step with ‖F‖ ≤ 1e-3 after t = 0.5), at that step rounded up to the
    // 0.1 frames: before it the laws acquire the optimum, and Newton from the t = 0 positions
    // would follow another local optimum
    let sim = &rows[0].2;
    let horizon = base.horizon;
    let acquired = sim
        .steps
        .iter()
        .find(|s| s.grad_norm <= 1e-3)
        .map_or(horizon, |s| s.t);
    let t0 = if acquired > 0.5 {
        (acquired / 0.1).ceil() * 0.1
    } else {
        0.0
    };
    let from_t0 = |t: f64| t >= t0 - 1e-9;
    // the exact local optimum, from the first law's positions at t0, every `spacing`
    let samples = o.samples.unwrap_or(if o.quick { 200 } else { 1000 });
    let spacing = (horizon - t0) / samples as f64;
    let clock = Instant::now();
    let start = &sim
        .frames
        .iter()
        .find(|f| from_t0(f.t))
        .unwrap_or(&sim.frames[0])
        .parameters;
    let (optimum, worst_residual) = newton_path(
        model,
        constraints,
        base.beta,
        sim,
        start,
        (t0, horizon),
        samples,
    )?;
    let newton_wall = clock.elapsed().as_secs_f64();
    let path_length = |path: &mut dyn Iterator<Item = &Vec<f64>>| -> Vec<f64> {
        let points: Vec<&Vec<f64>> = path.collect();
        blocks
            .iter()
            .map(|b| {
                points
                    .windows(2)
                    .map(|w| norm(&b.clone().map(|i| w[1][i] - w[0][i]).collect::<Vec<_>>()))
                    .sum()
            })
            .collect()
    };
    let optimum_length = path_length(&mut optimum.iter().map(|(_, x)| x));
    // hard cost at the 0.1 frames: both laws and the Newton optimum (every 25th sample)
    let stride = ((0.1 / dt).round() as usize).max(1);
    let hard_beta = 1e4;
    let mut hard = HardCost::new(model, constraints, hard_beta)?;
    let newton_stride = (0.1 / spacing).round() as usize;
    let newton_cost: Vec<f64> = optimum
        .iter()
        .step_by(newton_stride.max(1))
        .map(|(_, x)| hard.at(x))
        .collect::<parasdm::Result<_>>()?;
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    println!(
        "\n### Both laws on {} ({}: RK4 Δt = {dt}, speed limit {:?}, horizon {horizon}, β = {})\n",
        path.strip_prefix(concat!(env!("CARGO_MANIFEST_DIR"), "/"))
            .unwrap_or(path),
        file.description().unwrap_or(""),
        base.speed_limit,
        base.beta
    );
    println!(
        "Compared from t = {t0:.1}{}. Exact local optimum: damped Newton at {} sample times, each from the last (worst final ‖F‖ {worst_residual:.1e}, {newton_wall:.1} s); its path length per UAV {:?}. Hard cost: {} at β = {hard_beta:.0e} at the {} frames 0.1 apart; the Newton optimum's mean hard cost {:.6}.\n",
        if t0 > 0.0 {
            format!(" (the first law's run acquires the optimum, ‖F‖ ≤ 1e-3, at t = {acquired:.2})")
        } else {
            String::new()
        },
        samples + 1,
        optimum_length.iter().map(|l| format!("{l:.3}")).collect::<Vec<_>>(),
        if constraints.is_empty() {
            "arg-min policy"
        } else {
            "the most probable actions of the constrained policy"
        },
        newton_cost.len(),
        mean(&newton_cost)
    );
    // the optimum at t, linear between the samples
    let optimum_at = |t: f64| -> Vec<f64> {
        let k = optimum
            .windows(2)
            .position(|w| t <= w[1].0)
            .unwrap_or(optimum.len() - 2);
        let ((ta, a), (tb, b)) = (&optimum[k], &optimum[k + 1]);
        let s = ((t - ta) / (tb - ta)).clamp(0.0, 1.0);
        a.iter().zip(b).map(|(x, y)| x + s * (y - x)).collect()
    };
    // ‖F‖ and the distance to the optimum after the first 0.5 of the compared window
    let late_from = t0 + 0.5;
    let (capacity_head, capacity_rule) = if constraints.is_empty() {
        ("", "")
    } else {
        (" worst constraint excess |", "---:|")
    };
    println!("| law | wall (s) | steps | saturated steps | regularised steps | median ‖F‖, t ≥ {late_from:.1} | distance to the optimum per UAV, t ≥ {late_from:.1}: median / max | flown length per UAV | flown / optimum's path, per UAV | mean hard cost | vs Newton optimum |{capacity_head}");
    println!("|---|---:|---:|---:|---:|---:|---|---|---|---:|---:|{capacity_rule}");
    for (label, law, sim, wall) in &rows {
        let saturated = sim.steps.iter().filter(|s| s.saturated).count();
        let regularised = sim.steps.iter().filter(|s| s.hessian_regularised).count();
        let late: Vec<f64> = sim
            .steps
            .iter()
            .filter(|s| s.t >= late_from)
            .map(|s| s.grad_norm)
            .collect();
        let flown = path_length(
            &mut sim
                .frames
                .iter()
                .filter(|f| from_t0(f.t))
                .map(|f| &f.parameters),
        );
        let late_frames: Vec<_> = sim.frames.iter().filter(|f| f.t >= late_from).collect();
        let distance: Vec<String> = blocks
            .iter()
            .map(|b| {
                let d: Vec<f64> = late_frames
                    .iter()
                    .map(|f| {
                        let x = optimum_at(f.t);
                        norm(
                            &b.clone()
                                .map(|i| f.parameters[i] - x[i])
                                .collect::<Vec<_>>(),
                        )
                    })
                    .collect();
                let worst = d.iter().copied().fold(0.0, f64::max);
                format!("{:.1e} / {worst:.1e}", median(d))
            })
            .collect();
        let ratio: Vec<String> = flown
            .iter()
            .zip(&optimum_length)
            .map(|(a, b)| format!("{:.2}", a / b))
            .collect();
        let cost: Vec<f64> = sim
            .frames
            .iter()
            .filter(|f| from_t0(f.t))
            .step_by(stride)
            .map(|f| hard.at(&f.parameters))
            .collect::<parasdm::Result<_>>()?;
        let excess = if constraints.is_empty() {
            String::new()
        } else {
            let worst = sim
                .steps
                .iter()
                .filter_map(|s| s.constraint_excess)
                .fold(f64::NEG_INFINITY, f64::max);
            format!(" {worst:.1e} |")
        };
        println!(
            "| {label} | {wall:.2} | {} | {saturated} ({:.1} %) | {regularised} | {:.2e} | {} | {:?} | {:?} | {:.6} | {:+.4} % |{excess}",
            sim.steps.len(),
            100.0 * saturated as f64 / sim.steps.len() as f64,
            median(late),
            distance.join(", "),
            flown.iter().map(|l| format!("{l:.3}")).collect::<Vec<_>>(),
            ratio,
            mean(&cost),
            100.0 * (mean(&cost) / mean(&newton_cost) - 1.0)
        );
        let causes: Vec<String> = sim
            .steps
            .iter()
            .filter(|s| s.saturated)
            .map(|s| {
                format!(
                    "t = {:.2}{}",
                    s.t,
                    if s.hessian_regularised {
                        " (H regularised)"
                    } else {
                        ""
                    }
                )
            })
            .take(if sim.switching_steps > 0 { 60 } else { 12 })
            .collect();
        if matches!(law, ControlLaw::Tracking { .. }) {
            // where the flying beyond the optimum's path happens: 0.1 windows with an excess
            let window = |a: f64, b: f64, path: &mut dyn Iterator<Item = &Vec<f64>>| {
                path_length(path).into_iter().map(move |l| (a, b, l))
            };
            let mut excess = Vec::new();
            for w in 0..(horizon / 0.1).round() as usize {
                let (a, b) = (w as f64 * 0.1, (w + 1) as f64 * 0.1);
                let inside = |t: f64| t >= a - 1e-9 && t <= b + 1e-9;
                let flown: Vec<f64> = window(
                    a,
                    b,
                    &mut sim
                        .frames
                        .iter()
                        .filter(|f| inside(f.t))
                        .map(|f| &f.parameters),
                )
                .map(|x| x.2)
                .collect();
                let best: Vec<f64> = window(
                    a,
                    b,
                    &mut optimum.iter().filter(|(t, _)| inside(*t)).map(|(_, x)| x),
                )
                .map(|x| x.2)
                .collect();
                for (u, (f, o)) in flown.iter().zip(&best).enumerate() {
                    if f - o > 0.01 {
                        excess.push(format!(
                            "UAV {} in [{a:.1}, {b:.1}]: {f:.3} vs {o:.3}",
                            u + 1
                        ));
                    }
                }
            }
            println!(
                "\nFlown beyond the optimum's path (0.1 windows, excess > 0.01): {}\n",
                excess.join("; ")
            );
        }
        if !sim.branch_switches.is_empty() || sim.switching_steps > 0 {
            // per switch: when ‖F‖ is back at 1e-3 on the new branch, after the transfer
            let settled = |from: f64| {
                sim.steps
                    .iter()
                    .skip_while(|s| s.t <= from + 1e-9 || s.branch_switching)
                    .find(|s| s.grad_norm <= 1e-3)
                    .map_or("never".to_string(), |s| format!("{:.2}", s.t))
            };
            let switches: Vec<String> = sim
                .branch_switches
                .iter()
                .map(|s| {
                    format!(
                        "t = {:.2} (𝒱 lower by {:.4}, largest move {:.3}, ‖F‖ ≤ 1e-3 again at t = {})",
                        s.t,
                        s.gain,
                        s.distance,
                        settled(s.t)
                    )
                })
                .collect();
            let trace: Vec<String> = sim
                .steps
                .iter()
                .filter(|s| s.t >= late_from)
                .step_by(5)
                .map(|s| {
                    let mark = if s.branch_switching { "*" } else { "" };
                    format!("{:.2}: {:.1e}{mark}", s.t, s.grad_norm)
                })
                .collect();
            println!(
                "\n‖F‖ every 5th step from t = {late_from:.1} (* switching): {}",
                trace.join(", ")
            );
            let steps: Vec<String> = sim
                .steps
                .iter()
                .filter(|s| s.branch_switching)
                .map(|s| format!("{:.2}", s.t))
                .collect();
            let tracked: Vec<f64> = sim
                .steps
                .iter()
                .filter(|s| s.t >= late_from && !s.branch_switching)
                .map(|s| s.grad_norm)
                .collect();
            let saturated_tracking = sim
                .steps
                .iter()
                .filter(|s| s.saturated && !s.branch_switching)
                .count();
            println!(
                "\nBranch switches: {}; {} switching steps, t = {}\n\nOutside the switching steps: median ‖F‖, t ≥ {late_from:.1}, {:.2e} ({} steps); saturated {saturated_tracking} of {} steps ({:.1} % of the run), saturated switching steps {}\n",
                switches.join(", "),
                sim.switching_steps,
                steps.join(", "),
                median(tracked.clone()),
                tracked.len(),
                sim.steps.len() - sim.switching_steps,
                100.0 * saturated_tracking as f64 / sim.steps.len() as f64,
                saturated - saturated_tracking
            );
            // the branches the run follows: Newton from each of its frames (one per step) outside
            // the transfers, so that each switch counts as the straight line from the old
            // branch's optimum to the new one's (the least any flight there covers)
            let mut newton = LocalOptimizer::new(model, constraints, base.beta)?;
            let own: Vec<Vec<f64>> = sim
                .frames
                .iter()
                .enumerate()
                .filter(|(k, f)| from_t0(f.t) && (*k == 0 || !sim.steps[k - 1].branch_switching))
                .map(|(_, f)| newton.optimum(&f.parameters).map(|o| o.parameters))
                .collect::<parasdm::Result<_>>()?;
            let own_length = path_length(&mut own.iter());
            println!(
                "Against the branches it follows (Newton from each of its frames outside the transfers, a switch as the straight line between the branches; path per UAV {:?}): flown / that path {:?}\n",
                own_length.iter().map(|l| format!("{l:.3}")).collect::<Vec<_>>(),
                flown
                    .iter()
                    .zip(&own_length)
                    .map(|(a, b)| format!("{:.2}", a / b))
                    .collect::<Vec<_>>()
            );
        }
        if !causes.is_empty() && matches!(law, ControlLaw::Tracking { .. }) {
            println!(
                "\nSaturated tracking steps (first 12, or 60 with a branch search): {}\n",
                causes.join(", ")
            );
        }
    }
    Ok(())
}

/// How a control step of [`step`] gets its control.
#[derive(Clone, Copy, PartialEq)]
enum Route {
    /// The tracking law, `H` and `Mκ` by `Hessian::manipulable_block_and_mixed`.
    Batched,
    /// The tracking law, `H` column by column by `Hessian::product`.
    Columns,
    /// The Lyapunov law.
    Lyapunov,
}

fn step(o: &Options) -> parasdm::Result<()> {
    let reps = if o.quick { 5 } else { 30 };
    let scenario = UavScenario {
        users: 1000,
        uavs: 20,
        motion: UavMotion::Random { speed: 0.5 },
        ..UavScenario::default()
    };
    let model = scenario.build()?;
    let params = model.parameters();
    let manipulable = params.components_with(Role::Manipulable);
    let prescribed = params.components_with(Role::Prescribed);
    let mut results = Vec::new();
    // 0: the batched H and Mκ, 1: H by one product per column, 2: the Lyapunov law
    for route in [Route::Batched, Route::Columns, Route::Lyapunov] {
        let mut solver = SoftSolver::new(&model, 10.0, SoftSettings::default())?;
        let mut params = model.parameters();
        let mut kappa = vec![0.0; params.len()];
        let dt = 1e-3;
        let mut times = Vec::new();
        for rep in 0..=reps {
            let clock = Instant::now();
            solver.set_parameters(&params)?;
            solver.solve()?;
            kappa.iter_mut().for_each(|v| *v = 0.0);
            model.prescribed_velocity(&params, rep as f64 * dt, &mut kappa);
            let mut u = vec![0.0; manipulable.len()];
            if route != Route::Lyapunov {
                let mut h = solver.hessian()?;
                let grad = h.gradient()?;
                let f: Vec<f64> = manipulable.iter().map(|&i| grad[i]).collect();
                let (block, m_kappa) = if route == Route::Batched {
                    let (block, m_kappa) = h.manipulable_block_and_mixed(&kappa)?;
                    (block.matrix, m_kappa)
                } else {
                    let mut block = faer::Mat::<f64>::zeros(manipulable.len(), manipulable.len());
                    let mut unit = vec![0.0; params.len()];
                    for (j, &c) in manipulable.iter().enumerate() {
                        unit[c] = 1.0;
                        let column = h.product(&unit)?;
                        unit[c] = 0.0;
                        for (i, &r) in manipulable.iter().enumerate() {
                            block[(i, j)] = 0.5 * column[r];
                            block[(j, i)] += 0.5 * column[r];
                        }
                    }
                    (block, h.mixed_product(&kappa)?)
                };
                tracking(block.as_ref(), &m_kappa, &f, 10.0, &mut u);
            } else {
                let grad = solver.gradient()?;
                let alpha: f64 = prescribed.iter().map(|&i| grad[i] * kappa[i]).sum();
                let f: Vec<f64> = manipulable.iter().map(|&i| grad[i]).collect();
                feedback(&f, alpha, 1.0, &mut u);
            }
            let elapsed = clock.elapsed().as_secs_f64();
            for (&i, ui) in manipulable.iter().zip(&u) {
                kappa[i] = *ui;
            }
            for (x, v) in params.as_mut_slice().iter_mut().zip(&kappa) {
                *x += dt * v;
            }
            if rep > 0 {
                times.push(elapsed);
            }
        }
        results.push((route, median(times)));
    }
    println!(
        "\n### One control step (1,000 users, 20 UAVs, β = 10, warm-started, {} thread(s), median of {reps})\n",
        rayon::current_num_threads()
    );
    println!("| law | median (ms) | / Lyapunov |");
    println!("|---|---:|---:|");
    let lyapunov = results[2].1;
    for (route, t) in results {
        let name = match route {
            Route::Batched => {
                "tracking (solve, adjoint, dense H and Mκ in one batch of 41, eigen-solve)"
            }
            Route::Columns => "tracking, H by 40 single products and Mκ by one more",
            Route::Lyapunov => "Lyapunov (solve, adjoint, u(F))",
        };
        println!("| {name} | {:.3} | {:.2} |", 1e3 * t, t / lyapunov);
    }
    Ok(())
}

fn sampled(_: &Options) -> parasdm::Result<()> {
    let users = [
        [0.0, 1.0],
        [1.0, -1.0],
        [-1.0, -0.5],
        [2.0, 2.0],
        [-2.0, 1.5],
        [0.5, 3.0],
    ];
    let motion = vec![
        Some(Dynamics::Circular {
            center: [0.0, 0.0],
            angular_speed: 0.8,
        }),
        Some(Dynamics::ConstantVelocity {
            velocity: vec![0.3, 0.1],
        }),
        Some(Dynamics::Circular {
            center: [-1.0, 0.0],
            angular_speed: -1.2,
        }),
        Some(Dynamics::ConstantVelocity {
            velocity: vec![-0.2, 0.2],
        }),
        Some(Dynamics::Circular {
            center: [-2.0, 0.0],
            angular_speed: 0.5,
        }),
        None,
    ];
    let model = RelayNetwork::uav(&users, motion, [5.0, 0.0], None, vec![[1.0, 0.5]])?;
    let beta = 1.0;
    let periods: [f64; 4] = [0.2, 0.1, 0.05, 0.025];
    let comps = model.parameters().components_with(Role::Manipulable);
    let mut table = Vec::new();
    for prediction in [true, false] {
        let mut errors = Vec::new();
        for &h in &periods {
            let settings = SimulationSettings::default()
                .beta(beta)
                .law(ControlLaw::Tracking {
                    gain: 1.0,
                    sampling: Some(Sampling::every(h).prediction(prediction)),
                })
                .horizon(2.0)
                .output_interval(h)
                .integrator(Integrator::Rk4 { step: 5e-3 });
            let sim = Simulator::new(&model).settings(settings).run()?;
            let mut worst = 0.0f64;
            let mut newton = LocalOptimizer::new(&model, &[], beta)?;
            for fr in sim.frames.iter().filter(|f| f.t >= 1.0 - 1e-9) {
                let x = newton.optimum(&fr.parameters)?.parameters;
                let off: Vec<f64> = comps.iter().map(|&i| fr.parameters[i] - x[i]).collect();
                worst = worst.max(norm(&off));
            }
            errors.push(worst);
        }
        let xs: Vec<f64> = periods.iter().map(|h| h.ln()).collect();
        let ys: Vec<f64> = errors.iter().map(|e| e.ln()).collect();
        let n = xs.len() as f64;
        let (mx, my) = (xs.iter().sum::<f64>() / n, ys.iter().sum::<f64>() / n);
        let sxy: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
        let sxx: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
        table.push((prediction, errors, sxy / sxx));
    }
    println!("\n### Sampled-data tracking (6 users, 1 UAV, β = {beta}; largest error at the samples for t ∈ [1, 2], before the correction)\n");
    println!("| form | h = 0.2 | h = 0.1 | h = 0.05 | h = 0.025 | log–log slope |");
    println!("|---|---:|---:|---:|---:|---:|");
    for (prediction, errors, slope) in table {
        let name = if prediction {
            "prediction + 1 Newton correction"
        } else {
            "1 Newton correction only"
        };
        let cells: Vec<String> = errors.iter().map(|e| format!("{e:.2e}")).collect();
        println!("| {name} | {} | {slope:.2} |", cells.join(" | "));
    }
    Ok(())
}

/// The frames' speed-limit constraints of `bound`: `‖x_{k+1,b} - x_{k,b}‖ ≤ r` for every
/// manipulable block `b` and frame `k` (`x_0` fixed), on the free frames `x_1 … x_K`, each
/// the manipulable components of one frame in θ order.
struct FrameSteps {
    /// The block ranges within a frame's manipulable components.
    blocks: Vec<std::ops::Range<usize>>,
    /// `x_0`'s manipulable components.
    first: Vec<f64>,
    radius: f64,
}

impl FrameSteps {
    /// The Euclidean projection of the pairs `(k, k + 1)` with `k ≡ parity (mod 2)` onto
    /// their constraints (independent pairs: closed form; the pair with the fixed `x_0`
    /// moves `x_1` only).
    fn project_pairs(&self, x: &mut [Vec<f64>], parity: usize) {
        for k in (parity..=x.len()).step_by(2) {
            // pair (x_k, x_{k+1}) in the full numbering, x_0 fixed
            if k + 1 > x.len() {
                break;
            }
            for b in &self.blocks {
                let a: Vec<f64> = if k == 0 {
                    self.first[b.clone()].to_vec()
                } else {
                    x[k - 1][b.clone()].to_vec()
                };
                let next = &x[k][b.clone()];
                let d: Vec<f64> = next.iter().zip(&a).map(|(n, a)| n - a).collect();
                let length = norm(&d);
                if length <= self.radius {
                    continue;
                }
                if k == 0 {
                    for (j, i) in b.clone().enumerate() {
                        x[0][i] = a[j] + d[j] * self.radius / length;
                    }
                } else {
                    let shift = 0.5 * (length - self.radius) / length;
                    for (j, i) in b.clone().enumerate() {
                        x[k - 1][i] += shift * d[j];
                        x[k][i] -= shift * d[j];
                    }
                }
            }
        }
    }

    /// The largest `‖x_{k+1,b} - x_{k,b}‖ - r` (≤ 0 feasible).
    fn violation(&self, x: &[Vec<f64>]) -> f64 {
        let mut worst = f64::NEG_INFINITY;
        for k in 0..x.len() {
            let a = if k == 0 { &self.first } else { &x[k - 1] };
            for b in &self.blocks {
                let d: Vec<f64> = b.clone().map(|i| x[k][i] - a[i]).collect();
                worst = worst.max(norm(&d) - self.radius);
            }
        }
        worst
    }

    /// One half of Dykstra's iteration: the projection of `x + correction` onto the pairs
    /// of `parity`, and the new correction (what that projection removed).
    fn dykstra_step(
        &self,
        x: &[Vec<f64>],
        correction: &mut [Vec<f64>],
        parity: usize,
    ) -> Vec<Vec<f64>> {
        let shifted: Vec<Vec<f64>> = x
            .iter()
            .zip(&*correction)
            .map(|(a, b)| a.iter().zip(b).map(|(a, b)| a + b).collect())
            .collect();
        let mut projected = shifted.clone();
        self.project_pairs(&mut projected, parity);
        for ((c, s), p) in correction.iter_mut().zip(&shifted).zip(&projected) {
            for ((ci, si), pi) in c.iter_mut().zip(s).zip(p) {
                *ci = si - pi;
            }
        }
        projected
    }

    /// The Euclidean projection of `y` onto the constraints: Dykstra's algorithm between the
    /// even pairs and the odd pairs (each set's projection in closed form).
    fn project(&self, y: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let mut x = y.to_vec();
        let zero = || vec![vec![0.0; y[0].len()]; y.len()];
        let (mut p, mut q) = (zero(), zero());
        for _ in 0..20_000 {
            let previous = x.clone();
            let z = self.dykstra_step(&x, &mut p, 0);
            x = self.dykstra_step(&z, &mut q, 1);
            let moved = x
                .iter()
                .zip(&previous)
                .flat_map(|(a, b)| a.iter().zip(b).map(|(a, b)| (a - b).abs()))
                .fold(0.0, f64::max);
            if moved <= 1e-12 && self.violation(&x) <= 1e-10 {
                break;
            }
        }
        x
    }
}

/// The mean of the frames' `𝒱` at `beta` and its gradient over the free frames' manipulable
/// components (one solver per frame, warm-started from its last solve).
struct FrameObjective<'m> {
    solvers: Vec<SoftSolver<'m>>,
    /// The frames' full parameter vectors (prescribed components fixed).
    frames: Vec<Vec<f64>>,
    manipulable: Vec<usize>,
}

impl<'m> FrameObjective<'m> {
    fn new(model: &'m dyn ParaSdm, beta: f64, frames: Vec<Vec<f64>>) -> parasdm::Result<Self> {
        let solvers = frames
            .iter()
            .map(|_| SoftSolver::new(model, beta, SoftSettings::default().tolerance(1e-13)))
            .collect::<parasdm::Result<_>>()?;
        Ok(Self {
            solvers,
            manipulable: model.parameters().components_with(Role::Manipulable),
            frames,
        })
    }

    /// The mean `𝒱` over every frame (`x_0` included) with the free frames at `x`, and the
    /// gradient with respect to `x`.
    fn at(&mut self, x: &[Vec<f64>]) -> parasdm::Result<(f64, Vec<Vec<f64>>)> {
        let frames = self.frames_at(x);
        self.over(&frames)
    }

    /// The mean `𝒱` over `frames` (full parameter vectors) and its gradient with respect to
    /// the manipulable components of all but the first.
    fn over(&mut self, frames: &[Vec<f64>]) -> parasdm::Result<(f64, Vec<Vec<f64>>)> {
        let n = frames.len() as f64;
        let (mut total, mut gradient) = (0.0, Vec::with_capacity(frames.len()));
        for (k, (solver, frame)) in self.solvers.iter_mut().zip(frames).enumerate() {
            let mut p = solver.model().parameters().clone();
            p.as_mut_slice().copy_from_slice(frame);
            solver.set_parameters(&p)?;
            total += solver.solve()?.fixed_point.free_energy;
            if k > 0 {
                let g = solver.gradient()?;
                gradient.push(self.manipulable.iter().map(|&i| g[i] / n).collect());
            }
        }
        Ok((total / n, gradient))
    }

    /// The full parameter vectors of the frames with the free ones at `x`.
    fn frames_at(&self, x: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let mut frames = self.frames.clone();
        for (frame, xk) in frames.iter_mut().skip(1).zip(x) {
            for (&i, v) in self.manipulable.iter().zip(xk) {
                frame[i] = *v;
            }
        }
        frames
    }
}

/// Projected gradient on `objective` over the constraints `steps` from `start` (projected
/// first): the step `x⁺ = P(x - s∇f)` with `s` halved until
/// `f(x⁺) ≤ f(x) + ∇f·(x⁺ - x) + ‖x⁺ - x‖²/(2s)` and doubled after each accepted step;
/// stops when `f` falls by less than 1e-13 relative over 20 steps, or after `max_steps`.
/// Returns the free frames, `f` and the steps taken.
fn projected_gradient(
    objective: &mut FrameObjective,
    steps: &FrameSteps,
    start: &[Vec<f64>],
    max_steps: usize,
) -> parasdm::Result<(Vec<Vec<f64>>, f64, usize)> {
    let mut x = steps.project(start);
    let (mut value, mut gradient) = objective.at(&x)?;
    let mut s = 1.0;
    let mut history = vec![value];
    let mut taken = 0;
    while taken < max_steps {
        let accepted = loop {
            let trial: Vec<Vec<f64>> = x
                .iter()
                .zip(&gradient)
                .map(|(a, g)| a.iter().zip(g).map(|(a, g)| a - s * g).collect())
                .collect();
            let trial = steps.project(&trial);
            let (v, g) = objective.at(&trial)?;
            let (mut linear, mut square) = (0.0, 0.0);
            for ((t, a), gk) in trial.iter().zip(&x).zip(&gradient) {
                for ((t, a), g) in t.iter().zip(a).zip(gk) {
                    linear += g * (t - a);
                    square += (t - a) * (t - a);
                }
            }
            if v <= value + linear + square / (2.0 * s) {
                break Some((trial, v, g));
            }
            s *= 0.5;
            if s < 1e-12 {
                break None;
            }
        };
        let Some((y, v, g)) = accepted else { break };
        (x, value, gradient) = (y, v, g);
        taken += 1;
        s *= 2.0;
        history.push(value);
        if history.len() > 20 {
            let old = history[history.len() - 21];
            if old - value <= 1e-13 * value.abs() {
                break;
            }
        }
    }
    Ok((x, value, taken))
}

fn bound(o: &Options) -> parasdm::Result<()> {
    let (path, file, built) = model_file(o)?;
    if !built.constraints().is_empty() {
        return Err(parasdm::Error::InvalidArgument {
            name: "model file",
            reason: format!("{path}: the bound is for models without policy constraints"),
        });
    }
    let model = built.as_sdm();
    let base = format::simulation_settings_from(file.solver());
    let limit = base.speed_limit.ok_or(parasdm::Error::InvalidArgument {
        name: "model file",
        reason: format!("{path} has no speed limit"),
    })?;
    let dt: f64 = match base.integrator {
        Integrator::Rk4 { step } | Integrator::Euler { step } => step,
        Integrator::Adaptive { .. } => 0.01,
    };
    let horizon = base.horizon;
    let objective_beta = o.bound_beta.unwrap_or(base.beta);
    let layout = model.parameters();
    let manipulable = layout.components_with(Role::Manipulable);
    // the frame blocks as ranges of a frame's manipulable components
    let mut blocks = Vec::new();
    let mut start = 0;
    for (_, role, r) in layout.blocks() {
        if role == Role::Manipulable {
            blocks.push(start..start + r.len());
            start += r.len();
        }
    }
    let sim = Simulator::new(model)
        .settings(base.output_interval(dt))
        .run()?;
    let frame_gap = 0.1;
    let stride = (frame_gap / dt).round() as usize;
    let run_frames: Vec<Vec<f64>> = sim
        .frames
        .iter()
        .step_by(stride)
        .map(|f| f.parameters.clone())
        .collect();
    let samples = o.samples.unwrap_or(if o.quick { 200 } else { 1000 });
    let (optimum, worst_residual) = newton_path(
        model,
        &[],
        base.beta,
        &sim,
        &sim.frames[0].parameters,
        (0.0, horizon),
        samples,
    )?;
    let newton_stride = (samples as f64 * frame_gap / horizon).round() as usize;
    let newton_frames: Vec<Vec<f64>> = optimum
        .iter()
        .step_by(newton_stride)
        .map(|(_, x)| x.clone())
        .collect();
    let manipulable_of = |frames: &[Vec<f64>]| -> Vec<Vec<f64>> {
        frames[1..]
            .iter()
            .map(|f| manipulable.iter().map(|&i| f[i]).collect())
            .collect()
    };
    let steps = FrameSteps {
        blocks,
        first: manipulable.iter().map(|&i| run_frames[0][i]).collect(),
        radius: frame_gap * limit,
    };
    let hard_beta = 1e4;
    let mut hard = HardCost::new(model, &[], hard_beta)?;
    let mut hard_costs = |frames: &[Vec<f64>]| -> parasdm::Result<Vec<f64>> {
        frames.iter().map(|x| hard.at(x)).collect()
    };
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    let newton_hard = hard_costs(&newton_frames)?;
    let run_hard = hard_costs(&run_frames)?;
    // the first frame fixed at the annealed start, the others' prescribed parts the run's
    let mut objective = FrameObjective::new(model, objective_beta, run_frames.clone())?;
    let (newton_value, _) = objective.over(&newton_frames)?;
    let (run_value, _) = objective.over(&run_frames)?;
    println!(
        "\n### A bound on any speed-limited law ({}: {} frames {frame_gap} apart, ‖Δθ‖ ≤ {} per UAV between frames, objective the frames' mean 𝒱 at β = {objective_beta})\n",
        path.strip_prefix(concat!(env!("CARGO_MANIFEST_DIR"), "/"))
            .unwrap_or(&path),
        run_frames.len(),
        steps.radius
    );
    println!(
        "Newton reference: {} samples (worst final ‖F‖ {worst_residual:.1e}); its frames violate the step bound by up to {:.3}; the tracking run ({}) by {:.1e}. Hard cost: arg-min policy at β = {hard_beta:.0e}.\n",
        samples + 1,
        steps.violation(&manipulable_of(&newton_frames)).max(0.0),
        base.law,
        steps.violation(&manipulable_of(&run_frames)).max(0.0)
    );
    println!("| frames | steps | wall (s) | mean 𝒱 | vs Newton | mean hard cost | vs Newton |");
    println!("|---|---:|---:|---:|---:|---:|---:|");
    let row = |name: &str, taken: usize, wall: f64, value: f64, cost: &[f64]| {
        println!(
            "| {name} | {taken} | {wall:.1} | {value:.6} | {:+.4} % | {:.6} | {:+.4} % |",
            100.0 * (value / newton_value - 1.0),
            mean(cost),
            100.0 * (mean(cost) / mean(&newton_hard) - 1.0)
        );
    };
    row(
        "Newton reference (infeasible)",
        0,
        0.0,
        newton_value,
        &newton_hard,
    );
    row(
        &format!("tracking run, {}", base.law),
        0,
        0.0,
        run_value,
        &run_hard,
    );
    let max_steps = if o.quick { 100 } else { 2000 };
    let mut relaxed = Vec::new();
    for (name, start) in [
        (
            "relaxation from the Newton reference projected",
            &newton_frames,
        ),
        ("relaxation from the tracking run", &run_frames),
    ] {
        let clock = Instant::now();
        let (x, value, taken) =
            projected_gradient(&mut objective, &steps, &manipulable_of(start), max_steps)?;
        let frames = objective.frames_at(&x);
        let cost = hard_costs(&frames)?;
        row(name, taken, clock.elapsed().as_secs_f64(), value, &cost);
        relaxed.push((cost, steps.violation(&x).max(0.0), frames));
    }
    // where the gaps are: every frame's hard cost against the Newton frame's
    let best = relaxed
        .iter()
        .min_by(|a, b| mean(&a.0).total_cmp(&mean(&b.0)))
        .cloned()
        .unwrap_or_default();
    println!(
        "\nBest relaxation: largest step-bound excess {:.1e}. Per frame, hard cost minus the Newton frame's (t: tracking run, best relaxation), where either differs by more than 1e-3: {}\n",
        best.1,
        (0..newton_hard.len())
            .filter(|&k| (run_hard[k] - newton_hard[k]).abs().max((best.0[k] - newton_hard[k]).abs()) > 1e-3)
            .map(|k| format!(
                "{:.1}: {:+.3}, {:+.3}",
                k as f64 * frame_gap,
                run_hard[k] - newton_hard[k],
                best.0[k] - newton_hard[k]
            ))
            .collect::<Vec<_>>()
            .join("; ")
    );
    // are the relaxation's frames near other local optima? Newton from each, per frame
    let mut newton = LocalOptimizer::new(model, &[], base.beta)?;
    let polished: Vec<Vec<f64>> = best
        .2
        .iter()
        .map(|x| newton.optimum(x).map(|o| o.parameters))
        .collect::<parasdm::Result<_>>()?;
    let polished_hard = hard_costs(&polished)?;
    println!(
        "Newton from each of the best relaxation's frames (the local optimum nearest it): mean hard cost {:.6} ({:+.4} % against the reference); per frame, minus the Newton frame's, where it differs by more than 1e-3 (t: difference, distance from the relaxed frame): {}\n",
        mean(&polished_hard),
        100.0 * (mean(&polished_hard) / mean(&newton_hard) - 1.0),
        (0..newton_hard.len())
            .filter(|&k| (polished_hard[k] - newton_hard[k]).abs() > 1e-3)
            .map(|k| format!(
                "{:.1}: {:+.3}, {:.3}",
                k as f64 * frame_gap,
                polished_hard[k] - newton_hard[k],
                norm(
                    &manipulable
                        .iter()
                        .map(|&i| polished[k][i] - best.2[k][i])
                        .collect::<Vec<_>>()
                )
            ))
            .collect::<Vec<_>>()
            .join("; ")
    );
    Ok(())
}

fn main() {
    let o = options();
    let wants = |s: &str| o.sections.is_empty() || o.sections.iter().any(|x| x == s);
    type Section = fn(&Options) -> parasdm::Result<()>;
    let sections: [(&str, Section); 4] = [
        ("laws", laws),
        ("bound", bound),
        ("step", step),
        ("sampled", sampled),
    ];
    for (name, run) in sections {
        if wants(name) {
            if let Err(e) = run(&o) {
                println!("\n{name}: failed: {e}");
            }
        }
    }
}
