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
//!    with `Q_k` the mean of critic k's quantiles; one Adam step on the actor only.
//! 4. **Temperature.** `L_alpha = -mean(log alpha (log pi(a|s) + H_target))`, H_target =
//!    -dim(A) by default; one Adam step on log alpha.
//! 5. **Targets.** Polyak averaging, `theta' <- tau theta + (1 - tau) theta'`, for the target
//!    critics (and the target actor when there is one).
//!
//! Quantile fractions are fixed: tau_i = (i + 0.5) / N, the midpoints of N equal bins (the
//! reference code's `fix`).

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;

use super::DsacConfig;
use super::nets::{Actor, Critic};

/// The fixed quantile fractions tau_i = (i + 0.5) / N.
pub fn quantile_fractions(n: usize) -> Vec<f32> {
    (0..n).map(|i| (i as f32 + 0.5) / n as f32).collect()
}

/// The quantile Huber loss of online quantiles `z` against targets `y` (both `[batch, n]`
/// row-major) at fractions `taus`, and its gradient with respect to `z`:
/// `L = 1/(B N) sum_b sum_i sum_j |tau_i - 1{u < 0}| H_kappa(u)`, `u = y_bj - z_bi`,
/// `H_kappa(u) = u^2 / 2` for `|u| <= kappa`, else `kappa (|u| - kappa / 2)`.
pub fn quantile_huber(z: &[f32], y: &[f32], taus: &[f32], kappa: f32) -> (f32, Vec<f32>) {
    let n = taus.len();
    let batch = z.len() / n;
    assert_eq!(z.len(), y.len(), "z and y have the same shape");
    let mut grad = vec![0.0f32; z.len()];
    #[cfg(target_arch = "x86_64")]
    let loss = if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        unsafe { quantile_huber_avx2(z, y, taus, kappa, &mut grad) }
    } else {
        quantile_huber_rows(z, y, taus, kappa, &mut grad)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let loss = quantile_huber_rows(z, y, taus, kappa, &mut grad);
    let scale = 1.0 / (batch * n) as f32;
    for g in &mut grad {
        *g *= scale;
    }
    ((loss * scale as f64) as f32, grad)
}

/// [`quantile_huber_rows`] compiled for AVX2 (8 lanes instead of SSE's 4); the same
/// operations in the same order, so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn quantile_huber_avx2(z: &[f32], y: &[f32], taus: &[f32], kappa: f32, grad: &mut [f32]) -> f64 {
    quantile_huber_rows(z, y, taus, kappa, grad)
}

/// The unscaled loss (summed over rows, i and j) and gradient of every row.
#[inline(always)]
fn quantile_huber_rows(z: &[f32], y: &[f32], taus: &[f32], kappa: f32, grad: &mut [f32]) -> f64 {
    let n = taus.len();
    let mut row_loss = vec![0.0f32; n];
    let mut loss = 0.0f64;
    for ((zr, yr), g_row) in z.chunks(n).zip(y.chunks(n)).zip(grad.chunks_mut(n)) {
        row_loss.fill(0.0);
        g_row.fill(0.0);
        // Target quantile j outside, online quantile i inside: the inner loop is element-wise
        // over i with plain selects (not f32::min or clamp, whose NaN rules cost
        // instructions), so it vectorises, and every i still sums over j in order, as a plain
        // double loop would.
        for &yj in yr {
            for (((l, g), &zi), &tau) in row_loss.iter_mut().zip(g_row.iter_mut()).zip(zr).zip(taus)
            {
                let u = yj - zi;
                let w = if u < 0.0 { 1.0 - tau } else { tau };
                let a = u.abs();
                // Huber: c (a - c/2) with c = min(a, kappa) is u^2/2 inside and
                // kappa (a - kappa/2) outside, exactly so in f32 (a - a/2 is exact).
                let c = if a < kappa { a } else { kappa };
                *l += w * (c * (a - 0.5 * c));
                // dH/du = clamp(u, -kappa, kappa), du/dz = -1.
                let du = if u > kappa {
                    kappa
                } else if u < -kappa {
                    -kappa
                } else {
                    u
                };
                *g -= w * du;
            }
        }
        loss += row_loss.iter().map(|l| *l as f64).sum::<f64>();
    }
    loss
}

/// Step 1: `y_j = r + gamma (1 - done) (min(z1_j, z2_j) - alpha log_prob)`, all `[batch, n]`
/// row-major except `reward`, `done`, `next_log_prob` (one per row).
pub fn target_quantiles(
    reward: &[f32],
    done: &[f32],
    next_z1: &[f32],
    next_z2: &[f32],
    next_log_prob: &[f32],
    alpha: f32,
    gamma: f32,
) -> Vec<f32> {
    let batch = reward.len();
    let n = next_z1.len() / batch;
    let mut y = vec![0.0; batch * n];
    for b in 0..batch {
        let keep = gamma * (1.0 - done[b]);
        for j in 0..n {
            let k = b * n + j;
            let soft = next_z1[k].min(next_z2[k]) - alpha * next_log_prob[b];
            y[k] = reward[b] + keep * soft;
        }
    }
    y
}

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

