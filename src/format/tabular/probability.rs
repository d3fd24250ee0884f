//! Successor probabilities given by expressions over the parameters (docs/math.md §9): their
//! resolution against the names and block lengths, their values and their derivatives.

use super::super::error::Problem;
use super::super::names::Names;
use super::blocks::Dims;
use super::sdm::{Row, TabularSdm};
use super::{Endpoint, LinkSuccess, ProbabilityExpr, SoftmaxShare};
use crate::model::geometry::squared_distance;
use crate::{CostGradient, Owner, Parameters};

/// A successor's probability, resolved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Prob {
    /// A constant.
    Constant(f64),
    /// `exp(−‖x − y‖²/R²) (1 − α h)`.
    Link(Link),
    /// `weight · softmax` over the row's softmax successors, intended successor `to`.
    Softmax {
        to: usize,
        a: f64,
        b: f64,
        temperature: f64,
        weight: f64,
    },
    /// `1 −` the others.
    Rest,
}

/// A resolved [`LinkSuccess`]: `inv_r2 = 1/R²` and the rain cell's block index.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Link {
    x: Endpoint,
    y: Endpoint,
    inv_r2: f64,
    rain: Option<usize>,
    edge: f64,
}

impl Link {
    /// The environment block read as the link's rain cell, if any.
    pub(super) fn rain(&self) -> Option<usize> {
        self.rain
    }
}

impl Prob {
    /// Whether the value moves with θ.
    pub(super) fn depends_on_parameters(&self) -> bool {
        !matches!(self, Prob::Constant(_))
    }
}

/// What resolving an expression needs: names of states and environment blocks, the block
/// lengths and the environment blocks' lengths.
pub(super) struct Scope<'a> {
    pub(super) states: &'a Names,
    pub(super) environment: &'a Names,
    pub(super) dims: Dims,
    pub(super) environment_dims: &'a [usize],
}

/// Resolves the expression at `path` (`None`, and a problem, if it has one).
pub(super) fn resolve_probability(
    problems: &mut Vec<Problem>,
    path: &str,
    expr: &ProbabilityExpr,
    scope: &Scope,
) -> Option<Prob> {
    let mut bad = |p: String, m: String| {
        problems.push(Problem::new(p, m));
        None
    };
    match expr {
        ProbabilityExpr::Constant(q) if (0.0..=1.0).contains(q) => Some(Prob::Constant(*q)),
        ProbabilityExpr::Constant(q) => bad(
            format!("{path}.constant"),
            format!("the probability {q} is not in [0, 1]"),
        ),
        ProbabilityExpr::Rest => Some(Prob::Rest),
        ProbabilityExpr::Link(link) => resolve_link(problems, &format!("{path}.link"), link, scope),
        ProbabilityExpr::Softmax(share) => {
            resolve_softmax(problems, &format!("{path}.softmax"), share, scope)
        }
    }
}

fn resolve_link(
    problems: &mut Vec<Problem>,
    path: &str,
    link: &LinkSuccess,
    scope: &Scope,
) -> Option<Prob> {
    let before = problems.len();
    let dim = |e: Endpoint| match e {
        Endpoint::From | Endpoint::To => scope.dims.state,
        Endpoint::Action => scope.dims.action,
    };
    let [x, y] = link.between;
    if x == y || dim(x) != dim(y) || dim(x) == 0 {
        problems.push(Problem::new(
            format!("{path}.between"),
            "a link needs two different ends with parameter vectors of one non-zero length",
        ));
    }
    if !(link.range.is_finite() && link.range > 0.0) {
        problems.push(Problem::new(
            format!("{path}.range"),
            format!("the range {} must be positive and finite", link.range),
        ));
    }
    if !(link.edge.is_finite() && link.edge > 0.0) {
        problems.push(Problem::new(
            format!("{path}.edge"),
            format!("the edge width {} must be positive and finite", link.edge),
        ));
    }
    let rain = link.rain.as_ref().and_then(|name| {
        let e = scope
            .environment
            .resolve(problems, format!("{path}.rain"), name)?;
        let want = dim(x) + 2;
        if scope.environment_dims.get(e) != Some(&want) {
            problems.push(Problem::new(
                format!("{path}.rain"),
                format!(
                    "the rain cell `{name}` needs {want} parameters (centre, radius, attenuation), it has {}",
                    scope.environment_dims.get(e).copied().unwrap_or(0)
                ),
            ));
        }
        Some(e)
    });
    (problems.len() == before).then_some(Prob::Link(Link {
        x,
        y,
        inv_r2: 1.0 / (link.range * link.range),
        rain,
        edge: link.edge,
    }))
}

