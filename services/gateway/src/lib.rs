//! dqdmp-gateway: the HTTP API of dqdmp (axum), under `/v1`, with its OpenAPI document at
//! `/openapi.json`.
//!
//! It *is*: routing, JSON validation (unknown fields rejected), request size limits, bearer
//! token auth, error mapping to `{"error": {"code": .., "message": ..}}` with the right status,
//! Server-Sent Events for execution progress, and the services-seen list from Zenoh
//! liveliness. It *is not*: the skills logic. Every route calls a
//! [`dqdmp_skills_api::SkillsApi`]; [`run`] gives it the Zenoh client
//! ([`dqdmp_skills_api::ZenohSkills`]) on the service's session, so the gateway reaches the
//! skills service the same way in `dqdmp up` (one process, one session) as across machines,
//! and is only one client among others.
//!
//! [`app`] builds the router on any `SkillsApi` without a socket (tests drive it with
//! `tower::ServiceExt::oneshot`); [`run`] binds it (127.0.0.1:8080 by default) and serves until
//! the service's shutdown.

pub mod dashboard;
pub mod json;
pub mod openapi;

use axum::{
    Router,
    body::Bytes,
    extract::{FromRequest, Path, Query, Request, State},
    http::{HeaderMap, StatusCode, header},
    middleware::{self, Next},
    response::{
        IntoResponse, Response,
        sse::{Event, KeepAlive, Sse},
    },
    routing::{get, post},
};
use dqdmp_msgs::{
    DemonstrationInfo, ExecutionState, Keys, RecordingInfo, SkillDeleted, SkillSummary,
};
use dqdmp_runtime::ServiceContext;
use dqdmp_skills_api::ZenohSkills;
use dqdmp_skills_api::api::{ApiError, CreateDemonstration, ErrorCode, SkillsApi, StartRecording};
use json::{
    Arms, Demonstrations, ErrorBody, ErrorDetail, ExecuteBody, ExecutionJson, Health, LearnBody,
    Skills, Started, TeleopResumedJson,
};
use serde::{Deserialize, Serialize, de::DeserializeOwned};
use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Default largest accepted request body (a long QTM export of two arms fits).
pub const DEFAULT_BODY_LIMIT: usize = 16 * 1024 * 1024;

/// Default listen address: loopback only.
pub const DEFAULT_HTTP_ADDR: &str = "127.0.0.1:8080";

/// Default longest time a request may take (headers to response; an SSE stream's body is
/// bounded by [`DEFAULT_SSE_LIFETIME_S`] instead). Learning a long demonstration with many
/// basis functions or the τ search of a long plan take seconds, not minutes.
pub const DEFAULT_REQUEST_TIMEOUT_S: f64 = 120.0;

/// Default most requests in progress at once; one more is answered 503 at once.
pub const DEFAULT_MAX_CONCURRENT_REQUESTS: usize = 64;

/// Default most Server-Sent Event streams open at once.
pub const DEFAULT_MAX_SSE_STREAMS: usize = 16;

/// Default longest life of one SSE stream, s (longer than the longest plan; a client that
/// still wants events reconnects).
pub const DEFAULT_SSE_LIFETIME_S: f64 = 7200.0;

/// Gateway settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GatewayConfig {
    /// Address to bind.
    pub http_addr: SocketAddr,
    /// When set, every route but `/v1/health` needs `Authorization: Bearer <token>`.
    pub token: Option<String>,
    /// Largest request body, bytes.
    pub body_limit: usize,
    /// Longest time a request may take, s (408 after it).
    pub request_timeout_s: f64,
    /// Most requests in progress at once (503 beyond).
    pub max_concurrent_requests: usize,
    /// Most SSE streams open at once (503 beyond).
    pub max_sse_streams: usize,
    /// Longest life of one SSE stream, s.
    pub sse_lifetime_s: f64,
}

impl Default for GatewayConfig {
    fn default() -> Self {
        Self {
            http_addr: SocketAddr::from(([127, 0, 0, 1], 8080)),
            token: None,
            body_limit: DEFAULT_BODY_LIMIT,
            request_timeout_s: DEFAULT_REQUEST_TIMEOUT_S,
            max_concurrent_requests: DEFAULT_MAX_CONCURRENT_REQUESTS,
            max_sse_streams: DEFAULT_MAX_SSE_STREAMS,
            sse_lifetime_s: DEFAULT_SSE_LIFETIME_S,
        }
    }
}

