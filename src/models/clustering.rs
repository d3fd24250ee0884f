//! Facility location / clustering as a one-hop para-SDM with **action** parameters.
//!
//! States are the points `x_i` (fixed ζ) and one terminal δ; actions are the K facilities with
//! manipulable positions `η_a`. Every point takes one hop to δ through a facility:
//!
//! $$c(i, a, \delta) = \lVert x_i - \eta_a \rVert^2, \qquad
//!   V^*(i) = -\tfrac{1}{\beta}\log\textstyle\sum_a e^{-\beta \lVert x_i - \eta_a\rVert^2},$$
//!
//! so `𝒱 = Σ_i V*(i)` is the deterministic-annealing free energy of clustering (γ = 1).
//!
//! **Dynamic clustering / coverage.** With [`Clustering::with_motion`] points move by prescribed
//! laws `ẋ_i = φ_i(x_i, t)` ([`Dynamics`]; their ζ blocks become prescribed) and the feedback
//! law `u(F)` of the [`Simulator`](crate::dynamics::Simulator) steers the facilities so that they keep covering them.

use crate::dynamics::motion::Dynamics;
use crate::error::{Error, Result};
use crate::model::geometry::squared_distance;
use crate::model::params::{CostGradient, Owner, Parameters, Role};
use crate::models::instances::centroid;
use crate::ParaSdm;

/// Points and K facilities (see the module docs).
#[derive(Debug, Clone)]
pub struct Clustering {
    points: Vec<[f64; 2]>,
    facilities: Vec<[f64; 2]>,
    /// Motion law of each point (empty: all points still).
    motion: Vec<Option<Dynamics>>,
}

impl Clustering {
    /// `k` facilities, all starting at the centroid of `points` (annealing splits them).
    pub fn new(points: &[[f64; 2]], k: usize) -> Result<Self> {
        Self::with_facilities(points, vec![centroid(points); k])
    }

    /// Facilities starting at the given positions.
    pub fn with_facilities(points: &[[f64; 2]], facilities: Vec<[f64; 2]>) -> Result<Self> {
        if points.is_empty() || facilities.is_empty() {
            return Err(Error::InvalidModel {
                what: "clustering",
                reason: "needs at least one point and one facility".into(),
            });
        }
        if let Some(i) = points
            .iter()
            .chain(&facilities)
            .position(|p| !(p[0].is_finite() && p[1].is_finite()))
        {
            return Err(Error::InvalidModel {
                what: "clustering",
                reason: format!("coordinate {i} is not finite"),
            });
        }
        Ok(Self {
            points: points.to_vec(),
            facilities,
            motion: Vec::new(),
        })
    }

    /// Lets point `i` move by `motion[i]` (`None`: it stands still); such points' ζ blocks
    /// become [`Role::Prescribed`]. Every law must be two-dimensional (as the JSON format
    /// checks), and `motion` needs one entry per point.
    ///
    /// ```
    /// use parasdm::models::clustering::Clustering;
    /// use parasdm::dynamics::Dynamics;
    /// use parasdm::ParaSdm;
    /// let walk = Dynamics::ConstantVelocity { velocity: vec![1.0, 0.0] };
    /// let model = Clustering::with_facilities(&[[0.0, 0.0], [4.0, 0.0]], vec![[1.0, 0.0]])?
    ///     .with_motion(vec![Some(walk), None])?;
    /// let params = model.parameters();
    /// let mut velocity = vec![0.0; params.len()];
    /// model.prescribed_velocity(&params, 0.0, &mut velocity);
    /// assert_eq!(&velocity[..4], &[1.0, 0.0, 0.0, 0.0]);
    /// # Ok::<(), parasdm::Error>(())
    /// ```
    pub fn with_motion(mut self, motion: Vec<Option<Dynamics>>) -> Result<Self> {
        if motion.len() != self.points.len() {
            return Err(Error::InvalidModel {
                what: "clustering motion",
                reason: format!(
                    "{} motion laws for {} points (give one per point, `None` for a still one)",
                    motion.len(),
                    self.points.len()
                ),
            });
        }
        self.motion = motion;
        Ok(self)
    }

