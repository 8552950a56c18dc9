//! Several vehicles on one set of targets (`huauv::team::TeamEnv`, `task.vehicles`): one
//! vehicle is the single-vehicle env bit for bit; a team is the same from a seed bit for bit;
//! its members share the targets' uncertainty, see each other's hulls, and a contact between
//! two is a collision of both.

use huauv::agents::{Policy, policy_by_name};
use huauv::eval::team::TeamStarts;
use huauv::physics::{Contact, VehicleParams};
use huauv::scene::{Domain, Scene};
use huauv::task::{Action, MonitoringEnv};
use huauv::team::TeamEnv;

fn scene_with(name: &str, vehicles: u32) -> Scene {
    let mut scene = Scene::builtin(name).unwrap();
    scene.task.vehicles = vehicles;
    scene.task.horizon_steps = 400;
    scene
}

fn team(name: &str, vehicles: u32, domain: Domain) -> TeamEnv {
    TeamEnv::new(scene_with(name, vehicles), domain, VehicleParams::builtin()).unwrap()
}

/// Runs a team with one Bug2 per vehicle from `seed`; every step's observations and rewards,
/// as bits.
fn bug2_run(mut team: TeamEnv, seed: u64) -> Vec<Vec<u32>> {
    let n = team.len();
    let scene = team.scene().clone();
    let mut policies: Vec<Box<dyn Policy>> = (0..n)
        .map(|_| policy_by_name("bug2", &scene.task).unwrap())
        .collect();
    let mut obs = team.reset(seed);
    for p in &mut policies {
        p.reset(seed);
    }
    let mut trace = Vec::new();
    loop {
        let actions: Vec<Action> = policies
            .iter_mut()
            .zip(&obs)
            .map(|(p, o)| p.act(o))
            .collect();
        let step = team.step(&actions).unwrap();
        let mut row = Vec::new();
        for (k, r) in step.results.iter().enumerate() {
            if let Some(r) = r {
                row.extend(r.observation.values.iter().map(|v| v.to_bits()));
                row.push(r.reward.to_bits());
                obs[k] = r.observation.clone();
            }
        }
        trace.push(row);
        if step.done {
            return trace;
        }
    }
}

#[test]
fn one_vehicle_is_the_single_vehicle_env_bit_for_bit() {
    let scene = scene_with("env2", 1);
    let mut single = MonitoringEnv::new(scene.clone(), Domain::Air, VehicleParams::builtin());
    let mut policy = policy_by_name("bug2", &scene.task).unwrap();
    let mut obs = single.reset(11);
    policy.reset(11);
    let mut trace = Vec::new();
    loop {
        let r = single.step(policy.act(&obs)).unwrap();
        let mut row: Vec<u32> = r.observation.values.iter().map(|v| v.to_bits()).collect();
        row.push(r.reward.to_bits());
        trace.push(row);
        obs = r.observation;
        if r.terminated || r.truncated {
            break;
        }
    }
    assert_eq!(bug2_run(team("env2", 1, Domain::Air), 11), trace);
}

#[test]
fn a_team_is_the_same_from_a_seed_bit_for_bit() {
    let a = bug2_run(team("env2", 3, Domain::Air), 4);
    let b = bug2_run(team("env2", 3, Domain::Air), 4);
    assert_eq!(a, b);
    let c = bug2_run(team("env2", 3, Domain::Air), 5);
    assert_ne!(a, c);
    // Under water too (the sonar's view, the water's physics).
    let a = bug2_run(team("env1", 2, Domain::Water), 4);
    assert_eq!(a, bug2_run(team("env1", 2, Domain::Water), 4));
}

