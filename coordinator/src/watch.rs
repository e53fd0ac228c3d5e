//! The coordinator's watch over the bases: it holds the formation still (zero commands to every
//! base) while any base is silent or reports that it is not following its commands.
//!
//! The cables couple the bases: one base standing while the others move yanks the MP. An agent
//! that is killed or cut off is noticed by every agent (its liveliness token goes, or its own
//! command stream lapses), but a frozen agent keeps its sockets open, and its token lasts until
//! the link's lease runs out (1 s). Every agent publishes its status each control period; a
//! base whose status has not arrived for `silence_s`, or which says it is stopping or stopped
//! (its command stream lapsed, a command was refused as skewed, a peer was lost), makes the
//! coordinator send zero to all four. They then brake together at the acceleration limit, and
//! the silent base's own motor watchdog stops it on the same time scale.
//!
//! The hold ends by itself: a held agent that is healthy takes the zero commands and reports
//! that it follows again; once every base does, the coordinator runs its cycle from the
//! measured state ([`crate::Coordinator::held`]).

use cdpr_proto::NUM_BASES;
use cdpr_proto::msg::{AgentMode, BaseStatus};

/// A base this long without a status is silent, s: three control periods (a status is due
/// every period; the agents' own command time-out is five). The others then brake from the next
/// state on, about when a frozen base's own drive brakes it (after 80 ms without a command).
pub const DEFAULT_SILENCE_S: f64 = 0.06;

/// What the coordinator knows of each base, from its statuses.
#[derive(Debug, Clone)]
pub struct BaseWatch {
    silence_s: f64,
    /// When the last status of each base arrived (the coordinator's clock), and its mode and
    /// stop reason.
    last: [(f64, AgentMode, Option<String>); NUM_BASES],
}

impl BaseWatch {
    /// A watch started at `now_s`: every base counts as heard at the start.
    pub fn new(silence_s: f64, now_s: f64) -> Self {
        Self {
            silence_s,
            last: std::array::from_fn(|_| (now_s, AgentMode::Idle, None)),
        }
    }

    /// A status arrived at `now_s` (the coordinator's clock: the agent's may be skewed).
    /// Statuses of unknown bases are ignored.
    pub fn on_status(&mut self, status: &BaseStatus, now_s: f64) {
        let Some(i) = (status.base_id as usize).checked_sub(1) else {
            return;
        };
        if let Some(slot) = self.last.get_mut(i) {
            *slot = (now_s, status.mode, status.stop_reason.clone());
        }
    }

    /// Why the formation must be held at `now_s`, or `None` to go on.
    pub fn hold_reason(&self, now_s: f64) -> Option<String> {
        let mut why = Vec::new();
        for (i, (at, mode, reason)) in self.last.iter().enumerate() {
            let silent_s = now_s - at;
            if silent_s > self.silence_s {
                why.push(format!(
                    "base-{} silent for {:.0} ms",
                    i + 1,
                    silent_s * 1e3
                ));
            } else if matches!(mode, AgentMode::Stopping | AgentMode::Stopped) {
                why.push(format!(
                    "base-{} {} ({})",
                    i + 1,
                    if *mode == AgentMode::Stopping {
                        "stopping"
                    } else {
                        "stopped"
                    },
                    reason.as_deref().unwrap_or("no reason given")
                ));
            }
        }
        (!why.is_empty()).then(|| why.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdpr_proto::msg::{RejectCounts, SCHEMA_VERSION};
    use glam::DVec2;

    fn status(id: u8, mode: AgentMode) -> BaseStatus {
        BaseStatus {
            schema: SCHEMA_VERSION,
            base_id: id,
            seq: 1,
            t_s: 0.0,
            mode,
            applied_v_mps: DVec2::ZERO,
            last_cmd_seq: 0,
            rejected: RejectCounts::default(),
            stop_reason: (mode == AgentMode::Stopping).then(|| "command stream lapsed".into()),
        }
    }

    #[test]
    fn holds_while_a_base_is_silent_or_stopping_and_lets_go_when_all_follow() {
        let mut w = BaseWatch::new(0.1, 0.0);
        let all = |w: &mut BaseWatch, t: f64, mode: AgentMode| {
            for id in 1..=4 {
                w.on_status(&status(id, mode), t);
            }
        };
        all(&mut w, 0.02, AgentMode::Idle);
        assert_eq!(
            w.hold_reason(0.05),
            None,
            "idle bases wait for their first command"
        );
        all(&mut w, 0.04, AgentMode::Running);
        for id in [1, 2, 4] {
            w.on_status(&status(id, AgentMode::Running), 0.16);
        }
        assert_eq!(w.hold_reason(0.12), None, "80 ms is not silence yet");
        let why = w.hold_reason(0.16).unwrap();
        assert!(why.contains("base-3 silent for 120 ms"), "{why}");
        w.on_status(&status(3, AgentMode::Stopping), 0.18);
        let why = w.hold_reason(0.18).unwrap();
        assert!(
            why.contains("base-3 stopping (command stream lapsed)"),
            "{why}"
        );
        all(&mut w, 0.2, AgentMode::Running);
        assert_eq!(w.hold_reason(0.2), None);
        w.on_status(&status(9, AgentMode::Stopped), 0.2);
        w.on_status(&status(0, AgentMode::Stopped), 0.2);
        assert_eq!(w.hold_reason(0.2), None, "unknown bases are ignored");
    }
}
