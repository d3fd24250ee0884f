//! The right-hand side of the closed loop, `θ̇ = [φ₁; ψ₁; u]`: at every evaluation the
//! fixed point at θ (warm-started from the last one), its gradient, `F`, `α = Gᵀκ` (and for
//! the tracking law `H` and `Mκ`), then, in this order, the control law, the per-block
//! speed limit and the exclusion constraints' velocity filter.

use super::branch::Transfer;
use super::law::Sampling;
use super::law::{LawInput, LawOutput};
use super::tracking::tracking;
use super::tracking::TrackingStep;
use super::ControlLaw;
use super::{Frame, SimulationSettings};
use crate::error::{Error, Result};
use crate::model::exclusion::PlacedExclusion;
use crate::model::params::{Parameters, Role};
use crate::soft::FixedPoint;
use crate::solver::Drivable;
use faer::Mat;

/// The right-hand side at one point.
#[derive(Debug, Clone)]
pub(super) struct Rate {
    pub(super) theta_dot: Vec<f64>,
    /// The fixed point at the point.
    pub(super) solution: FixedPoint,
    pub(super) grad_norm: f64,
    pub(super) alpha: f64,
    pub(super) control_norm: f64,
    /// `d𝒱/dt` the law predicts (after the speed limit, if it cut `u`).
    pub(super) predicted: f64,
    pub(super) saturated: bool,
    /// The tracking law's solve (`None` under the Lyapunov law or its fall-back).
    pub(super) tracking: Option<TrackingStep>,
    /// Whether the tracking law regularised `H` or fell back to the Lyapunov law.
    pub(super) regularised: bool,
    /// Whether the field flew a transfer to a lower branch ([`Transfer`]) instead of the law.
    pub(super) switching: bool,
    /// Whether the exclusion constraints' filter changed `u`.
    pub(super) filtered: bool,
    /// With exclusion constraints: the worst constraint margin at the point (≥ 0 feasible).
    pub(super) exclusion_margin: Option<f64>,
    pub(super) constraint: Option<ConstraintState>,
}

/// The fixed point at one point of the loop and what the laws read from it.
struct Point {
    /// `κ`, laid out like θ.
    kappa: Vec<f64>,
    solution: FixedPoint,
    gradient: Vec<f64>,
    /// `F = ∂𝒱/∂θ₂`.
    f: Vec<f64>,
    /// `α = Gᵀκ`.
    alpha: f64,
    /// `H` and `Mκ` over the manipulable components.
    curvature: Option<(Mat<f64>, Vec<f64>)>,
    constraint: Option<ConstraintState>,
}

/// The constraints at one point: loads `Σ g_j μ`, prices `λ_j` and `max_j (load_j - bound_j)`.
#[derive(Debug, Clone)]
pub(super) struct ConstraintState {
    pub(super) loads: Vec<f64>,
    pub(super) prices: Vec<f64>,
    pub(super) excess: f64,
}

/// Evaluates `θ̇ = [φ₁; ψ₁; u]` on the fixed points of `solver`.
pub(super) struct Field<'s, S> {
    solver: S,
    /// The constraints' bounds (empty without), for their excess.
    bounds: Vec<f64>,
    pub(super) params: Parameters,
    manipulable: Vec<usize>,
    prescribed: Vec<usize>,
    /// Ranges of the manipulable blocks in θ (for the speed limit).
    blocks: Vec<std::ops::Range<usize>>,
    /// The same blocks as ranges of `u` (the manipulable components in θ order).
    control_blocks: Vec<std::ops::Range<usize>>,
    settings: &'s SimulationSettings,
    /// The exclusion constraints on the manipulable blocks, if any.
    exclusion: Option<PlacedExclusion<'s>>,
    /// The transfer to a lower branch under way, if any (a branch search's switch).
    pub(super) transfer: Option<Transfer>,
    /// Right-hand-side evaluations so far.
    pub(super) evaluations: usize,
    /// Solver work so far ([`Drivable::sweeps`]).
    pub(super) sweeps: usize,
}

