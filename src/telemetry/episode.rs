//! Logging one episode under a root: the scene once, then every step (see the module docs of
//! [`crate::telemetry`] for the entity paths).

use std::collections::VecDeque;
use std::f32::consts::TAU;

use rapier3d::glamx::{Mat3, Vec3};

use super::{Telemetry, join};
use crate::render::palette;
use crate::scene::{Domain, Obstacle, Scene};
use crate::sensors::sonar_image::{CpuSonarImager, SonarImage, SonarImageModel};
use crate::sensors::{LidarSpec, SonarSpec};
use crate::task::{Action, MonitoringEnv, StepResult};

/// The trail keeps this many positions...
pub const TRAIL_POINTS: usize = 600;
/// ...one every this many steps, and is logged as often.
pub const TRAIL_EVERY: u32 = 5;
/// Points on a target's logged path.
const PATH_POINTS: usize = 400;
/// Points on the sensing circle and on the wedge's arc.
const CIRCLE_POINTS: usize = 64;
/// Side of the fan-shaped sonar view (pixels): its height; the width follows the fan.
const FAN_HEIGHT_PX: usize = 240;
/// Drawing heights above the floor (m), so lines are not hidden in it.
const MARK_Z_M: f32 = 0.02;

/// How much an [`EpisodeLogger`] logs.
#[derive(Clone, Debug)]
pub struct EpisodeLogOptions {
    /// Entity path prefix: empty, or ending in `/` (see the module docs).
    pub root: String,
    /// Log the sonar image and its fan every this many steps (water; 0 = never).
    pub image_every: u32,
    /// Seed of the sonar image's speckle (the episode's seed is a good choice).
    pub image_seed: u64,
}

impl Default for EpisodeLogOptions {
    fn default() -> Self {
        EpisodeLogOptions {
            root: String::new(),
            image_every: 10,
            image_seed: 0,
        }
    }
}

/// Logs one episode of one environment into a [`Telemetry`].
pub struct EpisodeLogger {
    options: EpisodeLogOptions,
    domain: Domain,
    sensor_half_fov_rad: f32,
    sensor_range_m: f32,
    sense_radius_m: f32,
    /// The trail's points, each with whether the vehicle was under the water surface there.
    trail: VecDeque<([f32; 3], bool)>,
    /// In a scene with a water level: the surface's height (m) and whether the vehicle was
    /// under it at the last step logged.
    surface: Option<(f32, bool)>,
    episode_return: f64,
    sonar: Option<SonarViews>,
    warned_overflow: bool,
    paths: Paths,
}

/// Entity paths, joined with the root once.
struct Paths {
    vehicle: String,
    trail: String,
    hits: String,
    targets: Vec<String>,
    sigma: Vec<String>,
    sigma_mean: String,
    reward: String,
    episode_return: String,
    action_v: String,
    action_w: String,
    action_climb: String,
    height: String,
    medium: String,
    events: String,
    sonar_image: String,
    sonar_fan: String,
}

