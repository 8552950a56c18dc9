//! The persistent-monitoring task as a Gymnasium-style environment:
//! `reset(seed) -> observation`, `step(action) -> (observation, reward, terminated, truncated,
//! info)`.
//!
//! # Action
//! `a = (v, w)`: forward-speed (m/s) and yaw-rate (rad/s) set-points for the low-level
//! controller; in the 3-D task (`task.vertical`) also `climb` (m/s, up positive), the rate at
//! which the held height moves (within [`VERTICAL_CLEARANCE_M`] of the floor and of the wall
//! top); the 2-D task holds its domain's height. Rule for bad actions: a NaN or infinite
//! component is **refused** ([`Error::Action`](crate::Error) is returned, nothing is simulated
//! and the episode stays as it was); finite values outside the bounds `v in [0, v_max]`,
//! `w in [-w_max, w_max]`, `climb in [-climb_max, climb_max]` (`[0, 0]` in the 2-D task) are
//! **clamped** to them and the step's `info.action_clamped` is set.
//!
//! # Observation (a flat `f32` vector, [`Observation::LAYOUT`])
//! | index | value |
//! |---|---|
//! | 0, 1 | vehicle x / (size_x/2), y / (size_y/2) |
//! | 2, 3 | cos(yaw), sin(yaw) |
//! | 4 | forward speed / v_max |
//! | 5 | yaw rate / w_max |
//! | 6 + 7i .. 6 + 7i + 6 | target i: range / common_max, cos(bearing), sin(bearing), sigma_i, 1 if pursued else 0, velocity forward / v_max, velocity leftward / v_max |
//! | 6 + 7N .. | range sectors: per sector, the closest return / common_max in [0, 1] |
//! | then, in the 3-D task only | height / wall height, (height - water surface) / wall height, vertical speed / climb_max, 1 under water (0 in air), then per target (target height - height) / common_max (0 for a target with no height) |
//!
//! Bearings and target velocities are relative to the vehicle's heading, counter-clockwise
//! positive. A target's velocity (m/s, in the vehicle's current frame) is the change of its
//! *observed* position over the last control step, divided by the step: what the observation
//! itself could tell (with position noise, it is as noisy as two noisy fixes); 0 at the reset.
//! The paper's observation lists positions only, so a policy can ignore these two values
//! (DSAC's `target_velocity = false`). Sector k spans
//! `[-pi + k w, -pi + (k+1) w)` around the heading, `w = 2 pi / n`; LiDAR (270 deg) and sonar
//! (90 deg) readings go through the same reduction, and sectors outside a sensor's field of
//! view read 1.0, the common maximum, so one policy runs in both domains. In a scene with a
//! water level the sectors come from the sensor of the medium the vehicle is in (the LiDAR at
//! or above the surface, the sonar below it).
//!
//! In the 3-D task a visit needs the vehicle within `sense_radius_m` of the target in 3-D
//! (for a target on a 3-D path, `targets.heights_m`; in the floor plane for one without).
//!
//! # Reward
//! - `reward_per_sigma * sigma_i` for each target whose uncertainty is reset this step (so a
//!   visit is worth the uncertainty it removes; re-entering the radius at once is worth ~0);
//! - `collision_reward` (negative) on touching a wall, the floor or an obstacle; the episode
//!   terminates;
//! - shaping, off by default: `approach_reward_per_m` times the metres of progress towards the
//!   pursued target this step, potential-based (`gamma Phi(s') - Phi(s)` with
//!   `Phi = -approach_reward_per_m * distance to the pursued target`, in 3-D in the 3-D task,
//!   `gamma = task.approach_discount`, `Phi = 0` after a termination; with
//!   `approach_geodesic` the distance is the free path's, round the obstacles:
//!   [`crate::path_length`]), and
//!   `clearance_reward_per_m` times the metres by which the sensor's nearest reading is inside
//!   `clearance_margin_m`;
//! - training only, off by default: `near_miss_m` ends the episode with `collision_reward`
//!   when the footprint circle comes within that many metres of a wall or obstacle
//!   (`info.near_miss`); `clearance_potential_per_m` pays the change of a repulsive
//!   potential, `-rate * max(0, clearance_potential_margin_m - footprint clearance)`, each step
//!   (kept, not paid back, at a termination); `start_near_obstacles_fraction` starts that share of
//!   the episodes near the obstacles, at rest.
//!
//! The horizon `horizon_steps` truncates the episode. A physics blow-up (non-finite state)
//! terminates it with the reason in `info.error`.

use std::sync::Arc;

use rand::RngExt;
use rand_distr::{Distribution, Normal};

use crate::error::{Error, Result};
use crate::math::{EulerRot, Quat, Vec2, Vec3};
use crate::path_length::PathLengths;
use crate::physics::{SetPoint, SharedTank, StartPose, StepReport, VehicleParams, World};
use crate::rng::{self, SimRng};
use crate::scene::{Domain, Scene};
use crate::sensors::bulk::{BackendChoice, BulkSensors, SensorConfig};
use crate::sensors::cpu::{CpuLidar, CpuSonar};
use crate::sensors::{LidarSpec, PoseMovers, RayScene, SectorMap, SensorPose, SonarSpec};
use crate::targets::{TargetSet, Visit};

/// In the 3-D task, the held height keeps the hull this far (m) from the floor and from the
/// wall top.
pub const VERTICAL_CLEARANCE_M: f32 = 0.3;

/// In the 3-D task, the held height leads the vehicle's by at most this (m).
pub const HELD_LEAD_M: f32 = 0.3;

/// Set-points for the low-level controller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Action {
    /// Forward speed (m/s).
    pub v_m_s: f32,
    /// Yaw rate (rad/s), counter-clockwise positive.
    pub w_rad_s: f32,
    /// Vertical speed (m/s, up positive) of the held height, in the 3-D task
    /// (`task.vertical`); the 2-D task holds its domain's height and clamps this to 0.
    pub climb_m_s: f32,
}

impl Action {
    pub const IDLE: Action = Action {
        v_m_s: 0.0,
        w_rad_s: 0.0,
        climb_m_s: 0.0,
    };

    /// From a policy's output in [-1, 1]^2: v = (a0 + 1)/2 * v_max, w = a1 * w_max.
    pub fn from_unit(a: [f32; 2], v_max_m_s: f32, w_max_rad_s: f32) -> Action {
        Action {
            v_m_s: 0.5 * (a[0] + 1.0) * v_max_m_s,
            w_rad_s: a[1] * w_max_rad_s,
            climb_m_s: 0.0,
        }
    }

    /// A normalised action of `task`: 2 values in [-1, 1] as [`Action::from_unit`] maps them,
    /// and in the 3-D task a third, climb = `a2 * climb_max`. A wrong length is an error
    /// naming both lengths.
    pub fn from_unit_for(a: &[f32], task: &crate::scene::TaskConfig) -> Result<Action> {
        let want = task.action_len();
        if a.len() != want {
            return Err(Error::Action(format!(
                "an action of this task has {want} values ({}), got {}",
                if task.vertical {
                    "speed, yaw rate, climb"
                } else {
                    "speed, yaw rate"
                },
                a.len()
            )));
        }
        let mut action = Action::from_unit([a[0], a[1]], task.v_max_m_s, task.w_max_rad_s);
        if task.vertical {
            action.climb_m_s = a[2] * task.climb_max_m_s;
        }
        Ok(action)
    }

    /// The inverse of [`Action::from_unit_for`]: 2 or, in the 3-D task, 3 values, each clamped
    /// to [-1, 1].
    pub fn to_unit_for(self, task: &crate::scene::TaskConfig) -> Vec<f32> {
        let mut unit = self.to_unit(task.v_max_m_s, task.w_max_rad_s).to_vec();
        if task.vertical {
            unit.push((self.climb_m_s / task.climb_max_m_s.max(1e-6)).clamp(-1.0, 1.0));
        }
        unit
    }

    /// The inverse of [`Action::from_unit`], clamped to [-1, 1]^2.
    pub fn to_unit(self, v_max_m_s: f32, w_max_rad_s: f32) -> [f32; 2] {
        [
            (2.0 * self.v_m_s / v_max_m_s.max(1e-6) - 1.0).clamp(-1.0, 1.0),
            (self.w_rad_s / w_max_rad_s.max(1e-6)).clamp(-1.0, 1.0),
        ]
    }
}

