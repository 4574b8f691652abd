//! `dqdmp router [CommonArgs]`: a Zenoh router (the zenoh crate's router mode), listening on
//! `tcp/127.0.0.1:7447` unless `--listen` or the `--zenoh-config` file says otherwise. Services
//! on other machines reach it with `--mode client --connect tcp/<router>:7447`, or with their
//! role's file of the secure layout (`deploy/secure/`: mutual TLS, access control).

use dqdmp_runtime::{CommonArgs, Mode};
use std::process::ExitCode;

/// Entry point.
pub fn run(mut common: CommonArgs) -> anyhow::Result<ExitCode> {
    common.mode = Some(Mode::Router);
    super::with_node(&common, async |node| {
        let _ctx = node.service("router").await?;
        tracing::info!(listen = ?node.settings.listen, "router running; Ctrl-C to stop");
        node.shutdown.cancelled().await;
        Ok(())
    })
}
