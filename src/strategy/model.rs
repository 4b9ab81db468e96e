//! The strategy pipeline ([`build`]) and its result, a [`StrategyModel`] that
//! labels any trajectory ([`StrategyModel::label`]).
//!
//! Steps of [`build`]:
//! 1. levels of every application feature at every control step;
//! 2. feature scores: contextual (declared reads), deliberate (`I(x; s0)`, see
//!    [`super::scores`]), relevant (invariance under the symmetries
//!    [`super::symmetry`] detects); a feature is *kept* when its deliberate
//!    score is at least [`BuildConfig::min_deliberate`] and its relevance (when
//!    defined) at least [`BuildConfig::min_relevance`];
//! 3. the granularity over the kept features ([`super::abstraction`]);
//! 4. categories by correlation clustering of the kept features
//!    ([`super::categories`]);
//! 5. per category: every trajectory projected on the category's features,
//!    collapsed, folded; weighted k-medoids under the chosen distance, k by
//!    silhouette with a support floor ([`super::cluster`]); categories whose
//!    trajectories are all identical get no strategies;
//! 6. per strategy: a formula over one proposition per (feature, level) of the
//!    category, learned by the logic library's SLTL learner ([`learn_signal`])
//!    as the cluster against the rest, with the operators `! & | -> F G U` (no
//!    `X`: abstract trajectories are collapsed, so "next" would count runs, not
//!    time), its accuracy on members and on non-members, and its English from
//!    the features' level phrases;
//! 7. refinement (simultaneous clustering and inference, as the logic
//!    library's unsupervised learner does, but started from the weighted
//!    k-medoids partition): every trajectory is relabelled by the classifier
//!    below, medoids are recomputed, formulas relearned; up to
//!    [`BuildConfig::refine_rounds`] rounds (a cluster that loses all its
//!    members is dropped), keeping the partition with the highest mean over
//!    strategies of `min(member, non-member accuracy)`. The
//!    reported clusters are the kept partition (so a trajectory's label may
//!    differ from its plain k-medoids cluster);
//! 8. unclear clusters (silhouette below [`BuildConfig::clear_silhouette`])
//!    whose formulas fall short of [`BuildConfig::target_accuracy`]: the logic
//!    library's unsupervised learner (simultaneous clustering and inference,
//!    homogeneity gain) clusters the most frequent unique abstract trajectories
//!    with the same k and distance; every trajectory joins the cluster whose
//!    formula alone holds, else the nearest cluster medoid; its partition and
//!    formulas replace the SLTL ones when their mean min(member, non-member
//!    accuracy) over all build trajectories is higher (reported either way in
//!    [`Category::unsupervised`]; each strategy names its `learner`);
//! 9. per category, the one-class learner describes all trajectories (its most
//!    frequent unique ones): the chain from `true` to the most specific formula
//!    that holds on them, each link's accuracy measured on every build
//!    trajectory, the chain cut after its most specific link holding on at
//!    least [`BuildConfig::target_accuracy`] of them — the category's
//!    [`Unconditional`] behaviour (report §4.4.3).
//!
//! Categories are processed in parallel on the rayon pool (each is
//! independent of the others). Simplification: the unsupervised and one-class
//! learners see the most frequent unique trajectories unweighted
//! ([`BuildConfig::unsupervised_traces`], [`BuildConfig::one_class_traces`]),
//! to bound their pairwise distance matrices and enumeration time.
//!
//! The classifier ([`StrategyModel::label`]): per category, the strategy whose
//! formula alone holds on the trajectory; when several or none hold, the
//! nearest medoid (among those that hold, else among all) under the model's
//! distance, with the lower bound and early abandoning of
//! [`Distance::bounded`].

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::abstraction::{
    Granularity, choose_granularity, coarsen, collapse, fold, hamming, levels_of, project,
    symbolise,
};
use super::categories::{ASSOCIATION_THRESHOLD, correlation_clusters, cramers_v};
use super::cluster::{KCheck, choose_k};
use super::distance::Distance;
use super::scores::{deliberate, initial_states, token};
use super::symmetry::{self, SymmetryConfig, SymmetryResult};
use crate::contract::{AbstractFeature, AppError, Application, Trajectory};
use crate::logic::{
    Descriptions, Formula, LearnConfig, OneClassConfig, Op, OpSet, Sample, Syntax, Trace,
    UnsupervisedConfig, VarKind, Variable, check, english, learn_one_class, learn_signal,
    learn_unsupervised, parse_formula,
};

