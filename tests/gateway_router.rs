//! Gateway router tests without a socket (`oneshot`): every route, its errors and auth, against
//! the real skills service on a temporary SQLite database and the simulated dual arm.

#![allow(clippy::unwrap_used)]

mod common;

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use dqdmp_gateway::{AppState, GatewayConfig, ROUTES, app};
use dqdmp_panda::DualArmConfig;
use dqdmp_skills::arms::{ArmLink, SimArms};
use dqdmp_skills::synthetic::Foam;
use dqdmp_skills::{LocalSkills, Skills, SkillsConfig};
use serde_json::{Value, json};
use std::sync::Arc;
use std::time::Duration;
use tower::ServiceExt;

struct Fixture {
    _dir: tempfile::TempDir,
    state: AppState,
    link: Arc<SimArms>,
}

fn fixture(token: Option<&str>, realtime: bool) -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let link = Arc::new(SimArms::new(DualArmConfig::default(), realtime).unwrap());
    let cfg = SkillsConfig {
        data_dir: dir.path().to_owned(),
        ..SkillsConfig::default()
    };
    let skills = Skills::open(cfg, link.clone(), None).unwrap();
    let gw = GatewayConfig {
        token: token.map(str::to_owned),
        body_limit: 1 << 20,
        ..GatewayConfig::default()
    };
    let mut state = AppState::new(Arc::new(LocalSkills(skills)), &gw);
    state.sse_period = Duration::from_millis(20);
    Fixture {
        _dir: dir,
        state,
        link,
    }
}

async fn call(f: &Fixture, method: &str, uri: &str, body: Option<Value>) -> (StatusCode, Value) {
    let (s, bytes) = raw(f, method, uri, body.map(|b| b.to_string()), None).await;
    let v = serde_json::from_slice(&bytes).unwrap_or(Value::Null);
    (s, v)
}

async fn raw(
    f: &Fixture,
    method: &str,
    uri: &str,
    body: Option<String>,
    auth: Option<&str>,
) -> (StatusCode, Vec<u8>) {
    let mut req = Request::builder().method(method).uri(uri);
    if let Some(a) = auth {
        req = req.header(header::AUTHORIZATION, a);
    }
    let req = match body {
        Some(b) => req
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(b)),
        None => req.body(Body::empty()),
    }
    .unwrap();
    let resp = app(f.state.clone()).oneshot(req).await.unwrap();
    let status = resp.status();
    let bytes = axum::body::to_bytes(resp.into_body(), usize::MAX)
        .await
        .unwrap();
    (status, bytes.to_vec())
}

fn csv(samples: &[dqdmp_dmp::io::Sample]) -> String {
    let mut buf = Vec::new();
    dqdmp_dmp::io::write_csv(&mut buf, samples).unwrap();
    String::from_utf8(buf).unwrap()
}

/// A foam demonstration starting exactly where the simulated arms are.
fn foam_at_arms(link: &SimArms, duration: f64) -> (String, String, Foam) {
    let l = link.latest("left").unwrap().0.pose;
    let r = link.latest("right").unwrap().0.pose;
    let centre = 0.5 * (l.translation() + r.translation());
    // The ready poses are 1 m apart; a foam that wide starts from them directly.
    let foam = Foam {
        centre,
        width: (l.translation() - r.translation()).norm(),
        duration,
        ..Foam::default()
    };
    let (left, right) = foam.sample(100.0, 0.0, 0.0, 1);
    (csv(&left), csv(&right), foam)
}

fn code(v: &Value) -> &str {
    v["error"]["code"].as_str().unwrap_or("")
}

