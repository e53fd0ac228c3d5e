//! A short training run: the loop runs (imitation of the teacher, then SAC), losses stay finite,
//! the stage switch and the checkpoint work, and a resumed run goes on from where the checkpoint
//! left it. Without a teacher the run is plain SAC from random warm-up actions.

use cdpr_policy::Dense;
use cdpr_proto::params::Params;
use cdpr_train::averaging::WeightAverage;
use cdpr_train::deploy::DeployConfig;
use cdpr_train::priority::PriorityConfig;
use cdpr_train::record::Checkpoint;
use cdpr_train::sac::SacConfig;
use cdpr_train::{TrainConfig, TrainError, Trainer};

/// `base` with `edit` applied: the settings of one test.
fn with(base: TrainConfig, edit: impl FnOnce(&mut TrainConfig)) -> TrainConfig {
    let mut c = base;
    edit(&mut c);
    c
}

fn tiny(stages: u8) -> TrainConfig {
    with(TrainConfig::default(), |c| {
        c.stages = stages;
        c.schedule.envs = 4;
        c.schedule.warmup_transitions = 256;
        c.schedule.updates_per_step = 1;
        c.schedule.max_updates = 60;
        c.schedule.stage1_max_updates = 30;
        c.schedule.eval_every_updates = 40;
        c.schedule.eval_episodes = 3;
        c.schedule.checkpoint_every_updates = 25;
        c.schedule.progress_every_s = 0.0;
        // 20 imitation updates, then 40 SAC updates (stage 1 until SAC update 30).
        c.imitation.updates = 20;
        c.imitation.updates_per_step = 1;
        c.sac = SacConfig {
            batch: 32,
            replay_capacity: 10_000,
            ..SacConfig::default()
        };
        // One rollout inside the coordinator during the imitation, on a short path.
        c.deploy = DeployConfig {
            every_updates: 15,
            min_states: 1,
            path_m: 0.9,
            obstacle_along_m: [0.5, 0.6],
            ..DeployConfig::default()
        };
    })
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
            .any(|l| l.starts_with("deploy rollout 1 (paper):") && !l.contains(" 0 labelled")),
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
    ck.config.schedule.max_updates = 80;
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
    with(tiny(2), |c| {
        c.schedule.max_updates = updates;
        c.imitation.updates = updates;
        c.schedule.eval_every_updates = eval_every;
        c.schedule.export_last = true;
        c.deploy = DeployConfig {
            every_updates: 0,
            ..DeployConfig::default()
        };
    })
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
    cfg.schedule.max_updates = 10;
    cfg.schedule.eval_every_updates = 1000;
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
    with(tiny(1), |c| {
        c.schedule.max_updates = 10;
        c.schedule.eval_every_updates = 1000;
    })
}

#[test]
fn noise_on_the_teachers_velocities_is_seeded_and_changes_the_run() {
    let with = |on: bool| {
        with(ten_updates(), |c| {
            c.imitation.teacher_noise_mps = if on { 0.04 } else { 0.0 };
        })
    };
    assert_seeded_and_effective(with, "the noise");
}

#[test]
fn prioritised_imitation_is_seeded_and_changes_the_run() {
    let with = |on: bool| {
        with(ten_updates(), |c| {
            c.imitation.bc_priority = PriorityConfig {
                alpha: if on { 0.6 } else { 0.0 },
                ..PriorityConfig::default()
            };
        })
    };
    assert_seeded_and_effective(with, "the priorities");
}

#[test]
fn noise_on_the_policys_velocities_is_seeded_and_changes_the_run() {
    // Episodes of 1 s, the policy driving every one after the first (teacher_share 0).
    let mut cfg = with(tiny(1), |c| {
        c.schedule.max_updates = 40;
        c.imitation.updates = 40;
        c.schedule.eval_every_updates = 1000;
        c.imitation.teacher_share = 0.0;
        c.imitation.teacher_share_final = 0.0;
    });
    cfg.env.max_episode_s = 1.0;
    let run = |cfg: &TrainConfig, noise: f64| {
        weights_after(with(cfg.clone(), |c| {
            c.imitation.policy_noise_mps = noise;
        }))
    };
    let with = |on: bool| {
        with(cfg.clone(), |c| {
            c.imitation.policy_noise_mps = if on { 0.04 } else { 0.0 };
        })
    };
    assert_seeded_and_effective(with, "the noise");
    // The teacher drives every episode: the policy's noise has nothing to act on.
    cfg.imitation.teacher_share = 1.0;
    cfg.imitation.teacher_share_final = 1.0;
    assert!(
        run(&cfg, 0.04) == run(&cfg, 0.0),
        "the policy's noise reached the teacher's episodes"
    );
}

