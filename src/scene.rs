//! What a scene *is*: the tank, its obstacles, how targets move, the task's settings and the two
//! media. Immutable once loaded and validated; everything that changes during an episode lives
//! in [`crate::task`] and [`crate::physics`].
//!
//! Frame: scene frame, Z up, origin at the centre of the tank floor. The tank spans
//! `x in [-size_x_m/2, size_x_m/2]`, `y in [-size_y_m/2, size_y_m/2]`, `z in [0, height_m]`.

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The two media the vehicle works in. The same scene layout serves both.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Domain {
    /// In air: quadratic drag, Ornstein-Uhlenbeck wind, LiDAR.
    Air,
    /// Under water: buoyancy, Fossen drag, added mass, current, forward-looking sonar.
    Water,
}

impl Domain {
    pub const ALL: [Domain; 2] = [Domain::Air, Domain::Water];

    pub fn as_str(self) -> &'static str {
        match self {
            Domain::Air => "air",
            Domain::Water => "water",
        }
    }
}

impl fmt::Display for Domain {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Domain {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "air" => Ok(Domain::Air),
            "water" => Ok(Domain::Water),
            _ => Err(Error::Unknown {
                kind: "domain",
                name: s.to_string(),
                expected: "air, water".into(),
            }),
        }
    }
}

/// The tank: a box open at the top, centred on the origin of the floor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tank {
    /// Inner length along x (m).
    pub size_x_m: f32,
    /// Inner length along y (m).
    pub size_y_m: f32,
    /// Wall height above the floor (m).
    pub height_m: f32,
    /// The tank filled to this height (m above the floor): air above, water below, in one
    /// episode, with the crossing physics (`physics::crossing`); the domain then names the
    /// medium the vehicle starts in, and `water.surface_z_m` is this level. Absent (the paper's
    /// scenes): the domain picks one medium for the whole episode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub water_level_m: Option<f32>,
}

impl Tank {
    pub fn half_x_m(&self) -> f32 {
        0.5 * self.size_x_m
    }
    pub fn half_y_m(&self) -> f32 {
        0.5 * self.size_y_m
    }
}

/// A static obstacle standing on the floor. Heights default to the tank's wall height.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "lowercase", deny_unknown_fields)]
pub enum Obstacle {
    /// A vertical cylinder (a drilling riser).
    Cylinder {
        /// Axis position in the floor plane (m).
        center_m: [f32; 2],
        radius_m: f32,
        /// Height above the floor (m); the tank's height when absent.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        height_m: Option<f32>,
    },
    /// A vertical box, rotated about Z by `yaw_rad`.
    Box {
        center_m: [f32; 2],
        /// Half lengths along the box's own x and y axes (m).
        half_extents_m: [f32; 2],
        #[serde(default)]
        yaw_rad: f32,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        height_m: Option<f32>,
    },
}

impl Obstacle {
    pub fn center_m(&self) -> [f32; 2] {
        match self {
            Obstacle::Cylinder { center_m, .. } | Obstacle::Box { center_m, .. } => *center_m,
        }
    }

    pub fn height_m(&self, tank: &Tank) -> f32 {
        match self {
            Obstacle::Cylinder { height_m, .. } | Obstacle::Box { height_m, .. } => {
                height_m.unwrap_or(tank.height_m)
            }
        }
    }

    pub fn shape_name(&self) -> &'static str {
        match self {
            Obstacle::Cylinder { .. } => "cylinder",
            Obstacle::Box { .. } => "box",
        }
    }

    /// Signed distance (m) from a floor-plane point to the obstacle's outline (negative inside).
    pub fn signed_distance_m(&self, p: [f32; 2]) -> f32 {
        match self {
            Obstacle::Cylinder {
                center_m, radius_m, ..
            } => ((p[0] - center_m[0]).hypot(p[1] - center_m[1])) - radius_m,
            Obstacle::Box {
                center_m,
                half_extents_m,
                yaw_rad,
                ..
            } => {
                let (s, c) = yaw_rad.sin_cos();
                let dx = p[0] - center_m[0];
                let dy = p[1] - center_m[1];
                // Into the box's own frame.
                let lx = (c * dx + s * dy).abs() - half_extents_m[0];
                let ly = (-s * dx + c * dy).abs() - half_extents_m[1];
                let outside = lx.max(0.0).hypot(ly.max(0.0));
                outside + lx.max(ly).min(0.0)
            }
        }
    }

    /// The outline in the floor plane (m): a box's four corners, counter-clockwise, or a
    /// cylinder's circle as a polygon of `segments` points.
    pub fn outline(&self, segments: usize) -> Vec<[f32; 2]> {
        match self {
            Obstacle::Cylinder {
                center_m, radius_m, ..
            } => (0..segments)
                .map(|k| {
                    let a = k as f32 * std::f32::consts::TAU / segments as f32;
                    [
                        center_m[0] + radius_m * a.cos(),
                        center_m[1] + radius_m * a.sin(),
                    ]
                })
                .collect(),
            Obstacle::Box {
                center_m,
                half_extents_m,
                yaw_rad,
                ..
            } => {
                let (s, c) = yaw_rad.sin_cos();
                [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
                    .iter()
                    .map(|(sx, sy)| {
                        let lx = sx * half_extents_m[0];
                        let ly = sy * half_extents_m[1];
                        [center_m[0] + c * lx - s * ly, center_m[1] + s * lx + c * ly]
                    })
                    .collect()
            }
        }
    }
}

