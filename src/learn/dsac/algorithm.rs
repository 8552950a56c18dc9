//! Distributional Soft Actor-Critic (Ma et al. 2020), one update, in the paper's order:
//!
//! 1. **Target.** a' ~ pi(.|s') (or the target actor's pi', an option) with log pi(a'|s'); the target critics give Z1'(s', a') and
//!    Z2'(s', a'), N quantiles each; per quantile j,
//!    `y_j = r + gamma (1 - done) (min(Z1'_j, Z2'_j) - alpha log pi(a'|s'))`
//!    (the minimum is taken element-wise, quantile by quantile).
//! 2. **Critics.** For each critic k, the quantile Huber loss over all N x N pairs,
//!    `rho_tau_i(u) = |tau_i - 1{u < 0}| Huber_kappa(u)`, `u = y_j - z_i`, summed over the
//!    target quantiles j and averaged over the online quantiles i and the batch; one Adam step.
//!    The loss's gradient with respect to the critic's outputs is computed here in plain Rust
//!    ([`quantile_huber`]) and pushed through the network as `sum(z * dL/dz)`: the same
//!    gradient as autodiff through the N x N pairs, at a fraction of the cost.
//! 3. **Actor.** a ~ pi(.|s) reparameterised; `L_pi = mean(alpha log pi(a|s) - min_k Q_k(s, a))`
//!    with `Q_k` the mean of critic k's quantiles (with `risk_cvar` below 1, their CVaR at that
//!    level: the mean of the lowest share, the risk-averse form of Ma et al.'s DSAC); one Adam
//!    step on the actor only.
//! 4. **Temperature.** `L_alpha = -mean(log alpha (log pi(a|s) + H_target))`, H_target =
//!    -dim(A) by default; one Adam step on log alpha.
//! 5. **Targets.** Polyak averaging, `theta' <- tau theta + (1 - tau) theta'`, for the target
//!    critics (and the target actor when there is one).
//!
//! Quantile fractions ([`Fractions`]) are fixed, tau_i = (i + 0.5) / N, the midpoints of N
//! equal bins (the reference code's `fix`, and the default), or IQN-style: drawn afresh per
//! row for the target, the critics and the actor, with critics that take the fraction as
//! input, each target quantile weighted by its bin's width (the reference code's `iqn`).

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;

use super::critic::Critic;
use super::params::{ScalarAdam, seeded_parameters, soft_update};
use super::quantile::{
    Fractions, cvar_weights, quantile_fractions, quantile_huber_weighted, target_quantiles,
};
use crate::agents::dsac::DsacConfig;
use crate::agents::dsac::nets::{Actor, InferenceActor};

/// A minibatch of transitions, row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    pub obs: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// 1 where the episode terminated (a collision), 0 otherwise; a truncation is not a
    /// termination, so its next state is still bootstrapped.
    pub done: Vec<f32>,
    /// 1 where the guard overrode the network's command, 0 elsewhere; empty for none (see
    /// [`DsacConfig::guard_imitation`]).
    pub guard_acted: Vec<f32>,
    /// Two per row: the guard's command where it acted, 0 elsewhere; empty for none.
    pub guard_command: Vec<f32>,
}

impl Batch {
    pub fn len(&self) -> usize {
        self.reward.len()
    }
    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }
}

/// What one update measured.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStats {
    pub critic_loss: f32,
    pub actor_loss: f32,
    pub alpha: f32,
    pub alpha_loss: f32,
    /// Mean Q (mean over quantiles of critic 1) on the batch.
    pub q_mean: f32,
    /// Mean spread between critic 1's highest and lowest quantile.
    pub quantile_spread: f32,
    /// Mean -log pi of the actor's samples.
    pub entropy: f32,
    /// Wall time of the update's four phases (target; critics and actor, side by side; temperature; soft
    /// update), in ms.
    pub phase_ms: [f32; 4],
}

/// Where the learner's tensors live. `cpu` is burn's pure-Rust `flex` backend, always built;
/// `wgpu` (any Vulkan, Metal or DX12 GPU, or a software adapter) needs the cargo feature
/// `gpu`. (burn's CUDA backend is not offered: its build downloads an LLVM bundle, which fails
/// on machines without internet access.) Acting (workers, evaluation) stays in plain Rust on
/// the CPU either way. A run is bit-for-bit reproducible on one device kind, not across them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LearnerDevice {
    #[default]
    Cpu,
    Wgpu,
}

