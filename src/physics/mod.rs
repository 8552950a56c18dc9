//! The physical world: a rapier3d scene holding the tank, its obstacles and the vehicle, with
//! the medium's forces applied by a [`FluidModel`] hook and the actuators by a
//! [`LowLevelController`], every physics substep.
//!
//! Per substep, in this order (rapier's own pipeline stages follow):
//! 1. the medium advances its disturbance (wind or current);
//! 2. the controller computes the actuator wrench from the body state and the set-point;
//! 3. the fluid model adds gravity, buoyancy and drag;
//! 4. added mass: the total is scaled per body axis by m / (m + m_added), which is exact for a
//!    diagonal added-mass matrix (its Coriolis terms are neglected, as is usual at these speeds);
//! 5. `reset_forces`/`reset_torques`, `add_force`/`add_torque`, and one rapier step;
//! 6. contacts between the vehicle and any static collider are checked.
//!
//! A [`World`] is one vehicle in a [`Tank`]: its own, or one it shares with other worlds'
//! vehicles (a vector env's group), which [`World::step_together`] steps all at once.

pub mod controller;
pub mod crossing;
pub mod fluid;
pub mod vehicle;

use std::sync::{Arc, Mutex, MutexGuard};

use rapier3d::prelude::{
    Collider, ColliderBuilder, ColliderHandle, Group, InteractionGroups, InteractionTestMode,
    MassProperties, PhysicsWorld, RigidBody, RigidBodyBuilder, RigidBodyHandle,
};

use crate::math::{Quat, Vec3};
use crate::rng::SimRng;
use crate::scene::{Domain, Obstacle, Scene};

pub use controller::{LowLevelController, MAX_CLIMB_M_S, SetPoint};
pub use fluid::{BodyState, FluidModel, Wrench, fluid_model};
pub use vehicle::VehicleParams;

/// Wall, floor thickness of the tank's colliders (m); only their inner faces matter.
const WALL_THICKNESS_M: f32 = 0.2;
/// Contact points closer than this (m) count as a collision: rapier keeps resting contacts
/// within about 1 mm of touching, so the margin catches them without flagging near misses.
const TOUCH_MARGIN_M: f32 = 2e-3;

/// Where and how the vehicle starts: level, at rest.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StartPose {
    pub x_m: f32,
    pub y_m: f32,
    pub z_m: f32,
    pub yaw_rad: f32,
}

/// What the vehicle touched.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Contact {
    Floor,
    /// The wall at x = -size_x/2 (`XMinus`), x = +size_x/2, y = -size_y/2, y = +size_y/2.
    WallXMinus,
    WallXPlus,
    WallYMinus,
    WallYPlus,
    /// `obstacles[i]` of the scene.
    Obstacle(usize),
    /// Another vehicle of the same team (both are in contact).
    Vehicle,
}

impl std::fmt::Display for Contact {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Contact::Floor => write!(f, "floor"),
            Contact::WallXMinus => write!(f, "wall x-"),
            Contact::WallXPlus => write!(f, "wall x+"),
            Contact::WallYMinus => write!(f, "wall y-"),
            Contact::WallYPlus => write!(f, "wall y+"),
            Contact::Obstacle(i) => write!(f, "obstacles[{i}]"),
            Contact::Vehicle => write!(f, "another vehicle"),
        }
    }
}

/// What happened during a call to [`World::step`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StepReport {
    /// The vehicle touched a wall, the floor or an obstacle (stepping stopped there).
    pub collided: bool,
    /// What it touched, when it did.
    pub contact: Option<Contact>,
    /// The forces or the state became NaN or infinite (stepping stopped there, before the
    /// bad values reached the body); `non_finite_cause` says which.
    pub non_finite: bool,
    pub non_finite_cause: &'static str,
    /// Substeps actually taken.
    pub substeps: u32,
}

