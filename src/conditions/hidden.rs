//! Hidden experience features (report §4.5.2): features of a mission that are not
//! observable at its start (friction, payload mass, temperature …) but shape the
//! dynamics of the whole trajectory, learned without supervision from the
//! trajectories themselves and then used by the trees like any other feature.
//!
//! The report's method has two parts: (1) a world model whose memory is split so
//! that one part is *time-invariant* along a trajectory (its predictions must not
//! change when that part is swapped with its value at another time step), which
//! leaves only hidden-parameter information there; (2) a map of that part into a
//! space whose distances are proportional to the difference in the world model's
//! predictions (a *latent bisimulation metric*).
//!
//! This module implements the same two ideas in closed form with a linear world
//! model instead of the RNN (a simplification: no recurrent training here, the
//! PWM module owns those networks):
//!
//! 1. A shared world model `Δs_t ≈ W x_t`, `x_t = [s_t, a_t, 1]` (standardised
//!    observable state dimensions, actions, a constant), is fitted by ridge
//!    regression on every transition of every trajectory.
//! 2. Each trajectory `i` gets one correction `Θ_i` of that model, fitted by ridge
//!    regression on its own residuals `Δs_t − W x_t`: the corrected model
//!    `(W + Θ_i) x_t` predicts its transitions. `Θ_i` is one value for the whole
//!    trajectory — time-invariant by construction, so it can only hold what stays
//!    fixed along the trajectory (the hidden parameters) plus estimation noise.
//! 3. Metric: with `Σ = E[x xᵀ]` over all transitions and `Σ = L Lᵀ`, the vector
//!    `z_i = vec(Θ_i L)` satisfies `‖z_i − z_j‖² = E_x ‖(Θ_i − Θ_j) x‖²`: Euclidean
//!    distance between two trajectories' codes equals the mean squared difference
//!    of the predictions of their corrected world models on the same inputs, i.e.
//!    a bisimulation-style metric through the world model (exact for a linear one).
//! 4. The hidden features `Hidden 1`, `Hidden 2` … are the projections of the `z_i`
//!    on the leading eigenvectors of the covariance *between* the codes of the
//!    first and of the second half of each trajectory (symmetrised): what is fixed
//!    along a trajectory shows in both halves, while estimation noise and
//!    transients of one half are independent of the other's and average out — the
//!    time-invariance constraint of the report, in second-moment form. Scores are
//!    in standardised prediction units, largest first; each comes with its share
//!    of that covariance, a split-half reliability
//!    (correlation between the scores computed from the first and from the second
//!    half of every trajectory: a real fixed parameter gives a high value, noise
//!    and transients a low one) and, when the true values of hidden parameters are
//!    known (the scenario's `hidden` parameters, or ones hidden on purpose), the
//!    correlation with each of them — the report's Figures 11/12 check.
//!
//! Limits: a linear shared model leaves nonlinear effects in the residuals, so a
//! trajectory that stays in one region of the state space can have a correction
//! that reflects the region rather than a hidden parameter (the split-half figure
//! does not catch that); the components are linear mixtures, not guaranteed to be
//! one hidden parameter each.

use std::collections::BTreeMap;

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::ConditionsError;

/// Options of the hidden-feature learner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HiddenConfig {
    /// Number of hidden features (principal components) to keep, 1 to 16.
    pub components: usize,
    /// Ridge strength of each trajectory's correction, relative to its number of
    /// transitions (larger shrinks corrections toward the shared model).
    pub ridge: f64,
    /// State dimensions (indices) that are not observed: left out of the world
    /// model's inputs and targets (how the report hides payload and temperature).
    pub unobserved: Vec<usize>,
    /// Minimum number of transitions a trajectory needs (shorter ones get NaN).
    pub min_steps: usize,
    /// Correct the state columns of the world model per trajectory too (not only
    /// the response to actions and the constant drift). Off by default: a linear
    /// model's state-dependent residuals mostly reflect where a trajectory went
    /// (nonlinear dynamics), not a hidden parameter.
    #[serde(default)]
    pub correct_states: bool,
}

impl Default for HiddenConfig {
    fn default() -> Self {
        Self {
            components: 2,
            ridge: 0.05,
            unobserved: Vec::new(),
            min_steps: 8,
            correct_states: false,
        }
    }
}

