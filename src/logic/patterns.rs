//! Sample generation from common specification patterns (Dwyer et al.), for the
//! benchmark and tests.
//!
//! [`Pattern::formula`] gives the generating formula over `x0, x1, …`;
//! [`generate_sample`] draws random Boolean traces and labels them by it until
//! both classes are full. Each trace draws, per proposition, a probability of
//! being true (each one fifth of the time: exactly 0, exactly 1, near 0, near 1,
//! uniform), so that rare classes such as absence over 64 steps still fill.

use rand::{Rng, SeedableRng, rngs::StdRng};

use super::eval::{self, Layout};
use super::formula::Formula;
use super::sample::{Sample, Trace};

/// A specification pattern.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Pattern {
    /// `G !x0` — x0 never happens.
    Absence,
    /// `F x0` — x0 eventually happens.
    Existence,
    /// `G x0` — x0 always happens.
    Universality,
    /// `G(x0 -> F x1)` — every x0 is eventually followed by x1.
    Response,
    /// `(!x1 U x0) | G !x1` — x1 does not happen before x0 (x0 precedes x1).
    Precedence,
    /// `F x0 | F x1` (`| F x2` with 3 or more propositions).
    DisjunctionOfExistence,
}

impl Pattern {
    /// All patterns.
    pub const ALL: [Pattern; 6] = [
        Pattern::Absence,
        Pattern::Existence,
        Pattern::Universality,
        Pattern::Response,
        Pattern::Precedence,
        Pattern::DisjunctionOfExistence,
    ];

    /// Short name.
    pub fn name(self) -> &'static str {
        match self {
            Pattern::Absence => "absence",
            Pattern::Existence => "existence",
            Pattern::Universality => "universality",
            Pattern::Response => "response",
            Pattern::Precedence => "precedence",
            Pattern::DisjunctionOfExistence => "disjunction-of-existence",
        }
    }

    /// Minimum number of propositions the pattern needs.
    pub fn min_props(self) -> usize {
        match self {
            Pattern::Absence | Pattern::Existence | Pattern::Universality => 1,
            _ => 2,
        }
    }

    /// The generating formula over `x0, x1, …` with `props` propositions.
    pub fn formula(self, props: usize) -> Formula {
        let x = |i: usize| Formula::atom(format!("x{i}"));
        match self {
            Pattern::Absence => Formula::globally(Formula::not(x(0))),
            Pattern::Existence => Formula::finally(x(0)),
            Pattern::Universality => Formula::globally(x(0)),
            Pattern::Response => Formula::globally(Formula::implies(x(0), Formula::finally(x(1)))),
            Pattern::Precedence => Formula::or(
                Formula::until(Formula::not(x(1)), x(0)),
                Formula::globally(Formula::not(x(1))),
            ),
            Pattern::DisjunctionOfExistence => {
                let n = if props >= 3 { 3 } else { 2 };
                let mut f = Formula::finally(x(0));
                for i in 1..n {
                    f = Formula::or(f, Formula::finally(x(i)));
                }
                f
            }
        }
    }
}

/// Draws `n_per_class` positive and negative traces over `props` propositions
/// with lengths uniform in `len_lo..=len_hi`, labelled by `f`.
pub fn generate_sample(
    f: &Formula,
    props: usize,
    n_per_class: usize,
    len_lo: usize,
    len_hi: usize,
    seed: u64,
) -> Result<Sample, String> {
    if props == 0 || len_lo == 0 || len_hi < len_lo || n_per_class == 0 {
        return Err(format!(
            "bad generator parameters: props {props}, lengths {len_lo}..={len_hi}, {n_per_class} per class"
        ));
    }
    let mut rng = StdRng::seed_from_u64(seed);
    let probe = Sample::boolean(props, Vec::new(), Vec::new());
    let resolve = |n: &str| probe.var_index(n);
    let mut pos = Vec::new();
    let mut neg = Vec::new();
    for _batch in 0..2000 {
        let batch: Vec<Trace> = (0..512)
            .map(|_| {
                let n = rng.random_range(len_lo..=len_hi);
                let q: Vec<f64> = (0..props)
                    .map(|_| match rng.random_range(0..5) {
                        0 => 0.0,
                        1 => 1.0,
                        2 => rng.random::<f64>() * 0.1,
                        3 => 1.0 - rng.random::<f64>() * 0.1,
                        _ => rng.random::<f64>(),
                    })
                    .collect();
                let rows: Vec<Vec<bool>> = (0..n)
                    .map(|_| q.iter().map(|&p| rng.random::<f64>() < p).collect())
                    .collect();
                Trace::from_bools(&rows)
            })
            .collect();
        let refs: Vec<&Trace> = batch.iter().collect();
        let layout = Layout::of(&refs);
        let v = eval::eval_formula(f, &probe.vars, &resolve, &layout, &refs)
            .map_err(|e| e.to_string())?;
        for (t, h) in batch.into_iter().zip(layout.holds(&v)) {
            if h && pos.len() < n_per_class {
                pos.push(t);
            } else if !h && neg.len() < n_per_class {
                neg.push(t);
            }
        }
        if pos.len() == n_per_class && neg.len() == n_per_class {
            return Ok(Sample::boolean(props, pos, neg));
        }
    }
    Err(format!(
        "could not draw {n_per_class} traces of each class for {} (got {} positive, {} negative)",
        f.to_infix(),
        pos.len(),
        neg.len()
    ))
}
