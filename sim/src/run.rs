//! Running a scenario in process and summarising what happened.
//!
//! [`Recorder`] watches a run period by period (collisions, clearances, tracking, slack cables,
//! speeds) and turns it into a [`Summary`], the JSON that every run mode writes. The closed loop
//! itself is [`run_scenario`]: sim, motion capture and any controller given as a closure.

use std::collections::BTreeMap;

use cdpr_proto::msg::StateSnapshot;
use cdpr_proto::path::Polyline;
use cdpr_proto::scenario::Scenario;
use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

use crate::NUM_BASES;
use crate::collision::{CollisionKind, CollisionReport};
use crate::mocap::Mocap;
use crate::world::{SimError, StepReport, World};

/// The MP counts as arrived when it ends within this horizontal distance of the last waypoint, m.
pub const GOAL_TOLERANCE_M: f64 = 0.05;

/// What a run did, as written to `--summary`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// How the processes ran (`in-process`, later `distributed`).
    pub mode: String,
    /// Which controller moved the bases.
    pub controller: String,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Control periods simulated.
    pub periods: u64,
    /// Control periods with a contact, per kind.
    pub collisions: BTreeMap<String, u64>,
    /// Smallest clearance over the run, per kind, m (`null` if the kind had no pair).
    pub min_clearance_m: BTreeMap<String, Option<f64>>,
    /// RMS horizontal distance of the MP to the target path, m.
    pub tracking_rms_m: f64,
    /// Largest horizontal distance of the MP to the target path, m.
    pub max_cross_track_m: f64,
    /// Horizontal distance of the MP to the last waypoint at the end, m.
    pub final_error_m: f64,
    /// `final_error_m` below [`GOAL_TOLERANCE_M`].
    pub reached_goal: bool,
    /// When the MP first came within [`GOAL_TOLERANCE_M`] of the last waypoint, s (`null`:
    /// never).
    #[serde(default)]
    pub time_to_goal_s: Option<f64>,
    /// Largest applied base speed, m/s.
    pub max_base_speed_mps: f64,
    /// Whether the MP's horizontal track crossed an obstacle's footprint.
    pub mp_passed_over_obstacle: bool,
    /// Control periods in which at least one cable was slack.
    pub slack_cable_periods: u64,
    /// Largest stretch of any cable over the run, m (the model keeps it near zero).
    pub max_cable_stretch_m: f64,
    /// Lowest MP height over the run, m.
    pub min_mp_height_m: f64,
    /// Control periods in which the tracking controller found no feasible step.
    pub ttc_infeasible_periods: u64,
    /// Control periods in which the safety shield changed the command.
    #[serde(default)]
    pub shield_active_periods: u64,
    /// Control periods in which no command satisfied every barrier of the shield.
    #[serde(default)]
    pub shield_infeasible_periods: u64,
    /// Largest correction of one base's command by the shield, m/s.
    #[serde(default)]
    pub shield_max_correction_mps: f64,
    /// Mean over the periods the shield acted of its largest per-base correction, m/s.
    #[serde(default)]
    pub shield_mean_correction_mps: f64,
    /// Control periods in which the stall recovery's fallback drove in place of the avoidance
    /// controller.
    #[serde(default)]
    pub recovery_periods: u64,
    /// Of those, the control periods in which the escape planner drove in place of the fused
    /// command.
    #[serde(default)]
    pub escape_periods: u64,
}

/// What the safety shield did in one period, as the recorder counts it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ShieldReport {
    /// It changed the command.
    pub acted: bool,
    /// No command satisfied every barrier.
    pub infeasible: bool,
    /// Largest per-base correction, m/s.
    pub correction_mps: f64,
}

impl Summary {
    /// Total contact periods over all kinds.
    pub fn total_collisions(&self) -> u64 {
        self.collisions.values().sum()
    }
}

/// One recorded control period, for plots.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TracePoint {
    /// Time, s.
    pub t_s: f64,
    /// True MP position, m.
    pub mp: DVec3,
    /// True base positions, m.
    pub bases: [DVec3; NUM_BASES],
    /// Target `p*_m`, m.
    pub target: DVec3,
}

/// Accumulates a run into a [`Summary`] and, optionally, a trace.
#[derive(Debug, Clone)]
pub struct Recorder {
    path: Polyline,
    contacts: [u64; 5],
    min_clearance: [f64; 5],
    sum_sq_cross: f64,
    max_cross: f64,
    max_speed: f64,
    passed_over: bool,
    slack_periods: u64,
    max_stretch: f64,
    min_height: f64,
    periods: u64,
    at_goal_s: Option<f64>,
    /// Periods in which the tracking controller reported no feasible step.
    pub ttc_infeasible_periods: u64,
    /// Periods in which the stall recovery's fallback drove.
    pub recovery_periods: u64,
    /// Periods in which the escape planner drove.
    pub escape_periods: u64,
    shield_active: u64,
    shield_infeasible: u64,
    shield_max_correction: f64,
    shield_sum_correction: f64,
    trace: Option<Vec<TracePoint>>,
}

