//! Mass-constrained splitting of coincident manipulable blocks, in the spirit of Rose's
//! deterministic annealing ("Deterministic annealing for clustering, compression,
//! classification, regression, and related optimization problems", Proc. IEEE 1998, §III).
//!
//! With a uniform policy prior, `m` manipulable blocks ("copies") at one position act as one
//! facility of weight `m`: the Gibbs policy sends `m e^{-βd}` of the flow there. A random
//! kick then splits a group of copies at random, so how many copies each part of the data
//! receives is luck (and the weights `m` bias where the sub-groups settle). Rose's remedy is
//! to anneal the *distinct* codevectors only and to create a new one exactly when one of
//! them reaches its critical β, K − 1 times. Here, before every β step:
//!
//! 1. **park**: of every group of coincident copies in use (blocks within the coincidence
//!    tolerance) all but one are taken out of play, moved to a parking position so far from
//!    everything that their flow is `e^{-745} ≈ 0` of any other choice's; facilities in use
//!    are then distinct, each of weight one (two facilities that merged free a copy);
//! 2. each facility `g` in use gets its flow statistics from the quadratic of the centroid
//!    update, `Σ ν_k ‖θ_g − θ_k‖²` over its neighbours `k`: the mass `M_g = Σ ν_k`, the
//!    flow-weighted covariance `C_g = Σ ν_k (θ_k − θ_g)(θ_k − θ_g)ᵀ / M_g` and the distortion
//!    `D_g = M_g tr C_g`;
//! 3. **split at the critical β**: while copies are parked, a facility past its critical β
//!    `β_c = 1/(2λ_max(C_g))` (for a one-hop squared-distance cost, e.g. clustering, exactly
//!    where a single codevector stops being a minimum of `𝒱`; for multi-hop costs the same
//!    test on the one-hop part) takes a parked copy, and the two are placed at
//!    `θ_g ± y v` along the principal eigenvector `v` of `C_g`, `y` the larger of `δ/2` and
//!    the pitchfork half-separation of a Gaussian cluster at this β (where the split settles,
//!    `pitchfork_half_separation`); earliest `β_c` (largest
//!    `λ_max`) first. A facility with another one closer than the critical length
//!    `1/√(2β)` is not yet **resolved** (the two halves of a fresh split separate slowly
//!    near the critical β, and until then their covariances still look like their parent's)
//!    and waits;
//! 4. the driver shortens the β step to land just past the next critical β of a resolved
//!    facility while copies are parked ([`Splitter::next_critical_beta`]), so the splits
//!    happen one critical β at a time, in order;
//! 5. copies still parked before the last β go to the facilities of largest distortion.

use std::collections::{BTreeMap, BTreeSet};

use super::centroid::flow_neighbours;
use super::polish::{lloyd, no_routes, pass_lloyd, route_flows, POLISH_MIN_ROUNDS};
use super::AnnealSettings;
use crate::engine::layered::{LayeredPass, Objective};
use crate::error::Result;
use crate::hard::HardEvaluation;
use crate::model::params::{Parameters, Role};
use crate::solver::Drivable;

/// For each manipulable block (by offset), its neighbours `(offset of the other block, ν)`
/// in the quadratic of the centroid update.
pub(super) type Neighbours = BTreeMap<usize, Vec<(usize, f64)>>;

/// What one [`Splitter::step`] did.
#[derive(Debug, Clone, Default, PartialEq)]
pub(super) struct SplitReport {
    /// Offsets of the facilities in use that were not split (the driver may kick those).
    pub singles: Vec<usize>,
    /// Copies parked (taken out of play because they coincided with another).
    pub parked: usize,
    /// Facilities split (each with a parked copy).
    pub split: usize,
}

/// One group of coincident blocks.
struct Group {
    dim: usize,
    /// Offsets of the blocks in the group.
    members: Vec<usize>,
    centre: Vec<f64>,
}

/// Flow statistics of a set of neighbours about `centre`.
struct Stats {
    mass: f64,
    /// Row-major `dim × dim`.
    covariance: Vec<f64>,
}

