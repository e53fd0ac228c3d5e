//! The settings files that produce the shipped models (`models/recipe/*.toml`,
//! `config/sac-scratch.toml`) and the teacher settings of `config/detour-*.toml` parse and
//! validate, so that the commands the docs give
//! still run; and the older flat layout of training settings loads as the grouped one.

use std::path::Path;

use cdpr_teacher::DetourConfig;
use cdpr_train::TrainConfig;
use cdpr_train::config::legacy::{FLAT_KEYS, LegacyError};
use cdpr_train::files::read_config;

fn tomls(dir: &str, prefix: &str) -> Vec<std::path::PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(dir);
    let mut files: Vec<_> = std::fs::read_dir(&root)
        .unwrap_or_else(|e| panic!("{}: {e}", root.display()))
        .map(|e| e.expect("directory entry").path())
        .filter(|p| {
            p.extension().is_some_and(|x| x == "toml")
                && p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with(prefix))
        })
        .collect();
    files.sort();
    files
}

#[test]
fn every_recipe_of_the_shipped_models_parses_and_validates() {
    let files = tomls("models/recipe", "");
    // 15 phases, 6 fine-tunes of the first soup, 4 members of the committed one, and the
    // multi-obstacle fine-tune (an experiment: docs/LEARNING.md, "What we tried").
    assert_eq!(files.len(), 26, "{files:?}");
    for p in files {
        let cfg = read_config(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        cfg.validate()
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    }
}

#[test]
fn the_plain_sac_configuration_has_no_teacher_and_the_papers_budget() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/sac-scratch.toml");
    let cfg = read_config(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    cfg.validate().expect("valid");
    assert!(!cfg.imitation.teacher, "plain SAC imitates no teacher");
    assert_eq!(cfg.imitation.updates, 0);
    assert_eq!(cfg.schedule.max_episodes, 50_000);
    assert!(cfg.schedule.max_wall_s <= 7_200.0);
}

#[test]
fn the_committed_plain_sac_records_were_trained_with_the_shipped_configuration() {
    // `cdpr train --stages S --config config/sac-scratch.toml` reproduces them: the records'
    // settings are the file's, both strategies with the same seed and budget.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let shipped = read_config(&root.join("config/sac-scratch.toml")).expect("shipped config");
    for (file, stages) in [
        ("models/sac-scratch.json", 2),
        ("models/sac-scratch-one-stage.json", 1),
    ] {
        let text = std::fs::read_to_string(root.join(file)).expect("record");
        let record: cdpr_train::record::TrainSummary =
            serde_json::from_str(&text).unwrap_or_else(|e| panic!("{file}: {e}"));
        let mut want = shipped.clone();
        want.stages = stages;
        assert_eq!(record.config, want, "{file}");
        assert!(
            record.episodes <= 50_001,
            "{file}: {} episodes",
            record.episodes
        );
    }
}

#[test]
fn every_shipped_teacher_config_parses() {
    let files = tomls("config", "detour-");
    assert!(!files.is_empty());
    for p in files {
        let text = std::fs::read_to_string(&p).expect("readable");
        let c: DetourConfig =
            toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        // Each passes over in one way or the other.
        assert!(c.over || c.over_told, "{}", p.display());
    }
}

#[test]
fn the_flat_layout_loads_as_the_grouped_one() {
    // imitation_updates = 40 -> imitation.updates; [detour] -> [imitation.detour];
    // average_from_updates -> averaging.from_updates; seed and [env] stay where they are.
    let flat = r#"
        seed = 9
        max_updates = 77
        imitation_updates = 40
        curriculum_start_lateral_m = 2.5
        average_from_updates = 30
        output_gain = 1.05
        [detour]
        clearance_m = 0.41
        [env]
        obstacle_lead_s = 0.5
    "#;
    let grouped = r#"
        seed = 9
        [schedule]
        max_updates = 77
        [imitation]
        updates = 40
        [imitation.detour]
        clearance_m = 0.41
        [curriculum]
        start_lateral_m = 2.5
        [averaging]
        from_updates = 30
        [output]
        output_gain = 1.05
        [env]
        obstacle_lead_s = 0.5
    "#;
    let a: TrainConfig = toml::from_str(flat).unwrap();
    let b: TrainConfig = toml::from_str(grouped).unwrap();
    assert_eq!(a, b);
    assert_eq!(a.imitation.updates, 40);
    assert_eq!(a.imitation.detour.clearance_m, 0.41);
    assert_eq!(a.averaging.from_updates, 30);
    // What is written is the grouped form, and it reads back the same.
    let json = serde_json::to_value(&a).unwrap();
    assert_eq!(json["imitation"]["updates"], 40);
    assert!(json.get("imitation_updates").is_none());
    assert_eq!(serde_json::from_value::<TrainConfig>(json).unwrap(), a);
}

#[test]
fn every_flat_key_has_a_place_in_its_group() {
    let defaults = serde_json::to_value(TrainConfig::default()).unwrap();
    for (key, group, name) in FLAT_KEYS {
        assert!(
            defaults[group].get(name).is_some(),
            "{key} -> {group}.{name} is not a setting"
        );
    }
}

#[test]
fn a_setting_given_in_both_layouts_or_unknown_is_refused() {
    let both = "imitation_updates = 40\n[imitation]\nupdates = 50\n";
    let err = toml::from_str::<TrainConfig>(both).unwrap_err();
    let expected = LegacyError::Both {
        key: "imitation_updates",
        group: "imitation",
        name: "updates",
    };
    assert!(err.to_string().contains(&expected.to_string()), "{err}");
    let mut v = serde_json::json!({"imitation_updates": 1, "imitation": {"updates": 2}});
    assert_eq!(cdpr_train::config::legacy::group(&mut v), Err(expected));
    for unknown in ["no_such_setting = 1\n", "[schedule]\nno_such_setting = 1\n"] {
        let err = toml::from_str::<TrainConfig>(unknown).unwrap_err();
        assert!(err.to_string().contains("no_such_setting"), "{err}");
    }
}
