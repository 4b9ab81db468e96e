//! Bit-parallel evaluation of formulas over many finite traces at once.
//!
//! A formula's value on a set of traces is a [`Bits`] vector laid out by a
//! [`Layout`]: trace `t` owns words `offsets[t]..offsets[t+1]`, bit `i % 64` of
//! word `offsets[t] + i / 64` is the truth value at position `i`. A trace of at
//! most 64 positions uses one word; longer traces use several. Bits past a
//! trace's end are always zero (the kernels rely on it).
//!
//! Kernels: Boolean operators are word-wise; `X` is a right shift by one
//! position (strong: zero at the last position); `F` is a suffix-OR (log-step
//! doubling inside a word, a carry across words); `G f = ¬F¬f`; `f U g` uses
//! the doubling recurrence `g |= p & (g >> k); p &= p >> k` (k = 1, 2, 4, …, 32),
//! with the carry of the next word for multi-word traces.

use super::formula::{Cmp, Formula};
use super::sample::{Trace, VarKind, Variable};

/// Truth values of one formula on all positions of a set of traces.
pub type Bits = Vec<u64>;

/// Word layout of a set of traces.
#[derive(Debug, Clone)]
pub struct Layout {
    /// Start word of each trace, plus the total number of words at the end.
    pub offsets: Vec<usize>,
    /// Length (positions) of each trace.
    pub lens: Vec<usize>,
    /// Valid-position mask of every word.
    pub mask: Vec<u64>,
    /// True when every trace fits one word (fast paths).
    pub single: bool,
}

impl Layout {
    /// Layout of traces of the given lengths (each ≥ 1).
    pub fn new(lens: &[usize]) -> Self {
        let mut offsets = Vec::with_capacity(lens.len() + 1);
        let mut mask = Vec::new();
        let mut off = 0;
        for &n in lens {
            offsets.push(off);
            let w = n.div_ceil(64).max(1);
            for j in 0..w {
                let valid = (n - (j * 64).min(n)).min(64);
                mask.push(if valid == 64 {
                    u64::MAX
                } else {
                    (1u64 << valid) - 1
                });
            }
            off += w;
        }
        offsets.push(off);
        Layout {
            offsets,
            lens: lens.to_vec(),
            mask,
            single: lens.iter().all(|&n| n <= 64),
        }
    }

    /// Layout of the given traces.
    pub fn of(traces: &[&Trace]) -> Self {
        let lens: Vec<usize> = traces.iter().map(|t| t.len()).collect();
        Layout::new(&lens)
    }

    /// Number of words of one vector.
    pub fn words(&self) -> usize {
        self.mask.len()
    }

    /// Number of traces.
    pub fn traces(&self) -> usize {
        self.lens.len()
    }

    /// A zeroed vector.
    pub fn zeros(&self) -> Bits {
        vec![0; self.words()]
    }

    /// Truth value at position 0 of each trace (trace satisfaction).
    pub fn holds(&self, v: &[u64]) -> Vec<bool> {
        (0..self.traces())
            .map(|t| v[self.offsets[t]] & 1 == 1)
            .collect()
    }

    /// Trace satisfaction packed as a bitset over traces (bit `t` of word `t / 64`).
    pub fn trace_bits(&self, v: &[u64], out: &mut [u64]) {
        out.iter_mut().for_each(|w| *w = 0);
        if self.single {
            for (t, w) in v.iter().enumerate() {
                out[t / 64] |= (w & 1) << (t % 64);
            }
        } else {
            for t in 0..self.traces() {
                out[t / 64] |= (v[self.offsets[t]] & 1) << (t % 64);
            }
        }
    }

    /// Words of a trace-level bitset.
    pub fn trace_words(&self) -> usize {
        self.traces().div_ceil(64).max(1)
    }
}

