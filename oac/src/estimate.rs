//! Obstacle motion estimates: a constant-velocity Kalman filter per obstacle id, fed with the
//! motion capture's horizontal positions.
//!
//! Not in the paper (its obstacles stop before they reach the robot, and its state holds a
//! position only). Two consumers need an obstacle's velocity: the lead the policy was trained
//! with ([`crate::lead`]) and the safety shield, which predicts where every obstacle will be
//! over its horizon. Both read it from here.
//!
//! Model, per horizontal axis (x and y are independent and share one covariance), with the
//! time `dt` since the last measurement:
//!
//! ```text
//! state  [p, v]          F = [1 dt; 0 1]
//! process: white acceleration of std sigma_a:  Q = sigma_a^2 [dt^4/4 dt^3/2; dt^3/2 dt^2]
//! measurement  z = p + n,  n ~ N(0, sigma_m^2)
//! ```
//!
//! Robustness, since motion capture drops bodies, repeats stale frames and swaps ids:
//! - a missing measurement is a prediction only (the track keeps its velocity); a position
//!   repeated to the last bit is a held frame, not a measurement (no real measurement repeats
//!   its noise), up to `held_frames_as_dropout` in a row (an obstacle at rest seen without noise
//!   repeats forever: after those it counts again);
//! - a measurement whose innovation exceeds `gate_sigma` standard deviations is refused, and
//!   after `restart_after` refusals in a row the track restarts there (a teleported or
//!   re-identified obstacle);
//! - time going backwards restarts the track; a repeated time is ignored;
//! - an obstacle not measured for `forget_after_s` is forgotten;
//! - the velocity read out is clamped to `max_speed_mps`.
//!
//! The parameters are [`cdpr_proto::params::EstimatorParams`].

use std::collections::BTreeMap;

use cdpr_proto::msg::ObstacleState;
use cdpr_proto::params::EstimatorParams;
use glam::DVec2;

/// Standard deviation of the velocity when a track starts, m/s (nothing is known yet).
pub const INITIAL_VELOCITY_STD_MPS: f64 = 0.5;

/// One obstacle's estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Horizontal position at the last update, m, F_I.
    pub p: DVec2,
    /// Horizontal velocity, m/s, F_I (clamped to the configured top speed).
    pub v: DVec2,
    /// Time of the last update, s.
    pub t_s: f64,
    /// Standard deviation of each velocity component, m/s.
    pub v_std_mps: f64,
}

/// A constant-velocity Kalman filter on a horizontal position.
#[derive(Debug, Clone)]
pub struct CvKalman {
    p: DVec2,
    v: DVec2,
    /// Covariance of `[p, v]` on one axis (both axes share it): `[[pp, pv], [pv, vv]]`.
    cov: [[f64; 2]; 2],
    t_s: f64,
    /// Time of the last accepted measurement, s.
    t_seen_s: f64,
    refused_in_a_row: u32,
    /// The last position taken, and how many frames in a row repeated it exactly.
    last_z: DVec2,
    held_in_a_row: u32,
}

impl CvKalman {
    /// A track starting at `p`, at rest as far as it knows.
    pub fn start(t_s: f64, p: DVec2, params: &EstimatorParams) -> Self {
        let sm = params.position_noise_m;
        Self {
            p,
            v: DVec2::ZERO,
            cov: [[sm * sm, 0.0], [0.0, INITIAL_VELOCITY_STD_MPS.powi(2)]],
            t_s,
            t_seen_s: t_s,
            refused_in_a_row: 0,
            last_z: p,
            held_in_a_row: 0,
        }
    }

    fn predict(&mut self, dt: f64, params: &EstimatorParams) {
        let [[pp, pv], [_, vv]] = self.cov;
        let q = params.accel_noise_mps2.powi(2);
        self.p += self.v * dt;
        // F P F^T + Q.
        let pp2 = pp + 2.0 * dt * pv + dt * dt * vv + q * dt.powi(4) / 4.0;
        let pv2 = pv + dt * vv + q * dt.powi(3) / 2.0;
        let vv2 = vv + q * dt * dt;
        self.cov = [[pp2, pv2], [pv2, vv2]];
        self.t_s += dt;
    }

