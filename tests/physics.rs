//! The closed-loop and open-loop responses of the vehicle in air and water.

mod common;

use huauv::Domain;
use huauv::math::Vec3;
use huauv::physics::fluid::GRAVITY_M_S2;
use huauv::physics::{SetPoint, StartPose, VehicleParams, World, Wrench};

const DT: f32 = 0.01;

fn world(domain: Domain, vehicle: &VehicleParams) -> World {
    let scene = common::open_water_scene();
    let z = scene.hold_z_m(domain);
    World::new(
        &scene,
        domain,
        vehicle,
        StartPose {
            x_m: 0.0,
            y_m: 0.0,
            z_m: z,
            yaw_rad: 0.0,
        },
        DT,
        huauv::rng::stream(1, "flow"),
    )
}

/// Forward speed and yaw rate sampled every substep for `seconds` under a step command.
fn step_response(domain: Domain, v: f32, w: f32, seconds: f32) -> (Vec<f32>, Vec<f32>) {
    let vehicle = VehicleParams::builtin();
    let mut world = world(domain, &vehicle);
    let hold_z_m = world.body_state().position.z;
    let sp = SetPoint {
        v_m_s: v,
        w_rad_s: w,
        hold_z_m,
        climb_m_s: 0.0,
    };
    let mut speed = Vec::new();
    let mut rate = Vec::new();
    for _ in 0..(seconds / DT) as usize {
        let report = world.step(&sp, 1);
        assert!(!report.collided && !report.non_finite);
        let b = world.body_state();
        let fwd = b.rotation * Vec3::X;
        speed.push(b.linvel_m_s.dot(fwd));
        rate.push(b.angvel_rad_s.z);
    }
    (speed, rate)
}

/// (top value = mean of the last 20 %, 10-90 % rise time in s).
fn rise(signal: &[f32]) -> (f32, f32) {
    let tail = &signal[signal.len() * 4 / 5..];
    let top = tail.iter().sum::<f32>() / tail.len() as f32;
    let t10 = signal.iter().position(|s| *s >= 0.1 * top).unwrap() as f32 * DT;
    let t90 = signal.iter().position(|s| *s >= 0.9 * top).unwrap() as f32 * DT;
    (top, t90 - t10)
}

#[test]
fn same_step_command_is_slower_and_lower_in_water() {
    let (air_speed, _) = step_response(Domain::Air, 0.5, 0.0, 20.0);
    let (water_speed, _) = step_response(Domain::Water, 0.5, 0.0, 20.0);
    let (air_top, air_rise) = rise(&air_speed);
    let (water_top, water_rise) = rise(&water_speed);
    println!(
        "speed: air top {air_top:.3} m/s rise {air_rise:.2} s; water top {water_top:.3} m/s rise {water_rise:.2} s"
    );
    // In air the loop tracks the command; in water the thrusters saturate against drag.
    assert!((air_top - 0.5).abs() < 0.01, "air top speed {air_top}");
    assert!(
        water_top < 0.8 * air_top,
        "water top speed {water_top} vs air {air_top}"
    );
    assert!(
        water_rise > 1.25 * air_rise,
        "rise times: water {water_rise} s, air {air_rise} s"
    );
}

#[test]
fn same_yaw_rate_command_rises_slower_in_water() {
    let (_, air_rate) = step_response(Domain::Air, 0.0, 0.5, 10.0);
    let (_, water_rate) = step_response(Domain::Water, 0.0, 0.5, 10.0);
    let (air_top, air_rise) = rise(&air_rate);
    let (water_top, water_rise) = rise(&water_rate);
    println!(
        "yaw rate: air top {air_top:.3} rad/s rise {air_rise:.2} s; water top {water_top:.3} rad/s rise {water_rise:.2} s"
    );
    assert!((air_top - 0.5).abs() < 0.02, "air top yaw rate {air_top}");
    assert!(
        water_rise > air_rise,
        "rise times: water {water_rise} s, air {air_rise} s"
    );
}

/// Open loop, constant forward force: the terminal speed solves drag(u) = F.
fn terminal_speed(domain: Domain, force_n: f32, seconds: f32) -> f32 {
    let vehicle = VehicleParams::builtin();
    let mut world = world(domain, &vehicle);
    // In air, hold the weight with a constant vertical force; in water buoyancy does (neutral).
    let support = match domain {
        Domain::Air => vehicle.body.mass_kg * GRAVITY_M_S2,
        Domain::Water => 0.0,
    };
    let wrench = Wrench {
        force_n: Vec3::new(force_n, 0.0, support),
        torque_n_m: Vec3::ZERO,
    };
    let report = world.step_open_loop(wrench, (seconds / DT) as u32);
    assert!(!report.collided && !report.non_finite);
    world.body_state().linvel_m_s.x
}

