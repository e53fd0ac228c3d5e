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
//!    that none exceeds the speed limit (the formation keeps its shape while it slows).
//!
//! With `over` (off by default), an obstacle low enough for the MP to clear is passed over
//! instead: the formation lines up with the obstacle's centre, spreads into a rectangle wide
//! across the path (lifting the MP), passes with the bases on both sides, and closes again past
//! it. It solves every static low obstacle of 1000 training episodes (142 of 142, `cdpr eval
//! --controller detour --detour-config` with `over = true`, seed 77) but only 57 of the 124
//! moving ones: a low obstacle still moving while the bases straddle it walks into one of them,
//! and the state (one snapshot) does not say which obstacles move.

use cdpr_proto::NUM_BASES;
use cdpr_proto::params::RobotParams;
use cdpr_sim::oac::OacState;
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
            over_clearance_m: 0.06,
            over_max_radius_m: 0.55,
            over_lift_m: 0.7,
            over_angle_deg: 65.0,
            over_pass_m: 0.35,
            over_max_offset_m: 0.15,
            over_commit_m: 0.5,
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
            .plan_over(state)
            .unwrap_or_else(|| self.plan_around(state));
        self.drive(state, plan)
    }

    /// Whether the planner passes over the obstacle in this state (else it goes round).
    pub fn passing_over(&self, state: &OacState) -> bool {
        self.plan_over(state).is_some()
    }

    /// Whether the MP can pass over an obstacle of height `h`.
    fn can_pass_over(&self, h: f64) -> bool {
        let c = &self.config;
        let top = self.robot.anchor_height_m
            - (self.robot.cable_length_m.powi(2) - c.over_max_radius_m.powi(2))
                .max(0.0)
                .sqrt();
        c.over && h + self.robot.mp_radius_m + c.over_clearance_m <= top
    }

    /// Passing over a low obstacle: the MP heads over the obstacle's centre while the bases
    /// spread into a rectangle wide across the path (lifting the MP over the top, the bases
    /// passing on both sides), goes `over_pass_m` past its far side, waits there while the
    /// formation closes to the target's height, then goes to the target. `None`: the obstacle
    /// is too high, or behind and the formation closed.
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
        // target to close the formation), how far the MP is past the obstacle's centre.
        let d = (t - o).try_normalize()?;
        let past = -o.dot(d);
        let passed = past >= r_o + c.over_pass_m - 0.05;
        let high = mp_z > target_z + 0.02;
        if passed && !high {
            return None;
        }
        let surface = o.length() - r_o;
        // Starting to pass over: an obstacle near the MP's line to the target, still far enough
        // for the formation to spread before it (a nearer one, just arrived, is gone round).
        // Once the MP has risen (`high`) the pass goes on.
        let offset = cdpr_sim::geometry::point_segment_distance_2d(o, DVec2::ZERO, t);
        if !high && past < 0.0 && (offset > c.over_max_offset_m || surface < c.over_commit_m) {
            return None;
        }
        let lift = self
            .radius_for(h + self.robot.mp_radius_m + c.over_clearance_m + 0.02)
            .max((r_o + c.over_base_clearance_m) / c.over_angle_deg.to_radians().sin());
        let (v_mp, radius, dir) = if passed {
            // Past it: hold while the formation closes and the MP sinks.
            (DVec2::ZERO, r_nom, d)
        } else {
            let open = ((c.over_lift_m - surface) / 0.25).clamp(0.0, 1.0);
            let radius = r_nom + open * (lift.min(c.over_max_radius_m) - r_nom).max(0.0);
            // Along the line through the obstacle's centre to a point past its far side: the
            // sideways offset from that line is closed first (the bases pass on both sides),
            // the MP slowing down ahead while it is off.
            let lat = (-o).dot(d.perp());
            let to_go = (r_o + c.over_pass_m + 0.05 - past).max(0.0);
            let forward = (1.0 - lat.abs() / 0.08).clamp(0.0, 1.0);
            // Not yet high enough to clear the top: do not come closer.
            let clear = mp_z - self.robot.mp_radius_m >= h + 0.5 * c.over_clearance_m;
            let fwd = if !clear && surface < 0.15 {
                0.0
            } else {
                forward * c.cruise_mps.min(c.k_target_per_s * to_go)
            };
            let v = d * fwd - d.perp() * (c.k_shape_per_s * lat);
            (v, radius, d)
        };
        let phi = c
            .over_angle_deg
            .to_radians()
            .min((0.5 * c.min_spacing_m / radius).clamp(-1.0, 1.0).acos());
        let th = dir.y.atan2(dir.x);
        Some(Plan {
            v_mp,
            radius,
            slots: [th - PI + phi, th - phi, th + phi, th + PI - phi],
        })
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
        let shift = (0..NUM_BASES)
            .min_by(|a, b| cost(*a).total_cmp(&cost(*b)))
            .unwrap_or(0);

        // 3. Velocities, scaled together.
        let mut v: [DVec2; NUM_BASES] = std::array::from_fn(|i| {
            let a = angles[i] + wrap(slots[(i + shift) % NUM_BASES] - angles[i]);
            let slot = DVec2::from_angle(a) * radius;
            v_mp + (slot - bases[i]) * c.k_shape_per_s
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
}
