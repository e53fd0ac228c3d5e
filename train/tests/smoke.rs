//! A short training run: the loop runs (imitation of the teacher, then SAC), losses stay finite,
//! the stage switch and the checkpoint work, and a resumed run goes on from where the checkpoint
//! left it. Without a teacher the run is plain SAC from random warm-up actions.

use cdpr_policy::Dense;
use cdpr_proto::params::Params;
use cdpr_train::deploy::DeployConfig;
use cdpr_train::priority::PriorityConfig;
use cdpr_train::sac::SacConfig;
use cdpr_train::trainer::{Checkpoint, TrainConfig, Trainer, WeightAverage};

fn tiny(stages: u8) -> TrainConfig {
    TrainConfig {
        stages,
        envs: 4,
        warmup_transitions: 256,
        updates_per_step: 1,
        max_updates: 60,
        stage1_max_updates: 30,
        eval_every_updates: 40,
        eval_episodes: 3,
        checkpoint_every_updates: 25,
        progress_every_s: 0.0,
        // 20 imitation updates, then 40 SAC updates (stage 1 until SAC update 30).
        imitation_updates: 20,
        imitation_updates_per_step: 1,
        sac: SacConfig {
            batch: 32,
            replay_capacity: 10_000,
            ..SacConfig::default()
        },
        // One rollout inside the coordinator during the imitation, on a short path.
        deploy: DeployConfig {
            every_updates: 15,
            min_states: 1,
            path_m: 0.9,
            obstacle_along_m: [0.5, 0.6],
            ..DeployConfig::default()
        },
        ..TrainConfig::default()
    }
}

#[test]
fn a_short_two_stage_run_imitates_trains_switches_and_resumes() {
    let mut t = Trainer::new(tiny(2), Params::default());
    let mut checkpoints: Vec<Checkpoint> = Vec::new();
    let mut lines = Vec::new();
    let summary = t.run(
        |l| lines.push(l.to_string()),
        |ck, _| checkpoints.push(ck.clone()),
    );
    assert!(summary.losses_finite);
    assert_eq!(summary.updates, 60);
    assert_eq!(
        summary.stage2_from_update,
        Some(30),
        "stage 1 ends at its update budget"
    );
    // Learning starts in the step that fills the warm-up.
    assert!(
        summary.transitions >= 256 + 59 * 4,
        "{}",
        summary.transitions
    );
    assert!(!summary.curve.is_empty());
    assert_eq!(summary.evals.len(), 1);
    assert!(
        lines.iter().any(|l| l.starts_with("imitation")),
        "{lines:?}"
    );
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("deploy rollout 1:") && !l.contains(" 0 labelled")),
        "{lines:?}"
    );
    assert!(lines.iter().any(|l| l.starts_with("stage")), "{lines:?}");
    assert!(summary.update_ms_median.is_some_and(|m| m > 0.0));

    // Resume from the last checkpoint with a larger budget: the counters go on.
    let ck = checkpoints.last().unwrap().clone();
    assert_eq!((ck.bc_updates, ck.updates), (20, 40));
    assert_eq!(ck.stage, 2);
    let json = serde_json::to_string(&ck).unwrap();
    let mut ck: Checkpoint = serde_json::from_str(&json).unwrap();
    ck.config.max_updates = 80;
    let mut r = Trainer::resume(&ck, Params::default()).unwrap();
    // The resumed policy is the saved one.
    assert!(r.weights() == t.weights(), "the resumed policy differs");
    let s2 = r.run(|_| {}, |_, _| {});
    assert_eq!(s2.updates, 80);
    assert!(s2.episodes >= ck.episodes);
    assert!(s2.losses_finite);
}