#[test]
fn terminal_speed_in_air_matches_quadratic_drag() {
    let vehicle = VehicleParams::builtin();
    let k = vehicle.air.quadratic_drag_n_s2_m2[0];
    let force = 1.0;
    let expected = (force / k).sqrt();
    let got = terminal_speed(Domain::Air, force, 90.0);
    println!("air terminal speed {got:.4} m/s, analytic {expected:.4} m/s");
    assert!(
        (got - expected).abs() < 0.005 * expected,
        "got {got}, expected {expected}"
    );
}

#[test]
fn terminal_speed_in_water_matches_fossen_drag() {
    let vehicle = VehicleParams::builtin();
    let d_lin = vehicle.water.linear_drag_n_s_m[0];
    let d_quad = vehicle.water.quadratic_drag_n_s2_m2[0];
    let force = 1.0;
    // d_lin u + d_quad u^2 = F
    let expected = (-d_lin + (d_lin * d_lin + 4.0 * d_quad * force).sqrt()) / (2.0 * d_quad);
    let got = terminal_speed(Domain::Water, force, 20.0);
    println!("water terminal speed {got:.5} m/s, analytic {expected:.5} m/s");
    assert!(
        (got - expected).abs() < 0.002 * expected,
        "got {got}, expected {expected}"
    );
}

#[test]
fn added_mass_slows_the_acceleration_in_water() {
    // From rest, a = F / (m + m_added) before drag builds up.
    let vehicle = VehicleParams::builtin();
    let mut w = world(Domain::Water, &vehicle);
    let force = 1.0;
    let wrench = Wrench {
        force_n: Vec3::new(force, 0.0, 0.0),
        torque_n_m: Vec3::ZERO,
    };
    w.step_open_loop(wrench, 1);
    let a = w.body_state().linvel_m_s.x / DT;
    let expected = force / (vehicle.body.mass_kg + vehicle.water.added_mass_kg[0]);
    assert!(
        (a - expected).abs() < 0.01 * expected,
        "a = {a}, expected {expected}"
    );
}

#[test]
fn neutrally_buoyant_body_stays_at_its_depth() {
    let vehicle = VehicleParams::builtin();
    let rho = common::open_water_scene().water.density_kg_m3;
    assert!(
        (vehicle.body.volume_m3 * rho - vehicle.body.mass_kg).abs() < 1e-6,
        "asset is neutral"
    );
    let mut w = world(Domain::Water, &vehicle);
    let z0 = w.body_state().position.z;
    w.step_open_loop(Wrench::default(), 6000);
    let b = w.body_state();
    assert!(
        (b.position.z - z0).abs() < 1e-3,
        "drifted from {z0} to {}",
        b.position.z
    );
    assert!(b.linvel_m_s.length() < 1e-4);
}

#[test]
fn positively_buoyant_body_rises_and_floats_at_the_surface() {
    let mut vehicle = VehicleParams::builtin();
    vehicle.body.volume_m3 *= 1.2;
    let scene = common::open_water_scene();
    let mut w = world(Domain::Water, &vehicle);
    w.step_open_loop(Wrench::default(), 6000);
    let z = w.body_state().position.z;
    // It floats with part of the hull above the surface: 1/1.2 of its volume submerged.
    let h = vehicle.body.half_extents_m[2];
    let expected = scene.water.surface_z_m + h - 2.0 * h / 1.2;
    assert!(
        (z - expected).abs() < 0.01,
        "floats at {z}, expected {expected}"
    );
}

#[test]
fn controller_holds_altitude_and_depth() {
    for domain in Domain::ALL {
        let vehicle = VehicleParams::builtin();
        let mut w = world(domain, &vehicle);
        let z0 = w.body_state().position.z;
        let sp = SetPoint {
            v_m_s: 0.3,
            w_rad_s: 0.2,
            hold_z_m: z0,
            climb_m_s: 0.0,
        };
        w.step(&sp, 3000);
        let b = w.body_state();
        let (_, pitch, roll) = b.rotation.to_euler(huauv::math::EulerRot::ZYX);
        assert!(
            (b.position.z - z0).abs() < 0.02,
            "{domain}: z {} vs {z0}",
            b.position.z
        );
        assert!(
            pitch.abs() < 0.01 && roll.abs() < 0.01,
            "{domain}: pitch {pitch}, roll {roll}"
        );
    }
}
