//! Two nodes on loopback: liveliness tokens appear and vanish, the health queryable answers
//! with the live counters. Every await is under a timeout.
#![allow(clippy::unwrap_used)]

use dqdmp_msgs::{HealthSummary, decode};
use dqdmp_runtime::{ConfigFile, Node, free_local_port, loopback_settings};
use std::time::Duration;
use tokio_util::sync::CancellationToken;
use zenoh::sample::SampleKind;

const T: Duration = Duration::from_secs(10);

async fn node(listen: u16, connect: &[u16]) -> Node {
    let s = loopback_settings(listen, connect, "rt_test");
    tokio::time::timeout(
        T,
        Node::open_settings(s, ConfigFile::default(), CancellationToken::new()),
    )
    .await
    .unwrap()
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn liveliness_and_health_over_loopback() {
    let port = free_local_port().unwrap();
    let a = node(port, &[]).await;
    let b = node(0, &[port]).await;

    let watch = tokio::time::timeout(
        T,
        b.session
            .liveliness()
            .declare_subscriber(b.keys.health_any().unwrap())
            .history(true),
    )
    .await
    .unwrap()
    .unwrap();

    let ctx = tokio::time::timeout(T, a.service("filter"))
        .await
        .unwrap()
        .unwrap();
    let hits = ctx.health.counter("rejected_samples");
    hits.add(3);

    let up = tokio::time::timeout(T, watch.recv_async())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(up.kind(), SampleKind::Put);
    let key = a.keys.health("filter", &a.settings.instance).unwrap();
    assert_eq!(up.key_expr().as_str(), key.as_str());

    // The health queryable on the same key answers with the counter's current value. The
    // liveliness token can reach b before the queryable's declaration does, so ask again
    // until it answers (bounded by T).
    let deadline = tokio::time::Instant::now() + T;
    let sample = loop {
        let replies = tokio::time::timeout(T, b.session.get(key.clone()).timeout(T))
            .await
            .unwrap()
            .unwrap();
        if let Ok(Ok(reply)) = tokio::time::timeout(T, replies.recv_async()).await {
            break reply.result().unwrap().clone();
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "health queryable never answered"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let h: HealthSummary = decode(&sample.payload().to_bytes()).unwrap();
    assert_eq!(h.service, "filter");
    assert_eq!(h.counter("rejected_samples"), Some(3));

    drop(ctx);
    let down = tokio::time::timeout(T, watch.recv_async())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(down.kind(), SampleKind::Delete);

    tokio::time::timeout(T, b.close()).await.unwrap().unwrap();
    tokio::time::timeout(T, a.close()).await.unwrap().unwrap();
}
