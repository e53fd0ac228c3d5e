//! The `cdpr` command line, run as a separate process.

use std::process::Command;

fn cdpr(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cdpr"))
        .args(args)
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .output()
        .expect("spawn cdpr")
}

#[test]
fn run_writes_summary_plot_trace_and_telemetry() {
    let dir = std::env::temp_dir().join(format!("cdpr-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = |n: &str| dir.join(n).to_string_lossy().into_owned();
    let out = cdpr(&[
        "run",
        "scenarios/straight.toml",
        "--in-process",
        "--controller",
        "ttc",
        "--summary",
        &f("s.json"),
        "--plot",
        &f("p.svg"),
        "--trace",
        &f("t.json"),
        "--telemetry",
        &f("tel.jsonl"),
        "--quiet",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(f("s.json")).unwrap()).unwrap();
    assert_eq!(
        summary,
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    );
    for key in [
        "scenario",
        "mode",
        "controller",
        "duration_s",
        "collisions",
        "min_clearance_m",
        "tracking_rms_m",
        "max_cross_track_m",
        "final_error_m",
        "reached_goal",
        "time_to_goal_s",
        "max_base_speed_mps",
        "mp_passed_over_obstacle",
        "slack_cable_periods",
        "ttc_infeasible_periods",
        "shield_active_periods",
        "shield_infeasible_periods",
        "shield_max_correction_mps",
        "shield_mean_correction_mps",
        "recovery_periods",
    ] {
        assert!(summary.get(key).is_some(), "summary lacks {key}");
    }
    assert_eq!(summary["mode"], "in-process");
    assert_eq!(summary["controller"], "ttc");
    let svg = std::fs::read_to_string(f("p.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("Top view") && svg.contains("Side view"));
    let trace: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(f("t.json")).unwrap()).unwrap();
    assert_eq!(trace.len(), 3000); // 60 s at 50 Hz
    let tel = std::fs::read_to_string(f("tel.jsonl")).unwrap();
    assert_eq!(tel.lines().count(), 3000);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn run_needs_a_mode_and_a_readable_scenario() {
    let out = cdpr(&["run", "scenarios/straight.toml"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--in-process"));
    let out = cdpr(&["run", "scenarios/nope.toml", "--in-process"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("scenarios/nope.toml"));
}

#[test]
fn bench_prints_the_timing_figures() {
    let out = cdpr(&[
        "bench",
        "--scenario",
        "scenarios/straight.toml",
        "--network-s",
        "5",
        "--network-rounds",
        "1",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["shield_solved_periods"].as_u64().unwrap() > 0, "{v}");
    // The network figures, with and without a recorder, and the recorder under load.
    let net = &v; // the network figures sit at the top level
    for k in ["e2e_latency_us", "e2e_latency_with_recording_us"] {
        assert!(net[k]["p50"].as_f64().unwrap() > 0.0, "{k}: {net}");
    }
    assert!(net["recording"]["recorded"].as_u64().unwrap() > 0, "{net}");
    assert_eq!(net["recording"]["rounds"], 1, "{net}");
    assert_eq!(
        net["recording"]["recorded"], net["recording"]["received"],
        "every sample received is written: {net}"
    );
    // The recorder as a client of the monitor router, a monitoring client there, the lab
    // topology (root: network namespaces).
    assert_eq!(
        net["recording_via_router"]["recorded"], net["recording_via_router"]["received"],
        "{net}"
    );
    assert!(net["monitored_samples"].as_u64().unwrap() > 0, "{net}");
    // The lab's recorder, a `cdpr record` process at the lab's router.
    let lab = &net["recording_in_the_lab"];
    assert!(lab["recorded"].as_u64().unwrap() > 0, "{net}");
    assert_eq!(lab["recorded"], lab["received"], "{net}");
    assert_eq!(net["secure_runs_failed"], serde_json::json!([]), "{net}");
    for k in [
        "e2e_latency_with_recording_via_router_us",
        "e2e_latency_monitored_us",
        "e2e_latency_lab_us",
        "e2e_latency_lab_with_recording_us",
        "zenoh_fanout_paced_with_listener_us",
    ] {
        assert!(net[k]["p50"].as_f64().unwrap() > 0.0, "{k}: {net}");
    }
    let load = &net["recorder_10_cdprs"];
    assert!(load["published"].as_u64().unwrap() > 0, "{net}");
    assert!(load["recorded"].as_u64().unwrap() > 0, "{net}");
    for k in [
        "ttc_solve_us",
        "coordinator_cycle_us",
        "shield_solve_us",
        "shield_pass_us",
        "coordinator_cycle_with_shield_us",
    ] {
        assert!(v[k]["p50"].as_f64().unwrap() > 0.0);
        assert!(v[k]["p99"].as_f64().unwrap() >= v[k]["p50"].as_f64().unwrap());
    }
}

/// `cdpr` run from a folder that is not the repository: the default policy is the one built
/// into the binary, and a wrong path is an error that names it.
#[test]
fn the_default_policy_runs_from_any_folder_and_a_wrong_path_is_named() {
    let dir = std::env::temp_dir().join(format!("cdpr-anywhere-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/high-obstacle.toml"
    );
    let run = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_cdpr"))
            .args(["run", scenario, "--in-process", "--quiet"])
            .args(extra)
            .current_dir(&dir)
            .output()
            .expect("spawn cdpr")
    };
    let out = run(&[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["controller"], "sac");
    assert_eq!(summary["reached_goal"], true);
    let out = run(&["--model", "models/missing.onnx"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("models/missing.onnx"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// The node binaries run inside `cdpr` (what the launcher starts where they are not installed
/// beside it), and an unknown node is refused with the list of known ones.
#[test]
fn the_nodes_run_inside_cdpr() {
    for (node, usage) in [
        ("cdpr-sim", "Usage: cdpr-sim"),
        ("cdpr-base-agent", "Usage: cdpr-base-agent"),
        ("cdpr-coordinator", "Usage: cdpr-coordinator"),
    ] {
        let out = cdpr(&["exec-node", node, "--help"]);
        assert!(
            out.status.success(),
            "{node}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains(usage), "{node}: {text}");
    }
    let out = cdpr(&["exec-node", "cdpr-nope"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cdpr-coordinator"));
}
