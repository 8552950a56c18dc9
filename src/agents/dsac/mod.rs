//! DSAC: distributional soft actor-critic with quantile critics (Ma et al. 2020), trained in
//! air on LiDAR by parallel workers feeding one replay buffer, and run under water on sonar with
//! no retraining (both sensors reduce to the same observation).
//!
//! * [`algorithm`]: one update, the math in the paper's order.
//! * [`nets`]: the actor and critic networks (burn), and the actor in plain Rust for acting.
//! * [`replay`]: the bounded replay buffer.
//! * [`train`]: workers, the learner, metrics and checkpoints (`huauv train`).
//! * [`checkpoint`]: saving and loading everything a run needs to continue.

pub mod algorithm;
pub mod checkpoint;
pub mod distill;
pub mod nets;
pub mod replay;
pub mod train;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::Policy;
use super::pursuit::PursuitPolicy;
use super::range_memory::{RangeMemory, RangeMemoryFill};
use crate::error::{Error, Result};
use crate::scene::TaskConfig;
use crate::task::{Action, Observation};
use nets::InferenceActor;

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
    /// A checkpoint every this many updates (and at the end).
    pub checkpoint_every: u64,
    pub seed: u64,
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

/// The controller a residual actor corrects ([`DsacConfig::residual`]). With a base, the
/// command in unit action space is `clamp(base + RESIDUAL_SCALE * a, -1, 1)`, `a` the actor's
/// action: at `a = 0` the vehicle does what the base does, and the scale of 2 lets the actor
/// reach every command from any base (so a guard's command maps back to an action exactly).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Residual {
    /// No base: the actor's action is the command.
    #[default]
    None,
    /// Pure pursuit of the flagged target ([`PursuitPolicy`]), full speed on its bearing.
    Pursuit,
}

/// How far the actor's action moves a residual command from its base (unit action space).
pub const RESIDUAL_SCALE: f32 = 2.0;

impl std::str::FromStr for Residual {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "none" => Ok(Residual::None),
            "pursuit" => Ok(Residual::Pursuit),
            other => Err(Error::State(format!(
                "unknown residual base {other:?}: expected none or pursuit"
            ))),
        }
    }
}

/// The base controller of a residual actor, ready to act: maps the actor's action to the
/// command and back, from the environment's own (unmapped) observation.
#[derive(Clone, Debug)]
pub struct ResidualBase {
    pursuit: PursuitPolicy,
    v_max_m_s: f32,
    w_max_rad_s: f32,
}

impl ResidualBase {
    /// The base of `residual` for a task's action bounds; `None` without one.
    pub fn new(residual: Residual, task: &TaskConfig) -> Option<ResidualBase> {
        match residual {
            Residual::None => None,
            Residual::Pursuit => Some(ResidualBase {
                pursuit: PursuitPolicy::for_task(task),
                v_max_m_s: task.v_max_m_s,
                w_max_rad_s: task.w_max_rad_s,
            }),
        }
    }

    /// The base's command for `raw` in unit action space.
    pub fn base_unit(&mut self, raw: &Observation) -> [f32; 2] {
        self.pursuit
            .act(raw)
            .to_unit(self.v_max_m_s, self.w_max_rad_s)
    }

    /// The command (unit action space) of actor action `a` on top of `base`.
    pub fn compose(base: [f32; 2], a: [f32; 2]) -> [f32; 2] {
        std::array::from_fn(|i| (base[i] + RESIDUAL_SCALE * a[i]).clamp(-1.0, 1.0))
    }

    /// The actor action that [`ResidualBase::compose`] maps to `command` on top of `base`.
    pub fn decompose(base: [f32; 2], command: [f32; 2]) -> [f32; 2] {
        std::array::from_fn(|i| ((command[i] - base[i]) / RESIDUAL_SCALE).clamp(-1.0, 1.0))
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

/// How the range sectors of an observation enter DSAC's networks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SectorScale {
    /// As observed: range / common maximum, in [0, 1].
    #[default]
    Linear,
    /// The square root of the observed value, still in [0, 1].
    Sqrt,
}

impl std::str::FromStr for SectorScale {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "linear" => Ok(SectorScale::Linear),
            "sqrt" => Ok(SectorScale::Sqrt),
            other => Err(Error::State(format!(
                "unknown sector scale {other:?}: expected linear or sqrt"
            ))),
        }
    }
}