/// The rapier3d world of one scene: the tank's floor, walls and obstacles, and the vehicles in
/// it. A [`World`] usually has a tank of its own; the envs of a vector env share one per group
/// ([`SharedTank`]), their vehicles kept apart by collision groups, so one rapier step (and its
/// fixed cost, most of a lone vehicle's) moves them all. Nothing couples the vehicles, and each
/// one's motion is the same bit for bit as alone in a tank, provided it enters at its first
/// step and leaves at its last (tested in `vector`). The one known exception: a body touching
/// two colliders at once, whose contacts the solver orders by the whole tank's contact
/// colouring; the task ends an episode at the first touch, and long runs never met it
/// (`cargo bench --bench vector_equals_single`).
pub struct Tank {
    rapier: PhysicsWorld,
    /// The tank's and obstacles' colliders, for naming what a vehicle touched.
    static_colliders: Vec<(ColliderHandle, Contact)>,
}

/// A tank that several worlds' vehicles live in; one thread at a time steps it (the lock is
/// never contended: a vector env's group is one unit of work).
pub type SharedTank = Arc<Mutex<Tank>>;

/// Vehicles touch the tank's colliders and never each other, unless of one team.
const VEHICLE_GROUPS: InteractionGroups =
    InteractionGroups::new(Group::GROUP_1, Group::GROUP_2, InteractionTestMode::And);

/// Teams a shared tank can hold, each touching only its own vehicles (a group bit each).
pub const MAX_TEAMS_PER_TANK: u8 = 29;

/// The groups of a vehicle of `team` (in `0..MAX_TEAMS_PER_TANK`): the tank's colliders as
/// every vehicle, and the vehicles of its own team.
fn team_groups(team: u8) -> InteractionGroups {
    let own = Group::from_bits_truncate(1 << (3 + team.min(MAX_TEAMS_PER_TANK - 1)));
    InteractionGroups::new(
        Group::GROUP_1 | own,
        Group::GROUP_2 | own,
        InteractionTestMode::And,
    )
}
const STATIC_GROUPS: InteractionGroups =
    InteractionGroups::new(Group::GROUP_2, Group::GROUP_1, InteractionTestMode::And);

impl Tank {
    pub fn new(scene: &Scene, substep_dt_s: f32) -> Tank {
        let mut rapier = PhysicsWorld::new();
        rapier.gravity = Vec3::ZERO; // the fluid model applies weight itself (see step 4 above)
        rapier.integration_parameters.dt = substep_dt_s;
        // Contacts only ever end an episode, so one solver iteration is enough.
        rapier.integration_parameters.num_solver_iterations = 1;
        let static_colliders = add_static_colliders(&mut rapier, scene);
        Tank {
            rapier,
            static_colliders,
        }
    }

    pub fn shared(scene: &Scene, substep_dt_s: f32) -> SharedTank {
        Arc::new(Mutex::new(Tank::new(scene, substep_dt_s)))
    }
}

/// A world's tank: its own, or a share of one.
enum TankRef {
    Own(Box<Tank>),
    Shared(SharedTank),
}

/// One vehicle in a rapier tank, in one domain: the vehicle's body and collider, the medium's
/// forces on it, its low-level controller.
pub struct World {
    tank: TankRef,
    v: Vehicle,
}

/// A world's vehicle and what drives it (the tank apart, so that both can be borrowed).
struct Vehicle {
    vehicle: RigidBodyHandle,
    vehicle_collider: ColliderHandle,
    fluid: Box<dyn FluidModel>,
    controller: LowLevelController,
    /// Per body axis, the share of an applied force (torque) that accelerates the rigid body.
    force_scale: Vec3,
    torque_scale: Vec3,
    /// The rigid body's mass and inertia per axis (kg, kg m^2), for the scales above.
    mass: Vec3,
    inertia: Vec3,
    substep_dt_s: f32,
    substeps_taken: u64,
    /// Set when the vehicle has left a shared tank before its world ended (its substeps
    /// stopped early, in [`World::step_together`]): its last state and contact.
    left: Option<(BodyState, Option<Contact>)>,
    /// The body and collider of a vehicle of a shared tank that has not moved yet (see
    /// [`World::new_in`]).
    waiting: Option<Box<(RigidBody, Collider)>>,
}

