//! Bulk sensing: N poses in, N scans out, on the CPU (all cores) or a GPU.
//!
//! `auto` picks a hardware GPU when one is present and the CPU otherwise: on a machine without
//! one, software adapters (lavapipe, llvmpipe) run the same shaders 2-5x slower than the CPU
//! path, so they are for testing the shaders, not for speed.

use std::fmt;
use std::str::FromStr;

use super::cpu::{CpuLidar, CpuSonar};
use super::gpu::GpuSensors;
use super::noise::LidarNoise;
use super::sonar_image::{CpuSonarImager, SonarImage, SonarImageModel};
use super::{LidarSpec, PoseMovers, RayScene, SensorPose, SonarSpec};
use crate::error::{Error, Result};
use crate::scene::Scene;

/// Which back end casts the rays.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendChoice {
    Cpu,
    Gpu,
    /// A hardware GPU if present, else the CPU.
    Auto,
}

impl FromStr for BackendChoice {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "cpu" => Ok(BackendChoice::Cpu),
            "gpu" => Ok(BackendChoice::Gpu),
            "auto" => Ok(BackendChoice::Auto),
            _ => Err(Error::Unknown {
                kind: "backend",
                name: s.into(),
                expected: "cpu, gpu, auto".into(),
            }),
        }
    }
}

/// The sensors' configuration, shared by every back end.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorConfig {
    pub lidar: LidarSpec,
    /// None: exact ranges.
    pub lidar_noise: Option<LidarNoise>,
    pub sonar: SonarSpec,
    pub sonar_image: SonarImageModel,
}

impl SensorConfig {
    /// The paper's sensors, LiDAR noise off, sonar image with speckle seeded by `seed`.
    pub fn paper(seed: u64) -> Self {
        SensorConfig {
            lidar: LidarSpec::hokuyo_ust10lx(),
            lidar_noise: None,
            sonar: SonarSpec::paper(),
            sonar_image: SonarImageModel::paper(seed),
        }
    }
}

/// The CPU back end: the reference sensors, with poses spread over all cores.
struct CpuBackend {
    scene: RayScene,
    lidar: CpuLidar,
    sonar: CpuSonar,
    imager: CpuSonarImager,
    threads: usize,
}

enum Backend {
    Cpu(Box<CpuBackend>),
    Gpu(Box<GpuSensors>),
}

/// Sensors for one scene, on one back end.
pub struct BulkSensors {
    backend: Backend,
    config: SensorConfig,
    description: String,
    /// Readback buffers for GPU images, reused across calls.
    gpu_scratch: (Vec<f32>, Vec<f32>),
}

impl BulkSensors {
    pub fn new(scene: &Scene, choice: BackendChoice, config: SensorConfig) -> Result<BulkSensors> {
        let ray_scene = RayScene::from_scene(scene);
        let use_gpu = match choice {
            BackendChoice::Cpu => false,
            BackendChoice::Gpu => true,
            BackendChoice::Auto => super::gpu::hardware_adapter_available(),
        };
        if use_gpu {
            let gpu = GpuSensors::new(&ray_scene, config.lidar, config.sonar, config.sonar_image)?;
            let description = format!("gpu: {}", gpu.adapter_description());
            return Ok(BulkSensors {
                backend: Backend::Gpu(Box::new(gpu)),
                config,
                description,
                gpu_scratch: Default::default(),
            });
        }
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let reason = if choice == BackendChoice::Auto {
            " (auto: no hardware GPU found)"
        } else {
            ""
        };
        Ok(BulkSensors {
            backend: Backend::Cpu(Box::new(CpuBackend {
                lidar: CpuLidar::new(config.lidar),
                sonar: CpuSonar::new(config.sonar),
                imager: CpuSonarImager::new(config.sonar, config.sonar_image),
                scene: ray_scene,
                threads,
            })),
            config,
            description: format!("cpu: {threads} threads{reason}"),
            gpu_scratch: Default::default(),
        })
    }

    /// Which back end and adapter were picked, in words.
    pub fn description(&self) -> &str {
        &self.description
    }

    pub fn is_gpu(&self) -> bool {
        matches!(self.backend, Backend::Gpu(_))
    }

    pub fn config(&self) -> &SensorConfig {
        &self.config
    }

