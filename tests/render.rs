//! The off-screen renderer: frames are checked for content, not just for existing.
//!
//! Every test that renders needs a wgpu adapter (software ones count: lavapipe, llvmpipe).
//! With none, a test prints why and passes, unless the environment variable `CI` is `true`,
//! where it fails: CI must not silently skip the renderer's tests.
//!
//! Colours are predicted with `render::shade_rgb8` (the host twin of the shader's lighting)
//! and compared within `COLOR_TOL`, since GPUs may round the last bit differently.

use std::time::Instant;

use huauv::physics::VehicleParams;
use huauv::render::{self, CameraView, FrameState, Renderer, palette};
use huauv::{Domain, Error, MonitoringEnv, Scene};
use image::RgbaImage;
use rapier3d::glamx::{Quat, Vec3};

/// Per-channel tolerance on predicted 8-bit colours (rounding of the unorm conversion).
const COLOR_TOL: i32 = 2;
/// The vehicle's centre height in these tests (m): the scenes' hold height.
const VEHICLE_Z_M: f32 = 1.5;
const VEHICLE_HALF_M: [f32; 3] = [0.25, 0.25, 0.10];

/// Whether an adapter exists; without one, fails under `CI=true`, else says why.
fn have_adapter(test: &str) -> bool {
    if !render::available_adapters().is_empty() {
        return true;
    }
    let why = "no wgpu adapter (Vulkan or GL); for software Vulkan install lavapipe \
               (Debian: mesa-vulkan-drivers)";
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!("{test}: CI=true and {why}");
    }
    eprintln!("{test}: skipped: {why}");
    false
}

fn renderer(test: &str, scene: &Scene, domain: Domain, w: u32, h: u32) -> Option<Renderer> {
    if !have_adapter(test) {
        return None;
    }
    let r = Renderer::new(scene, domain, w, h).expect("renderer builds");
    eprintln!("{test}: adapter: {}", r.adapter_description());
    Some(r)
}

fn env2() -> Scene {
    Scene::builtin("env2").expect("env2 is built in")
}

/// A frame with the vehicle level at `(x, y)` facing `yaw_rad`, the LiDAR's wedge, and three
/// targets well away from the test pixels (the second one pursued).
fn frame(x: f32, y: f32, yaw_rad: f32) -> FrameState {
    FrameState {
        vehicle_position: Vec3::new(x, y, VEHICLE_Z_M),
        vehicle_rotation: Quat::from_rotation_z(yaw_rad),
        vehicle_half_extents_m: VEHICLE_HALF_M,
        targets_xy_m: vec![[1.5, 3.8], [3.8, -1.2], [-1.2, -3.8]],
        target_sigma: vec![0.0, 0.6, 1.5],
        targets_z_m: Vec::new(),
        pursued: 1,
        sensor_half_fov_rad: 135f32.to_radians(),
        sensor_range_m: 10.0,
        sensor_scan: Vec::new(),
        sense_radius_m: 1.0,
        trail_m: Vec::new(),
        trail_under_water: Vec::new(),
        teammates: Vec::new(),
    }
}

/// The pixel (RGB) `view` shows at the scene point `p_m`.
fn pixel_at(r: &Renderer, img: &RgbaImage, f: &FrameState, view: CameraView, p_m: Vec3) -> [u8; 3] {
    let [u, v] = r
        .project_to_pixel(f, view, p_m)
        .unwrap_or_else(|| panic!("{p_m} is outside the {view:?} image"));
    let px = img.get_pixel(u as u32, v as u32).0;
    [px[0], px[1], px[2]]
}

fn close(got: [u8; 3], want: [u8; 3], tol: i32) -> bool {
    got.iter()
        .zip(want)
        .all(|(g, w)| (*g as i32 - w as i32).abs() <= tol)
}

fn assert_color(got: [u8; 3], want: [u8; 3], what: &str) {
    assert!(
        close(got, want, COLOR_TOL),
        "{what}: got {got:?}, expected {want:?} (+-{COLOR_TOL})"
    );
}

/// The colour of an up-facing opaque surface.
fn up(rgb: [f32; 3]) -> [u8; 3] {
    render::shade_rgb8(rgb, Vec3::Z)
}

