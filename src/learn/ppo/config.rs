//! PPO's settings ([`PpoConfig`]): a recipe file (TOML, any subset) or flags. The defaults are
//! CleanRL's `ppo_continuous_action.py` where they carry over (gamma, lambda, clip, value
//! weight, lr, gradient norm), with the rollout widened to many envs and, as for massively
//! parallel PPO (Rudin et al. 2021), few passes over big batches: 2 epochs of 4 minibatches
//! learned as well as 4 of 8 on Env 1 and Env 2 in a million steps, at 1.6 times the speed
//! (docs/ppo.md).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::scene::{DEFAULT_POTENTIAL_MARGIN_M, DEFAULT_START_NEAR_OBSTACLES_M};

// The settings added after runs were recorded are written only when set, so that those
// runs' files read and write as they did.
fn is_no_ramp(steps: &[u64; 2]) -> bool {
    *steps == [0, 0]
}

fn is_true(value: &bool) -> bool {
    *value
}

fn is_zero(value: &f32) -> bool {
    *value == 0.0
}

/// `approach_geodesic_clearance_m` unless set: the task's default.
fn is_default_potential_margin(value: &f32) -> bool {
    *value == DEFAULT_POTENTIAL_MARGIN_M
}

fn is_default_start_min(value: &f32) -> bool {
    *value == DEFAULT_START_NEAR_OBSTACLES_M[0]
}

fn is_default_start_max(value: &f32) -> bool {
    *value == DEFAULT_START_NEAR_OBSTACLES_M[1]
}

fn is_default_geodesic_clearance(value: &f32) -> bool {
    *value == crate::path_length::DEFAULT_CLEARANCE_M
}

