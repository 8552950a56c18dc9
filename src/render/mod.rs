//! A headless, off-screen renderer of an episode on wgpu: one RGBA image per call, for videos,
//! reports and debugging, on any adapter (hardware, or software: lavapipe, llvmpipe).
//!
//! # What is drawn
//!
//! * Static, built once per [`Renderer`]: the floor with a 1 m grid, the tank's walls, the
//!   obstacles (vertical cylinders, yawed boxes), and in water the translucent water surface at
//!   `scene.water.surface_z_m`. The walls have inner faces only and opaque meshes are back-face
//!   culled, so a wall between an outside camera and the tank disappears (a cut-away) while the
//!   far walls stay; a rim on top of the walls outlines the tank in the top view.
//! * Per frame ([`FrameState`]): the vehicle as its collision box (the face towards its heading
//!   in [`palette::VEHICLE_FRONT_RGB`]), the targets as diamonds on poles coloured by their
//!   uncertainty ([`palette::sigma_rgb`]; the pursued one larger, in a white ring), the
//!   sensor's coverage as a flat translucent wedge of its field of view out to its full range
//!   (not cut at what the sensor actually hits), and the sensing radius as a level ring.
//!
//! # Cameras
//!
//! [`CameraView::Chase`] is a perspective camera behind and above the vehicle looking ahead
//! along its heading; [`CameraView::Top`] an orthographic view straight down on the whole tank,
//! +x to the right and +y up in the image, metres to pixels the same on both axes.
//!
//! # Resources and cost
//!
//! Pipelines, the uniform buffer and bind group, the colour and depth targets, the readback
//! buffer and both vertex buffers are allocated in [`Renderer::new`]; a frame only writes the
//! camera uniform and the moving geometry (a few thousand vertices) with `queue.write_buffer`,
//! draws, and copies the image back. On lavapipe (Mesa 22.3, 2 cores) a 640 x 480 frame,
//! readback included, costs 5-8 ms, either camera (`frame_cost_640x480` in `tests/render.rs`
//! prints the figure); building a renderer (adapter, device, pipelines) about 30 ms, so build
//! one per video, not per frame.
//!
//! Colours are written to an `Rgba8Unorm` target, so the bytes read back are the shader's
//! output values (no sRGB encoding); [`shade_rgb8`] predicts the colour of an opaque surface.

mod mesh;
mod sequence;
#[cfg(feature = "window")]
pub mod window;

use std::ops::Range;
use std::path::Path;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use rapier3d::glamx::camera::rh::{proj::directx, view::look_at_mat4};
use rapier3d::glamx::{Mat4, Quat, Vec3, Vec4};
use wgpu::util::DeviceExt;

use crate::error::{Error, Result};
use crate::scene::{Domain, Scene};
use crate::sensors::gpu::{
    DeviceFaults, adapter_rank, check_faults, describe, new_instance, open_device,
};
use crate::sensors::{LidarSpec, SonarSpec};
use crate::task::MonitoringEnv;
pub use mesh::HULL_FRACTION;
use mesh::{Mesh, Vertex};
pub use sequence::{CapturedFrame, FrameSequence, TRAIL_EVERY_STEPS, Trail};

const RENDER_WGSL: &str = include_str!("../../shaders/render.wgsl");

/// Most targets one frame draws: the limit `Scene::validate` puts on `targets.count`. The
/// per-frame vertex buffer is sized for it once.
pub const MAX_TARGETS: usize = 16;

/// The colour target's format: plain UNORM, so read-back bytes equal the shader's output.
const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// How long one frame may take before the call gives up (software adapters included).
const FRAME_TIMEOUT: Duration = Duration::from_secs(60);

/// Chase camera: distance behind and height above the vehicle, and how far ahead of it the
/// camera looks (m); vertical field of view (rad).
const CHASE_BACK_M: f32 = 3.0;
const CHASE_UP_M: f32 = 2.0;
const CHASE_AHEAD_M: f32 = 2.0;
const CHASE_FOV_Y_RAD: f32 = 1.05;
/// Depth range of the chase camera (m): near enough for a camera over the wall top, far
/// enough for the tank's diagonal from outside it.
const CHASE_NEAR_M: f32 = 0.1;
const CHASE_FAR_M: f32 = 60.0;
/// Top view: free border around the tank's rim (m), and the camera's height above the wall
/// top (m; orthographic, so it only has to be above everything).
const TOP_MARGIN_M: f32 = 0.35;
const TOP_ABOVE_M: f32 = 10.0;

/// Lighting: the direction towards the sun (normalised at use), and the ambient and diffuse
/// factors. Up-facing surfaces get `AMBIENT + DIFFUSE * 0.79`, walls facing away from the
/// sun only the ambient part, so every face stays readable.
const SUN_TOWARDS: [f32; 3] = [-0.35, -0.5, 0.8];
const AMBIENT: f32 = 0.45;
const DIFFUSE: f32 = 0.55;

/// The colours of the scene (linear RGB in [0, 1], written as is to the image).
pub mod palette {
    use crate::scene::Domain;

