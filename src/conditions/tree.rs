//! CART decision trees (classification with Gini or entropy, regression with squared
//! error) over a [`FeatureMatrix`] of continuous and bit-packed binary features, with
//! the interpretability limits of report §4.6: maximum depth, maximum number of
//! leaves, minimum samples per leaf.
//!
//! Speed on wide data comes from three choices: continuous features are quantised
//! once into at most 256 bins (exact midpoints between distinct training values when
//! a feature has ≤ 256 of them, quantile midpoints otherwise), so a split search is a
//! histogram pass instead of a sort; the winning feature's threshold is then refined
//! to the exact CART midpoint among the node's values in the two bins around it (the
//! one departure from exact CART left: a feature whose best exact threshold lies away
//! from its best bin boundary can lose to another feature); binary
//! features of large nodes are counted per class with `popcount` over bit masks; and
//! the search runs in parallel over features (rayon). Growth is best-first by
//! impurity decrease, which equals depth-first growth when `max_leaves` is unset.
//! Ties are broken by the lower feature index, so a fit is deterministic.
//!
//! Splits send `x < threshold` (or a false binary feature) to the left child and
//! the rest to the right; a missing value (NaN) goes right.

use std::collections::BinaryHeap;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::ConditionsError;
use super::features::{Column, FeatureMatrix};

/// Split-quality criterion.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Criterion {
    /// Gini impurity (classification).
    Gini,
    /// Shannon entropy in bits (classification).
    Entropy,
    /// Mean squared error (regression).
    Mse,
}

/// Interpretability limits and options of a fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TreeParams {
    /// Criterion (Gini/entropy for classes, MSE for values).
    pub criterion: Criterion,
    /// Maximum depth (≥ 1; the root has depth 0).
    pub max_depth: usize,
    /// Maximum number of leaves (≥ 2), best-first; `None` for no limit.
    pub max_leaves: Option<usize>,
    /// Minimum number of training samples in each leaf (≥ 1).
    pub min_samples_leaf: usize,
    /// Number of histogram bins for continuous features (2 to 256).
    pub bins: usize,
}

impl Default for TreeParams {
    fn default() -> Self {
        Self {
            criterion: Criterion::Gini,
            max_depth: 3,
            max_leaves: None,
            min_samples_leaf: 20,
            bins: 256,
        }
    }
}

impl TreeParams {
    /// Checks the limits; errors name the offending field.
    pub fn validate(&self) -> Result<(), ConditionsError> {
        if self.max_depth == 0 {
            return Err(ConditionsError::field("max_depth", "must be at least 1"));
        }
        if self.min_samples_leaf == 0 {
            return Err(ConditionsError::field("min_leaf", "must be at least 1"));
        }
        if let Some(l) = self.max_leaves
            && l < 2
        {
            return Err(ConditionsError::field("max_leaves", "must be at least 2"));
        }
        if !(2..=256).contains(&self.bins) {
            return Err(ConditionsError::field("bins", "must be between 2 and 256"));
        }
        Ok(())
    }
}

/// What the tree predicts.
#[derive(Clone, Debug, PartialEq)]
pub enum Target {
    /// Class labels: `names[y[s]]` is sample `s`'s class.
    Classes {
        /// Label name (`success`, `strategy` …).
        label: String,
        /// Class names.
        names: Vec<String>,
        /// Class index per sample of the matrix.
        y: Vec<u32>,
    },
    /// A continuous value per sample.
    Values {
        /// Label name (a metric).
        label: String,
        /// Unit.
        unit: String,
        /// Value per sample of the matrix.
        y: Vec<f64>,
    },
}

impl Target {
    /// Label name.
    pub fn label(&self) -> &str {
        match self {
            Target::Classes { label, .. } | Target::Values { label, .. } => label,
        }
    }
    fn len(&self) -> usize {
        match self {
            Target::Classes { y, .. } => y.len(),
            Target::Values { y, .. } => y.len(),
        }
    }
}

