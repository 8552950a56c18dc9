//! The forward-looking sonar's intensity image (beams x range bins), after Cerqueira et al.
//! (2017): each beam is sampled by a grid of rays over its aperture; every ray that hits a
//! surface adds an echo to the range bin of its hit, then the image gets a gain, speckle and a
//! noise floor, and each beam's first return is its first bin above a threshold.
//!
//! # The model (the GPU shader `shaders/sonar.wgsl` computes exactly this)
//! For beam `j` of a pose, rays at azimuth `beam_angle(j) + ((m + 0.5)/n_h - 0.5) w` (w the beam
//! width) and elevation `((k + 0.5)/n_v - 0.5) v_fov`, `m < n_h`, `k < n_v`, in the sensor
//! frame, rotated by the pose. A ray hitting at range `t < max_range` on a surface with unit
//! normal `n` (see [`RayScene::surface_at`]) and reflectivity `rho` adds
//!
//! `e = rho * |n . d| * exp(-0.2 ln(10) alpha t) / (n_h n_v)`
//!
//! to bin `b = min(floor(t * bins / max_range), bins - 1)`: the cosine law for the incidence
//! angle, two-way absorption of `alpha` dB/m, and a time-varied gain that undoes spherical
//! spreading (as sonar front ends do, so near and far targets read alike). In a scene with a
//! water level, a ray that meets the surface before any solid adds the surface's echo the same
//! way (`n = -z`, `rho = reflectivity_surface`); from above the surface the sonar sees nothing.
//! Then per bin:
//!
//! `v = gain * sum(e)`; with speckle `v *= -ln(1 - u_s)` (fully developed speckle: exponential
//! intensity with mean 1); `v += noise_floor * u_f`,
//!
//! with `u_s`, `u_f` uniform draws keyed by (seed, pose id, beam, bin) (see
//! [`super::noise`]). The first return is `(b + 0.5) * max_range / bins` for the first bin with
//! `v > threshold`, and exactly `max_range` when no bin passes: never an out-of-scale value.

use std::path::Path;

use rapier3d::glamx::{Mat3, Vec3};
use serde::{Deserialize, Serialize};

use super::cpu::DirTable;
use super::noise::{STREAM_SONAR_FLOOR, STREAM_SONAR_SPECKLE, fold_seed, hash32, unit};
use super::ray::{LANES, OriginClass, RayScene, SurfaceKind};
use super::{SensorPose, SonarSpec};
use crate::error::{Error, Result};
use crate::scene::Domain;

/// The imaging model's settings (the beam geometry comes from [`SonarSpec`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SonarImageModel {
    /// Rays per beam across the vertical aperture.
    pub rays_vertical: usize,
    /// Rays per beam across the beam's width.
    pub rays_horizontal: usize,
    /// Linear gain on the summed echo.
    pub gain: f32,
    /// One-way absorption (dB/m); water at several hundred kHz absorbs 0.05-0.2 dB/m.
    pub absorption_db_per_m: f32,
    /// Reflectivity of the tank walls (concrete), the floor, and the obstacles (steel risers).
    pub reflectivity_wall: f32,
    pub reflectivity_floor: f32,
    pub reflectivity_obstacle: f32,
    /// Reflectivity of the water surface seen from below, in a scene with a water level: the
    /// air-water interface reflects almost all of the sound's energy (pressure reflection
    /// coefficient about -1), the strongest reflector in a tank; the cosine law then makes its
    /// echo weak at the grazing angles a level sonar sees it at. 1 when a file leaves it out.
    #[serde(default = "full_reflection")]
    pub reflectivity_surface: f32,
    /// Multiplicative speckle (exponential, mean 1) on every echo.
    pub speckle: bool,
    /// Amplitude of the additive uniform noise floor.
    pub noise_floor: f32,
    /// A bin above this is a return.
    pub threshold: f32,
    /// Seed of the speckle and the noise floor.
    pub seed: u64,
}

fn full_reflection() -> f32 {
    1.0
}

impl SonarImageModel {
    /// The defaults: 32 x 2 rays per beam, speckle and a noise floor below the threshold.
    pub fn paper(seed: u64) -> Self {
        SonarImageModel {
            rays_vertical: 32,
            rays_horizontal: 2,
            gain: 2.0,
            absorption_db_per_m: 0.1,
            reflectivity_wall: 0.5,
            reflectivity_floor: 0.3,
            reflectivity_obstacle: 0.9,
            reflectivity_surface: 1.0,
            speckle: true,
            noise_floor: 0.02,
            threshold: 0.05,
            seed,
        }
    }