    pub const FLOOR_RGB: [f32; 3] = [0.72, 0.70, 0.64];
    pub const GRID_RGB: [f32; 3] = [0.58, 0.56, 0.52];
    pub const WALL_RGB: [f32; 3] = [0.55, 0.62, 0.70];
    pub const RIM_RGB: [f32; 3] = [0.30, 0.33, 0.38];
    pub const OBSTACLE_RGB: [f32; 3] = [0.80, 0.36, 0.18];
    pub const VEHICLE_RGB: [f32; 3] = [0.55, 0.25, 0.90];
    /// The trail: in air, and under the water surface.
    pub const TRAIL_AIR_RGB: [f32; 3] = [0.55, 0.25, 0.90];
    pub const TRAIL_WATER_RGB: [f32; 3] = [0.12, 0.47, 0.86];
    /// The rings where the trail crossed the water surface (foam white).
    pub const CROSSING_RGB: [f32; 3] = [0.96, 0.98, 1.00];
    /// The multirotor's arms and rotor discs.
    pub const ARM_RGB: [f32; 3] = [0.33, 0.34, 0.38];
    pub const ROTOR_RGB: [f32; 3] = [0.20, 0.21, 0.24];
    /// The vehicle's face towards its heading.
    pub const VEHICLE_FRONT_RGB: [f32; 3] = [1.00, 0.85, 0.20];
    /// The ring around the pursued target.
    pub const PURSUED_RGB: [f32; 3] = [1.0, 1.0, 1.0];
    /// The vehicles of a team after vehicle 0 (which keeps [`VEHICLE_RGB`]), in turn: teal,
    /// magenta, brown, navy, olive, grey (none the targets' green, yellow or red).
    pub const TEAM_RGB: [[f32; 3]; 6] = [
        [0.00, 0.55, 0.55],
        [0.85, 0.20, 0.60],
        [0.55, 0.35, 0.15],
        [0.15, 0.20, 0.55],
        [0.45, 0.50, 0.10],
        [0.45, 0.45, 0.45],
    ];

    /// Vehicle `k`'s colour in a team's frames.
    pub fn team_rgb(k: usize) -> [f32; 3] {
        match k {
            0 => VEHICLE_RGB,
            k => TEAM_RGB[(k - 1) % TEAM_RGB.len()],
        }
    }
    pub const WATER_RGBA: [f32; 4] = [0.10, 0.40, 0.85, 0.35];
    pub const SENSE_RING_RGBA: [f32; 4] = [0.10, 0.90, 0.90, 0.85];
    /// Background above the water surface: the sky over the open tank, in either domain
    /// (before, the water domain drew a dark blue there, an empty band above the far wall).
    pub const AIR_BACKGROUND_RGB: [f32; 3] = [0.82, 0.87, 0.93];
    /// Seen from under the water surface, everything fades into this colour with distance,
    /// by `exp(-UNDERWATER_FOG_PER_M * d)`: half of it at 7 m (a clear tank's visibility).
    pub const UNDERWATER_FOG_RGB: [f32; 3] = [0.12, 0.36, 0.52];
    pub const UNDERWATER_FOG_PER_M: f32 = 0.1;
    /// Uncertainty shown full red; 0 is green and half of it yellow. sigma grows by 0.01 /s in
    /// the paper's scenes, so a target turns red after about 100 s without a visit.
    pub const SIGMA_RED: f32 = 1.0;

    const SIGMA_LOW_RGB: [f32; 3] = [0.10, 0.80, 0.25];
    const SIGMA_MID_RGB: [f32; 3] = [0.95, 0.85, 0.10];
    const SIGMA_HIGH_RGB: [f32; 3] = [0.90, 0.10, 0.10];

    /// A target's colour for its uncertainty `sigma`: green at 0, yellow at
    /// `SIGMA_RED / 2`, red from [`SIGMA_RED`] on (NaN reads as red).
    pub fn sigma_rgb(sigma: f32) -> [f32; 3] {
        let t = if sigma >= 0.0 {
            (sigma / SIGMA_RED).min(1.0)
        } else if sigma < 0.0 {
            0.0
        } else {
            1.0
        };
        let (a, b, s) = if t < 0.5 {
            (SIGMA_LOW_RGB, SIGMA_MID_RGB, 2.0 * t)
        } else {
            (SIGMA_MID_RGB, SIGMA_HIGH_RGB, 2.0 * t - 1.0)
        };
        std::array::from_fn(|i| a[i] + (b[i] - a[i]) * s)
    }

    /// The sensor's coverage wedge: red for the LiDAR, amber for the sonar.
    pub fn wedge_rgba(domain: Domain) -> [f32; 4] {
        match domain {
            Domain::Air => [1.0, 0.25, 0.20, 0.18],
            Domain::Water => [1.0, 0.80, 0.20, 0.22],
        }
    }

    /// The background of a camera above the water surface (the sky) or below it (the water,
    /// into which everything fades).
    pub fn background_rgb(camera_under_water: bool) -> [f32; 3] {
        if camera_under_water {
            UNDERWATER_FOG_RGB
        } else {
            AIR_BACKGROUND_RGB
        }
    }
}

/// The unit direction towards the sun the shader lights with.
pub fn sun_direction() -> Vec3 {
    Vec3::from(SUN_TOWARDS).normalize()
}