impl HiddenConfig {
    /// Checks the options; errors name the field.
    pub fn validate(&self) -> Result<(), ConditionsError> {
        if !(1..=16).contains(&self.components) {
            return Err(ConditionsError::field(
                "hidden.components",
                "must be between 1 and 16",
            ));
        }
        if !(self.ridge.is_finite() && self.ridge > 0.0) {
            return Err(ConditionsError::field(
                "hidden.ridge",
                "must be a positive number",
            ));
        }
        if self.min_steps < 4 {
            return Err(ConditionsError::field(
                "hidden.min_steps",
                "must be at least 4",
            ));
        }
        Ok(())
    }
}

/// One learned hidden feature.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct HiddenComponent {
    /// Feature name (`Hidden 1` …).
    pub name: String,
    /// Its share of the time-invariant (between-halves) covariance of the codes.
    pub variance_share: f64,
    /// Correlation between its first-half and second-half scores over trajectories.
    pub split_half_r: f64,
    /// Pearson correlation with each known hidden parameter (when given).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub correlations: BTreeMap<String, f64>,
}

/// Hidden features of a set of trajectories.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct HiddenFeatures {
    /// The components, largest variance first.
    pub components: Vec<HiddenComponent>,
    /// `values[k][i]`: component `k` of trajectory `i` (NaN when it was too short).
    /// Not serialised (the values travel as feature-matrix columns).
    #[serde(skip)]
    pub values: Vec<Vec<f64>>,
    /// Trajectories with a value.
    pub trajectories: usize,
    /// Trajectories too short (fewer than `min_steps` transitions): NaN.
    pub skipped: usize,
    /// In-sample R² of the shared world model on the standardised state changes.
    pub shared_r2: f64,
    /// In-sample R² with each trajectory's correction added.
    pub corrected_r2: f64,
    /// Observed state dimensions used.
    pub state_dims: usize,
}

/// The states (T+1 rows) and actions (T rows) of one trajectory.
#[derive(Clone, Copy, Debug)]
pub struct TrajectoryView<'a> {
    /// States, T+1 rows.
    pub states: &'a [Vec<f32>],
    /// Actions, T rows.
    pub actions: &'a [Vec<f32>],
}

/// Standardisation and layout of the regression rows.
struct Layout {
    dims: Vec<usize>,
    s_mean: Vec<f64>,
    s_std: Vec<f64>,
    a_mean: Vec<f64>,
    a_std: Vec<f64>,
    d_std: Vec<f64>,
}

impl Layout {
    fn nx(&self) -> usize {
        self.dims.len() + self.a_mean.len() + 1
    }
    fn ny(&self) -> usize {
        self.dims.len()
    }
    /// Input row and target row of transition t.
    fn row(&self, t: &TrajectoryView, k: usize, x: &mut [f64], y: &mut [f64]) {
        let (s0, s1, a) = (&t.states[k], &t.states[k + 1], &t.actions[k]);
        let nd = self.dims.len();
        for (j, &d) in self.dims.iter().enumerate() {
            x[j] = (f64::from(s0[d]) - self.s_mean[j]) / self.s_std[j];
            // Standardised state change, clamped so that one wrapped angle cannot dominate.
            y[j] = ((f64::from(s1[d]) - f64::from(s0[d])) / self.d_std[j]).clamp(-10.0, 10.0);
        }
        for j in 0..self.a_mean.len() {
            x[nd + j] = (f64::from(a[j]) - self.a_mean[j]) / self.a_std[j];
        }
        x[nd + self.a_mean.len()] = 1.0;
    }
}

fn mean_std(it: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut n, mut s, mut s2) = (0.0, 0.0, 0.0);
    for v in it {
        n += 1.0;
        s += v;
        s2 += v * v;
    }
    if n == 0.0 {
        return (0.0, 1.0);
    }
    let m = s / n;
    let var = (s2 / n - m * m).max(0.0);
    (m, var.sqrt())
}

