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
//!    the detour is). Both make the teacher easier to imitate: a policy trained on them fails
//!    in 20 of 1000 episodes where the same training on the plain teacher fails in 32
//!    (docs/LEARNING.md, session 9).
//!
//! With `over` (off by default), an obstacle low enough for the MP to clear is passed over
//! instead: the MP waits `over_standoff_m` before it on the line to the target, following it
//! while it moves, as the formation spreads into a rectangle wide across the path (lifting the
//! MP); once the MP is high enough it passes with the bases on both sides, and the formation
//! closes again past it. `cdpr eval --controller detour --episodes 1000` with `over = true`:
//! 0.993, 0.998 and 0.990 on seeds 77, 5 and 123 (going round every obstacle: 0.995, 0.999 and
//! 0.993). Passing without the waiting point, low obstacles still moving walked into a
//! straddling base: 0.93. Policies imitating it learn less well (docs/LEARNING.md).

use cdpr_proto::NUM_BASES;
use cdpr_proto::params::RobotParams;
use cdpr_sim::oac::OacState;
use cdpr_sim::over::OverConfig;
use glam::DVec2;
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

use crate::avoidance::AvoidanceController;

/// Gains and distances of the detour planner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetourConfig {
    /// Speed of the MP along its path, m/s (below the bases' limit, leaving room to reshape).
    pub cruise_mps: f64,
    /// Slow-down near the target: speed at most `k_target * remaining path`, 1/s.
    pub k_target_per_s: f64,
    /// Clearance of the MP's path from the obstacle's surface, m.
    pub clearance_m: f64,
    /// The path's disk never shrinks below the obstacle's radius plus this, m.
    pub min_clearance_m: f64,
    /// The path's disk stays this much inside the target's distance from the obstacle, m.
    pub target_margin_m: f64,
    /// Pull of each base towards its slot, 1/s.
    pub k_shape_per_s: f64,
    /// The gap facing the obstacle when it is near, degrees (90: the square).
    pub gap_near_deg: f64,
    /// Obstacle surface distance from the MP at which the gap is fully open, m.
    pub gap_near_m: f64,
    /// Obstacle surface distance from the MP beyond which the formation is a square, m.
    pub gap_far_m: f64,
    /// The formation's radius grows by this much as the gap opens, m (a wider circle leaves
    /// room for the gap; the MP rises by about 2 cm, within the reach tolerance).
    pub spread_m: f64,
    /// Above this mean speed of the previous decision the detour keeps the side the formation
    /// is moving to, m/s.
    pub commit_speed_mps: f64,
    /// Pass over obstacles low enough (else every obstacle is gone around).
    pub over: bool,
    /// Pass over exactly the obstacles whose target is raised over them (the choice of
    /// `cdpr_sim::over`, made outside the planner and told through the target's height): a
    /// target at least `over_told_lift_m` above the obstacle's top plus the MP's radius means
    /// "pass over", a lower one "go round". Replaces `over`'s own choice. Off by default.
    pub over_told: bool,
    /// See `over_told`, m.
    pub over_told_lift_m: f64,
    /// Clearance of the MP's bottom above an obstacle it passes over, m.
    pub over_clearance_m: f64,
    /// Largest formation radius for passing over (the cables reach 0.70 m), m.
    pub over_max_radius_m: f64,
    /// The formation spreads (lifting the MP) once the obstacle's surface is this close, m.
    pub over_lift_m: f64,
    /// Angle of each base from the direction of travel while passing over, degrees (a
    /// rectangle wide across the path: the obstacle passes between the bases).
    pub over_angle_deg: f64,
    /// Sideways distance from each straddling base's centre to the obstacle's surface, m (the
    /// bases' boxes reach 0.18 m from their centres): the formation spreads at least this wide,
    /// even where a lower lift would do.
    pub over_base_clearance_m: f64,
    /// The MP goes this far past the obstacle's far side before the formation closes again
    /// (the rear cables must be clear of the obstacle as the MP sinks), m.
    pub over_pass_m: f64,
    /// Passing over starts only for an obstacle whose centre lies at most this far from the
    /// MP's straight line to the target, m (once the formation has lifted it goes on). Moving
    /// obstacles of the training episodes come in from the side and stop near that line: one
    /// already close to it has little way left to walk into a straddling base.
    pub over_max_offset_m: f64,
    /// Passing over starts only while the obstacle's surface is at least this far from the MP,
    /// m (see `over_max_offset_m`).
    pub over_commit_m: f64,
    /// The MP this much above the target's height means the formation has spread for a pass
    /// (it goes on waiting within `over_corridor_m` of the obstacle's line); going round lifts
    /// it by at most about 3 cm, m.
    pub over_high_m: f64,
    /// The MP waits this far before the obstacle's surface until it is high enough to pass
    /// (the front bases stay clear of an obstacle still walking across the path), m.
    pub over_standoff_m: f64,
    /// Once lifted, the formation goes on waiting while the MP is at most this far beside the
    /// line from the obstacle to the target, m.
    pub over_corridor_m: f64,
    /// Gain of the MP's pull to its waiting point (and of following it sideways), 1/s.
    pub over_follow_per_s: f64,
    /// The highest obstacle passed over, m (besides the cables' reach at `over_max_radius_m`):
    /// with a wide reach and a lower limit the pass has height to spare.
    pub over_max_height_m: f64,
    /// Height the spread aims for above the least the MP needs to clear the top, m (within
    /// `over_max_radius_m`): slack for a policy imitating the teacher, whose spread is a few
    /// centimetres off.
    pub over_lift_margin_m: f64,
    /// The formation counts as spreading for a pass when its previous command moved the bases
    /// apart at least this fast on average (radially, relative to their mean), m/s; 0: off.
    /// Like the side of a detour, read from the previous action in the state: a policy that
    /// has begun to spread gets the labels of waiting, not of going round.
    pub over_spread_commit_mps: f64,
    /// Above this mean tangential speed of the previous command (the formation turning about
    /// the MP, m/s) the bases keep turning that way to their slots, wherever the turn of at
    /// most `rotation_commit_deg` allows; 0: off. The slots are the cyclic assignment that moves
    /// the bases least, and where two assignments tie (a square turned 45 degrees from its
    /// slots, as at many resets) the plain choice flips between turning one way and the other
    /// from one decision to the next: a policy imitating it averages the two, the formation
    /// shrinks instead of turning, and neighbouring bases touch. Like the side of a detour, the
    /// turn is read from the previous action in the state. Runs before session 9 (0: off) are
    /// in docs/training-runs.
    pub rotation_commit_mps: f64,
    /// The largest mean turn to the slots that a committed formation takes, degrees (the plain
    /// choice needs at most 45 for a square).
    pub rotation_commit_deg: f64,
    /// Each base goes to its slot in polar coordinates about the MP (radially to the circle,
    /// along it to the slot's angle) instead of straight: a straight line to a slot far round
    /// the circle cuts inside it, shrinking the formation as it turns (by 8% of its radius for
    /// 45 degrees: neighbours of a square 0.40 m apart come within 0.37 m, and the bases'
    /// boxes can touch at 0.36). Off before session 9.
    pub drive_on_circle: bool,
    /// Smallest distance between neighbouring bases, centre to centre, m (the bases' boxes,
    /// 0.30 x 0.20, never touch beyond their diagonal, 0.36).
    pub min_spacing_m: f64,
}

