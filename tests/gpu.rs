//! Parity of the GPU sensors (wgpu compute shaders) with the CPU reference.
//!
//! Every test needs a compute-capable adapter (software ones count: lavapipe, llvmpipe). With
//! none, a test prints why and passes, unless the environment variable `CI` is `true`, where it
//! fails: CI must not silently skip the GPU parity tests.
//!
//! Tolerances, and why:
//! * Ranges (LiDAR, sonar first returns): 1e-4 m. The shaders use the CPU's formulas in the
//!   same order, but a GPU may fuse multiply-adds and round divisions differently, so ranges
//!   agree to a few 1e-6 m (~1e-5 m on grazing hits) rather than bit for bit. A ray from
//!   inside a solid reads exactly 0 on both, and one that hits nothing exactly the maximum
//!   range (up to the tolerance only where the other back end's hit lies that close to it).
//! * LiDAR noise: the dropout and the two Gaussian uniforms are integer hashes and agree
//!   exactly; the Box-Muller `ln` and `cos` are the GPU's, so noisy ranges agree within 1e-4 m
//!   too (measured: a few 1e-6 m, also with a 0.5 m standard deviation); dropouts and beams
//!   reading the maximum must be identical.
//! * Sonar images: a hit within ~1e-6 m of a bin edge may land in the neighbouring bin on the
//!   other back end. So without noise, per-beam totals must agree to 1e-4 (relative), the
//!   cumulative sums along range must agree up to a shift of one bin, and first returns within
//!   one bin; with speckle and noise floor, bins must agree to 1e-4 (relative) except in a tiny
//!   fraction where an echo changed bins (each such echo touches two neighbouring bins).

use huauv::scene::Scene;
use huauv::sensors::gpu::{self, GpuSensors};
use huauv::sensors::{
    CpuLidar, CpuSonar, CpuSonarImager, Hull, LidarNoise, LidarSpec, PoseMovers, RayScene,
    SensorPose, SonarImage, SonarImageModel, SonarSpec,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::{Quat, Vec3};

const RANGE_TOL_M: f32 = 1e-4;

/// Whether a compute adapter exists; without one, fails under `CI=true`, else says why.
fn have_adapter(test: &str) -> bool {
    let adapters = gpu::available_adapters();
    if !adapters.is_empty() {
        return true;
    }
    let why = "no wgpu adapter with compute shaders (Vulkan or GL); for software Vulkan \
               install lavapipe (Debian: mesa-vulkan-drivers)";
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!("{test}: CI=true and {why}");
    }
    eprintln!("{test}: skipped: {why}");
    false
}

fn gpu_for(
    rays: &RayScene,
    lidar: LidarSpec,
    sonar: SonarSpec,
    image: SonarImageModel,
) -> GpuSensors {
    let g = GpuSensors::new(rays, lidar, sonar, image).expect("GPU sensors build");
    eprintln!("adapter: {}", g.adapter_description());
    g
}

/// A 10 m x 10 m x 3.5 m tank with yawed boxes and cylinders, two of them short enough for
/// the sensors to look down on.
fn mixed_scene() -> Scene {
    let text = "name = \"mixed\"\n[tank]\nsize_x_m = 10.0\nsize_y_m = 10.0\nheight_m = 3.5\n\
        [[obstacles]]\nshape = \"box\"\ncenter_m = [1.5, -2.0]\nhalf_extents_m = [1.2, 0.4]\n\
        yaw_rad = 0.6\n\
        [[obstacles]]\nshape = \"box\"\ncenter_m = [-2.5, 2.0]\nhalf_extents_m = [0.5, 0.8]\n\
        yaw_rad = -0.3\nheight_m = 1.0\n\
        [[obstacles]]\nshape = \"box\"\ncenter_m = [3.0, 3.2]\nhalf_extents_m = [0.3, 0.3]\n\
        yaw_rad = 0.0\nheight_m = 2.0\n\
        [[obstacles]]\nshape = \"cylinder\"\ncenter_m = [2.5, 0.8]\nradius_m = 0.6\n\
        height_m = 2.0\n\
        [[obstacles]]\nshape = \"cylinder\"\ncenter_m = [-2.0, -2.5]\nradius_m = 0.3\n";
    Scene::from_toml_str(text, "mixed test scene").expect("test scene is valid")
}

fn scenes() -> Vec<(&'static str, RayScene)> {
    vec![
        (
            "env1",
            RayScene::from_scene(&Scene::builtin("env1").expect("env1")),
        ),
        (
            "env2",
            RayScene::from_scene(&Scene::builtin("env2").expect("env2")),
        ),
        ("mixed", RayScene::from_scene(&mixed_scene())),
        // A water surface at 1.5 m: rays end there, and each sensor is blind out of its medium.
        (
            "crossing",
            RayScene::from_scene(&Scene::builtin("crossing").expect("crossing")),
        ),
    ]
}

/// A random pose in free space inside the tank, roll and pitch up to `tilt_rad`.
fn random_free_pose(rng: &mut ChaCha8Rng, rays: &RayScene, tilt_rad: f32) -> SensorPose {
    let (hx, hy, top) = (rays.half_x_m(), rays.half_y_m(), rays.wall_top_m());
    loop {
        let p = Vec3::new(
            rng.random_range(-hx + 0.05..hx - 0.05),
            rng.random_range(-hy + 0.05..hy - 0.05),
            rng.random_range(0.1..top - 0.1),
        );
        if !rays.is_free(p) {
            continue;
        }
        return SensorPose {
            position: p,
            rotation: random_rotation(rng, tilt_rad),
        };
    }
}

fn random_rotation(rng: &mut ChaCha8Rng, tilt_rad: f32) -> Quat {
    let yaw = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
    let (roll, pitch) = if tilt_rad > 0.0 {
        (
            rng.random_range(-tilt_rad..tilt_rad),
            rng.random_range(-tilt_rad..tilt_rad),
        )
    } else {
        (0.0, 0.0)
    };
    Quat::from_rotation_z(yaw) * Quat::from_rotation_y(pitch) * Quat::from_rotation_x(roll)
}

