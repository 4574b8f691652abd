//! The bad-input corpus against a real `dqdmp up --token` process (HTTP and trajectory
//! files): every route with invalid JSON, wrong types, NaN/Infinity, huge numbers, huge and
//! tiny τ, huge basis counts, long and odd names, missing and wrong tokens, malformed
//! TUM/CSV/QTM files, and the four requests that used to abort the process on a failed
//! allocation (`basis: 100000`, `basis: 1e9`, `tau: 1e9`, a 3-sample demonstration over
//! 2e5 s). Each case: a clear 4xx in the JSON error shape, the process alive, the stored
//! skills and demonstrations unchanged, and the process's peak RSS (its own
//! `/proc/<pid>/status` VmHWM) under 200 MB through the whole corpus. Then a second
//! `dqdmp up` on the same data directory exits with a clear error and the first one keeps
//! serving.

#![allow(clippy::unwrap_used)]

use serde_json::{Value, json};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const TOKEN: &str = "corpus-token-3f9a";
const RSS_BOUND_KB: u64 = 200 * 1024;

mod common;

use common::tum;
use dqdmp_testkit::{Http, HttpError, free_addr};

/// One request, the body sent as given (a test can send bytes that are not JSON).
fn raw(
    addr: SocketAddr,
    method: &str,
    path: &str,
    auth: Option<&str>,
    body: &[u8],
) -> Result<(u16, Value), HttpError> {
    Http::new(addr).request(method, path, auth, body)
}

fn bearer() -> String {
    format!("Bearer {TOKEN}")
}

fn get(addr: SocketAddr, path: &str) -> (u16, Value) {
    raw(addr, "GET", path, Some(&bearer()), b"").unwrap()
}

fn post(addr: SocketAddr, path: &str, body: &Value) -> (u16, Value) {
    raw(
        addr,
        "POST",
        path,
        Some(&bearer()),
        body.to_string().as_bytes(),
    )
    .unwrap()
}

struct Up(Child);

impl Drop for Up {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Up {
    fn alive(&mut self) -> bool {
        self.0.try_wait().unwrap().is_none()
    }

    /// (VmRSS, VmHWM) in kB.
    fn rss_kb(&self) -> (u64, u64) {
        let st = std::fs::read_to_string(format!("/proc/{}/status", self.0.id())).unwrap();
        let field = |k: &str| {
            st.lines()
                .find_map(|l| l.strip_prefix(k))
                .and_then(|v| v.split_whitespace().next()?.parse().ok())
                .unwrap()
        };
        (field("VmRSS:"), field("VmHWM:"))
    }
}

fn up_command(data: &std::path::Path, addr: SocketAddr) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_dqdmp"));
    c.args(["up", "--data-dir"])
        .arg(data)
        .args(["--http-addr", &addr.to_string()])
        // The token from the environment: a flag would show in the process list.
        .env("DQDMP_TOKEN", TOKEN)
        .env("RUST_LOG", "warn");
    c
}

