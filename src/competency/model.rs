//! General competency models (report §4.6): the versioned, stored description of
//! an agent's competency in an application — the world model used for imagined
//! data, the strategy model, the condition features, the decision trees and the
//! **general statements** "If [condition] then [strategy] with [performance]".
//!
//! Start from [`CompetencyModel`] (the stored document, also the export/import
//! document) and [`GeneralStatement`]; [`CompetencyModel::matching`] returns the
//! statements whose condition holds for a new scenario (features computed from
//! `app.scene(scenario)` with the build's feature layout, see [`FeatureSpace`]).
//! [`super::general`] builds a model from trajectories.

use serde::{Deserialize, Serialize};

use super::CompetencyError;
use crate::app::{Application, Scenario, Scene};
use crate::conditions::{FeatureConfig, FeatureMatrix, Tree, dataset};
use crate::strategy::StrategyModel;

/// Version of the document layout written by this code (checked on import).
pub const FORMAT_VERSION: u32 = 1;

/// The world model whose forecasts gave the imagined trajectories of a build.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct WorldModelRef {
    /// `stochastic` or `deterministic` (the served artefact, `pwm-<variant>`).
    pub variant: String,
    /// The served model's version string (its metadata `version`).
    pub version: String,
}

/// How a condition clause compares a feature.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub enum ClauseOp {
    /// `feature >= value` (a missing value, NaN, satisfies it: trees send NaN right).
    #[serde(rename = ">=")]
    Ge,
    /// `feature < value` (NaN does not satisfy it).
    #[serde(rename = "<")]
    Lt,
    /// A binary feature equals `value` (1 true, 0 false).
    #[serde(rename = "==")]
    Eq,
}

/// One clause of a statement's condition (the conjunction of its clauses).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Clause {
    /// Feature name, as generated from the scene (`Distance(ball, wall 1)`).
    pub feature: String,
    /// Comparison.
    pub op: ClauseOp,
    /// Threshold in the feature's unit (SI: metres, degrees …), or 0/1.
    pub value: f64,
    /// The clause in words (`Distance(ball, wall 1) < 5 cm`).
    pub text: String,
}

impl Clause {
    /// Whether the clause holds for feature value `x` (binary features as 0/1).
    pub fn holds(&self, x: f64) -> bool {
        match self.op {
            ClauseOp::Lt => x < self.value,
            // NaN goes right in the trees, i.e. to the `>=` side.
            ClauseOp::Ge => x.is_nan() || x >= self.value,
            ClauseOp::Eq => (x >= 0.5) == (self.value >= 0.5),
        }
    }
}

/// The strategy a statement names.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StrategyRef {
    /// Category id (`c1`).
    pub category: String,
    /// Strategy id (`c1.s2`).
    pub strategy: String,
    /// The strategy's formula in English.
    pub english: String,
    /// Strategy-category statements: the share of the leaf's trajectories that
    /// follow the strategy (null for statements about a strategy's performance).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub share: Option<f64>,
    /// Lower end of the share's 95 % interval (Wilson, widened as the performance).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lo: Option<f64>,
    /// Upper end.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hi: Option<f64>,
}

/// The performance a statement states: a success rate or a metric's mean, with a
/// 95 % interval that covers sampling and the world model's epistemic uncertainty.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct PerformanceStat {
    /// `success` or an outcome metric name.
    pub metric: String,
    /// Unit of the metric (empty for rates).
    #[serde(default)]
    pub unit: String,
    /// A rate of a 0/1 measure.
    #[serde(default)]
    pub binary: bool,
    /// Mean (the rate for binary measures).
    pub mean: f64,
    /// Lower end of the (widened) 95 % interval.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
    /// Lower end of the sampling-only interval (Wilson / normal).
    #[serde(default)]
    pub sampling_lo: f64,
    /// Upper end of the sampling-only interval.
    #[serde(default)]
    pub sampling_hi: f64,
    /// Standard deviation across ensemble members of the mean of the leaf's
    /// imagined samples (0 without imagined data); see [`super::general`].
    #[serde(default)]
    pub epistemic_sd: f64,
}

/// The node above a stated leaf, for the "differs from its parent" rule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ParentRef {
    /// Parent node id in the tree.
    pub node: usize,
    /// The parent's mean performance (strategy share for strategy trees).
    pub mean: f64,
    /// Samples in the parent.
    pub n: usize,
}

