//! The soft and hard Bellman backups over a [`CompiledModel`] (docs/math.md §2).
//!
//! One soft backup of a non-terminal state computes, for its rows,
//!
//! $$\Lambda(s,a) = \textstyle\sum_{s'} p\,[c + \tfrac{\gamma}{\beta}\log p + \gamma V(s')],\qquad
//! (TV)(s) = m - \frac{\gamma}{\beta}\log\sum_{a\in A(s)} e^{-\frac{\beta}{\gamma}(\Lambda(s,a) - m)},
//! \quad m = \min_a \Lambda(s,a),$$
//!
//! with the per-state minimum subtracted so that no exponent is positive. The Gibbs policy is
//! then `μ(a|s) = exp(-(β/γ)(Λ(s,a) - (TV)(s)))`, with `log μ` available exactly.

use crate::engine::policy_matrix::NO_ROW;
use crate::model::compiled::{CompiledModel, RowsRef};
use rayon::prelude::*;

/// States per parallel task; below two chunks the sweep runs on the calling thread.
const CHUNK_STATES: usize = 1024;
/// States per block of the soft backup: their `Λ` and exponentials stay in L1.
const BLOCK_STATES: usize = 64;

/// `γ` and `β` of a soft backup, with the two ratios it uses.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Temperature {
    pub gamma: f64,
    /// `γ/β`.
    pub gamma_over_beta: f64,
    /// `β/γ`.
    pub beta_over_gamma: f64,
}

impl Temperature {
    pub fn new(gamma: f64, beta: f64) -> Self {
        Self {
            gamma,
            gamma_over_beta: gamma / beta,
            beta_over_gamma: beta / gamma,
        }
    }
}

/// A raw pointer that may cross threads: each task writes a disjoint range.
#[derive(Clone, Copy)]
struct SharedMut(*mut f64);
// SAFETY: only used by `for_each_chunk`, whose tasks write disjoint index ranges.
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

impl SharedMut {
    /// Element `i` (a method, so closures capture the whole `Sync` wrapper).
    #[inline(always)]
    fn at(self, i: usize) -> *mut f64 {
        // SAFETY: callers stay within the buffer the pointer came from.
        unsafe { self.0.add(i) }
    }
}

/// Runs `kernel(lo, hi, states_out, rows_out, policy_out)` for chunks `lo..hi` of the states
/// `range`, where `state_out` belongs to the states of `range` and `row_out` (and
/// `policy_out`, if given) to their rows: `states_out` is the part of `state_out` of the
/// states `lo..hi`, `rows_out` the part of `row_out` of their rows. Returns the maximum of
/// the kernels' results. Runs in parallel over chunks when asked to and there are at least
/// two.
fn for_each_chunk<K>(
    model: &CompiledModel,
    range: std::ops::Range<usize>,
    state_out: &mut [f64],
    row_out: &mut [f64],
    policy_out: Option<&mut [f64]>,
    parallel: bool,
    kernel: K,
) -> f64
where
    K: Fn(usize, usize, &mut [f64], &mut [f64], Option<&mut [f64]>) -> f64 + Sync,
{
    let state_rows = model.rows_ref().state_rows;
    let (first, end) = (range.start, range.end);
    let row_base = state_rows[first] as usize;
    assert_eq!(state_out.len(), end - first);
    assert_eq!(row_out.len(), state_rows[end] as usize - row_base);
    let states = SharedMut(state_out.as_mut_ptr());
    let rows = SharedMut(row_out.as_mut_ptr());
    let policy = policy_out.map(|p| {
        assert_eq!(p.len(), row_out.len());
        SharedMut(p.as_mut_ptr())
    });
    let run = |chunk: usize| -> f64 {
        let lo = first + chunk * CHUNK_STATES;
        let hi = (lo + CHUNK_STATES).min(end);
        let (r0, r1) = (state_rows[lo] as usize, state_rows[hi] as usize);
        // SAFETY: states `lo..hi` and their rows `r0..r1` belong to this chunk only (rows are
        // numbered state by state), both lie within the buffers (lengths asserted above), and
        // both buffers outlive the call.
        let (out_states, out_rows, out_policy) = unsafe {
            (
                std::slice::from_raw_parts_mut(states.at(lo - first), hi - lo),
                std::slice::from_raw_parts_mut(rows.at(r0 - row_base), r1 - r0),
                policy.map(|p| std::slice::from_raw_parts_mut(p.at(r0 - row_base), r1 - r0)),
            )
        };
        kernel(lo, hi, out_states, out_rows, out_policy)
    };
    let chunks = (end - first).div_ceil(CHUNK_STATES);
    if parallel && chunks > 1 {
        (0..chunks)
            .into_par_iter()
            .map(run)
            .reduce(|| 0.0, f64::max)
    } else {
        (0..chunks).map(run).fold(0.0, f64::max)
    }
}

