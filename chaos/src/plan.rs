//! The fault plan of a chaos run: a TOML file of `[[fault]]` tables, each with when it starts
//! (`at_s`, simulated seconds from the start of the run), how long it lasts (`duration_s`), its
//! `kind` with the kind's parameters, and its `target`: a process (`sim`, `coordinator`,
//! `base-1` .. `base-4`), a link between two (`base-2:coordinator`), or every link (`*`).
//!
//! ```toml
//! [[fault]]
//! at_s = 12.0
//! duration_s = 2.0
//! kind = "freeze"
//! target = "base-2"
//!
//! [[fault]]
//! at_s = 20.0
//! duration_s = 5.0
//! kind = "delay"
//! target = "*"
//! delay_ms = 10.0
//! jitter_ms = 5.0
//! ```
//!
//! Every rule a plan must follow is checked when it is read ([`FaultPlan::parse`]): a plan that
//! names a process that does not exist, or a fault the target cannot take, never starts a run.

use std::fmt;
use std::path::Path;

use serde::{Deserialize, Serialize};

/// A process of the distributed system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Proc {
    /// The simulator (the motion capture's stand-in and the world).
    Sim,
    /// The coordinator.
    Coordinator,
    /// A base agent, 1..=4.
    Base(u8),
}

impl Proc {
    /// Every process, in the launcher's order (the agents first).
    pub const ALL: [Proc; 6] = [
        Proc::Base(1),
        Proc::Base(2),
        Proc::Base(3),
        Proc::Base(4),
        Proc::Coordinator,
        Proc::Sim,
    ];

    /// Its index in [`Proc::ALL`].
    pub fn index(self) -> usize {
        match self {
            Proc::Base(n) => n as usize - 1,
            Proc::Coordinator => 4,
            Proc::Sim => 5,
        }
    }

    /// Parses `sim`, `coordinator` or `base-N`.
    pub fn parse(s: &str) -> Option<Proc> {
        match s {
            "sim" => Some(Proc::Sim),
            "coordinator" => Some(Proc::Coordinator),
            _ => s
                .strip_prefix("base-")
                .and_then(|n| n.parse::<u8>().ok())
                .filter(|n| (1..=4).contains(n))
                .map(Proc::Base),
        }
    }
}

impl fmt::Display for Proc {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Proc::Sim => f.write_str("sim"),
            Proc::Coordinator => f.write_str("coordinator"),
            Proc::Base(n) => write!(f, "base-{n}"),
        }
    }
}

/// What a fault acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// One process (for link faults: every link of it).
    Proc(Proc),
    /// The link between two processes.
    Link(Proc, Proc),
    /// Every link of the mesh.
    Everything,
}

impl Target {
    /// Parses `base-2`, `base-2:coordinator` or `*`.
    pub fn parse(s: &str) -> Option<Target> {
        if s == "*" {
            return Some(Target::Everything);
        }
        match s.split_once(':') {
            Some((a, b)) => {
                let (a, b) = (Proc::parse(a)?, Proc::parse(b)?);
                (a != b).then_some(Target::Link(a, b))
            }
            None => Proc::parse(s).map(Target::Proc),
        }
    }

    /// Whether the link between `a` and `b` is one this target names.
    pub fn covers_link(self, a: Proc, b: Proc) -> bool {
        match self {
            Target::Everything => true,
            Target::Proc(p) => a == p || b == p,
            Target::Link(x, y) => (x, y) == (a, b) || (x, y) == (b, a),
        }
    }
}

impl fmt::Display for Target {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Target::Proc(p) => write!(f, "{p}"),
            Target::Link(a, b) => write!(f, "{a}:{b}"),
            Target::Everything => f.write_str("*"),
        }
    }
}

