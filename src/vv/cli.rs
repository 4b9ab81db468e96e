//! `alpaca vv run …` (a V&V run offline into the configured SQLite database, the
//! same plan, predictions and store as `POST /api/v1/runs`), `alpaca vv resume
//! RUN_ID` and `alpaca vv report RUN_ID` (the report JSON, or `--html FILE`).

use std::path::PathBuf;

use anyhow::Context;

use crate::config::Settings;
use crate::service::runs::{self, RunRequest, RunSink};

/// `alpaca vv …`
#[derive(Debug, clap::Args)]
pub struct VvArgs {
    /// What to do.
    #[command(subcommand)]
    pub cmd: VvCmd,
}

/// The `vv` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum VvCmd {
    /// Run the harness: predict each trajectory, then simulate and compare.
    Run(Box<VvRunArgs>),
    /// Resume an interrupted run from what it stored.
    Resume(VvIdArgs),
    /// Print a run's report (Table 2 metrics) as JSON, or write the HTML page.
    Report(VvReportArgs),
}

/// `alpaca vv run`: flags fill the body of `POST /api/v1/runs` (or give it whole
/// with `--request FILE.json`).
///
/// Example: `alpaca vv run --app uav --mode condition --conditions heavy_payload --episodes 20`
#[derive(Debug, clap::Args)]
pub struct VvRunArgs {
    /// The whole request as a JSON file (the other flags are then ignored).
    #[arg(long, value_name = "FILE.json")]
    pub request: Option<PathBuf>,
    /// Application id.
    #[arg(long, required_unless_present = "request")]
    pub app: Option<String>,
    /// `condition`, `replication`, `range` or `boundary`.
    #[arg(long, default_value = "condition")]
    pub mode: String,
    /// Policy under test.
    #[arg(long, default_value = "agent")]
    pub policy: String,
    /// Per condition (condition), K (replication), in all (range, boundary).
    #[arg(long)]
    pub episodes: Option<i64>,
    /// Seed of the scenario sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Stochastic simulator variant.
    #[arg(long)]
    pub stochastic: bool,
    /// Named conditions (condition mode), comma-separated; default: all.
    #[arg(long, value_delimiter = ',')]
    pub conditions: Option<Vec<String>>,
    /// Range (range/boundary mode) as ScenarioRange JSON.
    #[arg(long, value_name = "JSON")]
    pub range: Option<String>,
    /// `uniform` or `halton` (range mode).
    #[arg(long, default_value = "uniform")]
    pub sampling: String,
    /// Replication: a (partial) scenario as JSON `{"params":{…}}`.
    #[arg(long, value_name = "JSON")]
    pub scenario: Option<String>,
    /// Replication: a stored trajectory's id.
    #[arg(long)]
    pub trajectory_id: Option<String>,
    /// Boundary: batch size.
    #[arg(long)]
    pub batch: Option<usize>,
    /// Competency model id.
    #[arg(long)]
    pub competency_model: Option<String>,
    /// Expectations as JSON (`{"min_speed":8}`, `{"maintain_strategy":"predicted"}`).
    #[arg(long, value_name = "JSON")]
    pub expectations: Option<String>,
    /// Also fly each scenario without the expectations.
    #[arg(long)]
    pub baseline: bool,
    /// Monte-Carlo samples per prediction.
    #[arg(long)]
    pub samples: Option<usize>,
    /// Prediction samples from `pwm` or `simulator`.
    #[arg(long, default_value = "pwm")]
    pub forecaster: String,
    /// Print the final report JSON (default: a short summary).
    #[arg(long)]
    pub json: bool,
}

/// A run id.
#[derive(Debug, clap::Args)]
pub struct VvIdArgs {
    /// The run.
    pub run_id: String,
}

/// `alpaca vv report`.
#[derive(Debug, clap::Args)]
pub struct VvReportArgs {
    /// The run.
    pub run_id: String,
    /// Write the self-contained HTML page here instead of printing JSON.
    #[arg(long, value_name = "FILE.html")]
    pub html: Option<PathBuf>,
}

fn json_flag<T: serde::de::DeserializeOwned>(
    flag: &str,
    v: &Option<String>,
) -> anyhow::Result<Option<T>> {
    v.as_deref()
        .map(serde_json::from_str)
        .transpose()
        .map_err(|e| anyhow::anyhow!("{flag}: {e}"))
}

