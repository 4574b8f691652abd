//! `dqdmp up`: every service in one process (the long-running system), and the embedded
//! system that `dqdmp demo` starts. Each service starts through its own
//! `run(config, ServiceContext)` on the one session; the gateway (and the demo) reach the
//! skills service over that session with the Zenoh skills client, as across machines.

use anyhow::Context;
use clap::Args;
use dqdmp_ros2::Source;
use dqdmp_runtime::{CommonArgs, Node, ServiceContext};
use dqdmp_skills::{ArmsLink, ServiceConfig, SkillsConfig};
use dqdmp_skills_api::{SkillsApi, ZenohSkills};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

/// Flags of `dqdmp up`.
#[derive(Debug, Args)]
pub struct UpArgs {
    /// Where the SQLite database lives.
    #[arg(long, default_value = "dqdmp-data", env = "DQDMP_DATA_DIR")]
    pub data_dir: PathBuf,
    /// HTTP address of the gateway (loopback by default).
    #[arg(long, default_value = dqdmp_gateway::DEFAULT_HTTP_ADDR, env = "DQDMP_HTTP_ADDR")]
    pub http_addr: SocketAddr,
    /// Bearer token required on every route but /v1/health.
    #[arg(long, env = "DQDMP_TOKEN")]
    pub token: Option<String>,
    /// Drive an in-process simulated dual arm, one control step per command (paced at 1 kHz
    /// wall clock), instead of running the arm service and streaming to it over Zenoh.
    #[arg(long)]
    pub sim_arms: bool,
    /// Also publish poses, set-points, TCP poses and joint states as ROS 2 topics for
    /// rmw_zenoh (`[ros2]` in the config).
    #[arg(long)]
    pub ros2: bool,
    /// Zenoh and config flags.
    #[command(flatten)]
    pub common: CommonArgs,
}

/// How long a query of the embedded system's own skills client may take (learning a long
/// demonstration takes a while).
pub const QUERY_TIMEOUT: Duration = Duration::from_secs(120);

/// The services of one process, sharing one Zenoh session, each started through its own
/// `run(config, ServiceContext)` exactly as its own command starts it.
pub struct Embedded {
    /// The node (session, keys, shutdown).
    pub node: Node,
    /// Where the skills service keeps its store.
    pub data_dir: PathBuf,
    api: Arc<dyn SkillsApi>,
    tasks: Vec<(&'static str, tokio::task::JoinHandle<anyhow::Result<()>>)>,
}

impl std::fmt::Debug for Embedded {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Embedded")
            .field("data_dir", &self.data_dir)
            .field(
                "services",
                &self.tasks.iter().map(|t| t.0).collect::<Vec<_>>(),
            )
            .finish_non_exhaustive()
    }
}

impl Embedded {
    /// Starts the arm service, the mocap service (when configured), the filter service (when
    /// `filter` is given or configured) and the skills service (store under `data_dir`) on
    /// `node`, and waits until the skills service answers. Executions stream to the arm
    /// service over Zenoh in real time. With `sim_arms: Some(realtime)`, the skills service
    /// drives an in-process simulated dual arm step by step instead (paced at 1 kHz wall
    /// clock when `realtime`, as fast as it steps otherwise) and no arm service runs.
    pub async fn start(
        node: Node,
        data_dir: PathBuf,
        filter: Option<dqdmp_filter::FilterServiceConfig>,
        sim_arms: Option<bool>,
    ) -> anyhow::Result<Self> {
        let api: Arc<dyn SkillsApi> = Arc::new(ZenohSkills::new(
            node.session.clone(),
            node.keys.clone(),
            QUERY_TIMEOUT,
        ));
        let mut sys = Self {
            node,
            data_dir,
            api,
            tasks: Vec::new(),
        };
        let arm_cfg: dqdmp_arm::ArmServiceConfig = sys
            .node
            .file
            .section("arm")
            .context("reading the [arm] section")?;
        let arms = arm_cfg.arms.clone();
        if sim_arms.is_none() {
            sys.spawn("arm", |ctx| dqdmp_arm::run(arm_cfg, ctx)).await?;
        }
        // The mocap service runs when the configuration has a [mocap] section (it needs a
        // source: a file, a Qualisys server or a generator).
        let mocap: Option<dqdmp_mocap::MocapConfig> = sys
            .node
            .file
            .section("mocap")
            .context("reading the [mocap] section")?;
        if let Some(mcfg) = mocap {
            sys.spawn("mocap", |ctx| dqdmp_mocap::run(mcfg, ctx))
                .await?;
        }
        let filter = match filter {
            Some(f) => Some(f),
            None => {
                let f: dqdmp_filter::FilterServiceConfig = sys
                    .node
                    .file
                    .section("filter")
                    .context("reading the [filter] section")?;
                (!f.arms.is_empty()).then_some(f)
            }
        };
        if let Some(fcfg) = filter {
            sys.spawn("filter", |ctx| dqdmp_filter::run(fcfg, ctx))
                .await?;
        }
        let mut skills: SkillsConfig = sys
            .node
            .file
            .section("skills")
            .context("reading the [skills] section")?;
        skills.data_dir = sys.data_dir.clone();
        let cfg = ServiceConfig {
            skills,
            arms,
            link: match sim_arms {
                Some(realtime) => ArmsLink::Simulated { realtime },
                None => ArmsLink::Zenoh,
            },
        };
        sys.spawn("skills", |ctx| dqdmp_skills::run(cfg, ctx))
            .await?;
        sys.wait_for_skills(Duration::from_secs(30)).await?;
        Ok(sys)
    }

