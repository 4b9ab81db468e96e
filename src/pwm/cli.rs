//! Command-line entry points of `pwm`: `alpaca pwm train`, `alpaca pwm eval`,
//! `alpaca forecast` and `alpaca bench forecast`.

use std::io::{BufRead, IsTerminal, Write};
use std::path::PathBuf;

use anyhow::{Context, bail};
use serde::Deserialize;

use super::{
    EvalConfig, ForecastLimits, ForecastOptions, Forecaster, ModelConfig, ModelKind, Precision,
    Threshold, TrainConfig, artefact_name, checkpoint_dir, evaluate_calibration,
    load_or_generate_data, train,
};
use crate::traj::Scenario;

fn progress_bar(len: u64, what: &str) -> indicatif::ProgressBar {
    let pb = if std::io::stderr().is_terminal() {
        indicatif::ProgressBar::new(len)
    } else {
        indicatif::ProgressBar::hidden()
    };
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{prefix} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}",
    ) {
        pb.set_style(style);
    }
    pb.set_prefix(what.to_string());
    pb
}

/// Arguments of `alpaca pwm train`.
#[derive(Debug, clap::Args)]
pub struct PwmTrainArgs {
    /// Application id (`pusher`, `uav`, or the toy `lingauss`).
    #[arg(long)]
    pub app: String,
    /// Train on the stochastic simulator variant (writes `pwm-stochastic.*`).
    #[arg(long)]
    pub stochastic: bool,
    /// Training episodes to simulate (default: as many as `--transitions` needs).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Transitions (steps) of training data to simulate when `--episodes` is not given.
    #[arg(long, default_value_t = super::DEFAULT_TRANSITIONS)]
    pub transitions: usize,
    /// Fraction of episodes driven by the agent (the rest use random actions).
    #[arg(long, default_value_t = super::DEFAULT_AGENT_FRACTION)]
    pub agent_fraction: f64,
    /// Policy of the agent-driven episodes (`agent` = the trained agent; e.g. `pilot`).
    #[arg(long, default_value = "agent")]
    pub agent_policy: String,
    /// Epochs of each phase (ensemble, VAE, baseline).
    #[arg(long, default_value_t = super::DEFAULT_EPOCHS)]
    pub epochs: usize,
    /// Mini-batch size of the recurrent models (training windows).
    #[arg(long, default_value_t = super::DEFAULT_BATCH)]
    pub batch: usize,
    /// Training-window length (steps, burn-in included) of the recurrent models;
    /// 0 = whole trajectories.
    #[arg(long, default_value_t = 64)]
    pub window: usize,
    /// Burn-in steps (no loss) of a window that does not start the trajectory.
    #[arg(long, default_value_t = 16)]
    pub burn_in: usize,
    /// Mini-batch size (transitions) of the Gaussian baseline.
    #[arg(long, default_value_t = 256)]
    pub baseline_batch: usize,
    /// Learning rate (Adam).
    #[arg(long, default_value_t = 2e-3)]
    pub lr: f64,
    /// Ensemble members.
    #[arg(long, default_value_t = 5)]
    pub members: i64,
    /// GRU hidden size of each member.
    #[arg(long, default_value_t = super::DEFAULT_HIDDEN)]
    pub hidden: i64,
    /// KL weight β of the VAE.
    #[arg(long, default_value_t = 1.0)]
    pub beta: f64,
    /// Free bits per latent dimension (nats).
    #[arg(long, default_value_t = 0.05)]
    pub free_bits: f64,
    /// Seed of data generation and training.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Directory of trained artefacts (`<dir>/<app>/pwm*.{safetensors,json}`).
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Directory of checkpoints and cached training data.
    #[arg(long, default_value = "data")]
    pub data_dir: PathBuf,
    /// Ignore an existing checkpoint and start over.
    #[arg(long)]
    pub fresh: bool,
    /// libtorch threads.
    #[arg(long, default_value_t = 2)]
    pub threads: i32,
}

