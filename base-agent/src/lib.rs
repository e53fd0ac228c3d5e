//! The onboard agent of one mobile base, as pure logic: no Zenoh, no tokio, no clock of its own.
//! The binary (`cdpr-base-agent`) feeds it messages and time; tests drive it directly.
//!
//! It is the last line of defence: it applies a command only if it is well formed, for this base,
//! newer than the last one applied, not past its validity, finite and within the speed limit; it
//! follows the command with the acceleration limit; and it decelerates to a stop on its own when
//! its command stream lapses, when the shared state goes stale, or when the coordinator or any
//! other base disappears. The cables couple the bases mechanically, so one base must never keep
//! moving while another has stopped: every agent applies the same rules to the same events and
//! they all stop together.
//!
//! Every stop, its own or on a zero command, brakes to rest at the moment the formation's
//! fastest base does (the speed each command carries; [`cdpr_proto::brake`]): each base
//! decelerates in proportion to its speed, at most `stop_decel_mps2`, and the four come to rest
//! together.
//!
//! Lifecycle: `Idle` (no command yet, at rest) -> `Running` -> `Stopping` (braking, as above) ->
//! `Stopped` (at rest); from `Stopped` it resumes only once every peer is back,
//! the state is fresh and a new, valid command arrives. Nothing is stored for a resume: a
//! restarted or healed peer rejoins and the run goes on from where the bases stand; a
//! coordinator whose token comes back starts a new command sequence.

pub mod hardware;
#[cfg(feature = "node")]
pub mod node;

use std::collections::BTreeSet;

use cdpr_proto::brake::SharedBrake;
use cdpr_proto::frames::clamp_norm;
use cdpr_proto::keys::Role;
use cdpr_proto::msg::{
    AgentMode, BaseCommand, BaseStatus, Message, MessageError, RejectCounts, SCHEMA_VERSION,
};
use glam::DVec2;
use serde::{Deserialize, Serialize};

/// Limits and time-outs of one agent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// Maximum planar speed (norm), m/s.
    pub v_max_mps: f64,
    /// Maximum acceleration while following commands (norm), m/s^2.
    pub a_max_mps2: f64,
    /// Deceleration when stopping on its own, m/s^2 (at most the base's braking ability).
    pub stop_decel_mps2: f64,
    /// The command stream has lapsed when no valid command arrived for this long, s.
    pub command_timeout_s: f64,
    /// The shared state is stale when no newer snapshot was seen for this long, s: either
    /// directly ([`AgentCore::on_state`]) or through the commands, each of which names the
    /// snapshot it was computed from (`state_seq`).
    pub state_timeout_s: f64,
    /// A command stamped more than this after the agent's time of arrival is refused: the
    /// agent's clock is behind the coordinator's, and by its own clock it would still apply a
    /// command past its validity (lab clocks agree to well under a millisecond with PTP or
    /// chrony), s.
    pub max_clock_lead_s: f64,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            v_max_mps: 0.20,
            a_max_mps2: 1.0,
            stop_decel_mps2: 1.0,
            command_timeout_s: 0.10,
            state_timeout_s: 0.10,
            max_clock_lead_s: 0.005,
        }
    }
}

impl AgentConfig {
    /// Longest time from a loss to zero velocity: detection (the larger time-out; liveliness
    /// losses are reported by the network within its lease) plus braking from full speed.
    pub fn worst_stop_time_s(&self) -> f64 {
        self.command_timeout_s.max(self.state_timeout_s) + self.v_max_mps / self.stop_decel_mps2
    }
}

/// Why a command was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejection {
    /// The payload did not decode, or had another schema.
    #[error("malformed command: {0}")]
    Malformed(MessageError),
    /// Non-finite or out of range, or for another base.
    #[error("invalid command: {0}")]
    Invalid(String),
    /// Past its validity when it arrived.
    #[error("stale command {seq}: valid until {valid_until_s:.3} s, now {now_s:.3} s")]
    Stale {
        /// Its sequence number.
        seq: u64,
        /// Its validity.
        valid_until_s: f64,
        /// The agent's time.
        now_s: f64,
    },
    /// Stamped later than its arrival by the agent's clock: the clocks disagree.
    #[error(
        "command {seq} from the future: made at {stamp_s:.3} s, arrived at {now_s:.3} s by this \
         agent's clock (clock skew)"
    )]
    Future {
        /// Its sequence number.
        seq: u64,
        /// When it was made, by the coordinator's clock.
        stamp_s: f64,
        /// The agent's time.
        now_s: f64,
    },
    /// Not newer than the last applied command (replayed or reordered).
    #[error("out-of-order command {seq} after {last}")]
    OutOfOrder {
        /// Its sequence number.
        seq: u64,
        /// The last applied one.
        last: u64,
    },
}

/// Why the agent is stopping or stopped.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub enum StopReason {
    /// No valid command for longer than the time-out.
    CommandLapsed,
    /// No state snapshot for longer than the time-out.
    StateStale,
    /// A peer's liveliness token disappeared.
    PeerLost(Role),
    /// Asked to shut down.
    Shutdown,
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StopReason::CommandLapsed => write!(f, "command stream lapsed"),
            StopReason::StateStale => write!(f, "shared state stale"),
            StopReason::PeerLost(r) => write!(f, "lost peer {}", r.name()),
            StopReason::Shutdown => write!(f, "shutdown"),
        }
    }
}

