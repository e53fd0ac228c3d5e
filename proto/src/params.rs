//! Every number of the robot, the controllers and the rewards, with the paper's values as
//! defaults (SPEC section 2, Table I).
//!
//! All structs deserialize from TOML with unknown keys refused, and [`Params::validate`] checks
//! ranges and the relations between fields, naming the field in its error.
//!
//! ```toml
//! [robot]
//! cable_length_m = 0.70
//! [sim]
//! damping_per_s = 0.8
//! ```

use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::error::{ConfigError, check_non_negative, check_positive, check_range};

/// Geometry and limits of the mobile bases, the cables and the moving platform (SPEC section 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotParams {
    /// Base footprint along the inertial x axis, m (bases translate only, no yaw).
    pub base_length_m: f64,
    /// Base footprint along the inertial y axis, m.
    pub base_width_m: f64,
    /// Height of the base's body box, m (SPEC section 4: 0.15).
    pub base_height_m: f64,
    /// Radius of the vertical bar that carries the anchor, modelled as a capsule, m.
    pub bar_radius_m: f64,
    /// Maximum planar speed of a base (norm), m/s.
    pub v_max_mps: f64,
    /// Maximum planar acceleration of a base (norm), m/s^2. Not in the paper; SPEC's first guess.
    pub a_max_mps2: f64,
    /// Cable length `l` = eps1, m. Fixed, inextensible, pulls only.
    pub cable_length_m: f64,
    /// Anchor height above the ground, eps4, m (directly above the base centre).
    pub anchor_height_m: f64,
    /// Axial stiffness of one cable, N/m. The paper's cables are inextensible; a very stiff
    /// spring that only pulls stands for that (a 0.5 kg MP stretches it about 12 um at rest).
    pub cable_stiffness_npm: f64,
    /// Collision radius of the moving platform, m (not in the paper).
    pub mp_radius_m: f64,
    /// Mass of the moving platform, kg (with the cable stiffness, sets how much cables stretch).
    pub mp_mass_kg: f64,
}

impl Default for RobotParams {
    fn default() -> Self {
        Self {
            base_length_m: 0.30,
            base_width_m: 0.20,
            base_height_m: 0.15,
            bar_radius_m: 0.015,
            v_max_mps: 0.20,
            a_max_mps2: 1.0,
            cable_length_m: 0.70,
            anchor_height_m: 0.90,
            cable_stiffness_npm: 1.0e5,
            mp_radius_m: 0.05,
            mp_mass_kg: 0.5,
        }
    }
}

impl RobotParams {
    /// Height of the MP when all four anchors lie on a horizontal circle of radius `r_m`
    /// around it and every cable is taut: `z_m = eps4 - sqrt(l^2 - r^2)` (SPEC section 2).
    /// Returns `None` when `r_m` exceeds the cable length.
    pub fn hanging_height_m(&self, r_m: f64) -> Option<f64> {
        let l = self.cable_length_m;
        (r_m.abs() <= l).then(|| self.anchor_height_m - (l * l - r_m * r_m).sqrt())
    }

    /// Checks ranges and relations; the error names the field.
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let f = |name: &str| format!("{prefix}{name}");
        check_positive(&f("base_length_m"), self.base_length_m)?;
        check_positive(&f("base_width_m"), self.base_width_m)?;
        check_positive(&f("base_height_m"), self.base_height_m)?;
        check_positive(&f("bar_radius_m"), self.bar_radius_m)?;
        check_positive(&f("v_max_mps"), self.v_max_mps)?;
        check_positive(&f("a_max_mps2"), self.a_max_mps2)?;
        check_positive(&f("cable_length_m"), self.cable_length_m)?;
        check_positive(&f("anchor_height_m"), self.anchor_height_m)?;
        check_positive(&f("cable_stiffness_npm"), self.cable_stiffness_npm)?;
        check_positive(&f("mp_radius_m"), self.mp_radius_m)?;
        check_positive(&f("mp_mass_kg"), self.mp_mass_kg)?;
        if self.cable_length_m + self.mp_radius_m >= self.anchor_height_m {
            return Err(ConfigError::invalid(
                f("cable_length_m"),
                self.cable_length_m,
                format!(
                    "cable_length_m + mp_radius_m must stay below anchor_height_m = {} so that the MP hangs clear of the ground",
                    self.anchor_height_m
                ),
            ));
        }
        if self.base_height_m >= self.anchor_height_m {
            return Err(ConfigError::invalid(
                f("base_height_m"),
                self.base_height_m,
                "must be below anchor_height_m",
            ));
        }
        if 2.0 * self.bar_radius_m >= self.base_width_m.min(self.base_length_m) {
            return Err(ConfigError::invalid(
                f("bar_radius_m"),
                self.bar_radius_m,
                "the bar must fit on the base",
            ));
        }
        Ok(())
    }
}

