//! The safety shield: the last layer between any avoidance controller and the motors.
//!
//! # The problem
//!
//! The fused command `v*` of eq. 13-14 comes from a learned policy, a scripted teacher or a
//! potential field, and none of them guarantees clearance: the policy's state shows one
//! obstacle, obstacles may keep moving, and every controller is best-effort. Each control
//! period the shield returns the eight base velocities `u` closest to `v*` such that, over a
//! short horizon with the obstacles moving at their estimated velocities (`cdpr_oac::estimate`),
//! a discrete-time control barrier function holds for every pair of bodies that must not meet:
//!
//! ```text
//! min_u  1/2 sum_i ||u_i - v*_i||^2
//! s.t.   h_c(tau_j; u) >= (1 - gamma)^(tau_j / dt) h_c(0)     every constraint c, every instant tau_j
//!        ||u_i|| <= v_max,   ||u_i - u_i,prev|| <= a_max dt                      every base i
//! ```
//!
//! with these barriers `h_c` (each a signed clearance minus its margin, in metres):
//! - every base box to every obstacle cylinder (in plan: the boxes stand on the ground);
//! - the MP ball and every cable segment to every obstacle cylinder, in 3-D, so that the MP and
//!   the cables may pass over a low obstacle;
//! - every pair of base boxes;
//! - every anchor's horizontal distance to the MP, within `[reach_min, reach_max]`: no base
//!   pulled beyond what the cables allow, and the MP kept off the bars.
//!
//! The bodies move under `u`: the bases at `p_i + tau u_i`, the anchors with them, the MP at its
//! measured position (with its swing) plus `J tau u`, `J` the derivative of the static
//! equilibrium (`cdpr_oac::geometry::lowest_point_in_balls`, differentiated numerically once
//! per period), each obstacle at `p_o + tau v_o`. Each barrier is linearised where the robot
//! stands, against the obstacles where they will be (like the TTC, once per period): the
//! clearance at `tau` is `h(tau; 0) + tau grad h . u`, never evaluated at a far extrapolation
//! of the robot that may lie beyond an obstacle. That makes the problem a QP in eight unknowns with second-order cones for the
//! speed and acceleration limits, solved with Clarabel.
//!
//! # What it does each period
//!
//! 1. If `v*` already satisfies every barrier, it goes out unchanged: the shield never acts
//!    where nothing is near (status [`ShieldStatus::Pass`]).
//! 2. Otherwise the QP above ([`ShieldStatus::Corrected`]).
//! 3. If no command satisfies every constraint (an obstacle faster than the bases, a trap), the
//!    command within the speed and acceleration limits that maximises the worst barrier
//!    ([`ShieldStatus::Infeasible`], counted).
//! 4. Should Clarabel fail, every base brakes at `a_max`: the shield never returns nothing.
//!
//! Steps 2 and 3 are one program: every obstacle barrier row gets the same slack `s_o >= 0`,
//! charged at `INFEASIBILITY_WEIGHT` per metre, and every row of the formation's own (the
//! bases' separation, the anchors' reach) the slack `s_f >= 0`, charged ten times more
//! (`FORMATION_INFEASIBILITY_WEIGHT`),
//!
//! ```text
//! min_(u, s_o, s_f)  1/2 ||u - v*||^2 + W s_o + W_f s_f
//! s.t.  h_c(tau_j; u) - rhs_c,j + s_(kind of c) >= 0,   s_o, s_f >= 0,   limits
//! ```
//!
//! an exact penalty: where a command satisfies every barrier, both slacks are 0 and `u` is the
//! QP's (`W` is far above any multiplier of these programs); where none does, `s_o` is the
//! smallest worst violation of the obstacles' barriers, i.e. `u` maximises the worst of them
//! while the formation keeps its own (a formation that moves as one always can). With one
//! slack for all, the formation's rows gave way as readily as the obstacles': bases driven into
//! each other, or apart until the MP hung at 0.87 m and froze there, to get clear of an
//! obstacle walking through them (base-base contact in 7 of 16 failed `never-stops` scenarios
//! of seed 7500). The price: the TTC alone, which does not avoid, now touches obstacles that
//! walk into it where a formation stretched beyond its reach margin would not.
//! One solve per period, and never an infeasible program.
//!
//! The program holds at most `max_constraints` barrier rows, so that it has a fixed size: both
//! programs are built once and updated in place every period (Clarabel's data updating, with
//! presolve and equilibration off). It starts from the rows whose slack at `v*` is below
//! `activation_m`: every pair of bodies at the instant where `v*` leaves it the least
//! clearance, then the other instants, tightest first. Every row, in the program or not, is
//! then checked at the solution; the violated ones take the places of the loosest rows and the
//! program is solved again (constraint generation, at most three solves). Without that check a
//! row left out could be violated unseen: with two obstacles near, the 32 pairs of bodies fill
//! the program at their tightest instants, and a base corrected away from one instant of an
//! obstacle walking in drove into another instant's barrier (19 periods of base contact in a
//! random scenario with two obstacles; none with the check). An interior-point solver has no
//! primal-dual warm start; what is reused is the whole problem set-up and the KKT system's
//! symbolic structure.
//!
//! The parameters are [`cdpr_proto::params::ShieldParams`].

