//! What a recording and the live view derive from the messages: the 3-D scene, the frames and
//! the time series ([`crate::topics`]).
//!
//! The scene is in the inertial frame `world` (z up, metres, SPEC section 2): each base a box
//! on the ground, its mast up to the anchor, each cable a line from the anchor to the MP (grey
//! when taut, orange when slack), the MP a sphere, each obstacle a cylinder standing on the
//! ground, the target path a line on the ground and the current target a small sphere.

use cdpr_proto::frames::{NUM_BASES, anchor_of};
use cdpr_proto::msg::{AgentMode, BaseStatus, StateSnapshot, Telemetry};
use cdpr_proto::params::RobotParams;
use cdpr_sim::collision::{CollisionChecker, CollisionKind};
use foxglove::Encode;
use foxglove::messages::{
    Color, CubePrimitive, CylinderPrimitive, FrameTransform, FrameTransforms, LinePrimitive,
    Point3, Pose, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3,
    line_primitive,
};
use glam::{DVec2, DVec3};
use serde_json::json;

use crate::topics;

/// The scene's fixed frame.
pub const WORLD: &str = "world";

/// A cable counts as slack (drawn orange) this far below its length, m.
pub const SLACK_DRAWN_M: f64 = 0.001;

/// The target path is re-sent every this many states, so that a live viewer that joins late
/// sees it (a scene entity lasts until replaced).
const PATH_EVERY: u64 = 50;

/// One derived message: its channel and encoded payload (the channel's schema is
/// [`topics::derived_spec`], built once).
#[derive(Debug, Clone, PartialEq)]
pub struct Derived {
    /// Channel ([`crate::topics`]).
    pub topic: &'static str,
    /// The payload.
    pub data: Vec<u8>,
}

impl Derived {
    /// Its channel's declaration.
    pub fn spec(&self) -> topics::ChannelSpec<'static> {
        topics::derived_spec(self.topic)
    }
}

fn protobuf<T: Encode>(topic: &'static str, msg: &T) -> Derived {
    let mut data = Vec::with_capacity(msg.encoded_len().unwrap_or(1024));
    msg.encode(&mut data)
        .expect("a Vec grows as the encoder needs");
    Derived { topic, data }
}

fn series(topic: &'static str, value: serde_json::Value) -> Derived {
    Derived {
        topic,
        data: value.to_string().into_bytes(),
    }
}

fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn v3(p: DVec3) -> Vector3 {
    Vector3 {
        x: p.x,
        y: p.y,
        z: p.z,
    }
}

fn point(p: DVec3) -> Point3 {
    Point3 {
        x: p.x,
        y: p.y,
        z: p.z,
    }
}

fn pose(p: DVec3) -> Option<Pose> {
    Some(Pose {
        position: Some(v3(p)),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    })
}

fn rgba(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

fn entity(id: &str, ns: u64) -> SceneEntity {
    SceneEntity {
        timestamp: Some(timestamp(ns)),
        frame_id: WORLD.into(),
        id: id.into(),
        ..Default::default()
    }
}

/// Speed of each of four velocities, m/s.
fn speeds(v: &[DVec2; NUM_BASES]) -> [f64; NUM_BASES] {
    v.map(|v| v.length())
}

/// The mode of an agent as a number, for plotting: idle 0, running 1, stopping 2, stopped 3.
pub fn mode_code(mode: AgentMode) -> u8 {
    match mode {
        AgentMode::Idle => 0,
        AgentMode::Running => 1,
        AgentMode::Stopping => 2,
        AgentMode::Stopped => 3,
    }
}

fn mode_name(mode: AgentMode) -> &'static str {
    match mode {
        AgentMode::Idle => "idle",
        AgentMode::Running => "running",
        AgentMode::Stopping => "stopping",
        AgentMode::Stopped => "stopped",
    }
}

/// Derives the scene and the series from the messages of one CDPR.
#[derive(Debug, Clone)]
pub struct SceneDeriver {
    robot: RobotParams,
    path: Vec<DVec3>,
    checker: CollisionChecker,
    target: Option<DVec3>,
    states: u64,
    agents: [Option<BaseStatus>; NUM_BASES],
}

