//! Dynamic para-SDMs: steer the manipulable parameters by `u(F)` while the prescribed ones
//! move, recomputing the soft policy along the way (docs/math.md §4–5).
//!
//! The state is the full parameter vector θ with `θ̇ = [φ₁; ψ₁; u(F)]` (fixed blocks still).
//! Every evaluation of the right-hand side solves the soft Bellman fixed point at θ
//! (warm-started from the last one), takes the adjoint gradient, forms `F`, `α = Gᵀκ` and the
//! law of [`crate::dynamics::law`]. Integrators:
//!
//! * [`Integrator::Adaptive`]: the Bogacki–Shampine 3(2) pair with error control; a step is
//!   accepted only if its local error is within tolerance **and** the realised `𝒱` did not
//!   rise (the closed loop is stiff: docs/math.md §4);
//! * [`Integrator::Euler`] and [`Integrator::Rk4`]: fixed steps, for comparison.
//!
//! When the law demands ever larger speeds (α > 0 while `F → 0`: nothing can keep `𝒱`
//! from rising) the run stops with [`Stop::BlowUp`], naming t, α and ‖F‖. An optional
//! per-block speed limit saturates `u`; the result then says the guarantee is void. A
//! saturated law switches direction as `F` crosses 0, so an error-controlled step chatters
//! there: use a fixed-step integrator with a speed limit.

use crate::capacity::{ConstrainedSettings, ConstrainedSolver, Constraint, PolicySettings};
use crate::dynamics::law;
use crate::error::{Error, Result};
use crate::model::compiled::CompiledModel;
use crate::model::params::{Parameters, Role};
use crate::model::ParaSdm;
use crate::soft::{FixedPoint, SoftSettings, SoftSolver};
use serde::Serialize;
use std::time::Instant;

/// Time integrator of [`simulate`].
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

/// Settings of [`simulate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimulationSettings {
    /// Gain `K₀ > 0` of the law.
    pub k0: f64,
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
    /// How the constrained policies of [`simulate_constrained`] are computed (route, tolerances);
    /// unused without constraints.
    pub policy: PolicySettings,
}

impl Default for SimulationSettings {
    fn default() -> Self {
        Self {
            k0: 1.0,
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
    fn check(&self) -> Result<()> {
        let bad = |name: &'static str, reason: &str| {
            Err(Error::InvalidSetting {
                name,
                reason: reason.to_string(),
            })
        };
        if !(self.k0 > 0.0 && self.k0.is_finite()) {
            return bad("k0", "K0 must be positive and finite");
        }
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

/// One accepted integration step (serialised as a row of `parasdm simulate`'s `steps`).
#[derive(Debug, Clone, PartialEq, Serialize)]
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
    /// Whether the speed limit cut `u` on this step.
    pub saturated: bool,
    /// `‖T(V + δV) - V*‖_∞` of the Taylor predictor, if requested.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub taylor_error: Option<f64>,
    /// With capacity constraints ([`simulate_constrained`]): `max_j (load_j - c_j)` at the
    /// end of the step (≤ 0 when every capacity holds).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub constraint_excess: Option<f64>,
}

/// The state of the network at an output time.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Time.
    pub t: f64,
    /// Full parameter vector θ.
    pub parameters: Vec<f64>,
    /// Most likely next action of every state (`None` at terminals).
    pub routes: Vec<Option<usize>>,
    /// `𝒱`.
    pub free_energy: f64,
    /// With constraints ([`simulate_constrained`]): the load `Σ g_j μ` of every constraint
    /// (for a capacity, the expected inflow into its state); empty without.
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

/// Result of [`simulate`].
#[derive(Debug, Clone)]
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
}

/// The right-hand side at one point.
#[derive(Debug, Clone)]
struct Rate {
    theta_dot: Vec<f64>,
    /// The fixed point at the point.
    solution: FixedPoint,
    grad_norm: f64,
    alpha: f64,
    control_norm: f64,
    predicted: f64,
    saturated: bool,
    constraint: Option<ConstraintState>,
}

/// The constraints at one point: loads `Σ g_j μ`, prices `λ_j` and `max_j (load_j - bound_j)`.
#[derive(Debug, Clone)]
struct ConstraintState {
    loads: Vec<f64>,
    prices: Vec<f64>,
    excess: f64,
}

/// The fixed point the field is built on: the plain soft one, or the capacity-constrained
/// one of [`crate::capacity`] (with the constraints' bounds, to report their excess).
enum Solver<'m> {
    Soft(Box<SoftSolver<'m>>),
    Constrained {
        solver: Box<ConstrainedSolver<'m>>,
        bounds: Vec<f64>,
    },
}

impl<'m> Solver<'m> {
    fn model(&self) -> &CompiledModel<'m> {
        match self {
            Solver::Soft(s) => s.model(),
            Solver::Constrained { solver, .. } => solver.model(),
        }
    }

