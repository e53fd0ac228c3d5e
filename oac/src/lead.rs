//! The obstacle's position as the OAC sees it: where the obstacle will be `lead_s` from now, at
//! its velocity estimated by the obstacle's Kalman filter ([`crate::estimate`]).
//!
//! Not in the paper. Its state (Section III-A) holds the obstacle's position only, so neither a
//! policy nor the scripted teacher can tell an obstacle walking into the formation from one
//! standing still; most of their failures are such obstacles, moving in at up to the bases' own
//! top speed. Reporting the position ahead of the motion keeps the state's 28 numbers and their
//! meaning for an obstacle at rest (the paper's obstacles stop), and lets the controller give
//! way to a moving one before it arrives. The same estimator runs in the training environment
//! (fed with the noisy observations, once per decision) and in the coordinator (fed with the
//! motion capture, once per control period, for every obstacle); the lead a policy was trained
//! with travels in its ONNX file.

use std::collections::VecDeque;

use cdpr_proto::msg::ObstacleState;
use cdpr_proto::params::EstimatorParams;
use glam::DVec2;

use crate::estimate::ObstacleTracker;

/// The longest lead a configuration or a policy file may ask for, s.
pub const MAX_LEAD_S: f64 = 5.0;

/// A velocity above this is clamped before leading, m/s (the training obstacles move at up to
/// 0.2 m/s).
pub const MAX_SPEED_MPS: f64 = 0.5;

/// `o` moved to where it will be `lead_s` from now at velocity `v` (on the ground, size
/// unchanged), the velocity clamped to [`MAX_SPEED_MPS`].
pub fn lead_by(o: &ObstacleState, v: DVec2, lead_s: f64) -> ObstacleState {
    let mut led = *o;
    if lead_s > 0.0 {
        led.p += (clamp_speed(v) * lead_s).extend(0.0);
    }
    led
}

fn clamp_speed(v: DVec2) -> DVec2 {
    if v.length() > MAX_SPEED_MPS {
        v.normalize() * MAX_SPEED_MPS
    } else {
        v
    }
}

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

/// The velocity estimate and the led position of one obstacle at a time (the training
/// environment's single obstacle); the coordinator, which tracks every obstacle, leads with
/// [`lead_by`] on its own [`ObstacleTracker`].
#[derive(Debug, Clone)]
pub struct ObstacleLead {
    lead_s: f64,
    /// The filter of the obstacle observed last (another obstacle starts afresh).
    tracker: ObstacleTracker,
    id: Option<u32>,
}

impl ObstacleLead {
    /// Leading by `lead_s` seconds (0: the position as measured; negative or non-finite values
    /// are taken as 0), with the default estimator.
    pub fn new(lead_s: f64) -> Self {
        Self::with_estimator(lead_s, &EstimatorParams::default())
    }

    /// Leading by `lead_s` seconds with the given estimator parameters.
    pub fn with_estimator(lead_s: f64, params: &EstimatorParams) -> Self {
        Self {
            lead_s: if lead_s.is_finite() {
                lead_s.max(0.0)
            } else {
                0.0
            },
            tracker: ObstacleTracker::new(params),
            id: None,
        }
    }

    /// The lead, s.
    pub fn lead_s(&self) -> f64 {
        self.lead_s
    }

    /// Forgets the estimate (a new episode or run).
    pub fn reset(&mut self) {
        self.tracker.reset();
        self.id = None;
    }

    /// Records a measurement of obstacle `o` at time `t_s`. A measurement of another obstacle
    /// or time going backwards starts afresh; a non-finite one is ignored. Without a lead
    /// nothing is kept.
    pub fn observe(&mut self, t_s: f64, o: &ObstacleState) {
        if self.lead_s == 0.0 {
            return;
        }
        if self.id != Some(o.id) {
            self.tracker.reset();
            self.id = Some(o.id);
        }
        self.tracker.observe(t_s, std::slice::from_ref(o));
    }

    /// The obstacle's horizontal velocity, m/s (zero before any measurement), clamped to
    /// [`MAX_SPEED_MPS`].
    pub fn velocity(&self) -> DVec2 {
        clamp_speed(self.id.map_or(DVec2::ZERO, |id| self.tracker.velocity(id)))
    }

    /// `o` moved to where it will be after the lead at the estimated velocity (on the ground,
    /// size unchanged).
    pub fn led(&self, o: &ObstacleState) -> ObstacleState {
        lead_by(o, self.velocity(), self.lead_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    use crate::test_support::obstacle_at as at;

    #[test]
    fn a_steady_obstacle_is_led_along_its_motion_and_one_at_rest_stays() {
        let mut lead = ObstacleLead::new(0.5);
        // 0.15 m/s along +y, measured every 20 ms.
        for k in 0..60 {
            let t = 0.02 * f64::from(k);
            lead.observe(t, &at(0, 1.0, 0.15 * t));
        }
        let v = lead.velocity();
        assert!((v - DVec2::new(0.0, 0.15)).length() < 1e-3, "{v}");
        let now = at(0, 1.0, 0.15 * 1.18);
        let led = lead.led(&now);
        assert!((led.p - (now.p + DVec3::new(0.0, 0.075, 0.0))).length() < 1e-3);
        // It stops: within a third of a second the lead is all but gone.
        for k in 60..76 {
            lead.observe(0.02 * f64::from(k), &now);
        }
        assert!(lead.velocity().length() < 0.02, "{}", lead.velocity());
        assert!((lead.led(&now).p - now.p).length() < 0.01);
    }

    #[test]
    fn no_lead_before_a_measurement_and_none_at_all_with_zero_lead() {
        let lead = ObstacleLead::new(0.5);
        assert_eq!(lead.velocity(), DVec2::ZERO);
        let mut none = ObstacleLead::new(0.0);
        none.observe(0.0, &at(0, 0.0, 0.0));
        none.observe(0.1, &at(0, 0.02, 0.0));
        assert_eq!(none.led(&at(0, 0.02, 0.0)).p, DVec3::new(0.02, 0.0, 0.0));
        assert_eq!(ObstacleLead::new(f64::NAN).lead_s(), 0.0);
        assert_eq!(ObstacleLead::new(-1.0).lead_s(), 0.0);
    }

    #[test]
    fn another_obstacle_or_time_going_back_start_afresh_and_speeds_are_clamped() {
        let mut lead = ObstacleLead::new(0.5);
        for k in 0..20 {
            lead.observe(0.02 * f64::from(k), &at(0, 0.2 * 0.02 * f64::from(k), 0.0));
        }
        assert!(lead.velocity().x > 0.1);
        // The nearest obstacle is now another one, 2 m away: no jump read as a velocity.
        lead.observe(0.40, &at(1, 2.0, 2.0));
        assert_eq!(lead.velocity(), DVec2::ZERO);
        lead.observe(0.42, &at(1, 2.0, 2.0));
        assert_eq!(lead.velocity(), DVec2::ZERO);
        lead.observe(0.2, &at(1, 9.0, 9.0));
        assert_eq!(lead.velocity(), DVec2::ZERO);
        // Far beyond any obstacle's speed: clamped.
        assert_eq!(
            lead_by(&at(0, 0.0, 0.0), DVec2::new(3.0, 0.0), 1.0).p,
            DVec3::new(MAX_SPEED_MPS, 0.0, 0.0)
        );
    }
}