/// The pose set of a scene: random level, tilted and steep poses; poses above the wall top;
/// poses with their back to a wall (hits just short of 10 m) or in a corner looking across
/// (nothing within 10 m); origins inside solids.
fn poses_for(rays: &RayScene, seed: u64, n_random: usize) -> Vec<SensorPose> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (hx, hy, top) = (rays.half_x_m(), rays.half_y_m(), rays.wall_top_m());
    let mut poses: Vec<SensorPose> = (0..n_random)
        .map(|n| random_free_pose(&mut rng, rays, [0.0, 0.3, 1.4][n % 3]))
        .collect();
    for _ in 0..6 {
        let p = Vec3::new(
            rng.random_range(-hx - 1.0..hx + 1.0),
            rng.random_range(-hy - 1.0..hy + 1.0),
            top + rng.random_range(0.05..2.0),
        );
        // Pitched down by 0.2-1.2 rad: the beams come down into the tank or onto a wall top.
        let pitch = rng.random_range(0.2..1.2f32);
        let yaw = rng.random_range(-3.1..3.1f32);
        poses.push(SensorPose {
            position: p,
            rotation: Quat::from_rotation_z(yaw) * Quat::from_rotation_y(pitch),
        });
    }
    for k in 0..8 {
        // Back to a wall, facing across the tank, slightly tilted: far hits near 10 m.
        let z = rng.random_range(0.3..top - 0.3);
        let gap = rng.random_range(0.01..0.3);
        let side = rng.random_range(-hy + 0.5..hy - 0.5);
        let (p, yaw) = match k % 4 {
            0 => (Vec3::new(-hx + gap, side, z), 0.0),
            1 => (Vec3::new(hx - gap, side, z), std::f32::consts::PI),
            2 => (Vec3::new(side, -hy + gap, z), std::f32::consts::FRAC_PI_2),
            _ => (Vec3::new(side, hy - gap, z), -std::f32::consts::FRAC_PI_2),
        };
        if rays.is_free(p) {
            let tilt = rng.random_range(-0.01..0.01f32);
            poses.push(SensorPose {
                position: p,
                rotation: Quat::from_rotation_z(yaw) * Quat::from_rotation_y(tilt),
            });
        }
    }
    for (x, y, yaw) in [
        (-1.0f32, -1.0f32, 0.785f32),
        (1.0, 1.0, -2.356),
        (1.0, -1.0, 2.356),
    ] {
        let p = Vec3::new(x * (hx - 0.05), y * (hy - 0.05), 1.2);
        if rays.is_free(p) {
            poses.push(SensorPose::level(p.x, p.y, p.z, yaw));
        }
    }
    poses.push(SensorPose::level(0.0, 0.0, -0.5, 0.3)); // under the floor
    poses.push(SensorPose::level(hx + 0.5, 0.0, 1.0, 0.3)); // inside a wall
    poses
}

fn cpu_lidar(lidar: &CpuLidar, rays: &RayScene, poses: &[SensorPose]) -> Vec<f32> {
    let beams = lidar.spec().beams;
    let mut out = vec![f32::NAN; poses.len() * beams];
    for (p, o) in poses.iter().zip(out.chunks_mut(beams)) {
        lidar.scan(rays, p, o);
    }
    out
}

fn cpu_sonar(sonar: &CpuSonar, rays: &RayScene, poses: &[SensorPose]) -> Vec<f32> {
    let beams = sonar.spec().beams;
    let mut out = vec![f32::NAN; poses.len() * beams];
    for (p, o) in poses.iter().zip(out.chunks_mut(beams)) {
        sonar.first_returns(rays, p, o);
    }
    out
}

/// Ranges: within `RANGE_TOL_M`, and exact where the CPU reads 0 or the maximum (no hit).
/// Returns the largest difference.
fn compare_ranges(what: &str, gpu: &[f32], cpu: &[f32], beams: usize, max: f32) -> f32 {
    assert_eq!(gpu.len(), cpu.len());
    let mut worst = 0.0f32;
    for (i, (&g, &c)) in gpu.iter().zip(cpu).enumerate() {
        let d = (g - c).abs();
        assert!(
            d <= RANGE_TOL_M,
            "{what}: pose {} beam {}: GPU {g}, CPU {c} (difference {d:e})",
            i / beams,
            i % beams
        );
        if c == max || c == 0.0 {
            // A near-miss is not a miss: allow the tolerance only where the CPU hit something.
            assert!(
                g == c || d <= RANGE_TOL_M && c != 0.0 && g != 0.0,
                "{what}: pose {} beam {}: GPU {g}, CPU {c} exactly",
                i / beams,
                i % beams
            );
        }
        worst = worst.max(d);
    }
    worst
}

#[test]
fn adapters_are_listed_and_described() {
    if !have_adapter("adapters_are_listed_and_described") {
        return;
    }
    for a in gpu::available_adapters() {
        eprintln!("found adapter: {a}");
    }
    eprintln!(
        "hardware adapter available: {}",
        gpu::hardware_adapter_available()
    );
    let rays = RayScene::from_scene(&Scene::builtin("env1").expect("env1"));
    let g = gpu_for(
        &rays,
        LidarSpec::hokuyo_ust10lx(),
        SonarSpec::paper(),
        SonarImageModel::paper(1),
    );
    assert!(!g.adapter_description().is_empty());
    eprintln!("software: {}", g.is_software());
}

#[test]
fn lidar_matches_cpu_without_noise() {
    if !have_adapter("lidar_matches_cpu_without_noise") {
        return;
    }
    let spec = LidarSpec::hokuyo_ust10lx();
    let lidar = CpuLidar::new(spec);
    for (k, (name, rays)) in scenes().into_iter().enumerate() {
        let mut g = gpu_for(&rays, spec, SonarSpec::paper(), SonarImageModel::paper(1));
        let poses = poses_for(&rays, 100 + k as u64, 150);
        let cpu = cpu_lidar(&lidar, &rays, &poses);
        let mut out = vec![f32::NAN; cpu.len()];
        g.lidar_scans(&poses, None, 0, &mut out).expect("GPU LiDAR");
        let worst = compare_ranges(
            &format!("LiDAR {name}"),
            &out,
            &cpu,
            spec.beams,
            spec.max_range_m,
        );
        let far = cpu
            .iter()
            .filter(|&&c| c > 9.5 && c < spec.max_range_m)
            .count();
        let none = cpu.iter().filter(|&&c| c == spec.max_range_m).count();
        eprintln!(
            "LiDAR {name}: {} poses, {} beams, worst |GPU - CPU| = {worst:e} m \
             ({far} hits beyond 9.5 m, {none} beams with no hit)",
            poses.len(),
            cpu.len()
        );
    }
}

#[test]
fn lidar_noise_matches_cpu() {
    if !have_adapter("lidar_noise_matches_cpu") {
        return;
    }
    let spec = LidarSpec::hokuyo_ust10lx();
    let lidar = CpuLidar::new(spec);
    let noises = [
        LidarNoise::ust10lx(42),
        // Heavy: clamping at 0 and at the maximum, and many dropouts.
        LidarNoise {
            range_std_m: 0.5,
            dropout_probability: 0.05,
            seed: 0xdead_beef_0123_4567,
        },
    ];
    for (k, (name, rays)) in scenes().into_iter().enumerate() {
        let mut g = gpu_for(&rays, spec, SonarSpec::paper(), SonarImageModel::paper(1));
        let poses = poses_for(&rays, 200 + k as u64, 90);
        let clean = cpu_lidar(&lidar, &rays, &poses);
        for noise in &noises {
            let first_pose_id = 1000 * k as u32 + 7;
            let cpu: Vec<f32> = clean
                .iter()
                .enumerate()
                .map(|(i, &r)| {
                    let pose = first_pose_id.wrapping_add((i / spec.beams) as u32);
                    noise.apply(r, spec.max_range_m, pose, (i % spec.beams) as u32)
                })
                .collect();
            let mut out = vec![f32::NAN; cpu.len()];
            g.lidar_scans(&poses, Some(noise), first_pose_id, &mut out)
                .expect("GPU LiDAR with noise");
            let mut worst = 0.0f32;
            let mut dropouts = 0;
            for (i, (&gv, &cv)) in out.iter().zip(&cpu).enumerate() {
                let d = (gv - cv).abs();
                assert!(
                    d <= RANGE_TOL_M,
                    "noisy LiDAR {name}: pose {} beam {}: GPU {gv}, CPU {cv}",
                    i / spec.beams,
                    i % spec.beams
                );
                if cv == spec.max_range_m && clean[i] < spec.max_range_m {
                    dropouts += 1;
                }
                if cv == spec.max_range_m {
                    assert_eq!(gv, cv, "noisy LiDAR {name}: dropout or no hit at {i}");
                }
                worst = worst.max(d);
            }
            eprintln!(
                "noisy LiDAR {name} (std {} m, dropout {}): worst |GPU - CPU| = {worst:e} m, \
                 {dropouts} dropouts on hits",
                noise.range_std_m, noise.dropout_probability
            );
        }
    }
}