fn resolve_softmax(
    problems: &mut Vec<Problem>,
    path: &str,
    share: &SoftmaxShare,
    scope: &Scope,
) -> Option<Prob> {
    let before = problems.len();
    let to = scope
        .states
        .resolve(problems, format!("{path}.to"), &share.to);
    if scope.dims.state == 0 {
        problems.push(Problem::new(
            path,
            "a softmax over distances needs state parameter vectors",
        ));
    }
    for (name, v) in [("a", share.a), ("b", share.b)] {
        if !v.is_finite() {
            problems.push(Problem::new(
                format!("{path}.{name}"),
                format!("the weight {v} is not a finite number"),
            ));
        }
    }
    if !(share.temperature.is_finite() && share.temperature > 0.0) {
        problems.push(Problem::new(
            format!("{path}.temperature"),
            format!(
                "the temperature {} must be positive and finite",
                share.temperature
            ),
        ));
    }
    if !(0.0..=1.0).contains(&share.weight) {
        problems.push(Problem::new(
            format!("{path}.weight"),
            format!("the share {} is not in [0, 1]", share.weight),
        ));
    }
    let to = to?;
    (problems.len() == before).then_some(Prob::Softmax {
        to,
        a: share.a,
        b: share.b,
        temperature: share.temperature,
        weight: share.weight,
    })
}

/// The parameter blocks a row's expressions read.
struct RowView<'a> {
    sdm: &'a TabularSdm,
    s: usize,
    a: usize,
    p: &'a Parameters,
}

impl RowView<'_> {
    fn block(&self, e: Endpoint, next: usize) -> &[f64] {
        self.sdm.endpoint(e, self.s, self.a, next, self.p)
    }

    fn owner(&self, e: Endpoint, next: usize) -> Owner {
        TabularSdm::owner(e, self.s, self.a, next)
    }

    /// The softmax logit `−(a ‖ζ_s − ζ_k‖² + b ‖ζ_j − ζ_k‖²)/T` of successor `k`.
    fn logit(&self, k: usize, (to, a, b, t): (usize, f64, f64, f64)) -> f64 {
        let zk = self.p.zeta(k);
        -(a * squared_distance(self.p.zeta(self.s), zk) + b * squared_distance(self.p.zeta(to), zk))
            / t
    }

    /// `(e^{ℓ_k − max ℓ})_k` of the row's softmax group (its softmax successors and the
    /// intended successor, if listed; 0 for the others), and their sum.
    fn softmax_weights(&self, row: &Row) -> (Vec<f64>, f64) {
        let group = row.probs.iter().find_map(softmax_spec);
        let Some(spec) = group else {
            return (vec![0.0; row.to.len()], 1.0);
        };
        let logits: Vec<Option<f64>> = row
            .to
            .iter()
            .zip(&row.probs)
            .map(|(&(k, _), q)| {
                (softmax_spec(q).is_some() || k == spec.0).then(|| self.logit(k, spec))
            })
            .collect();
        let top = logits
            .iter()
            .flatten()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        let w: Vec<f64> = logits
            .iter()
            .map(|l| l.map_or(0.0, |l| (l - top).exp()))
            .collect();
        let total = w.iter().sum();
        (w, total)
    }

    /// `exp(−‖x − y‖²/R²)`, the rain factor `1 − α h` and `h`.
    fn link_parts(&self, link: &Link, next: usize) -> LinkParts {
        let Link {
            x,
            y,
            inv_r2,
            rain,
            edge,
        } = *link;
        let (xv, yv) = (self.block(x, next), self.block(y, next));
        let g = (-squared_distance(xv, yv) * inv_r2).exp();
        let Some(e) = rain else {
            return LinkParts {
                g,
                h: 0.0,
                alpha: 0.0,
                cell: None,
            };
        };
        let cell = self.p.environment(e);
        let d = xv.len();
        let (centre, r, alpha) = (&cell[..d], cell[d], cell[d + 1]);
        let q: f64 = (0..d)
            .map(|i| (0.5 * (xv[i] + yv[i]) - centre[i]).powi(2))
            .sum();
        let z = (r * r - q) / (2.0 * r * edge);
        let h = 1.0 / (1.0 + (-z).exp());
        LinkParts {
            g,
            h,
            alpha,
            cell: Some((e, q, r, edge)),
        }
    }
}