/// `Σ_k p_k V(s'_k)` over one row's entries, with `V(s')` read by `at` and the common width
/// of four unrolled.
#[inline(always)]
pub(crate) fn expected_value(prob: &[f64], succ: &[u32], at: impl Fn(u32) -> f64) -> f64 {
    match (prob, succ) {
        (&[p0, p1, p2, p3], &[s0, s1, s2, s3]) => {
            (p0 * at(s0) + p1 * at(s1)) + (p2 * at(s2) + p3 * at(s3))
        }
        _ => prob.iter().zip(succ).map(|(&p, &next)| p * at(next)).sum(),
    }
}

/// One soft (Jacobi) backup: `tv = T(v)`, `lambda = Λ(v)`. Returns `‖T(v) - v‖_∞`.
///
/// Works in blocks of [`BLOCK_STATES`] states: `Λ` of every row of the block in one pass
/// over its rows, then per state the minimum `m` and the shifted exponents
/// `-(β/γ)(Λ - m) ≤ 0`, then their exponentials by the branch-free [`exp_nonpositive`] and
/// the logs of the per-state sums by [`ln_at_least_one`] (loops the compiler vectorises),
/// and finally `T(v)(s) = m - (γ/β) log Σ`. Two chunks of states or more run in parallel
/// when `parallel` is set.
pub(crate) fn soft_backup(
    model: &CompiledModel,
    t: Temperature,
    v: &[f64],
    tv: &mut [f64],
    lambda: &mut [f64],
    parallel: bool,
) -> f64 {
    assert_eq!(tv.len(), model.num_states());
    let out = BackupOut {
        values: tv,
        lambda,
        policy: None,
    };
    soft_backup_states(model, t, v, 0..model.num_states(), out, parallel)
}

/// Where [`soft_backup_states`] writes: `T(v)` of the states of its range, `Λ(v)` of their
/// rows and, if given, the Gibbs policy `μ(a|s) = e^{-(β/γ)(Λ - m)} / Σ_a e^{-(β/γ)(Λ - m)}`
/// of their rows from the same exponentials (indexed from the range's first state and row).
pub(crate) struct BackupOut<'a> {
    pub values: &'a mut [f64],
    pub lambda: &'a mut [f64],
    pub policy: Option<&'a mut [f64]>,
}

