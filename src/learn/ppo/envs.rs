//! The envs a PPO run steps: one native vector env per scene (`envs / scenes` each, so a run
//! can learn in Env 1 and Env 2 at once), seen by the loop as one batch: env `i` is env
//! `i mod per` of scene `i / per`'s block.

use crate::error::{Error, Result};
use crate::physics::VehicleParams;
use crate::scene::{Domain, Scene};
use crate::vector::{AutoReset, StepBuffers, VectorEnv};

pub(super) struct Envs {
    blocks: Vec<(VectorEnv, StepBuffers)>,
    per_scene: usize,
    pub(super) observation_len: usize,
    pub(super) n_targets: usize,
}

impl Envs {
    /// `envs` envs split evenly over `scenes`, each episode `episode_steps` long.
    pub(super) fn new(
        scenes: &[Scene],
        domain: Domain,
        vehicle: &VehicleParams,
        envs: usize,
        episode_steps: u32,
        threads: usize,
    ) -> Result<Envs> {
        if scenes.is_empty() {
            return Err(Error::State("ppo: no scene to train in".into()));
        }
        if envs % scenes.len() != 0 {
            return Err(Error::State(format!(
                "ppo: {envs} envs do not split evenly over {} scenes (envs must be a multiple of the scenes)",
                scenes.len()
            )));
        }
        let per_scene = envs / scenes.len();
        let mut blocks = Vec::with_capacity(scenes.len());
        for scene in scenes {
            let mut scene = scene.clone();
            scene.task.horizon_steps = episode_steps;
            let env = VectorEnv::new(
                &scene,
                domain,
                vehicle,
                per_scene,
                AutoReset::SameStep,
                threads,
            )?;
            let rows = StepBuffers::for_env(&env);
            blocks.push((env, rows));
        }
        let (observation_len, n_targets) = (blocks[0].0.observation_len(), blocks[0].0.n_targets());
        for (k, (env, _)) in blocks.iter().enumerate() {
            if (env.observation_len(), env.n_targets()) != (observation_len, n_targets) {
                return Err(Error::State(format!(
                    "ppo: scene {} gives {} observation values for {} targets, scene {} {} for {}; one network cannot take both",
                    k,
                    env.observation_len(),
                    env.n_targets(),
                    0,
                    observation_len,
                    n_targets
                )));
            }
        }
        Ok(Envs {
            blocks,
            per_scene,
            observation_len,
            n_targets,
        })
    }

    /// Resets env `i` with `seeds[i]`.
    pub(super) fn reset(&mut self, seeds: &[Option<u64>]) -> Result<()> {
        let per = self.per_scene;
        for (k, (env, rows)) in self.blocks.iter_mut().enumerate() {
            env.reset(&seeds[k * per..(k + 1) * per], rows.rows())?;
        }
        Ok(())
    }

    /// Steps env `i` with `actions[2i..2i + 2]` (unit actions).
    pub(super) fn step(&mut self, actions: &[f32]) -> Result<()> {
        let per = self.per_scene;
        for (k, (env, rows)) in self.blocks.iter_mut().enumerate() {
            env.step(&actions[2 * k * per..2 * (k + 1) * per], rows.rows())?;
        }
        Ok(())
    }

    /// The buffers env `i`'s last step wrote, and its row in them.
    pub(super) fn row(&self, i: usize) -> (&StepBuffers, usize) {
        (&self.blocks[i / self.per_scene].1, i % self.per_scene)
    }

    /// Every env's observation, in env order, one block's slice at a time.
    pub(super) fn observations(&self) -> impl Iterator<Item = &[f32]> {
        self.blocks
            .iter()
            .map(|(_, rows)| rows.observations.as_slice())
    }
}
