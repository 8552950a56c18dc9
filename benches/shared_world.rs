//! N vehicles in one shared rapier tank ([`World::step_together`], what the vector env does
//! per group) against N worlds with a tank each ([`World::step`], a single env's physics):
//! time per vehicle and substep, and whether every vehicle's motion is the same bit for bit.
//! The vehicles fly Env 2 in air under set-points that vary per vehicle and step, so many of
//! them end at a wall or a riser (a vehicle that touches something stops, as its episode would).
//!
//!     cargo bench --bench shared_world -- [VEHICLES] [CONTROL_STEPS]   (default 64 300)
//!
//! Exits non-zero when a vehicle's motion differs.

mod common;

use std::time::Instant;

use huauv::physics::{SetPoint, StartPose, StepReport, Tank, VehicleParams, World};
use huauv::rng;
use huauv::scene::{Domain, Scene};

fn start(i: usize, n: usize) -> StartPose {
    // A grid over the tank's middle, away from the risers at (+-2.5, +-2.5).
    let side = (n as f32).sqrt().ceil() as usize;
    let (gx, gy) = ((i % side) as f32, (i / side) as f32);
    let spread = 6.0 / side.max(1) as f32;
    StartPose {
        x_m: -3.0 + spread * (gx + 0.5),
        y_m: -3.0 + spread * (gy + 0.5),
        z_m: 1.5,
        yaw_rad: (i as f32 * 2.399).rem_euclid(std::f32::consts::TAU) - std::f32::consts::PI,
    }
}

fn set_point(i: usize, k: usize, hold_z_m: f32) -> SetPoint {
    SetPoint {
        v_m_s: 0.6 + 0.4 * ((i as f32 * 0.7 + k as f32 * 0.05).sin()).abs(),
        w_rad_s: 0.8 * (i as f32 * 1.3 + k as f32 * 0.021).sin(),
        hold_z_m,
        climb_m_s: 0.0,
    }
}

fn ended(report: &StepReport) -> bool {
    report.collided || report.non_finite
}

fn main() {
    let (n, steps) = (common::arg(1, 64), common::arg(2, 300));
    let scene = Scene::builtin("env2").expect("the embedded scene");
    let vehicle = VehicleParams::builtin();
    let domain = Domain::Air;
    let (dt_s, substeps) = (scene.task.physics_dt_s(), scene.task.physics_substeps);
    let hold_z_m = scene.hold_z_m(domain);
    let flow = |i: usize| rng::stream(i as u64, "flow");

    // Each vehicle in a tank of its own.
    let mut alone: Vec<World> = (0..n)
        .map(|i| World::new(&scene, domain, &vehicle, start(i, n), dt_s, flow(i)))
        .collect();
    let mut alone_end = vec![None; n];
    let (t0, mut alone_substeps) = (Instant::now(), 0u64);
    for (i, world) in alone.iter_mut().enumerate() {
        for k in 0..steps {
            let report = world.step(&set_point(i, k, hold_z_m), substeps);
            alone_substeps += report.substeps as u64;
            if ended(&report) {
                alone_end[i] = Some((k, report));
                break;
            }
        }
    }
    let alone_s = t0.elapsed().as_secs_f64();

    // All of them in one tank.
    let tank = Tank::shared(&scene, dt_s);
    let mut shared: Vec<World> = (0..n)
        .map(|i| World::new_in(&tank, &scene, domain, &vehicle, start(i, n), flow(i)))
        .collect();
    let mut shared_end = vec![None; n];
    let (t0, mut shared_substeps) = (Instant::now(), 0u64);
    for k in 0..steps {
        let mut stepped: Vec<(usize, (&mut World, SetPoint))> = shared
            .iter_mut()
            .enumerate()
            .filter(|(i, _)| shared_end[*i].is_none())
            .map(|(i, w)| (i, (w, set_point(i, k, hold_z_m))))
            .collect();
        if stepped.is_empty() {
            break;
        }
        let (ids, mut worlds): (Vec<usize>, Vec<_>) = stepped.drain(..).unzip();
        let reports = World::step_together(&tank, &mut worlds, substeps).expect("one tank");
        for (i, report) in ids.into_iter().zip(reports) {
            shared_substeps += report.substeps as u64;
            if ended(&report) {
                shared_end[i] = Some((k, report));
            }
        }
    }
    let shared_s = t0.elapsed().as_secs_f64();

    let bits = |w: &World| {
        let b = w.body_state();
        [b.position, b.linvel_m_s, b.angvel_rad_s]
            .iter()
            .flat_map(|v| [v.x, v.y, v.z])
            .chain([b.rotation.x, b.rotation.y, b.rotation.z, b.rotation.w])
            .map(f32::to_bits)
            .collect::<Vec<_>>()
    };
    let same = (0..n)
        .filter(|&i| bits(&alone[i]) == bits(&shared[i]) && alone_end[i] == shared_end[i])
        .count();
    let collided = alone_end.iter().filter(|e| e.is_some()).count();
    let per = |s: f64, substeps: u64| s * 1e6 / substeps.max(1) as f64;
    println!(
        "{n} vehicles, {steps} control steps ({substeps} substeps each), {collided} ended at a wall or riser"
    );
    println!(
        "  a tank each: {:.2} us per vehicle-substep; one shared tank: {:.2} us ({:.2}x)",
        per(alone_s, alone_substeps),
        per(shared_s, shared_substeps),
        per(alone_s, alone_substeps) / per(shared_s, shared_substeps)
    );
    println!("  the same motion, bit for bit: {same} of {n}");
    if same != n {
        std::process::exit(1);
    }
}