#[inline]
fn suffix_or(mut x: u64) -> u64 {
    x |= x >> 1;
    x |= x >> 2;
    x |= x >> 4;
    x |= x >> 8;
    x |= x >> 16;
    x |= x >> 32;
    x
}

/// Returns (until within the word, a helper mask) for one word.
#[inline]
fn until_word(mut p: u64, mut g: u64) -> (u64, u64) {
    for k in [1u32, 2, 4, 8, 16, 32] {
        g |= p & (g >> k);
        p &= p >> k;
    }
    (g, p)
}

/// `out = !a` (within valid positions).
pub fn not(l: &Layout, a: &[u64], out: &mut [u64]) {
    for ((o, &x), &m) in out.iter_mut().zip(a).zip(&l.mask) {
        *o = !x & m;
    }
}

/// `out = a & b`.
pub fn and(a: &[u64], b: &[u64], out: &mut [u64]) {
    for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
        *o = x & y;
    }
}

/// `out = a | b`.
pub fn or(a: &[u64], b: &[u64], out: &mut [u64]) {
    for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
        *o = x | y;
    }
}

/// `out = a -> b`.
pub fn implies(l: &Layout, a: &[u64], b: &[u64], out: &mut [u64]) {
    for (((o, &x), &y), &m) in out.iter_mut().zip(a).zip(b).zip(&l.mask) {
        *o = (!x | y) & m;
    }
}

/// `out = X a` (strong next).
pub fn next(l: &Layout, a: &[u64], out: &mut [u64]) {
    if l.single {
        for (o, &x) in out.iter_mut().zip(a) {
            *o = x >> 1;
        }
        return;
    }
    for t in 0..l.traces() {
        let (s, e) = (l.offsets[t], l.offsets[t + 1]);
        for j in s..e {
            let carry = if j + 1 < e { a[j + 1] << 63 } else { 0 };
            out[j] = (a[j] >> 1) | carry;
        }
    }
}

/// `out = F a`.
pub fn finally(l: &Layout, a: &[u64], out: &mut [u64]) {
    if l.single {
        for (o, &x) in out.iter_mut().zip(a) {
            *o = suffix_or(x);
        }
        return;
    }
    for t in 0..l.traces() {
        let (s, e) = (l.offsets[t], l.offsets[t + 1]);
        let mut carry = false;
        for j in (s..e).rev() {
            out[j] = suffix_or(a[j]) | if carry { l.mask[j] } else { 0 };
            carry |= a[j] != 0;
        }
    }
}

/// `out = G a`.
pub fn globally(l: &Layout, a: &[u64], out: &mut [u64]) {
    if l.single {
        for ((o, &x), &m) in out.iter_mut().zip(a).zip(&l.mask) {
            *o = !suffix_or(!x & m) & m;
        }
        return;
    }
    for t in 0..l.traces() {
        let (s, e) = (l.offsets[t], l.offsets[t + 1]);
        let mut carry = false; // some later position is false
        for j in (s..e).rev() {
            let na = !a[j] & l.mask[j];
            let f = suffix_or(na) | if carry { l.mask[j] } else { 0 };
            out[j] = !f & l.mask[j];
            carry |= na != 0;
        }
    }
}

/// `out = a U b` (strong until).
pub fn until(l: &Layout, a: &[u64], b: &[u64], out: &mut [u64]) {
    if l.single {
        for ((o, &p), &g) in out.iter_mut().zip(a).zip(b) {
            *o = until_word(p, g).0;
        }
        return;
    }
    for t in 0..l.traces() {
        let (s, e) = (l.offsets[t], l.offsets[t + 1]);
        let mut carry = false; // a U b holds at the first position of the next word
        for j in (s..e).rev() {
            let g = until_word(a[j], b[j]).0;
            // With the carry, `a` holding on every position up to the word end suffices.
            let a_to_end = !suffix_or(!a[j]);
            let r = g | if carry { a_to_end } else { 0 };
            out[j] = r;
            carry = r & 1 == 1;
        }
    }
}

