//! Running batches of episodes: a request (the body of `POST …/episodes`, or what
//! `alpaca simulate` builds from its flags) is validated once into an
//! [`EpisodePlan`] — explicit scenarios checked one by one (errors name
//! `scenarios[i].params.x`), or scenarios sampled from a seed inside `range`
//! overlaid with a named `condition` — then run on rayon, optionally stored, in
//! chunks whose trajectories are handed to the caller as they are stored (the
//! harness streams them; the HTTP job reports progress).

use std::collections::BTreeMap;
use std::sync::Arc;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::ServiceError;
use crate::app::{
    Application, EpisodeRequest, Expectations, Scenario, ScenarioRange, Trajectory,
    run_episodes_parallel,
};
use crate::store::Store;

/// Largest batch accepted at all.
pub const MAX_EPISODES: i64 = 100_000;

fn default_policy() -> String {
    "agent".into()
}

fn yes() -> bool {
    true
}

/// A batch of episodes to run (body of `POST /apps/{app}/episodes`; `alpaca
/// simulate` fills the same fields from its flags). Serialized into the job's
/// parameters when a worker node runs the batch (it plans it again: sampling is
/// seeded, so it gets the same scenarios).
#[derive(Debug, Deserialize, Serialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct EpisodesRequest {
    /// `agent` (the trained default), `random`, or an application-specific policy.
    #[serde(default = "default_policy")]
    pub policy: String,
    /// Number of scenarios to sample (ignored when `scenarios` is given; default 1).
    #[serde(default)]
    pub episodes: Option<i64>,
    /// Seed of the scenario sampler.
    #[serde(default)]
    pub seed: u64,
    /// Sample stochastic scenarios.
    #[serde(default)]
    pub stochastic: bool,
    /// Explicit scenarios to run instead of sampling.
    #[serde(default)]
    pub scenarios: Option<Vec<Scenario>>,
    /// Range overlaid on the default range when sampling.
    #[serde(default)]
    pub range: Option<ScenarioRange>,
    /// Named condition of the application, overlaid after `range`.
    #[serde(default)]
    pub condition: Option<String>,
    /// Operator expectations passed to the agent.
    #[serde(default)]
    pub expectations: Option<Expectations>,
    /// Store the trajectories (default true).
    #[serde(default = "yes")]
    pub store: bool,
}

impl Default for EpisodesRequest {
    fn default() -> Self {
        Self {
            policy: default_policy(),
            episodes: None,
            seed: 0,
            stochastic: false,
            scenarios: None,
            range: None,
            condition: None,
            expectations: None,
            store: true,
        }
    }
}

/// A validated batch: what to run, ready to go.
pub struct EpisodePlan {
    /// The application.
    pub app: Arc<dyn Application>,
    /// One request per episode, in order.
    pub requests: Vec<EpisodeRequest>,
    /// Store the trajectories.
    pub store: bool,
}

impl std::fmt::Debug for EpisodePlan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodePlan")
            .field("app", &self.app.spec().app)
            .field("episodes", &self.requests.len())
            .field("store", &self.store)
            .finish()
    }
}

/// The range of a request: `range` overlaid with the named condition's range.
/// An unknown condition is an invalid `condition` naming the known ones.
pub fn resolve_range(
    app: &dyn Application,
    range: Option<ScenarioRange>,
    condition: Option<&str>,
) -> Result<ScenarioRange, ServiceError> {
    let mut range = range.unwrap_or_default();
    if let Some(name) = condition {
        let conds = app.conditions();
        let Some(c) = conds.iter().find(|c| c.name == name) else {
            let known: Vec<&str> = conds.iter().map(|c| c.name.as_str()).collect();
            return Err(ServiceError::field(
                "condition",
                format!("unknown condition `{name}` (known: {})", known.join(", ")),
            ));
        };
        range = range.overlay(&c.range);
    }
    Ok(range)
}

/// Samples `n` scenarios with one seeded stream inside `range`.
pub fn sample_scenarios(
    app: &dyn Application,
    n: usize,
    seed: u64,
    range: &ScenarioRange,
    stochastic: bool,
) -> Result<Vec<Scenario>, ServiceError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            app.sample_scenario(&mut rng, range, stochastic)
                .map_err(ServiceError::from)
        })
        .collect()
}

/// Checks a policy name against the application (an invalid one names `policy`).
pub fn check_policy(app: &dyn Application, policy: &str) -> Result<(), ServiceError> {
    app.agent(policy)
        .map(|_| ())
        .map_err(|e| ServiceError::from(e).renamed("policy"))
}