#[tokio::test]
async fn health_version_and_auth() {
    let f = fixture(Some("s3cret"), false);
    let (s, b) = raw(&f, "GET", "/v1/health", None, None).await;
    assert_eq!(s, StatusCode::OK);
    let v: Value = serde_json::from_slice(&b).unwrap();
    assert_eq!(v["version"], env!("CARGO_PKG_VERSION"));
    assert!(v["services"].is_array());
    for (m, p) in ROUTES.iter().filter(|(_, p)| *p != "/v1/health") {
        let uri = p.replace("{id}", "x").replace("{name}", "x");
        let (s, b) = raw(&f, &m.to_uppercase(), &uri, None, None).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED, "{m} {p}");
        let v: Value = serde_json::from_slice(&b).unwrap();
        assert_eq!(code(&v), "unauthorized");
        let (s, _) = raw(&f, &m.to_uppercase(), &uri, None, Some("Bearer wrong")).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED, "{m} {p}");
    }
    let (s, _) = raw(&f, "GET", "/v1/skills", None, Some("Bearer s3cret")).await;
    assert_eq!(s, StatusCode::OK);
    let (s, _) = raw(&f, "GET", "/v1/skills", None, Some("Basic s3cret")).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    // The scheme in any case, any blanks around the token; anything longer, shorter or
    // different is refused.
    for ok in ["bearer s3cret", "BEARER   s3cret ", "BeArEr\ts3cret"] {
        let (s, _) = raw(&f, "GET", "/v1/skills", None, Some(ok)).await;
        assert_eq!(s, StatusCode::OK, "{ok:?}");
    }
    for bad in [
        "Bearer s3cre",
        "Bearer s3crett",
        "Bearer",
        "Bearers3cret",
        "s3cret",
        "",
    ] {
        let (s, _) = raw(&f, "GET", "/v1/skills", None, Some(bad)).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED, "{bad:?}");
    }
}

fn fixture_with(gw: GatewayConfig, realtime: bool) -> Fixture {
    let mut f = fixture(None, realtime);
    let api = f.state.api.clone();
    let sse_period = f.state.sse_period;
    f.state = AppState::new(api, &gw);
    f.state.sse_period = sse_period;
    f
}

#[tokio::test]
async fn a_request_over_the_timeout_is_408_and_the_service_stays_up() {
    // Upload with the default timeout; then the same service behind a gateway whose requests
    // may take 1 ns (in effect one tick of the runtime's timer, 1 ms): learning from a 20 s
    // demonstration takes far longer than that.
    let mut f = fixture(None, false);
    let (left, right, _) = foam_at_arms(&f.link, 20.0);
    let body = json!({"name": "foam", "arms": {"left": {"format": "csv", "data": left}, "right": {"format": "csv", "data": right}}});
    let (s, d) = call(&f, "POST", "/v1/demonstrations", Some(body)).await;
    assert_eq!(s, StatusCode::CREATED, "{d}");
    let api = f.state.api.clone();
    f.state = AppState::new(
        api,
        &GatewayConfig {
            request_timeout_s: 1e-9,
            ..GatewayConfig::default()
        },
    );
    let learn =
        json!({"name": "foam", "demonstration": d["id"], "basis": 100, "k": 25.0, "alpha_s": 0.1});
    let (s, v) = call(&f, "POST", "/v1/skills", Some(learn)).await;
    assert_eq!(
        (s, code(&v)),
        (StatusCode::REQUEST_TIMEOUT, "timeout"),
        "{v}"
    );
    // Whatever is quick still answers.
    let (s, _) = call(&f, "GET", "/v1/health", None).await;
    assert_eq!(s, StatusCode::OK);
}