struct LinkParts {
    g: f64,
    h: f64,
    alpha: f64,
    /// The cell's block, `q = ‖m − c‖²`, its radius and edge width.
    cell: Option<(usize, f64, f64, f64)>,
}

fn softmax_spec(q: &Prob) -> Option<(usize, f64, f64, f64)> {
    match *q {
        Prob::Softmax {
            to,
            a,
            b,
            temperature,
            ..
        } => Some((to, a, b, temperature)),
        _ => None,
    }
}

/// Pushes the row's `(successor, probability)` pairs at `p`.
pub(super) fn row_probabilities(
    sdm: &TabularSdm,
    (s, a): (usize, usize),
    row: &Row,
    p: &Parameters,
    out: &mut Vec<(usize, f64)>,
) {
    let view = RowView { sdm, s, a, p };
    let (w, total) = view.softmax_weights(row);
    let first = out.len();
    let mut rest = None;
    let mut sum = 0.0;
    for (i, (&(next, _), q)) in row.to.iter().zip(&row.probs).enumerate() {
        let value = match *q {
            Prob::Constant(c) => c,
            Prob::Link(link) => {
                let l = view.link_parts(&link, next);
                l.g * (1.0 - l.alpha * l.h)
            }
            Prob::Softmax { weight, .. } => weight * w[i] / total,
            Prob::Rest => {
                rest = Some(out.len());
                0.0
            }
        };
        sum += value;
        out.push((next, value));
    }
    if let Some(r) = rest {
        // the complement; a rounding residue below zero (the others summing to 1 up to an
        // ulp) is the exact complement 0, anything larger stays negative and is rejected
        let q = 1.0 - sum;
        out[r].1 = if (-4.0 * f64::EPSILON..0.0).contains(&q) {
            0.0
        } else {
            q
        };
    }
    debug_assert_eq!(out.len() - first, row.to.len());
}

/// Adds `scale · ∂p(next | s, a)/∂θ` to `grad`.
pub(super) fn add_probability_gradient(
    sdm: &TabularSdm,
    (s, a): (usize, usize),
    row: &Row,
    next: usize,
    p: &Parameters,
    grad: &mut CostGradient,
) {
    let view = RowView { sdm, s, a, p };
    let Some(i) = row.to.iter().position(|&(k, _)| k == next) else {
        return;
    };
    if row.probs[i] == Prob::Rest {
        for j in (0..row.to.len()).filter(|&j| j != i) {
            add_entry_gradient(&view, row, j, -1.0, grad);
        }
    } else {
        add_entry_gradient(&view, row, i, 1.0, grad);
    }
}

