//! Second-order sensitivities of 𝒱 (docs/math.md §8): Hessian-vector products by the
//! second-order adjoint against finite differences of the adjoint gradient and against a
//! closed form, their symmetry, the dense block against products, conjugate gradients against
//! Cholesky, and the routes taken for the cost's own curvature.

mod common;

use common::curvature::{
    assert_close, assert_close_at_scale, dot, fd_product, max_abs, random_vector, settings,
};
use common::strategies::random_spec;
use parasdm::format;
use parasdm::hessian::{CgSettings, CurvatureRoute, Hessian};
use parasdm::models::instances::uniform;
use parasdm::models::random::{RandomModel, RandomModelSpec};
use parasdm::models::relay::{spread_out, RelayNetwork};
use parasdm::soft::LinearSolver;
use parasdm::{CostGradient, Error, Owner, ParaSdm, Parameters, Role, SoftSolver};
use proptest::prelude::*;

/// Runs `f` on the Hessian of `model` at its own parameters (`None` if the fixed point
/// diverges, as γ = 1 models can at small β).
fn with_hessian<T>(
    model: &dyn ParaSdm,
    beta: f64,
    linear: LinearSolver,
    f: impl FnOnce(&mut Hessian) -> T,
) -> Option<T> {
    let mut solver = SoftSolver::new(model, beta, settings(linear)).unwrap();
    match solver.solve() {
        Ok(_) => {}
        Err(Error::Divergence { .. }) => return None,
        Err(e) => panic!("solve: {e}"),
    };
    let mut hessian = solver.hessian().unwrap();
    Some(f(&mut hessian))
}

/// One user (prescribed, at x) reaches the base (prescribed, at z) directly or through one
/// relay (manipulable, at y); the relay's only action is the hop to the base.
fn one_relay(x: [f64; 2], y: [f64; 2], z: [f64; 2], gamma: f64) -> RelayNetwork {
    RelayNetwork::uav(&[x], vec![None], z, None, vec![y])
        .unwrap()
        .with_discount(gamma)
}

/// `∇²𝒱` of [`one_relay`] by hand, θ = [x, y, z]. With `k = β/γ`, the costs of the two routes
/// `a = ‖x-y‖² + γ‖y-z‖²` and `b = ‖x-z‖²`, `σ = 1/(1 + e^{k(a-b)})` (the share via the
/// relay): `V(user) = -(1/k) log(e^{-ka} + e^{-kb})`, `V(relay) = ‖y-z‖²`, and
/// `∇²V(user) = σ∇²a + (1-σ)∇²b - kσ(1-σ)(∇a-∇b)(∇a-∇b)ᵀ`.
fn one_relay_hessian(x: [f64; 2], y: [f64; 2], z: [f64; 2], gamma: f64, beta: f64) -> Vec<f64> {
    let k = beta / gamma;
    let d2 = |p: [f64; 2], q: [f64; 2]| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
    let (a, b) = (d2(x, y) + gamma * d2(y, z), d2(x, z));
    let sigma = 1.0 / (1.0 + (k * (a - b)).exp());
    // per coordinate c: ∇a and ∇b over the blocks (x, y, z)
    let grad_a = |c: usize| {
        [
            2.0 * (x[c] - y[c]),
            -2.0 * (x[c] - y[c]) + 2.0 * gamma * (y[c] - z[c]),
            -2.0 * gamma * (y[c] - z[c]),
        ]
    };
    let grad_b = |c: usize| [2.0 * (x[c] - z[c]), 0.0, -2.0 * (x[c] - z[c])];
    // block scalars of the (constant) Hessians, each times the 2×2 identity
    let hess_a = [
        [2.0, -2.0, 0.0],
        [-2.0, 2.0 + 2.0 * gamma, -2.0 * gamma],
        [0.0, -2.0 * gamma, 2.0 * gamma],
    ];
    let hess_b = [[2.0, 0.0, -2.0], [0.0, 0.0, 0.0], [-2.0, 0.0, 2.0]];
    let hess_relay = [[0.0, 0.0, 0.0], [0.0, 2.0, -2.0], [0.0, -2.0, 2.0]];
    let mut h = vec![0.0; 36];
    for i in 0..6 {
        for j in 0..6 {
            let (bi, ci, bj, cj) = (i / 2, i % 2, j / 2, j % 2);
            let mut v = 0.0;
            if ci == cj {
                v += sigma * hess_a[bi][bj] + (1.0 - sigma) * hess_b[bi][bj] + hess_relay[bi][bj];
            }
            let gi = grad_a(ci)[bi] - grad_b(ci)[bi];
            let gj = grad_a(cj)[bj] - grad_b(cj)[bj];
            v -= k * sigma * (1.0 - sigma) * gi * gj;
            h[i * 6 + j] = v;
        }
    }
    h
}

