//! Command-line entry points of `competency`: `alpaca assess` (pre-mission GOA of
//! scenarios) and `alpaca bench etgoa` (the ET-GOA δ sweep).

use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, bail};

use super::bench::{
    DetectionRow, DisturbedEpisode, RecordedEpisode, SweepRow, SweepSetup, calibrate_model_error,
    detection, sweep,
};
use super::forecasters::PwmForecaster;
use super::synthetic::{Drift, DriftForecaster};
use super::{
    Calibration, GoaForm, MonitorConfig, OutcomeRequest, ProportionInterval, SurpriseConfig,
    SurpriseMethod, fmt_num, resolve_requests, spec_floors,
};
use crate::app::{Application, EpisodeRequest, Expectations, Scenario, ScenarioRange};
use crate::pwm::ModelKind;

/// Where Monte-Carlo samples come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ForecasterKind {
    /// The probabilistic world models (closed loop with the agent), `models/<app>/pwm*`.
    Pwm,
    /// The application's stochastic simulator and agent (ground truth; mission start only).
    Simulator,
}

/// Confidence-interval kind for probabilities.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum IntervalKind {
    /// Wilson score interval.
    Wilson,
    /// Clopper–Pearson exact interval.
    ClopperPearson,
}

impl From<IntervalKind> for ProportionInterval {
    fn from(k: IntervalKind) -> Self {
        match k {
            IntervalKind::Wilson => ProportionInterval::Wilson,
            IntervalKind::ClopperPearson => ProportionInterval::ClopperPearson,
        }
    }
}

/// Surprise Index estimator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum MethodKind {
    /// Per-dimension Gaussian two-sided tail, minimum over dimensions.
    Gaussian,
    /// Mahalanobis distance with the χ² tail.
    Mahalanobis,
    /// Kernel-density highest-density-region integral.
    Kde,
}

impl From<MethodKind> for SurpriseMethod {
    fn from(k: MethodKind) -> Self {
        match k {
            MethodKind::Gaussian => SurpriseMethod::Gaussian,
            MethodKind::Mahalanobis => SurpriseMethod::Mahalanobis,
            MethodKind::Kde => SurpriseMethod::Kde,
        }
    }
}

/// Combination of the per-dimension Gaussian Surprise-Index tails.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CorrectionKind {
    /// Plain minimum over dimensions (published ET-GOA).
    None,
    /// Šidák: 1 − (1 − min)^k over k dimensions.
    Sidak,
}

impl From<CorrectionKind> for super::DimCorrection {
    fn from(k: CorrectionKind) -> Self {
        match k {
            CorrectionKind::None => super::DimCorrection::None,
            CorrectionKind::Sidak => super::DimCorrection::Sidak,
        }
    }
}

/// Pre-mission competency assessment (GOA) of one or more scenarios.
///
/// Example: `alpaca assess --app pusher --scenario s.json --outcomes success,time_to_goal=15 --samples 100`
#[derive(Debug, clap::Args)]
pub struct AssessArgs {
    /// Application id (`pusher`, `uav`).
    #[arg(long)]
    pub app: String,
    /// A scenario as JSON (one object), or JSON lines with one scenario (or a trajectory
    /// with a `scenario` field) per line.
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,
    /// Outcomes, comma-separated: `metric` (pass/fail), `metric=T` (threshold T) or
    /// `metric=T1:T2:T3@T` (bins cut at T1 < T2 < T3, competency threshold T).
    /// Prefix `raw:` for the scalar GOA form, e.g. `raw:battery_left=20`.
    #[arg(long, value_delimiter = ',', required = true)]
    pub outcomes: Vec<String>,
    /// Monte-Carlo samples per scenario.
    #[arg(long, default_value_t = 100)]
    pub samples: usize,
    /// Confidence level of the intervals.
    #[arg(long, default_value_t = 0.9)]
    pub confidence: f64,
    /// Interval for probabilities.
    #[arg(long, value_enum, default_value = "wilson")]
    pub interval: IntervalKind,
    /// Source of the Monte-Carlo samples.
    #[arg(long, value_enum, default_value = "pwm")]
    pub forecaster: ForecasterKind,
    /// World-model family (`vae`, `ensemble`, `baseline`) with `--forecaster pwm`.
    #[arg(long, default_value = "vae")]
    pub kind: String,
    /// Directory of trained world models.
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Seed of the forecasts.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Policy to assess (`agent` or `random`).
    #[arg(long, default_value = "agent")]
    pub policy: String,
    /// Print the whole assessment as one JSON line per scenario instead of statements.
    #[arg(long)]
    pub json: bool,
    /// Operator expectations as JSON (`{"min_speed":8,"maintain_strategy":"c1.s2","weight":1}`):
    /// the forecast runs the agent under them.
    #[arg(long, value_name = "JSON")]
    pub expectations: Option<String>,
    /// Leave out the strategy outcomes (labelled samples; on by default when
    /// `<models>/<app>/strategy.json` exists).
    #[arg(long)]
    pub no_strategies: bool,
}

