//! Diagnostics of a world model and of the agent in its forecast loop
//! (`alpaca pwm diagnose`): why a forecast is or is not calibrated.
//!
//! On fresh scenarios (a seed stream of its own, not the training or evaluation
//! one) it measures:
//! 1. **Batch-policy fidelity** — the application's [`BatchPolicy`] (the agent the
//!    forecaster runs in its loop) flown in the *real* simulator, against the real
//!    agent: success rates of both, and the batch policy's action error on the
//!    agent's own states. A forecast that runs a different agent cannot be
//!    calibrated, whatever the world model.
//! 2. **Outcome evaluation** — [`Application::evaluate`] on the real trajectory's
//!    states against the simulator's outcome (the success test applied to predicted
//!    states must be the simulator's).
//! 3. **Compounding error** — the ensemble's mean prediction on the held-out agent
//!    trajectories, teacher-forced (one step from the true state) and open loop
//!    (from `s_0`, fed the recorded actions), as an RMSE over the state dimensions
//!    in units of each dimension's training standard deviation, at several leads.

use serde::Serialize;
use tch::{Kind, Tensor};

use super::PwmError;
use super::data::clamp_action;
use super::model::WorldModel;
use crate::app::{
    Agent, Application, BatchPolicy, EpisodeRequest, Expectations, Observation,
    run_episodes_parallel,
};
use crate::traj::{Scenario, Trajectory};

/// Settings of [`diagnose`].
#[derive(Clone, Debug)]
pub struct DiagConfig {
    /// Fresh scenarios.
    pub episodes: usize,
    /// Stochastic simulator variant.
    pub stochastic: bool,
    /// Seed of the scenario stream.
    pub seed: u64,
    /// Leads (steps) of the open-loop error.
    pub leads: Vec<usize>,
}

impl Default for DiagConfig {
    fn default() -> Self {
        Self {
            episodes: 40,
            stochastic: true,
            seed: 77_001,
            leads: vec![1, 5, 10, 25, 50, 100],
        }
    }
}

/// Error of the ensemble mean at one lead.
#[derive(Clone, Debug, Serialize)]
pub struct LeadError {
    /// Steps ahead.
    pub lead: usize,
    /// Transitions that reached this lead.
    pub count: usize,
    /// Teacher-forced one-step RMSE (state std units) of the transitions at this step.
    pub one_step: f64,
    /// Open-loop RMSE (state std units) `lead` steps after `s_0`.
    pub open_loop: f64,
    /// Open-loop RMSE per state dimension.
    pub open_loop_per_dim: Vec<f64>,
}

/// Result of [`diagnose`].
#[derive(Clone, Debug, Serialize)]
pub struct DiagReport {
    /// Application id.
    pub app: String,
    /// Episodes.
    pub episodes: usize,
    /// Success rate of the real agent in the simulator.
    pub agent_success: f64,
    /// Mean length of the agent's episodes.
    pub agent_mean_steps: f64,
    /// Success rate of the batch policy flown in the simulator (`None`: the
    /// application has none; the forecaster then runs the agent itself).
    pub batch_policy_success: Option<f64>,
    /// Mean length of the batch policy's episodes.
    pub batch_policy_mean_steps: Option<f64>,
    /// Mean absolute action difference (batch policy − agent) on the agent's states, per action dim.
    pub batch_policy_action_mae: Option<Vec<f64>>,
    /// Fraction of agent episodes where `evaluate(states)` gives the simulator's success.
    pub evaluate_agreement: f64,
    /// Ensemble error by lead on the agent's episodes.
    pub errors: Vec<LeadError>,
    /// State dimension names (order of `open_loop_per_dim`).
    pub state_names: Vec<String>,
}

/// Wraps a [`BatchPolicy`] as a one-row [`Agent`] for the real simulator.
struct BatchAgent(Box<dyn BatchPolicy>);

impl Agent for BatchAgent {
    fn reset(&mut self, _scenario: &Scenario, obs: &Observation) {
        self.0.begin(1, &[], &obs.task);
    }

    fn act(&mut self, obs: &Observation, _e: &Expectations) -> Vec<f32> {
        let s = Tensor::from_slice(&obs.state).view([1, -1]);
        let k = Tensor::from_slice(&obs.task).view([1, -1]);
        let a = self.0.act_batch(&s, &k).to_kind(Kind::Float).contiguous();
        Vec::<f32>::try_from(&a.view([-1])).unwrap_or_default()
    }
}

