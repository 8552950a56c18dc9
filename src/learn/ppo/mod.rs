//! PPO (Schulman et al. 2017) on the native vector env, as CleanRL's `ppo_continuous_action.py`
//! has it: rollouts of `envs x rollout_steps` transitions, GAE, the clipped surrogate, a value
//! loss, advantage normalisation per minibatch and rewards scaled by the running spread of the
//! discounted return. What is this module's own: the policy is DSAC's tanh-squashed Gaussian
//! actor (so a trained PPO run is a `ppo:FOLDER` policy that every command loads),
//! and a truncated episode bootstraps from the critic's value of its last observation.
//!
//! The loop acts on the whole batch of envs in one network call (actor and critic on burn's
//! plain device), steps the vector env in one call, and updates on the rollout. Each phase is
//! timed, so `huauv bench train --algo ppo` can say where the time goes.

pub mod checkpoint;
pub mod config;
pub mod gae;
pub mod loss;

pub use checkpoint::PpoProgress;
pub use config::PpoConfig;
pub use gae::advantages;
pub use loss::{LossTerms, ppo_loss};

use std::path::PathBuf;
use std::time::Instant;

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::RngExt;
use rand::seq::SliceRandom;
use rand_distr::StandardNormal;
use serde::Serialize;

use crate::agents::dsac::nets::{Actor, log_tanh_derivative};
use crate::agents::dsac::{DsacConfig, NetworkInput};
use crate::csv_io::{Appender, Fixed, Shortest};
use crate::error::{Error, Result};
use crate::learn::dsac::params::seeded_parameters;
use crate::learn::vector_envs::Envs;
use crate::physics::VehicleParams;
use crate::scene::{Domain, Scene};

const HALF_LN_2PI: f32 = 0.918_938_5;

/// V(s): two tanh layers, then one value.
#[derive(Module, Debug)]
pub struct ValueNet {
    l1: Linear,
    l2: Linear,
    out: Linear,
}

impl ValueNet {
    pub fn new(obs_dim: usize, hidden: usize, device: &Device) -> ValueNet {
        ValueNet {
            l1: LinearConfig::new(obs_dim, hidden).init(device),
            l2: LinearConfig::new(hidden, hidden).init(device),
            out: LinearConfig::new(hidden, 1).init(device),
        }
    }

    /// `[B, 1]`.
    pub fn forward(&self, obs: Tensor<2>) -> Tensor<2> {
        self.out
            .forward(self.l2.forward(self.l1.forward(obs).tanh()).tanh())
    }
}

/// log pi(a | s) of the actions whose pre-squash values are `pre_tanh` (`[B, 1]`, with the tanh
/// change of variables), and the entropy of the Gaussian before the squash (`[B, 1]`; the
/// squashed one has no closed form, and the bonus only needs to keep the spread from
/// collapsing).
pub fn log_prob_and_entropy(
    actor: &Actor,
    obs: Tensor<2>,
    pre_tanh: Tensor<2>,
) -> (Tensor<2>, Tensor<2>) {
    let (mean, log_std) = actor.forward(obs);
    log_prob_and_entropy_of(mean, log_std, pre_tanh)
}

/// [`log_prob_and_entropy`] from the actor's outputs.
fn log_prob_and_entropy_of(
    mean: Tensor<2>,
    log_std: Tensor<2>,
    pre_tanh: Tensor<2>,
) -> (Tensor<2>, Tensor<2>) {
    let z = (pre_tanh.clone() - mean) / log_std.clone().exp();
    let log_prob = (z.square().mul_scalar(-0.5)
        - log_std.clone()
        - HALF_LN_2PI
        - log_tanh_derivative(pre_tanh))
    .sum_dim(1);
    let entropy = log_std.add_scalar(0.5 + HALF_LN_2PI).sum_dim(1);
    (log_prob, entropy)
}

