//! The occupancy and the adjoint gradient by components in one pass over the rows
//! (docs/math.md §3, §10), on models whose costs are squared distances with a constant
//! rest: against the whole-model route (the policy evaluator's transposed solve) and the
//! paper's per-parameter recursion (one solve per parameter, the model's own
//! `cost_gradient`), to 1e-10; the users' layer split among two threads against one thread.

use parasdm::models::relay::RelayNetwork;
use parasdm::{
    CostGradient, Decomposition, Owner, ParaSdm, Parameters, Role, SoftSettings, SoftSolver,
};
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A seeded layered model: `users` source states, each with `actions` rows of one to three
/// successors among a core of `core` states and the terminal state; the core's rows hop
/// within the core (a cyclic component when `core ≥ 2`) and reach the terminal state with
/// probability at least 0.2. Every cost is `c₀(s,a) + w(s,a) ‖ζ_s - ζ_{s'}‖²` with a
/// constant `c₀`, declared as squared-distance terms; `w` is random, or 0.7 for every row
/// (`uniform`).
struct Layered {
    users: usize,
    core: usize,
    gamma: f64,
    /// `rows[s][a]`: successors and probabilities.
    rows: Vec<Vec<Vec<(usize, f64)>>>,
    rest: Vec<Vec<f64>>,
    weight: Vec<Vec<f64>>,
    params: Parameters,
}

/// A row to `successors` with random probabilities, and with probability 0.2 to the state
/// `exit` besides (1 if there are no successors).
fn random_row(
    rng: &mut ChaCha8Rng,
    successors: &[usize],
    exit: Option<usize>,
) -> Vec<(usize, f64)> {
    if let (true, Some(terminal)) = (successors.is_empty(), exit) {
        return vec![(terminal, 1.0)];
    }
    let mut row: Vec<(usize, f64)> = successors
        .iter()
        .map(|&t| (t, 0.1 + rng.random::<f64>()))
        .collect();
    let total: f64 = row.iter().map(|e| e.1).sum();
    let scale = if exit.is_some() { 0.8 } else { 1.0 };
    row.iter_mut().for_each(|e| e.1 *= scale / total);
    row.extend(exit.map(|terminal| (terminal, 0.2)));
    row
}

impl Layered {
    fn new(
        users: usize,
        core: usize,
        actions: usize,
        gamma: f64,
        seed: u64,
        uniform: bool,
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = users + core + 1;
        let terminal = n - 1;
        let mut rows = Vec::new();
        for s in 0..terminal {
            let mut state_rows = Vec::new();
            for _ in 0..actions {
                let width = 1 + rng.random_range(0..3);
                let row = if s < users {
                    // into the core or straight to the terminal state
                    let successors: Vec<usize> = (0..width)
                        .map(|_| users + rng.random_range(0..core + 1))
                        .collect();
                    random_row(&mut rng, &successors, None)
                } else {
                    let successors: Vec<usize> = (0..width)
                        .map(|_| users + rng.random_range(0..core))
                        .filter(|&t| t != s)
                        .collect();
                    random_row(&mut rng, &successors, Some(terminal))
                };
                state_rows.push(row);
            }
            rows.push(state_rows);
        }
        let mut params = Parameters::new(n, 2, actions, 0);
        let mut rest = Vec::new();
        let mut weight = Vec::new();
        for s in 0..n {
            let x = [10.0 * rng.random::<f64>(), 10.0 * rng.random::<f64>()];
            params.zeta_mut(s).copy_from_slice(&x);
            let role = match s {
                s if s < users => Role::Prescribed,
                s if s < terminal => Role::Manipulable,
                _ => Role::Fixed,
            };
            params.set_state_role(s, role);
            rest.push((0..actions).map(|_| rng.random::<f64>()).collect());
            let random = (0..actions).map(|_| 0.1 + rng.random::<f64>());
            weight.push(random.map(|w| if uniform { 0.7 } else { w }).collect());
        }
        Self {
            users,
            core,
            gamma,
            rows,
            rest,
            weight,
            params,
        }
    }
}