fn unit(len: usize, i: usize) -> Vec<f64> {
    let mut e = vec![0.0; len];
    e[i] = 1.0;
    e
}

/// The full 6×6 Hessian of the one-relay model by products, the dense block of the relay and
/// the mixed product, against the closed form; both linear solvers, γ = 1 and γ < 1, several β.
#[test]
fn one_relay_hessian_has_a_closed_form() {
    let (x, y, z) = ([0.3, -0.2], [2.1, 1.3], [4.0, 0.5]);
    for gamma in [1.0, 0.8] {
        for beta in [0.3, 1.0, 4.0] {
            let exact = one_relay_hessian(x, y, z, gamma, beta);
            let scale = max_abs(&exact);
            for linear in [LinearSolver::SparseLu, LinearSolver::Krylov] {
                let net = one_relay(x, y, z, gamma);
                with_hessian(&net, beta, linear, |h| {
                    let what = format!("γ = {gamma}, β = {beta}, {linear:?}");
                    for j in 0..6 {
                        let column = h.product(&unit(6, j)).unwrap();
                        assert_eq!(h.curvature_route(), CurvatureRoute::Exact);
                        let expected: Vec<f64> = (0..6).map(|i| exact[i * 6 + j]).collect();
                        // relative to the whole matrix: a column may be small
                        for i in 0..6 {
                            assert!(
                                (column[i] - expected[i]).abs() <= 1e-10 * scale,
                                "{what}: H[{i},{j}] = {} vs {}",
                                column[i],
                                expected[i]
                            );
                        }
                    }
                    assert_eq!(h.manipulable_components(), &[2, 3]);
                    let block = h.manipulable_block().unwrap();
                    for i in 0..2 {
                        for j in 0..2 {
                            let e = exact[(2 + i) * 6 + 2 + j];
                            assert!((block.matrix[(i, j)] - e).abs() <= 1e-10 * scale, "{what}");
                        }
                    }
                    assert!(block.asymmetry <= 1e-10, "{what}: {}", block.asymmetry);
                    // M κ: κ on the prescribed user and base, read on the relay's rows
                    let kappa = [0.7, -0.4, 9.0, 9.0, -0.3, 0.2];
                    let mixed = h.mixed_product(&kappa).unwrap();
                    for (i, m) in mixed.iter().enumerate() {
                        let e: f64 = [0, 1, 4, 5]
                            .iter()
                            .map(|&j| exact[(2 + i) * 6 + j] * kappa[j])
                            .sum();
                        assert!(
                            (m - e).abs() <= 1e-10 * scale,
                            "{what}: (Mκ)[{i}] {m} vs {e}"
                        );
                    }
                })
                .expect("the one-relay model has a finite free energy");
            }
        }
    }
}

/// At the tie of the two routes with a large β, the relay's Hessian block is indefinite
/// (`diag(4, 4 - 16k)` by the closed form): both solves say so, and a shift past it works.
#[test]
fn an_indefinite_block_is_reported_and_a_shift_cures_it() {
    // x = 0, z = (4, 0), y = (2, 2): a = 8 + 8 = b, σ = 1/2, ∂a/∂y = (0, 8)
    let net = one_relay([0.0, 0.0], [2.0, 2.0], [4.0, 0.0], 1.0);
    let beta = 2.0;
    let exact = one_relay_hessian([0.0, 0.0], [2.0, 2.0], [4.0, 0.0], 1.0, beta);
    assert!((exact[2 * 6 + 2] - 4.0).abs() < 1e-12 && (exact[3 * 6 + 3] + 28.0).abs() < 1e-12);
    with_hessian(&net, beta, LinearSolver::Auto, |h| {
        let block = h.manipulable_block().unwrap();
        let b = [1.0, 1.0];
        let cholesky = block.solve(&b, 0.0);
        assert!(
            matches!(
                cholesky,
                Err(Error::NotPositiveDefinite { components: 2, .. })
            ),
            "{cholesky:?}"
        );
        let cg = h.solve_manipulable(&b, 0.0, &CgSettings::default());
        assert!(
            matches!(cg, Err(Error::NotPositiveDefinite { components: 2, .. })),
            "{cg:?}"
        );
        let shifted = block.solve(&b, 40.0).unwrap();
        // (H + 40 I) = diag(44, 12)
        assert_close(
            &shifted,
            &[1.0 / 44.0, 1.0 / 12.0],
            1e-10,
            "shifted Cholesky",
        );
        let cg = h
            .solve_manipulable(&b, 40.0, &CgSettings::default())
            .unwrap();
        assert_close(&cg.solution, &shifted, 1e-10, "shifted CG");
    })
    .unwrap();
}