/// The starts are apart, the members share the targets, and a visit by one vehicle resets the
/// target in every member's observation; the team's statistics count it.
#[test]
fn the_members_share_the_targets_and_their_uncertainty() {
    let mut t = team("env1", 3, Domain::Air);
    t.reset(2);
    let positions: Vec<_> = (0..3)
        .map(|k| t.member(k).unwrap().world().unwrap().body_state().position)
        .collect();
    let apart = 2.0 * VehicleParams::builtin().footprint_radius_m() + 1.0;
    for i in 0..3 {
        for j in 0..i {
            let d = (positions[i] - positions[j]).truncate().length();
            assert!(d >= apart - 1e-4, "vehicles {i} and {j} start {d} m apart");
        }
    }
    let scene = t.scene().clone();
    let mut policies: Vec<Box<dyn Policy>> = (0..3)
        .map(|_| policy_by_name("bug2", &scene.task).unwrap())
        .collect();
    let mut obs = t.reset(2);
    let mut seen_shared_reset = false;
    for _ in 0..400 {
        let actions: Vec<Action> = policies
            .iter_mut()
            .zip(&obs)
            .map(|(p, o)| p.act(o))
            .collect();
        let step = t.step(&actions).unwrap();
        // The members stepped this step hold one uncertainty.
        let sigmas: Vec<Vec<f32>> = (0..3)
            .filter(|&k| step.results[k].is_some())
            .map(|k| t.member(k).unwrap().targets().unwrap().sigma.clone())
            .collect();
        assert!(sigmas.iter().all(|s| *s == sigmas[0]), "{sigmas:?}");
        for (k, r) in step.results.iter().enumerate() {
            let Some(r) = r else { continue };
            for v in &r.info.visits {
                // Every member's observation shows the target reset.
                for (j, other) in step.results.iter().enumerate() {
                    let Some(other) = other else { continue };
                    let sigma = other.observation.target(v.target).sigma;
                    assert_eq!(sigma, 0.0, "vehicle {j} after {k}'s visit");
                    seen_shared_reset |= j != k;
                }
            }
            obs[k] = r.observation.clone();
        }
        if step.done {
            break;
        }
    }
    assert!(seen_shared_reset, "no visit in 400 steps");
    let stats = t.stats().unwrap();
    assert!(stats.visits.iter().sum::<u32>() > 0);
    assert_eq!(
        stats.visits_by_vehicle.iter().sum::<u32>() >= stats.visits.iter().sum::<u32>(),
        true
    );
    assert!(stats.mean_sigma() > 0.0 && stats.longest_gap_s() > 0.0);
    assert!(stats.max_sigma >= stats.mean_sigma() as f32);
}

/// Each vehicle's sensor sees the others' hulls: the scan towards another vehicle ends at it.
#[test]
fn each_vehicle_sees_the_others() {
    for seed in 0..20 {
        let mut t = team("env1", 2, Domain::Air);
        t.reset(seed);
        let mut alone =
            MonitoringEnv::new(scene_with("env1", 1), Domain::Air, VehicleParams::builtin());
        alone.reset(seed);
        let me = t.member(0).unwrap();
        let body = me.world().unwrap().body_state();
        let other = t.member(1).unwrap().world().unwrap().body_state().position;
        let to = (other - body.position).truncate();
        let yaw = body.rotation.to_euler(huauv::math::EulerRot::ZYX).0;
        let bearing = (to.y.atan2(to.x) - yaw + std::f32::consts::PI)
            .rem_euclid(std::f32::consts::TAU)
            - std::f32::consts::PI;
        let angles = me.beam_angles_rad();
        let Some(beam) = (0..angles.len()).min_by(|&a, &b| {
            (angles[a] - bearing)
                .abs()
                .total_cmp(&(angles[b] - bearing).abs())
        }) else {
            continue;
        };
        if (angles[beam] - bearing).abs() > 0.01 || to.length() > 8.0 {
            continue; // the other vehicle is outside the LiDAR's fan or range
        }
        let (with, without) = (me.ranges_m()[beam], alone.ranges_m()[beam]);
        assert!(with < without, "seed {seed}: {with} against {without}");
        assert!(
            (with - (to.length() - 0.15)).abs() < 0.3,
            "seed {seed}: {with} m to a vehicle {} m away",
            to.length()
        );
        return;
    }
    panic!("no seed put the other vehicle in the fan");
}

