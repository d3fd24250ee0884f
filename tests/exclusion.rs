//! Exclusion constraints (no-fly zones, a minimum separation): the geometry's invariants over
//! random zones, annealing against a brute-force search over a zone's boundary and the
//! first-order condition, the closed loop on the bundled no-fly model, and the file format's
//! errors.

use std::path::PathBuf;

use parasdm::anneal::{AnnealSettings, Annealer, ParameterUpdate};
use parasdm::dynamics::{ControlLaw, Integrator, SimulationSettings, Simulator};
use parasdm::format::{self, ModelFile};
use parasdm::model::{Exclusion, ExclusionConstraint, Zone};
use parasdm::models::clustering::Clustering;
use parasdm::{Error, ParaSdm, SoftSettings, SoftSolver};
use proptest::prelude::*;

/// The distance from `y` to the segment `a b`.
fn segment_distance(y: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let e = [b[0] - a[0], b[1] - a[1]];
    let s = (((y[0] - a[0]) * e[0] + (y[1] - a[1]) * e[1]) / (e[0] * e[0] + e[1] * e[1]))
        .clamp(0.0, 1.0);
    (y[0] - a[0] - s * e[0]).hypot(y[1] - a[1] - s * e[1])
}

/// Whether `y` is strictly inside `zone` by more than `tol`, computed by the winding of its
/// edges (polygon) or the distance to the centre (disc): independent of the library's
/// signed distance.
fn inside(zone: &Zone, y: [f64; 2], tol: f64) -> bool {
    match zone {
        Zone::Disc { centre, radius } => (y[0] - centre[0]).hypot(y[1] - centre[1]) < radius - tol,
        Zone::Polygon { vertices } => {
            let n = vertices.len();
            let signs: Vec<f64> = (0..n)
                .map(|i| {
                    let (a, b) = (vertices[i], vertices[(i + 1) % n]);
                    (b[0] - a[0]) * (y[1] - a[1]) - (b[1] - a[1]) * (y[0] - a[0])
                })
                .collect();
            let same_side = signs.iter().all(|s| *s > 0.0) || signs.iter().all(|s| *s < 0.0);
            let depth = (0..n)
                .map(|i| segment_distance(y, vertices[i], vertices[(i + 1) % n]))
                .fold(f64::INFINITY, f64::min);
            same_side && depth > tol
        }
    }
}

/// A convex polygon: `corners` points on an ellipse at sorted random angles, rotated and
/// shifted.
fn polygon(centre: [f64; 2], radii: [f64; 2], rotation: f64, angles: &[f64]) -> Zone {
    let mut a = angles.to_vec();
    a.sort_by(f64::total_cmp);
    let (c, s) = (rotation.cos(), rotation.sin());
    Zone::Polygon {
        vertices: a
            .iter()
            .map(|t| {
                let (x, y) = (radii[0] * t.cos(), radii[1] * t.sin());
                [centre[0] + c * x - s * y, centre[1] + s * x + c * y]
            })
            .collect(),
    }
}

