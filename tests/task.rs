//! The monitoring environment: determinism, action rules, episode endings, observation layout.

mod common;

use huauv::agents::{Policy, RandomPolicy};
use huauv::physics::VehicleParams;
use huauv::task::{Action, Observation, StepResult};
use huauv::{Domain, Error, MonitoringEnv, Scene};

fn env(scene: &str, domain: Domain) -> MonitoringEnv {
    MonitoringEnv::new(
        Scene::builtin(scene).unwrap(),
        domain,
        VehicleParams::builtin(),
    )
}

fn bits(values: &[f32]) -> Vec<u32> {
    values.iter().map(|v| v.to_bits()).collect()
}

/// Runs an episode with a seeded random policy and records every output bit for bit.
fn trace(env: &mut MonitoringEnv, seed: u64, steps: usize) -> Vec<(Vec<u32>, u32, bool, bool)> {
    let mut policy = RandomPolicy::new(&env.scene().task);
    policy.reset(seed);
    let mut obs = env.reset(seed);
    let mut out = vec![(bits(&obs.values), 0, false, false)];
    for _ in 0..steps {
        // Slow random actions so that episodes last.
        let mut a = policy.act(&obs);
        a.v_m_s *= 0.3;
        let r = env.step(a).unwrap();
        out.push((
            bits(&r.observation.values),
            r.reward.to_bits(),
            r.terminated,
            r.truncated,
        ));
        obs = r.observation;
        if r.terminated || r.truncated {
            break;
        }
    }
    out
}

#[test]
fn same_seed_gives_a_bitwise_identical_episode() {
    for domain in Domain::ALL {
        let mut a = env("env2", domain);
        let mut b = env("env2", domain);
        let ta = trace(&mut a, 42, 1500);
        assert!(
            ta.len() > 100,
            "{domain}: episode too short to mean anything"
        );
        // b runs other episodes first: a reset must not depend on history.
        trace(&mut b, 7, 300);
        trace(&mut b, 8, 300);
        let tb = trace(&mut b, 42, 1500);
        assert_eq!(ta, tb, "{domain}: same seed, different episode");
        assert_eq!(
            a.world()
                .unwrap()
                .body_state()
                .position
                .to_array()
                .map(f32::to_bits),
            b.world()
                .unwrap()
                .body_state()
                .position
                .to_array()
                .map(f32::to_bits)
        );
        let tc = trace(&mut b, 43, 1500);
        assert_ne!(
            ta, tc,
            "{domain}: a different seed should give a different episode"
        );
    }
}

#[test]
fn non_finite_actions_are_refused_and_change_nothing() {
    let mut a = env("env1", Domain::Air);
    let mut b = env("env1", Domain::Air);
    a.reset(5);
    b.reset(5);
    let good = Action {
        v_m_s: 0.2,
        w_rad_s: 0.1,
        climb_m_s: 0.0,
    };
    a.step(good).unwrap();
    b.step(good).unwrap();
    for bad in [
        Action {
            v_m_s: f32::NAN,
            w_rad_s: 0.0,
            climb_m_s: 0.0,
        },
        Action {
            v_m_s: 0.1,
            w_rad_s: f32::INFINITY,
            climb_m_s: 0.0,
        },
        Action {
            v_m_s: f32::NEG_INFINITY,
            w_rad_s: f32::NAN,
            climb_m_s: 0.0,
        },
    ] {
        let err = a.step(bad).unwrap_err();
        assert!(matches!(err, Error::Action(_)), "{err}");
        assert!(err.to_string().contains("non-finite"), "{err}");
    }
    assert_eq!(
        a.stats().unwrap().steps,
        1,
        "a refused action takes no step"
    );
    let ra = a.step(good).unwrap();
    let rb = b.step(good).unwrap();
    assert_eq!(bits(&ra.observation.values), bits(&rb.observation.values));
}

#[test]
fn out_of_range_actions_are_clamped_and_flagged() {
    let mut e = env("env1", Domain::Air);
    e.reset(1);
    let r = e
        .step(Action {
            v_m_s: 0.2,
            w_rad_s: 0.1,
            climb_m_s: 0.0,
        })
        .unwrap();
    assert!(!r.info.action_clamped);
    let r = e
        .step(Action {
            v_m_s: 9.0,
            w_rad_s: -9.0,
            climb_m_s: 0.0,
        })
        .unwrap();
    assert!(r.info.action_clamped);
    let r = e
        .step(Action {
            v_m_s: -1.0,
            w_rad_s: 0.0,
            climb_m_s: 0.0,
        })
        .unwrap();
    assert!(r.info.action_clamped);
}

