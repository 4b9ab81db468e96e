//! `alpaca competency build` (a general competency model from trajectories, written
//! as the same JSON document the HTTP API serves) and `alpaca competency check`
//! (the held-out check of a model's statements against fresh trajectories).

use std::path::PathBuf;

use anyhow::{Context, bail};
use serde_json::json;

use crate::app;
use crate::competency::general::check;
use crate::competency::model::CompetencyModel;
use crate::service::ModelRegistry;
use crate::service::competency_models::BuildRequest;

/// `alpaca competency …`
#[derive(Debug, clap::Args)]
pub struct CompetencyArgs {
    /// The subcommand.
    #[command(subcommand)]
    pub command: CompetencyCmd,
}

/// Subcommands of `alpaca competency`.
#[derive(Debug, clap::Subcommand)]
pub enum CompetencyCmd {
    /// Build a general competency model (statements "If C then S with P").
    Build(BuildArgs),
    /// Check a model's statements against held-out trajectories.
    Check(CheckArgs),
    /// Store a model document (from `build --out` or an export) in the configured
    /// database, as `POST …/competency-models/import` does (runs then use it).
    Import(ImportArgs),
}

/// Flags of `alpaca competency import`.
#[derive(Debug, clap::Args)]
pub struct ImportArgs {
    /// The model document.
    #[arg(long, value_name = "FILE.json")]
    pub model: PathBuf,
    /// Models directory (the world model a model names must be served).
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Configuration file (for the database).
    #[arg(long, value_name = "FILE")]
    pub settings: Option<PathBuf>,
}

/// Flags of `alpaca competency build`.
#[derive(Debug, clap::Args)]
pub struct BuildArgs {
    /// Application id.
    #[arg(long)]
    pub app: String,
    /// Real trajectories (JSON lines, e.g. from `alpaca simulate`); default: the
    /// application's stored trajectories in the configured database.
    #[arg(long, value_name = "FILE.jsonl")]
    pub episodes: Option<PathBuf>,
    /// Imagined trajectories to add (world-model forecasts from sampled scenarios).
    #[arg(long, default_value_t = 0)]
    pub imagined: usize,
    /// Forecast samples per sampled scenario.
    #[arg(long, default_value_t = 10)]
    pub samples_per_scenario: usize,
    /// Maximum tree depth.
    #[arg(long, default_value_t = 3)]
    pub max_depth: usize,
    /// Minimum trajectories per leaf.
    #[arg(long, default_value_t = 20)]
    pub min_leaf: usize,
    /// Smallest support of a stated leaf.
    #[arg(long, default_value_t = 30)]
    pub min_n: usize,
    /// Seed of the imagined scenarios and forecasts.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Skip the strategy pipeline.
    #[arg(long)]
    pub no_strategies: bool,
    /// Estimate on the same trajectories that grew the trees (the biased,
    /// pre-honest estimate; for comparison).
    #[arg(long)]
    pub no_honest: bool,
    /// Strategy model: `pipeline` (run the strategy pipeline) or `shipped`
    /// (`<models>/<app>/strategy.json`).
    #[arg(long, default_value = "pipeline")]
    pub strategy_model: String,
    /// Time limit of each strategy formula search (seconds).
    #[arg(long, default_value_t = 20.0)]
    pub formula_timeout: f64,
    /// Models directory (world models for imagined data).
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Use at most this many stored trajectories (without --episodes).
    #[arg(long, default_value_t = 10_000)]
    pub limit: usize,
    /// Write the model (JSON) here.
    #[arg(long, value_name = "FILE.json")]
    pub out: Option<PathBuf>,
    /// Configuration file (for the database, without --episodes).
    #[arg(long, value_name = "FILE")]
    pub settings: Option<PathBuf>,
}

/// Flags of `alpaca competency check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// The model (from `alpaca competency build --out`).
    #[arg(long, value_name = "FILE.json")]
    pub model: PathBuf,
    /// Held-out trajectories (fresh seeds).
    #[arg(long, value_name = "FILE.jsonl")]
    pub episodes: PathBuf,
    /// Print every check, not just the summary.
    #[arg(long)]
    pub details: bool,
}

/// Runs `alpaca competency …`.
pub fn run_competency(args: CompetencyArgs) -> anyhow::Result<()> {
    match args.command {
        CompetencyCmd::Build(a) => run_build(a),
        CompetencyCmd::Check(a) => run_check(a),
        CompetencyCmd::Import(a) => run_import(a),
    }
}