/// The performance measure summarised in every node (success, a metric).
#[derive(Clone, Debug, PartialEq)]
pub struct Performance {
    /// Name (`success`, `final_distance`).
    pub name: String,
    /// Unit (`%` for success rates is implied by `binary`).
    pub unit: String,
    /// A 0/1 measure (reported as a rate with a Wilson interval).
    pub binary: bool,
    /// Value per sample of the matrix.
    pub values: Vec<f64>,
}

/// Mean and 95 % confidence interval of the performance measure in a node.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LeafPerformance {
    /// Measure name.
    pub name: String,
    /// Unit.
    pub unit: String,
    /// A rate (0–1) of a 0/1 measure.
    pub binary: bool,
    /// Mean.
    pub mean: f64,
    /// Lower end of the 95 % interval (Wilson for rates, normal otherwise).
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
    /// Samples.
    pub n: usize,
}

impl LeafPerformance {
    fn of(p: &Performance, idx: &[u32]) -> Self {
        let n = idx.len();
        let vals = idx.iter().map(|&s| p.values[s as usize]);
        let mean = if n == 0 {
            f64::NAN
        } else {
            vals.clone().sum::<f64>() / n as f64
        };
        let (lo, hi) = if n == 0 {
            (f64::NAN, f64::NAN)
        } else if p.binary {
            wilson(mean, n)
        } else if n == 1 {
            (mean, mean)
        } else {
            let var = vals.map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
            let h = 1.96 * (var / n as f64).sqrt();
            (mean - h, mean + h)
        };
        Self {
            name: p.name.clone(),
            unit: p.unit.clone(),
            binary: p.binary,
            mean,
            lo,
            hi,
            n,
        }
    }
}

/// Wilson score interval (95 %) of a proportion.
pub fn wilson(p: f64, n: usize) -> (f64, f64) {
    let z = 1.96f64;
    let n = n as f64;
    let d = 1.0 + z * z / n;
    let c = (p + z * z / (2.0 * n)) / d;
    let h = z * ((p * (1.0 - p) + z * z / (4.0 * n)) / n).sqrt() / d;
    ((c - h).max(0.0), (c + h).min(1.0))
}

/// The test of an internal node.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Split {
    /// Feature column index in the matrix.
    pub feature: usize,
    /// Feature name.
    pub name: String,
    /// Feature unit.
    pub unit: String,
    /// A binary feature: left = false, right = true.
    pub binary: bool,
    /// How a false binary feature reads (`A >= B`, `not x`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub negation: Option<String>,
    /// Continuous threshold: left = `x < threshold`, right = `x >= threshold`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threshold: Option<f64>,
    /// Left child node id.
    pub left: usize,
    /// Right child node id.
    pub right: usize,
    /// Weighted impurity decrease of the split, divided by the training-set size.
    pub gain: f64,
}

/// One node of a tree.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Node {
    /// Node id (index in `Tree::nodes`, pre-order).
    pub id: usize,
    /// Depth (root 0).
    pub depth: usize,
    /// Training samples reaching it.
    pub n: usize,
    /// Class counts (classification; empty for regression).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub counts: Vec<usize>,
    /// Predicted class name (classification) or formatted mean (regression).
    pub prediction: String,
    /// Share of the predicted class (classification) or mean value (regression).
    pub value: f64,
    /// Impurity (Gini, entropy or variance).
    pub impurity: f64,
    /// The performance measure in this node.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub performance: Option<LeafPerformance>,
    /// The test, for internal nodes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub split: Option<Split>,
}

/// A fitted tree.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tree {
    /// `classification` or `regression`.
    pub task: String,
    /// Label name.
    pub label: String,
    /// Unit of a regression label.
    #[serde(default)]
    pub unit: String,
    /// Class names (classification).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub classes: Vec<String>,
    /// The limits it was fitted with.
    pub params: TreeParams,
    /// Nodes, root first, pre-order.
    pub nodes: Vec<Node>,
}

/// Quantised continuous feature: a bin per sample and the thresholds between bins.
struct Binned {
    bins: Vec<u8>,
    thresholds: Vec<f32>,
}

