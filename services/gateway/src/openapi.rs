//! The OpenAPI 3.1 document served at `/openapi.json`, written by hand next to the routes
//! (a test checks that it lists exactly [`crate::ROUTES`]).

use dqdmp_skills::{limits, plan};
use serde_json::{Value, json};

fn err_ref() -> Value {
    json!({"$ref": "#/components/responses/Error"})
}

fn ok(desc: &str, schema: Value) -> Value {
    json!({"description": desc, "content": {"application/json": {"schema": schema}}})
}

fn op(summary: &str, params: &[&str], body: Option<Value>, responses: Value) -> Value {
    let mut o = json!({"summary": summary, "responses": responses});
    let mut ps: Vec<Value> = params
        .iter()
        .map(|p| json!({"name": p, "in": "path", "required": true, "schema": {"type": "string"}}))
        .collect();
    if summary.contains("(?version=n)") {
        ps.push(json!({"name": "version", "in": "query", "required": false, "schema": {"type": "integer", "minimum": 1}}));
    }
    if !ps.is_empty() {
        o["parameters"] = Value::Array(ps);
    }
    if let Some(b) = body {
        o["requestBody"] =
            json!({"required": true, "content": {"application/json": {"schema": b}}});
    }
    o
}

fn sref(name: &str) -> Value {
    json!({"$ref": format!("#/components/schemas/{name}")})
}

