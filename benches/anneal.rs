//! Benchmark harness of deterministic annealing: prints markdown tables.
//!
//! ```text
//! cargo bench --bench anneal                          # every section
//! cargo bench --bench anneal -- clustering            # some sections
//! cargo bench --bench anneal -- cells --users=100     # a quick run
//! RAYON_NUM_THREADS=1 cargo bench --bench anneal -- scale
//! ```
//!
//! Sections:
//! * `clustering`: the hard cost `J_DA` of single annealing runs against the best of 10
//!   k-means++ restarts `J_KM` on seeded Gaussian-cluster instances (1,000 and 10,000 points, K = 5, 10, 20);
//! * `sweep`: the quality sweep, single annealing runs (perturbation seed 0) against the best
//!   of 10 k-means++ restarts on seeded instances of 1,000 to 10,000 points, K = 5 to 20, two
//!   layouts: blobs uniform in the square (`uniform`) and blobs in pairs 0.6 σ apart
//!   (`paired`, each pair one elongated blob), several instance seeds each; every
//!   instance's ratio `J_DA / J_KM` and the worst one (`--sweep-max=N` drops the instances
//!   of more than N points);
//! * `cells`: annealed small-cell hard cost against (a) direct routing, (b) k-means cells +
//!   shortest paths, (c) hard local descent from 10 random starts (100 and 1,000 users,
//!   4 to 20 cells);
//! * `scale`: wall time of annealing 1,000 users and 20 cells (run with one rayon thread);
//! * `routes`: the whole anneal solved by strongly connected components against the
//!   whole-model route and against plain centroid rounds (no acceleration, the rounds
//!   before `AnnealSettings::acceleration_depth`), in the same run, on clustering (the last of `--points`, the last of
//!   `--k`: 10,000 points, K = 20) and small cells (the last of `--users` and `--cells`:
//!   1,000 users, 20 cells), with the best of 10 k-means++ restarts beside clustering (run
//!   with one rayon thread); `--variants=N` runs only the first N of the three variants,
//!   `--instances=clustering` (or `cells`) only one of the two instances.
//!
//! `--users=a,b` replaces the user counts of `cells`, `--points=a,b` the point counts of
//! `clustering`, `--cells=a,b` the cell counts of `cells` and `--k=a,b` the K of `clustering`.
//! Annealing settings: `--beta-min=`, `--beta-max=`, `--growth=`, `--perturbation=`,
//! `--rounds=` (centroid rounds per β), `--tolerance=` (their stopping tolerance, relative
//! to the spread), `--depth=` (depth of the Anderson acceleration of
//! the centroid rounds, 0: plain rounds), `--lu` / `--krylov` (policy-evaluation solver);
//! `--seeds=N` runs clustering with perturbation seeds 0..N and reports every single-run
//! ratio (seed 0, the worst and the best in the table, all of them below it); `--spread-init` starts the facilities at
//! farthest-point positions instead of the centroid; `--random-split` kicks every
//! facility at random instead of the mass-constrained splitting (the previous method); `--no-resume` does not resume annealing after a relocation
//! (the method before `AnnealSettings::resume_after_relocation`). `ANNEAL_LOG=1` prints every β step of
//! every run on stderr.

use parasdm::anneal::{AnnealResult, AnnealSettings, Annealer, Splitting};
use parasdm::models::baselines::{
    direct_cost, kmeans, kmeans_cells, local_descent, DescentSettings, KMeansSettings,
};
use parasdm::models::clustering::Clustering;
use parasdm::models::instances::{gaussian_clusters, paired_clusters, uniform};
use parasdm::models::relay::{spread_out, RelayNetwork};
use parasdm::Decomposition;
use std::time::Instant;

struct Options {
    sections: Vec<String>,
    users: Vec<usize>,
    points: Vec<usize>,
    cells: Vec<usize>,
    k: Vec<usize>,
    settings: AnnealSettings,
    spread_init: bool,
    seeds: u64,
    sweep_max: usize,
    /// `routes`: how many of its variants to run per instance (all three by default).
    variants: usize,
    /// `routes`: the instances to run (`clustering`, `cells`; both by default).
    instances: Vec<String>,
}

fn list(value: &str) -> Vec<usize> {
    value
        .split(',')
        .filter_map(|x| x.trim().parse().ok())
        .collect()
}

