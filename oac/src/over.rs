//! Whether to pass over an obstacle or go round it, chosen by a rule and told to the avoidance
//! controller through its target's height.
//!
//! Not in the paper, whose policy makes that choice itself from the state (Section IV-D: it
//! passes over the low obstacle and goes round the high one). Ours could not learn to: the
//! choice is a cliff in the obstacle's height (about 0.36 m with these cables, the paper's low
//! obstacle 0.33 m) and in where the formation stands, and every student of a teacher that made
//! it from the state drifted across the cliff by its own errors and fell between the two plans
//! (docs/LEARNING.md, "The choice of passing over"). Here the choice is made once per obstacle, outside the
//! policy, by the same code in the training environment and in the coordinator, and shown to
//! the policy in the state: the target of an obstacle chosen to be passed over lies at the
//! height the MP needs to clear it ([`OverChoice::lift_height_m`]), 15 cm or more above the
//! level target of going round. The policy still does the whole motion (spreading the bases,
//! lifting the MP, straddling the obstacle, going on to the target); only the choice is a rule.
//!
//! The rule: an obstacle is passed over once it has stood still for [`OverConfig::still_s`],
//! if the cables can lift the MP over it and the MP is then still at least
//! [`OverConfig::commit_m`] before its surface and at most [`OverConfig::max_offset_m`] beside
//! the line from it to the target; it is gone round if it is too high, if it stands still
//! elsewhere, or if it comes within `commit_m` of the MP before it stops. A choice holds for
//! that obstacle from then on. The target is raised until the MP is
//! [`OverConfig::release_m`] past the obstacle's far side: the episode's or the path's own
//! target (level) is what the MP must reach. An obstacle still
//! moving is never passed over: a moving one walks into a spread base (a teacher that passed
//! over moving obstacles failed in 3-4% of the training episodes).

use cdpr_proto::error::{ConfigError, check_non_negative, check_positive};
use cdpr_proto::msg::ObstacleState;
use cdpr_proto::params::RobotParams;
use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

use crate::lead::PositionHistory;

/// Settings of the choice.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OverConfig {
    /// The MP's bottom this far above the obstacle's top while it passes over, m.
    pub clearance_m: f64,
    /// The widest formation (radius of the bases about the MP) a pass may take, m; it bounds
    /// the highest obstacle passed over (the cables are 0.70 m long).
    pub max_radius_m: f64,
    /// The choice to pass over is made only while the MP is at least this far before the
    /// obstacle's surface, measured along the line from the obstacle's centre to the target,
    /// m: time to spread and lift before it.
    pub commit_m: f64,
    /// ... and at most this far beside that line, m (a formation already going round is not
    /// turned back onto the line through the obstacle).
    pub max_offset_m: f64,
    /// The target comes down to its own height again once the MP is this far past the
    /// obstacle's far side on that line, m: the rear bases, about 0.25 m behind the MP, are
    /// then past it too, and the formation can close (`DetourConfig::over_pass_m`).
    pub release_m: f64,
    /// The obstacle has stood still when its positions over this span stay within
    /// `still_m` of the latest, s.
    pub still_s: f64,
    /// See `still_s`, m (the motion capture's noise is about 2 mm; the training obstacles move
    /// at 0.05 m/s or faster, 25 mm in 0.5 s).
    pub still_m: f64,
}

impl Default for OverConfig {
    fn default() -> Self {
        Self {
            clearance_m: 0.10,
            max_radius_m: 0.58,
            commit_m: 0.40,
            max_offset_m: 0.25,
            release_m: 0.30,
            still_s: 0.5,
            still_m: 0.015,
        }
    }
}