/// How the moving targets are drawn for each episode (paper, "Simulated Environments").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TargetConfig {
    /// Number of targets (the paper uses 3).
    pub count: usize,
    /// Amplitudes A_i, B_i are drawn from U[lo, hi] (m).
    pub amplitude_m: [f32; 2],
    /// Lissajous frequencies (a, b), whole numbers so the curve closes; the paper uses a = b = 2.
    pub frequency: [f32; 2],
    /// Speed along the curve drawn from U(lo, hi) (m/s).
    pub speed_m_s: [f32; 2],
    /// Centre of every Lissajous curve (m).
    pub center_m: [f32; 2],
    /// Height bands `[low, high]` (m above the floor) for 3-D paths: target i moves up and
    /// down within band `i mod len`, `z = mid + half sin(theta + chi_i)` along its curve's
    /// parameter theta (chi_i drawn U[0, 2 pi)). Empty (the default, the paper's): the
    /// targets move in the floor plane and have no height.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub heights_m: Vec<[f32; 2]>,
}

impl Default for TargetConfig {
    fn default() -> Self {
        TargetConfig {
            count: 3,
            amplitude_m: [2.0, 5.0],
            frequency: [2.0, 2.0],
            speed_m_s: [0.1, 0.25],
            center_m: [0.0, 0.0],
            heights_m: Vec::new(),
        }
    }
}

/// `task.clearance_potential_margin_m`'s default (m).
pub const DEFAULT_POTENTIAL_MARGIN_M: f32 = 0.5;

/// `task.start_near_obstacles_min_m` and `_max_m`'s defaults (m of footprint clearance):
/// outside a 0.15 m near-miss margin, inside the distance a turn at full speed sweeps (1 m
/// radius).
pub const DEFAULT_START_NEAR_OBSTACLES_M: [f32; 2] = [0.2, 1.0];

/// The monitoring task's settings: timing, uncertainty, action bounds, reward, observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskConfig {
    /// Policy (control) rate (Hz): one environment step lasts 1 / control_hz seconds.
    pub control_hz: f32,
    /// Physics substeps per control step (physics rate = control_hz * physics_substeps).
    pub physics_substeps: u32,
    /// Episode horizon T in control steps; reaching it truncates the episode.
    pub horizon_steps: u32,
    /// The vehicle resets a target's uncertainty when within this distance of it (m).
    pub sense_radius_m: f32,
    /// Uncertainty growth rate lambda (1/s). 0.01 /s at 10 Hz is the paper's 0.001 per step.
    pub sigma_growth_per_s: f32,
    /// Initial uncertainties are drawn from U[0, initial_sigma_max] ("close to 0").
    pub initial_sigma_max: f32,
    /// Action bound on the forward-speed set-point: v in [0, v_max] (m/s).
    pub v_max_m_s: f32,
    /// Action bound on the yaw-rate set-point: w in [-w_max, w_max] (rad/s).
    pub w_max_rad_s: f32,
    /// Reward per unit of uncertainty removed when a target is reset.
    pub reward_per_sigma: f32,
    /// Reward on a collision (negative; the episode terminates).
    pub collision_reward: f32,
    /// Optional shaping: reward per metre of progress towards the pursued target (0 = off),
    /// potential-based: each step pays `approach_discount * Phi(s') - Phi(s)`, with
    /// `Phi(s) = -approach_reward_per_m * (distance (m) to the target pursued in s)` and
    /// `Phi = 0` once the episode has terminated, so (Ng et al. 1999) it cannot change which
    /// policy is optimal for a learner that discounts by `approach_discount`.
    pub approach_reward_per_m: f32,
    /// The discount gamma of the learner the approach shaping is for (`huauv train` sets its
    /// own); 0.99 by default, the discount of DSAC's defaults and of Stable-Baselines3's SAC.
    pub approach_discount: f32,
    /// Training only: the approach shaping's distance measured along the shortest path that
    /// keeps the footprint `approach_geodesic_clearance_m` clear of every obstacle
    /// ([`crate::path_length`]), not in a straight line, so that the progress it pays for leads
    /// round a riser rather than into it. Off by default (straight lines).
    pub approach_geodesic: bool,
    /// With `approach_geodesic`: the clearance (m) beyond the footprint's radius that the
    /// measured paths keep from the obstacles.
    pub approach_geodesic_clearance_m: f32,
    /// Optional shaping: reward per metre that the nearest range reading of the domain's
    /// sensor is inside `clearance_margin_m`, each step (negative to penalise closeness; 0 =
    /// off). A dense warning before the collision penalty, for training.
    pub clearance_reward_per_m: f32,
    /// The clearance (m, from the sensor) inside which `clearance_reward_per_m` applies.
    pub clearance_margin_m: f32,
    /// Training only, the 2-D task: a vehicle whose footprint circle comes within this many
    /// metres of a wall or obstacle (the scene's geometry, [`Scene::clearance_m`]) ends its
    /// episode as a collision does, with `collision_reward` (`info.near_miss`; not counted as
    /// a collision): the collision margin inflated, so that a learner keeps one (0 = off).
    pub near_miss_m: f32,
    /// With `near_miss_m`: whether a near miss ends the episode (true) or charges
    /// `collision_reward` once, as the footprint enters the margin, and lets it go on (false),
    /// so that the states inside the margin are trained on as well. Training only.
    pub near_miss_ends: bool,
    /// Training only, the 2-D task: a repulsive potential-based shaping round the geometry.
    /// Each step pays `Psi(s') - Psi(s)` with `Psi(s) = -clearance_potential_per_m *
    /// max(0, clearance_potential_margin_m - c)`, `c` the footprint circle's clearance (m) from
    /// the scene's walls and obstacles (as `near_miss_m` measures it). Moving closer costs at
    /// once and moving away pays it back, so passing a riser costs nothing overall and only
    /// the episode's last state counts; a collision or near miss keeps the potential it ended
    /// at, so it adds about `-clearance_potential_per_m * (margin - near_miss_m)` to the
    /// penalty. 0 = off.
    pub clearance_potential_per_m: f32,
    /// With `clearance_potential_per_m`: the footprint clearance (m) inside which it acts.
    pub clearance_potential_margin_m: f32,
    /// Number of range sectors in the observation, spread evenly over 360 deg.
    pub range_sectors: usize,
    /// Common range (m) at which every sensor's readings are clipped and by which they are
    /// normalised, so that LiDAR and sonar observations share one scale.
    pub common_max_range_m: f32,
    /// Standard deviation of the noise on observed target positions (m); 0 = exact.
    pub target_position_noise_m: f32,
    /// Minimum distance (m) from the vehicle's random start to walls and obstacles.
    pub start_clearance_m: f32,
    /// Training only, the 2-D task: the share of episodes (0 to 1) that start near the
    /// geometry instead: at rest with a random heading, at a point drawn uniformly from where
    /// the footprint circle's clearance from the nearest obstacle (from the walls in a scene
    /// without obstacles) is between `start_near_obstacles_min_m` and `_max_m` and its
    /// clearance from everything else at least the first: the states
    /// round a riser, which a policy otherwise meets only by its own driving, made common in
    /// training. 0 = off.
    pub start_near_obstacles_fraction: f32,
    /// With `start_near_obstacles_fraction`: the footprint clearance band's low end (m).
    pub start_near_obstacles_min_m: f32,
    /// With `start_near_obstacles_fraction`: the footprint clearance band's high end (m).
    pub start_near_obstacles_max_m: f32,
    /// The 3-D task (off by default: the paper's 2-D task). On, the action adds a vertical
    /// speed set-point for the held height, the observation adds a block on the vertical
    /// motion (see [`crate::task`]), and a visit needs the vehicle within `sense_radius_m` of
    /// the target in 3-D (of its height, for targets on 3-D paths: `targets.heights_m`).
    pub vertical: bool,
    /// In the 3-D task, the bound on the vertical speed set-point: climb in
    /// `[-climb_max, climb_max]` (m/s). 0.4 by default, about the water thrusters' terminal
    /// speed in heave (the crossing controller's fastest climb).
    pub climb_max_m_s: f32,
    /// Vehicles in the tank, sharing the targets ([`crate::team::TeamEnv`]); 1 by default,
    /// the paper's task. A single-vehicle env ([`crate::task::MonitoringEnv`]) runs one.
    pub vehicles: u32,
    /// Each vehicle's observation ends with the other vehicles' relative positions (one block
    /// of [`crate::task::Observation::TEAMMATE_LEN`] values per other vehicle of the team,
    /// nearest first); off by default.
    pub observe_teammates: bool,
}

