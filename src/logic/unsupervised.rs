//! Unsupervised LTLf learning: cluster unlabelled traces and describe each
//! cluster by a formula, maximising homogeneity gain.
//!
//! Start from [`learn_unsupervised`] and the [`TraceDistance`] trait (the
//! default is [`HammingDistance`]; the strategy module supplies DTW, edit and
//! stretch distances). The algorithm alternates, as in simultaneous clustering
//! and inference:
//!
//! 1. an initial partition by k-medoids over the trace distance;
//! 2. for each cluster, the binary learner finds a small formula separating it
//!    from the other traces (within `max_error`);
//! 3. every trace moves to the cluster whose formula it satisfies; a trace that
//!    satisfies several formulas or none goes to the nearest medoid among those
//!    (or among all clusters);
//! 4. repeat until the partition is stable; keep the round with the highest
//!    score (ties: the lower k-medoids cost); restart from several k-medoids
//!    seeds and keep the best run;
//! 5. learn the final formulas on the kept partition (exactly if possible,
//!    else within `max_error`).
//!
//! The score is the mean normalised *homogeneity gain* of the cluster formulas:
//! for cluster `c` with membership `Y` and formula `φ`, `IG = H(Y) − H(Y | φ)`
//! (entropies in bits over the traces), divided by `H(Y)`; 1 means every
//! formula holds exactly on its cluster.

use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng, rngs::StdRng};

use super::english::Descriptions;
use super::eval::{self, Layout};
use super::formula::{Formula, OpSet};
use super::learn::{LearnConfig, LearnError, Learned, learn_on};
use super::sample::{Sample, Trace, VarKind};

/// A distance between two traces (≥ 0, 0 for identical traces).
pub trait TraceDistance: Send + Sync {
    /// Distance between `a` and `b`.
    fn distance(&self, a: &Trace, b: &Trace) -> f64;
}

/// Default distance: the mean absolute difference over aligned positions and
/// variables, the shorter trace padded by repeating its last step (so a trace
/// that stays in its final state longer is close to its shorter self).
#[derive(Debug, Clone, Copy, Default)]
pub struct HammingDistance;

impl TraceDistance for HammingDistance {
    fn distance(&self, a: &Trace, b: &Trace) -> f64 {
        let n = a.len().max(b.len());
        if a.is_empty() || b.is_empty() {
            return if n == 0 { 0.0 } else { 1.0 };
        }
        let w = a.steps.first().map_or(0, |s| s.len()).max(1);
        let mut d = 0.0;
        for i in 0..n {
            let sa = &a.steps[i.min(a.len() - 1)];
            let sb = &b.steps[i.min(b.len() - 1)];
            d += sa.iter().zip(sb).map(|(x, y)| (x - y).abs()).sum::<f64>();
        }
        d / (n * w) as f64
    }
}

/// Settings of the unsupervised learner.
#[derive(Debug, Clone)]
pub struct UnsupervisedConfig {
    /// Number of clusters.
    pub k: usize,
    /// Largest formula size per cluster.
    pub max_size: usize,
    /// Misclassified fraction accepted for each cluster formula.
    pub max_error: f64,
    /// Alternation rounds at most.
    pub rounds: usize,
    /// Total wall-clock limit.
    pub timeout: Duration,
    /// Seed of the k-medoids initialisation.
    pub seed: u64,
    /// Independent k-medoids initialisations (seeds `seed`, `seed + 1`, …); the
    /// best-scoring run is kept.
    pub restarts: usize,
    /// Operators allowed (None: the sample's list, else all).
    pub ops: Option<OpSet>,
}

impl Default for UnsupervisedConfig {
    fn default() -> Self {
        UnsupervisedConfig {
            k: 2,
            max_size: 5,
            max_error: 0.1,
            rounds: 8,
            timeout: Duration::from_secs(60),
            seed: 1,
            restarts: 5,
            ops: None,
        }
    }
}

