//! The control laws that steer the manipulable parameters ([`ControlLaw`]): the
//! prediction–correction tracking law (docs/math.md §8, [`tracking`](super::tracking)) and
//! the Lyapunov feedback law `u(F)` itself (docs/math.md §4, the paper's eq.
//! `Control_choice1`).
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

use super::tracking::{tracking_within, TrackingStep};
use crate::error::{positive_finite, Result};
use crate::macros::setters;
use faer::Mat;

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

/// The gain `K` of the default [`ControlLaw::Tracking`]: `‖F‖` falls by `e^{-10}` in one time
/// unit, a tenth of the 0.01 steps of the bundled fixed-step runs per e-fold.
pub const DEFAULT_TRACKING_GAIN: f64 = 10.0;

/// The control law the [`Simulator`](super::Simulator) steers the manipulable parameters by.
/// The field of the closed loop evaluates it at every stage, from the gradient (and, for the
/// tracking law, the Hessian) at the stage's fixed point; the speed limit
/// ([`SimulationSettings::speed_limit`](super::SimulationSettings::speed_limit)) then scales
/// each block's velocity, keeping its direction.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum ControlLaw {
    /// The prediction–correction law `u = -(H + λI)⁻¹(Mκ + K F)` of
    /// [`tracking`](super::tracking()) with gain `K > 0`: `dF/dt = -K F` wherever `H ≻ 0`, so
    /// the manipulable parameters converge to the moving stationary point and then fly with
    /// it (docs/math.md §8). `λ` is the Levenberg–Marquardt shift of the stated rule.
    Tracking {
        /// The gain `K` (1/time): `‖F‖` decays like `e^{-Kt}`.
        gain: f64,
        /// `Some`: the sampled-data form of [`Sampling`] (`gain` is then unused); `None`:
        /// continuous.
        sampling: Option<Sampling>,
    },
    /// The Lyapunov feedback law `u(F)` of [`feedback`] with gain `K₀ > 0`:
    /// `d𝒱/dt ≤ -K₀ FᵀF - |α|`.
    Lyapunov {
        /// The gain `K₀`.
        k0: f64,
    },
}

impl Default for ControlLaw {
    /// [`ControlLaw::Tracking`], continuous, with `K` = [`DEFAULT_TRACKING_GAIN`].
    fn default() -> Self {
        ControlLaw::Tracking {
            gain: DEFAULT_TRACKING_GAIN,
            sampling: None,
        }
    }
}

impl std::fmt::Display for ControlLaw {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ControlLaw::Tracking {
                sampling: Some(s), ..
            } => write!(f, "sampled tracking law, h = {}", s.period),
            ControlLaw::Tracking { gain, .. } => write!(f, "tracking law, K = {gain}"),
            ControlLaw::Lyapunov { k0 } => write!(f, "Lyapunov law, K0 = {k0}"),
        }
    }
}

/// The sampled-data form of the tracking law (docs/math.md §8): the controller sees the
/// prescribed parameters at `t_k = k h` only (a real UAV's update period `h`). At each
/// sample it takes `corrections` Newton steps `-(H + λI)⁻¹F` on the problem frozen at `t_k`,
/// then, with `prediction`, the step `-(H + λI)⁻¹Mκ h` along the optimum's motion, and holds
/// the velocity that reaches that point at `t_{k+1}`. With prediction the error at the
/// samples is `O(h²)`, without `O(h)` (Simonetto et al., IEEE TSP 2016).
///
/// ```
/// use parasdm::dynamics::{ControlLaw, Sampling};
/// let law = ControlLaw::Tracking { gain: 10.0, sampling: Some(Sampling::every(0.1)) };
/// assert_eq!(law.to_string(), "sampled tracking law, h = 0.1");
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct Sampling {
    /// The period `h > 0`.
    pub period: f64,
    /// Newton corrections per sample (each one more solve with its Hessian).
    pub corrections: usize,
    /// Whether to predict the optimum's motion over the period.
    pub prediction: bool,
}

impl Sampling {
    /// Every `period`, one Newton correction and the prediction.
    pub fn every(period: f64) -> Self {
        Self {
            period,
            corrections: 1,
            prediction: true,
        }
    }
}

