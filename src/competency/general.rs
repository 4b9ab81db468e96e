//! Building a general competency model (report §4.6) from trajectories:
//! [`build`] runs the strategy pipeline ([`crate::strategy::build`]) on the real
//! trajectories, computes the geometric condition features of every scenario
//! ([`crate::conditions::FeatureMatrix::from_scenes`]) and fits depth-limited CART
//! trees ([`crate::conditions::Tree::fit`]):
//!
//! - one per strategy category (label: the strategy, performance: success) —
//!   "If C then the agent follows strategy S in 72% of episodes … and succeeds …";
//! - one per performance measure (success, then each outcome metric), over all
//!   trajectories (strategy "any");
//! - one per measure and strategy, over the trajectories of that strategy
//!   ("successful and unsuccessful versions of a strategy").
//!
//! **Honest estimation** (as in honest causal trees, Athey & Imbens 2016). With
//! [`GeneralConfig::honest`] (the default) the trajectories are split at random
//! (seeded by [`GeneralConfig::seed`]) into two halves, real and imagined ones
//! separately: the **grow** half fits every tree and decides which nodes are
//! stated; the **estimation** half, never seen by the tree, gives every number a
//! statement reports (rate or mean, interval, `n`, imagined share, the most
//! frequent strategy's share). A leaf selected because its grow-half value
//! differs from its parent's is therefore not biased by that selection (the
//! winner's curse of estimating on the data that chose the split). Without it
//! (`honest: false`) both halves are all the trajectories, as before.
//!
//! **Stated leaves.** A node becomes a [`GeneralStatement`] when, on the grow
//! half, it has at least `min_n` trajectories and either is the root (the
//! unconditional statement of the tree) or its parent's value (mean performance,
//! or the parent's share of the node's most frequent strategy) lies outside the
//! node's 95% interval — the split changed what can be said; and it has at least
//! `min_n` estimation trajectories.
//!
//! **Imagined data.** Imagined trajectories (world-model forecasts from sampled
//! scenarios, with the ensemble member of each) join the real ones in the
//! performance trees over all trajectories; they carry no recorded events, so they
//! are not strategy-labelled and the strategy and per-strategy trees use real
//! trajectories only (their statements have `imagined_share` 0). Each statement
//! reports the imagined share of its support.
//!
//! **Intervals.** A statement's `[lo, hi]` is a 95 % interval for the true rate
//! (or mean) of the agent in the statement's region (with the strategy, for a
//! per-strategy statement), not for the rate of a future finite sample: a fresh
//! sample of `m` trajectories has its own sampling noise on top (see [`check`],
//! which reports both). Sampling part, from the estimation half: Wilson for
//! rates, normal (1.96 s/√n) for metric means. The epistemic part: among the node's imagined trajectories,
//! the mean per ensemble member (members with at least 5), and `σ_e`, the standard
//! deviation of those member means; the imagined share `w` scales it (the
//! imagined data weigh `w` in the node's mean), and each side of the interval is
//! widened to `sqrt(h² + (1.96·w·σ_e)²)` where `h` is that side's sampling
//! half-width (rates clamped to [0, 1]). This covers disagreement between
//! ensemble members, not a bias shared by all of them.

pub mod cli;

use std::collections::BTreeMap;
use std::time::Instant;

use serde_json::{Value, json};

use super::CompetencyError;
use super::model::{
    BuildSettings, Clause, ClauseOp, CompetencyModel, DataSummary, FORMAT_VERSION, FeatureSpace,
    GeneralStatement, ModelTree, ParentRef, PerformanceStat, StrategyRef, TreeKind, WorldModelRef,
    statement_id,
};
use crate::app::{Application, Trajectory};
use crate::conditions::{
    Criterion, FeatureConfig, FeatureMatrix, Performance, Target, Tree, TreeParams, dataset,
    format_quantity, wilson,
};
use crate::strategy::{self, StrategyModel};

/// The trajectories of one strategy (category id, strategy), or all (`None`).
type StrategyGroup = Option<(String, strategy::Strategy)>;

/// Smallest number of a member's imagined samples in a node for its mean to count.
const MIN_MEMBER_SAMPLES: usize = 5;

/// Options of [`build`].
#[derive(Clone, Debug)]
pub struct GeneralConfig {
    /// Maximum tree depth (1–6).
    pub max_depth: usize,
    /// Minimum trajectories per tree leaf.
    pub min_leaf: usize,
    /// Smallest support of a stated node.
    pub min_n: usize,
    /// Seed recorded with the model (imagined scenarios and forecasts).
    pub seed: u64,
    /// The strategy pipeline's options (`None`: no strategy statements).
    pub strategy: Option<strategy::BuildConfig>,
    /// Fit the per-strategy performance trees.
    pub per_strategy: bool,
    /// Honest estimation: grow on one half, estimate on the other (module docs).
    pub honest: bool,
    /// A strategy model to use instead of running the pipeline (its classifier
    /// labels the trajectories; `strategy` is then ignored).
    pub strategy_model: Option<StrategyModel>,
}

impl Default for GeneralConfig {
    fn default() -> Self {
        GeneralConfig {
            max_depth: 3,
            min_leaf: 20,
            min_n: 30,
            seed: 0,
            strategy: Some(strategy::BuildConfig::default()),
            per_strategy: true,
            honest: true,
            strategy_model: None,
        }
    }
}

impl GeneralConfig {
    /// Checks the options; errors name the field.
    pub fn validate(&self) -> Result<(), CompetencyError> {
        if !(1..=6).contains(&self.max_depth) {
            return Err(CompetencyError::field("max_depth", "must be in 1..=6"));
        }
        if self.min_leaf == 0 {
            return Err(CompetencyError::field("min_leaf", "must be at least 1"));
        }
        if self.min_n == 0 {
            return Err(CompetencyError::field("min_n", "must be at least 1"));
        }
        Ok(())
    }
}