#[test]
fn step_before_reset_and_after_the_end_are_errors() {
    let mut e = env("env1", Domain::Air);
    assert!(matches!(e.step(Action::IDLE), Err(Error::State(_))));
    let scene = common::edited_builtin("env1", |t| {
        t.replace("horizon_steps = 5000", "horizon_steps = 25")
    })
    .unwrap();
    let mut e = MonitoringEnv::new(scene, Domain::Air, VehicleParams::builtin());
    e.reset(0);
    let mut last: Option<StepResult> = None;
    for _ in 0..25 {
        last = Some(e.step(Action::IDLE).unwrap());
    }
    let last = last.unwrap();
    assert!(last.truncated && !last.terminated, "the horizon truncates");
    assert_eq!(last.info.step, 25);
    assert!(matches!(e.step(Action::IDLE), Err(Error::State(_))));
    e.reset(0);
    e.step(Action::IDLE).unwrap();
}

/// Drives straight ahead at full speed until something happens.
fn drive_straight(e: &mut MonitoringEnv, seed: u64) -> StepResult {
    e.reset(seed);
    loop {
        let r = e
            .step(Action {
                v_m_s: 0.5,
                w_rad_s: 0.0,
                climb_m_s: 0.0,
            })
            .unwrap();
        if r.terminated || r.truncated {
            return r;
        }
    }
}

#[test]
fn collisions_terminate_with_the_collision_reward() {
    for domain in Domain::ALL {
        let mut e = env("env1", domain);
        let r = drive_straight(&mut e, 3);
        assert!(r.terminated && !r.truncated && r.info.collided, "{domain}");
        assert!(r.reward <= e.scene().task.collision_reward + 1e-3 + 100.0 * 0.01);
        // The vehicle really is at a wall: within its footprint of one.
        let p = e.world().unwrap().body_state().position;
        let clearance = e.scene().clearance_m([p.x, p.y]);
        assert!(
            clearance < e.vehicle().footprint_radius_m() + 0.02,
            "{domain}: clearance {clearance}"
        );
        assert!(e.stats().unwrap().collisions == 1);
    }
}

#[test]
fn hitting_a_riser_is_a_collision() {
    // Start facing a riser: place the start by searching seeds for one that ends at a cylinder.
    let mut e = env("env2", Domain::Air);
    let mut found = false;
    for seed in 0..200 {
        let r = drive_straight(&mut e, seed);
        let p = e.world().unwrap().body_state().position;
        let walls = (5.0 - p.x.abs()).min(5.0 - p.y.abs());
        if r.info.collided && walls > 1.0 {
            found = true;
            break;
        }
    }
    assert!(found, "some straight run must end on a riser");
}

#[test]
fn observation_layout_is_as_documented() {
    for domain in Domain::ALL {
        let mut e = env("env2", domain);
        let obs = e.reset(11);
        let task = e.scene().task.clone();
        assert_eq!(
            obs.values.len(),
            Observation::len_for(3, task.range_sectors)
        );
        assert_eq!(obs.values.len(), e.observation_len());
        assert_eq!(obs.sectors().len(), task.range_sectors);
        assert!(obs.values.iter().all(|v| v.is_finite()));
        assert!(obs.sectors().iter().all(|s| (0.0..=1.0).contains(s)));
        let v = obs.vehicle();
        let body = e.world().unwrap().body_state();
        assert!((v[0] - body.position.x / 5.0).abs() < 1e-6);
        assert!((v[2] * v[2] + v[3] * v[3] - 1.0).abs() < 1e-5);
        let targets = e.targets().unwrap();
        let pursued = targets.pursued();
        for i in 0..3 {
            let t = obs.target(i);
            let d = targets.targets[i].position_m
                - huauv::math::Vec2::new(body.position.x, body.position.y);
            assert!((t.range_norm * task.common_max_range_m - d.length()).abs() < 1e-4);
            assert_eq!(t.sigma, targets.sigma[i]);
            assert_eq!(t.pursued, i == pursued);
        }
        // Sectors outside the sensor's field of view read the common maximum.
        let n = task.range_sectors;
        let w = 360.0 / n as f32;
        let half_fov = match domain {
            Domain::Air => 135.0,
            Domain::Water => 45.0,
        };
        for (k, s) in obs.sectors().iter().enumerate() {
            let lo = -180.0 + k as f32 * w;
            let hi = lo + w;
            if hi <= -half_fov || lo >= half_fov {
                assert_eq!(
                    *s, 1.0,
                    "{domain}: sector {k} [{lo}, {hi}) is outside the field of view"
                );
            }
        }
        // In the 10 m tank the LiDAR always sees a wall within its 270 degrees.
        if domain == Domain::Air {
            assert!(obs.sectors().iter().any(|s| *s < 1.0));
        }
    }
}

fn target_positions(e: &MonitoringEnv) -> Vec<huauv::math::Vec2> {
    let targets = &e.targets().unwrap().targets;
    targets.iter().map(|t| t.position_m).collect()
}

