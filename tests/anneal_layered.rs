//! Annealing an acyclic model by its one-pass evaluation (docs/math.md §10: the centroid
//! rounds and the hard polish of a model solved by components whose components are all
//! trivial) against the same anneal on the whole-model route, which solves, computes the
//! occupancy and re-routes through the generic solvers: the same log, parameters and hard
//! cost; and the polished result is a fixed point of Lloyd's rounds, checked directly.

use parasdm::anneal::{AnnealResult, AnnealSettings, Annealer};
use parasdm::models::clustering::Clustering;
use parasdm::models::instances::{gaussian_clusters, paired_clusters};
use parasdm::{Decomposition, ParaSdm};

fn anneal(model: &dyn ParaSdm, route: Decomposition) -> AnnealResult {
    let mut settings = AnnealSettings::default();
    settings.soft = settings.soft.decomposition(route);
    Annealer::new(model).settings(settings).run().unwrap()
}

/// Both routes take the same β steps and end at the same parameters and hard cost
/// (to rounding: the one-pass free energies equal the solver's to a few ulps, which can tip a
/// tie between an Anderson trial and the plain step).
#[test]
fn the_one_pass_anneal_follows_the_whole_model_route() {
    for (points, k) in [
        (gaussian_clusters(300, 6, 100.0, 4.0, 5), 6),
        (paired_clusters(240, 5, 100.0, 4.0, 0.6, 11), 5),
    ] {
        let model = Clustering::new(&points, k).unwrap();
        let (by, whole) = (
            anneal(&model, Decomposition::Components),
            anneal(&model, Decomposition::WholeModel),
        );
        assert!(
            (by.hard.cost - whole.hard.cost).abs() <= 1e-9 * whole.hard.cost,
            "one pass {} vs whole model {}",
            by.hard.cost,
            whole.hard.cost
        );
        assert_eq!(by.log.len(), whole.log.len());
        for (a, b) in by.log.iter().zip(&whole.log) {
            assert!(
                (a.beta - b.beta).abs() <= 1e-9 * b.beta,
                "β {} vs {}",
                a.beta,
                b.beta
            );
            assert!(
                (a.free_energy - b.free_energy).abs() <= 1e-9 * b.free_energy.abs().max(1.0),
                "β = {}: 𝒱 {} vs {}",
                a.beta,
                a.free_energy,
                b.free_energy
            );
        }
        for (x, y) in by
            .parameters
            .as_slice()
            .iter()
            .zip(whole.parameters.as_slice())
        {
            assert!((x - y).abs() <= 1e-6, "{x} vs {y}");
        }
    }
}

/// The polished facilities of the one-pass route are a fixed point of Lloyd's rounds: every
/// point's nearest facility is its route, each facility sits at the centroid of its points,
/// and the hard cost is the sum of the squared distances to the nearest facility.
#[test]
fn the_one_pass_polish_ends_at_a_lloyd_fixed_point() {
    let points = gaussian_clusters(400, 7, 100.0, 4.0, 21);
    let model = Clustering::new(&points, 7).unwrap();
    let result = anneal(&model, Decomposition::Components);
    let facilities = model.facility_positions(&result.parameters);
    let d2 = |x: &[f64; 2], y: &[f64; 2]| (x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2);
    let mut sums = vec![(0.0, [0.0; 2]); facilities.len()];
    for (i, x) in points.iter().enumerate() {
        let nearest = (0..facilities.len())
            .min_by(|&a, &b| d2(x, &facilities[a]).total_cmp(&d2(x, &facilities[b])))
            .unwrap();
        assert_eq!(result.hard.policy[i], Some(nearest), "point {i}");
        let (mass, sum) = &mut sums[nearest];
        *mass += 1.0;
        sum[0] += x[0];
        sum[1] += x[1];
    }
    for ((mass, sum), y) in sums.iter().zip(&facilities) {
        assert!(*mass > 0.0);
        for d in 0..2 {
            let centroid = sum[d] / mass;
            assert!(
                (y[d] - centroid).abs() <= 1e-9 * (1.0 + centroid.abs()),
                "{y:?}"
            );
        }
    }
    let cost = model.hard_cost(&facilities);
    assert!(
        (result.hard.cost - cost).abs() <= 1e-9 * cost,
        "{} vs {cost}",
        result.hard.cost
    );
}