/// Imagined trajectories: forecasts of a world model from sampled scenarios.
#[derive(Clone, Debug)]
pub struct Imagined {
    /// One trajectory per forecast sample (states, tasks, actions, outcome; no events).
    pub trajectories: Vec<Trajectory>,
    /// Ensemble member of each.
    pub members: Vec<usize>,
    /// The world model.
    pub world_model: WorldModelRef,
    /// Scenarios sampled.
    pub scenarios: usize,
}

/// What a build starts from.
pub struct BuildInput<'a> {
    /// The application.
    pub app: &'a dyn Application,
    /// Id of the model (statement ids derive from it).
    pub id: &'a str,
    /// Creation time (RFC 3339).
    pub created_at: String,
    /// Real trajectories.
    pub real: &'a [Trajectory],
    /// Imagined trajectories, if any.
    pub imagined: Option<&'a Imagined>,
}

/// Callbacks of a running build.
pub struct BuildHooks<'a> {
    /// Told every statement as soon as it is produced (store it, publish it).
    pub statement: &'a mut dyn FnMut(&GeneralStatement) -> Result<(), CompetencyError>,
    /// Progress in [0, 1] with a message.
    pub progress: &'a mut dyn FnMut(f64, &str),
    /// Checked between trees; a cancelled build stops with `cancelled`.
    pub cancelled: &'a dyn Fn() -> bool,
}

/// One performance measure over all rows.
struct Measure {
    name: String,
    unit: String,
    binary: bool,
    values: Vec<f64>,
}

/// Statistics of one node's rows.
#[derive(Clone, Debug)]
struct Stats {
    n: usize,
    imagined: usize,
    mean: f64,
    s_lo: f64,
    s_hi: f64,
    epi_sd: f64,
    lo: f64,
    hi: f64,
}

fn stats(
    values: &[f64],
    rows: &[usize],
    binary: bool,
    member: &dyn Fn(usize) -> Option<usize>,
) -> Stats {
    let n = rows.len();
    if n == 0 {
        return Stats {
            n,
            imagined: 0,
            mean: f64::NAN,
            s_lo: f64::NAN,
            s_hi: f64::NAN,
            epi_sd: 0.0,
            lo: f64::NAN,
            hi: f64::NAN,
        };
    }
    let mean = rows.iter().map(|&r| values[r]).sum::<f64>() / n as f64;
    let (s_lo, s_hi) = if binary {
        wilson(mean, n)
    } else if n == 1 {
        (mean, mean)
    } else {
        let var = rows
            .iter()
            .map(|&r| (values[r] - mean).powi(2))
            .sum::<f64>()
            / (n - 1) as f64;
        let h = 1.96 * (var / n as f64).sqrt();
        (mean - h, mean + h)
    };
    let mut by_member: BTreeMap<usize, (f64, usize)> = BTreeMap::new();
    let mut imagined = 0;
    for &r in rows {
        if let Some(e) = member(r) {
            imagined += 1;
            let slot = by_member.entry(e).or_insert((0.0, 0));
            slot.0 += values[r];
            slot.1 += 1;
        }
    }
    let means: Vec<f64> = by_member
        .values()
        .filter(|(_, c)| *c >= MIN_MEMBER_SAMPLES)
        .map(|(s, c)| s / *c as f64)
        .collect();
    let epi_sd = if means.len() >= 2 {
        let m = means.iter().sum::<f64>() / means.len() as f64;
        (means.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (means.len() - 1) as f64).sqrt()
    } else {
        0.0
    };
    let w = imagined as f64 / n as f64;
    let e = 1.96 * w * epi_sd;
    let mut lo = mean - ((mean - s_lo).powi(2) + e * e).sqrt();
    let mut hi = mean + ((s_hi - mean).powi(2) + e * e).sqrt();
    if binary {
        lo = lo.max(0.0);
        hi = hi.min(1.0);
    }
    Stats {
        n,
        imagined,
        mean,
        s_lo,
        s_hi,
        epi_sd,
        lo,
        hi,
    }
}

/// Rows of every node of a fitted tree (by node id), from the leaf of each row.
fn node_rows(tree: &Tree, m: &FeatureMatrix, rows: &[usize]) -> Vec<Vec<usize>> {
    let mut parent = vec![None; tree.nodes.len()];
    for n in &tree.nodes {
        if let Some(s) = &n.split {
            parent[s.left] = Some(n.id);
            parent[s.right] = Some(n.id);
        }
    }
    let mut out = vec![Vec::new(); tree.nodes.len()];
    for &r in rows {
        let mut at = Some(tree.leaf_of_sample(m, r));
        while let Some(i) = at {
            out[i].push(r);
            at = parent[i];
        }
    }
    out
}

/// The honest split: `true` for the rows of the estimation half. Real rows
/// `0..n_real` and imagined rows `n_real..n` are each shuffled (seeded) and
/// halved, so both halves hold the same share of imagined data.
fn estimation_half(n_real: usize, n: usize, seed: u64) -> Vec<bool> {
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x686f_6e65_7374);
    let mut est = vec![false; n];
    for range in [0..n_real, n_real..n] {
        let mut idx: Vec<usize> = range.collect();
        idx.shuffle(&mut rng);
        for &i in &idx[idx.len() / 2..] {
            est[i] = true;
        }
    }
    est
}

/// Splits `rows` into (grow, estimation) rows: both `rows` when `est` is `None`.
fn halves(rows: &[usize], est: Option<&[bool]>) -> (Vec<usize>, Vec<usize>) {
    match est {
        None => (rows.to_vec(), rows.to_vec()),
        Some(e) => rows.iter().partition(|&&r| !e[r]),
    }
}

fn parents(tree: &Tree) -> Vec<Option<usize>> {
    let mut parent = vec![None; tree.nodes.len()];
    for n in &tree.nodes {
        if let Some(s) = &n.split {
            parent[s.left] = Some(n.id);
            parent[s.right] = Some(n.id);
        }
    }
    parent
}

