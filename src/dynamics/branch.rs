//! Branch search for the tracking law (docs/math.md §8): the law follows one branch of local
//! optima `θ₂*(t)`, and where another branch is lower it stays on the worse one until its
//! branch ends at a fold. A [`BranchSearch`] looks for other branches every `period` time
//! units and moves the manipulable parameters to a lower one at bounded speed.
//!
//! **Search.** At the present prescribed parameters θ₁, the tracked optimum `x₀` is
//! [`LocalOptimizer`] (damped Newton) from the present θ₂. The candidates are damped Newton
//! from (i) the annealed parameters of a deterministic-annealing run from scratch
//! ([`Annealer`], the global method of the static problem), if `anneal`, and (ii) with
//! `relocations`, each manipulable block moved onto each other block of its size (a quarter
//! of the way back: coincident relays would close zero-cost cycles), each labelled like the
//! present blocks by the minimal-cost assignment of positions where the model is symmetric
//! under it. A candidate whose fixed point diverges or does not converge (an
//! [`ErrorCategory`] `Divergence` or `NotConverged` on its way) is dropped.
//!
//! **Switching rule.** A candidate `x` replaces the tracked branch when it is another local
//! optimum (farther than [`SAME_BRANCH`] from `x₀` in some component), a strict local
//! minimum (`H ≻ 0`: its smallest eigenvalue above `ε max_i |λ_i|`, [`RIDGE`]), feasible
//! under the exclusion constraints, and lower by more than the margin,
//!
//! $$𝒱(x) < 𝒱(x_0) - m \,\lvert 𝒱(x_0) \rvert ,$$
//!
//! the lowest such candidate first. The relative margin `m` is the hysteresis: two branches
//! within it are not worth a flight, and the law does not chatter between them.
//!
//! **Transfer.** After a switch at `t_s` the manipulable parameters fly towards the target
//! `x(t) = x + v (t - t_s)`, with `v = -H⁻¹Mκ` the new branch's own velocity there (the
//! tracking law's prediction), by
//!
//! $$u = v + K\,\big(x(t) - \theta_2\big),$$
//!
//! (`K` the law's gain, or [`BranchSearch::transfer_gain`]),
//! all blocks scaled by one factor so that the fastest is within the speed limit (the
//! direction of the whole move kept: every block arrives together). At every search time of
//! the transfer the target is re-solved (Newton from `x(t)`): the transfer ends when Newton
//! from the present θ₂ lands on it (within [`SAME_BRANCH`]), the plain tracking law then
//! follows the new branch; it is abandoned (the plain law again, on the branch it is in)
//! when the target is no longer lower by the margin or no longer a strict minimum.

use super::optimum::LocalOptimizer;
use super::tracking::{tracking, RIDGE};
use crate::anneal::{AnnealSettings, Annealer};
use crate::capacity::Constraint;
use crate::error::{positive_finite, Error, ErrorCategory, Result};
use crate::macros::setters;
use crate::model::exclusion::{Exclusion, PlacedExclusion};
use crate::model::geometry::squared_distance;
use crate::model::params::{Parameters, Role};
use crate::model::ParaSdm;
use ordered_float::OrderedFloat;
use pathfinding::prelude::{kuhn_munkres_min, Matrix};
use serde::Serialize;

/// Two local optima closer than this in every manipulable component, relative to
/// `1 + max_i |θ₂,i|`, are the same branch (Newton to ‖F‖ ≤ 1e-12 on both sides of it).
pub const SAME_BRANCH: f64 = 1e-4;

/// Where a relocated block lands: its target block's position plus this fraction of the way
/// back to its own.
const RELOCATION_OFFSET: f64 = 0.25;

/// The global search for lower branches of local optima at intervals, an option of the
/// continuous tracking law ([`SimulationSettings::branch_search`](super::SimulationSettings::branch_search);
/// docs/tracking.md and docs/math.md §8 give the search, the switching rule and the transfer).
///
/// ```
/// use parasdm::dynamics::BranchSearch;
/// let search = BranchSearch::every(0.1).margin(1e-3).relocations(false);
/// assert!(search.anneal && !search.relocations);
/// assert!(search.validate().is_ok());
/// assert!(BranchSearch::every(0.0).validate().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct BranchSearch {
    /// Search every `period` time units (> 0), from t = `period` on.
    pub period: f64,
    /// The relative margin `m ≥ 0` of the switching rule.
    pub margin: f64,
    /// Newton from a deterministic-annealing run from scratch.
    pub anneal: bool,
    /// Newton from each manipulable block moved onto each other one.
    pub relocations: bool,
    /// The annealing run's settings.
    pub annealing: AnnealSettings,
    /// The gain `K` of the transfer's `u = v + K (x(t) - θ₂)` (> 0; `None`: the tracking
    /// law's gain). A lower gain flies the transfer slower than the limit for longer.
    pub transfer_gain: Option<f64>,
}

