//! The OpenAPI document against the router: every documented (route, status) is produced by
//! a real request to the router (the skills service on a temporary SQLite database and the
//! simulated dual arm, no socket), and the JSON answered validates against the response
//! schema the document gives for it (`$ref`s resolved into its components). A status the
//! router answers that the document does not list fails too. The few answers this in-process
//! router cannot give (they need a live Zenoh recording source or an unreachable arm) are
//! named, and a value of the type their handler serializes is validated instead.

#![allow(clippy::unwrap_used)]

use axum::body::Body;
use axum::http::{Request, header};
use dqdmp_gateway::{AppState, GatewayConfig, ROUTES, TokenDigest, app, openapi};
use dqdmp_panda::DualArmConfig;
use dqdmp_skills::arms::{ArmLink, SimArms};
use dqdmp_skills::synthetic::Foam;
use dqdmp_skills::{LocalSkills, Skills, SkillsConfig};
use serde_json::{Value, json};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::time::Duration;
use tower::ServiceExt;

/// The response schema of `method path status` in `doc`, with response `$ref`s followed;
/// `None` when the answer is not JSON (SVG, event stream).
fn response_schema(doc: &Value, method: &str, path: &str, status: u16) -> Option<Value> {
    let mut r = &doc["paths"][path][method]["responses"][status.to_string()];
    assert!(r.is_object(), "{method} {path} {status} is not documented");
    if let Some(target) = r["$ref"].as_str() {
        r = doc.pointer(target.trim_start_matches('#')).unwrap();
    }
    r["content"]["application/json"]["schema"]
        .is_object()
        .then(|| r["content"]["application/json"]["schema"].clone())
}

/// Validates `value` against `schema`, resolving `#/components/...` in `doc`.
fn validate(doc: &Value, schema: &Value, value: &Value, what: &str) {
    let root = json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "components": doc["components"],
        "allOf": [schema],
    });
    let v = jsonschema::validator_for(&root).unwrap_or_else(|e| panic!("{what}: schema: {e}"));
    let errors: Vec<String> = v
        .iter_errors(value)
        .map(|e| format!("{} at {}", e, e.instance_path()))
        .collect();
    assert!(
        errors.is_empty(),
        "{what}: {value} does not match {schema}: {errors:?}"
    );
}

struct Fixture {
    _dir: tempfile::TempDir,
    state: AppState,
    link: Arc<SimArms>,
    doc: Value,
    /// (method, documented path, status) seen.
    seen: BTreeSet<(String, String, u16)>,
}

