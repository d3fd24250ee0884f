//! The Anderson-accelerated centroid rounds (`AnnealSettings::acceleration_depth`) against
//! plain rounds (`acceleration_depth = 0`): the same annealed hard cost in fewer rounds, and
//! a free energy that no β step's rounds raise.

use parasdm::anneal::{AnnealResult, AnnealSettings, Annealer};
use parasdm::models::baselines::{kmeans, KMeansSettings};
use parasdm::models::clustering::Clustering;
use parasdm::models::instances::{gaussian_clusters, paired_clusters, uniform};
use parasdm::models::relay::RelayNetwork;
use parasdm::ParaSdm;

fn anneal(model: &dyn ParaSdm, depth: usize) -> AnnealResult {
    Annealer::new(model)
        .settings(AnnealSettings::default().acceleration_depth(depth))
        .run()
        .unwrap()
}

fn rounds(result: &AnnealResult) -> usize {
    result.log.iter().map(|s| s.parameter_iterations).sum()
}

/// Both runs end at the same hard cost to `tolerance` (relative; the rounds take other
/// paths, which may settle a split in another local minimum of the same depth), and no β
/// step of the accelerated run raised the free energy.
fn compare(model: &dyn ParaSdm, tolerance: f64) -> (AnnealResult, AnnealResult) {
    let (fast, plain) = (anneal(model, 5), anneal(model, 0));
    assert!(
        (fast.hard.cost - plain.hard.cost).abs() <= tolerance * plain.hard.cost,
        "accelerated {} vs plain {}",
        fast.hard.cost,
        plain.hard.cost
    );
    for step in &fast.log {
        let slack = 1e-12 * step.free_energy_start.abs().max(1.0);
        assert!(
            step.free_energy <= step.free_energy_start + slack,
            "β = {}: 𝒱 rose from {} to {}",
            step.beta,
            step.free_energy_start,
            step.free_energy
        );
    }
    (fast, plain)
}

#[test]
fn accelerated_clustering_ends_at_the_plain_rounds_hard_cost() {
    for (points, k) in [
        (gaussian_clusters(300, 6, 100.0, 4.0, 5), 6),
        (paired_clusters(300, 6, 100.0, 4.0, 0.6, 9), 6),
    ] {
        let model = Clustering::new(&points, k).unwrap();
        let (fast, plain) = compare(&model, 1e-4);
        assert!(
            rounds(&fast) < rounds(&plain),
            "{} rounds accelerated, {} plain",
            rounds(&fast),
            rounds(&plain)
        );
        let km = kmeans(&points, k, &KMeansSettings::default()).unwrap();
        assert!(
            fast.hard.cost <= km.cost * (1.0 + 1e-9),
            "{} vs k-means {}",
            fast.hard.cost,
            km.cost
        );
    }
}

#[test]
fn accelerated_small_cells_end_at_the_plain_rounds_hard_cost() {
    let users = uniform(150, 100.0, 3);
    let net = RelayNetwork::small_cells(&users, [0.0, 0.0], 5).unwrap();
    compare(&net, 1e-9);
}
