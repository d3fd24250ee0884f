//! The feedback law and the closed-loop simulator.

use parasdm::dynamics::feedback;
use parasdm::dynamics::Dynamics;
use parasdm::dynamics::{ControlLaw, Integrator, Sampling, SimulationSettings, Simulator, Stop};
use parasdm::models::random::{RandomModel, RandomModelSpec};
use parasdm::models::relay::RelayNetwork;
use parasdm::models::uav::{UavMotion, UavScenario};
use parasdm::{CostGradient, ParaSdm, Parameters, Role, SoftSettings, SoftSolver};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn law_identity_matches_a_finite_difference_of_the_free_energy(seed in any::<u64>(), k0 in 0.1f64..5.0, states in 6usize..25) {
        // d𝒱/dt = ∇𝒱 · θ̇ with θ̇ = [κ; u(F)]: compare the law's closed form with a central
        // difference of 𝒱 along θ̇
        let model = RandomModel::new(RandomModelSpec { states, discount: 0.9, seed, ..Default::default() });
        let mut solver = SoftSolver::new(&model, 3.0, SoftSettings::default().tolerance(1e-13)).unwrap();
        solver.solve().unwrap();
        let grad = solver.gradient().unwrap();
        let p = model.parameters();
        let mut theta_dot = vec![0.0; p.len()];
        model.prescribed_velocity(&p, 0.0, &mut theta_dot);
        let prescribed = p.components_with(Role::Prescribed);
        let manipulable = p.components_with(Role::Manipulable);
        let mut kappa = vec![0.0; p.len()];
        for &i in &prescribed { kappa[i] = theta_dot[i]; }
        let alpha: f64 = prescribed.iter().map(|&i| grad[i] * kappa[i]).sum();
        let f: Vec<f64> = manipulable.iter().map(|&i| grad[i]).collect();
        let mut u = vec![0.0; f.len()];
        let predicted = feedback(&f, alpha, k0, &mut u);
        let q: f64 = f.iter().map(|x| x * x).sum();
        prop_assert!((predicted - (-k0 * q - (alpha * alpha + q * q).sqrt())).abs() <= 1e-9 * (1.0 + predicted.abs()));
        for (&i, ui) in manipulable.iter().zip(&u) { kappa[i] = *ui; }
        let h = 1e-6;
        let at = |s: f64, solver: &mut SoftSolver| {
            let mut q = p.clone();
            for (x, d) in q.as_mut_slice().iter_mut().zip(&kappa) { *x += s * d; }
            solver.set_parameters(&q).unwrap();
            solver.solve().unwrap().fixed_point.free_energy
        };
        let fd = (at(h, &mut solver) - at(-h, &mut solver)) / (2.0 * h);
        prop_assert!((fd - predicted).abs() <= 1e-5 * (1.0 + predicted.abs()), "finite difference {fd} vs law {predicted}");
        prop_assert!(predicted <= -alpha.abs() + 1e-12);
    }

    #[test]
    fn law_is_zero_at_zero_and_lipschitz_when_alpha_is_not_positive(f in prop::collection::vec(-10.0f64..10.0, 1..8), alpha in -50.0f64..0.0, k0 in 0.01f64..10.0) {
        let mut u = vec![1.0; f.len()];
        prop_assert_eq!(feedback(&vec![0.0; f.len()], alpha, k0, &mut u), alpha);
        prop_assert!(u.iter().all(|x| *x == 0.0));
        feedback(&f, alpha, k0, &mut u);
        let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        prop_assert!(norm(&u) <= (1.0 + k0) * norm(&f) * (1.0 + 1e-12));
    }
}

/// One state with a manipulable scalar θ, one hop to a terminal of cost (θ - a)²: 𝒱 = (θ - a)²,
/// F = 2(θ - a), α = 0, so u = -(K₀ + 1) F and θ(t) = a + (θ₀ - a) e^{-2(K₀+1)t}.
struct Quadratic {
    a: f64,
    theta0: f64,
}

