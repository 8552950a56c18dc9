//! The GPU back end of the range sensors: wgpu compute shaders that cast the same analytic rays
//! as the CPU reference ([`super::CpuLidar`], [`super::CpuSonar`], [`super::CpuSonarImager`]).
//!
//! # Layout
//!
//! * `shaders/common.wgsl`: the bindings, the scene primitives and ray tests (a line-by-line
//!   mirror of `ray.rs`), `surface_at`, and the hash noise of `noise.rs`. WGSL has no include,
//!   so each module is compiled from `common.wgsl` followed by one sensor file.
//! * `shaders/lidar.wgsl`: one invocation per (beam, pose), optional [`LidarNoise`].
//! * `shaders/sonar.wgsl`: first returns (min over the beam's ray grid) and the intensity image
//!   (each invocation owns its beam's row of bins).
//!
//! Dispatches are 2D: x = beams in workgroups of 64, y = poses. A batch is cut into chunks so
//! that y stays within the adapter's workgroup-count limit and no storage binding exceeds
//! `max_storage_buffer_binding_size` (sonar images: at most 64 poses, 1 MB each for the paper's
//! 256 x 1000 image). Chunks run one after the other through the same buffers.
//!
//! # Resources
//!
//! Everything that depends only on the scene and the sensor settings (the primitives, the
//! sensor-frame ray tables, the shader modules, pipelines and the bind group layout) is built
//! once in [`GpuSensors::new`]. Each kernel's pose, output and readback buffers are grow-only:
//! they are allocated the first time a batch needs them (rounded up to a power of two poses,
//! at most one chunk), together with the kernel's bind group, and reused by every later call
//! that fits; a call in steady state allocates no GPU memory.
//!
//! # Numerics
//!
//! The shaders compute in f32 with the CPU's formulas and order of operations, but GPU
//! arithmetic may fuse multiply-adds and its `exp`, `log`, `cos` and division are not
//! correctly rounded; ranges agree with the CPU to a few 1e-6 m (about 1e-5 m on rays that
//! graze a cylinder), not bit for bit; `tests/gpu.rs` holds the tolerances. Noise draws are
//! integer hashes and agree exactly. Each pose's origin class (in the tank, above the wall
//! top, inside a solid) is computed on the host with the CPU's own `RayScene::classify`.
//!
//! # Cost on a software adapter
//!
//! On lavapipe (2 cores) the LiDAR casts ~20-27 Mrays/s in large batches (~0.2 ms per call
//! for one pose) and a paper sonar image takes ~2-3 ms: several times slower than the CPU back
//! end, whose chunked kernels cull obstacles per chunk. Software adapters are for testing; the
//! `auto` back end picks the GPU only when [`hardware_adapter_available`].

use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use rapier3d::glamx::{Mat3, Vec3};
use wgpu::util::DeviceExt;

use super::noise::{LidarNoise, fold_seed};
use super::ray::{OriginClass, RayScene};
use super::sonar_image::{CpuSonarImager, SonarImageModel};
use super::{Hull, LidarSpec, PoseMovers, SensorPose, SonarSpec};
use crate::error::{Error, Result};

/// The wgpu back-end set [`GpuSensors::new_with_backends`] takes.
pub use wgpu::Backends;

const COMMON_WGSL: &str = include_str!("../../shaders/common.wgsl");
const LIDAR_WGSL: &str = include_str!("../../shaders/lidar.wgsl");
const SONAR_WGSL: &str = include_str!("../../shaders/sonar.wgsl");

/// Invocations per workgroup along x (beams); must match `@workgroup_size` in the shaders.
const WORKGROUP: u32 = 64;
/// Largest chunk of poses for the LiDAR and the sonar's first returns (4.3 MB of LiDAR ranges).
const MAX_CHUNK_RANGES: usize = 8192;
/// Largest chunk of poses for sonar images (64 MB for the paper's image).
const MAX_CHUNK_IMAGES: usize = 64;
/// How long one chunk may take before the call gives up.
const CHUNK_TIMEOUT: Duration = Duration::from_secs(600);

/// Params.flags bits (common.wgsl).
const FLAG_LIDAR_NOISE: u32 = 1;
const FLAG_SPECKLE: u32 = 2;
const FLAG_SURFACE: u32 = 4;

/// One chunk's settings: the twin of `struct Params` in `common.wgsl` (32 words).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    half_x: f32,
    half_y: f32,
    wall_top: f32,
    max_range: f32,
    n_cyl: u32,
    n_box: u32,
    n_beams: u32,
    n_poses: u32,
    rays_per_beam: u32,
    first_pose_id: u32,
    seed: u32,
    flags: u32,
    range_std: f32,
    dropout_p: f32,
    bins: u32,
    bins_per_m: f32,
    bin_m: f32,
    gain: f32,
    absorption: f32,
    weight: f32,
    refl_wall: f32,
    refl_floor: f32,
    refl_obstacle: f32,
    noise_floor: f32,
    threshold: f32,
    first_return_base: u32,
    surface_z: f32,
    refl_surface: f32,
    _pad: [u32; 4],
}

