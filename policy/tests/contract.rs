//! A file that breaks the ONNX contract is refused with a message that says why.

mod common;

use std::path::Path;

use cdpr_policy::onnx::{self, META_LAYOUT};
use cdpr_policy::{Normaliser, PolicyError, PolicyWeights, SacPolicy};
use prost::Message;
use tract_onnx::pb;

use common::dense;

fn weights() -> PolicyWeights {
    PolicyWeights {
        normaliser: Normaliser::default(),
        attention_1: dense(28, 16, 0.1),
        attention_2: dense(16, 28, 0.2),
        features: vec![dense(28, 32, 0.3), dense(32, 32, 0.4)],
        mean: dense(32, 8, 0.5),
        action_scale_mps: 0.2,
    }
}

#[test]
fn a_good_export_loads_and_matches_the_reference() {
    let w = weights();
    let bytes = onnx::export(&w, 3, "{\"seed\":1}", &[("cdpr.note", "test".into())]).unwrap();
    let mut p = SacPolicy::from_bytes(&bytes, Path::new("good.onnx")).unwrap();
    assert_eq!(p.decision_periods(), 3);
    assert_eq!(p.training_config(), Some("{\"seed\":1}"));
    let s: [f32; 28] = std::array::from_fn(|k| (k as f32 * 0.3).sin());
    let a = p.act(&s).unwrap();
    let r = w.forward(&s);
    for k in 0..8 {
        assert!((a[k] - r[k]).abs() < 1e-6, "{a:?} vs {r:?}");
        assert!(a[k].abs() <= 0.2);
    }
}

#[test]
fn a_missing_file_is_named() {
    let e = SacPolicy::load(Path::new("/nonexistent/oac.onnx")).unwrap_err();
    assert!(matches!(e, PolicyError::Read { .. }));
    assert!(e.to_string().contains("/nonexistent/oac.onnx"), "{e}");
}

#[test]
fn garbage_is_not_a_model() {
    let e = SacPolicy::from_bytes(b"definitely not protobuf \xff\xfe", Path::new("junk.onnx"))
        .unwrap_err();
    assert!(
        matches!(e, PolicyError::Model { .. } | PolicyError::Metadata { .. }),
        "{e}"
    );
}

fn with_metadata(bytes: &[u8], f: impl FnOnce(&mut Vec<pb::StringStringEntryProto>)) -> Vec<u8> {
    let mut m = pb::ModelProto::decode(bytes).unwrap();
    f(&mut m.metadata_props);
    m.encode_to_vec()
}

#[test]
fn another_state_layout_is_refused() {
    let good = onnx::export(&weights(), 1, "{}", &[]).unwrap();
    let bad = with_metadata(&good, |props| {
        for p in props.iter_mut().filter(|p| p.key == META_LAYOUT) {
            p.value = "999".into();
        }
    });
    let e = SacPolicy::from_bytes(&bad, Path::new("old.onnx")).unwrap_err();
    assert!(matches!(e, PolicyError::Metadata { .. }));
    assert!(e.to_string().contains("layout version 999"), "{e}");
    let none = with_metadata(&good, |props| props.retain(|p| p.key != META_LAYOUT));
    let e = SacPolicy::from_bytes(&none, Path::new("foreign.onnx")).unwrap_err();
    assert!(e.to_string().contains("not a CDPR policy export"), "{e}");
}

#[test]
fn a_graph_of_the_wrong_width_is_refused() {
    // A valid ONNX graph that maps [N, 28] to [N, 6].
    let good = onnx::export(&weights(), 1, "{}", &[]).unwrap();
    let mut m = pb::ModelProto::decode(&good[..]).unwrap();
    let g = m.graph.as_mut().unwrap();
    let w = dense(28, 6, 0.9);
    g.initializer = vec![
        pb::TensorProto {
            name: "w".into(),
            dims: vec![28, 6],
            data_type: pb::tensor_proto::DataType::Float as i32,
            float_data: w.w.clone(),
            ..Default::default()
        },
        pb::TensorProto {
            name: "b".into(),
            dims: vec![6],
            data_type: pb::tensor_proto::DataType::Float as i32,
            float_data: w.b.clone(),
            ..Default::default()
        },
    ];
    g.node = vec![pb::NodeProto {
        op_type: "Gemm".into(),
        input: vec!["state".into(), "w".into(), "b".into()],
        output: vec!["action".into()],
        ..Default::default()
    }];
    // Leave the declared output shape open so that only the computed one speaks.
    g.output[0].r#type = None;
    let e = SacPolicy::from_bytes(&m.encode_to_vec(), Path::new("six.onnx")).unwrap_err();
    assert!(matches!(e, PolicyError::Shape { .. }), "{e}");
    assert!(e.to_string().contains("six.onnx"), "{e}");
}

