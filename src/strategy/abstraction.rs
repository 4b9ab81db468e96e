//! Trajectory abstraction (report §4.4.1): per-step feature levels, the time
//! granularity, abstract trajectories and their folding.
//!
//! * [`levels_of`] asks the application for its raw feature values and turns
//!   them into levels (`rows[t][f]`).
//! * [`coarsen`] groups rows into windows of `w` control steps, each window
//!   taking every feature's most frequent level (ties: the level seen first).
//! * [`collapse`] merges consecutive identical rows: an abstract trajectory is
//!   the sequence of distinct consecutive feature vectors.
//! * [`choose_granularity`] picks the coarsest window that *keeps the features'
//!   variation*: among the candidates `1, 2, 3, 4, 5, 6, 8, 10, 12, 16, 20`
//!   (scanned in order, stopping at the first failure), the largest `w` that
//!   keeps at least [`PRESERVED_MIN`] of the level changes: over the
//!   (trajectory, feature) pairs whose feature varies in that trajectory, the
//!   mean of `min(1, changes at w / changes at w = 1)`, a change being a step
//!   between consecutive runs of the feature's level sequence.
//! * [`fold`] folds identical abstract trajectories into unique ones with counts.

use std::collections::HashMap;

use crate::contract::{AbstractFeature, AppError, Application, Trajectory, abstract_values};

/// Mean fraction of level changes a granularity must keep.
pub const PRESERVED_MIN: f64 = 0.9;

/// Candidate window lengths, in control steps.
pub const CANDIDATES: [usize; 11] = [1, 2, 3, 4, 5, 6, 8, 10, 12, 16, 20];

/// Levels of every feature at every control step of a trajectory.
pub fn levels_of(
    app: &dyn Application,
    features: &[AbstractFeature],
    t: &Trajectory,
) -> Result<Vec<Vec<u8>>, AppError> {
    let raw = app.feature_values(t)?;
    abstract_values(features, &raw, t)
}

/// Rows grouped into windows of `w` steps (the last window may be shorter),
/// each feature taking its most frequent level in the window.
pub fn coarsen(rows: &[Vec<u8>], w: usize) -> Vec<Vec<u8>> {
    if w <= 1 {
        return rows.to_vec();
    }
    rows.chunks(w)
        .map(|win| {
            let width = win[0].len();
            (0..width)
                .map(|f| {
                    let mut counts: Vec<(u8, usize)> = Vec::new();
                    for r in win {
                        match counts.iter_mut().find(|(l, _)| *l == r[f]) {
                            Some(c) => c.1 += 1,
                            None => counts.push((r[f], 1)),
                        }
                    }
                    // max_by_key returns the last maximum; keep the first seen.
                    let best = counts.iter().map(|c| c.1).max().unwrap_or(0);
                    counts.iter().find(|c| c.1 == best).map_or(0, |c| c.0)
                })
                .collect()
        })
        .collect()
}

/// Consecutive identical rows merged.
pub fn collapse(rows: &[Vec<u8>]) -> Vec<Vec<u8>> {
    let mut out: Vec<Vec<u8>> = Vec::with_capacity(rows.len());
    for r in rows {
        if out.last() != Some(r) {
            out.push(r.clone());
        }
    }
    out
}

/// Rows restricted to the columns `cols`.
pub fn project(rows: &[Vec<u8>], cols: &[usize]) -> Vec<Vec<u8>> {
    rows.iter()
        .map(|r| cols.iter().map(|&c| r[c]).collect())
        .collect()
}

/// One candidate granularity and the fraction of varying sequences it keeps.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct GranularityCheck {
    /// Window length in control steps.
    pub steps: usize,
    /// Mean fraction of level changes kept over varying (trajectory, feature) pairs.
    pub preserved: f64,
}

/// The chosen granularity and the candidates it was chosen from.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct Granularity {
    /// Window length in control steps.
    pub steps: usize,
    /// The same in seconds (`steps · dt`).
    pub seconds: f64,
    /// The criterion, in words.
    pub criterion: String,
    /// Every candidate scanned, in order.
    pub candidates: Vec<GranularityCheck>,
}

fn feature_runs(rows: &[Vec<u8>], f: usize) -> Vec<u8> {
    let mut out = Vec::new();
    for r in rows {
        if out.last() != Some(&r[f]) {
            out.push(r[f]);
        }
    }
    out
}

/// Picks the coarsest window that keeps the variation of the features `cols`
/// (see the module docs) over trajectories given as level rows.
pub fn choose_granularity(all: &[Vec<Vec<u8>>], cols: &[usize], dt: f64) -> Granularity {
    let base: Vec<Vec<Vec<u8>>> = all
        .iter()
        .map(|rows| cols.iter().map(|&f| feature_runs(rows, f)).collect())
        .collect();
    let varying: usize = base.iter().flatten().filter(|s| s.len() > 1).count();
    let mut candidates = Vec::new();
    let mut steps = 1;
    for &w in &CANDIDATES {
        let kept = if varying == 0 {
            1.0
        } else {
            let sum: f64 = all
                .iter()
                .zip(&base)
                .map(|(rows, b)| {
                    let c = coarsen(rows, w);
                    cols.iter()
                        .zip(b)
                        .filter(|(_, s)| s.len() > 1)
                        .map(|(f, s)| {
                            let changes = feature_runs(&c, *f).len() - 1;
                            (changes as f64 / (s.len() - 1) as f64).min(1.0)
                        })
                        .sum::<f64>()
                })
                .sum();
            sum / varying as f64
        };
        candidates.push(GranularityCheck {
            steps: w,
            preserved: kept,
        });
        if kept + 1e-12 < PRESERVED_MIN {
            break;
        }
        steps = w;
    }
    Granularity {
        steps,
        seconds: steps as f64 * dt,
        criterion: format!(
            "the largest window (candidates {CANDIDATES:?} control steps, scanned in order until one fails) whose per-window majority levels keep at least {:.0}% of the level changes (mean over the (trajectory, feature) pairs in which the feature varies of min(1, changes at w / changes at 1 step))",
            PRESERVED_MIN * 100.0
        ),
        candidates,
    }
}