/// Flies `agent` on `scenario` in the real simulator; returns (success, steps).
fn fly(
    app: &dyn Application,
    agent: &mut dyn Agent,
    scenario: &Scenario,
) -> Result<(bool, usize), PwmError> {
    let mut sim = app.simulator();
    let mut obs = sim.reset(scenario).map_err(PwmError::from)?;
    agent.reset(scenario, &obs);
    let e = Expectations::default();
    for t in 0..app.spec().horizon {
        let a = agent.act(&obs, &e);
        let st = sim.step(&a);
        obs = st.obs;
        if let Some(o) = st.done {
            return Ok((o.success, t + 1));
        }
    }
    Ok((false, app.spec().horizon))
}

/// Runs the diagnostics of `model` (trained for `app`).
pub fn diagnose(
    app: &dyn Application,
    model: &WorldModel,
    cfg: &DiagConfig,
) -> Result<DiagReport, PwmError> {
    use rand::SeedableRng;
    let spec = app.spec();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let range = app.default_range();
    let scenarios: Vec<Scenario> = (0..cfg.episodes)
        .map(|_| app.sample_scenario(&mut rng, &range, cfg.stochastic))
        .collect::<Result<_, _>>()
        .map_err(PwmError::from)?;
    let reqs: Vec<EpisodeRequest> = scenarios
        .iter()
        .map(|s| EpisodeRequest {
            scenario: s.clone(),
            policy: "agent".into(),
            expectations: Expectations::default(),
        })
        .collect();
    let trajs: Vec<Trajectory> = run_episodes_parallel(app, &reqs)
        .into_iter()
        .collect::<Result<_, _>>()
        .map_err(PwmError::from)?;
    let n = trajs.len().max(1) as f64;
    let agent_success = trajs.iter().filter(|t| t.outcome.success).count() as f64 / n;
    let agent_mean_steps = trajs.iter().map(|t| t.actions.len()).sum::<usize>() as f64 / n;
    let evaluate_agreement = trajs
        .iter()
        .filter(|t| app.evaluate(&t.scenario, &t.states, &t.tasks).success == t.outcome.success)
        .count() as f64
        / n;

    let (mut bp_success, mut bp_steps, mut bp_mae) = (None, None, None);
    if let Some(bp) = crate::app::learned(&app.spec().app)
        .ok()
        .and_then(|l| l.batch_policy())
    {
        let mut agent = BatchAgent(bp);
        let (mut ok, mut steps) = (0usize, 0usize);
        for sc in &scenarios {
            let (s, k) = fly(app, &mut agent, sc)?;
            ok += usize::from(s);
            steps += k;
        }
        bp_success = Some(ok as f64 / n);
        bp_steps = Some(steps as f64 / n);
        let bp = &agent.0;
        let a_dim = spec.action.len();
        let mut sum = vec![0f64; a_dim];
        let mut cnt = 0usize;
        for t in &trajs {
            if t.actions.is_empty() {
                continue;
            }
            let rows = t.actions.len();
            // One sample fed the episode's states in order (a stateful policy
            // carries its memory from step to step, as in a forecast).
            bp.begin(1, &[], t.tasks.first().map(Vec::as_slice).unwrap_or(&[]));
            let mut a: Vec<f32> = Vec::with_capacity(rows * a_dim);
            for r in 0..rows {
                let st = Tensor::from_slice(&t.states[r]).view([1, -1]);
                let kt = Tensor::from_slice(&t.tasks[r]).view([1, -1]);
                let ar = bp.act_batch(&st, &kt).to_kind(Kind::Float).contiguous();
                a.extend(Vec::<f32>::try_from(&ar.view([-1])).unwrap_or_default());
            }
            for (r, real) in t.actions.iter().enumerate() {
                let real = clamp_action(spec, real);
                for d in 0..a_dim {
                    sum[d] +=
                        (a.get(r * a_dim + d).copied().unwrap_or(f32::NAN) - real[d]).abs() as f64;
                }
                cnt += 1;
            }
        }
        bp_mae = Some(sum.iter().map(|v| v / cnt.max(1) as f64).collect());
    }

    let errors = tch::no_grad(|| lead_errors(model, spec, &trajs, &cfg.leads));
    Ok(DiagReport {
        app: spec.app.clone(),
        episodes: trajs.len(),
        agent_success,
        agent_mean_steps,
        batch_policy_success: bp_success,
        batch_policy_mean_steps: bp_steps,
        batch_policy_action_mae: bp_mae,
        evaluate_agreement,
        errors,
        state_names: spec.state.iter().map(|d| d.name.clone()).collect(),
    })
}

