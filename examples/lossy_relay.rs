//! A para-SDM written from scratch: a **lossy relay network**.
//!
//! Users send packets to a base station through relays placed on a ring. A hop to relay `j`
//! succeeds with probability `q`; otherwise the packet lands on one of relay `j`'s two
//! neighbours on the ring (probability `(1-q)/2` each). From a relay a packet hops to another
//! relay (lossy as well) or straight to the base (reliable). Every realised hop costs its
//! squared length `c(s,a,s') = ‖ζ_s - ζ_{s'}‖²`, so the cost depends on where the packet
//! actually lands, and the stochastic transitions bring in the `(γ/β) Σ p log p` term of the
//! soft Bellman operator.
//!
//! The relays' positions are manipulable parameters. The program solves the soft Bellman
//! equation at a few β, prints values and the Gibbs policy, takes the adjoint gradient of
//! `𝒱 = Σ_s V*(s)` and checks it against central finite differences.
//!
//! Run: `cargo run --release --example lossy_relay`.
// `!(x <= y)` is used on purpose (as in the crate): it is also true when x is NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use parasdm::model::geometry::squared_distance;
use parasdm::{CostGradient, Owner, ParaSdm, Parameters, Role, SoftSettings, SoftSolver};

/// Users, relays on a ring, a base station; hops to relays succeed with probability `q`.
pub struct LossyRelay {
    users: Vec<[f64; 2]>,
    relays: Vec<[f64; 2]>,
    base: [f64; 2],
    q: f64,
    gamma: f64,
}

impl LossyRelay {
    fn num_users(&self) -> usize {
        self.users.len()
    }
    fn num_relays(&self) -> usize {
        self.relays.len()
    }
    /// State of relay `j`.
    fn relay(&self, j: usize) -> usize {
        self.num_users() + j
    }
    fn base_state(&self) -> usize {
        self.num_users() + self.num_relays()
    }
    /// Action "hop to the base" (actions `0..K` are "hop to relay j").
    fn base_action(&self) -> usize {
        self.num_relays()
    }
}

impl ParaSdm for LossyRelay {
    fn num_states(&self) -> usize {
        self.num_users() + self.num_relays() + 1
    }
    fn num_actions(&self) -> usize {
        self.num_relays() + 1
    }
    fn discount(&self) -> f64 {
        self.gamma
    }
    fn is_terminal(&self, s: usize) -> bool {
        s == self.base_state()
    }
    fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
        let k = self.num_relays();
        if s < self.num_users() {
            // users reach the base only through a relay
            out.extend(0..k);
        } else {
            // a relay never targets itself (a zero-cost self-loop would make 𝒱 = -∞)
            let me = s - self.num_users();
            out.extend((0..k).filter(|&j| j != me));
            out.push(self.base_action());
        }
    }
    fn transitions(&self, _s: usize, a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
        let k = self.num_relays();
        if a == self.base_action() {
            out.push((self.base_state(), 1.0));
            return;
        }
        out.push((self.relay(a), self.q));
        // the packet slips to a ring neighbour; landing back on the sender is allowed (a
        // relay retries), the engine merges repeated successors
        let miss = 1.0 - self.q;
        for j in [(a + 1) % k, (a + k - 1) % k] {
            out.push((self.relay(j), 0.5 * miss));
        }
    }
    fn parameters(&self) -> Parameters {
        let mut p = Parameters::new(self.num_states(), 2, self.num_actions(), 0);
        for (s, x) in self.users.iter().chain(&self.relays).enumerate() {
            p.zeta_mut(s).copy_from_slice(x);
        }
        p.zeta_mut(self.base_state()).copy_from_slice(&self.base);
        for j in 0..self.num_relays() {
            p.set_state_role(self.relay(j), Role::Manipulable);
        }
        p
    }
    fn cost(&self, s: usize, _a: usize, next: usize, p: &Parameters) -> f64 {
        squared_distance(p.zeta(s), p.zeta(next))
    }
    fn cost_gradient(
        &self,
        s: usize,
        _a: usize,
        next: usize,
        p: &Parameters,
        g: &mut CostGradient,
    ) {
        if s == next {
            return;
        }
        let (x, y) = (Owner::State(s), Owner::State(next));
        g.add_squared_distance(x, p.zeta(s), y, p.zeta(next), 1.0);
    }
}