/// Parses one `--outcomes` item (see [`AssessArgs::outcomes`]).
pub fn parse_outcome(spec: &str) -> anyhow::Result<OutcomeRequest> {
    let spec = spec.trim();
    let (form, spec) = match spec.strip_prefix("raw:") {
        Some(rest) => (GoaForm::Raw, rest),
        None => (GoaForm::Ordinal, spec),
    };
    let Some((metric, rest)) = spec.split_once('=') else {
        if spec.is_empty() {
            bail!("--outcomes: empty outcome");
        }
        return Ok(OutcomeRequest {
            metric: spec.into(),
            thresholds: vec![],
            threshold: None,
            form,
        });
    };
    let num = |s: &str| -> anyhow::Result<f64> {
        s.trim()
            .parse::<f64>()
            .with_context(|| format!("--outcomes `{spec}`: `{s}` is not a number"))
    };
    let (edges, chosen) = match rest.split_once('@') {
        Some((e, c)) => (e, Some(num(c)?)),
        None => (rest, None),
    };
    let edges: Vec<f64> = edges.split(':').map(num).collect::<anyhow::Result<_>>()?;
    let (thresholds, threshold) = match (edges.len(), chosen) {
        (1, None) => (vec![], Some(edges[0])),
        (_, c) => (edges, c),
    };
    Ok(OutcomeRequest {
        metric: metric.trim().into(),
        thresholds,
        threshold,
        form,
    })
}

fn read_scenarios(path: &PathBuf) -> anyhow::Result<Vec<Scenario>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    if let Ok(s) = serde_json::from_str::<Scenario>(&text) {
        return Ok(vec![s]);
    }
    let mut out = Vec::new();
    for (i, line) in std::io::BufReader::new(text.as_bytes()).lines().enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let v: serde_json::Value = serde_json::from_str(&line)
            .with_context(|| format!("{} line {}: not JSON", path.display(), i + 1))?;
        let v = match v.get("scenario") {
            Some(s) => s.clone(),
            None => v,
        };
        out.push(serde_json::from_value::<Scenario>(v).with_context(|| {
            format!(
                "{} line {}: not a scenario (or a trajectory with one)",
                path.display(),
                i + 1
            )
        })?);
    }
    if out.is_empty() {
        bail!("{}: no scenario found", path.display());
    }
    Ok(out)
}