/// Teacher-forced and open-loop errors of the ensemble mean.
fn lead_errors(
    model: &WorldModel,
    spec: &crate::traj::Spec,
    trajs: &[Trajectory],
    leads: &[usize],
) -> Vec<LeadError> {
    let nets = &model.nets;
    let norm = &model.meta.norm;
    let sd = spec.state.len();
    let (in_mu, in_sd) = norm.in_tensors();
    let (d_mu, d_sd) = norm.d_tensors();
    let s_sd: Vec<f64> = norm.in_std[..sd].iter().map(|&v| v as f64).collect();
    let m = model.meta.config.members;
    let hid = model.meta.config.hidden;
    let maxlead = leads.iter().copied().max().unwrap_or(1);
    // Squared errors per lead (open loop, per dim) and one-step.
    let mut ol = vec![vec![0f64; sd]; maxlead + 1];
    let mut os = vec![0f64; maxlead + 1];
    let mut cnt = vec![0usize; maxlead + 1];
    for t in trajs {
        let len = t.actions.len().min(maxlead);
        if len == 0 {
            continue;
        }
        let mut h_tf = Tensor::zeros([m, 1, hid], (Kind::Float, tch::Device::Cpu));
        let mut h_ol = h_tf.copy();
        let mut s_ol = Tensor::from_slice(&t.states[0])
            .view([1, 1, -1])
            .expand([m, 1, -1], false)
            .contiguous();
        let task = Tensor::from_slice(&t.tasks[0])
            .view([1, 1, -1])
            .expand([m, 1, -1], false);
        for k in 0..len {
            let a = Tensor::from_slice(&clamp_action(spec, &t.actions[k]))
                .view([1, 1, -1])
                .expand([m, 1, -1], false);
            let s_true = Tensor::from_slice(&t.states[k])
                .view([1, 1, -1])
                .expand([m, 1, -1], false);
            let step = |s: &Tensor, h: &Tensor| -> (Tensor, Tensor) {
                let x = (Tensor::cat(&[s, &a, &task], -1) - &in_mu) / &in_sd;
                let h2 = nets.ens.gru.cell(&nets.ens.gru.input_proj(&x), h);
                let d = nets.ens.head.forward(&h2) * &d_sd + &d_mu;
                (s + d, h2)
            };
            let (pred_tf, h2) = step(&s_true, &h_tf);
            h_tf = h2;
            let (pred_ol, h3) = step(&s_ol, &h_ol);
            h_ol = h3;
            s_ol = pred_ol;
            let next = &t.states[k + 1];
            let mean_tf: Vec<f32> =
                Vec::try_from(&pred_tf.mean_dim(0, false, Kind::Float).view([-1]))
                    .unwrap_or_default();
            let mean_ol: Vec<f32> =
                Vec::try_from(&s_ol.mean_dim(0, false, Kind::Float).view([-1])).unwrap_or_default();
            let lead = k + 1;
            let mut se_tf = 0.0;
            for d in 0..sd {
                let e_tf = (mean_tf.get(d).copied().unwrap_or(f32::NAN) - next[d]) as f64 / s_sd[d];
                let e_ol = (mean_ol.get(d).copied().unwrap_or(f32::NAN) - next[d]) as f64 / s_sd[d];
                se_tf += e_tf * e_tf;
                ol[lead][d] += e_ol * e_ol;
            }
            os[lead] += se_tf / sd as f64;
            cnt[lead] += 1;
        }
    }
    leads
        .iter()
        .map(|&l| {
            let c = cnt[l].max(1) as f64;
            let per: Vec<f64> = ol[l].iter().map(|v| (v / c).sqrt()).collect();
            LeadError {
                lead: l,
                count: cnt[l],
                one_step: (os[l] / c).sqrt(),
                open_loop: (ol[l].iter().sum::<f64>() / c / sd as f64).sqrt(),
                open_loop_per_dim: per,
            }
        })
        .collect()
}