/// Unique abstract trajectories with counts.
#[derive(Clone, Debug, Default)]
pub struct Folded {
    /// The unique sequences, in order of first appearance.
    pub unique: Vec<Vec<Vec<u8>>>,
    /// How many input trajectories each unique one stands for.
    pub counts: Vec<usize>,
    /// For every input trajectory, the index of its unique sequence.
    pub index_of: Vec<usize>,
}

/// Folds identical sequences.
pub fn fold(seqs: &[Vec<Vec<u8>>]) -> Folded {
    let mut map: HashMap<&Vec<Vec<u8>>, usize> = HashMap::new();
    let mut f = Folded::default();
    for s in seqs {
        let next = f.unique.len();
        let i = *map.entry(s).or_insert(next);
        if i == next {
            f.unique.push(s.clone());
            f.counts.push(0);
        }
        f.counts[i] += 1;
        f.index_of.push(i);
    }
    f
}

/// Symbol sequences for folded trajectories: every distinct row gets an id, and
/// `table[a * symbols + b]` is the Hamming step cost between rows `a` and `b`
/// (fraction of features that differ).
#[derive(Clone, Debug)]
pub struct Symbols {
    /// The distinct rows, indexed by symbol id.
    pub rows: Vec<Vec<u8>>,
    /// The sequences as symbol ids.
    pub seqs: Vec<Vec<u32>>,
    /// Step costs, `rows.len()²`.
    pub table: Vec<f32>,
}

/// Hamming step cost between two rows.
pub fn hamming(a: &[u8], b: &[u8]) -> f64 {
    let w = a.len().max(1);
    a.iter().zip(b).filter(|(x, y)| x != y).count() as f64 / w as f64
}

/// Symbolises sequences of rows.
pub fn symbolise(seqs: &[Vec<Vec<u8>>]) -> Symbols {
    let mut ids: HashMap<&Vec<u8>, u32> = HashMap::new();
    let mut rows: Vec<Vec<u8>> = Vec::new();
    let seqs_sym = seqs
        .iter()
        .map(|s| {
            s.iter()
                .map(|r| {
                    *ids.entry(r).or_insert_with(|| {
                        rows.push(r.clone());
                        (rows.len() - 1) as u32
                    })
                })
                .collect()
        })
        .collect();
    let n = rows.len();
    let mut table = vec![0f32; n * n];
    for a in 0..n {
        for b in 0..n {
            table[a * n + b] = hamming(&rows[a], &rows[b]) as f32;
        }
    }
    Symbols {
        rows,
        seqs: seqs_sym,
        table,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(v: &[[u8; 2]]) -> Vec<Vec<u8>> {
        v.iter().map(|r| r.to_vec()).collect()
    }

    #[test]
    fn coarsen_collapse_and_fold() {
        let r = rows(&[[0, 1], [0, 1], [1, 1], [1, 0], [1, 0], [1, 0]]);
        assert_eq!(coarsen(&r, 2), rows(&[[0, 1], [1, 1], [1, 0]]));
        // Ties take the first level seen.
        assert_eq!(coarsen(&rows(&[[0, 1], [1, 0]]), 2), rows(&[[0, 1]]));
        assert_eq!(collapse(&r), rows(&[[0, 1], [1, 1], [1, 0]]));
        let f = fold(&[collapse(&r), rows(&[[0, 0]]), collapse(&r)]);
        assert_eq!(f.unique.len(), 2);
        assert_eq!(f.counts, vec![2, 1]);
        assert_eq!(f.index_of, vec![0, 1, 0]);
    }

    #[test]
    fn granularity_keeps_slow_features_and_stops_at_fast_ones() {
        // Feature 0 changes every 8 steps, feature 1 every step.
        let slow: Vec<Vec<u8>> = (0..64).map(|t| vec![((t / 8) % 2) as u8, 0]).collect();
        let g = choose_granularity(std::slice::from_ref(&slow), &[0], 0.1);
        assert_eq!(g.steps, 8, "{g:?}");
        let fast: Vec<Vec<u8>> = (0..64).map(|t| vec![0, (t % 2) as u8]).collect();
        let g = choose_granularity(&[slow, fast], &[0, 1], 0.1);
        assert_eq!(g.steps, 1, "{g:?}");
        assert!(g.candidates[1].preserved < PRESERVED_MIN);
    }

    #[test]
    fn symbols_table_is_hamming() {
        let s = symbolise(&[rows(&[[0, 1], [1, 1]]), rows(&[[1, 0]])]);
        assert_eq!(s.rows.len(), 3);
        assert_eq!(s.seqs, vec![vec![0, 1], vec![2]]);
        assert_eq!(s.table[1], 0.5);
        assert_eq!(s.table[2], 1.0);
    }
}