/// Entry of a 2D ray into a circle, in f64.
fn circle_entry_f64(o: [f64; 2], d: [f64; 2], c: [f64; 2], r: f64) -> Option<f64> {
    let (ocx, ocy) = (c[0] - o[0], c[1] - o[1]);
    let a = d[0] * d[0] + d[1] * d[1];
    let b = ocx * d[0] + ocy * d[1];
    let cc = ocx * ocx + ocy * ocy - r * r;
    let disc = b * b - a * cc;
    (disc >= 0.0 && cc > 0.0 && b > 0.0).then(|| (b - disc.sqrt()) / a)
}

#[test]
fn lidar_grazing_cylinder_hits_match_cpu_and_f64() {
    if !have_adapter("lidar_grazing_cylinder_hits_match_cpu_and_f64") {
        return;
    }
    // A single-beam LiDAR (straight ahead) passing a riser's axis at r (1 -+ 1e-4): just
    // hitting, or just missing, from several distances, bearings and tilts.
    let (cx, cy, r) = (2.5f32, 2.5f32, 0.3f32);
    let scene = Scene::from_toml_str(
        "name = \"riser\"\n[tank]\nsize_x_m = 10.0\nsize_y_m = 10.0\nheight_m = 3.5\n\
         [[obstacles]]\nshape = \"cylinder\"\ncenter_m = [2.5, 2.5]\nradius_m = 0.3\n",
        "riser",
    )
    .expect("scene");
    let rays = RayScene::from_scene(&scene);
    let spec = LidarSpec {
        beams: 1,
        fov_rad: 0.0,
        max_range_m: 20.0,
    };
    let lidar = CpuLidar::new(spec);
    let mut g = gpu_for(&rays, spec, SonarSpec::paper(), SonarImageModel::paper(1));
    let mut poses = Vec::new();
    let mut want = Vec::new();
    for &dist in &[0.8f64, 2.0, 4.0, 6.5] {
        for k in 0..12 {
            let bearing = 3.0 + 0.1 * k as f64;
            let o = [
                cx as f64 + dist * bearing.cos(),
                cy as f64 + dist * bearing.sin(),
            ];
            for (side, frac) in [(-1.0f64, 1.0 - 1e-4), (1.0, 1.0 - 1e-4), (1.0, 1.0 + 1e-4)] {
                let h = r as f64 * frac;
                let heading = (bearing + std::f64::consts::PI) + side * (h / dist).asin();
                let o32 = Vec3::new(o[0] as f32, o[1] as f32, 1.5);
                // Level, and pitched a little (the ray still meets the side below the top).
                for pitch in [0.0f32, 0.02] {
                    let pose = SensorPose {
                        position: o32,
                        rotation: Quat::from_rotation_z(heading as f32)
                            * Quat::from_rotation_y(pitch),
                    };
                    poses.push(pose);
                    let d = pose.rotation * Vec3::X;
                    let w = circle_entry_f64(
                        [o32.x as f64, o32.y as f64],
                        [d.x as f64, d.y as f64],
                        [cx as f64, cy as f64],
                        r as f64,
                    ); // the parameter along the unit 3D direction: the range
                    want.push(w);
                }
            }
        }
    }
    let cpu = cpu_lidar(&lidar, &rays, &poses);
    let mut out = vec![f32::NAN; poses.len()];
    g.lidar_scans(&poses, None, 0, &mut out).expect("GPU LiDAR");
    let worst_cpu = compare_ranges("grazing", &out, &cpu, 1, spec.max_range_m);
    let mut worst_f64 = 0.0f64;
    let mut hits = 0;
    for (i, w) in want.iter().enumerate() {
        // Rays passing at r (1 + 1e-4) miss the riser in f64; both back ends must then
        // reach the far wall, not the riser.
        match w {
            Some(t) if *t < 10.0 => {
                hits += 1;
                worst_f64 = worst_f64.max((out[i] as f64 - t).abs());
                assert!(
                    (out[i] as f64 - t).abs() <= 1e-4,
                    "pose {i}: GPU {} vs f64 {t}",
                    out[i]
                );
            }
            _ => assert!(out[i] as f64 > 2.0, "pose {i}: GPU {} on a miss", out[i]),
        }
    }
    eprintln!(
        "grazing: {} rays ({hits} grazing hits): worst |GPU - CPU| = {worst_cpu:e} m, \
         worst |GPU - f64| = {worst_f64:e} m",
        poses.len()
    );
}

#[test]
fn sonar_first_returns_match_cpu() {
    if !have_adapter("sonar_first_returns_match_cpu") {
        return;
    }
    let spec = SonarSpec::paper();
    let sonar = CpuSonar::new(spec);
    for (k, (name, rays)) in scenes().into_iter().enumerate() {
        let mut g = gpu_for(
            &rays,
            LidarSpec::hokuyo_ust10lx(),
            spec,
            SonarImageModel::paper(1),
        );
        let poses = poses_for(&rays, 300 + k as u64, 60);
        let cpu = cpu_sonar(&sonar, &rays, &poses);
        let mut out = vec![f32::NAN; cpu.len()];
        g.sonar_first_returns(&poses, &mut out).expect("GPU sonar");
        let worst = compare_ranges(
            &format!("sonar {name}"),
            &out,
            &cpu,
            spec.beams,
            spec.max_range_m,
        );
        eprintln!(
            "sonar first returns {name}: {} poses: worst |GPU - CPU| = {worst:e} m",
            poses.len()
        );
    }
}

fn cpu_images(
    imager: &CpuSonarImager,
    rays: &RayScene,
    poses: &[SensorPose],
    first_pose_id: u32,
) -> (Vec<f32>, Vec<f32>) {
    let spec = imager.spec();
    let mut img = SonarImage::new(spec);
    let mut intensity = Vec::with_capacity(poses.len() * spec.beams * spec.bins);
    let mut first = Vec::with_capacity(poses.len() * spec.beams);
    for (i, p) in poses.iter().enumerate() {
        imager.render(rays, p, first_pose_id.wrapping_add(i as u32), &mut img);
        intensity.extend_from_slice(&img.intensity);
        first.extend_from_slice(&img.first_return_m);
    }
    (intensity, first)
}

