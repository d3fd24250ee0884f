//! The squared Euclidean distance between two parameter blocks, the cost of most bundled
//! models (relay hops, facility assignments):
//!
//! $$d(x, y) = \lVert x - y \rVert^2 = \sum_i (x_i - y_i)^2,\qquad
//! \frac{\partial d}{\partial x} = 2(x - y) = -\frac{\partial d}{\partial y}.$$
//!
//! [`squared_distance`] evaluates it; [`CostGradient::add_squared_distance`] adds its
//! gradient to both blocks in one call.
//!
//! ```
//! use parasdm::model::geometry::squared_distance;
//! assert_eq!(squared_distance(&[1.0, 2.0], &[4.0, -2.0]), 25.0);
//! ```

#[cfg(doc)]
use crate::model::params::CostGradient;

/// `‖x − y‖² = Σ_i (x_i − y_i)²` over the common length of `x` and `y`.
#[inline]
pub fn squared_distance(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(a, b)| (a - b) * (a - b)).sum()
}
