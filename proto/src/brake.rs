//! How a base stops when it stops on its own: the rule the agents ([`cdpr_base_agent`]'s
//! `AgentCore`) and the bases' drives (the sim's motor watchdog) share.
//!
//! The four cables tie the bases together: a base that is still moving while another has
//! stopped stretches the cables between them and swings the MP. Braking each base at the same
//! deceleration would bring the slow bases to rest first and leave the fast one moving. Instead
//! every base brakes to rest at the same moment: the one at which the formation's fastest base,
//! braking at the full deceleration, comes to rest. Each base's deceleration is then in
//! proportion to its speed (never more than the full one), its velocity falls along a straight
//! line to zero, and the formation's shape changes during the stop as it would along the
//! commanded motion, scaled down.
//!
//! The fastest speed comes with every command (`BaseCommand::formation_speed_mps`, the
//! coordinator knows all four); the sim's drives read it from the bases' velocities. A base
//! that knows no formation speed brakes at the full deceleration from its own.
//!
//! [`cdpr_base_agent`]: ../../cdpr_base_agent/index.html

use glam::DVec2;

/// A stop in progress: the time left until rest, counted on the steps given to
/// [`SharedBrake::step`] (a monotonic clock: a clock that jumps never stretches a stop).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SharedBrake {
    left_s: Option<f64>,
}

impl SharedBrake {
    /// No stop in progress.
    pub fn new() -> Self {
        Self::default()
    }

    /// A stop is in progress.
    pub fn braking(&self) -> bool {
        self.left_s.is_some()
    }

    /// The time left until rest, s.
    pub fn left_s(&self) -> Option<f64> {
        self.left_s
    }

    /// Ends the stop (a command to move again).
    pub fn release(&mut self) {
        self.left_s = None;
    }

    /// The velocity after `dt_s` of braking from `v`. The first step of a stop fixes its length:
    /// the fastest base's speed (`formation_speed_mps`, or `|v|` if faster or unknown) over
    /// `decel_mps2`. Each step takes off `v dt / left` (at most `decel dt` in norm), so the
    /// velocity reaches zero exactly when the stop's time is up, and stays zero.
    pub fn step(
        &mut self,
        v: DVec2,
        formation_speed_mps: f64,
        decel_mps2: f64,
        dt_s: f64,
    ) -> DVec2 {
        let left = *self.left_s.get_or_insert_with(|| {
            let fastest = if formation_speed_mps.is_finite() {
                formation_speed_mps.max(v.length())
            } else {
                v.length()
            };
            fastest / decel_mps2
        });
        // The steps' sum is rounded: a stop within a billionth of a step of its end ends now.
        if left <= dt_s * (1.0 + 1e-9) || v == DVec2::ZERO {
            self.left_s = Some(0.0);
            // The last step: to rest, as the full deceleration allows.
            let full = decel_mps2 * dt_s;
            return if v.length() <= full * (1.0 + 1e-6) {
                DVec2::ZERO
            } else {
                v - v.normalize() * full
            };
        }
        self.left_s = Some(left - dt_s);
        v * (1.0 - dt_s / left)
    }
}

/// The speed of the fastest of `velocities`, m/s: what a command's `formation_speed_mps` says.
pub fn formation_speed_mps(velocities: &[DVec2]) -> f64 {
    velocities.iter().map(|v| v.length()).fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brakes `v` in steps of `dt` until rest; the time it took.
    fn time_to_rest(v: DVec2, fastest: f64, decel: f64, dt: f64) -> (f64, f64) {
        let (mut b, mut v, mut t, mut worst_decel) = (SharedBrake::new(), v, 0.0, 0.0f64);
        while v != DVec2::ZERO {
            let next = b.step(v, fastest, decel, dt);
            worst_decel = worst_decel.max((v - next).length() / dt);
            v = next;
            t += dt;
            assert!(t < 10.0, "never came to rest");
        }
        (t, worst_decel)
    }

    #[test]
    fn bases_at_different_speeds_come_to_rest_together() {
        let (decel, dt, fastest) = (1.0, 0.02, 0.2);
        let times: Vec<(f64, f64)> = [0.2, 0.15, 0.05, 0.01]
            .iter()
            .map(|s| time_to_rest(DVec2::new(*s, 0.0), fastest, decel, dt))
            .collect();
        for (t, worst) in &times {
            assert!((t - 0.2).abs() < 1e-9, "rest after {t} s, not 0.2");
            assert!(*worst <= decel + 1e-9, "deceleration {worst} over {decel}");
        }
    }

    #[test]
    fn the_velocity_falls_along_a_line_in_its_own_direction() {
        let mut b = SharedBrake::new();
        let v0 = DVec2::new(0.03, -0.04);
        let v1 = b.step(v0, 0.1, 1.0, 0.02);
        let v2 = b.step(v1, 0.1, 1.0, 0.02);
        assert!((v1 - v0 * 0.8).length() < 1e-12);
        assert!((v2 - v0 * 0.6).length() < 1e-12);
        assert!((b.left_s().unwrap() - 0.06).abs() < 1e-12);
    }

    #[test]
    fn uneven_steps_still_end_at_the_same_moment() {
        let mut b = SharedBrake::new();
        let mut v = DVec2::new(0.1, 0.0);
        let mut t = 0.0;
        for dt in [0.013, 0.027, 0.02, 0.031, 0.009, 0.02, 0.05, 0.03, 0.01] {
            v = b.step(v, 0.2, 1.0, dt);
            t += dt;
            if t < 0.2 - 1e-9 {
                assert!((v.x - 0.1 * (1.0 - t / 0.2)).abs() < 1e-12, "at {t}: {v}");
            }
        }
        assert_eq!(v, DVec2::ZERO);
    }

    #[test]
    fn a_base_faster_than_the_formation_said_or_with_none_brakes_at_full_deceleration() {
        for fastest in [0.05, 0.0, f64::NAN] {
            let (t, worst) = time_to_rest(DVec2::new(0.1, 0.0), fastest, 1.0, 0.02);
            assert!((t - 0.1).abs() < 1e-9, "{fastest}: {t}");
            assert!(worst <= 1.0 + 1e-9);
        }
    }

    #[test]
    fn a_released_brake_starts_a_new_stop() {
        let mut b = SharedBrake::new();
        b.step(DVec2::new(0.1, 0.0), 0.1, 1.0, 0.02);
        assert!(b.braking());
        b.release();
        assert!(!b.braking());
        let v = b.step(DVec2::new(0.05, 0.0), 0.05, 1.0, 0.01);
        assert!((v.x - 0.04).abs() < 1e-12);
    }

    #[test]
    fn the_formation_speed_is_the_fastest_base() {
        let v = [
            DVec2::new(0.1, 0.0),
            DVec2::new(0.0, -0.15),
            DVec2::ZERO,
            DVec2::new(0.03, 0.04),
        ];
        assert!((formation_speed_mps(&v) - 0.15).abs() < 1e-12);
        assert_eq!(formation_speed_mps(&[]), 0.0);
    }
}
