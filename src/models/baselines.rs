//! Classical baselines the annealed results are measured against (`benches/anneal.rs`).
//!
//! **Clustering.** Lloyd's algorithm with k-means++ seeding: seeds are drawn one at a time
//! with probability proportional to `D(x)²`, the squared distance to the nearest seed so far,
//! then assignment and centroid steps alternate,
//!
//! $$a_i = \arg\min_k \lVert x_i - y_k \rVert^2, \qquad
//!   y_k = \frac{1}{|\{i : a_i = k\}|} \sum_{i : a_i = k} x_i ,$$
//!
//! until no assignment changes. Each step cannot increase `J = Σ_i min_k ‖x_i - y_k‖²`;
//! [`kmeans`] keeps the best of several seeded restarts.
//!
//! **Small cells** ([`RelayNetwork`] with relay weight 0): the hard cost of cells at `y` is
//! `J(y) = Σ_i D_i(y)` with `D_i` the cheapest squared-hop route from user `i` to the base.
//!
//! * [`direct_cost`]: every user hops straight to the base, `Σ_i ‖x_i - z‖²`;
//! * [`kmeans_cells`]: cells at the k-means centres of the users, routed by shortest paths
//!   ([`shortest_path_cost`], a classical [`solve_hard`]);
//! * [`local_descent`]: from random cells, alternate shortest-path routes (best for fixed
//!   cells) and the exact minimisation over the cells for fixed routes (for a fixed routing
//!   forest `J = Σ_edges f_e ‖ζ_s - ζ_t‖²`, `f_e` the number of users through the edge, a
//!   quadratic minimised by Gauss–Seidel weighted-centroid moves
//!   `y_j ← Σ_{e ∋ j} f_e ζ_{other(e)} / Σ_{e ∋ j} f_e`); neither step increases `J`.
//!
//! ```
//! use parasdm::models::baselines::{direct_cost, kmeans, shortest_path_cost, KMeansSettings};
//! use parasdm::models::relay::RelayNetwork;
//! // two pairs of points far apart: the k-means centres are the pairs' midpoints
//! let points = [[0.0, 0.0], [0.0, 2.0], [10.0, 0.0], [10.0, 2.0]];
//! let best = kmeans(&points, 2, &KMeansSettings::default())?;
//! assert!((best.cost - 4.0).abs() < 1e-12);
//! // one user at the origin, base at (2, 0): direct 4, through a cell at (1, 0) only 1 + 1
//! let net = RelayNetwork::small_cells(&[[0.0, 0.0]], [2.0, 0.0], 1)?;
//! assert_eq!(direct_cost(&net), 4.0);
//! assert!((shortest_path_cost(&net, &[[1.0, 0.0]])?.cost - 2.0).abs() < 1e-12);
//! # Ok::<(), parasdm::Error>(())
//! ```

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::hard::{solve_hard, HardEvaluation, HardSettings};
use crate::model::compiled::CompiledModel;
use crate::model::geometry::squared_distance;
use crate::models::relay::RelayNetwork;

fn check_points(what: &'static str, points: &[[f64; 2]]) -> Result<()> {
    if let Some(i) = points
        .iter()
        .position(|p| !(p[0].is_finite() && p[1].is_finite()))
    {
        return Err(Error::InvalidSetting {
            name: what,
            reason: format!("point {i} has a non-finite coordinate"),
        });
    }
    Ok(())
}

/// Settings of [`kmeans`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KMeansSettings {
    /// Independent k-means++ seedings; the best result is kept (≥ 1).
    pub restarts: usize,
    /// Cap on Lloyd iterations per restart (≥ 1).
    pub max_iterations: usize,
    /// Seed of the first restart (restart `r` uses `seed + r`).
    pub seed: u64,
}

impl Default for KMeansSettings {
    fn default() -> Self {
        Self {
            restarts: 10,
            max_iterations: 300,
            seed: 0,
        }
    }
}

/// A k-means solution.
#[derive(Debug, Clone, PartialEq)]
pub struct KMeansResult {
    /// Centres `y_k`.
    pub centres: Vec<[f64; 2]>,
    /// Nearest centre of each point.
    pub assignment: Vec<usize>,
    /// `J = Σ_i ‖x_i - y_{a_i}‖²`.
    pub cost: f64,
    /// Lloyd iterations of the kept restart.
    pub iterations: usize,
}

