//! Typed configuration ([`Settings`]), loaded once at start-up.
//!
//! Layers, later wins:
//! 1. `config/default.toml` (read from the working directory when present, otherwise
//!    the copy compiled into the binary) — it lists **every** key with its default;
//! 2. `config/<ALPACA_ENV>.toml` when `ALPACA_ENV` is set (`test`, `production`);
//! 3. the file given with `--config FILE`;
//! 4. environment variables `ALPACA__SECTION__KEY` (`ALPACA__SERVER__PORT=9443`,
//!    `ALPACA__DATA_DIR=/tmp/x`); lists are comma-separated or TOML (`[\"a\",\"b\"]`).
//!
//! An unknown key or a value of the wrong type/range is a [`ConfigError`] naming the
//! key and where it came from. Secrets ([`Secret`]) never print: `Debug` and
//! `Serialize` mask them, which is what `alpaca config show` relies on.
//!
//! Start from [`Settings::load`] (process environment) or [`Settings::load_from`]
//! (explicit [`ConfigSources`], used by tests).

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use toml::Value;

const DEFAULT_TOML: &str = include_str!("../config/default.toml");
const TEST_TOML: &str = include_str!("../config/test.toml");
const PRODUCTION_TOML: &str = include_str!("../config/production.toml");

/// Prefix of configuration environment variables.
pub const ENV_PREFIX: &str = "ALPACA__";

/// A secret string (a bearer token): masked in `Debug` and `Serialize`.
#[derive(Clone, PartialEq, Eq, Deserialize)]
#[serde(transparent)]
pub struct Secret(String);

impl Secret {
    /// Wraps a secret value.
    pub fn new(s: impl Into<String>) -> Self {
        Secret(s.into())
    }
    /// The secret itself. Use only where it is needed (comparing a token).
    pub fn expose(&self) -> &str {
        &self.0
    }
}

impl fmt::Debug for Secret {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("\"********\"")
    }
}

impl Serialize for Secret {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str("********")
    }
}

/// The whole configuration. See `config/default.toml` for every key's meaning.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    /// Directory for the database, generated TLS certificate and dev token.
    pub data_dir: PathBuf,
    /// HTTP server.
    pub server: ServerSettings,
    /// SQLite store.
    pub database: DatabaseSettings,
    /// Bearer-token authentication.
    pub auth: AuthSettings,
    /// Background job runner.
    pub jobs: JobSettings,
    /// Websocket stream hub.
    pub stream: StreamSettings,
    /// Logging.
    pub log: LogSettings,
    /// libtorch threads.
    pub compute: ComputeSettings,
    /// Trained artefacts.
    pub models: ModelsSettings,
    /// V&V run caps.
    #[serde(default)]
    pub runs: RunSettings,
    /// Scale-out: this node's role and the work queue (issue 23).
    #[serde(default)]
    pub cluster: ClusterSettings,
}

/// `[runs]`: caps of `POST /runs` and `alpaca vv run` (larger requests → 422 naming
/// the field).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSettings {
    /// Most trajectories one run may ask for in all.
    pub max_trajectories: i64,
    /// Most `episodes` (per condition, replications K, or range draws) in one request.
    pub max_per_request: i64,
    /// Most forecast samples per prediction (`assess.samples`).
    pub max_prediction_samples: usize,
}

impl Default for RunSettings {
    fn default() -> Self {
        RunSettings {
            max_trajectories: 20_000,
            max_per_request: 5_000,
            max_prediction_samples: 1_000,
        }
    }
}

/// The task kinds worker nodes run (`cluster.kinds`): V&V run chunks, episodes
/// batch chunks, competency-model builds, strategy-model builds.
pub const WORKER_KINDS: [&str; 5] = [
    "vv_run",
    "episodes",
    "competency_model",
    "strategies",
    "train_world_model",
];