/// The same log-probability for one action, in plain Rust (the rollout's, from the actor's
/// outputs of the acting call).
fn log_prob_of(mean: &[f32], log_std: &[f32], pre_tanh: &[f32]) -> f32 {
    let mut sum = 0.0f32;
    for k in 0..mean.len() {
        let z = (pre_tanh[k] - mean[k]) / log_std[k].exp();
        let u = pre_tanh[k];
        // log(1 - tanh(u)^2), as log_tanh_derivative writes it.
        let log_jacobian = 2.0 * (std::f32::consts::LN_2 - u - softplus(-2.0 * u));
        sum += -0.5 * z * z - log_std[k] - HALF_LN_2PI - log_jacobian;
    }
    sum
}

fn softplus(x: f32) -> f32 {
    if x > 20.0 { x } else { x.exp().ln_1p() }
}

/// One rollout, time-major (`t * envs + i`).
#[derive(Default)]
pub struct Rollout {
    pub envs: usize,
    pub inputs: Vec<f32>,
    pub pre_tanh: Vec<f32>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
    pub rewards: Vec<f32>,
    pub ended: Vec<bool>,
    pub end_values: Vec<f32>,
    pub last_values: Vec<f32>,
}

impl Rollout {
    fn clear(&mut self, envs: usize) {
        self.envs = envs;
        for v in [
            &mut self.inputs,
            &mut self.pre_tanh,
            &mut self.log_probs,
            &mut self.values,
            &mut self.rewards,
            &mut self.end_values,
            &mut self.last_values,
        ] {
            v.clear();
        }
        self.ended.clear();
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Refuses a rollout holding a non-finite input or reward (a physics blow-up, a broken
    /// sensor), naming the iteration and the env, before any update learns from it.
    pub fn check_finite(&self, iteration: u64) -> Result<()> {
        let n = self.envs.max(1);
        let d = self.inputs.len() / self.rewards.len().max(1);
        if let Some(k) = self.inputs.iter().position(|v| !v.is_finite()) {
            return Err(Error::State(format!(
                "ppo: a non-finite observation value in iteration {iteration} (env {}, step {}); the rollout is refused",
                (k / d.max(1)) % n,
                k / d.max(1) / n
            )));
        }
        if let Some(k) = self.rewards.iter().position(|v| !v.is_finite()) {
            return Err(Error::State(format!(
                "ppo: a non-finite reward in iteration {iteration} (env {}, step {}); the rollout is refused",
                k % n,
                k / n
            )));
        }
        Ok(())
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }
}

/// What one update over a rollout did (means over its minibatches).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateRecord {
    pub policy_loss: f32,
    pub value_loss: f32,
    pub entropy: f32,
    pub approx_kl: f32,
    pub clip_fraction: f32,
    /// The mirror-symmetry term (0 without `mirror_coef`).
    pub mirror_loss: f32,
}

/// The actor, the critic and their optimisers.
pub struct PpoLearner {
    pub config: PpoConfig,
    pub obs_dim: usize,
    device: Device,
    pub actor: Actor,
    pub critic: ValueNet,
    actor_optim: ModuleOptimizer,
    critic_optim: ModuleOptimizer,
}

/// The actor's and the critic's outputs for a batch of inputs.
pub struct Acting {
    pub mean: Vec<f32>,
    pub log_std: Vec<f32>,
    pub values: Vec<f32>,
}

fn adam(max_grad_norm: f32) -> ModuleOptimizer {
    AdamConfig::new()
        .with_epsilon(1e-5)
        .with_grad_clipping(Some(
            burn::optim::grad_clipping::GradientClippingConfig::Norm(max_grad_norm),
        ))
        .init()
}

fn to_vec(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}

impl PpoLearner {
    /// Fresh networks from `config.seed`.
    pub fn new(config: PpoConfig, obs_dim: usize) -> PpoLearner {
        let device = Device::flex().autodiff();
        let actor = seeded_parameters(
            Actor::new(obs_dim, config.hidden, 2, &device),
            config.seed,
            "ppo/init actor",
        );
        let critic = seeded_parameters(
            ValueNet::new(obs_dim, config.hidden, &device),
            config.seed,
            "ppo/init critic",
        );
        PpoLearner {
            actor_optim: adam(config.max_grad_norm),
            critic_optim: adam(config.max_grad_norm),
            config,
            obs_dim,
            device,
            actor,
            critic,
        }
    }