fn bin_feature(col: &[f32], rows: &[u32], max_bins: usize) -> Binned {
    let mut vals: Vec<f32> = rows
        .iter()
        .map(|&s| col[s as usize])
        .filter(|v| !v.is_nan())
        .collect();
    vals.sort_unstable_by(f32::total_cmp);
    let mut uniq = vals.clone();
    uniq.dedup();
    let mid = |a: f32, b: f32| {
        let m = a + (b - a) * 0.5;
        if m <= a { b } else { m }
    };
    let mut thresholds = Vec::new();
    if uniq.len() <= max_bins {
        for w in uniq.windows(2) {
            thresholds.push(mid(w[0], w[1]));
        }
    } else {
        let n = vals.len();
        for q in 1..max_bins {
            let pos = q * n / max_bins;
            if pos == 0 || pos >= n {
                continue;
            }
            let (a, b) = (vals[pos - 1], vals[pos]);
            if a < b {
                let t = mid(a, b);
                if thresholds.last().is_none_or(|&l| l < t) {
                    thresholds.push(t);
                }
            }
        }
    }
    // Bin = number of thresholds <= v; NaN goes to the last bin (right of every split).
    let nb = thresholds.len() as u8;
    let bins = col
        .iter()
        .map(|&v| {
            if v.is_nan() {
                nb
            } else {
                thresholds.partition_point(|&t| t <= v) as u8
            }
        })
        .collect();
    Binned { bins, thresholds }
}

#[derive(Clone, Copy, Debug)]
struct Candidate {
    gain: f64,
    feature: usize,
    /// Continuous: left = bin <= k. Binary: unused.
    k: usize,
    /// Continuous, after refinement: left = `x < exact` (an exact CART midpoint).
    exact: Option<f32>,
}

fn better(a: Option<Candidate>, b: Option<Candidate>) -> Option<Candidate> {
    match (a, b) {
        (None, x) | (x, None) => x,
        (Some(x), Some(y)) => {
            if y.gain > x.gain || (y.gain == x.gain && y.feature < x.feature) {
                Some(y)
            } else {
                Some(x)
            }
        }
    }
}

fn class_impurity(counts: impl Iterator<Item = f64>, n: f64, criterion: Criterion) -> f64 {
    if n <= 0.0 {
        return 0.0;
    }
    match criterion {
        Criterion::Entropy => -counts
            .filter(|&c| c > 0.0)
            .map(|c| {
                let p = c / n;
                p * p.log2()
            })
            .sum::<f64>(),
        _ => 1.0 - counts.map(|c| (c / n) * (c / n)).sum::<f64>(),
    }
}

/// A node while growing: its samples, depth and (once split) split and children.
type RawNode = (Vec<u32>, usize, Option<(Candidate, usize, usize)>);

struct Fitter<'a> {
    m: &'a FeatureMatrix,
    binned: Vec<Option<Binned>>,
    classes: Option<(&'a [u32], usize)>,
    values: Option<&'a [f64]>,
    params: &'a TreeParams,
    n_train: usize,
}

struct Pending {
    id: usize,
    idx: Vec<u32>,
    depth: usize,
    best: Option<Candidate>,
}

impl PartialEq for Pending {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == std::cmp::Ordering::Equal
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Pending {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        let g = |p: &Pending| p.best.map_or(f64::NEG_INFINITY, |c| c.gain);
        g(self).total_cmp(&g(o)).then(o.id.cmp(&self.id))
    }
}

