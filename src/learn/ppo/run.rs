//! PPO's learner side of a run ([`PpoRun`]): it opens a run (new or resumed from its
//! checkpoint), hands out the acting weights, takes collectors' rollouts, scales their rewards,
//! computes GAE and updates, and writes `iterations.csv`, the checkpoints and the snapshots.
//! [`train`], `huauv train --algo ppo`, drives it with one [`PpoCollector`] of all the run's
//! envs in its own process; the Python package's Ray trainer drives the same `PpoRun` with
//! collectors in Ray actors (lock-step: each iteration one rollout from every collector, taken
//! in env order, the same batch as `train`'s; async: rollouts as they come).

use std::path::PathBuf;

use serde::Serialize;

use super::collector::{CollectedRollout, CollectorSpec, EpisodeEnd, PpoCollector};
use super::{
    ActerNets, ActingWeights, CollisionCost, PpoConfig, PpoLearner, PpoProgress, RewardScale,
    Rollout, UpdateRecord, checkpoint, policy_settings, stream_key,
};
use crate::agents::dsac::NetworkInput;
use crate::csv_io::{Appender, Fixed, Shortest};
use crate::error::{Error, Result};
use crate::learn::vector_envs::Envs;
use crate::physics::VehicleParams;
use crate::rng::SimRng;
use crate::scene::{Domain, Scene};

/// What `huauv train --algo ppo` is given.
#[derive(Clone, Debug)]
pub struct PpoOptions {
    /// The scenes trained in, `envs / scenes` envs each (the envs must split evenly).
    pub scenes: Vec<Scene>,
    pub domain: Domain,
    pub vehicle: VehicleParams,
    pub config: PpoConfig,
    /// Environment steps to train for (rounded up to whole rollouts).
    pub env_steps: u64,
    /// The run folder: `iterations.csv` and the checkpoint, which is the policy
    /// (`dsac:FOLDER` loads it).
    pub out: Option<PathBuf>,
    /// Go on from the checkpoint in `out` (its settings, not `config`'s, hold; `env_steps`
    /// counts the steps it has done).
    pub resume: bool,
    /// A checkpoint every this many rollouts (0: only at the end).
    pub checkpoint_every: u64,
    /// A policy folder every this many rollouts (0: none), `snapshots/<env steps>/` in the
    /// run folder: what selection on validation seeds and the learning curves score.
    pub snapshot_every: u64,
}

pub use crate::learn::SNAPSHOTS_DIR;

/// One iteration: a rollout and the update on it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct IterationRecord {
    pub iteration: u64,
    pub env_steps: u64,
    /// Episodes that ended in this rollout, their mean (unscaled) return and collisions.
    pub episodes: u64,
    pub mean_return: f64,
    pub collisions: u64,
    /// Steps charged a near miss (`near_miss_m`, training only): the episodes that ended on
    /// the margin, or with `near_miss_ends = false` each entry into it.
    pub near_misses: u64,
    pub update: UpdateRecord,
    /// Wall time of the iteration's phases (s): stepping the envs, the network calls while
    /// acting, the update.
    pub env_s: f64,
    pub inference_s: f64,
    pub update_s: f64,
    /// PPO-Lagrangian's multiplier lambda this iteration's update used (0 without
    /// `collision_limit`).
    pub collision_multiplier: f32,
    /// Wall time (s) from the end of the iteration before to the end of this one, where the
    /// loop measures it (`train`; 0 elsewhere): with `overlap_update` less than the phases'
    /// sum.
    pub wall_s: f64,
}

impl IterationRecord {
    /// Environment steps per second of the whole iteration.
    pub fn consumed_per_s(&self, steps: u64) -> f64 {
        steps as f64 / (self.env_s + self.inference_s + self.update_s).max(1e-9)
    }
}

/// The run's log, a row per rollout.
pub const ITERATIONS_FILE: &str = "iterations.csv";