fn linear_solver() -> impl Strategy<Value = LinearSolver> {
    prop_oneof![Just(LinearSolver::SparseLu), Just(LinearSolver::Krylov)]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// Products along random directions (every block: manipulable, prescribed, fixed) match
    /// fourth-order central differences of the adjoint gradient.
    #[test]
    fn products_match_finite_differences_of_the_gradient(
        spec in random_spec(4..25, 1..4, 1..4, &[0.8, 0.95, 1.0]),
        beta in prop_oneof![Just(0.5), Just(2.0), Just(10.0)],
        linear in linear_solver(),
        seed in any::<u64>(),
    ) {
        let model = RandomModel::new(spec);
        let d = random_vector(model.parameters().len(), seed);
        let product = with_hessian(&model, beta, linear, |h| {
            let p = h.product(&d).unwrap();
            assert_eq!(h.curvature_route(), CurvatureRoute::Exact);
            p
        });
        prop_assume!(product.is_some());
        let fd = fd_product(&model, beta, &d, 5e-4);
        assert_close(&product.unwrap(), &fd, 1e-6, "Hd vs finite differences");
    }

    /// `uᵀ(Hv) = vᵀ(Hu)`, the dense block against products, `M κ` against the product along
    /// κ, and conjugate gradients against Cholesky on `H + λI` (λ past Gershgorin's bound).
    #[test]
    fn algebraic_identities_hold(
        spec in random_spec(4..25, 1..4, 1..4, &[0.8, 0.95, 1.0]),
        beta in prop_oneof![Just(0.5), Just(2.0), Just(10.0)],
        linear in linear_solver(),
        seed in any::<u64>(),
    ) {
        let model = RandomModel::new(spec);
        let len = model.parameters().len();
        let (u, v) = (random_vector(len, seed), random_vector(len, seed ^ 1));
        let kappa = random_vector(len, seed ^ 2);
        let checked = with_hessian(&model, beta, linear, |h| {
            let (hu, hv) = (h.product(&u).unwrap(), h.product(&v).unwrap());
            let (uhv, vhu) = (dot(&u, &hv), dot(&v, &hu));
            let scale = dot(&u, &u).sqrt() * dot(&hv, &hv).sqrt();
            assert!((uhv - vhu).abs() <= 1e-10 * scale, "uᵀHv = {uhv}, vᵀHu = {vhu}");

            let block = h.manipulable_block().unwrap();
            assert!(block.asymmetry <= 1e-10, "asymmetry {}", block.asymmetry);
            let comps = h.manipulable_components().to_vec();
            let mut embedded = vec![0.0; len];
            for &c in &comps {
                embedded[c] = v[c];
            }
            let hv_rows: Vec<f64> = {
                let p = h.product(&embedded).unwrap();
                comps.iter().map(|&c| p[c]).collect()
            };
            let dense: Vec<f64> = (0..comps.len())
                .map(|i| (0..comps.len()).map(|j| block.matrix[(i, j)] * v[comps[j]]).sum())
                .collect();
            // entries that vanish are measured against the block's scale
            let m = comps.len();
            let block_scale = (0..m * m)
                .map(|k| block.matrix[(k / m, k % m)].abs())
                .fold(0.0, f64::max);
            assert_close_at_scale(&dense, &hv_rows, 1e-10, block_scale * max_abs(&v), "dense H v vs product");

            let prescribed = model.parameters().components_with(Role::Prescribed);
            let mut along = vec![0.0; len];
            for &c in &prescribed {
                along[c] = kappa[c];
            }
            let full = h.product(&along).unwrap();
            let expected: Vec<f64> = comps.iter().map(|&c| full[c]).collect();
            // M κ is cut from H κ: measure it against the whole product
            let scale = max_abs(&full);
            let mixed = h.mixed_product(&kappa).unwrap();
            assert_close_at_scale(&mixed, &expected, 1e-12, scale, "M κ");
            // the batch of H and M κ together against the products one by one
            let (batched, m_kappa) = h.manipulable_block_and_mixed(&kappa).unwrap();
            assert_close_at_scale(&m_kappa, &expected, 1e-10, scale, "batched M κ vs product");
            for (j, &cj) in comps.iter().enumerate() {
                let mut unit = vec![0.0; len];
                unit[cj] = 1.0;
                let p = h.product(&unit).unwrap();
                let column: Vec<f64> = comps.iter().map(|&c| p[c]).collect();
                let from_batch: Vec<f64> = (0..comps.len()).map(|i| batched.matrix[(i, j)]).collect();
                assert_close_at_scale(&from_batch, &column, 1e-10, block_scale, "batched H e_j vs product");
            }

            let gershgorin = (0..m)
                .map(|i| (0..m).map(|j| block.matrix[(i, j)].abs()).sum::<f64>())
                .fold(0.0, f64::max);
            let shift = gershgorin + 0.1;
            let b: Vec<f64> = comps.iter().map(|&c| u[c]).collect();
            let direct = block.solve(&b, shift).unwrap();
            let cg = h.solve_manipulable(&b, shift, &CgSettings::default()).unwrap();
            assert!(cg.iterations <= m + 5, "CG took {} iterations for {m} unknowns", cg.iterations);
            assert_close(&cg.solution, &direct, 1e-9, "CG vs Cholesky");
        });
        prop_assume!(checked.is_some());
    }
}