impl EpisodesRequest {
    /// Validates the request against `app` into a runnable plan. Blocking (it may
    /// load the agent's weights and sample many scenarios): call it off the executor.
    #[tracing::instrument(skip_all, fields(app = %app.spec().app))]
    pub fn plan(self, app: Arc<dyn Application>) -> Result<EpisodePlan, ServiceError> {
        check_policy(app.as_ref(), &self.policy)?;
        let expectations = self.expectations.unwrap_or_default();
        expectations.validate()?;
        let scenarios = match self.scenarios {
            Some(list) => {
                if list.is_empty() {
                    return Err(ServiceError::field("scenarios", "must not be empty"));
                }
                if list.len() as i64 > MAX_EPISODES {
                    return Err(ServiceError::field(
                        "scenarios",
                        format!("at most {MAX_EPISODES} scenarios"),
                    ));
                }
                for (i, s) in list.iter().enumerate() {
                    app.validate_scenario(s)
                        .map_err(|e| ServiceError::from(e).prefixed(&format!("scenarios[{i}].")))?;
                }
                list
            }
            None => {
                let n = self.episodes.unwrap_or(1);
                if !(1..=MAX_EPISODES).contains(&n) {
                    return Err(ServiceError::field(
                        "episodes",
                        format!("must be between 1 and {MAX_EPISODES}, got {n}"),
                    ));
                }
                let range = resolve_range(app.as_ref(), self.range, self.condition.as_deref())?;
                sample_scenarios(app.as_ref(), n as usize, self.seed, &range, self.stochastic)?
            }
        };
        let requests = scenarios
            .into_iter()
            .map(|scenario| EpisodeRequest {
                scenario,
                policy: self.policy.clone(),
                expectations: expectations.clone(),
            })
            .collect();
        Ok(EpisodePlan {
            app,
            requests,
            store: self.store,
        })
    }
}

/// What [`EpisodePlan::run_stored`] hands each stored chunk to (by value: the caller
/// keeps or drops it): the chunk and the number of episodes done so far; an error
/// stops the batch.
pub type ChunkSink<'a> = dyn FnMut(Vec<Trajectory>, usize) -> Result<(), ServiceError> + 'a;

/// Counts of a finished batch.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct BatchTally {
    /// Episodes run.
    pub episodes: usize,
    /// Of which succeeded.
    pub successes: usize,
    /// Store ids, in order (empty when not stored).
    pub ids: Vec<String>,
}

impl EpisodePlan {
    /// Number of episodes.
    pub fn len(&self) -> usize {
        self.requests.len()
    }

    /// True when there is nothing to run (never, for a plan built by
    /// [`EpisodesRequest::plan`]).
    pub fn is_empty(&self) -> bool {
        self.requests.is_empty()
    }

    /// Runs every episode on rayon, in order, without storing them. Blocking.
    pub fn run(&self) -> Result<Vec<Trajectory>, ServiceError> {
        run_episodes_parallel(self.app.as_ref(), &self.requests)
            .into_iter()
            .map(|r| r.map_err(ServiceError::from))
            .collect()
    }

    /// Runs the batch in chunks of `chunk` episodes, storing each chunk (when the
    /// plan says so; ids are set on the trajectories) before handing it to `each`
    /// together with the number of episodes done so far. `each` may stop the batch
    /// by returning an error (e.g. cancelled). Blocking: `rt` runs the store calls.
    #[tracing::instrument(skip_all, fields(app = %self.app.spec().app, episodes = self.len()))]
    pub fn run_stored(
        &self,
        store: &Store,
        rt: &tokio::runtime::Handle,
        chunk: usize,
        each: &mut ChunkSink<'_>,
    ) -> Result<BatchTally, ServiceError> {
        self.run_stored_in(None, store, rt, chunk, each)
    }

    /// [`EpisodePlan::run_stored`] with the stored trajectories linked to a V&V run.
    pub fn run_stored_in(
        &self,
        run_id: Option<&str>,
        store: &Store,
        rt: &tokio::runtime::Handle,
        chunk: usize,
        each: &mut ChunkSink<'_>,
    ) -> Result<BatchTally, ServiceError> {
        let mut tally = BatchTally::default();
        for reqs in self.requests.chunks(chunk.max(1)) {
            let mut trajs: Vec<Trajectory> = run_episodes_parallel(self.app.as_ref(), reqs)
                .into_iter()
                .collect::<Result<_, _>>()?;
            if self.store {
                let ids = rt.block_on(store.insert_trajectories(&trajs, run_id))?;
                for (t, id) in trajs.iter_mut().zip(&ids) {
                    t.id = Some(id.clone());
                }
                tally.ids.extend(ids);
            }
            tally.episodes += trajs.len();
            tally.successes += trajs.iter().filter(|t| t.outcome.success).count();
            each(trajs, tally.episodes)?;
        }
        Ok(tally)
    }
}

/// Episodes run and stored per step of a job (progress is reported per step).
pub const JOB_STEP: usize = 64;

/// The job kind of episode batches.
pub const JOB_KIND: &str = "episodes";

/// The deterministic id of episode `i` of job `job_id` when a worker node runs
/// it (a chunk redone after its worker died writes nothing twice).
pub fn job_trajectory_id(job_id: &str, i: usize) -> String {
    format!("{job_id}-{i}")
}

