//! [`Forecaster`]: a world model bound to its application. It checks a request
//! (scenario, history, samples, horizon), picks the agent in the loop, runs the
//! rollout and assembles the [`Forecast`].

use std::fmt;
use std::sync::Arc;

use tch::Tensor;

use super::super::PwmError;
use super::super::model::WorldModel;
use super::options::{ForecastLimits, ForecastOptions, HistoryRef};
use super::pool::AgentPool;
use super::rollout::{Rollout, Rollouter, Start};
use super::summary::{Forecast, outcome_statistics, summarize};
use crate::app::{Application, BatchPolicy, Observation};
use crate::traj::{Outcome, Scenario, Spec};

/// A world model bound to its application, ready to forecast. `Send`, not `Sync`
/// (it owns tensors): keep it on one worker thread or behind a `Mutex`.
pub struct Forecaster {
    app: Arc<dyn Application>,
    model: WorldModel,
    rollouter: Rollouter,
    policy: Option<Box<dyn BatchPolicy>>,
    limits: ForecastLimits,
}

impl fmt::Debug for Forecaster {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Forecaster")
            .field("app", &self.app.spec().app)
            .field("model", &self.model.meta.version)
            .finish_non_exhaustive()
    }
}

fn check_rows(rows: &[Vec<f32>], dim: usize, field: &str) -> Result<(), PwmError> {
    for (i, r) in rows.iter().enumerate() {
        if r.len() != dim {
            return Err(PwmError::Invalid(
                format!("{field}[{i}]"),
                format!("has {} values, expected {dim}", r.len()),
            ));
        }
        if let Some(j) = r.iter().position(|v| !v.is_finite()) {
            return Err(PwmError::Invalid(
                format!("{field}[{i}][{j}]"),
                "must be finite".into(),
            ));
        }
    }
    Ok(())
}

impl Forecaster {
    /// Binds a model to its application; the agent is the application's
    /// [`BatchPolicy`] when it has one, else one [`Agent`](crate::app::Agent) per sample.
    pub fn new(app: Arc<dyn Application>, model: WorldModel) -> Result<Self, PwmError> {
        let spec = app.spec();
        let dims = |s: &Spec| (s.state.len(), s.action.len(), s.task.len());
        if dims(&model.meta.spec) != dims(spec) {
            return Err(PwmError::Model(format!(
                "model for {:?} does not fit application `{}` {:?}",
                dims(&model.meta.spec),
                spec.app,
                dims(spec)
            )));
        }
        let rollouter = Rollouter::new(&model, spec);
        // The registry's instance of this application carries its libtorch policy.
        let policy = crate::app::learned(&spec.app)
            .ok()
            .and_then(|l| l.batch_policy());
        Ok(Self {
            app,
            model,
            rollouter,
            policy,
            limits: ForecastLimits::default(),
        })
    }

    /// Loads `dir/<name>.{safetensors,json}` for `app` (see [`super::super::artefact_name`]).
    pub fn load(
        app: Arc<dyn Application>,
        dir: &std::path::Path,
        name: &str,
    ) -> Result<Self, PwmError> {
        let model = WorldModel::load(dir, name, app.spec())?;
        Self::new(app, model)
    }

    /// Loads the default artefact of an application from `models_dir/<app>/`: the
    /// stochastic variant when `stochastic` (falling back to the other one).
    pub fn load_default(
        app: Arc<dyn Application>,
        models_dir: &std::path::Path,
        stochastic: bool,
    ) -> Result<Self, PwmError> {
        let dir = models_dir.join(&app.spec().app);
        let first = super::super::artefact_name(stochastic);
        let second = super::super::artefact_name(!stochastic);
        match WorldModel::load(&dir, first, app.spec()) {
            Ok(m) => Self::new(app, m),
            Err(e1) => match WorldModel::load(&dir, second, app.spec()) {
                Ok(m) => Self::new(app, m),
                Err(_) => Err(e1),
            },
        }
    }

    /// Replaces the agent in the loop (e.g. a policy under test).
    pub fn with_policy(mut self, policy: Box<dyn BatchPolicy>) -> Self {
        self.policy = Some(policy);
        self
    }

