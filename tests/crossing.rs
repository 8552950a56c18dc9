//! The air-water crossing (`physics::crossing`, a scene with `tank.water_level_m`): the force
//! on the vehicle is continuous through the surface at any attitude, the hull falls as a body
//! in air above it and floats neutral below, and a commanded crossing from 1 m above to 1 m
//! below and back settles within bounds.

use huauv::Domain;
use huauv::math::{EulerRot, Quat, Vec3};
use huauv::physics::crossing::{CrossingModel, HullImmersion};
use huauv::physics::fluid::{BodyState, FluidModel, GRAVITY_M_S2};
use huauv::physics::{SetPoint, StartPose, VehicleParams, World, Wrench};
use huauv::scene::Scene;

const DT: f32 = 0.01;

/// The crossing scene, with no wind and no current when `still`.
fn scene(still: bool) -> Scene {
    let mut scene = Scene::builtin("crossing").unwrap();
    if still {
        for flow in [&mut scene.air.wind, &mut scene.water.current] {
            flow.mean_m_s = [0.0, 0.0];
            flow.std_m_s = 0.0;
        }
    }
    scene
}

fn at_rest(z_m: f32, rotation: Quat) -> BodyState {
    BodyState {
        position: Vec3::new(0.0, 0.0, z_m),
        rotation,
        linvel_m_s: Vec3::ZERO,
        angvel_rad_s: Vec3::ZERO,
    }
}

/// The scene's water level and the crossing scene's checks.
#[test]
fn the_crossing_scene_has_one_surface_and_its_starts_on_either_side() {
    let s = scene(false);
    assert_eq!(s.tank.water_level_m, Some(1.5));
    assert_eq!(s.water.surface_z_m, 1.5);
    assert!(s.hold_z_m(Domain::Air) > 1.5 && s.hold_z_m(Domain::Water) < 1.5);
    let text = std::fs::read_to_string("scenes/crossing.toml").unwrap();
    let refused = |edit: &str, with: &str| {
        Scene::from_toml_str(&text.replace(edit, with), "edited")
            .unwrap_err()
            .to_string()
    };
    let e = refused("[water]\n", "[water]\nsurface_z_m = 2.0\n");
    assert!(
        e.contains("water.surface_z_m") && e.contains("water_level_m"),
        "{e}"
    );
    let e = refused("water_level_m = 1.5", "water_level_m = 3.5");
    assert!(e.contains("tank.water_level_m"), "{e}");
    let e = refused("hold_altitude_m = 2.5", "hold_altitude_m = 1.0");
    assert!(e.contains("air.hold_altitude_m"), "{e}");
    let e = refused("hold_z_m = 0.75", "hold_z_m = 1.6");
    assert!(e.contains("water.hold_z_m"), "{e}");
}

/// The vertical force and the righting moment as functions of depth, swept in 0.5 mm steps
/// through the surface level and tilted: no jump anywhere, weight alone above, weight minus
/// full buoyancy below.
#[test]
fn the_force_is_continuous_through_the_surface_at_any_attitude() {
    let s = scene(true);
    let vehicle = VehicleParams::builtin();
    let model = CrossingModel::new(&s, Domain::Air, &vehicle, huauv::rng::stream(1, "flow"));
    let weight = vehicle.body.mass_kg * GRAVITY_M_S2;
    let full = s.water.density_kg_m3 * vehicle.body.volume_m3 * GRAVITY_M_S2;
    let level = 1.5f32;
    for (roll, pitch) in [(0.0f32, 0.0f32), (0.35, 0.0), (0.2, -0.3), (3.0, 0.1)] {
        let rotation = Quat::from_euler(EulerRot::ZYX, 0.7, pitch, roll);
        let steps = 1600;
        let mut last: Option<Wrench> = None;
        for k in 0..=steps {
            let z = level + 0.4 - 0.8 * k as f32 / steps as f32;
            let w = model.wrench(&at_rest(z, rotation));
            if let Some(prev) = last {
                let (df, dt) = (
                    (w.force_n - prev.force_n).length(),
                    (w.torque_n_m - prev.torque_n_m).length(),
                );
                // Full buoyancy over the hull's 0.2 m is 0.05 N per 0.5 mm level; tilted or
                // flat columns wet over shorter spans, a few times that.
                assert!(
                    df < 0.25,
                    "roll {roll}, pitch {pitch}, z {z}: force jumped {df} N"
                );
                assert!(
                    dt < 0.05,
                    "roll {roll}, pitch {pitch}, z {z}: moment jumped {dt} N m"
                );
            }
            last = Some(w);
        }
        let top = model.wrench(&at_rest(level + 0.4, rotation)).force_n;
        let bottom = model.wrench(&at_rest(level - 0.4, rotation)).force_n;
        assert!((top.z + weight).abs() < 1e-4, "{top:?}");
        assert!((bottom.z - (full - weight)).abs() < 1e-4, "{bottom:?}");
    }
    // Level, half in: half the buoyancy, and the immersed part's centre below the centre of
    // mass (by a quarter of the hull's height, less the trim).
    let half = HullImmersion::of(
        Vec3::new(0.0, 0.0, level),
        Quat::IDENTITY,
        vehicle.body.half_extents_m,
        Vec3::from(vehicle.body.center_of_buoyancy_m),
        level,
    );
    assert!((half.fraction - 0.5).abs() < 1e-6);
    let centre = half.weighted_lever_m / half.fraction;
    assert!((centre.z - (-0.05 + 0.02)).abs() < 1e-5, "{centre:?}");
}