/// Zones in disjoint cells of a 3 × 3 grid of side 4 (discs and polygons by `kinds`).
fn zone_strategy() -> impl Strategy<Value = Vec<Zone>> {
    prop::collection::vec(
        (
            0usize..9,
            any::<bool>(),
            0.3f64..1.5,
            0.3f64..1.5,
            0.0f64..6.3,
            prop::collection::vec(0.0f64..std::f64::consts::TAU, 3..8),
        ),
        1..5,
    )
    .prop_map(|specs| {
        let mut used = [false; 9];
        specs
            .into_iter()
            .filter(|(cell, ..)| !std::mem::replace(&mut used[*cell], true))
            .filter_map(|(cell, disc, r1, r2, rot, angles)| {
                let centre = [4.0 * (cell % 3) as f64 + 2.0, 4.0 * (cell / 3) as f64 + 2.0];
                if disc {
                    return Some(Zone::Disc { centre, radius: r1 });
                }
                // angles closer than 0.05 make a nearly degenerate corner: skip those draws
                let mut a = angles.clone();
                a.sort_by(f64::total_cmp);
                let gaps_ok = a.windows(2).all(|w| w[1] - w[0] > 0.05)
                    && a[0] + std::f64::consts::TAU - a[a.len() - 1] > 0.05;
                let spans = a.windows(2).all(|w| w[1] - w[0] < 3.0)
                    && a[0] + std::f64::consts::TAU - a[a.len() - 1] < 3.0;
                (gaps_ok && spans).then(|| polygon(centre, [r1, r2], rot, &a))
            })
            .collect()
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    #[test]
    fn filtered_velocities_never_point_inward_nor_grow(
        zones in zone_strategy(),
        picks in prop::collection::vec((0usize..16, 0.0f64..6.3, -1.0f64..1.0, -1.0f64..1.0), 1..6),
        separation in 0.0f64..0.8,
    ) {
        prop_assume!(!zones.is_empty());
        let exclusion = Exclusion::new(zones.clone(), separation).unwrap();
        // positions on zone boundaries (the boundary point in a random direction, found by
        // projecting a far point back), or free
        let positions: Vec<[f64; 2]> = picks
            .iter()
            .map(|&(which, angle, _, _)| {
                let z = &zones[which % zones.len()];
                let c = match z {
                    Zone::Disc { centre, .. } => *centre,
                    Zone::Polygon { vertices } => {
                        let n = vertices.len() as f64;
                        [vertices.iter().map(|v| v[0]).sum::<f64>() / n, vertices.iter().map(|v| v[1]).sum::<f64>() / n]
                    }
                };
                let single = Exclusion::new(vec![z.clone()], 0.0).unwrap();
                let mut y = [[c[0] + 1e-3 * angle.cos(), c[1] + 1e-3 * angle.sin()]];
                single.project(&mut y).unwrap();
                y[0]
            })
            .collect();
        let velocity: Vec<[f64; 2]> = picks.iter().map(|&(_, _, a, b)| [a, b]).collect();
        let mut filtered = velocity.clone();
        exclusion.filter_velocity(&positions, &mut filtered);
        let norm = |v: &[[f64; 2]]| v.iter().map(|x| x[0] * x[0] + x[1] * x[1]).sum::<f64>().sqrt();
        let fastest = |v: &[[f64; 2]]| v.iter().map(|x| x[0].hypot(x[1])).fold(0.0, f64::max);
        prop_assert!(norm(&filtered) <= norm(&velocity) * (1.0 + 1e-12));
        prop_assert!(fastest(&filtered) <= fastest(&velocity) * (1.0 + 1e-12));
        // no inward motion: a short step along the filtered velocity loses (to first order)
        // no margin of any constraint that is active now
        let h = 1e-4;
        let moved: Vec<[f64; 2]> = positions.iter().zip(&filtered).map(|(y, v)| [y[0] + h * v[0], y[1] + h * v[1]]).collect();
        for (j, y) in positions.iter().enumerate() {
            for z in &zones {
                let single = Exclusion::new(vec![z.clone()], 0.0).unwrap();
                let before = single.worst_margin(&[*y]).unwrap().1;
                if before.abs() <= 1e-9 {
                    let after = single.worst_margin(&[moved[j]]).unwrap().1;
                    prop_assert!(after - before >= -1e-10, "zone {z:?}: {before} → {after}");
                }
            }
        }
        if separation > 0.0 {
            for a in 0..positions.len() {
                for b in a + 1..positions.len() {
                    let d = |p: &[[f64; 2]]| (p[a][0] - p[b][0]).hypot(p[a][1] - p[b][1]);
                    if (d(&positions) - separation).abs() <= 1e-9 && d(&positions) > 1e-6 {
                        prop_assert!(d(&moved) - d(&positions) >= -1e-10);
                    }
                }
            }
        }
    }

    #[test]
    fn projection_lands_in_the_feasible_set(
        zones in zone_strategy(),
        points in prop::collection::vec((0.0f64..12.0, 0.0f64..12.0), 1..6),
        separation in 0.0f64..0.5,
    ) {
        let exclusion = Exclusion::new(zones.clone(), separation).unwrap();
        let mut y: Vec<[f64; 2]> = points.iter().map(|&(a, b)| [a, b]).collect();
        match exclusion.project(&mut y) {
            Ok(_) => {
                for p in &y {
                    for z in &zones {
                        prop_assert!(!inside(z, *p, 1e-8), "{p:?} inside {z:?}");
                    }
                }
                for a in 0..y.len() {
                    for b in a + 1..y.len() {
                        prop_assert!((y[a][0] - y[b][0]).hypot(y[a][1] - y[b][1]) >= separation - 1e-8);
                    }
                }
            }
            // zones in disjoint cells 4 apart leave room for every pair: no failure allowed
            Err(e) => prop_assert!(false, "{e}"),
        }
    }
}

/// Points around `(3, 3)`, one facility; the disc of radius 1 around `(3.3, 3.2)` covers their
/// centroid.
fn one_facility() -> (Clustering, Exclusion) {
    let points = [[2.0, 3.0], [4.0, 3.5], [3.0, 2.0], [3.5, 4.0], [2.5, 2.5]];
    let model = Clustering::new(&points, 1).unwrap();
    let zone = Exclusion::new(
        vec![Zone::Disc {
            centre: [3.3, 3.2],
            radius: 1.0,
        }],
        0.0,
    )
    .unwrap();
    (model, zone)
}

/// `𝒱` at facility position `y`, by a plain soft solve.
fn free_energy_at(model: &Clustering, y: [f64; 2], beta: f64) -> f64 {
    let mut p = model.parameters();
    p.eta_mut(0).copy_from_slice(&y);
    let mut solver = SoftSolver::new(model, beta, SoftSettings::default()).unwrap();
    solver.set_parameters(&p).unwrap();
    solver.solve().unwrap().fixed_point.free_energy
}

#[test]
fn annealing_puts_the_facility_on_the_boundary_at_the_best_point() {
    let (model, zone) = one_facility();
    let beta = 100.0;
    let settings = AnnealSettings::default().beta_min(1.0).beta_max(beta);
    let free = Annealer::new(&model).settings(settings).run().unwrap();
    let y_free = free.parameters.eta(0);
    assert!(
        (y_free[0] - 3.3).hypot(y_free[1] - 3.2) < 1.0,
        "the unconstrained optimum {y_free:?} lies in the zone"
    );
    // brute force over the boundary, then a golden-section refinement of the best bracket
    let on_circle = |t: f64| [3.3 + t.cos(), 3.2 + t.sin()];
    let v = |t: f64| free_energy_at(&model, on_circle(t), beta);
    let n = 720;
    let step = std::f64::consts::TAU / n as f64;
    let best = (0..n)
        .map(|k| k as f64 * step)
        .min_by(|a, b| v(*a).total_cmp(&v(*b)))
        .unwrap();
    let (mut lo, mut hi) = (best - step, best + step);
    let phi = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..60 {
        let (a, b) = (hi - phi * (hi - lo), lo + phi * (hi - lo));
        if v(a) < v(b) {
            hi = b;
        } else {
            lo = a;
        }
    }
    let reference = on_circle(0.5 * (lo + hi));
    for update in [ParameterUpdate::Centroid, ParameterUpdate::Gradient] {
        let result = Annealer::new(&model)
            .settings(settings.update(update))
            .exclusion(&zone)
            .run()
            .unwrap();
        let y = result.parameters.eta(0);
        assert!(
            ((y[0] - 3.3).hypot(y[1] - 3.2) - 1.0).abs() < 1e-9,
            "{update:?}: {y:?} is not on the boundary"
        );
        let tol = if update == ParameterUpdate::Centroid {
            1e-6
        } else {
            1e-4
        };
        assert!(
            (y[0] - reference[0]).hypot(y[1] - reference[1]) < tol,
            "{update:?}: {y:?}, the boundary search gives {reference:?}"
        );
        // first order: ∂𝒱/∂y is parallel to the outward normal (a positive multiple)
        let g = result.gradient.clone().unwrap();
        let o = model.parameters().eta_offset(0);
        let (gx, gy) = (g[o], g[o + 1]);
        let n = [y[0] - 3.3, y[1] - 3.2];
        let cross = gx * n[1] - gy * n[0];
        assert!(
            cross.abs() <= 10.0 * tol * gx.hypot(gy),
            "{update:?}: gradient ({gx}, {gy}) vs normal {n:?}"
        );
        assert!(gx * n[0] + gy * n[1] > 0.0);
    }
}

#[test]
fn annealing_keeps_facilities_apart_and_out_of_a_polygon() {
    // two clusters; a square covers the left one's centroid, the facilities must be 3 apart
    let mut points = Vec::new();
    for k in 0..6 {
        let t = k as f64;
        points.push([0.3 * t.cos(), 0.3 * t.sin()]);
        points.push([2.0 + 0.3 * t.cos(), 0.3 * t.sin()]);
    }
    let model = Clustering::new(&points, 2).unwrap();
    let square = Zone::Polygon {
        vertices: vec![[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]],
    };
    let exclusion = Exclusion::new(vec![square.clone()], 3.0).unwrap();
    let settings = AnnealSettings::default().beta_min(0.1).beta_max(100.0);
    let result = Annealer::new(&model)
        .settings(settings)
        .exclusion(&exclusion)
        .run()
        .unwrap();
    let y: Vec<[f64; 2]> = (0..2)
        .map(|a| [result.parameters.eta(a)[0], result.parameters.eta(a)[1]])
        .collect();
    for p in &y {
        assert!(!inside(&square, *p, 1e-9), "{p:?}");
    }
    assert!(
        (y[0][0] - y[1][0]).hypot(y[0][1] - y[1][1]) >= 3.0 - 1e-9,
        "{y:?}"
    );
}

fn bundled(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(name)
}

#[test]
fn users_walk_past_the_no_fly_zone_without_a_violation() {
    let parsed = format::load(bundled("uav-no-fly.json")).unwrap();
    let ModelFile::UavNetwork(spec) = &parsed else {
        panic!("a uav_network file")
    };
    let model = spec.compile().unwrap();
    let exclusion = model.exclusion().unwrap().clone();
    let settings = format::simulation_settings_from(parsed.solver())
        .horizon(2.5)
        .output_interval(0.05)
        .integrator(Integrator::Rk4 { step: 0.01 });
    let sim = Simulator::new(&model)
        .settings(settings)
        .exclusion(&exclusion)
        .run()
        .unwrap();
    assert_eq!(sim.exclusion_violations, 0);
    assert!(sim.filtered_steps > 0, "the filter never acted");
    let net = model.inner();
    let mut p = model.parameters();
    let mut closest = f64::INFINITY;
    for f in &sim.frames {
        p.as_mut_slice().copy_from_slice(&f.parameters);
        let uavs = net.relay_positions(&p);
        for (j, y) in uavs.iter().enumerate() {
            for z in exclusion.zones() {
                assert!(
                    !inside(z, *y, 1e-9),
                    "t = {}: uav-{} {y:?} in {z:?}",
                    f.t,
                    j + 1
                );
            }
            closest = closest.min(((y[0] - 5.0).hypot(y[1] - 1.0) - 1.5).abs());
            for other in &uavs[j + 1..] {
                assert!((y[0] - other[0]).hypot(y[1] - other[1]) >= 1.0 - 1e-9);
            }
        }
    }
    assert!(
        closest < 1e-6,
        "no UAV reached the disc's boundary ({closest})"
    );
    // without the constraints the same run flies a UAV through the disc
    let free = Simulator::new(&model).settings(settings).run().unwrap();
    let enters = free.frames.iter().any(|f| {
        p.as_mut_slice().copy_from_slice(&f.parameters);
        net.relay_positions(&p)
            .iter()
            .any(|y| inside(&exclusion.zones()[0], *y, 1e-3))
    });
    assert!(enters, "the zone is not in the way: the test shows nothing");
    // the report says so
    let report = format::simulation_report(&model, &sim);
    let record = report.exclusion.as_ref().unwrap();
    assert_eq!(record.violations, 0);
    assert!(record.worst_margin.unwrap() >= -1e-9);
    assert_eq!(report.zones.len(), 2);
}

#[test]
fn a_start_inside_a_zone_is_rejected_by_the_simulator() {
    let (model, zone) = one_facility();
    // the clustering model starts its facility at the centroid, inside the disc
    let err = Simulator::new(&model)
        .settings(SimulationSettings::default().horizon(0.1))
        .exclusion(&zone)
        .run()
        .unwrap_err();
    assert!(
        matches!(
            err,
            Error::Excluded {
                constraint: ExclusionConstraint::Zone {
                    position: 0,
                    zone: 0
                },
                ..
            }
        ),
        "{err}"
    );
}

fn uav_file(exclusion: &str, uavs: &str) -> String {
    format!(
        r#"{{"format": "parasdm/1", "kind": "uav_network",
          "users": [{{"position": [0, 4]}}, {{"position": [2, 4]}}],
          "base": {{"position": [1, -2]}}, {uavs},
          "exclusion": {exclusion}}}"#
    )
}

