//! The committed learned policy (`models/oac.onnx`): its evaluation success rate must not drop
//! (a change to the sim or the state that breaks the policy fails here), and it avoids the
//! obstacles of the shipped and of unlisted scenarios inside the full coordinator (TTC + SAC +
//! fusion), with tract running the ONNX file as on the robot.

use std::path::{Path, PathBuf};

use cdpr_closed_loop::run_with;
use cdpr_coordinator::ControllerKind;
use cdpr_policy::{PolicyWeights, SacController, SacPolicy, onnx};
use cdpr_proto::params::Params;
use cdpr_sim::run::Summary;
use cdpr_tests::{inline, offset_low, shipped};
use cdpr_train::TrainConfig;
use cdpr_train::deploy::{CoordinatorEval, DeployConfig, ScenarioMix, evaluate_in_coordinator};
use cdpr_train::env::EnvConfig;
use cdpr_train::eval::{ApfController, PolicyController, evaluate};

fn model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/oac.onnx")
}

fn env_config(p: &SacPolicy) -> EnvConfig {
    let json = p
        .training_config()
        .expect("the model records its training configuration");
    serde_json::from_str::<TrainConfig>(json)
        .expect("a TrainConfig")
        .env
}

/// Asserts that `file` is the mean of the weights of the members its record
/// (`<file>.soup.json`) names (`cdpr soup`), not a file edited by hand or left from another run.
fn assert_soup_of_recorded_members(file: &str) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let file = root.join(file);
    let record_path = file.with_extension("soup.json");
    let record: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&record_path)
            .unwrap_or_else(|e| panic!("{}: {e}", record_path.display())),
    )
    .expect("JSON");
    let members: Vec<PolicyWeights> = record["members"]
        .as_array()
        .expect("a list of members")
        .iter()
        .map(|m| {
            let p = root.join(m["file"].as_str().expect("a member's file"));
            let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            onnx::import(&bytes)
                .expect("a member cdpr-train exported")
                .weights
        })
        .collect();
    assert!(members.len() >= 2, "{} members", members.len());
    let soup = onnx::import(&std::fs::read(&file).unwrap()).expect("a soup cdpr soup wrote");
    assert_eq!(
        soup.weights,
        PolicyWeights::mean(&members).unwrap(),
        "{}",
        file.display()
    );
}

/// The committed file is the soup its record says, and so is the first generation its
/// members were fine-tuned from (`docs/LEARNING.md`, "The committed policy").
#[test]
fn the_committed_policy_is_the_soup_of_its_recorded_members() {
    assert_soup_of_recorded_members("models/oac.onnx");
    assert_soup_of_recorded_members("models/soup/generation1.onnx");
}

/// 200 seeded episodes that neither training nor its evaluations used.
#[test]
fn the_committed_policy_keeps_its_success_rate() {
    let policy = SacPolicy::load(&model()).expect("models/oac.onnx loads");
    let cfg = env_config(&policy);
    let params = Params::default();
    let mut sac = PolicyController {
        decision_periods: policy.decision_periods(),
        policy,
        name: "sac".into(),
    };
    let (report, _) = evaluate(&mut sac, &cfg, &params, 200, 20_261_214, 50, |_, _| {});
    eprintln!("sac: {report:?}");
    assert!(
        report.success_rate >= 0.95,
        "success rate {} < 0.95: {report:#?}",
        report.success_rate
    );
    let (apf, _) = evaluate(
        &mut ApfController::new(&params),
        &cfg,
        &params,
        200,
        20_261_214,
        50,
        |_, _| {},
    );
    eprintln!("apf: {apf:?}");
    assert!(
        report.success_rate > apf.success_rate,
        "sac {report:?} vs apf {apf:?}"
    );
}

fn with_sac(s: &cdpr_proto::scenario::Scenario) -> Summary {
    let c = SacController::load(&model(), s.params.robot.v_max_mps).expect("model loads");
    run_with(s, Some(Box::new(c)), false, |_| {})
        .unwrap()
        .summary
}

/// The paper's two experiments inside the full coordinator: over the low obstacle once it has
/// stopped (the choice of passing over, `cdpr_oac::over`, raises the policy's target over it)
/// and round the high one, without contact, reaching the goal.
#[test]
fn sac_passes_over_the_low_obstacle_and_round_the_high_one() {
    for (name, over) in [("low-obstacle", true), ("high-obstacle", false)] {
        let s = with_sac(&shipped(name));
        assert_eq!(s.total_collisions(), 0, "{name}: {s:#?}");
        assert!(s.reached_goal, "{name}: {s:#?}");
        assert_eq!(s.mp_passed_over_obstacle, over, "{name}: {s:#?}");
    }
}