/// Errors of the strategy pipeline; `field` names the offending input.
#[derive(Debug, thiserror::Error)]
pub enum StrategyError {
    /// An input or option is invalid.
    #[error("invalid {field}: {message}")]
    InvalidField {
        /// The field or flag, e.g. `trajectories[3].app`, `k_max`.
        field: String,
        /// What is wrong with it.
        message: String,
    },
    /// The application failed.
    #[error(transparent)]
    App(#[from] AppError),
    /// Anything else.
    #[error("{0}")]
    Internal(String),
}

fn invalid(field: impl Into<String>, message: impl Into<String>) -> StrategyError {
    StrategyError::InvalidField {
        field: field.into(),
        message: message.into(),
    }
}

/// Options of [`build`].
#[derive(Clone, Debug)]
pub struct BuildConfig {
    /// Distance between abstract trajectories.
    pub distance: Distance,
    /// Largest k tried (≥ 2).
    pub k_max: usize,
    /// Smallest share of trajectories a strategy must hold for its k to be preferred.
    pub min_support: f64,
    /// Smallest deliberate score (nats) of a kept feature.
    pub min_deliberate: f64,
    /// Largest misclassified fraction the formula learner accepts.
    pub max_error: f64,
    /// Largest formula size.
    pub max_size: usize,
    /// Time limit of each formula search.
    pub formula_timeout: Duration,
    /// At most this many unique abstract trajectories (the most frequent) are
    /// clustered per category; the others join their nearest medoid.
    pub max_unique: usize,
    /// Fewest trajectories accepted.
    pub min_trajectories: usize,
    /// Rounds of formula-driven refinement after k-medoids (0: none).
    pub refine_rounds: usize,
    /// Symmetry detection (the *relevant* score; [`super::symmetry`]).
    pub symmetry: SymmetryConfig,
    /// Smallest relevance of a kept feature (0 = relevance is reported and
    /// orders nothing out; features without a relevance are never dropped by it).
    pub min_relevance: f64,
    /// Estimate the deliberate score with the neural autoregressive classifier
    /// ([`super::mi`], default) rather than the leave-one-out k-NN estimate
    /// ([`super::scores::deliberate`]).
    pub neural_mi: bool,
    /// Try the unsupervised learner (simultaneous clustering and inference) on
    /// categories whose clusters are unclear (silhouette below
    /// [`BuildConfig::clear_silhouette`]) and whose formulas fall short of
    /// [`BuildConfig::target_accuracy`]; its partition is kept when its mean
    /// over strategies of min(member, non-member accuracy) is higher.
    pub unsupervised: bool,
    /// Silhouette from which a k-medoids partition counts as clear (0.5:
    /// "reasonable structure" in Kaufman and Rousseeuw's reading).
    pub clear_silhouette: f64,
    /// Member and non-member accuracy every strategy formula should reach.
    pub target_accuracy: f64,
    /// At most this many unique abstract trajectories (the most frequent) go
    /// into the unsupervised learner; the others join by formula or medoid.
    pub unsupervised_traces: usize,
    /// At most this many unique abstract trajectories (the most frequent) are
    /// described by the one-class learner (0: no unconditional descriptions).
    pub one_class_traces: usize,
    /// Time limit of each category's one-class enumeration.
    pub one_class_timeout: Duration,
}

impl Default for BuildConfig {
    fn default() -> Self {
        BuildConfig {
            distance: Distance::Dtw {
                penalty: super::distance::DEFAULT_WARP_PENALTY,
            },
            k_max: 6,
            min_support: 0.05,
            min_deliberate: 0.02,
            max_error: 0.02,
            max_size: 8,
            formula_timeout: Duration::from_secs(20),
            max_unique: 2500,
            min_trajectories: 20,
            refine_rounds: 6,
            symmetry: SymmetryConfig::default(),
            min_relevance: 0.0,
            neural_mi: true,
            unsupervised: true,
            clear_silhouette: 0.5,
            target_accuracy: 0.95,
            unsupervised_traces: 300,
            one_class_traces: 200,
            one_class_timeout: Duration::from_secs(5),
        }
    }
}

impl BuildConfig {
    /// Checks the options; errors name the option.
    pub fn validate(&self) -> Result<(), StrategyError> {
        if self.k_max < 2 {
            return Err(invalid("k_max", "must be at least 2"));
        }
        if !(0.0..0.5).contains(&self.min_support) {
            return Err(invalid("min_support", "must be in [0, 0.5)"));
        }
        if !(0.0..0.5).contains(&self.max_error) {
            return Err(invalid("max_error", "must be in [0, 0.5)"));
        }
        if !self.min_deliberate.is_finite() || self.min_deliberate < 0.0 {
            return Err(invalid("min_deliberate", "must be a finite number ≥ 0"));
        }
        if let Distance::Dtw { penalty } = self.distance
            && (!penalty.is_finite() || penalty < 0.0)
        {
            return Err(invalid("distance", "DTW penalty must be finite and ≥ 0"));
        }
        if !(0.0..=1.0).contains(&self.min_relevance) {
            return Err(invalid("min_relevance", "must be in [0, 1]"));
        }
        let sy = &self.symmetry;
        if sy.window < 2 || sy.stride == 0 || sy.windows_per_trajectory == 0 || sy.epochs == 0 {
            return Err(invalid(
                "symmetry",
                "window ≥ 2, stride ≥ 1, windows_per_trajectory ≥ 1 and epochs ≥ 1",
            ));
        }
        if !(0.5..=1.0).contains(&sy.max_accuracy) {
            return Err(invalid("symmetry.max_accuracy", "must be in [0.5, 1]"));
        }
        if !(0.0..=1.0).contains(&self.target_accuracy)
            || !(-1.0..=1.0).contains(&self.clear_silhouette)
        {
            return Err(invalid(
                "target_accuracy",
                "target_accuracy in [0, 1] and clear_silhouette in [-1, 1]",
            ));
        }
        if self.max_size == 0 || self.max_unique < 2 {
            return Err(invalid("max_size", "max_size ≥ 1 and max_unique ≥ 2"));
        }
        Ok(())
    }
}

/// One row of the feature table.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct FeatureReport {
    /// Feature name.
    pub name: String,
    /// Noun phrase.
    pub description: String,
    /// `binary`, `categorical` or `continuous`.
    pub kind: String,
    /// Level identifiers.
    pub levels: Vec<String>,
    /// Declared state/task/action dimensions.
    pub reads: Vec<String>,
    /// Number of declared dimensions.
    pub contextual: usize,
    /// Invariance under the detected symmetries (share of steps whose level is
    /// unchanged by them); null when no candidate is a symmetry.
    pub relevant: Option<f64>,
    /// `I(x; s0)` in nats.
    pub deliberate: f64,
    /// `H(x)` in nats (held out: the neural estimator without `s0`, or
    /// leave-one-out counts with the k-NN estimate).
    pub entropy: f64,
    /// `H(x | s0)` in nats (held out: the neural autoregressive classifier, or
    /// the leave-one-out k-NN estimate).
    pub conditional_entropy: f64,
    /// Whether the feature is used for categories.
    pub kept: bool,
}

/// A candidate symmetry and its discriminator result.
pub type SymmetryReport = SymmetryResult;

/// A logic proposition of a category: one level of one feature.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Proposition {
    /// Name used in formulas (`touch_hand`, `bank_left`).
    pub name: String,
    /// Column of the feature within the category.
    pub column: usize,
    /// Its level.
    pub level: u8,
    /// Noun phrase.
    pub description: String,
}

/// The medoid of a strategy.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct MedoidTrajectory {
    /// Index (in the build input) of a trajectory with the medoid's abstract trajectory.
    pub index: usize,
    /// Its store id, when it had one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    /// The abstract trajectory as level identifiers, one row per position.
    #[serde(rename = "abstract")]
    pub abstract_levels: Vec<Vec<String>>,
    /// The same as level indices (what the classifier compares).
    pub levels: Vec<Vec<u8>>,
}

/// One strategy of a category.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Strategy {
    /// Id, `c1.s2`.
    pub id: String,
    /// Formula (infix).
    pub formula: String,
    /// Its size.
    pub formula_size: usize,
    /// English.
    pub english: String,
    /// Share of the trajectories in the cluster.
    pub support: f64,
    /// Number of trajectories in the cluster.
    pub count: usize,
    /// Fraction of members on which the formula holds.
    pub member_accuracy: f64,
    /// Fraction of non-members on which it does not hold.
    pub non_member_accuracy: f64,
    /// The medoid.
    pub medoid_trajectory: MedoidTrajectory,
    /// Which learner found the formula: `sltl` (the binary SLTL learner, the
    /// cluster against the rest) or `unsupervised` (simultaneous clustering and
    /// inference, for unclear clusters).
    #[serde(default = "sltl")]
    pub learner: String,
}

fn sltl() -> String {
    "sltl".into()
}

/// What the unsupervised fallback did in a category.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct UnsupervisedReport {
    /// Clusters asked for (the k-medoids partition's k).
    pub k: usize,
    /// Unique abstract trajectories it clustered (the most frequent).
    pub traces: usize,
    /// Its objective: mean normalised homogeneity gain of its formulas (0–1).
    pub homogeneity_gain: f64,
    /// Mean over its strategies of min(member, non-member accuracy), on every
    /// build trajectory (0 when it did not produce two clusters).
    pub mean_accuracy: f64,
    /// The same for the SLTL partition it was compared with.
    pub sltl_mean_accuracy: f64,
    /// Whether its partition replaced the SLTL one.
    pub kept: bool,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// Why it produced nothing, when it did not.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// One formula of a one-class chain.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ChainFormula {
    /// Formula (infix).
    pub formula: String,
    /// Its size.
    pub formula_size: usize,
    /// English.
    pub english: String,
    /// Fraction of all build trajectories of the category on which it holds.
    pub accuracy: f64,
    /// Fraction of the learner's probe traces (mutations of the described
    /// trajectories) it accepts: lower is more specific.
    pub probe_acceptance: f64,
}

