//! Bulk sensing on the CPU back end, the vector environment, and `huauv sense`.

use std::process::Command;

use huauv::physics::VehicleParams;
use huauv::sensors::bulk::{BackendChoice, BulkSensors, SensorConfig};
use huauv::sensors::cpu::{CpuLidar, CpuSonar};
use huauv::sensors::io::parse_poses_csv;
use huauv::sensors::{LidarNoise, RayScene, SensorPose};
use huauv::task::{Action, VecMonitoringEnv};
use huauv::{Domain, MonitoringEnv, Scene};

fn poses(n: usize) -> Vec<SensorPose> {
    (0..n)
        .map(|i| {
            let a = i as f32 * 0.37;
            SensorPose::level(3.5 * (a * 1.3).sin(), 1.2 * a.cos(), 1.5, a * 2.1)
        })
        .collect()
}

#[test]
fn cpu_bulk_equals_the_reference_scans_whatever_the_batch() {
    let scene = Scene::builtin("env2").unwrap();
    let rs = RayScene::from_scene(&scene);
    let config = SensorConfig::paper(0);
    let mut bulk = BulkSensors::new(&scene, BackendChoice::Cpu, config).unwrap();
    assert!(bulk.description().starts_with("cpu"));
    let ps = poses(300);
    let lidar = CpuLidar::new(config.lidar);
    let sonar = CpuSonar::new(config.sonar);
    let mut all = vec![0.0; ps.len() * config.lidar.beams];
    bulk.lidar_scans(&ps, 0, &mut all).unwrap();
    let mut one = vec![0.0; config.lidar.beams];
    for (i, p) in ps.iter().enumerate() {
        lidar.scan(&rs, p, &mut one);
        assert_eq!(&all[i * one.len()..(i + 1) * one.len()], &one[..]);
    }
    let mut all = vec![0.0; ps.len() * config.sonar.beams];
    bulk.sonar_first_returns(&ps, &mut all).unwrap();
    let mut one = vec![0.0; config.sonar.beams];
    for (i, p) in ps.iter().enumerate() {
        sonar.first_returns(&rs, p, &mut one);
        assert_eq!(&all[i * one.len()..(i + 1) * one.len()], &one[..]);
    }
    // Wrong output sizes are errors, not panics.
    assert!(bulk.lidar_scans(&ps, 0, &mut one).is_err());
}

#[test]
fn lidar_noise_is_keyed_by_pose_id_not_by_batch() {
    let scene = Scene::builtin("env1").unwrap();
    let mut config = SensorConfig::paper(0);
    config.lidar_noise = Some(LidarNoise::ust10lx(5));
    let mut bulk = BulkSensors::new(&scene, BackendChoice::Cpu, config).unwrap();
    let ps = poses(40);
    let beams = config.lidar.beams;
    let mut whole = vec![0.0; 40 * beams];
    bulk.lidar_scans(&ps, 100, &mut whole).unwrap();
    let mut part = vec![0.0; 10 * beams];
    bulk.lidar_scans(&ps[30..], 130, &mut part).unwrap();
    assert_eq!(&whole[30 * beams..], &part[..]);
    // And the noise is there: about 20 mm around the exact ranges.
    let mut exact_cfg = config;
    exact_cfg.lidar_noise = None;
    let mut exact = vec![0.0; 40 * beams];
    BulkSensors::new(&scene, BackendChoice::Cpu, exact_cfg)
        .unwrap()
        .lidar_scans(&ps, 100, &mut exact)
        .unwrap();
    let diffs: Vec<f32> = whole
        .iter()
        .zip(&exact)
        .filter(|(n, e)| **n < 10.0 && **e < 10.0)
        .map(|(n, e)| n - e)
        .collect();
    let sd = (diffs.iter().map(|d| d * d).sum::<f32>() / diffs.len() as f32).sqrt();
    assert!((sd - 0.02).abs() < 0.002, "noise std {sd}");
}

#[test]
fn sonar_images_on_the_cpu_back_end_match_the_imager() {
    let scene = Scene::builtin("env2").unwrap();
    let config = SensorConfig::paper(9);
    let mut bulk = BulkSensors::new(&scene, BackendChoice::Cpu, config).unwrap();
    let ps = poses(5);
    let images = bulk.sonar_images(&ps, 40).unwrap();
    let imager = huauv::sensors::CpuSonarImager::new(config.sonar, config.sonar_image);
    let rs = RayScene::from_scene(&scene);
    for (i, p) in ps.iter().enumerate() {
        let mut img = huauv::sensors::SonarImage::new(&config.sonar);
        imager.render(&rs, p, 40 + i as u32, &mut img);
        assert_eq!(img, images[i]);
    }
}

