//! The air-water crossing: one medium model for a tank filled to `tank.water_level_m`, air
//! above and water below, in which every force is continuous through the surface.
//!
//! The hull's displaced volume is spread over its collision box, cut into `COLUMNS` x
//! `COLUMNS` columns along the body's z axis. Each column's immersed share is where its axis
//! lies below the surface, at any attitude ([`HullImmersion::of`]); buoyancy acts on each
//! column at its immersed part's centre (plus the vehicle's trim offset, the centre of
//! buoyancy above the centre of mass), so both the force and its moment follow the immersed
//! part of the hull as it crosses and tilts. Drag is each medium's, relative to its own flow
//! (wind, current), weighed by the hull's share in it; added mass is the water's times the
//! immersed share, so above the surface the vehicle falls as a body in air falls. The rotors'
//! immersion ([`rotor_immersion`]) says which actuators push: the low-level controller blends
//! its two media's limits and gains by it.
//!
//! Against the usual simulators: UUV Simulator's buoyancy steps from half to zero as the hull's
//! centre crosses and its added mass and damping apply whether or not the hull is wet;
//! BiguaSim gates each rotor by its own immersion and blends the density across a band. Here
//! the hull's immersion is geometric and continuous, and so is every term that depends on it.

use crate::math::{Quat, Vec3};
use crate::physics::fluid::{BodyState, Damping, FluidModel, GRAVITY_M_S2, OuProcess, Wrench};
use crate::physics::vehicle::VehicleParams;
use crate::rng::SimRng;
use crate::scene::{Domain, Scene};

/// Columns per side of the hull's grid (16 columns in all).
pub const COLUMNS: usize = 4;

/// Rotors of the vehicle: evenly spaced round the hull's rim, in its mid-plane (an
/// octocopter-like HUAUV, as HyDrone).
pub const ROTORS: usize = 8;

/// Vertical band (m) over which a rotor goes from dry to wet as the surface passes its disc:
/// the blades' sweep, about a propeller's thickness, so that the thrust handover is continuous.
pub const ROTOR_WETTING_BAND_M: f32 = 0.04;

/// How much of the hull is under the surface, and where.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HullImmersion {
    /// Share of the hull's volume below the surface, in [0, 1].
    pub fraction: f32,
    /// Sum over the columns of `share_c * lever_c`, the lever of each column's immersed part
    /// from the centre of mass (scene frame, m), over the column count: the buoyancy's moment
    /// is `this x F_full` with `F_full` the fully submerged buoyancy.
    pub weighted_lever_m: Vec3,
}

impl HullImmersion {
    /// The immersion of a box of half extents `half_m` (body frame, centred on the centre of
    /// mass) at `position` and `rotation`, under a surface at height `level_m`; `trim_m`
    /// (body frame) shifts every column's centre of buoyancy (the vehicle's centre of
    /// buoyancy when fully submerged).
    pub fn of(
        position: Vec3,
        rotation: Quat,
        half_m: [f32; 3],
        trim_m: Vec3,
        level_m: f32,
    ) -> HullImmersion {
        // Most substeps the whole box is on one side of the surface: its half height in the
        // scene frame says so without the columns. Clear of it by the flat columns' wetting
        // millimetre, the columns would give exactly 0, or 1 with each column's immersed
        // centre at its middle, whose mean lever is the trim.
        let [hx, hy, hz] = half_m;
        let half_height_m = (rotation * Vec3::X).z.abs() * hx
            + (rotation * Vec3::Y).z.abs() * hy
            + (rotation * Vec3::Z).z.abs() * hz;
        if position.z - half_height_m >= level_m + FLAT_M {
            return HullImmersion {
                fraction: 0.0,
                weighted_lever_m: Vec3::ZERO,
            };
        }
        if position.z + half_height_m <= level_m - FLAT_M {
            return HullImmersion {
                fraction: 1.0,
                weighted_lever_m: rotation * trim_m,
            };
        }
        Self::of_columns(position, rotation, half_m, trim_m, level_m)
    }

    /// [`HullImmersion::of`] summed over the columns, whatever the box's height.
    fn of_columns(
        position: Vec3,
        rotation: Quat,
        half_m: [f32; 3],
        trim_m: Vec3,
        level_m: f32,
    ) -> HullImmersion {
        let [hx, hy, hz] = half_m;
        let axis = rotation * Vec3::new(0.0, 0.0, 2.0 * hz); // bottom to top, scene frame
        let trim = rotation * trim_m;
        let (mut fraction, mut lever) = (0.0f32, Vec3::ZERO);
        for i in 0..COLUMNS {
            for j in 0..COLUMNS {
                let x = hx * ((2 * i + 1) as f32 / COLUMNS as f32 - 1.0);
                let y = hy * ((2 * j + 1) as f32 / COLUMNS as f32 - 1.0);
                let bottom = rotation * Vec3::new(x, y, -hz);
                // The column's axis is bottom + t * axis, t in [0, 1]; z(t) = zb + t dz.
                let (zb, dz) = (position.z + bottom.z, axis.z);
                let (share, centre_t) = wet_part(zb, dz, level_m);
                fraction += share;
                lever += (bottom + axis * centre_t + trim) * share;
            }
        }
        let n = (COLUMNS * COLUMNS) as f32;
        HullImmersion {
            fraction: fraction / n,
            weighted_lever_m: lever / n,
        }
    }
}

