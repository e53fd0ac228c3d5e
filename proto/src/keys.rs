//! Key expressions of the distributed system. Every key lives under a configurable prefix, so
//! several CDPRs (and parallel tests) share one network without seeing each other. The protocol
//! document `docs/PROTOCOL.md` lists each key with its payload, rate, publisher and subscribers.

use crate::frames::NUM_BASES;

/// Default prefix of every key.
pub const DEFAULT_PREFIX: &str = "cdpr/default";

/// The roles of the processes, as they appear in liveliness tokens.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    /// The simulator (or the motion-capture bridge on a real robot).
    Sim,
    /// The coordinator on the lab PC.
    Coordinator,
    /// Base agent `1..=4`.
    Base(u8),
    /// A recorder that must hear a run from its first state: it holds its token once it
    /// hears every process, and a sim started with `--wait-for-recorder` waits for it. No
    /// process needs it otherwise ([`Role::all`] does not list it).
    Recorder,
}

impl Role {
    /// The role's name in key expressions: `sim`, `coordinator`, `base/3`.
    pub fn name(self) -> String {
        match self {
            Role::Sim => "sim".into(),
            Role::Coordinator => "coordinator".into(),
            Role::Base(i) => format!("base/{i}"),
            Role::Recorder => "recorder".into(),
        }
    }

    /// Every process of one CDPR (not the recorder).
    pub fn all() -> Vec<Role> {
        let mut v = vec![Role::Sim, Role::Coordinator];
        v.extend((1..=NUM_BASES as u8).map(Role::Base));
        v
    }

    /// Parses the role part of a liveliness key (`sim`, `coordinator`, `base/3`).
    pub fn parse(s: &str) -> Option<Role> {
        match s {
            "sim" => Some(Role::Sim),
            "coordinator" => Some(Role::Coordinator),
            "recorder" => Some(Role::Recorder),
            _ => {
                let id: u8 = s.strip_prefix("base/")?.parse().ok()?;
                (1..=NUM_BASES as u8)
                    .contains(&id)
                    .then_some(Role::Base(id))
            }
        }
    }
}

/// What a key carries ([`Keys::kind_of`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum KeyKind {
    /// [`Keys::state`].
    State,
    /// [`Keys::command`] of a base.
    Command(u8),
    /// [`Keys::applied`] of a base.
    Applied(u8),
    /// [`Keys::status`] of a base.
    Status(u8),
    /// [`Keys::obstacle`].
    Obstacle(u32),
    /// [`Keys::telemetry`].
    Telemetry,
    /// Anything else under the prefix.
    Other,
}

impl KeyKind {
    /// The name of the payload's type (the schema name of its recorded channel).
    pub fn payload_type(self) -> &'static str {
        match self {
            KeyKind::State => "StateSnapshot",
            KeyKind::Command(_) => "BaseCommand",
            KeyKind::Applied(_) => "AppliedVelocity",
            KeyKind::Status(_) => "BaseStatus",
            KeyKind::Obstacle(_) => "ObstacleState",
            KeyKind::Telemetry => "Telemetry",
            KeyKind::Other => "Unknown",
        }
    }
}

/// The key expressions of one CDPR.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    prefix: String,
}

/// Why a prefix was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "key prefix {0:?} is not usable: it must be non-empty, without wildcards (* $ ?), '#', spaces or leading/trailing '/'"
)]
pub struct BadPrefix(pub String);

impl Keys {
    /// Keys under `prefix` (e.g. `cdpr/lab-a`).
    pub fn new(prefix: &str) -> Result<Self, BadPrefix> {
        let ok = !prefix.is_empty()
            && !prefix.starts_with('/')
            && !prefix.ends_with('/')
            && !prefix.contains("//")
            && !prefix
                .chars()
                .any(|c| matches!(c, '*' | '$' | '?' | '#') || c.is_whitespace());
        if ok {
            Ok(Self {
                prefix: prefix.to_string(),
            })
        } else {
            Err(BadPrefix(prefix.to_string()))
        }
    }

    /// The prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Measured state ([`crate::msg::StateSnapshot`]), published by the sim or mocap bridge.
    pub fn state(&self) -> String {
        format!("{}/state", self.prefix)
    }

    /// Command for base `id` ([`crate::msg::BaseCommand`]), published by the coordinator.
    pub fn command(&self, id: u8) -> String {
        format!("{}/base/{id}/cmd", self.prefix)
    }

    /// Velocity base `id` applies to its motors ([`crate::msg::AppliedVelocity`]), published by
    /// its agent; in simulation the sim subscribes.
    pub fn applied(&self, id: u8) -> String {
        format!("{}/base/{id}/applied", self.prefix)
    }

    /// Status of base `id` ([`crate::msg::BaseStatus`]).
    pub fn status(&self, id: u8) -> String {
        format!("{}/base/{id}/status", self.prefix)
    }