impl Default for DetourConfig {
    fn default() -> Self {
        Self {
            cruise_mps: 0.18,
            k_target_per_s: 1.5,
            clearance_m: 0.42,
            target_margin_m: 0.03,
            min_clearance_m: 0.40,
            k_shape_per_s: 4.0,
            gap_near_deg: 160.0,
            gap_near_m: 0.35,
            gap_far_m: 0.8,
            spread_m: 0.07,
            min_spacing_m: 0.41,
            commit_speed_mps: 0.06,
            over: false,
            over_told: false,
            over_told_lift_m: 0.05,
            over_clearance_m: 0.06,
            over_max_radius_m: 0.55,
            over_lift_m: 0.7,
            over_angle_deg: 65.0,
            over_pass_m: 0.30,
            over_max_offset_m: 0.15,
            over_commit_m: 0.5,
            over_high_m: 0.04,
            over_standoff_m: 0.45,
            over_corridor_m: 0.35,
            over_follow_per_s: 2.0,
            over_max_height_m: 1.0,
            over_lift_margin_m: 0.0,
            over_spread_commit_mps: 0.0,
            rotation_commit_mps: 0.02,
            rotation_commit_deg: 60.0,
            drive_on_circle: true,
            over_base_clearance_m: 0.26,
        }
    }
}