fn lock(tank: &SharedTank) -> MutexGuard<'_, Tank> {
    // A panic while the tank was locked leaves it as rapier left it; the env that panicked
    // reports the panic, and the others' state in the tank is whole.
    tank.lock().unwrap_or_else(|e| e.into_inner())
}

impl World {
    /// Builds the world in a tank of its own; `flow_rng` drives the wind or current.
    pub fn new(
        scene: &Scene,
        domain: Domain,
        vehicle: &VehicleParams,
        start: StartPose,
        substep_dt_s: f32,
        flow_rng: SimRng,
    ) -> World {
        let mut tank = Box::new(Tank::new(scene, substep_dt_s));
        let (rb, co) = build_vehicle(vehicle, start, VEHICLE_GROUPS);
        let handles = tank.rapier.insert(rb, co);
        World::with_vehicle(
            TankRef::Own(tank),
            handles,
            scene,
            domain,
            vehicle,
            substep_dt_s,
            flow_rng,
        )
    }

    /// Builds the world with its vehicle in a shared tank (of the same scene); the vehicle
    /// leaves the tank when the world is dropped.
    pub fn new_in(
        tank: &SharedTank,
        scene: &Scene,
        domain: Domain,
        vehicle: &VehicleParams,
        start: StartPose,
        flow_rng: SimRng,
    ) -> World {
        World::new_in_groups(
            tank,
            VEHICLE_GROUPS,
            scene,
            domain,
            vehicle,
            start,
            flow_rng,
        )
    }

    /// [`World::new_in`] for a vehicle of `team` (below [`MAX_TEAMS_PER_TANK`]): it touches
    /// the other vehicles of its team in the tank (a [`Contact::Vehicle`] for both) and no
    /// other team's.
    pub fn new_in_team(
        tank: &SharedTank,
        team: u8,
        scene: &Scene,
        domain: Domain,
        vehicle: &VehicleParams,
        start: StartPose,
        flow_rng: SimRng,
    ) -> World {
        World::new_in_groups(
            tank,
            team_groups(team),
            scene,
            domain,
            vehicle,
            start,
            flow_rng,
        )
    }

    /// A world in a shared tank whose vehicle's collider has `groups`.
    fn new_in_groups(
        tank: &SharedTank,
        groups: InteractionGroups,
        scene: &Scene,
        domain: Domain,
        vehicle: &VehicleParams,
        start: StartPose,
        flow_rng: SimRng,
    ) -> World {
        let substep_dt_s = lock(tank).rapier.integration_parameters.dt;
        let mut world = World::with_vehicle(
            TankRef::Shared(tank.clone()),
            (RigidBodyHandle::invalid(), ColliderHandle::invalid()),
            scene,
            domain,
            vehicle,
            substep_dt_s,
            flow_rng,
        );
        // The vehicle enters the tank at its first step: a body that sat in the tank while the
        // others moved would not be the one a fresh world steps (rapier's steps leave their
        // mark on a body at rest, down to the last bit).
        world.v.waiting = Some(Box::new(build_vehicle(vehicle, start, groups)));
        world
    }

    fn with_vehicle(
        tank: TankRef,
        (vehicle_handle, vehicle_collider): (RigidBodyHandle, ColliderHandle),
        scene: &Scene,
        domain: Domain,
        vehicle: &VehicleParams,
        substep_dt_s: f32,
        flow_rng: SimRng,
    ) -> World {
        let body = &vehicle.body;
        let fluid = fluid_model(domain, scene, vehicle, flow_rng);
        let (added_mass, added_inertia) = fluid.added_mass();
        let mass = Vec3::splat(body.mass_kg);
        let inertia = Vec3::from(body.inertia_kg_m2);
        let controller = match fluid.crossing() {
            Some(_) => LowLevelController::crossing(vehicle, domain, fluid.hover_force_n()),
            None => LowLevelController::new(vehicle, domain, fluid.hover_force_n()),
        };
        World {
            tank,
            v: Vehicle {
                vehicle: vehicle_handle,
                vehicle_collider,
                fluid,
                controller,
                force_scale: mass / (mass + added_mass),
                torque_scale: inertia / (inertia + added_inertia),
                mass,
                inertia,
                substep_dt_s,
                substeps_taken: 0,
                left: None,
                waiting: None,
            },
        }
    }

