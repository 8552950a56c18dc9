//! DSAC on the native vector env, in the style of FastTD3 and Parallel Q-Learning: the
//! paper's K workers become hundreds of envs stepped together. Each step the actor acts on
//! every env's input in one network call (tanh-Gaussian samples from seeded noise; uniform
//! random actions during the warm-up), the vector env steps once, every transition enters the
//! one replay buffer, and the learner makes the updates the update-to-data ratio allows
//! (`updates_per_step` per env step, so `updates_per_step * envs` per vector step). The
//! learner, its update, the buffer and the checkpoint are DSAC's own; the guard, a teacher and
//! the imitation terms are not used: the bare network learns from the task's reward and the
//! training-only shaping alone.

use std::path::PathBuf;
use std::time::Instant;

use burn::prelude::*;
use rand::RngExt;
use rand_distr::StandardNormal;
use serde::Serialize;

use super::algorithm::{Learner, UpdateStats};
use super::checkpoint::{self, Progress};
use super::replay::ReplayBuffer;
use super::train::{normals, update_stream};
use crate::agents::dsac::{DsacConfig, EpisodeEnd, NetworkInput, Residual};
use crate::csv_io::{Appender, Fixed, Shortest};
use crate::error::{Error, Result};
use crate::learn::vector_envs::{EnvSettings, Envs};
use crate::physics::VehicleParams;
use crate::scene::{Domain, Scene};

/// Names this path in errors about its settings.
const ORIGIN: &str = "dsac on the vector env";

/// What `huauv train --algo dsac --envs N` is given.
#[derive(Clone, Debug)]
pub struct VectorOptions {
    /// The scenes trained in, `envs / scenes` envs each (the envs must split evenly).
    pub scenes: Vec<Scene>,
    pub domain: Domain,
    pub vehicle: VehicleParams,
    /// DSAC's settings: `batch_size`, `updates_per_step` (per env step), `warmup_steps`,
    /// `gamma`, the shaping, the networks. `guarded` must be off.
    pub config: DsacConfig,
    /// Envs stepped together.
    pub envs: usize,
    /// Vector env threads (0: one per core).
    pub threads: usize,
    /// Share of each scene's envs that see only the sonar's sectors (as PPO's).
    pub narrow_view_fraction: f32,
    /// Environment steps to train for (rounded up to whole iterations).
    pub env_steps: u64,
    /// Vector steps per iteration, one row of the log each.
    pub iteration_steps: usize,
    /// The run folder: `iterations.csv` and the checkpoint (`dsac:FOLDER` loads it).
    pub out: Option<PathBuf>,
    /// A checkpoint every this many iterations (0: only at the end).
    pub checkpoint_every: u64,
    /// A policy folder every this many iterations (0: none), `snapshots/<env steps>/` in the
    /// run folder (what `dsac:FOLDER` loads): the snapshots a selection on validation seeds
    /// chooses from, taken at env-step counts fixed by the settings, not by the clock.
    pub snapshot_every: u64,
    /// Recorded in the checkpoint (command line, code revision).
    pub notes: String,
}

impl VectorOptions {
    /// `envs` envs over `scenes` for `env_steps` steps, with `config`'s settings made bare,
    /// the rest this path's defaults (half the envs on the sonar's view, as PPO; 16 vector
    /// steps per iteration; a checkpoint every 25 iterations).
    pub fn new(
        scenes: Vec<Scene>,
        domain: Domain,
        config: DsacConfig,
        envs: usize,
        env_steps: u64,
    ) -> VectorOptions {
        VectorOptions {
            scenes,
            domain,
            vehicle: VehicleParams::builtin(),
            config: DsacConfig {
                guarded: false,
                ..config
            },
            envs,
            threads: 0,
            narrow_view_fraction: 0.5,
            env_steps,
            iteration_steps: 16,
            out: None,
            checkpoint_every: 25,
            snapshot_every: 0,
            notes: String::new(),
        }
    }

    /// Environment steps in one iteration.
    pub fn iteration_env_steps(&self) -> u64 {
        (self.envs * self.iteration_steps) as u64
    }