fn start(data: &std::path::Path, addr: SocketAddr) -> Up {
    let log = std::fs::File::create(data.with_extension("log")).unwrap();
    let child = up_command(data, addr)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap();
    let up = Up(child);
    let t0 = Instant::now();
    loop {
        if let Ok((200, v)) = raw(addr, "GET", "/v1/arms", Some(&bearer()), b"")
            && v["arms"]
                .as_array()
                .is_some_and(|a| !a.is_empty() && a.iter().all(|x| !x["state"].is_null()))
        {
            return up;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "dqdmp up did not come up"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn demo_body(format: &str, data: &str) -> Vec<u8> {
    json!({"name": "bad", "arms": {"right": {"format": format, "data": data}}})
        .to_string()
        .into_bytes()
}

/// A case: method, path, Authorization header, body, the statuses that are right.
struct Case {
    what: String,
    method: &'static str,
    path: String,
    auth: Option<String>,
    body: Vec<u8>,
    want: &'static [u16],
    code: Option<&'static str>,
}

fn case(what: &str, method: &'static str, path: &str, body: &[u8], want: &'static [u16]) -> Case {
    Case {
        what: what.to_owned(),
        method,
        path: path.to_owned(),
        auth: Some(bearer()),
        body: body.to_vec(),
        want,
        code: None,
    }
}

fn coded(mut c: Case, code: &'static str) -> Case {
    c.code = Some(code);
    c
}

fn corpus(demo: &str) -> Vec<Case> {
    let mut v = Vec::new();
    let posts = [
        "/v1/demonstrations",
        "/v1/recordings",
        "/v1/skills",
        "/v1/skills/xyz/executions",
    ];
    // Invalid JSON and wrong types on every JSON route.
    for p in posts {
        for body in [
            &b"{"[..],
            b"",
            b"[]",
            b"null",
            b"\"text\"",
            b"42",
            b"{\"name\": NaN}",
            b"{\"tau\": Infinity}",
            b"{\"tau\": -Infinity}",
            b"{\"basis\": 1e400}",
            b"{\"name\": 1, \"demonstration\": []}",
            b"\xff\xfe\x00garbage",
            b"{\"name\": \"x\", \"unknown_field\": true}",
        ] {
            v.push(case(
                &format!("{p} {:?}", String::from_utf8_lossy(body)),
                "POST",
                p,
                body,
                &[400, 422],
            ));
        }
    }
    // Auth: missing, wrong, wrong scheme, a longer and a much longer token, a prefix.
    let bad_auth = [
        None,
        Some("Bearer wrong".to_owned()),
        Some(format!("Basic {TOKEN}")),
        Some(format!("Bearer {TOKEN}x")),
        Some(format!("Bearer {}", &TOKEN[..TOKEN.len() - 1])),
        Some(format!("Bearer {}", "A".repeat(8000))),
        Some("Bearer".to_owned()),
        Some(String::new()),
    ];
    for route in [
        ("GET", "/v1/skills"),
        ("GET", "/v1/demonstrations"),
        ("POST", "/v1/skills"),
        ("DELETE", "/v1/skills/xyz"),
        ("POST", "/v1/skills/xyz/executions"),
        ("GET", "/v1/arms"),
        ("GET", "/openapi.json"),
    ] {
        for a in &bad_auth {
            let mut c = coded(
                case(
                    &format!("{} {} auth {a:?}", route.0, route.1),
                    route.0,
                    route.1,
                    b"{}",
                    &[401],
                ),
                "unauthorized",
            );
            c.auth = a.clone();
            v.push(c);
        }
    }
    // Learning: huge, fractional, negative and mistyped basis; K and alpha_s out of range.
    let learn = |extra: Value| {
        let mut b = json!({"name": "xyz", "demonstration": demo});
        for (k, x) in extra.as_object().unwrap() {
            b[k] = x.clone();
        }
        b.to_string().into_bytes()
    };
    for (what, extra, want, code) in [
        (
            "basis 100000",
            json!({"basis": 100000}),
            &[422][..],
            Some("limit_exceeded"),
        ),
        (
            "basis 1e9",
            json!({"basis": 1e9}),
            &[422],
            Some("limit_exceeded"),
        ),
        (
            "basis 1e300",
            json!({"basis": 1e300}),
            &[422],
            Some("limit_exceeded"),
        ),
        (
            "basis 4294967296",
            json!({"basis": 4294967296u64}),
            &[422],
            Some("limit_exceeded"),
        ),
        ("basis 1.5", json!({"basis": 1.5}), &[400], None),
        ("basis 0", json!({"basis": 0}), &[400], None),
        ("basis -3", json!({"basis": -3}), &[400], None),
        ("basis string", json!({"basis": "50"}), &[400], None),
        (
            "k 1e300",
            json!({"k": 1e300}),
            &[422],
            Some("limit_exceeded"),
        ),
        (
            "k 1e-300",
            json!({"k": 1e-300}),
            &[422],
            Some("limit_exceeded"),
        ),
        ("k -1", json!({"k": -1.0}), &[400], None),
        (
            "alpha_s 1e9",
            json!({"alpha_s": 1e9}),
            &[422],
            Some("limit_exceeded"),
        ),
        ("alpha_s 0", json!({"alpha_s": 0.0}), &[400], None),
        ("method", json!({"method": "quantum"}), &[400], None),
        (
            "no demonstration",
            json!({"demonstration": "demo-999999"}),
            &[404],
            None,
        ),
        (
            "long name",
            json!({"name": "n".repeat(10_000)}),
            &[400],
            None,
        ),
        (
            "odd name",
            json!({"name": "../../etc/passwd"}),
            &[400],
            None,
        ),
        ("wildcard name", json!({"name": "a/**"}), &[400], None),
        (
            "unicode name",
            json!({"name": "ñame\u{202e}"}),
            &[400],
            None,
        ),
        ("empty name", json!({"name": ""}), &[400], None),
    ] {
        let mut c = case(
            &format!("learn {what}"),
            "POST",
            "/v1/skills",
            &learn(extra),
            want,
        );
        c.code = code;
        v.push(c);
    }
    // Executions: huge, tiny, negative, mistyped τ; far starts and goals; bad versions.
    let pose = |x: f64| json!({"translation": [x, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0]});
    for (what, body, want, code) in [
        (
            "tau 1e9",
            json!({"tau": 1e9}),
            &[422][..],
            Some("limit_exceeded"),
        ),
        (
            "tau 1e308",
            json!({"tau": 1e308}),
            &[422],
            Some("limit_exceeded"),
        ),
        (
            "tau 1e-300",
            json!({"tau": 1e-300}),
            &[422],
            Some("plan_rejected"),
        ),
        (
            "tau 5e-324",
            json!({"tau": 5e-324}),
            &[422],
            Some("plan_rejected"),
        ),
        ("tau 0", json!({"tau": 0.0}), &[400], None),
        ("tau -1", json!({"tau": -1.0}), &[400], None),
        ("tau word", json!({"tau": "fast"}), &[400], None),
        ("tau array", json!({"tau": [1]}), &[400], None),
        ("start word", json!({"start": "elsewhere"}), &[400], None),
        (
            "start far",
            json!({"start": {"transform": pose(1e9)}}),
            &[422],
            Some("limit_exceeded"),
        ),
        (
            "start 100 m",
            json!({"start": {"transform": pose(100.0)}}),
            &[422],
            Some("limit_exceeded"),
        ),
        (
            "goal far",
            json!({"goal": pose(1e6)}),
            &[422],
            Some("limit_exceeded"),
        ),
        (
            "goal huge",
            json!({"goal": pose(1e300)}),
            &[422],
            Some("limit_exceeded"),
        ),
        (
            "goal 5 m",
            json!({"goal": pose(5.0)}),
            &[422],
            Some("plan_rejected"),
        ),
        (
            "goal non-unit",
            json!({"goal": {"translation": [0, 0, 0], "rotation": [2, 0, 0, 0]}}),
            &[400],
            None,
        ),
        (
            "goal unknown arm",
            json!({"goal": {"elbow": pose(0.0)}}),
            &[400],
            None,
        ),
        ("version 999", json!({"version": 999}), &[404], None),
        ("version -1", json!({"version": -1}), &[400], None),
    ] {
        let mut c = case(
            &format!("execute {what}"),
            "POST",
            "/v1/skills/xyz/executions",
            body.to_string().as_bytes(),
            want,
        );
        c.code = code;
        v.push(c);
    }
    // Demonstrations: the 3-sample file over 2e5 s, malformed TUM/CSV/QTM, bad formats and
    // names, too many arms.
    let far = "0 0 0 0 0 0 0 1\n100000 0.1 0 0 0 0 0 1\n200000 0.2 0 0 0 0 0 1\n";
    let files: Vec<(&str, &str, String, Option<&'static str>)> = vec![
        ("3 samples over 2e5 s", "tum", far.to_owned(), Some("limit_exceeded")),
        ("3 samples over 1e-9 s", "tum", "0 0 0 0 0 0 0 1\n0.0000000005 0 0 0 0 0 0 1\n0.000000001 0 0 0 0 0 0 1\n".into(), Some("limit_exceeded")),
        ("2 samples", "tum", "0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n".into(), None),
        ("empty tum", "tum", String::new(), None),
        ("comments only", "tum", "# a\n# b\n".into(), None),
        ("short rows", "tum", "1 2 3\n4 5 6\n7 8 9\n".into(), None),
        ("non-unit", "tum", "0 0 0 0 0 0 0 2\n1 0 0 0 0 0 0 2\n2 0 0 0 0 0 0 2\n".into(), None),
        ("inf", "tum", "0 inf 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0 1\n".into(), None),
        ("nan gap", "tum", "0 0 0 0 0 0 0 1\n1 nan 0 0 0 0 0 1\n2 0 0 0 0 0 0 1\n".into(), None),
        ("backwards", "tum", "3 0 0 0 0 0 0 1\n2 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n".into(), None),
        ("huge time", "tum", "1e400 0 0 0 0 0 0 1\n".into(), None),
        ("binary", "tum", "\u{0}\u{1}\u{7f}\u{fffd}".repeat(1000), None),
        ("one long number", "tum", "9".repeat(1_000_000), None),
        ("csv bad header", "csv", "a,b,c\n1,2,3\n".into(), None),
        ("csv short rows", "csv", "t,x,y,z,qw,qx,qy,qz\n1,2\n3,4\n5,6\n".into(), None),
        ("csv words", "csv", "t,x,y,z,qw,qx,qy,qz\n1,a,b,c,d,e,f,g\n".into(), None),
        ("qtm no title", "qtm", "NO_OF_FRAMES\t3\nFREQUENCY\t100\n".into(), None),
        ("qtm no bodies", "qtm", "Frame\tTime\n1\t0\n2\t0.01\n".into(), None),
        ("qtm bad time", "qtm", "BODY_NAMES\tb\nFrame\tTime\tb X\tY\tZ\tRoll\tPitch\tYaw\tResidual\n1\tsoon\t0\t0\t0\t0\t0\t0\t0\n".into(), None),
        ("qtm gaps", "qtm", "BODY_NAMES\tb\nFrame\tTime\tb X\tY\tZ\tRoll\tPitch\tYaw\tResidual\n1\t0\t\t\t\t\t\t\t\n2\t1\t\t\t\t\t\t\t\n3\t2\t\t\t\t\t\t\t\n".into(), None),
    ];
    for (what, format, data, code) in files {
        let mut c = case(
            &format!("demonstration {what}"),
            "POST",
            "/v1/demonstrations",
            &demo_body(format, &data),
            &[422],
        );
        c.code = code;
        v.push(c);
    }
    let ok_file = tum(50);
    for (what, body, want) in [
        ("format xml", demo_body("xml", &ok_file), &[400][..]),
        ("long name", json!({"name": "n".repeat(10_000), "arms": {"right": {"format": "tum", "data": ok_file}}}).to_string().into_bytes(), &[400]),
        ("odd arm", json!({"name": "x", "arms": {"left/../right": {"format": "tum", "data": ok_file}}}).to_string().into_bytes(), &[400]),
        ("three arms", json!({"name": "x", "arms": {"a": {"format": "tum", "data": ok_file}, "b": {"format": "tum", "data": ok_file}, "c": {"format": "tum", "data": ok_file}}}).to_string().into_bytes(), &[400]),
        ("no arms", json!({"name": "x", "arms": {}}).to_string().into_bytes(), &[400]),
        ("qtm unknown body", json!({"name": "x", "arms": {"right": {"format": "tum", "data": ok_file, "body": "ghost"}}}).to_string().into_bytes(), &[422]),
        ("body over the limit", {
            let mut b = b"{\"name\": \"x\", \"arms\": {\"right\": {\"format\": \"tum\", \"data\": \"".to_vec();
            b.extend(std::iter::repeat_n(b'1', 17 * 1024 * 1024));
            b.extend(b"\"}}}");
            b
        }, &[413]),
    ] {
        v.push(case(&format!("demonstration {what}"), "POST", "/v1/demonstrations", &body, want));
    }
    // Recordings.
    for (what, body, want) in [
        (
            "mocap body no name",
            json!({"name": "r", "source": "mocap", "bodies": {"left": "a/b"}}),
            &[400][..],
        ),
        (
            "three arms",
            json!({"name": "r", "arms": ["a", "b", "c"]}),
            &[400],
        ),
        ("odd arm", json!({"name": "r", "arms": ["a/b"]}), &[400]),
        ("empty name", json!({"name": " "}), &[400]),
        ("decimate -1", json!({"name": "r", "decimate": -1}), &[400]),
        ("source word", json!({"name": "r", "source": "tv"}), &[400]),
    ] {
        v.push(case(
            &format!("recording {what}"),
            "POST",
            "/v1/recordings",
            body.to_string().as_bytes(),
            want,
        ));
    }
    // Unknown ids, odd and long path segments, bad queries, unknown routes and methods.
    let long = "x".repeat(8000);
    for (method, path, want) in [
        (
            "POST",
            "/v1/recordings/rec-nope/stop".to_owned(),
            &[404][..],
        ),
        ("GET", "/v1/executions/exec-999999".to_owned(), &[404]),
        (
            "GET",
            "/v1/executions/exec-999999/events".to_owned(),
            &[404],
        ),
        (
            "POST",
            "/v1/executions/exec-999999/cancel".to_owned(),
            &[404],
        ),
        ("GET", "/v1/demonstrations/demo-999999".to_owned(), &[404]),
        ("GET", "/v1/skills/nope".to_owned(), &[404]),
        ("DELETE", "/v1/skills/nope".to_owned(), &[404]),
        ("GET", "/v1/skills/nope/plot.svg".to_owned(), &[404]),
        ("GET", "/v1/skills/xyz?version=abc".to_owned(), &[400]),
        ("GET", "/v1/skills/xyz?version=-1".to_owned(), &[400]),
        (
            "GET",
            "/v1/skills/xyz?version=99999999999".to_owned(),
            &[400],
        ),
        ("GET", "/v1/skills/xyz?version=999".to_owned(), &[404]),
        ("GET", "/v1/skills/xyz?what=1".to_owned(), &[400]),
        ("GET", "/v1/skills/%2e%2e".to_owned(), &[400, 404]),
        ("GET", "/v1/skills/a%2Fb".to_owned(), &[400, 404]),
        ("GET", "/v1/skills/%00".to_owned(), &[400, 404]),
        ("GET", format!("/v1/skills/{long}"), &[400, 404]),
        ("DELETE", format!("/v1/skills/{long}"), &[400, 404]),
        ("GET", format!("/v1/executions/{long}"), &[400, 404]),
        ("GET", "/v1/nothing".to_owned(), &[404]),
        ("PUT", "/v1/skills".to_owned(), &[405]),
        ("PATCH", "/v1/skills/xyz".to_owned(), &[405]),
    ] {
        v.push(case(
            &format!("{method} {}", &path[..path.len().min(60)]),
            method,
            &path,
            b"",
            want,
        ));
    }
    v
}

#[test]
fn the_bad_input_corpus_gets_4xx_and_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let addr = free_addr();
    let mut up = start(&data, addr);

    // Real state to protect: one demonstration, one skill.
    let (s, d) = post(
        addr,
        "/v1/demonstrations",
        &json!({"name": "xyz", "arms": {"right": {"format": "tum", "data": tum(400)}}}),
    );
    assert_eq!(s, 201, "{d}");
    let demo = d["id"].as_str().unwrap().to_owned();
    let (s, k) = post(
        addr,
        "/v1/skills",
        &json!({"name": "xyz", "demonstration": demo, "basis": 50, "k": 100.0, "alpha_s": 2.0}),
    );
    assert_eq!(s, 201, "{k}");
    // The scheme is case-insensitive.
    let (s, _) = raw(
        addr,
        "GET",
        "/v1/skills",
        Some(&format!("bEaReR  {TOKEN}")),
        b"",
    )
    .unwrap();
    assert_eq!(s, 200);
    let before = (get(addr, "/v1/skills"), get(addr, "/v1/demonstrations"));
    assert_eq!(before.0.0, 200);

    let cases = corpus(&demo);
    let n = cases.len();
    let mut peak = 0;
    for c in cases {
        let (s, v) = raw(addr, c.method, &c.path, c.auth.as_deref(), &c.body)
            .unwrap_or_else(|e| panic!("{}: no answer: {e}", c.what));
        assert!(
            c.want.contains(&s),
            "{}: got {s}, want {:?}: {v}",
            c.what,
            c.want
        );
        if s != 405 {
            assert!(
                v["error"]["code"].is_string() && v["error"]["message"].is_string(),
                "{}: {v}",
                c.what
            );
        }
        if let Some(code) = c.code {
            assert_eq!(v["error"]["code"], code, "{}: {v}", c.what);
        }
        if c.what.starts_with("execute tau 1e-") {
            assert!(
                v["error"]["min_tau"].as_f64().is_some_and(|t| t > 0.0),
                "{}: {v}",
                c.what
            );
            assert!(
                v["error"]["message"]
                    .as_str()
                    .unwrap()
                    .contains("min_tau_floor"),
                "{v}"
            );
        }
        if c.what == "execute tau 1e9" || c.what == "learn basis 100000" {
            let m = v["error"]["message"].as_str().unwrap();
            assert!(m.contains("max_plan_s") || m.contains("max_basis"), "{m}");
        }
        if c.what == "demonstration 3 samples over 2e5 s" {
            assert!(
                v["error"]["message"]
                    .as_str()
                    .unwrap()
                    .contains("max_demo_span_s"),
                "{v}"
            );
        }
        assert!(up.alive(), "{}: the process died", c.what);
        let (rss, hwm) = up.rss_kb();
        peak = peak.max(hwm);
        assert!(
            hwm < RSS_BOUND_KB,
            "{}: RSS {rss} kB, peak {hwm} kB",
            c.what
        );
    }
    let after = (get(addr, "/v1/skills"), get(addr, "/v1/demonstrations"));
    assert_eq!(before, after, "the corpus changed stored state");
    let (s, e) = raw(addr, "GET", "/v1/executions/exec-1", Some(&bearer()), b"").unwrap();
    assert_eq!(s, 404, "a refused execution was stored: {e}");
    println!("corpus: {n} cases, peak RSS {} MB", peak / 1024);

    // Within the limits, a sparse demonstration over a long span learns at a cost set by its
    // samples: 3 samples over 3000 s with the most basis functions.
    let sparse =
        "0 0.3 0 0.5 0 0 0 1\n1500 0.35 0.02 0.5 0 0 0.0998 0.995\n3000 0.4 0 0.5 0 0 0 1\n";
    let (s, d) = post(
        addr,
        "/v1/demonstrations",
        &json!({"name": "sparse", "arms": {"right": {"format": "tum", "data": sparse}}}),
    );
    assert_eq!(s, 201, "{d}");
    let (s, k) = post(
        addr,
        "/v1/skills",
        &json!({"name": "sparse", "demonstration": d["id"], "basis": 1000}),
    );
    assert_eq!(s, 201, "{k}");
    let (_, hwm) = up.rss_kb();
    assert!(hwm < RSS_BOUND_KB, "sparse learn: peak {hwm} kB");
    println!(
        "3 samples over 3000 s, 1000 basis functions: learned, peak RSS {} MB",
        hwm / 1024
    );

    // A second process on the same data directory refuses to start and leaves the first
    // one serving.
    let out = up_command(&data, free_addr()).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("in use by another dqdmp process"), "{err}");
    assert!(up.alive());
    let (s, list) = get(addr, "/v1/skills");
    assert_eq!((s, list["skills"].as_array().unwrap().len()), (200, 2));
}
