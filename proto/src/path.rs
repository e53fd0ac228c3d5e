//! A polyline travelled by arc length: the target trajectory of the MP.

use glam::{DVec2, DVec3};

/// A polyline with its cumulative arc length.
#[derive(Debug, Clone, PartialEq)]
pub struct Polyline {
    points: Vec<DVec3>,
    cumulative_m: Vec<f64>,
}

impl Polyline {
    /// A polyline through `points` (at least one).
    ///
    /// # Panics
    /// If `points` is empty (scenario validation refuses that before).
    pub fn new(points: Vec<DVec3>) -> Self {
        assert!(!points.is_empty(), "a polyline needs at least one point");
        let mut cumulative_m = Vec::with_capacity(points.len());
        let mut s = 0.0;
        cumulative_m.push(0.0);
        for w in points.windows(2) {
            s += (w[1] - w[0]).length();
            cumulative_m.push(s);
        }
        Self {
            points,
            cumulative_m,
        }
    }

    /// Total length, m.
    pub fn length_m(&self) -> f64 {
        *self.cumulative_m.last().expect("non-empty")
    }

    /// The vertices.
    pub fn points(&self) -> &[DVec3] {
        &self.points
    }

    /// Last vertex.
    pub fn end(&self) -> DVec3 {
        *self.points.last().expect("non-empty")
    }

    /// The point at arc length `s_m`, clamped to the ends.
    pub fn point_at(&self, s_m: f64) -> DVec3 {
        if self.points.len() == 1 || s_m <= 0.0 {
            return self.points[0];
        }
        let k = self.cumulative_m.partition_point(|&c| c <= s_m);
        if k >= self.points.len() {
            return self.end();
        }
        let (s0, s1) = (self.cumulative_m[k - 1], self.cumulative_m[k]);
        let t = if s1 > s0 { (s_m - s0) / (s1 - s0) } else { 1.0 };
        self.points[k - 1].lerp(self.points[k], t)
    }

    /// Unit tangent (horizontal) at arc length `s_m`; zero for a single point.
    pub fn tangent_at(&self, s_m: f64) -> DVec2 {
        if self.points.len() == 1 {
            return DVec2::ZERO;
        }
        let k = self
            .cumulative_m
            .partition_point(|&c| c <= s_m)
            .clamp(1, self.points.len() - 1);
        (self.points[k] - self.points[k - 1])
            .truncate()
            .normalize_or_zero()
    }

    /// Horizontal distance from `p` to the polyline, and the arc length of the nearest point.
    pub fn project_xy(&self, p: DVec2) -> (f64, f64) {
        self.project_xy_within(p, f64::NEG_INFINITY, f64::INFINITY)
    }

    /// Like [`Polyline::project_xy`], searching only the arc lengths in `[s_lo, s_hi]`.
    pub fn project_xy_within(&self, p: DVec2, s_lo: f64, s_hi: f64) -> (f64, f64) {
        let (lo, hi) = (s_lo.max(0.0), s_hi.min(self.length_m()).max(s_lo.max(0.0)));
        if self.points.len() == 1 {
            return ((self.points[0].truncate() - p).length(), 0.0);
        }
        let mut best = (f64::INFINITY, lo);
        for (k, w) in self.points.windows(2).enumerate() {
            let (c0, c1) = (self.cumulative_m[k], self.cumulative_m[k + 1]);
            if c1 < lo || c0 > hi || c1 <= c0 {
                continue;
            }
            let (a, b) = (w[0].truncate(), w[1].truncate());
            let t = closest_on_segment_2d(p, a, b);
            let s = (c0 + t * (c1 - c0)).clamp(lo.max(c0), hi.min(c1));
            let q = a.lerp(b, (s - c0) / (c1 - c0));
            let d = (q - p).length();
            if d < best.0 {
                best = (d, s);
            }
        }
        best
    }
}

/// Parameter `t` in [0, 1] of the point of segment `a`-`b` nearest to `p`, in the plane.
pub fn closest_on_segment_2d(p: DVec2, a: DVec2, b: DVec2) -> f64 {
    let ab = b - a;
    let l2 = ab.length_squared();
    if l2 > 0.0 {
        ((p - a).dot(ab) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arc_length_interpolation_and_projection() {
        // An L: 3 m along x, then 4 m along y.
        let p = Polyline::new(vec![
            DVec3::new(0.0, 0.0, 0.3),
            DVec3::new(3.0, 0.0, 0.3),
            DVec3::new(3.0, 4.0, 0.3),
        ]);
        assert_eq!(p.length_m(), 7.0);
        assert_eq!(p.point_at(1.5), DVec3::new(1.5, 0.0, 0.3));
        assert_eq!(p.point_at(5.0), DVec3::new(3.0, 2.0, 0.3));
        assert_eq!(p.point_at(99.0), DVec3::new(3.0, 4.0, 0.3));
        assert_eq!(p.tangent_at(4.0), DVec2::Y);
        let (d, s) = p.project_xy(DVec2::new(2.5, 1.0));
        assert!(
            (d - 0.5).abs() < 1e-12 && (s - 4.0).abs() < 1e-12,
            "{d} {s}"
        );
    }
}
