//! Prescribed motion laws `ẋ = φ(x, t)` for parameter blocks (docs/math.md §1, `ζ̇₁ = φ₁`).
//!
//! A small documented family shared by the JSON format and the bundled dynamic models:
//! constant velocity, linear `ẋ = A x + b`, circular orbit, piecewise-linear waypoints.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// One waypoint of [`Dynamics::Waypoints`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// Time `t_k`; strictly increasing along the list.
    pub t: f64,
    /// Position `p_k` (the block's length).
    pub position: Vec<f64>,
}

/// The velocity law `ẋ = φ(x, t)` of a prescribed parameter block `x`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Dynamics {
    /// `ẋ = v`.
    ConstantVelocity {
        /// The velocity `v` (the block's length).
        velocity: Vec<f64>,
    },
    /// `ẋ = A x + b`.
    Linear {
        /// The matrix `A`, row by row (d × d for a block of length d).
        a: Vec<Vec<f64>>,
        /// The offset `b` (length d). Default: zero.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        b: Option<Vec<f64>>,
    },
    /// Rotation about `c` in the plane of the first two components:
    /// `ẋ₀ = −ω (x₁ − c₁)`, `ẋ₁ = ω (x₀ − c₀)`, other components still. Needs d ≥ 2.
    Circular {
        /// The center `(c₀, c₁)`.
        center: [f64; 2],
        /// The angular speed ω in radians per unit time (positive: counter-clockwise).
        angular_speed: f64,
    },
    /// Piecewise-linear motion through waypoints: on `[t_k, t_{k+1})` the velocity is
    /// `(p_{k+1} − p_k) / (t_{k+1} − t_k)`; before the first and from the last waypoint on it
    /// is zero. Only the velocity is prescribed: start the block at the position the
    /// waypoints give for the start time.
    Waypoints {
        /// At least two waypoints, with strictly increasing times.
        points: Vec<Waypoint>,
    },
}

impl Dynamics {
    /// Writes `ẋ = φ(x, t)` into `out` (same length as `x`). The dynamics must have been
    /// validated for `x.len()` (as [`crate::format::TabularModel`] validation does).
    pub fn velocity(&self, x: &[f64], t: f64, out: &mut [f64]) {
        match self {
            Dynamics::ConstantVelocity { velocity } => {
                for (o, v) in out.iter_mut().zip(velocity) {
                    *o = *v;
                }
            }
            Dynamics::Linear { a, b } => {
                for (i, o) in out.iter_mut().enumerate() {
                    let row = a.get(i).map(|r| r.as_slice()).unwrap_or(&[]);
                    let ax: f64 = row.iter().zip(x).map(|(aij, xj)| aij * xj).sum();
                    let bi = b.as_ref().and_then(|b| b.get(i)).copied().unwrap_or(0.0);
                    *o = ax + bi;
                }
            }
            Dynamics::Circular {
                center,
                angular_speed,
            } => {
                out.iter_mut().for_each(|o| *o = 0.0);
                if x.len() >= 2 && out.len() >= 2 {
                    out[0] = -angular_speed * (x[1] - center[1]);
                    out[1] = angular_speed * (x[0] - center[0]);
                }
            }
            Dynamics::Waypoints { points } => {
                out.iter_mut().for_each(|o| *o = 0.0);
                let segment = points
                    .windows(2)
                    .find(|w| w[0].t <= t && t < w[1].t && w[1].t > w[0].t);
                if let Some(w) = segment {
                    let dt = w[1].t - w[0].t;
                    for (o, (p1, p0)) in
                        out.iter_mut().zip(w[1].position.iter().zip(&w[0].position))
                    {
                        *o = (p1 - p0) / dt;
                    }
                }
            }
        }
    }
}
