//! A training worker: one environment, its exploration noise and its episode counter, acting
//! with the round's copy of the actor (through the guard, the range memory and a residual's
//! base controller where the run has them) and handing back its transitions in order.

use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::observer::EpisodeRecord;
use crate::agents::dsac::nets::InferenceActor;
use crate::agents::dsac::{DsacConfig, EpisodeEnd, GuardAction, NetworkInput, ResidualBase};
use crate::agents::guard::Guard;
use crate::agents::range_memory::RangeMemory;
use crate::agents::safety::SafetyConfig;
use crate::error::Result;
use crate::learn::dsac::replay::Transition;
use crate::physics::VehicleParams;
use crate::rng::{self, SimRng, mix64};
use crate::scene::{Domain, Scene};
use crate::task::{Action, MonitoringEnv, Observation};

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
            residual: crate::agents::dsac::Residual::Pursuit,
            ..DsacConfig::default()
        };
        let mut w = Worker::new(0, &scene, Domain::Air, &vehicle, 7, 0, &config);
        // The actor asks for no correction.
        let actor = crate::agents::dsac::tests::still_actor(w.observation.values.len());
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
                    let command = crate::agents::dsac::ResidualBase::compose(base, g);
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
