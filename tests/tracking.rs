//! The prediction–correction tracking law (docs/math.md §8): `dF/dt = -K F` along the law
//! (finite differences of `F`, each from a fresh solve along the trajectory), the control
//! tending to the optimum's own velocity (against Newton's optimum at each time), the
//! regularisation where `H` is indefinite, the direction kept by the speed limit, the
//! sampled-data form's order in `h`, the bundled moving models under the new law, and the
//! exact local optimum it is measured against (with and without capacities).

use faer::Mat;
use parasdm::capacity::Constraint;
use parasdm::dynamics::{
    tracking, ControlLaw, Dynamics, Integrator, LocalOptimizer, Sampling, Simulation,
    SimulationSettings, Simulator, Stop, RIDGE,
};
use parasdm::models::relay::RelayNetwork;
use parasdm::{
    format, ConstrainedSettings, ConstrainedSolver, ParaSdm, Parameters, Role, SoftSettings,
    SoftSolver,
};

const BETA: f64 = 1.0;

/// Three users moving apart on smooth paths (two on circles, one at constant velocity), a
/// still base and one UAV: a smooth instance (one soft route mix, no switch).
fn smooth_network(uav: [f64; 2]) -> RelayNetwork {
    let users = [[0.0, 1.0], [1.0, -1.0], [-1.0, -0.5]];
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
    ];
    RelayNetwork::uav(&users, motion, [4.0, 0.0], None, vec![uav]).unwrap()
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// `F = ∂𝒱/∂θ₂` at θ, from a fresh solve.
fn manipulable_gradient(model: &dyn ParaSdm, theta: &[f64]) -> Vec<f64> {
    let mut solver =
        SoftSolver::new(model, BETA, SoftSettings::default().tolerance(1e-13)).unwrap();
    let mut p = solver.model().parameters().clone();
    p.as_mut_slice().copy_from_slice(theta);
    solver.set_parameters(&p).unwrap();
    solver.solve().unwrap();
    let g = solver.gradient().unwrap();
    p.components_with(Role::Manipulable)
        .iter()
        .map(|&i| g[i])
        .collect()
}

/// The local optimum of the manipulable components at the prescribed ones of `theta`, by
/// damped Newton from `theta`'s own to `‖F‖ ≤ 1e-12`.
fn newton_optimum(model: &dyn ParaSdm, theta: &[f64]) -> Vec<f64> {
    let layout: Parameters = model.parameters();
    let comps = layout.components_with(Role::Manipulable);
    let mut x = theta.to_vec();
    for _ in 0..50 {
        let mut solver =
            SoftSolver::new(model, BETA, SoftSettings::default().tolerance(1e-13)).unwrap();
        let mut p = layout.clone();
        p.as_mut_slice().copy_from_slice(&x);
        solver.set_parameters(&p).unwrap();
        solver.solve().unwrap();
        let mut h = solver.hessian().unwrap();
        let g = h.gradient().unwrap();
        let f: Vec<f64> = comps.iter().map(|&i| g[i]).collect();
        if norm(&f) <= 1e-12 {
            return comps.iter().map(|&i| x[i]).collect();
        }
        // Levenberg–Marquardt: the smallest doubling shift with a Cholesky factorisation
        let block = h.manipulable_block().unwrap();
        let mut shift = 0.0;
        let step = loop {
            match block.solve(&f, shift) {
                Ok(step) => break step,
                Err(_) => shift = (2.0 * shift).max(1e-3),
            }
        };
        for (&i, s) in comps.iter().zip(&step) {
            x[i] -= s;
        }
    }
    panic!("Newton did not converge");
}

fn run(model: &dyn ParaSdm, settings: SimulationSettings) -> Simulation {
    let sim = Simulator::new(model).settings(settings).run().unwrap();
    assert_eq!(sim.stop, Stop::Horizon, "{:?}", sim.stop);
    sim
}

fn tracking_law(gain: f64) -> ControlLaw {
    ControlLaw::Tracking {
        gain,
        sampling: None,
    }
}

