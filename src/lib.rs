//! alpaca — competency-aware reinforcement-learning agents, as a service.
//!
//! Start from [`app::Application`] (the application systems), [`traj::Trajectory`]
//! (episode data) and [`cli`] (the command line). `docs/ARCHITECTURE.md` describes
//! every module and how data flows between them.
#![warn(missing_docs)]

pub mod api;
pub mod app;
pub mod cli;
pub mod competency;
pub mod conditions;
pub mod config;
pub mod contract;
pub mod hub;
pub mod jobs;
pub mod logic;
pub mod pwm;
pub mod server;
pub mod service;
pub mod store;
pub mod strategy;
pub mod telemetry;
pub use contract::traj;
pub mod vv;
