//! PPO (Schulman et al. 2017) on the native vector env, as CleanRL's `ppo_continuous_action.py`
//! has it: rollouts of `envs x rollout_steps` transitions, GAE, the clipped surrogate, a value
//! loss, advantage normalisation per minibatch and rewards scaled by the running spread of the
//! discounted return. What is this module's own: the policy is DSAC's tanh-squashed Gaussian
//! actor (so a trained PPO run is a `ppo:FOLDER` policy that every command loads),
//! and a truncated episode bootstraps from the critic's value of its last observation.
//!
//! The loop is in two parts that share nothing but weights and rollouts: the collector
//! ([`collector`]: a block of envs, acting on the whole block in one network call with actor and
//! critic on burn's plain device, stepping the vector env in one call) and the learner's side
//! ([`run`]: reward scale, GAE, the update, the log and the checkpoints). `huauv train --algo
//! ppo` runs one collector of all the envs beside the learner in one process; the Python
//! package's Ray trainer runs several in Ray actors. Each phase is timed, so `huauv bench
//! train --algo ppo` can say where the time goes.

pub mod checkpoint;
pub mod collector;
pub mod config;
pub mod gae;
pub mod loss;
pub mod run;

pub use checkpoint::PpoProgress;
pub use collector::{ActingWeights, CollectedRollout, CollectorSpec, PpoCollector};
pub use config::PpoConfig;
pub use gae::advantages;
pub use loss::{LossTerms, ppo_loss};
pub use run::{
    ITERATIONS_FILE, IterationRecord, PpoOptions, PpoOutcome, PpoRun, PpoSettings, SNAPSHOTS_DIR,
    train,
};

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::seq::SliceRandom;
use serde::Serialize;

use crate::agents::dsac::nets::{Actor, log_tanh_derivative};
use crate::agents::dsac::{DsacConfig, NetworkInput};
use crate::error::{Error, Result};
use crate::learn::dsac::params::seeded_parameters;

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
#[derive(Debug, Default, PartialEq)]
pub struct Rollout {
    pub envs: usize,
    pub inputs: Vec<f32>,
    pub pre_tanh: Vec<f32>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
    pub rewards: Vec<f32>,
    pub ended: Vec<bool>,
    /// The row's vehicle was not stepped (a team's vehicle whose episode ended while its
    /// team's went on, [`crate::vector::VectorEnv`]): its sample is left out of the update.
    pub inactive: Vec<bool>,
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
        self.inactive.clear();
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

    /// The rollouts `parts`, each of its own envs over the same steps, side by side as one
    /// (their envs in the order given), time-major as every rollout is.
    fn side_by_side(parts: &[&Rollout]) -> Result<Rollout> {
        let steps = parts.first().map_or(0, |p| p.len() / p.envs.max(1));
        if let Some(p) = parts.iter().find(|p| p.len() != steps * p.envs) {
            return Err(Error::State(format!(
                "ppo: rollouts of {} and {} steps cannot make one batch",
                steps,
                p.len() / p.envs.max(1)
            )));
        }
        let mut out = Rollout::default();
        out.clear(parts.iter().map(|p| p.envs).sum());
        for t in 0..steps {
            for p in parts {
                let rows = t * p.envs..(t + 1) * p.envs;
                let d = p.inputs.len() / p.len().max(1);
                let a = p.pre_tanh.len() / p.len().max(1);
                out.inputs
                    .extend_from_slice(&p.inputs[rows.start * d..rows.end * d]);
                out.pre_tanh
                    .extend_from_slice(&p.pre_tanh[a * rows.start..a * rows.end]);
                out.log_probs.extend_from_slice(&p.log_probs[rows.clone()]);
                out.values.extend_from_slice(&p.values[rows.clone()]);
                out.rewards.extend_from_slice(&p.rewards[rows.clone()]);
                out.ended.extend_from_slice(&p.ended[rows.clone()]);
                out.inactive.extend_from_slice(&p.inactive[rows.clone()]);
                out.end_values.extend_from_slice(&p.end_values[rows]);
            }
        }
        for p in parts {
            out.last_values.extend_from_slice(&p.last_values);
        }
        Ok(out)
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
    /// The cost critic's loss (0 without `collision_limit`).
    pub cost_value_loss: f32,
}

/// What PPO-Lagrangian's update takes beside the rollout: the collision cost of each step
/// (time-major, 1 on the step that collided) and the multiplier lambda.
#[derive(Clone, Copy, Debug)]
pub struct CollisionCost<'a> {
    pub costs: &'a [f32],
    pub multiplier: f32,
}