const ITERATIONS_HEADER: [&str; 16] = [
    "iteration",
    "env_steps",
    "episodes",
    "mean_return",
    "collisions",
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clip_fraction",
    "env_s",
    "inference_s",
    "update_s",
    "cost_value_loss",
    "collision_multiplier",
    "near_misses",
];

#[derive(Serialize)]
struct IterationRow {
    iteration: u64,
    env_steps: u64,
    episodes: u64,
    mean_return: Fixed<4>,
    collisions: u64,
    policy_loss: Shortest<f32>,
    value_loss: Shortest<f32>,
    entropy: Shortest<f32>,
    approx_kl: Shortest<f32>,
    clip_fraction: Shortest<f32>,
    env_s: Fixed<4>,
    inference_s: Fixed<4>,
    update_s: Fixed<4>,
    cost_value_loss: Shortest<f32>,
    collision_multiplier: Shortest<f32>,
    near_misses: u64,
}

/// What a run did.
pub struct PpoOutcome {
    /// The iterations this call ran.
    pub iterations: Vec<IterationRecord>,
    pub learner: PpoLearner,
    pub progress: PpoProgress,
}

/// `huauv train --algo ppo`'s settings as given (the command line's flags, or the Python
/// trainer's keyword arguments), before they are a run's [`PpoOptions`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PpoSettings {
    /// One scene, or a comma-separated list (default `env1`).
    pub scene: Option<String>,
    /// Default `air`.
    pub domain: Option<String>,
    pub out: Option<PathBuf>,
    pub resume: Option<PathBuf>,
    /// A `PpoConfig` TOML file (any subset of its settings).
    pub config: Option<PathBuf>,
    pub envs: Option<usize>,
    pub seed: Option<u64>,
    pub episode_steps: Option<u32>,
    pub hidden: Option<usize>,
    /// Default 1,000,000.
    pub env_steps: Option<u64>,
    /// Default 0 (none).
    pub snapshot_every: Option<u64>,
    /// Default 10.
    pub checkpoint_every: Option<u64>,
}

impl PpoSettings {
    /// The run these settings describe, or why they describe none: `out` or `resume` (not
    /// both); a resumed run takes its checkpoint's settings, so only `env_steps` and the
    /// checkpoint and snapshot periods go with `resume`.
    pub fn options(&self) -> Result<PpoOptions> {
        let origin = "train --algo ppo";
        let resume = self.resume.is_some();
        let out = match (&self.out, &self.resume) {
            (Some(_), Some(_)) => {
                return Err(Error::State(format!(
                    "{origin}: give --out (a new run) or --resume (a run to go on), not both"
                )));
            }
            (Some(out), None) | (None, Some(out)) => out.clone(),
            (None, None) => {
                return Err(Error::State(format!(
                    "{origin}: give the run folder with --out (or --resume)"
                )));
            }
        };
        if resume
            && (self.config.is_some()
                || self.envs.is_some()
                || self.seed.is_some()
                || self.episode_steps.is_some()
                || self.hidden.is_some())
        {
            return Err(Error::State(format!(
                "{origin} --resume: the run goes on with its checkpoint's settings; give only --env-steps (the total)"
            )));
        }
        let mut config = PpoConfig::from_file(self.config.as_deref())?;
        config.envs = self.envs.unwrap_or(config.envs);
        config.seed = self.seed.unwrap_or(config.seed);
        config.episode_steps = self.episode_steps.unwrap_or(config.episode_steps);
        config.hidden = self.hidden.unwrap_or(config.hidden);
        config.validate(origin)?;
        Ok(PpoOptions {
            scenes: self
                .scene
                .as_deref()
                .unwrap_or("env1")
                .split(',')
                .map(|name| Scene::load(name.trim()))
                .collect::<Result<Vec<_>>>()?,
            domain: self.domain.as_deref().unwrap_or("air").parse()?,
            vehicle: VehicleParams::builtin(),
            config,
            env_steps: self.env_steps.unwrap_or(1_000_000),
            out: Some(out),
            resume,
            checkpoint_every: self.checkpoint_every.unwrap_or(10),
            snapshot_every: self.snapshot_every.unwrap_or(0),
        })
    }
}

