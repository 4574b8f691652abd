//! Executions on the simulated dual arm (not real time): the status and report survive a
//! restart of the service, an execution cut off by a crash reads back as failed, and
//! `"tau": "auto"` runs at exactly the τ that a refusal names.

#![allow(clippy::unwrap_used)]

mod common;

use dqdmp_msgs::{ExecuteRequest, ExecutionState, ExecutionStatus, Start, Tau};
use dqdmp_panda::DualArmConfig;
use dqdmp_skills::arms::{ArmLink, SimArms};
use dqdmp_skills::store::{INTERRUPTED, Store};
use dqdmp_skills::{LocalSkills, Skills, SkillsConfig};
use dqdmp_skills_api::api::{ErrorCode, SkillsApi};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

const T: Duration = Duration::from_secs(60);

async fn within<F: std::future::IntoFuture>(f: F) -> F::Output {
    tokio::time::timeout(T, f).await.expect("timed out")
}

/// The service on `dir` with a fresh simulated dual arm (both arms at their ready poses).
fn open(dir: &Path) -> (LocalSkills, Arc<SimArms>) {
    let link = Arc::new(SimArms::new(DualArmConfig::default(), false).unwrap());
    let skills = Skills::open(
        SkillsConfig {
            data_dir: dir.to_owned(),
            ..SkillsConfig::default()
        },
        link.clone(),
        None,
    )
    .unwrap();
    (LocalSkills(skills), link)
}

/// Learns `foam` from a demonstration of `duration` s starting at the arms.
async fn learn_foam(api: &LocalSkills, link: &SimArms, duration: f64) {
    let l = link.latest("left").unwrap().0.pose;
    let r = link.latest("right").unwrap().0.pose;
    common::learn_foam(api, &l, &r, duration).await;
}

fn request(tau: Tau) -> ExecuteRequest {
    ExecuteRequest {
        version: None,
        tau,
        start: Start::Current,
        goals: vec![],
        feedback: Default::default(),
    }
}

