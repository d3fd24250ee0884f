//! The exact local optimum the tracking law follows (docs/math.md §8): at frozen prescribed
//! parameters θ₁, the stationary point of the manipulable ones,
//!
//! $$\theta_2^\star = \arg\min_{\theta_2} 𝒱(\theta_1, \theta_2) \quad (F = 0),$$
//!
//! by damped Newton from a given θ₂: each step `d = -(H + λI)⁻¹F` with the tracking law's
//! Levenberg–Marquardt shift λ ([`tracking`](super::tracking())), then backtracking (halving
//! from 1) until `𝒱` does not rise. With policy constraints `𝒱` is the constrained free
//! energy of [`ConstrainedSolver`], `F` its exact gradient and `H` central differences of
//! it, as the law takes them. It is the reference the law is measured against: started from
//! the last optimum at each sample time, it follows the branch the law tracks.

use super::tracking::tracking;
use crate::capacity::{ConstrainedSettings, ConstrainedSolver, Constraint};
use crate::error::{Error, Result};
use crate::model::params::{Parameters, Role};
use crate::model::ParaSdm;
use crate::soft::{SoftSettings, SoftSolver};
use crate::solver::{Drivable, FixedPointSolver};
use faer::Mat;

/// Smallest backtracking factor tried before a Newton step counts as failed.
const SMALLEST_STEP: f64 = 1e-8;

/// A local optimum found by [`LocalOptimizer::optimum`].
#[derive(Debug, Clone, PartialEq)]
pub struct LocalOptimum {
    /// The full parameter vector: the prescribed components as given, the manipulable ones at
    /// the optimum.
    pub parameters: Vec<f64>,
    /// `𝒱` there.
    pub free_energy: f64,
    /// `‖F‖` there.
    pub residual: f64,
    /// Newton steps taken.
    pub steps: usize,
}

/// The solver [`LocalOptimizer`] runs on (boxed: the two differ in size by a kilobyte).
enum Inner<'m> {
    Soft(Box<SoftSolver<'m>>),
    Constrained(Box<ConstrainedSolver<'m>>),
}

/// Damped Newton for the local optimum of the manipulable parameters at frozen prescribed
/// ones (docs/math.md §8); keeps its solver, so a sequence of calls along a
/// trajectory is warm-started.
///
/// ```
/// use parasdm::dynamics::LocalOptimizer;
/// use parasdm::models::relay::RelayNetwork;
/// use parasdm::ParaSdm;
/// // two still users, one UAV, a fixed base
/// let model = RelayNetwork::uav(&[[0.0, 1.0], [2.0, 1.0]], vec![None, None], [1.0, -2.0], None, vec![[0.0, 0.0]])?;
/// let mut newton = LocalOptimizer::new(&model, &[], 1.0)?;
/// let found = newton.optimum(model.parameters().as_slice())?;
/// assert!(found.residual <= 1e-9);
/// # Ok::<(), parasdm::Error>(())
/// ```
pub struct LocalOptimizer<'m> {
    inner: Inner<'m>,
    params: Parameters,
    manipulable: Vec<usize>,
    tolerance: f64,
    max_steps: usize,
}

impl std::fmt::Debug for LocalOptimizer<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LocalOptimizer")
            .field("tolerance", &self.tolerance)
            .field("max_steps", &self.max_steps)
            .finish()
    }
}

impl<'m> LocalOptimizer<'m> {
    /// Newton on `model`'s `𝒱` at `beta`, under `constraints` (empty: none), to `‖F‖ ≤ 1e-12`
    /// in at most 60 steps; the fixed points solved to 1e-14 (without constraints) or at the
    /// constrained solver's default tolerance.
    pub fn new(model: &'m dyn ParaSdm, constraints: &[Constraint], beta: f64) -> Result<Self> {
        let inner = if constraints.is_empty() {
            Inner::Soft(Box::new(SoftSolver::new(
                model,
                beta,
                SoftSettings::default().tolerance(1e-14),
            )?))
        } else {
            Inner::Constrained(Box::new(ConstrainedSolver::new(
                model,
                constraints,
                beta,
                ConstrainedSettings::default(),
            )?))
        };
        let params = model.parameters();
        Ok(Self {
            inner,
            manipulable: params.components_with(Role::Manipulable),
            params,
            tolerance: 1e-12,
            max_steps: 60,
        })
    }

    /// Stops at `‖F‖ ≤ tolerance` (> 0) instead.
    pub fn tolerance(mut self, tolerance: f64) -> Result<Self> {
        crate::error::positive_finite("tolerance", tolerance)?;
        self.tolerance = tolerance;
        Ok(self)
    }