impl EpisodeLogger {
    /// Starts logging `env`'s current episode (call right after `env.reset`): logs the static
    /// scene the first time this root is seen, the targets' paths, and the state at step 0.
    pub fn begin(
        telemetry: &mut Telemetry,
        env: &MonitoringEnv,
        options: EpisodeLogOptions,
    ) -> EpisodeLogger {
        let root = options.root.clone();
        let n = env.targets().map_or(0, |t| t.targets.len());
        let paths = Paths {
            vehicle: join(&root, "world/vehicle"),
            trail: join(&root, "world/trail"),
            hits: join(&root, "world/sensor/hits"),
            targets: (0..n)
                .map(|i| join(&root, &format!("world/targets/{}", i + 1)))
                .collect(),
            sigma: (0..n)
                .map(|i| join(&root, &format!("metrics/sigma/target_{}", i + 1)))
                .collect(),
            sigma_mean: join(&root, "metrics/sigma/mean"),
            reward: join(&root, "metrics/reward"),
            episode_return: join(&root, "metrics/return"),
            action_v: join(&root, "metrics/action/v_m_s"),
            action_w: join(&root, "metrics/action/w_rad_s"),
            action_climb: join(&root, "metrics/action/climb_m_s"),
            height: join(&root, "metrics/height_m"),
            medium: join(&root, "metrics/medium"),
            events: join(&root, "events"),
            sonar_image: join(&root, "sonar/image"),
            sonar_fan: join(&root, "sonar/fan"),
        };
        let (sensor_half_fov_rad, sensor_range_m) = sensor_wedge(env.domain());
        let sonar = (env.domain() == Domain::Water && options.image_every > 0)
            .then(|| SonarViews::new(SonarSpec::paper(), options.image_seed));
        let mut logger = EpisodeLogger {
            domain: env.domain(),
            sensor_half_fov_rad,
            sensor_range_m,
            sense_radius_m: env.scene().task.sense_radius_m,
            trail: VecDeque::with_capacity(TRAIL_POINTS),
            surface: env.scene().tank.water_level_m.map(|level| {
                let z = env.world().map_or(level, |w| w.body_state().position.z);
                (level, z < level)
            }),
            episode_return: 0.0,
            sonar,
            warned_overflow: false,
            paths,
            options,
        };
        if telemetry.first_time_for(&root) {
            log_scene(telemetry, &root, env.scene(), env.domain(), env);
            logger.log_sensor_outline(telemetry, &root);
        }
        telemetry.set_time(0, 0.0);
        logger.log_target_paths(telemetry, env);
        logger.log_state(telemetry, env, 0);
        logger
    }

    /// Logs the step just taken with `action` (`result` is what `env.step` returned).
    pub fn log_step(
        &mut self,
        telemetry: &mut Telemetry,
        env: &MonitoringEnv,
        action: &Action,
        result: &StepResult,
    ) {
        let step = result.info.step;
        telemetry.set_time(step as u64, result.info.time_s);
        self.episode_return += result.reward as f64;
        telemetry.scalar(&self.paths.reward, result.reward as f64);
        telemetry.scalar(&self.paths.episode_return, self.episode_return);
        telemetry.scalar(&self.paths.action_v, action.v_m_s as f64);
        telemetry.scalar(&self.paths.action_w, action.w_rad_s as f64);
        if env.scene().task.vertical {
            telemetry.scalar(&self.paths.action_climb, action.climb_m_s as f64);
        }
        self.log_state(telemetry, env, step);
        // A crossing of the surface is an event.
        if let (Some((level, was_under)), Some(world)) = (self.surface, env.world()) {
            let z = world.body_state().position.z;
            let under = z < level;
            if under != was_under {
                telemetry.log(
                    &self.paths.events,
                    &rerun::TextLog::new(format!(
                        "crossed the surface {} at {:.1} s",
                        if under {
                            "into the water"
                        } else {
                            "into the air"
                        },
                        result.info.time_s
                    ))
                    .with_level(rerun::TextLogLevel::INFO),
                );
            }
            self.surface = Some((level, under));
        }
        for v in &result.info.visits {
            telemetry.log(
                &self.paths.events,
                &rerun::TextLog::new(format!(
                    "visited target {} (sigma {:.3} -> 0)",
                    v.target + 1,
                    v.sigma_before
                ))
                .with_level(rerun::TextLogLevel::INFO),
            );
        }
        let ending = if let Some(e) = &result.info.error {
            Some((format!("physics error: {e}"), rerun::TextLogLevel::ERROR))
        } else if result.info.collided {
            Some(("collision".to_string(), rerun::TextLogLevel::WARN))
        } else if result.truncated {
            Some((
                format!("horizon reached, return {:.2}", self.episode_return),
                rerun::TextLogLevel::INFO,
            ))
        } else {
            None
        };
        if let Some((text, level)) = ending {
            telemetry.log(
                &self.paths.events,
                &rerun::TextLog::new(text).with_level(level),
            );
        }
        if !self.warned_overflow && telemetry.dropped_messages() > 0 {
            self.warned_overflow = true;
            eprintln!(
                "warning: rerun: the viewer is slow or unreachable; telemetry is being dropped, the run goes on"
            );
        }
    }

