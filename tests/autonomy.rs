//! Autonomy-aware clustering (docs/math.md §9): its transition probabilities against the
//! formula evaluated directly, its gradient (with the ∂p terms) against central finite
//! differences, `ε = 0` against the plain clustering model, and its hard evaluation against
//! the expected hard cost computed by hand.

use parasdm::models::autonomy::{Autonomy, AutonomyClustering};
use parasdm::models::clustering::Clustering;
use parasdm::models::instances::gaussian_clusters;
use parasdm::soft::{LinearSolver, Method};
use parasdm::{CompiledModel, HardSettings, HardSolver, ParaSdm, SoftSettings, SoftSolver};

mod common;
use common::central_difference;

fn settings() -> SoftSettings {
    SoftSettings::default()
        .tolerance(1e-13)
        .method(Method::PolicyIteration)
        .linear_solver(LinearSolver::SparseLu)
}

fn autonomy(epsilon: f64) -> Autonomy {
    Autonomy {
        epsilon,
        facility_weight: 1.0,
        point_weight: 0.5,
        temperature: 2.0,
    }
}

fn instance(epsilon: f64, seed: u64) -> AutonomyClustering {
    let points = gaussian_clusters(12, 3, 6.0, 0.8, seed);
    let facilities = vec![[1.0, 2.0], [4.0, 1.5], [2.5, 4.5], [3.0, 3.0]];
    AutonomyClustering::with_facilities(&points, facilities, autonomy(epsilon)).unwrap()
}

fn squared(a: &[f64], b: &[f64]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

#[test]
fn probabilities_follow_the_softmax_formula() {
    let model = instance(0.3, 1);
    let compiled = CompiledModel::new(&model).unwrap();
    let p = model.parameters();
    let (n, k) = (model.points().len(), model.num_facilities());
    for i in 0..n {
        for j in 0..k {
            let r = compiled.row_of(i, j).unwrap();
            // unshifted exponentials: the distances here are small
            let u = |l: usize| {
                (-(squared(p.eta(j), p.eta(l)) + 0.5 * squared(p.zeta(i), p.eta(l))) / 2.0).exp()
            };
            let total: f64 = (0..k).filter(|&l| l != j).map(u).sum();
            for e in compiled.entries(r) {
                let l = compiled.successor(e) - n;
                let expected = if l == j { 0.7 } else { 0.3 * u(l) / total };
                let got = compiled.probability(e);
                assert!(
                    (got - expected).abs() < 1e-14,
                    "p({l}|{i},{j}) = {got}, formula {expected}"
                );
            }
        }
    }
}

#[test]
fn gradient_matches_finite_differences_and_needs_the_transition_terms() {
    for (epsilon, beta, seed) in [(0.1, 0.5, 1), (0.3, 2.0, 2), (0.5, 8.0, 3)] {
        let model = instance(epsilon, seed);
        let dropped = model.without_transition_gradient();
        let mut solver = SoftSolver::new(&model, beta, settings()).unwrap();
        solver.solve().unwrap();
        let gradient = solver.gradient().unwrap();
        let mut solver_dropped = SoftSolver::new(&dropped, beta, settings()).unwrap();
        solver_dropped.solve().unwrap();
        let partial = solver_dropped.gradient().unwrap();
        let base = model.parameters();
        let scale = gradient.iter().fold(1.0f64, |m, g| m.max(g.abs()));
        let (mut off, mut off_dropped) = (0.0f64, 0.0f64);
        // every facility component and the points' components
        for i in 0..base.eta_offset(0) + 2 * model.num_facilities() {
            if i >= 2 * model.points().len() && i < base.eta_offset(0) {
                continue; // the arrival states' ζ: unused
            }
            let fd = central_difference(&mut solver, &base, i, 1e-5);
            off = off.max((fd - gradient[i]).abs());
            off_dropped = off_dropped.max((fd - partial[i]).abs());
        }
        assert!(
            off <= 1e-6 * scale,
            "ε = {epsilon}, β = {beta}: gradient off by {off:e} (scale {scale})"
        );
        assert!(
            off_dropped >= 1e-3 * scale,
            "ε = {epsilon}: dropping ∂p should change the gradient (off by only {off_dropped:e})"
        );
    }
}

#[test]
fn zero_autonomy_is_plain_clustering() {
    let model = instance(0.0, 4);
    let facilities = model.facility_positions(&model.parameters());
    let plain = Clustering::with_facilities(model.points(), facilities).unwrap();
    for beta in [0.3, 3.0] {
        let mut a = SoftSolver::new(&model, beta, settings()).unwrap();
        let mut b = SoftSolver::new(&plain, beta, settings()).unwrap();
        let fa = a.solve().unwrap().fixed_point.free_energy;
        let fb = b.solve().unwrap().fixed_point.free_energy;
        assert!(
            (fa - fb).abs() <= 1e-10 * fb.abs().max(1.0),
            "β = {beta}: {fa} vs {fb}"
        );
        let (ga, gb) = (a.gradient().unwrap(), b.gradient().unwrap());
        let (pa, pb) = (model.parameters(), plain.parameters());
        let n = model.points().len();
        for f in 0..model.num_facilities() {
            for c in 0..2 {
                let (x, y) = (ga[pa.eta_offset(f) + c], gb[pb.eta_offset(f) + c]);
                assert!(
                    (x - y).abs() <= 1e-9 * y.abs().max(1.0),
                    "η_{f}[{c}]: {x} vs {y}"
                );
            }
        }
        for i in 0..2 * n {
            assert!(
                (ga[i] - gb[i]).abs() <= 1e-9 * gb[i].abs().max(1.0),
                "ζ component {i}"
            );
        }
    }
}

#[test]
fn hard_values_are_the_expected_hard_cost() {
    let model = instance(0.3, 5);
    let facilities = model.facility_positions(&model.parameters());
    let mut hard = HardSolver::new(&model, HardSettings::default()).unwrap();
    let values = hard.solve().unwrap().evaluation.values.clone();
    let total: f64 = values[..model.points().len()].iter().sum();
    let expected = model.expected_hard_cost(&facilities);
    assert!(
        (total - expected).abs() <= 1e-9 * expected,
        "{total} vs {expected}"
    );
}

#[test]
fn bad_autonomy_is_a_typed_error() {
    let points = [[0.0, 0.0]];
    for bad in [
        Autonomy {
            epsilon: 1.5,
            ..autonomy(0.1)
        },
        Autonomy {
            temperature: 0.0,
            ..autonomy(0.1)
        },
        Autonomy {
            point_weight: f64::NAN,
            ..autonomy(0.1)
        },
    ] {
        let err = AutonomyClustering::new(&points, 2, bad).unwrap_err();
        assert!(
            matches!(err, parasdm::Error::InvalidModel { .. }),
            "{err:?}"
        );
    }
}
