//! The vehicle's physical parameters (`assets/vehicle.toml`): rigid body, and per medium its
//! drag, added mass, actuator limits and controller gains.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::scene::Domain;

/// The vehicle file shipped with the crate, embedded so the binary needs no files around.
pub const BUILTIN_VEHICLE: &str = include_str!("../../assets/vehicle.toml");

/// Rigid-body properties (body frame: x forward, y left, z up, origin at the centre of mass).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyParams {
    pub mass_kg: f32,
    /// Principal moments of inertia about x, y, z (kg m^2).
    pub inertia_kg_m2: [f32; 3],
    /// Half sizes of the collision box (m).
    pub half_extents_m: [f32; 3],
    /// Displaced volume when fully submerged (m^3).
    pub volume_m3: f32,
    /// Centre of buoyancy relative to the centre of mass, body frame (m).
    pub center_of_buoyancy_m: [f32; 3],
}

/// Gains of the low-level controller in one medium.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerGains {
    pub speed_gain_per_s: f32,
    pub speed_integral_per_s2: f32,
    pub lateral_gain_per_s: f32,
    pub yaw_rate_gain_per_s: f32,
    pub yaw_rate_integral_per_s2: f32,
    pub height_gain_per_s2: f32,
    pub height_damping_per_s: f32,
    pub height_integral_per_s3: f32,
    pub attitude_gain_per_s2: f32,
    pub attitude_damping_per_s: f32,
}

/// How the vehicle and the medium interact, and what its actuators can do there.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MediumParams {
    /// Linear damping per body axis (N s/m).
    #[serde(default)]
    pub linear_drag_n_s_m: [f32; 3],
    /// Quadratic damping per body axis (N s^2/m^2).
    pub quadratic_drag_n_s2_m2: [f32; 3],
    /// Linear rotational damping about body x, y, z (N m s/rad).
    pub angular_linear_drag_n_m_s: [f32; 3],
    /// Quadratic rotational damping (N m s^2/rad^2).
    pub angular_quadratic_drag_n_m_s2: [f32; 3],
    /// Added mass per body axis (kg).
    #[serde(default)]
    pub added_mass_kg: [f32; 3],
    /// Added moment of inertia per body axis (kg m^2).
    #[serde(default)]
    pub added_inertia_kg_m2: [f32; 3],
    /// Largest force in the horizontal plane the actuators produce (N).
    pub max_horizontal_force_n: f32,
    /// Range of the vertical force (N).
    pub vertical_force_range_n: [f32; 2],
    /// Largest torque about body x, y, z (N m).
    pub max_torque_n_m: [f32; 3],
    pub controller: ControllerGains,
}

/// A validated vehicle description.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    pub name: String,
    pub body: BodyParams,
    pub air: MediumParams,
    pub water: MediumParams,
}

impl VehicleParams {
    /// This vehicle with its mass and inertia scaled by `mass` (a payload of uniform density),
    /// every drag coefficient of both media by `drag`, and the added mass and inertia by
    /// `added_mass`: one draw of domain randomisation ([`crate::scene::Randomisation`]).
    pub fn scaled(&self, mass: f32, drag: f32, added_mass: f32) -> VehicleParams {
        let mut v = self.clone();
        v.body.mass_kg *= mass;
        v.body.inertia_kg_m2 = v.body.inertia_kg_m2.map(|i| i * mass);
        for m in [&mut v.air, &mut v.water] {
            for d in [
                &mut m.linear_drag_n_s_m,
                &mut m.quadratic_drag_n_s2_m2,
                &mut m.angular_linear_drag_n_m_s,
                &mut m.angular_quadratic_drag_n_m_s2,
            ] {
                *d = d.map(|c| c * drag);
            }
            m.added_mass_kg = m.added_mass_kg.map(|a| a * added_mass);
            m.added_inertia_kg_m2 = m.added_inertia_kg_m2.map(|a| a * added_mass);
        }
        v
    }

    /// The vehicle shipped in `assets/vehicle.toml`.
    pub fn builtin() -> VehicleParams {
        // The embedded file is validated by a test, so this cannot fail in a released build.
        VehicleParams::from_toml_str(BUILTIN_VEHICLE, "<embedded assets/vehicle.toml>")
            .expect("embedded vehicle file is valid")
    }

    pub fn from_file(path: &Path) -> Result<VehicleParams> {
        let text = crate::config::read_text(path)?;
        VehicleParams::from_toml_str(&text, &path.display().to_string())
    }

    pub fn from_toml_str(text: &str, origin: &str) -> Result<VehicleParams> {
        let v: VehicleParams = crate::config::parse_toml(
            text,
            origin,
            "a vehicle needs `name`, [body], [air] and [water]",
        )?;
        v.validate(origin)?;
        Ok(v)
    }

