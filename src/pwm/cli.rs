//! Command-line entry points of `pwm`.

/// Arguments of the `PwmTrain` command (placeholder until implemented).
#[derive(Debug, clap::Args)]
pub struct PwmTrainArgs {
    /// Free-form arguments (placeholder).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs the `PwmTrain` command.
pub fn run_pwm_train(_args: PwmTrainArgs) -> anyhow::Result<()> {
    anyhow::bail!("`PwmTrain` is not implemented yet")
}

/// Arguments of the `PwmEval` command (placeholder until implemented).
#[derive(Debug, clap::Args)]
pub struct PwmEvalArgs {
    /// Free-form arguments (placeholder).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs the `PwmEval` command.
pub fn run_pwm_eval(_args: PwmEvalArgs) -> anyhow::Result<()> {
    anyhow::bail!("`PwmEval` is not implemented yet")
}

/// Arguments of the `Forecast` command (placeholder until implemented).
#[derive(Debug, clap::Args)]
pub struct ForecastArgs {
    /// Free-form arguments (placeholder).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs the `Forecast` command.
pub fn run_forecast(_args: ForecastArgs) -> anyhow::Result<()> {
    anyhow::bail!("`Forecast` is not implemented yet")
}

/// Arguments of the `BenchForecast` command (placeholder until implemented).
#[derive(Debug, clap::Args)]
pub struct BenchForecastArgs {
    /// Free-form arguments (placeholder).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

/// Runs the `BenchForecast` command.
pub fn run_bench_forecast(_args: BenchForecastArgs) -> anyhow::Result<()> {
    anyhow::bail!("`BenchForecast` is not implemented yet")
}