fn problems(text: &str) -> Vec<String> {
    let ModelFile::UavNetwork(spec) = format::parse(text).unwrap() else {
        panic!("a uav_network file")
    };
    spec.compile()
        .unwrap_err()
        .problems()
        .iter()
        .map(|p| p.path.clone())
        .collect()
}

#[test]
fn bad_exclusion_sections_name_their_paths() {
    let paths = problems(&uav_file(
        r#"{"zones": [{"polygon": [[0, 0], [2, 0], [1, 0.3], [2, 2], [0, 2]]},
                      {"disc": {"centre": [1, 1], "radius": -1}},
                      {"polygon": [[0, 0], [1, 0]]}],
            "min_separation": -0.5}"#,
        r#""uav_positions": [[1, 1]]"#,
    ));
    assert_eq!(
        paths,
        [
            "exclusion.zones[0].polygon",
            "exclusion.zones[1].disc.radius",
            "exclusion.zones[2].polygon",
            "exclusion.min_separation"
        ]
    );
    // explicit starts inside a zone or too close are rejected, naming the UAV
    let paths = problems(&uav_file(
        r#"{"zones": [{"disc": {"centre": [1, 1], "radius": 0.5}}], "min_separation": 1}"#,
        r#""uav_positions": [[1, 1.2], [3, 0], [3.5, 0]]"#,
    ));
    assert_eq!(paths, ["uav_positions[0]", "uav_positions[2]"]);
    // annealed starts are projected: the UAV's optimum (x₁ + x₂ + 3z)/5 = (1, 0.4) is inside
    // the disc
    let text = uav_file(
        r#"{"zones": [{"disc": {"centre": [1, 0.5], "radius": 0.5}}]}"#,
        r#""uavs": 1"#,
    );
    let ModelFile::UavNetwork(spec) = format::parse(&text).unwrap() else {
        panic!()
    };
    let model = spec.compile().unwrap();
    let y = model.inner().relay_positions(&model.parameters())[0];
    assert!(((y[0] - 1.0).hypot(y[1] - 0.5) - 0.5).abs() < 1e-9, "{y:?}");
    // an unknown zone shape is a parse error
    let text = uav_file(r#"{"zones": [{"square": [0, 0]}]}"#, r#""uavs": 1"#);
    assert!(format::parse(&text).is_err());
}