/// `src` (an up-facing translucent surface) blended over the 8-bit colour `dst`.
fn blend_up(src: [f32; 4], dst: [u8; 3]) -> [u8; 3] {
    let s = up([src[0], src[1], src[2]]);
    std::array::from_fn(|i| (src[3] * s[i] as f32 + (1.0 - src[3]) * dst[i] as f32).round() as u8)
}

/// Mean pixel position of the pixels within `tol` of `rgb`, and their count.
fn centroid_of(img: &RgbaImage, rgb: [u8; 3], tol: i32) -> ([f32; 2], usize) {
    let (mut sx, mut sy, mut n) = (0.0f64, 0.0f64, 0usize);
    for (x, y, p) in img.enumerate_pixels() {
        if close([p[0], p[1], p[2]], rgb, tol) {
            sx += x as f64 + 0.5;
            sy += y as f64 + 0.5;
            n += 1;
        }
    }
    let n_f = n.max(1) as f64;
    ([(sx / n_f) as f32, (sy / n_f) as f32], n)
}

/// A floor point behind the vehicle at the origin facing +x: in the LiDAR's 90 deg blind
/// spot, outside the sensing ring, between grid lines, clear of obstacles and targets.
const BLIND_FLOOR_M: Vec3 = Vec3::new(-3.5, 0.5, 0.0);

#[test]
fn top_view_of_env2_shows_cylinders_floor_and_overlays() {
    let scene = env2();
    let Some(mut r) = renderer("top_view_of_env2", &scene, Domain::Air, 640, 480) else {
        return;
    };
    let f = frame(0.0, 0.0, 0.0);
    let img = r.render(&f, CameraView::Top).expect("frame renders");
    assert_eq!(img.dimensions(), (640, 480));

    let cylinder = up(palette::OBSTACLE_RGB);
    for o in &scene.obstacles {
        let [x, y] = o.center_m();
        let top = Vec3::new(x, y, o.height_m(&scene.tank));
        let got = pixel_at(&r, &img, &f, CameraView::Top, top);
        assert_color(got, cylinder, &format!("cylinder top at ({x}, {y})"));
    }
    assert_eq!(scene.obstacles.len(), 4);

    let floor = up(palette::FLOOR_RGB);
    let got = pixel_at(&r, &img, &f, CameraView::Top, BLIND_FLOOR_M);
    assert_color(got, floor, "open floor in the LiDAR's blind spot");

    // In front of the vehicle the floor is under the LiDAR's translucent wedge.
    let ahead = Vec3::new(3.5, 0.5, 0.0);
    let wedge = palette::wedge_rgba(Domain::Air);
    let got = pixel_at(&r, &img, &f, CameraView::Top, ahead);
    assert_color(got, blend_up(wedge, floor), "floor under the LiDAR wedge");
    assert!(!close(got, floor, 8), "the wedge tints the floor: {got:?}");

    // With the sensor and the ring off, that floor is plain again.
    let bare = FrameState {
        sensor_range_m: 0.0,
        sense_radius_m: 0.0,
        ..f.clone()
    };
    let img_bare = r.render(&bare, CameraView::Top).expect("frame renders");
    let got = pixel_at(&r, &img_bare, &bare, CameraView::Top, ahead);
    assert_color(got, floor, "open floor with the sensor overlay off");

    // The sensing ring (1 m around the vehicle) shows where the wedge is not.
    let on_ring = Vec3::new(-1.0, 0.0, VEHICLE_Z_M);
    let with = pixel_at(&r, &img, &f, CameraView::Top, on_ring);
    let without = pixel_at(&r, &img_bare, &bare, CameraView::Top, on_ring);
    assert!(
        with[1] > without[1] + 30 && with[2] > without[2] + 30,
        "the cyan sensing ring shows: {with:?} vs {without:?}"
    );

    // The pursued target sits in a white ring, above the wedge's plane.
    let [tx, ty] = f.targets_xy_m[f.pursued];
    let ring = Vec3::new(tx + 0.34, ty, VEHICLE_Z_M + 0.01);
    let got = pixel_at(&r, &img, &f, CameraView::Top, ring);
    assert_color(got, up(palette::PURSUED_RGB), "ring of the pursued target");
}

