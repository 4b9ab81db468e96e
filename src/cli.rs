//! The `alpaca` command line (clap). Each subcommand's arguments and body live in
//! the module that owns the capability (`app::cli`, `pwm::cli`, `logic::cli`,
//! `conditions::cli`, `competency::cli`, `server`); this file only assembles them.

use clap::{Parser, Subcommand};

use crate::{app, competency, conditions, logic, pwm, server, strategy};

/// alpaca — competency-aware reinforcement-learning agents (ALPACA as a service).
///
/// Start with `alpaca serve` (HTTPS API on 127.0.0.1:8443), or explore offline:
/// `alpaca simulate --app pusher --episodes 5 --summary`.
#[derive(Debug, Parser)]
#[command(name = "alpaca", version, about, long_about = None)]
pub struct Cli {
    /// Extra configuration file, merged over config/default.toml (and under ALPACA__* env vars).
    #[arg(long, global = true, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// The command to run.
    #[command(subcommand)]
    pub command: Command,
}

/// Top-level commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the HTTPS + websocket API server.
    Serve(server::ServeArgs),
    /// Apply database migrations and exit.
    Migrate,
    /// Inspect configuration.
    #[command(subcommand)]
    Config(ConfigCmd),
    /// Simulate episodes of an application and write them as JSON lines.
    Simulate(app::cli::SimulateArgs),
    /// Draw a trajectory (JSON line) as SVG.
    Render(app::cli::RenderArgs),
    /// Export trajectories in a Gymnasium/Minari-like layout.
    Export(app::cli::ExportArgs),
    /// Train an application's agent and write it under models/.
    TrainAgent(app::cli::TrainAgentArgs),
    /// Probabilistic world models: train and evaluate.
    #[command(subcommand)]
    Pwm(PwmCmd),
    /// Forecast trajectories of scenarios with the world models.
    Forecast(pwm::cli::ForecastArgs),
    /// Temporal logic: learn and check formulas.
    Logic(logic::cli::LogicArgs),
    /// Conditions: experience features and decision trees.
    Conditions(conditions::cli::ConditionsArgs),
    /// Strategies: abstraction, categories, clusters, formulas; label trajectories.
    Strategies(strategy::cli::StrategiesArgs),
    /// Specific competency assessment (GOA) of scenarios.
    Assess(competency::cli::AssessArgs),
    /// General competency models: build one, check it against held-out trajectories.
    Competency(competency::general::cli::CompetencyArgs),
    /// Benchmarks that print figures.
    #[command(subcommand)]
    Bench(BenchCmd),
    /// A worker node: claim queued V&V run chunks from the shared (Postgres) database.
    Worker(crate::service::cluster::cli::WorkerArgs),
    /// The V&V harness: runs (condition, replication, range, boundary) and reports.
    Vv(crate::vv::cli::VvArgs),
}

/// `alpaca config …`
#[derive(Debug, Subcommand)]
pub enum ConfigCmd {
    /// Print the effective configuration (secrets masked).
    Show,
}

/// `alpaca pwm …`
#[derive(Debug, Subcommand)]
pub enum PwmCmd {
    /// Train the world models of an application.
    Train(pwm::cli::PwmTrainArgs),
    /// Evaluate calibration (Brier score) against the real simulator.
    Eval(pwm::cli::PwmEvalArgs),
    /// Diagnose a world model: batch-policy fidelity, outcome evaluation, compounding error.
    Diagnose(pwm::cli::PwmDiagnoseArgs),
    /// Fit and store the post-hoc calibration map of `p_success` on held-out real episodes.
    Calibrate(pwm::cli::PwmCalibrateArgs),
}

/// `alpaca bench …`
#[derive(Debug, Subcommand)]
pub enum BenchCmd {
    /// Simulator and agent throughput.
    Sim(app::cli::BenchSimArgs),
    /// World-model forecasting throughput.
    Forecast(pwm::cli::BenchForecastArgs),
    /// Temporal-logic learner on generated specification patterns.
    Logic(logic::cli::BenchLogicArgs),
    /// Decision trees on wide feature matrices.
    Trees(conditions::cli::BenchTreesArgs),
    /// ET-GOA threshold sweep.
    Etgoa(competency::cli::BenchEtgoaArgs),
    /// Strategy pipeline: abstraction, pairwise DTW against dtaidistance, the whole build.
    Strategies(strategy::cli::BenchStrategiesArgs),
    /// Scale-out: assessed-episode throughput with 1 and 2 worker processes, queue overhead per chunk.
    Cluster(crate::service::cluster::cli::BenchClusterArgs),
}

/// Parses the command line and runs it.
pub fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let config = cli.config.clone();
    match cli.command {
        Command::Serve(a) => server::run_serve(config, a),
        Command::Migrate => server::run_migrate(config),
        Command::Config(ConfigCmd::Show) => server::run_config_show(config),
        Command::Simulate(a) => app::cli::run_simulate(a),
        Command::Render(a) => app::cli::run_render(a),
        Command::Export(a) => app::cli::run_export(a),
        Command::TrainAgent(a) => app::cli::run_train_agent(a),
        Command::Pwm(PwmCmd::Train(a)) => pwm::cli::run_pwm_train(a),
        Command::Pwm(PwmCmd::Eval(a)) => pwm::cli::run_pwm_eval(a),
        Command::Pwm(PwmCmd::Diagnose(a)) => pwm::cli::run_pwm_diagnose(a),
        Command::Pwm(PwmCmd::Calibrate(a)) => pwm::cli::run_pwm_calibrate(a),
        Command::Forecast(a) => pwm::cli::run_forecast(a),
        Command::Logic(a) => logic::cli::run_logic(a),
        Command::Conditions(a) => conditions::cli::run_conditions(a),
        Command::Strategies(a) => strategy::cli::run_strategies(a),
        Command::Assess(a) => competency::cli::run_assess(a),
        Command::Competency(a) => competency::general::cli::run_competency(a),
        Command::Bench(BenchCmd::Sim(a)) => app::cli::run_bench_sim(a),
        Command::Bench(BenchCmd::Forecast(a)) => pwm::cli::run_bench_forecast(a),
        Command::Bench(BenchCmd::Logic(a)) => logic::cli::run_bench_logic(a),
        Command::Bench(BenchCmd::Trees(a)) => conditions::cli::run_bench_trees(a),
        Command::Bench(BenchCmd::Etgoa(a)) => competency::cli::run_bench_etgoa(a),
        Command::Bench(BenchCmd::Strategies(a)) => strategy::cli::run_bench_strategies(a),
        Command::Vv(a) => crate::vv::cli::run_vv(config, a),
        Command::Worker(a) => crate::service::cluster::cli::run_worker_cmd(config, a),
        Command::Bench(BenchCmd::Cluster(a)) => {
            crate::service::cluster::cli::run_bench_cluster(config, a)
        }
    }
}