impl std::str::FromStr for LearnerDevice {
    type Err = crate::error::Error;
    fn from_str(s: &str) -> crate::error::Result<Self> {
        match s {
            "cpu" => Ok(LearnerDevice::Cpu),
            "wgpu" | "gpu" => Ok(LearnerDevice::Wgpu),
            other => Err(crate::error::Error::State(format!(
                "unknown learner device {other:?}: expected cpu or wgpu"
            ))),
        }
    }
}

impl LearnerDevice {
    pub fn name(self) -> &'static str {
        match self {
            LearnerDevice::Cpu => "cpu (burn flex)",
            LearnerDevice::Wgpu => "wgpu (burn cubecl-wgpu)",
        }
    }

    /// The burn device, or an error naming the cargo feature this build lacks, or saying
    /// that no such device answers.
    pub fn burn_device(self) -> crate::error::Result<Device> {
        match self {
            LearnerDevice::Cpu => Ok(Device::flex()),
            #[cfg(feature = "gpu")]
            LearnerDevice::Wgpu => {
                self.probe(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice))
            }
            #[cfg(not(feature = "gpu"))]
            LearnerDevice::Wgpu => Err(crate::error::Error::State(
                "this huauv was built without the `gpu` feature: rebuild with \
                 `cargo build --release --features gpu` for --device wgpu"
                    .into(),
            )),
        }
    }

    /// burn opens a device lazily and panics when there is none: one tiny op here makes a
    /// missing GPU an error, not a crash mid-training.
    #[allow(dead_code)] // only with the `gpu` feature
    fn probe(self, device: Device) -> crate::error::Result<Device> {
        let probe = device.clone();
        std::panic::catch_unwind(move || {
            let t = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 2.0], [2]), &probe);
            t.sum().into_scalar::<f32>()
        })
        .map_err(|_| {
            crate::error::Error::State(format!("no {} device answers on this machine", self.name()))
        })?;
        Ok(device)
    }
}

/// The learner: networks, target networks, optimisers and the temperature.
pub struct Learner {
    pub config: DsacConfig,
    pub device: Device,
    pub obs_dim: usize,
    pub action_dim: usize,
    pub actor: Actor,
    pub critic1: Critic,
    pub critic2: Critic,
    pub target1: Critic,
    pub target2: Critic,
    /// The target actor, when `config.target_actor` is set (plain device).
    pub target_actor: Option<Actor>,
    pub actor_optim: ModuleOptimizer,
    pub critic1_optim: ModuleOptimizer,
    pub critic2_optim: ModuleOptimizer,
    pub log_alpha: f32,
    pub alpha_optim: ScalarAdam,
    pub updates: u64,
    taus: Vec<f32>,
}

/// Adam as the paper uses it (epsilon as PyTorch's, not burn's default 1e-5).
pub fn adam() -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(1e-8).init()
}

impl Learner {
    /// Fresh networks, initialised from `config.seed`.
    pub fn new(config: DsacConfig, obs_dim: usize, action_dim: usize) -> Learner {
        Learner::new_on(config, obs_dim, action_dim, Device::flex())
    }

    /// Fresh networks on `device` (a plain device; see [`LearnerDevice`]).
    pub fn new_on(
        config: DsacConfig,
        obs_dim: usize,
        action_dim: usize,
        device: Device,
    ) -> Learner {
        let device = device.autodiff();
        let (h, n) = (config.hidden, config.quantiles);
        // Each network from a stream of the seed of its own (not burn's global generator).
        let actor = Actor::new(obs_dim, h, action_dim, &device);
        let actor = seeded_parameters(actor, config.seed, "init actor");
        let iqn = config.fractions == crate::agents::dsac::QuantileFractions::Iqn;
        let new_critic = |name| {
            let critic = match iqn {
                true => Critic::new_iqn(obs_dim, action_dim, h, &device),
                false => Critic::new(obs_dim, action_dim, h, n, &device),
            };
            seeded_parameters(critic, config.seed, name)
        };
        let critic1 = new_critic("init critic 1");
        let critic2 = new_critic("init critic 2");
        // The targets start as exact copies.
        // Targets never need gradients: they live on the plain (non-autodiff) device.
        let target1 = critic1.valid();
        let target2 = critic2.valid();
        let target_actor = config.target_actor.then(|| actor.valid());
        let log_alpha = config.initial_alpha.ln();
        let taus = quantile_fractions(n);
        Learner {
            config,
            device,
            obs_dim,
            action_dim,
            actor,
            critic1,
            critic2,
            target1,
            target2,
            target_actor,
            actor_optim: adam(),
            critic1_optim: adam(),
            critic2_optim: adam(),
            log_alpha,
            alpha_optim: ScalarAdam::default(),
            updates: 0,
            taus,
        }
    }

