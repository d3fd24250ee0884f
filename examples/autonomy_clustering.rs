//! Autonomy-aware clustering: a point told to go to facility j arrives at another facility k
//! with probability `ε softmax_k(−(a‖y_j − y_k‖² + b‖x_i − y_k‖²)/T)`, so the transitions move
//! with the facilities. Annealing with the exact gradient (∂p/∂θ included) against the same
//! run with the ∂p terms dropped, both scored with the true transitions.
//!
//! Run: `cargo run --release --example autonomy_clustering`.
// `!(x <= y)` is used on purpose (as in the crate): it is also true when x is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use parasdm::anneal::{AnnealSettings, Annealer, Splitting};
use parasdm::models::autonomy::{Autonomy, AutonomyClustering};
use parasdm::models::instances::gaussian_clusters;

/// Anneals 40 points in 3 blobs with 3 facilities, ε = 0.3, both ways, and prints the result.
pub fn main() -> Result<(), Box<dyn std::error::Error>> {
    let points = gaussian_clusters(40, 3, 10.0, 0.6, 3);
    let autonomy = Autonomy {
        epsilon: 0.3,
        facility_weight: 1.0,
        point_weight: 0.5,
        temperature: 1.0,
    };
    let exact = AutonomyClustering::new(&points, 3, autonomy)?;
    let dropped = exact.without_transition_gradient();
    let settings = AnnealSettings::default()
        .beta_min(1e-2)
        .beta_max(30.0)
        .growth(1.4)
        .splitting(Splitting::Random)
        .perturbation(1e-2)
        .max_parameter_iterations(30);
    println!(
        "autonomy-aware clustering: {} points, 3 facilities, {autonomy:?}",
        points.len()
    );
    for (name, model) in [("exact ∂p", &exact), ("∂p dropped", &dropped)] {
        let result = Annealer::new(model).settings(settings).run()?;
        let facilities = exact.facility_positions(&result.parameters);
        let cost = exact.expected_hard_cost(&facilities);
        println!("{name:>11}: expected hard cost {cost:.4}, facilities {facilities:.3?}");
        // the annealer's hard routes (least soft Λ) read the same true transitions, so they
        // cannot beat the best route of every point
        if !(cost <= result.hard.cost * (1.0 + 1e-9)) {
            return Err(format!(
                "expected hard cost {cost} above the annealer's hard cost {}",
                result.hard.cost
            )
            .into());
        }
    }
    Ok(())
}
