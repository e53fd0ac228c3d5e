//! One control period of the coordinator: measured state in, four base commands out.
//!
//! ```text
//! snapshot ─► target (progress + reset + gate) ─► TTC (eq. 15-17) ───────┐
//!          ├► obstacle estimates ─► attention ─► OAC state (28) ─► avoidance ─► fusion (eq. 13-14)
//!          ├► escape planner (a stall among standing obstacles) ─────────────────► │ v*_i
//!          └──────────────────────────────────────────────────────────► shield ─► u_i
//! ```
//!
//! Every obstacle in view gets a constant-velocity Kalman filter (`cdpr_oac::estimate`), by id.
//! The OAC's state shows the obstacle in the way (the one the avoidance target lies beyond on
//! the path ahead) unless another one arrives clearly sooner, by time to contact
//! (`cdpr_oac::attention`), led
//! as the controller asks; the fusion weight is that of the nearest obstacle; the safety shield
//! ([`crate::shield`]) guards the fused command against all of them. With an avoidance
//! controller, the crossing gate ([`crate::gate`]) holds the target before the lane of an
//! obstacle moving across the path, or sends it beyond, before either controller sees it.
//! Where the formation makes no progress among obstacles that stand, the escape planner
//! ([`crate::escape`]) replaces the fused command with a way round all of them at once.

use std::time::Instant;

use cdpr_oac::attention::Attention;
use cdpr_oac::estimate::ObstacleTracker;
use cdpr_oac::lead::lead_by;
use cdpr_oac::over::OverChoice;
use cdpr_oac::{ACTION_DIM, build_state};
use cdpr_proto::frames::{clamp_norm, to_mp_frame};
use cdpr_proto::msg::{SCHEMA_VERSION, StateSnapshot, Telemetry};
use cdpr_proto::scenario::Scenario;
use cdpr_proto::{NUM_BASES, Params};
use glam::DVec2;

use crate::avoidance::{AvoidanceController, to_action};
use crate::escape::{Escape, EscapeInput, EscapeStep};
use crate::fusion;
use crate::gate::{CrossingGate, GateDecision};
use crate::recovery::Headway;
use crate::shield::{MovingObstacle, Shield, ShieldOutput};
use crate::sidestep::{Sidestep, SidestepConfig};
use crate::target::{Target, TargetConfig, TargetTracker};
use crate::ttc::{Ttc, TtcConfig, TtcOutput, TtcStatus};

/// Above this fusion weight the TTC's reference is re-seeded from the measured bases each period.
pub const REFERENCE_FOLLOWS_ABOVE_ALPHA: f64 = 0.5;

/// What one period produced, for commands and telemetry.
#[derive(Debug, Clone, Copy)]
pub struct CycleOutput {
    /// The velocity command per base that goes out, m/s: the fused command through the shield.
    pub commands: [DVec2; NUM_BASES],
    /// The fused, saturated command of eq. 13 before the shield, m/s.
    pub fused: [DVec2; NUM_BASES],
    /// What the shield did (status `off` when it is switched off).
    pub shield: ShieldOutput,
    /// Index in the snapshot's obstacles of the one the OAC's state showed.
    pub attended: Option<usize>,
    /// The target tracked this period.
    pub target: Target,
    /// Fusion weight of the OAC (0 without an avoidance controller or an obstacle).
    pub alpha: f64,
    /// TTC output (eq. 17) and its status.
    pub ttc: TtcOutput,
    /// Avoidance controller output, m/s (zero without one).
    pub v_oac: [DVec2; NUM_BASES],
    /// A fallback drove in place of the avoidance controller: the stall recovery's
    /// ([`crate::recovery`]) or the escape planner ([`crate::escape`]).
    pub recovering: bool,
    /// The escape planner drove in place of the fused command ([`crate::escape`]).
    pub escaping: bool,
    /// Wall time of the whole period (target, TTC, OAC, fusion), us.
    pub cycle_us: f64,
}