/// The kind of a fault, with its parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum FaultKind {
    /// SIGKILL: the process is gone for the rest of the run.
    Kill,
    /// SIGSTOP, then SIGCONT after `duration_s`: the sockets stay open, only the lease and the
    /// time-outs can notice.
    Freeze,
    /// SIGKILL, then the same process started again after `duration_s` (it rejoins the running
    /// system). Not for the sim: it is the world.
    Restart,
    /// Every link of one process black-holed for `duration_s`.
    Partition,
    /// Bytes accepted, nothing forwarded, for `duration_s`: the links stay up while nothing
    /// arrives. At the heal the black-holed connections are reset (their streams lost bytes).
    Blackhole,
    /// Every connection of the links closed at once (instantaneous; they reconnect).
    Reset,
    /// Each chunk held `delay_ms` plus a uniform draw in `[-jitter_ms, jitter_ms]` (order kept),
    /// for `duration_s`.
    Delay {
        /// Mean delay, ms.
        delay_ms: f64,
        /// Half-width of the jitter, ms.
        #[serde(default)]
        jitter_ms: f64,
    },
    /// At most `kbps` kilobits per second in each direction, for `duration_s`.
    Bandwidth {
        /// The rate, kbit/s.
        kbps: f64,
    },
    /// Each message the process publishes on a key ending in `key` is lost with probability
    /// `p`, for `duration_s` (seeded, per key).
    Loss {
        /// The end of the key, e.g. `cmd` or `base/2/cmd`.
        key: String,
        /// Probability of losing one message.
        p: f64,
        /// Seed of the losses.
        #[serde(default)]
        seed: u64,
    },
    /// The process's clock runs `ms` ahead (negative: behind), for `duration_s`.
    Skew {
        /// The offset, ms.
        ms: f64,
    },
}

impl FaultKind {
    /// The name in the plan.
    pub fn name(&self) -> &'static str {
        match self {
            FaultKind::Kill => "kill",
            FaultKind::Freeze => "freeze",
            FaultKind::Restart => "restart",
            FaultKind::Partition => "partition",
            FaultKind::Blackhole => "blackhole",
            FaultKind::Reset => "reset",
            FaultKind::Delay { .. } => "delay",
            FaultKind::Bandwidth { .. } => "bandwidth",
            FaultKind::Loss { .. } => "loss",
            FaultKind::Skew { .. } => "skew",
        }
    }

    /// Whether it acts on the links (the proxies) rather than inside a process.
    pub fn on_links(&self) -> bool {
        matches!(
            self,
            FaultKind::Partition
                | FaultKind::Blackhole
                | FaultKind::Reset
                | FaultKind::Delay { .. }
                | FaultKind::Bandwidth { .. }
        )
    }

    /// Whether it ends by itself after `duration_s` (a heal); kill and reset do not last.
    pub fn lasts(&self) -> bool {
        !matches!(self, FaultKind::Kill | FaultKind::Reset)
    }
}

/// One fault of the plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Fault {
    /// Start, s of simulated time from the start of the run.
    pub at_s: f64,
    /// How long it lasts, s (0 for kill and reset).
    pub duration_s: f64,
    /// What it does.
    pub kind: FaultKind,
    /// What it acts on.
    pub target: Target,
}

impl Fault {
    /// When it ends (heals), s.
    pub fn end_s(&self) -> f64 {
        self.at_s + self.duration_s
    }

    /// A line for people: `freeze base-2 at 12.0 s for 2.0 s`.
    pub fn label(&self) -> String {
        if self.kind.lasts() {
            format!(
                "{} {} at {:.1} s for {:.1} s",
                self.kind.name(),
                self.target,
                self.at_s,
                self.duration_s
            )
        } else {
            format!("{} {} at {:.1} s", self.kind.name(), self.target, self.at_s)
        }
    }
}

/// A fault as it is written in the plan: the common fields, the kind's in `kind`.
#[derive(Debug)]
struct RawFault {
    at_s: f64,
    duration_s: Option<f64>,
    target: String,
    kind: FaultKind,
}

