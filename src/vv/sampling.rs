//! Scenario samplers of the harness on the unit cube (the service maps a point to
//! the per-parameter `[min, max]` of a range): the Halton low-discrepancy sequence
//! (range mode) and an adaptive cross-entropy-style sampler (boundary mode, in the
//! spirit of VerifAI's cross-entropy falsification sampler): an axis-aligned
//! truncated Gaussian refitted after every batch to the elite points — those whose
//! predictions were the least confident or the most wrong ([`interest_score`]) —
//! smoothed with the previous fit so it never collapses.

use rand::Rng;
use rand_distr::{Distribution, Normal};

const PRIMES: [u64; 32] = [
    2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53, 59, 61, 67, 71, 73, 79, 83, 89, 97,
    101, 103, 107, 109, 113, 127, 131,
];

/// The radical inverse of `index` in `base` (one Halton coordinate), in [0, 1).
pub fn halton(index: u64, base: u64) -> f64 {
    let mut f = 1.0;
    let mut r = 0.0;
    let mut i = index;
    while i > 0 {
        f /= base as f64;
        r += f * (i % base) as f64;
        i /= base;
    }
    r
}

/// Point `index` of the `dims`-dimensional Halton sequence (bases: the first primes;
/// at most 32 dimensions, the rest repeat the bases shifted by ½).
pub fn halton_point(index: u64, dims: usize) -> Vec<f64> {
    (0..dims)
        .map(|d| {
            let v = halton(index + 1, PRIMES[d % PRIMES.len()]);
            if d >= PRIMES.len() {
                (v + 0.5).fract()
            } else {
                v
            }
        })
        .collect()
}

/// How interesting a finished item is to the boundary search: the absolute error
/// of the success prediction plus half its lack of confidence (`1 − |2p − 1|`), in
/// [0, 1.5]. High where the competency model is unsure or wrong.
pub fn interest_score(p_success: f64, success: bool) -> f64 {
    let y = if success { 1.0 } else { 0.0 };
    let p = p_success.clamp(0.0, 1.0);
    (p - y).abs() + 0.5 * (1.0 - (2.0 * p - 1.0).abs())
}

/// Axis-aligned truncated Gaussian over the unit cube, refitted to elites.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct CrossEntropySampler {
    /// Mean per dimension.
    pub mean: Vec<f64>,
    /// Standard deviation per dimension.
    pub std: Vec<f64>,
}

/// Smallest standard deviation the refit keeps (so sampling never collapses).
pub const MIN_STD: f64 = 0.05;

impl CrossEntropySampler {
    /// The initial (near-uniform) sampler: mean ½, std ½ per dimension.
    pub fn new(dims: usize) -> Self {
        Self {
            mean: vec![0.5; dims],
            std: vec![0.5; dims],
        }
    }

    /// One point in [0, 1]^d (rejection per coordinate, then clamped).
    pub fn sample(&self, rng: &mut impl Rng) -> Vec<f64> {
        self.mean
            .iter()
            .zip(&self.std)
            .map(|(&m, &s)| {
                let n = Normal::new(m, s.max(1e-6)).unwrap_or(Normal::new(0.5, 0.5).unwrap());
                for _ in 0..64 {
                    let v = n.sample(rng);
                    if (0.0..=1.0).contains(&v) {
                        return v;
                    }
                }
                rng.random::<f64>()
            })
            .collect()
    }

    /// Refits to the `elite` fraction of `points` with the highest `scores`,
    /// smoothing: new = α·elite fit + (1 − α)·old. Does nothing without points.
    pub fn update(&mut self, points: &[Vec<f64>], scores: &[f64], elite: f64, alpha: f64) {
        let n = points.len().min(scores.len());
        if n == 0 {
            return;
        }
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
        let k = ((n as f64 * elite.clamp(0.0, 1.0)).ceil() as usize).clamp(1, n);
        let top = &order[..k];
        for d in 0..self.mean.len() {
            let xs: Vec<f64> = top.iter().map(|&i| points[i][d]).collect();
            let m = xs.iter().sum::<f64>() / k as f64;
            let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / k as f64;
            self.mean[d] = alpha * m + (1.0 - alpha) * self.mean[d];
            self.std[d] = (alpha * v.sqrt() + (1.0 - alpha) * self.std[d]).max(MIN_STD);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn halton_matches_the_radical_inverse() {
        assert_eq!(halton(1, 2), 0.5);
        assert_eq!(halton(2, 2), 0.25);
        assert_eq!(halton(3, 2), 0.75);
        assert!((halton(1, 3) - 1.0 / 3.0).abs() < 1e-12);
        assert!((halton(5, 3) - (2.0 / 3.0 + 1.0 / 9.0)).abs() < 1e-12);
        // Low discrepancy: the first 64 points of base 2 fill every 1/64 cell once.
        let mut cells = [0; 64];
        for i in 0..64 {
            cells[(halton(i, 2) * 64.0) as usize] += 1;
        }
        assert!(cells.iter().all(|&c| c == 1));
        assert_eq!(halton_point(0, 2), vec![0.5, 1.0 / 3.0]);
    }

    #[test]
    fn cross_entropy_moves_towards_the_interesting_region() {
        let mut s = CrossEntropySampler::new(2);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..6 {
            let pts: Vec<Vec<f64>> = (0..50).map(|_| s.sample(&mut rng)).collect();
            // Interesting: near (0.8, 0.2).
            let sc: Vec<f64> = pts
                .iter()
                .map(|p| -((p[0] - 0.8).powi(2) + (p[1] - 0.2).powi(2)))
                .collect();
            s.update(&pts, &sc, 0.2, 0.7);
        }
        assert!((s.mean[0] - 0.8).abs() < 0.1, "{s:?}");
        assert!((s.mean[1] - 0.2).abs() < 0.1, "{s:?}");
        assert!(s.std.iter().all(|&v| v >= MIN_STD && v < 0.3), "{s:?}");
        assert!(s.sample(&mut rng).iter().all(|v| (0.0..=1.0).contains(v)));
    }

    #[test]
    fn interest_is_high_when_wrong_or_unsure() {
        assert!(interest_score(0.95, true) < 0.2);
        assert!(interest_score(0.95, false) > 1.0);
        assert!((interest_score(0.5, true) - 1.0).abs() < 1e-12);
    }
}