fn options() -> Options {
    let mut o = Options {
        sections: Vec::new(),
        users: vec![100, 1000],
        points: vec![1000, 10_000],
        cells: vec![4, 8, 12, 16, 20],
        k: vec![5, 10, 20],
        // β from 1e-4 (the driver raises it to the smallest usable β at γ = 1) to 1e4 by
        // τ = 1.5, perturbation 1e-3 of the spread, at most 100 centroid rounds per β
        settings: AnnealSettings::default().beta_min(1e-4),
        spread_init: false,
        seeds: 1,
        sweep_max: usize::MAX,
        variants: usize::MAX,
        instances: vec!["clustering".into(), "cells".into()],
    };
    for arg in std::env::args().skip(1) {
        if let Some(v) = arg.strip_prefix("--users=") {
            o.users = list(v);
        } else if let Some(v) = arg.strip_prefix("--points=") {
            o.points = list(v);
        } else if let Some(v) = arg.strip_prefix("--cells=") {
            o.cells = list(v);
        } else if let Some(v) = arg.strip_prefix("--k=") {
            o.k = list(v);
        } else if let Some(v) = arg.strip_prefix("--beta-min=") {
            o.settings.beta_min = v.parse().expect("a number");
        } else if let Some(v) = arg.strip_prefix("--beta-max=") {
            o.settings.beta_max = v.parse().expect("a number");
        } else if let Some(v) = arg.strip_prefix("--growth=") {
            o.settings.growth = v.parse().expect("a number");
        } else if let Some(v) = arg.strip_prefix("--perturbation=") {
            o.settings.perturbation = v.parse().expect("a number");
        } else if let Some(v) = arg.strip_prefix("--rounds=") {
            o.settings.max_parameter_iterations = v.parse().expect("a count");
        } else if let Some(v) = arg.strip_prefix("--tolerance=") {
            o.settings.parameter_tolerance = v.parse().expect("a number");
        } else if let Some(v) = arg.strip_prefix("--depth=") {
            o.settings.acceleration_depth = v.parse().expect("a count");
        } else if let Some(v) = arg.strip_prefix("--seeds=") {
            o.seeds = v.parse().expect("a count");
        } else if let Some(v) = arg.strip_prefix("--sweep-max=") {
            o.sweep_max = v.parse().expect("a count");
        } else if let Some(v) = arg.strip_prefix("--variants=") {
            o.variants = v.parse().expect("a count");
        } else if let Some(v) = arg.strip_prefix("--instances=") {
            o.instances = v.split(',').map(str::to_string).collect();
        } else if arg == "--no-resume" {
            o.settings.resume_after_relocation = false;
        } else if arg == "--random-split" {
            o.settings.splitting = Splitting::Random;
        } else if arg == "--spread-init" {
            o.spread_init = true;
        } else if arg == "--lu" {
            o.settings.soft.linear_solver = parasdm::soft::LinearSolver::SparseLu;
        } else if arg == "--krylov" {
            o.settings.soft.linear_solver = parasdm::soft::LinearSolver::Krylov;
        } else if !arg.starts_with('-') {
            o.sections.push(arg);
        }
    }
    o
}

fn timed<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let start = Instant::now();
    let out = f();
    (out, start.elapsed().as_secs_f64())
}

fn run_anneal(model: &dyn parasdm::ParaSdm, settings: &AnnealSettings) -> (AnnealResult, f64) {
    let verbose = std::env::var("ANNEAL_LOG").is_ok();
    let mut last = Instant::now();
    let (r, t) = timed(|| {
        let annealer = Annealer::new(model).settings(*settings);
        annealer
            .observer(|s| {
                if verbose {
                    eprintln!(
                        "{:.3e} F0 {:.6e} F {:.6e} hard {:?} it {} pos {} move {:.3e} t {:.3}",
                        s.beta,
                        s.free_energy_start,
                        s.free_energy,
                        s.hard_cost,
                        s.parameter_iterations,
                        s.distinct_positions,
                        s.parameter_move,
                        last.elapsed().as_secs_f64()
                    );
                    last = Instant::now();
                }
            })
            .run()
    });
    (r.expect("annealing succeeds"), t)
}

/// One annealing run per perturbation seed 0, 1, …, `o.seeds - 1`: hard costs and wall times.
fn seeded_anneals(model: &dyn parasdm::ParaSdm, o: &Options) -> Vec<(f64, f64)> {
    (0..o.seeds.max(1))
        .map(|seed| {
            let settings = o.settings.seed(seed);
            let (r, t) = run_anneal(model, &settings);
            (r.hard.cost, t)
        })
        .collect()
}