impl RawFault {
    /// Splits one `[[fault]]` table into the common fields and the kind with its parameters.
    fn from_table(index: usize, mut t: toml::Table) -> Result<Self, PlanError> {
        let syntax = |why: String| PlanError::Syntax(format!("fault {index}: {why}"));
        let number = |v: toml::Value, name: &str| match v {
            toml::Value::Float(x) => Ok(x),
            toml::Value::Integer(x) => Ok(x as f64),
            other => Err(syntax(format!("{name} must be a number, not {other}"))),
        };
        let at_s = number(
            t.remove("at_s")
                .ok_or_else(|| syntax("needs at_s".into()))?,
            "at_s",
        )?;
        let duration_s = t
            .remove("duration_s")
            .map(|v| number(v, "duration_s"))
            .transpose()?;
        let target = match t.remove("target") {
            Some(toml::Value::String(s)) => s,
            Some(other) => return Err(syntax(format!("target must be a string, not {other}"))),
            None => return Err(syntax("needs target".into())),
        };
        let kind = FaultKind::deserialize(toml::Value::Table(t.clone()))
            .map_err(|e| syntax(e.to_string()))?;
        // A unit kind ignores fields it does not have: every field written must be the kind's.
        let known = toml::Table::try_from(&kind).map_err(|e| syntax(e.to_string()))?;
        if let Some(extra) = t.keys().find(|k| !known.contains_key(*k)) {
            return Err(syntax(format!(
                "unknown field `{extra}` for kind `{}`",
                kind.name()
            )));
        }
        Ok(Self {
            at_s,
            duration_s,
            target,
            kind,
        })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPlan {
    #[serde(default)]
    fault: Vec<toml::Table>,
}

/// The faults of one run, in the order they start.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FaultPlan {
    /// The faults, sorted by start.
    pub faults: Vec<Fault>,
}

/// A plan that cannot run.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// The file could not be read.
    #[error("cannot read the fault plan {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not TOML, or not a plan.
    #[error("fault plan: {0}")]
    Syntax(String),
    /// A fault that cannot be carried out.
    #[error("fault {index} ({kind} on {target:?}): {why}")]
    Invalid {
        /// Its place in the file, from 1.
        index: usize,
        /// Its kind.
        kind: &'static str,
        /// Its target as written.
        target: String,
        /// What is wrong.
        why: String,
    },
}

/// What is wrong with a fault's target or parameters, if anything.
fn target_or_parameter_error(kind: &FaultKind, target: Target) -> Option<String> {
    let one_process = matches!(target, Target::Proc(_));
    let why = match kind {
        FaultKind::Partition if !one_process => {
            "a partition cuts one process from the rest: name a process".into()
        }
        k if !k.on_links() && !one_process => "acts inside a process: name one process".into(),
        FaultKind::Restart if target == Target::Proc(Proc::Sim) => {
            "the sim is the world: it cannot restart (kill or freeze it)".into()
        }
        FaultKind::Delay {
            delay_ms,
            jitter_ms,
        } if !(delay_ms.is_finite()
            && *delay_ms >= 0.0
            && jitter_ms.is_finite()
            && *jitter_ms >= 0.0) =>
        {
            "delay_ms and jitter_ms must be at least 0".into()
        }
        FaultKind::Bandwidth { kbps } if !(kbps.is_finite() && *kbps > 0.0) => {
            format!("kbps = {kbps} must be above 0")
        }
        FaultKind::Loss { key, p, .. }
            if !(0.0..=1.0).contains(p) || key.is_empty() || key.contains([',', '=']) =>
        {
            "needs a key suffix (no ',' or '=') and p in 0..=1".into()
        }
        FaultKind::Skew { ms } if !ms.is_finite() => "ms must be finite".into(),
        _ => return None,
    };
    Some(why)
}

impl FaultPlan {
    /// Reads and checks a plan file.
    pub fn from_file(path: &Path) -> Result<Self, PlanError> {
        let text = std::fs::read_to_string(path).map_err(|source| PlanError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text)
    }

