//! Frames of SPEC section 3.
//!
//! `F_I` is the inertial frame (z up, ground at z = 0). `F_M` has its origin at the moving
//! platform and axes parallel to `F_I`, so the change of frame is a pure translation. These two
//! functions are the only place where it happens; names carry the frame (`p_i` in F_I,
//! `p_i_m` in F_M).

use glam::DVec3;

/// Limits a planar vector (a base velocity) to norm `max`, keeping its direction.
#[inline]
pub fn clamp_norm(v: glam::DVec2, max: f64) -> glam::DVec2 {
    let n2 = v.length_squared();
    if n2 > max * max {
        v * (max / n2.sqrt())
    } else {
        v
    }
}

/// Number of mobile bases.
pub const NUM_BASES: usize = 4;

/// Expresses an inertial point `p` in the moving-platform frame of an MP at `p_mp`.
#[inline]
pub fn to_mp_frame(p: DVec3, p_mp: DVec3) -> DVec3 {
    p - p_mp
}

/// Expresses a point `p_m` given in the moving-platform frame of an MP at `p_mp` in `F_I`.
#[inline]
pub fn to_inertial(p_m: DVec3, p_mp: DVec3) -> DVec3 {
    p_m + p_mp
}

/// Anchor `b_i = p_i + [0, 0, eps4]` of a base whose bottom centre is at `p_i`.
#[inline]
pub fn anchor_of(p_i: DVec3, anchor_height_m: f64) -> DVec3 {
    DVec3::new(p_i.x, p_i.y, p_i.z + anchor_height_m)
}

/// Unit direction (in the horizontal plane) of base `i` (0-based) in the nominal square:
/// numbering counter-clockwise seen from above, starting at the front-left (+x, +y) base
/// (SPEC section 3): 45, 135, 225 and 315 degrees.
pub fn nominal_direction(i: usize) -> glam::DVec2 {
    let angle = std::f64::consts::FRAC_PI_4 + i as f64 * std::f64::consts::FRAC_PI_2;
    glam::DVec2::new(angle.cos(), angle.sin())
}

/// Base positions (z = 0) of the nominal square of circumradius `r_m` around `centre_xy`.
pub fn nominal_bases(centre_xy: glam::DVec2, r_m: f64) -> [DVec3; NUM_BASES] {
    std::array::from_fn(|i| (centre_xy + r_m * nominal_direction(i)).extend(0.0))
}

/// The partner of base `i` (0-based) in the cross-product term of eq. 15 (SPEC 10.5): bases
/// 1-2 and 3-4 (1-based) are pairs.
#[inline]
pub fn eq15_partner(i: usize) -> usize {
    i ^ 1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_round_trip_is_identity() {
        let p_mp = DVec3::new(1.2, -0.4, 0.26);
        let p = DVec3::new(-3.0, 2.5, 0.0);
        let p_m = to_mp_frame(p, p_mp);
        // The base is 0.26 m below the MP, 4.2 m behind it.
        assert_eq!(p_m, DVec3::new(-4.2, 2.9, -0.26));
        assert!((to_inertial(p_m, p_mp) - p).length() < 1e-15);
    }

    #[test]
    fn nominal_square_is_numbered_counter_clockwise_from_front_left() {
        let b = nominal_bases(glam::DVec2::new(1.0, 2.0), 2f64.sqrt());
        let expect = [[2.0, 3.0], [0.0, 3.0], [0.0, 1.0], [2.0, 1.0]];
        for (p, e) in b.iter().zip(expect) {
            assert!(
                (p.x - e[0]).abs() < 1e-12 && (p.y - e[1]).abs() < 1e-12,
                "{p:?} vs {e:?}"
            );
            assert_eq!(p.z, 0.0);
        }
        // Pairs of eq. 15 share a side along x.
        assert_eq!([0, 1, 2, 3].map(eq15_partner), [1, 0, 3, 2]);
        assert!((b[0].y - b[eq15_partner(0)].y).abs() < 1e-12);
    }

    #[test]
    fn anchor_is_above_the_base_centre() {
        assert_eq!(
            anchor_of(DVec3::new(0.3, 0.1, 0.0), 0.9),
            DVec3::new(0.3, 0.1, 0.9)
        );
    }
}
