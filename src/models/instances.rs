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
    blobs(n, &centres, sigma, &mut rng)
}

/// `n` points in `clusters` Gaussian blobs of standard deviation `sigma` that come in close
/// pairs: the centres of blobs `0, 2, 4, …` are uniform in `[0, side]²`, and blob `2i + 1`
/// is centred `separation · σ` from blob `2i` in a uniform direction (with `separation < 1`
/// the two blobs of a pair overlap into one elongated blob). Points are dealt to the blobs in
/// turn, as in [`gaussian_clusters`].
///
/// ```
/// use parasdm::models::instances::paired_clusters;
/// let points = paired_clusters(4000, 2, 100.0, 4.0, 0.5, 1);
/// // the two blobs' sample means are about 0.5 σ = 2 apart
/// let mean = |parity: usize| {
///     let blob: Vec<_> = points.iter().skip(parity).step_by(2).collect();
///     let n = blob.len() as f64;
///     [blob.iter().map(|p| p[0]).sum::<f64>() / n, blob.iter().map(|p| p[1]).sum::<f64>() / n]
/// };
/// let (a, b) = (mean(0), mean(1));
/// let d = (a[0] - b[0]).hypot(a[1] - b[1]);
/// assert!((d - 2.0).abs() < 0.3, "{d}");
/// ```
pub fn paired_clusters(
    n: usize,
    clusters: usize,
    side: f64,
    sigma: f64,
    separation: f64,
    seed: u64,
) -> Vec<[f64; 2]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let clusters = clusters.max(1);
    let mut centres: Vec<[f64; 2]> = Vec::with_capacity(clusters);
    for j in 0..clusters {
        if j % 2 == 0 {
            centres.push([side * rng.random::<f64>(), side * rng.random::<f64>()]);
        } else {
            let (c, t) = (centres[j - 1], std::f64::consts::TAU * rng.random::<f64>());
            let d = separation * sigma;
            centres.push([c[0] + d * t.cos(), c[1] + d * t.sin()]);
        }
    }
    blobs(n, &centres, sigma, &mut rng)
}

/// `n` points dealt in turn to Gaussian blobs of standard deviation `sigma` about `centres`
/// (Box–Muller normals).
fn blobs(n: usize, centres: &[[f64; 2]], sigma: f64, rng: &mut ChaCha8Rng) -> Vec<[f64; 2]> {
    (0..n)
        .map(|i| {
            let c = centres[i % centres.len()];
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