    /// Rebuilds the low-level controller for `nominal` (of `scene`, `domain`): the physics
    /// keeps this world's vehicle, the controller believes the nominal one (its gains, mass and
    /// hover feed-forward), as a controller tuned on the nominal model does on a vehicle that
    /// differs (domain randomisation). Call before the first step.
    pub fn control_as(&mut self, scene: &Scene, domain: Domain, nominal: &VehicleParams) {
        // The flow process plays no part in the hover force: any stream does.
        let fluid = fluid_model(domain, scene, nominal, crate::rng::stream(0, "nominal"));
        self.v.controller = match fluid.crossing() {
            Some(_) => LowLevelController::crossing(nominal, domain, fluid.hover_force_n()),
            None => LowLevelController::new(nominal, domain, fluid.hover_force_n()),
        };
    }

    /// Whether this world's vehicle is in `tank`.
    pub fn is_in(&self, tank: &SharedTank) -> bool {
        matches!(&self.tank, TankRef::Shared(t) if Arc::ptr_eq(t, tank))
    }

    fn read_tank<R>(&self, f: impl FnOnce(&Tank) -> R) -> R {
        match &self.tank {
            TankRef::Own(t) => f(t),
            TankRef::Shared(t) => f(&lock(t)),
        }
    }

    pub fn domain(&self) -> Domain {
        self.v.fluid.domain()
    }

    pub fn fluid(&self) -> &dyn FluidModel {
        self.v.fluid.as_ref()
    }

    /// Simulated time since the start (s).
    pub fn time_s(&self) -> f64 {
        self.v.substeps_taken as f64 * self.v.substep_dt_s as f64
    }

    pub fn substep_dt_s(&self) -> f32 {
        self.v.substep_dt_s
    }

    pub fn body_state(&self) -> BodyState {
        if let Some(waiting) = &self.v.waiting {
            return body_state_of(&waiting.0);
        }
        match &self.v.left {
            Some((state, _)) => *state,
            None => self.read_tank(|t| self.v.body_state_in(t)),
        }
    }

    /// Closed loop: `substeps` physics substeps tracking `set_point`.
    pub fn step(&mut self, set_point: &SetPoint, substeps: u32) -> StepReport {
        self.run(substeps, |controller, body, dt| {
            controller.command(set_point, body, dt)
        })
    }

    /// Open loop: `substeps` substeps with a fixed actuator wrench (scene frame) and no
    /// controller; for identification and tests.
    pub fn step_open_loop(&mut self, actuator: Wrench, substeps: u32) -> StepReport {
        self.run(substeps, |_, _, _| actuator)
    }

    fn run(
        &mut self,
        substeps: u32,
        mut actuator: impl FnMut(&mut LowLevelController, &BodyState, f32) -> Wrench,
    ) -> StepReport {
        let World { tank, v } = self;
        if v.left.is_some() {
            // Out of its tank: its episode is over, nothing moves it any more.
            return StepReport::default();
        }
        let mut guard;
        let tank: &mut Tank = match tank {
            TankRef::Own(t) => t,
            TankRef::Shared(t) => {
                guard = lock(t);
                &mut guard
            }
        };
        v.enter(tank);
        let mut report = StepReport::default();
        for _ in 0..substeps {
            if !v.before_substep(tank, &mut actuator, &mut report) {
                break;
            }
            tank.rapier.step();
            if !v.after_substep(tank, &mut report) {
                break;
            }
        }
        report
    }