/// Runs `alpaca pwm train`.
pub fn run_pwm_train(a: PwmTrainArgs) -> anyhow::Result<()> {
    tch::set_num_threads(a.threads.max(1));
    tch::set_num_interop_threads(1);
    let app = crate::app::get(&a.app)?;
    let ckpt = checkpoint_dir(&a.data_dir, &a.app, a.stochastic);
    if a.fresh {
        let _ = std::fs::remove_dir_all(&ckpt);
    }
    std::fs::create_dir_all(&ckpt).with_context(|| format!("creating {}", ckpt.display()))?;
    if !std::path::Path::new(&ckpt).join("checkpoint.json").exists() || a.fresh {
        eprintln!("pwm train {}: starting", a.app);
    } else {
        eprintln!(
            "pwm train {}: resuming from the checkpoint in {} if its settings match (--fresh to start over)",
            a.app,
            ckpt.display()
        );
    }
    let (data, simulated) = load_or_generate_data(
        app.as_ref(),
        &ckpt,
        a.episodes.unwrap_or(0),
        a.transitions,
        a.agent_fraction,
        &a.agent_policy,
        a.stochastic,
        a.seed,
    )?;
    if simulated {
        eprintln!("simulated {} training episodes of `{}`", data.len(), a.app);
    }
    let cfg = TrainConfig {
        model: ModelConfig {
            members: a.members,
            hidden: a.hidden,
            beta: a.beta,
            free_bits: a.free_bits,
            ..ModelConfig::default()
        },
        epochs: a.epochs,
        batch: a.batch,
        lr: a.lr,
        seed: a.seed,
        window: a.window,
        burn_in: a.burn_in,
        baseline_batch: a.baseline_batch,
        ..TrainConfig::default()
    };
    let pb = progress_bar((3 * a.epochs) as u64, &format!("pwm train {}", a.app));
    let model = train(
        app.as_ref(),
        &data,
        &cfg,
        a.stochastic,
        Some(&ckpt),
        &mut |p| {
            pb.set_position(p.done as u64);
            pb.set_message(format!(
                "{} {}/{} loss {:.4}",
                p.phase, p.epoch, p.epochs, p.loss
            ));
            if pb.is_hidden() {
                eprintln!(
                    "{{\"event\":\"pwm_train_progress\",\"phase\":\"{}\",\"epoch\":{},\"epochs\":{},\"done\":{},\"total\":{},\"loss\":{:.6}}}",
                    p.phase, p.epoch, p.epochs, p.done, p.total, p.loss
                );
            }
        },
    )?;
    pb.finish_and_clear();
    // The same versioned install as the server's training job: a version
    // directory, then the served files replaced by rename.
    let vdir = crate::service::ModelRegistry::new(a.models.clone()).install(
        &a.app,
        a.stochastic,
        &model,
    )?;
    let name = artefact_name(a.stochastic);
    let t = &model.meta.training;
    println!(
        "{}",
        serde_json::json!({
            "app": a.app,
            "version": model.meta.version,
            "artefact": a.models.join(&a.app).join(name).display().to_string(),
            "version_dir": vdir.display().to_string(),
            "trajectories": t.trajectories,
            "transitions": t.transitions,
            "wall_s": t.wall_s,
            "ensemble_loss": [t.ensemble_loss.first(), t.ensemble_loss.last()],
            "vae_loss": [t.vae_loss.first(), t.vae_loss.last()],
            "vae_kl": t.vae_kl.last(),
            "baseline_loss": [t.baseline_loss.first(), t.baseline_loss.last()],
        })
    );
    Ok(())
}

