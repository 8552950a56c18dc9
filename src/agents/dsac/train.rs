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

use std::io::Write as _;
use std::path::{Path, PathBuf};

use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::algorithm::{Learner, UpdateStats};
use super::checkpoint::{self, Progress};
use super::nets::InferenceActor;
use super::replay::{ReplayBuffer, Transition};
use super::{DsacConfig, EpisodeEnd, GuardAction, NetworkInput, ResidualBase};
use crate::agents::guard::Guard;
use crate::agents::range_memory::RangeMemory;
use crate::agents::safety::SafetyConfig;
use crate::error::{Error, Result};
use crate::physics::VehicleParams;
use crate::rng::{self, SimRng, mix64};
use crate::scene::{Domain, Scene};
use crate::task::{Action, MonitoringEnv, Observation};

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
    pub device: super::algorithm::LearnerDevice,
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

/// One finished training episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub episode: u64,
    pub worker: usize,
    pub seed: u64,
    pub steps: u32,
    pub episode_return: f64,
    pub mean_sigma: f64,
    pub collided: bool,
}

/// What the caller is told as training goes (progress bars, telemetry).
pub trait TrainObserver {
    fn on_episode(&mut self, _record: &EpisodeRecord, _progress: &Progress) {}
    fn on_update(&mut self, _stats: &UpdateStats, _progress: &Progress) {}
    /// After each checkpoint is written.
    fn on_checkpoint(&mut self, _dir: &Path, _progress: &Progress) {}
    /// Once per round, with the actor the workers act with and the run's settings (which say
    /// how it sees observations and what it corrects).
    fn on_round(&mut self, _actor: &InferenceActor, _config: &DsacConfig, _progress: &Progress) {}
}

pub struct NoTrainObserver;
impl TrainObserver for NoTrainObserver {}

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

struct Worker {
    id: usize,
    env: MonitoringEnv,
    observation: Observation,
    episode_index: u64,
    episode_seed: u64,
    steps: u32,
    episode_return: f64,
    noise: SimRng,
    v_max_m_s: f32,
    w_max_rad_s: f32,
    /// What the networks see: every observation is mapped as it arrives.
    input: NetworkInput,
    /// With `range_memory_s`: the returns remembered this episode, filled into the sectors
    /// before the mapping.
    memory: Option<RangeMemory>,
    /// With `guarded`: the safety guard.
    guard: Option<Guard>,
    /// With a residual actor: the controller it corrects.
    base: Option<ResidualBase>,
    /// The environment's own (unmapped) observation, which the guard and the base read (with
    /// neither, not kept).
    raw: Option<Observation>,
    /// What the buffer holds where the guard acts, and what that costs.
    guard_action: GuardAction,
    guard_penalty: f32,
    episode_end: EpisodeEnd,
}

/// The seed of worker `worker`'s `episode`-th episode.
pub fn episode_seed(seed: u64, worker: usize, episode: u64) -> u64 {
    mix64(seed ^ mix64(((worker as u64) << 40) ^ episode ^ 0xD5AC))
}

impl Worker {
    fn new(
        id: usize,
        scene: &Scene,
        domain: Domain,
        vehicle: &VehicleParams,
        seed: u64,
        episode_index: u64,
        config: &DsacConfig,
    ) -> Worker {
        let input = NetworkInput::of(config);
        let mut env = MonitoringEnv::new(scene.clone(), domain, vehicle.clone());
        let episode_seed = episode_seed(seed, id, episode_index);
        let mut observation = env.reset(episode_seed);
        let guard = config
            .guarded
            .then(|| Guard::new(SafetyConfig::for_scene(scene, vehicle)));
        let base = ResidualBase::new(config.residual, &scene.task);
        let raw = (guard.is_some() || base.is_some()).then(|| observation.clone());
        let n = observation.n_targets();
        let mut memory = config.range_memory_in(scene);
        input.apply_remembering(memory.as_mut(), &mut observation.values, n);
        Worker {
            input,
            memory,
            id,
            env,
            observation,
            episode_index,
            episode_seed,
            steps: 0,
            episode_return: 0.0,
            noise: rng::stream(episode_seed, "dsac/explore"),
            v_max_m_s: scene.task.v_max_m_s,
            w_max_rad_s: scene.task.w_max_rad_s,
            guard,
            base,
            raw,
            guard_action: config.guard_action,
            guard_penalty: config.guard_penalty,
            episode_end: config.episode_end,
        }
    }

    fn start_episode(&mut self, seed: u64) {
        self.episode_index += 1;
        self.episode_seed = episode_seed(seed, self.id, self.episode_index);
        self.observation = self.env.reset(self.episode_seed);
        if let Some(guard) = self.guard.as_mut() {
            guard.reset();
        }
        if let Some(raw) = self.raw.as_mut() {
            raw.clone_from(&self.observation);
        }
        let n = self.observation.n_targets();
        if let Some(memory) = self.memory.as_mut() {
            memory.reset();
        }
        self.input
            .apply_remembering(self.memory.as_mut(), &mut self.observation.values, n);
        self.noise = rng::stream(self.episode_seed, "dsac/explore");
        self.steps = 0;
        self.episode_return = 0.0;
    }

