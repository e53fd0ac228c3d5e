//! Closed-form geometry of cables and cylinders, used by the costs (eq. 12) and as an
//! independent reference for the dynamic model's equilibrium.

use glam::{DVec2, DVec3};

/// The lowest point inside every ball `|x - c_k| <= r` (the static equilibrium of a point mass
/// hanging from pull-only cables of length `r` attached at `c_k`), or `None` if the balls have
/// no common point.
///
/// The minimum of `z` over an intersection of balls has one, two or three active constraints
/// (KKT in 3-D), so it is one of: the bottom of one ball, the lowest point of the circle where two
/// spheres meet, or a point where three spheres meet. We enumerate those candidates and keep the
/// lowest feasible one. This is exact, and independent of the dynamic model in
/// [`crate::platform`], which it checks.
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

#[cfg(test)]
mod tests {
    use super::*;

    fn square(r: f64, h: f64) -> Vec<DVec3> {
        crate::tests_support::square_anchors(r, h)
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
}