impl OverConfig {
    /// Checks ranges; the error names the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_positive("over.clearance_m", self.clearance_m)?;
        check_positive("over.max_radius_m", self.max_radius_m)?;
        check_positive("over.still_s", self.still_s)?;
        check_positive("over.still_m", self.still_m)?;
        check_non_negative("over.commit_m", self.commit_m)?;
        check_non_negative("over.max_offset_m", self.max_offset_m)?;
        check_non_negative("over.release_m", self.release_m)?;
        Ok(())
    }

    /// The MP's height for passing over an obstacle of height `h_o` (its bottom `clearance_m`
    /// above the top), m, or `None` where the cables cannot lift it that high within
    /// `max_radius_m`.
    pub fn lift_height_m(&self, h_o: f64, robot: &RobotParams) -> Option<f64> {
        let z = h_o + robot.mp_radius_m + self.clearance_m;
        let top = robot.hanging_height_m(self.max_radius_m.min(robot.cable_length_m))?;
        (h_o.is_finite() && z <= top).then_some(z)
    }
}

/// The choice for one obstacle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Choice {
    /// Not made yet (the obstacle moves): the target stays level, the controller goes round.
    Undecided,
    /// Pass over it with the MP at this height, m.
    Over(f64),
    /// Go round it.
    Round,
}

/// The choice, obstacle by obstacle, from the measurements it is fed.
#[derive(Debug, Clone)]
pub struct OverChoice {
    config: OverConfig,
    robot: RobotParams,
    choice: Choice,
    /// The obstacle's positions over `still_s` until the choice is made; the obstacle they and
    /// the choice belong to (another one starts afresh).
    history: PositionHistory,
    /// The MP has passed over the obstacle chosen to be passed over: the target is level again.
    released: bool,
}

impl OverChoice {
    /// A choice with these settings for this robot (see [`OverConfig::validate`]).
    pub fn new(config: OverConfig, robot: &RobotParams) -> Self {
        Self {
            config,
            robot: robot.clone(),
            choice: Choice::Undecided,
            history: PositionHistory::default(),
            released: false,
        }
    }

    /// Forgets every choice (a new episode or run).
    pub fn reset(&mut self) {
        self.choice = Choice::Undecided;
        self.history.clear();
        self.released = false;
    }

    /// Whether the MP has passed over the obstacle chosen to be passed over (the target is
    /// level again).
    pub fn released(&self) -> bool {
        self.released
    }

    /// The choice made so far for the obstacle last observed.
    pub fn choice(&self) -> Choice {
        self.choice
    }

    /// The choice for obstacle `o` measured at `t_s` with the MP at `mp` and the target
    /// beyond the obstacle at `target` (F_I), after taking this measurement into account.
    /// Non-finite measurements are ignored (the choice stands).
    pub fn observe(&mut self, t_s: f64, mp: DVec3, target: DVec3, o: &ObstacleState) -> Choice {
        let p = o.p.truncate();
        if !(t_s.is_finite() && p.is_finite() && mp.is_finite() && target.is_finite()) {
            return self.choice;
        }
        if self.history.starts_afresh(t_s, o.id) {
            self.reset();
            self.history.start(o.id);
        }
        // Where the MP stands on the line from the obstacle's centre to the target: along it
        // (positive past the centre) and beside it.
        let d = (target.truncate() - p).normalize_or_zero();
        let rel = mp.truncate() - p;
        let (along, beside) = (rel.dot(d), rel.dot(d.perp()).abs());
        if let Choice::Over(_) = self.choice {
            self.released |= along - o.radius_m() >= self.config.release_m;
        }
        if self.choice != Choice::Undecided {
            return self.choice;
        }
        let c = &self.config;
        self.history.push(t_s, p, c.still_s);
        let surface = (p - mp.truncate()).length() - o.radius_m();
        let Some(z) = c.lift_height_m(o.height_m, &self.robot) else {
            self.choice = Choice::Round;
            return self.choice;
        };
        if surface < c.commit_m {
            self.choice = Choice::Round;
            return self.choice;
        }
        let samples = self.history.samples();
        let span = t_s - samples.front().map_or(t_s, |&(t, _)| t);
        let still =
            span >= c.still_s - 1e-9 && samples.iter().all(|&(_, q)| (q - p).length() <= c.still_m);
        if still {
            let before = -along - o.radius_m();
            self.choice = if d != DVec2::ZERO && before >= c.commit_m && beside <= c.max_offset_m {
                Choice::Over(z)
            } else {
                Choice::Round
            };
        }
        self.choice
    }