/// Arguments of `alpaca pwm eval`.
#[derive(Debug, clap::Args)]
pub struct PwmEvalArgs {
    /// Application id.
    #[arg(long)]
    pub app: String,
    /// Evaluate against the stochastic simulator (with the stochastic model).
    #[arg(long)]
    pub stochastic: bool,
    /// Fresh scenarios.
    #[arg(long, default_value_t = 50)]
    pub scenarios: usize,
    /// Forecast samples per scenario.
    #[arg(long, default_value_t = 100)]
    pub samples: usize,
    /// Real rollouts per scenario (default: 1 deterministic — the simulator is
    /// then deterministic —, 30 stochastic).
    #[arg(long)]
    pub rollouts: Option<usize>,
    /// Seed of scenario sampling.
    #[arg(long, default_value_t = 2024)]
    pub seed: u64,
    /// Model kinds to forecast and score, comma separated.
    #[arg(long, default_value = "vae,baseline,ensemble")]
    pub kinds: String,
    /// Print the full report: every model's reliability diagram, raw and
    /// calibrated (default: the VAE's raw diagram only).
    #[arg(long)]
    pub report: bool,
    /// Directory of trained artefacts.
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// The agent in the real rollouts and in the forecasts (`agent`, or another
    /// policy of the application such as `pilot`).
    #[arg(long, default_value = "agent")]
    pub policy: String,
    /// Score this event instead of success, e.g. `time_to_goal<=15`.
    #[arg(long)]
    pub event: Option<String>,
    /// Print the full report as one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// libtorch threads.
    #[arg(long, default_value_t = 1)]
    pub threads: i32,
}

/// Runs `alpaca pwm eval`.
pub fn run_pwm_eval(a: PwmEvalArgs) -> anyhow::Result<()> {
    tch::set_num_threads(a.threads.max(1));
    tch::set_num_interop_threads(1);
    let app = crate::app::get(&a.app)?;
    let fc = Forecaster::load_default(app, &a.models, a.stochastic)?;
    let cfg = EvalConfig {
        scenarios: a.scenarios,
        samples: a.samples,
        rollouts: a.rollouts.unwrap_or(if a.stochastic { 30 } else { 1 }),
        stochastic: a.stochastic,
        seed: a.seed,
        bins: 10,
        policy: a.policy.clone(),
        kinds: parse_kinds(&a.kinds)?,
        event: a
            .event
            .as_deref()
            .map(str::parse::<Threshold>)
            .transpose()
            .map_err(|e| anyhow::anyhow!("invalid --event: {e}"))?,
    };
    let pb = progress_bar(a.scenarios as u64, &format!("pwm eval {}", a.app));
    let r = evaluate_calibration(&fc, &cfg, &mut |i, _| pb.set_position(i as u64))?;
    pb.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    print_eval_report(&r, a.report)
}