impl Fitter<'_> {
    fn node_impurity(&self, idx: &[u32]) -> f64 {
        let n = idx.len() as f64;
        if let Some((y, c)) = self.classes {
            let mut counts = vec![0.0; c];
            for &s in idx {
                counts[y[s as usize] as usize] += 1.0;
            }
            class_impurity(counts.into_iter(), n, self.params.criterion)
        } else if let Some(v) = self.values {
            let (s1, s2) = idx.iter().fold((0.0, 0.0), |(a, b), &s| {
                let x = v[s as usize];
                (a + x, b + x * x)
            });
            if n > 0.0 {
                (s2 / n - (s1 / n).powi(2)).max(0.0)
            } else {
                0.0
            }
        } else {
            0.0
        }
    }

    /// Best split of a node over all features (parallel).
    fn best_split(&self, idx: &[u32]) -> Option<Candidate> {
        let n = idx.len();
        let min_leaf = self.params.min_samples_leaf;
        if n < 2 * min_leaf || n < 2 {
            return None;
        }
        let w = self.m.binary.words_per_column;
        // Class masks over samples for popcount counting of binary features.
        let use_masks = self.classes.is_some_and(|(_, c)| c * w < n);
        let masks: Vec<Vec<u64>> = match self.classes {
            Some((y, c)) if use_masks => {
                let mut ms = vec![vec![0u64; w]; c];
                for &s in idx {
                    let s = s as usize;
                    ms[y[s] as usize][s / 64] |= 1 << (s % 64);
                }
                ms
            }
            _ => Vec::new(),
        };
        let parent = self.parent_stats(idx);
        (0..self.m.n_features())
            .into_par_iter()
            .with_min_len(32)
            .map_init(
                || vec![0.0f64; 260 * 3.max(self.classes.map_or(0, |c| c.1))],
                |buf, f| self.eval_feature(f, idx, &masks, &parent, buf),
            )
            .reduce(|| None, better)
            .map(|c| self.refine(c, idx, &parent))
            .filter(|c| c.gain > 1e-12)
    }

    /// Exact CART threshold for the winning continuous feature: scans the distinct
    /// values of the node's samples in the two bins around the chosen boundary and
    /// keeps the best midpoint (never worse than the bin boundary itself).
    fn refine(&self, cand: Candidate, idx: &[u32], parent: &[f64]) -> Candidate {
        let Column::Continuous(c) = self.m.columns[cand.feature] else {
            return cand;
        };
        let Some(binned) = self.binned[c].as_ref() else {
            return cand;
        };
        let col = &self.m.continuous[c];
        let k = cand.k as u8;
        let k_stats = parent.len();
        let mut left = vec![0.0f64; k_stats];
        let mut near: Vec<(f32, usize)> = Vec::new();
        let add = |acc: &mut [f64], s: usize| {
            if let Some((y, _)) = self.classes {
                acc[y[s] as usize] += 1.0;
            } else if let Some(v) = self.values {
                acc[0] += 1.0;
                acc[1] += v[s];
                acc[2] += v[s] * v[s];
            }
        };
        for &s in idx {
            let s = s as usize;
            let b = binned.bins[s];
            let v = col[s];
            if b < k {
                add(&mut left, s);
            } else if (b == k || b == k + 1) && !v.is_nan() {
                near.push((v, s));
            }
        }
        near.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        let mut best = cand;
        for i in 0..near.len() {
            add(&mut left, near[i].1);
            let Some(&(next, _)) = near.get(i + 1) else {
                break;
            };
            let v = near[i].0;
            if next <= v {
                continue;
            }
            if let Some(gain) = self.score(&left, parent)
                && gain > best.gain
            {
                let m = v + (next - v) * 0.5;
                best = Candidate {
                    gain,
                    exact: Some(if m <= v { next } else { m }),
                    ..cand
                };
            }
        }
        best
    }

    /// Totals of the node: class counts, or (count, sum, sum of squares).
    fn parent_stats(&self, idx: &[u32]) -> Vec<f64> {
        if let Some((y, c)) = self.classes {
            let mut counts = vec![0.0; c];
            for &s in idx {
                counts[y[s as usize] as usize] += 1.0;
            }
            counts
        } else {
            let v = self.values.unwrap_or(&[]);
            let mut t = vec![0.0; 3];
            for &s in idx {
                let x = v[s as usize];
                t[0] += 1.0;
                t[1] += x;
                t[2] += x * x;
            }
            t
        }
    }

    fn score(&self, left: &[f64], parent: &[f64]) -> Option<f64> {
        let min_leaf = self.params.min_samples_leaf as f64;
        if self.classes.is_some() {
            let nl: f64 = left.iter().sum();
            let n: f64 = parent.iter().sum();
            let nr = n - nl;
            if nl < min_leaf || nr < min_leaf {
                return None;
            }
            let cr = self.params.criterion;
            let right = parent.iter().zip(left).map(|(p, l)| p - l);
            Some(
                n * class_impurity(parent.iter().copied(), n, cr)
                    - nl * class_impurity(left.iter().copied(), nl, cr)
                    - nr * class_impurity(right, nr, cr),
            )
        } else {
            let (nl, sl) = (left[0], left[1]);
            let (n, s) = (parent[0], parent[1]);
            let nr = n - nl;
            if nl < min_leaf || nr < min_leaf {
                return None;
            }
            let sr = s - sl;
            // SSE decrease = sl²/nl + sr²/nr − s²/n.
            Some(sl * sl / nl + sr * sr / nr - s * s / n)
        }
    }

    fn eval_feature(
        &self,
        f: usize,
        idx: &[u32],
        masks: &[Vec<u64>],
        parent: &[f64],
        buf: &mut [f64],
    ) -> Option<Candidate> {
        let k_stats = parent.len();
        match self.m.columns[f] {
            Column::Binary(b) => {
                let col = self.m.binary.column(b);
                // Statistics of the samples whose bit is 1, then of the left child (bit 0),
                // in the caller's scratch buffer (no allocation per feature).
                let (ones, rest) = buf.split_at_mut(k_stats);
                let left = &mut rest[..k_stats];
                ones.iter_mut().for_each(|x| *x = 0.0);
                if !masks.is_empty() {
                    for (c, mask) in masks.iter().enumerate() {
                        ones[c] = col
                            .iter()
                            .zip(mask)
                            .map(|(a, b)| (a & b).count_ones())
                            .sum::<u32>() as f64;
                    }
                } else if let Some((y, _)) = self.classes {
                    for &s in idx {
                        let s = s as usize;
                        if (col[s / 64] >> (s % 64)) & 1 == 1 {
                            ones[y[s] as usize] += 1.0;
                        }
                    }
                } else {
                    let v = self.values.unwrap_or(&[]);
                    for &s in idx {
                        let s = s as usize;
                        if (col[s / 64] >> (s % 64)) & 1 == 1 {
                            let x = v[s];
                            ones[0] += 1.0;
                            ones[1] += x;
                            ones[2] += x * x;
                        }
                    }
                }
                for j in 0..k_stats {
                    left[j] = parent[j] - ones[j];
                }
                self.score(left, parent).map(|gain| Candidate {
                    gain,
                    feature: f,
                    k: 0,
                    exact: None,
                })
            }
            Column::Continuous(c) => {
                let binned = self.binned[c].as_ref()?;
                let nt = binned.thresholds.len();
                if nt == 0 {
                    return None;
                }
                let nb = nt + 1;
                let (hist, rest) = buf.split_at_mut(nb * k_stats);
                hist.iter_mut().for_each(|x| *x = 0.0);
                let bins = &binned.bins;
                if let Some((y, _)) = self.classes {
                    for &s in idx {
                        let s = s as usize;
                        hist[bins[s] as usize * k_stats + y[s] as usize] += 1.0;
                    }
                } else {
                    let v = self.values.unwrap_or(&[]);
                    for &s in idx {
                        let s = s as usize;
                        let x = v[s];
                        let o = bins[s] as usize * 3;
                        hist[o] += 1.0;
                        hist[o + 1] += x;
                        hist[o + 2] += x * x;
                    }
                }
                let left = &mut rest[..k_stats];
                left.iter_mut().for_each(|x| *x = 0.0);
                let mut best: Option<Candidate> = None;
                for k in 0..nt {
                    let mut any = false;
                    for j in 0..k_stats {
                        let h = hist[k * k_stats + j];
                        any |= h != 0.0;
                        left[j] += h;
                    }
                    if !any {
                        continue;
                    }
                    if let Some(gain) = self.score(left, parent)
                        && best.is_none_or(|b| gain > b.gain)
                    {
                        best = Some(Candidate {
                            gain,
                            feature: f,
                            k,
                            exact: None,
                        });
                    }
                }
                best
            }
        }
    }

    fn goes_left(&self, cand: &Candidate, s: usize) -> bool {
        match self.m.columns[cand.feature] {
            Column::Binary(b) => !self.m.binary.get(b, s),
            Column::Continuous(c) => match cand.exact {
                Some(t) => self.m.continuous[c][s] < t,
                None => self.binned[c]
                    .as_ref()
                    .is_some_and(|bn| (bn.bins[s] as usize) <= cand.k),
            },
        }
    }
}