impl BranchSearch {
    /// Every `period`, margin 1e-4, both kinds of candidates, default annealing.
    pub fn every(period: f64) -> Self {
        Self {
            period,
            margin: 1e-4,
            anneal: true,
            relocations: true,
            annealing: AnnealSettings::default(),
            transfer_gain: None,
        }
    }

    /// Checks the period, the margin, the transfer's gain and the annealing settings.
    pub fn validate(&self) -> Result<()> {
        positive_finite("branch_search.period", self.period)?;
        if let Some(gain) = self.transfer_gain {
            positive_finite("branch_search.transfer_gain", gain)?;
        }
        if !(self.margin >= 0.0 && self.margin.is_finite()) {
            return Err(Error::InvalidSetting {
                name: "branch_search.margin",
                reason: format!("{} must be non-negative and finite", self.margin),
            });
        }
        self.annealing.validate()
    }
}

setters!(BranchSearch {
    period: f64,
    margin: f64,
    anneal: bool,
    relocations: bool,
    annealing: AnnealSettings,
    transfer_gain: Option<f64>,
});

/// A switch of the tracked branch (an entry of
/// [`Simulation::branch_switches`](super::Simulation::branch_switches)).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BranchSwitch {
    /// The search time.
    pub t: f64,
    /// `𝒱` of the tracked optimum minus that of the new branch's (> the margin).
    pub gain: f64,
    /// The largest distance of a manipulable block from the tracked optimum to the new one.
    pub distance: f64,
}

/// The flight to a new branch (see the module docs): the target's manipulable components
/// `x` at `start` and the branch's velocity `v` there.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Transfer {
    start: f64,
    position: Vec<f64>,
    velocity: Vec<f64>,
}

impl Transfer {
    /// The target's manipulable components at `t`, `x + v (t - t_s)`.
    fn target(&self, t: f64) -> impl Iterator<Item = f64> + '_ {
        let dt = t - self.start;
        self.position
            .iter()
            .zip(&self.velocity)
            .map(move |(x, v)| x + v * dt)
    }

    /// `u = v + K (x(t) - θ₂)` into `u` (θ₂ the manipulable components `present`), scaled so
    /// that no block in `blocks` (ranges of `u`) is faster than `limit`; returns whether it was.
    pub(crate) fn control(
        &self,
        present: &[f64],
        t: f64,
        gain: f64,
        (blocks, limit): (&[std::ops::Range<usize>], f64),
        u: &mut [f64],
    ) -> bool {
        for (((ui, x), v), p) in u
            .iter_mut()
            .zip(self.target(t))
            .zip(&self.velocity)
            .zip(present)
        {
            *ui = v + gain * (x - p);
        }
        let fastest = blocks
            .iter()
            .map(|b| u[b.clone()].iter().map(|x| x * x).sum::<f64>().sqrt())
            .fold(0.0, f64::max);
        let cut = fastest > limit;
        if cut {
            u.iter_mut().for_each(|x| *x *= limit / fastest);
        }
        cut
    }
}

/// What a search did to the transfer state.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Outcome {
    /// Nothing changes.
    Keep,
    /// A new transfer starts (a switch).
    Switch(Transfer, BranchSwitch),
    /// The transfer goes on towards the re-solved target.
    Retarget(Transfer),
    /// The transfer ends (landed on the target's branch, or abandoned): the plain law.
    End,
}

/// A local optimum found by the search: full parameters and `𝒱`.
struct Found {
    theta: Vec<f64>,
    value: f64,
}

/// Runs the searches of a [`BranchSearch`] along a simulation.
pub(crate) struct BranchSearcher<'a> {
    model: &'a dyn ParaSdm,
    constraints: &'a [Constraint],
    exclusion: Option<&'a Exclusion>,
    placed: Option<PlacedExclusion<'a>>,
    search: BranchSearch,
    beta: f64,
    newton: LocalOptimizer<'a>,
    layout: Parameters,
    manipulable: Vec<usize>,
    blocks: Vec<std::ops::Range<usize>>,
    /// The next search time.
    pub(crate) next: f64,
}

