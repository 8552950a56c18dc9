//! The settings a DSAC network is made with ([`DsacConfig`]): what the actor sees and corrects
//! (read back by the policy that acts with it) and the recipe it was trained with. They are
//! saved in every checkpoint's and policy's `state.json`, so one type serves both sides: acting
//! reads the input settings, learning ([`crate::learn::dsac`]) the rest.

use serde::{Deserialize, Serialize};

use std::path::Path;

use super::{Residual, SectorScale, TargetOrder};
use crate::agents::range_memory::{RangeMemory, RangeMemoryFill};
use crate::error::{Error, Result};
use crate::scene::TaskConfig;

/// Every setting of a DSAC run (`huauv train --config FILE`, or flags). Defaults are the
/// paper's where it gives them (N = 64, Adam, lr 1e-3, batch 256) and the reference code's
/// otherwise (gamma 0.99, soft update 5e-3, buffer 1e6), but for the hidden width: 128, not
/// the reference code's 256, for about twice the updates per minute on a CPU core, which beat
/// Bug2 sooner (docs/experiments.md, "A smaller network"). The training recipe around them is
/// the one that beat Bug2 here: through the safety guard, half an update per environment
/// step, 2000-step episodes, and a shaping reward of 2 per metre of progress towards the
/// pursued target.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DsacConfig {
    /// Width of both hidden layers of every network.
    pub hidden: usize,
    /// Quantiles per critic (N).
    pub quantiles: usize,
    /// `fixed`: the midpoints of N equal bins, one critic output each; `iqn`: N fractions
    /// drawn afresh for every row of every minibatch, fed to critics that take a fraction as
    /// input (about N times the critics' cost: meant for a GPU).
    pub fractions: QuantileFractions,
    pub gamma: f32,
    /// Polyak factor of the target networks (tau).
    pub soft_update: f32,
    /// The order of the targets' blocks in the networks' input: `pursued-first` puts the
    /// pursued target's block first and the others after it by falling sigma, so that "steer
    /// towards the first block" is one fixed set of weights instead of a gate on the pursued
    /// flag; `given` keeps the environment's order (policies trained before this option).
    pub target_order: TargetOrder,
    /// How the range sectors enter the networks: `linear` as observed (range / 10 m), or
    /// `sqrt` (the square root, which spreads the last metres before an obstacle: 0.3 m reads
    /// 0.17 instead of 0.03, 1 m 0.32 instead of 0.1; far ranges keep their order).
    pub sector_scale: SectorScale,
    /// Whether the networks see the targets' velocities. Off by default: the paper's input
    /// has positions only, and the runs here that used them did no better (README).
    pub target_velocity: bool,
    /// How long the networks remember range returns (s; 0, the default: not at all). On,
    /// every return nearer than `range_memory_reach_m` is remembered in the world frame and the
    /// sectors read the nearer of what they see and what is remembered in their wedge
    /// ([`RangeMemory`](crate::agents::range_memory::RangeMemory)): under water the sonar sees
    /// ahead only, and a riser just passed is otherwise forgotten. Saved with the actor: a
    /// policy trained so acts so.
    pub range_memory_s: f32,
    /// With `range_memory_s`: which sectors read the memory: `nearer` (the default: every
    /// sector reads the nearer of what it sees and what is remembered) or `blind` (only those
    /// that return nothing now; in air, with the LiDAR all round, the input is then the
    /// observation's own).
    pub range_memory_fill: RangeMemoryFill,
    /// With `range_memory_s`: returns nearer than this are remembered (m); 5 by default (a
    /// wall met at a slant is first seen at the sonar's edge, 3-5 m off).
    pub range_memory_reach_m: f32,
    /// The networks' input of this many control steps side by side, newest first
    /// ([`FrameStack`](crate::agents::frame_stack::FrameStack)); 1: the step's own. Saved with
    /// the actor: a policy trained so acts so. PPO's (`PpoConfig::observation_frames`); DSAC's
    /// and the students' networks see one step. Written only when above 1, so the files of
    /// every earlier run read and write as they did.
    #[serde(skip_serializing_if = "crate::agents::frame_stack::is_one_frame")]
    pub observation_frames: usize,
    /// Train through the safety guard (`agents::guard`, Bug2's safety layer): the workers'
    /// commands pass the guard before the environment, and the buffer holds the commands it
    /// let through. A policy trained so is meant to act as `guarded:dsac:PATH`. On by default
    /// (`huauv train --unguarded` for the bare network): bare, the networks here collided in
    /// 14-99 % of trials, and with the guard they beat Bug2 (README).
    pub guarded: bool,
    /// With `guarded`: which command the buffer holds where the guard overrides the network.
    /// `executed` (the default): the guard's, so the critics learn the value of what was done;
    /// the actor then maximises Q at commands the buffer never holds where the guard acts.
    /// `proposed`: the network's own action, the guard being part of the environment's
    /// dynamics (shielding, Alshiekh et al. 2018).
    pub guard_action: GuardAction,
    /// With `guarded`: reward added on every step on which the guard changes the command
    /// (negative: a penalty, so that the network learns to need it less); 0 by default.
    pub guard_penalty: f32,
    /// With `guarded`: weight beta of an imitation term in the actor's loss, `beta *
    /// mean(m |a - a_guard|^2)` over the batch, m = 1 on the transitions where the guard overrode
    /// the network (a_guard its command): the network learns to do what the guard did where it
    /// acted, so that it needs the guard less, and bare collides less. 0 by default (off).
    pub guard_imitation: f32,
    /// Weight lambda of a behaviour term in the actor's loss, `lambda * mean(|a - a_buffer|^2)`
    /// over the batch (TD3+BC's): the actor is pulled towards the actions the buffer holds, so
    /// that a run started from a taught actor (`--init-actor`) leaves it only as far as its
    /// critic's evidence pulls. 0 by default (off).
    pub behaviour_imitation: f32,
    /// When a training episode ends (see [`EpisodeEnd`]); `fixed` by default.
    pub episode_end: EpisodeEnd,
    /// The controller the actor corrects (see [`Residual`]): `none` by default (the actor's
    /// action is the command); `pursuit`: the command is pursuit's plus the actor's
    /// correction, so learning starts from the heuristic. Saved with the actor: a policy
    /// trained so acts so.
    pub residual: Residual,
    /// Also keep a soft-updated target actor and draw the target's next action a' from it (the
    /// reference code does); off: a' comes from the online actor, as in SAC.
    pub target_actor: bool,
    pub lr_actor: f64,
    pub lr_critic: f64,
    pub lr_alpha: f64,
    pub batch_size: usize,
    /// Huber threshold kappa of the quantile loss.
    pub kappa: f32,
    pub initial_alpha: f32,
    /// Target entropy; -dim(A) when absent.
    pub target_entropy: Option<f32>,
    /// Transitions the replay buffer keeps.
    pub replay_capacity: usize,
    /// Environment steps with uniform random actions before learning starts.
    pub warmup_steps: u64,
    /// The first this many updates train the critics only, the actor and the temperature
    /// held: a run that starts from a given actor (`huauv train --init-actor`) first learns
    /// that actor's values, so that its first actor steps follow a critic of that actor and
    /// not random weights. 0 by default.
    pub actor_frozen_updates: u64,
    /// Updates per environment step after the warm-up (the update-to-data ratio). 0.5 by
    /// default: the five workers then gather twice the data per update, which beat Bug2 sooner
    /// in wall-clock time than 1.
    pub updates_per_step: f32,
    /// Parallel workers (K), each with its own environment and seed.
    pub workers: usize,
    /// Environment steps each worker takes between weight syncs.
    pub steps_per_sync: usize,
    /// Control steps per training episode (the scene's horizon when absent). 2000 by default:
    /// shorter than the 5000-step evaluation horizon, so that the workers start afresh, from
    /// new random positions, more often.
    pub episode_steps: Option<u32>,
    /// Reward shaping while training (evaluation never shapes): this much reward per metre of
    /// progress towards the pursued target, in place of the scene's `task.approach_reward_per_m`
    /// (the scene's when absent; only checkpoints from before this setting lack it). 2 by
    /// default: every run that beat Bug2 here trained with it.
    pub approach_reward_per_m: Option<f32>,
    /// Reward shaping while training: this much reward per metre that the sensor's nearest
    /// reading is inside `clearance_margin_m`, in place of the scene's
    /// `task.clearance_reward_per_m` (the scene's when absent, as for every run before this
    /// setting was saved; such a run's command line, in its notes, says if it changed it).
    pub clearance_reward_per_m: Option<f32>,
    /// The clearance (m) inside which `clearance_reward_per_m` applies, in place of the
    /// scene's `task.clearance_margin_m` (the scene's when absent).
    pub clearance_margin_m: Option<f32>,
    /// Training only: the reward of a collision, in place of the scene's
    /// `task.collision_reward` (-100; the scene's when absent). Evaluation keeps the scene's.
    /// (Neither this nor `risk_cvar` is written at its default, so that the state files of
    /// runs that do not use them read as they did before the settings.)
    #[serde(skip_serializing_if = "Option::is_none")]
    pub collision_reward: Option<f32>,
    /// Training only: `task.near_miss_m`, the collision margin inflated (m), in place of the
    /// scene's (0, off; the scene's when absent, and not written then): an episode whose
    /// footprint comes this close to a wall or obstacle ends as a collision does.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub near_miss_m: Option<f32>,
    /// Training only: `task.start_near_obstacles_fraction`,
    /// the share of training episodes that start at rest near an obstacle (the footprint
    /// 0.2-1.0 m clear of it), in place of the scene's (absent: the scene's, and not written).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start_near_obstacles_fraction: Option<f32>,
    /// The actor's risk measure: it maximises the CVaR at this level of each critic's return
    /// distribution, the mean of its lowest `risk_cvar` share of quantiles (DSAC's
    /// risk-sensitive form, Ma et al. 2020; Dabney et al. 2018), instead of the mean. 1, the
    /// default, is the mean (risk-neutral); below 1 the actor weighs the lower tail, where a
    /// collision's penalty lies, more. The critics learn the whole distribution either way.
    /// Fixed fractions only.
    #[serde(skip_serializing_if = "is_risk_neutral")]
    pub risk_cvar: f32,
    /// A checkpoint every this many updates (and at the end).
    pub checkpoint_every: u64,
    pub seed: u64,
}

