//! What a closed-loop simulation records: accepted steps, frames at the output times, and
//! why it stopped.

use serde::Serialize;

/// One accepted integration step (serialised as a row of `parasdm simulate`'s `steps`).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[non_exhaustive]
pub struct StepRecord {
    /// Time at the end of the step.
    pub t: f64,
    /// Step size.
    pub step: f64,
    /// `𝒱` at the end of the step.
    pub free_energy: f64,
    /// `‖F‖` at the end of the step.
    pub grad_norm: f64,
    /// `α = Gᵀκ` at the end of the step.
    pub alpha: f64,
    /// `‖u‖` at the end of the step.
    pub control_norm: f64,
    /// `d𝒱/dt` predicted by the law at the start of the step.
    pub vdot_predicted: f64,
    /// `(𝒱(t) - 𝒱(t - h)) / h`.
    pub vdot_realised: f64,
    /// Bellman backups spent on the step (all stages).
    pub sweeps: usize,
    /// Wall time of the step in seconds.
    pub wall_time: f64,
    /// Whether the speed limit cut `u` at the end of this step (under the tracking law by
    /// raising its shift, [`tracking_within`](super::tracking_within); otherwise by scaling a
    /// block's velocity down to the limit, its direction kept).
    pub saturated: bool,
    /// Under the tracking law: whether `H` at the end of the step needed the
    /// Levenberg–Marquardt shift (indefinite or nearly singular: a route switch, a split,
    /// a UAV serving nobody) or had no curvature, so that the Lyapunov law stood in
    /// (docs/math.md §8). Always false under the Lyapunov law.
    pub hessian_regularised: bool,
    /// Under the tracking law: `‖(H + λI)⁻¹F‖` at the end of the step, the Newton estimate
    /// of the distance to the local optimum (`‖F‖` itself is `grad_norm`); `None` under the
    /// Lyapunov law or its fall-back.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tracking_error: Option<f64>,
    /// `‖T(V + δV) - V*‖_∞` of the Taylor predictor, if requested.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub taylor_error: Option<f64>,
    /// With constraints ([`Simulator::constraints`](super::Simulator::constraints)):
    /// `max_j (load_j - c_j)` at the end of the step (≤ 0 when every capacity holds).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub constraint_excess: Option<f64>,
    /// With exclusion constraints ([`Simulator::exclusion`](super::Simulator::exclusion)):
    /// the worst constraint margin at the end of the step (a length, ≥ 0 when every no-fly
    /// zone and the minimum separation hold).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub exclusion_margin: Option<f64>,
    /// Whether the exclusion constraints' filter removed an inward component of `u` at the
    /// end of the step (a position slides along a constraint's boundary).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub filtered: bool,
    /// With a [`BranchSearch`](super::BranchSearch): whether the step ended in a transfer to
    /// a lower branch (the law flew towards the new branch's optimum instead of tracking the
    /// present one).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub branch_switching: bool,
}

/// The state of the network at an output time.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct Frame {
    /// Time.
    pub t: f64,
    /// Full parameter vector θ.
    pub parameters: Vec<f64>,
    /// Most likely next action of every state (`None` at terminals).
    pub routes: Vec<Option<usize>>,
    /// `𝒱`.
    pub free_energy: f64,
    /// `V*(s)` of every state (0 at terminals).
    pub values: Vec<f64>,
    /// With constraints ([`Simulator::constraints`](super::Simulator::constraints)): the load
    /// `Σ g_j μ` of every constraint (for a capacity, the expected inflow into its state);
    /// empty without.
    pub loads: Vec<f64>,
    /// With constraints: the price `λ_j ≥ 0` of every constraint; empty without.
    pub prices: Vec<f64>,
}

/// Why a simulation ended (serialised as `{"kind": "horizon"}` or `{"kind": "blow_up", …}`).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Stop {
    /// The horizon was reached.
    Horizon,
    /// The law demanded unbounded speed (or the step size collapsed).
    BlowUp {
        /// Time of the stop.
        t: f64,
        /// α at that time.
        alpha: f64,
        /// ‖F‖ at that time.
        grad_norm: f64,
        /// ‖u‖ at that time.
        control_norm: f64,
        /// What tripped.
        reason: String,
    },
}

/// What a [`Simulator`](super::Simulator) run recorded.
#[derive(Debug, Clone)]
#[non_exhaustive]
pub struct Simulation {
    /// Accepted steps.
    pub steps: Vec<StepRecord>,
    /// Frames at t = 0 and every output interval.
    pub frames: Vec<Frame>,
    /// Why it ended.
    pub stop: Stop,
    /// True if the speed limit ever cut `u`: `d𝒱/dt ≤ 0` is then not guaranteed.
    pub guarantee_voided: bool,
    /// Right-hand-side evaluations (each a Bellman solve and an adjoint).
    pub evaluations: usize,
    /// Rejected adaptive steps.
    pub rejected: usize,
    /// Accepted steps that ended violating an exclusion constraint (beyond
    /// [`FEASIBILITY_TOLERANCE`](crate::model::exclusion::FEASIBILITY_TOLERANCE)); 0 without.
    pub exclusion_violations: usize,
    /// Accepted steps whose end the exclusion filter acted on.
    pub filtered_steps: usize,
    /// With a [`BranchSearch`](super::BranchSearch): every switch to a lower branch, in time
    /// order; empty without.
    pub branch_switches: Vec<super::BranchSwitch>,
    /// Accepted steps that ended in a transfer to a lower branch
    /// ([`StepRecord::branch_switching`]).
    pub switching_steps: usize,
}