fn parse_kinds(s: &str) -> anyhow::Result<Vec<ModelKind>> {
    let kinds = s
        .split(',')
        .map(|k| {
            k.trim()
                .parse::<ModelKind>()
                .map_err(|e| anyhow::anyhow!("invalid --kinds: {e}"))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    if kinds.is_empty() {
        bail!("--kinds must name at least one model kind");
    }
    Ok(kinds)
}

fn kind_label(k: ModelKind) -> String {
    serde_json::to_value(k)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_else(|| "?".into())
}

fn print_reliability(title: &str, bins: &[super::ReliabilityBin]) {
    println!("\nreliability ({title}): bin  count  mean_forecast  mean_observed");
    for b in bins {
        let f = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.3}"));
        println!(
            "  [{:.1},{:.1}{} {:>5}  {:>13}  {:>13}",
            b.lo,
            b.hi,
            if b.hi >= 1.0 { "]" } else { ")" },
            b.count,
            f(b.mean_forecast),
            f(b.mean_observed)
        );
    }
}

/// Prints an evaluation: one row per model (raw, and calibrated where the model
/// carries a map) with Brier, base-rate Brier, AUC, mean forecast vs actual rate
/// and the calibration / irreducible split; the reliability diagrams; a JSON line.
fn print_eval_report(r: &super::CalibrationReport, full: bool) -> anyhow::Result<()> {
    println!(
        "Brier score of P({}), app `{}` ({}), {} fresh scenarios (seed {}) × {} real rollouts, {} forecast samples",
        r.event,
        r.app,
        if r.stochastic {
            "stochastic"
        } else {
            "deterministic"
        },
        r.scenarios,
        r.seed,
        r.rollouts,
        r.samples
    );
    println!("model {}", r.model_version);
    println!(
        "actual rate r = {:.3}; base-rate Brier r(1-r) = {:.4}; irreducible mean f(1-f) = {:.4}",
        r.actual_rate, r.base_rate_brier, r.irreducible
    );
    println!(
        "{:<22} {:>8} {:>10} {:>7} {:>8} {:>8} {:>12} {:>12}",
        "model", "brier", "base-rate", "auc", "mean p", "rate", "calibration", "irreducible"
    );
    let auc = |a: Option<f64>| a.map_or("-".to_string(), |v| format!("{v:.3}"));
    let mut json_models = serde_json::Map::new();
    for m in &r.models {
        let label = kind_label(m.kind);
        println!(
            "{:<22} {:>8.4} {:>10.4} {:>7} {:>8.3} {:>8.3} {:>12.4} {:>12.4}",
            format!("{label} (raw)"),
            m.brier,
            r.base_rate_brier,
            auc(m.auc),
            m.mean_forecast,
            r.actual_rate,
            m.calibration,
            r.irreducible
        );
        let mut jm = serde_json::json!({
            "brier": m.brier, "auc": m.auc, "mean_p": m.mean_forecast, "calibration": m.calibration,
        });
        if let Some(c) = &m.calibrated {
            println!(
                "{:<22} {:>8.4} {:>10.4} {:>7} {:>8.3} {:>8.3} {:>12.4} {:>12.4}",
                format!("{label} (calibrated)"),
                c.brier,
                r.base_rate_brier,
                auc(c.auc),
                c.mean_forecast,
                r.actual_rate,
                c.calibration,
                r.irreducible
            );
            jm["calibrated"] = serde_json::json!({
                "brier": c.brier, "auc": c.auc, "mean_p": c.mean_forecast, "calibration": c.calibration,
            });
        }
        json_models.insert(label, jm);
    }
    for m in &r.models {
        let label = kind_label(m.kind);
        if !full && m.kind != ModelKind::Vae {
            continue;
        }
        print_reliability(&format!("{label}, raw"), &m.reliability);
        if full && let Some(c) = &m.calibrated {
            print_reliability(&format!("{label}, calibrated"), &c.reliability);
        }
    }
    println!(
        "{}",
        serde_json::json!({
            "app": r.app,
            "stochastic": r.stochastic,
            "seed": r.seed,
            "scenarios": r.scenarios,
            "rollouts": r.rollouts,
            "model_version": r.model_version,
            "actual_rate": r.actual_rate,
            "base_rate_brier": r.base_rate_brier,
            "irreducible": r.irreducible,
            "models": json_models,
        })
    );
    Ok(())
}

/// Arguments of `alpaca pwm calibrate`.
#[derive(Debug, clap::Args)]
pub struct PwmCalibrateArgs {
    /// Application id.
    #[arg(long)]
    pub app: String,
    /// Fit the map of the stochastic simulator variant (else the deterministic one).
    #[arg(long)]
    pub stochastic: bool,
    /// Fresh scenarios the map is fitted on.
    #[arg(long, default_value_t = 200)]
    pub scenarios: usize,
    /// Held-out scenarios (seed `--check-seed`) the map is checked on.
    #[arg(long, default_value_t = 100)]
    pub check_scenarios: usize,
    /// Real rollouts per scenario (default: 1 deterministic, 30 stochastic).
    #[arg(long)]
    pub rollouts: Option<usize>,
    /// Forecast samples per scenario.
    #[arg(long, default_value_t = 100)]
    pub samples: usize,
    /// Model kinds to fit maps for, comma separated (`vae`, `baseline`, `ensemble`).
    #[arg(long, default_value = "vae")]
    pub kinds: String,
    /// Seed of the fit scenarios.
    #[arg(long, default_value_t = 190_001)]
    pub seed: u64,
    /// Seed of the held-out check scenarios (must differ from `--seed`).
    #[arg(long, default_value_t = 190_002)]
    pub check_seed: u64,
    /// Directory of trained artefacts; the map is written into the served model's
    /// metadata (`<dir>/<app>/pwm[-stochastic].json`, the file the forecasts load).
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// libtorch threads.
    #[arg(long, default_value_t = 1)]
    pub threads: i32,
}

/// Runs `alpaca pwm calibrate`: fits the isotonic maps of `p_success` (one per
/// model kind) on real agent episodes, checks them on held-out ones, and stores
/// them in the served model's metadata (replacing that variant's earlier maps).
pub fn run_pwm_calibrate(a: PwmCalibrateArgs) -> anyhow::Result<()> {
    tch::set_num_threads(a.threads.max(1));
    tch::set_num_interop_threads(1);
    if a.scenarios < 10 || a.check_scenarios == 0 {
        bail!("--scenarios must be at least 10 and --check-scenarios at least 1");
    }
    let app = crate::app::get(&a.app)?;
    let dir = a.models.join(&a.app);
    // The file `Forecaster::load_default` serves for this variant.
    let name = [artefact_name(a.stochastic), artefact_name(!a.stochastic)]
        .into_iter()
        .find(|n| super::artefact_paths(&dir, n).1.exists())
        .with_context(|| format!("no world model in {}", dir.display()))?;
    let mut fc = Forecaster::load(app, &dir, name)?;
    let rollouts = a.rollouts.unwrap_or(if a.stochastic { 30 } else { 1 });
    let base = EvalConfig {
        scenarios: a.scenarios,
        samples: a.samples,
        rollouts,
        stochastic: a.stochastic,
        seed: a.seed,
        kinds: parse_kinds(&a.kinds)?,
        ..EvalConfig::default()
    };
    let check = EvalConfig {
        scenarios: a.check_scenarios,
        seed: a.check_seed,
        ..base.clone()
    };
    let pb = progress_bar((a.scenarios + a.check_scenarios) as u64, "pwm calibrate");
    let maps = super::fit_calibration(&fc, &base, &check, &mut |phase, i, _| {
        let off = if phase == "check" { a.scenarios } else { 0 };
        pb.set_position((off + i) as u64);
    })?;
    pb.finish_and_clear();
    let (_, json_path) = super::artefact_paths(&dir, name);
    let text = std::fs::read_to_string(&json_path)
        .with_context(|| format!("reading {}", json_path.display()))?;
    let mut meta: super::ModelMeta =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", json_path.display()))?;
    meta.calibration
        .retain(|m| m.stochastic != a.stochastic || !maps.iter().any(|n| n.kind == m.kind));
    meta.calibration.extend(maps.iter().cloned());
    let tmp = json_path.with_extension("calibrating");
    std::fs::write(&tmp, serde_json::to_string_pretty(&meta)?)
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &json_path)
        .with_context(|| format!("writing {}", json_path.display()))?;
    // Keep the version directory's copy (if any) in step.
    let (_, vjson) = super::artefact_paths(&dir.join("versions").join(&meta.version), name);
    if vjson.exists() {
        std::fs::write(&vjson, serde_json::to_string_pretty(&meta)?)
            .with_context(|| format!("writing {}", vjson.display()))?;
    }
    fc = Forecaster::load(crate::app::get(&a.app)?, &dir, name)?;
    for m in &maps {
        println!(
            "{}",
            serde_json::json!({
                "app": a.app,
                "stochastic": a.stochastic,
                "kind": m.kind,
                "model_version": m.model_version,
                "artefact": json_path.display().to_string(),
                "knots": m.x.len(),
                "fit_scenarios": m.fit_scenarios,
                "fit_seed": m.fit_seed,
                "check_scenarios": m.check_scenarios,
                "check_seed": m.check_seed,
                "check_brier_raw": m.check_brier_raw,
                "check_brier_calibrated": m.check_brier_calibrated,
                "applied": fc.calibration_for(m.kind, a.stochastic).is_some(),
            })
        );
    }
    Ok(())
}