/// What [`Probe`] tells the engine about its cost's curvature.
#[derive(Clone, Copy, PartialEq)]
enum Report {
    /// The exact curvature.
    Exact,
    /// Neither the curvature nor squared-distance terms.
    Nothing,
    /// The inner model's squared-distance terms only (the engine's default route).
    SquaredTerms,
    /// The squared-distance terms' curvature, claimed as the whole curvature (false when the
    /// cost has a `c₀` with curvature of its own).
    TermsAsWhole,
}

/// `model` with `q ‖ζ_s‖⁴` added to every transition leaving a state `s` whose (2-d) block is
/// prescribed: a `c₀` free of manipulable parameters, so squared-distance terms of `model`
/// remain valid declarations. Its exact curvature on that block `x` is
/// `4q (‖x‖² d + 2 x (x·d))`; `report` says what the engine is told of it.
struct Probe<M> {
    model: M,
    quartic: f64,
    report: Report,
}

impl<M: ParaSdm> Probe<M> {
    /// `x` and `‖x‖²` of state `s`'s block, if the quartic applies to it.
    fn quartic_block(&self, s: usize, p: &Parameters) -> Option<([f64; 2], f64)> {
        (self.quartic != 0.0 && p.state_role(s) == Role::Prescribed).then(|| {
            let x = p.zeta(s);
            ([x[0], x[1]], x[0] * x[0] + x[1] * x[1])
        })
    }
}