    /// Replaces the request caps.
    pub fn with_limits(mut self, limits: ForecastLimits) -> Self {
        self.limits = limits;
        self
    }

    /// The request caps.
    pub fn limits(&self) -> ForecastLimits {
        self.limits
    }

    /// The model's metadata.
    pub fn meta(&self) -> &super::super::ModelMeta {
        &self.model.meta
    }

    /// The calibration map of `kind` for the simulator variant `stochastic`, if
    /// the model carries one fitted for its own version.
    pub fn calibration_for(
        &self,
        kind: super::options::ModelKind,
        stochastic: bool,
    ) -> Option<&crate::pwm::CalibrationMap> {
        let meta = &self.model.meta;
        meta.calibration.iter().find(|m| {
            m.kind == kind && m.stochastic == stochastic && m.model_version == meta.version
        })
    }

    /// The application.
    pub fn app(&self) -> &Arc<dyn Application> {
        &self.app
    }

    /// Forecasts `n` trajectories of `horizon` steps (default: the rest of the
    /// application's horizon) with the default (`vae`) model; `history` is an
    /// observed `(states, actions)` prefix (states one longer than actions).
    pub fn forecast(
        &self,
        scenario: &Scenario,
        history: Option<HistoryRef<'_>>,
        n: usize,
        horizon: Option<usize>,
        seed: u64,
    ) -> Result<Forecast, PwmError> {
        let opts = ForecastOptions {
            samples: n,
            horizon,
            seed,
            ..Default::default()
        };
        self.forecast_with(scenario, history, &opts)
    }

    /// Forecast with explicit options (model kind, thresholds).
    pub fn forecast_with(
        &self,
        scenario: &Scenario,
        history: Option<HistoryRef<'_>>,
        opts: &ForecastOptions,
    ) -> Result<Forecast, PwmError> {
        let spec = self.app.spec();
        let (sd, ad, kd) = (spec.state.len(), spec.action.len(), spec.task.len());
        if scenario.app != spec.app {
            return Err(PwmError::Invalid(
                "scenario.app".into(),
                format!("is `{}`, expected `{}`", scenario.app, spec.app),
            ));
        }
        for (k, v) in &scenario.params {
            if !v.is_finite() {
                return Err(PwmError::Invalid(
                    format!("scenario.params.{k}"),
                    "must be finite".into(),
                ));
            }
        }
        self.app
            .validate_scenario(scenario)
            .map_err(PwmError::from)?;
        if opts.samples == 0 || opts.samples > self.limits.max_samples {
            return Err(PwmError::Invalid(
                "samples".into(),
                format!("must be in 1..={}", self.limits.max_samples),
            ));
        }
        let obs0 = self
            .app
            .initial_observation(scenario)
            .map_err(PwmError::from)?;
        check_rows(
            std::slice::from_ref(&obs0.state),
            sd,
            "initial_observation.state",
        )?;
        check_rows(
            std::slice::from_ref(&obs0.task),
            kd,
            "initial_observation.task",
        )?;
        let (hs, ha): (Vec<Vec<f32>>, Vec<Vec<f32>>) = match history {
            Some((s, a)) => {
                if s.is_empty() {
                    return Err(PwmError::Invalid(
                        "history.states".into(),
                        "must not be empty".into(),
                    ));
                }
                if a.len() + 1 != s.len() {
                    return Err(PwmError::Invalid(
                        "history.actions".into(),
                        format!(
                            "has {} rows, expected {} (one fewer than states)",
                            a.len(),
                            s.len() - 1
                        ),
                    ));
                }
                check_rows(s, sd, "history.states")?;
                check_rows(a, ad, "history.actions")?;
                (s.to_vec(), a.to_vec())
            }
            None => (vec![obs0.state.clone()], Vec::new()),
        };
        let k = ha.len();
        let max_h = self.limits.max_horizon_factor.max(1) * spec.horizon.max(1);
        let horizon = opts
            .horizon
            .unwrap_or_else(|| spec.horizon.saturating_sub(k).max(1));
        if horizon == 0 || horizon > max_h {
            return Err(PwmError::Invalid(
                "horizon".into(),
                format!("must be in 1..={max_h}"),
            ));
        }
        let n = opts.samples;
        let start_obs = Observation {
            t: k,
            state: hs[k].clone(),
            task: obs0.task.clone(),
        };
        let pool;
        let m = self.model.meta.config.members.max(1) as usize;
        let expect = opts.expectations.clone().filter(|e| !e.is_empty());
        let policy: &dyn BatchPolicy = match (&opts.policy, &self.policy) {
            (None, Some(p)) if expect.is_none() => p.as_ref(),
            (name, _) => {
                let name = name.as_deref().unwrap_or("agent");
                pool = AgentPool::new(
                    self.app.as_ref(),
                    name,
                    scenario,
                    &start_obs,
                    n.div_ceil(m) * m,
                    opts.seed,
                )
                .map_err(|e| match e {
                    PwmError::Invalid(f, msg) if f == "policy" => PwmError::Invalid(f, msg),
                    other => other,
                })?
                .with_expectations(expect.unwrap_or_default());
                &pool
            }
        };
        let start = Start {
            states: &hs,
            actions: &ha,
            task: &obs0.task,
        };
        let ro = self.rollouter.run(
            policy,
            opts.kind,
            opts.precision,
            &start,
            n,
            horizon,
            opts.seed,
        );
        self.assemble(scenario, &hs, &obs0.task, opts, ro, n, horizon)
    }