/// One cluster and its formula.
#[derive(Debug, Clone)]
pub struct Cluster {
    /// Formula describing the cluster against the other traces.
    pub formula: Formula,
    /// Its size.
    pub size: usize,
    /// English rendering.
    pub english: String,
    /// Indices (into the input traces) of the members.
    pub members: Vec<usize>,
    /// One-vs-rest accuracy of the formula.
    pub accuracy: f64,
    /// Homogeneity gain of the formula, in bits.
    pub homogeneity_gain: f64,
}

/// Result of the unsupervised learner.
#[derive(Debug, Clone)]
pub struct UnsupervisedResult {
    /// The clusters.
    pub clusters: Vec<Cluster>,
    /// Cluster index of every input trace.
    pub labels: Vec<usize>,
    /// Mean normalised homogeneity gain (the objective, in [0, 1]).
    pub score: f64,
    /// Rounds run.
    pub rounds: usize,
    /// Wall-clock seconds.
    pub seconds: f64,
}

fn entropy(p: f64) -> f64 {
    if p <= 0.0 || p >= 1.0 {
        0.0
    } else {
        -(p * p.log2() + (1.0 - p) * (1.0 - p).log2())
    }
}

/// Homogeneity gain (bits) of a formula's truth values `sat` for membership `member`.
pub(crate) fn homogeneity_gain(member: &[bool], sat: &[bool]) -> (f64, f64) {
    let n = member.len() as f64;
    if n == 0.0 {
        return (0.0, 0.0);
    }
    let m = member.iter().filter(|&&x| x).count() as f64;
    let h = entropy(m / n);
    let mut cond = 0.0;
    for side in [true, false] {
        let idx: Vec<usize> = (0..member.len()).filter(|&i| sat[i] == side).collect();
        if idx.is_empty() {
            continue;
        }
        let mm = idx.iter().filter(|&&i| member[i]).count() as f64;
        cond += idx.len() as f64 / n * entropy(mm / idx.len() as f64);
    }
    (h - cond, h)
}

fn medoid(members: &[usize], d: &[Vec<f64>]) -> Option<usize> {
    members.iter().copied().min_by(|&a, &b| {
        let sa: f64 = members.iter().map(|&j| d[a][j]).sum();
        let sb: f64 = members.iter().map(|&j| d[b][j]).sum();
        sa.total_cmp(&sb).then(a.cmp(&b))
    })
}

/// Sum of distances of every trace to its cluster's medoid.
fn clustering_cost(labels: &[usize], k: usize, d: &[Vec<f64>]) -> f64 {
    (0..k)
        .map(|c| {
            let members: Vec<usize> = (0..labels.len()).filter(|&i| labels[i] == c).collect();
            medoid(&members, d).map_or(0.0, |m| members.iter().map(|&i| d[i][m]).sum())
        })
        .sum()
}

fn kmedoids(d: &[Vec<f64>], k: usize, rng: &mut StdRng) -> Vec<usize> {
    let n = d.len();
    // k-medoids++ seeding.
    let mut meds = vec![rng.random_range(0..n)];
    while meds.len() < k {
        let w: Vec<f64> = (0..n)
            .map(|i| {
                meds.iter()
                    .map(|&m| d[i][m])
                    .fold(f64::INFINITY, f64::min)
                    .powi(2)
            })
            .collect();
        let total: f64 = w.iter().sum();
        if total <= 0.0 {
            // All remaining traces coincide with medoids: take any non-medoid.
            match (0..n).find(|i| !meds.contains(i)) {
                Some(i) => meds.push(i),
                None => break,
            }
            continue;
        }
        let mut r = rng.random::<f64>() * total;
        let mut pick = n - 1;
        for (i, &wi) in w.iter().enumerate() {
            if r < wi {
                pick = i;
                break;
            }
            r -= wi;
        }
        meds.push(pick);
    }
    let mut labels = vec![0usize; n];
    for _ in 0..30 {
        for (i, l) in labels.iter_mut().enumerate() {
            *l = (0..meds.len())
                .min_by(|&a, &b| d[i][meds[a]].total_cmp(&d[i][meds[b]]).then(a.cmp(&b)))
                .unwrap_or(0);
        }
        let new: Vec<usize> = (0..meds.len())
            .map(|c| {
                let members: Vec<usize> = (0..n).filter(|&i| labels[i] == c).collect();
                medoid(&members, d).unwrap_or(meds[c])
            })
            .collect();
        if new == meds {
            break;
        }
        meds = new;
    }
    labels
}

