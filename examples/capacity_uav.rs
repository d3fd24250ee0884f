//! Capacity-limited moving UAVs: the paper's moving multi-UAV network where each UAV may take
//! at most `c` units of expected inflow per step, `Σ_{s,a} p(uav|s,a) μ(a|s) ≤ c`.
//!
//! The UAVs start at the capacity-constrained annealed solution of the t = 0 snapshot
//! ([`anneal_constrained`]); the users then walk while the UAVs follow the feedback law on the
//! constrained fixed point ([`simulate_constrained`]). The program prints, over time, 𝒱, each
//! UAV's load and price λ (positive only where the UAV is full), and the worst capacity
//! excess; at the end it compares the first-hop UAVs with the unconstrained placement: users
//! re-assigned as UAVs fill up.
//!
//! Run: `cargo run --release --example capacity_uav`.

use parasdm::anneal::{anneal, anneal_constrained, AnnealSettings};
use parasdm::capacity::{Constraint, PolicySettings};
use parasdm::dynamics::{simulate_constrained, Integrator, SimulationSettings};
use parasdm::models::relay::{spread_out, RelayNetwork};
use parasdm::models::uav::{UavMotion, UavScenario};
use parasdm::{Role, SoftSettings};

/// First hop of every user under the row policy's most probable action.
fn first_hops(net: &RelayNetwork, routes: &[Option<usize>]) -> Vec<Option<usize>> {
    (0..net.num_users())
        .map(|i| routes[i].filter(|&a| a < net.num_relays()))
        .collect()
}

/// Anneals a 24-user, 3-UAV snapshot with and without capacity 9, then simulates the
/// capacity-limited network for one time unit.
pub fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (users, uavs, capacity) = (24, 3, 9.0);
    let scenario = UavScenario {
        users,
        uavs,
        seed: 1,
        motion: UavMotion::Random { speed: 0.5 },
        ..Default::default()
    };
    let moving = scenario.build(None)?;
    let snapshot = RelayNetwork::new(
        moving.users(),
        spread_out(moving.users(), uavs),
        moving.base(),
        1.0,
        Role::Fixed,
    )?;
    let caps: Vec<Constraint> = (0..uavs)
        .map(|j| Constraint::Capacity {
            state: snapshot.relay_state(j),
            capacity,
        })
        .collect();
    // γ = 1 relay networks need a schedule that starts above the critical β
    let schedule = AnnealSettings {
        beta_min: 1.0,
        beta_max: 1e3,
        ..AnnealSettings::default()
    };
    let free = anneal(&snapshot, &schedule)?;
    let placed = anneal_constrained(
        &snapshot,
        None,
        &caps,
        PolicySettings::default(),
        &schedule,
        &mut |_| {},
    )?;
    println!(
        "t = 0 placement: hard cost {:.3} unconstrained, {:.3} with capacity {capacity} per UAV",
        free.hard.cost, placed.hard.cost
    );
    let model = moving.with_relays(snapshot.relay_positions(&placed.parameters));
    let settings = SimulationSettings {
        horizon: 1.0,
        output_interval: 0.25,
        integrator: Integrator::Rk4 { step: 0.02 },
        speed_limit: Some(2.0),
        soft: SoftSettings {
            beta: 10.0,
            ..Default::default()
        },
        ..Default::default()
    };
    let sim = simulate_constrained(&model, &settings, &caps)?;
    println!("{:>6} {:>12}  loads / prices per UAV", "t", "𝒱");
    for f in &sim.frames {
        let cells: Vec<String> = f
            .loads
            .iter()
            .zip(&f.prices)
            .map(|(l, p)| format!("{l:6.3} / {p:6.3}"))
            .collect();
        println!(
            "{:>6.2} {:>12.4}  {}",
            f.t,
            f.free_energy,
            cells.join("   ")
        );
    }
    let worst = sim
        .steps
        .iter()
        .filter_map(|s| s.constraint_excess)
        .fold(f64::NEG_INFINITY, f64::max);
    println!(
        "{} steps; worst load - capacity over all steps and UAVs: {worst:.2e}",
        sim.steps.len()
    );
    if worst.is_nan() || worst > 1e-6 {
        return Err(format!("a capacity was exceeded by {worst:e}").into());
    }
    // who moved: first hops of the unconstrained and the constrained placement at t = 0
    let unconstrained = parasdm::SoftSolver::new(
        &snapshot,
        SoftSettings {
            beta: settings.soft.beta,
            ..Default::default()
        },
    )
    .and_then(|mut s| {
        s.set_parameters(&free.parameters)?;
        let sol = s.solve()?.clone();
        let m = s.model();
        Ok((0..m.num_states())
            .map(|st| {
                m.rows(st)
                    .max_by(|&a, &b| {
                        sol.fixed_point.policy[a].total_cmp(&sol.fixed_point.policy[b])
                    })
                    .map(|r| m.row_action(r))
            })
            .collect::<Vec<_>>())
    })?;
    let before = first_hops(&snapshot, &unconstrained);
    let after = first_hops(&model, &sim.frames[0].routes);
    let count = |hops: &[Option<usize>], j: usize| hops.iter().filter(|h| **h == Some(j)).count();
    for j in 0..uavs {
        println!(
            "UAV {}: {} users first hop to it unconstrained, {} with capacity {capacity}",
            j + 1,
            count(&before, j),
            count(&after, j)
        );
    }
    Ok(())
}
