//! The closed-loop driver: integrates `θ̇ = [φ₁; ψ₁; u]` from the model's parameters to the
//! horizon, recording every accepted step and a frame at every output time, and stops early
//! when the law blows up.

use std::time::Instant;

use super::branch::{BranchSearcher, Outcome};
use super::field::{Field, Rate};
use super::integrator::{advance, Step, MAX_REJECTIONS};
use super::{Integrator, Simulation, SimulationSettings, StepRecord, Stop};
use crate::capacity::{ConstrainedSettings, ConstrainedSolver, Constraint};
use crate::error::{Error, Result};
use crate::model::exclusion::{Exclusion, PlacedExclusion, FEASIBILITY_TOLERANCE};
use crate::model::ParaSdm;
use crate::soft::SoftSolver;
use crate::solver::Drivable;

/// A closed-loop simulation of a dynamic para-SDM (see the [module docs](super)), set up step
/// by step and started by [`run`](Self::run).
///
/// ```
/// use parasdm::models::relay::RelayNetwork;
/// use parasdm::dynamics::Dynamics;
/// use parasdm::dynamics::{SimulationSettings, Simulator, Stop};
/// // one user walking right, one UAV, a fixed base: the UAV follows the user's midpoint
/// let walk = Dynamics::ConstantVelocity { velocity: vec![0.5, 0.0] };
/// let model = RelayNetwork::uav(&[[0.0, 0.0]], vec![Some(walk)], [2.0, 0.0], None, vec![[1.0, 0.5]])?;
/// let mut steps = 0;
/// let sim = Simulator::new(&model)
///     .settings(SimulationSettings::default().horizon(0.5))
///     .observer(|_| steps += 1)
///     .run()?;
/// assert_eq!(sim.stop, Stop::Horizon);
/// assert_eq!(steps, sim.steps.len());
/// assert!(sim.steps.windows(2).all(|w| w[1].free_energy <= w[0].free_energy + 1e-9 * w[0].free_energy.abs()));
/// # Ok::<(), parasdm::Error>(())
/// ```
///
/// With [`constraints`](Self::constraints) (capacities, or general linear rows on the policy)
/// every stage solves the constrained fixed point of [`ConstrainedSolver`] and takes its exact
/// gradient, and each [`StepRecord::constraint_excess`] reports how well the constraints
/// hold.
///
/// With [`exclusion`](Self::exclusion) (no-fly zones, a minimum separation on the manipulable
/// positions, docs/math.md §11) the law's velocity, after the speed limit, is filtered onto
/// the constraints' tangent cone at every stage, and every step's end point is projected onto
/// their feasible set; a start that violates them is rejected ([`Error::Excluded`]). Each
/// [`StepRecord::exclusion_margin`] is the worst margin after the step, and
/// [`Simulation::exclusion_violations`] counts the steps that ended infeasible (0 unless a
/// projection could not reach feasibility).
///
/// ```
/// use parasdm::dynamics::{Dynamics, Integrator, SimulationSettings, Simulator};
/// use parasdm::model::{Exclusion, Zone};
/// use parasdm::models::relay::RelayNetwork;
/// // a user walking right past a disc the UAV may not enter
/// let walk = Dynamics::ConstantVelocity { velocity: vec![1.0, 0.0] };
/// let model = RelayNetwork::uav(&[[-2.0, 1.0]], vec![Some(walk)], [0.0, -3.0], None, vec![[-1.0, -1.0]])?;
/// let zone = Exclusion::new(vec![Zone::Disc { centre: [0.0, -1.0], radius: 0.8 }], 0.0)?;
/// let settings = SimulationSettings::default()
///     .horizon(2.0)
///     .integrator(Integrator::Rk4 { step: 0.02 })
///     .speed_limit(Some(3.0));
/// let sim = Simulator::new(&model).settings(settings).exclusion(&zone).run()?;
/// assert_eq!(sim.exclusion_violations, 0);
/// assert!(sim.steps.iter().all(|s| s.exclusion_margin.unwrap() >= -1e-9));
/// # Ok::<(), parasdm::Error>(())
/// ```
pub struct Simulator<'a> {
    model: &'a dyn ParaSdm,
    settings: SimulationSettings,
    constraints: &'a [Constraint],
    exclusion: Option<&'a Exclusion>,
    observer: Box<dyn FnMut(&StepRecord) + 'a>,
}