#[test]
fn two_uavs_drawn_together_stop_at_the_minimum_separation() {
    // two users side by side, one UAV each: both optima lie near (±0.1, 0), 0.2 apart
    let model = parasdm::models::relay::RelayNetwork::uav(
        &[[-0.2, 4.0], [0.2, 4.0]],
        vec![None, None],
        [0.0, -4.0],
        None,
        vec![[-1.5, 0.0], [1.5, 0.0]],
    )
    .unwrap();
    let apart = Exclusion::new(Vec::new(), 1.5).unwrap();
    // the Lyapunov law, which draws the two together within 3 time units unconstrained
    let settings = SimulationSettings::default()
        .law(ControlLaw::Lyapunov { k0: 1.0 })
        .horizon(3.0)
        .integrator(Integrator::Rk4 { step: 0.01 })
        .speed_limit(Some(2.0));
    let distance = |sim: &parasdm::Simulation| -> Vec<f64> {
        let mut p = model.parameters();
        sim.frames
            .iter()
            .map(|f| {
                p.as_mut_slice().copy_from_slice(&f.parameters);
                let y = model.relay_positions(&p);
                (y[0][0] - y[1][0]).hypot(y[0][1] - y[1][1])
            })
            .collect()
    };
    let free = Simulator::new(&model).settings(settings).run().unwrap();
    let closest_free = distance(&free).into_iter().fold(f64::INFINITY, f64::min);
    assert!(
        closest_free < 1.0,
        "unconstrained they come within {closest_free}"
    );
    let sim = Simulator::new(&model)
        .settings(settings)
        .exclusion(&apart)
        .run()
        .unwrap();
    assert_eq!(sim.exclusion_violations, 0);
    assert!(sim.filtered_steps > 0);
    let d = distance(&sim);
    assert!(d.iter().all(|&d| d >= 1.5 - 1e-9), "{d:?}");
    assert!((d.last().unwrap() - 1.5).abs() < 1e-6, "{d:?}");
}