    /// The root this logger writes under.
    pub fn root(&self) -> &str {
        &self.options.root
    }

    /// The coverage wedge and the sensing circle, static in the vehicle's frame: they move
    /// with `world/vehicle` at no cost per step (the sensor is body-mounted).
    fn log_sensor_outline(&self, telemetry: &Telemetry, root: &str) {
        let wedge = wedge_points(
            Vec3::ZERO,
            0.0,
            self.sensor_half_fov_rad,
            self.sensor_range_m,
        );
        let (wr, wg, wb, _) = rgba8(palette::wedge_rgba(self.domain));
        telemetry.log_static(
            &join(root, "world/vehicle/coverage"),
            &rerun::LineStrips3D::new([wedge])
                .with_colors([rerun::Color::from_rgb(wr, wg, wb)])
                .with_radii([0.01]),
        );
        let circle: Vec<[f32; 3]> = (0..=CIRCLE_POINTS)
            .map(|k| {
                let a = k as f32 / CIRCLE_POINTS as f32 * TAU;
                [
                    self.sense_radius_m * a.cos(),
                    self.sense_radius_m * a.sin(),
                    0.0,
                ]
            })
            .collect();
        let (cr, cg, cb, _) = rgba8(palette::SENSE_RING_RGBA);
        telemetry.log_static(
            &join(root, "world/vehicle/sense_radius"),
            &rerun::LineStrips3D::new([circle])
                .with_colors([rerun::Color::from_rgb(cr, cg, cb)])
                .with_radii([0.01]),
        );
    }

    fn log_target_paths(&self, telemetry: &Telemetry, env: &MonitoringEnv) {
        let Some(targets) = env.targets() else {
            return;
        };
        for (i, t) in targets.targets.iter().enumerate() {
            let points: Vec<[f32; 3]> = (0..=PATH_POINTS)
                .map(|k| {
                    let theta = k as f64 / PATH_POINTS as f64 * TAU as f64;
                    let p = t.path.point_at_param(theta);
                    // On a 3-D path at its height; in the floor plane otherwise.
                    let z = t.height.map_or(MARK_Z_M, |h| h.at_param(theta));
                    [p.x, p.y, z]
                })
                .collect();
            telemetry.log(
                &format!("{}/path", self.paths.targets[i]),
                &rerun::LineStrips3D::new([points])
                    .with_colors([rerun::Color::from_unmultiplied_rgba(120, 120, 120, 160)])
                    .with_radii([0.01]),
            );
        }
    }