/// Arguments of `alpaca forecast`.
#[derive(Debug, clap::Args)]
pub struct ForecastArgs {
    /// Application id.
    #[arg(long)]
    pub app: String,
    /// JSON-lines file: one scenario per line, or `{"scenario": …, "history": {"states": …, "actions": …}}`.
    #[arg(long)]
    pub scenarios: PathBuf,
    /// Samples per scenario.
    #[arg(long, default_value_t = 100)]
    pub samples: usize,
    /// Steps to forecast (default: the application's horizon).
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Include the sampled trajectories in the output.
    #[arg(long)]
    pub trajectories: bool,
    /// Model family: `vae`, `ensemble` or `baseline`.
    #[arg(long, default_value = "vae")]
    pub kind: String,
    /// The agent in the loop (default: the application's trained agent).
    #[arg(long)]
    pub policy: Option<String>,
    /// Outcome threshold(s), e.g. `time_to_goal<=15` (repeatable).
    #[arg(long = "threshold")]
    pub thresholds: Vec<String>,
    /// Seed of the forecasts (scenario `i` uses seed + i).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Directory of trained artefacts.
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Largest accepted `--samples`.
    #[arg(long, default_value_t = ForecastLimits::default().max_samples)]
    pub max_samples: usize,
    /// libtorch threads.
    #[arg(long, default_value_t = 1)]
    pub threads: i32,
}

