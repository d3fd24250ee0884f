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
//!   limit 2, horizon 4) against the exact local optimum (damped Newton to ‖F‖ ≤ 1e-12 at
//!   1,000 sample times, each from the last): share of saturated steps, median ‖F‖ for
//!   t ≥ 0.5, each UAV's flown length `Σ‖Δθ‖` over the RK4 steps (frames at every step)
//!   against the optimum's path length, mean hard cost at the 0.1 frames; a run that starts
//!   away from the optimum (the first law's first ‖F‖ ≤ 1e-3 after t = 0.5) is compared from
//!   that time on; `--model=FILE` runs another model file without policy constraints (its
//!   own step, horizon and speed limit);
//! * `step`: one control step (warm-started Bellman solve, adjoint, and for the tracking law
//!   the dense `H`, `Mκ` and the solve) for 1,000 users and 20 UAVs on one thread, both laws;
//! * `sampled`: the sampled-data law on a smooth instance (6 users on circles and lines, one
//!   UAV): error at the samples against Newton's optimum for h ∈ {0.2, 0.1, 0.05, 0.025},
//!   with and without prediction, and the log–log slopes.

use parasdm::dynamics::frame_by_frame::hard_cost_at;
use parasdm::dynamics::{
    feedback, tracking, ControlLaw, Dynamics, Integrator, Sampling, Simulation, SimulationSettings,
    Simulator, Stop,
};
use parasdm::models::relay::RelayNetwork;
use parasdm::models::uav::{UavMotion, UavScenario};
use parasdm::{format, ParaSdm, Parameters, Role, SoftSettings, SoftSolver};
use std::time::Instant;

struct Options {
    sections: Vec<String>,
    quick: bool,
    /// `--gain=K`: the tracking law's gains compared in `laws` (default: the file's).
    gains: Vec<f64>,
    /// `--model=FILE`: the model file of `laws` (default: `models/uav-network.json`).
    model: Option<String>,
}

