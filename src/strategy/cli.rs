//! Command-line entry points of `strategy`: `alpaca strategies build` and
//! `alpaca strategies label`.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};

use super::{BuildConfig, Distance, StrategyModel, build};
use crate::app;

/// `alpaca strategies …`
#[derive(Debug, clap::Args)]
pub struct StrategiesArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: StrategiesCmd,
}

/// Subcommands of `alpaca strategies`.
#[derive(Debug, clap::Subcommand)]
pub enum StrategiesCmd {
    /// Abstract, score, categorise, cluster and describe trajectories; prints the model JSON.
    Build(BuildArgs),
    /// Label trajectories with a model written by `build` (JSON lines to stdout).
    Label(LabelArgs),
}

/// Arguments of `alpaca strategies build`.
#[derive(Debug, clap::Args)]
pub struct BuildArgs {
    /// Application id.
    #[arg(long)]
    pub app: String,
    /// Trajectories (JSON lines, as written by `alpaca simulate`).
    #[arg(long, value_name = "FILE.jsonl")]
    pub episodes: PathBuf,
    /// Distance between abstract trajectories: dtw, edit or stretch (default dtw: on
    /// 1,000 Pusher and UAV episodes its clusters were the best described by formulas).
    #[arg(long, default_value = "dtw")]
    pub distance: String,
    /// DTW warping penalty per non-diagonal step.
    #[arg(long, default_value_t = super::DEFAULT_WARP_PENALTY)]
    pub warp_penalty: f64,
    /// Largest number of strategies per category (≥ 2).
    #[arg(long, default_value_t = 6)]
    pub k_max: usize,
    /// Smallest share of trajectories per strategy preferred when choosing k.
    #[arg(long, default_value_t = 0.05)]
    pub min_support: f64,
    /// Largest misclassified fraction of the formula learner.
    #[arg(long, default_value_t = 0.02)]
    pub max_error: f64,
    /// Time limit of each formula search, in seconds.
    #[arg(long, default_value_t = 20.0)]
    pub formula_timeout: f64,
    /// Skip symmetry detection (then the relevant score is null).
    #[arg(long)]
    pub no_symmetry: bool,
    /// Estimate the deliberate score with the leave-one-out k-NN estimate
    /// instead of the neural autoregressive classifier.
    #[arg(long)]
    pub knn_mi: bool,
    /// Largest held-out discriminator accuracy of a symmetry (0.5–1).
    #[arg(long, default_value_t = 0.6)]
    pub symmetry_max_accuracy: f64,
    /// Drop features whose relevance is below this (0–1; 0 keeps all).
    #[arg(long, default_value_t = 0.0)]
    pub min_relevance: f64,
    /// Write the model JSON here (default: stdout).
    #[arg(long, value_name = "FILE.json")]
    pub out: Option<PathBuf>,
    /// Print a table summary to stderr.
    #[arg(long)]
    pub summary: bool,
}

/// Arguments of `alpaca strategies label`.
#[derive(Debug, clap::Args)]
pub struct LabelArgs {
    /// A model written by `alpaca strategies build --out`.
    #[arg(long, value_name = "FILE.json")]
    pub model: PathBuf,
    /// Trajectories to label (JSON lines).
    #[arg(long, value_name = "FILE.jsonl")]
    pub episodes: PathBuf,
}

/// Runs `alpaca strategies …`.
pub fn run_strategies(args: StrategiesArgs) -> anyhow::Result<()> {
    match args.command {
        StrategiesCmd::Build(a) => run_build(a),
        StrategiesCmd::Label(a) => run_label(a),
    }
}