/// The agent's state machine.
#[derive(Debug, Clone)]
pub struct AgentCore {
    base_id: u8,
    config: AgentConfig,
    mode: AgentMode,
    last_seq: u64,
    command: Option<BaseCommand>,
    /// Time since the last valid command, and since the state was last seen fresh, s: summed
    /// from the ticks' steps, so that a clock that steps (NTP, a skew) never stretches or cuts a
    /// time-out. `None`: never.
    since_command_s: Option<f64>,
    since_state_s: Option<f64>,
    /// The newest snapshot a command was computed from.
    last_state_seq: u64,
    required_peers: BTreeSet<Role>,
    alive_peers: BTreeSet<Role>,
    applied: DVec2,
    /// The fastest base's speed, from the last command that said it, m/s.
    formation_speed_mps: f64,
    /// The stop in progress (towards a zero velocity), if any.
    brake: SharedBrake,
    rejected: RejectCounts,
    stop_reason: Option<StopReason>,
    shutdown: bool,
    status_seq: u64,
}

impl AgentCore {
    /// An agent for base `base_id` (1..=4) that requires `peers` to be alive to move.
    pub fn new(base_id: u8, config: AgentConfig, peers: impl IntoIterator<Item = Role>) -> Self {
        Self {
            base_id,
            config,
            mode: AgentMode::Idle,
            last_seq: 0,
            command: None,
            since_command_s: None,
            since_state_s: None,
            last_state_seq: 0,
            required_peers: peers
                .into_iter()
                .filter(|r| *r != Role::Base(base_id))
                .collect(),
            alive_peers: BTreeSet::new(),
            applied: DVec2::ZERO,
            formation_speed_mps: 0.0,
            brake: SharedBrake::new(),
            rejected: RejectCounts::default(),
            stop_reason: None,
            shutdown: false,
            status_seq: 0,
        }
    }

    /// A peer this agent needs is missing (its liveliness token is gone or never came).
    pub fn peer_missing(&self) -> bool {
        !self.required_peers.is_subset(&self.alive_peers)
    }

    /// The mode.
    pub fn mode(&self) -> AgentMode {
        self.mode
    }

    /// Why it is stopping or stopped.
    pub fn stop_reason(&self) -> Option<&StopReason> {
        self.stop_reason.as_ref()
    }

    /// The velocity currently applied, m/s.
    pub fn applied(&self) -> DVec2 {
        self.applied
    }

    /// The command currently followed.
    pub fn command(&self) -> Option<&BaseCommand> {
        self.command.as_ref()
    }

    /// Refused commands so far.
    pub fn rejected(&self) -> RejectCounts {
        self.rejected
    }

    /// A command payload arrived at agent time `now_s`.
    pub fn on_command_bytes(&mut self, bytes: &[u8], now_s: f64) -> Result<(), Rejection> {
        match BaseCommand::from_json(bytes) {
            Ok(c) => self.on_command(c, now_s),
            Err(e @ (MessageError::Malformed(_) | MessageError::Schema { .. })) => {
                self.rejected.malformed += 1;
                Err(Rejection::Malformed(e))
            }
            Err(e) => {
                self.rejected.invalid += 1;
                Err(Rejection::Invalid(e.to_string()))
            }
        }
    }

    /// A decoded command arrived at agent time `now_s`.
    pub fn on_command(&mut self, c: BaseCommand, now_s: f64) -> Result<(), Rejection> {
        let invalid = if c.base_id != self.base_id {
            Some(format!(
                "for base {}, this is base {}",
                c.base_id, self.base_id
            ))
        } else {
            c.check()
                .and_then(|_| c.check_speed(self.config.v_max_mps))
                .err()
                .map(|e| e.to_string())
        };
        if let Some(why) = invalid {
            self.rejected.invalid += 1;
            return Err(Rejection::Invalid(why));
        }
        if c.seq <= self.last_seq {
            self.rejected.out_of_order += 1;
            return Err(Rejection::OutOfOrder {
                seq: c.seq,
                last: self.last_seq,
            });
        }
        if now_s < c.stamp_s - self.config.max_clock_lead_s {
            self.rejected.future += 1;
            return Err(Rejection::Future {
                seq: c.seq,
                stamp_s: c.stamp_s,
                now_s,
            });
        }
        if now_s > c.valid_until_s {
            self.rejected.stale += 1;
            return Err(Rejection::Stale {
                seq: c.seq,
                valid_until_s: c.valid_until_s,
                now_s,
            });
        }
        self.last_seq = c.seq;
        self.command = Some(c);
        self.formation_speed_mps = c.formation_speed_mps;
        self.since_command_s = Some(0.0);
        // A command computed from a newer snapshot shows that the shared state is moving on; a
        // coordinator that keeps commanding from the same snapshot does not.
        if c.state_seq > self.last_state_seq {
            self.last_state_seq = c.state_seq;
            self.since_state_s = Some(0.0);
        }
        Ok(())
    }

