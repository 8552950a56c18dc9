//! PPO's loss on a minibatch, in CleanRL's order: the clipped surrogate, the value loss, the
//! entropy bonus.

use burn::prelude::*;

use super::PpoConfig;

/// The loss to minimise and its parts (for the logs).
pub struct LossTerms {
    pub loss: Tensor<1>,
    pub policy: f32,
    pub value: f32,
    pub entropy: f32,
    /// The share of samples whose ratio was clipped.
    pub clip_fraction: f32,
    /// `mean((r - 1) - log r)`, the low-variance estimate of KL(old || new).
    pub approx_kl: f32,
}

/// All tensors are `[B, 1]`: the new and the rollout's log-probabilities of the rollout's
/// actions, their (normalised) advantages, the critic's new values and the returns, and the
/// policy's entropy at each state.
pub fn ppo_loss(
    new_log_prob: Tensor<2>,
    old_log_prob: Tensor<2>,
    advantages: Tensor<2>,
    new_value: Tensor<2>,
    returns: Tensor<2>,
    entropy: Tensor<2>,
    config: &PpoConfig,
) -> LossTerms {
    let eps = config.clip;
    let log_ratio = new_log_prob - old_log_prob;
    let ratio = log_ratio.clone().exp();
    let unclipped = advantages.clone().neg() * ratio.clone();
    let clipped = advantages.neg() * ratio.clamp(1.0 - eps, 1.0 + eps);
    let policy = unclipped.max_pair(clipped).mean();
    let value = (new_value - returns).square().mean().mul_scalar(0.5);
    let entropy = entropy.mean();
    let loss = policy.clone() - entropy.clone().mul_scalar(config.entropy_coef)
        + value.clone().mul_scalar(config.value_coef);

    let log_ratio: Vec<f32> = log_ratio
        .into_data()
        .try_to_vec::<f32>()
        .unwrap_or_default();
    let n = log_ratio.len().max(1) as f32;
    let approx_kl = log_ratio.iter().map(|&l| l.exp() - 1.0 - l).sum::<f32>() / n;
    let clip_fraction = log_ratio
        .iter()
        .filter(|&&l| (l.exp() - 1.0).abs() > eps)
        .count() as f32
        / n;
    LossTerms {
        loss,
        policy: policy.into_scalar::<f32>(),
        value: value.into_scalar::<f32>(),
        entropy: entropy.into_scalar::<f32>(),
        clip_fraction,
        approx_kl,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn column(values: &[f32]) -> Tensor<2> {
        Tensor::from_data(
            TensorData::new(values.to_vec(), [values.len(), 1]),
            &Device::flex(),
        )
    }

    /// Two samples with ratios 1.5 and 0.5 and advantages 1 and -1, clip 0.2: both are
    /// clipped (-min(1.5, 1.2) = -1.2; -min(-0.5, -0.8) = 0.8), so the surrogate is
    /// (-1.2 + 0.8) / 2 = -0.2; values 1 and 2 against returns 0 and 4: 0.5 (1 + 4) / 2 = 1.25.
    #[test]
    fn the_losses_match_values_worked_by_hand() {
        let config = PpoConfig {
            clip: 0.2,
            value_coef: 0.5,
            entropy_coef: 0.01,
            ..PpoConfig::default()
        };
        let terms = ppo_loss(
            column(&[1.5f32.ln(), 0.5f32.ln()]),
            column(&[0.0, 0.0]),
            column(&[1.0, -1.0]),
            column(&[1.0, 2.0]),
            column(&[0.0, 4.0]),
            column(&[1.0, 3.0]),
            &config,
        );
        assert!((terms.policy - -0.2).abs() < 1e-6, "{}", terms.policy);
        assert!((terms.value - 1.25).abs() < 1e-6, "{}", terms.value);
        assert!((terms.entropy - 2.0).abs() < 1e-6);
        let loss = terms.loss.into_scalar::<f32>();
        assert!(
            (loss - (-0.2 - 0.01 * 2.0 + 0.5 * 1.25)).abs() < 1e-6,
            "{loss}"
        );
        assert_eq!(terms.clip_fraction, 1.0);
        let kl = ((0.5 - 1.5f32.ln()) + (-0.5 - 0.5f32.ln())) / 2.0;
        assert!((terms.approx_kl - kl).abs() < 1e-6);
        // Inside the clip range the surrogate is the plain ratio times the advantage.
        let terms = ppo_loss(
            column(&[1.1f32.ln()]),
            column(&[0.0]),
            column(&[2.0]),
            column(&[0.0]),
            column(&[0.0]),
            column(&[0.0]),
            &config,
        );
        assert!((terms.policy - -2.2).abs() < 1e-5 && terms.clip_fraction == 0.0);
    }
}
