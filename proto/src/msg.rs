//! Messages that cross the network between the sim (or motion capture), the coordinator and the
//! base agents.
//!
//! Each message carries [`SCHEMA_VERSION`]; a receiver refuses another version. Vectors are
//! serialized as JSON arrays `[x, y, z]` (glam's serde form), positions in metres in `F_I`,
//! velocities in m/s, times in seconds on the sender's clock. Base ids on the wire are 1-based
//! (1..=4), as in the paper; arrays are indexed 0..4.

use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

use crate::frames::NUM_BASES;

/// Version of every message schema in this module. Bump it on any incompatible change.
pub const SCHEMA_VERSION: u32 = 1;

/// Why a message was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MessageError {
    /// The payload is not the expected JSON.
    #[error("malformed payload: {0}")]
    Malformed(String),
    /// The payload has another schema version.
    #[error("schema version {got}, expected {expected}")]
    Schema {
        /// Version in the payload.
        got: u32,
        /// Version this build speaks.
        expected: u32,
    },
    /// A number is NaN or infinite.
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    /// A value is outside its allowed range.
    #[error("{field} out of range: {detail}")]
    OutOfRange {
        /// The field.
        field: &'static str,
        /// What was wrong.
        detail: String,
    },
}

/// A message that can check itself after decoding.
pub trait Message: Serialize + for<'de> Deserialize<'de> {
    /// The schema version carried by this message.
    fn schema(&self) -> u32;
    /// Checks that every number is finite and every id in range.
    fn check(&self) -> Result<(), MessageError>;

    /// Serializes to JSON bytes.
    fn to_json(&self) -> Vec<u8> {
        // Serializing plain structs of numbers and strings cannot fail.
        serde_json::to_vec(self).expect("message serialization")
    }

    /// Parses JSON bytes, then checks the schema version and the values.
    fn from_json(bytes: &[u8]) -> Result<Self, MessageError> {
        let msg: Self =
            serde_json::from_slice(bytes).map_err(|e| MessageError::Malformed(e.to_string()))?;
        if msg.schema() != SCHEMA_VERSION {
            return Err(MessageError::Schema {
                got: msg.schema(),
                expected: SCHEMA_VERSION,
            });
        }
        msg.check()?;
        Ok(msg)
    }
}

fn finite3(v: DVec3, what: &'static str) -> Result<(), MessageError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(MessageError::NonFinite(what))
    }
}

/// The header of a [`StateSnapshot`] (the same JSON, decoded without its positions): what a
/// base agent in lockstep reads of each state (the simulator's clock and the snapshot to
/// answer). In real time the agents take the state's freshness from their commands instead.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StateStamp {
    /// [`SCHEMA_VERSION`].
    pub schema: u32,
    /// Sequence number of the snapshot.
    pub seq: u64,
    /// Time of the measurement, s.
    pub t_s: f64,
}

impl Message for StateStamp {
    fn schema(&self) -> u32 {
        self.schema
    }

    fn check(&self) -> Result<(), MessageError> {
        if self.t_s.is_finite() {
            Ok(())
        } else {
            Err(MessageError::NonFinite("t_s"))
        }
    }
}

/// One obstacle as seen by motion capture: a vertical cylinder standing on the ground.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObstacleState {
    /// Stable id of the obstacle (index in the scenario, or given by whoever publishes it).
    pub id: u32,
    /// Centre of the cylinder's bottom face, `p_o`, m, F_I.
    pub p: DVec3,
    /// Diameter `d_o`, m.
    pub diameter_m: f64,
    /// Height `h_o`, m.
    pub height_m: f64,
}

impl ObstacleState {
    /// Radius of the cylinder, m.
    pub fn radius_m(&self) -> f64 {
        0.5 * self.diameter_m
    }

    /// Checks that the position is finite and the size positive.
    pub fn check(&self) -> Result<(), MessageError> {
        finite3(self.p, "obstacle.p")?;
        if !(self.diameter_m.is_finite() && self.diameter_m > 0.0) {
            return Err(MessageError::OutOfRange {
                field: "obstacle.diameter_m",
                detail: format!("{} must be > 0", self.diameter_m),
            });
        }
        if !(self.height_m.is_finite() && self.height_m > 0.0) {
            return Err(MessageError::OutOfRange {
                field: "obstacle.height_m",
                detail: format!("{} must be > 0", self.height_m),
            });
        }
        Ok(())
    }
}

