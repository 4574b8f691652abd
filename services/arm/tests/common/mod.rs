//! The arm service in-process on Zenoh for the tests: one loopback session (multicast
//! scouting off), a lease per (arm, label), every await time-limited.
#![allow(dead_code)]

use dqdmp_arm::{ArmServiceConfig, ServiceError};
use dqdmp_dq::Udq;
use dqdmp_msgs::{
    ArmCommand, ArmControlOp, ArmControlReply, ArmState, ErrorReply, Keys, LeaseRequest,
    LeaseToken, StopRequest, decode, encode, encoding,
};
use dqdmp_runtime::{CommonArgs, Health, Node};
use std::future::IntoFuture;
use std::time::Duration;
use tokio::task::JoinHandle;

pub const T: Duration = Duration::from_secs(10);

pub async fn within<F: IntoFuture>(f: F) -> F::Output {
    tokio::time::timeout(T, f.into_future())
        .await
        .expect("timed out")
}

pub struct Bench {
    pub node: Node,
    /// The service's health counters.
    pub health: Health,
    service: JoinHandle<Result<(), ServiceError>>,
    /// Tokens of the leases taken, by (arm, owner label).
    tokens: std::sync::Mutex<std::collections::HashMap<(String, String), LeaseToken>>,
}

/// The token a client without the lease makes up (it cannot know the holder's).
pub fn made_up(owner: &str) -> LeaseToken {
    let mut b = [0x5au8; LeaseToken::LEN];
    for (i, c) in owner.bytes().enumerate() {
        b[i % LeaseToken::LEN] ^= c;
    }
    LeaseToken::from_bytes(b)
}

impl Bench {
    pub async fn start(cfg: ArmServiceConfig) -> Self {
        let node = within(Node::open(&CommonArgs::default()))
            .await
            .expect("session");
        assert!(!node.settings.multicast_scouting);
        let ctx = within(node.service("arm")).await.expect("service context");
        let health = ctx.health.clone();
        let service = tokio::spawn(dqdmp_arm::run(cfg, ctx));
        let b = Self {
            node,
            health,
            service,
            tokens: Default::default(),
        };
        // The service is up once its queryable answers.
        for _ in 0..200 {
            if b.try_control("right", ArmControlOp::State, None)
                .await
                .is_some()
            {
                return b;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        panic!("arm service did not come up");
    }

    pub fn keys(&self) -> &Keys {
        &self.node.keys
    }

    pub async fn try_control(
        &self,
        arm: &str,
        op: ArmControlOp,
        payload: Option<Vec<u8>>,
    ) -> Option<Result<ArmControlReply, ErrorReply>> {
        let key = self.keys().arm_control(arm, op).expect("key");
        let mut get = self.node.session.get(key).timeout(Duration::from_secs(2));
        if let Some(p) = payload {
            get = get.payload(p);
        }
        let replies = within(get).await.expect("get");
        let reply = within(replies.recv_async()).await.ok()?;
        Some(match reply.result() {
            Ok(s) => Ok(decode::<ArmControlReply>(&s.payload().to_bytes()).expect("reply decodes")),
            Err(e) => Err(decode::<ErrorReply>(&e.payload().to_bytes()).expect("error decodes")),
        })
    }

    pub async fn control(
        &self,
        arm: &str,
        op: ArmControlOp,
        payload: Option<Vec<u8>>,
    ) -> Result<ArmControlReply, ErrorReply> {
        self.try_control(arm, op, payload).await.expect("a reply")
    }

    pub async fn state(&self, arm: &str) -> ArmState {
        match self.control(arm, ArmControlOp::State, None).await {
            Ok(ArmControlReply::State(s)) => *s,
            other => panic!("not a state: {other:?}"),
        }
    }

    /// Takes the lease of `arm` for `owner`.
    pub async fn lease(&self, arm: &str, owner: &str) -> Result<LeaseToken, ErrorReply> {
        let req = encode(&LeaseRequest {
            owner: owner.into(),
            renew: None,
        })
        .expect("encodes");
        match self.control(arm, ArmControlOp::Lease, Some(req)).await? {
            ArmControlReply::Leased(g) => {
                assert_eq!(g.owner, owner);
                self.tokens
                    .lock()
                    .expect("lock")
                    .insert((arm.into(), owner.into()), g.token);
                Ok(g.token)
            }
            other => panic!("not a lease: {other:?}"),
        }
    }

    /// The token `owner` holds for `arm`: the one it leased, else a new lease, else (another
    /// holds the arm) a made-up one.
    pub async fn token(&self, arm: &str, owner: &str) -> LeaseToken {
        let known = self
            .tokens
            .lock()
            .expect("lock")
            .get(&(arm.to_owned(), owner.to_owned()))
            .copied();
        match known {
            Some(t) => t,
            None => self
                .lease(arm, owner)
                .await
                .unwrap_or_else(|_| made_up(owner)),
        }
    }

    pub fn stop_request(&self, arm: &str, owner: &str) -> Option<Vec<u8>> {
        let known = self
            .tokens
            .lock()
            .expect("lock")
            .get(&(arm.to_owned(), owner.to_owned()))
            .copied();
        let token = known.unwrap_or_else(|| made_up(owner));
        Some(encode(&StopRequest { token }).expect("encodes"))
    }

    pub async fn send(&self, arm: &str, owner: &str, sequence: u64, pose: &Udq) {
        let cmd = ArmCommand {
            token: self.token(arm, owner).await,
            sequence,
            time_ns: dqdmp_msgs::unix_ns(),
            pose: *pose,
            velocity: None,
        };
        let key = self.keys().arm_command(arm).expect("key");
        within(
            self.node
                .session
                .put(key, encode(&cmd).expect("encodes"))
                .encoding(encoding::<ArmCommand>()),
        )
        .await
        .expect("put");
    }

    pub async fn wait_for(&self, arm: &str, what: impl Fn(&ArmState) -> bool) -> ArmState {
        let mut s = self.state(arm).await;
        for _ in 0..500 {
            if what(&s) {
                return s;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
            s = self.state(arm).await;
        }
        panic!("condition not reached on {arm}: {s:?}");
    }

    pub async fn stop(self) {
        self.node.shutdown.cancel();
        within(self.service)
            .await
            .expect("joined")
            .expect("service ran cleanly");
        within(self.node.close()).await.expect("close");
    }
}