/// The most moving boxes [`GpuSensors::set_movers`] takes for every pose (a team's other
/// vehicles); per-pose sets ([`PoseMovers`]) have no such bound.
pub const MAX_MOVERS: usize = crate::scene::MAX_VEHICLES as usize;
/// Moving boxes are numbered in f32 pose words, exact below 2^24.
const MOVERS_LIMIT: usize = 1 << 24;

const PARAMS_SIZE: u64 = std::mem::size_of::<Params>() as u64;
/// One pose on the GPU: position and origin class, then the rotation's three columns (vec4
/// each).
type PoseGpu = [f32; 16];
const POSE_SIZE: u64 = std::mem::size_of::<PoseGpu>() as u64;

/// Pose `p` on the GPU, meeting the moving boxes `movers` (first, count).
fn pose_gpu(scene: &RayScene, p: &SensorPose, movers: (u32, u32)) -> PoseGpu {
    // CLASS_* in common.wgsl: the CPU's own classification, so both back ends agree on which
    // origins are inside a solid (and read 0) or above the wall top.
    let class = match scene.classify(p.position) {
        OriginClass::Tank => 0.0,
        OriginClass::Above => 1.0,
        OriginClass::Solid => 2.0,
    };
    let m = Mat3::from_quat(p.rotation);
    let (o, x, y, z) = (p.position, m.x_axis, m.y_axis, m.z_axis);
    let (first, count) = (movers.0 as f32, movers.1 as f32);
    [
        o.x, o.y, o.z, class, x.x, x.y, x.z, first, y.x, y.y, y.z, count, z.x, z.y, z.z, 0.0,
    ]
}

/// The scene buffer: the fixed primitives, then room for `mover_room` moving boxes (four vec4
/// each).
fn prims_buffer(device: &wgpu::Device, fixed: &[[f32; 4]], mover_room: usize) -> wgpu::Buffer {
    let mut words = fixed.to_vec();
    words.resize(fixed.len() + 4 * mover_room, [0.0; 4]);
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("huauv scene primitives"),
        contents: bytemuck::cast_slice(&words),
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
    })
}

/// Which kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Which {
    Lidar,
    SonarFirst,
    SonarImage,
}

/// The buffers of one kernel that grow with the batch, and the bind group over them.
struct Io {
    /// Poses these buffers hold.
    capacity: usize,
    poses: wgpu::Buffer,
    out: wgpu::Buffer,
    readback: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
}

/// One compute kernel: its pipeline, ray table, parameters and grow-only buffers.
struct Kernel {
    label: &'static str,
    pipeline: wgpu::ComputePipeline,
    dirs: wgpu::Buffer,
    params: wgpu::Buffer,
    io: Option<Io>,
    /// f32 words each pose writes to `out`.
    out_per_pose: usize,
    /// Most poses in one chunk.
    max_chunk: usize,
    /// Workgroups along x.
    groups_x: u32,
}

/// What the device's callbacks report.
#[derive(Default)]
pub(crate) struct DeviceFaults {
    /// The first uncaptured error (validation, out of memory, internal).
    pub(crate) error: Option<String>,
    /// Set when the device is lost.
    pub(crate) lost: Option<String>,
}

/// The error the device reported through its callbacks (loss first), naming the device and
/// `when` it was noticed.
pub(crate) fn check_faults(
    faults: &Mutex<DeviceFaults>,
    info: &wgpu::AdapterInfo,
    when: &str,
) -> Result<()> {
    let f = faults.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(lost) = &f.lost {
        return Err(gpu_err(format!(
            "device {} lost ({when}): {lost}",
            describe(info)
        )));
    }
    if let Some(e) = &f.error {
        return Err(gpu_err(format!(
            "device {} reported an error ({when}): {e}",
            describe(info)
        )));
    }
    Ok(())
}

/// Opens a device on `adapter` with the default limits (no better than the adapter's) and
/// routes its uncaptured errors and loss into [`DeviceFaults`], so that they come back as
/// errors instead of panics. Shared by the sensors and the renderer.
pub(crate) fn open_device(
    adapter: &wgpu::Adapter,
    label: &str,
) -> Result<(wgpu::Device, wgpu::Queue, Arc<Mutex<DeviceFaults>>)> {
    let info = adapter.get_info();
    let limits = wgpu::Limits::default().or_worse_values_from(&adapter.limits());
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some(label),
        required_features: wgpu::Features::empty(),
        required_limits: limits,
        ..Default::default()
    }))
    .map_err(|e| gpu_err(format!("request_device on {}: {e}", describe(&info))))?;
    let faults = Arc::new(Mutex::new(DeviceFaults::default()));
    {
        let faults = faults.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            let mut f = faults.lock().unwrap_or_else(|p| p.into_inner());
            if f.error.is_none() {
                f.error = Some(e.to_string());
            }
        }));
    }
    {
        let faults = faults.clone();
        device.set_device_lost_callback(move |reason, message| {
            let mut f = faults.lock().unwrap_or_else(|p| p.into_inner());
            f.lost = Some(format!("{reason:?}: {message}"));
        });
    }
    Ok((device, queue, faults))
}

