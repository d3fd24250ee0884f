//! Dynamic clustering / coverage: moving points, facilities steered by the feedback law; in
//! Rust and through `parasdm simulate` on the bundled `models/coverage-moving.json`.

use std::path::PathBuf;
use std::process::{Command, Output};

use parasdm::dynamics::{ControlLaw, Integrator, SimulationSettings, Simulator, Stop};
use parasdm::dynamics::{Dynamics, Waypoint};
use parasdm::models::clustering::Clustering;
use parasdm::{ParaSdm, Role, SoftSettings};
use serde_json::Value;

fn sq(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

/// Two blobs of four points; the left blob walks up by 2 during t ∈ [0, 1] and stops.
fn walking_blobs() -> Clustering {
    let points = [
        [0.0, 0.0],
        [1.0, 0.0],
        [0.0, 1.0],
        [1.0, 1.0],
        [6.0, 0.0],
        [7.0, 0.5],
        [6.5, 1.0],
        [7.0, -0.5],
    ];
    let motion = points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            (i < 4).then(|| Dynamics::Waypoints {
                points: vec![
                    Waypoint {
                        t: 0.0,
                        position: p.to_vec(),
                    },
                    Waypoint {
                        t: 1.0,
                        position: vec![p[0], p[1] + 2.0],
                    },
                ],
            })
        })
        .collect();
    Clustering::with_facilities(&points, vec![[2.0, -1.0], [5.0, 2.0]])
        .unwrap()
        .with_motion(motion)
        .unwrap()
}

#[test]
fn moving_points_are_prescribed_and_facilities_manipulable() {
    let model = walking_blobs();
    let p = model.parameters();
    for s in 0..8 {
        let expected = if s < 4 { Role::Prescribed } else { Role::Fixed };
        assert_eq!(p.state_role(s), expected, "point {s}");
    }
    assert!((0..2).all(|a| p.action_role(a) == Role::Manipulable));
    let mut v = vec![0.0; p.len()];
    model.prescribed_velocity(&p, 0.5, &mut v);
    for s in 0..9 {
        let o = p.zeta_offset(s);
        let expected = if s < 4 { [0.0, 2.0] } else { [0.0, 0.0] };
        assert_eq!(&v[o..o + 2], &expected, "velocity of state {s}");
    }
    let wrong = Clustering::new(&[[0.0, 0.0]], 1)
        .unwrap()
        .with_motion(vec![None, None]);
    assert!(wrong.unwrap_err().to_string().contains("one per point"));
}

/// Once the points stop, the law drives ‖F‖ to zero: the facilities end at the fixed point of
/// the soft-centroid map `η_a = Σ_i p(a|i) x_i / Σ_i p(a|i)` with the Gibbs weights
/// `p(a|i) ∝ exp(-β ‖x_i - η_a‖²)`, computed here from the positions alone.
#[test]
fn facilities_follow_the_points_and_settle_at_the_soft_centroids() {
    let model = walking_blobs();
    let beta = 2.0;
    let settings = SimulationSettings::default()
        .horizon(8.0)
        .output_interval(1.0)
        // while the blob walks, the law slides along F ≈ 0 with α > 0: adaptive steps stall
        // there (see `the_adaptive_step_stalling_on_the_sliding_law_is_a_flagged_stop`)
        .integrator(Integrator::Rk4 { step: 0.01 })
        .beta(beta)
        .soft(SoftSettings::default());
    let sim = Simulator::new(&model).settings(settings).run().unwrap();
    assert_eq!(sim.stop, Stop::Horizon);
    assert!(!sim.guarantee_voided);
    // while no point moves (t > 1) the law guarantees d𝒱/dt ≤ 0 at every accepted step
    for w in sim.steps.windows(2).filter(|w| w[0].t > 1.0) {
        assert!(
            w[1].free_energy <= w[0].free_energy + 1e-9 * w[0].free_energy.abs(),
            "𝒱 rose at t = {}",
            w[1].t
        );
    }
    let last = sim.frames.last().unwrap();
    assert_eq!(last.t, 8.0);
    let mut params = model.parameters();
    params.as_mut_slice().copy_from_slice(&last.parameters);
    let points: Vec<[f64; 2]> = (0..8)
        .map(|s| [params.zeta(s)[0], params.zeta(s)[1]])
        .collect();
    // the walking blob arrived two units up (to within one step's travel: the waypoint law's
    // velocity jumps at t = 1, where a fixed-step integrator is only first-order accurate)
    assert!(
        (points[0][1] - 2.0).abs() < 0.02 && (points[3][1] - 3.0).abs() < 0.02,
        "{points:?}"
    );
    assert!(
        (points[4][0] - 6.0).abs() == 0.0,
        "the still blob did not move"
    );
    let eta = model.facility_positions(&params);
    let mut centroid = [[0.0; 2]; 2];
    let mut mass = [0.0; 2];
    for x in &points {
        let d: Vec<f64> = eta.iter().map(|y| sq(*x, *y)).collect();
        let dmin = d.iter().cloned().fold(f64::INFINITY, f64::min);
        let w: Vec<f64> = d.iter().map(|di| (-beta * (di - dmin)).exp()).collect();
        let z: f64 = w.iter().sum();
        for a in 0..2 {
            let p = w[a] / z;
            mass[a] += p;
            centroid[a][0] += p * x[0];
            centroid[a][1] += p * x[1];
        }
    }
    for a in 0..2 {
        let c = [centroid[a][0] / mass[a], centroid[a][1] / mass[a]];
        assert!(
            sq(c, eta[a]).sqrt() < 1e-6,
            "facility {a}: {:?} vs {c:?}",
            eta[a]
        );
    }
    // one facility per blob: facility 1 covers the walked blob, facility 2 the still one
    assert!(sq(eta[0], [0.5, 2.5]) < 0.01 && sq(eta[1], [6.625, 0.25]) < 0.01);
    let f0 = sim.steps.first().unwrap().grad_norm;
    let f1 = sim.steps.last().unwrap().grad_norm;
    assert!(f1 < 1e-6 * f0, "‖F‖ {f0} → {f1}");
}

