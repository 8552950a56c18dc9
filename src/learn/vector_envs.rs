//! The envs a learner on the native vector env steps (PPO's and DSAC's vector collector): one
//! vector env per scene (`envs / scenes` each, so a run can learn in Env 1 and Env 2 at once),
//! seen by the loop as one batch: env `i` is env `i mod per` of scene `i / per`'s block. Some
//! envs of each block see the world as the sonar would (its sectors only), the rest as the
//! LiDAR does.

use crate::agents::dsac::NetworkInput;
use crate::agents::range_memory::RangeMemory;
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
    /// `task.clearance_potential_per_m` and its margin (m) (training only; None: the scene's).
    pub clearance_potential: Option<(f32, f32)>,
    /// `task.start_near_obstacles_fraction` and its band (m) (training only; None: the scene's).
    pub start_near_obstacles: Option<(f32, [f32; 2])>,
    /// `task.near_miss_m` (training only; None: the scene's).
    pub near_miss_m: Option<f32>,
    /// `task.near_miss_ends` (None: the scene's).
    pub near_miss_ends: Option<bool>,
    /// `task.approach_geodesic` and its clearance (m) (None: the scene's).
    pub approach_geodesic: Option<(bool, f32)>,
    /// The learner's discount, for which the approach shaping is potential-based.
    pub gamma: f32,
    /// The approach shaping's own discount (None: `gamma`).
    pub approach_discount: Option<f32>,
    /// Vector env threads (0: one per core).
    pub threads: usize,
    /// Share of each scene's envs that see only the sonar's sectors.
    pub narrow_view_fraction: f32,
    /// Vehicles per team (`task.vehicles`; None: the scene's): `envs` then counts vehicles.
    pub vehicles: Option<u32>,
}

/// What a run's observations and actions look like, whatever env they come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct EnvShape {
    pub observation_len: usize,
    pub n_targets: usize,
    /// Values per unit action (3 in the 3-D task).
    pub action_len: usize,
    /// The observations end with the 3-D task's vertical block.
    pub vertical: bool,
    /// Teammate blocks at their end.
    pub teammates: usize,
}

impl EnvShape {
    /// `input` for these observations (their layout: with or without the vertical block and
    /// the teammates' blocks).
    pub(crate) fn input_for(&self, input: NetworkInput) -> NetworkInput {
        NetworkInput {
            vertical: self.vertical,
            teammates: self.teammates,
            ..input
        }
    }
}

pub(crate) struct Envs {
    /// One vector env per scene the envs fall in, in env order.
    blocks: Vec<(VectorEnv, StepBuffers)>,
    /// The first (local) env of each block.
    starts: Vec<usize>,
    /// Per block, the range sectors the water domain's sonar fills.
    sonar_sectors: Vec<Vec<bool>>,
    /// Per block, its scene (as the envs were made: a range memory fits its tank).
    scenes: Vec<Scene>,
    /// Per env, whether its observation is narrowed to the sonar's sectors.
    narrowed: Vec<bool>,
    pub(crate) observation_len: usize,
    pub(crate) n_targets: usize,
    /// Values per env's unit action: 2, or 3 in the 3-D task (its climb rate).
    pub(crate) action_len: usize,
    /// The observations end with the 3-D task's vertical block.
    pub(crate) vertical: bool,
    /// Teammate blocks at their end.
    pub(crate) teammates: usize,
}