/// `updates` imitation updates and no more, evaluated every `eval_every`, exporting the last
/// policy, without rollouts inside the coordinator.
fn imitation_alone(updates: u64, eval_every: u64) -> TrainConfig {
    TrainConfig {
        max_updates: updates,
        imitation_updates: updates,
        eval_every_updates: eval_every,
        export_last: true,
        deploy: DeployConfig {
            every_updates: 0,
            ..DeployConfig::default()
        },
        ..tiny(2)
    }
}

#[test]
fn with_export_last_the_run_exports_and_records_its_last_policy() {
    // Imitation alone (no rollouts), evaluated at 20 updates, ending at 30: the end evaluates
    // once more and hands its last policy to the saver.
    let mut t = Trainer::new(imitation_alone(30, 20), Params::default());
    let mut exported = Vec::new();
    let summary = t.run(
        |_| {},
        |_, best| {
            if let Some(w) = best {
                exported.push(w.clone());
            }
        },
    );
    let evals: Vec<u64> = summary.evals.iter().map(|e| e.updates).collect();
    assert_eq!(evals, [20, 30]);
    assert_eq!(summary.best_eval.map(|e| e.updates), Some(30));
    assert!(
        exported.last() == Some(&t.weights()),
        "the last policy is exported"
    );
    assert!(t.best_weights() == t.weights());
}

#[test]
fn the_same_seed_trains_the_same_network() {
    let mut cfg = tiny(1);
    cfg.max_updates = 10;
    cfg.eval_every_updates = 1000;
    let mut a = Trainer::new(cfg.clone(), Params::default());
    let mut b = Trainer::new(cfg, Params::default());
    a.run(|_| {}, |_, _| {});
    b.run(|_| {}, |_, _| {});
    assert!(a.weights() == b.weights(), "two runs of one seed differ");
}

/// The policy at the end of a run of `cfg`.
fn weights_after(cfg: TrainConfig) -> cdpr_policy::PolicyWeights {
    let mut t = Trainer::new(cfg, Params::default());
    t.run(|_| {}, |_, _| {});
    t.weights()
}

/// Runs `with(true)` twice and `with(false)` once: one seed trains one network, and the
/// setting `what` changes it.
fn assert_seeded_and_effective(with: impl Fn(bool) -> TrainConfig, what: &str) {
    let (a, b, off) = (
        weights_after(with(true)),
        weights_after(with(true)),
        weights_after(with(false)),
    );
    assert!(a == b, "two runs of one seed differ");
    assert!(a != off, "{what} changed nothing");
}

/// Ten updates, no evaluation.
fn ten_updates() -> TrainConfig {
    TrainConfig {
        max_updates: 10,
        eval_every_updates: 1000,
        ..tiny(1)
    }
}

#[test]
fn noise_on_the_teachers_velocities_is_seeded_and_changes_the_run() {
    let with = |on: bool| TrainConfig {
        teacher_noise_mps: if on { 0.04 } else { 0.0 },
        ..ten_updates()
    };
    assert_seeded_and_effective(with, "the noise");
}

#[test]
fn prioritised_imitation_is_seeded_and_changes_the_run() {
    let with = |on: bool| TrainConfig {
        bc_priority: PriorityConfig {
            alpha: if on { 0.6 } else { 0.0 },
            ..PriorityConfig::default()
        },
        ..ten_updates()
    };
    assert_seeded_and_effective(with, "the priorities");
}

#[test]
fn noise_on_the_policys_velocities_is_seeded_and_changes_the_run() {
    // Episodes of 1 s, the policy driving every one after the first (teacher_share 0).
    let mut cfg = TrainConfig {
        max_updates: 40,
        imitation_updates: 40,
        eval_every_updates: 1000,
        teacher_share: 0.0,
        teacher_share_final: 0.0,
        ..tiny(1)
    };
    cfg.env.max_episode_s = 1.0;
    let run = |cfg: &TrainConfig, noise: f64| {
        weights_after(TrainConfig {
            policy_noise_mps: noise,
            ..cfg.clone()
        })
    };
    let with = |on: bool| TrainConfig {
        policy_noise_mps: if on { 0.04 } else { 0.0 },
        ..cfg.clone()
    };
    assert_seeded_and_effective(with, "the noise");
    // The teacher drives every episode: the policy's noise has nothing to act on.
    cfg.teacher_share = 1.0;
    cfg.teacher_share_final = 1.0;
    assert!(
        run(&cfg, 0.04) == run(&cfg, 0.0),
        "the policy's noise reached the teacher's episodes"
    );
}

