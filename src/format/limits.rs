//! What a model file may ask for, checked before anything is built: coordinates whose squared
//! distances stay finite, counts that make sense (no more cells, facilities or UAVs than
//! users or points), and an estimate of the compiled model's transitions against a cap, so
//! that a file asking for a billion users is refused with its JSON path instead of aborting
//! on a failed allocation.
//!
//! The cap is [`MAX_TRANSITIONS`]; the environment variable `PARASDM_MAX_TRANSITIONS` (a
//! count) raises or lowers it.

use super::error::Problem;

/// Default cap on the transitions (successor entries) of a bundled-kind model: 5·10⁷, about
/// 2.5 GB once compiled with its gradients (100,000 users × 100 UAVs is 10⁷).
pub const MAX_TRANSITIONS: u64 = 50_000_000;

/// Largest magnitude of a coordinate: squared distances of such points stay far inside the
/// range of doubles (`(2·10¹⁵⁰)² = 4·10³⁰⁰`).
pub const MAX_COORDINATE: f64 = 1e150;

/// The transition cap in force: `PARASDM_MAX_TRANSITIONS` if it is a count, else
/// [`MAX_TRANSITIONS`]; a malformed value is a problem of its own.
fn max_transitions(problems: &mut Vec<Problem>) -> u64 {
    match std::env::var("PARASDM_MAX_TRANSITIONS") {
        Err(_) => MAX_TRANSITIONS,
        Ok(v) => v.trim().parse().unwrap_or_else(|_| {
            problems.push(Problem::new(
                "",
                format!("PARASDM_MAX_TRANSITIONS = {v:?} is not a count (a whole number)"),
            ));
            MAX_TRANSITIONS
        }),
    }
}

/// A problem at `path` if a model of `nodes` routed states, each with up to `fan_out`
/// successors, would exceed the transition cap. Returns whether it fits.
pub(super) fn check_transitions(
    problems: &mut Vec<Problem>,
    path: &str,
    nodes: usize,
    fan_out: usize,
) -> bool {
    let cap = max_transitions(problems);
    let estimate = (nodes as u128) * (fan_out as u128);
    if estimate > cap as u128 {
        problems.push(Problem::new(
            path,
            format!(
                "the model would have about {estimate} transitions ({nodes} states × {fan_out} successors), more than the limit of {cap}; use fewer, or set PARASDM_MAX_TRANSITIONS to a larger count"
            ),
        ));
        return false;
    }
    true
}

/// A problem at `count_path` if `count` (cells, facilities, UAVs) exceeds the `of` users or
/// points they serve: each starts at a distinct one, and coincident ones close loops of zero
/// cost. Returns whether it is fine.
pub(super) fn check_at_most(
    problems: &mut Vec<Problem>,
    count_path: &str,
    count: usize,
    what: &str,
    of: usize,
    serves: &str,
) -> bool {
    if count > of {
        problems.push(Problem::new(
            count_path,
            format!(
                "{count} {what} for {of} {serves}: there can be at most one per {serves_one}",
                serves_one = serves.trim_end_matches('s')
            ),
        ));
        return false;
    }
    true
}

/// A problem at `path` if a coordinate's magnitude exceeds [`MAX_COORDINATE`].
pub(super) fn check_coordinate(problems: &mut Vec<Problem>, path: String, x: f64) -> bool {
    if x.abs() > MAX_COORDINATE {
        problems.push(Problem::new(
            path,
            format!(
                "coordinate {} is beyond ±{MAX_COORDINATE:e}: its squared distances would overflow; rescale the positions",
                crate::error::Compact(x)
            ),
        ));
        return false;
    }
    true
}