    /// Closed loop for many worlds in one shared tank: each world's `substeps` substeps
    /// tracking its set-point, all moved by one rapier step per substep. The same reports, and
    /// the same motion bit for bit, as [`World::step`] on each; a vehicle whose substeps end
    /// early (a contact, a blow-up) leaves the tank there, keeping its last state, where alone
    /// it would simply not be stepped again (its episode is over).
    pub fn step_together(
        tank: &SharedTank,
        worlds: &mut [(&mut World, SetPoint)],
        substeps: u32,
    ) -> crate::error::Result<Vec<StepReport>> {
        if let Some(i) = worlds.iter().position(|(w, _)| !w.is_in(tank)) {
            return Err(crate::error::Error::State(format!(
                "step_together: world {i} is not in the tank stepped"
            )));
        }
        let mut t = lock(tank);
        let tank: &mut Tank = &mut t;
        for (world, _) in worlds.iter_mut() {
            world.v.enter(tank);
        }
        let mut reports = vec![StepReport::default(); worlds.len()];
        let mut active: Vec<bool> = vec![true; worlds.len()];
        for _ in 0..substeps {
            for (k, (world, set_point)) in worlds.iter_mut().enumerate() {
                if active[k] {
                    let mut actuator =
                        |c: &mut LowLevelController, b: &BodyState, dt| c.command(set_point, b, dt);
                    if !world.v.before_substep(tank, &mut actuator, &mut reports[k]) {
                        active[k] = false;
                        world.v.leave(tank, None);
                    }
                }
            }
            if !active.iter().any(|a| *a) {
                break;
            }
            tank.rapier.step();
            // Every vehicle's contacts are read before any leaves: two vehicles of a team that
            // touch both see it.
            let mut ended = Vec::new();
            for (k, (world, _)) in worlds.iter_mut().enumerate() {
                if active[k] && !world.v.after_substep(tank, &mut reports[k]) {
                    active[k] = false;
                    ended.push(k);
                }
            }
            for k in ended {
                worlds[k].0.v.leave(tank, reports[k].contact);
            }
        }
        Ok(reports)
    }

    /// Prefetches the state a step reads first (the world itself and its fluid model).
    pub fn prefetch(&self) {
        crate::prefetch::prefetch(self);
        crate::prefetch::prefetch(self.v.fluid.as_ref());
        if let TankRef::Own(t) = &self.tank {
            if let Some(rb) = t.rapier.bodies.get(self.v.vehicle) {
                crate::prefetch::prefetch(rb);
            }
            if let Some(co) = t.rapier.colliders.get(self.v.vehicle_collider) {
                crate::prefetch::prefetch(co);
            }
        }
    }

    /// Whether the vehicle touches any static collider (walls, floor, obstacles).
    pub fn touching(&self) -> bool {
        self.contact().is_some()
    }

    /// The static collider (wall, floor, obstacle) the vehicle touches, if any.
    pub fn contact(&self) -> Option<Contact> {
        if self.v.waiting.is_some() {
            return None;
        }
        match &self.v.left {
            Some((_, contact)) => *contact,
            None => self.read_tank(|t| self.v.contact_in(t)),
        }
    }
}

impl Vehicle {
    fn body_state_in(&self, tank: &Tank) -> BodyState {
        body_state_of(&tank.rapier.bodies[self.vehicle])
    }

    /// A waiting vehicle enters the tank.
    fn enter(&mut self, tank: &mut Tank) {
        if let Some(waiting) = self.waiting.take() {
            let (rb, co) = *waiting;
            (self.vehicle, self.vehicle_collider) = tank.rapier.insert(rb, co);
        }
    }

    /// Takes the vehicle out of the tank, keeping its last state and contact: the others in
    /// the tank step on as if it had never been there (a disabled body would change the
    /// tank's active set, and with it the solver's order of the others' contacts).
    fn leave(&mut self, tank: &mut Tank, contact: Option<Contact>) {
        self.left = Some((self.body_state_in(tank), contact));
        remove_vehicle(tank, self.vehicle);
    }