    /// `steps` environment steps; transitions and finished episodes are appended.
    fn run(
        &mut self,
        steps: usize,
        actor: &InferenceActor,
        random: bool,
        seed: u64,
        transitions: &mut Vec<Transition>,
        finished: &mut Vec<EpisodeRecord>,
    ) -> Result<()> {
        for _ in 0..steps {
            let unit: [f32; 2] = if random {
                std::array::from_fn(|_| rand::RngExt::random_range(&mut self.noise, -1.0..=1.0))
            } else {
                let eps: [f32; 2] = std::array::from_fn(|_| StandardNormal.sample(&mut self.noise));
                let a = actor.act_sample(&self.observation.values, &eps);
                [a[0], a[1]]
            };
            let mut unit = unit;
            // A residual actor's action corrects its base's command; the buffer holds the
            // action, as for any actor (the base is part of the environment).
            let base = match (self.base.as_mut(), self.raw.as_ref()) {
                (Some(base), Some(raw)) => Some(base.base_unit(raw)),
                _ => None,
            };
            let command = base.map_or(unit, |b| ResidualBase::compose(b, unit));
            let mut action = Action::from_unit(command, self.v_max_m_s, self.w_max_rad_s);
            let mut guard_command = None;
            if let (Some(guard), Some(raw)) = (self.guard.as_mut(), self.raw.as_ref()) {
                let safe = guard.filter(raw, action);
                if safe != action {
                    let safe_command = Action::to_unit(safe, self.v_max_m_s, self.w_max_rad_s);
                    // In the actor's own terms: the action that gives the guard's command.
                    let safe_unit =
                        base.map_or(safe_command, |b| ResidualBase::decompose(b, safe_command));
                    guard_command = Some(safe_unit);
                    action = safe;
                    if self.guard_action == GuardAction::Executed {
                        // The buffer holds what was done: the critics learn the value of the
                        // guard's command, not of the one it overrode.
                        unit = safe_unit;
                    }
                }
            }
            let intervened = guard_command.is_some();
            let mut result = self.env.step(action)?;
            if intervened {
                result.reward += self.guard_penalty;
            }
            if let Some(raw) = self.raw.as_mut() {
                raw.clone_from(&result.observation);
            }
            let n = result.observation.n_targets();
            self.input
                .apply_remembering(self.memory.as_mut(), &mut result.observation.values, n);
            self.steps += 1;
            self.episode_return += result.reward as f64;
            let failed = result.info.error.is_some();
            // A goal-reaching episode ends at its first uncertainty reset, for the learner.
            let reached = self.episode_end != EpisodeEnd::Fixed && !result.info.visits.is_empty();
            let done = result.terminated || failed || reached;
            transitions.push(Transition {
                obs: std::mem::take(&mut self.observation.values),
                action: unit,
                reward: result.reward,
                next_obs: result.observation.values.clone(),
                done,
                guard_command,
            });
            self.observation = result.observation;
            let carry_on = reached
                && self.episode_end == EpisodeEnd::VisitContinue
                && !(result.terminated || failed || result.truncated);
            if (done || result.truncated) && !carry_on {
                let stats = self.env.stats();
                let mean_sigma = stats
                    .map(|s| {
                        let m = s.mean_sigma();
                        m.iter().sum::<f64>() / m.len().max(1) as f64
                    })
                    .unwrap_or(0.0);
                finished.push(EpisodeRecord {
                    episode: 0, // numbered by the trainer, in worker order
                    worker: self.id,
                    seed: self.episode_seed,
                    steps: self.steps,
                    episode_return: self.episode_return,
                    mean_sigma,
                    collided: result.info.collided,
                });
                self.start_episode(seed);
            }
        }
        Ok(())
    }
}

/// The minibatch and actor noise of update number `update` (0-based).
fn update_stream(seed: u64, update: u64) -> SimRng {
    rng::stream(mix64(seed ^ mix64(update ^ 0xB47C)), "dsac/update")
}

fn normals(rng: &mut SimRng, n: usize) -> Vec<f32> {
    (0..n).map(|_| StandardNormal.sample(rng)).collect()
}

/// Appends lines to a CSV file, writing the header when the file is new.
struct CsvLog {
    file: std::fs::File,
    path: PathBuf,
}