/// The most vehicles a team may have.
pub const MAX_VEHICLES: u32 = 16;

impl Default for TaskConfig {
    fn default() -> Self {
        TaskConfig {
            control_hz: 10.0,
            physics_substeps: 10,
            horizon_steps: 5000,
            sense_radius_m: 1.0,
            sigma_growth_per_s: 0.01,
            initial_sigma_max: 0.01,
            v_max_m_s: 0.5,
            w_max_rad_s: 0.5,
            reward_per_sigma: 100.0,
            collision_reward: -100.0,
            approach_reward_per_m: 0.0,
            approach_discount: 0.99,
            approach_geodesic: false,
            approach_geodesic_clearance_m: crate::path_length::DEFAULT_CLEARANCE_M,
            clearance_reward_per_m: 0.0,
            clearance_margin_m: 1.0,
            near_miss_m: 0.0,
            near_miss_ends: true,
            clearance_potential_per_m: 0.0,
            clearance_potential_margin_m: DEFAULT_POTENTIAL_MARGIN_M,
            range_sectors: 24,
            common_max_range_m: 10.0,
            target_position_noise_m: 0.0,
            start_clearance_m: 1.0,
            start_near_obstacles_fraction: 0.0,
            start_near_obstacles_min_m: DEFAULT_START_NEAR_OBSTACLES_M[0],
            start_near_obstacles_max_m: DEFAULT_START_NEAR_OBSTACLES_M[1],
            vertical: false,
            climb_max_m_s: crate::physics::MAX_CLIMB_M_S,
            vehicles: 1,
            observe_teammates: false,
        }
    }
}

impl TaskConfig {
    /// The teammate blocks at the end of each observation: the other vehicles of the team
    /// when `observe_teammates`, none otherwise.
    pub fn teammate_slots(&self) -> usize {
        if self.observe_teammates {
            self.vehicles.saturating_sub(1) as usize
        } else {
            0
        }
    }

    /// Control period (s).
    pub fn control_dt_s(&self) -> f32 {
        1.0 / self.control_hz
    }
    /// Physics substep (s).
    pub fn physics_dt_s(&self) -> f32 {
        self.control_dt_s() / self.physics_substeps as f32
    }
    /// Values of an action: 2 (speed, yaw rate), 3 in the 3-D task (and climb).
    pub fn action_len(&self) -> usize {
        if self.vertical { 3 } else { 2 }
    }
    /// The bound on the climb set-point (m/s): `climb_max_m_s` in the 3-D task, 0 in the 2-D
    /// task, which holds its domain's height.
    pub fn climb_bound_m_s(&self) -> f32 {
        if self.vertical {
            self.climb_max_m_s
        } else {
            0.0
        }
    }
}

/// An Ornstein-Uhlenbeck velocity process (wind in air, current in water), per horizontal axis:
/// `dv = theta (mean - v) dt + sqrt(2 theta) std dW`, so `std` is the stationary deviation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlowProcess {
    /// Long-run mean velocity in the floor plane (m/s).
    pub mean_m_s: [f32; 2],
    /// Mean-reversion rate theta (1/s).
    pub reversion_per_s: f32,
    /// Stationary standard deviation per axis (m/s).
    pub std_m_s: f32,
}

