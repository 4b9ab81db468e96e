//! Generic episode runner: any [`Application`] + policy + scenario → [`Trajectory`].

use rayon::prelude::*;

use super::{AppError, Application, Disturbance, Expectations, Trajectory};
use crate::traj::Scenario;

/// What to run: a scenario, a policy name and the operator's expectations.
#[derive(Clone, Debug)]
pub struct EpisodeRequest {
    /// The scenario.
    pub scenario: Scenario,
    /// `agent` or `random`.
    pub policy: String,
    /// Expectations passed to the agent.
    pub expectations: Expectations,
}

/// Runs one episode to its end and records everything.
pub fn run_episode(app: &dyn Application, req: &EpisodeRequest) -> Result<Trajectory, AppError> {
    run_inner(app, req, None)
}

/// Runs one episode with a disturbance injected after the agent's action at step
/// `at` is chosen and before it is simulated, so state `at + 1` is the first one it
/// affects (an episode that ends before `at` is never disturbed).
pub fn run_episode_disturbed(
    app: &dyn Application,
    req: &EpisodeRequest,
    at: usize,
    disturbance: &Disturbance,
) -> Result<Trajectory, AppError> {
    run_inner(app, req, Some((at, disturbance)))
}

fn run_inner(
    app: &dyn Application,
    req: &EpisodeRequest,
    disturb: Option<(usize, &Disturbance)>,
) -> Result<Trajectory, AppError> {
    app.validate_scenario(&req.scenario)?;
    let mut sim = app.simulator();
    let mut agent = app.agent(&req.policy)?;
    let mut obs = sim.reset(&req.scenario)?;
    agent.reset(&req.scenario, &obs);
    let horizon = app.spec().horizon;
    let mut states = Vec::with_capacity(horizon + 1);
    let mut tasks = Vec::with_capacity(horizon + 1);
    let mut actions = Vec::with_capacity(horizon);
    let mut rewards = Vec::with_capacity(horizon);
    let mut events = Vec::new();
    states.push(obs.state.clone());
    tasks.push(obs.task.clone());
    for t in 0..horizon {
        let action = agent.act(&obs, &req.expectations);
        if let Some((at, d)) = disturb
            && at == t
        {
            sim.disturb(d)?;
        }
        let step = sim.step(&action);
        actions.push(action);
        rewards.push(step.reward);
        events.extend(step.events);
        obs = step.obs;
        states.push(obs.state.clone());
        tasks.push(obs.task.clone());
        if let Some(outcome) = step.done {
            return Ok(Trajectory {
                id: None,
                app: app.spec().app.clone(),
                scenario: req.scenario.clone(),
                policy: req.policy.clone(),
                states,
                tasks,
                actions,
                rewards,
                events,
                outcome,
            });
        }
    }
    Err(AppError::Internal(format!(
        "simulator of `{}` did not end the episode within its horizon",
        app.spec().app
    )))
}

/// Runs many episodes on all cores (rayon), in input order.
pub fn run_episodes_parallel(
    app: &dyn Application,
    reqs: &[EpisodeRequest],
) -> Vec<Result<Trajectory, AppError>> {
    reqs.par_iter().map(|r| run_episode(app, r)).collect()
}
