//! The channels of a recording and their schemas.
//!
//! | channel | encoding | schema | from |
//! | --- | --- | --- | --- |
//! | every Zenoh key (`PREFIX/state`, `PREFIX/base/N/cmd`, ...) | `json` | `cdpr.<Type>` (JSON schema) | the message as it travelled |
//! | [`SCENE`] | `protobuf` | `foxglove.SceneUpdate` | the state (and the target from the telemetry) |
//! | [`TRANSFORMS`] | `protobuf` | `foxglove.FrameTransforms` | the state |
//! | [`CONTROL`] | `json` | `cdpr.series.Control` | the telemetry |
//! | [`CLEARANCE`] | `json` | `cdpr.series.Clearance` | the state |
//! | [`AGENTS`] | `json` | `cdpr.series.Agents` | the agents' status |

use serde_json::json;

/// How a channel is declared: its name, its schema and its messages' encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChannelSpec<'a> {
    /// The channel (topic).
    pub topic: &'a str,
    /// Schema name.
    pub schema_name: &'a str,
    /// Schema encoding (`protobuf` or `jsonschema`).
    pub schema_encoding: &'a str,
    /// Schema data.
    pub schema: &'a [u8],
    /// Message encoding (`protobuf` or `json`).
    pub encoding: &'a str,
}

/// The 3-D scene: bases, cables, MP, obstacles, target path and target.
pub const SCENE: &str = "/scene";
/// Frames of the MP and the bases in `world`.
pub const TRANSFORMS: &str = "/tf";
/// Fusion weight, velocities and the shield, each period.
pub const CONTROL: &str = "/series/control";
/// Smallest clearance of each kind, each state.
pub const CLEARANCE: &str = "/series/clearance";
/// The agents' modes and applied speeds.
pub const AGENTS: &str = "/series/agents";

/// The derived channels, in the order above.
pub const DERIVED: [&str; 5] = [SCENE, TRANSFORMS, CONTROL, CLEARANCE, AGENTS];

/// Name of the MCAP metadata record that describes the run ([`crate::RunInfo`]).
pub const RUN_METADATA: &str = "cdpr";
/// Name of the MCAP metadata record that holds the run's summary JSON, written at the end.
pub const SUMMARY_METADATA: &str = "cdpr.summary";

/// A JSON schema for a recorded Zenoh key's payload (documentation for the viewer: the payload
/// types are those of `cdpr_proto::msg`, documented in docs/PROTOCOL.md).
pub fn raw_schema(type_name: &str) -> Vec<u8> {
    json!({
        "title": format!("cdpr.{type_name}"),
        "description": "A message of the CDPR's protocol as it travelled (docs/PROTOCOL.md)",
        "type": "object",
    })
    .to_string()
    .into_bytes()
}

fn props(numbers: &[&str], per_base: &[&str], strings: &[&str]) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    for n in numbers {
        m.insert(n.to_string(), json!({ "type": "number" }));
    }
    for n in per_base {
        m.insert(
            n.to_string(),
            json!({ "type": "array", "items": { "type": "number" }, "minItems": 4, "maxItems": 4,
                    "description": "per base, base 1 first" }),
        );
    }
    for n in strings {
        m.insert(n.to_string(), json!({ "type": "string" }));
    }
    json!(m)
}

/// A channel's declaration that owns its schema.
#[derive(Debug, Clone, PartialEq, Eq)]
struct OwnedSpec {
    topic: &'static str,
    schema_name: String,
    schema_encoding: &'static str,
    schema: Vec<u8>,
    encoding: &'static str,
}

fn protobuf_spec<T: foxglove::Encode>(topic: &'static str) -> OwnedSpec {
    let schema = T::get_schema().expect("Foxglove's schemas declare themselves");
    OwnedSpec {
        topic,
        schema_name: schema.name,
        schema_encoding: "protobuf",
        schema: schema.data.into_owned(),
        encoding: "protobuf",
    }
}

fn series_spec(topic: &'static str) -> OwnedSpec {
    let (schema_name, schema) = series_schema(topic);
    OwnedSpec {
        topic,
        schema_name,
        schema_encoding: "jsonschema",
        schema,
        encoding: "json",
    }
}

/// The declaration of a derived channel (one of [`DERIVED`]), built on first use.
///
/// # Panics
/// For a topic that is not one of [`DERIVED`] (a bug: the derived channels are this module's).
pub fn derived_spec(topic: &str) -> ChannelSpec<'static> {
    static SPECS: std::sync::OnceLock<[OwnedSpec; 5]> = std::sync::OnceLock::new();
    let specs = SPECS.get_or_init(|| {
        [
            protobuf_spec::<foxglove::messages::SceneUpdate>(SCENE),
            protobuf_spec::<foxglove::messages::FrameTransforms>(TRANSFORMS),
            series_spec(CONTROL),
            series_spec(CLEARANCE),
            series_spec(AGENTS),
        ]
    });
    let s = specs
        .iter()
        .find(|s| s.topic == topic)
        .unwrap_or_else(|| panic!("{topic} is not a derived channel"));
    ChannelSpec {
        topic: s.topic,
        schema_name: &s.schema_name,
        schema_encoding: s.schema_encoding,
        schema: &s.schema,
        encoding: s.encoding,
    }
}

/// The JSON schema of a derived series channel ([`CONTROL`], [`CLEARANCE`], [`AGENTS`]).
pub fn series_schema(topic: &str) -> (String, Vec<u8>) {
    let (name, props) = match topic {
        CONTROL => (
            "cdpr.series.Control",
            props(
                &["t_s", "alpha", "cycle_us"],
                &[
                    "ttc_speed_mps",
                    "avoidance_speed_mps",
                    "fused_speed_mps",
                    "command_speed_mps",
                    "shield_correction_mps",
                ],
                &["ttc_status", "shield"],
            ),
        ),
        CLEARANCE => (
            "cdpr.series.Clearance",
            props(
                &[
                    "t_s",
                    "mp_obstacle",
                    "mb_obstacle",
                    "mb_mb",
                    "mp_mb",
                    "cable_obstacle",
                    "min_cable_distance_m",
                ],
                &["cable_slack_m"],
                &[],
            ),
        ),
        _ => (
            "cdpr.series.Agents",
            props(
                &["t_s"],
                &["mode_code", "applied_speed_mps"],
                &["base_1", "base_2", "base_3", "base_4"],
            ),
        ),
    };
    let schema = json!({
        "title": name,
        "type": "object",
        "properties": props,
    });
    (name.to_string(), schema.to_string().into_bytes())
}