/// `[cluster]`: what this node does when several share one Postgres database.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClusterSettings {
    /// `all` (today's single process: API and in-process jobs), `api` (V&V runs
    /// are queued as chunks for worker nodes) or `worker` (claims chunks, no HTTP).
    pub role: String,
    /// Trajectory slots per queued chunk.
    pub chunk: usize,
    /// A claimed chunk's lease, in seconds: a worker silent for this long has its
    /// chunk claimed again.
    pub lease_secs: u64,
    /// How often a worker renews its lease, in seconds (well under `lease_secs`).
    pub heartbeat_secs: u64,
    /// How often an idle worker looks for work, in milliseconds.
    pub poll_ms: u64,
    /// Chunks a worker works on at once.
    pub concurrency: usize,
    /// How long the cluster's event log keeps an event, in seconds (0 = forever):
    /// API nodes prune older rows; a websocket client can resume a subscription
    /// from any event still kept.
    pub event_retention_secs: u64,
    /// Task kinds a worker claims (`vv_run`, `episodes`, `competency_model`,
    /// `strategies`, `train_world_model`; default all of them).
    pub kinds: Vec<String>,
}

impl Default for ClusterSettings {
    fn default() -> Self {
        ClusterSettings {
            role: "all".into(),
            chunk: 10,
            lease_secs: 30,
            heartbeat_secs: 5,
            poll_ms: 500,
            concurrency: 1,
            event_retention_secs: 86_400,
            kinds: WORKER_KINDS.iter().map(|k| k.to_string()).collect(),
        }
    }
}

/// `[models]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelsSettings {
    /// Directory of trained artefacts the server loads and installs (world models,
    /// ET-GOA calibration): `<dir>/<app>/pwm[-stochastic].*`.
    pub dir: PathBuf,
}

/// `[server]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServerSettings {
    /// Listen address.
    pub host: String,
    /// TCP port (0 = any free port).
    pub port: u16,
    /// Serve HTTPS; false = plain HTTP.
    pub tls: bool,
    /// PEM certificate chain (empty = generated self-signed).
    pub cert_file: String,
    /// PEM private key (empty = generated self-signed).
    pub key_file: String,
    /// Largest request body in bytes.
    pub body_limit_bytes: usize,
    /// Per-request timeout in seconds.
    pub request_timeout_secs: u64,
    /// Grace period for in-flight requests and jobs at shutdown, in seconds.
    pub shutdown_grace_secs: u64,
    /// Tokio worker threads.
    pub worker_threads: usize,
}

/// `[database]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatabaseSettings {
    /// sqlx URL or file path; empty = `sqlite://<data_dir>/alpaca.db`.
    pub url: String,
    /// Pool size.
    pub max_connections: u32,
    /// SQLite busy timeout in milliseconds.
    pub busy_timeout_ms: u64,
}

/// `[auth]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AuthSettings {
    /// Accepted bearer tokens.
    pub tokens: Vec<Secret>,
    /// Generate (once) and print a development token when `tokens` is empty.
    pub dev_token: bool,
}

/// `[jobs]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobSettings {
    /// Jobs running at the same time.
    pub max_concurrent: usize,
}

/// `[stream]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StreamSettings {
    /// Events buffered per topic.
    pub topic_buffer: usize,
    /// Outgoing messages buffered per client.
    pub client_buffer: usize,
    /// Subscriptions per client.
    pub max_subscriptions: usize,
    /// Ping interval in seconds.
    pub ping_interval_secs: u64,
}

/// `[log]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogSettings {
    /// tracing filter directives.
    pub level: String,
    /// `text` or `json`.
    pub format: String,
}

/// `[compute]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComputeSettings {
    /// libtorch intra-op threads.
    pub torch_threads: i32,
    /// libtorch inter-op threads.
    pub torch_interop_threads: i32,
}

/// Why the configuration could not be loaded. Every variant names the key (dotted
/// path) and the source (file or environment variable) it came from.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A key that no setting has.
    #[error("unknown config key `{key}` (in {source_name}){hint}")]
    UnknownKey {
        /// Dotted key.
        key: String,
        /// File or variable.
        source_name: String,
        /// ", did you mean …" or empty.
        hint: String,
    },
    /// A value of the wrong type or out of range.
    #[error("bad value for config key `{key}` (in {source_name}): {message}")]
    BadValue {
        /// Dotted key.
        key: String,
        /// File or variable (or "effective configuration" for cross-key checks).
        source_name: String,
        /// What is wrong.
        message: String,
    },
    /// A file that is not valid TOML, or cannot be read.
    #[error("cannot read config {source_name}: {message}")]
    File {
        /// File name.
        source_name: String,
        /// Parser or I/O message.
        message: String,
    },
}

