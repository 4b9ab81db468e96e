//! Server lifecycle: `alpaca serve`, `alpaca migrate`, `alpaca config show`, and the
//! [`Server`] they (and the integration tests) build.
//!
//! [`Server::build`] loads nothing by itself: give it [`Settings`]. It opens and
//! migrates the database, marks jobs left `running` as `interrupted`, resolves the
//! bearer tokens (generating the dev token when configured to), prepares TLS
//! (generating a self-signed certificate under `<data_dir>/tls/` when config names
//! none) and binds the listener (port 0 = any free port). [`Server::run_until`]
//! serves until the given future resolves, then shuts down gracefully: `/readyz`
//! turns 503, new connections stop, in-flight requests get
//! `server.shutdown_grace_secs` to finish, running live sessions are stopped (their
//! `end` event, reason `shutdown`, is published and their summary stored, within the
//! same grace), websocket clients are closed with 1001,
//! running jobs are asked to cancel and, if still running after the grace period,
//! marked `interrupted`; finally the database pool is closed (WAL checkpointed).

use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Duration;

use anyhow::Context;

use crate::api::{self, AppState, auth::Tokens, tls};
use crate::config::Settings;

/// Arguments of `alpaca serve`.
#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// Listen on this address instead of `server.host`.
    #[arg(long, value_name = "IP")]
    pub host: Option<String>,
    /// Listen on this port instead of `server.port` (0 = any free port).
    #[arg(long, value_name = "PORT")]
    pub port: Option<u16>,
    /// This node's role instead of `cluster.role`: `all` (API + in-process jobs),
    /// `api` (V&V runs queued for workers), `worker` (claims chunks, no HTTP).
    #[arg(long, value_name = "ROLE")]
    pub role: Option<String>,
}

/// A built server, bound and ready to run.
pub struct Server {
    state: AppState,
    listener: std::net::TcpListener,
    local_addr: SocketAddr,
    tls: Option<(axum_server::tls_rustls::RustlsConfig, tls::TlsFiles)>,
}

impl Server {
    /// Opens the store, runs migrations, prepares tokens and TLS, binds the port.
    pub async fn build(settings: Settings) -> anyhow::Result<Server> {
        let tokens = Tokens::from_settings(&settings)?;
        let tls = if settings.server.tls {
            let files = tls::ensure_files(&settings)?;
            let cfg = tls::rustls_config(&files).await?;
            Some((cfg, files))
        } else {
            None
        };
        let addr = format!("{}:{}", settings.server.host, settings.server.port);
        let listener = std::net::TcpListener::bind(&addr)
            .with_context(|| format!("binding {addr} (server.host / server.port)"))?;
        listener.set_nonblocking(true)?;
        let local_addr = listener.local_addr()?;
        let state = AppState::new(settings, tokens).await?;
        if state.settings.cluster.role == "api" {
            // The served world-model versions (installed by any node).
            tokio::spawn(crate::service::models::run_sync(
                state.models.clone(),
                crate::service::cluster::cli::sync_period(&state.settings),
                state.hub.closing(),
            ));
            // Workers' events (shared event log) reach this node's websocket clients.
            tokio::spawn(crate::service::cluster::events::relay(
                state.store.clone(),
                state.hub.clone(),
                std::time::Duration::from_millis(state.settings.cluster.poll_ms.max(10)),
                match state.settings.cluster.event_retention_secs {
                    0 => None,
                    s => Some(std::time::Duration::from_secs(s)),
                },
                state.hub.closing(),
            ));
        }
        Ok(Server {
            state,
            listener,
            local_addr,
            tls,
        })
    }

    /// The bound address.
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// `https://127.0.0.1:PORT` (or `http://…` with TLS off).
    pub fn base_url(&self) -> String {
        let scheme = if self.tls.is_some() { "https" } else { "http" };
        format!("{scheme}://{}", self.local_addr)
    }

    /// The shared state (store, jobs, hub, settings).
    pub fn state(&self) -> &AppState {
        &self.state
    }

    /// The certificate files in use (TLS on).
    pub fn tls_files(&self) -> Option<&tls::TlsFiles> {
        self.tls.as_ref().map(|(_, f)| f)
    }

