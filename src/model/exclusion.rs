//! Exclusion constraints on planar manipulable positions (docs/math.md §11): no-fly zones that
//! no position may enter (discs and convex polygons) and a minimum separation between any two
//! positions. The feasible set is
//!
//! $$\mathcal{F} = \{ y_1, …, y_k \in ℝ^2 :\ g_{jz}(y) = \operatorname{sd}_z(y_j) \ge 0,\
//!   g_{ij}(y) = \lVert y_i - y_j \rVert - d_{\min} \ge 0 \},$$
//!
//! with `sd_z` the signed distance to zone `z` (positive outside, minus the distance to the
//! boundary inside). Every constraint `g` has a unit outward normal `n` at the point: the
//! direction from the nearest boundary point of the zone to `y_j` (inside: the outward normal
//! of the nearest edge), or `±(y_i - y_j)/‖y_i - y_j‖` for a pair. [`Exclusion`] offers
//!
//! * [`check`](Exclusion::check): `Ok` on `𝓕` (to [`FEASIBILITY_TOLERANCE`]), else the
//!   typed error naming the worst zone/position or position pair;
//! * [`project`](Exclusion::project): a position inside a zone moves to the zone's nearest
//!   boundary point `y - sd·n`, a pair closer than `d_min` is pushed apart symmetrically
//!   along its normal by `-g/2` each; the rounds repeat (overlaps) until `𝓕` is reached, or
//!   fail naming the worst constraint;
//! * [`filter_velocity`](Exclusion::filter_velocity): the tangent-cone projection of a
//!   velocity `v` at `y`: with the active constraints `A = {g ≤ margin}` and their gradients
//!   `∇g` (a zone's `n` on its position, a pair's `(n, -n)` on its two), the filtered
//!   velocity is the Euclidean projection of `v` onto the cone
//!   `T = {w : ∇g·w ≥ 0 ∀ g ∈ A}` (Dykstra's alternating projections onto the half-spaces):
//!   the inward normal components are removed and positions slide along zone boundaries. As
//!   `T` is a convex cone, `‖P_T v‖ ≤ ‖v‖`; the result is further scaled (which keeps it in
//!   `T`) so that no block is faster than the fastest block of `v`: a speed limit met by `v`
//!   stays met. Should the passes not settle, every position in an active constraint stops
//!   (`0 ∈ T`).
//!
//! ```
//! use parasdm::model::exclusion::{Exclusion, Zone};
//! let exclusion = Exclusion::new(vec![Zone::Disc { centre: [0.0, 0.0], radius: 1.0 }], 0.5)?;
//! let mut positions = [[0.5, 0.0], [1.2, 0.0]];
//! assert!(exclusion.check(&positions).is_err());
//! exclusion.project(&mut positions)?;
//! assert!(exclusion.check(&positions).is_ok());
//! // on the boundary, heading inwards: only the tangential part is kept
//! let mut velocity = [[-1.0, 1.0], [0.0, 0.0]];
//! let on_boundary = [[1.0, 0.0], [3.0, 0.0]];
//! assert!(exclusion.filter_velocity(&on_boundary, &mut velocity));
//! assert_eq!(velocity, [[0.0, 1.0], [0.0, 0.0]]);
//! # Ok::<(), parasdm::Error>(())
//! ```

use crate::error::{Error, Result};
use crate::model::params::{Parameters, Role};

/// A position counts as feasible if no constraint is violated by more than this (length
/// units).
pub const FEASIBILITY_TOLERANCE: f64 = 1e-9;

/// Default margin within which a constraint counts as active for the velocity filter.
pub const DEFAULT_ACTIVE_MARGIN: f64 = 1e-6;

/// Rounds of [`Exclusion::project`] before it reports that feasibility is out of reach.
const PROJECTION_ROUNDS: usize = 500;

/// Passes of Dykstra's algorithm in [`Exclusion::filter_velocity`].
const FILTER_PASSES: usize = 500;