/// The instance: 6 users on a circle of radius 4, 4 relays on a ring of radius 2, base at
/// the origin, hop success probability 0.8, γ = 0.95.
pub fn instance() -> LossyRelay {
    let ring = |n: usize, r: f64, phase: f64| -> Vec<[f64; 2]> {
        (0..n)
            .map(|i| {
                let t = phase + std::f64::consts::TAU * i as f64 / n as f64;
                [r * t.cos(), r * t.sin()]
            })
            .collect()
    };
    LossyRelay {
        users: ring(6, 4.0, 0.3),
        relays: ring(4, 2.0, 0.0),
        base: [0.0, 0.0],
        q: 0.8,
        gamma: 0.95,
    }
}

/// Solves, prints, and checks the adjoint gradient against finite differences.
pub fn main() -> Result<(), Box<dyn std::error::Error>> {
    let model = instance();
    println!(
        "lossy relay network: {} users, {} relays, base; hop success q = {}, γ = {}",
        model.num_users(),
        model.num_relays(),
        model.q,
        model.gamma
    );
    let mut solver = SoftSolver::new(&model, SoftSettings::default())?;
    for beta in [0.1, 1.0, 10.0, 100.0] {
        solver.set_beta(beta)?;
        let sol = solver.solve()?.clone();
        println!(
            "\nβ = {beta:>6}: 𝒱 = {:.6}  ({} iterations, residual {:.1e})",
            sol.fixed_point.free_energy, sol.fixed_point.iterations, sol.fixed_point.residual
        );
        let values: Vec<String> = sol
            .fixed_point
            .values
            .iter()
            .map(|v| format!("{v:.3}"))
            .collect();
        println!("  V* = [{}]", values.join(", "));
        // the Gibbs policy of user 0 and relay 0: one probability per admissible action
        for s in [0, model.relay(0)] {
            let compiled = solver.model();
            let probs: Vec<String> = compiled
                .rows(s)
                .map(|r| {
                    let a = compiled.row_action(r);
                    let to = if a == model.base_action() {
                        "base".to_string()
                    } else {
                        format!("r{a}")
                    };
                    format!("{to}: {:.3}", sol.fixed_point.policy[r])
                })
                .collect();
            let who = if s < model.num_users() {
                format!("user {s}")
            } else {
                "relay 0".into()
            };
            println!("  μ(·|{who}) = {}", probs.join(", "));
        }
    }

    // adjoint gradient at β = 10, against central differences of 𝒱
    let beta = 10.0;
    solver.set_beta(beta)?;
    solver.solve()?;
    let grad = solver.gradient()?;
    let base_params = solver.model().parameters().clone();
    let h = 1e-5;
    let mut worst: f64 = 0.0;
    println!("\n∂𝒱/∂(relay position) at β = {beta} (adjoint vs central difference, h = {h}):");
    for j in 0..model.num_relays() {
        let o = base_params.zeta_offset(model.relay(j));
        for c in 0..2 {
            let mut fd = 0.0;
            for sign in [1.0, -1.0] {
                let mut p = base_params.clone();
                p.as_mut_slice()[o + c] += sign * h;
                solver.set_parameters(&p)?;
                fd += sign * solver.solve()?.fixed_point.free_energy;
            }
            fd /= 2.0 * h;
            let adjoint = grad[o + c];
            let rel = (adjoint - fd).abs() / adjoint.abs().max(1.0);
            worst = worst.max(rel);
            println!(
                "  relay {j} {}: adjoint {adjoint:>12.6}   finite difference {fd:>12.6}   rel. error {rel:.1e}",
                ["x", "y"][c]
            );
        }
    }
    solver.set_parameters(&base_params)?;
    if !(worst < 1e-5) {
        return Err(
            format!("adjoint gradient disagrees with finite differences: {worst:.2e}").into(),
        );
    }
    println!("adjoint gradient agrees with finite differences (worst relative error {worst:.1e})");
    Ok(())
}
