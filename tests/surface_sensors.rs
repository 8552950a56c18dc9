//! The sensors at the water surface (a scene with `tank.water_level_m`): rays end there, each
//! sensor sees only from its own medium, the sonar's image shows the surface's echo, and the
//! task's observation takes its sectors from the sensor that can see.

use huauv::physics::VehicleParams;
use huauv::scene::{Domain, Scene};
use huauv::sensors::{
    CpuLidar, CpuSonar, CpuSonarImager, LidarSpec, RayScene, SensorPose, SonarImage,
    SonarImageModel, SonarSpec, cast_ray,
};
use huauv::task::{Action, MonitoringEnv, VecMonitoringEnv};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::{Quat, Vec3};

const LEVEL_M: f32 = 1.5;

fn crossing() -> Scene {
    Scene::builtin("crossing").expect("crossing scene")
}

/// The crossing scene's tank and risers with no water level: the same solids, no surface.
fn dry_twin() -> Scene {
    let mut scene = crossing();
    scene.tank.water_level_m = None;
    scene
}

/// Where a ray meets the plane z = level, in f64 (None when it does not, ahead of the origin).
fn plane_hit_f64(o: Vec3, d: Vec3) -> Option<f64> {
    let t = (LEVEL_M as f64 - o.z as f64) / d.z as f64;
    (t > 0.0 && t.is_finite()).then_some(t)
}

/// Against the same ray in the scene without a surface: a ray reads its solid hit when that
/// comes before the plane, and no return (the maximum range) when the plane comes first.
#[test]
fn a_ray_ends_at_the_surface_and_returns_nothing() {
    let (wet, dry) = (
        RayScene::from_scene(&crossing()),
        RayScene::from_scene(&dry_twin()),
    );
    assert_eq!(wet.water_level_m(), Some(LEVEL_M));
    let mut rng = ChaCha8Rng::seed_from_u64(37);
    let max = 10.0;
    let (mut ended, mut solid) = (0, 0);
    for _ in 0..20_000 {
        let o = Vec3::new(
            rng.random_range(-4.9..4.9),
            rng.random_range(-4.9..4.9),
            rng.random_range(0.05..3.4),
        );
        if !wet.is_free(o) {
            continue;
        }
        let d = Vec3::new(
            rng.random_range(-1.0..1.0f32),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        )
        .normalize();
        let through = cast_ray(&dry, o, d, max);
        let got = cast_ray(&wet, o, d, max);
        match plane_hit_f64(o, d) {
            // Far from a tie (1 mm), the plane decides.
            Some(t) if t + 1e-3 < through as f64 => {
                assert_eq!(got, max, "o {o} d {d}: the surface at {t} m comes first");
                ended += 1;
            }
            Some(t) if (t - through as f64).abs() <= 1e-3 => {}
            _ => {
                assert_eq!(got, through, "o {o} d {d}: a solid comes first");
                solid += 1;
            }
        }
    }
    assert!(ended > 3000 && solid > 3000, "{ended} ended, {solid} solid");
}

/// The LiDAR over the water: level, it sees what it sees in the dry tank (level beams never
/// meet the surface); pitched down, the beams that would reach the floor beyond the surface
/// return nothing; under water it sees nothing at all. The sonar likewise from above.
#[test]
fn each_sensor_sees_from_its_own_medium_only() {
    let (wet, dry) = (
        RayScene::from_scene(&crossing()),
        RayScene::from_scene(&dry_twin()),
    );
    let lidar = CpuLidar::new(LidarSpec::hokuyo_ust10lx());
    let sonar = CpuSonar::new(SonarSpec::paper());
    let scan = |scene: &RayScene, pose: &SensorPose| {
        let mut out = vec![0.0; 1081];
        lidar.scan(scene, pose, &mut out);
        out
    };
    let fan = |scene: &RayScene, pose: &SensorPose| {
        let mut out = vec![0.0; 256];
        sonar.first_returns(scene, pose, &mut out);
        out
    };

    let level = SensorPose::level(0.0, 0.0, 2.5, 0.3);
    assert_eq!(scan(&wet, &level), scan(&dry, &level));

    // Pitched 17 deg nose down (the crossing controller's largest tilt in air) at 1 m above
    // the surface: straight ahead, the surface is 1 / sin(17 deg) = 3.4 m off, the floor 8.6 m.
    let pitched = SensorPose {
        position: Vec3::new(-4.0, 0.0, 2.5),
        rotation: Quat::from_rotation_y(17f32.to_radians()),
    };
    let (wet_scan, dry_scan) = (scan(&wet, &pitched), scan(&dry, &pitched));
    let ahead = 540;
    let floor_m = 2.5 / 17f32.to_radians().sin();
    assert!(
        (dry_scan[ahead] - floor_m).abs() < 1e-3,
        "{}",
        dry_scan[ahead]
    );
    assert_eq!(wet_scan[ahead], 10.0);

    let under = SensorPose::level(0.0, 0.0, 0.75, 0.3);
    assert!(scan(&wet, &under).iter().all(|&r| r == 10.0));
    assert!(scan(&dry, &under).iter().any(|&r| r < 10.0));
    assert!(fan(&wet, &level).iter().all(|&r| r == 20.0));
    // From below, the sonar's upper rays end on the surface: its first returns are never
    // nearer than the dry tank's, and the same where no ray reaches the surface first.
    let (wet_fan, dry_fan) = (fan(&wet, &under), fan(&dry, &under));
    assert!(wet_fan.iter().zip(&dry_fan).all(|(w, d)| w >= d));
    assert!(wet_fan.iter().any(|&r| r < 20.0));
}