/// Runs `alpaca assess`: each scenario goes through the same request, validation
/// and assessment as `POST /apps/{app}/assessments` ([`crate::service::assess`]),
/// with the world models of `--models`; scenario `i` (0-based) uses seed `--seed + i`.
pub fn run_assess(args: AssessArgs) -> anyhow::Result<()> {
    use crate::service::assess::{AssessmentRequest, SampleSource, assess as run};
    let app: Arc<dyn Application> = crate::app::get(&args.app)?;
    let requests: Vec<OutcomeRequest> = args
        .outcomes
        .iter()
        .map(|s| parse_outcome(s))
        .collect::<anyhow::Result<_>>()?;
    resolve_requests(&requests, &app.outcome_metrics())?;
    let kind: ModelKind = args
        .kind
        .parse()
        .map_err(|e: String| anyhow::anyhow!("--kind: {e}"))?;
    tch::set_num_threads(1);
    let models = crate::service::ModelRegistry::new(args.models.clone());
    let expectations: Option<crate::service::runs::ExpectationsBody> = args
        .expectations
        .as_deref()
        .map(serde_json::from_str)
        .transpose()
        .map_err(|e| anyhow::anyhow!("--expectations: {e}"))?;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    for (i, scenario) in read_scenarios(&args.scenario)?.into_iter().enumerate() {
        let req = AssessmentRequest {
            scenario,
            outcomes: requests.clone(),
            samples: Some(args.samples),
            confidence: Some(args.confidence),
            interval: Some(args.interval.into()),
            forecaster: match args.forecaster {
                ForecasterKind::Pwm => SampleSource::Pwm,
                ForecasterKind::Simulator => SampleSource::Simulator,
            },
            kind: Some(kind),
            seed: Some(args.seed.wrapping_add(i as u64)),
            policy: Some(args.policy.clone()),
            expectations: expectations.clone(),
            strategies: args.no_strategies.then_some(false),
        };
        let plan = req
            .plan(app.clone())
            .with_context(|| format!("scenario {}", i + 1))?;
        let result = run(&models, &plan).with_context(|| format!("scenario {}", i + 1))?;
        let (a, secs) = (&result.assessment, result.seconds);
        if args.json {
            let line = serde_json::json!({
                "app": args.app, "scenario": plan.scenario, "forecaster": format!("{:?}", args.forecaster).to_lowercase(),
                "seconds": secs, "assessment": a, "model_version": result.model_version,
                "expectations": result.expectations, "strategy_outcomes": result.strategy_outcomes,
            });
            writeln!(out, "{line}")?;
        } else {
            writeln!(
                out,
                "# scenario {} (seed {}), {} samples from the {:?} forecaster, {:.2} s",
                i + 1,
                plan.scenario.seed,
                a.n_samples,
                args.forecaster,
                secs
            )?;
            for s in &a.statements {
                writeln!(out, "{s}")?;
            }
            for c in result.strategy_outcomes["categories"]
                .as_array()
                .into_iter()
                .flatten()
            {
                for s in c["strategies"].as_array().into_iter().flatten() {
                    writeln!(out, "{}", s["statement"].as_str().unwrap_or_default())?;
                }
            }
        }
    }
    Ok(())
}

/// ET-GOA δ sweep: replays episodes through ET-GOA for each δ and through periodic GOA,
/// printing per δ the re-assessments, compute time and MSE from periodic GOA.
#[derive(Debug, clap::Args)]
pub struct BenchEtgoaArgs {
    /// Applications, comma-separated (`pusher`, `uav`, or `synthetic` for the built-in drift system).
    #[arg(long, value_delimiter = ',', default_value = "pusher,uav")]
    pub apps: Vec<String>,
    /// Thresholds δ to sweep.
    #[arg(long, value_delimiter = ',', default_value = "0.01,0.02,0.05,0.1,0.2")]
    pub deltas: Vec<f64>,
    /// Episodes per application.
    #[arg(long, default_value_t = 4)]
    pub episodes: usize,
    /// Monte-Carlo samples per forecast.
    #[arg(long, default_value_t = 100)]
    pub samples: usize,
    /// Surprise Index estimator.
    #[arg(long, value_enum, default_value = "gaussian")]
    pub method: MethodKind,
    /// Period of the periodic reference, in steps.
    #[arg(long, default_value_t = 1)]
    pub period: usize,
    /// Outcomes to assess (same syntax as `alpaca assess --outcomes`).
    #[arg(long, value_delimiter = ',', default_value = "success")]
    pub outcomes: Vec<String>,
    /// Seed of the episodes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// σ floor of each state dimension as a fraction of its nominal range (`Spec`).
    #[arg(long, default_value_t = 0.01)]
    pub floor_frac: f64,
    /// Policy that plays the observed episodes (the world models forecast the application's agent).
    #[arg(long, default_value = "agent")]
    pub policy: String,
    /// Play the observed episodes on the stochastic simulator variant.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub stochastic: bool,
    /// World-model family.
    #[arg(long, default_value = "vae")]
    pub kind: String,
    /// Directory of trained world models.
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Combination of the per-dimension Gaussian tails (`none`: plain minimum, published; `sidak`).
    #[arg(long, value_enum, default_value = "none")]
    pub correction: CorrectionKind,
    /// First calibrate the world model's extra forecast error on this many held-out
    /// episodes (other scenarios than the swept ones); 0 = use the stored calibration
    /// when there is one (see `--no-calibration`).
    #[arg(long, default_value_t = 0)]
    pub calibration_episodes: usize,
    /// Calibration forecasts start at every k-th step.
    #[arg(long, default_value_t = 5)]
    pub calibration_stride: usize,
    /// Write the calibration here (JSON; `models/<app>/etgoa-calibration.json` is what
    /// live sessions load). With several apps, `{app}` in the path is replaced.
    #[arg(long)]
    pub calibration_out: Option<PathBuf>,
    /// Use a stored calibration (`{app}` replaced) instead of calibrating.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Do not inflate the SI with the application's stored calibration
    /// (`<models>/<app>/etgoa-calibration.json`, which live sessions load and this
    /// benchmark uses by default when it matches the served world model).
    #[arg(long, conflicts_with_all = ["calibration", "calibration_episodes"])]
    pub no_calibration: bool,
    /// Also replay each episode with a disturbance injected at a random step in the
    /// first half (a push of the Pusher's ball, a gust on the UAV, in a random
    /// horizontal direction) and report how often ET-GOA re-assesses within
    /// `--detect-within` steps, against the same window of the undisturbed twin.
    #[arg(long)]
    pub disturb: bool,
    /// Size of the disturbance's velocity change in m/s (default: 1.0 for the Pusher's
    /// ball — a third of its velocity range —, 8.0 for the UAV — a strong gust).
    #[arg(long)]
    pub disturb_speed: Option<f32>,
    /// Detection window in steps after the disturbance.
    #[arg(long, default_value_t = 3)]
    pub detect_within: usize,
    /// With `--disturb`: skip the δ sweep against periodic GOA (its two periodic
    /// replays are the expensive part) and print only the detection table, whose
    /// undisturbed twins give the trigger share.
    #[arg(long)]
    pub detection_only: bool,
}