/// Positions where `pred(value of variable var)` holds, for each trace.
pub fn atom_bits(l: &Layout, traces: &[&Trace], var: usize, pred: impl Fn(f64) -> bool) -> Bits {
    let mut out = l.zeros();
    for (t, tr) in traces.iter().enumerate() {
        let off = l.offsets[t];
        for (i, step) in tr.steps.iter().enumerate() {
            if pred(step[var]) {
                out[off + i / 64] |= 1u64 << (i % 64);
            }
        }
    }
    out
}

/// A formula refers to something the traces do not have.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EvalError {
    /// Unknown variable name.
    #[error("unknown variable '{name}' (the input has: {known})")]
    UnknownVariable {
        /// The name used in the formula.
        name: String,
        /// The input's variable names, comma-separated.
        known: String,
    },
    /// A numeric variable used as a proposition.
    #[error("variable '{0}' is numeric: use a predicate such as '{0} > 0.5'")]
    NumericAsAtom(String),
}

/// Evaluates a formula on traces over the given variables; `resolve` maps a
/// name to a variable index.
pub fn eval_formula(
    f: &Formula,
    vars: &[Variable],
    resolve: &dyn Fn(&str) -> Option<usize>,
    l: &Layout,
    traces: &[&Trace],
) -> Result<Bits, EvalError> {
    let unknown = |name: &str| EvalError::UnknownVariable {
        name: name.to_string(),
        known: vars
            .iter()
            .map(|v| v.name.as_str())
            .collect::<Vec<_>>()
            .join(", "),
    };
    Ok(match f {
        Formula::True => l.mask.clone(),
        Formula::False => l.zeros(),
        Formula::Atom(n) => {
            let v = resolve(n).ok_or_else(|| unknown(n))?;
            if vars[v].kind == VarKind::Numeric {
                return Err(EvalError::NumericAsAtom(n.clone()));
            }
            atom_bits(l, traces, v, |x| x != 0.0)
        }
        Formula::Pred {
            var,
            cmp,
            threshold,
        } => {
            let v = resolve(var).ok_or_else(|| unknown(var))?;
            let c = *threshold;
            match cmp {
                Cmp::Gt => atom_bits(l, traces, v, |x| x > c),
                Cmp::Lt => atom_bits(l, traces, v, |x| x < c),
            }
        }
        Formula::Not(a) | Formula::Next(a) | Formula::Finally(a) | Formula::Globally(a) => {
            let x = eval_formula(a, vars, resolve, l, traces)?;
            let mut out = l.zeros();
            match f {
                Formula::Not(_) => not(l, &x, &mut out),
                Formula::Next(_) => next(l, &x, &mut out),
                Formula::Finally(_) => finally(l, &x, &mut out),
                _ => globally(l, &x, &mut out),
            }
            out
        }
        Formula::And(a, b) | Formula::Or(a, b) | Formula::Implies(a, b) | Formula::Until(a, b) => {
            let x = eval_formula(a, vars, resolve, l, traces)?;
            let y = eval_formula(b, vars, resolve, l, traces)?;
            let mut out = l.zeros();
            match f {
                Formula::And(..) => and(&x, &y, &mut out),
                Formula::Or(..) => or(&x, &y, &mut out),
                Formula::Implies(..) => implies(l, &x, &y, &mut out),
                _ => until(l, &x, &y, &mut out),
            }
            out
        }
    })
}