/// The settings the run of `options` trains with: `options.config`, or, resumed, its
/// checkpoint's.
pub fn run_config(options: &PpoOptions) -> Result<PpoConfig> {
    match (&options.out, options.resume) {
        (Some(out), true) => {
            checkpoint::settings(&out.join(crate::agents::dsac::policy_file::CHECKPOINT_DIR))
        }
        _ => Ok(options.config.clone()),
    }
}

/// The learner's side of a run (see the module docs).
pub struct PpoRun {
    learner: PpoLearner,
    scale: RewardScale,
    progress: PpoProgress,
    /// The iterations the run is to have done at its end.
    iterations: u64,
    input: NetworkInput,
    targets: usize,
    shuffle: SimRng,
    log: Option<Appender>,
    options: PpoOptions,
    notes: String,
    /// Rollouts taken one by one ([`PpoRun::take`]), rewards scaled, waiting to make a batch.
    pending: Vec<CollectedRollout>,
    /// Rollouts learnt from that acted with older weights than the learner's newest.
    stale_rollouts: u64,
    /// Rollouts taken after the run's last iteration (async mode's collectors still running).
    dropped_rollouts: u64,
    /// PPO-Lagrangian's multiplier lambda (with `collision_limit`).
    collision_multiplier: f32,
}

impl PpoRun {
    /// Opens the run `options` describe: new, or resumed from the checkpoint in `options.out`
    /// (its settings then hold, not `options.config`'s; the log is cut back to it).
    pub fn open(options: &PpoOptions) -> Result<PpoRun> {
        let ckpt_dir = options
            .out
            .as_ref()
            .map(|out| out.join(crate::agents::dsac::policy_file::CHECKPOINT_DIR));
        let resumed = match (&ckpt_dir, options.resume) {
            (Some(dir), true) => Some(checkpoint::load(dir)?),
            (None, true) => {
                return Err(Error::State(
                    "ppo: resume needs the run folder (out)".into(),
                ));
            }
            (Some(dir), false) if dir.exists() => {
                return Err(Error::State(format!(
                    "ppo: {} already holds a checkpoint; resume it or give a new folder",
                    dir.display()
                )));
            }
            // A log without a checkpoint is another run's: appending would mix the two.
            (Some(dir), false) if dir.with_file_name(ITERATIONS_FILE).exists() => {
                return Err(Error::State(format!(
                    "ppo: {} already holds a run ({ITERATIONS_FILE}); give a new folder",
                    dir.with_file_name("").display()
                )));
            }
            _ => None,
        };
        let cfg = match &resumed {
            Some((learner, ..)) => learner.config.clone(),
            None => options.config.clone(),
        };
        cfg.validate("ppo")?;
        let shape = Envs::shape(
            &options.scenes,
            options.domain,
            &options.vehicle,
            &cfg.env_settings(),
        )?;
        let targets = shape.n_targets;
        let input = shape.input_for(NetworkInput::of(&policy_settings(&cfg)));
        let d = cfg.observation_frames * input.input_len(shape.observation_len, targets);
        let (learner, progress, scale, multiplier) = match resumed {
            Some((learner, progress, scale, multiplier)) => {
                if learner.obs_dim != d || learner.action_dim != shape.action_len {
                    return Err(Error::State(format!(
                        "ppo: the checkpoint's networks take {} inputs and give {} action values, this scene's task has {d} and {}",
                        learner.obs_dim, learner.action_dim, shape.action_len
                    )));
                }
                (learner, progress, scale, multiplier)
            }
            None => (
                PpoLearner::new(cfg.clone(), d, shape.action_len),
                PpoProgress::default(),
                RewardScale::new(cfg.envs, cfg.gamma),
                cfg.lagrange_init,
            ),
        };
        let shuffle =
            crate::rng::stream(stream_key(cfg.seed, progress.iterations), "ppo/minibatches");
        let log = match &options.out {
            Some(out) => {
                std::fs::create_dir_all(out).map_err(|source| Error::Io {
                    path: out.clone(),
                    action: "create folder",
                    source,
                })?;
                let path = out.join(ITERATIONS_FILE);
                if options.resume {
                    crate::csv_io::truncate_log(&path, progress.iterations)?;
                }
                Some(Appender::open(path, &ITERATIONS_HEADER)?)
            }
            None => None,
        };
        let iterations = options.env_steps.div_ceil(cfg.batch_size() as u64).max(1);
        let notes = format!(
            "PPO, from the task's reward alone (no teacher, no guard); {} envs x {} steps per rollout, seed {}",
            cfg.envs, cfg.rollout_steps, cfg.seed
        );
        Ok(PpoRun {
            learner,
            scale,
            progress,
            iterations,
            input,
            targets,
            shuffle,
            log,
            options: PpoOptions {
                config: cfg,
                ..options.clone()
            },
            notes,
            pending: Vec::new(),
            stale_rollouts: 0,
            dropped_rollouts: 0,
            collision_multiplier: multiplier,
        })
    }