impl ParaSdm for Quadratic {
    fn num_states(&self) -> usize {
        2
    }
    fn num_actions(&self) -> usize {
        1
    }
    fn discount(&self) -> f64 {
        0.9
    }
    fn is_terminal(&self, s: usize) -> bool {
        s == 1
    }
    fn admissible_actions(&self, _s: usize, out: &mut Vec<usize>) {
        out.push(0)
    }
    fn transitions(&self, _s: usize, _a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
        out.push((1, 1.0))
    }
    fn parameters(&self) -> Parameters {
        let mut p = Parameters::new(2, 1, 1, 0);
        p.zeta_mut(0)[0] = self.theta0;
        p.set_state_role(0, Role::Manipulable);
        p
    }
    fn cost(&self, s: usize, _a: usize, _n: usize, p: &Parameters) -> f64 {
        (p.zeta(s)[0] - self.a).powi(2)
    }
    fn cost_gradient(&self, s: usize, _a: usize, _n: usize, p: &Parameters, g: &mut CostGradient) {
        g.add_zeta(s, &[2.0 * (p.zeta(s)[0] - self.a)]);
    }
}

#[test]
fn integrators_follow_the_closed_form_trajectory() {
    let model = Quadratic {
        a: 1.5,
        theta0: -2.0,
    };
    let k0 = 0.7;
    let exact = |t: f64| 1.5 + (-2.0 - 1.5) * (-2.0 * (k0 + 1.0) * t).exp();
    for (integrator, tol) in [
        (
            Integrator::Adaptive {
                rtol: 1e-9,
                atol: 1e-12,
            },
            1e-7,
        ),
        (Integrator::Rk4 { step: 1e-3 }, 1e-9),
        (Integrator::Euler { step: 1e-4 }, 2e-3),
    ] {
        let settings = SimulationSettings::default()
            .law(ControlLaw::Lyapunov { k0 })
            .horizon(1.0)
            .output_interval(0.1)
            .integrator(integrator);
        let sim = Simulator::new(&model).settings(settings).run().unwrap();
        assert_eq!(sim.stop, Stop::Horizon);
        assert_eq!(sim.frames.len(), 11);
        for frame in &sim.frames {
            let err = (frame.parameters[0] - exact(frame.t)).abs();
            assert!(
                err < tol,
                "{integrator:?} t={}: {} vs {}",
                frame.t,
                frame.parameters[0],
                exact(frame.t)
            );
        }
        assert!(sim
            .steps
            .windows(2)
            .all(|w| w[1].free_energy <= w[0].free_energy));
    }
}

#[test]
fn taylor_predictor_error_is_second_order() {
    // a user walking past a UAV: V(user) depends on V(UAV) through the soft minimum, so one
    // backup of the predicted values is not exact; its error is O(δθ²)
    let walk = Dynamics::ConstantVelocity {
        velocity: vec![1.0, 0.5],
    };
    let model = RelayNetwork::uav(
        &[[0.0, 0.0]],
        vec![Some(walk)],
        [3.0, 0.0],
        None,
        vec![[1.0, 1.0]],
    )
    .unwrap();
    let settings = SimulationSettings::default()
        .taylor(true)
        .horizon(0.2)
        .integrator(Integrator::Rk4 { step: 1e-2 })
        .beta(2.0)
        .soft(SoftSettings::default());
    let coarse = Simulator::new(&model).settings(settings).run().unwrap();
    let fine = Simulator::new(&model)
        .settings(settings.integrator(Integrator::Rk4 { step: 5e-3 }))
        .run()
        .unwrap();
    let worst = |s: &parasdm::dynamics::Simulation| {
        s.steps
            .iter()
            .map(|r| r.taylor_error.unwrap())
            .fold(0.0, f64::max)
    };
    let (c, f) = (worst(&coarse), worst(&fine));
    assert!(
        c > 0.0 && f < 0.35 * c && f > 0.15 * c,
        "halving the step should cut the Taylor error ~4×: {c} → {f}"
    );
}