/// What DSAC's networks see of an observation: the targets' blocks in [`TargetOrder`], with
/// or without the targets' velocities, and the sectors on [`SectorScale`]. Training and acting
/// both go through it, and a checkpoint's settings say which one its networks learned on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NetworkInput {
    pub target_order: TargetOrder,
    pub sector_scale: SectorScale,
    /// Keep each target's velocity (the last two values of its block); off, they are dropped
    /// and the networks see the paper's positions-only input.
    pub target_velocity: bool,
}

impl Default for NetworkInput {
    fn default() -> Self {
        NetworkInput::of(&DsacConfig::default())
    }
}

/// Values of a target's block that come before its velocity.
const TARGET_LEN_NO_VELOCITY: usize = Observation::TARGET_LEN - 2;

impl NetworkInput {
    pub fn of(config: &DsacConfig) -> NetworkInput {
        NetworkInput {
            target_order: config.target_order,
            sector_scale: config.sector_scale,
            target_velocity: config.target_velocity,
        }
    }

    /// The length of the networks' input for an observation of `observation_len` values and
    /// `n_targets` targets.
    pub fn input_len(self, observation_len: usize, n_targets: usize) -> usize {
        if self.target_velocity {
            observation_len
        } else {
            observation_len.saturating_sub(2 * n_targets)
        }
    }

    /// The networks' input for `observation`.
    pub fn input(self, observation: &Observation) -> Vec<f32> {
        let mut values = observation.values.clone();
        self.apply(&mut values, observation.n_targets());
        values
    }

    /// [`NetworkInput::apply`] after filling the sectors from `memory`, if the networks have
    /// one (the order every caller must keep: the memory reads the observation's own sectors).
    pub fn apply_remembering(
        self,
        memory: Option<&mut RangeMemory>,
        values: &mut Vec<f32>,
        n_targets: usize,
    ) {
        if let Some(memory) = memory {
            memory.fill(values, n_targets);
        }
        self.apply(values, n_targets);
    }

    /// [`NetworkInput::input`] in place on a flat observation of `n_targets` targets (no
    /// allocation: dropping the velocities shifts the values down and truncates).
    pub fn apply(self, values: &mut Vec<f32>, n_targets: usize) {
        let (start, block) = (Observation::VEHICLE_LEN, Observation::TARGET_LEN);
        if values.len() < start + n_targets * block {
            return; // not an observation of this layout; the policy's check refuses it
        }
        self.target_order.apply(values, n_targets);
        let mut block_out = block;
        if !self.target_velocity {
            for i in 0..n_targets {
                let from = start + i * block;
                let to = start + i * TARGET_LEN_NO_VELOCITY;
                values.copy_within(from..from + TARGET_LEN_NO_VELOCITY, to);
            }
            let sectors = start + n_targets * block;
            let to = start + n_targets * TARGET_LEN_NO_VELOCITY;
            values.copy_within(sectors.., to);
            values.truncate(values.len() - 2 * n_targets);
            block_out = TARGET_LEN_NO_VELOCITY;
        }
        if self.sector_scale == SectorScale::Sqrt {
            for v in values.iter_mut().skip(start + n_targets * block_out) {
                *v = v.max(0.0).sqrt();
            }
        }
    }
}

/// How DSAC orders the targets' blocks of an observation before its networks see it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TargetOrder {
    /// The environment's order (target 0, 1, 2).
    Given,
    /// The pursued target first, then the others by falling sigma (ties: lower index first).
    #[default]
    PursuedFirst,
}

impl std::str::FromStr for TargetOrder {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "given" => Ok(TargetOrder::Given),
            "pursued-first" => Ok(TargetOrder::PursuedFirst),
            other => Err(Error::State(format!(
                "unknown target order {other:?}: expected pursued-first or given"
            ))),
        }
    }
}

