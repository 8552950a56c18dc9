//! The quantile side of DSAC's critics: the fractions tau at which the critics are evaluated
//! (fixed midpoints or IQN draws), the quantile Huber loss with its gradient (by hand, with an
//! AVX2 path), and the target quantiles of step 1 (see [`super::algorithm`]).

use burn::prelude::*;

/// The fixed quantile fractions tau_i = (i + 0.5) / N.
pub fn quantile_fractions(n: usize) -> Vec<f32> {
    (0..n).map(|i| (i as f32 + 0.5) / n as f32).collect()
}

/// The weights of N fixed-fraction quantiles whose sum is the CVaR at `level` of the return:
/// the quantile function is taken as constant on each bin [i/N, (i+1)/N), so quantile i weighs
/// the share of its bin inside [0, level], over `level`. They sum to 1; at level 1 each is 1/N
/// (the mean).
pub fn cvar_weights(n: usize, level: f32) -> Vec<f32> {
    let level = level as f64;
    (0..n)
        .map(|i| {
            let (lo, hi) = (i as f64 / n as f64, (i + 1) as f64 / n as f64);
            ((hi.min(level) - lo).max(0.0) / level) as f32
        })
        .collect()
}

/// The quantile Huber loss of online quantiles `z` against targets `y` (both `[batch, n]`
/// row-major) at fractions `taus`, and its gradient with respect to `z`:
/// `L = 1/(B N) sum_b sum_i sum_j |tau_i - 1{u < 0}| H_kappa(u)`, `u = y_bj - z_bi`,
/// `H_kappa(u) = u^2 / 2` for `|u| <= kappa`, else `kappa (|u| - kappa / 2)`.
pub fn quantile_huber(z: &[f32], y: &[f32], taus: &[f32], kappa: f32) -> (f32, Vec<f32>) {
    quantile_huber_weighted(z, y, taus.len(), taus, None, kappa)
}

/// [`quantile_huber`] for sampled (IQN) fractions: `n` quantiles per row; `taus` holds the
/// online fractions tau_i, shared (`[n]`) or per row (`[batch, n]`); `target_weights`, when
/// given (`[batch, n]`), weighs target quantile j by `N * width_j` of its fraction's bin (so
/// that fixed fractions, all of width 1/N, weigh 1), as the reference code weighs by the
/// bins' widths.
pub fn quantile_huber_weighted(
    z: &[f32],
    y: &[f32],
    n: usize,
    taus: &[f32],
    target_weights: Option<&[f32]>,
    kappa: f32,
) -> (f32, Vec<f32>) {
    assert_eq!(z.len(), y.len(), "z and y have the same shape");
    assert!(
        taus.len() == n || taus.len() == z.len(),
        "taus are [n] or [batch, n]"
    );
    let batch = z.len() / n;
    let mut grad = vec![0.0f32; z.len()];
    let args = HuberArgs {
        z,
        y,
        n,
        taus,
        weights: target_weights,
        kappa,
    };
    #[cfg(target_arch = "x86_64")]
    let loss = if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        unsafe { quantile_huber_avx2(&args, &mut grad) }
    } else {
        quantile_huber_rows(&args, &mut grad)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let loss = quantile_huber_rows(&args, &mut grad);
    let scale = 1.0 / (batch * n) as f32;
    for g in &mut grad {
        *g *= scale;
    }
    ((loss * scale as f64) as f32, grad)
}

struct HuberArgs<'a> {
    z: &'a [f32],
    y: &'a [f32],
    n: usize,
    taus: &'a [f32],
    weights: Option<&'a [f32]>,
    kappa: f32,
}

/// [`quantile_huber_rows`] compiled for AVX2 (8 lanes instead of SSE's 4); the same
/// operations in the same order, so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn quantile_huber_avx2(args: &HuberArgs, grad: &mut [f32]) -> f64 {
    quantile_huber_rows(args, grad)
}