#[test]
fn free_energy_never_rises_and_the_gradient_vanishes_once_users_stop() {
    let scenario = UavScenario {
        users: 12,
        uavs: 2,
        motion: UavMotion::StopAt {
            stop_time: 0.5,
            speed: 0.5,
        },
        ..Default::default()
    };
    let model = scenario.build().unwrap();
    let settings = SimulationSettings::default()
        .law(ControlLaw::Lyapunov { k0: 1.0 })
        .horizon(3.0)
        .output_interval(0.25)
        .speed_limit(Some(5.0))
        .beta(50.0)
        .soft(SoftSettings::default());
    let sim = Simulator::new(&model).settings(settings).run().unwrap();
    assert_eq!(sim.stop, Stop::Horizon);
    for w in sim.steps.windows(2) {
        if !w[1].saturated {
            assert!(
                w[1].free_energy <= w[0].free_energy + 1e-9 * w[0].free_energy.abs(),
                "𝒱 rose at t = {}",
                w[1].t
            );
        }
    }
    let first = sim.steps.first().unwrap().grad_norm;
    let last = sim.steps.last().unwrap().grad_norm;
    assert!(last < 1e-6 * first, "‖F‖ {first} → {last}");
    assert!(sim
        .steps
        .iter()
        .filter(|s| s.t > 0.6)
        .all(|s| s.alpha == 0.0));
}

#[test]
fn blow_up_is_detected_when_the_base_flies_away() {
    let walk_away = Dynamics::ConstantVelocity {
        velocity: vec![0.0, -3.0],
    };
    let model = RelayNetwork::uav(
        &[[0.0, 0.0], [1.0, 0.0]],
        vec![None, None],
        [0.5, -2.0],
        Some(walk_away),
        vec![[0.5, -1.0]],
    )
    .unwrap();
    let settings = SimulationSettings::default()
        .law(ControlLaw::Lyapunov { k0: 1.0 })
        .horizon(20.0)
        .max_control_norm(1e3)
        .beta(20.0)
        .soft(SoftSettings::default());
    let sim = Simulator::new(&model).settings(settings).run().unwrap();
    match sim.stop {
        Stop::BlowUp {
            alpha,
            control_norm,
            t,
            ..
        } => {
            assert!(alpha > 0.0 && control_norm > 1e3 && t < 20.0);
        }
        other => panic!("expected a blow-up, got {other:?}"),
    }
    // the same scenario with a speed limit runs to the horizon and says the guarantee is void
    // (saturated, the law switches direction at F = 0: fixed steps, adaptive ones chatter)
    let limited = settings
        .speed_limit(Some(2.0))
        .horizon(2.0)
        .integrator(Integrator::Rk4 { step: 1e-3 });
    let limited = Simulator::new(&model).settings(limited).run().unwrap();
    assert_eq!(limited.stop, Stop::Horizon);
    assert!(limited.guarantee_voided);
}

#[test]
fn bad_settings_are_rejected() {
    let model = Quadratic {
        a: 0.0,
        theta0: 1.0,
    };
    let default = SimulationSettings::default();
    for (bad, setting) in [
        (default.law(ControlLaw::Lyapunov { k0: 0.0 }), "k0"),
        (
            default.law(ControlLaw::Tracking {
                gain: -1.0,
                sampling: None,
            }),
            "gain",
        ),
        (
            default.law(ControlLaw::Tracking {
                gain: 1.0,
                sampling: Some(Sampling::every(f64::INFINITY)),
            }),
            "sampling_period",
        ),
        (default.horizon(f64::NAN), "horizon"),
        (default.output_interval(2.0), "output_interval"),
        (
            default.integrator(Integrator::Euler { step: -1.0 }),
            "integrator",
        ),
        (default.speed_limit(Some(0.0)), "speed_limit"),
        (default.max_steps(0), "max_control_norm"),
        (
            default.soft(SoftSettings::default().tolerance(0.0)),
            "tolerance",
        ),
    ] {
        assert!(bad.validate().is_err(), "{setting}");
        match Simulator::new(&model).settings(bad).run() {
            Err(parasdm::Error::InvalidSetting { name, .. }) => assert_eq!(name, setting),
            other => panic!("{setting}: expected an invalid setting, got {other:?}"),
        }
    }
    assert!(matches!(
        Simulator::new(&model).settings(default.beta(-1.0)).run(),
        Err(parasdm::Error::InvalidBeta { beta }) if beta == -1.0
    ));
}