/// Along the law, `F(t) = e^{-Kt} F(0)` component by component and its central difference
/// between frames is `-K F`; `F` at each frame comes from a fresh solve, not from the run.
#[test]
fn the_gradient_decays_exponentially_along_the_law() {
    let model = smooth_network([1.5, 1.0]);
    let gain = 3.0;
    let delta = 0.02;
    let settings = SimulationSettings::default()
        .beta(BETA)
        .law(tracking_law(gain))
        .horizon(1.0)
        .output_interval(delta)
        .integrator(Integrator::Rk4 { step: 5e-4 });
    let sim = run(&model, settings);
    let f: Vec<Vec<f64>> = sim
        .frames
        .iter()
        .map(|fr| manipulable_gradient(&model, &fr.parameters))
        .collect();
    let f0 = norm(&f[0]);
    assert!(f0 > 0.5, "start away from the optimum (‖F(0)‖ = {f0})");
    for (k, fk) in f.iter().enumerate() {
        let decay = (-gain * sim.frames[k].t).exp();
        let expected: Vec<f64> = f[0].iter().map(|x| x * decay).collect();
        let off = norm(
            &fk.iter()
                .zip(&expected)
                .map(|(a, b)| a - b)
                .collect::<Vec<_>>(),
        );
        assert!(
            off <= 1e-6 * f0,
            "t = {}: F {fk:?} vs {expected:?}",
            sim.frames[k].t
        );
    }
    for k in 1..f.len() - 1 {
        for ((next, prev), here) in f[k + 1].iter().zip(&f[k - 1]).zip(&f[k]) {
            let dfdt = (next - prev) / (2.0 * delta);
            let expected = -gain * here;
            // central difference of e^{-Kt}: relative error (K δ)²/6
            let tolerance = (gain * delta).powi(2) / 6.0 * 1.5 * expected.abs() + 1e-6 * f0;
            assert!(
                (dfdt - expected).abs() <= tolerance,
                "t = {}: dF/dt = {dfdt} vs -KF = {expected}",
                sim.frames[k].t
            );
        }
    }
    assert!(sim
        .steps
        .iter()
        .all(|s| !s.hessian_regularised && !s.saturated));
}

/// Once on the optimum, the UAV flies with it: its position is Newton's optimum at every
/// frame and its velocity the optimum's (central differences of both paths).
#[test]
fn the_control_tends_to_the_optimums_own_velocity() {
    let model = smooth_network([1.5, 1.0]);
    let delta = 0.05;
    let settings = SimulationSettings::default()
        .beta(BETA)
        .law(tracking_law(10.0))
        .horizon(2.0)
        .output_interval(delta)
        .integrator(Integrator::Rk4 { step: 5e-3 });
    let sim = run(&model, settings);
    let comps = model.parameters().components_with(Role::Manipulable);
    let flown: Vec<Vec<f64>> = sim
        .frames
        .iter()
        .map(|fr| comps.iter().map(|&i| fr.parameters[i]).collect())
        .collect();
    let optimum: Vec<Vec<f64>> = sim
        .frames
        .iter()
        .map(|fr| newton_optimum(&model, &fr.parameters))
        .collect();
    let settled = sim.frames.iter().position(|fr| fr.t >= 1.5).unwrap();
    let mut speed = 0.0f64;
    for k in settled..sim.frames.len() - 1 {
        let distance = norm(
            &flown[k]
                .iter()
                .zip(&optimum[k])
                .map(|(a, b)| a - b)
                .collect::<Vec<_>>(),
        );
        assert!(
            distance <= 1e-6,
            "t = {}: {distance:.3e} from the optimum",
            sim.frames[k].t
        );
        let v = |path: &[Vec<f64>]| -> Vec<f64> {
            (0..comps.len())
                .map(|i| (path[k + 1][i] - path[k - 1][i]) / (2.0 * delta))
                .collect()
        };
        let (u, v_star) = (v(&flown), v(&optimum));
        speed = speed.max(norm(&v_star));
        let off = norm(
            &u.iter()
                .zip(&v_star)
                .map(|(a, b)| a - b)
                .collect::<Vec<_>>(),
        );
        assert!(
            off <= 1e-5,
            "t = {}: u {u:?} vs the optimum's {v_star:?}",
            sim.frames[k].t
        );
    }
    assert!(speed > 0.05, "the optimum should move (speed {speed})");
    // the law's own control, as recorded, has the optimum's speed too
    let last = sim.steps.last().unwrap();
    let v_star = {
        let k = sim.frames.len() - 1;
        norm(
            &(0..comps.len())
                .map(|i| (optimum[k][i] - optimum[k - 1][i]) / delta)
                .collect::<Vec<_>>(),
        )
    };
    assert!(
        (last.control_norm - v_star).abs() <= 0.05 * v_star,
        "{} vs {v_star}",
        last.control_norm
    );
}