/// Clusters the traces of `sample` (positives and negatives together, labels
/// ignored) into `cfg.k` groups, each described by a formula.
pub fn learn_unsupervised(
    sample: &Sample,
    cfg: &UnsupervisedConfig,
    dist: &dyn TraceDistance,
) -> Result<UnsupervisedResult, LearnError> {
    let start = Instant::now();
    let traces: Vec<&Trace> = sample.all_traces();
    let n = traces.len();
    if n == 0 {
        return Err(LearnError::Empty);
    }
    if cfg.k < 2 || cfg.k > n {
        return Err(LearnError::Param(format!(
            "k must be between 2 and the number of traces ({n}), got {}",
            cfg.k
        )));
    }
    let signal = sample.vars.iter().any(|v| v.kind == VarKind::Numeric);
    let d: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| dist.distance(traces[i], traces[j]))
                .collect()
        })
        .collect();
    let restarts = cfg.restarts.max(1);
    let per_call = cfg.timeout.as_secs_f64() / (restarts * cfg.rounds.max(1) * cfg.k) as f64;
    let lcfg = LearnConfig {
        max_size: cfg.max_size,
        max_error: cfg.max_error,
        timeout: Duration::from_secs_f64(per_call.max(0.05)),
        ops: cfg.ops.clone(),
        ..LearnConfig::default()
    };
    let desc = Descriptions::from_map(&sample.descriptions);
    let layout = Layout::of(&traces);
    let resolve = |nm: &str| sample.var_index(nm);
    let mut best: Option<(f64, f64, Vec<usize>, Vec<Formula>)> = None;
    let mut rounds = 0;
    for restart in 0..restarts {
        let mut rng = StdRng::seed_from_u64(cfg.seed.wrapping_add(restart as u64));
        let mut labels = kmedoids(&d, cfg.k, &mut rng);
        for _round in 0..cfg.rounds.max(1) {
            if start.elapsed() > cfg.timeout {
                break;
            }
            rounds += 1;
            // Learn one formula per cluster.
            let mut formulas: Vec<Formula> = Vec::with_capacity(cfg.k);
            for c in 0..cfg.k {
                let pos: Vec<&Trace> = (0..n)
                    .filter(|&i| labels[i] == c)
                    .map(|i| traces[i])
                    .collect();
                let neg: Vec<&Trace> = (0..n)
                    .filter(|&i| labels[i] != c)
                    .map(|i| traces[i])
                    .collect();
                let f = if pos.is_empty() {
                    Formula::False
                } else if neg.is_empty() {
                    Formula::True
                } else {
                    learn_on(sample, &pos, &neg, &lcfg, signal, &desc)?.formula
                };
                formulas.push(f);
            }
            let sat: Vec<Vec<bool>> = formulas
                .iter()
                .map(|f| {
                    eval::eval_formula(f, &sample.vars, &resolve, &layout, &traces)
                        .map(|v| layout.holds(&v))
                })
                .collect::<Result<_, _>>()?;
            let score_of = |labels: &[usize]| -> f64 {
                let mut s = 0.0;
                for (c, sc) in sat.iter().enumerate() {
                    let member: Vec<bool> = labels.iter().map(|&l| l == c).collect();
                    let (ig, h) = homogeneity_gain(&member, sc);
                    s += if h > 0.0 { ig / h } else { 0.0 };
                }
                s / cfg.k as f64
            };
            let s_now = score_of(&labels);
            let cost = clustering_cost(&labels, cfg.k, &d);
            // Higher score first; among equal scores the tighter partition (k-medoids cost).
            if best.as_ref().is_none_or(|(b, bc, _, _)| {
                s_now > *b + 1e-9 || ((s_now - *b).abs() <= 1e-9 && cost < *bc - 1e-12)
            }) {
                best = Some((s_now, cost, labels.clone(), formulas.clone()));
            }
            // Reassign by formula satisfaction, ties by the nearest medoid.
            let meds: Vec<Option<usize>> = (0..cfg.k)
                .map(|c| medoid(&(0..n).filter(|&i| labels[i] == c).collect::<Vec<_>>(), &d))
                .collect();
            let near = |i: usize, cands: &[usize]| -> usize {
                cands
                    .iter()
                    .copied()
                    .min_by(|&a, &b| {
                        let da = meds[a].map_or(f64::INFINITY, |m| d[i][m]);
                        let db = meds[b].map_or(f64::INFINITY, |m| d[i][m]);
                        da.total_cmp(&db).then(a.cmp(&b))
                    })
                    .unwrap_or(labels[i])
            };
            let all: Vec<usize> = (0..cfg.k).collect();
            let new: Vec<usize> = (0..n)
                .map(|i| {
                    let s: Vec<usize> = (0..cfg.k).filter(|&c| sat[c][i]).collect();
                    match s.len() {
                        1 => s[0],
                        0 => near(i, &all),
                        _ => {
                            if s.contains(&labels[i]) {
                                labels[i]
                            } else {
                                near(i, &s)
                            }
                        }
                    }
                })
                .collect();
            // Keep every cluster non-empty: a cluster that would empty keeps its members.
            let mut new = new;
            for c in 0..cfg.k {
                if !new.contains(&c) {
                    for i in 0..n {
                        if labels[i] == c {
                            new[i] = c;
                        }
                    }
                }
            }
            if new == labels {
                break;
            }
            labels = new;
        }
    }
    let Some((_, _, labels, _)) = best else {
        return Err(LearnError::Empty);
    };
    // Final formulas on the chosen partition, with their figures.
    let mut clusters = Vec::new();
    let mut score = 0.0;
    for c in 0..cfg.k {
        let members: Vec<usize> = (0..n).filter(|&i| labels[i] == c).collect();
        let pos: Vec<&Trace> = members.iter().map(|&i| traces[i]).collect();
        let neg: Vec<&Trace> = (0..n)
            .filter(|&i| labels[i] != c)
            .map(|i| traces[i])
            .collect();
        let l = if pos.is_empty() || neg.is_empty() {
            let f = if pos.is_empty() {
                Formula::False
            } else {
                Formula::True
            };
            Learned {
                size: 1,
                english: super::english::english(&f, &desc),
                formula: f,
                accuracy: 1.0,
                errors: 0,
                seconds: 0.0,
                optimal: true,
                within_budget: true,
                timed_out: false,
            }
        } else {
            // Prefer an exact description of the final partition; fall back to the tolerant one.
            // The final formulas get the remaining time, shared by the clusters.
            let left = cfg.timeout.saturating_sub(start.elapsed()).as_secs_f64() / cfg.k as f64;
            let exact = LearnConfig {
                max_error: 0.0,
                timeout: Duration::from_secs_f64(left.max(per_call).max(0.5)),
                ..lcfg.clone()
            };
            let l = learn_on(sample, &pos, &neg, &exact, signal, &desc)?;
            if l.within_budget {
                l
            } else {
                learn_on(sample, &pos, &neg, &lcfg, signal, &desc)?
            }
        };
        let v = eval::eval_formula(&l.formula, &sample.vars, &resolve, &layout, &traces)?;
        let sat = layout.holds(&v);
        let member: Vec<bool> = labels.iter().map(|&x| x == c).collect();
        let (ig, h) = homogeneity_gain(&member, &sat);
        score += if h > 0.0 { ig / h } else { 0.0 };
        clusters.push(Cluster {
            size: l.size,
            english: l.english,
            formula: l.formula,
            members,
            accuracy: l.accuracy,
            homogeneity_gain: ig,
        });
    }
    Ok(UnsupervisedResult {
        clusters,
        labels,
        score: score / cfg.k as f64,
        rounds,
        seconds: start.elapsed().as_secs_f64(),
    })
}
