//! The Clarabel route: the constrained-policy program as an exponential-cone program, and
//! the feasibility LP run before any solve.
//!
//! Over the coupled states only (the others decouple and take the plain Gibbs policy), with
//! variables `x = (μ, t)`, shifted costs `a = (Λ - min_a Λ)/τ` and a scale `κ`:
//!
//! $$\min_{\mu,t}\ \tfrac1\kappa\big(a^\top\mu + \mathbf 1^\top t\big)\quad\text{s.t.}\quad
//! \textstyle\sum_{a}\mu(a|s) = 1\ (\text{zero cone}),\quad \tilde G\mu \le \tilde h\
//! (\text{nonnegative cone}),\quad (-t_r, \mu_r, 1) \in K_{\exp},$$
//!
//! Clarabel's `K_exp = {(x,y,z): y e^{x/y} ≤ z}`, so the last cone says `t_r ≥ μ_r log μ_r`.
//! The multipliers `z_j` of the capacity rows give the scaled prices `u_j = κ z_j`.

use super::constraints::ConstraintMatrix;
use crate::error::{Error, Result};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};

/// Clarabel settings shared by both programs.
fn settings(tolerance: f64, max_iterations: u32) -> DefaultSettings<f64> {
    DefaultSettings {
        verbose: false,
        max_iter: max_iterations,
        tol_gap_abs: tolerance,
        tol_gap_rel: tolerance,
        tol_feas: tolerance,
        tol_ktratio: tolerance.max(1e-10),
        ..DefaultSettings::default()
    }
}

/// Column-wise builder of Clarabel's `A`.
struct Columns {
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    nzval: Vec<f64>,
}

impl Columns {
    fn new() -> Self {
        Self {
            colptr: vec![0],
            rowval: Vec::new(),
            nzval: Vec::new(),
        }
    }
    fn push(&mut self, row: usize, value: f64) {
        self.rowval.push(row);
        self.nzval.push(value);
    }
    fn end_column(&mut self) {
        self.colptr.push(self.rowval.len());
    }
    fn finish(self, rows: usize) -> CscMatrix<f64> {
        let cols = self.colptr.len() - 1;
        CscMatrix::new(rows, cols, self.colptr, self.rowval, self.nzval)
    }
}

/// Pushes the simplex row and the sorted constraint rows of local row `l`.
fn push_policy_column(cm: &ConstraintMatrix, cols: &mut Columns, state: usize, l: usize) {
    cols.push(state, 1.0);
    let ns = cm.num_states();
    let mut entries: Vec<(usize, f64)> = cm.row_entries(l).collect();
    entries.sort_by_key(|&(j, _)| j);
    for (j, g) in entries {
        cols.push(ns + j, g);
    }
}

/// The solution of the exponential-cone program.
#[derive(Debug, Clone)]
pub(crate) struct ConicSolution {
    /// `μ` of the local rows (as returned, clamped at 0).
    pub mu: Vec<f64>,
    /// Scaled prices `u = κ z`.
    pub u: Vec<f64>,
    /// Clarabel's status.
    pub status: SolverStatus,
    /// Interior-point iterations.
    pub iterations: u32,
}

fn failure(cm: &ConstraintMatrix, status: SolverStatus, iterations: u32) -> Error {
    Error::ConicSolver {
        status: format!("{status:?}"),
        iterations,
        states: cm.num_states(),
        rows: cm.num_rows(),
        constraints: cm.num_constraints(),
    }
}

fn setup_failure(cm: &ConstraintMatrix, e: impl std::fmt::Debug) -> Error {
    Error::ConicSolver {
        status: format!("setup failed: {e:?}"),
        iterations: 0,
        states: cm.num_states(),
        rows: cm.num_rows(),
        constraints: cm.num_constraints(),
    }
}

/// Names of the constraints with a clearly positive multiplier (the infeasibility
/// certificate's support), or of all constraints if none stands out.
fn certificate(cm: &ConstraintMatrix, z: &[f64]) -> String {
    let top = z.iter().copied().fold(0.0, f64::max);
    let which: Vec<usize> = (0..cm.num_constraints())
        .filter(|&j| top > 0.0 && z[j] > 1e-6 * top)
        .collect();
    if which.is_empty() {
        cm.describe(0..cm.num_constraints())
    } else {
        cm.describe(which)
    }
}