    /// `target` (F_I) as the avoidance controller should see it when it lies beyond obstacle
    /// `o`: at the height of passing over where that is the choice and the MP has not passed
    /// over yet, else unchanged.
    pub fn target_for(&self, target: DVec3, o: &ObstacleState) -> DVec3 {
        match self.choice {
            Choice::Over(z) if self.history.id() == Some(o.id) && !self.released => {
                DVec3::new(target.x, target.y, z)
            }
            _ => target,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obstacle(x: f64, y: f64, h: f64) -> ObstacleState {
        ObstacleState {
            id: 3,
            p: DVec3::new(x, y, 0.0),
            diameter_m: 0.32,
            height_m: h,
        }
    }

    const MP: DVec3 = DVec3::new(0.0, 0.0, 0.263);
    const TARGET: DVec3 = DVec3::new(2.0, 0.0, 0.263);

    /// Feeds `o_at(t)` every `dt` for `secs` and returns the last choice.
    fn feed(c: &mut OverChoice, dt: f64, secs: f64, o_at: impl Fn(f64) -> ObstacleState) -> Choice {
        feed_from(c, MP, dt, secs, o_at)
    }

    fn feed_from(
        c: &mut OverChoice,
        mp: DVec3,
        dt: f64,
        secs: f64,
        o_at: impl Fn(f64) -> ObstacleState,
    ) -> Choice {
        let mut last = Choice::Undecided;
        let n = (secs / dt).round() as u32;
        for k in 0..=n {
            let t = dt * f64::from(k);
            last = c.observe(t, mp, TARGET, &o_at(t));
        }
        last
    }

    #[test]
    fn the_paper_s_low_obstacle_standing_still_is_passed_over_and_the_high_one_gone_round() {
        let robot = RobotParams::default();
        let mut c = OverChoice::new(OverConfig::default(), &robot);
        // Undecided until it has stood still for half a second (0.1 s decisions).
        assert_eq!(
            feed(&mut c, 0.1, 0.3, |_| obstacle(1.0, 0.0, 0.33)),
            Choice::Undecided
        );
        let Choice::Over(z) = feed(&mut c, 0.1, 0.6, |_| obstacle(1.0, 0.0, 0.33)) else {
            panic!("{:?}", c.choice());
        };
        // The MP's bottom 10 cm above the top; the cables reach that within 0.58 m.
        assert!((z - (0.33 + 0.05 + 0.10)).abs() < 1e-12);
        let top = robot.hanging_height_m(0.58).unwrap();
        assert!(z < top, "{z} {top}");
        let mut c = OverChoice::new(OverConfig::default(), &robot);
        assert_eq!(
            c.observe(0.0, MP, TARGET, &obstacle(1.0, 0.0, 0.92)),
            Choice::Round
        );
        // The highest passed over, about 0.36 m.
        let cfg = OverConfig::default();
        assert!(cfg.lift_height_m(0.35, &robot).is_some());
        assert!(cfg.lift_height_m(0.37, &robot).is_none());
        assert!(cfg.lift_height_m(f64::NAN, &robot).is_none());
    }

    #[test]
    fn a_moving_obstacle_is_not_passed_over_until_it_stops_and_then_only_if_far_enough() {
        let robot = RobotParams::default();
        // Walking at 0.05 m/s (the slowest training obstacles), with 2 mm of noise: never still.
        let mut c = OverChoice::new(OverConfig::default(), &robot);
        let noise = |t: f64| 0.002 * (37.0 * t).sin();
        let walk = |t: f64| obstacle(1.2, -1.0 + 0.05 * t + noise(t), 0.3);
        assert_eq!(feed(&mut c, 0.02, 10.0, walk), Choice::Undecided);
        // It stops at 20 s with its surface 1.04 m ahead: over within 0.5 s (its last 0.3 s of
        // walking are within 15 mm of where it stops).
        let stops = |t: f64| obstacle(1.2, (-1.0 + 0.05 * t).min(0.0) + noise(t), 0.3);
        let mut c = OverChoice::new(OverConfig::default(), &robot);
        assert_eq!(feed(&mut c, 0.02, 19.9, stops), Choice::Undecided);
        assert!(matches!(feed(&mut c, 0.02, 20.6, stops), Choice::Over(_)));
        // One that comes within 0.40 m before it stops is gone round, and stays so.
        let near = |t: f64| obstacle(0.5, (-1.0 + 0.1 * t).min(0.0), 0.3);
        let mut c = OverChoice::new(OverConfig::default(), &robot);
        assert_eq!(feed(&mut c, 0.1, 20.0, near), Choice::Round);
        // One that stops beside the MP (a formation going round it), or too near, is gone
        // round.
        let o = obstacle(1.0, 0.0, 0.3);
        let beside = DVec3::new(0.9, -0.5, 0.263);
        let mut c = OverChoice::new(OverConfig::default(), &robot);
        assert_eq!(feed_from(&mut c, beside, 0.1, 1.0, |_| o), Choice::Round);
        let near = DVec3::new(0.5, 0.1, 0.263);
        let mut c = OverChoice::new(OverConfig::default(), &robot);
        assert_eq!(feed_from(&mut c, near, 0.1, 1.0, |_| o), Choice::Round);
        let off = DVec3::new(0.2, -0.2, 0.263);
        let mut c = OverChoice::new(OverConfig::default(), &robot);
        assert!(matches!(
            feed_from(&mut c, off, 0.1, 1.0, |_| o),
            Choice::Over(_)
        ));
    }

    #[test]
    fn a_choice_holds_for_its_obstacle_and_another_obstacle_starts_afresh() {
        let robot = RobotParams::default();
        let mut c = OverChoice::new(OverConfig::default(), &robot);
        let o = obstacle(1.0, 0.0, 0.3);
        assert!(matches!(feed(&mut c, 0.1, 1.0, |_| o), Choice::Over(_)));
        // The MP comes close: still over (the choice holds); a non-finite measurement changes
        // nothing.
        assert!(matches!(
            c.observe(1.1, DVec3::new(0.8, 0.0, 0.4), TARGET, &o),
            Choice::Over(_)
        ));
        assert!(matches!(
            c.observe(1.2, DVec3::NAN, TARGET, &o),
            Choice::Over(_)
        ));
        let t = DVec3::new(1.6, 0.0, 0.263);
        assert!((c.target_for(t, &o).z - 0.45).abs() < 1e-12);
        // Once the MP is 0.30 m past the far side the target is level again, for good.
        let past = DVec3::new(1.0 + 0.16 + 0.31, 0.0, 0.45);
        assert!(matches!(c.observe(1.25, past, TARGET, &o), Choice::Over(_)));
        assert!(c.released());
        assert_eq!(c.target_for(t, &o), t);
        assert!(matches!(c.observe(1.27, MP, TARGET, &o), Choice::Over(_)));
        assert_eq!(c.target_for(t, &o), t);
        let other = ObstacleState { id: 4, ..o };
        assert_eq!(c.target_for(t, &other), t);
        assert_eq!(c.observe(1.3, MP, TARGET, &other), Choice::Undecided);
        assert_eq!(c.target_for(t, &other), t);
    }

    #[test]
    fn bad_settings_are_named() {
        let bad = OverConfig {
            still_s: 0.0,
            ..OverConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().field(), Some("over.still_s"));
        assert!(OverConfig::default().validate().is_ok());
    }
}
