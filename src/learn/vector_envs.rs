//! The envs a learner on the native vector env steps (PPO's and DSAC's vector collector): one
//! vector env per scene (`envs / scenes` each, so a run can learn in Env 1 and Env 2 at once),
//! seen by the loop as one batch: env `i` is env `i mod per` of scene `i / per`'s block. Some
//! envs of each block see the world as the sonar would (its sectors only), the rest as the
//! LiDAR does.

use crate::error::{Error, Result};
use crate::physics::VehicleParams;
use crate::scene::{Domain, Scene};
use crate::vector::{AutoReset, StepBuffers, VectorEnv};

/// How the envs are made: their number, horizon, training-only shaping and narrowed share.
/// `None` keeps the scene's own value.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct EnvSettings {
    /// Names the learner in errors (`ppo`, `dsac`).
    pub learner: &'static str,
    pub envs: usize,
    pub episode_steps: Option<u32>,
    pub approach_reward_per_m: Option<f32>,
    pub collision_reward: Option<f32>,
    pub clearance_reward_per_m: Option<f32>,
    pub clearance_margin_m: Option<f32>,
    /// The learner's discount, for which the approach shaping is potential-based.
    pub gamma: f32,
    /// The approach shaping's own discount (None: `gamma`).
    pub approach_discount: Option<f32>,
    /// Vector env threads (0: one per core).
    pub threads: usize,
    /// Share of each scene's envs that see only the sonar's sectors.
    pub narrow_view_fraction: f32,
}

pub(crate) struct Envs {
    blocks: Vec<(VectorEnv, StepBuffers)>,
    per_scene: usize,
    /// Per scene, the range sectors the water domain's sonar fills.
    sonar_sectors: Vec<Vec<bool>>,
    /// Per env, whether its observation is narrowed to the sonar's sectors.
    narrowed: Vec<bool>,
    pub(crate) observation_len: usize,
    pub(crate) n_targets: usize,
}

impl Envs {
    /// `config.envs` envs split evenly over `scenes`, each episode `config.episode_steps`
    /// long, the shaping and the narrowed views as `config` sets them.
    pub(crate) fn new(
        scenes: &[Scene],
        domain: Domain,
        vehicle: &VehicleParams,
        config: &EnvSettings,
    ) -> Result<Envs> {
        let (envs, learner) = (config.envs, config.learner);
        if scenes.is_empty() {
            return Err(Error::State(format!("{learner}: no scene to train in")));
        }
        if envs == 0 {
            return Err(Error::State(format!("{learner}: envs must be at least 1")));
        }
        if envs % scenes.len() != 0 {
            return Err(Error::State(format!(
                "{learner}: {envs} envs do not split evenly over {} scenes (envs must be a multiple of the scenes)",
                scenes.len()
            )));
        }
        let per_scene = envs / scenes.len();
        let mut blocks = Vec::with_capacity(scenes.len());
        let mut sonar_sectors = Vec::with_capacity(scenes.len());
        for scene in scenes {
            let mut scene = scene.clone();
            if let Some(steps) = config.episode_steps {
                scene.task.horizon_steps = steps;
            }
            if let Some(reward) = config.approach_reward_per_m {
                scene.task.approach_reward_per_m = reward;
            }
            if let Some(reward) = config.collision_reward {
                scene.task.collision_reward = reward;
            }
            if let Some(reward) = config.clearance_reward_per_m {
                scene.task.clearance_reward_per_m = reward;
            }
            if let Some(margin) = config.clearance_margin_m {
                scene.task.clearance_margin_m = margin;
            }
            // Potential-based for this learner's discount unless the run says otherwise.
            scene.task.approach_discount = config.approach_discount.unwrap_or(config.gamma);
            sonar_sectors.push(crate::task::sonar_sectors(&scene, vehicle));
            let env = VectorEnv::new(
                &scene,
                domain,
                vehicle,
                per_scene,
                AutoReset::SameStep,
                config.threads,
            )?;
            let rows = StepBuffers::for_env(&env);
            blocks.push((env, rows));
        }
        let (observation_len, n_targets) = (blocks[0].0.observation_len(), blocks[0].0.n_targets());
        for (k, (env, _)) in blocks.iter().enumerate() {
            if (env.observation_len(), env.n_targets()) != (observation_len, n_targets) {
                return Err(Error::State(format!(
                    "{learner}: scene {} gives {} observation values for {} targets, scene {} {} for {}; one network cannot take both",
                    k,
                    env.observation_len(),
                    env.n_targets(),
                    0,
                    observation_len,
                    n_targets
                )));
            }
        }
        // Spread evenly through each block: env j is narrowed when the running share
        // floor((j + 1) f) steps up.
        let f = config.narrow_view_fraction as f64;
        let narrowed = (0..envs)
            .map(|i| {
                let j = (i % per_scene) as f64;
                ((j + 1.0) * f).floor() > (j * f).floor()
            })
            .collect();
        Ok(Envs {
            blocks,
            per_scene,
            sonar_sectors,
            narrowed,
            observation_len,
            n_targets,
        })
    }

