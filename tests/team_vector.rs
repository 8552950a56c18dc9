//! Teams in the shared-tank vector env (`task.vehicles` > 1): rows `m k..m (k + 1)` are team
//! k's vehicles, each team plays what a stand-alone `TeamEnv` of its seed plays, bit for bit,
//! whatever the thread count and autoreset mode; a vehicle whose episode ended while its team
//! goes on has an inactive row until the team resets.

use huauv::physics::VehicleParams;
use huauv::rng::episode_seed;
use huauv::scene::{Domain, Scene};
use huauv::task::Action;
use huauv::team::TeamEnv;
use huauv::vector::{AutoReset, StepBuffers, VectorEnv};

fn scene(vehicles: u32) -> Scene {
    let mut s = Scene::builtin("env2").unwrap();
    s.task.vehicles = vehicles;
    // Long enough for vehicles to reach the walls, the risers and each other.
    s.task.horizon_steps = 120;
    s
}

/// Mostly full ahead, so that vehicles collide (and some teams go on without them).
fn unit_actions(k: usize, rows: usize) -> Vec<f32> {
    (0..2 * rows)
        .map(|j| {
            if j % 2 == 0 && (k + j) % 5 != 0 {
                1.0
            } else {
                ((k * 7 + j * 13) % 17) as f32 / 8.0 - 1.0
            }
        })
        .collect()
}

fn compare(m: u32, teams: usize, mode: AutoReset, threads: usize, domain: Domain) {
    let m_us = m as usize;
    let rows = m_us * teams;
    let scene = scene(m);
    let vehicle = VehicleParams::builtin();
    let mut venv = VectorEnv::new(&scene, domain, &vehicle, rows, mode, threads).unwrap();
    assert_eq!(venv.vehicles_per_team(), m_us);
    let mut buf = StepBuffers::for_env(&venv);
    // Every row has its own seed; a team plays its first row's.
    let seeds: Vec<Option<u64>> = (0..rows as u64).map(|i| Some(300 + i)).collect();
    venv.reset(&seeds, buf.rows()).unwrap();
    let o = venv.observation_len();
    let mut alone: Vec<TeamEnv> = (0..teams)
        .map(|_| TeamEnv::new(scene.clone(), domain, vehicle.clone()).unwrap())
        .collect();
    let mut episode = vec![0u64; teams];
    let mut pending_reset = vec![false; teams];
    for (u, team) in alone.iter_mut().enumerate() {
        let obs = team.reset(episode_seed(300 + (u * m_us) as u64, 0));
        for (k, ob) in obs.iter().enumerate() {
            let i = u * m_us + k;
            assert_eq!(ob.values, buf.observations[i * o..(i + 1) * o], "row {i}");
            assert!(!buf.info.active[i]);
        }
    }
    let (mut team_ends, mut inactive_rows, mut collisions) = (0, 0, 0);
    for step in 0..300 {
        let actions = unit_actions(step, rows);
        venv.step(&actions, buf.rows()).unwrap();
        for (u, team) in alone.iter_mut().enumerate() {
            let first = u * m_us;
            let row = |i: usize| &buf.observations[i * o..(i + 1) * o];
            if pending_reset[u] {
                episode[u] += 1;
                let obs = team.reset(episode_seed(300 + first as u64, episode[u]));
                for (k, ob) in obs.iter().enumerate() {
                    assert_eq!(ob.values, row(first + k), "team {u} step {step}: reset");
                    assert!(!buf.info.active[first + k]);
                }
                pending_reset[u] = false;
                continue;
            }
            let team_actions: Vec<Action> = (0..m_us)
                .map(|k| {
                    let i = first + k;
                    Action::from_unit_for(&actions[2 * i..2 * i + 2], &scene.task).unwrap()
                })
                .collect();
            let result = team.step(&team_actions).unwrap();
            for (k, r) in result.results.iter().enumerate() {
                let i = first + k;
                let Some(r) = r else {
                    inactive_rows += 1;
                    assert!(!buf.info.active[i], "team {u} row {i} step {step}");
                    assert_eq!(buf.rewards[i], 0.0);
                    assert!(!buf.terminated[i] && !buf.truncated[i] && !buf.episode_done[i]);
                    continue;
                };
                assert!(buf.info.active[i], "team {u} row {i} step {step}");
                assert_eq!(
                    r.reward.to_bits(),
                    buf.rewards[i].to_bits(),
                    "row {i} step {step}"
                );
                assert_eq!(
                    (r.terminated, r.truncated),
                    (buf.terminated[i], buf.truncated[i])
                );
                assert_eq!(r.terminated || r.truncated, buf.episode_done[i]);
                collisions += r.info.collided as usize;
                let ended = r.terminated || r.truncated;
                let seen = if ended && mode == AutoReset::SameStep {
                    &buf.final_observations[i * o..(i + 1) * o]
                } else {
                    row(i)
                };
                if !(result.done && mode == AutoReset::SameStep) || ended {
                    assert_eq!(r.observation.values, seen, "row {i} step {step}");
                }
                let sigma = &buf.info.sigma[i * 3..i * 3 + 3];
                if !(result.done && mode == AutoReset::SameStep) {
                    // The team's shared uncertainty.
                    assert_eq!(sigma, team.member(k).unwrap().targets().unwrap().sigma);
                }
            }
            if result.done {
                team_ends += 1;
                match mode {
                    AutoReset::NextStep => pending_reset[u] = true,
                    AutoReset::SameStep => {
                        episode[u] += 1;
                        let obs = team.reset(episode_seed(300 + first as u64, episode[u]));
                        for (k, ob) in obs.iter().enumerate() {
                            assert_eq!(ob.values, row(first + k), "team {u}: same-step reset");
                        }
                    }
                }
            }
        }
    }
    assert!(
        team_ends >= teams,
        "every team ended an episode ({team_ends})"
    );
    assert!(collisions >= 3, "vehicles collided ({collisions})");
    assert!(
        inactive_rows >= 1,
        "some vehicle's episode ended while its team's went on ({inactive_rows})"
    );
}