/// Where observation `obs` puts target `i` (m, world frame), from its range and bearing.
fn observed_position(e: &MonitoringEnv, obs: &Observation, i: usize) -> huauv::math::Vec2 {
    let (scene, v) = (e.scene(), obs.vehicle());
    let me = huauv::math::Vec2::new(v[0] * scene.tank.half_x_m(), v[1] * scene.tank.half_y_m());
    let t = obs.target(i);
    let yaw = v[3].atan2(v[2]);
    let range = t.range_norm * scene.task.common_max_range_m;
    me + range * huauv::math::Vec2::new((yaw + t.bearing_rad).cos(), (yaw + t.bearing_rad).sin())
}

#[test]
fn target_velocities_are_the_last_steps_observed_motion_in_the_vehicles_frame() {
    for noise_m in [0.0, 0.05] {
        let mut scene = Scene::builtin("env1").unwrap();
        scene.task.target_position_noise_m = noise_m;
        let mut e = MonitoringEnv::new(scene, Domain::Air, VehicleParams::builtin());
        let mut obs = e.reset(5);
        let task = e.scene().task.clone();
        let dt = task.control_dt_s();
        for i in 0..3 {
            assert_eq!(
                obs.target(i).velocity_norm,
                [0.0, 0.0],
                "nothing seen before the reset"
            );
        }
        for _ in 0..30 {
            let before: Vec<_> = (0..3).map(|i| observed_position(&e, &obs, i)).collect();
            let true_before = target_positions(&e);
            let r = e
                .step(Action {
                    v_m_s: 0.2,
                    w_rad_s: 0.3,
                    climb_m_s: 0.0,
                })
                .unwrap();
            obs = r.observation;
            let (cos_yaw, sin_yaw) = (obs.vehicle()[2], obs.vehicle()[3]);
            let true_after = target_positions(&e);
            for i in 0..3 {
                // The change of what the observations saw, nothing the vehicle could not know.
                let moved = (observed_position(&e, &obs, i) - before[i]) / dt;
                let (forward, left) = (
                    moved.x * cos_yaw + moved.y * sin_yaw,
                    moved.y * cos_yaw - moved.x * sin_yaw,
                );
                let seen = obs.target(i).velocity_norm;
                assert!(
                    (seen[0] * task.v_max_m_s - forward).abs() < 2e-3
                        && (seen[1] * task.v_max_m_s - left).abs() < 2e-3,
                    "noise {noise_m} m, target {i}: observed {seen:?}, moved ({forward}, {left}) m/s"
                );
                if noise_m == 0.0 {
                    // Exact fixes: the target's own speed along its path, U(0.1, 0.25) m/s.
                    let speed = ((true_after[i] - true_before[i]) / dt).length();
                    assert!((0.09..=0.26).contains(&speed), "target {i}: {speed} m/s");
                    assert!((moved.length() - speed).abs() < 2e-3);
                }
            }
        }
    }
}

/// The approach shaping's potential of an observed state: minus the reward per metre times
/// the distance to the pursued target (noise-free observations give the true distance).
fn approach_potential(e: &MonitoringEnv, obs: &Observation) -> f64 {
    let task = &e.scene().task;
    let pursued = (0..3).find(|&i| obs.target(i).pursued).unwrap();
    -(task.approach_reward_per_m as f64)
        * (obs.target(pursued).range_norm as f64 * task.common_max_range_m as f64)
}

/// With only the approach shaping switched on, runs `policy` for up to `steps` steps and
/// checks that the discounted sum of rewards is `gamma^T Phi(s_T) - Phi(s_0)` (Phi = 0 after
/// a termination); returns (visits seen, terminated).
fn check_shaping_telescopes(
    seed: u64,
    steps: usize,
    gamma: f32,
    policy: &mut dyn Policy,
) -> (usize, bool) {
    let mut scene = Scene::builtin("env2").unwrap();
    scene.task.reward_per_sigma = 0.0;
    scene.task.collision_reward = 0.0;
    scene.task.approach_reward_per_m = 2.0;
    scene.task.approach_discount = gamma;
    let mut e = MonitoringEnv::new(scene, Domain::Air, VehicleParams::builtin());
    policy.reset(seed);
    let mut obs = e.reset(seed);
    let phi_0 = approach_potential(&e, &obs);
    let (mut discounted, mut discount, mut visits) = (0.0f64, 1.0f64, 0);
    let mut end = None;
    for _ in 0..steps {
        let r = e.step(policy.act(&obs)).unwrap();
        discounted += discount * r.reward as f64;
        discount *= gamma as f64;
        visits += r.info.visits.len();
        obs = r.observation;
        if r.terminated || r.truncated {
            end = Some(r.terminated);
            break;
        }
    }
    let terminated = end == Some(true);
    let phi_t = if terminated {
        0.0
    } else {
        approach_potential(&e, &obs)
    };
    let want = discount * phi_t - phi_0;
    assert!(
        (discounted - want).abs() < 2e-3 * (1.0 + want.abs()),
        "seed {seed}: discounted shaping {discounted}, gamma^T Phi(s_T) - Phi(s_0) = {want}"
    );
    (visits, terminated)
}

