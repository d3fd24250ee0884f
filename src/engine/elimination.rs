//! The hard Bellman backup of the classical solvers, with action elimination (MacQueen 1967;
//! Puterman 1994, §6.7.2).
//!
//! For any `V`, with `r = T(V) - V`, `U = max(max_s r, 0)` and `L = min(min_s r, 0)`, a
//! discount γ < 1 and sub-stochastic rows give the bounds
//!
//! $$V + \frac{L}{1-\gamma} \le V^* \le T(V) + \frac{\gamma U}{1-\gamma},$$
//!
//! hence `Q*(s,a) ≥ Q_V(s,a) + γL/(1-γ)` and `V*(s) ≤ T(V)(s) + γU/(1-γ)`. An action with
//!
//! $$Q_V(s,a) - T(V)(s) > \frac{\gamma (U - L)}{1-\gamma}$$
//!
//! is therefore not optimal at `s`, and can be dropped for good: the MDP without it has the
//! same `V*`, so the same bounds, applied to the reduced MDP, keep holding. What pays is a
//! state whose every other action goes at once: it is *settled* on its greedy action, and its
//! backup from then on is one row (of the policy matrix, when the caller has it). States
//! with a runner-up within the bound keep all their actions. Late in policy iteration almost
//! every state is settled.

use crate::engine::bellman::expected_value;
use crate::engine::max_nan;
use crate::engine::policy_matrix::{PolicyMatrix, PolicyRowsMut, NO_ROW};
use crate::model::compiled::{CompiledModel, RowsRef};
use rayon::prelude::*;

/// States per parallel task of [`ActiveRows::backup`].
const CHUNK_STATES: usize = 1024;

/// Relative slack on the elimination bound, far above the rounding of `Q_V` and `T(V)`.
const BOUND_SLACK: f64 = 1e-9;

/// Which states are settled on one action, and the runner-up gaps of the last backup that
/// may settle the others.
#[derive(Debug, Default)]
pub(crate) struct ActiveRows {
    /// State `s` keeps only its greedy row (all others proven non-optimal).
    settled: Vec<bool>,
    /// `min_{a ≠ σ(s)} Q_V(s,a) - T(V)(s)` of the last backup (0 when the greedy row `σ(s)`
    /// is not the minimiser, `∞` with one row).
    runner_up: Vec<f64>,
    /// `γ(U - L)/(1 - γ)` of the last backup, with slack (`∞` before the first, with γ = 1, or
    /// when elimination is off).
    bound: f64,
    /// The largest runner-up gap of an unsettled state in the last backup: nothing settles
    /// while `bound ≥ max_gap`.
    max_gap: f64,
    /// Rows dropped so far.
    eliminated: usize,
    /// Whether rows are dropped at all.
    enabled: bool,
}

/// What one [`ActiveRows::backup`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Backup {
    /// `‖T(V) - V‖_∞` over the rows in play (NaN when a value is).
    pub residual: f64,
    /// States whose greedy row changed.
    pub changed: usize,
}

/// Per-chunk results of a backup, merged in chunk order.
#[derive(Debug, Clone, Copy)]
struct ChunkStats {
    /// `min(min r, 0)`, `max(max r, 0)` and `max |r|` (NaN-propagating) of `r = T(V) - V`.
    low: f64,
    high: f64,
    worst: f64,
    /// `max |T(V)|`, the scale of the rounding slack.
    scale: f64,
    max_gap: f64,
    changed: usize,
    eliminated: usize,
    /// The change of the policy matrix's coarse norm from the rows rewritten.
    coarse_delta: f64,
}

impl ChunkStats {
    const EMPTY: Self = Self {
        low: 0.0,
        high: 0.0,
        worst: 0.0,
        scale: 0.0,
        max_gap: 0.0,
        changed: 0,
        eliminated: 0,
        coarse_delta: 0.0,
    };