/// The 8-bit colour the shader gives an opaque surface of colour `base_rgb` facing `normal`:
/// the host twin of `fs_main` in `shaders/render.wgsl`. GPUs may round the last bit
/// differently, so compare with a tolerance of 1 or 2.
pub fn shade_rgb8(base_rgb: [f32; 3], normal: Vec3) -> [u8; 3] {
    let lambert = normal.normalize_or_zero().dot(sun_direction()).max(0.0);
    let k = AMBIENT + DIFFUSE * lambert;
    base_rgb.map(|c| ((c * k).clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// Everything that moves, for one frame. [`frame_from_env`] fills it from an environment;
/// tests and tools may fill it by hand.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameState {
    /// Centre of the vehicle (m, scene frame).
    pub vehicle_position: Vec3,
    /// Body-to-scene rotation (body x forward, y left, z up); normalised before use.
    pub vehicle_rotation: Quat,
    /// Half sizes of the vehicle's box along body x, y, z (m).
    pub vehicle_half_extents_m: [f32; 3],
    /// Each target's position in the floor plane (m).
    pub targets_xy_m: Vec<[f32; 2]>,
    /// Each target's uncertainty, as long as `targets_xy_m`.
    pub target_sigma: Vec<f32>,
    /// Each target's height (m above the floor), for targets on 3-D paths; empty: they float
    /// at the vehicle's height, in the plane its sensor sweeps.
    pub targets_z_m: Vec<f32>,
    /// Index of the pursued target (highlighted); out of range highlights none.
    pub pursued: usize,
    /// Half the sensor's horizontal field of view (rad); 0 hides the wedge.
    pub sensor_half_fov_rad: f32,
    /// The sensor's maximum range (m): the wedge's radius; 0 hides the wedge.
    pub sensor_range_m: f32,
    /// The sensor's latest scan, each beam's `[angle from the heading (rad), range (m)]`: the
    /// wedge then reaches, in each of its segments, only as far as the nearest reading there
    /// (it stops at walls and obstacles). Empty: the whole wedge, out to `sensor_range_m`.
    pub sensor_scan: Vec<[f32; 2]>,
    /// Sensing radius of the task (m): a target this close in the floor plane is visited; 0
    /// hides the ring.
    pub sense_radius_m: f32,
    /// The vehicle's trail, oldest first (m, scene frame), drawn as a thin ribbon; empty draws
    /// none. At most [`MAX_TRAIL_POINTS`].
    pub trail_m: Vec<[f32; 3]>,
    /// Per trail point, whether the vehicle was under the water surface there (the ribbon is
    /// blue there, purple in air); as long as `trail_m`.
    pub trail_under_water: Vec<bool>,
    /// The other vehicles of a team (empty alone), each drawn in its own colour
    /// ([`palette::team_rgb`]) with its coverage wedge, sensing ring, trail and claim; the
    /// frame's own vehicle is the team's vehicle 0.
    pub teammates: Vec<TeammateFrame>,
}

/// Another vehicle of a team in a frame: vehicle `k` (from 1) of [`FrameState::teammates`]
/// at index `k - 1`.
#[derive(Clone, Debug, PartialEq)]
pub struct TeammateFrame {
    pub position: Vec3,
    pub rotation: Quat,
    pub half_extents_m: [f32; 3],
    pub sensor_half_fov_rad: f32,
    pub sensor_range_m: f32,
    /// Its latest scan, as [`FrameState::sensor_scan`].
    pub sensor_scan: Vec<[f32; 2]>,
    /// Its trail (m), oldest first, at most [`MAX_TRAIL_POINTS`], in its colour.
    pub trail_m: Vec<[f32; 3]>,
    /// The target it has claimed: a ring in its colour around it (None: no ring).
    pub claimed: Option<usize>,
}

/// The longest trail a frame draws (the recordings' 600 points).
pub const MAX_TRAIL_POINTS: usize = 600;

/// The frame of `env`'s running episode, `None` before its first reset.
///
/// The sensor is the one that took the environment's latest ranges: in air the Hokuyo LiDAR
/// (270 deg, 10 m), in water the paper's sonar (90 deg, 20 m), and in a scene with a water
/// level the one of the medium the vehicle is in. Its wedge shows that scan.
pub fn frame_from_env(env: &MonitoringEnv) -> Option<FrameState> {
    let body = env.world()?.body_state();
    let targets = env.targets()?;
    let (fov_rad, range_m) = match env.sensing_medium() {
        Domain::Air => {
            let s = LidarSpec::hokuyo_ust10lx();
            (s.fov_rad, s.max_range_m)
        }
        Domain::Water => {
            let s = SonarSpec::paper();
            (s.h_fov_rad, s.max_range_m)
        }
    };
    let sensor_scan = env
        .beam_angles_rad()
        .iter()
        .zip(env.ranges_m())
        .map(|(a, r)| [*a, *r])
        .collect();
    Some(FrameState {
        vehicle_position: body.position,
        vehicle_rotation: body.rotation,
        vehicle_half_extents_m: env.vehicle().body.half_extents_m,
        targets_xy_m: targets
            .targets
            .iter()
            .map(|t| t.position_m.to_array())
            .collect(),
        target_sigma: targets.sigma.clone(),
        targets_z_m: targets
            .targets
            .iter()
            .map(|t| t.height_m)
            .collect::<Option<Vec<f32>>>()
            .unwrap_or_default(),
        pursued: targets.pursued(),
        sensor_half_fov_rad: 0.5 * fov_rad,
        sensor_range_m: range_m,
        sensor_scan,
        sense_radius_m: env.scene().task.sense_radius_m,
        trail_m: Vec::new(),
        trail_under_water: Vec::new(),
        teammates: Vec::new(),
    })
}

/// The frame of a team's running episode, `None` before its first reset: vehicle 0's frame
/// (its camera), the others as [`TeammateFrame`]s, vehicle 0's highlight on `claims[0]` and
/// each other's ring on its claim (`claims`: the team policy's, [`crate::agents::team::TeamPolicy::claims`];
/// None: vehicle 0 highlights the team's most uncertain target, the others show none); each
/// vehicle's trail from `trails[k]`. A vehicle whose episode ended is left out.
pub fn frame_from_team(
    team: &crate::team::TeamEnv,
    claims: Option<&[usize]>,
    trails: &[Trail],
) -> Option<FrameState> {
    let mut frame = frame_from_env(team.member(0)?)?;
    if let Some(t) = trails.first() {
        t.draw_into(&mut frame);
    }
    if let Some(&c) = claims.and_then(|c| c.first()) {
        frame.pursued = c;
    }
    for k in 1..team.len() {
        if !team.is_running(k) {
            continue;
        }
        let Some(mut own) = team.member(k).and_then(frame_from_env) else {
            continue;
        };
        if let Some(t) = trails.get(k) {
            t.draw_into(&mut own);
        }
        frame.teammates.push(TeammateFrame {
            position: own.vehicle_position,
            rotation: own.vehicle_rotation,
            half_extents_m: own.vehicle_half_extents_m,
            sensor_half_fov_rad: own.sensor_half_fov_rad,
            sensor_range_m: own.sensor_range_m,
            sensor_scan: own.sensor_scan,
            trail_m: own.trail_m,
            claimed: claims.and_then(|c| c.get(k).copied()),
        });
    }
    Some(frame)
}

/// Which camera renders a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CameraView {
    /// Perspective, behind and above the vehicle, looking ahead along its heading.
    Chase,
    /// Orthographic, straight down on the whole tank (+x right, +y up in the image).
    Top,
}

/// The camera uniform: the twin of `struct Globals` in `shaders/render.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct Globals {
    view_proj: [[f32; 4]; 4],
    sun_dir: [f32; 4],
    light: [f32; 4],
    /// The camera's position (m; w unused).
    eye: [f32; 4],
    /// Fog: colour (rgb) and extinction per metre (w; 0 off).
    fog: [f32; 4],
}

