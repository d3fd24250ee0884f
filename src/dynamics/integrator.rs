//! One step of the time integrators of [`Integrator`]: explicit Euler and classical RK4
//! with a fixed step, and the Bogacki–Shampine 3(2) pair with error control whose steps are
//! accepted only if the realised `𝒱` did not rise (the closed loop is stiff: docs/math.md §4).
//!
//! With exclusion constraints every step's end point is projected onto their feasible set
//! before the field is evaluated there (docs/math.md §11): a step that would end inside a
//! no-fly zone ends on its boundary, so every accepted state is feasible. The inner stages
//! are not projected (the field is defined everywhere; its filter acts there as well).

use super::field::{Field, Rate};
use super::{Integrator, SimulationSettings};
use crate::error::{Error, Result};
use crate::solver::Drivable;

/// Consecutive rejections of one adaptive step before it counts as a collapse.
pub(super) const MAX_REJECTIONS: usize = 60;

/// An accepted step: of length `used`, to `theta`, with the rate there and the step size
/// to try next.
pub(super) struct Step {
    pub(super) theta: Vec<f64>,
    pub(super) rate: Rate,
    pub(super) used: f64,
    pub(super) next_h: f64,
}

/// `y + h Σ c_k k_k`.
fn axpy(y: &[f64], h: f64, terms: &[(f64, &[f64])]) -> Vec<f64> {
    let mut out = y.to_vec();
    for (c, k) in terms {
        for (o, ki) in out.iter_mut().zip(k.iter()) {
            *o += h * c * ki;
        }
    }
    out
}

/// Failures a smaller step can avoid (a trial point past a critical β, γ = 1).
/// The plant over one period of the sampled law: the manipulable blocks at the velocity the
/// controller holds, the prescribed ones by classical RK4 substeps of `κ(θ, t)` (the fixed
/// integrator's step, or a tenth of the output interval under adaptive steps).
fn hold<'m, S: Drivable<'m>>(
    field: &mut Field<'_, S>,
    settings: &SimulationSettings,
    (t, theta, rate): (f64, &[f64], &Rate),
    period: f64,
) -> Result<Vec<f64>> {
    let substep = match settings.integrator {
        Integrator::Euler { step } | Integrator::Rk4 { step } => step,
        Integrator::Adaptive { .. } => settings.output_interval / 10.0,
    };
    let n = (period / substep).ceil().max(1.0) as usize;
    let dt = period / n as f64;
    let kappa = field.prescribed_velocity(theta, t)?;
    let held: Vec<f64> = rate
        .theta_dot
        .iter()
        .zip(&kappa)
        .map(|(v, k)| v - k)
        .collect();
    let mut velocity = |y: &[f64], s: f64| -> Result<Vec<f64>> {
        let mut v = field.prescribed_velocity(y, s)?;
        v.iter_mut().zip(&held).for_each(|(vi, h)| *vi += h);
        Ok(v)
    };
    let mut y = theta.to_vec();
    for k in 0..n {
        let s = t + k as f64 * dt;
        let k1 = velocity(&y, s)?;
        let k2 = velocity(&axpy(&y, dt / 2.0, &[(1.0, &k1)]), s + dt / 2.0)?;
        let k3 = velocity(&axpy(&y, dt / 2.0, &[(1.0, &k2)]), s + dt / 2.0)?;
        let k4 = velocity(&axpy(&y, dt, &[(1.0, &k3)]), s + dt)?;
        y = axpy(
            &y,
            dt / 6.0,
            &[(1.0, &k1), (2.0, &k2), (2.0, &k3), (1.0, &k4)],
        );
    }
    Ok(y)
}

fn recoverable(e: &Error) -> bool {
    matches!(e, Error::Divergence { .. } | Error::NotConverged { .. })
}

