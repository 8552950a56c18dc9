//! The 3-D task (`task.vertical`): the climb set-point, the vertical observation block, the
//! sensor changing with the medium through the surface, targets on 3-D paths and visits in
//! 3-D; and the 2-D task, which holds its height, left as it was.

use huauv::physics::VehicleParams;
use huauv::rng;
use huauv::scene::{Domain, Scene};
use huauv::targets::{TargetSet, Visit};
use huauv::task::{Action, MonitoringEnv, Observation, VERTICAL_CLEARANCE_M};
use rapier3d::glamx::Vec2;

fn crossing(vertical: bool) -> Scene {
    let mut scene = Scene::builtin("crossing").expect("crossing scene");
    scene.task.vertical = vertical;
    scene
}

fn act(v: f32, w: f32, climb: f32) -> Action {
    Action {
        v_m_s: v,
        w_rad_s: w,
        climb_m_s: climb,
    }
}

fn height_m(env: &MonitoringEnv) -> f32 {
    env.world().expect("episode").body_state().position.z
}

#[test]
fn the_2d_task_holds_its_height_and_clamps_a_climb() {
    let mut env = MonitoringEnv::new(crossing(false), Domain::Air, VehicleParams::builtin());
    assert_eq!(env.action_len(), 2);
    let obs = env.reset(1);
    assert_eq!(obs.values.len(), env.observation_len());
    assert!(obs.vertical().is_empty());
    for _ in 0..50 {
        let r = env.step(act(0.0, 0.0, 0.4)).unwrap();
        assert!(
            r.info.action_clamped,
            "a climb is out of the 2-D task's bounds"
        );
    }
    assert!((height_m(&env) - 2.5).abs() < 0.1, "{}", height_m(&env));
}

/// From the air start (1 m above the surface) the vehicle dives to the floor's clearance and
/// climbs back: the sensor is the LiDAR above the surface and the sonar below it, the
/// observation's vertical block says so, and every observation lies in the declared bounds.
#[test]
fn the_3d_task_dives_and_climbs_through_the_surface_sensing_by_medium() {
    let scene = crossing(true);
    let planar_len = Observation::len_for(3, scene.task.range_sectors);
    let mut env = MonitoringEnv::new(scene.clone(), Domain::Air, VehicleParams::builtin());
    assert_eq!(env.action_len(), 3);
    assert_eq!(env.observation_len(), planar_len + 4 + 3);
    let (low, high) = env.observation_bounds();
    let obs = env.reset(2);
    assert_eq!(obs.values.len(), env.observation_len());
    assert_eq!(obs.sectors().len(), scene.task.range_sectors);
    assert_eq!(obs.vertical().len(), 7);
    assert_eq!(obs.vertical()[3], 0.0, "starts in air");

    let in_bounds = |obs: &Observation, k: usize| {
        for (i, v) in obs.values.iter().enumerate() {
            assert!(
                (low[i]..=high[i]).contains(v),
                "step {k}: value {i} = {v} outside [{}, {}]",
                low[i],
                high[i]
            );
        }
    };
    let (mut went_under, mut deepest) = (false, f32::INFINITY);
    for k in 0..140 {
        let r = env.step(act(0.0, 0.0, -0.4)).unwrap();
        assert!(!r.terminated, "step {k}: {:?}", r.info);
        in_bounds(&r.observation, k);
        let z = height_m(&env);
        deepest = deepest.min(z);
        let held = env.held_height_m().expect("episode");
        assert!(
            (held - z).abs() <= 0.3 + 1e-4,
            "step {k}: held {held} leads z {z}"
        );
        let under = env.sensing_medium() == Domain::Water;
        assert_eq!(
            under,
            z < 1.5,
            "step {k}: the sensor is the medium's (z {z})"
        );
        assert_eq!(r.observation.vertical()[3], if under { 1.0 } else { 0.0 });
        assert_eq!(env.ranges_m().len(), if under { 256 } else { 1081 });
        let block = r.observation.vertical();
        assert_eq!(block[0], z / scene.tank.height_m);
        assert_eq!(block[1], (z - 1.5) / scene.tank.height_m);
        went_under |= under;
    }
    assert!(went_under);
    // The held height stops at the floor's clearance, and the hull stays well off the floor.
    let half = VehicleParams::builtin().body.half_extents_m[2];
    assert_eq!(env.held_height_m(), Some(half + VERTICAL_CLEARANCE_M));
    assert!(
        (deepest - (half + VERTICAL_CLEARANCE_M)).abs() < 0.1,
        "deepest {deepest}"
    );
    for k in 0..200 {
        let r = env.step(act(0.0, 0.0, 0.4)).unwrap();
        assert!(!r.terminated, "step {k}: {:?}", r.info);
        in_bounds(&r.observation, 140 + k);
    }
    assert_eq!(env.sensing_medium(), Domain::Air);
    assert_eq!(env.ranges_m().len(), 1081);
    // And up at the wall top's clearance, not above the walls.
    let top = scene.tank.height_m - half - VERTICAL_CLEARANCE_M;
    assert!((height_m(&env) - top).abs() < 0.1, "{}", height_m(&env));
}