fn gpu_images(
    g: &mut GpuSensors,
    poses: &[SensorPose],
    first_pose_id: u32,
) -> (Vec<f32>, Vec<f32>) {
    let spec = *g.sonar_spec();
    let mut intensity = vec![f32::NAN; poses.len() * spec.beams * spec.bins];
    let mut first = vec![f32::NAN; poses.len() * spec.beams];
    g.sonar_images(poses, first_pose_id, &mut intensity, &mut first)
        .expect("GPU sonar images");
    (intensity, first)
}

#[test]
fn sonar_images_match_cpu_without_noise() {
    if !have_adapter("sonar_images_match_cpu_without_noise") {
        return;
    }
    let spec = SonarSpec::paper();
    let model = SonarImageModel::paper(5).noiseless();
    let imager = CpuSonarImager::new(spec, model);
    let (beams, bins) = (spec.beams, spec.bins);
    let bin_m = spec.max_range_m / bins as f32;
    for (k, (name, rays)) in scenes().into_iter().enumerate() {
        let mut g = gpu_for(&rays, LidarSpec::hokuyo_ust10lx(), spec, model);
        let poses = poses_for(&rays, 400 + k as u64, 24);
        let (ci, cf) = cpu_images(&imager, &rays, &poses, 0);
        let (gi, gf) = gpu_images(&mut g, &poses, 0);
        let (mut worst_total, mut worst_cum, mut worst_first) = (0.0f64, 0.0f64, 0.0f32);
        let (mut bins_differ, mut firsts_differ) = (0usize, 0usize);
        for row in 0..poses.len() * beams {
            let c = &ci[row * bins..(row + 1) * bins];
            let gr = &gi[row * bins..(row + 1) * bins];
            let (tc, tg) = (
                c.iter().map(|&v| v as f64).sum::<f64>(),
                gr.iter().map(|&v| v as f64).sum::<f64>(),
            );
            let rel = (tg - tc).abs() / tc.abs().max(1e-3);
            worst_total = worst_total.max(rel);
            assert!(rel <= 1e-4, "{name}: row {row}: totals GPU {tg}, CPU {tc}");
            // Cumulative sums: GPU's at bin b between the CPU's at b - 1 and b + 1.
            let mut cum_c = Vec::with_capacity(bins);
            let mut acc = 0.0f64;
            for &v in c {
                acc += v as f64;
                cum_c.push(acc);
            }
            let tol = 1e-4 * tc.abs().max(1e-3);
            let mut acc_g = 0.0f64;
            for (b, &v) in gr.iter().enumerate() {
                acc_g += v as f64;
                let lo = if b > 0 { cum_c[b - 1] } else { 0.0 };
                let hi = cum_c[(b + 1).min(bins - 1)];
                let off = (lo - tol - acc_g).max(acc_g - hi - tol).max(0.0);
                worst_cum = worst_cum.max((acc_g - cum_c[b]).abs() / tc.abs().max(1e-3));
                assert!(
                    off == 0.0,
                    "{name}: row {row} bin {b}: GPU cumulative {acc_g} outside CPU [{lo}, {hi}]"
                );
                if (v - c[b]).abs() > 1e-5 * c[b].abs().max(1e-3) {
                    bins_differ += 1;
                }
            }
            let d = (gf[row] - cf[row]).abs();
            assert!(
                d <= bin_m * 1.0001,
                "{name}: row {row}: first return GPU {}, CPU {}",
                gf[row],
                cf[row]
            );
            if d > 0.0 {
                firsts_differ += 1;
            }
            worst_first = worst_first.max(d);
        }
        eprintln!(
            "noiseless images {name}: {} poses: worst relative total {worst_total:e}, worst \
             relative cumulative {worst_cum:e}, {bins_differ} of {} bins differ (> 1e-5 rel), \
             first returns: {firsts_differ} differ, worst {worst_first} m",
            poses.len(),
            gi.len()
        );
    }
}

#[test]
fn sonar_images_match_cpu_with_speckle_and_noise_floor() {
    if !have_adapter("sonar_images_match_cpu_with_speckle_and_noise_floor") {
        return;
    }
    let spec = SonarSpec::paper();
    let model = SonarImageModel::paper(0x5eed);
    let imager = CpuSonarImager::new(spec, model);
    let (beams, bins) = (spec.beams, spec.bins);
    let bin_m = spec.max_range_m / bins as f32;
    for (k, (name, rays)) in scenes().into_iter().enumerate() {
        let mut g = gpu_for(&rays, LidarSpec::hokuyo_ust10lx(), spec, model);
        let poses = poses_for(&rays, 500 + k as u64, 24);
        let first_pose_id = 77 + 1000 * k as u32;
        let (ci, cf) = cpu_images(&imager, &rays, &poses, first_pose_id);
        let (gi, gf) = gpu_images(&mut g, &poses, first_pose_id);
        let mut worst_rel = 0.0f32;
        let mut mismatched = 0usize;
        let mut lonely = 0usize;
        let mut far_firsts = 0usize;
        for row in 0..poses.len() * beams {
            let c = &ci[row * bins..(row + 1) * bins];
            let gr = &gi[row * bins..(row + 1) * bins];
            let bad: Vec<bool> = c
                .iter()
                .zip(gr)
                .map(|(&c, &g)| (g - c).abs() > 1e-4 * c.abs().max(1e-3))
                .collect();
            for b in 0..bins {
                if bad[b] {
                    mismatched += 1;
                    let neighbour = (b > 0 && bad[b - 1]) || (b + 1 < bins && bad[b + 1]);
                    if !neighbour {
                        lonely += 1;
                    }
                } else {
                    worst_rel = worst_rel.max((gr[b] - c[b]).abs() / c[b].abs().max(1e-3));
                }
            }
            let d = (gf[row] - cf[row]).abs();
            if d > bin_m * 1.0001 {
                far_firsts += 1;
                assert!(
                    bad.iter().any(|&b| b),
                    "{name}: row {row}: first returns GPU {} and CPU {} differ by more than \
                     a bin although every bin agrees",
                    gf[row],
                    cf[row]
                );
            }
        }
        let total = gi.len();
        eprintln!(
            "noisy images {name}: {} poses: worst relative bin difference {worst_rel:e} where \
             bins agree; {mismatched} of {total} bins differ (an echo changed bins; {lonely} \
             without a differing neighbour); {far_firsts} first returns differ by more than a bin",
            poses.len()
        );
        assert!(
            mismatched as f64 <= 1e-4 * total as f64,
            "{name}: {mismatched} of {total} bins differ"
        );
        // A moved echo changes two neighbouring bins; a lone differing bin needs another cause
        // (a hit on an edge whose nearest surface differs), which must stay rare.
        assert!(
            lonely <= 1 + mismatched / 4,
            "{name}: {lonely} of {mismatched} differing bins have no differing neighbour"
        );
    }
}