/// One running service seen through its liveliness token.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize, utoipa::ToSchema)]
pub struct ServiceSeen {
    /// Service kind (`skills`, `arm`, ...).
    pub service: String,
    /// Instance name.
    pub instance: String,
}

/// The set of services currently alive (fed by a liveliness subscriber).
#[derive(Debug, Clone, Default)]
pub struct ServicesSeen(Arc<Mutex<BTreeSet<ServiceSeen>>>);

impl ServicesSeen {
    /// Marks a service alive.
    pub fn up(&self, s: ServiceSeen) {
        self.lock().insert(s);
    }

    /// Marks a service gone.
    pub fn down(&self, s: &ServiceSeen) {
        self.lock().remove(s);
    }

    /// The services alive now, sorted.
    pub fn list(&self) -> Vec<ServiceSeen> {
        self.lock().iter().cloned().collect()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeSet<ServiceSeen>> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// What every handler shares.
#[derive(Clone)]
pub struct AppState {
    /// The skills service.
    pub api: Arc<dyn SkillsApi>,
    /// Digest of the bearer token, if auth is on.
    pub token: Option<TokenDigest>,
    /// Largest request body.
    pub body_limit: usize,
    /// Services seen.
    pub services: ServicesSeen,
    /// Poll period of the SSE progress stream.
    pub sse_period: Duration,
    /// Longest time a request may take.
    pub request_timeout: Duration,
    /// Most requests in progress at once.
    pub max_concurrent_requests: usize,
    /// One permit per open SSE stream.
    pub sse_streams: Arc<tokio::sync::Semaphore>,
    /// Longest life of one SSE stream.
    pub sse_lifetime: Duration,
}

/// SHA-256 of the bearer token. Requests are compared digest to digest in constant time, so
/// neither the token's content nor its length shows in the response time.
#[derive(Clone)]
pub struct TokenDigest([u8; 32]);

impl TokenDigest {
    /// The digest of `token`.
    pub fn of(token: &str) -> Self {
        Self(sha256(token.as_bytes()))
    }

    /// Whether `given` is the token (constant time in the token; linear in `given`, which
    /// the client knows anyway).
    pub fn matches(&self, given: &[u8]) -> bool {
        use subtle::ConstantTimeEq;
        sha256(given).ct_eq(&self.0).into()
    }
}

impl std::fmt::Debug for TokenDigest {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("TokenDigest(..)")
    }
}

fn sha256(b: &[u8]) -> [u8; 32] {
    sha2_const_stable::Sha256::new().update(b).finalize()
}

/// Duration from seconds in a config; a non-positive or non-finite value is the default.
fn secs(s: f64, default: f64) -> Duration {
    Duration::try_from_secs_f64(s)
        .ok()
        .filter(|d| !d.is_zero())
        .unwrap_or_else(|| Duration::from_secs_f64(default))
}

impl std::fmt::Debug for AppState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AppState")
            .field("auth", &self.token.is_some())
            .field("body_limit", &self.body_limit)
            .finish_non_exhaustive()
    }
}

impl AppState {
    /// State for `api` with the settings of `cfg`.
    pub fn new(api: Arc<dyn SkillsApi>, cfg: &GatewayConfig) -> Self {
        Self {
            api,
            token: cfg.token.as_deref().map(TokenDigest::of),
            body_limit: cfg.body_limit,
            services: ServicesSeen::default(),
            sse_period: Duration::from_millis(100),
            request_timeout: secs(cfg.request_timeout_s, DEFAULT_REQUEST_TIMEOUT_S),
            max_concurrent_requests: cfg.max_concurrent_requests.max(1),
            sse_streams: Arc::new(tokio::sync::Semaphore::new(cfg.max_sse_streams.max(1))),
            sse_lifetime: secs(cfg.sse_lifetime_s, DEFAULT_SSE_LIFETIME_S),
        }
    }
}

/// An error response: `{"error": {"code": .., "message": ..}}`.
#[derive(Debug)]
pub struct HttpError {
    status: StatusCode,
    code: String,
    message: String,
    min_tau: Option<f64>,
}