/// Adds `scale · ∂p_i/∂θ` for a successor `i` that is not the rest.
fn add_entry_gradient(view: &RowView, row: &Row, i: usize, scale: f64, grad: &mut CostGradient) {
    let next = row.to[i].0;
    match row.probs[i] {
        Prob::Constant(_) | Prob::Rest => {}
        Prob::Link(link) => {
            let Link { x, y, inv_r2, .. } = link;
            let l = view.link_parts(&link, next);
            let (xv, yv) = (view.block(x, next), view.block(y, next));
            let (xo, yo) = (view.owner(x, next), view.owner(y, next));
            // ∂g = −g/R² ∂‖x − y‖²
            let f = 1.0 - l.alpha * l.h;
            grad.add_squared_distance(xo, xv, yo, yv, -scale * f * l.g * inv_r2);
            if let Some((e, q, r, w)) = l.cell {
                // ∂(1 − α h) = −α h (1 − h) ∂z − h ∂α, z = (r² − ‖m − c‖²)/(2 r w)
                let k = -scale * l.g * l.alpha * l.h * (1.0 - l.h);
                let d = xv.len();
                let cell = view.p.environment(e);
                let diff: Vec<f64> = (0..d).map(|j| 0.5 * (xv[j] + yv[j]) - cell[j]).collect();
                let on_end: Vec<f64> = diff.iter().map(|m| -k * m / (2.0 * r * w)).collect();
                grad.add_block(xo, &on_end);
                grad.add_block(yo, &on_end);
                let mut on_cell: Vec<f64> = diff.iter().map(|m| k * m / (r * w)).collect();
                on_cell.push(k * (1.0 / (2.0 * w) + q / (2.0 * r * r * w)));
                on_cell.push(-scale * l.g * l.h);
                grad.add_block(Owner::Environment(e), &on_cell);
            }
        }
        Prob::Softmax {
            to,
            a,
            b,
            temperature,
            weight,
        } => {
            // ∂p_i = ε σ_i Σ_k (δ_ik − σ_k) ∂ℓ_k, ℓ_k = −(a ‖ζ_s − ζ_k‖² + b ‖ζ_j − ζ_k‖²)/T
            let (w, total) = view.softmax_weights(row);
            let sigma_i = w[i] / total;
            let (s, zs, zj) = (view.s, view.p.zeta(view.s), view.p.zeta(to));
            for (k, wk) in w.iter().enumerate().filter(|(_, wk)| **wk > 0.0) {
                let delta = if k == i { 1.0 } else { 0.0 };
                let c = scale * weight * sigma_i * (delta - wk / total);
                let (sk, zk) = (row.to[k].0, view.p.zeta(row.to[k].0));
                grad.add_squared_distance(
                    Owner::State(s),
                    zs,
                    Owner::State(sk),
                    zk,
                    -c * a / temperature,
                );
                grad.add_squared_distance(
                    Owner::State(to),
                    zj,
                    Owner::State(sk),
                    zk,
                    -c * b / temperature,
                );
            }
        }
    }
}

/// Adds `Σ_i f_i (∂²p_i/∂θ²) d` of the row to `grad`, `f_i` the factor of successor `i`
/// (`factor_of`): exact for every expression. The rest `p_r = 1 − Σ_{i≠r} p_i` moves the
/// factor of every other successor to `f_i − f_r`; a softmax group is taken as a whole.
pub(super) fn add_probability_curvature(
    sdm: &TabularSdm,
    (s, a): (usize, usize),
    row: &Row,
    factor_of: impl Fn(usize) -> f64,
    p: &Parameters,
    direction: &[f64],
    grad: &mut CostGradient,
) {
    let view = RowView { sdm, s, a, p };
    let rest = row
        .probs
        .iter()
        .position(|q| *q == Prob::Rest)
        .map_or(0.0, |r| factor_of(row.to[r].0));
    let factors: Vec<f64> = row
        .to
        .iter()
        .zip(&row.probs)
        .map(|(&(next, _), q)| match q {
            Prob::Rest | Prob::Constant(_) => 0.0,
            _ => factor_of(next) - rest,
        })
        .collect();
    for (i, q) in row.probs.iter().enumerate() {
        if let (Prob::Link(link), f) = (q, factors[i]) {
            if f != 0.0 {
                add_link_curvature(&view, link, row.to[i].0, f, direction, grad);
            }
        }
    }
    add_softmax_curvature(&view, row, &factors, direction, grad);
}