    pub fn alpha(&self) -> f32 {
        self.log_alpha.exp()
    }

    /// Starts the actor (and the target actor, if any) from `weights`, which must take this
    /// learner's input; the critics keep their fresh weights.
    pub fn start_actor_from(&mut self, weights: &InferenceActor) -> Result<(), String> {
        if weights.obs_dim() != self.obs_dim || weights.action_dim != self.action_dim {
            return Err(format!(
                "its actor takes {} inputs and gives {} actions, this run's takes {} and gives {}",
                weights.obs_dim(),
                weights.action_dim,
                self.obs_dim,
                self.action_dim
            ));
        }
        if weights.layers[1].d_out != self.config.hidden {
            return Err(format!(
                "its actor is {} wide, this run's networks {}",
                weights.layers[1].d_out, self.config.hidden
            ));
        }
        self.actor = Actor::from_inference(weights, &self.device);
        if self.target_actor.is_some() {
            self.target_actor = Some(self.actor.valid());
        }
        Ok(())
    }

    pub fn target_entropy(&self) -> f32 {
        self.config
            .target_entropy
            .unwrap_or(-(self.action_dim as f32))
    }

    fn tensor(&self, data: &[f32], rows: usize) -> Tensor<2> {
        let cols = data.len() / rows.max(1);
        Tensor::from_data(TensorData::new(data.to_vec(), [rows, cols]), &self.device)
    }

    /// A constant on the plain device (no autodiff graph is recorded for it).
    fn plain(&self, data: &[f32], rows: usize) -> Tensor<2> {
        let cols = data.len() / rows.max(1);
        let device = self.device.clone().without_autodiff();
        Tensor::from_data(TensorData::new(data.to_vec(), [rows, cols]), &device)
    }

    /// The fractions of this update for the target, the critics and the actor: fixed, or
    /// drawn from a stream keyed by the update's number (so a resumed run draws the same ones).
    fn update_fractions(&self, b: usize) -> [Fractions; 3] {
        let n = self.taus.len();
        if self.config.fractions == crate::agents::dsac::QuantileFractions::Iqn {
            let key = self.config.seed ^ crate::rng::mix64(self.updates);
            let mut rng = crate::rng::stream(key, "dsac/fractions");
            [(); 3].map(|_| Fractions::sampled(b, n, &mut rng))
        } else {
            let f = Fractions::fixed(n);
            [f.clone(), f.clone(), f]
        }
    }

