//! Sensor geometry against hand-computed hits, an f64 reference and parry's exact ray casts.

use std::f32::consts::{FRAC_PI_2, FRAC_PI_4};

use huauv::scene::Scene;
use huauv::sensors::{
    CpuLidar, CpuSonar, LidarSpec, RayScene, SectorMap, SensorPose, SonarSpec, cast_ray,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::{Mat3, Quat, Vec3};
use rapier3d::parry::math::Pose;
use rapier3d::parry::query::{Ray, RayCast};
use rapier3d::parry::shape::{Cuboid, TriMesh};

const DEG: f32 = std::f32::consts::PI / 180.0;

/// A 10 m x 10 m x 3.5 m tank with the given `[[obstacles]]` tables.
fn tank_with(obstacles: &str) -> Scene {
    let text = format!(
        "name = \"test\"\n[tank]\nsize_x_m = 10.0\nsize_y_m = 10.0\nheight_m = 3.5\n{obstacles}"
    );
    Scene::from_toml_str(&text, "test").expect("test scene is valid")
}

/// Yawed boxes and cylinders, two of them short enough for the sensors to look down on.
fn mixed_scene() -> Scene {
    tank_with(
        "[[obstacles]]\nshape = \"box\"\ncenter_m = [1.5, -2.0]\nhalf_extents_m = [1.2, 0.4]\n\
         yaw_rad = 0.6\n\
         [[obstacles]]\nshape = \"box\"\ncenter_m = [-2.5, 2.0]\nhalf_extents_m = [0.5, 0.8]\n\
         yaw_rad = -0.3\nheight_m = 1.0\n\
         [[obstacles]]\nshape = \"cylinder\"\ncenter_m = [2.5, 2.5]\nradius_m = 0.6\n\
         height_m = 2.0\n\
         [[obstacles]]\nshape = \"cylinder\"\ncenter_m = [-2.0, -2.5]\nradius_m = 0.3\n",
    )
}

fn env(name: &str) -> (Scene, RayScene) {
    let scene = Scene::builtin(name).expect("builtin scene");
    let rays = RayScene::from_scene(&scene);
    (scene, rays)
}

fn assert_close(got: f32, want: f64, tol: f64, what: &str) {
    assert!(
        (got as f64 - want).abs() <= tol,
        "{what}: got {got}, want {want} (error {:e}, tolerance {tol:e})",
        (got as f64 - want).abs()
    );
}

fn lidar_scan(lidar: &CpuLidar, scene: &RayScene, pose: &SensorPose) -> Vec<f32> {
    let mut out = vec![f32::NAN; lidar.spec().beams];
    lidar.scan(scene, pose, &mut out);
    out
}

// ---------------------------------------------------------------------------------------------
// Hand-computed hits
// ---------------------------------------------------------------------------------------------

#[test]
fn centre_of_empty_tank_hits_walls_at_half_size() {
    let (_, rays) = env("env1");
    let o = Vec3::new(0.0, 0.0, 1.5);
    assert_eq!(cast_ray(&rays, o, Vec3::X, 10.0), 5.0);
    assert_eq!(cast_ray(&rays, o, -Vec3::X, 10.0), 5.0);
    assert_eq!(cast_ray(&rays, o, Vec3::Y, 10.0), 5.0);
    assert_eq!(cast_ray(&rays, o, -Vec3::Y, 10.0), 5.0);
    assert_eq!(cast_ray(&rays, o, -Vec3::Z, 10.0), 1.5);

    let lidar = CpuLidar::new(LidarSpec::hokuyo_ust10lx());
    let scan = lidar_scan(&lidar, &rays, &SensorPose::level(0.0, 0.0, 1.5, 0.0));
    assert_eq!(scan[540], 5.0, "beam 540 is the heading");
}

#[test]
fn lidar_beam_layout() {
    let spec = LidarSpec::hokuyo_ust10lx();
    assert_eq!(spec.beams, 1081);
    assert_eq!(spec.max_range_m, 10.0);
    assert_eq!(spec.beam_angle_rad(540), 0.0);
    assert_close(
        spec.beam_angle_rad(0),
        (-135.0f64).to_radians(),
        1e-6,
        "beam 0",
    );
    assert_close(
        spec.beam_angle_rad(1080),
        135.0f64.to_radians(),
        1e-6,
        "beam 1080",
    );
    assert_eq!(spec.beam_angle_rad(0), -spec.beam_angle_rad(1080));
    for i in [1, 100, 700, 1079] {
        let want = (-135.0 + 0.25 * i as f64).to_radians();
        assert_close(spec.beam_angle_rad(i), want, 1e-6, "0.25 deg spacing");
    }
    let lidar = CpuLidar::new(spec);
    assert_eq!(lidar.beam_angles_rad().len(), 1081);
    assert_eq!(lidar.beam_angles_rad()[1080], spec.beam_angle_rad(1080));
}

#[test]
fn lidar_beams_point_where_their_angles_say() {
    // From (2, 1) the four walls are 3 (+x), 7 (-x), 4 (+y) and 6 (-y) m away, so every
    // diagonal and axis beam has a distinct range.
    let (_, rays) = env("env1");
    let lidar = CpuLidar::new(LidarSpec::hokuyo_ust10lx());
    let s2 = std::f64::consts::SQRT_2;
    let scan = lidar_scan(&lidar, &rays, &SensorPose::level(2.0, 1.0, 1.5, 0.0));
    assert_close(
        scan[0],
        6.0 * s2,
        1e-5,
        "beam 0 at -135 deg (right, behind)",
    );
    assert_close(scan[180], 6.0, 1e-5, "beam 180 at -90 deg (right)");
    assert_close(scan[360], 3.0 * s2, 1e-5, "beam 360 at -45 deg");
    assert_eq!(scan[540], 3.0, "beam 540 straight ahead");
    assert_close(scan[900], 4.0, 1e-5, "beam 900 at +90 deg (left)");
    assert_close(
        scan[1080],
        4.0 * s2,
        1e-5,
        "beam 1080 at +135 deg (left, behind)",
    );

    // Turned to face +y, the heading beam looks at the +y wall and beam 180 at +x.
    let scan = lidar_scan(&lidar, &rays, &SensorPose::level(2.0, 1.0, 1.5, FRAC_PI_2));
    assert_close(scan[540], 4.0, 1e-5, "heading +y");
    assert_close(scan[180], 3.0, 1e-5, "right of +y is +x");
    assert_close(scan[900], 7.0, 1e-5, "left of +y is -x");
}

#[test]
fn cylinder_straight_ahead_is_hit_at_centre_distance_minus_radius() {
    let rays = RayScene::from_scene(&tank_with(
        "[[obstacles]]\nshape = \"cylinder\"\ncenter_m = [3.0, 0.0]\nradius_m = 0.5\n",
    ));
    assert_eq!(
        cast_ray(&rays, Vec3::new(0.0, 0.0, 1.5), Vec3::X, 10.0),
        2.5
    );
    let lidar = CpuLidar::new(LidarSpec::hokuyo_ust10lx());
    let scan = lidar_scan(&lidar, &rays, &SensorPose::level(0.0, 0.0, 1.5, 0.0));
    assert_eq!(scan[540], 2.5);

    // Env 2: the riser at (2.5, 2.5), r = 0.3, seen along the diagonal.
    let (_, rays) = env("env2");
    let want = 2.5 * std::f64::consts::SQRT_2 - 0.3;
    let scan = lidar_scan(&lidar, &rays, &SensorPose::level(0.0, 0.0, 1.5, FRAC_PI_4));
    assert_close(scan[540], want, 1e-5, "env2 riser, LiDAR");
    let d = Vec3::new(1.0, 1.0, 0.0).normalize();
    assert_close(
        cast_ray(&rays, Vec3::new(0.0, 0.0, 1.5), d, 10.0),
        want,
        1e-5,
        "cast_ray",
    );
}

#[test]
fn yawed_box_and_caps() {
    // A box 2 m x 1 m turned by 90 deg (so 1 m along x, 2 m along y), 1 m tall, at (3, 0).
    let rays = RayScene::from_scene(&tank_with(
        "[[obstacles]]\nshape = \"box\"\ncenter_m = [3.0, 0.0]\nhalf_extents_m = [1.0, 0.5]\n\
         yaw_rad = 1.5707963267948966\nheight_m = 1.0\n",
    ));
    let o = Vec3::new(0.0, 0.0, 0.5);
    assert_close(
        cast_ray(&rays, o, Vec3::X, 10.0),
        2.5,
        1e-6,
        "box face at x = 2.5",
    );
    assert_close(
        cast_ray(&rays, Vec3::new(3.0, -4.0, 0.5), Vec3::Y, 10.0),
        3.0,
        1e-6,
        "box face at y = -1",
    );
    // Above the box: the level ray passes over it to the wall; straight down lands on the cap.
    let above = Vec3::new(3.0, 0.5, 1.5);
    assert_eq!(
        cast_ray(&rays, Vec3::new(0.0, 0.0, 1.5), Vec3::X, 10.0),
        5.0
    );
    assert_close(cast_ray(&rays, above, -Vec3::Z, 10.0), 0.5, 1e-6, "box cap");
    // A slanted ray from above onto the cap: from (2, 0, 1.5) along (1, 0, -0.8) it passes
    // the face x = 2.5 at z = 1.1, over the box, and comes down on the cap at x = 2.625.
    let d = Vec3::new(1.0, 0.0, -0.8).normalize();
    let t = cast_ray(&rays, Vec3::new(2.0, 0.0, 1.5), d, 10.0);
    assert_close(
        t,
        0.5 / 0.8 * (1.0f64 + 0.64).sqrt(),
        1e-5,
        "slanted onto the cap",
    );

    // A short cylinder's cap.
    let rays = RayScene::from_scene(&tank_with(
        "[[obstacles]]\nshape = \"cylinder\"\ncenter_m = [-2.0, 1.0]\nradius_m = 0.4\n\
         height_m = 2.0\n",
    ));
    assert_close(
        cast_ray(&rays, Vec3::new(-2.1, 1.1, 3.0), -Vec3::Z, 10.0),
        1.0,
        1e-6,
        "cylinder cap",
    );
}

#[test]
fn origins_above_the_open_top() {
    let (_, rays) = env("env1");
    // Down through the open top onto the floor.
    assert_close(
        cast_ray(&rays, Vec3::new(1.0, 1.0, 5.0), -Vec3::Z, 10.0),
        5.0,
        1e-6,
        "floor",
    );
    // Outside the footprint the wall's top is solid.
    assert_close(
        cast_ray(&rays, Vec3::new(6.0, 0.0, 5.0), -Vec3::Z, 10.0),
        1.5,
        1e-6,
        "wall top",
    );
    // Up and away: nothing.
    assert_eq!(
        cast_ray(&rays, Vec3::new(0.0, 0.0, 5.0), Vec3::Z, 10.0),
        10.0
    );
    // A LiDAR above the walls sees nothing level.
    let lidar = CpuLidar::new(LidarSpec::hokuyo_ust10lx());
    let scan = lidar_scan(&lidar, &rays, &SensorPose::level(0.0, 0.0, 4.0, 0.3));
    assert!(scan.iter().all(|&r| r == 10.0));
}

#[test]
fn origins_inside_solids_read_zero() {
    let (_, rays) = env("env2");
    for p in [
        Vec3::new(2.5, 2.5, 1.0),  // inside a riser
        Vec3::new(2.5, 2.8, 1.0),  // on its surface
        Vec3::new(0.0, 0.0, -0.1), // below the floor
        Vec3::new(5.5, 0.0, 1.0),  // inside a wall
        Vec3::new(f32::NAN, 0.0, 1.0),
    ] {
        assert!(!rays.is_free(p), "{p:?} is not free");
        assert_eq!(cast_ray(&rays, p, Vec3::X, 10.0), 0.0, "{p:?}");
    }
    assert!(rays.is_free(Vec3::new(0.0, 0.0, 1.0)));
    let lidar = CpuLidar::new(LidarSpec::hokuyo_ust10lx());
    let scan = lidar_scan(&lidar, &rays, &SensorPose::level(2.5, 2.5, 1.0, 0.0));
    assert!(scan.iter().all(|&r| r == 0.0));
    let sonar = CpuSonar::new(SonarSpec::paper());
    let mut out = vec![f32::NAN; 256];
    sonar.first_returns(&rays, &SensorPose::level(2.5, 2.5, 1.0, 0.0), &mut out);
    assert!(out.iter().all(|&r| r == 0.0));
}

#[test]
fn no_return_reads_exactly_max_range() {
    let (_, rays) = env("env2");
    // Straight up out of the open tank.
    assert_eq!(
        cast_ray(&rays, Vec3::new(0.0, 0.0, 1.5), Vec3::Z, 20.0),
        20.0
    );
    // Every wall is at least 5 m from the centre: a 3 m LiDAR reads 3 m on every beam that
    // misses the risers (3.2 m away on the diagonals).
    let lidar = CpuLidar::new(LidarSpec {
        max_range_m: 3.0,
        ..LidarSpec::hokuyo_ust10lx()
    });
    let (_, empty) = env("env1");
    let scan = lidar_scan(&lidar, &empty, &SensorPose::level(0.0, 0.0, 1.5, 0.4));
    assert!(scan.iter().all(|&r| r == 3.0));
    let scan = lidar_scan(&lidar, &rays, &SensorPose::level(0.0, 0.0, 1.5, 0.4));
    assert!(scan.iter().all(|&r| r == 3.0));
    // A sonar looking straight up sees nothing; nothing is ever NaN or infinite.
    let sonar = CpuSonar::new(SonarSpec::paper());
    let mut out = vec![f32::NAN; 256];
    let up = SensorPose {
        position: Vec3::new(0.0, 0.0, 1.5),
        rotation: Quat::from_rotation_y(-FRAC_PI_2),
    };
    sonar.first_returns(&rays, &up, &mut out);
    assert!(out.iter().all(|&r| r == 20.0), "{out:?}");
    // Degenerate directions still give the max range.
    assert_eq!(
        cast_ray(&rays, Vec3::new(0.0, 0.0, 1.5), Vec3::ZERO, 7.0),
        7.0
    );
    assert_eq!(
        cast_ray(&rays, Vec3::new(0.0, 0.0, 1.5), Vec3::NAN, 7.0),
        7.0
    );
}

#[test]
fn pitched_lidar_hits_the_floor() {
    let (_, rays) = env("env1");
    let lidar = CpuLidar::new(LidarSpec::hokuyo_ust10lx());
    let z = 1.5f64;
    for (pitch_deg, yaw) in [(30.0f32, 0.0f32), (30.0, 0.7), (50.0, -2.0)] {
        let pitch = pitch_deg * DEG;
        // Positive rotation about the sensor's y (left) axis tips its x axis down.
        let pose = SensorPose {
            position: Vec3::new(0.0, 0.0, z as f32),
            rotation: Quat::from_rotation_z(yaw) * Quat::from_rotation_y(pitch),
        };
        let scan = lidar_scan(&lidar, &rays, &pose);
        let sp = (pitch as f64).sin();
        assert_close(scan[540], z / sp, 1e-5, "heading beam on the floor");
        // Beams within 45 deg of the heading land on the floor inside the walls too.
        let beams = scan.iter().zip(lidar.beam_angles_rad()).enumerate();
        for (i, (&got, &a)) in beams.take(721).skip(360) {
            let want = z / (sp * (a as f64).cos());
            assert_close(got, want, 1e-4, &format!("beam {i}"));
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Accuracy on grazing rays
// ---------------------------------------------------------------------------------------------

/// Entry distance of an xy-ray into a circle, in f64 (`None` when it misses or starts inside).
fn circle_entry_f64(o: [f64; 2], d: [f64; 2], c: [f64; 2], r: f64) -> Option<f64> {
    let (ocx, ocy) = (c[0] - o[0], c[1] - o[1]);
    let a = d[0] * d[0] + d[1] * d[1];
    let b = ocx * d[0] + ocy * d[1];
    let cc = ocx * ocx + ocy * ocy - r * r;
    let disc = b * b - a * cc;
    (disc >= 0.0 && cc > 0.0 && b > 0.0).then(|| (b - disc.sqrt()) / a)
}

#[test]
fn grazing_cylinder_hits_match_f64() {
    // Env 2's riser at (2.5, 2.5), alone so that no other riser is in the way.
    let (cx, cy, r) = (2.5f32, 2.5f32, 0.3f32);
    let rays = RayScene::from_scene(&tank_with(
        "[[obstacles]]\nshape = \"cylinder\"\ncenter_m = [2.5, 2.5]\nradius_m = 0.3\n",
    ));
    let mut worst = 0.0f64;
    // Arbitrary directions through cast_ray: origins at several distances and bearings, rays
    // passing the axis at r (1 - 1e-4) on either side.
    for &dist in &[0.8f64, 2.0, 4.0, 6.5] {
        for k in 0..12 {
            let bearing = 3.0 + 0.1 * k as f64; // from the riser to the origin, pointing into the tank
            let o = [
                cx as f64 + dist * bearing.cos(),
                cy as f64 + dist * bearing.sin(),
            ];
            for side in [-1.0f64, 1.0] {
                let h = r as f64 * (1.0 - 1e-4);
                let back = (bearing + std::f64::consts::PI) + side * (h / dist).asin();
                let d32 = Vec3::new(back.cos() as f32, back.sin() as f32, 0.0);
                let o32 = Vec3::new(o[0] as f32, o[1] as f32, 1.5);
                let want = circle_entry_f64(
                    [o32.x as f64, o32.y as f64],
                    [d32.x as f64, d32.y as f64],
                    [cx as f64, cy as f64],
                    r as f64,
                )
                .expect("the reference ray grazes the riser");
                let got = cast_ray(&rays, o32, d32, 20.0);
                worst = worst.max((got as f64 - want).abs());
                assert_close(got, want, 1e-4, &format!("dist {dist}, bearing {bearing}"));
            }
        }
    }
    // The LiDAR's level fast path: exact +x direction (identity pose, single beam), origins
    // offset so the ray passes the axis at r (1 - 1e-4).
    let lidar = CpuLidar::new(LidarSpec {
        beams: 1,
        fov_rad: 0.0,
        max_range_m: 20.0,
    });
    for &dist in &[0.8f32, 2.0, 4.0, 7.0] {
        for side in [-1.0f32, 1.0] {
            let oy = cy + side * r * (1.0 - 1e-4);
            let pose = SensorPose::level(cx - dist, oy, 1.5, 0.0);
            let mut out = [0.0f32];
            lidar.scan(&rays, &pose, &mut out);
            let want = circle_entry_f64(
                [(cx - dist) as f64, oy as f64],
                [1.0, 0.0],
                [cx as f64, cy as f64],
                r as f64,
            )
            .expect("grazes");
            worst = worst.max((out[0] as f64 - want).abs());
            assert_close(out[0], want, 1e-4, &format!("level, dist {dist}"));
        }
    }
    eprintln!("grazing hits: worst error {worst:e} m");
}

// ---------------------------------------------------------------------------------------------
// Sonar
// ---------------------------------------------------------------------------------------------

#[test]
fn sonar_beam_layout() {
    let spec = SonarSpec::paper();
    assert_eq!(
        (
            spec.beams,
            spec.bins,
            spec.rays_vertical,
            spec.rays_horizontal
        ),
        (256, 1000, 8, 2)
    );
    assert_eq!(spec.max_range_m, 20.0);
    assert_close(spec.h_fov_rad, 90f64.to_radians(), 1e-7, "h fov");
    assert_close(spec.v_fov_rad, 15f64.to_radians(), 1e-7, "v fov");
    for j in [0usize, 1, 127, 128, 255] {
        let want = (-45.0 + 90.0 * (j as f64 + 0.5) / 256.0).to_radians();
        assert_close(spec.beam_angle_rad(j), want, 1e-7, &format!("beam {j}"));
    }
    assert_eq!(spec.beam_angle_rad(0), -spec.beam_angle_rad(255));
    let w = 90f64.to_radians() / 256.0;
    assert_close(spec.ray_azimuth_offset_rad(0), -w / 4.0, 1e-9, "column 0");
    assert_close(spec.ray_azimuth_offset_rad(1), w / 4.0, 1e-9, "column 1");
    for k in 0..8 {
        let want = (-7.5 + 15.0 * (k as f64 + 0.5) / 8.0).to_radians();
        assert_close(spec.ray_elevation_rad(k), want, 1e-7, &format!("row {k}"));
    }
    let sonar = CpuSonar::new(spec);
    let angles: Vec<f32> = (0..256).map(|j| spec.beam_angle_rad(j)).collect();
    assert_eq!(sonar.beam_angles_rad(), &angles[..]);
}

/// A sonar beam's first return rebuilt from the spec with cast_ray.
fn sonar_beam_reference(spec: &SonarSpec, rays: &RayScene, pose: &SensorPose, j: usize) -> f32 {
    let mut best = spec.max_range_m;
    for k in 0..spec.rays_vertical {
        let el = spec.ray_elevation_rad(k) as f64;
        for m in 0..spec.rays_horizontal {
            let az = spec.beam_angle_rad(j) as f64 + spec.ray_azimuth_offset_rad(m) as f64;
            let local = Vec3::new(
                (el.cos() * az.cos()) as f32,
                (el.cos() * az.sin()) as f32,
                el.sin() as f32,
            );
            let d = pose.rotation * local;
            best = best.min(cast_ray(rays, pose.position, d, spec.max_range_m));
        }
    }
    best
}

#[test]
fn sonar_first_returns_are_the_nearest_ray_hits() {
    let spec = SonarSpec::paper();
    let sonar = CpuSonar::new(spec);
    let mut out = vec![f32::NAN; spec.beams];

    // Facing the +x wall from the centre: the nearest ray of beam j is the one closest to
    // the beam's axis both ways, at 5 / (cos(el) cos(az)).
    let (_, empty) = env("env1");
    let pose = SensorPose::level(0.0, 0.0, 1.5, 0.0);
    sonar.first_returns(&empty, &pose, &mut out);
    let el = (15.0f64 / 16.0).to_radians();
    let w = 90f64.to_radians() / 256.0;
    for (j, &got) in out.iter().enumerate() {
        let centre = spec.beam_angle_rad(j) as f64;
        let az = (centre - w / 4.0).abs().min((centre + w / 4.0).abs());
        assert_close(got, 5.0 / (el.cos() * az.cos()), 1e-5, &format!("beam {j}"));
    }

    // A cylinder straight ahead: the central beams' rays at +-w/4 off axis.
    let rays = RayScene::from_scene(&tank_with(
        "[[obstacles]]\nshape = \"cylinder\"\ncenter_m = [3.0, 0.0]\nradius_m = 0.5\n",
    ));
    sonar.first_returns(&rays, &pose, &mut out);
    let az = w / 4.0;
    let t_xy = 3.0 * az.cos() - (0.25 - 9.0 * az.sin().powi(2)).sqrt();
    assert_close(out[127], t_xy / el.cos(), 1e-5, "beam 127 on the riser");
    assert_close(out[128], t_xy / el.cos(), 1e-5, "beam 128 on the riser");

    // Random poses in Env 2 and the mixed scene, level, tilted and steep: every beam matches
    // its rays rebuilt from the spec.
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for scene in [Scene::builtin("env2").expect("env2"), mixed_scene()] {
        let rays = RayScene::from_scene(&scene);
        for n in 0..30 {
            let pose = random_free_pose(&mut rng, &rays, [0.0, 0.3, 1.4][n % 3]);
            sonar.first_returns(&rays, &pose, &mut out);
            for (j, &got) in out.iter().enumerate() {
                let want = sonar_beam_reference(&spec, &rays, &pose, j);
                assert_close(got, want as f64, 1e-4, &format!("beam {j} from {pose:?}"));
            }
        }
    }
}

/// A random pose in free space inside the tank, with roll and pitch up to `tilt_rad`.
fn random_free_pose(rng: &mut ChaCha8Rng, rays: &RayScene, tilt_rad: f32) -> SensorPose {
    loop {
        let p = Vec3::new(
            rng.random_range(-4.8..4.8),
            rng.random_range(-4.8..4.8),
            rng.random_range(0.3..3.2),
        );
        if !rays.is_free(p) {
            continue;
        }
        let yaw = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
        let (roll, pitch) = if tilt_rad > 0.0 {
            (
                rng.random_range(-tilt_rad..tilt_rad),
                rng.random_range(-tilt_rad..tilt_rad),
            )
        } else {
            (0.0, 0.0)
        };
        let rotation =
            Quat::from_rotation_z(yaw) * Quat::from_rotation_y(pitch) * Quat::from_rotation_x(roll);
        return SensorPose {
            position: p,
            rotation,
        };
    }
}

#[test]
fn lidar_scan_matches_cast_ray() {
    // The chunked kernels (level fast path, general path, obstacle culling) against the
    // scalar reference, beam by beam.
    let lidar = CpuLidar::new(LidarSpec::hokuyo_ust10lx());
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut out = vec![f32::NAN; 1081];
    for scene in [Scene::builtin("env2").expect("env2"), mixed_scene()] {
        let rays = RayScene::from_scene(&scene);
        for n in 0..60 {
            // Level (fast path), tilted and steep (general kernel).
            let pose = random_free_pose(&mut rng, &rays, [0.0, 0.3, 1.4][n % 3]);
            lidar.scan(&rays, &pose, &mut out);
            let m = Mat3::from_quat(pose.rotation);
            for (i, &got) in out.iter().enumerate() {
                let (s, c) = (lidar.beam_angles_rad()[i] as f64).sin_cos();
                let d = m * Vec3::new(c as f32, s as f32, 0.0);
                let want = cast_ray(&rays, pose.position, d, 10.0);
                assert_close(got, want as f64, 1e-4, &format!("beam {i} from {pose:?}"));
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Sector reduction
// ---------------------------------------------------------------------------------------------

#[test]
fn sector_map_lidar_boundaries() {
    let lidar = CpuLidar::new(LidarSpec::hokuyo_ust10lx());
    let map = SectorMap::new(lidar.beam_angles_rad(), 24);
    assert_eq!(map.n_sectors(), 24);
    assert_eq!(map.n_beams(), 1081);
    // Sector k spans [-180 + 15 k, -165 + 15 k) deg.
    assert_eq!(
        map.sector_of_beam(0),
        3,
        "-135 deg belongs inside the field of view"
    );
    assert_eq!(map.sector_of_beam(1), 3);
    assert_eq!(map.sector_of_beam(59), 3);
    assert_eq!(
        map.sector_of_beam(60),
        4,
        "-120 deg: the sector nearer the heading"
    );
    assert_eq!(map.sector_of_beam(480), 11, "-15 deg");
    assert_eq!(map.sector_of_beam(539), 11);
    assert_eq!(
        map.sector_of_beam(540),
        12,
        "the heading opens sector [0, 15)"
    );
    assert_eq!(
        map.sector_of_beam(600),
        12,
        "+15 deg: the sector nearer the heading"
    );
    assert_eq!(map.sector_of_beam(601), 13);
    assert_eq!(map.sector_of_beam(1020), 19, "+120 deg");
    assert_eq!(
        map.sector_of_beam(1080),
        20,
        "+135 deg belongs inside the field of view"
    );
    // Every sector inside the field of view holds 60 beams (its boundary beam nearer the
    // heading included), except [0, 15) which holds both the heading beam and +15 deg.
    let mut counts = [0usize; 24];
    for i in 0..1081 {
        counts[map.sector_of_beam(i)] += 1;
    }
    for (k, &n) in counts.iter().enumerate() {
        let want = match k {
            0..=2 | 21..=23 => 0,
            12 => 61,
            _ => 60,
        };
        assert_eq!(n, want, "sector {k}");
    }
}

#[test]
fn sector_map_reduce_rules() {
    let lidar = CpuLidar::new(LidarSpec::hokuyo_ust10lx());
    let map = SectorMap::new(lidar.beam_angles_rad(), 24);
    let mut ranges = vec![8.0f32; 1081];
    ranges[0] = 1.5; // edge beam, sector 3
    ranges[700] = 2.0; // sector 14 (+40 deg)
    ranges[701] = 1.0;
    ranges[290] = -1.0; // nonsense reading (sector 7, -62.5 deg), clipped to 0
    ranges[100] = f32::NAN; // ignored
    let mut out = vec![f32::NAN; 24];
    map.reduce(&ranges, 5.0, &mut out);
    for (k, &v) in out.iter().enumerate() {
        let want = match k {
            0..=2 | 21..=23 => 1.0, // no beam: the common maximum
            3 => 0.3,
            14 => 0.2,
            7 => 0.0,
            _ => 1.0, // 8 m clipped at 5 m
        };
        assert!((v - want).abs() < 1e-6, "sector {k}: {v} vs {want}");
    }
    // Within the common maximum ranges scale linearly.
    map.reduce(&vec![2.5f32; 1081], 10.0, &mut out);
    assert!(out[3..=20].iter().all(|&v| v == 0.25));
}

#[test]
fn sector_map_full_circle_boundaries() {
    let deg = |d: f32| d * DEG;
    // Four sectors: [-180, -90), [-90, 0), [0, 90), [90, 180).
    let angles = [
        deg(-180.0),
        deg(-90.0),
        deg(0.0),
        deg(90.0),
        deg(180.0),
        deg(-45.0),
    ];
    let map = SectorMap::new(&angles, 4);
    let got: Vec<usize> = (0..angles.len()).map(|i| map.sector_of_beam(i)).collect();
    assert_eq!(got, vec![0, 1, 2, 2, 0, 1]);
    // Wrapped angles land in the same sectors.
    let map = SectorMap::new(&[deg(270.0), deg(-350.0)], 4);
    assert_eq!((map.sector_of_beam(0), map.sector_of_beam(1)), (1, 2));
    // One sector takes everything.
    let map = SectorMap::new(&angles, 1);
    assert!((0..angles.len()).all(|i| map.sector_of_beam(i) == 0));
    // The sonar's fan covers sectors 9..=14 of 24.
    let sonar = CpuSonar::new(SonarSpec::paper());
    let map = SectorMap::new(sonar.beam_angles_rad(), 24);
    assert_eq!(map.sector_of_beam(0), 9);
    assert_eq!(map.sector_of_beam(255), 14);
}

// ---------------------------------------------------------------------------------------------
// Cross-check against parry
// ---------------------------------------------------------------------------------------------

/// Segments around a tessellated cylinder: the polygon lies within `r (1 - cos(pi / N))`,
/// under 1e-6 m for our radii, of the true surface.
const CYLINDER_SEGMENTS: usize = 2048;

/// A vertical cylinder from the floor to `h` as a closed triangle mesh. parry casts rays
/// against triangles exactly, whereas its `Cylinder` cast is an iterative support-map (GJK)
/// search that near the silhouette and the rim reports near misses as hits and, now and then,
/// misses a plain hit (for example a ray from (-2.827, 2.163, 2.284) along
/// (0.736, 0.468, 0.489) past Env 2's riser at (-2.5, 2.5) gets `None`, against a true hit at
/// 0.2033 m), so it cannot serve as the exact reference for thousands of random rays.
fn cylinder_mesh(center: [f32; 2], r: f32, h: f32) -> TriMesh {
    let n = CYLINDER_SEGMENTS;
    let mut vertices = Vec::with_capacity(2 * n + 2);
    for z in [0.0, h] {
        for i in 0..n {
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            vertices.push(Vec3::new(
                center[0] + r * a.cos() as f32,
                center[1] + r * a.sin() as f32,
                z,
            ));
        }
    }
    vertices.push(Vec3::new(center[0], center[1], 0.0));
    vertices.push(Vec3::new(center[0], center[1], h));
    let (bottom, top) = (2 * n as u32, 2 * n as u32 + 1);
    let mut indices = Vec::with_capacity(4 * n);
    for i in 0..n as u32 {
        let j = (i + 1) % n as u32;
        let (bi, bj, ti, tj) = (i, j, n as u32 + i, n as u32 + j);
        indices.push([bi, bj, tj]);
        indices.push([bi, tj, ti]);
        indices.push([top, ti, tj]);
        indices.push([bottom, bj, bi]);
    }
    TriMesh::new(vertices, indices).expect("a valid cylinder mesh")
}

const TANK_CUBOIDS: usize = 9;

/// The scene as parry shapes, as `(cuboids, meshes)`; the first [`TANK_CUBOIDS`] cuboids
/// are the tank: the floor and four 1 m wall slabs just outside the footprint, and four 50 m
/// plates beyond them whose tops stand for the wall tops, so that every ray within range meets
/// the same solids as in our model. (One huge slab per wall would do too, but parry works in
/// the shape's frame, and f32 coordinates 50 m from a centre cost ~1e-4 m on shallow hits.)
/// Boxes are cuboids, cylinders fine triangle meshes.
fn parry_shapes(scene: &Scene) -> (Vec<(Pose, Cuboid)>, Vec<TriMesh>) {
    use huauv::scene::Obstacle;
    let (hx, hy, top) = (
        scene.tank.half_x_m(),
        scene.tank.half_y_m(),
        scene.tank.height_m,
    );
    let (w, far) = (1.0, 50.0);
    let (zc, zh) = (0.5 * top, 0.5 * top);
    let plate_z = top - 0.5 * w;
    let mut cuboids = vec![
        // Floor.
        (
            Vec3::new(0.0, 0.0, -0.5 * w),
            Vec3::new(hx + w, hy + w, 0.5 * w),
        ),
        // Walls.
        (
            Vec3::new(hx + 0.5 * w, 0.0, zc),
            Vec3::new(0.5 * w, hy + w, zh),
        ),
        (
            Vec3::new(-hx - 0.5 * w, 0.0, zc),
            Vec3::new(0.5 * w, hy + w, zh),
        ),
        (
            Vec3::new(0.0, hy + 0.5 * w, zc),
            Vec3::new(hx + w, 0.5 * w, zh),
        ),
        (
            Vec3::new(0.0, -hy - 0.5 * w, zc),
            Vec3::new(hx + w, 0.5 * w, zh),
        ),
        // Wall-top plates beyond the slabs.
        (
            Vec3::new(hx + w + 0.5 * far, 0.0, plate_z),
            Vec3::new(0.5 * far, hy + w + far, 0.5 * w),
        ),
        (
            Vec3::new(-hx - w - 0.5 * far, 0.0, plate_z),
            Vec3::new(0.5 * far, hy + w + far, 0.5 * w),
        ),
        (
            Vec3::new(0.0, hy + w + 0.5 * far, plate_z),
            Vec3::new(hx + w, 0.5 * far, 0.5 * w),
        ),
        (
            Vec3::new(0.0, -hy - w - 0.5 * far, plate_z),
            Vec3::new(hx + w, 0.5 * far, 0.5 * w),
        ),
    ]
    .into_iter()
    .map(|(c, h)| (Pose::from_translation(c), Cuboid::new(h)))
    .collect::<Vec<_>>();
    assert_eq!(cuboids.len(), TANK_CUBOIDS);
    let mut meshes = Vec::new();
    for o in &scene.obstacles {
        let h = o.height_m(&scene.tank);
        match o {
            Obstacle::Cylinder {
                center_m, radius_m, ..
            } => meshes.push(cylinder_mesh(*center_m, *radius_m, h)),
            Obstacle::Box {
                center_m,
                half_extents_m,
                yaw_rad,
                ..
            } => cuboids.push((
                Pose::from_parts(
                    Vec3::new(center_m[0], center_m[1], 0.5 * h),
                    Quat::from_rotation_z(*yaw_rad),
                ),
                Cuboid::new(Vec3::new(half_extents_m[0], half_extents_m[1], 0.5 * h)),
            )),
        }
    }
    (cuboids, meshes)
}

fn cross_check_with_parry(scene: &Scene, seed: u64, n_rays: usize) {
    let rays = RayScene::from_scene(scene);
    let (cuboids, meshes) = parry_shapes(scene);
    let max = 20.0f32;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (hx, hy, top) = (
        scene.tank.half_x_m(),
        scene.tank.half_y_m(),
        scene.tank.height_m,
    );
    let (mut worst, mut on_obstacles) = (0.0f32, 0);
    let mut done = 0;
    while done < n_rays {
        // Mostly inside the tank, some above the open top.
        let z_hi = if done % 8 == 0 { top + 2.0 } else { top - 0.02 };
        let o = Vec3::new(
            rng.random_range(-hx + 0.02..hx - 0.02),
            rng.random_range(-hy + 0.02..hy - 0.02),
            rng.random_range(0.02..z_hi),
        );
        // Keep clear of surfaces, where "inside" and "just outside" are a matter of rounding.
        if !rays.is_free(o) || scene.clearance_m([o.x, o.y]) < 0.02 {
            continue;
        }
        let d = loop {
            let v = Vec3::new(
                rng.random_range(-1.0..1.0f32),
                rng.random_range(-1.0..1.0f32),
                rng.random_range(-1.0..1.0f32),
            );
            let n = v.length();
            if n > 0.1 && n <= 1.0 {
                break v / n;
            }
        };
        let ray = Ray::new(o, d);
        let walls = cuboids[..TANK_CUBOIDS]
            .iter()
            .filter_map(|(pose, shape)| shape.cast_ray(pose, &ray, max, true))
            .fold(max, f32::min);
        let obstacles = cuboids[TANK_CUBOIDS..]
            .iter()
            .filter_map(|(pose, shape)| shape.cast_ray(pose, &ray, max, true))
            .chain(
                meshes
                    .iter()
                    .filter_map(|m| m.cast_ray(&Pose::IDENTITY, &ray, max, false)),
            )
            .fold(max, f32::min);
        on_obstacles += usize::from(obstacles < walls);
        let want = walls.min(obstacles);
        let got = cast_ray(&rays, o, d, max);
        let err = (got - want).abs();
        worst = worst.max(err);
        assert!(
            err <= 1e-3,
            "{}: ray from {o:?} along {d:?}: ours {got}, parry {want}",
            scene.name
        );
        done += 1;
    }
    eprintln!(
        "{}: {n_rays} rays ({on_obstacles} ending on obstacles), worst difference from parry \
         {worst:e} m",
        scene.name
    );
}

#[test]
fn cast_ray_agrees_with_parry_env2() {
    let (scene, _) = env("env2");
    cross_check_with_parry(&scene, 1, 5000);
}

#[test]
fn cast_ray_agrees_with_parry_boxes_and_caps() {
    cross_check_with_parry(&mixed_scene(), 2, 5000);
}

// ---------------------------------------------------------------------------------------------
// Timing (run by hand: cargo test --release --test sensors -- --ignored --nocapture)
// ---------------------------------------------------------------------------------------------

#[test]
#[ignore = "timing, run by hand"]
fn scan_timing() {
    use std::hint::black_box;
    use std::time::Instant;
    let (_, rays) = env("env2");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let level: Vec<SensorPose> = (0..256)
        .map(|_| random_free_pose(&mut rng, &rays, 0.0))
        .collect();
    let tilted: Vec<SensorPose> = (0..256)
        .map(|_| random_free_pose(&mut rng, &rays, 0.3))
        .collect();
    let lidar = CpuLidar::new(LidarSpec::hokuyo_ust10lx());
    let sonar = CpuSonar::new(SonarSpec::paper());
    let mut out = vec![0.0f32; 1081];
    let mut sonar_out = vec![0.0f32; 256];
    let time = |name: &str, n: usize, f: &mut dyn FnMut(usize)| {
        for i in 0..n / 10 {
            f(i); // warm up
        }
        let t0 = Instant::now();
        for i in 0..n {
            f(i);
        }
        let us = t0.elapsed().as_secs_f64() * 1e6 / n as f64;
        eprintln!("{name}: {us:.2} us per call");
    };
    time("lidar scan, level (env2)", 20000, &mut |i| {
        lidar.scan(&rays, black_box(&level[i % 256]), &mut out);
        black_box(&out);
    });
    let (_, empty) = env("env1");
    time("lidar scan, level (env1)", 20000, &mut |i| {
        lidar.scan(&empty, black_box(&level[i % 256]), &mut out);
        black_box(&out);
    });
    time("sonar first returns, level (env1)", 5000, &mut |i| {
        sonar.first_returns(&empty, black_box(&level[i % 256]), &mut sonar_out);
        black_box(&sonar_out);
    });
    time("lidar scan, tilted (env2)", 20000, &mut |i| {
        lidar.scan(&rays, black_box(&tilted[i % 256]), &mut out);
        black_box(&out);
    });
    time("sonar first returns, level (env2)", 5000, &mut |i| {
        sonar.first_returns(&rays, black_box(&level[i % 256]), &mut sonar_out);
        black_box(&sonar_out);
    });
    time("1081 scalar cast_ray (env2)", 5000, &mut |i| {
        let p = &level[i % 256];
        for (k, &a) in lidar.beam_angles_rad().iter().enumerate() {
            let d = p.rotation * Vec3::new(a.cos(), a.sin(), 0.0);
            out[k] = cast_ray(&rays, p.position, d, 10.0);
        }
        black_box(&out);
    });
}

/// A team's other vehicles are oriented boxes in the ray scene: a ray meets the box's face as
/// it is turned, passes beside and over it, and the boxes go when they are cleared.
#[test]
fn moving_boxes_are_met_as_they_are_turned() {
    let scene = Scene::builtin("env1").unwrap();
    let plain = huauv::sensors::RayScene::from_scene(&scene);
    let mut rays = plain.clone();
    let cast = |r: &huauv::sensors::RayScene, y: f32, z: f32| {
        huauv::sensors::cast_ray(r, Vec3::new(0.0, y, z), Vec3::X, 20.0)
    };
    // Turned 90 deg about z, the box's 0.2 m half width faces the ray.
    rays.set_movers([(
        Vec3::new(3.0, 0.0, 1.0),
        Quat::from_rotation_z(FRAC_PI_2),
        [0.5, 0.2, 0.1],
    )]);
    assert!((cast(&rays, 0.0, 1.0) - 2.8).abs() < 1e-4);
    // Across the ray it is 0.5 m wide: 0.4 m to the side the ray meets it, 0.6 m off it misses.
    assert!((cast(&rays, 0.4, 1.0) - 2.8).abs() < 1e-4);
    assert_eq!(cast(&rays, 0.6, 1.0), cast(&plain, 0.6, 1.0));
    // Over it (0.1 m half height) the ray goes on to the wall.
    assert_eq!(cast(&rays, 0.0, 1.2), cast(&plain, 0.0, 1.2));
    rays.set_movers([]);
    assert_eq!(cast(&rays, 0.0, 1.0), cast(&plain, 0.0, 1.0));
}
