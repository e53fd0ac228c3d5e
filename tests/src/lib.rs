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

/// An unlisted scenario: a low cylinder that moves in and stops slightly off a straight path.
pub fn offset_low() -> Scenario {
    inline(
        r#"
name = "offset-low"
duration_s = 70.0
[initial]
mp_xy = [0.0, 0.0]
[trajectory]
waypoints = [[0.0, 0.0], [3.0, 0.0]]
speed_mps = 0.06
[[obstacles]]
diameter_m = 0.25
height_m = 0.3
path = [{ t_s = 0.0, xy = [1.4, -1.0] }, { t_s = 6.0, xy = [1.4, -0.12] }]
"#,
    )
}

/// An unlisted scenario: a low cylinder standing on a diagonal path from the start.
pub fn diagonal_low_standing() -> Scenario {
    inline(
        r#"
name = "diagonal-low-standing"
duration_s = 90.0
[initial]
mp_xy = [0.0, 0.0]
[trajectory]
waypoints = [[0.0, 0.0], [2.0, 2.0]]
speed_mps = 0.06
[[obstacles]]
diameter_m = 0.38
height_m = 0.25
path = [{ t_s = 0.0, xy = [1.0, 1.0] }]
"#,
    )
}