impl ParaSdm for Layered {
    fn num_states(&self) -> usize {
        self.users + self.core + 1
    }
    fn num_actions(&self) -> usize {
        self.rest[0].len()
    }
    fn discount(&self) -> f64 {
        self.gamma
    }
    fn is_terminal(&self, s: usize) -> bool {
        s + 1 == self.num_states()
    }
    fn admissible_actions(&self, _s: usize, out: &mut Vec<usize>) {
        out.extend(0..self.num_actions())
    }
    fn transitions(&self, s: usize, a: usize, _p: &Parameters, out: &mut Vec<(usize, f64)>) {
        out.extend_from_slice(&self.rows[s][a])
    }
    fn parameters(&self) -> Parameters {
        self.params.clone()
    }
    fn cost(&self, s: usize, a: usize, next: usize, p: &Parameters) -> f64 {
        let (x, y) = (p.zeta(s), p.zeta(next));
        let d2 = (x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2);
        self.rest[s][a] + self.weight[s][a] * d2
    }
    fn cost_gradient(&self, s: usize, a: usize, next: usize, p: &Parameters, g: &mut CostGradient) {
        let (x, y) = (Owner::State(s), Owner::State(next));
        g.add_squared_distance(x, p.zeta(s), y, p.zeta(next), self.weight[s][a]);
    }
    fn squared_distance_terms(
        &self,
        s: usize,
        a: usize,
        next: usize,
        out: &mut Vec<(Owner, Owner, f64)>,
    ) -> bool {
        out.push((Owner::State(s), Owner::State(next), self.weight[s][a]));
        true
    }
    fn squared_distance_rest_is_constant(&self) -> bool {
        true
    }
}

fn assert_close(what: &str, a: &[f64], b: &[f64], tol: f64) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let scale = a.iter().chain(b).fold(1.0f64, |m, x| m.max(x.abs()));
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * scale,
            "{what}[{i}]: {x} vs {y} (scale {scale})"
        );
    }
}

/// Gradient, occupancy and (if asked for) per-parameter gradient of one route at `params`.
struct Run {
    gradient: Vec<f64>,
    occupancy: Vec<f64>,
    per_parameter: Vec<f64>,
    route: Decomposition,
}

fn run(
    model: &dyn ParaSdm,
    beta: f64,
    settings: SoftSettings,
    params: &Parameters,
    per_parameter: bool,
) -> Run {
    let mut solver = SoftSolver::new(model, beta, settings.tolerance(1e-12)).unwrap();
    solver.set_parameters(params).unwrap();
    solver.solve().unwrap();
    // (the gradient first: it leaves the block factors the occupancy then reuses)
    let gradient = solver.gradient().unwrap();
    Run {
        gradient,
        occupancy: solver.occupancy().unwrap(),
        per_parameter: if per_parameter {
            solver.gradient_per_parameter().unwrap().gradient
        } else {
            Vec::new()
        },
        route: solver.decomposition(),
    }
}

/// The fused route against the whole model and the per-parameter recursion, at the model's
/// parameters and after a move (the costs then come from the compiled terms).
fn agree(model: &dyn ParaSdm, beta: f64, seed: u64) {
    let mut params = model.parameters();
    for round in 0..2 {
        let settings = SoftSettings::default().decomposition(Decomposition::Components);
        let by = run(model, beta, settings, &params, true);
        let whole = run(
            model,
            beta,
            SoftSettings::default().decomposition(Decomposition::WholeModel),
            &params,
            false,
        );
        assert_eq!(by.route, Decomposition::Components);
        assert_eq!(whole.route, Decomposition::WholeModel);
        assert_close("w", &by.occupancy, &whole.occupancy, 1e-10);
        assert_close("∂𝒱/∂θ", &by.gradient, &whole.gradient, 1e-10);
        assert_close(
            "∂𝒱/∂θ per parameter",
            &by.gradient,
            &by.per_parameter,
            1e-10,
        );
        assert!(by.gradient.iter().any(|&g| g != 0.0));
        if round == 0 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            for x in params.as_mut_slice() {
                *x += rng.random::<f64>() - 0.5;
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]

    /// Random layered models with a cyclic core (or none, `core = 1`), γ < 1 and γ = 1,
    /// random or equal term weights.
    #[test]
    fn fused_gradient_agrees_with_the_whole_model_and_per_parameter(
        users in 1usize..60,
        core in 1usize..8,
        actions in 1usize..4,
        gamma in prop_oneof![Just(0.9), Just(1.0)],
        beta in prop_oneof![Just(0.3), Just(3.0)],
        uniform in any::<bool>(),
        seed in any::<u64>(),
    ) {
        let model = Layered::new(users, core, actions, gamma, seed, uniform);
        agree(&model, beta, seed);
    }
}

/// The UAV network (deterministic hops at γ = 1: the core's block factor comes from the
/// solve) agrees with the whole model and the per-parameter recursion.
#[test]
fn relay_network_gradient_agrees() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let users: Vec<[f64; 2]> = (0..80)
        .map(|_| [100.0 * rng.random::<f64>(), 100.0 * rng.random::<f64>()])
        .collect();
    let relays: Vec<[f64; 2]> = (0..6)
        .map(|j| [15.0 * j as f64 + 10.0, 50.0 + 5.0 * j as f64])
        .collect();
    let net = RelayNetwork::new(&users, relays, [50.0, 0.0], 1.0, Role::Prescribed).unwrap();
    for beta in [0.01, 0.1] {
        agree(&net, beta, 11);
    }
}