    /// Solves at `params`; returns the fixed point, the work of its solve (Bellman backups,
    /// or outer iterations with constraints), `∂𝒱/∂θ` and, with constraints, their loads,
    /// prices and the largest excess `max_j (load_j - bound_j)`.
    fn solve(
        &mut self,
        params: &Parameters,
    ) -> Result<(FixedPoint, usize, Vec<f64>, Option<ConstraintState>)> {
        match self {
            Solver::Soft(solver) => {
                solver.set_parameters(params)?;
                let solution = solver.solve()?;
                let (point, sweeps) = (solution.fixed_point.clone(), solution.sweeps);
                let gradient = solver.gradient()?;
                Ok((point, sweeps, gradient, None))
            }
            Solver::Constrained { solver, bounds } => {
                solver.set_parameters(params)?;
                let c = solver.solve()?.clone();
                let gradient = solver.gradient()?;
                let excess = c
                    .loads
                    .iter()
                    .zip(bounds.iter())
                    .map(|(l, b)| l - b)
                    .fold(f64::NEG_INFINITY, f64::max);
                let constraint = excess.is_finite().then_some(ConstraintState {
                    loads: c.loads,
                    prices: c.prices,
                    excess,
                });
                let sweeps = c.fixed_point.iterations;
                Ok((c.fixed_point, sweeps, gradient, constraint))
            }
        }
    }
}

/// Evaluates `θ̇ = [φ₁; ψ₁; u(F)]`.
struct Field<'m> {
    solver: Solver<'m>,
    params: Parameters,
    manipulable: Vec<usize>,
    prescribed: Vec<usize>,
    /// Ranges of the manipulable blocks (for the speed limit).
    blocks: Vec<std::ops::Range<usize>>,
    settings: SimulationSettings,
    evaluations: usize,
    sweeps: usize,
}