impl<M: ParaSdm> ParaSdm for Probe<M> {
    fn num_states(&self) -> usize {
        self.model.num_states()
    }
    fn num_actions(&self) -> usize {
        self.model.num_actions()
    }
    fn discount(&self) -> f64 {
        self.model.discount()
    }
    fn is_terminal(&self, s: usize) -> bool {
        self.model.is_terminal(s)
    }
    fn admissible_actions(&self, s: usize, out: &mut Vec<usize>) {
        self.model.admissible_actions(s, out)
    }
    fn transitions(&self, s: usize, a: usize, p: &Parameters, out: &mut Vec<(usize, f64)>) {
        self.model.transitions(s, a, p, out)
    }
    fn parameters(&self) -> Parameters {
        self.model.parameters()
    }
    fn cost(&self, s: usize, a: usize, next: usize, p: &Parameters) -> f64 {
        let quartic = self
            .quartic_block(s, p)
            .map_or(0.0, |(_, r2)| self.quartic * r2 * r2);
        self.model.cost(s, a, next, p) + quartic
    }
    fn cost_gradient(&self, s: usize, a: usize, next: usize, p: &Parameters, g: &mut CostGradient) {
        self.model.cost_gradient(s, a, next, p, g);
        if let Some((x, r2)) = self.quartic_block(s, p) {
            let k = 4.0 * self.quartic * r2;
            g.add_zeta(s, &[k * x[0], k * x[1]]);
        }
    }
    fn cost_hessian_vector(
        &self,
        s: usize,
        a: usize,
        next: usize,
        p: &Parameters,
        d: &[f64],
        out: &mut CostGradient,
    ) -> bool {
        match self.report {
            Report::Nothing | Report::SquaredTerms => false,
            Report::TermsAsWhole => {
                let mut terms = Vec::new();
                let declared = self.model.squared_distance_terms(s, a, next, &mut terms);
                for (first, second, w) in terms {
                    out.add_squared_distance_curvature(first, second, w, d);
                }
                declared
            }
            Report::Exact => {
                if let Some((x, r2)) = self.quartic_block(s, p) {
                    let o = p.zeta_offset(s);
                    let xd = x[0] * d[o] + x[1] * d[o + 1];
                    let k = 4.0 * self.quartic;
                    out.add_zeta(
                        s,
                        &[
                            k * (r2 * d[o] + 2.0 * x[0] * xd),
                            k * (r2 * d[o + 1] + 2.0 * x[1] * xd),
                        ],
                    );
                }
                self.model.cost_hessian_vector(s, a, next, p, d, out)
            }
        }
    }
    fn squared_distance_terms(
        &self,
        s: usize,
        a: usize,
        next: usize,
        out: &mut Vec<(Owner, Owner, f64)>,
    ) -> bool {
        self.report != Report::Nothing && self.model.squared_distance_terms(s, a, next, out)
    }
    fn state_weight(&self, s: usize) -> f64 {
        self.model.state_weight(s)
    }
}

/// Without any curvature from the model, products fall back to central differences of the
/// cost gradient and still match the exact ones (random models, γ < 1 and γ = 1).
#[test]
fn products_fall_back_to_central_differences_of_the_cost_gradient() {
    for (discount, seed) in [(0.9, 3), (1.0, 4)] {
        let spec = RandomModelSpec {
            states: 20,
            actions_per_state: 3,
            actions: 4,
            successors_per_row: 2,
            terminal_states: 2,
            discount,
            distance_weight: 0.3,
            seed,
        };
        let probe = |report| Probe {
            model: RandomModel::new(spec),
            quartic: 0.1,
            report,
        };
        let d = random_vector(probe(Report::Exact).parameters().len(), seed);
        let block = |h: &mut Hessian| {
            let (block, mixed) = h.manipulable_block_and_mixed(&d).unwrap();
            let mut entries = block
                .matrix
                .col_iter()
                .flat_map(|c| c.iter().copied().collect::<Vec<_>>())
                .collect::<Vec<f64>>();
            entries.extend(mixed);
            (block.route, entries)
        };
        let (exact, exact_block) =
            with_hessian(&probe(Report::Exact), 2.0, LinearSolver::Auto, |h| {
                let p = h.product(&d).unwrap();
                assert_eq!(h.curvature_route(), CurvatureRoute::Exact);
                let (route, entries) = block(h);
                assert_eq!(route, CurvatureRoute::Exact);
                (p, entries)
            })
            .unwrap();
        let (fallback, fallback_block) = with_hessian(&probe(Report::Nothing), 2.0, LinearSolver::Auto, |h| {
            let p = h.product(&d).unwrap();
            let route = h.curvature_route();
            assert!(
                matches!(route, CurvatureRoute::CentralDifferences { step } if step > 0.0 && step < 1e-4),
                "{route:?}"
            );
            // the block and M κ, one product at a time by the same central differences
            let (route, entries) = block(h);
            assert!(matches!(route, CurvatureRoute::CentralDifferences { .. }), "{route:?}");
            (p, entries)
        })
        .unwrap();
        assert_close(
            &fallback,
            &exact,
            1e-8,
            "central differences vs exact curvature",
        );
        assert_close(
            &fallback_block,
            &exact_block,
            1e-8,
            "block and M κ: central differences vs the exact batch",
        );
        let fd = fd_product(&probe(Report::Exact), 2.0, &d, 5e-4);
        assert_close(&exact, &fd, 1e-6, "exact curvature vs finite differences");
    }
}