const GLOBALS_SIZE: u64 = std::mem::size_of::<Globals>() as u64;

/// Readback status values.
const MAP_PENDING: u8 = 0;
const MAP_DONE: u8 = 1;
const MAP_FAILED: u8 = 2;

/// An off-screen renderer of one scene in one domain at one image size.
///
/// Build once ([`Renderer::new`]), then call [`Renderer::render`] per frame; see the module
/// documentation for what is drawn and what a frame allocates (nothing on the GPU).
pub struct Renderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    faults: Arc<Mutex<DeviceFaults>>,
    /// Set when a frame failed in a way that leaves the device or the readback unusable.
    broken: Option<String>,
    domain: Domain,
    width: u32,
    height: u32,
    /// Half sizes of the tank (m), its wall height (m) and, in water, the surface height (m).
    tank_half_m: [f32; 2],
    wall_top_m: f32,
    water_surface_z_m: Option<f32>,
    opaque_pipeline: wgpu::RenderPipeline,
    translucent_pipeline: wgpu::RenderPipeline,
    globals: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    color: wgpu::Texture,
    color_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
    /// Texture rows padded to `COPY_BYTES_PER_ROW_ALIGNMENT`.
    readback: wgpu::Buffer,
    padded_row_bytes: u32,
    static_vertices: wgpu::Buffer,
    static_opaque: Range<u32>,
    static_water: Range<u32>,
    dynamic_vertices: wgpu::Buffer,
    /// Vertices `dynamic_vertices` holds.
    dynamic_capacity: usize,
    /// Host-side frame geometry, reused.
    staging: Mesh,
    map_state: Arc<AtomicU8>,
}

fn gpu_err(what: impl Into<String>) -> Error {
    Error::Gpu(what.into())
}

/// Adapters that can render, best first (hardware before software, Vulkan before GL). GL is
/// asked only when Vulkan lists none, since probing EGL prints noise on headless hosts.
fn render_adapters() -> Vec<wgpu::Adapter> {
    for backends in [wgpu::Backends::VULKAN, wgpu::Backends::GL] {
        let instance = new_instance(backends);
        let mut adapters = pollster::block_on(instance.enumerate_adapters(backends));
        if !adapters.is_empty() {
            adapters.sort_by_key(|a| adapter_rank(&a.get_info()));
            return adapters;
        }
    }
    Vec::new()
}

/// Every adapter [`Renderer::new`] could use, best first, described as
/// [`Renderer::adapter_description`] does. Empty when there is none (no Vulkan or GL driver).
pub fn available_adapters() -> Vec<String> {
    render_adapters()
        .iter()
        .map(|a| describe(&a.get_info()))
        .collect()
}