impl TargetOrder {
    /// Reorders the targets' blocks of a flat observation of `n_targets` targets in place (the
    /// same length; only the blocks of [`Observation::TARGET_LEN`] values move).
    pub fn apply(self, values: &mut [f32], n_targets: usize) {
        if self == TargetOrder::Given || n_targets < 2 {
            return;
        }
        let (start, block) = (Observation::VEHICLE_LEN, Observation::TARGET_LEN);
        let end = start + n_targets * block;
        if values.len() < end {
            return; // not an observation of this layout; the policy's check refuses it
        }
        let targets = &mut values[start..end];
        // The pursued flag first, then sigma, both falling. An insertion sort on the blocks in
        // place: stable (ties keep index order) and free of allocation on the step path.
        let key = |t: &[f32], k: usize| (t[k * block + 4], t[k * block + 3]);
        let before =
            |a: (f32, f32), b: (f32, f32)| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)).is_gt();
        for i in 1..n_targets {
            let mut j = i;
            while j > 0 && before(key(targets, j), key(targets, j - 1)) {
                let (head, tail) = targets.split_at_mut(j * block);
                head[(j - 1) * block..].swap_with_slice(&mut tail[..block]);
                j -= 1;
            }
        }
    }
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

/// A trained DSAC actor as a [`Policy`]: the mean action tanh(mu), deterministic.
#[derive(Clone, Debug)]
pub struct DsacPolicy {
    actor: InferenceActor,
    /// How the actor was trained to see observations (from its `state.json`).
    input: NetworkInput,
    v_max_m_s: f32,
    w_max_rad_s: f32,
    name: String,
    /// Sampled actions `tanh(mu + sigma eps)` (the policy as trained) instead of the
    /// deterministic `tanh(mu)`; the noise stream is reseeded from every episode's seed.
    sampled: Option<crate::rng::SimRng>,
    /// Whether the actor was trained through the safety guard (`guarded` in its config): it
    /// learned to lean on it, so it belongs under `guarded:`.
    trained_guarded: bool,
    /// The controller the actor corrects, if it was trained as a residual ([`Residual`]).
    base: Option<ResidualBase>,
    /// The returns the actor remembers, if it was trained with `range_memory_s`.
    memory: Option<RangeMemory>,
}

impl DsacPolicy {
    pub fn new(
        actor: InferenceActor,
        input: NetworkInput,
        task: &TaskConfig,
        name: String,
    ) -> Self {
        DsacPolicy {
            actor,
            input,
            sampled: None,
            trained_guarded: false,
            base: None,
            memory: None,
            v_max_m_s: task.v_max_m_s,
            w_max_rad_s: task.w_max_rad_s,
            name,
        }
    }

    /// Loads the actor of a run folder (`runs/NAME`: its latest checkpoint) or of a policy
    /// folder (`assets/policies/NAME`: `actor.bpk` beside `policy.json`).
    pub fn load(path: &Path, task: &TaskConfig) -> Result<DsacPolicy> {
        let (actor, config) = checkpoint::load_policy(&policy_dir(path))?;
        Ok(DsacPolicy::trained(
            actor,
            &config,
            task,
            format!("dsac:{}", path.display()),
        ))
    }

    /// The policy shipped in `assets/policies/dsac_air/` (embedded in the binary), meant to
    /// act under the guard (`guarded:dsac`).
    pub fn shipped(task: &TaskConfig) -> Result<DsacPolicy> {
        let (actor, config) = SHIPPED.load()?;
        Ok(DsacPolicy::trained(actor, &config, task, "dsac".into()))
    }

    /// The bare policy shipped in `assets/policies/dsac_bare/` (embedded in the binary),
    /// meant to act without the guard (`dsac-bare`).
    pub fn shipped_bare(task: &TaskConfig) -> Result<DsacPolicy> {
        let (actor, config) = SHIPPED_BARE.load()?;
        Ok(DsacPolicy::trained(
            actor,
            &config,
            task,
            "dsac-bare".into(),
        ))
    }

    /// An actor with the run's settings that decide how it acts: its input mapping, whether
    /// it was trained through the guard, and the controller it corrects.
    pub fn trained(
        actor: InferenceActor,
        config: &DsacConfig,
        task: &TaskConfig,
        name: String,
    ) -> DsacPolicy {
        DsacPolicy {
            trained_guarded: config.guarded,
            base: ResidualBase::new(config.residual, task),
            memory: config.range_memory(task),
            ..DsacPolicy::new(actor, NetworkInput::of(config), task, name)
        }
    }

