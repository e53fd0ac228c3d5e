//! The clock of a process: the wall clock of real-time runs, or the simulator's time in
//! lockstep runs.

use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

/// Which clock drives a process (`--clock`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Clock {
    /// The wall clock: every process ticks every control period in real time.
    #[default]
    Realtime,
    /// The simulator's time: every process acts once per state snapshot, as fast as the machine
    /// allows (tests, reproducible runs).
    Lockstep,
}

impl Clock {
    /// The name on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Clock::Realtime => "realtime",
            Clock::Lockstep => "lockstep",
        }
    }

    /// Whether this is the lockstep clock.
    pub fn is_lockstep(self) -> bool {
        self == Clock::Lockstep
    }
}

impl std::fmt::Display for Clock {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Seconds since the UNIX epoch: the shared clock of real-time mode (NTP or PTP on a lab
/// network; one clock on localhost). A chaos run may skew it ([`crate::fault`]).
pub fn now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
        + crate::fault::skew_s()
}