/// A column lying flat (its axis within this of level, m) wets over this height.
const FLAT_M: f32 = 1e-3;

/// The wet share of a segment `z(t) = zb + t dz`, t in [0, 1], under a surface at `level`,
/// and the parameter t of its wet part's centre. Continuous in `zb` for any `dz`; a segment
/// lying flat (|dz| under a millimetre) wets over that millimetre instead of at once.
fn wet_part(zb: f32, dz: f32, level: f32) -> (f32, f32) {
    if dz.abs() < FLAT_M {
        let share = ((level - zb) / FLAT_M + 0.5).clamp(0.0, 1.0);
        return (share, 0.5);
    }
    let crossing = ((level - zb) / dz).clamp(0.0, 1.0);
    if dz > 0.0 {
        // Upright: wet from the bottom up to the crossing.
        (crossing, 0.5 * crossing)
    } else {
        // Upside down: wet from the crossing up to t = 1.
        (1.0 - crossing, 0.5 * (crossing + 1.0))
    }
}

/// The rotors' positions in the body frame: round the hull's rim in its mid-plane.
pub fn rotor_positions(half_m: [f32; 3]) -> [Vec3; ROTORS] {
    let radius = half_m[0].min(half_m[1]);
    std::array::from_fn(|k| {
        let angle = (k as f32 + 0.5) * std::f32::consts::TAU / ROTORS as f32;
        Vec3::new(radius * angle.cos(), radius * angle.sin(), 0.0)
    })
}

/// Share of the rotors under water, each wetting over [`ROTOR_WETTING_BAND_M`] as the surface
/// passes its hub, in [0, 1].
pub fn rotor_immersion(body: &BodyState, rotors: &[Vec3; ROTORS], level_m: f32) -> f32 {
    let wet: f32 = rotors
        .iter()
        .map(|r| {
            let z = body.position.z + (body.rotation * *r).z;
            ((level_m - z) / ROTOR_WETTING_BAND_M + 0.5).clamp(0.0, 1.0)
        })
        .sum();
    wet / ROTORS as f32
}

/// Air above `level_m`, water below, in one tank: the medium of a scene with
/// `tank.water_level_m`.
pub struct CrossingModel {
    /// The medium the episode starts in (what [`FluidModel::domain`] reports).
    start: Domain,
    vehicle: VehicleParams,
    level_m: f32,
    /// Buoyancy when fully submerged (N).
    full_buoyancy_n: f32,
    trim_m: Vec3,
    rotors: [Vec3; ROTORS],
    air_damping: Damping,
    water_damping: Damping,
    wind: OuProcess,
    current: OuProcess,
}

impl CrossingModel {
    /// The crossing medium of `scene` (which must set `tank.water_level_m`); the wind and the
    /// current draw from `rng`, the wind first.
    pub fn new(scene: &Scene, start: Domain, vehicle: &VehicleParams, rng: SimRng) -> Self {
        let level_m = scene.tank.water_level_m.unwrap_or(scene.water.surface_z_m);
        // The current on its own ChaCha stream of the same key, so that neither shifts the
        // other's draws.
        let mut current_rng = rng.clone();
        current_rng.set_stream(1);
        let wind_rng = rng;
        CrossingModel {
            start,
            vehicle: vehicle.clone(),
            level_m,
            full_buoyancy_n: scene.water.density_kg_m3 * vehicle.body.volume_m3 * GRAVITY_M_S2,
            trim_m: Vec3::from(vehicle.body.center_of_buoyancy_m),
            rotors: rotor_positions(vehicle.body.half_extents_m),
            air_damping: Damping::new(&vehicle.air),
            water_damping: Damping::new(&vehicle.water),
            wind: OuProcess::new(&scene.air.wind, wind_rng),
            current: OuProcess::new(&scene.water.current, current_rng),
        }
    }

    /// The surface's height above the floor (m).
    pub fn level_m(&self) -> f32 {
        self.level_m
    }

    /// How much of the hull is under water, and where.
    pub fn immersion(&self, body: &BodyState) -> HullImmersion {
        HullImmersion::of(
            body.position,
            body.rotation,
            self.vehicle.body.half_extents_m,
            self.trim_m,
            self.level_m,
        )
    }
}