/// [`soft_backup`] of the states `range` alone, into `out` (see [`BackupOut`]). Returns
/// `max |T(v) - v|` over them.
pub(crate) fn soft_backup_states(
    model: &CompiledModel,
    t: Temperature,
    v: &[f64],
    range: std::ops::Range<usize>,
    out: BackupOut,
    parallel: bool,
) -> f64 {
    let RowsRef {
        state_rows,
        row_entries,
        succ,
        prob,
        row_cost,
        row_plogp,
    } = model.rows_ref();
    assert_eq!(v.len(), model.num_states());
    // SAFETY: `CompiledModel::new` checks every successor index against the number of
    // states, which is the length of `v` (asserted above).
    let at = |next: u32| unsafe { *v.get_unchecked(next as usize) };
    let kernel = |lo: usize,
                  hi: usize,
                  out_v: &mut [f64],
                  out_lambda: &mut [f64],
                  mut out_policy: Option<&mut [f64]>|
     -> f64 {
        // local copies, so that the hot loops keep them in registers
        let (gamma, gob, bog) = (t.gamma, t.gamma_over_beta, t.beta_over_gamma);
        let (state_rows, row_entries, succ, prob) = (state_rows, row_entries, succ, prob);
        let (row_cost, row_plogp, v) = (row_cost, row_plogp, v);
        let base = state_rows[lo] as usize;
        let mut shifted = Vec::with_capacity(BLOCK_STATES * 8);
        let mut sums = Vec::with_capacity(BLOCK_STATES);
        let mut worst = 0.0f64;
        for b in (lo..hi).step_by(BLOCK_STATES) {
            let be = (b + BLOCK_STATES).min(hi);
            // Λ of every row of the block, in one pass over its rows
            let (rb0, rb1) = (state_rows[b] as usize, state_rows[be] as usize);
            let rows = out_lambda[rb0 - base..rb1 - base]
                .iter_mut()
                .zip(&row_cost[rb0..rb1])
                .zip(&row_plogp[rb0..rb1])
                .zip(row_entries[rb0..=rb1].windows(2));
            for (((q, &cost), &plogp), ends) in rows {
                let (k0, k1) = (ends[0] as usize, ends[1] as usize);
                *q = cost + gob * plogp + gamma * expected_value(&prob[k0..k1], &succ[k0..k1], at);
            }
            // per state: the minimum m (kept in `out_v` until the end of the block) and the
            // shifted exponents of its rows
            shifted.clear();
            for s in b..be {
                let q =
                    &out_lambda[state_rows[s] as usize - base..state_rows[s + 1] as usize - base];
                // a comparison, not `min`: a NaN Λ stays in the shifted exponents and
                // poisons the state's sum below
                let m = q
                    .iter()
                    .fold(f64::INFINITY, |m, &x| if x < m { x } else { m });
                out_v[s - lo] = m;
                shifted.extend(q.iter().map(|&x| -bog * (x - m)));
            }
            debug_assert_eq!(shifted.len(), rb1 - rb0);
            exp_in_place(&mut shifted);
            // V = m - (γ/β) log Σ_a exp(-(β/γ)(Λ - m)); terminal states (no rows) stay at 0
            sums.clear();
            sums.extend((b..be).map(|s| {
                let rows = state_rows[s] as usize - rb0..state_rows[s + 1] as usize - rb0;
                // a terminal state has no rows: its sum is replaced by 1, whose log is 0
                // (a comparison, not `max`, so that a NaN sum stays NaN)
                if rows.is_empty() {
                    1.0
                } else {
                    shifted[rows].iter().sum::<f64>()
                }
            }));
            if let Some(policy) = out_policy.as_deref_mut() {
                for (s, &z) in (b..be).zip(&sums) {
                    let rows = state_rows[s] as usize - rb0..state_rows[s + 1] as usize - rb0;
                    let inv = 1.0 / z;
                    let out = &mut policy[rb0 - base + rows.start..rb0 - base + rows.end];
                    for (mu, &e) in out.iter_mut().zip(&shifted[rows]) {
                        *mu = e * inv;
                    }
                }
            }
            ln_in_place(&mut sums);
            for (s, log_z) in (b..be).zip(&sums) {
                let value = if state_rows[s] == state_rows[s + 1] {
                    0.0
                } else {
                    out_v[s - lo] - gob * log_z
                };
                out_v[s - lo] = value;
                worst = worst.max((value - v[s]).abs());
            }
        }
        worst
    };
    let BackupOut {
        values,
        lambda,
        policy,
    } = out;
    for_each_chunk(model, range, values, lambda, policy, parallel, kernel)
}

/// The soft backup of state `s` alone (the same arithmetic as [`soft_backup`]): writes
/// `Λ(s,a)` of its rows into `lambda` (indexed by row) and returns `T(v)(s)` (0 at a terminal
/// state).
pub(crate) fn soft_backup_state(
    model: &CompiledModel,
    t: Temperature,
    v: &[f64],
    s: usize,
    lambda: &mut [f64],
) -> f64 {
    let rows = model.rows_ref();
    let range = rows.rows(s);
    if range.is_empty() {
        return 0.0;
    }
    let mut m = f64::INFINITY;
    for r in range.clone() {
        let k = rows.entries(r);
        let q = rows.row_cost[r]
            + t.gamma_over_beta * rows.row_plogp[r]
            + t.gamma
                * expected_value(&rows.prob[k.clone()], &rows.succ[k], |next| {
                    v[next as usize]
                });
        lambda[r] = q;
        // a comparison, not `min`, as in `soft_backup`
        m = if q < m { q } else { m };
    }
    let z: f64 = lambda[range]
        .iter()
        .map(|&q| exp_nonpositive(-t.beta_over_gamma * (q - m)))
        .sum();
    m - t.gamma_over_beta * ln_at_least_one(z)
}

