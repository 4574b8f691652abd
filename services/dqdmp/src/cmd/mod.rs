//! One module per command group.

pub mod arm;
pub mod bench;
pub mod demo;
pub mod disturbance;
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
pub mod stop_exp;
pub mod up;

use anyhow::Context;
use dqdmp_ros2::{Mirror, Ros2Config, Source};
use dqdmp_runtime::{CommonArgs, Node};
use std::process::ExitCode;

/// The ROS 2 mirror of `sources` as node `<namespace>/<node_name>`, when `--ros2` is given or
/// the `[ros2]` section enables it; `None` otherwise.
pub async fn ros2_mirror(
    node: &Node,
    flag: bool,
    node_name: &str,
    sources: &[Source],
) -> anyhow::Result<Option<Mirror>> {
    let mut cfg: Ros2Config = node
        .file
        .section("ros2")
        .context("reading the [ros2] section")?;
    cfg.enabled |= flag;
    if !cfg.enabled {
        return Ok(None);
    }
    let mirror = Mirror::start(&node.session, &node.keys, &cfg, node_name, sources)
        .await
        .context("starting the ROS 2 mirror")?;
    Ok(Some(mirror))
}

/// Stops a mirror started by [`ros2_mirror`] (its liveliness tokens go with it).
pub async fn stop_ros2(mirror: Option<Mirror>) {
    if let Some(m) = mirror {
        m.stop().await;
    }
}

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
