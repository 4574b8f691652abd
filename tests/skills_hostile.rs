//! Hostile input on what the skills service listens to: arm states for made-up arm names,
//! undecodable and forged states during an execution, and malformed payloads on every skills
//! queryable. Each is a counted drop or an error reply; memory stays bounded and the execution
//! runs to success. The arm service runs in-process on the same loopback session.

#![allow(clippy::unwrap_used)]

#[path = "common/cell.rs"]
mod cell;
#[path = "../services/skills/tests/common/mod.rs"]
mod common;

use dqdmp_arm::DualArmConfig;
use dqdmp_msgs::{ArmState, ExecutionState, SkillsError, decode, encode, encoding};
use dqdmp_runtime::{CommonArgs, Health, Node};
use dqdmp_skills::arms::ArmLink;
use dqdmp_skills::{LocalSkills, Skills, SkillsConfig};
use dqdmp_skills_api::api::SkillsApi;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use zenoh::Wait;

use cell::{Cell, execute_request, within};

fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        })
        .unwrap_or(0)
}

fn counter(h: &Health, name: &str) -> u64 {
    h.summary()
        .counters
        .iter()
        .find(|c| c.name == name)
        .map_or(0, |c| c.value)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forged_states_and_made_up_arms_neither_grow_memory_nor_fail_an_execution() {
    let cell = Cell::start().await;
    let (node, link) = (&cell.node, &cell.link);
    let health = Health::new("skills", "hostile").unwrap();
    link.count_in(&health);
    let left = link.latest("left").expect("left state").0;
    let right = link.latest("right").expect("right state").0;
    let rss0 = rss_kib();
    // 1000 made-up arm names, ten states each, and garbage on the real arms' keys.
    let state_bytes = encode(&left).unwrap();
    for i in 0..1000 {
        let key = node.keys.arm_state(&format!("ghost-{i}")).unwrap();
        for _ in 0..10 {
            node.session
                .put(&key, state_bytes.clone())
                .encoding(encoding::<ArmState>())
                .wait()
                .unwrap();
        }
    }
    for bytes in [vec![], vec![2u8], vec![9; 100], vec![2; 300 * 1024]] {
        node.session
            .put(node.keys.arm_state("right").unwrap(), bytes)
            .wait()
            .unwrap();
    }
    let (dropped, followed) = link.followed();
    assert_eq!(dropped, 10_000);
    assert!(followed <= 2, "{followed} arms followed");
    assert_eq!(counter(&health, "arm_states_unknown_arm"), 10_000);
    assert_eq!(counter(&health, "arm_states_undecodable"), 4);

    let dir = tempfile::tempdir().unwrap();
    let api = cell.skills(SkillsConfig {
        data_dir: dir.path().to_owned(),
        ..SkillsConfig::default()
    });
    common::learn_foam(&api, &left.pose, &right.pose, 2.0).await;
    let id = within(api.execute("foam", execute_request(Default::default())))
        .await
        .unwrap()
        .id;
    // While it runs: forged states that would each end the execution if believed (a latched
    // error, another owner, the execution's own label with its stream stopped or far ahead).
    let stop = Arc::new(AtomicBool::new(false));
    let forger = {
        let (session, keys, stop) = (node.session.clone(), node.keys.clone(), stop.clone());
        let owner = format!("skill/{id}");
        let base = left.clone();
        std::thread::spawn(move || {
            let mut n = 0u64;
            while !stop.load(Ordering::SeqCst) && n < 20_000 {
                let mut s = base.clone();
                match n % 4 {
                    0 => s.error = Some("joint_position_limits_violation".into()),
                    1 => s.owner = Some("teleop/intruder".into()),
                    2 => {
                        s.owner = Some(owner.clone());
                        s.stream_sequence = None;
                    }
                    _ => {
                        s.owner = Some(owner.clone());
                        s.stream_sequence = Some(u64::MAX - 1);
                    }
                }
                for arm in ["left", "right"] {
                    let _ = session
                        .put(keys.arm_state(arm).unwrap(), encode(&s).unwrap())
                        .encoding(encoding::<ArmState>())
                        .wait();
                }
                n += 1;
                std::thread::sleep(Duration::from_millis(2));
            }
            n
        })
    };
    let mut last = None;
    for _ in 0..2000 {
        let st = within(api.execution(&id)).await.unwrap();
        if st.state.is_final() {
            last = Some(st);
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    stop.store(true, Ordering::SeqCst);
    let forged = forger.join().unwrap();
    let last = last.expect("the execution ended");
    assert_eq!(last.state, ExecutionState::Succeeded, "{last:?}");
    assert!(forged > 100, "only {forged} forged states sent");
    let grown = rss_kib().saturating_sub(rss0);
    println!("{forged} forged state pairs during the execution; RSS grew {grown} KiB");
    assert!(grown < 100 * 1024, "RSS grew {grown} KiB");
    drop(api);
    cell.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_queries_get_error_replies_and_are_counted() {
    let node = within(Node::open(&CommonArgs::default())).await.unwrap();
    let dir = tempfile::tempdir().unwrap();
    let link = Arc::new(dqdmp_skills::arms::SimArms::new(DualArmConfig::default(), false).unwrap());
    let skills = Skills::open(
        SkillsConfig {
            data_dir: dir.path().to_owned(),
            ..SkillsConfig::default()
        },
        link,
        Some((node.session.clone(), node.keys.clone())),
    )
    .unwrap();
    let health = Health::new("skills", "queries").unwrap();
    let shutdown = tokio_util::sync::CancellationToken::new();
    let serve = {
        let (session, keys, shutdown, health) = (
            node.session.clone(),
            node.keys.clone(),
            shutdown.clone(),
            health.clone(),
        );
        tokio::spawn(async move {
            dqdmp_skills::queryable::serve(
                Arc::new(LocalSkills(skills)),
                &session,
                &keys,
                &shutdown,
                &health,
            )
            .await
        })
    };
    let k = &node.keys;
    let keys = [
        k.skill_learn("foam").unwrap(),
        k.skill_execute("foam").unwrap(),
        k.demonstrations().unwrap(),
        k.recordings().unwrap(),
    ];
    let mut seed = 0x1234_5678_9abc_def0u64;
    let mut random = |n: usize| -> Vec<u8> {
        (0..n)
            .map(|_| {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                seed as u8
            })
            .collect()
    };
    let mut payloads: Vec<Option<Vec<u8>>> = vec![
        None,
        Some(vec![]),
        Some(vec![0]),
        Some(vec![1]),
        Some(vec![255, 1, 2, 3]),
        Some(vec![1; 300 * 1024]),
    ];
    for n in [1, 5, 17, 64, 300] {
        payloads.push(Some(random(n)));
    }
    // Wait for the queryables.
    let mut up = false;
    for _ in 0..200 {
        let replies = within(
            node.session
                .get(keys[0].clone())
                .timeout(Duration::from_secs(2)),
        )
        .await
        .unwrap();
        if within(replies.recv_async()).await.is_ok() {
            up = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert!(up, "skills queryables did not come up");
    let before = counter(&health, "queries_invalid");
    let mut refused = 0;
    for key in &keys {
        for p in &payloads {
            let mut get = node
                .session
                .get(key.clone())
                .timeout(Duration::from_secs(5));
            if let Some(b) = p {
                get = get.payload(b.clone());
            }
            let replies = within(get).await.unwrap();
            let reply = within(replies.recv_async()).await.unwrap_or_else(|_| {
                panic!(
                    "no reply on {key} to {} bytes",
                    p.as_ref().map_or(0, Vec::len)
                )
            });
            let err = reply.result().expect_err("a malformed request is refused");
            let e: SkillsError = decode(&err.payload().to_bytes()).unwrap();
            assert_eq!(e.code, "invalid_request", "{key}: {e:?}");
            refused += 1;
        }
    }
    assert_eq!(counter(&health, "queries_invalid") - before, refused);
    // Still serving: a list query answers (no skills yet: no reply, but no error either).
    let replies = within(
        node.session
            .get(k.skills_queryable().unwrap())
            .timeout(Duration::from_secs(2)),
    )
    .await
    .unwrap();
    assert!(
        within(replies.recv_async()).await.is_err(),
        "no skills stored"
    );
    shutdown.cancel();
    within(serve).await.unwrap().unwrap();
    within(node.close()).await.unwrap();
}
