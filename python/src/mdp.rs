//! `parasdm._native.ArrayMdp`: a tabular MDP given by arrays in the state–action-pair form of
//! QuantEcon's `DiscreteDP` (rows `(s, a)` grouped by state, `p(·|s,a)` as CSR rows, a
//! reward per row), solved by parasdm's hard and soft solvers.
//!
//! parasdm minimises costs: the model's cost is `c(s, a, s') = -R(s, a)` and every value is
//! handed back with its sign flipped, `v = -V`. The rewards are the model's parameters (one
//! block of `max actions` components per state, `θ_s[a] = R(s, a)`), so the adjoint gradient
//! of the free energy is the gradient with respect to the rewards.
//!
//! Compiling the arrays into the engine's sparse form costs about as much as one policy
//! iteration solve, so the compiled model is kept: a resident thread owns the arrays and the
//! solvers compiled from them (a hard solver compiled by the constructor, a soft one by the
//! first soft solve) and serves the solves one at a time. A call made while the resident
//! solvers are busy with another thread's call compiles its own and solves on its thread.

use numpy::{PyArray1, PyReadonlyArray1};
use parasdm::hard::HardMethod;
use parasdm::soft::Method;
use parasdm::{
    CompiledModel, CostGradient, HardSettings, HardSolver, ParaSdm, Parameters, SoftSettings,
    SoftSolver,
};
use pyo3::prelude::*;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::Arc;
use std::time::Instant;

use crate::errors::{detached, Failure};

/// The arrays of the model (owned, so that the solves run without the GIL).
#[derive(Debug, Clone)]
struct Arrays {
    states: usize,
    actions: usize,
    discount: f64,
    /// Rows of state `s`: `state_rows[s]..state_rows[s + 1]`.
    state_rows: Vec<usize>,
    /// The action of each row.
    row_action: Vec<usize>,
    /// The reward of each row.
    reward: Vec<f64>,
    /// CSR of `p(s'|s,a)`: row `r`'s entries are `indptr[r]..indptr[r + 1]`.
    indptr: Vec<usize>,
    indices: Vec<usize>,
    data: Vec<f64>,
    /// `ρ_s` of the free energy `𝒱 = Σ_s ρ_s V(s)`.
    weights: Vec<f64>,
    /// `-e_a`, the cost gradient `∂c(s, a, ·)/∂θ_s`, for every action `a` (`actions²` values).
    unit_rows: Vec<f64>,
}

impl Arrays {
    fn row(&self, s: usize, a: usize) -> Option<usize> {
        (self.state_rows[s]..self.state_rows[s + 1]).find(|&r| self.row_action[r] == a)
    }
}

impl ParaSdm for Arrays {
    fn num_states(&self) -> usize {
        self.states
    }
    fn num_actions(&self) -> usize {
        self.actions
    }
    fn discount(&self) -> f64 {
        self.discount
    }
    fn is_terminal(&self, _: usize) -> bool {
        false
    }
    fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
        out.extend_from_slice(&self.row_action[self.state_rows[s]..self.state_rows[s + 1]]);
    }
    fn transitions(&self, s: usize, a: usize, _: &Parameters, out: &mut Vec<(usize, f64)>) {
        if let Some(r) = self.row(s, a) {
            let entries = self.indptr[r]..self.indptr[r + 1];
            out.extend(
                self.indices[entries.clone()]
                    .iter()
                    .copied()
                    .zip(self.data[entries].iter().copied()),
            );
        }
    }
    fn parameters(&self) -> Parameters {
        let mut p = Parameters::new(self.states, self.actions, self.actions, 0);
        for s in 0..self.states {
            for r in self.state_rows[s]..self.state_rows[s + 1] {
                p.zeta_mut(s)[self.row_action[r]] = self.reward[r];
            }
        }
        p
    }
    fn cost(&self, s: usize, a: usize, _: usize, params: &Parameters) -> f64 {
        -params.zeta(s)[a]
    }
    fn cost_gradient(&self, s: usize, a: usize, _: usize, _: &Parameters, grad: &mut CostGradient) {
        grad.add_zeta(s, &self.unit_rows[a * self.actions..(a + 1) * self.actions]);
    }
    fn state_weight(&self, s: usize) -> f64 {
        self.weights[s]
    }
}

