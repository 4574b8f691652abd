//! One module per command group.

pub mod arm;
pub mod bench;
pub mod demo;
pub mod dq;
pub mod experiment;
pub mod filter_exp;
pub mod filter_svc;
pub mod gateway_svc;
pub mod mocap;
pub mod router;
pub mod scissors;
pub mod skill;
pub mod skills_svc;
pub mod up;

use anyhow::Context;
use dqdmp_runtime::{CommonArgs, Node};
use std::process::ExitCode;

/// A service process: the async runtime, the Zenoh node with Ctrl-C/SIGTERM handling, `body`,
/// then closing the session, also when `body` failed (so peers see the liveliness token go).
pub fn with_node(
    common: &CommonArgs,
    body: impl AsyncFnOnce(&Node) -> anyhow::Result<()>,
) -> anyhow::Result<ExitCode> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async {
        let node = Node::open_with_signals(common)
            .await
            .context("opening the Zenoh session")?;
        let r = body(&node).await;
        node.close().await.context("closing the session")?;
        r.map(|()| ExitCode::SUCCESS)
    })
}
