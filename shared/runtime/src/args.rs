//! Command-line flags, the TOML configuration file and their layering.
//!
//! Precedence, highest first: flag, environment variable (`DQDMP_MODE`, `DQDMP_CONNECT`,
//! `DQDMP_LISTEN`, `DQDMP_NAMESPACE`, `DQDMP_CONFIG`, `DQDMP_INSTANCE`; lists comma-separated),
//! the `[session]` section of the `--config` file, the built-in default.
//!
//! The file holds one section per service (`[session]`, `[mocap]`, `[filter]`, `[arm]`,
//! `[skills]`, `[gateway]`); an unknown section is an error, and each section rejects unknown
//! keys when its owner parses it, so a typo never silently falls back to a default.

use crate::RuntimeError;
use serde::Deserialize;
use serde::de::DeserializeOwned;
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Sections a configuration file may hold.
pub const SECTIONS: &[&str] = &[
    "session", "mocap", "filter", "arm", "skills", "gateway", "ros2",
];

/// Default router endpoint (`dqdmp router` listens here unless told otherwise).
pub const DEFAULT_ROUTER_LISTEN: &str = "tcp/127.0.0.1:7447";

/// Default listen endpoint of peers and clients: loopback, any free port.
pub const DEFAULT_PEER_LISTEN: &str = "tcp/127.0.0.1:0";

/// Zenoh session mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Talks to other peers directly and through routers.
    #[default]
    Peer,
    /// Talks only through the router it connects to.
    Client,
    /// Routes for clients and peers.
    Router,
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Peer => "peer",
            Self::Client => "client",
            Self::Router => "router",
        })
    }
}

/// The flags every service takes (`#[command(flatten)]`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct CommonArgs {
    /// Zenoh mode.
    #[arg(long, value_enum, env = "DQDMP_MODE")]
    pub mode: Option<Mode>,
    /// Endpoint(s) to connect to, e.g. `tcp/10.0.0.1:7447` (repeat or comma-separate).
    #[arg(long, env = "DQDMP_CONNECT", value_delimiter = ',')]
    pub connect: Vec<String>,
    /// Endpoint(s) to listen on (default loopback only: `tcp/127.0.0.1:0`, router `:7447`).
    #[arg(long, env = "DQDMP_LISTEN", value_delimiter = ',')]
    pub listen: Vec<String>,
    /// Key root of every key expression (default `dqdmp`).
    #[arg(long, env = "DQDMP_NAMESPACE")]
    pub namespace: Option<String>,
    /// TOML configuration file (sections `[session]`, `[mocap]`, `[filter]`, ...).
    #[arg(long, env = "DQDMP_CONFIG")]
    pub config: Option<PathBuf>,
    /// Instance name in liveliness and health keys (default `<host>-<pid>`).
    #[arg(long, env = "DQDMP_INSTANCE")]
    pub instance: Option<String>,
}

/// The `[session]` section of the configuration file.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionConfig {
    /// Zenoh mode.
    pub mode: Option<Mode>,
    /// Endpoints to connect to.
    pub connect: Option<Vec<String>>,
    /// Endpoints to listen on.
    pub listen: Option<Vec<String>>,
    /// Key root.
    pub namespace: Option<String>,
    /// Instance name.
    pub instance: Option<String>,
    /// Multicast scouting (default false). Only for a LAN where that is wanted.
    pub multicast_scouting: Option<bool>,
    /// Time limit for a graceful shutdown, ms (default 3000).
    pub shutdown_timeout_ms: Option<u64>,
}

/// A parsed configuration file: known sections, each parsed on demand by its owner.
#[derive(Debug, Clone, Default)]
pub struct ConfigFile {
    path: Option<PathBuf>,
    table: toml::Table,
}