impl std::fmt::Debug for Simulator<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Simulator")
            .field("settings", &self.settings)
            .field("constraints", &self.constraints)
            .field("exclusion", &self.exclusion)
            .finish()
    }
}

impl<'a> Simulator<'a> {
    /// Simulates `model` from its own parameters, with [`SimulationSettings::default`] and no
    /// constraints.
    pub fn new(model: &'a dyn ParaSdm) -> Self {
        Self {
            model,
            settings: SimulationSettings::default(),
            constraints: &[],
            exclusion: None,
            observer: Box::new(|_| {}),
        }
    }

    /// The law, horizon, integrator and solver settings.
    #[must_use]
    pub fn settings(mut self, settings: SimulationSettings) -> Self {
        self.settings = settings;
        self
    }

    /// Linear constraints on the policy (capacities), computed as
    /// [`SimulationSettings::policy`] says. Empty: none.
    #[must_use]
    pub fn constraints(mut self, constraints: &'a [Constraint]) -> Self {
        self.constraints = constraints;
        self
    }

    /// No-fly zones and a minimum separation on the manipulable positions (each manipulable
    /// block must be planar), see the type's docs.
    #[must_use]
    pub fn exclusion(mut self, exclusion: &'a Exclusion) -> Self {
        self.exclusion = Some(exclusion);
        self
    }

    /// Calls `observer` after every accepted step (progress, logs).
    #[must_use]
    pub fn observer(mut self, observer: impl FnMut(&StepRecord) + 'a) -> Self {
        self.observer = Box::new(observer);
        self
    }

    /// Runs the closed loop to the horizon (or to the law's blow-up).
    pub fn run(self) -> Result<Simulation> {
        let Self {
            model,
            settings,
            constraints,
            exclusion,
            mut observer,
        } = self;
        settings.validate()?;
        let start = model.parameters();
        let placed = exclusion
            .map(|e| PlacedExclusion::new(e, &start))
            .transpose()?;
        if let Some(p) = &placed {
            p.check(start.as_slice())?;
        }
        let searcher = settings
            .branch_search
            .map(|search| BranchSearcher::new(model, constraints, exclusion, settings.beta, search))
            .transpose()?;
        if constraints.is_empty() {
            let solver = SoftSolver::new(model, settings.beta, settings.soft)?;
            return simulate(
                Field::new(solver, Vec::new(), &settings, placed),
                searcher,
                &mut *observer,
            );
        }
        if settings.taylor {
            return Err(Error::InvalidSetting {
                name: "taylor",
                reason: "the Taylor predictor is not available with capacity constraints".into(),
            });
        }
        let constrained = ConstrainedSettings {
            soft: settings.soft,
            policy: settings.policy,
        };
        let bounds = constraints
            .iter()
            .map(|c| match c {
                Constraint::Capacity { capacity, .. } => *capacity,
                Constraint::Linear { bound, .. } => *bound,
            })
            .collect();
        let solver = ConstrainedSolver::new(model, constraints, settings.beta, constrained)?;
        simulate(
            Field::new(solver, bounds, &settings, placed),
            searcher,
            &mut *observer,
        )
    }
}

