//! One-class LTLf learning: positives only, a chain of formulas from most
//! interpretable to most specific (report §4.4.3, Figure 10:
//! `True ⊇ x8 -> x9 ⊇ G(x8 -> x9) ⊇ …`).
//!
//! Start from [`learn_one_class`]. Specificity needs something outside the
//! positives to measure against, so the learner builds a finite *universe*: the
//! positives plus probe traces near them (each positive mutated with bit-flip
//! rates 5–35 %) and uniform random traces of the same lengths. A formula's
//! language on the sample is the set of universe traces that satisfy it; its
//! *looseness* is the summed [`TraceDistance`] from every accepted probe to the
//! nearest positive (accepting far-away traces costs more), so the distance
//! defines how tight the boundary around the data is.
//!
//! The engine enumerates formulas by size (semantic de-duplication, see
//! `search.rs`) and keeps those true on the positives (up to `max_error` of
//! them). The chain ends at the loosest-minimising formula within the size
//! bound and walks back: each earlier element is the tightest strictly smaller
//! formula whose language strictly contains the next one's. It starts with
//! `true`. Consecutive elements are therefore ordered by language inclusion on
//! the universe, and sizes increase along the chain.
//!
//! Simplification: the report's algorithm is counter-example guided (Roy et
//! al.); here the probe universe is fixed up front (seeded, deterministic).

use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng, rngs::StdRng};

use super::english::{Descriptions, english};
use super::eval::{self, Layout};
use super::formula::{Formula, OpSet};
use super::learn::LearnError;
use super::sample::{Sample, Trace, VarKind};
use super::search::{Problem, SearchConfig, enumerate_languages};
use super::unsupervised::TraceDistance;

/// Settings of the one-class learner.
#[derive(Debug, Clone)]
pub struct OneClassConfig {
    /// Largest formula size in the chain.
    pub max_size: usize,
    /// Fraction of positives a formula may violate.
    pub max_error: f64,
    /// Wall-clock limit for the enumeration.
    pub timeout: Duration,
    /// Probe traces per positive.
    pub probes_per_trace: usize,
    /// Seed of the probe generator.
    pub seed: u64,
    /// Operators allowed (None: the sample's list, else all).
    pub ops: Option<OpSet>,
    /// Memory budget in 64-bit words.
    pub memory_words: usize,
    /// Groups of variables of which exactly one holds at every step (the
    /// one-hot levels of one categorical feature). A probe mutates such a group
    /// as a whole — another level of the feature — instead of flipping its bits
    /// one by one, so probes stay possible traces and the chain does not end in
    /// the encoding's own tautologies ("never two levels at once"). Empty:
    /// every variable is flipped on its own.
    pub exclusive: Vec<Vec<usize>>,
}

impl Default for OneClassConfig {
    fn default() -> Self {
        OneClassConfig {
            max_size: 7,
            max_error: 0.0,
            timeout: Duration::from_secs(30),
            probes_per_trace: 8,
            seed: 1,
            ops: None,
            memory_words: 1 << 24,
            exclusive: Vec::new(),
        }
    }
}

/// One element of the chain.
#[derive(Debug, Clone)]
pub struct ChainLink {
    /// The formula.
    pub formula: Formula,
    /// Its size.
    pub size: usize,
    /// English rendering.
    pub english: String,
    /// Fraction of positives satisfying it.
    pub accuracy: f64,
    /// Fraction of probe traces it accepts (lower = more specific).
    pub probe_acceptance: f64,
    /// Summed distance of accepted probes to their nearest positive.
    pub looseness: f64,
}

/// Result of the one-class learner.
#[derive(Debug, Clone)]
pub struct OneClassResult {
    /// The chain, most interpretable (`true`) first, most specific last.
    pub chain: Vec<ChainLink>,
    /// Number of universe traces (positives + probes).
    pub universe: usize,
    /// Number of probe traces.
    pub probes: usize,
    /// Largest size enumerated completely.
    pub complete_size: usize,
    /// Whether the time limit stopped the enumeration.
    pub timed_out: bool,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// The universe (positives first, then probes), for inclusion checks.
    pub universe_traces: Vec<Trace>,
}