/// The most control steps a PPO network's input may stack (`observation_frames`).
pub const MAX_OBSERVATION_FRAMES: usize = 8;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Environments stepped together (the native vector env, shared tanks).
    pub envs: usize,
    /// Steps per env in one rollout; a rollout is `envs * rollout_steps` transitions.
    pub rollout_steps: usize,
    /// Passes over each rollout.
    pub epochs: usize,
    /// Minibatches per pass.
    pub minibatches: usize,
    pub gamma: f32,
    /// GAE's lambda.
    pub gae_lambda: f32,
    /// epsilon of the clipped surrogate: the ratio is held in [1 - eps, 1 + eps].
    pub clip: f32,
    /// Weight of the value loss.
    pub value_coef: f32,
    /// Weight of the entropy bonus.
    pub entropy_coef: f32,
    /// Weight of a symmetry term on the actor (Yu, Turk and Liu 2018): the squared difference
    /// between its output and its mirrored output on the tank reflected in its x axis, so the
    /// policy steers both ways alike (0 = off; a prior on the policy, not a teacher).
    pub mirror_coef: f32,
    /// Adam's step size, annealed linearly to 0 over the run when `anneal_lr`.
    pub lr: f64,
    pub anneal_lr: bool,
    /// Each parameter tensor's gradient is clipped to this norm (burn clips per tensor).
    pub max_grad_norm: f32,
    /// Advantages normalised to mean 0, std 1 in each minibatch.
    pub normalize_advantages: bool,
    /// Rewards divided by the running standard deviation of the discounted return (as
    /// Gymnasium's NormalizeReward), so the value targets keep one scale whatever the task's.
    pub normalize_rewards: bool,
    /// Scaled rewards are held in `[-reward_clip, reward_clip]` (Gymnasium's and SB3's 10;
    /// 0 = not clipped). A clip caps the collision penalty: at a return spread of about 17,
    /// a -300 penalty scales to -18 and is clipped to -10.
    pub reward_clip: f32,
    /// Hidden width of the actor and the critic (two layers each).
    pub hidden: usize,
    /// Control steps per episode (shorter than the evaluation's 5000, for more starts).
    pub episode_steps: u32,
    /// Worker threads of the vector env (0: one per core).
    pub threads: usize,
    pub seed: u64,
    /// Training-only shaping: reward per metre of progress towards the target the task flags
    /// as pursued (the highest sigma), potential-based for this run's `gamma` (the scene's
    /// `task.approach_reward_per_m`; 0 = the task's reward alone; evaluation never shapes).
    pub approach_reward_per_m: f32,
    /// The discount of the approach shaping's potential (`gamma Phi(s') - Phi(s)`); None: this
    /// run's `gamma`, for which the shaping provably leaves the optimal policy alone (Ng et
    /// al. 1999). Below 1 it also pays `(1 - discount) * approach_reward_per_m * distance`
    /// for every step spent far from the target, which a cautious learner can settle for;
    /// 1 pays progress only.
    pub approach_discount: Option<f32>,
    /// Training-only: the reward on a collision in place of the scene's
    /// `task.collision_reward` (None: the scene's; the episode terminates either way).
    pub collision_reward: Option<f32>,
    /// Training-only curriculum on the collision penalty: the reward on a collision (and on a
    /// near miss) moves linearly from `collision_reward` to this over `collision_ramp_env_steps`
    /// (None: held at `collision_reward` throughout). A mild penalty first lets the policy
    /// learn to visit; the harsh one then prices the collisions it still makes (from the
    /// start, a harsh penalty is learned as keeping still: recipes M3, N3 in docs/ppo.md).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub collision_reward_final: Option<f32>,
    /// The env steps `[start, end]` of the run over which the collision reward ramps (before
    /// `start`: `collision_reward`; from `end`: `collision_reward_final`).
    #[serde(skip_serializing_if = "is_no_ramp")]
    pub collision_ramp_env_steps: [u64; 2],
    /// Training-only shaping: reward per metre by which the sensor's nearest reading is inside
    /// `clearance_margin_m`, each step (negative to penalise closeness; 0 = off). The LiDAR's
    /// reading, in narrowed envs too: the task's own state, not what the policy sees.
    pub clearance_reward_per_m: f32,
    /// The clearance (m, from the sensor) inside which `clearance_reward_per_m` applies.
    pub clearance_margin_m: f32,
    /// Training-only: `task.clearance_potential_per_m`, a repulsive potential-based shaping:
    /// each step pays the change of `-rate * max(0, margin - footprint clearance)` (the
    /// scene's geometry), so coming close costs at once and leaving pays it back. 0 keeps the
    /// scene's (off in the built-in scenes).
    #[serde(skip_serializing_if = "is_zero")]
    pub clearance_potential_per_m: f32,
    /// With `clearance_potential_per_m`: the footprint clearance (m) inside which it acts.
    #[serde(skip_serializing_if = "is_default_potential_margin")]
    pub clearance_potential_margin_m: f32,
    /// Training-only: `task.start_near_obstacles_fraction`, the share of training episodes
    /// that start at rest near an obstacle (its footprint clearance within
    /// `start_near_obstacles_min_m` to `_max_m`), so that the states round a riser are met often. 0 keeps the
    /// scene's (off in the built-in scenes).
    #[serde(skip_serializing_if = "is_zero")]
    pub start_near_obstacles_fraction: f32,
    /// With `start_near_obstacles_fraction`: the footprint clearance band's low end (m).
    #[serde(skip_serializing_if = "is_default_start_min")]
    pub start_near_obstacles_min_m: f32,
    /// With `start_near_obstacles_fraction`: the footprint clearance band's high end (m).
    #[serde(skip_serializing_if = "is_default_start_max")]
    pub start_near_obstacles_max_m: f32,
    /// Training-only: `task.near_miss_m`, the collision margin inflated (m; 0 = off): an
    /// episode whose footprint comes this close to the geometry ends as a collision does.
    pub near_miss_m: f32,
    /// Training-only: `task.near_miss_ends`. False: a near miss charges the collision's
    /// penalty once, on entering the margin, and the episode goes on, so the policy also
    /// learns to leave the margin (true: it ends there, and nothing is learned inside).
    #[serde(skip_serializing_if = "is_true")]
    pub near_miss_ends: bool,
    /// Training-only: `task.approach_geodesic`. The approach shaping's progress is measured
    /// along the shortest path that keeps the footprint `approach_geodesic_clearance_m` clear
    /// of the obstacles ([`crate::path_length`]), so it pays for going round a riser, not for
    /// driving into it.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub approach_geodesic: bool,
    /// With `approach_geodesic`: the clearance (m) beyond the footprint the paths keep.
    #[serde(skip_serializing_if = "is_default_geodesic_clearance")]
    pub approach_geodesic_clearance_m: f32,
    /// Training and acting: each env's range sectors are filled from a memory of the returns
    /// of the last this many seconds (0: none), placed in the world frame by the
    /// observation's own pose ([`crate::agents::range_memory`], 5 m reach, the nearer of what
    /// is seen and remembered): under water the sonar shows only what is ahead, and a riser
    /// beside the vehicle would read "nothing there". The policy file records it, so the
    /// policy acts with the same memory wherever it is loaded.
    #[serde(skip_serializing_if = "is_zero")]
    pub range_memory_s: f32,
    /// Share of the envs (in each scene) whose observation shows only the range sectors the
    /// water domain's sonar fills, the rest reading 1.0 as under water: the sonar's narrower
    /// view seen in air, so a policy trained in air can run on sonar zero-shot.
    pub narrow_view_fraction: f32,
    /// The networks see the inputs of this many control steps side by side, newest first
    /// (observation stacking, [`crate::agents::frame_stack::FrameStack`]; 1: the step's own):
    /// how a sector's reading changes from step to step places a riser within the sector.
    #[serde(skip_serializing_if = "crate::agents::frame_stack::is_one_frame")]
    pub observation_frames: usize,
    /// Keep the targets' observed velocities in the networks' input (DSAC's
    /// `target_velocity`); off, the networks see the paper's positions-only input.
    pub target_velocity: bool,
    /// How the range sectors reach the networks (DSAC's `sector_scale`: `linear`, or `sqrt`,
    /// which spreads the near readings that decide a collision over more of [0, 1]).
    pub sector_scale: crate::agents::dsac::SectorScale,
    /// PPO-Lagrangian (Ray, Achiam and Amodei 2019, Safety Gym): the collisions per training
    /// episode the policy may have, as a constraint rather than a fixed penalty (None: off).
    /// A second critic learns the collision cost (1 on the step that collides), the actor
    /// follows `(A_reward - lambda A_cost) / (1 + lambda)` of the two advantages, each
    /// normalised, and the multiplier lambda rises while the run's episodes collide more
    /// often than the limit and falls (to 0 at least) while they collide less. The task's
    /// `collision_reward` (or this config's) still applies on top.
    pub collision_limit: Option<f32>,
    /// lambda's step per iteration per unit of (collision share - limit); the share is that
    /// of the iteration's ended episodes.
    pub lagrange_lr: f32,
    /// lambda at the start of a run.
    pub lagrange_init: f32,
    /// Collect the next rollout while the update learns from this one (the rollout then acts
    /// with the weights of one update before, as Sample Factory's and async PPO's do: the
    /// clipped ratio is taken against the weights that acted). Off, every rollout acts with
    /// the newest weights.
    pub overlap_update: bool,
    /// Vehicles per team (the scenes' `task.vehicles`): the envs are then teams of this many
    /// vehicles sharing their targets in one tank, and one actor and one critic act for every
    /// vehicle, each on its own observation (shared parameters). `envs` counts vehicles, a
    /// multiple of this in each scene.
    pub vehicles: u32,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            envs: 256,
            rollout_steps: 64,
            epochs: 2,
            minibatches: 4,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            value_coef: 0.5,
            entropy_coef: 0.0,
            mirror_coef: 0.0,
            lr: 3e-4,
            anneal_lr: true,
            max_grad_norm: 0.5,
            normalize_advantages: true,
            normalize_rewards: true,
            reward_clip: 10.0,
            hidden: 64,
            episode_steps: 1000,
            threads: 0,
            seed: 0,
            approach_reward_per_m: 2.0,
            approach_discount: None,
            vehicles: 1,
            collision_reward: None,
            collision_reward_final: None,
            collision_ramp_env_steps: [0, 0],
            clearance_reward_per_m: 0.0,
            clearance_margin_m: 1.0,
            clearance_potential_per_m: 0.0,
            clearance_potential_margin_m: DEFAULT_POTENTIAL_MARGIN_M,
            start_near_obstacles_fraction: 0.0,
            start_near_obstacles_min_m: DEFAULT_START_NEAR_OBSTACLES_M[0],
            start_near_obstacles_max_m: DEFAULT_START_NEAR_OBSTACLES_M[1],
            near_miss_m: 0.0,
            near_miss_ends: true,
            approach_geodesic: false,
            range_memory_s: 0.0,
            approach_geodesic_clearance_m: crate::path_length::DEFAULT_CLEARANCE_M,
            narrow_view_fraction: 0.5,
            observation_frames: 1,
            target_velocity: false,
            sector_scale: crate::agents::dsac::SectorScale::Linear,
            collision_limit: None,
            lagrange_lr: 0.2,
            lagrange_init: 0.0,
            overlap_update: false,
        }
    }
}

