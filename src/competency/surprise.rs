//! The Surprise Index (SI) of an observed state against the forecast distribution
//! at the same time: SI(s) = Σ_{p(ŝ) < p(s)} p(ŝ), the probability of forecasts
//! less probable than the observation. SI ∈ [0, 1]; 0 is most surprising.
//!
//! Three estimators ([`SurpriseMethod`]), chosen in [`SurpriseConfig`]:
//! - **Gaussian** (default, the published ET-GOA choice): per dimension d a Gaussian
//!   fit (μ_d, σ_d) over the forecast samples with σ_d floored, SI_d = 2(1 − Φ(|x_d −
//!   μ_d|/σ_d)), and SI = min_d SI_d (the most surprising dimension decides).
//! - **Mahalanobis**: a joint Gaussian (sample covariance with its diagonal floored,
//!   plus a small ridge if needed); for a Gaussian the less-probable region is the
//!   outside of the ellipsoid through x, so SI = P(χ²_k ≥ d²(x)).
//! - **KDE**: a Gaussian-kernel density f over the samples (Scott's bandwidth per
//!   dimension, floored); SI = P_{Y∼f}(f(Y) < f(x)), the integral of f over the region
//!   less probable than x, estimated with `kde_draws` seeded draws from f.
//!
//! Two optional refinements (off by default, so the default is the published
//! estimator):
//! - **Model-error inflation** (`model_error[lead−1][d]`, a standard deviation in
//!   state units per forecast lead time): added in quadrature to the sample spread,
//!   σ_d = max(√(s_d² + e_d(lead)²), floor_d). A world model's Monte-Carlo spread only
//!   holds the uncertainty the model knows about; `e` is its measured extra error
//!   (spread–skill calibration, [`super::bench::calibrate_model_error`]).
//! - **Šidák correction** of the Gaussian minimum over k dimensions
//!   (`correction: sidak`): SI = 1 − (1 − min_d SI_d)^k, the probability that the
//!   smallest of k independent per-dimension tails is this small — a calibrated
//!   joint tail probability, where the plain minimum fires k times too often.
//!
//! Periodic dimensions (angles over the whole circle, `SurpriseConfig::periodic`,
//! filled from the spec with [`SurpriseConfig::with_spec`]) are compared
//! circularly under every estimator: the samples are taken onto one branch and the
//! observation onto the branch of their mean, so an observed heading of −3.1 rad is
//! not "surprising" against forecasts of +3.2 rad (world-model forecasts are
//! unwrapped, observations wrapped into [−π, π]).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use super::CompetencyError;
use super::stats::{chi2_sf, normal_two_sided_tail};

/// How the Surprise Index is estimated.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SurpriseMethod {
    /// Per-dimension Gaussian two-sided tail, minimum over dimensions.
    #[default]
    Gaussian,
    /// Mahalanobis distance with the χ² tail.
    Mahalanobis,
    /// Kernel-density highest-density-region integral.
    Kde,
}

/// How the per-dimension Gaussian tails are combined.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum DimCorrection {
    /// The plain minimum over dimensions (published).
    #[default]
    None,
    /// Šidák: 1 − (1 − min)^k over k dimensions.
    Sidak,
}

/// Settings of the Surprise Index.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SurpriseConfig {
    /// Estimator.
    pub method: SurpriseMethod,
    /// Per-dimension σ floors (state units); empty → `default_floor` everywhere.
    pub sigma_floor: Vec<f64>,
    /// σ floor for dimensions without an entry in `sigma_floor` (default 1e-3).
    pub default_floor: f64,
    /// Draws from the KDE for its region integral (default 1000).
    pub kde_draws: usize,
    /// Seed of the KDE draws.
    pub seed: u64,
    /// Combination of the Gaussian per-dimension tails (default: plain minimum).
    pub correction: DimCorrection,
    /// Extra forecast error per lead time and dimension (`[lead − 1][d]`, state
    /// units), added in quadrature to the sample spread; the last row serves longer
    /// leads. Empty: none.
    pub model_error: Vec<Vec<f64>>,
    /// Periodic dimensions (angles over the whole circle, see
    /// [`crate::traj::Dim::is_periodic`]): compared circularly. Filled from the
    /// application's spec by the caller ([`SurpriseConfig::with_spec`]), not read
    /// from requests.
    #[serde(skip)]
    #[schema(ignore)]
    pub periodic: Vec<bool>,
}