fn print_rows(rows: &[SweepRow]) -> anyhow::Result<()> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    for r in rows {
        writeln!(out, "{}", serde_json::to_string(r)?)?;
    }
    let mut err = std::io::stderr().lock();
    writeln!(
        err,
        "{:<10} {:<9} {:>6} {:>6} {:>8} {:>8} {:>9} {:>7} {:>9} {:>9}",
        "app",
        "mode",
        "delta",
        "steps",
        "re-assm",
        "fewer%",
        "seconds",
        "t-ratio",
        "mse",
        "noise-mse"
    )?;
    for r in rows {
        writeln!(
            err,
            "{:<10} {:<9} {:>6} {:>6} {:>8} {:>8.1} {:>9.3} {:>7.3} {:>9.5} {:>9.5}",
            r.app,
            r.mode,
            r.delta.map(|d| d.to_string()).unwrap_or_else(|| "-".into()),
            r.steps,
            r.reassessments,
            r.fewer_than_periodic_pct,
            r.seconds,
            r.time_ratio,
            r.mse,
            r.periodic_noise_mse
        )?;
    }
    Ok(())
}

/// Runs `alpaca bench etgoa`.
pub fn run_bench_etgoa(args: BenchEtgoaArgs) -> anyhow::Result<()> {
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let requests: Vec<OutcomeRequest> = args
        .outcomes
        .iter()
        .map(|s| parse_outcome(s))
        .collect::<anyhow::Result<_>>()?;
    let base = MonitorConfig {
        samples: args.samples,
        surprise: SurpriseConfig {
            method: args.method.into(),
            correction: args.correction.into(),
            ..SurpriseConfig::default()
        },
        ..MonitorConfig::default()
    };
    base.validate()?;
    if args
        .disturb_speed
        .is_some_and(|v| !(v.is_finite() && v > 0.0))
    {
        bail!("--disturb-speed must be a positive number of m/s");
    }
    if args.disturb && args.detect_within == 0 {
        bail!("--detect-within must be at least 1");
    }
    if args.detection_only && !(args.disturb || args.disturb_speed.is_some()) {
        bail!("--detection-only needs --disturb (or --disturb-speed)");
    }
    for app in &args.apps {
        let (rows, detect) = match app.as_str() {
            "synthetic" => (bench_synthetic(&args, &requests, &base)?, Vec::new()),
            other => bench_app(other, &args, &requests, &base)?,
        };
        print_rows(&rows)?;
        print_detection(&rows, &detect)?;
    }
    Ok(())
}

