//! The learners on the 3-D task (`task.vertical`, the crossing scene): PPO and DSAC on the
//! native vector env take its three-value action and its vertical block with the same code as
//! the 2-D task; what they write loads as a policy that climbs and dives; a saved replay of
//! three-value actions reads back; a 2-D policy and the plane-only learners refuse the 3-D
//! task by name.

mod common;

use huauv::agents::dsac::DsacConfig;
use huauv::agents::policy_by_name;
use huauv::learn::dsac::replay::{ReplayBuffer, Transition};
use huauv::learn::dsac::vector::{VectorOptions, train as train_dsac};
use huauv::learn::ppo::{PpoConfig, PpoOptions, train as train_ppo};
use huauv::physics::VehicleParams;
use huauv::scene::{Domain, Scene};
use huauv::task::MonitoringEnv;

fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("huauv-learn3d-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn crossing3d() -> Scene {
    Scene::builtin("crossing3d").unwrap()
}

/// Drives `policy` (by name) for `steps` steps of crossing3d from air; returns the climb
/// set-points it gave.
fn climbs_of(name: &str, steps: usize) -> Vec<f32> {
    let scene = crossing3d();
    let mut policy = policy_by_name(name, &scene.task).unwrap();
    policy.prepare(&scene, &VehicleParams::builtin()).unwrap();
    let mut env = MonitoringEnv::new(scene, Domain::Air, VehicleParams::builtin());
    let mut obs = env.reset(7);
    policy.reset(7);
    let mut climbs = Vec::new();
    for _ in 0..steps {
        let action = policy.act(&obs);
        assert!(action.v_m_s.is_finite() && action.w_rad_s.is_finite());
        climbs.push(action.climb_m_s);
        let result = env.step(action).unwrap();
        if result.terminated || result.truncated {
            break;
        }
        obs = result.observation;
    }
    climbs
}

fn ppo_options(
    config: &PpoConfig,
    env_steps: u64,
    out: &std::path::Path,
    resume: bool,
) -> PpoOptions {
    PpoOptions {
        scenes: vec![crossing3d()],
        domain: Domain::Air,
        vehicle: VehicleParams::builtin(),
        config: config.clone(),
        env_steps,
        out: Some(out.to_path_buf()),
        resume,
        checkpoint_every: 0,
        snapshot_every: 0,
    }
}

