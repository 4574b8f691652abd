//! What the end-to-end tests share besides `dqdmp-testkit`: the real `dqdmp` binary as a
//! child process and the real TUM recording.

#![allow(dead_code, clippy::unwrap_used)]

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The first `lines` rows of the real TUM recording (comments kept).
pub fn tum(lines: usize) -> String {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/dmp/tests/data/freiburg1_xyz-groundtruth.txt"
    );
    let text = std::fs::read_to_string(path).unwrap();
    let mut out = String::new();
    let mut n = 0;
    for l in text.lines() {
        if !l.starts_with('#') {
            n += 1;
            if n > lines {
                break;
            }
        }
        out.push_str(l);
        out.push('\n');
    }
    out
}

pub const BIN: &str = env!("CARGO_BIN_EXE_dqdmp");

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

pub struct Proc(pub Option<Child>);
impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(c) = &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

pub fn spawn(args: &[&str]) -> Proc {
    let c = Command::new(BIN)
        .args(args)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .spawn()
        .expect("spawn dqdmp");
    Proc(Some(c))
}

/// SIGTERM, then wait up to `limit` for a clean exit.
pub fn terminate(mut p: Proc, limit: Duration) -> bool {
    let mut c = p.0.take().unwrap();
    let _ = Command::new("kill")
        .args(["-TERM", &c.id().to_string()])
        .status();
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        if let Ok(Some(st)) = c.try_wait() {
            return st.success();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = c.kill();
    let _ = c.wait();
    false
}