use std::time::Instant;

use cdpr_oac::clearance::{point_cylinder, rect_disk, rect_rect, segment_cylinder};
use cdpr_oac::estimate::ObstacleTracker;
use cdpr_oac::geometry::lowest_point_in_balls;
use cdpr_proto::NUM_BASES;
use cdpr_proto::frames::{anchor_of, clamp_norm};
use cdpr_proto::msg::ObstacleState;
use cdpr_proto::params::{RobotParams, ShieldParams};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

use crate::avoidance::to_action;

/// Unknowns of the QP: the eight base velocities.
const N_U: usize = 2 * NUM_BASES;

/// The program's slacks after the velocities: the obstacle barriers', the formation's own.
const SLACKS: usize = 2;

/// A barrier is taken as satisfied within this, m (solver tolerance).
const SATISFIED_TOL_M: f64 = 1e-7;

/// Cost of the shared slack of the obstacle barriers, per metre (the exact penalty of the
/// module's doc).
pub const INFEASIBILITY_WEIGHT: f64 = 1.0e4;

/// Cost of the shared slack of the formation's own barriers (the bases' separation, the
/// anchors' reach), per metre: ten times the obstacles', so that they give way only where
/// nothing else can (a hundred times costs the interior-point solve its accuracy: 5 mm of a
/// barrier lost in `rows_left_out_of_a_small_program_are_still_kept_by_the_solution`).
pub const FORMATION_INFEASIBILITY_WEIGHT: f64 = 1.0e5;

/// Clarabel's gap and feasibility tolerances: 1 um of barrier, well inside any margin. Tighter
/// ones cost iterations (about 0.1 ms each on the 2-core lab machine) and buy nothing.
const SOLVER_TOLERANCE: f64 = 1e-5;

/// Clarabel's iteration limit (it needs 10-20 here).
const SOLVER_MAX_ITERATIONS: u32 = 50;

/// A shared slack above this makes the period infeasible, m.
const INFEASIBLE_ABOVE_M: f64 = 1e-5;

/// A row left out of the program that the solution violates by more than this is added to it,
/// m (above Clarabel's tolerance).
const VIOLATION_TOL_M: f64 = 2e-5;

/// Most solves of one period's program (constraint generation, see [`Shield::filter`]).
const GENERATION_ROUNDS: usize = 3;

/// Step of the numerical derivative of the MP's equilibrium, m.
const JACOBIAN_STEP_M: f64 = 1e-5;

/// An obstacle with its estimated horizontal velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MovingObstacle {
    /// As measured.
    pub obstacle: ObstacleState,
    /// Estimated horizontal velocity, m/s.
    pub v: DVec2,
}

/// What the shield did in one period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShieldStatus {
    /// The shield is switched off.
    Off,
    /// The fused command satisfied every barrier and went out unchanged.
    Pass,
    /// The QP changed the command.
    Corrected,
    /// No command satisfied every barrier: the one that maximises the worst went out.
    Infeasible,
}

impl ShieldStatus {
    /// The snake_case name used in telemetry.
    pub fn name(self) -> &'static str {
        match self {
            Self::Off => "off",
            Self::Pass => "pass",
            Self::Corrected => "corrected",
            Self::Infeasible => "infeasible",
        }
    }

    /// Whether the shield changed the command.
    pub fn acted(self) -> bool {
        matches!(self, Self::Corrected | Self::Infeasible)
    }
}

/// One period's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShieldOutput {
    /// The commands that go out, m/s, per base.
    pub commands: [DVec2; NUM_BASES],
    /// What happened.
    pub status: ShieldStatus,
    /// Largest `||u_i - v*_i||` over the bases, m/s.
    pub max_correction_mps: f64,
    /// Smallest barrier slack at the commands that go out, m (infinite without a constraint).
    pub worst_slack_m: f64,
    /// Barriers in the program (after the activation cut).
    pub constraints: u32,
    /// The kind of the tightest barrier at the commands that go out, if any.
    pub tightest: Option<BarrierKind>,
    /// Wall time of the whole filter, us.
    pub solve_us: f64,
}

impl MovingObstacle {
    /// Every obstacle of a snapshot with its velocity from `tracker` (zero if it is not
    /// tracked yet).
    pub fn all(obstacles: &[ObstacleState], tracker: &ObstacleTracker) -> Vec<Self> {
        obstacles
            .iter()
            .map(|o| Self {
                obstacle: *o,
                v: tracker.velocity(o.id),
            })
            .collect()
    }
}

impl ShieldOutput {
    /// The output of a shield that is switched off: the fused command as it is.
    pub fn off(fused: [DVec2; NUM_BASES]) -> Self {
        Self {
            commands: fused,
            status: ShieldStatus::Off,
            max_correction_mps: 0.0,
            worst_slack_m: f64::INFINITY,
            constraints: 0,
            tightest: None,
            solve_us: 0.0,
        }
    }
}

