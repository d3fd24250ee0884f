//! Policy evaluation: the linear system `(I - γ P_μ) V = r` and its transpose (docs/math.md
//! §2–3), `P_μ(s, s') = Σ_a μ(a|s) p(s'|s,a)`.
//!
//! [`PolicyEvaluator`] holds one of two routes and chooses between them:
//!
//! * **sparse LU** (faer, the `lu` module): the symbolic factorization of the union pattern
//!   of every state's successors is computed once and reused by every numeric
//!   refactorization;
//! * **Krylov** (the `krylov` module): Jacobi-preconditioned BiCGSTAB, warm-started from the
//!   last solution, on the compact [`PolicyMatrix`] (only the rows of nonzero weight), for
//!   models whose LU would fill in catastrophically (random sparse graphs).
//!
//! * **by components** (the `block_triangular` module): one small LU per cyclic strongly
//!   connected component of the support graph, in the components' order (docs/math.md §10);
//!   built by [`PolicyEvaluator::by_components`] when a solver decomposes the model.
//!
//! Hard policy iteration evaluates its deterministic policies on the same [`PolicyMatrix`] by
//! deflated sweeps of the policy operator instead (the `sweeps` module).
//!
//! [`LinearSolver::Auto`] runs an approximate-minimum-degree analysis of the pattern and
//! picks LU when the predicted factor stays within [`LU_FILL_LIMIT`] times the matrix; past
//! `AUTO_ANALYSIS_MAX_STATES` (5,000) states it picks Krylov without the (costly) analysis.

use crate::engine::block_triangular::BlockTriangular;
use crate::engine::krylov::{krylov_solve, KrylovWork, Norm};
use crate::engine::lu::{SparseLuSolver, UnionSystem};
use crate::engine::policy_matrix::{PolicyMatrix, NO_ROW};
use crate::error::Result;
use crate::model::compiled::CompiledModel;

/// Auto picks LU when the predicted LU factors hold at most this many times `nnz(A)` entries
/// (or fewer than [`LU_SMALL_NNZ`] in all).
pub const LU_FILL_LIMIT: f64 = 12.0;
/// Auto analyses patterns of at most this many states; larger ones go to Krylov directly.
pub const AUTO_ANALYSIS_MAX_STATES: usize = 5_000;
/// Factors this small are always cheap enough for LU.
pub const LU_SMALL_NNZ: f64 = 2.0e5;

/// How policy-evaluation systems are solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LinearSolver {
    /// Decide from the symbolic analysis of the pattern (see the module docs).
    #[default]
    Auto,
    /// faer sparse LU with the symbolic factorization reused.
    SparseLu,
    /// Jacobi-preconditioned BiCGSTAB on the compact policy matrix (only the rows of nonzero
    /// weight), warm-started.
    Krylov,
}

/// The route actually used, with the reason [`LinearSolver::Auto`] chose it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearSolverChoice {
    /// `SparseLu` or `Krylov`.
    pub solver: LinearSolver,
    /// Predicted `nnz(L + U) / nnz(A)` from the minimum-degree analysis (`None` if not run:
    /// the route was forced, or the model has more than `AUTO_ANALYSIS_MAX_STATES` (5,000) states).
    pub predicted_fill: Option<f64>,
}

/// The route a [`PolicyEvaluator`] solves with.
enum Backend {
    Lu(Box<SparseLuSolver>),
    Blocks(Box<BlockTriangular>),
    Krylov {
        matrix: Box<PolicyMatrix>,
        work: Box<KrylovWork>,
    },
}

/// The reusable policy-evaluation system `A = I - γ P_μ` and the route that solves it (see
/// the module docs).
pub(crate) struct PolicyEvaluator {
    backend: Backend,
    /// `None` for the block-triangular route.
    choice: Option<LinearSolverChoice>,
}

impl PolicyEvaluator {
    /// Sets up the chosen backend for `model` (the union pattern and its analysis only for
    /// LU, or for `Auto` on models of at most `AUTO_ANALYSIS_MAX_STATES` (5,000) states).
    pub fn new(model: &CompiledModel, solver: LinearSolver) -> Result<Self> {
        let n = model.num_states();
        let mut union = None;
        let choice = match solver {
            // the minimum-degree analysis itself costs more than a Krylov solve on very large
            // patterns: beyond this size Auto goes iterative without it
            LinearSolver::Auto if n > AUTO_ANALYSIS_MAX_STATES => LinearSolverChoice {
                solver: LinearSolver::Krylov,
                predicted_fill: None,
            },
            LinearSolver::Auto => {
                let system = union.insert(UnionSystem::new(model)?);
                let nnz = system.nnz();
                let fill = system.predicted_fill()?;
                let lu = fill * nnz as f64 <= LU_SMALL_NNZ || fill <= LU_FILL_LIMIT;
                LinearSolverChoice {
                    solver: if lu {
                        LinearSolver::SparseLu
                    } else {
                        LinearSolver::Krylov
                    },
                    predicted_fill: Some(fill),
                }
            }
            other => LinearSolverChoice {
                solver: other,
                predicted_fill: None,
            },
        };
        let backend = match choice.solver {
            LinearSolver::SparseLu => {
                let union = match union {
                    Some(u) => u,
                    None => UnionSystem::new(model)?,
                };
                Backend::Lu(Box::new(SparseLuSolver::new(union)?))
            }
            _ => Backend::Krylov {
                matrix: Box::new(PolicyMatrix::new(true)),
                work: Box::default(),
            },
        };
        Ok(Self {
            backend,
            choice: Some(choice),
        })
    }