#[test]
fn teams_in_the_vector_env_are_stand_alone_teams_bit_for_bit() {
    for domain in [Domain::Air, Domain::Water] {
        for mode in [AutoReset::NextStep, AutoReset::SameStep] {
            for threads in [1, 2, 3] {
                compare(3, 5, mode, threads, domain);
            }
        }
    }
    compare(2, 7, AutoReset::SameStep, 2, Domain::Air);
}

#[test]
fn a_vector_env_of_teams_needs_whole_teams_and_keeps_them_apart() {
    let err = VectorEnv::new(
        &scene(3),
        Domain::Air,
        &VehicleParams::builtin(),
        7,
        AutoReset::SameStep,
        1,
    )
    .err()
    .expect("7 rows are not teams of 3");
    assert!(err.to_string().contains("task.vehicles"), "{err}");
    // 16 teams of two in one tank on one thread: each team's vehicles touch each other only,
    // so the rows are each team's alone (a team of its tank's own).
    compare(2, 16, AutoReset::NextStep, 1, Domain::Air);
}

/// With `task.observe_teammates`, each vehicle's observation ends with one block per other
/// vehicle, nearest first: present, range, and its bearing from the heading, as the world has
/// them; a vehicle out of its episode reads 0. The blocks stay within the bounds, and the
/// mirror flips only their bearings' sines among them.
#[test]
fn each_vehicle_can_observe_its_teammates() {
    use huauv::agents::dsac::NetworkInput;
    use huauv::task::Observation;
    let mut scene = scene(3);
    scene.task.observe_teammates = true;
    scene.task.horizon_steps = 300;
    let mut team = TeamEnv::new(scene.clone(), Domain::Air, VehicleParams::builtin()).unwrap();
    let plain = Observation::len_for_task(3, &Scene::builtin("env2").unwrap().task);
    assert_eq!(
        team.observation_len(),
        plain + 2 * Observation::TEAMMATE_LEN
    );
    let (low, high) = team.member(0).unwrap().observation_bounds();
    let mut observations = team.reset(21);
    let common_max = scene.task.common_max_range_m;
    let (mut checked, mut absent) = (0, 0);
    for step in 0..300 {
        let running: Vec<usize> = (0..3).filter(|&k| team.is_running(k)).collect();
        for &k in &running {
            let obs = &observations[k];
            assert_eq!(obs.values.len(), team.observation_len());
            for (j, v) in obs.values.iter().enumerate() {
                assert!(
                    *v >= low[j] && *v <= high[j],
                    "value {j} = {v} outside its bounds"
                );
            }
            let me = team.member(k).unwrap().world().unwrap().body_state();
            let yaw = obs.values[3].atan2(obs.values[2]);
            let mut expected: Vec<(f32, f32)> = running
                .iter()
                .filter(|&&j| j != k)
                .map(|&j| {
                    let p = team
                        .member(j)
                        .unwrap()
                        .world()
                        .unwrap()
                        .body_state()
                        .position;
                    let (dx, dy) = (p.x - me.position.x, p.y - me.position.y);
                    (dx.hypot(dy), dy.atan2(dx) - yaw)
                })
                .collect();
            expected.sort_by(|a, b| a.0.total_cmp(&b.0));
            let blocks = obs.teammates();
            assert_eq!(blocks.len(), 2 * Observation::TEAMMATE_LEN);
            for (s, block) in blocks.chunks(Observation::TEAMMATE_LEN).enumerate() {
                match expected.get(s) {
                    Some(&(range_m, bearing)) => {
                        assert_eq!(block[0], 1.0);
                        assert!(
                            (block[1] - range_m / common_max).abs() < 1e-5,
                            "step {step}"
                        );
                        assert!(
                            (block[2] - bearing.cos()).abs() < 1e-4,
                            "{block:?} {bearing}"
                        );
                        assert!(
                            (block[3] - bearing.sin()).abs() < 1e-4,
                            "{block:?} {bearing}"
                        );
                        checked += 1;
                    }
                    None => {
                        assert_eq!(block, [0.0; 4]);
                        absent += 1;
                    }
                }
            }
            let input = NetworkInput::default().for_task(&scene.task);
            let mut values = input.input(obs);
            let before = values.clone();
            input.mirror(&mut values, 3);
            let tail = values.len() - 2 * Observation::TEAMMATE_LEN;
            for j in tail..values.len() {
                let flips = (j - tail) % Observation::TEAMMATE_LEN == 3;
                assert_eq!(values[j], if flips { -before[j] } else { before[j] });
            }
            input.mirror(&mut values, 3);
            assert_eq!(values, before);
        }
        // Full ahead into the walls and risers, turning a little, so vehicles drop out.
        let actions: Vec<Action> = (0..3)
            .map(|k| Action {
                v_m_s: 0.5,
                w_rad_s: 0.05 * k as f32,
                climb_m_s: 0.0,
            })
            .collect();
        let result = team.step(&actions).unwrap();
        if result.done {
            break;
        }
        for (k, r) in result.results.into_iter().enumerate() {
            if let Some(r) = r {
                observations[k] = r.observation;
            }
        }
    }
    assert!(checked > 100, "teammates seen ({checked})");
    assert!(
        absent > 0,
        "a vehicle's episode ended while its team's went on"
    );
}

