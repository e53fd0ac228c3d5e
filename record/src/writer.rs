//! Writing a recording: every message as it travelled, plus what is derived from it, into an
//! MCAP file and (optionally) the live view.
//!
//! The file is written in zstd-compressed chunks of [`CHUNK_SIZE`] bytes straight to the file
//! (no user-space buffer): a recorder that is killed leaves every chunk it completed readable
//! ([`crate::reader`]), and loses at most the last [`CHUNK_SIZE`] bytes of messages.
//! [`Recording::finish`] writes the summary section and the footer.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::path::{Path, PathBuf};

use cdpr_proto::keys::{KeyKind, Keys};
use cdpr_proto::msg::{BaseStatus, Message, StateSnapshot, Telemetry};
use cdpr_proto::params::RobotParams;
use cdpr_proto::scenario::Scenario;
use glam::DVec2;
use mcap::records::{MessageHeader, Metadata};
use serde::{Deserialize, Serialize};

use crate::error::RecordError;
use crate::live::LiveView;
use crate::scene::{Derived, SceneDeriver};
use crate::topics::{self, ChannelSpec};

/// Uncompressed size of a chunk, bytes: about a second of one CDPR's traffic.
pub const CHUNK_SIZE: u64 = 256 * 1024;

/// How hard the chunks are compressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Packing {
    /// zstd's default level: for a recording written while the run goes (a recorder, an
    /// in-process run), where the compressor shares the cores with the loop.
    Live,
    /// [`TIGHT_ZSTD_LEVEL`]: for a recording written after the run (the merged flight logs),
    /// where only the time to write it counts. On a 70 s demo it gave 3.7 MB of chunks against
    /// 4.8 MB at the default level.
    Tight,
}

/// The zstd level of [`Packing::Tight`].
pub const TIGHT_ZSTD_LEVEL: u32 = 19;

/// What a recording says about its run (the MCAP metadata record [`topics::RUN_METADATA`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    /// The key prefix of the run's messages.
    pub prefix: String,
    /// `in-process`, `distributed` or `recorder` (joined a running system).
    pub mode: String,
    /// The controller, where known (`sac`, `apf`, `ttc`, `detour`).
    pub controller: Option<String>,
    /// The policy file, where known.
    pub model: Option<String>,
    /// Whether the safety shield was on, where known.
    pub shield: Option<bool>,
    /// The clock (`realtime`, `lockstep`; in-process runs are lockstep).
    pub clock: Option<String>,
    /// The scenario's TOML text, where known (replay and plot need it).
    pub scenario_toml: Option<String>,
}

impl RunInfo {
    /// As the metadata record's string map.
    pub fn to_map(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("prefix".into(), self.prefix.clone());
        m.insert("mode".into(), self.mode.clone());
        let mut opt = |k: &str, v: &Option<String>| {
            if let Some(v) = v {
                m.insert(k.into(), v.clone());
            }
        };
        opt("controller", &self.controller);
        opt("model", &self.model);
        opt("shield", &self.shield.map(|s| s.to_string()));
        opt("clock", &self.clock);
        opt("scenario_toml", &self.scenario_toml);
        m
    }

    /// From the metadata record's string map.
    pub fn from_map(m: &BTreeMap<String, String>) -> Result<Self, RecordError> {
        let prefix = m
            .get("prefix")
            .cloned()
            .ok_or_else(|| RecordError::NotARecording("the cdpr metadata has no prefix".into()))?;
        Ok(Self {
            prefix,
            mode: m.get("mode").cloned().unwrap_or_default(),
            controller: m.get("controller").cloned(),
            model: m.get("model").cloned(),
            shield: m.get("shield").map(|s| s == "true"),
            clock: m.get("clock").cloned(),
            scenario_toml: m.get("scenario_toml").cloned(),
        })
    }

    /// The scenario, if the recording holds it.
    pub fn scenario(&self) -> Option<Result<Scenario, RecordError>> {
        self.scenario_toml.as_ref().map(|t| {
            Scenario::from_toml_str(t, "<recording>")
                .map_err(|e| RecordError::NotARecording(format!("its scenario: {e}")))
        })
    }
}