/// The result document of an episodes job of `n` episodes (the same whether one
/// process or many workers ran it).
pub fn job_result(n: usize, successes: usize, ids: Vec<String>) -> Value {
    json!({
        "episodes": n, "successes": successes,
        "success_rate": successes as f64 / n.max(1) as f64, "ids": ids,
    })
}

/// Which part of a batch a job body runs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum JobPart {
    /// All of it, in this process (new trajectory ids): answers [`job_result`].
    Whole,
    /// Episodes `lo..hi` on a worker node, stored under
    /// [`job_trajectory_id`]s; those already stored are not run again. Answers
    /// `{"episodes": hi - lo, "successes": s}`.
    Chunk {
        /// First episode.
        lo: usize,
        /// One past the last.
        hi: usize,
    },
}

impl EpisodePlan {
    /// The body of an episodes job (in-process or on a worker, `part`): runs in
    /// steps of [`JOB_STEP`], stops when `ctx` is cancelled, reports progress.
    /// Blocking: `rt` runs the store calls.
    pub fn run_job(
        &self,
        ctx: &crate::jobs::JobCtx,
        store: &Store,
        rt: &tokio::runtime::Handle,
        part: &JobPart,
    ) -> anyhow::Result<Value> {
        let n = self.len();
        let step = |done: usize| -> Result<(), ServiceError> {
            ctx.check_cancelled()
                .map_err(|e| ServiceError::Internal(e.to_string()))?;
            ctx.progress(done as f64 / n as f64, format!("{done} of {n} episodes"));
            Ok(())
        };
        match *part {
            JobPart::Whole => {
                let tally = self.run_stored(store, rt, JOB_STEP, &mut |_, done| step(done))?;
                Ok(job_result(n, tally.successes, tally.ids))
            }
            JobPart::Chunk { lo, hi } => {
                let hi = hi.min(n);
                let lo = lo.min(hi);
                let ids: Vec<String> = (lo..hi).map(|i| job_trajectory_id(ctx.id(), i)).collect();
                let stored = if self.store {
                    rt.block_on(store.trajectory_successes(&ids))?
                } else {
                    Default::default()
                };
                let mut successes = stored.values().filter(|s| **s).count();
                let todo: Vec<usize> = (lo..hi)
                    .filter(|i| !stored.contains_key(&ids[i - lo]))
                    .collect();
                let mut done = lo + stored.len();
                for part in todo.chunks(JOB_STEP) {
                    step(done)?;
                    let reqs: Vec<EpisodeRequest> =
                        part.iter().map(|&i| self.requests[i].clone()).collect();
                    let mut trajs: Vec<Trajectory> =
                        run_episodes_parallel(self.app.as_ref(), &reqs)
                            .into_iter()
                            .collect::<Result<_, _>>()?;
                    for (t, &i) in trajs.iter_mut().zip(part) {
                        t.id = Some(ids[i - lo].clone());
                    }
                    if self.store {
                        rt.block_on(store.insert_trajectories_once(&trajs))?;
                    }
                    successes += trajs.iter().filter(|t| t.outcome.success).count();
                    done += part.len();
                }
                step(done)?;
                Ok(json!({"episodes": hi - lo, "successes": successes}))
            }
        }
    }
}

/// Counts, success rate, end reasons, behaviour patterns and mean metrics of a
/// batch (what `simulate --summary` prints and `POST …/episodes` answers).
pub fn summarize(app: &dyn Application, trajs: &[Trajectory]) -> Value {
    let n = trajs.len().max(1) as f64;
    let mut reasons: BTreeMap<String, usize> = BTreeMap::new();
    let mut behaviours: BTreeMap<String, usize> = BTreeMap::new();
    let mut sums: BTreeMap<String, f64> = BTreeMap::new();
    let mut successes = 0;
    let mut steps = 0usize;
    for t in trajs {
        *reasons.entry(t.outcome.reason.clone()).or_default() += 1;
        if let Some(b) = app.behaviour(t) {
            *behaviours.entry(b).or_default() += 1;
        }
        successes += t.outcome.success as usize;
        steps += t.outcome.steps;
        for (k, v) in &t.outcome.metrics {
            *sums.entry(k.clone()).or_default() += v;
        }
    }
    let frac = |m: &BTreeMap<String, usize>| -> Value {
        m.iter()
            .map(|(k, c)| {
                (
                    k.clone(),
                    json!({"count": c, "fraction": (*c as f64 / n * 1e4).round() / 1e4}),
                )
            })
            .collect()
    };
    json!({
        "app": app.spec().app,
        "episodes": trajs.len(),
        "successes": successes,
        "success_rate": (successes as f64 / n * 1e4).round() / 1e4,
        "mean_steps": (steps as f64 / n * 100.0).round() / 100.0,
        "reasons": frac(&reasons),
        "behaviours": frac(&behaviours),
        "mean_metrics": sums.iter().map(|(k, v)| (k.clone(), json!((v / n * 1e4).round() / 1e4))).collect::<serde_json::Map<_, _>>(),
    })
}
