//! The scenario file format (SPEC section 9). Documented with examples in `docs/SCENARIOS.md`.
//!
//! ```toml
//! name = "low-obstacle"
//! duration_s = 40.0
//! seed = 1
//! [initial]
//! mp_xy = [0.0, 0.0]                      # bases start in the nominal square around it
//! [trajectory]
//! waypoints = [[0.0, 0.0], [3.0, 0.0]]    # [x, y] (nominal hanging height) or [x, y, z]
//! speed_mps = 0.05
//! [[obstacles]]
//! diameter_m = 0.32
//! height_m = 0.33
//! path = [{ t_s = 0.0, xy = [1.5, 1.2] }, { t_s = 8.0, xy = [1.5, 0.0] }]
//! ```
//!
//! Unknown keys are refused; every error names the file, the line and the field.

use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::error::{ConfigError, check_finite, check_non_negative, check_positive, check_range};
use crate::frames::{NUM_BASES, nominal_bases};
use crate::params::{Params, RobotParams};

/// Circumradius of the TTC's nominal square, m: diagonal 2 r = 0.58 <= eps2 = 0.6 (SPEC section 2).
pub const NOMINAL_RADIUS_M: f64 = 0.29;

/// A whole experiment: start, target trajectory, obstacles, sensing, duration and seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, used in summaries and plots.
    pub name: String,
    /// Length of the run, s.
    pub duration_s: f64,
    /// Seed of every random draw (noise, dropout).
    #[serde(default)]
    pub seed: u64,
    /// Where the CDPR starts.
    pub initial: Initial,
    /// The MP's target trajectory.
    pub trajectory: Trajectory,
    /// Obstacles, each with its timed path. May be empty.
    #[serde(default)]
    pub obstacles: Vec<ObstacleSpec>,
    /// Motion-capture emulation.
    #[serde(default)]
    pub mocap: MocapSpec,
    /// Parameter overrides for this scenario (same keys as the parameter file).
    #[serde(default)]
    pub params: Params,
}

/// Initial configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Initial {
    /// Horizontal MP position at the start, m. The bases start around it.
    pub mp_xy: [f64; 2],
    /// Circumradius of the square the bases start in, m (default [`NOMINAL_RADIUS_M`]).
    #[serde(default = "default_radius")]
    pub radius_m: f64,
    /// Explicit base positions `[x, y]`, m, overriding the square (base 1 first).
    #[serde(default)]
    pub bases_xy: Option<[[f64; 2]; NUM_BASES]>,
}

fn default_radius() -> f64 {
    NOMINAL_RADIUS_M
}

/// Target trajectory of the MP: a polyline travelled at constant speed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Trajectory {
    /// Waypoints `[x, y]` or `[x, y, z]`, m. Without z the target height is the nominal hanging
    /// height of the initial square.
    pub waypoints: Vec<Vec<f64>>,
    /// Speed along the path, m/s.
    pub speed_mps: f64,
}

/// One cylinder obstacle and its timed path.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// Diameter `d_o`, m.
    pub diameter_m: f64,
    /// Height `h_o`, m.
    pub height_m: f64,
    /// Piecewise-linear path of the bottom centre; before the first time it stands at the first
    /// point, after the last it holds the last point. Two equal consecutive points make it wait.
    pub path: Vec<PathPoint>,
}

/// A timed point of an obstacle path.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathPoint {
    /// Time, s, from the start of the run.
    pub t_s: f64,
    /// Position of the bottom centre `[x, y]`, m.
    pub xy: [f64; 2],
}

/// Motion-capture emulation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MocapSpec {
    /// Standard deviation of Gaussian position noise on every marker, m.
    pub noise_std_m: f64,
    /// Probability that one body is missing from one frame (its last value is repeated), 0..1.
    pub dropout_prob: f64,
    /// Delay between the true state and the published one, s (rounded to control periods).
    pub latency_s: f64,
}

impl Default for MocapSpec {
    fn default() -> Self {
        Self {
            noise_std_m: 0.0,
            dropout_prob: 0.0,
            latency_s: 0.0,
        }
    }
}

impl ObstacleSpec {
    /// Position of the bottom centre at time `t_s` (piecewise linear, held at both ends).
    pub fn position_at(&self, t_s: f64) -> DVec3 {
        let p = &self.path;
        let xy = if t_s <= p[0].t_s {
            DVec2::from(p[0].xy)
        } else if let Some(k) = p.windows(2).position(|w| t_s < w[1].t_s) {
            let (a, b) = (p[k], p[k + 1]);
            let s = (t_s - a.t_s) / (b.t_s - a.t_s);
            DVec2::from(a.xy).lerp(DVec2::from(b.xy), s)
        } else {
            DVec2::from(p[p.len() - 1].xy)
        };
        xy.extend(0.0)
    }

