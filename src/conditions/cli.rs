//! Command-line entry points of `conditions`: `alpaca conditions features`,
//! `alpaca conditions tree` and `alpaca bench trees`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use serde_json::json;

use super::dataset::{self, AnalysisOptions};
use super::{
    Comparisons, Criterion, FeatureConfig, FeatureMatrix, HiddenConfig, MatrixFormat,
    SyntheticSpec, Tree, TreeParams, planted_matrix, tree_svg, write_matrix,
};

/// `alpaca conditions …`
#[derive(Debug, clap::Args)]
pub struct ConditionsArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: ConditionsCmd,
}

/// Subcommands of `alpaca conditions`.
#[derive(Debug, clap::Subcommand)]
pub enum ConditionsCmd {
    /// Compute the experience-feature matrix of episodes (CSV, binary or .npy).
    Features(FeaturesArgs),
    /// Fit a decision tree and print its JSON (tree, statements, held-out score).
    Tree(TreeArgs),
}

/// Which distance comparisons to generate (CLI form of [`Comparisons`]).
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum ComparisonsArg {
    /// None.
    None,
    /// Pairs of distances sharing an element.
    Anchored,
    /// All pairs.
    All,
}

impl From<ComparisonsArg> for Comparisons {
    fn from(c: ComparisonsArg) -> Self {
        match c {
            ComparisonsArg::None => Comparisons::None,
            ComparisonsArg::Anchored => Comparisons::Anchored,
            ComparisonsArg::All => Comparisons::All,
        }
    }
}

/// Options shared by both subcommands: where the episodes come from.
#[derive(Debug, clap::Args)]
pub struct InputArgs {
    /// Application id (builds each scenario's scene); optional when every line carries a `scene`.
    #[arg(long)]
    pub app: Option<String>,
    /// JSON-lines file of trajectories (`alpaca simulate … --out FILE.jsonl`).
    #[arg(long, value_name = "FILE.jsonl")]
    pub episodes: PathBuf,
    /// Distance comparisons to generate as binary features.
    #[arg(long, value_enum, default_value = "anchored")]
    pub comparisons: ComparisonsArg,
    /// Keep constant and duplicated features.
    #[arg(long)]
    pub no_dedup: bool,
    /// Learn this many hidden experience features (§4.5.2) from the trajectories'
    /// states and actions and add them as `Hidden 1` … (0: none).
    #[arg(long, default_value_t = 0)]
    pub hidden: usize,
    /// Scenario parameters to treat as hidden (comma-separated, e.g.
    /// `payload,temperature`): removed from the observable features, and state
    /// dimensions of the same name removed from the hidden-feature world model.
    #[arg(long, value_delimiter = ',', value_name = "PARAM,…")]
    pub hide: Vec<String>,
    /// Ridge strength of the per-trajectory world-model corrections (hidden features).
    #[arg(long, default_value_t = 0.05)]
    pub hidden_ridge: f64,
    /// Let the per-trajectory corrections include the state columns, not only the
    /// response to actions and the drift.
    #[arg(long)]
    pub hidden_correct_states: bool,
}

/// Episodes (with any `--hide` applied), their scenes, and the feature options.
type Loaded = (
    Vec<serde_json::Value>,
    Vec<crate::app::Scene>,
    FeatureConfig,
    Option<HiddenConfig>,
);

impl InputArgs {
    fn load(&self) -> anyhow::Result<Loaded> {
        let app = self.app.as_deref().map(crate::app::get).transpose()?;
        let mut lines = dataset::read_episodes(&self.episodes)?;
        dataset::hide_params(&mut lines, &self.hide)?;
        let scenes = dataset::scenes(app.as_deref(), &lines)?;
        let cfg = FeatureConfig {
            comparisons: self.comparisons.into(),
            dedup: !self.no_dedup,
            ..FeatureConfig::default()
        };
        let hidden = if self.hidden > 0 {
            let h = HiddenConfig {
                components: self.hidden,
                ridge: self.hidden_ridge,
                correct_states: self.hidden_correct_states,
                unobserved: app
                    .as_deref()
                    .map(|a| dataset::unobserved_dims(a, &self.hide))
                    .unwrap_or_default(),
                ..HiddenConfig::default()
            };
            h.validate()?;
            Some(h)
        } else {
            None
        };
        Ok((lines, scenes, cfg, hidden))
    }
}

/// `alpaca conditions features`
#[derive(Debug, clap::Args)]
pub struct FeaturesArgs {
    /// Input episodes.
    #[command(flatten)]
    pub input: InputArgs,
    /// Output file (`.csv`, `.npy`, anything else: the compact binary form).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Output format (overrides the extension).
    #[arg(long, value_enum)]
    pub format: Option<MatrixFormat>,
}