/// Which bodies a barrier keeps apart (for tests and diagnostics).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BarrierKind {
    /// A base box and an obstacle.
    BaseObstacle,
    /// The MP and an obstacle.
    MpObstacle,
    /// A cable and an obstacle.
    CableObstacle,
    /// Two base boxes.
    BaseBase,
    /// An anchor too far from the MP.
    ReachMax,
    /// An anchor too near the MP.
    ReachMin,
}

/// One linearised barrier: `a . u >= b`.
#[derive(Debug, Clone, Copy)]
struct Row {
    a: [f64; N_U],
    b: f64,
    kind: BarrierKind,
    /// Which pair of bodies (the same at every instant of the horizon).
    pair: usize,
}

impl BarrierKind {
    /// A barrier between the robot's own bodies (no obstacle in it): always satisfiable by a
    /// formation that moves as one.
    fn is_formation(self) -> bool {
        matches!(self, Self::BaseBase | Self::ReachMax | Self::ReachMin)
    }
}

impl Row {
    fn slack(&self, u: &[f64; N_U]) -> f64 {
        self.a.iter().zip(u).map(|(a, u)| a * u).sum::<f64>() - self.b
    }
}

/// The geometry of the robot at one instant of the horizon, with the derivatives the
/// barriers need.
struct Pose {
    bases: [DVec2; NUM_BASES],
    anchors: [DVec3; NUM_BASES],
    mp: DVec3,
}

/// The safety shield, with its two programs kept between periods.
pub struct Shield {
    params: ShieldParams,
    robot: RobotParams,
    dt_s: f64,
    /// The commands that went out last period (the acceleration limit's reference).
    prev: Option<[DVec2; NUM_BASES]>,
    qp: Option<DefaultSolver<f64>>,
}

impl Shield {
    /// A shield for this robot and control period.
    pub fn new(params: &ShieldParams, robot: &RobotParams, dt_s: f64) -> Self {
        Self {
            params: params.clone(),
            robot: robot.clone(),
            dt_s,
            prev: None,
            qp: None,
        }
    }

    /// Forgets the previous command (a new run).
    pub fn reset(&mut self) {
        self.prev = None;
    }

    /// The formation was held still: the acceleration limit's reference is rest.
    pub fn held(&mut self) {
        self.prev = Some([DVec2::ZERO; NUM_BASES]);
    }

    /// The instants of the horizon: one period, then evenly up to `horizon_s`.
    fn instants(&self) -> Vec<f64> {
        let n = self.params.horizon_points.max(1) as usize;
        let (first, last) = (self.dt_s, self.params.horizon_s.max(self.dt_s));
        if n == 1 {
            return vec![last];
        }
        (0..n)
            .map(|j| first + (last - first) * j as f64 / (n - 1) as f64)
            .collect()
    }

    /// `d mp / d p_k` (3 x 2 per base) at `bases`, numerically.
    fn mp_jacobian(&self, bases: &[DVec2; NUM_BASES], mp0: DVec3) -> [[DVec3; 2]; NUM_BASES] {
        let l = self.robot.cable_length_m;
        let h = self.robot.anchor_height_m;
        std::array::from_fn(|k| {
            std::array::from_fn(|c| {
                let mut moved = *bases;
                if c == 0 {
                    moved[k].x += JACOBIAN_STEP_M;
                } else {
                    moved[k].y += JACOBIAN_STEP_M;
                }
                let anchors = moved.map(|b| anchor_of(b.extend(0.0), h));
                lowest_point_in_balls(&anchors, l)
                    .map_or(DVec3::ZERO, |p| (p - mp0) / JACOBIAN_STEP_M)
            })
        })
    }

