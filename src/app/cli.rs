//! Command-line entry points of the application layer (simulate, render, train-agent, bench sim).

/// Arguments of `simulate` (placeholder until implemented).
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// Free-form arguments (placeholder).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs `simulate`.
pub fn run_simulate(_args: SimulateArgs) -> anyhow::Result<()> {
    anyhow::bail!("`simulate` is not implemented yet")
}

/// Arguments of `render` (placeholder until implemented).
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// Free-form arguments (placeholder).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs `render`.
pub fn run_render(_args: RenderArgs) -> anyhow::Result<()> {
    anyhow::bail!("`render` is not implemented yet")
}

/// Arguments of `train-agent` (placeholder until implemented).
#[derive(Debug, clap::Args)]
pub struct TrainAgentArgs {
    /// Free-form arguments (placeholder).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs `train-agent`.
pub fn run_train_agent(_args: TrainAgentArgs) -> anyhow::Result<()> {
    anyhow::bail!("`train-agent` is not implemented yet")
}

/// Arguments of `bench sim` (placeholder until implemented).
#[derive(Debug, clap::Args)]
pub struct BenchSimArgs {
    /// Free-form arguments (placeholder).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs `bench sim`.
pub fn run_bench_sim(_args: BenchSimArgs) -> anyhow::Result<()> {
    anyhow::bail!("`bench sim` is not implemented yet")
}

/// Arguments of `export` (placeholder until implemented).
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// Free-form arguments (placeholder).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs `export`.
pub fn run_export(_args: ExportArgs) -> anyhow::Result<()> {
    anyhow::bail!("`export` is not implemented yet")
}