    /// Obstacles added from outside ([`crate::msg::ObstacleState`]), one key per obstacle id.
    pub fn obstacle(&self, id: u32) -> String {
        format!("{}/obstacle/{id}", self.prefix)
    }

    /// All obstacle keys (a subscription).
    pub fn obstacles(&self) -> String {
        format!("{}/obstacle/*", self.prefix)
    }

    /// Coordinator telemetry ([`crate::msg::Telemetry`]).
    pub fn telemetry(&self) -> String {
        format!("{}/telemetry/coordinator", self.prefix)
    }

    /// Liveliness token of a role.
    pub fn alive(&self, role: Role) -> String {
        format!("{}/alive/{}", self.prefix, role.name())
    }

    /// All liveliness tokens of this CDPR (a subscription).
    pub fn alive_all(&self) -> String {
        format!("{}/alive/**", self.prefix)
    }

    /// Every key of this CDPR (a subscription: a recorder's).
    pub fn all(&self) -> String {
        format!("{}/**", self.prefix)
    }

    /// What a key of this CDPR carries (`None` for a key under another prefix).
    pub fn kind_of(&self, key: &str) -> Option<KeyKind> {
        let rest = key.strip_prefix(&self.prefix)?.strip_prefix('/')?;
        let parts: Vec<&str> = rest.split('/').collect();
        let base = |s: &str| {
            s.parse::<u8>()
                .ok()
                .filter(|id| (1..=NUM_BASES as u8).contains(id))
        };
        Some(match parts.as_slice() {
            ["state"] => KeyKind::State,
            ["telemetry", "coordinator"] => KeyKind::Telemetry,
            ["base", id, "cmd"] => base(id).map_or(KeyKind::Other, KeyKind::Command),
            ["base", id, "applied"] => base(id).map_or(KeyKind::Other, KeyKind::Applied),
            ["base", id, "status"] => base(id).map_or(KeyKind::Other, KeyKind::Status),
            ["obstacle", id] => id.parse().map_or(KeyKind::Other, KeyKind::Obstacle),
            _ => KeyKind::Other,
        })
    }

    /// The role a liveliness key belongs to, if it is one of this CDPR's.
    pub fn role_of(&self, key: &str) -> Option<Role> {
        let rest = key.strip_prefix(&self.prefix)?.strip_prefix("/alive/")?;
        Role::parse(rest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_live_under_the_prefix() {
        let k = Keys::new("cdpr/lab-a").unwrap();
        assert_eq!(k.state(), "cdpr/lab-a/state");
        assert_eq!(k.command(3), "cdpr/lab-a/base/3/cmd");
        assert_eq!(k.applied(1), "cdpr/lab-a/base/1/applied");
        assert_eq!(k.obstacle(7), "cdpr/lab-a/obstacle/7");
        assert_eq!(k.alive(Role::Base(2)), "cdpr/lab-a/alive/base/2");
        assert_eq!(k.role_of("cdpr/lab-a/alive/base/2"), Some(Role::Base(2)));
        assert_eq!(
            k.role_of("cdpr/lab-a/alive/coordinator"),
            Some(Role::Coordinator)
        );
        assert_eq!(k.role_of("cdpr/lab-b/alive/sim"), None);
        assert_eq!(k.role_of("cdpr/lab-a/alive/base/9"), None);
        assert_eq!(Role::all().len(), 6);
    }

    #[test]
    fn every_key_has_its_kind() {
        let k = Keys::new("cdpr/lab-a").unwrap();
        assert_eq!(k.kind_of(&k.state()), Some(KeyKind::State));
        assert_eq!(k.kind_of(&k.command(3)), Some(KeyKind::Command(3)));
        assert_eq!(k.kind_of(&k.applied(4)), Some(KeyKind::Applied(4)));
        assert_eq!(k.kind_of(&k.status(1)), Some(KeyKind::Status(1)));
        assert_eq!(k.kind_of(&k.obstacle(17)), Some(KeyKind::Obstacle(17)));
        assert_eq!(k.kind_of(&k.telemetry()), Some(KeyKind::Telemetry));
        assert_eq!(k.kind_of("cdpr/lab-a/base/9/cmd"), Some(KeyKind::Other));
        assert_eq!(k.kind_of("cdpr/lab-a/x"), Some(KeyKind::Other));
        assert_eq!(k.kind_of("cdpr/lab-b/state"), None);
        assert_eq!(k.kind_of("cdpr/lab-ab/state"), None);
        assert_eq!(k.all(), "cdpr/lab-a/**");
    }

    #[test]
    fn unusable_prefixes_are_refused() {
        for p in ["", "/cdpr", "cdpr/", "cdpr/*", "a b", "cdpr//x", "x/**"] {
            assert!(Keys::new(p).is_err(), "{p:?}");
        }
    }
}
