//! Feature scores (report §4.4.1, properties 2–4).
//!
//! * **Contextual**: the number of state/task/action dimensions a feature
//!   declares it reads (`AbstractFeature::reads`); [`undeclared_reads`] checks a
//!   declaration against an application by perturbing every *undeclared*
//!   dimension and looking for a change in the feature's levels.
//! * **Deliberate**: the mutual information `I(x; s0) = H(x) − H(x | s0)` in nats
//!   between a feature's abstract sequence `x` (its collapsed level sequence,
//!   truncated to the first [`SEQ_RUNS`] runs, as one categorical token per
//!   trajectory) and the initial state `s0` (state and task at reset, each
//!   dimension standardised, constant ones dropped). **This is a first version,
//!   not the report's neural estimator**: both entropies are leave-one-out
//!   cross-entropies — `H(x)` from the counts of the other trajectories with
//!   additive smoothing `α` ([`SMOOTHING`]) over the observed tokens,
//!   `H(x | s0)` from the tokens of the [`KNN`] nearest other trajectories in
//!   `s0` (Euclidean), shrunk towards that marginal with [`SHRINKAGE`]
//!   pseudo-counts: `p(x_i | s0_i) = (same_i + β·p_marg(x_i)) / (k + β)`. Held-out estimation does not inflate the figure the way a
//!   plug-in estimate on high-cardinality tokens does; the value is clipped at 0.
//! * **Relevant** (invariance under detected symmetries) lives in
//!   [`super::symmetry`], because it needs the application's transformations.

use std::collections::HashMap;

use crate::contract::{AbstractFeature, Application, Trajectory};

/// Runs of a feature's collapsed level sequence kept for the MI token.
pub const SEQ_RUNS: usize = 4;
/// Neighbours of the conditional estimate.
pub const KNN: usize = 20;
/// Additive smoothing of the marginal estimate.
pub const SMOOTHING: f64 = 0.5;
/// Pseudo-count with which the conditional estimate shrinks towards the marginal.
pub const SHRINKAGE: f64 = 4.0;

/// A feature's abstract-sequence token: its collapsed level sequence, truncated.
pub fn token(rows: &[Vec<u8>], f: usize) -> Vec<u8> {
    let mut out: Vec<u8> = Vec::new();
    for r in rows {
        if out.last() != Some(&r[f]) {
            out.push(r[f]);
            if out.len() == SEQ_RUNS {
                break;
            }
        }
    }
    out
}

/// Standardised initial states (state and task at reset, constant dimensions dropped).
pub fn initial_states(ts: &[Trajectory]) -> Vec<Vec<f64>> {
    let raw: Vec<Vec<f64>> = ts
        .iter()
        .map(|t| {
            t.states
                .first()
                .into_iter()
                .flatten()
                .chain(t.tasks.first().into_iter().flatten())
                .map(|x| *x as f64)
                .collect()
        })
        .collect();
    let width = raw.iter().map(Vec::len).min().unwrap_or(0);
    let n = raw.len().max(1) as f64;
    let mut cols = Vec::new();
    for d in 0..width {
        let mean = raw.iter().map(|r| r[d]).sum::<f64>() / n;
        let var = raw.iter().map(|r| (r[d] - mean).powi(2)).sum::<f64>() / n;
        if var > 1e-12 && var.is_finite() {
            cols.push((d, mean, var.sqrt()));
        }
    }
    raw.iter()
        .map(|r| cols.iter().map(|(d, m, s)| (r[*d] - m) / s).collect())
        .collect()
}