/// One general statement: "If [condition] then [strategy] with [performance]".
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct GeneralStatement {
    /// Store id (`{model id}.s{index}`).
    pub id: String,
    /// Position in the model's statement list.
    pub index: usize,
    /// Id of the tree it comes from (see [`ModelTree::id`]).
    pub tree: String,
    /// Node id of the stated leaf (0: the root, the unconditional statement).
    pub leaf: usize,
    /// The sentence.
    pub text: String,
    /// The condition, a conjunction (empty: any scenario).
    pub condition: Vec<Clause>,
    /// The strategy, or null for "any strategy".
    pub strategy: Option<StrategyRef>,
    /// The performance.
    pub performance: PerformanceStat,
    /// Support: trajectories (real + imagined) in the leaf.
    pub n: usize,
    /// Share of `n` that is imagined (world-model forecasts).
    pub imagined_share: f64,
    /// The parent node (null for a root statement).
    #[serde(default)]
    pub parent: Option<ParentRef>,
}

impl GeneralStatement {
    /// Whether the condition holds for named feature values (`value(name)`:
    /// `None` when the feature cannot be computed for the scenario).
    pub fn holds(&self, value: &dyn Fn(&str) -> Option<f64>) -> Result<bool, CompetencyError> {
        for c in &self.condition {
            let x = value(&c.feature).ok_or_else(|| {
                CompetencyError::field(
                    "scenario",
                    format!(
                        "feature `{}` of statement {} cannot be computed for this scenario's scene",
                        c.feature, self.id
                    ),
                )
            })?;
            if !c.holds(x) {
                return Ok(false);
            }
        }
        Ok(true)
    }
}

/// What a tree predicts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum TreeKind {
    /// Label: the strategy of one category (leaves: the likely strategy).
    Strategy,
    /// Label: a performance measure (success or a metric).
    Performance,
}

/// One fitted tree of the model.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ModelTree {
    /// Id: `strategy:c1`, `success`, `final_distance`, `success|c1.s2` ….
    pub id: String,
    /// What it predicts.
    pub kind: TreeKind,
    /// Strategy trees: the category; performance trees of one strategy: its category.
    pub category: Option<String>,
    /// Performance trees of one strategy ("successful and unsuccessful versions").
    pub strategy: Option<String>,
    /// The performance measure summarised (and, for performance trees, predicted).
    pub metric: String,
    /// Trajectories it was fitted on.
    pub n: usize,
    /// The tree (the conditions module's CART).
    #[schema(value_type = Object)]
    pub tree: Tree,
}

/// The condition features of a model: how to compute, for a new scenario, the
/// same named features the build used.
///
/// `layout` holds a few build scenes chosen so that normalising them together with
/// a new scene (`conditions::normalise_layouts`, needed when scenes have different
/// element sets, e.g. a varying number of buildings) gives the build's layout:
/// the first scene, each scene that removes an element or observable from the
/// common set, and per variable role the scene with the most members.
#[derive(Clone, Debug, Default, Serialize, Deserialize, utoipa::ToSchema)]
pub struct FeatureSpace {
    /// Feature generation settings of the build.
    #[schema(value_type = Object)]
    pub config: FeatureConfig,
    /// Reference scenes fixing the layout.
    #[schema(value_type = Vec<Object>)]
    pub layout: Vec<Scene>,
    /// Names of the features the trees split on.
    pub names: Vec<String>,
}

impl FeatureSpace {
    /// The reference scenes of `scenes` (see the type docs).
    pub fn reference_scenes(scenes: &[Scene]) -> Vec<Scene> {
        let Some(first) = scenes.first() else {
            return Vec::new();
        };
        let key = |s: &Scene| -> Vec<(String, String)> {
            s.elements
                .iter()
                .map(|e| (e.name.clone(), geom_tag(&e.geom)))
                .chain(s.observables.iter().map(|o| (o.name.clone(), "obs".into())))
                .collect()
        };
        let mut out = vec![first.clone()];
        let mut common = key(first);
        for s in &scenes[1..] {
            let k = key(s);
            let before = common.len();
            common.retain(|e| k.contains(e));
            if common.len() < before {
                out.push(s.clone());
            }
        }
        // Per variable role (carried by an element not common to all scenes),
        // the scene with the most members.
        let mut roles: Vec<String> = Vec::new();
        for s in scenes {
            for e in &s.elements {
                let t = (e.name.clone(), geom_tag(&e.geom));
                if common.contains(&t) {
                    continue;
                }
                for r in &e.roles {
                    if !roles.contains(r) {
                        roles.push(r.clone());
                    }
                }
            }
        }
        for r in roles {
            let count = |s: &Scene| s.elements.iter().filter(|e| e.roles.contains(&r)).count();
            if let Some(best) = scenes.iter().max_by_key(|s| count(s))
                && !out.iter().any(|o| o == best)
            {
                out.push(best.clone());
            }
        }
        out
    }

