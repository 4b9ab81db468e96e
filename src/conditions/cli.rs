//! Command-line entry points of `conditions`.

/// Arguments of the `Conditions` command (placeholder until implemented).
#[derive(Debug, clap::Args)]
pub struct ConditionsArgs {
    /// Free-form arguments (placeholder).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs the `Conditions` command.
pub fn run_conditions(_args: ConditionsArgs) -> anyhow::Result<()> {
    anyhow::bail!("`Conditions` is not implemented yet")
}

/// Arguments of the `BenchTrees` command (placeholder until implemented).
#[derive(Debug, clap::Args)]
pub struct BenchTreesArgs {
    /// Free-form arguments (placeholder).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs the `BenchTrees` command.
pub fn run_bench_trees(_args: BenchTreesArgs) -> anyhow::Result<()> {
    anyhow::bail!("`BenchTrees` is not implemented yet")
}

