//! The target `p*_m` the controllers track: where it is on the trajectory, and the target reset
//! of Section III-A (SPEC section 6).

use cdpr_oac::surface_distance_m;
use cdpr_proto::msg::ObstacleState;
use cdpr_proto::path::Polyline;
use glam::DVec3;
use serde::{Deserialize, Serialize};

/// Settings of the target's progress along the path.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TargetConfig {
    /// The target never runs more than this arc length ahead of the MP's projection on the path,
    /// m. After a detour (or while an obstacle blocks the way) the target waits, so that the MP
    /// catches up and returns to the path instead of cutting a corner to a far target.
    pub max_lead_m: f64,
    /// The MP's projection is searched within this arc length around the last one, m, so that a
    /// path that comes back near itself does not make the MP jump along it.
    pub projection_window_m: f64,
    /// Step of the search for the first point outside an obstacle in the target reset, m.
    pub reset_step_m: f64,
    /// Margin added to the obstacle's radius and height for the target reset, m (the MP is a
    /// ball; a target on the cylinder's rim is still a collision).
    pub reset_margin_m: f64,
    /// The avoidance controller's target (see [`TargetTracker::avoidance_target`]) looks this far
    /// along the path ahead of the MP for an obstacle across it, m.
    pub avoidance_lookahead_m: f64,
    /// ... and is put this far beyond the obstacle's far side, m: where the policy's training
    /// episodes put their targets (0.25-0.50 m beyond, `cdpr_train::env`).
    pub avoidance_beyond_m: f64,
    /// ... and keeps looking this far behind the MP, m: once the MP has passed an obstacle its
    /// trailing bases have not (the formation reaches about 0.45 m behind the MP), and the target
    /// stays beyond the obstacle until the MP is there, so that the formation moves on clear of
    /// it (the policy never saw a target right at an obstacle behind it).
    pub avoidance_lookbehind_m: f64,
    /// A target behind its schedule (the trajectory's speed times the time run) advances this
    /// much faster until it is back on it, m/s (0: never; [`cdpr_proto::params::ScheduleParams`]).
    /// It still never runs more than `max_lead_m` ahead of the MP: the MP, not the target,
    /// sets how fast the formation catches up.
    pub catch_up_mps: f64,
    /// ... only while every obstacle's surface is farther than this from the MP, m.
    pub catch_up_clear_m: f64,
    /// The target is never more than this arc length behind the MP's projection, nor taken
    /// past its schedule by it, m (infinite: no bound;
    /// [`cdpr_proto::params::ScheduleParams::max_lag_m`]). Round an obstacle the avoidance
    /// controller heads for a point beyond it while the target waits behind; a MP that comes
    /// out ahead of a late target is not held back waiting for it.
    pub max_lag_m: f64,
}

impl Default for TargetConfig {
    fn default() -> Self {
        Self {
            max_lead_m: 0.10,
            projection_window_m: 0.5,
            reset_step_m: 0.01,
            reset_margin_m: 0.05,
            avoidance_lookahead_m: 1.2,
            avoidance_beyond_m: 0.35,
            avoidance_lookbehind_m: 0.6,
            catch_up_mps: 0.0,
            catch_up_clear_m: 0.8,
            max_lag_m: f64::INFINITY,
        }
    }
}

/// The target's state along the path.
#[derive(Debug, Clone)]
pub struct TargetTracker {
    path: Polyline,
    speed_mps: f64,
    config: TargetConfig,
    s_target_m: f64,
    s_mp_m: f64,
    /// Where the target would be on the trajectory's schedule, m of arc length.
    s_schedule_m: f64,
}

/// The target of one period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Target `p*_m` after the reset, m, F_I.
    pub p: DVec3,
    /// Arc length of the nominal target (before the reset), m.
    pub s_nominal_m: f64,
    /// Arc length of the target after the reset, m.
    pub s_m: f64,
    /// Arc length of the MP's projection on the path, m.
    pub s_mp_m: f64,
    /// Whether the reset moved the target out of an obstacle.
    pub reset: bool,
}

/// How far along the path a MP must be for [`TargetTracker::seed`] to count it as a run under
/// way, m.
pub const JOIN_TOLERANCE_M: f64 = 0.01;