#[test]
fn vehicle_pixels_follow_the_vehicle() {
    let scene = env2();
    // 600 px rows (2400 bytes) are padded to 2560 bytes in the readback: sheared rows would
    // smear the vehicle and move its centroid.
    let Some(mut r) = renderer("vehicle_pixels", &scene, Domain::Air, 600, 450) else {
        return;
    };
    let vehicle = up(palette::VEHICLE_RGB);
    let top_z = VEHICLE_Z_M + VEHICLE_HALF_M[2];
    let a = frame(-1.0, -1.5, 0.3);
    let b = frame(1.5, 1.0, -0.8);
    let img_a = r.render(&a, CameraView::Top).expect("frame renders");
    let img_b = r.render(&b, CameraView::Top).expect("frame renders");
    let centre_a = Vec3::new(-1.0, -1.5, top_z);
    let centre_b = Vec3::new(1.5, 1.0, top_z);

    let here = |img, f, p| pixel_at(&r, img, f, CameraView::Top, p);
    assert_color(here(&img_a, &a, centre_a), vehicle, "vehicle at A, frame A");
    assert_color(here(&img_b, &b, centre_b), vehicle, "vehicle at B, frame B");
    assert!(
        !close(here(&img_b, &b, centre_a), vehicle, 10),
        "A empty in frame B"
    );
    assert!(
        !close(here(&img_a, &a, centre_b), vehicle, 10),
        "B empty in frame A"
    );

    // Its hull's pixels cover the hull's top (HULL_FRACTION of the 0.5 m x 0.5 m box across)
    // and their centroid moves with it.
    let metres_per_px = {
        let p0 = r.project_to_pixel(&a, CameraView::Top, Vec3::ZERO).unwrap();
        let p1 = r.project_to_pixel(&a, CameraView::Top, Vec3::X).unwrap();
        1.0 / (p1[0] - p0[0])
    };
    let hull = render::HULL_FRACTION;
    let expected_px =
        4.0 * hull * hull * VEHICLE_HALF_M[0] * VEHICLE_HALF_M[1] / metres_per_px.powi(2);
    for (img, f, centre) in [(&img_a, &a, centre_a), (&img_b, &b, centre_b)] {
        let (c, n) = centroid_of(img, vehicle, COLOR_TOL);
        let want = r.project_to_pixel(f, CameraView::Top, centre).unwrap();
        assert!(
            (n as f32 - expected_px).abs() < 0.25 * expected_px,
            "{n} vehicle pixels, expected about {expected_px:.0}"
        );
        assert!(
            (c[0] - want[0]).hypot(c[1] - want[1]) < 1.5,
            "vehicle pixels centred at {c:?}, projected centre {want:?}"
        );
    }
}

#[test]
fn chase_view_is_not_blank_and_differs_from_the_top_view() {
    let scene = env2();
    let Some(mut r) = renderer("chase_view", &scene, Domain::Air, 330, 240) else {
        return;
    };
    let f = frame(-2.0, 0.5, 0.4);
    let chase = r.render(&f, CameraView::Chase).expect("frame renders");
    let top = r.render(&f, CameraView::Top).expect("frame renders");
    assert_eq!(chase.dimensions(), (330, 240));

    let differing = chase
        .pixels()
        .zip(top.pixels())
        .filter(|(a, b)| {
            a.0.iter()
                .zip(b.0)
                .any(|(x, y)| (*x as i32 - y as i32).abs() > 8)
        })
        .count();
    let total = (330 * 240) as usize;
    assert!(
        differing > total / 3,
        "only {differing} of {total} pixels differ from the top view"
    );

    let background = palette::AIR_BACKGROUND_RGB.map(|c| (c * 255.0).round() as u8);
    let scene_pixels = chase
        .pixels()
        .filter(|p| !close([p[0], p[1], p[2]], background, 1))
        .count();
    assert!(
        scene_pixels > total / 2,
        "only {scene_pixels} of {total} pixels show the scene"
    );
    let mut colours: Vec<[u8; 3]> = chase.pixels().map(|p| [p[0], p[1], p[2]]).collect();
    colours.sort_unstable();
    colours.dedup();
    assert!(colours.len() > 50, "{} distinct colours", colours.len());

    // The camera looks down on the vehicle from behind: its top is in the picture.
    let top_centre = f.vehicle_position + Vec3::Z * VEHICLE_HALF_M[2];
    let got = pixel_at(&r, &chase, &f, CameraView::Chase, top_centre);
    assert_color(
        got,
        up(palette::VEHICLE_RGB),
        "vehicle top in the chase view",
    );
}