/// One input line of `alpaca forecast`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ForecastInput {
    scenario: Scenario,
    #[serde(default)]
    history: Option<HistoryInput>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct HistoryInput {
    states: Vec<Vec<f32>>,
    #[serde(default)]
    actions: Vec<Vec<f32>>,
}

/// Runs `alpaca forecast`.
pub fn run_forecast(a: ForecastArgs) -> anyhow::Result<()> {
    tch::set_num_threads(a.threads.max(1));
    tch::set_num_interop_threads(1);
    let kind: ModelKind = a
        .kind
        .parse()
        .map_err(|e: String| anyhow::anyhow!("invalid kind: {e}"))?;
    let thresholds: Vec<Threshold> = a
        .thresholds
        .iter()
        .map(|t| {
            t.parse()
                .map_err(|e: String| anyhow::anyhow!("invalid threshold: {e}"))
        })
        .collect::<anyhow::Result<_>>()?;
    let app = crate::app::get(&a.app)?;
    let limits = ForecastLimits {
        max_samples: a.max_samples,
        ..ForecastLimits::default()
    };
    let mut cache: [Option<Forecaster>; 2] = [None, None];
    let file = std::fs::File::open(&a.scenarios)
        .with_context(|| format!("opening {}", a.scenarios.display()))?;
    let out = std::io::stdout();
    let mut out = out.lock();
    for (i, line) in std::io::BufReader::new(file).lines().enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let input: ForecastInput = match serde_json::from_str::<ForecastInput>(&line) {
            Ok(v) => v,
            Err(e1) => match serde_json::from_str::<Scenario>(&line) {
                Ok(s) => ForecastInput {
                    scenario: s,
                    history: None,
                },
                Err(e2) => bail!(
                    "line {}: invalid scenario: {e2} (as a request: {e1})",
                    i + 1
                ),
            },
        };
        let slot = usize::from(input.scenario.stochastic);
        if cache[slot].is_none() {
            cache[slot] = Some(
                Forecaster::load_default(app.clone(), &a.models, input.scenario.stochastic)?
                    .with_limits(limits),
            );
        }
        let Some(fc) = cache[slot].as_ref() else {
            bail!("internal: forecaster cache");
        };
        let opts = ForecastOptions {
            samples: a.samples,
            horizon: a.horizon,
            seed: a.seed.wrapping_add(i as u64),
            kind,
            thresholds: thresholds.clone(),
            policy: a.policy.clone(),
            ..Default::default()
        };
        let history = input
            .history
            .as_ref()
            .map(|h| (h.states.as_slice(), h.actions.as_slice()));
        let f = fc
            .forecast_with(&input.scenario, history, &opts)
            .map_err(|e| anyhow::anyhow!("line {}: {e}", i + 1))?;
        let mut v = f.report(a.trajectories);
        if let Some(o) = v.as_object_mut() {
            o.insert("line".into(), serde_json::json!(i + 1));
        }
        writeln!(out, "{v}")?;
    }
    Ok(())
}