/// Polls to the end, then until the store holds the final status too (it is written right
/// after the in-memory one).
async fn finish(api: &LocalSkills, id: &str) -> ExecutionStatus {
    for _ in 0..6000 {
        let st = within(api.execution(id)).await.unwrap();
        let stored = api.0.store().execution(id).unwrap().unwrap();
        if st.state.is_final() && stored == st {
            return st;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("execution {id} did not finish");
}

fn report(st: &ExecutionStatus) -> serde_json::Value {
    serde_json::from_str(st.report_json.as_deref().unwrap()).unwrap()
}

fn seq(id: &str) -> u64 {
    id.strip_prefix("exec-").unwrap().parse().unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_finished_execution_reads_back_unchanged_after_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let (first_id, done) = {
        let (api, link) = open(dir.path());
        learn_foam(&api, &link, 3.0).await;
        let started = within(api.execute("foam", request(Tau::Default)))
            .await
            .unwrap();
        assert_eq!(started.state, ExecutionState::Pending);
        // Recorded before anything moved.
        let row = api.0.store().execution(&started.id).unwrap().unwrap();
        assert_eq!((row.skill.as_str(), row.version), ("foam", 1));
        let done = finish(&api, &started.id).await;
        assert_eq!(done.state, ExecutionState::Succeeded, "{}", done.message);
        assert_eq!(done.progress, 1.0);
        let r = report(&done);
        assert_eq!(r["state"], "succeeded");
        assert_eq!(r["tau"], 1.0);
        assert!(r["commands"].as_u64().unwrap() > 3000, "{r}");
        (started.id, done)
    };
    // A new process on the same data directory: nothing of the first one is in memory.
    let (api, _link) = open(dir.path());
    assert_eq!(within(api.execution(&first_id)).await.unwrap(), done);
    // Cancelling what already ended changes nothing, as for a live one.
    assert_eq!(within(api.cancel_execution(&first_id)).await.unwrap(), done);
    assert_eq!(
        within(api.execution("exec-999")).await.unwrap_err().code,
        ErrorCode::NotFound
    );
    // New ids continue after the stored ones.
    let second = within(api.execute("foam", request(Tau::Default)))
        .await
        .unwrap();
    assert!(
        seq(&second.id) > seq(&first_id),
        "{} after {first_id}",
        second.id
    );
    let second_done = finish(&api, &second.id).await;
    assert_eq!(second_done.state, ExecutionState::Succeeded);
    assert_eq!(within(api.execution(&first_id)).await.unwrap(), done);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_execution_cut_off_by_a_crash_reads_back_failed() {
    let dir = tempfile::tempdir().unwrap();
    let status = |id: &str, state, progress, report: Option<&str>| ExecutionStatus {
        id: id.into(),
        skill: "foam".into(),
        version: 2,
        state,
        progress,
        message: "running at tau = 1".into(),
        report_json: report.map(str::to_owned),
    };
    let finished = status(
        "exec-3",
        ExecutionState::Succeeded,
        1.0,
        Some("{\"tau\":1.0}"),
    );
    {
        // What a killed process leaves behind: rows still `running` and `pending`.
        let store = Store::open(dir.path()).unwrap();
        store.insert_execution(3, &finished).unwrap();
        store
            .insert_execution(7, &status("exec-7", ExecutionState::Pending, 0.0, None))
            .unwrap();
        store
            .insert_execution(5, &status("exec-5", ExecutionState::Pending, 0.0, None))
            .unwrap();
        assert!(
            store
                .update_execution(&status("exec-5", ExecutionState::Running, 0.4, None))
                .unwrap()
        );
    }
    let (api, _link) = open(dir.path());
    let cut = within(api.execution("exec-5")).await.unwrap();
    assert_eq!(cut.state, ExecutionState::Failed);
    assert_eq!(cut.message, INTERRUPTED);
    // How far it got stays visible.
    assert_eq!(cut.progress, 0.4);
    assert_eq!((cut.skill.as_str(), cut.version), ("foam", 2));
    let never_started = within(api.execution("exec-7")).await.unwrap();
    assert_eq!(
        (never_started.state, never_started.message.as_str()),
        (ExecutionState::Failed, INTERRUPTED)
    );
    assert_eq!(within(api.execution("exec-3")).await.unwrap(), finished);
    assert_eq!(api.0.store().max_execution_seq().unwrap(), 7);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auto_runs_at_exactly_the_tau_a_refusal_names() {
    let dir = tempfile::tempdir().unwrap();
    let (api, link) = open(dir.path());
    // A demonstration too fast for the arm at its own timing.
    learn_foam(&api, &link, 0.8).await;
    let refused = within(api.execute("foam", request(Tau::Default)))
        .await
        .unwrap_err();
    assert_eq!(refused.code, ErrorCode::PlanRejected, "{refused}");
    let m = refused.min_tau.expect("a passing tau was found");
    assert!(m > 1.0, "{m}");
    assert!(
        refused
            .message
            .contains(&format!("smallest tau that passes is {m} ")),
        "{}",
        refused.message
    );
    // m is the smallest on the search grid: one step less is refused, naming m again.
    let below = within(api.execute("foam", request(Tau::Value(m - 0.01))))
        .await
        .unwrap_err();
    assert_eq!(
        (below.code, below.min_tau),
        (ErrorCode::PlanRejected, Some(m))
    );

    let auto = within(api.execute("foam", request(Tau::Auto)))
        .await
        .unwrap();
    let done = finish(&api, &auto.id).await;
    assert_eq!(done.state, ExecutionState::Succeeded, "{}", done.message);
    assert_eq!(report(&done)["tau"].as_f64().unwrap(), m);

    // The explicit value passes the check too, from the same (ready) start: a new service on
    // the same data directory, once the first has let it go (its execution threads may hold
    // it a moment longer than the final status takes to appear).
    drop((api, link));
    let mut reopened = None;
    for _ in 0..100 {
        let link = Arc::new(SimArms::new(DualArmConfig::default(), false).unwrap());
        let cfg = SkillsConfig {
            data_dir: dir.path().to_owned(),
            ..SkillsConfig::default()
        };
        match Skills::open(cfg, link.clone(), None) {
            Ok(s) => {
                reopened = Some((LocalSkills(s), link));
                break;
            }
            Err(e) => {
                assert!(e.message.contains("in use"), "{e}");
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
    }
    let (api, _link) = reopened.expect("the first service released the data directory");
    let explicit = within(api.execute("foam", request(Tau::Value(m))))
        .await
        .unwrap();
    let done = finish(&api, &explicit.id).await;
    assert_eq!(done.state, ExecutionState::Succeeded, "{}", done.message);
    assert_eq!(report(&done)["tau"].as_f64().unwrap(), m);
}

/// The moment a client reads a final state, the store already has it and the arms are free:
/// the next execution starts at once instead of finding the arms still leased.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_final_state_is_stored_and_the_arms_free_when_a_client_sees_it() {
    let dir = tempfile::tempdir().unwrap();
    let (api, link) = open(dir.path());
    learn_foam(&api, &link, 1.5).await;
    let mut id = within(api.execute("foam", request(Tau::Default)))
        .await
        .unwrap()
        .id;
    for round in 0..2 {
        let seen = loop {
            let st = within(api.execution(&id)).await.unwrap();
            if st.state.is_final() {
                break st;
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        };
        assert_eq!(seen.state, ExecutionState::Succeeded, "{}", seen.message);
        assert_eq!(api.0.store().execution(&id).unwrap().unwrap(), seen);
        let next = within(api.execute("foam", request(Tau::Default))).await;
        let next = next.unwrap_or_else(|e| panic!("round {round}: {e:?}"));
        assert_eq!(seq(&next.id), seq(&id) + 1);
        // The finished one left memory when the next started; it reads back from the store.
        assert_eq!(within(api.execution(&id)).await.unwrap(), seen);
        assert_eq!(within(api.cancel_execution(&id)).await.unwrap(), seen);
        id = next.id;
    }
    assert_eq!(finish(&api, &id).await.state, ExecutionState::Succeeded);
}

/// `SimArms` keeps the arm service's lease rules: a stop is a no-op without a lease, refused
/// for another token, and for the holder a brake to rest (no error) with the lease freed; a
/// command without the holder's token is refused and changes nothing.
#[test]
fn sim_arms_stop_only_for_their_owner_and_brake_without_an_error() {
    use dqdmp_msgs::{ArmCommand, ArmStatus, LeaseToken};
    let link = SimArms::new(DualArmConfig::default(), false).unwrap();
    let forged = LeaseToken::from_bytes([1; 16]);
    assert!(link.stop("left", &forged).unwrap().contains("nothing"));
    let token = link.lease("left", "skill/x").unwrap();
    let e = link.lease("left", "skill/x").unwrap_err();
    assert!(e.contains("arm_leased"), "{e}");
    let p0 = link.latest("left").unwrap().0.pose;
    // From rest, a cubic start to 0.15 m/s along world x in 0.2 s.
    for k in 0..200u64 {
        let tau = k as f64 / 200.0;
        let pose = dqdmp_dq::Udq::from_translation(&dqdmp_dq::nalgebra::Vector3::new(
            0.01 * tau * tau * tau,
            0.0,
            0.0,
        )) * p0;
        let cmd = ArmCommand {
            token,
            sequence: k,
            time_ns: 0,
            pose,
            velocity: None,
        };
        link.command("left", &cmd).unwrap();
        // A forged command of the same tick, even with the highest sequence, is refused and
        // leaves the holder's stream going.
        let forged_cmd = ArmCommand {
            token: forged,
            sequence: u64::MAX,
            ..cmd
        };
        assert!(link.command("left", &forged_cmd).is_err());
        link.tick();
    }
    let moving = link.latest("left").unwrap().0;
    assert_eq!(moving.status, ArmStatus::Following);
    assert_eq!(moving.owner.as_deref(), Some("skill/x"));
    assert_eq!(moving.refused_commands, 200);
    let e = link.stop("left", &forged).unwrap_err().to_string();
    assert!(e.contains("skill/x"), "{e}");
    link.stop("left", &token).unwrap();
    link.tick();
    let st = link.latest("left").unwrap().0;
    assert_eq!(
        (st.owner.as_deref(), st.status),
        (None, ArmStatus::Stopping)
    );
    let mut ticks = 1;
    while link.latest("left").unwrap().0.status != ArmStatus::Idle && ticks < 2000 {
        link.tick();
        ticks += 1;
    }
    let rest = link.latest("left").unwrap().0;
    assert_eq!((rest.status, rest.error), (ArmStatus::Idle, None));
    assert!(ticks < 500, "{ticks} ticks to rest");
    // It kept moving forward while braking, by less than the 0.15 m/s would cover in that time.
    let dx = rest.pose.translation().x - moving.pose.translation().x;
    assert!(
        dx > 0.0 && dx < 0.15 * ticks as f64 * 1e-3,
        "{dx} m in {ticks} ticks"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_closed_loop_execution_reports_its_feedback_and_bad_gains_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (api, link) = open(dir.path());
    learn_foam(&api, &link, 2.0).await;
    for (phase_stop, relative, field) in [
        (Some(-1.0), None, "phase_stop"),
        (None, Some(f64::NAN), "relative"),
    ] {
        let mut req = request(Tau::Default);
        req.feedback = dqdmp_msgs::ExecuteFeedback {
            phase_stop,
            relative,
        };
        let e = within(api.execute("foam", req)).await.unwrap_err();
        assert_eq!(e.code, ErrorCode::InvalidRequest, "{e}");
        assert!(e.message.contains(field), "{e}");
    }
    let open_loop = finish(
        &api,
        &within(api.execute("foam", request(Tau::Default)))
            .await
            .unwrap()
            .id,
    )
    .await;
    let mut req = request(Tau::Default);
    req.feedback = dqdmp_msgs::ExecuteFeedback {
        phase_stop: Some(1e6),
        relative: Some(400.0),
    };
    let closed = finish(&api, &within(api.execute("foam", req)).await.unwrap().id).await;
    assert_eq!(
        closed.state,
        ExecutionState::Succeeded,
        "{}",
        closed.message
    );
    let (o, c) = (report(&open_loop), report(&closed));
    assert!(o.get("feedback").is_none(), "{o}");
    let fb = &c["feedback"];
    assert_eq!(fb["phase_stop"], 1e6);
    assert_eq!(fb["relative"], 400.0);
    assert_eq!(fb["limit_refusals"], 0);
    // Undisturbed, the loop changes next to nothing: as many commands, the relative error
    // within a few micrometres (this 2 s foam runs twice as fast as the experiment's 4 s one,
    // where `dqdmp experiment disturbance` shows it within 1e-6 m).
    assert_eq!(c["commands"], o["commands"]);
    let rel = |r: &serde_json::Value| {
        r["relative_pose"]["skill_max_position_error_m"]
            .as_f64()
            .unwrap()
    };
    assert!(
        (rel(&c) - rel(&o)).abs() <= 1e-5,
        "{} vs {}",
        rel(&c),
        rel(&o)
    );
}