/// Weights and constraints of the trajectory tracking controller (eq. 15-17, SPEC section 5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TtcParams {
    /// w1: weight of the MP's distance to the waypoint.
    pub w1: f64,
    /// w2: weight of the cross-product term that moves bases along with the MP.
    pub w2: f64,
    /// w3: weight of the pairwise base distances (negative: spreads the bases).
    pub w3: f64,
    /// Kp of eq. 17, 1/s.
    pub kp_per_s: f64,
    /// eps2: maximum distance between any two anchors, m.
    pub max_pair_distance_m: f64,
    /// eps3: maximum step of an anchor per control period, m.
    pub max_step_m: f64,
}

impl Default for TtcParams {
    fn default() -> Self {
        Self {
            w1: 0.70,
            w2: 0.30,
            w3: -0.01,
            kp_per_s: 4.0,
            max_pair_distance_m: 0.60,
            max_step_m: 0.004,
        }
    }
}

impl TtcParams {
    /// Checks ranges; the error names the field.
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let f = |name: &str| format!("{prefix}{name}");
        check_positive(&f("w1"), self.w1)?;
        check_non_negative(&f("w2"), self.w2)?;
        check_range(&f("w3"), self.w3, -1.0, 1.0)?;
        check_positive(&f("kp_per_s"), self.kp_per_s)?;
        check_positive(&f("max_pair_distance_m"), self.max_pair_distance_m)?;
        check_positive(&f("max_step_m"), self.max_step_m)
    }
}

/// Velocity fusion of eq. 13-14.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FusionParams {
    /// d_alpha: obstacle-surface distance at which OAC and TTC weigh equally, m.
    pub d_alpha_m: f64,
    /// k_alpha: width of the sigmoid's transition, m.
    pub k_alpha_m: f64,
}

impl Default for FusionParams {
    fn default() -> Self {
        Self {
            d_alpha_m: 0.80,
            k_alpha_m: 0.15,
        }
    }
}

impl FusionParams {
    /// Checks ranges; the error names the field.
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        check_non_negative(&format!("{prefix}d_alpha_m"), self.d_alpha_m)?;
        check_positive(&format!("{prefix}k_alpha_m"), self.k_alpha_m)
    }
}

/// Reward weights and critical distances of Table I (eq. 1-12, 18, 19).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardParams {
    /// lambda_target (eq. 2).
    pub lambda_target: f64,
    /// lambda_bb (eq. 3-4).
    pub lambda_bb: f64,
    /// d_bb: critical distance between two bases, m.
    pub d_bb_m: f64,
    /// lambda_bo (eq. 5-6).
    pub lambda_bo: f64,
    /// d_bo: critical distance from a base centre to the obstacle's surface, m (SPEC 10.4).
    pub d_bo_m: f64,
    /// lambda_min (eq. 7-8).
    pub lambda_min: f64,
    /// d_min: critical minimum horizontal base-to-MP distance, m (SPEC 10.3).
    pub d_min_m: f64,
    /// lambda_max (eq. 9-10).
    pub lambda_max: f64,
    /// d_max: critical maximum horizontal base-to-MP distance, m (SPEC 10.3).
    pub d_max_m: f64,
    /// lambda_po (eq. 11).
    pub lambda_po: f64,
    /// d_po: critical clearance of the MP above the obstacle's top, m.
    pub d_po_m: f64,
    /// lambda_co (eq. 12).
    pub lambda_co: f64,
    /// Discount factor gamma.
    pub gamma: f64,
}