/// Where configuration comes from (the layers above, made explicit for tests).
#[derive(Clone, Debug, Default)]
pub struct ConfigSources {
    /// Directory holding `default.toml` and the environment files; `None` = `./config`
    /// when it exists, else the compiled-in copies.
    pub config_dir: Option<PathBuf>,
    /// Environment name (`test`, `production`); `None` = only the defaults.
    pub env_name: Option<String>,
    /// Extra file (`--config FILE`).
    pub file: Option<PathBuf>,
    /// `ALPACA__…` variables as (name, value); others are ignored.
    pub env_vars: Vec<(String, String)>,
}

impl ConfigSources {
    /// The sources of this process: `./config`, `ALPACA_ENV`, `--config`, `ALPACA__*`.
    pub fn from_process(file: Option<&Path>) -> Self {
        ConfigSources {
            config_dir: None,
            env_name: std::env::var("ALPACA_ENV").ok().filter(|s| !s.is_empty()),
            file: file.map(Path::to_path_buf),
            env_vars: with_legacy_models_dir(
                std::env::vars()
                    .filter(|(k, _)| k.starts_with(ENV_PREFIX))
                    .collect(),
                std::env::var("ALPACA_MODELS_DIR").ok(),
            ),
        }
    }
}

/// The older `ALPACA_MODELS_DIR` variable, still honoured as `ALPACA__MODELS__DIR`
/// (which wins when both are set). The one place the process reads it.
fn with_legacy_models_dir(
    mut vars: Vec<(String, String)>,
    legacy: Option<String>,
) -> Vec<(String, String)> {
    let key = format!("{ENV_PREFIX}MODELS__DIR");
    if let Some(v) = legacy.filter(|v| !v.is_empty())
        && !vars.iter().any(|(k, _)| *k == key)
    {
        vars.push((key, v));
    }
    vars
}

impl Settings {
    /// Loads the configuration of this process (see the module docs for the layers).
    pub fn load(file: Option<&Path>) -> Result<Settings, ConfigError> {
        Settings::load_from(&ConfigSources::from_process(file))
    }

    /// Loads from explicit sources.
    pub fn load_from(src: &ConfigSources) -> Result<Settings, ConfigError> {
        let (defaults_name, defaults_text) = read_layer(src.config_dir.as_deref(), "default")?
            .unwrap_or_else(|| ("config/default.toml (built in)".into(), DEFAULT_TOML.into()));
        let defaults = parse_toml(&defaults_name, &defaults_text)?;
        let mut merged = defaults.clone();
        let mut origin: BTreeMap<String, String> = BTreeMap::new();
        if let Some(env) = &src.env_name {
            let (name, text) = match read_layer(src.config_dir.as_deref(), env)? {
                Some(layer) => layer,
                None => match env.as_str() {
                    "test" => ("config/test.toml (built in)".into(), TEST_TOML.into()),
                    "production" => (
                        "config/production.toml (built in)".into(),
                        PRODUCTION_TOML.into(),
                    ),
                    other => {
                        return Err(ConfigError::BadValue {
                            key: "ALPACA_ENV".into(),
                            source_name: "environment".into(),
                            message: format!("no config/{other}.toml (known: test, production)"),
                        });
                    }
                },
            };
            let layer = parse_toml(&name, &text)?;
            merge_layer(&defaults, &mut merged, &layer, &name, &mut origin, "")?;
        }
        if let Some(file) = &src.file {
            let name = file.display().to_string();
            let text = std::fs::read_to_string(file).map_err(|e| ConfigError::File {
                source_name: name.clone(),
                message: e.to_string(),
            })?;
            let layer = parse_toml(&name, &text)?;
            merge_layer(&defaults, &mut merged, &layer, &name, &mut origin, "")?;
        }
        let mut vars: Vec<&(String, String)> = src
            .env_vars
            .iter()
            .filter(|(k, _)| k.starts_with(ENV_PREFIX))
            .collect();
        vars.sort();
        for (name, raw) in vars {
            apply_env_var(&defaults, &mut merged, name, raw, &mut origin)?;
        }
        let settings = deserialize_naming_key(&defaults, &merged, &origin)?;
        settings.validate(&origin)?;
        Ok(settings)
    }

