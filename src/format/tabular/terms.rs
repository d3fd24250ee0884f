//! The cost terms of a tabular file's transitions, checked against the block lengths.

use super::super::error::Problem;
use super::blocks::Dims;
use super::sdm::Term;
use super::{CostTerm, Endpoint};

/// Checks the cost term at `path` and resolves it (`None` when it has a problem).
pub(super) fn resolve_term(
    problems: &mut Vec<Problem>,
    path: &str,
    term: &CostTerm,
    dims: Dims,
) -> Option<Term> {
    let dim_of = |e: Endpoint| match e {
        Endpoint::From | Endpoint::To => dims.state,
        Endpoint::Action => dims.action,
    };
    let check_pair = |problems: &mut Vec<Problem>, p: String, [x, y]: [Endpoint; 2]| -> bool {
        if x == y {
            problems.push(Problem::new(
                p,
                format!(
                    "both ends are `{}`: the distance of a vector to itself is always 0",
                    endpoint_name(x)
                ),
            ));
            return false;
        }
        let (dx, dy) = (dim_of(x), dim_of(y));
        if dx != dy || dx == 0 {
            problems.push(Problem::new(
                p,
                format!(
                    "dimension mismatch: `{}` has {dx} parameters and `{}` has {dy}; a distance needs two non-empty vectors of one length",
                    endpoint_name(x),
                    endpoint_name(y)
                ),
            ));
            return false;
        }
        true
    };
    let check_weight = |problems: &mut Vec<Problem>, p: String, w: f64| -> bool {
        if w.is_finite() {
            true
        } else {
            problems.push(Problem::new(
                p,
                format!("the weight {w} is not a finite number"),
            ));
            false
        }
    };
    match term {
        CostTerm::Constant(c) => {
            if c.is_finite() {
                Some(Term::Constant(*c))
            } else {
                problems.push(Problem::new(
                    format!("{path}.constant"),
                    format!("the constant cost {c} is not a finite number"),
                ));
                None
            }
        }
        CostTerm::SquaredDistance(t) => {
            let p = format!("{path}.squared_distance");
            let pair = check_pair(problems, format!("{p}.between"), t.between);
            let weight = check_weight(problems, format!("{p}.weight"), t.weight);
            (pair && weight).then_some(Term::Squared {
                x: t.between[0],
                y: t.between[1],
                w: t.weight,
            })
        }
        CostTerm::Distance(t) => {
            let p = format!("{path}.distance");
            let pair = check_pair(problems, format!("{p}.between"), t.between);
            let weight = check_weight(problems, format!("{p}.weight"), t.weight);
            let eps_ok = t.epsilon.is_finite() && t.epsilon > 0.0;
            if !eps_ok {
                problems.push(Problem::new(
                    format!("{p}.epsilon"),
                    format!(
                        "the smoothing length ε = {} must be positive and finite",
                        t.epsilon
                    ),
                ));
            }
            (pair && weight && eps_ok).then_some(Term::Distance {
                x: t.between[0],
                y: t.between[1],
                w: t.weight,
                eps2: t.epsilon * t.epsilon,
            })
        }
    }
}

fn endpoint_name(e: Endpoint) -> &'static str {
    match e {
        Endpoint::From => "from",
        Endpoint::Action => "action",
        Endpoint::To => "to",
    }
}
