//! A cancelled execution over Zenoh stops the arms at once: the arm service in-process on one
//! loopback session, executions streaming 250 ms ahead through [`ZenohArms`], as in
//! `dqdmp up`. Without the explicit stop (or the `brake` that replaces the buffered commands),
//! each arm would run out the commands it had buffered (the lead) and its watchdog before
//! braking. Run with the default stop along the path (the relative pose of the two arms kept
//! within 0.1 mm / 1e-3 rad while braking) and with independent stops, side by side. Every
//! await is time-limited.

#![allow(clippy::unwrap_used)]

#[path = "common/cell.rs"]
mod cell;
#[path = "../services/skills/tests/common/mod.rs"]
mod common;

use cell::{Cell, ended, execute_request, within};
use dqdmp_msgs::{ArmState, ArmStatus, ExecutionState, decode};
use dqdmp_runtime::Node;
use dqdmp_skills::SkillsConfig;
use dqdmp_skills::arms::{ArmLink, DEFAULT_LEAD_SAMPLES};
use dqdmp_skills::stop::StopMode;
use dqdmp_skills_api::api::SkillsApi;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::Wait;

type Seen = Arc<Mutex<Vec<ArmState>>>;

fn record(node: &Node, arm: &str) -> (zenoh::pubsub::Subscriber<()>, Seen) {
    let seen: Seen = Arc::default();
    let sink = seen.clone();
    let sub = node
        .session
        .declare_subscriber(node.keys.arm_state(arm).unwrap())
        .callback(move |sample| {
            let s: ArmState = decode(&sample.payload().to_bytes()).unwrap();
            sink.lock().unwrap().push(s);
        })
        .wait()
        .unwrap();
    (sub, seen)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cancelled_execution_stops_both_arms_along_their_paths() {
    cancel_with(StopMode::Path).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cancelled_execution_stops_both_arms_without_running_out_the_lead() {
    cancel_with(StopMode::Independent).await;
}

async fn cancel_with(mode: StopMode) {
    let cell = Cell::start().await;
    let (node, link) = (&cell.node, &cell.link);
    assert_eq!(link.lead_samples(), DEFAULT_LEAD_SAMPLES);
    let (l, r) = cell.poses();
    let dir = tempfile::tempdir().unwrap();
    let api = cell.skills(SkillsConfig {
        data_dir: dir.path().to_owned(),
        bimanual_stop: mode,
        ..SkillsConfig::default()
    });
    common::learn_foam(&api, &l, &r, 3.0).await;

    let recorders = [record(node, "left"), record(node, "right")];
    let id = within(api.execute("foam", execute_request(Default::default())))
        .await
        .unwrap()
        .id;
    // Cancel in the middle of the motion, with the lead buffered in both arms.
    for _ in 0..1000 {
        let st = within(api.execution(&id)).await.unwrap();
        assert!(!st.state.is_final(), "{st:?}");
        if st.progress > 0.4 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    within(api.cancel_execution(&id)).await.unwrap();
    let done = ended(&api, &id, Duration::from_millis(2)).await;
    assert_eq!(done.state, ExecutionState::Cancelled, "{}", done.message);
    let report: serde_json::Value =
        serde_json::from_str(done.report_json.as_deref().unwrap()).unwrap();
    let sent = report["commands"].as_u64().unwrap();
    let stop = &report["stop"];
    println!("{mode:?} stop: {stop}");
    let kind = stop["kind"].as_str().unwrap();
    let from = stop["from_sequence"].as_u64().unwrap();
    match mode {
        StopMode::Path => {
            assert_eq!(kind, "path", "{stop}");
            // The brake reached the arms before they ran its first sequence, inside the lead
            // they had buffered (30 ms past the newest executed, later after a refusal as
            // too late).
            assert!(from < sent, "{from} of {sent}");
            let (m, r) = (
                stop["max_relative_deviation_m"].as_f64().unwrap(),
                stop["max_relative_deviation_rad"].as_f64().unwrap(),
            );
            assert!(m <= 1e-4 && r <= 1e-3, "{stop}");
        }
        StopMode::Independent => assert_eq!(kind, "independent", "{stop}"),
    }
    for (arm, (_, seen)) in ["left", "right"].iter().zip(&recorders) {
        let mut rest = link.latest(arm).unwrap().0;
        for _ in 0..500 {
            if rest.status == ArmStatus::Idle {
                break;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
            rest = link.latest(arm).unwrap().0;
        }
        assert_eq!(rest.status, ArmStatus::Idle, "{arm}: {rest:?}");
        assert_eq!(rest.owner, None, "{arm}: the stop freed the lease");
        let states = seen.lock().unwrap().clone();
        assert!(states.iter().all(|s| s.error.is_none()), "{arm}");
        let q_last = states
            .iter()
            .filter_map(|s| s.stream_sequence)
            .max()
            .expect("streamed");
        let st = rest.stream.expect("stream statistics");
        let a = &stop["arms"][arm];
        assert_eq!(a["rested"], true, "{arm}: {stop}");
        let (ticks, travel) = (
            a["ticks_to_rest"].as_u64().unwrap(),
            a["travel_m"].as_f64().unwrap(),
        );
        match mode {
            StopMode::Independent => {
                // Most of the lead was dropped, not executed: without the stop the arm would
                // have run every command it received.
                assert_eq!(st.received, sent, "{arm}: {st:?}");
                assert!(
                    st.executed + (DEFAULT_LEAD_SAMPLES as u64) / 2 < st.received,
                    "{arm}: {st:?}"
                );
                assert!(
                    q_last + (DEFAULT_LEAD_SAMPLES as u64) / 2 < sent,
                    "{arm}: {q_last} of {sent}"
                );
            }
            StopMode::Path => {
                // The braked commands replaced the buffered plan: the arm ran its stream to
                // the end of the braking ramp and the hold, not the plan's lead.
                let ramp = stop["brake_ticks"].as_u64().unwrap();
                assert!(q_last >= from + ramp, "{arm}: {q_last} vs {from} + {ramp}");
                assert!(st.received > sent, "{arm}: replacements received: {st:?}");
                assert!(travel > 1e-4, "{arm}: braked along the path: {stop}");
            }
        }
        println!(
            "{arm}: {mode:?} stop from sequence {from} of {sent} sent (stream up to {q_last}); at rest after {ticks} ticks over {:.2} mm",
            travel * 1e3
        );
    }
    drop(recorders);
    drop(api);
    cell.stop().await;
}
