//! proptest strategies shared by the property tests.

use std::ops::Range;

use parasdm::models::random::RandomModelSpec;
use proptest::prelude::*;

/// Random sparse models: `states` states (one terminal per ten, at least one),
/// `actions_per_state` admissible actions per state out of one more, `successors` successors per row, a discount
/// drawn from `discounts`, distance weight 0.3, any seed.
pub fn random_spec(
    states: Range<usize>,
    actions_per_state: Range<usize>,
    successors: Range<usize>,
    discounts: &[f64],
) -> impl Strategy<Value = RandomModelSpec> {
    (
        states,
        actions_per_state,
        successors,
        proptest::sample::select(discounts.to_vec()),
        any::<u64>(),
    )
        .prop_map(|(states, k, m, discount, seed)| RandomModelSpec {
            states,
            actions_per_state: k,
            actions: k + 1,
            successors_per_row: m,
            terminal_states: 1 + states / 10,
            discount,
            distance_weight: 0.3,
            seed,
        })
}