#[test]
fn batch_splitting_is_invisible() {
    if !have_adapter("batch_splitting_is_invisible") {
        return;
    }
    let rays = RayScene::from_scene(&Scene::builtin("env2").expect("env2"));
    let lidar = LidarSpec::hokuyo_ust10lx();
    let sonar = SonarSpec::paper();
    let mut g = gpu_for(&rays, lidar, sonar, SonarImageModel::paper(9));
    let mut rng = ChaCha8Rng::seed_from_u64(600);
    let poses: Vec<SensorPose> = (0..1000)
        .map(|n| random_free_pose(&mut rng, &rays, [0.0, 0.3, 1.4][n % 3]))
        .collect();
    let noise = LidarNoise::ust10lx(3);
    let id0 = u32::MAX - 500; // pose ids wrap inside the batch

    // LiDAR with noise: one batch of 1000, batches of 64, one pose at a time.
    let mut whole = vec![f32::NAN; 1000 * lidar.beams];
    g.lidar_scans(&poses, Some(&noise), id0, &mut whole)
        .expect("1000");
    for size in [64usize, 1] {
        let mut parts = vec![f32::NAN; whole.len()];
        for (c, (p, o)) in poses
            .chunks(size)
            .zip(parts.chunks_mut(size * lidar.beams))
            .enumerate()
        {
            let id = id0.wrapping_add((c * size) as u32);
            g.lidar_scans(p, Some(&noise), id, o).expect("part");
        }
        assert!(
            whole
                .iter()
                .zip(&parts)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "LiDAR: batches of {size} differ from one batch of 1000"
        );
    }

    // Sonar first returns.
    let mut whole = vec![f32::NAN; 1000 * sonar.beams];
    g.sonar_first_returns(&poses, &mut whole).expect("1000");
    for size in [64usize, 1] {
        let mut parts = vec![f32::NAN; whole.len()];
        for (p, o) in poses.chunks(size).zip(parts.chunks_mut(size * sonar.beams)) {
            g.sonar_first_returns(p, o).expect("part");
        }
        assert!(
            whole
                .iter()
                .zip(&parts)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "sonar: batches of {size} differ from one batch of 1000"
        );
    }

    // Images: 130 poses are split internally into 64 + 64 + 2 (an image is 1 MB).
    let img_poses = &poses[..130];
    let (wi, wf) = gpu_images(&mut g, img_poses, id0);
    for size in [64usize, 1] {
        for (c, p) in img_poses.chunks(size).enumerate() {
            let start = c * size;
            let (pi, pf) = gpu_images(&mut g, p, id0.wrapping_add(start as u32));
            let row = sonar.beams * sonar.bins;
            assert!(
                pi.iter()
                    .zip(&wi[start * row..(start + p.len()) * row])
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "images: batches of {size} differ from one batch of 130 (poses from {start})"
            );
            assert!(
                pf.iter()
                    .zip(&wf[start * sonar.beams..(start + p.len()) * sonar.beams])
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "image first returns: batches of {size} differ"
            );
        }
    }
}

#[test]
fn lidar_batches_beyond_one_chunk_split_invisibly() {
    if !have_adapter("lidar_batches_beyond_one_chunk_split_invisibly") {
        return;
    }
    // More poses than one dispatch chunk holds (8192): the split must not show.
    let rays = RayScene::from_scene(&Scene::builtin("env1").expect("env1"));
    let spec = LidarSpec::hokuyo_ust10lx();
    let mut g = gpu_for(&rays, spec, SonarSpec::paper(), SonarImageModel::paper(1));
    let mut rng = ChaCha8Rng::seed_from_u64(700);
    let poses: Vec<SensorPose> = (0..8192 + 37)
        .map(|n| random_free_pose(&mut rng, &rays, [0.0, 0.3][n % 2]))
        .collect();
    let noise = LidarNoise::ust10lx(8);
    let mut whole = vec![f32::NAN; poses.len() * spec.beams];
    g.lidar_scans(&poses, Some(&noise), 11, &mut whole)
        .expect("whole");
    let tail = 8192 - 5;
    let mut part = vec![f32::NAN; (poses.len() - tail) * spec.beams];
    g.lidar_scans(&poses[tail..], Some(&noise), 11 + tail as u32, &mut part)
        .expect("tail");
    assert!(
        whole[tail * spec.beams..]
            .iter()
            .zip(&part)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "the poses past the first chunk differ"
    );
    // And against the CPU, noise included.
    let lidar = CpuLidar::new(spec);
    let clean = cpu_lidar(&lidar, &rays, &poses[8190..8200]);
    for (i, &c) in clean.iter().enumerate() {
        let (p, b) = (8190 + i / spec.beams, i % spec.beams);
        let want = noise.apply(c, spec.max_range_m, 11 + p as u32, b as u32);
        let got = whole[p * spec.beams + b];
        assert!(
            (got - want).abs() <= RANGE_TOL_M,
            "pose {p} beam {b}: {got} vs {want}"
        );
    }
}

#[test]
fn wrong_output_lengths_are_errors() {
    if !have_adapter("wrong_output_lengths_are_errors") {
        return;
    }
    let rays = RayScene::from_scene(&Scene::builtin("env1").expect("env1"));
    let mut g = gpu_for(
        &rays,
        LidarSpec::hokuyo_ust10lx(),
        SonarSpec::paper(),
        SonarImageModel::paper(1),
    );
    let poses = [SensorPose::level(0.0, 0.0, 1.0, 0.0)];
    let mut short = vec![0.0f32; 10];
    assert!(g.lidar_scans(&poses, None, 0, &mut short).is_err());
    assert!(g.sonar_first_returns(&poses, &mut short).is_err());
    let mut fr = vec![0.0f32; 256];
    assert!(g.sonar_images(&poses, 0, &mut short, &mut fr).is_err());
    // Still usable afterwards, and an empty batch is fine.
    let mut out = vec![0.0f32; 1081];
    g.lidar_scans(&poses, None, 0, &mut out).expect("scan");
    g.lidar_scans(&[], None, 0, &mut []).expect("empty");
    assert!(
        (out[540] - 5.0).abs() < 1e-4,
        "straight ahead to the +x wall: {}",
        out[540]
    );
}