    /// Takes a measurement `z` at `t_s`. Returns whether it was accepted (refused: outside the
    /// gate, or a repeated time).
    pub fn update(&mut self, t_s: f64, z: DVec2, params: &EstimatorParams) -> bool {
        if !(t_s.is_finite() && z.is_finite()) {
            return false;
        }
        if t_s < self.t_s {
            *self = Self::start(t_s, z, params);
            return true;
        }
        if t_s == self.t_s {
            return false;
        }
        // (While measurements are being refused, a repeated one is another refusal: a body
        // that was placed elsewhere and stays there restarts the track.)
        if z == self.last_z
            && self.refused_in_a_row == 0
            && self.held_in_a_row < params.held_frames_as_dropout
        {
            // A held frame: the next measurement predicts over the longer interval.
            self.held_in_a_row += 1;
            return false;
        }
        self.held_in_a_row = 0;
        self.last_z = z;
        let dt = t_s - self.t_s;
        self.predict(dt, params);
        let r = params.position_noise_m.powi(2);
        let [[pp, pv], [_, vv]] = self.cov;
        let s = pp + r;
        let innovation = z - self.p;
        if innovation.length() > params.gate_sigma * s.sqrt() {
            self.refused_in_a_row += 1;
            if self.refused_in_a_row >= params.restart_after {
                *self = Self::start(t_s, z, params);
                return true;
            }
            return false;
        }
        let (kp, kv) = (pp / s, pv / s);
        self.p += innovation * kp;
        self.v += innovation * kv;
        // (I - K H) P.
        self.cov = [
            [(1.0 - kp) * pp, (1.0 - kp) * pv],
            [(1.0 - kp) * pv, vv - kv * pv],
        ];
        self.t_seen_s = t_s;
        self.refused_in_a_row = 0;
        true
    }

    /// The estimate, its velocity clamped to `max_speed_mps`.
    pub fn estimate(&self, params: &EstimatorParams) -> Estimate {
        let v = if self.v.length() > params.max_speed_mps {
            self.v.normalize() * params.max_speed_mps
        } else {
            self.v
        };
        Estimate {
            p: self.p,
            v,
            t_s: self.t_s,
            v_std_mps: self.cov[1][1].max(0.0).sqrt(),
        }
    }
}

/// One [`CvKalman`] per obstacle id: what the coordinator and the training environment hold.
#[derive(Debug, Clone)]
pub struct ObstacleTracker {
    params: EstimatorParams,
    tracks: BTreeMap<u32, CvKalman>,
    last_t_s: Option<f64>,
}

impl ObstacleTracker {
    /// An empty tracker.
    pub fn new(params: &EstimatorParams) -> Self {
        Self {
            params: params.clone(),
            tracks: BTreeMap::new(),
            last_t_s: None,
        }
    }

    /// The parameters.
    pub fn params(&self) -> &EstimatorParams {
        &self.params
    }

    /// Forgets every track.
    pub fn reset(&mut self) {
        self.tracks.clear();
        self.last_t_s = None;
    }

    /// Takes the obstacles measured at `t_s` (any number, each with its id) and forgets those
    /// not measured for `forget_after_s`. Time going backwards forgets everything first.
    pub fn observe(&mut self, t_s: f64, obstacles: &[ObstacleState]) {
        if !t_s.is_finite() {
            return;
        }
        if self.last_t_s.is_some_and(|t| t_s < t) {
            self.reset();
        }
        self.last_t_s = Some(t_s);
        for o in obstacles {
            let z = o.p.truncate();
            if !z.is_finite() {
                continue;
            }
            match self.tracks.get_mut(&o.id) {
                Some(track) => {
                    track.update(t_s, z, &self.params);
                }
                None => {
                    self.tracks
                        .insert(o.id, CvKalman::start(t_s, z, &self.params));
                }
            }
        }
        let forget = self.params.forget_after_s;
        self.tracks.retain(|_, k| t_s - k.t_seen_s <= forget);
    }

    /// The estimate of obstacle `id`, if it is tracked.
    pub fn estimate(&self, id: u32) -> Option<Estimate> {
        self.tracks.get(&id).map(|k| k.estimate(&self.params))
    }

    /// The velocity of obstacle `id` (zero if it is not tracked), m/s.
    pub fn velocity(&self, id: u32) -> DVec2 {
        self.estimate(id).map_or(DVec2::ZERO, |e| e.v)
    }

    /// Number of obstacles tracked.
    pub fn len(&self) -> usize {
        self.tracks.len()
    }

