//! The fuzz targets' bodies over their seed corpora and every input a fuzzing run found that
//! crashed (`fuzz/regressions/<target>/`): each parser returns Ok or an error, never panics.
//! `cargo +nightly fuzz run <target>` (see fuzz/README.md) explores beyond these.

use std::path::{Path, PathBuf};

use huauv::agents::dsac::policy_file::{fnv1a64, load_policy_from_bytes};

fn inputs(target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let mut out = Vec::new();
    for dir in [
        root.join("corpus").join(target),
        root.join("regressions").join(target),
    ] {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            if e.path().is_file() {
                out.push((e.path(), std::fs::read(e.path()).unwrap()));
            }
        }
    }
    out
}

fn texts(target: &str) -> Vec<(PathBuf, String)> {
    inputs(target)
        .into_iter()
        .filter_map(|(p, b)| String::from_utf8(b).ok().map(|t| (p, t)))
        .collect()
}

#[test]
fn scene_and_vehicle_and_config_parsers_never_panic() {
    let scenes = texts("scene_toml");
    assert!(scenes.len() >= 2, "the seed corpus holds the two scenes");
    for (path, text) in scenes {
        if let Ok(scene) = huauv::Scene::from_toml_str(&text, &path.display().to_string()) {
            let mut env = huauv::MonitoringEnv::new(
                scene,
                huauv::Domain::Water,
                huauv::physics::VehicleParams::builtin(),
            );
            env.reset(0);
            let _ = env.step(huauv::Action {
                v_m_s: 0.5,
                w_rad_s: 0.2,
                climb_m_s: 0.0,
            });
        }
    }
    for (path, text) in texts("vehicle_toml") {
        let _ = huauv::physics::VehicleParams::from_toml_str(&text, &path.display().to_string());
    }
    let distill = texts("distill_config");
    assert!(
        !distill.is_empty(),
        "the seed corpus holds the shipped DAgger settings"
    );
    for (path, text) in distill {
        let origin = path.display().to_string();
        let _ = huauv::learn::distill::DistillConfig::from_toml_str(&text, &origin);
    }
    for (path, text) in texts("train_config") {
        let _ = huauv::agents::dsac::DsacConfig::from_toml_str(&text, &path.display().to_string());
    }
}

#[test]
fn csv_readers_never_panic() {
    let scene = huauv::Scene::builtin("env2").unwrap();
    for (path, text) in texts("poses_csv") {
        let _ = huauv::sensors::io::parse_poses_csv(&text, &path.display().to_string(), &scene);
    }
    for (path, text) in texts("trials_csv") {
        if let Ok(records) =
            huauv::eval::report::parse_trials_csv(&text, &path.display().to_string())
        {
            let _ = huauv::eval::report::summarise(&records, 0.1);
        }
    }
}

#[test]
fn checkpoint_readers_never_panic() {
    let actor = std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/policies/dsac_air/actor.bpk"),
    )
    .unwrap();
    let state = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/policies/dsac_air/state.json"),
    )
    .unwrap();
    for (_, text) in texts("checkpoint_state") {
        let _ = load_policy_from_bytes(&text, &actor, Path::new("fuzz"));
    }
    let shipped = format!("{:016x}", fnv1a64(&actor));
    for (_, bytes) in inputs("checkpoint_actor") {
        let rehashed = state.replace(&shipped, &format!("{:016x}", fnv1a64(&bytes)));
        let _ = load_policy_from_bytes(&rehashed, &bytes, Path::new("fuzz"));
    }
}