impl<'m> Field<'m> {
    fn new(
        model: &'m dyn ParaSdm,
        settings: &SimulationSettings,
        constraints: &[Constraint],
    ) -> Result<Self> {
        let solver = if constraints.is_empty() {
            Solver::Soft(Box::new(SoftSolver::new(model, settings.soft)?))
        } else {
            if settings.taylor {
                return Err(Error::InvalidSetting {
                    name: "taylor",
                    reason: "the Taylor predictor is not available with capacity constraints"
                        .into(),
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
            Solver::Constrained {
                solver: Box::new(ConstrainedSolver::new(model, constrained, constraints)?),
                bounds,
            }
        };
        let params = solver.model().parameters().clone();
        let blocks = params
            .blocks()
            .filter(|(_, role, _)| *role == Role::Manipulable)
            .map(|(_, _, r)| r)
            .collect();
        Ok(Self {
            manipulable: params.components_with(Role::Manipulable),
            prescribed: params.components_with(Role::Prescribed),
            blocks,
            params,
            solver,
            settings: *settings,
            evaluations: 0,
            sweeps: 0,
        })
    }

    fn rate(&mut self, theta: &[f64], t: f64) -> Result<Rate> {
        self.params.as_mut_slice().copy_from_slice(theta);
        let (solution, sweeps, gradient, constraint) = self.solver.solve(&self.params)?;
        self.evaluations += 1;
        self.sweeps += sweeps;
        let mut theta_dot = vec![0.0; theta.len()];
        self.solver
            .model()
            .model()
            .prescribed_velocity(&self.params, t, &mut theta_dot);
        // only prescribed components move on their own
        let mut kappa = vec![0.0; theta.len()];
        for &i in &self.prescribed {
            kappa[i] = theta_dot[i];
        }
        theta_dot.copy_from_slice(&kappa);
        if let Some(i) = theta_dot.iter().position(|v| !v.is_finite()) {
            return Err(Error::ParameterMismatch {
                reason: format!("prescribed velocity of component {i} is not finite"),
            });
        }
        let alpha: f64 = self
            .prescribed
            .iter()
            .map(|&i| gradient[i] * kappa[i])
            .sum();
        let f: Vec<f64> = self.manipulable.iter().map(|&i| gradient[i]).collect();
        let mut u = vec![0.0; f.len()];
        let mut predicted = law::feedback(&f, alpha, self.settings.k0, &mut u);
        for (&i, ui) in self.manipulable.iter().zip(&u) {
            theta_dot[i] = *ui;
        }
        let mut saturated = false;
        if let Some(limit) = self.settings.speed_limit {
            for block in &self.blocks {
                let speed = theta_dot[block.clone()]
                    .iter()
                    .map(|v| v * v)
                    .sum::<f64>()
                    .sqrt();
                if speed > limit {
                    saturated = true;
                    theta_dot[block.clone()]
                        .iter_mut()
                        .for_each(|v| *v *= limit / speed);
                }
            }
            if saturated {
                predicted = alpha
                    + self
                        .manipulable
                        .iter()
                        .map(|&i| gradient[i] * theta_dot[i])
                        .sum::<f64>();
            }
        }
        let norm = |x: &mut dyn Iterator<Item = f64>| x.map(|v| v * v).sum::<f64>().sqrt();
        Ok(Rate {
            grad_norm: norm(&mut f.iter().copied()),
            control_norm: norm(&mut self.manipulable.iter().map(|&i| theta_dot[i])),
            theta_dot,
            solution,
            alpha,
            predicted,
            saturated,
            constraint,
        })
    }

    fn frame(&mut self, t: f64, theta: &[f64], rate: &Rate) -> Result<Frame> {
        // routes: the most likely action at θ (the rate was evaluated there); unconstrained this
        // is the arg-min of Λ, with capacities it is the constrained policy's choice
        let routes = {
            let m = self.solver.model();
            (0..m.num_states())
                .map(|s| {
                    m.rows(s)
                        .max_by(|&a, &b| {
                            rate.solution.policy[a].total_cmp(&rate.solution.policy[b])
                        })
                        .map(|r| m.row_action(r))
                })
                .collect()
        };
        Ok(Frame {
            t,
            parameters: theta.to_vec(),
            routes,
            free_energy: rate.solution.free_energy,
            loads: rate
                .constraint
                .as_ref()
                .map_or_else(Vec::new, |c| c.loads.clone()),
            prices: rate
                .constraint
                .as_ref()
                .map_or_else(Vec::new, |c| c.prices.clone()),
        })
    }

    /// `‖T(V + δV) - V*‖_∞` at θ_new, with δV the forward derivative at θ_old along θ_new - θ_old.
    fn taylor_error(
        &mut self,
        old: &[f64],
        old_solution: &FixedPoint,
        new: &[f64],
        new_solution: &FixedPoint,
    ) -> Result<f64> {
        let Solver::Soft(solver) = &mut self.solver else {
            return Err(Error::InvalidSetting {
                name: "taylor",
                reason: "the Taylor predictor needs the unconstrained fixed point".into(),
            });
        };
        self.params.as_mut_slice().copy_from_slice(old);
        solver.set_parameters(&self.params)?;
        let direction: Vec<f64> = new.iter().zip(old).map(|(a, b)| a - b).collect();
        let dv = solver.directional_derivative_at(old_solution, &direction)?;
        let predicted: Vec<f64> = old_solution
            .values
            .iter()
            .zip(&dv)
            .map(|(v, d)| v + d)
            .collect();
        self.params.as_mut_slice().copy_from_slice(new);
        solver.set_parameters(&self.params)?;
        let backed_up = solver.bellman_backup(&predicted)?;
        Ok(backed_up
            .iter()
            .zip(&new_solution.values)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max))
    }
}

fn axpy(y: &[f64], h: f64, terms: &[(f64, &[f64])]) -> Vec<f64> {
    let mut out = y.to_vec();
    for (c, k) in terms {
        for (o, ki) in out.iter_mut().zip(k.iter()) {
            *o += h * c * ki;
        }
    }
    out
}

/// Simulates the closed loop from the model's own parameters (see the module docs).
///
/// ```
/// use parasdm::models::relay::RelayNetwork;
/// use parasdm::dynamics::motion::Dynamics;
/// use parasdm::dynamics::{simulate, SimulationSettings, Stop};
/// // one user walking right, one UAV, a fixed base: the UAV follows the user's midpoint
/// let walk = Dynamics::ConstantVelocity { velocity: vec![0.5, 0.0] };
/// let model = RelayNetwork::uav(&[[0.0, 0.0]], vec![Some(walk)], [2.0, 0.0], None, vec![[1.0, 0.5]])?;
/// let sim = simulate(&model, &SimulationSettings { horizon: 0.5, ..Default::default() })?;
/// assert_eq!(sim.stop, Stop::Horizon);
/// assert!(sim.steps.windows(2).all(|w| w[1].free_energy <= w[0].free_energy + 1e-9 * w[0].free_energy.abs()));
/// # Ok::<(), parasdm::Error>(())
/// ```
pub fn simulate(model: &dyn ParaSdm, settings: &SimulationSettings) -> Result<Simulation> {
    simulate_constrained(model, settings, &[])
}

/// [`simulate`] with capacity (or general linear) constraints on the policy: every stage
/// solves the constrained fixed point of [`crate::capacity::ConstrainedSolver`] and takes its
/// exact gradient, and each [`StepRecord::constraint_excess`] reports how well the
/// constraints hold. With no constraints this is [`simulate`].
pub fn simulate_constrained(
    model: &dyn ParaSdm,
    settings: &SimulationSettings,
    constraints: &[Constraint],
) -> Result<Simulation> {
    settings.check()?;
    let mut field = Field::new(model, settings, constraints)?;
    let mut theta = field.params.as_slice().to_vec();
    let mut t = 0.0;
    let mut rate = field.rate(&theta, t)?;
    let mut frames = vec![field.frame(t, &theta, &rate)?];
    let mut steps = Vec::new();
    // output times k·Δ_out, computed from k (not accumulated) so frames land on them exactly
    let output_time = |k: usize| (k as f64 * settings.output_interval).min(settings.horizon);
    let mut next_output = output_time(1);
    let mut guarantee_voided = rate.saturated;
    let mut rejected = 0;
    let mut h = match settings.integrator {
        Integrator::Adaptive { .. } => settings.output_interval * 1e-2,
        Integrator::Euler { step } | Integrator::Rk4 { step } => step,
    };
    let end = settings.horizon;
    let stop = loop {
        if let Some(stop) = blow_up(t, &rate, settings) {
            break stop;
        }
        if t >= end - 1e-12 * end {
            break Stop::Horizon;
        }
        if steps.len() >= settings.max_steps {
            break Stop::BlowUp {
                t,
                alpha: rate.alpha,
                grad_norm: rate.grad_norm,
                control_norm: rate.control_norm,
                reason: format!(
                    "{} steps (the cap max_steps) reached t = {t:.6e} only: the step stalled, as when the law slides along ‖F‖ ≈ 0 while α > 0 (α = {:.3e}, ‖F‖ = {:.3e}); use a fixed-step integrator, a speed limit or a larger max_steps",
                    steps.len(),
                    rate.alpha,
                    rate.grad_norm
                ),
            };
        }
        let clock = Instant::now();
        let sweeps_before = field.sweeps;
        let step = h.min(next_output - t).min(end - t);
        let (new_theta, new_rate, used, accepted_next_h) = match settings.integrator {
            Integrator::Euler { .. } => {
                let y = axpy(&theta, step, &[(1.0, &rate.theta_dot)]);
                let r = field.rate(&y, t + step)?;
                (y, r, step, h)
            }
            Integrator::Rk4 { .. } => {
                let k1 = &rate.theta_dot;
                let k2 = field
                    .rate(&axpy(&theta, step / 2.0, &[(1.0, k1)]), t + step / 2.0)?
                    .theta_dot;
                let k3 = field
                    .rate(&axpy(&theta, step / 2.0, &[(1.0, &k2)]), t + step / 2.0)?
                    .theta_dot;
                let k4 = field
                    .rate(&axpy(&theta, step, &[(1.0, &k3)]), t + step)?
                    .theta_dot;
                let y = axpy(
                    &theta,
                    step / 6.0,
                    &[(1.0, k1), (2.0, &k2), (2.0, &k3), (1.0, &k4)],
                );
                let r = field.rate(&y, t + step)?;
                (y, r, step, h)
            }
            Integrator::Adaptive { rtol, atol } => {
                let mut step = step;
                let mut tries = 0;
                loop {
                    tries += 1;
                    if step < settings.min_step || tries > MAX_REJECTIONS {
                        break (theta.clone(), rate.clone(), 0.0, step);
                    }
                    let k1 = &rate.theta_dot;
                    let k2 = field.rate(&axpy(&theta, step / 2.0, &[(1.0, k1)]), t + step / 2.0);
                    let k2 = match k2 {
                        Ok(r) => r.theta_dot,
                        Err(e) if recoverable(&e) => {
                            rejected += 1;
                            step *= 0.25;
                            continue;
                        }
                        Err(e) => return Err(e),
                    };
                    let k3 = match field
                        .rate(&axpy(&theta, 0.75 * step, &[(1.0, &k2)]), t + 0.75 * step)
                    {
                        Ok(r) => r.theta_dot,
                        Err(e) if recoverable(&e) => {
                            rejected += 1;
                            step *= 0.25;
                            continue;
                        }
                        Err(e) => return Err(e),
                    };
                    let y = axpy(
                        &theta,
                        step,
                        &[(2.0 / 9.0, k1), (1.0 / 3.0, &k2), (4.0 / 9.0, &k3)],
                    );
                    let r4 = match field.rate(&y, t + step) {
                        Ok(r) => r,
                        Err(e) if recoverable(&e) => {
                            rejected += 1;
                            step *= 0.25;
                            continue;
                        }
                        Err(e) => return Err(e),
                    };
                    let err = (0..y.len())
                        .map(|i| {
                            let e = step
                                * (-5.0 / 72.0 * k1[i] + 1.0 / 12.0 * k2[i] + 1.0 / 9.0 * k3[i]
                                    - 1.0 / 8.0 * r4.theta_dot[i]);
                            (e / (atol + rtol * theta[i].abs().max(y[i].abs()))).abs()
                        })
                        .fold(0.0, f64::max);
                    let v_old = rate.solution.free_energy;
                    let v_new = r4.solution.free_energy;
                    // a saturated step carries no decrease guarantee; any other must not raise 𝒱
                    let decreased = v_new <= v_old + 1e-12 * v_old.abs().max(1.0)
                        || rate.saturated
                        || r4.saturated;
                    if err <= 1.0 && decreased {
                        let grow = if err > 0.0 {
                            (0.9 * err.powf(-1.0 / 3.0)).clamp(0.2, 5.0)
                        } else {
                            5.0
                        };
                        break (y, r4, step, step * grow);
                    }
                    rejected += 1;
                    step *= if err > 1.0 {
                        (0.9 * err.powf(-1.0 / 3.0)).clamp(0.1, 0.9)
                    } else {
                        0.5
                    };
                }
            }
        };
        if used == 0.0 {
            break Stop::BlowUp {
                t,
                alpha: rate.alpha,
                grad_norm: rate.grad_norm,
                control_norm: rate.control_norm,
                reason: format!(
                    "the adaptive step collapsed (below {:.1e} or {MAX_REJECTIONS} rejections in a row): the closed loop chatters or u is unbounded",
                    settings.min_step
                ),
            };
        }
        let taylor_error = if settings.taylor {
            Some(field.taylor_error(&theta, &rate.solution, &new_theta, &new_rate.solution)?)
        } else {
            None
        };
        guarantee_voided |= new_rate.saturated;
        // a step that ends within rounding of the output time ends on it
        let reached_output = t + used >= next_output - 1e-12 * end.max(1.0);
        let t_new = if reached_output {
            next_output
        } else {
            t + used
        };
        steps.push(StepRecord {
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
            taylor_error,
            constraint_excess: new_rate.constraint.as_ref().map(|c| c.excess),
        });
        t = t_new;
        theta = new_theta;
        rate = new_rate;
        if matches!(settings.integrator, Integrator::Adaptive { .. }) {
            h = accepted_next_h;
        }
        if reached_output {
            frames.push(field.frame(t, &theta, &rate)?);
            next_output = output_time(frames.len());
        }
    };
    Ok(Simulation {
        steps,
        frames,
        stop,
        guarantee_voided,
        evaluations: field.evaluations,
        rejected,
    })
}

/// Consecutive rejections of one adaptive step before it counts as a collapse.
const MAX_REJECTIONS: usize = 60;

/// Failures a smaller step can avoid (a trial point past a critical β, γ = 1).
fn recoverable(e: &Error) -> bool {
    matches!(e, Error::Divergence { .. } | Error::NotConverged { .. })
}

fn blow_up(t: f64, rate: &Rate, settings: &SimulationSettings) -> Option<Stop> {
    (rate.control_norm > settings.max_control_norm).then(|| Stop::BlowUp {
        t,
        alpha: rate.alpha,
        grad_norm: rate.grad_norm,
        control_norm: rate.control_norm,
        reason: format!(
            "‖u‖ = {:.3e} exceeds {:.1e}: α = {:.3e} > 0 while ‖F‖ = {:.3e} → 0 (the prescribed motion raises 𝒱 faster than any bounded control can lower it)",
            rate.control_norm, settings.max_control_norm, rate.alpha, rate.grad_norm
        ),
    })
}