/// Checks that `name` has `len` entries.
fn check_len(name: &str, got: usize, len: usize) -> Result<(), Failure> {
    if got == len {
        Ok(())
    } else {
        Err(Failure::Usage(format!(
            "`{name}` has {got} entries, expected {len}"
        )))
    }
}

/// A tabular MDP in state–action-pair form (rewards maximised, discount `discount`).
#[pyclass(module = "parasdm._native", frozen)]
pub struct ArrayMdp {
    arrays: Arc<Arrays>,
    /// The resident thread's queue (see the module docs).
    resident: Sender<Request>,
    /// Whether the resident thread is serving a call.
    busy: AtomicBool,
    /// How many times the arrays were compiled (shared with the resident thread).
    compilations: Arc<AtomicUsize>,
    /// Seconds the constructor spent compiling the arrays.
    compile_seconds: f64,
}

/// What a hard solve hands back: `v`, `sigma`, iterations, residual, and the seconds spent
/// compiling the model (0 with the kept one) and solving it.
type HardOutcome = (Vec<f64>, Vec<i64>, usize, f64, (f64, f64));
/// What a soft solve hands back: `v`, the row policy, `sigma`, the gradient, iterations,
/// residual.
type SoftOutcome = (Vec<f64>, Vec<f64>, Vec<i64>, Vec<f64>, usize, f64);

/// A numpy vector of values.
type Vector<'py> = Bound<'py, PyArray1<f64>>;
/// A numpy vector of indices.
type Indices<'py> = Bound<'py, PyArray1<i64>>;

/// [`HardOutcome`] as numpy arrays.
type HardReturn<'py> = (Vector<'py>, Indices<'py>, usize, f64, (f64, f64));
/// [`SoftOutcome`] as numpy arrays.
type SoftReturn<'py> = (
    Vector<'py>,
    Vector<'py>,
    Indices<'py>,
    Vector<'py>,
    usize,
    f64,
);

fn sigma(policy: &[Option<usize>]) -> Vec<i64> {
    policy.iter().map(|a| a.map_or(-1, |a| a as i64)).collect()
}

/// A solve for the resident thread, with the channel of its answer.
enum Request {
    Hard {
        settings: HardSettings,
        /// Values (the engine's sign) to start from; `None`: from `V = 0`.
        warm: Option<Vec<f64>>,
        answer: Sender<Result<HardOutcome, Failure>>,
    },
    Soft {
        beta: f64,
        settings: SoftSettings,
        answer: Sender<Result<SoftOutcome, Failure>>,
    },
}

/// The arrays compiled once more (counted in `compilations`).
fn compile<'a>(
    arrays: &'a Arrays,
    compilations: &AtomicUsize,
) -> Result<CompiledModel<'a>, Failure> {
    compilations.fetch_add(1, Ordering::Relaxed);
    Ok(CompiledModel::new(arrays)?)
}

/// The hard solve of `solver` under `settings`, from `warm` or from `V = 0`.
fn hard_outcome(
    solver: &mut HardSolver<'_>,
    settings: HardSettings,
    warm: Option<&[f64]>,
) -> Result<HardOutcome, Failure> {
    let start = Instant::now();
    solver.set_settings(settings)?;
    match warm {
        Some(values) => solver.set_warm_start(values)?,
        None => solver.clear_warm_start(),
    }
    let solution = solver.solve()?;
    let v = solution.evaluation.values.iter().map(|x| -x).collect();
    let policy = sigma(&solution.evaluation.policy);
    let seconds = (0.0, start.elapsed().as_secs_f64());
    Ok((v, policy, solution.iterations, solution.residual, seconds))
}

