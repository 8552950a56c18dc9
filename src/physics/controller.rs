//! The low-level controller: turns the policy's set-points (forward speed v, yaw rate w) into a
//! body wrench within the medium's actuator limits, while holding altitude (air) or depth
//! (water) and a level attitude. It stands for RotorS' and UUV Simulator's velocity
//! controllers: the policy never sees forces, only how the closed loop responds.
//!
//! In the paper's scenes thrust vectoring is abstracted: the vehicle produces horizontal force
//! directly instead of tilting, so the attitude loop only has to cancel disturbances. In a
//! crossing scene (a tank with a water level) the controller blends its two media by the
//! rotors' immersion, the rotors out of the water tilt the vehicle to push sideways, and the
//! height loop limits its climb rate.

use crate::math::{EulerRot, Vec3};
use crate::physics::fluid::{BodyState, Wrench};
use crate::physics::vehicle::{ControllerGains, MediumParams, VehicleParams};
use crate::scene::Domain;

/// What the controller tracks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SetPoint {
    /// Forward speed along the heading (m/s).
    pub v_m_s: f32,
    /// Yaw rate (rad/s), counter-clockwise positive.
    pub w_rad_s: f32,
    /// Height of the centre of mass above the floor to hold (m).
    pub hold_z_m: f32,
    /// The rate at which `hold_z_m` moves (m/s, up positive): a feed-forward of the vertical
    /// speed, so that a held height moving at a steady rate is tracked without a lag for the
    /// integral to wind up on (the 3-D task's climb); 0 for a held height at rest.
    pub climb_m_s: f32,
}

/// In a crossing scene, the fastest climb or dive the height loop asks for (m/s): about the
/// water thrusters' terminal speed in heave.
pub const MAX_CLIMB_M_S: f32 = 0.4;

/// PI speed and yaw-rate loops, PID height loop, PD attitude loop, with anti-windup.
#[derive(Clone, Debug)]
pub struct LowLevelController {
    terms: MediumTerms,
    /// In a crossing scene, what the controller keeps of both media (None in one medium).
    crossing: Option<Box<CrossingTerms>>,
    hover_force_n: f32,
    speed_integral: f32,
    yaw_rate_integral: f32,
    height_integral: f32,
}

/// A crossing controller's own state: the air's and the water's terms, blended into the
/// controller's `terms` by the rotors' immersion each substep
/// ([`LowLevelController::set_medium_share`]), that share, and the largest tilt (rad) of the
/// rotors' thrust in air (where the air's horizontal force limit is reached at hover).
#[derive(Clone, Debug)]
struct CrossingTerms {
    air: MediumTerms,
    water: MediumTerms,
    rotors_wet: f32,
    tilt_limit_rad: f32,
}

/// What the controller knows of one medium: its gains, the model it was tuned on, and what
/// the actuators can do there.
#[derive(Clone, Debug, PartialEq)]
struct MediumTerms {
    gains: ControllerGains,
    /// Rigid plus added mass per body axis (kg): the model the controller was tuned on.
    mass_kg: Vec3,
    inertia_kg_m2: Vec3,
    /// Nominal drag, for the speed feed-forward.
    linear_drag: Vec3,
    quadratic_drag: Vec3,
    angular_linear_drag_z: f32,
    max_horizontal_force_n: f32,
    vertical_force_range_n: [f32; 2],
    max_torque_n_m: Vec3,
}

impl MediumTerms {
    fn of(vehicle: &VehicleParams, domain: Domain) -> MediumTerms {
        let m: &MediumParams = vehicle.medium(domain);
        MediumTerms {
            gains: m.controller.clone(),
            mass_kg: Vec3::splat(vehicle.body.mass_kg) + Vec3::from(m.added_mass_kg),
            inertia_kg_m2: Vec3::from(vehicle.body.inertia_kg_m2)
                + Vec3::from(m.added_inertia_kg_m2),
            linear_drag: Vec3::from(m.linear_drag_n_s_m),
            quadratic_drag: Vec3::from(m.quadratic_drag_n_s2_m2),
            angular_linear_drag_z: m.angular_linear_drag_n_m_s[2],
            max_horizontal_force_n: m.max_horizontal_force_n,
            vertical_force_range_n: m.vertical_force_range_n,
            max_torque_n_m: Vec3::from(m.max_torque_n_m),
        }
    }

