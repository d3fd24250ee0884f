//! Benchmark of autonomy-aware clustering (docs/math.md §9): prints a markdown table.
//!
//! ```text
//! cargo bench --bench autonomy                   # 200 points, K = 4
//! cargo bench --bench autonomy -- --points=60    # a quick run
//! ```
//!
//! Points in four Gaussian blobs (side 10, σ = 0.8) are served by K = 4 facilities whose
//! positions move the transitions (`a = 1`, `b = 0.5`, `T = 1`). Each instance (ε ∈ {0.1, 0.3,
//! 0.5} × seeds 1, 2, 3) is annealed twice from the centroid with the same schedule and
//! gradient steps: once with the exact gradient, once with the `∂p/∂θ` terms dropped (the
//! transitions recomputed at every step but treated as constant when the facilities move).
//! Both results are scored with the true transitions: the free energy `𝒱` at `beta_max` and
//! the expected hard cost `Σ_i min_j Σ_k p(k|i,j) ‖x_i − y_k‖²`.

use parasdm::anneal::{AnnealSettings, Annealer, Splitting};
use parasdm::models::autonomy::{Autonomy, AutonomyClustering};
use parasdm::models::instances::gaussian_clusters;
use parasdm::{Parameters, SoftSolver};
use std::time::Instant;

const K: usize = 4;
const BETA_MAX: f64 = 100.0;

/// The true free energy at `beta_max` and the expected hard cost of the facilities in `params`.
fn score(model: &AutonomyClustering, params: &Parameters) -> parasdm::Result<(f64, f64)> {
    let mut solver = SoftSolver::new(model, BETA_MAX, Default::default())?;
    solver.set_parameters(params)?;
    let free_energy = solver.solve()?.fixed_point.free_energy;
    let hard = model.expected_hard_cost(&model.facility_positions(params));
    Ok((free_energy, hard))
}

fn main() -> parasdm::Result<()> {
    let points_count = std::env::args()
        .find_map(|a| a.strip_prefix("--points=").and_then(|v| v.parse().ok()))
        .unwrap_or(200usize);
    let settings = AnnealSettings::default()
        .beta_min(1e-2)
        .beta_max(BETA_MAX)
        .growth(1.3)
        .splitting(Splitting::Random)
        .perturbation(1e-2)
        .max_parameter_iterations(50);
    println!(
        "| ε | seed | 𝒱 exact ∂p | 𝒱 ∂p dropped | hard exact ∂p | hard ∂p dropped | hard ratio (dropped/exact) | time exact (s) | time dropped (s) |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for epsilon in [0.1, 0.3, 0.5] {
        for seed in 1..=3u64 {
            let points = gaussian_clusters(points_count, K, 10.0, 0.8, seed);
            let autonomy = Autonomy {
                epsilon,
                facility_weight: 1.0,
                point_weight: 0.5,
                temperature: 1.0,
            };
            let exact = AutonomyClustering::new(&points, K, autonomy)?;
            let dropped = exact.without_transition_gradient();
            let run = |model: &AutonomyClustering| -> parasdm::Result<(Parameters, f64)> {
                let start = Instant::now();
                let result = Annealer::new(model).settings(settings.seed(seed)).run()?;
                Ok((result.parameters, start.elapsed().as_secs_f64()))
            };
            let (theta_exact, t_exact) = run(&exact)?;
            let (theta_dropped, t_dropped) = run(&dropped)?;
            // both scored with the true transitions (and the exact model's solver)
            let (v_exact, hard_exact) = score(&exact, &theta_exact)?;
            let (v_dropped, hard_dropped) = score(&exact, &theta_dropped)?;
            println!(
                "| {epsilon} | {seed} | {v_exact:.3} | {v_dropped:.3} | {hard_exact:.3} | {hard_dropped:.3} | {:.4} | {t_exact:.2} | {t_dropped:.2} |",
                hard_dropped / hard_exact
            );
        }
    }
    Ok(())
}