/// `xs[i] ← e^{xs[i]}` for arguments `≤ 0` by [`exp_nonpositive`], with AVX2 when the CPU
/// has it (four lanes instead of SSE2's two).
pub(crate) fn exp_in_place(xs: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { avx2::exp_in_place(xs) };
    }
    xs.iter_mut().for_each(|x| *x = exp_nonpositive(*x));
}

/// `zs[i] ← ln zs[i]` for arguments `≥ 1` by [`ln_at_least_one`], with AVX2 when the CPU
/// has it.
pub(crate) fn ln_in_place(zs: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { avx2::ln_in_place(zs) };
    }
    zs.iter_mut().for_each(|z| *z = ln_at_least_one(*z));
}

/// The same loops compiled for AVX2.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    /// See [`super::exp_in_place`]. Safety: the CPU must support AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn exp_in_place(xs: &mut [f64]) {
        xs.iter_mut().for_each(|x| *x = super::exp_nonpositive(*x));
    }

    /// See [`super::ln_in_place`]. Safety: the CPU must support AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn ln_in_place(zs: &mut [f64]) {
        zs.iter_mut().for_each(|z| *z = super::ln_at_least_one(*z));
    }
}

/// `1.5 · 2^52`: adding it to a float of magnitude below `2^51` rounds it to an integer, kept
/// in the low mantissa bits.
const SHIFTER: f64 = 6_755_399_441_055_744.0;
/// `ln 2` with the low 20 mantissa bits zero (fdlibm's `ln2_hi`, `0x3fe62e42fee00000`):
/// `n · LN2_HI` is exact for `|n| < 2^20`.
const LN2_HI: f64 = 6.931_471_803_691_238e-1;
/// `ln 2 - LN2_HI` (`0x3dea39ef35793c76`).
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;

/// `ln z` for `z ≥ 1` (the partition sums of the soft backup; NaN and ∞ give NaN),
/// branch-free so that loops over it vectorise.
///
/// `z = 2^e f` with `f ∈ [√½, √2)`, then `ln f = 2 atanh(u) = 2 Σ_{k=0}^{10} u^{2k+1}/(2k+1)`,
/// `u = (f - 1)/(f + 1)`, `|u| ≤ 0.1716` (truncation below 1e-18 relative), and
/// `ln z = e ln 2 + ln f`. Relative error below 5e-16 (see the tests).
#[inline(always)]
fn ln_at_least_one(z: f64) -> f64 {
    const MANTISSA: u64 = (1 << 52) - 1;
    // `2/(2k+1)` for k = 1..=10
    const C: [f64; 10] = [
        2.0 / 3.0,
        2.0 / 5.0,
        2.0 / 7.0,
        2.0 / 9.0,
        2.0 / 11.0,
        2.0 / 13.0,
        2.0 / 15.0,
        2.0 / 17.0,
        2.0 / 19.0,
        2.0 / 21.0,
    ];
    let bits = z.to_bits();
    // the biased exponent as a float, through the mantissa of SHIFTER
    let biased = f64::from_bits((bits >> 52) | SHIFTER.to_bits()) - SHIFTER;
    let f = f64::from_bits((bits & MANTISSA) | 1.0f64.to_bits());
    let big = f > std::f64::consts::SQRT_2;
    let (f, e) = if big {
        (0.5 * f, biased - 1022.0)
    } else {
        (f, biased - 1023.0)
    };
    let u = (f - 1.0) / (f + 1.0);
    let u2 = u * u;
    let mut p = C[9];
    for &c in C[..9].iter().rev() {
        p = p * u2 + c;
    }
    let ln_f = 2.0 * u + u * u2 * p;
    // `0 · z` is NaN for NaN and ∞ and 0 otherwise
    e * LN2_HI + (e * LN2_LO + ln_f) + 0.0 * z
}