/// Prints the disturbance-detection rows (JSON lines on stdout, a table on stderr)
/// beside the undisturbed trigger share of the sweep row with the same δ.
fn print_detection(rows: &[SweepRow], detect: &[DetectionRow]) -> anyhow::Result<()> {
    if detect.is_empty() {
        return Ok(());
    }
    let mut out = std::io::stdout().lock();
    for d in detect {
        writeln!(out, "{}", serde_json::to_string(d)?)?;
    }
    let mut err = std::io::stderr().lock();
    writeln!(
        err,
        "{:<10} {:>6} {:>9} {:>10} {:>9} {:>9} {:>9} {:>10}",
        "app", "delta", "trig/step", "twin-trig", "disturbed", "detected", "twin", "mean-delay"
    )?;
    for d in detect {
        let share = rows
            .iter()
            .find(|r| r.delta == Some(d.delta))
            .map_or("-".to_string(), |r| {
                format!(
                    "{:.1}%",
                    100.0 * r.reassessments as f64 / r.steps.max(1) as f64
                )
            });
        let twin_share = 100.0 * d.twin_reassessments as f64 / d.twin_steps.max(1) as f64;
        writeln!(
            err,
            "{:<10} {:>6} {:>9} {:>9.1}% {:>9} {:>8.1}% {:>8.1}% {:>10}",
            d.app,
            d.delta,
            share,
            twin_share,
            d.episodes,
            100.0 * d.detection_rate,
            100.0 * d.twin_rate,
            d.mean_delay
                .map(|v| format!("{v:.2}"))
                .unwrap_or_else(|| "-".into())
        )?;
    }
    Ok(())
}

