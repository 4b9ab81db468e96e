//! Weighted k-medoids over a precomputed distance matrix (folded trajectories
//! carry their counts as weights), the weighted silhouette, and the choice of k.
//!
//! * Initialisation: PAM's BUILD (greedy: the most central item, then repeatedly
//!   the item that lowers the total weighted cost most).
//! * Refinement: alternating assignment / medoid update (each cluster's medoid
//!   becomes the member with the smallest weighted distance sum) until stable.
//! * k: every `k` in `2..=k_max` (and below the number of unique items) is
//!   clustered; the chosen k has the largest weighted mean silhouette among the
//!   ones whose every cluster holds at least `min_support` of the total weight;
//!   when no k satisfies the support rule, the largest silhouette overall is
//!   taken and [`Clustering::support_ok`] is false.

use rayon::prelude::*;

/// A symmetric distance matrix, row-major `n × n`.
#[derive(Clone, Debug)]
pub struct Matrix {
    /// Size.
    pub n: usize,
    /// Values.
    pub d: Vec<f32>,
}

impl Matrix {
    /// Computes `dist(i, j)` for every pair (in parallel, upper triangle mirrored).
    pub fn build(n: usize, dist: impl Fn(usize, usize) -> f64 + Sync) -> Matrix {
        let rows: Vec<Vec<f32>> = (0..n)
            .into_par_iter()
            .map(|i| ((i + 1)..n).map(|j| dist(i, j) as f32).collect())
            .collect();
        let mut d = vec![0f32; n * n];
        for (i, r) in rows.iter().enumerate() {
            for (k, v) in r.iter().enumerate() {
                let j = i + 1 + k;
                d[i * n + j] = *v;
                d[j * n + i] = *v;
            }
        }
        Matrix { n, d }
    }

    /// Distance between items `i` and `j`.
    pub fn get(&self, i: usize, j: usize) -> f64 {
        self.d[i * self.n + j] as f64
    }
}

/// A k-medoids result.
#[derive(Clone, Debug)]
pub struct Clustering {
    /// Medoid item of each cluster.
    pub medoids: Vec<usize>,
    /// Cluster of each item.
    pub labels: Vec<usize>,
    /// Weighted mean silhouette.
    pub silhouette: f64,
    /// Total weighted distance to the medoids.
    pub cost: f64,
    /// Whether every cluster holds at least the requested support.
    pub support_ok: bool,
}

/// One k tried.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct KCheck {
    /// Number of clusters.
    pub k: usize,
    /// Weighted mean silhouette.
    pub silhouette: f64,
    /// Smallest cluster's share of the weight.
    pub min_support: f64,
}

fn assign(m: &Matrix, medoids: &[usize]) -> (Vec<usize>, f64, Vec<f64>) {
    let mut labels = vec![0; m.n];
    let mut near = vec![0.0; m.n];
    let mut cost = 0.0;
    for i in 0..m.n {
        let (c, d) = medoids
            .iter()
            .enumerate()
            .map(|(c, &md)| (c, m.get(i, md)))
            .fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a });
        labels[i] = c;
        near[i] = d;
        cost += d;
    }
    (labels, cost, near)
}

/// Weighted k-medoids with BUILD initialisation and alternating refinement.
pub fn kmedoids(m: &Matrix, w: &[f64], k: usize) -> Clustering {
    let n = m.n;
    let k = k.min(n).max(1);
    // BUILD.
    let mut medoids: Vec<usize> = Vec::with_capacity(k);
    let mut near = vec![f64::INFINITY; n];
    for _ in 0..k {
        let best = (0..n)
            .into_par_iter()
            .filter(|c| !medoids.contains(c))
            .map(|c| {
                let total: f64 = (0..n).map(|i| w[i] * near[i].min(m.get(i, c))).sum();
                (c, total)
            })
            .reduce(
                || (usize::MAX, f64::INFINITY),
                |a, b| {
                    if b.1 < a.1 || (b.1 == a.1 && b.0 < a.0) {
                        b
                    } else {
                        a
                    }
                },
            );
        if best.0 == usize::MAX {
            break;
        }
        medoids.push(best.0);
        for (i, v) in near.iter_mut().enumerate() {
            *v = v.min(m.get(i, best.0));
        }
    }
    // Alternate.
    let mut labels = Vec::new();
    for _ in 0..100 {
        let (l, _, _) = assign(m, &medoids);
        labels = l;
        let mut changed = false;
        for (c, md) in medoids.iter_mut().enumerate() {
            let members: Vec<usize> = (0..n).filter(|&i| labels[i] == c).collect();
            let best = members
                .par_iter()
                .map(|&cand| {
                    let s: f64 = members.iter().map(|&i| w[i] * m.get(i, cand)).sum();
                    (cand, s)
                })
                .reduce(
                    || (usize::MAX, f64::INFINITY),
                    |a, b| {
                        if b.1 < a.1 || (b.1 == a.1 && b.0 < a.0) {
                            b
                        } else {
                            a
                        }
                    },
                );
            if best.0 != usize::MAX && best.0 != *md {
                let cur: f64 = members.iter().map(|&i| w[i] * m.get(i, *md)).sum();
                if best.1 < cur - 1e-12 {
                    *md = best.0;
                    changed = true;
                }
            }
        }
        if !changed {
            break;
        }
    }
    let (labels2, _, near) = assign(m, &medoids);
    if !labels2.is_empty() {
        labels = labels2;
    }
    let cost = near.iter().zip(w).map(|(d, w)| d * w).sum();
    let silhouette = silhouette(m, w, &labels, medoids.len());
    Clustering {
        medoids,
        labels,
        silhouette,
        cost,
        support_ok: true,
    }
}

