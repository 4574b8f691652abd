//! A dual-arm cell on one loopback Zenoh session, for the tests that run the skills service's
//! executions over Zenoh: the arm service in-process and [`ZenohArms`] following it, as in
//! `dqdmp up`. Every await is time-limited.

#![allow(dead_code, clippy::unwrap_used)]

use dqdmp_arm::{ArmServiceConfig, DualArmConfig};
use dqdmp_dq::Udq;
use dqdmp_msgs::{ExecuteFeedback, ExecuteRequest, ExecutionStatus, Start, Tau};
use dqdmp_runtime::{CommonArgs, Node};
use dqdmp_skills::arms::{ArmLink, ZenohArms};
use dqdmp_skills::{LocalSkills, Skills, SkillsConfig};
use dqdmp_skills_api::api::SkillsApi;
use std::sync::Arc;
use std::time::Duration;

/// Longest any await of these tests may take.
pub const T: Duration = Duration::from_secs(60);

/// `f`, failing the test after [`T`].
pub async fn within<F: std::future::IntoFuture>(f: F) -> F::Output {
    tokio::time::timeout(T, f).await.expect("timed out")
}

/// The session, the arm service on it and the link the skills service executes through.
pub struct Cell {
    pub node: Node,
    pub link: Arc<ZenohArms>,
    arm_service: tokio::task::JoinHandle<Result<(), dqdmp_arm::ServiceError>>,
}

impl Cell {
    /// Opens the session, starts the arm service and waits for both arms' states.
    pub async fn start() -> Self {
        let node = within(Node::open(&CommonArgs::default())).await.unwrap();
        let ctx = within(node.service("arm")).await.unwrap();
        let arm_service = tokio::spawn(dqdmp_arm::run(ArmServiceConfig::default(), ctx));
        let link = Arc::new(
            within(ZenohArms::new(
                &node.session,
                &node.keys,
                DualArmConfig::default(),
            ))
            .await
            .unwrap(),
        );
        for _ in 0..500 {
            if link.latest("left").is_some() && link.latest("right").is_some() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        Self {
            node,
            link,
            arm_service,
        }
    }

    /// The arms' current TCP poses, left and right.
    pub fn poses(&self) -> (Udq, Udq) {
        (
            self.link.latest("left").expect("left state").0.pose,
            self.link.latest("right").expect("right state").0.pose,
        )
    }

    /// The skills service on this cell's arms, storing under `cfg.data_dir`.
    pub fn skills(&self, cfg: SkillsConfig) -> LocalSkills {
        LocalSkills(Skills::open(cfg, self.link.clone(), None).unwrap())
    }

    /// Stops the arm service and closes the session.
    pub async fn stop(self) {
        self.node.shutdown.cancel();
        within(self.arm_service).await.unwrap().unwrap();
        within(self.node.close()).await.unwrap();
    }
}

/// Executing the learned skill at its own τ from where the arms stand, with `feedback`.
pub fn execute_request(feedback: ExecuteFeedback) -> ExecuteRequest {
    ExecuteRequest {
        version: None,
        tau: Tau::Default,
        start: Start::Current,
        goals: vec![],
        feedback,
    }
}

/// Polls execution `id` every `every` until it has ended.
pub async fn ended(api: &LocalSkills, id: &str, every: Duration) -> ExecutionStatus {
    loop {
        let st = within(api.execution(id)).await.unwrap();
        if st.state.is_final() {
            return st;
        }
        tokio::time::sleep(every).await;
    }
}