/// The observation vector; see the module docs for its layout.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    pub values: Vec<f32>,
    n_targets: usize,
    /// Whether it ends with the 3-D task's vertical block (before the teammates' blocks).
    vertical: bool,
    /// Teammate blocks at its end ([`crate::scene::TaskConfig::teammate_slots`]).
    teammates: usize,
}

/// What one target looks like in the observation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetObservation {
    /// Range / common maximum range.
    pub range_norm: f32,
    /// Bearing relative to the heading (rad), counter-clockwise positive.
    pub bearing_rad: f32,
    pub sigma: f32,
    pub pursued: bool,
    /// The target's velocity in the vehicle's frame (forward, leftward) / v_max.
    pub velocity_norm: [f32; 2],
}

impl Observation {
    /// Lengths of the vehicle block and of each target's block (layout in the module docs).
    pub const VEHICLE_LEN: usize = 6;
    pub const TARGET_LEN: usize = 7;
    /// The vehicle's part of the 3-D task's vertical block.
    pub const VERTICAL_VEHICLE_LEN: usize = 4;
    pub const LAYOUT: &'static str = "x/hx, y/hy, cos(yaw), sin(yaw), u/v_max, r/w_max, \
        then per target [range/max, cos(bearing), sin(bearing), sigma, pursued, \
        v_forward/v_max, v_left/v_max], then sectors (then the 3-D task's vertical block, then \
        per other vehicle [present, range/max, cos(bearing), sin(bearing)] when the task \
        observes teammates)";
    /// Values of each other vehicle's block: 1 while it runs (0: its episode ended, the rest
    /// 0), its range / common maximum range, and the cosine and sine of its bearing from the
    /// heading.
    pub const TEAMMATE_LEN: usize = 4;

    /// An observation from its values (from another process or language), checked to hold
    /// at least the vehicle's and the targets' blocks.
    pub fn from_values(values: Vec<f32>, n_targets: usize) -> Result<Observation> {
        let need = Self::len_for(n_targets, 0);
        if values.len() < need {
            return Err(Error::State(format!(
                "an observation of {n_targets} targets holds at least {need} values, got {}",
                values.len()
            )));
        }
        Ok(Observation {
            values,
            n_targets,
            vertical: false,
            teammates: 0,
        })
    }

    /// [`Observation::from_values`] for the 3-D task's observations (`vertical`), which end
    /// with the vertical block; checked to hold it.
    pub fn from_values_of_task(
        values: Vec<f32>,
        n_targets: usize,
        task: &crate::scene::TaskConfig,
    ) -> Result<Observation> {
        let mut observation = Self::from_values(values, n_targets)?;
        let (vertical, teammates) = (task.vertical, task.teammate_slots());
        let need = Self::len_for(n_targets, 0) + Self::tail_len(n_targets, vertical, teammates);
        if observation.values.len() < need {
            return Err(Error::State(format!(
                "an observation of this task with {n_targets} targets holds at least {need} \
                 values (its vertical block and {teammates} teammates' blocks included), got {}",
                observation.values.len()
            )));
        }
        observation.vertical = vertical;
        observation.teammates = teammates;
        Ok(observation)
    }

    /// Length of the vector for `n_targets` targets and `n_sectors` range sectors (the 2-D
    /// task's).
    pub fn len_for(n_targets: usize, n_sectors: usize) -> usize {
        Self::VEHICLE_LEN + Self::TARGET_LEN * n_targets + n_sectors
    }

    /// Length of the vector of `task` for `n_targets` targets: the 2-D layout, then the
    /// vertical block in the 3-D task.
    pub fn len_for_task(n_targets: usize, task: &crate::scene::TaskConfig) -> usize {
        Self::len_for(n_targets, task.range_sectors)
            + Self::tail_len(n_targets, task.vertical, task.teammate_slots())
    }

    /// Values after the range sectors: the vertical block and `teammates` teammates' blocks.
    pub fn tail_len(n_targets: usize, vertical: bool, teammates: usize) -> usize {
        Self::vertical_len(n_targets, vertical) + Self::TEAMMATE_LEN * teammates
    }

    /// Length of the 3-D task's vertical block ([`Observation::VERTICAL_VEHICLE_LEN`] and one
    /// relative height per target); 0 for the 2-D task.
    pub fn vertical_len(n_targets: usize, vertical: bool) -> usize {
        if vertical {
            Self::VERTICAL_VEHICLE_LEN + n_targets
        } else {
            0
        }
    }

    /// The 3-D task's vertical block (empty in the 2-D task): height / wall height, height
    /// above the water surface / wall height, vertical speed / climb_max, 1 under water (0 in
    /// air), then each target's height minus the vehicle's / common_max (0 for a target with
    /// no height).
    pub fn vertical(&self) -> &[f32] {
        let len = Self::vertical_len(self.n_targets, self.vertical);
        let end = self.values.len() - Self::TEAMMATE_LEN * self.teammates;
        &self.values[end - len..end]
    }

    /// The other vehicles' blocks ([`Observation::TEAMMATE_LEN`] values each, nearest
    /// first; empty unless the task observes teammates).
    pub fn teammates(&self) -> &[f32] {
        &self.values[self.values.len() - Self::TEAMMATE_LEN * self.teammates..]
    }

    pub fn n_targets(&self) -> usize {
        self.n_targets
    }

    pub fn vehicle(&self) -> &[f32] {
        &self.values[..Self::VEHICLE_LEN]
    }

    pub fn target(&self, i: usize) -> TargetObservation {
        let o = Self::VEHICLE_LEN + Self::TARGET_LEN * i;
        let v = &self.values[o..o + Self::TARGET_LEN];
        TargetObservation {
            range_norm: v[0],
            bearing_rad: v[2].atan2(v[1]),
            sigma: v[3],
            pursued: v[4] > 0.5,
            velocity_norm: [v[5], v[6]],
        }
    }

    /// Normalised range sectors in [0, 1].
    pub fn sectors(&self) -> &[f32] {
        let end = self.values.len() - Self::tail_len(self.n_targets, self.vertical, self.teammates);
        &self.values[Self::VEHICLE_LEN + Self::TARGET_LEN * self.n_targets..end]
    }
}

/// Everything about a step besides the observation and reward.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepInfo {
    /// Control steps taken in this episode.
    pub step: u32,
    /// Simulated time (s).
    pub time_s: f64,
    pub collided: bool,
    /// The episode ended on `task.near_miss_m` (training only): a collision's reward and end,
    /// without the contact.
    pub near_miss: bool,
    /// What the vehicle touched when it collided (a wall, the floor, `obstacles[i]`).
    pub contact: Option<crate::physics::Contact>,
    /// Why the episode ended abnormally (a physics blow-up), if it did.
    pub error: Option<String>,
    /// Targets whose uncertainty was reset this step.
    pub visits: Vec<Visit>,
    /// Index of the target with the highest sigma.
    pub pursued: usize,
    /// Whether the action was clamped to its bounds.
    pub action_clamped: bool,
}

/// A step whose physics, targets and reward are done and whose observation waits for the
/// sensor (see [`MonitoringEnv::advance`]).
#[derive(Clone, Debug, PartialEq)]
pub struct PendingStep {
    reward: f32,
    terminated: bool,
    truncated: bool,
    /// False after a physics blow-up: the last good observation is repeated.
    needs_observation: bool,
    info: StepInfo,
}