#[test]
fn water_domain_shows_the_surface_tint() {
    let scene = env2();
    let Some(mut air) = renderer("water_tint", &scene, Domain::Air, 320, 240) else {
        return;
    };
    let mut water = Renderer::new(&scene, Domain::Water, 320, 240).expect("renderer builds");
    let f = FrameState {
        sensor_half_fov_rad: 45f32.to_radians(),
        sensor_range_m: 20.0,
        ..frame(0.0, 0.0, 0.0)
    };
    let img_air = air.render(&f, CameraView::Top).expect("frame renders");
    let img_water = water.render(&f, CameraView::Top).expect("frame renders");

    let floor_air = pixel_at(&air, &img_air, &f, CameraView::Top, BLIND_FLOOR_M);
    let floor_water = pixel_at(&water, &img_water, &f, CameraView::Top, BLIND_FLOOR_M);
    assert_color(floor_air, up(palette::FLOOR_RGB), "floor in air");
    assert_color(
        floor_water,
        blend_up(palette::WATER_RGBA, up(palette::FLOOR_RGB)),
        "floor under the water surface",
    );
    assert!(
        floor_water[2] as i32 - floor_water[0] as i32
            > floor_air[2] as i32 - floor_air[0] as i32 + 40,
        "water tints the floor blue: {floor_water:?} vs {floor_air:?}"
    );

    // The risers stand above the surface (3.5 m vs 3 m): their tops are untinted.
    let o = &scene.obstacles[0];
    let [x, y] = o.center_m();
    let top = Vec3::new(x, y, o.height_m(&scene.tank));
    let got = pixel_at(&water, &img_water, &f, CameraView::Top, top);
    assert_color(got, up(palette::OBSTACLE_RGB), "riser top above the water");

    // The chase camera (above the surface here) sees the tint too, and a darker background.
    let chase_air = air.render(&f, CameraView::Chase).expect("frame renders");
    let chase_water = water.render(&f, CameraView::Chase).expect("frame renders");
    let blueness = |img: &RgbaImage| {
        img.pixels().map(|p| p[2] as f64 - p[0] as f64).sum::<f64>()
            / (img.width() * img.height()) as f64
    };
    assert!(
        blueness(&chase_water) > blueness(&chase_air) + 10.0,
        "chase view in water is bluer: {:.1} vs {:.1}",
        blueness(&chase_water),
        blueness(&chase_air)
    );
}

#[test]
fn images_have_the_requested_size() {
    let scene = Scene::builtin("env1").expect("env1 is built in");
    assert!(matches!(
        Renderer::new(&scene, Domain::Air, 0, 10),
        Err(Error::State(_))
    ));
    if !have_adapter("image_sizes") {
        // Without an adapter, building is a clear error, not a panic.
        let built = Renderer::new(&scene, Domain::Air, 8, 8);
        assert!(matches!(built, Err(Error::Gpu(_))), "{built:?}");
        return;
    }
    let f = frame(0.5, -0.5, 1.0);
    // Odd widths exercise the 256-byte row padding of the readback.
    for (w, h) in [(1, 1), (37, 23), (64, 200), (641, 97)] {
        let mut r = Renderer::new(&scene, Domain::Water, w, h).expect("renderer builds");
        assert_eq!(r.size(), (w, h));
        for view in [CameraView::Top, CameraView::Chase] {
            let img = r.render(&f, view).expect("frame renders");
            assert_eq!(img.dimensions(), (w, h), "{view:?} at {w} x {h}");
        }
        // render_into resizes a mismatched image.
        let mut img = RgbaImage::new(3, 5);
        r.render_into(&f, CameraView::Top, &mut img)
            .expect("frame renders");
        assert_eq!(img.dimensions(), (w, h));
    }
}