/// The air domain's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AirConfig {
    /// Air density (kg/m^3).
    pub density_kg_m3: f32,
    /// Altitude the low-level controller holds (m above the floor).
    pub hold_altitude_m: f32,
    /// Wind as an Ornstein-Uhlenbeck process (RotorS' wind model).
    pub wind: FlowProcess,
}

impl Default for AirConfig {
    fn default() -> Self {
        AirConfig {
            density_kg_m3: 1.225,
            hold_altitude_m: 1.5,
            wind: FlowProcess {
                mean_m_s: [0.0, 0.0],
                reversion_per_s: 0.5,
                std_m_s: 0.5,
            },
        }
    }
}

/// The water domain's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WaterConfig {
    /// Water density (kg/m^3).
    pub density_kg_m3: f32,
    /// Height of the free surface above the floor (m).
    pub surface_z_m: f32,
    /// Height above the floor at which the depth controller holds the vehicle (m).
    pub hold_z_m: f32,
    /// Current as a slowly varying Ornstein-Uhlenbeck process (UUV Simulator's Gauss-Markov
    /// current is the same first-order process).
    pub current: FlowProcess,
}

impl Default for WaterConfig {
    fn default() -> Self {
        WaterConfig {
            density_kg_m3: 1000.0,
            surface_z_m: 3.0,
            hold_z_m: 1.5,
            current: FlowProcess {
                mean_m_s: [0.03, 0.0],
                reversion_per_s: 0.05,
                std_m_s: 0.02,
            },
        }
    }
}

/// A validated scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub tank: Tank,
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
    #[serde(default)]
    pub targets: TargetConfig,
    #[serde(default)]
    pub task: TaskConfig,
    #[serde(default)]
    pub air: AirConfig,
    #[serde(default)]
    pub water: WaterConfig,
    /// Domain randomisation of the vehicle (none by default).
    #[serde(default, skip_serializing_if = "Randomisation::is_off")]
    pub randomise: Randomisation,
}

/// Domain randomisation of the vehicle, per episode: each factor is drawn from
/// `U[1 - fraction, 1 + fraction]` (from the episode's seed) and scales what the physics
/// simulates (the mass; every drag coefficient of both media; the added mass and inertia),
/// while the low-level controller keeps the nominal model (its feed-forward and gains), as a
/// controller tuned on the nominal vehicle does on one that differs. All 0 (the default): the
/// nominal vehicle, and no number is drawn.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Randomisation {
    pub mass_fraction: f32,
    pub drag_fraction: f32,
    pub added_mass_fraction: f32,
}

impl Randomisation {
    pub fn is_off(&self) -> bool {
        self.mass_fraction == 0.0 && self.drag_fraction == 0.0 && self.added_mass_fraction == 0.0
    }
}

/// The paper's scenes, embedded so that the CLI works with no files around.
pub const BUILTIN_SCENES: [(&str, &str); 4] = [
    ("env1", include_str!("../scenes/env1.toml")),
    ("env2", include_str!("../scenes/env2.toml")),
    ("crossing", include_str!("../scenes/crossing.toml")),
    ("crossing3d", include_str!("../scenes/crossing3d.toml")),
];

/// The scene text with its `extends` resolved: a scene may name an embedded scene it extends
/// (`extends = "crossing"`), and then its own keys replace the base's, table by table, key by
/// key (a variant states only what differs). Text without `extends` comes back as it is.
fn resolve_extends<'a>(text: &'a str, origin: &str) -> Result<std::borrow::Cow<'a, str>> {
    // Text that is not a table is left to the parser, whose error names the line.
    let Ok(mut table) = toml::from_str::<toml::Table>(text) else {
        return Ok(text.into());
    };
    let Some(base) = table.remove("extends") else {
        return Ok(text.into());
    };
    let Some(base_name) = base.as_str() else {
        return Err(Error::invalid(
            origin,
            "extends",
            "must be the name of an embedded scene (a string)",
        ));
    };
    let (_, base_text) = BUILTIN_SCENES
        .iter()
        .find(|(n, _)| n.eq_ignore_ascii_case(base_name))
        .ok_or_else(|| {
            Error::invalid(
                origin,
                "extends",
                format!(
                    "unknown embedded scene `{base_name}` (expected one of: {})",
                    builtin_name_list()
                ),
            )
        })?;
    let base_text = resolve_extends(base_text, &format!("<embedded {base_name}>"))?;
    let mut merged: toml::Table = toml::from_str(&base_text).map_err(|e| Error::Parse {
        origin: format!("<embedded {base_name}>"),
        message: e.to_string(),
    })?;
    merge_tables(&mut merged, table);
    let text = toml::to_string(&merged).map_err(|e| Error::Parse {
        origin: origin.into(),
        message: e.to_string(),
    })?;
    Ok(text.into())
}