#[test]
fn a_resumed_phase_takes_the_teacher_and_imitation_settings() {
    let mut trained = tiny(2);
    let next = TrainConfig {
        seed: trained.seed + 1,
        envs: trained.envs + 1,
        imitation_updates: 99,
        imitation_lr: 1e-5,
        over_label_weight: 4.0,
        start_label_weight: 2.0,
        start_label_decisions: 7,
        export_last: true,
        policy_noise_mps: 0.02,
        critic_warmup_updates: 11,
        sac_actor_lr: 2e-5,
        sac_start_log_std: Some(-2.5),
        failure_replays: 3,
        average_from_updates: 50,
        average_every_updates: 7,
        teacher_noise_mps: 0.04,
        action_scale_factor: 1.25,
        bc_clamped: true,
        bc_priority: PriorityConfig {
            alpha: 0.6,
            beta: 0.4,
            eps: 1e-3,
        },
        bc_weight: 3.0,
        ..trained.clone()
    };
    assert!(!trained.take_phase(&next), "the same teacher");
    assert_eq!(
        (
            trained.imitation_updates,
            trained.imitation_lr,
            trained.bc_weight
        ),
        (99, 1e-5, 3.0)
    );
    assert_eq!(
        (
            trained.over_label_weight,
            trained.teacher_noise_mps,
            trained.policy_noise_mps
        ),
        (4.0, 0.04, 0.02)
    );
    assert_eq!(
        (trained.start_label_weight, trained.start_label_decisions),
        (2.0, 7)
    );
    assert!(trained.export_last);
    assert_eq!(
        (
            trained.failure_replays,
            trained.average_from_updates,
            trained.average_every_updates
        ),
        (3, 50, 7)
    );
    assert_eq!(
        (
            trained.critic_warmup_updates,
            trained.sac_actor_lr,
            trained.sac_start_log_std
        ),
        (11, 2e-5, Some(-2.5))
    );
    assert_eq!(
        (trained.action_scale_factor, trained.bc_clamped),
        (1.25, true)
    );
    assert_eq!(trained.bc_priority, next.bc_priority);
    let mut gained = next.clone();
    gained.output_gain = 1.05;
    assert!(trained.take_phase(&gained), "another output gain");
    assert_eq!(trained.output_gain, 1.05);
    // What was trained with stays.
    assert_eq!((trained.seed, trained.envs), (tiny(2).seed, tiny(2).envs));
    let mut other = next.clone();
    other.detour.over = !other.detour.over;
    assert!(trained.take_phase(&other), "another teacher");
    assert_eq!(trained.detour, other.detour);
    let mut led = other.clone();
    led.env.obstacle_lead_s = 0.5;
    led.env.obstacle_height_m = [0.5, 0.6];
    assert!(trained.take_phase(&led), "another view of the obstacle");
    assert_eq!(trained.env.obstacle_lead_s, 0.5);
    // The episodes stay the run's.
    assert_eq!(trained.env.obstacle_height_m, tiny(2).env.obstacle_height_m);
}

/// `cfg`'s validation error, checked to name `field`.
fn refused(cfg: TrainConfig, field: &str) -> cdpr_proto::ConfigError {
    let err = cfg.validate().unwrap_err();
    assert_eq!(err.field(), Some(field), "{err}");
    err
}