    /// Whether no obstacle is tracked.
    pub fn is_empty(&self) -> bool {
        self.tracks.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn at(id: u32, p: DVec2) -> ObstacleState {
        ObstacleState {
            id,
            p: p.extend(0.0),
            diameter_m: 0.3,
            height_m: 0.5,
        }
    }

    /// A small deterministic Gaussian source (Box-Muller on xorshift).
    struct Noise(u64);
    impl Noise {
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        fn gauss(&mut self, std: f64) -> f64 {
            let (a, b) = (self.uniform(), self.uniform());
            std * (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        }
    }

    #[test]
    fn a_steady_obstacle_gets_its_velocity_and_a_stop_is_seen_within_a_third_of_a_second() {
        let params = EstimatorParams::default();
        let mut tr = ObstacleTracker::new(&params);
        let v = DVec2::new(0.0, 0.15);
        for k in 0..100 {
            let t = 0.02 * f64::from(k);
            tr.observe(t, &[at(3, v * t)]);
        }
        assert!((tr.velocity(3) - v).length() < 1e-3, "{}", tr.velocity(3));
        let stop = v * 1.98;
        for k in 100..116 {
            tr.observe(0.02 * f64::from(k), &[at(3, stop)]);
        }
        // 0.32 s after the stop.
        assert!(tr.velocity(3).length() < 0.02, "{}", tr.velocity(3));
    }

    #[test]
    fn motion_capture_noise_gives_a_small_velocity_error() {
        let params = EstimatorParams::default();
        let mut tr = ObstacleTracker::new(&params);
        let mut noise = Noise(0x1234_5678_9abc_def1);
        let v = DVec2::new(0.2, 0.0);
        let mut worst: f64 = 0.0;
        let mut sum_sq = 0.0;
        let mut n = 0.0;
        for k in 0..1500 {
            let t = 0.02 * f64::from(k);
            let z = v * t + DVec2::new(noise.gauss(0.002), noise.gauss(0.002));
            tr.observe(t, &[at(0, z)]);
            if k > 50 {
                let e = (tr.velocity(0) - v).length();
                worst = worst.max(e);
                sum_sq += e * e;
                n += 1.0;
            }
        }
        let rms = (sum_sq / n).sqrt();
        // 2 mm of noise at 50 Hz: the finite difference of two frames would be 0.14 m/s off.
        assert!(rms < 0.05, "rms {rms}");
        assert!(worst < 0.15, "worst {worst}");
    }

    #[test]
    fn dropouts_outliers_teleports_and_departures() {
        let params = EstimatorParams::default();
        let mut tr = ObstacleTracker::new(&params);
        let v = DVec2::new(-0.1, 0.05);
        let mut last = DVec2::ZERO;
        for k in 0..200 {
            let t = 0.02 * f64::from(k);
            // One frame in five repeats the previous position (the sim's dropout).
            let z = if k % 5 == 4 { last } else { v * t };
            last = z;
            tr.observe(t, &[at(1, z)]);
        }
        assert!((tr.velocity(1) - v).length() < 0.01, "{}", tr.velocity(1));
        // One wild frame is refused: the velocity stays.
        tr.observe(4.0, &[at(1, DVec2::new(9.0, 9.0))]);
        assert!((tr.velocity(1) - v).length() < 0.01);
        // It stays there (the obstacle was placed elsewhere): the track restarts there.
        for k in 1..=params.restart_after {
            tr.observe(4.0 + 0.02 * f64::from(k), &[at(1, DVec2::new(9.0, 9.0))]);
        }
        let e = tr.estimate(1).unwrap();
        assert_eq!(e.p, DVec2::new(9.0, 9.0));
        assert_eq!(e.v, DVec2::ZERO);
        // Obstacle 1 leaves the view, obstacle 2 appears: 1 is forgotten after forget_after_s.
        let t0 = 4.2;
        for k in 0..40 {
            let t = t0 + 0.02 * f64::from(k);
            tr.observe(t, &[at(2, DVec2::new(1.0, 0.0))]);
        }
        assert!(tr.estimate(1).is_none());
        assert!(tr.estimate(2).is_some());
        assert_eq!(tr.len(), 1);
        // Non-finite input is ignored; time going back starts afresh.
        tr.observe(f64::NAN, &[at(2, DVec2::ZERO)]);
        tr.observe(
            5.0,
            &[ObstacleState {
                p: DVec3::new(f64::NAN, 0.0, 0.0),
                ..at(2, DVec2::ZERO)
            }],
        );
        assert_eq!(tr.len(), 1);
        tr.observe(0.0, &[at(7, DVec2::ZERO)]);
        assert_eq!(tr.len(), 1);
        assert!(tr.estimate(7).is_some());
    }

    #[test]
    fn speeds_beyond_the_top_speed_are_clamped() {
        let params = EstimatorParams {
            gate_sigma: 1e9,
            ..EstimatorParams::default()
        };
        let mut tr = ObstacleTracker::new(&params);
        for k in 0..50 {
            let t = 0.02 * f64::from(k);
            tr.observe(t, &[at(0, DVec2::new(5.0 * t, 0.0))]);
        }
        assert!((tr.velocity(0).length() - params.max_speed_mps).abs() < 1e-12);
    }
}
