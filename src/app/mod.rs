//! Application systems: the registry of built-in applications (Pusher, UAV, and the
//! unlisted linear-Gaussian toy `lingauss`), a generic episode runner
//! ([`run_episode`]) and the SVG builder the applications draw with.
//!
//! The contract the applications implement (the [`Application`], [`Simulator`] and
//! [`Agent`] traits, [`Expectations`], [`AppError`], the [`Scene`]) lives in
//! [`crate::contract`] and is re-exported here. The core (`pwm`, `strategy`,
//! `logic`, `conditions`, `competency`, `vv`) never names a concrete application: a
//! third one plugs in by implementing the contract and adding a line to the
//! registry ([`registry`]).
//!
//! The registry is built once per process, on first use; each application loads
//! its trained agent lazily, once (e.g. the Pusher's 1.2 MB `policy.json`), so
//! resolving an application ([`get`]) costs a lookup, not a rebuild.

pub mod cli;
mod episode;
pub mod gymnasium;
pub mod pusher;
pub mod render;
pub mod toy;
pub mod uav;

use std::sync::{Arc, OnceLock};

pub use episode::{EpisodeRequest, run_episode, run_episode_disturbed, run_episodes_parallel};

pub use crate::contract::{
    Agent, AppError, Application, BatchPolicy, Dim, Disturbance, Element, Event, Expectations,
    Geom, Interval, Learned, NamedCondition, Observable, Observation, Outcome, OutcomeMetric,
    Phase, Scenario, ScenarioRange, Scene, Simulator, Spec, StepResult, StrategyScore,
    TrainOptions, Trajectory,
};

/// The process-wide registry: the listed applications sorted by id, then the
/// unlisted ones (resolvable by id, not listed by `GET /apps`).
struct Registry {
    listed: Vec<Arc<dyn Application>>,
    unlisted: Vec<Arc<dyn Application>>,
}

/// The one instance of each built-in application (each loads its agent lazily,
/// once). [`get`] and [`learned`] hand out the same instance as different trait
/// objects, so only [`learned`] links libtorch in.
fn pusher_app() -> Arc<pusher::Pusher> {
    static APP: OnceLock<Arc<pusher::Pusher>> = OnceLock::new();
    APP.get_or_init(|| Arc::new(pusher::Pusher::new())).clone()
}

fn uav_app() -> Arc<uav::UavApp> {
    static APP: OnceLock<Arc<uav::UavApp>> = OnceLock::new();
    APP.get_or_init(|| Arc::new(uav::UavApp::new())).clone()
}

fn toy_app() -> Arc<toy::LinearGaussian> {
    static APP: OnceLock<Arc<toy::LinearGaussian>> = OnceLock::new();
    APP.get_or_init(|| Arc::new(toy::LinearGaussian::new()))
        .clone()
}

fn the_registry() -> &'static Registry {
    static REGISTRY: OnceLock<Registry> = OnceLock::new();
    REGISTRY.get_or_init(|| {
        let mut listed: Vec<Arc<dyn Application>> = vec![
            // Applications register here, one line each (and once in `learned`).
            pusher_app(),
            uav_app(),
        ];
        listed.sort_by(|a, b| a.spec().app.cmp(&b.spec().app));
        // Test and demonstration applications: resolvable, not listed.
        let unlisted: Vec<Arc<dyn Application>> = vec![toy_app()];
        Registry { listed, unlisted }
    })
}

/// All listed built-in applications, sorted by id (the same instances every call).
pub fn registry() -> Vec<Arc<dyn Application>> {
    the_registry().listed.clone()
}

/// The application with this id: a listed one, or an unlisted test application
/// such as the toy [`toy::TOY_APP`]. Every front end resolves applications here,
/// so an id means the same thing to forecasts, assessments, live sessions and
/// training, and an unknown id is always [`AppError::UnknownApp`].
pub fn get(id: &str) -> Result<Arc<dyn Application>, AppError> {
    let r = the_registry();
    r.listed
        .iter()
        .chain(&r.unlisted)
        .find(|a| a.spec().app == id)
        .cloned()
        .ok_or_else(|| AppError::UnknownApp(id.to_string()))
}

/// The libtorch parts ([`Learned`]: batched forecast policy, agent training) of the
/// application with this id — the same instance [`get`] returns. An unknown id is
/// [`AppError::UnknownApp`].
pub fn learned(id: &str) -> Result<Arc<dyn Learned>, AppError> {
    let pusher = pusher_app();
    if pusher.spec().app == id {
        return Ok(pusher);
    }
    let uav = uav_app();
    if uav.spec().app == id {
        return Ok(uav);
    }
    let toy = toy_app();
    if toy.spec().app == id {
        return Ok(toy);
    }
    Err(AppError::UnknownApp(id.to_string()))
}