impl Default for RewardParams {
    fn default() -> Self {
        Self {
            lambda_target: 10.0,
            lambda_bb: 200.0,
            d_bb_m: 0.38,
            lambda_bo: 500.0,
            d_bo_m: 0.20,
            lambda_min: 20.0,
            d_min_m: 0.20,
            lambda_max: 20.0,
            d_max_m: 0.50,
            lambda_po: 150.0,
            d_po_m: 0.20,
            lambda_co: 1000.0,
            gamma: 0.99,
        }
    }
}

impl RewardParams {
    /// Checks ranges; the error names the field.
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let f = |name: &str| format!("{prefix}{name}");
        for (name, v) in [
            ("lambda_target", self.lambda_target),
            ("lambda_bb", self.lambda_bb),
            ("lambda_bo", self.lambda_bo),
            ("lambda_min", self.lambda_min),
            ("lambda_max", self.lambda_max),
            ("lambda_po", self.lambda_po),
            ("lambda_co", self.lambda_co),
            ("d_bb_m", self.d_bb_m),
            ("d_bo_m", self.d_bo_m),
            ("d_min_m", self.d_min_m),
            ("d_max_m", self.d_max_m),
            ("d_po_m", self.d_po_m),
        ] {
            check_non_negative(&f(name), v)?;
        }
        if self.d_min_m >= self.d_max_m {
            return Err(ConfigError::invalid(
                f("d_min_m"),
                self.d_min_m,
                format!("must be below d_max_m = {}", self.d_max_m),
            ));
        }
        if !(self.gamma > 0.0 && self.gamma < 1.0) {
            return Err(ConfigError::invalid(
                f("gamma"),
                self.gamma,
                "must lie in (0, 1)",
            ));
        }
        Ok(())
    }
}

/// Numerical settings of the simulator (SPEC section 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimParams {
    /// Physics sub-step, s. Must divide the control period.
    pub physics_dt_s: f64,
    /// Control period, s (paper: 20 ms = eps3 / v_max).
    pub control_period_s: f64,
    /// Gravity, m/s^2.
    pub gravity_mps2: f64,
    /// Linear viscous damping of the MP (air drag and cable hysteresis lumped), 1/s:
    /// `a = g - c v`. With the 1.44 s pendulum period of a two-cable swing, 0.8 1/s halves the
    /// swing amplitude in about 1.7 s.
    pub damping_per_s: f64,
    /// Gauss-Seidel passes over the four cable constraints per sub-step.
    pub constraint_iterations: u32,
    /// Collision pairs whose cheap lower bound on their distance exceeds this are not queried
    /// exactly; their clearance is reported as that lower bound, m.
    pub exact_query_within_m: f64,
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            physics_dt_s: 0.001,
            control_period_s: 0.020,
            gravity_mps2: 9.81,
            damping_per_s: 0.8,
            constraint_iterations: 2,
            exact_query_within_m: 0.25,
        }
    }
}

impl SimParams {
    /// Number of physics sub-steps in one control period.
    pub fn substeps(&self) -> u32 {
        (self.control_period_s / self.physics_dt_s).round() as u32
    }

