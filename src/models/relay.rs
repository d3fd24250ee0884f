//! Relay networks: users route packets through relays (small cells, UAVs) to a base station.
//!
//! States are the users `n_i` (positions `x_i`), the relays `r_j` (positions `y_j`) and the
//! base station δ (position `z`, terminal); actions are "hop to relay j" and "hop to the
//! base". Hops are deterministic, a relay never hops to itself (a zero-cost self-loop would
//! send the free energy to `-∞`), and every hop costs its squared length:
//!
//! $$c(s, a, s') = \lVert \zeta_s - \zeta_{s'} \rVert^2 .$$
//!
//! The relays' positions are manipulable; users and base are fixed (static small cells) or
//! prescribed (moving UAV scenario). `𝒱 = Σ_i V*(n_i) + ρ_r Σ_j V*(r_j)` with the relay weight
//! `ρ_r` (0 for small cells: only the users' traffic counts; 1 in the paper's UAV model).

use crate::dynamics::motion::Dynamics;
use crate::error::{Error, Result};
use crate::model::geometry::squared_distance;
use crate::model::params::{CostGradient, Owner, Parameters, Role};
use crate::ParaSdm;

/// A relay network (see the module docs).
#[derive(Debug, Clone)]
pub struct RelayNetwork {
    users: Vec<[f64; 2]>,
    relays: Vec<[f64; 2]>,
    base: [f64; 2],
    relay_weight: f64,
    endpoint_role: Role,
    discount: f64,
    /// Motion of each user and, last, of the base (prescribed endpoints only).
    motion: Vec<Option<Dynamics>>,
}

impl RelayNetwork {
    /// The paper's static 5G small-cell problem: fixed users and base, `cells` relays to place,
    /// relay weight 0. The relays start at distinct users picked by farthest-point sampling
    /// (see [`spread_out`]): coincident relays close zero-cost cycles, whose free energy is
    /// `-∞` at γ = 1 for every β.
    pub fn small_cells(users: &[[f64; 2]], base: [f64; 2], cells: usize) -> Result<Self> {
        Self::new(users, spread_out(users, cells), base, 0.0, Role::Fixed)
    }

    /// A network with relays starting at `relays`, relay weight `relay_weight ≥ 0`, and users
    /// and base with role `endpoint_role` (fixed or prescribed).
    pub fn new(
        users: &[[f64; 2]],
        relays: Vec<[f64; 2]>,
        base: [f64; 2],
        relay_weight: f64,
        endpoint_role: Role,
    ) -> Result<Self> {
        let bad = |reason: String| {
            Err(Error::InvalidModel {
                what: "relay network",
                reason,
            })
        };
        if users.is_empty() || relays.is_empty() {
            return bad("needs at least one user and one relay".into());
        }
        if !(relay_weight >= 0.0 && relay_weight.is_finite()) {
            return bad(format!(
                "relay weight {relay_weight} must be finite and non-negative"
            ));
        }
        if endpoint_role == Role::Manipulable {
            return bad("users and base cannot be manipulable".into());
        }
        let all = users.iter().chain(&relays).chain(std::iter::once(&base));
        if let Some(i) = all
            .clone()
            .position(|p| !(p[0].is_finite() && p[1].is_finite()))
        {
            return bad(format!("position {i} is not finite"));
        }
        Ok(Self {
            users: users.to_vec(),
            relays,
            base,
            relay_weight,
            endpoint_role,
            discount: 1.0,
            motion: vec![None; users.len() + 1],
        })
    }

    /// The paper's moving multi-UAV network: users and base station move by the given laws
    /// (prescribed ζ₁), UAVs start at `uavs` (manipulable ζ₂), relay weight 1 (`𝒱 = Σ_s V*(s)`).
    /// `user_motion` has one entry per user (`None`: standing still).
    pub fn uav(
        users: &[[f64; 2]],
        user_motion: Vec<Option<Dynamics>>,
        base: [f64; 2],
        base_motion: Option<Dynamics>,
        uavs: Vec<[f64; 2]>,
    ) -> Result<Self> {
        if user_motion.len() != users.len() {
            return Err(Error::InvalidModel {
                what: "relay network",
                reason: format!("{} users but {} motions", users.len(), user_motion.len()),
            });
        }
        let mut network = Self::new(users, uavs, base, 1.0, Role::Prescribed)?;
        network.motion = user_motion;
        network.motion.push(base_motion);
        Ok(network)
    }

    /// The same network with discount γ (default 1, the paper's). With γ = 1 three or more
    /// relays close together form cycles whose path entropy beats their cost, so `𝒱` is
    /// unbounded below over relay positions at every β; γ < 1 bounds it by
    /// `-(γ/β) log|A| / (1-γ)` and lets annealing start from small β.
    pub fn with_discount(mut self, gamma: f64) -> Self {
        self.discount = gamma;
        self
    }

    /// The same network with relays at `relays` (e.g. annealed positions).
    pub fn with_relays(mut self, relays: Vec<[f64; 2]>) -> Self {
        self.relays = relays;
        self
    }

