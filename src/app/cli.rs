//! Command-line entry points of the application layer: `simulate`, `render`,
//! `export`, `train-agent` and `bench sim`.
//!
//! Everything here is application-agnostic: it resolves `--app` through
//! [`crate::app::get`] and talks to the [`Application`] trait only, so every
//! registered application gets these commands unchanged.

use std::io::{BufRead, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, bail};
use serde_json::{Value, json};

use super::{
    Application, EpisodeRequest, Expectations, Scenario, ScenarioRange, TrainOptions, Trajectory,
    get, run_episode, run_episodes_parallel,
};
use crate::service::episodes::{EpisodesRequest, sample_scenarios};

/// Arguments of `simulate`.
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// Application id (`alpaca simulate --app pusher`).
    #[arg(long)]
    pub app: String,
    /// Policy: `agent` (the trained default), `random`, or an application-specific one.
    #[arg(long, default_value = "agent")]
    pub policy: String,
    /// Number of episodes to sample (ignored with --scenarios).
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    pub episodes: i64,
    /// Seed of the scenario sampler (each scenario gets its own seed from it).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Use the stochastic variant of the simulator.
    #[arg(long)]
    pub stochastic: bool,
    /// Scenarios to run, one JSON object per line (a Scenario, or a trajectory with a `scenario` field).
    #[arg(long, value_name = "FILE.jsonl")]
    pub scenarios: Option<PathBuf>,
    /// A ScenarioRange as JSON (`{"params":{"ball_radius":{"min":0.01,"max":0.02}}}`,
    /// or the bare `params` map), overlaid on the application's default range.
    #[arg(long, value_name = "JSON")]
    pub range: Option<String>,
    /// A named condition of the application (its range is overlaid after --range).
    #[arg(long, value_name = "NAME")]
    pub condition: Option<String>,
    /// Operator expectation: minimum speed (m/s) for the agent.
    #[arg(long, value_name = "V", allow_negative_numbers = true)]
    pub expect_min_speed: Option<f32>,
    /// Operator expectations as JSON (`{"min_speed":12,"strategy":"...","weight":1}`).
    #[arg(long, value_name = "JSON")]
    pub expectations: Option<String>,
    /// Write the episodes here (JSON lines); default: stdout.
    #[arg(long, value_name = "FILE.jsonl")]
    pub out: Option<PathBuf>,
    /// Print counts, success rate, end reasons and behaviour patterns to stderr.
    #[arg(long)]
    pub summary: bool,
    /// Do not write the episodes (useful with --summary).
    #[arg(long)]
    pub no_output: bool,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

/// Parses a ScenarioRange from JSON: either `{"params": {...}}` or the bare map.
pub fn parse_range(text: &str) -> anyhow::Result<ScenarioRange> {
    let v: Value = serde_json::from_str(text).context("--range: not valid JSON")?;
    let v = if v.get("params").is_some() {
        v
    } else {
        json!({ "params": v })
    };
    serde_json::from_value(v)
        .context("--range: expected {\"params\": {\"name\": {\"min\": .., \"max\": ..}}}")
}

/// Builds the operator expectations from `--expectations` and `--expect-min-speed`.
pub fn parse_expectations(
    json_text: Option<&str>,
    min_speed: Option<f32>,
) -> anyhow::Result<Expectations> {
    let mut e: Expectations = match json_text {
        Some(t) => {
            serde_json::from_str(t).context("--expectations: invalid JSON for Expectations")?
        }
        None => Expectations::default(),
    };
    if let Some(v) = min_speed {
        e.min_speed = Some(v);
    }
    e.validate()?;
    Ok(e)
}

/// Reads scenarios from a JSON-lines file (Scenario objects or trajectories).
pub fn read_scenarios(path: &Path) -> anyhow::Result<Vec<Scenario>> {
    let f = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in std::io::BufReader::new(f).lines().enumerate() {
        let line = line.with_context(|| format!("{}: read error", path.display()))?;
        if line.trim().is_empty() {
            continue;
        }
        let v: Value = serde_json::from_str(&line)
            .with_context(|| format!("{} line {}: not JSON", path.display(), i + 1))?;
        let v = v.get("scenario").cloned().unwrap_or(v);
        let s: Scenario = serde_json::from_value(v)
            .with_context(|| format!("{} line {}: not a scenario", path.display(), i + 1))?;
        out.push(s);
    }
    Ok(out)
}

/// Reads trajectories from a JSON-lines file.
pub fn read_trajectories(path: &Path) -> anyhow::Result<Vec<Trajectory>> {
    let f = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in std::io::BufReader::new(f).lines().enumerate() {
        let line = line.with_context(|| format!("{}: read error", path.display()))?;
        if line.trim().is_empty() {
            continue;
        }
        out.push(
            serde_json::from_str(&line)
                .with_context(|| format!("{} line {}: not a trajectory", path.display(), i + 1))?,
        );
    }
    Ok(out)
}