    /// The same model with no speckle and no noise floor: deterministic geometry only.
    pub fn noiseless(self) -> Self {
        SonarImageModel {
            speckle: false,
            noise_floor: 0.0,
            ..self
        }
    }

    pub fn rays_per_beam(&self) -> usize {
        self.rays_vertical * self.rays_horizontal
    }

    pub fn reflectivity(&self, kind: SurfaceKind) -> f32 {
        match kind {
            SurfaceKind::Wall => self.reflectivity_wall,
            SurfaceKind::Floor => self.reflectivity_floor,
            SurfaceKind::Obstacle => self.reflectivity_obstacle,
            SurfaceKind::WaterSurface => self.reflectivity_surface,
        }
    }
}

/// One sonar frame: `intensity[beam * bins + bin]`, and each beam's first return (m).
#[derive(Clone, Debug, PartialEq)]
pub struct SonarImage {
    pub beams: usize,
    pub bins: usize,
    pub max_range_m: f32,
    pub intensity: Vec<f32>,
    pub first_return_m: Vec<f32>,
}

impl SonarImage {
    pub fn new(spec: &SonarSpec) -> Self {
        SonarImage {
            beams: spec.beams,
            bins: spec.bins,
            max_range_m: spec.max_range_m,
            intensity: vec![0.0; spec.beams * spec.bins],
            first_return_m: vec![spec.max_range_m; spec.beams],
        }
    }

    /// 8-bit greyscale pixels, `beams` wide and `bins` high, in the layout of
    /// [`SonarImage::write_png`].
    pub fn to_l8(&self) -> Vec<u8> {
        let mut pixels = vec![0u8; self.beams * self.bins];
        for beam in 0..self.beams {
            for bin in 0..self.bins {
                let v = self.intensity[beam * self.bins + bin].clamp(0.0, 1.0);
                let row = self.bins - 1 - bin;
                pixels[row * self.beams + beam] = (v * 255.0).round() as u8;
            }
        }
        pixels
    }

    /// Writes the image as an 8-bit greyscale PNG: one column per beam (left to right as the
    /// beams go, i.e. from the sonar's right to its left), one row per bin with the far range
    /// at the top; intensities clamped to [0, 1]. Written to a temporary file and renamed, so
    /// a reader never sees half a PNG.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        let (w, h) = (self.beams as u32, self.bins as u32);
        let img = image::GrayImage::from_raw(w, h, self.to_l8())
            .ok_or_else(|| Error::State("sonar image buffer does not match its size".into()))?;
        crate::config::write_atomically(path, |tmp| {
            img.save_with_format(tmp, image::ImageFormat::Png)
                .map_err(|e| std::io::Error::other(e.to_string()))
        })
    }
}

/// Renders sonar images on the CPU.
#[derive(Clone, Debug)]
pub struct CpuSonarImager {
    spec: SonarSpec,
    model: SonarImageModel,
    /// Sensor-frame ray directions, beam by beam, `model.rays_per_beam()` each.
    dirs: Vec<Vec3>,
    /// The same rays in the chunked form the fast casting kernels take.
    table: DirTable,
}

impl CpuSonarImager {
    pub fn new(spec: SonarSpec, model: SonarImageModel) -> Self {
        // The image's own ray grid, laid out by the same rule as the spec's.
        let dirs = SonarSpec {
            rays_vertical: model.rays_vertical,
            rays_horizontal: model.rays_horizontal,
            ..spec
        }
        .ray_directions();
        let table = DirTable::new(&dirs);
        CpuSonarImager {
            spec,
            model,
            dirs,
            table,
        }
    }

    pub fn spec(&self) -> &SonarSpec {
        &self.spec
    }
    pub fn model(&self) -> &SonarImageModel {
        &self.model
    }
    /// Sensor-frame ray directions, beam-major.
    pub fn ray_directions(&self) -> &[Vec3] {
        &self.dirs
    }

