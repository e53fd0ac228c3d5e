//! The obstacle's position as the OAC sees it: where the obstacle will be `lead_s` from now, at
//! its velocity estimated from the positions measured over the last [`WINDOW_S`].
//!
//! Not in the paper. Its state (Section III-A) holds the obstacle's position only, so neither a
//! policy nor the scripted teacher can tell an obstacle walking into the formation from one
//! standing still; most of their failures are such obstacles, moving in at up to the bases' own
//! top speed. Reporting the position ahead of the motion keeps the state's 28 numbers and their
//! meaning for an obstacle at rest (the paper's obstacles stop), and lets the controller give
//! way to a moving one before it arrives. The same estimator runs in the training environment
//! (fed with the noisy observations, once per decision) and in the coordinator (fed with the
//! motion capture, once per control period); the lead a policy was trained with travels in its
//! ONNX file.

use std::collections::VecDeque;

use cdpr_proto::msg::ObstacleState;
use glam::DVec2;

/// The span of measurements the velocity is taken over, s. Two decisions of the policy: long
/// enough that 2 mm of motion-capture noise gives about 14 mm/s of velocity noise, short enough
/// that a stopping obstacle is seen to stop within 0.2 s.
pub const WINDOW_S: f64 = 0.2;

/// The longest lead a configuration or a policy file may ask for, s.
pub const MAX_LEAD_S: f64 = 5.0;

/// A velocity above this is taken as a measurement error and clamped, m/s (the training
/// obstacles move at up to 0.2 m/s).
pub const MAX_SPEED_MPS: f64 = 0.5;

/// The measured horizontal positions of one obstacle over a span of time, oldest first: what
/// the lead's velocity ([`ObstacleLead`]) and the stillness of the choice of passing over
/// (`crate::over`) are read from.
#[derive(Debug, Clone, Default)]
pub struct PositionHistory {
    /// The obstacle the history belongs to (its id).
    id: Option<u32>,
    /// (time, horizontal position), oldest first.
    samples: VecDeque<(f64, DVec2)>,
}

impl PositionHistory {
    /// The obstacle the history belongs to.
    pub fn id(&self) -> Option<u32> {
        self.id
    }

    /// The samples, (time, horizontal position), oldest first.
    pub fn samples(&self) -> &VecDeque<(f64, DVec2)> {
        &self.samples
    }

    /// Forgets everything.
    pub fn clear(&mut self) {
        self.id = None;
        self.samples.clear();
    }

    /// Whether a measurement of obstacle `id` at `t_s` must start the history afresh: another
    /// obstacle, or time going backwards.
    pub fn starts_afresh(&self, t_s: f64, id: u32) -> bool {
        self.id != Some(id) || self.samples.back().is_some_and(|&(t, _)| t_s < t)
    }

    /// Starts afresh for obstacle `id`.
    pub fn start(&mut self, id: u32) {
        self.samples.clear();
        self.id = Some(id);
    }

    /// Records `p` at `t_s` (replacing a sample at the same time), keeping one sample at or
    /// beyond `span_s` before it, so that the samples span the full `span_s` once there.
    pub fn push(&mut self, t_s: f64, p: DVec2, span_s: f64) {
        if self.samples.back().is_some_and(|&(t, _)| t == t_s) {
            self.samples.pop_back();
        }
        self.samples.push_back((t_s, p));
        while self.samples.len() > 2 && t_s - self.samples[1].0 >= span_s {
            self.samples.pop_front();
        }
    }
}

/// The velocity estimate and the led position of one obstacle.
#[derive(Debug, Clone)]
pub struct ObstacleLead {
    lead_s: f64,
    /// Its measurements over the last [`WINDOW_S`] (another obstacle starts afresh).
    history: PositionHistory,
}

impl ObstacleLead {
    /// Leading by `lead_s` seconds (0: the position as measured; negative or non-finite values
    /// are taken as 0).
    pub fn new(lead_s: f64) -> Self {
        Self {
            lead_s: if lead_s.is_finite() {
                lead_s.max(0.0)
            } else {
                0.0
            },
            history: PositionHistory::default(),
        }
    }

    /// The lead, s.
    pub fn lead_s(&self) -> f64 {
        self.lead_s
    }

    /// Forgets the history (a new episode or run).
    pub fn reset(&mut self) {
        self.history.clear();
    }

    /// Records a measurement of obstacle `o` at time `t_s`. A measurement of another obstacle,
    /// a non-finite one, or time going backwards starts the history again; one at the time of
    /// the last replaces it. Without a lead nothing is kept (the coordinator calls this every
    /// period for every controller).
    pub fn observe(&mut self, t_s: f64, o: &ObstacleState) {
        if self.lead_s == 0.0 {
            return;
        }
        let p = o.p.truncate();
        if !(t_s.is_finite() && p.is_finite()) {
            self.reset();
            return;
        }
        if self.history.starts_afresh(t_s, o.id) {
            self.history.start(o.id);
        }
        self.history.push(t_s, p, WINDOW_S);
    }