/// The clauses of node `leaf`'s path (each bound its own clause).
fn clauses(tree: &Tree, leaf: usize) -> Vec<Clause> {
    let mut out = Vec::new();
    for c in tree.path_conditions(leaf) {
        if let Some(is) = c.is {
            out.push(Clause {
                feature: c.name.clone(),
                op: ClauseOp::Eq,
                value: if is { 1.0 } else { 0.0 },
                text: c.text.clone(),
            });
            continue;
        }
        if let Some(l) = c.lower {
            out.push(Clause {
                feature: c.name.clone(),
                op: ClauseOp::Ge,
                value: l,
                text: format!("{} >= {}", c.name, format_quantity(l, &c.unit)),
            });
        }
        if let Some(u) = c.upper {
            out.push(Clause {
                feature: c.name.clone(),
                op: ClauseOp::Lt,
                value: u,
                text: format!("{} < {}", c.name, format_quantity(u, &c.unit)),
            });
        }
    }
    out
}

fn pct(p: f64) -> String {
    format!("{}%", (p * 100.0).round() as i64)
}

/// "succeeds 81% of the time (95% CI 77–85%" / "final distance averages 3 cm (95% CI 2–4 cm".
fn performance_phrase(p: &PerformanceStat) -> String {
    if p.metric == "success" {
        format!(
            "succeeds {} of the time (95% CI {}–{}",
            pct(p.mean),
            pct(p.lo),
            pct(p.hi)
        )
    } else if p.binary {
        format!(
            "has {} in {} of episodes (95% CI {}–{}",
            p.metric.replace('_', " "),
            pct(p.mean),
            pct(p.lo),
            pct(p.hi)
        )
    } else {
        let q = |v: f64| format_quantity(v, &p.unit);
        format!(
            "has a mean {} of {} (95% CI {}–{}",
            p.metric.replace('_', " "),
            q(p.mean),
            q(p.lo),
            q(p.hi)
        )
    }
}

fn support(n: usize, imagined_share: f64) -> String {
    if imagined_share > 0.0 {
        format!("n={n}, {} imagined", pct(imagined_share))
    } else {
        format!("n={n}")
    }
}

fn condition_text(condition: &[Clause]) -> Option<String> {
    (!condition.is_empty()).then(|| {
        condition
            .iter()
            .map(|c| c.text.as_str())
            .collect::<Vec<_>>()
            .join(" and ")
    })
}

fn perf_stat(name: &str, unit: &str, binary: bool, s: &Stats) -> PerformanceStat {
    PerformanceStat {
        metric: name.into(),
        unit: unit.into(),
        binary,
        mean: s.mean,
        lo: s.lo,
        hi: s.hi,
        sampling_lo: s.s_lo,
        sampling_hi: s.s_hi,
        epistemic_sd: s.epi_sd,
    }
}

/// Collects statements in order, handing each to the hook as it is made.
struct Emitter<'h, 'a> {
    model_id: String,
    out: Vec<GeneralStatement>,
    hooks: &'h mut BuildHooks<'a>,
}

impl Emitter<'_, '_> {
    #[allow(clippy::too_many_arguments)]
    fn emit(
        &mut self,
        tree: &str,
        leaf: usize,
        text: String,
        condition: Vec<Clause>,
        strategy: Option<StrategyRef>,
        performance: PerformanceStat,
        s: &Stats,
        parent: Option<ParentRef>,
    ) -> Result<(), CompetencyError> {
        let index = self.out.len();
        let st = GeneralStatement {
            id: statement_id(&self.model_id, index),
            index,
            tree: tree.into(),
            leaf,
            text,
            condition,
            strategy,
            performance,
            n: s.n,
            imagined_share: if s.n == 0 {
                0.0
            } else {
                s.imagined as f64 / s.n as f64
            },
            parent,
        };
        (self.hooks.statement)(&st)?;
        self.out.push(st);
        Ok(())
    }
}

fn cancelled_err() -> CompetencyError {
    CompetencyError::field("build", "cancelled")
}

