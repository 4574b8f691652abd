//! The gateway as it runs (`dqdmp gateway` and `dqdmp up`: the router on [`ZenohSkills`], the
//! skills service behind Zenoh queries) against the router on the service itself
//! ([`LocalSkills`]): the same request sequence on two fresh services gives the same statuses,
//! error codes and bodies, for every route that goes to the skills service.

#![allow(clippy::unwrap_used)]

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use dqdmp_gateway::{AppState, GatewayConfig, app};
use dqdmp_msgs::Keys;
use dqdmp_panda::DualArmConfig;
use dqdmp_runtime::CancellationToken;
use dqdmp_runtime::{ConfigFile, Node, free_local_port, loopback_settings};
use dqdmp_skills::arms::{ArmLink, SimArms};
use dqdmp_skills::synthetic::Foam;
use dqdmp_skills::{LocalSkills, Skills, SkillsConfig};
use dqdmp_skills_api::ZenohSkills;
use serde_json::{Value, json};
use std::sync::Arc;
use std::time::Duration;
use tower::ServiceExt;

const T: Duration = Duration::from_secs(60);

async fn within<F: std::future::IntoFuture>(f: F) -> F::Output {
    tokio::time::timeout(T, f).await.expect("timed out")
}

async fn node(listen: u16, connect: &[u16]) -> Node {
    within(Node::open_settings(
        loopback_settings(listen, connect, "gw_zenoh"),
        ConfigFile::default(),
        CancellationToken::new(),
    ))
    .await
    .unwrap()
}

fn skills(dir: &std::path::Path, zenoh: (zenoh::Session, Keys)) -> (Arc<Skills>, Arc<SimArms>) {
    let link = Arc::new(SimArms::new(DualArmConfig::default(), false).unwrap());
    let s = Skills::open(
        SkillsConfig {
            data_dir: dir.to_owned(),
            ..SkillsConfig::default()
        },
        link.clone(),
        Some(zenoh),
    )
    .unwrap();
    (s, link)
}

async fn call(
    state: &AppState,
    method: &str,
    uri: &str,
    body: Option<&Value>,
) -> (StatusCode, String, Vec<u8>) {
    let req = Request::builder().method(method).uri(uri);
    let req = match body {
        Some(b) => req
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(b.to_string())),
        None => req.body(Body::empty()),
    }
    .unwrap();
    let resp = within(app(state.clone()).oneshot(req)).await.unwrap();
    let status = resp.status();
    let ctype = resp
        .headers()
        .get(header::CONTENT_TYPE)
        .map(|v| v.to_str().unwrap().to_owned())
        .unwrap_or_default();
    let bytes = within(axum::body::to_bytes(resp.into_body(), usize::MAX))
        .await
        .unwrap();
    (status, ctype, bytes.to_vec())
}