    #[cfg(test)]
    fn plain(&self, data: &[f32], rows: usize) -> Tensor<2> {
        let device = self.device.clone().without_autodiff();
        Tensor::from_data(
            TensorData::new(data.to_vec(), [rows, data.len() / rows.max(1)]),
            &device,
        )
    }

    fn tensor(&self, data: Vec<f32>, rows: usize) -> Tensor<2> {
        let cols = data.len() / rows.max(1);
        Tensor::from_data(TensorData::new(data, [rows, cols]), &self.device)
    }

    /// Copies of the actor and the critic on the plain device, for acting: made once per
    /// rollout (the weights do not change during one), not once per step.
    pub fn acting_nets(&self) -> ActerNets {
        ActerNets {
            actor: self.actor.valid(),
            critic: self.critic.valid(),
            device: self.device.clone().without_autodiff(),
        }
    }
}

/// The actor and the critic without autodiff, for the rollout's network calls.
pub struct ActerNets {
    actor: Actor,
    critic: ValueNet,
    device: Device,
}

impl ActerNets {
    fn tensor(&self, data: &[f32], rows: usize) -> Tensor<2> {
        let cols = data.len() / rows.max(1);
        Tensor::from_data(TensorData::new(data.to_vec(), [rows, cols]), &self.device)
    }

    /// The actor and the critic on `rows` inputs, each in one call.
    pub fn act(&self, inputs: &[f32], rows: usize) -> Acting {
        let obs = self.tensor(inputs, rows);
        let (mean, log_std) = self.actor.forward(obs.clone());
        let values = self.critic.forward(obs);
        Acting {
            mean: to_vec(mean),
            log_std: to_vec(log_std),
            values: to_vec(values),
        }
    }

