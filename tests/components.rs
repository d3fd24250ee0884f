//! Solving by strongly connected components (docs/math.md §10) against the whole-model route:
//! values, policy, free energy 𝒱, gradient and occupancy agree to 1e-10 on random layered models
//! (every component trivial), random cyclic ones (one giant component) and models made of
//! many small cycles; divergence at γ = 1 is reported for a state of the divergent component.

use parasdm::hard::HardMethod;
use parasdm::models::random::{RandomModel, RandomModelSpec};
use parasdm::soft::Method;
use parasdm::{
    CostGradient, Decomposition, Error, HardSettings, HardSolver, Owner, ParaSdm, Parameters, Role,
    SoftSettings, SoftSolver,
};
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A seeded model whose support graph is made of groups of `group` consecutive states: every
/// row's first successor lies ahead (a higher index, terminal state last, so every policy
/// terminates), the others within the state's own group or ahead. `group = 1` gives a
/// layered model (every component trivial).
struct Grouped {
    n: usize,
    actions: usize,
    gamma: f64,
    /// Successors and probabilities of row `(s, a)`: `rows[s * actions + a]`.
    rows: Vec<Vec<(usize, f64)>>,
    base: Vec<f64>,
    params: Parameters,
}

impl Grouped {
    fn new(n: usize, group: usize, actions: usize, gamma: f64, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut rows = Vec::new();
        let mut base = Vec::new();
        for s in 0..n {
            let (lo, hi) = (s / group * group, ((s / group + 1) * group).min(n - 1));
            for _ in 0..actions {
                if s + 1 == n {
                    // the terminal state has no rows
                    rows.push(Vec::new());
                    base.push(0.0);
                    continue;
                }
                let mut row = vec![(rng.random_range(s + 1..n), 0.0)];
                for _ in 0..2 {
                    let next = if group > 1 && rng.random::<f64>() < 0.7 {
                        rng.random_range(lo..hi.max(lo + 1))
                    } else {
                        rng.random_range((s + 1).min(n - 1)..n)
                    };
                    row.push((next, 0.0));
                }
                let weights: Vec<f64> = (0..row.len()).map(|_| 0.1 + rng.random::<f64>()).collect();
                let total: f64 = weights.iter().sum();
                for (e, w) in row.iter_mut().zip(&weights) {
                    e.1 = w / total;
                }
                rows.push(row);
                base.push(0.2 + rng.random::<f64>());
            }
        }
        let mut params = Parameters::new(n, 2, actions, 1);
        for s in 0..n {
            let x = [rng.random::<f64>(), rng.random::<f64>()];
            params.zeta_mut(s).copy_from_slice(&x);
            params.set_state_role(
                s,
                if s % 2 == 0 {
                    Role::Manipulable
                } else {
                    Role::Fixed
                },
            );
        }
        for a in 0..actions {
            params.eta_mut(a)[0] = rng.random::<f64>() - 0.5;
            params.set_action_role(a, Role::Manipulable);
        }
        Self {
            n,
            actions,
            gamma,
            rows,
            base,
            params,
        }
    }
}

impl ParaSdm for Grouped {
    fn num_states(&self) -> usize {
        self.n
    }
    fn num_actions(&self) -> usize {
        self.actions
    }
    fn discount(&self) -> f64 {
        self.gamma
    }
    fn is_terminal(&self, s: usize) -> bool {
        s + 1 == self.n
    }
    fn admissible_actions(&self, _s: usize, out: &mut Vec<usize>) {
        out.extend(0..self.actions)
    }
    fn transitions(&self, s: usize, a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
        out.extend_from_slice(&self.rows[s * self.actions + a])
    }
    fn parameters(&self) -> Parameters {
        self.params.clone()
    }
    fn cost(&self, s: usize, a: usize, next: usize, p: &Parameters) -> f64 {
        let d = [
            p.zeta(s)[0] - p.zeta(next)[0],
            p.zeta(s)[1] - p.zeta(next)[1],
        ];
        self.base[s * self.actions + a] + 0.5 * (d[0] * d[0] + d[1] * d[1]) + p.eta(a)[0].powi(2)
    }
    fn cost_gradient(&self, s: usize, a: usize, next: usize, p: &Parameters, g: &mut CostGradient) {
        if s != next {
            let (x, y) = (Owner::State(s), Owner::State(next));
            g.add_squared_distance(x, p.zeta(s), y, p.zeta(next), 0.5);
        }
        g.add_eta(a, &[2.0 * p.eta(a)[0]]);
    }
}