#[test]
fn bad_frames_are_errors() {
    let scene = env2();
    let Some(mut r) = renderer("bad_frames", &scene, Domain::Air, 16, 16) else {
        return;
    };
    let mut f = frame(0.0, 0.0, 0.0);
    f.target_sigma.pop();
    assert!(matches!(
        r.render(&f, CameraView::Top),
        Err(Error::State(_))
    ));
    let mut f = frame(0.0, 0.0, 0.0);
    f.vehicle_position.x = f32::NAN;
    assert!(matches!(
        r.render(&f, CameraView::Chase),
        Err(Error::State(_))
    ));
    // A refused frame leaves the renderer usable.
    r.render(&frame(0.0, 0.0, 0.0), CameraView::Top)
        .expect("frame renders");
}

#[test]
fn frame_from_env_reads_the_episode() {
    for (domain, half_fov_deg, range_m) in
        [(Domain::Air, 135.0f32, 10.0), (Domain::Water, 45.0, 20.0)]
    {
        let mut env = MonitoringEnv::new(env2(), domain, VehicleParams::builtin());
        assert!(
            render::frame_from_env(&env).is_none(),
            "no frame before reset"
        );
        env.reset(7);
        let f = render::frame_from_env(&env).expect("a frame after reset");
        let body = env.world().expect("episode").body_state();
        let targets = env.targets().expect("episode");
        assert_eq!(f.vehicle_position, body.position);
        assert_eq!(f.vehicle_rotation, body.rotation);
        assert_eq!(f.vehicle_half_extents_m, env.vehicle().body.half_extents_m);
        assert_eq!(f.targets_xy_m.len(), 3);
        assert_eq!(f.target_sigma, targets.sigma);
        assert_eq!(f.targets_xy_m[2], targets.targets[2].position_m.to_array());
        assert_eq!(f.pursued, targets.pursued());
        assert!((f.sensor_half_fov_rad - half_fov_deg.to_radians()).abs() < 1e-6);
        assert_eq!(f.sensor_range_m, range_m);
        assert_eq!(f.sense_radius_m, env.scene().task.sense_radius_m);
    }
}