#[test]
fn a_step_that_would_end_inside_a_zone_ends_on_its_boundary() {
    // the UAV's optimum (x + 2z)/3 = (0, -4/3) lies in the disc of radius 1 around (0, -1),
    // the constrained one at the disc's bottom (0, -2); steps of 0.1 at full speed from
    // (3, 0) cross the boundary between two steps
    let model = parasdm::models::relay::RelayNetwork::uav(
        &[[0.0, 4.0]],
        vec![None],
        [0.0, -4.0],
        None,
        vec![[3.0, 0.0]],
    )
    .unwrap();
    let disc = Exclusion::new(
        vec![Zone::Disc {
            centre: [0.0, -1.0],
            radius: 1.0,
        }],
        0.0,
    )
    .unwrap();
    let settings = SimulationSettings::default()
        .horizon(4.0)
        .integrator(Integrator::Euler { step: 0.05 })
        .speed_limit(Some(2.0));
    let sim = Simulator::new(&model)
        .settings(settings)
        .exclusion(&disc)
        .run()
        .unwrap();
    assert_eq!(sim.exclusion_violations, 0);
    let mut p = model.parameters();
    for f in &sim.frames {
        p.as_mut_slice().copy_from_slice(&f.parameters);
        let y = model.relay_positions(&p)[0];
        assert!(y[0].hypot(y[1] + 1.0) >= 1.0 - 1e-9, "t = {}: {y:?}", f.t);
    }
    let y = model.relay_positions(&p)[0];
    assert!(
        (y[0].hypot(y[1] + 1.0) - 1.0).abs() < 1e-9,
        "{y:?} is not on the boundary"
    );
    // it slid round the disc towards the constrained optimum at its bottom
    assert!(y[1] < -1.95, "{y:?} did not slide towards (0, -2)");
}

/// A position that is not a number violates every constraint (infinitely deep): it is never
/// taken for a feasible one.
#[test]
fn a_nan_position_is_never_feasible() {
    let exclusion = Exclusion::new(
        vec![Zone::Disc {
            centre: [0.0, 0.0],
            radius: 1.0,
        }],
        0.5,
    )
    .unwrap();
    let positions = [[3.0, 0.0], [f64::NAN, 0.0]];
    let (worst, gap) = exclusion.worst_margin(&positions).unwrap();
    assert_eq!(gap, f64::NEG_INFINITY);
    assert!(
        matches!(worst, ExclusionConstraint::Zone { position: 1, .. })
            || matches!(worst, ExclusionConstraint::Separation { second: 1, .. }),
        "{worst:?}"
    );
    match exclusion.check(&positions) {
        Err(Error::Excluded { depth, .. }) => assert_eq!(depth, f64::INFINITY),
        other => panic!("a NaN position passed the check: {other:?}"),
    }
    let violated = exclusion.violations(&positions);
    assert_eq!(violated.len(), 2, "{violated:?}");
    assert!(violated.iter().all(|(_, depth)| *depth == f64::INFINITY));
    // the finite position alone is feasible
    assert!(exclusion.check(&positions[..1]).is_ok());
}