#[test]
fn vector_env_steps_exactly_like_separate_envs() {
    for domain in Domain::ALL {
        let scene = Scene::builtin("env2").unwrap();
        let mut vec_env = VecMonitoringEnv::new(
            scene.clone(),
            domain,
            VehicleParams::builtin(),
            4,
            BackendChoice::Cpu,
        )
        .unwrap();
        let mut singles: Vec<MonitoringEnv> = (0..4)
            .map(|_| MonitoringEnv::new(scene.clone(), domain, VehicleParams::builtin()))
            .collect();
        let seeds = [3, 4, 5, 6];
        let obs = vec_env.reset(&seeds).unwrap();
        for (k, e) in singles.iter_mut().enumerate() {
            assert_eq!(e.reset(seeds[k]), obs[k]);
        }
        for step in 0..300 {
            let actions: Vec<Action> = (0..4)
                .map(|k| Action {
                    v_m_s: 0.1 + 0.02 * k as f32,
                    w_rad_s: 0.3 * ((step as f32) * 0.05 + k as f32).sin(),
                    climb_m_s: 0.0,
                })
                .collect();
            let batched = vec_env.step(&actions).unwrap();
            for (k, e) in singles.iter_mut().enumerate() {
                match (e.step(actions[k]), &batched[k]) {
                    (Ok(a), Ok(b)) => assert_eq!(&a, b, "{domain} env {k} step {step}"),
                    (Err(_), Err(_)) => {}
                    (a, b) => panic!("{domain} env {k} step {step}: {a:?} vs {b:?}"),
                }
            }
        }
    }
}