/// A worst-case frame: the most targets, every overlay on, so its geometry sizes the
/// per-frame vertex buffer.
fn largest_frame() -> FrameState {
    FrameState {
        vehicle_position: Vec3::new(0.0, 0.0, 1.0),
        vehicle_rotation: Quat::IDENTITY,
        vehicle_half_extents_m: [0.25, 0.25, 0.1],
        targets_xy_m: vec![[0.0, 0.0]; MAX_TARGETS],
        target_sigma: vec![0.0; MAX_TARGETS],
        targets_z_m: vec![1.0; MAX_TARGETS],
        pursued: 0,
        sensor_half_fov_rad: 1.0,
        sensor_range_m: 1.0,
        sensor_scan: Vec::new(),
        sense_radius_m: 1.0,
        // Distinct points: every segment of the longest trail is drawn.
        trail_m: (0..MAX_TRAIL_POINTS)
            .map(|k| [0.01 * k as f32, 0.0, 1.0])
            .collect(),
        // A crossing at every point: the most crossing rings a frame draws.
        trail_under_water: (0..MAX_TRAIL_POINTS).map(|k| k % 2 == 1).collect(),
        // The largest team, every teammate with the longest trail and a claim.
        teammates: (1..crate::scene::MAX_VEHICLES as usize)
            .map(|_| TeammateFrame {
                position: Vec3::new(0.0, 0.0, 1.0),
                rotation: Quat::IDENTITY,
                half_extents_m: [0.25, 0.25, 0.1],
                sensor_half_fov_rad: 1.0,
                sensor_range_m: 1.0,
                sensor_scan: Vec::new(),
                trail_m: (0..MAX_TRAIL_POINTS)
                    .map(|k| [0.01 * k as f32, 0.0, 1.0])
                    .collect(),
                claimed: Some(0),
            })
            .collect(),
    }
}

fn check_frame(frame: &FrameState) -> Result<()> {
    let bad = |what: String| Err(Error::State(format!("Renderer::render: {what}")));
    if frame.targets_xy_m.len() != frame.target_sigma.len() {
        return bad(format!(
            "{} target positions but {} uncertainties",
            frame.targets_xy_m.len(),
            frame.target_sigma.len()
        ));
    }
    if frame.trail_m.len() != frame.trail_under_water.len() {
        return bad(format!(
            "{} trail points but {} media",
            frame.trail_m.len(),
            frame.trail_under_water.len()
        ));
    }
    if frame.trail_m.len() > MAX_TRAIL_POINTS {
        return bad(format!(
            "{} trail points, at most {MAX_TRAIL_POINTS} are drawn",
            frame.trail_m.len()
        ));
    }
    if frame.teammates.len() >= crate::scene::MAX_VEHICLES as usize {
        return bad(format!(
            "{} teammates, a team has at most {} vehicles",
            frame.teammates.len(),
            crate::scene::MAX_VEHICLES
        ));
    }
    if let Some(t) = frame
        .teammates
        .iter()
        .find(|t| t.trail_m.len() > MAX_TRAIL_POINTS)
    {
        return bad(format!(
            "a teammate's {} trail points, at most {MAX_TRAIL_POINTS} are drawn",
            t.trail_m.len()
        ));
    }
    if frame.targets_xy_m.len() > MAX_TARGETS {
        return bad(format!(
            "{} targets, at most {MAX_TARGETS} are drawn",
            frame.targets_xy_m.len()
        ));
    }
    let finite = frame.vehicle_position.is_finite()
        && frame.vehicle_rotation.is_finite()
        && frame.vehicle_rotation.length_squared() > 0.0
        && frame.vehicle_half_extents_m.iter().all(|h| h.is_finite())
        && frame.targets_xy_m.iter().flatten().all(|v| v.is_finite())
        && frame.targets_z_m.iter().all(|v| v.is_finite())
        && frame.trail_m.iter().flatten().all(|v| v.is_finite())
        && frame.sensor_half_fov_rad.is_finite()
        && frame.sensor_range_m.is_finite()
        && frame.sense_radius_m.is_finite()
        && frame.teammates.iter().all(|t| {
            t.position.is_finite()
                && t.rotation.is_finite()
                && t.rotation.length_squared() > 0.0
                && t.half_extents_m.iter().all(|h| h.is_finite())
                && t.trail_m.iter().flatten().all(|v| v.is_finite())
                && t.sensor_half_fov_rad.is_finite()
                && t.sensor_range_m.is_finite()
        });
    if !finite {
        return bad(format!(
            "the frame holds NaN or infinite values (or a zero rotation): {frame:?}"
        ));
    }
    Ok(())
}

impl Renderer {
    /// Builds a renderer of `scene` in `domain` producing `width` x `height` images, on the
    /// best adapter found. Fails with [`Error::Gpu`] when there is no adapter, no device, or
    /// the pipelines do not build, and with [`Error::State`] for an empty image size.
    pub fn new(scene: &Scene, domain: Domain, width: u32, height: u32) -> Result<Renderer> {
        if width == 0 || height == 0 {
            return Err(Error::State(format!(
                "Renderer::new: image size {width} x {height} is empty"
            )));
        }
        let Some(adapter) = render_adapters().into_iter().next() else {
            return Err(gpu_err(
                "no wgpu adapter found on Vulkan or GL to render with \
                 (for software Vulkan install lavapipe: Debian package mesa-vulkan-drivers)",
            ));
        };
        let info = adapter.get_info();
        let limits = wgpu::Limits::default().or_worse_values_from(&adapter.limits());
        let max_side = limits.max_texture_dimension_2d;
        if width > max_side || height > max_side {
            return Err(gpu_err(format!(
                "image size {width} x {height} exceeds the {max_side} px texture limit of {}",
                describe(&info)
            )));
        }
        let (device, queue, faults) = open_device(&adapter, "huauv renderer")?;

        // Scopes pop in reverse order: validation first, then out-of-memory.
        let oom = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let built = Self::build(device, queue, info, faults, scene, domain, width, height);
        let validation = pollster::block_on(validation.pop());
        let oom = pollster::block_on(oom.pop());
        let renderer = built?;
        if let Some(e) = validation.or(oom) {
            return Err(gpu_err(format!(
                "building the renderer on {}: {e}",
                renderer.adapter_description()
            )));
        }
        renderer.check_faults("building the renderer")?;
        Ok(renderer)
    }