    /// The critic alone (for the observations after a rollout and at truncations).
    pub fn values(&self, inputs: &[f32], rows: usize) -> Vec<f32> {
        if rows == 0 {
            return Vec::new();
        }
        to_vec(self.critic.forward(self.tensor(inputs, rows)))
    }
}

impl PpoLearner {
    /// `epochs` passes over `rollout` in `minibatches` shuffled minibatches, at step size `lr`.
    /// With `mirror` (the input mapping and the targets' count) and a `mirror_coef`, the
    /// actor is also held to the tank's mirror symmetry ([`NetworkInput::mirror`]).
    pub fn update(
        &mut self,
        rollout: &Rollout,
        lr: f64,
        rng: &mut impl rand::Rng,
        mirror: Option<(NetworkInput, usize)>,
    ) -> UpdateRecord {
        let cfg = self.config.clone();
        let n = rollout.len();
        let adv = advantages(
            &rollout.rewards,
            &rollout.values,
            &rollout.ended,
            &rollout.end_values,
            &rollout.last_values,
            cfg.gamma,
            cfg.gae_lambda,
        );
        let returns: Vec<f32> = adv
            .iter()
            .zip(&rollout.values)
            .map(|(a, v)| a + v)
            .collect();
        let d = self.obs_dim;
        let mut order: Vec<usize> = (0..n).collect();
        let size = n / cfg.minibatches;
        let mut sum = UpdateRecord::default();
        let mut count = 0.0f32;
        for _ in 0..cfg.epochs {
            order.shuffle(rng);
            for mb in order.chunks_exact(size.max(1)).take(cfg.minibatches) {
                let b = mb.len();
                let mut obs = Vec::with_capacity(b * d);
                let mut pre = Vec::with_capacity(b * 2);
                let (mut old, mut a, mut ret) = (Vec::new(), Vec::new(), Vec::new());
                for &k in mb {
                    obs.extend_from_slice(&rollout.inputs[k * d..(k + 1) * d]);
                    pre.extend_from_slice(&rollout.pre_tanh[k * 2..k * 2 + 2]);
                    old.push(rollout.log_probs[k]);
                    a.push(adv[k]);
                    ret.push(returns[k]);
                }
                if cfg.normalize_advantages && b > 1 {
                    let mean = a.iter().sum::<f32>() / b as f32;
                    let var = a.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / (b - 1) as f32;
                    let std = var.sqrt() + 1e-8;
                    a.iter_mut().for_each(|x| *x = (*x - mean) / std);
                }
                let mirrored = match mirror {
                    Some((input, targets)) if cfg.mirror_coef > 0.0 => {
                        let mut m = obs.clone();
                        for row in m.chunks_exact_mut(d) {
                            input.mirror(row, targets);
                        }
                        Some(self.tensor(m, b))
                    }
                    _ => None,
                };
                let obs = self.tensor(obs, b);
                let (mean, log_std) = self.actor.forward(obs.clone());
                let symmetry = mirrored.map(|m| {
                    // The mirror image's action, mirrored back: the same forward speed, the
                    // yaw rate's sign flipped; the same spread.
                    let (m_mean, m_log_std) = self.actor.forward(m);
                    let flip = Tensor::<2>::from_data(
                        TensorData::new(vec![1.0f32, -1.0], [1, 2]),
                        &self.device,
                    );
                    (mean.clone() - m_mean * flip).square().mean()
                        + (log_std.clone() - m_log_std).square().mean()
                });
                let (new_log_prob, entropy) =
                    log_prob_and_entropy_of(mean, log_std, self.tensor(pre, b));
                let new_value = self.critic.forward(obs);
                let mut terms = ppo_loss(
                    new_log_prob,
                    self.tensor(old, b),
                    self.tensor(a, b),
                    new_value,
                    self.tensor(ret, b),
                    entropy,
                    &cfg,
                );
                if let Some(symmetry) = symmetry {
                    sum.mirror_loss += symmetry.clone().into_scalar::<f32>();
                    terms.loss = terms.loss + symmetry.mul_scalar(cfg.mirror_coef);
                }
                let mut grads = terms.loss.backward();
                let actor_grads = GradientsParams::from_module(&mut grads, &self.actor);
                let critic_grads = GradientsParams::from_module(&mut grads, &self.critic);
                let actor = std::mem::replace(&mut self.actor, Actor::new(1, 1, 2, &self.device));
                self.actor = self.actor_optim.step(lr, actor, actor_grads);
                let critic = std::mem::replace(&mut self.critic, ValueNet::new(1, 1, &self.device));
                self.critic = self.critic_optim.step(lr, critic, critic_grads);
                sum.policy_loss += terms.policy;
                sum.value_loss += terms.value;
                sum.entropy += terms.entropy;
                sum.approx_kl += terms.approx_kl;
                sum.clip_fraction += terms.clip_fraction;
                count += 1.0;
            }
        }
        let c = count.max(1.0);
        UpdateRecord {
            policy_loss: sum.policy_loss / c,
            value_loss: sum.value_loss / c,
            entropy: sum.entropy / c,
            approx_kl: sum.approx_kl / c,
            clip_fraction: sum.clip_fraction / c,
            mirror_loss: sum.mirror_loss / c,
        }
    }
}

/// Rewards divided by the running standard deviation of each env's discounted return
/// (Welford's mean and variance over every env and step); saved with a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct RewardScale {
    gamma: f64,
    returns: Vec<f64>,
    count: f64,
    mean: f64,
    m2: f64,
}

impl RewardScale {
    fn new(envs: usize, gamma: f32) -> RewardScale {
        RewardScale {
            gamma: gamma as f64,
            returns: vec![0.0; envs],
            count: 0.0,
            mean: 0.0,
            m2: 0.0,
        }
    }