    /// The time after which the obstacle no longer moves, s.
    pub fn stops_at_s(&self) -> f64 {
        self.path.last().map_or(0.0, |p| p.t_s)
    }

    /// The fastest it moves along its path, m/s (0 for one that stands).
    pub fn top_speed_mps(&self) -> f64 {
        self.path
            .windows(2)
            .filter(|w| w[1].t_s > w[0].t_s)
            .map(|w| (DVec2::from(w[1].xy) - DVec2::from(w[0].xy)).length() / (w[1].t_s - w[0].t_s))
            .fold(0.0, f64::max)
    }
}

impl Scenario {
    /// Reads, parses and validates a scenario file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        crate::error::read_toml(path, Self::validate)
    }

    /// Parses and validates scenario text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        crate::error::parse_toml(text, origin, Self::validate)
    }

    /// Checks every field; the error names it as a dotted path.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.name.trim().is_empty() {
            return Err(ConfigError::invalid("name", "\"\"", "must not be empty"));
        }
        check_positive("duration_s", self.duration_s)?;
        self.params.validate().map_err(|e| match e {
            ConfigError::Invalid {
                field,
                value,
                reason,
            } => ConfigError::Invalid {
                field: format!("params.{field}"),
                value,
                reason,
            },
            other => other,
        })?;
        let robot = &self.params.robot;
        for (k, v) in self.initial.mp_xy.iter().enumerate() {
            check_finite(&format!("initial.mp_xy[{k}]"), *v)?;
        }
        check_range(
            "initial.radius_m",
            self.initial.radius_m,
            0.0,
            robot.cable_length_m,
        )?;
        if let Some(b) = &self.initial.bases_xy {
            for (i, xy) in b.iter().enumerate() {
                for (k, v) in xy.iter().enumerate() {
                    check_finite(&format!("initial.bases_xy[{i}][{k}]"), *v)?;
                }
            }
        }
        let w = &self.trajectory.waypoints;
        if w.is_empty() {
            return Err(ConfigError::invalid(
                "trajectory.waypoints",
                "[]",
                "needs at least one waypoint",
            ));
        }
        for (i, p) in w.iter().enumerate() {
            let field = format!("trajectory.waypoints[{i}]");
            if !(p.len() == 2 || p.len() == 3) {
                return Err(ConfigError::invalid(
                    field,
                    format!("{p:?}"),
                    "must be [x, y] or [x, y, z]",
                ));
            }
            for v in p {
                check_finite(&field, *v)?;
            }
            if let Some(&z) = p.get(2)
                && !(z > robot.anchor_height_m - robot.cable_length_m && z < robot.anchor_height_m)
            {
                return Err(ConfigError::invalid(
                    field,
                    format!("{p:?}"),
                    format!(
                        "z must lie in ({}, {}): the MP hangs below the anchors on {} m cables",
                        robot.anchor_height_m - robot.cable_length_m,
                        robot.anchor_height_m,
                        robot.cable_length_m
                    ),
                ));
            }
        }
        check_positive("trajectory.speed_mps", self.trajectory.speed_mps)?;
        for (j, o) in self.obstacles.iter().enumerate() {
            check_positive(&format!("obstacles[{j}].diameter_m"), o.diameter_m)?;
            check_positive(&format!("obstacles[{j}].height_m"), o.height_m)?;
            if o.path.is_empty() {
                return Err(ConfigError::invalid(
                    format!("obstacles[{j}].path"),
                    "[]",
                    "needs at least one point",
                ));
            }
            let mut last_t = f64::NEG_INFINITY;
            for (k, p) in o.path.iter().enumerate() {
                let field = format!("obstacles[{j}].path[{k}]");
                check_non_negative(&format!("{field}.t_s"), p.t_s)?;
                if p.t_s <= last_t {
                    return Err(ConfigError::invalid(
                        format!("{field}.t_s"),
                        p.t_s,
                        format!("times must increase (previous point at {last_t} s)"),
                    ));
                }
                last_t = p.t_s;
                for (c, v) in p.xy.iter().enumerate() {
                    check_finite(&format!("{field}.xy[{c}]"), *v)?;
                }
            }
        }
        check_non_negative("mocap.noise_std_m", self.mocap.noise_std_m)?;
        check_range("mocap.dropout_prob", self.mocap.dropout_prob, 0.0, 1.0)?;
        check_non_negative("mocap.latency_s", self.mocap.latency_s)?;
        Ok(())
    }

    /// Initial base positions (z = 0), base 1 first.
    pub fn initial_bases(&self) -> [DVec3; NUM_BASES] {
        match &self.initial.bases_xy {
            Some(b) => b.map(|xy| DVec2::from(xy).extend(0.0)),
            None => nominal_bases(DVec2::from(self.initial.mp_xy), self.initial.radius_m),
        }
    }

    /// Target height used for `[x, y]` waypoints: the hanging height of the initial square.
    pub fn default_target_z_m(&self) -> f64 {
        nominal_target_z(&self.params.robot, self.initial.radius_m)
    }

    /// The target trajectory as a polyline.
    pub fn path(&self) -> crate::path::Polyline {
        crate::path::Polyline::new(self.waypoints())
    }

    /// The waypoints as 3-D points, m, F_I.
    pub fn waypoints(&self) -> Vec<DVec3> {
        let z = self.default_target_z_m();
        self.trajectory
            .waypoints
            .iter()
            .map(|p| DVec3::new(p[0], p[1], p.get(2).copied().unwrap_or(z)))
            .collect()
    }
}