impl Fixture {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let link = Arc::new(SimArms::new(DualArmConfig::default(), true).unwrap());
        let cfg = SkillsConfig {
            data_dir: dir.path().to_owned(),
            ..SkillsConfig::default()
        };
        let skills = Skills::open(cfg, link.clone(), None).unwrap();
        let gw = GatewayConfig {
            body_limit: 1 << 20,
            max_sse_streams: 1,
            ..GatewayConfig::default()
        };
        let mut state = AppState::new(Arc::new(LocalSkills(skills)), &gw);
        state.sse_period = Duration::from_millis(20);
        Self {
            _dir: dir,
            state,
            link,
            doc: openapi::document(),
            seen: BTreeSet::new(),
        }
    }

    async fn send(
        &self,
        method: &str,
        uri: &str,
        body: Option<Vec<u8>>,
    ) -> axum::response::Response {
        let req = Request::builder().method(method).uri(uri);
        let req = match body {
            Some(b) => req
                .header(header::CONTENT_TYPE, "application/json")
                .body(Body::from(b)),
            None => req.body(Body::empty()),
        }
        .unwrap();
        tokio::time::timeout(
            Duration::from_secs(30),
            app(self.state.clone()).oneshot(req),
        )
        .await
        .expect("answered in time")
        .unwrap()
    }

    /// One request to `uri` (a concrete `path`): its status must be `want`, and its JSON must
    /// match the documented schema for that status.
    async fn check(
        &mut self,
        method: &str,
        path: &str,
        uri: &str,
        body: Option<Vec<u8>>,
        want: u16,
    ) -> Value {
        let resp = self.send(method, uri, body).await;
        let status = resp.status().as_u16();
        let ctype = resp
            .headers()
            .get(header::CONTENT_TYPE)
            .map(|v| v.to_str().unwrap().to_owned())
            .unwrap_or_default();
        let bytes = tokio::time::timeout(
            Duration::from_secs(30),
            axum::body::to_bytes(resp.into_body(), usize::MAX),
        )
        .await
        .expect("body in time")
        .unwrap();
        let what = format!("{method} {uri} -> {status}");
        assert_eq!(status, want, "{what}: {}", String::from_utf8_lossy(&bytes));
        self.seen
            .insert((method.to_lowercase(), path.to_owned(), status));
        match response_schema(&self.doc, &method.to_lowercase(), path, status) {
            Some(schema) => {
                assert!(ctype.starts_with("application/json"), "{what}: {ctype}");
                let v: Value = serde_json::from_slice(&bytes).unwrap();
                validate(&self.doc, &schema, &v, &what);
                v
            }
            None => {
                let documented = self.doc["paths"][path][method.to_lowercase()]["responses"]
                    [status.to_string()]["content"]
                    .as_object()
                    .unwrap()
                    .keys()
                    .next()
                    .unwrap()
                    .clone();
                assert!(
                    ctype.starts_with(&documented),
                    "{what}: {ctype} vs {documented}"
                );
                Value::String(String::from_utf8(bytes.to_vec()).unwrap())
            }
        }
    }

    /// Validates a value of the type a handler serializes for an answer the in-process router
    /// cannot give.
    fn check_value(&mut self, method: &str, path: &str, status: u16, value: Value) {
        let schema = response_schema(&self.doc, method, path, status).unwrap();
        validate(
            &self.doc,
            &schema,
            &value,
            &format!("{method} {path} {status} (value)"),
        );
        self.seen
            .insert((method.to_owned(), path.to_owned(), status));
    }
}

fn csv(samples: &[dqdmp_dmp::io::Sample]) -> String {
    let mut buf = Vec::new();
    dqdmp_dmp::io::write_csv(&mut buf, samples).unwrap();
    String::from_utf8(buf).unwrap()
}

/// A 3 s foam demonstration starting exactly where the simulated arms are.
fn foam_at_arms(link: &SimArms) -> Value {
    let l = link.latest("left").unwrap().0.pose;
    let r = link.latest("right").unwrap().0.pose;
    let foam = Foam {
        centre: 0.5 * (l.translation() + r.translation()),
        width: (l.translation() - r.translation()).norm(),
        duration: 3.0,
        ..Foam::default()
    };
    let (left, right) = foam.sample(100.0, 0.0, 0.0, 1);
    json!({"name": "foam", "arms": {"left": {"format": "csv", "data": csv(&left)}, "right": {"format": "csv", "data": csv(&right)}}})
}

fn body(v: Value) -> Option<Vec<u8>> {
    Some(v.to_string().into_bytes())
}

