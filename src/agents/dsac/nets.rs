//! The actor network: a tanh-squashed Gaussian actor (a burn module, which learning trains and
//! checkpoints hold) and a plain-Rust copy of it for acting (workers and evaluation: no
//! tensors, no locks). The critics, which only learning uses, are in
//! [`crate::learn::dsac::critic`].

use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{relu, softplus};

/// log sigma is kept in this range (the reference implementation's bounds).
pub const LOG_STD_MIN: f32 = -20.0;
pub const LOG_STD_MAX: f32 = 2.0;

/// pi(a | s): two hidden ReLU layers, then the means and log standard deviations of a
/// Gaussian whose sample is squashed by tanh into [-1, 1]^A.
#[derive(Module, Debug)]
pub struct Actor {
    pub l1: Linear,
    pub l2: Linear,
    pub out: Linear,
    pub action_dim: usize,
}

impl Actor {
    pub fn new(obs_dim: usize, hidden: usize, action_dim: usize, device: &Device) -> Self {
        Actor {
            l1: LinearConfig::new(obs_dim, hidden).init(device),
            l2: LinearConfig::new(hidden, hidden).init(device),
            out: LinearConfig::new(hidden, 2 * action_dim).init(device),
            action_dim,
        }
    }

    /// The burn actor with `weights`' parameters on `device` (to go on training an actor
    /// loaded for acting, as distillation does).
    pub fn from_inference(weights: &InferenceActor, device: &Device) -> Self {
        let linear = |w: &DenseWeights| {
            let mut layer = LinearConfig::new(w.d_in, w.d_out).init(device);
            layer.weight = Param::from_tensor(Tensor::from_data(
                TensorData::new(w.weight.clone(), [w.d_in, w.d_out]),
                device,
            ));
            layer.bias = Some(Param::from_tensor(Tensor::from_data(
                TensorData::new(w.bias.clone(), [w.d_out]),
                device,
            )));
            layer
        };
        let [l1, l2, out] = &weights.layers;
        Actor {
            l1: linear(l1),
            l2: linear(l2),
            out: linear(out),
            action_dim: weights.action_dim,
        }
    }

    /// (mean, log std), each [B, A].
    pub fn forward(&self, obs: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let h = relu(self.l2.forward(relu(self.l1.forward(obs))));
        let o = self.out.forward(h);
        let mean = o.clone().narrow(1, 0, self.action_dim);
        let log_std = o
            .narrow(1, self.action_dim, self.action_dim)
            .clamp(LOG_STD_MIN, LOG_STD_MAX);
        (mean, log_std)
    }

    /// A reparameterised sample `a = tanh(mu + sigma eps)` [B, A] and its log-probability
    /// [B, 1], with the tanh change of variables.
    pub fn sample(&self, obs: Tensor<2>, eps: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let (mean, log_std) = self.forward(obs);
        let pre = mean + log_std.clone().exp() * eps.clone();
        let a = pre.clone().tanh();
        let log_prob = (eps.square().mul_scalar(-0.5)
            - log_std
            - 0.5 * (2.0 * std::f32::consts::PI).ln()
            - log_tanh_derivative(pre))
        .sum_dim(1);
        (a, log_prob)
    }
}

/// `log(1 - tanh(x)^2)`, the log-Jacobian of the tanh squashing, as
/// `2 (log 2 - x - softplus(-2x))`: exact in f32 for any x. The textbook
/// `log(1 - tanh(x)^2 + eps)` saturates at `log(eps)` once |x| passes ~8, where its gradient
/// (and with it the entropy term's pull back towards the box's interior) vanishes.
pub fn log_tanh_derivative(x: Tensor<2>) -> Tensor<2> {
    (x.clone().neg() - softplus(x.mul_scalar(-2.0), 1.0))
        .add_scalar(std::f32::consts::LN_2)
        .mul_scalar(2.0)
}