impl ConfigFile {
    /// Reads and parses `path`, rejecting unknown sections.
    pub fn load(path: &Path) -> Result<Self, RuntimeError> {
        let text = std::fs::read_to_string(path).map_err(|e| RuntimeError::Config {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Self::parse(&text, Some(path))
    }

    /// Parses TOML text (the path is only used in messages).
    pub fn parse(text: &str, path: Option<&Path>) -> Result<Self, RuntimeError> {
        let shown = || path.map_or_else(|| "<inline>".to_owned(), |p| p.display().to_string());
        let table: toml::Table = toml::from_str(text).map_err(|e| RuntimeError::Config {
            path: shown(),
            reason: e.to_string(),
        })?;
        if let Some(unknown) = table.keys().find(|k| !SECTIONS.contains(&k.as_str())) {
            return Err(RuntimeError::Config {
                path: shown(),
                reason: format!(
                    "unknown section [{unknown}] (known: {})",
                    SECTIONS.join(", ")
                ),
            });
        }
        Ok(Self {
            path: path.map(Path::to_path_buf),
            table,
        })
    }

    /// The directory of the file (relative paths in sections are resolved against it).
    pub fn dir(&self) -> Option<&Path> {
        self.path.as_deref().and_then(Path::parent)
    }

    /// Parses section `name` as `T` (its `Default` when the section is absent).
    pub fn section<T: DeserializeOwned + Default>(&self, name: &str) -> Result<T, RuntimeError> {
        match self.table.get(name) {
            None => Ok(T::default()),
            Some(v) => v
                .clone()
                .try_into()
                .map_err(|e: toml::de::Error| RuntimeError::Config {
                    path: self
                        .path
                        .as_ref()
                        .map_or_else(|| "<inline>".to_owned(), |p| p.display().to_string()),
                    reason: format!("[{name}]: {e}"),
                }),
        }
    }
}

/// Fully resolved session settings.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Zenoh mode.
    pub mode: Mode,
    /// Connect endpoints.
    pub connect: Vec<String>,
    /// Listen endpoints.
    pub listen: Vec<String>,
    /// Key root.
    pub namespace: String,
    /// Instance name.
    pub instance: String,
    /// Multicast scouting.
    pub multicast_scouting: bool,
    /// Graceful shutdown time limit.
    pub shutdown_timeout: Duration,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            mode: Mode::Peer,
            connect: Vec::new(),
            listen: vec![DEFAULT_PEER_LISTEN.to_owned()],
            namespace: dqdmp_msgs::DEFAULT_ROOT.to_owned(),
            instance: default_instance(),
            multicast_scouting: false,
            shutdown_timeout: Duration::from_secs(3),
        }
    }
}

fn sanitize(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.') {
                c
            } else {
                '_'
            }
        })
        .take(40)
        .collect()
}

/// `<host>-<pid>`, made a valid key chunk.
pub fn default_instance() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| sanitize(h.trim()))
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "local".to_owned());
    format!("{host}-{}", std::process::id())
}

impl CommonArgs {
    /// Layers flags/env over the file's `[session]` over the defaults.
    pub fn resolve(&self, file: &ConfigFile) -> Result<Settings, RuntimeError> {
        let s: SessionConfig = file.section("session")?;
        let d = Settings::default();
        let mode = self.mode.or(s.mode).unwrap_or(d.mode);
        let pick = |flag: &Vec<String>, file: Option<Vec<String>>| {
            if flag.is_empty() {
                file
            } else {
                Some(flag.clone())
            }
        };
        let listen = pick(&self.listen, s.listen).unwrap_or_else(|| {
            vec![
                if mode == Mode::Router {
                    DEFAULT_ROUTER_LISTEN
                } else {
                    DEFAULT_PEER_LISTEN
                }
                .to_owned(),
            ]
        });
        let settings = Settings {
            mode,
            connect: pick(&self.connect, s.connect).unwrap_or_default(),
            listen,
            namespace: self
                .namespace
                .clone()
                .or(s.namespace)
                .unwrap_or(d.namespace),
            instance: self.instance.clone().or(s.instance).unwrap_or(d.instance),
            multicast_scouting: s.multicast_scouting.unwrap_or(false),
            shutdown_timeout: s
                .shutdown_timeout_ms
                .map_or(d.shutdown_timeout, Duration::from_millis),
        };
        settings.validate()?;
        Ok(settings)
    }
}

impl Settings {
    /// Checks names and endpoint syntax before Zenoh sees them (clearer messages).
    pub fn validate(&self) -> Result<(), RuntimeError> {
        dqdmp_msgs::Keys::new(&self.namespace).map_err(|e| RuntimeError::Setting {
            name: "namespace",
            reason: e.to_string(),
        })?;
        dqdmp_msgs::validate_name(&self.instance).map_err(|e| RuntimeError::Setting {
            name: "instance",
            reason: e.to_string(),
        })?;
        for (name, eps) in [("listen", &self.listen), ("connect", &self.connect)] {
            for ep in eps.iter() {
                ep.parse::<zenoh::config::EndPoint>()
                    .map_err(|e| RuntimeError::Setting {
                        name,
                        reason: format!("{ep:?}: {e}"),
                    })?;
            }
        }
        if self.mode == Mode::Client && self.connect.is_empty() {
            return Err(RuntimeError::Setting {
                name: "connect",
                reason: "client mode needs --connect tcp/<router>:7447".into(),
            });
        }
        Ok(())
    }

