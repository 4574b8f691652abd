//! The skills service over Zenoh queries (no gateway): a client session learns, lists, reads,
//! executes and follows an execution through `<root>/skills/**` and `<root>/executions/**`,
//! and gets typed error replies.

#![allow(clippy::unwrap_used)]

use dqdmp_msgs::{ExecuteRequest, ExecutionState, Keys, LearnMethod, LearnRequest, Start, Tau};
use dqdmp_panda::DualArmConfig;
use dqdmp_skills::arms::{ArmLink, SimArms};
use dqdmp_skills::store::NewDemonstration;
use dqdmp_skills::synthetic::Foam;
use dqdmp_skills::{LocalSkills, Skills, SkillsConfig};
use dqdmp_skills_api::ZenohSkills;
use dqdmp_skills_api::api::{ErrorCode, SkillsApi};
use std::sync::Arc;
use std::time::Duration;

async fn session(listen: Option<&str>, connect: Option<String>) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", r#""peer""#).unwrap();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    let l = listen.map_or("[]".to_owned(), |l| format!(r#"["{l}"]"#));
    c.insert_json5("listen/endpoints", &l).unwrap();
    if let Some(e) = connect {
        c.insert_json5("connect/endpoints", &format!(r#"["{e}"]"#))
            .unwrap();
    }
    zenoh::open(c).await.unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn learn_list_execute_and_errors_over_zenoh() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let server = session(Some(&endpoint), None).await;
    let client = session(None, Some(endpoint)).await;
    let keys = Keys::new("test/dqdmp").unwrap();

    let dir = tempfile::tempdir().unwrap();
    let link = Arc::new(SimArms::new(DualArmConfig::default(), false).unwrap());
    let skills = Skills::open(
        SkillsConfig {
            data_dir: dir.path().to_owned(),
            ..SkillsConfig::default()
        },
        link.clone(),
        Some((server.clone(), keys.clone())),
    )
    .unwrap();
    let l = link.latest("left").unwrap().0.pose;
    let r = link.latest("right").unwrap().0.pose;
    let (left, right) = Foam::between(&l, &r, 3.0).sample(100.0, 0.0, 0.0, 3);
    let demo = skills
        .store_demonstration(NewDemonstration::bimanual("foam", left, right))
        .unwrap();
    let shutdown = tokio_util::sync::CancellationToken::new();
    let serve = {
        let (api, session, keys, shutdown) = (
            Arc::new(LocalSkills(skills.clone())),
            server.clone(),
            keys.clone(),
            shutdown.clone(),
        );
        tokio::spawn(async move {
            let health = dqdmp_runtime::Health::new("skills", "test").unwrap();
            dqdmp_skills::queryable::serve(api, &session, &keys, &shutdown, &health).await
        })
    };
    let api = ZenohSkills::new(client.clone(), keys.clone(), Duration::from_secs(30));
    // The two sessions need a moment to connect and propagate the queryable declarations.
    let mut learned = None;
    for _ in 0..50 {
        let req = LearnRequest {
            demonstration: demo.id.clone(),
            method: LearnMethod::Coupled,
            basis: Some(30),
            k: Some(25.0),
            alpha_s: Some(0.1),
        };
        match api.learn("foam", req).await {
            Ok(s) => {
                learned = Some(s);
                break;
            }
            Err(e) if e.code == ErrorCode::Unavailable => {
                tokio::time::sleep(Duration::from_millis(100)).await
            }
            Err(e) => panic!("{e}"),
        }
    }
    let learned = learned.expect("the skills queryable answered");
    assert_eq!((learned.name.as_str(), learned.version), ("foam", 1));
    assert_eq!(learned.arms, vec!["left".to_owned(), "right".to_owned()]);
    // The reply is what was stored.
    let local = LocalSkills(skills.clone())
        .skill("foam", None)
        .await
        .unwrap();
    assert_eq!(learned, local);
    assert_eq!(api.skill("foam", Some(1)).await.unwrap(), local);
    assert_eq!(api.list_skills().await.unwrap(), vec![local.clone()]);

    let e = api.skill("nope", None).await.unwrap_err();
    assert_eq!(e.code, ErrorCode::NotFound, "{e}");
    let e = api
        .learn(
            "foam",
            LearnRequest {
                demonstration: "demo-77".into(),
                method: LearnMethod::Coupled,
                basis: None,
                k: None,
                alpha_s: None,
            },
        )
        .await
        .unwrap_err();
    assert_eq!(e.code, ErrorCode::NotFound, "{e}");

    let st = api
        .execute(
            "foam",
            ExecuteRequest {
                version: None,
                tau: Tau::Auto,
                start: Start::Current,
                goals: vec![],
                feedback: Default::default(),
            },
        )
        .await
        .unwrap();
    let mut last = st;
    for _ in 0..600 {
        last = api.execution(&last.id).await.unwrap();
        if last.state.is_final() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(last.state, ExecutionState::Succeeded, "{}", last.message);
    let report: serde_json::Value =
        serde_json::from_str(last.report_json.as_deref().unwrap()).unwrap();
    assert!(
        report["arms"]["left"]["tracking_error_max_m"]
            .as_f64()
            .unwrap()
            < 1e-3
    );
    assert_eq!(
        api.execution("nope").await.unwrap_err().code,
        ErrorCode::NotFound
    );
    shutdown.cancel();
    serve.await.unwrap().unwrap();
}