    /// The named feature values of one scene in this space (a name the scene's
    /// layout cannot give is absent).
    pub fn values(&self, scene: &Scene) -> Result<Vec<(String, f64)>, CompetencyError> {
        let (names, rows) = self.values_many(std::slice::from_ref(scene))?;
        let row = rows.into_iter().next().unwrap_or_default();
        Ok(names.into_iter().zip(row).collect())
    }

    /// Feature names and, per scene, the values (in name order) of many scenes at once.
    pub fn values_many(
        &self,
        scenes: &[Scene],
    ) -> Result<(Vec<String>, Vec<Vec<f64>>), CompetencyError> {
        let mut all = self.layout.clone();
        let k = all.len();
        all.extend_from_slice(scenes);
        let cfg = FeatureConfig {
            dedup: false,
            ..self.config.clone()
        };
        let (m, _) = FeatureMatrix::from_scenes(&all, &cfg)
            .map_err(|e| CompetencyError::field("scenario", e.to_string()))?;
        let names = m.features.iter().map(|f| f.name.clone()).collect();
        let rows = (k..m.n_samples)
            .map(|s| (0..m.n_features()).map(|f| m.value(f, s)).collect())
            .collect();
        Ok((names, rows))
    }
}

/// The kind of a geometry (what layouts compare).
fn geom_tag(g: &crate::app::Geom) -> String {
    use crate::app::Geom;
    match g {
        Geom::Point { .. } => "point",
        Geom::Segment { .. } => "segment",
        Geom::Circle { .. } => "circle",
        Geom::Box { .. } => "box",
        Geom::Vector { .. } => "vector",
        Geom::Plane { .. } => "plane",
        Geom::Sphere { .. } => "sphere",
    }
    .to_string()
}

/// Counts of the data a model was built from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct DataSummary {
    /// Real trajectories (stored or given).
    pub real: usize,
    /// Imagined trajectories (world-model forecasts from sampled scenarios).
    pub imagined: usize,
    /// Scenarios sampled for the imagined trajectories.
    pub imagined_scenarios: usize,
}

/// The build settings recorded in a model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct BuildSettings {
    /// Maximum tree depth.
    pub max_depth: usize,
    /// Minimum samples per tree leaf.
    pub min_leaf: usize,
    /// Smallest support of a stated leaf.
    pub min_n: usize,
    /// Seed of the imagined-scenario sampling and of the forecasts.
    pub seed: u64,
    /// Which leaves are stated, in words.
    pub rule: String,
    /// How intervals are widened with the ensemble's disagreement, in words.
    pub interval: String,
}

/// A general competency model: the stored document (`competency_models.data`) and
/// the export/import document.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CompetencyModel {
    /// Layout version of this document ([`FORMAT_VERSION`]).
    pub format: u32,
    /// Model id (the build job's id for models built on this server).
    pub id: String,
    /// Application id.
    pub app: String,
    /// Creation time (RFC 3339).
    pub created_at: String,
    /// The world model of the imagined trajectories (null: real data only).
    pub world_model: Option<WorldModelRef>,
    /// The strategy model (null when the strategy pipeline found no categories
    /// or was not run).
    #[schema(value_type = Option<Object>)]
    pub strategy_model: Option<StrategyModel>,
    /// The condition features.
    pub features: FeatureSpace,
    /// The trees.
    pub trees: Vec<ModelTree>,
    /// The general statements.
    pub statements: Vec<GeneralStatement>,
    /// What the model was built from.
    pub data: DataSummary,
    /// How it was built.
    pub settings: BuildSettings,
    /// Seconds per build stage and `total`.
    #[serde(default)]
    pub seconds: std::collections::BTreeMap<String, f64>,
    /// What the build simplifies or could not do, in words.
    #[serde(default)]
    pub notes: Vec<String>,
}

impl CompetencyModel {
    /// The named feature values of a scenario of `app` in the model's feature space
    /// (the scene plus the scenario's observable parameters, as in the build).
    pub fn scenario_features(
        &self,
        app: &dyn Application,
        scenario: &Scenario,
    ) -> Result<Vec<(String, f64)>, CompetencyError> {
        if app.spec().app != self.app {
            return Err(CompetencyError::field(
                "app",
                format!("the model is for `{}`, not `{}`", self.app, app.spec().app),
            ));
        }
        if scenario.app != self.app {
            return Err(CompetencyError::field(
                "scenario.app",
                format!("is `{}`, expected `{}`", scenario.app, self.app),
            ));
        }
        app.validate_scenario(scenario)?;
        let line = serde_json::json!({ "scenario": scenario });
        let scene = dataset::scenes(Some(app), std::slice::from_ref(&line))
            .map_err(|e| CompetencyError::field("scenario", e.to_string()))?
            .pop()
            .unwrap_or_default();
        self.features.values(&scene)
    }

