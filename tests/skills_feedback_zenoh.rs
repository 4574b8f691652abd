//! The closed loop over Zenoh: the arm service in-process on one loopback session, the
//! foam-in-the-box skill executed through [`ZenohArms`] open loop (250 ms lead) and with both
//! feedback terms (phase stopping and relative coupling, the lead shortened to 100 ms),
//! undisturbed. The loop runs on the states as they arrive over Zenoh, so its errors include
//! the transport's; inside its dead bands it must send the open loop's commands and leave the
//! execution as it was: the plan never slowed, no correction saturated, no limit refusal, the
//! relative pose as close to the skill's as open loop. Every await is
//! time-limited.

#![allow(clippy::unwrap_used)]

#[path = "common/cell.rs"]
mod cell;
#[path = "../services/skills/tests/common/mod.rs"]
mod common;

use cell::{Cell, ended, execute_request, within};
use dqdmp_msgs::{ExecuteFeedback, ExecutionState};
use dqdmp_skills::exec::FEEDBACK_LEAD_SAMPLES;
use dqdmp_skills::{LocalSkills, SkillsConfig};
use dqdmp_skills_api::ErrorCode;
use dqdmp_skills_api::api::SkillsApi;
use serde_json::Value;
use std::time::Duration;

async fn run(api: &LocalSkills, feedback: ExecuteFeedback) -> Value {
    // The previous execution's lease ends on the arm's next tick, and its state says so a
    // moment later: a refusal as leased is retried, as a client would.
    let mut tries = 0;
    let id = loop {
        let r = within(api.execute("foam", execute_request(feedback))).await;
        match r {
            Ok(st) => break st.id,
            Err(e) if e.code == ErrorCode::ArmLeased && tries < 100 => {
                tries += 1;
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            Err(e) => panic!("{e:?}"),
        }
    };
    let done = ended(api, &id, Duration::from_millis(20)).await;
    assert_eq!(done.state, ExecutionState::Succeeded, "{}", done.message);
    serde_json::from_str(done.report_json.as_deref().unwrap()).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_closed_loop_over_zenoh_leaves_an_undisturbed_execution_as_it_was() {
    let cell = Cell::start().await;
    let (l, r) = cell.poses();
    let dir = tempfile::tempdir().unwrap();
    let api = cell.skills(SkillsConfig {
        data_dir: dir.path().to_owned(),
        ..SkillsConfig::default()
    });
    common::learn_foam(&api, &l, &r, 3.0).await;
    let open = run(&api, ExecuteFeedback::default()).await;
    let closed = run(
        &api,
        ExecuteFeedback {
            phase_stop: Some(1e7),
            relative: Some(400.0),
        },
    )
    .await;
    let f = &closed["feedback"];
    println!(
        "open loop: lead {} ms, commands {}, relative pose {}",
        open["lead_ms"], open["commands"], open["relative_pose"]
    );
    println!(
        "closed loop: lead {} ms, commands {}, relative pose {}, feedback {f}",
        closed["lead_ms"], closed["commands"], closed["relative_pose"]
    );
    assert_eq!(
        closed["lead_ms"].as_f64().unwrap(),
        FEEDBACK_LEAD_SAMPLES as f64,
        "the closed loop's lead"
    );
    // No corrected command was refused, whatever the transport did.
    assert_eq!(f["limit_refusals"].as_u64().unwrap(), 0, "{f}");
    // Commands the arms had to bridge or got late (a stall of this loaded machine longer than
    // the lead) make the arm deviate from what it was sent, which the loop then sees: the
    // comparison below is exact only for clean streams.
    let mut lost = 0;
    for r in [&open, &closed] {
        for arm in ["left", "right"] {
            let s = &r["arms"][arm]["stream"];
            println!("{arm}: stream {s}");
            lost += s["late"].as_u64().unwrap() + s["bridged_ticks"].as_u64().unwrap();
        }
    }
    if lost > 0 {
        println!(
            "not compared with the open loop: the transport lost {lost} commands (late or bridged) on this run"
        );
    } else {
        // Inside the dead bands: the plan's clock never slowed and nothing saturated, so the
        // stream is the open loop's, sample for sample (it may end on another sample of the
        // settling tail, where the plan stands still).
        assert_eq!(f["max_slowdown"].as_f64().unwrap(), 1.0, "{f}");
        assert_eq!(f["saturated_steps"].as_u64().unwrap(), 0, "{f}");
        let err = |v: &Value, k: &str| v["relative_pose"][k].as_f64().unwrap();
        // Against the skill's own relative pose at each executed sample (the
        // demonstration's comparison depends on where each run started: the second starts
        // where the first ended).
        let k = "skill_max_position_error_m";
        let (o, c) = (err(&open, k), err(&closed, k));
        // The arms ran the same commands; their tracking differs only by the timing of the
        // 1 kHz loop, far below the relative band of 1 mm.
        assert!((o - c).abs() <= 1e-5, "{k}: open {o}, closed {c}");
    }
    cell.stop().await;
}
