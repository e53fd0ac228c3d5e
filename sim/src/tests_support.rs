//! Small fixtures shared by the unit tests.

use glam::DVec3;

/// Four anchors at height `h` on the nominal square of circumradius `r` around the origin.
pub fn square_anchors(r: f64, h: f64) -> Vec<DVec3> {
    cdpr_proto::frames::nominal_bases(glam::DVec2::ZERO, r)
        .iter()
        .map(|p| DVec3::new(p.x, p.y, h))
        .collect()
}

/// A cylinder of diameter `d` and height `h` standing at `(x, y)`, id 0.
pub fn obstacle(x: f64, y: f64, d: f64, h: f64) -> cdpr_proto::msg::ObstacleState {
    cdpr_proto::msg::ObstacleState {
        id: 0,
        p: DVec3::new(x, y, 0.0),
        diameter_m: d,
        height_m: h,
    }
}
