//! DSAC policies: a network trained by distributional soft actor-critic (Ma et al. 2020), or
//! distilled into the same architecture, acting on the observation in either medium (both
//! sensors reduce to the same observation, so a policy trained in air runs under water). What
//! learns these networks is in [`crate::learn`]; this module only acts.
//!
//! * [`config`]: the settings a network is made with, saved beside it.
//! * [`nets`]: the actor (burn, for learning and checkpoints) and its plain-Rust copy for acting.
//! * [`policy_file`]: reading an actor and its settings from a checkpoint or policy folder.

pub mod config;
pub mod nets;
pub mod policy_file;

pub use config::{DsacConfig, EpisodeEnd, GuardAction, QuantileFractions};

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::Policy;
use super::frame_stack::FrameStack;
use super::pursuit::PursuitPolicy;
use super::range_memory::RangeMemory;
use crate::error::{Error, Result};
use crate::scene::TaskConfig;
use crate::task::{Action, Observation};
use nets::InferenceActor;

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
    /// The observations end with the 3-D task's vertical block (a fact of the task, not a
    /// setting: [`NetworkInput::for_task`] sets it). It passes through unchanged but for its
    /// targets' heights, which follow their blocks' order.
    pub vertical: bool,
    /// Teammate blocks at the very end ([`crate::scene::TaskConfig::teammate_slots`], also a
    /// fact of the task): they pass through unchanged but under the mirror.
    pub teammates: usize,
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
            vertical: false,
            teammates: 0,
        }
    }

    /// This mapping for the observations of `task` (with its vertical block in the 3-D task).
    pub fn for_task(self, task: &crate::scene::TaskConfig) -> NetworkInput {
        NetworkInput {
            vertical: task.vertical,
            teammates: task.teammate_slots(),
            ..self
        }
    }

    /// Values at the end of the input that are not range sectors (the vertical block, the
    /// teammates' blocks).
    fn tail_len(self, n_targets: usize) -> usize {
        Observation::tail_len(n_targets, self.vertical, self.teammates)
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

    /// The networks' input of the tank reflected in its x axis (y -> -y), in place on an input
    /// this mapping made: the vehicle's y, sin(yaw) and yaw rate, each target's sin(bearing)
    /// and leftward velocity change sign, and the range sectors run the other way (sector k
    /// spans `[-pi + k w, -pi + (k+1) w)`, its mirror image is sector `n - 1 - k`). The
    /// built-in tanks, their risers, the sensors' fans and the disturbances' laws are
    /// symmetric so, which a mirrored action (the yaw rate's sign flipped) respects.
    pub fn mirror(self, values: &mut [f32], n_targets: usize) {
        let block = if self.target_velocity {
            Observation::TARGET_LEN
        } else {
            TARGET_LEN_NO_VELOCITY
        };
        let start = Observation::VEHICLE_LEN;
        if values.len() < start + n_targets * block {
            return;
        }
        for k in [1, 3, 5] {
            values[k] = -values[k];
        }
        for i in 0..n_targets {
            let t = start + i * block;
            values[t + 2] = -values[t + 2];
            if self.target_velocity {
                values[t + 6] = -values[t + 6];
            }
        }
        let tail = self.tail_len(n_targets);
        let end = values.len() - tail;
        values[start + n_targets * block..end].reverse();
        // Each teammate's sin(bearing).
        let teammates = values.len() - Observation::TEAMMATE_LEN * self.teammates;
        for k in (teammates + 3..values.len()).step_by(Observation::TEAMMATE_LEN) {
            values[k] = -values[k];
        }
    }

    /// [`NetworkInput::input`] in place on a flat observation of `n_targets` targets (no
    /// allocation: dropping the velocities shifts the values down and truncates).
    pub fn apply(self, values: &mut Vec<f32>, n_targets: usize) {
        let (start, block) = (Observation::VEHICLE_LEN, Observation::TARGET_LEN);
        if values.len() < start + n_targets * block {
            return; // not an observation of this layout; the policy's check refuses it
        }
        let heights = self
            .vertical
            .then(|| values.len() - Observation::TEAMMATE_LEN * self.teammates - n_targets);
        self.target_order.reorder(values, n_targets, heights);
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
            let end = values.len() - self.tail_len(n_targets);
            for v in &mut values[start + n_targets * block_out..end] {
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
        self.reorder(values, n_targets, None);
    }

    /// [`TargetOrder::apply`], moving each target's relative height at `heights_at + i` (the
    /// 3-D task's vertical block) with its block.
    fn reorder(self, values: &mut [f32], n_targets: usize, heights_at: Option<usize>) {
        if self == TargetOrder::Given || n_targets < 2 {
            return;
        }
        let (start, block) = (Observation::VEHICLE_LEN, Observation::TARGET_LEN);
        let end = start + n_targets * block;
        if values.len() < end || heights_at.is_some_and(|h| h < end || h + n_targets > values.len())
        {
            return; // not an observation of this layout; the policy's check refuses it
        }
        let (head, heights) = values.split_at_mut(heights_at.unwrap_or(end));
        let targets = &mut head[start..end];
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
                if heights_at.is_some() {
                    heights.swap(j - 1, j);
                }
                j -= 1;
            }
        }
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
    /// The climb set-point's bound (m/s) in the 3-D task, for an actor with a third output.
    climb_max_m_s: f32,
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
    /// Its last inputs, if it was trained on several steps' (`observation_frames`).
    frames: Option<FrameStack>,
    /// The next `act` is an episode's first (the stack then starts full of it).
    episode_start: bool,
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
            input: input.for_task(task),
            sampled: None,
            trained_guarded: false,
            base: None,
            memory: None,
            frames: None,
            episode_start: true,
            v_max_m_s: task.v_max_m_s,
            w_max_rad_s: task.w_max_rad_s,
            climb_max_m_s: task.climb_bound_m_s(),
            name,
        }
    }

    /// Loads the actor of a run folder (`runs/NAME`: its latest checkpoint) or of a policy
    /// folder (`assets/policies/NAME`: `actor.bpk` beside `policy.json`).
    pub fn load(path: &Path, task: &TaskConfig) -> Result<DsacPolicy> {
        DsacPolicy::load_as(path, task, "dsac")
    }

    /// [`DsacPolicy::load`] of a policy trained by `algo` (`dsac` or `ppo`: the same actor),
    /// named `algo:PATH`, so that tables name it for how it was made; a policy trained by
    /// another learner is refused with the name to load it by.
    pub fn load_as(path: &Path, task: &TaskConfig, algo: &str) -> Result<DsacPolicy> {
        let dir = policy_dir(path);
        let trained_by = policy_file::trained_by(&dir)?;
        if trained_by != algo {
            return Err(Error::State(format!(
                "{algo}:{}: this policy was trained by {trained_by}; load it as {trained_by}:{}",
                path.display(),
                path.display()
            )));
        }
        let (actor, config) = policy_file::load_policy(&dir)?;
        Ok(DsacPolicy::trained(
            actor,
            &config,
            task,
            format!("{algo}:{}", path.display()),
        ))
    }

    /// The policy shipped in `assets/policies/dsac_air/` (embedded in the binary), meant to
    /// act under the guard (`guarded:distilled`): a DAgger student of the guarded oracle.
    pub fn shipped(task: &TaskConfig) -> Result<DsacPolicy> {
        let (actor, config) = SHIPPED.load()?;
        Ok(DsacPolicy::trained(
            actor,
            &config,
            task,
            "distilled".into(),
        ))
    }

    /// The bare policy shipped in `assets/policies/dsac_bare/` (embedded in the binary),
    /// meant to act without the guard (`distilled-bare`).
    pub fn shipped_bare(task: &TaskConfig) -> Result<DsacPolicy> {
        let (actor, config) = SHIPPED_BARE.load()?;
        Ok(DsacPolicy::trained(
            actor,
            &config,
            task,
            "distilled-bare".into(),
        ))
    }

    /// The shipped reward-only policy in `assets/policies/rl/` (embedded in the binary), meant
    /// to act bare (`rl`): learned from the task's reward alone, no teacher, no guard (its
    /// README says by which learner and how).
    pub fn shipped_rl(task: &TaskConfig) -> Result<DsacPolicy> {
        let (actor, config) = SHIPPED_RL.load()?;
        Ok(DsacPolicy::trained(actor, &config, task, "rl".into()))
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
            frames: config.frame_stack(actor.obs_dim() / config.observation_frames.max(1)),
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

    /// This policy acting with sampled actions (`distilled-sampled`, `dsac-sampled:PATH`).
    pub fn into_sampled(mut self) -> DsacPolicy {
        self.name = match self.name.split_once(':') {
            Some((algo, path)) => format!("{algo}-sampled:{path}"),
            None => format!("{}-sampled", self.name),
        };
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
        policy_file::load_policy_from_bytes(self.state, self.actor, Path::new(self.dir))
    }
}

