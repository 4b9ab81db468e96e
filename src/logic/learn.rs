//! Binary-classification learners: LTLf over Boolean features and SLTL over
//! Boolean and numeric features.
//!
//! Start from [`learn_binary`] and [`learn_signal`]; both return a [`Learned`]
//! (formula, size, accuracy, English, seconds). They prepare a search
//! [`Problem`] (identical traces folded with weights, one leaf per proposition
//! or predicate) and run the enumeration + set-cover engine of `search.rs`.
//!
//! SLTL thresholds are chosen from the data: for a numeric variable, every
//! midpoint between consecutive distinct per-trace minima, maxima and first
//! values is scored by how well the simple formulas `F(x > c)`, `G(x > c)`,
//! `F(x < c)`, `G(x < c)`, `x > c`, `x < c` separate the sample (exact, from the
//! per-trace statistics); the best `thresholds / 2` are kept, the rest spread
//! over the quantiles of all observed values. After the search every threshold
//! of the result is moved to a round number near the middle of the widest run
//! of value gaps that keeps its classification (a maximum-margin choice).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use super::english::{Descriptions, english};
use super::eval::{self, Bits, Layout};
use super::formula::{Cmp, Formula, OpSet};
use super::sample::{Sample, Trace, VarKind};
use super::search::{self, Problem, SearchConfig};

/// Settings shared by the learners.
#[derive(Debug, Clone)]
pub struct LearnConfig {
    /// Largest formula size.
    pub max_size: usize,
    /// Largest misclassified fraction accepted.
    pub max_error: f64,
    /// Wall-clock limit (anytime: the best formula so far is returned).
    pub timeout: Duration,
    /// Operators allowed (None: the sample's operator list, else all).
    pub ops: Option<OpSet>,
    /// Memory budget for stored vectors, in 64-bit words.
    pub memory_words: usize,
    /// Candidate thresholds kept per numeric variable (signal mode).
    pub thresholds: usize,
}

impl Default for LearnConfig {
    fn default() -> Self {
        LearnConfig {
            max_size: 10,
            max_error: 0.0,
            timeout: Duration::from_secs(60),
            ops: None,
            memory_words: 1 << 25,
            thresholds: 8,
        }
    }
}

/// A learned formula with its figures.
#[derive(Debug, Clone)]
pub struct Learned {
    /// The formula.
    pub formula: Formula,
    /// Its size (syntax-tree nodes).
    pub size: usize,
    /// Fraction of the sample's traces it classifies correctly.
    pub accuracy: f64,
    /// Misclassified traces.
    pub errors: usize,
    /// English rendering.
    pub english: String,
    /// Wall-clock seconds of the learner.
    pub seconds: f64,
    /// Whether it is proven smallest within the error budget.
    pub optimal: bool,
    /// Whether it is within the error budget (false: best effort).
    pub within_budget: bool,
    /// Whether the time limit stopped or curtailed the search.
    pub timed_out: bool,
}

/// Why a learner could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LearnError {
    /// No traces at all.
    #[error("empty sample: no traces")]
    Empty,
    /// Binary learning without positives or negatives.
    #[error(
        "binary learning needs positive and negative traces (got {pos} positive, {neg} negative); for positives only use --mode one-class"
    )]
    OneSided {
        /// Number of positives.
        pos: usize,
        /// Number of negatives.
        neg: usize,
    },
    /// A numeric variable in a Boolean-only mode.
    #[error("variable '{0}' has values other than 0/1; use --mode signal for numeric features")]
    Numeric(String),
    /// No usable variable.
    #[error("the sample has no variables")]
    NoVariables,
    /// Bad parameter.
    #[error("{0}")]
    Param(String),
    /// Evaluation failed.
    #[error(transparent)]
    Eval(#[from] eval::EvalError),
}

/// Traces folded by identity: unique traces with (positive, negative) counts.
pub(crate) struct Folded<'a> {
    /// Unique traces, the ones with positive weight first.
    pub traces: Vec<&'a Trace>,
    /// Number of leading positive entries.
    pub npos: usize,
    /// Multiplicity of each entry.
    pub weights: Vec<u32>,
}

