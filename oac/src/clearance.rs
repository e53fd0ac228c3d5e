//! Signed clearances between the robot's bodies and an obstacle cylinder, with their
//! gradients: what the safety shield linearises each period.
//!
//! The bodies are those of the simulator's collision model (SPEC section 4): a base is an
//! axis-aligned box standing on the ground (its bar stands inside its footprint, so the box's
//! footprint covers it against any obstacle standing on the ground), the MP a ball, a cable the
//! segment from its anchor to the MP, an obstacle a vertical cylinder standing on the ground.
//! Distances are signed (negative inside) and exact; each comes with its gradient with respect
//! to the body's position, the direction in which the clearance grows fastest.

use glam::{DVec2, DVec3};

/// Signed distance from an axis-aligned rectangle (centre `c`, half sizes `half`) to a disk
/// (centre `o`, radius `r`), m, and its gradient with respect to `c`.
pub fn rect_disk(c: DVec2, half: DVec2, o: DVec2, r: f64) -> (f64, DVec2) {
    let d = c - o;
    let excess = d.abs() - half;
    if excess.x > 0.0 || excess.y > 0.0 {
        let out = excess.max(DVec2::ZERO);
        let len = out.length();
        let g = DVec2::new(d.x.signum() * out.x, d.y.signum() * out.y) / len;
        (len - r, g)
    } else if excess.x > excess.y {
        // The disk's centre is inside the rectangle: leave by the nearer side.
        (excess.x - r, DVec2::new(d.x.signum(), 0.0))
    } else {
        (excess.y - r, DVec2::new(0.0, d.y.signum()))
    }
}

/// Signed distance between two equal axis-aligned rectangles of full sizes `size` whose centres
/// differ by `d` (first minus second), m, and its gradient with respect to the first centre.
pub fn rect_rect(d: DVec2, size: DVec2) -> (f64, DVec2) {
    let excess = d.abs() - size;
    let sign = DVec2::new(
        if d.x >= 0.0 { 1.0 } else { -1.0 },
        if d.y >= 0.0 { 1.0 } else { -1.0 },
    );
    if excess.x > 0.0 || excess.y > 0.0 {
        let out = excess.max(DVec2::ZERO);
        let len = out.length();
        (len, sign * out / len)
    } else if excess.x > excess.y {
        (excess.x, DVec2::new(sign.x, 0.0))
    } else {
        (excess.y, DVec2::new(0.0, sign.y))
    }
}

/// Signed distance from the point `q` to the solid vertical cylinder standing at `base` (centre
/// of its bottom face) with radius `r` and height `h`, m, and its gradient with respect to `q`.
/// Points below the ground are measured as if on it (nothing of the robot goes there).
pub fn point_cylinder(q: DVec3, base: DVec3, r: f64, h: f64) -> (f64, DVec3) {
    let rel = (q - base).truncate();
    let rho = rel.length();
    let radial_dir = if rho > 1e-12 { rel / rho } else { DVec2::X };
    let radial = rho - r;
    let above = q.z - (base.z + h);
    if radial > 0.0 && above > 0.0 {
        let len = (radial * radial + above * above).sqrt();
        (len, (radial_dir * radial).extend(above) / len)
    } else if radial > 0.0 {
        (radial, radial_dir.extend(0.0))
    } else if above > 0.0 {
        (above, DVec3::Z)
    } else if radial > above {
        (radial, radial_dir.extend(0.0))
    } else {
        (above, DVec3::Z)
    }
}