/// Criterion names on the command line.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum CriterionArg {
    /// Gini impurity.
    Gini,
    /// Entropy.
    Entropy,
}

/// `alpaca conditions tree`
#[derive(Debug, clap::Args)]
pub struct TreeArgs {
    /// Input episodes.
    #[command(flatten)]
    pub input: InputArgs,
    /// Label: `success`, an outcome metric, or a dotted JSON field (`outcome.reason`).
    #[arg(long)]
    pub label: String,
    /// Treat a numeric label as classes.
    #[arg(long)]
    pub classify: bool,
    /// Performance measure summarised per leaf (`success` or a metric); `none` for none.
    #[arg(long, default_value = "success")]
    pub performance: String,
    /// Maximum depth.
    #[arg(long, default_value_t = 3)]
    pub max_depth: usize,
    /// Minimum training samples per leaf.
    #[arg(long, default_value_t = 20)]
    pub min_leaf: usize,
    /// Maximum number of leaves.
    #[arg(long)]
    pub max_leaves: Option<usize>,
    /// Split criterion for class labels (continuous labels use squared error).
    #[arg(long, value_enum, default_value = "gini")]
    pub criterion: CriterionArg,
    /// Held-out fraction for the accuracy.
    #[arg(long, default_value_t = 0.25)]
    pub test_fraction: f64,
    /// Seed of the train/test split.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also write the tree as SVG.
    #[arg(long, value_name = "FILE")]
    pub svg: Option<PathBuf>,
}

/// Runs `alpaca conditions …`.
pub fn run_conditions(args: ConditionsArgs) -> anyhow::Result<()> {
    match args.command {
        ConditionsCmd::Features(a) => run_features(a),
        ConditionsCmd::Tree(a) => run_tree(a),
    }
}

fn run_features(a: FeaturesArgs) -> anyhow::Result<()> {
    let (lines, scenes, cfg, hidden) = a.input.load()?;
    let (m, hidden, secs) = dataset::feature_matrix(&scenes, &lines, &cfg, hidden.as_ref())?;
    let format = a.format.unwrap_or_else(|| MatrixFormat::from_path(&a.out));
    write_matrix(&m, &a.out, format).with_context(|| format!("writing {}", a.out.display()))?;
    let summary = dataset::FeatureSummary::of(&m, secs);
    println!(
        "{}",
        serde_json::to_string_pretty(&json!({
            "samples": m.n_samples,
            "features": summary,
            "out": a.out.display().to_string(),
            "format": format,
            "hidden": hidden,
        }))?
    );
    Ok(())
}