    /// The run's settings (a resumed run's own).
    pub fn config(&self) -> &PpoConfig {
        &self.learner.config
    }

    pub fn progress(&self) -> PpoProgress {
        self.progress
    }

    /// The iterations the run has at its end.
    pub fn iterations(&self) -> u64 {
        self.iterations
    }

    pub fn done(&self) -> bool {
        self.progress.iterations >= self.iterations
    }

    pub fn stale_rollouts(&self) -> u64 {
        self.stale_rollouts
    }

    pub fn dropped_rollouts(&self) -> u64 {
        self.dropped_rollouts
    }

    /// The run's envs cut into `collectors` equal blocks, each a collector's spec.
    pub fn collector_specs(&self, collectors: usize) -> Result<Vec<CollectorSpec>> {
        CollectorSpec::blocks(
            &self.options.scenes,
            self.options.domain,
            &self.options.vehicle,
            self.config(),
            self.progress.iterations,
            collectors,
        )
    }

    /// The networks the next rollouts act with, in this process.
    pub fn acting_nets(&self) -> ActerNets {
        self.learner.acting_nets()
    }

    /// The same, for collectors elsewhere.
    pub fn acting_weights(&self) -> Result<ActingWeights> {
        ActingWeights::of(&self.learner, self.progress.iterations)
    }

    /// One iteration from one rollout of every collector (any order; they are taken in env
    /// order, and must cover the run's envs once): the batch `train` makes in one process,
    /// its rewards scaled step by step over all its envs as `train`'s are.
    pub fn iterate(&mut self, mut parts: Vec<CollectedRollout>) -> Result<IterationRecord> {
        if self.done() {
            return Err(Error::State(format!(
                "ppo: the run is done ({} iterations); there is no iteration to take rollouts for",
                self.iterations
            )));
        }
        if !self.pending.is_empty() {
            return Err(Error::State(
                "ppo: rollouts taken one by one are waiting; a run takes them one way".into(),
            ));
        }
        parts.sort_by_key(|p| p.first_env);
        let mut next = 0;
        for p in &parts {
            self.check_part(p)?;
            if p.first_env != next {
                return Err(Error::State(format!(
                    "ppo: the rollouts of an iteration cover envs 0..{next} and then start at env {}; each of the run's {} envs once",
                    p.first_env,
                    self.config().envs
                )));
            }
            next += p.rollout.envs;
        }
        if next != self.config().envs {
            return Err(Error::State(format!(
                "ppo: the rollouts of an iteration cover {next} envs, the run has {}",
                self.config().envs
            )));
        }
        let cfg = self.learner.config.clone();
        let extra = cfg.collision_ramp_extra(self.progress.env_steps);
        for p in parts.iter_mut() {
            p.add_to_collision_rewards(extra);
        }
        let mut batch = Batch::of(&parts)?;
        if cfg.normalize_rewards {
            self.scale
                .scale_rewards(&mut batch.rollout, 0, cfg.reward_clip);
        }
        self.learn(batch)
    }