impl HttpError {
    /// An error with an explicit status.
    pub fn new(status: StatusCode, code: &str, message: impl Into<String>) -> Self {
        Self {
            status,
            code: code.to_owned(),
            message: message.into(),
            min_tau: None,
        }
    }
}

/// The HTTP status of a skills error.
pub fn status_of(code: ErrorCode) -> StatusCode {
    match code {
        ErrorCode::InvalidRequest => StatusCode::BAD_REQUEST,
        ErrorCode::InvalidDemonstration | ErrorCode::PlanRejected | ErrorCode::LimitExceeded => {
            StatusCode::UNPROCESSABLE_ENTITY
        }
        ErrorCode::NotFound => StatusCode::NOT_FOUND,
        ErrorCode::ArmLeased | ErrorCode::ArmError | ErrorCode::ArmNotReady => StatusCode::CONFLICT,
        ErrorCode::Unavailable => StatusCode::SERVICE_UNAVAILABLE,
        _ => StatusCode::INTERNAL_SERVER_ERROR,
    }
}

impl From<ApiError> for HttpError {
    fn from(e: ApiError) -> Self {
        Self {
            status: status_of(e.code),
            code: e.code.as_str().to_owned(),
            message: e.message,
            min_tau: e.min_tau,
        }
    }
}

impl IntoResponse for HttpError {
    fn into_response(self) -> Response {
        if self.status.is_server_error() {
            tracing::warn!(status = %self.status, code = %self.code, message = %self.message, "request failed");
        }
        let body = ErrorBody {
            error: ErrorDetail {
                code: self.code,
                message: self.message,
                min_tau: self.min_tau,
            },
        };
        (self.status, axum::Json(body)).into_response()
    }
}

type HttpResult<T> = Result<T, HttpError>;

/// A JSON body read under the size limit and parsed strictly: any syntax error, wrong type or
/// unknown field is a 400, a body over the limit a 413, both in the JSON error shape (axum's
/// own `Json` answers 422 and plain text).
#[derive(Debug)]
pub struct JsonBody<T>(pub T);

impl<T: DeserializeOwned> FromRequest<AppState> for JsonBody<T> {
    type Rejection = HttpError;

    async fn from_request(req: Request, state: &AppState) -> Result<Self, HttpError> {
        let limit = state.body_limit;
        let too_large = || {
            HttpError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                "payload_too_large",
                format!("request body is larger than {limit} bytes"),
            )
        };
        if let Some(len) = req
            .headers()
            .get(header::CONTENT_LENGTH)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse::<u64>().ok())
            && len > limit as u64
        {
            return Err(too_large());
        }
        let bytes = axum::body::to_bytes(req.into_body(), limit)
            .await
            .map_err(|_| too_large())?;
        parse_json(&bytes).map(JsonBody)
    }
}

fn parse_json<T: DeserializeOwned>(bytes: &Bytes) -> HttpResult<T> {
    serde_json::from_slice(bytes).map_err(|e| {
        let code = if e.is_syntax() || e.is_eof() {
            "invalid_json"
        } else {
            "invalid_request"
        };
        HttpError::new(
            StatusCode::BAD_REQUEST,
            code,
            format!("invalid request body: {e}"),
        )
    })
}

fn created<T: Serialize>(v: T) -> Response {
    (StatusCode::CREATED, axum::Json(v)).into_response()
}

/// Every route, as `(method, path)`: the router and the OpenAPI document are both checked
/// against this list by the tests.
pub const ROUTES: &[(&str, &str)] = &[
    ("get", "/v1/health"),
    ("post", "/v1/demonstrations"),
    ("get", "/v1/demonstrations"),
    ("get", "/v1/demonstrations/{id}"),
    ("post", "/v1/recordings"),
    ("post", "/v1/recordings/{id}/stop"),
    ("post", "/v1/skills"),
    ("get", "/v1/skills"),
    ("get", "/v1/skills/{name}"),
    ("delete", "/v1/skills/{name}"),
    ("get", "/v1/skills/{name}/plot.svg"),
    ("post", "/v1/skills/{name}/executions"),
    ("get", "/v1/executions/{id}"),
    ("get", "/v1/executions/{id}/events"),
    ("post", "/v1/executions/{id}/cancel"),
    ("get", "/v1/arms"),
    ("get", "/v1/arms/events"),
    ("post", "/v1/teleop/{arm}/resume"),
    ("get", "/openapi.json"),
];