    /// Parses and checks a plan.
    pub fn parse(text: &str) -> Result<Self, PlanError> {
        let raw: RawPlan = toml::from_str(text).map_err(|e| PlanError::Syntax(e.to_string()))?;
        let mut faults = Vec::new();
        for (i, table) in raw.fault.into_iter().enumerate() {
            let r = RawFault::from_table(i + 1, table)?;
            let invalid = |why: String| PlanError::Invalid {
                index: i + 1,
                kind: r.kind.name(),
                target: r.target.clone(),
                why,
            };
            let target = Target::parse(&r.target).ok_or_else(|| {
                invalid("no such target: a process (sim, coordinator, base-1..base-4), a link (base-2:coordinator) or *".into())
            })?;
            if !(r.at_s.is_finite() && r.at_s >= 0.0) {
                return Err(invalid(format!("at_s = {} must be at least 0", r.at_s)));
            }
            let duration_s = match (r.kind.lasts(), r.duration_s) {
                (true, Some(d)) if d.is_finite() && d > 0.0 => d,
                (true, Some(d)) => {
                    return Err(invalid(format!("duration_s = {d} must be above 0")));
                }
                (true, None) => return Err(invalid("needs duration_s".into())),
                (false, Some(_)) => {
                    return Err(invalid(format!(
                        "{} is instantaneous: no duration_s (restart comes back after one)",
                        r.kind.name()
                    )));
                }
                (false, None) => 0.0,
            };
            if let Some(why) = target_or_parameter_error(&r.kind, target) {
                return Err(invalid(why));
            }
            faults.push(Fault {
                at_s: r.at_s,
                duration_s,
                kind: r.kind,
                target,
            });
        }
        // Faults inside one process are configured when it starts (its environment): one of a
        // kind per process. Process faults of one process must not overlap (a frozen process
        // cannot be killed and restarted in the middle of it).
        for (i, a) in faults.iter().enumerate() {
            for b in &faults[i + 1..] {
                let same_proc = a.target == b.target && matches!(a.target, Target::Proc(_));
                let in_process =
                    |k: &FaultKind| matches!(k, FaultKind::Loss { .. } | FaultKind::Skew { .. });
                let process = |k: &FaultKind| {
                    matches!(k, FaultKind::Kill | FaultKind::Freeze | FaultKind::Restart)
                };
                if same_proc && in_process(&a.kind) && a.kind.name() == b.kind.name() {
                    return Err(PlanError::Invalid {
                        index: faults.iter().position(|f| f == b).unwrap_or(0) + 1,
                        kind: b.kind.name(),
                        target: b.target.to_string(),
                        why: format!("one {} fault per process", b.kind.name()),
                    });
                }
                let overlap = a.at_s <= b.end_s() && b.at_s <= a.end_s();
                let after_kill = matches!(a.kind, FaultKind::Kill) && b.at_s >= a.at_s;
                if same_proc && process(&a.kind) && process(&b.kind) && (overlap || after_kill) {
                    return Err(PlanError::Invalid {
                        index: faults.iter().position(|f| f == b).unwrap_or(0) + 1,
                        kind: b.kind.name(),
                        target: b.target.to_string(),
                        why: format!("{} is already {} then", b.target, a.kind.name()),
                    });
                }
            }
        }
        faults.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        Ok(FaultPlan { faults })
    }

