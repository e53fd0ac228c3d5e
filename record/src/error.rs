//! Errors of recording and reading.

use std::path::PathBuf;

/// Why a recording could not be written, read or served.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP library refused a record, or the file is not MCAP.
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    /// The file has no `cdpr` metadata record (not a recording of this system), or it is
    /// malformed.
    #[error("{0}")]
    NotARecording(String),
    /// A recorded message could not be decoded.
    #[error("message on {topic} at {log_time_ns} ns: {reason}")]
    BadMessage {
        /// Its channel.
        topic: String,
        /// Its receive time.
        log_time_ns: u64,
        /// Why.
        reason: String,
    },
    /// The live view's server did not start (the port is taken, ...).
    #[error("live view on port {port}: {reason}")]
    Live {
        /// The port asked for.
        port: u16,
        /// Why.
        reason: String,
    },
}