    /// The effective configuration as TOML, secrets masked (`alpaca config show`).
    pub fn to_masked_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# cannot render configuration: {e}\n"))
    }

    /// The SQLite URL: `database.url`, or `sqlite://<data_dir>/alpaca.db`.
    pub fn database_url(&self) -> String {
        let url = self.database.url.trim();
        if url.is_empty() {
            format!("sqlite://{}", self.data_dir.join("alpaca.db").display())
        } else if url.contains("://") || url.starts_with("sqlite:") {
            url.to_string()
        } else {
            format!("sqlite://{url}")
        }
    }

    /// Cross-key and range checks that serde cannot express.
    fn validate(&self, origin: &BTreeMap<String, String>) -> Result<(), ConfigError> {
        let bad = |key: &str, message: String| ConfigError::BadValue {
            key: key.into(),
            source_name: origin
                .get(key)
                .cloned()
                .unwrap_or_else(|| "config/default.toml".into()),
            message,
        };
        if self.server.host.trim().is_empty() {
            return Err(bad("server.host", "must not be empty".into()));
        }
        if !["all", "api", "worker"].contains(&self.cluster.role.as_str()) {
            return Err(bad(
                "cluster.role",
                format!("`{}` is not one of all, api, worker", self.cluster.role),
            ));
        }
        if self.cluster.chunk == 0 || self.cluster.concurrency == 0 {
            return Err(bad(
                "cluster.chunk",
                "cluster.chunk and cluster.concurrency must be at least 1".into(),
            ));
        }
        if self.cluster.kinds.is_empty()
            || self
                .cluster
                .kinds
                .iter()
                .any(|k| !WORKER_KINDS.contains(&k.as_str()))
        {
            return Err(bad(
                "cluster.kinds",
                format!(
                    "{:?}: name one or more of {}",
                    self.cluster.kinds,
                    WORKER_KINDS.join(", ")
                ),
            ));
        }
        if self.cluster.heartbeat_secs == 0
            || self.cluster.heartbeat_secs >= self.cluster.lease_secs
        {
            return Err(bad(
                "cluster.heartbeat_secs",
                format!(
                    "must be at least 1 and below cluster.lease_secs ({})",
                    self.cluster.lease_secs
                ),
            ));
        }
        if format!("{}:{}", self.server.host, self.server.port)
            .parse::<std::net::SocketAddr>()
            .is_err()
            && self.server.host != "localhost"
        {
            return Err(bad(
                "server.host",
                format!(
                    "`{}` is not an IP address (use e.g. 127.0.0.1 or 0.0.0.0)",
                    self.server.host
                ),
            ));
        }
        if self.server.cert_file.is_empty() != self.server.key_file.is_empty() {
            let key = if self.server.cert_file.is_empty() {
                "server.cert_file"
            } else {
                "server.key_file"
            };
            return Err(bad(
                key,
                "set both server.cert_file and server.key_file, or neither".into(),
            ));
        }
        if self.server.body_limit_bytes < 1024 {
            return Err(bad(
                "server.body_limit_bytes",
                "must be at least 1024".into(),
            ));
        }
        if self.server.request_timeout_secs == 0 {
            return Err(bad(
                "server.request_timeout_secs",
                "must be at least 1".into(),
            ));
        }
        if self.server.worker_threads == 0 {
            return Err(bad("server.worker_threads", "must be at least 1".into()));
        }
        if self.database.max_connections == 0 {
            return Err(bad("database.max_connections", "must be at least 1".into()));
        }
        if self.jobs.max_concurrent == 0 {
            return Err(bad("jobs.max_concurrent", "must be at least 1".into()));
        }
        if self.stream.topic_buffer == 0 {
            return Err(bad("stream.topic_buffer", "must be at least 1".into()));
        }
        if self.stream.client_buffer == 0 {
            return Err(bad("stream.client_buffer", "must be at least 1".into()));
        }
        if self.stream.max_subscriptions == 0 {
            return Err(bad("stream.max_subscriptions", "must be at least 1".into()));
        }
        if self.stream.ping_interval_secs == 0 {
            return Err(bad(
                "stream.ping_interval_secs",
                "must be at least 1".into(),
            ));
        }
        if self.compute.torch_threads < 1 {
            return Err(bad("compute.torch_threads", "must be at least 1".into()));
        }
        if self.compute.torch_interop_threads < 1 {
            return Err(bad(
                "compute.torch_interop_threads",
                "must be at least 1".into(),
            ));
        }
        if !matches!(self.log.format.as_str(), "text" | "json") {
            return Err(bad(
                "log.format",
                format!("`{}`: expected \"text\" or \"json\"", self.log.format),
            ));
        }
        if let Err(e) = tracing_subscriber::EnvFilter::try_new(&self.log.level) {
            return Err(bad("log.level", format!("`{}`: {e}", self.log.level)));
        }
        for (i, t) in self.auth.tokens.iter().enumerate() {
            if t.expose().len() < 8
                || t.expose()
                    .chars()
                    .any(|c| c.is_whitespace() || c.is_control())
            {
                return Err(bad(
                    "auth.tokens",
                    format!(
                        "token #{} must be at least 8 characters without spaces",
                        i + 1
                    ),
                ));
            }
        }
        if self.auth.tokens.is_empty() && !self.auth.dev_token {
            return Err(bad(
                "auth.tokens",
                "no bearer token configured and auth.dev_token = false: set auth.tokens \
                 (e.g. ALPACA__AUTH__TOKENS=...)"
                    .into(),
            ));
        }
        Ok(())
    }
}

