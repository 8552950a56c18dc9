//! The CPU sensor back end: precomputed ray tables cast in fixed-size chunks.
//!
//! Each sensor keeps its rays' directions in the sensor frame as structure-of-arrays chunks of
//! 64 rays (padded with copies of the first ray). A scan rotates a chunk into the scene
//! frame on the stack, then runs each primitive over the whole chunk in a branch-free loop that
//! the compiler vectorises; nothing is allocated per scan. A level pose (rotation about Z only)
//! with a planar table (the LiDAR) takes a 2D fast path with no floor or height tests.
//!
//! Each chunk also carries a cone that holds all its directions; an obstacle that no direction
//! in the cone can point at (or that lies beyond every lane's current hit) is skipped for the
//! whole chunk, so a 16 deg LiDAR chunk usually tests one riser or none.

use std::sync::Arc;

use rapier3d::glamx::{Mat3, Vec3};

use super::ray::{Cone, LANES, Lanes, OriginClass, RayScene, cast_ray};
use super::{LidarSpec, SensorPose, SonarSpec};
use crate::scene::Domain;

/// A pose counts as level when the rotated sensor x and y axes rise or fall by at most this
/// (sine of the tilt). At 1e-6 a level ray from inside the tank would meet the floor more than
/// 10^5 m away, and would rise less than 1e-5 m over 10 m: ignoring both is exact in f32 terms.
const LEVEL_TOL: f32 = 1e-6;

/// Ray directions in the sensor frame, in chunks of [`LANES`].
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct DirTable {
    x: Vec<Lanes>,
    y: Vec<Lanes>,
    z: Vec<Lanes>,
    /// Per chunk, a cone (sensor frame) that holds all its directions.
    cones: Vec<Cone>,
    /// Number of real rays (the last chunk is padded).
    len: usize,
    /// Every ray lies in the sensor's xy plane.
    planar: bool,
}

impl DirTable {
    pub(crate) fn new(dirs: &[Vec3]) -> Self {
        let chunks = dirs.len().div_ceil(LANES);
        let pad = dirs.first().copied().unwrap_or(Vec3::X);
        let mut table = DirTable {
            x: vec![[pad.x; LANES]; chunks],
            y: vec![[pad.y; LANES]; chunks],
            z: vec![[pad.z; LANES]; chunks],
            cones: Vec::with_capacity(chunks),
            len: dirs.len(),
            planar: dirs.iter().all(|d| d.z == 0.0),
        };
        for (i, d) in dirs.iter().enumerate() {
            let (c, l) = (i / LANES, i % LANES);
            table.x[c][l] = d.x;
            table.y[c][l] = d.y;
            table.z[c][l] = d.z;
        }
        for c in 0..chunks {
            let lanes: Vec<Vec3> = (0..LANES)
                .map(|l| Vec3::new(table.x[c][l], table.y[c][l], table.z[c][l]))
                .collect();
            table.cones.push(bounding_cone(&lanes));
        }
        table
    }