fn is_risk_neutral(level: &f32) -> bool {
    *level == 1.0
}

/// Which command a guarded worker stores where the guard overrides the network
/// ([`DsacConfig::guard_action`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GuardAction {
    /// The guard's command: what was done.
    #[default]
    Executed,
    /// The network's own action: the guard is part of the environment.
    Proposed,
}

impl std::str::FromStr for GuardAction {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "executed" => Ok(GuardAction::Executed),
            "proposed" => Ok(GuardAction::Proposed),
            other => Err(Error::State(format!(
                "unknown guard action {other:?}: expected executed or proposed"
            ))),
        }
    }
}

/// When a training episode ends ([`DsacConfig::episode_end`]). The paper says both that the
/// agents "train until they reset at least one of the target's uncertainty or until they
/// collide" and that they train for 2500 episodes of 5000 steps; `fixed` follows the second
/// reading (the evaluation's task), the others the first.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EpisodeEnd {
    /// After `episode_steps` steps (truncated: the critics bootstrap), or at a collision.
    #[default]
    Fixed,
    /// At the first uncertainty reset, with its reward (terminal), or at a collision; the
    /// next episode starts afresh from a random pose.
    FirstVisit,
    /// Every uncertainty reset is terminal for the learner (the critics value the way to the
    /// next visit), but the vehicle carries on from where it is, so the buffer also holds the
    /// states that follow a visit; the environment's episode still ends after `episode_steps`
    /// or at a collision.
    VisitContinue,
}