    /// A substep's first half: the medium, the actuators, the forces on the body. False (and
    /// the report says why) when the forces are not finite: the substep is not taken.
    fn before_substep(
        &mut self,
        tank: &mut Tank,
        actuator: &mut impl FnMut(&mut LowLevelController, &BodyState, f32) -> Wrench,
        report: &mut StepReport,
    ) -> bool {
        let dt = self.substep_dt_s;
        self.fluid.advance(dt);
        let body = self.body_state_in(tank);
        let total = match self.fluid.crossing() {
            Some(crossing) => {
                // Through the surface the added mass, the hover force and the pushing
                // actuators follow the hull's and the rotors' immersion.
                let (fluid, share) = crossing.wrench_and_share(&body);
                self.force_scale = self.mass / (self.mass + share.added_mass_kg);
                self.torque_scale = self.inertia / (self.inertia + share.added_inertia_kg_m2);
                self.controller
                    .set_medium_share(share.rotors_wet, share.hover_force_n);
                actuator(&mut self.controller, &body, dt) + fluid
            }
            None => actuator(&mut self.controller, &body, dt) + self.fluid.wrench(&body),
        };
        if !(total.force_n.is_finite() && total.torque_n_m.is_finite()) {
            report.non_finite = true;
            report.non_finite_cause = "the actuator and fluid forces became non-finite";
            return false;
        }
        self.apply(tank, &body.rotation, total);
        true
    }

    /// A substep's second half, after the rapier step: false (and the report says why) when
    /// the vehicle blew up or touched something.
    fn after_substep(&mut self, tank: &Tank, report: &mut StepReport) -> bool {
        self.substeps_taken += 1;
        report.substeps += 1;
        // rapier quarantines (freezes) a body whose state goes non-finite: surface it.
        if !self.body_state_in(tank).is_finite()
            || tank.rapier.quarantine().bodies().contains(&self.vehicle)
        {
            report.non_finite = true;
            report.non_finite_cause = "the vehicle's state became non-finite in the solver";
            return false;
        }
        if let Some(contact) = self.contact_in(tank) {
            report.collided = true;
            report.contact = Some(contact);
            return false;
        }
        true
    }

    fn apply(&self, tank: &mut Tank, rotation: &Quat, total: Wrench) {
        let inv = rotation.inverse();
        let force = *rotation * ((inv * total.force_n) * self.force_scale);
        let torque = *rotation * ((inv * total.torque_n_m) * self.torque_scale);
        let rb = &mut tank.rapier.bodies[self.vehicle];
        rb.reset_forces(true);
        rb.reset_torques(true);
        rb.add_force(force, true);
        rb.add_torque(torque, true);
    }

    fn contact_in(&self, tank: &Tank) -> Option<Contact> {
        tank.rapier
            .narrow_phase
            .contact_pairs_with(self.vehicle_collider)
            .find(|pair| {
                pair.find_deepest_contact()
                    .is_some_and(|(_, contact)| contact.dist <= TOUCH_MARGIN_M)
            })
            .map(|pair| {
                let other = if pair.collider1 == self.vehicle_collider {
                    pair.collider2
                } else {
                    pair.collider1
                };
                // Whatever is not the tank's is another vehicle (of the same team).
                tank.static_colliders
                    .iter()
                    .find(|(h, _)| *h == other)
                    .map_or(Contact::Vehicle, |(_, c)| *c)
            })
    }
}

fn body_state_of(rb: &RigidBody) -> BodyState {
    BodyState {
        position: rb.translation(),
        rotation: *rb.rotation(),
        linvel_m_s: rb.linvel(),
        angvel_rad_s: rb.angvel(),
    }
}

impl Drop for World {
    /// A vehicle in a shared tank leaves it with its world.
    fn drop(&mut self) {
        if let (TankRef::Shared(tank), None, None) = (&self.tank, &self.v.left, &self.v.waiting) {
            remove_vehicle(&mut lock(tank), self.v.vehicle);
        }
    }
}

fn remove_vehicle(tank: &mut Tank, vehicle: RigidBodyHandle) {
    let w = &mut tank.rapier;
    w.bodies.remove(
        vehicle,
        &mut w.islands,
        &mut w.colliders,
        &mut w.impulse_joints,
        &mut w.multibody_joints,
        &mut w.soft_bodies,
        true,
    );
}

