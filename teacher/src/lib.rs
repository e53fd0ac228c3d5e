//! A scripted detour planner: the teacher of the learned policy.
//!
//! It sees only the 28-number OAC state (F_M, the MP at the origin), so it can label any state
//! the learner visits (see `cdpr-train`), and it acts through the same interface as the APF and
//! the SAC policy. It is not the paper's controller: it is the demonstrator that makes SAC's
//! exploration of a 8-dimensional action space tractable on two cores (SPEC 10.6).
//!
//! Each call:
//! 1. **Path of the MP**: the shortest path to the target around a disk of radius
//!    `r_o + clearance` about the obstacle (shrunk so that the target lies outside it: targets sit
//!    close behind the obstacle), followed at `cruise_mps`, slowing as `k_target * remaining`
//!    near the end.
//! 2. **Shape of the formation**: the four bases on the circle of the radius that hangs the MP at
//!    the target's height, at angles that leave a gap facing the obstacle: a square (gap 90
//!    degrees) when the obstacle is far, opening to `gap_near_deg` as it comes within
//!    `gap_near_m`, so that neither a base nor a cable lies between the MP and the obstacle. The
//!    bases keep their counter-clockwise order; the slot of each is the cyclic assignment that
//!    moves them least.
//! 3. Base velocity = MP velocity + `k_shape` x (slot - base), all four scaled down together so
//!    that none exceeds the speed limit (the formation keeps its shape while it slows). With
//!    `drive_on_circle` the pull to the slot is polar about the MP (radially to the circle, along
//!    it to the slot's angle), so that a turning formation does not shrink; with
//!    `rotation_commit_mps` a formation already turning keeps turning that way where two
//!    assignments of bases to slots nearly tie (read from the previous action, as the side of
//!    the detour is). Both make the teacher easier to imitate (docs/LEARNING.md).
//!
//! With `over` (off by default), an obstacle low enough for the MP to clear is passed over
//! instead: the MP waits `over_standoff_m` before it on the line to the target, following it
//! while it moves, as the formation spreads into a rectangle wide across the path (lifting the
//! MP); once the MP is high enough it passes with the bases on both sides, and the formation
//! closes again past it. The waiting point matters: without it a low obstacle still moving
//! walks into a straddling base. With `over_told` the choice is the coordinator's instead
//! (`cdpr_oac::over`), told through the target's height.
//!
//! Modules: [`config`] (settings), [`path`] (the MP's path round the obstacle), [`formation`]
//! (the bases' circle and velocities), [`around`] (going round), [`over`] (passing over).

pub mod config;
pub mod path;

mod around;
mod formation;
mod over;

use cdpr_coordinator::ControllerKind;
use cdpr_coordinator::avoidance::{Apf, ApfConfig, AvoidanceController};
use cdpr_coordinator::recovery::{RecoveryConfig, WithRecovery};
use cdpr_oac::OacState;
use cdpr_oac::over::OverConfig;
use cdpr_proto::NUM_BASES;
use cdpr_proto::params::RobotParams;
use glam::DVec2;

pub use config::DetourConfig;
pub use path::{path_around_disk, path_around_disk_on};

/// The detour planner (memoryless: a function of the state).
#[derive(Debug, Clone)]
pub struct Detour {
    config: DetourConfig,
    robot: RobotParams,
}

impl Detour {
    /// A planner for this robot.
    pub fn new(config: DetourConfig, robot: &RobotParams) -> Self {
        Self {
            config,
            robot: robot.clone(),
        }
    }

    /// The four velocities for a state (plain function; see the module's description).
    pub fn velocities(&self, state: &OacState) -> [DVec2; NUM_BASES] {
        let plan = self
            .plan_over_or_told(state)
            .unwrap_or_else(|| self.plan_around(state));
        self.drive(state, plan)
    }

    /// Whether the planner passes over the obstacle in this state (else it goes round).
    pub fn passing_over(&self, state: &OacState) -> bool {
        self.plan_over_or_told(state).is_some()
    }
}