    /// Casts every ray from `pose` and hands each chunk's ranges (m, at most `max_range_m`) to
    /// `sink(chunk_index, ranges)`; lanes past [`DirTable::len`] are padding. A sensor that
    /// works in `medium` and is outside it ([`RayScene::sees_from`]) reads no return on every
    /// ray.
    pub(crate) fn cast(
        &self,
        scene: &RayScene,
        pose: &SensorPose,
        max_range_m: f32,
        medium: Domain,
        mut sink: impl FnMut(usize, &Lanes),
    ) {
        let o = pose.position;
        // Columns: the sensor's x, y and z axes in the scene frame.
        let m = Mat3::from_quat(pose.rotation);
        let (ax, ay, az) = (m.x_axis, m.y_axis, m.z_axis);
        let class = scene.classify(o);
        let max = if max_range_m > 0.0 { max_range_m } else { 0.0 };
        let level = self.planar && ax.z.abs() <= LEVEL_TOL && ay.z.abs() <= LEVEL_TOL;
        let blind = class != OriginClass::Solid && !scene.sees_from(o, medium);

        let mut dx = [0.0f32; LANES];
        let mut dy = [0.0f32; LANES];
        let mut dz = [0.0f32; LANES];
        let mut t = [0.0f32; LANES];
        for (k, ((vx, vy), vz)) in self.x.iter().zip(&self.y).zip(&self.z).enumerate() {
            match class {
                OriginClass::Solid => t = [0.0; LANES],
                _ if blind => t = [max; LANES],
                OriginClass::Tank if level => {
                    for i in 0..LANES {
                        dx[i] = ax.x * vx[i] + ay.x * vy[i];
                        dy[i] = ax.y * vx[i] + ay.y * vy[i];
                    }
                    let cone = self.world_cone(k, &m);
                    scene.cast_chunk_level(o, &cone, &dx, &dy, max, &mut t);
                }
                _ => {
                    for i in 0..LANES {
                        dx[i] = ax.x * vx[i] + ay.x * vy[i] + az.x * vz[i];
                        dy[i] = ax.y * vx[i] + ay.y * vy[i] + az.y * vz[i];
                        dz[i] = ax.z * vx[i] + ay.z * vy[i] + az.z * vz[i];
                    }
                    if class == OriginClass::Tank {
                        let cone = self.world_cone(k, &m);
                        scene.cast_chunk(o, &cone, &dx, &dy, &dz, max, &mut t);
                    } else {
                        // Above the wall top: rare, so the scalar path handles its extra cases.
                        for i in 0..LANES {
                            t[i] = cast_ray(scene, o, Vec3::new(dx[i], dy[i], dz[i]), max);
                        }
                    }
                }
            }
            sink(k, &t);
        }
    }

    /// Chunk `k`'s cone in the scene frame.
    fn world_cone(&self, k: usize, m: &Mat3) -> Cone {
        let c = self.cones[k];
        Cone {
            axis: *m * c.axis,
            ..c
        }
    }
}

/// A cone around the mean direction that holds every direction given (unit vectors), slightly
/// widened for rounding; [`Cone::ANY`] when wider than a hemisphere.
fn bounding_cone(dirs: &[Vec3]) -> Cone {
    let sum = dirs.iter().fold([0.0f64; 3], |s, d| {
        [s[0] + d.x as f64, s[1] + d.y as f64, s[2] + d.z as f64]
    });
    let n = (sum[0] * sum[0] + sum[1] * sum[1] + sum[2] * sum[2]).sqrt();
    let any = Cone {
        axis: Vec3::X,
        sin_half: Cone::ANY,
    };
    if n.is_nan() || n <= 1e-9 {
        return any;
    }
    let axis = [sum[0] / n, sum[1] / n, sum[2] / n];
    let min_cos = dirs
        .iter()
        .map(|d| {
            let len = (d.length() as f64).max(1e-30);
            (axis[0] * d.x as f64 + axis[1] * d.y as f64 + axis[2] * d.z as f64) / len
        })
        .fold(1.0f64, f64::min);
    // Half-angle plus 1e-6 rad for the rounding of f32 directions.
    let half = min_cos.clamp(-1.0, 1.0).acos() + 1e-6;
    if half >= std::f64::consts::FRAC_PI_2 {
        return any;
    }
    Cone {
        axis: Vec3::new(axis[0] as f32, axis[1] as f32, axis[2] as f32),
        sin_half: half.sin() as f32,
    }
}

/// A planar scanning LiDAR cast on the CPU.
#[derive(Clone, Debug, PartialEq)]
pub struct CpuLidar {
    spec: LidarSpec,
    /// Shared by clones: the many envs of a vector env read one copy, which stays in cache.
    angles_rad: Arc<[f32]>,
    table: Arc<DirTable>,
}

impl CpuLidar {
    /// Precomputes the beams' directions in the sensor frame (in its xy plane).
    pub fn new(spec: LidarSpec) -> Self {
        let angles_rad: Arc<[f32]> = (0..spec.beams).map(|i| spec.beam_angle_rad(i)).collect();
        CpuLidar {
            spec,
            angles_rad,
            table: Arc::new(DirTable::new(&spec.beam_directions())),
        }
    }

    pub fn spec(&self) -> &LidarSpec {
        &self.spec
    }

