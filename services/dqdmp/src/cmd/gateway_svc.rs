//! `dqdmp gateway`: the HTTP gateway alone, reaching the skills service over Zenoh.

use anyhow::Context;
use clap::Args;
use dqdmp_gateway::GatewayConfig;
use dqdmp_runtime::{CommonArgs, Node};
use std::net::SocketAddr;
use std::process::ExitCode;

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

/// The `[gateway]` section with the address and token of the command line.
pub fn gateway_config(
    node: &Node,
    http_addr: SocketAddr,
    token: &Option<String>,
) -> anyhow::Result<GatewayConfig> {
    let mut gw: GatewayConfig = node
        .file
        .section("gateway")
        .context("reading the [gateway] section")?;
    gw.http_addr = http_addr;
    if token.is_some() {
        gw.token.clone_from(token);
    }
    Ok(gw)
}

/// Serves until Ctrl-C or SIGTERM.
pub fn run(args: GatewayArgs) -> anyhow::Result<ExitCode> {
    super::with_node(&args.common, async |node| {
        let gw = gateway_config(node, args.http_addr, &args.token)?;
        let ctx = node
            .service("gateway")
            .await
            .context("declaring the service")?;
        dqdmp_gateway::run(gw, ctx).await.context("gateway")
    })
}