/// The actor, the critic and their optimisers.
pub struct PpoLearner {
    pub config: PpoConfig,
    pub obs_dim: usize,
    /// Values per action: 2, or 3 in the 3-D task (its climb).
    pub action_dim: usize,
    device: Device,
    pub actor: Actor,
    pub critic: ValueNet,
    actor_optim: ModuleOptimizer,
    critic_optim: ModuleOptimizer,
    /// PPO-Lagrangian's critic of the collision cost, with `collision_limit`.
    pub cost_critic: Option<ValueNet>,
    cost_critic_optim: Option<ModuleOptimizer>,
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
    /// Fresh networks from `config.seed`, for actions of `action_dim` values.
    pub fn new(config: PpoConfig, obs_dim: usize, action_dim: usize) -> PpoLearner {
        let device = Device::flex().autodiff();
        let actor = seeded_parameters(
            Actor::new(obs_dim, config.hidden, action_dim, &device),
            config.seed,
            "ppo/init actor",
        );
        let critic = seeded_parameters(
            ValueNet::new(obs_dim, config.hidden, &device),
            config.seed,
            "ppo/init critic",
        );
        // Its own stream: a run without the constraint draws what it drew before.
        let cost_critic = config.collision_limit.map(|_| {
            seeded_parameters(
                ValueNet::new(obs_dim, config.hidden, &device),
                config.seed,
                "ppo/init cost critic",
            )
        });
        PpoLearner {
            actor_optim: adam(config.max_grad_norm),
            critic_optim: adam(config.max_grad_norm),
            cost_critic_optim: cost_critic.as_ref().map(|_| adam(config.max_grad_norm)),
            cost_critic,
            config,
            obs_dim,
            action_dim,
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
        cost: Option<CollisionCost>,
    ) -> UpdateRecord {
        let cfg = self.config.clone();
        let n = rollout.len();
        let cost = match (cost, &self.cost_critic) {
            (Some(cost), Some(critic)) => Some((
                cost.multiplier,
                self.cost_targets(critic, rollout, cost.costs),
            )),
            _ => None,
        };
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
        let (d, ad) = (self.obs_dim, self.action_dim);
        // The inactive rows' samples are no steps of a vehicle (their advantages are never
        // read: an active sample's episode ended before them).
        let mut order: Vec<usize> = (0..n).filter(|&k| !rollout.inactive[k]).collect();
        let n = order.len();
        let size = n / cfg.minibatches;
        let mut sum = UpdateRecord::default();
        let mut count = 0.0f32;
        for _ in 0..cfg.epochs {
            order.shuffle(rng);
            for mb in order.chunks_exact(size.max(1)).take(cfg.minibatches) {
                let b = mb.len();
                let mut obs = Vec::with_capacity(b * d);
                let mut pre = Vec::with_capacity(b * ad);
                let (mut old, mut a, mut ret) = (Vec::new(), Vec::new(), Vec::new());
                let (mut a_cost, mut ret_cost) = (Vec::new(), Vec::new());
                for &k in mb {
                    obs.extend_from_slice(&rollout.inputs[k * d..(k + 1) * d]);
                    pre.extend_from_slice(&rollout.pre_tanh[k * ad..(k + 1) * ad]);
                    old.push(rollout.log_probs[k]);
                    a.push(adv[k]);
                    ret.push(returns[k]);
                    if let Some((_, (adv_cost, returns_cost))) = &cost {
                        a_cost.push(adv_cost[k]);
                        ret_cost.push(returns_cost[k]);
                    }
                }
                if cfg.normalize_advantages {
                    normalize(&mut a);
                    normalize(&mut a_cost);
                }
                if let Some((multiplier, _)) = &cost {
                    // The Lagrangian's advantage, scaled so its size does not grow with lambda.
                    let l = *multiplier;
                    for (a, c) in a.iter_mut().zip(&a_cost) {
                        *a = (*a - l * c) / (1.0 + l);
                    }
                }
                let mirrored = match mirror {
                    Some((input, targets)) if cfg.mirror_coef > 0.0 => {
                        let mut m = obs.clone();
                        for row in m.chunks_exact_mut(d) {
                            crate::agents::frame_stack::FrameStack::each_frame(
                                row,
                                cfg.observation_frames,
                                |frame| input.mirror(frame, targets),
                            );
                        }
                        Some(self.tensor(m, b))
                    }
                    _ => None,
                };
                let obs = self.tensor(obs, b);
                let (mean, log_std) = self.actor.forward(obs.clone());
                let symmetry = mirrored.map(|m| {
                    // The mirror image's action, mirrored back: the same forward speed (and
                    // climb), the yaw rate's sign flipped; the same spread.
                    let (m_mean, m_log_std) = self.actor.forward(m);
                    let mut signs = vec![1.0f32; ad];
                    signs[1] = -1.0;
                    let flip =
                        Tensor::<2>::from_data(TensorData::new(signs, [1, ad]), &self.device);
                    (mean.clone() - m_mean * flip).square().mean()
                        + (log_std.clone() - m_log_std).square().mean()
                });
                let (new_log_prob, entropy) =
                    log_prob_and_entropy_of(mean, log_std, self.tensor(pre, b));
                let new_value = self.critic.forward(obs.clone());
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
                if let (Some(critic), true) = (&self.cost_critic, cost.is_some()) {
                    let v = critic.forward(obs);
                    let cost_loss = (v - self.tensor(ret_cost, b))
                        .square()
                        .mean()
                        .mul_scalar(0.5);
                    sum.cost_value_loss += cost_loss.clone().into_scalar::<f32>();
                    terms.loss = terms.loss + cost_loss.mul_scalar(cfg.value_coef);
                }
                let mut grads = terms.loss.backward();
                let actor_grads = GradientsParams::from_module(&mut grads, &self.actor);
                let critic_grads = GradientsParams::from_module(&mut grads, &self.critic);
                let actor = std::mem::replace(&mut self.actor, Actor::new(1, 1, ad, &self.device));
                self.actor = self.actor_optim.step(lr, actor, actor_grads);
                let critic = std::mem::replace(&mut self.critic, ValueNet::new(1, 1, &self.device));
                self.critic = self.critic_optim.step(lr, critic, critic_grads);
                if cost.is_some()
                    && let (Some(critic), Some(optim)) =
                        (self.cost_critic.take(), self.cost_critic_optim.as_mut())
                {
                    let grads = GradientsParams::from_module(&mut grads, &critic);
                    self.cost_critic = Some(optim.step(lr, critic, grads));
                }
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
            cost_value_loss: sum.cost_value_loss / c,
        }
    }

    /// The cost critic's advantages and returns over `rollout` by GAE, from `costs` (1 on a
    /// collision). Its values are taken here, on the rollout's inputs, rather than while
    /// acting: an episode cut off by the horizon bootstraps from its last step's input, not
    /// the observation after it, and the rollout's end likewise (one step's difference, where
    /// the cost-to-go changes slowly). A collision is the task's only terminal state, so an
    /// episode that ended with cost 0 was cut off.
    fn cost_targets(
        &self,
        critic: &ValueNet,
        rollout: &Rollout,
        costs: &[f32],
    ) -> (Vec<f32>, Vec<f32>) {
        let n = rollout.len();
        let envs = rollout.envs;
        let values = to_vec(critic.valid().forward(Tensor::from_data(
            TensorData::new(rollout.inputs.clone(), [n, self.obs_dim]),
            &self.device.clone().without_autodiff(),
        )));
        let end_values: Vec<f32> = (0..n)
            .map(|k| {
                if rollout.ended[k] && costs[k] == 0.0 {
                    values[k]
                } else {
                    0.0
                }
            })
            .collect();
        let last_values = values[n - envs..].to_vec();
        let adv = advantages(
            costs,
            &values,
            &rollout.ended,
            &end_values,
            &last_values,
            self.config.gamma,
            self.config.gae_lambda,
        );
        let returns = adv.iter().zip(&values).map(|(a, v)| a + v).collect();
        (adv, returns)
    }
}

/// Mean 0 and standard deviation 1, in place (left as it is below two values).
fn normalize(values: &mut [f32]) {
    let b = values.len();
    if b < 2 {
        return;
    }
    let mean = values.iter().sum::<f32>() / b as f32;
    let var = values.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / (b - 1) as f32;
    let std = var.sqrt() + 1e-8;
    values.iter_mut().for_each(|x| *x = (*x - mean) / std);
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

    /// The rewards of a rollout of envs `first_env..` (time-major, `ended` beside them)
    /// scaled in place, step by step, each step's envs in order; the inactive rows' (reward
    /// 0) leave the running spread alone.
    fn scale_rewards(&mut self, rollout: &mut Rollout, first_env: usize, clip: f32) {
        let envs = rollout.envs.max(1);
        for (k, (reward, &ended)) in rollout.rewards.iter_mut().zip(&rollout.ended).enumerate() {
            if !rollout.inactive[k] {
                *reward = self.scale(first_env + k % envs, *reward, ended, clip);
            }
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

/// The DSAC settings that describe a PPO actor to the policy reader: its width, and the
/// default input mapping it was trained on, bare.
fn policy_settings(config: &PpoConfig) -> DsacConfig {
    DsacConfig {
        hidden: config.hidden,
        target_velocity: config.target_velocity,
        sector_scale: config.sector_scale,
        observation_frames: config.observation_frames,
        range_memory_s: config.range_memory_s,
        approach_reward_per_m: Some(config.approach_reward_per_m),
        guarded: false,
        seed: config.seed,
        ..DsacConfig::default()
    }
}

/// The key of a run's random streams (action noise, minibatches, the envs' first episodes):
/// its seed and the iteration it starts at, so that a resumed run is reproducible from its
/// checkpoint.
fn stream_key(seed: u64, start_iteration: u64) -> u64 {
    seed ^ crate::rng::mix64(start_iteration ^ 0x9970)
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
            2,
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

    /// A team's vehicle out of its episode leaves inactive samples behind its episode's end:
    /// whatever they hold, the update is the same; an active sample's reward changes it.
    #[test]
    fn the_update_leaves_inactive_samples_out() {
        let config = PpoConfig {
            hidden: 8,
            envs: 2,
            rollout_steps: 4,
            minibatches: 2,
            epochs: 2,
            ..PpoConfig::default()
        };
        let (d, a) = (3, 2);
        let mut rollout = Rollout::default();
        rollout.clear(2);
        for t in 0..4 {
            for i in 0..2 {
                let x = (t * 2 + i) as f32 / 8.0;
                rollout.inputs.extend_from_slice(&[x, 1.0 - x, 0.5 * x]);
                rollout.pre_tanh.extend_from_slice(&[0.3 - x, x]);
                rollout.log_probs.push(-1.0 - x);
                rollout.values.push(0.1 * x);
                rollout.rewards.push(1.0 - 2.0 * x);
                // Env 1 collides at step 1; its rows are inactive after.
                rollout.ended.push(i == 1 && t == 1);
                rollout.inactive.push(i == 1 && t >= 2);
                rollout.end_values.push(0.0);
            }
        }
        rollout.last_values = vec![0.2, 0.0];
        let after = |rollout: &Rollout| {
            let mut learner = PpoLearner::new(config.clone(), d, a);
            let mut rng = crate::rng::stream(1, "test");
            learner.update(rollout, 1e-2, &mut rng, None, None);
            let probe = [0.2f32, -0.4, 0.9];
            let acted = learner.acting_nets().act(&probe, 1);
            (acted.mean, acted.log_std, acted.values)
        };
        let base = after(&rollout);
        let mut garbage = Rollout {
            envs: rollout.envs,
            inputs: rollout.inputs.clone(),
            pre_tanh: rollout.pre_tanh.clone(),
            log_probs: rollout.log_probs.clone(),
            values: rollout.values.clone(),
            rewards: rollout.rewards.clone(),
            ended: rollout.ended.clone(),
            inactive: rollout.inactive.clone(),
            end_values: rollout.end_values.clone(),
            last_values: vec![0.2, 7.0],
        };
        for k in [5, 7] {
            garbage.inputs[k * d..(k + 1) * d].fill(9.0);
            garbage.pre_tanh[k * a..(k + 1) * a].fill(-3.0);
            garbage.log_probs[k] = 4.0;
            garbage.values[k] = -5.0;
            garbage.rewards[k] = 100.0;
        }
        assert_eq!(after(&garbage), base);
        garbage.rewards[2] += 1.0;
        assert_ne!(
            after(&garbage),
            base,
            "an active sample's reward moves the update"
        );
    }
}
