//! Classical baselines on instances whose answers are known by hand.

use parasdm::models::baselines::{
    direct_cost, kmeans, kmeans_cells, kmeans_plus_plus, lloyd, local_descent, shortest_path_cost,
    DescentSettings, KMeansSettings,
};
use parasdm::models::relay::RelayNetwork;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Three blobs of four points (a unit cross around each centre) far apart.
fn blobs() -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let centres = vec![[0.0, 0.0], [50.0, 0.0], [0.0, 80.0]];
    let mut points = Vec::new();
    for c in &centres {
        for d in [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]] {
            points.push([c[0] + d[0], c[1] + d[1]]);
        }
    }
    (points, centres)
}

#[test]
fn kmeans_finds_the_blob_centres() {
    let (points, centres) = blobs();
    let best = kmeans(&points, 3, &KMeansSettings::default()).unwrap();
    // each point is at distance 1 from its blob's centre
    assert!((best.cost - 12.0).abs() < 1e-9, "{}", best.cost);
    let mut got = best.centres.clone();
    got.sort_by(|a, b| (a[0] + 2.0 * a[1]).total_cmp(&(b[0] + 2.0 * b[1])));
    for (g, c) in got.iter().zip(&centres) {
        assert!((g[0] - c[0]).abs() < 1e-12 && (g[1] - c[1]).abs() < 1e-12);
    }
    // points of one blob share a centre, different blobs do not
    for b in 0..3 {
        let a = &best.assignment[4 * b..4 * b + 4];
        assert!(a.iter().all(|&x| x == a[0]));
    }
    assert_ne!(best.assignment[0], best.assignment[4]);
    assert_ne!(best.assignment[4], best.assignment[8]);
}

#[test]
fn lloyd_steps_by_hand() {
    // points 0, 2 (left) and 10, 12 (right) on a line; centres start at 0 and 2
    let points = [[0.0, 0.0], [2.0, 0.0], [10.0, 0.0], [12.0, 0.0]];
    let r = lloyd(&points, vec![[0.0, 0.0], [2.0, 0.0]], 100);
    // first assignment {0}, {2, 10, 12} → centres 0 and 8; then {0, 2}, {10, 12} → 1 and 11
    assert_eq!(r.centres, vec![[1.0, 0.0], [11.0, 0.0]]);
    assert_eq!(r.assignment, vec![0, 0, 1, 1]);
    assert!((r.cost - 4.0).abs() < 1e-12);
    // a centre far from every point keeps its position
    let r = lloyd(&points, vec![[6.0, 0.0], [100.0, 100.0]], 100);
    assert_eq!(r.centres[1], [100.0, 100.0]);
    assert_eq!(r.centres[0], [6.0, 0.0]);
    assert!((r.cost - (36.0 + 16.0 + 16.0 + 36.0)).abs() < 1e-12);
}

#[test]
fn kmeans_plus_plus_never_repeats_a_chosen_point() {
    let points = [[0.0, 0.0], [1.0, 0.0], [5.0, 5.0], [9.0, 1.0], [3.0, 7.0]];
    for seed in 0..20 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut seeds = kmeans_plus_plus(&points, 5, &mut rng);
        // a chosen point has D² = 0, so all five distinct points are picked
        seeds.sort_by(|a, b| a[0].total_cmp(&b[0]));
        let mut sorted = points.to_vec();
        sorted.sort_by(|a, b| a[0].total_cmp(&b[0]));
        assert_eq!(seeds, sorted, "seed {seed}");
    }
}

#[test]
fn kmeans_rejects_bad_input() {
    let s = KMeansSettings::default();
    assert!(kmeans(&[], 2, &s).is_err());
    assert!(kmeans(&[[0.0, 0.0]], 0, &s).is_err());
    assert!(kmeans(&[[0.0, f64::NAN]], 1, &s).is_err());
    let none = KMeansSettings { restarts: 0, ..s };
    assert!(kmeans(&[[0.0, 0.0]], 1, &none).is_err());
}

#[test]
fn direct_routing_cost_by_hand() {
    let net = RelayNetwork::small_cells(&[[0.0, 0.0], [3.0, 4.0]], [3.0, 0.0], 1).unwrap();
    assert_eq!(direct_cost(&net), 9.0 + 16.0);
}

#[test]
fn shortest_paths_use_multi_hop_routes_where_they_pay() {
    // user (0,0), base (3,0), cells (1,0) and (2,0): user → cell 1 → cell 2 → base costs 3
    // (direct 9, through one cell 1 + 4 = 5)
    let net = RelayNetwork::small_cells(&[[0.0, 0.0]], [3.0, 0.0], 2).unwrap();
    let h = shortest_path_cost(&net, &[[1.0, 0.0], [2.0, 0.0]]).unwrap();
    assert!((h.cost - 3.0).abs() < 1e-12, "{}", h.cost);
    assert_eq!(h.policy[0], Some(0));
    assert_eq!(h.policy[net.relay_state(0)], Some(1));
    assert_eq!(h.policy[net.relay_state(1)], Some(net.base_action()));
    assert!(shortest_path_cost(&net, &[[1.0, 0.0]]).is_err());
    assert!(shortest_path_cost(&net, &[[1.0, 0.0], [f64::INFINITY, 0.0]]).is_err());
}

#[test]
fn kmeans_cells_by_hand() {
    // users (2,0), (4,0), base at the origin, one cell: k-means puts it at (3,0). Then the
    // user at 4 goes through it (1 + 9 = 10 < 16), the user at 2 goes direct (4 < 1 + 9)
    let net = RelayNetwork::small_cells(&[[2.0, 0.0], [4.0, 0.0]], [0.0, 0.0], 1).unwrap();
    let b = kmeans_cells(&net, &KMeansSettings::default()).unwrap();
    assert_eq!(b.cells, vec![[3.0, 0.0]]);
    assert!((b.cost - 14.0).abs() < 1e-12, "{}", b.cost);
}

#[test]
fn local_descent_finds_the_evenly_spaced_chain() {
    // one user at (0,0), base at (3,0), two cells: the optimum is the chain through (1,0)
    // and (2,0), three hops of length 1
    let net = RelayNetwork::small_cells(&[[0.0, 0.0]], [3.0, 0.0], 2).unwrap();
    let c = local_descent(&net, &DescentSettings::default()).unwrap();
    assert!((c.cost - 3.0).abs() < 1e-9, "{c:?}");
    let mut xs: Vec<[f64; 2]> = c.cells.clone();
    xs.sort_by(|a, b| a[0].total_cmp(&b[0]));
    for (x, want) in xs.iter().zip([1.0, 2.0]) {
        assert!((x[0] - want).abs() < 1e-6 && x[1].abs() < 1e-6, "{xs:?}");
    }
    // one cell between a user and the base: the midpoint, cost 2
    let net = RelayNetwork::small_cells(&[[0.0, 0.0]], [2.0, 0.0], 1).unwrap();
    let c = local_descent(&net, &DescentSettings::default()).unwrap();
    assert!((c.cost - 2.0).abs() < 1e-9 && (c.cells[0][0] - 1.0).abs() < 1e-6);
    let none = DescentSettings {
        starts: 0,
        ..DescentSettings::default()
    };
    assert!(local_descent(&net, &none).is_err());
}
