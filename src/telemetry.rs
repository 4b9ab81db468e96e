//! Logging and tracing: [`init`] installs the `tracing` subscriber once (text or JSON,
//! filter from `[log]` or `RUST_LOG`); [`spawn_blocking_with_span`] runs heavy work
//! (physics, libtorch, trees) on tokio's blocking pool *inside the caller's span*, so
//! its log lines keep the request id.

use std::sync::OnceLock;

use tracing_subscriber::EnvFilter;

use crate::config::LogSettings;

static INIT: OnceLock<()> = OnceLock::new();

/// Installs the global subscriber (idempotent: later calls do nothing). `RUST_LOG`,
/// when set, wins over `log.level`.
pub fn init(log: &LogSettings) {
    INIT.get_or_init(|| {
        let filter = std::env::var("RUST_LOG")
            .ok()
            .and_then(|f| EnvFilter::try_new(f).ok())
            .or_else(|| EnvFilter::try_new(&log.level).ok())
            .unwrap_or_else(|| EnvFilter::new("info"));
        let builder = tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_writer(std::io::stderr);
        let result = if log.format == "json" {
            builder.json().flatten_event(true).try_init()
        } else {
            builder.with_target(true).try_init()
        };
        // Another subscriber (e.g. a test harness) may already be installed: keep it.
        let _ = result;
    });
}

/// `tokio::task::spawn_blocking` that enters the current span on the blocking thread.
pub fn spawn_blocking_with_span<F, R>(f: F) -> tokio::task::JoinHandle<R>
where
    F: FnOnce() -> R + Send + 'static,
    R: Send + 'static,
{
    let span = tracing::Span::current();
    tokio::task::spawn_blocking(move || span.in_scope(f))
}

/// A progress bar for long CLI work (`len` steps): drawn on stderr when it is a
/// terminal, hidden otherwise (logs, CI, pipes), so callers need no checks.
///
/// ```ignore
/// let bar = alpaca::telemetry::progress_bar(n as u64, "simulating");
/// for _ in 0..n { work(); bar.inc(1); }
/// bar.finish_and_clear();
/// ```
pub fn progress_bar(len: u64, message: &str) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    if !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len);
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({eta} left)")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(message.to_string());
    bar
}