/// The avoidance controller of a kind that needs no model file, with its default settings, for
/// this robot: `None` for the TTC alone, the APF, or this teacher.
pub fn classical_avoidance(
    kind: ControllerKind,
    robot: &RobotParams,
) -> Option<Box<dyn AvoidanceController>> {
    match kind {
        ControllerKind::Ttc => None,
        ControllerKind::Apf => Some(Box::new(Apf::new(ApfConfig::default(), robot))),
        ControllerKind::Detour => Some(Box::new(Detour::new(DetourConfig::default(), robot))),
    }
}

/// The teacher a policy was trained with, from its training configuration (the ONNX file's
/// `cdpr.training_config`, JSON): its `imitation.detour`. `None` where it has none or that does
/// not parse as a [`DetourConfig`].
pub fn teacher_of(training_config_json: &str) -> Option<DetourConfig> {
    let v: serde_json::Value = serde_json::from_str(training_config_json).ok()?;
    serde_json::from_value(v.get("imitation")?.get("detour")?.clone()).ok()
}

/// `primary` with the stall recovery of `cdpr_coordinator::recovery`, this teacher its
/// fallback; the coordinator calls it once every `period_s`.
pub fn with_recovery(
    primary: Box<dyn AvoidanceController>,
    teacher: DetourConfig,
    robot: &RobotParams,
    period_s: f64,
) -> Box<dyn AvoidanceController> {
    Box::new(WithRecovery::new(
        primary,
        Box::new(Detour::new(teacher, robot)),
        RecoveryConfig::default(),
        period_s,
    ))
}

impl AvoidanceController for Detour {
    fn name(&self) -> &str {
        "detour"
    }

    fn act(&mut self, state: &OacState) -> [DVec2; NUM_BASES] {
        self.velocities(state)
    }

    fn targets_beyond_obstacles(&self) -> bool {
        true
    }