/// The closed loop on the field of any fixed-point solver, with the branch search of
/// `searcher` at its search times.
fn simulate<'m, S: Drivable<'m>>(
    mut field: Field<'_, S>,
    mut searcher: Option<BranchSearcher<'_>>,
    observer: &mut dyn FnMut(&StepRecord),
) -> Result<Simulation> {
    let settings = *field.settings();
    let mut theta = field.params.as_slice().to_vec();
    let mut t = 0.0;
    let mut rate = field.rate(&theta, t)?;
    let mut frames = vec![field.frame(t, &theta, &rate)];
    let mut steps = Vec::new();
    // output times k·Δ_out, computed from k (not accumulated) so frames land on them exactly
    let output_time = |k: usize| (k as f64 * settings.output_interval).min(settings.horizon);
    let mut next_output = output_time(1);
    let mut guarantee_voided = rate.saturated;
    let mut rejected = 0;
    let (mut exclusion_violations, mut filtered_steps) = (0, 0);
    let (mut branch_switches, mut switching_steps) = (Vec::new(), 0);
    let mut h = match (settings.law.sampling(), settings.integrator) {
        (Some(sampling), _) => sampling.period,
        (None, Integrator::Adaptive { .. }) => settings.output_interval * 1e-2,
        (None, Integrator::Euler { step } | Integrator::Rk4 { step }) => step,
    };
    let end = settings.horizon;
    let stop = loop {
        if let Some(stop) = blow_up(t, &rate, &settings) {
            break stop;
        }
        if t >= end - 1e-12 * end {
            break Stop::Horizon;
        }
        if steps.len() >= settings.max_steps {
            break stopped(
                t,
                &rate,
                format!(
                    "{} steps (the cap max_steps) reached t = {t:.6e} only: the step stalled, as when the law slides along ‖F‖ ≈ 0 while α > 0 (α = {:.3e}, ‖F‖ = {:.3e}); {}",
                    steps.len(),
                    rate.alpha,
                    rate.grad_norm,
                    stall_advice(&settings)
                ),
            );
        }
        let clock = Instant::now();
        let sweeps_before = field.sweeps;
        let step = h.min(next_output - t).min(end - t);
        let advanced = advance(
            &mut field,
            &settings,
            (t, &theta, &rate),
            (step, h),
            &mut rejected,
        )?;
        let Some(Step {
            theta: new_theta,
            rate: new_rate,
            used,
            next_h,
        }) = advanced
        else {
            break stopped(
                t,
                &rate,
                format!(
                    "the adaptive step collapsed (below {:.1e} or {MAX_REJECTIONS} rejections in a row): the closed loop chatters or u is unbounded",
                    settings.min_step
                ),
            );
        };
        let taylor_error = if settings.taylor {
            Some(field.taylor_error((&theta, &rate), (&new_theta, &new_rate))?)
        } else {
            None
        };
        guarantee_voided |= new_rate.saturated;
        let reached_output = lands_on_output(t, used, next_output);
        let t_new = if reached_output {
            next_output
        } else {
            t + used
        };
        let record = StepRecord {
            t: t_new,
            step: used,
            free_energy: new_rate.solution.free_energy,
            grad_norm: new_rate.grad_norm,
            alpha: new_rate.alpha,
            control_norm: new_rate.control_norm,
            vdot_predicted: rate.predicted,
            vdot_realised: (new_rate.solution.free_energy - rate.solution.free_energy) / used,
            sweeps: field.sweeps - sweeps_before,
            wall_time: clock.elapsed().as_secs_f64(),
            saturated: new_rate.saturated,
            hessian_regularised: new_rate.regularised,
            tracking_error: new_rate.tracking.map(|t| t.newton_distance),
            taylor_error,
            constraint_excess: new_rate.constraint.as_ref().map(|c| c.excess),
            exclusion_margin: new_rate.exclusion_margin,
            filtered: new_rate.filtered,
            branch_switching: new_rate.switching,
        };
        exclusion_violations += usize::from(
            record
                .exclusion_margin
                .is_some_and(|m| !(m >= -FEASIBILITY_TOLERANCE)),
        );
        filtered_steps += usize::from(record.filtered);
        switching_steps += usize::from(record.branch_switching);
        observer(&record);
        steps.push(record);
        t = t_new;
        theta = new_theta;
        rate = new_rate;
        if matches!(settings.integrator, Integrator::Adaptive { .. })
            || settings.law.sampling().is_some()
        {
            h = next_h;
        }
        if reached_output {
            frames.push(field.frame(t, &theta, &rate));
            next_output = output_time(frames.len());
        }
        if let Some(searcher) = searcher.as_mut().filter(|s| s.due(t) && t < end) {
            let kappa = field.prescribed_velocity(&theta, t)?;
            let outcome = searcher.search(&theta, t, &kappa, field.transfer.as_ref())?;
            let changed = outcome != Outcome::Keep;
            match outcome {
                Outcome::Keep => {}
                Outcome::Switch(transfer, switch) => {
                    field.transfer = Some(transfer);
                    branch_switches.push(switch);
                }
                Outcome::Retarget(transfer) => field.transfer = Some(transfer),
                Outcome::End => field.transfer = None,
            }
            if changed {
                rate = field.rate(&theta, t)?;
            }
        }
    };
    Ok(Simulation {
        steps,
        frames,
        stop,
        guarantee_voided,
        evaluations: field.evaluations,
        rejected,
        exclusion_violations,
        filtered_steps,
        branch_switches,
        switching_steps,
    })
}