/// Values, policy, 𝒱, gradient and hard cost of one route.
struct Run {
    values: Vec<f64>,
    policy: Vec<f64>,
    free_energy: f64,
    gradient: Vec<f64>,
    occupancy: Vec<f64>,
    hard_cost: f64,
    route: Decomposition,
}

fn run(model: &dyn ParaSdm, beta: f64, decomposition: Decomposition, method: Method) -> Run {
    let settings = SoftSettings::default()
        .tolerance(1e-12)
        .method(method)
        .decomposition(decomposition);
    let mut solver = SoftSolver::new(model, beta, settings).unwrap();
    let sol = solver.solve().unwrap().clone();
    Run {
        values: sol.fixed_point.values,
        policy: sol.fixed_point.policy,
        free_energy: sol.fixed_point.free_energy,
        gradient: solver.gradient().unwrap(),
        occupancy: solver.occupancy().unwrap(),
        hard_cost: solver.hard_evaluation().unwrap().cost,
        route: solver.decomposition(),
    }
}

fn assert_close(what: &str, a: &[f64], b: &[f64], tol: f64) {
    let scale = a.iter().chain(b).fold(1.0f64, |m, x| m.max(x.abs()));
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * scale,
            "{what}[{i}]: {x} vs {y} (scale {scale})"
        );
    }
}

/// Both routes on `model` agree to 1e-10 (relative to the largest magnitude).
fn agree(model: &dyn ParaSdm, beta: f64, method: Method) {
    let by = run(model, beta, Decomposition::Components, method);
    let whole = run(model, beta, Decomposition::WholeModel, method);
    assert_eq!(by.route, Decomposition::Components);
    assert_eq!(whole.route, Decomposition::WholeModel);
    assert_close("V", &by.values, &whole.values, 1e-10);
    assert_close("μ", &by.policy, &whole.policy, 1e-10);
    assert_close("𝒱", &[by.free_energy], &[whole.free_energy], 1e-10);
    assert_close("∂𝒱/∂θ", &by.gradient, &whole.gradient, 1e-10);
    // by components one pass in topological order, on the whole model the policy evaluator
    assert_close("w", &by.occupancy, &whole.occupancy, 1e-10);
    assert_close("hard cost", &[by.hard_cost], &[whole.hard_cost], 1e-10);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// Layered (all trivial), small cycles and one giant component, γ < 1 and γ = 1.
    #[test]
    fn components_agree_with_the_whole_model(
        n in 8usize..120,
        group in prop_oneof![Just(1usize), Just(2), Just(3), Just(5)],
        actions in 1usize..4,
        gamma in prop_oneof![Just(0.9), Just(1.0)],
        beta in prop_oneof![Just(0.5), Just(3.0), Just(30.0)],
        seed in any::<u64>(),
    ) {
        let model = Grouped::new(n, group, actions, gamma, seed);
        agree(&model, beta, Method::Auto);
    }

    /// Random sparse models (cycles everywhere: usually one giant component and a few
    /// trivial ones), by policy and by value iteration. (With γ = 1 at β = 1 some of these
    /// models sit near the critical β, where `V` reaches -5000 and both routes are only as
    /// accurate as the conditioning allows; β = 10 keeps γ = 1 well posed.)
    #[test]
    fn random_cyclic_models_agree(
        states in 5usize..80,
        (discount, beta) in prop_oneof![
            Just((0.8, 1.0)), Just((0.95, 1.0)), Just((0.8, 10.0)), Just((0.95, 10.0)),
            Just((1.0, 10.0)),
        ],
        value_iteration in any::<bool>(),
        seed in any::<u64>(),
    ) {
        let model = RandomModel::new(RandomModelSpec {
            states, actions_per_state: 3, actions: 4, successors_per_row: 2,
            terminal_states: 1, discount, distance_weight: 0.3, seed,
        });
        let method = if value_iteration { Method::ValueIteration } else { Method::PolicyIteration };
        agree(&model, beta, method);
    }
}