    /// When the last fault has healed, s.
    pub fn last_heal_s(&self) -> f64 {
        self.faults.iter().map(Fault::end_s).fold(0.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_reads_with_its_kinds_and_targets() {
        let p = FaultPlan::parse(
            r#"
            [[fault]]
            at_s = 20
            duration_s = 5
            kind = "delay"
            target = "*"
            delay_ms = 10
            jitter_ms = 5
            [[fault]]
            at_s = 12
            duration_s = 2
            kind = "freeze"
            target = "base-2"
            [[fault]]
            at_s = 30
            kind = "reset"
            target = "base-1:coordinator"
            [[fault]]
            at_s = 40
            duration_s = 3
            kind = "loss"
            target = "coordinator"
            key = "cmd"
            p = 0.3
            "#,
        )
        .unwrap();
        let kinds: Vec<_> = p.faults.iter().map(|f| f.kind.name()).collect();
        assert_eq!(
            kinds,
            ["freeze", "delay", "reset", "loss"],
            "sorted by start"
        );
        assert_eq!(p.faults[0].target, Target::Proc(Proc::Base(2)));
        assert_eq!(
            p.faults[2].target,
            Target::Link(Proc::Base(1), Proc::Coordinator)
        );
        assert!(
            p.faults[2]
                .target
                .covers_link(Proc::Coordinator, Proc::Base(1))
        );
        assert!(
            !p.faults[2]
                .target
                .covers_link(Proc::Coordinator, Proc::Base(2))
        );
        assert_eq!(
            p.faults[1].kind,
            FaultKind::Delay {
                delay_ms: 10.0,
                jitter_ms: 5.0
            }
        );
        assert_eq!(p.last_heal_s(), 43.0);
        assert_eq!(p.faults[0].label(), "freeze base-2 at 12.0 s for 2.0 s");
    }

    #[test]
    fn every_shipped_plan_reads() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../faults");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "toml") {
                let plan =
                    FaultPlan::from_file(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
                assert!(!plan.faults.is_empty(), "{}", p.display());
                n += 1;
            }
        }
        assert!(n >= 8, "{n} plans in faults/");
    }

    #[test]
    fn plans_that_cannot_run_are_refused_with_the_reason() {
        let fault = |body: &str| format!("[[fault]]\nat_s = 1\n{body}\n");
        for (body, why) in [
            (
                "duration_s = 1\nkind = \"freeze\"\ntarget = \"base-5\"",
                "no such target",
            ),
            ("kind = \"freeze\"\ntarget = \"base-1\"", "needs duration_s"),
            (
                "duration_s = 1\nkind = \"kill\"\ntarget = \"sim\"",
                "instantaneous",
            ),
            (
                "duration_s = 1\nkind = \"restart\"\ntarget = \"sim\"",
                "the sim is the world",
            ),
            (
                "duration_s = 1\nkind = \"freeze\"\ntarget = \"*\"",
                "name one process",
            ),
            (
                "duration_s = 1\nkind = \"partition\"\ntarget = \"sim:coordinator\"",
                "name a process",
            ),
            (
                "duration_s = 1\nkind = \"bandwidth\"\ntarget = \"*\"\nkbps = 0",
                "above 0",
            ),
            (
                "duration_s = 1\nkind = \"loss\"\ntarget = \"coordinator\"\nkey = \"cmd\"\np = 2",
                "p in 0..=1",
            ),
            (
                "duration_s = -1\nkind = \"freeze\"\ntarget = \"base-1\"",
                "above 0",
            ),
            (
                "duration_s = 1\nkind = \"melt\"\ntarget = \"base-1\"",
                "unknown variant",
            ),
            (
                "duration_s = 1\nkind = \"freeze\"\ntarget = \"base-1\"\ndelay_ms = 3",
                "unknown field",
            ),
        ] {
            let e = FaultPlan::parse(&fault(body)).unwrap_err().to_string();
            assert!(e.contains(why), "{body}: {e}");
        }
        let twice = format!(
            "{}{}",
            fault("duration_s = 3\nkind = \"freeze\"\ntarget = \"base-1\""),
            fault("duration_s = 1\nkind = \"restart\"\ntarget = \"base-1\"")
        );
        assert!(
            FaultPlan::parse(&twice)
                .unwrap_err()
                .to_string()
                .contains("already freeze")
        );
        assert!(FaultPlan::parse("").unwrap().faults.is_empty());
    }
}
