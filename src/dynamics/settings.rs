//! The settings of a closed-loop simulation: the law, the horizon and output times, the
//! integrator and the thresholds that report the law's blow-up.

use super::law::ControlLaw;
use crate::capacity::PolicySettings;
use crate::error::{Error, Result};
use crate::soft::SoftSettings;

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

/// Settings of a [`Simulator`](super::Simulator).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimulationSettings {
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
    /// Bellman solver settings (β included).
    pub soft: SoftSettings,
    /// How the constrained policies are computed (route, tolerances) when the simulator has
    /// [`constraints`](super::Simulator::constraints); unused without.
    pub policy: PolicySettings,
}

impl Default for SimulationSettings {
    fn default() -> Self {
        Self {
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
            soft: SoftSettings {
                beta: 10.0,
                ..SoftSettings::default()
            },
            policy: PolicySettings::default(),
        }
    }
}

impl SimulationSettings {
    pub(crate) fn check(&self) -> Result<()> {
        let bad = |name: &'static str, reason: &str| {
            Err(Error::InvalidSetting {
                name,
                reason: reason.to_string(),
            })
        };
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
        Ok(())
    }
}