    fn merge(self, o: Self) -> Self {
        Self {
            low: self.low.min(o.low),
            high: self.high.max(o.high),
            worst: max_nan(self.worst, o.worst),
            scale: self.scale.max(o.scale),
            max_gap: self.max_gap.max(o.max_gap),
            changed: self.changed + o.changed,
            eliminated: self.eliminated + o.eliminated,
            coarse_delta: self.coarse_delta + o.coarse_delta,
        }
    }
}

/// The slices of one chunk of states `lo..lo + out.len()`.
struct Chunk<'a> {
    lo: usize,
    out: &'a mut [f64],
    rows: &'a mut [u32],
    settled: &'a mut [bool],
    runner_up: &'a mut [f64],
    matrix: Option<PolicyRowsMut<'a>>,
}

impl ActiveRows {
    /// No state settled; `enabled = false` never settles one.
    #[cfg(test)]
    pub fn new(model: &CompiledModel, enabled: bool) -> Self {
        let mut active = Self::default();
        active.reset(model, enabled);
        active
    }

    /// Back to no state settled, for `model` (reusing the buffers).
    pub fn reset(&mut self, model: &CompiledModel, enabled: bool) {
        let n = model.num_states();
        self.settled.clear();
        self.settled.resize(n, false);
        self.runner_up.clear();
        self.runner_up.resize(n, 0.0);
        self.bound = f64::INFINITY;
        self.max_gap = 0.0;
        self.eliminated = 0;
        self.enabled = enabled && model.gamma() < 1.0;
    }

    /// Rows dropped so far.
    pub fn eliminated(&self) -> usize {
        self.eliminated
    }

    /// Whether state `s` is settled on one action.
    #[cfg(test)]
    fn is_settled(&self, s: usize) -> bool {
        self.settled[s]
    }

    /// `tv = T(v)`, `T(V)(s) = min_a Q_V(s,a)`, `Q_V(s,a) = c̄(s,a) + γ Σ_{s'} p(s'|s,a) V(s')`,
    /// over the rows in play, after settling the states whose runner-up the previous backup
    /// proved non-optimal. `policy` (the previous greedy rows, [`NO_ROW`] for none) is
    /// updated to the greedy rows; a state keeps its row unless another is better by more
    /// than a relative `1e-12`, and a settled state keeps it for good. Settled states read
    /// their row from `matrix` when that holds the deterministic policy `policy` (the one
    /// just evaluated), else from the model.
    pub fn backup(
        &mut self,
        model: &CompiledModel,
        matrix: Option<&mut PolicyMatrix>,
        v: &[f64],
        tv: &mut [f64],
        policy: &mut [u32],
        parallel: bool,
    ) -> Backup {
        assert_eq!(v.len(), model.num_states());
        self.backup_with::<false>(model, matrix, v, tv, policy, parallel)
    }

    /// [`backup`](Self::backup) of `V = 0`, where `Q_0(s,a) = c̄(s,a)` needs no transition
    /// entries (the first step of the solvers).
    pub fn backup_of_zero(
        &mut self,
        model: &CompiledModel,
        tv: &mut [f64],
        policy: &mut [u32],
        parallel: bool,
    ) -> Backup {
        self.backup_with::<true>(model, None, &[], tv, policy, parallel)
    }

