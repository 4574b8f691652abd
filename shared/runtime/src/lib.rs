//! dqdmp-runtime: what every dqdmp service needs around its own logic — one set of command-line
//! flags ([`CommonArgs`]), the layered configuration (TOML file → environment → flags), the
//! Zenoh session, graceful shutdown, a liveliness token and a health summary per service.
//!
//! It *is not* a service framework: a service stays a plain `async fn run(config, ctx)`; this
//! crate only hands it a [`ServiceContext`] (session, keys, shutdown token, health counters).
//!
//! # Defaults (safe on a laptop, in CI and in tests)
//! - mode `peer`, listening on `tcp/127.0.0.1:0` (loopback, ephemeral port), connecting nowhere;
//! - multicast scouting **off**: nothing is ever sent to a multicast group unless a config
//!   file turns it on. Across machines, run `dqdmp router` and start every service with
//!   `--mode client --connect tcp/<router>:7447`.
//! - the router listens on `tcp/127.0.0.1:7447` unless told otherwise;
//! - `dqdmp up` and `dqdmp demo` ([`CommonArgs::isolated_by_default`]) listen nowhere unless
//!   told to.
//!
//! A native Zenoh file (`--zenoh-config`, [`ZenohFile`]) is the base of the session (TLS,
//! access control, ...): these defaults fill only what it leaves unset.
//!
//! # Layout
//! [`args`] (flags and file), [`zenoh_file`] (the native Zenoh file), [`shutdown`] (signals, time-limited draining), [`health`]
//! (counters, liveliness, health queryable), [`init_tracing`], and [`Node`] here (one open
//! session).

pub mod args;
pub mod health;
pub mod refusals;
pub mod shutdown;
pub mod zenoh_file;

pub use args::{CommonArgs, ConfigFile, Mode, SessionConfig, Settings};
pub use health::{Counter, Health, ServiceHandle};
pub use refusals::Refusals;
pub use shutdown::{run_with_shutdown, shutdown_on_signals};
pub use tokio_util::sync::CancellationToken;
pub use zenoh_file::ZenohFile;

use dqdmp_msgs::{KeyError, Keys};
use std::time::Duration;
use thiserror::Error;

/// Why the runtime could not start or stop cleanly.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum RuntimeError {
    /// The configuration file cannot be read or does not parse.
    #[error("config {path}: {reason}")]
    Config {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// A setting is invalid (bad endpoint, bad namespace, ...).
    #[error("invalid setting {name}: {reason}")]
    Setting {
        /// Setting name.
        name: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// Building a key failed.
    #[error(transparent)]
    Key(#[from] KeyError),
    /// Zenoh refused the configuration or an operation.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A service did not stop within the shutdown time limit.
    #[error("did not stop within {0:?}")]
    ShutdownTimeout(Duration),
}

impl RuntimeError {
    pub(crate) fn zenoh(e: impl std::fmt::Display) -> Self {
        Self::Zenoh(e.to_string())
    }
}

/// One open Zenoh session with its resolved settings: the process-level half of the runtime.
/// Several services may share one node (`dqdmp up`), or each run in its own process.
#[derive(Debug)]
pub struct Node {
    /// The session (cheap to clone).
    pub session: zenoh::Session,
    /// The key scheme under the configured namespace.
    pub keys: Keys,
    /// The settings the session was opened with.
    pub settings: Settings,
    /// The configuration file (empty when none was given): service sections are read from it.
    pub file: ConfigFile,
    /// Cancelled on Ctrl-C/SIGTERM (when created by [`Node::open_with_signals`]) or by the caller.
    pub shutdown: CancellationToken,
}

impl Node {
    /// Resolves `args` (reading `--config`), opens the session. The shutdown token is not tied
    /// to signals: tests and embedders cancel it themselves.
    pub async fn open(args: &CommonArgs) -> Result<Self, RuntimeError> {
        let file = match &args.config {
            Some(p) => ConfigFile::load(p)?,
            None => ConfigFile::default(),
        };
        let settings = args.resolve(&file)?;
        Self::open_settings(settings, file, CancellationToken::new()).await
    }

    /// As [`Node::open`], with the token cancelled by Ctrl-C or SIGTERM (a second signal exits).
    pub async fn open_with_signals(args: &CommonArgs) -> Result<Self, RuntimeError> {
        let mut node = Self::open(args).await?;
        node.shutdown = shutdown_on_signals();
        Ok(node)
    }

    /// Opens a session from already resolved settings.
    pub async fn open_settings(
        settings: Settings,
        file: ConfigFile,
        shutdown: CancellationToken,
    ) -> Result<Self, RuntimeError> {
        let keys = Keys::new(&settings.namespace)?;
        let config = settings.zenoh_config()?;
        let session = zenoh::open(config).await.map_err(RuntimeError::zenoh)?;
        tracing::info!(
            mode = %settings.mode,
            listen = ?settings.listen,
            connect = ?settings.connect,
            namespace = %settings.namespace,
            zenoh_config = ?settings.zenoh_file,
            zid = %session.zid(),
            "zenoh session open"
        );
        Ok(Self {
            session,
            keys,
            settings,
            file,
            shutdown,
        })
    }

    /// Declares a running service: its liveliness token `<root>/@health/<service>/<instance>`
    /// and a health queryable on the same key. Keep the handle alive while the service runs.
    pub async fn service(&self, service: &str) -> Result<ServiceContext, RuntimeError> {
        let health = Health::new(service, &self.settings.instance)?;
        let handle = health.declare(&self.session, &self.keys).await?;
        Ok(ServiceContext {
            session: self.session.clone(),
            keys: self.keys.clone(),
            shutdown: self.shutdown.child_token(),
            health,
            handle,
        })
    }

    /// The time limit for draining services after shutdown is requested.
    pub fn shutdown_timeout(&self) -> Duration {
        self.settings.shutdown_timeout
    }

    /// Closes the session (undeclares everything still declared).
    pub async fn close(self) -> Result<(), RuntimeError> {
        self.session.close().await.map_err(RuntimeError::zenoh)
    }
}

/// Logs to stderr (stdout stays free for `--json` output), filtered by `RUST_LOG`, else by
/// `default_filter` (e.g. `"info"`). Safe to call twice: a second call changes nothing.
pub fn init_tracing(default_filter: &str) {
    use tracing_subscriber::EnvFilter;
    let filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default_filter));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

/// A TCP port on 127.0.0.1 that was free a moment ago (bind to port 0, read it, release it).
/// For tests and benchmarks that must tell one process where another listens; the small race
/// with other programs is acceptable there, and never used by services themselves.
pub fn free_local_port() -> std::io::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// Settings for a peer on loopback, listening on `listen_port` (0: any) and connecting to
/// `connect_ports`; no multicast. For tests and tools.
pub fn loopback_settings(listen_port: u16, connect_ports: &[u16], namespace: &str) -> Settings {
    Settings {
        listen: vec![format!("tcp/127.0.0.1:{listen_port}")],
        connect: connect_ports
            .iter()
            .map(|p| format!("tcp/127.0.0.1:{p}"))
            .collect(),
        namespace: namespace.to_owned(),
        ..Settings::default()
    }
}

/// What a service's `run` receives.
#[derive(Debug)]
pub struct ServiceContext {
    /// The shared session.
    pub session: zenoh::Session,
    /// The key scheme.
    pub keys: Keys,
    /// Cancelled when the process (or the embedding test) asks the service to stop.
    pub shutdown: CancellationToken,
    /// Counters exposed in the health summary.
    pub health: Health,
    /// Liveliness token and health queryable; dropped (undeclared) with the context.
    pub handle: ServiceHandle,
}