#[test]
fn a_resumed_phase_takes_the_teacher_and_imitation_settings() {
    let mut trained = tiny(2);
    let next = with(trained.clone(), |c| {
        c.seed = trained.seed + 1;
        c.schedule.envs = trained.schedule.envs + 1;
        c.imitation.updates = 99;
        c.imitation.lr = 1e-5;
        c.imitation.over_label_weight = 4.0;
        c.imitation.start_label_weight = 2.0;
        c.imitation.start_label_decisions = 7;
        c.schedule.export_last = true;
        c.imitation.policy_noise_mps = 0.02;
        c.finetune.critic_warmup_updates = 11;
        c.finetune.actor_lr = 2e-5;
        c.finetune.start_log_std = Some(-2.5);
        c.imitation.failure_replays = 3;
        c.averaging.from_updates = 50;
        c.averaging.every_updates = 7;
        c.imitation.teacher_noise_mps = 0.04;
        c.output.action_scale_factor = 1.25;
        c.imitation.bc_clamped = true;
        c.imitation.bc_priority = PriorityConfig {
            alpha: 0.6,
            beta: 0.4,
            eps: 1e-3,
        };
        c.imitation.bc_weight = 3.0;
    });
    assert!(!trained.take_phase(&next), "the same teacher");
    assert_eq!(
        (
            trained.imitation.updates,
            trained.imitation.lr,
            trained.imitation.bc_weight
        ),
        (99, 1e-5, 3.0)
    );
    assert_eq!(
        (
            trained.imitation.over_label_weight,
            trained.imitation.teacher_noise_mps,
            trained.imitation.policy_noise_mps
        ),
        (4.0, 0.04, 0.02)
    );
    assert_eq!(
        (
            trained.imitation.start_label_weight,
            trained.imitation.start_label_decisions
        ),
        (2.0, 7)
    );
    assert!(trained.schedule.export_last);
    assert_eq!(
        (
            trained.imitation.failure_replays,
            trained.averaging.from_updates,
            trained.averaging.every_updates
        ),
        (3, 50, 7)
    );
    assert_eq!(
        (
            trained.finetune.critic_warmup_updates,
            trained.finetune.actor_lr,
            trained.finetune.start_log_std
        ),
        (11, 2e-5, Some(-2.5))
    );
    assert_eq!(
        (
            trained.output.action_scale_factor,
            trained.imitation.bc_clamped
        ),
        (1.25, true)
    );
    assert_eq!(trained.imitation.bc_priority, next.imitation.bc_priority);
    let mut gained = next.clone();
    gained.output.output_gain = 1.05;
    assert!(trained.take_phase(&gained), "another output gain");
    assert_eq!(trained.output.output_gain, 1.05);
    // What was trained with stays.
    assert_eq!(
        (trained.seed, trained.schedule.envs),
        (tiny(2).seed, tiny(2).schedule.envs)
    );
    let mut other = next.clone();
    other.imitation.detour.over = !other.imitation.detour.over;
    assert!(trained.take_phase(&other), "another teacher");
    assert_eq!(trained.imitation.detour, other.imitation.detour);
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
    let weight = with(tiny(2), |c| {
        c.imitation.over_label_weight = -1.0;
    });
    refused(weight, "imitation.over_label_weight");
    let start = with(tiny(2), |c| {
        c.imitation.start_label_weight = 0.0;
    });
    refused(start, "imitation.start_label_weight");
    let noise = with(tiny(2), |c| {
        c.imitation.teacher_noise_mps = f64::NAN;
    });
    refused(noise, "imitation.teacher_noise_mps");
    let noise = with(tiny(2), |c| {
        c.imitation.policy_noise_mps = -0.01;
    });
    refused(noise, "imitation.policy_noise_mps");
    let average = with(tiny(2), |c| {
        c.averaging.from_updates = 10;
    });
    let err = refused(average, "averaging.from_updates");
    assert!(err.to_string().contains("export_last"), "{err}");
    let every = with(tiny(2), |c| {
        c.averaging.from_updates = 10;
        c.averaging.every_updates = 0;
        c.schedule.export_last = true;
    });
    refused(every, "averaging.every_updates");
    for factor in [0.9, 2.5, f64::NAN] {
        let scale = with(tiny(2), |c| {
            c.output.action_scale_factor = factor;
        });
        refused(scale, "output.action_scale_factor");
    }
    let priority = |alpha: f64, beta: f64, eps: f64| {
        with(tiny(2), |c| {
            c.imitation.bc_priority = PriorityConfig { alpha, beta, eps };
        })
    };
    refused(priority(-0.5, 0.0, 1e-4), "imitation.bc_priority.alpha");
    refused(priority(f64::NAN, 0.0, 1e-4), "imitation.bc_priority.alpha");
    refused(priority(0.6, 1.5, 1e-4), "imitation.bc_priority.beta");
    refused(priority(0.6, 0.4, 0.0), "imitation.bc_priority.eps");
    for gain in [0.5, 1.5, f64::NAN] {
        let g = with(tiny(2), |c| {
            c.output.output_gain = gain;
        });
        refused(g, "output.output_gain");
    }
    assert!(priority(0.6, 0.4, 1e-4).validate().is_ok());
}

