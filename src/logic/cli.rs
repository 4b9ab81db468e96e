//! Command-line entry points of `logic`.

/// Arguments of the `Logic` command (placeholder until implemented).
#[derive(Debug, clap::Args)]
pub struct LogicArgs {
    /// Free-form arguments (placeholder).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs the `Logic` command.
pub fn run_logic(_args: LogicArgs) -> anyhow::Result<()> {
    anyhow::bail!("`Logic` is not implemented yet")
}

/// Arguments of the `BenchLogic` command (placeholder until implemented).
#[derive(Debug, clap::Args)]
pub struct BenchLogicArgs {
    /// Free-form arguments (placeholder).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs the `BenchLogic` command.
pub fn run_bench_logic(_args: BenchLogicArgs) -> anyhow::Result<()> {
    anyhow::bail!("`BenchLogic` is not implemented yet")
}

