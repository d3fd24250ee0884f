//! Static 5G small cells: place `K` cells between seeded users and a base station by
//! annealing (β grows geometrically, the cells follow the stationary points of `𝒱`).
//!
//! Prints the per-β log, the phase transitions (cells splitting apart), the final cell
//! positions, every user's route and the hard cost of the final deterministic policy.
//!
//! Run: `cargo run --release --example small_cells`.
// `!(x <= y)` is used on purpose (as in the crate): it is also true when x is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use parasdm::anneal::{AnnealSettings, Annealer};
use parasdm::models::instances::uniform;
use parasdm::models::relay::RelayNetwork;

/// Anneals a 30-user, 4-cell instance and prints the log and the routes.
pub fn main() -> Result<(), Box<dyn std::error::Error>> {
    let users = uniform(30, 10.0, 7);
    let base = [5.0, -3.0];
    let cells = 4;
    let net = RelayNetwork::small_cells(&users, base, cells)?;
    let settings = AnnealSettings::default()
        .beta_min(1e-2)
        .beta_max(1e3)
        .growth(1.5);
    let result = Annealer::new(&net).settings(settings).run()?;
    println!(
        "small cells: {} users, {cells} cells, base at {base:?}",
        users.len()
    );
    for note in &result.notes {
        println!("note: {note}");
    }
    println!(
        "{:>10} {:>14} {:>12} {:>10} {:>9}",
        "β", "free energy", "hard cost", "‖∇𝒱‖", "distinct"
    );
    for step in &result.log {
        let fmt = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.4}"));
        println!(
            "{:>10.3e} {:>14.4} {:>12} {:>10} {:>9}",
            step.beta,
            step.free_energy,
            fmt(step.hard_cost),
            step.gradient_norm
                .map_or("-".into(), |g| format!("{g:.1e}")),
            step.distinct_positions
        );
    }
    for t in &result.phase_transitions {
        println!(
            "phase transition at β = {:.3e}: {} → {} distinct cells",
            t.beta, t.from, t.to
        );
    }
    let cells_at = net.relay_positions(&result.parameters);
    for (j, y) in cells_at.iter().enumerate() {
        println!("cell {j} at ({:.3}, {:.3})", y[0], y[1]);
    }
    // routes: follow the deterministic policy from every user to the base
    let describe = |s: usize| {
        if s < net.num_users() {
            format!("user {s}")
        } else if s == net.base_state() {
            "base".to_string()
        } else {
            format!("cell {}", s - net.num_users())
        }
    };
    for u in 0..net.num_users() {
        let mut route = vec![describe(u)];
        let mut s = u;
        while let Some(a) = result.hard.policy[s] {
            s = net.target(a);
            route.push(describe(s));
            if route.len() > net.num_relays() + 2 {
                return Err(format!("route of user {u} does not reach the base").into());
            }
        }
        println!("{}", route.join(" → "));
    }
    println!("hard cost of the final routes: {:.4}", result.hard.cost);
    if !result.hard.cost.is_finite() {
        return Err("hard cost is not finite".into());
    }
    Ok(())
}