#[test]
fn targets_on_3d_paths_stay_in_their_bands_and_keep_their_planar_paths() {
    let with = crossing(true).targets;
    let mut without = with.clone();
    without.heights_m.clear();
    let sample = |config| TargetSet::sample(config, 0.01, &mut rng::stream(9, "targets"));
    let (mut a, mut b) = (sample(&with), sample(&without));
    assert_eq!(a.sigma, b.sigma);
    assert!(b.targets.iter().all(|t| t.height_m.is_none()));
    let mut range = vec![(f32::INFINITY, f32::NEG_INFINITY); 3];
    for _ in 0..3000 {
        a.advance(0.1);
        b.advance(0.1);
        for (i, (ta, tb)) in a.targets.iter().zip(&b.targets).enumerate() {
            assert_eq!(ta.position_m, tb.position_m);
            let z = ta.height_m.expect("a 3-D path");
            let [lo, hi] = with.heights_m[i % 2];
            assert!((lo - 1e-5..=hi + 1e-5).contains(&z), "target {i} at {z}");
            range[i] = (range[i].0.min(z), range[i].1.max(z));
        }
    }
    // Two under water and one in air, each moving through most of its band.
    for (i, (lo, hi)) in range.iter().enumerate() {
        let [band_lo, band_hi] = with.heights_m[i % 2];
        assert!(
            hi - lo > 0.8 * (band_hi - band_lo),
            "target {i}: {lo}..{hi}"
        );
        assert_eq!(
            *hi < 1.5,
            i % 2 == 0,
            "target {i} is on its side of the surface"
        );
    }
}

#[test]
fn visits_are_in_3d_in_the_3d_task() {
    let config = crossing(true).targets;
    let mut set = TargetSet::sample(&config, 0.01, &mut rng::stream(3, "targets"));
    set.sigma = vec![0.5; 3];
    let t = &set.targets[0];
    let (xy, z) = (t.position_m, t.height_m.unwrap());
    let mut visits: Vec<Visit> = Vec::new();
    // Right above it, 1.2 m higher: out of reach in 3-D, a visit in the floor plane.
    set.update_uncertainty(xy, Some(z + 1.2), 1.0, 0.0, &mut visits);
    assert!(visits.iter().all(|v| v.target != 0));
    set.update_uncertainty(xy, Some(z + 0.6), 1.0, 0.0, &mut visits);
    assert!(visits.iter().any(|v| v.target == 0));
    set.sigma[0] = 0.5;
    set.update_uncertainty(xy + Vec2::new(0.0, 0.0), None, 1.0, 0.0, &mut visits);
    assert!(visits.iter().any(|v| v.target == 0));
}

