//! The settings of annealing: the β schedule, the parameter update and the splitting.

use crate::capacity::PolicySettings;
use crate::error::{Error, Result};
use crate::macros::setters;
use crate::soft::SoftSettings;

/// How the manipulable parameters move at each β.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ParameterUpdate {
    /// Centroid if the model declares squared-distance costs, else gradient.
    #[default]
    Auto,
    /// Steepest descent with backtracking on the adjoint gradient.
    Gradient,
    /// Exact weighted-centroid minimisation (needs [`ParaSdm::squared_distance_terms`](crate::ParaSdm::squared_distance_terms)).
    Centroid,
}

/// How coincident manipulable blocks split between β steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Splitting {
    /// Park all but one of each group of coincident blocks out of play; a facility past its
    /// critical β `1/(2λ_max)` of its flow-weighted covariance takes a parked copy and
    /// splits along the principal direction, earliest critical β first, with the β step
    /// shortened to land just past it; kick only the facilities that stand alone (module
    /// `split`, after Rose's mass-constrained annealing). Centroid models only (others fall
    /// back to `Random`).
    #[default]
    MassConstrained,
    /// Kick every manipulable component by a seeded uniform amount.
    Random,
}

/// Settings of an [`Annealer`](super::Annealer): the β schedule, the parameter update, the
/// splitting and how each fixed point is solved.
///
/// ```
/// use parasdm::anneal::{AnnealSettings, Splitting};
/// let settings = AnnealSettings::default().beta_min(0.1).growth(1.2).splitting(Splitting::Random);
/// assert!(settings.validate().is_ok());
/// assert!(settings.growth(1.0).validate().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct AnnealSettings {
    /// First β (raised automatically if the free energy diverges there).
    pub beta_min: f64,
    /// Last β.
    pub beta_max: f64,
    /// Growth factor τ > 1 of β per step.
    pub growth: f64,
    /// Size of the seeded perturbation after each β step, relative to the spread of the
    /// parameters (0 disables it).
    pub perturbation: f64,
    /// Seed of the perturbation.
    pub seed: u64,
    /// How coincident blocks split (the size of a split is `perturbation`).
    pub splitting: Splitting,
    /// Parameter update rule.
    pub update: ParameterUpdate,
    /// Cap on parameter rounds (centroid) or line-search steps (gradient) per β.
    pub max_parameter_iterations: usize,
    /// Stop the rounds at a β when the parameters move less than this, relative to their spread.
    pub parameter_tolerance: f64,
    /// Depth `m` of the Anderson acceleration of the centroid rounds: a round first tries
    /// the Anderson step from the last `m` rounds and keeps it where `𝒱` does not rise
    /// (docs/math.md §6). 0: plain rounds `θ ← T(θ)`.
    pub acceleration_depth: usize,
    /// Two manipulable blocks closer than this (relative to the spread) count as one position.
    pub distinct_tolerance: f64,
    /// After `beta_max`, polish the parameters on the hard objective (alternate optimal
    /// routes and the exact minimiser for fixed routes, to rounding level), then relocate
    /// facilities where that lowers the hard cost (centroid models only; every move kept
    /// only where the hard cost falls).
    pub hard_polish: bool,
    /// When the polish's relocation moved a facility, anneal again from the relocated
    /// parameters just past the receiver's critical β and keep the better end (centroid
    /// models with mass-constrained splitting; docs/math.md §6, step 6).
    pub resume_after_relocation: bool,
    /// How each soft fixed point is solved (β is the schedule's).
    pub soft: SoftSettings,
    /// How the constrained policies are computed (route, tolerances) when the annealer has
    /// [`constraints`](super::Annealer::constraints); unused without.
    pub policy: PolicySettings,
}

impl Default for AnnealSettings {
    fn default() -> Self {
        Self {
            beta_min: 1e-4,
            beta_max: 1e4,
            growth: 1.5,
            perturbation: 1e-3,
            seed: 0,
            splitting: Splitting::MassConstrained,
            update: ParameterUpdate::Auto,
            max_parameter_iterations: 100,
            parameter_tolerance: 1e-7,
            acceleration_depth: 5,
            distinct_tolerance: 1e-3,
            hard_polish: true,
            resume_after_relocation: true,
            // near a critical β (γ = 1) value iteration crawls: give up early, back off instead
            soft: SoftSettings::default().max_iterations(20_000),
            policy: PolicySettings::default(),
        }
    }
}

setters!(AnnealSettings {
    beta_min: f64,
    beta_max: f64,
    growth: f64,
    perturbation: f64,
    seed: u64,
    splitting: Splitting,
    update: ParameterUpdate,
    max_parameter_iterations: usize,
    parameter_tolerance: f64,
    acceleration_depth: usize,
    distinct_tolerance: f64,
    hard_polish: bool,
    resume_after_relocation: bool,
    soft: SoftSettings,
    policy: PolicySettings,
});

impl AnnealSettings {
    /// Checks the schedule (`0 < beta_min ≤ beta_max`, finite; `growth > 1`), the
    /// perturbation, the rounds and tolerances, and the soft and policy solvers' settings.
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &'static str, reason: &str| {
            Err(Error::InvalidSetting {
                name,
                reason: reason.to_string(),
            })
        };
        if !(self.beta_min > 0.0 && self.beta_min.is_finite()) {
            return bad("beta_min", "must be positive and finite");
        }
        if !(self.beta_max >= self.beta_min && self.beta_max.is_finite()) {
            return bad("beta_max", "must be finite and at least beta_min");
        }
        if !(self.growth > 1.0 && self.growth.is_finite()) {
            return bad("growth", "τ must be greater than 1");
        }
        if !(self.perturbation >= 0.0 && self.perturbation.is_finite()) {
            return bad("perturbation", "must be non-negative");
        }
        if self.max_parameter_iterations == 0 {
            return bad("max_parameter_iterations", "must be at least 1");
        }
        if !(self.parameter_tolerance > 0.0 && self.distinct_tolerance > 0.0) {
            return bad("parameter_tolerance", "tolerances must be positive");
        }
        self.soft.validate()?;
        self.policy.validate()
    }
}