/// A category's unconditional behaviour (report §4.4.3, one-class LTL): the
/// most specific formula of the one-class chain, which holds on (nearly) every
/// trajectory whatever its strategy ("the UAV always glides or never glides").
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Unconditional {
    /// Formula (infix).
    pub formula: String,
    /// Its size.
    pub formula_size: usize,
    /// English.
    pub english: String,
    /// Fraction of all build trajectories on which it holds.
    pub accuracy: f64,
    /// Fraction of probe traces it accepts (lower = more specific).
    pub probe_acceptance: f64,
    /// Unique abstract trajectories the learner described (the most frequent).
    pub described: usize,
    /// Share of the build trajectories those account for.
    pub described_share: f64,
    /// The chain from `true` to this formula, each strictly more specific.
    pub chain: Vec<ChainFormula>,
    /// Whether the enumeration stopped at its time limit.
    pub timed_out: bool,
}

/// One strategy category.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Category {
    /// Id, `c1`.
    pub id: String,
    /// Feature names, in column order.
    pub features: Vec<String>,
    /// Unique abstract trajectories of the category.
    pub unique_trajectories: usize,
    /// Mean length of the category's abstract trajectories.
    pub mean_length: f64,
    /// Chosen k and its weighted silhouette.
    pub k: usize,
    /// Weighted mean silhouette of the k-medoids partition of the chosen k.
    pub silhouette: f64,
    /// Whether every strategy (after refinement) meets the support floor.
    pub support_ok: bool,
    /// Every k tried.
    pub k_checks: Vec<KCheck>,
    /// Propositions the formulas use.
    pub propositions: Vec<Proposition>,
    /// The strategies (empty when the category does not vary).
    pub strategies: Vec<Strategy>,
    /// On the build trajectories: fraction whose classifier label equals the cluster.
    pub classifier_agreement: f64,
    /// Refinement rounds run.
    pub refine_rounds: usize,
    /// Learner of the kept strategy formulas (`sltl` or `unsupervised`; empty
    /// when the category has no strategies).
    #[serde(default)]
    pub learner: String,
    /// The unsupervised fallback, when it ran.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unsupervised: Option<UnsupervisedReport>,
    /// The unconditional (one-class) description, when it found one beyond `true`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unconditional: Option<Unconditional>,
}

/// One trajectory's labels.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Labelled {
    /// Index in the input.
    pub index: usize,
    /// Store id, when it had one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    /// Category id → strategy id.
    pub labels: BTreeMap<String, String>,
    /// Category id → how the label was decided (`cluster`, `formula`, `medoid`).
    pub by: BTreeMap<String, String>,
}

/// Correlation-clustering settings and the association matrix of the kept features.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CategoryCriterion {
    /// The criterion in words.
    pub criterion: String,
    /// Threshold τ.
    pub threshold: f64,
    /// Kept feature names, in matrix order.
    pub features: Vec<String>,
    /// Cramér's V, row-major.
    pub association: Vec<Vec<f64>>,
}

/// The result of [`build`]: everything needed to report and to label.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StrategyModel {
    /// Application id.
    pub app: String,
    /// Distance used.
    pub distance: Distance,
    /// Number of build trajectories.
    pub n_trajectories: usize,
    /// The feature table.
    pub features: Vec<FeatureReport>,
    /// Symmetry detection results, one per candidate (the control included).
    pub symmetries: Vec<SymmetryReport>,
    /// The chosen granularity.
    pub granularity: Granularity,
    /// How categories were formed.
    pub category_criterion: CategoryCriterion,
    /// The categories.
    pub categories: Vec<Category>,
    /// Labels of the build trajectories.
    pub trajectories: Vec<Labelled>,
    /// What the pipeline does not compute, in words.
    pub notes: Vec<String>,
    /// Seconds per stage.
    pub seconds: BTreeMap<String, f64>,
}

fn one_hot(rows: &[Vec<u8>], props: &[Proposition]) -> Trace {
    Trace {
        steps: rows
            .iter()
            .map(|r| {
                props
                    .iter()
                    .map(|p| f64::from(u8::from(r[p.column] == p.level)))
                    .collect()
            })
            .collect(),
    }
}

fn propositions(features: &[&AbstractFeature], seqs: &[Vec<Vec<u8>>]) -> Vec<Proposition> {
    let mut out = Vec::new();
    for (c, f) in features.iter().enumerate() {
        let mut seen = vec![false; f.n_levels().max(1)];
        for s in seqs {
            for r in s {
                if let Some(v) = seen.get_mut(r[c] as usize) {
                    *v = true;
                }
            }
        }
        let used: Vec<usize> = (0..seen.len()).filter(|&l| seen[l]).collect();
        if used.len() < 2 {
            continue;
        }
        for l in used {
            if matches!(f.kind, crate::contract::FeatureKind::Binary) {
                if l == 1 {
                    out.push(Proposition {
                        name: f.name.clone(),
                        column: c,
                        level: 1,
                        description: f.level_phrase(1),
                    });
                }
            } else {
                out.push(Proposition {
                    name: format!("{}_{}", f.name, f.level_id(l)),
                    column: c,
                    level: l as u8,
                    description: f.level_phrase(l),
                });
            }
        }
    }
    out
}

fn sample_of(props: &[Proposition]) -> Sample {
    Sample {
        vars: props
            .iter()
            .map(|p| Variable {
                name: p.name.clone(),
                kind: VarKind::Boolean,
            })
            .collect(),
        explicit_names: true,
        descriptions: props
            .iter()
            .map(|p| (p.name.clone(), p.description.clone()))
            .collect(),
        ..Default::default()
    }
}

/// The application's features, validated against its spec.
pub fn app_features(app: &dyn Application) -> Result<Vec<AbstractFeature>, StrategyError> {
    let features = app.abstract_features();
    if features.is_empty() {
        return Err(invalid(
            "app",
            format!("`{}` proposes no abstract features", app.spec().app),
        ));
    }
    for f in &features {
        f.validate(app.spec())?;
    }
    Ok(features)
}