/// The router (no socket): every route of [`ROUTES`], auth, JSON fallbacks, and the request
/// bounds: a timeout (408) and a concurrency limit shared by every route (503 at once when
/// full, rather than a queue that grows).
pub fn app(state: AppState) -> Router {
    let bounds = tower::ServiceBuilder::new()
        .layer(axum::error_handling::HandleErrorLayer::new(bound_error))
        .load_shed()
        .layer(tower::limit::GlobalConcurrencyLimitLayer::new(
            state.max_concurrent_requests,
        ))
        .timeout(state.request_timeout);
    Router::new()
        .route("/v1/health", get(health))
        .route(
            "/v1/demonstrations",
            post(create_demonstration).get(list_demonstrations),
        )
        .route("/v1/demonstrations/{id}", get(get_demonstration))
        .route("/v1/recordings", post(start_recording))
        .route("/v1/recordings/{id}/stop", post(stop_recording))
        .route("/v1/skills", post(learn).get(list_skills))
        .route("/v1/skills/{name}", get(get_skill).delete(delete_skill))
        .route("/v1/skills/{name}/plot.svg", get(plot))
        .route("/v1/skills/{name}/executions", post(execute))
        .route("/v1/executions/{id}", get(get_execution))
        .route("/v1/executions/{id}/events", get(execution_events))
        .route("/v1/executions/{id}/cancel", post(cancel_execution))
        .route("/v1/arms", get(arms))
        .route("/v1/arms/events", get(dashboard::arm_events))
        .route("/v1/teleop/{arm}/resume", post(resume_teleop))
        .merge(dashboard::routes())
        .route("/openapi.json", get(openapi_doc))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(middleware::from_fn_with_state(state.clone(), auth))
        .layer(bounds)
        .with_state(state)
}

async fn bound_error(e: tower::BoxError) -> HttpError {
    if e.is::<tower::timeout::error::Elapsed>() {
        HttpError::new(
            StatusCode::REQUEST_TIMEOUT,
            "timeout",
            "the request took longer than the gateway's request timeout",
        )
    } else if e.is::<tower::load_shed::error::Overloaded>() {
        HttpError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "overloaded",
            "too many requests in progress; try again shortly",
        )
    } else {
        HttpError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            format!("request failed: {e}"),
        )
    }
}

async fn not_found() -> HttpError {
    HttpError::new(StatusCode::NOT_FOUND, "not_found", "no such route")
}

async fn method_not_allowed() -> HttpError {
    HttpError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        "method not allowed on this route",
    )
}

async fn auth(
    State(state): State<AppState>,
    headers: HeaderMap,
    req: Request,
    next: Next,
) -> Response {
    let Some(token) = &state.token else {
        return next.run(req).await;
    };
    if req.uri().path() == "/v1/health" || dashboard::is_public(req.uri().path()) {
        return next.run(req).await;
    }
    // RFC 9110: the scheme is case-insensitive, one or more spaces before the credentials.
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| {
            let (scheme, cred) = v.trim().split_once([' ', '\t'])?;
            scheme.eq_ignore_ascii_case("bearer").then_some(cred.trim())
        });
    match given {
        Some(g) if token.matches(g.as_bytes()) => next.run(req).await,
        Some(_) => HttpError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "invalid bearer token",
        )
        .into_response(),
        None => {
            let mut r = HttpError::new(
                StatusCode::UNAUTHORIZED,
                "unauthorized",
                "missing Authorization: Bearer <token>",
            )
            .into_response();
            r.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                header::HeaderValue::from_static("Bearer"),
            );
            r
        }
    }
}

#[utoipa::path(get, path = "/v1/health", tag = "health", security(()),
    summary = "Services seen (liveliness) and version; never needs a token",
    responses((status = 200, description = "health", body = Health)))]
async fn health(State(s): State<AppState>) -> Response {
    axum::Json(Health {
        status: "ok".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        services: s.services.list(),
    })
    .into_response()
}

