//! Faults that a chaos run injects inside one process (`cdpr chaos`, docs/FAULTS.md): message
//! loss on chosen keys and a skewed clock. Faults of links (delay, black holes, resets) live in
//! the launcher's proxies, faults of processes (kill, freeze) in its signals; these two need the
//! process's own cooperation, since dropping bytes inside a TCP stream breaks Zenoh's framing
//! and a clock is read inside the process.
//!
//! They are configured by the environment when the process starts and do nothing until armed:
//! SIGUSR1 arms them, SIGUSR2 disarms them, so that the launcher times them from outside.
//! Without any `CDPR_FAULT_*` variable no signal handler is installed and nothing changes.
//!
//! - `CDPR_FAULT_LOSS=SUFFIX=P[,SUFFIX=P...]`: each message this process publishes on a key
//!   ending in `SUFFIX` (e.g. `cmd`, `base/2/cmd`, `state`) is dropped with probability `P`.
//! - `CDPR_FAULT_SEED=N`: the seed of the losses (each key draws from its own stream).
//! - `CDPR_FAULT_SKEW_MS=MS`: the process's clock ([`crate::now_s`]) runs `MS` ahead (negative:
//!   behind) of the wall clock while armed.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock};

use crate::error::{NetError, Result};

/// Message loss on the keys ending in `suffix`, with probability `p`.
#[derive(Debug, Clone, PartialEq)]
pub struct LossRule {
    /// The end of the key (after the prefix), e.g. `cmd` or `base/2/cmd`.
    pub suffix: String,
    /// Probability of dropping one message, 0..=1.
    pub p: f64,
}

/// The faults configured for this process.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FaultConfig {
    /// Loss rules, first match wins.
    pub loss: Vec<LossRule>,
    /// Seed of the losses.
    pub seed: u64,
    /// Clock offset while armed, s.
    pub skew_s: f64,
}

impl FaultConfig {
    /// Parses the `CDPR_FAULT_*` variables' values.
    pub fn parse(loss: Option<&str>, seed: Option<&str>, skew_ms: Option<&str>) -> Result<Self> {
        let bad = |var: &'static str, value: &str, expected: &'static str| NetError::Env {
            var,
            value: value.to_string(),
            expected,
        };
        let mut c = FaultConfig::default();
        if let Some(v) = loss {
            for rule in v.split(',').map(str::trim).filter(|r| !r.is_empty()) {
                let (suffix, p) = rule.split_once('=').ok_or_else(|| {
                    bad("CDPR_FAULT_LOSS", rule, "SUFFIX=PROBABILITY, e.g. cmd=0.3")
                })?;
                let p: f64 = p
                    .parse()
                    .ok()
                    .filter(|p: &f64| (0.0..=1.0).contains(p))
                    .ok_or_else(|| bad("CDPR_FAULT_LOSS", rule, "a probability in 0..=1"))?;
                if suffix.is_empty() {
                    return Err(bad("CDPR_FAULT_LOSS", rule, "a key suffix before '='"));
                }
                c.loss.push(LossRule {
                    suffix: suffix.to_string(),
                    p,
                });
            }
        }
        if let Some(v) = seed {
            c.seed = v
                .parse()
                .map_err(|_| bad("CDPR_FAULT_SEED", v, "a whole number"))?;
        }
        if let Some(v) = skew_ms {
            let ms: f64 = v
                .parse()
                .ok()
                .filter(|m: &f64| m.is_finite())
                .ok_or_else(|| bad("CDPR_FAULT_SKEW_MS", v, "milliseconds, e.g. -100"))?;
            c.skew_s = ms * 1e-3;
        }
        Ok(c)
    }

    /// From the environment; `None` when no `CDPR_FAULT_*` variable is set.
    pub fn from_env() -> Result<Option<Self>> {
        let var = |k: &str| std::env::var(k).ok();
        let (loss, seed, skew) = (
            var("CDPR_FAULT_LOSS"),
            var("CDPR_FAULT_SEED"),
            var("CDPR_FAULT_SKEW_MS"),
        );
        if loss.is_none() && seed.is_none() && skew.is_none() {
            return Ok(None);
        }
        Self::parse(loss.as_deref(), seed.as_deref(), skew.as_deref()).map(Some)
    }

    /// The loss probability of `key`, if a rule names it.
    pub fn loss_of(&self, key: &str) -> Option<f64> {
        self.loss
            .iter()
            .find(|r| key.ends_with(&r.suffix))
            .map(|r| r.p)
    }
}

/// SplitMix64 (Steele, Lea and Flood 2014): a small seeded generator, one stream per key.
#[derive(Debug, Clone)]
struct SplitMix(u64);

