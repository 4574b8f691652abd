//! `dqdmp router [CommonArgs]`: a Zenoh router (the zenoh crate's router mode), listening on
//! `tcp/127.0.0.1:7447` unless `--listen` says otherwise. Services on other machines reach it
//! with `--mode client --connect tcp/<router>:7447`.

use dqdmp_runtime::{CommonArgs, Mode, Node};
use std::process::ExitCode;

/// Entry point.
pub fn run(mut common: CommonArgs) -> anyhow::Result<ExitCode> {
    common.mode = Some(Mode::Router);
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async {
        let node = Node::open_with_signals(&common).await?;
        let _ctx = node.service("router").await?;
        tracing::info!(listen = ?node.settings.listen, "router running; Ctrl-C to stop");
        node.shutdown.cancelled().await;
        drop(_ctx);
        node.close().await?;
        Ok(ExitCode::SUCCESS)
    })
}