impl CsvLog {
    fn open(path: PathBuf, header: &str) -> Result<CsvLog> {
        let new = !path.exists();
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|source| Error::Io {
                path: path.clone(),
                action: "open for appending",
                source,
            })?;
        if new {
            writeln!(file, "{header}").map_err(|source| Error::Io {
                path: path.clone(),
                action: "write file",
                source,
            })?;
        }
        Ok(CsvLog { file, path })
    }

    /// Drops the rows written after the checkpoint a run resumes from (their first column, an
    /// episode or update number, is `>= first_dropped`): they are done again, and a log must
    /// not hold two versions of one episode.
    fn truncate_after_checkpoint(path: &Path, first_dropped: u64) -> Result<()> {
        let Ok(text) = std::fs::read_to_string(path) else {
            return Ok(()); // no log yet
        };
        let mut kept = String::with_capacity(text.len());
        for (i, line) in text.lines().enumerate() {
            let number = line.split(',').next().and_then(|f| f.parse::<u64>().ok());
            if i == 0 || number.is_some_and(|n| n < first_dropped) {
                kept.push_str(line);
                kept.push('\n');
            }
        }
        if kept.len() == text.len() {
            return Ok(());
        }
        crate::config::write_atomically(path, |tmp| std::fs::write(tmp, &kept))
    }

    fn line(&mut self, text: String) -> Result<()> {
        writeln!(self.file, "{text}").map_err(|source| Error::Io {
            path: self.path.clone(),
            action: "write file",
            source,
        })
    }
}

/// What a training worker starts from, built by [`Trainer::open`]: everything a worker needs
/// to act as it would in `huauv train`, so it may run on a thread here or in another process
/// (a Ray actor) and give the same transitions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorkerSpec {
    pub id: usize,
    /// The worker's scene, with the run's training horizon and shaping applied.
    pub scene: Scene,
    pub domain: Domain,
    pub vehicle: VehicleParams,
    pub config: DsacConfig,
    /// The episode it starts with (a resumed worker starts its next one).
    pub first_episode: u64,
}

/// What one worker did in one round: its transitions and finished episodes, in order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoundOutput {
    pub worker: usize,
    pub transitions: Vec<Transition>,
    pub finished: Vec<EpisodeRecord>,
    /// The episode it is in after the round.
    pub episode_index: u64,
}

/// One training worker: an environment, its exploration noise and its episode counter.
pub struct TrainWorker {
    worker: Worker,
    steps_per_sync: usize,
    seed: u64,
}

impl TrainWorker {
    pub fn new(spec: &WorkerSpec) -> TrainWorker {
        TrainWorker {
            worker: Worker::new(
                spec.id,
                &spec.scene,
                spec.domain,
                &spec.vehicle,
                spec.config.seed,
                spec.first_episode,
                &spec.config,
            ),
            steps_per_sync: spec.config.steps_per_sync,
            seed: spec.config.seed,
        }
    }

    /// One round: `steps_per_sync` steps acting with `actor` (uniformly at random in the
    /// warm-up, `random`).
    pub fn round(&mut self, actor: &InferenceActor, random: bool) -> Result<RoundOutput> {
        let mut transitions = Vec::with_capacity(self.steps_per_sync);
        let mut finished = Vec::new();
        self.worker.run(
            self.steps_per_sync,
            actor,
            random,
            self.seed,
            &mut transitions,
            &mut finished,
        )?;
        Ok(RoundOutput {
            worker: self.worker.id,
            transitions,
            finished,
            episode_index: self.worker.episode_index,
        })
    }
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
    episodes_log: CsvLog,
    updates_log: CsvLog,
    fresh: bool,
    learn_from: usize,
    steps_learning: u64,
    updates_at_start: u64,
    last_stats: UpdateStats,
    actor: InferenceActor,
    last_checkpoint: u64,
    worker_specs: Vec<WorkerSpec>,
    device: super::algorithm::LearnerDevice,
}

