//! Training: K workers, each with its own environment and seed, act with the current actor and
//! feed one shared replay buffer; one learner updates the networks.
//!
//! Work goes in rounds, so that a run is reproducible from its seed whatever the thread timing:
//! in a round every worker takes `steps_per_sync` steps in parallel (one thread each, acting
//! with the round's copy of the actor); their transitions enter the buffer in worker order; the
//! learner then makes the updates the update-to-data ratio allows; the workers get the new
//! weights. The first `warmup_steps` steps use uniform random actions.
//!
//! Every random number is derived from the seed and a counter (worker and episode for the
//! environments and the exploration noise, the update index for minibatches and the actor's
//! noise), so the counters in a checkpoint are the whole random state. A resumed run refills
//! the (unsaved) replay buffer with the current policy's steps before it updates again.

mod log;
mod observer;
mod options;
mod run;
mod worker;

pub use observer::{EpisodeRecord, NoTrainObserver, TrainObserver};
pub use options::{TrainOptions, TrainOutcome};
pub use run::run;
pub use worker::{RoundOutput, TrainWorker, WorkerSpec, episode_seed};

use std::path::PathBuf;

use rand_distr::{Distribution, StandardNormal};

use super::algorithm::{Learner, UpdateStats};
use super::checkpoint::{self, Progress};
use super::replay::ReplayBuffer;
use crate::agents::dsac::nets::InferenceActor;
use crate::agents::dsac::{DsacConfig, NetworkInput};
use crate::error::{Error, Result};
use crate::physics::VehicleParams;
use crate::rng::{self, SimRng, mix64};
use crate::scene::{Domain, Scene};
use crate::task::MonitoringEnv;
use log::TrainLogs;

/// What to train.
pub struct TrainSpec {
    /// The training scenes: worker i trains in `scenes[i % len]` (one scene, or several side
    /// by side; their observations must have the same size).
    pub scenes: Vec<Scene>,
    pub domain: Domain,
    pub vehicle: VehicleParams,
    pub config: DsacConfig,
    /// Stop once this many episodes (all workers together) have finished.
    pub episodes: u64,
    /// The run folder: metrics, checkpoints.
    pub out: PathBuf,
    /// Continue the checkpoint in `out` instead of starting afresh.
    pub resume: bool,
    /// Recorded in the checkpoint (command line, code revision).
    pub notes: String,
    /// Where the learner's tensors live.
    pub device: crate::learn::dsac::algorithm::LearnerDevice,
    /// With `resume`: schedule settings that may change from the run's own (the networks and
    /// the seed may not).
    pub resume_schedule: ResumeSchedule,
    /// A new run's actor starts from this one (a distilled or earlier policy, loaded from the
    /// folder named) instead of fresh weights.
    pub init_actor: Option<(PathBuf, InferenceActor)>,
}

/// What a resumed run may change: how it goes on, not what it learns with.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ResumeSchedule {
    pub episode_steps: Option<u32>,
    pub updates_per_step: Option<f32>,
    pub checkpoint_every: Option<u64>,
    pub approach_reward_per_m: Option<f32>,
}

/// The result of [`train`].
#[derive(Clone, Debug)]
pub struct TrainSummary {
    pub progress: Progress,
    pub checkpoint: PathBuf,
    pub last_stats: UpdateStats,
    pub actor: InferenceActor,
    /// The run's settings (a resumed run's are its checkpoint's).
    pub config: DsacConfig,
}

/// The minibatch and actor noise of update number `update` (0-based).
pub(crate) fn update_stream(seed: u64, update: u64) -> SimRng {
    rng::stream(mix64(seed ^ mix64(update ^ 0xB47C)), "dsac/update")
}

pub(crate) fn normals(rng: &mut SimRng, n: usize) -> Vec<f32> {
    (0..n).map(|_| StandardNormal.sample(rng)).collect()
}