/// Adam on one scalar (log alpha), the same update rule as burn's for tensors.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ScalarAdam {
    pub m: f64,
    pub v: f64,
    pub t: u64,
}

impl ScalarAdam {
    const BETA1: f64 = 0.9;
    const BETA2: f64 = 0.999;
    const EPS: f64 = 1e-8;

    /// The step for gradient `g` at learning rate `lr` (to subtract).
    pub fn step(&mut self, g: f64, lr: f64) -> f64 {
        self.t += 1;
        self.m = Self::BETA1 * self.m + (1.0 - Self::BETA1) * g;
        self.v = Self::BETA2 * self.v + (1.0 - Self::BETA2) * g * g;
        let m_hat = self.m / (1.0 - Self::BETA1.powi(self.t as i32));
        let v_hat = self.v / (1.0 - Self::BETA2.powi(self.t as i32));
        lr * m_hat / (v_hat.sqrt() + Self::EPS)
    }
}

/// Collects a module's float parameters, flattened, in visiting order.
#[derive(Default)]
struct Collect(Vec<Tensor<1>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
        let t = p.val().without_autodiff();
        let n = t.shape().num_elements();
        self.0.push(t.reshape([n]));
    }
}

struct Polyak {
    online: Vec<Tensor<1>>,
    next: usize,
    tau: f32,
}

impl ModuleMapper for Polyak {
    fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let online = self.online[self.next].clone();
        self.next += 1;
        let tau = self.tau;
        p.map(|t| {
            let online: Tensor<D> = online.reshape(t.dims());
            t.mul_scalar(1.0 - tau) + online.mul_scalar(tau)
        })
    }
}

/// Step 5: `target <- tau online + (1 - tau) target`, parameter by parameter.
pub fn soft_update<M: Module>(online: &M, target: M, tau: f32) -> M {
    let mut c = Collect::default();
    online.visit(&mut c);
    let mut polyak = Polyak {
        online: c.0,
        next: 0,
        tau,
    };
    target.map(&mut polyak)
}