impl PpoConfig {
    pub fn from_toml_str(text: &str, origin: &str) -> Result<PpoConfig> {
        let config: PpoConfig = crate::config::parse_settings(text, origin)?;
        config.validate(origin)?;
        Ok(config)
    }

    /// The settings of a recipe file (any subset, the rest the defaults), or the defaults.
    pub fn from_file(path: Option<&std::path::Path>) -> Result<PpoConfig> {
        match path {
            Some(path) => {
                let text = crate::config::read_text(path)?;
                PpoConfig::from_toml_str(&text, &path.display().to_string())
            }
            None => Ok(PpoConfig::default()),
        }
    }

    /// The envs these settings make ([`crate::learn::vector_envs::Envs`]).
    pub(crate) fn env_settings(&self) -> crate::learn::vector_envs::EnvSettings {
        crate::learn::vector_envs::EnvSettings {
            learner: "ppo",
            envs: self.envs,
            episode_steps: Some(self.episode_steps),
            approach_reward_per_m: Some(self.approach_reward_per_m),
            collision_reward: self.collision_reward,
            clearance_reward_per_m: Some(self.clearance_reward_per_m),
            clearance_margin_m: Some(self.clearance_margin_m),
            clearance_potential: (self.clearance_potential_per_m != 0.0).then_some((
                self.clearance_potential_per_m,
                self.clearance_potential_margin_m,
            )),
            start_near_obstacles: (self.start_near_obstacles_fraction != 0.0).then_some((
                self.start_near_obstacles_fraction,
                [
                    self.start_near_obstacles_min_m,
                    self.start_near_obstacles_max_m,
                ],
            )),
            near_miss_m: Some(self.near_miss_m),
            near_miss_ends: Some(self.near_miss_ends),
            approach_geodesic: Some((self.approach_geodesic, self.approach_geodesic_clearance_m)),
            gamma: self.gamma,
            approach_discount: self.approach_discount,
            threads: self.threads,
            narrow_view_fraction: self.narrow_view_fraction,
            vehicles: Some(self.vehicles),
        }
    }