fn options() -> Options {
    let mut o = Options {
        sections: Vec::new(),
        quick: false,
        gains: Vec::new(),
        model: None,
    };
    for arg in std::env::args().skip(1) {
        match arg.as_str() {
            "--quick" => o.quick = true,
            "--bench" => {}
            s if s.starts_with("--gain=") => match s["--gain=".len()..].parse() {
                Ok(k) => o.gains.push(k),
                Err(_) => eprintln!("ignoring {s}: not a number"),
            },
            s if s.starts_with("--model=") => o.model = Some(s["--model=".len()..].to_string()),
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

/// Damped Newton on `𝒱` over the manipulable components at the prescribed ones of `theta`,
/// from `theta`'s own: Levenberg–Marquardt shift of the tracking law's rule, backtracking on
/// `𝒱`; stops at `‖F‖ ≤ 1e-12` or when a step no longer lowers `𝒱`. Returns θ at the
/// optimum and its `‖F‖`.
fn newton(model: &dyn ParaSdm, beta: f64, theta: &[f64]) -> parasdm::Result<(Vec<f64>, f64)> {
    let settings = SoftSettings::default().tolerance(1e-14);
    let layout: Parameters = model.parameters();
    let comps = layout.components_with(Role::Manipulable);
    let mut p = layout.clone();
    let mut solver = SoftSolver::new(model, beta, settings)?;
    let mut at = |x: &[f64], solver: &mut SoftSolver| -> parasdm::Result<f64> {
        p.as_mut_slice().copy_from_slice(x);
        solver.set_parameters(&p)?;
        Ok(solver.solve()?.fixed_point.free_energy)
    };
    let mut x = theta.to_vec();
    let mut value = at(&x, &mut solver)?;
    let mut residual = f64::INFINITY;
    for _ in 0..60 {
        let mut h = solver.hessian()?;
        let g = h.gradient()?;
        let f: Vec<f64> = comps.iter().map(|&i| g[i]).collect();
        residual = norm(&f);
        if residual <= 1e-12 {
            break;
        }
        let block = h.manipulable_block()?;
        let mut step = vec![0.0; f.len()];
        let zero = vec![0.0; f.len()];
        if tracking(block.matrix.as_ref(), &zero, &f, 1.0, &mut step).is_none() {
            break;
        }
        let mut t = 1.0;
        let accepted = loop {
            let trial: Vec<f64> = {
                let mut y = x.clone();
                for (&i, s) in comps.iter().zip(&step) {
                    y[i] += t * s;
                }
                y
            };
            let v = at(&trial, &mut solver)?;
            if v <= value {
                break Some((trial, v));
            }
            t *= 0.5;
            if t < 1e-8 {
                break None;
            }
        };
        match accepted {
            Some((y, v)) => (x, value) = (y, v),
            None => {
                at(&x, &mut solver)?;
                break;
            }
        }
    }
    Ok((x, residual))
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

fn laws(o: &Options) -> parasdm::Result<()> {
    let default = concat!(env!("CARGO_MANIFEST_DIR"), "/models/uav-network.json");
    let path = o.model.as_deref().unwrap_or(default);
    let invalid = |e: format::FormatError| parasdm::Error::InvalidArgument {
        name: "model file",
        reason: e.to_string(),
    };
    let file = format::load(path).map_err(invalid)?;
    let built = file.build().map_err(invalid)?;
    if !built.constraints().is_empty() {
        return Err(parasdm::Error::InvalidArgument {
            name: "model file",
            reason: format!(
                "{path} has policy constraints; the exact optimum here is unconstrained Newton"
            ),
        });
    }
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
    let prescribed = layout.components_with(Role::Prescribed);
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
    for law in laws {
        let settings = base.law(law).output_interval(dt);
        let clock = Instant::now();
        let sim = Simulator::new(model).settings(settings).run()?;
        let wall = clock.elapsed().as_secs_f64();
        if sim.stop != Stop::Horizon {
            println!("{law} stopped early: {:?}", sim.stop);
        }
        rows.push((law, sim, wall));
    }
    // the comparison starts at t0 = 0, or, when the first law's run starts away from the
    // optimum (its first step with ‖F‖ ≤ 1e-3 after t = 0.5), at that step rounded up to the
    // 0.1 frames: before it the laws acquire the optimum, and Newton from the t = 0 positions
    // would follow another local optimum
    let sim = &rows[0].1;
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
    let spacing = if o.quick { 0.02 } else { 0.004 };
    let samples = ((horizon - t0) / spacing).round() as usize;
    let clock = Instant::now();
    let mut optimum = Vec::with_capacity(samples + 1);
    let mut worst_residual = 0.0f64;
    let mut x = sim
        .frames
        .iter()
        .find(|f| from_t0(f.t))
        .unwrap_or(&sim.frames[0])
        .parameters
        .clone();
    for k in 0..=samples {
        let t = t0 + spacing * k as f64;
        let at = prescribed_at(sim, t);
        for &i in &prescribed {
            x[i] = at[i];
        }
        let (y, residual) = newton(model, base.beta, &x)?;
        worst_residual = worst_residual.max(residual);
        x = y;
        optimum.push((t, x.clone()));
    }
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
    let soft = SoftSettings::default();
    let hard_beta = 1e4;
    let newton_stride = (0.1 / spacing).round() as usize;
    let newton_cost: Vec<f64> = optimum
        .iter()
        .step_by(newton_stride.max(1))
        .map(|(_, x)| hard_cost_at(model, x, hard_beta, soft))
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
        "Compared from t = {t0:.1}{}. Exact local optimum: damped Newton at {} sample times, each from the last (worst final ‖F‖ {worst_residual:.1e}, {newton_wall:.1} s); its path length per UAV {:?}. Hard cost: arg-min policy at β = {hard_beta:.0e} at the {} frames 0.1 apart; the Newton optimum's mean hard cost {:.6}.\n",
        if t0 > 0.0 {
            format!(" (the first law's run acquires the optimum, ‖F‖ ≤ 1e-3, at t = {acquired:.2})")
        } else {
            String::new()
        },
        samples + 1,
        optimum_length.iter().map(|l| format!("{l:.3}")).collect::<Vec<_>>(),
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
    println!("| law | wall (s) | steps | saturated steps | regularised steps | median ‖F‖, t ≥ {late_from:.1} | distance to the optimum per UAV, t ≥ {late_from:.1}: median / max | flown length per UAV | flown / optimum's path, per UAV | mean hard cost | vs Newton optimum |");
    println!("|---|---:|---:|---:|---:|---:|---|---|---|---:|---:|");
    for (law, sim, wall) in &rows {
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
            .map(|f| hard_cost_at(model, &f.parameters, hard_beta, soft))
            .collect::<parasdm::Result<_>>()?;
        println!(
            "| {law} | {wall:.2} | {} | {saturated} ({:.1} %) | {regularised} | {:.2e} | {} | {:?} | {:?} | {:.6} | {:+.4} % |",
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
            .take(12)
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
        if !causes.is_empty() && matches!(law, ControlLaw::Tracking { .. }) {
            println!(
                "\nSaturated tracking steps (first 12): {}\n",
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
            for fr in sim.frames.iter().filter(|f| f.t >= 1.0 - 1e-9) {
                let (x, _) = newton(&model, beta, &fr.parameters)?;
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

fn main() {
    let o = options();
    let wants = |s: &str| o.sections.is_empty() || o.sections.iter().any(|x| x == s);
    type Section = fn(&Options) -> parasdm::Result<()>;
    let sections: [(&str, Section); 3] = [("laws", laws), ("step", step), ("sampled", sampled)];
    for (name, run) in sections {
        if wants(name) {
            if let Err(e) = run(&o) {
                println!("\n{name}: failed: {e}");
            }
        }
    }
}