/// The learner's side of a run: the networks, the shared buffer, progress, logs and
/// checkpoints. [`train`] drives it with worker threads; a driver elsewhere (the Python
/// package's Ray trainer) drives it with workers in other processes, round by round in the
/// same order, and so writes the same run.
pub struct Trainer {
    out: PathBuf,
    notes: String,
    episodes: u64,
    learner: Learner,
    config: DsacConfig,
    progress: Progress,
    replay: ReplayBuffer,
    logs: TrainLogs,
    fresh: bool,
    learn_from: usize,
    steps_learning: u64,
    updates_at_start: u64,
    last_stats: UpdateStats,
    actor: InferenceActor,
    last_checkpoint: u64,
    worker_specs: Vec<WorkerSpec>,
    device: crate::learn::dsac::algorithm::LearnerDevice,
}

impl Trainer {
    /// Opens a run, new or resumed from its checkpoint ([`Trainer::worker_specs`] says how to
    /// start its workers).
    pub fn open(spec: &TrainSpec) -> Result<Trainer> {
        crate::learn::refuse_3d_task(&spec.scenes, "train")?;
        let out = &spec.out;
        std::fs::create_dir_all(out).map_err(|source| Error::Io {
            path: out.clone(),
            action: "create folder",
            source,
        })?;
        let ckpt_dir = out.join(checkpoint::CHECKPOINT_DIR);
        let first = spec
            .scenes
            .first()
            .ok_or_else(|| Error::State("train: no scene to train in".into()))?;
        let observation_len =
            MonitoringEnv::new(first.clone(), spec.domain, spec.vehicle.clone()).observation_len();
        for scene in &spec.scenes[1..] {
            let len = MonitoringEnv::new(scene.clone(), spec.domain, spec.vehicle.clone())
                .observation_len();
            if len != observation_len || scene.targets.count != first.targets.count {
                return Err(Error::State(format!(
                    "train: scene {} gives {len} observations, scene {} gives {observation_len}: one policy \
                     cannot train in both",
                    scene.name, first.name
                )));
            }
        }

        let (mut learner, mut progress) = if spec.resume {
            let (learner, progress, _) =
                checkpoint::load_on(&ckpt_dir, spec.device.burn_device()?)?;
            let obs_dim =
                NetworkInput::of(&learner.config).input_len(observation_len, first.targets.count);
            if learner.obs_dim != obs_dim {
                return Err(Error::Parse {
                    origin: ckpt_dir.join(checkpoint::STATE_FILE).display().to_string(),
                    message: format!(
                        "mismatched checkpoint: its networks take {} observations, this scene gives {obs_dim}",
                        learner.obs_dim
                    ),
                });
            }
            (learner, progress)
        } else {
            if ckpt_dir.exists() {
                return Err(Error::State(format!(
                    "{} already holds a run: continue it with --resume, or choose another --out",
                    out.display()
                )));
            }
            spec.config.validate("the DSAC settings")?;
            let obs_dim =
                NetworkInput::of(&spec.config).input_len(observation_len, first.targets.count);
            let mut learner =
                Learner::new_on(spec.config.clone(), obs_dim, 2, spec.device.burn_device()?);
            if let Some((path, weights)) = &spec.init_actor {
                learner
                    .start_actor_from(weights)
                    .map_err(|message| Error::Invalid {
                        origin: "train --init-actor".into(),
                        field: path.display().to_string(),
                        message,
                    })?;
            }
            (learner, Progress::default())
        };
        if spec.resume {
            let r = &spec.resume_schedule;
            let c = &mut learner.config;
            c.episode_steps = r.episode_steps.or(c.episode_steps);
            c.updates_per_step = r.updates_per_step.unwrap_or(c.updates_per_step);
            c.checkpoint_every = r.checkpoint_every.unwrap_or(c.checkpoint_every);
            c.approach_reward_per_m = r.approach_reward_per_m.or(c.approach_reward_per_m);
            c.validate("the command line")?;
        }
        let config = learner.config.clone();
        let mut scenes = spec.scenes.clone();
        for scene in &mut scenes {
            if let Some(steps) = config.episode_steps {
                scene.task.horizon_steps = steps;
            }
            if let Some(reward) = config.approach_reward_per_m {
                scene.task.approach_reward_per_m = reward;
            }
            if let Some(reward) = config.clearance_reward_per_m {
                scene.task.clearance_reward_per_m = reward;
            }
            if let Some(margin) = config.clearance_margin_m {
                scene.task.clearance_margin_m = margin;
            }
            if let Some(reward) = config.collision_reward {
                scene.task.collision_reward = reward;
            }
            if let Some(margin) = config.near_miss_m {
                scene.task.near_miss_m = margin;
                scene.validate(&scene.name.clone())?;
            }
            if let Some(fraction) = config.start_near_obstacles_fraction {
                scene.task.start_near_obstacles_fraction = fraction;
                scene.validate(&scene.name.clone())?;
            }
            // The shaping is potential-based for this learner's discount only.
            scene.task.approach_discount = config.gamma;
        }

        let k = config.workers;
        progress.worker_episodes.resize(k, 0);
        // A resumed worker starts its next episode (mid-episode states are not saved).
        let worker_specs: Vec<WorkerSpec> = (0..k)
            .map(|i| WorkerSpec {
                id: i,
                scene: scenes[i % scenes.len()].clone(),
                domain: spec.domain,
                vehicle: spec.vehicle.clone(),
                config: config.clone(),
                first_episode: if spec.resume {
                    progress.worker_episodes[i] + 1
                } else {
                    0
                },
            })
            .collect();
        for w in &worker_specs {
            progress.worker_episodes[w.id] = w.first_episode;
        }
        let mut replay = ReplayBuffer::new(config.replay_capacity, learner.obs_dim);
        if spec.resume {
            // The buffer the run had; a checkpoint from before buffers were saved starts empty
            // (and then waits for the warm-up's worth of fresh transitions before learning).
            if let Some(saved) = checkpoint::load_replay(&ckpt_dir)? {
                replay = saved;
            }
            TrainLogs::truncate_after_checkpoint(out, progress.episodes, progress.updates + 1)?;
        }
        let logs = TrainLogs::open(out)?;
        let config_text = toml::to_string(&config)
            .map_err(|e| Error::State(format!("train: cannot write the run's settings: {e}")))?;
        crate::config::write_atomically(&out.join("config.toml"), |tmp| {
            std::fs::write(tmp, &config_text)
        })?;
        let learn_from = config.warmup_steps.max(config.batch_size as u64) as usize;
        let actor = InferenceActor::from_actor(&learner.actor);
        let trainer = Trainer {
            out: out.clone(),
            notes: spec.notes.clone(),
            episodes: spec.episodes,
            updates_at_start: progress.updates,
            last_checkpoint: progress.updates,
            learner,
            config,
            progress,
            replay,
            logs,
            fresh: !spec.resume,
            learn_from,
            steps_learning: 0,
            last_stats: UpdateStats::default(),
            actor,
            worker_specs,
            device: spec.device,
        };
        Ok(trainer)
    }