/// A no-fly zone in the plane.
#[derive(Debug, Clone, PartialEq)]
pub enum Zone {
    /// The disc `‖y - centre‖ < radius` (radius > 0).
    Disc {
        /// Centre `[x, y]`.
        centre: [f64; 2],
        /// Radius (> 0).
        radius: f64,
    },
    /// The interior of a convex polygon, given by at least three vertices in order (either
    /// orientation; no three consecutive ones collinear).
    Polygon {
        /// Vertices `[x, y]`.
        vertices: Vec<[f64; 2]>,
    },
}

/// One exclusion constraint, by the indices of the positions and zones involved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ExclusionConstraint {
    /// Position `position` must stay out of zone `zone`.
    Zone {
        /// Index of the position.
        position: usize,
        /// Index of the zone.
        zone: usize,
    },
    /// Positions `first < second` must be at least the minimum separation apart.
    Separation {
        /// The first position.
        first: usize,
        /// The second position.
        second: usize,
    },
}

impl std::fmt::Display for ExclusionConstraint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ExclusionConstraint::Zone { position, zone } => {
                write!(f, "position {position} in zone {zone}")
            }
            ExclusionConstraint::Separation { first, second } => write!(
                f,
                "positions {first} and {second} closer than the minimum separation"
            ),
        }
    }
}