/// Two vehicles steered into each other both collide, on the same step, with each other.
#[test]
fn a_contact_between_two_vehicles_is_a_collision_of_both() {
    let mut t = team("env1", 2, Domain::Air);
    t.reset(3);
    for _ in 0..600 {
        let actions: Vec<Action> = (0..2)
            .map(|k| {
                let me = t.member(k).unwrap().world().unwrap().body_state();
                let other = t
                    .member(1 - k)
                    .unwrap()
                    .world()
                    .unwrap()
                    .body_state()
                    .position;
                let to = (other - me.position).truncate();
                let yaw = me.rotation.to_euler(huauv::math::EulerRot::ZYX).0;
                let err = (to.y.atan2(to.x) - yaw + std::f32::consts::PI)
                    .rem_euclid(std::f32::consts::TAU)
                    - std::f32::consts::PI;
                Action {
                    v_m_s: if err.abs() < 0.3 { 0.5 } else { 0.0 },
                    w_rad_s: (2.0 * err).clamp(-0.5, 0.5),
                    climb_m_s: 0.0,
                }
            })
            .collect();
        let step = t.step(&actions).unwrap();
        let hit: Vec<_> = step
            .results
            .iter()
            .map(|r| r.as_ref().unwrap().info.contact)
            .collect();
        if hit.iter().any(|c| c.is_some()) {
            assert_eq!(hit, [Some(Contact::Vehicle), Some(Contact::Vehicle)]);
            assert!(step.done);
            assert_eq!(t.stats().unwrap().collided, [true, true]);
            let err = t.step(&actions).unwrap_err().to_string();
            assert!(err.contains("reset"), "{err}");
            return;
        }
    }
    panic!("the two vehicles never met");
}

