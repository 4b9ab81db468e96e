//! Distances between abstract trajectories (report §4.4.2), all over a step
//! cost `c(i, j) ∈ [0, 1]` — the Hamming distance between the feature vectors
//! at positions `i` and `j` (the fraction of features whose levels differ) — and
//! all normalised by the longer length, so values are comparable across lengths:
//!
//! * [`Distance::Dtw`] — dynamic time warping with a Hamming step cost and a
//!   warping penalty `λ` added to every horizontal or vertical step. Lower
//!   bound: `c(0,0) + c(n−1,m−1) + λ·|n−m|` (every warping path contains both
//!   corner cells and at least `|n−m|` non-diagonal steps); early abandoning:
//!   the computation stops as soon as a whole row of the cost matrix exceeds the
//!   cutoff (every path crosses every row).
//! * [`Distance::Edit`] — the Wagner–Fischer edit distance: insertions and
//!   deletions cost 1, a substitution costs `c(i, j)`. Lower bound `|n−m|`;
//!   early abandoning on the row minimum.
//! * [`Distance::Stretch`] — the length-invariant stretch distance: the shorter
//!   trajectory is stretched to the longer one's length by linear interpolation
//!   (position `i` of the longer reads position `i·(s−1)/(L−1)` of the shorter,
//!   the step cost interpolated between the two neighbouring positions) and the
//!   mean step cost is taken. It is O(n + m).
//!
//! [`Distance::between`] evaluates any of them on sequences of symbols with a
//! precomputed cost table; [`Distance::with_cutoff`] the bounded version; the
//! [`TraceDistance`] implementation plugs them into the logic library's
//! unsupervised learner (traces compared value by value).

use serde::{Deserialize, Serialize};

use crate::logic::{Trace, TraceDistance};

/// Default DTW warping penalty (per non-diagonal step, in units of the step cost).
pub const DEFAULT_WARP_PENALTY: f64 = 0.5;

/// A distance between abstract trajectories.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(tag = "name", rename_all = "snake_case")]
pub enum Distance {
    /// Dynamic time warping with a Hamming step cost and a warping penalty.
    Dtw {
        /// Added to every horizontal or vertical step.
        penalty: f64,
    },
    /// Wagner–Fischer edit distance (insert/delete 1, substitute by step cost).
    Edit,
    /// Length-invariant stretch distance (linear interpolation to a common length).
    Stretch,
}

impl Distance {
    /// Parses `dtw`, `edit` or `stretch` (DTW with [`DEFAULT_WARP_PENALTY`]).
    pub fn parse(s: &str) -> Option<Distance> {
        match s {
            "dtw" => Some(Distance::Dtw {
                penalty: DEFAULT_WARP_PENALTY,
            }),
            "edit" => Some(Distance::Edit),
            "stretch" => Some(Distance::Stretch),
            _ => None,
        }
    }