    /// Each beam's angle from the heading (rad), in beam order.
    pub fn beam_angles_rad(&self) -> &[f32] {
        &self.angles_rad
    }

    /// One scan from `pose`: writes each beam's range (m) into `out`, exactly
    /// `spec.max_range_m` where the beam hits nothing in range (or meets the water surface
    /// first, and on every beam from under water), 0.0 from inside a solid (see [`cast_ray`]).
    ///
    /// # Panics
    /// If `out.len() != spec.beams`.
    pub fn scan(&self, scene: &RayScene, pose: &SensorPose, out: &mut [f32]) {
        assert_eq!(
            out.len(),
            self.spec.beams,
            "CpuLidar::scan: one output per beam"
        );
        self.table
            .cast(scene, pose, self.spec.max_range_m, Domain::Air, |k, t| {
                let start = k * LANES;
                let n = LANES.min(out.len() - start);
                out[start..start + n].copy_from_slice(&t[..n]);
            });
    }
}

/// A multibeam forward-looking sonar's first returns, cast on the CPU.
#[derive(Clone, Debug, PartialEq)]
pub struct CpuSonar {
    spec: SonarSpec,
    /// Shared by clones, as the LiDAR's.
    angles_rad: Arc<[f32]>,
    /// Rays stored beam by beam, `spec.rays_per_beam()` each.
    table: Arc<DirTable>,
}

impl CpuSonar {
    /// Precomputes every beam's rays in the sensor frame: for beam `j`, row `k` and column `m`,
    /// azimuth `beam_angle(j) + ray_azimuth_offset(m)` and elevation `ray_elevation(k)`.
    pub fn new(spec: SonarSpec) -> Self {
        let angles_rad: Arc<[f32]> = (0..spec.beams).map(|j| spec.beam_angle_rad(j)).collect();
        let dirs = spec.ray_directions();
        CpuSonar {
            spec,
            angles_rad,
            table: Arc::new(DirTable::new(&dirs)),
        }
    }

    pub fn spec(&self) -> &SonarSpec {
        &self.spec
    }

    /// Each beam's centre angle from the heading (rad), in beam order.
    pub fn beam_angles_rad(&self) -> &[f32] {
        &self.angles_rad
    }

    /// Each beam's first return from `pose`: the nearest hit (m) over the beam's rays,
    /// exactly `spec.max_range_m` when none of them hits a solid in range (rays that meet the
    /// water surface first return nothing; from above the surface no ray does).
    ///
    /// # Panics
    /// If `out.len() != spec.beams`.
    pub fn first_returns(&self, scene: &RayScene, pose: &SensorPose, out: &mut [f32]) {
        assert_eq!(
            out.len(),
            self.spec.beams,
            "CpuSonar::first_returns: one output per beam"
        );
        let max = self.spec.max_range_m;
        out.fill(if max > 0.0 { max } else { 0.0 });
        let (n_rays, per_beam) = (self.table.len, self.spec.rays_per_beam());
        if n_rays == 0 {
            return;
        }
        self.table.cast(scene, pose, max, Domain::Water, |k, t| {
            // The chunk's rays [start, end) cover beams first..=last, each in part or whole.
            let start = k * LANES;
            let end = n_rays.min(start + LANES);
            let (first, last) = (start / per_beam, (end - 1) / per_beam);
            for (beam, slot) in out.iter_mut().enumerate().take(last + 1).skip(first) {
                let lo = (beam * per_beam).max(start) - start;
                let hi = ((beam + 1) * per_beam).min(end) - start;
                *slot = slot.min(lanes_min(&t[lo..hi]));
            }
        });
    }
}

/// The smallest of a few ranges; eight running minima so that the loop vectorises instead of
/// forming one long dependency chain. NaN lanes are skipped (there are none in practice).
#[inline]
fn lanes_min(t: &[f32]) -> f32 {
    let mut m = [f32::INFINITY; 8];
    let groups = t.chunks_exact(8);
    let rest = groups.remainder();
    for group in groups {
        for (m, &v) in m.iter_mut().zip(group) {
            *m = if v < *m { v } else { *m };
        }
    }
    rest.iter()
        .chain(&m)
        .fold(f32::INFINITY, |a, &v| if v < a { v } else { a })
}