/// What motion capture (or the sim emulating it) sees at one instant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateSnapshot {
    /// [`SCHEMA_VERSION`].
    pub schema: u32,
    /// Sequence number, increasing by one per published snapshot.
    pub seq: u64,
    /// Time of the measurement, s.
    pub t_s: f64,
    /// MP position `p_m`, m, F_I.
    pub mp: DVec3,
    /// Base positions `p_i` (bottom centre, z = 0), m, F_I, indexed by base id - 1.
    pub bases: [DVec3; NUM_BASES],
    /// Obstacles in view.
    pub obstacles: Vec<ObstacleState>,
}

impl Message for StateSnapshot {
    fn schema(&self) -> u32 {
        self.schema
    }

    fn check(&self) -> Result<(), MessageError> {
        if !self.t_s.is_finite() {
            return Err(MessageError::NonFinite("t_s"));
        }
        finite3(self.mp, "mp")?;
        for b in &self.bases {
            finite3(*b, "bases")?;
        }
        self.obstacles.iter().try_for_each(ObstacleState::check)
    }
}

/// The velocity command for one base, made by the coordinator for one control period.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BaseCommand {
    /// [`SCHEMA_VERSION`].
    pub schema: u32,
    /// Base id, 1..=4.
    pub base_id: u8,
    /// Sequence number, strictly increasing per base; a replayed or older number is dropped.
    pub seq: u64,
    /// When the command was made, s (coordinator clock).
    pub stamp_s: f64,
    /// After this time the command must no longer be applied, s (coordinator clock).
    pub valid_until_s: f64,
    /// Commanded planar velocity of the base, m/s, F_I.
    pub v_mps: DVec2,
    /// Sequence number of the state snapshot the command was computed from (for latency
    /// measurement and lockstep).
    pub state_seq: u64,
    /// The coordinator's compute time for this period, us (for latency accounting).
    pub compute_us: f64,
    /// The speed of the fastest of the four bases this period (the largest of the four
    /// commanded speeds, or while the coordinator holds, of the last ones it sent), m/s: an
    /// agent that stops on its own brakes so as to come to rest when that base would
    /// ([`crate::brake`]), and the four stop together. Absent (0): the agent brakes from its own
    /// speed.
    #[serde(default)]
    pub formation_speed_mps: f64,
}

impl BaseCommand {
    /// Checks the command against the base's speed limit (norm), with a small tolerance for
    /// rounding.
    pub fn check_speed(&self, v_max_mps: f64) -> Result<(), MessageError> {
        if self.v_mps.length() > v_max_mps * (1.0 + 1e-9) + 1e-12 {
            return Err(MessageError::OutOfRange {
                field: "v_mps",
                detail: format!("|v| = {} > v_max = {v_max_mps}", self.v_mps.length()),
            });
        }
        Ok(())
    }
}

fn check_base_id(id: u8) -> Result<(), MessageError> {
    if (1..=NUM_BASES as u8).contains(&id) {
        Ok(())
    } else {
        Err(MessageError::OutOfRange {
            field: "base_id",
            detail: format!("{id} not in 1..={NUM_BASES}"),
        })
    }
}

impl Message for BaseCommand {
    fn schema(&self) -> u32 {
        self.schema
    }

    fn check(&self) -> Result<(), MessageError> {
        check_base_id(self.base_id)?;
        if !(self.stamp_s.is_finite() && self.valid_until_s.is_finite()) {
            return Err(MessageError::NonFinite("stamp_s / valid_until_s"));
        }
        if self.valid_until_s < self.stamp_s {
            return Err(MessageError::OutOfRange {
                field: "valid_until_s",
                detail: format!("{} is before stamp_s {}", self.valid_until_s, self.stamp_s),
            });
        }
        if !self.v_mps.is_finite() {
            return Err(MessageError::NonFinite("v_mps"));
        }
        if !self.formation_speed_mps.is_finite() {
            return Err(MessageError::NonFinite("formation_speed_mps"));
        }
        if self.formation_speed_mps < 0.0 {
            return Err(MessageError::OutOfRange {
                field: "formation_speed_mps",
                detail: format!("{} is negative", self.formation_speed_mps),
            });
        }
        Ok(())
    }
}