    /// Moving boxes (other vehicles' hulls: centre, rotation, half sizes, m) that the next
    /// casts meet, on either back end alike ([`RayScene::set_movers`]); empty clears them. A
    /// box around a pose's origin does not hide its rays (a vehicle's own hull). At most
    /// [`super::gpu::MAX_MOVERS`].
    pub fn set_movers(
        &mut self,
        boxes: &[(crate::math::Vec3, crate::math::Quat, [f32; 3])],
    ) -> Result<()> {
        if boxes.len() > super::gpu::MAX_MOVERS {
            return Err(Error::State(format!(
                "{} moving boxes, at most {} (a team's vehicles)",
                boxes.len(),
                super::gpu::MAX_MOVERS
            )));
        }
        match &mut self.backend {
            Backend::Gpu(gpu) => gpu.set_movers(boxes),
            Backend::Cpu(cpu) => {
                cpu.scene.set_movers(boxes.iter().copied());
                Ok(())
            }
        }
    }

    /// LiDAR scans of `poses`, pose-major (`poses.len() * beams` ranges, m). `first_pose_id`
    /// keys the noise of the first pose (the next ones count up).
    pub fn lidar_scans(
        &mut self,
        poses: &[SensorPose],
        first_pose_id: u32,
        out: &mut [f32],
    ) -> Result<()> {
        self.lidar_scans_among("lidar_scans", poses, None, first_pose_id, out)
    }

    /// [`BulkSensors::lidar_scans`], pose i meeting the moving boxes `movers.of_pose(i)` and
    /// no others (a batch of teams: each vehicle its teammates' hulls), on either back end
    /// alike.
    pub fn lidar_scans_with_movers(
        &mut self,
        poses: &[SensorPose],
        movers: &PoseMovers,
        first_pose_id: u32,
        out: &mut [f32],
    ) -> Result<()> {
        let what = "lidar_scans_with_movers";
        movers.check_poses(what, poses.len())?;
        self.lidar_scans_among(what, poses, Some(movers), first_pose_id, out)
    }

    fn lidar_scans_among(
        &mut self,
        what: &str,
        poses: &[SensorPose],
        movers: Option<&PoseMovers>,
        first_pose_id: u32,
        out: &mut [f32],
    ) -> Result<()> {
        let beams = self.config.lidar.beams;
        check_len(what, out.len(), poses.len() * beams)?;
        let noise = self.config.lidar_noise;
        match &mut self.backend {
            Backend::Gpu(gpu) => match movers {
                Some(m) => {
                    gpu.lidar_scans_with_movers(poses, m, noise.as_ref(), first_pose_id, out)
                }
                None => gpu.lidar_scans(poses, noise.as_ref(), first_pose_id, out),
            },
            Backend::Cpu(cpu) => {
                let cpu = &**cpu;
                let max = cpu.lidar.spec().max_range_m;
                par_chunks(cpu, movers, poses, out, beams, |scene, i, pose, scan| {
                    cpu.lidar.scan(scene, pose, scan);
                    if let Some(noise) = &noise {
                        let id = first_pose_id.wrapping_add(i as u32);
                        for (b, r) in scan.iter_mut().enumerate() {
                            *r = noise.apply(*r, max, id, b as u32);
                        }
                    }
                });
                Ok(())
            }
        }
    }

    /// [`BulkSensors::sonar_first_returns`], pose i meeting `movers.of_pose(i)` and no others.
    pub fn sonar_first_returns_with_movers(
        &mut self,
        poses: &[SensorPose],
        movers: &PoseMovers,
        out: &mut [f32],
    ) -> Result<()> {
        let what = "sonar_first_returns_with_movers";
        movers.check_poses(what, poses.len())?;
        self.sonar_first_returns_among(what, poses, Some(movers), out)
    }

    /// Sonar first returns (the nearest hit of each beam's rays), pose-major.
    pub fn sonar_first_returns(&mut self, poses: &[SensorPose], out: &mut [f32]) -> Result<()> {
        self.sonar_first_returns_among("sonar_first_returns", poses, None, out)
    }

    fn sonar_first_returns_among(
        &mut self,
        what: &str,
        poses: &[SensorPose],
        movers: Option<&PoseMovers>,
        out: &mut [f32],
    ) -> Result<()> {
        let beams = self.config.sonar.beams;
        check_len(what, out.len(), poses.len() * beams)?;
        match &mut self.backend {
            Backend::Gpu(gpu) => match movers {
                Some(m) => gpu.sonar_first_returns_with_movers(poses, m, out),
                None => gpu.sonar_first_returns(poses, out),
            },
            Backend::Cpu(cpu) => {
                let cpu = &**cpu;
                par_chunks(cpu, movers, poses, out, beams, |scene, _, pose, scan| {
                    cpu.sonar.first_returns(scene, pose, scan);
                });
                Ok(())
            }
        }
    }