/// Runs the pipeline on trajectories of one application (see the module docs).
pub fn build(
    app: &dyn Application,
    trajectories: &[Trajectory],
    cfg: &BuildConfig,
) -> Result<StrategyModel, StrategyError> {
    use rayon::prelude::*;
    cfg.validate()?;
    let spec = app.spec();
    if trajectories.len() < cfg.min_trajectories {
        return Err(invalid(
            "trajectories",
            format!(
                "{} trajectories; at least {} are needed",
                trajectories.len(),
                cfg.min_trajectories
            ),
        ));
    }
    for (i, t) in trajectories.iter().enumerate() {
        if t.app != spec.app {
            return Err(invalid(
                format!("trajectories[{i}].app"),
                format!("`{}` is not `{}`", t.app, spec.app),
            ));
        }
        if t.actions.is_empty() {
            return Err(invalid(format!("trajectories[{i}].actions"), "no steps"));
        }
    }
    let features = app_features(app)?;
    let t0 = Instant::now();
    let levels: Vec<Vec<Vec<u8>>> = trajectories
        .par_iter()
        .enumerate()
        .map(|(i, t)| {
            levels_of(app, &features, t).map_err(|e| match e {
                AppError::InvalidField { field, message } => {
                    invalid(format!("trajectories[{i}].{field}"), message)
                }
                e => StrategyError::App(e),
            })
        })
        .collect::<Result<_, _>>()?;
    let abstraction = t0.elapsed().as_secs_f64();
    let s0 = initial_states(trajectories);
    let ids: Vec<Option<String>> = trajectories.iter().map(|t| t.id.clone()).collect();
    let t_sym = Instant::now();
    let sym = (cfg.symmetry.enabled
        && !app.symmetry_candidates().is_empty()
        && trajectories.len() >= cfg.symmetry.min_trajectories)
        .then(|| {
            let results = symmetry::detect(app, trajectories, &cfg.symmetry);
            let relevance =
                symmetry::relevance(app, &features, trajectories, &results, &cfg.symmetry);
            (relevance, results)
        });
    let t_sym = t_sym.elapsed().as_secs_f64();
    let mut model = build_levels_with(
        &spec.app,
        spec.dt as f64,
        &features,
        &levels,
        &s0,
        &ids,
        cfg,
        sym,
    )?;
    model.seconds.insert("abstraction".into(), abstraction);
    model.seconds.insert("symmetry".into(), t_sym);
    Ok(model)
}

/// The pipeline after abstraction: `levels[i][t][f]` is feature `f`'s level at
/// step `t` of trajectory `i`, `s0[i]` its (standardised) initial state, `ids[i]`
/// its store id. [`build`] calls it; tests call it on synthetic levels.
pub fn build_levels(
    app_id: &str,
    dt: f64,
    features: &[AbstractFeature],
    levels: &[Vec<Vec<u8>>],
    s0: &[Vec<f64>],
    ids: &[Option<String>],
    cfg: &BuildConfig,
) -> Result<StrategyModel, StrategyError> {
    build_levels_with(app_id, dt, features, levels, s0, ids, cfg, None)
}

/// [`build_levels`] with the symmetry results: per feature its relevance, and
/// the per-candidate discriminator results (`None`: detection did not run).
#[allow(clippy::too_many_arguments)]
fn build_levels_with(
    app_id: &str,
    dt: f64,
    features: &[AbstractFeature],
    levels: &[Vec<Vec<u8>>],
    s0: &[Vec<f64>],
    ids: &[Option<String>],
    cfg: &BuildConfig,
    sym: Option<(Vec<Option<f64>>, Vec<SymmetryResult>)>,
) -> Result<StrategyModel, StrategyError> {
    cfg.validate()?;
    let (relevance, symmetries) = match sym {
        Some((r, s)) => (r, Some(s)),
        None => (vec![None; features.len()], None),
    };
    if levels.len() < cfg.min_trajectories {
        return Err(invalid(
            "trajectories",
            format!(
                "{} trajectories; at least {} are needed",
                levels.len(),
                cfg.min_trajectories
            ),
        ));
    }
    if let Some(i) = levels
        .iter()
        .position(|r| r.is_empty() || r.iter().any(|row| row.len() != features.len()))
    {
        return Err(invalid(
            format!("trajectories[{i}]"),
            "no steps, or a level row of the wrong width",
        ));
    }
    let mut seconds: BTreeMap<String, f64> = BTreeMap::new();
    // Scores.
    let t1 = Instant::now();
    let mut reports: Vec<FeatureReport> = features
        .iter()
        .enumerate()
        .map(|(f, feat)| {
            let tokens: Vec<Vec<u8>> = levels.iter().map(|r| token(r, f)).collect();
            let (i, h, hc) = if cfg.neural_mi {
                super::mi::neural_deliberate(&tokens, s0, 16 + f as u64)
            } else {
                deliberate(&tokens, s0)
            };
            FeatureReport {
                name: feat.name.clone(),
                description: feat.description.clone(),
                kind: feat.kind_name().into(),
                levels: (0..feat.n_levels()).map(|l| feat.level_id(l)).collect(),
                reads: feat.reads.clone(),
                contextual: feat.contextual(),
                relevant: relevance.get(f).copied().flatten(),
                deliberate: i,
                entropy: h,
                conditional_entropy: hc,
                kept: i >= cfg.min_deliberate
                    && relevance
                        .get(f)
                        .copied()
                        .flatten()
                        .is_none_or(|r| r >= cfg.min_relevance),
            }
        })
        .collect();
    let relevance_note = match &symmetries {
        None => format!(
            "relevant: not computed — symmetry detection did not run (disabled, the application offers no candidate transformations, or fewer than {} trajectories)",
            cfg.symmetry.min_trajectories
        ),
        Some(s) => {
            let found: Vec<&str> = s
                .iter()
                .filter(|r| r.symmetric && r.transform != symmetry::CONTROL)
                .map(|r| r.transform.as_str())
                .collect();
            if found.is_empty() {
                format!(
                    "relevant: undefined — no candidate of {} passed the discriminator test (held-out accuracy ≤ {})",
                    s.len(),
                    cfg.symmetry.max_accuracy
                )
            } else {
                format!(
                    "relevant: share of steps whose level is unchanged under the detected symmetries ({}); a windowed MLP discriminator, not the report's recurrent one",
                    found.join(", ")
                )
            }
        }
    };
    let mut notes = vec![
        relevance_note,
        if cfg.neural_mi {
            format!(
                "deliberate: I(x; s0) = H(x) − H(x | s0) in nats from a neural autoregressive classifier p(x_t | s0, x_<t) (tch MLP, {} tanh units, two-fold cross-fitted, early stopping) with and without the standardised initial state and task (x = the feature's collapsed level sequence, first {} runs)",
                super::mi::HIDDEN,
                super::scores::SEQ_RUNS
            )
        } else {
            format!(
                "deliberate: leave-one-out k-nearest-neighbour estimate of I(x; s0) over the standardised initial state and task (x = the feature's collapsed level sequence, first {} runs), not the report's neural estimator",
                super::scores::SEQ_RUNS
            )
        },
    ];
    let mut kept: Vec<usize> = (0..features.len()).filter(|&f| reports[f].kept).collect();
    if kept.is_empty() {
        let mut by: Vec<usize> = (0..features.len()).collect();
        by.sort_by(|a, b| reports[*b].deliberate.total_cmp(&reports[*a].deliberate));
        kept = by
            .into_iter()
            .take(3)
            .filter(|&f| reports[f].entropy > 0.0)
            .collect();
        kept.sort_unstable();
        for &f in &kept {
            reports[f].kept = true;
        }
        notes.push(format!(
            "no feature reached the deliberate floor {} nats; the {} most deliberate varying ones were kept",
            cfg.min_deliberate,
            kept.len()
        ));
    }
    if kept.is_empty() {
        return Err(invalid(
            "trajectories",
            "no feature varies across these trajectories",
        ));
    }
    seconds.insert("scores".into(), t1.elapsed().as_secs_f64());

    // Granularity and coarse rows.
    let t2 = Instant::now();
    let granularity = choose_granularity(levels, &kept, dt);
    let coarse: Vec<Vec<Vec<u8>>> = levels
        .iter()
        .map(|r| coarsen(&project(r, &kept), granularity.steps))
        .collect();

    // Categories.
    let nk = kept.len();
    let columns: Vec<Vec<u8>> = (0..nk)
        .map(|c| coarse.iter().flatten().map(|r| r[c]).collect())
        .collect();
    let mut assoc = vec![0.0; nk * nk];
    for a in 0..nk {
        assoc[a * nk + a] = 1.0;
        for b in (a + 1)..nk {
            let v = cramers_v(&columns[a], &columns[b]);
            assoc[a * nk + b] = v;
            assoc[b * nk + a] = v;
        }
    }
    let groups = correlation_clusters(&assoc, nk, ASSOCIATION_THRESHOLD);
    let category_criterion = CategoryCriterion {
        criterion: format!(
            "correlation clustering of the kept features: association = Cramér's V of paired levels over all abstract positions; maximise Σ over same-category pairs of (V − τ), τ = {ASSOCIATION_THRESHOLD}, by greedy merging while the gain is positive"
        ),
        threshold: ASSOCIATION_THRESHOLD,
        features: kept.iter().map(|&f| features[f].name.clone()).collect(),
        association: (0..nk)
            .map(|a| assoc[a * nk..(a + 1) * nk].to_vec())
            .collect(),
    };
    seconds.insert(
        "granularity_and_categories".into(),
        t2.elapsed().as_secs_f64(),
    );

    // Per category (categories run in parallel on the rayon pool; each one's
    // result does not depend on the others).
    let n = levels.len();
    let mut labels: Vec<Labelled> = ids
        .iter()
        .enumerate()
        .map(|(index, id)| Labelled {
            index,
            id: id.clone(),
            labels: BTreeMap::new(),
            by: BTreeMap::new(),
        })
        .collect();
    let outs: Vec<Result<CategoryOut, StrategyError>> = {
        use rayon::prelude::*;
        groups
            .par_iter()
            .enumerate()
            .map(|(gi, group)| {
                let feats: Vec<&AbstractFeature> =
                    group.iter().map(|&c| &features[kept[c]]).collect();
                let seqs: Vec<Vec<Vec<u8>>> = coarse
                    .iter()
                    .map(|r| collapse(&project(r, group)))
                    .collect();
                build_category(&format!("c{}", gi + 1), &feats, &seqs, ids, cfg)
            })
            .collect()
    };
    let mut categories = Vec::new();
    let mut t_cluster = 0.0;
    let mut t_formula = 0.0;
    let mut t_one_class = 0.0;
    for out in outs {
        let out = out?;
        t_cluster += out.seconds[0];
        t_formula += out.seconds[1];
        t_one_class += out.seconds[2];
        if let Some(tlabel) = &out.tlabel {
            for (t, l) in labels.iter_mut().enumerate() {
                l.labels
                    .insert(out.cat.id.clone(), out.cat.strategies[tlabel[t]].id.clone());
                l.by.insert(out.cat.id.clone(), "cluster".into());
            }
        }
        categories.push(out.cat);
    }
    seconds.insert("clustering".into(), t_cluster);
    seconds.insert("formulas".into(), t_formula);
    seconds.insert("one_class".into(), t_one_class);
    Ok(StrategyModel {
        app: app_id.to_string(),
        distance: cfg.distance,
        n_trajectories: n,
        features: reports,
        symmetries: symmetries.unwrap_or_default(),
        granularity,
        category_criterion,
        categories,
        trajectories: labels,
        notes,
        seconds,
    })
}