#[test]
fn bad_team_settings_and_actions_are_refused_by_name() {
    let err = Scene::from_toml_str("extends = \"env1\"\n[task]\nvehicles = 0\n", "t.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("task.vehicles"), "{err}");
    let mut t = team("env1", 2, Domain::Air);
    assert!(
        t.step(&[Action::IDLE, Action::IDLE]).is_err(),
        "before reset"
    );
    t.reset(0);
    let err = t.step(&[Action::IDLE]).unwrap_err().to_string();
    assert!(err.contains("2 actions"), "{err}");
    let nan = Action {
        v_m_s: f32::NAN,
        ..Action::IDLE
    };
    assert!(t.step(&[Action::IDLE, nan]).is_err());
}

/// `huauv eval --vehicles`: a team of one is the single vehicle's trial (the same mean sigma
/// bit for bit), a larger team of greedy Bug2s lowers the uncertainty, and the files are written
/// once (a second run needs --force).
#[test]
fn the_team_evaluation_writes_table_i_per_team_size() {
    use huauv::eval::harness::{EvalSpec, trial_seed};
    use std::sync::atomic::AtomicBool;
    let out = std::env::temp_dir().join(format!("huauv-team-eval-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let spec = EvalSpec {
        policy: "greedy:bug2".into(),
        scenes: vec![Scene::builtin("env1").unwrap()],
        domains: vec![Domain::Air],
        trials: 3,
        horizon_steps: 600,
        seed: 7,
        threads: 1,
    };
    let vehicle = VehicleParams::builtin();
    let cancel = AtomicBool::new(false);
    let (table, files) = huauv::eval::team::evaluate_teams(
        &spec,
        &vehicle,
        &[1, 3],
        TeamStarts::Same,
        &out,
        false,
        &|_| {},
        &cancel,
    )
    .unwrap();
    assert_eq!(files.len(), 3);
    assert!(table.contains("| env1 | air | 3 |"), "{table}");
    let records = huauv::eval::team::run_team_trials(
        &spec,
        &vehicle,
        &[1, 3],
        TeamStarts::Same,
        &|_| {},
        &cancel,
    )
    .unwrap();
    assert_eq!(records.len(), 6);
    for r in records.iter().filter(|r| r.vehicles == 1) {
        let mut scene = Scene::builtin("env1").unwrap();
        scene.task.horizon_steps = 600;
        let mut env = MonitoringEnv::new(scene.clone(), Domain::Air, vehicle.clone());
        let mut policy = policy_by_name("bug2", &scene.task).unwrap();
        policy.prepare(&scene, &vehicle).unwrap();
        let seed = trial_seed(7, r.trial);
        assert_eq!(r.seed, seed);
        policy.reset(seed);
        let mut obs = env.reset(seed);
        loop {
            let s = env.step(policy.act(&obs)).unwrap();
            obs = s.observation;
            if s.terminated || s.truncated {
                break;
            }
        }
        let per_target = env.stats().unwrap().mean_sigma();
        let single = per_target.iter().sum::<f64>() / per_target.len() as f64;
        assert_eq!(r.mean_sigma.to_bits(), single.to_bits());
    }
    let mean = |n: u32| {
        let rs: Vec<f64> = records
            .iter()
            .filter(|r| r.vehicles == n)
            .map(|r| r.mean_sigma)
            .collect();
        rs.iter().sum::<f64>() / rs.len() as f64
    };
    assert!(
        mean(3) < mean(1),
        "three vehicles {} against one {}",
        mean(3),
        mean(1)
    );
    let err = huauv::eval::team::evaluate_teams(
        &spec,
        &vehicle,
        &[1],
        TeamStarts::Same,
        &out,
        false,
        &|_| {},
        &cancel,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("--force"), "{err}");
    let _ = std::fs::remove_dir_all(&out);
}

/// In the crossing scenes a team can start on both sides of the surface: with alternating
/// starts vehicle 0 starts in air and vehicle 1 under water, each sensing with its medium's
/// sensor; the team's cell reads `air+water`. A scene with no water level refuses it.
#[test]
fn a_team_can_start_above_and_below_the_surface() {
    use huauv::eval::harness::EvalSpec;
    use std::sync::atomic::AtomicBool;
    let starts = TeamStarts::Alternate;
    assert_eq!(starts.label(Domain::Air), "air+water");
    assert_eq!(
        starts.domains(Domain::Water, 3),
        [Domain::Water, Domain::Air, Domain::Water]
    );
    let scene = scene_with("crossing3d", 2);
    let level = scene.tank.water_level_m.unwrap();
    let mut team = TeamEnv::with_domains(
        scene.clone(),
        &starts.domains(Domain::Air, 2),
        VehicleParams::builtin(),
    )
    .unwrap();
    team.reset(4);
    let z = |k: usize| {
        team.member(k)
            .unwrap()
            .world()
            .unwrap()
            .body_state()
            .position
            .z
    };
    assert!(
        z(0) > level && z(1) < level,
        "{} and {} about {level}",
        z(0),
        z(1)
    );
    assert_eq!(team.member(0).unwrap().sensing_medium(), Domain::Air);
    assert_eq!(team.member(1).unwrap().sensing_medium(), Domain::Water);
    let err = TeamEnv::with_domains(
        scene_with("env2", 2),
        &starts.domains(Domain::Air, 2),
        VehicleParams::builtin(),
    )
    .err()
    .expect("one medium in env2");
    assert!(err.to_string().contains("water_level_m"), "{err}");

    let spec = EvalSpec {
        policy: "greedy:bug2".into(),
        scenes: vec![Scene::builtin("crossing3d").unwrap()],
        domains: vec![Domain::Air],
        trials: 2,
        horizon_steps: 200,
        seed: 3,
        threads: 1,
    };
    let cancel = AtomicBool::new(false);
    let records = huauv::eval::team::run_team_trials(
        &spec,
        &VehicleParams::builtin(),
        &[2],
        starts,
        &|_| {},
        &cancel,
    )
    .unwrap();
    assert_eq!(records.len(), 2);
    let table = huauv::eval::team::table_md("greedy:bug2", &huauv::eval::team::summarize(&records));
    assert!(table.contains("| crossing3d | air+water | 2 |"), "{table}");
}
