//! Reading an exported file back, and the mean of several policies' weights (a model soup):
//! the same numbers out as in, and members that cannot be averaged refused with the reason.

mod common;

use cdpr_policy::onnx::{self, META_DECISION, META_TRAINING, OnnxError};
use cdpr_policy::{Normaliser, PolicyWeights, SoupError, WeightsError};
use prost::Message;
use tract_onnx::pb;

use common::dense;

fn weights(k: f32) -> PolicyWeights {
    PolicyWeights {
        normaliser: Normaliser::default(),
        attention_1: dense(28, 16, 0.1 + k),
        attention_2: dense(16, 28, 0.2 + k),
        features: vec![dense(28, 32, 0.3 + k), dense(32, 32, 0.4 + k)],
        mean: dense(32, 8, 0.5 + k),
        action_scale_mps: 0.216,
    }
}

#[test]
fn an_export_reads_back_as_the_same_weights_and_metadata() {
    let w = weights(0.0);
    let bytes = onnx::export(&w, 5, "{\"seed\":3}", &[("cdpr.note", "kept".into())]).unwrap();
    let back = onnx::import(&bytes).unwrap();
    assert_eq!(back.weights, w);
    assert_eq!(back.meta(META_DECISION), Some("5"));
    assert_eq!(back.meta(META_TRAINING), Some("{\"seed\":3}"));
    assert_eq!(back.meta("cdpr.note"), Some("kept"));
    assert_eq!(back.meta("cdpr.absent"), None);
}

fn edited(bytes: &[u8], f: impl FnOnce(&mut pb::GraphProto)) -> Vec<u8> {
    let mut m = pb::ModelProto::decode(bytes).unwrap();
    f(m.graph.as_mut().unwrap());
    m.encode_to_vec()
}

#[test]
fn a_graph_other_than_the_exporters_is_not_read_back() {
    let good = onnx::export(&weights(0.0), 5, "{}", &[]).unwrap();
    let e = onnx::import(b"not protobuf \xff\xfe").unwrap_err();
    assert!(matches!(e, OnnxError::Decode(_)), "{e}");

    let relu_to_sigmoid = edited(&good, |g| {
        let n = g.node.iter_mut().find(|n| n.op_type == "Relu").unwrap();
        n.op_type = "Sigmoid".into();
    });
    let e = onnx::import(&relu_to_sigmoid).unwrap_err();
    assert_eq!(e, OnnxError::ForeignGraph);

    let no_mean_bias = edited(&good, |g| g.initializer.retain(|t| t.name != "mean.b"));
    let e = onnx::import(&no_mean_bias).unwrap_err();
    assert_eq!(e, OnnxError::MissingInitializer("mean.b".into()));

    let raw_data = edited(&good, |g| {
        let t = g
            .initializer
            .iter_mut()
            .find(|t| t.name == "mean.w")
            .unwrap();
        t.raw_data = t.float_data.iter().flat_map(|x| x.to_le_bytes()).collect();
        t.float_data.clear();
    });
    let e = onnx::import(&raw_data).unwrap_err();
    assert!(
        matches!(&e, OnnxError::Initializer { name, floats: 0, .. } if name == "mean.w"),
        "{e}"
    );

    let nan = edited(&good, |g| {
        let t = g
            .initializer
            .iter_mut()
            .find(|t| t.name == "features_0.b")
            .unwrap();
        t.float_data[3] = f32::NAN;
    });
    let e = onnx::import(&nan).unwrap_err();
    assert_eq!(
        e,
        OnnxError::Weights(WeightsError::NotFinite {
            layer: "features[0]".into()
        })
    );
}

#[test]
fn the_mean_of_policies_is_the_mean_of_their_weights() {
    let (a, b, c) = (weights(0.0), weights(0.7), weights(1.9));
    assert_eq!(PolicyWeights::mean(std::slice::from_ref(&a)).unwrap(), a);
    let m = PolicyWeights::mean(&[a.clone(), b.clone(), c.clone()]).unwrap();
    let pairs = [
        (
            &m.attention_1,
            [&a.attention_1, &b.attention_1, &c.attention_1],
        ),
        (
            &m.features[1],
            [&a.features[1], &b.features[1], &c.features[1]],
        ),
        (&m.mean, [&a.mean, &b.mean, &c.mean]),
    ];
    for (got, of) in pairs {
        for i in 0..got.w.len() {
            let want = (of[0].w[i] + of[1].w[i] + of[2].w[i]) / 3.0;
            assert!(
                (got.w[i] - want).abs() < 1e-7,
                "w[{i}]: {} vs {want}",
                got.w[i]
            );
        }
        for i in 0..got.b.len() {
            let want = (of[0].b[i] + of[1].b[i] + of[2].b[i]) / 3.0;
            assert!(
                (got.b[i] - want).abs() < 1e-7,
                "b[{i}]: {} vs {want}",
                got.b[i]
            );
        }
    }
    assert_eq!(m.normaliser, a.normaliser);
    assert_eq!(m.action_scale_mps, a.action_scale_mps);
    // Not the mean of the members' actions: the layers are non-linear.
    let s: [f32; 28] = std::array::from_fn(|k| (k as f32 * 0.3).sin());
    let mean_of_actions: Vec<f32> = (0..8)
        .map(|k| (a.forward(&s)[k] + b.forward(&s)[k] + c.forward(&s)[k]) / 3.0)
        .collect();
    assert!(
        m.forward(&s)
            .iter()
            .zip(&mean_of_actions)
            .any(|(x, y)| (x - y).abs() > 1e-4)
    );
}

#[test]
fn policies_that_cannot_be_averaged_are_refused_with_the_reason() {
    let a = weights(0.0);
    let e = PolicyWeights::mean(&[]).unwrap_err();
    assert_eq!(e, SoupError::NoMembers);

    let mut wider = weights(0.3);
    wider.features[1] = dense(32, 40, 0.4);
    wider.mean = dense(40, 8, 0.5);
    let e = PolicyWeights::mean(&[a.clone(), wider]).unwrap_err();
    assert!(matches!(e, SoupError::Layers { member: 1, .. }), "{e}");

    let mut gained = weights(0.3);
    gained.action_scale_mps = 0.2;
    let e = PolicyWeights::mean(&[a.clone(), gained]).unwrap_err();
    assert!(matches!(e, SoupError::ActionScale { member: 1, .. }), "{e}");

    let mut renormalised = weights(0.3);
    renormalised.normaliser.inv_scale[0] = 2.0;
    let e = PolicyWeights::mean(&[a.clone(), renormalised]).unwrap_err();
    assert_eq!(e, SoupError::Normalisation { member: 1 });

    let mut broken = weights(0.3);
    broken.mean.b.pop();
    let e = PolicyWeights::mean(&[a, broken]).unwrap_err();
    assert!(
        matches!(
            &e,
            SoupError::Invalid { member: 1, source: WeightsError::LayerSize { layer, .. } } if layer == "mean"
        ),
        "{e}"
    );
}