/// The velocity a base agent sends to its motors in one period; in simulation the sim moves
/// the base with it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AppliedVelocity {
    /// [`SCHEMA_VERSION`].
    pub schema: u32,
    /// Base id, 1..=4.
    pub base_id: u8,
    /// Sequence number of the state snapshot this period answers (lockstep), or of the last one
    /// seen.
    pub state_seq: u64,
    /// Sequence number of the command applied (0: none, the agent is holding or stopping).
    pub cmd_seq: u64,
    /// Sequence number of the state snapshot that command was computed from (0: none).
    pub cmd_state_seq: u64,
    /// Velocity sent to the motors, m/s, F_I.
    pub v_mps: DVec2,
    /// Coordinator compute time of the applied command, us (copied from it).
    pub compute_us: f64,
    /// When the agent applied it, s (its clock; in real time the shared UNIX clock).
    pub t_apply_s: f64,
}

impl Message for AppliedVelocity {
    fn schema(&self) -> u32 {
        self.schema
    }

    fn check(&self) -> Result<(), MessageError> {
        check_base_id(self.base_id)?;
        if !(self.v_mps.is_finite() && self.compute_us.is_finite()) {
            return Err(MessageError::NonFinite("v_mps"));
        }
        Ok(())
    }
}

/// What the coordinator did in one control period (its telemetry key).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Telemetry {
    /// [`SCHEMA_VERSION`].
    pub schema: u32,
    /// Sequence number of the state snapshot answered.
    pub state_seq: u64,
    /// Time of that snapshot, s.
    pub t_s: f64,
    /// Target `p*_m` tracked, m.
    pub target: DVec3,
    /// Fusion weight of the obstacle-avoidance controller.
    pub alpha: f64,
    /// TTC velocities, m/s, per base.
    pub v_ttc_mps: [DVec2; NUM_BASES],
    /// Avoidance velocities, m/s, per base.
    pub v_oac_mps: [DVec2; NUM_BASES],
    /// Commands sent, m/s, per base.
    pub commands_mps: [DVec2; NUM_BASES],
    /// The safety shield's correction (command sent minus the fused command), m/s, per base.
    #[serde(default)]
    pub shield_correction_mps: [DVec2; NUM_BASES],
    /// What the shield did (`off`, `pass`, `corrected`, `infeasible`).
    #[serde(default)]
    pub shield: String,
    /// TTC status (`solved`, `restoring`, `infeasible`).
    pub ttc_status: String,
    /// Why the coordinator holds still, if it does.
    pub holding: Option<String>,
    /// The stall recovery's fallback drove in place of the avoidance controller.
    #[serde(default)]
    pub recovery: bool,
    /// The escape planner drove in place of the fused command (`recovery` is set too).
    #[serde(default)]
    pub escape: bool,
    /// Compute time of the period, us.
    pub cycle_us: f64,
}

impl Message for Telemetry {
    fn schema(&self) -> u32 {
        self.schema
    }

    fn check(&self) -> Result<(), MessageError> {
        Ok(())
    }
}

/// Operating mode of a base agent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AgentMode {
    /// Waiting for the first command and the peers; motors at rest.
    Idle,
    /// Applying commands.
    Running,
    /// Decelerating to a stop because something was lost.
    Stopping,
    /// At rest after a stop; resumes only when everything is back.
    Stopped,
}

/// Counts of the commands a base agent refused, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RejectCounts {
    /// Payload did not decode or had another schema.
    pub malformed: u64,
    /// Non-finite or out-of-range values.
    pub invalid: u64,
    /// Past `valid_until_s` when it arrived.
    pub stale: u64,
    /// Sequence number not above the last applied one.
    pub out_of_order: u64,
    /// Made later than the agent's clock says it arrived: the clocks disagree by more than the
    /// agent allows (`max_clock_lead_s`), so the command's validity cannot be judged.
    #[serde(default)]
    pub future: u64,
}

/// What a base agent reports about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaseStatus {
    /// [`SCHEMA_VERSION`].
    pub schema: u32,
    /// Base id, 1..=4.
    pub base_id: u8,
    /// Sequence number of this status message.
    pub seq: u64,
    /// Agent clock, s.
    pub t_s: f64,
    /// Current mode.
    pub mode: AgentMode,
    /// Velocity sent to the motors, m/s, F_I.
    pub applied_v_mps: DVec2,
    /// Sequence number of the last command applied (0: none yet).
    pub last_cmd_seq: u64,
    /// Refused commands so far.
    pub rejected: RejectCounts,
    /// Why the agent is stopping or stopped, if it is.
    pub stop_reason: Option<String>,
}

impl Message for BaseStatus {
    fn schema(&self) -> u32 {
        self.schema
    }