impl CycleOutput {
    /// The telemetry message of this period, answering `snap`.
    pub fn telemetry(&self, snap: &StateSnapshot) -> Telemetry {
        Telemetry {
            schema: SCHEMA_VERSION,
            state_seq: snap.seq,
            t_s: snap.t_s,
            target: self.target.p,
            alpha: self.alpha,
            v_ttc_mps: self.ttc.v_mps,
            v_oac_mps: self.v_oac,
            commands_mps: self.commands,
            shield_correction_mps: std::array::from_fn(|i| self.commands[i] - self.fused[i]),
            shield: self.shield.status.name().to_string(),
            ttc_status: format!("{:?}", self.ttc.status).to_lowercase(),
            holding: None,
            recovery: self.recovering,
            escape: self.escaping,
            cycle_us: self.cycle_us,
        }
    }
}

/// The coordinator's control logic, free of any networking.
pub struct Coordinator {
    params: Params,
    ttc: Ttc,
    target: TargetTracker,
    avoidance: Option<Box<dyn AvoidanceController>>,
    prev_action: [f64; ACTION_DIM],
    /// Every obstacle's motion estimate, by id: for the lead, the attention and the shield.
    tracker: ObstacleTracker,
    /// Which obstacle the OAC's state shows, with hysteresis.
    attention: Attention,
    /// The lead the avoidance controller asks for, s.
    lead_s: f64,
    /// The safety shield (`None`: switched off).
    shield: Option<Shield>,
    /// The commands that went out last period (the formation's velocity), m/s.
    prev_commands: [DVec2; NUM_BASES],
    /// A base the shield holds still against its command steps aside (`crate::sidestep`).
    sidestep: Sidestep,
    /// The choice of passing over, for an avoidance controller trained with it.
    over: Option<OverChoice>,
    /// The target was seeded from the first measured state.
    seeded: bool,
    /// When to cross the lane of an obstacle moving across the path (`None`: off).
    gate: Option<CrossingGate>,
    /// The way out for a formation no avoidance controller gets past.
    escape: Escape,
}

impl Coordinator {
    /// The coordinator for a scenario: its parameters and trajectory, with any avoidance
    /// controller (`None`: the TTC alone).
    pub fn for_scenario_with(
        scenario: &Scenario,
        avoidance: Option<Box<dyn AvoidanceController>>,
    ) -> Self {
        let p = &scenario.params;
        let ttc = Ttc::new(&p.ttc, &p.robot, TtcConfig::default());
        // Only a run with an avoidance controller catches up on its schedule: the TTC alone
        // has no target reset, no gate and no detour to be held up by.
        let schedule = &p.schedule;
        let (catch_up_mps, max_lag_m) = if avoidance.is_some() {
            (schedule.catch_up_mps, schedule.max_lag_m)
        } else {
            (0.0, f64::INFINITY)
        };
        let target = TargetTracker::new(
            scenario.path(),
            scenario.trajectory.speed_mps,
            TargetConfig {
                catch_up_mps,
                catch_up_clear_m: schedule.clear_m,
                max_lag_m,
                ..TargetConfig::default()
            },
        );
        Coordinator::new(p, ttc, target, avoidance)
    }