impl<'a> BranchSearcher<'a> {
    /// The searcher of `search` on `model` at `beta`, under `constraints` and `exclusion`.
    pub(crate) fn new(
        model: &'a dyn ParaSdm,
        constraints: &'a [Constraint],
        exclusion: Option<&'a Exclusion>,
        beta: f64,
        search: BranchSearch,
    ) -> Result<Self> {
        let layout = model.parameters();
        let placed = exclusion
            .map(|e| PlacedExclusion::new(e, &layout))
            .transpose()?;
        Ok(Self {
            model,
            constraints,
            exclusion,
            placed,
            search,
            beta,
            newton: LocalOptimizer::new(model, constraints, beta)?,
            manipulable: layout.components_with(Role::Manipulable),
            blocks: layout
                .blocks()
                .filter(|(_, role, _)| *role == Role::Manipulable)
                .map(|(_, _, r)| r)
                .collect(),
            layout,
            next: search.period,
        })
    }

    /// Whether the search is due at `t` (within rounding of the search time).
    pub(crate) fn due(&self, t: f64) -> bool {
        t >= self.next - 1e-9 * self.search.period
    }

    /// The search at `(θ, t)` with the prescribed velocities `kappa` (laid out like θ), during
    /// `transfer` if one is under way; moves the next search time on.
    pub(crate) fn search(
        &mut self,
        theta: &[f64],
        t: f64,
        kappa: &[f64],
        transfer: Option<&Transfer>,
    ) -> Result<Outcome> {
        while self.due(t) {
            self.next += self.search.period;
        }
        let tracked = self.local(theta)?;
        let threshold = tracked.value - self.search.margin * tracked.value.abs();
        if let Some(transfer) = transfer {
            let mut start = theta.to_vec();
            for (&i, x) in self.manipulable.iter().zip(transfer.target(t)) {
                start[i] = x;
            }
            let target = self.local(&start);
            let Some(target) = self.dropping_failures(target)? else {
                return Ok(Outcome::End);
            };
            if self.same_branch(&target.theta, &tracked.theta) {
                return Ok(Outcome::End);
            }
            return Ok(match self.accept(&target, &tracked, threshold, t, kappa)? {
                Some((transfer, _)) => Outcome::Retarget(transfer),
                None => Outcome::End,
            });
        }
        let mut candidates = Vec::new();
        if self.search.anneal {
            let annealed = self.annealed(theta);
            candidates.extend(self.dropping_failures(annealed)?);
        }
        if self.search.relocations {
            candidates.extend(self.relocated(&tracked.theta));
        }
        let mut found = Vec::new();
        for start in candidates {
            let local = self.local(&start);
            let Some(mut optimum) = self.dropping_failures(local)? else {
                continue;
            };
            let relabelled = self.relabelled(&optimum, &tracked.theta);
            if let Some(relabelled) = self.dropping_failures(relabelled)?.flatten() {
                optimum = relabelled;
            }
            if optimum.value < threshold && !self.same_branch(&optimum.theta, &tracked.theta) {
                found.push(optimum);
            }
        }
        found.sort_by(|a, b| a.value.total_cmp(&b.value));
        for candidate in &found {
            if let Some((transfer, switch)) =
                self.accept(candidate, &tracked, threshold, t, kappa)?
            {
                return Ok(Outcome::Switch(transfer, switch));
            }
        }
        Ok(Outcome::Keep)
    }

    /// The transfer to `candidate` if it passes the switching rule against `tracked`.
    fn accept(
        &mut self,
        candidate: &Found,
        tracked: &Found,
        threshold: f64,
        t: f64,
        kappa: &[f64],
    ) -> Result<Option<(Transfer, BranchSwitch)>> {
        if !(candidate.value < threshold)
            || self
                .placed
                .as_ref()
                .is_some_and(|p| p.check(&candidate.theta).is_err())
        {
            return Ok(None);
        }
        let (h, m_kappa) = self.newton.curvature(&candidate.theta, kappa)?;
        let zero = vec![0.0; m_kappa.len()];
        let mut velocity = vec![0.0; m_kappa.len()];
        let Some(step) = tracking(h.as_ref(), &m_kappa, &zero, 1.0, &mut velocity) else {
            return Ok(None);
        };
        if !(step.min_eigenvalue > RIDGE * step.max_abs_eigenvalue) {
            return Ok(None);
        }
        let distance = self
            .blocks
            .iter()
            .map(|b| squared_distance(&candidate.theta[b.clone()], &tracked.theta[b.clone()]))
            .fold(0.0, f64::max)
            .sqrt();
        let transfer = Transfer {
            start: t,
            position: self
                .manipulable
                .iter()
                .map(|&i| candidate.theta[i])
                .collect(),
            velocity,
        };
        let switch = BranchSwitch {
            t,
            gain: tracked.value - candidate.value,
            distance,
        };
        Ok(Some((transfer, switch)))
    }