fn read_layer(dir: Option<&Path>, name: &str) -> Result<Option<(String, String)>, ConfigError> {
    let dir = dir
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("config"));
    let path = dir.join(format!("{name}.toml"));
    if !path.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(|e| ConfigError::File {
        source_name: path.display().to_string(),
        message: e.to_string(),
    })?;
    Ok(Some((path.display().to_string(), text)))
}

fn parse_toml(name: &str, text: &str) -> Result<toml::Table, ConfigError> {
    text.parse::<toml::Table>().map_err(|e| ConfigError::File {
        source_name: name.into(),
        message: e.to_string(),
    })
}

fn join_key(prefix: &str, k: &str) -> String {
    if prefix.is_empty() {
        k.to_string()
    } else {
        format!("{prefix}.{k}")
    }
}

fn closest<'a>(key: &str, candidates: impl Iterator<Item = &'a String>) -> String {
    fn distance(a: &str, b: &str) -> usize {
        let b: Vec<char> = b.chars().collect();
        let mut prev: Vec<usize> = (0..=b.len()).collect();
        for (i, ca) in a.chars().enumerate() {
            let mut cur = vec![i + 1];
            for (j, cb) in b.iter().enumerate() {
                let sub = prev[j] + usize::from(ca != *cb);
                cur.push(sub.min(prev[j + 1] + 1).min(cur[j] + 1));
            }
            prev = cur;
        }
        prev[b.len()]
    }
    candidates
        .map(|c| (distance(key, c), c))
        .filter(|(d, _)| *d <= 3)
        .min()
        .map(|(_, c)| format!(", did you mean `{c}`?"))
        .unwrap_or_default()
}

/// Merges `layer` into `merged`, rejecting keys the defaults do not have.
fn merge_layer(
    defaults: &toml::Table,
    merged: &mut toml::Table,
    layer: &toml::Table,
    source: &str,
    origin: &mut BTreeMap<String, String>,
    prefix: &str,
) -> Result<(), ConfigError> {
    for (k, v) in layer {
        let key = join_key(prefix, k);
        let Some(default) = defaults.get(k) else {
            return Err(ConfigError::UnknownKey {
                hint: closest(k, defaults.keys()),
                key,
                source_name: source.into(),
            });
        };
        match (default, v) {
            (Value::Table(dt), Value::Table(lt)) => {
                let slot = merged
                    .entry(k.clone())
                    .or_insert_with(|| Value::Table(toml::Table::new()));
                if let Value::Table(mt) = slot {
                    merge_layer(dt, mt, lt, source, origin, &key)?;
                }
            }
            (Value::Table(_), _) => {
                return Err(ConfigError::BadValue {
                    key,
                    source_name: source.into(),
                    message: "expected a table (section)".into(),
                });
            }
            _ => {
                merged.insert(k.clone(), v.clone());
                origin.insert(key, source.into());
            }
        }
    }
    Ok(())
}