    fn check(&self) -> Result<(), MessageError> {
        check_base_id(self.base_id)?;
        if !self.t_s.is_finite() {
            return Err(MessageError::NonFinite("t_s"));
        }
        if !self.applied_v_mps.is_finite() {
            return Err(MessageError::NonFinite("applied_v_mps"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command() -> BaseCommand {
        BaseCommand {
            schema: SCHEMA_VERSION,
            base_id: 2,
            seq: 7,
            stamp_s: 1.0,
            valid_until_s: 1.05,
            v_mps: DVec2::new(0.1, -0.05),
            state_seq: 6,
            compute_us: 250.0,
            formation_speed_mps: 0.11,
        }
    }

    #[test]
    fn command_round_trips_through_json() {
        let c = command();
        let bytes = c.to_json();
        let text = std::str::from_utf8(&bytes).unwrap();
        assert!(text.contains("\"v_mps\":[0.1,-0.05]"), "{text}");
        assert_eq!(BaseCommand::from_json(&bytes).unwrap(), c);
    }

    #[test]
    fn a_state_stamp_reads_the_header_of_a_snapshot() {
        let snap = StateSnapshot {
            schema: SCHEMA_VERSION,
            seq: 41,
            t_s: 0.82,
            mp: DVec3::new(0.0, 0.0, 0.26),
            bases: [DVec3::ZERO; NUM_BASES],
            obstacles: vec![],
        };
        let st = StateStamp::from_json(&snap.to_json()).unwrap();
        assert_eq!((st.seq, st.t_s), (41, 0.82));
        let mut old = snap.clone();
        old.schema = SCHEMA_VERSION + 1;
        assert!(StateStamp::from_json(&old.to_json()).is_err());
        assert!(StateStamp::from_json(b"{\"schema\":1,\"seq\":2}").is_err());
        assert!(StateStamp::from_json(b"not json").is_err());
    }

    #[test]
    fn bad_commands_are_refused_with_a_reason() {
        let mut c = command();
        c.schema = 99;
        assert!(matches!(
            BaseCommand::from_json(&c.to_json()),
            Err(MessageError::Schema { got: 99, .. })
        ));
        let mut c = command();
        c.base_id = 5;
        assert!(matches!(
            BaseCommand::from_json(&c.to_json()),
            Err(MessageError::OutOfRange { .. })
        ));
        // NaN does not survive JSON (it becomes null), so a NaN payload is malformed.
        let mut c = command();
        c.v_mps.x = f64::NAN;
        assert!(BaseCommand::from_json(&c.to_json()).is_err());
        assert!(matches!(c.check(), Err(MessageError::NonFinite("v_mps"))));
        assert!(matches!(
            BaseCommand::from_json(b"{\"schema\":1}"),
            Err(MessageError::Malformed(_))
        ));
        assert!(command().check_speed(0.2).is_ok());
        let mut c = command();
        c.v_mps = DVec2::new(0.2, 0.01);
        assert!(c.check_speed(0.2).is_err());
        let mut c = command();
        c.formation_speed_mps = -0.1;
        assert!(matches!(
            BaseCommand::from_json(&c.to_json()),
            Err(MessageError::OutOfRange {
                field: "formation_speed_mps",
                ..
            })
        ));
    }

    /// A sender that does not know `formation_speed_mps` (older, or a hand-written client) is
    /// still understood: the agent then brakes from its own speed.
    #[test]
    fn a_command_without_the_formation_speed_decodes_with_none() {
        let text = br#"{"schema":1,"base_id":2,"seq":7,"stamp_s":1.0,"valid_until_s":1.05,
            "v_mps":[0.1,-0.05],"state_seq":6,"compute_us":250.0}"#;
        let c = BaseCommand::from_json(text).unwrap();
        assert_eq!(c.formation_speed_mps, 0.0);
        assert_eq!(c.v_mps, DVec2::new(0.1, -0.05));
    }

    #[test]
    fn snapshot_round_trips_and_checks_obstacles() {
        let s = StateSnapshot {
            schema: SCHEMA_VERSION,
            seq: 3,
            t_s: 0.06,
            mp: DVec3::new(0.0, 0.0, 0.263),
            bases: [DVec3::ZERO; NUM_BASES],
            obstacles: vec![ObstacleState {
                id: 0,
                p: DVec3::new(1.5, 0.0, 0.0),
                diameter_m: 0.32,
                height_m: 0.33,
            }],
        };
        assert_eq!(StateSnapshot::from_json(&s.to_json()).unwrap(), s);
        let mut bad = s.clone();
        bad.obstacles[0].diameter_m = -1.0;
        assert!(StateSnapshot::from_json(&bad.to_json()).is_err());
    }
}