/// Counts of a recording.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RecordStats {
    /// Messages recorded as they travelled, by payload type.
    pub messages: BTreeMap<String, u64>,
    /// Derived messages (scene, frames, series).
    pub derived: u64,
    /// Messages whose payload did not decode (kept as they came; nothing derived).
    pub undecodable: u64,
    /// The file, if one was written.
    pub path: Option<PathBuf>,
    /// Its size, bytes (after [`Recording::finish`]).
    pub bytes: u64,
}

impl RecordStats {
    /// Messages recorded as they travelled, all kinds.
    pub fn total(&self) -> u64 {
        self.messages.values().sum()
    }
}

struct McapFile {
    path: PathBuf,
    writer: mcap::Writer<File>,
    channels: HashMap<String, u16>,
    sequence: u32,
}

impl McapFile {
    fn create(path: &Path, info: &RunInfo, packing: Packing) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(CHUNK_SIZE))
            .compression_level(match packing {
                Packing::Live => 0,
                Packing::Tight => TIGHT_ZSTD_LEVEL,
            })
            .library(format!("cdpr-record {}", env!("CARGO_PKG_VERSION")))
            .create(file)?;
        writer.write_metadata(&Metadata {
            name: topics::RUN_METADATA.into(),
            metadata: info.to_map(),
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            channels: HashMap::new(),
            sequence: 0,
        })
    }

    fn channel(&mut self, spec: &ChannelSpec) -> Result<u16, RecordError> {
        if let Some(id) = self.channels.get(spec.topic) {
            return Ok(*id);
        }
        let schema_id =
            self.writer
                .add_schema(spec.schema_name, spec.schema_encoding, spec.schema)?;
        let id = self
            .writer
            .add_channel(schema_id, spec.topic, spec.encoding, &BTreeMap::new())?;
        self.channels.insert(spec.topic.to_string(), id);
        Ok(id)
    }

    fn write(
        &mut self,
        channel_id: u16,
        data: &[u8],
        log_ns: u64,
        publish_ns: u64,
    ) -> Result<(), RecordError> {
        self.sequence = self.sequence.wrapping_add(1);
        self.writer.write_to_known_channel(
            &MessageHeader {
                channel_id,
                sequence: self.sequence,
                log_time: log_ns,
                publish_time: publish_ns,
            },
            data,
        )?;
        Ok(())
    }
}

/// A recorded key: what it carries and its channel's schema, worked out once.
struct RawKey {
    kind: KeyKind,
    schema_name: String,
    schema: Vec<u8>,
}

/// A recording being written.
pub struct Recording {
    keys: Keys,
    raw: HashMap<String, RawKey>,
    file: Option<McapFile>,
    live: Option<LiveView>,
    deriver: SceneDeriver,
    stats: RecordStats,
}

impl Recording {
    /// A recording of the run `info` describes, into the MCAP file `path` and/or the live
    /// view `live` (either may be absent).
    pub fn new(
        info: &RunInfo,
        path: Option<&Path>,
        live: Option<LiveView>,
    ) -> Result<Self, RecordError> {
        Self::with_packing(info, path, live, Packing::Live)
    }

    /// [`Recording::new`] with the chunks compressed as `packing` says.
    pub fn with_packing(
        info: &RunInfo,
        path: Option<&Path>,
        live: Option<LiveView>,
        packing: Packing,
    ) -> Result<Self, RecordError> {
        let keys =
            Keys::new(&info.prefix).map_err(|e| RecordError::NotARecording(e.to_string()))?;
        let (robot, waypoints) = match info.scenario() {
            Some(s) => {
                let s = s?;
                let w: Vec<DVec2> = s
                    .trajectory
                    .waypoints
                    .iter()
                    .filter(|w| w.len() >= 2)
                    .map(|w| DVec2::new(w[0], w[1]))
                    .collect();
                (s.params.robot.clone(), w)
            }
            None => (RobotParams::default(), Vec::new()),
        };
        let file = path
            .map(|p| McapFile::create(p, info, packing))
            .transpose()?;
        Ok(Self {
            keys,
            raw: HashMap::new(),
            file,
            live,
            deriver: SceneDeriver::new(&robot, &waypoints),
            stats: RecordStats {
                path: path.map(Path::to_path_buf),
                ..Default::default()
            },
        })
    }

