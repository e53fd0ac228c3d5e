//! Closed-form geometry shared by the model, the controllers and the simulator: the lowest
//! point inside the cable spheres (the static equilibrium, which the tracking controller and the
//! simulator's tests use), cable-cylinder contact (eq. 12), and the shortest path round a disk
//! in the plane (tangent, arc, tangent), which the scripted teacher steers along and the
//! training's shaping measures.

use std::f64::consts::TAU;

use glam::{DVec2, DVec3};

/// The lowest point inside every ball `|x - c_k| <= r` (the static equilibrium of a point mass
/// hanging from pull-only cables of length `r` attached at `c_k`), or `None` if the balls have
/// no common point.
///
/// The minimum of `z` over an intersection of balls has one, two or three active constraints
/// (KKT in 3-D), so it is one of: the bottom of one ball, the lowest point of the circle where two
/// spheres meet, or a point where three spheres meet. We enumerate those candidates and keep the
/// lowest feasible one. This is exact, and independent of the simulator's dynamic
/// model (`cdpr_sim::platform`), which it checks.
pub fn lowest_point_in_balls(centres: &[DVec3], r: f64) -> Option<DVec3> {
    let tol = 1e-9 * r.max(1.0);
    let feasible = |p: DVec3| centres.iter().all(|c| (p - *c).length() <= r + tol);
    let mut best: Option<DVec3> = None;
    let mut consider = |p: DVec3| {
        if p.is_finite() && feasible(p) && best.is_none_or(|b| p.z < b.z) {
            best = Some(p);
        }
    };
    let n = centres.len();
    for c in centres {
        consider(*c - DVec3::Z * r);
    }
    for i in 0..n {
        for j in i + 1..n {
            if let Some(p) = lowest_on_sphere_circle(centres[i], centres[j], r) {
                consider(p);
            }
            for k in j + 1..n {
                for p in three_sphere_points(centres[i], centres[j], centres[k], r)
                    .into_iter()
                    .flatten()
                {
                    consider(p);
                }
            }
        }
    }
    best
}

/// Lowest point of the circle where two spheres of radius `r` around `a` and `b` meet.
fn lowest_on_sphere_circle(a: DVec3, b: DVec3, r: f64) -> Option<DVec3> {
    let ab = b - a;
    let d = ab.length();
    if d < 1e-12 || d > 2.0 * r {
        return None;
    }
    let n = ab / d;
    let centre = a + 0.5 * ab;
    let rho = (r * r - 0.25 * d * d).max(0.0).sqrt();
    // Direction of steepest descent within the circle's plane.
    let down = -DVec3::Z + n.z * n;
    let len = down.length();
    if len < 1e-12 {
        return None;
    }
    Some(centre + rho * down / len)
}

/// The (up to two) points where three spheres of radius `r` meet (trilateration).
fn three_sphere_points(p1: DVec3, p2: DVec3, p3: DVec3, r: f64) -> [Option<DVec3>; 2] {
    // Points equidistant (= r) from p1, p2, p3 lie on the line through the circumcentre of the
    // triangle, normal to its plane.
    let u = p2 - p1;
    let v = p3 - p1;
    let normal = u.cross(v);
    let nn = normal.length_squared();
    if nn < 1e-18 {
        return [None, None];
    }
    // Circumcentre relative to p1: ((|u|^2 v - |v|^2 u) x (u x v)) / (2 |u x v|^2).
    let cc = (u.length_squared() * v - v.length_squared() * u).cross(normal) / (2.0 * nn);
    let h2 = r * r - cc.length_squared();
    if h2 < 0.0 {
        return [None, None];
    }
    let h = h2.sqrt();
    let nrm = normal / nn.sqrt();
    let c = p1 + cc;
    [Some(c + h * nrm), Some(c - h * nrm)]
}

/// Whether the segment `a`-`b` touches the solid vertical cylinder standing at `base`
/// (centre of its bottom face) with radius `radius` and height `height`.
///
/// Exact: clip the segment to the slab `base.z <= z <= base.z + height`, then the clipped piece
/// touches the cylinder iff its horizontal projection comes within `radius` of the axis.
pub fn segment_hits_vertical_cylinder(
    a: DVec3,
    b: DVec3,
    base: DVec3,
    radius: f64,
    height: f64,
) -> bool {
    let (z0, z1) = (base.z, base.z + height);
    let dz = b.z - a.z;
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    if dz.abs() < 1e-15 {
        if a.z < z0 || a.z > z1 {
            return false;
        }
    } else {
        let (ta, tb) = ((z0 - a.z) / dz, (z1 - a.z) / dz);
        t0 = t0.max(ta.min(tb));
        t1 = t1.min(ta.max(tb));
        if t0 > t1 {
            return false;
        }
    }
    let axis = base.truncate();
    let pa = a.truncate().lerp(b.truncate(), t0);
    let pb = a.truncate().lerp(b.truncate(), t1);
    point_segment_distance_2d(axis, pa, pb) <= radius
}

