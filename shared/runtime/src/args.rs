//! Command-line flags, the TOML configuration file and their layering.
//!
//! Precedence, highest first: flag, environment variable (`DQDMP_MODE`, `DQDMP_CONNECT`,
//! `DQDMP_LISTEN`, `DQDMP_NAMESPACE`, `DQDMP_CONFIG`, `DQDMP_ZENOH_CONFIG`, `DQDMP_INSTANCE`;
//! lists comma-separated), the `[session]` section of the `--config` file, the built-in default.
//!
//! A native Zenoh file (`--zenoh-config`, `[session] zenoh_config`) is the base of the session:
//! TLS, access control and every other Zenoh setting come from it. dqdmp's session settings
//! (mode, listen, connect, multicast scouting) given explicitly (flag, environment or
//! `[session]`) override the file; dqdmp's built-in defaults (loopback listener, multicast off)
//! only fill what the file leaves unset, so a file's `listen` is never replaced by a default.
//!
//! The file holds one section per service (`[session]`, `[mocap]`, `[filter]`, `[arm]`,
//! `[skills]`, `[gateway]`); an unknown section is an error, and each section rejects unknown
//! keys when its owner parses it, so a typo never silently falls back to a default.

use crate::RuntimeError;
use crate::zenoh_file::ZenohFile;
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
    /// Endpoint(s) to connect to, e.g. `tcp/198.51.100.1:7447` (repeat or comma-separate).
    #[arg(long, env = "DQDMP_CONNECT", value_delimiter = ',')]
    pub connect: Vec<String>,
    /// Endpoint(s) to listen on (default loopback only: `tcp/127.0.0.1:0`, router `:7447`;
    /// `dqdmp up` and `dqdmp demo`: none).
    #[arg(long, env = "DQDMP_LISTEN", value_delimiter = ',')]
    pub listen: Vec<String>,
    /// Key root of every key expression (default `dqdmp`).
    #[arg(long, env = "DQDMP_NAMESPACE")]
    pub namespace: Option<String>,
    /// TOML configuration file (sections `[session]`, `[mocap]`, `[filter]`, ...).
    #[arg(long, env = "DQDMP_CONFIG")]
    pub config: Option<PathBuf>,
    /// Native Zenoh configuration file (JSON5, JSON or YAML; Zenoh's own schema: TLS, access
    /// control, ...), the base of the session; explicit dqdmp flags are applied on top.
    #[arg(long, env = "DQDMP_ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
    /// Instance name in liveliness and health keys (default `<host>-<pid>`).
    #[arg(long, env = "DQDMP_INSTANCE")]
    pub instance: Option<String>,
    /// Set by the commands that run a whole system in one process (`dqdmp up`, `dqdmp demo`):
    /// when nothing configures listen endpoints, open none at all (an isolated in-process
    /// session) instead of the loopback default.
    #[arg(skip)]
    pub isolated_by_default: bool,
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
    /// Native Zenoh configuration file (relative to this file's directory).
    pub zenoh_config: Option<PathBuf>,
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
    /// The native Zenoh file the session starts from (none: Zenoh's defaults).
    pub zenoh_file: Option<PathBuf>,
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
            zenoh_file: None,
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
    /// Layers flags/env over the file's `[session]` over the Zenoh file over the defaults.
    pub fn resolve(&self, file: &ConfigFile) -> Result<Settings, RuntimeError> {
        let s: SessionConfig = file.section("session")?;
        let d = Settings::default();
        let zenoh_path = self.zenoh_config.clone().or_else(|| {
            s.zenoh_config
                .as_ref()
                .map(|p| file.dir().map_or_else(|| p.clone(), |dir| dir.join(p)))
        });
        let zf = zenoh_path.as_deref().map(ZenohFile::load).transpose()?;
        let zf = zf.as_ref();
        let file_mode = zf.map(ZenohFile::mode).transpose()?.flatten();
        let mode = self.mode.or(s.mode).or(file_mode).unwrap_or(d.mode);
        let from_zenoh = |key: &str| -> Result<Option<Vec<String>>, RuntimeError> {
            Ok(zf.map(|z| z.endpoints(key, mode)).transpose()?.flatten())
        };
        let pick = |flag: &Vec<String>, file: Option<Vec<String>>| {
            if flag.is_empty() {
                file
            } else {
                Some(flag.clone())
            }
        };
        let listen = match pick(&self.listen, s.listen) {
            Some(l) => l,
            None => from_zenoh("listen/endpoints")?.unwrap_or_else(|| match mode {
                Mode::Router => vec![DEFAULT_ROUTER_LISTEN.to_owned()],
                _ if self.isolated_by_default => Vec::new(),
                _ => vec![DEFAULT_PEER_LISTEN.to_owned()],
            }),
        };
        let connect = match pick(&self.connect, s.connect) {
            Some(c) => c,
            None => from_zenoh("connect/endpoints")?.unwrap_or_default(),
        };
        let multicast_scouting = match s.multicast_scouting {
            Some(m) => m,
            None => zf
                .map(|z| z.flag("scouting/multicast/enabled", mode))
                .transpose()?
                .flatten()
                .unwrap_or(false),
        };
        let settings = Settings {
            mode,
            connect,
            listen,
            namespace: self
                .namespace
                .clone()
                .or(s.namespace)
                .unwrap_or(d.namespace),
            instance: self.instance.clone().or(s.instance).unwrap_or(d.instance),
            multicast_scouting,
            shutdown_timeout: s
                .shutdown_timeout_ms
                .map_or(d.shutdown_timeout, Duration::from_millis),
            zenoh_file: zenoh_path,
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

    /// The Zenoh configuration these settings describe: the Zenoh file (or Zenoh's defaults)
    /// with the resolved mode, endpoints and scouting written over it. Those already hold the
    /// file's own values wherever no dqdmp setting was explicit (see [`CommonArgs::resolve`]).
    pub fn zenoh_config(&self) -> Result<zenoh::Config, RuntimeError> {
        let zf = self
            .zenoh_file
            .as_deref()
            .map(ZenohFile::load)
            .transpose()?;
        let mut c = zf
            .as_ref()
            .map_or_else(zenoh::Config::default, |z| z.config().clone());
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
        // HLC timestamps let subscribers order samples from several sources (unless the file
        // decides).
        if !zf
            .as_ref()
            .is_some_and(|z| z.sets("timestamping/enabled", self.mode))
        {
            set("timestamping/enabled", "true".into())?;
        }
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
            "[session]\nmode = \"client\"\nconnect = [\"tcp/198.51.100.1:7447\"]\nnamespace = \"lab\"\n\
             shutdown_timeout_ms = 500\n[mocap]\nanything = 1\n",
            None,
        )
        .unwrap();
        let from_file = CommonArgs::default().resolve(&file).unwrap();
        assert_eq!(from_file.mode, Mode::Client);
        assert_eq!(from_file.connect, vec!["tcp/198.51.100.1:7447"]);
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

    fn zenoh_file(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    fn with_zenoh(path: &Path) -> CommonArgs {
        CommonArgs {
            zenoh_config: Some(path.to_path_buf()),
            ..Default::default()
        }
    }

    #[test]
    fn a_zenoh_file_is_the_base_and_its_keys_beat_dqdmp_defaults() {
        let dir = tempfile::tempdir().unwrap();
        let p = zenoh_file(
            dir.path(),
            "client.json5",
            r#"{
              // a comment, as JSON5 allows
              mode: "client",
              connect: { endpoints: ["tcp/127.0.0.1:7999"] },
              listen: { endpoints: [] },
              scouting: { multicast: { enabled: true } },
              timestamping: { enabled: false },
              queries_default_timeout: 1234,
            }"#,
        );
        let s = with_zenoh(&p).resolve(&ConfigFile::default()).unwrap();
        assert_eq!(s.mode, Mode::Client);
        assert_eq!(s.connect, vec!["tcp/127.0.0.1:7999"]);
        assert!(s.listen.is_empty(), "the file's empty listen list is kept");
        assert!(s.multicast_scouting);
        assert_eq!(s.zenoh_file.as_deref(), Some(p.as_path()));
        let c = s.zenoh_config().unwrap();
        assert_eq!(c.get_json("mode").unwrap(), r#""client""#);
        assert_eq!(c.get_json("listen/endpoints").unwrap(), "[]");
        assert_eq!(
            c.get_json("connect/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:7999"]"#
        );
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "true");
        assert_eq!(c.get_json("timestamping/enabled").unwrap(), "false");
        // Keys dqdmp never touches come through as the file set them.
        assert_eq!(c.get_json("queries_default_timeout").unwrap(), "1234");
    }

    #[test]
    fn dqdmp_defaults_fill_what_the_zenoh_file_leaves_unset() {
        let dir = tempfile::tempdir().unwrap();
        let p = zenoh_file(
            dir.path(),
            "quiet.json5",
            "{ queries_default_timeout: 500 }",
        );
        let s = with_zenoh(&p).resolve(&ConfigFile::default()).unwrap();
        assert_eq!(s.mode, Mode::Peer);
        assert_eq!(s.listen, vec![DEFAULT_PEER_LISTEN]);
        assert!(!s.multicast_scouting);
        let c = s.zenoh_config().unwrap();
        // Zenoh's own defaults would be every interface and multicast on.
        assert_eq!(
            c.get_json("listen/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:0"]"#
        );
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(c.get_json("timestamping/enabled").unwrap(), "true");
        assert_eq!(c.get_json("queries_default_timeout").unwrap(), "500");
        let router = CommonArgs {
            mode: Some(Mode::Router),
            ..with_zenoh(&p)
        }
        .resolve(&ConfigFile::default())
        .unwrap();
        assert_eq!(router.listen, vec![DEFAULT_ROUTER_LISTEN]);
    }

    #[test]
    fn explicit_dqdmp_settings_override_the_zenoh_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = zenoh_file(
            dir.path(),
            "z.json5",
            r#"{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7999"] },
                 listen: { endpoints: ["tcp/127.0.0.1:7998"] },
                 scouting: { multicast: { enabled: true } } }"#,
        );
        let cli = Cli::try_parse_from([
            "x",
            "--zenoh-config",
            p.to_str().unwrap(),
            "--mode",
            "peer",
            "--listen",
            "tcp/127.0.0.1:7001",
            "--connect",
            "tcp/127.0.0.1:7002",
        ])
        .unwrap();
        let s = cli.common.resolve(&ConfigFile::default()).unwrap();
        assert_eq!(s.mode, Mode::Peer);
        assert_eq!(s.listen, vec!["tcp/127.0.0.1:7001"]);
        assert_eq!(s.connect, vec!["tcp/127.0.0.1:7002"]);
        let c = s.zenoh_config().unwrap();
        assert_eq!(c.get_json("mode").unwrap(), r#""peer""#);
        assert_eq!(
            c.get_json("listen/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:7001"]"#
        );
        // The TOML [session] section is explicit too: it beats the Zenoh file.
        let toml = ConfigFile::parse(
            "[session]\nlisten = [\"tcp/127.0.0.1:7003\"]\nmulticast_scouting = false\n",
            None,
        )
        .unwrap();
        let s = with_zenoh(&p).resolve(&toml).unwrap();
        assert_eq!(
            s.mode,
            Mode::Client,
            "the file's mode, nothing overrides it"
        );
        assert_eq!(s.listen, vec!["tcp/127.0.0.1:7003"]);
        assert_eq!(s.connect, vec!["tcp/127.0.0.1:7999"]);
        assert!(!s.multicast_scouting);
    }

    #[test]
    fn the_zenoh_file_comes_from_the_flag_or_the_toml_session() {
        let dir = tempfile::tempdir().unwrap();
        zenoh_file(
            dir.path(),
            "rel.json5",
            r#"{ listen: { endpoints: ["tcp/127.0.0.1:7101"] } }"#,
        );
        let other = zenoh_file(
            dir.path(),
            "other.yaml",
            "listen:\n  endpoints: [\"tcp/127.0.0.1:7102\"]\n",
        );
        let toml_path = dir.path().join("dqdmp.toml");
        std::fs::write(&toml_path, "[session]\nzenoh_config = \"rel.json5\"\n").unwrap();
        let toml = ConfigFile::load(&toml_path).unwrap();
        // A relative path in the TOML file is relative to that file.
        let s = CommonArgs::default().resolve(&toml).unwrap();
        assert_eq!(s.zenoh_file, Some(dir.path().join("rel.json5")));
        assert_eq!(s.listen, vec!["tcp/127.0.0.1:7101"]);
        // The flag (or DQDMP_ZENOH_CONFIG) beats the TOML file; YAML loads too.
        let s = with_zenoh(&other).resolve(&toml).unwrap();
        assert_eq!(s.zenoh_file, Some(other));
        assert_eq!(s.listen, vec!["tcp/127.0.0.1:7102"]);
    }

    #[test]
    fn per_mode_values_in_the_zenoh_file_follow_the_resolved_mode() {
        let dir = tempfile::tempdir().unwrap();
        let p = zenoh_file(
            dir.path(),
            "modes.json5",
            r#"{ listen: { endpoints: { router: ["tcp/127.0.0.1:7201"] } },
                 timestamping: { enabled: { router: false } } }"#,
        );
        let router = CommonArgs {
            mode: Some(Mode::Router),
            ..with_zenoh(&p)
        }
        .resolve(&ConfigFile::default())
        .unwrap();
        assert_eq!(router.listen, vec!["tcp/127.0.0.1:7201"]);
        assert_eq!(
            router
                .zenoh_config()
                .unwrap()
                .get_json("timestamping/enabled")
                .unwrap(),
            r#"{"router":false}"#
        );
        // The file says nothing for a peer: dqdmp's default fills it.
        let peer = with_zenoh(&p).resolve(&ConfigFile::default()).unwrap();
        assert_eq!(peer.listen, vec![DEFAULT_PEER_LISTEN]);
        assert_eq!(
            peer.zenoh_config()
                .unwrap()
                .get_json("timestamping/enabled")
                .unwrap(),
            "true"
        );
    }

    #[test]
    fn isolated_commands_listen_nowhere_unless_told() {
        let isolated = CommonArgs {
            isolated_by_default: true,
            ..Default::default()
        };
        let s = isolated.resolve(&ConfigFile::default()).unwrap();
        assert!(s.listen.is_empty() && s.connect.is_empty() && !s.multicast_scouting);
        let c = s.zenoh_config().unwrap();
        assert_eq!(c.get_json("listen/endpoints").unwrap(), "[]");
        assert_eq!(c.get_json("connect/endpoints").unwrap(), "[]");
        let opted_in = CommonArgs {
            listen: vec!["tcp/127.0.0.1:7301".into()],
            ..isolated.clone()
        };
        assert_eq!(
            opted_in.resolve(&ConfigFile::default()).unwrap().listen,
            vec!["tcp/127.0.0.1:7301"]
        );
        let dir = tempfile::tempdir().unwrap();
        let p = zenoh_file(
            dir.path(),
            "l.json5",
            r#"{ listen: { endpoints: ["tcp/127.0.0.1:7302"] } }"#,
        );
        let from_file = CommonArgs {
            zenoh_config: Some(p),
            ..isolated
        };
        assert_eq!(
            from_file.resolve(&ConfigFile::default()).unwrap().listen,
            vec!["tcp/127.0.0.1:7302"]
        );
    }

    #[test]
    fn bad_zenoh_files_are_errors_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        for (name, text) in [
            ("syntax.json5", "{ mode: "),
            ("schema.json5", r#"{ mode: "mesh" }"#),
            ("unknown.json5", r#"{ no_such_key: 1 }"#),
            ("ext.conf", r#"{ mode: "peer" }"#),
        ] {
            let p = zenoh_file(dir.path(), name, text);
            let e = with_zenoh(&p)
                .resolve(&ConfigFile::default())
                .unwrap_err()
                .to_string();
            assert!(e.contains(name), "{name}: {e}");
        }
        let missing = dir.path().join("missing.json5");
        assert!(
            with_zenoh(&missing)
                .resolve(&ConfigFile::default())
                .is_err()
        );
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