    /// Refuses what this path does not do, naming the setting.
    pub fn check(&self) -> Result<()> {
        let c = &self.config;
        c.validate(ORIGIN)?;
        let refuse = |field: &str, message: &str| Err(Error::invalid(ORIGIN, field, message));
        if self.envs == 0 {
            return refuse("envs", "must be at least 1");
        }
        if self.iteration_steps == 0 {
            return refuse("iteration_steps", "must be at least 1");
        }
        if !(0.0..=1.0).contains(&self.narrow_view_fraction) {
            return refuse("narrow_view_fraction", "must be in [0, 1]");
        }
        if c.guarded {
            return refuse(
                "guarded",
                "the vector collector trains the bare network (guarded = false, --unguarded); the guard acts per env, not on the batch",
            );
        }
        if c.guard_imitation != 0.0 {
            return refuse(
                "guard_imitation",
                "needs the guard, which this path has not",
            );
        }
        if c.behaviour_imitation != 0.0 {
            return refuse(
                "behaviour_imitation",
                "is for a run started from a taught actor, which this path does not take",
            );
        }
        if c.residual != Residual::None {
            return refuse(
                "residual",
                "this path's actor gives the command (none only)",
            );
        }
        if c.episode_end != EpisodeEnd::Fixed {
            return refuse(
                "episode_end",
                "episodes end as the vector env ends them (fixed only)",
            );
        }
        Ok(())
    }
}

/// One iteration: `iteration_steps` vector steps and the updates after each.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct IterationRecord {
    pub iteration: u64,
    /// Environment steps and updates done by the end of the iteration.
    pub env_steps: u64,
    pub updates: u64,
    /// Episodes that ended in this iteration, their mean return (shaped, as trained) and
    /// collisions.
    pub episodes: u64,
    pub mean_return: f64,
    pub collisions: u64,
    /// The iteration's last update (all zero before learning starts).
    pub stats: UpdateStats,
    /// Wall time of the iteration's phases (s): stepping the envs; the network call, the noise
    /// and moving the rows into the buffer; the updates.
    pub env_s: f64,
    pub inference_s: f64,
    pub update_s: f64,
}

impl IterationRecord {
    /// Environment steps per second of the whole iteration.
    pub fn consumed_per_s(&self, steps: u64) -> f64 {
        steps as f64 / (self.env_s + self.inference_s + self.update_s).max(1e-9)
    }
}

/// The run's log, a row per iteration.
pub const ITERATIONS_FILE: &str = "iterations.csv";

const ITERATIONS_HEADER: [&str; 14] = [
    "iteration",
    "env_steps",
    "updates",
    "episodes",
    "mean_return",
    "collisions",
    "critic_loss",
    "actor_loss",
    "alpha",
    "q_mean",
    "entropy",
    "env_s",
    "inference_s",
    "update_s",
];

#[derive(Serialize)]
struct IterationRow {
    iteration: u64,
    env_steps: u64,
    updates: u64,
    episodes: u64,
    mean_return: Fixed<4>,
    collisions: u64,
    critic_loss: Shortest<f32>,
    actor_loss: Shortest<f32>,
    alpha: Shortest<f32>,
    q_mean: Shortest<f32>,
    entropy: Shortest<f32>,
    env_s: Fixed<4>,
    inference_s: Fixed<4>,
    update_s: Fixed<4>,
}

/// What a run did.
pub struct VectorOutcome {
    pub iterations: Vec<IterationRecord>,
    pub learner: Learner,
    pub progress: Progress,
}

