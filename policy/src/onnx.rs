//! Writes the deterministic policy as one ONNX graph (SPEC 7's contract), with the ONNX protobuf
//! messages that tract-onnx exposes (`tract_onnx::pb`) and prost to encode them.
//!
//! Graph (opset 13, symbolic batch `N`):
//! ```text
//! state [N,28] -> Sub(offset) -> Mul(inv_scale) = x
//! x -> Gemm(att1) -> Relu -> Gemm(att2) -> Softmax(axis 1) -> Mul(28) = w
//! x * w -> Gemm -> Relu -> Gemm -> Relu -> Gemm -> Relu -> Gemm(mean) -> Tanh -> Mul(0.2) = action [N,8]
//! ```
//! Metadata (`metadata_props`): [`META_LAYOUT`] (the state layout version), [`META_DECISION`]
//! (control periods per decision), [`META_TRAINING`] (the training configuration, JSON), and any
//! extra entries the caller adds.
//!
//! [`import`] reads back a file [`export`] wrote (for `cdpr soup`, which averages several).

use cdpr_oac::{ACTION_DIM, STATE_DIM, STATE_LAYOUT_VERSION};
use prost::Message;
use tract_onnx::pb;
use tract_onnx::pb::tensor_proto::DataType;
use tract_onnx::pb::tensor_shape_proto::{Dimension, dimension};
use tract_onnx::pb::type_proto;

use crate::weights::{ATTENTION_GAIN, Dense, PolicyWeights, WeightsError};