#[test]
fn approach_shaping_is_potential_based_with_the_learners_discount() {
    let task = Scene::builtin("env2").unwrap().task;
    // Pursuit visits targets, so the pursued target (part of the state) changes on the way.
    let mut visits = 0;
    for seed in 0..3 {
        let mut pursuit = huauv::agents::pursuit::PursuitPolicy::for_task(&task);
        visits += check_shaping_telescopes(seed, 1500, 0.95, &mut pursuit).0;
    }
    assert!(
        visits >= 3,
        "the trajectories must switch the pursued target"
    );
    // Driving straight on ends in a collision: the terminal state's potential is 0.
    struct Straight;
    impl Policy for Straight {
        fn name(&self) -> &str {
            "straight"
        }
        fn act(&mut self, _: &Observation) -> Action {
            Action {
                v_m_s: 0.5,
                w_rad_s: 0.0,
                climb_m_s: 0.0,
            }
        }
    }
    let mut terminated = false;
    for seed in 0..3 {
        terminated |= check_shaping_telescopes(seed, 1500, 0.99, &mut Straight).1;
    }
    assert!(
        terminated,
        "some straight run must end at a wall or a riser"
    );
    // A random policy, discount 1 (the plain difference of distances).
    let mut random = RandomPolicy::new(&task);
    check_shaping_telescopes(7, 400, 1.0, &mut random);
}

/// With `approach_geodesic` the shaping pays progress along the free path round the risers
/// ([`huauv::path_length`]): each step's reward is `Phi(s') - Phi(s)` with Phi minus twice
/// that path's length, which is longer than the straight line whenever a riser stands between.
#[test]
fn geodesic_approach_shaping_measures_the_way_round_the_risers() {
    use huauv::math::Vec2;
    use huauv::path_length::PathLengths;
    let mut scene = Scene::builtin("env2").unwrap();
    scene.task.reward_per_sigma = 0.0;
    scene.task.collision_reward = 0.0;
    scene.task.approach_reward_per_m = 2.0;
    scene.task.approach_discount = 1.0;
    scene.task.approach_geodesic = true;
    let vehicle = VehicleParams::builtin();
    let inflation_m = vehicle.footprint_radius_m() + scene.task.approach_geodesic_clearance_m;
    let paths = PathLengths::shared(&scene, inflation_m);
    let task = scene.task.clone();
    let mut e = MonitoringEnv::new(scene, Domain::Air, vehicle);
    let phi = |e: &MonitoringEnv, obs: &Observation| {
        let t = e.targets().unwrap();
        let at = Vec2::new(obs.values[0] * 5.0, obs.values[1] * 5.0);
        let target = t.targets[t.pursued()].position_m;
        let geodesic = paths.length_m(at, target);
        (
            -2.0 * geodesic as f64,
            (geodesic - at.distance(target)) as f64,
        )
    };
    let (mut steps, mut detours) = (0, 0);
    for seed in 0..4 {
        // Pursuit drives straight at the pursued target, so risers stand in its way.
        let mut pursuit = huauv::agents::pursuit::PursuitPolicy::for_task(&task);
        pursuit.reset(seed);
        let mut obs = e.reset(seed);
        let (mut before, _) = phi(&e, &obs);
        for _ in 0..1500 {
            let r = e.step(pursuit.act(&obs)).unwrap();
            obs = r.observation;
            if r.terminated || r.truncated {
                break;
            }
            let (after, detour_m) = phi(&e, &obs);
            assert!(
                (r.reward as f64 - (after - before)).abs() < 1e-3,
                "seed {seed}: reward {} against {}",
                r.reward,
                after - before
            );
            steps += 1;
            detours += (detour_m > 0.05) as usize;
            before = after;
        }
    }
    assert!(
        steps > 1000 && detours > 20,
        "{steps} steps, {detours} round a riser"
    );
    // Bad clearances are refused by name.
    let mut bad = Scene::builtin("env2").unwrap();
    bad.task.approach_geodesic_clearance_m = f32::NAN;
    let err = bad.validate("bad.toml").unwrap_err().to_string();
    assert!(err.contains("approach_geodesic_clearance_m"), "{err}");
}