/// Advances from `(t, θ)`, where the field is `rate`, by at most `step` (the adaptive
/// integrator may shorten it; `h` is the fixed integrators' next step size), counting the
/// rejected adaptive steps in `rejected`. `None`: the adaptive step fell below `min_step` or
/// was rejected [`MAX_REJECTIONS`] times in a row.
pub(super) fn advance<'m, S: Drivable<'m>>(
    field: &mut Field<'_, S>,
    settings: &SimulationSettings,
    (t, theta, rate): (f64, &[f64], &Rate),
    (step, h): (f64, f64),
    rejected: &mut usize,
) -> Result<Option<Step>> {
    if let Some(sampling) = settings.law.sampling() {
        let y = hold(field, settings, (t, theta, rate), step.min(sampling.period))?;
        let used = step.min(sampling.period);
        let r = field.rate(&y, t + used)?;
        return Ok(Some(Step {
            theta: y,
            rate: r,
            used,
            next_h: sampling.period,
        }));
    }
    match settings.integrator {
        Integrator::Euler { .. } => {
            let mut y = axpy(theta, step, &[(1.0, &rate.theta_dot)]);
            field.project(&mut y)?;
            let r = field.rate(&y, t + step)?;
            Ok(Some(Step {
                theta: y,
                rate: r,
                used: step,
                next_h: h,
            }))
        }
        Integrator::Rk4 { .. } => {
            let k1 = &rate.theta_dot;
            let k2 = field
                .rate(&axpy(theta, step / 2.0, &[(1.0, k1)]), t + step / 2.0)?
                .theta_dot;
            let k3 = field
                .rate(&axpy(theta, step / 2.0, &[(1.0, &k2)]), t + step / 2.0)?
                .theta_dot;
            let k4 = field
                .rate(&axpy(theta, step, &[(1.0, &k3)]), t + step)?
                .theta_dot;
            let mut y = axpy(
                theta,
                step / 6.0,
                &[(1.0, k1), (2.0, &k2), (2.0, &k3), (1.0, &k4)],
            );
            field.project(&mut y)?;
            let r = field.rate(&y, t + step)?;
            Ok(Some(Step {
                theta: y,
                rate: r,
                used: step,
                next_h: h,
            }))
        }
        Integrator::Adaptive { rtol, atol } => {
            let mut step = step;
            let mut tries = 0;
            loop {
                tries += 1;
                if step < settings.min_step || tries > MAX_REJECTIONS {
                    return Ok(None);
                }
                let k1 = &rate.theta_dot;
                let k2 = field.rate(&axpy(theta, step / 2.0, &[(1.0, k1)]), t + step / 2.0);
                let k2 = match k2 {
                    Ok(r) => r.theta_dot,
                    Err(e) if recoverable(&e) => {
                        *rejected += 1;
                        step *= 0.25;
                        continue;
                    }
                    Err(e) => return Err(e),
                };
                let k3 = match field.rate(&axpy(theta, 0.75 * step, &[(1.0, &k2)]), t + 0.75 * step)
                {
                    Ok(r) => r.theta_dot,
                    Err(e) if recoverable(&e) => {
                        *rejected += 1;
                        step *= 0.25;
                        continue;
                    }
                    Err(e) => return Err(e),
                };
                let mut y = axpy(
                    theta,
                    step,
                    &[(2.0 / 9.0, k1), (1.0 / 3.0, &k2), (4.0 / 9.0, &k3)],
                );
                field.project(&mut y)?;
                let r4 = match field.rate(&y, t + step) {
                    Ok(r) => r,
                    Err(e) if recoverable(&e) => {
                        *rejected += 1;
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
                // a saturated or filtered step carries no decrease guarantee; any other of a
                // law that lowers 𝒱 must not raise it (the tracking law's 𝒱 follows the optimum's)
                let unguaranteed = rate.saturated || r4.saturated || rate.filtered || r4.filtered;
                let decreased = !settings.law.decreases_free_energy()
                    || v_new <= v_old + 1e-12 * v_old.abs().max(1.0)
                    || unguaranteed;
                if err <= 1.0 && decreased {
                    let grow = if err > 0.0 {
                        (0.9 * err.powf(-1.0 / 3.0)).clamp(0.2, 5.0)
                    } else {
                        5.0
                    };
                    return Ok(Some(Step {
                        theta: y,
                        rate: r4,
                        used: step,
                        next_h: step * grow,
                    }));
                }
                *rejected += 1;
                step *= if err > 1.0 {
                    (0.9 * err.powf(-1.0 / 3.0)).clamp(0.1, 0.9)
                } else {
                    0.5
                };
            }
        }
    }
}
