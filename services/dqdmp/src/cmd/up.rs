//! `dqdmp up`: every service in one process (the long-running system), and the embedded
//! system that `dqdmp demo` starts.

use anyhow::Context;
use clap::Args;
use dqdmp_gateway::GatewayConfig;
use dqdmp_ros2::Source;
use dqdmp_runtime::{CommonArgs, Node};
use dqdmp_skills::arms::{SimArms, ZenohArms};
use dqdmp_skills::{LocalSkills, Skills, SkillsConfig};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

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

/// The services of one process, sharing one Zenoh session.
pub struct Embedded {
    /// The node (session, keys, shutdown).
    pub node: Node,
    /// The skills service.
    pub skills: Arc<Skills>,
    tasks: Vec<(&'static str, tokio::task::JoinHandle<anyhow::Result<()>>)>,
}

impl std::fmt::Debug for Embedded {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Embedded")
            .field("skills", &self.skills)
            .finish_non_exhaustive()
    }
}

impl Embedded {
    /// Starts the arm service, the mocap service (when configured), the filter service (when
    /// `filter` is given or configured) and
    /// the skills service (store under `data_dir`, Zenoh queryables) on `node`. Executions
    /// stream to the arm service over Zenoh in real time. With `direct_arms: Some(realtime)`,
    /// they drive an in-process simulated dual arm step by step instead (paced at 1 kHz wall
    /// clock when `realtime`, as fast as it steps otherwise).
    pub async fn start(
        node: Node,
        data_dir: PathBuf,
        filter: Option<dqdmp_filter::FilterServiceConfig>,
        direct_arms: Option<bool>,
    ) -> anyhow::Result<Self> {
        let mut tasks = Vec::new();
        let arm_cfg: dqdmp_arm::ArmServiceConfig = node
            .file
            .section("arm")
            .context("reading the [arm] section")?;
        let arms = arm_cfg.arms.clone();
        if direct_arms.is_none() {
            let ctx = node
                .service("arm")
                .await
                .context("declaring the arm service")?;
            tasks.push((
                "arm",
                tokio::spawn(
                    async move { dqdmp_arm::run(arm_cfg, ctx).await.context("arm service") },
                ),
            ));
        }
        // The mocap service runs when the configuration has a [mocap] section (it needs a
        // source: a file, a Qualisys server or a generator).
        let mocap: Option<dqdmp_mocap::MocapConfig> = node
            .file
            .section("mocap")
            .context("reading the [mocap] section")?;
        if let Some(mcfg) = mocap {
            let ctx = node
                .service("mocap")
                .await
                .context("declaring the mocap service")?;
            tasks.push((
                "mocap",
                tokio::spawn(
                    async move { dqdmp_mocap::run(mcfg, ctx).await.context("mocap service") },
                ),
            ));
        }
        let filter = match filter {
            Some(f) => Some(f),
            None => {
                let f: dqdmp_filter::FilterServiceConfig = node
                    .file
                    .section("filter")
                    .context("reading the [filter] section")?;
                (!f.arms.is_empty()).then_some(f)
            }
        };
        if let Some(fcfg) = filter {
            let ctx = node
                .service("filter")
                .await
                .context("declaring the filter service")?;
            tasks.push((
                "filter",
                tokio::spawn(async move {
                    dqdmp_filter::run(fcfg, ctx).await.context("filter service")
                }),
            ));
        }
        let mut scfg: SkillsConfig = node
            .file
            .section("skills")
            .context("reading the [skills] section")?;
        scfg.data_dir = data_dir;
        let mut zenoh_arms = None;
        let link: Arc<dyn dqdmp_skills::arms::ArmLink> = if let Some(realtime) = direct_arms {
            Arc::new(SimArms::new(arms, realtime).map_err(anyhow::Error::msg)?)
        } else {
            let z = Arc::new(
                ZenohArms::new(&node.session, &node.keys, arms)
                    .await
                    .map_err(anyhow::Error::msg)
                    .context("connecting to the arms")?,
            );
            zenoh_arms = Some(z.clone());
            z
        };
        let skills = Skills::open(scfg, link, Some((node.session.clone(), node.keys.clone())))
            .map_err(|e| anyhow::anyhow!("{e}"))
            .context("opening the skills store")?;
        let ctx = node
            .service("skills")
            .await
            .context("declaring the skills service")?;
        if let Some(z) = &zenoh_arms {
            z.count_in(&ctx.health);
        }
        let api: Arc<dyn dqdmp_skills::api::SkillsApi> = Arc::new(LocalSkills(skills.clone()));
        let (session, keys) = (node.session.clone(), node.keys.clone());
        tasks.push((
            "skills",
            tokio::spawn(async move {
                let _ctx = &ctx;
                dqdmp_skills::queryable::serve_counted(
                    api,
                    session,
                    keys,
                    ctx.shutdown.clone(),
                    &ctx.health,
                )
                .await
                .map_err(anyhow::Error::msg)
                .context("skills queryables")
            }),
        ));
        Ok(Self {
            node,
            skills,
            tasks,
        })
    }

    /// The in-process API.
    pub fn api(&self) -> Arc<dyn dqdmp_skills::api::SkillsApi> {
        Arc::new(LocalSkills(self.skills.clone()))
    }

    /// Waits until the arms publish their state (at most `timeout`).
    pub async fn wait_for_arms(&self, timeout: std::time::Duration) -> anyhow::Result<()> {
        let t0 = std::time::Instant::now();
        loop {
            let arms = self
                .api()
                .arms()
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            if arms.iter().all(|a| a.state.is_some()) {
                return Ok(());
            }
            anyhow::ensure!(
                t0.elapsed() < timeout,
                "the arms published no state within {timeout:?}"
            );
            tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        }
    }

    /// Stops every service and closes the session.
    pub async fn stop(self) -> anyhow::Result<()> {
        self.node.shutdown.cancel();
        let limit = self.node.shutdown_timeout();
        for (name, t) in self.tasks {
            match tokio::time::timeout(limit, t).await {
                Ok(Ok(Ok(()))) => {}
                Ok(Ok(Err(e))) => {
                    tracing::warn!(service = name, error = %format!("{e:#}"), "service failed")
                }
                Ok(Err(e)) => tracing::warn!(service = name, error = %e, "service task failed"),
                Err(_) => tracing::warn!(service = name, "service did not stop in time"),
            }
        }
        self.node.close().await.context("closing the session")?;
        Ok(())
    }
}

/// Runs `dqdmp up` until Ctrl-C or SIGTERM.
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
        let shutdown = node.shutdown.clone();
        let sys = Embedded::start(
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
        let mut gw: GatewayConfig = sys
            .node
            .file
            .section("gateway")
            .context("reading the [gateway] section")?;
        gw.http_addr = args.http_addr;
        if args.token.is_some() {
            gw.token = args.token.clone();
        }
        let ctx = sys
            .node
            .service("gateway")
            .await
            .context("declaring the gateway")?;
        let served = dqdmp_gateway::run(
            gw,
            sys.api(),
            Some((sys.node.session.clone(), sys.node.keys.clone())),
            shutdown.clone(),
        )
        .await;
        drop(ctx);
        shutdown.cancel();
        super::stop_ros2(mirror).await;
        sys.stop().await?;
        served.context("gateway")?;
        Ok(ExitCode::SUCCESS)
    })
}
