//! The low-level controller: turns the policy's set-points (forward speed v, yaw rate w) into a
//! body wrench within the medium's actuator limits, while holding altitude (air) or depth
//! (water) and a level attitude. It stands for RotorS' and UUV Simulator's velocity
//! controllers: the policy never sees forces, only how the closed loop responds.
//!
//! Thrust vectoring is abstracted: the vehicle produces horizontal force directly instead of
//! tilting, so the attitude loop only has to cancel disturbances.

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
}

/// PI speed and yaw-rate loops, PID height loop, PD attitude loop, with anti-windup.
#[derive(Clone, Debug)]
pub struct LowLevelController {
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
    hover_force_n: f32,
    speed_integral: f32,
    yaw_rate_integral: f32,
    height_integral: f32,
}

impl LowLevelController {
    pub fn new(vehicle: &VehicleParams, domain: Domain, hover_force_n: f32) -> Self {
        let m: &MediumParams = vehicle.medium(domain);
        LowLevelController {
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
            hover_force_n,
            speed_integral: 0.0,
            yaw_rate_integral: 0.0,
            height_integral: 0.0,
        }
    }

    /// The actuator wrench (scene frame) for this substep.
    pub fn command(&mut self, sp: &SetPoint, body: &BodyState, dt_s: f32) -> Wrench {
        let g = &self.gains;
        let (yaw, pitch, roll) = body.rotation.to_euler(EulerRot::ZYX);
        let (sin_yaw, cos_yaw) = yaw.sin_cos();
        let forward = Vec3::new(cos_yaw, sin_yaw, 0.0);
        let left = Vec3::new(-sin_yaw, cos_yaw, 0.0);
        let u = body.linvel_m_s.dot(forward);
        let v_side = body.linvel_m_s.dot(left);
        let w_body = body.rotation.inverse() * body.angvel_rad_s;

        // Forward speed: nominal-drag feed-forward + PI; side slip: P towards zero.
        let speed_error = sp.v_m_s - u;
        let feed_forward =
            self.linear_drag.x * sp.v_m_s + self.quadratic_drag.x * sp.v_m_s * sp.v_m_s.abs();
        let mut f_forward = feed_forward
            + self.mass_kg.x
                * (g.speed_gain_per_s * speed_error
                    + g.speed_integral_per_s2 * self.speed_integral);
        let mut f_side = -self.mass_kg.y * g.lateral_gain_per_s * v_side;
        let horizontal = f_forward.hypot(f_side);
        let saturated = horizontal > self.max_horizontal_force_n;
        if saturated {
            let scale = self.max_horizontal_force_n / horizontal;
            f_forward *= scale;
            f_side *= scale;
        }
        // Anti-windup: integrate only while the actuators have room (or the error unwinds it).
        if !saturated || speed_error * self.speed_integral < 0.0 {
            self.speed_integral += speed_error * dt_s;
        }

        // Height: feed-forward of weight minus buoyancy + PID.
        let height_error = sp.hold_z_m - body.position.z;
        let f_up_raw = self.hover_force_n
            + self.mass_kg.z
                * (g.height_gain_per_s2 * height_error
                    - g.height_damping_per_s * body.linvel_m_s.z
                    + g.height_integral_per_s3 * self.height_integral);
        let [lo, hi] = self.vertical_force_range_n;
        let f_up = f_up_raw.clamp(lo, hi);
        if f_up == f_up_raw || height_error * self.height_integral < 0.0 {
            self.height_integral += height_error * dt_s;
        }

        // Yaw rate: damping feed-forward + PI. Roll and pitch: PD to level.
        let rate_error = sp.w_rad_s - w_body.z;
        let tz_raw = self.angular_linear_drag_z * sp.w_rad_s
            + self.inertia_kg_m2.z
                * (g.yaw_rate_gain_per_s * rate_error
                    + g.yaw_rate_integral_per_s2 * self.yaw_rate_integral);
        let tz = tz_raw.clamp(-self.max_torque_n_m.z, self.max_torque_n_m.z);
        if tz == tz_raw || rate_error * self.yaw_rate_integral < 0.0 {
            self.yaw_rate_integral += rate_error * dt_s;
        }
        let tx = (self.inertia_kg_m2.x
            * (-g.attitude_gain_per_s2 * roll - g.attitude_damping_per_s * w_body.x))
            .clamp(-self.max_torque_n_m.x, self.max_torque_n_m.x);
        let ty = (self.inertia_kg_m2.y
            * (-g.attitude_gain_per_s2 * pitch - g.attitude_damping_per_s * w_body.y))
            .clamp(-self.max_torque_n_m.y, self.max_torque_n_m.y);

        Wrench {
            force_n: forward * f_forward + left * f_side + Vec3::new(0.0, 0.0, f_up),
            torque_n_m: body.rotation * Vec3::new(tx, ty, tz),
        }
    }
}