fn huauv(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_huauv"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

#[test]
fn poses_csv_errors_name_the_line() {
    let scene = Scene::builtin("env2").unwrap();
    let bad = |text: &str, needles: &[&str]| {
        let e = parse_poses_csv(text, "p.csv", &scene)
            .unwrap_err()
            .to_string();
        for n in needles {
            assert!(e.contains(n), "`{e}` should mention `{n}`");
        }
    };
    bad("", &["p.csv", "empty"]);
    bad("x,y,z,yaw\n", &["no poses"]);
    bad("x,y,z\n0,0,1\n", &["line 1", "missing column `yaw`"]);
    bad("x,y,z,yaw,roll\n", &["line 1", "unknown column `roll`"]);
    bad(
        "x,y,z,yaw\n0,0,1.5,0\n1,oops,1.5,0\n",
        &["line 3", "column `y`", "oops"],
    );
    bad("x,y,z,yaw\n0,0,1.5\n", &["line 2", "3 values"]);
    bad(
        "x,y,z,yaw\n0,0,1.5,0,9\n",
        &["line 2", "5 values, the header has 4"],
    );
    bad("x,y,z,x\n", &["line 1", "column `x` appears twice"]);
    // Lines count from the top of the file, comments and blank lines included.
    bad(
        "# poses\n\nx,y,z,yaw\n0,0,1.5,0\n  # later\n1,0,1.5,?\n",
        &["p.csv line 6", "column `yaw`: `?` is not a number"],
    );
    bad("x,y,z,yaw\nNaN,0,1.5,0\n", &["line 2", "not finite"]);
    bad("x,y,z,yaw\n0,0,1.5,inf\n", &["line 2", "not finite"]);
    bad("x,y,z,yaw\n7,0,1.5,0\n", &["line 2", "outside the tank"]);
    bad("x,y,z,yaw\n0,0,-1,0\n", &["line 2", "outside the tank"]);
    bad(
        "x,y,z,yaw\n2.5,2.5,1.5,0\n",
        &["line 2", "inside obstacles[0]"],
    );
    // Columns in any order, comments and blank lines skipped.
    let ok = parse_poses_csv("# poses\nyaw,z,y,x\n\n0.5,1.5,1,2\n", "p.csv", &scene).unwrap();
    assert_eq!(ok.len(), 1);
    assert_eq!(ok[0].position.x, 2.0);
    // Quoted fields, as a spreadsheet may write them.
    let quoted = parse_poses_csv(
        "\"x\",\"y\",\"z\",\"yaw\"\n\"1\",\"0\",1.5,0\n",
        "p.csv",
        &scene,
    )
    .unwrap();
    assert_eq!(quoted[0].position.x, 1.0);
}

#[test]
fn sense_command_writes_scans_and_images() {
    let dir = std::env::temp_dir().join(format!("huauv-sense-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let poses = dir.join("poses.csv");
    std::fs::write(
        &poses,
        "x,y,z,yaw\n0,0,1.5,0\n1,-1,1.5,1.57\n-3,2,1.2,3.1\n",
    )
    .unwrap();
    let (p, d) = (poses.to_str().unwrap(), dir.to_str().unwrap());
    let out_csv = format!("{d}/lidar.csv");
    let o = huauv(&[
        "sense",
        "--scene",
        "env2",
        "--sensor",
        "lidar",
        "--poses",
        p,
        "--out",
        &out_csv,
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&out_csv).unwrap();
    let rows: Vec<&str> = text.lines().collect();
    assert_eq!(rows.len(), 4);
    assert_eq!(rows[0].split(',').count(), 1081);
    // Pose 0 at the centre facing +x: the middle beam (540) meets the wall 5 m ahead.
    let mid: f32 = rows[1].split(',').nth(540).unwrap().parse().unwrap();
    assert!((mid - 5.0).abs() < 1e-5, "{mid}");
    // .npy too.
    let out_npy = format!("{d}/lidar.npy");
    assert!(
        huauv(&[
            "sense",
            "--sensor",
            "lidar",
            "--poses",
            p,
            "--out",
            &out_npy,
            "--backend",
            "cpu"
        ])
        .status
        .success()
    );
    let npy = std::fs::read(&out_npy).unwrap();
    assert_eq!(&npy[..6], b"\x93NUMPY");
    assert_eq!(npy.len() % 64, (3 * 1081 * 4) % 64);
    // Sonar with images.
    let out_sonar = format!("{d}/sonar.csv");
    let images = format!("{d}/frames");
    let o = huauv(&[
        "sense",
        "--sensor",
        "sonar",
        "--poses",
        p,
        "--out",
        &out_sonar,
        "--images",
        &images,
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&out_sonar).unwrap();
    assert_eq!(text.lines().count(), 4);
    assert_eq!(text.lines().nth(1).unwrap().split(',').count(), 256);
    for k in 0..3 {
        assert!(std::path::Path::new(&format!("{images}/sonar_{k:05}.png")).is_file());
    }
    // Bad input: a clear error naming the line, a non-zero exit.
    std::fs::write(&poses, "x,y,z,yaw\n0,0,1.5,0\n9,9,1.5,0\n").unwrap();
    let o = huauv(&[
        "sense", "--sensor", "lidar", "--poses", p, "--out", &out_csv,
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("line 3") && err.contains("outside the tank"),
        "{err}"
    );
    let o = huauv(&[
        "sense", "--sensor", "radar", "--poses", p, "--out", &out_csv,
    ]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("unknown sensor"));
    std::fs::remove_dir_all(&dir).ok();
}

/// Moving boxes given to the bulk sensors (`set_movers`, a team's other hulls at one instant)
/// stop the CPU back end's beams as the reference casts with the same boxes do; too many are
/// refused and none clears them.
#[test]
fn bulk_sensors_meet_moving_boxes() {
    use rapier3d::glamx::{Quat, Vec3};
    let scene = Scene::builtin("env1").unwrap();
    let config = SensorConfig::paper(0);
    let mut bulk = BulkSensors::new(&scene, BackendChoice::Cpu, config).unwrap();
    let boxes = [(
        Vec3::new(1.0, 0.0, 1.5),
        Quat::from_rotation_z(0.3),
        [0.25, 0.25, 0.1],
    )];
    let ps = [SensorPose::level(0.0, 0.0, 1.5, 0.0)];
    let beams = config.lidar.beams;
    let (mut before, mut with) = (vec![0.0; beams], vec![0.0; beams]);
    bulk.lidar_scans(&ps, 0, &mut before).unwrap();
    bulk.set_movers(&boxes).unwrap();
    bulk.lidar_scans(&ps, 0, &mut with).unwrap();
    let mut rs = RayScene::from_scene(&scene);
    rs.set_movers(boxes);
    let mut reference = vec![0.0; beams];
    CpuLidar::new(config.lidar).scan(&rs, &ps[0], &mut reference);
    assert_eq!(with, reference);
    let ahead = with.iter().zip(&before).filter(|(w, b)| w < b).count();
    assert!(ahead > 10, "the box ahead stops beams ({ahead})");
    assert!(bulk.set_movers(&vec![boxes[0]; 17]).is_err());
    bulk.set_movers(&[]).unwrap();
    bulk.lidar_scans(&ps, 0, &mut with).unwrap();
    assert_eq!(with, before);
}