impl Default for SurpriseConfig {
    fn default() -> Self {
        Self {
            method: SurpriseMethod::Gaussian,
            sigma_floor: vec![],
            default_floor: 1e-3,
            kde_draws: 1000,
            seed: 0,
            correction: DimCorrection::None,
            model_error: vec![],
            periodic: vec![],
        }
    }
}

impl SurpriseConfig {
    /// Marks the spec's periodic state dimensions (compared circularly).
    pub fn with_spec(mut self, spec: &crate::traj::Spec) -> Self {
        self.periodic = spec.state.iter().map(|d| d.is_periodic()).collect();
        self
    }

    /// Checks the settings.
    pub fn validate(&self) -> Result<(), CompetencyError> {
        if !(self.default_floor.is_finite() && self.default_floor > 0.0) {
            return Err(CompetencyError::field(
                "surprise.default_floor",
                "must be a positive number",
            ));
        }
        if let Some(i) = self
            .sigma_floor
            .iter()
            .position(|f| !(f.is_finite() && *f > 0.0))
        {
            return Err(CompetencyError::field(
                format!("surprise.sigma_floor[{i}]"),
                "must be a positive number",
            ));
        }
        for (l, row) in self.model_error.iter().enumerate() {
            if let Some(d) = row.iter().position(|e| !(e.is_finite() && *e >= 0.0)) {
                return Err(CompetencyError::field(
                    format!("surprise.model_error[{l}][{d}]"),
                    "must be a finite number ≥ 0",
                ));
            }
        }
        if self.method == SurpriseMethod::Kde && !(10..=100_000).contains(&self.kde_draws) {
            return Err(CompetencyError::field(
                "surprise.kde_draws",
                "must be between 10 and 100000",
            ));
        }
        Ok(())
    }

    /// The model-error row for a lead time (1 = one step ahead); empty when none.
    pub fn model_error_at(&self, lead: usize) -> &[f64] {
        match self.model_error.len() {
            0 => &[],
            n => &self.model_error[lead.clamp(1, n) - 1],
        }
    }

    fn floor(&self, d: usize) -> f64 {
        self.sigma_floor
            .get(d)
            .copied()
            .unwrap_or(self.default_floor)
    }
}

/// The Surprise Index of one observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Surprise {
    /// SI in [0, 1].
    pub si: f64,
    /// The most surprising dimension (Gaussian method), when one decides.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dim: Option<usize>,
    /// Per-dimension SI (Gaussian method only).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub per_dim: Vec<f64>,
    /// Forecast samples the distribution was fitted to.
    pub n: usize,
}

/// SI of observation `x` against forecast `points` (each of the same dimension as x),
/// without model-error inflation.
pub fn surprise_index<P: AsRef<[f32]>>(
    points: &[P],
    x: &[f32],
    cfg: &SurpriseConfig,
) -> Result<Surprise, CompetencyError> {
    surprise_index_at(points, x, cfg, 0)
}