fn trace_key(t: &Trace) -> Vec<u64> {
    let mut k = Vec::with_capacity(t.len() * t.steps.first().map_or(0, |s| s.len()) + 1);
    k.push(t.len() as u64);
    for s in &t.steps {
        k.extend(s.iter().map(|x| x.to_bits()));
    }
    k
}

pub(crate) fn fold<'a>(pos: &[&'a Trace], neg: &[&'a Trace]) -> Folded<'a> {
    let mut traces = Vec::new();
    let mut weights = Vec::new();
    let mut npos = 0;
    for (k, set) in [pos, neg].into_iter().enumerate() {
        let mut idx: HashMap<Vec<u64>, usize> = HashMap::new();
        for &t in set {
            let key = trace_key(t);
            if let Some(&i) = idx.get(&key) {
                weights[i] += 1;
            } else {
                idx.insert(key, traces.len());
                traces.push(t);
                weights.push(1u32);
            }
        }
        if k == 0 {
            npos = traces.len();
        }
    }
    Folded {
        traces,
        npos,
        weights,
    }
}

/// Leaves for the Boolean variables.
fn boolean_leaves(sample: &Sample, layout: &Layout, traces: &[&Trace]) -> Vec<(Formula, Bits)> {
    sample
        .vars
        .iter()
        .enumerate()
        .filter(|(_, v)| v.kind == VarKind::Boolean)
        .map(|(i, v)| {
            (
                Formula::atom(&v.name),
                eval::atom_bits(layout, traces, i, |x| x != 0.0),
            )
        })
        .collect()
}

/// All midpoints between consecutive distinct values of variable `v`.
fn midpoints(traces: &[&Trace], v: usize) -> Vec<f64> {
    let mut vals: Vec<f64> = traces
        .iter()
        .flat_map(|t| t.steps.iter().map(move |s| s[v]))
        .collect();
    vals.sort_by(f64::total_cmp);
    vals.dedup();
    vals.windows(2)
        .map(|w| w[0] + (w[1] - w[0]) / 2.0)
        .collect()
}

/// Chooses candidate thresholds for numeric variable `v` (see module docs).
///
/// The simple formulas `F(x > c)`, `G(x > c)`, `F(x < c)`, `G(x < c)` and the
/// atoms at position 0 only depend on each trace's minimum, maximum and first
/// value, so every midpoint between consecutive distinct values of those
/// statistics is scored exactly; the best half is kept, the other half is spread
/// over the quantiles of all observed values.
fn choose_thresholds(f: &Folded, v: usize, k: usize) -> Vec<f64> {
    let mids = midpoints(&f.traces, v);
    if mids.len() <= k {
        return mids;
    }
    let stats: Vec<(f64, f64, f64)> = f
        .traces
        .iter()
        .map(|t| {
            let first = t.steps[0][v];
            let (mut lo, mut hi) = (first, first);
            for s in &t.steps {
                lo = lo.min(s[v]);
                hi = hi.max(s[v]);
            }
            (lo, hi, first)
        })
        .collect();
    let mut keyvals: Vec<f64> = stats.iter().flat_map(|&(a, b, c)| [a, b, c]).collect();
    keyvals.sort_by(f64::total_cmp);
    keyvals.dedup();
    let pool: Vec<f64> = keyvals
        .windows(2)
        .map(|w| w[0] + (w[1] - w[0]) / 2.0)
        .collect();
    let errors = |pred: &dyn Fn(&(f64, f64, f64)) -> bool| -> usize {
        stats
            .iter()
            .enumerate()
            .map(|(t, st)| {
                if pred(st) != (t < f.npos) {
                    f.weights[t] as usize
                } else {
                    0
                }
            })
            .sum()
    };
    let mut scored: Vec<(usize, f64)> = pool
        .iter()
        .map(|&c| {
            let e = [
                errors(&|s| s.1 > c), // F(x > c)
                errors(&|s| s.0 > c), // G(x > c)
                errors(&|s| s.0 < c), // F(x < c)
                errors(&|s| s.1 < c), // G(x < c)
                errors(&|s| s.2 > c),
                errors(&|s| s.2 < c),
            ];
            let total: usize = f.weights.iter().map(|&w| w as usize).sum();
            // Errors of a formula or of its negation (the search can negate).
            let best = e
                .iter()
                .map(|&x| x.min(total - x))
                .min()
                .unwrap_or(usize::MAX);
            (best, c)
        })
        .collect();
    scored.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let mut out: Vec<f64> = Vec::new();
    for &(_, c) in &scored {
        if out.len() >= k.div_ceil(2) {
            break;
        }
        out.push(c);
    }
    let q = k - out.len();
    for i in 0..q {
        let c = mids[(((i as f64) + 0.5) / q as f64 * mids.len() as f64) as usize % mids.len()];
        if !out.contains(&c) {
            out.push(c);
        }
    }
    out.sort_by(f64::total_cmp);
    out
}

/// The number with the fewest significant digits in the middle half of
/// `(lo, hi)`, nearest the centre (e.g. `(40.2, 50.1)` → 45, `(1.99, 3.01)` → 2.5).
pub(crate) fn nice_between(lo: f64, hi: f64) -> f64 {
    let centre = lo + (hi - lo) / 2.0;
    if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater)
        || !lo.is_finite()
        || !hi.is_finite()
    {
        return centre;
    }
    let q = (hi - lo) / 4.0;
    let (lo, hi) = (lo + q, hi - q);
    for p in (-12i32..=12).rev() {
        let unit = 10f64.powi(p);
        let c = (centre / unit).round() * unit;
        let digits = if p < 0 { (-p) as usize } else { 0 };
        let c: f64 = format!("{c:.digits$}").parse().unwrap_or(c);
        if c >= lo && c <= hi {
            return c;
        }
    }
    centre
}