impl SceneDeriver {
    /// A deriver for this robot and target path (waypoints in the plane; empty if unknown).
    pub fn new(robot: &RobotParams, path: &[DVec2]) -> Self {
        Self {
            robot: robot.clone(),
            path: path.iter().map(|p| p.extend(0.0)).collect(),
            // Clearances are exact within 1 m, a lower bound beyond (the simulator's setting).
            checker: CollisionChecker::new(robot, 1.0),
            target: None,
            states: 0,
            agents: Default::default(),
        }
    }

    /// The scene, the frames and the clearances of a state received at `ns`.
    pub fn on_state(&mut self, s: &StateSnapshot, ns: u64) -> Vec<Derived> {
        let r = &self.robot;
        let mut entities = Vec::new();
        let mut bases = entity("bases", ns);
        for b in &s.bases {
            bases.cubes.push(CubePrimitive {
                pose: pose(*b + DVec3::Z * (0.5 * r.base_height_m)),
                size: Some(Vector3 {
                    x: r.base_length_m,
                    y: r.base_width_m,
                    z: r.base_height_m,
                }),
                color: rgba(0.2, 0.4, 0.8, 1.0),
            });
            let top = *b + DVec3::Z * r.base_height_m;
            bases.lines.push(LinePrimitive {
                r#type: line_primitive::Type::LineList as i32,
                pose: pose(DVec3::ZERO),
                thickness: 2.0 * r.bar_radius_m,
                points: vec![point(top), point(anchor_of(*b, r.anchor_height_m))],
                color: rgba(0.3, 0.3, 0.3, 1.0),
                ..Default::default()
            });
        }
        entities.push(bases);
        let mut cables = entity("cables", ns);
        let mut slack = [0.0; NUM_BASES];
        for (i, b) in s.bases.iter().enumerate() {
            let anchor = anchor_of(*b, r.anchor_height_m);
            slack[i] = r.cable_length_m - anchor.distance(s.mp);
            let color = if slack[i] > SLACK_DRAWN_M {
                rgba(1.0, 0.55, 0.0, 1.0)
            } else {
                rgba(0.1, 0.1, 0.1, 1.0)
            };
            cables.lines.push(LinePrimitive {
                r#type: line_primitive::Type::LineList as i32,
                pose: pose(DVec3::ZERO),
                thickness: 0.01,
                points: vec![point(anchor), point(s.mp)],
                color,
                ..Default::default()
            });
        }
        entities.push(cables);
        let mut mp = entity("mp", ns);
        let d = 2.0 * r.mp_radius_m;
        mp.spheres.push(SpherePrimitive {
            pose: pose(s.mp),
            size: Some(Vector3 { x: d, y: d, z: d }),
            color: rgba(0.85, 0.1, 0.1, 1.0),
        });
        entities.push(mp);
        let mut obstacles = entity("obstacles", ns);
        for o in &s.obstacles {
            obstacles.cylinders.push(CylinderPrimitive {
                pose: pose(o.p + DVec3::Z * (0.5 * o.height_m)),
                size: Some(Vector3 {
                    x: o.diameter_m,
                    y: o.diameter_m,
                    z: o.height_m,
                }),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: rgba(0.5, 0.5, 0.5, 0.8),
            });
        }
        entities.push(obstacles);
        if let Some(t) = self.target {
            let mut target = entity("target", ns);
            target.spheres.push(SpherePrimitive {
                pose: pose(t),
                size: Some(Vector3 {
                    x: 0.04,
                    y: 0.04,
                    z: 0.04,
                }),
                color: rgba(0.1, 0.7, 0.2, 1.0),
            });
            entities.push(target);
        }
        if self.states % PATH_EVERY == 0 && self.path.len() >= 2 {
            let mut path = entity("path", ns);
            path.lines.push(LinePrimitive {
                r#type: line_primitive::Type::LineStrip as i32,
                pose: pose(DVec3::ZERO),
                thickness: 0.01,
                points: self.path.iter().map(|p| point(*p)).collect(),
                color: rgba(0.1, 0.7, 0.2, 0.8),
                ..Default::default()
            });
            entities.push(path);
        }
        self.states += 1;
        let scene = SceneUpdate {
            deletions: vec![],
            entities,
        };
        let mut frames = vec![FrameTransform {
            timestamp: Some(timestamp(ns)),
            parent_frame_id: WORLD.into(),
            child_frame_id: "mp".into(),
            translation: Some(v3(s.mp)),
            rotation: pose(DVec3::ZERO).and_then(|p| p.orientation),
        }];
        for (i, b) in s.bases.iter().enumerate() {
            frames.push(FrameTransform {
                timestamp: Some(timestamp(ns)),
                parent_frame_id: WORLD.into(),
                child_frame_id: format!("base_{}", i + 1),
                translation: Some(v3(*b)),
                rotation: pose(DVec3::ZERO).and_then(|p| p.orientation),
            });
        }
        let report = self.checker.check(&s.bases, s.mp, &s.obstacles);
        let clearance = |k: CollisionKind| {
            let c = report.get(k).clearance_m;
            c.is_finite().then_some(c)
        };
        let min_cable = s
            .bases
            .iter()
            .map(|b| anchor_of(*b, r.anchor_height_m).distance(s.mp))
            .fold(f64::INFINITY, f64::min);
        vec![
            protobuf(topics::SCENE, &scene),
            protobuf(topics::TRANSFORMS, &FrameTransforms { transforms: frames }),
            series(
                topics::CLEARANCE,
                json!({
                    "t_s": s.t_s,
                    "mp_obstacle": clearance(CollisionKind::MpObstacle),
                    "mb_obstacle": clearance(CollisionKind::MbObstacle),
                    "mb_mb": clearance(CollisionKind::MbMb),
                    "mp_mb": clearance(CollisionKind::MpMb),
                    "cable_obstacle": clearance(CollisionKind::CableObstacle),
                    "min_cable_distance_m": min_cable,
                    "cable_slack_m": slack,
                }),
            ),
        ]
    }

