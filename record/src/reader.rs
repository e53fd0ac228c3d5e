//! Reading a recording back: its run description, its summary and every message in order.
//!
//! A file whose recorder was killed has no summary section or footer; it is read up to its
//! last complete record ([`RecordedRun::complete`] says which kind it was).

use std::collections::BTreeMap;
use std::path::Path;

use cdpr_proto::keys::{KeyKind, Keys};
use cdpr_proto::msg::{BaseCommand, Message, StateSnapshot, Telemetry};
use mcap::read::{LinearReader, MessageStream, Options};
use mcap::records::Record;

use crate::error::RecordError;
use crate::topics;
use crate::writer::RunInfo;

/// One recorded message.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedMessage {
    /// Its channel: the Zenoh key, or a derived channel ([`crate::topics`]).
    pub topic: String,
    /// Its schema's name (`cdpr.StateSnapshot`, `foxglove.SceneUpdate`, ...).
    pub schema_name: Option<String>,
    /// Its encoding (`json`, `protobuf`).
    pub encoding: String,
    /// When it was received, ns.
    pub log_time_ns: u64,
    /// When it was published, ns.
    pub publish_time_ns: u64,
    /// The payload as it travelled.
    pub data: Vec<u8>,
}

/// A recording read back.
#[derive(Debug, Clone)]
pub struct RecordedRun {
    /// What the recording says about its run.
    pub info: RunInfo,
    /// The run's summary JSON, if the recording was finished with one.
    pub summary_json: Option<String>,
    /// Every message, in file order (receive order).
    pub messages: Vec<RecordedMessage>,
    /// Whether the file was finished (summary section and footer present); `false` for the file
    /// of a killed recorder, read up to its last complete chunk.
    pub complete: bool,
}

impl RecordedRun {
    /// Reads the file at `path`.
    pub fn open(path: &Path) -> Result<Self, RecordError> {
        let buf = std::fs::read(path).map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&buf)
    }

    /// Reads a recording held in memory.
    pub fn from_bytes(buf: &[u8]) -> Result<Self, RecordError> {
        let complete = mcap::read::footer(buf).is_ok();
        let lenient = Options::IgnoreEndMagic.into();
        let mut info = None;
        let mut summary_json = None;
        for record in LinearReader::new_with_options(buf, lenient)? {
            let Ok(record) = record else { break };
            if let Record::Metadata(m) = record {
                if m.name == topics::RUN_METADATA {
                    info = Some(RunInfo::from_map(&m.metadata)?);
                } else if m.name == topics::SUMMARY_METADATA {
                    summary_json = m.metadata.get("json").cloned();
                }
            }
        }
        let info = info.ok_or_else(|| {
            RecordError::NotARecording(
                "no cdpr metadata record: not a recording of this system".into(),
            )
        })?;
        let mut messages = Vec::new();
        for m in MessageStream::new_with_options(buf, lenient)? {
            // A killed recorder's last chunk is cut short: keep what came before it.
            let Ok(m) = m else { break };
            messages.push(RecordedMessage {
                topic: m.channel.topic.clone(),
                schema_name: m.channel.schema.as_ref().map(|s| s.name.clone()),
                encoding: m.channel.message_encoding.clone(),
                log_time_ns: m.log_time,
                publish_time_ns: m.publish_time,
                data: m.data.into_owned(),
            });
        }
        Ok(Self {
            info,
            summary_json,
            messages,
            complete,
        })
    }

    /// The key expressions of the recorded run.
    pub fn keys(&self) -> Result<Keys, RecordError> {
        Keys::new(&self.info.prefix).map_err(|e| RecordError::NotARecording(e.to_string()))
    }

    /// Messages per channel.
    pub fn counts(&self) -> BTreeMap<String, u64> {
        let mut c = BTreeMap::new();
        for m in &self.messages {
            *c.entry(m.topic.clone()).or_insert(0) += 1;
        }
        c
    }

    fn decoded<M: Message>(&self, want: impl Fn(KeyKind) -> bool) -> Result<Vec<M>, RecordError> {
        let keys = self.keys()?;
        self.messages
            .iter()
            .filter(|m| keys.kind_of(&m.topic).is_some_and(&want))
            .map(|m| {
                M::from_json(&m.data).map_err(|e| RecordError::BadMessage {
                    topic: m.topic.clone(),
                    log_time_ns: m.log_time_ns,
                    reason: e.to_string(),
                })
            })
            .collect()
    }

    /// The state snapshots, in the order received.
    pub fn states(&self) -> Result<Vec<StateSnapshot>, RecordError> {
        self.decoded(|k| k == KeyKind::State)
    }

    /// Every base's commands, in the order received.
    pub fn commands(&self) -> Result<Vec<BaseCommand>, RecordError> {
        self.decoded(|k| matches!(k, KeyKind::Command(_)))
    }

    /// The coordinator's telemetry, in the order received.
    pub fn telemetry(&self) -> Result<Vec<Telemetry>, RecordError> {
        self.decoded(|k| k == KeyKind::Telemetry)
    }
}
