//! The optional `"solver"` section: default solver settings stored with a model.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::error::Problem;
use crate::capacity::PolicyRoute;
use crate::soft::Method;

/// A geometric annealing schedule `β ← τ β` from `beta_start` to `beta_end` (docs/math.md §6).
///
/// `parasdm solve` runs it on models with manipulable parameters (unless `--beta` is given);
/// the perturbation is relative to the spread of the parameters (default 1e-3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct AnnealingSpec {
    /// First β (> 0).
    pub beta_start: f64,
    /// Last β (≥ `beta_start`).
    pub beta_end: f64,
    /// Growth factor τ > 1.
    pub factor: f64,
    /// Size of the random perturbation added to the manipulable parameters after each β step
    /// (≥ 0). Default: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub perturbation: Option<f64>,
}

/// Default solver settings stored in a model file; command-line flags override each one.
///
/// `law`, `gain`, `sampling_period`, `branch_search`, `k0`, `time_step`, `horizon`, `integrator`,
/// `output_interval` and `speed_limit` are read by `parasdm simulate` (`uav_network` files,
/// moving `clustering` files); `parasdm solve` ignores them.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SolverSection {
    /// Inverse temperature β > 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub beta: Option<f64>,
    /// Tolerance on the Bellman residual (> 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tolerance: Option<f64>,
    /// Iteration cap (≥ 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_iterations: Option<usize>,
    /// Solver method.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<Method>,
    /// Annealing schedule (used when the model has manipulable parameters).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub annealing: Option<AnnealingSpec>,
    /// The control law of `parasdm simulate` (default `tracking`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub law: Option<LawSpec>,
    /// Gain K > 0 of the tracking law (1/time: ‖F‖ decays like e^{-Kt}; default 10).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gain: Option<f64>,
    /// Sampling period h > 0 of the tracking law: the controller sees the prescribed
    /// parameters every h, predicts the optimum's motion and corrects by Newton steps, and
    /// holds that velocity for the period (default: continuous).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sampling_period: Option<f64>,
    /// Branch search of the continuous tracking law: every `period`, look for a lower
    /// branch of local optima (annealing from scratch, each UAV moved onto another) and fly
    /// to it at bounded speed (default: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub branch_search: Option<BranchSearchSpec>,
    /// Gain K0 > 0 of the Lyapunov feedback law u(F) (`"law": "lyapunov"`; default 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k0: Option<f64>,
    /// Step Δt > 0 of the fixed-step integrators (`euler`, `rk4`) of `parasdm simulate`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_step: Option<f64>,
    /// Simulated time horizon T > 0 of `parasdm simulate`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub horizon: Option<f64>,
    /// Time integrator of `parasdm simulate` (default `adaptive`; `euler` and `rk4` use
    /// `time_step`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub integrator: Option<IntegratorSpec>,
    /// Interval > 0 between recorded frames of `parasdm simulate` (default horizon / 20).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub output_interval: Option<f64>,
    /// Bound > 0 on each UAV's speed in `parasdm simulate`; voids the decrease guarantee.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_limit: Option<f64>,
    /// Route of the constrained policy solves (files with constraints). Default: `fast`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub route: Option<PolicyRoute>,
}

/// The tracking law's search for lower branches of local optima (docs/math.md §8): every
/// `period`, Newton from the candidates' starts; a switch where a strict local minimum's `𝒱`
/// is lower than the tracked one's by more than `margin` (relative).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BranchSearchSpec {
    /// Search every `period` (> 0) time units.
    pub period: f64,
    /// Relative margin ≥ 0 of the switching rule (default 1e-4).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub margin: Option<f64>,
    /// Newton from a deterministic-annealing run from scratch (default true).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub anneal: Option<bool>,
    /// Newton from each UAV moved onto each other one (default true).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub relocations: Option<bool>,
    /// Gain > 0 of the flight to a new branch, `u = v + K (x(t) - θ₂)` (default: `gain`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub transfer_gain: Option<f64>,
}

/// The control law of a closed-loop simulation (docs/math.md §4 and §8).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum LawSpec {
    /// Prediction–correction: `u = -H⁻¹(Mκ + K F)` keeps the manipulable parameters on the
    /// moving optimum (gain `gain`).
    Tracking,
    /// The paper's Lyapunov law `u(F)`: `d𝒱/dt ≤ -K0 FᵀF - |α|` (gain `k0`).
    Lyapunov,
}

/// The time integrator of a closed-loop simulation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum IntegratorSpec {
    /// Bogacki–Shampine 3(2) with error control.
    Adaptive,
    /// Explicit Euler with step `time_step`.
    Euler,
    /// Classical Runge–Kutta 4 with step `time_step`.
    Rk4,
}

