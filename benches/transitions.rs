//! Benchmark of parameter-dependent transitions (docs/math.md §9): prints a markdown table.
//!
//! ```text
//! cargo bench --bench transitions                       # 10⁵ states
//! cargo bench --bench transitions -- --states=20000     # a quick run
//! ```
//!
//! On a random sparse model (4 actions per state, 4 successors per row, γ = 0.95, β = 2)
//! it times one step of a parameter sweep: move θ, solve the soft fixed point (warm-started
//! from the previous step) and take the adjoint gradient. Once with every row's probabilities
//! depending on θ (a softmax over the row's successors, refreshed in place at every move,
//! with the ∂p terms in the gradient), once with the same model frozen at its initial θ (no row
//! depends on θ), in the same process; the ratio is the figure (target ≤ 1.5).

use parasdm::models::random::{RandomModel, RandomModelSpec};
use parasdm::models::random_transitions::RandomTransitionModel;
use parasdm::{ParaSdm, Role, SoftSettings, SoftSolver};
use std::time::Instant;

const STEPS: usize = 5;
const BETA: f64 = 2.0;

/// Seconds per step (set θ, solve, adjoint gradient), the median of [`STEPS`] steps after
/// a first, untimed solve.
fn time_steps(model: &RandomTransitionModel) -> parasdm::Result<f64> {
    let mut solver = SoftSolver::new(model, BETA, SoftSettings::default())?;
    solver.solve()?;
    let mut params = model.parameters();
    let wind = params.environment_offset(0);
    let mut times = Vec::with_capacity(STEPS);
    for step in 0..STEPS {
        params.as_mut_slice()[wind] += 0.01 * (step as f64 + 1.0);
        let start = Instant::now();
        solver.set_parameters(&params)?;
        let values = solver.solve()?.fixed_point.values.clone();
        solver.set_warm_start(&values)?;
        let gradient = solver.gradient()?;
        std::hint::black_box(gradient);
        times.push(start.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    Ok(times[STEPS / 2])
}

fn main() -> parasdm::Result<()> {
    let states = std::env::args()
        .find_map(|a| a.strip_prefix("--states=").and_then(|v| v.parse().ok()))
        .unwrap_or(100_000usize);
    let spec = RandomModelSpec {
        states,
        terminal_states: states / 100,
        discount: 0.95,
        seed: 1,
        ..Default::default()
    };
    let base = RandomModel::new(spec);
    let dependent = RandomTransitionModel::new(base, 1.0, 3.0, Role::Manipulable);
    let frozen = dependent.frozen();
    let t_frozen = time_steps(&frozen)?;
    let t_dependent = time_steps(&dependent)?;
    println!("| states | rows | frozen (s/step) | dependent (s/step) | ratio |");
    println!("|---:|---:|---:|---:|---:|");
    println!(
        "| {states} | {} | {t_frozen:.3} | {t_dependent:.3} | {:.2} |",
        states * spec.actions_per_state,
        t_dependent / t_frozen
    );
    Ok(())
}