/// Why an ONNX file is not one the exporter wrote ([`import`], [`read_metadata`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OnnxError {
    /// Not an ONNX protobuf at all.
    #[error("not an ONNX model: {0}")]
    Decode(#[from] prost::DecodeError),
    /// The model holds no graph.
    #[error("the model has no graph")]
    NoGraph,
    /// An initializer the exporter writes is missing.
    #[error("no initializer {0}: not a graph cdpr-train exported")]
    MissingInitializer(String),
    /// An initializer has another type, shape or count of numbers.
    #[error("initializer {name}: dims {dims:?} with {floats} float numbers, expected {expected:?}")]
    Initializer {
        /// Its name.
        name: String,
        /// Its dims.
        dims: Vec<i64>,
        /// How many floats it holds.
        floats: usize,
        /// The dims expected (empty: any two positive dims).
        expected: Vec<i64>,
    },
    /// The attention gain is not the contract's.
    #[error("attention gain is not 28: not this policy's graph")]
    AttentionGain,
    /// A metadata entry the exporter writes is missing.
    #[error("no metadata entry {0}")]
    MissingMetadata(&'static str),
    /// A metadata entry does not parse.
    #[error("metadata entry {key} = {value:?} does not parse")]
    BadMetadata {
        /// The entry.
        key: &'static str,
        /// Its value.
        value: String,
    },
    /// The nodes differ from those the exporter writes for these weights.
    #[error("the graph's nodes differ from what cdpr-train exports")]
    ForeignGraph,
    /// The numbers do not make a valid policy.
    #[error(transparent)]
    Weights(#[from] WeightsError),
}

/// Metadata key: the OAC state layout version (`cdpr_oac::STATE_LAYOUT_VERSION`).
pub const META_LAYOUT: &str = "cdpr.state_layout_version";
/// Metadata key: control periods per policy decision.
pub const META_DECISION: &str = "cdpr.decision_periods";
/// Metadata key: how far ahead the obstacle's position in the state was led in training, s
/// (`cdpr_oac::lead`; absent: 0, the position as measured).
pub const META_OBSTACLE_LEAD: &str = "cdpr.obstacle_lead_s";
/// Metadata key: the choice of passing over the policy was trained with, JSON of
/// `cdpr_oac::over::OverConfig` (absent: none, the target stays level).
pub const META_OVER_CHOICE: &str = "cdpr.over_choice";
/// Metadata key: the training configuration, JSON.
pub const META_TRAINING: &str = "cdpr.training_config";
/// Input name of the contract.
pub const INPUT: &str = "state";
/// Output name of the contract.
pub const OUTPUT: &str = "action";

fn tensor(name: &str, dims: &[usize], data: &[f32]) -> pb::TensorProto {
    pb::TensorProto {
        name: name.to_string(),
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: DataType::Float as i32,
        float_data: data.to_vec(),
        ..Default::default()
    }
}

fn value_info(name: &str, width: usize) -> pb::ValueInfoProto {
    let dim = |v| Dimension {
        value: Some(v),
        ..Default::default()
    };
    pb::ValueInfoProto {
        name: name.to_string(),
        r#type: Some(pb::TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: DataType::Float as i32,
                shape: Some(pb::TensorShapeProto {
                    dim: vec![
                        dim(dimension::Value::DimParam("N".into())),
                        dim(dimension::Value::DimValue(width as i64)),
                    ],
                }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

fn attr_int(name: &str, v: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.to_string(),
        r#type: pb::attribute_proto::AttributeType::Int as i32,
        i: v,
        ..Default::default()
    }
}

fn node(
    op: &str,
    name: &str,
    inputs: &[&str],
    output: &str,
    attribute: Vec<pb::AttributeProto>,
) -> pb::NodeProto {
    pb::NodeProto {
        op_type: op.to_string(),
        name: name.to_string(),
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.to_string()],
        attribute,
        ..Default::default()
    }
}

struct Builder {
    nodes: Vec<pb::NodeProto>,
    init: Vec<pb::TensorProto>,
}

impl Builder {
    fn gemm(&mut self, name: &str, x: &str, l: &Dense) -> String {
        let (w, b, y) = (
            format!("{name}.w"),
            format!("{name}.b"),
            format!("{name}.y"),
        );
        self.init.push(tensor(&w, &[l.d_in, l.d_out], &l.w));
        self.init.push(tensor(&b, &[l.d_out], &l.b));
        self.nodes
            .push(node("Gemm", name, &[x, &w, &b], &y, vec![]));
        y
    }

    fn unary(&mut self, op: &str, name: &str, x: &str, attrs: Vec<pb::AttributeProto>) -> String {
        let y = format!("{name}.y");
        self.nodes.push(node(op, name, &[x], &y, attrs));
        y
    }

    fn binary_const(&mut self, op: &str, name: &str, x: &str, dims: &[usize], c: &[f32]) -> String {
        let (k, y) = (format!("{name}.c"), format!("{name}.y"));
        self.init.push(tensor(&k, dims, c));
        self.nodes.push(node(op, name, &[x, &k], &y, vec![]));
        y
    }

    fn binary(&mut self, op: &str, name: &str, a: &str, b: &str, out: &str) -> String {
        self.nodes.push(node(op, name, &[a, b], out, vec![]));
        out.to_string()
    }
}

/// Encodes `w` as an ONNX model; `metadata` entries are added after the contract's own.
pub fn export(
    w: &PolicyWeights,
    decision_periods: u32,
    training_config_json: &str,
    metadata: &[(&str, String)],
) -> Result<Vec<u8>, WeightsError> {
    w.check()?;
    let mut g = Builder {
        nodes: Vec::new(),
        init: Vec::new(),
    };
    let c = g.binary_const(
        "Sub",
        "normalise_offset",
        INPUT,
        &[STATE_DIM],
        &w.normaliser.offset,
    );
    let x = g.binary_const(
        "Mul",
        "normalise_scale",
        &c,
        &[STATE_DIM],
        &w.normaliser.inv_scale,
    );
    let h = g.gemm("attention_1", &x, &w.attention_1);
    let h = g.unary("Relu", "attention_1_relu", &h, vec![]);
    let logits = g.gemm("attention_2", &h, &w.attention_2);
    let soft = g.unary(
        "Softmax",
        "attention_softmax",
        &logits,
        vec![attr_int("axis", 1)],
    );
    let gain = g.binary_const("Mul", "attention_gain", &soft, &[1], &[ATTENTION_GAIN]);
    let mut z = g.binary("Mul", "attention_apply", &x, &gain, "attended");
    for (k, l) in w.features.iter().enumerate() {
        let y = g.gemm(&format!("features_{k}"), &z, l);
        z = g.unary("Relu", &format!("features_{k}_relu"), &y, vec![]);
    }
    let m = g.gemm("mean", &z, &w.mean);
    let t = g.unary("Tanh", "squash", &m, vec![]);
    g.init
        .push(tensor("action_scale.c", &[1], &[w.action_scale_mps]));
    g.nodes.push(node(
        "Mul",
        "action_scale",
        &[&t, "action_scale.c"],
        OUTPUT,
        vec![],
    ));

    let mut props = vec![
        (META_LAYOUT.to_string(), STATE_LAYOUT_VERSION.to_string()),
        (META_DECISION.to_string(), decision_periods.to_string()),
        (META_TRAINING.to_string(), training_config_json.to_string()),
    ];
    props.extend(metadata.iter().map(|(k, v)| (k.to_string(), v.clone())));
    let model = pb::ModelProto {
        ir_version: 8,
        opset_import: vec![pb::OperatorSetIdProto {
            domain: String::new(),
            version: 13,
        }],
        producer_name: "cdpr-train".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: "CDPR obstacle-avoidance policy (SAC, deterministic): state [N,28] in metres \
                     (F_M, layout cdpr_oac::state) -> action [N,8] in m/s"
            .into(),
        graph: Some(pb::GraphProto {
            name: "oac_policy".into(),
            node: g.nodes,
            initializer: g.init,
            input: vec![value_info(INPUT, STATE_DIM)],
            output: vec![value_info(OUTPUT, ACTION_DIM)],
            ..Default::default()
        }),
        metadata_props: props
            .into_iter()
            .map(|(key, value)| pb::StringStringEntryProto { key, value })
            .collect(),
        ..Default::default()
    };
    Ok(model.encode_to_vec())
}

/// The metadata entries of an ONNX file.
pub fn read_metadata(bytes: &[u8]) -> Result<Vec<(String, String)>, OnnxError> {
    let m = pb::ModelProto::decode(bytes)?;
    Ok(m.metadata_props
        .into_iter()
        .map(|e| (e.key, e.value))
        .collect())
}

/// A file [`export`] wrote, read back: its weights and its metadata entries.
#[derive(Debug, Clone, PartialEq)]
pub struct Imported {
    /// The policy's numbers.
    pub weights: PolicyWeights,
    /// Every metadata entry, in the file's order.
    pub metadata: Vec<(String, String)>,
}

impl Imported {
    /// The value of metadata entry `key`.
    pub fn meta(&self, key: &str) -> Option<&str> {
        lookup(&self.metadata, key)
    }
}

fn lookup<'a>(metadata: &'a [(String, String)], key: &str) -> Option<&'a str> {
    metadata
        .iter()
        .find(|(k, _)| k == key)
        .map(|(_, v)| v.as_str())
}

/// Reads back a file that [`export`] wrote: the inverse of [`export`]. A graph of any other
/// structure (another exporter, edited nodes, weights stored otherwise) is refused rather than
/// guessed at: the imported weights, exported again with the same metadata, must give the same
/// nodes, and every number must be where `export` puts it.
pub fn import(bytes: &[u8]) -> Result<Imported, OnnxError> {
    let m = pb::ModelProto::decode(bytes)?;
    let g = m.graph.as_ref().ok_or(OnnxError::NoGraph)?;
    let find = |name: &str| -> Result<&pb::TensorProto, OnnxError> {
        g.initializer
            .iter()
            .find(|t| t.name == name)
            .ok_or_else(|| OnnxError::MissingInitializer(name.to_string()))
    };
    let floats = |name: &str, dims: &[usize]| -> Result<Vec<f32>, OnnxError> {
        let t = find(name)?;
        let want: Vec<i64> = dims.iter().map(|&d| d as i64).collect();
        let n: usize = dims.iter().product();
        if t.data_type != DataType::Float as i32 || t.dims != want || t.float_data.len() != n {
            return Err(OnnxError::Initializer {
                name: name.to_string(),
                dims: t.dims.clone(),
                floats: t.float_data.len(),
                expected: want,
            });
        }
        Ok(t.float_data.clone())
    };
    let dense = |name: &str| -> Result<Dense, OnnxError> {
        let t = find(&format!("{name}.w"))?;
        let (d_in, d_out) = match t.dims[..] {
            [i, o] if i > 0 && o > 0 => (i as usize, o as usize),
            _ => {
                return Err(OnnxError::Initializer {
                    name: format!("{name}.w"),
                    dims: t.dims.clone(),
                    floats: t.float_data.len(),
                    expected: vec![],
                });
            }
        };
        Ok(Dense {
            d_in,
            d_out,
            w: floats(&format!("{name}.w"), &[d_in, d_out])?,
            b: floats(&format!("{name}.b"), &[d_out])?,
        })
    };
    let features = (0..)
        .map(|k| format!("features_{k}"))
        .take_while(|n| find(&format!("{n}.w")).is_ok())
        .map(|n| dense(&n))
        .collect::<Result<Vec<_>, _>>()?;
    let weights = PolicyWeights {
        normaliser: crate::weights::Normaliser {
            offset: floats("normalise_offset.c", &[STATE_DIM])?,
            inv_scale: floats("normalise_scale.c", &[STATE_DIM])?,
        },
        attention_1: dense("attention_1")?,
        attention_2: dense("attention_2")?,
        features,
        mean: dense("mean")?,
        action_scale_mps: floats("action_scale.c", &[1])?[0],
    };
    weights.check()?;
    if floats("attention_gain.c", &[1])? != [ATTENTION_GAIN] {
        return Err(OnnxError::AttentionGain);
    }
    let metadata: Vec<(String, String)> = m
        .metadata_props
        .iter()
        .map(|e| (e.key.clone(), e.value.clone()))
        .collect();
    let decision =
        lookup(&metadata, META_DECISION).ok_or(OnnxError::MissingMetadata(META_DECISION))?;
    let decision: u32 = decision.parse().map_err(|_| OnnxError::BadMetadata {
        key: META_DECISION,
        value: decision.to_string(),
    })?;
    let training =
        lookup(&metadata, META_TRAINING).ok_or(OnnxError::MissingMetadata(META_TRAINING))?;
    let again = pb::ModelProto::decode(&export(&weights, decision, training, &[])?[..])?;
    let same = again
        .graph
        .is_some_and(|a| a.node == g.node && a.input == g.input && a.output == g.output);
    if !same {
        return Err(OnnxError::ForeignGraph);
    }
    Ok(Imported { weights, metadata })
}