/// Every float parameter of `module`, flattened in visiting order (for tests and checks).
pub fn flat_parameters<M: Module>(module: &M) -> Vec<f32> {
    let mut c = Collect::default();
    module.visit(&mut c);
    c.0.into_iter()
        .flat_map(|t| t.into_data().try_to_vec::<f32>().unwrap_or_default())
        .collect()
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
        let device = Device::flex().autodiff();
        device.seed(config.seed);
        let (h, n) = (config.hidden, config.quantiles);
        let actor = Actor::new(obs_dim, h, action_dim, &device);
        let critic1 = Critic::new(obs_dim, action_dim, h, n, &device);
        let critic2 = Critic::new(obs_dim, action_dim, h, n, &device);
        // Parameters are initialised lazily: touch them now, in a fixed order, so that the seed
        // decides them; the targets start as exact copies.
        let _ = flat_parameters(&actor);
        let _ = flat_parameters(&critic1);
        let _ = flat_parameters(&critic2);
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

    /// One update on `batch`; `eps_next` and `eps_pi` (`[batch, action_dim]`, standard normal)
    /// are the actor's noise for the target action and for the actor loss.
    pub fn update(&mut self, batch: &Batch, eps_next: &[f32], eps_pi: &[f32]) -> UpdateStats {
        let b = batch.len();
        let cfg = &self.config;
        let (gamma, kappa, tau_soft) = (cfg.gamma, cfg.kappa, cfg.soft_update);
        let (lr_actor, lr_critic, lr_alpha) = (cfg.lr_actor, cfg.lr_critic, cfg.lr_alpha);
        let alpha = self.alpha();
        let mut clock = std::time::Instant::now();
        let mut phase_ms = [0.0f32; 4];
        let mut lap = |i: usize, clock: &mut std::time::Instant| {
            let now = std::time::Instant::now();
            phase_ms[i] = (now - *clock).as_secs_f32() * 1e3;
            *clock = now;
        };
        let obs = self.tensor(&batch.obs, b);
        let action = self.tensor(&batch.action, b);
        let next_obs = self.plain(&batch.next_obs, b);

        // 1. The target quantiles, all on the plain device: no gradients, no graph.
        let next_actor = match &self.target_actor {
            Some(target) => target.clone(),
            None => self.actor.valid(),
        };
        let (next_action, next_log_prob) =
            next_actor.sample(next_obs.clone(), self.plain(eps_next, b));
        // The two target critics are independent: one thread each.
        let (next_z1, next_z2) = {
            let (t1, t2) = (&self.target1, &self.target2);
            let (o1, a1) = (next_obs.clone(), next_action.clone());
            std::thread::scope(|s| {
                let h = s.spawn(move || to_vec(t1.forward(o1, a1)));
                let z2 = to_vec(t2.forward(next_obs, next_action));
                (h.join().expect("target critic thread"), z2)
            })
        };
        let y = target_quantiles(
            &batch.reward,
            &batch.done,
            &next_z1,
            &next_z2,
            &to_vec(next_log_prob),
            alpha,
            gamma,
        );
        lap(0, &mut clock);

        // 2. The critics: quantile Huber loss, its gradient by hand, one Adam step each.
        // 3. The actor, through the critics as they were before this update's critic step (the
        // reference code's order): dQ/da by hand, then `alpha log pi - sum(a * dQ_min/da)`,
        // whose gradient in the actor's weights is that of `alpha log pi - min_k Q_k`. The
        // three steps are independent, so they run side by side.
        let taus = &self.taus;
        let device = &self.device;
        let step_critic =
            |critic: Critic, optim: &mut ModuleOptimizer| -> (Critic, f32, Vec<f32>) {
                let z = critic.forward(obs.clone(), action.clone());
                let z_values = to_vec(z.clone());
                let (loss, grad) = quantile_huber(&z_values, &y, taus, kappa);
                let n = taus.len();
                let grad = Tensor::from_data(TensorData::new(grad, [b, n]), device);
                let grads = (z * grad).sum().backward();
                let g = GradientsParams::from_grads(grads, &critic);
                (optim.step(lr_critic, critic, g), loss, z_values)
            };
        let obs_plain = self.plain(&batch.obs, b);
        let eps_pi = self.tensor(eps_pi, b);
        let (critic1_plain, critic2_plain) = (self.critic1.valid(), self.critic2.valid());
        let step_actor = |actor: Actor, optim: &mut ModuleOptimizer| -> (Actor, f32, Vec<f32>) {
            let (pi_action, log_prob) = actor.sample(obs_plain.clone(), eps_pi);
            let action_values = pi_action.clone().without_autodiff();
            let (q1, g1) =
                critic1_plain.q_and_action_gradient(obs_plain.clone(), action_values.clone());
            let (q2, g2) = critic2_plain.q_and_action_gradient(obs_plain, action_values);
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
                actor_loss += (alpha * log_probs[r] - q) as f64;
            }
            let dq_min = Tensor::from_data(TensorData::new(dq_min, [b, a_dim]), device);
            let surrogate = (log_prob.mul_scalar(alpha) - (pi_action * dq_min).sum_dim(1)).mean();
            let g = GradientsParams::from_grads(surrogate.backward(), &actor);
            let actor = optim.step(lr_actor, actor, g);
            (actor, (actor_loss / b as f64) as f32, log_probs)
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
        let ((c1, loss1, z1), (c2, loss2, _), (actor, actor_loss, log_probs)) =
            std::thread::scope(|s| {
                let h1 = s.spawn(|| step_critic(c1, o1));
                let h2 = s.spawn(|| step_critic(c2, o2));
                let actor_step = step_actor(actor, oa);
                (
                    h1.join().expect("critic thread"),
                    h2.join().expect("critic thread"),
                    actor_step,
                )
            });
        self.critic1 = c1;
        self.critic2 = c2;
        self.actor = actor;
        let critic_loss = loss1 + loss2;
        let n = self.taus.len();
        let (mut q_mean, mut quantile_spread) = (0.0f32, 0.0f32);
        for row in z1.chunks(n) {
            q_mean += row.iter().sum::<f32>() / n as f32;
            quantile_spread += row[n - 1] - row[0];
        }
        q_mean /= b as f32;
        quantile_spread /= b as f32;

        lap(1, &mut clock);

        // 4. The temperature: d L_alpha / d log alpha = -mean(log pi + H_target).
        let mean_log_prob = log_probs.iter().map(|v| *v as f64).sum::<f64>() / b as f64;
        let h_target = self.target_entropy() as f64;
        let alpha_grad = -(mean_log_prob + h_target);
        let alpha_loss = (-(self.log_alpha as f64) * (mean_log_prob + h_target)) as f32;
        self.log_alpha -= self.alpha_optim.step(alpha_grad, lr_alpha) as f32;

        lap(2, &mut clock);

        // 5. The target networks.
        self.target1 = soft_update(&self.critic1, self.target1.clone(), tau_soft);
        self.target2 = soft_update(&self.critic2, self.target2.clone(), tau_soft);
        if let Some(target) = self.target_actor.take() {
            self.target_actor = Some(soft_update(&self.actor, target, tau_soft));
        }
        self.updates += 1;
        lap(3, &mut clock);

        UpdateStats {
            critic_loss: 0.5 * critic_loss,
            actor_loss,
            alpha: self.alpha(),
            alpha_loss,
            q_mean,
            quantile_spread,
            entropy: -mean_log_prob as f32,
            phase_ms,
        }
    }
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}
