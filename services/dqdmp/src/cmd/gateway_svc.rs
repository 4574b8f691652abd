//! `dqdmp gateway`: the HTTP gateway alone, talking to the skills service over Zenoh.

use anyhow::Context;
use clap::Args;
use dqdmp_gateway::GatewayConfig;
use dqdmp_runtime::CommonArgs;
use dqdmp_skills::client::ZenohSkills;
use std::net::SocketAddr;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

/// Flags of `dqdmp gateway`.
#[derive(Debug, Args)]
pub struct GatewayArgs {
    /// HTTP address (loopback by default).
    #[arg(long, default_value = dqdmp_gateway::DEFAULT_HTTP_ADDR, env = "DQDMP_HTTP_ADDR")]
    pub http_addr: SocketAddr,
    /// Bearer token required on every route but /v1/health.
    #[arg(long, env = "DQDMP_TOKEN")]
    pub token: Option<String>,
    /// Zenoh and config flags.
    #[command(flatten)]
    pub common: CommonArgs,
}

/// Serves until Ctrl-C or SIGTERM.
pub fn run(args: GatewayArgs) -> anyhow::Result<ExitCode> {
    super::with_node(&args.common, async |node| {
        let mut gw: GatewayConfig = node
            .file
            .section("gateway")
            .context("reading the [gateway] section")?;
        gw.http_addr = args.http_addr;
        if args.token.is_some() {
            gw.token = args.token.clone();
        }
        // Learning a long demonstration takes a while; the query waits for it.
        let api = ZenohSkills::new(
            node.session.clone(),
            node.keys.clone(),
            Duration::from_secs(120),
        )
        .await
        .map_err(anyhow::Error::msg)?;
        let ctx = node
            .service("gateway")
            .await
            .context("declaring the service")?;
        dqdmp_gateway::run(
            gw,
            Arc::new(api),
            Some((node.session.clone(), node.keys.clone())),
            node.shutdown.clone(),
        )
        .await
        .context("gateway")?;
        drop(ctx);
        Ok(())
    })
}
