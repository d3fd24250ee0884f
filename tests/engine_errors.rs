//! Every error the engine reports, triggered by a model built to cause it.

mod common;

use common::Table;
use parasdm::soft::Method;
use parasdm::{CompiledModel, DivergenceCause, Error, SoftSettings, SoftSolver};

fn compile_error(model: &Table) -> Error {
    CompiledModel::new(model).expect_err("the model must be rejected")
}

#[test]
fn negative_probability() {
    let m = Table::new(3, 1, 0.9, &[2])
        .row(0, 0, &[(1, 1.5), (2, -0.5)], 1.0)
        .row(1, 0, &[(2, 1.0)], 1.0);
    assert!(matches!(
        compile_error(&m),
        Error::InvalidProbability {
            state: 0,
            action: 0,
            next: 2,
            ..
        }
    ));
}

#[test]
fn probabilities_not_summing_to_one() {
    let m = Table::new(3, 1, 0.9, &[2])
        .row(0, 0, &[(1, 0.5), (2, 0.47)], 1.0)
        .row(1, 0, &[(2, 1.0)], 1.0);
    let e = compile_error(&m);
    assert!(
        matches!(e, Error::ProbabilitiesDoNotSumToOne { state: 0, action: 0, sum } if (sum - 0.97).abs() < 1e-12)
    );
    assert!(e.to_string().contains("0.97"), "{e}");
}

#[test]
fn non_terminal_state_without_actions() {
    let m = Table::new(3, 1, 0.9, &[2]).row(0, 0, &[(2, 1.0)], 1.0);
    assert_eq!(compile_error(&m), Error::NoAdmissibleAction { state: 1 });
}

#[test]
fn out_of_range_successor_and_duplicate_action() {
    let m = Table::new(2, 1, 0.9, &[1]).row(0, 0, &[(5, 1.0)], 1.0);
    assert!(matches!(
        compile_error(&m),
        Error::IndexOutOfRange {
            what: "state",
            index: 5,
            len: 2
        }
    ));
    let m = Table::new(2, 1, 0.9, &[1])
        .row(0, 0, &[(1, 1.0)], 1.0)
        .row(0, 0, &[(1, 1.0)], 1.0);
    assert_eq!(
        compile_error(&m),
        Error::DuplicateAction {
            state: 0,
            action: 0
        }
    );
}

#[test]
fn invalid_discount_and_beta() {
    for gamma in [0.0, -0.5, 1.5, f64::NAN] {
        let m = Table::new(2, 1, gamma, &[1]).row(0, 0, &[(1, 1.0)], 1.0);
        assert!(matches!(compile_error(&m), Error::InvalidDiscount { .. }));
    }
    let m = Table::new(2, 1, 0.9, &[1]).row(0, 0, &[(1, 1.0)], 1.0);
    for beta in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = SoftSolver::new(&m, beta, SoftSettings::default()).unwrap_err();
        assert!(matches!(e, Error::InvalidBeta { .. }));
    }
}

#[test]
fn undiscounted_state_that_cannot_reach_a_terminal() {
    // states 0 and 1 only hop between each other
    let m = Table::new(3, 1, 1.0, &[2])
        .row(0, 0, &[(1, 1.0)], 1.0)
        .row(1, 0, &[(0, 1.0)], 1.0);
    assert!(matches!(
        compile_error(&m),
        Error::TerminalUnreachable { state: 0 | 1 }
    ));
    // discounted, the same model is fine
    let mut d = m.clone();
    d.gamma = 0.9;
    assert!(CompiledModel::new(&d).is_ok());
}

#[test]
fn non_finite_cost_and_gradient() {
    let mut m = Table::new(2, 1, 0.9, &[1]).row(0, 0, &[(1, 1.0)], 1.0);
    m.cost_override = Some(f64::NAN);
    assert!(matches!(
        compile_error(&m),
        Error::NonFiniteCost {
            state: 0,
            action: 0,
            next: 1,
            ..
        }
    ));

    let mut m = Table::new(2, 1, 0.9, &[1]).row(0, 0, &[(1, 1.0)], 1.0);
    m.gradient_override = Some(vec![f64::INFINITY]);
    let mut solver = SoftSolver::new(&m, 1.0, SoftSettings::default()).unwrap();
    solver.solve().unwrap();
    assert!(matches!(
        solver.gradient(),
        Err(Error::BadGradient { state: 0, .. })
    ));
}

/// Two parallel relay hops between states 0 and 1 (cost 0.1 each) and an exit of cost 1:
/// the path entropy outweighs the cost when 2 e^{-0.1 β} ≥ 1, i.e. β ≤ 10 ln 2 ≈ 6.93.
fn relay_cycle() -> Table {
    Table::new(3, 3, 1.0, &[2])
        .row(0, 0, &[(1, 1.0)], 0.1)
        .row(0, 1, &[(1, 1.0)], 0.1)
        .row(0, 2, &[(2, 1.0)], 1.0)
        .row(1, 0, &[(0, 1.0)], 0.1)
        .row(1, 1, &[(0, 1.0)], 0.1)
        .row(1, 2, &[(2, 1.0)], 1.0)
}