/// `f (∂²p d)` of a link `p = g q`, `g = e^{−‖x−y‖²/R²}`, `q = 1 − α h`:
/// `∂²p d = q (∂²g d) + ġ ∂q + q̇ ∂g + g (∂²q d)`, each part over the local vector
/// `[x, y, c, r, α]` (docs/math.md §9).
fn add_link_curvature(
    view: &RowView,
    link: &Link,
    next: usize,
    f: f64,
    direction: &[f64],
    grad: &mut CostGradient,
) {
    let l = view.link_parts(link, next);
    let (xv, yv) = (view.block(link.x, next), view.block(link.y, next));
    let (xo, yo) = (view.owner(link.x, next), view.owner(link.y, next));
    let block_of = |o: Owner| view.p.block_range(o).map(|r| &direction[r]);
    let (Some(dx), Some(dy)) = (block_of(xo), block_of(yo)) else {
        return;
    };
    let d = xv.len();
    let k = link.inv_r2;
    // g: ∂g = −g k ∂D, D = ‖u‖², u = x − y
    let u: Vec<f64> = (0..d).map(|i| xv[i] - yv[i]).collect();
    let du: Vec<f64> = (0..d).map(|i| dx[i] - dy[i]).collect();
    let d_dot: f64 = 2.0 * (0..d).map(|i| u[i] * du[i]).sum::<f64>();
    let g_dot = -l.g * k * d_dot;
    let n = 3 * d + 2;
    let (mut grad_g, mut hess_g) = (vec![0.0; n], vec![0.0; n]);
    for i in 0..d {
        grad_g[i] = -2.0 * l.g * k * u[i];
        grad_g[d + i] = -grad_g[i];
        // ∂²g d = −ġ k ∂D − g k ∂²D d, ∂²D d = ±2 δu
        hess_g[i] = -g_dot * k * 2.0 * u[i] - l.g * k * 2.0 * du[i];
        hess_g[d + i] = -hess_g[i];
    }
    let mut total = vec![0.0; n];
    let cell = l.cell.map(|(e, q, r, w)| {
        let values = view.p.environment(e);
        (e, q, r, w, values)
    });
    match cell {
        None => total.copy_from_slice(&hess_g),
        Some((e, q_dist, r, w, values)) => {
            let Some(dc) = view
                .p
                .block_range(Owner::Environment(e))
                .map(|b| &direction[b])
            else {
                return;
            };
            let (dr, d_alpha) = (dc[d], dc[d + 1]);
            let alpha = l.alpha;
            // Q = ‖m − c‖², m = (x + y)/2: ∂Q = [ν, ν, −2ν, 0, 0], ∂²Q d = [ν̇, ν̇, −2ν̇, 0, 0]
            let nu: Vec<f64> = (0..d).map(|i| 0.5 * (xv[i] + yv[i]) - values[i]).collect();
            let nu_dot: Vec<f64> = (0..d).map(|i| 0.5 * (dx[i] + dy[i]) - dc[i]).collect();
            let q_dot: f64 = 2.0 * (0..d).map(|i| nu[i] * nu_dot[i]).sum::<f64>();
            let (mut grad_q_dist, mut hess_q_dist) = (vec![0.0; n], vec![0.0; n]);
            for i in 0..d {
                for (slot, scale) in [(i, 1.0), (d + i, 1.0), (2 * d + i, -2.0)] {
                    grad_q_dist[slot] = scale * nu[i];
                    hess_q_dist[slot] = scale * nu_dot[i];
                }
            }
            // z = r/(2w) − Q/(2rw)
            let (ir, iw) = (1.0 / r, 1.0 / w);
            let z_r = 0.5 * iw + 0.5 * q_dist * ir * ir * iw;
            let z_dot = -0.5 * q_dot * ir * iw + dr * z_r;
            let mut grad_z: Vec<f64> = grad_q_dist.iter().map(|v| -0.5 * v * ir * iw).collect();
            grad_z[3 * d] = z_r;
            // ∂²z d = −∂²Q d/(2rw) + ∂Q dr/(2r²w) + e_r (Q̇/(2r²w) − dr Q/(r³w))
            let mut hess_z: Vec<f64> = (0..n)
                .map(|j| -0.5 * hess_q_dist[j] * ir * iw + 0.5 * grad_q_dist[j] * dr * ir * ir * iw)
                .collect();
            hess_z[3 * d] += 0.5 * q_dot * ir * ir * iw - dr * q_dist * ir * ir * ir * iw;
            // h = σ(z)
            let h1 = l.h * (1.0 - l.h);
            let h2 = h1 * (1.0 - 2.0 * l.h);
            let h_dot = h1 * z_dot;
            // q = 1 − α h: ∂q = −h e_α − α h' ∂z, q̇ = −h dα − α ḣ,
            // ∂²q d = −ḣ e_α − dα h' ∂z − α (h'' ż ∂z + h' ∂²z d)
            let alpha_slot = 3 * d + 1;
            let mut grad_q: Vec<f64> = grad_z.iter().map(|v| -alpha * h1 * v).collect();
            grad_q[alpha_slot] -= l.h;
            let q_dot_link = -l.h * d_alpha - alpha * h_dot;
            let mut hess_q: Vec<f64> = (0..n)
                .map(|j| {
                    -d_alpha * h1 * grad_z[j] - alpha * (h2 * z_dot * grad_z[j] + h1 * hess_z[j])
                })
                .collect();
            hess_q[alpha_slot] -= h_dot;
            let q = 1.0 - alpha * l.h;
            for j in 0..n {
                total[j] =
                    q * hess_g[j] + g_dot * grad_q[j] + q_dot_link * grad_g[j] + l.g * hess_q[j];
            }
            let on_cell: Vec<f64> = total[2 * d..].iter().map(|v| f * v).collect();
            grad.add_block(Owner::Environment(e), &on_cell);
        }
    }
    let on_x: Vec<f64> = total[..d].iter().map(|v| f * v).collect();
    let on_y: Vec<f64> = total[d..2 * d].iter().map(|v| f * v).collect();
    grad.add_block(xo, &on_x);
    grad.add_block(yo, &on_y);
}