/// k-means++ seeding: the first seed uniform, each further one drawn with probability
/// `D(x)² / Σ D²` (uniform if every point already coincides with a seed).
pub fn kmeans_plus_plus(points: &[[f64; 2]], k: usize, rng: &mut ChaCha8Rng) -> Vec<[f64; 2]> {
    if points.is_empty() || k == 0 {
        return Vec::new();
    }
    let mut seeds = vec![points[rng.random_range(0..points.len())]];
    let mut nearest: Vec<f64> = points
        .iter()
        .map(|p| squared_distance(p, &seeds[0]))
        .collect();
    while seeds.len() < k {
        let total: f64 = nearest.iter().sum();
        let pick = if total > 0.0 {
            let mut u = total * rng.random::<f64>();
            let mut chosen = points.len() - 1;
            for (i, &w) in nearest.iter().enumerate() {
                if u < w {
                    chosen = i;
                    break;
                }
                u -= w;
            }
            chosen
        } else {
            rng.random_range(0..points.len())
        };
        let seed = points[pick];
        for (n, p) in nearest.iter_mut().zip(points) {
            *n = n.min(squared_distance(p, &seed));
        }
        seeds.push(seed);
    }
    seeds
}

/// Lloyd's algorithm from the given centres, until no assignment changes or
/// `max_iterations`. A centre that loses all its points stays where it is.
pub fn lloyd(points: &[[f64; 2]], centres: Vec<[f64; 2]>, max_iterations: usize) -> KMeansResult {
    let mut centres = centres;
    let nearest = |centres: &[[f64; 2]], p: &[f64; 2]| -> (usize, f64) {
        centres
            .iter()
            .enumerate()
            .map(|(k, c)| (k, squared_distance(p, c)))
            .fold((0, f64::INFINITY), |b, x| if x.1 < b.1 { x } else { b })
    };
    let mut assignment = vec![usize::MAX; points.len()];
    let mut iterations = 0;
    while iterations < max_iterations {
        iterations += 1;
        let mut changed = false;
        for (a, p) in assignment.iter_mut().zip(points) {
            let (k, _) = nearest(&centres, p);
            changed |= *a != k;
            *a = k;
        }
        if !changed {
            break;
        }
        let mut sums = vec![[0.0, 0.0, 0.0]; centres.len()];
        for (&a, p) in assignment.iter().zip(points) {
            sums[a][0] += p[0];
            sums[a][1] += p[1];
            sums[a][2] += 1.0;
        }
        for (c, s) in centres.iter_mut().zip(&sums) {
            if s[2] > 0.0 {
                *c = [s[0] / s[2], s[1] / s[2]];
            }
        }
    }
    let cost = points.iter().map(|p| nearest(&centres, p).1).sum();
    for (a, p) in assignment.iter_mut().zip(points) {
        *a = nearest(&centres, p).0;
    }
    KMeansResult {
        centres,
        assignment,
        cost,
        iterations,
    }
}

/// The best (lowest `J`) of `settings.restarts` k-means++-seeded Lloyd runs.
pub fn kmeans(points: &[[f64; 2]], k: usize, settings: &KMeansSettings) -> Result<KMeansResult> {
    if points.is_empty() || k == 0 {
        return Err(Error::InvalidSetting {
            name: "k-means",
            reason: "needs at least one point and k ≥ 1".into(),
        });
    }
    if settings.restarts == 0 || settings.max_iterations == 0 {
        return Err(Error::InvalidSetting {
            name: "k-means",
            reason: "restarts and max_iterations must be at least 1".into(),
        });
    }
    check_points("k-means", points)?;
    let mut best: Option<KMeansResult> = None;
    for r in 0..settings.restarts {
        let mut rng = ChaCha8Rng::seed_from_u64(settings.seed.wrapping_add(r as u64));
        let seeds = kmeans_plus_plus(points, k, &mut rng);
        let run = lloyd(points, seeds, settings.max_iterations);
        if best.as_ref().is_none_or(|b| run.cost < b.cost) {
            best = Some(run);
        }
    }
    best.ok_or_else(|| Error::InvalidSetting {
        name: "k-means",
        reason: "no restart ran".into(),
    })
}