impl Trainer {
    /// Opens a run, new or resumed from its checkpoint ([`Trainer::worker_specs`] says how to
    /// start its workers).
    pub fn open(spec: &TrainSpec) -> Result<Trainer> {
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
            CsvLog::truncate_after_checkpoint(&out.join("episodes.csv"), progress.episodes)?;
            CsvLog::truncate_after_checkpoint(&out.join("updates.csv"), progress.updates + 1)?;
        }
        let episodes_log = CsvLog::open(
            out.join("episodes.csv"),
            "episode,worker,seed,steps,return,mean_sigma,collided,env_steps,updates",
        )?;
        let updates_log = CsvLog::open(
            out.join("updates.csv"),
            "update,env_steps,critic_loss,actor_loss,alpha,alpha_loss,q_mean,quantile_spread,entropy",
        )?;
        std::fs::write(
            out.join("config.toml"),
            toml::to_string(&config).unwrap_or_default(),
        )
        .map_err(|source| Error::Io {
            path: out.join("config.toml"),
            action: "write file",
            source,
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
            episodes_log,
            updates_log,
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
    pub fn device(&self) -> super::algorithm::LearnerDevice {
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
        let (replay, episodes_log) = (&mut self.replay, &mut self.episodes_log);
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
                episodes_log.line(format!(
                    "{},{},{},{},{:.4},{:.6},{},{},{}",
                    e.episode,
                    e.worker,
                    e.seed,
                    e.steps,
                    e.episode_return,
                    e.mean_sigma,
                    e.collided as u8,
                    progress.env_steps,
                    progress.updates
                ))?;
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
                self.updates_log.line(format!(
                    "{},{},{},{},{},{},{},{},{}",
                    progress.updates,
                    progress.env_steps,
                    s.critic_loss,
                    s.actor_loss,
                    s.alpha,
                    s.alpha_loss,
                    s.q_mean,
                    s.quantile_spread,
                    s.entropy
                ))?;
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

/// Everything `huauv train` takes, as plain data: the command line and the Python package both
/// fill one in and call [`run`], so the two resolve settings the same way. `None` (or `false`)
/// leaves a setting to the config file, or to [`DsacConfig::default`].
#[derive(Clone, Debug, PartialEq)]
pub struct TrainOptions {
    /// A built-in scene (`env1`, `env2`) or a scene file; a comma-separated list trains in
    /// several at once (worker i in the (i mod n)-th).
    pub scene: String,
    /// `air` or `water`.
    pub domain: String,
    /// Stop once this many episodes have finished (a resumed run counts the ones it has).
    pub episodes: u64,
    /// The run folder of a new run; or give `resume` instead.
    pub out: Option<PathBuf>,
    /// The run folder to continue from its checkpoint.
    pub resume: Option<PathBuf>,
    /// A TOML file of DSAC settings (any subset); the settings below override it.
    pub config: Option<PathBuf>,
    pub workers: Option<usize>,
    pub seed: Option<u64>,
    pub episode_steps: Option<u32>,
    pub updates_per_step: Option<f32>,
    pub warmup_steps: Option<u64>,
    pub batch_size: Option<usize>,
    pub hidden: Option<usize>,
    pub quantiles: Option<usize>,
    /// `fixed` or `iqn`.
    pub fractions: Option<String>,
    /// Keep a soft-updated target actor (`true`; `false` leaves the setting as it is).
    pub target_actor: bool,
    /// `pursued-first` or `given`.
    pub target_order: Option<String>,
    /// `linear` or `sqrt`.
    pub sector_scale: Option<String>,
    /// Give the networks the targets' velocities (`true`; `false` leaves it as it is).
    pub target_velocity: bool,
    /// Train through the safety guard (`Some(true)`, `--guarded`) or bare (`Some(false)`,
    /// `--unguarded`).
    pub guarded: Option<bool>,
    /// `executed` or `proposed` ([`DsacConfig::guard_action`]).
    pub guard_action: Option<String>,
    /// [`DsacConfig::guard_penalty`].
    pub guard_penalty: Option<f32>,
    /// [`DsacConfig::guard_imitation`].
    pub guard_imitation: Option<f32>,
    /// [`DsacConfig::behaviour_imitation`].
    pub behaviour_imitation: Option<f32>,
    /// [`DsacConfig::range_memory_s`] (s; 0: off).
    pub range_memory: Option<f32>,
    /// [`DsacConfig::range_memory_reach_m`] (m).
    pub range_memory_reach: Option<f32>,
    /// `nearer` or `blind` ([`DsacConfig::range_memory_fill`]).
    pub range_memory_fill: Option<String>,
    /// `fixed`, `first-visit` or `visit-continue` ([`DsacConfig::episode_end`]).
    pub episode_end: Option<String>,
    /// `none` or `pursuit` ([`DsacConfig::residual`]).
    pub residual: Option<String>,
    pub checkpoint_every: Option<u64>,
    /// Training-only shaping: reward per metre of progress towards the pursued target.
    pub approach_reward: Option<f32>,
    /// Training-only shaping: reward per metre inside `clearance_margin` of an obstacle.
    pub clearance_reward: Option<f32>,
    pub clearance_margin: Option<f32>,
    /// With `sinks`: record an episode of the current actor every this many episodes.
    pub record_every: u64,
    /// Telemetry sinks, `save:PATH.rrd` or `connect:HOST:PORT`.
    pub sinks: Vec<String>,
    /// Where the learner runs: `cpu` or `wgpu`.
    pub device: String,
    /// How the run was started (a command line), recorded in the checkpoint's notes.
    pub command: String,
    /// A policy folder (`dsac:PATH`'s PATH: a distilled student, a run's checkpoint) whose
    /// actor a new run starts from; the run takes its network settings.
    pub init_actor: Option<PathBuf>,
    /// With `init_actor`: the log standard deviation its actor starts with in every state
    /// ([`InferenceActor::with_log_std`]); absent, the actor's own.
    pub init_log_std: Option<f32>,
    /// [`DsacConfig::actor_frozen_updates`].
    pub actor_frozen_updates: Option<u64>,
}

impl Default for TrainOptions {
    /// The defaults of `huauv train`.
    fn default() -> Self {
        TrainOptions {
            scene: "env1".into(),
            domain: "air".into(),
            episodes: 2500,
            out: None,
            resume: None,
            config: None,
            workers: None,
            seed: None,
            episode_steps: None,
            updates_per_step: None,
            warmup_steps: None,
            batch_size: None,
            hidden: None,
            quantiles: None,
            fractions: None,
            target_actor: false,
            target_order: None,
            sector_scale: None,
            target_velocity: false,
            guarded: None,
            guard_action: None,
            guard_penalty: None,
            guard_imitation: None,
            behaviour_imitation: None,
            range_memory: None,
            range_memory_reach: None,
            range_memory_fill: None,
            episode_end: None,
            residual: None,
            checkpoint_every: None,
            approach_reward: None,
            clearance_reward: None,
            clearance_margin: None,
            record_every: 100,
            sinks: Vec::new(),
            device: "cpu".into(),
            command: String::new(),
            init_actor: None,
            init_log_std: None,
            actor_frozen_updates: None,
        }
    }
}

impl TrainOptions {
    /// What to train: the run folder, the DSAC settings (the file's, then the options'), the
    /// scenes with their shaping. Everything is checked here, before any work.
    pub fn spec(&self) -> Result<TrainSpec> {
        let (out, resume) = match (&self.out, &self.resume) {
            (Some(o), None) => (o.clone(), false),
            (None, Some(r)) => (r.clone(), true),
            _ => {
                return Err(Error::State(
                    "train: give either --out NEW_FOLDER or --resume RUN_FOLDER".into(),
                ));
            }
        };
        if resume {
            self.check_resumable()?;
        }
        let mut config = self.config()?;
        let init_actor = match &self.init_actor {
            Some(path) => {
                // It acts with that actor from its first step: a random warm-up would fill the
                // buffer with what the actor never does.
                if self.warmup_steps.is_none() {
                    config.warmup_steps = 0;
                }
                Some((path.clone(), self.initial_actor(path, &mut config)?))
            }
            None => {
                if self.init_log_std.is_some() {
                    return Err(Error::State(
                        "train: --init-log-std sets the spread of --init-actor's actor: give \
                         --init-actor too"
                            .into(),
                    ));
                }
                None
            }
        };
        let scenes = self
            .scene
            .split(',')
            .map(|name| Scene::load(name.trim()))
            .collect::<Result<Vec<Scene>>>()?;
        Ok(TrainSpec {
            scenes,
            domain: self.domain.parse()?,
            vehicle: VehicleParams::builtin(),
            config,
            episodes: self.episodes,
            out,
            resume,
            notes: format!(
                "huauv {} ({}); command: {}",
                env!("CARGO_PKG_VERSION"),
                option_env!("HUAUV_GIT_REVISION").unwrap_or("revision not recorded"),
                self.command
            ),
            device: self.device.parse()?,
            resume_schedule: ResumeSchedule {
                episode_steps: self.episode_steps,
                updates_per_step: self.updates_per_step,
                checkpoint_every: self.checkpoint_every,
                approach_reward_per_m: self.approach_reward,
            },
            init_actor,
        })
    }

    /// The flags that shape the actor's network (its width and its input), and whether each
    /// was given.
    fn network_flags(&self) -> [(&'static str, bool); 8] {
        [
            ("--hidden", self.hidden.is_some()),
            ("--target-order", self.target_order.is_some()),
            ("--sector-scale", self.sector_scale.is_some()),
            ("--target-velocity", self.target_velocity),
            ("--range-memory", self.range_memory.is_some()),
            ("--range-memory-reach", self.range_memory_reach.is_some()),
            ("--range-memory-fill", self.range_memory_fill.is_some()),
            ("--residual", self.residual.is_some()),
        ]
    }

    /// The actor of the policy folder `path` for a new run to start from, with the spread
    /// `init_log_std` asks for; `config` takes its network settings (those flags are refused
    /// beside it: the actor's weights fix them).
    fn initial_actor(&self, path: &Path, config: &mut DsacConfig) -> Result<InferenceActor> {
        let given: Vec<&str> = self
            .network_flags()
            .into_iter()
            .filter_map(|(flag, set)| set.then_some(flag))
            .collect();
        if !given.is_empty() {
            return Err(Error::State(format!(
                "train --init-actor takes the network settings of {}; {} cannot change them",
                path.display(),
                given.join(", ")
            )));
        }
        let (actor, own) = checkpoint::load_policy(&super::policy_dir(path))?;
        config.hidden = own.hidden;
        config.target_order = own.target_order;
        config.sector_scale = own.sector_scale;
        config.target_velocity = own.target_velocity;
        config.range_memory_s = own.range_memory_s;
        config.range_memory_reach_m = own.range_memory_reach_m;
        config.range_memory_fill = own.range_memory_fill;
        config.residual = own.residual;
        Ok(match self.init_log_std {
            Some(log_std) if !log_std.is_finite() => {
                return Err(Error::Invalid {
                    origin: "the command line".into(),
                    field: "--init-log-std".into(),
                    message: format!("{log_std} is not a number"),
                });
            }
            Some(log_std) => actor.with_log_std(log_std),
            None => actor,
        })
    }

    /// A resumed run keeps its own settings (the checkpoint's, as in `runs/NAME/config.toml`)
    /// but for its schedule (episode steps, update-to-data ratio, checkpoint interval, approach
    /// shaping): any other setting given would be ignored, so it is refused.
    fn check_resumable(&self) -> Result<()> {
        let given: Vec<&str> = [
            ("--config", self.config.is_some()),
            ("--workers", self.workers.is_some()),
            ("--seed", self.seed.is_some()),
            ("--warmup-steps", self.warmup_steps.is_some()),
            ("--init-actor", self.init_actor.is_some()),
            ("--init-log-std", self.init_log_std.is_some()),
            (
                "--actor-frozen-updates",
                self.actor_frozen_updates.is_some(),
            ),
            ("--batch-size", self.batch_size.is_some()),
            ("--quantiles", self.quantiles.is_some()),
            ("--fractions", self.fractions.is_some()),
            ("--target-actor", self.target_actor),
            ("--guarded", self.guarded == Some(true)),
            ("--unguarded", self.guarded == Some(false)),
            ("--guard-action", self.guard_action.is_some()),
            ("--guard-penalty", self.guard_penalty.is_some()),
            ("--guard-imitation", self.guard_imitation.is_some()),
            ("--behaviour-imitation", self.behaviour_imitation.is_some()),
            ("--episode-end", self.episode_end.is_some()),
            // Shaping the run has trained with: a change would alter its reward mid-run.
            ("--clearance-reward", self.clearance_reward.is_some()),
            ("--clearance-margin", self.clearance_margin.is_some()),
        ]
        .into_iter()
        .chain(self.network_flags())
        .filter_map(|(flag, set)| set.then_some(flag))
        .collect();
        if given.is_empty() {
            return Ok(());
        }
        Err(Error::State(format!(
            "train --resume continues with the run's own settings (its config.toml) but for \
             --episode-steps, --updates-per-step, --checkpoint-every and --approach-reward; {} \
             cannot change them",
            given.join(", ")
        )))
    }

    /// The DSAC settings of a new run: the config file's (or the defaults), then the options'.
    fn config(&self) -> Result<DsacConfig> {
        let mut config = match &self.config {
            Some(p) => DsacConfig::from_file(p)?,
            None => DsacConfig::default(),
        };
        macro_rules! set {
            ($($field:ident),*) => { $( if let Some(v) = self.$field { config.$field = v; } )* };
        }
        set!(
            workers,
            seed,
            updates_per_step,
            warmup_steps,
            actor_frozen_updates,
            batch_size,
            hidden,
            quantiles,
            checkpoint_every
        );
        if self.episode_steps.is_some() {
            config.episode_steps = self.episode_steps;
        }
        if let Some(f) = &self.fractions {
            config.fractions = f.parse()?;
        }
        if let Some(order) = &self.target_order {
            config.target_order = order.parse()?;
        }
        if let Some(scale) = &self.sector_scale {
            config.sector_scale = scale.parse()?;
        }
        config.target_actor |= self.target_actor;
        config.target_velocity |= self.target_velocity;
        if let Some(guarded) = self.guarded {
            config.guarded = guarded;
        }
        if let Some(a) = &self.guard_action {
            config.guard_action = a.parse()?;
        }
        if let Some(p) = self.guard_penalty {
            config.guard_penalty = p;
        }
        if let Some(beta) = self.guard_imitation {
            config.guard_imitation = beta;
        }
        if let Some(lambda) = self.behaviour_imitation {
            config.behaviour_imitation = lambda;
        }
        if let Some(s) = self.range_memory {
            config.range_memory_s = s;
        }
        if let Some(m) = self.range_memory_reach {
            config.range_memory_reach_m = m;
        }
        if let Some(fill) = &self.range_memory_fill {
            config.range_memory_fill = fill.parse()?;
        }
        if let Some(end) = &self.episode_end {
            config.episode_end = end.parse()?;
        }
        if let Some(base) = &self.residual {
            config.residual = base.parse()?;
        }
        if let Some(r) = self.approach_reward {
            config.approach_reward_per_m = Some(r);
        }
        if let Some(r) = self.clearance_reward {
            config.clearance_reward_per_m = Some(r);
        }
        if let Some(m) = self.clearance_margin {
            config.clearance_margin_m = Some(m);
        }
        config.validate("the command line")?;
        Ok(config)
    }
}

/// The result of [`run`].
#[derive(Debug)]
pub struct TrainOutcome {
    pub summary: TrainSummary,
    /// The run folder.
    pub run_dir: PathBuf,
    /// Wall-clock seconds of the training itself.
    pub wall_s: f64,
    /// With telemetry sinks: what was recorded and streamed.
    pub telemetry: Option<crate::telemetry::TelemetryReport>,
}

impl TrainOutcome {
    /// The policy name that evaluates the run: a policy trained through the guard leans on it,
    /// so it is evaluated under it too (`guarded:dsac:RUN`).
    pub fn policy_name(&self) -> String {
        let prefix = if self.summary.config.guarded {
            "guarded:"
        } else {
            ""
        };
        format!("{prefix}dsac:{}", self.run_dir.display())
    }
}

impl std::fmt::Display for TrainOutcome {
    /// What `huauv train` prints at the end: what was trained, and how to evaluate it.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = &self.summary.progress;
        writeln!(
            f,
            "trained {} episodes ({} env steps, {} updates) in {:.0} s; checkpoint {}",
            p.episodes,
            p.env_steps,
            p.updates,
            self.wall_s,
            self.summary.checkpoint.display()
        )?;
        writeln!(
            f,
            "evaluate it: huauv eval --policy {} --scenes env1,env2 --domains air,water --trials 100 --out results/dsac",
            self.policy_name()
        )
    }
}

/// Tells two observers the same thing, in order.
struct Both<'a>(&'a mut dyn TrainObserver, Option<&'a mut dyn TrainObserver>);

impl TrainObserver for Both<'_> {
    fn on_episode(&mut self, record: &EpisodeRecord, progress: &Progress) {
        self.0.on_episode(record, progress);
        if let Some(o) = self.1.as_deref_mut() {
            o.on_episode(record, progress);
        }
    }
    fn on_update(&mut self, stats: &UpdateStats, progress: &Progress) {
        self.0.on_update(stats, progress);
        if let Some(o) = self.1.as_deref_mut() {
            o.on_update(stats, progress);
        }
    }
    fn on_checkpoint(&mut self, dir: &Path, progress: &Progress) {
        self.0.on_checkpoint(dir, progress);
        if let Some(o) = self.1.as_deref_mut() {
            o.on_checkpoint(dir, progress);
        }
    }
    fn on_round(&mut self, actor: &InferenceActor, config: &DsacConfig, progress: &Progress) {
        self.0.on_round(actor, config, progress);
        if let Some(o) = self.1.as_deref_mut() {
            o.on_round(actor, config, progress);
        }
    }
}

/// The job behind `huauv train`: resolves `options` ([`TrainOptions::spec`]), opens their
/// telemetry (metrics and recorded episodes, see [`crate::telemetry::TrainingTelemetry`]),
/// trains or resumes the run ([`train`]) telling `observer` how it goes, and finishes the
/// telemetry. Print the outcome for the command's closing lines.
pub fn run(options: &TrainOptions, observer: &mut dyn TrainObserver) -> Result<TrainOutcome> {
    use crate::telemetry::{SinkSpec, Telemetry, TrainingTelemetry};
    let spec = options.spec()?;
    let sinks = options
        .sinks
        .iter()
        .map(|s| s.parse())
        .collect::<Result<Vec<SinkSpec>>>()?;
    let mut telemetry = if sinks.is_empty() {
        None
    } else {
        Some(Telemetry::open(
            &format!("train {}", spec.out.display()),
            &sinks,
            Default::default(),
        )?)
    };
    let t0 = std::time::Instant::now();
    let summary = {
        let mut logged = telemetry.as_mut().map(|t| {
            TrainingTelemetry::new(
                t,
                spec.scenes[0].clone(),
                spec.domain,
                spec.vehicle.clone(),
                options.record_every,
            )
        });
        let mut both = Both(
            observer,
            logged.as_mut().map(|l| l as &mut dyn TrainObserver),
        );
        train(&spec, &mut both)?
    };
    let wall_s = t0.elapsed().as_secs_f64();
    Ok(TrainOutcome {
        summary,
        run_dir: spec.out,
        wall_s,
        telemetry: crate::telemetry::finish_telemetry(telemetry)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agents::dsac::nets::Actor;

    /// Random driving with a wide sensing radius visits often; without shaping, a step's
    /// reward is positive exactly when it resets an uncertainty (and -100 on a collision).
    fn visiting_scene() -> Scene {
        let mut scene = Scene::builtin("env1").unwrap();
        scene.task.sense_radius_m = 3.0;
        scene.task.horizon_steps = 400;
        scene
    }

    fn rollout(
        scene: &Scene,
        config: &DsacConfig,
        steps: usize,
    ) -> (Vec<Transition>, Vec<EpisodeRecord>) {
        let vehicle = VehicleParams::builtin();
        let mut w = Worker::new(0, scene, Domain::Air, &vehicle, 7, 0, config);
        let device = burn::prelude::Device::flex();
        let actor = Actor::new(w.observation.values.len(), 8, 2, &device);
        let actor = InferenceActor::from_actor(&actor);
        let (mut transitions, mut finished) = (Vec::new(), Vec::new());
        w.run(steps, &actor, true, 7, &mut transitions, &mut finished)
            .unwrap();
        (transitions, finished)
    }

    fn bare(episode_end: EpisodeEnd) -> DsacConfig {
        DsacConfig {
            guarded: false,
            episode_end,
            ..DsacConfig::default()
        }
    }

    #[test]
    fn first_visit_episodes_end_at_the_first_reset_and_start_afresh() {
        let scene = visiting_scene();
        let (fixed, _) = rollout(&scene, &bare(EpisodeEnd::Fixed), 2000);
        assert!(
            fixed.iter().any(|t| t.reward > 0.0 && !t.done),
            "fixed-length episodes go on past a visit"
        );
        let (t, finished) = rollout(&scene, &bare(EpisodeEnd::FirstVisit), 2000);
        let visits = t.iter().filter(|t| t.reward > 0.0).count();
        assert!(visits >= 5, "only {visits} visits");
        for (k, tr) in t.iter().enumerate() {
            if tr.reward > 0.0 {
                assert!(
                    tr.done,
                    "step {k}: a visit ends the episode, with its reward"
                );
                if let Some(next) = t.get(k + 1) {
                    assert_ne!(next.obs, tr.next_obs, "step {k}: the next episode is reset");
                }
            }
        }
        // One record per episode, and each visit ended one.
        assert!(
            finished.len() >= visits,
            "{} records, {visits} visits",
            finished.len()
        );
        assert!(finished.iter().all(|r| r.steps <= 400));
    }

    #[test]
    fn visit_continue_marks_each_reset_terminal_but_the_vehicle_carries_on() {
        let scene = visiting_scene();
        let (t, finished) = rollout(&scene, &bare(EpisodeEnd::VisitContinue), 2000);
        let mut continued = 0;
        for (k, tr) in t.iter().enumerate() {
            if tr.reward > 0.0 {
                assert!(tr.done, "step {k}: a reset is terminal for the learner");
                if let Some(next) = t.get(k + 1) {
                    if next.obs == tr.next_obs {
                        continued += 1;
                    }
                }
            }
        }
        assert!(
            continued >= 3,
            "only {continued} visits carried on from where they were"
        );
        // Only the environment's episodes (horizon or collision) are records.
        let collisions = t.iter().filter(|t| t.reward < 0.0).count();
        assert!(finished.len() <= collisions + 2000 / 400 + 1);
        assert!(finished.iter().any(|r| r.steps == 400 || r.collided));
    }

    #[test]
    fn proposed_guard_actions_keep_the_networks_command_and_pay_the_penalty() {
        let mut scene = Scene::builtin("env2").unwrap();
        scene.task.horizon_steps = 3000;
        let executed = DsacConfig::default();
        let proposed = DsacConfig {
            guard_action: GuardAction::Proposed,
            guard_penalty: -1.0,
            ..DsacConfig::default()
        };
        let (a, _) = rollout(&scene, &executed, 1500);
        let (b, _) = rollout(&scene, &proposed, 1500);
        let mut interventions = 0;
        for (k, (x, y)) in a.iter().zip(&b).enumerate() {
            // The same commands reach the environment, so the same states follow.
            assert_eq!(x.next_obs, y.next_obs, "step {k}");
            if x.action != y.action {
                interventions += 1;
                assert!((y.reward - (x.reward - 1.0)).abs() < 1e-4, "step {k}");
            } else {
                assert_eq!(x.reward, y.reward, "step {k}");
            }
        }
        assert!(interventions >= 5, "only {interventions} interventions");
    }

    #[test]
    fn a_residual_worker_at_rest_drives_as_guarded_pursuit_and_stores_the_actors_action() {
        use crate::agents::Policy;
        use crate::agents::pursuit::PursuitPolicy;
        let scene = Scene::builtin("env2").unwrap();
        let vehicle = VehicleParams::builtin();
        let config = DsacConfig {
            residual: super::super::Residual::Pursuit,
            ..DsacConfig::default()
        };
        let mut w = Worker::new(0, &scene, Domain::Air, &vehicle, 7, 0, &config);
        // The actor asks for no correction.
        let actor = super::super::tests::still_actor(w.observation.values.len());
        let (mut transitions, mut finished) = (Vec::new(), Vec::new());
        w.run(600, &actor, false, 7, &mut transitions, &mut finished)
            .unwrap();

        let mut env = MonitoringEnv::new(scene.clone(), Domain::Air, vehicle.clone());
        let mut obs = env.reset(episode_seed(7, 0, 0));
        let mut guard = Guard::new(SafetyConfig::for_scene(&scene, &vehicle));
        let mut pursuit = PursuitPolicy::for_task(&scene.task);
        let mut interventions = 0;
        for (k, t) in transitions.iter().enumerate() {
            let wanted = pursuit.act(&obs);
            let safe = guard.filter(&obs, wanted);
            let result = env.step(safe).unwrap();
            let (theirs, ours) = (
                &t.next_obs[..Observation::VEHICLE_LEN],
                &result.observation.values[..Observation::VEHICLE_LEN],
            );
            for (a, b) in theirs.iter().zip(ours) {
                assert!(
                    (a - b).abs() < 1e-4,
                    "step {k}: {theirs:?} against {ours:?}"
                );
            }
            match t.guard_command {
                // Where the guard acted, the buffer holds the action giving its command.
                Some(g) => {
                    interventions += 1;
                    assert_eq!(t.action, g, "step {k}");
                    let base =
                        Action::to_unit(wanted, scene.task.v_max_m_s, scene.task.w_max_rad_s);
                    let command = super::super::ResidualBase::compose(base, g);
                    let executed =
                        Action::to_unit(safe, scene.task.v_max_m_s, scene.task.w_max_rad_s);
                    for i in 0..2 {
                        assert!((command[i] - executed[i]).abs() < 1e-4, "step {k}");
                    }
                }
                None => assert!(t.action.iter().all(|a| a.abs() < 1e-6), "step {k}"),
            }
            if t.done || result.truncated {
                break;
            }
            obs = result.observation;
        }
        assert!(interventions >= 5, "only {interventions} interventions");
    }
}