fn check_labelled(sample: &Sample) -> Result<(), LearnError> {
    if sample.positives.is_empty() && sample.negatives.is_empty() {
        return Err(LearnError::Empty);
    }
    if sample.positives.is_empty() || sample.negatives.is_empty() {
        return Err(LearnError::OneSided {
            pos: sample.positives.len(),
            neg: sample.negatives.len(),
        });
    }
    if sample.vars.is_empty() {
        return Err(LearnError::NoVariables);
    }
    Ok(())
}

fn check_cfg(cfg: &LearnConfig) -> Result<(), LearnError> {
    if !(0.0..1.0).contains(&cfg.max_error) {
        return Err(LearnError::Param(format!(
            "max-error must be in [0, 1), got {}",
            cfg.max_error
        )));
    }
    if cfg.max_size == 0 {
        return Err(LearnError::Param("max-size must be at least 1".into()));
    }
    Ok(())
}

/// Prepared search problem.
pub(crate) struct Prepared {
    pub problem: Problem,
}

pub(crate) fn prepare<'a>(
    sample: &Sample,
    pos: &[&'a Trace],
    neg: &[&'a Trace],
    thresholds: usize,
    signal: bool,
) -> Result<Prepared, LearnError> {
    if !signal && let Some(v) = sample.vars.iter().find(|v| v.kind == VarKind::Numeric) {
        return Err(LearnError::Numeric(v.name.clone()));
    }
    let folded = fold(pos, neg);
    let layout = Layout::of(&folded.traces);
    let mut leaves = boolean_leaves(sample, &layout, &folded.traces);
    // The constant `true` is a leaf too (e.g. `X true`: the trace has a next position).
    leaves.push((Formula::True, layout.mask.clone()));
    if signal {
        for (i, v) in sample.vars.iter().enumerate() {
            if v.kind != VarKind::Numeric {
                continue;
            }
            for c in choose_thresholds(&folded, i, thresholds.max(1)) {
                for cmp in [Cmp::Gt, Cmp::Lt] {
                    let bits = match cmp {
                        Cmp::Gt => eval::atom_bits(&layout, &folded.traces, i, |x| x > c),
                        Cmp::Lt => eval::atom_bits(&layout, &folded.traces, i, |x| x < c),
                    };
                    leaves.push((
                        Formula::Pred {
                            var: v.name.clone(),
                            cmp,
                            threshold: c,
                        },
                        bits,
                    ));
                }
            }
        }
    }
    if leaves.len() <= 1 {
        return Err(LearnError::NoVariables);
    }
    let weights = if folded.weights.iter().all(|&w| w == 1) {
        None
    } else {
        Some(folded.weights.clone())
    };
    let problem = Problem {
        layout,
        npos: folded.npos,
        leaves,
        weights,
    };
    Ok(Prepared { problem })
}

/// Fraction of traces classified correctly by `f` (positives must satisfy it).
pub fn accuracy_on(
    sample: &Sample,
    f: &Formula,
    pos: &[&Trace],
    neg: &[&Trace],
) -> Result<(usize, f64), LearnError> {
    let all: Vec<&Trace> = pos.iter().chain(neg.iter()).copied().collect();
    let layout = Layout::of(&all);
    let resolve = |n: &str| sample.var_index(n);
    let v = eval::eval_formula(f, &sample.vars, &resolve, &layout, &all)?;
    let holds = layout.holds(&v);
    let errors = holds
        .iter()
        .enumerate()
        .filter(|(t, h)| **h != (*t < pos.len()))
        .count();
    let n = all.len().max(1);
    Ok((errors, 1.0 - errors as f64 / n as f64))
}

/// Learns on explicit trace lists (used by the unsupervised learner too).
pub(crate) fn learn_on(
    sample: &Sample,
    pos: &[&Trace],
    neg: &[&Trace],
    cfg: &LearnConfig,
    signal: bool,
    descriptions: &Descriptions,
) -> Result<Learned, LearnError> {
    check_cfg(cfg)?;
    let start = Instant::now();
    let prep = prepare(sample, pos, neg, cfg.thresholds, signal)?;
    let ops = cfg
        .ops
        .clone()
        .or_else(|| sample.operators.clone())
        .unwrap_or_default();
    let scfg = SearchConfig {
        max_size: cfg.max_size,
        max_error: cfg.max_error,
        timeout: cfg.timeout,
        memory_words: cfg.memory_words,
        cover_parts: 3,
        ops,
    };
    let r = search::search(&prep.problem, &scfg);
    let mut formula = r.formula;
    if signal {
        formula = widen_thresholds(sample, &formula, pos, neg);
    }
    let (errors, accuracy) = accuracy_on(sample, &formula, pos, neg)?;
    Ok(Learned {
        size: formula.size(),
        english: english(&formula, descriptions),
        formula,
        accuracy,
        errors,
        seconds: start.elapsed().as_secs_f64(),
        optimal: r.optimal,
        within_budget: r.within_budget,
        timed_out: r.timed_out,
    })
}

/// Binary LTLf learning: the smallest formula true on the positives and false on
/// the negatives, misclassifying at most `max_error` of the traces.
pub fn learn_binary(sample: &Sample, cfg: &LearnConfig) -> Result<Learned, LearnError> {
    check_labelled(sample)?;
    let pos: Vec<&Trace> = sample.positives.iter().collect();
    let neg: Vec<&Trace> = sample.negatives.iter().collect();
    learn_on(
        sample,
        &pos,
        &neg,
        cfg,
        false,
        &Descriptions::from_map(&sample.descriptions),
    )
}

/// Binary SLTL learning over Boolean and numeric features (thresholds from data).
pub fn learn_signal(sample: &Sample, cfg: &LearnConfig) -> Result<Learned, LearnError> {
    check_labelled(sample)?;
    let pos: Vec<&Trace> = sample.positives.iter().collect();
    let neg: Vec<&Trace> = sample.negatives.iter().collect();
    learn_on(
        sample,
        &pos,
        &neg,
        cfg,
        true,
        &Descriptions::from_map(&sample.descriptions),
    )
}

/// Moves each predicate threshold to a round number near the middle of the
/// widest interval of observed values over which the formula's errors do not
/// grow (a maximum-margin choice; at most 64 value gaps are explored each way).
fn widen_thresholds(sample: &Sample, f: &Formula, pos: &[&Trace], neg: &[&Trace]) -> Formula {
    let all: Vec<&Trace> = pos.iter().chain(neg.iter()).copied().collect();
    let Ok((base, _)) = accuracy_on(sample, f, pos, neg) else {
        return f.clone();
    };
    let ok = |g: &Formula| {
        accuracy_on(sample, g, pos, neg)
            .map(|(e, _)| e <= base)
            .unwrap_or(false)
    };
    let mut current = f.clone();
    for k in 0..count_preds(&current) {
        let Some((var, c)) = nth_pred(&current, k) else {
            break;
        };
        let Some(vi) = sample.var_index(&var) else {
            continue;
        };
        let mut vals: Vec<f64> = all
            .iter()
            .flat_map(|t| t.steps.iter().map(move |s| s[vi]))
            .collect();
        vals.sort_by(f64::total_cmp);
        vals.dedup();
        // The gap (vals[i], vals[i + 1]) that contains c.
        let Some(i) = vals.windows(2).position(|w| w[0] < c && c < w[1]) else {
            continue;
        };
        let gap = |j: usize| vals[j] + (vals[j + 1] - vals[j]) / 2.0;
        let (mut lo, mut hi) = (i, i);
        while lo > 0 && i - lo < 64 && ok(&with_pred(&current, k, gap(lo - 1))) {
            lo -= 1;
        }
        while hi + 2 < vals.len() && hi - i < 64 && ok(&with_pred(&current, k, gap(hi + 1))) {
            hi += 1;
        }
        let g = with_pred(&current, k, nice_between(vals[lo], vals[hi + 1]));
        if ok(&g) {
            current = g;
        }
    }
    current
}

fn count_preds(f: &Formula) -> usize {
    match f {
        Formula::Pred { .. } => 1,
        Formula::True | Formula::False | Formula::Atom(_) => 0,
        Formula::Not(a) | Formula::Next(a) | Formula::Finally(a) | Formula::Globally(a) => {
            count_preds(a)
        }
        Formula::And(a, b) | Formula::Or(a, b) | Formula::Implies(a, b) | Formula::Until(a, b) => {
            count_preds(a) + count_preds(b)
        }
    }
}

fn nth_pred(f: &Formula, k: usize) -> Option<(String, f64)> {
    fn go(f: &Formula, k: &mut usize) -> Option<(String, f64)> {
        match f {
            Formula::Pred { var, threshold, .. } => {
                if *k == 0 {
                    return Some((var.clone(), *threshold));
                }
                *k -= 1;
                None
            }
            Formula::True | Formula::False | Formula::Atom(_) => None,
            Formula::Not(a) | Formula::Next(a) | Formula::Finally(a) | Formula::Globally(a) => {
                go(a, k)
            }
            Formula::And(a, b)
            | Formula::Or(a, b)
            | Formula::Implies(a, b)
            | Formula::Until(a, b) => go(a, k).or_else(|| go(b, k)),
        }
    }
    let mut k = k;
    go(f, &mut k)
}

fn with_pred(f: &Formula, k: usize, c: f64) -> Formula {
    fn go(f: &Formula, k: &mut isize, c: f64) -> Formula {
        match f {
            Formula::Pred {
                var,
                cmp,
                threshold,
            } => {
                let t = if *k == 0 { c } else { *threshold };
                *k -= 1;
                Formula::Pred {
                    var: var.clone(),
                    cmp: *cmp,
                    threshold: t,
                }
            }
            Formula::True | Formula::False | Formula::Atom(_) => f.clone(),
            Formula::Not(a) => Formula::not(go(a, k, c)),
            Formula::Next(a) => Formula::next(go(a, k, c)),
            Formula::Finally(a) => Formula::finally(go(a, k, c)),
            Formula::Globally(a) => Formula::globally(go(a, k, c)),
            Formula::And(a, b) => {
                let a = go(a, k, c);
                Formula::and(a, go(b, k, c))
            }
            Formula::Or(a, b) => {
                let a = go(a, k, c);
                Formula::or(a, go(b, k, c))
            }
            Formula::Implies(a, b) => {
                let a = go(a, k, c);
                Formula::implies(a, go(b, k, c))
            }
            Formula::Until(a, b) => {
                let a = go(a, k, c);
                Formula::until(a, go(b, k, c))
            }
        }
    }
    let mut k = k as isize;
    go(f, &mut k, c)
}