    /// Every barrier at one pose: (value, gradient with respect to the eight base positions).
    fn barriers(
        &self,
        pose: &Pose,
        jac: &[[DVec3; 2]; NUM_BASES],
        obstacles: &[ObstacleState],
        out: &mut Vec<(BarrierKind, f64, [f64; N_U])>,
    ) {
        let r = &self.robot;
        let sp = &self.params;
        let half = DVec2::new(0.5 * r.base_length_m, 0.5 * r.base_width_m);
        // Gradient of a function of the MP position `g` through the equilibrium.
        let through_mp = |g: DVec3, grad: &mut [f64; N_U], weight: f64| {
            for k in 0..NUM_BASES {
                grad[2 * k] += weight * g.dot(jac[k][0]);
                grad[2 * k + 1] += weight * g.dot(jac[k][1]);
            }
        };
        for o in obstacles {
            let (c, ro, ho) = (o.p, o.radius_m(), o.height_m);
            for i in 0..NUM_BASES {
                let (d, g) = rect_disk(pose.bases[i], half, c.truncate(), ro);
                let mut grad = [0.0; N_U];
                grad[2 * i] = g.x;
                grad[2 * i + 1] = g.y;
                out.push((BarrierKind::BaseObstacle, d - sp.obstacle_margin_m, grad));
            }
            let (d, g) = point_cylinder(pose.mp, c, ro, ho);
            let mut grad = [0.0; N_U];
            through_mp(g, &mut grad, 1.0);
            out.push((
                BarrierKind::MpObstacle,
                d - r.mp_radius_m - sp.obstacle_margin_m,
                grad,
            ));
            for i in 0..NUM_BASES {
                let (d, s, g) = segment_cylinder(pose.anchors[i], pose.mp, c, ro, ho);
                let mut grad = [0.0; N_U];
                grad[2 * i] += (1.0 - s) * g.x;
                grad[2 * i + 1] += (1.0 - s) * g.y;
                through_mp(g, &mut grad, s);
                out.push((BarrierKind::CableObstacle, d - sp.obstacle_margin_m, grad));
            }
        }
        let size = DVec2::new(r.base_length_m, r.base_width_m);
        for i in 0..NUM_BASES {
            for j in i + 1..NUM_BASES {
                let (d, g) = rect_rect(pose.bases[i] - pose.bases[j], size);
                let mut grad = [0.0; N_U];
                grad[2 * i] = g.x;
                grad[2 * i + 1] = g.y;
                grad[2 * j] = -g.x;
                grad[2 * j + 1] = -g.y;
                out.push((BarrierKind::BaseBase, d - sp.base_margin_m, grad));
            }
        }
        for i in 0..NUM_BASES {
            let rel = pose.bases[i] - pose.mp.truncate();
            let rho = rel.length();
            let n = if rho > 1e-9 { rel / rho } else { DVec2::X };
            // d rho / d p: the base's own term, and the MP's through the equilibrium.
            let mut grad = [0.0; N_U];
            grad[2 * i] = n.x;
            grad[2 * i + 1] = n.y;
            through_mp(-n.extend(0.0), &mut grad, 1.0);
            let neg = grad.map(|g| -g);
            out.push((BarrierKind::ReachMax, sp.reach_max_m - rho, neg));
            out.push((BarrierKind::ReachMin, rho - sp.reach_min_m, grad));
        }
    }

    /// Every linearised barrier; `None` if the cables cannot all reach the MP from the
    /// measured bases.
    fn rows(
        &self,
        bases: &[DVec3; NUM_BASES],
        mp: DVec3,
        obstacles: &[MovingObstacle],
    ) -> Option<Vec<Row>> {
        let h = self.robot.anchor_height_m;
        let now_b = bases.map(|p| p.truncate());
        let anchors = now_b.map(|b| anchor_of(b.extend(0.0), h));
        let mp_static = lowest_point_in_balls(&anchors, self.robot.cable_length_m)?;
        // One Jacobian per period: over the horizon the bases move by at most v_max * horizon,
        // and the MP is predicted from it (the measured MP, with its swing, plus J dp).
        let jac = self.mp_jacobian(&now_b, mp_static);
        let now = Pose {
            bases: now_b,
            anchors,
            mp,
        };
        let obstacles_now: Vec<ObstacleState> = obstacles.iter().map(|m| m.obstacle).collect();
        let mut h0 = Vec::new();
        self.barriers(&now, &jac, &obstacles_now, &mut h0);
        let mut rows = Vec::new();
        let mut at = Vec::new();
        let mut ahead = obstacles_now.clone();
        for tau in self.instants() {
            for (o, m) in ahead.iter_mut().zip(obstacles) {
                o.p = m.obstacle.p + (m.v * tau).extend(0.0);
            }
            at.clear();
            // The robot where it stands, the obstacles where they will be: what `u` must add
            // over `tau` is linear in it.
            self.barriers(&now, &jac, &ahead, &mut at);
            let decay = (1.0 - self.params.gamma).powf(tau / self.dt_s);
            for (pair, ((kind, h, grad), (_, h_now, _))) in at.iter().zip(&h0).enumerate() {
                // h(tau; u) ~ h(tau; 0) + tau grad . u >= decay h(0).
                rows.push(Row {
                    a: grad.map(|g| g * tau),
                    b: decay * h_now - h,
                    kind: *kind,
                    pair,
                });
            }
        }
        Some(rows)
    }

