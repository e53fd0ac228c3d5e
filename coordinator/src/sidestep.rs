//! Breaking the safety shield's deadlocks: a base held still by a barrier steps aside.
//!
//! A control barrier function filter has equilibria of its own, away from any goal (Reis,
//! Aguiar and Tabuada, "Control barrier function-based quadratic programs introduce undesirable
//! asymptotically stable equilibria", IEEE L-CSS 2021): where the command a base is given
//! points straight into a barrier, the closest command that keeps the barrier is zero, and the
//! base stands still for as long as the command stays. Here that happens two ways, both with
//! two obstacles near: the avoidance controller sends a base into an obstacle its state does
//! not show (the state has room for one; `cdpr_oac::attention`), or it sends two bases through
//! each other to swap their places round the MP. The formation then stands, safe and still,
//! until the run ends: 3 of the 5 runs of `cdpr eval --in-coordinator --mix two-obstacles
//! --seed 8100` that missed the goal, with the shield correcting about 0.18 m/s every period
//! (stepping aside saves one of them; the wrapped formations of the other two stand again).
//!
//! The remedy of multi-robot barrier certificates (Wang, Ames and Egerstedt, "Safety barrier
//! certificates for collisions-free multirobot systems", IEEE T-RO 2017) is a perturbation
//! along the barrier; ours is the right-hand rule: a base blocked for
//! [`SidestepConfig::after_s`] (its command at least [`SidestepConfig::min_command_mps`], what
//! the shield lets through at most [`SidestepConfig::pass_share`] of it, and the whole
//! formation standing: no base sent faster than [`SidestepConfig::still_mps`]) is given, for
//! [`SidestepConfig::hold_s`], its command turned a quarter turn clockwise, and the shield
//! filters that instead. It slides along the obstacle's barrier; two bases pushed into each
//! other both turn to their right and pass. Then the controller's own command goes on. The
//! shield still filters every command: stepping aside never costs a clearance, and a base whose
//! command is let through never steps aside, so runs without a deadlock are unchanged.

use cdpr_proto::NUM_BASES;
use glam::DVec2;

/// When a base held still by the shield steps aside, and for how long.
#[derive(Debug, Clone, PartialEq)]
pub struct SidestepConfig {
    /// Blocked this long makes a deadlock, s (0: never step aside).
    pub after_s: f64,
    /// The base steps aside this long, s.
    pub hold_s: f64,
    /// A command slower than this is never blocked, m/s.
    pub min_command_mps: f64,
    /// A base is blocked while the shield lets through at most this share of its command's
    /// speed ...
    pub pass_share: f64,
    /// ... and no base is sent faster than this, m/s: the formation stands. A base held back
    /// while the others move on is the shield at work, not a deadlock (the APF round the
    /// paper's high obstacle holds one base against its barrier for over a second, and stepping
    /// aside there cost it the goal).
    pub still_mps: f64,
}

impl Default for SidestepConfig {
    fn default() -> Self {
        Self {
            after_s: 1.0,
            hold_s: 1.5,
            min_command_mps: 0.05,
            pass_share: 0.25,
            still_mps: 0.03,
        }
    }
}

/// The deadlock watch of the four bases, one call per control period.
#[derive(Debug, Clone)]
pub struct Sidestep {
    config: SidestepConfig,
    /// [`SidestepConfig::after_s`] in control periods (0: never).
    after: u32,
    /// [`SidestepConfig::hold_s`] in control periods.
    hold: u32,
    /// Periods each base has been blocked in a row.
    blocked: [u32; NUM_BASES],
    /// Periods each base has still to step aside.
    aside: [u32; NUM_BASES],
    /// Periods in which some base stepped aside, since the start.
    periods: u64,
}

impl Sidestep {
    /// The watch for a control period of `dt_s`.
    pub fn new(config: SidestepConfig, dt_s: f64) -> Self {
        let periods = |s: f64| (s / dt_s).round().max(1.0) as u32;
        Self {
            after: if config.after_s > 0.0 {
                periods(config.after_s)
            } else {
                0
            },
            hold: periods(config.hold_s),
            config,
            blocked: [0; NUM_BASES],
            aside: [0; NUM_BASES],
            periods: 0,
        }
    }

    /// Forgets every deadlock (a new run, or the formation held still).
    pub fn reset(&mut self) {
        self.blocked = [0; NUM_BASES];
        self.aside = [0; NUM_BASES];
    }