setters!(Sampling {
    corrections: usize,
    prediction: bool,
});

/// What a law sees at one point of the closed loop.
pub(crate) struct LawInput<'a> {
    /// `F = ∂𝒱/∂θ₂` over the manipulable components.
    pub(crate) f: &'a [f64],
    /// `α = Gᵀκ`, the rate at which the prescribed motion changes `𝒱`.
    pub(crate) alpha: f64,
    /// `H = ∂²𝒱/∂θ₂²` and `Mκ` over the manipulable components, if the law needs them.
    pub(crate) curvature: Option<(&'a Mat<f64>, &'a [f64])>,
    /// The speed limit and the manipulable blocks as ranges of `u`, if there is one: the
    /// tracking law meets it by raising its shift ([`tracking_within`]).
    pub(crate) limit: Option<(&'a [std::ops::Range<usize>], f64)>,
}

/// What a law did at one point, besides writing `u`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LawOutput {
    /// `d𝒱/dt = α + Fᵀu` the law predicts.
    pub(crate) predicted: f64,
    /// The tracking law's solve, if it ran (`None` for the Lyapunov law, and when the tracking
    /// law fell back to it).
    pub(crate) tracking: Option<TrackingStep>,
    /// Whether the tracking law regularised `H` or fell back to the Lyapunov law.
    pub(crate) regularised: bool,
    /// Whether the tracking law raised its shift to meet the speed limit.
    pub(crate) limited: bool,
}

impl ControlLaw {
    /// Checks the law's gains.
    pub(crate) fn check(&self) -> Result<()> {
        match *self {
            ControlLaw::Tracking { gain, sampling } => {
                positive_finite("gain", gain)?;
                sampling.map_or(Ok(()), |s| positive_finite("sampling_period", s.period))
            }
            ControlLaw::Lyapunov { k0 } => positive_finite("k0", k0),
        }
    }

    /// The sampled-data form, if the law is the sampled tracking law.
    pub(crate) fn sampling(&self) -> Option<Sampling> {
        match *self {
            ControlLaw::Tracking { sampling, .. } => sampling,
            ControlLaw::Lyapunov { .. } => None,
        }
    }

    /// Whether the law needs `H` and `Mκ` ([`LawInput::curvature`]).
    pub(crate) fn needs_curvature(&self) -> bool {
        matches!(self, ControlLaw::Tracking { .. })
    }

    /// Whether the law makes `𝒱` decrease (the adaptive integrator then rejects steps that
    /// raise it); the tracking law steers `F` to 0 instead, and `𝒱` rises with the optimum's
    /// own cost whenever the prescribed motion raises it.
    pub(crate) fn decreases_free_energy(&self) -> bool {
        matches!(self, ControlLaw::Lyapunov { .. })
    }

    /// The control `u` of the manipulable components (written into `u`, as long as `F`).
    /// The tracking law without [`LawInput::curvature`], or with an `H` that has no
    /// curvature at all (zero or not finite), falls back to the Lyapunov law with `K₀ = K`.
    pub(crate) fn control(&self, input: &LawInput, u: &mut [f64]) -> LawOutput {
        let lyapunov = |k0: f64, u: &mut [f64], regularised| LawOutput {
            predicted: feedback(input.f, input.alpha, k0, u),
            tracking: None,
            regularised,
            limited: false,
        };
        match *self {
            ControlLaw::Lyapunov { k0 } => lyapunov(k0, u, false),
            ControlLaw::Tracking { gain, .. } => {
                let (blocks, limit) = input.limit.unwrap_or((&[], f64::INFINITY));
                let step = input.curvature.and_then(|(h, m_kappa)| {
                    tracking_within(h.as_ref(), m_kappa, input.f, gain, blocks, limit, u)
                });
                match step {
                    Some((step, raised)) => LawOutput {
                        predicted: input.alpha
                            + input.f.iter().zip(&*u).map(|(f, u)| f * u).sum::<f64>(),
                        tracking: Some(step),
                        regularised: step.regularised(),
                        limited: raised > 0.0,
                    },
                    None => lyapunov(gain, u, true),
                }
            }
        }
    }
}