/// `t` with each step's variables mutated at `rate`: a variable of an
/// `exclusive` group by moving the group's one true variable to another member,
/// any other variable by a bit flip.
fn mutate(t: &Trace, rate: f64, exclusive: &[Vec<usize>], rng: &mut StdRng) -> Trace {
    if !exclusive.is_empty() {
        let mut grouped = vec![false; t.steps.first().map_or(0, Vec::len)];
        for g in exclusive {
            for &v in g {
                if let Some(x) = grouped.get_mut(v) {
                    *x = true;
                }
            }
        }
        let steps = t
            .steps
            .iter()
            .map(|s| {
                let mut o = s.clone();
                for (v, x) in o.iter_mut().enumerate() {
                    if !grouped[v] && rng.random::<f64>() < rate {
                        *x = 1.0 - *x;
                    }
                }
                for g in exclusive.iter().filter(|g| g.len() >= 2) {
                    if rng.random::<f64>() < rate {
                        let to = g[rng.random_range(0..g.len())];
                        for &v in g {
                            if let Some(x) = o.get_mut(v) {
                                *x = f64::from(u8::from(v == to));
                            }
                        }
                    }
                }
                o
            })
            .collect();
        return Trace { steps };
    }
    Trace {
        steps: t
            .steps
            .iter()
            .map(|s| {
                s.iter()
                    .map(|&x| {
                        if rng.random::<f64>() < rate {
                            1.0 - x
                        } else {
                            x
                        }
                    })
                    .collect()
            })
            .collect(),
    }
}