    /// The Zenoh configuration these settings describe.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, RuntimeError> {
        let mut c = zenoh::Config::default();
        let json = |v: &Vec<String>| serde_json_list(v);
        let mut set = |k: &str, v: String| {
            c.insert_json5(k, &v)
                .map_err(|e| RuntimeError::Zenoh(format!("{k} = {v}: {e}")))
        };
        set("mode", format!("\"{}\"", self.mode))?;
        set("listen/endpoints", json(&self.listen))?;
        set("connect/endpoints", json(&self.connect))?;
        set(
            "scouting/multicast/enabled",
            self.multicast_scouting.to_string(),
        )?;
        // HLC timestamps let subscribers order samples from several sources.
        set("timestamping/enabled", "true".into())?;
        Ok(c)
    }
}

/// `["a","b"]` with JSON string escaping (endpoints are validated, but never trust a quote).
fn serde_json_list(v: &[String]) -> String {
    let items: Vec<String> = v
        .iter()
        .map(|s| {
            let escaped: String = s
                .chars()
                .flat_map(|c| match c {
                    '"' => vec!['\\', '"'],
                    '\\' => vec!['\\', '\\'],
                    c => vec![c],
                })
                .collect();
            format!("\"{escaped}\"")
        })
        .collect();
    format!("[{}]", items.join(","))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        common: CommonArgs,
    }

    #[test]
    fn defaults_are_loopback_peer_without_multicast() {
        let s = CommonArgs::default()
            .resolve(&ConfigFile::default())
            .unwrap();
        assert_eq!(s.mode, Mode::Peer);
        assert_eq!(s.listen, vec!["tcp/127.0.0.1:0"]);
        assert!(s.connect.is_empty());
        assert!(!s.multicast_scouting);
        assert_eq!(s.namespace, "dqdmp");
        let c = s.zenoh_config().unwrap();
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        let router = CommonArgs {
            mode: Some(Mode::Router),
            ..Default::default()
        }
        .resolve(&ConfigFile::default())
        .unwrap();
        assert_eq!(router.listen, vec!["tcp/127.0.0.1:7447"]);
    }

    #[test]
    fn flags_override_the_file() {
        let file = ConfigFile::parse(
            "[session]\nmode = \"client\"\nconnect = [\"tcp/10.0.0.1:7447\"]\nnamespace = \"lab\"\n\
             shutdown_timeout_ms = 500\n[mocap]\nanything = 1\n",
            None,
        )
        .unwrap();
        let from_file = CommonArgs::default().resolve(&file).unwrap();
        assert_eq!(from_file.mode, Mode::Client);
        assert_eq!(from_file.connect, vec!["tcp/10.0.0.1:7447"]);
        assert_eq!(from_file.namespace, "lab");
        assert_eq!(from_file.shutdown_timeout, Duration::from_millis(500));
        let cli = Cli::try_parse_from([
            "x",
            "--mode",
            "peer",
            "--namespace",
            "other",
            "--connect",
            "tcp/127.0.0.1:1,tcp/127.0.0.1:2",
        ])
        .unwrap();
        let s = cli.common.resolve(&file).unwrap();
        assert_eq!(s.mode, Mode::Peer);
        assert_eq!(s.namespace, "other");
        assert_eq!(s.connect, vec!["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_rejected() {
        assert!(ConfigFile::parse("[sesion]\nmode = \"peer\"\n", None).is_err());
        let f = ConfigFile::parse("[session]\nmdoe = \"peer\"\n", None).unwrap();
        assert!(CommonArgs::default().resolve(&f).is_err());
        let f = ConfigFile::parse("[session]\nmode = \"mesh\"\n", None).unwrap();
        assert!(CommonArgs::default().resolve(&f).is_err());
        let bad_ns = CommonArgs {
            namespace: Some("a/*".into()),
            ..Default::default()
        };
        assert!(bad_ns.resolve(&ConfigFile::default()).is_err());
        let bad_ep = CommonArgs {
            listen: vec!["nonsense".into()],
            ..Default::default()
        };
        assert!(bad_ep.resolve(&ConfigFile::default()).is_err());
        let lonely_client = CommonArgs {
            mode: Some(Mode::Client),
            ..Default::default()
        };
        assert!(lonely_client.resolve(&ConfigFile::default()).is_err());
    }
}