    /// `reward` scaled, then held in `[-clip, clip]` when `clip > 0`.
    fn scale(&mut self, env: usize, reward: f32, ended: bool, clip: f32) -> f32 {
        let g = self.returns[env] * self.gamma + reward as f64;
        self.returns[env] = if ended { 0.0 } else { g };
        self.count += 1.0;
        let delta = g - self.mean;
        self.mean += delta / self.count;
        self.m2 += delta * (g - self.mean);
        let var = if self.count > 1.0 {
            self.m2 / (self.count - 1.0)
        } else {
            1.0
        };
        let scaled = reward as f64 / (var + 1e-8).sqrt();
        if clip > 0.0 {
            scaled.clamp(-clip as f64, clip as f64) as f32
        } else {
            scaled as f32
        }
    }
}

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

/// The run folder's snapshots: one policy folder per `snapshot_every` rollouts, named by the
/// environment steps done (zero-padded, so they sort).
pub const SNAPSHOTS_DIR: &str = "snapshots";

/// One iteration: a rollout and the update on it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct IterationRecord {
    pub iteration: u64,
    pub env_steps: u64,
    /// Episodes that ended in this rollout, their mean (unscaled) return and collisions.
    pub episodes: u64,
    pub mean_return: f64,
    pub collisions: u64,
    pub update: UpdateRecord,
    /// Wall time of the iteration's phases (s): stepping the envs, the network calls while
    /// acting, the update.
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

/// The run's log, a row per rollout.
pub const ITERATIONS_FILE: &str = "iterations.csv";

const ITERATIONS_HEADER: [&str; 13] = [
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
}

/// What a run did.
pub struct PpoOutcome {
    /// The iterations this call ran.
    pub iterations: Vec<IterationRecord>,
    pub learner: PpoLearner,
    pub progress: PpoProgress,
}

/// The DSAC settings that describe a PPO actor to the policy reader: its width, and the
/// default input mapping it was trained on, bare.
fn policy_settings(config: &PpoConfig) -> DsacConfig {
    DsacConfig {
        hidden: config.hidden,
        target_velocity: config.target_velocity,
        sector_scale: config.sector_scale,
        approach_reward_per_m: Some(config.approach_reward_per_m),
        guarded: false,
        seed: config.seed,
        ..DsacConfig::default()
    }
}