impl TargetTracker {
    /// A target starting at the beginning of `path`, advancing at `speed_mps`.
    pub fn new(path: Polyline, speed_mps: f64, config: TargetConfig) -> Self {
        Self {
            path,
            speed_mps,
            config,
            s_target_m: 0.0,
            s_mp_m: 0.0,
            s_schedule_m: 0.0,
        }
    }

    /// The path.
    pub fn path(&self) -> &Polyline {
        &self.path
    }

    /// Starts from where the MP stands: a coordinator that joins a run under way (restarted)
    /// takes the MP's place along the whole path as its progress, instead of the path's start,
    /// and as its schedule (it cannot know how late the run was).
    /// A MP within [`JOIN_TOLERANCE_M`] of the path's start changes nothing (a run from the
    /// start stays bit for bit the same).
    pub fn seed(&mut self, mp: DVec3) {
        let s = self.path.project_xy(mp.truncate()).1;
        if s > JOIN_TOLERANCE_M {
            self.s_mp_m = s;
            self.s_target_m = s;
            self.s_schedule_m = s;
        }
    }

    /// How late the target is: its schedule's arc length less its own, m (0 on schedule).
    pub fn late_m(&self) -> f64 {
        (self.s_schedule_m - self.s_target_m).max(0.0)
    }

    /// Advances by one period of `dt_s` given the measured MP and the obstacles in view
    /// (`obstacles`: those the target is reset out of and catches up clear of).
    pub fn advance(&mut self, dt_s: f64, mp: DVec3, obstacles: &[ObstacleState]) -> Target {
        let w = self.config.projection_window_m;
        let end = self.path.length_m();
        self.s_mp_m = self
            .path
            .project_xy_within(mp.truncate(), self.s_mp_m - w, self.s_mp_m + w)
            .1;
        self.s_schedule_m = (self.s_schedule_m + self.speed_mps * dt_s).min(end);
        let limit = (self.s_mp_m + self.config.max_lead_m).min(end);
        let on_pace = self.s_target_m + self.speed_mps * dt_s;
        let clear = || {
            obstacles
                .iter()
                .all(|o| surface_distance_m(mp, o) > self.config.catch_up_clear_m)
        };
        // A late target catches up, never past its schedule; on schedule (every run without a
        // hold-up) it advances exactly as the trajectory's speed has it.
        let next = if self.config.catch_up_mps > 0.0 && self.s_schedule_m > on_pace && clear() {
            (self.s_target_m + (self.speed_mps + self.config.catch_up_mps) * dt_s)
                .min(self.s_schedule_m)
        } else {
            on_pace
        };
        // A MP ahead of its target takes it along, never past its schedule: ahead of the
        // trajectory's time the formation waits for it.
        let taken_along = (self.s_mp_m - self.config.max_lag_m).min(self.s_schedule_m);
        self.s_target_m = next.min(limit.max(self.s_target_m)).max(taken_along);
        let s = self.reset(self.s_target_m, obstacles);
        Target {
            p: self.path.point_at(s),
            s_nominal_m: self.s_target_m,
            s_m: s,
            s_mp_m: self.s_mp_m,
            reset: s > self.s_target_m,
        }
    }

    /// Moves the nominal target forward to arc length `s_m` at once (never back): a crossing
    /// of the gate ([`crate::gate`]) sent the MP there, and the target must not pull it back
    /// into the lane it crossed.
    pub fn jump_to(&mut self, s_m: f64) {
        self.s_target_m = self.s_target_m.max(s_m.min(self.path.length_m()));
    }

    /// The target the avoidance controller sees in its state. The policy was trained on targets
    /// behind the obstacle (Section IV-C: "a target behind the obstacle such that moving straight
    /// to it collides"); the tracked target runs only `max_lead_m` ahead of the MP and the
    /// reset moves it out of a cylinder only once it is inside, when the formation's front is
    /// already at the obstacle. So when the path within `avoidance_lookahead_m` ahead of the MP
    /// crosses an obstacle's footprint (radius + margin, whatever its height: over or around is
    /// the controller's choice), the avoidance target is the path point `avoidance_beyond_m`
    /// past the crossing; otherwise it is `target`. The TTC keeps tracking `target`.
    pub fn avoidance_target(&self, target: &Target, obstacles: &[ObstacleState]) -> DVec3 {
        self.avoidance_target_beyond(target, obstacles).0
    }

