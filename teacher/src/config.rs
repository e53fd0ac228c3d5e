//! The teacher's settings: its path, its formation, passing over, and the shaping of its
//! velocities that makes it easier to imitate.

use serde::{Deserialize, Serialize};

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
    /// `cdpr_oac::over`, made outside the planner and told through the target's height): a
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
    /// turn is read from the previous action in the state.
    pub rotation_commit_mps: f64,
    /// The largest mean turn to the slots that a committed formation takes, degrees (the plain
    /// choice needs at most 45 for a square).
    pub rotation_commit_deg: f64,
    /// Each base goes to its slot in polar coordinates about the MP (radially to the circle,
    /// along it to the slot's angle) instead of straight: a straight line to a slot far round
    /// the circle cuts inside it, shrinking the formation as it turns (by 8% of its radius for
    /// 45 degrees: neighbours of a square 0.40 m apart come within 0.37 m, and the bases'
    /// boxes can touch at 0.36).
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