/// Trains until `options.env_steps` environment steps are done (a resumed run counts the
/// ones it has); `on_iteration` sees each iteration.
pub fn train(
    options: &PpoOptions,
    on_iteration: &mut dyn FnMut(&IterationRecord),
) -> Result<PpoOutcome> {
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
        Some((learner, _, _)) => learner.config.clone(),
        None => options.config.clone(),
    };
    cfg.validate("ppo")?;
    let mut envs = Envs::new(
        &options.scenes,
        options.domain,
        &options.vehicle,
        &cfg.env_settings(),
    )?;
    let n = cfg.envs;
    let input = NetworkInput::of(&policy_settings(&cfg));
    let (obs_len, targets) = (envs.observation_len, envs.n_targets);
    let d = input.input_len(obs_len, targets);
    let (mut learner, start, mut scale) = match resumed {
        Some((learner, progress, scale)) => {
            if learner.obs_dim != d {
                return Err(Error::State(format!(
                    "ppo: the checkpoint's networks take {} inputs, this scene's observation gives {d}",
                    learner.obs_dim
                )));
            }
            (learner, progress, scale)
        }
        None => (
            PpoLearner::new(cfg.clone(), d),
            PpoProgress::default(),
            RewardScale::new(n, cfg.gamma),
        ),
    };
    // Every stream, and the envs' first episodes, from the seed and the iteration the run
    // starts at: a resumed run is reproducible from its checkpoint.
    let key = cfg.seed ^ crate::rng::mix64(start.iterations ^ 0x9970);
    let seeds: Vec<Option<u64>> = (0..n)
        .map(|i| Some(crate::rng::mix64(key ^ crate::rng::mix64(i as u64 ^ 0x990))))
        .collect();
    envs.reset(&seeds)?;
    let mut noise = crate::rng::stream(key, "ppo/actions");
    let mut shuffle = crate::rng::stream(key, "ppo/minibatches");
    let mut log = match &options.out {
        Some(out) => {
            std::fs::create_dir_all(out).map_err(|source| Error::Io {
                path: out.clone(),
                action: "create folder",
                source,
            })?;
            let path = out.join(ITERATIONS_FILE);
            if options.resume {
                crate::csv_io::truncate_log(&path, start.iterations)?;
            }
            Some(Appender::open(path, &ITERATIONS_HEADER)?)
        }
        None => None,
    };
    let per_iteration = cfg.batch_size() as u64;
    let iterations = options.env_steps.div_ceil(per_iteration).max(1);
    let mut progress = start;
    let notes = format!(
        "PPO, from the task's reward alone (no teacher, no guard); {} envs x {} steps per rollout, seed {}",
        cfg.envs, cfg.rollout_steps, cfg.seed
    );
    let mut rollout = Rollout::default();
    let mut records = Vec::new();
    // The networks' inputs of raw observations of envs `first..`, in order.
    let map_rows = |envs: &Envs, first: usize, raw: &[f32], out: &mut Vec<f32>| {
        let mut row = Vec::with_capacity(obs_len);
        for (k, chunk) in raw.chunks_exact(obs_len).enumerate() {
            row.clear();
            row.extend_from_slice(chunk);
            envs.view(first + k, &mut row);
            input.apply(&mut row, targets);
            out.extend_from_slice(&row);
        }
    };
    let observe_all = |envs: &Envs, out: &mut Vec<f32>| {
        out.clear();
        let mut first = 0;
        for block in envs.observations() {
            map_rows(envs, first, block, out);
            first += block.len() / obs_len;
        }
    };
    let mut current = Vec::with_capacity(n * d);
    observe_all(&envs, &mut current);
    let mut actions = vec![0.0f32; 2 * n];
    for iteration in start.iterations..iterations {
        let lr = if cfg.anneal_lr {
            cfg.lr * (1.0 - iteration as f64 / iterations as f64)
        } else {
            cfg.lr
        };
        let mut record = IterationRecord {
            iteration,
            env_steps: progress.env_steps + per_iteration,
            ..Default::default()
        };
        let mut return_sum = 0.0f64;
        rollout.clear(n);
        let nets = learner.acting_nets();
        for _ in 0..cfg.rollout_steps {
            let clock = Instant::now();
            let acted = nets.act(&current, n);
            for i in 0..n {
                let mut pre = [0.0f32; 2];
                for k in 0..2 {
                    let eps: f32 = noise.sample(StandardNormal);
                    pre[k] = acted.mean[i * 2 + k] + acted.log_std[i * 2 + k].exp() * eps;
                    actions[i * 2 + k] = pre[k].tanh();
                }
                let lp = log_prob_of(
                    &acted.mean[i * 2..i * 2 + 2],
                    &acted.log_std[i * 2..i * 2 + 2],
                    &pre,
                );
                rollout.pre_tanh.extend_from_slice(&pre);
                rollout.log_probs.push(lp);
            }
            rollout.inputs.extend_from_slice(&current);
            rollout.values.extend_from_slice(&acted.values);
            record.inference_s += clock.elapsed().as_secs_f64();

            let clock = Instant::now();
            envs.step(&actions)?;
            record.env_s += clock.elapsed().as_secs_f64();

            let clock = Instant::now();
            let mut cut_off = Vec::new();
            for i in 0..n {
                let (rows, j) = envs.row(i);
                let ended = rows.terminated[j] || rows.truncated[j];
                let reward = rows.rewards[j];
                if !reward.is_finite() {
                    return Err(Error::State(format!(
                        "ppo: env {i} gave a non-finite reward ({reward}) in iteration {iteration}"
                    )));
                }
                rollout.rewards.push(if cfg.normalize_rewards {
                    scale.scale(i, reward, ended, cfg.reward_clip)
                } else {
                    reward
                });
                rollout.ended.push(ended);
                rollout.end_values.push(0.0);
                if rows.truncated[j] && !rows.terminated[j] {
                    cut_off.push(i);
                }
                if rows.episode_done[j] {
                    record.episodes += 1;
                    return_sum += rows.episode_return[j];
                    record.collisions += rows.final_info.collided[j] as u64;
                }
            }
            if !cut_off.is_empty() {
                let mut finals = Vec::with_capacity(cut_off.len() * d);
                for &i in &cut_off {
                    let (rows, j) = envs.row(i);
                    map_rows(
                        &envs,
                        i,
                        &rows.final_observations[j * obs_len..(j + 1) * obs_len],
                        &mut finals,
                    );
                }
                let values = nets.values(&finals, cut_off.len());
                let base = rollout.end_values.len() - n;
                for (&i, v) in cut_off.iter().zip(values) {
                    rollout.end_values[base + i] = v;
                }
            }
            observe_all(&envs, &mut current);
            record.inference_s += clock.elapsed().as_secs_f64();
        }
        rollout.check_finite(iteration)?;
        let clock = Instant::now();
        rollout.last_values = nets.values(&current, n);
        record.inference_s += clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        record.update = learner.update(&rollout, lr, &mut shuffle, Some((input, targets)));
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
        progress.iterations = iteration + 1;
        progress.env_steps += per_iteration;
        progress.episodes += record.episodes;
        if let Some(log) = log.as_mut() {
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
            })?;
        }
        let last = iteration + 1 == iterations;
        let every = |k: u64| k > 0 && progress.iterations % k == 0;
        let snapshot = every(options.snapshot_every);
        if let Some(out) = &options.out
            && (last || snapshot || every(options.checkpoint_every))
        {
            let dir = checkpoint::save(out, &learner, progress, &scale, &notes)?;
            if snapshot {
                let name = format!("{:012}", progress.env_steps);
                checkpoint::export_policy(
                    &dir,
                    &out.join(SNAPSHOTS_DIR).join(name),
                    &format!("snapshot at {} env steps", progress.env_steps),
                )?;
            }
        }
        on_iteration(&record);
        records.push(record);
    }
    Ok(PpoOutcome {
        iterations: records,
        learner,
        progress,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A NaN anywhere in a rollout's inputs or rewards is refused, naming env and step.
    #[test]
    fn a_non_finite_rollout_is_refused() {
        let mut rollout = Rollout::default();
        rollout.clear(2);
        rollout.inputs = vec![0.0; 2 * 3 * 2];
        rollout.rewards = vec![0.0; 2 * 2];
        assert!(rollout.check_finite(7).is_ok());
        rollout.inputs[9] = f32::NAN; // step 1, env 1
        let err = rollout.check_finite(7).unwrap_err().to_string();
        assert!(
            err.contains("observation")
                && err.contains("iteration 7")
                && err.contains("env 1, step 1"),
            "{err}"
        );
        rollout.inputs[9] = 0.0;
        rollout.rewards[2] = f32::INFINITY; // step 1, env 0
        let err = rollout.check_finite(3).unwrap_err().to_string();
        assert!(
            err.contains("reward") && err.contains("env 0, step 1"),
            "{err}"
        );
    }

    /// The rollout's plain-Rust log-probability is the tensor one the update recomputes.
    #[test]
    fn the_rollouts_log_probability_is_the_updates() {
        let learner = PpoLearner::new(
            PpoConfig {
                hidden: 8,
                ..PpoConfig::default()
            },
            5,
        );
        let inputs = [0.1f32, -0.2, 0.3, 0.5, 0.9, 1.0, 0.0, -1.0, 0.25, 0.75];
        let acted = learner.acting_nets().act(&inputs, 2);
        let pre = [0.3f32, -1.2, 2.5, 0.0];
        let (lp, _) = log_prob_and_entropy(
            &learner.actor.valid(),
            learner.plain(&inputs, 2),
            learner.plain(&pre, 2),
        );
        let lp = to_vec(lp);
        for i in 0..2 {
            let plain = log_prob_of(
                &acted.mean[i * 2..i * 2 + 2],
                &acted.log_std[i * 2..i * 2 + 2],
                &pre[i * 2..i * 2 + 2],
            );
            assert!((plain - lp[i]).abs() < 1e-4, "{plain} against {}", lp[i]);
        }
    }
}