    /// Resets env `i` with `seeds[i]`.
    pub(crate) fn reset(&mut self, seeds: &[Option<u64>]) -> Result<()> {
        let per = self.per_scene;
        for (k, (env, rows)) in self.blocks.iter_mut().enumerate() {
            env.reset(&seeds[k * per..(k + 1) * per], rows.rows())?;
        }
        Ok(())
    }

    /// Steps env `i` with `actions[2i..2i + 2]` (unit actions).
    pub(crate) fn step(&mut self, actions: &[f32]) -> Result<()> {
        let per = self.per_scene;
        for (k, (env, rows)) in self.blocks.iter_mut().enumerate() {
            env.step(&actions[2 * k * per..2 * (k + 1) * per], rows.rows())?;
        }
        Ok(())
    }

    /// The buffers env `i`'s last step wrote, and its row in them.
    pub(crate) fn row(&self, i: usize) -> (&StepBuffers, usize) {
        (&self.blocks[i / self.per_scene].1, i % self.per_scene)
    }

    /// Env `i`'s raw observation as its policy sees it: the sectors the sonar does not fill
    /// read 1.0 when env `i` is narrowed (as `task::narrow_view`).
    pub(crate) fn view(&self, i: usize, observation: &mut [f32]) {
        if !self.narrowed[i] {
            return;
        }
        let seen = &self.sonar_sectors[i / self.per_scene];
        let start = observation.len() - seen.len();
        for (v, &seen) in observation[start..].iter_mut().zip(seen) {
            if !seen {
                *v = 1.0;
            }
        }
    }

    /// Every env's observation, in env order, one block's slice at a time.
    pub(crate) fn observations(&self) -> impl Iterator<Item = &[f32]> {
        self.blocks
            .iter()
            .map(|(_, rows)| rows.observations.as_slice())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::ppo::PpoConfig;

    /// A share of each scene's envs sees the sonar's sectors only, spread through the block;
    /// the others see every sector.
    #[test]
    fn a_share_of_the_envs_sees_only_the_sonars_sectors() {
        let scenes = [
            Scene::builtin("env1").unwrap(),
            Scene::builtin("env2").unwrap(),
        ];
        let vehicle = VehicleParams::builtin();
        let config = PpoConfig {
            envs: 8,
            narrow_view_fraction: 0.5,
            threads: 1,
            ..PpoConfig::default()
        };
        let envs = Envs::new(&scenes, Domain::Air, &vehicle, &config.env_settings()).unwrap();
        assert_eq!(
            envs.narrowed,
            [false, true, false, true, false, true, false, true]
        );
        let seen = crate::task::sonar_sectors(&scenes[0], &vehicle);
        assert!(seen.iter().any(|s| *s) && seen.iter().any(|s| !*s));
        let n = envs.observation_len;
        let raw = vec![0.25f32; n];
        for i in 0..8 {
            let mut view = raw.clone();
            envs.view(i, &mut view);
            let sectors = &view[n - seen.len()..];
            for (k, (&v, &s)) in sectors.iter().zip(&seen).enumerate() {
                let expected = if envs.narrowed[i] && !s { 1.0 } else { 0.25 };
                assert_eq!(v, expected, "env {i} sector {k}");
            }
            assert_eq!(view[..n - seen.len()], raw[..n - seen.len()], "env {i}");
        }
        let none = Envs::new(
            &scenes,
            Domain::Air,
            &vehicle,
            &PpoConfig {
                narrow_view_fraction: 0.0,
                ..config.clone()
            }
            .env_settings(),
        )
        .unwrap();
        assert!(none.narrowed.iter().all(|n| !n));
    }
}