    /// Renders the frame seen from `pose`; `pose_id` keys the noise (a pose's frame is the same
    /// whatever batch it is rendered in).
    pub fn render(&self, scene: &RayScene, pose: &SensorPose, pose_id: u32, out: &mut SonarImage) {
        let (beams, bins) = (self.spec.beams, self.spec.bins);
        assert_eq!(out.intensity.len(), beams * bins, "SonarImage size");
        let max = self.spec.max_range_m;
        let per_beam = self.model.rays_per_beam();
        let weight = 1.0 / per_beam as f32;
        let bins_per_m = bins as f32 / max;
        let absorption = -0.2 * std::f32::consts::LN_10 * self.model.absorption_db_per_m;
        let rot = Mat3::from_quat(pose.rotation);
        out.intensity.fill(0.0);

        // 1. Echoes: cast every ray (chunked kernels), then bin each hit's echo. Also track,
        // per beam, the span of bins that received one: speckle only multiplies those.
        let mut span = vec![(usize::MAX, 0usize); beams];
        let intensity = &mut out.intensity;
        // From under a water surface, a ray that returns nothing may have ended on the surface
        // (the ray kernels read it as no return): its echo is the surface's.
        let surface_echoes = scene.water_level_m().is_some()
            && scene.classify(pose.position) != OriginClass::Solid
            && scene.sees_from(pose.position, Domain::Water);
        self.table
            .cast(scene, pose, max, Domain::Water, |chunk, t| {
                for (lane, &t) in t.iter().enumerate() {
                    let ray = chunk * LANES + lane;
                    if ray >= self.dirs.len() {
                        continue;
                    }
                    let (t, d, n, kind) = if surface_echoes && t >= max {
                        let d = rot * self.dirs[ray];
                        let t = scene.surface_crossing(pose.position, d);
                        if !(t < max) {
                            continue;
                        }
                        (t, d, Vec3::NEG_Z, SurfaceKind::WaterSurface)
                    } else {
                        // Written so that a NaN range is skipped too.
                        if t.is_nan() || t >= max || t <= 0.0 {
                            continue;
                        }
                        let d = rot * self.dirs[ray];
                        let (n, kind) = scene.surface_at(pose.position + t * d);
                        (t, d, n, kind)
                    };
                    let echo = self.model.reflectivity(kind)
                        * n.dot(d).abs().min(1.0)
                        * (absorption * t).exp()
                        * weight;
                    let beam = ray / per_beam;
                    let b = ((t * bins_per_m) as usize).min(bins - 1);
                    intensity[beam * bins + b] += echo;
                    let s = &mut span[beam];
                    *s = (s.0.min(b), s.1.max(b));
                }
            });

        // 2. Per bin: gain, speckle, noise floor; 3. the first bin above the threshold.
        let seed = fold_seed(self.model.seed);
        let speckle_pose = hash32(hash32(seed ^ STREAM_SONAR_SPECKLE) ^ pose_id);
        let floor_pose = hash32(hash32(seed ^ STREAM_SONAR_FLOOR) ^ pose_id);
        let bin_m = max / bins as f32;
        for (j, row) in out.intensity.chunks_exact_mut(bins).enumerate() {
            // Bins outside the span hold no echo: gain and speckle leave them at 0.
            let (lo, hi) = span[j];
            if lo <= hi {
                let speckle_beam = hash32(speckle_pose ^ j as u32);
                for (b, v) in row.iter_mut().enumerate().take(hi + 1).skip(lo) {
                    *v *= self.model.gain;
                    // Speckle multiplies: an empty bin stays empty, so skip its draw.
                    if self.model.speckle && *v > 0.0 {
                        *v *= -(1.0 - unit(hash32(speckle_beam ^ b as u32))).ln();
                    }
                }
            }
            if self.model.noise_floor > 0.0 {
                add_noise_floor(row, self.model.noise_floor, hash32(floor_pose ^ j as u32));
            }
            // With the noise floor at or below the threshold only echo bins can pass it.
            let first = if self.model.noise_floor <= self.model.threshold {
                if lo <= hi {
                    row[lo..=hi]
                        .iter()
                        .position(|v| *v > self.model.threshold)
                        .map(|b| b + lo)
                } else {
                    None
                }
            } else {
                row.iter().position(|v| *v > self.model.threshold)
            };
            out.first_return_m[j] = first.map_or(max, |b| (b as f32 + 0.5) * bin_m);
        }
    }
}

/// `row[b] += amplitude * unit(hash32(beam_key ^ b))`: a quarter of a million hashes per frame,
/// so on x86-64 it runs in an AVX2 build of the loop when the CPU has it (the per-lane variable
/// shift of the PCG permutation needs AVX2 to vectorise). Integer hashing and one f32
/// multiply-add per bin, unfused, so every build gives the same bits.
fn add_noise_floor(row: &mut [f32], amplitude: f32, beam_key: u32) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            unsafe { add_noise_floor_avx2(row, amplitude, beam_key) };
            return;
        }
    }
    add_noise_floor_portable(row, amplitude, beam_key);
}

#[inline(always)]
fn add_noise_floor_portable(row: &mut [f32], amplitude: f32, beam_key: u32) {
    for (b, v) in row.iter_mut().enumerate() {
        *v += amplitude * unit(hash32(beam_key ^ b as u32));
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn add_noise_floor_avx2(row: &mut [f32], amplitude: f32, beam_key: u32) {
    add_noise_floor_portable(row, amplitude, beam_key);
}