    /// The local optimum from `theta` (full parameter vector): Newton until `‖F‖ ≤` the
    /// tolerance, the step cap, or a step along which `𝒱` no longer falls (the solve's
    /// accuracy reached); the result says how far it got.
    pub fn optimum(&mut self, theta: &[f64]) -> Result<LocalOptimum> {
        self.check(theta)?;
        let (tolerance, max_steps) = (self.tolerance, self.max_steps);
        let (params, manipulable) = (&mut self.params, &self.manipulable);
        match &mut self.inner {
            Inner::Soft(s) => newton(&mut **s, params, manipulable, theta, tolerance, max_steps),
            Inner::Constrained(s) => {
                newton(&mut **s, params, manipulable, theta, tolerance, max_steps)
            }
        }
    }
}

impl LocalOptimizer<'_> {
    /// `H = ∂²𝒱/∂θ₂²` and `Mκ = (∂²𝒱/∂θ₂∂θ₁)κ` at `theta` (full parameter vector; `kappa`
    /// laid out like it), as the tracking law takes them: the local optimum's own velocity
    /// there is `-H⁻¹Mκ`, and `H ≻ 0` says it is a strict local minimum.
    pub fn curvature(&mut self, theta: &[f64], kappa: &[f64]) -> Result<(Mat<f64>, Vec<f64>)> {
        self.check(theta)?;
        if kappa.len() != theta.len() {
            return Err(Error::ParameterMismatch {
                reason: format!(
                    "κ has {} components, the model {}",
                    kappa.len(),
                    theta.len()
                ),
            });
        }
        let params = &mut self.params;
        match &mut self.inner {
            Inner::Soft(s) => {
                free_energy_at(&mut **s, params, theta)?;
                s.tracking_curvature(params, kappa)
            }
            Inner::Constrained(s) => {
                free_energy_at(&mut **s, params, theta)?;
                s.tracking_curvature(params, kappa)
            }
        }
    }

    /// Refuses a start of the wrong length or with a non-finite component.
    fn check(&self, theta: &[f64]) -> Result<()> {
        if theta.len() != self.params.len() || theta.iter().any(|x| !x.is_finite()) {
            return Err(Error::ParameterMismatch {
                reason: format!(
                    "the start has {} components (the model {}), or a non-finite one",
                    theta.len(),
                    self.params.len()
                ),
            });
        }
        Ok(())
    }
}

/// `𝒱` at `x` (and the solver left solved there).
fn free_energy_at<'m, S: FixedPointSolver<'m>>(
    solver: &mut S,
    params: &mut Parameters,
    x: &[f64],
) -> Result<f64> {
    params.as_mut_slice().copy_from_slice(x);
    solver.set_parameters(params)?;
    Ok(solver.solve()?.as_ref().free_energy)
}

/// The damped Newton iteration of [`LocalOptimizer::optimum`] on `solver`.
fn newton<'m, S: Drivable<'m>>(
    solver: &mut S,
    params: &mut Parameters,
    manipulable: &[usize],
    theta: &[f64],
    tolerance: f64,
    max_steps: usize,
) -> Result<LocalOptimum> {
    let mut x = theta.to_vec();
    let mut value = free_energy_at(solver, params, &x)?;
    let zero = vec![0.0; theta.len()];
    let mut steps = 0;
    loop {
        let gradient = solver.gradient()?;
        let f: Vec<f64> = manipulable.iter().map(|&i| gradient[i]).collect();
        let residual = f.iter().map(|v| v * v).sum::<f64>().sqrt();
        let done = LocalOptimum {
            parameters: x.clone(),
            free_energy: value,
            residual,
            steps,
        };
        if residual <= tolerance || steps >= max_steps {
            return Ok(done);
        }
        let (h, _) = solver.tracking_curvature(params, &zero)?;
        let mut step = vec![0.0; f.len()];
        if tracking(h.as_ref(), &zero[..f.len()], &f, 1.0, &mut step).is_none() {
            free_energy_at(solver, params, &x)?;
            return Ok(done);
        }
        let mut t = 1.0;
        let accepted = loop {
            let mut trial = x.clone();
            for (&i, s) in manipulable.iter().zip(&step) {
                trial[i] += t * s;
            }
            let v = free_energy_at(solver, params, &trial)?;
            if v <= value {
                break Some((trial, v));
            }
            t *= 0.5;
            if t < SMALLEST_STEP {
                break None;
            }
        };
        match accepted {
            Some((y, v)) => (x, value) = (y, v),
            None => {
                free_energy_at(solver, params, &x)?;
                return Ok(done);
            }
        }
        steps += 1;
    }
}