/// The vehicle's rigid body and collider, level at `start`, at rest, not yet in a tank.
fn build_vehicle(
    vehicle: &VehicleParams,
    start: StartPose,
    groups: InteractionGroups,
) -> (RigidBody, Collider) {
    let body = &vehicle.body;
    let rb = RigidBodyBuilder::dynamic()
        .translation(Vec3::new(start.x_m, start.y_m, start.z_m))
        .rotation(Vec3::new(0.0, 0.0, start.yaw_rad))
        .gravity_scale(0.0)
        .can_sleep(false)
        .additional_mass_properties(MassProperties::new(
            Vec3::ZERO,
            body.mass_kg,
            Vec3::from(body.inertia_kg_m2),
        ));
    let [hx, hy, hz] = body.half_extents_m;
    let co = ColliderBuilder::cuboid(hx, hy, hz)
        .density(0.0)
        .collision_groups(groups);
    (rb.build(), co.build())
}

/// Floor, four walls and the obstacles, as standalone colliders (on no rigid body), each with
/// what it is.
fn add_static_colliders(
    rapier: &mut PhysicsWorld,
    scene: &Scene,
) -> Vec<(ColliderHandle, Contact)> {
    let t = WALL_THICKNESS_M;
    let (hx, hy, h) = (
        scene.tank.half_x_m(),
        scene.tank.half_y_m(),
        scene.tank.height_m,
    );
    // Standalone colliders, on no body: rapier's body sets and solver buffers then hold the
    // vehicle alone, which a vector env's many worlds feel in the caches.
    let at = |c: ColliderBuilder, x: f32, y: f32, z: f32| {
        c.translation(Vec3::new(x, y, z))
            .collision_groups(STATIC_GROUPS)
    };
    let mut named = Vec::with_capacity(5 + scene.obstacles.len());
    let floor = rapier.insert_collider(
        at(
            ColliderBuilder::cuboid(hx + t, hy + t, 0.5 * t),
            0.0,
            0.0,
            -0.5 * t,
        ),
        None,
    );
    named.push((floor, Contact::Floor));
    for (sx, contact) in [(-1.0, Contact::WallXMinus), (1.0, Contact::WallXPlus)] {
        let wall = rapier.insert_collider(
            at(
                ColliderBuilder::cuboid(0.5 * t, hy + t, 0.5 * h),
                sx * (hx + 0.5 * t),
                0.0,
                0.5 * h,
            ),
            None,
        );
        named.push((wall, contact));
    }
    for (sy, contact) in [(-1.0, Contact::WallYMinus), (1.0, Contact::WallYPlus)] {
        let wall = rapier.insert_collider(
            at(
                ColliderBuilder::cuboid(hx + t, 0.5 * t, 0.5 * h),
                0.0,
                sy * (hy + 0.5 * t),
                0.5 * h,
            ),
            None,
        );
        named.push((wall, contact));
    }
    for (i, o) in scene.obstacles.iter().enumerate() {
        let c = o.center_m();
        let half_h = 0.5 * o.height_m(&scene.tank);
        match o {
            Obstacle::Cylinder { radius_m, .. } => {
                // parry's cylinders stand along Y: turn them upright.
                let collider = at(
                    ColliderBuilder::cylinder(half_h, *radius_m),
                    c[0],
                    c[1],
                    half_h,
                )
                .rotation(Vec3::new(std::f32::consts::FRAC_PI_2, 0.0, 0.0));
                let c = rapier.insert_collider(collider, None);
                named.push((c, Contact::Obstacle(i)));
            }
            Obstacle::Box {
                half_extents_m,
                yaw_rad,
                ..
            } => {
                let collider = at(
                    ColliderBuilder::cuboid(half_extents_m[0], half_extents_m[1], half_h),
                    c[0],
                    c[1],
                    half_h,
                )
                .rotation(Vec3::new(0.0, 0.0, *yaw_rad));
                let c = rapier.insert_collider(collider, None);
                named.push((c, Contact::Obstacle(i)));
            }
        }
    }
    named
}
