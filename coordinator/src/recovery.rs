//! Stall recovery: a fallback avoidance controller for when the primary one stops making
//! progress.
//!
//! The learned policy has a failure the safety shield cannot see, because nothing unsafe
//! happens: in states it was not trained on (a formation deformed by one detour meeting the
//! next obstacle) its velocities fall to about zero, and the fused command (eq. 13) is the
//! TTC's small share, pulling towards a target past the obstacle that the formation cannot
//! reach straight. The formation then stands still beside the obstacle until the run ends (a
//! stall; `docs/LEARNING.md`). A lab robot does not wait for ever: like the recovery
//! behaviours of a navigation stack, [`WithRecovery`] watches the progress towards the target
//! the avoidance controller is given and, when there is none for a while, hands the avoidance
//! to a fallback controller (the policy's own teacher, the scripted detour planner) until that
//! target changes: the obstacle it lay beyond is passed, or another one is in the way. Then the
//! primary controller takes over again.
//!
//! Progress is either of two things: the MP's projection on the path advancing by
//! [`RecoveryConfig::min_progress_m`] (tracking, or going round alongside the obstacle), or the
//! horizontal distance from the MP to the target the controller is given (its state, F_M: the
//! MP at the origin) falling by as much (heading for a point beyond the obstacle). A stall is
//! neither for [`RecoveryConfig::window_s`] while an obstacle has a share of the command (the
//! fusion weight of eq. 14 above 0: otherwise the TTC alone drives) and the MP is more than
//! [`RecoveryConfig::goal_margin_m`] from the path's end (a formation at the goal stands
//! still). The coordinator tells the controller where the run stands each period before it
//! acts ([`Headway`], [`AvoidanceController::headway`]). The fallback drives until the target
//! changes, by more than [`RecoveryConfig::target_jump_m`] in one period (the MP moves 4 mm in a
//! period at the speed limit; a target beyond the next obstacle is 0.35 m or more away), or no
//! obstacle has a share of the command any more. The fallback only ever replaces the avoidance
//! controller's velocities: the fusion, the shield and the limits apply to them as to any
//! other.

use cdpr_oac::OacState;
use cdpr_oac::over::OverConfig;
use cdpr_proto::NUM_BASES;
use glam::DVec2;
use serde::{Deserialize, Serialize};

use crate::avoidance::AvoidanceController;

/// When the stall recovery hands over and back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecoveryConfig {
    /// How long without progress makes a stall, s. Every second of a stall is lost to the
    /// run's time: of the 21 scenarios of two obstacles (`--mix two-obstacles`, seed 7400) that
    /// missed the goal with 8 s, 18 reached it with 3 s, 15 with 4 s, 13 with 5 s. With 3 s the
    /// teacher took over from the policy in the paper's own scenarios too (`low-obstacle`,
    /// `high-obstacle`: a formation waiting for the obstacle to walk in), with 4 s in neither.
    pub window_s: f64,
    /// The MP's projection on the path advancing, or its distance to the target falling, by
    /// this much is progress, m.
    pub min_progress_m: f64,
    /// Nearer the path's end than this is never a stall, m.
    pub goal_margin_m: f64,
    /// A target that moves by more than this in one period is a new target, m.
    pub target_jump_m: f64,
}

impl Default for RecoveryConfig {
    fn default() -> Self {
        Self {
            window_s: 4.0,
            min_progress_m: 0.05,
            goal_margin_m: 0.1,
            target_jump_m: 0.1,
        }
    }
}

/// Where the run stands this period, as the coordinator sees it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Headway {
    /// Arc length of the MP's projection on the path, m.
    pub s_mp_m: f64,
    /// Arc length left to the path's end, m.
    pub remaining_m: f64,
    /// Fusion weight of the avoidance controller (eq. 14).
    pub alpha: f64,
}

/// The progress watch of [`WithRecovery`], alone (pure logic, one call per period).
#[derive(Debug, Clone)]
pub struct StallWatch {
    config: RecoveryConfig,
    period_s: f64,
    /// The window in periods.
    window_periods: u64,
    /// Periods since the last progress (or new target).
    still_periods: u64,
    /// The distance to the target then, m: progress is measured from it.
    anchor_m: f64,
    /// The MP's projection on the path then, m.
    anchor_s_m: f64,
    /// The target last period (F_M, horizontal), m.
    last_target: Option<DVec2>,
}

