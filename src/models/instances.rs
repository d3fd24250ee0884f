//! Seeded point sets for the bundled models.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `n` points uniform in the square `[0, side]²`.
pub fn uniform(n: usize, side: f64, seed: u64) -> Vec<[f64; 2]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| [side * rng.random::<f64>(), side * rng.random::<f64>()])
        .collect()
}

/// `n` points in `clusters` Gaussian blobs of standard deviation `sigma`, centres uniform in
/// `[0, side]²` (Box–Muller normals).
pub fn gaussian_clusters(
    n: usize,
    clusters: usize,
    side: f64,
    sigma: f64,
    seed: u64,
) -> Vec<[f64; 2]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let clusters = clusters.max(1);
    let centres: Vec<[f64; 2]> = (0..clusters)
        .map(|_| [side * rng.random::<f64>(), side * rng.random::<f64>()])
        .collect();
    (0..n)
        .map(|i| {
            let c = centres[i % clusters];
            let (u1, u2) = (1.0 - rng.random::<f64>(), rng.random::<f64>());
            let r = sigma * (-2.0 * u1.ln()).sqrt();
            let t = std::f64::consts::TAU * u2;
            [c[0] + r * t.cos(), c[1] + r * t.sin()]
        })
        .collect()
}

/// Centroid of a point set (the origin for an empty one).
pub fn centroid(points: &[[f64; 2]]) -> [f64; 2] {
    let n = points.len().max(1) as f64;
    let (x, y) = points
        .iter()
        .fold((0.0, 0.0), |(x, y), p| (x + p[0], y + p[1]));
    [x / n, y / n]
}