/// Rays per second on the adapter at hand; run with
/// `cargo test --release --test gpu -- --ignored --nocapture gpu_timing`.
#[test]
#[ignore]
fn gpu_timing() {
    if !have_adapter("gpu_timing") {
        return;
    }
    use std::time::Instant;
    let rays = RayScene::from_scene(&Scene::builtin("env2").expect("env2"));
    let spec = LidarSpec::hokuyo_ust10lx();
    let sonar = SonarSpec::paper();
    let mut g = gpu_for(&rays, spec, sonar, SonarImageModel::paper(1));
    let mut rng = ChaCha8Rng::seed_from_u64(800);
    let poses: Vec<SensorPose> = (0..8192)
        .map(|n| random_free_pose(&mut rng, &rays, [0.0, 0.3][n % 2]))
        .collect();
    let mut out = vec![0.0f32; poses.len() * spec.beams];
    for n in [1usize, 64, 1024, 8192] {
        let o = &mut out[..n * spec.beams];
        g.lidar_scans(&poses[..n], None, 0, o).expect("warm-up");
        let reps = (8192 / n).clamp(3, 200);
        let t = Instant::now();
        for _ in 0..reps {
            g.lidar_scans(&poses[..n], None, 0, o).expect("scan");
        }
        let s = t.elapsed().as_secs_f64() / reps as f64;
        eprintln!(
            "LiDAR batch {n:5}: {:8.3} ms per call, {:6.1} Mrays/s",
            s * 1e3,
            (n * spec.beams) as f64 / s / 1e6
        );
    }
    let lidar = CpuLidar::new(spec);
    let t = Instant::now();
    let cpu = cpu_lidar(&lidar, &rays, &poses[..1024]);
    let s = t.elapsed().as_secs_f64();
    eprintln!(
        "CPU LiDAR (one thread), 1024 scans: {:6.1} Mrays/s [{}]",
        (1024 * spec.beams) as f64 / s / 1e6,
        cpu.len()
    );
    let mut fr = vec![0.0f32; 64 * sonar.beams];
    for n in [1usize, 16, 64] {
        g.sonar_first_returns(&poses[..n], &mut fr[..n * sonar.beams])
            .expect("warm-up");
        let reps = 5;
        let t = Instant::now();
        for _ in 0..reps {
            g.sonar_first_returns(&poses[..n], &mut fr[..n * sonar.beams])
                .expect("first");
        }
        let s = t.elapsed().as_secs_f64() / reps as f64;
        eprintln!(
            "sonar first returns batch {n:3}: {:8.3} ms per call, {:6.1} Mrays/s",
            s * 1e3,
            (n * sonar.beams * sonar.rays_per_beam()) as f64 / s / 1e6
        );
    }
    let per_image = sonar.beams * sonar.bins;
    let mut intensity = vec![0.0f32; 64 * per_image];
    for n in [1usize, 8, 64] {
        g.sonar_images(
            &poses[..n],
            0,
            &mut intensity[..n * per_image],
            &mut fr[..n * sonar.beams],
        )
        .expect("warm-up");
        let reps = 3;
        let t = Instant::now();
        for _ in 0..reps {
            g.sonar_images(
                &poses[..n],
                0,
                &mut intensity[..n * per_image],
                &mut fr[..n * sonar.beams],
            )
            .expect("image");
        }
        let s = t.elapsed().as_secs_f64() / reps as f64;
        eprintln!(
            "sonar images batch {n:3}: {:8.3} ms per image",
            s * 1e3 / n as f64
        );
    }
    let imager = CpuSonarImager::new(sonar, SonarImageModel::paper(1));
    let mut img = SonarImage::new(&sonar);
    let t = Instant::now();
    for (i, p) in poses[..16].iter().enumerate() {
        imager.render(&rays, p, i as u32, &mut img);
    }
    eprintln!(
        "CPU sonar image (one thread): {:8.3} ms per image",
        t.elapsed().as_secs_f64() * 1e3 / 16.0
    );
}

#[test]
fn gl_backend_matches_cpu_too() {
    if !have_adapter("gl_backend_matches_cpu_too") {
        return;
    }
    // The same kernels through wgpu's GL back end (llvmpipe here), where one is present.
    let (name, rays) = scenes().remove(2);
    let lidar = LidarSpec::hokuyo_ust10lx();
    let sonar = SonarSpec::paper();
    let model = SonarImageModel::paper(21).noiseless();
    let mut g = match GpuSensors::new_with_backends(&rays, lidar, sonar, model, gpu::Backends::GL) {
        Ok(g) => g,
        Err(e) => {
            eprintln!("gl_backend_matches_cpu_too: skipped: {e}");
            return;
        }
    };
    eprintln!("adapter: {}", g.adapter_description());
    let poses = poses_for(&rays, 900, 30);
    let cpu = cpu_lidar(&CpuLidar::new(lidar), &rays, &poses);
    let mut out = vec![f32::NAN; cpu.len()];
    g.lidar_scans(&poses, None, 0, &mut out).expect("GL LiDAR");
    let w1 = compare_ranges(
        &format!("GL LiDAR {name}"),
        &out,
        &cpu,
        lidar.beams,
        lidar.max_range_m,
    );
    let cpu = cpu_sonar(&CpuSonar::new(sonar), &rays, &poses);
    let mut out = vec![f32::NAN; cpu.len()];
    g.sonar_first_returns(&poses, &mut out).expect("GL sonar");
    let w2 = compare_ranges(
        &format!("GL sonar {name}"),
        &out,
        &cpu,
        sonar.beams,
        sonar.max_range_m,
    );
    let imager = CpuSonarImager::new(sonar, model);
    let (ci, cf) = cpu_images(&imager, &rays, &poses[..8], 3);
    let (gi, gf) = gpu_images(&mut g, &poses[..8], 3);
    let bin_m = sonar.max_range_m / sonar.bins as f32;
    let mut w3 = 0.0f64;
    for row in 0..8 * sonar.beams {
        let r = row * sonar.bins..(row + 1) * sonar.bins;
        let tc: f64 = ci[r.clone()].iter().map(|&v| v as f64).sum();
        let tg: f64 = gi[r].iter().map(|&v| v as f64).sum();
        let rel = (tg - tc).abs() / tc.abs().max(1e-3);
        assert!(rel <= 1e-4, "GL image row {row}: totals {tg} vs {tc}");
        assert!(
            (gf[row] - cf[row]).abs() <= bin_m * 1.0001,
            "GL first return row {row}"
        );
        w3 = w3.max(rel);
    }
    eprintln!(
        "GL {name}: LiDAR worst {w1:e} m, sonar first returns worst {w2:e} m, image totals \
         worst relative {w3:e}"
    );
}