/// Weighted mean silhouette: item `i` (weight `w_i`) has `a` = the weighted mean
/// distance to the rest of its cluster (its own copies count, at distance 0),
/// `b` = the smallest weighted mean distance to another cluster, and
/// `s = (b − a) / max(a, b)` (0 when its cluster holds weight ≤ 1).
pub fn silhouette(m: &Matrix, w: &[f64], labels: &[usize], k: usize) -> f64 {
    if k < 2 {
        return 0.0;
    }
    let mut cw = vec![0.0; k];
    for (i, &l) in labels.iter().enumerate() {
        cw[l] += w[i];
    }
    let per: Vec<f64> = (0..m.n)
        .into_par_iter()
        .map(|i| {
            let mut sums = vec![0.0; k];
            for j in 0..m.n {
                sums[labels[j]] += w[j] * m.get(i, j);
            }
            let own = labels[i];
            if cw[own] <= 1.0 {
                return 0.0;
            }
            let a = sums[own] / (cw[own] - 1.0);
            let b = (0..k)
                .filter(|&c| c != own && cw[c] > 0.0)
                .map(|c| sums[c] / cw[c])
                .fold(f64::INFINITY, f64::min);
            if !b.is_finite() {
                return 0.0;
            }
            let den = a.max(b);
            if den <= 0.0 { 0.0 } else { (b - a) / den }
        })
        .collect();
    let total: f64 = w.iter().sum();
    per.iter().zip(w).map(|(s, w)| s * w).sum::<f64>() / total.max(1e-12)
}

/// Clusters for every k in `2..=k_max` and picks one (see the module docs).
/// `None` when there are fewer than two items.
pub fn choose_k(
    m: &Matrix,
    w: &[f64],
    k_max: usize,
    min_support: f64,
) -> Option<(Clustering, Vec<KCheck>)> {
    let total: f64 = w.iter().sum::<f64>().max(1e-12);
    let mut checks = Vec::new();
    let mut best_ok: Option<Clustering> = None;
    let mut best_any: Option<Clustering> = None;
    for k in 2..=k_max.min(m.n) {
        let c = kmedoids(m, w, k);
        let mut cw = vec![0.0; c.medoids.len()];
        for (i, &l) in c.labels.iter().enumerate() {
            cw[l] += w[i];
        }
        let smallest = cw.iter().copied().fold(f64::INFINITY, f64::min) / total;
        checks.push(KCheck {
            k,
            silhouette: c.silhouette,
            min_support: smallest,
        });
        if smallest + 1e-12 >= min_support
            && best_ok.as_ref().is_none_or(|b| c.silhouette > b.silhouette)
        {
            best_ok = Some(c.clone());
        }
        if best_any
            .as_ref()
            .is_none_or(|b| c.silhouette > b.silhouette)
        {
            best_any = Some(c);
        }
    }
    match (best_ok, best_any) {
        (Some(c), _) => Some((c, checks)),
        (None, Some(mut c)) => {
            c.support_ok = false;
            Some((c, checks))
        }
        (None, None) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points on a line: three tight groups at 0, 10 and 20.
    fn three_groups() -> (Matrix, Vec<f64>) {
        let xs = [0.0, 0.5, 1.0, 10.0, 10.5, 11.0, 20.0, 20.4, 21.0];
        let m = Matrix::build(xs.len(), |i, j| f64::abs(xs[i] - xs[j]));
        (m, vec![1.0; xs.len()])
    }

    #[test]
    fn finds_planted_groups_and_k_by_silhouette() {
        let (m, w) = three_groups();
        let (c, checks) = choose_k(&m, &w, 5, 0.05).unwrap();
        assert_eq!(c.medoids.len(), 3, "{checks:?}");
        assert_eq!(c.labels[0], c.labels[2]);
        assert_eq!(c.labels[3], c.labels[5]);
        assert_ne!(c.labels[0], c.labels[3]);
        assert_ne!(c.labels[3], c.labels[6]);
        assert!(c.silhouette > 0.8);
        // Medoids are the middle points.
        let mut md = c.medoids.clone();
        md.sort();
        assert_eq!(md, vec![1, 4, 7]);
    }

    #[test]
    fn weights_move_the_medoid_and_support_rule_applies() {
        let xs = [0.0, 1.0, 2.0, 50.0];
        let m = Matrix::build(4, |i, j| f64::abs(xs[i] - xs[j]));
        let c = kmedoids(&m, &[1.0, 1.0, 10.0, 1.0], 2);
        assert!(c.medoids.contains(&2) && c.medoids.contains(&3));
        // The outlier alone is 1/13 < 10 %: k = 2 fails the support rule, k = 3 too.
        let (c, _) = choose_k(&m, &[1.0, 1.0, 10.0, 1.0], 3, 0.1).unwrap();
        assert!(!c.support_ok);
        let (c, _) = choose_k(&m, &[1.0, 1.0, 10.0, 1.0], 3, 0.05).unwrap();
        assert!(c.support_ok);
        assert!(choose_k(&Matrix::build(1, |_, _| 0.0), &[1.0], 3, 0.0).is_none());
    }
}