#[test]
fn visits_reward_the_uncertainty_they_remove() {
    // Hover (idle) until a target passes within the sensing radius.
    let mut e = env("env1", Domain::Air);
    for seed in 0..50 {
        e.reset(seed);
        for _ in 0..5000 {
            let sigma_before = e.targets().unwrap().sigma.clone();
            let r = e.step(Action::IDLE).unwrap();
            if let Some(v) = r.info.visits.first() {
                let growth = e.scene().task.sigma_growth_per_s * e.scene().task.control_dt_s();
                assert!(
                    (v.sigma_before - (sigma_before[v.target] + growth)).abs() < 1e-6
                        || (v.sigma_before - sigma_before[v.target]).abs() < 1e-6
                );
                let expected: f32 =
                    r.info.visits.iter().map(|v| v.sigma_before).sum::<f32>() * 100.0;
                assert!(
                    (r.reward - expected).abs() < 1e-4,
                    "reward {} vs {expected}",
                    r.reward
                );
                assert_eq!(e.targets().unwrap().sigma[v.target], 0.0);
                let stats = e.stats().unwrap();
                assert_eq!(stats.first_visit_s[v.target], Some(r.info.time_s));
                return;
            }
            if r.terminated || r.truncated {
                break;
            }
        }
    }
    panic!("no target ever passed the hovering vehicle");
}

#[test]
fn physics_blow_up_ends_the_episode_with_an_error_not_a_panic() {
    let mut vehicle = VehicleParams::builtin();
    // Built in code, past the file validation: an infinite drag coefficient turns the first
    // substep's force into inf * 0 = NaN, as a diverging model would.
    vehicle.air.quadratic_drag_n_s2_m2 = [f32::INFINITY; 3];
    let mut e = MonitoringEnv::new(Scene::builtin("env1").unwrap(), Domain::Air, vehicle);
    e.reset(0);
    let mut ended = None;
    for _ in 0..100 {
        let r = e
            .step(Action {
                v_m_s: 0.5,
                w_rad_s: 0.5,
                climb_m_s: 0.0,
            })
            .unwrap();
        if r.terminated {
            ended = Some(r);
            break;
        }
    }
    let r = ended.expect("the blow-up must end the episode");
    let msg = r.info.error.expect("the reason is in info.error");
    assert!(msg.contains("non-finite"), "{msg}");
    assert!(
        r.observation.values.iter().all(|v| v.is_finite()),
        "the last good observation is kept"
    );
    assert!(matches!(e.step(Action::IDLE), Err(Error::State(_))));
}

#[test]
fn clearance_shaping_charges_the_metres_inside_the_margin_on_the_new_scan() {
    let plain = Scene::builtin("env2").unwrap();
    let mut shaped = plain.clone();
    // A margin wider than the tank: every step is inside it, by (margin - nearest range).
    shaped.task.clearance_reward_per_m = -0.5;
    shaped.task.clearance_margin_m = 20.0;
    let mut a = MonitoringEnv::new(plain, Domain::Air, VehicleParams::builtin());
    let mut b = MonitoringEnv::new(shaped.clone(), Domain::Air, VehicleParams::builtin());
    a.reset(3);
    b.reset(3);
    let action = Action {
        v_m_s: 0.3,
        w_rad_s: 0.1,
        climb_m_s: 0.0,
    };
    for _ in 0..30 {
        let (ra, rb) = (a.step(action).unwrap(), b.step(action).unwrap());
        assert_eq!(bits(&ra.observation.values), bits(&rb.observation.values));
        let nearest = b.ranges_m().iter().copied().fold(f32::INFINITY, f32::min);
        let expected = ra.reward + -0.5 * (20.0 - nearest);
        assert!(
            (rb.reward - expected).abs() < 1e-4,
            "{} vs {expected}",
            rb.reward
        );
        assert!(rb.reward < ra.reward);
        if ra.terminated {
            break;
        }
    }
    // With a margin of 0 m nothing is ever inside it: no shaping.
    let mut far = shaped.clone();
    far.task.clearance_margin_m = 0.0;
    let mut c = MonitoringEnv::new(far, Domain::Air, VehicleParams::builtin());
    c.reset(3);
    a.reset(3);
    let (ra, rc) = (a.step(action).unwrap(), c.step(action).unwrap());
    assert_eq!(ra.reward.to_bits(), rc.reward.to_bits());
    // A negative margin is refused when the scene is checked.
    let mut bad = shaped;
    bad.task.clearance_margin_m = -1.0;
    assert!(bad.validate("test").is_err());
}