/// Builds a competency model (see the module docs). Blocking and CPU-heavy.
pub fn build(
    input: BuildInput<'_>,
    cfg: &GeneralConfig,
    hooks: &mut BuildHooks<'_>,
) -> Result<CompetencyModel, CompetencyError> {
    cfg.validate()?;
    let t_all = Instant::now();
    let app = input.app;
    let app_id = app.spec().app.clone();
    let real = input.real;
    let imagined = input.imagined;
    let n_real = real.len();
    let n_imag = imagined.map_or(0, |i| i.trajectories.len());
    if n_real + n_imag < cfg.min_n.max(2 * cfg.min_leaf) {
        return Err(CompetencyError::field(
            "episodes",
            format!(
                "{} trajectories are too few (at least {} are needed for min_n {} and min_leaf {})",
                n_real + n_imag,
                cfg.min_n.max(2 * cfg.min_leaf),
                cfg.min_n,
                cfg.min_leaf
            ),
        ));
    }
    if let Some(i) = imagined
        && i.members.len() != i.trajectories.len()
    {
        return Err(CompetencyError::field(
            "imagined",
            "one ensemble member per imagined trajectory is needed",
        ));
    }
    let all: Vec<&Trajectory> = real
        .iter()
        .chain(imagined.into_iter().flat_map(|i| i.trajectories.iter()))
        .collect();
    for (i, t) in all.iter().enumerate() {
        if t.app != app_id || t.scenario.app != app_id {
            return Err(CompetencyError::field(
                format!("episodes[{i}].app"),
                format!("is `{}`, expected `{app_id}`", t.app),
            ));
        }
    }
    let member = |r: usize| -> Option<usize> {
        r.checked_sub(n_real)
            .and_then(|k| imagined.and_then(|i| i.members.get(k).copied()))
    };
    let mut seconds = BTreeMap::new();
    let mut notes = Vec::new();

    // 1. Strategies (real trajectories only).
    (hooks.progress)(0.02, "strategy pipeline");
    let t0 = Instant::now();
    let strategy_model: Option<StrategyModel> = match &cfg.strategy {
        _ if cfg.strategy_model.is_some() => {
            let sm = cfg
                .strategy_model
                .clone()
                .filter(|sm| sm.categories.iter().any(|c| !c.strategies.is_empty()));
            if sm.is_none() {
                notes.push("the given strategy model has no varying category".into());
            }
            sm
        }
        None => {
            notes.push("strategy pipeline not requested: no strategy statements".into());
            None
        }
        Some(_) if app.abstract_features().is_empty() => {
            notes.push(format!(
                "`{app_id}` proposes no abstract features: no strategy statements"
            ));
            None
        }
        Some(bc) => match strategy::build(app, real, bc) {
            Ok(sm) if sm.categories.iter().any(|c| !c.strategies.is_empty()) => Some(sm),
            Ok(_) => {
                notes.push("the strategy pipeline found no varying category".into());
                None
            }
            Err(e) => {
                // Not fatal: the model still states performance over all trajectories.
                notes.push(format!(
                    "strategy pipeline failed, no strategy statements: {e}"
                ));
                None
            }
        },
    };
    seconds.insert("strategies".to_string(), t0.elapsed().as_secs_f64());
    if (hooks.cancelled)() {
        return Err(cancelled_err());
    }
    // Labels of the real rows: category id -> strategy id per row, by the
    // model's classifier (formula, else nearest medoid) — the labels a checker
    // gets for fresh trajectories, rather than the pipeline's cluster labels.
    let mut labels: BTreeMap<String, Vec<Option<String>>> = BTreeMap::new();
    if let Some(sm) = &strategy_model {
        let labelled = sm
            .label(app, real)
            .map_err(|e| CompetencyError::field("episodes", e.to_string()))?;
        for c in sm.categories.iter().filter(|c| !c.strategies.is_empty()) {
            let mut col = vec![None; n_real];
            for l in &labelled {
                if l.index < n_real {
                    col[l.index] = l.labels.get(&c.id).cloned();
                }
            }
            labels.insert(c.id.clone(), col);
        }
    }
    let est_mask = cfg
        .honest
        .then(|| estimation_half(n_real, all.len(), cfg.seed));
    let est_mask = est_mask.as_deref();

    // 2. Condition features of every scenario.
    (hooks.progress)(0.15, "condition features");
    let t1 = Instant::now();
    let lines: Vec<Value> = all
        .iter()
        .map(|t| json!({ "scenario": t.scenario, "outcome": t.outcome }))
        .collect();
    let scenes = dataset::scenes(Some(app), &lines).map_err(|e| rename_cond(e, "episodes"))?;
    let fcfg = FeatureConfig::default();
    let (m, _) =
        FeatureMatrix::from_scenes(&scenes, &fcfg).map_err(|e| rename_cond(e, "episodes"))?;
    if m.n_features() == 0 {
        return Err(CompetencyError::field(
            "episodes",
            "every condition feature is constant: nothing to split on",
        ));
    }
    let mut features = FeatureSpace {
        config: fcfg,
        layout: FeatureSpace::reference_scenes(&scenes),
        names: Vec::new(),
    };
    drop(scenes);
    seconds.insert("features".to_string(), t1.elapsed().as_secs_f64());

    // 3. Performance measures.
    let mut measures = vec![Measure {
        name: "success".into(),
        unit: String::new(),
        binary: true,
        values: all
            .iter()
            .map(|t| f64::from(u8::from(t.outcome.success)))
            .collect(),
    }];
    for om in app
        .outcome_metrics()
        .into_iter()
        .filter(|o| o.name != "success")
    {
        let vals: Option<Vec<f64>> = all
            .iter()
            .map(|t| {
                t.outcome
                    .metrics
                    .get(&om.name)
                    .copied()
                    .filter(|v| v.is_finite())
            })
            .collect();
        match vals {
            Some(values) => measures.push(Measure {
                name: om.name,
                unit: om.unit,
                binary: om.binary,
                values,
            }),
            None => notes.push(format!(
                "metric `{}` is missing (or not finite) in some trajectories: no statements about it",
                om.name
            )),
        }
    }

    let params = TreeParams {
        criterion: Criterion::Gini,
        max_depth: cfg.max_depth,
        max_leaves: None,
        min_samples_leaf: cfg.min_leaf,
        ..TreeParams::default()
    };
    let reg_params = TreeParams {
        criterion: Criterion::Mse,
        ..params.clone()
    };
    let mut trees: Vec<ModelTree> = Vec::new();
    let mut em = Emitter {
        model_id: input.id.to_string(),
        out: Vec::new(),
        hooks,
    };
    let t2 = Instant::now();
    let all_rows: Vec<usize> = (0..all.len()).collect();
    let real_rows: Vec<usize> = (0..n_real).collect();
    let success = &measures[0];
    let perf_of = |ms: &Measure| Performance {
        name: ms.name.clone(),
        unit: ms.unit.clone(),
        binary: ms.binary,
        values: ms.values.clone(),
    };
    let n_cats = labels.len();
    let n_strategy_trees: usize = strategy_model.as_ref().map_or(0, |sm| {
        sm.categories
            .iter()
            .map(|c| c.strategies.len())
            .sum::<usize>()
    });
    let total_trees = (n_cats + measures.len() * (1 + n_strategy_trees)).max(1) as f64;
    let mut done_trees = 0usize;

    // 4a. One tree per strategy category (real rows with a label).
    if let Some(sm) = &strategy_model {
        for c in sm.categories.iter().filter(|c| !c.strategies.is_empty()) {
            if (em.hooks.cancelled)() {
                return Err(cancelled_err());
            }
            done_trees += 1;
            (em.hooks.progress)(
                0.2 + 0.78 * done_trees as f64 / total_trees,
                &format!("strategy tree of category {}", c.id),
            );
            let col = &labels[&c.id];
            let names: Vec<String> = c.strategies.iter().map(|s| s.id.clone()).collect();
            let rows: Vec<usize> = real_rows
                .iter()
                .copied()
                .filter(|&r| col[r].is_some())
                .collect();
            let (grow, est) = halves(&rows, est_mask);
            if grow.len() < 2 * cfg.min_leaf || est.len() < cfg.min_n {
                continue;
            }
            let y: Vec<u32> = (0..all.len())
                .map(|r| {
                    col.get(r)
                        .and_then(|l| l.as_ref())
                        .and_then(|l| names.iter().position(|n| n == l))
                        .unwrap_or(0) as u32
                })
                .collect();
            let target = Target::Classes {
                label: c.id.clone(),
                names: names.clone(),
                y: y.clone(),
            };
            let tree = Tree::fit(&m, &grow, &target, Some(&perf_of(success)), &params)
                .map_err(|e| rename_cond(e, "episodes"))?;
            let id = format!("strategy:{}", c.id);
            let node_g = node_rows(&tree, &m, &grow);
            let node_r = node_rows(&tree, &m, &est);
            let parent = parents(&tree);
            let mut stated: Vec<usize> = vec![0];
            stated.extend(tree.leaves().into_iter().filter(|&l| l != 0));
            for node in stated {
                let ng = &node_g[node];
                let nr = &node_r[node];
                if ng.len() < cfg.min_n || nr.len() < cfg.min_n {
                    continue;
                }
                // The node's most frequent strategy (grow half) and its share.
                let mut counts = vec![0usize; names.len()];
                for &r in ng {
                    counts[y[r] as usize] += 1;
                }
                let k = counts
                    .iter()
                    .enumerate()
                    .max_by_key(|(i, c)| (**c, usize::MAX - i))
                    .map_or(0, |(i, _)| i);
                let ind: Vec<f64> = y
                    .iter()
                    .map(|&v| f64::from(u8::from(v as usize == k)))
                    .collect();
                let share = stats(&ind, nr, true, &|_| None);
                let parent_ref = match parent[node] {
                    Some(p) => {
                        // Selection on the grow half only.
                        let g = stats(&ind, ng, true, &|_| None);
                        let pg = stats(&ind, &node_g[p], true, &|_| None);
                        if pg.mean >= g.lo && pg.mean <= g.hi {
                            continue;
                        }
                        let ps = stats(&ind, &node_r[p], true, &|_| None);
                        Some(ParentRef {
                            node: p,
                            mean: ps.mean,
                            n: ps.n,
                        })
                    }
                    None => None,
                };
                let succ = stats(&success.values, nr, true, &|_| None);
                let strat = &c.strategies[k];
                let condition = clauses(&tree, node);
                let perf = perf_stat("success", "", true, &succ);
                let head = match condition_text(&condition) {
                    Some(cond) => format!("If {cond} then"),
                    None => "In any scenario".into(),
                };
                let text = format!(
                    "{head} the agent follows strategy {} (\"{}\") in {} of episodes (95% CI {}–{}, n={}) and {}, n={})",
                    strat.id,
                    strat.english,
                    pct(share.mean),
                    pct(share.lo),
                    pct(share.hi),
                    share.n,
                    performance_phrase(&perf),
                    succ.n
                );
                em.emit(
                    &id,
                    node,
                    text,
                    condition,
                    Some(StrategyRef {
                        category: c.id.clone(),
                        strategy: strat.id.clone(),
                        english: strat.english.clone(),
                        share: Some(share.mean),
                        lo: Some(share.lo),
                        hi: Some(share.hi),
                    }),
                    perf,
                    &share,
                    parent_ref,
                )?;
            }
            trees.push(ModelTree {
                id,
                kind: TreeKind::Strategy,
                category: Some(c.id.clone()),
                strategy: None,
                metric: "success".into(),
                n: grow.len(),
                tree,
            });
        }
    }

    // 4b. One tree per measure over all trajectories, then per strategy.
    let mut groups: Vec<(StrategyGroup, Vec<usize>)> = vec![(None, all_rows.clone())];
    if cfg.per_strategy
        && let Some(sm) = &strategy_model
    {
        for c in sm.categories.iter().filter(|c| !c.strategies.is_empty()) {
            let col = &labels[&c.id];
            for s in &c.strategies {
                let rows: Vec<usize> = real_rows
                    .iter()
                    .copied()
                    .filter(|&r| col[r].as_deref() == Some(s.id.as_str()))
                    .collect();
                groups.push((Some((c.id.clone(), s.clone())), rows));
            }
        }
    }
    for (group, rows) in &groups {
        for ms in &measures {
            if (em.hooks.cancelled)() {
                return Err(cancelled_err());
            }
            done_trees += 1;
            let id = match group {
                None => ms.name.clone(),
                Some((_, s)) => format!("{}|{}", ms.name, s.id),
            };
            (em.hooks.progress)(
                0.2 + 0.78 * done_trees as f64 / total_trees,
                &format!("tree {id}"),
            );
            let (grow, est) = halves(rows, est_mask);
            if grow.len() < (2 * cfg.min_leaf).max(cfg.min_n) || est.len() < cfg.min_n {
                continue;
            }
            let (target, p) = if ms.name == "success" {
                (
                    Target::Classes {
                        label: "success".into(),
                        names: vec!["failure".into(), "success".into()],
                        y: ms.values.iter().map(|&v| u32::from(v >= 0.5)).collect(),
                    },
                    &params,
                )
            } else {
                (
                    Target::Values {
                        label: ms.name.clone(),
                        unit: ms.unit.clone(),
                        y: ms.values.clone(),
                    },
                    &reg_params,
                )
            };
            let tree = Tree::fit(&m, &grow, &target, Some(&perf_of(ms)), p)
                .map_err(|e| rename_cond(e, "episodes"))?;
            let node_g = node_rows(&tree, &m, &grow);
            let node_r = node_rows(&tree, &m, &est);
            let parent = parents(&tree);
            let mut stated: Vec<usize> = vec![0];
            stated.extend(tree.leaves().into_iter().filter(|&l| l != 0));
            for node in stated {
                let ng = &node_g[node];
                let nr = &node_r[node];
                if ng.len() < cfg.min_n || nr.len() < cfg.min_n {
                    continue;
                }
                let s = stats(&ms.values, nr, ms.binary, &member);
                let parent_ref = match parent[node] {
                    Some(pn) => {
                        // Selection on the grow half only.
                        let g = stats(&ms.values, ng, ms.binary, &member);
                        let pg = stats(&ms.values, &node_g[pn], ms.binary, &member);
                        if pg.mean >= g.lo && pg.mean <= g.hi {
                            continue;
                        }
                        let ps = stats(&ms.values, &node_r[pn], ms.binary, &member);
                        Some(ParentRef {
                            node: pn,
                            mean: ps.mean,
                            n: ps.n,
                        })
                    }
                    None => None,
                };
                let condition = clauses(&tree, node);
                let perf = perf_stat(&ms.name, &ms.unit, ms.binary, &s);
                let share = if s.n == 0 {
                    0.0
                } else {
                    s.imagined as f64 / s.n as f64
                };
                let tail = format!("{}, {})", performance_phrase(&perf), support(s.n, share));
                let (text, strategy) = match group {
                    None => (
                        match condition_text(&condition) {
                            Some(cond) => format!("If {cond} then the agent {tail}"),
                            None => format!("In any scenario the agent {tail}"),
                        },
                        None,
                    ),
                    Some((cat, st)) => {
                        let when =
                            format!("the agent follows strategy {} (\"{}\")", st.id, st.english);
                        (
                            match condition_text(&condition) {
                                Some(cond) => format!("If {cond} and {when} then it {tail}"),
                                None => format!("If {when} then it {tail}"),
                            },
                            Some(StrategyRef {
                                category: cat.clone(),
                                strategy: st.id.clone(),
                                english: st.english.clone(),
                                share: None,
                                lo: None,
                                hi: None,
                            }),
                        )
                    }
                };
                em.emit(&id, node, text, condition, strategy, perf, &s, parent_ref)?;
            }
            trees.push(ModelTree {
                id,
                kind: TreeKind::Performance,
                category: group.as_ref().map(|(c, _)| c.clone()),
                strategy: group.as_ref().map(|(_, s)| s.id.clone()),
                metric: ms.name.clone(),
                n: grow.len(),
                tree,
            });
        }
    }
    seconds.insert("trees".to_string(), t2.elapsed().as_secs_f64());
    // The features the trees split on (the document stays small: not all generated ones).
    let mut used: Vec<String> = trees
        .iter()
        .flat_map(|t| {
            t.tree
                .nodes
                .iter()
                .filter_map(|n| n.split.as_ref().map(|s| s.name.clone()))
        })
        .collect();
    used.sort();
    used.dedup();
    features.names = used;
    seconds.insert("total".to_string(), t_all.elapsed().as_secs_f64());
    let statements = std::mem::take(&mut em.out);
    (em.hooks.progress)(1.0, &format!("{} statements", statements.len()));
    if statements.is_empty() {
        notes.push(format!(
            "no statement: {} trajectories were too few for every tree (a tree needs a grow part of at least max(2 × min_leaf, min_n) = {} and an estimation part of at least min_n = {}; {})",
            n_real + n_imag,
            (2 * cfg.min_leaf).max(cfg.min_n),
            cfg.min_n,
            if cfg.honest {
                "honest estimation gives each half of the data — more trajectories, smaller min_leaf/min_n, or honest: false"
            } else {
                "more trajectories, or smaller min_leaf/min_n"
            }
        ));
    }
    if imagined.is_some() {
        notes.push(
            "imagined trajectories carry no events: they are not strategy-labelled and join only the performance trees over all trajectories"
                .into(),
        );
    }
    Ok(CompetencyModel {
        format: FORMAT_VERSION,
        id: input.id.to_string(),
        app: app_id,
        created_at: input.created_at,
        world_model: imagined.map(|i| i.world_model.clone()),
        strategy_model,
        features,
        trees,
        statements,
        data: DataSummary {
            real: n_real,
            imagined: n_imag,
            imagined_scenarios: imagined.map_or(0, |i| i.scenarios),
        },
        settings: BuildSettings {
            max_depth: cfg.max_depth,
            min_leaf: cfg.min_leaf,
            min_n: cfg.min_n,
            seed: cfg.seed,
            rule: if cfg.honest {
                format!(
                    "honest: trajectories split at random (seed {}) into a grow half (fits the trees, chooses the stated nodes) and an estimation half (every reported value, interval and n); a node is stated when on the grow half it has at least {} trajectories and is the root, or is a leaf whose parent's value (mean performance, or the parent's share of the node's most frequent strategy) lies outside the node's 95% interval, and it has at least {} estimation trajectories",
                    cfg.seed, cfg.min_n, cfg.min_n
                )
            } else {
                format!(
                    "not honest (one sample grows, selects and estimates): a tree node is stated when it has at least {} trajectories and is the root, or is a leaf whose parent's value (mean performance, or the parent's share of the leaf's strategy) lies outside the leaf's 95% interval",
                    cfg.min_n
                )
            },
            interval: "a 95% interval for the true rate (mean) in the statement's region, not for a finite fresh sample's rate: Wilson (rates) or normal (means) over the node's estimation trajectories; each side widened to sqrt(h^2 + (1.96 w s_e)^2), w the imagined share, s_e the standard deviation across ensemble members (with >= 5 samples in the node) of their imagined samples' mean".into(),
        },
        seconds,
        notes,
    })
}