    /// The backup of `v`, or of `V = 0` when `ZERO` (then `v` is not read).
    fn backup_with<const ZERO: bool>(
        &mut self,
        model: &CompiledModel,
        mut matrix: Option<&mut PolicyMatrix>,
        v: &[f64],
        tv: &mut [f64],
        policy: &mut [u32],
        parallel: bool,
    ) -> Backup {
        let n = model.num_states();
        assert!(tv.len() == n && policy.len() == n);
        let RowsRef {
            state_rows,
            row_entries,
            succ,
            prob,
            row_cost,
            ..
        } = model.rows_ref();
        let gamma = model.gamma();
        let bound = if self.bound < self.max_gap {
            self.bound
        } else {
            f64::INFINITY
        };
        let may_settle = bound.is_finite();
        // SAFETY: `CompiledModel::new` checks every successor index against the number of
        // states, which is the length of `v` (asserted by `backup`; `v` is not read when
        // `ZERO`).
        let at = |next: u32| unsafe { *v.get_unchecked(next as usize) };
        let q_of = |r: usize| {
            if ZERO {
                return row_cost[r];
            }
            let (k0, k1) = (row_entries[r] as usize, row_entries[r + 1] as usize);
            row_cost[r] + gamma * expected_value(&prob[k0..k1], &succ[k0..k1], at)
        };
        let v_at = |s: usize| if ZERO { 0.0 } else { v[s] };
        let kernel = |c: Chunk| -> ChunkStats {
            let Chunk {
                lo,
                out,
                rows,
                settled,
                runner_up,
                mut matrix,
            } = c;
            let mut st = ChunkStats::EMPTY;
            for i in 0..out.len() {
                let s = lo + i;
                let (r0, r1) = (state_rows[s] as usize, state_rows[s + 1] as usize);
                let row = &mut rows[i];
                if may_settle && !settled[i] && runner_up[i] > bound && *row != NO_ROW {
                    settled[i] = true;
                    st.eliminated += r1 - r0 - 1;
                }
                let m = if r0 == r1 {
                    *row = NO_ROW;
                    0.0
                } else if settled[i] {
                    let from_matrix = matrix.as_ref().filter(|_| !ZERO);
                    match from_matrix.and_then(|mx| mx.policy_value(s, *row, v)) {
                        Some(q) => q,
                        None => q_of(*row as usize),
                    }
                } else {
                    // the minimiser, the runner-up and the current row's Q
                    let (mut m, mut second, mut best) = (f64::INFINITY, f64::INFINITY, r0);
                    let mut current = f64::INFINITY;
                    // selects, not branches: which action wins is unpredictable (a NaN Q
                    // needs a NaN value, which the callers' finiteness checks catch)
                    for r in r0..r1 {
                        let q = q_of(r);
                        let (lower, upper) = if q < m { (q, m) } else { (m, q) };
                        best = if q < m { r } else { best };
                        second = if upper < second { upper } else { second };
                        m = lower;
                        current = if r as u32 == *row { q } else { current };
                    }
                    let keep = *row != NO_ROW && !(m < current - 1e-12 * (1.0 + current.abs()));
                    if !keep && *row != best as u32 {
                        st.changed += 1;
                        *row = best as u32;
                        // the new row's entries are in cache now: rewrite the policy matrix's row
                        if let Some(mx) = matrix.as_mut() {
                            let (k0, k1) =
                                (row_entries[best] as usize, row_entries[best + 1] as usize);
                            let (next, p) = (&succ[k0..k1], &prob[k0..k1]);
                            mx.replace(s, *row, next, p, row_cost[best], gamma);
                        }
                    }
                    let gap = if *row == best as u32 { second - m } else { 0.0 };
                    runner_up[i] = gap;
                    st.max_gap = if gap > st.max_gap { gap } else { st.max_gap };
                    m
                };
                out[i] = m;
                let r = m - v_at(s);
                st.low = if r < st.low { r } else { st.low };
                st.high = if r > st.high { r } else { st.high };
                // a NaN value makes the residual NaN
                st.worst = max_nan(st.worst, r.abs());
                st.scale = if m.abs() > st.scale {
                    m.abs()
                } else {
                    st.scale
                };
            }
            st.coarse_delta = matrix.map_or(0.0, |mx| mx.coarse_delta);
            st
        };
        // the matrix's chunks line up with the states' when it holds a policy of this model
        let mut views = match matrix.as_mut() {
            Some(mx) => mx.chunks_mut(CHUNK_STATES),
            None => Vec::new(),
        };
        if views.len() != n.div_ceil(CHUNK_STATES) {
            views.clear();
        }
        let mut views = views.into_iter();
        let chunks: Vec<Chunk> = tv
            .chunks_mut(CHUNK_STATES)
            .zip(policy.chunks_mut(CHUNK_STATES))
            .zip(self.settled.chunks_mut(CHUNK_STATES))
            .zip(self.runner_up.chunks_mut(CHUNK_STATES))
            .enumerate()
            .map(|(c, (((out, rows), settled), runner_up))| Chunk {
                lo: c * CHUNK_STATES,
                out,
                rows,
                settled,
                runner_up,
                matrix: views.next(),
            })
            .collect();
        let stats: Vec<ChunkStats> = if parallel && chunks.len() > 2 {
            chunks.into_par_iter().map(kernel).collect()
        } else {
            chunks.into_iter().map(kernel).collect()
        };
        let st = stats.into_iter().fold(ChunkStats::EMPTY, ChunkStats::merge);
        if let Some(mx) = matrix {
            mx.rows_replaced(st.coarse_delta);
        }
        self.eliminated += st.eliminated;
        self.max_gap = st.max_gap;
        self.bound = if self.enabled && st.worst.is_finite() {
            let bound = gamma * (st.high - st.low) / (1.0 - gamma);
            bound * (1.0 + BOUND_SLACK) + BOUND_SLACK * (1.0 + st.scale)
        } else {
            f64::INFINITY
        };
        Backup {
            residual: st.worst,
            changed: st.changed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hard::{solve_hard, HardMethod, HardSettings};
    use crate::models::random::{RandomModel, RandomModelSpec};
    use proptest::prelude::*;

    /// `Q_V(s,a)` of every row.
    fn q_values(model: &CompiledModel, v: &[f64]) -> Vec<f64> {
        (0..model.num_rows())
            .map(|r| {
                model.row_cost(r)
                    + model.gamma()
                        * model
                            .entries(r)
                            .map(|k| model.probability(k) * v[model.successor(k)])
                            .sum::<f64>()
            })
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        /// Value iteration through [`ActiveRows::backup`] from `V = 0` (far from `V*`, where
        /// the bounds are loose): every row a settled state dropped is strictly worse than its
        /// greedy row under `V*` (from an independent policy iteration without elimination),
        /// so no optimal action is ever lost; and the run ends at that `V*`.
        #[test]
        fn dropped_rows_are_not_optimal(
            states in 10usize..200,
            actions in 2usize..6,
            successors in 1usize..5,
            discount in prop_oneof![Just(0.5), Just(0.9), Just(0.99)],
            seed in any::<u64>(),
        ) {
            let model = RandomModel::new(RandomModelSpec {
                states, actions_per_state: actions, actions, successors_per_row: successors,
                terminal_states: 1, discount, distance_weight: 0.3, seed,
            });
            let model = CompiledModel::new(&model).unwrap();
            let exact = solve_hard(&model, &HardSettings {
                tolerance: 1e-13,
                action_elimination: false,
                ..Default::default()
            }).unwrap();
            let q_star = q_values(&model, &exact.evaluation.values);
            let n = model.num_states();
            let mut active = ActiveRows::new(&model, true);
            let (mut v, mut tv, mut policy) = (vec![0.0; n], vec![0.0; n], vec![NO_ROW; n]);
            let mut residual = f64::INFINITY;
            for _ in 0..20_000 {
                residual = active.backup(&model, None, &v, &mut tv, &mut policy, false).residual;
                std::mem::swap(&mut v, &mut tv);
                if residual <= 1e-11 {
                    break;
                }
            }
            prop_assert!(residual <= 1e-11);
            // one more backup applies the last, tight bound
            active.backup(&model, None, &v, &mut tv, &mut policy, false);
            let mut settled = 0;
            for s in (0..n).filter(|&s| active.is_settled(s)) {
                settled += 1;
                let kept = policy[s] as usize;
                let v_star = exact.evaluation.values[s];
                prop_assert!((q_star[kept] - v_star).abs() <= 1e-9 * (1.0 + v_star.abs()));
                for r in model.rows(s).filter(|&r| r != kept) {
                    prop_assert!(q_star[r] > q_star[kept], "state {s}: dropped an optimal row");
                }
            }
            let eliminated: usize = (0..n)
                .filter(|&s| active.is_settled(s))
                .map(|s| model.rows(s).len() - 1)
                .sum();
            prop_assert_eq!(active.eliminated(), eliminated);
            // and it is tight: at convergence every state with a clear runner-up is settled
            for s in (0..n).filter(|&s| !model.is_terminal(s)) {
                let best = model.rows(s).map(|r| q_star[r]).fold(f64::INFINITY, f64::min);
                let clear = model.rows(s).all(|r| q_star[r] == best || q_star[r] > best + 1e-6);
                let unique = model.rows(s).filter(|&r| q_star[r] == best).count() == 1;
                prop_assert!(active.is_settled(s) || !(clear && unique), "state {s} not settled");
            }
            prop_assert!(settled > 0);
            let scale = 1.0 + exact.evaluation.values.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            let d = v.iter().zip(&exact.evaluation.values).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            prop_assert!(d <= 1e-11 / (1.0 - discount) + 1e-12 * scale, "{d:e}");
        }
    }

    /// The backup of `V = 0` without transition entries is the backup of a zero vector.
    #[test]
    fn backup_of_zero_is_the_backup_of_zeros() {
        let random = RandomModel::new(RandomModelSpec {
            states: 3000,
            seed: 3,
            ..Default::default()
        });
        let model = CompiledModel::new(&random).unwrap();
        let n = model.num_states();
        let (mut a, mut b) = (ActiveRows::new(&model, true), ActiveRows::new(&model, true));
        let (mut tv_a, mut tv_b) = (vec![1.0; n], vec![2.0; n]);
        let (mut pa, mut pb) = (vec![NO_ROW; n], vec![NO_ROW; n]);
        let ra = a.backup_of_zero(&model, &mut tv_a, &mut pa, true);
        let rb = b.backup(&model, None, &vec![0.0; n], &mut tv_b, &mut pb, false);
        assert_eq!((ra, &tv_a, &pa), (rb, &tv_b, &pb));
        assert_eq!((a.bound, a.max_gap), (b.bound, b.max_gap));
        assert_eq!(a.runner_up, b.runner_up);
    }

    /// With γ = 1 (no bounds) and with elimination switched off nothing is dropped, and
    /// policy iteration with elimination drops most rows on a model of a few thousand states.
    #[test]
    fn elimination_only_where_it_is_sound_and_asked_for() {
        let spec = RandomModelSpec {
            states: 3000,
            seed: 5,
            ..Default::default()
        };
        let random = RandomModel::new(spec);
        let model = CompiledModel::new(&random).unwrap();
        let run = |action_elimination| {
            let settings = HardSettings {
                method: HardMethod::PolicyIteration,
                tolerance: 1e-10,
                action_elimination,
                ..Default::default()
            };
            solve_hard(&model, &settings).unwrap()
        };
        let (on, off) = (run(true), run(false));
        assert_eq!(off.eliminated_actions, 0);
        let non_optimal = model.num_rows() - (model.num_states() - 1);
        assert!(
            on.eliminated_actions > non_optimal / 2,
            "{} of {non_optimal}",
            on.eliminated_actions
        );
        assert_eq!(on.evaluation.policy, off.evaluation.policy);
        let random = RandomModel::new(RandomModelSpec {
            discount: 1.0,
            ..spec
        });
        let undiscounted = CompiledModel::new(&random).unwrap();
        let sol = solve_hard(&undiscounted, &HardSettings::default()).unwrap();
        assert_eq!(sol.eliminated_actions, 0);
    }
}