/// PPO learns as a team with shared parameters: one network acts for every vehicle of the
/// vector env's teams, on observations that hold the teammates' blocks; the same seed gives
/// the same run.
#[test]
fn ppo_trains_a_team_with_shared_parameters() {
    use huauv::learn::ppo::{PpoConfig, PpoOptions, train};
    let mut scene = Scene::builtin("env1").unwrap();
    scene.task.observe_teammates = true;
    let config = PpoConfig {
        envs: 12,
        vehicles: 3,
        rollout_steps: 32,
        minibatches: 4,
        epochs: 2,
        episode_steps: 48,
        hidden: 16,
        threads: 1,
        seed: 3,
        ..PpoConfig::default()
    };
    let options = |config: PpoConfig| PpoOptions {
        scenes: vec![scene.clone()],
        domain: Domain::Air,
        vehicle: VehicleParams::builtin(),
        config,
        env_steps: 3 * 12 * 32,
        out: None,
        resume: false,
        checkpoint_every: 0,
        snapshot_every: 0,
    };
    let weights = |config: PpoConfig| {
        let outcome = train(&options(config), &mut |_| {}).unwrap();
        assert!(outcome.iterations.iter().map(|r| r.episodes).sum::<u64>() > 0);
        huauv::agents::dsac::nets::InferenceActor::from_actor(&outcome.learner.actor)
    };
    let a = weights(config.clone());
    assert_eq!(a, weights(config.clone()));
    assert_ne!(
        a,
        weights(PpoConfig {
            seed: 4,
            ..config.clone()
        })
    );
    let err = train(&options(PpoConfig { envs: 10, ..config }), &mut |_| {})
        .err()
        .expect("10 envs are not teams of 3");
    assert!(err.to_string().contains("vehicles"), "{err}");
}