    /// Sonar images of `poses` (one [`SonarImage`] each); `first_pose_id` keys the speckle.
    pub fn sonar_images(
        &mut self,
        poses: &[SensorPose],
        first_pose_id: u32,
    ) -> Result<Vec<SonarImage>> {
        let mut images = Vec::new();
        self.sonar_images_into(poses, first_pose_id, &mut images)?;
        Ok(images)
    }

    /// [`BulkSensors::sonar_images`] into reused buffers: `images` is resized to one frame per
    /// pose and overwritten (1 MB each, so reuse spares the allocator and the page faults).
    pub fn sonar_images_into(
        &mut self,
        poses: &[SensorPose],
        first_pose_id: u32,
        images: &mut Vec<SonarImage>,
    ) -> Result<()> {
        let spec = self.config.sonar;
        let (beams, bins) = (spec.beams, spec.bins);
        images.truncate(poses.len());
        while images.len() < poses.len() {
            images.push(SonarImage::new(&spec));
        }
        match &mut self.backend {
            Backend::Gpu(gpu) => {
                let (intensity, first) = &mut self.gpu_scratch;
                intensity.resize(poses.len() * beams * bins, 0.0);
                first.resize(poses.len() * beams, 0.0);
                gpu.sonar_images(poses, first_pose_id, intensity, first)?;
                for (k, img) in images.iter_mut().enumerate() {
                    img.intensity
                        .copy_from_slice(&intensity[k * beams * bins..(k + 1) * beams * bins]);
                    img.first_return_m
                        .copy_from_slice(&first[k * beams..(k + 1) * beams]);
                }
            }
            Backend::Cpu(cpu) => {
                let cpu = &**cpu;
                let threads = cpu.threads.clamp(1, poses.len().max(1));
                let per_thread = poses.len().div_ceil(threads).max(1);
                if threads == 1 {
                    for (i, (pose, img)) in poses.iter().zip(images.iter_mut()).enumerate() {
                        cpu.imager.render(
                            &cpu.scene,
                            pose,
                            first_pose_id.wrapping_add(i as u32),
                            img,
                        );
                    }
                    return Ok(());
                }
                std::thread::scope(|s| {
                    for (c, (ps, imgs)) in poses
                        .chunks(per_thread)
                        .zip(images.chunks_mut(per_thread))
                        .enumerate()
                    {
                        s.spawn(move || {
                            for (i, (pose, img)) in ps.iter().zip(imgs.iter_mut()).enumerate() {
                                let id = first_pose_id.wrapping_add((c * per_thread + i) as u32);
                                cpu.imager.render(&cpu.scene, pose, id, img);
                            }
                        });
                    }
                });
            }
        }
        Ok(())
    }
}

impl fmt::Debug for BulkSensors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("BulkSensors")
            .field("backend", &self.description)
            .finish()
    }
}

fn check_len(what: &str, got: usize, want: usize) -> Result<()> {
    if got != want {
        return Err(Error::State(format!(
            "{what}: the output holds {got} values but the poses need {want}"
        )));
    }
    Ok(())
}

/// Runs `f(scene, pose_index, pose, output_row)` over the poses on up to `cpu.threads`
/// threads. With `movers`, each thread casts in its own copy of the scene (a few primitives),
/// given pose i's moving boxes before pose i; without, every pose meets the scene as it is.
fn par_chunks(
    cpu: &CpuBackend,
    movers: Option<&PoseMovers>,
    poses: &[SensorPose],
    out: &mut [f32],
    per_pose: usize,
    f: impl Fn(&RayScene, usize, &SensorPose, &mut [f32]) + Sync,
) {
    // Small batches are not worth a thread.
    let threads = cpu.threads.clamp(1, poses.len().div_ceil(16).max(1));
    let per_thread = poses.len().div_ceil(threads).max(1);
    let f = &f;
    let run = move |first: usize, ps: &[SensorPose], rows: &mut [f32]| {
        let mut own = movers.map(|_| cpu.scene.clone());
        for (j, (pose, row)) in ps.iter().zip(rows.chunks_mut(per_pose)).enumerate() {
            let i = first + j;
            let scene = match (&mut own, movers) {
                (Some(scene), Some(m)) => {
                    scene.set_movers(m.of_pose(i).iter().copied());
                    &*scene
                }
                _ => &cpu.scene,
            };
            f(scene, i, pose, row);
        }
    };
    if threads == 1 {
        run(0, poses, out);
        return;
    }
    let run = &run;
    std::thread::scope(|s| {
        for (c, (ps, rows)) in poses
            .chunks(per_thread)
            .zip(out.chunks_mut(per_thread * per_pose))
            .enumerate()
        {
            s.spawn(move || run(c * per_thread, ps, rows));
        }
    });
}

