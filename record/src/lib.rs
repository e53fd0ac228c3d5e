//! Recording, reading back and live view of CDPR runs.
//!
//! A recording is an MCAP file (<https://mcap.dev>) that keeps every message of a run as it
//! travelled: on a channel named by its Zenoh key, with its JSON payload unchanged, its
//! publish time (the sender's stamp) and its receive time (the recorder's clock) as the
//! message's `publish_time` and `log_time`. Derived from those, it adds what people look at in
//! Foxglove: a 3-D scene in Foxglove's standard schemas (`foxglove.SceneUpdate`,
//! `foxglove.FrameTransforms`) and time series (JSON with a JSON schema). The same derived
//! channels can be served live over the Foxglove WebSocket protocol ([`live::LiveView`]).
//!
//! - [`writer::Recording`]: takes messages (from a Zenoh subscriber, or from an in-process run
//!   that publishes nothing), writes the file and feeds the live view.
//! - [`scene`]: the scene and the series derived from the state, telemetry and status.
//! - [`reader::RecordedRun`]: reads a file back (also one whose recorder was killed: every
//!   complete chunk), for `cdpr replay` and `cdpr plot`.
//! - [`topics`]: the channel names and their schemas.
//!
//! Nothing here opens a Zenoh session: the network is the caller's adapter.

pub mod error;
pub mod live;
pub mod reader;
pub mod scene;
pub mod topics;
pub mod writer;

pub use error::RecordError;
pub use live::LiveView;
pub use reader::{RecordedMessage, RecordedRun};
pub use writer::{Packing, RecordStats, Recording, RunInfo};