impl Recorder {
    /// A recorder for a run along `path`; `keep_trace` stores every period for plotting.
    pub fn new(path: Polyline, keep_trace: bool) -> Self {
        Self {
            path,
            contacts: [0; 5],
            min_clearance: [f64::INFINITY; 5],
            sum_sq_cross: 0.0,
            max_cross: 0.0,
            max_speed: 0.0,
            passed_over: false,
            slack_periods: 0,
            max_stretch: f64::NEG_INFINITY,
            min_height: f64::INFINITY,
            periods: 0,
            at_goal_s: None,
            ttc_infeasible_periods: 0,
            recovery_periods: 0,
            escape_periods: 0,
            shield_active: 0,
            shield_infeasible: 0,
            shield_max_correction: 0.0,
            shield_sum_correction: 0.0,
            trace: keep_trace.then(Vec::new),
        }
    }

    /// Counts what the safety shield did in one period.
    pub fn record_shield(&mut self, r: &ShieldReport) {
        if r.acted {
            self.shield_active += 1;
            self.shield_sum_correction += r.correction_mps;
        }
        self.shield_infeasible += r.infeasible as u64;
        self.shield_max_correction = self.shield_max_correction.max(r.correction_mps);
    }

    /// Records the world after one period, with its collision report and the target it tracked.
    pub fn record(&mut self, world: &World, report: &StepReport, target: DVec3) {
        self.periods += 1;
        let collisions: CollisionReport = report.collisions.unwrap_or_else(|| world.collisions());
        for (k, r) in collisions.kinds.iter().enumerate() {
            self.contacts[k] += r.contact as u64;
            self.min_clearance[k] = self.min_clearance[k].min(r.clearance_m);
        }
        let mp = world.platform().p;
        let (cross, _) = self.path.project_xy(mp.truncate());
        self.sum_sq_cross += cross * cross;
        self.max_cross = self.max_cross.max(cross);
        for b in world.bases() {
            self.max_speed = self.max_speed.max(b.v.length());
        }
        self.passed_over |= world.mp_over_an_obstacle();
        self.slack_periods += report.slack.iter().any(|s| *s) as u64;
        let anchors = world.anchors();
        let l = world.params().robot.cable_length_m;
        for s in world.platform().cable_sag_m(&anchors, l) {
            self.max_stretch = self.max_stretch.max(-s);
        }
        self.min_height = self.min_height.min(mp.z);
        if self.at_goal_s.is_none()
            && (mp.truncate() - self.path.end().truncate()).length() < GOAL_TOLERANCE_M
        {
            self.at_goal_s = Some(world.time_s());
        }
        if let Some(t) = &mut self.trace {
            t.push(TracePoint {
                t_s: world.time_s(),
                mp,
                bases: world.base_positions(),
                target,
            });
        }
    }

    /// The recorded periods, if a trace was kept.
    pub fn trace(&self) -> Option<&[TracePoint]> {
        self.trace.as_deref()
    }

    /// The summary of the run so far.
    pub fn summary(&self, world: &World, scenario: &str, mode: &str, controller: &str) -> Summary {
        let final_error_m = (world.platform().p.truncate() - self.path.end().truncate()).length();
        let n = self.periods.max(1) as f64;
        Summary {
            scenario: scenario.to_string(),
            mode: mode.to_string(),
            controller: controller.to_string(),
            duration_s: world.time_s(),
            periods: self.periods,
            collisions: CollisionKind::ALL
                .iter()
                .map(|k| (k.name().to_string(), self.contacts[*k as usize]))
                .collect(),
            min_clearance_m: CollisionKind::ALL
                .iter()
                .map(|k| {
                    let c = self.min_clearance[*k as usize];
                    (k.name().to_string(), c.is_finite().then_some(c))
                })
                .collect(),
            tracking_rms_m: (self.sum_sq_cross / n).sqrt(),
            max_cross_track_m: self.max_cross,
            final_error_m,
            reached_goal: final_error_m < GOAL_TOLERANCE_M,
            time_to_goal_s: self.at_goal_s,
            max_base_speed_mps: self.max_speed,
            mp_passed_over_obstacle: self.passed_over,
            slack_cable_periods: self.slack_periods,
            max_cable_stretch_m: self.max_stretch.max(0.0),
            min_mp_height_m: self.min_height,
            ttc_infeasible_periods: self.ttc_infeasible_periods,
            shield_active_periods: self.shield_active,
            recovery_periods: self.recovery_periods,
            escape_periods: self.escape_periods,
            shield_infeasible_periods: self.shield_infeasible,
            shield_max_correction_mps: self.shield_max_correction,
            shield_mean_correction_mps: if self.shield_active > 0 {
                self.shield_sum_correction / self.shield_active as f64
            } else {
                0.0
            },
        }
    }
}

