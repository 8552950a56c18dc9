//! Range sensors: the 2D scanning LiDAR the vehicle carries in air and the multibeam
//! forward-looking sonar it carries under water, both cast analytically against the scene.
//!
//! # Frames and conventions
//!
//! * Scene frame: Z up, origin at the centre of the tank floor, metres (see [`crate::scene`]).
//! * Sensor frame: x forward, y left, z up. A [`SensorPose`] places it in the scene frame; its
//!   rotation turns the sensor's ray tables, so a pitched or rolled vehicle tilts its beams.
//! * Angles are counter-clockwise positive about the sensor's z axis, zero straight ahead
//!   (the ROS `LaserScan` convention): a beam at +90 deg looks left.
//!
//! # What the rays hit
//!
//! [`RayScene`] holds the scene's primitives in structure-of-arrays form: the inner faces of the
//! four walls (only below their top: the tank is open), the floor `z = 0`, and the obstacles'
//! sides and top caps (vertical cylinders and yawed vertical boxes standing on the floor).
//! [`cast_ray`] is the scalar reference; [`CpuLidar`] and [`CpuSonar`] cast whole scans in
//! fixed-size chunks with branch-free inner loops that the compiler vectorises.
//!
//! [`SectorMap`] reduces a scan to the observation's range sectors (minimum per sector,
//! normalised by a common maximum range shared by both sensors).

pub mod bulk;
pub mod cpu;
pub mod gpu;
pub mod io;
pub mod movers;
pub mod noise;
mod ray;
mod sectors;
pub mod sonar_image;

pub use cpu::{CpuLidar, CpuSonar};
pub use gpu::GpuSensors;
pub use movers::{Hull, PoseMovers};
pub use noise::LidarNoise;
pub use ray::{RayScene, SurfaceKind, cast_ray};
pub use sectors::SectorMap;
pub use sonar_image::{CpuSonarImager, SonarImage, SonarImageModel};

use rapier3d::glamx::{Quat, Vec3};
use serde::{Deserialize, Serialize};

/// Where a sensor sits and how it is turned, in the scene frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorPose {
    /// The sensor's origin (m, scene frame).
    pub position: Vec3,
    /// Rotation from the sensor frame (x forward, y left, z up) to the scene frame. Must be a
    /// unit quaternion.
    pub rotation: Quat,
}

impl SensorPose {
    /// A level sensor at `(x, y, z)` (m) facing `yaw_rad` (rotation about Z, counter-clockwise
    /// from +x).
    pub fn level(x: f32, y: f32, z: f32, yaw_rad: f32) -> Self {
        SensorPose {
            position: Vec3::new(x, y, z),
            rotation: Quat::from_rotation_z(yaw_rad),
        }
    }
}

/// A planar scanning LiDAR: `beams` rays evenly spread over `fov_rad`, centred on the heading.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LidarSpec {
    /// Number of beams (the first and last sit on the edges of the field of view).
    pub beams: usize,
    /// Field of view (rad).
    pub fov_rad: f32,
    /// Maximum range (m): beams that hit nothing read exactly this.
    pub max_range_m: f32,
}

impl LidarSpec {
    /// Hokuyo UST-10LX: 1081 beams over 270 deg (0.25 deg apart), 10 m.
    pub fn hokuyo_ust10lx() -> Self {
        LidarSpec {
            beams: 1081,
            fov_rad: 270f64.to_radians() as f32,
            max_range_m: 10.0,
        }
    }

    /// Beam `i`'s angle from the heading (rad, counter-clockwise positive):
    /// `-fov/2 + i * fov / (beams - 1)`, so beam 0 looks at heading - fov/2 and the middle beam
    /// (540 of 1081) straight ahead. A single-beam LiDAR looks straight ahead.
    pub fn beam_angle_rad(&self, i: usize) -> f32 {
        if self.beams < 2 {
            return 0.0;
        }
        // In f64 and in this form so that the middle beam is exactly 0 and the edge beams are
        // exactly -+fov/2.
        (self.fov_rad as f64 * (i as f64 / (self.beams - 1) as f64 - 0.5)) as f32
    }
    /// Every beam's unit direction in the sensor frame (in its xy plane), in beam order: the
    /// table every back end casts.
    pub fn beam_directions(&self) -> Vec<Vec3> {
        (0..self.beams)
            .map(|i| {
                let (s, c) = (self.beam_angle_rad(i) as f64).sin_cos();
                Vec3::new(c as f32, s as f32, 0.0)
            })
            .collect()
    }
}