async fn wait_final(f: &mut Fixture, id: &str) -> Value {
    let uri = format!("/v1/executions/{id}");
    for _ in 0..3000 {
        let v = f.check("GET", "/v1/executions/{id}", &uri, None, 200).await;
        if !["pending", "running"].contains(&v["state"].as_str().unwrap()) {
            return v;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("execution {id} did not finish");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_documented_response_validates_what_the_router_answers() {
    let mut f = Fixture::new();
    let one = "1.0 0 0 0 0 0 0 1\n";

    f.check("GET", "/v1/health", "/v1/health", None, 200).await;
    let arms = f.check("GET", "/v1/arms", "/v1/arms", None, 200).await;
    // The arm state carries every field of the wire state that HTTP serves.
    let st = &arms["arms"][0]["state"];
    for k in ["refused_commands", "time_ns", "status", "pose", "q"] {
        assert!(!st[k].is_null(), "{k} missing: {st}");
    }
    let doc = f
        .check("GET", "/openapi.json", "/openapi.json", None, 200)
        .await;
    assert_eq!(doc, f.doc);

    // Demonstrations.
    let p = "/v1/demonstrations";
    let d = f
        .check("POST", p, p, body(foam_at_arms(&f.link)), 201)
        .await;
    let demo = d["id"].as_str().unwrap().to_owned();
    f.check("POST", p, p, Some(b"{not json".to_vec()), 400)
        .await;
    let big =
        json!({"name": "x", "arms": {"right": {"format": "tum", "data": "1".repeat(2 << 20)}}});
    f.check("POST", p, p, body(big), 413).await;
    let single = json!({"name": "x", "arms": {"right": {"format": "tum", "data": one}}});
    f.check("POST", p, p, body(single), 422).await;
    f.check("GET", p, p, None, 200).await;
    let p = "/v1/demonstrations/{id}";
    f.check("GET", p, &format!("/v1/demonstrations/{demo}"), None, 200)
        .await;
    f.check("GET", p, "/v1/demonstrations/demo-999", None, 404)
        .await;

    // Recordings: the in-process service has no Zenoh source.
    let p = "/v1/recordings";
    f.check("POST", p, p, body(json!({"name": "r"})), 503).await;
    f.check(
        "POST",
        p,
        p,
        body(json!({"name": "r", "colour": "red"})),
        400,
    )
    .await;
    let p = "/v1/recordings/{id}/stop";
    f.check("POST", p, "/v1/recordings/rec-9/stop", None, 404)
        .await;

    // Skills.
    let p = "/v1/skills";
    let learn =
        json!({"name": "foam", "demonstration": demo, "basis": 30, "k": 25.0, "alpha_s": 0.1});
    let skill = f.check("POST", p, p, body(learn), 201).await;
    assert_eq!(skill["method"], "coupled");
    f.check("POST", p, p, body(json!({"name": "foam"})), 400)
        .await;
    f.check(
        "POST",
        p,
        p,
        body(json!({"name": "foam", "demonstration": "demo-999"})),
        404,
    )
    .await;
    f.check(
        "POST",
        p,
        p,
        body(json!({"name": "foam", "demonstration": demo, "k": 1e9})),
        422,
    )
    .await;
    f.check("GET", p, p, None, 200).await;
    let p = "/v1/skills/{name}";
    f.check("GET", p, "/v1/skills/foam?version=1", None, 200)
        .await;
    f.check("GET", p, "/v1/skills/foam?version=x", None, 400)
        .await;
    f.check("GET", p, "/v1/skills/nope", None, 404).await;
    let p = "/v1/skills/{name}/plot.svg";
    let svg = f
        .check("GET", p, "/v1/skills/foam/plot.svg", None, 200)
        .await;
    assert!(svg.as_str().unwrap().contains("<svg"), "{svg}");
    f.check("GET", p, "/v1/skills/foam/plot.svg?version=x", None, 400)
        .await;
    f.check("GET", p, "/v1/skills/nope/plot.svg", None, 404)
        .await;

    // Executions.
    let p = "/v1/skills/{name}/executions";
    let run = "/v1/skills/foam/executions";
    f.check("POST", p, run, body(json!({"speed": 1})), 400)
        .await;
    f.check(
        "POST",
        p,
        "/v1/skills/nope/executions",
        body(json!({})),
        404,
    )
    .await;
    f.check("POST", p, run, body(json!({"tau": 0.05})), 422)
        .await;
    // Closed-loop options: a negative gain or an unknown option is refused before planning.
    let bad = f
        .check(
            "POST",
            p,
            run,
            body(json!({"feedback": {"phase_stop": -1.0}})),
            400,
        )
        .await;
    let msg = bad["error"]["message"].as_str().unwrap();
    assert!(msg.contains("feedback.phase_stop"), "{bad}");
    f.check(
        "POST",
        p,
        run,
        body(json!({"feedback": {"gain": 1.0}})),
        400,
    )
    .await;
    let e = f
        .check("POST", p, run, body(json!({"tau": "auto"})), 202)
        .await;
    let id = e["id"].as_str().unwrap().to_owned();
    f.check("POST", p, run, body(json!({"tau": "auto"})), 409)
        .await;
    f.check("DELETE", "/v1/skills/{name}", "/v1/skills/foam", None, 409)
        .await;
    let p = "/v1/executions/{id}";
    f.check("GET", p, &format!("/v1/executions/{id}"), None, 200)
        .await;
    f.check("GET", p, "/v1/executions/nope", None, 404).await;

    // The event streams: the arms' one event and the end, a count that is no number, an
    // unknown execution (while the permit is free: with it held any stream is a 503); then the
    // one permit held by an open execution stream, and a second stream of either kind refused.
    // Each event's data is an Execution.
    let p = "/v1/executions/{id}/events";
    let events = format!("/v1/executions/{id}/events");
    let arms = "/v1/arms/events";
    let one = f
        .check("GET", arms, "/v1/arms/events?count=1", None, 200)
        .await;
    assert!(
        one.as_str().is_some_and(|t| t.contains("event: arms")),
        "{one}"
    );
    f.check("GET", arms, "/v1/arms/events?count=x", None, 400)
        .await;
    f.check("GET", arms, "/v1/arms/events?count=0", None, 400)
        .await;
    f.check("GET", p, "/v1/executions/nope/events", None, 404)
        .await;
    let open = f.send("GET", &events, None).await;
    assert_eq!(open.status().as_u16(), 200);
    f.check("GET", p, &events, None, 503).await;
    f.check("GET", arms, arms, None, 503).await;
    let cancel = format!("/v1/executions/{id}/cancel");
    f.check("POST", "/v1/executions/{id}/cancel", &cancel, None, 200)
        .await;
    let stream = tokio::time::timeout(
        Duration::from_secs(60),
        axum::body::to_bytes(open.into_body(), usize::MAX),
    )
    .await
    .expect("the stream ends after the final state")
    .unwrap();
    let stream = String::from_utf8(stream.to_vec()).unwrap();
    let execution = json!({"$ref": "#/components/schemas/Execution"});
    let mut data = 0;
    for line in stream.lines() {
        if let Some(d) = line.strip_prefix("data: ") {
            let v: Value = serde_json::from_str(d).unwrap();
            validate(&f.doc, &execution, &v, "event data");
            data += 1;
        }
    }
    assert!(data >= 1 && stream.contains("event: done"), "{stream}");
    f.seen.insert(("get".into(), p.into(), 200));
    // With that stream closed, the arms' stream is served: one event of both arms.
    let resp = f.send("GET", "/v1/arms/events?count=1", None).await;
    assert_eq!(resp.status().as_u16(), 200);
    let body = tokio::time::timeout(
        Duration::from_secs(30),
        axum::body::to_bytes(resp.into_body(), usize::MAX),
    )
    .await
    .expect("one arms event in time")
    .unwrap();
    let body = String::from_utf8(body.to_vec()).unwrap();
    assert!(body.contains("event: arms"), "{body}");
    f.seen.insert(("get".into(), arms.into(), 200));
    f.check(
        "POST",
        "/v1/executions/{id}/cancel",
        "/v1/executions/nope/cancel",
        None,
        404,
    )
    .await;
    let done = wait_final(&mut f, &id).await;
    assert_eq!(done["state"], "cancelled", "{done}");
    let p = "/v1/skills/{name}";
    f.check("DELETE", p, "/v1/skills/foam", None, 200).await;
    f.check("DELETE", p, "/v1/skills/foam", None, 404).await;

    // Not given by this router: a recording (and its limit) needs a live Zenoh source; a
    // stopped recording that cannot be learned from, a plot of an unreadable skill and an
    // unreachable arm service need a failing store or transport.
    let error = |code: &str| json!({"error": {"code": code, "message": "m"}});
    let recording = serde_json::to_value(dqdmp_msgs::RecordingInfo {
        id: "rec-1".into(),
        name: "r".into(),
        state: "recording".into(),
        source: dqdmp_msgs::RecordingSource::Setpoint,
        samples: BTreeMap::from([("left".to_owned(), 3)]),
    })
    .unwrap();
    f.check_value("post", "/v1/recordings", 201, recording);
    f.check_value("post", "/v1/recordings", 422, error("limit_exceeded"));
    f.check_value("post", "/v1/recordings/{id}/stop", 201, d.clone());
    f.check_value(
        "post",
        "/v1/recordings/{id}/stop",
        422,
        error("invalid_demonstration"),
    );
    f.check_value(
        "get",
        "/v1/skills/{name}/plot.svg",
        422,
        error("invalid_demonstration"),
    );
    f.check_value(
        "post",
        "/v1/skills/{name}/executions",
        503,
        error("unavailable"),
    );

    // Teleoperation resume: this router has no filter to ask (503); a name that cannot be an
    // arm is no arm (404). The filter's answers are validated as values.
    let p = "/v1/teleop/{arm}/resume";
    let e = f
        .check("POST", p, "/v1/teleop/right/resume", None, 503)
        .await;
    assert_eq!(e["error"]["code"], "unavailable", "{e}");
    f.check("POST", p, "/v1/teleop/%40x/resume", None, 404)
        .await;
    // A name the system has no arm of: no filter answers, and the arms say why.
    let e = f
        .check("POST", p, "/v1/teleop/nope/resume", None, 404)
        .await;
    assert_eq!(e["error"]["code"], "not_found", "{e}");
    let resumed = serde_json::to_value(dqdmp_gateway::json::TeleopResumedJson::from(
        &dqdmp_msgs::TeleopResumed {
            arm: "right".into(),
            owner: "teleop/robot1".into(),
            was_paused: true,
            pose: dqdmp_dq::Udq::from_translation(&dqdmp_dq::nalgebra::Vector3::new(0.3, 0.0, 0.4)),
            state_sequence: 12,
            setpoint_sequence: Some(9000),
        },
    ))
    .unwrap();
    f.check_value("post", p, 200, resumed);
    f.check_value("post", p, 409, error("arm_error"));

    // The layers in front of every handler. The token: every route but the public ones
    // answers 401 without it, before reading a body.
    f.state.token = Some(TokenDigest::of("t"));
    for (method, path) in ROUTES {
        let op = &f.doc["paths"][*path][*method];
        let public = op["security"]
            .as_array()
            .is_some_and(|s| s.contains(&json!({})));
        if public {
            continue;
        }
        let uri = path
            .replace("{id}", "x")
            .replace("{name}", "x")
            .replace("{arm}", "x");
        let e = f.check(&method.to_uppercase(), path, &uri, None, 401).await;
        assert_eq!(e["error"]["code"], "unauthorized", "{method} {path}: {e}");
    }
    f.state.token = None;
    // The body limit, on every route that takes a body.
    for (method, path) in ROUTES {
        if f.doc["paths"][*path][*method]["requestBody"].is_object() {
            let uri = path.replace("{name}", "x");
            let big = json!({"name": "1".repeat(2 << 20)});
            f.check(
                &method.to_uppercase(),
                path,
                &uri,
                Some(big.to_string().into_bytes()),
                413,
            )
            .await;
        }
    }
    // The request timeout and the concurrency limit, on every route: a router that times out
    // or sheds load on purpose would test tower, so their answers are validated as values.
    for (method, path) in ROUTES {
        f.check_value(method, path, 408, error("timeout"));
        f.check_value(method, path, 503, error("overloaded"));
    }

    // Every documented (route, status) was checked, and every route is documented.
    let mut documented = BTreeSet::new();
    for (path, ops) in f.doc["paths"].as_object().unwrap() {
        for (method, op) in ops.as_object().unwrap() {
            for status in op["responses"].as_object().unwrap().keys() {
                documented.insert((method.clone(), path.clone(), status.parse::<u16>().unwrap()));
            }
        }
    }
    let missing: Vec<_> = documented.difference(&f.seen).collect();
    assert!(
        missing.is_empty(),
        "documented but not checked: {missing:?}"
    );
    let routes: BTreeSet<(String, String)> = ROUTES
        .iter()
        .map(|(m, p)| (m.to_string(), p.to_string()))
        .collect();
    let doc_routes: BTreeSet<(String, String)> = documented
        .iter()
        .map(|(m, p, _)| (m.clone(), p.clone()))
        .collect();
    assert_eq!(routes, doc_routes);
}

#[test]
fn the_error_schema_names_every_code_and_the_limits_are_the_constants() {
    let doc = openapi::document();
    let codes = &doc["components"]["schemas"]["ErrorCodeJson"]["enum"];
    for c in [
        "invalid_json",
        "invalid_request",
        "not_found",
        "payload_too_large",
        "unauthorized",
        "method_not_allowed",
        "timeout",
        "overloaded",
        "arm_error",
        "arm_not_ready",
        "internal",
    ] {
        assert!(
            codes.as_array().unwrap().contains(&json!(c)),
            "{c}: {codes}"
        );
    }
    let learn = &doc["components"]["schemas"]["Learn"]["properties"];
    assert_eq!(
        learn["basis"]["maximum"],
        json!(dqdmp_skills::limits::MAX_BASIS)
    );
    assert_eq!(
        learn["k"]["minimum"],
        json!(dqdmp_skills::limits::K_RANGE.0)
    );
    // The arm state documents the wire state's fields that HTTP serves.
    let arm = &doc["components"]["schemas"]["ArmState"]["properties"];
    for k in ["refused_commands", "time_ns", "stream_sequence", "stream"] {
        assert!(arm[k].is_object(), "{k}: {arm}");
    }
}

/// The schema of `component.property` in the served document, ready to validate.
fn property_validator(doc: &Value, component: &str, property: &str) -> jsonschema::Validator {
    let schema = &doc["components"]["schemas"][component]["properties"][property];
    assert!(schema.is_object(), "{component}.{property}: {schema}");
    jsonschema::validator_for(&json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "components": doc["components"],
        "allOf": [schema],
    }))
    .unwrap()
}

#[test]
fn the_documented_name_rules_are_the_checks() {
    let doc = openapi::document();
    // A name (skill, arm, body): every ASCII character alone, and the longest.
    let learn = property_validator(&doc, "Learn", "name");
    let mut names: Vec<String> = (0u8..128).map(|b| char::from(b).to_string()).collect();
    names.extend(["", "é", "left", "a.b-c_9"].map(String::from));
    names.push("a".repeat(dqdmp_msgs::MAX_NAME_LEN));
    names.push("a".repeat(dqdmp_msgs::MAX_NAME_LEN + 1));
    for n in &names {
        let code = dqdmp_msgs::validate_name(n).is_ok();
        assert_eq!(learn.is_valid(&json!(n)), code, "name {n:?}");
    }
    assert!(
        names
            .iter()
            .filter(|n| dqdmp_msgs::validate_name(n).is_ok())
            .count()
            >= 60
    );
    // A demonstration name: free text, not only blanks, counted in characters.
    for (component, property) in [("CreateDemonstration", "name"), ("StartRecording", "name")] {
        let v = property_validator(&doc, component, property);
        let mut texts: Vec<String> = (0u8..128).map(|b| char::from(b).to_string()).collect();
        texts.extend(["", " \t\n\r", "\u{a0}", "Foam demo 1", " x "].map(String::from));
        texts.push("é".repeat(dqdmp_msgs::MAX_DEMO_NAME_CHARS));
        texts.push("é".repeat(dqdmp_msgs::MAX_DEMO_NAME_CHARS + 1));
        for t in &texts {
            let code = dqdmp_msgs::validate_demo_name(t).is_ok();
            assert_eq!(v.is_valid(&json!(t)), code, "{component}.{property} {t:?}");
        }
    }
    // The arms of an upload or a recording.
    let arms = property_validator(&doc, "StartRecording", "arms");
    for list in [
        json!([]),
        json!(["left"]),
        json!(["left", "right"]),
        json!(["left", "left"]),
        json!(["left", "right", "third"]),
        json!(["a b"]),
    ] {
        let names: Vec<&str> = list
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        let code = dqdmp_msgs::validate_demo_arms(names.into_iter()).is_ok();
        assert_eq!(arms.is_valid(&list), code, "arms {list}");
    }
    let formats = &doc["components"]["schemas"]["ArmFile"]["properties"]["format"]["enum"];
    assert_eq!(formats, &json!(dqdmp_msgs::ArmFile::FORMATS));
}