/// Moving boxes (a team's other hulls, `set_movers`) in the GPU's LiDAR scans and sonar first
/// returns, as the CPU casts meet them; a pose inside a box (a vehicle's own hull) sees through
/// it; clearing them gives the fixed scene's ranges again.
#[test]
fn moving_boxes_match_cpu() {
    if !have_adapter("moving_boxes_match_cpu") {
        return;
    }
    let lidar_spec = LidarSpec::hokuyo_ust10lx();
    let sonar_spec = SonarSpec::paper();
    let (lidar, sonar) = (CpuLidar::new(lidar_spec), CpuSonar::new(sonar_spec));
    let mut rays = RayScene::from_scene(&Scene::builtin("env2").unwrap());
    let movers: Vec<(Vec3, Quat, [f32; 3])> = vec![
        (
            Vec3::new(1.0, 0.5, 1.5),
            Quat::from_rotation_z(0.4),
            [0.25, 0.25, 0.1],
        ),
        (
            Vec3::new(-1.5, -0.5, 1.4),
            Quat::from_rotation_z(-1.1) * Quat::from_rotation_x(0.2),
            [0.3, 0.25, 0.12],
        ),
        (
            Vec3::new(0.2, -2.0, 1.6),
            Quat::from_rotation_y(0.15),
            [0.25, 0.25, 0.1],
        ),
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let mut poses: Vec<SensorPose> = (0..40)
        .map(|_| {
            let (x, y) = (
                rng.random_range(-2.5..2.5f32),
                rng.random_range(-2.5..2.5f32),
            );
            let yaw = rng.random_range(-3.1..3.1f32);
            SensorPose::level(x, y, rng.random_range(1.3..1.7f32), yaw)
        })
        .collect();
    // One pose inside the first box: its own hull.
    poses.push(SensorPose::level(1.0, 0.5, 1.5, 0.3));
    let mut g = gpu_for(&rays, lidar_spec, sonar_spec, SonarImageModel::paper(1));
    let fixed_lidar = cpu_lidar(&lidar, &rays, &poses);
    rays.set_movers(movers.iter().copied());
    g.set_movers(&movers).expect("movers set");
    let cpu = cpu_lidar(&lidar, &rays, &poses);
    let changed = cpu.iter().zip(&fixed_lidar).filter(|(a, b)| a != b).count();
    assert!(changed > 200, "the boxes stop beams ({changed})");
    let beams = lidar_spec.beams;
    let own = poses.len() - 1;
    let mut others = rays.clone();
    others.set_movers(movers[1..].iter().copied());
    let without_own = cpu_lidar(&lidar, &others, &poses[own..]);
    assert!(
        cpu[own * beams..] == without_own[..],
        "a pose inside a box sees through it (and meets the others)"
    );
    let mut out = vec![f32::NAN; cpu.len()];
    g.lidar_scans(&poses, None, 0, &mut out).expect("GPU LiDAR");
    let worst = compare_ranges(
        "LiDAR with movers",
        &out,
        &cpu,
        beams,
        lidar_spec.max_range_m,
    );
    let cpu_s = cpu_sonar(&sonar, &rays, &poses);
    let mut out_s = vec![f32::NAN; cpu_s.len()];
    g.sonar_first_returns(&poses, &mut out_s)
        .expect("GPU sonar");
    compare_ranges(
        "sonar with movers",
        &out_s,
        &cpu_s,
        sonar_spec.beams,
        sonar_spec.max_range_m,
    );
    eprintln!("movers: {changed} LiDAR beams stopped by them, worst |GPU - CPU| = {worst:e} m");
    g.set_movers(&[]).expect("cleared");
    let mut again = vec![f32::NAN; cpu.len()];
    g.lidar_scans(&poses, None, 0, &mut again)
        .expect("GPU LiDAR");
    compare_ranges(
        "LiDAR movers cleared",
        &again,
        &fixed_lidar,
        beams,
        lidar_spec.max_range_m,
    );
    let too_many = vec![movers[0]; gpu::MAX_MOVERS + 1];
    assert!(g.set_movers(&too_many).is_err());
}

/// The sonar image with moving boxes: their echoes come at their range with their own faces'
/// normals (`RayScene::surface_at` and its WGSL twin), so the GPU's images match the CPU's as
/// without them (per-beam totals within 1e-4 relative, first returns within one bin), and the
/// boxes change the image.
#[test]
fn sonar_images_with_moving_boxes_match_cpu() {
    if !have_adapter("sonar_images_with_moving_boxes_match_cpu") {
        return;
    }
    let spec = SonarSpec::paper();
    let model = SonarImageModel::paper(5).noiseless();
    let imager = CpuSonarImager::new(spec, model);
    let mut rays = RayScene::from_scene(&Scene::builtin("env2").unwrap());
    let movers = [
        (
            Vec3::new(1.2, 0.0, 1.5),
            Quat::from_rotation_z(0.5),
            [0.25, 0.25, 0.1],
        ),
        (
            Vec3::new(0.0, 1.3, 1.45),
            Quat::from_rotation_z(-0.3) * Quat::from_rotation_y(0.2),
            [0.3, 0.25, 0.12],
        ),
    ];
    let poses: Vec<SensorPose> = (0..12)
        .map(|k| {
            let a = k as f32 * 0.5;
            SensorPose::level(
                -0.5 + 0.1 * a.cos(),
                -0.4 + 0.1 * a.sin(),
                1.5,
                0.2 * k as f32 - 0.4,
            )
        })
        .collect();
    let (fixed, _) = cpu_images(&imager, &rays, &poses, 0);
    let mut g = gpu_for(&rays, LidarSpec::hokuyo_ust10lx(), spec, model);
    rays.set_movers(movers);
    g.set_movers(&movers).expect("movers set");
    let (ci, cf) = cpu_images(&imager, &rays, &poses, 0);
    let (gi, gf) = gpu_images(&mut g, &poses, 0);
    assert!(ci != fixed, "the boxes change the image");
    let (beams, bins) = (spec.beams, spec.bins);
    let bin_m = spec.max_range_m / bins as f32;
    for row in 0..poses.len() * beams {
        let (tc, tg) = (
            ci[row * bins..(row + 1) * bins]
                .iter()
                .map(|&v| v as f64)
                .sum::<f64>(),
            gi[row * bins..(row + 1) * bins]
                .iter()
                .map(|&v| v as f64)
                .sum::<f64>(),
        );
        let rel = (tg - tc).abs() / tc.abs().max(1e-3);
        assert!(rel <= 1e-4, "row {row}: totals GPU {tg}, CPU {tc}");
        assert!(
            (gf[row] - cf[row]).abs() <= bin_m * 1.0001,
            "row {row}: first returns"
        );
    }
}

/// Each pose its own moving boxes (`*_with_movers`, a batch of teams: each vehicle meets its own
/// teammates' hulls): the GPU's LiDAR scans, sonar first returns and sonar images match the
/// CPU's casts in a scene holding just that pose's boxes, past the shared set's room (the
/// scene buffer grows); a shared call after them meets the shared boxes again.
#[test]
fn per_pose_moving_boxes_match_cpu() {
    if !have_adapter("per_pose_moving_boxes_match_cpu") {
        return;
    }
    let lidar_spec = LidarSpec::hokuyo_ust10lx();
    let sonar_spec = SonarSpec::paper();
    let model = SonarImageModel::paper(3).noiseless();
    let (lidar, sonar) = (CpuLidar::new(lidar_spec), CpuSonar::new(sonar_spec));
    let imager = CpuSonarImager::new(sonar_spec, model);
    let rays = RayScene::from_scene(&Scene::builtin("env2").unwrap());
    let mut rng = ChaCha8Rng::seed_from_u64(91);
    let mut movers = PoseMovers::new();
    let mut poses = Vec::new();
    for i in 0..48 {
        let (x, y) = (
            rng.random_range(-2.5..2.5f32),
            rng.random_range(-2.5..2.5f32),
        );
        let yaw = rng.random_range(-3.1..3.1f32);
        poses.push(SensorPose::level(x, y, 1.5, yaw));
        // 0 to 4 boxes, most ahead of the pose within the sonar's range.
        let boxes: Vec<Hull> = (0..i % 5)
            .map(|_| {
                let (r, a) = (
                    rng.random_range(0.8..3.0f32),
                    yaw + rng.random_range(-0.6..0.6f32),
                );
                (
                    Vec3::new(x + r * a.cos(), y + r * a.sin(), rng.random_range(1.4..1.6)),
                    Quat::from_rotation_z(rng.random_range(-3.0..3.0f32))
                        * Quat::from_rotation_x(rng.random_range(-0.2..0.2f32)),
                    [0.25, 0.25, 0.1],
                )
            })
            .collect();
        movers.push_pose(boxes);
    }
    assert!(movers.boxes().len() > 4 * gpu::MAX_MOVERS);
    let per_pose = |i: usize| {
        let mut own = rays.clone();
        own.set_movers(movers.of_pose(i).iter().copied());
        own
    };
    let (mut cpu_l, mut cpu_s, mut cpu_i, mut cpu_f) = (vec![], vec![], vec![], vec![]);
    for (i, p) in poses.iter().enumerate() {
        let own = per_pose(i);
        cpu_l.extend(cpu_lidar(&lidar, &own, std::slice::from_ref(p)));
        cpu_s.extend(cpu_sonar(&sonar, &own, std::slice::from_ref(p)));
        let (im, first) = cpu_images(&imager, &own, std::slice::from_ref(p), i as u32);
        cpu_i.extend(im);
        cpu_f.extend(first);
    }
    let fixed = cpu_lidar(&lidar, &rays, &poses);
    let changed = cpu_l.iter().zip(&fixed).filter(|(a, b)| a != b).count();
    assert!(changed > 500, "the boxes stop beams ({changed})");

    let mut g = gpu_for(&rays, lidar_spec, sonar_spec, model);
    let shared = [(
        Vec3::new(0.0, 0.0, 1.5),
        Quat::from_rotation_z(0.3),
        [0.3, 0.3, 0.2],
    )];
    g.set_movers(&shared).expect("shared movers");
    let mut out = vec![f32::NAN; cpu_l.len()];
    g.lidar_scans_with_movers(&poses, &movers, None, 0, &mut out)
        .expect("GPU LiDAR");
    let worst = compare_ranges(
        "LiDAR, per-pose movers",
        &out,
        &cpu_l,
        lidar_spec.beams,
        lidar_spec.max_range_m,
    );
    let mut out_s = vec![f32::NAN; cpu_s.len()];
    g.sonar_first_returns_with_movers(&poses, &movers, &mut out_s)
        .expect("GPU sonar");
    compare_ranges(
        "sonar, per-pose movers",
        &out_s,
        &cpu_s,
        sonar_spec.beams,
        sonar_spec.max_range_m,
    );
    let (beams, bins) = (sonar_spec.beams, sonar_spec.bins);
    let mut gi = vec![f32::NAN; poses.len() * beams * bins];
    let mut gf = vec![f32::NAN; poses.len() * beams];
    g.sonar_images_with_movers(&poses, &movers, 0, &mut gi, &mut gf)
        .expect("GPU images");
    let bin_m = sonar_spec.max_range_m / bins as f32;
    for row in 0..poses.len() * beams {
        let total = |v: &[f32]| {
            v[row * bins..(row + 1) * bins]
                .iter()
                .map(|&x| x as f64)
                .sum::<f64>()
        };
        let (tc, tg) = (total(&cpu_i), total(&gi));
        let rel = (tg - tc).abs() / tc.abs().max(1e-3);
        assert!(rel <= 1e-4, "row {row}: totals GPU {tg}, CPU {tc}");
        assert!(
            (gf[row] - cpu_f[row]).abs() <= bin_m * 1.0001,
            "row {row}: first returns"
        );
    }
    eprintln!(
        "per-pose movers: {} boxes, {changed} LiDAR beams stopped, worst {worst:e} m",
        movers.boxes().len()
    );

    // The shared box again, after the per-pose calls overwrote its place.
    let mut with_shared = rays.clone();
    with_shared.set_movers(shared);
    let cpu_shared = cpu_lidar(&lidar, &with_shared, &poses);
    g.lidar_scans(&poses, None, 0, &mut out).expect("GPU LiDAR");
    compare_ranges(
        "LiDAR, shared movers after per-pose ones",
        &out,
        &cpu_shared,
        lidar_spec.beams,
        lidar_spec.max_range_m,
    );
    let mut short = PoseMovers::new();
    short.push_pose([]);
    let e = g
        .lidar_scans_with_movers(&poses, &short, None, 0, &mut out)
        .unwrap_err()
        .to_string();
    assert!(e.contains("1 poses") && e.contains("48"), "{e}");
}

/// A batch of teams sensed on the GPU (`VecTeamEnv`, each vehicle meeting its own teammates'
/// hulls) plays what the CPU-sensed batch plays: the same physics, rewards and ends, and
/// observations within the range tolerance (relative to the sensor's maximum range).
#[test]
fn batch_of_teams_sensed_on_the_gpu_matches_the_cpu() {
    use huauv::physics::VehicleParams;
    use huauv::scene::Domain;
    use huauv::sensors::bulk::BackendChoice;
    use huauv::task::Action;
    use huauv::team::VecTeamEnv;
    if !have_adapter("batch_of_teams_sensed_on_the_gpu_matches_the_cpu") {
        return;
    }
    let mut scene = Scene::builtin("env2").unwrap();
    scene.task.vehicles = 3;
    scene.task.horizon_steps = 150;
    for domain in [Domain::Air, Domain::Water] {
        let make = |b| VecTeamEnv::new(scene.clone(), domain, VehicleParams::builtin(), 6, b);
        let mut cpu = make(BackendChoice::Cpu).unwrap();
        let mut gpu = make(BackendChoice::Gpu).unwrap();
        assert!(gpu.backend_description().starts_with("gpu"));
        let seeds: Vec<u64> = (0..6).map(|t| 500 + t).collect();
        assert_eq!(cpu.reset(&seeds).unwrap(), gpu.reset(&seeds).unwrap());
        let (mut compared, mut worst) = (0usize, 0.0f32);
        for step in 0..120 {
            let actions: Vec<Vec<Action>> = (0..6)
                .map(|t| {
                    (0..3)
                        .map(|k| Action {
                            v_m_s: 0.3,
                            w_rad_s: 0.4 * ((step + 7 * t + 3 * k) as f32 * 0.07).sin(),
                            climb_m_s: 0.0,
                        })
                        .collect()
                })
                .collect();
            let (a, b) = (cpu.step(&actions).unwrap(), gpu.step(&actions).unwrap());
            for (t, (a, b)) in a.iter().zip(&b).enumerate() {
                let (Ok(a), Ok(b)) = (a, b) else {
                    assert_eq!(a.is_ok(), b.is_ok(), "team {t} step {step}");
                    continue;
                };
                assert_eq!(a.done, b.done);
                for (ra, rb) in a.results.iter().zip(&b.results) {
                    let (Some(ra), Some(rb)) = (ra, rb) else {
                        assert_eq!(ra.is_some(), rb.is_some());
                        continue;
                    };
                    assert_eq!(
                        ra.reward.to_bits(),
                        rb.reward.to_bits(),
                        "{domain} step {step}"
                    );
                    assert_eq!((ra.terminated, ra.truncated), (rb.terminated, rb.truncated));
                    for (x, y) in ra.observation.values.iter().zip(&rb.observation.values) {
                        worst = worst.max((x - y).abs());
                    }
                    compared += 1;
                }
            }
        }
        assert!(
            compared > 1000,
            "{domain}: {compared} observations compared"
        );
        // Ranges agree within RANGE_TOL_M; observations scale them by 1 / max range (<= 1).
        assert!(
            worst <= RANGE_TOL_M,
            "{domain}: worst observation difference {worst}"
        );
        eprintln!("{domain}: {compared} team observations, worst |GPU - CPU| = {worst:e}");
    }
}