    /// `air` weighed by `1 - wet`, `water` by `wet`: each rotor pushes with its own medium's
    /// limits, and the loops' gains follow the medium most of the rotors are in.
    fn blend(air: &MediumTerms, water: &MediumTerms, wet: f32) -> MediumTerms {
        let f = |a: f32, w: f32| a + (w - a) * wet;
        let v = |a: Vec3, w: Vec3| a + (w - a) * wet;
        let (ga, gw) = (&air.gains, &water.gains);
        MediumTerms {
            gains: ControllerGains {
                speed_gain_per_s: f(ga.speed_gain_per_s, gw.speed_gain_per_s),
                speed_integral_per_s2: f(ga.speed_integral_per_s2, gw.speed_integral_per_s2),
                lateral_gain_per_s: f(ga.lateral_gain_per_s, gw.lateral_gain_per_s),
                yaw_rate_gain_per_s: f(ga.yaw_rate_gain_per_s, gw.yaw_rate_gain_per_s),
                yaw_rate_integral_per_s2: f(
                    ga.yaw_rate_integral_per_s2,
                    gw.yaw_rate_integral_per_s2,
                ),
                height_gain_per_s2: f(ga.height_gain_per_s2, gw.height_gain_per_s2),
                height_damping_per_s: f(ga.height_damping_per_s, gw.height_damping_per_s),
                height_integral_per_s3: f(ga.height_integral_per_s3, gw.height_integral_per_s3),
                attitude_gain_per_s2: f(ga.attitude_gain_per_s2, gw.attitude_gain_per_s2),
                attitude_damping_per_s: f(ga.attitude_damping_per_s, gw.attitude_damping_per_s),
            },
            mass_kg: v(air.mass_kg, water.mass_kg),
            inertia_kg_m2: v(air.inertia_kg_m2, water.inertia_kg_m2),
            linear_drag: v(air.linear_drag, water.linear_drag),
            quadratic_drag: v(air.quadratic_drag, water.quadratic_drag),
            angular_linear_drag_z: f(air.angular_linear_drag_z, water.angular_linear_drag_z),
            max_horizontal_force_n: f(air.max_horizontal_force_n, water.max_horizontal_force_n),
            vertical_force_range_n: [
                f(
                    air.vertical_force_range_n[0],
                    water.vertical_force_range_n[0],
                ),
                f(
                    air.vertical_force_range_n[1],
                    water.vertical_force_range_n[1],
                ),
            ],
            max_torque_n_m: v(air.max_torque_n_m, water.max_torque_n_m),
        }
    }
}

impl LowLevelController {
    pub fn new(vehicle: &VehicleParams, domain: Domain, hover_force_n: f32) -> Self {
        LowLevelController {
            terms: MediumTerms::of(vehicle, domain),
            crossing: None,
            hover_force_n,
            speed_integral: 0.0,
            yaw_rate_integral: 0.0,
            height_integral: 0.0,
        }
    }

    /// The controller of a vehicle that crosses the surface, starting in `domain`: both
    /// media's terms, blended by [`LowLevelController::set_medium_share`].
    pub fn crossing(vehicle: &VehicleParams, domain: Domain, hover_force_n: f32) -> Self {
        let weight = vehicle.body.mass_kg * crate::physics::fluid::GRAVITY_M_S2;
        let crossing = CrossingTerms {
            air: MediumTerms::of(vehicle, Domain::Air),
            water: MediumTerms::of(vehicle, Domain::Water),
            rotors_wet: if domain == Domain::Water { 1.0 } else { 0.0 },
            tilt_limit_rad: vehicle.air.max_horizontal_force_n.atan2(weight),
        };
        LowLevelController {
            crossing: Some(Box::new(crossing)),
            ..LowLevelController::new(vehicle, domain, hover_force_n)
        }
    }

    /// In a crossing scene: the share of the rotors under water (their limits and the loops'
    /// gains blend by it) and the hover force to feed forward (weight minus the buoyancy of
    /// the hull's immersed part). A single-medium controller keeps its medium's terms and only
    /// takes the hover force.
    pub fn set_medium_share(&mut self, rotors_wet: f32, hover_force_n: f32) {
        if let Some(c) = &mut self.crossing {
            c.rotors_wet = rotors_wet.clamp(0.0, 1.0);
            self.terms = MediumTerms::blend(&c.air, &c.water, c.rotors_wet);
        }
        self.hover_force_n = hover_force_n;
    }