    /// Checks ranges and that the sub-step divides the control period.
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let f = |name: &str| format!("{prefix}{name}");
        check_range(&f("physics_dt_s"), self.physics_dt_s, 1e-5, 0.005)?;
        check_range(&f("control_period_s"), self.control_period_s, 1e-3, 1.0)?;
        check_non_negative(&f("gravity_mps2"), self.gravity_mps2)?;
        check_non_negative(&f("damping_per_s"), self.damping_per_s)?;
        check_non_negative(&f("exact_query_within_m"), self.exact_query_within_m)?;
        let ratio = self.control_period_s / self.physics_dt_s;
        if (ratio - ratio.round()).abs() > 1e-6 || ratio.round() < 1.0 {
            return Err(ConfigError::invalid(
                f("physics_dt_s"),
                self.physics_dt_s,
                format!(
                    "must divide control_period_s = {} into a whole number of sub-steps",
                    self.control_period_s
                ),
            ));
        }
        if self.constraint_iterations == 0 || self.constraint_iterations > 100 {
            return Err(ConfigError::invalid(
                f("constraint_iterations"),
                self.constraint_iterations,
                "must lie in [1, 100]",
            ));
        }
        Ok(())
    }
}

/// The motion estimate of each obstacle: a constant-velocity Kalman filter on its horizontal
/// position (`cdpr_oac::estimate`), one per obstacle id.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorParams {
    /// Standard deviation of one position measurement, m (motion capture's noise).
    pub position_noise_m: f64,
    /// Standard deviation of the white acceleration that drives the model, m/s^2: how
    /// quickly the estimate believes that an obstacle starts, stops or turns.
    pub accel_noise_mps2: f64,
    /// A measurement whose innovation exceeds this many standard deviations is refused; after
    /// [`EstimatorParams::restart_after`] refusals in a row the track starts afresh there.
    pub gate_sigma: f64,
    /// Refusals in a row after which a track restarts at the measurement (a teleported or
    /// re-identified obstacle).
    pub restart_after: u32,
    /// An obstacle not measured for this long is forgotten, s.
    pub forget_after_s: f64,
    /// Estimated speeds are clamped to this, m/s (a faster one is a measurement error).
    pub max_speed_mps: f64,
    /// A position repeated exactly is a held frame of the motion capture (a dropout), not a
    /// measurement, up to this many in a row.
    pub held_frames_as_dropout: u32,
}

impl Default for EstimatorParams {
    fn default() -> Self {
        Self {
            position_noise_m: 0.003,
            accel_noise_mps2: 3.0,
            gate_sigma: 6.0,
            restart_after: 5,
            forget_after_s: 0.5,
            max_speed_mps: 1.0,
            held_frames_as_dropout: 2,
        }
    }
}

impl EstimatorParams {
    /// Checks ranges; the error names the field.
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let f = |name: &str| format!("{prefix}{name}");
        check_positive(&f("position_noise_m"), self.position_noise_m)?;
        check_positive(&f("accel_noise_mps2"), self.accel_noise_mps2)?;
        check_positive(&f("gate_sigma"), self.gate_sigma)?;
        check_positive(&f("forget_after_s"), self.forget_after_s)?;
        check_positive(&f("max_speed_mps"), self.max_speed_mps)?;
        if self.restart_after == 0 {
            return Err(ConfigError::invalid(
                f("restart_after"),
                self.restart_after,
                "must be at least 1",
            ));
        }
        Ok(())
    }
}

/// The safety shield on the fused command (`cdpr_coordinator::shield`): a discrete-time control
/// barrier function over a short horizon, solved as a QP each period.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShieldParams {
    /// Clearance every base, cable and the MP keep to every obstacle, m.
    pub obstacle_margin_m: f64,
    /// Clearance between two base boxes, m.
    pub base_margin_m: f64,
    /// Look-ahead of the barrier, s: the obstacles move at their estimated velocities and the
    /// bases at the command over it.
    pub horizon_s: f64,
    /// Instants of the horizon the barrier is checked at (evenly spread, the last at
    /// `horizon_s`).
    pub horizon_points: u32,
    /// Decay rate of the barrier per control period, in (0, 1]: `h_(k+1) >= (1 - gamma) h_k`.
    pub gamma: f64,
    /// Largest horizontal distance of an anchor from the MP, m (cable reach with a margin).
    pub reach_max_m: f64,
    /// Smallest horizontal distance of an anchor from the MP, m (keeps the MP off the bars).
    pub reach_min_m: f64,
    /// Obstacle pairs whose clearance is above this at every instant of the horizon are left
    /// out of the program, m.
    pub activation_m: f64,
    /// Largest number of linear constraints in the program; the tightest are kept.
    pub max_constraints: u32,
    /// A base the shield has held still against its command this long steps aside, its command
    /// turned a quarter turn clockwise (`cdpr_coordinator::sidestep`), s (0: never).
    pub sidestep_after_s: f64,
    /// ... for this long, s.
    pub sidestep_hold_s: f64,
}

