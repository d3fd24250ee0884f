//! The paper's moving multi-UAV network under the Lyapunov feedback law `u(F)`.
//!
//! Users walk to seeded waypoints and stop at t = 0.5; the UAVs follow the law
//! `u(F) = -[K0 + (α + sqrt(α² + (FᵀF)²)) / FᵀF] F` with a speed limit (the UAVs start at
//! farthest-point positions, not at the optimum). The program prints 𝒱 and ‖F‖ over time:
//! 𝒱 falls while the law is unsaturated, and ‖F‖ → 0 once the users stand still.
//!
//! Run: `cargo run --release --example moving_uavs`.
// `!(x <= y)` is used on purpose (as in the crate): it is also true when x is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use parasdm::dynamics::{simulate, SimulationSettings, Stop};
use parasdm::models::uav::{UavMotion, UavScenario};
use parasdm::SoftSettings;

/// Simulates a 10-user, 2-UAV StopAt scenario and prints the trajectory of 𝒱 and ‖F‖.
pub fn main() -> Result<(), Box<dyn std::error::Error>> {
    let scenario = UavScenario {
        users: 10,
        uavs: 2,
        motion: UavMotion::StopAt {
            stop_time: 0.5,
            speed: 0.5,
        },
        ..Default::default()
    };
    let model = scenario.build(None)?;
    let settings = SimulationSettings {
        k0: 1.0,
        horizon: 2.0,
        output_interval: 0.25,
        speed_limit: Some(5.0),
        soft: SoftSettings {
            beta: 50.0,
            ..Default::default()
        },
        ..Default::default()
    };
    let sim = simulate(&model, &settings)?;
    println!(
        "moving UAVs: {} users, {} UAVs, users stop at t = 0.5; K0 = {}, β = {}",
        scenario.users, scenario.uavs, settings.k0, settings.soft.beta
    );
    println!(
        "{:>7} {:>14} {:>11} {:>11} {:>10}",
        "t", "𝒱", "‖F‖", "α", "‖u‖"
    );
    let mut next = 0.0;
    for step in &sim.steps {
        if step.t + 1e-12 >= next {
            println!(
                "{:>7.3} {:>14.6} {:>11.3e} {:>11.3e} {:>10.3e}{}",
                step.t,
                step.free_energy,
                step.grad_norm,
                step.alpha,
                step.control_norm,
                if step.saturated {
                    "  (speed limit)"
                } else {
                    ""
                }
            );
            next += settings.output_interval / 2.0;
        }
    }
    let (first, last) = (
        sim.steps.first().ok_or("no steps")?,
        sim.steps.last().ok_or("no steps")?,
    );
    println!(
        "{} accepted steps, {} rejected, {} Bellman solves; stop: {:?}{}",
        sim.steps.len(),
        sim.rejected,
        sim.evaluations,
        sim.stop,
        if sim.guarantee_voided {
            "; the speed limit voided the d𝒱/dt ≤ 0 guarantee at times"
        } else {
            ""
        }
    );
    if sim.stop != Stop::Horizon {
        return Err(format!("simulation stopped early: {:?}", sim.stop).into());
    }
    if !(last.free_energy < first.free_energy && last.grad_norm < first.grad_norm) {
        return Err("𝒱 and ‖F‖ did not decrease".into());
    }
    Ok(())
}