/// Arguments of `alpaca bench forecast`.
#[derive(Debug, clap::Args)]
pub struct BenchForecastArgs {
    /// Sizes as SAMPLESxSTEPS, comma separated.
    #[arg(long, default_value = "100x200,1000x200")]
    pub sizes: String,
    /// Timed repetitions per size (median reported).
    #[arg(long, default_value_t = 7)]
    pub reps: usize,
    /// libtorch threads (the Python reference uses the same).
    #[arg(long, default_value_t = 1)]
    pub threads: i32,
    /// Python interpreter with a full `torch==2.15.0` for the reference
    /// (`scripts/bench_forecast.sh` creates `.venv-bench`).
    #[arg(long, default_value = ".venv-bench/bin/python")]
    pub python: PathBuf,
    /// Skip the PyTorch-Python reference.
    #[arg(long)]
    pub no_python: bool,
    /// Which of our configurations to time, comma separated: `ensemble-f32`,
    /// `ensemble-bf16` (skipped on CPUs without native bfloat16), `vae`.
    #[arg(long, default_value = "ensemble-f32,ensemble-bf16,vae")]
    pub kinds: String,
}

fn parse_sizes(s: &str) -> anyhow::Result<Vec<(usize, usize)>> {
    s.split(',')
        .map(|p| {
            let (a, b) = p
                .trim()
                .split_once('x')
                .with_context(|| format!("invalid size `{p}` (expected e.g. 100x200)"))?;
            let n: usize = a
                .parse()
                .with_context(|| format!("invalid samples in `{p}`"))?;
            let t: usize = b
                .parse()
                .with_context(|| format!("invalid steps in `{p}`"))?;
            if n == 0 || t == 0 || n > 100_000 || t > 10_000 {
                bail!("size `{p}` out of range");
            }
            Ok((n, t))
        })
        .collect()
}

