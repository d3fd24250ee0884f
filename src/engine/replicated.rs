//! Parallel Jacobi sweeps `y = f(x)` whose rows read the iterate `x` at random, with a copy of
//! `x` per thread.
//!
//! A sweep `y(s) = c(s) + Σ_j M(s,j) x(j)` over a random sparse `M` gathers `x` at random.
//! When the threads share one `x` that the previous sweep wrote, half of the cache lines a
//! thread gathers were last written by another core and sit modified in that core's cache:
//! each such read is a cross-core transfer. With `x` of 10⁵ states (800 kB, which fits in
//! one core's L2) a two-thread sweep took 0.30 ms where the same sweep of a vector that
//! nobody writes took 0.155 ms, and a serial one 0.58 ms (in one process, on the two-core
//! benchmark machine). Here every thread instead keeps its own full copy `x_t` and refreshes
//! it at the start of each sweep from the previous output, a sequential pass that the
//! prefetchers stream, so that the random reads hit lines the thread wrote itself.
//!
//! The states are cut into chunks; thread `t` of `T` takes the consecutive chunks
//! `⌊tC/T⌋..⌊(t+1)C/T⌋` of the `C` chunks, always the same ones, and the per-chunk results
//! come back in chunk order, so that what a caller folds from them does not depend on the
//! number of threads.

use std::sync::{Mutex, PoisonError};

/// Per-thread copies of the iterate and the outputs of the last two sweeps.
#[derive(Debug, Default)]
pub(crate) struct ReplicatedSweeps {
    /// `x_t`, one per thread (one when serial).
    copies: Vec<Mutex<Vec<f64>>>,
    /// The outputs of the last two sweeps: a sweep reads `outputs[last]` whole (through the
    /// refresh) while it writes the other.
    outputs: [Vec<f64>; 2],
    /// Which output the last sweep wrote.
    last: usize,
}

impl ReplicatedSweeps {
    /// Swaps the output of the last sweep into `x` (whose buffer takes its place, to be
    /// overwritten by a later sweep).
    pub fn take_last_output(&mut self, x: &mut Vec<f64>) {
        std::mem::swap(x, &mut self.outputs[self.last]);
    }

    /// One sweep over `n` states in chunks of `chunk`: every thread first sets its copy by
    /// `refresh(last_output, copy)`, then runs `kernel(lo, copy, out)` on each of its chunks
    /// (`out` the states `lo..lo + out.len()` of the new output). On all rayon threads when
    /// `parallel` is set, there are several, and each gets a chunk; else on the calling thread
    /// with one copy. Returns the kernel's results in chunk order.
    pub fn sweep<R, F, K>(
        &mut self,
        n: usize,
        chunk: usize,
        parallel: bool,
        refresh: F,
        kernel: K,
    ) -> Vec<R>
    where
        R: Send,
        F: Fn(&[f64], &mut [f64]) + Sync,
        K: Fn(usize, &[f64], &mut [f64]) -> R + Sync,
    {
        let chunks = n.div_ceil(chunk);
        let threads = if parallel {
            rayon::current_num_threads().min(chunks).max(1)
        } else {
            1
        };
        self.copies.resize_with(threads, Mutex::default);
        for copy in &mut self.copies {
            let copy = copy.get_mut().unwrap_or_else(PoisonError::into_inner);
            copy.resize(n, 0.0);
        }
        for out in &mut self.outputs {
            out.resize(n, 0.0);
        }
        let [first, second] = &mut self.outputs;
        let (last, next) = if self.last == 0 {
            (&*first, second)
        } else {
            (&*second, first)
        };
        // thread t's states: chunks ⌊tC/T⌋..⌊(t+1)C/T⌋
        let start = |t: usize| (t * chunks / threads * chunk).min(n);
        let mut parts = Vec::with_capacity(threads);
        let mut rest = &mut next[..];
        for t in 0..threads {
            let (part, tail) = rest.split_at_mut(start(t + 1) - start(t));
            parts.push(Mutex::new(part));
            rest = tail;
        }
        let run = |t: usize| -> Vec<R> {
            let mut copy = self.copies[t]
                .lock()
                .unwrap_or_else(PoisonError::into_inner);
            refresh(last, &mut copy);
            let mut part = parts[t].lock().unwrap_or_else(PoisonError::into_inner);
            part.chunks_mut(chunk)
                .enumerate()
                .map(|(i, out)| kernel(start(t) + i * chunk, &copy, out))
                .collect()
        };
        let results: Vec<Vec<R>> = if threads > 1 {
            // the pool has `current_num_threads() ≥ threads` threads; any beyond have no part
            rayon::broadcast(|ctx| match ctx.index() {
                t if t < threads => run(t),
                _ => Vec::new(),
            })
        } else {
            vec![run(0)]
        };
        self.last = 1 - self.last;
        results.into_iter().flatten().collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `y(s) = 1 + x((7s + 3) mod n) / 2`, refreshed as `x = y_last + 1`, by any number of
    /// threads: the same as the serial sweep, with the chunk results in order.
    #[test]
    fn parallel_sweeps_match_serial_ones_chunk_by_chunk() {
        let n = 10_000;
        let run = |parallel: bool| {
            let mut sweeps = ReplicatedSweeps::default();
            let mut sums = Vec::new();
            for it in 0..4 {
                let refresh = |last: &[f64], copy: &mut [f64]| {
                    for (c, &l) in copy.iter_mut().zip(last) {
                        *c = if it == 0 { 0.5 } else { l + 1.0 };
                    }
                };
                let kernel = |lo: usize, x: &[f64], out: &mut [f64]| {
                    for (i, y) in out.iter_mut().enumerate() {
                        *y = 1.0 + 0.5 * x[(7 * (lo + i) + 3) % n];
                    }
                    (lo, out.iter().sum::<f64>())
                };
                sums.push(sweeps.sweep(n, 1000, parallel, refresh, kernel));
            }
            let mut y = Vec::new();
            sweeps.take_last_output(&mut y);
            (sums, y)
        };
        let (serial, y) = run(false);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build();
        let (parallel, y_par) = pool.expect("a thread pool").install(|| run(true));
        assert_eq!(serial, parallel);
        assert_eq!(y, y_par);
        let starts: Vec<usize> = serial[0].iter().map(|&(lo, _)| lo).collect();
        assert_eq!(starts, (0..10).map(|c| c * 1000).collect::<Vec<_>>());
        // after four sweeps from 0.5: y = 1 + (y + 1)/2 three times from 1.25
        let expected = (0..3).fold(1.25, |y, _| 1.0 + 0.5 * (y + 1.0));
        assert!(y.iter().all(|&v| v == expected));
    }
}