/// The sonar's image from 0.75 m under the surface shows the surface: a beam looking across
/// the open tank to the far wall (9.5 m off) gets echoes from where its upper rays meet the
/// surface (from 0.75 m / sin(7.5 deg) = 5.7 m on), which the dry tank's image does not have,
/// and the wall gets fewer of them.
#[test]
fn the_sonar_image_shows_the_surface_as_a_reflector() {
    let (wet, dry) = (
        RayScene::from_scene(&crossing()),
        RayScene::from_scene(&dry_twin()),
    );
    let spec = SonarSpec::paper();
    let imager = CpuSonarImager::new(spec, SonarImageModel::paper(5).noiseless());
    // Looking along +x at y = 0, between the risers.
    let pose = SensorPose::level(-4.5, 0.0, LEVEL_M - 0.75, 0.0);
    let render = |scene: &RayScene| {
        let mut image = SonarImage::new(&spec);
        imager.render(scene, &pose, 0, &mut image);
        image
    };
    let (wet_image, dry_image) = (render(&wet), render(&dry));
    let beam = spec.beams / 2;
    let row =
        |image: &SonarImage| image.intensity[beam * spec.bins..(beam + 1) * spec.bins].to_vec();
    let bin_of = |m: f32| (m * spec.bins as f32 / spec.max_range_m) as usize;
    let (wet_row, dry_row) = (row(&wet_image), row(&dry_image));
    // Short of the surface's nearest echo both rows are the same floor echoes.
    let first = bin_of(0.75 / 7.5f32.to_radians().sin()) - 2;
    assert_eq!(wet_row[..first], dry_row[..first]);
    // Between there and the wall the surface adds its echoes to the floor's.
    let wall = bin_of(9.5);
    let span = first..wall - 3;
    assert!(
        wet_row[span.clone()]
            .iter()
            .zip(&dry_row[span.clone()])
            .all(|(w, d)| w >= d)
    );
    let extra: f32 = span.map(|b| wet_row[b] - dry_row[b]).sum();
    assert!(extra > 0.0, "no surface echo");
    // The wall is hit only by the rays that stay under the surface until it.
    let around = |r: &[f32]| r[wall - 3..(wall + 3).min(spec.bins)].iter().sum::<f32>();
    assert!(around(&dry_row) > around(&wet_row) && around(&wet_row) > 0.0);

    // From above the surface the sonar sees nothing.
    let above = SensorPose::level(0.0, 0.0, LEVEL_M + 0.5, 0.0);
    let mut image = SonarImage::new(&spec);
    imager.render(&wet, &above, 0, &mut image);
    assert!(image.intensity.iter().all(|&v| v == 0.0));
    assert!(image.first_return_m.iter().all(|&r| r == spec.max_range_m));
}

/// The task in the crossing scene: the start medium's sensor takes the observation's sectors
/// (the LiDAR's 1081 beams in air, the sonar's 256 under water), and the batched env, which
/// senses each medium's envs in one call, steps as the single envs do.
#[test]
fn the_task_senses_with_the_sensor_of_the_medium_it_is_in() {
    let vehicle = VehicleParams::builtin();
    for (domain, beams) in [(Domain::Air, 1081), (Domain::Water, 256)] {
        let mut env = MonitoringEnv::new(crossing(), domain, vehicle.clone());
        env.reset(3);
        assert_eq!(env.sensing_medium(), domain);
        assert_eq!(env.medium_now(), domain);
        assert_eq!(env.ranges_m().len(), beams);
        assert_eq!(env.beam_angles_rad().len(), beams);

        let n = 3;
        let mut venv = VecMonitoringEnv::new(
            crossing(),
            domain,
            vehicle.clone(),
            n,
            huauv::sensors::bulk::BackendChoice::Cpu,
        )
        .unwrap();
        let seeds: Vec<u64> = (0..n as u64).collect();
        let mut singles: Vec<MonitoringEnv> = (0..n)
            .map(|_| MonitoringEnv::new(crossing(), domain, vehicle.clone()))
            .collect();
        let batched = venv.reset(&seeds).unwrap();
        for (k, env) in singles.iter_mut().enumerate() {
            assert_eq!(env.reset(seeds[k]).values, batched[k].values);
        }
        for step in 0..40 {
            let actions: Vec<Action> = (0..n)
                .map(|k| Action {
                    v_m_s: 0.2 + 0.05 * k as f32,
                    w_rad_s: 0.3 * ((step + k) as f32).sin(),
                    climb_m_s: 0.0,
                })
                .collect();
            let batched = venv.step(&actions).unwrap();
            for (k, env) in singles.iter_mut().enumerate() {
                let single = env.step(actions[k]);
                match (single, &batched[k]) {
                    (Ok(a), Ok(b)) => {
                        assert_eq!(a.observation.values, b.observation.values);
                        assert_eq!(a.reward, b.reward);
                    }
                    (Err(_), Err(_)) => {}
                    (a, b) => panic!("step {step} env {k}: {a:?} vs {b:?}"),
                }
            }
        }
    }
}