/// The range of `--range` overlaid with the named condition's range.
pub fn resolve_range(
    app: &dyn Application,
    range: Option<&str>,
    condition: Option<&str>,
) -> anyhow::Result<ScenarioRange> {
    let r = range.map(parse_range).transpose()?;
    Ok(crate::service::episodes::resolve_range(app, r, condition)?)
}

fn with_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> anyhow::Result<T> {
    if threads == 0 {
        return Ok(f());
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    Ok(pool.install(f))
}

/// Runs `simulate`.
pub fn run_simulate(args: SimulateArgs) -> anyhow::Result<()> {
    let app = get(&args.app)
        .map_err(|e| anyhow::anyhow!("invalid app: {e} (known: {})", known_apps()))?;
    let expectations = parse_expectations(args.expectations.as_deref(), args.expect_min_speed)?;
    // The same request `POST …/episodes` takes, validated by the same code.
    let mut req = EpisodesRequest {
        policy: args.policy.clone(),
        episodes: Some(args.episodes),
        seed: args.seed,
        stochastic: args.stochastic,
        expectations: Some(expectations),
        store: false,
        ..EpisodesRequest::default()
    };
    match &args.scenarios {
        Some(path) => {
            let s = read_scenarios(path)?;
            for (i, sc) in s.iter().enumerate() {
                app.validate_scenario(sc)
                    .with_context(|| format!("{} line {}", path.display(), i + 1))?;
            }
            if s.is_empty() {
                bail!("{}: no scenarios", path.display());
            }
            req.scenarios = Some(s);
        }
        None => {
            if args.episodes < 1 {
                bail!(
                    "invalid episodes: must be a positive integer, got {}",
                    args.episodes
                );
            }
            req.range = args.range.as_deref().map(parse_range).transpose()?;
            req.condition = args.condition.clone();
        }
    }
    let plan = req.plan(app.clone())?;
    let trajs = with_threads(args.threads, || plan.run())??;
    if !args.no_output {
        let sink: Box<dyn Write> = match &args.out {
            Some(p) => Box::new(
                std::fs::File::create(p)
                    .with_context(|| format!("cannot create {}", p.display()))?,
            ),
            None => Box::new(std::io::stdout().lock()),
        };
        let mut w = BufWriter::new(sink);
        for t in &trajs {
            serde_json::to_writer(&mut w, t)?;
            w.write_all(b"\n")?;
        }
        w.flush()?;
    }
    if args.summary {
        eprintln!(
            "{}",
            serde_json::to_string_pretty(&crate::service::episodes::summarize(
                app.as_ref(),
                &trajs
            ))?
        );
    }
    Ok(())
}

fn known_apps() -> String {
    super::registry()
        .iter()
        .map(|a| a.spec().app.clone())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Arguments of `render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// Trajectories (JSON lines, as written by `simulate`).
    #[arg(long, value_name = "FILE.jsonl")]
    pub input: PathBuf,
    /// Which line to draw (0-based).
    #[arg(long, default_value_t = 0)]
    pub index: usize,
    /// Output SVG file (default: stdout).
    #[arg(long, value_name = "FILE.svg")]
    pub out: Option<PathBuf>,
}

/// Runs `render`.
pub fn run_render(args: RenderArgs) -> anyhow::Result<()> {
    let trajs = read_trajectories(&args.input)?;
    let Some(t) = trajs.get(args.index) else {
        bail!(
            "invalid index: {} but {} has {} trajectories",
            args.index,
            args.input.display(),
            trajs.len()
        );
    };
    let app = get(&t.app)?;
    let svg = app.render_svg(t);
    match &args.out {
        Some(p) => {
            std::fs::write(p, svg).with_context(|| format!("cannot write {}", p.display()))?
        }
        None => println!("{svg}"),
    }
    Ok(())
}

/// Arguments of `train-agent`.
#[derive(Debug, clap::Args)]
pub struct TrainAgentArgs {
    /// Application id.
    #[arg(long)]
    pub app: String,
    /// Output file for the weights (default: the application's models/<app>/ file).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Outer iterations (e.g. DAgger rounds); 0 = the application's default.
    #[arg(long, default_value_t = 0)]
    pub iterations: usize,
    /// Episodes per iteration; 0 = the application's default.
    #[arg(long, default_value_t = 0)]
    pub episodes: usize,
    /// Gradient epochs per iteration; 0 = the application's default.
    #[arg(long, default_value_t = 0)]
    pub epochs: usize,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Only re-derive the batch policy (the agent's copy used in world-model
    /// forecasts) from the current agent.
    #[arg(long)]
    pub batch_policy_only: bool,
}

/// Runs `train-agent` through the application's [`Learned::train_agent`](crate::app::Learned::train_agent) hook.
pub fn run_train_agent(args: TrainAgentArgs) -> anyhow::Result<()> {
    let app = crate::app::learned(&args.app)
        .map_err(|e| anyhow::anyhow!("invalid app: {e} (known: {})", known_apps()))?;
    let opts = TrainOptions {
        out: args.out,
        seed: args.seed,
        iterations: args.iterations,
        episodes: args.episodes,
        epochs: args.epochs,
        threads: args.threads,
        batch_policy_only: args.batch_policy_only,
    };
    let report = app.train_agent(&opts)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// Arguments of `bench sim`.
#[derive(Debug, clap::Args)]
pub struct BenchSimArgs {
    /// Application id.
    #[arg(long)]
    pub app: String,
    /// Episodes per measurement.
    #[arg(long, default_value_t = 100, allow_negative_numbers = true)]
    pub episodes: i64,
    /// Seed of the scenarios.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Policies to measure (comma-separated).
    #[arg(long, default_value = "random,agent")]
    pub policies: String,
    /// Threads for the all-cores measurement (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

struct Measured {
    steps: usize,
    episodes: usize,
    secs: f64,
}

fn measure(
    app: &dyn Application,
    reqs: &[EpisodeRequest],
    parallel: bool,
) -> anyhow::Result<Measured> {
    let t0 = Instant::now();
    let trajs: Vec<Trajectory> = if parallel {
        run_episodes_parallel(app, reqs)
            .into_iter()
            .collect::<Result<_, _>>()?
    } else {
        reqs.iter()
            .map(|r| run_episode(app, r))
            .collect::<Result<_, _>>()?
    };
    let secs = t0.elapsed().as_secs_f64();
    Ok(Measured {
        steps: trajs.iter().map(|t| t.len()).sum(),
        episodes: trajs.len(),
        secs,
    })
}

/// Runs `bench sim`: control steps/s on one core and episodes/s on all cores, per policy.
pub fn run_bench_sim(args: BenchSimArgs) -> anyhow::Result<()> {
    let app: Arc<dyn Application> = get(&args.app)
        .map_err(|e| anyhow::anyhow!("invalid app: {e} (known: {})", known_apps()))?;
    if args.episodes < 1 {
        bail!(
            "invalid episodes: must be a positive integer, got {}",
            args.episodes
        );
    }
    let scenarios = sample_scenarios(
        app.as_ref(),
        args.episodes as usize,
        args.seed,
        &ScenarioRange::default(),
        false,
    )?;
    let horizon = app.spec().horizon as f64;
    let threads = if args.threads == 0 {
        rayon::current_num_threads()
    } else {
        args.threads
    };
    let mut rows = Vec::new();
    for policy in args
        .policies
        .split(',')
        .map(str::trim)
        .filter(|p| !p.is_empty())
    {
        app.agent(policy)?;
        let reqs: Vec<EpisodeRequest> = scenarios
            .iter()
            .map(|s| EpisodeRequest {
                scenario: s.clone(),
                policy: policy.to_string(),
                expectations: Expectations::default(),
            })
            .collect();
        // Warm-up (page-in, lazy model load), then one core, then all cores.
        measure(app.as_ref(), &reqs[..reqs.len().min(3)], false)?;
        let one = measure(app.as_ref(), &reqs, false)?;
        let all = with_threads(threads, || measure(app.as_ref(), &reqs, true))??;
        let sps = one.steps as f64 / one.secs;
        let row = json!({
            "policy": policy,
            "episodes": one.episodes,
            "mean_steps_per_episode": (one.steps as f64 / one.episodes as f64 * 10.0).round() / 10.0,
            "one_core_steps_per_s": sps.round(),
            "one_core_ms_per_episode": (one.secs / one.episodes as f64 * 1e3 * 1000.0).round() / 1000.0,
            "one_core_ms_per_horizon_episode": (horizon / sps * 1e3 * 1000.0).round() / 1000.0,
            "all_cores_threads": threads,
            "all_cores_episodes_per_s": (all.episodes as f64 / all.secs * 10.0).round() / 10.0,
            "all_cores_steps_per_s": (all.steps as f64 / all.secs).round(),
        });
        println!("{}", serde_json::to_string(&row)?);
        rows.push(row);
    }
    Ok(())
}

/// Arguments of `export`.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// Trajectories (JSON lines, as written by `simulate`).
    #[arg(long, value_name = "FILE.jsonl")]
    pub input: PathBuf,
    /// Output directory (created): `metadata.json` + `episodes/episode_<i>.json`.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Dataset id written into the metadata (default: `<app>/alpaca-v0`).
    #[arg(long)]
    pub dataset_id: Option<String>,
}

/// A Gymnasium `Box` space description of named dimensions.
fn box_space(dims: &[super::Dim]) -> Value {
    json!({
        "type": "Box",
        "dtype": "float32",
        "shape": [dims.len()],
        "low": dims.iter().map(|d| d.low).collect::<Vec<_>>(),
        "high": dims.iter().map(|d| d.high).collect::<Vec<_>>(),
        "names": dims.iter().map(|d| d.name.clone()).collect::<Vec<_>>(),
    })
}

pub use super::gymnasium::minari_episode;

/// Runs `export`.
pub fn run_export(args: ExportArgs) -> anyhow::Result<()> {
    let trajs = read_trajectories(&args.input)?;
    let Some(first) = trajs.first() else {
        bail!(
            "invalid input: {} holds no trajectories",
            args.input.display()
        );
    };
    let app = get(&first.app)?;
    if let Some(bad) = trajs.iter().position(|t| t.app != first.app) {
        bail!(
            "invalid input: line {} is from app `{}`, expected `{}`",
            bad + 1,
            trajs[bad].app,
            first.app
        );
    }
    let spec = app.spec();
    let dir = args.out.join("episodes");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for (i, t) in trajs.iter().enumerate() {
        let p = dir.join(format!("episode_{i}.json"));
        std::fs::write(&p, serde_json::to_vec(&minari_episode(i, t))?)
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    let mut obs_dims = spec.state.clone();
    obs_dims.extend(spec.task.iter().cloned());
    let meta = json!({
        "dataset_id": args.dataset_id.clone().unwrap_or_else(|| format!("{}/alpaca-v0", spec.app)),
        "total_episodes": trajs.len(),
        "total_steps": trajs.iter().map(|t| t.len()).sum::<usize>(),
        "observation_space": box_space(&obs_dims),
        "action_space": box_space(&spec.action),
        "dt": spec.dt,
        "max_episode_steps": spec.horizon,
        "policies": trajs.iter().map(|t| t.policy.clone()).collect::<std::collections::BTreeSet<_>>(),
        "layout": "episodes/episode_<i>.json: observations (N+1 rows: state then task), actions, rewards, terminations, truncations (N rows), infos (events per step)",
        "minari_version": null,
    });
    std::fs::write(
        args.out.join("metadata.json"),
        serde_json::to_vec_pretty(&meta)?,
    )?;
    eprintln!("wrote {} episodes to {}", trajs.len(), args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minari_episode_has_gymnasium_shapes() {
        let app = get("pusher").unwrap();
        let s = sample_scenarios(app.as_ref(), 1, 3, &ScenarioRange::default(), false)
            .unwrap()
            .remove(0);
        let t = run_episode(
            app.as_ref(),
            &EpisodeRequest {
                scenario: s,
                policy: "random".into(),
                expectations: Expectations::default(),
            },
        )
        .unwrap();
        let e = minari_episode(0, &t);
        let n = t.len();
        assert_eq!(e["observations"].as_array().unwrap().len(), n + 1);
        let width = app.spec().state.len() + app.spec().task.len();
        assert_eq!(e["observations"][0].as_array().unwrap().len(), width);
        for k in ["actions", "rewards", "terminations", "truncations", "infos"] {
            assert_eq!(e[k].as_array().unwrap().len(), n, "{k}");
        }
        let last = n - 1;
        assert_eq!(e["terminations"][last], json!(t.outcome.terminated));
        assert_eq!(e["truncations"][last], json!(t.outcome.truncated));
    }

    #[test]
    fn bad_cli_input_names_the_field() {
        assert!(
            get("nope")
                .err()
                .is_some_and(|e| e.to_string().contains("nope"))
        );
        let e = parse_range(r#"{"ball_radius": {"min": "x"}}"#).unwrap_err();
        assert!(format!("{e:#}").contains("--range"));
        let e = parse_expectations(Some(r#"{"min_speed": -1}"#), None).unwrap_err();
        assert!(e.to_string().contains("min_speed"));
        let e = parse_expectations(Some(r#"{"bogus": 1}"#), None).unwrap_err();
        assert!(format!("{e:#}").contains("bogus"));
        let app = get("pusher").unwrap();
        let e = resolve_range(app.as_ref(), None, Some("tiny_ball")).unwrap_err();
        assert!(e.to_string().contains("condition"));
        let r = parse_range(r#"{"wind": {"min": 0, "max": 1}}"#).unwrap();
        let e = sample_scenarios(app.as_ref(), 1, 0, &r, false).unwrap_err();
        assert!(e.to_string().contains("range.params.wind"), "{e}");
        let r = resolve_range(
            app.as_ref(),
            Some(r#"{"params":{"ball_radius":{"min":0.01,"max":0.015}}}"#),
            Some("heavy_ball"),
        )
        .unwrap();
        assert!(r.params.contains_key("ball_radius") && r.params.contains_key("ball_density"));
    }
}