    /// What the ramp adds to the env's collision reward once `env_steps` steps are done (0
    /// without `collision_reward_final`).
    pub fn collision_ramp_extra(&self, env_steps: u64) -> f32 {
        let (Some(first), Some(last)) = (self.collision_reward, self.collision_reward_final) else {
            return 0.0;
        };
        let [start, end] = self.collision_ramp_env_steps;
        let along = if env_steps >= end {
            1.0
        } else if env_steps <= start {
            0.0
        } else {
            (env_steps - start) as f64 / (end - start) as f64
        };
        (along * (last - first) as f64) as f32
    }

    /// Transitions in one rollout.
    pub fn batch_size(&self) -> usize {
        self.envs * self.rollout_steps
    }

    pub fn validate(&self, origin: &str) -> Result<()> {
        let bad = |field: &str, message: String| {
            Err(Error::Invalid {
                origin: origin.into(),
                field: field.into(),
                message,
            })
        };
        for (field, value) in [
            ("envs", self.envs),
            ("rollout_steps", self.rollout_steps),
            ("epochs", self.epochs),
            ("minibatches", self.minibatches),
            ("hidden", self.hidden),
            ("episode_steps", self.episode_steps as usize),
        ] {
            if value == 0 {
                return bad(field, "must be at least 1".into());
            }
        }
        if !(1..=crate::scene::MAX_VEHICLES).contains(&self.vehicles) {
            return bad(
                "vehicles",
                format!(
                    "must be between 1 and {} (got {})",
                    crate::scene::MAX_VEHICLES,
                    self.vehicles
                ),
            );
        }
        if self.envs % self.vehicles as usize != 0 {
            return bad(
                "envs",
                format!(
                    "{} envs are not whole teams of {} vehicles (a multiple of `vehicles`)",
                    self.envs, self.vehicles
                ),
            );
        }
        if self.minibatches > self.batch_size() {
            return bad(
                "minibatches",
                format!(
                    "{} minibatches of a rollout of {} transitions (envs x rollout_steps)",
                    self.minibatches,
                    self.batch_size()
                ),
            );
        }
        for (field, value) in [
            ("gamma", self.gamma),
            ("gae_lambda", self.gae_lambda),
            ("approach_discount", self.approach_discount.unwrap_or(0.0)),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return bad(field, format!("{value} is outside [0, 1]"));
            }
        }
        for (field, value) in [
            ("clip", self.clip),
            ("value_coef", self.value_coef),
            ("entropy_coef", self.entropy_coef),
            ("mirror_coef", self.mirror_coef),
            ("max_grad_norm", self.max_grad_norm),
            ("reward_clip", self.reward_clip),
            ("collision_limit", self.collision_limit.unwrap_or(0.0)),
            ("lagrange_lr", self.lagrange_lr),
            ("lagrange_init", self.lagrange_init),
            (
                "clearance_potential_margin_m",
                self.clearance_potential_margin_m,
            ),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return bad(field, format!("{value} is not a finite number >= 0"));
            }
        }
        for (field, value) in [
            ("approach_reward_per_m", self.approach_reward_per_m),
            ("collision_reward", self.collision_reward.unwrap_or(0.0)),
            ("clearance_reward_per_m", self.clearance_reward_per_m),
            ("clearance_potential_per_m", self.clearance_potential_per_m),
        ] {
            if !value.is_finite() {
                return bad(field, format!("{value} is not a finite number"));
            }
        }
        if let Some(last) = self.collision_reward_final {
            if !last.is_finite() {
                return bad(
                    "collision_reward_final",
                    format!("{last} is not a finite number"),
                );
            }
            if self.collision_reward.is_none() {
                return bad(
                    "collision_reward_final",
                    "the ramp starts from `collision_reward`, which is not set".into(),
                );
            }
            if !self.near_miss_ends {
                // The ramp is added where episodes ended; a near miss that goes on would keep
                // the first penalty while the collisions took the ramped one.
                return bad(
                    "collision_reward_final",
                    "the ramp applies to near misses that end the episode; it cannot be combined with `near_miss_ends = false`".into(),
                );
            }
            let [start, end] = self.collision_ramp_env_steps;
            if start > end {
                return bad(
                    "collision_ramp_env_steps",
                    format!("starts at {start} env steps, after its end at {end}"),
                );
            }
        }
        if !(self.clearance_margin_m.is_finite() && self.clearance_margin_m >= 0.0) {
            return bad(
                "clearance_margin_m",
                format!("{} is not a finite number >= 0", self.clearance_margin_m),
            );
        }
        if !(0.0..=1.0).contains(&self.start_near_obstacles_fraction) {
            return bad(
                "start_near_obstacles_fraction",
                format!(
                    "{} is not between 0 and 1",
                    self.start_near_obstacles_fraction
                ),
            );
        }
        let (low_m, high_m) = (
            self.start_near_obstacles_min_m,
            self.start_near_obstacles_max_m,
        );
        if !(low_m.is_finite() && low_m >= 0.0) {
            return bad(
                "start_near_obstacles_min_m",
                format!("{low_m} is not a finite number >= 0"),
            );
        }
        if !(high_m.is_finite() && high_m > low_m) {
            return bad(
                "start_near_obstacles_max_m",
                format!(
                    "{high_m} is not a finite number above start_near_obstacles_min_m ({low_m})"
                ),
            );
        }
        if !(self.near_miss_m.is_finite() && self.near_miss_m >= 0.0) {
            return bad(
                "near_miss_m",
                format!("{} is not a finite number >= 0", self.near_miss_m),
            );
        }
        if !(self.approach_geodesic_clearance_m.is_finite()
            && self.approach_geodesic_clearance_m >= 0.0)
        {
            return bad(
                "approach_geodesic_clearance_m",
                format!(
                    "{} is not a finite number >= 0",
                    self.approach_geodesic_clearance_m
                ),
            );
        }
        if !(self.range_memory_s.is_finite() && (0.0..=1e4).contains(&self.range_memory_s)) {
            return bad(
                "range_memory_s",
                format!(
                    "{} is not a number of seconds in [0, 10000]",
                    self.range_memory_s
                ),
            );
        }
        if !(1..=MAX_OBSERVATION_FRAMES).contains(&self.observation_frames) {
            return bad(
                "observation_frames",
                format!(
                    "{} is not between 1 and {MAX_OBSERVATION_FRAMES}",
                    self.observation_frames
                ),
            );
        }
        if !(0.0..=1.0).contains(&self.narrow_view_fraction) {
            return bad(
                "narrow_view_fraction",
                format!("{} is outside [0, 1]", self.narrow_view_fraction),
            );
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", format!("{} is not a finite number > 0", self.lr));
        }
        Ok(())
    }
}