/// Pearson correlation (NaN pairs skipped; 0 when either side is constant).
pub fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let pairs: Vec<(f64, f64)> = a
        .iter()
        .zip(b)
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .map(|(x, y)| (*x, *y))
        .collect();
    let n = pairs.len() as f64;
    if n < 2.0 {
        return 0.0;
    }
    let (ma, mb) = (
        pairs.iter().map(|p| p.0).sum::<f64>() / n,
        pairs.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in pairs {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    if saa <= 0.0 || sbb <= 0.0 {
        0.0
    } else {
        sab / (saa * sbb).sqrt()
    }
}

/// Normal equations (XᵀX, YᵀX) of transitions `range` of one trajectory.
fn moments(
    lay: &Layout,
    t: &TrajectoryView,
    range: std::ops::Range<usize>,
) -> (DMatrix<f64>, DMatrix<f64>) {
    let (nx, ny) = (lay.nx(), lay.ny());
    let mut xtx = DMatrix::zeros(nx, nx);
    let mut ytx = DMatrix::zeros(ny, nx);
    let mut x = vec![0.0; nx];
    let mut y = vec![0.0; ny];
    for k in range {
        lay.row(t, k, &mut x, &mut y);
        for a in 0..nx {
            for b in 0..nx {
                xtx[(a, b)] += x[a] * x[b];
            }
            for b in 0..ny {
                ytx[(b, a)] += y[b] * x[a];
            }
        }
    }
    (xtx, ytx)
}

/// Ridge solution `B (A + λI)⁻¹` (A symmetric positive semi-definite).
fn ridge_solve(a: &DMatrix<f64>, b: &DMatrix<f64>, lambda: f64) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let reg = a + DMatrix::<f64>::identity(n, n) * lambda;
    let chol = reg.cholesky()?;
    // B (A+λI)⁻¹ = ((A+λI)⁻¹ Bᵀ)ᵀ.
    Some(chol.solve(&b.transpose()).transpose())
}

/// Per-trajectory correction Θ = (RᵀX_c)(X_cᵀX_c + λ T I)⁻¹ on the input columns
/// `cols` (zero on the others), where the residual moments are RᵀX = YᵀX − W XᵀX.
fn correction(
    w: &DMatrix<f64>,
    xtx: &DMatrix<f64>,
    ytx: &DMatrix<f64>,
    steps: usize,
    ridge: f64,
    cols: &[usize],
) -> Option<DMatrix<f64>> {
    let rtx = ytx - w * xtx;
    let a = xtx.select_rows(cols).select_columns(cols);
    let b = rtx.select_columns(cols);
    let sub = ridge_solve(&a, &b, ridge * steps as f64)?;
    let mut full = DMatrix::zeros(rtx.nrows(), rtx.ncols());
    for (j, &c) in cols.iter().enumerate() {
        full.set_column(c, &sub.column(j));
    }
    Some(full)
}