#[test]
fn a_wider_tanh_range_scales_the_exported_policy_and_its_commands_stay_clamped() {
    let v_max = Params::default().robot.v_max_mps;
    let fresh = |factor: f64| {
        let cfg = with(tiny(1), |c| {
            c.output.action_scale_factor = factor;
        });
        Trainer::new(cfg, Params::default()).weights()
    };
    let (plain, wide) = (fresh(1.0), fresh(1.5));
    assert_eq!(plain.action_scale_mps, v_max as f32);
    assert_eq!(wide.action_scale_mps, (1.5 * v_max) as f32);
    // One seed, one initial network (the scale only multiplies its tanh): the outputs are 1.5
    // times the plain ones, and what reaches a base is still clamped to the limit.
    let state = [0.3f32; cdpr_oac::STATE_DIM];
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
        let cfg = with(imitation_alone(30, 1000), |c| {
            c.output.output_gain = gain;
        });
        let mut t = Trainer::new(cfg, Params::default());
        let summary = t.run(|_| {}, |_, _| {});
        (t.weights(), summary)
    };
    let ((plain, plain_run), (gained, gained_run)) = (run(1.0), run(1.1));
    assert!((gained.action_scale_mps - 1.1 * plain.action_scale_mps).abs() < 1e-6);
    let state = [0.3f32; cdpr_oac::STATE_DIM];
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
    assert!(ck.config.take_phase(&with(cfg, |c| {
        c.output.output_gain = 1.05;
    })));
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
    with(tiny(2), |c| {
        c.schedule.max_updates = 30;
        c.imitation.updates = 30;
        c.schedule.eval_every_updates = 1000;
        c.schedule.checkpoint_every_updates = 5;
        c.schedule.export_last = true;
        c.averaging.from_updates = 10;
        c.averaging.every_updates = 5;
        c.deploy = DeployConfig {
            every_updates: 0,
            ..DeployConfig::default()
        };
    })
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
    off.config.averaging.from_updates = 0;
    let mut r = Trainer::resume(&off, Params::default()).unwrap();
    assert_eq!(r.average(), None);
    let mut lines = Vec::new();
    r.run(|l| lines.push(l.to_string()), |_, _| {});
    assert!(lines.iter().any(|l| l.contains("(the last)")), "{lines:?}");

    // An average of another shape than the policy is refused.
    let mut bad = ck.clone();
    bad.average.as_mut().unwrap().layers.pop();
    let err = Trainer::resume(&bad, Params::default()).err().unwrap();
    assert!(matches!(err, TrainError::AverageShape), "{err}");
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
    cfg.curriculum.updates = 40;
    cfg.curriculum.start_lateral_m = 2.0;
    let mut t = Trainer::new(cfg.clone(), Params::default());
    assert!((t.curriculum_lateral_m() - 2.0).abs() < 1e-12);
    t.run(|_| {}, |_, _| {});
    // 60 updates > 40: the training episodes are the evaluated ones again.
    assert!((t.curriculum_lateral_m() - cfg.env.lateral_offset_m).abs() < 1e-12);
}