/// Runs `alpaca bench forecast`: our rollout (ensemble = the reference's model; vae
/// = ensemble + recurrent VAE) and, in the same run, the PyTorch-Python reference.
pub fn run_bench_forecast(a: BenchForecastArgs) -> anyhow::Result<()> {
    tch::set_num_threads(a.threads.max(1));
    tch::set_num_interop_threads(1);
    let sizes = parse_sizes(&a.sizes)?;
    let configs = a
        .kinds
        .split(',')
        .map(|k| match k.trim() {
            "ensemble-f32" => Ok((ModelKind::Ensemble, Precision::F32)),
            "ensemble-bf16" => Ok((ModelKind::Ensemble, Precision::Bf16)),
            "vae" => Ok((ModelKind::Vae, Precision::Auto)),
            other => bail!(
                "--kinds: unknown configuration `{other}` (expected ensemble-f32, ensemble-bf16, vae)"
            ),
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut py_rows: Vec<serde_json::Value> = Vec::new();
    for &(n, t) in &sizes {
        let mut ours = Vec::new();
        for (kind, precision) in &configs {
            if *precision == Precision::Bf16 && !super::cpu_has_bf16() {
                continue;
            }
            ours.push(super::bench::run(*kind, *precision, n, t, a.reps));
        }
        for r in &ours {
            println!("{}", serde_json::to_string(r)?);
        }
        if a.no_python {
            continue;
        }
        if !a.python.exists() {
            eprintln!(
                "bench: {} not found; run scripts/bench_forecast.sh to create it (skipping the Python reference)",
                a.python.display()
            );
            continue;
        }
        let script = PathBuf::from("scripts/bench_forecast.py");
        let output = std::process::Command::new(&a.python)
            .arg(&script)
            .args(["--samples", &n.to_string(), "--steps", &t.to_string()])
            .args([
                "--reps",
                &a.reps.to_string(),
                "--threads",
                &a.threads.to_string(),
            ])
            .output()
            .with_context(|| format!("running {}", a.python.display()))?;
        if !output.status.success() {
            bail!(
                "python reference failed: {}",
                String::from_utf8_lossy(&output.stderr)
            );
        }
        let text = String::from_utf8_lossy(&output.stdout);
        let Some(row) = text
            .lines()
            .rev()
            .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        else {
            bail!("python reference printed no JSON: {text}");
        };
        println!("{row}");
        let py_ms = row["median_ms"].as_f64().unwrap_or(f64::NAN);
        let py_cpu = row["median_cpu_ms"].as_f64();
        let mut cmp = serde_json::json!({
            "comparison": format!("{n}x{t}"),
            "python_ms": py_ms,
            "python_cpu_ms": py_cpu,
        });
        for r in &ours {
            let label = format!(
                "{}_{}",
                serde_json::to_value(r.kind)?.as_str().unwrap_or("?"),
                serde_json::to_value(r.precision)?.as_str().unwrap_or("?")
            );
            cmp[format!("ms_{label}")] = serde_json::json!(r.median_ms);
            cmp[format!("speedup_{label}")] = serde_json::json!(py_ms / r.median_ms);
            if let (Some(p), Some(c)) = (py_cpu, r.median_cpu_ms) {
                cmp[format!("cpu_speedup_{label}")] = serde_json::json!(p / c);
            }
        }
        println!("{cmp}");
        py_rows.push(row);
    }
    if tch::Cuda::is_available() {
        eprintln!("bench: CUDA is available but this benchmark runs on the CPU only");
    }
    Ok(())
}

/// Arguments of `alpaca pwm diagnose`.
#[derive(Debug, clap::Args)]
pub struct PwmDiagnoseArgs {
    /// Application id.
    #[arg(long)]
    pub app: String,
    /// Stochastic simulator variant (and model).
    #[arg(long)]
    pub stochastic: bool,
    /// Fresh agent episodes.
    #[arg(long, default_value_t = 40)]
    pub episodes: usize,
    /// Seed of the scenario stream.
    #[arg(long, default_value_t = 77_001)]
    pub seed: u64,
    /// Directory of trained artefacts.
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// libtorch threads.
    #[arg(long, default_value_t = 1)]
    pub threads: i32,
}

/// Runs `alpaca pwm diagnose` and prints its report as one JSON object.
pub fn run_pwm_diagnose(a: PwmDiagnoseArgs) -> anyhow::Result<()> {
    tch::set_num_threads(a.threads.max(1));
    tch::set_num_interop_threads(1);
    let app = crate::app::get(&a.app)?;
    let dir = a.models.join(&a.app);
    let model = super::WorldModel::load(&dir, artefact_name(a.stochastic), app.spec())?;
    let cfg = super::DiagConfig {
        episodes: a.episodes,
        stochastic: a.stochastic,
        seed: a.seed,
        ..Default::default()
    };
    let r = super::diagnose(app.as_ref(), &model, &cfg)?;
    println!("{}", serde_json::to_string(&r)?);
    Ok(())
}