/// The build configuration of the flags; errors name the flag.
pub fn build_config(a: &BuildArgs) -> anyhow::Result<BuildConfig> {
    let distance = match Distance::parse(&a.distance) {
        Some(Distance::Dtw { .. }) => {
            if !a.warp_penalty.is_finite() || a.warp_penalty < 0.0 {
                bail!("--warp-penalty must be a finite number ≥ 0");
            }
            Distance::Dtw {
                penalty: a.warp_penalty,
            }
        }
        Some(d) => d,
        None => bail!(
            "--distance: unknown distance `{}` (dtw, edit, stretch)",
            a.distance
        ),
    };
    if a.k_max < 2 {
        bail!("--k-max must be at least 2, got {}", a.k_max);
    }
    if !a.formula_timeout.is_finite() || a.formula_timeout <= 0.0 {
        bail!("--formula-timeout must be a positive number of seconds");
    }
    if !(0.0..0.5).contains(&a.min_support) {
        bail!("--min-support must be in [0, 0.5)");
    }
    if !(0.0..0.5).contains(&a.max_error) {
        bail!("--max-error must be in [0, 0.5)");
    }
    if !(0.5..=1.0).contains(&a.symmetry_max_accuracy) {
        bail!("--symmetry-max-accuracy must be in [0.5, 1]");
    }
    if !(0.0..=1.0).contains(&a.min_relevance) {
        bail!("--min-relevance must be in [0, 1]");
    }
    let symmetry = super::symmetry::SymmetryConfig {
        enabled: !a.no_symmetry,
        max_accuracy: a.symmetry_max_accuracy,
        ..Default::default()
    };
    Ok(BuildConfig {
        distance,
        symmetry,
        min_relevance: a.min_relevance,
        k_max: a.k_max,
        min_support: a.min_support,
        max_error: a.max_error,
        formula_timeout: Duration::from_secs_f64(a.formula_timeout),
        neural_mi: !a.knn_mi,
        ..BuildConfig::default()
    })
}

fn run_build(a: BuildArgs) -> anyhow::Result<()> {
    // the discriminator and the MI estimator are small networks: one libtorch
    // thread (more only spin against the rayon pool on a busy machine)
    tch::set_num_threads(1);
    let cfg = build_config(&a)?;
    let application = app::get(&a.app).with_context(|| "--app")?;
    let ts = app::cli::read_trajectories(&a.episodes).with_context(|| "--episodes")?;
    let model = build(application.as_ref(), &ts, &cfg)?;
    if a.summary {
        eprintln!("{}", summary(&model));
    }
    let text = serde_json::to_string_pretty(&model)?;
    match &a.out {
        Some(p) => std::fs::write(p, text + "\n")
            .with_context(|| format!("--out: cannot write {}", p.display()))?,
        None => println!("{text}"),
    }
    Ok(())
}

fn run_label(a: LabelArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&a.model)
        .with_context(|| format!("--model: cannot read {}", a.model.display()))?;
    let model: StrategyModel = serde_json::from_str(&text)
        .with_context(|| format!("--model {}: not a strategy model", a.model.display()))?;
    let application = app::get(&model.app).with_context(|| "--model: app")?;
    let ts = app::cli::read_trajectories(&a.episodes).with_context(|| "--episodes")?;
    for l in model.label(application.as_ref(), &ts)? {
        println!("{}", serde_json::to_string(&l)?);
    }
    Ok(())
}