impl PendingStep {
    pub fn needs_observation(&self) -> bool {
        self.needs_observation
    }
    /// Whether the step ends the episode (terminated or truncated).
    pub fn is_done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// The Gymnasium-style return of [`MonitoringEnv::step`].
#[derive(Clone, Debug, PartialEq)]
pub struct StepResult {
    pub observation: Observation,
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
    pub info: StepInfo,
}

/// Running statistics of the current episode (the CLI summary and the evaluation use them).
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeStats {
    pub steps: u32,
    pub time_s: f64,
    pub collisions: u32,
    pub total_reward: f64,
    /// Sum over steps of sigma_i, for the mean.
    pub sigma_sum: Vec<f64>,
    /// Time of the first reset of each target (s), if any.
    pub first_visit_s: Vec<Option<f64>>,
    /// Number of resets of each target.
    pub visits: Vec<u32>,
    /// Longest stretch without a reset for each target (s), counting the open one at the end.
    pub max_revisit_s: Vec<f64>,
    /// Time of each target's latest reset (s; 0 before the first).
    pub last_reset_s: Vec<f64>,
    /// In a scene with a water level: the times the vehicle's centre passed through the
    /// surface, and the time (s) its hull spent partly immersed (crossing); 0 otherwise.
    pub crossings: u32,
    pub crossing_time_s: f64,
}

impl EpisodeStats {
    /// The statistics of an episode of `n` targets that has not started.
    pub fn new(n: usize) -> Self {
        EpisodeStats {
            steps: 0,
            time_s: 0.0,
            collisions: 0,
            total_reward: 0.0,
            sigma_sum: vec![0.0; n],
            first_visit_s: vec![None; n],
            visits: vec![0; n],
            max_revisit_s: vec![0.0; n],
            last_reset_s: vec![0.0; n],
            crossings: 0,
            crossing_time_s: 0.0,
        }
    }

    /// Mean sigma_i over the steps taken.
    pub fn mean_sigma(&self) -> Vec<f64> {
        let n = self.steps.max(1) as f64;
        self.sigma_sum.iter().map(|s| s / n).collect()
    }
}

/// The range sensor of a domain: LiDAR in air, sonar first returns under water.
#[derive(Clone)]
enum DomainSensor {
    Lidar(CpuLidar),
    Sonar(CpuSonar),
}

impl DomainSensor {
    fn for_domain(domain: Domain) -> Self {
        match domain {
            Domain::Air => DomainSensor::Lidar(CpuLidar::new(LidarSpec::hokuyo_ust10lx())),
            Domain::Water => DomainSensor::Sonar(CpuSonar::new(SonarSpec::paper())),
        }
    }
    fn beam_angles_rad(&self) -> &[f32] {
        match self {
            DomainSensor::Lidar(s) => s.beam_angles_rad(),
            DomainSensor::Sonar(s) => s.beam_angles_rad(),
        }
    }
    fn sense(&self, scene: &RayScene, pose: &SensorPose, out: &mut [f32]) {
        match self {
            DomainSensor::Lidar(s) => s.scan(scene, pose, out),
            DomainSensor::Sonar(s) => s.first_returns(scene, pose, out),
        }
    }
}

/// A medium's sensor and the reduction of its scan to the observation's sectors.
#[derive(Clone)]
struct MediumSensor {
    sensor: DomainSensor,
    sectors: SectorMap,
}

impl MediumSensor {
    fn new(medium: Domain, range_sectors: usize) -> Self {
        let sensor = DomainSensor::for_domain(medium);
        let sectors = SectorMap::new(sensor.beam_angles_rad(), range_sectors);
        MediumSensor { sensor, sectors }
    }
}

/// The vehicle's range sensors: the domain's alone in a one-medium scene; in a scene with a
/// water level both, the LiDAR sensing from at or above the surface and the sonar from below
/// it, so that the observation's sectors come from the sensor that can see.
#[derive(Clone)]
struct Sensors {
    /// Indexed by [`medium_index`]; None for a medium the scene does not have.
    by_medium: [Option<MediumSensor>; 2],
}

fn medium_index(medium: Domain) -> usize {
    match medium {
        Domain::Air => 0,
        Domain::Water => 1,
    }
}

impl Sensors {
    fn new(scene: &Scene, domain: Domain) -> Self {
        let n = scene.task.range_sectors;
        let mut by_medium = [None, None];
        for medium in [Domain::Air, Domain::Water] {
            if medium == domain || scene.tank.water_level_m.is_some() {
                by_medium[medium_index(medium)] = Some(MediumSensor::new(medium, n));
            }
        }
        Sensors { by_medium }
    }

    fn get(&self, medium: Domain) -> &MediumSensor {
        self.by_medium[medium_index(medium)]
            .as_ref()
            .expect("a medium's sensor exists wherever Scene::medium_at can name it")
    }
}

struct Episode {
    world: World,
    targets: TargetSet,
    observation_rng: SimRng,
    stats: EpisodeStats,
    done: bool,
    last_observation: Observation,
    /// The approach shaping's potential Phi of the current state (see the module docs).
    potential: f32,
    /// Each target's position (m) as the last observation saw it (empty before the first).
    last_seen_m: Vec<Vec2>,
    /// The height the controller holds (m): the domain's in the 2-D task; in the 3-D task the
    /// start's, then moved by each action's climb.
    hold_z_m: f32,
    /// In a scene with a water level, whether the vehicle's centre was under the surface at the
    /// last step (or the start), for counting crossings.
    under_water: bool,
    /// The vehicle the physics simulates this episode, where the scene randomises it.
    simulated_vehicle: Option<VehicleParams>,
    /// Whether the footprint was inside `task.near_miss_m` at the last step (a near miss that
    /// does not end the episode is charged once, on entering).
    inside_near_miss: bool,
    /// The repulsive shaping's potential at the last step (`task.clearance_potential_per_m`).
    clearance_potential: f32,
}

/// The monitoring environment for one scene in one domain.
pub struct MonitoringEnv {
    scene: Scene,
    domain: Domain,
    vehicle: VehicleParams,
    ray_scene: RayScene,
    sensors: Sensors,
    /// The medium whose sensor took `ranges_m`.
    sensing: Domain,
    ranges_m: Vec<f32>,
    visits: Vec<Visit>,
    episode: Option<Episode>,
    /// Where each episode's vehicle goes: a tank of its own (None), or this shared one.
    tank: Option<SharedTank>,
    /// The team whose vehicles this one's touches in the shared tank (a [`crate::team`]
    /// member); None: it touches no other vehicle.
    team: Option<u8>,
    /// The other running vehicles' centres (m), as [`MonitoringEnv::set_other_hulls`] last
    /// gave them (a team's; the observation's teammate blocks).
    teammates_m: Vec<Vec3>,
    /// The free paths the approach shaping measures along (`task.approach_geodesic`; shared
    /// by every env of the geometry).
    paths: Option<Arc<PathLengths>>,
}

impl MonitoringEnv {
    pub fn new(scene: Scene, domain: Domain, vehicle: VehicleParams) -> MonitoringEnv {
        let sensors = Sensors::new(&scene, domain);
        let ranges_m = vec![0.0; sensors.get(domain).sensor.beam_angles_rad().len()];
        let paths = scene.task.approach_geodesic.then(|| {
            let inflation_m =
                vehicle.footprint_radius_m() + scene.task.approach_geodesic_clearance_m;
            PathLengths::shared(&scene, inflation_m)
        });
        MonitoringEnv {
            paths,
            ray_scene: RayScene::from_scene(&scene),
            scene,
            domain,
            vehicle,
            sensors,
            sensing: domain,
            ranges_m,
            visits: Vec::new(),
            episode: None,
            tank: None,
            team: None,
            teammates_m: Vec::new(),
        }
    }

    /// Another env of the same scene, domain and vehicle, before its first reset, that shares
    /// this one's read-only sensor tables: many envs stepped in turn (a vector env) then read
    /// one copy of them, not one each, and fall out of the cache less.
    pub fn fresh_twin(&self) -> MonitoringEnv {
        MonitoringEnv {
            scene: self.scene.clone(),
            domain: self.domain,
            vehicle: self.vehicle.clone(),
            ray_scene: self.ray_scene.clone(),
            sensors: self.sensors.clone(),
            sensing: self.domain,
            ranges_m: vec![0.0; self.sensors.get(self.domain).sensor.beam_angles_rad().len()],
            paths: self.paths.clone(),
            visits: Vec::new(),
            episode: None,
            tank: None,
            team: None,
            teammates_m: Vec::new(),
        }
    }

    /// A [`MonitoringEnv::fresh_twin`] whose vehicles live in `tank` (of the same scene), with
    /// other envs' vehicles: stepped together by a vector env.
    pub(crate) fn fresh_twin_in(&self, tank: SharedTank) -> MonitoringEnv {
        MonitoringEnv {
            tank: Some(tank),
            ..self.fresh_twin()
        }
    }

