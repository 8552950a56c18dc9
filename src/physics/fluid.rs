//! Fluid forces, one model per medium behind one trait, applied by the world every substep.
//!
//! Air: weight, quadratic drag relative to the wind, wind as an Ornstein-Uhlenbeck process.
//! Water: weight and buoyancy at the centre of buoyancy (scaled by the submerged fraction near
//! the surface), Fossen-style linear + quadratic body-frame damping relative to the current,
//! added mass, and the current as an Ornstein-Uhlenbeck (Gauss-Markov) process.

use rand_distr::{Distribution, StandardNormal};

use crate::math::{Quat, Vec2, Vec3};
use crate::physics::vehicle::{MediumParams, VehicleParams};
use crate::rng::SimRng;
use crate::scene::{Domain, FlowProcess, Scene};

/// Standard gravity (m/s^2).
pub const GRAVITY_M_S2: f32 = 9.81;

/// The vehicle's kinematic state in the scene frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyState {
    /// Centre of mass (m).
    pub position: Vec3,
    /// Body-to-scene rotation.
    pub rotation: Quat,
    /// Linear velocity (m/s), scene frame.
    pub linvel_m_s: Vec3,
    /// Angular velocity (rad/s), scene frame.
    pub angvel_rad_s: Vec3,
}

impl BodyState {
    pub fn is_finite(&self) -> bool {
        self.position.is_finite()
            && self.rotation.is_finite()
            && self.linvel_m_s.is_finite()
            && self.angvel_rad_s.is_finite()
    }
}

/// A force and a torque about the centre of mass, scene frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Wrench {
    pub force_n: Vec3,
    pub torque_n_m: Vec3,
}

impl std::ops::Mul<f32> for Wrench {
    type Output = Wrench;
    fn mul(self, k: f32) -> Wrench {
        Wrench {
            force_n: self.force_n * k,
            torque_n_m: self.torque_n_m * k,
        }
    }
}

impl std::ops::Add for Wrench {
    type Output = Wrench;
    fn add(self, o: Wrench) -> Wrench {
        Wrench {
            force_n: self.force_n + o.force_n,
            torque_n_m: self.torque_n_m + o.torque_n_m,
        }
    }
}

/// What a medium does to the vehicle. The world calls [`FluidModel::advance`] then
/// [`FluidModel::wrench`] once per physics substep.
pub trait FluidModel: Send {
    fn domain(&self) -> Domain;
    /// Advances the medium's disturbance (wind or current) by `dt_s`.
    fn advance(&mut self, dt_s: f32);
    /// Velocity of the medium at the vehicle (m/s), scene frame.
    fn flow_m_s(&self) -> Vec3;
    /// Gravity, buoyancy and drag on the body (scene frame, about the centre of mass).
    fn wrench(&self, body: &BodyState) -> Wrench;
    /// Added mass (kg) and added inertia (kg m^2) per body axis.
    fn added_mass(&self) -> (Vec3, Vec3);
    /// The steady vertical force (N, up positive) the actuators must supply to hover when
    /// level and, in water, fully submerged: weight minus buoyancy.
    fn hover_force_n(&self) -> f32;
    /// The crossing medium (air above a surface, water below), whose added mass, hover force
    /// and actuators change with the hull's immersion; None for one medium.
    fn crossing(&self) -> Option<&crate::physics::crossing::CrossingModel> {
        None
    }
}

/// An Ornstein-Uhlenbeck velocity in the floor plane, sampled exactly at any step size:
/// `v' = mean + (v - mean) e^{-theta dt} + std sqrt(1 - e^{-2 theta dt}) N(0, 1)`.
#[derive(Clone, Debug)]
pub struct OuProcess {
    mean: Vec2,
    reversion_per_s: f32,
    std_m_s: f32,
    value: Vec2,
    rng: SimRng,
}

impl OuProcess {
    /// Starts at a draw from the stationary distribution.
    pub fn new(params: &FlowProcess, mut rng: SimRng) -> Self {
        let mean = Vec2::from(params.mean_m_s);
        let n = Vec2::new(
            StandardNormal.sample(&mut rng),
            StandardNormal.sample(&mut rng),
        );
        OuProcess {
            mean,
            reversion_per_s: params.reversion_per_s,
            std_m_s: params.std_m_s,
            value: mean + params.std_m_s * n,
            rng,
        }
    }

    pub fn value(&self) -> Vec2 {
        self.value
    }

    pub fn advance(&mut self, dt_s: f32) {
        if self.std_m_s == 0.0 {
            self.value = self.mean;
            return;
        }
        let decay = (-self.reversion_per_s * dt_s).exp();
        let spread = self.std_m_s * (1.0 - decay * decay).max(0.0).sqrt();
        let n = Vec2::new(
            StandardNormal.sample(&mut self.rng),
            StandardNormal.sample(&mut self.rng),
        );
        self.value = self.mean + (self.value - self.mean) * decay + spread * n;
    }
}

/// Body-frame damping, shared by both media: `-(D_lin + D_quad |x|) x` per axis.
#[derive(Clone, Debug)]
pub(crate) struct Damping {
    linear: Vec3,
    quadratic: Vec3,
    angular_linear: Vec3,
    angular_quadratic: Vec3,
}

impl Damping {
    pub(crate) fn new(m: &MediumParams) -> Self {
        Damping {
            linear: Vec3::from(m.linear_drag_n_s_m),
            quadratic: Vec3::from(m.quadratic_drag_n_s2_m2),
            angular_linear: Vec3::from(m.angular_linear_drag_n_m_s),
            angular_quadratic: Vec3::from(m.angular_quadratic_drag_n_m_s2),
        }
    }