#[test]
fn divergence_at_small_beta_names_beta_and_state() {
    let m = relay_cycle();
    for method in [
        Method::Auto,
        Method::ValueIteration,
        Method::PolicyIteration,
    ] {
        let beta = 1.0;
        let settings = SoftSettings::default().method(method);
        let e = SoftSolver::new(&m, beta, settings)
            .unwrap()
            .solve()
            .unwrap_err();
        match &e {
            Error::Divergence {
                beta,
                state,
                value,
                cause,
            } => {
                assert_eq!(*beta, 1.0);
                assert!(*state < 2);
                assert!(*value < -10.0, "{method:?}: {e}");
                // positive cycle costs: a larger β helps, and the message says so
                assert_eq!(*cause, DivergenceCause::Entropy, "{method:?}");
                assert!(e.to_string().contains("raise β"), "{e}");
            }
            other => panic!("{method:?}: expected divergence, got {other}"),
        }
        assert!(e.to_string().contains("β = 1"), "{e}");
    }
    // above the critical β the same model converges
    let beta = 20.0;
    let settings = SoftSettings::default();
    let sol = SoftSolver::new(&m, beta, settings)
        .unwrap()
        .solve()
        .unwrap()
        .clone();
    assert!(sol.fixed_point.values.iter().all(|v| v.is_finite()));
}

/// `relay_cycle` with the relay hops' costs replaced by `hop` (the exits still cost 1).
fn relay_cycle_costing(hop: f64) -> Table {
    Table::new(3, 3, 1.0, &[2])
        .row(0, 0, &[(1, 1.0)], hop)
        .row(0, 1, &[(1, 1.0)], 0.1)
        .row(0, 2, &[(2, 1.0)], 1.0)
        .row(1, 0, &[(0, 1.0)], hop)
        .row(1, 1, &[(0, 1.0)], 0.1)
        .row(1, 2, &[(2, 1.0)], 1.0)
}

#[test]
fn a_loop_of_non_positive_cost_diverges_at_every_beta_and_is_named() {
    // hops of cost 0 (or -0.5) between 0 and 1: no β gives a finite free energy
    for hop in [0.0, -0.5] {
        let m = relay_cycle_costing(hop);
        for beta in [1.0, 1e3] {
            let e = SoftSolver::new(&m, beta, SoftSettings::default())
                .unwrap()
                .solve()
                .unwrap_err();
            match &e {
                Error::Divergence { cause, .. } => assert_eq!(
                    *cause,
                    DivergenceCause::NonPositiveCycle { states: vec![0, 1] },
                    "hop {hop}, β = {beta}: {e}"
                ),
                other => panic!("hop {hop}, β = {beta}: expected divergence, got {other}"),
            }
            let msg = e.to_string();
            assert!(
                msg.contains("states 0, 1") && msg.contains("every β"),
                "{msg}"
            );
            assert!(!msg.contains("raise β"), "{msg}");
        }
    }
    // a hop of positive cost has a critical β instead (the entropy case above)
    let e = SoftSolver::new(&relay_cycle_costing(0.05), 1.0, SoftSettings::default())
        .unwrap()
        .solve()
        .unwrap_err();
    assert!(
        matches!(
            &e,
            Error::Divergence {
                cause: DivergenceCause::Entropy,
                ..
            }
        ),
        "{e}"
    );
}

/// The error of solving `m` at β = 1.
fn soft_error(m: &Table) -> Error {
    SoftSolver::new(m, 1.0, SoftSettings::default())
        .unwrap()
        .solve()
        .unwrap_err()
}

#[test]
fn costs_beyond_the_range_of_doubles_are_an_overflow_at_every_beta() {
    // an acyclic chain 0 → 1 → 2 whose steps cost -1e308: the values overflow
    let chain = Table::new(3, 1, 1.0, &[2])
        .row(0, 0, &[(1, 1.0)], -1e308)
        .row(1, 0, &[(2, 1.0)], -1e308);
    // each value finite (-1e308), their sum over the two starting states not
    let fan = Table::new(3, 1, 1.0, &[2])
        .row(0, 0, &[(2, 1.0)], -1e308)
        .row(1, 0, &[(2, 1.0)], -1e308);
    for m in [chain, fan] {
        let e = soft_error(&m);
        match &e {
            Error::Divergence {
                cause: DivergenceCause::Overflow { cost, .. },
                ..
            } => assert_eq!(*cost, -1e308),
            other => panic!("expected an overflow, got {other}"),
        }
        let msg = e.to_string();
        assert!(msg.contains("-1e308") && msg.contains("rescale"), "{msg}");
    }
    // β prints compactly too
    let e = SoftSolver::new(&relay_cycle(), 1e-300, SoftSettings::default())
        .unwrap()
        .solve()
        .unwrap_err();
    assert!(e.to_string().contains("β = 1e-300"), "{e}");
}