impl std::str::FromStr for EpisodeEnd {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "fixed" => Ok(EpisodeEnd::Fixed),
            "first-visit" => Ok(EpisodeEnd::FirstVisit),
            "visit-continue" => Ok(EpisodeEnd::VisitContinue),
            other => Err(Error::State(format!(
                "unknown episode end {other:?}: expected fixed, first-visit or visit-continue"
            ))),
        }
    }
}

/// How the quantile fractions are chosen (the reference code's `fix` and `iqn`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum QuantileFractions {
    #[default]
    Fixed,
    Iqn,
}

impl std::str::FromStr for QuantileFractions {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "fixed" | "fix" => Ok(QuantileFractions::Fixed),
            "iqn" => Ok(QuantileFractions::Iqn),
            other => Err(Error::State(format!(
                "unknown quantile fractions {other:?}: expected fixed or iqn"
            ))),
        }
    }
}

impl Default for DsacConfig {
    fn default() -> Self {
        DsacConfig {
            hidden: 128,
            quantiles: 64,
            fractions: QuantileFractions::Fixed,
            target_order: TargetOrder::PursuedFirst,
            sector_scale: SectorScale::Linear,
            range_memory_s: 0.0,
            range_memory_reach_m: 5.0,
            range_memory_fill: RangeMemoryFill::Nearer,
            observation_frames: 1,
            target_velocity: false,
            guarded: true,
            guard_action: GuardAction::Executed,
            guard_penalty: 0.0,
            guard_imitation: 0.0,
            behaviour_imitation: 0.0,
            episode_end: EpisodeEnd::Fixed,
            residual: Residual::None,
            gamma: 0.99,
            soft_update: 0.005,
            target_actor: false,
            lr_actor: 1e-3,
            lr_critic: 1e-3,
            lr_alpha: 1e-3,
            batch_size: 256,
            kappa: 1.0,
            initial_alpha: 0.2,
            target_entropy: None,
            replay_capacity: 1_000_000,
            warmup_steps: 5_000,
            actor_frozen_updates: 0,
            updates_per_step: 0.5,
            workers: 5,
            steps_per_sync: 50,
            episode_steps: Some(2000),
            approach_reward_per_m: Some(2.0),
            clearance_reward_per_m: None,
            clearance_margin_m: None,
            collision_reward: None,
            near_miss_m: None,
            start_near_obstacles_fraction: None,
            risk_cvar: 1.0,
            checkpoint_every: 5_000,
            seed: 0,
        }
    }
}