fn run_import(a: ImportArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&a.model)
        .with_context(|| format!("--model: cannot read {}", a.model.display()))?;
    let model: CompetencyModel =
        serde_json::from_str(&text).with_context(|| "--model: not a competency model document")?;
    let settings = crate::config::Settings::load(a.settings.as_deref())?;
    let models = ModelRegistry::new(a.models.clone());
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let summary = rt.block_on(async {
        let store = crate::store::Store::connect(&settings)
            .await
            .with_context(|| format!("opening {}", settings.database_url()))?;
        store.migrate().await?;
        let app = model.app.clone();
        let r = crate::service::competency_models::import(&store, &models, &app, model)
            .await
            .map_err(flag_error);
        store.close().await;
        r
    })?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}

fn run_build(a: BuildArgs) -> anyhow::Result<()> {
    let app = app::get(&a.app).map_err(|e| anyhow::anyhow!("--app: {e}"))?;
    let models = ModelRegistry::new(a.models.clone());
    let req = BuildRequest {
        imagined: Some(a.imagined),
        samples_per_scenario: Some(a.samples_per_scenario),
        limit: Some(a.limit),
        max_depth: Some(a.max_depth),
        min_leaf: Some(a.min_leaf),
        min_n: Some(a.min_n),
        seed: Some(a.seed),
        strategies: Some(!a.no_strategies),
        formula_timeout_s: Some(a.formula_timeout),
        honest: Some(!a.no_honest),
        strategy_model: Some(a.strategy_model.clone()),
        ..Default::default()
    };
    let plan = req.plan(app.clone(), &models).map_err(flag_error)?;
    let real = match &a.episodes {
        Some(p) => app::cli::read_trajectories(p).context("--episodes")?,
        None => {
            let settings = crate::config::Settings::load(a.settings.as_deref())?;
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()?;
            rt.block_on(async {
                let store = crate::store::Store::connect(&settings)
                    .await
                    .with_context(|| format!("opening {}", settings.database_url()))?;
                store.migrate().await?;
                let t = store.list_trajectories(&a.app, plan.limit).await?;
                store.close().await;
                anyhow::Ok(t)
            })?
        }
    };
    if real.is_empty() {
        bail!("--episodes: no trajectories of `{}`", a.app);
    }
    let id = crate::store::new_id();
    let mut count = 0usize;
    let t0 = std::time::Instant::now();
    let model = plan
        .run(
            &models,
            &id,
            &real,
            &mut |_| {
                count += 1;
                Ok(())
            },
            &mut |f, m| tracing::info!(fraction = f, "{m}"),
            &|| false,
        )
        .map_err(flag_error)?;
    let secs = t0.elapsed().as_secs_f64();
    if let Some(out) = &a.out {
        std::fs::write(out, serde_json::to_vec_pretty(&model)?)
            .with_context(|| format!("writing {}", out.display()))?;
    }
    let examples: Vec<&str> = model
        .statements
        .iter()
        .take(5)
        .map(|s| s.text.as_str())
        .collect();
    println!(
        "{}",
        serde_json::to_string_pretty(&json!({
            "id": model.id, "app": model.app, "data": model.data,
            "statements": model.statements.len(), "streamed": count,
            "trees": model.trees.len(),
            "categories": model.strategy_model.as_ref().map_or(0, |s| s.categories.len()),
            "seconds": model.seconds, "wall_seconds": secs,
            "world_model": model.world_model, "notes": model.notes,
            "first_statements": examples,
            "out": a.out.as_ref().map(|p| p.display().to_string()),
        }))?
    );
    Ok(())
}

fn run_check(a: CheckArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&a.model)
        .with_context(|| format!("--model: cannot read {}", a.model.display()))?;
    let model: CompetencyModel =
        serde_json::from_str(&text).with_context(|| "--model: not a competency model document")?;
    model
        .validate()
        .map_err(|e| anyhow::anyhow!("--model: {e}"))?;
    let app = app::get(&model.app).map_err(|e| anyhow::anyhow!("--model: {e}"))?;
    let held = app::cli::read_trajectories(&a.episodes).context("--episodes")?;
    let mut r = check(&model, app.as_ref(), &held).map_err(|e| anyhow::anyhow!("{e}"))?;
    if !a.details {
        r.details.clear();
    }
    println!("{}", serde_json::to_string_pretty(&r)?);
    Ok(())
}

/// A service error in terms of the command's flags.
fn flag_error(e: crate::service::ServiceError) -> anyhow::Error {
    match e {
        crate::service::ServiceError::InvalidField { path, reason } => {
            anyhow::anyhow!("--{}: {reason}", path.replace('_', "-"))
        }
        other => anyhow::anyhow!("{other}"),
    }
}