    /// How to start the run's workers, in worker order.
    pub fn worker_specs(&self) -> &[WorkerSpec] {
        &self.worker_specs
    }

    /// How to start worker `id` again after it was lost mid-round: from the episode after the
    /// one its last delivered round ended in, so that no episode is played twice (the lost
    /// round's steps are simply missing from the buffer).
    pub fn respawn_spec(&self, id: usize) -> Option<WorkerSpec> {
        let mut spec = self.worker_specs.get(id)?.clone();
        spec.first_episode = self.progress.worker_episodes.get(id).copied().unwrap_or(0) + 1;
        Some(spec)
    }

    /// The run has its episodes.
    pub fn done(&self) -> bool {
        self.progress.episodes >= self.episodes
    }

    /// This round's workers act at random (the warm-up of a new run).
    pub fn random_round(&self) -> bool {
        self.fresh && self.progress.env_steps < self.config.warmup_steps
    }

    /// The actor the workers act with this round.
    pub fn actor(&self) -> &InferenceActor {
        &self.actor
    }

    pub fn progress(&self) -> &Progress {
        &self.progress
    }

    pub fn config(&self) -> &DsacConfig {
        &self.config
    }

    /// Where the learner computes (it answered a probe when the run was opened).
    pub fn device(&self) -> crate::learn::dsac::algorithm::LearnerDevice {
        self.device
    }