/// One category's result in [`build_levels`]: the category, every build
/// trajectory's strategy index (`None` when the category has no strategies) and
/// the seconds spent clustering, on formulas and on the one-class description.
struct CategoryOut {
    cat: Category,
    tlabel: Option<Vec<usize>>,
    seconds: [f64; 3],
}

/// Clusters, describes and refines one category: `seqs[i]` is build trajectory
/// `i` projected on the category's features and collapsed.
fn build_category(
    cid: &str,
    feats: &[&AbstractFeature],
    seqs: &[Vec<Vec<u8>>],
    ids: &[Option<String>],
    cfg: &BuildConfig,
) -> Result<CategoryOut, StrategyError> {
    let n = seqs.len();
    let folded = fold(seqs);
    let mean_length = seqs.iter().map(Vec::len).sum::<usize>() as f64 / n.max(1) as f64;
    let props = propositions(feats, &folded.unique);
    let mut cat = Category {
        id: cid.to_string(),
        features: feats.iter().map(|f| f.name.clone()).collect(),
        unique_trajectories: folded.unique.len(),
        mean_length,
        k: 0,
        silhouette: 0.0,
        support_ok: false,
        k_checks: Vec::new(),
        propositions: props.clone(),
        strategies: Vec::new(),
        classifier_agreement: 0.0,
        refine_rounds: 0,
        learner: String::new(),
        unsupervised: None,
        unconditional: None,
    };
    let mut seconds = [0.0; 3];
    if props.is_empty() {
        return Ok(CategoryOut {
            cat,
            tlabel: None,
            seconds,
        });
    }
    let traces: Vec<Trace> = seqs.iter().map(|s| one_hot(s, &props)).collect();
    // Unconditional behaviour: the one-class description of all trajectories.
    let to = Instant::now();
    cat.unconditional = unconditional(&props, &folded, &traces, cfg)?;
    seconds[2] = to.elapsed().as_secs_f64();
    if folded.unique.len() < 2 {
        return Ok(CategoryOut {
            cat,
            tlabel: None,
            seconds,
        });
    }
    let tc = Instant::now();
    // The most frequent unique trajectories are clustered.
    let mut order: Vec<usize> = (0..folded.unique.len()).collect();
    order.sort_by(|a, b| folded.counts[*b].cmp(&folded.counts[*a]).then(a.cmp(b)));
    order.truncate(cfg.max_unique);
    let sym = symbolise(&folded.unique);
    let ns = sym.rows.len();
    let dist = cfg.distance;
    let picked: Vec<&[u32]> = order.iter().map(|&u| sym.seqs[u].as_slice()).collect();
    let m = super::dtw_lanes::pairwise_rows(&picked, Some(&sym.rows), &sym.table, ns, dist);
    let w: Vec<f64> = order.iter().map(|&u| folded.counts[u] as f64).collect();
    let Some((clustering, checks)) = choose_k(&m, &w, cfg.k_max, cfg.min_support) else {
        seconds[0] = tc.elapsed().as_secs_f64();
        return Ok(CategoryOut {
            cat,
            tlabel: None,
            seconds,
        });
    };
    let medoids: Vec<usize> = clustering.medoids.iter().map(|&i| order[i]).collect();
    // Cluster of every unique trajectory (unclustered ones: nearest medoid).
    let mut ulabel = vec![usize::MAX; folded.unique.len()];
    for (i, &u) in order.iter().enumerate() {
        ulabel[u] = clustering.labels[i];
    }
    let nearest = |u: usize, among: &[usize]| -> usize {
        let mut best = (0, f64::INFINITY);
        for (c, &md) in among.iter().enumerate() {
            let d = dist.with_cutoff(&sym.seqs[u], &sym.seqs[md], &sym.table, ns, best.1);
            if d < best.1 {
                best = (c, d);
            }
        }
        best.0
    };
    for (u, l) in ulabel.iter_mut().enumerate() {
        if *l == usize::MAX {
            *l = nearest(u, &medoids);
        }
    }
    // The member of each cluster with the least weighted distance to the others.
    let medoid_of = |label: &[usize], k: usize| -> Vec<usize> {
        (0..k)
            .map(|c| {
                let members: Vec<usize> = (0..folded.unique.len())
                    .filter(|&u| label[u] == c)
                    .collect();
                let cost = |m: usize| -> f64 {
                    members
                        .iter()
                        .map(|&u| {
                            folded.counts[u] as f64
                                * dist.between(&sym.seqs[u], &sym.seqs[m], &sym.table, ns)
                        })
                        .sum()
                };
                members
                    .iter()
                    .copied()
                    .min_by(|&x, &y| cost(x).total_cmp(&cost(y)))
                    .unwrap_or(0)
            })
            .collect()
    };
    seconds[0] = tc.elapsed().as_secs_f64();

    // Formulas, then refinement.
    let tf = Instant::now();
    let ctx = FormulaCtx {
        cid,
        props: &props,
        traces: &traces,
        folded: &folded,
        feats,
        ids,
        cfg,
    };
    let mut medoids = medoids;
    let mut strategies = ctx.strategies(&ulabel, &medoids, None)?;
    let mut best_score = mean_accuracy(&strategies);
    let mut rounds_run = 0;
    // The partition the next round starts from (the best one is kept aside).
    let mut cur = (ulabel.clone(), medoids.clone(), strategies.clone());
    for _ in 0..cfg.refine_rounds {
        if best_score >= 1.0 {
            break;
        }
        let probe = Category {
            strategies: cur.2.clone(),
            ..cat.clone()
        };
        let parsed = parse_strategies(&probe)?;
        let relabel: Vec<usize> = (0..folded.unique.len())
            .map(|u| classify(&probe, &parsed, &folded.unique[u], dist).0)
            .collect();
        // Keep only non-empty clusters, renumbered.
        let k_old = cur.1.len();
        let keep: Vec<usize> = (0..k_old).filter(|c| relabel.contains(c)).collect();
        if keep.len() < 2 {
            break;
        }
        let remap = |c: usize| keep.iter().position(|k| *k == c).unwrap_or(0);
        let new_label: Vec<usize> = relabel.iter().map(|&c| remap(c)).collect();
        if new_label == cur.0 {
            break;
        }
        let new_medoids = medoid_of(&new_label, keep.len());
        let cand = ctx.strategies(&new_label, &new_medoids, None)?;
        rounds_run += 1;
        let score = mean_accuracy(&cand);
        if score > best_score {
            best_score = score;
            strategies = cand.clone();
            ulabel = new_label.clone();
            medoids = new_medoids.clone();
        }
        cur = (new_label, new_medoids, cand);
    }
    cat.learner = "sltl".into();
    // Unclear clusters whose formulas fall short: simultaneous clustering and
    // inference (the logic library's unsupervised learner), kept when better.
    let weakest = strategies
        .iter()
        .map(|s| s.member_accuracy.min(s.non_member_accuracy))
        .fold(f64::INFINITY, f64::min);
    if cfg.unsupervised
        && clustering.silhouette < cfg.clear_silhouette
        && weakest < cfg.target_accuracy
    {
        let tu = Instant::now();
        let sub: Vec<usize> = order
            .iter()
            .copied()
            .take(cfg.unsupervised_traces)
            .collect();
        let mut sample = sample_of(&props);
        sample.positives = sub
            .iter()
            .map(|&u| one_hot(&folded.unique[u], &props))
            .collect();
        let k = medoids.len().clamp(2, sub.len().max(2));
        let ucfg = UnsupervisedConfig {
            k,
            max_size: cfg.max_size,
            max_error: cfg.max_error.max(0.05),
            rounds: 6,
            timeout: cfg.formula_timeout,
            seed: 1,
            restarts: 3,
            ops: Some(strategy_ops()),
        };
        let mut report = UnsupervisedReport {
            k,
            traces: sub.len(),
            homogeneity_gain: 0.0,
            mean_accuracy: 0.0,
            sltl_mean_accuracy: best_score,
            kept: false,
            seconds: 0.0,
            note: None,
        };
        match (sub.len() > k)
            .then(|| learn_unsupervised(&sample, &ucfg, &dist))
            .transpose()
        {
            Ok(Some(r)) => {
                report.homogeneity_gain = r.score;
                let formulas: Vec<Formula> = r.clusters.iter().map(|c| c.formula.clone()).collect();
                let probe_sample = sample_of(&props);
                // every unique trajectory: the cluster whose formula alone
                // holds, else the nearest cluster medoid (among those that hold)
                let sub_label: Vec<usize> = r.labels.clone();
                let sub_medoids: Vec<usize> = (0..r.clusters.len())
                    .map(|c| {
                        let members: Vec<usize> = (0..sub.len())
                            .filter(|&i| sub_label[i] == c)
                            .map(|i| sub[i])
                            .collect();
                        members
                            .iter()
                            .copied()
                            .min_by(|&x, &y| {
                                let cost = |m: usize| -> f64 {
                                    members
                                        .iter()
                                        .map(|&u| {
                                            folded.counts[u] as f64
                                                * dist.between(
                                                    &sym.seqs[u],
                                                    &sym.seqs[m],
                                                    &sym.table,
                                                    ns,
                                                )
                                        })
                                        .sum()
                                };
                                cost(x).total_cmp(&cost(y))
                            })
                            .unwrap_or(sub[0])
                    })
                    .collect();
                let label: Vec<usize> = (0..folded.unique.len())
                    .map(|u| {
                        let mut s = probe_sample.clone();
                        s.positives.push(one_hot(&folded.unique[u], &props));
                        let holding: Vec<usize> = formulas
                            .iter()
                            .enumerate()
                            .filter(|(_, f)| check(&s, f).is_ok_and(|h| h.first() == Some(&true)))
                            .map(|(i, _)| i)
                            .collect();
                        if holding.len() == 1 {
                            holding[0]
                        } else if holding.is_empty() {
                            nearest(u, &sub_medoids)
                        } else {
                            let among: Vec<usize> =
                                holding.iter().map(|&c| sub_medoids[c]).collect();
                            holding[nearest(u, &among)]
                        }
                    })
                    .collect();
                let used: Vec<usize> = (0..formulas.len()).filter(|c| label.contains(c)).collect();
                if used.len() >= 2 {
                    let remap = |c: usize| used.iter().position(|k| *k == c).unwrap_or(0);
                    let label: Vec<usize> = label.iter().map(|&c| remap(c)).collect();
                    let given: Vec<(Formula, usize, String)> = used
                        .iter()
                        .map(|&c| {
                            let cl = &r.clusters[c];
                            (cl.formula.clone(), cl.size, cl.english.clone())
                        })
                        .collect();
                    let meds: Vec<usize> = used.iter().map(|&c| sub_medoids[c]).collect();
                    let cand = ctx.strategies(&label, &meds, Some(&given))?;
                    report.mean_accuracy = mean_accuracy(&cand);
                    if report.mean_accuracy > best_score {
                        report.kept = true;
                        strategies = cand;
                        ulabel = label;
                        medoids = meds;
                        cat.learner = "unsupervised".into();
                    }
                } else {
                    report.note = Some("its formulas put every trajectory in one cluster".into());
                }
            }
            Ok(None) => report.note = Some("too few unique trajectories".into()),
            Err(e) => report.note = Some(format!("unsupervised learner: {e}")),
        }
        report.seconds = tu.elapsed().as_secs_f64();
        cat.unsupervised = Some(report);
    }
    let tlabel: Vec<usize> = folded.index_of.iter().map(|&u| ulabel[u]).collect();
    let k = medoids.len();
    let total_w: f64 = folded.counts.iter().sum::<usize>() as f64;
    let smallest = (0..k)
        .map(|c| {
            (0..folded.unique.len())
                .filter(|&u| ulabel[u] == c)
                .map(|u| folded.counts[u])
                .sum::<usize>() as f64
                / total_w
        })
        .fold(f64::INFINITY, f64::min);
    seconds[1] = tf.elapsed().as_secs_f64();
    cat.k = k;
    cat.silhouette = clustering.silhouette;
    cat.support_ok = smallest + 1e-12 >= cfg.min_support;
    cat.refine_rounds = rounds_run;
    cat.k_checks = checks;
    cat.strategies = strategies;
    // Classifier agreement on the build set (per unique trajectory, weighted).
    let parsed = parse_strategies(&cat)?;
    let agree: usize = (0..folded.unique.len())
        .map(|u| {
            let (s, _) = classify(&cat, &parsed, &folded.unique[u], dist);
            if s == ulabel[u] { folded.counts[u] } else { 0 }
        })
        .sum();
    cat.classifier_agreement = agree as f64 / n as f64;
    Ok(CategoryOut {
        cat,
        tlabel: Some(tlabel),
        seconds,
    })
}