    /// The commands the shield is to filter this period: `commands`, with those of the bases
    /// stepping aside turned a quarter turn clockwise.
    pub fn nominal(&self, commands: &[DVec2; NUM_BASES]) -> [DVec2; NUM_BASES] {
        std::array::from_fn(|i| {
            if self.aside[i] > 0 {
                let v = commands[i];
                DVec2::new(v.y, -v.x)
            } else {
                commands[i]
            }
        })
    }

    /// Whether base `i` steps aside this period.
    pub fn is_aside(&self, i: usize) -> bool {
        self.aside[i] > 0
    }

    /// Periods in which some base stepped aside, since the start.
    pub fn periods(&self) -> u64 {
        self.periods
    }

    /// After the shield: `commands` the controllers asked for, `sent` what went out.
    pub fn observe(&mut self, commands: &[DVec2; NUM_BASES], sent: &[DVec2; NUM_BASES]) {
        let c = &self.config;
        let (after, hold) = (self.after, self.hold);
        if after == 0 {
            return;
        }
        if self.aside.iter().any(|&n| n > 0) {
            self.periods += 1;
        }
        let stands = sent.iter().all(|v| v.length() <= c.still_mps);
        for i in 0..NUM_BASES {
            if self.aside[i] > 0 {
                self.aside[i] -= 1;
                continue;
            }
            let asked = commands[i].length();
            let blocked =
                stands && asked >= c.min_command_mps && sent[i].length() <= c.pass_share * asked;
            self.blocked[i] = if blocked { self.blocked[i] + 1 } else { 0 };
            if self.blocked[i] >= after {
                self.blocked[i] = 0;
                self.aside[i] = hold;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.02;

    #[test]
    fn a_base_blocked_for_a_second_turns_to_its_right_for_a_second_and_a_half() {
        let mut s = Sidestep::new(SidestepConfig::default(), DT);
        let asked = [DVec2::new(0.18, 0.0), DVec2::ZERO, DVec2::ZERO, DVec2::ZERO];
        let held = [DVec2::ZERO; NUM_BASES];
        for k in 0..50 {
            assert_eq!(s.nominal(&asked), asked, "period {k}");
            s.observe(&asked, &held);
        }
        // Blocked for 50 periods: base 0 is given its command turned clockwise, +x to -y.
        let turned = s.nominal(&asked);
        assert!(
            (turned[0] - DVec2::new(0.0, -0.18)).length() < 1e-12,
            "{turned:?}"
        );
        assert_eq!(&turned[1..], &asked[1..]);
        for _ in 0..75 {
            assert!(s.is_aside(0));
            s.observe(&asked, &held);
        }
        assert!(!s.is_aside(0));
        assert_eq!(s.periods(), 75);
        assert_eq!(s.nominal(&asked), asked);
    }

    #[test]
    fn a_base_let_through_or_asked_to_creep_never_steps_aside() {
        let mut s = Sidestep::new(SidestepConfig::default(), DT);
        let asked = [DVec2::new(0.18, 0.0); NUM_BASES];
        // Slowed by the shield but not held: a third of the command goes out.
        let slowed = [DVec2::new(0.06, 0.0); NUM_BASES];
        let creep = [DVec2::new(0.04, 0.0); NUM_BASES];
        // Held back while another base moves on.
        let one_moves = [DVec2::ZERO, DVec2::ZERO, DVec2::ZERO, DVec2::new(0.1, 0.0)];
        for _ in 0..1000 {
            s.observe(&asked, &slowed);
        }
        for _ in 0..1000 {
            s.observe(&creep, &[DVec2::ZERO; NUM_BASES]);
        }
        for _ in 0..1000 {
            s.observe(&asked, &one_moves);
        }
        assert_eq!(s.periods(), 0);
        // A blocked stretch broken before a second restarts the count.
        for _ in 0..40 {
            s.observe(&asked, &[DVec2::ZERO; NUM_BASES]);
        }
        s.observe(&asked, &asked);
        for _ in 0..40 {
            s.observe(&asked, &[DVec2::ZERO; NUM_BASES]);
        }
        assert_eq!(s.periods(), 0);
        // Switched off: never.
        let mut off = Sidestep::new(
            SidestepConfig {
                after_s: 0.0,
                ..SidestepConfig::default()
            },
            DT,
        );
        for _ in 0..1000 {
            off.observe(&asked, &[DVec2::ZERO; NUM_BASES]);
        }
        assert!(!off.is_aside(0));
    }
}
