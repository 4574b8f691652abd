//! A native Zenoh configuration file (`--zenoh-config FILE`): loaded with Zenoh's own loader,
//! and read a second time as a plain tree so the layering knows which keys the file sets.
//!
//! Zenoh's loader fills every key the file leaves out with Zenoh's defaults (a peer listening
//! on every interface, multicast scouting on), so the loaded configuration alone cannot tell
//! "the file asked for this" from "nobody said anything". dqdmp's own defaults (loopback only,
//! no multicast) must fill exactly the keys the file leaves unset, hence the tree.

use crate::RuntimeError;
use crate::args::Mode;
use serde_json::Value;
use std::path::{Path, PathBuf};

/// A loaded Zenoh configuration file.
#[derive(Debug, Clone)]
pub struct ZenohFile {
    path: PathBuf,
    config: zenoh::Config,
    tree: Value,
}

impl ZenohFile {
    /// Loads `path` with `zenoh::Config::from_file` (`.json5`, `.json`, `.yaml`, `.yml`).
    pub fn load(path: &Path) -> Result<Self, RuntimeError> {
        let err = |reason: String| RuntimeError::Config {
            path: path.display().to_string(),
            reason,
        };
        let config = zenoh::Config::from_file(path).map_err(|e| err(format!("zenoh: {e}")))?;
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        let tree: Value = match ext {
            "yaml" | "yml" => serde_yaml::from_str(&text).map_err(|e| err(e.to_string()))?,
            _ => json5::from_str(&text).map_err(|e| err(e.to_string()))?,
        };
        Ok(Self {
            path: path.to_path_buf(),
            config,
            tree,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The configuration as Zenoh loaded it (Zenoh's defaults where the file is silent).
    pub fn config(&self) -> &zenoh::Config {
        &self.config
    }

    /// The value the file itself sets at `key` (`/`-separated, e.g. `listen/endpoints`).
    pub fn get(&self, key: &str) -> Option<&Value> {
        key.split('/')
            .try_fold(&self.tree, |v, k| v.get(k))
            .filter(|v| !v.is_null())
    }

    /// Whether the file sets `key` (for `mode`'s value when it is a per-mode map).
    pub fn sets(&self, key: &str, mode: Mode) -> bool {
        self.get(key).and_then(|v| for_mode(v, mode)).is_some()
    }

    /// The session mode the file sets.
    pub fn mode(&self) -> Result<Option<Mode>, RuntimeError> {
        match self.get("mode") {
            None => Ok(None),
            Some(v) => match v.as_str() {
                Some("peer") => Ok(Some(Mode::Peer)),
                Some("client") => Ok(Some(Mode::Client)),
                Some("router") => Ok(Some(Mode::Router)),
                _ => Err(self.bad("mode", v)),
            },
        }
    }

    /// The endpoint list at `key` (`listen/endpoints`, `connect/endpoints`) for `mode`.
    pub fn endpoints(&self, key: &str, mode: Mode) -> Result<Option<Vec<String>>, RuntimeError> {
        let Some(v) = self.get(key).and_then(|v| for_mode(v, mode)) else {
            return Ok(None);
        };
        let list = v.as_array().ok_or_else(|| self.bad(key, v))?;
        list.iter()
            .map(|e| {
                e.as_str()
                    .map(str::to_owned)
                    .ok_or_else(|| self.bad(key, v))
            })
            .collect::<Result<Vec<_>, _>>()
            .map(Some)
    }

    /// The boolean at `key` for `mode`.
    pub fn flag(&self, key: &str, mode: Mode) -> Result<Option<bool>, RuntimeError> {
        match self.get(key).and_then(|v| for_mode(v, mode)) {
            None => Ok(None),
            Some(v) => v.as_bool().map(Some).ok_or_else(|| self.bad(key, v)),
        }
    }

    fn bad(&self, key: &str, v: &Value) -> RuntimeError {
        RuntimeError::Config {
            path: self.path.display().to_string(),
            reason: format!("{key}: unexpected value {v}"),
        }
    }
}

/// Zenoh's mode-dependent values: either one value for every mode or a map
/// `{router: .., peer: .., client: ..}` in which a mode may be missing.
fn for_mode(v: &Value, mode: Mode) -> Option<&Value> {
    match v.as_object() {
        Some(m)
            if m.keys()
                .all(|k| matches!(k.as_str(), "router" | "peer" | "client")) =>
        {
            m.get(&mode.to_string()).filter(|v| !v.is_null())
        }
        _ => Some(v),
    }
}
