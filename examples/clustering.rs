//! Clustering as a para-SDM with **action** parameters: the K facilities are actions whose
//! positions `η_a` are manipulable. Annealing from all facilities at the centroid splits
//! them at phase transitions until they sit at the cluster centres.
//!
//! Run: `cargo run --release --example clustering`.
// `!(x <= y)` is used on purpose (as in the crate): it is also true when x is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use parasdm::anneal::{AnnealSettings, Annealer};
use parasdm::models::clustering::Clustering;
use parasdm::models::instances::gaussian_clusters;

/// Anneals 60 points in 3 Gaussian blobs with 3 facilities and prints the result.
pub fn main() -> Result<(), Box<dyn std::error::Error>> {
    let points = gaussian_clusters(60, 3, 10.0, 0.5, 3);
    let k = 3;
    let model = Clustering::new(&points, k)?;
    let settings = AnnealSettings::default()
        .beta_min(1e-3)
        .beta_max(1e3)
        .growth(1.3);
    let result = Annealer::new(&model).settings(settings).run()?;
    println!(
        "clustering: {} points, {k} facilities (action parameters η)",
        points.len()
    );
    println!("{:>10} {:>14} {:>9}", "β", "free energy", "distinct");
    for step in result.log.iter().step_by(4) {
        println!(
            "{:>10.3e} {:>14.4} {:>9}",
            step.beta, step.free_energy, step.distinct_positions
        );
    }
    for t in &result.phase_transitions {
        println!(
            "phase transition at β = {:.3e}: {} → {} facilities",
            t.beta, t.from, t.to
        );
    }
    let facilities = model.facility_positions(&result.parameters);
    let mut counts = vec![0usize; k];
    for s in 0..points.len() {
        if let Some(a) = result.hard.policy[s] {
            counts[a] += 1;
        }
    }
    for (a, y) in facilities.iter().enumerate() {
        println!(
            "facility {a} at ({:.3}, {:.3}) serving {} points",
            y[0], y[1], counts[a]
        );
    }
    let distortion = model.hard_cost(&facilities);
    println!(
        "hard cost Σ_i min_a ‖x_i - η_a‖² = {distortion:.4} (annealing reports {:.4})",
        result.hard.cost
    );
    if !((distortion - result.hard.cost).abs() <= 1e-6 * distortion.max(1.0)) {
        return Err("the hard cost of the routes and of the facilities disagree".into());
    }
    Ok(())
}