#[utoipa::path(post, path = "/v1/demonstrations", tag = "demonstrations",
    summary = "Upload a demonstration: one file per arm", request_body = CreateDemonstration,
    responses((status = 201, description = "stored", body = DemonstrationInfo),
        (status = 400, response = openapi::ErrorResponse), (status = 413, response = openapi::ErrorResponse),
        (status = 422, response = openapi::ErrorResponse)))]
async fn create_demonstration(
    State(s): State<AppState>,
    JsonBody(body): JsonBody<CreateDemonstration>,
) -> HttpResult<Response> {
    Ok(created(s.api.create_demonstration(body).await?))
}

#[utoipa::path(get, path = "/v1/demonstrations", tag = "demonstrations",
    summary = "List demonstrations",
    responses((status = 200, description = "list", body = Demonstrations)))]
async fn list_demonstrations(State(s): State<AppState>) -> HttpResult<Response> {
    let demonstrations = s.api.list_demonstrations().await?;
    Ok(axum::Json(Demonstrations { demonstrations }).into_response())
}

#[utoipa::path(get, path = "/v1/demonstrations/{id}", tag = "demonstrations",
    summary = "One demonstration's metadata", params(("id" = String, Path)),
    responses((status = 200, description = "found", body = DemonstrationInfo),
        (status = 404, response = openapi::ErrorResponse)))]
async fn get_demonstration(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> HttpResult<Response> {
    Ok(axum::Json(s.api.demonstration(&id).await?).into_response())
}

#[utoipa::path(post, path = "/v1/recordings", tag = "recordings",
    summary = "Start recording the live set-points (or mocap poses)", request_body = StartRecording,
    responses((status = 201, description = "recording", body = RecordingInfo),
        (status = 400, response = openapi::ErrorResponse), (status = 422, response = openapi::ErrorResponse),
        (status = 503, response = openapi::ErrorResponse)))]
async fn start_recording(
    State(s): State<AppState>,
    JsonBody(body): JsonBody<StartRecording>,
) -> HttpResult<Response> {
    Ok(created(s.api.start_recording(body).await?))
}

#[utoipa::path(post, path = "/v1/recordings/{id}/stop", tag = "recordings",
    summary = "Stop a recording and store it as a demonstration", params(("id" = String, Path)),
    responses((status = 201, description = "stored", body = DemonstrationInfo),
        (status = 404, response = openapi::ErrorResponse), (status = 422, response = openapi::ErrorResponse)))]
async fn stop_recording(State(s): State<AppState>, Path(id): Path<String>) -> HttpResult<Response> {
    Ok(created(s.api.stop_recording(&id).await?))
}

#[utoipa::path(post, path = "/v1/skills", tag = "skills",
    summary = "Learn a skill (a new version under an existing name)", request_body = LearnBody,
    responses((status = 201, description = "learned", body = SkillSummary),
        (status = 400, response = openapi::ErrorResponse), (status = 404, response = openapi::ErrorResponse),
        (status = 422, response = openapi::ErrorResponse)))]
async fn learn(
    State(s): State<AppState>,
    JsonBody(body): JsonBody<LearnBody>,
) -> HttpResult<Response> {
    let req = body.to_request()?;
    Ok(created(s.api.learn(&body.name, req).await?))
}

#[utoipa::path(get, path = "/v1/skills", tag = "skills",
    summary = "Latest version of every skill",
    responses((status = 200, description = "list", body = Skills)))]
async fn list_skills(State(s): State<AppState>) -> HttpResult<Response> {
    let skills = s.api.list_skills().await?;
    Ok(axum::Json(Skills { skills }).into_response())
}

/// `?version=n`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct VersionQuery {
    version: Option<u32>,
}

fn version_query(
    q: Result<Query<VersionQuery>, axum::extract::rejection::QueryRejection>,
) -> HttpResult<Option<u32>> {
    q.map(|Query(v)| v.version).map_err(|e| {
        HttpError::new(
            StatusCode::BAD_REQUEST,
            "invalid_request",
            format!("invalid query: {}", e.body_text()),
        )
    })
}

#[utoipa::path(get, path = "/v1/skills/{name}", tag = "skills",
    summary = "A skill, latest version (?version=n)",
    params(("name" = String, Path), ("version" = Option<u32>, Query, minimum = 1, maximum = 4294967295_u32)),
    responses((status = 200, description = "found", body = SkillSummary),
        (status = 400, response = openapi::ErrorResponse), (status = 404, response = openapi::ErrorResponse)))]