/// `task.near_miss_m` (training only): the same straight run ends earlier, as a collision does
/// (its reward, terminated) but without a contact, once the footprint is within the margin of
/// the wall, and not before; off (0), the run is the one without it, bit for bit. Negative
/// margins and the 3-D task are refused by name.
#[test]
fn a_near_miss_margin_ends_the_episode_before_the_contact() {
    for domain in Domain::ALL {
        let mut plain = env("env1", domain);
        let hit = drive_straight(&mut plain, 3);
        let steps_to_hit = hit.info.step;
        let mut scene = Scene::builtin("env1").unwrap();
        scene.task.near_miss_m = 0.3;
        scene.validate("near-miss test").unwrap();
        let mut e = MonitoringEnv::new(scene.clone(), domain, VehicleParams::builtin());
        let r = drive_straight(&mut e, 3);
        assert!(
            r.terminated && r.info.near_miss && !r.info.collided,
            "{domain}: {r:?}"
        );
        assert!(
            r.info.step < steps_to_hit,
            "{domain}: it ends before the contact"
        );
        assert!(r.reward <= scene.task.collision_reward + 1.0);
        let footprint = e.vehicle().footprint_radius_m();
        let p = e.world().unwrap().body_state().position;
        let margin = e.scene().clearance_m([p.x, p.y]) - footprint;
        assert!(margin < 0.3 && margin > 0.0, "{domain}: margin {margin} m");
        assert_eq!(e.stats().unwrap().collisions, 0);
        // One step earlier the footprint was still outside the margin: replay to there.
        e.reset(3);
        for _ in 1..r.info.step {
            let s = e
                .step(Action {
                    v_m_s: 0.5,
                    w_rad_s: 0.0,
                    climb_m_s: 0.0,
                })
                .unwrap();
            assert!(!s.terminated && !s.info.near_miss);
        }
        let p = e.world().unwrap().body_state().position;
        assert!(e.scene().clearance_m([p.x, p.y]) - footprint >= 0.3);
        // Off: the plain run, bit for bit.
        scene.task.near_miss_m = 0.0;
        let mut off = MonitoringEnv::new(scene.clone(), domain, VehicleParams::builtin());
        assert_eq!(drive_straight(&mut off, 3), hit);
    }
    let mut bad = Scene::builtin("env1").unwrap();
    bad.task.near_miss_m = -0.1;
    let e = bad.validate("bad.toml").unwrap_err().to_string();
    assert!(e.contains("task.near_miss_m"), "{e}");
    let mut vertical = Scene::builtin("crossing3d").unwrap();
    vertical.task.near_miss_m = 0.1;
    let e = vertical.validate("c.toml").unwrap_err().to_string();
    assert!(e.contains("task.near_miss_m") && e.contains("2-D"), "{e}");
}

/// `task.near_miss_ends = false`: the same straight run at the wall charges the collision's
/// reward once, on the step the footprint enters the margin, and goes on (no further charge
/// inside) to the contact, which comes on the plain run's step: the states inside the margin
/// are lived through.
#[test]
fn a_near_miss_that_does_not_end_charges_once_and_goes_on() {
    for domain in Domain::ALL {
        let mut plain = env("env1", domain);
        let hit = drive_straight(&mut plain, 3);
        let mut scene = Scene::builtin("env1").unwrap();
        scene.task.near_miss_m = 0.3;
        scene.task.near_miss_ends = false;
        scene.validate("near-miss test").unwrap();
        let mut e = MonitoringEnv::new(scene.clone(), domain, VehicleParams::builtin());
        let mut replay = env("env1", domain);
        e.reset(3);
        replay.reset(3);
        let action = Action {
            v_m_s: 0.5,
            w_rad_s: 0.0,
            climb_m_s: 0.0,
        };
        let mut charged = Vec::new();
        loop {
            let (r, p) = (e.step(action).unwrap(), replay.step(action).unwrap());
            assert_eq!(r.observation, p.observation, "{domain}: the same run");
            if r.info.near_miss {
                charged.push(r.info.step);
                assert!(!r.terminated, "{domain}: it goes on");
                assert_eq!(r.reward, p.reward + scene.task.collision_reward);
            } else {
                assert_eq!(r.reward.to_bits(), p.reward.to_bits(), "{domain}");
            }
            if r.terminated || r.truncated {
                assert!(r.info.collided, "{domain}: {r:?}");
                assert_eq!(
                    r.info.step, hit.info.step,
                    "{domain}: the plain run's contact"
                );
                break;
            }
        }
        assert_eq!(
            charged.len(),
            1,
            "{domain}: once, on entering ({charged:?})"
        );
        assert!(charged[0] < hit.info.step);
    }
}