fn positive(problems: &mut Vec<Problem>, path: &str, what: &str, value: Option<f64>) {
    if let Some(v) = value {
        if !(v.is_finite() && v > 0.0) {
            problems.push(Problem::new(
                path,
                format!("{what} must be a positive finite number, got {v}"),
            ));
        }
    }
}

fn non_negative(problems: &mut Vec<Problem>, path: &str, what: &str, value: Option<f64>) {
    if let Some(v) = value {
        if !(v.is_finite() && v >= 0.0) {
            problems.push(Problem::new(
                path,
                format!("{what} must be finite and ≥ 0, got {v}"),
            ));
        }
    }
}

impl SolverSection {
    /// Appends every problem of this section to `problems`; `path` is the section's path.
    pub fn validate(&self, path: &str, problems: &mut Vec<Problem>) {
        positive(problems, &format!("{path}.beta"), "β", self.beta);
        positive(
            problems,
            &format!("{path}.tolerance"),
            "the tolerance",
            self.tolerance,
        );
        if self.max_iterations == Some(0) {
            problems.push(Problem::new(
                format!("{path}.max_iterations"),
                "the iteration cap must be at least 1",
            ));
        }
        positive(problems, &format!("{path}.k0"), "K0", self.k0);
        positive(problems, &format!("{path}.gain"), "the gain K", self.gain);
        positive(
            problems,
            &format!("{path}.sampling_period"),
            "the sampling period",
            self.sampling_period,
        );
        let law = self.law.unwrap_or(LawSpec::Tracking);
        let misplaced = match law {
            LawSpec::Tracking if self.k0.is_some() => Some((
                "k0",
                "k0 is the gain of the Lyapunov law, but this file runs the tracking law \
                 (solver.law, default \"tracking\"): set \"law\": \"lyapunov\", or give the \
                 tracking law's gain as \"gain\"",
            )),
            LawSpec::Lyapunov
                if self.gain.is_some()
                    || self.sampling_period.is_some()
                    || self.branch_search.is_some() =>
            {
                Some((
                    if self.gain.is_some() {
                        "gain"
                    } else if self.sampling_period.is_some() {
                        "sampling_period"
                    } else {
                        "branch_search"
                    },
                    "gain, sampling_period and branch_search belong to the tracking law, but \
                     this file runs the Lyapunov law (\"law\": \"lyapunov\", whose gain is \
                     \"k0\")",
                ))
            }
            LawSpec::Tracking if self.sampling_period.is_some() && self.branch_search.is_some() => {
                Some((
                    "branch_search",
                    "branch_search is an option of the continuous tracking law: drop \
                     sampling_period, or the branch search",
                ))
            }
            _ => None,
        };
        if let Some((field, reason)) = misplaced {
            problems.push(Problem::new(format!("{path}.{field}"), reason));
        }
        positive(
            problems,
            &format!("{path}.time_step"),
            "the time step",
            self.time_step,
        );
        positive(
            problems,
            &format!("{path}.horizon"),
            "the horizon",
            self.horizon,
        );
        positive(
            problems,
            &format!("{path}.output_interval"),
            "the output interval",
            self.output_interval,
        );
        positive(
            problems,
            &format!("{path}.speed_limit"),
            "the speed limit",
            self.speed_limit,
        );
        if let Some(b) = &self.branch_search {
            let p = format!("{path}.branch_search");
            positive(
                problems,
                &format!("{p}.period"),
                "the search period",
                Some(b.period),
            );
            non_negative(problems, &format!("{p}.margin"), "the margin", b.margin);
            positive(
                problems,
                &format!("{p}.transfer_gain"),
                "the transfer's gain",
                b.transfer_gain,
            );
        }
        if let Some(a) = &self.annealing {
            let p = format!("{path}.annealing");
            positive(
                problems,
                &format!("{p}.beta_start"),
                "beta_start",
                Some(a.beta_start),
            );
            positive(
                problems,
                &format!("{p}.beta_end"),
                "beta_end",
                Some(a.beta_end),
            );
            if a.beta_end < a.beta_start {
                problems.push(Problem::new(
                    format!("{p}.beta_end"),
                    format!(
                        "beta_end = {} is below beta_start = {}",
                        a.beta_end, a.beta_start
                    ),
                ));
            }
            if !(a.factor.is_finite() && a.factor > 1.0) {
                problems.push(Problem::new(
                    format!("{p}.factor"),
                    format!(
                        "the growth factor τ must be finite and > 1, got {}",
                        a.factor
                    ),
                ));
            }
            non_negative(
                problems,
                &format!("{p}.perturbation"),
                "the perturbation",
                a.perturbation,
            );
        }
    }
}