impl Default for ShieldParams {
    fn default() -> Self {
        Self {
            obstacle_margin_m: 0.06,
            base_margin_m: 0.01,
            horizon_s: 1.5,
            horizon_points: 6,
            gamma: 0.2,
            reach_max_m: 0.62,
            reach_min_m: 0.12,
            activation_m: 0.25,
            max_constraints: 32,
            sidestep_after_s: 1.0,
            sidestep_hold_s: 1.5,
        }
    }
}

impl ShieldParams {
    /// Checks ranges and relations; the error names the field.
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let f = |name: &str| format!("{prefix}{name}");
        check_non_negative(&f("obstacle_margin_m"), self.obstacle_margin_m)?;
        check_non_negative(&f("base_margin_m"), self.base_margin_m)?;
        check_positive(&f("horizon_s"), self.horizon_s)?;
        check_range(&f("gamma"), self.gamma, 1e-6, 1.0)?;
        check_positive(&f("reach_max_m"), self.reach_max_m)?;
        check_non_negative(&f("reach_min_m"), self.reach_min_m)?;
        check_positive(&f("activation_m"), self.activation_m)?;
        check_non_negative(&f("sidestep_after_s"), self.sidestep_after_s)?;
        check_positive(&f("sidestep_hold_s"), self.sidestep_hold_s)?;
        if self.horizon_points == 0 || self.horizon_points > 50 {
            return Err(ConfigError::invalid(
                f("horizon_points"),
                self.horizon_points,
                "must lie in [1, 50]",
            ));
        }
        if self.max_constraints < 8 || self.max_constraints > 1000 {
            return Err(ConfigError::invalid(
                f("max_constraints"),
                self.max_constraints,
                "must lie in [8, 1000]",
            ));
        }
        if self.reach_min_m >= self.reach_max_m {
            return Err(ConfigError::invalid(
                f("reach_min_m"),
                self.reach_min_m,
                format!("must be below reach_max_m = {}", self.reach_max_m),
            ));
        }
        Ok(())
    }
}

/// The crossing gate (`cdpr_coordinator::gate`): when the formation crosses the lane of an
/// obstacle that moves across the path.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GateParams {
    /// Switched on (for every avoidance controller; the TTC alone has no target reset and no
    /// gate).
    pub enabled: bool,
    /// An obstacle slower than this is the avoidance controller's, m/s: waiting before the lane
    /// of a slow obstacle walking in to stop on the path costs the paper's scenarios their time
    /// (with 0.04 m/s, 3 of the 8 scenarios of `paper` seed 9600 that missed the goal reached
    /// it once the gate left slow obstacles alone), while below 0.1 m/s the policy gives way to
    /// most of them on its own (118 of 122 pacing obstacles in `never-stops` seed 7700). A
    /// slower obstacle that has turned back across the path paces, and is gated all the same
    /// (with `plan_beat`): one walking in to stop never turns back, and a 0.09 m/s pacer left
    /// to the policy met the formation in its lane.
    pub moving_above_mps: f64,
    /// Share of its speed across the path for an obstacle to count as crossing it.
    pub across_share: f64,
    /// Half the corridor the formation needs across the path, without the obstacle's radius,
    /// m: the bases' reach from the MP (0.47 m) and a margin.
    pub corridor_half_m: f64,
    /// The lane along the path that the obstacle sweeps is its diameter plus this either side,
    /// m.
    pub margin_m: f64,
    /// How far ahead of the formation's front the gate looks for an obstacle, m.
    pub lookahead_m: f64,
    /// The formation's reach ahead of and behind the MP along the path, m.
    pub reach_m: f64,
    /// While holding, the MP waits this far before the lane, m.
    pub standoff_m: f64,
    /// Going, the target lies this far beyond the formation's rear clearing the lane, m.
    pub beyond_m: f64,
    /// The speed the formation's front is taken to reach the lane at, m/s (the gate lets it
    /// go as soon as the obstacle will be out of the corridor by then).
    pub dash_mps: f64,
    /// Once both ends of an obstacle's beat have been seen (it turned back on either side),
    /// the gate plans the crossing on the beat: when to go and how far to the side to cross,
    /// so that the obstacle is out of the formation's way for the whole crossing
    /// (`cdpr_coordinator::gate`). Off: the gate goes as soon as the obstacle moves out.
    pub plan_beat: bool,
    /// The planned crossing keeps the obstacle out of the formation's way this long before the
    /// front enters the lane and after the rear has left it, s.
    pub window_margin_s: f64,
    /// The planner crosses at most this far to either side of the path, m.
    pub max_side_m: f64,
}

