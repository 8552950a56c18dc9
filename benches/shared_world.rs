//! Experiment: N vehicles in one rapier world (collision groups keep them apart) against N
//! worlds of one vehicle each: are the trajectories bit-identical, and how fast is each?
use rapier3d::prelude::*;
use std::time::Instant;

fn statics(w: &mut PhysicsWorld, groups: InteractionGroups) {
    let t = 0.2;
    let (hx, hy, h) = (5.0, 5.0, 3.0);
    let at = |c: ColliderBuilder, x: f32, y: f32, z: f32| {
        c.translation(Vector::new(x, y, z)).collision_groups(groups)
    };
    w.insert_collider(
        at(
            ColliderBuilder::cuboid(hx + t, hy + t, 0.5 * t),
            0.0,
            0.0,
            -0.5 * t,
        ),
        None,
    );
    for sx in [-1.0, 1.0] {
        w.insert_collider(
            at(
                ColliderBuilder::cuboid(0.5 * t, hy + t, 0.5 * h),
                sx * (hx + 0.5 * t),
                0.0,
                0.5 * h,
            ),
            None,
        );
    }
    for sy in [-1.0, 1.0] {
        w.insert_collider(
            at(
                ColliderBuilder::cuboid(hx + t, 0.5 * t, 0.5 * h),
                0.0,
                sy * (hy + 0.5 * t),
                0.5 * h,
            ),
            None,
        );
    }
    for (x, y) in [(-2.5, -2.5), (2.5, -2.5), (-2.5, 2.5), (2.5, 2.5)] {
        let c = ColliderBuilder::cylinder(1.5, 0.3)
            .translation(Vector::new(x, y, 1.5))
            .rotation(Vector::new(std::f32::consts::FRAC_PI_2, 0.0, 0.0))
            .collision_groups(groups);
        w.insert_collider(c, None);
    }
}

fn new_world() -> PhysicsWorld {
    let mut w = PhysicsWorld::new();
    w.gravity = Vector::ZERO;
    w.integration_parameters.dt = 0.01;
    w.integration_parameters.num_solver_iterations = 1;
    statics(
        &mut w,
        InteractionGroups::new(Group::GROUP_2, Group::GROUP_1, InteractionTestMode::And),
    );
    w
}

fn add_vehicle(w: &mut PhysicsWorld, i: usize) -> RigidBodyHandle {
    let x = -4.0 + (i % 9) as f32;
    let y = -4.0 + ((i / 9) % 9) as f32;
    let rb = RigidBodyBuilder::dynamic()
        .translation(Vector::new(x * 0.9, y * 0.9, 1.5))
        .gravity_scale(0.0)
        .can_sleep(false)
        .additional_mass_properties(MassProperties::new(
            Vector::ZERO,
            1.5,
            Vector::new(0.03, 0.03, 0.05),
        ));
    let co = ColliderBuilder::cuboid(0.2, 0.2, 0.05)
        .density(0.0)
        .collision_groups(InteractionGroups::new(
            Group::GROUP_1,
            Group::GROUP_2,
            InteractionTestMode::And,
        ));
    w.insert(rb, co).0
}

// deterministic per-body force: a function of body index and substep
fn force(i: usize, s: usize) -> (Vector, Vector) {
    let a = (i as f32 * 1.7 + s as f32 * 0.013).sin();
    let b = (i as f32 * 0.9 + s as f32 * 0.007).cos();
    (
        Vector::new(3.0 * a, 3.0 * b, 0.5 * (a * b)),
        Vector::new(0.0, 0.0, 0.02 * a),
    )
}

fn drive(w: &mut PhysicsWorld, h: RigidBodyHandle, i: usize, s: usize) {
    let (f, t) = force(i, s);
    let rb = &mut w.bodies[h];
    rb.reset_forces(true);
    rb.reset_torques(true);
    rb.add_force(f, true);
    rb.add_torque(t, true);
}