/// The range sensors on a GPU, for one scene and one set of sensor settings.
///
/// Build once ([`GpuSensors::new`]) and call the batch methods as often as needed; see the
/// module documentation for what is allocated when.
pub struct GpuSensors {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    faults: Arc<Mutex<DeviceFaults>>,
    /// The scene, for classifying each pose's origin on the host.
    scene: RayScene,
    /// Set when a call failed in a way that leaves the device or a buffer unusable.
    broken: Option<String>,
    layout: wgpu::BindGroupLayout,
    prims: wgpu::Buffer,
    lidar_spec: LidarSpec,
    sonar_spec: SonarSpec,
    image_model: SonarImageModel,
    /// The scene part of every chunk's parameters.
    base: Params,
    /// The fixed primitives (cylinders, boxes), kept to rebuild `prims` when the moving
    /// boxes' room grows.
    fixed_prims: Vec<[f32; 4]>,
    /// Room for moving boxes in `prims`, after the fixed primitives (in boxes).
    mover_room: usize,
    /// The moving boxes every pose meets ([`GpuSensors::set_movers`]).
    shared_movers: Vec<Hull>,
    /// Whether `prims` holds `shared_movers` now (a call with per-pose boxes overwrites them).
    shared_uploaded: bool,
    lidar: Kernel,
    sonar_first: Kernel,
    sonar_image: Kernel,
    /// Host-side pose staging, reused.
    staging: Vec<PoseGpu>,
    /// Readback status: 0 pending, 1 mapped, 2 failed.
    map_state: Arc<AtomicU8>,
}

fn gpu_err(what: impl Into<String>) -> Error {
    Error::Gpu(what.into())
}

/// Preference of an adapter: lower is better (hardware first, Vulkan before GL).
pub(crate) fn adapter_rank(info: &wgpu::AdapterInfo) -> (u8, u8) {
    let kind = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    };
    let backend = if info.backend == wgpu::Backend::Vulkan {
        0
    } else {
        1
    };
    (kind, backend)
}

pub(crate) fn describe(info: &wgpu::AdapterInfo) -> String {
    let mut s = format!(
        "{} ({}, {:?}",
        info.name,
        info.backend.to_str(),
        info.device_type
    );
    if !info.driver.is_empty() {
        s.push_str(", ");
        s.push_str(&info.driver);
        if !info.driver_info.is_empty() {
            s.push(' ');
            s.push_str(&info.driver_info);
        }
    }
    s.push(')');
    s
}

pub(crate) fn new_instance(backends: wgpu::Backends) -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = backends;
    wgpu::Instance::new(desc)
}

/// The adapters of `backends` that can run compute shaders, best first.
fn compute_adapters(instance: &wgpu::Instance, backends: wgpu::Backends) -> Vec<wgpu::Adapter> {
    let mut adapters: Vec<wgpu::Adapter> =
        pollster::block_on(instance.enumerate_adapters(backends))
            .into_iter()
            .filter(|a| {
                a.get_downlevel_capabilities()
                    .flags
                    .contains(wgpu::DownlevelFlags::COMPUTE_SHADERS)
            })
            .collect();
    adapters.sort_by_key(|a| adapter_rank(&a.get_info()));
    adapters
}

/// Whether a hardware (non-CPU) adapter that runs compute shaders is present, on Vulkan or GL.
/// Probed once per process (enumerating adapters takes tens of milliseconds), then cached.
pub fn hardware_adapter_available() -> bool {
    static HARDWARE: OnceLock<bool> = OnceLock::new();
    *HARDWARE.get_or_init(|| {
        let hardware = |adapters: &[wgpu::Adapter]| {
            adapters
                .iter()
                .any(|a| a.get_info().device_type != wgpu::DeviceType::Cpu)
        };
        // Vulkan first: where it lists any adapter it also lists the hardware ones. GL is
        // asked only when Vulkan has none, since probing EGL prints noise on headless hosts.
        let vulkan = compute_adapters(
            &new_instance(wgpu::Backends::VULKAN),
            wgpu::Backends::VULKAN,
        );
        if !vulkan.is_empty() {
            return hardware(&vulkan);
        }
        hardware(&compute_adapters(
            &new_instance(wgpu::Backends::GL),
            wgpu::Backends::GL,
        ))
    })
}

/// Every adapter on Vulkan or GL that runs compute shaders, best first, described as
/// [`GpuSensors::adapter_description`] does. For diagnostics.
pub fn available_adapters() -> Vec<String> {
    let backends = wgpu::Backends::VULKAN | wgpu::Backends::GL;
    compute_adapters(&new_instance(backends), backends)
        .iter()
        .map(|a| describe(&a.get_info()))
        .collect()
}

/// Sensor-frame directions as vec4s (w = 0), at least one (a binding cannot be empty).
fn dirs_bytes(dirs: &[Vec3]) -> Vec<[f32; 4]> {
    let mut v: Vec<[f32; 4]> = dirs.iter().map(|d| [d.x, d.y, d.z, 0.0]).collect();
    if v.is_empty() {
        v.push([1.0, 0.0, 0.0, 0.0]);
    }
    v
}