    /// The control series of a telemetry message; remembers its target for the scene.
    pub fn on_telemetry(&mut self, t: &Telemetry) -> Vec<Derived> {
        self.target = Some(t.target);
        let fused: [DVec2; NUM_BASES] =
            std::array::from_fn(|i| t.commands_mps[i] - t.shield_correction_mps[i]);
        vec![series(
            topics::CONTROL,
            json!({
                "t_s": t.t_s,
                "alpha": t.alpha,
                "ttc_speed_mps": speeds(&t.v_ttc_mps),
                "avoidance_speed_mps": speeds(&t.v_oac_mps),
                "fused_speed_mps": speeds(&fused),
                "command_speed_mps": speeds(&t.commands_mps),
                "shield_correction_mps": speeds(&t.shield_correction_mps),
                "cycle_us": t.cycle_us,
                "ttc_status": t.ttc_status,
                "shield": t.shield,
            }),
        )]
    }

    /// The agents' series after a status message of one of them.
    pub fn on_status(&mut self, st: &BaseStatus) -> Vec<Derived> {
        let i = st.base_id as usize - 1;
        if i >= NUM_BASES {
            return vec![];
        }
        self.agents[i] = Some(st.clone());
        let code = self
            .agents
            .each_ref()
            .map(|a| a.as_ref().map(|a| mode_code(a.mode)));
        let applied = self
            .agents
            .each_ref()
            .map(|a| a.as_ref().map(|a| a.applied_v_mps.length()));
        let name = |k: usize| self.agents[k].as_ref().map(|a| mode_name(a.mode));
        vec![series(
            topics::AGENTS,
            json!({
                "t_s": st.t_s,
                "mode_code": code,
                "applied_speed_mps": applied,
                "base_1": name(0),
                "base_2": name(1),
                "base_3": name(2),
                "base_4": name(3),
            }),
        )]
    }
}