impl Tree {
    /// Fits a tree on the matrix rows `train` (sample indices) predicting `target`,
    /// summarising `performance` in every node.
    pub fn fit(
        m: &FeatureMatrix,
        train: &[usize],
        target: &Target,
        performance: Option<&Performance>,
        params: &TreeParams,
    ) -> Result<Tree, ConditionsError> {
        params.validate()?;
        if train.is_empty() || m.n_samples == 0 {
            return Err(ConditionsError::field("episodes", "no training samples"));
        }
        if target.len() != m.n_samples {
            return Err(ConditionsError::field(
                "label",
                "one label per sample is needed",
            ));
        }
        if train.len() < params.min_samples_leaf {
            return Err(ConditionsError::field(
                "min_leaf",
                format!(
                    "{} training samples are fewer than the leaf minimum {}",
                    train.len(),
                    params.min_samples_leaf
                ),
            ));
        }
        if train.iter().any(|&s| s >= m.n_samples) {
            return Err(ConditionsError::field("train", "sample index out of range"));
        }
        let (classes, values, criterion_ok) = match target {
            Target::Classes { names, y, .. } => {
                if names.is_empty() || y.iter().any(|&c| c as usize >= names.len()) {
                    return Err(ConditionsError::field("label", "class index out of range"));
                }
                (
                    Some((y.as_slice(), names.len())),
                    None,
                    params.criterion != Criterion::Mse,
                )
            }
            Target::Values { y, .. } => {
                if train.iter().any(|&s| !y[s].is_finite()) {
                    return Err(ConditionsError::field("label", "values must be finite"));
                }
                (None, Some(y.as_slice()), params.criterion == Criterion::Mse)
            }
        };
        if !criterion_ok {
            return Err(ConditionsError::field(
                "criterion",
                "use gini/entropy for class labels and mse for continuous labels",
            ));
        }
        let rows: Vec<u32> = train.iter().map(|&s| s as u32).collect();
        let binned: Vec<Option<Binned>> = m
            .continuous
            .par_iter()
            .map(|col| Some(bin_feature(col, &rows, params.bins)))
            .collect();
        let fitter = Fitter {
            m,
            binned,
            classes,
            values,
            params,
            n_train: train.len(),
        };
        let mut raw: Vec<RawNode> = Vec::new();
        let mut heap = BinaryHeap::new();
        let root_best = if params.max_depth > 0 {
            fitter.best_split(&rows)
        } else {
            None
        };
        raw.push((rows.clone(), 0, None));
        heap.push(Pending {
            id: 0,
            idx: rows,
            depth: 0,
            best: root_best,
        });
        let mut leaves = 1usize;
        while let Some(p) = heap.pop() {
            let Some(cand) = p.best else { continue };
            if params.max_leaves.is_some_and(|l| leaves >= l) {
                break;
            }
            let (l_idx, r_idx): (Vec<u32>, Vec<u32>) = p
                .idx
                .iter()
                .partition(|&&s| fitter.goes_left(&cand, s as usize));
            let depth = p.depth + 1;
            let mut ids = [0usize; 2];
            for (j, child) in [l_idx, r_idx].into_iter().enumerate() {
                let id = raw.len();
                ids[j] = id;
                let best = if depth < params.max_depth {
                    fitter.best_split(&child)
                } else {
                    None
                };
                raw.push((child.clone(), depth, None));
                heap.push(Pending {
                    id,
                    idx: child,
                    depth,
                    best,
                });
            }
            raw[p.id].2 = Some((cand, ids[0], ids[1]));
            leaves += 1;
        }
        // Pre-order renumbering and node summaries.
        let mut order = Vec::with_capacity(raw.len());
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            order.push(i);
            if let Some((_, l, r)) = raw[i].2 {
                stack.push(r);
                stack.push(l);
            }
        }
        let mut new_id = vec![0usize; raw.len()];
        for (k, &i) in order.iter().enumerate() {
            new_id[i] = k;
        }
        let mut nodes = Vec::with_capacity(order.len());
        for &i in &order {
            let (idx, depth, split) = &raw[i];
            let impurity = fitter.node_impurity(idx);
            let (counts, prediction, value) = match target {
                Target::Classes { names, y, .. } => {
                    let mut counts = vec![0usize; names.len()];
                    for &s in idx {
                        counts[y[s as usize] as usize] += 1;
                    }
                    let (best, &cnt) = counts
                        .iter()
                        .enumerate()
                        .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))
                        .unwrap_or((0, &0));
                    let share = if idx.is_empty() {
                        0.0
                    } else {
                        cnt as f64 / idx.len() as f64
                    };
                    (counts, names[best].clone(), share)
                }
                Target::Values { y, unit, .. } => {
                    let mean =
                        idx.iter().map(|&s| y[s as usize]).sum::<f64>() / idx.len().max(1) as f64;
                    (Vec::new(), super::format_quantity(mean, unit), mean)
                }
            };
            let split = split.map(|(cand, l, r)| {
                let info = &m.features[cand.feature];
                let threshold = match m.columns[cand.feature] {
                    Column::Continuous(c) => fitter.binned[c]
                        .as_ref()
                        .map(|b| f64::from(cand.exact.unwrap_or(b.thresholds[cand.k]))),
                    Column::Binary(_) => None,
                };
                Split {
                    feature: cand.feature,
                    name: info.name.clone(),
                    unit: info.unit.clone(),
                    binary: info.binary,
                    negation: info.binary.then(|| info.negated_name()),
                    threshold,
                    left: new_id[l],
                    right: new_id[r],
                    gain: cand.gain / fitter.n_train as f64,
                }
            });
            nodes.push(Node {
                id: new_id[i],
                depth: *depth,
                n: idx.len(),
                counts,
                prediction,
                value,
                impurity,
                performance: performance.map(|p| LeafPerformance::of(p, idx)),
                split,
            });
        }
        let (task, classes, unit) = match target {
            Target::Classes { names, .. } => ("classification", names.clone(), String::new()),
            Target::Values { unit, .. } => ("regression", Vec::new(), unit.clone()),
        };
        Ok(Tree {
            task: task.into(),
            label: target.label().into(),
            unit,
            classes,
            params: params.clone(),
            nodes,
        })
    }

    /// The leaf reached by a sample whose feature values `value(feature index)` gives.
    pub fn leaf_for(&self, value: impl Fn(usize) -> f64) -> usize {
        let mut i = 0;
        while let Some(s) = self.nodes.get(i).and_then(|n| n.split.as_ref()) {
            let v = value(s.feature);
            let left = match s.threshold {
                Some(t) => v < t,
                None => v < 0.5,
            };
            i = if left { s.left } else { s.right };
        }
        i
    }

    /// The leaf reached by sample `s` of a matrix with the same columns.
    pub fn leaf_of_sample(&self, m: &FeatureMatrix, s: usize) -> usize {
        self.leaf_for(|f| match m.columns[f] {
            Column::Continuous(c) => f64::from(m.continuous[c][s]),
            Column::Binary(b) => f64::from(u8::from(m.binary.get(b, s))),
        })
    }

    /// Leaf ids, in pre-order.
    pub fn leaves(&self) -> Vec<usize> {
        self.nodes
            .iter()
            .filter(|n| n.split.is_none())
            .map(|n| n.id)
            .collect()
    }

    /// Maximum depth reached.
    pub fn depth(&self) -> usize {
        self.nodes.iter().map(|n| n.depth).max().unwrap_or(0)
    }

    /// Fraction of `rows` whose class the tree predicts (classification only).
    pub fn accuracy(&self, m: &FeatureMatrix, rows: &[usize], target: &Target) -> Option<f64> {
        let Target::Classes { names, y, .. } = target else {
            return None;
        };
        if rows.is_empty() {
            return None;
        }
        let hits = rows
            .iter()
            .filter(|&&s| {
                let leaf = &self.nodes[self.leaf_of_sample(m, s)];
                names[y[s] as usize] == leaf.prediction
            })
            .count();
        Some(hits as f64 / rows.len() as f64)
    }

    /// (R², RMSE) of a regression tree on `rows`.
    pub fn regression_scores(
        &self,
        m: &FeatureMatrix,
        rows: &[usize],
        target: &Target,
    ) -> Option<(f64, f64)> {
        let Target::Values { y, .. } = target else {
            return None;
        };
        if rows.is_empty() {
            return None;
        }
        let mean = rows.iter().map(|&s| y[s]).sum::<f64>() / rows.len() as f64;
        let (mut sse, mut sst) = (0.0, 0.0);
        for &s in rows {
            let pred = self.nodes[self.leaf_of_sample(m, s)].value;
            sse += (y[s] - pred).powi(2);
            sst += (y[s] - mean).powi(2);
        }
        let r2 = if sst > 0.0 { 1.0 - sse / sst } else { 0.0 };
        Some((r2, (sse / rows.len() as f64).sqrt()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conditions::features::{FeatureInfo, FeatureKind};

    #[test]
    fn bins_put_thresholds_between_distinct_values() {
        let col = vec![0.1f32, 0.5, 0.5, 0.9, f32::NAN];
        let b = bin_feature(&col, &[0, 1, 2, 3, 4], 256);
        assert_eq!(b.thresholds, vec![0.3, 0.7]);
        assert_eq!(b.bins, vec![0, 1, 1, 2, 2]);
    }

    #[test]
    fn limits_are_validated() {
        let m = FeatureMatrix::from_columns(
            vec![(
                FeatureInfo::continuous("x", "", FeatureKind::Column),
                vec![0.0, 1.0],
            )],
            vec![],
        )
        .unwrap();
        let t = Target::Classes {
            label: "y".into(),
            names: vec!["a".into(), "b".into()],
            y: vec![0, 1],
        };
        let bad = TreeParams {
            max_depth: 0,
            ..Default::default()
        };
        assert!(Tree::fit(&m, &[0, 1], &t, None, &bad).is_err());
        let few = TreeParams {
            min_samples_leaf: 5,
            ..Default::default()
        };
        let e = Tree::fit(&m, &[0, 1], &t, None, &few)
            .unwrap_err()
            .to_string();
        assert!(e.contains("min_leaf"), "{e}");
        assert!(Tree::fit(&m, &[], &t, None, &TreeParams::default()).is_err());
    }

    #[test]
    fn regression_splits_at_the_step() {
        let xs: Vec<f32> = (0..200).map(|i| i as f32 / 200.0).collect();
        let y: Vec<f64> = xs
            .iter()
            .map(|&x| if x < 0.3 { 1.0 } else { 5.0 })
            .collect();
        let m = FeatureMatrix::from_columns(
            vec![(FeatureInfo::continuous("x", "m", FeatureKind::Column), xs)],
            vec![],
        )
        .unwrap();
        let t = Target::Values {
            label: "y".into(),
            unit: "s".into(),
            y,
        };
        let p = TreeParams {
            criterion: Criterion::Mse,
            max_depth: 1,
            min_samples_leaf: 5,
            ..Default::default()
        };
        let rows: Vec<usize> = (0..200).collect();
        let tree = Tree::fit(&m, &rows, &t, None, &p).unwrap();
        let s = tree.nodes[0].split.as_ref().unwrap();
        assert!((s.threshold.unwrap() - 0.2975).abs() < 1e-4);
        let (r2, rmse) = tree.regression_scores(&m, &rows, &t).unwrap();
        assert!(r2 > 0.999 && rmse < 1e-9, "{r2} {rmse}");
    }
}
