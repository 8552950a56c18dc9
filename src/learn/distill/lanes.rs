//! The distillation's environments: each lane drives one episode at a time with the teacher or
//! the student (DAgger's mixture), labels every visited state with the teacher's command, and
//! feeds the dataset the student is fitted on.

use std::path::Path;

use burn::prelude::*;
use rand::RngExt;

use super::config::{DistillConfig, DistillOptions};
use crate::agents::dsac::nets::{Actor, InferenceActor};
use crate::agents::dsac::policy_file;
use crate::agents::dsac::{DsacConfig, NetworkInput, ResidualBase};
use crate::agents::guard::{Guard, SafetyGuard};
use crate::agents::range_memory::RangeMemory;
use crate::agents::safety::SafetyConfig;
use crate::agents::{Policy, guarded_by_name, policy_by_name};
use crate::error::{Error, Result};
use crate::rng::{self, SimRng, mix64};
use crate::scene::Scene;
use crate::task::{Action, MonitoringEnv, Observation};

/// The teacher of one environment: a guarded policy (whose interventions are counted) or any
/// other.
pub(super) enum Teacher {
    Guarded(SafetyGuard),
    Plain(Box<dyn Policy>),
}

impl Teacher {
    pub(super) fn by_name(name: &str, scene: &Scene) -> Result<Teacher> {
        Ok(match guarded_by_name(name, &scene.task)? {
            Some(guard) => Teacher::Guarded(guard),
            None => Teacher::Plain(policy_by_name(name, &scene.task)?),
        })
    }

    pub(super) fn policy(&mut self) -> &mut dyn Policy {
        match self {
            Teacher::Guarded(g) => g,
            Teacher::Plain(p) => p.as_mut(),
        }
    }

    /// The teacher's command and whether its guard changed its policy's.
    pub(super) fn act(&mut self, observation: &Observation, env: &MonitoringEnv) -> (Action, bool) {
        match self {
            Teacher::Guarded(g) => {
                let before = g.interventions();
                let action = g.act_privileged(observation, env);
                (action, g.interventions() > before)
            }
            Teacher::Plain(p) => (p.act_privileged(observation, env), false),
        }
    }
}

/// One environment with its teacher.
pub(super) struct Lane {
    pub(super) id: usize,
    pub(super) env: MonitoringEnv,
    pub(super) observation: Observation,
    pub(super) teacher: Teacher,
    /// Episodes started.
    pub(super) episode: u64,
    pub(super) mix: SimRng,
    /// Whether the student sees only the sonar's sectors this episode.
    pub(super) narrow: bool,
    pub(super) narrow_view_share: f32,
    /// The student's memory of range returns, if it has one (`range_memory_s`).
    pub(super) memory: Option<RangeMemory>,
    /// The controller a residual student corrects (`residual`), acting on the student's view.
    pub(super) base: Option<ResidualBase>,
    /// The student's own guard, and whether it drives through it this episode.
    pub(super) student_guard: Guard,
    /// Its settings in full-view and in narrow-view episodes (their margins may differ).
    pub(super) student_guard_configs: [SafetyConfig; 2],
    pub(super) guarded: bool,
    pub(super) student_guard_share: f32,
}

impl Lane {
    /// Lane `id` in its first episode.
    pub(super) fn new(
        id: usize,
        mut env: MonitoringEnv,
        teacher: Teacher,
        cfg: &DistillConfig,
        student: &DsacConfig,
    ) -> Lane {
        let episode_seed = lane_seed(cfg.seed, id, 0);
        let safety = SafetyConfig::for_scene(env.scene(), env.vehicle());
        let with_margin = |extra_m: f32| SafetyConfig {
            clearance_margin_m: safety.clearance_margin_m + extra_m,
            ..safety
        };
        let student_guard_configs = [
            with_margin(cfg.own_guard_margin_m),
            with_margin(
                cfg.own_guard_margin_narrow_m
                    .unwrap_or(cfg.own_guard_margin_m),
            ),
        ];
        let mut lane = Lane {
            memory: student.range_memory_in(env.scene()),
            base: ResidualBase::new(student.residual, &env.scene().task),
            student_guard: Guard::new(student_guard_configs[0]),
            student_guard_configs,
            guarded: false,
            student_guard_share: cfg.student_guard_share,
            id,
            observation: env.reset(episode_seed),
            env,
            teacher,
            episode: 1,
            mix: rng::stream(mix64(cfg.seed ^ id as u64), "distill/mix"),
            narrow: false,
            narrow_view_share: cfg.narrow_view_share,
        };
        lane.begin_episode(episode_seed);
        lane
    }