/// The signed distance of a point to a zone and the unit outward normal there: the nearest
/// boundary point is `y - gap·normal`.
#[derive(Debug, Clone, Copy)]
struct Contact {
    gap: f64,
    normal: [f64; 2],
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

fn cross(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

fn length(a: [f64; 2]) -> f64 {
    a[0].hypot(a[1])
}

/// `a / ‖a‖`, or `fallback` for the zero vector.
fn unit_or(a: [f64; 2], fallback: [f64; 2]) -> [f64; 2] {
    let l = length(a);
    if l > 0.0 {
        [a[0] / l, a[1] / l]
    } else {
        fallback
    }
}

/// A direction for two coincident positions, different for every pair (golden-angle turns).
fn pair_direction(first: usize, second: usize) -> [f64; 2] {
    let angle = 2.399_963_229_728_653 * (first * 31 + second) as f64;
    [angle.cos(), angle.sin()]
}

impl Zone {
    /// Checks the zone (a positive finite radius; a convex, non-degenerate polygon) and
    /// returns it with a polygon's vertices counter-clockwise.
    fn validated(&self) -> std::result::Result<Zone, String> {
        let finite = |p: &[f64; 2]| p.iter().all(|x| x.is_finite());
        match self {
            Zone::Disc { centre, radius } => {
                if !finite(centre) {
                    return Err(format!("the centre {centre:?} is not finite"));
                }
                if !(radius.is_finite() && *radius > 0.0) {
                    return Err(format!(
                        "the radius must be positive and finite, got {radius}"
                    ));
                }
                Ok(self.clone())
            }
            Zone::Polygon { vertices } => {
                let n = vertices.len();
                if n < 3 {
                    return Err(format!("a polygon needs at least 3 vertices, got {n}"));
                }
                if let Some(i) = vertices.iter().position(|p| !finite(p)) {
                    return Err(format!("vertex {i} is not finite"));
                }
                let edge = |i: usize| sub(vertices[(i + 1) % n], vertices[i]);
                let size = (0..n).map(|i| length(edge(i))).fold(0.0, f64::max);
                if let Some(i) = (0..n).find(|&i| length(edge(i)) <= 1e-12 * size) {
                    return Err(format!(
                        "vertices {i} and {} coincide (degenerate polygon)",
                        (i + 1) % n
                    ));
                }
                // every turn the same way, and once around: convex and simple
                let turns: Vec<f64> = (0..n).map(|i| cross(edge(i), edge((i + 1) % n))).collect();
                let sign = turns.iter().sum::<f64>().signum();
                if let Some(i) = turns.iter().position(|t| t * sign <= 1e-12 * size * size) {
                    return Err(format!(
                        "the polygon is not strictly convex at vertex {} (it turns the other way, or three vertices are collinear)",
                        (i + 1) % n
                    ));
                }
                let winding: f64 = (0..n)
                    .map(|i| {
                        cross(edge(i), edge((i + 1) % n)).atan2(dot(edge(i), edge((i + 1) % n)))
                    })
                    .sum();
                if (winding.abs() - std::f64::consts::TAU).abs() > 1e-6 {
                    return Err(format!(
                        "the polygon winds {:.0} times around its interior: it is not simple",
                        winding.abs() / std::f64::consts::TAU
                    ));
                }
                let mut ccw = vertices.clone();
                if sign < 0.0 {
                    ccw.reverse();
                }
                Ok(Zone::Polygon { vertices: ccw })
            }
        }
    }

    /// The signed distance of `y` to the zone and the outward normal (vertices CCW).
    fn contact(&self, y: [f64; 2]) -> Contact {
        match self {
            Zone::Disc { centre, radius } => {
                let d = sub(y, *centre);
                Contact {
                    gap: length(d) - radius,
                    normal: unit_or(d, [1.0, 0.0]),
                }
            }
            Zone::Polygon { vertices } => {
                let n = vertices.len();
                // outward normals of a counter-clockwise polygon: the edges turned right
                let (mut inside_gap, mut inside_normal) = (f64::NEG_INFINITY, [1.0, 0.0]);
                for i in 0..n {
                    let e = sub(vertices[(i + 1) % n], vertices[i]);
                    let normal = unit_or([e[1], -e[0]], [1.0, 0.0]);
                    let s = dot(normal, sub(y, vertices[i]));
                    if s > inside_gap {
                        (inside_gap, inside_normal) = (s, normal);
                    }
                }
                if inside_gap <= 0.0 {
                    return Contact {
                        gap: inside_gap,
                        normal: inside_normal,
                    };
                }
                // outside: the nearest point of the boundary's segments
                let mut best = (f64::INFINITY, [1.0, 0.0]);
                for i in 0..n {
                    let (a, b) = (vertices[i], vertices[(i + 1) % n]);
                    let e = sub(b, a);
                    let s = (dot(sub(y, a), e) / dot(e, e)).clamp(0.0, 1.0);
                    let d = sub(y, [a[0] + s * e[0], a[1] + s * e[1]]);
                    let l = length(d);
                    if l < best.0 {
                        best = (l, unit_or(d, inside_normal));
                    }
                }
                // within rounding of the boundary the direction to the nearest point is
                // noise: take the normal of the edge the point is furthest outside of
                let on_boundary = best.0 <= FEASIBILITY_TOLERANCE;
                Contact {
                    gap: best.0,
                    normal: if on_boundary { inside_normal } else { best.1 },
                }
            }
        }
    }
}

/// No-fly zones and a minimum separation on planar positions (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Exclusion {
    zones: Vec<Zone>,
    min_separation: f64,
    active_margin: f64,
}

/// An active constraint of the velocity filter: `n·v_a - n·v_b ≥ 0` (`b` for pairs).
struct Row {
    a: usize,
    b: Option<usize>,
    normal: [f64; 2],
}

impl Row {
    fn rate(&self, v: &[[f64; 2]]) -> f64 {
        dot(self.normal, v[self.a]) - self.b.map_or(0.0, |b| dot(self.normal, v[b]))
    }

    /// `v += c ∇g`.
    fn add(&self, v: &mut [[f64; 2]], c: f64) {
        let n = self.normal;
        v[self.a] = [v[self.a][0] + c * n[0], v[self.a][1] + c * n[1]];
        if let Some(b) = self.b {
            v[b] = [v[b][0] - c * n[0], v[b][1] - c * n[1]];
        }
    }