impl SplitMix {
    fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// FNV-1a of a key: the start of its loss stream.
fn hash(key: &str) -> u64 {
    key.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Decides the fate of each message: the process-wide fault state.
#[derive(Debug)]
pub struct Injector {
    config: FaultConfig,
    armed: AtomicBool,
    streams: Mutex<HashMap<String, SplitMix>>,
    dropped: AtomicU64,
}

impl Injector {
    /// An injector for `config`, disarmed.
    pub fn new(config: FaultConfig) -> Self {
        Self {
            config,
            armed: AtomicBool::new(false),
            streams: Mutex::new(HashMap::new()),
            dropped: AtomicU64::new(0),
        }
    }

    /// Arms (`true`) or disarms the faults.
    pub fn arm(&self, on: bool) {
        self.armed.store(on, Ordering::SeqCst);
    }

    /// Whether the faults are armed.
    pub fn armed(&self) -> bool {
        self.armed.load(Ordering::SeqCst)
    }

    /// Whether the next message on `key` is lost (draws from the key's stream while armed).
    pub fn drops(&self, key: &str) -> bool {
        if !self.armed() {
            return false;
        }
        let Some(p) = self.config.loss_of(key) else {
            return false;
        };
        let mut streams = self.streams.lock().unwrap_or_else(|e| e.into_inner());
        let s = streams
            .entry(key.to_string())
            .or_insert_with(|| SplitMix(self.config.seed ^ hash(key)));
        let lost = s.next_f64() < p;
        self.dropped.fetch_add(lost as u64, Ordering::Relaxed);
        lost
    }

    /// Messages dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// The clock offset now, s.
    pub fn skew_s(&self) -> f64 {
        if self.armed() {
            self.config.skew_s
        } else {
            0.0
        }
    }
}

static INJECTOR: OnceLock<Option<Injector>> = OnceLock::new();

extern "C" fn on_arm(_: libc::c_int) {
    if let Some(Some(i)) = INJECTOR.get() {
        i.arm(true);
    }
}

extern "C" fn on_disarm(_: libc::c_int) {
    if let Some(Some(i)) = INJECTOR.get() {
        i.arm(false);
    }
}

/// Reads the `CDPR_FAULT_*` environment once and, where it configures faults, installs the
/// SIGUSR1 (arm) and SIGUSR2 (disarm) handlers. Every node calls it at start ([`crate::run_node`]).
pub fn install() -> Result<()> {
    let config = FaultConfig::from_env()?;
    let configured = config.is_some();
    let _ = INJECTOR.set(config.map(Injector::new));
    if configured {
        // SAFETY: the handlers only store to an atomic of a value initialised before they are
        // installed, which is async-signal-safe.
        unsafe {
            libc::signal(libc::SIGUSR1, on_arm as *const () as libc::sighandler_t);
            libc::signal(libc::SIGUSR2, on_disarm as *const () as libc::sighandler_t);
        }
    }
    Ok(())
}

/// The process's injector, if faults are configured.
pub fn injector() -> Option<&'static Injector> {
    INJECTOR.get().and_then(|i| i.as_ref())
}

/// Whether the message about to be published on `key` is lost.
pub fn drops(key: &str) -> bool {
    injector().is_some_and(|i| i.drops(key))
}

/// The clock offset of this process now, s (0 without faults).
pub fn skew_s() -> f64 {
    injector().map_or(0.0, Injector::skew_s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rules_parse_and_bad_ones_are_refused() {
        let c =
            FaultConfig::parse(Some("base/2/cmd=0.5, cmd=0.3"), Some("7"), Some("-100")).unwrap();
        assert_eq!(c.loss_of("cdpr/x/base/2/cmd"), Some(0.5));
        assert_eq!(c.loss_of("cdpr/x/base/3/cmd"), Some(0.3));
        assert_eq!(c.loss_of("cdpr/x/state"), None);
        assert_eq!(c.seed, 7);
        assert!((c.skew_s + 0.1).abs() < 1e-12);
        for bad in ["cmd", "cmd=1.5", "=0.2", "cmd=x"] {
            assert!(FaultConfig::parse(Some(bad), None, None).is_err(), "{bad}");
        }
        assert!(FaultConfig::parse(None, Some("-1"), None).is_err());
        assert!(FaultConfig::parse(None, None, Some("inf")).is_err());
    }

    #[test]
    fn losses_follow_the_probability_only_while_armed_and_repeat_with_the_seed() {
        let config = FaultConfig::parse(Some("cmd=0.3"), Some("11"), Some("50")).unwrap();
        let run = || {
            let i = Injector::new(config.clone());
            assert!(!(0..100).any(|_| i.drops("p/base/1/cmd")), "disarmed");
            assert_eq!(i.skew_s(), 0.0);
            i.arm(true);
            assert!((i.skew_s() - 0.05).abs() < 1e-12);
            let lost: Vec<bool> = (0..20_000).map(|_| i.drops("p/base/1/cmd")).collect();
            assert!(
                !(0..100).any(|_| i.drops("p/state")),
                "no rule for the state"
            );
            lost
        };
        let a = run();
        let rate = a.iter().filter(|l| **l).count() as f64 / a.len() as f64;
        assert!((rate - 0.3).abs() < 0.015, "loss rate {rate}");
        assert_eq!(a, run(), "the same seed loses the same messages");
    }
}