#[test]
fn a_negative_label_weight_or_teacher_noise_is_refused() {
    assert!(tiny(2).validate().is_ok());
    let weight = TrainConfig {
        over_label_weight: -1.0,
        ..tiny(2)
    };
    refused(weight, "over_label_weight");
    let start = TrainConfig {
        start_label_weight: 0.0,
        ..tiny(2)
    };
    refused(start, "start_label_weight");
    let noise = TrainConfig {
        teacher_noise_mps: f64::NAN,
        ..tiny(2)
    };
    refused(noise, "teacher_noise_mps");
    let noise = TrainConfig {
        policy_noise_mps: -0.01,
        ..tiny(2)
    };
    refused(noise, "policy_noise_mps");
    let average = TrainConfig {
        average_from_updates: 10,
        ..tiny(2)
    };
    let err = refused(average, "average_from_updates");
    assert!(err.to_string().contains("export_last"), "{err}");
    let every = TrainConfig {
        average_from_updates: 10,
        average_every_updates: 0,
        export_last: true,
        ..tiny(2)
    };
    refused(every, "average_every_updates");
    for factor in [0.9, 2.5, f64::NAN] {
        let scale = TrainConfig {
            action_scale_factor: factor,
            ..tiny(2)
        };
        refused(scale, "action_scale_factor");
    }
    let priority = |alpha: f64, beta: f64, eps: f64| TrainConfig {
        bc_priority: PriorityConfig { alpha, beta, eps },
        ..tiny(2)
    };
    refused(priority(-0.5, 0.0, 1e-4), "bc_priority.alpha");
    refused(priority(f64::NAN, 0.0, 1e-4), "bc_priority.alpha");
    refused(priority(0.6, 1.5, 1e-4), "bc_priority.beta");
    refused(priority(0.6, 0.4, 0.0), "bc_priority.eps");
    for gain in [0.5, 1.5, f64::NAN] {
        let g = TrainConfig {
            output_gain: gain,
            ..tiny(2)
        };
        refused(g, "output_gain");
    }
    assert!(priority(0.6, 0.4, 1e-4).validate().is_ok());
}

#[test]
fn a_wider_tanh_range_scales_the_exported_policy_and_its_commands_stay_clamped() {
    let v_max = Params::default().robot.v_max_mps;
    let fresh = |factor: f64| {
        let cfg = TrainConfig {
            action_scale_factor: factor,
            ..tiny(1)
        };
        Trainer::new(cfg, Params::default()).weights()
    };
    let (plain, wide) = (fresh(1.0), fresh(1.5));
    assert_eq!(plain.action_scale_mps, v_max as f32);
    assert_eq!(wide.action_scale_mps, (1.5 * v_max) as f32);
    // One seed, one initial network (the scale only multiplies its tanh): the outputs are 1.5
    // times the plain ones, and what reaches a base is still clamped to the limit.
    let state = [0.3f32; cdpr_sim::oac::STATE_DIM];
    let (a, b) = (plain.forward(&state), wide.forward(&state));
    for (x, y) in a.iter().zip(&b) {
        assert!((1.5 * x - y).abs() < 1e-5, "{x} {y}");
    }
    let saturated = [1.5 * v_max as f32; 8];
    let v = cdpr_coordinator::avoidance::velocities_of(&saturated, v_max).unwrap();
    assert!(v.iter().all(|v| (v.length() - v_max).abs() < 1e-9), "{v:?}");
}

#[test]
fn the_output_gain_scales_the_deployed_policy_and_not_its_training() {
    // Imitation alone, no rollouts inside the coordinator (they would drive the deployed
    // policy): the network trains the same with and without the gain.
    let run = |gain: f64| {
        let cfg = TrainConfig {
            output_gain: gain,
            ..imitation_alone(30, 1000)
        };
        let mut t = Trainer::new(cfg, Params::default());
        let summary = t.run(|_| {}, |_, _| {});
        (t.weights(), summary)
    };
    let ((plain, plain_run), (gained, gained_run)) = (run(1.0), run(1.1));
    assert!((gained.action_scale_mps - 1.1 * plain.action_scale_mps).abs() < 1e-6);
    let state = [0.3f32; cdpr_sim::oac::STATE_DIM];
    let (a, b) = (plain.forward(&state), gained.forward(&state));
    for (x, y) in a.iter().zip(&b) {
        assert!((1.1 * x - y).abs() < 1e-5, "{x} {y}");
    }
    // Its evaluation is recorded with the gain it was made with.
    assert_eq!(plain_run.evals.last().map(|e| e.output_gain), Some(1.0));
    assert_eq!(gained_run.evals.last().map(|e| e.output_gain), Some(1.1));
}

