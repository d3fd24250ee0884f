//! Time of one constrained policy solve for 1,000 users and 20 UAVs (users → UAVs → base,
//! squared-distance costs, every UAV capped at 1.2× its fair share), Clarabel route and fast
//! route. Run with `cargo bench --bench capacity`.

use parasdm::capacity::{ConstrainedPolicySolver, Constraint, PolicyRoute, PolicySettings};
use parasdm::model::geometry::squared_distance;
use parasdm::{CompiledModel, CostGradient, ParaSdm, Parameters, SoftSettings, SoftSolver};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

const USERS: usize = 1000;
const UAVS: usize = 20;

/// Users `0..USERS` pick a UAV (action `j`), UAVs fly to the base (action `UAVS`).
struct Network {
    positions: Vec<[f64; 2]>,
}

impl Network {
    fn new(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut positions: Vec<[f64; 2]> = (0..USERS + UAVS)
            .map(|_| [rng.random::<f64>(), rng.random::<f64>()])
            .collect();
        positions.push([0.5, 0.5]);
        Self { positions }
    }
}

impl ParaSdm for Network {
    fn num_states(&self) -> usize {
        USERS + UAVS + 1
    }
    fn num_actions(&self) -> usize {
        UAVS + 1
    }
    fn discount(&self) -> f64 {
        1.0
    }
    fn is_terminal(&self, s: usize) -> bool {
        s == USERS + UAVS
    }
    fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
        if s < USERS {
            out.extend(0..UAVS)
        } else {
            out.push(UAVS)
        }
    }
    fn transitions(&self, _s: usize, a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
        out.push((USERS + a, 1.0))
    }
    fn cost(&self, s: usize, _a: usize, next: usize, _p: &Parameters) -> f64 {
        squared_distance(&self.positions[s], &self.positions[next])
    }
    fn cost_gradient(&self, _: usize, _: usize, _: usize, _: &Parameters, _: &mut CostGradient) {}
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

fn main() -> parasdm::Result<()> {
    let network = Network::new(7);
    let model = CompiledModel::new(&network)?;
    let mut soft = SoftSolver::new(
        &network,
        SoftSettings {
            beta: 10.0,
            ..Default::default()
        },
    )?;
    // Λ(user, uav) = d²(user, uav) + d²(uav, base) does not depend on β here
    let lambda = soft.solve()?.fixed_point.lambda.clone();
    let share = 1.2 * USERS as f64 / UAVS as f64;
    let caps: Vec<Constraint> = (0..UAVS)
        .map(|j| Constraint::Capacity {
            state: USERS + j,
            capacity: share,
        })
        .collect();
    println!("constrained policy solve, {USERS} users x {UAVS} UAVs, capacity {share} per UAV");
    let t = Instant::now();
    let checked = ConstrainedPolicySolver::new(&model, &caps, PolicySettings::default())?;
    println!(
        "construction (validation, load bounds, feasibility LP with Clarabel): {:.1} ms, margin {:.4}",
        t.elapsed().as_secs_f64() * 1e3,
        checked.margin()
    );
    println!(
        "{:>9} {:>9} {:>12} {:>12} {:>7} {:>6} {:>10}",
        "route", "beta", "cold (ms)", "warm (ms)", "iters", "bound", "max load"
    );
    for beta in [10.0, 1e3, 1e5] {
        for route in [PolicyRoute::Fast, PolicyRoute::Clarabel] {
            let settings = PolicySettings {
                route,
                ..Default::default()
            };
            let mut solver = ConstrainedPolicySolver::new(&model, &caps, settings)?;
            let reps = if route == PolicyRoute::Fast { 50 } else { 3 };
            let mut cold = Vec::new();
            let mut warm = Vec::new();
            let mut last = None;
            for _ in 0..reps {
                solver.clear_warm_start();
                let t = Instant::now();
                let sol = solver.solve(&model, &lambda, beta)?;
                cold.push(t.elapsed().as_secs_f64() * 1e3);
                let t = Instant::now();
                let again = solver.solve(&model, &lambda, beta)?;
                warm.push(t.elapsed().as_secs_f64() * 1e3);
                std::hint::black_box(&again);
                last = Some(sol);
            }
            if let Some(sol) = last {
                let bound = sol.prices.iter().filter(|&&p| p > 0.0).count();
                let max_load = sol.loads.iter().copied().fold(0.0, f64::max);
                println!(
                    "{:>9} {:>9.0e} {:>12.3} {:>12.3} {:>7} {:>6} {:>10.6}",
                    format!("{route:?}"),
                    beta,
                    median(cold),
                    median(warm),
                    sol.iterations,
                    bound,
                    max_load
                );
            }
        }
    }
    Ok(())
}
