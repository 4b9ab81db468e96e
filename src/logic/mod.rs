//! Temporal logic for strategy description (report §4.4.3): LTLf and SLTL
//! formulas over finite traces of abstract trajectory features, their parser and
//! printer, bit-parallel evaluation, four learners and English rendering.
//!
//! Where to start:
//! - [`Formula`] (size = syntax-tree node count, [`Formula::size`]), printed with
//!   [`Formula::to_infix`] / [`Formula::to_prefix`], parsed with [`parse_formula`]
//!   / [`parse_formula_auto`].
//! - [`Sample`] (traces over named Boolean/numeric variables), read from the
//!   benchmark `.trace` format or JSON ([`Sample::from_path`]).
//! - [`check`] evaluates a formula on every trace of a sample (bit-parallel, see
//!   [`eval`]).
//! - Learners: [`learn_binary`] (LTLf, smallest separating formula within an
//!   error budget, anytime), [`learn_signal`] (SLTL with thresholds from data),
//!   [`learn_unsupervised`] (k clusters and one formula each, maximising
//!   homogeneity gain, over a [`TraceDistance`]), [`learn_one_class`] (a chain
//!   of formulas ordered by language inclusion, from simple to specific).
//! - [`english`] renders a formula with caller-supplied [`Descriptions`].
//! - `alpaca logic learn|check` and `alpaca bench logic` are in [`cli`].

pub mod cli;
mod english;
pub mod eval;
mod formula;
mod learn;
mod oneclass;
mod parse;
mod patterns;
mod sample;
mod search;
mod unsupervised;

#[cfg(test)]
mod tests;

pub use english::{Descriptions, english};
pub use formula::{Cmp, Formula, Op, OpSet, Syntax};
pub use learn::{LearnConfig, LearnError, Learned, accuracy_on, learn_binary, learn_signal};
pub use oneclass::{ChainLink, OneClassConfig, OneClassResult, learn_one_class};
pub use parse::{FormulaError, parse_formula, parse_formula_auto};
pub use patterns::{Pattern, generate_sample};
pub use sample::{InputError, LassoPolicy, Sample, Trace, VarKind, Variable};
pub use search::{SearchConfig, SearchResult};
pub use unsupervised::{
    Cluster, HammingDistance, TraceDistance, UnsupervisedConfig, UnsupervisedResult,
    learn_unsupervised,
};

/// Truth value of `f` on every trace of `sample` (positives first, then negatives).
pub fn check(sample: &Sample, f: &Formula) -> Result<Vec<bool>, eval::EvalError> {
    let traces = sample.all_traces();
    let layout = eval::Layout::of(&traces);
    let resolve = |n: &str| sample.var_index(n);
    let v = eval::eval_formula(f, &sample.vars, &resolve, &layout, &traces)?;
    Ok(layout.holds(&v))
}