    /// A coordinator tracking `target`, with an optional avoidance controller (without one, the
    /// TTC alone drives the bases).
    pub fn new(
        params: &Params,
        ttc: Ttc,
        target: TargetTracker,
        avoidance: Option<Box<dyn AvoidanceController>>,
    ) -> Self {
        let lead_s = avoidance.as_ref().map_or(0.0, |a| a.obstacle_lead_s());
        let lead_s = if lead_s.is_finite() {
            lead_s.max(0.0)
        } else {
            0.0
        };
        let over = avoidance
            .as_ref()
            .and_then(|a| a.over_choice())
            .map(|c| OverChoice::new(c, &params.robot));
        Self {
            params: params.clone(),
            ttc,
            target,
            avoidance,
            prev_action: [0.0; ACTION_DIM],
            tracker: ObstacleTracker::new(&params.estimator),
            attention: Attention::new(),
            lead_s,
            shield: Some(Shield::new(
                &params.shield,
                &params.robot,
                params.sim.control_period_s,
            )),
            prev_commands: [DVec2::ZERO; NUM_BASES],
            sidestep: Sidestep::new(
                SidestepConfig {
                    after_s: params.shield.sidestep_after_s,
                    hold_s: params.shield.sidestep_hold_s,
                    ..SidestepConfig::default()
                },
                params.sim.control_period_s,
            ),
            over,
            seeded: false,
            gate: params
                .gate
                .enabled
                .then(|| CrossingGate::new(params.gate.clone())),
            escape: Escape::new(&params.escape, &params.robot, params.sim.control_period_s),
        }
    }

    /// Switches the safety shield on (the default) or off.
    pub fn with_shield(mut self, on: bool) -> Self {
        self.shield = on.then(|| {
            Shield::new(
                &self.params.shield,
                &self.params.robot,
                self.params.sim.control_period_s,
            )
        });
        self
    }

    /// The node held the formation still this period (zero commands, no cycle: a base lost or
    /// stopped). The next cycle starts from rest, from the measured state, and the target waits
    /// where it was: the run goes on from where the bases stand.
    pub fn held(&mut self) {
        self.prev_commands = [DVec2::ZERO; NUM_BASES];
        self.sidestep.reset();
        self.escape.reset();
        self.prev_action = [0.0; ACTION_DIM];
        if let Some(s) = &mut self.shield {
            s.held();
        }
    }

    /// Whether the safety shield is on.
    pub fn shield_on(&self) -> bool {
        self.shield.is_some()
    }

    /// The obstacles' motion estimates.
    pub fn tracker(&self) -> &ObstacleTracker {
        &self.tracker
    }

    /// Name of the controller combination (`ttc`, or the avoidance controller's name).
    pub fn controller_name(&self) -> &str {
        self.avoidance.as_ref().map_or("ttc", |a| a.name())
    }

    /// The target tracker.
    pub fn target(&self) -> &TargetTracker {
        &self.target
    }