/// PPO trains in crossing3d with three outputs; the run loads as `ppo:FOLDER`, climbs within
/// the task's bound, and resumes; the same seed gives the same log.
#[test]
fn ppo_learns_in_the_3d_task_with_a_climb_in_its_action() {
    let config = PpoConfig {
        envs: 16,
        rollout_steps: 32,
        episode_steps: 64,
        hidden: 16,
        epochs: 2,
        minibatches: 4,
        threads: 1,
        seed: 3,
        ..PpoConfig::default()
    };
    let run = |name: &str| {
        let out = scratch(name);
        let options = ppo_options(&config, 3 * 16 * 32, &out, false);
        let outcome = train_ppo(&options, &mut |_| {}).unwrap();
        (outcome, out)
    };
    let (a, dir_a) = run("ppo-a");
    let (_, dir_b) = run("ppo-b");
    assert_eq!(a.learner.action_dim, 3);
    let log = |d: &std::path::Path| {
        std::fs::read_to_string(d.join("iterations.csv"))
            .unwrap()
            .lines()
            .map(|l| l.split(',').take(6).collect::<Vec<_>>().join(","))
            .collect::<Vec<_>>()
    };
    assert_eq!(log(&dir_a), log(&dir_b));
    let climbs = climbs_of(&format!("ppo:{}", dir_a.display()), 60);
    let bound = crossing3d().task.climb_max_m_s;
    assert!(climbs.iter().all(|c| c.abs() <= bound + 1e-6), "{climbs:?}");
    assert!(climbs.iter().any(|c| c.abs() > 1e-3), "{climbs:?}");
    // A resumed run goes on from the checkpoint's three-output networks.
    let options = ppo_options(&config, 4 * 16 * 32, &dir_a, true);
    let resumed = train_ppo(&options, &mut |_| {}).unwrap();
    assert_eq!(resumed.progress.iterations, 4);
    // A 3-D run cannot resume on the 2-D task.
    let err = match train_ppo(
        &PpoOptions {
            scenes: vec![Scene::builtin("env1").unwrap()],
            env_steps: 5 * 16 * 32,
            ..options
        },
        &mut |_| {},
    ) {
        Ok(_) => panic!("a 3-D run resumed on the 2-D task"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("action values"), "{err}");
    for d in [dir_a, dir_b] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// DSAC on the vector env trains in crossing3d (three-value actions in its replay) and its
/// run loads as `dsac:FOLDER` and climbs; the same seed gives the same actor.
#[test]
fn dsac_at_scale_learns_in_the_3d_task() {
    let config = DsacConfig {
        hidden: 16,
        quantiles: 8,
        batch_size: 32,
        warmup_steps: 64,
        updates_per_step: 0.125,
        episode_steps: Some(40),
        seed: 2,
        ..DsacConfig::default()
    };
    let run = |name: &str| {
        let out = scratch(name);
        let mut options =
            VectorOptions::new(vec![crossing3d()], Domain::Air, config.clone(), 8, 256);
        options.threads = 1;
        options.iteration_steps = 8;
        options.checkpoint_every = 0;
        options.out = Some(out.clone());
        (train_dsac(&options, &mut |_| {}).unwrap(), out)
    };
    let (a, dir_a) = run("dsac-a");
    let (b, dir_b) = run("dsac-b");
    assert_eq!(a.learner.action_dim, 3);
    assert!(a.progress.updates > 0);
    let actor = |o: &huauv::learn::dsac::vector::VectorOutcome| {
        huauv::agents::dsac::nets::InferenceActor::from_actor(&o.learner.actor)
    };
    assert_eq!(actor(&a), actor(&b));
    let climbs = climbs_of(&format!("dsac:{}", dir_a.display()), 40);
    assert!(climbs.iter().any(|c| c.abs() > 1e-3), "{climbs:?}");
    for d in [dir_a, dir_b] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// A buffer of three-value actions saves under its own header and reads back whole; a
/// two-value buffer keeps the format it had.
#[test]
fn a_replay_of_three_value_actions_reads_back() {
    let mut buffer = ReplayBuffer::with_action_dim(4, 2, 3);
    for i in 0..6 {
        buffer.push_row(
            &[i as f32, 1.0],
            &[0.1 * i as f32, -0.5, 0.25],
            i as f32,
            &[0.0, i as f32],
            i == 5,
            None,
        );
    }
    let bytes = buffer.to_bytes();
    assert_eq!(&bytes[..8], b"HUAUVRB3");
    assert_eq!(ReplayBuffer::from_bytes(&bytes).unwrap(), buffer);
    let mut rng = huauv::rng::stream(1, "test");
    let batch = buffer.sample(5, &mut rng);
    assert_eq!(batch.action.len(), 15);
    assert!(ReplayBuffer::from_bytes(&bytes[..bytes.len() - 4]).is_err());
    let mut two = ReplayBuffer::new(4, 2);
    two.push(&Transition {
        obs: vec![0.0, 1.0],
        action: [0.3, 0.4],
        reward: 1.0,
        next_obs: vec![1.0, 0.0],
        done: false,
        guard_command: None,
    });
    assert_eq!(&two.to_bytes()[..8], b"HUAUVRB2");
}

/// A policy trained in the plane refuses the 3-D task by name; the learners that act in the
/// plane only (DSAC's K workers, the distillation) refuse it before they write anything.
#[test]
fn the_plane_only_policies_and_learners_refuse_the_3d_task() {
    let scene = crossing3d();
    let mut policy = policy_by_name("rl", &scene.task).unwrap();
    let err = policy
        .prepare(&scene, &VehicleParams::builtin())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("action values") && err.contains("3-D"),
        "{err}"
    );
    let out = scratch("workers");
    let exe = env!("CARGO_BIN_EXE_huauv");
    let status = std::process::Command::new(exe)
        .args([
            "train",
            "--scene",
            "crossing3d",
            "--episodes",
            "1",
            "--workers",
            "1",
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&status.stderr);
    assert!(!status.status.success());
    assert!(
        stderr.contains("3-D task") && stderr.contains("--algo ppo"),
        "{stderr}"
    );
    assert!(!out.exists(), "the refused run wrote {}", out.display());
}