/// `e^x` for `x ≤ 0` (and NaN), branch-free so that loops over it vectorise.
///
/// Cody–Waite reduction `x = n ln 2 + r`, `n = round(x / ln 2)`, `|r| ≤ ln 2 / 2`, with `ln 2`
/// split in a part exact under multiplication by `n` and a remainder; then
/// `e^r ≈ Σ_{k=0}^{13} r^k / k!` (truncation below 5e-18 relative; evaluated by Estrin's
/// scheme) and `e^x = e^r · 2^{n₁} · 2^{n₂}`, `n₁ + n₂ = n`. Arguments below
/// [`EXP_FLUSH`] (where `e^x` is within 1.2e-308 of the smallest normal double) give exactly
/// 0: every use adds the result to, or divides it by, a sum `≥ 1`, which such a term cannot
/// change, and computing it would take the CPU's slow subnormal path (a microcode assist of
/// about a hundred cycles per value, which dominated the backup of one-hop clustering at
/// large β, where most exponents are far below -708). NaN gives NaN. Relative error below
/// 5e-16 for `x ≥ EXP_FLUSH` (see the tests).
#[inline(always)]
fn exp_nonpositive(x: f64) -> f64 {
    const LOG2_E: f64 = std::f64::consts::LOG2_E;
    // `1/k!` for k = 0..=13
    const C: [f64; 14] = [
        1.0,
        1.0,
        1.0 / 2.0,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5040.0,
        1.0 / 40320.0,
        1.0 / 362_880.0,
        1.0 / 3_628_800.0,
        1.0 / 39_916_800.0,
        1.0 / 479_001_600.0,
        1.0 / 6_227_020_800.0,
    ];
    // a comparison keeps NaN (false for it); the flushed arguments compute e^0 and are
    // replaced by 0 below, so that no step of the arithmetic leaves the normal range
    let flushed = x < EXP_FLUSH;
    let x = if flushed { 0.0 } else { x };
    let t = x * LOG2_E + SHIFTER;
    let n = t - SHIFTER;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    // Estrin's scheme: a dependency chain of 5 multiply-adds instead of Horner's 13
    let (r2, pair) = (r * r, |k: usize| C[k] + C[k + 1] * r);
    let r4 = r2 * r2;
    let low = (pair(0) + pair(2) * r2) + (pair(4) + pair(6) * r2) * r4;
    let high = (pair(8) + pair(10) * r2) + pair(12) * r4;
    let p = low + high * (r4 * r4);
    // n in [-1077, 0] from the mantissa of t; split it into two halves ≥ -539
    let n_all = t.to_bits().wrapping_sub(SHIFTER.to_bits());
    let n1 = (n * 0.5 + SHIFTER)
        .to_bits()
        .wrapping_sub(SHIFTER.to_bits());
    let n2 = n_all.wrapping_sub(n1);
    let scale = |k: u64| f64::from_bits(k.wrapping_add(1023) << 52);
    let value = p * scale(n1) * scale(n2);
    if flushed {
        0.0
    } else {
        value
    }
}

/// Below this argument [`exp_nonpositive`] returns 0 (`e^{-708} ≈ 3.3e-308`, the smallest
/// normal double being 2.2e-308).
const EXP_FLUSH: f64 = -708.0;

/// `μ(a|s) = e^{-(β/γ)(Λ(s,a) - V(s))}` for every row, with `V = T(v)` from the same backup
/// (`V(s) ≤ min_a Λ(s,a)`, so every exponent is `≤ 0`: the vectorised [`exp_in_place`]).
pub(crate) fn gibbs_policy(
    model: &CompiledModel,
    t: Temperature,
    lambda: &[f64],
    tv: &[f64],
    policy: &mut [f64],
) {
    gibbs_log_policy(model, t, lambda, tv, policy);
    exp_in_place(policy);
}

/// `log μ(a|s) = -(β/γ)(Λ(s,a) - V(s))` for every row, with `V = T(v)` from the same backup.
pub(crate) fn gibbs_log_policy(
    model: &CompiledModel,
    t: Temperature,
    lambda: &[f64],
    tv: &[f64],
    log_policy: &mut [f64],
) {
    for (s, &value) in tv.iter().enumerate().take(model.num_states()) {
        for r in model.rows(s) {
            log_policy[r] = -t.beta_over_gamma * (lambda[r] - value);
        }
    }
}

