use parasdm::models::instances::uniform;
use parasdm::models::relay::RelayNetwork;
use parasdm::{LinearSolver, SoftSettings, SoftSolver};
use std::time::Instant;
fn main() {
    for (n, k) in [(100usize, 12usize), (1000, 20)] {
        let users = uniform(n, 100.0, 11 + n as u64);
        let net = RelayNetwork::small_cells(&users, [0.0, 0.0], k).unwrap();
        for ls in [LinearSolver::SparseLu, LinearSolver::Krylov] {
            let mut solver = SoftSolver::new(
                &net,
                SoftSettings {
                    beta: 0.1,
                    linear_solver: ls,
                    ..Default::default()
                },
            )
            .unwrap();
            let sol = solver.solve().unwrap();
            let t = Instant::now();
            for _ in 0..20 {
                solver.solve().unwrap();
            }
            let ts = t.elapsed().as_secs_f64() / 20.0;
            let t = Instant::now();
            for _ in 0..20 {
                solver.occupancy(&sol).unwrap();
            }
            let to = t.elapsed().as_secs_f64() / 20.0;
            let t = Instant::now();
            for _ in 0..20 {
                solver.hard_evaluation(&sol).unwrap();
            }
            let th = t.elapsed().as_secs_f64() / 20.0;
            println!(
                "{n} {k} {ls:?} {:?} solve {ts:.2e} occ {to:.2e} hard {th:.2e}",
                solver.model().num_rows()
            );
        }
    }
}