/// Plays `--episodes` episodes of a real application on its simulator, then sweeps δ
/// with world-model forecasts.
fn bench_app(
    id: &str,
    args: &BenchEtgoaArgs,
    requests: &[OutcomeRequest],
    base: &MonitorConfig,
) -> anyhow::Result<(Vec<SweepRow>, Vec<DetectionRow>)> {
    tch::set_num_threads(1);
    let app = crate::app::get(id)?;
    let spec = app.spec().clone();
    let resolved = resolve_requests(requests, &app.outcome_metrics())?;
    let kind: ModelKind = args
        .kind
        .parse()
        .map_err(|e: String| anyhow::anyhow!("--kind: {e}"))?;
    let model = PwmForecaster::load_default(app.clone(), &args.models, args.stochastic)?;
    let scenarios = crate::service::episodes::sample_scenarios(
        app.as_ref(),
        args.episodes,
        args.seed,
        &ScenarioRange::default(),
        args.stochastic,
    )?;
    let mut rows: Vec<SweepRow> = Vec::new();
    let mut episodes = Vec::new();
    for s in &scenarios {
        let req = EpisodeRequest {
            scenario: s.clone(),
            policy: args.policy.clone(),
            expectations: Expectations::default(),
        };
        let t = crate::app::run_episode(app.as_ref(), &req)?;
        episodes.push((
            s.clone(),
            RecordedEpisode {
                states: t.states,
                tasks: t.tasks,
                actions: t.actions,
            },
        ));
    }
    let mut cfg = base.clone();
    cfg.surprise = cfg.surprise.with_spec(&spec);
    cfg.surprise.sigma_floor = spec_floors(&spec, args.floor_frac);
    let app_path = |p: &PathBuf| PathBuf::from(p.to_string_lossy().replace("{app}", id));
    if let Some(path) = &args.calibration {
        let cal = Calibration::read(&app_path(path))?;
        if cal.app != id {
            bail!("--calibration: the file is for `{}`, not `{id}`", cal.app);
        }
        cfg.surprise.model_error = cal.model_error;
    } else if args.calibration_episodes > 0 {
        let t0 = std::time::Instant::now();
        let cal_scenarios = crate::service::episodes::sample_scenarios(
            app.as_ref(),
            args.calibration_episodes,
            args.seed.wrapping_add(1_000_003),
            &ScenarioRange::default(),
            args.stochastic,
        )?;
        let mut cal_eps = Vec::new();
        for s in &cal_scenarios {
            let t = crate::app::run_episode(
                app.as_ref(),
                &EpisodeRequest {
                    scenario: s.clone(),
                    policy: args.policy.clone(),
                    expectations: Expectations::default(),
                },
            )?;
            cal_eps.push(RecordedEpisode {
                states: t.states,
                tasks: t.tasks,
                actions: t.actions,
            });
        }
        let model_error = calibrate_model_error(
            &cal_eps,
            |i| {
                Ok(PwmForecaster::new(
                    model.clone(),
                    cal_scenarios[i].clone(),
                    kind,
                    args.seed ^ 0xCA11_u64 ^ (i as u64) << 40,
                ))
            },
            args.samples,
            args.calibration_stride,
            spec.horizon,
        )?;
        let version = model.lock().meta().version.clone();
        let cal = Calibration {
            app: id.to_string(),
            model_version: version,
            episodes: cal_eps.len(),
            samples: args.samples,
            stride: args.calibration_stride,
            model_error,
        };
        let first = cal.model_error.first().cloned().unwrap_or_default();
        let last = cal.model_error.last().cloned().unwrap_or_default();
        eprintln!(
            "# {id}: calibrated on {} held-out episodes in {:.1} s; extra error at lead 1 / lead {}+ per dim: {} / {}",
            cal.episodes,
            t0.elapsed().as_secs_f64(),
            cal.model_error.len(),
            first
                .iter()
                .map(|v| fmt_num(*v))
                .collect::<Vec<_>>()
                .join(","),
            last.iter()
                .map(|v| fmt_num(*v))
                .collect::<Vec<_>>()
                .join(",")
        );
        if let Some(out) = &args.calibration_out {
            let out = app_path(out);
            std::fs::write(&out, serde_json::to_string_pretty(&cal)?)
                .with_context(|| format!("writing {}", out.display()))?;
        }
        cfg.surprise.model_error = cal.model_error;
    } else if !args.no_calibration {
        // What a live session does: the application's stored calibration when it was
        // measured on the model being served.
        let path = Calibration::default_path(&args.models, id);
        if path.exists() {
            let cal = Calibration::read(&path)?;
            let version = model.lock().meta().version.clone();
            if cal.app == id && cal.model_version == version {
                eprintln!(
                    "# {id}: using the stored calibration {} (--no-calibration for the published, uninflated SI)",
                    path.display()
                );
                cfg.surprise.model_error = cal.model_error;
            } else {
                eprintln!(
                    "# {id}: {} was measured on `{}`, not the served `{version}`: not used",
                    path.display(),
                    cal.model_version
                );
            }
        }
    }
    // One sweep per episode (each has its own scenario), merged into one row per δ.
    let sweep_episodes = if args.detection_only {
        &[][..]
    } else {
        &episodes[..]
    };
    for (i, (scenario, ep)) in sweep_episodes.iter().enumerate() {
        let setup = SweepSetup {
            app: id,
            spec: &spec,
            requests: &resolved,
            base: &cfg,
            episodes: std::slice::from_ref(ep),
            deltas: &args.deltas,
            period: args.period,
        };
        let part = sweep(setup, |seed| {
            Ok(PwmForecaster::new(
                model.clone(),
                scenario.clone(),
                kind,
                seed ^ (i as u64) << 32,
            ))
        })?;
        merge_rows(&mut rows, part);
    }
    let mut detect: Vec<DetectionRow> = Vec::new();
    if args.disturb || args.disturb_speed.is_some() {
        let speed = args
            .disturb_speed
            .unwrap_or(if id == "uav" { 8.0 } else { 1.0 });
        let dims = if id == "uav" { 3 } else { 2 };
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed ^ 0xD157);
        for (i, (scenario, twin)) in episodes.iter().enumerate() {
            let len = twin.actions.len();
            if len < 8 {
                continue;
            }
            let at = rng.random_range(len / 4..=len / 2);
            let theta = rng.random_range(0.0..std::f32::consts::TAU);
            let mut delta_v = vec![speed * theta.cos(), speed * theta.sin()];
            delta_v.resize(dims, 0.0);
            let t = crate::app::run_episode_disturbed(
                app.as_ref(),
                &EpisodeRequest {
                    scenario: scenario.clone(),
                    policy: args.policy.clone(),
                    expectations: Expectations::default(),
                },
                at,
                &crate::app::Disturbance { delta_v },
            )?;
            let ep = DisturbedEpisode {
                disturbed: RecordedEpisode {
                    states: t.states,
                    tasks: t.tasks,
                    actions: t.actions,
                },
                twin: twin.clone(),
                at,
            };
            let setup = SweepSetup {
                app: id,
                spec: &spec,
                requests: &resolved,
                base: &cfg,
                episodes: &[],
                deltas: &args.deltas,
                period: args.period,
            };
            let part = detection(
                setup,
                std::slice::from_ref(&ep),
                args.detect_within,
                |seed| {
                    Ok(PwmForecaster::new(
                        model.clone(),
                        scenario.clone(),
                        kind,
                        seed ^ (i as u64) << 32,
                    ))
                },
            )?;
            merge_detection(&mut detect, part);
        }
    }
    Ok((rows, detect))
}