/// Distance from point `p` to segment `a`-`b` in the plane.
pub fn point_segment_distance_2d(p: DVec2, a: DVec2, b: DVec2) -> f64 {
    (a.lerp(b, cdpr_proto::path::closest_on_segment_2d(p, a, b)) - p).length()
}

/// The angle swept about a disk's centre `c` going from `p` to `t` on `side` (+1
/// counter-clockwise, -1 clockwise; `None`: the shorter way), rad, signed (counter-clockwise
/// positive), and the side taken.
pub fn swept_angle(p: DVec2, t: DVec2, c: DVec2, side: Option<f64>) -> (f64, f64) {
    let short = (p - c).angle_to(t - c);
    let side = side.unwrap_or(if short >= 0.0 { 1.0 } else { -1.0 });
    let ang = if side * short >= 0.0 {
        short
    } else {
        short + side * TAU
    };
    (ang, side)
}

/// The shortest path in the plane from `p` to `t` that keeps out of the disk of centre `c` and
/// radius `r`, going round it on `side` (+1 counter-clockwise, -1 clockwise) through the angle
/// `swept` about the centre (rad, [`swept_angle`]), for `p` outside the disk: along the tangent
/// from `p`, round the arc, along the tangent to `t`. Returns the direction of the first
/// tangent (unit, or zero) and the path's length, m.
///
/// With `d_p = |p - c|`, `d_t = |t - c|` and `phi` the swept angle:
/// `L = sqrt(d_p^2 - r^2) + sqrt(d_t^2 - r^2) + r max(0, |phi| - acos(r / d_p) - acos(r / d_t))`.
pub fn tangent_arc_tangent(
    p: DVec2,
    t: DVec2,
    c: DVec2,
    r: f64,
    side: f64,
    swept: f64,
) -> (DVec2, f64) {
    let pc = p - c;
    let dp = pc.length();
    let ang = swept;
    let beta = (r / dp).clamp(-1.0, 1.0).acos();
    let q = c + DVec2::from_angle(side * beta).rotate(pc / dp) * r;
    let dt = (t - c).length();
    let (tp, tt) = (
        (dp * dp - r * r).max(0.0).sqrt(),
        (dt * dt - r * r).max(0.0).sqrt(),
    );
    let arc = (ang.abs() - beta - (r / dt).clamp(-1.0, 1.0).acos()).max(0.0);
    ((q - p).normalize_or_zero(), tp + tt + r * arc)
}