    /// The block-triangular route over the model's strongly connected components.
    pub fn by_components(model: &CompiledModel) -> Self {
        Self {
            backend: Backend::Blocks(Box::new(BlockTriangular::new(model))),
            choice: None,
        }
    }

    /// The whole-model route in use (`None` when solving by components).
    pub fn choice(&self) -> Option<LinearSolverChoice> {
        self.choice
    }

    /// Whether solves are direct (an LU, whole-model or by blocks), so that a failed one
    /// means a singular system.
    pub fn is_direct(&self) -> bool {
        !matches!(self.backend, Backend::Krylov { .. })
    }

    /// Whether the Krylov route's products run on all rayon threads (default: yes).
    pub fn set_parallel(&mut self, parallel: bool) {
        if let Backend::Krylov { matrix, .. } = &mut self.backend {
            matrix.set_parallel(parallel);
        }
    }

    /// Sets `A = I - γ Σ_a w(s,a) p(·|s,a)` from per-row weights (the policy μ) and refactors.
    pub fn assemble(&mut self, model: &CompiledModel, row_weight: &[f64]) -> Result<()> {
        match &mut self.backend {
            Backend::Lu(lu) => lu.assemble(model, row_weight),
            Backend::Blocks(blocks) => blocks.assemble(model, row_weight),
            Backend::Krylov { matrix, .. } => matrix.assemble(model, row_weight),
        }
    }

    /// Sets `A = I - γ P_σ` for the deterministic policy taking row `rows[s]` in state `s`
    /// ([`NO_ROW`] at terminal states).
    pub fn assemble_deterministic(&mut self, model: &CompiledModel, rows: &[u32]) -> Result<()> {
        match &mut self.backend {
            Backend::Krylov { matrix, .. } => matrix.assemble_deterministic(model, rows),
            Backend::Lu(_) | Backend::Blocks(_) => {
                let mut weights = vec![0.0; model.num_rows()];
                for &r in rows.iter().filter(|&&r| r != NO_ROW) {
                    weights[r as usize] = 1.0;
                }
                self.assemble(model, &weights)
            }
        }
    }

    /// Solves `A x = rhs` (`transpose = false`) or `Aᵀ x = rhs` to `‖rhs - A x‖₂ ≤ abs_tol`
    /// (Krylov; LU solves directly); `x` holds the warm start on entry (used by the Krylov
    /// route) and the solution on exit. Returns Krylov iterations (0 for LU).
    pub fn solve(
        &mut self,
        rhs: &[f64],
        x: &mut [f64],
        transpose: bool,
        abs_tol: f64,
    ) -> Result<usize> {
        self.solve_in(rhs, x, transpose, Norm::Euclidean, abs_tol)
    }

    /// [`solve`](Self::solve) with the Krylov stopping rule `‖rhs - A x‖_∞ ≤ max_tol`, which
    /// with `A = I - γP`, `P` sub-stochastic, bounds the error `‖x - A⁻¹ rhs‖_∞` by
    /// `max_tol / (1 - γ)` (and does not tighten with the number of states as ℓ2 does).
    pub fn solve_max_norm(&mut self, rhs: &[f64], x: &mut [f64], max_tol: f64) -> Result<usize> {
        self.solve_in(rhs, x, false, Norm::Max, max_tol)
    }

    /// [`solve`](Self::solve) for `k` right-hand sides, stored state by state (`rhs[s k + j]`
    /// is entry `s` of right-hand side `j`; `x` the same, and zero on entry). The
    /// block-triangular route solves all `k` in one sweep over its blocks, leaving out the
    /// coupling entries `γ w p` of at most `negligible`; the others solve them one by one.
    pub fn solve_many(
        &mut self,
        rhs: &[f64],
        x: &mut [f64],
        k: usize,
        transpose: bool,
        negligible: f64,
        abs_tol: impl Fn(&[f64]) -> f64,
    ) -> Result<()> {
        if let Backend::Blocks(blocks) = &mut self.backend {
            return blocks.solve_many(rhs, x, k, transpose, negligible);
        }
        let n = rhs.len() / k.max(1);
        let (mut column, mut solution) = (vec![0.0; n], vec![0.0; n]);
        for j in 0..k {
            for (s, b) in column.iter_mut().enumerate() {
                *b = rhs[s * k + j];
            }
            solution.copy_from_slice(&column);
            self.solve(&column, &mut solution, transpose, abs_tol(&column))?;
            for (s, v) in solution.iter().enumerate() {
                x[s * k + j] = *v;
            }
        }
        Ok(())
    }

    fn solve_in(
        &mut self,
        rhs: &[f64],
        x: &mut [f64],
        transpose: bool,
        norm: Norm,
        tol: f64,
    ) -> Result<usize> {
        match &mut self.backend {
            Backend::Lu(lu) => {
                lu.solve(rhs, x, transpose)?;
                Ok(0)
            }
            Backend::Blocks(blocks) => {
                blocks.solve(rhs, x, transpose)?;
                Ok(0)
            }
            Backend::Krylov { matrix, work } => {
                krylov_solve(matrix, work, transpose, rhs, x, norm, tol)
            }
        }
    }
}