/// What the watch saw this period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Watch {
    /// Progress, or not long enough without it.
    Moving,
    /// No progress for the whole window.
    Stalled,
    /// The target changed this period (the watch starts again).
    NewTarget,
    /// No obstacle has a share of the command (the watch starts again).
    Clear,
}

impl StallWatch {
    /// A watch called once every `period_s`.
    pub fn new(config: RecoveryConfig, period_s: f64) -> Self {
        Self {
            window_periods: (config.window_s / period_s).round().max(1.0) as u64,
            config,
            period_s,
            still_periods: 0,
            anchor_m: f64::INFINITY,
            anchor_s_m: f64::NEG_INFINITY,
            last_target: None,
        }
    }

    /// Starts again (new run).
    pub fn reset(&mut self) {
        *self = Self::new(self.config.clone(), self.period_s);
    }

    /// One period: the target as the avoidance controller sees it (F_M), and where the run
    /// stands.
    pub fn observe(&mut self, target: DVec2, headway: &Headway) -> Watch {
        let jumped = self
            .last_target
            .is_some_and(|last| (target - last).length() > self.config.target_jump_m);
        self.last_target = Some(target);
        let d = target.length();
        let restart = |w: &mut Self| {
            w.still_periods = 0;
            w.anchor_m = d;
            w.anchor_s_m = headway.s_mp_m;
        };
        if jumped {
            restart(self);
            return Watch::NewTarget;
        }
        let progress = d < self.anchor_m - self.config.min_progress_m
            || headway.s_mp_m > self.anchor_s_m + self.config.min_progress_m;
        if progress || headway.alpha <= 0.0 || headway.remaining_m < self.config.goal_margin_m {
            restart(self);
            return if headway.alpha <= 0.0 {
                Watch::Clear
            } else {
                Watch::Moving
            };
        }
        self.still_periods += 1;
        if self.still_periods >= self.window_periods {
            Watch::Stalled
        } else {
            Watch::Moving
        }
    }
}

/// An avoidance controller with a fallback for its stalls (see the module's description).
pub struct WithRecovery {
    primary: Box<dyn AvoidanceController>,
    fallback: Box<dyn AvoidanceController>,
    watch: StallWatch,
    headway: Headway,
    recovering: bool,
}

impl WithRecovery {
    /// `primary`, handing over to `fallback` when it stalls; called once every `period_s`.
    pub fn new(
        primary: Box<dyn AvoidanceController>,
        fallback: Box<dyn AvoidanceController>,
        config: RecoveryConfig,
        period_s: f64,
    ) -> Self {
        Self {
            primary,
            fallback,
            watch: StallWatch::new(config, period_s),
            headway: Headway::default(),
            recovering: false,
        }
    }
}