async fn get_skill(
    State(s): State<AppState>,
    Path(name): Path<String>,
    q: Result<Query<VersionQuery>, axum::extract::rejection::QueryRejection>,
) -> HttpResult<Response> {
    let version = version_query(q)?;
    Ok(axum::Json(s.api.skill(&name, version).await?).into_response())
}

#[utoipa::path(delete, path = "/v1/skills/{name}", tag = "skills",
    summary = "Delete every version of a skill", params(("name" = String, Path)),
    responses((status = 200, description = "deleted", body = SkillDeleted),
        (status = 404, response = openapi::ErrorResponse), (status = 409, response = openapi::ErrorResponse)))]
async fn delete_skill(State(s): State<AppState>, Path(name): Path<String>) -> HttpResult<Response> {
    let versions = s.api.delete_skill(&name).await?;
    let versions = u64::try_from(versions).unwrap_or(u64::MAX);
    Ok(axum::Json(SkillDeleted { name, versions }).into_response())
}

#[utoipa::path(get, path = "/v1/skills/{name}/plot.svg", tag = "skills",
    summary = "Demonstration vs learned rollout per arm, SVG (?version=n)",
    params(("name" = String, Path), ("version" = Option<u32>, Query, minimum = 1, maximum = 4294967295_u32)),
    responses((status = 200, description = "plot", body = String, content_type = "image/svg+xml"),
        (status = 400, response = openapi::ErrorResponse), (status = 404, response = openapi::ErrorResponse),
        (status = 422, response = openapi::ErrorResponse)))]
async fn plot(
    State(s): State<AppState>,
    Path(name): Path<String>,
    q: Result<Query<VersionQuery>, axum::extract::rejection::QueryRejection>,
) -> HttpResult<Response> {
    let version = version_query(q)?;
    let svg = s.api.skill_plot(&name, version).await?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}

#[utoipa::path(post, path = "/v1/skills/{name}/executions", tag = "executions",
    summary = "Execute a skill on the arms", params(("name" = String, Path)),
    request_body = ExecuteBody,
    responses((status = 202, description = "started", body = Started,
            headers(("location" = String, description = "/v1/executions/{id}"))),
        (status = 400, response = openapi::ErrorResponse), (status = 404, response = openapi::ErrorResponse),
        (status = 409, response = openapi::ErrorResponse), (status = 422, response = openapi::ErrorResponse),
        (status = 503, response = openapi::ErrorResponse)))]
async fn execute(
    State(s): State<AppState>,
    Path(name): Path<String>,
    JsonBody(body): JsonBody<ExecuteBody>,
) -> HttpResult<Response> {
    // The skill's arms are needed to place a bare goal pose, and a missing skill is a 404
    // before any parsing of the options can fail on it.
    let skill = s.api.skill(&name, body.version).await?;
    let req = body.to_request(&skill.arms)?;
    let status = s.api.execute(&name, req).await?;
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, format!("/v1/executions/{}", status.id))],
        axum::Json(Started { id: status.id }),
    )
        .into_response())
}

#[utoipa::path(get, path = "/v1/executions/{id}", tag = "executions",
    summary = "An execution's state, progress and report", params(("id" = String, Path)),
    responses((status = 200, description = "status", body = ExecutionJson),
        (status = 404, response = openapi::ErrorResponse)))]
async fn get_execution(State(s): State<AppState>, Path(id): Path<String>) -> HttpResult<Response> {
    let st = s.api.execution(&id).await?;
    Ok(axum::Json(ExecutionJson::from(&st)).into_response())
}

/// Progress as Server-Sent Events: one `progress` event whenever state or progress changes,
/// then one `done` event with the final status (report included), then the stream ends.
#[utoipa::path(get, path = "/v1/executions/{id}/events", tag = "executions",
    summary = "Progress as Server-Sent Events (`progress` events, then one `done`; each an Execution as JSON)",
    params(("id" = String, Path)),
    responses((status = 200, description = "event stream", body = String, content_type = "text/event-stream"),
        (status = 404, response = openapi::ErrorResponse), (status = 503, response = openapi::ErrorResponse)))]