/// The simplest controller that moves the CDPR along its trajectory: all four bases get the
/// same velocity, the path's feed-forward plus a proportional pull of the measured MP towards the
/// moving target, so the formation translates rigidly. It knows nothing of obstacles; it is what
/// the sim's own demo runs until the tracking controller lands, and a reference for it.
#[derive(Debug, Clone)]
pub struct FormationFollower {
    path: Polyline,
    speed_mps: f64,
    gain_per_s: f64,
    v_max_mps: f64,
}

impl FormationFollower {
    /// Follows the scenario's trajectory at its speed.
    pub fn new(s: &Scenario) -> Self {
        Self {
            path: s.path(),
            speed_mps: s.trajectory.speed_mps,
            gain_per_s: 1.0,
            v_max_mps: s.params.robot.v_max_mps,
        }
    }

    /// The target `p*_m` at time `t_s`.
    pub fn target(&self, t_s: f64) -> DVec3 {
        self.path.point_at(self.speed_mps * t_s)
    }

    /// This period's control: one command for all four bases.
    pub fn control(&self, measured: &StateSnapshot, t_s: f64) -> Control {
        Control {
            commands: self.command(measured, t_s),
            target: self.target(t_s),
            ttc_infeasible: false,
            shield: ShieldReport::default(),
            recovering: false,
            escaping: false,
        }
    }

    /// One command for all four bases.
    pub fn command(&self, measured: &StateSnapshot, t_s: f64) -> [DVec2; NUM_BASES] {
        let s = self.speed_mps * t_s;
        let ff = if s < self.path.length_m() {
            self.path.tangent_at(s) * self.speed_mps
        } else {
            DVec2::ZERO
        };
        let err = (self.path.point_at(s) - measured.mp).truncate();
        let v = crate::base::clamp_norm(ff + self.gain_per_s * err, self.v_max_mps);
        [v; NUM_BASES]
    }
}

/// Progress reported once per simulated second.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Simulated time, s.
    pub t_s: f64,
    /// Scenario duration, s.
    pub duration_s: f64,
    /// Horizontal distance MP to target, m.
    pub tracking_error_m: f64,
    /// Contact periods so far, all kinds.
    pub collisions: u64,
}

/// What a controller decided in one period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Control {
    /// Velocity command per base, m/s.
    pub commands: [DVec2; NUM_BASES],
    /// The target `p*_m` it tracked, m.
    pub target: DVec3,
    /// Whether its tracking controller found no feasible step.
    pub ttc_infeasible: bool,
    /// What its safety shield did.
    pub shield: ShieldReport,
    /// Whether its stall recovery's fallback drove.
    pub recovering: bool,
    /// Whether its escape planner drove.
    pub escaping: bool,
}

/// Runs a scenario in process: each period the controller sees the motion-capture snapshot and
/// the simulated time, and decides the four base commands.
pub fn run_scenario<C>(
    scenario: &Scenario,
    mut controller: C,
    keep_trace: bool,
    mut progress: impl FnMut(&Progress),
) -> Result<(World, Recorder), SimError>
where
    C: FnMut(&StateSnapshot, f64) -> Control,
{
    let mut world = World::from_scenario(scenario)?;
    let period = scenario.params.sim.control_period_s;
    let mut mocap = Mocap::new(&scenario.mocap, period, scenario.seed);
    let mut rec = Recorder::new(scenario.path(), keep_trace);
    let periods = (scenario.duration_s / period).round() as u64;
    let per_second = (1.0 / period).round().max(1.0) as u64;
    let mut collisions = 0;
    for k in 0..periods {
        let measured = mocap.observe(&world.snapshot());
        let control = controller(&measured, world.time_s());
        let target = control.target;
        let rep = world.step(&control.commands)?;
        collisions += rep.collisions.is_some_and(|c| c.any_contact()) as u64;
        rec.ttc_infeasible_periods += control.ttc_infeasible as u64;
        rec.record_shield(&control.shield);
        rec.recovery_periods += control.recovering as u64;
        rec.escape_periods += control.escaping as u64;
        rec.record(&world, &rep, target);
        if (k + 1) % per_second == 0 || k + 1 == periods {
            progress(&Progress {
                t_s: world.time_s(),
                duration_s: scenario.duration_s,
                tracking_error_m: (world.platform().p - target).truncate().length(),
                collisions,
            });
        }
    }
    Ok((world, rec))
}