/// Hanging height of the MP under bases on a circle of radius `r_m`, m.
pub fn nominal_target_z(robot: &RobotParams, r_m: f64) -> f64 {
    robot
        .hanging_height_m(r_m)
        .unwrap_or(robot.anchor_height_m - robot.cable_length_m)
}

#[cfg(test)]
mod tests {
    use super::*;

    const LOW: &str = r#"
name = "low-obstacle"
duration_s = 40.0
seed = 1
[initial]
mp_xy = [0.0, 0.0]
[trajectory]
waypoints = [[0.0, 0.0], [3.0, 0.0]]
speed_mps = 0.05
[[obstacles]]
diameter_m = 0.32
height_m = 0.33
path = [{ t_s = 0.0, xy = [1.5, 1.2] }, { t_s = 8.0, xy = [1.5, 0.0] }]
"#;

    #[test]
    fn issue_example_parses_with_defaults() {
        let s = Scenario::from_toml_str(LOW, "low.toml").unwrap();
        assert_eq!(s.obstacles.len(), 1);
        assert_eq!(s.params, Params::default());
        // z_m = 0.9 - sqrt(0.49 - 0.29^2) = 0.9 - 0.63710 = 0.26290
        assert!((s.default_target_z_m() - 0.262_897).abs() < 1e-5);
        let o = &s.obstacles[0];
        assert_eq!(o.position_at(-1.0), DVec3::new(1.5, 1.2, 0.0));
        assert!((o.position_at(4.0) - DVec3::new(1.5, 0.6, 0.0)).length() < 1e-12);
        assert_eq!(o.position_at(100.0), DVec3::new(1.5, 0.0, 0.0));
        // 1.2 m in 8 s.
        assert!((o.top_speed_mps() - 0.15).abs() < 1e-12);
        let b = s.initial_bases();
        assert!((b[0] - DVec3::new(0.205_061, 0.205_061, 0.0)).length() < 1e-5);
    }

    #[test]
    fn unknown_key_names_line_and_key() {
        let text = LOW.replace("speed_mps = 0.05", "speed_mps = 0.05\nsped = 1");
        let e = Scenario::from_toml_str(&text, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("x.toml:"), "{e}");
        assert!(e.contains("line 10") && e.contains("sped"), "{e}");
    }

    #[test]
    fn bad_value_names_file_line_and_field() {
        let text = LOW.replace("diameter_m = 0.32", "diameter_m = -0.32");
        let e = Scenario::from_toml_str(&text, "x.toml")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "x.toml:11: obstacles[0].diameter_m = -0.32: must be a finite number > 0"
        );
        let text = LOW.replace("xy = [1.5, 0.0]", "xy = [nan, 0.0]");
        let e = Scenario::from_toml_str(&text, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("x.toml:13: obstacles[0].path[1].xy[0] = NaN"),
            "{e}"
        );
        let text = LOW.replace("t_s = 8.0", "t_s = 0.0");
        let e = Scenario::from_toml_str(&text, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("obstacles[0].path[1].t_s") && e.contains("increase"),
            "{e}"
        );
    }

    #[test]
    fn parameter_overrides_are_validated_under_their_path() {
        let text = format!("{LOW}\n[params.robot]\ncable_length_m = -0.7\n");
        let e = Scenario::from_toml_str(&text, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("x.toml:16: params.robot.cable_length_m = -0.7"),
            "{e}"
        );
    }

    #[test]
    fn missing_file_names_it() {
        let e = Scenario::from_file(Path::new("/nonexistent/s.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/s.toml"), "{e}");
    }
}