    /// `None` for a candidate that failed numerically (its fixed point diverged or did not
    /// converge; the Newton solver then starts afresh), the error itself otherwise.
    fn dropping_failures<T>(&mut self, result: Result<T>) -> Result<Option<T>> {
        match result {
            Ok(x) => Ok(Some(x)),
            Err(e)
                if matches!(
                    e.category(),
                    ErrorCategory::Divergence | ErrorCategory::NotConverged
                ) =>
            {
                self.newton = LocalOptimizer::new(self.model, self.constraints, self.beta)?;
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }

    /// Damped Newton from `theta`.
    fn local(&mut self, theta: &[f64]) -> Result<Found> {
        let optimum = self.newton.optimum(theta)?;
        Ok(Found {
            theta: optimum.parameters,
            value: optimum.free_energy,
        })
    }

    /// Whether `a` and `b` are the same local optimum (see [`SAME_BRANCH`]).
    fn same_branch(&self, a: &[f64], b: &[f64]) -> bool {
        let scale = 1.0
            + self
                .manipulable
                .iter()
                .fold(0.0f64, |s, &i| s.max(b[i].abs()));
        self.manipulable
            .iter()
            .all(|&i| (a[i] - b[i]).abs() <= SAME_BRANCH * scale)
    }

    /// The parameters of an annealing run from scratch at the prescribed parameters of `theta`
    /// (the manipulable blocks from the model's own start).
    fn annealed(&mut self, theta: &[f64]) -> Result<Vec<f64>> {
        let mut snapshot = self.layout.clone();
        for (i, x) in snapshot.as_mut_slice().iter_mut().enumerate() {
            if !self.manipulable.contains(&i) {
                *x = theta[i];
            }
        }
        let mut annealer = Annealer::new(self.model)
            .settings(self.search.annealing)
            .constraints(self.constraints)
            .start(&snapshot);
        if let Some(e) = self.exclusion {
            annealer = annealer.exclusion(e);
        }
        Ok(annealer.run()?.parameters.as_slice().to_vec())
    }

    /// Starts with block `i` moved onto block `j` (of the same size), a quarter of the way back.
    fn relocated(&self, theta: &[f64]) -> Vec<Vec<f64>> {
        let mut starts = Vec::new();
        for (a, from) in self.blocks.iter().enumerate() {
            for (b, onto) in self.blocks.iter().enumerate() {
                if a == b || from.len() != onto.len() {
                    continue;
                }
                let mut start = theta.to_vec();
                for (i, j) in from.clone().zip(onto.clone()) {
                    start[i] = theta[j] + RELOCATION_OFFSET * (theta[i] - theta[j]);
                }
                starts.push(start);
            }
        }
        starts
    }

    /// `found` with its blocks relabelled by the minimal-cost assignment to the blocks of
    /// `present`, if that changes the labels and the model gives the relabelled point the same
    /// `𝒱` (to 1e-9 relative: the blocks are interchangeable).
    fn relabelled(&mut self, found: &Found, present: &[f64]) -> Result<Option<Found>> {
        let positions = |theta: &[f64]| -> Vec<Vec<f64>> {
            self.blocks
                .iter()
                .map(|b| theta[b.clone()].to_vec())
                .collect()
        };
        if self.blocks.windows(2).any(|w| w[0].len() != w[1].len()) {
            return Ok(None);
        }
        let Some(sigma) = assignment(&positions(present), &positions(&found.theta)) else {
            return Ok(None);
        };
        if sigma.iter().enumerate().all(|(i, &j)| i == j) {
            return Ok(None);
        }
        let mut theta = found.theta.clone();
        for (to, &from) in sigma.iter().enumerate() {
            theta[self.blocks[to].clone()].copy_from_slice(&found.theta[self.blocks[from].clone()]);
        }
        let relabelled = self.local(&theta)?;
        let same = (relabelled.value - found.value).abs() <= 1e-9 * found.value.abs().max(1.0);
        Ok(same.then_some(relabelled))
    }
}

/// The permutation σ of `0..k` minimising `Σ_j ‖b_{σ(j)} - a_j‖²` for `k` blocks in each of
/// `a` and `b` (`None` if a distance is not finite: Kuhn–Munkres may not terminate on NaN or
/// ∞), by the Kuhn–Munkres (Hungarian) algorithm.
pub(crate) fn assignment(a: &[Vec<f64>], b: &[Vec<f64>]) -> Option<Vec<usize>> {
    let k = a.len();
    let d2 = |(i, j): (usize, usize)| squared_distance(&a[i], &b[j]);
    let weights = Matrix::from_fn(k, k, |ij| OrderedFloat(d2(ij)));
    if weights.values().any(|d| !d.is_finite()) {
        return None;
    }
    Some(kuhn_munkres_min(&weights).1)
}
