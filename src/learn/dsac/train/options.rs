//! `huauv train`'s settings as plain data ([`TrainOptions`]), resolved into a [`TrainSpec`]
//! (flags over the recipe file over the defaults; what a resumed run may and may not change),
//! and the outcome the command prints.

use std::path::{Path, PathBuf};

use super::{ResumeSchedule, TrainSpec, TrainSummary};
use crate::agents::dsac::DsacConfig;
use crate::agents::dsac::nets::InferenceActor;
use crate::error::{Error, Result};
use crate::physics::VehicleParams;
use crate::scene::Scene;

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
        let (actor, own) =
            crate::agents::dsac::policy_file::load_policy(&crate::agents::dsac::policy_dir(path))?;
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