/// Applies one `ALPACA__SECTION__KEY` variable, coercing its text to the type of the
/// key's default.
fn apply_env_var(
    defaults: &toml::Table,
    merged: &mut toml::Table,
    name: &str,
    raw: &str,
    origin: &mut BTreeMap<String, String>,
) -> Result<(), ConfigError> {
    let path: Vec<String> = name[ENV_PREFIX.len()..]
        .split("__")
        .map(str::to_lowercase)
        .collect();
    let key = path.join(".");
    let source = format!("environment variable {name}");
    let mut dtable = defaults;
    let mut mtable = merged;
    for (i, part) in path.iter().enumerate() {
        let last = i + 1 == path.len();
        let Some(default) = dtable.get(part) else {
            return Err(ConfigError::UnknownKey {
                hint: closest(part, dtable.keys()),
                key,
                source_name: source,
            });
        };
        match default {
            Value::Table(dt) if !last => {
                dtable = dt;
                let slot = mtable
                    .entry(part.clone())
                    .or_insert_with(|| Value::Table(toml::Table::new()));
                let Value::Table(mt) = slot else {
                    unreachable!("merged mirrors defaults")
                };
                mtable = mt;
            }
            Value::Table(_) => {
                return Err(ConfigError::BadValue {
                    key,
                    source_name: source,
                    message: "is a section; set one of its keys (ALPACA__SECTION__KEY)".into(),
                });
            }
            _ if !last => {
                return Err(ConfigError::UnknownKey {
                    key,
                    source_name: source,
                    hint: String::new(),
                });
            }
            _ => {
                let value = coerce_env(default, raw).map_err(|message| ConfigError::BadValue {
                    key: key.clone(),
                    source_name: source.clone(),
                    message,
                })?;
                mtable.insert(part.clone(), value);
                origin.insert(key.clone(), source.clone());
            }
        }
    }
    Ok(())
}

fn coerce_env(default: &Value, raw: &str) -> Result<Value, String> {
    let raw_t = raw.trim();
    match default {
        Value::String(_) => Ok(Value::String(raw.to_string())),
        Value::Boolean(_) => match raw_t.to_ascii_lowercase().as_str() {
            "true" | "1" | "yes" | "on" => Ok(Value::Boolean(true)),
            "false" | "0" | "no" | "off" => Ok(Value::Boolean(false)),
            _ => Err(format!("`{raw}`: expected true or false")),
        },
        Value::Integer(_) => raw_t
            .parse::<i64>()
            .map(Value::Integer)
            .map_err(|_| format!("`{raw}`: expected an integer")),
        Value::Float(_) => raw_t
            .parse::<f64>()
            .map(Value::Float)
            .map_err(|_| format!("`{raw}`: expected a number")),
        Value::Array(_) => {
            if raw_t.starts_with('[') {
                let t: toml::Table = format!("v = {raw_t}")
                    .parse()
                    .map_err(|e| format!("`{raw}`: not a TOML array: {e}"))?;
                Ok(t.get("v").cloned().unwrap_or(Value::Array(vec![])))
            } else if raw_t.is_empty() {
                Ok(Value::Array(vec![]))
            } else {
                Ok(Value::Array(
                    raw_t
                        .split(',')
                        .map(|s| Value::String(s.trim().to_string()))
                        .collect(),
                ))
            }
        }
        other => Err(format!(
            "cannot be set from the environment (type {})",
            other.type_str()
        )),
    }
}

fn leaves(
    prefix: &str,
    t: &toml::Table,
    out: &mut Vec<(String, Vec<String>, Value)>,
    path: &mut Vec<String>,
) {
    for (k, v) in t {
        path.push(k.clone());
        match v {
            Value::Table(inner) => leaves(&join_key(prefix, k), inner, out, path),
            _ => out.push((join_key(prefix, k), path.clone(), v.clone())),
        }
        path.pop();
    }
}