fn state(w: &PhysicsWorld, h: RigidBodyHandle) -> Vec<u32> {
    let rb = &w.bodies[h];
    let p = rb.translation();
    let v = rb.linvel();
    let r = rb.rotation();
    [p.x, p.y, p.z, v.x, v.y, v.z, r.x, r.y, r.z, r.w]
        .iter()
        .map(|f| f.to_bits())
        .collect()
}

fn main() {
    let n: usize = std::env::args().nth(1).map_or(64, |s| s.parse().unwrap());
    let steps: usize = std::env::args().nth(2).map_or(2000, |s| s.parse().unwrap());
    // A: separate worlds
    let mut worlds: Vec<(PhysicsWorld, RigidBodyHandle)> = (0..n)
        .map(|i| {
            let mut w = new_world();
            let h = add_vehicle(&mut w, i);
            (w, h)
        })
        .collect();
    let t0 = Instant::now();
    for (i, (w, h)) in worlds.iter_mut().enumerate() {
        for s in 0..steps {
            drive(w, *h, i, s);
            w.step();
        }
    }
    let ta = t0.elapsed().as_secs_f64();
    // B: one world
    let mut shared = new_world();
    let hs: Vec<_> = (0..n).map(|i| add_vehicle(&mut shared, i)).collect();
    let t0 = Instant::now();
    for s in 0..steps {
        for (i, h) in hs.iter().enumerate() {
            drive(&mut shared, *h, i, s);
        }
        shared.step();
    }
    let tb = t0.elapsed().as_secs_f64();
    // C: reinsertion. Shared world where every 250 substeps a fifth of the bodies are removed and
    // inserted again (fresh start); against a fresh world per body started at that time.
    let mut shared2 = new_world();
    let mut hs2: Vec<_> = (0..n).map(|i| add_vehicle(&mut shared2, i)).collect();
    let mut fresh: Vec<(PhysicsWorld, RigidBodyHandle, usize)> = (0..n)
        .map(|i| {
            let mut w = new_world();
            let h = add_vehicle(&mut w, i);
            (w, h, 0)
        })
        .collect();
    for s in 0..steps {
        if s > 0 && s % 250 == 0 {
            for i in 0..n {
                if i % 5 == (s / 250) % 5 {
                    let w = &mut shared2;
                    w.bodies.remove(
                        hs2[i],
                        &mut w.islands,
                        &mut w.colliders,
                        &mut w.impulse_joints,
                        &mut w.multibody_joints,
                        &mut w.soft_bodies,
                        true,
                    );
                    hs2[i] = add_vehicle(&mut shared2, i);
                    let mut fw = new_world();
                    let fh = add_vehicle(&mut fw, i);
                    fresh[i] = (fw, fh, s);
                }
            }
        }
        for (i, h) in hs2.iter().enumerate() {
            drive(&mut shared2, *h, i, s);
        }
        shared2.step();
        for (i, (w, h, _)) in fresh.iter_mut().enumerate() {
            drive(w, *h, i, s);
            w.step();
        }
    }
    let same2 = (0..n)
        .filter(|&i| state(&fresh[i].0, fresh[i].1) == state(&shared2, hs2[i]))
        .count();
    println!("reinsertion: bit-identical {same2}/{n}");
    let mut same = 0;
    let mut contacts = 0;
    for (i, (w, h)) in worlds.iter().enumerate() {
        if state(w, *h) == state(&shared, hs[i]) {
            same += 1
        }
        if w.narrow_phase
            .contact_pairs_with(w.bodies[*h].colliders()[0])
            .any(|p| p.has_any_active_contact())
        {
            contacts += 1
        }
    }
    println!(
        "n {n} steps {steps}: separate {:.1} us/body-substep, shared {:.1} us/body-substep ({:.2}x); bit-identical {same}/{n}; in contact at end {contacts}",
        ta * 1e6 / (n * steps) as f64,
        tb * 1e6 / (n * steps) as f64,
        ta / tb
    );
    for i in 0..n.min(3) {
        let (w, h) = &worlds[i];
        let p = w.bodies[*h].translation();
        let q = shared.bodies[hs[i]].translation();
        println!("  {i}: {:?} vs {:?}", p, q);
    }
}