/// Solves the exponential-cone program for shifted costs `a` (local rows, units of τ).
pub(crate) fn solve_entropy(
    cm: &ConstraintMatrix,
    a: &[f64],
    tolerance: f64,
    max_iterations: u32,
) -> Result<ConicSolution> {
    let (ns, nl, nc) = (cm.num_states(), cm.num_rows(), cm.num_constraints());
    // κ brings the largest shifted cost to O(1) without shrinking the entropy below it
    let kappa = a.iter().copied().fold(1.0, f64::max);
    let mut q = Vec::with_capacity(2 * nl);
    q.extend(a.iter().map(|x| x / kappa));
    q.extend(std::iter::repeat_n(1.0 / kappa, nl));
    let cone0 = ns + nc;
    let m = cone0 + 3 * nl;
    let mut cols = Columns::new();
    for i in 0..ns {
        for l in cm.state_ptr[i]..cm.state_ptr[i + 1] {
            push_policy_column(cm, &mut cols, i, l);
            cols.push(cone0 + 3 * l + 1, -1.0);
            cols.end_column();
        }
    }
    for l in 0..nl {
        cols.push(cone0 + 3 * l, 1.0);
        cols.end_column();
    }
    let a_mat = cols.finish(m);
    let mut b = vec![0.0; m];
    b[..ns].iter_mut().for_each(|x| *x = 1.0);
    b[ns..cone0].copy_from_slice(&cm.rhs);
    for l in 0..nl {
        b[cone0 + 3 * l + 2] = 1.0;
    }
    let mut cones = Vec::with_capacity(2 + nl);
    cones.push(SupportedConeT::ZeroConeT(ns));
    if nc > 0 {
        cones.push(SupportedConeT::NonnegativeConeT(nc));
    }
    cones.extend(std::iter::repeat_n(SupportedConeT::ExponentialConeT(), nl));
    let p = CscMatrix::zeros((2 * nl, 2 * nl));
    // iterative refinement of the KKT solves costs a quarter of the time on the 1,000 × 20
    // benchmark and changes neither the iterations nor the accuracy of this well-scaled
    // program (the feasibility LP keeps it)
    let settings = DefaultSettings {
        iterative_refinement_enable: false,
        ..settings(tolerance, max_iterations)
    };
    let mut solver = DefaultSolver::new(&p, &q, &a_mat, &b, &cones, settings)
        .map_err(|e| setup_failure(cm, e))?;
    solver.solve();
    let sol = &solver.solution;
    match sol.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => Ok(ConicSolution {
            mu: sol.x[..nl].iter().map(|x| x.max(0.0)).collect(),
            u: sol.z[ns..cone0]
                .iter()
                .map(|z| kappa * z.max(0.0))
                .collect(),
            status: sol.status,
            iterations: sol.iterations,
        }),
        status => Err(failure(cm, status, sol.iterations)),
    }
}

/// The feasibility LP `max m s.t. Σ_a μ(a|s) = 1, μ ≥ 0, G̃μ + m ≤ h̃` (over the coupled
/// states): returns the largest achievable least slack `m*` and, when `m* < 0`, the names
/// of the constraints in the infeasibility certificate.
pub(crate) fn feasibility_margin(
    cm: &ConstraintMatrix,
    tolerance: f64,
    max_iterations: u32,
) -> Result<(f64, String)> {
    let (ns, nl, nc) = (cm.num_states(), cm.num_rows(), cm.num_constraints());
    if nl == 0 || nc == 0 {
        // nothing to choose: the slack of each row is fixed
        let (j, margin) =
            cm.rhs
                .iter()
                .copied()
                .enumerate()
                .fold(
                    (0, f64::INFINITY),
                    |b, (j, h)| if h < b.1 { (j, h) } else { b },
                );
        return Ok((margin, cm.describe([j].into_iter().filter(|_| nc > 0))));
    }
    let bound = 1.0 + cm.rhs.iter().map(|h| h.abs()).fold(0.0, f64::max);
    let (row_mu, row_cap) = (ns + nc, ns + nc + nl);
    let m = row_cap + 1;
    let mut cols = Columns::new();
    for i in 0..ns {
        for l in cm.state_ptr[i]..cm.state_ptr[i + 1] {
            push_policy_column(cm, &mut cols, i, l);
            cols.push(row_mu + l, -1.0);
            cols.end_column();
        }
    }
    for j in 0..nc {
        cols.push(ns + j, 1.0);
    }
    cols.push(row_cap, 1.0);
    cols.end_column();
    let a_mat = cols.finish(m);
    let mut b = vec![0.0; m];
    b[..ns].iter_mut().for_each(|x| *x = 1.0);
    b[ns..row_mu].copy_from_slice(&cm.rhs);
    b[row_cap] = bound;
    let mut q = vec![0.0; nl + 1];
    q[nl] = -1.0;
    let cones = [
        SupportedConeT::ZeroConeT(ns),
        SupportedConeT::NonnegativeConeT(nc + nl + 1),
    ];
    let p = CscMatrix::zeros((nl + 1, nl + 1));
    // iterative refinement of the KKT solves costs a quarter of the time on the 1,000 × 20
    // benchmark and changes neither the iterations nor the accuracy of this well-scaled
    // program (the feasibility LP keeps it)
    let settings = DefaultSettings {
        iterative_refinement_enable: false,
        ..settings(tolerance, max_iterations)
    };
    let mut solver = DefaultSolver::new(&p, &q, &a_mat, &b, &cones, settings)
        .map_err(|e| setup_failure(cm, e))?;
    solver.solve();
    let sol = &solver.solution;
    match sol.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {
            Ok((sol.x[nl], certificate(cm, &sol.z[ns..row_mu])))
        }
        status => Err(failure(cm, status, sol.iterations)),
    }
}
