//! The network adapter's errors.

use cdpr_proto::keys::BadPrefix;

/// What went wrong while configuring or using the network.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// A `CDPR_*` environment variable holds a value that is not one of those expected.
    #[error("{var} = {value:?}: expected {expected}")]
    Env {
        /// The variable's name.
        var: &'static str,
        /// What it held.
        value: String,
        /// What it may hold.
        expected: &'static str,
    },
    /// The link lease or keep-alive is out of range.
    #[error(
        "lease_ms = {lease_ms} and keep_alive = {keep_alive}: lease_ms must be >= 100 and keep_alive >= 1"
    )]
    Lease {
        /// The lease, ms.
        lease_ms: u64,
        /// Keep-alive messages per lease.
        keep_alive: u32,
    },
    /// The key prefix is not a valid key expression.
    #[error(transparent)]
    Prefix(#[from] BadPrefix),
    /// Zenoh refused a configuration entry.
    #[error("zenoh config {key} = {value}: {reason}")]
    ZenohConfig {
        /// The entry's path.
        key: String,
        /// The value given.
        value: String,
        /// Zenoh's reason.
        reason: String,
    },
    /// A Zenoh operation failed (opening the session, declaring, putting, querying).
    #[error("{what}: {source}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// Zenoh's error.
        source: zenoh::Error,
    },
    /// The tokio runtime could not start.
    #[error("cannot start the tokio runtime: {0}")]
    Runtime(#[source] std::io::Error),
    /// A flight log could not be created, written or read (`crate::flight`).
    #[error("flight log {path}: {reason}")]
    FlightLog {
        /// The file.
        path: String,
        /// What went wrong.
        reason: String,
    },
}

impl NetError {
    /// A failed Zenoh operation, described by `what`.
    pub fn zenoh(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> Self {
        let what = what.into();
        move |source| NetError::Zenoh { what, source }
    }
}

/// The adapter's result.
pub type Result<T, E = NetError> = std::result::Result<T, E>;