/// The propositions of each non-binary feature: exactly one of them holds at
/// every abstract step (the feature's used levels).
fn exclusive_groups(props: &[Proposition]) -> Vec<Vec<usize>> {
    let mut groups: Vec<(usize, Vec<usize>)> = Vec::new();
    for (i, p) in props.iter().enumerate() {
        match groups.iter_mut().find(|g| g.0 == p.column) {
            Some(g) => g.1.push(i),
            None => groups.push((p.column, vec![i])),
        }
    }
    groups
        .into_iter()
        .map(|g| g.1)
        .filter(|g| g.len() >= 2)
        .collect()
}

/// The one-class description of a category's trajectories (report §4.4.3):
/// the chain from `true` to the most specific formula that holds on the most
/// frequent unique trajectories, each link's accuracy measured on every build
/// trajectory, cut after the most specific link that holds on at least
/// [`BuildConfig::target_accuracy`] of them. `None` when nothing beyond `true`
/// is left.
fn unconditional(
    props: &[Proposition],
    folded: &super::abstraction::Folded,
    traces: &[Trace],
    cfg: &BuildConfig,
) -> Result<Option<Unconditional>, StrategyError> {
    if cfg.one_class_traces == 0 {
        return Ok(None);
    }
    let mut order: Vec<usize> = (0..folded.unique.len()).collect();
    order.sort_by(|a, b| folded.counts[*b].cmp(&folded.counts[*a]).then(a.cmp(b)));
    order.truncate(cfg.one_class_traces);
    let covered: usize = order.iter().map(|&u| folded.counts[u]).sum();
    let mut sample = sample_of(props);
    sample.positives = order
        .iter()
        .map(|&u| one_hot(&folded.unique[u], props))
        .collect();
    let ocfg = OneClassConfig {
        max_size: cfg.max_size.min(7),
        max_error: cfg.max_error,
        timeout: cfg.one_class_timeout,
        probes_per_trace: 8,
        seed: 1,
        ops: Some(strategy_ops()),
        memory_words: 1 << 24,
        exclusive: exclusive_groups(props),
    };
    let r = learn_one_class(&sample, &ocfg, &cfg.distance)
        .map_err(|e| StrategyError::Internal(format!("one-class learner: {e}")))?;
    let mut all = sample_of(props);
    all.positives = traces.to_vec();
    let n = traces.len().max(1) as f64;
    let mut chain = Vec::new();
    for link in &r.chain {
        let holds = check(&all, &link.formula)
            .map_err(|e| StrategyError::Internal(format!("one-class check: {e}")))?;
        chain.push(ChainFormula {
            formula: link.formula.to_syntax(Syntax::Infix),
            formula_size: link.size,
            english: link.english.clone(),
            accuracy: holds.iter().filter(|h| **h).count() as f64 / n,
            probe_acceptance: link.probe_acceptance,
        });
    }
    // the most specific link that holds on nearly all build trajectories (the
    // learner saw only the most frequent ones)
    let Some(at) = chain
        .iter()
        .rposition(|c| c.accuracy + 1e-12 >= cfg.target_accuracy)
    else {
        return Ok(None);
    };
    chain.truncate(at + 1);
    let Some(last) = chain.last().filter(|c| c.formula != "true").cloned() else {
        return Ok(None);
    };
    Ok(Some(Unconditional {
        formula: last.formula,
        formula_size: last.formula_size,
        english: last.english,
        accuracy: last.accuracy,
        probe_acceptance: last.probe_acceptance,
        described: order.len(),
        described_share: covered as f64 / n,
        chain,
        timed_out: r.timed_out,
    }))
}