    /// One update on `batch`, the paper's steps in its order (see the module docs); `eps_next`
    /// and `eps_pi` (`[batch, action_dim]`, standard normal) are the actor's noise for the
    /// target action and for the actor loss. This driver only moves data between the steps,
    /// runs the critics and the actor side by side, and times the phases.
    pub fn update(&mut self, batch: &Batch, eps_next: &[f32], eps_pi: &[f32]) -> UpdateStats {
        flush_subnormals_to_zero();
        let mut phases = PhaseClock::start();
        let (b, n) = (batch.len(), self.taus.len());
        let cfg = self.config.clone();
        let alpha = self.alpha();
        let iqn = cfg.fractions == crate::agents::dsac::QuantileFractions::Iqn;
        let [next_fr, fr, pi_fr] = self.update_fractions(b);
        let plain_device = self.device.clone().without_autodiff();
        let cosines = |f: &Fractions, d: &Device| iqn.then(|| f.cosines(b, n, d));

        // 1. The target quantiles y.
        let next_actor = match &self.target_actor {
            Some(target) => target.clone(),
            None => self.actor.valid(),
        };
        let y = target_step(TargetInputs {
            actor: &next_actor,
            critics: [&self.target1, &self.target2],
            next_obs: self.plain(&batch.next_obs, b),
            eps: self.plain(eps_next, b),
            cosines: cosines(&next_fr, &plain_device),
            reward: &batch.reward,
            done: &batch.done,
            alpha,
            gamma: cfg.gamma,
        });
        phases.lap(0);

        // 2. The critics and 3. the actor, side by side: the actor goes through the critics as
        // they were before this update's critic step (the reference code's order).
        let target_weights = iqn.then(|| next_fr.target_weights(n));
        let critic_inputs = CriticInputs {
            obs: self.tensor(&batch.obs, b),
            action: self.tensor(&batch.action, b),
            cosines: cosines(&fr, &self.device),
            y: &y,
            quantiles: n,
            tau_hat: &fr.tau_hat,
            target_weights: target_weights.as_deref(),
            kappa: cfg.kappa,
            device: &self.device,
        };
        let (critic1_plain, critic2_plain) = (self.critic1.valid(), self.critic2.valid());
        let actor_inputs = ActorInputs {
            obs: self.plain(&batch.obs, b),
            eps: self.tensor(eps_pi, b),
            critics: [&critic1_plain, &critic2_plain],
            // IQN critics: Q_k = sum_j width_j Z_k(tau_hat_j), through burn's autodiff.
            iqn: iqn.then(|| IqnActorInputs {
                cosines: pi_fr.cosines(b, n, &plain_device),
                width: Tensor::<2>::from_data(
                    TensorData::new(pi_fr.width.clone(), [b, n]),
                    &plain_device,
                ),
            }),
            risk: (cfg.risk_cvar < 1.0).then(|| {
                let w = cvar_weights(n, cfg.risk_cvar);
                Tensor::<2>::from_data(TensorData::new(w, [n, 1]), &plain_device)
            }),
            alpha,
            imitation: (cfg.guard_imitation > 0.0 && batch.guard_acted.contains(&1.0)).then_some((
                cfg.guard_imitation,
                batch.guard_acted.as_slice(),
                batch.guard_command.as_slice(),
            )),
            behaviour: (cfg.behaviour_imitation > 0.0)
                .then_some((cfg.behaviour_imitation, batch.action.as_slice())),
            device: &self.device,
        };
        let (c1, c2, actor) = (
            self.critic1.clone(),
            self.critic2.clone(),
            self.actor.clone(),
        );
        let (o1, o2, oa) = (
            &mut self.critic1_optim,
            &mut self.critic2_optim,
            &mut self.actor_optim,
        );
        let (critic_in, actor_in) = (&critic_inputs, &actor_inputs);
        // While the actor is held (`actor_frozen_updates`), only the critics learn.
        let actor_learns = self.updates >= cfg.actor_frozen_updates;
        let ((c1, loss1, z1), (c2, loss2, _), (actor, actor_loss, log_probs)) =
            std::thread::scope(|s| {
                let h1 = s.spawn(|| {
                    flush_subnormals_to_zero();
                    critic_step(c1, o1, cfg.lr_critic, critic_in)
                });
                let h2 = s.spawn(|| {
                    flush_subnormals_to_zero();
                    critic_step(c2, o2, cfg.lr_critic, critic_in)
                });
                let actor_step = if actor_learns {
                    actor_step(actor, oa, cfg.lr_actor, actor_in)
                } else {
                    held_actor(actor, actor_in)
                };
                (
                    h1.join().expect("critic thread"),
                    h2.join().expect("critic thread"),
                    actor_step,
                )
            });
        self.critic1 = c1;
        self.critic2 = c2;
        self.actor = actor;
        let (q_mean, quantile_spread) = quantile_summary(&z1, n, &fr.width);
        phases.lap(1);

        // 4. The temperature.
        let mean_log_prob = log_probs.iter().map(|v| *v as f64).sum::<f64>() / b as f64;
        let target_entropy = self.target_entropy() as f64;
        let alpha_loss = if !actor_learns {
            0.0
        } else {
            temperature_step(
                &mut self.log_alpha,
                &mut self.alpha_optim,
                cfg.lr_alpha,
                mean_log_prob,
                target_entropy,
            )
        };
        phases.lap(2);

        // 5. The target networks.
        self.target1 = soft_update(&self.critic1, self.target1.clone(), cfg.soft_update);
        self.target2 = soft_update(&self.critic2, self.target2.clone(), cfg.soft_update);
        if let Some(target) = self.target_actor.take() {
            self.target_actor = Some(soft_update(&self.actor, target, cfg.soft_update));
        }
        self.updates += 1;
        phases.lap(3);

        UpdateStats {
            critic_loss: 0.5 * (loss1 + loss2),
            actor_loss,
            alpha: self.alpha(),
            alpha_loss,
            q_mean,
            quantile_spread,
            entropy: -mean_log_prob as f32,
            phase_ms: phases.ms,
        }
    }
}

