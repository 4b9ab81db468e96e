//! Command-line entry points of `competency`.

/// Arguments of the `Assess` command (placeholder until implemented).
#[derive(Debug, clap::Args)]
pub struct AssessArgs {
    /// Free-form arguments (placeholder).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs the `Assess` command.
pub fn run_assess(_args: AssessArgs) -> anyhow::Result<()> {
    anyhow::bail!("`Assess` is not implemented yet")
}

/// Arguments of the `BenchEtgoa` command (placeholder until implemented).
#[derive(Debug, clap::Args)]
pub struct BenchEtgoaArgs {
    /// Free-form arguments (placeholder).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs the `BenchEtgoa` command.
pub fn run_bench_etgoa(_args: BenchEtgoaArgs) -> anyhow::Result<()> {
    anyhow::bail!("`BenchEtgoa` is not implemented yet")
}