/// The adaptive integrator on the same model: while the blob walks, the law slides along
/// `F ≈ 0` (α switching sign around 0), the step shrinks to ~1e-7 and the step cap stops
/// the run with a flagged stop naming the cause instead of running for minutes.
#[test]
fn the_adaptive_step_stalling_on_the_sliding_law_is_a_flagged_stop() {
    let model = walking_blobs();
    let settings = SimulationSettings::default()
        .law(ControlLaw::Lyapunov { k0: 1.0 })
        .horizon(8.0)
        .output_interval(1.0)
        .max_steps(20_000)
        .beta(2.0)
        .soft(SoftSettings::default());
    let sim = Simulator::new(&model).settings(settings).run().unwrap();
    let Stop::BlowUp { t, reason, .. } = &sim.stop else {
        panic!("expected a flagged stop, got {:?}", sim.stop);
    };
    assert!(*t < 1.0, "stalled while the points walk, at t = {t}");
    assert!(
        reason.contains("max_steps") && reason.contains("slides"),
        "{reason}"
    );
    assert_eq!(sim.steps.len(), 20_000);
}

fn bundled() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/coverage-moving.json")
}

fn simulate_cli(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_parasdm"))
        .arg("simulate")
        .arg(bundled())
        .args(args)
        .output()
        .expect("the binary runs")
}

#[test]
fn the_bundled_coverage_model_runs_and_reports_nearest_facility_assignments() {
    let dir = std::env::temp_dir().join(format!("parasdm-coverage-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let svg = dir.join("coverage.svg");
    let out = simulate_cli(&[
        "--quiet",
        "--svg",
        svg.to_str().unwrap(),
        "--times",
        "0,1.5,6",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["model"], "coverage-moving");
    assert_eq!(report["stop"]["kind"], "horizon");
    let frames = report["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 25, "t = 0, 0.25, …, 6");
    let pair = |v: &Value| [v[0].as_f64().unwrap(), v[1].as_f64().unwrap()];
    for frame in frames {
        let facilities: Vec<[f64; 2]> = frame["facilities"]
            .as_array()
            .unwrap()
            .iter()
            .map(pair)
            .collect();
        let points = frame["points"].as_array().unwrap();
        assert_eq!(points.len(), 90);
        for (i, x) in points.iter().map(pair).enumerate() {
            // the arg-min policy of a one-hop cost ‖x - η_a‖² is the nearest facility
            let nearest = (0..3)
                .min_by(|&a, &b| sq(x, facilities[a]).total_cmp(&sq(x, facilities[b])))
                .unwrap();
            assert_eq!(
                frame["assignment"][format!("point-{}", i + 1)],
                format!("facility-{}", nearest + 1),
                "t = {}",
                frame["t"]
            );
        }
    }
    // by the end every facility covers one blob of 30 points
    let last = &frames[24]["assignment"];
    for a in 1..=3 {
        let served = last
            .as_object()
            .unwrap()
            .values()
            .filter(|v| *v == &Value::from(format!("facility-{a}")))
            .count();
        assert_eq!(served, 30, "facility-{a}");
    }
    let picture = std::fs::read_to_string(&svg).unwrap();
    assert_eq!(picture.matches("class=\"uav\"").count(), 3 * 3, "3 panels");
    for t in ["t = 0,", "t = 1.5,", "t = 6,"] {
        assert!(picture.contains(t), "panel {t}");
    }
    assert!(!picture.contains("class=\"base\""));
    assert!(picture.contains("point (colour: its facility)"));
}

#[test]
fn panel_times_outside_the_run_are_a_usage_error() {
    let out = simulate_cli(&["--quiet", "--times", "0,99"]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("--times") && stderr.contains("99"),
        "{stderr}"
    );
}