impl<'m, 's, S: Drivable<'m>> Field<'s, S> {
    /// The field of `solver` (at the model's parameters), with the constraints' `bounds`
    /// and the exclusion constraints placed on the manipulable blocks.
    pub(super) fn new(
        solver: S,
        bounds: Vec<f64>,
        settings: &'s SimulationSettings,
        exclusion: Option<PlacedExclusion<'s>>,
    ) -> Self {
        let params = solver.model().parameters().clone();
        let blocks: Vec<std::ops::Range<usize>> = params
            .blocks()
            .filter(|(_, role, _)| *role == Role::Manipulable)
            .map(|(_, _, r)| r)
            .collect();
        let mut control_blocks = Vec::with_capacity(blocks.len());
        let mut start = 0;
        for b in &blocks {
            control_blocks.push(start..start + b.len());
            start += b.len();
        }
        Self {
            control_blocks,
            manipulable: params.components_with(Role::Manipulable),
            prescribed: params.components_with(Role::Prescribed),
            blocks,
            params,
            solver,
            bounds,
            settings,
            exclusion,
            transfer: None,
            evaluations: 0,
            sweeps: 0,
        }
    }

    /// The settings of the run.
    pub(super) fn settings(&self) -> &'s SimulationSettings {
        self.settings
    }

    /// The fixed point at `params`, its gradient and the constraints' state there.
    fn solve(&mut self) -> Result<(FixedPoint, Vec<f64>, Option<ConstraintState>)> {
        self.solver.set_parameters(&self.params)?;
        let solution = self.solver.solve()?;
        self.sweeps += S::sweeps(solution);
        let point = solution.as_ref().clone();
        let constraint = S::constraint_state(solution).and_then(|(loads, prices)| {
            let excess = loads
                .iter()
                .zip(&self.bounds)
                .map(|(l, b)| l - b)
                .fold(f64::NEG_INFINITY, f64::max);
            excess.is_finite().then(|| ConstraintState {
                loads: loads.to_vec(),
                prices: prices.to_vec(),
                excess,
            })
        });
        let gradient = self.solver.gradient()?;
        Ok((point, gradient, constraint))
    }

    /// The prescribed velocities `κ` at `(θ, t)`, laid out like θ (0 off the prescribed
    /// components); no solve.
    pub(super) fn prescribed_velocity(&mut self, theta: &[f64], t: f64) -> Result<Vec<f64>> {
        self.params.as_mut_slice().copy_from_slice(theta);
        let mut velocity = vec![0.0; theta.len()];
        self.solver
            .model()
            .model()
            .prescribed_velocity(&self.params, t, &mut velocity);
        // only prescribed components move on their own
        let mut kappa = vec![0.0; theta.len()];
        for &i in &self.prescribed {
            kappa[i] = velocity[i];
        }
        if let Some(i) = kappa.iter().position(|v| !v.is_finite()) {
            return Err(Error::ParameterMismatch {
                reason: format!("prescribed velocity of component {i} is not finite"),
            });
        }
        Ok(kappa)
    }

    /// The fixed point at `(θ, t)` and what the laws read from it; `H` and `Mκ` if
    /// `curvature`.
    fn evaluate(&mut self, theta: &[f64], t: f64, curvature: bool) -> Result<Point> {
        let kappa = self.prescribed_velocity(theta, t)?;
        let (solution, gradient, constraint) = self.solve()?;
        self.evaluations += 1;
        let alpha: f64 = self
            .prescribed
            .iter()
            .map(|&i| gradient[i] * kappa[i])
            .sum();
        let f: Vec<f64> = self.manipulable.iter().map(|&i| gradient[i]).collect();
        let curvature = if curvature {
            Some(self.solver.tracking_curvature(&mut self.params, &kappa)?)
        } else {
            None
        };
        Ok(Point {
            kappa,
            solution,
            gradient,
            f,
            alpha,
            curvature,
            constraint,
        })
    }

    /// `θ̇` at `(θ, t)`: the law, then the speed limit. Under the sampled tracking law, the
    /// velocity the controller holds from the sample at `t` on.
    pub(super) fn rate(&mut self, theta: &[f64], t: f64) -> Result<Rate> {
        let law = self.settings.law;
        // a transfer flies towards its target: no H needed
        let transfer = match (&self.transfer, law) {
            (Some(transfer), ControlLaw::Tracking { gain, .. }) => {
                let gain = self
                    .settings
                    .branch_search
                    .and_then(|b| b.transfer_gain)
                    .unwrap_or(gain);
                Some((transfer.clone(), gain))
            }
            _ => None,
        };
        let point = self.evaluate(theta, t, law.needs_curvature() && transfer.is_none())?;
        let mut u = vec![0.0; point.f.len()];
        let (output, point) = match (&transfer, law) {
            (Some((transfer, gain)), _) => {
                let output = self.transfer_control(transfer, *gain, theta, t, &point, &mut u);
                (output, point)
            }
            (
                None,
                ControlLaw::Tracking {
                    sampling: Some(sampling),
                    ..
                },
            ) => self.sampled_control(theta, t, sampling, point, &mut u)?,
            (None, _) => {
                let output = law.control(
                    &LawInput {
                        f: &point.f,
                        alpha: point.alpha,
                        curvature: point.curvature.as_ref().map(|(h, mk)| (h, mk.as_slice())),
                        limit: self
                            .settings
                            .speed_limit
                            .map(|limit| (self.control_blocks.as_slice(), limit)),
                    },
                    &mut u,
                );
                (output, point)
            }
        };
        let LawOutput {
            mut predicted,
            tracking,
            regularised,
            limited,
        } = output;
        let mut theta_dot = point.kappa.clone();
        for (&i, ui) in self.manipulable.iter().zip(&u) {
            theta_dot[i] = *ui;
        }
        let saturated = self.limit_speed(&mut theta_dot) || limited;
        // the filter never speeds a block up: a speed limit met above stays met
        let filtered = self
            .exclusion
            .as_ref()
            .is_some_and(|e| e.filter_velocity(theta, &mut theta_dot));
        if saturated || filtered {
            predicted = point.alpha
                + self
                    .manipulable
                    .iter()
                    .map(|&i| point.gradient[i] * theta_dot[i])
                    .sum::<f64>();
        }
        let norm = |x: &mut dyn Iterator<Item = f64>| x.map(|v| v * v).sum::<f64>().sqrt();
        Ok(Rate {
            grad_norm: norm(&mut point.f.iter().copied()),
            control_norm: norm(&mut self.manipulable.iter().map(|&i| theta_dot[i])),
            theta_dot,
            solution: point.solution,
            alpha: point.alpha,
            predicted,
            saturated,
            regularised,
            tracking,
            switching: transfer.is_some(),
            filtered,
            exclusion_margin: self.exclusion.as_ref().and_then(|e| e.worst_margin(theta)),
            constraint: point.constraint,
        })
    }

    /// The control of a transfer to a lower branch at `(θ, t)`, `point` its evaluation
    /// ([`Transfer::control`] under the speed limit, all blocks scaled by one factor).
    fn transfer_control(
        &self,
        transfer: &Transfer,
        gain: f64,
        theta: &[f64],
        t: f64,
        point: &Point,
        u: &mut [f64],
    ) -> LawOutput {
        let present: Vec<f64> = self.manipulable.iter().map(|&i| theta[i]).collect();
        let limit = self.settings.speed_limit.unwrap_or(f64::INFINITY);
        let limited = transfer.control(&present, t, gain, (&self.control_blocks, limit), u);
        LawOutput {
            predicted: point.alpha + point.f.iter().zip(&*u).map(|(f, u)| f * u).sum::<f64>(),
            tracking: None,
            regularised: false,
            limited,
        }
    }

    /// Moves the manipulable blocks of `theta` onto the exclusion constraints' feasible set
    /// (nothing without constraints). A projection that does not reach it leaves the best
    /// point found: the step's margin then records the violation.
    pub(super) fn project(&self, theta: &mut [f64]) -> Result<()> {
        match self.exclusion.as_ref().map(|e| e.project(theta)) {
            None | Some(Ok(_)) | Some(Err(Error::ExclusionUnreachable { .. })) => Ok(()),
            Some(Err(e)) => Err(e),
        }
    }

    /// The sampled-data controller at the sample `(θ, t)`, `point` its evaluation with `H` and
    /// `Mκ`: `sampling.corrections` Newton steps `-(H + λI)⁻¹F` on the problem frozen at `t`
    /// (each evaluated anew at a point not flown to), then, with `sampling.prediction`, the
    /// step `-(H + λI)⁻¹Mκ h` along the optimum's motion; `u` = (that point − θ₂) / h.
    fn sampled_control(
        &mut self,
        theta: &[f64],
        t: f64,
        sampling: Sampling,
        point: Point,
        u: &mut [f64],
    ) -> Result<(LawOutput, Point)> {
        let period = sampling.period;
        let zero = vec![0.0; point.f.len()];
        let mut target = theta.to_vec();
        let mut regularised = false;
        let mut first = None;
        let mut at = None;
        let manipulable = self.manipulable.clone();
        // one Newton step (b = F) or the prediction (b = Mκ) at `at`, added to the target
        let mut step = |at: &Point, prediction: bool, target: &mut [f64]| -> Result<()> {
            let (h, m_kappa) = at.curvature.as_ref().ok_or(Error::NoSolution)?;
            let (f, b) = if prediction {
                (&zero, m_kappa)
            } else {
                (&at.f, &zero)
            };
            let mut d = vec![0.0; zero.len()];
            let solved = tracking(h.as_ref(), b, f, 1.0, &mut d);
            regularised |= solved.is_none_or(|s| s.regularised());
            first = first.or(solved);
            let scale = if prediction { period } else { 1.0 };
            for (&i, di) in manipulable.iter().zip(&d) {
                target[i] += scale * di;
            }
            Ok(())
        };
        for _ in 0..sampling.corrections {
            step(at.as_ref().unwrap_or(&point), false, &mut target)?;
            at = Some(self.evaluate(&target, t, true)?);
        }
        if sampling.prediction {
            step(at.as_ref().unwrap_or(&point), true, &mut target)?;
        }
        for (ui, &i) in u.iter_mut().zip(&self.manipulable) {
            *ui = (target[i] - theta[i]) / period;
        }
        let output = LawOutput {
            predicted: point.alpha + point.f.iter().zip(&*u).map(|(f, u)| f * u).sum::<f64>(),
            tracking: first,
            regularised,
            limited: false,
        };
        Ok((output, point))
    }

    /// Scales every manipulable block of `theta_dot` faster than the speed limit down to it,
    /// keeping the block's direction; returns whether any was.
    fn limit_speed(&self, theta_dot: &mut [f64]) -> bool {
        let Some(limit) = self.settings.speed_limit else {
            return false;
        };
        let mut saturated = false;
        for block in &self.blocks {
            let velocity = &mut theta_dot[block.clone()];
            let speed = velocity.iter().map(|v| v * v).sum::<f64>().sqrt();
            if speed > limit {
                saturated = true;
                velocity.iter_mut().for_each(|v| *v *= limit / speed);
            }
        }
        saturated
    }

    /// The frame at `(t, θ)`, where `rate` was evaluated.
    pub(super) fn frame(&self, t: f64, theta: &[f64], rate: &Rate) -> Frame {
        // routes: the most likely action at θ; unconstrained this is the arg-min of Λ, with
        // capacities it is the constrained policy's choice
        let m = self.solver.model();
        let routes = (0..m.num_states())
            .map(|s| {
                m.rows(s)
                    .max_by(|&a, &b| rate.solution.policy[a].total_cmp(&rate.solution.policy[b]))
                    .map(|r| m.row_action(r))
            })
            .collect();
        let (loads, prices) = rate
            .constraint
            .as_ref()
            .map_or((Vec::new(), Vec::new()), |c| {
                (c.loads.clone(), c.prices.clone())
            });
        Frame {
            t,
            parameters: theta.to_vec(),
            routes,
            free_energy: rate.solution.free_energy,
            values: rate.solution.values.clone(),
            loads,
            prices,
        }
    }

    /// `‖T(V + δV) - V*‖_∞` at θ `new`, with δV the forward derivative at θ `old` along
    /// `new - old` (docs/math.md §5).
    pub(super) fn taylor_error(
        &mut self,
        old: (&[f64], &Rate),
        new: (&[f64], &Rate),
    ) -> Result<f64> {
        self.solver.taylor_error(
            &mut self.params,
            (old.0, &old.1.solution),
            (new.0, &new.1.solution),
        )
    }
}