/// A batch of teams sensed in one call (`VecTeamEnv`, the GPU-sensed batch env's team form),
/// on the CPU back end: every team plays what a stand-alone `TeamEnv` of its seed plays, bit
/// for bit, in both media, with collisions, ended vehicles and team resets; each vehicle meets
/// its own teammates' hulls in the batch (with none, or another team's, the ranges differ and
/// this fails: checked).
#[test]
fn a_batch_of_teams_sensed_in_one_call_plays_like_separate_teams() {
    use huauv::sensors::bulk::BackendChoice;
    use huauv::team::VecTeamEnv;
    for (m, teams, domain) in [
        (3, 4, Domain::Air),
        (3, 4, Domain::Water),
        (2, 5, Domain::Air),
    ] {
        let m_us = m as usize;
        let scene = scene(m);
        let vehicle = VehicleParams::builtin();
        let mut batch = VecTeamEnv::new(
            scene.clone(),
            domain,
            vehicle.clone(),
            teams,
            BackendChoice::Cpu,
        )
        .unwrap();
        assert_eq!(batch.len(), teams);
        let mut alone: Vec<TeamEnv> = (0..teams)
            .map(|_| TeamEnv::new(scene.clone(), domain, vehicle.clone()).unwrap())
            .collect();
        let mut seeds: Vec<u64> = (0..teams as u64).map(|t| 40 + t).collect();
        let obs = batch.reset(&seeds).unwrap();
        for (t, team) in alone.iter_mut().enumerate() {
            assert_eq!(team.reset(seeds[t]), obs[t]);
        }
        let (mut collisions, mut ended_vehicles, mut team_ends) = (0, 0, 0);
        for step in 0..300 {
            let actions: Vec<Vec<Action>> = (0..teams)
                .map(|t| {
                    let unit = unit_actions(step + t, m_us);
                    (0..m_us)
                        .map(|k| {
                            Action::from_unit_for(&unit[2 * k..2 * k + 2], &scene.task).unwrap()
                        })
                        .collect()
                })
                .collect();
            let batched = batch.step(&actions).unwrap();
            let mut to_reset = Vec::new();
            for (t, team) in alone.iter_mut().enumerate() {
                let single = team.step(&actions[t]).unwrap();
                let b = batched[t].as_ref().expect("a running team steps");
                assert_eq!(single.done, b.done, "m {m} {domain} team {t} step {step}");
                for (k, (a, b)) in single.results.iter().zip(&b.results).enumerate() {
                    assert_eq!(a, b, "m {m} {domain} team {t} vehicle {k} step {step}");
                    if let Some(r) = a {
                        collisions += r.info.collided as usize;
                        ended_vehicles += (r.terminated || r.truncated) as usize;
                    }
                }
                if single.done {
                    team_ends += 1;
                    to_reset.push(t);
                }
            }
            if !to_reset.is_empty() {
                // A team whose episode is over refuses to step until it resets; reset them
                // all (the others start again too, with seeds of their own).
                let stale = batch.step(&actions).unwrap();
                for &t in &to_reset {
                    assert!(stale[t].is_err(), "an ended team's step is refused");
                }
                for (t, team) in alone.iter_mut().enumerate() {
                    if !to_reset.contains(&t) {
                        // Keep the stand-alone teams in step with the batch's extra step.
                        team.step(&actions[t]).unwrap();
                    }
                }
                seeds.iter_mut().for_each(|s| *s += 100);
                let obs = batch.reset(&seeds).unwrap();
                for (t, team) in alone.iter_mut().enumerate() {
                    assert_eq!(team.reset(seeds[t]), obs[t], "reset after step {step}");
                }
            }
        }
        assert!(team_ends >= 2, "teams ended episodes ({team_ends})");
        assert!(collisions >= 3, "vehicles collided ({collisions})");
        assert!(
            ended_vehicles > team_ends,
            "vehicles ended before their teams"
        );
    }
    let err = VecTeamEnv::new(
        scene(2),
        Domain::Air,
        VehicleParams::builtin(),
        2,
        BackendChoice::Cpu,
    )
    .unwrap()
    .step(&[vec![]])
    .err()
    .expect("actions for one team of two");
    assert!(err.to_string().contains("1 teams"), "{err}");
}