/// Bug2 and the oracle plan in the floor plane and dive or surface to their target's height
/// on the way: from either start they visit all three targets, two under water and one in air,
/// crossing the surface to do so, and do not collide.
#[test]
fn bug2_and_the_oracle_dive_and_surface_to_visit_targets_on_both_sides() {
    let scene = crossing(true);
    for policy in ["bug2", "oracle"] {
        for domain in [Domain::Air, Domain::Water] {
            let mut env = MonitoringEnv::new(scene.clone(), domain, VehicleParams::builtin());
            let mut p = huauv::agents::policy_by_name(policy, &scene.task).unwrap();
            p.reset(5);
            let mut obs = env.reset(5);
            let (mut crossings, mut medium) = (0, env.sensing_medium());
            for _ in 0..3000 {
                let a = p.act_privileged(&obs, &env);
                let r = env.step(a).unwrap();
                assert!(!r.terminated, "{policy} {domain}: {:?}", r.info);
                obs = r.observation;
                if env.sensing_medium() != medium {
                    crossings += 1;
                    medium = env.sensing_medium();
                }
            }
            let stats = env.stats().unwrap();
            // The statistics count the same crossings (the centre through the surface).
            assert_eq!(stats.crossings, crossings);
            assert!(stats.crossing_time_s > 0.0);
            let visits = &stats.visits;
            assert!(
                visits.iter().all(|&v| v > 0),
                "{policy} {domain}: visits {visits:?}"
            );
            assert!(crossings >= 2, "{policy} {domain}: {crossings} crossings");
        }
    }
}

/// `huauv eval --scenes crossing3d,env1`: the crossing cell's trials carry their surface
/// crossings and the time spent crossing, the one-medium cell's are empty there.
#[test]
fn eval_of_the_crossing3d_cell_writes_its_crossings() {
    let out = std::env::temp_dir().join(format!("huauv-task3d-eval-{}", std::process::id()));
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_huauv"))
        .args(["eval", "--scenes", "crossing3d,env1", "--domains", "water"])
        .args(["--policy", "bug2", "--trials", "2", "--horizon", "3000"])
        .arg("--out")
        .arg(&out)
        .arg("--force")
        .output()
        .expect("huauv runs");
    assert!(status.status.success(), "{status:?}");
    let records = huauv::eval::report::read_trials_csv(&out.join("trials.csv")).unwrap();
    assert_eq!(records.len(), 4);
    for r in &records {
        match r.scene.as_str() {
            "crossing3d" => {
                let (n, t) = r.crossings.expect("a crossing cell");
                assert!(n >= 1 && t > 0.0, "{r:?}");
            }
            _ => assert_eq!(r.crossings, None),
        }
    }
    std::fs::remove_dir_all(&out).ok();
}

/// In the 3-D task the approach shaping measures the distance in 3-D: climbing towards the
/// pursued target's height earns more than climbing away from it, the plane's motion alike.
#[test]
fn the_3d_tasks_approach_shaping_counts_the_height() {
    let mut scene = Scene::builtin("crossing3d").unwrap();
    scene.task.approach_reward_per_m = 2.0;
    scene.task.approach_discount = 1.0;
    let run = |towards: bool| {
        let mut env = MonitoringEnv::new(scene.clone(), Domain::Air, VehicleParams::builtin());
        let obs = env.reset(5);
        let pursued = (0..3).find(|&i| obs.target(i).pursued).unwrap();
        let dz = obs.vertical()[Observation::VERTICAL_VEHICLE_LEN + pursued];
        let climb = if towards {
            0.4 * dz.signum()
        } else {
            -0.4 * dz.signum()
        };
        (0..10)
            .map(|_| env.step(act(0.0, 0.0, climb)).unwrap().reward)
            .sum::<f32>()
    };
    let (towards, away) = (run(true), run(false));
    assert!(towards > away + 0.5, "towards {towards}, away {away}");
}