/// The soft solve of `solver` from `V = 0`, with the gradient and the hard policy of its
/// fixed point.
fn soft_outcome(solver: &mut SoftSolver<'_>) -> Result<SoftOutcome, Failure> {
    solver.clear_warm_start();
    let point = solver.solve()?.fixed_point.clone();
    // 𝒱 is a cost; the rewards' free energy is -𝒱, and ∂c/∂R = -1 is in the model
    let gradient = solver.gradient()?.iter().map(|g| -g).collect();
    let hard = solver.hard_evaluation()?;
    let v = point.values.iter().map(|x| -x).collect();
    Ok((
        v,
        point.policy,
        sigma(&hard.policy),
        gradient,
        point.iterations,
        point.residual,
    ))
}

/// The soft solver at `beta` under `settings`: `kept` retuned, or compiled now and kept.
fn soft_solver<'s, 'a>(
    kept: &'s mut Option<SoftSolver<'a>>,
    arrays: &'a Arrays,
    compilations: &AtomicUsize,
    beta: f64,
    settings: SoftSettings,
) -> Result<&'s mut SoftSolver<'a>, Failure> {
    if let Some(solver) = kept {
        solver.set_beta(beta)?;
        solver.set_settings(settings)?;
    } else {
        let compiled = compile(arrays, compilations)?;
        *kept = Some(SoftSolver::from_compiled(compiled, beta, settings)?);
    }
    kept.as_mut()
        .ok_or_else(|| Failure::Usage("no soft solver".into()))
}