#[tokio::test]
async fn event_streams_are_bounded_in_number_and_life() {
    // A live execution to follow (real time, several seconds).
    let f = fixture_with(
        GatewayConfig {
            max_sse_streams: 1,
            sse_lifetime_s: 0.3,
            ..GatewayConfig::default()
        },
        true,
    );
    let (left, right, _) = foam_at_arms(&f.link, 3.0);
    let (_, d) = call(&f, "POST", "/v1/demonstrations", Some(json!({"name": "foam", "arms": {"left": {"format": "csv", "data": left}, "right": {"format": "csv", "data": right}}}))).await;
    let (s, sk) = call(&f, "POST", "/v1/skills", Some(json!({"name": "foam", "demonstration": d["id"], "basis": 30, "k": 25.0, "alpha_s": 0.1}))).await;
    assert_eq!(s, StatusCode::CREATED, "{sk}");
    let (s, e) = call(
        &f,
        "POST",
        "/v1/skills/foam/executions",
        Some(json!({"tau": "auto"})),
    )
    .await;
    assert_eq!(s, StatusCode::ACCEPTED, "{e}");
    let id = e["id"].as_str().unwrap().to_owned();
    let req = || {
        Request::builder()
            .uri(format!("/v1/executions/{id}/events"))
            .body(Body::empty())
            .unwrap()
    };
    let first = app(f.state.clone()).oneshot(req()).await.unwrap();
    assert_eq!(first.status(), StatusCode::OK);
    // The only permit is held by the open stream: a second one is refused at once.
    let second = app(f.state.clone()).oneshot(req()).await.unwrap();
    assert_eq!(second.status(), StatusCode::SERVICE_UNAVAILABLE);
    // The first ends at its lifetime, long before the execution does, and gives the permit
    // back.
    let body = tokio::time::timeout(
        Duration::from_secs(10),
        axum::body::to_bytes(first.into_body(), usize::MAX),
    )
    .await
    .unwrap()
    .unwrap();
    let events = String::from_utf8(body.to_vec()).unwrap();
    assert!(
        events.contains("event: progress") && !events.contains("event: done"),
        "{events}"
    );
    let third = app(f.state.clone()).oneshot(req()).await.unwrap();
    assert_eq!(third.status(), StatusCode::OK);
    drop(third);
    let (s, _) = call(&f, "POST", &format!("/v1/executions/{id}/cancel"), None).await;
    assert_eq!(s, StatusCode::OK);
    poll_done(&f, &id).await;
}

#[tokio::test]
async fn openapi_lists_exactly_the_routes_and_every_route_is_routed() {
    let f = fixture(None, false);
    let (s, doc) = call(&f, "GET", "/openapi.json", None).await;
    assert_eq!(s, StatusCode::OK);
    let paths = doc["paths"].as_object().unwrap();
    let mut n = 0;
    for (_, ops) in paths {
        n += ops.as_object().unwrap().len();
    }
    assert_eq!(n, ROUTES.len());
    for (m, p) in ROUTES {
        assert!(
            doc["paths"][p][m].is_object(),
            "{m} {p} missing from openapi"
        );
        let mut uri = p.replace("{id}", "nope").replace("{name}", "nope");
        if *p == "/v1/arms/events" {
            // The one stream with no end of its own: one event is enough here.
            uri.push_str("?count=1");
        }
        let (s, v) = call(&f, &m.to_uppercase(), &uri, None).await;
        // A routed path answers with its own error (e.g. unknown skill), never "no such route".
        assert_ne!(v["error"]["message"], "no such route", "{m} {p} -> {s}");
        assert_ne!(s, StatusCode::METHOD_NOT_ALLOWED, "{m} {p}");
    }
    let (s, v) = call(&f, "GET", "/v2/nothing", None).await;
    assert_eq!((s, code(&v)), (StatusCode::NOT_FOUND, "not_found"));
}