/// The detour planner (memoryless: a function of the state).
#[derive(Debug, Clone)]
pub struct Detour {
    config: DetourConfig,
    robot: RobotParams,
}

/// Direction of the first leg of the shortest path from the origin to `t` outside the disk
/// (`c`, `r`), and the path's length. A start inside the disk first heads out of it.
pub fn path_around_disk(t: DVec2, c: DVec2, r: f64) -> (DVec2, f64) {
    path_around_disk_on(t, c, r, None)
}

/// [`path_around_disk`] going round on a given side (+1: counter-clockwise about `c`, -1:
/// clockwise; `None`: the shorter one).
pub fn path_around_disk_on(t: DVec2, c: DVec2, r: f64, side: Option<f64>) -> (DVec2, f64) {
    let p = DVec2::ZERO;
    let straight = t.length();
    let dir_t = t.normalize_or_zero();
    if r <= 1e-9 || cdpr_sim::geometry::point_segment_distance_2d(c, p, t) >= r {
        return (dir_t, straight);
    }
    let pc = p - c;
    let dp = pc.length();
    // Angle from p to t about c, counter-clockwise positive; the other way round is 2 pi - |.|.
    let short = pc.angle_to(t - c);
    let side = side.unwrap_or(if short >= 0.0 { 1.0 } else { -1.0 });
    let ang = if side * short >= 0.0 {
        short
    } else {
        short - side * TAU
    };
    if dp <= r && t.dot(pc) >= 0.0 {
        // Inside, but the target lies away from the obstacle: straight there.
        return (dir_t, straight);
    }
    if dp <= r {
        // Inside: out along the normal, turning towards the way round.
        let n = if dp > 1e-12 { pc / dp } else { -dir_t };
        let tangent = n.perp() * side;
        let depth = (r - dp) / r;
        let dir = (n * (0.5 + 2.0 * depth) + tangent).normalize();
        let rest = (r - dp) + r * ang.abs() + (t - c).length().max(r) - r;
        return (dir, rest);
    }
    let beta = (r / dp).clamp(-1.0, 1.0).acos();
    let q = c + DVec2::from_angle(side * beta).rotate(pc / dp) * r;
    let dt = (t - c).length();
    let (tp, tt) = (
        (dp * dp - r * r).max(0.0).sqrt(),
        (dt * dt - r * r).max(0.0).sqrt(),
    );
    let arc = (ang.abs() - beta - (r / dt).clamp(-1.0, 1.0).acos()).max(0.0);
    ((q - p).normalize_or_zero(), tp + tt + r * arc)
}

/// What a planner wants: the MP's velocity and the formation's circle and slot angles
/// (counter-clockwise).
struct Plan {
    v_mp: DVec2,
    radius: f64,
    slots: [f64; NUM_BASES],
}

/// The MP's height: the bases stand on the ground, so it is minus their z in F_M.
fn mp_height(state: &OacState) -> f64 {
    -(0..NUM_BASES).map(|i| state.base(i).z).sum::<f64>() / NUM_BASES as f64
}

/// How the previous command moved the formation about the MP: the mean over the bases of their
/// velocity relative to the mean, along the direction from the MP to the base (spreading,
/// outwards positive) and across it (turning, counter-clockwise positive), m/s.
fn formation_motion_mps(state: &OacState) -> DVec2 {
    let mean = (0..NUM_BASES).map(|i| state.prev_action(i)).sum::<DVec2>() / NUM_BASES as f64;
    (0..NUM_BASES)
        .map(|i| {
            let out = state.base(i).truncate().normalize_or_zero();
            let v = state.prev_action(i) - mean;
            DVec2::new(v.dot(out), v.dot(out.perp()))
        })
        .sum::<DVec2>()
        / NUM_BASES as f64
}

/// How fast the previous command moved the bases apart (see [`formation_motion_mps`]), m/s.
fn spreading_mps(state: &OacState) -> f64 {
    formation_motion_mps(state).x
}