/// `over`'s keys into `base`: tables merge key by key, anything else replaces.
fn merge_tables(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// The embedded scenes' names, comma-separated, for error messages.
fn builtin_name_list() -> String {
    let names: Vec<&str> = BUILTIN_SCENES.iter().map(|(n, _)| *n).collect();
    names.join(", ")
}

/// What a scene argument may be, for error messages.
fn builtin_names() -> String {
    format!("{}, or a path to a .toml file", builtin_name_list())
}

impl Scene {
    /// Parses and validates scene text; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Scene> {
        let text = &*resolve_extends(text, origin)?;
        let mut scene: Scene = crate::config::parse_toml(
            text,
            origin,
            "a scene needs at least `name` and a [tank] table",
        )?;
        if let Some(level) = scene.tank.water_level_m {
            // One surface: the water level is the water's surface, written once.
            let table: toml::Table = toml::from_str(text).unwrap_or_default();
            let given = table
                .get("water")
                .and_then(|w| w.get("surface_z_m"))
                .is_some();
            if given && scene.water.surface_z_m != level {
                return Err(Error::invalid(
                    origin,
                    "water.surface_z_m",
                    format!(
                        "differs from tank.water_level_m ({level} m): a scene with a water level has one surface (leave water.surface_z_m out)"
                    ),
                ));
            }
            scene.water.surface_z_m = level;
        }
        scene.validate(origin)?;
        Ok(scene)
    }

    /// Reads a scene file.
    pub fn from_file(path: &Path) -> Result<Scene> {
        let text = crate::config::read_text(path)?;
        Scene::from_toml_str(&text, &path.display().to_string())
    }

    /// One of the embedded scenes (`env1`, `env2`).
    pub fn builtin(name: &str) -> Result<Scene> {
        let (_, text) = BUILTIN_SCENES
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .ok_or_else(|| Error::Unknown {
                kind: "scene",
                name: name.into(),
                expected: builtin_names(),
            })?;
        Scene::from_toml_str(text, &format!("<embedded {name}>"))
    }

    /// A built-in name (`env1`, `env2`) or a path to a scene file. A name that is also an
    /// existing file is read from the file, so local edits win over the embedded copy.
    pub fn load(name_or_path: &str) -> Result<Scene> {
        let path = Path::new(name_or_path);
        let looks_like_path = name_or_path.ends_with(".toml") || name_or_path.contains('/');
        if looks_like_path || path.is_file() {
            Scene::from_file(path)
        } else {
            Scene::builtin(name_or_path)
        }
    }

    /// This scene with some of its `[task]` settings replaced (`horizon_steps`,
    /// `approach_reward_per_m`, ...: the field names of [`TaskConfig`]), validated as a scene
    /// file is; errors name the setting. For front ends that take settings as keywords.
    pub fn with_task_settings(&self, settings: &[(String, f64)], origin: &str) -> Result<Scene> {
        let mut task = serde_json::to_value(&self.task).map_err(|e| Error::Parse {
            origin: origin.into(),
            message: e.to_string(),
        })?;
        let fields = task
            .as_object_mut()
            .ok_or_else(|| Error::State("the task settings are not a table".into()))?;
        for (name, value) in settings {
            let Some(slot) = fields.get_mut(name) else {
                let mut names: Vec<&String> = fields.keys().collect();
                names.sort();
                return Err(Error::Unknown {
                    kind: "task setting",
                    name: name.clone(),
                    expected: names
                        .iter()
                        .map(|n| n.as_str())
                        .collect::<Vec<_>>()
                        .join(", "),
                });
            };
            let field = format!("task.{name}");
            if !value.is_finite() {
                return Err(Error::invalid(
                    origin,
                    field,
                    format!("{value} is not finite"),
                ));
            }
            *slot = if slot.is_boolean() {
                if *value != 0.0 && *value != 1.0 {
                    return Err(Error::invalid(
                        origin,
                        field,
                        format!("{value} is not 0 (off) or 1 (on)"),
                    ));
                }
                serde_json::Value::from(*value == 1.0)
            } else if slot.is_u64() {
                if value.fract() != 0.0 || *value < 0.0 || *value > u32::MAX as f64 {
                    return Err(Error::invalid(
                        origin,
                        field,
                        format!("{value} is not a whole number >= 0"),
                    ));
                }
                serde_json::Value::from(*value as u64)
            } else {
                serde_json::Value::from(*value)
            };
        }
        let mut scene = self.clone();
        scene.task = serde_json::from_value(task).map_err(|e| Error::Parse {
            origin: origin.into(),
            message: e.to_string(),
        })?;
        scene.validate(origin)?;
        Ok(scene)
    }

    /// The height of the water surface an episode in `domain` has (m above the floor): the
    /// water level in a scene with one, the water domain's surface otherwise, none in air.
    pub fn water_surface_m(&self, domain: Domain) -> Option<f32> {
        match (self.tank.water_level_m, domain) {
            (Some(level), _) => Some(level),
            (None, Domain::Water) => Some(self.water.surface_z_m),
            (None, Domain::Air) => None,
        }
    }

    /// The medium at height `z_m` (m above the floor) in an episode of `domain`: air at or above
    /// the water level and water below it in a scene with one, the domain's otherwise.
    pub fn medium_at(&self, domain: Domain, z_m: f32) -> Domain {
        match self.tank.water_level_m {
            Some(level) if z_m < level => Domain::Water,
            Some(_) => Domain::Air,
            None => domain,
        }
    }

    /// The settings the low-level controller holds in a domain: altitude or depth (m).
    pub fn hold_z_m(&self, domain: Domain) -> f32 {
        match domain {
            Domain::Air => self.air.hold_altitude_m,
            Domain::Water => self.water.hold_z_m,
        }
    }

    /// Signed clearance (m) from a floor-plane point to the nearest wall or obstacle.
    pub fn clearance_m(&self, p: [f32; 2]) -> f32 {
        self.walls_clearance_m(p).min(self.obstacles_clearance_m(p))
    }

    /// The distance (m) from `p` in the floor plane to the nearest tank wall.
    pub fn walls_clearance_m(&self, p: [f32; 2]) -> f32 {
        (self.tank.half_x_m() - p[0].abs()).min(self.tank.half_y_m() - p[1].abs())
    }

    /// The signed distance (m) from `p` in the floor plane to the nearest obstacle (infinite in
    /// a scene without obstacles).
    pub fn obstacles_clearance_m(&self, p: [f32; 2]) -> f32 {
        self.obstacles
            .iter()
            .map(|o| o.signed_distance_m(p))
            .fold(f32::INFINITY, f32::min)
    }

    /// The geometry as plain numbers, for `huauv scene check --json` and other tools.
    pub fn resolved(&self) -> ResolvedScene {
        ResolvedScene {
            name: self.name.clone(),
            description: self.description.clone(),
            frame: "scene frame, Z up, origin at the centre of the tank floor, metres",
            tank: ResolvedTank {
                x_min_m: -self.tank.half_x_m(),
                x_max_m: self.tank.half_x_m(),
                y_min_m: -self.tank.half_y_m(),
                y_max_m: self.tank.half_y_m(),
                z_min_m: 0.0,
                z_max_m: self.tank.height_m,
            },
            obstacles: self
                .obstacles
                .iter()
                .map(|o| {
                    let c = o.center_m();
                    let height_m = o.height_m(&self.tank);
                    let (radius_m, half_extents_m, yaw_rad) = match o {
                        Obstacle::Cylinder { radius_m, .. } => (Some(*radius_m), None, None),
                        Obstacle::Box {
                            half_extents_m,
                            yaw_rad,
                            ..
                        } => (None, Some(*half_extents_m), Some(*yaw_rad)),
                    };
                    ResolvedObstacle {
                        shape: o.shape_name(),
                        center_m: [c[0], c[1], 0.5 * height_m],
                        height_m,
                        radius_m,
                        half_extents_m,
                        yaw_rad,
                    }
                })
                .collect(),
            targets: self.targets.clone(),
            task: self.task.clone(),
            air: self.air.clone(),
            water: self.water.clone(),
        }
    }

    /// Checks every value; errors name the field.
    pub fn validate(&self, origin: &str) -> Result<()> {
        let check = Check { origin };
        check.non_empty("name", &self.name)?;
        check.positive("tank.size_x_m", self.tank.size_x_m)?;
        check.positive("tank.size_y_m", self.tank.size_y_m)?;
        check.positive("tank.height_m", self.tank.height_m)?;
        let (hx, hy) = (self.tank.half_x_m(), self.tank.half_y_m());

        for (i, o) in self.obstacles.iter().enumerate() {
            let field = |f: &str| format!("obstacles[{i}].{f}");
            let c = o.center_m();
            check.finite(&field("center_m[0]"), c[0])?;
            check.finite(&field("center_m[1]"), c[1])?;
            match o {
                Obstacle::Cylinder {
                    radius_m, height_m, ..
                } => {
                    check.positive(&field("radius_m"), *radius_m)?;
                    if let Some(h) = height_m {
                        check.positive(&field("height_m"), *h)?;
                    }
                }
                Obstacle::Box {
                    half_extents_m,
                    yaw_rad,
                    height_m,
                    ..
                } => {
                    check.positive(&field("half_extents_m[0]"), half_extents_m[0])?;
                    check.positive(&field("half_extents_m[1]"), half_extents_m[1])?;
                    check.finite(&field("yaw_rad"), *yaw_rad)?;
                    if let Some(h) = height_m {
                        check.positive(&field("height_m"), *h)?;
                    }
                }
            }
            if let Some(p) = o
                .outline(32)
                .iter()
                .find(|p| p[0].abs() > hx || p[1].abs() > hy)
            {
                return Err(Error::invalid(
                    origin,
                    field("center_m"),
                    format!(
                        "{} at ({}, {}) reaches outside the tank (point ({:.3}, {:.3}) m; the \
                         tank spans x in [{}, {}], y in [{}, {}] m)",
                        o.shape_name(),
                        c[0],
                        c[1],
                        p[0],
                        p[1],
                        -hx,
                        hx,
                        -hy,
                        hy
                    ),
                ));
            }
            for (j, other) in self.obstacles.iter().enumerate().take(i) {
                if obstacles_overlap(o, other) {
                    return Err(Error::invalid(
                        origin,
                        format!("obstacles[{i}]"),
                        format!("overlaps obstacles[{j}]"),
                    ));
                }
            }
        }

        let t = &self.targets;
        if t.count == 0 || t.count > 16 {
            return Err(Error::invalid(
                origin,
                "targets.count",
                format!("must be between 1 and 16 (got {})", t.count),
            ));
        }
        check.range_pair("targets.amplitude_m", t.amplitude_m, false)?;
        for (i, f) in t.frequency.iter().enumerate() {
            // Whole frequencies make the curve close, so targets loop for ever.
            if !(f.is_finite() && *f >= 1.0 && *f <= 50.0 && f.fract() == 0.0) {
                return Err(Error::invalid(
                    origin,
                    format!("targets.frequency[{i}]"),
                    format!("must be a whole number between 1 and 50 (got {f})"),
                ));
            }
        }
        check.range_pair("targets.speed_m_s", t.speed_m_s, true)?;
        check.finite("targets.center_m[0]", t.center_m[0])?;
        check.finite("targets.center_m[1]", t.center_m[1])?;
        let reach_x = t.center_m[0].abs() + t.amplitude_m[1];
        let reach_y = t.center_m[1].abs() + t.amplitude_m[1];
        if reach_x > hx || reach_y > hy {
            return Err(Error::invalid(
                origin,
                "targets.amplitude_m",
                format!(
                    "target paths leave the tank: centre ({}, {}) plus amplitude up to {} m \
                     reaches ({reach_x}, {reach_y}) m, the tank's half sizes are ({hx}, {hy}) m",
                    t.center_m[0], t.center_m[1], t.amplitude_m[1]
                ),
            ));
        }

        for (i, band) in t.heights_m.iter().enumerate() {
            let field = format!("targets.heights_m[{i}]");
            check.range_pair(&field, *band, false)?;
            if band[1] > self.tank.height_m {
                return Err(Error::invalid(
                    origin,
                    field,
                    format!("must be below the tank's walls ({} m)", self.tank.height_m),
                ));
            }
        }

        let r = &self.randomise;
        for (field, f) in [
            ("randomise.mass_fraction", r.mass_fraction),
            ("randomise.drag_fraction", r.drag_fraction),
            ("randomise.added_mass_fraction", r.added_mass_fraction),
        ] {
            if !(0.0..0.9).contains(&f) {
                return Err(Error::invalid(
                    origin,
                    field,
                    format!("must be in [0, 0.9) (got {f})"),
                ));
            }
        }

        let k = &self.task;
        check.positive("task.control_hz", k.control_hz)?;
        if k.physics_substeps == 0 {
            return Err(Error::invalid(
                origin,
                "task.physics_substeps",
                "must be >= 1",
            ));
        }
        if k.horizon_steps == 0 {
            return Err(Error::invalid(origin, "task.horizon_steps", "must be >= 1"));
        }
        check.positive("task.sense_radius_m", k.sense_radius_m)?;
        check.non_negative("task.sigma_growth_per_s", k.sigma_growth_per_s)?;
        check.non_negative("task.initial_sigma_max", k.initial_sigma_max)?;
        check.positive("task.v_max_m_s", k.v_max_m_s)?;
        check.positive("task.w_max_rad_s", k.w_max_rad_s)?;
        check.finite("task.reward_per_sigma", k.reward_per_sigma)?;
        check.finite("task.collision_reward", k.collision_reward)?;
        check.finite("task.approach_reward_per_m", k.approach_reward_per_m)?;
        if !(0.0..=1.0).contains(&k.approach_discount) {
            return Err(Error::invalid(
                origin,
                "task.approach_discount",
                format!("must be in [0, 1] (got {})", k.approach_discount),
            ));
        }
        check.non_negative(
            "task.approach_geodesic_clearance_m",
            k.approach_geodesic_clearance_m,
        )?;
        check.finite("task.clearance_reward_per_m", k.clearance_reward_per_m)?;
        check.non_negative("task.clearance_margin_m", k.clearance_margin_m)?;
        check.non_negative("task.near_miss_m", k.near_miss_m)?;
        if k.near_miss_m > 0.0 && k.vertical {
            return Err(Error::invalid(
                origin,
                "task.near_miss_m",
                "applies to the 2-D task only (the 3-D task has task.vertical = true)",
            ));
        }
        check.finite(
            "task.clearance_potential_per_m",
            k.clearance_potential_per_m,
        )?;
        check.non_negative(
            "task.clearance_potential_margin_m",
            k.clearance_potential_margin_m,
        )?;
        if k.clearance_potential_per_m != 0.0 && k.vertical {
            return Err(Error::invalid(
                origin,
                "task.clearance_potential_per_m",
                "applies to the 2-D task only (the 3-D task has task.vertical = true)",
            ));
        }
        if k.range_sectors == 0 || k.range_sectors > 360 {
            return Err(Error::invalid(
                origin,
                "task.range_sectors",
                format!("must be between 1 and 360 (got {})", k.range_sectors),
            ));
        }
        check.positive("task.common_max_range_m", k.common_max_range_m)?;
        check.non_negative("task.target_position_noise_m", k.target_position_noise_m)?;
        check.non_negative("task.start_clearance_m", k.start_clearance_m)?;
        let fraction = k.start_near_obstacles_fraction;
        if !(0.0..=1.0).contains(&fraction) {
            return Err(Error::invalid(
                origin,
                "task.start_near_obstacles_fraction",
                format!("must be between 0 and 1 (got {fraction})"),
            ));
        }
        check.non_negative(
            "task.start_near_obstacles_min_m",
            k.start_near_obstacles_min_m,
        )?;
        check.finite(
            "task.start_near_obstacles_max_m",
            k.start_near_obstacles_max_m,
        )?;
        if k.start_near_obstacles_max_m <= k.start_near_obstacles_min_m {
            return Err(Error::invalid(
                origin,
                "task.start_near_obstacles_max_m",
                format!(
                    "must be above start_near_obstacles_min_m ({} m; got {} m)",
                    k.start_near_obstacles_min_m, k.start_near_obstacles_max_m
                ),
            ));
        }
        if fraction > 0.0 && k.vertical {
            return Err(Error::invalid(
                origin,
                "task.start_near_obstacles_fraction",
                "applies to the 2-D task only (the 3-D task has task.vertical = true)",
            ));
        }
        check.positive("task.climb_max_m_s", k.climb_max_m_s)?;
        if !(1..=MAX_VEHICLES).contains(&k.vehicles) {
            return Err(Error::invalid(
                origin,
                "task.vehicles",
                format!("must be between 1 and {MAX_VEHICLES} (got {})", k.vehicles),
            ));
        }
        if k.start_clearance_m >= hx.min(hy) {
            return Err(Error::invalid(
                origin,
                "task.start_clearance_m",
                "leaves no room in the tank for the vehicle's start",
            ));
        }

        let a = &self.air;
        check.positive("air.density_kg_m3", a.density_kg_m3)?;
        check.positive("air.hold_altitude_m", a.hold_altitude_m)?;
        if a.hold_altitude_m >= self.tank.height_m {
            return Err(Error::invalid(
                origin,
                "air.hold_altitude_m",
                format!("must be below the tank's walls ({} m)", self.tank.height_m),
            ));
        }
        check.flow("air.wind", &a.wind)?;

        let w = &self.water;
        check.positive("water.density_kg_m3", w.density_kg_m3)?;
        check.positive("water.surface_z_m", w.surface_z_m)?;
        if w.surface_z_m > self.tank.height_m {
            return Err(Error::invalid(
                origin,
                "water.surface_z_m",
                format!(
                    "the water would overflow the tank ({} m high)",
                    self.tank.height_m
                ),
            ));
        }
        check.positive("water.hold_z_m", w.hold_z_m)?;
        if w.hold_z_m >= w.surface_z_m {
            return Err(Error::invalid(
                origin,
                "water.hold_z_m",
                format!("must be below the surface ({} m)", w.surface_z_m),
            ));
        }
        check.flow("water.current", &w.current)?;
        if let Some(level) = self.tank.water_level_m {
            check.positive("tank.water_level_m", level)?;
            if level >= self.tank.height_m {
                return Err(Error::invalid(
                    origin,
                    "tank.water_level_m",
                    format!(
                        "must be below the tank's walls ({} m): the vehicle needs air above the water",
                        self.tank.height_m
                    ),
                ));
            }
            if a.hold_altitude_m <= level {
                return Err(Error::invalid(
                    origin,
                    "air.hold_altitude_m",
                    format!(
                        "must be above the water level ({level} m): the air domain starts there"
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Whether two obstacle outlines intersect (touching counts as overlapping).
fn obstacles_overlap(a: &Obstacle, b: &Obstacle) -> bool {
    match (a, b) {
        (
            Obstacle::Cylinder {
                center_m: c1,
                radius_m: r1,
                ..
            },
            Obstacle::Cylinder {
                center_m: c2,
                radius_m: r2,
                ..
            },
        ) => (c1[0] - c2[0]).hypot(c1[1] - c2[1]) <= r1 + r2,
        (
            Obstacle::Cylinder {
                center_m, radius_m, ..
            },
            other @ Obstacle::Box { .. },
        )
        | (
            other @ Obstacle::Box { .. },
            Obstacle::Cylinder {
                center_m, radius_m, ..
            },
        ) => other.signed_distance_m(*center_m) <= *radius_m,
        (Obstacle::Box { .. }, Obstacle::Box { .. }) => {
            // Two convex polygons overlap iff a vertex of one is inside the other or their
            // edges cross; for rectangles the separating-axis test over both boxes' axes is exact.
            let pa = a.outline(4);
            let pb = b.outline(4);
            let axes = |p: &[[f32; 2]]| {
                [
                    [p[1][0] - p[0][0], p[1][1] - p[0][1]],
                    [p[3][0] - p[0][0], p[3][1] - p[0][1]],
                ]
            };
            axes(&pa).iter().chain(axes(&pb).iter()).all(|ax| {
                let proj = |p: &[[f32; 2]]| {
                    p.iter()
                        .map(|q| q[0] * ax[0] + q[1] * ax[1])
                        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), v| {
                            (lo.min(v), hi.max(v))
                        })
                };
                let (a0, a1) = proj(&pa);
                let (b0, b1) = proj(&pb);
                a0 <= b1 && b0 <= a1
            })
        }
    }
}

/// Range checks that name the field and the value.
struct Check<'a> {
    origin: &'a str,
}

impl Check<'_> {
    fn err(&self, field: &str, message: String) -> Error {
        Error::invalid(self.origin, field, message)
    }
    fn non_empty(&self, field: &str, v: &str) -> Result<()> {
        if v.trim().is_empty() {
            return Err(self.err(field, "must not be empty".into()));
        }
        Ok(())
    }
    fn finite(&self, field: &str, v: f32) -> Result<()> {
        if !v.is_finite() {
            return Err(self.err(field, format!("must be a finite number (got {v})")));
        }
        Ok(())
    }
    fn positive(&self, field: &str, v: f32) -> Result<()> {
        if !(v.is_finite() && v > 0.0) {
            return Err(self.err(field, format!("must be finite and > 0 (got {v})")));
        }
        Ok(())
    }
    fn non_negative(&self, field: &str, v: f32) -> Result<()> {
        if !(v.is_finite() && v >= 0.0) {
            return Err(self.err(field, format!("must be finite and >= 0 (got {v})")));
        }
        Ok(())
    }
    /// `[lo, hi]` with `0 <= lo <= hi` (or `0 < lo` when `strict`).
    fn range_pair(&self, field: &str, v: [f32; 2], strict: bool) -> Result<()> {
        let lo_ok = if strict { v[0] > 0.0 } else { v[0] >= 0.0 };
        if !(v[0].is_finite() && v[1].is_finite() && lo_ok && v[0] <= v[1]) {
            let need = if strict {
                "0 < lo <= hi"
            } else {
                "0 <= lo <= hi"
            };
            return Err(self.err(
                field,
                format!(
                    "must be [lo, hi] with {need}, finite (got [{}, {}])",
                    v[0], v[1]
                ),
            ));
        }
        Ok(())
    }
    fn flow(&self, field: &str, f: &FlowProcess) -> Result<()> {
        self.finite(&format!("{field}.mean_m_s[0]"), f.mean_m_s[0])?;
        self.finite(&format!("{field}.mean_m_s[1]"), f.mean_m_s[1])?;
        self.positive(&format!("{field}.reversion_per_s"), f.reversion_per_s)?;
        self.non_negative(&format!("{field}.std_m_s"), f.std_m_s)?;
        Ok(())
    }
}

/// The geometry and settings of a scene with every default filled in (JSON output).
#[derive(Clone, Debug, Serialize)]
pub struct ResolvedScene {
    pub name: String,
    pub description: String,
    pub frame: &'static str,
    pub tank: ResolvedTank,
    pub obstacles: Vec<ResolvedObstacle>,
    pub targets: TargetConfig,
    pub task: TaskConfig,
    pub air: AirConfig,
    pub water: WaterConfig,
}

#[derive(Clone, Debug, Serialize)]
pub struct ResolvedTank {
    pub x_min_m: f32,
    pub x_max_m: f32,
    pub y_min_m: f32,
    pub y_max_m: f32,
    pub z_min_m: f32,
    pub z_max_m: f32,
}

#[derive(Clone, Debug, Serialize)]
pub struct ResolvedObstacle {
    pub shape: &'static str,
    /// Centre of the solid (m), half way up.
    pub center_m: [f32; 3],
    pub height_m: f32,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub radius_m: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub half_extents_m: Option<[f32; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub yaw_rad: Option<f32>,
}
