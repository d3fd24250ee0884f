//! Deterministic annealing on instances with known answers.

use parasdm::anneal::{AnnealSettings, Annealer, ParameterUpdate, Splitting};
use parasdm::models::baselines::{
    kmeans, local_descent, shortest_path_cost, DescentSettings, KMeansSettings,
};
use parasdm::models::clustering::Clustering;
use parasdm::models::instances::{gaussian_clusters, paired_clusters, uniform};
use parasdm::models::relay::RelayNetwork;
use parasdm::{ParaSdm, Role};

#[test]
fn two_far_clusters_get_one_facility_each() {
    let mut points = Vec::new();
    for i in 0..10 {
        let t = i as f64 / 10.0;
        points.push([t, 0.5 * t]);
        points.push([20.0 + t, 5.0 - 0.5 * t]);
    }
    let model = Clustering::new(&points, 2).unwrap();
    let result = Annealer::new(&model).run().unwrap();
    let mut centres = model.facility_positions(&result.parameters);
    centres.sort_by(|a, b| a[0].total_cmp(&b[0]));
    let mean = |off: f64, sign: f64| {
        let xs: Vec<f64> = (0..10).map(|i| off + i as f64 / 10.0).collect();
        let ys: Vec<f64> = (0..10)
            .map(|i| {
                if sign > 0.0 {
                    0.5 * i as f64 / 10.0
                } else {
                    5.0 - 0.5 * i as f64 / 10.0
                }
            })
            .collect();
        [xs.iter().sum::<f64>() / 10.0, ys.iter().sum::<f64>() / 10.0]
    };
    for (c, m) in centres.iter().zip([mean(0.0, 1.0), mean(20.0, -1.0)]) {
        assert!(
            (c[0] - m[0]).abs() < 1e-6 && (c[1] - m[1]).abs() < 1e-6,
            "{c:?} vs {m:?}"
        );
    }
    assert!((result.hard.cost - model.hard_cost(&centres)).abs() < 1e-9);
    assert_eq!(result.log.last().unwrap().distinct_positions, 2);
}

#[test]
fn one_user_one_cell_sits_at_the_midpoint() {
    let model = RelayNetwork::small_cells(&[[0.0, 0.0]], [2.0, 0.0], 1).unwrap();
    let result = Annealer::new(&model).run().unwrap();
    let y = model.relay_positions(&result.parameters)[0];
    assert!((y[0] - 1.0).abs() < 1e-3 && y[1].abs() < 1e-3, "{y:?}");
    assert!((result.hard.cost - 2.0).abs() < 1e-3);
    // the user hops through the cell, which hops to the base
    assert_eq!(result.hard.policy[0], Some(0));
    assert_eq!(
        result.hard.policy[model.relay_state(0)],
        Some(model.base_action())
    );
    // a single cell has no relay cycle: annealing starts at β_min
    assert_eq!(result.beta_start, AnnealSettings::default().beta_min);
}

#[test]
fn undiscounted_relay_cycles_raise_the_starting_beta() {
    // two cells 1 apart: the cycle between them has path entropy beating its cost when
    // e^{-β·1} ≥ 1, never, but with three cells each has two exits: 2 e^{-β} ≥ 1 for β ≤ ln 2
    let users = [[0.0, 0.0], [1.0, 0.0], [0.5, 0.8]];
    let model = RelayNetwork::new(&users, users.to_vec(), [0.5, 10.0], 0.0, Role::Fixed).unwrap();
    let result = Annealer::new(&model)
        .settings(AnnealSettings::default().beta_min(0.1).growth(1.1))
        .run()
        .unwrap();
    assert!(
        result.beta_start > 0.1 && result.beta_start < 3.0,
        "started at {}",
        result.beta_start
    );
    assert!(
        result.notes[0].contains("smallest usable β"),
        "{:?}",
        result.notes
    );
}