fn to_u32(n: usize, what: &str) -> Result<u32> {
    u32::try_from(n).map_err(|_| gpu_err(format!("{what} ({n}) does not fit in 32 bits")))
}

impl GpuSensors {
    /// Builds the GPU sensors for `scene` on the best adapter found (hardware before software,
    /// Vulkan before GL; lavapipe and llvmpipe count).
    pub fn new(
        scene: &RayScene,
        lidar: LidarSpec,
        sonar: SonarSpec,
        image: SonarImageModel,
    ) -> Result<GpuSensors> {
        Self::new_with_backends(
            scene,
            lidar,
            sonar,
            image,
            wgpu::Backends::VULKAN | wgpu::Backends::GL,
        )
    }

    /// [`GpuSensors::new`] restricted to the given wgpu back ends (for example only GL).
    pub fn new_with_backends(
        scene: &RayScene,
        lidar: LidarSpec,
        sonar: SonarSpec,
        image: SonarImageModel,
        backends: wgpu::Backends,
    ) -> Result<GpuSensors> {
        let instance = new_instance(backends);
        let adapters = compute_adapters(&instance, backends);
        let Some(adapter) = adapters.into_iter().next() else {
            return Err(gpu_err(format!(
                "no adapter with compute shaders found on {backends:?} \
                 (for software Vulkan install lavapipe: Debian package mesa-vulkan-drivers)"
            )));
        };
        let info = adapter.get_info();
        let (device, queue, faults) = open_device(&adapter, "huauv sensors")?;

        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let built = Self::build(device, queue, info, faults, scene, lidar, sonar, image)?;
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(gpu_err(format!(
                "building the sensor pipelines on {}: {e}",
                describe(&built.info)
            )));
        }
        built.check_faults("building the sensor pipelines")?;
        Ok(built)
    }

    #[allow(clippy::too_many_arguments)]
    fn build(
        device: wgpu::Device,
        queue: wgpu::Queue,
        info: wgpu::AdapterInfo,
        faults: Arc<Mutex<DeviceFaults>>,
        scene: &RayScene,
        lidar_spec: LidarSpec,
        sonar_spec: SonarSpec,
        image_model: SonarImageModel,
    ) -> Result<GpuSensors> {
        let limits = device.limits();

        // The scene: cylinders, then boxes (two vec4 each).
        let mut prims: Vec<[f32; 4]> = scene.cylinder_params().collect();
        let n_cyl = prims.len();
        for [cx, cy, hx, hy, c, s, top] in scene.box_params() {
            prims.push([cx, cy, hx, hy]);
            prims.push([c, s, top, hx.hypot(hy)]);
        }
        let fixed_prims = prims;
        let mover_room = MAX_MOVERS;
        let prims = prims_buffer(&device, &fixed_prims, mover_room);

        let max = sonar_spec.max_range_m;
        let surface_flag = if scene.water_level_m().is_some() {
            FLAG_SURFACE
        } else {
            0
        };
        let base = Params {
            half_x: scene.half_x_m(),
            half_y: scene.half_y_m(),
            wall_top: scene.wall_top_m(),
            n_cyl: to_u32(n_cyl, "cylinders")?,
            n_box: to_u32(scene.box_count(), "boxes")?,
            seed: fold_seed(image_model.seed),
            bins: to_u32(sonar_spec.bins, "sonar bins")?,
            // As CpuSonarImager::render computes them.
            bins_per_m: sonar_spec.bins as f32 / max,
            bin_m: max / sonar_spec.bins as f32,
            gain: image_model.gain,
            absorption: -0.2 * std::f32::consts::LN_10 * image_model.absorption_db_per_m,
            weight: 1.0 / image_model.rays_per_beam() as f32,
            refl_wall: image_model.reflectivity_wall,
            refl_floor: image_model.reflectivity_floor,
            refl_obstacle: image_model.reflectivity_obstacle,
            noise_floor: image_model.noise_floor,
            threshold: image_model.threshold,
            refl_surface: image_model.reflectivity_surface,
            surface_z: scene.water_level_m().unwrap_or(0.0),
            flags: surface_flag | if image_model.speckle { FLAG_SPECKLE } else { 0 },
            ..Params::default()
        };

        let storage = |binding: u32, read_only: bool| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("huauv sensors"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: wgpu::BufferSize::new(PARAMS_SIZE),
                    },
                    count: None,
                },
                storage(1, true),
                storage(2, true),
                storage(3, true),
                storage(4, false),
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("huauv sensors"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let module = |label: &str, sensor: &str| {
            let source = format!("{COMMON_WGSL}\n{sensor}");
            device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(label),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            })
        };
        let lidar_module = module("huauv lidar.wgsl", LIDAR_WGSL);
        let sonar_module = module("huauv sonar.wgsl", SONAR_WGSL);

        let kernel = |label: &'static str,
                      module: &wgpu::ShaderModule,
                      entry: &str,
                      dirs: &[Vec3],
                      beams: usize,
                      out_per_pose: usize,
                      cap: usize|
         -> Result<Kernel> {
            let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(label),
                layout: Some(&pipeline_layout),
                module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            });
            let dirs = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytemuck::cast_slice(&dirs_bytes(dirs)),
                usage: wgpu::BufferUsages::STORAGE,
            });
            let params = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: PARAMS_SIZE,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            let groups_x = to_u32(beams.div_ceil(WORKGROUP as usize), "workgroups")?;
            if groups_x > limits.max_compute_workgroups_per_dimension {
                return Err(gpu_err(format!(
                    "{label}: {beams} beams need {groups_x} workgroups, more than the adapter's \
                     {} per dimension",
                    limits.max_compute_workgroups_per_dimension
                )));
            }
            let bytes = (out_per_pose.max(1) * 4) as u64;
            let binding = limits
                .max_storage_buffer_binding_size
                .min(limits.max_buffer_size);
            let fit = (binding / bytes).min(binding / POSE_SIZE) as usize;
            if fit == 0 {
                return Err(gpu_err(format!(
                    "{label}: one pose's output ({bytes} bytes) exceeds the adapter's storage \
                     binding limit ({binding} bytes)"
                )));
            }
            let max_chunk = fit
                .min(cap)
                .min(limits.max_compute_workgroups_per_dimension as usize);
            Ok(Kernel {
                label,
                pipeline,
                dirs,
                params,
                io: None,
                out_per_pose,
                max_chunk,
                groups_x,
            })
        };

        let image_dirs = CpuSonarImager::new(sonar_spec, image_model)
            .ray_directions()
            .to_vec();
        let lidar = kernel(
            "huauv lidar",
            &lidar_module,
            "lidar_main",
            &lidar_spec.beam_directions(),
            lidar_spec.beams,
            lidar_spec.beams,
            MAX_CHUNK_RANGES,
        )?;
        let sonar_first = kernel(
            "huauv sonar first returns",
            &sonar_module,
            "sonar_first_main",
            &sonar_spec.ray_directions(),
            sonar_spec.beams,
            sonar_spec.beams,
            MAX_CHUNK_RANGES,
        )?;
        let sonar_image = kernel(
            "huauv sonar image",
            &sonar_module,
            "sonar_image_main",
            &image_dirs,
            sonar_spec.beams,
            sonar_spec.beams * sonar_spec.bins + sonar_spec.beams,
            MAX_CHUNK_IMAGES,
        )?;

        Ok(GpuSensors {
            device,
            queue,
            info,
            faults,
            scene: scene.clone(),
            broken: None,
            layout,
            prims,
            lidar_spec,
            sonar_spec,
            image_model,
            base,
            fixed_prims,
            mover_room,
            shared_movers: Vec::new(),
            shared_uploaded: true,
            lidar,
            sonar_first,
            sonar_image,
            staging: Vec::new(),
            map_state: Arc::new(AtomicU8::new(0)),
        })
    }

    /// The moving boxes every pose of the next calls meets (centre, rotation, half sizes, m),
    /// as [`RayScene::set_movers`] has them on the CPU; the `*_with_movers` calls give each
    /// pose its own instead. More than [`MAX_MOVERS`] is an error.
    pub fn set_movers(&mut self, boxes: &[Hull]) -> Result<()> {
        if boxes.len() > MAX_MOVERS {
            return Err(Error::State(format!(
                "{} moving boxes, the GPU kernels take at most {MAX_MOVERS}",
                boxes.len()
            )));
        }
        self.shared_movers.clear();
        self.shared_movers.extend_from_slice(boxes);
        self.shared_uploaded = false;
        self.scene.set_movers(boxes.iter().copied());
        Ok(())
    }

    /// Puts the moving boxes of the next call in `prims`: `per_pose`'s, or else the shared
    /// ones (written again only after a per-pose call overwrote them).
    fn load_movers(&mut self, per_pose: Option<&PoseMovers>) -> Result<()> {
        match per_pose {
            Some(m) => {
                self.ensure_mover_room(m.boxes().len())?;
                self.write_movers(m.boxes());
                self.shared_uploaded = false;
            }
            None if !self.shared_uploaded => {
                let shared = std::mem::take(&mut self.shared_movers);
                self.write_movers(&shared);
                self.shared_movers = shared;
                self.shared_uploaded = true;
            }
            None => {}
        }
        Ok(())
    }

    /// Writes `boxes` after the fixed primitives: each as its centre and half size x, then the
    /// scene-to-box rotation's three columns (with the half sizes y and z), so that the
    /// kernel's slab test is the CPU's, bit for bit.
    fn write_movers(&self, boxes: &[Hull]) {
        if boxes.is_empty() {
            return;
        }
        let mut words: Vec<[f32; 4]> = Vec::with_capacity(4 * boxes.len());
        for (center, rotation, half) in boxes {
            let m = Mat3::from_quat(rotation.inverse());
            words.push([center.x, center.y, center.z, half[0]]);
            words.push([m.x_axis.x, m.x_axis.y, m.x_axis.z, half[1]]);
            words.push([m.y_axis.x, m.y_axis.y, m.y_axis.z, half[2]]);
            words.push([m.z_axis.x, m.z_axis.y, m.z_axis.z, 0.0]);
        }
        self.queue.write_buffer(
            &self.prims,
            (self.fixed_prims.len() * 16) as u64,
            bytemuck::cast_slice(&words),
        );
    }

    /// Makes `prims` hold at least `boxes` moving boxes (grow-only; every kernel's bind group
    /// is then rebuilt on its next call).
    fn ensure_mover_room(&mut self, boxes: usize) -> Result<()> {
        if boxes <= self.mover_room {
            return Ok(());
        }
        if boxes >= MOVERS_LIMIT {
            return Err(Error::State(format!(
                "{boxes} moving boxes in one call, the GPU kernels take fewer than {MOVERS_LIMIT}"
            )));
        }
        let room = boxes.next_power_of_two();
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let prims = prims_buffer(&self.device, &self.fixed_prims, room);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(gpu_err(format!(
                "allocating room for {room} moving boxes: {e}"
            )));
        }
        self.prims = prims;
        self.mover_room = room;
        self.shared_uploaded = false;
        for k in [
            &mut self.lidar,
            &mut self.sonar_first,
            &mut self.sonar_image,
        ] {
            k.io = None;
        }
        Ok(())
    }

    /// The adapter in use: name, back end, device type and driver.
    pub fn adapter_description(&self) -> String {
        describe(&self.info)
    }

    /// Whether the adapter is a software rasteriser on the CPU (lavapipe, llvmpipe).
    pub fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    pub fn lidar_spec(&self) -> &LidarSpec {
        &self.lidar_spec
    }

    pub fn sonar_spec(&self) -> &SonarSpec {
        &self.sonar_spec
    }

    pub fn image_model(&self) -> &SonarImageModel {
        &self.image_model
    }

    /// One LiDAR scan per pose into `out` (`poses.len() * beams`, pose-major), as
    /// [`super::CpuLidar::scan`] casts it; with `noise`, each range then goes through
    /// [`LidarNoise::apply`] keyed by pose id `first_pose_id + i` (wrapping) and the beam index.
    pub fn lidar_scans(
        &mut self,
        poses: &[SensorPose],
        noise: Option<&LidarNoise>,
        first_pose_id: u32,
        out: &mut [f32],
    ) -> Result<()> {
        self.lidar_scans_among(poses, None, noise, first_pose_id, out)
    }

    /// [`GpuSensors::lidar_scans`], pose i meeting `movers.of_pose(i)` (and no shared box).
    pub fn lidar_scans_with_movers(
        &mut self,
        poses: &[SensorPose],
        movers: &PoseMovers,
        noise: Option<&LidarNoise>,
        first_pose_id: u32,
        out: &mut [f32],
    ) -> Result<()> {
        movers.check_poses("lidar_scans_with_movers", poses.len())?;
        self.lidar_scans_among(poses, Some(movers), noise, first_pose_id, out)
    }

    fn lidar_scans_among(
        &mut self,
        poses: &[SensorPose],
        movers: Option<&PoseMovers>,
        noise: Option<&LidarNoise>,
        first_pose_id: u32,
        out: &mut [f32],
    ) -> Result<()> {
        let beams = self.lidar_spec.beams;
        check_len("lidar_scans", "out", out.len(), poses.len() * beams)?;
        let mut params = self.base;
        params.max_range = self.lidar_spec.max_range_m;
        params.n_beams = to_u32(beams, "lidar beams")?;
        params.rays_per_beam = 1;
        params.flags &= FLAG_SURFACE;
        if let Some(n) = noise {
            params.flags |= FLAG_LIDAR_NOISE;
            params.seed = fold_seed(n.seed);
            params.range_std = n.range_std_m;
            params.dropout_p = n.dropout_probability;
        }
        self.run(
            Which::Lidar,
            poses,
            movers,
            params,
            first_pose_id,
            |start, n, words| {
                out[start * beams..(start + n) * beams].copy_from_slice(words);
            },
        )
    }

    /// Each beam's first return per pose into `out` (`poses.len() * beams`, pose-major), as
    /// [`super::CpuSonar::first_returns`] computes them.
    pub fn sonar_first_returns(&mut self, poses: &[SensorPose], out: &mut [f32]) -> Result<()> {
        self.sonar_first_returns_among(poses, None, out)
    }

    /// [`GpuSensors::sonar_first_returns`], pose i meeting `movers.of_pose(i)`.
    pub fn sonar_first_returns_with_movers(
        &mut self,
        poses: &[SensorPose],
        movers: &PoseMovers,
        out: &mut [f32],
    ) -> Result<()> {
        movers.check_poses("sonar_first_returns_with_movers", poses.len())?;
        self.sonar_first_returns_among(poses, Some(movers), out)
    }

    fn sonar_first_returns_among(
        &mut self,
        poses: &[SensorPose],
        movers: Option<&PoseMovers>,
        out: &mut [f32],
    ) -> Result<()> {
        let beams = self.sonar_spec.beams;
        check_len("sonar_first_returns", "out", out.len(), poses.len() * beams)?;
        let mut params = self.base;
        params.max_range = self.sonar_spec.max_range_m;
        params.n_beams = to_u32(beams, "sonar beams")?;
        params.rays_per_beam = to_u32(self.sonar_spec.rays_per_beam(), "rays per beam")?;
        params.flags &= FLAG_SURFACE;
        self.run(
            Which::SonarFirst,
            poses,
            movers,
            params,
            0,
            |start, n, words| {
                out[start * beams..(start + n) * beams].copy_from_slice(words);
            },
        )
    }

    /// One sonar image per pose, as [`CpuSonarImager::render`] renders it with pose id
    /// `first_pose_id + i` (wrapping): `intensity` is `poses.len() * beams * bins` (pose, then
    /// beam, then bin), `first_return_m` is `poses.len() * beams`.
    pub fn sonar_images(
        &mut self,
        poses: &[SensorPose],
        first_pose_id: u32,
        intensity: &mut [f32],
        first_return_m: &mut [f32],
    ) -> Result<()> {
        self.sonar_images_among(poses, None, first_pose_id, intensity, first_return_m)
    }

    /// [`GpuSensors::sonar_images`], pose i meeting `movers.of_pose(i)`.
    pub fn sonar_images_with_movers(
        &mut self,
        poses: &[SensorPose],
        movers: &PoseMovers,
        first_pose_id: u32,
        intensity: &mut [f32],
        first_return_m: &mut [f32],
    ) -> Result<()> {
        movers.check_poses("sonar_images_with_movers", poses.len())?;
        self.sonar_images_among(
            poses,
            Some(movers),
            first_pose_id,
            intensity,
            first_return_m,
        )
    }

    fn sonar_images_among(
        &mut self,
        poses: &[SensorPose],
        movers: Option<&PoseMovers>,
        first_pose_id: u32,
        intensity: &mut [f32],
        first_return_m: &mut [f32],
    ) -> Result<()> {
        let (beams, bins) = (self.sonar_spec.beams, self.sonar_spec.bins);
        let row = beams * bins;
        check_len(
            "sonar_images",
            "intensity",
            intensity.len(),
            poses.len() * row,
        )?;
        check_len(
            "sonar_images",
            "first_return_m",
            first_return_m.len(),
            poses.len() * beams,
        )?;
        if bins == 0 {
            // No bin can pass the threshold (CpuSonarImager::render's loop is empty).
            first_return_m.fill(self.sonar_spec.max_range_m);
            return Ok(());
        }
        let mut params = self.base;
        params.max_range = self.sonar_spec.max_range_m;
        params.n_beams = to_u32(beams, "sonar beams")?;
        params.rays_per_beam = to_u32(self.image_model.rays_per_beam(), "image rays per beam")?;
        self.run(
            Which::SonarImage,
            poses,
            movers,
            params,
            first_pose_id,
            |start, n, words| {
                let (image, first) = words.split_at(n * row);
                intensity[start * row..(start + n) * row].copy_from_slice(image);
                first_return_m[start * beams..(start + n) * beams].copy_from_slice(first);
            },
        )
    }

    fn kernel(&mut self, which: Which) -> &mut Kernel {
        match which {
            Which::Lidar => &mut self.lidar,
            Which::SonarFirst => &mut self.sonar_first,
            Which::SonarImage => &mut self.sonar_image,
        }
    }

    /// Runs `which` over `poses` chunk by chunk, each pose meeting its own moving boxes
    /// (`movers`) or the shared ones (None); `sink(first_pose, poses_in_chunk, words)`
    /// receives each chunk's output (`out_per_pose` words per pose; for images, the chunk's
    /// intensities then its first returns).
    #[allow(clippy::too_many_arguments)]
    fn run(
        &mut self,
        which: Which,
        poses: &[SensorPose],
        movers: Option<&PoseMovers>,
        mut params: Params,
        first_pose_id: u32,
        mut sink: impl FnMut(usize, usize, &[f32]),
    ) -> Result<()> {
        if let Some(why) = &self.broken {
            return Err(gpu_err(format!(
                "the GPU sensors are unusable after an earlier failure: {why}"
            )));
        }
        self.check_faults("before the call")?;
        if poses.is_empty() || params.n_beams == 0 {
            return Ok(());
        }
        let (max_chunk, out_per_pose, label) = {
            let k = self.kernel(which);
            (k.max_chunk, k.out_per_pose, k.label)
        };
        self.load_movers(movers)?;
        self.ensure_io(which, poses.len().min(max_chunk))?;
        let mut start = 0;
        while start < poses.len() {
            let n = (poses.len() - start).min(max_chunk);
            params.n_poses = n as u32;
            params.first_pose_id = first_pose_id.wrapping_add(start as u32);
            params.first_return_base = if which == Which::SonarImage {
                (n * self.sonar_spec.beams * self.sonar_spec.bins) as u32
            } else {
                0
            };
            let words = n * out_per_pose;
            let chunk = &poses[start..start + n];
            if let Err(e) = self.run_chunk(which, chunk, movers, start, &params, words, |w| {
                sink(start, n, w)
            }) {
                let msg = format!("{label}: {e}");
                self.broken = Some(msg.clone());
                return Err(gpu_err(msg));
            }
            start += n;
        }
        Ok(())
    }

    /// Makes `which`'s buffers hold at least `poses` poses (grow-only).
    fn ensure_io(&mut self, which: Which, poses: usize) -> Result<()> {
        let device = self.device.clone();
        let layout = self.layout.clone();
        let prims = self.prims.clone();
        let k = self.kernel(which);
        if k.io.as_ref().is_some_and(|io| io.capacity >= poses) {
            return Ok(());
        }
        let capacity = poses.next_power_of_two().min(k.max_chunk).max(poses);
        let out_bytes = (capacity * k.out_per_pose * 4).max(4) as u64;
        let scope = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let poses_buf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(k.label),
            size: capacity as u64 * POSE_SIZE,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let out = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(k.label),
            size: out_bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(k.label),
            size: out_bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(k.label),
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: k.params.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: prims.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: k.dirs.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: poses_buf.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 4,
                    resource: out.as_entire_binding(),
                },
            ],
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(gpu_err(format!(
                "{}: allocating buffers for {capacity} poses ({out_bytes} bytes of output): {e}",
                k.label
            )));
        }
        k.io = Some(Io {
            capacity,
            poses: poses_buf,
            out,
            readback,
            bind_group,
        });
        Ok(())
    }

    /// One chunk (the batch's poses from `start`): upload, dispatch, copy back, wait, hand the
    /// mapped words to `consume`.
    #[allow(clippy::too_many_arguments)]
    fn run_chunk(
        &mut self,
        which: Which,
        poses: &[SensorPose],
        movers: Option<&PoseMovers>,
        start: usize,
        params: &Params,
        words: usize,
        consume: impl FnOnce(&[f32]),
    ) -> Result<()> {
        self.staging.clear();
        let scene = &self.scene;
        let shared = (0, self.shared_movers.len() as u32);
        self.staging.extend(poses.iter().enumerate().map(|(i, p)| {
            let range = movers.map_or(shared, |m| m.range(start + i));
            pose_gpu(scene, p, range)
        }));
        let k = match which {
            Which::Lidar => &self.lidar,
            Which::SonarFirst => &self.sonar_first,
            Which::SonarImage => &self.sonar_image,
        };
        let io = k.io.as_ref().expect("ensure_io ran");
        debug_assert!(poses.len() <= io.capacity);
        self.queue
            .write_buffer(&io.poses, 0, bytemuck::cast_slice(&self.staging));
        self.queue
            .write_buffer(&k.params, 0, bytemuck::bytes_of(params));
        let bytes = (words * 4) as u64;
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some(k.label),
            });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(k.label),
                timestamp_writes: None,
            });
            pass.set_pipeline(&k.pipeline);
            pass.set_bind_group(0, &io.bind_group, &[]);
            pass.dispatch_workgroups(k.groups_x, poses.len() as u32, 1);
        }
        encoder.copy_buffer_to_buffer(&io.out, 0, &io.readback, 0, bytes);
        let submission = self.queue.submit([encoder.finish()]);

        let slice = io.readback.slice(..bytes);
        self.map_state.store(0, Ordering::SeqCst);
        let state = self.map_state.clone();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            state.store(if r.is_ok() { 1 } else { 2 }, Ordering::SeqCst);
        });
        let polled = self.device.poll(wgpu::PollType::Wait {
            submission_index: Some(submission),
            timeout: Some(CHUNK_TIMEOUT),
        });
        if let Err(e) = polled {
            return Err(gpu_err(format!("waiting for the GPU: {e}")));
        }
        // The map callback runs in the poll that sees the copy done; poll once more in case.
        if self.map_state.load(Ordering::SeqCst) == 0 {
            let _ = self.device.poll(wgpu::PollType::wait_indefinitely());
        }
        self.check_faults("running the kernel")?;
        match self.map_state.load(Ordering::SeqCst) {
            1 => {}
            2 => return Err(gpu_err("mapping the readback buffer failed")),
            _ => return Err(gpu_err("the readback buffer was never mapped")),
        }
        {
            let view = slice
                .get_mapped_range()
                .map_err(|e| gpu_err(format!("reading the mapped readback buffer: {e}")))?;
            // The mapping is normally 4-byte aligned; copy through a Vec when it is not.
            match bytemuck::try_cast_slice::<u8, f32>(&view[..]) {
                Ok(w) => consume(w),
                Err(_) => {
                    let w: Vec<f32> = view
                        .chunks_exact(4)
                        .map(|b| f32::from_ne_bytes([b[0], b[1], b[2], b[3]]))
                        .collect();
                    consume(&w);
                }
            }
        }
        io.readback.unmap();
        Ok(())
    }

    /// Errors the device reported through its callbacks.
    fn check_faults(&self, when: &str) -> Result<()> {
        check_faults(&self.faults, &self.info, when)
    }
}

fn check_len(method: &str, what: &str, got: usize, want: usize) -> Result<()> {
    if got == want {
        Ok(())
    } else {
        Err(Error::State(format!(
            "GpuSensors::{method}: `{what}` holds {got} values, expected {want}"
        )))
    }
}

impl std::fmt::Debug for GpuSensors {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuSensors")
            .field("adapter", &self.adapter_description())
            .field("lidar", &self.lidar_spec)
            .field("sonar", &self.sonar_spec)
            .field("image", &self.image_model)
            .finish_non_exhaustive()
    }
}