/// Auto takes the components route on a model of small cycles and on a layered one (every
/// component trivial), and the whole model on a random one whose giant component exceeds
/// the dense-block limit.
#[test]
fn auto_decides_by_the_components() {
    let cycles = Grouped::new(200, 3, 3, 1.0, 1);
    let solver = SoftSolver::new(&cycles, 1.0, SoftSettings::default()).unwrap();
    assert_eq!(solver.decomposition(), Decomposition::Components);
    let layered = Grouped::new(200, 1, 3, 1.0, 1);
    let solver = SoftSolver::new(&layered, 1.0, SoftSettings::default()).unwrap();
    assert_eq!(solver.decomposition(), Decomposition::Components);
    let random = RandomModel::new(RandomModelSpec {
        states: 2000,
        seed: 3,
        ..Default::default()
    });
    let solver = SoftSolver::new(&random, 1.0, SoftSettings::default()).unwrap();
    assert_eq!(solver.decomposition(), Decomposition::WholeModel);
}

/// A relay cycle `1 ⇄ 2` fed by a source state 0 (cost 1 to either relay) and draining into
/// the terminal state 3 at γ = 1. Each relay hops to the other (cost `h`) or exits (cost 5);
/// with `Z = e^{-βV}`, `Z_j = e^{-5β} + e^{-βh} Z_other`, so a finite fixed point exists iff
/// `e^{-βh} < 1`: at every β > 0 for `h = 1`, at none for `h = -1`.
struct RelayPair {
    hop: f64,
}

impl ParaSdm for RelayPair {
    fn num_states(&self) -> usize {
        4
    }
    fn num_actions(&self) -> usize {
        2
    }
    fn discount(&self) -> f64 {
        1.0
    }
    fn is_terminal(&self, s: usize) -> bool {
        s == 3
    }
    fn admissible_actions(&self, _s: usize, out: &mut Vec<usize>) {
        out.extend([0, 1])
    }
    fn transitions(&self, s: usize, a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
        out.push(match (s, a) {
            (0, a) => (1 + a, 1.0),
            (1, 0) => (2, 1.0),
            (2, 0) => (1, 1.0),
            _ => (3, 1.0),
        })
    }
    fn cost(&self, s: usize, a: usize, _n: usize, _p: &Parameters) -> f64 {
        match (s, a) {
            (0, _) => 1.0,
            (_, 0) => self.hop,
            _ => 5.0,
        }
    }
    fn cost_gradient(&self, _: usize, _: usize, _: usize, _: &Parameters, _: &mut CostGradient) {}
}

/// With γ = 1 a divergent cycle is reported by both routes, the components route naming one
/// of the cycle's states; the exact values of the convergent pair agree with the closed form.
#[test]
fn divergence_names_a_state_of_the_divergent_component() {
    for method in [Method::PolicyIteration, Method::ValueIteration] {
        for decomposition in [Decomposition::Components, Decomposition::WholeModel] {
            let settings = SoftSettings::default()
                .method(method)
                .decomposition(decomposition);
            let model = RelayPair { hop: -1.0 };
            let mut solver = SoftSolver::new(&model, 2.0, settings).unwrap();
            match solver.solve() {
                Err(Error::Divergence { state, .. }) => {
                    if decomposition == Decomposition::Components {
                        assert!(state == 1 || state == 2, "state {state}");
                    }
                }
                other => panic!("{decomposition:?} {method:?}: {other:?}"),
            }
        }
    }
    // h = 1, β = 2: Z_1 = Z_2 = e^{-10} / (1 - e^{-2}) by symmetry, V_0 = 1 + V_1 - ln 2 / 2
    let beta = 2.0;
    let z = (-beta * 5.0f64).exp() / (1.0 - (-beta * 1.0f64).exp());
    let v1 = -z.ln() / beta;
    let v0 = 1.0 + v1 - 2.0f64.ln() / beta;
    let model = RelayPair { hop: 1.0 };
    let by = run(&model, beta, Decomposition::Components, Method::Auto);
    assert_close("V", &by.values, &[v0, v1, v1, 0.0], 1e-12);
}