#[test]
fn the_parameter_step_never_increases_the_free_energy() {
    let users = gaussian_clusters(40, 4, 10.0, 0.7, 3);
    for update in [ParameterUpdate::Centroid, ParameterUpdate::Gradient] {
        let model = RelayNetwork::small_cells(&users, [5.0, -3.0], 4).unwrap();
        let settings = AnnealSettings::default()
            .update(update)
            .beta_max(100.0)
            .max_parameter_iterations(30);
        let result = Annealer::new(&model).settings(settings).run().unwrap();
        assert_eq!(result.update, update);
        for step in &result.log {
            assert!(
                step.free_energy
                    <= step.free_energy_start + 1e-9 * step.free_energy_start.abs().max(1.0),
                "{update:?} β={}: {} > {}",
                step.beta,
                step.free_energy,
                step.free_energy_start
            );
        }
    }
}

#[test]
fn centroid_and_gradient_reach_the_same_stationary_point() {
    let users = [[0.0, 0.0], [1.0, 3.0], [4.0, 1.0], [5.0, 4.0]];
    let relays = vec![[1.0, 1.0], [4.0, 3.0]];
    let model = RelayNetwork::new(&users, relays, [2.5, 8.0], 0.0, Role::Fixed).unwrap();
    let at_beta = |update| {
        let settings = AnnealSettings::default()
            .beta_min(2.0)
            .beta_max(2.0)
            .perturbation(0.0)
            .update(update)
            .hard_polish(false)
            .max_parameter_iterations(5000)
            .parameter_tolerance(1e-12);
        Annealer::new(&model).settings(settings).run().unwrap()
    };
    let (c, g) = (
        at_beta(ParameterUpdate::Centroid),
        at_beta(ParameterUpdate::Gradient),
    );
    for (a, b) in c.parameters.as_slice().iter().zip(g.parameters.as_slice()) {
        assert!((a - b).abs() < 1e-5, "centroid {a} vs gradient {b}");
    }
    assert!((c.solution.free_energy - g.solution.free_energy).abs() < 1e-9);
    assert!(
        c.log[0].gradient_norm.unwrap() < 1e-6 && g.log[0].gradient_norm.unwrap() < 1e-4,
        "{:?} {:?}",
        c.log[0].gradient_norm,
        g.log[0].gradient_norm
    );
}

#[test]
fn symmetric_data_splits_only_with_a_perturbation_at_the_critical_beta() {
    // points at x = ±1: variance 1 along x, so deterministic annealing's critical β is 1/(2·1)
    let points: Vec<[f64; 2]> = (0..8)
        .map(|i| [if i % 2 == 0 { -1.0 } else { 1.0 }, 0.0])
        .collect();
    let model = Clustering::new(&points, 2).unwrap();
    let growth = 1.2;
    let base = AnnealSettings::default()
        .beta_min(0.05)
        .beta_max(20.0)
        .growth(growth);
    let still = Annealer::new(&model)
        .settings(base.perturbation(0.0))
        .run()
        .unwrap();
    assert!(still.log.iter().all(|s| s.distinct_positions == 1));
    assert!(still.phase_transitions.is_empty());
    // unsplit, both facilities sit at the centroid (0, 0): every point is at squared distance
    // 1 from both, V = -(1/β) ln(2 e^{-β}) = 1 - ln 2 / β, 𝒱 = 8 V at β_max = 20
    let last = still.log.last().unwrap();
    assert_eq!(last.beta, 20.0);
    let unsplit = 8.0 * (1.0 - 2f64.ln() / 20.0);
    assert!(
        (last.free_energy - unsplit).abs() < 1e-9,
        "{} vs {unsplit}",
        last.free_energy
    );
    let split = Annealer::new(&model).settings(base).run().unwrap();
    let first = split
        .phase_transitions
        .first()
        .expect("facilities must split");
    assert_eq!((first.from, first.to), (1, 2));
    assert!(
        first.beta > 0.5 / growth && first.beta < 0.5 * growth.powi(3),
        "split at β = {}",
        first.beta
    );
    let centres = model.facility_positions(&split.parameters);
    assert!(
        (centres[0][0].abs() - 1.0).abs() < 1e-6 && (centres[0][0] + centres[1][0]).abs() < 1e-6
    );
    // split, each facility serves its four points at distance 0
    assert!(split.hard.cost < 1e-9, "{}", split.hard.cost);
}