/// Learns a chain of formulas describing the positive traces of `sample`
/// (negatives, if any, are ignored).
pub fn learn_one_class(
    sample: &Sample,
    cfg: &OneClassConfig,
    dist: &dyn TraceDistance,
) -> Result<OneClassResult, LearnError> {
    let start = Instant::now();
    if sample.positives.is_empty() {
        return Err(LearnError::Empty);
    }
    if sample.vars.is_empty() {
        return Err(LearnError::NoVariables);
    }
    if let Some(v) = sample.vars.iter().find(|v| v.kind == VarKind::Numeric) {
        return Err(LearnError::Numeric(v.name.clone()));
    }
    if !(0.0..1.0).contains(&cfg.max_error) {
        return Err(LearnError::Param(format!(
            "max-error must be in [0, 1), got {}",
            cfg.max_error
        )));
    }
    // Unique positives.
    let mut pos: Vec<Trace> = Vec::new();
    for t in &sample.positives {
        if !pos.contains(t) {
            pos.push(t.clone());
        }
    }
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let rates = [0.05, 0.1, 0.2, 0.35];
    let mut probes: Vec<Trace> = Vec::new();
    let budget = (pos.len() * cfg.probes_per_trace).clamp(64, 4096);
    let mut attempts = 0;
    while probes.len() < budget && attempts < budget * 4 {
        attempts += 1;
        let base = &pos[attempts % pos.len()];
        let k = attempts / pos.len();
        let p = if k % 5 == 4 {
            mutate(base, 0.5, &cfg.exclusive, &mut rng)
        } else {
            mutate(base, rates[k % 4], &cfg.exclusive, &mut rng)
        };
        if !pos.contains(&p) && !probes.contains(&p) {
            probes.push(p);
        }
    }
    let looseness_w: Vec<f64> = probes
        .iter()
        .map(|p| {
            pos.iter()
                .map(|q| dist.distance(p, q))
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    let universe: Vec<Trace> = pos.iter().chain(probes.iter()).cloned().collect();
    let refs: Vec<&Trace> = universe.iter().collect();
    let layout = Layout::of(&refs);
    let leaves: Vec<(Formula, eval::Bits)> = sample
        .vars
        .iter()
        .enumerate()
        .map(|(i, v)| {
            (
                Formula::atom(&v.name),
                eval::atom_bits(&layout, &refs, i, |x| x != 0.0),
            )
        })
        .collect();
    let npos = pos.len();
    let need = npos - ((cfg.max_error * npos as f64) + 1e-9).floor() as usize;
    let problem = Problem {
        layout,
        npos,
        leaves,
        weights: None,
    };
    let ops = cfg
        .ops
        .clone()
        .or_else(|| sample.operators.clone())
        .unwrap_or_default();
    let scfg = SearchConfig {
        max_size: cfg.max_size,
        max_error: 0.0,
        timeout: cfg.timeout,
        memory_words: cfg.memory_words,
        cover_parts: 2,
        ops,
    };
    let count_pos = |tb: &[u64]| {
        (0..npos)
            .filter(|&t| tb[t / 64] >> (t % 64) & 1 == 1)
            .count()
    };
    let langs = enumerate_languages(&problem, &scfg, &|tb| count_pos(tb) >= need);
    let ntr = universe.len();
    let score = |tb: &[u64]| -> (f64, usize) {
        let mut s = 0.0;
        let mut c = 0;
        for t in npos..ntr {
            if tb[t / 64] >> (t % 64) & 1 == 1 {
                s += looseness_w[t - npos];
                c += 1;
            }
        }
        (s, c)
    };
    let subset = |a: &[u64], b: &[u64]| a.iter().zip(b).all(|(x, y)| x & !y == 0);
    let scored: Vec<(usize, f64, usize)> = langs
        .items
        .iter()
        .enumerate()
        .map(|(i, it)| (i, score(&it.2).0, score(&it.2).1))
        .collect();
    // The most specific formula: least looseness, then fewest accepted, then smallest.
    let mut chain_idx: Vec<usize> = Vec::new();
    if let Some(&(first, _, _)) = scored.iter().min_by(|a, b| {
        a.1.total_cmp(&b.1)
            .then(a.2.cmp(&b.2))
            .then(langs.items[a.0].1.cmp(&langs.items[b.0].1))
    }) {
        chain_idx.push(first);
        loop {
            let cur = *chain_idx.last().unwrap_or(&first);
            let (cs, ctb) = (langs.items[cur].1, &langs.items[cur].2);
            let next = scored
                .iter()
                .filter(|(i, _, _)| {
                    let it = &langs.items[*i];
                    it.1 < cs && subset(ctb, &it.2) && it.2 != *ctb
                })
                .min_by(|a, b| {
                    a.1.total_cmp(&b.1)
                        .then(a.2.cmp(&b.2))
                        .then(langs.items[a.0].1.cmp(&langs.items[b.0].1))
                });
            match next {
                Some(&(i, _, _)) => chain_idx.push(i),
                None => break,
            }
        }
    }
    chain_idx.reverse();
    let d = Descriptions::from_map(&sample.descriptions);
    let all_probes = probes.len().max(1) as f64;
    let mut chain: Vec<ChainLink> = Vec::new();
    let total_loose: f64 = looseness_w.iter().sum();
    let accepts_all = |tb: &[u64]| (0..ntr).all(|t| tb[t / 64] >> (t % 64) & 1 == 1);
    if chain_idx
        .first()
        .is_none_or(|&i| !accepts_all(&langs.items[i].2))
    {
        chain.push(ChainLink {
            formula: Formula::True,
            size: 1,
            english: english(&Formula::True, &d),
            accuracy: 1.0,
            probe_acceptance: 1.0,
            looseness: total_loose,
        });
    }
    for i in chain_idx {
        let (f, size, tb) = &langs.items[i];
        let (l, c) = score(tb);
        chain.push(ChainLink {
            formula: f.clone(),
            size: *size,
            english: english(f, &d),
            accuracy: count_pos(tb) as f64 / npos as f64,
            probe_acceptance: c as f64 / all_probes,
            looseness: l,
        });
    }
    Ok(OneClassResult {
        chain,
        universe: ntr,
        probes: probes.len(),
        complete_size: langs.complete_size,
        timed_out: langs.timed_out,
        seconds: start.elapsed().as_secs_f64(),
        universe_traces: universe,
    })
}