    fn log_state(&mut self, telemetry: &Telemetry, env: &MonitoringEnv, step: u32) {
        let (Some(world), Some(targets)) = (env.world(), env.targets()) else {
            return;
        };
        let body = world.body_state();
        let p = body.position;
        let q = body.rotation;
        telemetry.log(
            &self.paths.vehicle,
            &rerun::Transform3D::from_translation_rotation(
                [p.x, p.y, p.z],
                rerun::Quaternion::from_xyzw([q.x, q.y, q.z, q.w]),
            ),
        );
        let under = self.surface.is_some_and(|(level, _)| p.z < level);
        if let Some((level, _)) = self.surface {
            telemetry.scalar(&self.paths.height, p.z as f64);
            telemetry.scalar(&self.paths.medium, if p.z < level { 1.0 } else { 0.0 });
        }
        if step.is_multiple_of(TRAIL_EVERY) {
            if self.trail.len() == TRAIL_POINTS {
                self.trail.pop_front();
            }
            self.trail.push_back(([p.x, p.y, p.z], under));
            // One strip per stretch in one medium, coloured by it (each strip starts where the
            // last one ended, so the trail stays joined).
            let mut strips: Vec<Vec<[f32; 3]>> = Vec::new();
            let mut colors = Vec::new();
            let mut last: Option<bool> = None;
            for (point, wet) in &self.trail {
                if last != Some(*wet) {
                    let start = strips.last().and_then(|s| s.last().copied());
                    strips.push(start.into_iter().collect());
                    colors.push(trail_color(*wet));
                    last = Some(*wet);
                }
                if let Some(strip) = strips.last_mut() {
                    strip.push(*point);
                }
            }
            telemetry.log(
                &self.paths.trail,
                &rerun::LineStrips3D::new(strips)
                    .with_colors(colors)
                    .with_radii([0.015]),
            );
        }

        let sensing = env.sensing_medium();
        let (wr, wg, wb, _) = rgba8(palette::wedge_rgba(sensing));
        let max_range_m = match sensing {
            Domain::Air => LidarSpec::hokuyo_ust10lx().max_range_m,
            Domain::Water => SonarSpec::paper().max_range_m,
        };
        // Where the beams hit: ranges short of the maximum, in the sensor's (body) frame.
        let rot = Mat3::from_quat(q);
        let hits: Vec<[f32; 3]> = env
            .ranges_m()
            .iter()
            .zip(env.beam_angles_rad())
            .filter(|(r, _)| **r < max_range_m * 0.999)
            .map(|(r, a)| {
                let d = rot * Vec3::new(a.cos(), a.sin(), 0.0);
                (p + d * *r).to_array()
            })
            .collect();
        telemetry.log(
            &self.paths.hits,
            &rerun::Points3D::new(hits)
                .with_colors([rerun::Color::from_rgb(wr, wg, wb)])
                .with_radii([0.02]),
        );

        // Targets: position, sigma as the label and the colour; sigma traces.
        let pursued = targets.pursued();
        let mut sigma_sum = 0.0f64;
        for (i, t) in targets.targets.iter().enumerate() {
            let sigma = targets.sigma[i];
            sigma_sum += sigma as f64;
            let [r, g, b] = rgb8(palette::sigma_rgb(sigma));
            let label = format!(
                "T{} σ={sigma:.3}{}",
                i + 1,
                if i == pursued { " (pursued)" } else { "" }
            );
            telemetry.log(
                &self.paths.targets[i],
                &rerun::Points3D::new([[
                    t.position_m.x,
                    t.position_m.y,
                    t.height_m.unwrap_or(MARK_Z_M * 5.0),
                ]])
                .with_colors([rerun::Color::from_rgb(r, g, b)])
                .with_radii([if i == pursued { 0.14 } else { 0.1 }])
                .with_labels([label]),
            );
            telemetry.scalar(&self.paths.sigma[i], sigma as f64);
        }
        if !targets.targets.is_empty() {
            telemetry.scalar(
                &self.paths.sigma_mean,
                sigma_sum / targets.targets.len() as f64,
            );
        }

        // The sonar frame at this pose, now and then (it costs about a millisecond).
        if let (Some(sonar), Some(pose)) = (self.sonar.as_mut(), env.sensor_pose())
            && self.options.image_every > 0
            && step.is_multiple_of(self.options.image_every)
        {
            sonar
                .imager
                .render(env.ray_scene(), &pose, step, &mut sonar.image);
            let (w, h) = (sonar.image.beams as u32, sonar.image.bins as u32);
            telemetry.log(
                &self.paths.sonar_image,
                &rerun::Image::from_l8(sonar.image.to_l8(), [w, h]),
            );
            let (w, h, fan) = sonar.fan_l8();
            telemetry.log(
                &self.paths.sonar_fan,
                &rerun::Image::from_l8(fan, [w as u32, h as u32]),
            );
        }
    }
}

/// Half the horizontal field of view (rad) and the range (m) of `domain`'s sensor.
pub(crate) fn sensor_wedge(domain: Domain) -> (f32, f32) {
    match domain {
        Domain::Air => {
            let s = LidarSpec::hokuyo_ust10lx();
            (0.5 * s.fov_rad, s.max_range_m)
        }
        Domain::Water => {
            let s = SonarSpec::paper();
            (0.5 * s.h_fov_rad, s.max_range_m)
        }
    }
}