impl VvRunArgs {
    /// The request body these flags describe.
    pub fn request(&self) -> anyhow::Result<RunRequest> {
        if let Some(p) = &self.request {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("--request {}", p.display()))?;
            return serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("--request: {e}"));
        }
        let sampling = serde_json::from_value(serde_json::json!(self.sampling))
            .map_err(|_| anyhow::anyhow!("--sampling: `uniform` or `halton`"))?;
        let forecaster = serde_json::from_value(serde_json::json!(self.forecaster))
            .map_err(|_| anyhow::anyhow!("--forecaster: `pwm` or `simulator`"))?;
        Ok(RunRequest {
            app: self.app.clone().unwrap_or_default(),
            mode: self.mode.clone(),
            policy: self.policy.clone(),
            episodes: self.episodes,
            seed: self.seed,
            stochastic: self.stochastic,
            conditions: self.conditions.clone(),
            constraints: None,
            range: json_flag("--range", &self.range)?,
            sampling,
            scenario: json_flag("--scenario", &self.scenario)?,
            trajectory_id: self.trajectory_id.clone(),
            batch: self.batch,
            competency_model: self.competency_model.clone(),
            expectations: json_flag("--expectations", &self.expectations)?,
            baseline: self.baseline,
            assess: Some(runs::AssessOptions {
                samples: self.samples,
                forecaster,
                kind: None,
                outcomes: None,
            }),
            metrics_every: None,
        })
    }
}

struct Stderr;

impl RunSink for Stderr {
    fn progress(&self, fraction: f64, message: &str) {
        eprintln!("[{:5.1}%] {message}", 100.0 * fraction);
    }
    fn cancelled(&self) -> bool {
        false
    }
}

fn summary(run_id: &str, doc: &serde_json::Value) -> String {
    let m = &doc["metrics"];
    let mut s = format!(
        "run {run_id}: {} trajectories, success {:.3}, fidelity (1 − Brier) {:.3}",
        m["n"],
        m["success"]["rate"].as_f64().unwrap_or(0.0),
        m["fidelity"]["overall"]["fidelity"].as_f64().unwrap_or(0.0)
    );
    for c in m["correctness"].as_array().into_iter().flatten() {
        s.push_str(&format!(
            ", correctness {} {:.3}",
            c["category"].as_str().unwrap_or(""),
            c["overall"]["rate"].as_f64().unwrap_or(0.0)
        ));
    }
    s
}

/// Runs `alpaca vv …`.
pub fn run_vv(config: Option<PathBuf>, args: VvArgs) -> anyhow::Result<()> {
    let settings = Settings::load(config.as_deref())?;
    crate::telemetry::init(&settings.log);
    // One libtorch thread per forecast: the runs parallelise over episodes (rayon).
    tch::set_num_threads(1);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let store = rt
        .block_on(async {
            let store = crate::store::Store::connect(&settings).await?;
            store.migrate().await?;
            Ok::<_, crate::store::StoreError>(store)
        })
        .with_context(|| format!("opening {}", settings.database_url()))?;
    let hub = crate::hub::StreamHub::new(16);
    let models = std::sync::Arc::new(crate::service::ModelRegistry::from_settings(&settings));
    let deps = runs::Offline {
        store: &store,
        hub: &hub,
        models: &models,
    };
    let handle = rt.handle().clone();
    match args.cmd {
        VvCmd::Run(a) => {
            let req = a.request()?;
            let plan = rt.block_on(req.plan_with(&store, &models, &settings.runs))?;
            let (id, doc) = runs::run_inline(&deps, &handle, plan, &Stderr)?;
            if a.json {
                println!("{}", serde_json::json!({"run_id": id, "result": doc}));
            } else {
                println!("{}", summary(&id, &doc));
            }
        }
        VvCmd::Resume(a) => {
            let doc = runs::resume_inline(&deps, &handle, &a.run_id, &Stderr)?;
            println!("{}", summary(&a.run_id, &doc));
        }
        VvCmd::Report(a) => {
            let (run, report, notes) = rt.block_on(runs::report(&store, &a.run_id))?;
            match a.html {
                Some(p) => {
                    let meta = vec![
                        ("app".to_string(), run.app.clone()),
                        ("mode".to_string(), run.mode.clone()),
                        ("status".to_string(), run.status.clone()),
                        ("created".to_string(), run.created_at.clone()),
                    ];
                    std::fs::write(
                        &p,
                        crate::vv::report::html(
                            &format!("V&V run {}", run.id),
                            &meta,
                            &report,
                            &notes,
                        ),
                    )
                    .with_context(|| format!("writing {}", p.display()))?;
                    eprintln!("wrote {}", p.display());
                }
                None => println!(
                    "{}",
                    serde_json::to_string_pretty(
                        &serde_json::json!({"run_id": run.id, "app": run.app,
                        "mode": run.mode, "status": run.status, "metrics": report, "notes": notes})
                    )?
                ),
            }
        }
    }
    rt.block_on(store.close());
    Ok(())
}