    /// The statements whose condition holds for `scenario` (condition features
    /// computed from `app.scene(scenario)` with the build's feature layout), in
    /// model order.
    pub fn matching(
        &self,
        app: &dyn Application,
        scenario: &Scenario,
    ) -> Result<Vec<&GeneralStatement>, CompetencyError> {
        let values = self.scenario_features(app, scenario)?;
        // a map, not a scan: a model has hundreds of features and a thousand
        // statements of a few splits each (a V&V report matches every trajectory)
        let mut map: std::collections::HashMap<&str, f64> = Default::default();
        for (n, v) in &values {
            map.entry(n.as_str()).or_insert(*v); // the first of a name, as a scan finds
        }
        let lookup = |name: &str| map.get(name).copied();
        let mut out = Vec::new();
        for s in &self.statements {
            if s.holds(&lookup)? {
                out.push(s);
            }
        }
        Ok(out)
    }

    /// Statements of one strategy category (`c1`) or strategy (`c1.s2`); errors
    /// name `strategy` when the id is unknown to the model.
    pub fn check_strategy_id(&self, id: &str) -> Result<(), CompetencyError> {
        if id == "any" {
            return Ok(());
        }
        let known = self.strategy_model.as_ref().is_some_and(|sm| {
            sm.categories
                .iter()
                .any(|c| c.id == id || c.strategies.iter().any(|s| s.id == id))
        });
        if known {
            Ok(())
        } else {
            Err(CompetencyError::field(
                "strategy",
                format!("`{id}` is not a strategy category or strategy of this model"),
            ))
        }
    }

    /// Checks an imported document: format, ids, statement links, trees.
    pub fn validate(&self) -> Result<(), CompetencyError> {
        if self.format != FORMAT_VERSION {
            return Err(CompetencyError::field(
                "format",
                format!("is {}, this server reads {FORMAT_VERSION}", self.format),
            ));
        }
        if self.id.trim().is_empty() || self.id.len() > 100 || self.id.contains('/') {
            return Err(CompetencyError::field(
                "id",
                "must be 1–100 characters without `/`",
            ));
        }
        if let Some(sm) = &self.strategy_model
            && sm.app != self.app
        {
            return Err(CompetencyError::field(
                "strategy_model.app",
                format!("is `{}`, expected `{}`", sm.app, self.app),
            ));
        }
        for (i, s) in self.statements.iter().enumerate() {
            let at = |f: &str| format!("statements[{i}].{f}");
            if s.index != i {
                return Err(CompetencyError::field(at("index"), format!("must be {i}")));
            }
            if s.id != statement_id(&self.id, i) {
                return Err(CompetencyError::field(
                    at("id"),
                    format!("must be `{}`", statement_id(&self.id, i)),
                ));
            }
            if !self.trees.iter().any(|t| t.id == s.tree) {
                return Err(CompetencyError::field(
                    at("tree"),
                    format!("`{}` is not a tree of the model", s.tree),
                ));
            }
            if let Some(st) = &s.strategy {
                self.check_strategy_id(&st.strategy)
                    .map_err(|e| rename(e, &at("strategy.strategy")))?;
            }
            let p = &s.performance;
            if !(p.mean.is_finite() && p.lo.is_finite() && p.hi.is_finite()) || p.lo > p.hi {
                return Err(CompetencyError::field(
                    at("performance"),
                    "mean, lo and hi must be finite with lo <= hi",
                ));
            }
            if !(0.0..=1.0).contains(&s.imagined_share) {
                return Err(CompetencyError::field(
                    at("imagined_share"),
                    "must be in [0, 1]",
                ));
            }
            for (j, c) in s.condition.iter().enumerate() {
                if !c.value.is_finite() {
                    return Err(CompetencyError::field(
                        format!("statements[{i}].condition[{j}].value"),
                        "must be finite",
                    ));
                }
            }
        }
        Ok(())
    }

    /// The same model under another id (statement ids follow).
    pub fn with_id(mut self, id: &str) -> Self {
        self.id = id.to_string();
        for s in &mut self.statements {
            s.id = statement_id(id, s.index);
        }
        self
    }
}

fn rename(e: CompetencyError, field: &str) -> CompetencyError {
    match e {
        CompetencyError::InvalidField { message, .. } => CompetencyError::field(field, message),
        other => other,
    }
}