/// A flagged stop at `t`, where the field is `rate`.
fn stopped(t: f64, rate: &Rate, reason: String) -> Stop {
    Stop::BlowUp {
        t,
        alpha: rate.alpha,
        grad_norm: rate.grad_norm,
        control_norm: rate.control_norm,
        reason,
    }
}

/// The law's blow-up: `‖u‖` past [`SimulationSettings::max_control_norm`].
fn blow_up(t: f64, rate: &Rate, settings: &SimulationSettings) -> Option<Stop> {
    (rate.control_norm > settings.max_control_norm).then(|| {
        stopped(
            t,
            rate,
            format!(
                "‖u‖ = {:.3e} exceeds {:.1e}: α = {:.3e} > 0 while ‖F‖ = {:.3e} → 0 (the prescribed motion raises 𝒱 faster than any bounded control can lower it)",
                rate.control_norm, settings.max_control_norm, rate.alpha, rate.grad_norm
            ),
        )
    })
}

/// Whether a step of length `used` from `t` ends on the output time `next_output`: within
/// rounding of it, relative to the time itself (a tolerance relative to the horizon would
/// swallow whole output intervals of a long run and run the time stamps ahead).
fn lands_on_output(t: f64, used: f64, next_output: f64) -> bool {
    t + used >= next_output - 1e-12 * next_output
}

/// What to change when the step count reaches `max_steps`: the remedies the settings do not
/// already use.
fn stall_advice(settings: &SimulationSettings) -> String {
    let mut remedies = Vec::new();
    if matches!(settings.integrator, Integrator::Adaptive { .. }) {
        remedies.push("a fixed-step integrator");
    }
    if settings.speed_limit.is_none() {
        remedies.push("a speed limit");
    }
    remedies.push("a larger max_steps or a shorter horizon");
    format!("use {}", remedies.join(", "))
}

#[cfg(test)]
mod tests {
    use super::lands_on_output;

    #[test]
    fn a_step_lands_on_an_output_time_only_within_rounding_of_it() {
        // 0.1 reached by ten steps of 0.01 (which do not add up to 0.1 exactly)
        let t = (0..9).fold(0.0, |t, _| t + 0.01);
        assert!(lands_on_output(t, 0.01, 0.1));
        // a step that ends a whole 1 % of the interval early does not, whatever the horizon
        assert!(!lands_on_output(0.09, 0.009, 0.1));
        assert!(!lands_on_output(1e10, 0.05, 1e10 + 0.1));
        assert!(lands_on_output(1e10, 0.1, 1e10 + 0.1));
    }
}