    /// One period: the measured bases and MP, the obstacles with their velocities, and the
    /// fused command; returns the command that goes out.
    pub fn filter(
        &mut self,
        bases: &[DVec3; NUM_BASES],
        mp: DVec3,
        obstacles: &[MovingObstacle],
        fused: &[DVec2; NUM_BASES],
    ) -> ShieldOutput {
        let start = Instant::now();
        let v_max = self.robot.v_max_mps;
        let fused = fused.map(|v| clamp_norm(v, v_max));
        let u_f = to_action(&fused);
        let Some(all) = self.rows(bases, mp, obstacles) else {
            // The cables cannot all reach: nothing to linearise; brake.
            return self.finish(start, fused, self.brake(), ShieldStatus::Infeasible, 0, &[]);
        };
        // Each row's slack at the fused command, once.
        let at_fused: Vec<f64> = all.iter().map(|r| r.slack(&u_f)).collect();
        let activation = self.params.activation_m;
        let near = at_fused.iter().filter(|&&h| h < activation).count() as u32;
        let worst = at_fused.iter().copied().fold(f64::INFINITY, f64::min);
        if worst >= -SATISFIED_TOL_M {
            return self.finish(start, fused, fused, ShieldStatus::Pass, near, &all);
        }
        // The program: every pair of bodies first, each at the instant of the horizon where the
        // fused command leaves it the least clearance; then the other instants, tightest first,
        // up to the program's size; only rows within the activation distance.
        let mut order: Vec<usize> = (0..all.len())
            .filter(|&i| at_fused[i] < activation)
            .collect();
        order.sort_by(|&a, &b| at_fused[a].total_cmp(&at_fused[b]));
        let mut seen = std::collections::BTreeSet::new();
        let (mut program, rest): (Vec<usize>, Vec<usize>) =
            order.into_iter().partition(|&i| seen.insert(all[i].pair));
        program.extend(rest);
        let k = self.params.max_constraints as usize;
        program.truncate(k);
        // Constraint generation: a row left out may be violated by the solution (another
        // instant of a pair whose tightest instant moved, a barrier the correction itself
        // closed, one beyond the activation distance). Every row is checked at the solution;
        // the violated ones take the places of the loosest rows and the program is solved
        // again, at most `GENERATION_ROUNDS` times.
        let mut result = None;
        for round in 0..GENERATION_ROUNDS {
            let rows: Vec<Row> = program.iter().map(|&i| all[i]).collect();
            let Some((u, [s_obstacle, s_formation])) = self.solve(&rows, &u_f) else {
                break;
            };
            let slack = s_obstacle.max(s_formation);
            let ua = to_action(&u);
            let at_u: Vec<f64> = all
                .iter()
                .map(|r| {
                    r.slack(&ua)
                        + if r.kind.is_formation() {
                            s_formation
                        } else {
                            s_obstacle
                        }
                })
                .collect();
            let mut in_program = vec![false; all.len()];
            for &i in &program {
                in_program[i] = true;
            }
            let mut violated: Vec<usize> = (0..all.len())
                .filter(|&i| !in_program[i] && at_u[i] < -VIOLATION_TOL_M)
                .collect();
            result = Some((u, slack, violated.is_empty()));
            if violated.is_empty() || round + 1 == GENERATION_ROUNDS {
                break;
            }
            violated.sort_by(|&a, &b| at_u[a].total_cmp(&at_u[b]));
            if program.len() < k {
                let room = k - program.len();
                program.extend(violated.drain(..room.min(violated.len())));
            }
            // The loosest rows of the program at the solution make way.
            program.sort_by(|&a, &b| at_u[a].total_cmp(&at_u[b]));
            let keep = program.len().saturating_sub(violated.len()).max(k / 2);
            program.truncate(keep);
            program.extend(violated.into_iter().take(k - keep));
        }
        let n = program.len() as u32;
        match result {
            Some((u, slack, true)) if slack <= INFEASIBLE_ABOVE_M => {
                self.finish(start, fused, u, ShieldStatus::Corrected, n, &all)
            }
            Some((u, _, _)) => self.finish(start, fused, u, ShieldStatus::Infeasible, n, &all),
            None => self.finish(
                start,
                fused,
                self.brake(),
                ShieldStatus::Infeasible,
                n,
                &all,
            ),
        }
    }

    /// The smallest barrier slack of `u` against the barriers of this period, m: for tests and
    /// diagnostics (it does not change the shield's state).
    pub fn worst_slack(
        &self,
        bases: &[DVec3; NUM_BASES],
        mp: DVec3,
        obstacles: &[MovingObstacle],
        u: &[DVec2; NUM_BASES],
    ) -> f64 {
        let u = to_action(u);
        self.rows(bases, mp, obstacles)
            .map_or(f64::NEG_INFINITY, |rows| {
                rows.iter()
                    .map(|r| r.slack(&u))
                    .fold(f64::INFINITY, f64::min)
            })
    }

    /// Every base decelerating at `a_max` from its previous command.
    fn brake(&self) -> [DVec2; NUM_BASES] {
        let dv = self.robot.a_max_mps2 * self.dt_s;
        self.prev.unwrap_or([DVec2::ZERO; NUM_BASES]).map(|v| {
            let s = v.length();
            if s <= dv {
                DVec2::ZERO
            } else {
                v * ((s - dv) / s)
            }
        })
    }