/// One dense layer's parameters: `weight[i * d_out + o]` (burn's [d_in, d_out] layout).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DenseWeights {
    pub d_in: usize,
    pub d_out: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl DenseWeights {
    fn of(layer: &Linear) -> DenseWeights {
        let w = layer.weight.val();
        let [d_in, d_out] = w.dims();
        let weight = w
            .into_data()
            .try_to_vec::<f32>()
            .expect("linear weights are f32");
        let bias = layer
            .bias
            .as_ref()
            .map(|b| b.val().into_data().try_to_vec::<f32>().expect("f32 bias"))
            .unwrap_or_else(|| vec![0.0; d_out]);
        DenseWeights {
            d_in,
            d_out,
            weight,
            bias,
        }
    }

    /// out = x W + b, optionally ReLU'd.
    fn apply(&self, x: &[f32], out: &mut [f32], relu: bool) {
        out.copy_from_slice(&self.bias);
        for (i, &xi) in x.iter().enumerate() {
            if xi == 0.0 {
                continue; // ReLU zeros are common
            }
            let row = &self.weight[i * self.d_out..(i + 1) * self.d_out];
            for (o, w) in out.iter_mut().zip(row) {
                *o += xi * w;
            }
        }
        if relu {
            for o in out.iter_mut() {
                *o = o.max(0.0);
            }
        }
    }
}

/// The actor without burn: the same function, for acting in many threads at once.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct InferenceActor {
    pub layers: [DenseWeights; 3],
    pub action_dim: usize,
}

impl InferenceActor {
    /// This actor with every state's log standard deviation set to `log_std`: the weights
    /// into the log-std outputs zeroed, their biases `log_std`. A distilled actor was taught
    /// its means only, so its spread is whatever its first weights gave; a run that goes on
    /// from it (`huauv train --init-actor`) explores from this spread instead.
    pub fn with_log_std(mut self, log_std: f32) -> InferenceActor {
        let a = self.action_dim;
        let out = &mut self.layers[2];
        for row in out.weight.chunks_mut(out.d_out) {
            row[a..2 * a].fill(0.0);
        }
        out.bias[a..2 * a].fill(log_std.clamp(LOG_STD_MIN, LOG_STD_MAX));
        self
    }

    pub fn from_actor(actor: &Actor) -> InferenceActor {
        InferenceActor {
            layers: [
                DenseWeights::of(&actor.l1),
                DenseWeights::of(&actor.l2),
                DenseWeights::of(&actor.out),
            ],
            action_dim: actor.action_dim,
        }
    }

    pub fn obs_dim(&self) -> usize {
        self.layers[0].d_in
    }

