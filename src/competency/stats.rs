//! Small numerical toolkit for the assessments: normal and χ² tails, incomplete
//! gamma/beta functions, binomial confidence intervals (Wilson, Clopper–Pearson),
//! empirical quantiles and a seeded bootstrap.
//!
//! Everything is `f64` and dependency-free so results are reproducible bit for bit.
//! Accuracy: `erfc` has a fractional error below 1.2·10⁻⁷ (Numerical Recipes'
//! Chebyshev fit), the incomplete gamma/beta functions converge to ~1e-12.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Complementary error function, fractional error < 1.2e-7 everywhere.
pub fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

/// Standard normal cumulative distribution Φ(x).
pub fn normal_cdf(x: f64) -> f64 {
    0.5 * erfc(-x / std::f64::consts::SQRT_2)
}

/// Two-sided standard-normal tail probability P(|Z| ≥ |z|) = 2(1 − Φ(|z|)).
pub fn normal_two_sided_tail(z: f64) -> f64 {
    erfc(z.abs() / std::f64::consts::SQRT_2).clamp(0.0, 1.0)
}

/// Inverse standard normal CDF (Acklam's rational approximation plus one Halley step).
/// `p` outside (0, 1) gives ±∞.
pub fn normal_quantile(p: f64) -> f64 {
    if p <= 0.0 {
        return f64::NEG_INFINITY;
    }
    if p >= 1.0 {
        return f64::INFINITY;
    }
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let plow = 0.024_25;
    let x = if p < plow {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - plow {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        let q = (-2.0 * (1.0 - p).ln()).sqrt();
        -(((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    // One Halley refinement step.
    let e = normal_cdf(x) - p;
    let u = e * (2.0 * std::f64::consts::PI).sqrt() * (x * x / 2.0).exp();
    x - u / (1.0 + x * u / 2.0)
}

/// ln Γ(x) for x > 0 (Lanczos, g = 7, 9 terms; ~1e-15 relative).
pub fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection.
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = G[0];
    let t = x + 7.5;
    for (i, g) in G.iter().enumerate().skip(1) {
        a += g / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Regularized upper incomplete gamma Q(a, x) = Γ(a, x)/Γ(a), for a > 0, x ≥ 0.
pub fn gamma_q(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    if x < a + 1.0 {
        1.0 - gamma_p_series(a, x)
    } else {
        gamma_q_cf(a, x)
    }
}

fn gamma_p_series(a: f64, x: f64) -> f64 {
    let mut ap = a;
    let mut sum = 1.0 / a;
    let mut del = sum;
    for _ in 0..1000 {
        ap += 1.0;
        del *= x / ap;
        sum += del;
        if del.abs() < sum.abs() * 1e-15 {
            break;
        }
    }
    (sum.ln() - x + a * x.ln() - ln_gamma(a)).exp()
}

fn gamma_q_cf(a: f64, x: f64) -> f64 {
    let tiny = 1e-300;
    let mut b = x + 1.0 - a;
    let mut c = 1.0 / tiny;
    let mut d = 1.0 / b;
    let mut h = d;
    for i in 1..1000 {
        let an = -(i as f64) * (i as f64 - a);
        b += 2.0;
        d = an * d + b;
        if d.abs() < tiny {
            d = tiny;
        }
        c = b + an / c;
        if c.abs() < tiny {
            c = tiny;
        }
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-15 {
            break;
        }
    }
    (-x + a * x.ln() - ln_gamma(a)).exp() * h
}

/// Survival function of the χ² distribution with `k` degrees of freedom: P(X ≥ x).
pub fn chi2_sf(x: f64, k: usize) -> f64 {
    gamma_q(k as f64 / 2.0, x / 2.0).clamp(0.0, 1.0)
}

/// Regularized incomplete beta function I_x(a, b) for a, b > 0, x ∈ [0, 1].
pub fn beta_inc(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    let front = ln_front.exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_cf(a, b, x) / a
    } else {
        1.0 - front * beta_cf(b, a, 1.0 - x) / b
    }
}

fn beta_cf(a: f64, b: f64, x: f64) -> f64 {
    let tiny = 1e-300;
    let qab = a + b;
    let qap = a + 1.0;
    let qam = a - 1.0;
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < tiny {
        d = tiny;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..1000 {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        if d.abs() < tiny {
            d = tiny;
        }
        c = 1.0 + aa / c;
        if c.abs() < tiny {
            c = tiny;
        }
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        if d.abs() < tiny {
            d = tiny;
        }
        c = 1.0 + aa / c;
        if c.abs() < tiny {
            c = tiny;
        }
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// Inverse of `beta_inc` in x (bisection, 1e-12 accuracy).
fn beta_inc_inv(a: f64, b: f64, p: f64) -> f64 {
    let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if beta_inc(a, b, mid) < p {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-13 {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// Which finite-sample interval to report for a probability estimated from `k` of `n` samples.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ProportionInterval {
    /// Wilson score interval (good coverage, never outside [0, 1]).
    #[default]
    Wilson,
    /// Clopper–Pearson exact interval (conservative).
    ClopperPearson,
}

/// Two-sided confidence interval `[lo, hi]` at level `confidence` (e.g. 0.9) for a
/// binomial proportion with `k` successes out of `n` trials. `n = 0` gives `[0, 1]`.
pub fn proportion_ci(k: usize, n: usize, confidence: f64, kind: ProportionInterval) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let alpha = 1.0 - confidence;
    let (kf, nf) = (k as f64, n as f64);
    match kind {
        ProportionInterval::Wilson => {
            let z = normal_quantile(1.0 - alpha / 2.0);
            let p = kf / nf;
            let z2 = z * z;
            let denom = 1.0 + z2 / nf;
            let centre = (p + z2 / (2.0 * nf)) / denom;
            let half = z / denom * (p * (1.0 - p) / nf + z2 / (4.0 * nf * nf)).sqrt();
            let lo = if k == 0 {
                0.0
            } else {
                (centre - half).max(0.0)
            };
            let hi = if k == n {
                1.0
            } else {
                (centre + half).min(1.0)
            };
            [lo, hi]
        }
        ProportionInterval::ClopperPearson => {
            let lo = if k == 0 {
                0.0
            } else {
                beta_inc_inv(kf, nf - kf + 1.0, alpha / 2.0)
            };
            let hi = if k == n {
                1.0
            } else {
                beta_inc_inv(kf + 1.0, nf - kf, 1.0 - alpha / 2.0)
            };
            [lo, hi]
        }
    }
}

/// Empirical quantile of sorted data (linear interpolation between order statistics,
/// "type 7"). `sorted` must be non-empty and ascending.
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    let n = sorted.len();
    if n == 1 {
        return sorted[0];
    }
    let h = (n - 1) as f64 * q.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// Arithmetic mean (0 for an empty slice).
pub fn mean(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        0.0
    } else {
        xs.iter().sum::<f64>() / xs.len() as f64
    }
}

/// Percentile-bootstrap confidence interval of `stat` over `data`, with `resamples`
/// resamples drawn from a ChaCha8 stream seeded with `seed` (deterministic).
pub fn bootstrap_ci<T: Clone>(
    data: &[T],
    stat: impl Fn(&[T]) -> f64,
    confidence: f64,
    resamples: usize,
    seed: u64,
) -> [f64; 2] {
    if data.is_empty() || resamples == 0 {
        let s = stat(data);
        return [s, s];
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut buf: Vec<T> = data.to_vec();
    let mut stats: Vec<f64> = (0..resamples)
        .map(|_| {
            for slot in buf.iter_mut() {
                *slot = data[rng.random_range(0..data.len())].clone();
            }
            stat(&buf)
        })
        .filter(|s| s.is_finite())
        .collect();
    if stats.is_empty() {
        let s = stat(data);
        return [s, s];
    }
    stats.sort_by(f64::total_cmp);
    let alpha = 1.0 - confidence;
    [
        quantile_sorted(&stats, alpha / 2.0),
        quantile_sorted(&stats, 1.0 - alpha / 2.0),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn normal_tails_match_tables() {
        assert!(close(normal_cdf(0.0), 0.5, 1e-7));
        assert!(close(normal_cdf(1.0), 0.841_344_746, 1e-7));
        assert!(close(normal_two_sided_tail(1.959_963_985), 0.05, 1e-7));
        assert!(close(normal_two_sided_tail(-2.575_829_3), 0.01, 1e-7));
        assert!(close(normal_quantile(0.975), 1.959_963_985, 1e-6));
        assert!(close(normal_quantile(0.05), -1.644_853_627, 1e-6));
        assert!(close(normal_quantile(1e-6), -4.753_424_309, 1e-5));
    }

    #[test]
    fn chi2_tail_matches_tables() {
        // Critical values: chi2_{0.05}(1) = 3.841459, (2) = 5.991465, (10) = 18.307038.
        assert!(close(chi2_sf(3.841_459, 1), 0.05, 1e-6));
        assert!(close(chi2_sf(5.991_465, 2), 0.05, 1e-6));
        assert!(close(chi2_sf(18.307_038, 10), 0.05, 1e-6));
        assert!(close(chi2_sf(0.0, 3), 1.0, 1e-12));
        // k = 2: closed form exp(-x/2).
        assert!(close(chi2_sf(7.0, 2), (-3.5_f64).exp(), 1e-12));
    }

    #[test]
    fn ln_gamma_matches_factorials() {
        assert!(close(ln_gamma(5.0), 24.0_f64.ln(), 1e-12));
        assert!(close(
            ln_gamma(0.5),
            std::f64::consts::PI.sqrt().ln(),
            1e-12
        ));
    }

    #[test]
    fn wilson_interval_matches_reference() {
        // 52 of 100 at 95%: reference Wilson interval [0.4231, 0.6153].
        let [lo, hi] = proportion_ci(52, 100, 0.95, ProportionInterval::Wilson);
        assert!(close(lo, 0.4231, 1e-4), "{lo}");
        assert!(close(hi, 0.6153, 1e-4), "{hi}");
        let [lo, hi] = proportion_ci(0, 10, 0.95, ProportionInterval::Wilson);
        assert_eq!(lo, 0.0);
        assert!(hi > 0.2 && hi < 0.35);
    }

    #[test]
    fn clopper_pearson_matches_closed_form_at_the_edges() {
        // k = 0: upper = 1 − (α/2)^(1/n); k = n: lower = (α/2)^(1/n).
        let [lo, hi] = proportion_ci(0, 10, 0.95, ProportionInterval::ClopperPearson);
        assert_eq!(lo, 0.0);
        assert!(close(hi, 1.0 - 0.025_f64.powf(0.1), 1e-9), "{hi}");
        let [lo, hi] = proportion_ci(20, 20, 0.9, ProportionInterval::ClopperPearson);
        assert!(close(lo, 0.05_f64.powf(1.0 / 20.0), 1e-9), "{lo}");
        assert_eq!(hi, 1.0);
        // 52/100 at 95%: reference [0.417790, 0.620995] (exact binomial sums).
        let [lo, hi] = proportion_ci(52, 100, 0.95, ProportionInterval::ClopperPearson);
        assert!(close(lo, 0.417_790, 1e-5), "{lo}");
        assert!(close(hi, 0.620_995, 1e-5), "{hi}");
    }

    #[test]
    fn quantiles_interpolate() {
        let xs = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(quantile_sorted(&xs, 0.0), 1.0);
        assert_eq!(quantile_sorted(&xs, 0.5), 3.0);
        assert_eq!(quantile_sorted(&xs, 1.0), 5.0);
        assert!(close(quantile_sorted(&xs, 0.1), 1.4, 1e-12));
    }

    #[test]
    fn bootstrap_is_deterministic_and_brackets_the_mean() {
        let xs: Vec<f64> = (0..200).map(|i| (i % 17) as f64).collect();
        let a = bootstrap_ci(&xs, mean, 0.9, 500, 3);
        let b = bootstrap_ci(&xs, mean, 0.9, 500, 3);
        assert_eq!(a, b);
        let m = mean(&xs);
        assert!(a[0] < m && m < a[1]);
        // Roughly ±1.645·sd/√n.
        let sd = (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 199.0).sqrt();
        let half = 1.645 * sd / (200f64).sqrt();
        assert!(
            close(a[1] - a[0], 2.0 * half, 0.3 * half),
            "{a:?} vs ±{half}"
        );
    }
}
