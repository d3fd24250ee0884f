//! Runs every example program's `main` inside the test suite.

#[path = "../examples/autonomy_clustering.rs"]
mod autonomy_clustering;
#[path = "../examples/capacity.rs"]
mod capacity;
#[path = "../examples/capacity_uav.rs"]
mod capacity_uav;
#[path = "../examples/clustering.rs"]
mod clustering;
#[path = "../examples/export_mdp.rs"]
mod export_mdp;
#[path = "../examples/lossy_relay.rs"]
mod lossy_relay;
#[path = "../examples/moving_uavs.rs"]
mod moving_uavs;
#[path = "../examples/small_cells.rs"]
mod small_cells;
#[path = "../examples/uav_rain.rs"]
mod uav_rain;

#[test]
fn lossy_relay_example() {
    lossy_relay::main().unwrap();
}

#[test]
fn small_cells_example() {
    small_cells::main().unwrap();
}

#[test]
fn moving_uavs_example() {
    moving_uavs::main().unwrap();
}

#[test]
fn clustering_example() {
    clustering::main().unwrap();
}

#[test]
fn capacity_example() {
    capacity::main().unwrap();
}

#[test]
fn export_mdp_example() {
    // writes a 1000-state model into a fresh temporary directory and checks parasdm's
    // solvers against each other
    export_mdp::main().unwrap();
}

#[test]
fn export_mdp_round_trips_every_bundled_model() {
    // file -> peers' arrays -> tabular file -> the same arrays and values
    let dir = std::env::temp_dir().join(format!("parasdm-round-trip-{}", std::process::id()));
    let mut files: Vec<_> = std::fs::read_dir("models")
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    assert!(files.len() >= 10, "bundled models: {files:?}");
    for (i, file) in files.iter().enumerate() {
        let trip = export_mdp::round_trip(file, &dir.join(i.to_string()))
            .unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        assert!(trip.rows >= trip.states - 1, "{}", file.display());
        assert!(trip.max_abs_diff <= 1e-9);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn capacity_uav_example() {
    capacity_uav::main().unwrap();
}

#[test]
fn uav_rain_example() {
    uav_rain::main().unwrap();
}

#[test]
fn autonomy_clustering_example() {
    autonomy_clustering::main().unwrap();
}