    /// Starts the lane's next episode.
    pub(super) fn start_episode(&mut self, seed: u64) {
        let episode_seed = lane_seed(seed, self.id, self.episode);
        self.episode += 1;
        self.observation = self.env.reset(episode_seed);
        self.begin_episode(episode_seed);
    }

    /// Readies the teacher and draws the student's view for the episode just reset.
    pub(super) fn begin_episode(&mut self, episode_seed: u64) {
        self.teacher.policy().reset(episode_seed);
        if let Some(memory) = self.memory.as_mut() {
            memory.reset();
        }
        self.narrow =
            self.narrow_view_share > 0.0 && self.mix.random::<f32>() < self.narrow_view_share;
        // Drawn only when asked for, so that runs without it keep their random stream.
        self.guarded =
            self.student_guard_share > 0.0 && self.mix.random::<f32>() < self.student_guard_share;
        // A fresh guard is a reset one, with this episode's view's margin.
        self.student_guard = Guard::new(self.student_guard_configs[self.narrow as usize]);
    }
}

/// The seed of lane `lane`'s `episode`-th episode.
pub(super) fn lane_seed(seed: u64, lane: usize, episode: u64) -> u64 {
    mix64(seed ^ mix64(((lane as u64) << 40) ^ episode ^ 0xD157))
}

/// The labelled steps: network inputs, the teacher's commands in unit action space, weights.
#[derive(Default)]
pub(super) struct Dataset {
    pub(super) inputs: Vec<f32>,
    pub(super) labels: Vec<f32>,
    pub(super) weights: Vec<f32>,
    pub(super) guard_samples: u64,
}

impl Dataset {
    pub(super) fn len(&self) -> usize {
        self.weights.len()
    }
}

/// The student's starting actor and its settings (bare, whatever the source's).
pub(super) fn student_start(
    options: &DistillOptions,
    obs_len: usize,
    n_targets: usize,
) -> Result<(InferenceActor, DsacConfig)> {
    let name = options.student.as_str();
    let (actor, mut config) = match crate::agents::current_policy_name(name) {
        "distilled" => crate::agents::dsac::shipped_actor()?,
        "new" => {
            // Its first weights come from the distillation's seed, like everything else.
            let config = DsacConfig {
                seed: options.config.seed,
                ..options.new_student.clone()
            };
            config.validate("distill: new_student")?;
            let input_len = NetworkInput::of(&config).input_len(obs_len, n_targets);
            let actor = crate::learn::dsac::params::seeded_parameters(
                Actor::new(input_len, config.hidden, 2, &Device::flex()),
                config.seed,
                "distill/init actor",
            );
            (InferenceActor::from_actor(&actor), config)
        }
        _ if name.starts_with("dsac:") => policy_file::load_policy(
            &crate::agents::dsac::policy_dir(Path::new(&name["dsac:".len()..])),
        )?,
        _ => {
            return Err(Error::Unknown {
                kind: "student",
                name: name.into(),
                expected: "dsac, dsac:PATH, new".into(),
            });
        }
    };
    // The student acts alone: it is not meant for the guard, and no guard setting applies.
    config.guarded = false;
    config.guard_penalty = 0.0;
    config.guard_imitation = 0.0;
    config.guard_action = Default::default();
    Ok((actor, config))
}