/// Mean over strategies of `min(member, non-member accuracy)`.
fn mean_accuracy(s: &[Strategy]) -> f64 {
    s.iter()
        .map(|x| x.member_accuracy.min(x.non_member_accuracy))
        .sum::<f64>()
        / s.len().max(1) as f64
}

/// The operators of strategy formulas (no `X`, see the module docs).
pub fn strategy_ops() -> OpSet {
    OpSet(vec![
        Op::Not,
        Op::And,
        Op::Or,
        Op::Implies,
        Op::Finally,
        Op::Globally,
        Op::Until,
    ])
}

/// What learning a category's formulas needs.
struct FormulaCtx<'a> {
    cid: &'a str,
    props: &'a [Proposition],
    traces: &'a [Trace],
    folded: &'a super::abstraction::Folded,
    feats: &'a [&'a AbstractFeature],
    ids: &'a [Option<String>],
    cfg: &'a BuildConfig,
}

impl FormulaCtx<'_> {
    /// One strategy per cluster of a partition of the unique trajectories.
    /// With `given`, cluster `c` keeps the formula `given[c]` (formula, size,
    /// English: the unsupervised learner's) instead of learning one.
    fn strategies(
        &self,
        ulabel: &[usize],
        medoids: &[usize],
        given: Option<&[(Formula, usize, String)]>,
    ) -> Result<Vec<Strategy>, StrategyError> {
        let n = self.traces.len();
        let tlabel: Vec<usize> = self.folded.index_of.iter().map(|&u| ulabel[u]).collect();
        let mut out = Vec::new();
        for (c, &md) in medoids.iter().enumerate() {
            let mut sample = sample_of(self.props);
            for (t, tr) in self.traces.iter().enumerate() {
                if tlabel[t] == c {
                    sample.positives.push(tr.clone());
                } else {
                    sample.negatives.push(tr.clone());
                }
            }
            let np = sample.positives.len();
            let lcfg = LearnConfig {
                max_size: self.cfg.max_size,
                max_error: self.cfg.max_error,
                timeout: self.cfg.formula_timeout,
                ops: Some(strategy_ops()),
                ..LearnConfig::default()
            };
            let (formula, size, english, learner) = match given.and_then(|g| g.get(c)) {
                Some((f, size, english)) => (f.clone(), *size, english.clone(), "unsupervised"),
                None => {
                    let learned = learn_signal(&sample, &lcfg).map_err(|e| {
                        StrategyError::Internal(format!("{}: formula learner: {e}", self.cid))
                    })?;
                    (learned.formula, learned.size, learned.english, "sltl")
                }
            };
            let holds = check(&sample, &formula).map_err(|e| {
                StrategyError::Internal(format!("{}: formula check: {e}", self.cid))
            })?;
            let member_ok = holds[..np].iter().filter(|h| **h).count();
            let non_ok = holds[np..].iter().filter(|h| !**h).count();
            let index = self
                .folded
                .index_of
                .iter()
                .position(|&u| u == md)
                .unwrap_or(0);
            let med_rows = self.folded.unique[md].clone();
            out.push(Strategy {
                id: format!("{}.s{}", self.cid, c + 1),
                formula: formula.to_syntax(Syntax::Infix),
                formula_size: size,
                english,
                learner: learner.into(),
                support: np as f64 / n as f64,
                count: np,
                member_accuracy: member_ok as f64 / np.max(1) as f64,
                non_member_accuracy: non_ok as f64 / (n - np).max(1) as f64,
                medoid_trajectory: MedoidTrajectory {
                    index,
                    id: self.ids.get(index).cloned().flatten(),
                    abstract_levels: med_rows
                        .iter()
                        .map(|r| {
                            r.iter()
                                .zip(self.feats)
                                .map(|(l, f)| format!("{}={}", f.name, f.level_id(*l as usize)))
                                .collect()
                        })
                        .collect(),
                    levels: med_rows,
                },
            });
        }
        Ok(out)
    }
}

