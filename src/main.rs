//! The `alpaca` binary: a light front that starts in milliseconds.
//!
//! It parses the whole command line (so `--help`, `--version` and every argument
//! error are answered here) and runs the commands that need no libtorch itself:
//! `config show`, `simulate`, `render`, `export` and `logic`. Every other command
//! is handed, with the same arguments, to `alpaca-full` next to this binary
//! (`exec`, so the process, its pid and its signals stay the same), which links
//! libtorch. Loading libtorch costs about a third of a second before `main` runs;
//! this binary does not load it at all: `build.rs` links it with
//! `--exclude-libs=ALL`, so no libtorch symbol is kept alive and the linker
//! drops the library (tests/cli checks with the loader's own trace).

use std::process::ExitCode;

use alpaca::cli::{Cli, Command, ConfigCmd};
use clap::Parser;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let config = cli.config.clone();
    let result = match cli.command {
        Command::Config(ConfigCmd::Show) => alpaca::server::run_config_show(config),
        Command::Simulate(a) => alpaca::app::cli::run_simulate(a),
        Command::Render(a) => alpaca::app::cli::run_render(a),
        Command::Export(a) => alpaca::app::cli::run_export(a),
        Command::Logic(a) => alpaca::logic::cli::run_logic(a),
        _ => Err(exec_full()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Replaces this process with `alpaca-full` (same arguments); returns only on failure.
fn exec_full() -> anyhow::Error {
    use std::os::unix::process::CommandExt;
    let full = match std::env::current_exe() {
        Ok(me) => me.with_file_name("alpaca-full"),
        Err(e) => return anyhow::anyhow!("cannot locate this binary to start alpaca-full: {e}"),
    };
    let err = std::process::Command::new(&full)
        .arg0("alpaca")
        .args(std::env::args_os().skip(1))
        .exec();
    anyhow::anyhow!(
        "cannot start {} (it runs every command that needs libtorch; build it with \
         `cargo build --release --locked --bins`): {err}",
        full.display()
    )
}