/// Wall time of an update's phases.
struct PhaseClock {
    last: std::time::Instant,
    ms: [f32; 4],
}

impl PhaseClock {
    fn start() -> Self {
        PhaseClock {
            last: std::time::Instant::now(),
            ms: [0.0; 4],
        }
    }
    fn lap(&mut self, phase: usize) {
        let now = std::time::Instant::now();
        self.ms[phase] = (now - self.last).as_secs_f32() * 1e3;
        self.last = now;
    }
}

/// What step 1 reads (all on the plain device: no gradients, no graph).
struct TargetInputs<'a> {
    /// The actor that draws a' (the online actor, or the target actor).
    actor: &'a Actor,
    critics: [&'a Critic; 2],
    next_obs: Tensor<2>,
    eps: Tensor<2>,
    cosines: Option<Tensor<2>>,
    reward: &'a [f32],
    done: &'a [f32],
    alpha: f32,
    gamma: f32,
}

/// Step 1: a' ~ pi(.|s'), the target critics' quantiles at (s', a') and
/// [`target_quantiles`]; the two target critics run on one thread each.
fn target_step(x: TargetInputs<'_>) -> Vec<f32> {
    let (next_action, next_log_prob) = x.actor.sample(x.next_obs.clone(), x.eps);
    let [t1, t2] = x.critics;
    let (o1, a1, cos1) = (x.next_obs.clone(), next_action.clone(), x.cosines.clone());
    let (next_z1, next_z2) = std::thread::scope(|s| {
        let h = s.spawn(move || {
            flush_subnormals_to_zero();
            to_vec(t1.forward_at(o1, a1, cos1))
        });
        let z2 = to_vec(t2.forward_at(x.next_obs, next_action, x.cosines));
        (h.join().expect("target critic thread"), z2)
    });
    target_quantiles(
        x.reward,
        x.done,
        &next_z1,
        &next_z2,
        &to_vec(next_log_prob),
        x.alpha,
        x.gamma,
    )
}

/// What step 2 reads, the same for both critics.
struct CriticInputs<'a> {
    obs: Tensor<2>,
    action: Tensor<2>,
    /// IQN critics: the cosine embeddings of the fractions.
    cosines: Option<Tensor<2>>,
    /// The target quantiles, `[batch, quantiles]`.
    y: &'a [f32],
    quantiles: usize,
    tau_hat: &'a [f32],
    /// IQN: each target quantile's weight.
    target_weights: Option<&'a [f32]>,
    kappa: f32,
    device: &'a Device,
}

/// Step 2, one critic: the quantile Huber loss against y, its gradient in the critic's
/// outputs by hand ([`quantile_huber_weighted`]) pushed through the network as
/// `sum(z * dL/dz)`, one Adam step. Returns the critic, the loss and its quantiles.
fn critic_step(
    critic: Critic,
    optim: &mut ModuleOptimizer,
    lr: f64,
    x: &CriticInputs<'_>,
) -> (Critic, f32, Vec<f32>) {
    let z = critic.forward_at(x.obs.clone(), x.action.clone(), x.cosines.clone());
    let z_values = to_vec(z.clone());
    let (loss, grad) = quantile_huber_weighted(
        &z_values,
        x.y,
        x.quantiles,
        x.tau_hat,
        x.target_weights,
        x.kappa,
    );
    let rows = x.y.len() / x.quantiles.max(1);
    let grad = Tensor::from_data(TensorData::new(grad, [rows, x.quantiles]), x.device);
    let grads = (z * grad).sum().backward();
    let g = GradientsParams::from_grads(grads, &critic);
    (optim.step(lr, critic, g), loss, z_values)
}

/// IQN critics' fractions for the actor loss.
struct IqnActorInputs {
    cosines: Tensor<2>,
    width: Tensor<2>,
}

impl IqnActorInputs {
    /// `Q(s, a) = sum_j width_j Z(s, a; tau_hat_j)` of an IQN critic [B, 1].
    fn q(&self, critic: &Critic, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        (critic.forward_at(obs, action, Some(self.cosines.clone())) * self.width.clone()).sum_dim(1)
    }
}