/// Points on a `side × side` grid of spacing `h` centred at `c`.
fn grid(c: [f64; 2], side: usize, h: f64) -> Vec<[f64; 2]> {
    let off = 0.5 * (side - 1) as f64 * h;
    (0..side * side)
        .map(|i| {
            [
                c[0] - off + h * (i % side) as f64,
                c[1] - off + h * (i / side) as f64,
            ]
        })
        .collect()
}

#[test]
fn splitting_gives_every_blob_a_facility_and_the_wide_blob_the_extra_one() {
    // a wide blob of 64 points (variance 5.25 per axis) and two tight ones of 16 (0.078):
    // with K = 4 the best clustering puts two facilities in the wide blob; the wide blob
    // also has the earliest critical β (1/(2·5.25)), so annealing splits it first
    let centres = [[0.0, 0.0], [40.0, 0.0], [20.0, 35.0]];
    let mut points = grid(centres[0], 8, 1.0);
    points.extend(grid(centres[1], 4, 0.25));
    points.extend(grid(centres[2], 4, 0.25));
    let model = Clustering::new(&points, 4).unwrap();
    for seed in 0..4 {
        let result = Annealer::new(&model)
            .settings(AnnealSettings::default().seed(seed))
            .run()
            .unwrap();
        let mut per_blob = [0; 3];
        for y in model.facility_positions(&result.parameters) {
            let d = |c: &[f64; 2]| (c[0] - y[0]).powi(2) + (c[1] - y[1]).powi(2);
            let nearest = (0..3).min_by(|&a, &b| d(&centres[a]).total_cmp(&d(&centres[b])));
            per_blob[nearest.unwrap()] += 1;
        }
        assert_eq!(per_blob, [2, 1, 1], "seed {seed}");
        // the wide blob's halves are 4 × 8 grids (variances 1.25 and 5.25 about their
        // centroids), the tight blobs 4 × 4 grids of spacing 1/4 (0.078125 per axis)
        let by_hand = 64.0 * (1.25 + 5.25) + 32.0 * 2.0 * 0.078125;
        assert!(
            (result.hard.cost - by_hand).abs() < 1e-9 * by_hand,
            "seed {seed}: {} vs {by_hand}",
            result.hard.cost
        );
    }
}

#[test]
fn a_single_run_is_no_worse_than_the_best_of_ten_kmeans_restarts() {
    // 8 Gaussian blobs (σ = 4) in [0, 100]², two of them overlapping: the best of 10
    // k-means++ restarts settles in a local optimum 4 % above annealing's
    let points = gaussian_clusters(200, 8, 100.0, 4.0, 101);
    let model = Clustering::new(&points, 8).unwrap();
    let km = kmeans(&points, 8, &KMeansSettings::default()).unwrap();
    let result = Annealer::new(&model).run().unwrap();
    let positions = model.facility_positions(&result.parameters);
    assert!((result.hard.cost - model.hard_cost(&positions)).abs() < 1e-9 * km.cost);
    assert!(
        result.hard.cost <= km.cost,
        "annealing {} vs k-means {}",
        result.hard.cost,
        km.cost
    );
    // the random kick of the previous method, without the polish and the relocation, does
    // worse here on seed 0
    let random = Annealer::new(&model)
        .settings(
            AnnealSettings::default()
                .splitting(Splitting::Random)
                .hard_polish(false),
        )
        .run()
        .unwrap();
    assert!(random.hard.cost > km.cost, "{}", random.hard.cost);
}