/// Baseline (a): every user hops straight to the base, `Σ_i ‖x_i - z‖²`.
pub fn direct_cost(network: &RelayNetwork) -> f64 {
    let z = network.base();
    network
        .users()
        .iter()
        .map(|x| squared_distance(x, &z))
        .sum()
}

/// The hard cost and shortest-path routes of `network` with its cells at `cells`, from a
/// classical policy-iteration solve ([`solve_hard`]).
pub fn shortest_path_cost(network: &RelayNetwork, cells: &[[f64; 2]]) -> Result<HardEvaluation> {
    if cells.len() != network.num_relays() {
        return Err(Error::InvalidSetting {
            name: "cells",
            reason: format!(
                "{} positions given for {} cells",
                cells.len(),
                network.num_relays()
            ),
        });
    }
    check_points("cells", cells)?;
    let placed = network.clone().with_relays(cells.to_vec());
    let compiled = CompiledModel::new(&placed)?;
    Ok(solve_hard(&compiled, &HardSettings::default())?.evaluation)
}

/// A small-cell baseline: cell positions and their hard cost.
#[derive(Debug, Clone, PartialEq)]
pub struct CellPlacement {
    /// Cell positions.
    pub cells: Vec<[f64; 2]>,
    /// The hard cost `J` of shortest-path routing through them.
    pub cost: f64,
}

/// Baseline (b): cells at the best-of-restarts k-means centres of the users, then
/// [`shortest_path_cost`].
pub fn kmeans_cells(network: &RelayNetwork, settings: &KMeansSettings) -> Result<CellPlacement> {
    let centres = kmeans(network.users(), network.num_relays(), settings)?.centres;
    let cost = shortest_path_cost(network, &centres)?.cost;
    Ok(CellPlacement {
        cells: centres,
        cost,
    })
}

/// Shortest routes to the base: `(next, dist)` where `next[s]` is the next hop of user or
/// cell `s` (`None` = the base) and `dist[s]` its route cost. Cells first by Bellman–Ford
/// over the complete cell graph (no self-hops), then each user's best first hop.
fn routes(
    users: &[[f64; 2]],
    cells: &[[f64; 2]],
    base: [f64; 2],
) -> (Vec<Option<usize>>, Vec<f64>) {
    let k = cells.len();
    let mut dist: Vec<f64> = cells.iter().map(|c| squared_distance(c, &base)).collect();
    let mut next: Vec<Option<usize>> = vec![None; k];
    for _ in 0..k {
        let mut changed = false;
        for j in 0..k {
            for l in 0..k {
                let via = squared_distance(&cells[j], &cells[l]) + dist[l];
                if l != j && via < dist[j] - 1e-12 * dist[j] {
                    dist[j] = via;
                    next[j] = Some(l);
                    changed = true;
                }
            }
        }
        if !changed {
            break;
        }
    }
    let mut user_next = Vec::with_capacity(users.len());
    let mut user_dist = Vec::with_capacity(users.len());
    for x in users {
        let mut best = (None, squared_distance(x, &base));
        for (l, c) in cells.iter().enumerate() {
            let via = squared_distance(x, c) + dist[l];
            if via < best.1 {
                best = (Some(l), via);
            }
        }
        user_next.push(best.0);
        user_dist.push(best.1);
    }
    user_next.extend(next);
    user_dist.extend(dist);
    (user_next, user_dist)
}

/// Settings of [`local_descent`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DescentSettings {
    /// Random starts (≥ 1); the best result is kept.
    pub starts: usize,
    /// Cap on route/move alternations per start.
    pub max_rounds: usize,
    /// Seed of the random starts.
    pub seed: u64,
}

impl Default for DescentSettings {
    fn default() -> Self {
        Self {
            starts: 10,
            max_rounds: 200,
            seed: 0,
        }
    }
}

