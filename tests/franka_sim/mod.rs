//! franka-sim servers for the tests: an independent server of the Franka robot's network
//! protocol (version 10, an FR3) with MuJoCo physics, one per arm on loopback.
//!
//! The server needs its physics model offline: `$FR3_MJCF` names it. The URDF the package
//! ships loads in MuJoCo once its `<visual>` and `<collision>` elements are gone (no mesh
//! files, no collision geometry, which these tests do not need), so the harness writes that
//! file itself. The venv is `DQDMP_PYTHON`'s, else `~/.cache/dqdmp-venv`; without franka-sim
//! a test prints one line and skips, unless `DQDMP_REQUIRE_PYTHON` is set (CI), where that is
//! a failure.

#![allow(dead_code, clippy::unwrap_used)]

use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard};

/// One server at a time per test binary: each runs MuJoCo at 1 kHz and answers at 1 kHz, and
/// several at once on a small machine would lose cycles to each other (which the
/// communication checks then judge), not to what a test does.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// The venv's `bin` directory holding franka-sim, or why there is none.
fn venv_bin() -> Result<PathBuf, String> {
    let python = match std::env::var("DQDMP_PYTHON") {
        Ok(p) => PathBuf::from(p),
        Err(_) => {
            let home = std::env::var("HOME").map_err(|_| "HOME is not set".to_owned())?;
            PathBuf::from(home).join(".cache/dqdmp-venv/bin/python")
        }
    };
    let bin = python
        .parent()
        .ok_or_else(|| format!("{} has no directory", python.display()))?
        .to_path_buf();
    for tool in ["run-franka-sim-server", "franka-sim-check"] {
        if !bin.join(tool).is_file() {
            return Err(format!(
                "{} has no {tool} (pip install franka-sim==1.1.7)",
                bin.display()
            ));
        }
    }
    Ok(bin)
}

/// franka-sim's `bin` directory, or `None` after printing why the test skips (a failure when
/// `DQDMP_REQUIRE_PYTHON` is set).
pub fn available(test: &str) -> Option<PathBuf> {
    match venv_bin() {
        Ok(b) => Some(b),
        Err(why) => {
            assert!(
                std::env::var("DQDMP_REQUIRE_PYTHON").is_err(),
                "DQDMP_REQUIRE_PYTHON is set but franka-sim is missing: {why}"
            );
            // Past the harness's capture: a skip shows in every run.
            let _ = writeln!(std::io::stderr(), "skipped: {test} needs franka-sim: {why}");
            None
        }
    }
}

/// The package's URDF without `<visual>` and `<collision>`: a model MuJoCo loads offline.
fn physics_model(bin: &Path, dir: &Path) -> PathBuf {
    let out = Command::new(bin.join("python"))
        .args([
            "-c",
            "import importlib.resources as r; print(r.files('franka_sim') / 'models' / 'fr3.urdf')",
        ])
        .output()
        .expect("run the venv's python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let path = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
    let text = std::fs::read_to_string(&path).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap();
    let mut cut: Vec<std::ops::Range<usize>> = doc
        .descendants()
        .filter(|n| n.has_tag_name("visual") || n.has_tag_name("collision"))
        .map(|n| n.range())
        .collect();
    cut.sort_by_key(|r| r.start);
    let mut stripped = String::with_capacity(text.len());
    let mut at = 0;
    for r in cut {
        if r.start >= at {
            stripped.push_str(&text[at..r.start]);
            at = r.end;
        }
    }
    stripped.push_str(&text[at..]);
    // Without the rotor inertia (armature) of a MuJoCo model of its own, the URDF's links 1
    // and 3, collinear at franka-sim's start pose, chatter at ±2.6 rad/s under the idle
    // controller at 1 ms steps (measured here with the URDF's 0.003 Nm s/rad); joint damping
    // of 10 Nm s/rad, which MuJoCo integrates implicitly, keeps them below the velocity limit.
    stripped = stripped.replace("damping=\"0.003\"", "damping=\"10.0\"");
    let file = dir.join("fr3_physics.urdf");
    std::fs::write(&file, stripped).unwrap();
    file
}

/// One franka-sim server on a loopback port: killed when dropped.
pub struct SimServer {
    child: Child,
    /// Its command port on loopback.
    pub addr: SocketAddr,
    /// Its log.
    pub log: PathBuf,
    _dir: tempfile::TempDir,
    _turn: MutexGuard<'static, ()>,
}

impl Drop for SimServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl SimServer {
    /// Starts a server with the motion-limit and communication checks on and waits until it
    /// serves (`franka-sim-check`).
    pub fn start(bin: &Path) -> Self {
        // A test that failed while holding the turn leaves nothing behind: its server is gone.
        let turn = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
        let dir = tempfile::tempdir().unwrap();
        let model = physics_model(bin, dir.path());
        let port = dqdmp_testkit::free_port();
        let log = dir.path().join("franka-sim.log");
        let child = Command::new(bin.join("run-franka-sim-server"))
            .args([
                "--port",
                &port.to_string(),
                "--no-gripper",
                "--enforce-motion-limits",
                "--enforce-comm-constraints",
            ])
            .env("FR3_MJCF", &model)
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(dir.path().join("stdout.log")).unwrap())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .expect("start run-franka-sim-server");
        let server = Self {
            child,
            addr: SocketAddr::from(([127, 0, 0, 1], port)),
            log,
            _dir: dir,
            _turn: turn,
        };
        let ok = Command::new(bin.join("franka-sim-check"))
            .args([
                "--host",
                "127.0.0.1",
                "--port",
                &port.to_string(),
                "--timeout",
                "60",
            ])
            .stdout(Stdio::null())
            .status()
            .expect("run franka-sim-check");
        assert!(
            ok.success(),
            "franka-sim did not come up: {}",
            server.log_tail()
        );
        server
    }

    /// Kills the server (a robot that disappears).
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// The end of its log, for failure messages.
    pub fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(30)..].join("\n")
    }
}