    #[allow(clippy::too_many_arguments)]
    fn assemble(
        &self,
        scenario: &Scenario,
        hs: &[Vec<f32>],
        task: &[f32],
        opts: &ForecastOptions,
        ro: Rollout,
        n: usize,
        horizon: usize,
    ) -> Result<Forecast, PwmError> {
        let (m, g) = (ro.members, ro.groups);
        // Sample id i lives in slot (i mod M)·G + i div M.
        let slots: Vec<i64> = (0..n as i64).map(|i| (i % m) * g + i / m).collect();
        let members: Vec<usize> = (0..n).map(|i| i % m as usize).collect();
        let idx = Tensor::from_slice(&slots);
        let st = ro.states.index_select(1, &idx); // [T+1, N, S]
        let ac = ro.actions.index_select(1, &idx); // [T, N, A]
        let summary = summarize(&st, &members, m as usize, opts.kind);
        let samples: Vec<Vec<Vec<f32>>> =
            Vec::try_from(&st.permute([1, 0, 2]).contiguous()).unwrap_or_default();
        let actions: Vec<Vec<Vec<f32>>> = if horizon > 0 {
            Vec::try_from(&ac.permute([1, 0, 2]).contiguous()).unwrap_or_default()
        } else {
            vec![Vec::new(); n]
        };
        if samples.len() != n {
            return Err(PwmError::Internal(
                "forecast tensor conversion failed".into(),
            ));
        }
        let task_rows = vec![task.to_vec(); horizon + 1];
        let k = hs.len() - 1;
        let outcomes: Vec<Outcome> = samples
            .iter()
            .map(|smp| {
                let mut states: Vec<Vec<f32>> = hs[..k].to_vec();
                states.extend(smp.iter().cloned());
                let tasks = vec![task.to_vec(); states.len()];
                self.app.evaluate(scenario, &states, &tasks)
            })
            .collect();
        let (p_success_raw, probabilities, metrics) =
            outcome_statistics(self.app.as_ref(), &outcomes, &opts.thresholds);
        let map = self.calibration_for(opts.kind, scenario.stochastic);
        let p_success = map.map_or(p_success_raw, |m| m.apply(p_success_raw));
        let calibration = map.map(|m| m.describe());
        Ok(Forecast {
            app: self.app.spec().app.clone(),
            model_version: self.model.meta.version.clone(),
            kind: opts.kind,
            start_step: k,
            horizon,
            samples,
            tasks: vec![task_rows; n],
            actions,
            members,
            outcomes,
            summary,
            p_success,
            p_success_raw,
            calibration,
            probabilities,
            metrics,
        })
    }
}