#[test]
fn png_is_written_atomically_and_reads_back() {
    let dir = std::env::temp_dir().join(format!("huauv-render-png-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("frame.png");
    let img = RgbaImage::from_fn(13, 7, |x, y| {
        image::Rgba([x as u8 * 10, y as u8 * 30, 7, 255])
    });
    render::write_png(&img, &path).expect("PNG written");
    let back = image::open(&path).expect("PNG reads").to_rgba8();
    assert_eq!(back, img);
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .expect("temp dir lists")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name() != "frame.png")
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
    // A missing directory is an error, not a panic.
    assert!(render::write_png(&img, &dir.join("missing/frame.png")).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Prints the cost of one 640 x 480 frame (render + readback) per view; no assertion, since
/// the figure depends on the adapter and the load of the machine.
#[test]
fn frame_cost_640x480() {
    let scene = env2();
    if !have_adapter("frame_cost") {
        return;
    }
    let t0 = Instant::now();
    let mut r = Renderer::new(&scene, Domain::Water, 640, 480).expect("renderer builds");
    eprintln!(
        "frame_cost: Renderer::new 640x480 water: {:.1} ms",
        t0.elapsed().as_secs_f64() * 1e3
    );
    let mut img = RgbaImage::new(640, 480);
    const FRAMES: u32 = 30;
    for view in [CameraView::Top, CameraView::Chase] {
        for i in 0..3 {
            r.render_into(&frame(0.1 * i as f32, 0.0, 0.0), view, &mut img)
                .expect("frame renders");
        }
        let t0 = Instant::now();
        for i in 0..FRAMES {
            let f = frame(-2.0 + 0.1 * i as f32, 0.5, 0.05 * i as f32);
            r.render_into(&f, view, &mut img).expect("frame renders");
        }
        let ms = t0.elapsed().as_secs_f64() * 1e3 / FRAMES as f64;
        eprintln!(
            "frame_cost: {view:?} 640x480 water, render + readback: {ms:.2} ms/frame on {}",
            r.adapter_description()
        );
    }
}

/// The wedge shows what the sensor saw: given a scan whose beams ahead read 2 m (a wall), the
/// floor 1.5 m ahead is under the wedge and the floor 3.5 m ahead is not; with a scan from the
/// environment, the wedge never reaches past the tank's walls.
#[test]
fn the_wedge_stops_where_the_scan_does() {
    let scene = env2();
    let Some(mut r) = renderer("wedge_stops_at_scan", &scene, Domain::Air, 640, 480) else {
        return;
    };
    let floor = up(palette::FLOOR_RGB);
    let wedge = palette::wedge_rgba(Domain::Air);
    let scan: Vec<[f32; 2]> = (0..1081)
        .map(|i| {
            let a = (-135.0 + 0.25 * i as f32).to_radians();
            [a, if a.abs() < 0.5 { 2.0 } else { 10.0 }]
        })
        .collect();
    let f = FrameState {
        sensor_scan: scan,
        ..frame(0.0, 0.0, 0.0)
    };
    let img = r.render(&f, CameraView::Top).expect("frame renders");
    let near = pixel_at(&r, &img, &f, CameraView::Top, Vec3::new(1.5, 0.3, 0.0));
    assert_color(near, blend_up(wedge, floor), "floor inside the scan");
    let far = pixel_at(&r, &img, &f, CameraView::Top, Vec3::new(3.5, 0.5, 0.0));
    assert_color(far, floor, "floor past the scan's reach");

    // A real scan near a wall: the top view's margin outside the walls shows no wedge tint.
    let mut env = MonitoringEnv::new(scene.clone(), Domain::Air, VehicleParams::builtin());
    env.reset(4);
    let f = render::frame_from_env(&env).expect("episode running");
    assert_eq!(f.sensor_scan.len(), 1081);
    let Some(mut bare) = renderer("wedge_stops_at_scan", &scene, Domain::Air, 640, 480) else {
        return;
    };
    let without = FrameState {
        sensor_range_m: 0.0,
        ..f.clone()
    };
    let (img, img_without) = (
        bare.render(&f, CameraView::Top).expect("frame renders"),
        bare.render(&without, CameraView::Top)
            .expect("frame renders"),
    );
    let (hx, hy) = (scene.tank.half_x_m(), scene.tank.half_y_m());
    for k in 0..40 {
        let t = k as f32 / 40.0 * std::f32::consts::TAU;
        // 0.3 m outside the walls, all round.
        let p = Vec3::new((hx + 0.3) * t.cos().signum(), (hy + 0.3) * t.sin(), 0.0);
        let (a, b) = (
            pixel_at(&bare, &img, &f, CameraView::Top, p),
            pixel_at(&bare, &img_without, &without, CameraView::Top, p),
        );
        assert_eq!(a, b, "no wedge outside the tank at {p}");
    }
}

/// From under the water surface (the chase camera 2 m above a vehicle at the water domain's
/// hold depth, 0.75 m, is below the surface at 3 m) everything fades with distance into the
/// water's colour, the background too: no pixel shows the old empty background, the top rows
/// (past the far wall) are the water's colour, and a near thing is clearer than a far one.
#[test]
fn under_water_the_chase_view_fades_into_the_water_without_an_empty_band() {
    let scene = env2();
    let Some(mut r) = renderer("under_water_chase", &scene, Domain::Water, 320, 240) else {
        return;
    };
    let f = FrameState {
        vehicle_position: Vec3::new(-3.0, 0.0, 0.75),
        sensor_half_fov_rad: 45f32.to_radians(),
        sensor_range_m: 20.0,
        ..frame(-3.0, 0.0, 0.0)
    };
    let img = r.render(&f, CameraView::Chase).expect("frame renders");
    // The dark blue the water domain's background was before.
    let empty = [0.04f32, 0.14, 0.28].map(|c| (c * 255.0).round() as u8);
    let fog = palette::UNDERWATER_FOG_RGB.map(|c| (c * 255.0).round() as u8);
    assert_eq!(
        img.pixels()
            .filter(|p| close([p[0], p[1], p[2]], empty, 6))
            .count(),
        0,
        "no pixel shows the empty background"
    );
    for x in 0..img.width() {
        let p = img.get_pixel(x, 0);
        assert!(
            close([p[0], p[1], p[2]], fog, 60),
            "top row at x {x}: {p:?}, fog {fog:?}"
        );
    }
    // The vehicle's top (3.6 m from the camera) against the fog: still nearer its own colour.
    let top_centre = f.vehicle_position + Vec3::Z * VEHICLE_HALF_M[2];
    let got = pixel_at(&r, &img, &f, CameraView::Chase, top_centre);
    let own = up(palette::VEHICLE_RGB);
    let dist = |a: [u8; 3], b: [u8; 3]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (*x as i32 - y as i32).abs())
            .sum::<i32>()
    };
    assert!(
        dist(got, own) < dist(got, fog),
        "vehicle {got:?}: own {own:?}, fog {fog:?}"
    );
}

/// Above the water surface the water domain's chase view shows the sky over the far wall, as
/// the air domain's does (the tank is open to the room), not an empty dark band.
#[test]
fn above_the_surface_the_water_domain_shows_the_sky_over_the_walls() {
    let scene = env2();
    let Some(mut water) = renderer("sky_over_walls", &scene, Domain::Water, 320, 240) else {
        return;
    };
    // The vehicle at 1.5 m: the chase camera is 2 m above it, above the surface at 3 m.
    let f = frame(-3.0, 0.0, 0.0);
    let img = water.render(&f, CameraView::Chase).expect("frame renders");
    let sky = palette::AIR_BACKGROUND_RGB.map(|c| (c * 255.0).round() as u8);
    let old_dark = [0.04f32, 0.14, 0.28].map(|c| (c * 255.0).round() as u8);
    let top_row_sky = (0..img.width())
        .filter(|&x| {
            let p = img.get_pixel(x, 0);
            close([p[0], p[1], p[2]], sky, 1)
        })
        .count();
    assert!(
        top_row_sky > img.width() as usize / 2,
        "{top_row_sky} sky pixels"
    );
    assert!(!img.pixels().any(|p| close([p[0], p[1], p[2]], old_dark, 6)));
}

/// The trail is drawn as a ribbon in the colour of the medium along it: purple in air, blue
/// where the vehicle was under the water surface.
#[test]
fn the_trail_is_drawn_in_the_colour_of_its_medium() {
    let scene = env2();
    let Some(mut r) = renderer("trail_by_medium", &scene, Domain::Air, 640, 480) else {
        return;
    };
    let trail_m: Vec<[f32; 3]> = (0..31)
        .map(|k| [-3.0 + 0.2 * k as f32, -3.0, VEHICLE_Z_M])
        .collect();
    let trail_under_water = (0..31).map(|k| k >= 15).collect();
    let f = FrameState {
        sensor_range_m: 0.0,
        trail_m,
        trail_under_water,
        ..frame(0.0, 0.0, 0.0)
    };
    let img = r.render(&f, CameraView::Top).expect("frame renders");
    let at = |x: f32| {
        pixel_at(
            &r,
            &img,
            &f,
            CameraView::Top,
            Vec3::new(x, -3.0, VEHICLE_Z_M),
        )
    };
    assert_color(at(-2.0), up(palette::TRAIL_AIR_RGB), "trail in air");
    assert_color(at(2.0), up(palette::TRAIL_WATER_RGB), "trail under water");
    // Off the ribbon, the floor.
    let off = pixel_at(&r, &img, &f, CameraView::Top, Vec3::new(-2.5, -3.4, 0.0));
    assert_color(off, up(palette::FLOOR_RGB), "floor beside the trail");
    // A trail and its media must have one length.
    let bad = FrameState {
        trail_under_water: vec![false],
        ..f.clone()
    };
    assert!(matches!(
        r.render(&bad, CameraView::Top),
        Err(Error::State(_))
    ));
}

/// Each crossing of the water surface on the trail is marked by a ring, the latest one larger.
#[test]
fn crossings_of_the_surface_are_marked_on_the_trail() {
    let scene = env2();
    let Some(mut r) = renderer("trail_crossings", &scene, Domain::Air, 640, 480) else {
        return;
    };
    let trail_m: Vec<[f32; 3]> = (0..61)
        .map(|k| [-3.0 + 0.1 * k as f32, -3.0, VEHICLE_Z_M])
        .collect();
    // Under water from point 10 to point 49: crossings between 9 and 10, and 49 and 50.
    let trail_under_water = (0..61).map(|k| (10..50).contains(&k)).collect();
    let f = FrameState {
        sensor_range_m: 0.0,
        trail_m,
        trail_under_water,
        ..frame(0.0, 0.0, 0.0)
    };
    let img = r.render(&f, CameraView::Top).expect("frame renders");
    let at = |x: f32, dy: f32| {
        pixel_at(
            &r,
            &img,
            &f,
            CameraView::Top,
            Vec3::new(x, -3.0 + dy, VEHICLE_Z_M),
        )
    };
    let (old, recent) = (-3.0 + 0.95, -3.0 + 4.95);
    assert_color(
        at(old, 0.125),
        up(palette::CROSSING_RGB),
        "the older crossing's ring",
    );
    assert_color(
        at(recent, 0.37),
        up(palette::CROSSING_RGB),
        "the latest crossing's ring",
    );
    assert!(
        !close(at(old, 0.37), up(palette::CROSSING_RGB), 12),
        "the older crossing's ring is the small one"
    );
    // Along the trail away from the crossings, no ring.
    assert!(!close(at(-3.0 + 3.0, 0.125), up(palette::CROSSING_RGB), 12));
}

/// A team's frame: every other vehicle in its own colour (body and trail), and a ring in its
/// colour around the target it has claimed, one ring further out than vehicle 0's (which is
/// in vehicle 0's colour when there is a team).
#[test]
fn a_teams_frame_shows_each_vehicle_in_its_colour_with_its_claim() {
    use huauv::render::TeammateFrame;
    let scene = env2();
    let Some(mut r) = renderer("team_frame", &scene, Domain::Air, 640, 480) else {
        return;
    };
    let mate = |x: f32, y: f32, claimed: usize| TeammateFrame {
        position: Vec3::new(x, y, VEHICLE_Z_M),
        rotation: Quat::IDENTITY,
        half_extents_m: VEHICLE_HALF_M,
        sensor_half_fov_rad: 0.0,
        sensor_range_m: 0.0,
        sensor_scan: Vec::new(),
        trail_m: (0..11)
            .map(|k| [x - 2.0 + 0.1 * k as f32, y - 0.9, VEHICLE_Z_M])
            .collect(),
        claimed: Some(claimed),
    };
    let f = FrameState {
        sensor_range_m: 0.0,
        sense_radius_m: 0.0,
        teammates: vec![mate(-2.5, 2.5, 0), mate(2.5, 1.5, 1)],
        ..frame(0.0, 0.0, 0.0)
    };
    let img = r.render(&f, CameraView::Top).expect("frame renders");
    for (k, t) in f.teammates.iter().enumerate() {
        let rgb = palette::team_rgb(k + 1);
        let trail = pixel_at(
            &r,
            &img,
            &f,
            CameraView::Top,
            t.position + Vec3::new(-1.5, -0.9, 0.0),
        );
        assert_color(trail, up(rgb), &format!("teammate {k}'s trail"));
        let target = f.targets_xy_m[t.claimed.unwrap()];
        let ring_m = 0.34 + (k + 1) as f32 * 0.08;
        let ring = pixel_at(
            &r,
            &img,
            &f,
            CameraView::Top,
            Vec3::new(target[0] - ring_m, target[1], VEHICLE_Z_M),
        );
        assert_color(ring, up(rgb), &format!("teammate {k}'s claim"));
        let (_, n) = centroid_of(&img, up(rgb), COLOR_TOL);
        assert!(n > 20, "teammate {k}'s colour is drawn ({n} pixels)");
    }
    // Vehicle 0's claim (the pursued target 1) in its own colour.
    let t1 = f.targets_xy_m[1];
    let ring0 = pixel_at(
        &r,
        &img,
        &f,
        CameraView::Top,
        Vec3::new(t1[0] + 0.34, t1[1], VEHICLE_Z_M),
    );
    assert_color(ring0, up(palette::team_rgb(0)), "vehicle 0's claim");
    let bad = FrameState {
        teammates: vec![TeammateFrame {
            position: Vec3::new(f32::NAN, 0.0, 1.0),
            ..f.teammates[0].clone()
        }],
        ..f.clone()
    };
    assert!(matches!(
        r.render(&bad, CameraView::Top),
        Err(Error::State(_))
    ));
}