    /// Whether the actor was trained through the safety guard (and so is meant to act as
    /// `guarded:dsac...`).
    pub fn trained_guarded(&self) -> bool {
        self.trained_guarded
    }

    pub fn actor(&self) -> &InferenceActor {
        &self.actor
    }

    /// This policy acting with sampled actions (`dsac-sampled`, `dsac-sampled:PATH`).
    pub fn into_sampled(mut self) -> DsacPolicy {
        self.name = self.name.replacen("dsac", "dsac-sampled", 1);
        self.sampled = Some(crate::rng::stream(0, "dsac/action-noise"));
        self
    }
}

/// The shipped policy's actor and the settings it was trained with.
pub fn shipped_actor() -> Result<(InferenceActor, DsacConfig)> {
    SHIPPED.load()
}

/// A policy folder embedded in the binary (its `state.json` and `actor.bpk`).
struct EmbeddedPolicy {
    dir: &'static str,
    state: &'static str,
    actor: &'static [u8],
}

impl EmbeddedPolicy {
    fn load(&self) -> Result<(InferenceActor, DsacConfig)> {
        checkpoint::load_policy_from_bytes(self.state, self.actor, Path::new(self.dir))
    }
}

/// The shipped policy (`dsac`): distilled in air, best under the guard (see its README).
const SHIPPED: EmbeddedPolicy = EmbeddedPolicy {
    dir: "assets/policies/dsac_air",
    state: include_str!("../../../assets/policies/dsac_air/state.json"),
    actor: include_bytes!("../../../assets/policies/dsac_air/actor.bpk"),
};

/// The shipped bare policy (`dsac-bare`): distilled in air from `guarded:dsac`, best without
/// the guard (see its README).
const SHIPPED_BARE: EmbeddedPolicy = EmbeddedPolicy {
    dir: "assets/policies/dsac_bare",
    state: include_str!("../../../assets/policies/dsac_bare/state.json"),
    actor: include_bytes!("../../../assets/policies/dsac_bare/actor.bpk"),
};

/// Where the actor of `path` is: a run's `checkpoint/` folder, or `path` itself.
pub fn policy_dir(path: &Path) -> PathBuf {
    let in_run = path.join(checkpoint::CHECKPOINT_DIR);
    if in_run.is_dir() {
        in_run
    } else {
        path.to_path_buf()
    }
}