    /// Takes one collector's rollout as it comes (async mode): its rewards are scaled now,
    /// its envs' steps in order; once the rollouts waiting hold the run's envs' worth, they
    /// make an iteration's batch, in the order they came, and the iteration is returned. A
    /// rollout after the run's last iteration is dropped (counted).
    pub fn take(&mut self, mut part: CollectedRollout) -> Result<Option<IterationRecord>> {
        if self.done() {
            self.dropped_rollouts += 1;
            return Ok(None);
        }
        self.check_part(&part)?;
        let cfg = &self.learner.config;
        part.add_to_collision_rewards(cfg.collision_ramp_extra(self.progress.env_steps));
        if cfg.normalize_rewards {
            self.scale
                .scale_rewards(&mut part.rollout, part.first_env, cfg.reward_clip);
        }
        self.pending.push(part);
        let waiting: usize = self.pending.iter().map(|p| p.rollout.envs).sum();
        if waiting < self.config().envs {
            return Ok(None);
        }
        let parts = std::mem::take(&mut self.pending);
        let batch = Batch::of(&parts)?;
        self.learn(batch).map(Some)
    }

    /// A rollout of envs of this run, of its length and its networks' input.
    fn check_part(&self, p: &CollectedRollout) -> Result<()> {
        let cfg = self.config();
        let r = &p.rollout;
        let (d, a) = (self.learner.obs_dim, self.learner.action_dim);
        let k = r.envs * cfg.rollout_steps;
        if r.envs == 0
            || p.first_env + r.envs > cfg.envs
            || r.rewards.len() != k
            || r.inputs.len() != k * d
            || r.pre_tanh.len() != a * k
            || [
                r.log_probs.len(),
                r.values.len(),
                r.ended.len(),
                r.end_values.len(),
            ]
            .iter()
            .any(|&l| l != k)
            || r.last_values.len() != r.envs
        {
            return Err(Error::State(format!(
                "ppo: a rollout of envs {}..{} ({} values, {} inputs of each step) is not one of this run's ({} envs, {} steps, {d} inputs)",
                p.first_env,
                p.first_env + r.envs,
                r.rewards.len(),
                r.inputs.len() / r.rewards.len().max(1),
                cfg.envs,
                cfg.rollout_steps
            )));
        }
        if p.actor_iteration > self.progress.iterations {
            return Err(Error::State(format!(
                "ppo: a rollout acted with the weights of iteration {}, the run is at iteration {}",
                p.actor_iteration, self.progress.iterations
            )));
        }
        Ok(())
    }

