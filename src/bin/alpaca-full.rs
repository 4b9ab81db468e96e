//! `alpaca-full`: every `alpaca` command, libtorch linked in. The `alpaca` front
//! binary (`src/main.rs`) hands it the commands that need libtorch; it can also be
//! run directly with the same arguments.

fn main() -> std::process::ExitCode {
    match alpaca::cli::main() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