/// The document.
pub fn document() -> Value {
    let e = err_ref();
    let mut arm_events = op(
        "Both arms' latest state as Server-Sent Events: one `arms` event (the body of GET /v1/arms) at 20 Hz while a state changes, \
        an `error` event and the end when the skills service stops answering (the dashboard draws from it)",
        &[],
        None,
        json!({"200": {"description": "event stream", "content": {"text/event-stream": {"schema": {"type": "string"}}}}, "400": e, "503": e}),
    );
    arm_events["parameters"] = json!([{"name": "count", "in": "query", "required": false,
        "description": "end the stream after this many events", "schema": {"type": "integer", "minimum": 1}}]);
    let paths = json!({
        "/v1/health": {"get": op("Services seen (liveliness) and version; never needs a token", &[], None,
            json!({"200": ok("health", sref("Health"))}))},
        "/v1/demonstrations": {
            "post": op("Upload a demonstration: one file per arm", &[], Some(sref("CreateDemonstration")),
                json!({"201": ok("stored", sref("Demonstration")), "400": e, "413": e, "422": e})),
            "get": op("List demonstrations", &[], None,
                json!({"200": ok("list", json!({"type": "object", "properties": {"demonstrations": {"type": "array", "items": sref("Demonstration")}}}))}))
        },
        "/v1/demonstrations/{id}": {"get": op("One demonstration's metadata", &["id"], None,
            json!({"200": ok("found", sref("Demonstration")), "404": e}))},
        "/v1/recordings": {"post": op("Start recording the live set-points (or mocap poses)", &[], Some(sref("StartRecording")),
            json!({"201": ok("recording", sref("Recording")), "400": e, "422": e, "503": e}))},
        "/v1/recordings/{id}/stop": {"post": op("Stop a recording and store it as a demonstration", &["id"], None,
            json!({"201": ok("stored", sref("Demonstration")), "404": e, "422": e}))},
        "/v1/skills": {
            "post": op("Learn a skill (a new version under an existing name)", &[], Some(sref("Learn")),
                json!({"201": ok("learned", sref("Skill")), "400": e, "404": e, "422": e})),
            "get": op("Latest version of every skill", &[], None,
                json!({"200": ok("list", json!({"type": "object", "properties": {"skills": {"type": "array", "items": sref("Skill")}}}))}))
        },
        "/v1/skills/{name}": {
            "get": op("A skill, latest version (?version=n)", &["name"], None,
                json!({"200": ok("found", sref("Skill")), "404": e})),
            "delete": op("Delete every version of a skill", &["name"], None,
                json!({"200": ok("deleted", json!({"type": "object", "properties": {"deleted": {"type": "string"}, "versions": {"type": "integer"}}})), "404": e}))
        },
        "/v1/skills/{name}/plot.svg": {"get": op("Demonstration vs learned rollout per arm, SVG (?version=n)", &["name"], None,
            json!({"200": {"description": "plot", "content": {"image/svg+xml": {"schema": {"type": "string"}}}}, "404": e, "422": e}))},
        "/v1/skills/{name}/executions": {"post": op("Execute a skill on the arms", &["name"], Some(sref("Execute")),
            json!({"202": ok("started", json!({"type": "object", "required": ["id"], "properties": {"id": {"type": "string"}}})),
                   "400": e, "404": e, "409": e, "422": e, "503": e}))},
        "/v1/executions/{id}": {"get": op("An execution's state, progress and report", &["id"], None,
            json!({"200": ok("status", sref("Execution")), "404": e}))},
        "/v1/executions/{id}/events": {"get": op("Progress as Server-Sent Events (`progress` events, then one `done`)", &["id"], None,
            json!({"200": {"description": "event stream", "content": {"text/event-stream": {"schema": {"type": "string"}}}}, "404": e, "503": e}))},
        "/v1/executions/{id}/cancel": {"post": op("Cancel an execution (the arms stop smoothly)", &["id"], None,
            json!({"200": ok("status", sref("Execution")), "404": e}))},
        "/v1/arms": {"get": op("Both arms' latest state", &[], None,
            json!({"200": ok("arms", json!({"type": "object", "properties": {"arms": {"type": "array", "items": sref("Arm")}}}))}))},
        "/v1/arms/events": {"get": arm_events},
        "/openapi.json": {"get": op("This document", &[], None, json!({"200": ok("OpenAPI 3.1", json!({"type": "object"}))}))}
    });
    let pose = json!({"type": "object", "additionalProperties": false, "properties": {
        "translation": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3, "description": "metres"},
        "rotation": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4, "description": "unit quaternion [w, x, y, z]"}}});
    let schemas = json!({
        "Pose": pose,
        "Error": {"type": "object", "required": ["error"], "properties": {"error": {"type": "object", "required": ["code", "message"], "properties": {
            "code": {"type": "string", "enum": ["invalid_json", "invalid_request", "invalid_demonstration", "not_found", "arm_leased", "plan_rejected",
                "limit_exceeded", "payload_too_large", "unauthorized", "method_not_allowed", "timeout", "overloaded", "unavailable", "internal"]},
            "message": {"type": "string"},
            "min_tau": {"type": "number", "description": "plan_rejected: the smallest tau that passes"}}}}},
        "Limits": {"type": "object", "description": "What one request may ask (refused with 422 limit_exceeded, the message naming the limit)",
            "properties": {
                "max_basis": {"const": limits::MAX_BASIS}, "k_range": {"const": [limits::K_RANGE.0, limits::K_RANGE.1]},
                "alpha_s_range": {"const": [limits::ALPHA_S_RANGE.0, limits::ALPHA_S_RANGE.1]},
                "max_demo_samples": {"const": limits::MAX_DEMO_SAMPLES}, "max_demo_span_s": {"const": limits::MAX_DEMO_SPAN_S},
                "min_demo_span_s": {"const": limits::MIN_DEMO_SPAN_S}, "max_plan_s": {"const": limits::MAX_PLAN_S},
                "max_approach_s": {"const": limits::MAX_APPROACH_S}, "max_translation_m": {"const": limits::MAX_TRANSLATION_M}, "max_recording_s": {"const": limits::MAX_RECORDING_S},
                "max_recordings": {"const": limits::MAX_RECORDINGS}, "max_concurrent_learns": {"const": limits::MAX_CONCURRENT_LEARNS},
                "max_concurrent_executions": {"const": limits::MAX_CONCURRENT_EXECUTIONS}}},
        "Health": {"type": "object", "properties": {"status": {"type": "string"}, "version": {"type": "string"},
            "services": {"type": "array", "items": {"type": "object", "properties": {"service": {"type": "string"}, "instance": {"type": "string"}}}}}},
        "CreateDemonstration": {"type": "object", "additionalProperties": false, "required": ["name", "arms"], "properties": {
            "name": {"type": "string", "minLength": 1, "maxLength": 128},
            "arms": {"type": "object", "minProperties": 1, "maxProperties": 2,
                "description": format!("arm name (left, right) -> file; per arm at most max_demo_samples = {} samples spanning {} to {} s",
                    limits::MAX_DEMO_SAMPLES, limits::MIN_DEMO_SPAN_S, limits::MAX_DEMO_SPAN_S), "additionalProperties": {
                "type": "object", "additionalProperties": false, "required": ["format", "data"], "properties": {
                    "format": {"type": "string", "enum": ["tum", "csv", "qtm"]}, "data": {"type": "string"},
                    "body": {"type": "string", "description": "QTM: body name (default: the first)"}}}}}},
        "Demonstration": {"type": "object", "properties": {"id": {"type": "string"}, "name": {"type": "string"}, "created_unix_ms": {"type": "integer"},
            "source": {"type": "string", "enum": ["upload", "recording", "synthetic"]},
            "arms": {"type": "array", "items": {"type": "object", "properties": {"arm": {"type": "string"}, "format": {"type": "string"},
                "samples": {"type": "integer"}, "duration_s": {"type": "number"}, "rate_hz": {"type": "number"}}}}}},
        "StartRecording": {"type": "object", "additionalProperties": false, "required": ["name"], "properties": {
            "name": {"type": "string", "minLength": 1, "maxLength": 128}, "arms": {"type": "array", "items": {"type": "string"}, "minItems": 1, "maxItems": 2},
            "bodies": {"type": "object", "additionalProperties": {"type": "string"}, "minProperties": 1, "maxProperties": 2},
            "source": {"type": "string", "enum": ["setpoint", "mocap"]}, "decimate": {"type": "integer", "minimum": 1}}},
        "Recording": {"type": "object", "properties": {"id": {"type": "string"}, "name": {"type": "string"}, "state": {"type": "string"},
            "source": {"type": "string"}, "samples": {"type": "object", "additionalProperties": {"type": "integer"}}}},
        "Learn": {"type": "object", "additionalProperties": false, "required": ["name", "demonstration"], "properties": {
            "name": {"type": "string"}, "demonstration": {"type": "string"},
            "method": {"type": "string", "enum": ["coupled", "decoupled"], "default": "coupled"},
            "basis": {"type": "integer", "minimum": 1, "maximum": limits::MAX_BASIS},
            "k": {"type": "number", "minimum": limits::K_RANGE.0, "maximum": limits::K_RANGE.1},
            "alpha_s": {"type": "number", "minimum": limits::ALPHA_S_RANGE.0, "maximum": limits::ALPHA_S_RANGE.1}}},
        "Skill": {"type": "object", "properties": {"name": {"type": "string"}, "version": {"type": "integer"},
            "method": {"type": "string", "enum": ["coupled", "decoupled"]}, "arms": {"type": "array", "items": {"type": "string"}},
            "basis": {"type": "integer"}, "k": {"type": "number"}, "alpha_s": {"type": "number"}, "duration_s": {"type": "number"},
            "demonstration": {"type": "string"}, "created_unix_ms": {"type": "integer"},
            "training_errors": {"type": "array", "items": {"type": "object", "properties": {"arm": {"type": "string"},
                "position_rms_m": {"type": "number"}, "position_max_m": {"type": "number"}, "rotation_rms_rad": {"type": "number"}, "rotation_max_rad": {"type": "number"}}}}}},
        "Execute": {"type": "object", "additionalProperties": false, "properties": {
            "tau": {"oneOf": [{"type": "number", "exclusiveMinimum": 0,
                "description": format!("at least min_tau_floor = basis x {} s / duration (one control step per basis function; below it 422 plan_rejected with min_tau), \
                    and the plan (duration + 3 s) x tau at most max_plan_s = {} s (422 limit_exceeded)", plan::DT, limits::MAX_PLAN_S)},
                {"type": "string", "enum": ["auto", "default"]}]},
            "start": {"oneOf": [{"type": "string", "enum": ["current"]},
                {"type": "object", "additionalProperties": false, "required": ["transform"], "properties": {"transform": sref("Pose")}}]},
            "goal": {"oneOf": [sref("Pose"), {"type": "object", "additionalProperties": sref("Pose")}]},
            "version": {"type": "integer", "minimum": 1}}},
        "Execution": {"type": "object", "properties": {"id": {"type": "string"}, "skill": {"type": "string"}, "version": {"type": "integer"},
            "state": {"type": "string", "enum": ["pending", "running", "succeeded", "failed", "cancelled"]},
            "progress": {"type": "number", "minimum": 0, "maximum": 1}, "message": {"type": "string"},
            "report": {"type": ["object", "null"]}}},
        "Arm": {"type": "object", "properties": {"arm": {"type": "string"}, "age_s": {"type": ["number", "null"]},
            "state": {"type": ["object", "null"], "properties": {"pose": sref("Pose"), "q": {"type": "array"}, "dq": {"type": "array"},
                "tracking_error_m": {"type": "number"}, "tracking_error_rad": {"type": "number"}, "status": {"type": "string"},
                "error": {"type": ["string", "null"]}, "owner": {"type": ["string", "null"]}}}}}
    });
    json!({
        "openapi": "3.1.0",
        "info": {"title": "dqdmp", "version": env!("CARGO_PKG_VERSION"),
                 "description": "Learn skills from demonstrations and execute them on the dual arm."},
        "servers": [{"url": "http://127.0.0.1:8080"}],
        "components": {
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}},
            "responses": {"Error": {"description": "error", "content": {"application/json": {"schema": sref("Error")}}}},
            "schemas": schemas
        },
        "security": [{"bearer": []}],
        "paths": paths
    })
}