#[test]
fn weights_of_the_wrong_shape_are_not_exported() {
    let mut w = weights();
    w.mean = dense(32, 6, 0.5);
    assert!(onnx::export(&w, 1, "{}", &[]).is_err());
    let mut w = weights();
    w.features[1].w.pop();
    assert!(onnx::export(&w, 1, "{}", &[]).is_err());
    let mut w = weights();
    w.attention_1.w[3] = f32::NAN;
    assert!(onnx::export(&w, 1, "{}", &[]).is_err());
}

#[test]
fn the_obstacle_lead_is_read_from_the_file_and_a_bad_one_refused() {
    use cdpr_coordinator::avoidance::AvoidanceController;
    use onnx::META_OBSTACLE_LEAD;
    let plain = onnx::export(&weights(), 1, "{}", &[]).unwrap();
    let p = SacPolicy::from_bytes(&plain, Path::new("plain.onnx")).unwrap();
    assert_eq!(p.obstacle_lead_s(), 0.0);
    let led = onnx::export(&weights(), 1, "{}", &[(META_OBSTACLE_LEAD, "0.5".into())]).unwrap();
    let p = SacPolicy::from_bytes(&led, Path::new("led.onnx")).unwrap();
    assert_eq!(p.obstacle_lead_s(), 0.5);
    // The controller asks the coordinator for the same lead.
    assert_eq!(
        cdpr_policy::SacController::new(p, 0.2).obstacle_lead_s(),
        0.5
    );
    for bad in ["-0.1", "NaN", "inf", "9", "soon"] {
        let bytes = onnx::export(&weights(), 1, "{}", &[(META_OBSTACLE_LEAD, bad.into())]).unwrap();
        let e = SacPolicy::from_bytes(&bytes, Path::new("bad-lead.onnx")).unwrap_err();
        assert!(matches!(e, PolicyError::Metadata { .. }), "{bad}: {e}");
        assert!(e.to_string().contains(META_OBSTACLE_LEAD), "{e}");
    }
}

#[test]
fn the_choice_of_passing_over_is_read_from_the_file_and_a_bad_one_refused() {
    use cdpr_coordinator::avoidance::AvoidanceController;
    use cdpr_oac::over::OverConfig;
    use onnx::META_OVER_CHOICE;
    let plain = onnx::export(&weights(), 1, "{}", &[]).unwrap();
    let p = SacPolicy::from_bytes(&plain, Path::new("plain.onnx")).unwrap();
    assert_eq!(p.over_choice(), None);
    let cfg = OverConfig {
        commit_m: 0.5,
        ..OverConfig::default()
    };
    let json = serde_json::to_string(&cfg).unwrap();
    let told = onnx::export(&weights(), 1, "{}", &[(META_OVER_CHOICE, json)]).unwrap();
    let p = SacPolicy::from_bytes(&told, Path::new("told.onnx")).unwrap();
    assert_eq!(p.over_choice(), Some(&cfg));
    // The controller asks the coordinator to make the same choice.
    assert_eq!(
        cdpr_policy::SacController::new(p, 0.2).over_choice(),
        Some(cfg)
    );
    for bad in ["{", "{\"commit_m\": -1}", "{\"height\": 3}", "3"] {
        let bytes = onnx::export(&weights(), 1, "{}", &[(META_OVER_CHOICE, bad.into())]).unwrap();
        let e = SacPolicy::from_bytes(&bytes, Path::new("bad-over.onnx")).unwrap_err();
        assert!(matches!(e, PolicyError::Metadata { .. }), "{bad}: {e}");
        assert!(e.to_string().contains(META_OVER_CHOICE), "{e}");
    }
}