    /// One control period from a measured snapshot.
    pub fn cycle(&mut self, snap: &StateSnapshot) -> CycleOutput {
        let start = Instant::now();
        let dt = self.params.sim.control_period_s;
        // The target reset is part of the OAC (Section III-A): without one, the TTC tracks the
        // nominal target.
        let reset_by: &[_] = if self.avoidance.is_some() {
            &snap.obstacles
        } else {
            &[]
        };
        if !self.seeded {
            // A coordinator that joins a run under way goes on from where the MP stands.
            self.target.seed(snap.mp);
            self.seeded = true;
        }
        let mut target = self.target.advance(dt, snap.mp, reset_by);
        self.tracker.observe(snap.t_s, &snap.obstacles);
        // The crossing gate moves the target of an avoidance controller before or beyond the
        // lane of an obstacle moving across the path.
        let gate = match (&mut self.gate, self.avoidance.is_some()) {
            (Some(g), true) => {
                let d = g.decide(
                    self.target.path(),
                    snap.mp.truncate(),
                    target.s_mp_m,
                    &snap.obstacles,
                    |id| self.tracker.velocity(id),
                );
                if let Some(s) = g.take_crossed() {
                    self.target.jump_to(s);
                }
                d
            }
            _ => GateDecision::Open,
        };
        let gated = match gate {
            GateDecision::Hold { s_m, lateral_m } if target.s_m > s_m || lateral_m != 0.0 => {
                Some((s_m.min(target.s_m), lateral_m))
            }
            GateDecision::Go { s_m, lateral_m } if target.s_m < s_m || lateral_m != 0.0 => Some((
                s_m.max(target.s_m).min(self.target.path().length_m()),
                lateral_m,
            )),
            _ => None,
        };
        if let Some((s, lateral_m)) = gated {
            let path = self.target.path();
            target.s_m = s;
            target.p = path.point_at(s) + (path.tangent_at(s).perp() * lateral_m).extend(0.0);
        }
        let v_formation = self.prev_commands.iter().sum::<DVec2>() / NUM_BASES as f64;
        let targets_beyond = self
            .avoidance
            .as_ref()
            .is_some_and(|a| a.targets_beyond_obstacles());
        // The avoidance target, and the obstacle on the path ahead it lies beyond: that one is
        // shown to the controller unless another arrives clearly first.
        // A gate that holds, or crosses to the side of the path, shows its own target.
        let own_target = match gate {
            GateDecision::Hold { .. } => true,
            GateDecision::Go { lateral_m, .. } => lateral_m != 0.0,
            GateDecision::Open => false,
        };
        let (beyond_p, beyond) = if targets_beyond && !own_target {
            self.target
                .avoidance_target_beyond(&target, &snap.obstacles)
        } else {
            (target.p, None)
        };
        let attended = self.attention.attend_in_the_way(
            snap.mp,
            v_formation,
            &snap.obstacles,
            |id| self.tracker.velocity(id),
            beyond,
        );
        let obstacle = attended.map(|i| &snap.obstacles[i]);
        let oac_target = if targets_beyond {
            // The choice of passing over is made for the obstacle the target lies beyond, on
            // its measured position, and shown in the target's height.
            match (&mut self.over, beyond) {
                (Some(over), Some(i)) => {
                    let o = &snap.obstacles[i];
                    over.observe(snap.t_s, snap.mp, beyond_p, o);
                    over.target_for(beyond_p, o)
                }
                _ => beyond_p,
            }
        } else {
            target.p
        };
        // The avoidance controller sees the obstacle led as it was trained (usually not at all);
        // the fusion weighs the obstacles where they are, the nearest one deciding.
        let led = obstacle.map(|o| lead_by(o, self.tracker.velocity(o.id), self.lead_s));
        let state = build_state(snap, oac_target, &self.prev_action, led.as_ref());
        let alpha = match &self.avoidance {
            Some(_) => snap
                .obstacles
                .iter()
                .map(|o| {
                    fusion::alpha(to_mp_frame(o.p, snap.mp), o.diameter_m, &self.params.fusion)
                })
                .fold(0.0, f64::max),
            None => 0.0,
        };
        // A formation no avoidance controller gets past is driven round all the obstacles near
        // at once, back to the path beyond them.
        let escape = match &self.avoidance {
            Some(_) => {
                let input = EscapeInput {
                    path: self.target.path(),
                    s_mp_m: target.s_mp_m,
                    s_target_m: target.s_nominal_m,
                    mp: snap.mp,
                    bases: &snap.bases,
                    obstacles: &snap.obstacles,
                    obstacle_near: alpha > 0.0,
                    gated: !matches!(gate, GateDecision::Open),
                };
                let tracker = &self.tracker;
                self.escape.step(&input, |id| tracker.velocity(id))
            }
            None => EscapeStep::Idle,
        };
        if let EscapeStep::Done { s_m } = escape {
            // Back on the path beyond the obstacles: the target there, the avoidance controller
            // deciding afresh.
            self.target.jump_to(s_m);
            if let Some(a) = &mut self.avoidance {
                a.reset();
            }
        }
        let escaping = matches!(escape, EscapeStep::Drive(_));
        // While the avoidance controller dominates, or the escape drives, the TTC's reference
        // follows the measured bases instead of pulling them back to where the TTC alone would
        // have them.
        if alpha > REFERENCE_FOLLOWS_ABOVE_ALPHA || escaping {
            self.ttc.reset();
        }
        let ttc = self.ttc.step(target.p, &snap.bases, snap.mp);
        let v_oac = match &mut self.avoidance {
            Some(_) if escaping => [DVec2::ZERO; NUM_BASES],
            Some(oac) => {
                oac.headway(&Headway {
                    s_mp_m: target.s_mp_m,
                    remaining_m: (self.target.path().length_m() - target.s_mp_m).max(0.0),
                    alpha,
                });
                let v = oac.act(&state);
                self.prev_action = to_action(&v);
                v
            }
            None => [DVec2::ZERO; NUM_BASES],
        };
        // An infeasible TTC step holds still: its velocities are zero already.
        debug_assert!(ttc.status != TtcStatus::Infeasible || ttc.v_mps == [DVec2::ZERO; NUM_BASES]);
        let v_max = self.params.robot.v_max_mps;
        let fused = match escape {
            EscapeStep::Drive(v) => v,
            _ => fusion::fuse(alpha, &v_oac, &ttc.v_mps),
        }
        .map(|v| clamp_norm(v, v_max));
        if escaping {
            // The avoidance controller's state shows what the bases were sent.
            self.prev_action = to_action(&fused);
        }
        let shield = match &mut self.shield {
            Some(shield) => {
                let moving = MovingObstacle::all(&snap.obstacles, &self.tracker);
                // A base held still against its command steps aside (the right-hand rule).
                let nominal = self.sidestep.nominal(&fused);
                let out = shield.filter(&snap.bases, snap.mp, &moving, &nominal);
                self.sidestep.observe(&fused, &out.commands);
                out
            }
            None => ShieldOutput::off(fused),
        };
        let commands = shield.commands;
        self.prev_commands = commands;
        CycleOutput {
            commands,
            fused,
            shield,
            attended,
            target,
            alpha,
            ttc,
            v_oac,
            recovering: escaping || self.avoidance.as_ref().is_some_and(|a| a.recovering()),
            escaping,
            cycle_us: start.elapsed().as_secs_f64() * 1e6,
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use cdpr_oac::OacState;
    use cdpr_proto::msg::{ObstacleState, SCHEMA_VERSION};
    use cdpr_proto::scenario::Scenario;
    use glam::DVec3;

    use super::*;

    /// Holds still and records the obstacle (or, with `targets`, the target) of every state it
    /// is given.
    struct Recorder {
        lead_s: f64,
        over: Option<cdpr_oac::over::OverConfig>,
        targets: bool,
        seen: Arc<Mutex<Vec<DVec3>>>,
    }

    impl AvoidanceController for Recorder {
        fn name(&self) -> &str {
            "recorder"
        }
        fn obstacle_lead_s(&self) -> f64 {
            self.lead_s
        }
        fn targets_beyond_obstacles(&self) -> bool {
            self.targets
        }
        fn over_choice(&self) -> Option<cdpr_oac::over::OverConfig> {
            self.over.clone()
        }
        fn act(&mut self, state: &OacState) -> [DVec2; NUM_BASES] {
            let seen = if self.targets {
                state.target()
            } else {
                state.obstacle()
            };
            self.seen.lock().unwrap().push(seen);
            [DVec2::ZERO; NUM_BASES]
        }
    }

    fn straight() -> Scenario {
        Scenario::from_file(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/straight.toml"
        )))
        .unwrap()
    }

