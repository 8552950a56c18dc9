//! PPO on the native vector env (`huauv::learn::ppo`, `huauv train --algo ppo`): it learns from
//! the task's reward on a small task, the same seed gives the same run bit for bit, what it
//! writes is a policy every command loads, and bad settings are refused by name.

use std::process::Command;

mod common;

use huauv::agents::policy_by_name;
use huauv::learn::ppo::{IterationRecord, PpoConfig, PpoOptions, train};
use huauv::physics::VehicleParams;
use huauv::scene::{Domain, Scene};
use huauv::task::MonitoringEnv;

fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("huauv-ppo-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A small task: Env 1 in air, short episodes, 64 envs on one thread, 4 passes of 8
/// minibatches over each rollout.
fn small(seed: u64) -> PpoConfig {
    PpoConfig {
        envs: 64,
        rollout_steps: 64,
        episode_steps: 256,
        hidden: 32,
        epochs: 4,
        minibatches: 8,
        threads: 1,
        seed,
        ..PpoConfig::default()
    }
}

fn options(config: PpoConfig, env_steps: u64, out: Option<std::path::PathBuf>) -> PpoOptions {
    PpoOptions {
        scenes: vec![Scene::builtin("env1").unwrap()],
        domain: Domain::Air,
        vehicle: VehicleParams::builtin(),
        config,
        env_steps,
        out,
        resume: false,
        checkpoint_every: 0,
        snapshot_every: 0,
    }
}

fn returns_and_collisions(records: &[IterationRecord]) -> (f64, u64) {
    common::returns_and_collisions(records.iter().map(|r| (r.mean_return, r.collisions)))
}

/// The untrained policy drives into the walls (the collision penalty, -100, ends its
/// episodes); 160,000 steps later the policy keeps clear and its return is far higher.
#[test]
fn a_short_run_learns_from_the_reward_alone() {
    let out = scratch("learns");
    let outcome = train(
        &PpoOptions {
            snapshot_every: 20,
            ..options(small(1), 160_000, Some(out.clone()))
        },
        &mut |_| {},
    )
    .unwrap();
    let records = &outcome.iterations;
    assert_eq!(records.len(), 40);
    let (first, first_collisions) = returns_and_collisions(&records[..6]);
    let (last, last_collisions) = returns_and_collisions(&records[records.len() - 6..]);
    assert!(
        last > first + 30.0,
        "mean return {first:.1} in the first 6 rollouts, {last:.1} in the last 6"
    );
    assert!(
        last_collisions < first_collisions,
        "{first_collisions} collisions in the first 6 rollouts, {last_collisions} in the last 6"
    );
    // The log has a row per rollout, and the run folder is a policy folder: it loads as
    // `ppo:FOLDER` and drives the vehicle.
    let log = std::fs::read_to_string(out.join("iterations.csv")).unwrap();
    assert_eq!(log.lines().count(), 41);
    assert!(log.starts_with("iteration,env_steps,episodes,mean_return,collisions,"));
    let scene = Scene::builtin("env1").unwrap();
    // Named for how it was made: `dsac:` refuses it and says so.
    let err = policy_by_name(&format!("dsac:{}", out.display()), &scene.task)
        .err()
        .unwrap();
    assert!(
        err.to_string().contains("trained by ppo; load it as ppo:"),
        "{err}"
    );
    let mut policy = policy_by_name(&format!("ppo:{}", out.display()), &scene.task).unwrap();
    assert_eq!(policy.name(), format!("ppo:{}", out.display()));
    policy.prepare(&scene, &VehicleParams::builtin()).unwrap();
    let mut env = MonitoringEnv::new(scene, Domain::Air, VehicleParams::builtin());
    let mut obs = env.reset(3);
    policy.reset(3);
    for _ in 0..50 {
        let action = policy.act(&obs);
        assert!(action.v_m_s.is_finite() && action.w_rad_s.is_finite());
        obs = env.step(action).unwrap().observation;
    }
    // A snapshot every 20 rollouts (of 4,096 steps), each a policy folder named by its steps.
    let mut snapshots: Vec<String> = std::fs::read_dir(out.join("snapshots"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    snapshots.sort();
    assert_eq!(snapshots, ["000000081920", "000000163840"]);
    let first = format!("ppo:{}/snapshots/000000081920", out.display());
    assert!(policy_by_name(&first, &Scene::builtin("env1").unwrap().task).is_ok());
    // Exported, the policy folder holds the actor and says how it was made; it loads as
    // `ppo:FOLDER` and acts as the run does.
    let exported = out.join("exported");
    huauv::learn::ppo::checkpoint::export_policy(&out.join("checkpoint"), &exported, "a test")
        .unwrap();
    let mut files: Vec<String> = std::fs::read_dir(&exported)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    assert_eq!(files, ["actor.bpk", "state.json"]);
    let state = std::fs::read_to_string(exported.join("state.json")).unwrap();
    assert!(
        state.contains("\"algo\": \"ppo\"") && state.contains("a test"),
        "{state}"
    );
    let scene = Scene::builtin("env1").unwrap();
    let mut from_run = policy_by_name(&format!("ppo:{}", out.display()), &scene.task).unwrap();
    let mut from_folder =
        policy_by_name(&format!("ppo:{}", exported.display()), &scene.task).unwrap();
    from_run.prepare(&scene, &VehicleParams::builtin()).unwrap();
    from_folder
        .prepare(&scene, &VehicleParams::builtin())
        .unwrap();
    from_run.reset(4);
    from_folder.reset(4);
    let mut env = MonitoringEnv::new(scene, Domain::Air, VehicleParams::builtin());
    let obs = env.reset(4);
    let (a, b) = (from_run.act(&obs), from_folder.act(&obs));
    assert_eq!((a.v_m_s, a.w_rad_s), (b.v_m_s, b.w_rad_s));
    let _ = std::fs::remove_dir_all(&out);
}

/// One thread, one seed: the same rollouts, losses and weights, bit for bit; another seed
/// gives another run.
#[test]
fn the_same_seed_gives_the_same_run() {
    let config = PpoConfig {
        envs: 8,
        rollout_steps: 32,
        minibatches: 4,
        epochs: 2,
        ..small(5)
    };
    let run = |config: PpoConfig| train(&options(config, 2 * 8 * 32, None), &mut |_| {}).unwrap();
    let (a, b, c) = (
        run(config.clone()),
        run(config.clone()),
        run(PpoConfig { seed: 6, ..config }),
    );
    assert_eq!(untimed(&a.iterations), untimed(&b.iterations));
    let weights = |o: &huauv::learn::ppo::PpoOutcome| {
        huauv::agents::dsac::nets::InferenceActor::from_actor(&o.learner.actor)
    };
    assert_eq!(weights(&a), weights(&b));
    assert_ne!(weights(&a), weights(&c));
}

#[test]
fn bad_settings_are_refused_by_name() {
    for (text, field) in [
        ("minibatches = 0", "minibatches"),
        ("clip = -0.1", "clip"),
        ("gamma = 1.5", "gamma"),
        (
            "envs = 2\nrollout_steps = 2\nminibatches = 5",
            "minibatches",
        ),
        ("lr = 0.0", "lr"),
        ("narrow_view_fraction = 1.5", "narrow_view_fraction"),
        ("reward_clip = -1.0", "reward_clip"),
        ("clearance_margin_m = -0.5", "clearance_margin_m"),
        ("collision_reward = nan", "collision_reward"),
        ("collision_limit = -0.1", "collision_limit"),
        ("lagrange_lr = nan", "lagrange_lr"),
    ] {
        let err = PpoConfig::from_toml_str(text, "ppo.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("ppo.toml") && err.contains(field),
            "{text}: {err}"
        );
    }
    let err = PpoConfig::from_toml_str("clip_range = 0.2", "ppo.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("clip_range"), "{err}");
}

/// The command line: DSAC-only flags and unknown learners are refused, not ignored.
#[test]
fn the_command_line_refuses_what_ppo_does_not_take() {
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
    let dir = dir.display().to_string();
    let (ok, err) = huauv(&["train", "--algo", "ppo", "--workers", "3", "--out", &dir]);
    assert!(!ok && err.contains("DSAC-only flag"), "{err}");
    let (ok, err) = huauv(&["train", "--algo", "a2c", "--out", &dir]);
    assert!(!ok && err.contains("unknown --algo `a2c`"), "{err}");
    // --env-steps sizes a vector-env run: DSAC takes it with --envs only.
    let (ok, err) = huauv(&["train", "--env-steps", "1000", "--out", &dir]);
    assert!(!ok && err.contains("give --envs N too"), "{err}");
    let (ok, err) = huauv(&["train", "--algo", "ppo", "--envs", "0", "--out", &dir]);
    assert!(!ok && err.contains("envs"), "{err}");
}

/// A run stopped after two rollouts goes on from its checkpoint: the log and the counters
/// continue, and two resumptions of one checkpoint give the same run, bit for bit.
#[test]
fn resume_continues_the_run_from_its_checkpoint() {
    let config = PpoConfig {
        envs: 8,
        rollout_steps: 32,
        minibatches: 4,
        epochs: 2,
        ..small(9)
    };
    let batch = 8 * 32;
    let (first, copy) = (scratch("resume-a"), scratch("resume-b"));
    let started = train(
        &options(config.clone(), 2 * batch, Some(first.clone())),
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(started.progress.iterations, 2);
    // A second start in the same folder is refused: it would mix two runs.
    let err = train(
        &options(config.clone(), 2 * batch, Some(first.clone())),
        &mut |_| {},
    )
    .err()
    .unwrap()
    .to_string();
    assert!(err.contains("already holds a checkpoint"), "{err}");
    copy_dir(&first, &copy);
    let resume = |out: &std::path::Path| {
        let mut o = options(config.clone(), 4 * batch, Some(out.to_path_buf()));
        o.resume = true;
        train(&o, &mut |_| {}).unwrap()
    };
    let (a, b) = (resume(&first), resume(&copy));
    assert_eq!(a.iterations.len(), 2, "two more rollouts");
    assert_eq!(a.iterations[0].iteration, 2);
    assert_eq!(a.progress.iterations, 4);
    assert_eq!(a.progress.env_steps, 4 * batch);
    let weights = |o: &huauv::learn::ppo::PpoOutcome| {
        huauv::agents::dsac::nets::InferenceActor::from_actor(&o.learner.actor)
    };
    assert_eq!(weights(&a), weights(&b));
    assert_ne!(weights(&a), weights(&started));
    let log = std::fs::read_to_string(first.join("iterations.csv")).unwrap();
    let numbers: Vec<&str> = log
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(numbers, ["0", "1", "2", "3"]);

    // A damaged checkpoint is refused, naming the file.
    let critic = copy.join("checkpoint/critic.bpk");
    let mut bytes = std::fs::read(&critic).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0xff;
    std::fs::write(&critic, bytes).unwrap();
    let mut o = options(config.clone(), 6 * batch, Some(copy.clone()));
    o.resume = true;
    let err = train(&o, &mut |_| {}).err().unwrap().to_string();
    assert!(err.contains("critic.bpk"), "{err}");
    for dir in [first, copy] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// A run learns in several scenes at once: the envs split evenly over them, or are refused.
#[test]
fn the_envs_split_over_several_scenes() {
    let scenes = vec![
        Scene::builtin("env1").unwrap(),
        Scene::builtin("env2").unwrap(),
    ];
    let config = PpoConfig {
        envs: 8,
        rollout_steps: 16,
        minibatches: 2,
        epochs: 1,
        ..small(4)
    };
    let mut o = options(config.clone(), 8 * 16, None);
    o.scenes = scenes.clone();
    let outcome = train(&o, &mut |_| {}).unwrap();
    assert_eq!(outcome.progress.env_steps, 8 * 16);
    o.config = PpoConfig { envs: 7, ..config };
    let err = train(&o, &mut |_| {}).err().unwrap().to_string();
    assert!(
        err.contains("7 envs do not split evenly over 2 scenes"),
        "{err}"
    );
}

/// The mirror the symmetry term holds the actor to is the tank's own: a LiDAR scan from the
/// pose reflected in the x axis reads the reflected sectors (to the beams that fall on a
/// sector's edge), and mirroring twice gives the input back.
#[test]
fn the_mirrored_input_is_the_mirrored_tanks() {
    use huauv::agents::dsac::{NetworkInput, SectorScale};
    use huauv::sensors::cpu::CpuLidar;
    use huauv::sensors::{LidarSpec, RayScene, SectorMap, SensorPose};
    let scene = Scene::builtin("env2").unwrap();
    let rays = RayScene::from_scene(&scene);
    let lidar = CpuLidar::new(LidarSpec::hokuyo_ust10lx());
    let map = SectorMap::new(lidar.beam_angles_rad(), scene.task.range_sectors);
    let sectors = |x: f32, y: f32, yaw: f32| {
        let mut ranges = vec![0.0f32; map.n_beams()];
        lidar.scan(&rays, &SensorPose::level(x, y, 1.5, yaw), &mut ranges);
        let mut out = vec![0.0f32; map.n_sectors()];
        map.reduce(&ranges, scene.task.common_max_range_m, &mut out);
        out
    };
    let input = NetworkInput {
        sector_scale: SectorScale::Linear,
        ..NetworkInput::of(&huauv::agents::dsac::DsacConfig {
            target_velocity: true,
            ..Default::default()
        })
    };
    for (x, y, yaw) in [
        (1.0f32, 1.7f32, 0.6f32),
        (-3.1, -0.4, 2.9),
        (2.0, 3.5, -1.2),
    ] {
        let seen = sectors(x, y, yaw);
        let mirrored = sectors(x, -y, -yaw);
        // Vehicle block, three targets of 7 values, then the sectors.
        let mut values = vec![x / 5.0, y / 5.0, yaw.cos(), yaw.sin(), 0.4, 0.3];
        for t in 0..3 {
            let b = 0.7 * t as f32 - 0.9;
            values.extend([
                0.3,
                b.cos(),
                b.sin(),
                0.1 * t as f32,
                (t == 0) as u8 as f32,
                0.2,
                -0.1,
            ]);
        }
        values.extend(&seen);
        let original = values.clone();
        input.mirror(&mut values, 3);
        assert_eq!(values[1], -y / 5.0);
        assert_eq!(values[3], -yaw.sin());
        assert_eq!((values[4], values[5]), (0.4, -0.3));
        assert_eq!((values[6 + 2], values[6 + 6]), (-original[6 + 2], 0.1));
        let flipped = &values[6 + 21..];
        let off: Vec<usize> = (0..flipped.len())
            .filter(|&k| (flipped[k] - mirrored[k]).abs() > 0.02)
            .collect();
        assert!(
            off.len() <= 2,
            "pose ({x}, {y}, {yaw}): sectors {off:?} differ: {flipped:?} against {mirrored:?}"
        );
        input.mirror(&mut values, 3);
        assert_eq!(values, original);
    }
}

/// A run's iterations without their timings: what must match bit for bit.
fn untimed(records: &[IterationRecord]) -> Vec<String> {
    records
        .iter()
        .map(|r| {
            format!(
                "{} {} {} {:?} {} {:?}",
                r.iteration,
                r.env_steps,
                r.episodes,
                r.mean_return.to_bits(),
                r.collisions,
                r.update
            )
        })
        .collect()
}

/// The learner's side driven with collectors, each a block of the envs, their weights and
/// rollouts sent as bytes (as the Ray trainer sends them), makes the one-process run bit for
/// bit: the same iterations and weights. Three collectors over two scenes (one block spans
/// both).
#[test]
fn collectors_in_lock_step_make_the_one_process_run() {
    use huauv::learn::ppo::{ActingWeights, CollectedRollout, PpoCollector, PpoRun};
    let config = PpoConfig {
        envs: 12,
        rollout_steps: 16,
        minibatches: 4,
        epochs: 2,
        episode_steps: 40,
        ..small(11)
    };
    let mut o = options(config.clone(), 3 * 12 * 16, None);
    o.scenes = vec![
        Scene::builtin("env1").unwrap(),
        Scene::builtin("env2").unwrap(),
    ];
    let reference = train(&o, &mut |_| {}).unwrap();
    assert!(reference.iterations.iter().any(|r| r.episodes > 0));
    let mut run = PpoRun::open(&o).unwrap();
    let specs = run.collector_specs(3).unwrap();
    assert_eq!(
        specs
            .iter()
            .map(|s| (s.first_env, s.envs))
            .collect::<Vec<_>>(),
        [(0, 4), (4, 4), (8, 4)]
    );
    let mut collectors: Vec<PpoCollector> = specs
        .iter()
        .map(|s| PpoCollector::new(s).unwrap())
        .collect();
    let mut records = Vec::new();
    while !run.done() {
        let weights = ActingWeights::from_bytes(&run.acting_weights().unwrap().to_bytes()).unwrap();
        let nets = weights.nets().unwrap();
        // Delivered in any order: the learner takes them in env order.
        let parts = collectors
            .iter_mut()
            .rev()
            .map(|c| {
                let bytes = c.collect(&nets, weights.iteration).unwrap().to_bytes();
                CollectedRollout::from_bytes(&bytes).unwrap()
            })
            .collect();
        records.push(run.iterate(parts).unwrap());
    }
    assert_eq!(untimed(&records), untimed(&reference.iterations));
    let weights = |o: &huauv::learn::ppo::PpoOutcome| {
        huauv::agents::dsac::nets::InferenceActor::from_actor(&o.learner.actor)
    };
    assert_eq!(weights(&run.into_outcome(records)), weights(&reference));
    // Envs that do not split evenly over the collectors are refused, naming the setting.
    let run = PpoRun::open(&o).unwrap();
    let err = run.collector_specs(5).err().unwrap().to_string();
    assert!(
        err.contains("collectors") && err.contains("12 envs"),
        "{err}"
    );
}

/// Rollouts taken one by one (async mode) make a batch once they hold the run's envs' worth;
/// those that acted with older weights are counted stale, those after the last iteration
/// dropped, and a rollout of another shape, or a batch that misses envs, is refused.
#[test]
fn rollouts_taken_as_they_come_make_batches_and_stale_ones_are_counted() {
    use huauv::learn::ppo::{CollectedRollout, PpoCollector, PpoRun};
    let config = PpoConfig {
        envs: 8,
        rollout_steps: 16,
        minibatches: 2,
        epochs: 1,
        ..small(12)
    };
    let o = options(config.clone(), 2 * 8 * 16, None);
    let mut run = PpoRun::open(&o).unwrap();
    let specs = run.collector_specs(2).unwrap();
    let (mut a, mut b) = (
        PpoCollector::new(&specs[0]).unwrap(),
        PpoCollector::new(&specs[1]).unwrap(),
    );
    let first = run.acting_nets();
    // Collector a delivers twice before b once: its two rollouts make the first batch.
    assert!(run.take(a.collect(&first, 0).unwrap()).unwrap().is_none());
    let record = run.take(a.collect(&first, 0).unwrap()).unwrap().unwrap();
    assert_eq!((record.iteration, run.stale_rollouts()), (0, 0));
    // b's rollout acted with iteration 0's weights, learnt from in iteration 1: stale.
    assert!(run.take(b.collect(&first, 0).unwrap()).unwrap().is_none());
    let newer = run.acting_nets();
    let record = run.take(a.collect(&newer, 1).unwrap()).unwrap().unwrap();
    assert_eq!((record.iteration, run.stale_rollouts()), (1, 1));
    assert!(run.done());
    assert!(run.take(b.collect(&newer, 1).unwrap()).unwrap().is_none());
    assert_eq!(run.dropped_rollouts(), 1);

    // In lock-step, every env once.
    let mut run = PpoRun::open(&o).unwrap();
    let nets = run.acting_nets();
    let err = run
        .iterate(vec![a.collect(&nets, 0).unwrap()])
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("cover 4 envs, the run has 8"), "{err}");
    // Truncated bytes are refused, not read.
    let bytes = b.collect(&nets, 0).unwrap().to_bytes();
    let err = CollectedRollout::from_bytes(&bytes[..bytes.len() - 3])
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("a PPO rollout") && err.contains("end early"),
        "{err}"
    );
}

/// With `overlap_update`, rollout i + 1 is collected while the update learns from rollout i,
/// acting with the weights rollout i acted with: the run is the one a learner makes that
/// collects each rollout one update late, bit for bit, and runs alike from one seed.
#[test]
fn the_overlapped_update_acts_one_update_behind() {
    use huauv::learn::ppo::{PpoCollector, PpoRun};
    let config = PpoConfig {
        envs: 8,
        rollout_steps: 16,
        minibatches: 2,
        epochs: 2,
        overlap_update: true,
        ..small(13)
    };
    let o = options(config.clone(), 3 * 8 * 16, None);
    let overlapped = train(&o, &mut |_| {}).unwrap();
    let again = train(&o, &mut |_| {}).unwrap();
    assert_eq!(untimed(&overlapped.iterations), untimed(&again.iterations));

    // By hand: rollout 0 and 1 with the first weights, rollout 2 with those after update 0.
    let mut run = PpoRun::open(&o).unwrap();
    let mut collector = PpoCollector::new(&run.collector_specs(1).unwrap()[0]).unwrap();
    let mut by_hand = Vec::new();
    let mut acting = (run.acting_nets(), 0);
    let mut part = collector.collect(&acting.0, acting.1).unwrap();
    for _ in 0..3 {
        let next = (!run.done()).then(|| collector.collect(&acting.0, acting.1).unwrap());
        by_hand.push(run.iterate(vec![part]).unwrap());
        acting = (run.acting_nets(), run.progress().iterations);
        part = match next {
            Some(p) => p,
            None => break,
        };
    }
    assert_eq!(untimed(&overlapped.iterations), untimed(&by_hand));
    assert_eq!(
        run.stale_rollouts(),
        2,
        "rollouts 1 and 2 acted one update late"
    );

    // Not the same run as the one whose rollouts act with the newest weights.
    let fresh = train(
        &options(
            PpoConfig {
                overlap_update: false,
                ..config
            },
            3 * 8 * 16,
            None,
        ),
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(
        untimed(&fresh.iterations[..1]),
        untimed(&overlapped.iterations[..1])
    );
    assert_ne!(untimed(&fresh.iterations), untimed(&overlapped.iterations));
}

/// PPO-Lagrangian: the multiplier follows dual ascent on the share of episodes that collide
/// (the untrained policy drives into the walls, so it rises), the cost critic learns, and a
/// resumed run carries both on from its checkpoint (the chain below runs through the resume).
#[test]
fn the_collision_limit_raises_its_multiplier_while_episodes_collide() {
    let config = PpoConfig {
        envs: 8,
        rollout_steps: 64,
        episode_steps: 64,
        minibatches: 2,
        epochs: 2,
        collision_limit: Some(0.1),
        lagrange_lr: 0.5,
        lagrange_init: 0.25,
        ..small(14)
    };
    let batch = 8 * 64;
    let first = scratch("lagrange");
    let started = train(
        &options(config.clone(), 2 * batch, Some(first.clone())),
        &mut |_| {},
    )
    .unwrap();
    let mut o = options(config.clone(), 4 * batch, Some(first.clone()));
    o.resume = true;
    let resumed = train(&o, &mut |_| {}).unwrap();
    let records: Vec<&IterationRecord> = started
        .iterations
        .iter()
        .chain(&resumed.iterations)
        .collect();
    let mut multiplier = 0.25f32;
    for r in &records {
        assert!(r.episodes > 0, "64-step episodes end in every rollout");
        let share = r.collisions as f32 / r.episodes as f32;
        multiplier = (multiplier + 0.5 * (share - 0.1)).max(0.0);
        assert_eq!(
            r.collision_multiplier, multiplier,
            "iteration {}",
            r.iteration
        );
        assert!(r.update.cost_value_loss.is_finite());
    }
    assert!(records[0].collisions > 0 && records[0].collision_multiplier > 0.25);
    assert!(records.iter().any(|r| r.update.cost_value_loss > 0.0));
    let log = std::fs::read_to_string(first.join("iterations.csv")).unwrap();
    assert!(
        log.lines()
            .next()
            .unwrap()
            .ends_with(",cost_value_loss,collision_multiplier,near_misses")
    );
    assert!(first.join("checkpoint/cost_critic.bpk").exists());
    // A run without the limit has no cost critic and a multiplier of 0.
    let plain = train(
        &options(
            PpoConfig {
                collision_limit: None,
                ..config
            },
            batch,
            None,
        ),
        &mut |_| {},
    )
    .unwrap();
    assert!(plain.learner.cost_critic.is_none());
    assert_eq!(plain.iterations[0].collision_multiplier, 0.0);
    assert_eq!(plain.iterations[0].update.cost_value_loss, 0.0);
    let _ = std::fs::remove_dir_all(first);
}

/// `near_miss_m` in PPO's config reaches the envs: straight at the walls, the untrained policy's
/// episodes end on the margin before any contact, counted as near misses (not collisions) in
/// the records and in `iterations.csv`'s last column.
#[test]
fn near_misses_end_training_episodes_and_are_counted() {
    let config = PpoConfig {
        envs: 8,
        rollout_steps: 64,
        episode_steps: 200,
        near_miss_m: 1.0,
        ..small(15)
    };
    let dir = scratch("near_miss");
    let run = train(
        &options(config.clone(), 4 * 8 * 64, Some(dir.clone())),
        &mut |_| {},
    )
    .unwrap();
    let near: u64 = run.iterations.iter().map(|r| r.near_misses).sum();
    let collisions: u64 = run.iterations.iter().map(|r| r.collisions).sum();
    assert!(near > 0, "a 1 m margin ends episodes");
    assert_eq!(collisions, 0, "each ends on the margin before it touches");
    let log = std::fs::read_to_string(dir.join("iterations.csv")).unwrap();
    let last: u64 = log
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap().parse::<u64>().unwrap())
        .sum();
    assert_eq!(last, near);
    // A near miss that does not end the episode is charged on entering the margin and
    // counted the same way, and the episodes then go on to the contact.
    let going_on = train(
        &options(
            PpoConfig {
                near_miss_ends: false,
                ..config.clone()
            },
            4 * 8 * 64,
            None,
        ),
        &mut |_| {},
    )
    .unwrap();
    let near: u64 = going_on.iterations.iter().map(|r| r.near_misses).sum();
    let collisions: u64 = going_on.iterations.iter().map(|r| r.collisions).sum();
    assert!(
        near > 0 && collisions > 0,
        "{near} near misses, {collisions} collisions"
    );
    let bad = PpoConfig {
        near_miss_m: -1.0,
        ..config
    };
    let e = bad.validate("p.toml").unwrap_err().to_string();
    assert!(e.contains("near_miss_m"), "{e}");
}

/// A short run's mean returns, bit for bit, with a training-only setting given in PPO's
/// config (`with_config`) and the same given in Env 1's task table (`with_scene`), and without
/// it: `(plain, by_config, by_scene)`. Also the small config the bad values are tried on.
fn runs_by_config_and_by_scene(
    with_config: impl Fn(&mut PpoConfig),
    with_scene: impl Fn(&mut Scene),
) -> (Vec<u64>, Vec<u64>, Vec<u64>, PpoConfig) {
    let config = PpoConfig {
        envs: 8,
        rollout_steps: 64,
        episode_steps: 200,
        ..small(16)
    };
    let steps = 2 * 8 * 64;
    let returns = |options: &PpoOptions| -> Vec<u64> {
        let run = train(options, &mut |_| {}).unwrap();
        run.iterations
            .iter()
            .map(|r| r.mean_return.to_bits())
            .collect()
    };
    let plain = returns(&options(config.clone(), steps, None));
    let mut set = config.clone();
    with_config(&mut set);
    let by_config = returns(&options(set, steps, None));
    let mut scene = Scene::builtin("env1").unwrap();
    with_scene(&mut scene);
    let by_scene = returns(&PpoOptions {
        scenes: vec![scene],
        ..options(config.clone(), steps, None)
    });
    (plain, by_config, by_scene, config)
}

/// `clearance_potential_per_m` in PPO's config reaches the envs as the scene's task field
/// does: the same run bit for bit either way, unlike the run without it; 0 keeps the scene's;
/// bad values are refused by name.
#[test]
fn the_clearance_potential_reaches_the_envs_from_the_config_or_the_scene() {
    let (plain, by_config, by_scene, config) = runs_by_config_and_by_scene(
        |c| {
            c.clearance_potential_per_m = 20.0;
            c.clearance_potential_margin_m = 1.5;
        },
        |s| {
            s.task.clearance_potential_per_m = 20.0;
            s.task.clearance_potential_margin_m = 1.5;
        },
    );
    assert_eq!(by_config, by_scene);
    assert_ne!(
        by_config, plain,
        "the untrained policy meets the walls' margin"
    );
    for (field, bad) in [
        (
            "clearance_potential_per_m",
            PpoConfig {
                clearance_potential_per_m: f32::INFINITY,
                ..config.clone()
            },
        ),
        (
            "clearance_potential_margin_m",
            PpoConfig {
                clearance_potential_margin_m: -0.5,
                ..config.clone()
            },
        ),
    ] {
        let e = bad.validate("p.toml").unwrap_err().to_string();
        assert!(e.contains(field), "{e}");
    }
}

/// `start_near_obstacles_fraction` in PPO's config reaches the envs as the scene's task field
/// does: the same run bit for bit either way, unlike the run without it; bad values are refused
/// by name.
#[test]
fn starts_near_the_obstacles_reach_the_envs_from_the_config_or_the_scene() {
    let (plain, by_config, by_scene, config) = runs_by_config_and_by_scene(
        |c| {
            c.start_near_obstacles_fraction = 1.0;
            c.start_near_obstacles_min_m = 0.05;
            c.start_near_obstacles_max_m = 0.3;
        },
        |s| {
            s.task.start_near_obstacles_fraction = 1.0;
            s.task.start_near_obstacles_min_m = 0.05;
            s.task.start_near_obstacles_max_m = 0.3;
        },
    );
    assert_eq!(by_config, by_scene);
    assert_ne!(by_config, plain, "every episode starts by a wall");
    for (field, bad) in [
        (
            "start_near_obstacles_fraction",
            PpoConfig {
                start_near_obstacles_fraction: -0.1,
                ..config.clone()
            },
        ),
        (
            "start_near_obstacles_max_m",
            PpoConfig {
                start_near_obstacles_max_m: f32::NAN,
                ..config.clone()
            },
        ),
    ] {
        let e = bad.validate("p.toml").unwrap_err().to_string();
        assert!(e.contains(field), "{e}");
    }
}

/// The collision penalty's ramp (`collision_reward_final`): a ramp already over at the start
/// trains as the final penalty set in the env does, bit for bit (the learner adds the
/// difference on the very steps the env charged the collision); one still under way gives a
/// run unlike either end's; the arithmetic along it is the straight line; bad ramps are
/// refused by name.
#[test]
fn the_collision_penalty_ramps_from_mild_to_harsh() {
    let config = PpoConfig {
        envs: 8,
        rollout_steps: 64,
        episode_steps: 200,
        // No shaping: the collision step's reward is the penalty alone, so adding the ramp's
        // difference in the learner is exact.
        approach_reward_per_m: 0.0,
        collision_reward: Some(-300.0),
        ..small(17)
    };
    let steps = 4 * 8 * 64;
    let run = |config: PpoConfig| train(&options(config, steps, None), &mut |_| {}).unwrap();
    let weights = |o: &huauv::learn::ppo::PpoOutcome| {
        huauv::agents::dsac::nets::InferenceActor::from_actor(&o.learner.actor)
    };
    let updates = |o: &huauv::learn::ppo::PpoOutcome| {
        o.iterations
            .iter()
            .map(|r| format!("{:?}", r.update))
            .collect::<Vec<_>>()
    };
    let mild = run(config.clone());
    let harsh = run(PpoConfig {
        collision_reward: Some(-1000.0),
        ..config.clone()
    });
    let ramped_at_once = run(PpoConfig {
        collision_reward_final: Some(-1000.0),
        collision_ramp_env_steps: [0, 0],
        ..config.clone()
    });
    let collisions: u64 = mild.iterations.iter().map(|r| r.collisions).sum();
    assert!(collisions > 0, "the untrained policy collides");
    assert_eq!(updates(&ramped_at_once), updates(&harsh));
    assert_eq!(weights(&ramped_at_once), weights(&harsh));
    assert_ne!(weights(&mild), weights(&harsh));
    let under_way = run(PpoConfig {
        collision_reward_final: Some(-1000.0),
        collision_ramp_env_steps: [0, 2 * steps],
        ..config.clone()
    });
    assert_ne!(weights(&under_way), weights(&mild));
    assert_ne!(weights(&under_way), weights(&harsh));

    let ramp = PpoConfig {
        collision_reward_final: Some(-1000.0),
        collision_ramp_env_steps: [1000, 3000],
        ..config.clone()
    };
    for (env_steps, extra) in [
        (0, 0.0),
        (1000, 0.0),
        (1500, -175.0),
        (2000, -350.0),
        (3000, -700.0),
        (9000, -700.0),
    ] {
        assert_eq!(
            ramp.collision_ramp_extra(env_steps),
            extra,
            "at {env_steps} env steps"
        );
    }
    assert_eq!(config.collision_ramp_extra(5000), 0.0, "no ramp, no extra");
    for (bad, field) in [
        (
            PpoConfig {
                collision_reward: None,
                ..ramp.clone()
            },
            "collision_reward_final",
        ),
        (
            PpoConfig {
                collision_ramp_env_steps: [3000, 1000],
                ..ramp.clone()
            },
            "collision_ramp_env_steps",
        ),
        (
            PpoConfig {
                near_miss_ends: false,
                ..ramp.clone()
            },
            "collision_reward_final",
        ),
        (
            PpoConfig {
                collision_reward_final: Some(f32::NAN),
                ..ramp.clone()
            },
            "collision_reward_final",
        ),
    ] {
        let e = bad.validate("p.toml").unwrap_err().to_string();
        assert!(e.contains(field), "{e}");
    }
}

/// `observation_frames = 2`: each row of a rollout is the step's input over the same env's
/// input of the step before (an episode's first step over itself); the actor takes twice
/// the inputs, and the policy its run writes, loaded as `ppo:`, acts on the two steps too:
/// the same observation after another one gives another action, and a new episode forgets
/// the last. Bad counts are refused by name, and DSAC refuses stacked frames.
#[test]
fn stacked_frames_reach_the_networks_and_the_policy_acts_on_them() {
    use huauv::learn::ppo::{PpoCollector, PpoRun};
    let config = PpoConfig {
        envs: 4,
        rollout_steps: 48,
        episode_steps: 20,
        minibatches: 4,
        epochs: 1,
        observation_frames: 2,
        ..small(21)
    };
    let single = PpoRun::open(&options(
        PpoConfig {
            observation_frames: 1,
            ..config.clone()
        },
        4 * 48,
        None,
    ))
    .unwrap();
    let frame_len = PpoCollector::new(&single.collector_specs(1).unwrap()[0])
        .unwrap()
        .input_len();
    let run = PpoRun::open(&options(config.clone(), 4 * 48, None)).unwrap();
    let mut collector = PpoCollector::new(&run.collector_specs(1).unwrap()[0]).unwrap();
    let d = collector.input_len();
    assert_eq!(d, 2 * frame_len);
    let nets = run.acting_weights().unwrap().nets().unwrap();
    let rollout = collector.collect(&nets, 0).unwrap().rollout;
    let (envs, half) = (4, frame_len);
    let row = |t: usize, i: usize| &rollout.inputs[(t * envs + i) * d..(t * envs + i + 1) * d];
    let (mut starts, mut moved) = (0, 0);
    for t in 0..48 {
        for i in 0..envs {
            let now = row(t, i);
            if t == 0 || rollout.ended[(t - 1) * envs + i] {
                starts += 1;
                assert_eq!(
                    now[..half],
                    now[half..],
                    "step {t} env {i} starts an episode"
                );
            } else {
                assert_eq!(now[half..], row(t - 1, i)[..half], "step {t} env {i}");
                moved += (now[..half] != now[half..]) as usize;
            }
        }
    }
    assert!(starts > envs, "episodes of 20 steps end within 48");
    assert!(moved > 0, "the two frames differ once the vehicle moves");

    let dir = scratch("frames");
    train(
        &options(config.clone(), 2 * 4 * 48, Some(dir.clone())),
        &mut |_| {},
    )
    .unwrap();
    let scene = Scene::builtin("env1").unwrap();
    let vehicle = VehicleParams::builtin();
    let mut env = MonitoringEnv::new(scene.clone(), Domain::Air, vehicle.clone());
    let first = env.reset(3);
    let mut policy = policy_by_name(&format!("ppo:{}", dir.display()), &scene.task).unwrap();
    policy.prepare(&scene, &vehicle).unwrap();
    policy.reset(3);
    let a = policy.act(&first);
    let second = env.step(a).unwrap().observation;
    let after_first = policy.act(&second);
    policy.reset(3);
    let alone = policy.act(&second);
    assert_ne!(after_first, alone, "the step before is in the input");
    policy.reset(3);
    assert_eq!(policy.act(&second), alone, "a new episode forgets the last");
    // The evaluation's runner drives it (prepare's input check counts both frames).
    let summary = huauv::eval::run_episode(&mut env, policy.as_mut(), 4, Some(200)).unwrap();
    assert!((1..=200).contains(&summary.steps), "{summary:?}");

    for frames in [0, 9] {
        let e = PpoConfig {
            observation_frames: frames,
            ..config.clone()
        }
        .validate("p.toml")
        .unwrap_err()
        .to_string();
        assert!(e.contains("observation_frames"), "{e}");
    }
    let dsac = huauv::agents::dsac::DsacConfig {
        observation_frames: 2,
        ..Default::default()
    };
    let e = dsac.validate("d.toml").unwrap_err().to_string();
    assert!(e.contains("observation_frames"), "{e}");
}

/// `range_memory_s`: in envs shown only the sonar's sectors, the sectors it leaves empty are
/// filled from the returns the episode saw before (and only those: an episode's first input has
/// them empty); the policy file keeps the memory, so the loaded policy acts on what it saw.
#[test]
fn a_range_memory_fills_what_the_sonar_leaves_and_the_policy_keeps_it() {
    use huauv::learn::ppo::{PpoCollector, PpoRun};
    let config = PpoConfig {
        envs: 4,
        rollout_steps: 60,
        episode_steps: 40,
        minibatches: 4,
        epochs: 1,
        narrow_view_fraction: 1.0,
        range_memory_s: 20.0,
        ..small(23)
    };
    let rollout_of = |config: PpoConfig| {
        let run = PpoRun::open(&options(config, 4 * 60, None)).unwrap();
        let mut collector = PpoCollector::new(&run.collector_specs(1).unwrap()[0]).unwrap();
        let nets = run.acting_weights().unwrap().nets().unwrap();
        (
            collector.input_len(),
            collector.collect(&nets, 0).unwrap().rollout,
        )
    };
    let (d, plain) = rollout_of(PpoConfig {
        range_memory_s: 0.0,
        ..config.clone()
    });
    let (d_memory, remembered) = rollout_of(config.clone());
    assert_eq!(d, d_memory, "the memory fills sectors, it adds no input");
    let sectors = d - 24..d;
    let rows = |r: &huauv::learn::ppo::Rollout| {
        r.inputs
            .chunks_exact(d)
            .map(|row| row.to_vec())
            .collect::<Vec<_>>()
    };
    let (plain_rows, memory_rows) = (rows(&plain), rows(&remembered));
    // The sectors the sonar never fills read 1.0 in every row without the memory.
    let unseen: Vec<usize> = sectors
        .clone()
        .filter(|&k| plain_rows.iter().all(|row| row[k] == 1.0))
        .collect();
    assert!(
        unseen.len() >= 12,
        "the sonar fills at most half the sectors: {unseen:?}"
    );
    let (mut filled, mut starts) = (0, 0);
    for (t, row) in memory_rows.iter().enumerate() {
        let (step, env) = (t / 4, t % 4);
        let fresh = step == 0 || remembered.ended[(step - 1) * 4 + env];
        let from_memory = unseen.iter().filter(|&&k| row[k] < 1.0).count();
        if fresh {
            starts += 1;
            assert_eq!(from_memory, 0, "step {step} env {env} starts an episode");
        }
        filled += (from_memory > 0) as usize;
    }
    // The untrained policy turns little, so few returns fall beside it; without the memory none
    // would (the sectors in `unseen` read 1.0 in every row).
    assert!(
        starts > 4 && filled > 0,
        "{starts} starts, {filled} rows filled from memory"
    );

    let dir = scratch("memory");
    train(
        &options(config.clone(), 2 * 4 * 60, Some(dir.clone())),
        &mut |_| {},
    )
    .unwrap();
    // Under water, on the sonar: turn on the spot, showing the policy each view, then ask it
    // to act on the last view with its memory and, after a reset, without.
    let scene = Scene::builtin("env1").unwrap();
    let vehicle = VehicleParams::builtin();
    let mut env = MonitoringEnv::new(scene.clone(), Domain::Water, vehicle.clone());
    let mut policy = policy_by_name(&format!("ppo:{}", dir.display()), &scene.task).unwrap();
    policy.prepare(&scene, &vehicle).unwrap();
    policy.reset(5);
    let mut observation = env.reset(5);
    let turn = huauv::task::Action {
        v_m_s: 0.0,
        w_rad_s: scene.task.w_max_rad_s,
        climb_m_s: 0.0,
    };
    for _ in 0..40 {
        policy.act(&observation);
        observation = env.step(turn).unwrap().observation;
    }
    let remembering = policy.act(&observation);
    policy.reset(5);
    let forgetting = policy.act(&observation);
    assert_ne!(
        remembering, forgetting,
        "the returns seen before the turn are in the input"
    );
    let e = PpoConfig {
        range_memory_s: -1.0,
        ..config
    }
    .validate("p.toml")
    .unwrap_err()
    .to_string();
    assert!(e.contains("range_memory_s"), "{e}");
}