/// Envs per scene of `config.envs` split evenly over `scenes`, or why they do not split.
fn per_scene(scenes: &[Scene], config: &EnvSettings) -> Result<usize> {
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
    Ok(envs / scenes.len())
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
        Envs::block(scenes, domain, vehicle, config, 0..config.envs)
    }

    /// Envs `range` of the run's `config.envs` (a collector's share): each env is what env
    /// `range.start + i` of [`Envs::new`]'s batch is (its scene, its narrowed view; a vector
    /// env's envs play the same episodes whatever their number), here as local env `i`.
    pub(crate) fn block(
        scenes: &[Scene],
        domain: Domain,
        vehicle: &VehicleParams,
        config: &EnvSettings,
        range: std::ops::Range<usize>,
    ) -> Result<Envs> {
        let per_scene = per_scene(scenes, config)?;
        let learner = config.learner;
        if range.is_empty() || range.end > config.envs {
            return Err(Error::State(format!(
                "{learner}: envs {}..{} are not a block of the run's {} envs",
                range.start, range.end, config.envs
            )));
        }
        let mut blocks = Vec::with_capacity(scenes.len());
        let mut starts = Vec::with_capacity(scenes.len());
        let mut sonar_sectors = Vec::with_capacity(scenes.len());
        let mut block_scenes = Vec::with_capacity(scenes.len());
        let mut verticals = Vec::with_capacity(scenes.len());
        let mut teammates = Vec::with_capacity(scenes.len());
        for (k, scene) in scenes.iter().enumerate() {
            let own = (k * per_scene).max(range.start)..((k + 1) * per_scene).min(range.end);
            if own.is_empty() {
                continue;
            }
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
            if let Some((rate, margin_m)) = config.clearance_potential {
                if scene.task.vertical {
                    return Err(Error::invalid(
                        &scene.name,
                        "clearance_potential_per_m",
                        format!("{learner}: the clearance potential applies to the 2-D task only"),
                    ));
                }
                scene.task.clearance_potential_per_m = rate;
                scene.task.clearance_potential_margin_m = margin_m;
            }
            if let Some((fraction, band_m)) = config.start_near_obstacles {
                if scene.task.vertical {
                    return Err(Error::invalid(
                        &scene.name,
                        "start_near_obstacles_fraction",
                        format!("{learner}: starts near the obstacles apply to the 2-D task only"),
                    ));
                }
                scene.task.start_near_obstacles_fraction = fraction;
                [
                    scene.task.start_near_obstacles_min_m,
                    scene.task.start_near_obstacles_max_m,
                ] = band_m;
            }
            if let Some(margin) = config.near_miss_m {
                if margin > 0.0 && scene.task.vertical {
                    return Err(Error::invalid(
                        &scene.name,
                        "near_miss_m",
                        format!("{learner}: the near-miss margin applies to the 2-D task only"),
                    ));
                }
                scene.task.near_miss_m = margin;
            }
            if let Some(ends) = config.near_miss_ends {
                scene.task.near_miss_ends = ends;
            }
            if let Some((on, clearance_m)) = config.approach_geodesic {
                scene.task.approach_geodesic = on;
                scene.task.approach_geodesic_clearance_m = clearance_m;
            }
            if let Some(vehicles) = config.vehicles {
                scene.task.vehicles = vehicles;
            }
            // Potential-based for this learner's discount unless the run says otherwise.
            scene.task.approach_discount = config.approach_discount.unwrap_or(config.gamma);
            sonar_sectors.push(crate::task::sonar_sectors(&scene, vehicle));
            block_scenes.push(scene.clone());
            verticals.push(scene.task.vertical);
            teammates.push(scene.task.teammate_slots());
            let env = VectorEnv::new(
                &scene,
                domain,
                vehicle,
                own.len(),
                AutoReset::SameStep,
                config.threads,
            )?;
            let rows = StepBuffers::for_env(&env);
            starts.push(own.start - range.start);
            blocks.push((env, rows));
        }
        let (observation_len, n_targets) = (blocks[0].0.observation_len(), blocks[0].0.n_targets());
        let action_len = blocks[0].0.action_len();
        let vertical = verticals[0];
        if let Some(k) = teammates.iter().position(|t| *t != teammates[0]) {
            return Err(Error::State(format!(
                "{learner}: scene {k}'s observations hold {} teammates' blocks, scene 0's {}; one network cannot take both",
                teammates[k], teammates[0]
            )));
        }
        let teammates = teammates[0];
        for (k, (env, _)) in blocks.iter().enumerate() {
            if verticals[k] != vertical {
                return Err(Error::State(format!(
                    "{learner}: scene {k} {} the 3-D task and scene 0 {}; one network cannot take both",
                    if vertical { "is not" } else { "is" },
                    if vertical { "is" } else { "is not" },
                )));
            }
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
        // Spread evenly through each scene's block: env j is narrowed when the running share
        // floor((j + 1) f) steps up.
        let f = config.narrow_view_fraction as f64;
        let narrowed = range
            .map(|i| {
                let j = (i % per_scene) as f64;
                ((j + 1.0) * f).floor() > (j * f).floor()
            })
            .collect();
        Ok(Envs {
            blocks,
            starts,
            sonar_sectors,
            scenes: block_scenes,
            narrowed,
            observation_len,
            n_targets,
            action_len,
            vertical,
            teammates,
        })
    }

    /// The observation length, targets' count, action length and layout of the run's envs,
    /// from one env per scene (a learner that steps no envs itself sizes its networks by it),
    /// or why the scenes do not go together.
    pub(crate) fn shape(
        scenes: &[Scene],
        domain: Domain,
        vehicle: &VehicleParams,
        config: &EnvSettings,
    ) -> Result<EnvShape> {
        let per_scene = per_scene(scenes, config)?;
        let one_each = EnvSettings {
            threads: 1,
            ..config.clone()
        };
        let mut shape = None;
        for (k, scene) in scenes.iter().enumerate() {
            // One team of the scene (one vehicle, or a whole team).
            let first = k * per_scene;
            let team = config.vehicles.unwrap_or(scene.task.vehicles).max(1) as usize;
            let envs = Envs::block(scenes, domain, vehicle, &one_each, first..first + team)?;
            let this = envs.shape_of();
            match shape {
                None => shape = Some(this),
                Some(first) if first != this => {
                    return Err(Error::State(format!(
                        "{}: scene {k} gives {} observation values for {} targets and {} action values, scene 0 {} for {} and {}; one network cannot take both",
                        config.learner,
                        this.observation_len,
                        this.n_targets,
                        this.action_len,
                        first.observation_len,
                        first.n_targets,
                        first.action_len
                    )));
                }
                Some(_) => {}
            }
        }
        shape.ok_or_else(|| Error::State(format!("{}: no scene to train in", config.learner)))
    }

    /// What these envs' observations and actions look like.
    pub(crate) fn shape_of(&self) -> EnvShape {
        EnvShape {
            observation_len: self.observation_len,
            n_targets: self.n_targets,
            action_len: self.action_len,
            vertical: self.vertical,
            teammates: self.teammates,
        }
    }

    /// The number of envs.
    pub(crate) fn len(&self) -> usize {
        self.narrowed.len()
    }

    /// The block env `i` is in and its row there.
    fn locate(&self, i: usize) -> (usize, usize) {
        let k = self.starts.partition_point(|&s| s <= i) - 1;
        (k, i - self.starts[k])
    }

    /// Block `k`'s envs, as a range of env indices.
    fn span(&self, k: usize) -> std::ops::Range<usize> {
        self.starts[k]..self.starts.get(k + 1).copied().unwrap_or(self.len())
    }

    /// Resets env `i` with `seeds[i]`.
    pub(crate) fn reset(&mut self, seeds: &[Option<u64>]) -> Result<()> {
        for k in 0..self.blocks.len() {
            let span = self.span(k);
            let (env, rows) = &mut self.blocks[k];
            env.reset(&seeds[span], rows.rows())?;
        }
        Ok(())
    }

    /// Steps env `i` with `actions[a i..a (i + 1)]` (unit actions, `a` = `action_len`).
    pub(crate) fn step(&mut self, actions: &[f32]) -> Result<()> {
        let a = self.action_len;
        for k in 0..self.blocks.len() {
            let span = self.span(k);
            let (env, rows) = &mut self.blocks[k];
            env.step(&actions[a * span.start..a * span.end], rows.rows())?;
        }
        Ok(())
    }

    /// The buffers env `i`'s last step wrote, and its row in them.
    pub(crate) fn row(&self, i: usize) -> (&StepBuffers, usize) {
        let (k, j) = self.locate(i);
        (&self.blocks[k].1, j)
    }

    /// Env `i`'s raw observation as its policy sees it: the sectors the sonar does not fill
    /// read 1.0 when env `i` is narrowed (as `task::narrow_view`).
    pub(crate) fn view(&self, i: usize, observation: &mut [f32]) {
        if !self.narrowed[i] {
            return;
        }
        let seen = &self.sonar_sectors[self.locate(i).0];
        let end = observation.len()
            - crate::task::Observation::tail_len(self.n_targets, self.vertical, self.teammates);
        let start = end - seen.len();
        for (v, &seen) in observation[start..end].iter_mut().zip(seen) {
            if !seen {
                *v = 1.0;
            }
        }
    }

    /// The networks' inputs (`input`'s mapping of each env's view) of the raw observations
    /// `raw` of envs `first..`, in order, appended to `out`.
    /// With `memories` (one per row of `raw`), each row's sectors are filled from its env's
    /// range memory after the view and before `input`'s mapping, as a policy acting with one
    /// does ([`NetworkInput::apply_remembering`]).
    pub(crate) fn network_inputs(
        &self,
        first: usize,
        raw: &[f32],
        input: &NetworkInput,
        mut memories: Option<&mut [RangeMemory]>,
        out: &mut Vec<f32>,
    ) {
        let mut row = Vec::with_capacity(self.observation_len);
        for (k, chunk) in raw.chunks_exact(self.observation_len).enumerate() {
            row.clear();
            row.extend_from_slice(chunk);
            self.view(first + k, &mut row);
            let memory = memories.as_deref_mut().map(|m| &mut m[k]);
            input.apply_remembering(memory, &mut row, self.n_targets);
            out.extend_from_slice(&row);
        }
    }

    /// Every env's network input after the last reset or step, in env order, into `out`
    /// (with `memories`, one per env, filled from and into them).
    pub(crate) fn current_inputs(
        &self,
        input: &NetworkInput,
        mut memories: Option<&mut [RangeMemory]>,
        out: &mut Vec<f32>,
    ) {
        out.clear();
        let mut first = 0;
        for block in self.observations() {
            let rows = block.len() / self.observation_len;
            let own = memories.as_deref_mut().map(|m| &mut m[first..first + rows]);
            self.network_inputs(first, block, input, own, out);
            first += rows;
        }
    }

    /// An empty range memory for each env, fitted to its scene's tank: returns nearer than
    /// `reach_m` kept for `lifetime_s`.
    pub(crate) fn range_memories(&self, lifetime_s: f32, reach_m: f32) -> Vec<RangeMemory> {
        (0..self.len())
            .map(|i| RangeMemory::new(lifetime_s, reach_m, &self.scenes[self.locate(i).0]))
            .collect()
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

    /// In the 3-D task the narrowed view masks the sectors and leaves the vertical block after
    /// them; the envs say their action has three values.
    #[test]
    fn the_narrowed_view_of_the_3d_task_leaves_its_vertical_block() {
        let scenes = [Scene::builtin("crossing3d").unwrap()];
        let vehicle = VehicleParams::builtin();
        let config = PpoConfig {
            envs: 2,
            narrow_view_fraction: 0.5,
            threads: 1,
            ..PpoConfig::default()
        };
        let envs = Envs::new(&scenes, Domain::Air, &vehicle, &config.env_settings()).unwrap();
        let shape = envs.shape_of();
        assert_eq!((shape.action_len, shape.vertical), (3, true));
        let n = envs.observation_len;
        let tail = crate::task::Observation::vertical_len(envs.n_targets, true);
        let seen = crate::task::sonar_sectors(&scenes[0], &vehicle);
        let mut view = vec![0.25f32; n];
        envs.view(1, &mut view);
        assert!(envs.narrowed[1]);
        assert!(view[n - tail..].iter().all(|&v| v == 0.25));
        let sectors = &view[n - tail - seen.len()..n - tail];
        for (&v, &s) in sectors.iter().zip(&seen) {
            assert_eq!(v, if s { 0.25 } else { 1.0 });
        }
    }
}