#[test]
fn a_phase_that_only_changes_the_gain_evaluates_and_exports_the_gained_policy() {
    let cfg = imitation_alone(20, 10);
    let mut t = Trainer::new(cfg.clone(), Params::default());
    let mut last: Option<Checkpoint> = None;
    t.run(|_| {}, |ck, _| last = Some(ck.clone()));
    let mut ck = last.expect("a checkpoint");
    assert_eq!(ck.evals.last().map(|e| e.updates), Some(20));
    // No more updates, another gain: a new phase.
    assert!(ck.config.take_phase(&TrainConfig {
        output_gain: 1.05,
        ..cfg
    }));
    let mut r = Trainer::resume(&ck, Params::default()).unwrap();
    let mut exported = Vec::new();
    let mut lines = Vec::new();
    let summary = r.run(
        |l| lines.push(l.to_string()),
        |_, best| exported.extend(best.cloned()),
    );
    assert_eq!(summary.updates, 20, "no update");
    let end = summary.evals.last().unwrap();
    assert_eq!((end.updates, end.output_gain), (20, 1.05));
    assert!(
        lines
            .iter()
            .any(|l| l.contains("eval @ 20 updates (the last)")),
        "{lines:?}"
    );
    assert!(exported.last() == Some(&r.weights()));
    let unit = t.weights().action_scale_mps;
    assert!((r.weights().action_scale_mps - 1.05 * unit).abs() < 1e-6);
}

fn layer(w: &[f32], b: &[f32]) -> Dense {
    Dense {
        d_in: 1,
        d_out: w.len(),
        w: w.to_vec(),
        b: b.to_vec(),
    }
}

#[test]
fn the_weight_average_is_the_mean_of_its_samples_and_refuses_another_shape() {
    let mut a = WeightAverage::new(vec![layer(&[1.0, -2.0], &[0.5, 0.0])]);
    a.add(&[layer(&[3.0, 2.0], &[1.5, 1.0])]).unwrap();
    a.add(&[layer(&[5.0, 3.0], &[-2.0, 2.0])]).unwrap();
    assert_eq!(a.count, 3);
    assert_eq!(a.layers[0].w, [3.0, 1.0]);
    assert_eq!(a.layers[0].b, [0.0, 1.0]);
    assert!(a.add(&[layer(&[1.0], &[1.0])]).is_err(), "another shape");
    assert!(a.add(&[]).is_err(), "another number of layers");
    assert_eq!(a.count, 3, "a refused sample is not counted");
}

/// The imitation alone, 30 updates one per step, a checkpoint every 5, averaging from 10
/// every 5: samples at 10, 15, 20, 25 and 30.
fn averaging() -> TrainConfig {
    TrainConfig {
        max_updates: 30,
        imitation_updates: 30,
        eval_every_updates: 1000,
        checkpoint_every_updates: 5,
        export_last: true,
        average_from_updates: 10,
        average_every_updates: 5,
        deploy: DeployConfig {
            every_updates: 0,
            ..DeployConfig::default()
        },
        ..tiny(2)
    }
}