    /// Number of users.
    pub fn num_users(&self) -> usize {
        self.users.len()
    }

    /// Number of relays.
    pub fn num_relays(&self) -> usize {
        self.relays.len()
    }

    /// State index of relay `j`.
    pub fn relay_state(&self, j: usize) -> usize {
        self.users.len() + j
    }

    /// State index of the base station.
    pub fn base_state(&self) -> usize {
        self.users.len() + self.relays.len()
    }

    /// Action index of "hop to the base".
    pub fn base_action(&self) -> usize {
        self.relays.len()
    }

    /// The state an action leads to.
    pub fn target(&self, a: usize) -> usize {
        self.users.len() + a
    }

    /// Relay positions in a parameter vector of this model.
    pub fn relay_positions(&self, params: &Parameters) -> Vec<[f64; 2]> {
        (0..self.relays.len())
            .map(|j| {
                let z = params.zeta(self.relay_state(j));
                [z[0], z[1]]
            })
            .collect()
    }

    /// Users' positions.
    pub fn users(&self) -> &[[f64; 2]] {
        &self.users
    }

    /// Base position.
    pub fn base(&self) -> [f64; 2] {
        self.base
    }
}

/// `k` starting positions spread over `points`: the point nearest the centroid, then
/// repeatedly the point farthest from those already chosen (cycling if `k` exceeds the points).
pub fn spread_out(points: &[[f64; 2]], k: usize) -> Vec<[f64; 2]> {
    if points.is_empty() {
        return vec![[0.0, 0.0]; k];
    }
    let c = crate::models::instances::centroid(points);
    let first = (0..points.len())
        .min_by(|&i, &j| {
            squared_distance(&points[i], &c).total_cmp(&squared_distance(&points[j], &c))
        })
        .unwrap_or(0);
    let mut nearest: Vec<f64> = points
        .iter()
        .map(|p| squared_distance(p, &points[first]))
        .collect();
    let mut chosen = vec![points[first]];
    while chosen.len() < k {
        let far = (0..points.len())
            .max_by(|&i, &j| nearest[i].total_cmp(&nearest[j]))
            .unwrap_or(0);
        chosen.push(points[far]);
        for (n, p) in nearest.iter_mut().zip(points) {
            *n = n.min(squared_distance(p, &points[far]));
        }
    }
    chosen
}

impl ParaSdm for RelayNetwork {
    fn num_states(&self) -> usize {
        self.users.len() + self.relays.len() + 1
    }
    fn num_actions(&self) -> usize {
        self.relays.len() + 1
    }
    fn discount(&self) -> f64 {
        self.discount
    }
    fn is_terminal(&self, s: usize) -> bool {
        s == self.base_state()
    }
    fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
        out.extend((0..self.num_actions()).filter(|&a| self.target(a) != s));
    }
    fn transitions(&self, _s: usize, a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
        out.push((self.target(a), 1.0));
    }
    fn parameters(&self) -> Parameters {
        let mut p = Parameters::new(self.num_states(), 2, self.num_actions(), 0);
        for (i, x) in self.users.iter().enumerate() {
            p.zeta_mut(i).copy_from_slice(x);
            p.set_state_role(i, self.endpoint_role);
        }
        for (j, y) in self.relays.iter().enumerate() {
            p.zeta_mut(self.relay_state(j)).copy_from_slice(y);
            p.set_state_role(self.relay_state(j), Role::Manipulable);
        }
        p.zeta_mut(self.base_state()).copy_from_slice(&self.base);
        p.set_state_role(self.base_state(), self.endpoint_role);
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
        grad: &mut CostGradient,
    ) {
        let (x, y) = (Owner::State(s), Owner::State(next));
        grad.add_squared_distance(x, p.zeta(s), y, p.zeta(next), 1.0);
    }
    fn cost_hessian_vector(
        &self,
        s: usize,
        _a: usize,
        next: usize,
        _p: &Parameters,
        direction: &[f64],
        out: &mut CostGradient,
    ) -> bool {
        out.add_squared_distance_curvature(Owner::State(s), Owner::State(next), 1.0, direction);
        true
    }
    fn squared_distance_terms(
        &self,
        s: usize,
        _a: usize,
        next: usize,
        out: &mut Vec<(Owner, Owner, f64)>,
    ) -> bool {
        out.push((Owner::State(s), Owner::State(next), 1.0));
        true
    }
    fn squared_distance_rest_is_constant(&self) -> bool {
        true
    }
    fn prescribed_velocity(&self, p: &Parameters, t: f64, velocity: &mut [f64]) {
        let endpoints = (0..self.users.len()).chain(std::iter::once(self.base_state()));
        for (s, law) in endpoints.zip(&self.motion) {
            if let (Some(law), Role::Prescribed) = (law, p.state_role(s)) {
                let o = p.zeta_offset(s);
                law.velocity(p.zeta(s), t, &mut velocity[o..o + 2]);
            }
        }
    }
    fn state_weight(&self, s: usize) -> f64 {
        if s < self.users.len() {
            1.0
        } else if s < self.base_state() {
            self.relay_weight
        } else {
            0.0
        }
    }
}