impl AvoidanceController for WithRecovery {
    fn name(&self) -> &str {
        self.primary.name()
    }
    fn act(&mut self, state: &OacState) -> [DVec2; NUM_BASES] {
        match self.watch.observe(state.target().truncate(), &self.headway) {
            Watch::Stalled => self.recovering = true,
            Watch::NewTarget | Watch::Clear if self.recovering => {
                self.recovering = false;
                // It decides afresh on this state, not on one held from before the stall.
                self.primary.reset();
            }
            _ => {}
        }
        if self.recovering {
            self.fallback.act(state)
        } else {
            self.primary.act(state)
        }
    }
    fn reset(&mut self) {
        self.primary.reset();
        self.fallback.reset();
        self.watch.reset();
        self.recovering = false;
    }
    fn targets_beyond_obstacles(&self) -> bool {
        self.primary.targets_beyond_obstacles()
    }
    fn obstacle_lead_s(&self) -> f64 {
        self.primary.obstacle_lead_s()
    }
    fn over_choice(&self) -> Option<OverConfig> {
        self.primary.over_choice()
    }
    fn recovering(&self) -> bool {
        self.recovering
    }
    fn headway(&mut self, headway: &Headway) {
        self.headway = *headway;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Mid-path, an obstacle near (alpha 0.8), the MP's projection at `s`.
    fn at(s: f64) -> Headway {
        Headway {
            s_mp_m: s,
            remaining_m: 2.0,
            alpha: 0.8,
        }
    }

    #[test]
    fn neither_heading_nearer_the_target_nor_along_the_path_for_the_window_is_a_stall() {
        let mut w = StallWatch::new(RecoveryConfig::default(), 0.02);
        // 0.8 m from a target beyond the obstacle, closing at 0.06 m/s, the projection still:
        // never a stall.
        for k in 0..500 {
            let d = 0.8 - 0.06 * 0.02 * f64::from(k);
            assert_eq!(
                w.observe(DVec2::new(d.max(0.2), 0.0), &at(1.0)),
                Watch::Moving
            );
        }
        // Tracking: the target just ahead, the projection advancing at 0.06 m/s.
        let mut w = StallWatch::new(RecoveryConfig::default(), 0.02);
        for k in 0..5000 {
            let s = 0.06 * 0.02 * f64::from(k);
            assert_eq!(w.observe(DVec2::new(0.1, 0.0), &at(s)), Watch::Moving);
        }
        // Standing still, the target 0.1 m ahead or 0.5 m away: a stall after 4 s (200
        // periods), not before.
        for target in [DVec2::new(0.1, 0.0), DVec2::new(0.3, 0.4)] {
            let mut w = StallWatch::new(RecoveryConfig::default(), 0.02);
            let seen: Vec<_> = (0..201).map(|_| w.observe(target, &at(1.0))).collect();
            assert!(seen[..199].iter().all(|s| *s == Watch::Moving));
            assert_eq!(seen[200], Watch::Stalled);
        }
        // Creeping 1.2 cm a second (4.8 cm in the window) is no progress either.
        let mut w = StallWatch::new(RecoveryConfig::default(), 0.02);
        let stalled = (0..201).any(|k| {
            let d = 0.6 - 0.00024 * f64::from(k);
            w.observe(DVec2::new(d, 0.0), &at(1.0 + 0.00024 * f64::from(k))) == Watch::Stalled
        });
        assert!(stalled);
        // The target beyond the next obstacle: a new target.
        assert_eq!(w.observe(DVec2::new(1.1, 0.2), &at(1.0)), Watch::NewTarget);
        assert_eq!(w.observe(DVec2::new(1.1, 0.2), &at(1.0)), Watch::Moving);
    }

    #[test]
    fn standing_still_at_the_goal_or_with_no_obstacle_near_is_never_a_stall() {
        let mut w = StallWatch::new(RecoveryConfig::default(), 0.02);
        let at_goal = Headway {
            remaining_m: 0.02,
            ..at(3.0)
        };
        assert!((0..5000).all(|_| w.observe(DVec2::new(0.02, 0.0), &at_goal) == Watch::Moving));
        let clear = Headway {
            alpha: 0.0,
            ..at(1.0)
        };
        assert!((0..5000).all(|_| w.observe(DVec2::new(0.1, 0.0), &clear) == Watch::Clear));
    }

    /// Moves all bases at a fixed velocity.
    struct Constant(f64, &'static str);
    impl AvoidanceController for Constant {
        fn name(&self) -> &str {
            self.1
        }
        fn act(&mut self, _state: &OacState) -> [DVec2; NUM_BASES] {
            [DVec2::new(self.0, 0.0); NUM_BASES]
        }
    }

    fn state_with_target(x: f64) -> OacState {
        let mut s = [0.0; cdpr_oac::STATE_DIM];
        s[cdpr_oac::IDX_TARGET] = x;
        OacState(s)
    }

    #[test]
    fn the_fallback_drives_from_the_stall_until_the_target_changes_or_the_obstacle_is_gone() {
        let mut c = WithRecovery::new(
            Box::new(Constant(0.0, "primary")),
            Box::new(Constant(0.1, "fallback")),
            RecoveryConfig::default(),
            0.02,
        );
        assert_eq!(c.name(), "primary");
        let stall = |c: &mut WithRecovery| {
            c.headway(&at(1.0));
            (0..600).position(|_| c.act(&state_with_target(0.5))[0].x > 0.0)
        };
        assert_eq!(stall(&mut c), Some(200));
        assert!(c.recovering());
        // Still no progress: the fallback keeps driving. A new target: the primary again.
        assert_eq!(c.act(&state_with_target(0.5))[0].x, 0.1);
        assert_eq!(c.act(&state_with_target(1.2))[0].x, 0.0);
        assert!(!c.recovering());
        // Another stall, then no obstacle near: the primary again.
        c.reset();
        assert!(stall(&mut c).is_some());
        c.headway(&Headway {
            alpha: 0.0,
            ..at(1.0)
        });
        assert_eq!(c.act(&state_with_target(0.5))[0].x, 0.0);
        assert!(!c.recovering());
    }
}