#[test]
fn an_averaging_run_ends_with_the_mean_of_its_sampled_policies() {
    let mut t = Trainer::new(averaging(), Params::default());
    let mut checkpoints: Vec<Checkpoint> = Vec::new();
    let mut exported = Vec::new();
    let mut lines = Vec::new();
    let summary = t.run(
        |l| lines.push(l.to_string()),
        |ck, best| {
            checkpoints.push(ck.clone());
            if let Some(w) = best {
                exported.push(w.clone());
            }
        },
    );
    let (last, during) = checkpoints.split_last().unwrap();
    let at = |n: u64| during.iter().find(|c| c.bc_updates == n).unwrap();
    assert_eq!(at(5).average, None, "before average_from_updates");
    assert_eq!(at(10).average.as_ref().map(|a| a.count), Some(1));
    assert_eq!(at(25).average.as_ref().map(|a| a.count), Some(4));
    // The mean, layer by layer, of the policies checkpointed at the sampling points.
    let sampled: Vec<&Checkpoint> = [10, 15, 20, 25, 30].into_iter().map(at).collect();
    for (k, l) in last.actor.iter().enumerate() {
        for (j, v) in l.w.iter().enumerate() {
            let mean = sampled.iter().map(|c| c.actor[k].w[j]).sum::<f32>() / 5.0;
            assert!(
                (v - mean).abs() < 1e-6,
                "layer {k} weight {j}: {v} against {mean}"
            );
        }
        for (j, v) in l.b.iter().enumerate() {
            let mean = sampled.iter().map(|c| c.actor[k].b[j]).sum::<f32>() / 5.0;
            assert!(
                (v - mean).abs() < 1e-6,
                "layer {k} bias {j}: {v} against {mean}"
            );
        }
    }
    assert!(last.actor != at(30).actor, "the policies differed");
    assert_eq!(last.average, None, "the average ended in the policy");
    // The average is evaluated, recorded and exported.
    assert!(
        lines
            .iter()
            .any(|l| l.contains("(the average of 5 policies)")),
        "{lines:?}"
    );
    assert_eq!(summary.evals.last().map(|e| e.updates), Some(30));
    assert!(exported.last() == Some(&t.weights()));
}

#[test]
fn a_resumed_run_goes_on_with_its_average() {
    let mut t = Trainer::new(averaging(), Params::default());
    let mut checkpoints: Vec<Checkpoint> = Vec::new();
    t.run(|_| {}, |ck, _| checkpoints.push(ck.clone()));
    let ck = checkpoints.iter().find(|c| c.bc_updates == 20).unwrap();
    let json = serde_json::to_string(ck).unwrap();
    let ck: Checkpoint = serde_json::from_str(&json).unwrap();
    assert_eq!(ck.average.as_ref().map(|a| a.count), Some(3));
    let mut r = Trainer::resume(&ck, Params::default()).unwrap();
    assert_eq!(r.average(), ck.average.as_ref());
    let mut resumed: Vec<Checkpoint> = Vec::new();
    let mut lines = Vec::new();
    r.run(
        |l| lines.push(l.to_string()),
        |ck, _| resumed.push(ck.clone()),
    );
    let at25 = resumed.iter().find(|c| c.bc_updates == 25).unwrap();
    assert_eq!(at25.average.as_ref().map(|a| a.count), Some(4));
    assert!(
        lines
            .iter()
            .any(|l| l.contains("(the average of 5 policies)")),
        "{lines:?}"
    );

    // A phase with averaging off drops it: the run ends with its last policy.
    let mut off = ck.clone();
    off.config.average_from_updates = 0;
    let mut r = Trainer::resume(&off, Params::default()).unwrap();
    assert_eq!(r.average(), None);
    let mut lines = Vec::new();
    r.run(|l| lines.push(l.to_string()), |_, _| {});
    assert!(lines.iter().any(|l| l.contains("(the last)")), "{lines:?}");

    // An average of another shape than the policy is refused.
    let mut bad = ck.clone();
    bad.average.as_mut().unwrap().layers.pop();
    let err = Trainer::resume(&bad, Params::default()).err().unwrap();
    assert!(err.contains("average"), "{err}");
}