fn rename_cond(e: crate::conditions::ConditionsError, field: &str) -> CompetencyError {
    match e {
        crate::conditions::ConditionsError::InvalidField { field: f, message } => {
            CompetencyError::field(f, message)
        }
        crate::conditions::ConditionsError::Io(m) => CompetencyError::field(field, m),
    }
}

/// One statement checked against held-out trajectories.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CheckedStatement {
    /// Statement id.
    pub id: String,
    /// What was compared: `performance` or `strategy_share`.
    pub what: String,
    /// The statement's interval.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
    /// The statement's value.
    pub stated: f64,
    /// Held-out trajectories satisfying the condition (and the strategy).
    pub n: usize,
    /// The observed value among them.
    pub observed: f64,
    /// Whether the statement's interval contains it.
    pub inside: bool,
    /// Whether it lies within the statement's interval widened by the held-out
    /// sample's own sampling half-width (`sqrt(h² + h_obs²)` on each side).
    pub inside_two_sample: bool,
    /// The chance that a fresh sample of `n` lands inside `[lo, hi]` if the true
    /// value were the stated one (normal approximation; the sd of a fresh mean is
    /// `sqrt(p(1−p)/n)` at the stated rate, or the held-out sample's `s/√n`):
    /// what the plain check can give at best for this statement.
    pub p_inside_if_exact: f64,
}