/// A multibeam forward-looking sonar: `beams` fan beams side by side over `h_fov_rad`, each
/// `h_fov_rad / beams` wide and `v_fov_rad` tall. Each beam is sampled by
/// `rays_vertical * rays_horizontal` rays at the midpoints of an even grid over its aperture;
/// the beam's first return is the nearest of its rays' hits.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SonarSpec {
    /// Number of beams across the horizontal field of view.
    pub beams: usize,
    /// Horizontal field of view (rad).
    pub h_fov_rad: f32,
    /// Vertical field of view (rad), centred on the sensor's horizontal plane.
    pub v_fov_rad: f32,
    /// Maximum range (m).
    pub max_range_m: f32,
    /// Range bins of the sonar image (used by imaging back ends, not by first returns).
    pub bins: usize,
    /// Rays per beam across the vertical aperture.
    pub rays_vertical: usize,
    /// Rays per beam across the beam's horizontal width.
    pub rays_horizontal: usize,
}

impl SonarSpec {
    /// The paper's sonar: 256 beams, 90 deg x 15 deg, 20 m, 1000 bins; 8 x 2 rays per beam.
    pub fn paper() -> Self {
        SonarSpec {
            beams: 256,
            h_fov_rad: 90f64.to_radians() as f32,
            v_fov_rad: 15f64.to_radians() as f32,
            max_range_m: 20.0,
            bins: 1000,
            rays_vertical: 8,
            rays_horizontal: 2,
        }
    }

    /// Beam `j`'s centre angle from the heading (rad, counter-clockwise positive):
    /// `-h_fov/2 + h_fov * (j + 0.5) / beams`.
    pub fn beam_angle_rad(&self, j: usize) -> f32 {
        (self.h_fov_rad as f64 * ((j as f64 + 0.5) / self.beams as f64 - 0.5)) as f32
    }

    /// Width of one beam (rad).
    pub fn beam_width_rad(&self) -> f32 {
        (self.h_fov_rad as f64 / self.beams as f64) as f32
    }

    /// Rays per beam.
    pub fn rays_per_beam(&self) -> usize {
        self.rays_vertical * self.rays_horizontal
    }

    /// Horizontal offset (rad) of a beam's ray column `m` from the beam's centre:
    /// midpoints of `rays_horizontal` even slices of the beam's width.
    pub fn ray_azimuth_offset_rad(&self, m: usize) -> f32 {
        let w = self.h_fov_rad as f64 / self.beams as f64;
        (w * ((m as f64 + 0.5) / self.rays_horizontal as f64 - 0.5)) as f32
    }

    /// Elevation (rad, up positive) of a beam's ray row `k`: midpoints of `rays_vertical` even
    /// slices of `[-v_fov/2, v_fov/2]`.
    pub fn ray_elevation_rad(&self, k: usize) -> f32 {
        (self.v_fov_rad as f64 * ((k as f64 + 0.5) / self.rays_vertical as f64 - 0.5)) as f32
    }

    /// Every ray's unit direction in the sensor frame, beam by beam, then row `k`, then column
    /// `m`: azimuth `beam_angle(j) + ray_azimuth_offset(m)`, elevation `ray_elevation(k)`. The
    /// table every back end casts.
    pub fn ray_directions(&self) -> Vec<Vec3> {
        let mut dirs = Vec::with_capacity(self.beams * self.rays_per_beam());
        for j in 0..self.beams {
            let beam = self.beam_angle_rad(j) as f64;
            for k in 0..self.rays_vertical {
                let (se, ce) = (self.ray_elevation_rad(k) as f64).sin_cos();
                for m in 0..self.rays_horizontal {
                    let (sa, ca) = (beam + self.ray_azimuth_offset_rad(m) as f64).sin_cos();
                    dirs.push(Vec3::new((ce * ca) as f32, (ce * sa) as f32, se as f32));
                }
            }
        }
        dirs
    }
}