impl DsacConfig {
    /// The networks' memory of range returns for `task`, when `range_memory_s` turns it on.
    pub fn range_memory(&self, task: &TaskConfig) -> Option<RangeMemory> {
        (self.range_memory_s > 0.0).then(|| {
            RangeMemory::for_task(self.range_memory_s, self.range_memory_reach_m, task)
                .filling(self.range_memory_fill)
        })
    }

    /// The stack of the policy's last `observation_frames` inputs (one row), when it has
    /// more than one.
    pub fn frame_stack(&self, frame_len: usize) -> Option<crate::agents::frame_stack::FrameStack> {
        (self.observation_frames > 1).then(|| {
            crate::agents::frame_stack::FrameStack::new(self.observation_frames, frame_len, 1)
        })
    }

    /// [`DsacConfig::range_memory`] fitted to `scene`'s tank.
    pub fn range_memory_in(&self, scene: &crate::scene::Scene) -> Option<RangeMemory> {
        let mut memory = self.range_memory(&scene.task)?;
        memory.fit(scene);
        Some(memory)
    }

    /// Reads a TOML file of settings (any subset; the rest keep their defaults).
    pub fn from_file(path: &Path) -> Result<DsacConfig> {
        let text = crate::config::read_text(path)?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// [`DsacConfig::from_file`] on text; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<DsacConfig> {
        let config: DsacConfig = crate::config::parse_settings(text, origin)?;
        config.validate(origin)?;
        Ok(config)
    }