fn parse_strategies(cat: &Category) -> Result<Vec<Formula>, StrategyError> {
    cat.strategies
        .iter()
        .map(|s| {
            parse_formula(&s.formula, Syntax::Infix)
                .map_err(|e| invalid(format!("categories.{}.formula", s.id), e.to_string()))
        })
        .collect()
}

/// Strategy index of a category trajectory (collapsed rows over the category's
/// features) and how it was decided.
fn classify(
    cat: &Category,
    formulas: &[Formula],
    rows: &[Vec<u8>],
    dist: Distance,
) -> (usize, &'static str) {
    let mut sample = sample_of(&cat.propositions);
    sample.positives.push(one_hot(rows, &cat.propositions));
    let holding: Vec<usize> = formulas
        .iter()
        .enumerate()
        .filter(|(_, f)| check(&sample, f).is_ok_and(|h| h.first() == Some(&true)))
        .map(|(i, _)| i)
        .collect();
    if holding.len() == 1 {
        return (holding[0], "formula");
    }
    let pool: Vec<usize> = if holding.is_empty() {
        (0..formulas.len()).collect()
    } else {
        holding
    };
    let mut best = (pool[0], f64::INFINITY);
    for &c in &pool {
        let med = &cat.strategies[c].medoid_trajectory.levels;
        let cost = |i: usize, j: usize| hamming(&rows[i], &med[j]);
        let d = dist.bounded(rows.len(), med.len(), &cost, best.1);
        if d < best.1 {
            best = (c, d);
        }
    }
    (best.0, "medoid")
}

impl StrategyModel {
    /// Labels trajectories of the model's application: per category, the
    /// strategy by formula, else by nearest medoid (see the module docs).
    pub fn label(
        &self,
        app: &dyn Application,
        trajectories: &[Trajectory],
    ) -> Result<Vec<Labelled>, StrategyError> {
        use rayon::prelude::*;
        if app.spec().app != self.app {
            return Err(invalid(
                "app",
                format!("the model is for `{}`, not `{}`", self.app, app.spec().app),
            ));
        }
        let features = app_features(app)?;
        let col = |name: &str| features.iter().position(|f| f.name == name);
        let mut kept = Vec::new();
        for r in self.features.iter().filter(|r| r.kept) {
            kept.push(col(&r.name).ok_or_else(|| {
                invalid(
                    "model.features",
                    format!("`{}` is not a feature of `{}`", r.name, self.app),
                )
            })?);
        }
        let kept_names: Vec<&str> = self
            .features
            .iter()
            .filter(|r| r.kept)
            .map(|r| r.name.as_str())
            .collect();
        let mut plans = Vec::new();
        for c in &self.categories {
            let cols: Vec<usize> = c
                .features
                .iter()
                .map(|n| {
                    kept_names.iter().position(|k| k == n).ok_or_else(|| {
                        invalid(
                            format!("model.categories.{}.features", c.id),
                            format!("`{n}` is not a kept feature"),
                        )
                    })
                })
                .collect::<Result<_, _>>()?;
            plans.push((cols, parse_strategies(c)?));
        }
        trajectories
            .par_iter()
            .enumerate()
            .map(|(i, t)| {
                if t.app != self.app {
                    return Err(invalid(
                        format!("trajectories[{i}].app"),
                        format!("`{}` is not `{}`", t.app, self.app),
                    ));
                }
                let lv = levels_of(app, &features, t).map_err(|e| match e {
                    AppError::InvalidField { field, message } => {
                        invalid(format!("trajectories[{i}].{field}"), message)
                    }
                    e => StrategyError::App(e),
                })?;
                let coarse = coarsen(&project(&lv, &kept), self.granularity.steps);
                let mut out = Labelled {
                    index: i,
                    id: t.id.clone(),
                    labels: BTreeMap::new(),
                    by: BTreeMap::new(),
                };
                for (c, (cols, formulas)) in self.categories.iter().zip(&plans) {
                    if c.strategies.is_empty() {
                        continue;
                    }
                    let rows = collapse(&project(&coarse, cols));
                    let (s, by) = classify(c, formulas, &rows, self.distance);
                    out.labels.insert(c.id.clone(), c.strategies[s].id.clone());
                    out.by.insert(c.id.clone(), by.into());
                }
                Ok(out)
            })
            .collect()
    }

    /// English of a formula with this model's propositions (for re-rendering).
    pub fn english_of(&self, category: &Category, f: &Formula) -> String {
        let d = Descriptions(
            category
                .propositions
                .iter()
                .map(|p| (p.name.clone(), p.description.clone()))
                .collect(),
        );
        english(f, &d)
    }
}