fn world(domain: Domain, z_m: f32, still: bool) -> World {
    World::new(
        &scene(still),
        domain,
        &VehicleParams::builtin(),
        StartPose {
            x_m: 0.0,
            y_m: 0.0,
            z_m,
            yaw_rad: 0.0,
        },
        DT,
        huauv::rng::stream(3, "flow"),
    )
}

/// With no thrust, above the water the vehicle falls at g (no added mass in air), and below it
/// floats neutral (trimmed to its own weight in water).
#[test]
fn above_the_surface_it_falls_as_in_air_and_below_it_floats() {
    let mut falling = world(Domain::Air, 3.0, true);
    falling.step_open_loop(Wrench::default(), 20);
    let vz = falling.body_state().linvel_m_s.z;
    // 0.2 s at g is 1.96 m/s; air drag at that speed takes under 1 %.
    assert!(
        (vz + 0.2 * GRAVITY_M_S2).abs() < 0.02 * 0.2 * GRAVITY_M_S2,
        "{vz}"
    );
    let mut floating = world(Domain::Water, 0.75, true);
    floating.step_open_loop(Wrench::default(), 300);
    let z = floating.body_state().position.z;
    assert!((z - 0.75).abs() < 1e-3, "{z}");
}

/// Out of the water the rotors push along the body's axis only: to speed up the vehicle
/// pitches nose down (within the tilt that gives the air's horizontal force at hover, 17 deg),
/// reaches the commanded speed, and levels again as it holds it, holding its height.
#[test]
fn in_air_it_tilts_to_accelerate() {
    let mut w = world(Domain::Air, 2.5, true);
    let sp = SetPoint {
        v_m_s: 0.5,
        w_rad_s: 0.0,
        hold_z_m: 2.5,
        climb_m_s: 0.0,
    };
    let (mut most_pitch, mut pitch_at_speed) = (0.0f32, 0.0f32);
    for k in 0..400 {
        w.step(&sp, 1);
        let body = w.body_state();
        let (_, pitch, _) = body.rotation.to_euler(EulerRot::ZYX);
        most_pitch = most_pitch.max(pitch.to_degrees());
        if k == 399 {
            pitch_at_speed = pitch.to_degrees();
        }
    }
    let body = w.body_state();
    let speed = body.linvel_m_s.x;
    let limit = VehicleParams::builtin()
        .air
        .max_horizontal_force_n
        .atan2(2.0 * GRAVITY_M_S2);
    assert!(
        most_pitch > 3.0 && most_pitch <= limit.to_degrees() + 1.0,
        "{most_pitch} deg"
    );
    assert!(pitch_at_speed.abs() < 1.0, "{pitch_at_speed} deg at speed");
    assert!((speed - 0.5).abs() < 0.02, "{speed} m/s");
    assert!((body.position.z - 2.5).abs() < 0.05, "{}", body.position.z);
}

/// What one commanded crossing did.
#[derive(Debug)]
struct Crossing {
    /// From the command until within 0.1 m of the new height and staying there (s).
    settle_s: f32,
    /// Past the new height, in the direction of travel (m).
    overshoot_m: f32,
    /// Largest roll or pitch on the way (deg).
    attitude_deg: f32,
    /// Distance from the new height at the end (m).
    final_error_m: f32,
}

fn cross(world: &mut World, to_z_m: f32, seconds: f32) -> Crossing {
    let from = world.body_state().position.z;
    let down = to_z_m < from;
    let sp = SetPoint {
        v_m_s: 0.0,
        w_rad_s: 0.0,
        hold_z_m: to_z_m,
        climb_m_s: 0.0,
    };
    let (mut settle_s, mut overshoot_m, mut attitude_deg) = (0.0f32, 0.0f32, 0.0f32);
    let steps = (seconds / DT) as usize;
    for k in 0..steps {
        let report = world.step(&sp, 1);
        assert!(!report.collided && !report.non_finite, "{report:?}");
        let body = world.body_state();
        let z = body.position.z;
        if (z - to_z_m).abs() > 0.1 {
            settle_s = (k + 1) as f32 * DT;
        }
        let past = if down { to_z_m - z } else { z - to_z_m };
        overshoot_m = overshoot_m.max(past);
        let (_, pitch, roll) = body.rotation.to_euler(EulerRot::ZYX);
        attitude_deg = attitude_deg.max(pitch.abs().max(roll.abs()).to_degrees());
    }
    Crossing {
        settle_s,
        overshoot_m,
        attitude_deg,
        final_error_m: (world.body_state().position.z - to_z_m).abs(),
    }
}

/// From 1 m above the surface to 1 m below and back, in the scene's wind and current: each
/// way it settles within 0.1 m in under 20 s, with under 0.1 m steady error and under 5 deg
/// of attitude (the anchor, arXiv 2507.03869, reports under 0.1 m and 5 deg across repeated
/// crossings of a low-cost multirotor HUAUV).
#[test]
fn a_commanded_crossing_down_and_back_up_settles() {
    let level = 1.5;
    let mut w = world(Domain::Air, level + 1.0, false);
    let down = cross(&mut w, level - 1.0, 30.0);
    let up = cross(&mut w, level + 1.0, 30.0);
    println!("down: {down:?}\nup:   {up:?}");
    for (name, c) in [("down", &down), ("up", &up)] {
        assert!(c.settle_s < 20.0, "{name}: {c:?}");
        assert!(c.final_error_m < 0.05, "{name}: {c:?}");
        assert!(c.attitude_deg < 5.0, "{name}: {c:?}");
        assert!(c.overshoot_m < 0.2, "{name}: {c:?}");
    }
}