/// The held-out check of a model: how often statements' intervals contain the
/// rates observed in fresh trajectories.
#[derive(Clone, Debug, serde::Serialize)]
pub struct HeldOutCheck {
    /// Held-out trajectories.
    pub trajectories: usize,
    /// Smallest statement support considered (the model's `min_n`) and the
    /// smallest held-out match count for a statement to be checked.
    pub min_n: usize,
    /// Statements with support ≥ `min_n`.
    pub statements: usize,
    /// Checks made (a strategy statement gives two: share and performance).
    pub checked: usize,
    /// Checks skipped because fewer than `min_n` held-out trajectories matched.
    pub skipped: usize,
    /// Fraction of checks whose observed value lies in the statement's interval.
    pub coverage: f64,
    /// Fraction within the two-sample interval (see [`CheckedStatement`]).
    pub coverage_two_sample: f64,
    /// Mean of [`CheckedStatement::p_inside_if_exact`]: the plain coverage
    /// expected if every stated value were the true one — the held-out sample's
    /// own noise alone keeps the plain check below 95%.
    pub coverage_expected_if_exact: f64,
    /// The same coverages per kind of check: `performance` (success rates and
    /// metric means, one per statement) and `strategy_share` (how often the
    /// statement's strategy is followed, per strategy statement).
    pub by_kind: std::collections::BTreeMap<String, KindCoverage>,
    /// Each check.
    pub details: Vec<CheckedStatement>,
}

