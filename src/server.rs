//! Server lifecycle commands: `serve`, `migrate`, `config show`. (Being built.)

use std::path::PathBuf;

/// Arguments of `alpaca serve`.
#[derive(Debug, clap::Args)]
pub struct ServeArgs {}

/// Runs the server until SIGINT/SIGTERM.
pub fn run_serve(_config: Option<PathBuf>, _args: ServeArgs) -> anyhow::Result<()> {
    anyhow::bail!("`serve` is not implemented yet")
}

/// Applies migrations and exits.
pub fn run_migrate(_config: Option<PathBuf>) -> anyhow::Result<()> {
    anyhow::bail!("`migrate` is not implemented yet")
}

/// Prints the effective configuration.
pub fn run_config_show(_config: Option<PathBuf>) -> anyhow::Result<()> {
    anyhow::bail!("`config show` is not implemented yet")
}