impl FluidModel for CrossingModel {
    fn domain(&self) -> Domain {
        self.start
    }
    fn advance(&mut self, dt_s: f32) {
        self.wind.advance(dt_s);
        self.current.advance(dt_s);
    }
    fn flow_m_s(&self) -> Vec3 {
        // The start medium's: the state-dependent flows enter the drag in `wrench`.
        match self.start {
            Domain::Air => self.wind.value().extend(0.0),
            Domain::Water => self.current.value().extend(0.0),
        }
    }
    fn wrench(&self, body: &BodyState) -> Wrench {
        self.wrench_at(body, &self.immersion(body))
    }
    fn added_mass(&self) -> (Vec3, Vec3) {
        // Fully submerged; `wrench_and_share` gives the share the hull's immersion adds.
        (
            Vec3::from(self.vehicle.water.added_mass_kg),
            Vec3::from(self.vehicle.water.added_inertia_kg_m2),
        )
    }
    fn hover_force_n(&self) -> f32 {
        match self.start {
            Domain::Air => self.vehicle.body.mass_kg * GRAVITY_M_S2,
            Domain::Water => self.vehicle.body.mass_kg * GRAVITY_M_S2 - self.full_buoyancy_n,
        }
    }
    fn crossing(&self) -> Option<&CrossingModel> {
        Some(self)
    }
}

impl CrossingModel {
    /// [`FluidModel::wrench`] for an immersion already computed.
    fn wrench_at(&self, body: &BodyState, wet: &HullImmersion) -> Wrench {
        let full = Vec3::new(0.0, 0.0, self.full_buoyancy_n);
        let hydrostatic = Wrench {
            force_n: full * wet.fraction
                + Vec3::new(0.0, 0.0, -self.vehicle.body.mass_kg * GRAVITY_M_S2),
            torque_n_m: wet.weighted_lever_m.cross(full),
        };
        let wind = self.wind.value().extend(0.0);
        let current = self.current.value().extend(0.0);
        // A medium the hull is wholly out of adds exactly nothing: skip its drag.
        match wet.fraction {
            0.0 => hydrostatic + self.air_damping.wrench(body, wind),
            1.0 => hydrostatic + self.water_damping.wrench(body, current),
            f => {
                hydrostatic
                    + self.air_damping.wrench(body, wind) * (1.0 - f)
                    + self.water_damping.wrench(body, current) * f
            }
        }
    }
}

/// What the world updates every substep in a crossing scene: the added mass, the hover
/// force the controller feeds forward, and the rotors' immersion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MediumShare {
    pub added_mass_kg: Vec3,
    pub added_inertia_kg_m2: Vec3,
    /// Weight minus the buoyancy of the hull's immersed part (N).
    pub hover_force_n: f32,
    /// Share of the rotors under water.
    pub rotors_wet: f32,
}

impl CrossingModel {
    /// The fluid wrench and the state-dependent terms at `body` (air's added mass, none, and
    /// water's by immersion), the hull's immersion computed once for both: what the world
    /// takes every substep.
    pub fn wrench_and_share(&self, body: &BodyState) -> (Wrench, MediumShare) {
        let immersion = self.immersion(body);
        let wet = immersion.fraction;
        let air = &self.vehicle.air;
        let water = &self.vehicle.water;
        let mix = |a: [f32; 3], w: [f32; 3]| Vec3::from(a) * (1.0 - wet) + Vec3::from(w) * wet;
        let share = MediumShare {
            added_mass_kg: mix(air.added_mass_kg, water.added_mass_kg),
            added_inertia_kg_m2: mix(air.added_inertia_kg_m2, water.added_inertia_kg_m2),
            hover_force_n: self.vehicle.body.mass_kg * GRAVITY_M_S2 - self.full_buoyancy_n * wet,
            rotors_wet: rotor_immersion(body, &self.rotors, self.level_m),
        };
        (self.wrench_at(body, &immersion), share)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Clear of the surface the immersion is what the columns give (0, or 1 with the trim as
    /// the lever) at any attitude; near it, the columns themselves.
    #[test]
    fn a_hull_clear_of_the_surface_is_what_its_columns_give() {
        let half = [0.3, 0.3, 0.1];
        let trim = Vec3::new(0.0, 0.0, 0.02);
        let mut rng = crate::rng::stream(9, "test/immersion");
        use rand::RngExt;
        for _ in 0..2000 {
            let rotation = Quat::from_euler(
                crate::math::EulerRot::ZYX,
                rng.random_range(-3.1..3.1),
                rng.random_range(-1.5..1.5),
                rng.random_range(-3.1..3.1),
            );
            let position = Vec3::new(0.0, 0.0, rng.random_range(0.5..2.5));
            let fast = HullImmersion::of(position, rotation, half, trim, 1.5);
            let columns = HullImmersion::of_columns(position, rotation, half, trim, 1.5);
            assert!(
                (fast.fraction - columns.fraction).abs() < 1e-6,
                "{position} {rotation}: {} against {}",
                fast.fraction,
                columns.fraction
            );
            assert!(
                (fast.weighted_lever_m - columns.weighted_lever_m).length() < 1e-6,
                "{position} {rotation}: {} against {}",
                fast.weighted_lever_m,
                columns.weighted_lever_m
            );
        }
    }
}