/// What step 3 reads.
struct ActorInputs<'a> {
    /// The states, on the plain device.
    obs: Tensor<2>,
    eps: Tensor<2>,
    /// The critics as they were before this update's critic step (plain device).
    critics: [&'a Critic; 2],
    iqn: Option<IqnActorInputs>,
    /// With `risk_cvar` below 1: the quantiles' CVaR weights [N, 1] (plain device); None: Q is
    /// the mean.
    risk: Option<Tensor<2>>,
    alpha: f32,
    /// The imitation term's weight, the guard's flags and its commands ([`imitation_loss`]).
    imitation: Option<(f32, &'a [f32], &'a [f32])>,
    /// The behaviour term's weight and the batch's stored actions ([`imitation_loss`]).
    behaviour: Option<(f32, &'a [f32])>,
    device: &'a Device,
}

/// Step 3 while the actor is held: no step, only the samples' log-probabilities (for the
/// entropy figure) and L_pi as it stands.
fn held_actor(actor: Actor, x: &ActorInputs<'_>) -> (Actor, f32, Vec<f32>) {
    let plain = actor.valid();
    let (pi_action, log_prob) = plain.sample(x.obs.clone(), x.eps.clone().without_autodiff());
    let [critic1, critic2] = x.critics;
    let q = |c: &Critic| match (&x.iqn, &x.risk) {
        (Some(iqn), _) => iqn.q(c, x.obs.clone(), pi_action.clone()),
        (None, Some(w)) => c
            .forward(x.obs.clone(), pi_action.clone())
            .matmul(w.clone()),
        (None, None) => c.forward(x.obs.clone(), pi_action.clone()).mean_dim(1),
    };
    let q_min = q(critic1).min_pair(q(critic2));
    let actor_loss = (log_prob.clone().mul_scalar(x.alpha) - q_min)
        .mean()
        .into_scalar::<f32>();
    (actor, actor_loss, to_vec(log_prob))
}

/// Step 3: `L_pi = mean(alpha log pi(a|s) - min_k Q_k(s, a))`, a ~ pi(.|s) reparameterised, one
/// Adam step on the actor. With fixed fractions dQ/da comes by hand and the loss is the
/// surrogate `alpha log pi - sum(a * dQ_min/da)`, whose gradient in the actor's weights is
/// that of L_pi. Returns the actor, L_pi and the samples' log-probabilities.
fn actor_step(
    actor: Actor,
    optim: &mut ModuleOptimizer,
    lr: f64,
    x: &ActorInputs<'_>,
) -> (Actor, f32, Vec<f32>) {
    let (pi_action, log_prob) = actor.sample(x.obs.clone(), x.eps.clone());
    let [critic1, critic2] = x.critics;
    if let Some(iqn) = &x.iqn {
        let q = |c: &Critic| iqn.q(c, x.obs.clone(), pi_action.clone());
        let q_min = q(critic1).min_pair(q(critic2));
        let loss = (log_prob.clone().mul_scalar(x.alpha) - q_min).mean();
        let actor_loss = loss.clone().into_scalar::<f32>();
        let log_probs = to_vec(log_prob);
        let loss = match imitation_loss(&pi_action, x) {
            Some(imitation) => loss + imitation,
            None => loss,
        };
        let g = GradientsParams::from_grads(loss.backward(), &actor);
        return (optim.step(lr, actor, g), actor_loss, log_probs);
    }
    let b = x.obs.dims()[0];
    let action_values = pi_action.clone().without_autodiff();
    let risk = x.risk.as_ref();
    let (q1, g1) = critic1.q_and_action_gradient(x.obs.clone(), action_values.clone(), risk);
    let (q2, g2) = critic2.q_and_action_gradient(x.obs.clone(), action_values, risk);
    let (q1, q2, g1, g2) = (to_vec(q1), to_vec(q2), to_vec(g1), to_vec(g2));
    let log_probs = to_vec(log_prob.clone());
    let a_dim = g1.len() / b;
    let mut dq_min = Vec::with_capacity(b * a_dim);
    let mut actor_loss = 0.0f64;
    for r in 0..b {
        let (q, g) = if q1[r] <= q2[r] {
            (q1[r], &g1)
        } else {
            (q2[r], &g2)
        };
        dq_min.extend_from_slice(&g[r * a_dim..(r + 1) * a_dim]);
        actor_loss += (x.alpha * log_probs[r] - q) as f64;
    }
    let dq_min = Tensor::from_data(TensorData::new(dq_min, [b, a_dim]), x.device);
    let imitation = imitation_loss(&pi_action, x);
    let surrogate = (log_prob.mul_scalar(x.alpha) - (pi_action * dq_min).sum_dim(1)).mean();
    let surrogate = match imitation {
        Some(imitation) => surrogate + imitation,
        None => surrogate,
    };
    let g = GradientsParams::from_grads(surrogate.backward(), &actor);
    (
        optim.step(lr, actor, g),
        (actor_loss / b as f64) as f32,
        log_probs,
    )
}

/// Step 3's extra terms, with a ~ pi(.|s); None when neither is on.
/// - Training through the guard: `beta * mean_rows(m * |a - a_guard|^2)`, m = 1 on the rows
///   where the guard overrode the network's command (a_guard its command), 0 elsewhere, so
///   that the network learns to do near obstacles what the guard did and needs it less (none
///   with no such row in the batch).
/// - `behaviour_imitation`: `lambda * mean_rows(|a - a_buffer|^2)`, the pull towards the
///   actions the buffer holds (TD3+BC's, Fujimoto and Gu 2021), so that a run started from a
///   taught actor moves from it only as far as its critic's evidence pulls.
fn imitation_loss(pi_action: &Tensor<2>, x: &ActorInputs<'_>) -> Option<Tensor<1>> {
    let [b, a_dim] = pi_action.dims();
    let squared_distance = |commands: &[f32]| {
        let target = Tensor::from_data(TensorData::new(commands.to_vec(), [b, a_dim]), x.device);
        let diff = pi_action.clone() - target;
        (diff.clone() * diff).sum_dim(1)
    };
    let guard = x.imitation.map(|(beta, acted, commands)| {
        let mask = Tensor::from_data(TensorData::new(acted.to_vec(), [b, 1]), x.device);
        (squared_distance(commands) * mask).mean().mul_scalar(beta)
    });
    let behaviour = x
        .behaviour
        .map(|(lambda, actions)| squared_distance(actions).mean().mul_scalar(lambda));
    match (guard, behaviour) {
        (Some(g), Some(h)) => Some(g + h),
        (g, h) => g.or(h),
    }
}

/// Step 4: `L_alpha = -log alpha (mean log pi + H_target)`, whose gradient in log alpha is
/// `-(mean log pi + H_target)`; one Adam step on `log_alpha`. Returns L_alpha.
fn temperature_step(
    log_alpha: &mut f32,
    optim: &mut ScalarAdam,
    lr: f64,
    mean_log_prob: f64,
    target_entropy: f64,
) -> f32 {
    let grad = -(mean_log_prob + target_entropy);
    let loss = (-(*log_alpha as f64) * (mean_log_prob + target_entropy)) as f32;
    *log_alpha -= optim.step(grad, lr) as f32;
    loss
}

/// The batch's mean Q (critic 1's quantiles weighted by their bins) and mean spread between
/// its highest and lowest quantile.
fn quantile_summary(z: &[f32], n: usize, width: &[f32]) -> (f32, f32) {
    let rows = z.len() / n.max(1);
    let (mut q_mean, mut spread) = (0.0f32, 0.0f32);
    for (r, row) in z.chunks(n).enumerate() {
        let width = if width.len() == n {
            width
        } else {
            &width[r * n..(r + 1) * n]
        };
        q_mean += row.iter().zip(width).map(|(z, w)| z * w).sum::<f32>();
        spread += row[n - 1] - row[0];
    }
    (q_mean / rows as f32, spread / rows as f32)
}

/// Sets this thread's SSE unit to flush subnormal floats to zero (FTZ and DAZ, as GPUs and
/// most deep-learning stacks do). Why: after ~70k updates Adam's second moments of dead ReLU
/// units decay into the subnormal range, where every arithmetic op costs ~100 cycles; that made
/// a long run's updates twice as slow. Every learner thread calls it, so runs stay
/// reproducible.
pub fn flush_subnormals_to_zero() {
    #[cfg(target_arch = "x86_64")]
    {
        let mut csr: u32 = 0;
        // SAFETY: stmxcsr/ldmxcsr read and write this thread's SSE control register only;
        // bits 15 (FTZ) and 6 (DAZ) change how subnormals are treated, nothing else.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack));
            csr |= (1 << 15) | (1 << 6);
            std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, readonly));
        }
    }
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}