#[tokio::test]
async fn demonstrations_upload_list_get_and_bad_input_changes_nothing() {
    let f = fixture(None, false);
    let tum = common::tum(200);
    let (s, d) = call(
        &f,
        "POST",
        "/v1/demonstrations",
        Some(json!({"name": "xyz", "arms": {"right": {"format": "tum", "data": tum}}})),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{d}");
    let id = d["id"].as_str().unwrap().to_owned();
    assert_eq!(d["arms"][0]["arm"], "right");
    assert_eq!(d["arms"][0]["samples"], 200);
    assert_eq!(d["source"], "upload");
    // 100 Hz recording.
    assert!((d["arms"][0]["rate_hz"].as_f64().unwrap() - 100.0).abs() < 1.0);
    let (s, got) = call(&f, "GET", &format!("/v1/demonstrations/{id}"), None).await;
    assert_eq!((s, &got), (StatusCode::OK, &d));

    let nan_tum = "1.0 0 0 0 0 0 0 1\n1.1 nan 0 0 0 0 0 1\n1.2 0 0 0 0 0 0 1\n1.3 0 0 0 0 0 0 1\n";
    let one = "1.0 0 0 0 0 0 0 1\n";
    let bad_quat = "1.0 0 0 0 0 0 0 2\n1.1 0 0 0 0 0 0 2\n1.2 0 0 0 0 0 0 2\n";
    let backwards = "1.0 0 0 0 0 0 0 1\n0.9 0 0 0 0 0 0 1\n1.2 0 0 0 0 0 0 1\n";
    let cases: Vec<(String, StatusCode, &str)> = vec![
        ("{not json".into(), StatusCode::BAD_REQUEST, "invalid_json"),
        (json!({"name": "x", "arms": {}, "extra": 1}).to_string(), StatusCode::BAD_REQUEST, "invalid_request"),
        (json!({"name": "x", "arms": {"right": {"format": "tum", "data": one, "colour": "red"}}}).to_string(), StatusCode::BAD_REQUEST, "invalid_request"),
        (json!({"name": "x", "arms": {"right": {"format": "bvh", "data": one}}}).to_string(), StatusCode::BAD_REQUEST, "invalid_request"),
        (json!({"name": "x", "arms": {"bad/arm": {"format": "tum", "data": one}}}).to_string(), StatusCode::BAD_REQUEST, "invalid_request"),
        (json!({"name": "x", "arms": {"right": {"format": "tum", "data": nan_tum}}}).to_string(), StatusCode::UNPROCESSABLE_ENTITY, "invalid_demonstration"),
        (json!({"name": "x", "arms": {"right": {"format": "tum", "data": one}}}).to_string(), StatusCode::UNPROCESSABLE_ENTITY, "invalid_demonstration"),
        (json!({"name": "x", "arms": {"right": {"format": "tum", "data": bad_quat}}}).to_string(), StatusCode::UNPROCESSABLE_ENTITY, "invalid_demonstration"),
        (json!({"name": "x", "arms": {"right": {"format": "tum", "data": backwards}}}).to_string(), StatusCode::UNPROCESSABLE_ENTITY, "invalid_demonstration"),
        (json!({"name": "x", "arms": {"right": {"format": "csv", "data": "t,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n"}}}).to_string(), StatusCode::UNPROCESSABLE_ENTITY, "invalid_demonstration"),
        (json!({"name": "x", "arms": {"right": {"format": "tum", "data": "x".repeat(2 << 20)}}}).to_string(), StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large"),
    ];
    for (body, want, want_code) in cases {
        let (s, b) = raw(&f, "POST", "/v1/demonstrations", Some(body.clone()), None).await;
        let v: Value = serde_json::from_slice(&b).unwrap();
        assert_eq!(
            (s, code(&v)),
            (want, want_code),
            "{}: {v}",
            &body[..body.len().min(120)]
        );
        assert!(!v["error"]["message"].as_str().unwrap().is_empty());
    }
    let (_, list) = call(&f, "GET", "/v1/demonstrations", None).await;
    assert_eq!(
        list["demonstrations"].as_array().unwrap().len(),
        1,
        "bad uploads stored nothing"
    );
    let (s, v) = call(&f, "GET", "/v1/demonstrations/demo-99", None).await;
    assert_eq!((s, code(&v)), (StatusCode::NOT_FOUND, "not_found"));
}

#[tokio::test]
async fn skills_learn_version_get_plot_delete() {
    let f = fixture(None, false);
    let (_, d) = call(
        &f,
        "POST",
        "/v1/demonstrations",
        Some(
            json!({"name": "xyz", "arms": {"right": {"format": "tum", "data": common::tum(300)}}}),
        ),
    )
    .await;
    let demo = d["id"].as_str().unwrap();
    let (s, v1) = call(&f, "POST", "/v1/skills", Some(json!({"name": "wave", "demonstration": demo, "method": "coupled", "basis": 40, "k": 100.0, "alpha_s": 1.5}))).await;
    assert_eq!(s, StatusCode::CREATED, "{v1}");
    assert_eq!(
        (
            v1["version"].as_u64(),
            v1["method"].as_str(),
            v1["basis"].as_u64()
        ),
        (Some(1), Some("coupled"), Some(40))
    );
    assert_eq!(v1["arms"], json!(["right"]));
    assert!(
        (v1["duration_s"].as_f64().unwrap() - d["arms"][0]["duration_s"].as_f64().unwrap()).abs()
            < 1e-9
    );
    let te = &v1["training_errors"][0];
    let (rms, max) = (
        te["position_rms_m"].as_f64().unwrap(),
        te["position_max_m"].as_f64().unwrap(),
    );
    assert!(rms > 0.0 && rms <= max && max < 2e-2, "{te}");
    // (A real recording does not start at rest while a rollout does: the error is in the
    // first samples, not in the fit, so more basis functions would not shrink it.)
    let (s, v2) = call(
        &f,
        "POST",
        "/v1/skills",
        Some(json!({"name": "wave", "demonstration": demo, "method": "decoupled"})),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED);
    assert_eq!(
        (v2["version"].as_u64(), v2["method"].as_str()),
        (Some(2), Some("decoupled"))
    );
    let (_, latest) = call(&f, "GET", "/v1/skills/wave", None).await;
    assert_eq!(latest, v2);
    let (_, old) = call(&f, "GET", "/v1/skills/wave?version=1", None).await;
    assert_eq!(old, v1);
    let (_, list) = call(&f, "GET", "/v1/skills", None).await;
    assert_eq!(list["skills"], json!([v2.clone()]));
    let (s, svg) = raw(&f, "GET", "/v1/skills/wave/plot.svg?version=1", None, None).await;
    assert_eq!(s, StatusCode::OK);
    let svg = String::from_utf8(svg).unwrap();
    assert!(
        svg.starts_with("<svg") && svg.contains("arm right: position"),
        "{}",
        &svg[..200.min(svg.len())]
    );

    for (body, want, c) in [
        (
            json!({"name": "wave", "demonstration": "demo-42"}),
            StatusCode::NOT_FOUND,
            "not_found",
        ),
        (
            json!({"name": "wave", "demonstration": demo, "speed": 2}),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            json!({"name": "wave", "demonstration": demo, "method": "magic"}),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            json!({"name": "wave", "demonstration": demo, "k": -1.0}),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            json!({"name": "wave", "demonstration": demo, "basis": 0}),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            json!({"name": "no/slash", "demonstration": demo}),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
    ] {
        let (s, v) = call(&f, "POST", "/v1/skills", Some(body.clone())).await;
        assert_eq!((s, code(&v)), (want, c), "{body}: {v}");
    }
    let (_, after) = call(&f, "GET", "/v1/skills/wave", None).await;
    assert_eq!(after, v2, "failed learns stored nothing");
    for uri in [
        "/v1/skills/nope",
        "/v1/skills/wave?version=7",
        "/v1/skills/nope/plot.svg",
    ] {
        let (s, v) = call(&f, "GET", uri, None).await;
        assert_eq!((s, code(&v)), (StatusCode::NOT_FOUND, "not_found"), "{uri}");
    }
    let (s, v) = call(&f, "GET", "/v1/skills/wave?version=x", None).await;
    assert_eq!((s, code(&v)), (StatusCode::BAD_REQUEST, "invalid_request"));
    let (s, v) = call(&f, "DELETE", "/v1/skills/wave", None).await;
    assert_eq!((s, &v["versions"]), (StatusCode::OK, &json!(2)));
    let (s, _) = call(&f, "GET", "/v1/skills/wave", None).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    let (s, _) = call(&f, "DELETE", "/v1/skills/wave", None).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
}

async fn poll_done(f: &Fixture, id: &str) -> Value {
    for _ in 0..3000 {
        let (s, v) = call(f, "GET", &format!("/v1/executions/{id}"), None).await;
        assert_eq!(s, StatusCode::OK);
        if ["succeeded", "failed", "cancelled"].contains(&v["state"].as_str().unwrap()) {
            return v;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("execution {id} did not finish");
}

#[tokio::test]
async fn bimanual_execution_keeps_the_relative_pose_and_reports() {
    let f = fixture(None, false);
    let (left, right, _) = foam_at_arms(&f.link, 4.0);
    let (s, d) = call(&f, "POST", "/v1/demonstrations", Some(json!({"name": "foam", "arms": {"left": {"format": "csv", "data": left}, "right": {"format": "csv", "data": right}}}))).await;
    assert_eq!(s, StatusCode::CREATED, "{d}");
    let (s, sk) = call(&f, "POST", "/v1/skills", Some(json!({"name": "foam", "demonstration": d["id"], "basis": 60, "k": 25.0, "alpha_s": 0.1}))).await;
    assert_eq!(s, StatusCode::CREATED, "{sk}");
    // moveStart: the whole skill 5 cm forward and turned 0.1 rad about the vertical.
    let (c, sn) = (0.05f64.cos(), 0.05f64.sin());
    let exec = json!({"tau": "auto", "start": {"transform": {"translation": [0.05, 0.0, -0.02], "rotation": [c, 0.0, 0.0, sn]}}});
    let (s, e) = call(&f, "POST", "/v1/skills/foam/executions", Some(exec)).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{e}");
    let id = e["id"].as_str().unwrap().to_owned();
    let done = poll_done(&f, &id).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(done["progress"], 1.0);
    let r = &done["report"];
    let rel = &r["relative_pose"];
    assert!(
        rel["max_position_error_m"].as_f64().unwrap() < 1e-3,
        "{rel}"
    );
    assert!(
        rel["max_rotation_error_rad"].as_f64().unwrap() < 1e-2,
        "{rel}"
    );
    for arm in ["left", "right"] {
        let a = &r["arms"][arm];
        assert!(a["tracking_error_max_m"].as_f64().unwrap() < 1e-3, "{a}");
        assert!(a["error"].is_null());
    }
    assert!(
        r["approach_s"].as_f64().unwrap() > 0.0,
        "a moved start is approached first"
    );
    assert!(r["tau"].as_f64().unwrap() >= 1.0);
    // SSE of a finished execution: one `done` event carrying the final state.
    let (s, body) = raw(
        &f,
        "GET",
        &format!("/v1/executions/{id}/events"),
        None,
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK);
    let text = String::from_utf8(body).unwrap();
    assert!(
        text.contains("event: done") && text.contains("\"succeeded\""),
        "{text}"
    );
    let (s, arms) = call(&f, "GET", "/v1/arms", None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(arms["arms"].as_array().unwrap().len(), 2);
    assert_eq!(arms["arms"][0]["state"]["status"], "idle");
}

#[tokio::test]
async fn too_fast_is_refused_with_the_smallest_tau_and_auto_uses_it() {
    let f = fixture(None, false);
    let (left, right, _) = foam_at_arms(&f.link, 3.0);
    let (_, d) = call(&f, "POST", "/v1/demonstrations", Some(json!({"name": "foam", "arms": {"left": {"format": "csv", "data": left}, "right": {"format": "csv", "data": right}}}))).await;
    let (s, _) = call(&f, "POST", "/v1/skills", Some(json!({"name": "foam", "demonstration": d["id"], "basis": 40, "k": 25.0, "alpha_s": 0.1}))).await;
    assert_eq!(s, StatusCode::CREATED);
    let (s, v) = call(
        &f,
        "POST",
        "/v1/skills/foam/executions",
        Some(json!({"tau": 0.05, "start": "current"})),
    )
    .await;
    assert_eq!(
        (s, code(&v)),
        (StatusCode::UNPROCESSABLE_ENTITY, "plan_rejected"),
        "{v}"
    );
    let min_tau = v["error"]["min_tau"].as_f64().unwrap();
    let msg = v["error"]["message"].as_str().unwrap();
    assert!(
        msg.contains(&format!("{min_tau}")) && msg.contains("cartesian"),
        "{msg}"
    );
    assert!(min_tau > 0.05);
    // The named tau passes; 10% less does not.
    let (s, v) = call(
        &f,
        "POST",
        "/v1/skills/foam/executions",
        Some(json!({"tau": min_tau * 0.9})),
    )
    .await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    let (s, e) = call(
        &f,
        "POST",
        "/v1/skills/foam/executions",
        Some(json!({"tau": min_tau})),
    )
    .await;
    assert_eq!(s, StatusCode::ACCEPTED, "{e}");
    let done = poll_done(&f, e["id"].as_str().unwrap()).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(done["report"]["tau"].as_f64().unwrap(), min_tau);

    for (body, want, c) in [
        (
            json!({"tau": -1}),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            json!({"tau": "fast"}),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            json!({"start": "elsewhere"}),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            json!({"start": {"transform": {"rotation": [2, 0, 0, 0]}}}),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            json!({"goal": {"translation": [0, 0, 0]}}),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            json!({"goal": {"middle": {"translation": [0, 0, 0]}}}),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            json!({"speed": 1}),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
    ] {
        let (s, v) = call(&f, "POST", "/v1/skills/foam/executions", Some(body.clone())).await;
        assert_eq!((s, code(&v)), (want, c), "{body}: {v}");
    }
    let (s, v) = call(&f, "POST", "/v1/skills/none/executions", Some(json!({}))).await;
    assert_eq!((s, code(&v)), (StatusCode::NOT_FOUND, "not_found"));
    for uri in ["/v1/executions/nope", "/v1/executions/nope/events"] {
        let (s, _) = call(&f, "GET", uri, None).await;
        assert_eq!(s, StatusCode::NOT_FOUND);
    }
    let (s, _) = call(&f, "POST", "/v1/executions/nope/cancel", None).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
}

#[tokio::test]
async fn second_execution_on_a_leased_arm_is_409_and_cancel_stops() {
    let f = fixture(None, true);
    let (left, right, _) = foam_at_arms(&f.link, 3.0);
    let (_, d) = call(&f, "POST", "/v1/demonstrations", Some(json!({"name": "foam", "arms": {"left": {"format": "csv", "data": left}, "right": {"format": "csv", "data": right}}}))).await;
    let (_, sk) = call(&f, "POST", "/v1/skills", Some(json!({"name": "foam", "demonstration": d["id"], "basis": 30, "k": 25.0, "alpha_s": 0.1}))).await;
    let (s, e) = call(
        &f,
        "POST",
        "/v1/skills/foam/executions",
        Some(json!({"tau": "auto"})),
    )
    .await;
    assert_eq!(s, StatusCode::ACCEPTED, "{e}");
    let id = e["id"].as_str().unwrap().to_owned();
    let (s, v) = call(
        &f,
        "POST",
        "/v1/skills/foam/executions",
        Some(json!({"tau": "auto"})),
    )
    .await;
    assert_eq!((s, code(&v)), (StatusCode::CONFLICT, "arm_leased"), "{v}");
    let (s, v) = call(&f, "DELETE", "/v1/skills/foam", None).await;
    assert_eq!(s, StatusCode::CONFLICT, "{v}");
    // Follow the live progress stream while it runs; it ends with the cancelled state.
    let state = f.state.clone();
    let events_uri = format!("/v1/executions/{id}/events");
    let sse = tokio::spawn(async move {
        let req = Request::builder()
            .uri(events_uri)
            .body(Body::empty())
            .unwrap();
        let resp = app(state).oneshot(req).await.unwrap();
        assert_eq!(
            resp.headers()[header::CONTENT_TYPE].to_str().unwrap(),
            "text/event-stream"
        );
        let b = axum::body::to_bytes(resp.into_body(), usize::MAX)
            .await
            .unwrap();
        String::from_utf8(b.to_vec()).unwrap()
    });
    tokio::time::sleep(Duration::from_millis(400)).await;
    let (s, _) = call(&f, "POST", &format!("/v1/executions/{id}/cancel"), None).await;
    assert_eq!(s, StatusCode::OK);
    let done = poll_done(&f, &id).await;
    assert_eq!(done["state"], "cancelled");
    let events = tokio::time::timeout(Duration::from_secs(10), sse)
        .await
        .unwrap()
        .unwrap();
    let progress: Vec<f64> = events
        .lines()
        .filter_map(|l| l.strip_prefix("data: "))
        .filter_map(|d| serde_json::from_str::<Value>(d).ok())
        .filter_map(|v| v["progress"].as_f64())
        .collect();
    assert!(
        events.contains("event: progress") && events.contains("event: done"),
        "{events}"
    );
    assert!(events.contains("\"cancelled\""), "{events}");
    assert!(
        progress.len() >= 2 && progress.windows(2).all(|w| w[1] >= w[0]),
        "{progress:?}"
    );
    let p = done["progress"].as_f64().unwrap();
    assert!(p > 0.0 && p < 1.0, "{p}");
    // Nothing stored changed, and the arms are free again.
    let (_, same) = call(&f, "GET", "/v1/skills/foam", None).await;
    assert_eq!(same, sk);
    let (s, e2) = call(
        &f,
        "POST",
        "/v1/skills/foam/executions",
        Some(json!({"tau": "auto"})),
    )
    .await;
    assert_eq!(s, StatusCode::ACCEPTED, "{e2}");
    let (s, _) = call(
        &f,
        "POST",
        &format!("/v1/executions/{}/cancel", e2["id"].as_str().unwrap()),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK);
    poll_done(&f, e2["id"].as_str().unwrap()).await;
}

#[tokio::test]
async fn goal_override_moves_the_end_of_one_arm() {
    let f = fixture(None, false);
    let (left, right, foam) = foam_at_arms(&f.link, 3.0);
    let (_, d) = call(&f, "POST", "/v1/demonstrations", Some(json!({"name": "foam", "arms": {"left": {"format": "csv", "data": left}, "right": {"format": "csv", "data": right}}}))).await;
    let (s, _) = call(
        &f,
        "POST",
        "/v1/skills",
        Some(json!({"name": "foam", "demonstration": d["id"], "basis": 40, "k": 25.0})),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED);
    // The demonstrated end of the left hand, 3 cm further forward.
    let (lg, rg) = foam.poses(foam.duration);
    let t = lg.translation();
    let q = lg.real();
    let goal =
        json!({"left": {"translation": [t.x + 0.03, t.y, t.z], "rotation": [q.w, q.i, q.j, q.k]}});
    let (s, e) = call(
        &f,
        "POST",
        "/v1/skills/foam/executions",
        Some(json!({"tau": "auto", "start": "current", "goal": goal})),
    )
    .await;
    assert_eq!(s, StatusCode::ACCEPTED, "{e}");
    let done = poll_done(&f, e["id"].as_str().unwrap()).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    let (_, arms) = call(&f, "GET", "/v1/arms", None).await;
    let end = |arm: &str| {
        let a = arms["arms"]
            .as_array()
            .unwrap()
            .iter()
            .find(|a| a["arm"] == arm)
            .unwrap();
        let p = &a["state"]["pose"]["translation"];
        (0..3).map(|i| p[i].as_f64().unwrap()).collect::<Vec<_>>()
    };
    let (l, r) = (end("left"), end("right"));
    let rt = rg.translation();
    let dl = ((l[0] - t.x - 0.03).powi(2) + (l[1] - t.y).powi(2) + (l[2] - t.z).powi(2)).sqrt();
    let dr = ((r[0] - rt.x).powi(2) + (r[1] - rt.y).powi(2) + (r[2] - rt.z).powi(2)).sqrt();
    assert!(dl < 3e-3, "left ends {dl} m from its new goal");
    assert!(dr < 3e-3, "right ends {dr} m from its demonstrated goal");
}