async fn execution_events(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> HttpResult<Response> {
    // An unknown execution is a 404 whatever the load: looked up before a permit is taken.
    let first = s.api.execution(&id).await?;
    // The permit lives in the stream: it is released when the client goes or the stream ends.
    let permit = s.sse_streams.clone().try_acquire_owned().map_err(|_| {
        HttpError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "overloaded",
            "too many event streams open; close one or poll GET /v1/executions/{id}",
        )
    })?;
    let api = s.api.clone();
    let period = s.sse_period;
    let deadline = tokio::time::Instant::now() + s.sse_lifetime;
    // (last sent, finished): the stream ends after sending a terminal status.
    let init: (
        Option<(ExecutionState, f64)>,
        Option<dqdmp_msgs::ExecutionStatus>,
        bool,
    ) = (None, Some(first), false);
    let stream = futures_util::stream::unfold(init, move |(last, pending, done)| {
        let api = api.clone();
        let id = id.clone();
        let _permit = &permit;
        async move {
            if done {
                return None;
            }
            let mut pending = pending;
            loop {
                let st = match pending.take() {
                    Some(st) => st,
                    None => {
                        if tokio::time::Instant::now() >= deadline {
                            // The longest a stream lives: the client reconnects if it still
                            // wants events.
                            return None;
                        }
                        tokio::time::sleep(period).await;
                        match api.execution(&id).await {
                            Ok(st) => st,
                            Err(e) => {
                                let ev = Event::default()
                                    .event("error")
                                    .data(serde_json::json!({"code": e.code.as_str(), "message": e.message}).to_string());
                                return Some((
                                    Ok::<_, std::convert::Infallible>(ev),
                                    (last, None, true),
                                ));
                            }
                        }
                    }
                };
                let key = (st.state, (st.progress * 1000.0).round() / 1000.0);
                let fin = st.state.is_final();
                if fin || last != Some(key) {
                    let data = serde_json::to_string(&ExecutionJson::from(&st)).unwrap_or_default();
                    let ev = Event::default()
                        .event(if fin { "done" } else { "progress" })
                        .data(data);
                    return Some((Ok(ev), (Some(key), None, fin)));
                }
            }
        }
    });
    Ok(Sse::new(stream)
        .keep_alive(KeepAlive::default())
        .into_response())
}

#[utoipa::path(post, path = "/v1/executions/{id}/cancel", tag = "executions",
    summary = "Cancel an execution (the arms stop smoothly)", params(("id" = String, Path)),
    responses((status = 200, description = "status", body = ExecutionJson),
        (status = 404, response = openapi::ErrorResponse)))]
async fn cancel_execution(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> HttpResult<Response> {
    let st = s.api.cancel_execution(&id).await?;
    Ok(axum::Json(ExecutionJson::from(&st)).into_response())
}

#[utoipa::path(get, path = "/v1/arms", tag = "arms", summary = "Both arms' latest state",
    responses((status = 200, description = "arms", body = Arms)))]
async fn arms(State(s): State<AppState>) -> HttpResult<Response> {
    let arms = s.api.arms().await?.iter().map(Into::into).collect();
    Ok(axum::Json(Arms { arms }).into_response())
}

/// The operator's resume of an arm's teleoperation (the filter's `<root>/teleop/<arm>/resume`).
#[utoipa::path(post, path = "/v1/teleop/{arm}/resume", tag = "teleop",
    summary = "Resume teleoperation of an arm after it stopped, re-anchored at the arm's measured pose",
    description = "After an arm stopped (its watchdog after a stall, a latched error, a lost lease) the filter sends it no command until this resume. It waits for the arm to rest, takes its lease and anchors teleoperation at the arm's measured pose. 409 arm_error while an error is latched (reset the arm first), arm_leased while another client holds it, arm_not_ready while it does not come to rest; 404 for an arm the system does not have; 503 when no filter drives the arm.",
    params(("arm" = String, Path)),
    responses((status = 200, description = "teleoperation runs from the arm's pose", body = TeleopResumedJson),
        (status = 404, response = openapi::ErrorResponse), (status = 409, response = openapi::ErrorResponse),
        (status = 503, response = openapi::ErrorResponse)))]