/// `task.clearance_potential_per_m` (training only): each step pays the change of
/// `-k max(0, margin - footprint clearance)`, so a straight run into a wall is charged the
/// metres it came inside the margin, step by step, and the collision keeps the potential it
/// ended at; off, the run is the one without it, bit for bit; bad settings and the 3-D task
/// are refused by name.
#[test]
fn the_clearance_potential_charges_coming_close_and_pays_back_leaving() {
    let (k, margin) = (40.0f32, 0.8f32);
    let potential = |e: &MonitoringEnv| {
        let p = e.world().unwrap().body_state().position;
        let c = e.scene().clearance_m([p.x, p.y]) - e.vehicle().footprint_radius_m();
        -k * (margin - c).max(0.0)
    };
    let plain = Scene::builtin("env1").unwrap();
    let mut shaped = plain.clone();
    shaped.task.clearance_potential_per_m = k;
    shaped.task.clearance_potential_margin_m = margin;
    shaped.validate("clearance potential test").unwrap();
    let mut a = MonitoringEnv::new(plain, Domain::Air, VehicleParams::builtin());
    let mut b = MonitoringEnv::new(shaped.clone(), Domain::Air, VehicleParams::builtin());
    a.reset(3);
    b.reset(3);
    let ahead = Action {
        v_m_s: 0.5,
        w_rad_s: 0.0,
        climb_m_s: 0.0,
    };
    let (mut before, mut charged, mut shaped_steps) = (potential(&b), 0.0f32, 0);
    let start = before;
    let last = loop {
        let (ra, rb) = (a.step(ahead).unwrap(), b.step(ahead).unwrap());
        assert_eq!(bits(&ra.observation.values), bits(&rb.observation.values));
        let now = potential(&b);
        let paid = rb.reward - ra.reward;
        assert!(
            (paid - (now - before)).abs() < 1e-3,
            "step {}: paid {paid}, the potential moved {}",
            rb.info.step,
            now - before
        );
        shaped_steps += (paid < -1e-4) as usize;
        assert!(paid <= 1e-4, "driving at the wall is never paid");
        charged += paid;
        before = now;
        if ra.terminated || ra.truncated {
            assert_eq!(ra.terminated, rb.terminated);
            break rb;
        }
    };
    assert!(last.info.collided, "the straight run ends on the wall");
    assert!(shaped_steps >= 5, "charged over {shaped_steps} steps");
    // The sum telescopes, the collision keeping its potential: about -k (margin - 0).
    assert!((charged - (before - start)).abs() < 1e-2);
    assert!(before < -k * (margin - 0.05), "ended at {before}");
    // Turned round and driven away from that wall, it is paid back.
    let mut c = MonitoringEnv::new(shaped.clone(), Domain::Air, VehicleParams::builtin());
    let mut plain_c = MonitoringEnv::new(
        Scene::builtin("env1").unwrap(),
        Domain::Air,
        VehicleParams::builtin(),
    );
    c.reset(3);
    plain_c.reset(3);
    // Forwards until a third of the way into the margin, then turned round and out of it.
    let (mut reversing, mut paid_back, mut at_switch) = (false, 0.0f32, 0.0f32);
    let mut turn_steps = 0;
    for _ in 0..2000 {
        if !reversing && potential(&c) < -k * margin / 3.0 {
            (reversing, at_switch) = (true, potential(&c));
        }
        // A half turn on the spot at the yaw-rate bound (0.5 rad/s, 0.1 s steps), then ahead.
        let turning = reversing && turn_steps < 63;
        turn_steps += turning as usize;
        let act = Action {
            v_m_s: if turning { 0.0 } else { 0.5 },
            w_rad_s: if turning { 0.5 } else { 0.0 },
            climb_m_s: 0.0,
        };
        let (rp, rc) = (plain_c.step(act).unwrap(), c.step(act).unwrap());
        assert!(!rc.terminated, "it backs out before touching");
        if reversing {
            // Its momentum carries it closer for a few steps first: charged, then paid back.
            paid_back += rc.reward - rp.reward;
        }
        if potential(&c) == 0.0 && reversing {
            break;
        }
    }
    assert!(reversing && potential(&c) == 0.0, "it left the margin");
    assert!(
        (paid_back + at_switch).abs() < 1e-2 && paid_back > k * margin / 3.0,
        "paid back {paid_back} of {at_switch}"
    );
    // Off, nothing changes.
    let mut off = shaped.clone();
    off.task.clearance_potential_per_m = 0.0;
    let mut d = MonitoringEnv::new(off, Domain::Air, VehicleParams::builtin());
    a.reset(3);
    d.reset(3);
    for _ in 0..20 {
        let (ra, rd) = (a.step(ahead).unwrap(), d.step(ahead).unwrap());
        assert_eq!(ra.reward.to_bits(), rd.reward.to_bits());
    }
    // Refused by name: a negative margin, a non-finite rate, the 3-D task.
    let mut bad = shaped.clone();
    bad.task.clearance_potential_margin_m = -0.1;
    let err = bad.validate("t").unwrap_err().to_string();
    assert!(err.contains("clearance_potential_margin_m"), "{err}");
    let mut bad = shaped.clone();
    bad.task.clearance_potential_per_m = f32::NAN;
    let err = bad.validate("t").unwrap_err().to_string();
    assert!(err.contains("clearance_potential_per_m"), "{err}");
    let mut bad = shaped;
    bad.task.vertical = true;
    let err = bad.validate("t").unwrap_err().to_string();
    assert!(err.contains("clearance_potential_per_m"), "{err}");
}

