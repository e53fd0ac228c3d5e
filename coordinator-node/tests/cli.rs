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
    assert!(String::from_utf8_lossy(&out.stderr).contains("expected ttc or apf"));
    let out = coordinator(&["scenarios/nope.toml"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("scenarios/nope.toml"));
    let out = coordinator(&["scenarios/straight.toml", "--prefix", "bad/*"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not usable"));
}
