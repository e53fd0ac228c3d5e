//! The `cdpr-base-agent` binary refuses a bad id or configuration with a clear message.

use std::process::Command;

fn agent(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cdpr-base-agent"))
        .args(args)
        .output()
        .expect("spawn cdpr-base-agent")
}

#[test]
fn refuses_a_bad_id_or_configuration() {
    let out = agent(&["--id", "7"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("base id must be 1..=4, got 7"));
    let out = agent(&[]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no base id"));
    let out = agent(&["--id", "1", "--config", "/nonexistent/robot.toml"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/robot.toml"));
}