#[test]
fn annealing_resumed_after_a_relocation_beats_kmeans_on_close_blobs() {
    // five blobs (σ = 4) of which two pairs lie 0.6 σ apart: splitting hands the last copies
    // to the pairs of earliest critical β, the relocation after the polish moves one to the
    // third cluster, and the Lloyd point it lands on is 0.02 % above the best of 10 k-means++
    // restarts; annealing resumed from there settles the new split below it
    let points = paired_clusters(3000, 5, 100.0, 4.0, 0.6, 1000 + 3000 + 5);
    let model = Clustering::new(&points, 5).unwrap();
    let km = kmeans(&points, 5, &KMeansSettings::default()).unwrap();
    let once = Annealer::new(&model)
        .settings(AnnealSettings::default().resume_after_relocation(false))
        .run()
        .unwrap();
    assert!(
        once.notes.iter().any(|n| n.starts_with("relocating")),
        "{:?}",
        once.notes
    );
    assert!(
        once.hard.cost > km.cost * (1.0 + 1e-4),
        "{} vs {}",
        once.hard.cost,
        km.cost
    );
    let resumed = Annealer::new(&model).run().unwrap();
    assert!(
        resumed.hard.cost <= km.cost,
        "{} vs {}",
        resumed.hard.cost,
        km.cost
    );
    assert!(resumed.notes.iter().any(|n| n.contains("resumed")));
    // the result is what it says: the hard cost of its facilities, with β non-decreasing
    // along the log (the resumed steps replace the first run's from the resumed β)
    let positions = model.facility_positions(&resumed.parameters);
    assert!((resumed.hard.cost - model.hard_cost(&positions)).abs() < 1e-9 * km.cost);
    assert!(resumed.log.windows(2).all(|w| w[0].beta <= w[1].beta));
    assert_eq!(
        resumed.log.last().unwrap().beta,
        AnnealSettings::default().beta_max
    );
    assert_eq!(resumed.log.last().unwrap().distinct_positions, 5);
}

#[test]
fn the_polished_cells_are_a_stationary_point_of_the_hard_cost() {
    let users = uniform(100, 100.0, 111);
    let net = RelayNetwork::small_cells(&users, [0.0, 0.0], 4).unwrap();
    let result = Annealer::new(&net).run().unwrap();
    let cells = net.relay_positions(&result.parameters);
    // the routes are optimal for the cells: an independent classical solve agrees
    let classical = shortest_path_cost(&net, &cells).unwrap();
    assert!(
        (classical.cost - result.hard.cost).abs() <= 1e-12 * classical.cost,
        "{} vs {}",
        classical.cost,
        result.hard.cost
    );
    // and the cells are optimal for the routes: each sits at the flow-weighted centroid of
    // the nodes it exchanges traffic with (users 1 each, cells their through-flow, the base)
    let n = users.len();
    let next = |s: usize| result.hard.policy[s].map(|a| net.target(a));
    let mut flow = vec![0.0; net.num_states()];
    for i in 0..n {
        let mut s = i;
        flow[s] += 1.0;
        while let Some(t) = next(s) {
            if t == net.base_state() {
                break;
            }
            s = t;
            flow[s] += 1.0;
        }
    }
    let position = |s: usize| {
        if s < n {
            users[s]
        } else if s == net.base_state() {
            net.base()
        } else {
            cells[(0..cells.len()).find(|&j| net.relay_state(j) == s).unwrap()]
        }
    };
    for (j, y) in cells.iter().enumerate() {
        let sj = net.relay_state(j);
        let (mut sum, mut weight) = ([0.0, 0.0], 0.0);
        for (s, &f) in flow.iter().enumerate() {
            if s != sj && next(s) == Some(sj) && f > 0.0 {
                let p = position(s);
                sum = [sum[0] + f * p[0], sum[1] + f * p[1]];
                weight += f;
            }
        }
        if flow[sj] > 0.0 {
            let p = position(next(sj).unwrap());
            sum = [sum[0] + flow[sj] * p[0], sum[1] + flow[sj] * p[1]];
            weight += flow[sj];
        }
        assert!(weight > 0.0, "cell {j} carries no traffic");
        let c = [sum[0] / weight, sum[1] / weight];
        assert!(
            (c[0] - y[0]).abs() < 1e-9 && (c[1] - y[1]).abs() < 1e-9,
            "cell {j} at {y:?}, centroid {c:?}"
        );
    }
    // so the best of 10 hard local descents cannot be ahead of it by more than rounding
    let descent = local_descent(&net, &DescentSettings::default()).unwrap();
    assert!(
        result.hard.cost <= descent.cost * (1.0 + 1e-12),
        "{} vs {}",
        result.hard.cost,
        descent.cost
    );
}