/// Coverage of one kind of check ([`HeldOutCheck::by_kind`]).
#[derive(Clone, Debug, serde::Serialize)]
pub struct KindCoverage {
    /// Checks of this kind.
    pub checked: usize,
    /// Observed value inside the stated interval.
    pub inside: usize,
    /// `inside / checked`.
    pub coverage: f64,
    /// Fraction inside the two-sample interval.
    pub coverage_two_sample: f64,
}

/// Checks `model`'s statements against held-out real trajectories (fresh seeds):
/// per statement with `n ≥ min_n`, the held-out trajectories satisfying its
/// condition (and, for per-strategy statements, labelled with its strategy by the
/// model's classifier); with at least `min_n` of them, is the observed rate (or
/// mean, or strategy share) inside the stated interval?
pub fn check(
    model: &CompetencyModel,
    app: &dyn Application,
    held_out: &[Trajectory],
) -> Result<HeldOutCheck, CompetencyError> {
    let min_n = model.settings.min_n;
    let lines: Vec<Value> = held_out
        .iter()
        .map(|t| json!({ "scenario": t.scenario }))
        .collect();
    let scenes = dataset::scenes(Some(app), &lines).map_err(|e| rename_cond(e, "episodes"))?;
    let (names, rows) = model.features.values_many(&scenes)?;
    let labels = match &model.strategy_model {
        Some(sm) if model.statements.iter().any(|s| s.strategy.is_some()) => Some(
            sm.label(app, held_out)
                .map_err(|e| CompetencyError::field("episodes", e.to_string()))?,
        ),
        _ => None,
    };
    let value = |t: &Trajectory, metric: &str| -> Option<f64> {
        if metric == "success" {
            Some(f64::from(u8::from(t.outcome.success)))
        } else {
            t.outcome.metrics.get(metric).copied()
        }
    };
    let mut details = Vec::new();
    let mut skipped = 0;
    let mut considered = 0;
    for st in model.statements.iter().filter(|s| s.n >= min_n) {
        considered += 1;
        let mut idx = Vec::new();
        for (i, row) in rows.iter().enumerate() {
            let lookup = |name: &str| names.iter().position(|n| n == name).map(|k| row[k]);
            if st.holds(&lookup)? {
                idx.push(i);
            }
        }
        // Per-strategy performance statements hold for trajectories of their strategy.
        if let (Some(sr), None) = (&st.strategy, st.strategy.as_ref().and_then(|s| s.share)) {
            let Some(l) = &labels else { continue };
            idx.retain(|&i| l[i].labels.get(&sr.category) == Some(&sr.strategy));
        }
        let mut push = |what: &str, stated: f64, lo: f64, hi: f64, vals: Vec<f64>, binary: bool| {
            let n = vals.len();
            if n < min_n {
                skipped += 1;
                return;
            }
            let obs = vals.iter().sum::<f64>() / n as f64;
            let h_obs = if binary {
                1.96 * (obs * (1.0 - obs) / n as f64).sqrt()
            } else {
                let var =
                    vals.iter().map(|v| (v - obs).powi(2)).sum::<f64>() / (n - 1).max(1) as f64;
                1.96 * (var / n as f64).sqrt()
            };
            let sd_fresh = if binary {
                (stated * (1.0 - stated) / n as f64).sqrt()
            } else {
                h_obs / 1.96
            };
            let p_inside_if_exact = if sd_fresh > 0.0 {
                crate::competency::stats::normal_cdf((hi - stated) / sd_fresh)
                    - crate::competency::stats::normal_cdf((lo - stated) / sd_fresh)
            } else {
                1.0
            };
            let lo2 = stated - ((stated - lo).powi(2) + h_obs * h_obs).sqrt();
            let hi2 = stated + ((hi - stated).powi(2) + h_obs * h_obs).sqrt();
            details.push(CheckedStatement {
                id: st.id.clone(),
                what: what.into(),
                lo,
                hi,
                stated,
                n,
                observed: obs,
                inside: obs >= lo && obs <= hi,
                inside_two_sample: obs >= lo2 && obs <= hi2,
                p_inside_if_exact,
            });
        };
        if let (Some(sr), Some(share), Some(l)) = (
            &st.strategy,
            st.strategy.as_ref().and_then(|s| s.share),
            &labels,
        ) {
            let vals: Vec<f64> = idx
                .iter()
                .map(|&i| {
                    f64::from(u8::from(
                        l[i].labels.get(&sr.category) == Some(&sr.strategy),
                    ))
                })
                .collect();
            push(
                "strategy_share",
                share,
                sr.lo.unwrap_or(share),
                sr.hi.unwrap_or(share),
                vals,
                true,
            );
        }
        let p = &st.performance;
        let vals: Vec<f64> = idx
            .iter()
            .filter_map(|&i| value(&held_out[i], &p.metric))
            .collect();
        push("performance", p.mean, p.lo, p.hi, vals, p.binary);
    }
    let checked = details.len();
    let frac = |f: &dyn Fn(&CheckedStatement) -> bool| {
        if checked == 0 {
            f64::NAN
        } else {
            details.iter().filter(|d| f(d)).count() as f64 / checked as f64
        }
    };
    let mut by_kind = std::collections::BTreeMap::new();
    for d in &details {
        let e = by_kind
            .entry(d.what.clone())
            .or_insert((0usize, 0usize, 0usize));
        e.0 += 1;
        e.1 += usize::from(d.inside);
        e.2 += usize::from(d.inside_two_sample);
    }
    let by_kind = by_kind
        .into_iter()
        .map(|(k, (n, i, t))| {
            let c = KindCoverage {
                checked: n,
                inside: i,
                coverage: i as f64 / n as f64,
                coverage_two_sample: t as f64 / n as f64,
            };
            (k, c)
        })
        .collect();
    Ok(HeldOutCheck {
        by_kind,
        trajectories: held_out.len(),
        min_n,
        statements: considered,
        checked,
        skipped,
        coverage: frac(&|d| d.inside),
        coverage_two_sample: frac(&|d| d.inside_two_sample),
        coverage_expected_if_exact: if checked == 0 {
            f64::NAN
        } else {
            details.iter().map(|d| d.p_inside_if_exact).sum::<f64>() / checked as f64
        },
        details,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Planted example: success is a fair coin and `time_to_goal` a N(5, 1) draw,
    /// both independent of the scenario, so every region's true rate is 0.5 and
    /// true mean 5. A tree still splits (on noise); a leaf stated because its
    /// value differs from its parent's is, when estimated on the same data,
    /// biased away from the parent — its interval misses the truth. Returns the
    /// share of stated non-root intervals containing the true value.
    fn coverage_of_truth(honest: bool) -> (usize, f64) {
        let app = crate::app::toy::LinearGaussian::new();
        let (mut inside, mut total) = (0usize, 0usize);
        for seed in 0..8u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(100 + seed);
            let real: Vec<Trajectory> = (0..1200)
                .map(|_| {
                    let scenario = app
                        .sample_scenario(&mut rng, &Default::default(), false)
                        .unwrap();
                    let success = rng.random::<f64>() < 0.5;
                    let z: f64 =
                        rand_distr::Distribution::sample(&rand_distr::StandardNormal, &mut rng);
                    Trajectory {
                        id: None,
                        app: crate::app::toy::TOY_APP.into(),
                        scenario,
                        policy: "agent".into(),
                        states: vec![vec![0.0, 0.0]],
                        tasks: vec![vec![0.0]],
                        actions: vec![],
                        rewards: vec![],
                        events: vec![],
                        outcome: crate::traj::Outcome {
                            success,
                            steps: 1,
                            terminated: true,
                            truncated: false,
                            reason: "test".into(),
                            metrics: [("time_to_goal".to_string(), 5.0 + z)].into(),
                        },
                    }
                })
                .collect();
            let cfg = GeneralConfig {
                max_depth: 4,
                min_leaf: 20,
                min_n: 30,
                seed,
                strategy: None,
                honest,
                ..GeneralConfig::default()
            };
            let mut hooks = BuildHooks {
                statement: &mut |_| Ok(()),
                progress: &mut |_, _| {},
                cancelled: &|| false,
            };
            let model = build(
                BuildInput {
                    app: &app,
                    id: "m",
                    created_at: String::new(),
                    real: &real,
                    imagined: None,
                },
                &cfg,
                &mut hooks,
            )
            .unwrap();
            for st in model.statements.iter().filter(|s| s.parent.is_some()) {
                let truth = if st.performance.metric == "success" {
                    0.5
                } else {
                    5.0
                };
                total += 1;
                if st.performance.lo <= truth && truth <= st.performance.hi {
                    inside += 1;
                }
                if honest {
                    assert!(
                        st.n >= 30 && st.n <= 600,
                        "estimation half only: n = {}",
                        st.n
                    );
                }
            }
        }
        (total, inside as f64 / total.max(1) as f64)
    }

    #[test]
    fn honest_intervals_cover_the_truth_where_the_biased_ones_do_not() {
        let (n_biased, biased) = coverage_of_truth(false);
        let (n_honest, honest) = coverage_of_truth(true);
        eprintln!("biased {biased:.3} of {n_biased}, honest {honest:.3} of {n_honest}");
        assert!(n_biased >= 10 && n_honest >= 5, "{n_biased} {n_honest}");
        // Selected for differing from the parent and estimated on the same data:
        // most intervals miss the true value.
        assert!(biased < 0.6, "biased coverage {biased}");
        // Estimated on the other half: the 95% intervals hold.
        assert!(honest >= 0.85, "honest coverage {honest}");
    }

    #[test]
    fn the_honest_split_halves_real_and_imagined_rows_separately() {
        let e = estimation_half(101, 141, 3);
        assert_eq!(e[..101].iter().filter(|&&x| x).count(), 51);
        assert_eq!(e[101..].iter().filter(|&&x| x).count(), 20);
        assert_eq!(e, estimation_half(101, 141, 3));
        assert_ne!(e, estimation_half(101, 141, 4));
        let (g, s) = halves(&[0, 5, 7, 120], Some(&e));
        assert_eq!(g.len() + s.len(), 4);
        assert!(g.iter().all(|&r| !e[r]) && s.iter().all(|&r| e[r]));
    }
}