    /// A state snapshot arrived (an agent that subscribes to the state itself; without it, the
    /// commands' `state_seq` tells the state's freshness).
    pub fn on_state(&mut self) {
        self.since_state_s = Some(0.0);
    }

    /// A peer's liveliness token appeared (`alive`) or disappeared.
    pub fn on_peer(&mut self, role: Role, alive: bool) {
        if alive {
            // A coordinator that (re)appears starts a new sequence of commands: a restarted one
            // counts from 1 again, and its commands are no replay of the old one's.
            if role == Role::Coordinator && !self.alive_peers.contains(&role) {
                self.last_seq = 0;
            }
            self.alive_peers.insert(role);
        } else {
            self.alive_peers.remove(&role);
        }
    }

    /// Asks the agent to stop for good (SIGINT, SIGTERM).
    pub fn shutdown(&mut self) {
        self.shutdown = true;
    }

    /// What is wrong right now, if anything: the first reason to stop.
    fn fault(&self, now_s: f64) -> Option<StopReason> {
        if self.shutdown {
            return Some(StopReason::Shutdown);
        }
        if let Some(r) = self.required_peers.difference(&self.alive_peers).next() {
            return Some(StopReason::PeerLost(*r));
        }
        // "For this long": a time-out of 100 ms lapses on the fifth 20 ms step (the sum of the
        // steps is rounded, hence the tolerance).
        let stale = |since: Option<f64>, limit: f64| since.is_none_or(|s| s >= limit - 1e-9);
        if stale(self.since_state_s, self.config.state_timeout_s) {
            return Some(StopReason::StateStale);
        }
        if stale(self.since_command_s, self.config.command_timeout_s) {
            return Some(StopReason::CommandLapsed);
        }
        if self.command.is_some_and(|c| now_s > c.valid_until_s) {
            return Some(StopReason::CommandLapsed);
        }
        None
    }

    /// Advances by `dt_s` to agent time `now_s` and returns the velocity to apply.
    pub fn tick(&mut self, now_s: f64, dt_s: f64) -> DVec2 {
        let fault = self.fault(now_s);
        let (target, accel) = match (&fault, self.mode) {
            (None, AgentMode::Idle | AgentMode::Running) => {
                self.mode = AgentMode::Running;
                self.stop_reason = None;
                (
                    self.command.map_or(DVec2::ZERO, |c| c.v_mps),
                    self.config.a_max_mps2,
                )
            }
            // Stopped and healthy again: resume only on a command received after the stop.
            (None, AgentMode::Stopped) if self.command.is_some() => {
                self.mode = AgentMode::Running;
                self.stop_reason = None;
                (
                    self.command.map_or(DVec2::ZERO, |c| c.v_mps),
                    self.config.a_max_mps2,
                )
            }
            (None, _) => (DVec2::ZERO, self.config.stop_decel_mps2),
            (Some(reason), mode) => {
                let never_moved =
                    mode == AgentMode::Idle && self.applied == DVec2::ZERO && self.last_seq == 0;
                if never_moved && *reason == StopReason::Shutdown {
                    // Asked to shut down before it ever moved: at rest already.
                    self.mode = AgentMode::Stopped;
                    self.stop_reason = Some(StopReason::Shutdown);
                } else if never_moved {
                    // Never moved: stay idle, waiting for everything to come up.
                } else if mode != AgentMode::Stopped {
                    self.mode = AgentMode::Stopping;
                    if self.stop_reason.is_none() {
                        self.stop_reason = Some(reason.clone());
                    }
                }
                // A stop forgets the command: resuming needs a fresh one.
                self.command = None;
                (DVec2::ZERO, self.config.stop_decel_mps2)
            }
        };
        // The time-outs run on the ticks' steps (a monotonic clock), not on `now_s`.
        for s in [&mut self.since_command_s, &mut self.since_state_s]
            .into_iter()
            .flatten()
        {
            *s += dt_s;
        }
        let target = clamp_norm(target, self.config.v_max_mps);
        self.applied = if target == DVec2::ZERO {
            // A stop: to rest when the formation's fastest base gets there.
            self.brake
                .step(self.applied, self.formation_speed_mps, accel, dt_s)
        } else {
            self.brake.release();
            self.applied + clamp_norm(target - self.applied, accel * dt_s)
        };
        if self.mode == AgentMode::Stopping && self.applied == DVec2::ZERO {
            self.mode = AgentMode::Stopped;
        }
        self.applied
    }

    /// The status message now.
    pub fn status(&mut self, now_s: f64) -> BaseStatus {
        self.status_seq += 1;
        BaseStatus {
            schema: SCHEMA_VERSION,
            base_id: self.base_id,
            seq: self.status_seq,
            t_s: now_s,
            mode: self.mode,
            applied_v_mps: self.applied,
            last_cmd_seq: self.last_seq,
            rejected: self.rejected,
            stop_reason: self.stop_reason.as_ref().map(|r| r.to_string()),
        }
    }
}

#[cfg(test)]
mod tests;