/// Squared-distance terms give exact products where c₀'s curvature cannot show (manipulable
/// rows, or directions moving only manipulable blocks) and central differences elsewhere;
/// every route matches the exact curvature and finite differences of the gradient. The terms'
/// curvature alone, claimed as the whole, is wrong on the users' rows.
#[test]
fn squared_distance_terms_are_used_only_where_they_are_exact() {
    let probe = |report| Probe {
        model: RelayNetwork::uav(
            &[[0.3, -0.2], [1.5, 2.0]],
            vec![None, None],
            [4.0, 0.5],
            None,
            vec![[2.1, 1.3], [1.0, 3.0]],
        )
        .unwrap(),
        quartic: 0.05,
        report,
    };
    let beta = 1.5;
    let layout = probe(Report::Exact).parameters();
    let manipulable = layout.components_with(Role::Manipulable);
    let everywhere = random_vector(layout.len(), 11);
    let mut relays_only = vec![0.0; layout.len()];
    for &c in &manipulable {
        relays_only[c] = everywhere[c];
    }
    let exact = with_hessian(&probe(Report::Exact), beta, LinearSolver::Auto, |h| {
        let p = h.product(&everywhere).unwrap();
        assert_eq!(h.curvature_route(), CurvatureRoute::Exact);
        (p, h.mixed_product(&everywhere).unwrap())
    })
    .unwrap();
    let fd = fd_product(&probe(Report::Exact), beta, &everywhere, 1e-3);
    assert_close(&exact.0, &fd, 1e-6, "exact curvature vs finite differences");

    with_hessian(
        &probe(Report::SquaredTerms),
        beta,
        LinearSolver::Auto,
        |h| {
            let along_relays = h.product(&relays_only).unwrap();
            assert_eq!(h.curvature_route(), CurvatureRoute::Exact);
            let fd_relays = fd_product(&probe(Report::Exact), beta, &relays_only, 1e-3);
            assert_close(&along_relays, &fd_relays, 1e-6, "relays only, exact route");

            let full = h.product(&everywhere).unwrap();
            assert!(matches!(
                h.curvature_route(),
                CurvatureRoute::CentralDifferences { .. }
            ));
            assert_close(&full, &exact.0, 1e-8, "every block, central differences");

            let block = h.manipulable_block().unwrap();
            assert_eq!(block.route, CurvatureRoute::Exact);
            let mixed = h.mixed_product(&everywhere).unwrap();
            assert_eq!(h.curvature_route(), CurvatureRoute::Exact);
            assert_close(&mixed, &exact.1, 1e-10, "M κ on squared-distance terms");
        },
    )
    .unwrap();

    let wrong = with_hessian(
        &probe(Report::TermsAsWhole),
        beta,
        LinearSolver::Auto,
        |h| h.product(&everywhere).unwrap(),
    )
    .unwrap();
    let users_rows_off = (0..4)
        .map(|c| (wrong[c] - exact.0[c]).abs())
        .fold(0.0, f64::max);
    assert!(
        users_rows_off > 1e-3 * max_abs(&exact.0),
        "c₀'s curvature should show on the users' rows ({users_rows_off:.3e})"
    );
}

/// The bundled lossy relay (stochastic links, so `(γ/β) log p` terms; smoothed-distance costs
/// with exact curvature; a state weight of 1/2) against finite differences.
#[test]
fn lossy_relay_products_match_finite_differences() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/models/lossy-relay.json");
    let built = format::load(path).unwrap().build().unwrap();
    let model = built.as_sdm();
    for beta in [0.5, 3.0] {
        let d = random_vector(model.parameters().len(), 5);
        let product = with_hessian(model, beta, LinearSolver::Auto, |h| {
            let p = h.product(&d).unwrap();
            assert_eq!(h.curvature_route(), CurvatureRoute::Exact);
            p
        })
        .unwrap();
        let fd = fd_product(model, beta, &d, 1e-3);
        assert_close(&product, &fd, 1e-6, &format!("lossy relay, β = {beta}"));
    }
}