async fn resume_teleop(State(s): State<AppState>, Path(arm): Path<String>) -> HttpResult<Response> {
    if dqdmp_msgs::validate_name(&arm).is_err() {
        return Err(HttpError::new(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("no arm {arm:?}"),
        ));
    }
    let r = match s.api.resume_teleop(&arm, "gateway").await {
        Ok(r) => r,
        // No filter answered: an arm the system does not have is a 404, not a missing filter.
        Err(e) if e.code == ErrorCode::Unavailable => {
            let known = s.api.arms().await?;
            if !known.iter().any(|a| a.arm == arm) {
                return Err(HttpError::new(
                    StatusCode::NOT_FOUND,
                    "not_found",
                    format!("no arm {arm:?}"),
                ));
            }
            return Err(e.into());
        }
        Err(e) => return Err(e.into()),
    };
    Ok(axum::Json(TeleopResumedJson::from(&r)).into_response())
}

#[utoipa::path(get, path = "/openapi.json", tag = "meta", summary = "This document",
    responses((status = 200, description = "OpenAPI 3.1", body = serde_json::Value)))]
async fn openapi_doc() -> Response {
    axum::Json(openapi::document()).into_response()
}

/// Keeps `services` up to date from the liveliness tokens under `keys`' root.
pub async fn watch_services(
    session: &zenoh::Session,
    keys: &Keys,
    services: ServicesSeen,
) -> Result<zenoh::pubsub::Subscriber<()>, String> {
    let k = keys.clone();
    session
        .liveliness()
        .declare_subscriber(keys.health_any().map_err(|e| e.to_string())?)
        .history(true)
        .callback(move |sample| {
            if let Some(dqdmp_msgs::Key::Health { service, instance }) =
                k.parse(sample.key_expr().as_str())
            {
                let s = ServiceSeen { service, instance };
                match sample.kind() {
                    zenoh::sample::SampleKind::Put => services.up(s),
                    zenoh::sample::SampleKind::Delete => services.down(&s),
                }
            }
        })
        .await
        .map_err(|e| e.to_string())
}

/// The gateway service: binds `cfg.http_addr` and serves [`app`] until `ctx.shutdown`,
/// reaching the skills service over `ctx.session` with [`ZenohSkills`] (each query bounded by
/// the request timeout); the same session feeds the services-seen list of `/v1/health`.
pub async fn run(cfg: GatewayConfig, ctx: ServiceContext) -> Result<(), GatewayError> {
    let listener = tokio::net::TcpListener::bind(cfg.http_addr)
        .await
        .map_err(|source| GatewayError::Bind {
            addr: cfg.http_addr,
            source,
        })?;
    serve(listener, cfg, ctx).await
}

/// As [`run`] on an already bound listener (tests bind port 0).
pub async fn serve(
    listener: tokio::net::TcpListener,
    cfg: GatewayConfig,
    ctx: ServiceContext,
) -> Result<(), GatewayError> {
    let api = Arc::new(ZenohSkills::new(
        ctx.session.clone(),
        ctx.keys.clone(),
        secs(cfg.request_timeout_s, DEFAULT_REQUEST_TIMEOUT_S),
    ));
    let state = AppState::new(api, &cfg);
    let _watch = watch_services(&ctx.session, &ctx.keys, state.services.clone())
        .await
        .map_err(GatewayError::Zenoh)?;
    let addr = listener.local_addr().map_err(|source| GatewayError::Bind {
        addr: cfg.http_addr,
        source,
    })?;
    if !addr.ip().is_loopback() && cfg.token.is_none() {
        tracing::warn!(%addr, "gateway listens beyond loopback without a token");
    }
    tracing::info!(%addr, auth = cfg.token.is_some(), "gateway listening");
    let router = app(state);
    let shutdown = ctx.shutdown.clone();
    axum::serve(listener, router)
        .with_graceful_shutdown(async move { shutdown.cancelled().await })
        .await
        .map_err(|source| GatewayError::Serve { source })
}

/// Why the gateway stopped.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GatewayError {
    /// The address could not be bound.
    #[error("cannot bind {addr}: {source}")]
    Bind {
        /// Address.
        addr: SocketAddr,
        /// OS error.
        source: std::io::Error,
    },
    /// Serving failed.
    #[error("http server: {source}")]
    Serve {
        /// OS error.
        source: std::io::Error,
    },
    /// Zenoh liveliness could not be watched.
    #[error("zenoh: {0}")]
    Zenoh(String),
}