/// Reference (non-bit-parallel) semantics at position `i`, for tests and
/// cross-checks: a direct transcription of the LTLf definitions.
pub fn holds_at_naive(
    f: &Formula,
    trace: &Trace,
    i: usize,
    resolve: &dyn Fn(&str) -> Option<usize>,
) -> bool {
    let n = trace.len();
    match f {
        Formula::True => true,
        Formula::False => false,
        Formula::Atom(a) => resolve(a).is_some_and(|v| trace.steps[i][v] != 0.0),
        Formula::Pred {
            var,
            cmp,
            threshold,
        } => resolve(var).is_some_and(|v| match cmp {
            Cmp::Gt => trace.steps[i][v] > *threshold,
            Cmp::Lt => trace.steps[i][v] < *threshold,
        }),
        Formula::Not(a) => !holds_at_naive(a, trace, i, resolve),
        Formula::And(a, b) => {
            holds_at_naive(a, trace, i, resolve) && holds_at_naive(b, trace, i, resolve)
        }
        Formula::Or(a, b) => {
            holds_at_naive(a, trace, i, resolve) || holds_at_naive(b, trace, i, resolve)
        }
        Formula::Implies(a, b) => {
            !holds_at_naive(a, trace, i, resolve) || holds_at_naive(b, trace, i, resolve)
        }
        Formula::Next(a) => i + 1 < n && holds_at_naive(a, trace, i + 1, resolve),
        Formula::Finally(a) => (i..n).any(|j| holds_at_naive(a, trace, j, resolve)),
        Formula::Globally(a) => (i..n).all(|j| holds_at_naive(a, trace, j, resolve)),
        Formula::Until(a, b) => (i..n).any(|j| {
            holds_at_naive(b, trace, j, resolve)
                && (i..j).all(|k| holds_at_naive(a, trace, k, resolve))
        }),
    }
}

/// Scalar baseline: the same semantics evaluated position by position with one
/// `bool` per position (backward dynamic programming, O(n · |f|) per trace).
/// Used by `alpaca bench logic` to measure the bit-parallel speed-up.
pub fn eval_scalar(
    f: &Formula,
    trace: &Trace,
    resolve: &dyn Fn(&str) -> Option<usize>,
) -> Vec<bool> {
    let n = trace.len();
    match f {
        Formula::True => vec![true; n],
        Formula::False => vec![false; n],
        Formula::Atom(a) => {
            let v = resolve(a);
            trace
                .steps
                .iter()
                .map(|s| v.is_some_and(|v| s[v] != 0.0))
                .collect()
        }
        Formula::Pred {
            var,
            cmp,
            threshold,
        } => {
            let v = resolve(var);
            trace
                .steps
                .iter()
                .map(|s| {
                    v.is_some_and(|v| match cmp {
                        Cmp::Gt => s[v] > *threshold,
                        Cmp::Lt => s[v] < *threshold,
                    })
                })
                .collect()
        }
        Formula::Not(a) => eval_scalar(a, trace, resolve)
            .into_iter()
            .map(|x| !x)
            .collect(),
        Formula::And(a, b) | Formula::Or(a, b) | Formula::Implies(a, b) => {
            let (x, y) = (
                eval_scalar(a, trace, resolve),
                eval_scalar(b, trace, resolve),
            );
            x.iter()
                .zip(&y)
                .map(|(&p, &q)| match f {
                    Formula::And(..) => p && q,
                    Formula::Or(..) => p || q,
                    _ => !p || q,
                })
                .collect()
        }
        Formula::Next(a) => {
            let x = eval_scalar(a, trace, resolve);
            (0..n).map(|i| i + 1 < n && x[i + 1]).collect()
        }
        Formula::Finally(a) | Formula::Globally(a) => {
            let x = eval_scalar(a, trace, resolve);
            let g = matches!(f, Formula::Globally(_));
            let mut out = vec![false; n];
            let mut acc = g;
            for i in (0..n).rev() {
                acc = if g { acc && x[i] } else { acc || x[i] };
                out[i] = acc;
            }
            out
        }
        Formula::Until(a, b) => {
            let (x, y) = (
                eval_scalar(a, trace, resolve),
                eval_scalar(b, trace, resolve),
            );
            let mut out = vec![false; n];
            let mut next = false;
            for i in (0..n).rev() {
                next = y[i] || (x[i] && next);
                out[i] = next;
            }
            out
        }
    }
}