    /// The actuator wrench (scene frame) for this substep.
    pub fn command(&mut self, sp: &SetPoint, body: &BodyState, dt_s: f32) -> Wrench {
        let g = &self.terms.gains;
        let (yaw, pitch, roll) = body.rotation.to_euler(EulerRot::ZYX);
        let (sin_yaw, cos_yaw) = yaw.sin_cos();
        let forward = Vec3::new(cos_yaw, sin_yaw, 0.0);
        let left = Vec3::new(-sin_yaw, cos_yaw, 0.0);
        let u = body.linvel_m_s.dot(forward);
        let v_side = body.linvel_m_s.dot(left);
        let w_body = body.rotation.inverse() * body.angvel_rad_s;

        // Forward speed: nominal-drag feed-forward + PI; side slip: P towards zero.
        let speed_error = sp.v_m_s - u;
        let feed_forward = self.terms.linear_drag.x * sp.v_m_s
            + self.terms.quadratic_drag.x * sp.v_m_s * sp.v_m_s.abs();
        let mut f_forward = feed_forward
            + self.terms.mass_kg.x
                * (g.speed_gain_per_s * speed_error
                    + g.speed_integral_per_s2 * self.speed_integral);
        let mut f_side = -self.terms.mass_kg.y * g.lateral_gain_per_s * v_side;
        let horizontal = f_forward.hypot(f_side);
        let saturated = horizontal > self.terms.max_horizontal_force_n;
        if saturated {
            let scale = self.terms.max_horizontal_force_n / horizontal;
            f_forward *= scale;
            f_side *= scale;
        }
        // Anti-windup: integrate only while the actuators have room (or the error unwinds it).
        if !saturated || speed_error * self.speed_integral < 0.0 {
            self.speed_integral += speed_error * dt_s;
        }

        // Height: feed-forward of weight minus buoyancy + PID.
        let height_error = sp.hold_z_m - body.position.z;
        // In a crossing scene a cascade, as PX4's: the height error asks for a climb rate of
        // at most MAX_CLIMB_M_S, which the force tracks, so that a crossing of metres is a
        // ramp and not a step that saturates the loop (the same PD for small errors).
        let wanted_climb = self
            .crossing
            .is_some()
            .then(|| g.height_gain_per_s2 / g.height_damping_per_s * height_error);
        let f_up_raw = match wanted_climb {
            Some(wanted) => {
                let climb = (sp.climb_m_s + wanted).clamp(-MAX_CLIMB_M_S, MAX_CLIMB_M_S);
                self.hover_force_n
                    + self.terms.mass_kg.z
                        * (g.height_damping_per_s * (climb - body.linvel_m_s.z)
                            + g.height_integral_per_s3 * self.height_integral)
            }
            None => {
                self.hover_force_n
                    + self.terms.mass_kg.z
                        * (g.height_gain_per_s2 * height_error
                            + g.height_damping_per_s * (sp.climb_m_s - body.linvel_m_s.z)
                            + g.height_integral_per_s3 * self.height_integral)
            }
        };
        let [lo, hi] = self.terms.vertical_force_range_n;
        let f_up = f_up_raw.clamp(lo, hi);
        // Anti-windup, and in a crossing scene no integral while the climb rate is held at its
        // limit (the error then is the ramp's, not a disturbance's).
        let ramping =
            wanted_climb.is_some_and(|wanted| (sp.climb_m_s + wanted).abs() > MAX_CLIMB_M_S);
        if (f_up == f_up_raw && !ramping) || height_error * self.height_integral < 0.0 {
            self.height_integral += height_error * dt_s;
        }

        // Yaw rate: damping feed-forward + PI. Roll and pitch: PD to level.
        let rate_error = sp.w_rad_s - w_body.z;
        let tz_raw = self.terms.angular_linear_drag_z * sp.w_rad_s
            + self.terms.inertia_kg_m2.z
                * (g.yaw_rate_gain_per_s * rate_error
                    + g.yaw_rate_integral_per_s2 * self.yaw_rate_integral);
        let tz = tz_raw.clamp(-self.terms.max_torque_n_m.z, self.terms.max_torque_n_m.z);
        if tz == tz_raw || rate_error * self.yaw_rate_integral < 0.0 {
            self.yaw_rate_integral += rate_error * dt_s;
        }
        let mut force = forward * f_forward + left * f_side + Vec3::new(0.0, 0.0, f_up);
        let (mut roll_target, mut pitch_target) = (0.0f32, 0.0f32);
        if let Some(c) = &self.crossing {
            // The rotors out of the water push along the body's z axis only (a multirotor's
            // attitude-thrust coupling): the vehicle tilts towards the horizontal force wanted,
            // as far as hover thrust at the tilt limit gives, and their thrust is the share of
            // the wanted force along that axis, so it accelerates once it has tilted. The
            // rotors in the water push as vectored thrusters.
            let dry = 1.0 - c.rotors_wet;
            let thrust_scale = self.hover_force_n.max(f_up).max(1.0);
            let limit = c.tilt_limit_rad;
            pitch_target = dry * (f_forward / thrust_scale).atan().clamp(-limit, limit);
            roll_target = dry * (-f_side / thrust_scale).atan().clamp(-limit, limit);
            let axis = body.rotation * Vec3::new(0.0, 0.0, 1.0);
            let thrust = (force * dry).dot(axis).max(0.0);
            force = force * c.rotors_wet + axis * thrust;
        }
        let tx = (self.terms.inertia_kg_m2.x
            * (-g.attitude_gain_per_s2 * (roll - roll_target)
                - g.attitude_damping_per_s * w_body.x))
            .clamp(-self.terms.max_torque_n_m.x, self.terms.max_torque_n_m.x);
        let ty = (self.terms.inertia_kg_m2.y
            * (-g.attitude_gain_per_s2 * (pitch - pitch_target)
                - g.attitude_damping_per_s * w_body.y))
            .clamp(-self.terms.max_torque_n_m.y, self.terms.max_torque_n_m.y);

        Wrench {
            force_n: force,
            torque_n_m: body.rotation * Vec3::new(tx, ty, tz),
        }
    }
}