/// The arg-min row of each non-terminal state ([`NO_ROW`] for terminal states); ties go to
/// the first admissible action.
pub(crate) fn argmin_rows(model: &CompiledModel, q: &[f64]) -> Vec<u32> {
    (0..model.num_states())
        .map(|s| {
            model.rows(s).fold(NO_ROW, |best, r| {
                if best == NO_ROW || q[r] < q[best as usize] {
                    r as u32
                } else {
                    best
                }
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::{exp_in_place, exp_nonpositive, ln_at_least_one, ln_in_place};

    /// `exp_nonpositive` against `f64::exp` on a dense grid of [-745, 0] and at the edges:
    /// relative error at most 5e-16 (about 2 ulp) down to the flush threshold -708, exactly
    /// 0 below it (where `e^x` is below `e^{-708}` ≈ 3.3e-308).
    #[test]
    fn fast_exp_matches_libm() {
        let steps = 2_000_000;
        let mut worst = 0.0f64;
        let edges = [
            0.0,
            -0.0,
            -1e-300,
            -1e-17,
            -0.5 * std::f64::consts::LN_2,
            -708.3,
            -708.4,
            -744.4,
            -745.0,
        ];
        let grid = (0..=steps).map(|i| -745.0 * i as f64 / steps as f64);
        for x in grid.chain(edges) {
            let (fast, exact) = (exp_nonpositive(x), x.exp());
            if x >= -708.0 {
                worst = worst.max((fast - exact).abs() / exact);
            } else {
                assert_eq!(fast, 0.0, "x = {x}");
                assert!(exact <= (-708.0f64).exp(), "x = {x}: e^x = {exact}");
            }
        }
        assert!(worst <= 5e-16, "largest relative error {worst:e}");
        assert_eq!(exp_nonpositive(-746.0), 0.0);
        assert_eq!(exp_nonpositive(-1e6), 0.0);
        assert_eq!(exp_nonpositive(f64::NEG_INFINITY), 0.0);
        assert!(exp_nonpositive(f64::NAN).is_nan());
        assert_eq!(exp_nonpositive(0.0), 1.0);
    }

    /// `ln_at_least_one` against `f64::ln` on [1, 2^40] and at the edges: relative error at most
    /// 5e-16 (about 2 ulp).
    #[test]
    fn fast_ln_matches_libm() {
        let mut worst = 0.0f64;
        let near_one = (0..100_000).map(|i| 1.0 + i as f64 * f64::EPSILON);
        let wide = (0..1_000_000).map(|i| (i as f64 * 40.0 * std::f64::consts::LN_2 / 1e6).exp());
        let edges = [1.0, std::f64::consts::SQRT_2, 2.0, 4.0, 1e300, f64::MAX];
        for z in near_one.chain(wide).chain(edges) {
            let (fast, exact) = (ln_at_least_one(z), z.ln());
            if exact == 0.0 {
                assert_eq!(fast, 0.0);
            } else {
                worst = worst.max((fast - exact).abs() / exact);
            }
        }
        assert!(worst <= 5e-16, "largest relative error {worst:e}");
        assert!(ln_at_least_one(f64::NAN).is_nan());
        assert!(ln_at_least_one(f64::INFINITY).is_nan());
    }

    /// The dispatched (possibly AVX2) loops give the scalar functions' results bit for bit.
    #[test]
    fn vector_loops_match_scalar() {
        let xs: Vec<f64> = (0..1001).map(|i| -0.7453 * i as f64).collect();
        let mut ys = xs.clone();
        exp_in_place(&mut ys);
        assert!(xs.iter().zip(&ys).all(|(&x, &y)| y == exp_nonpositive(x)));
        let zs: Vec<f64> = (0..1001).map(|i| 1.0 + 0.37 * i as f64).collect();
        let mut ls = zs.clone();
        ln_in_place(&mut ls);
        assert!(zs.iter().zip(&ls).all(|(&z, &l)| l == ln_at_least_one(z)));
    }
}
