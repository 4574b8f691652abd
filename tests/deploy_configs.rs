//! The shipped deployment configs in `deploy/` parse, with every section's unknown keys
//! rejected, and resolve to the documented settings.
#![allow(clippy::unwrap_used)]

use dqdmp_filter::FilterServiceConfig;
use dqdmp_mocap::{MocapConfig, SourceConfig};
use dqdmp_runtime::{CommonArgs, ConfigFile, Mode};
use std::path::PathBuf;

fn file(name: &str) -> ConfigFile {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../deploy/lab")
        .join(name);
    ConfigFile::load(&p).unwrap()
}

#[test]
fn mocap_host_config() {
    let f = file("mocap-host.toml");
    let s = CommonArgs::default().resolve(&f).unwrap();
    assert_eq!(s.mode, Mode::Client);
    assert!(!s.multicast_scouting);
    let mut m: MocapConfig = f.section("mocap").unwrap();
    m.validate(f.dir()).unwrap();
    assert!(matches!(m.source, SourceConfig::Qtm { port: 22223, .. }));
    assert_eq!(
        m.arm_map().get("right").map(String::as_str),
        Some("right_wrist")
    );
}

#[test]
fn robot_host_config() {
    let f = file("robot-host.toml");
    let s = CommonArgs::default().resolve(&f).unwrap();
    assert_eq!(s.mode, Mode::Peer);
    assert_eq!(s.listen, vec!["tcp/127.0.0.1:0"]);
    let c: FilterServiceConfig = f.section("filter").unwrap();
    c.validate().unwrap();
    assert!(c.teleop.enabled);
    assert_eq!(c.arms["left"].body, "left_wrist");
    assert_eq!(c.params.timeout_s, 0.25);
}
