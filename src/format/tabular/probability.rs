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