    /// The points.
    pub fn points(&self) -> &[[f64; 2]] {
        &self.points
    }

    /// Number of facilities.
    pub fn num_facilities(&self) -> usize {
        self.facilities.len()
    }

    /// Facility positions in a parameter vector of this model.
    pub fn facility_positions(&self, params: &Parameters) -> Vec<[f64; 2]> {
        (0..self.facilities.len())
            .map(|a| [params.eta(a)[0], params.eta(a)[1]])
            .collect()
    }

    /// `Σ_i min_a ‖x_i - y_a‖²` for facility positions `y`.
    pub fn hard_cost(&self, facilities: &[[f64; 2]]) -> f64 {
        self.points
            .iter()
            .map(|x| {
                facilities
                    .iter()
                    .map(|y| squared_distance(x, y))
                    .fold(f64::INFINITY, f64::min)
            })
            .sum()
    }

    fn terminal(&self) -> usize {
        self.points.len()
    }
}

impl ParaSdm for Clustering {
    fn num_states(&self) -> usize {
        self.points.len() + 1
    }
    fn num_actions(&self) -> usize {
        self.facilities.len()
    }
    fn discount(&self) -> f64 {
        1.0
    }
    fn is_terminal(&self, s: usize) -> bool {
        s == self.terminal()
    }
    fn admissible_actions(&self, _s: usize, out: &mut Vec<usize>) {
        out.extend(0..self.facilities.len());
    }
    fn transitions(&self, _s: usize, _a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
        out.push((self.terminal(), 1.0));
    }
    fn parameters(&self) -> Parameters {
        let mut p = Parameters::new(self.num_states(), 2, self.num_actions(), 2);
        for (i, x) in self.points.iter().enumerate() {
            p.zeta_mut(i).copy_from_slice(x);
            if matches!(self.motion.get(i), Some(Some(_))) {
                p.set_state_role(i, Role::Prescribed);
            }
        }
        for (a, y) in self.facilities.iter().enumerate() {
            p.eta_mut(a).copy_from_slice(y);
            p.set_action_role(a, Role::Manipulable);
        }
        p
    }
    fn prescribed_velocity(&self, p: &Parameters, t: f64, velocity: &mut [f64]) {
        for (s, law) in self.motion.iter().enumerate() {
            if let (Some(law), Role::Prescribed) = (law, p.state_role(s)) {
                let o = p.zeta_offset(s);
                law.velocity(p.zeta(s), t, &mut velocity[o..o + 2]);
            }
        }
    }
    fn cost(&self, s: usize, a: usize, _next: usize, p: &Parameters) -> f64 {
        squared_distance(p.zeta(s), p.eta(a))
    }
    fn cost_gradient(
        &self,
        s: usize,
        a: usize,
        _next: usize,
        p: &Parameters,
        grad: &mut CostGradient,
    ) {
        let (y, x) = (Owner::Action(a), Owner::State(s));
        grad.add_squared_distance(y, p.eta(a), x, p.zeta(s), 1.0);
    }
    fn cost_hessian_vector(
        &self,
        s: usize,
        a: usize,
        _next: usize,
        _p: &Parameters,
        direction: &[f64],
        out: &mut CostGradient,
    ) -> bool {
        out.add_squared_distance_curvature(Owner::State(s), Owner::Action(a), 1.0, direction);
        true
    }
    fn squared_distance_terms(
        &self,
        s: usize,
        a: usize,
        _next: usize,
        out: &mut Vec<(Owner, Owner, f64)>,
    ) -> bool {
        out.push((Owner::State(s), Owner::Action(a), 1.0));
        true
    }
    fn squared_distance_rest_is_constant(&self) -> bool {
        true
    }
}