#[test]
fn hard_policy_that_cycles_forever() {
    // one relay hop each way (cost 0.1) and exits of cost 1: at β = 1 the soft values are far
    // below 1, so the arg-min of Λ hops around the cycle and never exits
    let m = Table::new(3, 2, 1.0, &[2])
        .row(0, 0, &[(1, 1.0)], 0.1)
        .row(0, 1, &[(2, 1.0)], 1.0)
        .row(1, 0, &[(0, 1.0)], 0.1)
        .row(1, 1, &[(2, 1.0)], 1.0);
    let mut solver = SoftSolver::new(&m, 1.0, SoftSettings::default()).unwrap();
    solver.solve().unwrap();
    let e = solver.hard_evaluation().unwrap_err();
    assert!(matches!(e, Error::HardPolicyCycles { .. }), "{e}");
    // at large β the arg-min exits and the hard cost is 1 per user
    solver.set_beta(1e3).unwrap();
    solver.solve().unwrap();
    let hard = solver.hard_evaluation().unwrap();
    assert!((hard.cost - 2.0).abs() < 1e-12);
}

#[test]
fn iteration_cap_is_reported() {
    let mut m = relay_cycle();
    m.gamma = 0.99;
    let beta = 20.0;
    let settings = SoftSettings::default()
        .method(Method::ValueIteration)
        .max_iterations(3);
    let e = SoftSolver::new(&m, beta, settings)
        .unwrap()
        .solve()
        .unwrap_err();
    assert!(
        matches!(e, Error::NotConverged { iterations: 3, .. }),
        "{e}"
    );
}

#[test]
fn free_self_loop_diverges_even_though_the_residual_vanishes() {
    // V(a) = -(1/β) log(e^{-β V(a)} + e^{-β}) has no solution: T(V) - V → 0 as V → -∞
    let m = Table::new(2, 2, 1.0, &[1])
        .row(0, 0, &[(0, 1.0)], 0.0)
        .row(0, 1, &[(1, 1.0)], 1.0);
    for method in [
        Method::Auto,
        Method::ValueIteration,
        Method::PolicyIteration,
    ] {
        for beta in [0.5, 50.0] {
            let e = SoftSolver::new(&m, beta, SoftSettings::default().method(method))
                .unwrap()
                .solve()
                .unwrap_err();
            assert!(
                matches!(e, Error::Divergence { state: 0, .. }),
                "{method:?} β={beta}: {e}"
            );
        }
    }
}

#[test]
fn every_error_falls_in_the_category_of_its_cause() {
    use parasdm::models::relay::RelayNetwork;
    use parasdm::{ErrorCategory, Role};
    let category = |r: Result<(), Error>| r.expect_err("must fail").category();
    // model faults, the bundled models' included
    let m = Table::new(2, 1, 0.9, &[1]).row(0, 0, &[(5, 1.0)], 1.0);
    assert_eq!(compile_error(&m).category(), ErrorCategory::Model);
    let no_users = RelayNetwork::new(&[], vec![[0.0, 0.0]], [1.0, 1.0], 1.0, Role::Fixed);
    let e = no_users.expect_err("a network needs users");
    assert!(
        matches!(
            e,
            Error::InvalidModel {
                what: "relay network",
                ..
            }
        ),
        "{e}"
    );
    assert_eq!(e.category(), ErrorCategory::Model);
    // settings
    let m = Table::new(2, 1, 0.9, &[1]).row(0, 0, &[(1, 1.0)], 1.0);
    let settings = SoftSettings::default();
    assert_eq!(
        category(SoftSolver::new(&m, f64::NAN, settings).map(|_| ())),
        ErrorCategory::Settings
    );
    assert_eq!(
        category(SoftSolver::new(&m, 1.0, settings.max_iterations(0)).map(|_| ())),
        ErrorCategory::Settings
    );
    // calls that do not fit the solver's state or size
    let mut solver = SoftSolver::new(&m, 1.0, settings).unwrap();
    assert_eq!(
        category(solver.gradient().map(|_| ())),
        ErrorCategory::Usage
    );
    let e = solver.set_warm_start(&[0.0; 3]).unwrap_err();
    assert!(
        matches!(
            e,
            Error::InvalidArgument {
                name: "warm start",
                ..
            }
        ),
        "{e}"
    );
    assert_eq!(e.category(), ErrorCategory::Usage);
    // no finite answer, and a solve that stops short
    let cycle_model = relay_cycle();
    let mut cycle = SoftSolver::new(&cycle_model, 1.0, settings).unwrap();
    assert_eq!(
        category(cycle.solve().map(|_| ())),
        ErrorCategory::Divergence
    );
    let mut discounted = relay_cycle();
    discounted.gamma = 0.99;
    let capped = settings.method(Method::ValueIteration).max_iterations(3);
    let mut short = SoftSolver::new(&discounted, 20.0, capped).unwrap();
    assert_eq!(
        category(short.solve().map(|_| ())),
        ErrorCategory::NotConverged
    );
}