fn clustering(o: &Options) {
    let n_seeds = o.seeds.max(1);
    println!(
        "## Clustering: single annealing runs (seeds 0..{n_seeds}) vs best of 10 k-means++ restarts\n"
    );
    println!(
        "| points | K | J_KM | t_KM (s) | J_DA seed 0 | mean t_DA (s) | J_DA / J_KM seed 0 | worst | best | runs with J_DA > J_KM |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    let mut all = Vec::new();
    for &n in &o.points {
        for &k in &o.k {
            let points = gaussian_clusters(n, k, 100.0, 4.0, 7 + n as u64 + k as u64);
            let model = if o.spread_init {
                Clustering::with_facilities(&points, spread_out(&points, k))
            } else {
                Clustering::new(&points, k)
            }
            .expect("valid instance");
            let (km, t_km) = timed(|| kmeans(&points, k, &KMeansSettings::default()));
            let km = km.expect("k-means runs");
            let runs = seeded_anneals(&model, o);
            let ratios: Vec<f64> = runs.iter().map(|(j, _)| j / km.cost).collect();
            let worst = ratios.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let best = ratios.iter().copied().fold(f64::INFINITY, f64::min);
            let mean_t = runs.iter().map(|(_, t)| t).sum::<f64>() / runs.len() as f64;
            let above = runs.iter().filter(|(j, _)| *j > km.cost).count();
            println!(
                "| {n} | {k} | {:.2} | {t_km:.3} | {:.2} | {mean_t:.2} | {:.6} | {worst:.6} | {best:.6} | {above} of {} |",
                km.cost, runs[0].0, ratios[0], runs.len()
            );
            all.push((n, k, ratios));
        }
    }
    println!("\nSingle-run ratios J_DA / J_KM by seed (1 - ratio in parentheses):\n");
    for (n, k, ratios) in all {
        let list: Vec<String> = ratios
            .iter()
            .map(|r| format!("{r:.6} ({:.1e})", 1.0 - r))
            .collect();
        println!("- {n} points, K = {k}: {}", list.join(", "));
    }
    println!();
}

/// The instances of the quality sweep: (points, K, layout, instance seed).
fn sweep_instances(max_points: usize) -> Vec<(usize, usize, &'static str, u64)> {
    let mut out = Vec::new();
    for (n, seeds) in [(1000, 1..=3), (3000, 1..=2)] {
        for k in [5, 10, 20] {
            for layout in ["uniform", "paired"] {
                out.extend(seeds.clone().map(|seed| (n, k, layout, seed)));
            }
        }
    }
    out.extend(["uniform", "paired"].map(|layout| (10_000, 20, layout, 1)));
    out.retain(|&(n, ..)| n <= max_points);
    out
}

fn sweep(o: &Options) {
    println!(
        "## Quality sweep: single annealing runs (seed 0) vs best of 10 k-means++ restarts (σ = 4, [0, 100]², paired blobs 0.6 σ apart)\n"
    );
    println!(
        "| points | K | layout | instance seed | J_KM | t_KM (s) | J_DA | t_DA (s) | J_DA / J_KM |"
    );
    println!("|---:|---:|---|---:|---:|---:|---:|---:|---:|");
    let mut worst: (f64, String) = (f64::NEG_INFINITY, String::new());
    let (mut above, mut total, mut t_total) = (0, 0, 0.0);
    for (n, k, layout, seed) in sweep_instances(o.sweep_max) {
        let instance_seed = 1000 * seed + n as u64 + k as u64;
        let points = match layout {
            "paired" => paired_clusters(n, k, 100.0, 4.0, 0.6, instance_seed),
            _ => gaussian_clusters(n, k, 100.0, 4.0, instance_seed),
        };
        let model = Clustering::new(&points, k).expect("valid instance");
        let (km, t_km) = timed(|| kmeans(&points, k, &KMeansSettings::default()));
        let km = km.expect("k-means runs");
        let (r, t) = run_anneal(&model, &o.settings);
        let ratio = r.hard.cost / km.cost;
        println!(
            "| {n} | {k} | {layout} | {seed} | {:.4} | {t_km:.3} | {:.4} | {t:.2} | {ratio:.6} |",
            km.cost, r.hard.cost
        );
        if ratio > worst.0 {
            worst = (ratio, format!("{n} points, K = {k}, {layout}, seed {seed}"));
        }
        above += usize::from(ratio > 1.0);
        total += 1;
        t_total += t;
    }
    println!(
        "\nWorst ratio {:.6} ({}); {above} of {total} instances above 1; annealing time {t_total:.1} s in all.\n",
        worst.0, worst.1
    );
}

/// A seeded small-cell instance: users uniform in [0, 100]², base at a corner.
fn cell_instance(users: usize, cells: usize) -> RelayNetwork {
    let points = uniform(users, 100.0, 11 + users as u64);
    RelayNetwork::small_cells(&points, [0.0, 0.0], cells).expect("valid instance")
}

fn cells(o: &Options) {
    println!("## Small cells: annealing vs (a) direct, (b) k-means + shortest paths, (c) local descent\n");
    println!(
        "| users | cells | J_DA | t_DA (s) | (a) direct | (b) k-means | t_b (s) | (c) descent | t_c (s) | J_DA / best baseline | J_DA / best − 1 |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for &n in &o.users {
        for &k in &o.cells {
            let net = cell_instance(n, k);
            let (result, t_da) = run_anneal(&net, &o.settings);
            let a = direct_cost(&net);
            let (b, t_b) = timed(|| kmeans_cells(&net, &KMeansSettings::default()));
            let b = b.expect("k-means baseline").cost;
            let (c, t_c) = timed(|| local_descent(&net, &DescentSettings::default()));
            let c = c.expect("descent baseline").cost;
            let best = a.min(b).min(c);
            println!(
                "| {n} | {k} | {:.1} | {t_da:.2} | {a:.1} | {b:.1} | {t_b:.3} | {c:.1} | {t_c:.3} | {:.4} | {:.1e} |",
                result.hard.cost,
                result.hard.cost / best,
                result.hard.cost / best - 1.0
            );
        }
    }
    println!();
}

fn scale(o: &Options) {
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "unset".into());
    println!("## Scale: 1,000 users, 20 cells (RAYON_NUM_THREADS = {threads})\n");
    let net = cell_instance(1000, 20);
    let (result, t) = run_anneal(&net, &o.settings);
    let rounds: usize = result.log.iter().map(|s| s.parameter_iterations).sum();
    println!("| β steps | parameter rounds | hard cost | wall time (s) |");
    println!("|---:|---:|---:|---:|");
    println!(
        "| {} | {rounds} | {:.1} | {t:.2} |\n",
        result.log.len(),
        result.hard.cost
    );
}