/// The shipped policy (`dsac`): distilled in air, best under the guard (see its README).
const SHIPPED: EmbeddedPolicy = EmbeddedPolicy {
    dir: "assets/policies/dsac_air",
    state: include_str!("../../../assets/policies/dsac_air/state.json"),
    actor: include_bytes!("../../../assets/policies/dsac_air/actor.bpk"),
};

/// The shipped bare policy (`distilled-bare`): distilled in air from `guarded:distilled`, best without
/// the guard (see its README).
const SHIPPED_BARE: EmbeddedPolicy = EmbeddedPolicy {
    dir: "assets/policies/dsac_bare",
    state: include_str!("../../../assets/policies/dsac_bare/state.json"),
    actor: include_bytes!("../../../assets/policies/dsac_bare/actor.bpk"),
};

/// The shipped reward-only policy (`rl`): see its README.
const SHIPPED_RL: EmbeddedPolicy = EmbeddedPolicy {
    dir: "assets/policies/rl",
    state: include_str!("../../../assets/policies/rl/state.json"),
    actor: include_bytes!("../../../assets/policies/rl/actor.bpk"),
};

/// The learner that made the shipped `rl` policy (its state.json's `algo`, e.g. `ppo`).
pub fn shipped_rl_algo() -> String {
    serde_json::from_str::<serde_json::Value>(SHIPPED_RL.state)
        .ok()
        .and_then(|v| v.get("algo").and_then(|a| a.as_str()).map(str::to_string))
        .unwrap_or_else(|| "dsac".into())
}

