//! Helpers shared by the multi-process test binaries of `cdpr` (each includes this module and
//! uses a part of it).
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// The repository's root (scenarios, faults, examples).
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Makes the launcher find the node binaries of this build, next to `cdpr`.
pub fn bin_dir() {
    // SAFETY: set before any thread of this test binary spawns processes; same value always.
    unsafe {
        std::env::set_var(
            "CDPR_BIN_DIR",
            Path::new(env!("CARGO_BIN_EXE_cdpr")).parent().unwrap(),
        );
    }
}

/// The records of a JSON-lines file that read as `T` (none if it is not there yet: a run's
/// sim writes its events as it goes).
pub fn jsonl<T: serde::de::DeserializeOwned>(path: &Path) -> Vec<T> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}