    /// [`Self::avoidance_target`], and the index in `obstacles` of the obstacle it lies beyond
    /// (`None`: it is `target`).
    pub fn avoidance_target_beyond(
        &self,
        target: &Target,
        obstacles: &[ObstacleState],
    ) -> (DVec3, Option<usize>) {
        let m = self.config.reset_margin_m;
        let end = self.path.length_m();
        let across = |p: DVec3| {
            obstacles
                .iter()
                .position(|o| (p.truncate() - o.p.truncate()).length() < o.radius_m() + m)
        };
        let step = self.config.reset_step_m.max(1e-3);
        let from = (self.s_mp_m - self.config.avoidance_lookbehind_m).max(0.0);
        let until = (self.s_mp_m + self.config.avoidance_lookahead_m).min(end);
        // Crossing after crossing along the path: the first whose point beyond lies ahead of
        // both the tracked target and the MP is the one to go round or over. One already
        // passed (its point beyond behind the MP) hands on to the next, so that with several
        // obstacles on the path the target goes beyond each in turn.
        let mut s = from;
        while s < until {
            let Some(first) = across(self.path.point_at(s)) else {
                s += step;
                continue;
            };
            while s < end && across(self.path.point_at(s)).is_some() {
                s += step;
            }
            let beyond = (s + self.config.avoidance_beyond_m).min(end);
            if beyond > target.s_m && beyond > self.s_mp_m {
                return (self.path.point_at(beyond), Some(first));
            }
        }
        (target.p, None)
    }