    /// A [`MonitoringEnv::fresh_twin`] whose vehicles live in `tank` as members of `team`:
    /// they touch each other there (a [`crate::team::TeamEnv`]'s vehicles).
    pub(crate) fn team_member_in(&self, tank: SharedTank, team: u8) -> MonitoringEnv {
        MonitoringEnv {
            tank: Some(tank),
            team: Some(team),
            ..self.fresh_twin()
        }
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Prefetches the state its next step reads (see [`crate::prefetch`]).
    pub fn prefetch(&self) {
        crate::prefetch::prefetch(self);
        if let Some(e) = &self.episode {
            e.world.prefetch();
            e.targets.prefetch();
            crate::prefetch::prefetch(e.last_observation.values.as_slice());
            let s = &e.stats;
            crate::prefetch::prefetch(s.sigma_sum.as_slice());
            crate::prefetch::prefetch(s.first_visit_s.as_slice());
            crate::prefetch::prefetch(s.visits.as_slice());
            crate::prefetch::prefetch(s.max_revisit_s.as_slice());
            crate::prefetch::prefetch(s.last_reset_s.as_slice());
        }
        crate::prefetch::prefetch(self.ranges_m.as_slice());
    }

    pub fn domain(&self) -> Domain {
        self.domain
    }
    /// The nominal vehicle (the one the controller and the policies assume).
    pub fn vehicle(&self) -> &VehicleParams {
        &self.vehicle
    }
    /// The vehicle the physics simulates in the running episode: the nominal one, or its
    /// randomised draw in a scene with `[randomise]`.
    pub fn simulated_vehicle(&self) -> &VehicleParams {
        self.episode
            .as_ref()
            .and_then(|e| e.simulated_vehicle.as_ref())
            .unwrap_or(&self.vehicle)
    }
    pub fn ray_scene(&self) -> &RayScene {
        &self.ray_scene
    }

    /// Length of the observation vector.
    pub fn observation_len(&self) -> usize {
        Observation::len_for_task(self.scene.targets.count, &self.scene.task)
    }

    /// Length of the action: 2 (speed, yaw rate), 3 in the 3-D task (and climb).
    pub fn action_len(&self) -> usize {
        self.scene.task.action_len()
    }

    /// Finite bounds `(low, high)` that every observation of this env lies within, index by
    /// index (the layout in the module docs): exact for the unit quantities, and for the
    /// others the largest value the scene allows, with headroom.
    pub fn observation_bounds(&self) -> (Vec<f32>, Vec<f32>) {
        let task = &self.scene.task;
        let n = self.scene.targets.count;
        let len = self.observation_len();
        let (mut low, mut high) = (vec![-1.0f32; len], vec![1.0f32; len]);
        // Position: the body stays inside the tank (it terminates on touching a wall).
        // Speeds: no medium pushes the vehicle past several times its top set-point.
        for k in [4, 5] {
            low[k] = -10.0;
            high[k] = 10.0;
        }
        let diagonal_m =
            (self.scene.tank.size_x_m.powi(2) + self.scene.tank.size_y_m.powi(2)).sqrt();
        // Target positions are observed with Gaussian noise: 6 standard deviations of room.
        let noise_m = 6.0 * task.target_position_noise_m;
        let sigma_max = task.initial_sigma_max
            + task.sigma_growth_per_s * task.horizon_steps as f32 * task.control_dt_s();
        let speed_max = 2.0 * self.scene.targets.speed_m_s[1].max(0.0) / task.v_max_m_s;
        for i in 0..n {
            let o = Observation::VEHICLE_LEN + Observation::TARGET_LEN * i;
            low[o] = 0.0;
            high[o] = (diagonal_m + 2.0 * noise_m) / task.common_max_range_m;
            low[o + 3] = 0.0;
            high[o + 3] = 1.01 * sigma_max + 1e-3;
            low[o + 4] = 0.0;
            for k in [o + 5, o + 6] {
                low[k] = -speed_max - 1e-3;
                high[k] = speed_max + 1e-3;
            }
        }
        let vertical = Observation::vertical_len(n, task.vertical);
        let teammates = Observation::TEAMMATE_LEN * task.teammate_slots();
        for k in Observation::len_for(n, 0)..len - vertical - teammates {
            low[k] = 0.0;
        }
        // Each teammate's block: present, range (within the tank's diagonal), cos, sin.
        for k in (len - teammates..len).step_by(Observation::TEAMMATE_LEN) {
            (low[k], high[k]) = (0.0, 1.0);
            (low[k + 1], high[k + 1]) = (0.0, diagonal_m / task.common_max_range_m + 1e-3);
        }
        let len = len - teammates;
        if task.vertical {
            let v = len - vertical;
            let height_m = self.scene.tank.height_m;
            // Height and height above the surface over the wall height; the climb rate as the
            // speeds; the medium a flag; relative heights within the tank's.
            (low[v], high[v]) = (-0.1, 1.1);
            (low[v + 1], high[v + 1]) = (-1.1, 1.1);
            (low[v + 2], high[v + 2]) = (-10.0, 10.0);
            (low[v + 3], high[v + 3]) = (0.0, 1.0);
            let reach = 1.1 * height_m / task.common_max_range_m + 1e-3;
            for k in v + Observation::VERTICAL_VEHICLE_LEN..len {
                (low[k], high[k]) = (-reach, reach);
            }
        }
        (low, high)
    }

    /// The latest sensor ranges (m), in the beam order of the sensor that took them
    /// ([`MonitoringEnv::sensing_medium`]).
    pub fn ranges_m(&self) -> &[f32] {
        &self.ranges_m
    }

    /// Beam angles relative to the heading (rad) of the sensor that took the latest ranges.
    pub fn beam_angles_rad(&self) -> &[f32] {
        self.sensors.get(self.sensing).sensor.beam_angles_rad()
    }

    /// The medium whose sensor took the latest ranges: the domain's in a one-medium scene; in
    /// a scene with a water level, air (the LiDAR) from at or above the surface and water (the
    /// sonar) from below it.
    pub fn sensing_medium(&self) -> Domain {
        self.sensing
    }

    /// The height the controller holds now (m above the floor; None before the first reset):
    /// the domain's in the 2-D task, moved by the actions' climb in the 3-D task.
    pub fn held_height_m(&self) -> Option<f32> {
        self.episode.as_ref().map(|e| e.hold_z_m)
    }

    /// The medium the sensor is in now (the domain before the first reset): the one whose
    /// sensor the next ranges must come from ([`MonitoringEnv::set_ranges`]).
    pub fn medium_now(&self) -> Domain {
        self.sensor_pose().map_or(self.domain, |p| {
            self.scene.medium_at(self.domain, p.position.z)
        })
    }

    /// Points the range buffer at `medium`'s sensor.
    fn sense_in(&mut self, medium: Domain) {
        if medium != self.sensing {
            self.sensing = medium;
            let beams = self.sensors.get(medium).sensor.beam_angles_rad().len();
            self.ranges_m.resize(beams, 0.0);
        }
    }

    /// The running episode's world, targets and statistics (None before the first reset).
    pub fn world(&self) -> Option<&World> {
        self.episode.as_ref().map(|e| &e.world)
    }
    pub fn targets(&self) -> Option<&TargetSet> {
        self.episode.as_ref().map(|e| &e.targets)
    }
    pub fn stats(&self) -> Option<&EpisodeStats> {
        self.episode.as_ref().map(|e| &e.stats)
    }

    /// Starts an episode: targets, start pose, wind or current, all drawn from `seed`.
    pub fn reset(&mut self, seed: u64) -> Observation {
        self.reset_as(seed, 0, None)
    }

    /// [`MonitoringEnv::reset`] of vehicle `member` of a team, from `start` (None: drawn from
    /// the seed). The targets and the flow are the seed's whatever the member, so a team's
    /// members share them; member 0's other streams are [`MonitoringEnv::reset`]'s, the
    /// others' their own (`observation/k`, `vehicle/k`).
    pub(crate) fn reset_as(
        &mut self,
        seed: u64,
        member: usize,
        start: Option<StartPose>,
    ) -> Observation {
        let stream = |name: &str| match member {
            0 => rng::stream(seed, name),
            k => rng::stream(seed, &format!("{name}/{k}")),
        };
        let task = &self.scene.task;
        let mut target_rng = rng::stream(seed, "targets");
        let targets =
            TargetSet::sample(&self.scene.targets, task.initial_sigma_max, &mut target_rng);
        let start = start.unwrap_or_else(|| self.sample_start(&mut rng::stream(seed, "start")));
        // The last episode's vehicle leaves a shared tank before the next one comes in.
        self.episode = None;
        let randomise = &self.scene.randomise;
        let simulated = if randomise.is_off() {
            None
        } else {
            let mut r = stream("vehicle");
            let mut factor = |fraction: f32| {
                if fraction > 0.0 {
                    r.random_range(1.0 - fraction..=1.0 + fraction)
                } else {
                    1.0
                }
            };
            let (m, d, a) = (
                factor(randomise.mass_fraction),
                factor(randomise.drag_fraction),
                factor(randomise.added_mass_fraction),
            );
            Some(self.vehicle.scaled(m, d, a))
        };
        let vehicle = simulated.as_ref().unwrap_or(&self.vehicle);
        let mut world = match (&self.tank, self.team) {
            (None, _) => World::new(
                &self.scene,
                self.domain,
                vehicle,
                start,
                task.physics_dt_s(),
                rng::stream(seed, "flow"),
            ),
            (Some(tank), None) => World::new_in(
                tank,
                &self.scene,
                self.domain,
                vehicle,
                start,
                rng::stream(seed, "flow"),
            ),
            (Some(tank), Some(team)) => World::new_in_team(
                tank,
                team,
                &self.scene,
                self.domain,
                vehicle,
                start,
                rng::stream(seed, "flow"),
            ),
        };
        if simulated.is_some() {
            world.control_as(&self.scene, self.domain, &self.vehicle);
        }
        let n = targets.targets.len();
        let mut episode = Episode {
            world,
            targets,
            observation_rng: stream("observation"),
            stats: EpisodeStats::new(n),
            done: false,
            last_observation: Observation {
                values: Vec::new(),
                n_targets: n,
                vertical: task.vertical,
                teammates: task.teammate_slots(),
            },
            potential: 0.0,
            last_seen_m: Vec::with_capacity(n),
            hold_z_m: start.z_m,
            under_water: self.scene.medium_at(self.domain, start.z_m) == Domain::Water,
            simulated_vehicle: simulated,
            inside_near_miss: false,
            clearance_potential: 0.0,
        };
        episode.potential = approach_potential(task, &episode, self.paths.as_deref());
        if task.clearance_potential_per_m != 0.0 {
            let c = footprint_clearance_m(&self.scene, &self.vehicle, &episode);
            episode.clearance_potential = clearance_potential(task, c);
        }
        self.episode = Some(episode);
        self.sense();
        let pending = PendingStep {
            reward: 0.0,
            terminated: false,
            truncated: false,
            needs_observation: true,
            info: StepInfo::default(),
        };
        self.complete(pending).observation
    }

    /// A level start at hold height with `start_clearance_m` from walls and obstacles (or,
    /// in `start_near_obstacles_fraction` of episodes, within `start_near_obstacles_min_m` to
    /// `_max_m` of them).
    fn sample_start(&self, rng: &mut SimRng) -> StartPose {
        self.sample_start_apart(rng, &[], 0.0)
    }

    /// A point (m, floor plane) where the footprint's clearance from the nearest obstacle (from
    /// the walls in a scene without obstacles) is within `task.start_near_obstacles_min_m` to
    /// `_max_m` and from everything else at least the first, and `apart`; None where 10,000
    /// draws find no room in the band (the start is then an ordinary one).
    fn sample_near_obstacles(
        &self,
        rng: &mut SimRng,
        apart: &dyn Fn(f32, f32) -> bool,
    ) -> Option<[f32; 2]> {
        let scene = &self.scene;
        let (low_m, high_m) = (
            scene.task.start_near_obstacles_min_m,
            scene.task.start_near_obstacles_max_m,
        );
        let footprint_m = self.vehicle.footprint_radius_m();
        let (hx, hy) = (scene.tank.half_x_m(), scene.tank.half_y_m());
        for _ in 0..10_000 {
            let p = [rng.random_range(-hx..hx), rng.random_range(-hy..hy)];
            let walls_m = scene.walls_clearance_m(p) - footprint_m;
            let obstacles_m = scene.obstacles_clearance_m(p) - footprint_m;
            let everything_m = walls_m.min(obstacles_m);
            let nearest_m = if scene.obstacles.is_empty() {
                walls_m
            } else {
                obstacles_m
            };
            if (low_m..=high_m).contains(&nearest_m) && everything_m >= low_m && apart(p[0], p[1]) {
                return Some(p);
            }
        }
        None
    }

    /// [`MonitoringEnv::sample_start`] at least `apart_m` (m, in the floor plane) from each of
    /// `others` (a team's earlier members' starts).
    pub(crate) fn sample_start_apart(
        &self,
        rng: &mut SimRng,
        others: &[[f32; 2]],
        apart_m: f32,
    ) -> StartPose {
        let apart = |x: f32, y: f32| others.iter().all(|o| (o[0] - x).hypot(o[1] - y) >= apart_m);
        let task = &self.scene.task;
        let margin = task.start_clearance_m + self.vehicle.footprint_radius_m();
        let (hx, hy) = (self.scene.tank.half_x_m(), self.scene.tank.half_y_m());
        let z_m = self.scene.hold_z_m(self.domain);
        let yaw_rad = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
        // Drawn only when on, so that a scene without it starts as before, bit for bit.
        let near_share = task.start_near_obstacles_fraction;
        if near_share > 0.0
            && rng.random::<f32>() < near_share
            && let Some([x_m, y_m]) = self.sample_near_obstacles(rng, &apart)
        {
            return StartPose {
                x_m,
                y_m,
                z_m,
                yaw_rad,
            };
        }
        for _ in 0..10_000 {
            let x = rng.random_range(-hx..hx);
            let y = rng.random_range(-hy..hy);
            if self.scene.clearance_m([x, y]) >= margin && apart(x, y) {
                return StartPose {
                    x_m: x,
                    y_m: y,
                    z_m,
                    yaw_rad,
                };
            }
        }
        // A crowded scene: fall back to the freest point of a grid (deterministic).
        let mut best = ([0.0, 0.0], f32::NEG_INFINITY);
        for i in 0..=40 {
            for j in 0..=40 {
                let p = [hx * (i as f32 / 20.0 - 1.0), hy * (j as f32 / 20.0 - 1.0)];
                let c = self.scene.clearance_m(p);
                if c > best.1 && apart(p[0], p[1]) {
                    best = (p, c);
                }
            }
        }
        StartPose {
            x_m: best.0[0],
            y_m: best.0[1],
            z_m,
            yaw_rad,
        }
    }

    /// Advances one control period: [`MonitoringEnv::advance`], the domain's sensor, then
    /// [`MonitoringEnv::complete`].
    pub fn step(&mut self, action: Action) -> Result<StepResult> {
        let pending = self.advance(action)?;
        if pending.needs_observation {
            self.sense();
        }
        Ok(self.complete(pending))
    }

    /// The first half of a step: physics, targets, uncertainty, reward and statistics. The
    /// observation waits for the ranges: sense with this env's own sensor ([`step`] does), or
    /// for many envs at once in one batch ([`VecMonitoringEnv`]) and hand them over with
    /// [`MonitoringEnv::set_ranges`], then call [`MonitoringEnv::complete`].
    ///
    /// [`step`]: MonitoringEnv::step
    pub fn advance(&mut self, action: Action) -> Result<PendingStep> {
        let (set_point, action_clamped) = self.begin_advance(action)?;
        let substeps = self.scene.task.physics_substeps;
        let report = self
            .world_mut()
            .expect("begin_advance checked the episode")
            .step(&set_point, substeps);
        Ok(self.finish_advance(report, action_clamped))
    }

    /// The action checked and turned into the controller's set-point (and whether it was
    /// clamped): what precedes the physics of a step. A vector env steps the physics of many
    /// envs together ([`World::step_together`]), then calls [`MonitoringEnv::finish_advance`].
    pub(crate) fn begin_advance(&mut self, action: Action) -> Result<(SetPoint, bool)> {
        if !action.v_m_s.is_finite() || !action.w_rad_s.is_finite() || !action.climb_m_s.is_finite()
        {
            return Err(Error::Action(format!(
                "non-finite action (v = {} m/s, w = {} rad/s, climb = {} m/s) refused; nothing \
                 was simulated",
                action.v_m_s, action.w_rad_s, action.climb_m_s
            )));
        }
        let task = &self.scene.task;
        let (z_low_m, z_high_m) = self.held_height_bounds_m();
        let Some(episode) = self.episode.as_mut() else {
            return Err(Error::State("step called before reset".into()));
        };
        if episode.done {
            return Err(Error::State(
                "the episode is over (terminated or truncated); call reset".into(),
            ));
        }
        let v = action.v_m_s.clamp(0.0, task.v_max_m_s);
        let w = action.w_rad_s.clamp(-task.w_max_rad_s, task.w_max_rad_s);
        let climb_max = task.climb_bound_m_s();
        let climb = action.climb_m_s.clamp(-climb_max, climb_max);
        let action_clamped = v != action.v_m_s || w != action.w_rad_s || climb != action.climb_m_s;
        // The held height's rate as it moves (0 once it stops at a bound), fed forward to the
        // controller.
        let mut held_climb_m_s = 0.0;
        if task.vertical {
            let dt_s = task.control_dt_s();
            // No further than HELD_LEAD_M from the vehicle (which climbs and dives slower under
            // water than in air), so that a long dive does not leave it far behind.
            let z = episode.world.body_state().position.z;
            let held = (episode.hold_z_m + climb * dt_s)
                .max(z - HELD_LEAD_M)
                .min(z + HELD_LEAD_M)
                .clamp(z_low_m, z_high_m);
            held_climb_m_s = (held - episode.hold_z_m) / dt_s;
            episode.hold_z_m = held;
        }
        let set_point = SetPoint {
            v_m_s: v,
            w_rad_s: w,
            hold_z_m: episode.hold_z_m,
            climb_m_s: held_climb_m_s,
        };
        Ok((set_point, action_clamped))
    }

    /// The range (m above the floor) the 3-D task's held height stays in: the vehicle's hull
    /// [`VERTICAL_CLEARANCE_M`] clear of the floor and below the wall top.
    fn held_height_bounds_m(&self) -> (f32, f32) {
        let half_height_m = self.vehicle.body.half_extents_m[2];
        let low = half_height_m + VERTICAL_CLEARANCE_M;
        let high = (self.scene.tank.height_m - half_height_m - VERTICAL_CLEARANCE_M).max(low);
        (low, high)
    }

    /// The rest of a step after its physics: [`MonitoringEnv::finish_advance`], the domain's
    /// sensor, [`MonitoringEnv::complete`] (what [`MonitoringEnv::step`] does after
    /// [`World::step`]).
    pub(crate) fn finish_step(&mut self, report: StepReport, action_clamped: bool) -> StepResult {
        let pending = self.finish_advance(report, action_clamped);
        if pending.needs_observation {
            self.sense();
        }
        self.complete(pending)
    }

    /// The world of the running episode.
    pub(crate) fn world_mut(&mut self) -> Option<&mut World> {
        self.episode.as_mut().map(|e| &mut e.world)
    }

    /// What follows the physics of a step: targets, uncertainty, reward and statistics.
    pub(crate) fn finish_advance(
        &mut self,
        report: StepReport,
        action_clamped: bool,
    ) -> PendingStep {
        let task = &self.scene.task;
        let episode = self
            .episode
            .as_mut()
            .expect("finish_advance follows begin_advance");
        let dt = task.control_dt_s();
        episode.targets.advance(dt);

        let mut reward = 0.0f32;
        let mut error = None;
        self.visits.clear();
        if report.non_finite {
            error = Some(format!(
                "physics blow-up: {} at t = {:.3} s",
                report.non_finite_cause,
                episode.world.time_s()
            ));
        } else {
            let p = episode.world.body_state().position;
            episode.targets.update_uncertainty(
                Vec2::new(p.x, p.y),
                task.vertical.then_some(p.z),
                task.sense_radius_m,
                task.sigma_growth_per_s * dt,
                &mut self.visits,
            );
            for visit in &self.visits {
                reward += task.reward_per_sigma * visit.sigma_before;
            }
        }
        // The footprint's clearance, measured once for the training-only terms that use it.
        let clearance_m = (!report.non_finite
            && (task.near_miss_m > 0.0 || task.clearance_potential_per_m != 0.0))
            .then(|| footprint_clearance_m(&self.scene, &self.vehicle, episode));
        // Training only: the footprint within `near_miss_m` of the geometry ends it as a
        // collision would (the margin inflated).
        let inside = task.near_miss_m > 0.0
            && !report.collided
            && clearance_m.is_some_and(|c| c < task.near_miss_m);
        // Charged on every step inside when it ends the episode (its one step), otherwise on
        // entering only.
        let near_miss = inside && (task.near_miss_ends || !episode.inside_near_miss);
        episode.inside_near_miss = inside;
        if report.collided || near_miss {
            reward += task.collision_reward;
        }
        let terminated = report.collided || report.non_finite || (near_miss && task.near_miss_ends);
        if let (true, Some(c)) = (task.clearance_potential_per_m != 0.0, clearance_m) {
            // Kept at a termination too: a collision's state is charged its nearness, not paid
            // back.
            let next = clearance_potential(task, c);
            reward += next - episode.clearance_potential;
            episode.clearance_potential = next;
        }
        if task.approach_reward_per_m != 0.0 && !report.non_finite {
            // The terminal state's potential is 0: the learner does not bootstrap past it.
            let next = if terminated {
                0.0
            } else {
                approach_potential(task, episode, self.paths.as_deref())
            };
            reward += task.approach_discount * next - episode.potential;
            episode.potential = next;
        }

        let stats = &mut episode.stats;
        if let Some(level) = self.scene.tank.water_level_m {
            let z = episode.world.body_state().position.z;
            let under = z < level;
            if under != episode.under_water {
                stats.crossings += 1;
            }
            episode.under_water = under;
            // Partly immersed: the hull's box straddles the surface.
            if (z - level).abs() < self.vehicle.body.half_extents_m[2] {
                stats.crossing_time_s += dt as f64;
            }
        }
        stats.steps += 1;
        stats.time_s = stats.steps as f64 * dt as f64;
        stats.total_reward += reward as f64;
        stats.collisions += report.collided as u32;
        for (i, s) in episode.targets.sigma.iter().enumerate() {
            stats.sigma_sum[i] += *s as f64;
        }
        for visit in &self.visits {
            let i = visit.target;
            stats.visits[i] += 1;
            stats.first_visit_s[i].get_or_insert(stats.time_s);
            stats.max_revisit_s[i] =
                stats.max_revisit_s[i].max(stats.time_s - stats.last_reset_s[i]);
            stats.last_reset_s[i] = stats.time_s;
        }
        let truncated = !terminated && stats.steps >= task.horizon_steps;
        if terminated || truncated {
            for i in 0..stats.max_revisit_s.len() {
                stats.max_revisit_s[i] =
                    stats.max_revisit_s[i].max(stats.time_s - stats.last_reset_s[i]);
            }
        }
        let (step, time_s) = (stats.steps, stats.time_s);
        episode.done = terminated || truncated;
        PendingStep {
            reward,
            terminated,
            truncated,
            needs_observation: !report.non_finite,
            info: StepInfo {
                step,
                time_s,
                collided: report.collided,
                near_miss,
                contact: report.contact,
                error,
                visits: self.visits.clone(),
                pursued: episode.targets.pursued(),
                action_clamped,
            },
        }
    }

    /// Where the domain's sensor is now (None before the first reset).
    pub fn sensor_pose(&self) -> Option<SensorPose> {
        let body = self.episode.as_ref()?.world.body_state();
        Some(SensorPose {
            position: body.position,
            rotation: body.rotation,
        })
    }

    /// Hands over ranges (m) sensed elsewhere for the current pose, in the beam order of the
    /// sensor of the medium it is in ([`MonitoringEnv::medium_now`]).
    pub fn set_ranges(&mut self, ranges_m: &[f32]) -> Result<()> {
        let medium = self.medium_now();
        let beams = self.sensors.get(medium).sensor.beam_angles_rad().len();
        if ranges_m.len() != beams {
            return Err(Error::State(format!(
                "set_ranges: {} ranges given, the {} sensor has {} beams",
                ranges_m.len(),
                medium,
                beams
            )));
        }
        self.sense_in(medium);
        self.ranges_m.copy_from_slice(ranges_m);
        Ok(())
    }

    /// The second half of a step: the observation from the latest ranges (or, after a physics
    /// blow-up, the last good observation).
    pub fn complete(&mut self, pending: PendingStep) -> StepResult {
        let mut reward = pending.reward;
        let observation = match self.episode.as_mut() {
            Some(episode) if pending.needs_observation => {
                let task = &self.scene.task;
                if task.clearance_reward_per_m != 0.0 {
                    // On this step's scan, so it is the clearance of the state reached.
                    let nearest_m = self.ranges_m.iter().copied().fold(f32::INFINITY, f32::min);
                    let inside_m = (task.clearance_margin_m - nearest_m).max(0.0);
                    let shaping = task.clearance_reward_per_m * inside_m;
                    reward += shaping;
                    episode.stats.total_reward += shaping as f64;
                }
                let sectors = &self.sensors.get(self.sensing).sectors;
                let obs = build_observation(
                    &self.scene,
                    sectors,
                    &self.ranges_m,
                    self.sensing,
                    episode,
                    &self.teammates_m,
                );
                episode.last_observation = obs.clone();
                obs
            }
            Some(episode) => episode.last_observation.clone(),
            None => Observation {
                values: Vec::new(),
                n_targets: 0,
                vertical: false,
                teammates: 0,
            },
        };
        StepResult {
            observation,
            reward,
            terminated: pending.terminated,
            truncated: pending.truncated,
            info: pending.info,
        }
    }

    /// The last observation of the running (or last) episode; an empty one before the first
    /// reset.
    pub fn last_observation(&self) -> &Observation {
        static NONE: Observation = Observation {
            values: Vec::new(),
            n_targets: 0,
            vertical: false,
            teammates: 0,
        };
        self.episode.as_ref().map_or(&NONE, |e| &e.last_observation)
    }

    /// The other running vehicles' centres (m) a team last gave this env (empty alone).
    pub fn teammates_m(&self) -> &[Vec3] {
        &self.teammates_m
    }

    /// The running episode's targets, to share their uncertainty across a team.
    pub(crate) fn targets_mut(&mut self) -> Option<&mut TargetSet> {
        self.episode.as_mut().map(|e| &mut e.targets)
    }

    /// The other vehicles' hulls (centre, rotation, half sizes, m) this env's sensor sees from
    /// now on (a team's).
    pub(crate) fn set_other_hulls(
        &mut self,
        hulls: impl IntoIterator<Item = (Vec3, Quat, [f32; 3])>,
    ) {
        self.teammates_m.clear();
        let teammates = &mut self.teammates_m;
        self.ray_scene
            .set_movers(hulls.into_iter().inspect(|(p, _, _)| teammates.push(*p)));
    }

    /// Runs the sensor of the medium the vehicle is in at the current pose into the range
    /// buffer.
    pub(crate) fn sense(&mut self) {
        if let Some(pose) = self.sensor_pose() {
            self.sense_in(self.scene.medium_at(self.domain, pose.position.z));
            self.sensors
                .get(self.sensing)
                .sensor
                .sense(&self.ray_scene, &pose, &mut self.ranges_m);
        }
    }

    /// Re-runs the sensor at the current pose and returns the ranges (m); for benchmarks and
    /// tools. Empty before the first reset.
    pub fn rescan(&mut self) -> &[f32] {
        if self.episode.is_none() {
            return &[];
        }
        self.sense();
        &self.ranges_m
    }
}

/// The observation vector from the episode's state and the latest ranges (see the module docs).
fn build_observation(
    scene: &Scene,
    sectors: &SectorMap,
    ranges_m: &[f32],
    sensing: Domain,
    episode: &mut Episode,
    teammates_m: &[Vec3],
) -> Observation {
    let task = &scene.task;
    let body = episode.world.body_state();
    let n = episode.targets.targets.len();
    let mut values = Vec::with_capacity(Observation::len_for_task(n, task));
    let (yaw, _, _) = body.rotation.to_euler(EulerRot::ZYX);
    let (sin_yaw, cos_yaw) = yaw.sin_cos();
    let forward = body.linvel_m_s.x * cos_yaw + body.linvel_m_s.y * sin_yaw;
    let yaw_rate = (body.rotation.inverse() * body.angvel_rad_s).z;
    values.extend_from_slice(&[
        body.position.x / scene.tank.half_x_m(),
        body.position.y / scene.tank.half_y_m(),
        cos_yaw,
        sin_yaw,
        forward / task.v_max_m_s,
        yaw_rate / task.w_max_rad_s,
    ]);
    let pursued = episode.targets.pursued();
    let noise = (task.target_position_noise_m > 0.0)
        .then(|| Normal::new(0.0f32, task.target_position_noise_m).ok())
        .flatten();
    let me = Vec2::new(body.position.x, body.position.y);
    let dt_s = task.control_dt_s();
    let first_observation = episode.last_seen_m.is_empty();
    for (i, t) in episode.targets.targets.iter().enumerate() {
        let mut seen = t.position_m;
        if let Some(noise) = &noise {
            seen += Vec2::new(
                noise.sample(&mut episode.observation_rng),
                noise.sample(&mut episode.observation_rng),
            );
        }
        let d = seen - me;
        let bearing = d.y.atan2(d.x) - yaw;
        let (sin_b, cos_b) = bearing.sin_cos();
        let velocity = if first_observation {
            episode.last_seen_m.push(seen);
            Vec2::ZERO
        } else {
            let before = std::mem::replace(&mut episode.last_seen_m[i], seen);
            (seen - before) / dt_s
        };
        values.extend_from_slice(&[
            d.length() / task.common_max_range_m,
            cos_b,
            sin_b,
            episode.targets.sigma[i],
            if i == pursued { 1.0 } else { 0.0 },
            (velocity.x * cos_yaw + velocity.y * sin_yaw) / task.v_max_m_s,
            (velocity.y * cos_yaw - velocity.x * sin_yaw) / task.v_max_m_s,
        ]);
    }
    let start = values.len();
    values.resize(start + task.range_sectors, 1.0);
    sectors.reduce(ranges_m, task.common_max_range_m, &mut values[start..]);
    if task.vertical {
        let height_m = scene.tank.height_m;
        let z = body.position.z;
        values.extend_from_slice(&[
            z / height_m,
            (z - scene.water.surface_z_m) / height_m,
            body.linvel_m_s.z / task.climb_max_m_s,
            if sensing == Domain::Water { 1.0 } else { 0.0 },
        ]);
        for t in &episode.targets.targets {
            let dz = t.height_m.map_or(0.0, |h| h - z);
            values.push(dz / task.common_max_range_m);
        }
    }
    let slots = task.teammate_slots();
    if slots > 0 {
        // Nearest first; the slots of vehicles out of their episode read 0.
        let mut others: Vec<(f32, f32)> = teammates_m
            .iter()
            .map(|p| {
                let d = Vec2::new(p.x, p.y) - me;
                (d.length(), d.y.atan2(d.x) - yaw)
            })
            .collect();
        others.sort_by(|a, b| a.0.total_cmp(&b.0));
        for k in 0..slots {
            match others.get(k) {
                Some(&(range_m, bearing)) => {
                    let (sin_b, cos_b) = bearing.sin_cos();
                    values.extend_from_slice(&[
                        1.0,
                        range_m / task.common_max_range_m,
                        cos_b,
                        sin_b,
                    ]);
                }
                None => values.extend_from_slice(&[0.0; Observation::TEAMMATE_LEN]),
            }
        }
    }
    Observation {
        values,
        n_targets: n,
        vertical: task.vertical,
        teammates: slots,
    }
}

/// The clearance (m) of the vehicle's footprint circle from the scene's walls and obstacles
/// (negative once it overlaps them).
fn footprint_clearance_m(scene: &Scene, vehicle: &VehicleParams, episode: &Episode) -> f32 {
    let p = episode.world.body_state().position;
    scene.clearance_m([p.x, p.y]) - vehicle.footprint_radius_m()
}

/// `task.clearance_potential_per_m`'s potential at a footprint clearance of `clearance_m`:
/// minus the rate times the metres by which it is inside the margin.
fn clearance_potential(task: &crate::scene::TaskConfig, clearance_m: f32) -> f32 {
    -task.clearance_potential_per_m * (task.clearance_potential_margin_m - clearance_m).max(0.0)
}

/// The approach shaping's potential: minus `approach_reward_per_m` times the distance (m) from
/// the vehicle to the target pursued now: in the floor plane (along the free paths of `paths`
/// where given, else straight), and in 3-D in the 3-D task.
fn approach_potential(
    task: &crate::scene::TaskConfig,
    episode: &Episode,
    paths: Option<&PathLengths>,
) -> f32 {
    let p = episode.world.body_state().position;
    let t = &episode.targets.targets[episode.targets.pursued()];
    let at = Vec2::new(p.x, p.y);
    let planar_m = match paths {
        Some(paths) => paths.length_m(at, t.position_m),
        None => t.position_m.distance(at),
    };
    // In the 3-D task a visit is within reach in 3-D, so the approach is measured so too
    // (planar, it would reward arriving under or over a target as much as at it).
    let distance_m = match (task.vertical, t.height_m) {
        (true, Some(h)) => planar_m.hypot(h - p.z),
        _ => planar_m,
    };
    -task.approach_reward_per_m * distance_m
}

/// The water domain's view of an observation taken in air: what a policy trained in air on
/// LiDAR sees once the sonar's narrower fan fills fewer range sectors (used to train and test
/// for the crossing).
/// `observation` with the range sectors the sonar does not fill reading 1.0, as under water.
pub fn narrow_view(observation: &Observation, sonar_sectors: &[bool]) -> Observation {
    let mut view = observation.clone();
    let start = Observation::len_for(observation.n_targets, 0);
    for (v, &seen) in view.values[start..].iter_mut().zip(sonar_sectors) {
        if !seen {
            *v = 1.0;
        }
    }
    view
}

/// Which range sectors the water domain's sensor fills in `scene` (the others read 1.0 under
/// water).
pub fn sonar_sectors(scene: &Scene, vehicle: &VehicleParams) -> Vec<bool> {
    let env = MonitoringEnv::new(scene.clone(), Domain::Water, vehicle.clone());
    let n = scene.task.range_sectors;
    let map = SectorMap::new(env.beam_angles_rad(), n);
    let mut seen = vec![false; n];
    for beam in 0..map.n_beams() {
        seen[map.sector_of_beam(beam)] = true;
    }
    seen
}

/// The sensors of a batch env and its reused buffers: every sensing pose of a step, in one
/// sensor call per medium ([`BulkSensors`], on the CPU's cores or a GPU).
pub(crate) struct BatchSensing {
    sensors: BulkSensors,
    poses: Vec<SensorPose>,
    movers: PoseMovers,
    ranges_m: Vec<f32>,
}

impl BatchSensing {
    pub(crate) fn new(scene: &Scene, backend: BackendChoice) -> Result<BatchSensing> {
        Ok(BatchSensing {
            sensors: BulkSensors::new(scene, backend, SensorConfig::paper(0))?,
            poses: Vec::new(),
            movers: PoseMovers::new(),
            ranges_m: Vec::new(),
        })
    }