#[test]
fn without_a_teacher_the_run_is_plain_sac() {
    let mut cfg = tiny(2);
    cfg.imitation.teacher = false;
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
fn n_step_returns_are_seeded_and_change_the_run() {
    let plain = |n_step: usize| {
        with(ten_updates(), |c| {
            c.imitation.teacher = false;
            c.schedule.n_step = n_step;
        })
    };
    assert_seeded_and_effective(|on| plain(if on { 3 } else { 1 }), "schedule.n_step");
    let bad = with(plain(0), |_| {});
    assert!(bad.validate().is_err(), "n_step 0 was accepted");
}

#[test]
fn a_run_stops_at_its_episode_budget_and_says_where_its_time_went() {
    // Episodes of 1 s (10 decisions) on 4 environments: 12 episodes take 3 steps of 10.
    let mut cfg = with(tiny(1), |c| {
        c.imitation.teacher = false;
        c.schedule.max_updates = 1_000_000;
        c.schedule.max_episodes = 12;
        c.schedule.warmup_transitions = 40;
        c.schedule.eval_every_updates = 1000;
    });
    cfg.env.max_episode_s = 1.0;
    let mut t = Trainer::new(cfg, Params::default());
    let summary = t.run(|_| {}, |_, _| {});
    assert!(
        (12..16).contains(&summary.episodes),
        "{} episodes for a budget of 12",
        summary.episodes
    );
    assert!(summary.updates > 0 && summary.updates < 1_000_000);
    let time = summary.time;
    assert!(time.simulation_s > 0.0 && time.inference_s > 0.0 && time.updates_s > 0.0);
    assert!(time.simulation_s + time.inference_s + time.updates_s <= summary.wall_s + 1e-6);
}

#[test]
fn failed_episodes_of_the_policy_are_stored_again_and_the_teachers_are_not() {
    // Episodes of 1 s (10 decisions) all time out. After the warm-up the policy drives every
    // episode (teacher_share 0), or the teacher does (teacher_share 1).
    let run = |failure_replays: usize, teacher_share: f64| {
        let mut cfg = with(tiny(2), |c| {
            c.schedule.max_updates = 40;
            c.imitation.updates = 40;
            c.schedule.eval_every_updates = 1000;
            c.imitation.failure_replays = failure_replays;
            c.imitation.teacher_share = teacher_share;
            c.imitation.teacher_share_final = teacher_share;
            c.deploy = DeployConfig {
                every_updates: 0,
                ..DeployConfig::default()
            };
        });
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
    let cfg = with(tiny(1), |c| {
        c.stages = 1;
        c.schedule.max_updates = 60;
        c.imitation.updates = 20;
        c.schedule.eval_every_updates = 1000;
        c.deploy = DeployConfig {
            every_updates: 0,
            ..DeployConfig::default()
        };
    });
    let run = |cfg: TrainConfig| {
        let mut t = Trainer::new(cfg, Params::default());
        let mut last = None;
        t.run(|_| {}, |ck, _| last = Some(ck.clone()));
        (t.weights(), last.unwrap())
    };
    let (imitated, _) = run(with(cfg.clone(), |c| {
        c.schedule.max_updates = 20;
    }));
    let (held, ck) = run(with(cfg.clone(), |c| {
        c.finetune.critic_warmup_updates = 40;
        c.finetune.start_log_std = Some(-3.0);
    }));
    assert!(held == imitated, "the warm-up moved the policy");
    assert_eq!(ck.updates, 40, "the critics were updated");
    let log_std = ck.actor.last().unwrap();
    assert!(log_std.w.iter().all(|w| *w == 0.0), "a constant head");
    assert!(log_std.b.iter().all(|b| *b == -3.0), "{:?}", log_std.b);
    let (trained, ck) = run(with(cfg, |c| {
        c.finetune.critic_warmup_updates = 10;
        c.finetune.start_log_std = Some(-3.0);
        c.finetune.actor_lr = 1e-5;
    }));
    assert!(
        trained != imitated,
        "after the warm-up SAC trains the policy"
    );
    assert!(
        ck.actor.last().unwrap().b.iter().any(|b| *b != -3.0),
        "the log-std head trains after the warm-up"
    );
    let bad = with(tiny(1), |c| {
        c.finetune.start_log_std = Some(5.0);
    });
    refused(bad, "finetune.start_log_std");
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
    assert!(matches!(e, TrainError::ActionScale { .. }), "{e}");
    let mut renormalised = given.clone();
    renormalised.normaliser.offset[0] = 0.5;
    let e = t.set_policy(&renormalised).unwrap_err();
    assert!(matches!(e, TrainError::Normalisation), "{e}");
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
    assert!(matches!(e, TrainError::PolicyLayers { .. }), "{e}");
    assert!(t.weights() == before, "a refused policy changes nothing");
}
