//! DSAC collecting from the native vector env (`huauv::learn::dsac::vector`, `huauv train
//! --algo dsac --envs N`): the same seed gives the same run bit for bit, a short run learns,
//! what it writes loads as `dsac:FOLDER`, and bad settings are refused by name.

use std::process::Command;

mod common;

use huauv::agents::dsac::nets::InferenceActor;
use huauv::agents::dsac::{DsacConfig, EpisodeEnd};
use huauv::agents::policy_by_name;
use huauv::learn::dsac::vector::{IterationRecord, VectorOptions, train};
use huauv::physics::VehicleParams;
use huauv::scene::{Domain, Scene};
use huauv::task::MonitoringEnv;

fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("huauv-dsacvec-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Small networks on one thread, Env 1 in air, every env on the LiDAR's full view.
fn small(config: DsacConfig, envs: usize, env_steps: u64) -> VectorOptions {
    let mut options = VectorOptions::new(
        vec![Scene::builtin("env1").unwrap()],
        Domain::Air,
        config,
        envs,
        env_steps,
    );
    options.threads = 1;
    options.narrow_view_fraction = 0.0;
    options.checkpoint_every = 0;
    options
}

/// The log's rows without the timing columns (the last three).
fn untimed_log(dir: &std::path::Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("iterations.csv"))
        .unwrap()
        .lines()
        .map(|l| l.rsplitn(4, ',').last().unwrap().to_string())
        .collect()
}

