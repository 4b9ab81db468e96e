//! The integration test binary: every module talks to a real server started by
//! [`helpers::spawn_app`] (TLS on, random port, temp SQLite). Add your module here.

mod helpers;

mod assessments;
mod auth;
mod competency_examples;
mod competency_models;
mod conditions;
mod episodes;
mod errors;
mod forecasts;
mod health;
mod http2;
mod jobs;
mod live;
mod live_history;
mod openapi;
mod runs;
mod services;
mod strategies;
mod stream;
mod torch;
mod trajectories;
mod uav;
mod world_models;
mod write_auth;