impl Stats {
    fn of<'a>(points: impl Iterator<Item = (&'a [f64], f64)>, centre: &[f64]) -> Self {
        let d = centre.len();
        let mut mass = 0.0;
        let mut covariance = vec![0.0; d * d];
        for (x, c) in points {
            mass += c;
            for a in 0..d {
                for b in 0..d {
                    covariance[a * d + b] += c * (x[a] - centre[a]) * (x[b] - centre[b]);
                }
            }
        }
        if mass > 0.0 {
            covariance.iter_mut().for_each(|v| *v /= mass);
        }
        Self { mass, covariance }
    }

    /// `M tr C = Σ ν ‖θ_k − y‖²`.
    fn distortion(&self, d: usize) -> f64 {
        self.mass * (0..d).map(|a| self.covariance[a * d + a]).sum::<f64>()
    }
}

/// The largest eigenvalue of a symmetric `d × d` matrix and a unit eigenvector (cyclic Jacobi).
fn principal(matrix: &[f64], d: usize) -> (f64, Vec<f64>) {
    let mut a = matrix.to_vec();
    let mut v = vec![0.0; d * d];
    for i in 0..d {
        v[i * d + i] = 1.0;
    }
    for _sweep in 0..50 {
        let off: f64 = (0..d)
            .flat_map(|p| (0..d).filter(move |&q| q != p).map(move |q| (p, q)))
            .map(|(p, q)| a[p * d + q].powi(2))
            .sum();
        let diag: f64 = (0..d).map(|p| a[p * d + p].powi(2)).sum();
        if off <= 1e-30 * diag || off == 0.0 {
            break;
        }
        for p in 0..d {
            for q in p + 1..d {
                let apq = a[p * d + q];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[q * d + q] - a[p * d + p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..d {
                    let (akp, akq) = (a[k * d + p], a[k * d + q]);
                    a[k * d + p] = c * akp - s * akq;
                    a[k * d + q] = s * akp + c * akq;
                }
                for k in 0..d {
                    let (apk, aqk) = (a[p * d + k], a[q * d + k]);
                    a[p * d + k] = c * apk - s * aqk;
                    a[q * d + k] = s * apk + c * aqk;
                }
                for k in 0..d {
                    let (vkp, vkq) = (v[k * d + p], v[k * d + q]);
                    v[k * d + p] = c * vkp - s * vkq;
                    v[k * d + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let top = (0..d)
        .max_by(|&i, &j| a[i * d + i].total_cmp(&a[j * d + j]))
        .unwrap_or(0);
    (a[top * d + top], (0..d).map(|k| v[k * d + top]).collect())
}

/// Groups the manipulable blocks of `params` not in `parked` whose positions are within
/// `tol` (max norm) of a group's first member, among blocks of the same dimension.
fn groups(params: &Parameters, tol: f64, parked: &BTreeSet<usize>) -> Vec<Group> {
    let x = params.as_slice();
    let mut out: Vec<Group> = Vec::new();
    for (_, role, range) in params.blocks() {
        if role != Role::Manipulable || range.is_empty() || parked.contains(&range.start) {
            continue;
        }
        let (o, dim) = (range.start, range.len());
        let found = out.iter_mut().find(|g| {
            g.dim == dim && (0..dim).all(|d| (x[g.members[0] + d] - x[o + d]).abs() <= tol)
        });
        match found {
            Some(g) => g.members.push(o),
            None => out.push(Group {
                dim,
                members: vec![o],
                centre: Vec::new(),
            }),
        }
    }
    for g in &mut out {
        let m = g.members.len() as f64;
        g.centre = (0..g.dim)
            .map(|d| g.members.iter().map(|&o| x[o + d]).sum::<f64>() / m)
            .collect();
    }
    out
}

/// The neighbours of all members of a group, as (position, ν).
fn group_neighbours<'a>(
    params: &'a Parameters,
    neighbours: &'a Neighbours,
    group: &'a Group,
) -> impl Iterator<Item = (&'a [f64], f64)> + 'a {
    let x = params.as_slice();
    group
        .members
        .iter()
        .filter_map(move |o| neighbours.get(o))
        .flatten()
        .map(move |&(k, c)| (&x[k..k + group.dim], c))
}

/// The state of mass-constrained splitting across β steps: which copies are parked.
#[derive(Debug, Clone, Default)]
pub(super) struct Splitter {
    parked: BTreeSet<usize>,
}

/// Facilities in use at one β and their flow statistics.
pub(super) struct Groups {
    groups: Vec<Group>,
    stats: Vec<Stats>,
    /// Largest eigenvalue of each group's covariance and its unit eigenvector.
    principals: Vec<(f64, Vec<f64>)>,
}

impl Groups {
    fn new(
        params: &Parameters,
        neighbours: &Neighbours,
        tol: f64,
        parked: &BTreeSet<usize>,
    ) -> Self {
        let groups = groups(params, tol, parked);
        let stats: Vec<Stats> = groups
            .iter()
            .map(|g| Stats::of(group_neighbours(params, neighbours, g), &g.centre))
            .collect();
        let principals = groups
            .iter()
            .zip(&stats)
            .map(|(g, s)| principal(&s.covariance, g.dim))
            .collect();
        Self {
            groups,
            stats,
            principals,
        }
    }

    /// `β_c = 1/(2λ_max)` of group `i` (infinite without spread).
    fn critical_beta(&self, i: usize) -> f64 {
        let l = self.principals[i].0;
        if l > 0.0 {
            0.5 / l
        } else {
            f64::INFINITY
        }
    }

    /// Whether each group is resolved at `beta`: no other group is closer than the critical
    /// length `1/√(2β)`.
    fn resolved(&self, beta: f64) -> Vec<bool> {
        let length2 = 0.5 / beta;
        let g = &self.groups;
        (0..g.len())
            .map(|i| {
                (0..g.len()).all(|j| {
                    j == i
                        || g[j].dim != g[i].dim
                        || g[i]
                            .centre
                            .iter()
                            .zip(&g[j].centre)
                            .map(|(a, b)| (a - b).powi(2))
                            .sum::<f64>()
                            >= length2
                })
            })
            .collect()
    }
}

impl Splitter {
    /// Whether any copy is parked.
    pub(super) fn has_parked(&self) -> bool {
        !self.parked.is_empty()
    }

    /// Whether the block at `offset` is parked.
    pub(super) fn is_parked(&self, offset: usize) -> bool {
        self.parked.contains(&offset)
    }

    /// Parks all but one copy of every group of coincident facilities in use (step 1 of the
    /// module docs) and returns the facilities in use. `far` is the distance of the parking
    /// position from the first facility, `tol` the coincidence tolerance.
    pub(super) fn park(
        &mut self,
        params: &mut Parameters,
        neighbours: &Neighbours,
        tol: f64,
        far: f64,
        report: &mut SplitReport,
    ) -> Groups {
        for g in groups(params, tol, &self.parked) {
            for &o in &g.members[1..] {
                for d in 0..g.dim {
                    params.as_mut_slice()[o + d] = g.centre[d] + if d == 0 { far } else { 0.0 };
                }
                self.parked.insert(o);
                report.parked += 1;
            }
        }
        Groups::new(params, neighbours, tol, &self.parked)
    }

    /// The smallest critical β above `beta` of a facility in use that is resolved at it
    /// (`None` when no copy is parked: then nothing can split).
    pub(super) fn next_critical_beta(&self, groups: &Groups, beta: f64) -> Option<f64> {
        if self.parked.is_empty() {
            return None;
        }
        let resolved = groups.resolved(beta);
        (0..groups.groups.len())
            .filter(|&i| resolved[i])
            .map(|i| groups.critical_beta(i))
            .filter(|&b| b > beta && b.is_finite())
            .min_by(f64::total_cmp)
    }

    /// Steps 3 and 5 of the module docs at the new `beta`: splits the resolved facilities
    /// past their critical β with parked copies (all remaining copies, to the facilities of
    /// largest distortion, if `last`); `size` is the separation of a split.
    pub(super) fn split(
        &mut self,
        params: &mut Parameters,
        groups: &Groups,
        beta: f64,
        size: f64,
        last: bool,
        report: &mut SplitReport,
    ) {
        let resolved = groups.resolved(beta);
        let n = groups.groups.len();
        let mut order: Vec<usize> = (0..n)
            .filter(|&i| resolved[i] && beta > groups.critical_beta(i))
            .collect();
        order.sort_by(|&i, &j| groups.principals[j].0.total_cmp(&groups.principals[i].0));
        if last {
            let mut rest: Vec<usize> = (0..n).filter(|i| !order.contains(i)).collect();
            let distortion = |i: usize| groups.stats[i].distortion(groups.groups[i].dim);
            rest.sort_by(|&i, &j| distortion(j).total_cmp(&distortion(i)));
            order.extend(rest);
        }
        let mut split = vec![false; n];
        for i in order {
            let g = &groups.groups[i];
            let Some(&copy) = self.parked.iter().find(|&&o| {
                params
                    .blocks()
                    .any(|(_, _, r)| r.start == o && r.len() == g.dim)
            }) else {
                continue;
            };
            self.parked.remove(&copy);
            let (lambda, v) = &groups.principals[i];
            let half = pitchfork_half_separation(*lambda, beta).max(0.5 * size);
            let o = g.members[0];
            for (d, (c, vd)) in g.centre.iter().zip(v).enumerate() {
                params.as_mut_slice()[o + d] = c + half * vd;
                params.as_mut_slice()[copy + d] = c - half * vd;
            }
            split[i] = true;
            report.split += 1;
        }
        report.singles = (0..n)
            .filter(|&i| !split[i])
            .map(|i| groups.groups[i].members[0])
            .collect();
    }
}

/// The half-separation `y` of the two codevectors of a symmetric split at `β` past the
/// critical `β_c = 1/(2λ)` of a cluster whose flow has variance `λ` along the split, for a
/// Gaussian cluster (the pitchfork of deterministic annealing): the pair `±y` is a fixed point
/// of the centroid round when `y = E[x tanh(2βxy)]`, and the cubic expansion of `tanh` with
/// `E[x⁴] = 3λ²` gives
///
/// $$y = \sqrt{\lambda}\,\frac{\sqrt{u - 1}}{u^{3/2}}, \qquad u = 2\beta\lambda = \beta/\beta_c$$
///
/// (0 at or below `β_c`). A split placed there starts near the new branch instead of at a
/// tiny separation that the rounds, whose unstable mode grows only by the factor `u` per
/// round, take tens of rounds to widen; clusters with lighter tails than the Gaussian
/// (`E[x⁴] < 3λ²`, e.g. two separated blobs) branch wider, so this is an underestimate there.
fn pitchfork_half_separation(lambda: f64, beta: f64) -> f64 {
    let u = 2.0 * beta * lambda;
    if u > 1.0 && u.is_finite() {
        lambda.sqrt() * (u - 1.0).sqrt() / u.powf(1.5)
    } else {
        0.0
    }
}

/// Relocation trials per round: this many donors times this many receivers.
const RELOCATION_TRIALS: usize = 5;
/// Lloyd rounds a relocation trial gets before it is judged (a kept move is then polished
/// to convergence).
const TRIAL_ROUNDS: usize = 30;

/// Relocation after the hard polish (Rose's re-balancing of codevectors between clusters,
/// done on the frozen solution): the facility whose removal raises the hard cost least (the
/// **donor**, its loss measured by parking it far away and re-routing optimally) is moved
/// next to the facility of largest hard distortion `D_g = Σ ν ‖θ_g − θ_k‖²` under the routes'
/// flows (the **receiver**), the two placed at `θ_g ± ½√λ_max v` along the principal
/// direction of the receiver's flow covariance, and the Lloyd rounds re-run
/// ([`lloyd`], at most [`TRIAL_ROUNDS`] of them). The move is kept only if the hard
/// cost falls (by more than 1e-12 relative); [`RELOCATION_TRIALS`]² donor/receiver pairs are
/// tried per round, and rounds go on while a move is kept; the Lloyd rounds then run to
/// convergence. Returns the optimal routes at the final parameters and, if a move was kept,
/// the smallest critical β `1/(2λ_max)` of a receiver's flow covariance before its move (the
/// β at which annealing would have split it; the driver resumes annealing past it).
pub(super) fn relocate<'m, S: Drivable<'m>>(
    solver: &mut S,
    params: &mut Parameters,
    mut best: HardEvaluation,
    values: &[f64],
    (settings, mut layered): (&AnnealSettings, Option<&mut LayeredPass>),
    scale: f64,
) -> Result<(HardEvaluation, Option<f64>)> {
    let blocks: Vec<(usize, usize)> = params
        .blocks()
        .filter(|(_, role, range)| *role == Role::Manipulable && !range.is_empty())
        .map(|(_, _, range)| (range.start, range.len()))
        .collect();
    if blocks.len() < 2 {
        return Ok((best, None));
    }
    let mut critical: Option<f64> = None;
    let far = 10.0 * scale;
    for _ in 0..2 * blocks.len() {
        let (routes, w) = match route_flows(solver, &best, values) {
            Ok(flows) => flows,
            Err(e) if no_routes(&e) => break,
            Err(e) => return Err(e),
        };
        let (neighbours, _) = flow_neighbours(solver.model(), &w, &routes, params)?;
        let shapes: Vec<(f64, (f64, Vec<f64>))> = blocks
            .iter()
            .map(|&(o, dim)| {
                let x = params.as_slice();
                let centre = &x[o..o + dim];
                let stats = Stats::of(
                    neighbours
                        .get(&o)
                        .into_iter()
                        .flatten()
                        .map(|&(k, c)| (&x[k..k + dim], c)),
                    centre,
                );
                (stats.distortion(dim), principal(&stats.covariance, dim))
            })
            .collect();
        let mut losses = Vec::with_capacity(blocks.len());
        for (b, &(o, dim)) in blocks.iter().enumerate() {
            let saved = params.as_slice()[o..o + dim].to_vec();
            params.as_mut_slice()[o] += far;
            let parked = layered.as_deref_mut().and_then(|pass| {
                pass.run(
                    solver.model(),
                    params.as_slice(),
                    Objective::Hard,
                    |_, _, _| {},
                )
            });
            let loss = match parked {
                Some(cost) => cost - best.cost,
                None => {
                    solver.set_parameters(params)?;
                    match solver.best_routes() {
                        Ok(h) => h.cost - best.cost,
                        Err(e) if no_routes(&e) => f64::INFINITY,
                        Err(e) => return Err(e),
                    }
                }
            };
            params.as_mut_slice()[o..o + dim].copy_from_slice(&saved);
            losses.push((b, loss));
        }
        solver.set_parameters(params)?;
        losses.sort_by(|a, b| a.1.total_cmp(&b.1));
        let mut receivers: Vec<usize> = (0..blocks.len()).collect();
        receivers.sort_by(|&i, &j| shapes[j].0.total_cmp(&shapes[i].0));
        let mut moved = false;
        'trials: for &(donor, _) in losses.iter().take(RELOCATION_TRIALS) {
            for &receiver in receivers
                .iter()
                .filter(|&&r| r != donor && blocks[r].1 == blocks[donor].1)
                .take(RELOCATION_TRIALS)
            {
                let before = params.clone();
                let ((od, dim), (or, _)) = (blocks[donor], blocks[receiver]);
                let (lambda, v) = &shapes[receiver].1;
                let step = 0.5 * lambda.max(0.0).sqrt();
                for (d, vd) in v.iter().enumerate().take(dim) {
                    let y = params.as_slice()[or + d];
                    params.as_mut_slice()[od + d] = y + step * vd;
                    params.as_mut_slice()[or + d] = y - step * vd;
                }
                // the layered Lloyd rounds find the routes at the start themselves and leave
                // the solver where it is (it is moved to the final parameters below); the
                // solver's rounds (also where a pass meets a value that is not finite) start
                // from the solver's routes there
                let layered_trial = layered
                    .as_deref_mut()
                    .and_then(|pass| pass_lloyd(solver.model(), pass, params, TRIAL_ROUNDS, scale));
                let solver_moved = layered_trial.is_none();
                if solver_moved {
                    solver.set_parameters(params)?;
                }
                let trial = match layered_trial {
                    Some(h) => Some(h),
                    None => match solver.best_routes() {
                        Ok(h) => Some(lloyd(
                            solver,
                            params,
                            h,
                            values,
                            (TRIAL_ROUNDS, None, None),
                            scale,
                        )?),
                        Err(e) if no_routes(&e) => None,
                        Err(e) => return Err(e),
                    },
                };
                match trial {
                    Some(h) if h.cost < best.cost - 1e-12 * best.cost.abs() => {
                        best = h;
                        moved = true;
                        if *lambda > 0.0 {
                            let beta = 0.5 / lambda;
                            critical = Some(critical.map_or(beta, |c| c.min(beta)));
                        }
                        break 'trials;
                    }
                    _ => {
                        *params = before;
                        if solver_moved {
                            solver.set_parameters(params)?;
                        }
                    }
                }
            }
        }
        if !moved {
            break;
        }
    }
    solver.set_parameters(params)?;
    let rounds = settings.max_parameter_iterations.max(POLISH_MIN_ROUNDS);
    let best = lloyd(solver, params, best, values, (rounds, None, layered), scale)?;
    Ok((best, critical))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pitchfork half-separation is a fixed point of the symmetric centroid round
    /// `y = E[x tanh(2βxy)]` of a Gaussian of variance λ to third order in `y`: checked by
    /// quadrature of that expectation (independent of the closed form) just past `β_c`,
    /// where the cubic expansion is accurate.
    #[test]
    fn pitchfork_half_separation_is_a_fixed_point_of_the_gaussian_round() {
        let lambda: f64 = 9.0;
        let sigma = lambda.sqrt();
        for u in [1.01, 1.03] {
            let beta = u / (2.0 * lambda);
            let y = pitchfork_half_separation(lambda, beta);
            // E[x tanh(2βxy)] for x ~ N(0, λ) by the midpoint rule on ±10σ
            let n = 200_000;
            let h = 20.0 * sigma / n as f64;
            let round: f64 = (0..n)
                .map(|i| {
                    let x = -10.0 * sigma + (i as f64 + 0.5) * h;
                    let density = (-x * x / (2.0 * lambda)).exp()
                        / (2.0 * std::f64::consts::PI * lambda).sqrt();
                    h * density * x * (2.0 * beta * x * y).tanh()
                })
                .sum();
            // the fixed point to the order of the expansion: the quintic term of tanh leaves
            // 2(u - 1)²/u relative (a y off by 10 % would leave about 0.2 (u - 1))
            assert!(
                (round - y).abs() <= 3.0 * (u - 1.0).powi(2) * y,
                "u = {u}: {round} vs {y}"
            );
            assert!(y > 0.0);
        }
        assert_eq!(pitchfork_half_separation(lambda, 0.5 / lambda), 0.0);
        assert_eq!(pitchfork_half_separation(lambda, 0.1 / lambda), 0.0);
    }

    #[test]
    fn principal_eigenpair_of_a_rotated_ellipse() {
        // C = R diag(4, 1) Rᵀ with R a rotation by 30°
        let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let m = [
            4.0 * c * c + s * s,
            3.0 * c * s,
            3.0 * c * s,
            4.0 * s * s + c * c,
        ];
        let (l, v) = principal(&m, 2);
        assert!((l - 4.0).abs() < 1e-12, "{l}");
        assert!((v[0].abs() - c).abs() < 1e-12 && (v[1].abs() - s).abs() < 1e-12);
    }
}