    /// One round: the workers' outputs into the shared buffer in worker order, the updates
    /// the update-to-data ratio allows, the new actor, and a checkpoint when one is due.
    pub fn round(
        &mut self,
        outputs: Vec<RoundOutput>,
        observer: &mut dyn TrainObserver,
    ) -> Result<()> {
        let mut outputs = outputs;
        outputs.sort_by_key(|o| o.worker);
        let progress = &mut self.progress;
        let (replay, logs) = (&mut self.replay, &mut self.logs);
        for o in outputs {
            for t in &o.transitions {
                replay.push(t);
            }
            progress.env_steps += o.transitions.len() as u64;
            if replay.len() >= self.learn_from {
                self.steps_learning += o.transitions.len() as u64;
            }
            for mut e in o.finished {
                e.episode = progress.episodes;
                progress.episodes += 1;
                logs.episode(&e, progress.env_steps, progress.updates)?;
                observer.on_episode(&e, progress);
            }
            if let Some(slot) = progress.worker_episodes.get_mut(o.worker) {
                *slot = o.episode_index;
            }
        }
        self.learn(observer)?;
        self.progress.rounds += 1;
        observer.on_round(&self.actor, &self.config, &self.progress);
        if self.progress.updates >= self.last_checkpoint + self.config.checkpoint_every {
            let dir = self.checkpoint()?;
            self.last_checkpoint = self.progress.updates;
            observer.on_checkpoint(&dir, &self.progress);
        }
        Ok(())
    }

    /// The updates due after this round's steps.
    fn learn(&mut self, observer: &mut dyn TrainObserver) -> Result<()> {
        let (config, seed) = (&self.config, self.config.seed);
        if self.replay.len() < self.learn_from {
            return Ok(());
        }
        let due = self.updates_at_start
            + (config.updates_per_step as f64 * self.steps_learning as f64) as u64;
        let progress = &mut self.progress;
        while progress.updates < due {
            let mut rng = update_stream(seed, progress.updates);
            let batch = self.replay.sample(config.batch_size, &mut rng);
            let eps_next = normals(&mut rng, config.batch_size * 2);
            let eps_pi = normals(&mut rng, config.batch_size * 2);
            self.last_stats = self.learner.update(&batch, &eps_next, &eps_pi);
            progress.updates = self.learner.updates;
            let s = &self.last_stats;
            if progress.updates % 100 == 0 {
                self.logs.update(progress.updates, progress.env_steps, s)?;
            }
            observer.on_update(s, progress);
            if !s.critic_loss.is_finite() || !s.actor_loss.is_finite() {
                return Err(Error::State(format!(
                    "training diverged at update {}: critic loss {}, actor loss {} (the last checkpoint is kept)",
                    progress.updates, s.critic_loss, s.actor_loss
                )));
            }
        }
        self.actor = InferenceActor::from_actor(&self.learner.actor);
        Ok(())
    }

    /// Writes a checkpoint of the run as it stands (networks, optimisers, buffer, progress).
    pub fn checkpoint(&self) -> Result<PathBuf> {
        checkpoint::save(
            &self.out,
            &self.learner,
            &self.progress,
            &self.notes,
            Some(&self.replay),
        )
    }

    /// The final checkpoint and the run's summary.
    pub fn finish(self, observer: &mut dyn TrainObserver) -> Result<TrainSummary> {
        let dir = self.checkpoint()?;
        observer.on_checkpoint(&dir, &self.progress);
        Ok(TrainSummary {
            progress: self.progress,
            checkpoint: dir,
            last_stats: self.last_stats,
            actor: self.actor,
            config: self.config,
        })
    }
}

/// Trains (or resumes) a run; see the module docs. Each round's workers run side by side on
/// threads of their own.
pub fn train(spec: &TrainSpec, observer: &mut dyn TrainObserver) -> Result<TrainSummary> {
    let mut trainer = Trainer::open(spec)?;
    let mut workers: Vec<TrainWorker> = trainer
        .worker_specs()
        .iter()
        .map(TrainWorker::new)
        .collect();
    while !trainer.done() {
        let (actor, random) = (trainer.actor(), trainer.random_round());
        let outputs: Vec<Result<RoundOutput>> = std::thread::scope(|s| {
            let handles: Vec<_> = workers
                .iter_mut()
                .map(|w| s.spawn(move || w.round(actor, random)))
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| Err(Error::State("a training worker panicked".into())))
                })
                .collect()
        });
        let outputs = outputs.into_iter().collect::<Result<Vec<_>>>()?;
        trainer.round(outputs, observer)?;
    }
    trainer.finish(observer)
}