/// Length of the shortest path from `p` to `t` that stays outside the disk of centre `c` and
/// radius `r` (shrunk so that `t` lies outside it; a `p` inside first goes radially out): the
/// shaping potential's distance in training.
pub fn geodesic_around_disk(p: DVec2, t: DVec2, c: DVec2, r: f64) -> f64 {
    let r = r.min(0.999 * (t - c).length());
    if r <= 1e-9 {
        return (t - p).length();
    }
    let dp = (p - c).length();
    let mut p = p;
    let mut inside = 0.0;
    if dp < r {
        let dir = if dp > 1e-12 {
            (p - c) / dp
        } else {
            (t - c).normalize()
        };
        inside = r - dp;
        p = c + dir * r;
    }
    if point_segment_distance_2d(c, p, t) >= r * (1.0 - 1e-9) {
        return inside + (t - p).length();
    }
    let (swept, side) = swept_angle(p, t, c, None);
    inside + tangent_arc_tangent(p, t, c, r, side, swept).1
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(r: f64, h: f64) -> Vec<DVec3> {
        crate::test_support::square_anchors(r, h)
    }

    #[test]
    fn symmetric_square_hangs_at_the_closed_form_height() {
        // z = 0.9 - sqrt(0.49 - 0.29^2) = 0.262897
        let p = lowest_point_in_balls(&square(0.29, 0.9), 0.7).unwrap();
        assert!(p.truncate().length() < 1e-9);
        assert!((p.z - 0.262_897_18).abs() < 1e-7, "{p}");
    }

    #[test]
    fn one_far_anchor_leaves_its_cable_slack_and_others_decide() {
        // Three anchors close together and one pulled in: the MP hangs below the three.
        let mut c = square(0.29, 0.9);
        c[0] = DVec3::new(0.05, 0.05, 0.9);
        let p = lowest_point_in_balls(&c, 0.7).unwrap();
        assert!((p - c[0]).length() < 0.7 - 1e-3, "cable 1 should be slack");
        // The three remaining cables are taut.
        for a in &c[1..] {
            assert!(((p - *a).length() - 0.7).abs() < 1e-9);
        }
    }

    #[test]
    fn balls_too_far_apart_have_no_common_point() {
        let c = vec![DVec3::new(0.0, 0.0, 0.9), DVec3::new(1.5, 0.0, 0.9)];
        assert!(lowest_point_in_balls(&c, 0.7).is_none());
    }

    #[test]
    fn two_balls_give_the_bottom_of_their_circle() {
        // Centres 0.8 apart: circle radius sqrt(0.49 - 0.16) = 0.574456 under the midpoint.
        let c = vec![DVec3::new(-0.4, 0.0, 0.9), DVec3::new(0.4, 0.0, 0.9)];
        let p = lowest_point_in_balls(&c, 0.7).unwrap();
        assert!(
            (p - DVec3::new(0.0, 0.0, 0.9 - 0.574_456_26)).length() < 1e-7,
            "{p}"
        );
    }

    #[test]
    fn segment_cylinder_cases() {
        let base = DVec3::new(1.0, 0.0, 0.0);
        // Passes through the side.
        assert!(segment_hits_vertical_cylinder(
            DVec3::new(0.0, 0.0, 0.1),
            DVec3::new(2.0, 0.0, 0.1),
            base,
            0.16,
            0.33
        ));
        // Passes above the top.
        assert!(!segment_hits_vertical_cylinder(
            DVec3::new(0.0, 0.0, 0.4),
            DVec3::new(2.0, 0.0, 0.5),
            base,
            0.16,
            0.33
        ));
        // Slanted cable that enters the slab only beside the cylinder: from (0.5, 0, 0.3) up to
        // (0.5, 0, 0.9), 0.5 m from the axis.
        assert!(!segment_hits_vertical_cylinder(
            DVec3::new(0.5, 0.0, 0.3),
            DVec3::new(0.5, 0.0, 0.9),
            base,
            0.16,
            0.33
        ));
        // Slanted cable that dips into the top: from (1.0, 0, 0.3) to (1.5, 0, 0.9).
        assert!(segment_hits_vertical_cylinder(
            DVec3::new(1.0, 0.0, 0.3),
            DVec3::new(1.5, 0.0, 0.9),
            base,
            0.16,
            0.33
        ));
    }

    #[test]
    fn path_round_a_unit_disk_is_two_tangents_and_a_quarter_arc() {
        // p = (-2, 0), t = (2, 0), unit disk at the origin: each tangent sqrt(4 - 1) = 1.732051,
        // swept angle pi, each tangent point acos(1/2) = pi/3 off the axis: arc pi/3.
        let (p, t) = (DVec2::new(-2.0, 0.0), DVec2::new(2.0, 0.0));
        let (swept, side) = swept_angle(p, t, DVec2::ZERO, Some(1.0));
        assert!((swept.abs() - std::f64::consts::PI).abs() < 1e-12);
        let (dir, len) = tangent_arc_tangent(p, t, DVec2::ZERO, 1.0, side, swept);
        let expected = 2.0 * 3f64.sqrt() + std::f64::consts::PI / 3.0;
        assert!((len - expected).abs() < 1e-12, "{len}");
        // Counter-clockwise about the centre from (-2, 0) is downwards: the first tangent
        // points to the lower tangent point (-1/2, -sqrt(3)/2).
        assert!(dir.y < 0.0 && dir.x > 0.0, "{dir}");
        let (swept, side) = swept_angle(p, t, DVec2::ZERO, Some(-1.0));
        let (other_dir, other) = tangent_arc_tangent(p, t, DVec2::ZERO, 1.0, side, swept);
        assert!((other - expected).abs() < 1e-12);
        assert!(other_dir.y > 0.0, "{other_dir}");
    }

    #[test]
    fn the_shorter_way_round_is_taken_without_a_side() {
        // t is a quarter turn counter-clockwise from p: the long way sweeps 3/2 pi.
        let (p, t) = (DVec2::new(2.0, 0.0), DVec2::new(0.0, 2.0));
        let (short, side) = swept_angle(p, t, DVec2::ZERO, None);
        assert_eq!(side, 1.0);
        assert!((short - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let (long, _) = swept_angle(p, t, DVec2::ZERO, Some(-1.0));
        assert!((long + 1.5 * std::f64::consts::PI).abs() < 1e-12);
        let (_, a) = tangent_arc_tangent(p, t, DVec2::ZERO, 1.0, 1.0, short);
        let (_, b) = tangent_arc_tangent(p, t, DVec2::ZERO, 1.0, -1.0, long);
        // Each tangent 1.732051 long, each tangent point pi/3 from its end: arcs of
        // pi/2 - 2 pi/3 (none) and 3/2 pi - 2 pi/3 = 5/6 pi.
        assert!((a - 2.0 * 3f64.sqrt()).abs() < 1e-12, "{a}");
        assert!(
            (b - (2.0 * 3f64.sqrt() + 5.0 / 6.0 * std::f64::consts::PI)).abs() < 1e-12,
            "{b}"
        );
    }
}