/// The deliberate score of one feature: `(I, H(x), H(x | s0))` in nats (see the
/// module docs). `tokens[i]` is trajectory `i`'s token, `s0[i]` its initial state.
pub fn deliberate(tokens: &[Vec<u8>], s0: &[Vec<f64>]) -> (f64, f64, f64) {
    let n = tokens.len();
    if n < 3 {
        return (0.0, 0.0, 0.0);
    }
    let mut ids: HashMap<&Vec<u8>, usize> = HashMap::new();
    let y: Vec<usize> = tokens
        .iter()
        .map(|t| {
            let k = ids.len();
            *ids.entry(t).or_insert(k)
        })
        .collect();
    let k = ids.len();
    if k < 2 {
        return (0.0, 0.0, 0.0);
    }
    let mut counts = vec![0f64; k];
    for &c in &y {
        counts[c] += 1.0;
    }
    let a = SMOOTHING;
    let kf = k as f64;
    let marg = |c: usize| (counts[c] - 1.0 + a) / ((n - 1) as f64 + a * kf);
    let h_x: f64 = y.iter().map(|&c| -marg(c).ln()).sum::<f64>() / n as f64;
    let knn = KNN.min(n - 1);
    use rayon::prelude::*;
    let h_xs: f64 = (0..n)
        .into_par_iter()
        .map(|i| {
            let mut d: Vec<(f64, usize)> = (0..n)
                .filter(|&j| j != i)
                .map(|j| {
                    let dd: f64 = s0[i].iter().zip(&s0[j]).map(|(p, q)| (p - q).powi(2)).sum();
                    (dd, j)
                })
                .collect();
            d.select_nth_unstable_by(knn - 1, |p, q| p.0.total_cmp(&q.0));
            let same = d[..knn].iter().filter(|(_, j)| y[*j] == y[i]).count() as f64;
            -((same + SHRINKAGE * marg(y[i])) / (knn as f64 + SHRINKAGE)).ln()
        })
        .sum::<f64>()
        / n as f64;
    ((h_x - h_xs).max(0.0), h_x, h_xs)
}

/// Dimensions whose perturbation changes a feature's levels although the
/// feature does not declare them: `(feature, dimension)` pairs, e.g.
/// `("goal_distance", "state.vx")`. Each undeclared state, task and action
/// dimension is shifted by a quarter of its nominal range in every row.
pub fn undeclared_reads(
    app: &dyn Application,
    t: &Trajectory,
) -> Result<Vec<(String, String)>, crate::contract::AppError> {
    let features: Vec<AbstractFeature> = app.abstract_features();
    let base = super::abstraction::levels_of(app, &features, t)?;
    let spec = app.spec();
    let mut out = Vec::new();
    let parts: [(&str, &Vec<crate::contract::Dim>); 3] = [
        ("state", &spec.state),
        ("task", &spec.task),
        ("action", &spec.action),
    ];
    for (part, dims) in parts {
        for (d, dim) in dims.iter().enumerate() {
            let mut p = t.clone();
            let shift = 0.25 * (dim.high - dim.low).abs().max(1e-3);
            let rows = match part {
                "state" => &mut p.states,
                "task" => &mut p.tasks,
                _ => &mut p.actions,
            };
            for r in rows.iter_mut() {
                if let Some(v) = r.get_mut(d) {
                    *v += shift;
                }
            }
            let lv = super::abstraction::levels_of(app, &features, &p)?;
            let name = format!("{part}.{}", dim.name);
            for (f, feat) in features.iter().enumerate() {
                if feat.reads.contains(&name) {
                    continue;
                }
                if lv.iter().zip(&base).any(|(a, b)| a[f] != b[f]) {
                    out.push((feat.name.clone(), name.clone()));
                }
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mi_is_high_when_s0_decides_the_token_and_low_when_random() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let n = 400;
        let s0: Vec<Vec<f64>> = (0..n)
            .map(|_| vec![rng.random::<f64>(), rng.random::<f64>()])
            .collect();
        let decided: Vec<Vec<u8>> = s0
            .iter()
            .map(|s| if s[0] > 0.5 { vec![0, 1] } else { vec![1] })
            .collect();
        let random: Vec<Vec<u8>> = (0..n)
            .map(|_| {
                if rng.random::<bool>() {
                    vec![0, 1]
                } else {
                    vec![1]
                }
            })
            .collect();
        let (i_dec, h, _) = deliberate(&decided, &s0);
        let (i_rand, _, _) = deliberate(&random, &s0);
        assert!((h - std::f64::consts::LN_2).abs() < 0.02, "{h}");
        assert!(i_dec > 0.45, "{i_dec}");
        assert!(i_rand < 0.05, "{i_rand}");
        assert_eq!(deliberate(&vec![vec![1u8]; n], &s0).0, 0.0);
    }

    #[test]
    fn token_truncates_runs() {
        let rows: Vec<Vec<u8>> = (0..40).map(|t| vec![(t % 2) as u8]).collect();
        assert_eq!(token(&rows, 0).len(), SEQ_RUNS);
    }
}