    /// Serves until `shutdown` resolves, then shuts down gracefully (module docs).
    pub async fn run_until(
        self,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> anyhow::Result<()> {
        let Server {
            state,
            listener,
            tls,
            ..
        } = self;
        let app = api::router(state.clone());
        let handle = axum_server::Handle::new();
        let serve = {
            let handle = handle.clone();
            let make = app.into_make_service();
            match tls {
                Some((cfg, _)) => tokio::spawn(async move {
                    axum_server::from_tcp_rustls(listener, cfg)?
                        .handle(handle)
                        .serve(make)
                        .await
                }),
                None => tokio::spawn(async move {
                    axum_server::from_tcp(listener)?
                        .handle(handle)
                        .serve(make)
                        .await
                }),
            }
        };
        state.ready.store(true, Ordering::SeqCst);
        let grace = Duration::from_secs(state.settings.server.shutdown_grace_secs);
        tokio::select! {
            r = serve => {
                // The server stopped on its own: an error (it does not stop otherwise).
                state.ready.store(false, Ordering::SeqCst);
                r.context("server task")?.context("serving")?;
                return Ok(());
            }
            _ = shutdown => {}
        }
        tracing::info!(
            grace_secs = grace.as_secs(),
            "shutting down: finishing in-flight requests and jobs"
        );
        state.ready.store(false, Ordering::SeqCst);
        handle.graceful_shutdown(Some(grace));
        // Live sessions first: their `end` events still reach the websocket clients,
        // and their summaries are stored before the store closes.
        state.live.shutdown(grace).await;
        state.hub.close_all();
        state.jobs.shutdown(grace).await;
        // Wait for connections to drain (bounded by the grace period + a margin).
        let deadline = tokio::time::Instant::now() + grace + Duration::from_secs(1);
        while handle.connection_count() > 0 && tokio::time::Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        state.store.close().await;
        tracing::info!("shut down");
        Ok(())
    }
}

/// Resolves on SIGINT (Ctrl-C) or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        if tokio::signal::ctrl_c().await.is_err() {
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => tracing::info!("received SIGINT"),
        _ = term => tracing::info!("received SIGTERM"),
    }
}

/// The server's tokio runtime. Every worker and blocking-pool thread sets libtorch's
/// intra-op threads on start: with OpenMP the count is a per-thread setting, so the
/// main thread's [`configure_torch`] alone would leave `spawn_blocking` forecasts
/// running on all cores.
fn runtime(settings: &Settings) -> anyhow::Result<tokio::runtime::Runtime> {
    let torch_threads = settings.compute.torch_threads;
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(settings.server.worker_threads)
        .thread_name("alpaca-async")
        .on_thread_start(move || tch::set_num_threads(torch_threads))
        .enable_all()
        .build()
        .context("starting the tokio runtime")
}

/// Sets libtorch's thread pools from `[compute]` (call once, before any tch work).
pub fn configure_torch(settings: &Settings) {
    tch::set_num_threads(settings.compute.torch_threads);
    tch::set_num_interop_threads(settings.compute.torch_interop_threads);
}

/// Runs the server until SIGINT/SIGTERM.
pub fn run_serve(config: Option<PathBuf>, args: ServeArgs) -> anyhow::Result<()> {
    let mut settings = Settings::load(config.as_deref())?;
    if let Some(h) = args.host {
        settings.server.host = h;
    }
    if let Some(p) = args.port {
        settings.server.port = p;
    }
    if let Some(r) = args.role {
        anyhow::ensure!(
            ["all", "api", "worker"].contains(&r.as_str()),
            "--role: `{r}` is not one of all, api, worker"
        );
        settings.cluster.role = r;
    }
    if settings.cluster.role == "worker" {
        return crate::service::cluster::cli::run_worker_with(settings, Default::default());
    }
    crate::telemetry::init(&settings.log);
    configure_torch(&settings);
    let rt = runtime(&settings)?;
    let result = rt.block_on(async move {
        let server = Server::build(settings).await?;
        let st = server.state().clone();
        eprintln!(
            "alpaca {} serving {}",
            env!("CARGO_PKG_VERSION"),
            server.base_url()
        );
        eprintln!("  database  {}", st.settings.database_url());
        if let Some(files) = server.tls_files() {
            let how = if files.generated {
                "generated self-signed"
            } else {
                "using"
            };
            eprintln!(
                "  tls       {how} {} (curl -k, or --cacert that file)",
                files.cert.display()
            );
        } else {
            eprintln!("  tls       OFF (server.tls = false): plain HTTP");
        }
        if let Some(dev) = &st.auth.dev_token {
            let how = if dev.generated { "generated" } else { "from" };
            eprintln!(
                "  dev token {}  ({how} {})",
                dev.token.expose(),
                dev.path.display()
            );
            eprintln!(
                "            use: -H 'Authorization: Bearer {}'",
                dev.token.expose()
            );
        }
        eprintln!("  docs      {}/api/v1/docs", server.base_url());
        tracing::info!(addr = %server.local_addr(), "listening");
        server.run_until(shutdown_signal()).await
    });
    rt.shutdown_timeout(Duration::from_secs(2));
    result
}

/// Applies migrations and exits.
pub fn run_migrate(config: Option<PathBuf>) -> anyhow::Result<()> {
    let settings = Settings::load(config.as_deref())?;
    crate::telemetry::init(&settings.log);
    let rt = runtime(&settings)?;
    rt.block_on(async {
        let store = crate::store::Store::connect(&settings)
            .await
            .with_context(|| format!("opening {}", settings.database_url()))?;
        store.migrate().await.context("applying migrations")?;
        store.close().await;
        println!("migrations applied to {}", settings.database_url());
        Ok(())
    })
}

/// Prints the effective configuration (secrets masked).
pub fn run_config_show(config: Option<PathBuf>) -> anyhow::Result<()> {
    let settings = Settings::load(config.as_deref())?;
    print!("{}", settings.to_masked_toml());
    Ok(())
}