fn set_leaf(t: &mut toml::Table, path: &[String], v: Value) {
    match path {
        [] => {}
        [last] => {
            t.insert(last.clone(), v);
        }
        [first, rest @ ..] => {
            if let Some(Value::Table(inner)) = t.get_mut(first) {
                set_leaf(inner, rest, v);
            }
        }
    }
}

/// Deserialises the merged table; on failure, finds the key responsible by trying each
/// non-default leaf alone over the defaults, so the error names it.
fn deserialize_naming_key(
    defaults: &toml::Table,
    merged: &toml::Table,
    origin: &BTreeMap<String, String>,
) -> Result<Settings, ConfigError> {
    let whole = Value::Table(merged.clone()).try_into::<Settings>();
    let err = match whole {
        Ok(s) => return Ok(s),
        Err(e) => e,
    };
    let mut ls = Vec::new();
    leaves("", merged, &mut ls, &mut Vec::new());
    for (key, path, value) in ls {
        let mut probe = defaults.clone();
        set_leaf(&mut probe, &path, value);
        if let Err(e) = Value::Table(probe).try_into::<Settings>() {
            return Err(ConfigError::BadValue {
                source_name: origin
                    .get(&key)
                    .cloned()
                    .unwrap_or_else(|| "config/default.toml".into()),
                key,
                message: e.message().trim().to_string(),
            });
        }
    }
    Err(ConfigError::BadValue {
        key: "(configuration)".into(),
        source_name: "effective configuration".into(),
        message: err.message().trim().to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sources(
        file_text: Option<&str>,
        vars: &[(&str, &str)],
    ) -> (ConfigSources, Option<tempfile::NamedTempFile>) {
        let file = file_text.map(|t| {
            let f = tempfile::NamedTempFile::new().unwrap();
            std::fs::write(f.path(), t).unwrap();
            f
        });
        let src = ConfigSources {
            config_dir: Some(PathBuf::from(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/config"
            ))),
            env_name: None,
            file: file.as_ref().map(|f| f.path().to_path_buf()),
            env_vars: vars
                .iter()
                .map(|(a, b)| (a.to_string(), b.to_string()))
                .collect(),
        };
        (src, file)
    }

    #[test]
    fn defaults_load_and_match_the_builtin_copy() {
        let (src, _f) = sources(None, &[]);
        let s = Settings::load_from(&src).unwrap();
        assert_eq!(s.server.port, 8443);
        assert!(s.server.tls);
        assert!(s.auth.dev_token);
        assert_eq!(s.database_url(), "sqlite://data/alpaca.db");
        let builtin = Settings::load_from(&ConfigSources {
            config_dir: Some(PathBuf::from("/nonexistent")),
            ..Default::default()
        })
        .unwrap();
        assert_eq!(builtin.to_masked_toml(), s.to_masked_toml());
    }

    #[test]
    fn env_vars_override_files_and_coerce_types() {
        let (src, _f) = sources(
            Some("[server]\nport = 9000\ntls = true\n"),
            &[
                ("ALPACA__SERVER__PORT", "9443"),
                ("ALPACA__SERVER__TLS", "false"),
                ("ALPACA__AUTH__TOKENS", "token-aaaaaaaa, token-bbbbbbbb"),
                ("ALPACA__DATA_DIR", "/tmp/alpaca-x"),
                ("OTHER_VAR", "ignored"),
            ],
        );
        let s = Settings::load_from(&src).unwrap();
        assert_eq!(s.server.port, 9443);
        assert!(!s.server.tls);
        assert_eq!(s.auth.tokens.len(), 2);
        assert_eq!(s.auth.tokens[1].expose(), "token-bbbbbbbb");
        assert_eq!(s.data_dir, PathBuf::from("/tmp/alpaca-x"));
    }

    #[test]
    fn models_dir_defaults_and_the_legacy_variable_is_an_alias_the_new_one_beats() {
        let (src, _f) = sources(None, &[]);
        assert_eq!(
            Settings::load_from(&src).unwrap().models.dir,
            PathBuf::from("models")
        );
        let vars = |legacy: Option<&str>, new: Option<&str>| {
            let base: Vec<(String, String)> = new
                .map(|v| vec![("ALPACA__MODELS__DIR".to_string(), v.to_string())])
                .unwrap_or_default();
            let (mut src, f) = sources(None, &[]);
            src.env_vars = with_legacy_models_dir(base, legacy.map(str::to_string));
            (Settings::load_from(&src).unwrap().models.dir, f)
        };
        assert_eq!(vars(Some("/old"), None).0, PathBuf::from("/old"));
        assert_eq!(vars(Some("/old"), Some("/new")).0, PathBuf::from("/new"));
        assert_eq!(vars(None, Some("/new")).0, PathBuf::from("/new"));
        assert_eq!(vars(Some(""), None).0, PathBuf::from("models"));
    }

    #[test]
    fn file_layer_overrides_defaults() {
        let (src, _f) = sources(Some("[jobs]\nmax_concurrent = 5\n"), &[]);
        assert_eq!(Settings::load_from(&src).unwrap().jobs.max_concurrent, 5);
    }

    #[test]
    fn unknown_keys_are_named() {
        let (src, _f) = sources(Some("[server]\nprot = 1\n"), &[]);
        let e = Settings::load_from(&src).unwrap_err().to_string();
        assert!(e.contains("unknown config key `server.prot`"), "{e}");
        assert!(e.contains("did you mean `port`"), "{e}");
        let (src, _f) = sources(Some("[serverx]\nport = 1\n"), &[]);
        let e = Settings::load_from(&src).unwrap_err().to_string();
        assert!(e.contains("`serverx`"), "{e}");
        let (src, _f) = sources(None, &[("ALPACA__SERVER__NOPE", "1")]);
        let e = Settings::load_from(&src).unwrap_err().to_string();
        assert!(
            e.contains("`server.nope`") && e.contains("ALPACA__SERVER__NOPE"),
            "{e}"
        );
    }

    #[test]
    fn bad_values_are_named() {
        for (text, key) in [
            ("[server]\nport = \"abc\"\n", "server.port"),
            ("[server]\nport = 70000\n", "server.port"),
            ("[jobs]\nmax_concurrent = -1\n", "jobs.max_concurrent"),
            ("[jobs]\nmax_concurrent = 0\n", "jobs.max_concurrent"),
            ("[log]\nformat = \"xml\"\n", "log.format"),
            ("[auth]\ntokens = [1]\n", "auth.tokens"),
            ("[auth]\ntokens = [\"short\"]\n", "auth.tokens"),
            ("server = 3\n", "server"),
            ("[server]\ncert_file = \"a.pem\"\n", "server.key_file"),
        ] {
            let (src, _f) = sources(Some(text), &[]);
            let e = Settings::load_from(&src).unwrap_err().to_string();
            assert!(e.contains(&format!("`{key}`")), "{text:?} → {e}");
        }
        let (src, _f) = sources(None, &[("ALPACA__SERVER__PORT", "http")]);
        let e = Settings::load_from(&src).unwrap_err().to_string();
        assert!(
            e.contains("`server.port`") && e.contains("ALPACA__SERVER__PORT"),
            "{e}"
        );
        let (src, _f) = sources(Some("not toml ["), &[]);
        assert!(matches!(
            Settings::load_from(&src),
            Err(ConfigError::File { .. })
        ));
    }

    #[test]
    fn production_requires_tokens() {
        let (mut src, _f) = sources(None, &[]);
        src.env_name = Some("production".into());
        let e = Settings::load_from(&src).unwrap_err().to_string();
        assert!(e.contains("`auth.tokens`"), "{e}");
        src.env_vars = vec![("ALPACA__AUTH__TOKENS".into(), "prod-token-123456".into())];
        let s = Settings::load_from(&src).unwrap();
        assert_eq!(s.log.format, "json");
        assert!(!s.auth.dev_token);
    }

    #[test]
    fn secrets_are_masked() {
        let (src, _f) = sources(None, &[("ALPACA__AUTH__TOKENS", "super-secret-token")]);
        let s = Settings::load_from(&src).unwrap();
        let shown = s.to_masked_toml();
        assert!(!shown.contains("super-secret-token"), "{shown}");
        assert!(shown.contains("********"));
        assert!(!format!("{s:?}").contains("super-secret-token"));
    }
}