/// An indefinite `H` (one user at the tie of its two routes, large β: `H = diag(4, -28)`)
/// takes the Levenberg–Marquardt shift of the stated rule: `H + λI` has smallest eigenvalue
/// `ε max|λ_i|`, the control is `-(H + λI)⁻¹ b`; a zero `H` has no Newton direction.
#[test]
fn an_indefinite_hessian_is_shifted_by_the_stated_rule() {
    let h = Mat::from_fn(2, 2, |i, j| [[4.0, 0.0], [0.0, -28.0]][i][j]);
    let (f, m_kappa) = ([0.5, -0.25], [0.1, 0.2]);
    let gain = 2.0;
    let mut u = [0.0; 2];
    let step = tracking(h.as_ref(), &m_kappa, &f, gain, &mut u).unwrap();
    assert!(step.regularised());
    let shift = RIDGE * 28.0 + 28.0;
    assert!(
        (step.shift - shift).abs() <= 1e-12 * shift,
        "{}",
        step.shift
    );
    for i in 0..2 {
        let expected = -(m_kappa[i] + gain * f[i]) / (h[(i, i)] + shift);
        assert!((u[i] - expected).abs() <= 1e-12, "{u:?}");
    }
    // a positive definite, well-conditioned H is not shifted
    let spd = Mat::from_fn(2, 2, |i, j| [[4.0, 1.0], [1.0, 3.0]][i][j]);
    assert!(!tracking(spd.as_ref(), &m_kappa, &f, gain, &mut u)
        .unwrap()
        .regularised());
    assert!(tracking(Mat::<f64>::zeros(2, 2).as_ref(), &m_kappa, &f, gain, &mut u).is_none());
    let nan = Mat::from_fn(2, 2, |i, _| if i == 0 { f64::NAN } else { 1.0 });
    assert!(tracking(nan.as_ref(), &m_kappa, &f, gain, &mut u).is_none());
}

/// Started at the routes' tie, where `H` is indefinite, the closed loop flags the
/// regularised steps and stays finite everywhere; it leaves the tie and ends on a
/// positive definite `H`.
#[test]
fn regularised_steps_are_flagged_and_never_nan() {
    let model = RelayNetwork::uav(
        &[[0.0, 0.0]],
        vec![Some(Dynamics::ConstantVelocity {
            velocity: vec![0.0, 0.5],
        })],
        [4.0, 0.0],
        None,
        vec![[2.0, 2.0]],
    )
    .unwrap();
    let settings = SimulationSettings::default()
        .beta(2.0)
        .law(tracking_law(5.0))
        .horizon(1.0)
        .output_interval(0.1)
        .speed_limit(Some(3.0))
        .integrator(Integrator::Rk4 { step: 1e-2 });
    let sim = run(&model, settings);
    let first = &sim.steps[0];
    assert!(first.hessian_regularised, "the tie has an indefinite H");
    for s in &sim.steps {
        let values = [
            s.free_energy,
            s.grad_norm,
            s.control_norm,
            s.vdot_predicted,
            s.vdot_realised,
        ];
        assert!(values.iter().all(|v| v.is_finite()), "{s:?}");
        assert!(s.tracking_error.is_none_or(f64::is_finite));
    }
    for fr in &sim.frames {
        assert!(fr.parameters.iter().all(|v| v.is_finite()));
    }
    assert!(!sim.steps.last().unwrap().hessian_regularised);
}

/// Three still users and two UAVs far from their optimum (the laws ask for more than the
/// speed limits of the tests below).
fn two_uavs_far_off() -> RelayNetwork {
    RelayNetwork::uav(
        &[[0.0, 0.0], [1.0, 3.0], [5.0, 5.0]],
        vec![None, None, None],
        [8.0, 0.0],
        None,
        vec![[0.0, 4.0], [3.0, 1.0]],
    )
    .unwrap()
}