/// Baseline (c): hard-cost coordinate descent (see the module docs) from `settings.starts`
/// cell sets drawn uniformly in the bounding box of the users and the base; returns the best,
/// with its cost re-evaluated by [`shortest_path_cost`].
pub fn local_descent(network: &RelayNetwork, settings: &DescentSettings) -> Result<CellPlacement> {
    if settings.starts == 0 || settings.max_rounds == 0 {
        return Err(Error::InvalidSetting {
            name: "local descent",
            reason: "starts and max_rounds must be at least 1".into(),
        });
    }
    let (users, base, k) = (network.users(), network.base(), network.num_relays());
    let n = users.len();
    let (mut lo, mut hi) = (base, base);
    for u in users {
        lo = [lo[0].min(u[0]), lo[1].min(u[1])];
        hi = [hi[0].max(u[0]), hi[1].max(u[1])];
    }
    let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
    let mut best: Option<(Vec<[f64; 2]>, f64)> = None;
    for _ in 0..settings.starts {
        let mut cells: Vec<[f64; 2]> = (0..k)
            .map(|_| {
                [
                    lo[0] + (hi[0] - lo[0]) * rng.random::<f64>(),
                    lo[1] + (hi[1] - lo[1]) * rng.random::<f64>(),
                ]
            })
            .collect();
        let mut cost = f64::INFINITY;
        for _ in 0..settings.max_rounds {
            let (next, dist) = routes(users, &cells, base);
            let new_cost: f64 = dist[..n].iter().sum();
            if !(new_cost < cost * (1.0 - 1e-12)) {
                cost = cost.min(new_cost);
                break;
            }
            cost = new_cost;
            // flow through each node's outgoing edge: users 1, cells what arrives (+0 own)
            let mut flow = vec![0.0; n + k];
            for i in 0..n {
                let mut s = i;
                flow[s] += 1.0;
                while let Some(l) = next[s] {
                    s = n + l;
                    flow[s] += 1.0;
                }
            }
            // per cell: the users' pull (fixed), and the cells hopping into it
            let mut user_pull = vec![[0.0, 0.0, 0.0]; k];
            let mut cell_in: Vec<Vec<(usize, f64)>> = vec![Vec::new(); k];
            for s in 0..n + k {
                if let (Some(j), true) = (next[s], flow[s] > 0.0) {
                    if s < n {
                        let p = &mut user_pull[j];
                        *p = [p[0] + users[s][0], p[1] + users[s][1], p[2] + 1.0];
                    } else {
                        cell_in[j].push((s - n, flow[s]));
                    }
                }
            }
            for _ in 0..100 {
                let mut change = 0.0f64;
                for j in 0..k {
                    let [mut sx, mut sy, mut w] = user_pull[j];
                    for &(l, f) in &cell_in[j] {
                        sx += f * cells[l][0];
                        sy += f * cells[l][1];
                        w += f;
                    }
                    let f = flow[n + j];
                    if f > 0.0 {
                        let t = next[n + j].map_or(base, |l| cells[l]);
                        sx += f * t[0];
                        sy += f * t[1];
                        w += f;
                    }
                    if w > 0.0 {
                        let y = [sx / w, sy / w];
                        change = change.max(squared_distance(&y, &cells[j]));
                        cells[j] = y;
                    }
                }
                if change <= 1e-24 {
                    break;
                }
            }
        }
        if best.as_ref().is_none_or(|(_, b)| cost < *b) {
            best = Some((cells, cost));
        }
    }
    let (cells, _) = best.ok_or_else(|| Error::InvalidSetting {
        name: "local descent",
        reason: "no start ran".into(),
    })?;
    let cost = shortest_path_cost(network, &cells)?.cost;
    Ok(CellPlacement { cells, cost })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn routes_agree_with_the_classical_hard_solve() {
        let users = crate::models::instances::uniform(30, 10.0, 3);
        let cells = crate::models::instances::uniform(5, 10.0, 4);
        let net = RelayNetwork::small_cells(&users, [5.0, 5.0], 5).unwrap();
        let (_, dist) = routes(&users, &cells, [5.0, 5.0]);
        let hard = shortest_path_cost(&net, &cells).unwrap();
        for (s, d) in dist.iter().enumerate() {
            assert!((hard.values[s] - d).abs() < 1e-9 * (1.0 + d), "{s}");
        }
    }
}