#[test]
fn constrained_uav_simulation_keeps_every_capacity_at_every_step() {
    use parasdm::capacity::Constraint;
    // six users, two UAVs of capacity 1.5 each (the rest must hop to the base directly)
    let users = [
        [0.0, 0.0],
        [1.0, 0.2],
        [0.5, 1.0],
        [1.5, 1.0],
        [0.2, 1.8],
        [4.0, 0.5],
    ];
    let walk = |vx: f64| {
        Some(Dynamics::ConstantVelocity {
            velocity: vec![vx, 0.0],
        })
    };
    let motion = vec![walk(0.3), walk(0.3), walk(0.2), None, None, walk(-0.2)];
    let model = RelayNetwork::uav(
        &users,
        motion,
        [2.0, -4.0],
        None,
        vec![[0.8, 0.8], [3.5, 0.0]],
    )
    .unwrap();
    let caps: Vec<Constraint> = (0..2)
        .map(|j| Constraint::Capacity {
            state: model.relay_state(j),
            capacity: 1.5,
        })
        .collect();
    let settings = SimulationSettings::default()
        .horizon(0.5)
        .output_interval(0.1)
        .integrator(Integrator::Rk4 { step: 1e-2 })
        .speed_limit(Some(3.0))
        .beta(5.0)
        .soft(SoftSettings::default());
    let free = Simulator::new(&model).settings(settings).run().unwrap();
    let limited = Simulator::new(&model)
        .settings(settings)
        .constraints(&caps)
        .run()
        .unwrap();
    assert_eq!(limited.stop, Stop::Horizon);
    assert!(!limited.steps.is_empty());
    for step in &limited.steps {
        let excess = step
            .constraint_excess
            .expect("constrained runs report the excess");
        assert!(
            excess <= 1e-6,
            "capacity exceeded by {excess} at t = {}",
            step.t
        );
    }
    assert!(free.steps.iter().all(|s| s.constraint_excess.is_none()));
    // the limit binds: the constrained free energy is above the unconstrained one
    assert!(limited.steps[0].free_energy > free.steps[0].free_energy + 1e-6);
    // the Taylor predictor is refused with constraints rather than silently wrong
    let taylor = settings.taylor(true);
    assert!(matches!(
        Simulator::new(&model)
            .settings(taylor)
            .constraints(&caps)
            .run(),
        Err(parasdm::Error::InvalidSetting { name: "taylor", .. })
    ));
}

#[test]
fn a_run_that_cannot_fit_max_steps_is_refused_before_it_starts() {
    let err = |s: SimulationSettings| match s.validate() {
        Err(parasdm::Error::InvalidSetting { name, reason }) => (name, reason),
        other => panic!("expected an invalid setting, got {other:?}"),
    };
    // 10¹³ fixed steps of 0.01 to reach t = 10¹¹
    let (name, reason) = err(SimulationSettings::default()
        .horizon(1e11)
        .integrator(Integrator::Rk4 { step: 0.01 }));
    assert_eq!(name, "integrator");
    assert!(reason.contains("10000000000000 fixed steps"), "{reason}");
    // 4·10⁹ frames
    let (name, reason) = err(SimulationSettings::default()
        .horizon(4.0)
        .output_interval(1e-9));
    assert_eq!(name, "output_interval");
    assert!(reason.contains("4000000000 frames"), "{reason}");
    // exactly at the cap is allowed: 100 frames + 900 steps of an RK4 step 1/900 at t = 1
    let fits = SimulationSettings::default()
        .horizon(1.0)
        .output_interval(0.01)
        .integrator(Integrator::Rk4 { step: 1.0 / 900.0 })
        .max_steps(1000);
    assert!(fits.validate().is_ok());
    assert!(fits.max_steps(999).validate().is_err());
    // a sampled law steps once per period, whatever the integrator's own step
    let sampled = SimulationSettings::default()
        .horizon(1.0)
        .output_interval(0.1)
        .integrator(Integrator::Rk4 { step: 1e-6 })
        .law(ControlLaw::Tracking {
            gain: 10.0,
            sampling: Some(parasdm::dynamics::Sampling::every(0.01)),
        })
        .max_steps(110);
    assert!(sampled.validate().is_ok());
    assert!(sampled.max_steps(109).validate().is_err());
}