#[test]
fn a_checkpoint_of_another_architecture_is_refused() {
    let t = Trainer::new(tiny(2), Params::default());
    let mut ck = t.checkpoint(0.0);
    ck.actor.pop();
    assert!(Trainer::resume(&ck, Params::default()).is_err());
}

#[test]
fn the_curriculum_narrows_to_the_evaluated_distribution() {
    let mut cfg = tiny(1);
    cfg.curriculum_updates = 40;
    cfg.curriculum_start_lateral_m = 2.0;
    let mut t = Trainer::new(cfg.clone(), Params::default());
    assert!((t.curriculum_lateral_m() - 2.0).abs() < 1e-12);
    t.run(|_| {}, |_, _| {});
    // 60 updates > 40: the training episodes are the evaluated ones again.
    assert!((t.curriculum_lateral_m() - cfg.env.lateral_offset_m).abs() < 1e-12);
}

#[test]
fn without_a_teacher_the_run_is_plain_sac() {
    let mut cfg = tiny(2);
    cfg.teacher = false;
    let mut t = Trainer::new(cfg, Params::default());
    let mut lines = Vec::new();
    let summary = t.run(|l| lines.push(l.to_string()), |_, _| {});
    assert!(summary.losses_finite);
    assert_eq!(summary.updates, 60);
    assert_eq!(summary.stage2_from_update, Some(30));
    assert!(
        !lines.iter().any(|l| l.starts_with("imitation")),
        "{lines:?}"
    );
    assert!(
        lines
            .iter()
            .all(|l| !l.starts_with("stage") || l.contains("(0 by the teacher)")),
        "{lines:?}"
    );
}

#[test]
fn failed_episodes_of_the_policy_are_stored_again_and_the_teachers_are_not() {
    // Episodes of 1 s (10 decisions) all time out. After the warm-up the policy drives every
    // episode (teacher_share 0), or the teacher does (teacher_share 1).
    let run = |failure_replays: usize, teacher_share: f64| {
        let mut cfg = TrainConfig {
            max_updates: 40,
            imitation_updates: 40,
            eval_every_updates: 1000,
            failure_replays,
            teacher_share,
            teacher_share_final: teacher_share,
            deploy: DeployConfig {
                every_updates: 0,
                ..DeployConfig::default()
            },
            ..tiny(2)
        };
        cfg.env.max_episode_s = 1.0;
        let mut t = Trainer::new(cfg, Params::default());
        let summary = t.run(|_| {}, |_, _| {});
        (summary, t)
    };
    let (summary, t) = run(2, 0.0);
    let again = t.failure_transitions();
    assert!(again > 0, "no failure was stored again");
    assert_eq!(
        again % 20,
        0,
        "whole episodes of 10 transitions, twice: {again}"
    );
    assert_eq!(t.replay_len() as u64, summary.transitions + again);
    let (summary, t) = run(0, 0.0);
    assert_eq!(t.failure_transitions(), 0);
    assert_eq!(t.replay_len() as u64, summary.transitions);
    let (summary, t) = run(2, 1.0);
    assert_eq!(
        t.failure_transitions(),
        0,
        "the teacher's episodes are not replayed"
    );
    assert_eq!(t.replay_len() as u64, summary.transitions);
}