    /// Starts one service: its context (liveliness token, health) on the node, its `run` on a
    /// task of its own. A service that fails stops the whole system.
    pub async fn spawn<F, E>(
        &mut self,
        name: &'static str,
        run: impl FnOnce(ServiceContext) -> F,
    ) -> anyhow::Result<()>
    where
        F: Future<Output = Result<(), E>> + Send + 'static,
        E: std::error::Error + Send + Sync + 'static,
    {
        let ctx = self
            .node
            .service(name)
            .await
            .with_context(|| format!("declaring the {name} service"))?;
        let served = run(ctx);
        let shutdown = self.node.shutdown.clone();
        self.tasks.push((
            name,
            tokio::spawn(async move {
                let r = served.await.with_context(|| format!("{name} service"));
                if r.is_err() {
                    shutdown.cancel();
                }
                r
            }),
        ));
        Ok(())
    }

    /// The skills API as every client reaches it: over Zenoh, here on the node's session.
    pub fn api(&self) -> Arc<dyn SkillsApi> {
        self.api.clone()
    }

    /// Waits until the skills service answers (at most `timeout`).
    async fn wait_for_skills(&self, timeout: Duration) -> anyhow::Result<()> {
        let t0 = std::time::Instant::now();
        loop {
            match self.api.arms().await {
                Ok(_) => return Ok(()),
                Err(e) if t0.elapsed() >= timeout || self.node.shutdown.is_cancelled() => {
                    return Err(e).context("the skills service did not answer");
                }
                Err(_) => tokio::time::sleep(Duration::from_millis(20)).await,
            }
        }
    }

    /// Waits until the arms publish their state (at most `timeout`).
    pub async fn wait_for_arms(&self, timeout: Duration) -> anyhow::Result<()> {
        let t0 = std::time::Instant::now();
        loop {
            let arms = self.api.arms().await?;
            if arms.iter().all(|a| a.state.is_some()) {
                return Ok(());
            }
            anyhow::ensure!(
                t0.elapsed() < timeout,
                "the arms published no state within {timeout:?}"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Stops every service and closes the session; the first service that failed is the
    /// error.
    pub async fn stop(self) -> anyhow::Result<()> {
        self.node.shutdown.cancel();
        let limit = self.node.shutdown_timeout();
        let mut failed = None;
        for (name, t) in self.tasks {
            match tokio::time::timeout(limit, t).await {
                Ok(Ok(Ok(()))) => {}
                Ok(Ok(Err(e))) => {
                    tracing::warn!(service = name, error = %format!("{e:#}"), "service failed");
                    failed.get_or_insert(e);
                }
                Ok(Err(e)) => tracing::warn!(service = name, error = %e, "service task failed"),
                Err(_) => tracing::warn!(service = name, "service did not stop in time"),
            }
        }
        self.node.close().await.context("closing the session")?;
        failed.map_or(Ok(()), Err)
    }
}

/// Runs `dqdmp up` until Ctrl-C, SIGTERM or a service failing.
pub fn run(mut args: UpArgs) -> anyhow::Result<ExitCode> {
    // Everything runs in this process: no Zenoh endpoint unless asked for.
    args.common.isolated_by_default = true;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async {
        let node = Node::open_with_signals(&args.common)
            .await
            .context("opening the Zenoh session")?;
        let mut sys = Embedded::start(
            node,
            args.data_dir.clone(),
            None,
            args.sim_arms.then_some(true),
        )
        .await?;
        let mirror = super::ros2_mirror(
            &sys.node,
            args.ros2,
            "dqdmp",
            &[Source::MocapPoses, Source::SetPoints, Source::ArmStates],
        )
        .await?;
        let gw = super::gateway_svc::gateway_config(&sys.node, args.http_addr, &args.token)?;
        sys.spawn("gateway", |ctx| dqdmp_gateway::run(gw, ctx))
            .await?;
        sys.node.shutdown.cancelled().await;
        super::stop_ros2(mirror).await;
        sys.stop().await?;
        Ok(ExitCode::SUCCESS)
    })
}