impl Default for GateParams {
    fn default() -> Self {
        Self {
            enabled: true,
            moving_above_mps: 0.1,
            across_share: 0.7,
            corridor_half_m: 0.55,
            margin_m: 0.08,
            lookahead_m: 1.5,
            reach_m: 0.47,
            standoff_m: 0.6,
            beyond_m: 0.2,
            dash_mps: 0.18,
            plan_beat: true,
            window_margin_s: 1.0,
            max_side_m: 2.5,
        }
    }
}

impl GateParams {
    /// Checks ranges; the error names the field.
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let f = |name: &str| format!("{prefix}{name}");
        check_positive(&f("moving_above_mps"), self.moving_above_mps)?;
        check_range(&f("across_share"), self.across_share, 0.0, 1.0)?;
        check_non_negative(&f("corridor_half_m"), self.corridor_half_m)?;
        check_non_negative(&f("margin_m"), self.margin_m)?;
        check_non_negative(&f("lookahead_m"), self.lookahead_m)?;
        check_non_negative(&f("reach_m"), self.reach_m)?;
        check_non_negative(&f("standoff_m"), self.standoff_m)?;
        check_non_negative(&f("beyond_m"), self.beyond_m)?;
        check_positive(&f("dash_mps"), self.dash_mps)?;
        check_non_negative(&f("window_margin_s"), self.window_margin_s)?;
        check_range(&f("max_side_m"), self.max_side_m, 0.0, 10.0)?;
        Ok(())
    }
}

/// The target's schedule along the path (`cdpr_coordinator::target`). The target advances at
/// the trajectory's speed and never runs more than a few centimetres ahead of the MP, so a MP
/// held up (a detour round an obstacle, a wait before a crossing, a stall) leaves it late for
/// the rest of the run. With an avoidance controller, a late target catches up on the clear
/// stretches of the path until it is back on the trajectory's schedule. The TTC alone never
/// catches up (nothing holds it up but the obstacles it drives into).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScheduleParams {
    /// How much faster than the trajectory's speed a late target advances, m/s (0: it never
    /// catches up). The bases' top speed is 0.2 m/s; the paper's path speed 0.06.
    pub catch_up_mps: f64,
    /// The target catches up only while every obstacle's surface is farther than this from the
    /// MP horizontally, m: near one, the avoidance controller sets the pace.
    pub clear_m: f64,
    /// With an avoidance controller the target is never more than this far (arc length) behind
    /// the MP's projection on the path, nor taken past its schedule, m (`inf`: no bound). Round
    /// an obstacle the controller heads for a point beyond it while the target waits behind;
    /// without the bound a MP that came out ahead stood waiting for its late target.
    pub max_lag_m: f64,
}

impl Default for ScheduleParams {
    fn default() -> Self {
        Self {
            catch_up_mps: 0.08,
            clear_m: 0.8,
            max_lag_m: 0.05,
        }
    }
}