/// `Σ_i f_i w_i (∂²σ_i d)` of the row's softmax successors (`w_i` their weights ε), with
/// `G_k = f_k w_k` over the group (0 for the intended successor if it is no softmax entry):
/// the derivative of `Σ_k σ_k (G_k − Ḡ) ∂ℓ_k` along d,
/// `Σ_k [σ̇_k (G_k − Ḡ) − σ_k Σ_i σ̇_i G_i] ∂ℓ_k + σ_k (G_k − Ḡ) (∂²ℓ_k d)`,
/// `σ̇_k = σ_k (ℓ̇_k − Σ_i σ_i ℓ̇_i)`, `ℓ_k = −(a ‖ζ_s − ζ_k‖² + b ‖ζ_j − ζ_k‖²)/T`.
fn add_softmax_curvature(
    view: &RowView,
    row: &Row,
    factors: &[f64],
    direction: &[f64],
    grad: &mut CostGradient,
) {
    let Some((to, a, b, t)) = row.probs.iter().find_map(softmax_spec) else {
        return;
    };
    let (w, total) = view.softmax_weights(row);
    let zeta_dir = |k: usize| {
        view.p
            .block_range(Owner::State(k))
            .map_or(&[][..], |r| &direction[r])
    };
    let s = view.s;
    // ℓ̇_k = −(2a (ζ_s − ζ_k)·(d_s − d_k) + 2b (ζ_j − ζ_k)·(d_j − d_k))/T
    let pair_dot = |i: usize, k: usize| -> f64 {
        let (zi, zk) = (view.p.zeta(i), view.p.zeta(k));
        let (di, dk) = (zeta_dir(i), zeta_dir(k));
        (0..zi.len())
            .map(|c| 2.0 * (zi[c] - zk[c]) * (di[c] - dk[c]))
            .sum()
    };
    let group: Vec<(usize, f64, f64, f64)> = row
        .to
        .iter()
        .zip(&row.probs)
        .enumerate()
        .filter(|(i, _)| w[*i] > 0.0)
        .map(|(i, (&(k, _), q))| {
            let sigma = w[i] / total;
            let g = match *q {
                Prob::Softmax { weight, .. } => factors[i] * weight,
                _ => 0.0,
            };
            let logit_dot = -(a * pair_dot(s, k) + b * pair_dot(to, k)) / t;
            (k, sigma, g, logit_dot)
        })
        .collect();
    let mean_dot: f64 = group.iter().map(|&(_, sg, _, ld)| sg * ld).sum();
    let mean_g: f64 = group.iter().map(|&(_, sg, g, _)| sg * g).sum();
    let sigma_dot = |sg: f64, ld: f64| sg * (ld - mean_dot);
    let mean_change: f64 = group
        .iter()
        .map(|&(_, sg, g, ld)| sigma_dot(sg, ld) * g)
        .sum();
    let (zs, zj) = (view.p.zeta(s), view.p.zeta(to));
    for &(k, sg, g, ld) in &group {
        let c1 = sigma_dot(sg, ld) * (g - mean_g) - sg * mean_change;
        let c2 = sg * (g - mean_g);
        let zk = view.p.zeta(k);
        let (os, oj, ok) = (Owner::State(s), Owner::State(to), Owner::State(k));
        // ∂ℓ_k: the gradients of −a/T ‖ζ_s − ζ_k‖² and −b/T ‖ζ_j − ζ_k‖²
        grad.add_squared_distance(os, zs, ok, zk, -c1 * a / t);
        grad.add_squared_distance(oj, zj, ok, zk, -c1 * b / t);
        grad.add_squared_distance_curvature(os, ok, -c2 * a / t, direction);
        grad.add_squared_distance_curvature(oj, ok, -c2 * b / t, direction);
    }
}
