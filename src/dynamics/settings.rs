//! The settings of a closed-loop simulation: the law, the horizon and output times, the
//! integrator and the thresholds that report the law's blow-up.

use super::branch::BranchSearch;
use super::law::ControlLaw;
use crate::capacity::PolicySettings;
use crate::error::{Compact, Error, Result};
use crate::macros::setters;
use crate::soft::{check_beta, SoftSettings};

/// Time integrator of a [`Simulator`](super::Simulator).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Integrator {
    /// Bogacki–Shampine 3(2) with error control on θ.
    Adaptive {
        /// Relative tolerance of the local error.
        rtol: f64,
        /// Absolute tolerance of the local error.
        atol: f64,
    },
    /// Explicit Euler with a fixed step.
    Euler {
        /// Step size.
        step: f64,
    },
    /// Classical fourth-order Runge–Kutta with a fixed step.
    Rk4 {
        /// Step size.
        step: f64,
    },
}

/// Settings of a [`Simulator`](super::Simulator): the inverse temperature the closed loop
/// runs at, the law, the horizon and output times, the integrator and the thresholds that
/// report the law's blow-up.
///
/// ```
/// use parasdm::dynamics::{ControlLaw, Integrator, SimulationSettings};
/// let settings = SimulationSettings::default()
///     .beta(5.0)
///     .law(ControlLaw::Lyapunov { k0: 2.0 })
///     .integrator(Integrator::Rk4 { step: 1e-3 })
///     .speed_limit(Some(1.5));
/// assert!(settings.validate().is_ok());
/// assert!(settings.horizon(0.0).validate().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct SimulationSettings {
    /// Inverse temperature β > 0 of every fixed point.
    pub beta: f64,
    /// The control law of the manipulable parameters.
    pub law: ControlLaw,
    /// Final time.
    pub horizon: f64,
    /// Frames (parameters, routes) are recorded at multiples of this interval.
    pub output_interval: f64,
    /// Integrator.
    pub integrator: Integrator,
    /// Optional bound on each manipulable block's speed; voids the decrease guarantee.
    pub speed_limit: Option<f64>,
    /// A control norm beyond this is reported as the law's blow-up.
    pub max_control_norm: f64,
    /// An adaptive step below this is reported as the law's blow-up.
    pub min_step: f64,
    /// More accepted steps than this end the run with a flagged stop: the adaptive step has
    /// stalled, typically because the law slides along `F ≈ 0` while `α > 0` (docs/math.md §4).
    pub max_steps: usize,
    /// Report the Taylor predictor's error at every accepted step (docs/math.md §5).
    pub taylor: bool,
    /// Under the continuous tracking law: search for lower branches of local optima at
    /// intervals and fly to them ([`BranchSearch`]); `None`: follow the branch it is on.
    pub branch_search: Option<BranchSearch>,
    /// How each soft fixed point is solved.
    pub soft: SoftSettings,
    /// How the constrained policies are computed (route, tolerances) when the simulator has
    /// [`constraints`](super::Simulator::constraints); unused without.
    pub policy: PolicySettings,
}

impl Default for SimulationSettings {
    fn default() -> Self {
        Self {
            beta: 10.0,
            law: ControlLaw::default(),
            horizon: 1.0,
            output_interval: 0.1,
            integrator: Integrator::Adaptive {
                rtol: 1e-8,
                atol: 1e-10,
            },
            speed_limit: None,
            max_control_norm: 1e6,
            min_step: 1e-12,
            max_steps: 200_000,
            taylor: false,
            branch_search: None,
            soft: SoftSettings::default(),
            policy: PolicySettings::default(),
        }
    }
}

setters!(SimulationSettings {
    beta: f64,
    law: ControlLaw,
    horizon: f64,
    output_interval: f64,
    integrator: Integrator,
    speed_limit: Option<f64>,
    max_control_norm: f64,
    min_step: f64,
    max_steps: usize,
    taylor: bool,
    branch_search: Option<BranchSearch>,
    soft: SoftSettings,
    policy: PolicySettings,
});

impl SimulationSettings {
    /// Checks every setting: β, the law's gains, a positive finite horizon, an output
    /// interval within it, positive integrator steps or tolerances, a positive speed limit
    /// and blow-up thresholds, a branch search only under the continuous tracking law, and
    /// the soft and policy solvers' settings.
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &'static str, reason: &str| {
            Err(Error::InvalidSetting {
                name,
                reason: reason.to_string(),
            })
        };
        check_beta(self.beta)?;
        self.law.check()?;
        if !(self.horizon > 0.0 && self.horizon.is_finite()) {
            return bad("horizon", "must be positive and finite");
        }
        if !(self.output_interval > 0.0 && self.output_interval <= self.horizon) {
            return bad(
                "output_interval",
                "must be positive and at most the horizon",
            );
        }
        let step_ok = match self.integrator {
            Integrator::Adaptive { rtol, atol } => rtol > 0.0 && atol > 0.0,
            Integrator::Euler { step } | Integrator::Rk4 { step } => step > 0.0 && step.is_finite(),
        };
        if !step_ok {
            return bad("integrator", "tolerances and steps must be positive");
        }
        if let Some(v) = self.speed_limit {
            if !(v > 0.0) {
                return bad("speed_limit", "must be positive");
            }
        }
        if !(self.max_control_norm > 0.0 && self.min_step > 0.0 && self.max_steps > 0) {
            return bad("max_control_norm", "blow-up thresholds must be positive");
        }
        // every frame ends a step and a fixed step (a sampled law's period, else the
        // integrator's step) takes horizon / step more: a run that cannot fit max_steps is
        // refused before it starts (and before its frames are stored)
        let frames = self.horizon / self.output_interval;
        let fixed = match (self.law.sampling(), self.integrator) {
            (Some(sampling), _) => self.horizon / sampling.period,
            (None, Integrator::Euler { step } | Integrator::Rk4 { step }) => self.horizon / step,
            (None, Integrator::Adaptive { .. }) => 0.0,
        };
        if frames + fixed > self.max_steps as f64 {
            return Err(Error::InvalidSetting {
                name: if fixed > frames { "integrator" } else { "output_interval" },
                reason: format!(
                    "the horizon {} needs {} frames (output interval {}) and {} fixed steps, more than max_steps = {}: use a longer output interval or step, a shorter horizon, or a larger max_steps",
                    Compact(self.horizon),
                    Compact(frames.ceil()),
                    Compact(self.output_interval),
                    Compact(fixed.ceil()),
                    self.max_steps
                ),
            });
        }
        if let Some(search) = &self.branch_search {
            search.validate()?;
            if !matches!(self.law, ControlLaw::Tracking { sampling: None, .. }) {
                return bad(
                    "branch_search",
                    "is an option of the continuous tracking law (not of the sampled form or the Lyapunov law)",
                );
            }
        }
        self.soft.validate()?;
        self.policy.validate()
    }
}