    pub fn validate(&self, origin: &str) -> Result<()> {
        let positive = [
            ("hidden", self.hidden),
            ("quantiles", self.quantiles),
            ("batch_size", self.batch_size),
            ("replay_capacity", self.replay_capacity),
            ("workers", self.workers),
            ("steps_per_sync", self.steps_per_sync),
        ];
        for (field, v) in positive {
            if v == 0 {
                return Err(Error::invalid(origin, field, "must be at least 1"));
            }
        }
        let unit = |field: &str, v: f32, lo: f32, hi: f32| {
            if !(v.is_finite() && v >= lo && v <= hi) {
                Err(Error::invalid(
                    origin,
                    field,
                    format!("must be in [{lo}, {hi}], got {v}"),
                ))
            } else {
                Ok(())
            }
        };
        unit("gamma", self.gamma, 0.0, 1.0)?;
        unit("soft_update", self.soft_update, 0.0, 1.0)?;
        unit("kappa", self.kappa, 1e-6, 1e6)?;
        unit("initial_alpha", self.initial_alpha, 1e-8, 1e3)?;
        unit("updates_per_step", self.updates_per_step, 0.0, 1e3)?;
        if let Some(r) = self.approach_reward_per_m {
            unit("approach_reward_per_m", r, -1e6, 1e6)?;
        }
        if let Some(r) = self.clearance_reward_per_m {
            unit("clearance_reward_per_m", r, -1e6, 1e6)?;
        }
        if let Some(m) = self.clearance_margin_m {
            unit("clearance_margin_m", m, 0.0, 1e3)?;
        }
        if let Some(m) = self.near_miss_m {
            unit("near_miss_m", m, 0.0, 1e3)?;
        }
        if let Some(f) = self.start_near_obstacles_fraction {
            unit("start_near_obstacles_fraction", f, 0.0, 1.0)?;
        }
        if let Some(r) = self.collision_reward {
            unit("collision_reward", r, -1e6, 1e6)?;
        }
        if !(self.risk_cvar.is_finite() && self.risk_cvar > 0.0 && self.risk_cvar <= 1.0) {
            return Err(Error::invalid(
                origin,
                "risk_cvar",
                format!("must be in (0, 1] (1: the mean), got {}", self.risk_cvar),
            ));
        }
        if self.risk_cvar < 1.0 && self.fractions == QuantileFractions::Iqn {
            return Err(Error::invalid(
                origin,
                "risk_cvar",
                "a CVaR below 1 is taken over fixed fractions (fractions = \"fixed\")",
            ));
        }
        if self.observation_frames != 1 {
            return Err(Error::invalid(
                origin,
                "observation_frames",
                format!(
                    "{}: DSAC's and the students' networks see one control step (stacked frames are PPO's, `PpoConfig::observation_frames`)",
                    self.observation_frames
                ),
            ));
        }
        unit("range_memory_s", self.range_memory_s, 0.0, 1e4)?;
        unit("range_memory_reach_m", self.range_memory_reach_m, 1e-3, 1e3)?;
        unit("guard_penalty", self.guard_penalty, -1e6, 1e6)?;
        unit("guard_imitation", self.guard_imitation, 0.0, 1e6)?;
        unit("behaviour_imitation", self.behaviour_imitation, 0.0, 1e6)?;
        if !self.guarded
            && (self.guard_penalty != 0.0
                || self.guard_imitation != 0.0
                || self.guard_action != GuardAction::Executed)
        {
            return Err(Error::invalid(
                origin,
                "guard_action",
                "guard_action, guard_penalty and guard_imitation apply to guarded training only \
                 (guarded = true)",
            ));
        }
        for (field, lr) in [
            ("lr_actor", self.lr_actor),
            ("lr_critic", self.lr_critic),
            ("lr_alpha", self.lr_alpha),
        ] {
            if !(lr.is_finite() && lr > 0.0 && lr < 1.0) {
                return Err(Error::invalid(
                    origin,
                    field,
                    format!("must be in (0, 1), got {lr}"),
                ));
            }
        }
        if self.checkpoint_every == 0 {
            return Err(Error::invalid(
                origin,
                "checkpoint_every",
                "must be at least 1",
            ));
        }
        Ok(())
    }
}