    /// Told the choice through the target's height (`over_told`): the coordinator makes it.
    fn over_choice(&self) -> Option<OverConfig> {
        self.config.over_told.then(OverConfig::default)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formation::{formation_motion_mps, spreading_mps};
    use std::f64::consts::PI;

    #[test]
    fn the_teacher_of_a_training_configuration_is_its_imitation_detour() {
        let t = teacher_of(r#"{"imitation": {"detour": {"over_told": true, "cruise_mps": 0.18}}}"#)
            .unwrap();
        assert!(t.over_told);
        assert_eq!(t.cruise_mps, 0.18);
        assert_eq!(teacher_of(r#"{"imitation": {}}"#), None);
        assert_eq!(teacher_of("not json"), None);
        assert_eq!(
            teacher_of(r#"{"imitation": {"detour": {"speed": 1}}}"#),
            None
        );
    }

    #[test]
    fn a_clear_path_goes_straight() {
        let (d, len) = path_around_disk(DVec2::new(1.0, 0.0), DVec2::new(0.5, 1.0), 0.3);
        assert!((d - DVec2::X).length() < 1e-12);
        assert!((len - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_blocked_path_leaves_on_a_tangent_of_the_shorter_side() {
        // Obstacle slightly left of the line: go round on the right (clockwise, negative y).
        let c = DVec2::new(1.0, 0.05);
        let (d, len) = path_around_disk(DVec2::new(2.0, 0.0), c, 0.4);
        assert!(d.y < 0.0 && d.x > 0.0, "{d}");
        // The first leg is tangent: perpendicular to the radius at the touching point.
        let dp = c.length();
        let tp = (dp * dp - 0.16).sqrt();
        let q = d * tp;
        assert!(((q - c).length() - 0.4).abs() < 1e-9);
        assert!((q - c).dot(d).abs() < 1e-9);
        assert!(len > 2.0 && len < 2.0 + 0.4 * PI);
    }

    /// The MP at the origin of F_M, the bases (counter-clockwise from the front left) on a
    /// rectangle wide across +x hanging it at `mp_z`, a low cylinder (d 0.32, h 0.25) at
    /// (`obstacle_x`, `obstacle_y`), the target past it on the x axis, the previous command
    /// zero.
    fn over_state(detour: &Detour, mp_z: f64, obstacle_x: f64, obstacle_y: f64) -> OacState {
        use cdpr_oac::{IDX_BASES, IDX_DIAMETER, IDX_HEIGHT, IDX_OBSTACLE, IDX_TARGET};
        let r = detour.radius_for(mp_z);
        let phi = 65f64.to_radians();
        let mut s = [0.0; cdpr_oac::STATE_DIM];
        s[IDX_TARGET] = obstacle_x + 0.16 + 0.4;
        for (i, a) in [phi, PI - phi, PI + phi, -phi].iter().enumerate() {
            let b = DVec2::from_angle(*a) * r;
            s[IDX_BASES + 3 * i..IDX_BASES + 3 * i + 3].copy_from_slice(&[b.x, b.y, -mp_z]);
        }
        s[IDX_TARGET + 2] = 0.263 - mp_z;
        s[IDX_OBSTACLE..IDX_OBSTACLE + 3].copy_from_slice(&[obstacle_x, obstacle_y, -mp_z]);
        s[IDX_DIAMETER] = 0.32;
        s[IDX_HEIGHT] = 0.25;
        OacState(s)
    }

    #[test]
    fn told_the_choice_it_passes_over_where_the_target_is_raised_and_closes_past_the_obstacle() {
        use cdpr_oac::IDX_TARGET;
        let c = DetourConfig {
            over_told: true,
            ..DetourConfig::default()
        };
        let detour = Detour::new(c.clone(), &RobotParams::default());
        let wait_x = 0.16 + c.over_standoff_m;
        // The state's target level (0.263 m) before a 0.25 m obstacle: round, whatever its
        // height, even with the formation lifted.
        for mp_z in [0.263, 0.40] {
            let level = over_state(&detour, mp_z, wait_x, 0.0);
            assert!(!detour.passing_over(&level), "level target, MP at {mp_z}");
        }
        // Raised to the height of the pass (0.25 + 0.05 + 0.10): wait there until the MP is
        // high enough, then pass.
        let raised = |mp_z: f64, x: f64| {
            let mut s = over_state(&detour, mp_z, x, 0.0);
            s.0[IDX_TARGET + 2] = 0.40 - mp_z;
            s
        };
        assert!(detour.passing_over(&raised(0.28, wait_x)));
        let v = mean(&detour.velocities(&raised(0.28, wait_x)));
        assert!(v.x.abs() < 0.01, "too low: wait ({v})");
        let v = mean(&detour.velocities(&raised(0.40, wait_x)));
        assert!(v.x > 0.03 && v.y.abs() < 0.01, "high enough: pass ({v})");
        // Past the far side with the target level again and the MP still high: closing (the
        // straddle's slots at the level target's radius) on the way to the target.
        let closing = over_state(&detour, 0.40, -(0.16 + 0.31), 0.0);
        assert!(detour.passing_over(&closing));
        let v = mean(&detour.velocities(&closing));
        assert!(
            v.x > 0.01 && v.y.abs() < 0.01,
            "closing: on to the target ({v})"
        );
    }

    /// A square of bases about the MP turned 45 degrees from the slots of a far obstacle's
    /// square (two assignments tie), the previous command turning the formation at `turning`
    /// m/s (counter-clockwise positive).
    fn tied_square(turning: f64) -> OacState {
        use cdpr_oac::{IDX_BASES, IDX_DIAMETER, IDX_HEIGHT, IDX_OBSTACLE, IDX_PREV_ACTION};
        let mut s = [0.0; cdpr_oac::STATE_DIM];
        // The obstacle far ahead on +x (surface beyond `gap_far_m`: a plain square, slots at
        // 45 + k 90 degrees); the bases at 0, 90, 180, 270 degrees.
        s[IDX_OBSTACLE] = 2.0;
        s[IDX_OBSTACLE + 2] = -0.26;
        s[IDX_DIAMETER] = 0.3;
        s[IDX_HEIGHT] = 0.8;
        s[0] = 1.0;
        for i in 0..NUM_BASES {
            let a = DVec2::from_angle(0.5 * PI * i as f64);
            let b = a * 0.29;
            s[IDX_BASES + 3 * i..IDX_BASES + 3 * i + 3].copy_from_slice(&[b.x, b.y, -0.26]);
            let v = a.perp() * turning;
            s[IDX_PREV_ACTION + 2 * i..IDX_PREV_ACTION + 2 * i + 2].copy_from_slice(&[v.x, v.y]);
        }
        OacState(s)
    }

    /// The mean tangential speed of a command about the MP (counter-clockwise positive).
    fn turn_of(state: &OacState, v: &[DVec2; NUM_BASES]) -> f64 {
        let mut s = *state;
        for (i, x) in v.iter().enumerate() {
            let k = cdpr_oac::IDX_PREV_ACTION + 2 * i;
            s.0[k..k + 2].copy_from_slice(&[x.x, x.y]);
        }
        formation_motion_mps(&s).y
    }

    #[test]
    fn a_formation_already_turning_keeps_turning_that_way_where_two_assignments_tie() {
        let robot = RobotParams::default();
        let committed = Detour::new(DetourConfig::default(), &robot);
        assert!(committed.config.rotation_commit_mps > 0.0, "on by default");
        for turning in [0.05, -0.05] {
            let s = tied_square(turning);
            let t = turn_of(&s, &committed.velocities(&s));
            assert!(
                t * turning > 0.0 && t.abs() > 0.03,
                "turning {turning}: {t}"
            );
        }
        // Below the threshold, and with the commitment off, the plain choice: the same turn
        // whatever the previous command.
        let still = turn_of(&tied_square(0.0), &committed.velocities(&tied_square(0.0)));
        assert!(still.abs() > 0.03, "a tie still turns one way: {still}");
        let slow = turn_of(
            &tied_square(0.01),
            &committed.velocities(&tied_square(0.01)),
        );
        assert!((slow - still).abs() < 1e-9, "{slow} vs {still}");
        let plain = Detour::new(
            DetourConfig {
                rotation_commit_mps: 0.0,
                ..DetourConfig::default()
            },
            &robot,
        );
        for turning in [0.05, -0.05] {
            let s = tied_square(turning);
            let t = turn_of(&s, &plain.velocities(&s));
            assert!((t - still).abs() < 1e-9, "off: {t} vs {still}");
        }
    }

    #[test]
    fn driving_on_the_circle_turns_the_formation_without_shrinking_it() {
        let robot = RobotParams::default();
        let straight = Detour::new(
            DetourConfig {
                drive_on_circle: false,
                ..DetourConfig::default()
            },
            &robot,
        );
        let on_circle = Detour::new(DetourConfig::default(), &robot);
        assert!(on_circle.config.drive_on_circle, "on by default");
        // The bases on the circle that hangs the MP at its height, 45 degrees from their slots.
        let mut s = tied_square(0.0);
        let r = straight.radius_for(0.26);
        for i in 0..NUM_BASES {
            let b = DVec2::from_angle(0.5 * PI * i as f64) * r;
            s.0[cdpr_oac::IDX_BASES + 3 * i] = b.x;
            s.0[cdpr_oac::IDX_BASES + 3 * i + 1] = b.y;
        }
        // Radial speed of each base relative to the formation's mean, m/s (outwards positive).
        let radial = |v: [DVec2; NUM_BASES]| -> Vec<f64> {
            let m = mean(&v);
            (0..NUM_BASES)
                .map(|i| (v[i] - m).dot(s.base(i).truncate().normalize()))
                .collect()
        };
        let cut = radial(straight.velocities(&s));
        let kept = radial(on_circle.velocities(&s));
        assert!(
            cut.iter().all(|x| *x < -0.02),
            "a straight line cuts inside: {cut:?}"
        );
        assert!(
            kept.iter().all(|x| x.abs() < 0.005),
            "on the circle: {kept:?}"
        );
        assert!(turn_of(&s, &on_circle.velocities(&s)).abs() > 0.05);
    }

    fn mean(v: &[DVec2; NUM_BASES]) -> DVec2 {
        v.iter().sum::<DVec2>() / NUM_BASES as f64
    }

    fn over_on() -> DetourConfig {
        DetourConfig {
            over: true,
            ..DetourConfig::default()
        }
    }

    #[test]
    fn a_low_obstacle_is_passed_over_once_the_mp_is_high_enough() {
        let c = over_on();
        let detour = Detour::new(c.clone(), &RobotParams::default());
        // Lifted, at the waiting point before the surface: pass.
        let wait_x = 0.16 + c.over_standoff_m;
        let at_point = over_state(&detour, 0.40, wait_x, 0.0);
        assert!(detour.passing_over(&at_point));
        let v = mean(&detour.velocities(&at_point));
        assert!(v.x > 0.03 && v.y.abs() < 0.01, "at the point: pass ({v})");
        // Not yet lifted high enough to clear the top: wait there.
        let low = over_state(&detour, 0.31, wait_x, 0.0);
        assert!(detour.passing_over(&low));
        let v = mean(&detour.velocities(&low));
        assert!(v.x.abs() < 0.01, "MP too low: wait ({v})");
        // The obstacle 5 cm to the side: onto its line.
        let beside = over_state(&detour, 0.31, wait_x, 0.05);
        let v = mean(&detour.velocities(&beside));
        assert!(v.y > 0.03, "beside: onto the line ({v})");
        // Past the waiting point the pass goes on...
        let under_way = over_state(&detour, 0.40, wait_x - 0.1, 0.0);
        let v = mean(&detour.velocities(&under_way));
        assert!(v.x > 0.03, "under way: go on ({v})");
        // ... unless the MP is too low close to the obstacle: back to the waiting point.
        let too_low = over_state(&detour, 0.31, 0.16 + 0.1, 0.0);
        assert!(detour.passing_over(&too_low));
        let v = mean(&detour.velocities(&too_low));
        assert!(v.x < -0.03, "too low, too close: back off ({v})");
        // Farther away: to the waiting point.
        let far = over_state(&detour, 0.28, wait_x + 0.3, 0.0);
        assert!(detour.passing_over(&far));
        let v = mean(&detour.velocities(&far));
        assert!(v.x > 0.03, "far: approach ({v})");
    }

    #[test]
    fn a_high_obstacle_or_over_off_is_gone_round() {
        let robot = RobotParams::default();
        let detour = Detour::new(over_on(), &robot);
        let mut high = over_state(&detour, 0.40, 0.16 + 0.45, 0.0);
        high.0[cdpr_oac::IDX_HEIGHT] = 0.6;
        assert!(!detour.passing_over(&high));
        let off = Detour::new(
            DetourConfig {
                over: false,
                ..DetourConfig::default()
            },
            &robot,
        );
        let low = over_state(&off, 0.40, 0.16 + 0.45, 0.0);
        assert!(!off.passing_over(&low));
    }

    #[test]
    fn a_spreading_formation_keeps_waiting_and_the_over_limits_hold() {
        use cdpr_oac::{IDX_HEIGHT, IDX_PREV_ACTION};
        let c = DetourConfig {
            over_spread_commit_mps: 0.03,
            over_max_radius_m: 0.60,
            over_max_height_m: 0.30,
            ..over_on()
        };
        let detour = Detour::new(c.clone(), &RobotParams::default());
        // Not lifted yet, the surface nearer than `over_commit_m`, before the waiting point:
        // a formation standing still goes round...
        let x = 0.16 + 0.47;
        let mut s = over_state(&detour, 0.28, x, 0.0);
        assert!(!detour.passing_over(&s));
        // ... one whose previous command spread it goes on waiting to pass.
        for i in 0..NUM_BASES {
            let out = s.base(i).truncate().normalize() * 0.05;
            s.0[IDX_PREV_ACTION + 2 * i] = out.x;
            s.0[IDX_PREV_ACTION + 2 * i + 1] = out.y;
        }
        assert!((spreading_mps(&s) - 0.05).abs() < 1e-9);
        assert!(detour.passing_over(&s));
        // Off when the setting is 0.
        let off = Detour::new(
            DetourConfig {
                over_spread_commit_mps: 0.0,
                ..c.clone()
            },
            &RobotParams::default(),
        );
        assert!(!off.passing_over(&s));
        // Above `over_max_height_m` it is gone round, though the cables could reach over.
        let mut taller = s;
        taller.0[IDX_HEIGHT] = 0.32;
        assert!(!detour.passing_over(&taller));
        // The lift margin spreads the formation wider.
        let approaching = over_state(&detour, 0.28, 0.16 + 0.51, 0.0);
        let margin = Detour::new(
            DetourConfig {
                over_lift_margin_m: 0.06,
                ..c
            },
            &RobotParams::default(),
        );
        let (r0, r1) = (
            detour.plan_over(&approaching).unwrap().radius,
            margin.plan_over(&approaching).unwrap().radius,
        );
        assert!(r1 > r0 + 0.02 && r1 <= 0.60 + 1e-9, "{r0} {r1}");
    }
}