    /// `‖∇g‖²`.
    fn norm2(&self) -> f64 {
        if self.b.is_some() {
            2.0
        } else {
            1.0
        }
    }
}

impl Exclusion {
    /// The zones (checked: a positive finite radius, a convex non-degenerate polygon) and a
    /// minimum separation `≥ 0` (0: none) between any two positions.
    pub fn new(zones: Vec<Zone>, min_separation: f64) -> Result<Self> {
        let zones = zones
            .iter()
            .enumerate()
            .map(|(index, z)| {
                z.validated().map_err(|reason| Error::InvalidExclusion {
                    zone: Some(index),
                    reason,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        if !(min_separation.is_finite() && min_separation >= 0.0) {
            return Err(Error::InvalidExclusion {
                zone: None,
                reason: format!(
                    "the minimum separation must be finite and ≥ 0, got {min_separation}"
                ),
            });
        }
        Ok(Self {
            zones,
            min_separation,
            active_margin: DEFAULT_ACTIVE_MARGIN,
        })
    }

    /// The same constraints, with the velocity filter treating a constraint as active within
    /// `margin ≥ 0` of its boundary (default [`DEFAULT_ACTIVE_MARGIN`]).
    pub fn with_active_margin(mut self, margin: f64) -> Result<Self> {
        if !(margin.is_finite() && margin >= 0.0) {
            return Err(Error::InvalidExclusion {
                zone: None,
                reason: format!("the active margin must be finite and ≥ 0, got {margin}"),
            });
        }
        self.active_margin = margin;
        Ok(self)
    }

    /// The zones (polygons counter-clockwise).
    pub fn zones(&self) -> &[Zone] {
        &self.zones
    }

    /// The minimum separation (0: none).
    pub fn min_separation(&self) -> f64 {
        self.min_separation
    }

    /// Every constraint's value `g` at `positions` (≥ 0 where it holds), with its outward
    /// normal (for a pair: the direction from the second position to the first).
    fn constraints<'p>(
        &'p self,
        positions: &'p [[f64; 2]],
    ) -> impl Iterator<Item = (ExclusionConstraint, Contact)> + 'p {
        let zones = positions
            .iter()
            .enumerate()
            .flat_map(move |(position, &y)| {
                self.zones.iter().enumerate().map(move |(zone, z)| {
                    (ExclusionConstraint::Zone { position, zone }, z.contact(y))
                })
            });
        let k = positions.len();
        let separated = self.min_separation > 0.0;
        let pairs = (0..k)
            .filter(move |_| separated)
            .flat_map(move |first| (first + 1..k).map(move |second| (first, second)))
            .map(move |(first, second)| {
                let d = sub(positions[first], positions[second]);
                (
                    ExclusionConstraint::Separation { first, second },
                    Contact {
                        gap: length(d) - self.min_separation,
                        normal: unit_or(d, pair_direction(first, second)),
                    },
                )
            });
        // a position that is not a number (NaN) is inside nothing and outside nothing: it
        // counts as violating every constraint, infinitely deep
        zones.chain(pairs).map(|(constraint, mut contact)| {
            if contact.gap.is_nan() {
                contact.gap = f64::NEG_INFINITY;
            }
            (constraint, contact)
        })
    }

    /// The worst (smallest) constraint value at `positions` and its constraint; `None`
    /// without constraints (no zones and no separation, or fewer than two positions).
    pub fn worst_margin(&self, positions: &[[f64; 2]]) -> Option<(ExclusionConstraint, f64)> {
        self.constraints(positions)
            .map(|(c, contact)| (c, contact.gap))
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// Every constraint violated at `positions` (beyond [`FEASIBILITY_TOLERANCE`]) and by
    /// how much (a length), in order: zones by position, then pairs.
    pub fn violations(&self, positions: &[[f64; 2]]) -> Vec<(ExclusionConstraint, f64)> {
        self.constraints(positions)
            .filter(|(_, c)| !(c.gap >= -FEASIBILITY_TOLERANCE))
            .map(|(constraint, c)| (constraint, -c.gap))
            .collect()
    }

    /// `Ok` if every constraint holds at `positions` (to [`FEASIBILITY_TOLERANCE`]), else
    /// [`Error::Excluded`] naming the worst one.
    pub fn check(&self, positions: &[[f64; 2]]) -> Result<()> {
        match self.worst_margin(positions) {
            Some((constraint, gap)) if !(gap >= -FEASIBILITY_TOLERANCE) => Err(Error::Excluded {
                constraint,
                depth: -gap,
            }),
            _ => Ok(()),
        }
    }

    /// Moves `positions` onto the feasible set (see the module docs); returns the rounds
    /// taken (0: already feasible), or [`Error::ExclusionUnreachable`] naming the worst
    /// constraint left if the rounds do not reach it (overlapping zones that trap a
    /// position, more positions than fit).
    pub fn project(&self, positions: &mut [[f64; 2]]) -> Result<usize> {
        for round in 0..PROJECTION_ROUNDS {
            match self.worst_margin(positions) {
                Some((_, gap)) if gap < -FEASIBILITY_TOLERANCE => {}
                _ => return Ok(round),
            }
            for y in positions.iter_mut() {
                for z in &self.zones {
                    let c = z.contact(*y);
                    if c.gap < 0.0 {
                        *y = [y[0] - c.gap * c.normal[0], y[1] - c.gap * c.normal[1]];
                    }
                }
            }
            if self.min_separation > 0.0 {
                for first in 0..positions.len() {
                    for second in first + 1..positions.len() {
                        let d = sub(positions[first], positions[second]);
                        let gap = length(d) - self.min_separation;
                        if gap < 0.0 {
                            let n = unit_or(d, pair_direction(first, second));
                            let half = -0.5 * gap;
                            let (a, b) = (positions[first], positions[second]);
                            positions[first] = [a[0] + half * n[0], a[1] + half * n[1]];
                            positions[second] = [b[0] - half * n[0], b[1] - half * n[1]];
                        }
                    }
                }
            }
        }
        match self.worst_margin(positions) {
            Some((constraint, gap)) if gap < -FEASIBILITY_TOLERANCE => {
                Err(Error::ExclusionUnreachable {
                    constraint,
                    depth: -gap,
                    rounds: PROJECTION_ROUNDS,
                })
            }
            _ => Ok(PROJECTION_ROUNDS),
        }
    }

    /// Filters `velocity` (one per position) at `positions` onto the tangent cone of the
    /// constraints active there (within the active margin), see the module docs; returns
    /// whether it changed anything.
    pub fn filter_velocity(&self, positions: &[[f64; 2]], velocity: &mut [[f64; 2]]) -> bool {
        debug_assert_eq!(positions.len(), velocity.len());
        let rows: Vec<Row> = self
            .constraints(positions)
            .filter(|(_, c)| c.gap <= self.active_margin)
            .map(|(constraint, c)| match constraint {
                ExclusionConstraint::Zone { position, .. } => Row {
                    a: position,
                    b: None,
                    normal: c.normal,
                },
                ExclusionConstraint::Separation { first, second } => Row {
                    a: first,
                    b: Some(second),
                    normal: c.normal,
                },
            })
            .collect();
        if rows.iter().all(|r| r.rate(velocity) >= 0.0) {
            return false;
        }
        let norm = |v: &[[f64; 2]]| v.iter().map(|x| dot(*x, *x)).sum::<f64>().sqrt();
        let fastest = |v: &[[f64; 2]]| v.iter().map(|x| length(*x)).fold(0.0, f64::max);
        let (speed, cap) = (norm(velocity), fastest(velocity));
        // Dykstra: x ← P_k(x + p_k), p_k = (x + p_k) - P_k(x + p_k) = c_k ∇g_k with c_k ≤ 0
        let mut corrections = vec![0.0; rows.len()];
        for _ in 0..FILTER_PASSES {
            let mut change = 0.0f64;
            for (row, c) in rows.iter().zip(corrections.iter_mut()) {
                row.add(velocity, *c);
                let new = (row.rate(velocity) / row.norm2()).min(0.0);
                row.add(velocity, -new);
                change = change.max((new - *c).abs());
                *c = new;
            }
            if change <= 1e-15 * speed {
                break;
            }
        }
        let inward = rows
            .iter()
            .any(|r| r.rate(velocity) < -1e-12 * speed * r.norm2().sqrt());
        if inward {
            // not settled: stop every position in an active constraint (0 is in the cone)
            for r in &rows {
                velocity[r.a] = [0.0; 2];
                if let Some(b) = r.b {
                    velocity[b] = [0.0; 2];
                }
            }
        }
        // scalings keep the cone: no longer than v, no block faster than v's fastest
        let shrink = (speed / norm(velocity)).min(cap / fastest(velocity));
        if shrink < 1.0 {
            velocity
                .iter_mut()
                .for_each(|x| *x = [x[0] * shrink, x[1] * shrink]);
        }
        true
    }
}

/// An [`Exclusion`] placed on a parameter layout: it constrains every manipulable block
/// (each of dimension 2, in θ order).
#[derive(Debug, Clone)]
pub(crate) struct PlacedExclusion<'e> {
    exclusion: &'e Exclusion,
    offsets: Vec<usize>,
}

impl<'e> PlacedExclusion<'e> {
    /// `exclusion` on the manipulable blocks of `params` (an error if one is not planar).
    pub(crate) fn new(exclusion: &'e Exclusion, params: &Parameters) -> Result<Self> {
        let mut offsets = Vec::new();
        for (owner, role, range) in params.blocks() {
            if role != Role::Manipulable {
                continue;
            }
            if range.len() != 2 {
                return Err(Error::InvalidExclusion {
                    zone: None,
                    reason: format!(
                        "exclusion constraints act on planar positions, but the manipulable block of {owner:?} has dimension {}",
                        range.len()
                    ),
                });
            }
            offsets.push(range.start);
        }
        Ok(Self { exclusion, offsets })
    }

    fn positions(&self, theta: &[f64]) -> Vec<[f64; 2]> {
        self.offsets
            .iter()
            .map(|&o| [theta[o], theta[o + 1]])
            .collect()
    }

    fn write(&self, values: &[[f64; 2]], theta: &mut [f64]) {
        for (&o, v) in self.offsets.iter().zip(values) {
            theta[o..o + 2].copy_from_slice(v);
        }
    }

    /// [`Exclusion::check`] of the blocks of θ.
    pub(crate) fn check(&self, theta: &[f64]) -> Result<()> {
        self.exclusion.check(&self.positions(theta))
    }

    /// [`Exclusion::worst_margin`] of the blocks of θ.
    pub(crate) fn worst_margin(&self, theta: &[f64]) -> Option<f64> {
        self.exclusion
            .worst_margin(&self.positions(theta))
            .map(|(_, gap)| gap)
    }

    /// [`Exclusion::project`] of the blocks of θ, in place.
    pub(crate) fn project(&self, theta: &mut [f64]) -> Result<usize> {
        let mut y = self.positions(theta);
        let result = self.exclusion.project(&mut y);
        self.write(&y, theta);
        result
    }

    /// [`Exclusion::project`] of the manipulable blocks of `params`, in place.
    pub(crate) fn project_parameters(&self, params: &mut Parameters) -> Result<usize> {
        self.project(params.as_mut_slice())
    }

    /// [`Exclusion::filter_velocity`] of the blocks of θ̇ at θ, in place.
    pub(crate) fn filter_velocity(&self, theta: &[f64], theta_dot: &mut [f64]) -> bool {
        let y = self.positions(theta);
        let mut v = self.positions(theta_dot);
        let changed = self.exclusion.filter_velocity(&y, &mut v);
        if changed {
            self.write(&v, theta_dot);
        }
        changed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Zone {
        // clockwise on purpose: stored counter-clockwise
        Zone::Polygon {
            vertices: vec![[0.0, 0.0], [0.0, 2.0], [2.0, 2.0], [2.0, 0.0]],
        }
    }

    #[test]
    fn polygon_distances_inside_and_outside() {
        let z = square().validated().unwrap();
        let c = z.contact([0.5, 1.0]);
        assert!((c.gap + 0.5).abs() < 1e-15 && c.normal == [-1.0, 0.0]);
        let c = z.contact([3.0, 3.0]);
        assert!((c.gap - 2f64.sqrt()).abs() < 1e-15);
        let c = z.contact([1.0, -0.25]);
        assert!((c.gap - 0.25).abs() < 1e-15 && c.normal == [0.0, -1.0]);
    }

    #[test]
    fn bad_zones_are_named() {
        let bent = Zone::Polygon {
            vertices: vec![[0.0, 0.0], [2.0, 0.0], [1.0, 0.5], [2.0, 2.0], [0.0, 2.0]],
        };
        let star = Zone::Polygon {
            vertices: (0..5)
                .map(|k| {
                    let a = std::f64::consts::TAU * (2 * k) as f64 / 5.0;
                    [a.cos(), a.sin()]
                })
                .collect(),
        };
        let flat = Zone::Polygon {
            vertices: vec![[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]],
        };
        let negative = Zone::Disc {
            centre: [0.0, 0.0],
            radius: -1.0,
        };
        for (i, z) in [bent, star, flat, negative].into_iter().enumerate() {
            let err = Exclusion::new(vec![square(), z], 0.0).unwrap_err();
            assert!(
                matches!(err, Error::InvalidExclusion { zone: Some(1), .. }),
                "{i}: {err}"
            );
        }
        assert!(Exclusion::new(vec![], -1.0).is_err());
    }

    #[test]
    fn coincident_positions_are_separated() {
        let e = Exclusion::new(vec![], 1.0).unwrap();
        let mut y = [[0.0, 0.0]; 3];
        e.project(&mut y).unwrap();
        e.check(&y).unwrap();
    }

    fn rectangle(x: [f64; 2], y: [f64; 2]) -> Zone {
        Zone::Polygon {
            vertices: vec![[x[0], y[0]], [x[1], y[0]], [x[1], y[1]], [x[0], y[1]]],
        }
    }

    #[test]
    fn a_point_inside_is_moved_onto_the_nearest_boundary() {
        let e = Exclusion::new(vec![rectangle([-100.0, 100.0], [-100.0, 100.0])], 0.0).unwrap();
        let mut y = [[10.0, 99.0]];
        assert_eq!(e.project(&mut y).unwrap(), 1);
        assert_eq!(y, [[10.0, 100.0]]);
    }

    #[test]
    fn a_trapped_pair_is_reported() {
        // a thick square ring around a hole of side 1 holds no two points 10 apart
        let ring = vec![
            rectangle([0.5, 100.0], [-100.0, 100.0]),
            rectangle([-100.0, -0.5], [-100.0, 100.0]),
            rectangle([-100.0, 100.0], [0.5, 100.0]),
            rectangle([-100.0, 100.0], [-100.0, -0.5]),
        ];
        let e = Exclusion::new(ring, 10.0).unwrap();
        let err = e.project(&mut [[-0.1, 0.0], [0.1, 0.0]]).unwrap_err();
        assert!(
            matches!(err, Error::ExclusionUnreachable { depth, .. } if depth > 1.0),
            "{err}"
        );
    }

    #[test]
    fn two_active_constraints_stop_a_wedged_position() {
        // a position touching a zone and a neighbour on the opposite side: pushing into
        // either is removed, the tangential part along both survives
        let e = Exclusion::new(
            vec![Zone::Disc {
                centre: [0.0, 0.0],
                radius: 1.0,
            }],
            1.0,
        )
        .unwrap();
        let y = [[1.0, 0.0], [2.0, 0.0]];
        let mut v = [[-1.0, 0.3], [-1.0, 0.0]];
        assert!(e.filter_velocity(&y, &mut v));
        assert!(v[0][0] >= -1e-12, "{v:?}");
        assert!(v[0][0] - v[1][0] <= 1e-12, "{v:?}");
        assert!((v[0][1] - 0.3).abs() < 1e-12, "{v:?}");
    }
}