fn run_tree(a: TreeArgs) -> anyhow::Result<()> {
    let (lines, scenes, cfg, hidden) = a.input.load()?;
    let performance = (a.performance != "none").then(|| a.performance.clone());
    let opts = AnalysisOptions {
        label: a.label.clone(),
        classify: a.classify,
        performance,
        params: TreeParams {
            criterion: match a.criterion {
                CriterionArg::Gini => Criterion::Gini,
                CriterionArg::Entropy => Criterion::Entropy,
            },
            max_depth: a.max_depth,
            max_leaves: a.max_leaves,
            min_samples_leaf: a.min_leaf,
            ..TreeParams::default()
        },
        features: cfg,
        test_fraction: a.test_fraction,
        seed: a.seed,
        hidden,
    };
    let analysis = dataset::analyse(&scenes, &lines, &opts)?;
    if let Some(path) = &a.svg {
        std::fs::write(path, tree_svg(&analysis.tree))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    println!("{}", serde_json::to_string_pretty(&analysis)?);
    Ok(())
}

/// `alpaca bench trees`: fits our tree on a synthetic wide matrix with a planted
/// rule and prints time and held-out accuracy as JSON (`scripts/bench_trees.sh`
/// runs scikit-learn on the same matrix next to it).
#[derive(Debug, clap::Args)]
pub struct BenchTreesArgs {
    /// Samples (rows).
    #[arg(long, default_value_t = 4000)]
    pub samples: usize,
    /// Features (columns).
    #[arg(long, default_value_t = 40000)]
    pub features: usize,
    /// Fraction of binary features (the Pusher's matrix is mostly distance comparisons).
    #[arg(long, default_value_t = 0.95)]
    pub binary_fraction: f64,
    /// Fraction of flipped labels.
    #[arg(long, default_value_t = 0.05)]
    pub noise: f64,
    /// Maximum depth (omit for unlimited, like scikit-learn's default).
    #[arg(long)]
    pub max_depth: Option<usize>,
    /// Minimum samples per leaf.
    #[arg(long, default_value_t = 1)]
    pub min_leaf: usize,
    /// Held-out fraction.
    #[arg(long, default_value_t = 0.25)]
    pub test_fraction: f64,
    /// Seed of the matrix and the split.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Rayon threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Also write the matrix, labels and split as .npy files into this directory.
    #[arg(long, value_name = "DIR")]
    pub write_npy: Option<PathBuf>,
}

/// Runs `alpaca bench trees`.
pub fn run_bench_trees(a: BenchTreesArgs) -> anyhow::Result<()> {
    if !(0.0..=1.0).contains(&a.binary_fraction) {
        anyhow::bail!("invalid binary_fraction: must be in [0, 1]");
    }
    let binary = ((a.features as f64) * a.binary_fraction).round() as usize;
    let spec = SyntheticSpec {
        samples: a.samples,
        continuous: a.features.saturating_sub(binary),
        binary,
        noise: a.noise,
        seed: a.seed,
    };
    let (m, target) = planted_matrix(&spec)?;
    let (train, test) = dataset::split_train_test(m.n_samples, a.test_fraction, a.seed)?;
    if let Some(dir) = &a.write_npy {
        write_bench_npy(dir, &m, &target, &train, &test)?;
    }
    let params = TreeParams {
        max_depth: a.max_depth.unwrap_or(usize::MAX / 2),
        min_samples_leaf: a.min_leaf,
        ..TreeParams::default()
    };
    let pool = match a.threads {
        Some(t) => rayon::ThreadPoolBuilder::new().num_threads(t).build()?,
        None => rayon::ThreadPoolBuilder::new().build()?,
    };
    let threads = pool.current_num_threads();
    let t0 = Instant::now();
    let tree: Tree = pool.install(|| Tree::fit(&m, &train, &target, None, &params))?;
    let fit_s = t0.elapsed().as_secs_f64();
    let acc = tree.accuracy(&m, &test, &target);
    let root = tree
        .nodes
        .first()
        .and_then(|n| n.split.as_ref())
        .map(|s| s.name.clone());
    println!(
        "{}",
        serde_json::to_string(&json!({
            "impl": "alpaca",
            "samples": m.n_samples,
            "features": m.n_features(),
            "continuous": m.continuous.len(),
            "binary": m.binary.len(),
            "max_depth": a.max_depth,
            "min_leaf": a.min_leaf,
            "threads": threads,
            "fit_seconds": fit_s,
            "held_out_accuracy": acc,
            "depth": tree.depth(),
            "leaves": tree.leaves().len(),
            "root_split": root,
        }))?
    );
    Ok(())
}

fn write_bench_npy(
    dir: &std::path::Path,
    m: &FeatureMatrix,
    target: &super::Target,
    train: &[usize],
    test: &[usize],
) -> anyhow::Result<()> {
    use std::io::Write;
    std::fs::create_dir_all(dir)?;
    let n = m.n_samples;
    let write = |name: &str, descr: &str, shape: String, bytes: &[u8]| -> anyhow::Result<()> {
        let p = dir.join(name);
        let mut f = std::io::BufWriter::new(std::fs::File::create(&p)?);
        super::matrix_io::write_npy_header(&mut f, descr, &shape)?;
        f.write_all(bytes)?;
        f.flush()?;
        Ok(())
    };
    // Continuous part row-major (n × C) float32.
    let c = m.continuous.len();
    let mut cont = Vec::with_capacity(n * c * 4);
    for s in 0..n {
        for col in &m.continuous {
            cont.extend_from_slice(&col[s].to_le_bytes());
        }
    }
    write("cont.npy", "<f4", format!("({n}, {c})"), &cont)?;
    // Binary part as packed little-endian words per column (B × 8W bytes).
    let b = m.binary.len();
    let w = m.binary.words_per_column;
    let bits: Vec<u8> = m
        .binary
        .words
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    write("bin_packed.npy", "|u1", format!("({b}, {})", 8 * w), &bits)?;
    let super::Target::Classes { y, .. } = target else {
        anyhow::bail!("benchmark target must be classes")
    };
    let yb: Vec<u8> = y.iter().flat_map(|v| (*v as i32).to_le_bytes()).collect();
    write("y.npy", "<i4", format!("({n},)"), &yb)?;
    for (name, idx) in [("train.npy", train), ("test.npy", test)] {
        let bytes: Vec<u8> = idx.iter().flat_map(|v| (*v as i64).to_le_bytes()).collect();
        write(name, "<i8", format!("({},)", idx.len()), &bytes)?;
    }
    Ok(())
}