impl ScheduleParams {
    /// Checks ranges; the error names the field.
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let f = |name: &str| format!("{prefix}{name}");
        check_range(&f("catch_up_mps"), self.catch_up_mps, 0.0, 1.0)?;
        check_non_negative(&f("clear_m"), self.clear_m)?;
        if self.max_lag_m.is_nan() || self.max_lag_m < 0.0 {
            return Err(ConfigError::invalid(
                f("max_lag_m"),
                self.max_lag_m,
                "must be >= 0 (inf: no bound)",
            ));
        }
        Ok(())
    }
}

/// The escape planner (`cdpr_coordinator::escape`): a formation that makes no progress along
/// the path for [`EscapeParams::after_s`] while the obstacles near it stand still is driven out
/// along a way planned round all of them at once, back to the path beyond them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EscapeParams {
    /// No progress along the path for this long, with an obstacle near and every near one
    /// standing the whole time, starts an escape, s (0: never). The stall recovery's teacher
    /// takes over after 4 s; this gives it time to get by first.
    pub after_s: f64,
    /// The planned way keeps this far from every obstacle's surface where it can, m: the
    /// formation's reach round the MP (0.47 m) and a margin.
    pub clearance_m: f64,
    /// The MP's speed along the planned way, m/s (the bases' top speed is 0.2: the rest is
    /// for keeping the formation's shape).
    pub speed_mps: f64,
    /// An obstacle slower than this (estimated) stands, m/s.
    pub standing_mps: f64,
    /// Obstacles whose surface is nearer the MP than this are planned round and must stand, m.
    pub near_m: f64,
    /// The longest escape, s: then the avoidance controller drives again.
    pub max_s: f64,
}

impl Default for EscapeParams {
    fn default() -> Self {
        Self {
            after_s: 8.0,
            clearance_m: 0.6,
            speed_mps: 0.15,
            standing_mps: 0.03,
            near_m: 2.5,
            max_s: 40.0,
        }
    }
}

impl EscapeParams {
    /// Checks ranges; the error names the field.
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let f = |name: &str| format!("{prefix}{name}");
        check_non_negative(&f("after_s"), self.after_s)?;
        check_range(&f("clearance_m"), self.clearance_m, 0.0, 2.0)?;
        check_range(&f("speed_mps"), self.speed_mps, 0.0, 1.0)?;
        check_non_negative(&f("standing_mps"), self.standing_mps)?;
        check_range(&f("near_m"), self.near_m, 0.0, 20.0)?;
        check_positive(&f("max_s"), self.max_s)?;
        Ok(())
    }
}

/// All parameters of one CDPR, grouped as in the paper.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// Robot geometry and limits.
    pub robot: RobotParams,
    /// Trajectory tracking controller.
    pub ttc: TtcParams,
    /// Velocity fusion.
    pub fusion: FusionParams,
    /// Reward weights (Table I).
    pub reward: RewardParams,
    /// Simulator numerics.
    pub sim: SimParams,
    /// Obstacle motion estimates.
    pub estimator: EstimatorParams,
    /// Safety shield.
    pub shield: ShieldParams,
    /// Crossing gate.
    pub gate: GateParams,
    /// The target's schedule: catching up after a hold-up.
    pub schedule: ScheduleParams,
    /// The escape planner for a formation no avoidance controller gets past.
    pub escape: EscapeParams,
}