    fn snapshot(k: u32, obstacle: ObstacleState) -> StateSnapshot {
        StateSnapshot {
            schema: SCHEMA_VERSION,
            seq: u64::from(k),
            t_s: 0.02 * f64::from(k),
            mp: DVec3::new(0.0, 0.0, 0.263),
            bases: std::array::from_fn(|i| {
                (cdpr_proto::frames::nominal_direction(i) * 0.29).extend(0.0)
            }),
            obstacles: vec![obstacle],
        }
    }

    /// The heights (F_I) of the targets a controller saw over 1 s with a standing obstacle of
    /// height `h` 1 m ahead on the path: the first and the last.
    fn target_heights(h: f64, over: Option<cdpr_oac::over::OverConfig>) -> (f64, f64) {
        let seen = Arc::new(Mutex::new(Vec::new()));
        let recorder = Recorder {
            lead_s: 0.0,
            over,
            targets: true,
            seen: seen.clone(),
        };
        let mut c = Coordinator::for_scenario_with(&straight(), Some(Box::new(recorder)));
        let o = ObstacleState {
            id: 0,
            p: DVec3::new(1.0, 0.0, 0.0),
            diameter_m: 0.32,
            height_m: h,
        };
        for k in 0..=50 {
            c.cycle(&snapshot(k, o));
        }
        let seen = seen.lock().unwrap();
        // F_M: the MP stands at 0.263 m.
        (seen[0].z + 0.263, seen.last().unwrap().z + 0.263)
    }