impl Policy for DsacPolicy {
    fn name(&self) -> &str {
        &self.name
    }
    fn reset(&mut self, seed: u64) {
        if let Some(rng) = self.sampled.as_mut() {
            *rng = crate::rng::stream(seed, "dsac/action-noise");
        }
        if let Some(memory) = self.memory.as_mut() {
            memory.reset();
        }
    }
    fn prepare(
        &mut self,
        scene: &crate::scene::Scene,
        _vehicle: &crate::physics::vehicle::VehicleParams,
    ) -> Result<()> {
        if let Some(memory) = self.memory.as_mut() {
            memory.fit(scene);
        }
        let n_targets = scene.targets.count;
        let observation_len = Observation::len_for(n_targets, scene.task.range_sectors);
        let input_len = self.input.input_len(observation_len, n_targets);
        if input_len != self.actor.obs_dim() {
            return Err(Error::State(format!(
                "policy {}: its actor takes {} inputs, scene `{}` gives {input_len} (a different \
                 number of targets or sectors, or a checkpoint older than the target velocities \
                 in the observation)",
                self.name,
                self.actor.obs_dim(),
                scene.name,
            )));
        }
        Ok(())
    }
    fn act(&mut self, observation: &Observation) -> Action {
        let mut input = observation.values.clone();
        self.input
            .apply_remembering(self.memory.as_mut(), &mut input, observation.n_targets());
        if input.len() != self.actor.obs_dim() {
            // `prepare` refuses such a scene before any step; never index out of bounds.
            return Action::IDLE;
        }
        let a = match self.sampled.as_mut() {
            Some(rng) => {
                use rand_distr::{Distribution, StandardNormal};
                let eps: Vec<f32> = (0..self.actor.action_dim)
                    .map(|_| StandardNormal.sample(rng))
                    .collect();
                self.actor.act_sample(&input, &eps)
            }
            None => self.actor.act_mean(&input),
        };
        let mut unit = [a[0], a[1]];
        if let Some(base) = self.base.as_mut() {
            unit = ResidualBase::compose(base.base_unit(observation), unit);
        }
        Action::from_unit(unit, self.v_max_m_s, self.w_max_rad_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agents::dsac::nets::{Actor, LOG_STD_MIN};
    use crate::physics::VehicleParams;
    use crate::scene::{Domain, Scene};
    use crate::task::MonitoringEnv;

    /// An actor whose mean action is 0 everywhere and whose noise is e^-20 (nothing).
    pub(super) fn still_actor(obs_dim: usize) -> InferenceActor {
        let device = burn::prelude::Device::flex();
        let mut actor = InferenceActor::from_actor(&Actor::new(obs_dim, 8, 2, &device));
        let out = &mut actor.layers[2];
        out.weight.fill(0.0);
        out.bias.fill(0.0);
        out.bias[2..].fill(LOG_STD_MIN);
        actor
    }

    #[test]
    fn a_residual_command_maps_back_to_the_action_that_gives_it() {
        let grid = [-1.0f32, -0.7, -0.1, 0.0, 0.3, 0.9, 1.0];
        for &b0 in &grid {
            for &b1 in &grid {
                for &c0 in &grid {
                    for &c1 in &grid {
                        let (base, command) = ([b0, b1], [c0, c1]);
                        let a = ResidualBase::decompose(base, command);
                        assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)));
                        let back = ResidualBase::compose(base, a);
                        for i in 0..2 {
                            assert!((back[i] - command[i]).abs() < 1e-6, "{base:?} {command:?}");
                        }
                    }
                }
            }
        }
        assert_eq!(ResidualBase::compose([0.5, -0.5], [0.0, 0.0]), [0.5, -0.5]);
        assert_eq!(ResidualBase::compose([0.5, -0.5], [1.0, -1.0]), [1.0, -1.0]);
    }

    #[test]
    fn a_residual_actor_at_rest_drives_as_pursuit_and_the_setting_is_read_from_its_config() {
        let scene = Scene::builtin("env2").unwrap();
        let config = DsacConfig::from_toml_str("residual = \"pursuit\"", "test").unwrap();
        assert_eq!(config.residual, Residual::Pursuit);
        let input = NetworkInput::of(&config);
        let n = scene.targets.count;
        let obs_dim = input.input_len(Observation::len_for(n, scene.task.range_sectors), n);
        let mut residual =
            DsacPolicy::trained(still_actor(obs_dim), &config, &scene.task, "r".into());
        let mut plain = DsacPolicy::trained(
            still_actor(obs_dim),
            &DsacConfig::default(),
            &scene.task,
            "p".into(),
        );
        let mut pursuit = PursuitPolicy::for_task(&scene.task);
        let mut env = MonitoringEnv::new(scene.clone(), Domain::Air, VehicleParams::builtin());
        let mut obs = env.reset(3);
        let mut turned = 0;
        for step in 0..300 {
            let (want, got) = (pursuit.act(&obs), residual.act(&obs));
            assert!((want.v_m_s - got.v_m_s).abs() < 1e-6, "step {step}");
            assert!((want.w_rad_s - got.w_rad_s).abs() < 1e-6, "step {step}");
            turned += usize::from(want.w_rad_s.abs() > 1e-3);
            // Without the base, the same actor asks for half speed straight ahead.
            let bare = plain.act(&obs);
            assert!(bare.w_rad_s.abs() < 1e-6 && (bare.v_m_s - 0.5 * want.v_m_s).abs() < 1e-6);
            let result = env.step(want).unwrap();
            if result.terminated || result.truncated {
                break;
            }
            obs = result.observation;
        }
        assert!(turned > 10, "pursuit turned on only {turned} steps");
    }
}