    /// GAE and the update on `batch` (rewards scaled), the log's row, a checkpoint or a
    /// snapshot when due.
    fn learn(&mut self, batch: Batch) -> Result<IterationRecord> {
        let iteration = self.progress.iterations;
        let cfg = self.learner.config.clone();
        let per_iteration = cfg.batch_size() as u64;
        let lr = if cfg.anneal_lr {
            cfg.lr * (1.0 - iteration as f64 / self.iterations as f64)
        } else {
            cfg.lr
        };
        self.stale_rollouts += batch.stale(iteration);
        let mut record = IterationRecord {
            iteration,
            env_steps: self.progress.env_steps + per_iteration,
            env_s: batch.env_s,
            inference_s: batch.inference_s,
            ..Default::default()
        };
        let mut return_sum = 0.0f64;
        for e in &batch.episodes {
            record.episodes += 1;
            return_sum += e.episode_return;
            record.collisions += e.collided as u64;
        }
        record.near_misses = batch.near_miss_charges;
        batch.rollout.check_finite(iteration)?;
        if let Some(limit) = cfg.collision_limit {
            // Dual ascent on the constraint, from this rollout's ended episodes.
            if record.episodes > 0 {
                let share = record.collisions as f32 / record.episodes as f32;
                self.collision_multiplier =
                    (self.collision_multiplier + cfg.lagrange_lr * (share - limit)).max(0.0);
            }
            record.collision_multiplier = self.collision_multiplier;
        }
        let costs = cfg.collision_limit.map(|_| batch.costs());
        let clock = std::time::Instant::now();
        record.update = self.learner.update(
            &batch.rollout,
            lr,
            &mut self.shuffle,
            Some((self.input, self.targets)),
            costs.as_deref().map(|costs| CollisionCost {
                costs,
                multiplier: self.collision_multiplier,
            }),
        );
        record.update_s = clock.elapsed().as_secs_f64();
        if !(record.update.policy_loss.is_finite() && record.update.value_loss.is_finite()) {
            return Err(Error::State(format!(
                "ppo: the loss became non-finite in iteration {iteration} (policy {}, value {}); lower lr",
                record.update.policy_loss, record.update.value_loss
            )));
        }
        record.mean_return = if record.episodes > 0 {
            return_sum / record.episodes as f64
        } else {
            f64::NAN
        };
        self.progress.iterations = iteration + 1;
        self.progress.env_steps += per_iteration;
        self.progress.episodes += record.episodes;
        if let Some(log) = self.log.as_mut() {
            let u = &record.update;
            log.append(&IterationRow {
                iteration,
                env_steps: record.env_steps,
                episodes: record.episodes,
                mean_return: Fixed(record.mean_return),
                collisions: record.collisions,
                policy_loss: Shortest(u.policy_loss),
                value_loss: Shortest(u.value_loss),
                entropy: Shortest(u.entropy),
                approx_kl: Shortest(u.approx_kl),
                clip_fraction: Shortest(u.clip_fraction),
                env_s: Fixed(record.env_s),
                inference_s: Fixed(record.inference_s),
                update_s: Fixed(record.update_s),
                cost_value_loss: Shortest(u.cost_value_loss),
                collision_multiplier: Shortest(record.collision_multiplier),
                near_misses: record.near_misses,
            })?;
        }
        let every = |k: u64| k > 0 && self.progress.iterations % k == 0;
        let snapshot = every(self.options.snapshot_every);
        if self.done() || snapshot || every(self.options.checkpoint_every) {
            self.save(snapshot)?;
        }
        Ok(record)
    }

    /// Writes the checkpoint (and, with `snapshot`, the policy folder of this many env steps);
    /// returns the checkpoint's folder.
    fn save(&self, snapshot: bool) -> Result<Option<PathBuf>> {
        let Some(out) = &self.options.out else {
            return Ok(None);
        };
        let dir = checkpoint::save(
            out,
            &self.learner,
            self.progress,
            &self.scale,
            self.collision_multiplier,
            &self.notes,
        )?;
        if snapshot {
            checkpoint::export_policy(
                &dir,
                &crate::learn::snapshot_dir(out, self.progress.env_steps),
                &format!("snapshot at {} env steps", self.progress.env_steps),
            )?;
        }
        Ok(Some(dir))
    }

    /// Writes a checkpoint now (a run stopped between iterations resumes from it); returns
    /// its folder.
    pub fn checkpoint(&self) -> Result<PathBuf> {
        self.save(false)?
            .ok_or_else(|| Error::State("ppo: this run has no folder to checkpoint into".into()))
    }

    /// The learner, its progress, and the records given.
    pub fn into_outcome(self, iterations: Vec<IterationRecord>) -> PpoOutcome {
        PpoOutcome {
            iterations,
            learner: self.learner,
            progress: self.progress,
        }
    }
}

/// One iteration's rollouts side by side, their episodes in the order `train`'s loop meets
/// them (step by step, each step's envs in batch order), the slowest collector's time.
struct Batch {
    rollout: Rollout,
    episodes: Vec<EpisodeEnd>,
    /// Where in the rollout (time-major) an episode ended in a collision.
    collided_at: Vec<usize>,
    near_miss_charges: u64,
    env_s: f64,
    inference_s: f64,
    actor_iterations: Vec<u64>,
}