/// The closed outline of the field of view: apex, arc out to `range_m`, apex.
pub(crate) fn wedge_points(
    apex: Vec3,
    yaw_rad: f32,
    half_fov_rad: f32,
    range_m: f32,
) -> Vec<[f32; 3]> {
    let mut points = Vec::with_capacity(CIRCLE_POINTS + 3);
    points.push(apex.to_array());
    for k in 0..=CIRCLE_POINTS {
        let a = yaw_rad - half_fov_rad + 2.0 * half_fov_rad * k as f32 / CIRCLE_POINTS as f32;
        points.push([
            apex.x + range_m * a.cos(),
            apex.y + range_m * a.sin(),
            apex.z,
        ]);
    }
    points.push(apex.to_array());
    points
}

fn rgb8(c: [f32; 3]) -> [u8; 3] {
    let (r, g, b, _) = rgba8([c[0], c[1], c[2], 1.0]);
    [r, g, b]
}

fn rgba8(c: [f32; 4]) -> (u8, u8, u8, u8) {
    let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    (q(c[0]), q(c[1]), q(c[2]), q(c[3]))
}

/// The static scene under `root`.
fn log_scene(
    telemetry: &Telemetry,
    root: &str,
    scene: &Scene,
    domain: Domain,
    env: &MonitoringEnv,
) {
    telemetry.log_static(
        &join(root, "world"),
        &rerun::ViewCoordinates::RIGHT_HAND_Z_UP(),
    );
    let (hx, hy, h) = (
        scene.tank.half_x_m(),
        scene.tank.half_y_m(),
        scene.tank.height_m,
    );
    let ring = |z: f32| {
        vec![
            [-hx, -hy, z],
            [hx, -hy, z],
            [hx, hy, z],
            [-hx, hy, z],
            [-hx, -hy, z],
        ]
    };
    let mut edges = vec![ring(0.0), ring(h)];
    for (x, y) in [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)] {
        edges.push(vec![[x, y, 0.0], [x, y, h]]);
    }
    let [wr, wg, wb] = rgb8(palette::WALL_RGB);
    telemetry.log_static(
        &join(root, "world/tank"),
        &rerun::LineStrips3D::new(edges)
            .with_colors([rerun::Color::from_rgb(wr, wg, wb)])
            .with_radii([0.02]),
    );
    let quad = |z: f32| {
        rerun::Mesh3D::new([[-hx, -hy, z], [hx, -hy, z], [hx, hy, z], [-hx, hy, z]])
            .with_triangle_indices([[0u32, 1, 2], [0, 2, 3]])
            .with_vertex_normals([[0.0, 0.0, 1.0]; 4])
    };
    let [fr, fg, fb] = rgb8(palette::FLOOR_RGB);
    telemetry.log_static(
        &join(root, "world/floor"),
        &quad(0.0).with_albedo_factor(rerun::Rgba32::from_rgb(fr, fg, fb)),
    );
    if let Some(surface_z_m) = scene.water_surface_m(domain) {
        let (r, g, b, a) = rgba8(palette::WATER_RGBA);
        telemetry.log_static(
            &join(root, "world/water_surface"),
            &quad(surface_z_m)
                .with_albedo_factor(rerun::Rgba32::from_unmultiplied_rgba(r, g, b, a)),
        );
    }
    let [or, og, ob] = rgb8(palette::OBSTACLE_RGB);
    let obstacle_color = rerun::Color::from_rgb(or, og, ob);
    let mut cylinders = (Vec::new(), Vec::new(), Vec::new());
    let mut boxes = (Vec::new(), Vec::new(), Vec::new());
    for o in &scene.obstacles {
        match o {
            Obstacle::Cylinder {
                center_m,
                radius_m,
                height_m,
            } => {
                let height = height_m.unwrap_or(h);
                cylinders.0.push([center_m[0], center_m[1], 0.5 * height]);
                cylinders.1.push(height);
                cylinders.2.push(*radius_m);
            }
            Obstacle::Box {
                center_m,
                half_extents_m,
                yaw_rad,
                height_m,
            } => {
                let height = height_m.unwrap_or(h);
                boxes.0.push([center_m[0], center_m[1], 0.5 * height]);
                boxes
                    .1
                    .push([half_extents_m[0], half_extents_m[1], 0.5 * height]);
                let (s, c) = (0.5 * yaw_rad).sin_cos();
                boxes.2.push(rerun::Quaternion::from_xyzw([0.0, 0.0, s, c]));
            }
        }
    }
    if !cylinders.0.is_empty() {
        telemetry.log_static(
            &join(root, "world/obstacles"),
            &rerun::Cylinders3D::from_lengths_and_radii(cylinders.1, cylinders.2)
                .with_centers(cylinders.0)
                .with_colors([obstacle_color])
                .with_fill_mode(rerun::FillMode::Solid),
        );
    }
    if !boxes.0.is_empty() {
        telemetry.log_static(
            &join(root, "world/obstacles/boxes"),
            &rerun::Boxes3D::from_centers_and_half_sizes(boxes.0, boxes.1)
                .with_quaternions(boxes.2)
                .with_colors([obstacle_color])
                .with_fill_mode(rerun::FillMode::Solid),
        );
    }
    let e = env.vehicle().body.half_extents_m;
    let [vr, vg, vb] = rgb8(palette::VEHICLE_RGB);
    telemetry.log_static(
        &join(root, "world/vehicle/body"),
        &rerun::Boxes3D::from_half_sizes([e])
            .with_colors([rerun::Color::from_rgb(vr, vg, vb)])
            .with_fill_mode(rerun::FillMode::Solid),
    );
}

