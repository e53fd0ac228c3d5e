//! The network flags every node takes on its command line.

use crate::config::NetConfig;
use crate::error::Result;

/// The network flags every node takes; they override the configuration file and the
/// environment.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct NetArgs {
    /// Key prefix.
    #[arg(long)]
    pub prefix: Option<String>,
    /// Endpoint to listen on (repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Endpoint to connect to (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
}

impl NetArgs {
    /// `base` with the `CDPR_*` environment, then these flags, applied.
    pub fn apply(self, base: NetConfig) -> Result<NetConfig> {
        let mut net = base.with_env()?;
        if let Some(p) = self.prefix {
            net.prefix = p;
        }
        if !self.listen.is_empty() {
            net.listen = self.listen;
        }
        if !self.connect.is_empty() {
            net.connect = self.connect;
        }
        Ok(net)
    }
}

/// An on/off switch on the command line (`--shield on|off`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Switch {
    /// Switched on.
    #[default]
    On,
    /// Switched off.
    Off,
}

impl Switch {
    /// Whether it is on.
    pub fn is_on(self) -> bool {
        self == Switch::On
    }

    /// The name on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Switch::On => "on",
            Switch::Off => "off",
        }
    }
}
