//! The control laws that steer the manipulable parameters ([`ControlLaw`]), and the
//! Lyapunov feedback law `u(F)` itself (docs/math.md §4, the paper's eq. `Control_choice1`).
//!
//! With `F = ∂𝒱/∂θ₂` (manipulable blocks), `G = ∂𝒱/∂θ₁` (prescribed blocks), the prescribed
//! velocities `κ = θ̇₁` and `α = Gᵀκ`, the law
//!
//! $$u(F) = -\Big[K_0 + \frac{\alpha + \sqrt{\alpha^2 + (F^\top F)^2}}{F^\top F}\Big] F,
//!   \qquad u(0) = 0,$$
//!
//! gives `d𝒱/dt = α + Fᵀu = -K₀ FᵀF - sqrt(α² + (FᵀF)²) ≤ -|α|`. For α < 0 the bracket is
//! evaluated as `K₀ + FᵀF / (sqrt(α² + (FᵀF)²) - α)` (the same number, without cancellation),
//! which also shows `‖u‖ ≤ (1 + K₀)‖F‖` there. For α > 0 and `F → 0`, `‖u‖ ≈ 2α/‖F‖` grows
//! without bound: the simulator watches for it.

use crate::error::{Error, Result};

/// `u(F)` written into `u`; returns the predicted `d𝒱/dt`.
///
/// ```
/// let (f, mut u) = ([3.0, 4.0], [0.0; 2]);
/// let rate = parasdm::dynamics::feedback(&f, -2.0, 1.0, &mut u);
/// // d𝒱/dt = α + Fᵀu = -K₀ FᵀF - sqrt(α² + (FᵀF)²)
/// assert!((rate - (-25.0 - (4.0f64 + 625.0).sqrt())).abs() < 1e-12);
/// assert!((-2.0 + 3.0 * u[0] + 4.0 * u[1] - rate).abs() < 1e-12);
/// ```
pub fn feedback(f: &[f64], alpha: f64, k0: f64, u: &mut [f64]) -> f64 {
    debug_assert_eq!(f.len(), u.len());
    let q: f64 = f.iter().map(|x| x * x).sum();
    if q == 0.0 {
        u.iter_mut().for_each(|x| *x = 0.0);
        return alpha;
    }
    let root = alpha.hypot(q);
    let gain = if alpha < 0.0 {
        k0 + q / (root - alpha)
    } else {
        k0 + (alpha + root) / q
    };
    for (ui, fi) in u.iter_mut().zip(f) {
        *ui = -gain * fi;
    }
    -k0 * q - root
}

/// The control law the [`Simulator`](super::Simulator) steers the manipulable parameters by.
/// The field of the closed loop evaluates it at every stage, from the gradient at the
/// stage's fixed point; the speed limit ([`SimulationSettings::speed_limit`](super::SimulationSettings::speed_limit))
/// then scales each block's velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum ControlLaw {
    /// The Lyapunov feedback law `u(F)` of [`feedback`] with gain `K₀ > 0`:
    /// `d𝒱/dt ≤ -K₀ FᵀF - |α|`.
    Lyapunov {
        /// The gain `K₀`.
        k0: f64,
    },
}

impl Default for ControlLaw {
    /// [`ControlLaw::Lyapunov`] with `K₀ = 1`.
    fn default() -> Self {
        ControlLaw::Lyapunov { k0: 1.0 }
    }
}

impl std::fmt::Display for ControlLaw {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ControlLaw::Lyapunov { k0 } => write!(f, "Lyapunov law, K0 = {k0}"),
        }
    }
}

/// What a law sees at one point of the closed loop.
pub(crate) struct LawInput<'a> {
    /// `F = ∂𝒱/∂θ₂` over the manipulable components.
    pub(crate) f: &'a [f64],
    /// `α = Gᵀκ`, the rate at which the prescribed motion changes `𝒱`.
    pub(crate) alpha: f64,
}

impl ControlLaw {
    /// Checks the law's gains.
    pub(crate) fn check(&self) -> Result<()> {
        match *self {
            ControlLaw::Lyapunov { k0 } if !(k0 > 0.0 && k0.is_finite()) => {
                Err(Error::InvalidSetting {
                    name: "k0",
                    reason: "K0 must be positive and finite".into(),
                })
            }
            ControlLaw::Lyapunov { .. } => Ok(()),
        }
    }

    /// The control `u` of the manipulable components (written into `u`, as long as `F`);
    /// returns the predicted `d𝒱/dt = α + Fᵀu`.
    pub(crate) fn control(&self, input: &LawInput, u: &mut [f64]) -> f64 {
        match *self {
            ControlLaw::Lyapunov { k0 } => feedback(input.f, input.alpha, k0, u),
        }
    }
}
