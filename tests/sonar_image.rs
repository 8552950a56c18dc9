//! The CPU sonar image: geometry of the echoes, the cosine law, reflectivity, first returns,
//! seeded speckle.

use huauv::Scene;
use huauv::sensors::cpu::CpuSonar;
use huauv::sensors::{
    CpuSonarImager, RayScene, SensorPose, SonarImage, SonarImageModel, SonarSpec,
};

fn render(scene: &Scene, model: SonarImageModel, pose: SensorPose, id: u32) -> SonarImage {
    let spec = SonarSpec::paper();
    let imager = CpuSonarImager::new(spec, model);
    let mut img = SonarImage::new(&spec);
    imager.render(&RayScene::from_scene(scene), &pose, id, &mut img);
    img
}

fn row(img: &SonarImage, beam: usize) -> &[f32] {
    &img.intensity[beam * img.bins..(beam + 1) * img.bins]
}

fn deep_tank() -> Scene {
    Scene::from_toml_str(
        "name = \"deep\"\n[tank]\nsize_x_m = 100.0\nsize_y_m = 100.0\nheight_m = 12.0\n\
         [water]\nsurface_z_m = 11.0\nhold_z_m = 5.0\n",
        "deep",
    )
    .unwrap()
}

#[test]
fn a_wall_ahead_echoes_in_its_range_bins_and_sets_the_first_return() {
    let scene = Scene::builtin("env1").unwrap();
    let model = SonarImageModel::paper(0).noiseless();
    let img = render(&scene, model, SensorPose::level(0.0, 0.0, 1.5, 0.0), 0);
    let bin_m = 20.0 / 1000.0;
    // The two middle beams look almost straight at the wall 5 m ahead.
    for beam in [127, 128] {
        let r = row(&img, beam);
        let first = r.iter().position(|v| *v > 0.0).unwrap();
        assert_eq!(
            first,
            (5.0 / bin_m) as usize,
            "beam {beam}: echo starts at the wall"
        );
        // The vertical aperture spreads it over r / cos(7.5 deg): under 5 cm, a few bins.
        let last = r.iter().rposition(|v| *v > 0.0).unwrap();
        assert!(last - first <= 3, "spread {} bins", last - first);
        let fr = img.first_return_m[beam];
        assert!((fr - 5.0).abs() <= bin_m, "first return {fr}");
    }
}

#[test]
fn echo_follows_the_cosine_law_and_the_reflectivity() {
    let scene = Scene::builtin("env1").unwrap();
    let model = SonarImageModel {
        absorption_db_per_m: 0.0,
        ..SonarImageModel::paper(0).noiseless()
    };
    // From (3, -3) the +x wall is the first thing a beam sees at either heading.
    let total = |yaw: f32| -> f32 {
        let img = render(&scene, model, SensorPose::level(3.0, -3.0, 1.5, yaw), 0);
        row(&img, 128).iter().sum()
    };
    let straight = total(0.0);
    // Every ray of the beam hits the wall: sum = gain * rho * mean cos(incidence).
    let expected = model.gain * model.reflectivity_wall;
    assert!(
        (straight - expected).abs() < 0.01 * expected,
        "{straight} vs {expected}"
    );
    let oblique = total(60f32.to_radians());
    assert!(
        (oblique / straight - 0.5).abs() < 0.01,
        "cos 60 deg: ratio {}",
        oblique / straight
    );

    // A riser ahead echoes brighter than the wall behind it.
    let env2 = Scene::builtin("env2").unwrap();
    let img = render(
        &env2,
        model,
        SensorPose::level(0.0, 0.0, 1.5, 45f32.to_radians()),
        0,
    );
    let r = row(&img, 128);
    let riser_bin = ((2.5f32.hypot(2.5) - 0.3) / 0.02) as usize;
    let peak = r[riser_bin - 2..riser_bin + 3]
        .iter()
        .cloned()
        .fold(0.0, f32::max);
    assert!(
        peak > model.gain * model.reflectivity_wall * 0.5,
        "riser echo {peak}"
    );
    assert!((img.first_return_m[128] - (2.5f32.hypot(2.5) - 0.3)).abs() < 0.03);
}