    pub fn medium(&self, domain: Domain) -> &MediumParams {
        match domain {
            Domain::Air => &self.air,
            Domain::Water => &self.water,
        }
    }

    /// Radius (m) of the vehicle's footprint in the floor plane (the collision box's corner).
    pub fn footprint_radius_m(&self) -> f32 {
        self.body.half_extents_m[0].hypot(self.body.half_extents_m[1])
    }

    pub fn validate(&self, origin: &str) -> Result<()> {
        let positive = |field: &str, v: f32| -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::invalid(
                    origin,
                    field,
                    format!("must be finite and > 0 (got {v})"),
                ))
            }
        };
        let non_negative = |field: &str, v: f32| -> Result<()> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(Error::invalid(
                    origin,
                    field,
                    format!("must be finite and >= 0 (got {v})"),
                ))
            }
        };
        if self.name.trim().is_empty() {
            return Err(Error::invalid(origin, "name", "must not be empty"));
        }
        let b = &self.body;
        positive("body.mass_kg", b.mass_kg)?;
        for i in 0..3 {
            positive(&format!("body.inertia_kg_m2[{i}]"), b.inertia_kg_m2[i])?;
            positive(&format!("body.half_extents_m[{i}]"), b.half_extents_m[i])?;
            let c = b.center_of_buoyancy_m[i];
            if !c.is_finite() || c.abs() > b.half_extents_m[i] {
                return Err(Error::invalid(
                    origin,
                    format!("body.center_of_buoyancy_m[{i}]"),
                    format!("must be finite and inside the body (got {c})"),
                ));
            }
        }
        positive("body.volume_m3", b.volume_m3)?;
        for (name, m) in [("air", &self.air), ("water", &self.water)] {
            let f = |s: &str| format!("{name}.{s}");
            for i in 0..3 {
                non_negative(
                    &f(&format!("linear_drag_n_s_m[{i}]")),
                    m.linear_drag_n_s_m[i],
                )?;
                non_negative(
                    &f(&format!("quadratic_drag_n_s2_m2[{i}]")),
                    m.quadratic_drag_n_s2_m2[i],
                )?;
                non_negative(
                    &f(&format!("angular_linear_drag_n_m_s[{i}]")),
                    m.angular_linear_drag_n_m_s[i],
                )?;
                non_negative(
                    &f(&format!("angular_quadratic_drag_n_m_s2[{i}]")),
                    m.angular_quadratic_drag_n_m_s2[i],
                )?;
                non_negative(&f(&format!("added_mass_kg[{i}]")), m.added_mass_kg[i])?;
                non_negative(
                    &f(&format!("added_inertia_kg_m2[{i}]")),
                    m.added_inertia_kg_m2[i],
                )?;
                positive(&f(&format!("max_torque_n_m[{i}]")), m.max_torque_n_m[i])?;
            }
            if m.linear_drag_n_s_m
                .iter()
                .chain(&m.quadratic_drag_n_s2_m2)
                .all(|d| *d == 0.0)
            {
                return Err(Error::invalid(
                    origin,
                    f("quadratic_drag_n_s2_m2"),
                    "a medium with no drag at all has no terminal speed",
                ));
            }
            positive(&f("max_horizontal_force_n"), m.max_horizontal_force_n)?;
            let [lo, hi] = m.vertical_force_range_n;
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(Error::invalid(
                    origin,
                    f("vertical_force_range_n"),
                    format!("must be [lo, hi] with lo < hi, finite (got [{lo}, {hi}])"),
                ));
            }
            let g = &m.controller;
            for (field, v) in [
                ("speed_gain_per_s", g.speed_gain_per_s),
                ("lateral_gain_per_s", g.lateral_gain_per_s),
                ("yaw_rate_gain_per_s", g.yaw_rate_gain_per_s),
                ("height_gain_per_s2", g.height_gain_per_s2),
                ("height_damping_per_s", g.height_damping_per_s),
                ("attitude_gain_per_s2", g.attitude_gain_per_s2),
                ("attitude_damping_per_s", g.attitude_damping_per_s),
            ] {
                positive(&f(&format!("controller.{field}")), v)?;
            }
            for (field, v) in [
                ("speed_integral_per_s2", g.speed_integral_per_s2),
                ("yaw_rate_integral_per_s2", g.yaw_rate_integral_per_s2),
                ("height_integral_per_s3", g.height_integral_per_s3),
            ] {
                non_negative(&f(&format!("controller.{field}")), v)?;
            }
        }
        Ok(())
    }
}