/// The hard solver by components against the whole-model hard solve (policy iteration and
/// value iteration) on layered, small-cycle and random models.
#[test]
fn hard_solve_by_components_agrees() {
    let grouped: Vec<Grouped> = [(1, 1.0), (3, 1.0), (2, 0.9), (5, 0.95)]
        .iter()
        .enumerate()
        .map(|(i, &(group, gamma))| Grouped::new(150, group, 3, gamma, 40 + i as u64))
        .collect();
    let random = RandomModel::new(RandomModelSpec {
        states: 300,
        seed: 9,
        ..Default::default()
    });
    let mut models: Vec<&dyn ParaSdm> = grouped.iter().map(|m| m as &dyn ParaSdm).collect();
    models.push(&random);
    for model in models {
        for method in [HardMethod::PolicyIteration, HardMethod::ValueIteration] {
            let solve = |decomposition| {
                let settings = HardSettings::default()
                    .tolerance(1e-12)
                    .method(method)
                    .decomposition(decomposition);
                HardSolver::new(model, settings).unwrap().solve().unwrap()
            };
            let by = solve(Decomposition::Components);
            let whole = solve(Decomposition::WholeModel);
            let scale = 1.0 / (1.0 - model.discount()).max(1e-3);
            assert_close(
                "V",
                &by.evaluation.values,
                &whole.evaluation.values,
                1e-10 * scale,
            );
            assert_eq!(by.evaluation.policy, whole.evaluation.policy);
        }
    }
}

/// One-hop clustering (every component trivial: the terminal state, then one run of all the
/// points) and small cells (a run of users feeding a cyclic core of cells): both routes
/// agree, and clustering's values match its closed form
/// `V(i) = m_i - (1/β) log Σ_a e^{-β(‖x_i - η_a‖² - m_i)}`, `m_i = min_a ‖x_i - η_a‖²`
/// (computed here with the standard library's `exp` and `ln`), up to β = 100, where most
/// exponents lie far below the engine's flush threshold of -708.
#[test]
fn layered_bundled_models_agree_and_match_the_closed_form() {
    use parasdm::models::clustering::Clustering;
    use parasdm::models::instances::{gaussian_clusters, uniform};
    use parasdm::models::relay::RelayNetwork;
    let points = gaussian_clusters(300, 6, 100.0, 4.0, 5);
    let facilities: Vec<[f64; 2]> = points.iter().step_by(50).copied().collect();
    let clustering = Clustering::with_facilities(&points, facilities.clone()).unwrap();
    for beta in [1e-3, 0.1, 1.0, 100.0] {
        agree(&clustering, beta, Method::Auto);
        let by = run(&clustering, beta, Decomposition::Auto, Method::Auto);
        assert_eq!(by.route, Decomposition::Components);
        for (i, x) in points.iter().enumerate() {
            let d: Vec<f64> = facilities
                .iter()
                .map(|y| (x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2))
                .collect();
            let m = d.iter().copied().fold(f64::INFINITY, f64::min);
            let z: f64 = d.iter().map(|di| (-beta * (di - m)).exp()).sum();
            let exact = m - z.ln() / beta;
            assert!(
                (by.values[i] - exact).abs() <= 1e-10 * exact.abs().max(1.0),
                "β = {beta}, point {i}: {} vs {exact}",
                by.values[i]
            );
        }
    }
    let users = uniform(200, 100.0, 3);
    let cells = RelayNetwork::small_cells(&users, [0.0, 0.0], 6).unwrap();
    for beta in [1.0, 10.0] {
        agree(&cells, beta, Method::Auto);
    }
}
