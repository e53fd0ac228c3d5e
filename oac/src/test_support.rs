//! Small fixtures shared by the unit tests.

use cdpr_proto::msg::{ObstacleState, SCHEMA_VERSION, StateSnapshot};
use glam::{DVec2, DVec3};

/// The MP's height in [`snapshot`], m.
pub const Z_M: f64 = 0.262_897;

/// Four anchors at height `h` on the nominal square of circumradius `r` around the origin.
pub fn square_anchors(r: f64, h: f64) -> Vec<DVec3> {
    cdpr_proto::frames::nominal_bases(DVec2::ZERO, r)
        .iter()
        .map(|p| DVec3::new(p.x, p.y, h))
        .collect()
}

/// A cylinder of diameter `d` and height `h` standing at `(x, y)`, id 0.
pub fn obstacle(x: f64, y: f64, d: f64, h: f64) -> ObstacleState {
    ObstacleState {
        id: 0,
        p: DVec3::new(x, y, 0.0),
        diameter_m: d,
        height_m: h,
    }
}

/// Obstacle `id`, 0.3 m across and 0.5 m high, standing at `(x, y)`.
pub fn obstacle_at(id: u32, x: f64, y: f64) -> ObstacleState {
    ObstacleState {
        id,
        ..obstacle(x, y, 0.3, 0.5)
    }
}

/// A snapshot of the MP at (1, 2, [`Z_M`]) with these bases and obstacles.
pub fn snapshot(bases: [DVec3; 4], obstacles: Vec<ObstacleState>) -> StateSnapshot {
    StateSnapshot {
        schema: SCHEMA_VERSION,
        seq: 0,
        t_s: 0.0,
        mp: DVec3::new(1.0, 2.0, Z_M),
        bases,
        obstacles,
    }
}