#[test]
fn sac_avoids_obstacles_in_unlisted_scenarios() {
    let offset_low = offset_low();
    let diagonal_tall = inline(
        r#"
name = "diagonal-tall"
duration_s = 90.0
[initial]
mp_xy = [0.0, 0.0]
[trajectory]
waypoints = [[0.0, 0.0], [2.5, 2.5]]
speed_mps = 0.06
[[obstacles]]
diameter_m = 0.36
height_m = 0.7
path = [{ t_s = 0.0, xy = [2.2, 0.4] }, { t_s = 8.0, xy = [1.3, 1.25] }]
"#,
    );
    // Low obstacles standing from the start on a diagonal path, and walking in late across a
    // path along +y: both passed over.
    let diagonal_low = cdpr_tests::diagonal_low_standing();
    let late_low = inline(
        r#"
name = "late-low"
duration_s = 80.0
[initial]
mp_xy = [0.0, 0.0]
[trajectory]
waypoints = [[0.0, 0.0], [0.0, 3.0]]
speed_mps = 0.06
[[obstacles]]
diameter_m = 0.28
height_m = 0.30
path = [{ t_s = 0.0, xy = [-1.2, 1.6] }, { t_s = 6.0, xy = [-1.2, 1.6] }, { t_s = 14.0, xy = [0.05, 1.6] }]
"#,
    );
    // `offset_low` stops 0.12 m off the path, too far beside the line to the target beyond it
    // for the choice: gone round.
    let cases = [
        (offset_low, false),
        (diagonal_tall, false),
        (diagonal_low, true),
        (late_low, true),
    ];
    for (s, over) in cases {
        let out = with_sac(&s);
        assert_eq!(out.total_collisions(), 0, "{}: {out:#?}", s.name);
        assert!(out.reached_goal, "{}: {out:#?}", s.name);
        assert_eq!(out.mp_passed_over_obstacle, over, "{}: {out:#?}", s.name);
    }
}

/// Twenty random scenarios like the paper's experiments (a straight path at 0.06 m/s, an
/// obstacle of the training ranges that stops on it, half of them moving in first) through the
/// full coordinator, the shield off (the learning's own figure): the policy trained with
/// rollouts inside the coordinator reaches the goal without contact in nearly all of them,
/// clearly more often than the APF.
#[test]
fn sac_avoids_random_obstacles_inside_the_coordinator() {
    let params = Params::default();
    let policy = SacPolicy::load(&model()).expect("models/oac.onnx loads");
    let env = env_config(&policy);
    let v_max = params.robot.v_max_mps;
    let sac = |_: &cdpr_proto::scenario::Scenario| {
        Some(
            Box::new(SacController::load(&model(), v_max).expect("model loads"))
                as Box<dyn cdpr_coordinator::avoidance::AvoidanceController>,
        )
    };
    let eval = CoordinatorEval {
        deploy: DeployConfig::default(),
        env,
        mix: ScenarioMix::Paper,
        shield: false,
        gate: true,
        n: 20,
        seed: 20_261_215,
        threads: 2,
    };
    let (report, each) = evaluate_in_coordinator("sac", &sac, &eval, |_, _| {}).unwrap();
    assert!(report.success_rate >= 0.9, "{report:#?} {each:#?}");
    // The report's contacts per kind and time to the goal agree with the scenarios'.
    assert_eq!(report.collision_rate_by_kind.len(), 5, "{report:#?}");
    for (kind, rate) in &report.collision_rate_by_kind {
        let with = each
            .iter()
            .filter(|o| o.contact_periods_by_kind[kind] > 0)
            .count();
        assert_eq!(*rate, with as f64 / each.len() as f64, "{kind}");
    }
    let reached: Vec<f64> = each.iter().filter_map(|o| o.time_to_goal_s).collect();
    assert_eq!(
        reached.len(),
        each.iter().filter(|o| o.reached_goal).count()
    );
    let mean = report
        .mean_time_to_goal_s
        .expect("scenarios reached the goal");
    assert!((mean - reached.iter().sum::<f64>() / reached.len() as f64).abs() < 1e-9);
    // The paper's path is 3 m at 0.06 m/s: no MP gets there in under 50 s.
    assert!(reached.iter().all(|&t| t > 45.0), "{reached:?}");
    let apf =
        |s: &cdpr_proto::scenario::Scenario| cdpr_closed_loop::avoidance(ControllerKind::Apf, s);
    let (apf, _) = evaluate_in_coordinator("apf", &apf, &eval, |_, _| {}).unwrap();
    assert!(
        report.success_rate > apf.success_rate,
        "{report:#?} {apf:#?}"
    );
}