/// The unscaled loss (summed over rows, i and j) and gradient of every row.
#[inline(always)]
fn quantile_huber_rows(args: &HuberArgs, grad: &mut [f32]) -> f64 {
    let HuberArgs {
        z,
        y,
        n,
        taus,
        weights,
        kappa,
    } = *args;
    let mut row_loss = vec![0.0f32; n];
    let mut loss = 0.0f64;
    let rows = z.chunks(n).zip(y.chunks(n)).zip(grad.chunks_mut(n));
    for (row, ((zr, yr), g_row)) in rows.enumerate() {
        let taus = if taus.len() == n {
            taus
        } else {
            &taus[row * n..(row + 1) * n]
        };
        let weights = weights.map(|w| &w[row * n..(row + 1) * n]);
        row_loss.fill(0.0);
        g_row.fill(0.0);
        // Target quantile j outside, online quantile i inside: the inner loop is element-wise
        // over i with plain selects (not f32::min or clamp, whose NaN rules cost
        // instructions), so it vectorises, and every i still sums over j in order, as a plain
        // double loop would.
        for (j, &yj) in yr.iter().enumerate() {
            // Fixed fractions weigh 1; multiplying by 1 is exact, so both forms agree.
            let wj = weights.map_or(1.0, |w| w[j]);
            for (((l, g), &zi), &tau) in row_loss.iter_mut().zip(g_row.iter_mut()).zip(zr).zip(taus)
            {
                let u = yj - zi;
                let w = wj * if u < 0.0 { 1.0 - tau } else { tau };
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

/// Quantile fractions for a minibatch, per row: the fractions tau_hat_i (midpoints of N bins)
/// at which a critic is evaluated and the bins' widths (summing to 1).
#[derive(Clone, Debug, PartialEq)]
pub struct Fractions {
    /// `[n]` shared by every row (fixed), or `[batch, n]` (sampled).
    pub tau_hat: Vec<f32>,
    /// Same shape as `tau_hat`.
    pub width: Vec<f32>,
}

impl Fractions {
    /// tau_hat_i = (i + 0.5) / N, widths 1/N.
    pub fn fixed(n: usize) -> Fractions {
        Fractions {
            tau_hat: quantile_fractions(n),
            width: vec![1.0 / n as f32; n],
        }
    }

    /// IQN-style fractions, as the reference code draws them: per row, widths
    /// `U(0, 1) + 0.1` normalised to sum to 1, tau = their running sum, tau_hat the midpoints.
    pub fn sampled(batch: usize, n: usize, rng: &mut impl rand::RngExt) -> Fractions {
        let (mut tau_hat, mut width) =
            (Vec::with_capacity(batch * n), Vec::with_capacity(batch * n));
        let mut row = vec![0.0f32; n];
        for _ in 0..batch {
            for w in row.iter_mut() {
                *w = rng.random::<f32>() + 0.1;
            }
            let total: f32 = row.iter().sum();
            let mut below = 0.0f32;
            for w in &row {
                let w = w / total;
                tau_hat.push(below + 0.5 * w);
                width.push(w);
                below += w;
            }
        }
        Fractions { tau_hat, width }
    }

    /// The widths times N: the target weights of [`quantile_huber_weighted`].
    pub(super) fn target_weights(&self, n: usize) -> Vec<f32> {
        self.width.iter().map(|w| w * n as f32).collect()
    }

    /// The cosine embeddings of every row's fractions, [batch * n, E], for IQN critics.
    pub(super) fn cosines(&self, batch: usize, n: usize, device: &Device) -> Tensor<2> {
        let taus: Vec<f32> = if self.tau_hat.len() == n {
            self.tau_hat
                .iter()
                .copied()
                .cycle()
                .take(batch * n)
                .collect()
        } else {
            self.tau_hat.clone()
        };
        let e = super::critic::TAU_EMBEDDING;
        Tensor::from_data(
            TensorData::new(super::critic::tau_cosines(&taus), [batch * n, e]),
            device,
        )
    }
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
