//! Strategies (report §4.4): trajectory abstraction, feature scoring, strategy
//! categories, trajectory distances, clustering, formulas and a classifier.
//!
//! Start from [`build`] (applications propose features through
//! `Application::abstract_features`; the result is a [`StrategyModel`], which
//! labels any trajectory with [`StrategyModel::label`]). Pieces:
//! * [`abstraction`] — levels, granularity (chosen automatically), abstract
//!   trajectories (collapsed), folding with counts, symbols;
//! * [`scores`] — contextual (declared dimensions, checked by
//!   [`scores::undeclared_reads`]) and a leave-one-out k-NN estimate of the
//!   deliberate score (`--knn-mi`);
//! * [`mi`] — the deliberate score `I(x; s0) = H(x) − H(x | s0)` in nats from
//!   the report's neural estimator: a small autoregressive classifier in tch,
//!   `p(x_t | s0, x_<t)` with and without `s0`, held out (the default);
//! * [`categories`] — Cramér's V and correlation clustering of kept features;
//! * [`distance`] — DTW (Hamming step cost, warping penalty, lower bound and
//!   early abandoning), Wagner–Fischer edit and length-invariant stretch
//!   distances, also as `logic::TraceDistance`;
//! * [`dtw_lanes`] — the pairwise DTW matrix, one query against several
//!   sequences at once (vectorised, bit-for-bit the scalar values);
//! * [`cluster`] — weighted k-medoids (BUILD + alternating), weighted
//!   silhouette, k ≥ 2 by silhouette with a support floor;
//! * [`model`] — the pipeline, the formulas (the logic library's SLTL learner,
//!   each cluster against the rest) with member / non-member accuracy and
//!   English, and the classifier (formula, else nearest medoid).
//!
//! * [`symmetry`] — symmetry detection (a discriminator between original and
//!   transformed trajectories, per application-proposed candidate plus a
//!   time-reversal control) and the *relevant* score (invariance of each
//!   feature's levels under the detected symmetries);
//!
//! Beyond the SLTL formulas (the cluster against the rest), [`model`] uses the
//! logic library's two other learners as the report's Table 1 does: the
//! *unsupervised* learner (simultaneous clustering and inference) when a
//! category's clusters are unclear and its formulas fall short, and the
//! *one-class* learner for each category's *unconditional* behaviour — the most
//! specific formula that holds on (nearly) all its trajectories.
//! [`bench`] is `alpaca bench strategies`.

pub mod abstraction;
pub mod bench;
pub mod categories;
pub mod cli;
pub mod cluster;
pub mod distance;
pub mod dtw_lanes;
pub mod maintain;
pub mod mi;
pub mod model;
pub mod scores;
pub mod symmetry;

#[cfg(test)]
mod tests;

pub use distance::{DEFAULT_WARP_PENALTY, Distance};
pub use model::{
    BuildConfig, Category, FeatureReport, Labelled, Strategy, StrategyError, StrategyModel, build,
};