    #[allow(clippy::too_many_arguments)]
    fn build(
        device: wgpu::Device,
        queue: wgpu::Queue,
        info: wgpu::AdapterInfo,
        faults: Arc<Mutex<DeviceFaults>>,
        scene: &Scene,
        domain: Domain,
        width: u32,
        height: u32,
    ) -> Result<Renderer> {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("huauv render.wgsl"),
            source: wgpu::ShaderSource::Wgsl(RENDER_WGSL.into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("huauv renderer"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: wgpu::BufferSize::new(GLOBALS_SIZE),
                },
                count: None,
            }],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("huauv renderer"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let attributes = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x4];
        let vertex_layout = [Some(wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<Vertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &attributes,
        })];
        // Opaque: culled, depth written, no blending. Translucent: both sides (the water
        // surface is seen from below too), tested against but not writing depth, so that
        // overlapping translucent layers all show and the opaque scene hides what is behind.
        let pipeline = |label: &str, translucent: bool| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(&pipeline_layout),
                vertex: wgpu::VertexState {
                    module: &module,
                    entry_point: Some("vs_main"),
                    compilation_options: Default::default(),
                    buffers: &vertex_layout,
                },
                primitive: wgpu::PrimitiveState {
                    topology: wgpu::PrimitiveTopology::TriangleList,
                    front_face: wgpu::FrontFace::Ccw,
                    cull_mode: if translucent {
                        None
                    } else {
                        Some(wgpu::Face::Back)
                    },
                    ..Default::default()
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH_FORMAT,
                    depth_write_enabled: Some(!translucent),
                    depth_compare: Some(wgpu::CompareFunction::Less),
                    stencil: Default::default(),
                    bias: Default::default(),
                }),
                multisample: wgpu::MultisampleState::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some("fs_main"),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format: COLOR_FORMAT,
                        blend: translucent.then_some(wgpu::BlendState::ALPHA_BLENDING),
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let opaque_pipeline = pipeline("huauv renderer opaque", false);
        let translucent_pipeline = pipeline("huauv renderer translucent", true);

        let globals = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("huauv renderer camera"),
            size: GLOBALS_SIZE,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("huauv renderer"),
            layout: &layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: globals.as_entire_binding(),
            }],
        });

        let size = wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        };
        let target = |label: &str, format, usage| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let color = target(
            "huauv renderer colour",
            COLOR_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
        );
        let depth = target(
            "huauv renderer depth",
            DEPTH_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        );
        let color_view = color.create_view(&Default::default());
        let depth_view = depth.create_view(&Default::default());

        // Texture-to-buffer copies need rows padded to 256 bytes.
        let padded_row_bytes = (width * 4).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("huauv renderer readback"),
            size: padded_row_bytes as u64 * height as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });

        let (opaque, water) = mesh::static_scene(scene, domain);
        let mut all = opaque.vertices;
        let static_opaque = 0..to_u32(all.len())?;
        all.extend_from_slice(&water.vertices);
        let static_water = static_opaque.end..to_u32(all.len())?;
        let static_vertices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("huauv renderer scene"),
            contents: bytemuck::cast_slice(&all),
            usage: wgpu::BufferUsages::VERTEX,
        });

        let mut staging = Mesh::default();
        mesh::frame_geometry(
            &largest_frame(),
            domain,
            scene.water_surface_m(domain),
            &mut staging,
        );
        let dynamic_capacity = staging.len();
        let dynamic_vertices = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("huauv renderer frame"),
            size: (dynamic_capacity * std::mem::size_of::<Vertex>()) as u64,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });

        Ok(Renderer {
            device,
            queue,
            info,
            faults,
            broken: None,
            domain,
            width,
            height,
            tank_half_m: [scene.tank.half_x_m(), scene.tank.half_y_m()],
            wall_top_m: scene.tank.height_m,
            water_surface_z_m: scene.water_surface_m(domain),
            opaque_pipeline,
            translucent_pipeline,
            globals,
            bind_group,
            color,
            color_view,
            depth_view,
            readback,
            padded_row_bytes,
            static_vertices,
            static_opaque,
            static_water,
            dynamic_vertices,
            dynamic_capacity,
            staging,
            map_state: Arc::new(AtomicU8::new(MAP_PENDING)),
        })
    }

    /// The adapter in use: name, back end, device type and driver.
    pub fn adapter_description(&self) -> String {
        describe(&self.info)
    }

    /// Whether the adapter is a software rasteriser on the CPU (lavapipe, llvmpipe).
    pub fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    pub fn domain(&self) -> Domain {
        self.domain
    }

    /// Image width and height (px).
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The camera's position (m) and its scene-to-clip matrix. wgpu's clip space is
    /// Direct3D's (y up, depth in [0, 1]), hence glam's `directx` projections.
    fn camera(&self, frame: &FrameState, view: CameraView) -> (Vec3, Mat4) {
        let aspect = self.width as f32 / self.height as f32;
        match view {
            CameraView::Chase => {
                let p = frame.vehicle_position;
                // The heading in the floor plane only, so that the camera does not pitch and
                // roll with the body.
                let forward = frame.vehicle_rotation.normalize() * Vec3::X;
                let heading = Vec3::new(forward.x, forward.y, 0.0).try_normalize();
                let heading = heading.unwrap_or(Vec3::X);
                let eye = p - heading * CHASE_BACK_M + Vec3::Z * CHASE_UP_M;
                let look = p + heading * CHASE_AHEAD_M;
                let view = look_at_mat4(eye, look, Vec3::Z);
                let proj = directx::perspective(CHASE_FOV_Y_RAD, aspect, CHASE_NEAR_M, CHASE_FAR_M);
                (eye, proj * view)
            }
            CameraView::Top => {
                let mut half_w = self.tank_half_m[0] + TOP_MARGIN_M;
                let mut half_h = self.tank_half_m[1] + TOP_MARGIN_M;
                // Same metres per pixel on both axes: widen whichever side has room.
                if aspect > half_w / half_h {
                    half_w = half_h * aspect;
                } else {
                    half_h = half_w / aspect;
                }
                let eye = Vec3::new(0.0, 0.0, self.wall_top_m + TOP_ABOVE_M);
                let view = look_at_mat4(eye, Vec3::ZERO, Vec3::Y);
                let far = self.wall_top_m + 2.0 * TOP_ABOVE_M;
                let proj = directx::orthographic(-half_w, half_w, -half_h, half_h, 1.0, far);
                (eye, proj * view)
            }
        }
    }

    /// The scene-to-clip matrix `view` uses for `frame`.
    pub fn view_projection(&self, frame: &FrameState, view: CameraView) -> Mat4 {
        self.camera(frame, view).1
    }

    /// Where the scene point `point_m` lands in the image `view` renders for `frame`: pixel
    /// coordinates from the top-left corner (pixel `(i, j)` covers `[i, i + 1) x [j, j + 1)`),
    /// or `None` when it is behind the camera or outside the image or depth range.
    pub fn project_to_pixel(
        &self,
        frame: &FrameState,
        view: CameraView,
        point_m: Vec3,
    ) -> Option<[f32; 2]> {
        let clip = self.view_projection(frame, view) * Vec4::from((point_m, 1.0));
        if clip.w <= 0.0 {
            return None;
        }
        let ndc = clip.truncate() / clip.w;
        if ndc.x.abs() > 1.0 || ndc.y.abs() > 1.0 || !(0.0..=1.0).contains(&ndc.z) {
            return None;
        }
        Some([
            0.5 * (ndc.x + 1.0) * self.width as f32,
            0.5 * (1.0 - ndc.y) * self.height as f32,
        ])
    }

    /// Renders `frame` from `view` and reads the image back.
    pub fn render(&mut self, frame: &FrameState, view: CameraView) -> Result<image::RgbaImage> {
        let mut image = image::RgbaImage::new(self.width, self.height);
        self.render_into(frame, view, &mut image)?;
        Ok(image)
    }

    /// [`Renderer::render`] into an existing image (resized when its size differs), so that a
    /// video loop reuses one buffer.
    pub fn render_into(
        &mut self,
        frame: &FrameState,
        view: CameraView,
        image: &mut image::RgbaImage,
    ) -> Result<()> {
        if let Some(why) = &self.broken {
            return Err(gpu_err(format!(
                "the renderer is unusable after an earlier failure: {why}"
            )));
        }
        check_frame(frame)?;
        self.check_faults("before the frame")?;
        if let Err(e) = self.draw_and_read(frame, view, image) {
            let msg = e.to_string();
            self.broken = Some(msg);
            return Err(e);
        }
        Ok(())
    }

    fn draw_and_read(
        &mut self,
        frame: &FrameState,
        view: CameraView,
        image: &mut image::RgbaImage,
    ) -> Result<()> {
        let (eye, view_proj) = self.camera(frame, view);
        let sun = sun_direction();
        // Under water everything fades with distance into the water's colour (and so does the
        // background): a view from below the surface has no empty band above the walls.
        let under_water = self.water_surface_z_m.is_some_and(|z| eye.z < z);
        let [fr, fg, fb] = palette::UNDERWATER_FOG_RGB;
        let globals = Globals {
            view_proj: view_proj.to_cols_array_2d(),
            sun_dir: [sun.x, sun.y, sun.z, 0.0],
            light: [AMBIENT, DIFFUSE, 0.0, 0.0],
            eye: [eye.x, eye.y, eye.z, 0.0],
            fog: if under_water {
                [fr, fg, fb, palette::UNDERWATER_FOG_PER_M]
            } else {
                [0.0; 4]
            },
        };
        let [r, g, b] = palette::background_rgb(under_water).map(f64::from);
        let clear = wgpu::Color { r, g, b, a: 1.0 };
        self.queue
            .write_buffer(&self.globals, 0, bytemuck::bytes_of(&globals));

        let mut frame = frame.clone();
        frame.vehicle_rotation = frame.vehicle_rotation.normalize();
        for t in &mut frame.teammates {
            t.rotation = t.rotation.normalize();
        }
        let opaque = mesh::frame_geometry(
            &frame,
            self.domain,
            self.water_surface_z_m,
            &mut self.staging,
        );
        let total = self.staging.len();
        if total > self.dynamic_capacity {
            // frame_geometry draws at most the largest frame's vertices; this is a bug guard.
            return Err(gpu_err(format!(
                "frame geometry of {total} vertices exceeds the buffer's {}",
                self.dynamic_capacity
            )));
        }
        if total > 0 {
            self.queue.write_buffer(
                &self.dynamic_vertices,
                0,
                bytemuck::cast_slice(&self.staging.vertices),
            );
        }
        let dynamic_opaque = 0..to_u32(opaque)?;
        let dynamic_translucent = dynamic_opaque.end..to_u32(total)?;

        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("huauv renderer frame"),
            });
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("huauv renderer frame"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &self.color_view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(clear),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &self.depth_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_bind_group(0, &self.bind_group, &[]);
            pass.set_pipeline(&self.opaque_pipeline);
            pass.set_vertex_buffer(0, self.static_vertices.slice(..));
            pass.draw(self.static_opaque.clone(), 0..1);
            if !dynamic_opaque.is_empty() {
                pass.set_vertex_buffer(0, self.dynamic_vertices.slice(..));
                pass.draw(dynamic_opaque, 0..1);
            }

            // Translucent layers back to front: with the camera above the water, the wedge and
            // ring (at the vehicle, under the surface) first; from below, the surface first.
            pass.set_pipeline(&self.translucent_pipeline);
            let surface_first = self.water_surface_z_m.is_some_and(|z| eye.z < z);
            let draw_surface = |pass: &mut wgpu::RenderPass<'_>| {
                if !self.static_water.is_empty() {
                    pass.set_vertex_buffer(0, self.static_vertices.slice(..));
                    pass.draw(self.static_water.clone(), 0..1);
                }
            };
            if surface_first {
                draw_surface(&mut pass);
            }
            if !dynamic_translucent.is_empty() {
                pass.set_vertex_buffer(0, self.dynamic_vertices.slice(..));
                pass.draw(dynamic_translucent, 0..1);
            }
            if !surface_first {
                draw_surface(&mut pass);
            }
        }
        encoder.copy_texture_to_buffer(
            self.color.as_image_copy(),
            wgpu::TexelCopyBufferInfo {
                buffer: &self.readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(self.padded_row_bytes),
                    rows_per_image: Some(self.height),
                },
            },
            wgpu::Extent3d {
                width: self.width,
                height: self.height,
                depth_or_array_layers: 1,
            },
        );
        let submission = self.queue.submit([encoder.finish()]);

        let slice = self.readback.slice(..);
        self.map_state.store(MAP_PENDING, Ordering::SeqCst);
        let state = self.map_state.clone();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            state.store(
                if r.is_ok() { MAP_DONE } else { MAP_FAILED },
                Ordering::SeqCst,
            );
        });
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: Some(submission),
                timeout: Some(FRAME_TIMEOUT),
            })
            .map_err(|e| gpu_err(format!("waiting for the frame: {e}")))?;
        // The map callback runs in the poll that sees the copy done; poll once more in case.
        if self.map_state.load(Ordering::SeqCst) == MAP_PENDING {
            let _ = self.device.poll(wgpu::PollType::wait_indefinitely());
        }
        self.check_faults("rendering the frame")?;
        match self.map_state.load(Ordering::SeqCst) {
            MAP_DONE => {}
            MAP_FAILED => return Err(gpu_err("mapping the readback buffer failed")),
            _ => return Err(gpu_err("the readback buffer was never mapped")),
        }

        if image.dimensions() != (self.width, self.height) {
            *image = image::RgbaImage::new(self.width, self.height);
        }
        {
            let mapped = slice
                .get_mapped_range()
                .map_err(|e| gpu_err(format!("reading the mapped readback buffer: {e}")))?;
            let row = self.width as usize * 4;
            let padded = self.padded_row_bytes as usize;
            let pixels: &mut [u8] = image;
            for (dst, src) in pixels.chunks_exact_mut(row).zip(mapped.chunks(padded)) {
                dst.copy_from_slice(&src[..row]);
            }
        }
        self.readback.unmap();
        Ok(())
    }

    /// Errors the device reported through its callbacks.
    fn check_faults(&self, when: &str) -> Result<()> {
        check_faults(&self.faults, &self.info, when)
    }
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer")
            .field("adapter", &self.adapter_description())
            .field("domain", &self.domain)
            .field("width", &self.width)
            .field("height", &self.height)
            .finish_non_exhaustive()
    }
}

fn to_u32(n: usize) -> Result<u32> {
    u32::try_from(n).map_err(|_| gpu_err(format!("{n} vertices do not fit in 32 bits")))
}

/// Encodes `image` as PNG bytes (fast compression: rendered frames are mostly flat colour).
pub fn encode_png(image: &image::RgbaImage) -> Result<Vec<u8>> {
    use image::ImageEncoder as _;
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    let mut bytes = Vec::new();
    PngEncoder::new_with_quality(&mut bytes, CompressionType::Fast, FilterType::Adaptive)
        .write_image(
            image.as_raw(),
            image.width(),
            image.height(),
            image::ExtendedColorType::Rgba8,
        )
        .map_err(|e| Error::State(format!("cannot encode a frame as PNG: {e}")))?;
    Ok(bytes)
}

/// Writes `image` as a PNG at `path`, atomically: into a temporary file beside it, then
/// renamed over it, so that a reader never sees half an image.
pub fn write_png(image: &image::RgbaImage, path: &Path) -> Result<()> {
    let bytes = encode_png(image)?;
    crate::config::write_atomically(path, |tmp| std::fs::write(tmp, &bytes))
}