/// Clears what differs between two services by design: creation times, recording ids (which
/// carry the service's start time) and the clocks of arm states.
fn normalise(v: &mut Value) {
    match v {
        Value::Object(m) => {
            for (k, x) in m.iter_mut() {
                // Arm states are read at different moments by the two gateways: their counter
                // and stamps differ, and the pose is rebuilt from the joints each time (to the
                // last bit only up to rounding).
                if k == "created_unix_ms"
                    || k == "age_s"
                    || k == "time_ns"
                    || k == "sequence"
                    || (k == "id" && x.as_str().is_some_and(|s| s.starts_with("rec-")))
                {
                    *x = Value::Null;
                } else {
                    normalise(x);
                }
            }
        }
        Value::Array(a) => a.iter_mut().for_each(normalise),
        Value::Number(n) if n.is_f64() => {
            let x = n.as_f64().unwrap_or(f64::NAN);
            let x = if x.abs() < 1e-12 { 0.0 } else { x };
            let rounded: f64 = format!("{x:.10e}").parse().unwrap_or(x);
            *v = json!(rounded);
        }
        _ => {}
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_gateway_over_zenoh_answers_as_the_in_process_one() {
    let port = free_local_port().unwrap();
    let server = node(port, &[]).await;
    let client = node(0, &[port]).await;
    let (dir_remote, dir_local) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (behind, link) = skills(
        dir_remote.path(),
        (server.session.clone(), server.keys.clone()),
    );
    // The in-process twin on its own root, so its streams never meet the other's.
    let (inproc, _) = skills(
        dir_local.path(),
        (server.session.clone(), Keys::new("gw_zenoh_local").unwrap()),
    );
    let shutdown = CancellationToken::new();
    let serve = {
        let (api, session, keys, shutdown) = (
            Arc::new(LocalSkills(behind)),
            server.session.clone(),
            server.keys.clone(),
            shutdown.clone(),
        );
        tokio::spawn(async move {
            let health = dqdmp_runtime::Health::new("skills", "test").unwrap();
            dqdmp_skills::queryable::serve(api, &session, &keys, &shutdown, &health).await
        })
    };
    let zenoh_api = ZenohSkills::new(client.session.clone(), client.keys.clone(), T);
    let cfg = GatewayConfig::default();
    let remote = AppState::new(Arc::new(zenoh_api), &cfg);
    let local = AppState::new(Arc::new(LocalSkills(inproc)), &cfg);
    // Until the queryables are known on the client side, a query finds nobody (503).
    for _ in 0..200 {
        let (s, _, _) = call(&remote, "GET", "/v1/demonstrations/none", None).await;
        let (e, _, _) = call(&remote, "GET", "/v1/executions/none", None).await;
        if s == StatusCode::NOT_FOUND && e == StatusCode::NOT_FOUND {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    let l = link.latest("left").unwrap().0.pose;
    let r = link.latest("right").unwrap().0.pose;
    let (left, right) = Foam::between(&l, &r, 3.0).sample(100.0, 0.0, 0.0, 1);
    let csv = |s: &[dqdmp_dmp::io::Sample]| {
        let mut b = Vec::new();
        dqdmp_dmp::io::write_csv(&mut b, s).unwrap();
        String::from_utf8(b).unwrap()
    };
    let arms = json!({"left": {"format": "csv", "data": csv(&left)}, "right": {"format": "csv", "data": csv(&right)}});
    let steps: Vec<(&str, &str, Option<Value>, StatusCode)> = vec![
        // The arms as the skills service sees them: the simulated pair at rest.
        ("GET", "/v1/arms", None, StatusCode::OK),
        (
            "POST",
            "/v1/demonstrations",
            Some(json!({"name": "foam", "arms": arms})),
            StatusCode::CREATED,
        ),
        (
            "POST",
            "/v1/demonstrations",
            Some(json!({"name": "x", "arms": {"left": {"format": "xml", "data": "<a/>"}}})),
            StatusCode::BAD_REQUEST,
        ),
        (
            "POST",
            "/v1/demonstrations",
            Some(
                json!({"name": "x", "arms": {"left": {"format": "csv", "data": csv(&left[..1])}}}),
            ),
            StatusCode::UNPROCESSABLE_ENTITY,
        ),
        ("GET", "/v1/demonstrations", None, StatusCode::OK),
        ("GET", "/v1/demonstrations/demo-1", None, StatusCode::OK),
        (
            "GET",
            "/v1/demonstrations/demo-9",
            None,
            StatusCode::NOT_FOUND,
        ),
        (
            "POST",
            "/v1/recordings",
            Some(json!({"name": "r", "source": "mocap", "bodies": {"left": "a/b"}})),
            StatusCode::BAD_REQUEST,
        ),
        (
            "POST",
            "/v1/recordings",
            Some(json!({"name": "r", "arms": ["left"]})),
            StatusCode::CREATED,
        ),
        (
            "POST",
            "/v1/recordings/rec-nope/stop",
            None,
            StatusCode::NOT_FOUND,
        ),
        (
            "POST",
            "/v1/skills",
            Some(
                json!({"name": "foam", "demonstration": "demo-1", "basis": 30, "k": 25.0, "alpha_s": 0.1}),
            ),
            StatusCode::CREATED,
        ),
        (
            "POST",
            "/v1/skills",
            Some(json!({"name": "foam", "demonstration": "demo-7"})),
            StatusCode::NOT_FOUND,
        ),
        ("GET", "/v1/skills/foam", None, StatusCode::OK),
        ("GET", "/v1/skills/foam/plot.svg", None, StatusCode::OK),
        (
            "GET",
            "/v1/skills/foam/plot.svg?version=1",
            None,
            StatusCode::OK,
        ),
        (
            "GET",
            "/v1/skills/foam/plot.svg?version=4",
            None,
            StatusCode::NOT_FOUND,
        ),
        (
            "POST",
            "/v1/skills/foam/executions",
            Some(json!({"tau": 0.05})),
            StatusCode::UNPROCESSABLE_ENTITY,
        ),
        (
            "POST",
            "/v1/skills/nope/executions",
            Some(json!({})),
            StatusCode::NOT_FOUND,
        ),
        ("GET", "/v1/executions/exec-5", None, StatusCode::NOT_FOUND),
        (
            "POST",
            "/v1/executions/exec-5/cancel",
            None,
            StatusCode::NOT_FOUND,
        ),
        ("DELETE", "/v1/skills/foam", None, StatusCode::OK),
        ("DELETE", "/v1/skills/foam", None, StatusCode::NOT_FOUND),
        ("GET", "/v1/skills/foam", None, StatusCode::NOT_FOUND),
    ];
    for (method, uri, body, want) in &steps {
        let (rs, rt, rb) = call(&remote, method, uri, body.as_ref()).await;
        let (ls, lt, lb) = call(&local, method, uri, body.as_ref()).await;
        assert_eq!(
            (rs, ls),
            (*want, *want),
            "{method} {uri}: {}",
            String::from_utf8_lossy(&rb)
        );
        assert_eq!(rt, lt, "{method} {uri}");
        if rt.starts_with("image/svg+xml") {
            assert!(rb.starts_with(b"<svg"));
            assert_eq!(rb, lb, "{method} {uri}");
            continue;
        }
        let (mut rv, mut lv): (Value, Value) = (
            serde_json::from_slice(&rb).unwrap(),
            serde_json::from_slice(&lb).unwrap(),
        );
        normalise(&mut rv);
        normalise(&mut lv);
        assert_eq!(rv, lv, "{method} {uri}");
        if *want == StatusCode::UNPROCESSABLE_ENTITY && uri.contains("executions") {
            assert!(rv["error"]["min_tau"].as_f64().unwrap() > 0.05, "{rv}");
        }
    }
    shutdown.cancel();
    within(serve).await.unwrap().unwrap();
    within(client.close()).await.unwrap();
    within(server.close()).await.unwrap();
}