    /// The sensor back end, in words.
    pub(crate) fn description(&self) -> &str {
        self.sensors.description()
    }

    /// Senses every `(key, pose, medium)` of `to_sense`, one call per medium (LiDAR scans in
    /// air, sonar first returns under water), and hands each key its ranges (`deliver`). With
    /// `movers_of`, pose `key` meets only the moving boxes `movers_of(key, ..)` pushes (one
    /// [`PoseMovers::push_pose`]); without, the sensors' shared ones. The environments' LiDAR
    /// is exact (no noise), so the noise key's pose ids play no part.
    pub(crate) fn sense<K: Copy>(
        &mut self,
        to_sense: &[(K, SensorPose, Domain)],
        movers_of: Option<&dyn Fn(K, &mut PoseMovers)>,
        mut deliver: impl FnMut(K, &[f32]) -> Result<()>,
    ) -> Result<()> {
        for medium in [Domain::Air, Domain::Water] {
            self.poses.clear();
            self.movers.clear();
            for &(key, pose, _) in to_sense.iter().filter(|s| s.2 == medium) {
                self.poses.push(pose);
                if let Some(f) = movers_of {
                    f(key, &mut self.movers);
                }
            }
            if self.poses.is_empty() {
                continue;
            }
            let config = self.sensors.config();
            let beams = match medium {
                Domain::Air => config.lidar.beams,
                Domain::Water => config.sonar.beams,
            };
            let (poses, out, sensors) = (&self.poses, &mut self.ranges_m, &mut self.sensors);
            out.resize(poses.len() * beams, 0.0);
            let movers = movers_of.map(|_| &self.movers);
            match (medium, movers) {
                (Domain::Air, None) => sensors.lidar_scans(poses, 0, out)?,
                (Domain::Air, Some(m)) => sensors.lidar_scans_with_movers(poses, m, 0, out)?,
                (Domain::Water, None) => sensors.sonar_first_returns(poses, out)?,
                (Domain::Water, Some(m)) => {
                    sensors.sonar_first_returns_with_movers(poses, m, out)?
                }
            }
            let keys = to_sense.iter().filter(|s| s.2 == medium).map(|s| s.0);
            for (k, key) in keys.enumerate() {
                deliver(key, &self.ranges_m[k * beams..(k + 1) * beams])?;
            }
        }
        Ok(())
    }
}

/// Several environments of one scene and domain stepped together, their sensing done in one
/// batch through [`BulkSensors`] (on the CPU's cores or a GPU): physics for every env, then one
/// sensor call for all their poses, then every observation.
pub struct VecMonitoringEnv {
    envs: Vec<MonitoringEnv>,
    sensing: BatchSensing,
}

impl VecMonitoringEnv {
    pub fn new(
        scene: Scene,
        domain: Domain,
        vehicle: VehicleParams,
        n_envs: usize,
        backend: BackendChoice,
    ) -> Result<VecMonitoringEnv> {
        if n_envs == 0 {
            return Err(Error::State(
                "a vector environment needs at least one env".into(),
            ));
        }
        let sensing = BatchSensing::new(&scene, backend)?;
        let envs = (0..n_envs)
            .map(|_| MonitoringEnv::new(scene.clone(), domain, vehicle.clone()))
            .collect();
        Ok(VecMonitoringEnv { envs, sensing })
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    pub fn envs(&self) -> &[MonitoringEnv] {
        &self.envs
    }

    /// The sensor back end, in words.
    pub fn backend_description(&self) -> &str {
        self.sensing.description()
    }

    /// Resets env i with `seeds[i]`.
    pub fn reset(&mut self, seeds: &[u64]) -> Result<Vec<Observation>> {
        if seeds.len() != self.envs.len() {
            return Err(Error::State(format!(
                "reset: {} seeds for {} envs",
                seeds.len(),
                self.envs.len()
            )));
        }
        Ok(self
            .envs
            .iter_mut()
            .zip(seeds)
            .map(|(e, s)| e.reset(*s))
            .collect())
    }

    /// Steps env i with `actions[i]`; an env whose episode is over, or whose action is refused,
    /// gets its error in its slot and the others go on.
    pub fn step(&mut self, actions: &[Action]) -> Result<Vec<Result<StepResult>>> {
        if actions.len() != self.envs.len() {
            return Err(Error::State(format!(
                "step: {} actions for {} envs",
                actions.len(),
                self.envs.len()
            )));
        }
        let pending: Vec<Result<PendingStep>> = self
            .envs
            .iter_mut()
            .zip(actions)
            .map(|(e, a)| e.advance(*a))
            .collect();
        // Each sensing env's pose and the medium its sensor is in, once; then one sensor call
        // per medium for the envs in it (in a one-medium scene, all of them in the domain's).
        let mut to_sense = Vec::with_capacity(self.envs.len());
        for (i, p) in pending.iter().enumerate() {
            if let Ok(p) = p
                && p.needs_observation()
                && let Some(pose) = self.envs[i].sensor_pose()
            {
                let env = &self.envs[i];
                to_sense.push((
                    i,
                    pose,
                    env.scene().medium_at(env.domain(), pose.position.z),
                ));
            }
        }
        let envs = &mut self.envs;
        self.sensing
            .sense(&to_sense, None, |i, ranges| envs[i].set_ranges(ranges))?;
        Ok(self
            .envs
            .iter_mut()
            .zip(pending)
            .map(|(e, p)| p.map(|p| e.complete(p)))
            .collect())
    }
}