impl Batch {
    fn of(parts: &[CollectedRollout]) -> Result<Batch> {
        let rollout = Rollout::side_by_side(&parts.iter().map(|p| &p.rollout).collect::<Vec<_>>())?;
        // Each episode's column in the batch: its part's first column and its env there.
        let mut keyed = Vec::new();
        let mut column = 0usize;
        for p in parts {
            for e in &p.episodes {
                keyed.push(((e.step, column + (e.env as usize - p.first_env)), *e));
            }
            column += p.rollout.envs;
        }
        keyed.sort_by_key(|(key, _)| *key);
        let collided_at = keyed
            .iter()
            .filter(|(_, e)| e.collided)
            .map(|((step, column), _)| *step as usize * rollout.envs + column)
            .collect();
        let slowest = |f: fn(&CollectedRollout) -> f64| parts.iter().map(f).fold(0.0, f64::max);
        Ok(Batch {
            rollout,
            episodes: keyed.into_iter().map(|(_, e)| e).collect(),
            collided_at,
            near_miss_charges: parts.iter().map(|p| p.near_miss_charges).sum(),
            env_s: slowest(|p| p.env_s),
            inference_s: slowest(|p| p.inference_s),
            actor_iterations: parts.iter().map(|p| p.actor_iteration).collect(),
        })
    }

    /// The collision cost of each step (time-major): 1 where an episode collided.
    fn costs(&self) -> Vec<f32> {
        let mut costs = vec![0.0; self.rollout.len()];
        for &k in &self.collided_at {
            costs[k] = 1.0;
        }
        costs
    }

    /// The rollouts that acted with weights older than `iteration`'s.
    fn stale(&self, iteration: u64) -> u64 {
        self.actor_iterations
            .iter()
            .filter(|&&a| a < iteration)
            .count() as u64
    }
}

/// Trains until `options.env_steps` environment steps are done (a resumed run counts the
/// ones it has); `on_iteration` sees each iteration. One collector of all the run's envs, in
/// this process, acting with the learner's own networks.
pub fn train(
    options: &PpoOptions,
    on_iteration: &mut dyn FnMut(&IterationRecord),
) -> Result<PpoOutcome> {
    let mut run = PpoRun::open(options)?;
    let spec = run.collector_specs(1)?.remove(0);
    let mut collector = PpoCollector::new(&spec)?;
    let mut records = Vec::new();
    let overlap = run.config().overlap_update;
    let mut clock = std::time::Instant::now();
    let mut acting = (run.acting_nets(), run.progress().iterations);
    let mut part = Some(collector.collect(&acting.0, acting.1)?);
    while !run.done() {
        let more = run.progress().iterations + 1 < run.iterations();
        // Overlapped, the collector fills rollout i + 1 on its own thread while the learner
        // updates on rollout i, with the weights rollout i acted with (one update old).
        let (record, next) = std::thread::scope(|scope| {
            let next = (overlap && more).then(|| {
                let (nets, iteration) = (&acting.0, acting.1);
                let collector = &mut collector;
                scope.spawn(move || collector.collect(nets, iteration))
            });
            let record = run.iterate(vec![part.take().expect("a rollout waits")]);
            let next = next.map(|handle| {
                handle.join().unwrap_or_else(|_| {
                    Err(Error::State("ppo: the collector's thread panicked".into()))
                })
            });
            (record, next)
        });
        let mut record = record?;
        acting = (run.acting_nets(), run.progress().iterations);
        // Not overlapped, the next rollout acts with the weights this update made.
        part = match next {
            Some(next) => Some(next?),
            None if more => Some(collector.collect(&acting.0, acting.1)?),
            None => None,
        };
        record.wall_s = clock.elapsed().as_secs_f64();
        clock = std::time::Instant::now();
        on_iteration(&record);
        records.push(record);
    }
    Ok(run.into_outcome(records))
}