    fn emit(&mut self, d: &Derived, log_ns: u64) -> Result<(), RecordError> {
        if let Some(f) = &mut self.file {
            let id = f.channel(&d.spec())?;
            f.write(id, &d.data, log_ns, log_ns)?;
        }
        if let Some(l) = &mut self.live {
            l.log(&d.spec(), &d.data, log_ns)?;
        }
        self.stats.derived += 1;
        Ok(())
    }

    /// Records one message as it travelled: its Zenoh key, its JSON payload, when it was
    /// published and when it was received (ns since the Unix epoch, or since the start of an
    /// in-process run); then what it adds to the scene and the series.
    pub fn message(
        &mut self,
        key: &str,
        payload: &[u8],
        publish_ns: u64,
        receive_ns: u64,
    ) -> Result<(), RecordError> {
        if !self.raw.contains_key(key) {
            let kind = self.keys.kind_of(key).unwrap_or(KeyKind::Other);
            let type_name = kind.payload_type();
            self.raw.insert(
                key.to_string(),
                RawKey {
                    kind,
                    schema_name: format!("cdpr.{type_name}"),
                    schema: topics::raw_schema(type_name),
                },
            );
        }
        let raw = &self.raw[key];
        let (kind, type_name) = (raw.kind, raw.kind.payload_type());
        let spec = ChannelSpec {
            topic: key,
            schema_name: &raw.schema_name,
            schema_encoding: "jsonschema",
            schema: &raw.schema,
            encoding: "json",
        };
        if let Some(f) = &mut self.file {
            let id = f.channel(&spec)?;
            f.write(id, payload, receive_ns, publish_ns)?;
        }
        if let Some(l) = &mut self.live {
            l.log(&spec, payload, receive_ns)?;
        }
        *self.stats.messages.entry(type_name.into()).or_insert(0) += 1;
        let derived = match kind {
            KeyKind::State => StateSnapshot::from_json(payload)
                .map(|s| self.deriver.on_state(&s, receive_ns))
                .ok(),
            KeyKind::Telemetry => Telemetry::from_json(payload)
                .map(|t| self.deriver.on_telemetry(&t))
                .ok(),
            KeyKind::Status(_) => BaseStatus::from_json(payload)
                .map(|s| self.deriver.on_status(&s))
                .ok(),
            _ => Some(vec![]),
        };
        match derived {
            Some(ds) => {
                for d in &ds {
                    self.emit(d, receive_ns)?;
                }
            }
            None => self.stats.undecodable += 1,
        }
        Ok(())
    }

    /// Records a message given as a value of the protocol (in-process runs, which send
    /// nothing over a network): its JSON as it would have travelled on `key`.
    pub fn value<M: Message>(&mut self, key: &str, msg: &M, ns: u64) -> Result<(), RecordError> {
        self.message(key, &msg.to_json(), ns, ns)
    }

    /// The key expressions of the recorded run.
    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    /// Ends the recording: the run's summary JSON (if given) as a metadata record, then the
    /// MCAP summary section and footer.
    pub fn finish(mut self, summary_json: Option<&str>) -> Result<RecordStats, RecordError> {
        if let Some(mut f) = self.file.take() {
            if let Some(s) = summary_json {
                let mut m = BTreeMap::new();
                m.insert("json".to_string(), s.to_string());
                f.writer.write_metadata(&Metadata {
                    name: topics::SUMMARY_METADATA.into(),
                    metadata: m,
                })?;
            }
            f.writer.finish()?;
            drop(f.writer);
            self.stats.bytes = std::fs::metadata(&f.path)
                .map_err(|source| RecordError::Io {
                    path: f.path.clone(),
                    source,
                })?
                .len();
        }
        Ok(self.stats)
    }
}