#[test]
fn the_critic_warm_up_holds_the_policy_and_its_log_std_starts_as_set() {
    // 20 imitation updates, then 40 SAC updates (stage 2 from the start).
    let cfg = TrainConfig {
        stages: 1,
        max_updates: 60,
        imitation_updates: 20,
        eval_every_updates: 1000,
        deploy: DeployConfig {
            every_updates: 0,
            ..DeployConfig::default()
        },
        ..tiny(1)
    };
    let run = |cfg: TrainConfig| {
        let mut t = Trainer::new(cfg, Params::default());
        let mut last = None;
        t.run(|_| {}, |ck, _| last = Some(ck.clone()));
        (t.weights(), last.unwrap())
    };
    let (imitated, _) = run(TrainConfig {
        max_updates: 20,
        ..cfg.clone()
    });
    let (held, ck) = run(TrainConfig {
        critic_warmup_updates: 40,
        sac_start_log_std: Some(-3.0),
        ..cfg.clone()
    });
    assert!(held == imitated, "the warm-up moved the policy");
    assert_eq!(ck.updates, 40, "the critics were updated");
    let log_std = ck.actor.last().unwrap();
    assert!(log_std.w.iter().all(|w| *w == 0.0), "a constant head");
    assert!(log_std.b.iter().all(|b| *b == -3.0), "{:?}", log_std.b);
    let (trained, ck) = run(TrainConfig {
        critic_warmup_updates: 10,
        sac_start_log_std: Some(-3.0),
        sac_actor_lr: 1e-5,
        ..cfg
    });
    assert!(
        trained != imitated,
        "after the warm-up SAC trains the policy"
    );
    assert!(
        ck.actor.last().unwrap().b.iter().any(|b| *b != -3.0),
        "the log-std head trains after the warm-up"
    );
    let bad = TrainConfig {
        sac_start_log_std: Some(5.0),
        ..tiny(1)
    };
    refused(bad, "sac_start_log_std");
}

#[test]
fn a_lead_outside_what_a_policy_file_may_carry_is_refused() {
    for bad in [-0.1, f64::NAN, 6.0] {
        let mut cfg = tiny(2);
        cfg.env.obstacle_lead_s = bad;
        refused(cfg, "env.obstacle_lead_s");
    }
    let mut cfg = tiny(2);
    cfg.env.obstacle_lead_s = 0.5;
    assert!(cfg.validate().is_ok());
}

#[test]
fn a_run_goes_on_from_a_given_policy_and_refuses_one_it_cannot_take() {
    // The policy of another seed's run, handed to a fresh run: its weights are the run's now,
    // and the imitation goes on from them (not from the run's own initialisation).
    let mut cfg = imitation_alone(10, 1000);
    cfg.seed = 11;
    let given = weights_after(cfg.clone());
    cfg.seed = 12;
    let mut t = Trainer::new(cfg.clone(), Params::default());
    let own = t.weights();
    assert!(own != given);
    t.set_policy(&given).unwrap();
    assert!(t.weights() == given, "the given policy replaces the run's");
    t.run(|_| {}, |_, _| {});
    let from_given = t.weights();
    let mut fresh = Trainer::new(cfg.clone(), Params::default());
    fresh.run(|_| {}, |_, _| {});
    assert!(from_given != given && from_given != fresh.weights());

    // Another deployed scale, normalisation or shape: refused, the run's policy unchanged.
    let mut t = Trainer::new(cfg, Params::default());
    let before = t.weights();
    let mut gained = given.clone();
    gained.action_scale_mps *= 1.1;
    let e = t.set_policy(&gained).unwrap_err();
    assert!(e.contains("action scale"), "{e}");
    let mut renormalised = given.clone();
    renormalised.normaliser.offset[0] = 0.5;
    let e = t.set_policy(&renormalised).unwrap_err();
    assert!(e.contains("normalisation"), "{e}");
    let mut narrower = given.clone();
    let last = narrower.features.len() - 1;
    narrower.features[last] = Dense {
        d_in: narrower.features[last].d_in,
        d_out: 16,
        w: vec![0.0; narrower.features[last].d_in * 16],
        b: vec![0.0; 16],
    };
    narrower.mean = Dense {
        d_in: 16,
        d_out: 8,
        w: vec![0.0; 16 * 8],
        b: vec![0.0; 8],
    };
    let e = t.set_policy(&narrower).unwrap_err();
    assert!(e.contains("layers"), "{e}");
    assert!(t.weights() == before, "a refused policy changes nothing");
}