/// Damped Newton with the dense block reaches a stationary point of 𝒱 over the UAVs in a few
/// steps, converging quadratically at the end; there H ≻ 0 and conjugate gradients agree
/// with Cholesky.
#[test]
fn newton_with_the_dense_block_converges_quadratically() {
    let users = uniform(10, 10.0, 7);
    let base = [5.0, -3.0];
    let beta = 1.0;
    let mut uavs = spread_out(&users, 2);
    let mut norms = Vec::new();
    for _ in 0..40 {
        let net =
            RelayNetwork::uav(&users, vec![None; users.len()], base, None, uavs.clone()).unwrap();
        let mut solver = SoftSolver::new(&net, beta, settings(LinearSolver::Auto)).unwrap();
        let value = solver.solve().unwrap().fixed_point.free_energy;
        let mut h = solver.hessian().unwrap();
        let comps = h.manipulable_components().to_vec();
        let grad = h.gradient().unwrap();
        let f: Vec<f64> = comps.iter().map(|&c| grad[c]).collect();
        let norm = dot(&f, &f).sqrt();
        norms.push(norm);
        if norm <= 1e-9 {
            let block = h.manipulable_block().unwrap();
            let rhs = random_vector(comps.len(), 9);
            let direct = block.solve(&rhs, 0.0).expect("H ≻ 0 at a local minimum");
            let cg = h
                .solve_manipulable(&rhs, 0.0, &CgSettings::default())
                .unwrap();
            assert_close(&cg.solution, &direct, 1e-8, "CG vs Cholesky at the minimum");
            break;
        }
        let block = h.manipulable_block().unwrap();
        // Levenberg–Marquardt shift until H + λI is positive definite
        let mut shift = 0.0;
        let step = loop {
            match block.solve(&f, shift) {
                Ok(x) => break x,
                Err(Error::NotPositiveDefinite { .. }) => shift = (2.0 * shift).max(1e-3),
                Err(e) => panic!("{e}"),
            }
        };
        // backtracking on 𝒱
        let mut t = 1.0;
        loop {
            let trial: Vec<[f64; 2]> = (0..uavs.len())
                .map(|j| {
                    [
                        uavs[j][0] - t * step[2 * j],
                        uavs[j][1] - t * step[2 * j + 1],
                    ]
                })
                .collect();
            let trial_net =
                RelayNetwork::uav(&users, vec![None; users.len()], base, None, trial.clone())
                    .unwrap();
            let v = SoftSolver::new(&trial_net, beta, settings(LinearSolver::Auto))
                .unwrap()
                .solve()
                .unwrap()
                .fixed_point
                .free_energy;
            if v <= value || t < 1e-6 {
                uavs = trial;
                break;
            }
            t *= 0.5;
        }
    }
    let last = norms.len() - 1;
    assert!(
        norms[last] <= 1e-9 && last <= 15,
        "Newton stalled: ‖F‖ = {norms:?}"
    );
    // quadratic convergence: the last step from above 1e-6 squares ‖F‖ (a wrong H would
    // leave a linear rate)
    let k = (0..last).rev().find(|&k| norms[k] >= 1e-6).unwrap();
    assert!(
        norms[k + 1] <= norms[k] * norms[k],
        "not quadratic: {norms:?}"
    );
}

/// Bad directions, right-hand sides and settings are typed errors; without a solution there
/// is no Hessian.
#[test]
fn bad_input_is_a_typed_error() {
    let net = one_relay([0.3, -0.2], [2.1, 1.3], [4.0, 0.5], 1.0);
    let mut solver = SoftSolver::new(&net, 1.0, settings(LinearSolver::Auto)).unwrap();
    assert!(matches!(solver.hessian(), Err(Error::NoSolution)));
    solver.solve().unwrap();
    let mut h = solver.hessian().unwrap();
    let bad_argument = |r: parasdm::Result<Vec<f64>>, which: &str| {
        assert!(
            matches!(&r, Err(Error::InvalidArgument { name, .. }) if *name == which),
            "{r:?}"
        );
    };
    bad_argument(h.product(&[1.0; 5]), "direction");
    bad_argument(h.product(&[1.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]), "direction");
    bad_argument(h.mixed_product(&[1.0; 2]), "direction");
    let solve = |h: &mut Hessian, rhs: &[f64], shift, settings: &CgSettings| {
        h.solve_manipulable(rhs, shift, settings)
            .map(|s| s.solution)
    };
    bad_argument(solve(&mut h, &[1.0; 3], 0.0, &CgSettings::default()), "rhs");
    bad_argument(
        solve(&mut h, &[1.0; 2], -1.0, &CgSettings::default()),
        "shift",
    );
    let bad = CgSettings::default().tolerance(0.0);
    assert!(matches!(
        h.solve_manipulable(&[1.0; 2], 0.0, &bad),
        Err(Error::InvalidSetting {
            name: "tolerance",
            ..
        })
    ));
    let capped = CgSettings::default().tolerance(1e-300).max_iterations(1);
    assert!(matches!(
        h.solve_manipulable(&[1.0, 0.3], 100.0, &capped),
        Err(Error::NotConverged { .. })
    ));
    assert_eq!(h.product(&[0.0; 6]).unwrap(), vec![0.0; 6]);
    // moving the parameters drops the solution, and with it the Hessian
    let mut p = solver.model().parameters().clone();
    p.as_mut_slice()[2] += 0.1;
    solver.set_parameters(&p).unwrap();
    assert!(matches!(solver.hessian(), Err(Error::NoSolution)));
}

