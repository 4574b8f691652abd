//! The dashboard's routes without a socket: the page and its files load without a token (the
//! page asks for it) under a policy that allows no other origin, the live arm-state stream
//! needs the token and carries both arms' states.

#![allow(clippy::unwrap_used)]

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use dqdmp_gateway::{AppState, GatewayConfig, app, dashboard};
use dqdmp_panda::DualArmConfig;
use dqdmp_skills::arms::SimArms;
use dqdmp_skills::{LocalSkills, Skills, SkillsConfig};
use serde_json::Value;
use std::sync::Arc;
use tower::ServiceExt;

const TOKEN: &str = "dash-s3cret";

async fn get(
    state: &AppState,
    uri: &str,
    auth: bool,
) -> (StatusCode, axum::http::HeaderMap, String) {
    let mut req = Request::builder().uri(uri);
    if auth {
        req = req.header(header::AUTHORIZATION, format!("Bearer {TOKEN}"));
    }
    let resp = app(state.clone())
        .oneshot(req.body(Body::empty()).unwrap())
        .await
        .unwrap();
    let (parts, body) = resp.into_parts();
    let bytes = axum::body::to_bytes(body, usize::MAX).await.unwrap();
    (
        parts.status,
        parts.headers,
        String::from_utf8(bytes.to_vec()).unwrap(),
    )
}

#[tokio::test]
async fn page_loads_without_token_and_arm_events_carry_both_arms() {
    let dir = tempfile::tempdir().unwrap();
    let link = Arc::new(SimArms::new(DualArmConfig::default(), false).unwrap());
    let cfg = SkillsConfig {
        data_dir: dir.path().to_owned(),
        ..SkillsConfig::default()
    };
    let skills = Skills::open(cfg, link, None).unwrap();
    let gw = GatewayConfig {
        token: Some(TOKEN.into()),
        ..GatewayConfig::default()
    };
    let state = AppState::new(Arc::new(LocalSkills(skills)), &gw);

    let (s, h, html) = get(&state, "/", false).await;
    assert_eq!(s, StatusCode::OK);
    assert!(
        h[header::CONTENT_TYPE]
            .to_str()
            .unwrap()
            .starts_with("text/html")
    );
    let csp = h[header::CONTENT_SECURITY_POLICY].to_str().unwrap();
    assert!(
        csp.contains("connect-src 'self'") && csp.contains("script-src 'self'"),
        "{csp}"
    );
    // Everything the page loads is its own: no other origin is named anywhere in it.
    assert!(!html.contains("http://") && !html.contains("https://"));
    for asset in &dashboard::ASSETS[1..] {
        assert!(html.contains(asset), "{asset} not referenced by the page");
        let (s, h, body) = get(&state, asset, false).await;
        assert_eq!(s, StatusCode::OK, "{asset}");
        assert!(!body.is_empty());
        assert!(!body.contains("https://"), "{asset} names another origin");
        let ct = h[header::CONTENT_TYPE].to_str().unwrap();
        assert!(
            ct.starts_with(if asset.ends_with(".js") {
                "text/javascript"
            } else {
                "text/css"
            }),
            "{asset}: {ct}"
        );
    }
    // The API around it still needs the token.
    let (s, _, _) = get(&state, "/v1/arms/events?count=1", false).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    let (s, _, _) = get(&state, "/dashboard/other.js", false).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);

    // One event: a simulated arm that is not stepped publishes nothing new, and the stream
    // sends a state only once.
    let (s, h, body) = get(&state, "/v1/arms/events?count=1", true).await;
    assert_eq!(s, StatusCode::OK);
    assert!(
        h[header::CONTENT_TYPE]
            .to_str()
            .unwrap()
            .starts_with("text/event-stream")
    );
    let events: Vec<&str> = body
        .split("\n\n")
        .filter(|b| !b.trim().is_empty())
        .collect();
    assert_eq!(events.len(), 1, "{body}");
    for ev in events {
        let mut lines = ev.lines();
        assert_eq!(lines.next(), Some("event: arms"), "{ev}");
        let data = lines.next().unwrap().strip_prefix("data: ").unwrap();
        let v: Value = serde_json::from_str(data).unwrap();
        let arms = v["arms"].as_array().unwrap();
        let names: Vec<&str> = arms.iter().map(|a| a["arm"].as_str().unwrap()).collect();
        assert_eq!(names, ["left", "right"]);
        for a in arms {
            let st = &a["state"];
            assert_eq!(st["status"], "idle", "{a}");
            assert!(st["error"].is_null());
            assert_eq!(st["pose"]["translation"].as_array().unwrap().len(), 3);
        }
    }
    let (s, _, body) = get(&state, "/v1/arms/events?count=x", true).await;
    assert_eq!(s, StatusCode::BAD_REQUEST, "{body}");
}