/// The store id of statement `index` of model `model_id`.
pub fn statement_id(model_id: &str, index: usize) -> String {
    format!("{model_id}.s{index}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::toy::LinearGaussian;

    fn scenario(p0: f64, goal: f64) -> Scenario {
        Scenario {
            app: "lingauss".into(),
            seed: 1,
            stochastic: false,
            params: [("p0", p0), ("v0", 0.0), ("goal", goal), ("noise_std", 0.05)]
                .into_iter()
                .map(|(k, v)| (k.to_string(), v))
                .collect(),
            hidden: vec!["noise_std".into()],
        }
    }

    fn statement(model: &str, index: usize, condition: Vec<Clause>) -> GeneralStatement {
        GeneralStatement {
            id: statement_id(model, index),
            index,
            tree: "success".into(),
            leaf: index,
            text: format!("statement {index}"),
            condition,
            strategy: None,
            performance: PerformanceStat {
                metric: "success".into(),
                unit: String::new(),
                binary: true,
                mean: 0.5,
                lo: 0.4,
                hi: 0.6,
                sampling_lo: 0.4,
                sampling_hi: 0.6,
                epistemic_sd: 0.0,
            },
            n: 40,
            imagined_share: 0.0,
            parent: None,
        }
    }

    fn model(statements: Vec<GeneralStatement>) -> CompetencyModel {
        let app = LinearGaussian::new();
        let lines: Vec<_> = [scenario(-0.5, 0.2), scenario(0.7, -0.1)]
            .iter()
            .map(|s| serde_json::json!({ "scenario": s }))
            .collect();
        let scenes = dataset::scenes(Some(&app), &lines).unwrap();
        CompetencyModel {
            format: FORMAT_VERSION,
            id: "m".into(),
            app: "lingauss".into(),
            created_at: "2026-12-18T00:00:00Z".into(),
            world_model: None,
            strategy_model: None,
            features: FeatureSpace {
                config: FeatureConfig::default(),
                layout: FeatureSpace::reference_scenes(&scenes),
                names: vec!["p0".into(), "goal".into()],
            },
            trees: Vec::new(),
            statements,
            data: DataSummary::default(),
            settings: BuildSettings {
                max_depth: 2,
                min_leaf: 5,
                min_n: 30,
                seed: 0,
                rule: String::new(),
                interval: String::new(),
            },
            seconds: Default::default(),
            notes: Vec::new(),
        }
    }

    fn clause(feature: &str, op: ClauseOp, value: f64) -> Clause {
        Clause {
            feature: feature.into(),
            op,
            value,
            text: String::new(),
        }
    }

    #[test]
    fn matching_evaluates_conditions_on_the_scenarios_scene_features() {
        let m = model(vec![
            statement("m", 0, vec![]),
            statement("m", 1, vec![clause("p0", ClauseOp::Lt, 0.0)]),
            statement(
                "m",
                2,
                vec![
                    clause("p0", ClauseOp::Ge, 0.0),
                    clause("goal", ClauseOp::Lt, 0.5),
                ],
            ),
        ]);
        let app = LinearGaussian::new();
        let ids = |s: &Scenario| -> Vec<usize> {
            m.matching(&app, s)
                .unwrap()
                .into_iter()
                .map(|s| s.index)
                .collect()
        };
        assert_eq!(ids(&scenario(-0.3, 0.9)), vec![0, 1]);
        assert_eq!(ids(&scenario(0.3, 0.1)), vec![0, 2]);
        assert_eq!(ids(&scenario(0.3, 0.9)), vec![0]);
        // A feature the scene cannot give names the scenario; another app's scenario is refused.
        let bad = model(vec![statement(
            "m",
            0,
            vec![clause("nope", ClauseOp::Lt, 1.0)],
        )]);
        let err = bad.matching(&app, &scenario(0.0, 0.0)).unwrap_err();
        assert!(err.to_string().contains("nope"), "{err}");
        let mut other = scenario(0.0, 0.0);
        other.app = "pusher".into();
        assert!(m.matching(&app, &other).is_err());
    }

    #[test]
    fn validate_rejects_broken_documents_and_with_id_renames_statements() {
        let m = model(vec![statement("m", 0, vec![])]);
        // The statement names a tree the model does not have.
        let err = m.validate().unwrap_err().to_string();
        assert!(err.contains("statements[0].tree"), "{err}");
        let mut m2 = m.clone();
        m2.format = 99;
        assert!(m2.validate().unwrap_err().to_string().contains("format"));
        let renamed = m.with_id("other");
        assert_eq!(renamed.statements[0].id, "other.s0");
    }
}