    #[test]
    fn a_controller_trained_with_the_choice_of_passing_over_sees_the_target_raised_over_a_low_obstacle()
     {
        let over = Some(cdpr_oac::over::OverConfig::default());
        // Level until the obstacle has stood still for 0.5 s, then at the height of the pass:
        // the MP's bottom 10 cm over the top.
        let (first, last) = target_heights(0.33, over.clone());
        assert!((first - 0.263).abs() < 1e-3, "{first}");
        assert!((last - (0.33 + 0.05 + 0.10)).abs() < 1e-9, "{last}");
        // A high obstacle is gone round, and a controller without the choice sees it level.
        let (_, high) = target_heights(0.92, over);
        assert!((high - 0.263).abs() < 1e-3, "{high}");
        let (_, without) = target_heights(0.33, None);
        assert!((without - 0.263).abs() < 1e-3, "{without}");
    }

    /// The obstacle (F_M) the controller saw last and the fusion weight, after 0.6 s of an
    /// obstacle walking at 0.1 m/s along +y, 0.6 m ahead of the MP.
    fn after_a_walk(lead_s: f64) -> (DVec3, f64) {
        let scenario = straight();
        let seen = Arc::new(Mutex::new(Vec::new()));
        let recorder = Recorder {
            lead_s,
            over: None,
            targets: false,
            seen: seen.clone(),
        };
        let mut c = Coordinator::for_scenario_with(&scenario, Some(Box::new(recorder)));
        let mp = DVec3::new(0.0, 0.0, 0.263);
        let bases =
            std::array::from_fn(|i| (cdpr_proto::frames::nominal_direction(i) * 0.29).extend(0.0));
        let mut alpha = 0.0;
        for k in 0..=30u32 {
            let t_s = 0.02 * f64::from(k);
            let snap = StateSnapshot {
                schema: SCHEMA_VERSION,
                seq: u64::from(k),
                t_s,
                mp,
                bases,
                obstacles: vec![ObstacleState {
                    id: 0,
                    p: DVec3::new(0.6, -0.3 + 0.1 * t_s, 0.0),
                    diameter_m: 0.3,
                    height_m: 0.5,
                }],
            };
            alpha = c.cycle(&snap).alpha;
        }
        let last = *seen.lock().unwrap().last().unwrap();
        (last, alpha)
    }

    #[test]
    fn the_avoidance_controller_sees_the_obstacle_led_as_it_asks_and_the_fusion_as_measured() {
        let (measured, alpha) = after_a_walk(0.0);
        assert!(
            (measured - DVec3::new(0.6, -0.24, -0.263)).length() < 1e-9,
            "{measured}"
        );
        let (led, alpha_led) = after_a_walk(0.5);
        // 0.1 m/s for 0.5 s ahead: 5 cm further along its way, nowhere else (the filter has
        // all but converged after 0.6 s).
        assert!(
            (led - measured - DVec3::new(0.0, 0.05, 0.0)).length() < 1e-3,
            "{led}"
        );
        assert_eq!(alpha, alpha_led);
        assert!(alpha > 0.0);
    }
}