/// Under the Lyapunov law the speed limit scales a whole block: one Euler step with the limit
/// moves each UAV along the direction it moves without it, by exactly `limit · Δt` when it
/// was faster.
#[test]
fn saturation_keeps_each_blocks_direction() {
    let model = two_uavs_far_off();
    let dt = 1e-3;
    let limit = 0.5;
    let step = |speed_limit| {
        let settings = SimulationSettings::default()
            .beta(BETA)
            .law(ControlLaw::Lyapunov { k0: 1.0 })
            .horizon(dt)
            .output_interval(dt)
            .speed_limit(speed_limit)
            .integrator(Integrator::Euler { step: dt });
        run(&model, settings)
    };
    let (free, limited) = (step(None), step(Some(limit)));
    assert!(!free.steps[0].saturated || free.frames.len() == 2);
    let theta0 = &free.frames[0].parameters;
    let blocks: Vec<_> = model
        .parameters()
        .blocks()
        .filter(|(_, role, _)| *role == Role::Manipulable)
        .map(|(_, _, r)| r)
        .collect();
    let mut cut = 0;
    for block in blocks {
        let moved = |sim: &Simulation| -> Vec<f64> {
            block
                .clone()
                .map(|i| (sim.frames[1].parameters[i] - theta0[i]) / dt)
                .collect()
        };
        let (u_free, u_limited) = (moved(&free), moved(&limited));
        let speed = norm(&u_free);
        if speed > limit {
            cut += 1;
            for (a, b) in u_limited.iter().zip(&u_free) {
                assert!(
                    (a - b * limit / speed).abs() <= 1e-9 * speed,
                    "{u_limited:?} vs {u_free:?}"
                );
            }
        } else {
            assert_eq!(u_limited, u_free);
        }
    }
    assert!(cut >= 1, "some UAV should be faster than the limit");
    assert!(limited.steps.iter().any(|s| s.saturated));
}

/// Under the tracking law the speed limit raises the shift instead (a trust region per
/// block): one Euler step moves every UAV within the limit, the fastest at it, and the step
/// solves `(H + λ'I) u = -(Mκ + K F)` for one `λ' > 0`, checked with `H u` from a product of
/// the second-order adjoint at the start.
#[test]
fn the_speed_limit_raises_the_tracking_shift() {
    let model = two_uavs_far_off();
    let (dt, limit, gain) = (1e-4, 0.5, 10.0);
    let settings = SimulationSettings::default()
        .beta(BETA)
        .law(tracking_law(gain))
        .horizon(dt)
        .output_interval(dt)
        .speed_limit(Some(limit))
        .integrator(Integrator::Euler { step: dt });
    let sim = run(&model, settings);
    let layout = model.parameters();
    let comps = layout.components_with(Role::Manipulable);
    let theta0 = &sim.frames[0].parameters;
    let u: Vec<f64> = comps
        .iter()
        .map(|&i| (sim.frames[1].parameters[i] - theta0[i]) / dt)
        .collect();
    let speeds: Vec<f64> = u.chunks(2).map(norm).collect();
    assert!(
        speeds.iter().all(|&v| v <= limit * (1.0 + 1e-9)),
        "{speeds:?}"
    );
    let fastest = speeds.iter().copied().fold(0.0, f64::max);
    assert!((fastest - limit).abs() <= 1e-5 * limit, "{speeds:?}");
    // (H u + Mκ + K F) = -λ' u at the start (no prescribed motion: Mκ = 0)
    let mut solver =
        SoftSolver::new(&model, BETA, SoftSettings::default().tolerance(1e-13)).unwrap();
    solver.solve().unwrap();
    let mut h = solver.hessian().unwrap();
    let g = h.gradient().unwrap();
    let mut embedded = vec![0.0; layout.len()];
    for (&c, ui) in comps.iter().zip(&u) {
        embedded[c] = *ui;
    }
    let hu = h.product(&embedded).unwrap();
    let residual: Vec<f64> = comps.iter().map(|&c| hu[c] + gain * g[c]).collect();
    let shift = -residual.iter().zip(&u).map(|(r, v)| r * v).sum::<f64>() / norm(&u).powi(2);
    assert!(shift > 0.0, "λ' = {shift}");
    let off: Vec<f64> = residual
        .iter()
        .zip(&u)
        .map(|(r, v)| r + shift * v)
        .collect();
    assert!(
        norm(&off) <= 1e-6 * norm(&residual),
        "{off:?} vs {residual:?}"
    );
    assert!(sim.steps[0].saturated);
}

