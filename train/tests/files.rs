//! A run's files: the exported policy of a checkpoint, and soups of several policies, with
//! their refusals.

use cdpr_policy::{OnnxError, PolicyWeights, SacPolicy, SoupError, onnx};
use cdpr_proto::params::Params;
use cdpr_train::eval::env_config_of;
use cdpr_train::files::{export_checkpoint, export_policy};
use cdpr_train::soup::{META_SOUP, SoupRecord, soup, soup_record_path};
use cdpr_train::{TrainConfig, TrainError, Trainer};

#[test]
fn export_writes_the_checkpoints_policy_and_refuses_a_bad_file() {
    let dir = std::env::temp_dir().join(format!("cdpr-export-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let t = Trainer::new(TrainConfig::default(), Params::default());
    let ck = t.checkpoint(0.0);
    let ck_path = dir.join("run.ckpt.json");
    std::fs::write(&ck_path, serde_json::to_string(&ck).unwrap()).unwrap();
    let out = dir.join("last.onnx");
    assert_eq!(export_checkpoint(&ck_path, &out).unwrap(), 0);
    // The same bytes as exporting the trainer's weights directly.
    let direct = dir.join("direct.onnx");
    export_policy(&t.weights(), &ck.config, &direct, &[]).unwrap();
    assert_eq!(
        std::fs::read(&out).unwrap(),
        std::fs::read(&direct).unwrap()
    );
    SacPolicy::load(&out).unwrap();
    // A missing or unreadable checkpoint: a clear error, nothing written.
    let err = export_checkpoint(&dir.join("nope.json"), &dir.join("x.onnx")).unwrap_err();
    assert!(matches!(err, TrainError::Io { .. }), "{err}");
    std::fs::write(dir.join("bad.json"), "{").unwrap();
    let err = export_checkpoint(&dir.join("bad.json"), &dir.join("x.onnx")).unwrap_err();
    assert!(matches!(err, TrainError::Json { .. }), "{err}");
    assert!(!dir.join("x.onnx").exists());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_soup_averages_its_members_and_refuses_ones_that_disagree() {
    let dir = std::env::temp_dir().join(format!("cdpr-soup-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let member = |name: &str, edit: &dyn Fn(&mut TrainConfig)| {
        let mut cfg = TrainConfig::default();
        edit(&mut cfg);
        let t = Trainer::new(cfg.clone(), Params::default());
        let p = dir.join(name);
        export_policy(&t.weights(), &cfg, &p, &[]).unwrap();
        (p, t.weights())
    };
    let led = |seed| {
        move |c: &mut TrainConfig| {
            c.seed = seed;
            c.env.obstacle_lead_s = 0.5;
        }
    };
    let (a, wa) = member("a.onnx", &led(1));
    let (b, wb) = member("b.onnx", &led(2));
    let (c, wc) = member("c.onnx", &led(3));
    let out = dir.join("soup.onnx");
    let record = soup(&[a.clone(), b.clone(), c.clone()], &out).unwrap();
    assert_eq!(record.members.len(), 3);
    assert_eq!(record.members[1].config.seed, 2);
    let got = onnx::import(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(got.weights, PolicyWeights::mean(&[wa, wb, wc]).unwrap());
    assert_eq!(got.meta(onnx::META_OBSTACLE_LEAD), Some("0.5"));
    assert!(got.meta(META_SOUP).unwrap().contains("b.onnx"));
    let written: SoupRecord =
        serde_json::from_str(&std::fs::read_to_string(soup_record_path(&out)).unwrap()).unwrap();
    assert_eq!(written, record);
    let p = SacPolicy::load(&out).unwrap();
    assert_eq!(env_config_of(&p).unwrap().obstacle_lead_s, 0.5);

    // Members that mean other things by their inputs or outputs are not averaged, and
    // nothing is written.
    let out2 = dir.join("refused.onnx");
    let (unled, _) = member("unled.onnx", &|c| c.seed = 4);
    let err = soup(&[a.clone(), unled], &out2).unwrap_err();
    assert!(
        matches!(err, TrainError::SoupMetadata { key, .. } if key == onnx::META_OBSTACLE_LEAD),
        "{err}"
    );
    let (wider, _) = member("wider.onnx", &|c| {
        led(5)(c);
        c.env.lateral_offset_m = 0.3;
    });
    let err = soup(&[a.clone(), wider], &out2).unwrap_err();
    assert!(matches!(err, TrainError::SoupEnvironment { .. }), "{err}");
    let (gained, _) = member("gained.onnx", &|c| {
        led(6)(c);
        c.output.output_gain = 1.1;
    });
    let err = soup(&[a.clone(), gained], &out2).unwrap_err();
    assert!(
        matches!(
            err,
            TrainError::Soup(SoupError::ActionScale { member: 1, .. })
        ),
        "{err}"
    );
    let err = soup(std::slice::from_ref(&a), &out2).unwrap_err();
    assert!(matches!(err, TrainError::SoupMembers(1)), "{err}");
    let err = soup(&[a.clone(), dir.join("nope.onnx")], &out2).unwrap_err();
    assert!(matches!(err, TrainError::Io { .. }), "{err}");
    std::fs::write(dir.join("junk.onnx"), b"junk").unwrap();
    let err = soup(&[a, dir.join("junk.onnx")], &out2).unwrap_err();
    assert!(
        matches!(&err, TrainError::In { path, source } if path.ends_with("junk.onnx")
            && matches!(**source, TrainError::Onnx(OnnxError::Decode(_)))),
        "{err}"
    );
    assert!(!out2.exists());
    std::fs::remove_dir_all(&dir).ok();
}

/// A run from its files, as `cdpr train` starts it: fresh from a settings file, then resumed
/// from its checkpoint with a next phase, and refused a starting policy of another gain.
#[test]
fn a_run_from_its_files_writes_them_resumes_and_takes_the_next_phase() {
    use cdpr_train::run::{RunOptions, prepare, run};
    let dir = std::env::temp_dir().join(format!("cdpr-run-files-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let settings = r#"
        [schedule]
        envs = 2
        warmup_transitions = 128
        updates_per_step = 1
        max_updates = 20
        eval_every_updates = 10
        eval_episodes = 2
        checkpoint_every_updates = 10
        progress_every_s = 0.0
        [imitation]
        updates = 10
        updates_per_step = 1
        [sac]
        batch = 16
        replay_capacity = 5000
        [deploy]
        every_updates = 0
    "#;
    let first = dir.join("first.toml");
    std::fs::write(&first, settings).unwrap();
    let out = dir.join("run.onnx");
    let options = RunOptions {
        stages: 2,
        out: out.clone(),
        config: Some(first),
        seed: Some(3),
        max_wall_s: None,
        max_updates: None,
        resume: true,
        init_policy: None,
    };
    let mut lines = Vec::new();
    let trainer = prepare(&options, |l| lines.push(l.to_string())).unwrap();
    assert!(
        lines.is_empty(),
        "no checkpoint yet: a fresh run ({lines:?})"
    );
    let done = run(trainer, &options, |_| {}).unwrap();
    assert_eq!(done.summary.updates, 20);
    assert!(done.wrote_model);
    for f in ["run.onnx", "run.json", "run.ckpt.json"] {
        assert!(dir.join(f).exists(), "{f} not written");
    }
    SacPolicy::load(&out).unwrap();

    // The next phase: more updates, another output gain (the best evaluation restarts).
    let second = dir.join("second.toml");
    std::fs::write(
        &second,
        format!("{settings}\n[output]\noutput_gain = 1.05\n")
            .replace("max_updates = 20", "max_updates = 30"),
    )
    .unwrap();
    let next = RunOptions {
        config: Some(second),
        ..options.clone()
    };
    let mut lines = Vec::new();
    let trainer = prepare(&next, |l| lines.push(l.to_string())).unwrap();
    assert_eq!(trainer.total_updates(), 20);
    assert_eq!(trainer.cfg.output.output_gain, 1.05);
    assert_eq!(trainer.cfg.seed, 3, "the seed stays the run's");
    assert!(lines.iter().any(|l| l.contains("resuming")), "{lines:?}");
    assert!(lines.iter().any(|l| l.contains("restarts")), "{lines:?}");
    let done = run(trainer, &next, |_| {}).unwrap();
    assert_eq!(done.summary.updates, 30);

    // A starting policy of another deployed scale is refused, naming the file.
    let given = RunOptions {
        init_policy: Some(out.clone()),
        resume: false,
        out: dir.join("other.onnx"),
        ..options.clone()
    };
    let err = prepare(&given, |_| {}).err().unwrap();
    assert!(
        matches!(&err, TrainError::In { path, source } if path == &out
            && matches!(**source, TrainError::ActionScale { .. })),
        "{err}"
    );
    // Stages other than 1 or 2 and unreadable settings are refused before anything runs.
    let bad = RunOptions {
        stages: 3,
        ..options.clone()
    };
    assert!(matches!(
        prepare(&bad, |_| {}).err().unwrap(),
        TrainError::Stages(3)
    ));
    let missing = RunOptions {
        config: Some(dir.join("nope.toml")),
        ..options
    };
    assert!(matches!(
        prepare(&missing, |_| {}).err().unwrap(),
        TrainError::Io { .. }
    ));
    std::fs::remove_dir_all(&dir).ok();
}