/// The resident thread: compiles the arrays into a hard solver, reports how long that took
/// (or why it failed) on `ready`, then serves `requests` until the [`ArrayMdp`] is dropped.
fn serve(
    arrays: Arc<Arrays>,
    compilations: Arc<AtomicUsize>,
    requests: Receiver<Request>,
    ready: Sender<Result<f64, Failure>>,
) {
    let start = Instant::now();
    let hard = compile(&arrays, &compilations)
        .and_then(|c| Ok(HardSolver::from_compiled(c, HardSettings::default())?));
    let mut hard = match hard {
        Ok(solver) => solver,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let _ = ready.send(Ok(start.elapsed().as_secs_f64()));
    let mut soft = None;
    for request in requests {
        // a caller that went away leaves nobody to answer: the send's error is moot
        match request {
            Request::Hard {
                settings,
                warm,
                answer,
            } => {
                let _ = answer.send(hard_outcome(&mut hard, settings, warm.as_deref()));
            }
            Request::Soft {
                beta,
                settings,
                answer,
            } => {
                let solved = soft_solver(&mut soft, &arrays, &compilations, beta, settings)
                    .and_then(soft_outcome);
                let _ = answer.send(solved);
            }
        }
    }
}

impl ArrayMdp {
    /// Starts the resident thread on `arrays` and waits for its compile.
    fn start(arrays: Arrays) -> Result<Self, Failure> {
        let arrays = Arc::new(arrays);
        let compilations = Arc::new(AtomicUsize::new(0));
        let (resident, requests) = mpsc::channel();
        let (ready, compiled) = mpsc::channel();
        let (a, c) = (Arc::clone(&arrays), Arc::clone(&compilations));
        std::thread::Builder::new()
            .name("parasdm-mdp".into())
            .spawn(move || serve(a, c, requests, ready))
            .map_err(|e| Failure::Usage(format!("cannot start the solver thread: {e}")))?;
        let compile_seconds = compiled
            .recv()
            .map_err(|_| Failure::Usage("the solver thread ended".into()))??;
        Ok(ArrayMdp {
            arrays,
            resident,
            busy: AtomicBool::new(false),
            compilations,
            compile_seconds,
        })
    }

    /// The answer of the resident thread to the request `make(answer)`, or, while it serves
    /// another call (or if it ended), `alone(arrays)` computed on this thread.
    fn call<T>(
        &self,
        make: impl FnOnce(Sender<Result<T, Failure>>) -> Request,
        alone: impl FnOnce(&Arrays) -> Result<T, Failure>,
    ) -> Result<T, Failure> {
        if self.busy.swap(true, Ordering::Acquire) {
            return alone(&self.arrays);
        }
        let (answer, answered) = mpsc::channel();
        let served = match self.resident.send(make(answer)) {
            Ok(()) => answered.recv().ok(),
            Err(_) => None,
        };
        self.busy.store(false, Ordering::Release);
        served.unwrap_or_else(|| alone(&self.arrays))
    }
}

#[pymethods]
impl ArrayMdp {
    /// The model of rows `(s_indices[r], a_indices[r])` (grouped by state, increasing),
    /// rewards `reward[r]` and `p(·|row r)` in CSR form (`indptr`, `indices`, `data`).
    #[new]
    #[pyo3(signature = (states, actions, discount, s_indices, a_indices, reward, indptr, indices, data, weights=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        states: usize,
        actions: usize,
        discount: f64,
        s_indices: PyReadonlyArray1<'_, i64>,
        a_indices: PyReadonlyArray1<'_, i64>,
        reward: PyReadonlyArray1<'_, f64>,
        indptr: PyReadonlyArray1<'_, i64>,
        indices: PyReadonlyArray1<'_, i64>,
        data: PyReadonlyArray1<'_, f64>,
        weights: Option<PyReadonlyArray1<'_, f64>>,
    ) -> PyResult<Self> {
        let s_idx = s_indices.as_slice()?;
        let a_idx = a_indices.as_slice()?;
        let reward = reward.as_slice()?;
        let indptr = indptr.as_slice()?;
        let indices = indices.as_slice()?;
        let data = data.as_slice()?;
        let weights = weights.as_ref().map(|w| w.as_slice()).transpose()?;
        detached(py, || {
            let rows = s_idx.len();
            check_len("a_indices", a_idx.len(), rows)?;
            check_len("R", reward.len(), rows)?;
            check_len("Q's row pointer", indptr.len(), rows + 1)?;
            check_len("Q's column indices", indices.len(), data.len())?;
            let index = |name: &str, x: i64, len: usize| {
                usize::try_from(x)
                    .ok()
                    .filter(|&x| x < len)
                    .ok_or_else(|| Failure::Usage(format!("{name} {x} is out of range 0..{len}")))
            };
            let mut state_rows = vec![0usize; states + 1];
            let mut row_action = Vec::with_capacity(rows);
            let mut last = 0;
            for (r, (&s, &a)) in s_idx.iter().zip(a_idx).enumerate() {
                let s = index("state index", s, states)?;
                if s < last {
                    return Err(Failure::Usage(format!(
                        "s_indices must be sorted: row {r} has state {s} after state {last}"
                    )));
                }
                last = s;
                state_rows[s + 1] += 1;
                row_action.push(index("action index", a, actions)?);
            }
            for s in 0..states {
                state_rows[s + 1] += state_rows[s];
            }
            let indptr = indptr
                .iter()
                .map(|&k| index("Q's row pointer", k, data.len() + 1))
                .collect::<Result<Vec<_>, _>>()?;
            if indptr.first() != Some(&0)
                || indptr.windows(2).any(|w| w[0] > w[1])
                || indptr.last() != Some(&data.len())
            {
                return Err(Failure::Usage(
                    "Q's row pointer must rise from 0 to the number of entries".into(),
                ));
            }
            let indices = indices
                .iter()
                .map(|&k| index("successor state", k, states))
                .collect::<Result<Vec<_>, _>>()?;
            let weights = match weights {
                Some(w) => {
                    check_len("weights", w.len(), states)?;
                    w.to_vec()
                }
                None => vec![1.0; states],
            };
            let mut unit_rows = vec![0.0; actions * actions];
            for a in 0..actions {
                unit_rows[a * actions + a] = -1.0;
            }
            ArrayMdp::start(Arrays {
                states,
                actions,
                discount,
                state_rows,
                row_action,
                reward: reward.to_vec(),
                indptr,
                indices,
                data: data.to_vec(),
                weights,
                unit_rows,
            })
        })
    }

    /// How many times the arrays were compiled into the engine's form: once by the
    /// constructor, once more by the first soft solve, and once by every call made while
    /// another thread's call was being served.
    #[getter]
    fn compilations(&self) -> usize {
        self.compilations.load(Ordering::Relaxed)
    }

    /// The seconds the constructor spent compiling the arrays.
    #[getter]
    fn compile_seconds(&self) -> f64 {
        self.compile_seconds
    }

    /// The hard solve: `method` `"policy_iteration"`, `"value_iteration"` or
    /// `"modified_policy_iteration"` (with `k` partial sweeps), to the Bellman residual
    /// `tolerance`, from `v_init` (values, rewards' sign) if given. Returns `(v, sigma,
    /// iterations, residual, (compile seconds, solve seconds))`.
    #[pyo3(signature = (method, tolerance, max_iterations, k=20, v_init=None, parallel=true))]
    #[allow(clippy::too_many_arguments)]
    fn solve_hard<'py>(
        &self,
        py: Python<'py>,
        method: &str,
        tolerance: f64,
        max_iterations: usize,
        k: usize,
        v_init: Option<PyReadonlyArray1<'py, f64>>,
        parallel: bool,
    ) -> PyResult<HardReturn<'py>> {
        let method = match method {
            "policy_iteration" => HardMethod::PolicyIteration,
            "value_iteration" => HardMethod::ValueIteration,
            "modified_policy_iteration" => HardMethod::ModifiedPolicyIteration,
            other => {
                return Err(Failure::Usage(format!(
                    "unknown method `{other}`: policy_iteration, value_iteration, modified_policy_iteration or soft"
                ))
                .into_pyerr(py))
            }
        };
        let warm: Option<Vec<f64>> = v_init
            .map(|v| v.as_slice().map(|v| v.iter().map(|x| -x).collect()))
            .transpose()?;
        let settings = HardSettings::default()
            .method(method)
            .tolerance(tolerance)
            .max_iterations(max_iterations)
            .partial_sweeps(k)
            .parallel(parallel);
        let (v, sigma, iterations, residual, seconds): HardOutcome = detached(py, || {
            self.call(
                |answer| Request::Hard {
                    settings,
                    warm: warm.clone(),
                    answer,
                },
                |arrays| {
                    let start = Instant::now();
                    let compiled = compile(arrays, &self.compilations)?;
                    let compile_seconds = start.elapsed().as_secs_f64();
                    let mut solver = HardSolver::from_compiled(compiled, settings)?;
                    let mut outcome = hard_outcome(&mut solver, settings, warm.as_deref())?;
                    outcome.4 .0 = compile_seconds;
                    Ok(outcome)
                },
            )
        })?;
        Ok((
            PyArray1::from_vec(py, v),
            PyArray1::from_vec(py, sigma),
            iterations,
            residual,
            seconds,
        ))
    }

    /// The soft (maximum-entropy) solve at inverse temperature `beta` (docs/math.md §2, costs
    /// `-R`), by soft policy iteration or value iteration. Returns `(v, mu, sigma, gradient,
    /// iterations, residual)`: `v = -V*`, `mu` the Gibbs policy per row, `sigma` its most
    /// probable action, `gradient[s * actions + a] = ∂(Σ_s ρ_s v(s))/∂R(s, a)`.
    #[pyo3(signature = (beta, tolerance, max_iterations, value_iteration=false, parallel=true))]
    #[allow(clippy::too_many_arguments)]
    fn solve_soft<'py>(
        &self,
        py: Python<'py>,
        beta: f64,
        tolerance: f64,
        max_iterations: usize,
        value_iteration: bool,
        parallel: bool,
    ) -> PyResult<SoftReturn<'py>> {
        let method = if value_iteration {
            Method::ValueIteration
        } else {
            Method::PolicyIteration
        };
        let settings = SoftSettings::default()
            .method(method)
            .tolerance(tolerance)
            .max_iterations(max_iterations)
            .parallel(parallel);
        let (v, mu, sigma, gradient, iterations, residual): SoftOutcome = detached(py, || {
            self.call(
                |answer| Request::Soft {
                    beta,
                    settings,
                    answer,
                },
                |arrays| {
                    let compiled = compile(arrays, &self.compilations)?;
                    soft_outcome(&mut SoftSolver::from_compiled(compiled, beta, settings)?)
                },
            )
        })?;
        Ok((
            PyArray1::from_vec(py, v),
            PyArray1::from_vec(py, mu),
            PyArray1::from_vec(py, sigma),
            PyArray1::from_vec(py, gradient),
            iterations,
            residual,
        ))
    }
}