/// Signed distance from the segment `a`-`b` to the cylinder of [`point_cylinder`], m; the
/// parameter `s` in [0, 1] of the nearest point `a + s (b - a)`; and the gradient of the
/// distance with respect to that point.
///
/// The signed distance to a convex body is convex along any line, so a golden-section search
/// over `s` finds its minimum (to about 1e-9 of the segment's length).
pub fn segment_cylinder(a: DVec3, b: DVec3, base: DVec3, r: f64, h: f64) -> (f64, f64, DVec3) {
    let f = |s: f64| point_cylinder(a + (b - a) * s, base, r, h).0;
    const INV_PHI: f64 = 0.618_033_988_749_894_8;
    let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
    let mut x1 = hi - INV_PHI * (hi - lo);
    let mut x2 = lo + INV_PHI * (hi - lo);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..44 {
        if f1 <= f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - INV_PHI * (hi - lo);
            f1 = f(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + INV_PHI * (hi - lo);
            f2 = f(x2);
        }
    }
    // The ends are candidates too (the search brackets interior minima).
    let mut best = 0.5 * (lo + hi);
    let mut fb = f(best);
    for s in [0.0, 1.0] {
        let fs = f(s);
        if fs < fb {
            best = s;
            fb = fs;
        }
    }
    let (d, g) = point_cylinder(a + (b - a) * best, base, r, h);
    (d, best, g)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rectangle_and_disk() {
        let half = DVec2::new(0.15, 0.10);
        // Disk 0.3 m to the right of the box's centre, radius 0.1: face at 0.15, gap 0.05.
        let (d, g) = rect_disk(DVec2::ZERO, half, DVec2::new(0.3, 0.0), 0.1);
        assert!((d - 0.05).abs() < 1e-12 && (g - DVec2::new(-1.0, 0.0)).length() < 1e-12);
        // Off the corner.
        let (d, g) = rect_disk(DVec2::ZERO, half, DVec2::new(0.15 + 0.3, 0.10 + 0.4), 0.1);
        assert!((d - 0.4).abs() < 1e-12, "{d}");
        assert!((g - DVec2::new(-0.6, -0.8)).length() < 1e-12);
        // Centre inside: negative, out by the nearer side (y: 0.10 - 0.05).
        let (d, g) = rect_disk(DVec2::ZERO, half, DVec2::new(0.0, 0.05), 0.1);
        assert!((d - (-0.05 - 0.1)).abs() < 1e-12 && g == DVec2::new(0.0, -1.0));
    }

    #[test]
    fn two_rectangles() {
        let size = DVec2::new(0.30, 0.20);
        let (d, g) = rect_rect(DVec2::new(0.41, 0.0), size);
        assert!((d - 0.11).abs() < 1e-12 && g == DVec2::new(1.0, 0.0));
        let (d, _) = rect_rect(DVec2::new(-0.33, 0.24), size);
        assert!((d - (0.03f64.hypot(0.04))).abs() < 1e-12);
        let (d, g) = rect_rect(DVec2::new(0.29, 0.05), size);
        assert!((d + 0.01).abs() < 1e-12 && g == DVec2::new(1.0, 0.0));
    }

    #[test]
    fn point_and_segment_to_cylinder() {
        let base = DVec3::new(1.0, 0.0, 0.0);
        let (d, g) = point_cylinder(DVec3::new(1.0, 0.0, 0.5), base, 0.15, 0.33);
        assert!((d - 0.17).abs() < 1e-12 && g == DVec3::Z);
        let (d, _) = point_cylinder(DVec3::new(1.45, 0.0, 0.73), base, 0.15, 0.33);
        assert!((d - 0.5).abs() < 1e-12);
        let (d, g) = point_cylinder(DVec3::new(1.0, 0.5, 0.1), base, 0.15, 0.33);
        assert!((d - 0.35).abs() < 1e-12 && (g - DVec3::Y).length() < 1e-12);
        // A cable from an anchor above, past the cylinder's top edge.
        let a = DVec3::new(0.5, 0.0, 0.9);
        let b = DVec3::new(1.5, 0.0, 0.3);
        let (d, s, _) = segment_cylinder(a, b, base, 0.15, 0.33);
        // Brute force over the segment.
        let brute = (0..=100_000)
            .map(|k| point_cylinder(a + (b - a) * (k as f64 / 1e5), base, 0.15, 0.33).0)
            .fold(f64::INFINITY, f64::min);
        assert!((d - brute).abs() < 1e-6, "{d} vs {brute}");
        assert!(s > 0.0 && s < 1.0);
        // Through the cylinder: negative.
        let (d, _, _) = segment_cylinder(
            DVec3::new(0.5, 0.0, 0.2),
            DVec3::new(1.5, 0.0, 0.2),
            base,
            0.15,
            0.33,
        );
        assert!(d < -0.1, "{d}");
    }
}
