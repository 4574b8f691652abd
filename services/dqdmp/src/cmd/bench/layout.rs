//! How a bench's processes reach each other: plain TCP on loopback (each process listens and
//! the others connect, no router), or the secure layout of `deploy/secure/make-certs.sh DIR`
//! (a router from `DIR/router.json5`, every service with its role's file, the bench's own
//! session as the `viewer` role). The secure layout's access control covers one key root, the
//! one `make-certs.sh --namespace` was given (`dqdmp` by default), so its runs use that root.

use anyhow::{Context, bail};
use dqdmp_runtime::{CommonArgs, Node};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Where the bench's processes run and how they meet.
#[derive(Debug, Clone)]
pub enum Layout {
    /// Plain TCP on loopback.
    Plain,
    /// The secure layout's directory.
    Secure(PathBuf),
}

impl Layout {
    /// From `--zenoh-config DIR`: the directory must hold the router's and the roles' files.
    pub fn from_arg(dir: Option<&Path>) -> anyhow::Result<Self> {
        let Some(dir) = dir else {
            return Ok(Self::Plain);
        };
        for f in ["router", "mocap", "robot", "server", "viewer"] {
            let p = dir.join(format!("{f}.json5"));
            if !p.is_file() {
                bail!(
                    "--zenoh-config {}: no {} (make it with deploy/secure/make-certs.sh {0})",
                    dir.display(),
                    p.display()
                );
            }
        }
        Ok(Self::Secure(dir.to_path_buf()))
    }

    /// A label for the report.
    pub fn name(&self) -> String {
        match self {
            Self::Plain => "plain TCP, loopback".into(),
            Self::Secure(d) => format!("{} through the router of {}", self.scheme(), d.display()),
        }
    }

    /// The router's link scheme in the secure layout (`quic`, `tls`), else `tcp`.
    pub fn scheme(&self) -> String {
        match self {
            Self::Plain => "tcp".into(),
            Self::Secure(d) => router_endpoint(d)
                .ok()
                .and_then(|e| e.split_once('/').map(|(s, _)| s.to_owned()))
                .unwrap_or_else(|| "?".into()),
        }
    }

    /// The key root: the one the secure layout's rules cover (read from its `router.json5`),
    /// else `plain`.
    pub fn namespace(&self, plain: String) -> anyhow::Result<String> {
        let Self::Secure(d) = self else {
            return Ok(plain);
        };
        let p = d.join("router.json5");
        let text =
            std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
        text.split('"')
            .find_map(|s| s.strip_suffix("/mocap/**"))
            .map(str::to_owned)
            .with_context(|| format!("no mocap rule in {}", p.display()))
    }

    /// The role's Zenoh flag (secure), or nothing (plain: the caller adds its endpoints).
    pub fn role(&self, role: &str) -> Vec<String> {
        match self {
            Self::Plain => Vec::new(),
            Self::Secure(d) => vec![
                "--zenoh-config".into(),
                d.join(format!("{role}.json5")).display().to_string(),
            ],
        }
    }

    /// Starts the secure layout's router and waits until it listens; `None` for plain TCP.
    pub fn start_router(&self, exe: &Path) -> anyhow::Result<Option<Child>> {
        let Self::Secure(dir) = self else {
            return Ok(None);
        };
        let child = Command::new(exe)
            .args(["router", "--zenoh-config"])
            .arg(dir.join("router.json5"))
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .context("spawning the router")?;
        let ep = router_endpoint(dir)?;
        let (scheme, addr) = ep.split_once('/').context("router endpoint")?;
        let addr = addr
            .replace("0.0.0.0", "127.0.0.1")
            .replace("[::]", "[::1]");
        let t0 = Instant::now();
        loop {
            let up = match scheme {
                // UDP: nothing to connect to, but the bound port is taken.
                "quic" => std::net::UdpSocket::bind(&addr).is_err(),
                _ => std::net::TcpStream::connect(&addr).is_ok(),
            };
            if up {
                return Ok(Some(child));
            }
            if t0.elapsed() > Duration::from_secs(20) {
                bail!("the router did not listen on {ep} within 20 s");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The bench's own session: the viewer role (secure), else `open_plain`.
    pub async fn open_viewer(
        &self,
        namespace: &str,
        open_plain: impl AsyncFnOnce() -> anyhow::Result<Node>,
    ) -> anyhow::Result<Node> {
        match self {
            Self::Plain => open_plain().await,
            Self::Secure(d) => Ok(Node::open(&CommonArgs {
                zenoh_config: Some(d.join("viewer.json5")),
                namespace: Some(namespace.to_owned()),
                ..CommonArgs::default()
            })
            .await?),
        }
    }
}

/// The first listen endpoint of the secure layout's `router.json5` (as make-certs.sh writes it).
fn router_endpoint(dir: &Path) -> anyhow::Result<String> {
    let p = dir.join("router.json5");
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    text.lines()
        .find(|l| l.trim_start().starts_with("listen:"))
        .and_then(|l| l.split('"').nth(1))
        .map(str::to_owned)
        .with_context(|| format!("no listen endpoint in {}", p.display()))
}