    /// Its short name.
    pub fn name(&self) -> &'static str {
        match self {
            Distance::Dtw { .. } => "dtw",
            Distance::Edit => "edit",
            Distance::Stretch => "stretch",
        }
    }

    /// The exact distance between sequences of lengths `n` and `m` with step
    /// cost `cost(i, j)`.
    pub fn exact(&self, n: usize, m: usize, cost: impl Fn(usize, usize) -> f64) -> f64 {
        self.bounded(n, m, &cost, f64::INFINITY)
    }

    /// The distance, or some value `> cutoff` as soon as it is known to exceed
    /// `cutoff` (lower bound first, then early abandoning).
    pub fn bounded(
        &self,
        n: usize,
        m: usize,
        cost: &impl Fn(usize, usize) -> f64,
        cutoff: f64,
    ) -> f64 {
        if n == 0 || m == 0 {
            return if n == m { 0.0 } else { 1.0 };
        }
        let l = n.max(m) as f64;
        match *self {
            Distance::Dtw { penalty } => {
                let corners = if n.max(m) >= 2 {
                    cost(0, 0) + cost(n - 1, m - 1)
                } else {
                    cost(0, 0)
                };
                let lb = (corners + penalty * n.abs_diff(m) as f64) / l;
                if lb > cutoff {
                    return lb;
                }
                dtw(n, m, cost, penalty, cutoff * l) / l
            }
            Distance::Edit => {
                let lb = n.abs_diff(m) as f64 / l;
                if lb > cutoff {
                    return lb;
                }
                edit(n, m, cost, cutoff * l) / l
            }
            Distance::Stretch => stretch(n, m, cost),
        }
    }

    /// The distance between symbol sequences, `table[a * symbols + b]` being
    /// the step cost between symbols `a` and `b`.
    pub fn between(&self, a: &[u32], b: &[u32], table: &[f32], symbols: usize) -> f64 {
        if let Distance::Dtw { penalty } = *self
            && !a.is_empty()
            && !b.is_empty()
        {
            // the pairwise pass of clustering: a branch-free DP over the cost
            // table's rows (the same recurrence and result as `exact`)
            return dtw_symbols(a, b, table, symbols, penalty) / a.len().max(b.len()) as f64;
        }
        let cost = |i: usize, j: usize| table[a[i] as usize * symbols + b[j] as usize] as f64;
        self.exact(a.len(), b.len(), cost)
    }

    /// [`Distance::between`] with a cutoff (see [`Distance::bounded`]).
    pub fn with_cutoff(
        &self,
        a: &[u32],
        b: &[u32],
        table: &[f32],
        symbols: usize,
        cutoff: f64,
    ) -> f64 {
        let cost = |i: usize, j: usize| table[a[i] as usize * symbols + b[j] as usize] as f64;
        self.bounded(a.len(), b.len(), &cost, cutoff)
    }
}

/// DTW between non-empty symbol sequences without a cut-off: row 0 and column 0
/// are peeled off so the inner loop has no branches; each row reads one row of
/// the step-cost table.
fn dtw_symbols(a: &[u32], b: &[u32], table: &[f32], symbols: usize, lambda: f64) -> f64 {
    let m = b.len();
    let row_of = |s: u32| &table[s as usize * symbols..(s as usize + 1) * symbols];
    let mut prev = vec![0.0f64; m];
    let mut cur = vec![0.0f64; m];
    let row = row_of(a[0]);
    cur[0] = f64::from(row[b[0] as usize]);
    for j in 1..m {
        cur[j] = cur[j - 1] + lambda + f64::from(row[b[j] as usize]);
    }
    for &ai in &a[1..] {
        std::mem::swap(&mut prev, &mut cur);
        let row = row_of(ai);
        cur[0] = prev[0] + lambda + f64::from(row[b[0] as usize]);
        for j in 1..m {
            let best = prev[j - 1].min(prev[j] + lambda).min(cur[j - 1] + lambda);
            cur[j] = best + f64::from(row[b[j] as usize]);
        }
    }
    cur[m - 1]
}

