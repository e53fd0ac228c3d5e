//! The `cdpr-sim` command line, run as a separate process.

use std::io::Write;
use std::process::{Command, Stdio};

use cdpr_oac::geometry::lowest_point_in_balls;
use glam::DVec3;

fn cdpr_sim(args: &[&str], stdin: &str) -> std::process::Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cdpr-sim"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn cdpr-sim");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    child.wait_with_output().unwrap()
}

/// Random anchor sets around the origin: spreads from 0.1 to 0.55 m, heights 0.8 to 1.0 m,
/// skewed; only the feasible ones are kept.
fn random_cases(n: usize, seed: u64) -> Vec<[DVec3; 4]> {
    let mut state = seed;
    let mut rnd = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut out = Vec::new();
    while out.len() < n {
        let case: [DVec3; 4] = std::array::from_fn(|i| {
            let a = std::f64::consts::FRAC_PI_4
                + i as f64 * std::f64::consts::FRAC_PI_2
                + (rnd() - 0.5) * 0.9;
            let r = 0.1 + 0.45 * rnd();
            DVec3::new(r * a.cos(), r * a.sin(), 0.8 + 0.2 * rnd())
        });
        if lowest_point_in_balls(&case, 0.7).is_some() {
            out.push(case);
        }
    }
    out
}

#[test]
fn equilibrium_matches_the_lowest_point_inside_the_spheres() {
    let cases = random_cases(40, 11);
    let input = serde_json::to_string(
        &cases
            .iter()
            .map(|c| c.map(|a| a.to_array()))
            .collect::<Vec<_>>(),
    )
    .unwrap();
    let out = cdpr_sim(&["equilibrium"], &input);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let settled: Vec<[f64; 3]> = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(settled.len(), cases.len());
    let mut slack_cases = 0;
    for (c, p) in cases.iter().zip(&settled) {
        let reference = lowest_point_in_balls(c, 0.7).unwrap();
        let got = DVec3::from_array(*p);
        assert!(
            (got - reference).length() < 1e-3,
            "{c:?}: {got} vs {reference}"
        );
        slack_cases += c.iter().any(|a| (reference - *a).length() < 0.7 - 1e-3) as u32;
    }
    assert!(
        slack_cases > 0,
        "the sample should include configurations with a slack cable"
    );
}

#[test]
fn equilibrium_refuses_bad_input_with_a_clear_message() {
    for (input, expect) in [
        ("not json", "not JSON"),
        ("{}", "JSON array of cases"),
        (
            "[[[0,0,0.9],[1,0,0.9],[0,1,0.9]]]",
            "case 0: expected an array of exactly four anchors",
        ),
        (
            "[[[0,0,0.9],[1,0,0.9],[0,1,0.9],[1,\"x\",0.9]]]",
            "case 0, anchor 3",
        ),
        (
            "[[[0,0,0.9],[3,0,0.9],[0,3,0.9],[3,3,0.9]]]",
            "case 0: no point lies within",
        ),
    ] {
        let out = cdpr_sim(&["equilibrium"], input);
        assert!(!out.status.success(), "{input} was accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(expect), "{input}: {err}");
    }
}

#[test]
fn bench_prints_control_periods_per_second() {
    let out = cdpr_sim(&["bench", "--periods", "2000"], "");
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["control_periods_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(v["substeps_per_period"], 20);
}

#[test]
fn run_reports_a_missing_scenario_by_name() {
    let out = cdpr_sim(&["run", "/nonexistent/x.toml"], "");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/x.toml"));
}
