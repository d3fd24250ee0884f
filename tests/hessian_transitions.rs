//! Second-order sensitivities of 𝒱 where the transitions depend on the parameters
//! (docs/math.md §8–9): Hessian-vector products by the second-order adjoint, with the ∂p and
//! ∂²p terms, against fourth-order finite differences of the adjoint gradient (fresh solves,
//! the transitions refreshed at every θ) on random models with parameter-dependent rows
//! (rows close to zero probability included) and on the rain model file; their symmetry; the
//! model's exact `transition_hessian_row` against the engine's central differences of the
//! row gradient; the dense block and `Mκ` against products.

mod common;

use common::curvature::{
    assert_close, dot, fd_product, max_abs, products, random_vector, settings, WithoutRowCurvature,
};
use common::strategies::random_spec;
use parasdm::format::{self, ModelFile};
use parasdm::hessian::CurvatureRoute;
use parasdm::models::random::{RandomModel, RandomModelSpec};
use parasdm::models::random_transitions::{PerSuccessor, RandomTransitionModel};
use parasdm::soft::LinearSolver;
use parasdm::{ParaSdm, Role, SoftSolver};
use proptest::prelude::*;

const BETA: f64 = 3.0;

fn spec() -> impl Strategy<Value = (RandomModelSpec, f64, f64, Role)> {
    (
        random_spec(5..16, 1..4, 2..5, &[0.5, 0.9, 0.98]),
        0.3f64..1.0,
        // 14: about one successor in four sits at e^{-14} ≈ 1e-6 relative probability
        prop_oneof![Just(0.0), Just(6.0), Just(14.0)],
        prop_oneof![Just(Role::Manipulable), Just(Role::Prescribed)],
    )
}

fn model_of(
    (spec, share, depth, wind): (RandomModelSpec, f64, f64, Role),
) -> RandomTransitionModel {
    RandomTransitionModel::new(RandomModel::new(spec), share, depth, wind)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 20, ..ProptestConfig::default() })]

    #[test]
    fn products_match_finite_differences_and_are_symmetric(spec in spec(), seed in any::<u64>()) {
        let model = model_of(spec);
        let len = model.parameters().len();
        let (d, e) = (random_vector(len, seed), random_vector(len, seed ^ 0x5eed));
        let (hv, route) = products(&model, BETA, &[&d, &e]);
        prop_assert_eq!(route, CurvatureRoute::Exact);
        let fd = fd_product(&model, BETA, &d, 1e-3);
        assert_close(&hv[0], &fd, 1e-6, "H d vs finite differences of the gradient");
        // eᵀ H d = dᵀ H e
        let (a, b) = (dot(&e, &hv[0]), dot(&d, &hv[1]));
        let scale = max_abs(&hv[0]).max(max_abs(&hv[1])) * len as f64;
        prop_assert!((a - b).abs() <= 1e-9 * scale, "eᵀHd = {a} vs dᵀHe = {b}");
    }

    #[test]
    fn central_differences_of_the_row_gradient_match_the_exact_row_curvature(
        spec in spec(),
        seed in any::<u64>(),
    ) {
        let model = model_of(spec);
        let d = random_vector(model.parameters().len(), seed);
        let (exact, route) = products(&model, BETA, &[&d]);
        prop_assert_eq!(route, CurvatureRoute::Exact);
        // PerSuccessor supplies neither the row curvature nor the cost's: both are taken by
        // central differences
        let (differenced, route) = products(&PerSuccessor(&model), BETA, &[&d]);
        let is_differenced = matches!(route, CurvatureRoute::CentralDifferences { .. });
        prop_assert!(is_differenced, "{:?}", route);
        assert_close(&differenced[0], &exact[0], 1e-7, "differenced vs exact curvature");
    }
}

#[test]
fn the_dense_block_and_the_mixed_product_match_products() {
    // the wind prescribed, moving with κ (as do the prescribed states)
    let base = RandomModel::new(RandomModelSpec {
        states: 14,
        seed: 9,
        ..Default::default()
    });
    let model = RandomTransitionModel::new(base, 1.0, 6.0, Role::Prescribed);
    let layout = model.parameters();
    let mut kappa = vec![0.0; layout.len()];
    model.prescribed_velocity(&layout, 0.0, &mut kappa);
    assert!(kappa.iter().any(|&k| k != 0.0));
    let mut solver = SoftSolver::new(&model, BETA, settings(LinearSolver::SparseLu)).unwrap();
    solver.solve().unwrap();
    let mut hessian = solver.hessian().unwrap();
    let (block, m_kappa) = hessian.manipulable_block_and_mixed(&kappa).unwrap();
    assert_eq!(block.route, CurvatureRoute::Exact);
    assert!(block.asymmetry < 1e-9, "asymmetry {}", block.asymmetry);
    let components = block.components.clone();
    assert!(!components.is_empty());
    for (j, &cj) in components.iter().enumerate() {
        let mut unit = vec![0.0; layout.len()];
        unit[cj] = 1.0;
        let fd = fd_product(&model, BETA, &unit, 1e-3);
        let column: Vec<f64> = (0..components.len())
            .map(|i| block.matrix[(i, j)])
            .collect();
        let expected: Vec<f64> = components.iter().map(|&c| fd[c]).collect();
        assert_close(&column, &expected, 1e-6, "H e_j vs finite differences");
    }
    let fd = fd_product(&model, BETA, &kappa, 1e-3);
    let expected: Vec<f64> = components.iter().map(|&c| fd[c]).collect();
    assert_close(&m_kappa, &expected, 1e-6, "M κ vs finite differences");
}

#[test]
fn the_rain_model_products_match_finite_differences() {
    let ModelFile::Tabular(file) = format::load("models/uav-rain.json").unwrap() else {
        panic!("the rain model is tabular");
    };
    let model = file.compile().unwrap();
    let len = model.parameters().len();
    for seed in 0..3 {
        let d = random_vector(len, seed);
        let (hv, route) = products(&model, BETA, &[&d]);
        assert_eq!(route, CurvatureRoute::Exact);
        let fd = fd_product(&model, BETA, &d, 1e-4);
        assert_close(&hv[0], &fd, 1e-6, "rain model: H d vs finite differences");
        // the links' exact curvature against central differences of their row gradient
        let (differenced, route) = products(&WithoutRowCurvature(&model), BETA, &[&d]);
        assert!(
            matches!(route, CurvatureRoute::CentralDifferences { .. }),
            "{route:?}"
        );
        assert_close(
            &differenced[0],
            &hv[0],
            1e-7,
            "rain model: exact vs differenced",
        );
    }
}
