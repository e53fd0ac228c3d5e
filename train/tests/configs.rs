//! The training settings kept beside the models and experiments (`docs/training-runs/*.toml`)
//! and the teacher settings of `config/detour-*.toml` still parse, so that the commands the
//! docs give still run.

use std::path::Path;

use cdpr_coordinator::detour::DetourConfig;
use cdpr_train::trainer::TrainConfig;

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
fn every_kept_training_config_parses() {
    let files = tomls("docs/training-runs", "");
    assert!(files.len() >= 10, "{files:?}");
    for p in files {
        let text = std::fs::read_to_string(&p).expect("readable");
        if let Err(e) = toml::from_str::<TrainConfig>(&text) {
            panic!("{}: {e}", p.display());
        }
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