/// `exp(−d²/R²)(1 − α h)` of the rain model's links (`models/uav-rain.json`: R = 4, edge
/// w = 0.3), `h = σ((r² − ‖m − c‖²)/(2 r w))` at the link's midpoint `m`, `[c, r, α]` the
/// rain cell.
fn rain_link(x: [f64; 2], y: [f64; 2], rain: &[f64]) -> f64 {
    let (range, edge) = (4.0, 0.3);
    let d2 = (x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2);
    let m = [0.5 * (x[0] + y[0]), 0.5 * (x[1] + y[1])];
    let (r, alpha) = (rain[2], rain[3]);
    let from_centre = (m[0] - rain[0]).powi(2) + (m[1] - rain[1]).powi(2);
    let h = 1.0 / (1.0 + (-(r * r - from_centre) / (2.0 * r * edge)).exp());
    (-d2 / (range * range)).exp() * (1.0 - alpha * h)
}

#[test]
fn the_rain_model_annealed_from_its_file_keeps_every_user_in_range() {
    use parasdm::format::{self, ModelFile};
    use parasdm::Owner;
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/models/uav-rain.json");
    let Ok(ModelFile::Tabular(file)) = format::load(path) else {
        panic!("{path} is a tabular file");
    };
    let model = file.compile().unwrap();
    let settings = format::anneal_settings_from(file.solver.as_ref());
    let result = Annealer::new(&model).settings(settings).run().unwrap();
    // states: three users, two UAVs, the base; actions: to UAV 1, to UAV 2, to the base
    let p = &result.parameters;
    let at = |s: usize| {
        let r = p.block_range(Owner::State(s)).unwrap();
        [p.as_slice()[r.start], p.as_slice()[r.start + 1]]
    };
    let rain = p.environment(0);
    let (gamma, base) = (0.95, at(5));
    // the hard policy's discounted cost by hand: a hop costs 0.5, plus 0.1 d² when it
    // succeeds; a failed hop stays and is retried
    let hop = |x: [f64; 2], y: [f64; 2], next_value: f64| {
        let q = rain_link(x, y, rain);
        let d2 = (x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2);
        (
            (0.5 + q * (0.1 * d2 + gamma * next_value)) / (1.0 - gamma * (1.0 - q)),
            q,
        )
    };
    let mut total = 0.0;
    for user in 0..3 {
        let uav = match result.hard.policy[user] {
            Some(a) if a < 2 => 3 + a,
            other => panic!("user {user} takes {other:?}"),
        };
        assert_eq!(result.hard.policy[uav], Some(2));
        let (uav_value, q_base) = hop(at(uav), base, 0.0);
        let (value, q_user) = hop(at(user), at(uav), uav_value);
        // in range: every hop on the route gets through at least one time in five
        assert!(
            q_user >= 0.2 && q_base >= 0.2,
            "user {user}: links {q_user}, {q_base}"
        );
        // so the expected attempts to reach the base stay below 10
        assert!(1.0 / q_user + 1.0 / q_base < 10.0);
        total += value;
    }
    assert!(
        (result.hard.cost - total).abs() < 1e-9 * total,
        "{} vs {total}",
        result.hard.cost
    );
    // out of range every user would retry for ever: 0.5 / (1 − γ) = 10 each
    assert!(result.hard.cost < 0.5 * 30.0, "{}", result.hard.cost);
    assert!(
        result
            .notes
            .iter()
            .any(|n| n.contains("depend on the parameters")),
        "{:?}",
        result.notes
    );
}