/// A plain-text summary: feature table, granularity, categories and strategies.
pub fn summary(m: &StrategyModel) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} trajectories of `{}`, distance {}",
        m.n_trajectories,
        m.app,
        m.distance.name()
    );
    let _ = writeln!(
        s,
        "{:<22} {:<12} {:>10} {:>9} {:>10} {:>6}",
        "feature", "kind", "contextual", "relevant", "deliberate", "kept"
    );
    for f in &m.features {
        let _ = writeln!(
            s,
            "{:<22} {:<12} {:>10} {:>9} {:>10.3} {:>6}",
            f.name,
            f.kind,
            f.contextual,
            f.relevant.map_or("n/a".to_string(), |r| format!("{r:.2}")),
            f.deliberate,
            if f.kept { "yes" } else { "no" }
        );
    }
    for y in &m.symmetries {
        let _ = writeln!(
            s,
            "symmetry {:<20} discriminator accuracy {:.3} [{:.3}, {:.3}] (n = {}): {}",
            y.transform,
            y.discriminator_accuracy,
            y.accuracy_interval[0],
            y.accuracy_interval[1],
            y.n_test,
            if y.symmetric {
                "symmetric"
            } else {
                "not a symmetry"
            }
        );
    }
    let _ = writeln!(
        s,
        "granularity: {} steps ({:.2} s); candidates {}",
        m.granularity.steps,
        m.granularity.seconds,
        m.granularity
            .candidates
            .iter()
            .map(|c| format!("{}:{:.3}", c.steps, c.preserved))
            .collect::<Vec<_>>()
            .join(" ")
    );
    for c in &m.categories {
        let _ = writeln!(
            s,
            "category {} [{}]: {} unique of {} (mean length {:.1}), k = {}, silhouette {:.3}, support ok {}, classifier agreement {:.3}",
            c.id,
            c.features.join(", "),
            c.unique_trajectories,
            m.n_trajectories,
            c.mean_length,
            c.k,
            c.silhouette,
            c.support_ok,
            c.classifier_agreement
        );
        if let Some(u) = &c.unsupervised {
            let _ = writeln!(
                s,
                "  unsupervised fallback (k = {}, {} unique): homogeneity gain {:.3}, mean accuracy {:.3} against SLTL {:.3}: {}{} ({:.1} s)",
                u.k,
                u.traces,
                u.homogeneity_gain,
                u.mean_accuracy,
                u.sltl_mean_accuracy,
                if u.kept { "kept" } else { "not kept" },
                u.note.as_ref().map_or(String::new(), |n| format!(", {n}")),
                u.seconds
            );
        }
        for st in &c.strategies {
            let _ = writeln!(
                s,
                "  {} support {:.3} ({}), members {:.3}, non-members {:.3} [{}]: {}\n      {}",
                st.id,
                st.support,
                st.count,
                st.member_accuracy,
                st.non_member_accuracy,
                st.learner,
                st.formula,
                st.english
            );
        }
        if let Some(u) = &c.unconditional {
            let _ = writeln!(
                s,
                "  unconditional (one-class, holds on {:.3} of all, probe acceptance {:.3}, chain {}): {}\n      {}",
                u.accuracy,
                u.probe_acceptance,
                u.chain
                    .iter()
                    .map(|l| l.formula.as_str())
                    .collect::<Vec<_>>()
                    .join(" ⊇ "),
                u.formula,
                u.english
            );
        }
    }
    for (k, v) in &m.seconds {
        let _ = writeln!(s, "{k}: {v:.2} s");
    }
    s
}

/// Arguments of `alpaca bench strategies`.
#[derive(Debug, clap::Args)]
pub struct BenchStrategiesArgs {
    /// Application id.
    #[arg(long)]
    pub app: String,
    /// Agent trajectories (JSON lines from `alpaca simulate`), e.g. 4,000 of them.
    #[arg(long, value_name = "FILE.jsonl")]
    pub episodes: PathBuf,
    /// Abstract trajectories in the DTW matrix.
    #[arg(long, default_value_t = 1000)]
    pub n_dtw: usize,
    /// Repetitions (the median is printed).
    #[arg(long, default_value_t = 3)]
    pub reps: usize,
    /// Also time the whole pipeline on all trajectories.
    #[arg(long)]
    pub pipeline: bool,
    /// Python with `dtaidistance` (scripts/bench_strategies.sh makes it).
    #[arg(long, default_value = ".venv-dtw/bin/python")]
    pub python: PathBuf,
}

/// Runs `alpaca bench strategies` (see [`super::bench`]).
pub fn run_bench_strategies(a: BenchStrategiesArgs) -> anyhow::Result<()> {
    tch::set_num_threads(1);
    let application = app::get(&a.app).with_context(|| "--app")?;
    let ts = app::cli::read_trajectories(&a.episodes).with_context(|| "--episodes")?;
    let opts = super::bench::BenchOptions {
        n_dtw: a.n_dtw,
        reps: a.reps,
        pipeline: a.pipeline,
        python: Some(a.python.clone()),
    };
    for row in super::bench::run(application.as_ref(), &ts, &opts)? {
        println!("{row}");
    }
    Ok(())
}