/// SI of an observation `lead` steps after the forecast's start: the model-error row
/// of that lead (if any) inflates the spread. `lead = 0` uses none.
pub fn surprise_index_at<P: AsRef<[f32]>>(
    points: &[P],
    x: &[f32],
    cfg: &SurpriseConfig,
    lead: usize,
) -> Result<Surprise, CompetencyError> {
    let k = x.len();
    if k == 0 {
        return Err(CompetencyError::field("state", "empty observation"));
    }
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Err(CompetencyError::field(
            format!("state[{i}]"),
            "must be finite",
        ));
    }
    if points.len() < 2 {
        return Err(CompetencyError::field(
            "forecast",
            "at least two forecast samples are needed",
        ));
    }
    if let Some(i) = points.iter().position(|p| p.as_ref().len() != k) {
        return Err(CompetencyError::field(
            "state",
            format!(
                "dimension {k} differs from the forecast's {} (sample {i})",
                points[i].as_ref().len()
            ),
        ));
    }
    // Periodic dimensions: every sample is taken onto the branch of the first
    // sample (p₀ + wrap(p − p₀)) and the observation onto the branch of their mean,
    // so that all three estimators see circular distances.
    let circular: Vec<usize> = (0..k)
        .filter(|&d| cfg.periodic.get(d).copied().unwrap_or(false))
        .collect();
    if !circular.is_empty() {
        let wrap = |v: f64| {
            let pi = std::f64::consts::PI;
            (v + pi).rem_euclid(std::f64::consts::TAU) - pi
        };
        let mut pts: Vec<Vec<f32>> = points.iter().map(|p| p.as_ref().to_vec()).collect();
        let mut xs = x.to_vec();
        for &d in &circular {
            let r = f64::from(pts[0][d]);
            let mut sum = 0.0;
            for p in &mut pts {
                let v = r + wrap(f64::from(p[d]) - r);
                p[d] = v as f32;
                sum += v;
            }
            let m = sum / pts.len() as f64;
            xs[d] = (m + wrap(f64::from(x[d]) - m)) as f32;
        }
        let cfg2 = SurpriseConfig {
            periodic: Vec::new(),
            ..cfg.clone()
        };
        return surprise_index_at(&pts, &xs, &cfg2, lead);
    }
    let n = points.len();
    let nf = n as f64;
    let mu: Vec<f64> = (0..k)
        .map(|d| points.iter().map(|p| f64::from(p.as_ref()[d])).sum::<f64>() / nf)
        .collect();
    let var: Vec<f64> = (0..k)
        .map(|d| {
            points
                .iter()
                .map(|p| (f64::from(p.as_ref()[d]) - mu[d]).powi(2))
                .sum::<f64>()
                / (nf - 1.0)
        })
        .collect();
    let extra = if lead == 0 {
        &[][..]
    } else {
        cfg.model_error_at(lead)
    };
    let var: Vec<f64> = (0..k)
        .map(|d| var[d].max(0.0) + extra.get(d).map_or(0.0, |e| e * e))
        .collect();
    let sigma: Vec<f64> = (0..k).map(|d| var[d].sqrt().max(cfg.floor(d))).collect();
    let xd: Vec<f64> = x.iter().map(|v| f64::from(*v)).collect();
    match cfg.method {
        SurpriseMethod::Gaussian => {
            let per_dim: Vec<f64> = (0..k)
                .map(|d| normal_two_sided_tail((xd[d] - mu[d]) / sigma[d]))
                .collect();
            let (dim, min) = per_dim
                .iter()
                .copied()
                .enumerate()
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap_or((0, 1.0));
            let si = match cfg.correction {
                DimCorrection::None => min,
                // 1 − (1 − m)^k, computed without cancellation for small m.
                DimCorrection::Sidak => -(k as f64 * (-min).ln_1p()).exp_m1(),
            };
            Ok(Surprise {
                si,
                dim: Some(dim),
                per_dim,
                n,
            })
        }
        SurpriseMethod::Mahalanobis => {
            let d2 = mahalanobis2(points, &mu, &sigma, &xd);
            Ok(Surprise {
                si: chi2_sf(d2, k),
                dim: None,
                per_dim: vec![],
                n,
            })
        }
        SurpriseMethod::Kde => Ok(Surprise {
            si: kde_si(points, &sigma, &xd, cfg),
            dim: None,
            per_dim: vec![],
            n,
        }),
    }
}