impl Params {
    /// Checks every group; the error names the field as `group.field`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.robot.validate("robot.")?;
        self.ttc.validate("ttc.")?;
        self.fusion.validate("fusion.")?;
        self.reward.validate("reward.")?;
        self.sim.validate("sim.")?;
        self.estimator.validate("estimator.")?;
        self.shield.validate("shield.")?;
        self.gate.validate("gate.")?;
        self.schedule.validate("schedule.")?;
        self.escape.validate("escape.")?;
        if self.shield.reach_max_m >= self.robot.cable_length_m {
            return Err(ConfigError::invalid(
                "shield.reach_max_m",
                self.shield.reach_max_m,
                "must be below robot.cable_length_m",
            ));
        }
        if self.ttc.max_pair_distance_m >= 2.0 * self.robot.cable_length_m {
            return Err(ConfigError::invalid(
                "ttc.max_pair_distance_m",
                self.ttc.max_pair_distance_m,
                "must be below twice robot.cable_length_m, or the cables cannot all be taut",
            ));
        }
        Ok(())
    }

    /// Parses and validates TOML text; missing keys take the paper's values.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        crate::error::parse_toml(text, origin, Self::validate)
    }

    /// Reads, parses and validates a TOML file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        crate::error::read_toml(path, Self::validate)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers_values_and_valid() {
        let p = Params::default();
        p.validate().unwrap();
        assert_eq!(
            (p.robot.cable_length_m, p.robot.anchor_height_m),
            (0.70, 0.90)
        );
        assert_eq!(
            (p.ttc.w1, p.ttc.w2, p.ttc.w3, p.ttc.kp_per_s),
            (0.70, 0.30, -0.01, 4.0)
        );
        assert_eq!((p.ttc.max_pair_distance_m, p.ttc.max_step_m), (0.60, 0.004));
        assert_eq!((p.fusion.d_alpha_m, p.fusion.k_alpha_m), (0.80, 0.15));
        assert_eq!(
            (p.reward.lambda_co, p.reward.d_bb_m, p.reward.gamma),
            (1000.0, 0.38, 0.99)
        );
        // eps3 / v_max = 0.004 / 0.2 = 20 ms, the control period.
        assert!((p.ttc.max_step_m / p.robot.v_max_mps - p.sim.control_period_s).abs() < 1e-12);
        assert_eq!(p.sim.substeps(), 20);
    }

    #[test]
    fn partial_file_keeps_defaults_for_the_rest() {
        let p = Params::from_toml_str("[robot]\nv_max_mps = 0.15\n", "p.toml").unwrap();
        assert_eq!(p.robot.v_max_mps, 0.15);
        assert_eq!(p.robot.cable_length_m, 0.70);
    }

    #[test]
    fn bad_values_name_the_field_and_line() {
        let e = Params::from_toml_str("[robot]\ncable_length_m = -0.7\n", "p.toml")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "p.toml:2: robot.cable_length_m = -0.7: must be a finite number > 0"
        );
        let e = Params::from_toml_str("[sim]\n\ndamping_per_s = nan\n", "p.toml")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "p.toml:3: sim.damping_per_s = NaN: must be a finite number >= 0"
        );
        let e = Params::from_toml_str("[sim]\nphysics_dt_s = 0.003\n", "p.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("sim.physics_dt_s") && e.contains("whole number"),
            "{e}"
        );
        let e = Params::from_toml_str("[robot]\ncable_length_m = 0.95\n", "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("hangs clear of the ground"), "{e}");
        let e = Params::from_toml_str("[schedule]\ncatch_up_mps = -0.1\n", "p.toml")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "p.toml:2: schedule.catch_up_mps = -0.1: must lie in [0, 1]"
        );
        // The lag bound may be infinite (no bound), never negative.
        let p = Params::from_toml_str("[schedule]\nmax_lag_m = inf\n", "p.toml").unwrap();
        assert_eq!(p.schedule.max_lag_m, f64::INFINITY);
        let e = Params::from_toml_str("[schedule]\nmax_lag_m = -0.05\n", "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("schedule.max_lag_m = -0.05"), "{e}");
        let e = Params::from_toml_str("[escape]\nmax_s = 0.0\n", "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("escape.max_s"), "{e}");
    }

    #[test]
    fn unknown_keys_and_wrong_types_are_refused() {
        let e = Params::from_toml_str("[robot]\ncable_lenght_m = 0.7\n", "p.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("p.toml") && e.contains("line 2") && e.contains("cable_lenght_m"),
            "{e}"
        );
        let e = Params::from_toml_str("[ttc]\nw1 = \"big\"\n", "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2") && e.contains("w1"), "{e}");
    }
}
