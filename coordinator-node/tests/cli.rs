//! The `cdpr-coordinator` binary refuses bad arguments with a clear message.

use std::process::Command;

fn coordinator(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cdpr-coordinator"))
        .args(args)
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .output()
        .expect("spawn cdpr-coordinator")
}

#[test]
fn refuses_bad_arguments() {
    let out = coordinator(&["scenarios/straight.toml", "--controller", "magic"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("expected ttc, apf, detour or sac"));
    // A policy file that is missing or not a policy is refused before the node joins the
    // network, with the file's name.
    let out = coordinator(&[
        "scenarios/straight.toml",
        "--controller",
        "sac",
        "--model",
        "/nonexistent/oac.onnx",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/oac.onnx"));
    let out = coordinator(&[
        "scenarios/straight.toml",
        "--controller",
        "sac",
        "--model",
        "scenarios/straight.toml",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("scenarios/straight.toml") && err.contains("not"),
        "{err}"
    );
    let out = coordinator(&["scenarios/nope.toml"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("scenarios/nope.toml"));
    let out = coordinator(&["scenarios/straight.toml", "--prefix", "bad/*"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not usable"));
}
