//! The `alpaca` binary: parses the command line and calls into the library.

fn main() -> std::process::ExitCode {
    match alpaca::cli::main() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