#[test]
fn absorption_dims_far_echoes() {
    let scene = Scene::builtin("env1").unwrap();
    let model = SonarImageModel {
        absorption_db_per_m: 0.5,
        ..SonarImageModel::paper(0).noiseless()
    };
    let near: f32 = row(
        &render(&scene, model, SensorPose::level(3.0, 0.0, 1.5, 0.0), 0),
        128,
    )
    .iter()
    .sum();
    let far: f32 = row(
        &render(&scene, model, SensorPose::level(-3.0, 0.0, 1.5, 0.0), 0),
        128,
    )
    .iter()
    .sum();
    // 2 m vs 8 m: two-way 0.5 dB/m over 6 m more = 6 dB, a factor 10^(-0.6).
    let ratio = far / near;
    assert!((ratio - 10f32.powf(-0.6)).abs() < 0.01, "ratio {ratio}");
}

#[test]
fn no_return_reads_exactly_max_range_never_a_sentinel() {
    let img = render(
        &deep_tank(),
        SonarImageModel::paper(3),
        SensorPose::level(0.0, 0.0, 5.0, 0.3),
        0,
    );
    assert!(img.first_return_m.iter().all(|r| *r == 20.0));
    // Only the noise floor, below the threshold.
    assert!(img.intensity.iter().all(|v| *v < 0.05));
}

#[test]
fn image_first_returns_agree_with_the_geometric_first_returns() {
    let scene = Scene::builtin("env2").unwrap();
    let spec = SonarSpec::paper();
    let geometric = CpuSonar::new(spec);
    let ray_scene = RayScene::from_scene(&scene);
    for (k, yaw) in [0.0f32, 0.7, 1.9, -2.4].iter().enumerate() {
        let pose = SensorPose::level(-1.0 + k as f32 * 0.5, 0.4, 1.5, *yaw);
        let img = render(&scene, SonarImageModel::paper(0).noiseless(), pose, 0);
        let mut geo = vec![0.0; spec.beams];
        geometric.first_returns(&ray_scene, &pose, &mut geo);
        for b in 0..spec.beams {
            // Different ray grids (32 x 2 vs 8 x 2) and bin quantisation: within 3 bins.
            assert!(
                (img.first_return_m[b] - geo[b]).abs() < 0.06,
                "beam {b}: {} vs {}",
                img.first_return_m[b],
                geo[b]
            );
        }
    }
}

#[test]
fn speckle_is_seeded_per_pose() {
    let scene = Scene::builtin("env2").unwrap();
    let pose = SensorPose::level(0.5, -0.5, 1.5, 0.4);
    let a = render(&scene, SonarImageModel::paper(7), pose, 12);
    let b = render(&scene, SonarImageModel::paper(7), pose, 12);
    assert_eq!(a, b);
    let c = render(&scene, SonarImageModel::paper(8), pose, 12);
    let d = render(&scene, SonarImageModel::paper(7), pose, 13);
    assert_ne!(a.intensity, c.intensity);
    assert_ne!(a.intensity, d.intensity);
    // Speckle has mean 1: over many echoes the mean is kept.
    let clean = render(&scene, SonarImageModel::paper(7).noiseless(), pose, 12);
    let (s_clean, s_noisy): (f64, f64) = (
        clean.intensity.iter().map(|v| *v as f64).sum(),
        a.intensity.iter().map(|v| *v as f64).sum::<f64>() - 0.01 * a.intensity.len() as f64,
    );
    assert!(
        (s_noisy / s_clean - 1.0).abs() < 0.1,
        "{s_noisy} vs {s_clean}"
    );
}

#[test]
fn png_is_written_with_one_column_per_beam() {
    let scene = Scene::builtin("env2").unwrap();
    let img = render(
        &scene,
        SonarImageModel::paper(1),
        SensorPose::level(0.0, 0.0, 1.5, 0.8),
        0,
    );
    let dir = std::env::temp_dir().join(format!("huauv-sonar-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("frame.png");
    img.write_png(&path).unwrap();
    let png = image::open(&path).unwrap().to_luma8();
    assert_eq!((png.width(), png.height()), (256, 1000));
    assert!(png.pixels().any(|p| p.0[0] > 128), "some bright echo");
    std::fs::remove_dir_all(&dir).ok();
}