/// The sonar imager and the buffers of its two views.
struct SonarViews {
    imager: CpuSonarImager,
    image: SonarImage,
    /// Per fan pixel, the intensity index it shows (`u32::MAX`: outside the fan).
    fan_lookup: Vec<u32>,
    fan_width: usize,
}

impl SonarViews {
    fn new(spec: SonarSpec, seed: u64) -> SonarViews {
        let imager = CpuSonarImager::new(spec, SonarImageModel::paper(seed));
        let image = SonarImage::new(&spec);
        // Fan geometry: apex at the bottom centre, max range at FAN_HEIGHT_PX pixels.
        let half = 0.5 * spec.h_fov_rad;
        let h = FAN_HEIGHT_PX;
        let w = (2.0 * h as f32 * half.sin()).ceil() as usize + 2;
        let px_per_m = h as f32 / spec.max_range_m;
        let mut lookup = vec![u32::MAX; w * h];
        let beam_width = spec.beam_width_rad();
        for row in 0..h {
            for col in 0..w {
                // Pixel centre in metres: x ahead (up in the image), y to the left.
                let ahead = (h as f32 - row as f32 - 0.5) / px_per_m;
                let left = (0.5 * w as f32 - col as f32 - 0.5) / px_per_m;
                let range = ahead.hypot(left);
                let bearing = left.atan2(ahead);
                if range >= spec.max_range_m || bearing.abs() > half {
                    continue;
                }
                // Beams go from the sonar's right (-half) to its left (+half).
                let beam = (((bearing + half) / beam_width) as usize).min(spec.beams - 1);
                let bin =
                    ((range / spec.max_range_m * spec.bins as f32) as usize).min(spec.bins - 1);
                lookup[row * w + col] = (beam * spec.bins + bin) as u32;
            }
        }
        SonarViews {
            imager,
            image,
            fan_lookup: lookup,
            fan_width: w,
        }
    }

    fn fan_l8(&self) -> (usize, usize, Vec<u8>) {
        let fan = self
            .fan_lookup
            .iter()
            .map(|&k| {
                if k == u32::MAX {
                    0
                } else {
                    (self.image.intensity[k as usize].clamp(0.0, 1.0) * 255.0).round() as u8
                }
            })
            .collect();
        (self.fan_width, FAN_HEIGHT_PX, fan)
    }
}

/// The trail's colour: purple in air (the vehicle's), blue under the water surface.
fn trail_color(under_water: bool) -> rerun::Color {
    if under_water {
        rerun::Color::from_rgb(30, 120, 220)
    } else {
        rerun::Color::from_rgb(140, 64, 230)
    }
}
