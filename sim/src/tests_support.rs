//! Small fixtures shared by the unit tests.

use glam::DVec3;

/// Four anchors at height `h` on the nominal square of circumradius `r` around the origin.
pub fn square_anchors(r: f64, h: f64) -> Vec<DVec3> {
    cdpr_proto::frames::nominal_bases(glam::DVec2::ZERO, r)
        .iter()
        .map(|p| DVec3::new(p.x, p.y, h))
        .collect()
}
