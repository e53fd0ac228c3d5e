//! The MP's path: the shortest way to the target round the disk about the obstacle, from the
//! MP at the origin of F_M.

use glam::DVec2;

use std::f64::consts::TAU;

use cdpr_oac::geometry::{point_segment_distance_2d, tangent_arc_tangent};

/// The angle the teacher takes as swept about `c` from `p` to `t` on `side` (`None`: the
/// shorter way), rad, and the side. The shorter way is exact ([`cdpr_oac::geometry::swept_angle`]);
/// the longer way is taken as `short - side 2 pi`, which overstates the true `short + side 2 pi`
/// by twice the shorter angle, so that the teacher slows down later on a detour it is committed
/// to the long way round. Kept as it is: the committed policy imitated this teacher.
fn swept(p: DVec2, t: DVec2, c: DVec2, side: Option<f64>) -> (f64, f64) {
    let short = (p - c).angle_to(t - c);
    let side = side.unwrap_or(if short >= 0.0 { 1.0 } else { -1.0 });
    let ang = if side * short >= 0.0 {
        short
    } else {
        short - side * TAU
    };
    (ang, side)
}

/// Direction of the first leg of the shortest path from the origin to `t` outside the disk
/// (`c`, `r`), and the path's length. A start inside the disk first heads out of it.
pub fn path_around_disk(t: DVec2, c: DVec2, r: f64) -> (DVec2, f64) {
    path_around_disk_on(t, c, r, None)
}

/// [`path_around_disk`] going round on a given side (+1: counter-clockwise about `c`, -1:
/// clockwise; `None`: the shorter one).
pub fn path_around_disk_on(t: DVec2, c: DVec2, r: f64, side: Option<f64>) -> (DVec2, f64) {
    let p = DVec2::ZERO;
    let straight = t.length();
    let dir_t = t.normalize_or_zero();
    if r <= 1e-9 || point_segment_distance_2d(c, p, t) >= r {
        return (dir_t, straight);
    }
    let pc = p - c;
    let dp = pc.length();
    let (ang, side) = swept(p, t, c, side);
    if dp > r {
        return tangent_arc_tangent(p, t, c, r, side, ang);
    }
    if t.dot(pc) >= 0.0 {
        // Inside, but the target lies away from the obstacle: straight there.
        return (dir_t, straight);
    }
    // Inside: out along the normal, turning towards the way round.
    let n = if dp > 1e-12 { pc / dp } else { -dir_t };
    let tangent = n.perp() * side;
    let depth = (r - dp) / r;
    let dir = (n * (0.5 + 2.0 * depth) + tangent).normalize();
    let rest = (r - dp) + r * ang.abs() + (t - c).length().max(r) - r;
    (dir, rest)
}
