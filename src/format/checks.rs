//! Checks of values shared by every kind; each records a [`Problem`] at the value's JSON path
//! and lets validation go on, so that one pass reports every problem of a file.

use super::error::Problem;
use crate::dynamics::motion::Dynamics;

/// Formats a number for a message, rounded to 12 significant decimals (`0.97`, not
/// `0.9700000000000001`).
pub(super) fn fmt_num(x: f64) -> String {
    if !x.is_finite() || x == 0.0 {
        return format!("{x}");
    }
    let digits = 12 - (x.abs().log10().floor() as i32);
    if !(0..=300).contains(&digits) {
        return format!("{x}");
    }
    let scale = 10f64.powi(digits);
    format!("{}", (x * scale).round() / scale)
}

/// Checks that the discount `gamma` at `path` lies in `(0, 1]`.
pub(super) fn check_discount(problems: &mut Vec<Problem>, path: &str, gamma: f64) {
    if !(gamma.is_finite() && gamma > 0.0 && gamma <= 1.0) {
        problems.push(discount_problem(path, gamma));
    }
}

/// The problem of a discount outside `(0, 1]`.
pub(super) fn discount_problem(path: &str, gamma: f64) -> Problem {
    Problem::new(path, format!("the discount γ = {gamma} must lie in (0, 1]"))
}

/// Checks that every entry of `values` (at `path`) is finite; reports the first that is not.
pub(super) fn check_finite(problems: &mut Vec<Problem>, path: &str, values: &[f64]) {
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        problems.push(Problem::new(
            format!("{path}[{i}]"),
            format!("{} is not a finite number", values[i]),
        ));
    }
}

/// Checks that a list of `len` entries at `path` has the block's `dim` components.
pub(super) fn check_len(
    problems: &mut Vec<Problem>,
    path: &str,
    what: &str,
    len: usize,
    dim: usize,
) -> bool {
    if len == dim {
        true
    } else {
        problems.push(Problem::new(
            path,
            format!("{what} has {len} entries but the block has {dim} components"),
        ));
        false
    }
}

/// Checks dynamics `d` of a block of length `dim` at `path`.
pub(super) fn check_dynamics(problems: &mut Vec<Problem>, path: &str, d: &Dynamics, dim: usize) {
    match d {
        Dynamics::ConstantVelocity { velocity } => {
            let p = format!("{path}.constant_velocity.velocity");
            if check_len(problems, &p, "the velocity", velocity.len(), dim) {
                check_finite(problems, &p, velocity);
            }
        }
        Dynamics::Linear { a, b } => {
            let p = format!("{path}.linear.a");
            if check_len(problems, &p, "the matrix A", a.len(), dim) {
                for (i, row) in a.iter().enumerate() {
                    let pr = format!("{p}[{i}]");
                    if check_len(problems, &pr, "this row of A", row.len(), dim) {
                        check_finite(problems, &pr, row);
                    }
                }
            }
            if let Some(b) = b {
                let p = format!("{path}.linear.b");
                if check_len(problems, &p, "the offset b", b.len(), dim) {
                    check_finite(problems, &p, b);
                }
            }
        }
        Dynamics::Circular {
            center,
            angular_speed,
        } => {
            if dim < 2 {
                problems.push(Problem::new(
                    format!("{path}.circular"),
                    format!("a circular orbit needs a block of at least 2 components, this one has {dim}"),
                ));
            }
            check_finite(problems, &format!("{path}.circular.center"), center);
            if !angular_speed.is_finite() {
                problems.push(Problem::new(
                    format!("{path}.circular.angular_speed"),
                    format!("{angular_speed} is not a finite number"),
                ));
            }
        }
        Dynamics::Waypoints { points } => {
            let p = format!("{path}.waypoints.points");
            if points.len() < 2 {
                problems.push(Problem::new(
                    &p,
                    format!(
                        "piecewise-linear motion needs at least 2 waypoints, got {}",
                        points.len()
                    ),
                ));
            }
            for (i, w) in points.iter().enumerate() {
                let pt = format!("{p}[{i}].t");
                if !w.t.is_finite() {
                    problems.push(Problem::new(&pt, format!("{} is not a finite time", w.t)));
                } else if i > 0 && points[i - 1].t.is_finite() && w.t <= points[i - 1].t {
                    problems.push(Problem::new(
                        &pt,
                        format!(
                            "waypoint times must increase strictly: {} follows {}",
                            fmt_num(w.t),
                            fmt_num(points[i - 1].t)
                        ),
                    ));
                }
                let pp = format!("{p}[{i}].position");
                if check_len(problems, &pp, "the position", w.position.len(), dim) {
                    check_finite(problems, &pp, &w.position);
                }
            }
        }
    }
}