/// Where the actor of `path` is: a run's `checkpoint/` folder, or `path` itself.
pub fn policy_dir(path: &Path) -> PathBuf {
    let in_run = path.join(policy_file::CHECKPOINT_DIR);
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
        self.episode_start = true;
    }
    fn prepare(
        &mut self,
        scene: &crate::scene::Scene,
        _vehicle: &crate::physics::vehicle::VehicleParams,
    ) -> Result<()> {
        if let Some(memory) = self.memory.as_mut() {
            memory.fit(scene);
        }
        let task = &scene.task;
        if self.actor.action_dim != task.action_len() {
            return Err(Error::State(format!(
                "policy {}: its actor gives {} action values, scene `{}` takes {} (the {} task)",
                self.name,
                self.actor.action_dim,
                scene.name,
                task.action_len(),
                if task.vertical { "3-D" } else { "2-D" }
            )));
        }
        if task.vertical && (self.base.is_some() || self.memory.is_some()) {
            return Err(Error::State(format!(
                "policy {}: a residual actor or one with a range memory acts in the 2-D task                  only; scene `{}` is the 3-D task",
                self.name, scene.name
            )));
        }
        self.input = self.input.for_task(task);
        self.climb_max_m_s = task.climb_bound_m_s();
        (self.v_max_m_s, self.w_max_rad_s) = (task.v_max_m_s, task.w_max_rad_s);
        let n_targets = scene.targets.count;
        let observation_len = Observation::len_for_task(n_targets, task);
        let frames = self.frames.as_ref().map_or(1, FrameStack::frames);
        let input_len = frames * self.input.input_len(observation_len, n_targets);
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
        if let Some(frames) = self.frames.as_mut() {
            if input.len() * frames.frames() != frames.stacked_len() {
                return Action::IDLE; // `prepare` refuses such a scene before any step
            }
            frames.push(0, &input, self.episode_start);
            input.clear();
            input.extend_from_slice(frames.row(0));
        }
        self.episode_start = false;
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
        let mut action = Action::from_unit(unit, self.v_max_m_s, self.w_max_rad_s);
        if let Some(&climb) = a.get(2) {
            action.climb_m_s = climb.clamp(-1.0, 1.0) * self.climb_max_m_s;
        }
        action
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::agents::dsac::nets::{Actor, LOG_STD_MIN};
    use crate::physics::VehicleParams;
    use crate::scene::{Domain, Scene};
    use crate::task::MonitoringEnv;

    /// An actor whose mean action is 0 everywhere and whose noise is e^-20 (nothing).
    pub(crate) fn still_actor(obs_dim: usize) -> InferenceActor {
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

    /// In the 3-D task the vertical block passes through the mapping: the targets' relative
    /// heights follow their blocks' order, and neither the square-root scale nor the mirror
    /// image touches the block.
    #[test]
    fn the_vertical_block_follows_the_targets_and_is_left_out_of_the_sectors() {
        let scene = Scene::builtin("crossing3d").unwrap();
        let mut env = MonitoringEnv::new(scene.clone(), Domain::Air, VehicleParams::builtin());
        let n = scene.targets.count;
        let mut obs = env.reset(4);
        // Make target 2 the pursued one so the order moves it first.
        for _ in 0..3 {
            obs = env.step(Action::IDLE).unwrap().observation;
        }
        let mut values = obs.values.clone();
        let (start, block) = (Observation::VEHICLE_LEN, Observation::TARGET_LEN);
        for i in 0..n {
            values[start + i * block + 4] = (i == 2) as u8 as f32; // pursued
            values[start + i * block + 3] = 0.1 * i as f32; // sigma
        }
        let heights_at = values.len() - n;
        for i in 0..n {
            values[heights_at + i] = 0.5 + i as f32; // target i's height
        }
        let vertical_before = values[values.len() - Observation::vertical_len(n, true)..].to_vec();
        let input = NetworkInput {
            target_order: TargetOrder::PursuedFirst,
            sector_scale: SectorScale::Sqrt,
            target_velocity: true,
            vertical: false,
            teammates: 0,
        }
        .for_task(&scene.task);
        assert!(input.vertical);
        let mut mapped = values.clone();
        input.apply(&mut mapped, n);
        assert_eq!(mapped.len(), values.len());
        // Pursued (2) first, then by falling sigma: 1, 0; the heights in the same order.
        let order: Vec<usize> = (0..n)
            .map(|k| (mapped[start + k * block + 3] / 0.1).round() as usize)
            .collect();
        assert_eq!(order, [2, 1, 0]);
        let tail = &mapped[mapped.len() - Observation::vertical_len(n, true)..];
        assert_eq!(
            &tail[..Observation::VERTICAL_VEHICLE_LEN],
            &vertical_before[..4]
        );
        assert_eq!(&tail[4..], &[2.5, 1.5, 0.5]);
        // The sectors alone take the square root.
        let sectors = start + n * block..mapped.len() - tail.len();
        for k in sectors.clone() {
            assert_eq!(mapped[k], values[k].max(0.0).sqrt(), "value {k}");
        }
        // The mirror image reverses the sectors and leaves the vertical block.
        let mut mirrored = mapped.clone();
        input.mirror(&mut mirrored, n);
        let reversed: Vec<f32> = mapped[sectors.clone()].iter().rev().copied().collect();
        assert_eq!(&mirrored[sectors], &reversed[..]);
        assert_eq!(
            &mirrored[mirrored.len() - tail.len()..],
            &mapped[mapped.len() - tail.len()..]
        );
    }
}
