//! Strategies (report §4.4): trajectory abstraction, feature scoring, strategy
//! categories, trajectory distances, clustering, formulas and a classifier.
//!
//! Start from [`build`] (applications propose features through
//! `Application::abstract_features`; the result is a [`StrategyModel`], which
//! labels any trajectory with [`StrategyModel::label`]). Pieces:
//! * [`abstraction`] — levels, granularity (chosen automatically), abstract
//!   trajectories (collapsed), folding with counts, symbols;
//! * [`scores`] — contextual (declared dimensions, checked by
//!   [`scores::undeclared_reads`]) and deliberate (`I(x; s0)` in nats, a
//!   leave-one-out k-NN estimate — *not* the report's neural estimator);
//! * [`categories`] — Cramér's V and correlation clustering of kept features;
//! * [`distance`] — DTW (Hamming step cost, warping penalty, lower bound and
//!   early abandoning), Wagner–Fischer edit and length-invariant stretch
//!   distances, also as `logic::TraceDistance`;
//! * [`cluster`] — weighted k-medoids (BUILD + alternating), weighted
//!   silhouette, k ≥ 2 by silhouette with a support floor;
//! * [`model`] — the pipeline, the formulas (the logic library's SLTL learner,
//!   each cluster against the rest) with member / non-member accuracy and
//!   English, and the classifier (formula, else nearest medoid).
//!
//! **Not built** (issue 16): the *relevant* score and symmetry detection (no
//! discriminator is trained; `relevant` is null and `symmetries` empty, which
//! the output states in `notes`), the neural estimator of `H(x | s0)`, the
//! unsupervised and one-class LTL fallbacks for unclear clusters, and
//! `alpaca bench strategies`.

pub mod abstraction;
pub mod categories;
pub mod cli;
pub mod cluster;
pub mod distance;
pub mod maintain;
pub mod model;
pub mod scores;

#[cfg(test)]
mod tests;

pub use distance::{DEFAULT_WARP_PENALTY, Distance};
pub use model::{
    BuildConfig, Category, FeatureReport, Labelled, Strategy, StrategyError, StrategyModel, build,
};