fn dtw(n: usize, m: usize, cost: &impl Fn(usize, usize) -> f64, lambda: f64, cutoff: f64) -> f64 {
    let inf = f64::INFINITY;
    let mut prev = vec![inf; m];
    let mut cur = vec![inf; m];
    for i in 0..n {
        let mut row_min = inf;
        for j in 0..m {
            let c = cost(i, j);
            let best = if i == 0 && j == 0 {
                0.0
            } else {
                let diag = if i > 0 && j > 0 { prev[j - 1] } else { inf };
                let up = if i > 0 { prev[j] + lambda } else { inf };
                let left = if j > 0 { cur[j - 1] + lambda } else { inf };
                diag.min(up).min(left)
            };
            cur[j] = best + c;
            row_min = row_min.min(cur[j]);
        }
        if row_min > cutoff {
            return row_min;
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[m - 1]
}

fn edit(n: usize, m: usize, cost: &impl Fn(usize, usize) -> f64, cutoff: f64) -> f64 {
    let mut prev: Vec<f64> = (0..=m).map(|j| j as f64).collect();
    let mut cur = vec![0.0; m + 1];
    for i in 1..=n {
        cur[0] = i as f64;
        let mut row_min = cur[0];
        for j in 1..=m {
            let v = (prev[j] + 1.0)
                .min(cur[j - 1] + 1.0)
                .min(prev[j - 1] + cost(i - 1, j - 1));
            cur[j] = v;
            row_min = row_min.min(v);
        }
        if row_min > cutoff {
            return row_min;
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[m]
}

fn stretch(n: usize, m: usize, cost: &impl Fn(usize, usize) -> f64) -> f64 {
    let l = n.max(m);
    if l == 1 {
        return cost(0, 0);
    }
    let s = n.min(m);
    let mut total = 0.0;
    for i in 0..l {
        let pos = i as f64 * (s - 1) as f64 / (l - 1) as f64;
        let lo = (pos.floor() as usize).min(s - 1);
        let hi = (lo + 1).min(s - 1);
        let f = pos - lo as f64;
        // (index into the shorter, index into the longer) → cost in the caller's order.
        let c = |k: usize| if n <= m { cost(k, i) } else { cost(i, k) };
        total += if f > 0.0 && hi != lo {
            (1.0 - f) * c(lo) + f * c(hi)
        } else {
            c(lo)
        };
    }
    total / l as f64
}

/// Step cost between two trace positions: the fraction of variables that differ.
fn trace_cost(a: &Trace, b: &Trace, i: usize, j: usize) -> f64 {
    let (x, y) = (&a.steps[i], &b.steps[j]);
    let w = x.len().max(y.len()).max(1);
    let diff = x.iter().zip(y).filter(|(p, q)| p != q).count() + x.len().abs_diff(y.len());
    diff as f64 / w as f64
}

impl TraceDistance for Distance {
    fn distance(&self, a: &Trace, b: &Trace) -> f64 {
        self.exact(a.len(), b.len(), |i, j| trace_cost(a, b, i, j))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(symbols: usize) -> Vec<f32> {
        // Symbols differ by one feature out of two when adjacent, two otherwise.
        let mut t = vec![0.0; symbols * symbols];
        for a in 0..symbols {
            for b in 0..symbols {
                t[a * symbols + b] = match a.abs_diff(b) {
                    0 => 0.0,
                    1 => 0.5,
                    _ => 1.0,
                };
            }
        }
        t
    }

    /// Plain O(nm) DTW over the full matrix, for comparison.
    fn dtw_naive(a: &[u32], b: &[u32], t: &[f32], s: usize, lambda: f64) -> f64 {
        let (n, m) = (a.len(), b.len());
        let mut d = vec![vec![f64::INFINITY; m]; n];
        for i in 0..n {
            for j in 0..m {
                let c = t[a[i] as usize * s + b[j] as usize] as f64;
                let best: f64 = if i == 0 && j == 0 {
                    0.0
                } else {
                    let mut v = f64::INFINITY;
                    if i > 0 && j > 0 {
                        v = v.min(d[i - 1][j - 1]);
                    }
                    if i > 0 {
                        v = v.min(d[i - 1][j] + lambda);
                    }
                    if j > 0 {
                        v = v.min(d[i][j - 1] + lambda);
                    }
                    v
                };
                d[i][j] = best + c;
            }
        }
        d[n - 1][m - 1] / n.max(m) as f64
    }

    #[test]
    fn dtw_matches_the_naive_recursion_and_its_bound() {
        let t = table(4);
        let cases: [(&[u32], &[u32]); 4] = [
            (&[0, 1, 2], &[0, 0, 1, 1, 2]),
            (&[3], &[0, 1, 2, 3]),
            (&[0, 2, 0, 2], &[2, 0, 2, 0]),
            (&[1, 1, 1], &[1, 1, 1]),
        ];
        let d = Distance::Dtw { penalty: 0.5 };
        for (a, b) in cases {
            let exact = d.between(a, b, &t, 4);
            assert!((exact - dtw_naive(a, b, &t, 4, 0.5)).abs() < 1e-12);
            // Cutoff below the distance: the returned value exceeds the cutoff.
            if exact > 0.0 {
                assert!(d.with_cutoff(a, b, &t, 4, exact * 0.5) > exact * 0.5);
            }
            // Cutoff above: exact.
            assert!((d.with_cutoff(a, b, &t, 4, exact + 1.0) - exact).abs() < 1e-12);
            // Symmetric.
            assert!((d.between(b, a, &t, 4) - exact).abs() < 1e-12);
        }
        // Warping costs: a stretched copy is at 0.5·2/5 = 0.2, not 0.
        let w = d.between(&[0, 1, 2], &[0, 0, 1, 1, 2], &t, 4);
        assert!((w - 0.2).abs() < 1e-12, "{w}");
        assert_eq!(d.between(&[1, 1, 1], &[1, 1, 1], &t, 4), 0.0);
    }

    #[test]
    fn the_fast_symbol_dtw_equals_the_generic_recurrence_on_random_sequences() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let t = table(6);
        let d = Distance::Dtw { penalty: 0.3 };
        for _ in 0..200 {
            let n = rng.random_range(1..30);
            let m = rng.random_range(1..30);
            let a: Vec<u32> = (0..n).map(|_| rng.random_range(0..6)).collect();
            let b: Vec<u32> = (0..m).map(|_| rng.random_range(0..6)).collect();
            let cost = |i: usize, j: usize| t[a[i] as usize * 6 + b[j] as usize] as f64;
            let generic = d.exact(n, m, cost);
            let fast = d.between(&a, &b, &t, 6);
            assert!((generic - fast).abs() < 1e-12, "{generic} vs {fast}");
            assert!((fast - dtw_naive(&a, &b, &t, 6, 0.3)).abs() < 1e-12);
        }
    }

    #[test]
    fn edit_counts_insertions_and_fractional_substitutions() {
        let t = table(4);
        let d = Distance::Edit;
        // One insertion over length 4.
        assert!((d.between(&[0, 1, 2], &[0, 1, 3, 2], &t, 4) - 0.25).abs() < 1e-12);
        // One half substitution over length 3.
        assert!((d.between(&[0, 1, 2], &[0, 2, 2], &t, 4) - 0.5 / 3.0).abs() < 1e-12);
        // kitten → sitting with unit costs: 3 edits over length 7.
        let unit = {
            let mut u = vec![1.0f32; 26 * 26];
            for a in 0..26 {
                u[a * 26 + a] = 0.0;
            }
            u
        };
        let s = |w: &str| w.bytes().map(|c| (c - b'a') as u32).collect::<Vec<_>>();
        let e = d.between(&s("kitten"), &s("sitting"), &unit, 26);
        assert!((e - 3.0 / 7.0).abs() < 1e-12, "{e}");
        assert!(d.with_cutoff(&s("kitten"), &s("sitting"), &unit, 26, 0.1) > 0.1);
    }

    #[test]
    fn stretch_is_length_invariant() {
        let t = table(4);
        let d = Distance::Stretch;
        // A uniformly stretched copy is at distance 0 under stretch, not under edit.
        let a = [0u32, 3];
        let b = [0u32, 0, 0, 3, 3, 3];
        let s = d.between(&a, &b, &t, 4);
        assert!(s < 0.45, "{s}");
        assert_eq!(d.between(&[0, 1, 2, 3], &[0, 1, 2, 3], &t, 4), 0.0);
        let same_len = d.between(&[0, 0], &[0, 2], &t, 4);
        assert!((same_len - 0.5).abs() < 1e-12);
        assert!((d.between(&a, &b, &t, 4) - d.between(&b, &a, &t, 4)).abs() < 1e-12);
        assert!(d.between(&a, &b, &t, 4) < Distance::Edit.between(&a, &b, &t, 4));
    }

    #[test]
    fn trace_distance_plugs_into_logic() {
        let a = Trace::from_bools(&[vec![true, false], vec![false, false]]);
        let b = Trace::from_bools(&[vec![true, false], vec![false, true]]);
        for d in [
            Distance::Dtw { penalty: 0.5 },
            Distance::Edit,
            Distance::Stretch,
        ] {
            let v = TraceDistance::distance(&d, &a, &b);
            assert!(v > 0.0 && v <= 1.0, "{} {v}", d.name());
            assert_eq!(TraceDistance::distance(&d, &a, &a), 0.0);
        }
        assert!(Distance::parse("nope").is_none());
    }
}