/// Squared Mahalanobis distance with the covariance diagonal floored at σ_d².
fn mahalanobis2<P: AsRef<[f32]>>(points: &[P], mu: &[f64], sigma: &[f64], x: &[f64]) -> f64 {
    let k = mu.len();
    let nf = points.len() as f64;
    let mut cov = nalgebra::DMatrix::<f64>::zeros(k, k);
    for p in points {
        let p = p.as_ref();
        for i in 0..k {
            let di = f64::from(p[i]) - mu[i];
            for j in 0..=i {
                cov[(i, j)] += di * (f64::from(p[j]) - mu[j]);
            }
        }
    }
    for i in 0..k {
        for j in 0..=i {
            cov[(i, j)] /= nf - 1.0;
            cov[(j, i)] = cov[(i, j)];
        }
        cov[(i, i)] = cov[(i, i)].max(sigma[i] * sigma[i]);
    }
    let diff = nalgebra::DVector::from_iterator(k, (0..k).map(|i| x[i] - mu[i]));
    let trace = cov.trace() / k as f64;
    let mut ridge = 0.0;
    for _ in 0..8 {
        let mut c = cov.clone();
        for i in 0..k {
            c[(i, i)] += ridge;
        }
        if let Some(ch) = nalgebra::linalg::Cholesky::new(c) {
            let sol = ch.solve(&diff);
            return diff.dot(&sol).max(0.0);
        }
        ridge = if ridge == 0.0 {
            1e-9 * trace
        } else {
            ridge * 100.0
        };
    }
    // Fall back to the diagonal (independent dimensions).
    (0..k).map(|i| diff[i] * diff[i] / cov[(i, i)]).sum()
}