/// One thread, one seed: the same log and the same actor, bit for bit, across the warm-up and
/// the updates; another seed gives another run.
#[test]
fn the_same_seed_gives_the_same_run() {
    let config = DsacConfig {
        hidden: 16,
        quantiles: 8,
        batch_size: 32,
        warmup_steps: 64,
        updates_per_step: 0.125,
        episode_steps: Some(20),
        seed: 5,
        ..DsacConfig::default()
    };
    let run = |config: DsacConfig, name: &str| {
        let out = scratch(name);
        let mut options = small(config, 8, 8 * 8 * 4);
        options.iteration_steps = 8;
        options.out = Some(out.clone());
        let outcome = train(&options, &mut |_| {}).unwrap();
        (outcome, out)
    };
    let (a, dir_a) = run(config.clone(), "same-a");
    let (b, dir_b) = run(config.clone(), "same-b");
    let (c, dir_c) = run(DsacConfig { seed: 6, ..config }, "same-c");
    assert_eq!(a.iterations.len(), 4);
    // 256 steps; learning starts with the step that fills the buffer to the warm-up's 64, so
    // 200 steps count: 200 / 8 = 25 updates.
    assert_eq!(a.progress.updates, 25);
    assert!(a.iterations.iter().any(|r| r.episodes > 0));
    assert_eq!(untimed_log(&dir_a), untimed_log(&dir_b));
    let weights = |o: &huauv::learn::dsac::vector::VectorOutcome| {
        InferenceActor::from_actor(&o.learner.actor)
    };
    assert_eq!(weights(&a), weights(&b));
    assert_ne!(weights(&a), weights(&c));
    assert_ne!(untimed_log(&dir_a), untimed_log(&dir_c));
    for dir in [dir_a, dir_b, dir_c] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

fn returns_and_collisions(records: &[IterationRecord]) -> (f64, u64) {
    common::returns_and_collisions(records.iter().map(|r| (r.mean_return, r.collisions)))
}

/// The warm-up's random driving mostly ends in the walls; 40,960 steps later (about 9,200
/// updates of small networks, ~17 s on one core) the policy keeps clear and its return is far
/// higher.
#[test]
fn a_short_run_learns() {
    let out = scratch("learns");
    let config = DsacConfig {
        hidden: 64,
        quantiles: 16,
        batch_size: 128,
        warmup_steps: 4096,
        updates_per_step: 0.25,
        episode_steps: Some(256),
        seed: 1,
        ..DsacConfig::default()
    };
    let mut options = small(config, 64, LEARN_STEPS);
    options.out = Some(out.clone());
    let outcome = train(&options, &mut |_| {}).unwrap();
    let records = &outcome.iterations;
    assert_eq!(records.len() as u64, LEARN_STEPS / 1024);
    let (first, first_collisions) = returns_and_collisions(&records[..6]);
    let (last, last_collisions) = returns_and_collisions(&records[records.len() - 6..]);
    // Measured (seed 1): -83.1 with 9 collisions in the first 6 iterations, 42.1 with 1 in the
    // last 6; the bar asks for 30 more, a quarter of the 125 gained. (The 64 envs start
    // together, so their truncations all fall in the same iterations; the early iterations'
    // episodes are the collisions.)
    assert!(
        last > first + 30.0,
        "mean return {first:.1} in the first 6 iterations, {last:.1} in the last 6"
    );
    assert!(
        last_collisions < first_collisions,
        "{first_collisions} collisions in the first 6 iterations, {last_collisions} in the last 6"
    );
    // The run folder is a DSAC policy folder: it loads as `dsac:FOLDER` and drives.
    let log = std::fs::read_to_string(out.join("iterations.csv")).unwrap();
    assert_eq!(log.lines().count(), records.len() + 1);
    assert!(log.starts_with("iteration,env_steps,updates,episodes,mean_return,collisions,"));
    let scene = Scene::builtin("env1").unwrap();
    let mut policy = policy_by_name(&format!("dsac:{}", out.display()), &scene.task).unwrap();
    policy.prepare(&scene, &VehicleParams::builtin()).unwrap();
    let mut env = MonitoringEnv::new(scene, Domain::Air, VehicleParams::builtin());
    let mut obs = env.reset(3);
    policy.reset(3);
    for _ in 0..50 {
        let action = policy.act(&obs);
        assert!(action.v_m_s.is_finite() && action.w_rad_s.is_finite());
        obs = env.step(action).unwrap().observation;
    }
    let _ = std::fs::remove_dir_all(&out);
}

const LEARN_STEPS: u64 = 40 * 1024;

#[test]
fn bad_settings_are_refused_by_name() {
    let refused = |options: VectorOptions| {
        train(&options, &mut |_| {})
            .err()
            .expect("refused")
            .to_string()
    };
    let base = || small(DsacConfig::default(), 8, 64);
    let cases: Vec<(VectorOptions, &str)> = vec![
        (
            {
                let mut o = base();
                o.config.guarded = true;
                o
            },
            "guarded",
        ),
        (
            {
                let mut o = base();
                o.envs = 0;
                o
            },
            "envs",
        ),
        (
            {
                let mut o = base();
                o.config.episode_end = EpisodeEnd::FirstVisit;
                o
            },
            "episode_end",
        ),
        (
            {
                let mut o = base();
                o.config.range_memory_s = 3.0;
                o.scenes = vec![Scene::builtin("crossing3d").unwrap()];
                o
            },
            "range_memory_s",
        ),
        (
            {
                let mut o = base();
                o.config.batch_size = 0;
                o
            },
            "batch_size",
        ),
        (
            {
                let mut o = base();
                o.config.start_near_obstacles_fraction = Some(1.5);
                o
            },
            "start_near_obstacles_fraction",
        ),
        (
            {
                let mut o = base();
                o.config.guard_imitation = 0.5;
                o
            },
            "guard_imitation",
        ),
        (
            {
                let mut o = base();
                o.narrow_view_fraction = 1.5;
                o
            },
            "narrow_view_fraction",
        ),
        (
            {
                let mut o = base();
                o.envs = 7;
                o.scenes.push(Scene::builtin("env2").unwrap());
                o
            },
            "do not split evenly",
        ),
    ];
    for (options, field) in cases {
        let err = refused(options);
        assert!(err.contains(field), "{field}: {err}");
    }
}

/// The command line: --envs puts DSAC on the vector env; what only the workers' path has is
/// refused by name, and a folder holding a run is not written over.
#[test]
fn the_command_line_refuses_what_the_vector_path_does_not_take() {
    let huauv = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_huauv"))
            .args(args)
            .output()
            .unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let dir = scratch("cli");
    let d = dir.display().to_string();
    let (ok, err) = huauv(&["train", "--envs", "8", "--workers", "3", "--out", &d]);
    assert!(!ok && err.contains("--workers"), "{err}");
    let (ok, err) = huauv(&["train", "--envs", "8", "--episodes", "10", "--out", &d]);
    assert!(!ok && err.contains("--episodes"), "{err}");
    let (ok, err) = huauv(&["train", "--envs", "8", "--guarded", "--out", &d]);
    assert!(!ok && err.contains("--guarded"), "{err}");
    let (ok, err) = huauv(&["train", "--envs", "8", "--resume", &d]);
    assert!(!ok && err.contains("--resume"), "{err}");
    let (ok, err) = huauv(&["train", "--snapshot-every", "5", "--out", &d]);
    assert!(!ok && err.contains("--snapshot-every"), "{err}");
    let (ok, err) = huauv(&[
        "train",
        "--algo",
        "ppo",
        "--vector-threads",
        "1",
        "--out",
        &d,
    ]);
    assert!(!ok && err.contains("--vector-threads"), "{err}");
    let (ok, err) = huauv(&["train", "--envs", "0", "--out", &d]);
    assert!(!ok && err.contains("envs"), "{err}");
    let (ok, err) = huauv(&[
        "train",
        "--envs",
        "8",
        "--env-steps",
        "256",
        "--warmup-steps",
        "64",
        "--batch-size",
        "16",
        "--hidden",
        "8",
        "--quantiles",
        "4",
        "--out",
        &d,
    ]);
    assert!(ok, "{err}");
    assert!(dir.join("checkpoint").exists() && dir.join("iterations.csv").exists());
    let (ok, err) = huauv(&["train", "--envs", "8", "--env-steps", "256", "--out", &d]);
    assert!(!ok && err.contains("already holds a run"), "{err}");
    let (ok, err) = huauv(&["bench", "train", "--algo", "a2c"]);
    assert!(!ok && err.contains("unknown --algo"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `collision_reward` replaces the scene's -100 in training: over the warm-up (random actions
/// from the seed, the same in both runs) Env 2's episodes collide the same way, and the
/// returns differ by the penalties' difference times the collisions. Snapshots are policy
/// folders named by env steps, taken every `snapshot_every` iterations.
#[test]
fn the_collision_reward_is_the_runs_and_snapshots_are_taken_on_schedule() {
    let config = DsacConfig {
        hidden: 8,
        quantiles: 4,
        batch_size: 16,
        warmup_steps: 1_000_000,
        episode_steps: Some(200),
        seed: 2,
        ..DsacConfig::default()
    };
    let run = |collision_reward: Option<f32>, name: &str| {
        let out = scratch(name);
        let mut options = small(
            DsacConfig {
                collision_reward,
                ..config.clone()
            },
            32,
            32 * 16 * 40,
        );
        options.scenes = vec![Scene::builtin("env2").unwrap()];
        options.snapshot_every = 16;
        options.out = Some(out.clone());
        (train(&options, &mut |_| {}).unwrap(), out)
    };
    let (base, base_dir) = run(None, "collide-base");
    let (harsh, harsh_dir) = run(Some(-1000.0), "collide-harsh");
    let total = |o: &huauv::learn::dsac::vector::VectorOutcome| {
        let returns: f64 = o
            .iterations
            .iter()
            .filter(|r| r.episodes > 0)
            .map(|r| r.mean_return * r.episodes as f64)
            .sum();
        let collisions: u64 = o.iterations.iter().map(|r| r.collisions).sum();
        (returns, collisions)
    };
    let ((base_return, base_hits), (harsh_return, harsh_hits)) = (total(&base), total(&harsh));
    assert!(base_hits > 0, "random driving among the risers collides");
    assert_eq!(base_hits, harsh_hits);
    let want = base_return - 900.0 * base_hits as f64;
    assert!(
        (harsh_return - want).abs() < 1e-3 * want.abs(),
        "{harsh_return} vs {want}"
    );
    // 40 iterations of 512 env steps: snapshots after iterations 16 and 32.
    let mut snaps: Vec<String> = std::fs::read_dir(base_dir.join("snapshots"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    snaps.sort();
    assert_eq!(snaps, ["000000008192", "000000016384"]);
    let scene = Scene::builtin("env2").unwrap();
    let path = base_dir.join("snapshots").join(&snaps[0]);
    policy_by_name(&format!("dsac:{}", path.display()), &scene.task).unwrap();
    for dir in [base_dir, harsh_dir] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

/// `start_near_obstacles_fraction` reaches the envs: driving at random (the warm-up) from starts
/// beside Env 2's risers collides more often than from the ordinary starts, 1 m clear.
#[test]
fn starts_near_the_obstacles_reach_dsacs_envs() {
    let collisions = |fraction: Option<f32>| -> u64 {
        let mut options = small(
            DsacConfig {
                hidden: 8,
                quantiles: 4,
                batch_size: 16,
                warmup_steps: 1_000_000,
                episode_steps: Some(200),
                start_near_obstacles_fraction: fraction,
                seed: 4,
                ..DsacConfig::default()
            },
            32,
            32 * 16 * 20,
        );
        options.scenes = vec![Scene::builtin("env2").unwrap()];
        let run = train(&options, &mut |_| {}).unwrap();
        run.iterations.iter().map(|r| r.collisions).sum()
    };
    let (ordinary, near) = (collisions(None), collisions(Some(1.0)));
    assert!(
        near > ordinary,
        "{near} collisions from beside the risers, {ordinary} from 1 m clear"
    );
}

/// `range_memory_s` on the vector path: each env keeps its episode's memory, so a run with it
/// differs from one without, gives the same run bit for bit from the same seed, and its
/// snapshots carry the memory into the policy that evaluation loads.
#[test]
fn the_range_memory_is_kept_per_env_and_reaches_the_snapshots() {
    let run = |range_memory_s: f32, name: &str| {
        let out = scratch(name);
        let mut options = small(
            DsacConfig {
                hidden: 8,
                quantiles: 4,
                batch_size: 16,
                warmup_steps: 256,
                episode_steps: Some(100),
                range_memory_s,
                seed: 5,
                ..DsacConfig::default()
            },
            16,
            16 * 16 * 6,
        );
        options.scenes = vec![Scene::builtin("env2").unwrap()];
        options.narrow_view_fraction = 1.0;
        options.snapshot_every = 3;
        options.out = Some(out.clone());
        train(&options, &mut |_| {}).unwrap();
        (untimed_log(&out), out)
    };
    let (plain, plain_dir) = run(0.0, "memory-off");
    let (first, first_dir) = run(20.0, "memory-a");
    let (again, again_dir) = run(20.0, "memory-b");
    assert_eq!(first, again, "the same seed, the same run");
    assert_ne!(
        first, plain,
        "the sonar's view with a memory is another input"
    );
    let snapshot = first_dir.join("snapshots").join("000000000768");
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(snapshot.join("state.json")).unwrap())
            .unwrap();
    assert_eq!(
        state["config"]["range_memory_s"].as_f64(),
        Some(20.0),
        "the snapshot's settings keep the memory"
    );
    let scene = Scene::builtin("env2").unwrap();
    policy_by_name(&format!("dsac:{}", snapshot.display()), &scene.task).unwrap();
    for dir in [plain_dir, first_dir, again_dir] {
        let _ = std::fs::remove_dir_all(dir);
    }
}