/// Trains until `options.env_steps` environment steps are done; `on_iteration` sees each
/// iteration.
pub fn train(
    options: &VectorOptions,
    on_iteration: &mut dyn FnMut(&IterationRecord),
) -> Result<VectorOutcome> {
    options.check()?;
    let cfg = options.config.clone();
    if let Some(out) = &options.out {
        let ckpt = out.join(checkpoint::CHECKPOINT_DIR);
        // A log or a checkpoint there is another run's: appending would mix the two.
        for held in [ckpt, out.join(ITERATIONS_FILE)] {
            if held.exists() {
                return Err(Error::State(format!(
                    "{ORIGIN}: {} already holds a run ({}); give a new folder",
                    out.display(),
                    held.display()
                )));
            }
        }
    }
    let mut envs = Envs::new(
        &options.scenes,
        options.domain,
        &options.vehicle,
        &EnvSettings {
            learner: "dsac",
            envs: options.envs,
            episode_steps: cfg.episode_steps,
            approach_reward_per_m: cfg.approach_reward_per_m,
            collision_reward: cfg.collision_reward,
            clearance_reward_per_m: cfg.clearance_reward_per_m,
            clearance_margin_m: cfg.clearance_margin_m,
            clearance_potential: None,
            start_near_obstacles: cfg
                .start_near_obstacles_fraction
                .map(|f| (f, crate::scene::DEFAULT_START_NEAR_OBSTACLES_M)),
            near_miss_m: cfg.near_miss_m,
            near_miss_ends: None,
            approach_geodesic: None,
            gamma: cfg.gamma,
            approach_discount: None,
            threads: options.threads,
            narrow_view_fraction: options.narrow_view_fraction,
            vehicles: None,
        },
    )?;
    let n = options.envs;
    let input = envs.shape_of().input_for(NetworkInput::of(&cfg));
    let (obs_len, targets, a) = (envs.observation_len, envs.n_targets, envs.action_len);
    let d = input.input_len(obs_len, targets);
    if cfg.range_memory_s > 0.0 && envs.vertical {
        return Err(Error::invalid(
            ORIGIN,
            "range_memory_s",
            "a range memory acts in the 2-D task only (the policy would refuse the 3-D task)",
        ));
    }
    // With `range_memory_s`, each env's memory of its episode's range returns, as the policy
    // keeps one wherever it acts.
    let mut memories = (cfg.range_memory_s > 0.0)
        .then(|| envs.range_memories(cfg.range_memory_s, cfg.range_memory_reach_m));
    let mut learner = Learner::new(cfg.clone(), d, a);
    let mut replay = ReplayBuffer::with_action_dim(cfg.replay_capacity, d, a);
    let seeds: Vec<Option<u64>> = (0..n)
        .map(|i| {
            Some(crate::rng::mix64(
                cfg.seed ^ crate::rng::mix64(i as u64 ^ 0xD5AC_0EC),
            ))
        })
        .collect();
    envs.reset(&seeds)?;
    let mut noise = crate::rng::stream(cfg.seed, "dsac/vector/actions");
    let mut log = match &options.out {
        Some(out) => {
            std::fs::create_dir_all(out).map_err(|source| Error::Io {
                path: out.clone(),
                action: "create folder",
                source,
            })?;
            Some(Appender::open(
                out.join(ITERATIONS_FILE),
                &ITERATIONS_HEADER,
            )?)
        }
        None => None,
    };
    let notes = format!(
        "DSAC on the native vector env, bare (no guard, no teacher): {} envs, {} updates per env step, batch {}, seed {}; {}",
        n, cfg.updates_per_step, cfg.batch_size, cfg.seed, options.notes
    );
    let per_iteration = options.iteration_env_steps();
    let iterations = options.env_steps.div_ceil(per_iteration).max(1);
    // Learning starts once the warm-up is done and a batch can be drawn, as in `Trainer`.
    let learn_from = cfg.warmup_steps.max(cfg.batch_size as u64);
    let mut steps_learning = 0u64;
    let mut progress = Progress::default();
    let mut last_stats = UpdateStats::default();
    let plain = learner.device.clone().without_autodiff();

    let mut current = Vec::with_capacity(n * d);
    envs.current_inputs(&input, memories.as_deref_mut(), &mut current);
    let mut next = Vec::with_capacity(n * d);
    // The last inputs of the episodes that ended this step, one row per env (read where ended).
    let mut finals = vec![0.0f32; n * d];
    let mut row = Vec::with_capacity(d);
    let mut actions = vec![0.0f32; a * n];
    let mut records = Vec::new();
    for iteration in 0..iterations {
        let mut record = IterationRecord {
            iteration,
            ..Default::default()
        };
        let mut return_sum = 0.0f64;
        for _ in 0..options.iteration_steps {
            let clock = Instant::now();
            if progress.env_steps < cfg.warmup_steps {
                for a in actions.iter_mut() {
                    *a = noise.random_range(-1.0..=1.0);
                }
            } else {
                // One call of the actor on every env's input: tanh(mu + sigma eps).
                let actor = learner.actor.valid();
                let obs = Tensor::<2>::from_data(TensorData::new(current.clone(), [n, d]), &plain);
                let (mean, log_std) = actor.forward(obs);
                let (mean, log_std) = (to_vec(mean)?, to_vec(log_std)?);
                for k in 0..a * n {
                    let eps: f32 = noise.sample(StandardNormal);
                    actions[k] = (mean[k] + log_std[k].exp() * eps).tanh();
                }
            }
            record.inference_s += clock.elapsed().as_secs_f64();

            let clock = Instant::now();
            envs.step(&actions)?;
            record.env_s += clock.elapsed().as_secs_f64();

            let clock = Instant::now();
            // An ended episode's last input, from its own memory before the reset forgets it;
            // then every env's next input, a fresh memory where an episode begins.
            for i in 0..n {
                let (rows, j) = envs.row(i);
                if !rows.episode_done[j] {
                    continue;
                }
                row.clear();
                envs.network_inputs(
                    i,
                    &rows.final_observations[j * obs_len..(j + 1) * obs_len],
                    &input,
                    memories.as_mut().map(|m| std::slice::from_mut(&mut m[i])),
                    &mut row,
                );
                finals[i * d..(i + 1) * d].copy_from_slice(&row);
                if let Some(m) = memories.as_mut() {
                    m[i].reset();
                }
            }
            envs.current_inputs(&input, memories.as_deref_mut(), &mut next);
            for i in 0..n {
                let (rows, j) = envs.row(i);
                let reward = rows.rewards[j];
                if !reward.is_finite() {
                    return Err(Error::State(format!(
                        "{ORIGIN}: env {i} gave a non-finite reward ({reward}) in iteration {iteration}"
                    )));
                }
                if !rows.info.active[j] {
                    // A team's vehicle out of its episode while the team's goes on: no step.
                    continue;
                }
                let ended = rows.episode_done[j];
                // Where an episode ended, the row holds the next one's first observation; the
                // transition's is the last one, before the reset.
                let next_obs = if ended {
                    &finals[i * d..(i + 1) * d]
                } else {
                    &next[i * d..(i + 1) * d]
                };
                // Terminal (no bootstrap) at a collision or a failed step, as the workers have
                // it; a truncation at the horizon bootstraps.
                let info = if ended { &rows.final_info } else { &rows.info };
                let done = rows.terminated[j] || info.error[j];
                if next_obs.iter().any(|v| !v.is_finite()) {
                    return Err(Error::State(format!(
                        "{ORIGIN}: env {i} gave a non-finite observation in iteration {iteration}"
                    )));
                }
                replay.push_row(
                    &current[i * d..(i + 1) * d],
                    &actions[a * i..a * (i + 1)],
                    reward,
                    next_obs,
                    done,
                    None,
                );
                if ended {
                    record.episodes += 1;
                    return_sum += rows.episode_return[j];
                    record.collisions += rows.final_info.collided[j] as u64;
                }
            }
            std::mem::swap(&mut current, &mut next);
            progress.env_steps += n as u64;
            record.inference_s += clock.elapsed().as_secs_f64();

            let clock = Instant::now();
            if replay.len() as u64 >= learn_from {
                steps_learning += n as u64;
                let due = (cfg.updates_per_step as f64 * steps_learning as f64) as u64;
                while progress.updates < due {
                    let mut rng = update_stream(cfg.seed, progress.updates);
                    let batch = replay.sample(cfg.batch_size, &mut rng);
                    let eps_next = normals(&mut rng, cfg.batch_size * a);
                    let eps_pi = normals(&mut rng, cfg.batch_size * a);
                    last_stats = learner.update(&batch, &eps_next, &eps_pi);
                    progress.updates = learner.updates;
                    if !last_stats.critic_loss.is_finite() || !last_stats.actor_loss.is_finite() {
                        return Err(Error::State(format!(
                            "{ORIGIN}: training diverged at update {}: critic loss {}, actor loss {} (the last checkpoint is kept)",
                            progress.updates, last_stats.critic_loss, last_stats.actor_loss
                        )));
                    }
                }
            }
            record.update_s += clock.elapsed().as_secs_f64();
        }
        record.env_steps = progress.env_steps;
        record.updates = progress.updates;
        record.stats = last_stats;
        record.mean_return = if record.episodes > 0 {
            return_sum / record.episodes as f64
        } else {
            f64::NAN
        };
        progress.episodes += record.episodes;
        progress.rounds = iteration + 1;
        if let Some(log) = log.as_mut() {
            let s = &record.stats;
            log.append(&IterationRow {
                iteration,
                env_steps: record.env_steps,
                updates: record.updates,
                episodes: record.episodes,
                mean_return: Fixed(record.mean_return),
                collisions: record.collisions,
                critic_loss: Shortest(s.critic_loss),
                actor_loss: Shortest(s.actor_loss),
                alpha: Shortest(s.alpha),
                q_mean: Shortest(s.q_mean),
                entropy: Shortest(s.entropy),
                env_s: Fixed(record.env_s),
                inference_s: Fixed(record.inference_s),
                update_s: Fixed(record.update_s),
            })?;
        }
        let last = iteration + 1 == iterations;
        let every = |k: u64| k > 0 && progress.rounds % k == 0;
        let snapshot = every(options.snapshot_every);
        if let Some(out) = &options.out
            && (last || snapshot || every(options.checkpoint_every))
        {
            // Without the buffer (about 380 bytes a transition): this path does not resume.
            let dir = checkpoint::save(out, &learner, &progress, &notes, None)?;
            if snapshot {
                checkpoint::export_policy(
                    &dir,
                    &crate::learn::snapshot_dir(out, progress.env_steps),
                    &format!("snapshot at {} env steps", progress.env_steps),
                )?;
            }
        }
        on_iteration(&record);
        records.push(record);
    }
    Ok(VectorOutcome {
        iterations: records,
        learner,
        progress,
    })
}

fn to_vec(t: Tensor<2>) -> Result<Vec<f32>> {
    t.into_data()
        .try_to_vec::<f32>()
        .map_err(|e| Error::State(format!("{ORIGIN}: the actor's output is not f32: {e:?}")))
}