    /// The actor as bytes, for sending it to workers in other processes every round (JSON
    /// would cost several ms per copy): little-endian u32 `action_dim`, then per layer u32
    /// `d_in`, u32 `d_out`, the weights and the biases as f32.
    pub fn to_bytes(&self) -> Vec<u8> {
        let floats: usize = self
            .layers
            .iter()
            .map(|l| l.weight.len() + l.bias.len())
            .sum();
        let mut out = Vec::with_capacity(4 * (1 + 2 * self.layers.len() + floats));
        out.extend_from_slice(&(self.action_dim as u32).to_le_bytes());
        for l in &self.layers {
            out.extend_from_slice(&(l.d_in as u32).to_le_bytes());
            out.extend_from_slice(&(l.d_out as u32).to_le_bytes());
            for v in l.weight.iter().chain(&l.bias) {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        out
    }

    /// The inverse of [`Self::to_bytes`]; a short, long or inconsistent buffer is an error.
    pub fn from_bytes(bytes: &[u8]) -> crate::error::Result<InferenceActor> {
        let bad = |what: String| crate::error::Error::Parse {
            origin: "actor bytes".into(),
            message: what,
        };
        let mut at = 0usize;
        let word = |at: &mut usize| -> crate::error::Result<[u8; 4]> {
            let w = bytes
                .get(*at..*at + 4)
                .ok_or_else(|| bad(format!("ends at byte {} of {}", *at, bytes.len())))?;
            *at += 4;
            Ok([w[0], w[1], w[2], w[3]])
        };
        let action_dim = u32::from_le_bytes(word(&mut at)?) as usize;
        let layer = |at: &mut usize| -> crate::error::Result<DenseWeights> {
            let d_in = u32::from_le_bytes(word(at)?) as usize;
            let d_out = u32::from_le_bytes(word(at)?) as usize;
            if d_in.saturating_mul(d_out) > 1 << 28 {
                return Err(bad(format!("a {d_in} x {d_out} layer is too large")));
            }
            let take = |n: usize, at: &mut usize| -> crate::error::Result<Vec<f32>> {
                (0..n).map(|_| word(at).map(f32::from_le_bytes)).collect()
            };
            let weight = take(d_in * d_out, at)?;
            let bias = take(d_out, at)?;
            Ok(DenseWeights {
                d_in,
                d_out,
                weight,
                bias,
            })
        };
        let layers = [layer(&mut at)?, layer(&mut at)?, layer(&mut at)?];
        if at != bytes.len() {
            return Err(bad(format!("{} bytes left over", bytes.len() - at)));
        }
        if layers[0].d_out != layers[1].d_in
            || layers[1].d_out != layers[2].d_in
            || layers[2].d_out != 2 * action_dim
        {
            return Err(bad("the layers' sizes do not chain".into()));
        }
        Ok(InferenceActor { layers, action_dim })
    }

    /// (mean, log std) for one observation of [`Self::obs_dim`] values.
    ///
    /// # Panics
    /// On an observation of another length: a caller's bug, not bad input, since
    /// `DsacPolicy` refuses a scene of another observation length before its first step and
    /// checks every input's length before it acts.
    pub fn forward(&self, obs: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let [l1, l2, l3] = &self.layers;
        let mut h1 = vec![0.0; l1.d_out];
        let mut h2 = vec![0.0; l2.d_out];
        let mut o = vec![0.0; l3.d_out];
        l1.apply(obs, &mut h1, true);
        l2.apply(&h1, &mut h2, true);
        l3.apply(&h2, &mut o, false);
        let a = self.action_dim;
        let log_std = o[a..2 * a]
            .iter()
            .map(|v| v.clamp(LOG_STD_MIN, LOG_STD_MAX))
            .collect();
        o.truncate(a);
        (o, log_std)
    }

    /// The deterministic action tanh(mu), for evaluation.
    pub fn act_mean(&self, obs: &[f32]) -> Vec<f32> {
        self.forward(obs).0.into_iter().map(f32::tanh).collect()
    }

    /// A sampled action tanh(mu + sigma eps), for exploration (`eps` standard normal).
    pub fn act_sample(&self, obs: &[f32], eps: &[f32]) -> Vec<f32> {
        let (mean, log_std) = self.forward(obs);
        mean.iter()
            .zip(&log_std)
            .zip(eps)
            .map(|((m, s), e)| (m + s.exp() * e).tanh())
            .collect()
    }
}

#[cfg(test)]
mod bytes_tests {
    use super::*;

    fn actor() -> InferenceActor {
        let layer = |d_in: usize, d_out: usize, k: f32| DenseWeights {
            d_in,
            d_out,
            weight: (0..d_in * d_out).map(|i| k * i as f32 - 0.3).collect(),
            bias: (0..d_out).map(|i| -k * i as f32).collect(),
        };
        InferenceActor {
            layers: [layer(5, 4, 0.1), layer(4, 3, 1e-7), layer(3, 4, 3.5)],
            action_dim: 2,
        }
    }

    #[test]
    fn a_burn_actor_built_from_inference_weights_has_exactly_those_weights() {
        let a = actor();
        let device = Device::flex();
        assert_eq!(
            InferenceActor::from_actor(&Actor::from_inference(&a, &device)),
            a
        );
    }

    #[test]
    fn actor_bytes_round_trip_bit_for_bit_and_refuse_bad_buffers() {
        let a = actor();
        let bytes = a.to_bytes();
        assert_eq!(InferenceActor::from_bytes(&bytes).unwrap(), a);
        let short = InferenceActor::from_bytes(&bytes[..bytes.len() - 1]).unwrap_err();
        assert!(short.to_string().contains("actor bytes"), "{short}");
        let mut long = bytes.clone();
        long.extend_from_slice(&[0; 4]);
        assert!(
            InferenceActor::from_bytes(&long)
                .unwrap_err()
                .to_string()
                .contains("left over")
        );
        let mut unchained = bytes;
        unchained[0] = 3; // action_dim 3: the output layer's 4 values do not match
        assert!(
            InferenceActor::from_bytes(&unchained)
                .unwrap_err()
                .to_string()
                .contains("chain")
        );
    }
}