/// Learns hidden features from trajectories (see the module docs). `known` gives
/// the true values of hidden parameters, when available, for the correlations.
pub fn learn_hidden(
    trajs: &[TrajectoryView],
    cfg: &HiddenConfig,
    known: &BTreeMap<String, Vec<f64>>,
) -> Result<HiddenFeatures, ConditionsError> {
    cfg.validate()?;
    if trajs.is_empty() {
        return Err(ConditionsError::field("episodes", "no trajectories"));
    }
    let usable: Vec<bool> = trajs
        .iter()
        .map(|t| {
            t.actions.len() >= cfg.min_steps
                && t.states.len() > t.actions.len()
                && !t.states.is_empty()
        })
        .collect();
    let first = trajs
        .iter()
        .zip(&usable)
        .find(|(_, u)| **u)
        .map(|(t, _)| t)
        .ok_or_else(|| {
            ConditionsError::field(
                "episodes",
                format!(
                    "hidden features need trajectories with states and at least {} actions",
                    cfg.min_steps
                ),
            )
        })?;
    let (n_state, n_action) = (first.states[0].len(), first.actions[0].len());
    for (i, t) in trajs.iter().enumerate() {
        if usable[i]
            && (t.states.iter().any(|s| s.len() != n_state)
                || t.actions.iter().any(|a| a.len() != n_action))
        {
            return Err(ConditionsError::field(
                format!("episodes[{i}].states"),
                "state/action widths differ between trajectories",
            ));
        }
    }
    if let Some(&d) = cfg.unobserved.iter().find(|&&d| d >= n_state) {
        return Err(ConditionsError::field(
            "hidden.unobserved",
            format!("state dimension {d} does not exist (states have {n_state})"),
        ));
    }
    let used: Vec<usize> = (0..trajs.len()).filter(|&i| usable[i]).collect();
    if used.len() < 3 * cfg.components.max(1) {
        return Err(ConditionsError::field(
            "episodes",
            format!(
                "{} trajectories with at least {} steps are too few for {} hidden features",
                used.len(),
                cfg.min_steps,
                cfg.components
            ),
        ));
    }
    // Standardisation over all transitions; dimensions that never change are left out.
    let all_steps = || {
        used.iter()
            .flat_map(|&i| (0..trajs[i].actions.len()).map(move |k| (i, k)))
    };
    let mut dims = Vec::new();
    let (mut s_mean, mut s_std, mut d_std) = (Vec::new(), Vec::new(), Vec::new());
    for d in 0..n_state {
        if cfg.unobserved.contains(&d) {
            continue;
        }
        let (m, s) = mean_std(all_steps().map(|(i, k)| f64::from(trajs[i].states[k][d])));
        let (_, ds) =
            mean_std(all_steps().map(|(i, k)| {
                f64::from(trajs[i].states[k + 1][d]) - f64::from(trajs[i].states[k][d])
            }));
        if !(s.is_finite() && ds.is_finite()) {
            return Err(ConditionsError::field(
                "episodes",
                format!("state dimension {d} is not finite"),
            ));
        }
        if ds > 1e-9 {
            dims.push(d);
            s_mean.push(m);
            s_std.push(s.max(1e-9));
            d_std.push(ds);
        }
    }
    if dims.is_empty() {
        return Err(ConditionsError::field(
            "episodes",
            "no observed state dimension changes: nothing to learn hidden features from",
        ));
    }
    let (mut a_mean, mut a_std) = (Vec::new(), Vec::new());
    for j in 0..n_action {
        let (m, s) = mean_std(all_steps().map(|(i, k)| f64::from(trajs[i].actions[k][j])));
        a_mean.push(m);
        a_std.push(if s > 1e-9 { s } else { 1.0 });
    }
    let lay = Layout {
        dims,
        s_mean,
        s_std,
        a_mean,
        a_std,
        d_std,
    };
    let (nx, ny) = (lay.nx(), lay.ny());
    // Moments of each trajectory, whole and by halves.
    type Mom = (DMatrix<f64>, DMatrix<f64>);
    let per: Vec<(Mom, Mom, Mom, usize)> = used
        .par_iter()
        .map(|&i| {
            let t = &trajs[i];
            let n = t.actions.len();
            let h = n / 2;
            let a = moments(&lay, t, 0..h);
            let b = moments(&lay, t, h..n);
            let all = (&a.0 + &b.0, &a.1 + &b.1);
            (all, a, b, n)
        })
        .collect();
    let mut xtx = DMatrix::zeros(nx, nx);
    let mut ytx = DMatrix::zeros(ny, nx);
    let mut n_total = 0usize;
    for ((a, b), _, _, n) in &per {
        xtx += a;
        ytx += b;
        n_total += n;
    }
    let w = ridge_solve(&xtx, &ytx, 1e-6 * n_total as f64)
        .ok_or_else(|| ConditionsError::Io("shared world model: singular system".into()))?;
    // Σ = E[x xᵀ] and its Cholesky factor for the metric.
    let sigma = &xtx / n_total as f64 + DMatrix::<f64>::identity(nx, nx) * 1e-9;
    let l = sigma
        .clone()
        .cholesky()
        .ok_or_else(|| ConditionsError::Io("input covariance is not positive definite".into()))?
        .l();
    // The corrected inputs: actions and the constant, plus the state when asked.
    let nd = lay.dims.len();
    let cols: Vec<usize> = if cfg.correct_states {
        (0..nx).collect()
    } else {
        (nd..nx).collect()
    };
    let code = |theta: &DMatrix<f64>| -> DVector<f64> {
        let m = theta * &l;
        DVector::from_iterator(m.len(), m.iter().copied())
    };
    // (code of the whole trajectory, of its first half, of its second half, Θ).
    type Codes = (DVector<f64>, DVector<f64>, DVector<f64>, DMatrix<f64>);
    let codes: Vec<Codes> = per
        .par_iter()
        .map(|((a, b), h1, h2, n)| {
            let zero = || DMatrix::zeros(ny, nx);
            let r = cfg.ridge;
            let full = correction(&w, a, b, *n, r, &cols).unwrap_or_else(zero);
            let c1 = correction(&w, &h1.0, &h1.1, n / 2, r, &cols).unwrap_or_else(zero);
            let c2 = correction(&w, &h2.0, &h2.1, n - n / 2, r, &cols).unwrap_or_else(zero);
            (code(&full), code(&c1), code(&c2), full)
        })
        .collect();
    // Goodness of fit: Σ‖y‖², Σ‖y − Wx‖² and Σ‖y − (W+Θ)x‖² from the moments.
    let (mut syy, mut sse_shared, mut sse_corr) = (0.0, 0.0, 0.0);
    let mut y_sum = vec![0.0; ny];
    let mut x = vec![0.0; nx];
    let mut y = vec![0.0; ny];
    for (j, &i) in used.iter().enumerate() {
        let t = &trajs[i];
        let wc = &w + &codes[j].3;
        for k in 0..t.actions.len() {
            lay.row(t, k, &mut x, &mut y);
            let xv = DVector::from_column_slice(&x);
            let p0 = &w * &xv;
            let p1 = &wc * &xv;
            for r in 0..ny {
                syy += y[r] * y[r];
                y_sum[r] += y[r];
                sse_shared += (y[r] - p0[r]).powi(2);
                sse_corr += (y[r] - p1[r]).powi(2);
            }
        }
    }
    let sst = syy - y_sum.iter().map(|s| s * s).sum::<f64>() / n_total as f64;
    let r2 = |sse: f64| if sst > 0.0 { 1.0 - sse / sst } else { 0.0 };
    // PCA of the codes.
    let d = nx * ny;
    let nu = used.len() as f64;
    let mut mean = DVector::zeros(d);
    for c in &codes {
        mean += &c.0;
    }
    mean /= nu;
    // Time invariance: the components are the leading eigenvectors of the
    // covariance *between* the codes of the two halves of each trajectory
    // (symmetrised). What is fixed along a trajectory appears in both halves and
    // adds up; estimation noise and transients of one half are independent of the
    // other half's and cancel out.
    let (mut m1, mut m2) = (DVector::zeros(d), DVector::zeros(d));
    for c in &codes {
        m1 += &c.1;
        m2 += &c.2;
    }
    m1 /= nu;
    m2 /= nu;
    let mut cov = DMatrix::zeros(d, d);
    for c in &codes {
        let (z1, z2) = (&c.1 - &m1, &c.2 - &m2);
        cov.ger(0.5 / nu, &z1, &z2, 1.0);
        cov.ger(0.5 / nu, &z2, &z1, 1.0);
    }
    let eig = nalgebra::SymmetricEigen::new(cov);
    let mut order: Vec<usize> = (0..d).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let total: f64 = eig.eigenvalues.iter().map(|v| v.max(0.0)).sum();
    let k = cfg.components.min(d);
    let mut components = Vec::with_capacity(k);
    let mut values = Vec::with_capacity(k);
    for (rank, &e) in order.iter().take(k).enumerate() {
        let mut v: DVector<f64> = eig.eigenvectors.column(e).into_owned();
        // Deterministic sign: the largest loading is positive.
        let imax = v.iamax();
        if v[imax] < 0.0 {
            v = -v;
        }
        let score = |z: &DVector<f64>| (z - &mean).dot(&v);
        let mut vals = vec![f64::NAN; trajs.len()];
        let (mut h1, mut h2) = (Vec::new(), Vec::new());
        for (j, &i) in used.iter().enumerate() {
            vals[i] = score(&codes[j].0);
            h1.push(score(&codes[j].1));
            h2.push(score(&codes[j].2));
        }
        let correlations = known
            .iter()
            .map(|(name, truth)| (name.clone(), pearson(&vals, truth)))
            .collect();
        components.push(HiddenComponent {
            name: format!("Hidden {}", rank + 1),
            variance_share: if total > 0.0 {
                eig.eigenvalues[e].max(0.0) / total
            } else {
                0.0
            },
            split_half_r: pearson(&h1, &h2),
            correlations,
        });
        values.push(vals);
    }
    Ok(HiddenFeatures {
        components,
        values,
        trajectories: used.len(),
        skipped: trajs.len() - used.len(),
        shared_r2: r2(sse_shared),
        corrected_r2: r2(sse_corr),
        state_dims: ny,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// States and actions of one episode.
    type Episode = (Vec<Vec<f32>>, Vec<Vec<f32>>);

    /// Borrowed views of test episodes, as `learn_hidden` takes them.
    fn views_of(trajs: &[Episode]) -> Vec<TrajectoryView<'_>> {
        trajs
            .iter()
            .map(|(s, a)| TrajectoryView {
                states: s,
                actions: a,
            })
            .collect()
    }

    fn unit(state: &mut u64) -> f64 {
        *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = *state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A 2-D point mass pushed by random forces: `v' = v + (F/m − c v) dt`, with a
    /// hidden mass `m` per trajectory and, as a second state column, the mass itself
    /// (which the learner is told is unobserved).
    fn point_mass(n: usize, steps: usize, seed: u64, mass_span: f64) -> (Vec<Episode>, Vec<f64>) {
        let mut st = seed;
        let mut trajs = Vec::new();
        let mut masses = Vec::new();
        for _ in 0..n {
            let m = 1.0 + mass_span * unit(&mut st);
            let (mut p, mut v) = ([0.0f64; 2], [0.0f64; 2]);
            let (mut states, mut actions) = (Vec::new(), Vec::new());
            let dt = 0.1;
            for _ in 0..steps {
                states.push(vec![
                    p[0] as f32,
                    p[1] as f32,
                    v[0] as f32,
                    v[1] as f32,
                    m as f32,
                ]);
                let f = [2.0 * unit(&mut st) - 1.0, 2.0 * unit(&mut st) - 1.0];
                for j in 0..2 {
                    v[j] += (f[j] / m - 0.2 * v[j]) * dt + 0.002 * (unit(&mut st) - 0.5);
                    p[j] += v[j] * dt;
                }
                actions.push(vec![f[0] as f32, f[1] as f32]);
            }
            states.push(vec![
                p[0] as f32,
                p[1] as f32,
                v[0] as f32,
                v[1] as f32,
                m as f32,
            ]);
            trajs.push((states, actions));
            masses.push(m);
        }
        (trajs, masses)
    }

    #[test]
    fn hidden_mass_is_recovered_by_the_first_component() {
        let (trajs, masses) = point_mass(120, 60, 3, 2.0);
        let views = views_of(&trajs);
        let known = BTreeMap::from([("mass".to_string(), masses.clone())]);
        let cfg = HiddenConfig {
            unobserved: vec![4],
            ..HiddenConfig::default()
        };
        let h = learn_hidden(&views, &cfg, &known).unwrap();
        assert_eq!(h.components.len(), 2);
        assert_eq!(h.state_dims, 4);
        assert_eq!(h.values[0].len(), 120);
        let r = h.components[0].correlations["mass"];
        // The response to force is 1/m: monotone in m, so |r| is high but below 1.
        assert!(r.abs() > 0.9, "{:?}", h.components);
        assert!(h.components[0].split_half_r > 0.8, "{:?}", h.components);
        assert!(
            h.corrected_r2 > h.shared_r2,
            "{} {}",
            h.corrected_r2,
            h.shared_r2
        );
        assert!(h.components[0].variance_share > h.components[1].variance_share);
        // Deterministic.
        let again = learn_hidden(&views, &cfg, &known).unwrap();
        assert_eq!(again.values, h.values);
    }

    #[test]
    fn without_a_hidden_parameter_the_split_halves_disagree() {
        // Every trajectory has the same mass: the corrections are estimation noise.
        let (trajs, _) = point_mass(80, 60, 9, 0.0);
        let views = views_of(&trajs);
        let cfg = HiddenConfig {
            unobserved: vec![4],
            ..HiddenConfig::default()
        };
        let h = learn_hidden(&views, &cfg, &BTreeMap::new()).unwrap();
        assert!(
            h.components[0].split_half_r.abs() < 0.5,
            "{:?}",
            h.components
        );
    }

    #[test]
    fn bad_inputs_name_the_field() {
        let (trajs, _) = point_mass(10, 3, 1, 2.0);
        let views = views_of(&trajs);
        let e = learn_hidden(&views, &HiddenConfig::default(), &BTreeMap::new())
            .unwrap_err()
            .to_string();
        assert!(e.contains("episodes") && e.contains("8 actions"), "{e}");
        let bad = HiddenConfig {
            components: 0,
            ..HiddenConfig::default()
        };
        assert!(
            learn_hidden(&views, &bad, &BTreeMap::new())
                .unwrap_err()
                .to_string()
                .contains("hidden.components")
        );
        let (trajs, _) = point_mass(10, 20, 1, 2.0);
        let views = views_of(&trajs);
        let far = HiddenConfig {
            unobserved: vec![9],
            ..HiddenConfig::default()
        };
        let e = learn_hidden(&views, &far, &BTreeMap::new())
            .unwrap_err()
            .to_string();
        assert!(e.contains("hidden.unobserved"), "{e}");
        assert!(learn_hidden(&[], &HiddenConfig::default(), &BTreeMap::new()).is_err());
    }
}
