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
//! depends on θ), in the same process; the ratio is the figure (target ≤ 1.5). A third run
//! takes the ∂p terms through the trait's per-successor default instead of the model's
//! row-level `transition_gradient_row`. All three run twice: moving the wind ξ only (which
//! the frozen model does not read, so its warm solve has nothing to do), and moving ξ with
//! every ζ and η component (the costs of both models move). Each row splits the step into refresh (set θ), warm
//! solve (with its iteration count) and adjoint gradient.

use parasdm::models::random::{RandomModel, RandomModelSpec};
use parasdm::models::random_transitions::{PerSuccessor, RandomTransitionModel};
use parasdm::{ParaSdm, Role, SoftSettings, SoftSolver};
use std::time::Instant;

/// What moves at every step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Movement {
    /// The wind ξ only: the frozen model's costs and transitions stay put.
    Wind,
    /// The wind and every ζ, η component: the costs of both models move too.
    WindAndPositions,
}

/// Seconds of each phase of a step, medians over the steps.
#[derive(Debug, Clone, Copy)]
struct Step {
    total: f64,
    refresh: f64,
    solve: f64,
    gradient: f64,
    iterations: usize,
}

const STEPS: usize = 5;
const BETA: f64 = 2.0;

/// Seconds per step (set θ, solve, adjoint gradient) and per phase, the medians of
/// [`STEPS`] steps after a first, untimed solve.
fn time_steps(model: &dyn ParaSdm, movement: Movement) -> parasdm::Result<Step> {
    let mut solver = SoftSolver::new(model, BETA, SoftSettings::default())?;
    solver.solve()?;
    let mut params = model.parameters();
    let wind = params.environment_offset(0);
    let mut steps = Vec::with_capacity(STEPS);
    for step in 0..STEPS {
        let x = 0.01 * (step as f64 + 1.0);
        params.as_mut_slice()[wind] += x;
        if movement == Movement::WindAndPositions {
            let theta = params.as_mut_slice();
            for (i, t) in theta[..wind].iter_mut().enumerate() {
                *t += x * ((i as f64) * 0.61).sin();
            }
        }
        let start = Instant::now();
        solver.set_parameters(&params)?;
        let refreshed = Instant::now();
        let solution = solver.solve()?;
        let iterations = solution.fixed_point.iterations;
        let values = solution.fixed_point.values.clone();
        solver.set_warm_start(&values)?;
        let solved = Instant::now();
        let gradient = solver.gradient()?;
        std::hint::black_box(gradient);
        let end = Instant::now();
        steps.push(Step {
            total: (end - start).as_secs_f64(),
            refresh: (refreshed - start).as_secs_f64(),
            solve: (solved - refreshed).as_secs_f64(),
            gradient: (end - solved).as_secs_f64(),
            iterations,
        });
    }
    let median = |f: fn(&Step) -> f64| {
        let mut x: Vec<f64> = steps.iter().map(f).collect();
        x.sort_by(f64::total_cmp);
        x[STEPS / 2]
    };
    let mut iterations: Vec<usize> = steps.iter().map(|s| s.iterations).collect();
    iterations.sort_unstable();
    Ok(Step {
        total: median(|s| s.total),
        refresh: median(|s| s.refresh),
        solve: median(|s| s.solve),
        gradient: median(|s| s.gradient),
        iterations: iterations[STEPS / 2],
    })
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
    println!("| move | model | states | rows | s/step | refresh (s) | solve (s) | iterations | gradient (s) | ratio to frozen |");
    println!("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for (movement, label) in [
        (Movement::Wind, "ξ"),
        (Movement::WindAndPositions, "ξ, ζ, η"),
    ] {
        let t_frozen = time_steps(&frozen, movement)?;
        let t_dependent = time_steps(&dependent, movement)?;
        let t_per_successor = time_steps(&PerSuccessor(&dependent), movement)?;
        for (name, t) in [
            ("frozen", t_frozen),
            ("dependent, row-level ∂p", t_dependent),
            ("dependent, per-successor ∂p", t_per_successor),
        ] {
            println!(
                "| {label} | {name} | {states} | {} | {:.3} | {:.3} | {:.3} | {} | {:.3} | {:.2} |",
                states * spec.actions_per_state,
                t.total,
                t.refresh,
                t.solve,
                t.iterations,
                t.gradient,
                t.total / t_frozen.total
            );
        }
    }
    Ok(())
}
