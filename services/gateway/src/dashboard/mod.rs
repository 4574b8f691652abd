//! The browser dashboard at `/`: one page, its stylesheet and script embedded in the binary
//! (no CDN, no build step), and the live arm-state stream it draws from.
//!
//! The page is one more client of `/v1`: everything it shows or does goes through the same
//! routes as `curl` would, with the same bearer token (asked once, kept in the tab's memory
//! only). Its own three files need no token, so that the page can load and ask for one.

use crate::json::ArmJson;
use crate::{AppState, HttpError, HttpResult};
use axum::{
    Router,
    extract::{Query, State},
    http::{StatusCode, header},
    response::{
        IntoResponse, Response,
        sse::{Event, KeepAlive, Sse},
    },
    routing::get,
};
use serde::Deserialize;
use std::time::Duration;

const INDEX_HTML: &str = include_str!("assets/index.html");
const APP_JS: &str = include_str!("assets/app.js");
const APP_CSS: &str = include_str!("assets/app.css");

/// Paths of the page's own files (served without a token).
pub const ASSETS: &[&str] = &["/", "/dashboard/app.js", "/dashboard/app.css"];

/// Period of `/v1/arms/events`: 20 Hz, enough to watch a 1 kHz arm move without flooding a
/// browser tab (the arm publishes its state at its own rate; each event is the latest).
pub const ARM_EVENTS_PERIOD: Duration = Duration::from_millis(50);

/// Whether `path` is one of the page's files, which need no token.
pub fn is_public(path: &str) -> bool {
    ASSETS.contains(&path)
}

/// Everything the page fetches from `/v1` and nothing else (`connect-src 'self'`): a lab
/// network is offline, and a page that tried a CDN would fail there silently.
const CSP: &str = "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

fn asset(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-cache"),
            (header::CONTENT_SECURITY_POLICY, CSP),
            (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        ],
        body,
    )
        .into_response()
}

/// The page's routes (`/` and its two files).
pub fn routes() -> Router<AppState> {
    Router::new()
        .route(
            "/",
            get(|| async { asset("text/html; charset=utf-8", INDEX_HTML) }),
        )
        .route(
            "/dashboard/app.js",
            get(|| async { asset("text/javascript; charset=utf-8", APP_JS) }),
        )
        .route(
            "/dashboard/app.css",
            get(|| async { asset("text/css; charset=utf-8", APP_CSS) }),
        )
}

/// `?count=n`: end the stream after `n` events (a script that wants one snapshot).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmEventsQuery {
    count: Option<u64>,
}

/// `GET /v1/arms/events`: every arm's latest state as Server-Sent Events, one `arms` event
/// (`{"arms": [..]}`, the body of `GET /v1/arms`) every [`ARM_EVENTS_PERIOD`] while anything
/// in it changed, an `error` event (and the end) when the skills service cannot answer.
#[utoipa::path(get, path = "/v1/arms/events", tag = "arms",
    summary = "Both arms' latest state as Server-Sent Events: one `arms` event (the body of GET /v1/arms) at 20 Hz while a state changes, an `error` event and the end when the skills service stops answering (the dashboard draws from it)",
    params(("count" = Option<u64>, Query, description = "end the stream after this many events", minimum = 1, maximum = 18446744073709551615_u64)),
    responses((status = 200, description = "event stream", body = String, content_type = "text/event-stream"),
        (status = 400, response = crate::openapi::ErrorResponse), (status = 503, response = crate::openapi::ErrorResponse)))]
pub async fn arm_events(
    State(s): State<AppState>,
    q: Result<Query<ArmEventsQuery>, axum::extract::rejection::QueryRejection>,
) -> HttpResult<Response> {
    let Query(q) = q.map_err(|e| {
        HttpError::new(
            StatusCode::BAD_REQUEST,
            "invalid_request",
            format!("invalid query: {}", e.body_text()),
        )
    })?;
    if q.count == Some(0) {
        return Err(HttpError::new(
            StatusCode::BAD_REQUEST,
            "invalid_request",
            "count must be at least 1",
        ));
    }
    let permit = s.sse_streams.clone().try_acquire_owned().map_err(|_| {
        HttpError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "overloaded",
            "too many event streams open; close one or poll GET /v1/arms",
        )
    })?;
    // The first answer decides the status: a missing skills service is a 503 up front.
    let first = arms_json(&s).await?;
    let api = s.api.clone();
    let deadline = tokio::time::Instant::now() + s.sse_lifetime;
    let left = q.count.unwrap_or(u64::MAX);
    // (pending first body, last sent, events left, ended)
    let init = (Some(first), None::<String>, left, false);
    let stream = futures_util::stream::unfold(init, move |(pending, last, left, ended)| {
        let api = api.clone();
        let _permit = &permit;
        async move {
            if ended || left == 0 {
                return None;
            }
            let mut pending = pending;
            loop {
                let (body, key) = match pending.take() {
                    Some(b) => b,
                    None => {
                        if tokio::time::Instant::now() >= deadline {
                            return None;
                        }
                        tokio::time::sleep(ARM_EVENTS_PERIOD).await;
                        match api.arms().await {
                            Ok(a) => render(&a),
                            Err(e) => {
                                let ev = Event::default().event("error").data(
                                    serde_json::json!({"code": e.code.as_str(), "message": e.message})
                                        .to_string(),
                                );
                                return Some((
                                    Ok::<_, std::convert::Infallible>(ev),
                                    (None, last, 0, true),
                                ));
                            }
                        }
                    }
                };
                if last.as_deref() != Some(key.as_str()) {
                    let ev = Event::default().event("arms").data(body);
                    return Some((Ok(ev), (None, Some(key), left - 1, false)));
                }
            }
        }
    });
    Ok(Sse::new(stream)
        .keep_alive(KeepAlive::default())
        .into_response())
}

async fn arms_json(s: &AppState) -> HttpResult<(String, String)> {
    Ok(render(&s.api.arms().await?))
}

/// The event body, and what decides whether it is new: the states without their age,
/// which grows on every poll.
fn render(arms: &[dqdmp_skills_api::api::ArmView]) -> (String, String) {
    let arms: Vec<ArmJson> = arms.iter().map(Into::into).collect();
    let key = serde_json::to_string(&arms.iter().map(|a| (&a.arm, &a.state)).collect::<Vec<_>>())
        .unwrap_or_default();
    (serde_json::json!({ "arms": arms }).to_string(), key)
}