/// Angle wrapped into (-pi, pi].
fn wrap(a: f64) -> f64 {
    let mut a = a.rem_euclid(TAU);
    if a > PI {
        a -= TAU;
    }
    a
}

impl Detour {
    /// A planner for this robot.
    pub fn new(config: DetourConfig, robot: &RobotParams) -> Self {
        Self {
            config,
            robot: robot.clone(),
        }
    }

    /// The formation radius that hangs the MP at height `z` (clamped to the cables' reach).
    fn radius_for(&self, z: f64) -> f64 {
        let (l, h) = (self.robot.cable_length_m, self.robot.anchor_height_m);
        let dz = (h - z).clamp(0.5 * l, l);
        (l * l - dz * dz).sqrt()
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

    fn plan_over_or_told(&self, state: &OacState) -> Option<Plan> {
        if self.config.over_told {
            self.plan_told(state)
        } else {
            self.plan_over(state)
        }
    }

    /// Passing over where the target is raised over the obstacle (`over_told`): the formation
    /// spreads at once to the circle that hangs the MP at the target's height (wide across the
    /// line from the obstacle to the target, the bases at `over_angle_deg` from it); the MP
    /// waits `over_standoff_m` before the surface until it is high enough, then passes over
    /// the centre to `over_pass_m` past the far side, the bases straddling the obstacle. There
    /// the choice lowers the target again (`OverConfig::release_m`, the same 0.30 m), and the
    /// formation closes on the same lines as it goes on to the target. The same waiting, gate
    /// and following as [`Self::plan_over`], without its choice: a target that is not raised
    /// (`None`), with no lifted formation past the obstacle to close, is gone round.
    fn plan_told(&self, state: &OacState) -> Option<Plan> {
        let c = &self.config;
        let h = state.height_m();
        let t3 = state.target();
        let t = t3.truncate();
        let o = state.obstacle().truncate();
        let r_o = 0.5 * state.diameter_m();
        let r_mp = self.robot.mp_radius_m;
        let mp_z = mp_height(state);
        let target_z = mp_z + t3.z;
        let d = (t - o).try_normalize()?;
        let past = -o.dot(d);
        let lat = (-o).dot(d.perp());
        if target_z < h + r_mp + c.over_told_lift_m {
            // Level: closing past an obstacle just passed over, else going round.
            let closing = mp_z > target_z + c.over_high_m && past >= r_o && lat.abs() < 0.2;
            if !closing {
                return None;
            }
            let v = t.normalize_or_zero() * c.cruise_mps.min(c.k_target_per_s * t.length());
            return Some(self.over_slots(d, v, self.radius_for(target_z)));
        }
        let radius = self
            .radius_for(target_z)
            .max((r_o + c.over_base_clearance_m) / c.over_angle_deg.to_radians().sin());
        let surface = o.length() - r_o;
        let clearing = mp_z - r_mp - (h + 0.5 * c.over_clearance_m);
        let committed = past >= -(r_o + c.over_standoff_m) + 0.01 && lat.abs() < 0.06;
        let v = self.wait_or_pass(d, past, lat, r_o, surface, clearing, committed);
        Some(self.over_slots(d, v, radius))
    }

    /// Whether the MP can pass over an obstacle of height `h`.
    fn can_pass_over(&self, h: f64) -> bool {
        let c = &self.config;
        let top = self.robot.anchor_height_m
            - (self.robot.cable_length_m.powi(2) - c.over_max_radius_m.powi(2))
                .max(0.0)
                .sqrt();
        c.over && h <= c.over_max_height_m && h + self.robot.mp_radius_m + c.over_clearance_m <= top
    }

    /// Passing over a low obstacle, told apart from the state alone:
    /// 1. **Wait**: the MP goes to a point `over_standoff_m` before the obstacle's surface, on
    ///    the line from the obstacle's centre to the target (sideways onto the line first), and
    ///    follows that point as the obstacle moves (at `over_follow_per_s` x its distance),
    ///    while the bases spread into a rectangle wide across the path, lifting the MP.
    /// 2. **Pass**: over the obstacle's centre to `over_pass_m` past its far side, the bases on
    ///    both sides, following the obstacle sideways. A gate blends waiting into passing: open
    ///    once the MP is high enough to clear the top, shut 2 cm lower (continuous, so that a
    ///    policy imitating it has no edge to learn). Past the waiting point the pass goes on
    ///    (backing off with the bases astride the obstacle is no safer), unless the MP is too
    ///    low near the obstacle.
    /// 3. **Close**: past it, the MP holds while the formation closes to the target's height,
    ///    then goes to the target.
    ///
    /// Moving obstacles come in from the side: the standoff keeps the front bases clear of one
    /// that walks across the path, and the spreading takes long enough for most to stop first.
    /// `None`: the obstacle is too high, off the MP's line to the target (or too near to spread
    /// in time: a late one is gone round), or behind and the formation closed.
    fn plan_over(&self, state: &OacState) -> Option<Plan> {
        let c = &self.config;
        let h = state.height_m();
        if !self.can_pass_over(h) {
            return None;
        }
        let t3 = state.target();
        let t = t3.truncate();
        let o = state.obstacle().truncate();
        let r_o = 0.5 * state.diameter_m();
        let mp_z = mp_height(state);
        let target_z = mp_z + t3.z;
        let r_nom = self.radius_for(target_z);
        // Along the line from the obstacle to the target (steady while the MP overshoots the
        // target to close the formation): how far the MP is past the obstacle's centre, and
        // how far beside that line.
        let d = (t - o).try_normalize()?;
        let past = -o.dot(d);
        let lat = (-o).dot(d.perp());
        let high = mp_z > target_z + c.over_high_m;
        let surface = o.length() - r_o;
        let offset = cdpr_sim::geometry::point_segment_distance_2d(o, DVec2::ZERO, t);
        // How far the MP's bottom is above the height it needs to clear the top.
        let clearing = mp_z - self.robot.mp_radius_m - (h + 0.5 * c.over_clearance_m);
        let wait_at = -(r_o + c.over_standoff_m);

        if past >= r_o + c.over_pass_m - 0.05 {
            // Past it: hold while the formation closes and the MP sinks (then go round, i.e.
            // straight to the target).
            if !high || lat.abs() > 0.1 {
                return None;
            }
            return Some(self.over_slots(d, DVec2::ZERO, r_nom));
        }
        // Past the waiting point the pass goes on (the bases straddle the obstacle: backing
        // off is no safer than going on), following sideways.
        let committed = past >= wait_at + 0.01 && lat.abs() < 0.06;
        let spreading =
            c.over_spread_commit_mps > 0.0 && spreading_mps(state) > c.over_spread_commit_mps;
        if !(committed
            || (offset <= c.over_max_offset_m && surface >= c.over_commit_m)
            || ((high || spreading) && past < wait_at + 0.03 && lat.abs() < c.over_corridor_m))
        {
            return None;
        }
        let lift = self
            .radius_for(
                h + self.robot.mp_radius_m + c.over_clearance_m + 0.02 + c.over_lift_margin_m,
            )
            .max((r_o + c.over_base_clearance_m) / c.over_angle_deg.to_radians().sin());
        let spread = r_nom + (lift.min(c.over_max_radius_m) - r_nom).max(0.0);
        let open = ((c.over_lift_m - surface) / 0.25).clamp(0.0, 1.0);
        let v = self.wait_or_pass(d, past, lat, r_o, surface, clearing, committed);
        Some(self.over_slots(d, v, r_nom + open * (spread - r_nom)))
    }

    /// The MP's velocity while passing over along `d` (the line from the obstacle's centre to
    /// the target): waiting `over_standoff_m` before the surface (sideways onto the line first,
    /// closer only once on it, following the obstacle as it moves) until the MP is high enough
    /// (`clearing`, m above the least height, >= 0), then passing over the centre to
    /// `over_pass_m` past the far side. The gate from waiting to passing opens once the MP is
    /// high enough to clear the top (shut 2 cm lower); past the waiting point (`committed`) the
    /// pass goes on unless the MP is too low near the obstacle. `past` and `lat`: where the MP
    /// is along and beside the line, m.
    #[allow(clippy::too_many_arguments)]
    fn wait_or_pass(
        &self,
        d: DVec2,
        past: f64,
        lat: f64,
        r_o: f64,
        surface: f64,
        clearing: f64,
        committed: bool,
    ) -> DVec2 {
        let c = &self.config;
        let high_enough = (clearing / 0.02).clamp(0.0, 1.0);
        let gate = if committed && surface >= 0.15 {
            1.0
        } else {
            high_enough
        };
        let k_lat = if committed {
            c.k_shape_per_s
        } else {
            c.over_follow_per_s
        };
        let wait = {
            let along = -(r_o + c.over_standoff_m) - past;
            let near_line = (1.0 - lat.abs() / 0.1).clamp(0.0, 1.0);
            c.over_follow_per_s
                * if along > 0.0 {
                    along * near_line
                } else {
                    along
                }
        };
        let to_go = (r_o + c.over_pass_m + 0.05 - past).max(0.0);
        let pass = c.cruise_mps.min(c.k_target_per_s * to_go).max(0.06);
        let along = (1.0 - gate) * wait + gate * pass;
        (d * along - d.perp() * (k_lat * lat)).clamp_length_max(c.cruise_mps)
    }

    /// The plan of passing over along `d`: the MP at `v_mp`, the bases on the circle of
    /// `radius` at `over_angle_deg` either side of `d` and of its opposite (kept at least
    /// `min_spacing_m` apart).
    fn over_slots(&self, d: DVec2, v_mp: DVec2, radius: f64) -> Plan {
        let c = &self.config;
        let phi = c
            .over_angle_deg
            .to_radians()
            .min((0.5 * c.min_spacing_m / radius).clamp(-1.0, 1.0).acos());
        let th = d.y.atan2(d.x);
        Plan {
            v_mp,
            radius,
            slots: [th - PI + phi, th - phi, th + phi, th + PI - phi],
        }
    }

    /// Going round: see the module's description.
    fn plan_around(&self, state: &OacState) -> Plan {
        let c = &self.config;
        let t3 = state.target();
        let t = t3.truncate();
        let o3 = state.obstacle();
        let o = o3.truncate();
        let r_o = 0.5 * state.diameter_m();
        let target_z = mp_height(state) + t3.z;

        // 1. The MP's path. The side of the detour: the one the formation is already moving to
        // (its mean velocity of the previous decision, which is part of the state), else the
        // shorter one. A policy that imitates this commits to a side instead of averaging the
        // two when the obstacle is dead ahead.
        // The disk never reaches out past the MP itself (an MP already closer, e.g. coming back
        // to a path that runs past the obstacle, keeps its distance instead of being pushed out
        // and round again), nor closer to the obstacle than `min_clearance_m`, and always
        // leaves the target outside.
        let disk = (r_o + c.clearance_m)
            .min(o.length() - 0.02)
            .max(r_o + c.min_clearance_m)
            .min((t - o).length() - c.target_margin_m)
            .max(0.0);
        let moving = (0..NUM_BASES).map(|i| state.prev_action(i)).sum::<DVec2>() / NUM_BASES as f64;
        let side = (moving.length() > c.commit_speed_mps).then(|| {
            let (ccw, _) = path_around_disk_on(t, o, disk, Some(1.0));
            let (cw, _) = path_around_disk_on(t, o, disk, Some(-1.0));
            if ccw.dot(moving) >= cw.dot(moving) {
                1.0
            } else {
                -1.0
            }
        });
        let (dir, remaining) = path_around_disk_on(t, o, disk, side);
        let speed = c.cruise_mps.min(c.k_target_per_s * remaining);
        let v_mp = dir * speed;

        // 2. The formation's slots.
        let surface = o.length() - r_o;
        let open = ((c.gap_far_m - surface) / (c.gap_far_m - c.gap_near_m)).clamp(0.0, 1.0);
        let radius = self.radius_for(target_z) + open * c.spread_m;
        let min_step = 2.0 * (0.5 * c.min_spacing_m / radius).clamp(0.0, 1.0).asin();
        let gap = (90.0 + open * (c.gap_near_deg - 90.0))
            .to_radians()
            .min(TAU - 3.0 * min_step)
            .max(0.5 * PI);
        let step = (TAU - gap) / 3.0;
        let theta_o = o.y.atan2(o.x);
        Plan {
            v_mp,
            radius,
            slots: std::array::from_fn(|k| theta_o + 0.5 * gap + step * k as f64),
        }
    }

    /// Base velocities for a plan: each base to its slot (the cyclic assignment that moves the
    /// bases least), on top of the MP's velocity, all four scaled down together.
    fn drive(&self, state: &OacState, plan: Plan) -> [DVec2; NUM_BASES] {
        let c = &self.config;
        let v_max = self.robot.v_max_mps;
        let Plan {
            v_mp,
            radius,
            slots,
        } = plan;
        let bases: [DVec2; NUM_BASES] = std::array::from_fn(|i| state.base(i).truncate());
        let angles: [f64; NUM_BASES] = std::array::from_fn(|i| bases[i].y.atan2(bases[i].x));
        let cost = |shift: usize| -> f64 {
            (0..NUM_BASES)
                .map(|i| wrap(slots[(i + shift) % NUM_BASES] - angles[i]).powi(2))
                .sum()
        };
        // The mean turn of an assignment, rad (counter-clockwise positive).
        let turn = |shift: usize| -> f64 {
            (0..NUM_BASES)
                .map(|i| wrap(slots[(i + shift) % NUM_BASES] - angles[i]))
                .sum::<f64>()
                / NUM_BASES as f64
        };
        // The cheapest assignment among those `allowed`.
        let least = |allowed: &dyn Fn(usize) -> bool| {
            (0..NUM_BASES)
                .filter(|&k| allowed(k))
                .min_by(|a, b| cost(*a).total_cmp(&cost(*b)))
        };
        let turning = formation_motion_mps(state).y;
        let committed = c.rotation_commit_mps > 0.0 && turning.abs() > c.rotation_commit_mps;
        let max_turn = c.rotation_commit_deg.to_radians();
        let shift = committed
            .then(|| least(&|k| turn(k) * turning > 0.0 && turn(k).abs() <= max_turn))
            .flatten()
            .or_else(|| least(&|_| true))
            .unwrap_or(0);

        // 3. Velocities, scaled together.
        let mut v: [DVec2; NUM_BASES] = std::array::from_fn(|i| {
            let to_slot = wrap(slots[(i + shift) % NUM_BASES] - angles[i]);
            if c.drive_on_circle {
                // Radially to the circle, along it to the slot.
                let out = DVec2::from_angle(angles[i]);
                let r = bases[i].length();
                v_mp + (out * (radius - r) + out.perp() * (radius * to_slot)) * c.k_shape_per_s
            } else {
                let slot = DVec2::from_angle(angles[i] + to_slot) * radius;
                v_mp + (slot - bases[i]) * c.k_shape_per_s
            }
        });
        let fastest = v.iter().map(|x| x.length()).fold(0.0, f64::max);
        if fastest > v_max {
            let k = v_max / fastest;
            v.iter_mut().for_each(|x| *x *= k);
        }
        if v.iter().any(|x| !x.is_finite()) {
            return [DVec2::ZERO; NUM_BASES];
        }
        v
    }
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
        use cdpr_sim::oac::{IDX_BASES, IDX_DIAMETER, IDX_HEIGHT, IDX_OBSTACLE, IDX_TARGET};
        let r = detour.radius_for(mp_z);
        let phi = 65f64.to_radians();
        let mut s = [0.0; cdpr_sim::oac::STATE_DIM];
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
        use cdpr_sim::oac::IDX_TARGET;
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
        use cdpr_sim::oac::{IDX_BASES, IDX_DIAMETER, IDX_HEIGHT, IDX_OBSTACLE, IDX_PREV_ACTION};
        let mut s = [0.0; cdpr_sim::oac::STATE_DIM];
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
            let k = cdpr_sim::oac::IDX_PREV_ACTION + 2 * i;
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
            s.0[cdpr_sim::oac::IDX_BASES + 3 * i] = b.x;
            s.0[cdpr_sim::oac::IDX_BASES + 3 * i + 1] = b.y;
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
        high.0[cdpr_sim::oac::IDX_HEIGHT] = 0.6;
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
        use cdpr_sim::oac::{IDX_HEIGHT, IDX_PREV_ACTION};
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