/// The sampled-data form on the smooth instance: the error at the samples (before the
/// correction, as the UAV holds it) against Newton's optimum falls like `h²` with the
/// prediction and like `h` without (least-squares log–log slopes over four periods).
#[test]
fn the_sampled_law_tracks_with_second_order_error_only_with_prediction() {
    let model = smooth_network([0.8, -0.2]);
    let periods: [f64; 4] = [0.2, 0.1, 0.05, 0.025];
    let error = |h: f64, prediction: bool| -> f64 {
        let sampling = Sampling::every(h).prediction(prediction);
        let settings = SimulationSettings::default()
            .beta(BETA)
            .law(ControlLaw::Tracking {
                gain: 1.0,
                sampling: Some(sampling),
            })
            .horizon(1.2)
            .output_interval(h)
            .integrator(Integrator::Rk4 { step: 5e-3 });
        let sim = run(&model, settings);
        let comps = model.parameters().components_with(Role::Manipulable);
        sim.frames
            .iter()
            .filter(|fr| fr.t >= 0.6 - 1e-9)
            .map(|fr| {
                let optimum = newton_optimum(&model, &fr.parameters);
                norm(
                    &comps
                        .iter()
                        .zip(&optimum)
                        .map(|(&i, o)| fr.parameters[i] - o)
                        .collect::<Vec<_>>(),
                )
            })
            .fold(0.0, f64::max)
    };
    let slope = |errors: &[f64]| {
        let xs: Vec<f64> = periods.iter().map(|h| h.ln()).collect();
        let ys: Vec<f64> = errors.iter().map(|e| e.ln()).collect();
        let (mx, my) = (xs.iter().sum::<f64>() / 4.0, ys.iter().sum::<f64>() / 4.0);
        let sxy: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
        let sxx: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
        sxy / sxx
    };
    let with: Vec<f64> = periods.iter().map(|&h| error(h, true)).collect();
    let without: Vec<f64> = periods.iter().map(|&h| error(h, false)).collect();
    let (s_with, s_without) = (slope(&with), slope(&without));
    assert!(s_with >= 1.8, "slope with prediction {s_with}: {with:?}");
    assert!(
        s_without <= 1.2,
        "slope without prediction {s_without}: {without:?}"
    );
    assert!(with[3] < without[3], "{with:?} vs {without:?}");
}

/// The bundled coverage model (a walking, an orbiting and a still blob) under the tracking
/// law with adaptive steps: no stall where the Lyapunov law slid (no `max_steps` stop; that
/// law needs more than 20,000 steps for t < 1), and the facilities end on the moving
/// optimum.
#[test]
fn coverage_under_adaptive_steps_finishes_with_the_tracking_law() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/models/coverage-moving.json");
    let file = format::load(path).unwrap();
    let model = file.build().unwrap();
    let settings = format::simulation_settings_from(file.solver())
        .law(ControlLaw::default())
        .max_steps(5_000)
        .integrator(Integrator::Adaptive {
            rtol: 1e-6,
            atol: 1e-8,
        });
    let sim = run(model.as_sdm(), settings);
    assert!(sim.steps.len() < 5_000);
    let last = sim.steps.last().unwrap();
    // from ‖F(0)‖ ≈ 400; the local error control (rtol 1e-6 on θ ≈ 10) bounds what is left
    assert!(last.grad_norm <= 1e-3, "‖F‖ = {}", last.grad_norm);
}

/// The capacity-limited UAV model under the tracking law (its `H` by differences of the
/// exact constrained gradient): every capacity holds at every step and `‖F‖` stays small.
#[test]
fn the_capacity_model_runs_under_the_tracking_law() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/models/uav-capacity.json");
    let file = format::load(path).unwrap();
    let model = file.build().unwrap();
    let settings = format::simulation_settings_from(file.solver()).horizon(0.2);
    assert!(matches!(settings.law, ControlLaw::Tracking { .. }));
    let sim = Simulator::new(model.as_sdm())
        .settings(settings)
        .constraints(model.constraints())
        .run()
        .unwrap();
    assert_eq!(sim.stop, Stop::Horizon);
    for s in &sim.steps {
        assert!(s.constraint_excess.unwrap() <= 1e-6, "{s:?}");
        assert!(s.grad_norm.is_finite() && s.control_norm.is_finite());
    }
}

/// Two still users and one UAV above a base: unconstrained, the UAV relays both users.
fn two_users() -> RelayNetwork {
    let users = [[0.0, 1.0], [0.5, 1.3]];
    RelayNetwork::uav(&users, vec![None; 2], [1.0, -3.0], None, vec![[0.9, 0.1]]).unwrap()
}

