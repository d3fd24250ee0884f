//! Why a soft fixed point has no finite value: the diagnosis attached to
//! [`Error::Divergence`](crate::Error::Divergence) so that its message sends the user to the
//! actual cause instead of always advising a larger β.
//!
//! Three causes are told apart, in this order:
//! - **overflow**: some cost is so large that `n · max|c|` leaves the range of doubles; no β
//!   helps, the costs must be rescaled;
//! - **a closed set of non-positive cost** (γ = 1): a non-empty set `S` of non-terminal states
//!   in which every state has an action `a` with expected cost `c̄(s, a) ≤ 0` whose successors
//!   all lie in `S`. Following those actions never terminates and never pays, and since every
//!   state reaches a terminal state some state of that loop has a second action, so the soft
//!   minimum drops by at least `(1/β) ln 2` per visit: the free energy runs away at **every**
//!   β. `S` is the greatest such set, found by pruning in time linear in the transitions;
//! - **entropy** (γ = 1, the rest): the path entropy of the relay cycles outweighs their
//!   cost below a critical β (docs/math.md §2), so a larger β gives a finite value.

use crate::error::DivergenceCause;
use crate::model::CompiledModel;

/// The cause of a runaway of the soft values of `model`.
pub(crate) fn divergence_cause(model: &CompiledModel) -> DivergenceCause {
    let n = model.num_states();
    let largest = (0..model.num_entries())
        .map(|k| model.cost(k).abs())
        .fold(0.0, f64::max);
    if !(largest * (n as f64 + 1.0) < f64::MAX / 16.0) {
        let k = (0..model.num_entries())
            .max_by(|&i, &j| model.cost(i).abs().total_cmp(&model.cost(j).abs()))
            .unwrap_or(0);
        let row = (0..model.num_rows())
            .find(|&r| model.entries(r).contains(&k))
            .unwrap_or(0);
        return DivergenceCause::Overflow {
            state: model.row_state(row),
            action: model.row_action(row),
            cost: model.cost(k),
        };
    }
    if model.gamma() == 1.0 {
        let states = closed_nonpositive_set(model);
        if !states.is_empty() {
            return DivergenceCause::NonPositiveCycle { states };
        }
    }
    DivergenceCause::Entropy
}

/// The greatest set `S` of non-terminal states such that every `s ∈ S` has a row with
/// `c̄ ≤ 0` whose successors (probability > 0) all lie in `S`, in increasing order.
///
/// Starts from all non-terminal states and removes a state once none of its rows qualifies;
/// each removal disqualifies the rows that enter it (a reverse index built once), so every entry is
/// looked at a bounded number of times.
fn closed_nonpositive_set(model: &CompiledModel) -> Vec<usize> {
    let n = model.num_states();
    let rows = model.num_rows();
    // every state of the set needs a row with c̄ ≤ 0: without one the set is empty (the
    // common case, positive costs, without the reverse index)
    if (0..rows).all(|r| model.row_cost(r) > 0.0) {
        return Vec::new();
    }
    let mut in_set: Vec<bool> = (0..n).map(|s| !model.is_terminal(s)).collect();
    let live = |k: usize| model.probability(k) > 0.0;
    // successors of each row outside the set; a row qualifies while it is 0 and c̄ ≤ 0
    let mut outside = vec![0usize; rows];
    // the rows entering each state, as one flat CSR array (`start[s]..start[s + 1]`)
    let mut start = vec![0usize; n + 1];
    for k in (0..model.num_entries()).filter(|&k| live(k)) {
        start[model.successor(k) + 1] += 1;
    }
    for s in 0..n {
        start[s + 1] += start[s];
    }
    let mut fill = start.clone();
    let mut entering = vec![0usize; start[n]];
    for (r, out) in outside.iter_mut().enumerate() {
        for k in model.entries(r).filter(|&k| live(k)) {
            let next = model.successor(k);
            entering[fill[next]] = r;
            fill[next] += 1;
            if !in_set[next] {
                *out += 1;
            }
        }
    }
    let qualifies = |r: usize, outside: &[usize]| outside[r] == 0 && model.row_cost(r) <= 0.0;
    let mut good: Vec<usize> = (0..n)
        .map(|s| model.rows(s).filter(|&r| qualifies(r, &outside)).count())
        .collect();
    let mut removed: Vec<usize> = (0..n).filter(|&s| in_set[s] && good[s] == 0).collect();
    for &s in &removed {
        in_set[s] = false;
    }
    while let Some(s) = removed.pop() {
        for &r in &entering[start[s]..start[s + 1]] {
            let was = qualifies(r, &outside);
            outside[r] += 1;
            let owner = model.row_state(r);
            if was && in_set[owner] {
                good[owner] -= 1;
                if good[owner] == 0 {
                    in_set[owner] = false;
                    removed.push(owner);
                }
            }
        }
    }
    (0..n).filter(|&s| in_set[s]).collect()
}