/// KDE region integral P_{Y∼f}(f(Y) < f(x)), log-densities compared.
fn kde_si<P: AsRef<[f32]>>(points: &[P], sigma: &[f64], x: &[f64], cfg: &SurpriseConfig) -> f64 {
    let k = x.len();
    let n = points.len();
    // Scott's rule per dimension, never below the σ floor.
    let factor = (n as f64).powf(-1.0 / (k as f64 + 4.0));
    let h: Vec<f64> = (0..k)
        .map(|d| (sigma[d] * factor).max(cfg.floor(d)))
        .collect();
    let pts: Vec<Vec<f64>> = points
        .iter()
        .map(|p| p.as_ref().iter().map(|v| f64::from(*v)).collect())
        .collect();
    let log_f = |y: &[f64]| -> f64 {
        let mut best = f64::NEG_INFINITY;
        let terms: Vec<f64> = pts
            .iter()
            .map(|p| {
                let e = -0.5 * (0..k).map(|d| ((y[d] - p[d]) / h[d]).powi(2)).sum::<f64>();
                best = best.max(e);
                e
            })
            .collect();
        best + terms.iter().map(|e| (e - best).exp()).sum::<f64>().ln()
    };
    let fx = log_f(x);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut y = vec![0.0; k];
    let mut less = 0usize;
    for _ in 0..cfg.kde_draws {
        let p = &pts[rng.random_range(0..n)];
        for d in 0..k {
            let z: f64 = rng.sample(StandardNormal);
            y[d] = p[d] + h[d] * z;
        }
        if log_f(&y) < fx {
            less += 1;
        }
    }
    less as f64 / cfg.kde_draws as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic standard-normal sample of size n (inverse CDF of a regular grid),
    /// exactly mean 0 and very close to variance 1.
    fn grid_normal(n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| super::super::stats::normal_quantile((i as f64 + 0.5) / n as f64))
            .collect()
    }

    fn cfg(method: SurpriseMethod) -> SurpriseConfig {
        SurpriseConfig {
            method,
            ..SurpriseConfig::default()
        }
    }

    #[test]
    fn gaussian_si_at_1_96_sigma_is_0_05() {
        let g = grid_normal(4000);
        let sd = (g.iter().map(|v| v * v).sum::<f64>() / 3999.0).sqrt();
        let pts: Vec<Vec<f32>> = g.iter().map(|v| vec![(10.0 + 2.0 * v) as f32]).collect();
        let x = [(10.0 + 2.0 * 1.959_964 * sd) as f32];
        let s = surprise_index(&pts, &x, &cfg(SurpriseMethod::Gaussian)).unwrap();
        assert!((s.si - 0.05).abs() < 1e-4, "{}", s.si);
        let s0 = surprise_index(&pts, &[10.0], &cfg(SurpriseMethod::Gaussian)).unwrap();
        assert!((s0.si - 1.0).abs() < 1e-6);
    }

    #[test]
    fn gaussian_si_takes_the_most_surprising_dimension_and_floors_sigma() {
        let g = grid_normal(1000);
        // Dimension 1 is constant: with floor 0.5 an offset of 0.5 is a 1σ deviation.
        let pts: Vec<Vec<f32>> = g.iter().map(|v| vec![*v as f32, 3.0]).collect();
        let mut c = cfg(SurpriseMethod::Gaussian);
        c.sigma_floor = vec![1e-3, 0.5];
        let s = surprise_index(&pts, &[0.0, 3.5], &c).unwrap();
        assert_eq!(s.dim, Some(1));
        assert!((s.si - 0.317_310_5).abs() < 1e-3, "{}", s.si);
        assert!((s.per_dim[0] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn mahalanobis_matches_chi2_tail() {
        // Independent 2-D standard normals: d² = x² + y²; SI = exp(−d²/2).
        let g = grid_normal(200);
        let mut pts = Vec::new();
        for (i, a) in g.iter().enumerate() {
            // A shifted pairing keeps the dimensions nearly uncorrelated.
            pts.push(vec![*a as f32, g[(i * 37 + 11) % 200] as f32]);
        }
        let s = surprise_index(&pts, &[1.5, -1.0], &cfg(SurpriseMethod::Mahalanobis)).unwrap();
        let expected = (-(1.5f64 * 1.5 + 1.0) / 2.0).exp();
        assert!((s.si - expected).abs() < 0.02, "{} vs {expected}", s.si);
        // In 1-D it equals the Gaussian two-sided tail.
        let p1: Vec<Vec<f32>> = g.iter().map(|v| vec![*v as f32]).collect();
        let a = surprise_index(&p1, &[1.2], &cfg(SurpriseMethod::Mahalanobis))
            .unwrap()
            .si;
        let b = surprise_index(&p1, &[1.2], &cfg(SurpriseMethod::Gaussian))
            .unwrap()
            .si;
        assert!((a - b).abs() < 1e-6, "{a} {b}");
    }

    #[test]
    fn mahalanobis_sees_correlation_that_per_dimension_misses() {
        // Strongly correlated dimensions: (v, v + small); the point (1, −1) is ordinary
        // per dimension but far off the diagonal.
        let g = grid_normal(500);
        let pts: Vec<Vec<f32>> = g
            .iter()
            .enumerate()
            .map(|(i, v)| vec![*v as f32, (*v + 0.05 * g[(i * 7 + 3) % 500]) as f32])
            .collect();
        let x = [1.0, -1.0];
        let gauss = surprise_index(&pts, &x, &cfg(SurpriseMethod::Gaussian))
            .unwrap()
            .si;
        let maha = surprise_index(&pts, &x, &cfg(SurpriseMethod::Mahalanobis))
            .unwrap()
            .si;
        assert!(gauss > 0.3, "{gauss}");
        assert!(maha < 1e-6, "{maha}");
    }

    #[test]
    fn kde_region_integral_matches_gaussian_tail() {
        let g = grid_normal(1000);
        let pts: Vec<Vec<f32>> = g.iter().map(|v| vec![*v as f32]).collect();
        let mut c = cfg(SurpriseMethod::Kde);
        c.kde_draws = 4000;
        let s = surprise_index(&pts, &[1.96], &c).unwrap().si;
        // The KDE is slightly wider than N(0, 1) (bandwidth ≈ 0.25): the true region
        // integral is ≈ 0.055; allow Monte-Carlo noise.
        assert!((s - 0.05).abs() < 0.02, "{s}");
        let far = surprise_index(&pts, &[6.0], &c).unwrap().si;
        assert_eq!(far, 0.0);
        let centre = surprise_index(&pts, &[0.0], &c).unwrap().si;
        assert!(centre > 0.95, "{centre}");
    }

    #[test]
    fn periodic_dimensions_are_compared_circularly() {
        // Forecast samples of an angle just past +π (unwrapped, as a world model
        // predicts them) and the observation wrapped to just above −π: the same
        // heading, so not surprising; without the periodic flag it is.
        let pts: Vec<Vec<f32>> = (0..20)
            .map(|i| vec![3.25 + 0.01 * (i as f32 - 10.0)])
            .collect();
        let x = [3.25 - std::f32::consts::TAU];
        let mut c = cfg(SurpriseMethod::Gaussian);
        c.sigma_floor = vec![0.1];
        let plain = surprise_index(&pts, &x, &c).unwrap().si;
        assert!(plain < 1e-6, "{plain}");
        c.periodic = vec![true];
        let circ = surprise_index(&pts, &x, &c).unwrap().si;
        assert!(circ > 0.9, "{circ}");
        // Samples straddling ±π are not averaged to 0.
        let pts: Vec<Vec<f32>> = (0..20)
            .map(|i| vec![if i % 2 == 0 { 3.1 } else { -3.1 }])
            .collect();
        assert!(surprise_index(&pts, &[3.12], &c).unwrap().si > 0.5);
        assert!(surprise_index(&pts, &[0.0], &c).unwrap().si < 1e-6);
        for m in [SurpriseMethod::Mahalanobis, SurpriseMethod::Kde] {
            let mut c = cfg(m);
            c.sigma_floor = vec![0.1];
            c.periodic = vec![true];
            assert!(
                surprise_index(&pts, &[-3.12], &c).unwrap().si > 0.3,
                "{m:?}"
            );
        }
    }

    #[test]
    fn kde_handles_bimodal_forecasts() {
        // Two modes at ±3: the middle (0) is improbable although it is the mean.
        let g = grid_normal(400);
        let pts: Vec<Vec<f32>> = g
            .iter()
            .enumerate()
            .map(|(i, v)| vec![(if i % 2 == 0 { 3.0 } else { -3.0 } + 0.5 * v) as f32])
            .collect();
        let kde = surprise_index(&pts, &[0.0], &cfg(SurpriseMethod::Kde))
            .unwrap()
            .si;
        let gauss = surprise_index(&pts, &[0.0], &cfg(SurpriseMethod::Gaussian))
            .unwrap()
            .si;
        assert!(kde < 0.01, "{kde}");
        assert!(gauss > 0.9, "{gauss}");
    }

    #[test]
    fn sidak_correction_and_model_error_inflation() {
        let pts: Vec<Vec<f32>> = grid_normal(2001)
            .iter()
            .map(|z| vec![*z as f32, *z as f32, *z as f32])
            .collect();
        let x = [1.96f32, 0.0, 0.0];
        let plain = surprise_index(&pts, &x, &cfg(SurpriseMethod::Gaussian)).unwrap();
        let c = SurpriseConfig {
            correction: DimCorrection::Sidak,
            ..cfg(SurpriseMethod::Gaussian)
        };
        let sidak = surprise_index(&pts, &x, &c).unwrap();
        // 1 − 0.95³ ≈ 0.1426
        assert!((sidak.si - (1.0 - (1.0 - plain.si).powi(3))).abs() < 1e-12);
        assert!((sidak.si - 0.1426).abs() < 3e-3, "{}", sidak.si);
        // An extra error of σ·√3 doubles the spread: 1.96σ becomes 0.98σ (SI ≈ 0.327).
        let e = SurpriseConfig {
            model_error: vec![vec![0.0; 3], vec![3f64.sqrt(), 0.0, 0.0]],
            ..cfg(SurpriseMethod::Gaussian)
        };
        let lead1 = surprise_index_at(&pts, &x, &e, 1).unwrap();
        assert!((lead1.si - plain.si).abs() < 1e-12);
        let lead5 = surprise_index_at(&pts, &x, &e, 5).unwrap();
        assert!((lead5.si - 0.327).abs() < 5e-3, "{}", lead5.si);
        let bad = SurpriseConfig {
            model_error: vec![vec![f64::NAN]],
            ..SurpriseConfig::default()
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn bad_input_is_rejected() {
        let pts = vec![vec![0.0f32, 1.0], vec![1.0, 0.0]];
        let c = SurpriseConfig::default();
        assert!(surprise_index(&pts, &[0.0], &c).is_err());
        assert!(surprise_index(&pts, &[0.0, f32::NAN], &c).is_err());
        assert!(surprise_index(&pts[..1], &[0.0, 0.0], &c).is_err());
        let mut bad = c.clone();
        bad.default_floor = 0.0;
        assert!(bad.validate().is_err());
    }
}