    fn finish(
        &mut self,
        start: Instant,
        fused: [DVec2; NUM_BASES],
        out: [DVec2; NUM_BASES],
        status: ShieldStatus,
        constraints: u32,
        rows: &[Row],
    ) -> ShieldOutput {
        let v_max = self.robot.v_max_mps;
        let commands = out.map(|v| clamp_norm(v, v_max));
        self.prev = Some(commands);
        let u = to_action(&commands);
        // Every row's slack once (192 rows with two obstacles), the smallest kept.
        let tightest = rows
            .iter()
            .map(|r| (r.kind, r.slack(&u)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        ShieldOutput {
            commands,
            status,
            max_correction_mps: (0..NUM_BASES)
                .map(|i| (commands[i] - fused[i]).length())
                .fold(0.0, f64::max),
            worst_slack_m: tightest.map_or(f64::INFINITY, |(_, h)| h),
            constraints,
            tightest: tightest.map(|(kind, _)| kind),
            solve_us: start.elapsed().as_secs_f64() * 1e6,
        }
    }

    fn settings() -> DefaultSettings<f64> {
        DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .equilibrate_enable(false)
            .input_sparse_dropzeros(false)
            .max_iter(SOLVER_MAX_ITERATIONS)
            .tol_gap_abs(SOLVER_TOLERANCE)
            .tol_gap_rel(SOLVER_TOLERANCE)
            .tol_feas(SOLVER_TOLERANCE)
            .iterative_refinement_enable(false)
            .build()
            .expect("valid Clarabel settings")
    }

    /// The fixed-size program: unknowns `(u, s_o, s_f)`, the obstacle barriers' slack and the
    /// formation's own; rows: `k` dense barrier rows, `s_o >= 0`, `s_f >= 0`, then the speed
    /// and acceleration cones of the four bases.
    fn matrix(&self, rows: &[Row]) -> CscMatrix<f64> {
        let k = self.params.max_constraints as usize;
        let m = k + SLACKS + 2 * NUM_BASES * 3;
        let mut colptr = Vec::with_capacity(N_U + SLACKS + 1);
        let mut rowval = Vec::new();
        let mut nzval = Vec::new();
        colptr.push(0);
        for j in 0..N_U + SLACKS {
            for r in 0..k {
                rowval.push(r);
                nzval.push(match rows.get(r) {
                    Some(row) if j < N_U => -row.a[j],
                    // Each row has the slack of its kind: the other's entry stays, zero, so
                    // that the pattern is the same every period.
                    Some(row) if (j == N_U + 1) == row.kind.is_formation() => -1.0,
                    _ => 0.0,
                });
            }
            if j >= N_U {
                rowval.push(k + j - N_U);
                nzval.push(-1.0);
            } else {
                let (i, c) = (j / 2, j % 2);
                // Speed cone of base i: (v_max; u_i); acceleration cone: (a dt; u_i - prev).
                rowval.push(k + SLACKS + 3 * i + 1 + c);
                nzval.push(-1.0);
                rowval.push(k + SLACKS + 3 * (NUM_BASES + i) + 1 + c);
                nzval.push(-1.0);
            }
            colptr.push(rowval.len());
        }
        CscMatrix::new(m, N_U + SLACKS, colptr, rowval, nzval)
    }

    fn rhs(&self, rows: &[Row]) -> Vec<f64> {
        let k = self.params.max_constraints as usize;
        let mut b = Vec::with_capacity(k + SLACKS + 6 * NUM_BASES);
        for r in 0..k {
            b.push(rows.get(r).map_or(1.0, |row| -row.b));
        }
        b.extend([0.0; SLACKS]);
        for _ in 0..NUM_BASES {
            b.extend([self.robot.v_max_mps, 0.0, 0.0]);
        }
        // Without a previous command (the first period) the acceleration cone is left open:
        // the agents ramp their motors up from rest on their own.
        let (radius, prev) = match self.prev {
            Some(p) => (self.robot.a_max_mps2 * self.dt_s, p),
            None => (4.0 * self.robot.v_max_mps, [DVec2::ZERO; NUM_BASES]),
        };
        for p in prev {
            b.extend([radius, -p.x, -p.y]);
        }
        b
    }

    fn cones(&self) -> Vec<SupportedConeT<f64>> {
        let mut cones = vec![SupportedConeT::NonnegativeConeT(
            self.params.max_constraints as usize + SLACKS,
        )];
        cones.extend((0..2 * NUM_BASES).map(|_| SupportedConeT::SecondOrderConeT(3)));
        cones
    }

    /// The program of the module's doc: the commands and the two shared slacks (obstacles',
    /// formation's), `None` if Clarabel does not solve it.
    fn solve(
        &mut self,
        rows: &[Row],
        u_f: &[f64; N_U],
    ) -> Option<([DVec2; NUM_BASES], [f64; SLACKS])> {
        let a = self.matrix(rows);
        let b = self.rhs(rows);
        let mut q: Vec<f64> = u_f.iter().map(|v| -v).collect();
        q.extend([INFEASIBILITY_WEIGHT, FORMATION_INFEASIBILITY_WEIGHT]);
        let solver = match &mut self.qp {
            Some(s) => {
                s.update_A(&a.nzval).ok()?;
                s.update_b(&b).ok()?;
                s.update_q(&q).ok()?;
                s
            }
            None => {
                let p = CscMatrix::new_from_triplets(
                    N_U + SLACKS,
                    N_U + SLACKS,
                    (0..N_U).collect(),
                    (0..N_U).collect(),
                    vec![1.0; N_U],
                );
                let s = DefaultSolver::new(&p, &q, &a, &b, &self.cones(), Self::settings()).ok()?;
                self.qp.insert(s)
            }
        };
        solver.solve();
        let u = solved(solver)?;
        let x = &solver.solution.x;
        Some((u, [x[N_U].max(0.0), x[N_U + 1].max(0.0)]))
    }
}

fn solved(solver: &DefaultSolver<f64>) -> Option<[DVec2; NUM_BASES]> {
    if !matches!(
        solver.solution.status,
        SolverStatus::Solved | SolverStatus::AlmostSolved
    ) {
        return None;
    }
    let x = &solver.solution.x;
    if x.iter().take(N_U).any(|v| !v.is_finite()) {
        return None;
    }
    Some(std::array::from_fn(|i| DVec2::new(x[2 * i], x[2 * i + 1])))
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdpr_proto::Params;
    use cdpr_proto::frames::nominal_bases;

    const Z0: f64 = 0.262_897;

    fn shield() -> Shield {
        let p = Params::default();
        Shield::new(&p.shield, &p.robot, p.sim.control_period_s)
    }

    fn cylinder(x: f64, y: f64, h: f64) -> ObstacleState {
        ObstacleState {
            id: 0,
            p: DVec3::new(x, y, 0.0),
            diameter_m: 0.3,
            height_m: h,
        }
    }

    fn small(x: f64, y: f64, d: f64, h: f64) -> ObstacleState {
        ObstacleState {
            diameter_m: d,
            ..cylinder(x, y, h)
        }
    }

    fn still(o: ObstacleState) -> MovingObstacle {
        MovingObstacle {
            obstacle: o,
            v: DVec2::ZERO,
        }
    }

    #[test]
    fn nothing_near_leaves_the_command_untouched() {
        let mut s = shield();
        let bases = nominal_bases(DVec2::ZERO, 0.29);
        let mp = DVec3::new(0.0, 0.0, Z0);
        let v = [DVec2::new(0.2, 0.0); 4];
        let out = s.filter(&bases, mp, &[], &v);
        assert_eq!(out.status, ShieldStatus::Pass);
        assert_eq!(out.commands, v);
        let far = [still(cylinder(3.0, 0.0, 0.5))];
        let out = s.filter(&bases, mp, &far, &v);
        assert_eq!((out.status, out.commands), (ShieldStatus::Pass, v));
        assert_eq!(out.max_correction_mps, 0.0);
    }

    #[test]
    fn a_formation_driven_into_a_standing_obstacle_stops_short_of_the_margin() {
        let mut s = shield();
        let mut bases = nominal_bases(DVec2::ZERO, 0.29);
        // Straight ahead of the MP, its surface 15 cm in front of bases 1 and 4 (their +x faces
        // at 0.355): the fused command drives every base into it at full speed, all the way.
        let o = cylinder(0.355 + 0.15 + 0.15, 0.0, 0.5);
        let obstacles = [still(o)];
        let v = [DVec2::new(0.2, 0.0); 4];
        let margin = Params::default().shield.obstacle_margin_m;
        let (mut acted, mut infeasible) = (0, 0);
        let half = DVec2::new(0.15, 0.10);
        let size = DVec2::new(0.30, 0.20);
        for _ in 0..150 {
            let mp = lowest_point_in_balls(&bases.map(|b| anchor_of(b, 0.9)), 0.7).unwrap();
            let out = s.filter(&bases, mp, &obstacles, &v);
            acted += out.status.acted() as u32;
            infeasible += (out.status == ShieldStatus::Infeasible) as u32;
            for i in 0..4 {
                assert!(out.commands[i].length() <= 0.2 + 1e-12);
                bases[i] += (out.commands[i] * 0.02).extend(0.0);
            }
            for i in 0..4 {
                let (d, _) = rect_disk(bases[i].truncate(), half, o.p.truncate(), 0.15);
                assert!(d >= margin - 5e-3, "base {i}: clearance {d}");
                for j in i + 1..4 {
                    let (g, _) = rect_rect((bases[i] - bases[j]).truncate(), size);
                    assert!(g > 0.0, "bases {i} and {j} touch: {g}");
                }
            }
            let mp = lowest_point_in_balls(&bases.map(|b| anchor_of(b, 0.9)), 0.7).unwrap();
            let (d, _) = point_cylinder(mp, o.p, 0.15, 0.5);
            assert!(d - 0.05 >= margin - 5e-3, "MP clearance {}", d - 0.05);
        }
        assert!(acted > 100, "{acted}");
        // The wedge the fused command drives the front bases into leaves, in a few periods (13
        // of 150 measured), no command that keeps every barrier: those periods still keep every
        // clearance above.
        assert!(infeasible < 20, "{infeasible}");
    }

    #[test]
    fn rows_left_out_of_a_small_program_are_still_kept_by_the_solution() {
        // The smallest program (8 rows) against two obstacles, 32 pairs of bodies at six instants
        // each (192 rows): one standing ahead, one walking in from the side, the fused command at
        // full speed into both.
        let p = Params::default();
        let params = ShieldParams {
            max_constraints: 8,
            ..p.shield.clone()
        };
        let mut s = Shield::new(&params, &p.robot, p.sim.control_period_s);
        let mut bases = nominal_bases(DVec2::ZERO, 0.29);
        let ahead = cylinder(0.355 + 0.15 + 0.12, 0.0, 0.5);
        let mut walker = cylinder(0.1, 0.305 + 0.15 + 0.3, 0.5);
        walker.id = 1;
        let v_w = DVec2::new(0.0, -0.1);
        let v = [DVec2::new(0.2, 0.1); 4];
        let margin = p.shield.obstacle_margin_m;
        let half = DVec2::new(0.15, 0.10);
        for _ in 0..150 {
            let mp = lowest_point_in_balls(&bases.map(|b| anchor_of(b, 0.9)), 0.7).unwrap();
            let moving = [
                still(ahead),
                MovingObstacle {
                    obstacle: walker,
                    v: v_w,
                },
            ];
            let out = s.filter(&bases, mp, &moving, &v);
            assert!(out.constraints <= 8);
            for i in 0..4 {
                bases[i] += (out.commands[i] * 0.02).extend(0.0);
            }
            walker.p += (v_w * 0.02).extend(0.0);
            for o in [ahead, walker] {
                for b in &bases {
                    let (d, _) = rect_disk(b.truncate(), half, o.p.truncate(), 0.15);
                    assert!(d >= margin - 5e-3, "{o:?}: clearance {d}");
                }
            }
        }
    }

    #[test]
    fn an_obstacle_walking_into_a_base_at_rest_pushes_the_formation_away() {
        let mut s = shield();
        let mut bases = nominal_bases(DVec2::ZERO, 0.29);
        let mut mp = DVec3::new(0.0, 0.0, Z0);
        let v_o = DVec2::new(0.0, -0.15);
        let mut o = cylinder(0.0, 1.0, 0.5);
        let mut min_gap = f64::INFINITY;
        for _ in 0..250 {
            let out = s.filter(
                &bases,
                mp,
                &[MovingObstacle {
                    obstacle: o,
                    v: v_o,
                }],
                &[DVec2::ZERO; 4],
            );
            for i in 0..4 {
                bases[i] += (out.commands[i] * 0.02).extend(0.0);
            }
            let anchors = bases.map(|b| anchor_of(b, 0.9));
            mp = lowest_point_in_balls(&anchors, 0.7).unwrap();
            o.p += (v_o * 0.02).extend(0.0);
            for b in &bases {
                let (d, _) = rect_disk(b.truncate(), DVec2::new(0.15, 0.1), o.p.truncate(), 0.15);
                min_gap = min_gap.min(d);
            }
            let (d, _) = point_cylinder(mp, o.p, 0.15, 0.5);
            min_gap = min_gap.min(d - 0.05);
        }
        assert!(min_gap > 0.0, "touched: {min_gap}");
        // It went right through where the formation stood: the formation made way.
        assert!(o.p.y < 0.3, "{o:?}");
    }

    #[test]
    fn an_obstacle_faster_than_the_bases_gives_the_best_clearance_and_never_nothing() {
        let mut s = shield();
        let bases = nominal_bases(DVec2::ZERO, 0.29);
        let mp = DVec3::new(0.0, 0.0, Z0);
        // 1 m/s head-on, 0.1 m from the boxes' +y faces (0.305): no command within the limits
        // avoids it.
        let o = MovingObstacle {
            obstacle: cylinder(0.0, 0.305 + 0.15 + 0.1, 0.5),
            v: DVec2::new(0.0, -1.0),
        };
        let fused = [DVec2::new(0.0, 0.1); 4];
        // The bases were already moving at the fused command.
        s.filter(&bases, mp, &[], &fused);
        let out = s.filter(&bases, mp, &[o], &fused);
        assert_eq!(out.status, ShieldStatus::Infeasible);
        // Within the limits, and better than going on or braking.
        for c in out.commands {
            assert!(c.is_finite() && c.length() <= 0.2 + 1e-12);
            assert!((c - fused[0]).length() <= 0.02 + 1e-6, "{c}");
        }
        let slack = |u: &[DVec2; 4]| s.worst_slack(&bases, mp, &[o], u);
        let best = slack(&out.commands);
        assert!(best > slack(&fused) + 1e-3, "{best} vs {}", slack(&fused));
        assert!(best > slack(&[DVec2::new(0.0, 0.08); 4]), "{best}");
    }

    #[test]
    fn a_low_obstacle_under_the_mp_is_allowed_and_a_high_one_is_not() {
        let mut s = shield();
        let bases = nominal_bases(DVec2::ZERO, 0.29);
        let mp = DVec3::new(0.0, 0.0, Z0);
        let v = [DVec2::ZERO; 4];
        // A low obstacle right under the MP, between the bases (top 0.12 m, the MP's bottom at
        // 0.213 m): clearance in 3-D, nothing to do.
        let low = [still(small(0.0, 0.0, 0.10, 0.12))];
        assert_eq!(s.filter(&bases, mp, &low, &v).status, ShieldStatus::Pass);
        // The same footprint as high as the MP: the MP and the cables are in it, the shield
        // moves the formation.
        let high = [still(small(0.0, 0.0, 0.10, 0.5))];
        let out = s.filter(&bases, mp, &high, &v);
        assert!(out.status.acted(), "{out:?}");
        assert!(out.max_correction_mps > 0.01, "{out:?}");
    }
}
