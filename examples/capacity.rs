//! Capacity-limited UAVs: the same relay network with a capacity on UAV 0's expected inflow.
//!
//! As the capacity shrinks below the number of users UAV 0 would serve unconstrained, its
//! price `λ` becomes positive and users are re-assigned (to the other UAV or straight to the
//! base); with enough
//! capacity the constraint is slack and the price is 0.
//!
//! Run: `cargo run --release --example capacity`.
// `!(x <= y)` is used on purpose (as in the crate): it is also true when x is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use parasdm::capacity::{ConstrainedSettings, ConstrainedSolver, Constraint};
use parasdm::model::params::Role;
use parasdm::models::relay::RelayNetwork;
use parasdm::{CompiledModel, SoftSettings, SoftSolver};

/// Inflow into state `r` under the row policy `policy` of `solver`'s model.
fn inflow(m: &CompiledModel, policy: &[f64], r: usize) -> f64 {
    (0..m.num_rows())
        .map(|row| {
            let p: f64 = m
                .entries(row)
                .filter(|&k| m.successor(k) == r)
                .map(|k| m.probability(k))
                .sum();
            p * policy[row]
        })
        .sum()
}

/// Solves the unconstrained and several capacity-limited fixed points and prints loads and
/// prices.
pub fn main() -> Result<(), Box<dyn std::error::Error>> {
    // 8 users, most of them near UAV 0
    let users = [
        [1.0, 4.0],
        [1.5, 5.0],
        [2.0, 4.5],
        [0.5, 5.5],
        [1.2, 3.5],
        [2.5, 5.2],
        [7.0, 4.0],
        [8.0, 5.0],
    ];
    let uavs = vec![[1.5, 3.0], [7.5, 3.0]];
    let base = [4.5, 0.0];
    let net = RelayNetwork::new(&users, uavs, base, 0.0, Role::Fixed)?;
    let beta = 5.0;
    let soft = SoftSettings {
        beta,
        ..Default::default()
    };
    let (u0, u1) = (net.relay_state(0), net.relay_state(1));

    let mut free = SoftSolver::new(&net, soft)?;
    let sol = free.solve()?.clone();
    let load0 = inflow(free.model(), &sol.fixed_point.policy, u0);
    println!(
        "relay network: {} users, 2 UAVs, base at {base:?}, β = {beta}",
        users.len()
    );
    println!(
        "unconstrained: load UAV 0 = {load0:.3}, UAV 1 = {:.3}, 𝒱 = {:.4}",
        inflow(free.model(), &sol.fixed_point.policy, u1),
        sol.fixed_point.free_energy
    );
    println!(
        "{:>9} {:>9} {:>9} {:>9} {:>12}",
        "capacity", "load 0", "load 1", "price λ", "𝒱"
    );
    let mut last_free_energy = sol.fixed_point.free_energy;
    for capacity in [8.0, load0.floor(), 4.0, 3.0, 2.0] {
        let caps = [Constraint::Capacity {
            state: u0,
            capacity,
        }];
        let settings = ConstrainedSettings {
            soft,
            ..Default::default()
        };
        let mut solver = ConstrainedSolver::new(&net, settings, &caps)?;
        let c = solver.solve()?.clone();
        let load = inflow(solver.model(), &c.fixed_point.policy, u0);
        let load1 = inflow(solver.model(), &c.fixed_point.policy, u1);
        println!(
            "{capacity:>9.3} {load:>9.3} {load1:>9.3} {:>9.4} {:>12.4}",
            c.prices[0], c.fixed_point.free_energy
        );
        if !(load <= capacity + 1e-6) {
            return Err(format!("load {load} exceeds capacity {capacity}").into());
        }
        if capacity < load0 - 1e-3 && !(c.prices[0] > 0.0) {
            return Err(format!("binding capacity {capacity} has no price").into());
        }
        // tighter capacities can only cost more
        if !(c.fixed_point.free_energy >= last_free_energy - 1e-8 * last_free_energy.abs()) {
            return Err("𝒱 fell as the capacity tightened".into());
        }
        last_free_energy = c.fixed_point.free_energy;
    }
    Ok(())
}