    /// The obstacle's horizontal velocity over the window, m/s (zero until half a window of
    /// measurements is there), clamped to [`MAX_SPEED_MPS`].
    pub fn velocity(&self) -> DVec2 {
        let samples = self.history.samples();
        match (samples.front(), samples.back()) {
            (Some(&(t0, p0)), Some(&(t1, p1))) if t1 - t0 >= 0.5 * WINDOW_S => {
                let v = (p1 - p0) / (t1 - t0);
                if v.length() > MAX_SPEED_MPS {
                    v.normalize() * MAX_SPEED_MPS
                } else {
                    v
                }
            }
            _ => DVec2::ZERO,
        }
    }

    /// `o` moved to where it will be after the lead at the estimated velocity (on the ground,
    /// size unchanged).
    pub fn led(&self, o: &ObstacleState) -> ObstacleState {
        let mut led = *o;
        if self.lead_s > 0.0 {
            led.p += (self.velocity() * self.lead_s).extend(0.0);
        }
        led
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn at(id: u32, x: f64, y: f64) -> ObstacleState {
        ObstacleState {
            id,
            p: DVec3::new(x, y, 0.0),
            diameter_m: 0.3,
            height_m: 0.5,
        }
    }

    #[test]
    fn a_steady_obstacle_is_led_along_its_motion_and_one_at_rest_stays() {
        let mut lead = ObstacleLead::new(0.5);
        // 0.15 m/s along +y, measured every 20 ms.
        for k in 0..30 {
            let t = 0.02 * f64::from(k);
            lead.observe(t, &at(0, 1.0, 0.15 * t));
        }
        let v = lead.velocity();
        assert!((v - DVec2::new(0.0, 0.15)).length() < 1e-9, "{v}");
        let now = at(0, 1.0, 0.15 * 0.58);
        let led = lead.led(&now);
        assert!((led.p - (now.p + DVec3::new(0.0, 0.075, 0.0))).length() < 1e-9);
        // It stops: within a window the lead is gone.
        for k in 30..45 {
            lead.observe(0.02 * f64::from(k), &now);
        }
        assert_eq!(lead.velocity(), DVec2::ZERO);
        assert_eq!(lead.led(&now).p, now.p);
    }

    #[test]
    fn no_lead_until_half_a_window_and_none_at_all_with_zero_lead() {
        let mut lead = ObstacleLead::new(0.5);
        lead.observe(0.0, &at(0, 0.0, 0.0));
        lead.observe(0.05, &at(0, 0.01, 0.0));
        assert_eq!(lead.velocity(), DVec2::ZERO);
        lead.observe(0.1, &at(0, 0.02, 0.0));
        assert!((lead.velocity().x - 0.2).abs() < 1e-9);
        let mut none = ObstacleLead::new(0.0);
        none.observe(0.0, &at(0, 0.0, 0.0));
        none.observe(0.1, &at(0, 0.02, 0.0));
        assert_eq!(none.led(&at(0, 0.02, 0.0)).p, DVec3::new(0.02, 0.0, 0.0));
        assert_eq!(ObstacleLead::new(f64::NAN).lead_s(), 0.0);
        assert_eq!(ObstacleLead::new(-1.0).lead_s(), 0.0);
    }

    #[test]
    fn another_obstacle_bad_numbers_or_time_going_back_start_afresh() {
        let mut lead = ObstacleLead::new(0.5);
        lead.observe(0.0, &at(0, 0.0, 0.0));
        lead.observe(0.2, &at(0, 0.04, 0.0));
        assert!(lead.velocity().x > 0.1);
        // The nearest obstacle is now another one, 2 m away: no jump read as a velocity.
        lead.observe(0.22, &at(1, 2.0, 2.0));
        assert_eq!(lead.velocity(), DVec2::ZERO);
        lead.observe(0.42, &at(1, 2.0, 2.0));
        assert_eq!(lead.velocity(), DVec2::ZERO);
        lead.observe(f64::NAN, &at(1, 2.0, 2.0));
        assert_eq!(lead.velocity(), DVec2::ZERO);
        lead.observe(1.0, &at(1, 2.0, 2.0));
        lead.observe(1.2, &at(1, 2.02, 2.0));
        assert!(lead.velocity().x > 0.0);
        lead.observe(0.5, &at(1, 9.0, 9.0));
        assert_eq!(lead.velocity(), DVec2::ZERO);
        // A measurement error far beyond any obstacle's speed is clamped.
        lead.observe(0.6, &at(1, 9.0, 9.0));
        lead.observe(0.7, &at(1, 19.0, 9.0));
        assert!((lead.velocity().length() - MAX_SPEED_MPS).abs() < 1e-9);
    }
}