/// Adds per-episode detection rows into running totals.
fn merge_detection(total: &mut Vec<DetectionRow>, part: Vec<DetectionRow>) {
    if total.is_empty() {
        *total = part;
        return;
    }
    for (t, p) in total.iter_mut().zip(part) {
        let delays = t.mean_delay.map_or(0.0, |m| m * t.detected as f64)
            + p.mean_delay.map_or(0.0, |m| m * p.detected as f64);
        t.episodes += p.episodes;
        t.detected += p.detected;
        t.twin_detected += p.twin_detected;
        t.twin_steps += p.twin_steps;
        t.twin_reassessments += p.twin_reassessments;
        let n = t.episodes.max(1) as f64;
        t.detection_rate = t.detected as f64 / n;
        t.twin_rate = t.twin_detected as f64 / n;
        t.mean_delay = (t.detected > 0).then(|| delays / t.detected as f64);
    }
}

/// Adds per-episode sweep rows into running totals (MSEs weighted by steps).
fn merge_rows(total: &mut Vec<SweepRow>, part: Vec<SweepRow>) {
    if total.is_empty() {
        *total = part;
        return;
    }
    for (t, p) in total.iter_mut().zip(part) {
        let (a, b) = (t.steps as f64, p.steps as f64);
        t.mse = (t.mse * a + p.mse * b) / (a + b).max(1.0);
        t.periodic_noise_mse =
            (t.periodic_noise_mse * a + p.periodic_noise_mse * b) / (a + b).max(1.0);
        t.episodes += p.episodes;
        t.steps += p.steps;
        t.reassessments += p.reassessments;
        t.seconds += p.seconds;
    }
    let per_seconds = total.first().map_or(0.0, |r| r.seconds);
    for t in total.iter_mut() {
        t.fewer_than_periodic_pct = if t.steps == 0 {
            0.0
        } else {
            100.0 * (1.0 - t.reassessments as f64 / t.steps as f64)
        };
        t.time_ratio = if per_seconds > 0.0 {
            t.seconds / per_seconds
        } else {
            0.0
        };
    }
}

/// Synthetic episodes: half undisturbed, half pushed back once at a random step.
fn bench_synthetic(
    args: &BenchEtgoaArgs,
    requests: &[OutcomeRequest],
    base: &MonitorConfig,
) -> anyhow::Result<Vec<SweepRow>> {
    use rand::{Rng, SeedableRng};
    let sys = Drift::default();
    let resolved = resolve_requests(requests, &sys.metrics())?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
    let episodes: Vec<RecordedEpisode> = (0..args.episodes)
        .map(|i| {
            let push = (i % 2 == 1).then(|| {
                (
                    rng.random_range(5..sys.horizon - 5),
                    -rng.random_range(3.0..10.0f32),
                )
            });
            let states = sys.simulate(push, Some(args.seed.wrapping_add(i as u64)));
            RecordedEpisode {
                tasks: vec![vec![]; states.len()],
                actions: vec![vec![]; states.len() - 1],
                states,
            }
        })
        .collect();
    let spec = sys.spec();
    let setup = SweepSetup {
        app: "synthetic",
        spec: &spec,
        requests: &resolved,
        base,
        episodes: &episodes,
        deltas: &args.deltas,
        period: args.period,
    };
    Ok(sweep(setup, |s| Ok(DriftForecaster::new(sys.clone(), s)))?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outcome_specs_parse() {
        let r = parse_outcome("success").unwrap();
        assert_eq!(
            (r.metric.as_str(), r.thresholds.len(), r.threshold),
            ("success", 0, None)
        );
        let r = parse_outcome("time_to_goal=15").unwrap();
        assert_eq!((r.thresholds.clone(), r.threshold), (vec![], Some(15.0)));
        let r = parse_outcome("distance=20:30:40@30").unwrap();
        assert_eq!(
            (r.thresholds.clone(), r.threshold),
            (vec![20.0, 30.0, 40.0], Some(30.0))
        );
        let r = parse_outcome("raw:battery_left=20").unwrap();
        assert_eq!(r.form, GoaForm::Raw);
        assert!(parse_outcome("x=abc").is_err());
        assert!(parse_outcome("").is_err());
    }
}