/// A users' layer long enough to be split among threads (72,600 entries): two threads agree
/// with one to 1e-12, and with the whole model to 1e-10.
#[test]
fn users_layer_split_among_threads_agrees_with_one_thread() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let users: Vec<[f64; 2]> = (0..600)
        .map(|_| [100.0 * rng.random::<f64>(), 100.0 * rng.random::<f64>()])
        .collect();
    let relays: Vec<[f64; 2]> = (0..120)
        .map(|_| [100.0 * rng.random::<f64>(), 100.0 * rng.random::<f64>()])
        .collect();
    let net = RelayNetwork::new(&users, relays, [50.0, 0.0], 1.0, Role::Prescribed).unwrap();
    let params = net.parameters();
    let beta = 2.0;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let two = pool.install(|| run(&net, beta, SoftSettings::default(), &params, false));
    let one = run(
        &net,
        beta,
        SoftSettings::default().parallel(false),
        &params,
        false,
    );
    assert_close("w", &two.occupancy, &one.occupancy, 1e-12);
    assert_close("∂𝒱/∂θ", &two.gradient, &one.gradient, 1e-12);
    let whole = run(
        &net,
        beta,
        SoftSettings::default().decomposition(Decomposition::WholeModel),
        &params,
        false,
    );
    assert_close("w", &two.occupancy, &whole.occupancy, 1e-10);
    assert_close("∂𝒱/∂θ", &two.gradient, &whole.gradient, 1e-10);
}

/// [`Layered`] with a rest that moves with the users' prescribed positions, `0.5 x_s[0]`,
/// while it still declares the rest constant.
struct DriftingRest(Layered);

impl ParaSdm for DriftingRest {
    parasdm::forward_para_sdm!(0, except cost, cost_gradient, squared_distance_rest_is_constant);

    fn cost(&self, s: usize, a: usize, next: usize, p: &Parameters) -> f64 {
        self.0.cost(s, a, next, p) + 0.5 * p.zeta(s)[0]
    }
    fn cost_gradient(&self, s: usize, a: usize, next: usize, p: &Parameters, g: &mut CostGradient) {
        self.0.cost_gradient(s, a, next, p, g);
        g.add_zeta(s, &[0.5, 0.0]);
    }
    fn squared_distance_rest_is_constant(&self) -> bool {
        true
    }
}

/// A model that declares the rest of its costs constant has the declaration checked as its
/// terms are compiled (by the first gradient here): a rest that moves with θ is a typed error
/// naming a transition, where the honest model's gradient is computed.
#[test]
fn a_rest_declared_constant_that_moves_is_an_error() {
    let gradient = |model: &dyn ParaSdm| {
        let mut solver = SoftSolver::new(model, 1.0, SoftSettings::default()).unwrap();
        solver.solve().unwrap();
        solver.gradient().map(|g| g.to_vec())
    };
    assert!(gradient(&Layered::new(6, 3, 2, 0.9, 7, true)).is_ok());
    let error = gradient(&DriftingRest(Layered::new(6, 3, 2, 0.9, 7, true))).unwrap_err();
    assert!(
        matches!(
            error,
            parasdm::Error::InvalidModel {
                what: "squared_distance_rest_is_constant",
                ..
            }
        ),
        "{error}"
    );
    assert!(error.to_string().contains("transition ("), "{error}");
}
