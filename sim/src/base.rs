//! Omnidirectional mobile bases: velocity-commanded, translation only (SPEC section 4).

use glam::{DVec2, DVec3};

pub use cdpr_proto::frames::clamp_norm;

/// One base: its position and the velocity it actually moves with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OmniBase {
    /// Bottom centre `p_i`, m, F_I (z = 0).
    pub p: DVec3,
    /// Applied planar velocity, m/s.
    pub v: DVec2,
}

impl OmniBase {
    /// A base at rest at `p`.
    pub fn at_rest(p: DVec3) -> Self {
        Self { p, v: DVec2::ZERO }
    }

    /// Follows the commanded velocity for `dt` seconds: the command is saturated at `v_max`
    /// (norm), the applied velocity moves towards it by at most `a_max dt`, and the position
    /// integrates the applied velocity (trapezoidal, exact for this piecewise-linear velocity).
    pub fn step(&mut self, cmd: DVec2, v_max: f64, a_max: f64, dt: f64) {
        let target = clamp_norm(cmd, v_max);
        let dv = clamp_norm(target - self.v, a_max * dt);
        let v_new = self.v + dv;
        let dxy = 0.5 * (self.v + v_new) * dt;
        self.p += dxy.extend(0.0);
        self.v = v_new;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn command_is_saturated_and_acceleration_bounded() {
        let mut b = OmniBase::at_rest(DVec3::ZERO);
        // Ask for 1 m/s along x: saturated to 0.2, reached after 0.2 s at 1 m/s^2.
        for _ in 0..100 {
            b.step(DVec2::new(1.0, 0.0), 0.2, 1.0, 1e-3);
        }
        assert!((b.v.x - 0.1).abs() < 1e-12, "{:?}", b.v);
        for _ in 0..200 {
            b.step(DVec2::new(1.0, 0.0), 0.2, 1.0, 1e-3);
        }
        assert!((b.v.x - 0.2).abs() < 1e-12);
        // Distance: 0.5 * 1.0 * 0.2^2 = 0.02 during the ramp, then 0.2 * 0.1 = 0.02.
        assert!((b.p.x - 0.04).abs() < 1e-9, "{}", b.p.x);
        // A diagonal command is limited in norm, not per axis.
        let v = clamp_norm(DVec2::new(0.3, 0.3), 0.2);
        assert!((v.length() - 0.2).abs() < 1e-12 && (v.x - v.y).abs() < 1e-15);
    }
}