    /// Target reset (Section III-A): if the target at arc length `s` lies inside an obstacle's
    /// cylinder (inflated by the margin), move it along the path to the first point outside
    /// every obstacle. If the path ends inside one, the target stays where it was.
    pub fn reset(&self, s: f64, obstacles: &[ObstacleState]) -> f64 {
        let m = self.config.reset_margin_m;
        let inside = |p: DVec3| {
            obstacles.iter().any(|o| {
                (p.truncate() - o.p.truncate()).length() < o.radius_m() + m
                    && p.z < o.p.z + o.height_m + m
            })
        };
        if !inside(self.path.point_at(s)) {
            return s;
        }
        let mut t = s;
        while t < self.path.length_m() {
            t = (t + self.config.reset_step_m).min(self.path.length_m());
            if !inside(self.path.point_at(t)) {
                return t;
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line() -> Polyline {
        Polyline::new(vec![DVec3::new(0.0, 0.0, 0.26), DVec3::new(3.0, 0.0, 0.26)])
    }

    fn obstacle(x: f64, h: f64) -> ObstacleState {
        ObstacleState {
            id: 0,
            p: DVec3::new(x, 0.0, 0.0),
            diameter_m: 0.32,
            height_m: h,
        }
    }

    #[test]
    fn a_tracker_seeded_mid_run_goes_on_from_the_mp() {
        let mut t = TargetTracker::new(line(), 0.1, TargetConfig::default());
        t.seed(DVec3::new(1.2, 0.01, 0.26));
        let next = t.advance(0.02, DVec3::new(1.2, 0.01, 0.26), &[]);
        assert!((next.s_m - 1.202).abs() < 1e-9, "{next:?}");
        // At the start, seeding changes nothing.
        let mut fresh = TargetTracker::new(line(), 0.1, TargetConfig::default());
        let mut seeded = fresh.clone();
        seeded.seed(DVec3::new(0.001, 0.0, 0.26));
        let mp = DVec3::new(0.001, 0.0, 0.26);
        assert_eq!(fresh.advance(0.02, mp, &[]), seeded.advance(0.02, mp, &[]));
    }

    #[test]
    fn target_advances_at_speed_but_waits_for_the_mp() {
        let mut t = TargetTracker::new(line(), 0.1, TargetConfig::default());
        // MP stuck at the start: the target stops 0.10 m ahead.
        let mut last = t.advance(0.02, DVec3::new(0.0, 0.0, 0.26), &[]);
        for _ in 0..100 {
            last = t.advance(0.02, DVec3::new(0.0, 0.0, 0.26), &[]);
        }
        assert!((last.s_m - 0.10).abs() < 1e-12, "{last:?}");
        // The MP moves on: the target advances at 0.1 m/s (2 mm per period) again.
        let next = t.advance(0.02, DVec3::new(0.5, 0.0, 0.26), &[]);
        assert!((next.s_m - 0.102).abs() < 1e-12, "{next:?}");
    }

    #[test]
    fn a_late_target_catches_up_on_a_clear_stretch_and_stops_at_its_schedule() {
        let config = TargetConfig {
            catch_up_mps: 0.05,
            ..TargetConfig::default()
        };
        let mut t = TargetTracker::new(line(), 0.1, config);
        let at = |x: f64| DVec3::new(x, 0.0, 0.26);
        // Held up at the start for 2 s: the target waits 0.10 m ahead, 0.10 m late.
        for _ in 0..100 {
            t.advance(0.02, at(0.0), &[]);
        }
        assert!((t.late_m() - 0.10).abs() < 1e-9, "{}", t.late_m());
        // An obstacle's surface 0.5 m from the MP: no catching up, the trajectory's pace.
        let near = obstacle(0.9, 0.33);
        let before = t.advance(0.02, at(0.5), &[near]).s_m;
        let next = t.advance(0.02, at(0.5), &[near]).s_m;
        assert!((next - before - 0.002).abs() < 1e-12, "{before} {next}");
        // Clear of it: 3 mm a period (0.15 m/s) until back on schedule, then 2 mm again.
        let far = obstacle(2.5, 0.33);
        let mut steps = Vec::new();
        let mut s = next;
        for _ in 0..200 {
            let n = t.advance(0.02, at(s), &[far]).s_m;
            steps.push(n - s);
            s = n;
        }
        assert!((steps[0] - 0.003).abs() < 1e-12, "{steps:?}");
        assert!((steps[199] - 0.002).abs() < 1e-12, "{steps:?}");
        assert_eq!(t.late_m(), 0.0);
        // On the schedule, never past it: 302 periods run at 2 mm each.
        assert!((s - 0.604).abs() < 1e-9, "{s}");
    }

    #[test]
    fn without_catching_up_a_late_target_stays_late() {
        let mut t = TargetTracker::new(line(), 0.1, TargetConfig::default());
        let at = |x: f64| DVec3::new(x, 0.0, 0.26);
        for _ in 0..100 {
            t.advance(0.02, at(0.0), &[]);
        }
        let mut s = t.advance(0.02, at(0.5), &[]).s_m;
        for _ in 0..100 {
            let n = t.advance(0.02, at(s), &[]).s_m;
            assert!((n - s - 0.002).abs() < 1e-12);
            s = n;
        }
        assert!(t.late_m() > 0.09, "{}", t.late_m());
    }

    #[test]
    fn a_mp_ahead_of_its_target_takes_it_along_no_more_than_the_lag_behind() {
        let config = TargetConfig {
            max_lag_m: 0.05,
            ..TargetConfig::default()
        };
        let mut t = TargetTracker::new(line(), 0.1, config);
        let at = |x: f64| DVec3::new(x, 0.0, 0.26);
        // Tracking from the start: the bound never acts (the target leads the MP).
        let s = t.advance(0.02, at(0.0), &[]).s_m;
        assert!((s - 0.002).abs() < 1e-12);
        // Held up for 5 s (the schedule 0.5 m on, the target 0.1 m), the MP comes out 0.4 m
        // along (a detour towards a point beyond an obstacle): the target at once 0.05 m
        // behind it, then on at the trajectory's pace.
        for _ in 0..249 {
            t.advance(0.02, at(0.0), &[]);
        }
        let s = t.advance(0.02, at(0.4), &[]).s_m;
        assert!((s - 0.35).abs() < 1e-12, "{s}");
        let next = t.advance(0.02, at(0.4), &[]).s_m;
        assert!((next - 0.352).abs() < 1e-12, "{next}");
        // Never past its schedule: a MP ahead of the trajectory's time waits for its target.
        let s = t.advance(0.02, at(1.5), &[]).s_m;
        assert!((s - 0.506).abs() < 1e-12, "{s}");
        // Unbounded (the default, and the TTC alone): the target stays behind.
        let mut t = TargetTracker::new(line(), 0.1, TargetConfig::default());
        t.advance(0.02, at(0.0), &[]);
        let s = t.advance(0.02, at(0.4), &[]).s_m;
        assert!((s - 0.004).abs() < 1e-12, "{s}");
    }

    #[test]
    fn target_inside_an_obstacle_moves_to_the_first_point_behind_it() {
        let t = TargetTracker::new(line(), 0.1, TargetConfig::default());
        // Cylinder at x = 1.5, radius 0.16 + margin 0.05: first point outside is x >= 1.71.
        let s = t.reset(1.5, &[obstacle(1.5, 0.33)]);
        assert!((s - 1.71).abs() < 0.011, "{s}");
        // A target just before the cylinder is left alone.
        assert_eq!(t.reset(1.2, &[obstacle(1.5, 0.33)]), 1.2);
        // An obstacle well below the target height does not reset it: 0.1 + 0.05 < 0.26.
        assert_eq!(t.reset(1.5, &[obstacle(1.5, 0.10)]), 1.5);
        // The path ends inside the obstacle: the target stays.
        assert_eq!(t.reset(2.9, &[obstacle(3.0, 0.5)]), 2.9);
    }

    #[test]
    fn the_avoidance_target_lies_beyond_an_obstacle_across_the_path_ahead() {
        let mut t = TargetTracker::new(line(), 0.05, TargetConfig::default());
        let o = obstacle(1.0, 0.9);
        // MP at x = 0.3: the obstacle (radius 0.16 + margin 0.05) crosses the path 0.49 m ahead,
        // within the 1.2 m look-ahead: the target is 0.35 m past its far side (x = 1.21).
        let target = t.advance(0.02, DVec3::new(0.3, 0.0, 0.26), &[o]);
        let p = t.avoidance_target(&target, &[o]);
        assert!((p.x - (1.0 + 0.21 + 0.35)).abs() < 0.011, "{p}");
        // Nothing within the look-ahead (and no obstacle at all): the tracked target.
        let far = obstacle(2.8, 0.9);
        assert_eq!(t.avoidance_target(&target, &[far]), target.p);
        assert_eq!(t.avoidance_target(&target, &[]), target.p);
    }

    #[test]
    fn the_avoidance_target_stays_beyond_an_obstacle_the_mp_has_just_passed() {
        let o = obstacle(1.0, 0.9);
        let mut t = TargetTracker::new(line(), 0.05, TargetConfig::default());
        // Walk the MP's projection along to x = 1.3: past the obstacle's far side (1.21), with
        // its trailing bases still beside it. The target stays 0.35 m past the far side.
        let mut target = t.advance(0.02, DVec3::new(0.3, 0.0, 0.26), &[o]);
        for k in 1..=10 {
            target = t.advance(0.02, DVec3::new(0.3 + 0.1 * k as f64, 0.0, 0.26), &[o]);
        }
        let p = t.avoidance_target(&target, &[o]);
        assert!((p.x - 1.56).abs() < 0.011, "{p}");
        // Once the MP is beyond that point too, the tracked target again.
        for k in 1..=4 {
            target = t.advance(0.02, DVec3::new(1.3 + 0.1 * k as f64, 0.0, 0.26), &[o]);
        }
        assert_eq!(t.avoidance_target(&target, &[o]), target.p);
        // An obstacle more than the look-behind (0.6 m) behind the MP is forgotten.
        let behind = obstacle(0.7, 0.9);
        assert_eq!(t.avoidance_target(&target, &[behind]), target.p);
    }

    #[test]
    fn with_two_obstacles_on_the_path_the_avoidance_target_goes_beyond_each_in_turn() {
        // Far sides at x = 1.21 and 2.41; points beyond at 1.56 and 2.76.
        let (first, second) = (obstacle(1.0, 0.9), obstacle(2.2, 0.9));
        let both = [first, second];
        let mut t = TargetTracker::new(line(), 0.05, TargetConfig::default());
        let target = t.advance(0.02, DVec3::new(0.3, 0.0, 0.26), &both);
        let (p, beyond) = t.avoidance_target_beyond(&target, &both);
        assert!(
            (p.x - 1.56).abs() < 0.011 && beyond == Some(0),
            "{p} {beyond:?}"
        );
        // The MP past the first's point beyond, the first still within the look-behind: the
        // target lies beyond the second, not at the tracked target.
        let mut target = target;
        for k in 1..=13 {
            target = t.advance(0.02, DVec3::new(0.3 + 0.1 * k as f64, 0.0, 0.26), &both);
        }
        let (p, beyond) = t.avoidance_target_beyond(&target, &both);
        assert!(
            (p.x - 2.76).abs() < 0.011 && beyond == Some(1),
            "{p} {beyond:?}"
        );
    }
}