/// Which sensor [`sense_poses`] casts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SensorKind {
    Lidar,
    Sonar,
}

impl FromStr for SensorKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "lidar" => Ok(SensorKind::Lidar),
            "sonar" => Ok(SensorKind::Sonar),
            _ => Err(Error::Unknown {
                kind: "sensor",
                name: s.into(),
                expected: "lidar, sonar".into(),
            }),
        }
    }
}

/// The settings of a bulk sensing job (`huauv sense`, `huauv.sense` in Python).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SenseOptions {
    pub backend: BackendChoice,
    /// LiDAR: the UST-10LX range noise and dropouts.
    pub lidar_noise: bool,
    /// Sonar images: no speckle and no noise floor.
    pub sonar_noiseless: bool,
    /// Seed of the sensor noise.
    pub seed: u64,
}

impl Default for SenseOptions {
    fn default() -> Self {
        SenseOptions {
            backend: BackendChoice::Auto,
            lidar_noise: false,
            sonar_noiseless: false,
            seed: 0,
        }
    }
}

/// Ranges of a bulk sensing job.
#[derive(Clone, Debug, PartialEq)]
pub struct SensedRanges {
    pub beams: usize,
    /// Pose-major ranges (m): `poses * beams`.
    pub ranges_m: Vec<f32>,
    /// The back end that ran, in words.
    pub backend: String,
}

/// Senses every pose in batches: LiDAR scans, or sonar images whose first returns are the
/// ranges. `on_image(pose_index, image)` sees every sonar image (to write or copy it; None
/// skips nothing, the images are made either way since the ranges come from them), and
/// `on_progress(poses_done)` runs after each batch. The CLI's `huauv sense` and Python's
/// `huauv.sense` / `huauv.sonar_images` both come here, so they give the same numbers.
pub fn sense_poses(
    scene: &Scene,
    kind: SensorKind,
    poses: &[SensorPose],
    options: &SenseOptions,
    mut on_image: Option<&mut dyn FnMut(usize, &SonarImage) -> Result<()>>,
    on_progress: &mut dyn FnMut(usize),
) -> Result<SensedRanges> {
    let mut config = SensorConfig::paper(options.seed);
    if options.lidar_noise {
        config.lidar_noise = Some(LidarNoise::ust10lx(options.seed));
    }
    if options.sonar_noiseless {
        config.sonar_image = config.sonar_image.noiseless();
    }
    let mut sensors = BulkSensors::new(scene, options.backend, config)?;
    let (beams, batch) = match kind {
        SensorKind::Lidar => (config.lidar.beams, 1024),
        SensorKind::Sonar => (config.sonar.beams, 64),
    };
    let mut ranges_m = vec![0.0f32; poses.len() * beams];
    let mut images = Vec::new();
    for (k, chunk) in poses.chunks(batch).enumerate() {
        let first = k * batch;
        let out = &mut ranges_m[first * beams..(first + chunk.len()) * beams];
        match kind {
            SensorKind::Lidar => sensors.lidar_scans(chunk, first as u32, out)?,
            SensorKind::Sonar => {
                sensors.sonar_images_into(chunk, first as u32, &mut images)?;
                for (i, img) in images.iter().enumerate() {
                    out[i * beams..(i + 1) * beams].copy_from_slice(&img.first_return_m);
                    if let Some(f) = on_image.as_mut() {
                        f(first + i, img)?;
                    }
                }
            }
        }
        on_progress(first + chunk.len());
    }
    Ok(SensedRanges {
        beams,
        ranges_m,
        backend: sensors.description().to_string(),
    })
}
