//! The quantile critic Z(s, a) (a burn module), which only learning uses: the actor it trains
//! lives with the policies ([`crate::agents::dsac::nets`]).

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

/// Z(s, a): quantile values of the return, from two hidden ReLU layers.
///
/// Two forms, as the quantile fractions are fixed or sampled:
/// * **heads** (fixed fractions): `out` gives all N quantiles at once, [B, N];
/// * **IQN** (sampled fractions, Dabney et al. 2018 as the reference DSAC code does): each
///   fraction tau enters as a cosine embedding `cos(pi k tau)`, k = 1..E, through
///   `tau_embedding` (E -> H, ReLU); it gates the state-action features element-wise, then
///   `merge` (H -> H, ReLU) and `out` (H -> 1) give Z at that fraction. N x B rows go through
///   the last two layers, so it costs about N times the heads form.
#[derive(Module, Debug)]
pub struct Critic {
    pub l1: Linear,
    pub l2: Linear,
    pub out: Linear,
    pub tau_embedding: Option<Linear>,
    pub merge: Option<Linear>,
}

/// Width E of the cosine embedding of a quantile fraction (the reference code's 64).
pub const TAU_EMBEDDING: usize = 64;

/// The cosine embedding `cos(pi k tau)`, k = 1..E, of each fraction: [len(taus), E] row-major.
pub fn tau_cosines(taus: &[f32]) -> Vec<f32> {
    let mut out = Vec::with_capacity(taus.len() * TAU_EMBEDDING);
    for &tau in taus {
        for k in 1..=TAU_EMBEDDING {
            out.push((std::f32::consts::PI * k as f32 * tau).cos());
        }
    }
    out
}

impl Critic {
    /// The heads form: N quantiles at fixed fractions.
    pub fn new(
        obs_dim: usize,
        action_dim: usize,
        hidden: usize,
        quantiles: usize,
        device: &Device,
    ) -> Self {
        Critic {
            l1: LinearConfig::new(obs_dim + action_dim, hidden).init(device),
            l2: LinearConfig::new(hidden, hidden).init(device),
            out: LinearConfig::new(hidden, quantiles).init(device),
            tau_embedding: None,
            merge: None,
        }
    }

    /// The IQN form: Z at any fraction.
    pub fn new_iqn(obs_dim: usize, action_dim: usize, hidden: usize, device: &Device) -> Self {
        Critic {
            l1: LinearConfig::new(obs_dim + action_dim, hidden).init(device),
            l2: LinearConfig::new(hidden, hidden).init(device),
            out: LinearConfig::new(hidden, 1).init(device),
            tau_embedding: Some(LinearConfig::new(TAU_EMBEDDING, hidden).init(device)),
            merge: Some(LinearConfig::new(hidden, hidden).init(device)),
        }
    }

    pub fn is_iqn(&self) -> bool {
        self.tau_embedding.is_some()
    }

    /// [B, N] quantile values of the heads form.
    pub fn forward(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        let x = Tensor::cat(vec![obs, action], 1);
        self.out
            .forward(relu(self.l2.forward(relu(self.l1.forward(x)))))
    }

    /// [B, N] quantile values at the fractions whose cosine embeddings (from [`tau_cosines`],
    /// [B * N, E], row b's N fractions together) are given; the heads form ignores them.
    pub fn forward_at(
        &self,
        obs: Tensor<2>,
        action: Tensor<2>,
        cosines: Option<Tensor<2>>,
    ) -> Tensor<2> {
        let (Some(embedding), Some(merge), Some(cosines)) =
            (&self.tau_embedding, &self.merge, cosines)
        else {
            return self.forward(obs, action);
        };
        let b = obs.dims()[0];
        let n = cosines.dims()[0] / b.max(1);
        let x = Tensor::cat(vec![obs, action], 1);
        let h = relu(self.l2.forward(relu(self.l1.forward(x))));
        let width = h.dims()[1];
        let gate = relu(embedding.forward(cosines)); // [B N, H]
        let h = h
            .unsqueeze_dim::<3>(1)
            .repeat_dim(1, n)
            .reshape([b * n, width]);
        let z = self.out.forward(relu(merge.forward(h * gate))); // [B N, 1]
        z.reshape([b, n])
    }
}

impl Critic {
    /// `Q(s, a) = mean_i Z_i(s, a)` [B, 1] and its gradient with respect to the action,
    /// `dQ/da` [B, A], by hand: the actor's loss needs only this from a critic, and the
    /// weights' gradients that autodiff would also compute are a third more matrix products.
    /// With `weights` ([N, 1], summing to 1, as [`super::quantile::cvar_weights`]) Q is
    /// `sum_i w_i Z_i` instead of the mean. Call it on a plain (non-autodiff) copy.
    pub fn q_and_action_gradient(
        &self,
        obs: Tensor<2>,
        action: Tensor<2>,
        weights: Option<&Tensor<2>>,
    ) -> (Tensor<2>, Tensor<2>) {
        let action_dim = action.dims()[1];
        let x = Tensor::cat(vec![obs, action], 1);
        let h1 = self.l1.forward(x);
        let m1 = h1.clone().greater_elem(0.0).float();
        let h2 = self.l2.forward(relu(h1));
        let m2 = h2.clone().greater_elem(0.0).float();
        let z = self.out.forward(relu(h2));
        let w_out = self.out.weight.val();
        // dQ/dz is the same row for every row of the batch (1/N, or the weights), so dQ/d
        // relu(h2) is one row vector for the batch.
        let (q, dq_dr2) = match weights {
            None => {
                let n = w_out.dims()[1];
                (
                    z.mean_dim(1),
                    w_out.sum_dim(1).div_scalar(n as f32).transpose(),
                )
            }
            Some(w) => (z.matmul(w.clone()), w_out.matmul(w.clone()).transpose()), // [1, H]
        };
        let g2 = m2 * dq_dr2;
        let g1 = g2.matmul(self.l2.weight.val().transpose()) * m1;
        let w1 = self.l1.weight.val();
        let d_in = w1.dims()[0];
        let w1_action = w1.narrow(0, d_in - action_dim, action_dim); // [A, H]
        (q, g1.matmul(w1_action.transpose()))
    }
}
