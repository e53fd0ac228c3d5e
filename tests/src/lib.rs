//! Shared helpers for the cross-crate tests.

use std::path::{Path, PathBuf};

use cdpr_proto::scenario::Scenario;

/// The shipped `scenarios/` folder.
pub fn scenarios_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios")
}

/// A shipped scenario by name.
pub fn shipped(name: &str) -> Scenario {
    Scenario::from_file(&scenarios_dir().join(format!("{name}.toml")))
        .unwrap_or_else(|e| panic!("{e}"))
}

/// A scenario from TOML text (for scenarios the shipped set does not list).
pub fn inline(text: &str) -> Scenario {
    Scenario::from_toml_str(text, "<test>").unwrap_or_else(|e| panic!("{e}"))
}
