//! Strategy categories (report §4.4.2): groups of mostly uncorrelated features.
//!
//! Association between two features is Cramér's V of their paired levels over
//! every abstract position (window) of every trajectory, in `[0, 1]` (0:
//! independent, 1: each determines the other), so binary, categorical and banded
//! continuous features compare alike.
//!
//! Grouping is *correlation clustering* with threshold `τ`
//! ([`ASSOCIATION_THRESHOLD`]): a partition is scored by
//! `Σ_{i<j in the same group} (V_ij − τ)` — pairs above `τ` reward being together,
//! pairs below it reward being apart — and maximised greedily: start from
//! singletons and repeatedly merge the two groups whose merge gain
//! `Σ_{i∈A, j∈B} (V_ij − τ)` is largest, while it is positive.

/// Association threshold τ of the correlation clustering.
pub const ASSOCIATION_THRESHOLD: f64 = 0.3;

/// Cramér's V of two level columns (0 when either is constant).
pub fn cramers_v(a: &[u8], b: &[u8]) -> f64 {
    let n = a.len().min(b.len());
    if n == 0 {
        return 0.0;
    }
    let ka = a.iter().copied().max().unwrap_or(0) as usize + 1;
    let kb = b.iter().copied().max().unwrap_or(0) as usize + 1;
    let mut t = vec![0f64; ka * kb];
    let mut ra = vec![0f64; ka];
    let mut rb = vec![0f64; kb];
    for i in 0..n {
        let (x, y) = (a[i] as usize, b[i] as usize);
        t[x * kb + y] += 1.0;
        ra[x] += 1.0;
        rb[y] += 1.0;
    }
    let used_a = ra.iter().filter(|v| **v > 0.0).count();
    let used_b = rb.iter().filter(|v| **v > 0.0).count();
    if used_a < 2 || used_b < 2 {
        return 0.0;
    }
    let nf = n as f64;
    let mut chi2 = 0.0;
    for x in 0..ka {
        for y in 0..kb {
            let e = ra[x] * rb[y] / nf;
            if e > 0.0 {
                chi2 += (t[x * kb + y] - e).powi(2) / e;
            }
        }
    }
    let k = (used_a.min(used_b) - 1) as f64;
    (chi2 / (nf * k)).sqrt().min(1.0)
}

/// Greedy correlation clustering of `n` items with association matrix `v`
/// (row-major `n × n`) and threshold `tau`. Groups are returned with their
/// members ascending, ordered by their first member.
pub fn correlation_clusters(v: &[f64], n: usize, tau: f64) -> Vec<Vec<usize>> {
    let mut groups: Vec<Vec<usize>> = (0..n).map(|i| vec![i]).collect();
    loop {
        let mut best: Option<(usize, usize, f64)> = None;
        for a in 0..groups.len() {
            for b in (a + 1)..groups.len() {
                let gain: f64 = groups[a]
                    .iter()
                    .flat_map(|&i| groups[b].iter().map(move |&j| (i, j)))
                    .map(|(i, j)| v[i * n + j] - tau)
                    .sum();
                if gain > 1e-12 && best.is_none_or(|x| gain > x.2) {
                    best = Some((a, b, gain));
                }
            }
        }
        let Some((a, b, _)) = best else { break };
        let moved = groups.remove(b);
        groups[a].extend(moved);
        groups[a].sort_unstable();
    }
    groups.sort_by_key(|g| g[0]);
    groups
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cramers_v_extremes() {
        let a = [0u8, 1, 0, 1, 2, 2];
        assert!((cramers_v(&a, &a) - 1.0).abs() < 1e-12);
        // Every combination equally often: independent.
        let b = [0u8, 0, 1, 1, 0, 0, 1, 1];
        let c = [0u8, 1, 0, 1, 0, 1, 0, 1];
        assert!(cramers_v(&b, &c) < 1e-12);
        // Partly dependent: strictly between.
        let d = [0u8, 0, 1, 1, 0, 1];
        let e = [0u8, 1, 0, 1, 0, 1];
        let v = cramers_v(&d, &e);
        assert!((v - (2.0f64 / 3.0 / 6.0).sqrt()).abs() < 1e-12, "{v}");
        assert_eq!(cramers_v(&[0, 0, 0], &[0, 1, 0]), 0.0);
    }

    #[test]
    fn planted_blocks_are_recovered() {
        // Items 0,1,2 associated; 3,4 associated; 5 alone.
        let n = 6;
        let mut v = vec![0.05; n * n];
        for (i, j) in [(0, 1), (0, 2), (1, 2), (3, 4)] {
            v[i * n + j] = 0.8;
            v[j * n + i] = 0.8;
        }
        // A weak link between the blocks that must not merge them.
        v[2 * n + 3] = 0.4;
        v[3 * n + 2] = 0.4;
        let g = correlation_clusters(&v, n, 0.3);
        assert_eq!(g, vec![vec![0, 1, 2], vec![3, 4], vec![5]]);
    }
}