/// `task.start_near_obstacles_fraction`: about that share of the episodes start at rest within
/// the band of an obstacle's surface (of the walls in Env 1), clear of everything else by the
/// band's low end, and the rest as before; the same seed gives the same start; off, every
/// start is the plain one, bit for bit; bad settings and the 3-D task are refused by name.
#[test]
fn starts_near_the_obstacles_come_in_their_share_and_band() {
    let band_m = [0.25f32, 0.6];
    let footprint_m = VehicleParams::builtin().footprint_radius_m();
    let plain = Scene::builtin("env2").unwrap();
    let mut near = plain.clone();
    near.task.start_near_obstacles_fraction = 0.5;
    [
        near.task.start_near_obstacles_min_m,
        near.task.start_near_obstacles_max_m,
    ] = band_m;
    near.validate("start near obstacles test").unwrap();
    let start_of = |e: &MonitoringEnv| {
        let p = e.world().unwrap().body_state().position;
        [p.x, p.y]
    };
    let mut a = MonitoringEnv::new(plain.clone(), Domain::Air, VehicleParams::builtin());
    let mut b = MonitoringEnv::new(near.clone(), Domain::Air, VehicleParams::builtin());
    let (trials, mut close) = (400u64, 0);
    for seed in 0..trials {
        let ob = b.reset(seed);
        let p = start_of(&b);
        let speed = ob.values[4];
        assert_eq!(speed, 0.0, "seed {seed}: starts at rest");
        let riser_m = near
            .obstacles
            .iter()
            .map(|o| o.signed_distance_m(p))
            .fold(f32::INFINITY, f32::min)
            - footprint_m;
        let everything_m = near.clearance_m(p) - footprint_m;
        if everything_m >= near.task.start_clearance_m - 1e-6 {
            // An ordinary start, where the coin said so.
            continue;
        }
        close += 1;
        assert!(
            (band_m[0]..=band_m[1]).contains(&riser_m) && everything_m >= band_m[0],
            "seed {seed}: {riser_m} m from a riser, {everything_m} m from everything"
        );
    }
    let share = close as f64 / trials as f64;
    assert!(
        (0.4..=0.6).contains(&share),
        "{close} of {trials} started close"
    );
    // The same seed, the same start.
    b.reset(17);
    let first = start_of(&b);
    b.reset(17);
    assert_eq!(bits(&first), bits(&start_of(&b)));
    // In a scene without obstacles the band is measured from the walls.
    let mut empty = Scene::builtin("env1").unwrap();
    empty.task.start_near_obstacles_fraction = 1.0;
    [
        empty.task.start_near_obstacles_min_m,
        empty.task.start_near_obstacles_max_m,
    ] = band_m;
    let mut e = MonitoringEnv::new(empty.clone(), Domain::Air, VehicleParams::builtin());
    for seed in 0..50 {
        e.reset(seed);
        let c = empty.clearance_m(start_of(&e)) - footprint_m;
        assert!(
            (band_m[0]..=band_m[1]).contains(&c),
            "seed {seed}: {c} m from a wall"
        );
    }
    // Off, every start is the plain one, bit for bit.
    let mut off = near.clone();
    off.task.start_near_obstacles_fraction = 0.0;
    let mut d = MonitoringEnv::new(off, Domain::Air, VehicleParams::builtin());
    for seed in 0..20 {
        a.reset(seed);
        d.reset(seed);
        assert_eq!(bits(&start_of(&a)), bits(&start_of(&d)), "seed {seed}");
    }
    // Refused by name: a share above 1, a band upside down, the 3-D task.
    let mut bad = near.clone();
    bad.task.start_near_obstacles_fraction = 1.5;
    let err = bad.validate("t").unwrap_err().to_string();
    assert!(err.contains("start_near_obstacles_fraction"), "{err}");
    let mut bad = near.clone();
    bad.task.start_near_obstacles_max_m = 0.2;
    bad.task.start_near_obstacles_min_m = 0.6;
    let err = bad.validate("t").unwrap_err().to_string();
    assert!(err.contains("start_near_obstacles_max_m"), "{err}");
    let mut bad = near.clone();
    bad.task.start_near_obstacles_min_m = -0.1;
    let err = bad.validate("t").unwrap_err().to_string();
    assert!(err.contains("start_near_obstacles_min_m"), "{err}");
    let mut bad = near;
    bad.task.vertical = true;
    let err = bad.validate("t").unwrap_err().to_string();
    assert!(err.contains("start_near_obstacles_fraction"), "{err}");
}