    /// Drag wrench (scene frame) for a body moving at `linvel` through a medium flowing at `flow`.
    pub(crate) fn wrench(&self, body: &BodyState, flow: Vec3) -> Wrench {
        let inv = body.rotation.inverse();
        let v = inv * (body.linvel_m_s - flow);
        let w = inv * body.angvel_rad_s;
        let f_body = -(self.linear + self.quadratic * v.abs()) * v;
        let t_body = -(self.angular_linear + self.angular_quadratic * w.abs()) * w;
        Wrench {
            force_n: body.rotation * f_body,
            torque_n_m: body.rotation * t_body,
        }
    }
}

/// Air: weight, drag relative to the wind, OU wind.
pub struct AirModel {
    mass_kg: f32,
    damping: Damping,
    added: (Vec3, Vec3),
    wind: OuProcess,
}

impl AirModel {
    pub fn new(scene: &Scene, vehicle: &VehicleParams, rng: SimRng) -> Self {
        let m = &vehicle.air;
        AirModel {
            mass_kg: vehicle.body.mass_kg,
            damping: Damping::new(m),
            added: (
                Vec3::from(m.added_mass_kg),
                Vec3::from(m.added_inertia_kg_m2),
            ),
            wind: OuProcess::new(&scene.air.wind, rng),
        }
    }
}

impl FluidModel for AirModel {
    fn domain(&self) -> Domain {
        Domain::Air
    }
    fn advance(&mut self, dt_s: f32) {
        self.wind.advance(dt_s);
    }
    fn flow_m_s(&self) -> Vec3 {
        self.wind.value().extend(0.0)
    }
    fn wrench(&self, body: &BodyState) -> Wrench {
        let weight = Wrench {
            force_n: Vec3::new(0.0, 0.0, -self.mass_kg * GRAVITY_M_S2),
            torque_n_m: Vec3::ZERO,
        };
        weight + self.damping.wrench(body, self.flow_m_s())
    }
    fn added_mass(&self) -> (Vec3, Vec3) {
        self.added
    }
    fn hover_force_n(&self) -> f32 {
        self.mass_kg * GRAVITY_M_S2
    }
}

/// Water: weight, buoyancy at the centre of buoyancy, Fossen damping, added mass, OU current.
pub struct WaterModel {
    mass_kg: f32,
    /// Buoyancy when fully submerged (N).
    full_buoyancy_n: f32,
    center_of_buoyancy_m: Vec3,
    half_height_m: f32,
    surface_z_m: f32,
    damping: Damping,
    added: (Vec3, Vec3),
    current: OuProcess,
}

impl WaterModel {
    pub fn new(scene: &Scene, vehicle: &VehicleParams, rng: SimRng) -> Self {
        let m = &vehicle.water;
        WaterModel {
            mass_kg: vehicle.body.mass_kg,
            full_buoyancy_n: scene.water.density_kg_m3 * vehicle.body.volume_m3 * GRAVITY_M_S2,
            center_of_buoyancy_m: Vec3::from(vehicle.body.center_of_buoyancy_m),
            half_height_m: vehicle.body.half_extents_m[2],
            surface_z_m: scene.water.surface_z_m,
            damping: Damping::new(m),
            added: (
                Vec3::from(m.added_mass_kg),
                Vec3::from(m.added_inertia_kg_m2),
            ),
            current: OuProcess::new(&scene.water.current, rng),
        }
    }

    /// Fraction of the hull below the surface, from the centre's height (a level-box estimate).
    pub fn submerged_fraction(&self, z_m: f32) -> f32 {
        ((self.surface_z_m - (z_m - self.half_height_m)) / (2.0 * self.half_height_m))
            .clamp(0.0, 1.0)
    }
}

impl FluidModel for WaterModel {
    fn domain(&self) -> Domain {
        Domain::Water
    }
    fn advance(&mut self, dt_s: f32) {
        self.current.advance(dt_s);
    }
    fn flow_m_s(&self) -> Vec3 {
        self.current.value().extend(0.0)
    }
    fn wrench(&self, body: &BodyState) -> Wrench {
        let submerged = self.submerged_fraction(body.position.z);
        let buoyancy = Vec3::new(0.0, 0.0, self.full_buoyancy_n * submerged);
        // Buoyancy acts at the centre of buoyancy: its moment about the CoM rights the vehicle.
        let lever = body.rotation * self.center_of_buoyancy_m;
        let hydrostatic = Wrench {
            force_n: buoyancy + Vec3::new(0.0, 0.0, -self.mass_kg * GRAVITY_M_S2),
            torque_n_m: lever.cross(buoyancy),
        };
        // Drag scales with the wetted part of the hull.
        let drag = self.damping.wrench(body, self.flow_m_s());
        hydrostatic
            + Wrench {
                force_n: drag.force_n * submerged,
                torque_n_m: drag.torque_n_m * submerged,
            }
    }
    fn added_mass(&self) -> (Vec3, Vec3) {
        self.added
    }
    fn hover_force_n(&self) -> f32 {
        self.mass_kg * GRAVITY_M_S2 - self.full_buoyancy_n
    }
}

/// The medium of `domain`, seeded; in a scene with a water level, both media, the domain
/// naming the one the vehicle starts in.
pub fn fluid_model(
    domain: Domain,
    scene: &Scene,
    vehicle: &VehicleParams,
    rng: SimRng,
) -> Box<dyn FluidModel> {
    if scene.tank.water_level_m.is_some() {
        return Box::new(crate::physics::crossing::CrossingModel::new(
            scene, domain, vehicle, rng,
        ));
    }
    match domain {
        Domain::Air => Box::new(AirModel::new(scene, vehicle, rng)),
        Domain::Water => Box::new(WaterModel::new(scene, vehicle, rng)),
    }
}