fn routes(o: &Options) {
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "unset".into());
    println!("## Routes: by components vs the whole model (RAYON_NUM_THREADS = {threads})\n");
    println!("| instance | route | β steps | centroid rounds | wall time (s) | hard cost | time / first row | hard cost / first row |");
    println!("|---|---|---:|---:|---:|---:|---:|---:|");
    let (n, k) = (
        *o.points.last().unwrap_or(&10_000),
        *o.k.last().unwrap_or(&20),
    );
    let points = gaussian_clusters(n, k, 100.0, 4.0, 7 + n as u64 + k as u64);
    let clustering = Clustering::new(&points, k).expect("valid instance");
    let (users, cells) = (
        *o.users.last().unwrap_or(&1000),
        *o.cells.last().unwrap_or(&20),
    );
    let net = cell_instance(users, cells);
    let instances: [(&str, String, &dyn parasdm::ParaSdm); 2] = [
        (
            "clustering",
            format!("clustering {n} points, K = {k}"),
            &clustering,
        ),
        (
            "cells",
            format!("small cells {users} users, {cells} cells"),
            &net,
        ),
    ];
    for (_, name, model) in instances
        .into_iter()
        .filter(|(key, _, _)| o.instances.iter().any(|i| i == key))
    {
        let mut first: Option<(f64, f64)> = None;
        let variants = [
            (Decomposition::Components, o.settings.acceleration_depth),
            (Decomposition::Components, 0),
            (Decomposition::WholeModel, o.settings.acceleration_depth),
        ];
        for &(route, depth) in variants.iter().take(o.variants) {
            let mut settings = o.settings.acceleration_depth(depth);
            settings.soft = settings.soft.decomposition(route);
            let (r, t) = run_anneal(model, &settings);
            let (t0, j0) = *first.get_or_insert((t, r.hard.cost));
            let rounds: usize = r.log.iter().map(|s| s.parameter_iterations).sum();
            println!(
                "| {name} | {route:?}, depth {depth} | {} | {rounds} | {t:.3} | {:.4} | {:.2} | {:.9} |",
                r.log.len(),
                r.hard.cost,
                t / t0,
                r.hard.cost / j0
            );
        }
    }
    let (km, t_km) = timed(|| kmeans(&points, k, &KMeansSettings::default()));
    let km = km.expect("k-means runs");
    println!(
        "\nBest of 10 k-means++ restarts on the clustering instance: J_KM = {:.4} in {t_km:.3} s.\n",
        km.cost
    );
}

fn main() {
    let o = options();
    let wants = |s: &str| o.sections.is_empty() || o.sections.iter().any(|x| x == s);
    if wants("clustering") {
        clustering(&o);
    }
    if wants("sweep") {
        sweep(&o);
    }
    if wants("cells") {
        cells(&o);
    }
    if wants("scale") {
        scale(&o);
    }
    if wants("routes") {
        routes(&o);
    }
}