/// The batch of `H` and `M κ` on a moving UAV network (users are source states, the UAVs a
/// cyclic core) against the products one by one, on each route of the policy evaluation:
/// by components (one sweep of the blocks for all directions), whole-model LU and Krylov.
#[test]
fn the_batched_block_matches_products_on_every_route() {
    use parasdm::dynamics::Dynamics;
    use parasdm::Decomposition;
    let users = uniform(12, 10.0, 3);
    let motion = (0..users.len())
        .map(|i| {
            Some(Dynamics::ConstantVelocity {
                velocity: vec![0.3 * (i as f64).cos(), 0.2 * (i as f64).sin()],
            })
        })
        .collect();
    let net = RelayNetwork::uav(&users, motion, [5.0, -3.0], None, spread_out(&users, 3)).unwrap();
    let layout = net.parameters();
    let mut kappa = vec![0.0; layout.len()];
    net.prescribed_velocity(&layout, 0.0, &mut kappa);
    let comps = layout.components_with(Role::Manipulable);
    for (decomposition, linear) in [
        (Decomposition::Components, LinearSolver::Auto),
        (Decomposition::WholeModel, LinearSolver::SparseLu),
        (Decomposition::WholeModel, LinearSolver::Krylov),
    ] {
        let settings = settings(linear).decomposition(decomposition);
        let mut solver = SoftSolver::new(&net, 2.0, settings).unwrap();
        solver.solve().unwrap();
        let mut h = solver.hessian().unwrap();
        let (block, m_kappa) = h.manipulable_block_and_mixed(&kappa).unwrap();
        let what = format!("{decomposition:?}, {linear:?}");
        assert_close(&m_kappa, &h.mixed_product(&kappa).unwrap(), 1e-9, &what);
        for (j, &cj) in comps.iter().enumerate() {
            let p = h.product(&{
                let mut e = vec![0.0; layout.len()];
                e[cj] = 1.0;
                e
            });
            let column: Vec<f64> = comps.iter().map(|&c| p.as_ref().unwrap()[c]).collect();
            let batched: Vec<f64> = (0..comps.len()).map(|i| block.matrix[(i, j)]).collect();
            assert_close(&batched, &column, 1e-9, &what);
        }
    }
}

/// The Krylov route's Hessian products on `spec` at β = 0.5 (along a random direction and
/// every unit vector) against the sparse LU route's.
fn krylov_matches_lu(spec: RandomModelSpec) {
    let model = RandomModel::new(spec);
    let len = model.parameters().len();
    let mut directions = vec![random_vector(len, 0)];
    directions.extend((0..len).map(|c| {
        let mut unit = vec![0.0; len];
        unit[c] = 1.0;
        unit
    }));
    let products = |linear| {
        with_hessian(&model, 0.5, linear, |h| {
            directions
                .iter()
                .map(|d| h.product(d).unwrap())
                .collect::<Vec<_>>()
        })
        .expect("no divergence")
    };
    let (krylov, lu) = (
        products(LinearSolver::Krylov),
        products(LinearSolver::SparseLu),
    );
    for (k, l) in krylov.iter().zip(&lu) {
        assert_close(k, l, 1e-8, "Krylov vs LU");
    }
}

/// γ = 1 models of (nearly) deterministic hops, one action per state: BiCGSTAB's residuals
/// run along the chains and a restart with the old shadow residual broke down again.
#[test]
fn krylov_hessian_of_hops_matches_lu() {
    let hops = |states, successors_per_row, terminal_states, seed| RandomModelSpec {
        states,
        actions_per_state: 1,
        actions: 2,
        successors_per_row,
        terminal_states,
        discount: 1.0,
        distance_weight: 0.3,
        seed,
    };
    krylov_matches_lu(hops(23, 1, 3, 865454136327422731));
    krylov_matches_lu(hops(21, 2, 3, 17890258636809743446));
}