/// `∂𝒱/∂θ₂` by central differences of `𝒱` from fresh solves (`free_energy` at a full θ):
/// no adjoint involved.
fn differences_of(
    free_energy: &mut dyn FnMut(&[f64]) -> f64,
    theta: &[f64],
    comps: &[usize],
) -> Vec<f64> {
    let step = 1e-4;
    comps
        .iter()
        .map(|&i| {
            let mut x = theta.to_vec();
            x[i] += step;
            let up = free_energy(&x);
            x[i] -= 2.0 * step;
            (up - free_energy(&x)) / (2.0 * step)
        })
        .collect()
}

/// Without constraints the local optimum of `LocalOptimizer` is the stationary point the
/// test's own Newton (Cholesky with a doubling shift, no line search) finds, and central
/// differences of `𝒱` vanish there (while they do not at the start).
#[test]
fn the_local_optimum_is_stationary_by_differences_of_the_free_energy() {
    let model = two_users();
    let comps = model.parameters().components_with(Role::Manipulable);
    let start = model.parameters().as_slice().to_vec();
    let found = LocalOptimizer::new(&model, &[], BETA)
        .unwrap()
        .optimum(&start)
        .unwrap();
    assert!(found.residual <= 1e-10, "{found:?}");
    assert!(found.steps >= 2);
    let reference = newton_optimum(&model, &start);
    for (&i, r) in comps.iter().zip(&reference) {
        assert!(
            (found.parameters[i] - r).abs() < 1e-8,
            "{found:?} vs {reference:?}"
        );
    }
    let mut free_energy = |x: &[f64]| {
        let mut s =
            SoftSolver::new(&model, BETA, SoftSettings::default().tolerance(1e-13)).unwrap();
        let mut p = model.parameters();
        p.as_mut_slice().copy_from_slice(x);
        s.set_parameters(&p).unwrap();
        s.solve().unwrap().fixed_point.free_energy
    };
    assert!(norm(&differences_of(&mut free_energy, &start, &comps)) > 1e-2);
    let at = differences_of(&mut free_energy, &found.parameters, &comps);
    assert!(norm(&at) < 1e-6, "{at:?}");
}

/// Under a capacity that binds (the UAV may relay 1.2 users' worth, it would relay about 2)
/// the local optimum is that of the constrained `𝒱`: the exact constrained gradient of a
/// fresh solve and central differences of the constrained `𝒱` vanish there, the capacity
/// holds, and the optimum is not the unconstrained one.
#[test]
fn the_constrained_local_optimum_is_stationary_for_the_constrained_free_energy() {
    let model = two_users();
    let caps = [Constraint::Capacity {
        state: 2,
        capacity: 1.2,
    }];
    let comps = model.parameters().components_with(Role::Manipulable);
    let start = model.parameters().as_slice().to_vec();
    let found = LocalOptimizer::new(&model, &caps, BETA)
        .unwrap()
        .tolerance(1e-9)
        .unwrap()
        .optimum(&start)
        .unwrap();
    assert!(found.residual <= 1e-6, "{found:?}");
    let mut solver =
        ConstrainedSolver::new(&model, &caps, BETA, ConstrainedSettings::default()).unwrap();
    let at = |x: &[f64], solver: &mut ConstrainedSolver| {
        let mut p = model.parameters();
        p.as_mut_slice().copy_from_slice(x);
        solver.set_parameters(&p).unwrap();
        let solution = solver.solve().unwrap().clone();
        (solution, solver.gradient().unwrap())
    };
    let (solution, gradient) = at(&found.parameters, &mut solver);
    assert!(
        solution.loads[0] <= 1.2 + 1e-6 && solution.prices[0] > 1e-3,
        "{solution:?}"
    );
    let f: Vec<f64> = comps.iter().map(|&i| gradient[i]).collect();
    assert!(norm(&f) <= 1e-6, "{f:?}");
    let mut free_energy = |x: &[f64]| at(x, &mut solver).0.fixed_point.free_energy;
    assert!(norm(&differences_of(&mut free_energy, &start, &comps)) > 1e-2);
    let fd = differences_of(&mut free_energy, &found.parameters, &comps);
    assert!(norm(&fd) < 1e-5, "{fd:?}");
    let free = newton_optimum(&model, &start);
    let apart: Vec<f64> = comps
        .iter()
        .zip(&free)
        .map(|(&i, x)| found.parameters[i] - x)
        .collect();
    assert!(norm(&apart) > 1e-2, "{apart:?}");
}
