//! Sensor noise from a counter-based hash, so that every back end (CPU and each GPU shader)
//! draws the same numbers for the same (seed, pose, beam, bin) however a batch is split.
//!
//! `hash32` is the PCG-RXS-M-XS output permutation (O'Neill, 2014), applied in a chain over the
//! key's words. `shaders/common.wgsl` holds the same functions in WGSL; keep them in step.

use serde::{Deserialize, Serialize};

/// Streams: which quantity a draw is for, so that draws for different uses never coincide.
pub const STREAM_LIDAR_RANGE_A: u32 = 1;
pub const STREAM_LIDAR_RANGE_B: u32 = 2;
pub const STREAM_LIDAR_DROPOUT: u32 = 3;
pub const STREAM_SONAR_SPECKLE: u32 = 4;
pub const STREAM_SONAR_FLOOR: u32 = 5;

/// One round of PCG's RXS-M-XS permutation of a 32-bit word (wrapping arithmetic).
#[inline(always)]
pub fn hash32(v: u32) -> u32 {
    let state = v.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277_803_737);
    (word >> 22) ^ word
}

/// The 32-bit seed a 64-bit seed folds to.
pub fn fold_seed(seed: u64) -> u32 {
    (seed ^ (seed >> 32)) as u32
}

/// The hash of a draw's key: `h(h(h(h(seed ^ stream) ^ pose) ^ beam) ^ bin)`.
#[inline(always)]
pub fn key(seed: u32, stream: u32, pose: u32, beam: u32, bin: u32) -> u32 {
    hash32(hash32(hash32(hash32(seed ^ stream) ^ pose) ^ beam) ^ bin)
}

/// A uniform draw in `[0, 1)` from a hash: its top 24 bits, exactly representable in f32.
#[inline(always)]
pub fn unit(h: u32) -> f32 {
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// LiDAR range noise: Gaussian range error and dropouts.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LidarNoise {
    /// Standard deviation of the range error (m). The UST-10LX datasheet's +-40 mm accuracy,
    /// read as two standard deviations, gives 0.02 m.
    pub range_std_m: f32,
    /// Probability that a beam returns nothing (reads the maximum range).
    pub dropout_probability: f32,
    /// Seed of the noise (folded to 32 bits).
    pub seed: u64,
}

impl LidarNoise {
    /// The datasheet's figures: 20 mm standard deviation, 0.1 % dropouts.
    pub fn ust10lx(seed: u64) -> Self {
        LidarNoise {
            range_std_m: 0.02,
            dropout_probability: 0.001,
            seed,
        }
    }

    /// The noisy reading of `range_m` for beam `beam` of pose `pose`: a dropout reads
    /// `max_range_m`; otherwise hits get `range_std_m * N(0, 1)` by Box-Muller (from two
    /// uniforms), clamped to `[0, max_range_m]`; a beam that hit nothing stays at the maximum.
    #[inline]
    pub fn apply(&self, range_m: f32, max_range_m: f32, pose: u32, beam: u32) -> f32 {
        let seed = fold_seed(self.seed);
        if unit(key(seed, STREAM_LIDAR_DROPOUT, pose, beam, 0)) < self.dropout_probability {
            return max_range_m;
        }
        if range_m >= max_range_m || self.range_std_m == 0.0 {
            return range_m;
        }
        let u1 = unit(key(seed, STREAM_LIDAR_RANGE_A, pose, beam, 0));
        let u2 = unit(key(seed, STREAM_LIDAR_RANGE_B, pose, beam, 0));
        let radius = (-2.0 * (1.0 - u1).ln()).sqrt();
        let gauss = radius * (std::f32::consts::TAU * u2).cos();
        (range_m + self.range_std_m * gauss).clamp(0.0, max_range_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_draws_look_uniform_and_gaussians_have_the_right_spread() {
        let n = 200_000u32;
        let mean = (0..n).map(|i| unit(key(7, 1, i, 0, 0)) as f64).sum::<f64>() / n as f64;
        assert!((mean - 0.5).abs() < 0.005, "mean {mean}");
        let noise = LidarNoise {
            range_std_m: 0.02,
            dropout_probability: 0.0,
            seed: 3,
        };
        let errs: Vec<f64> = (0..n)
            .map(|i| (noise.apply(5.0, 10.0, i, 17) - 5.0) as f64)
            .collect();
        let m = errs.iter().sum::<f64>() / n as f64;
        let sd = (errs.iter().map(|e| (e - m) * (e - m)).sum::<f64>() / n as f64).sqrt();
        assert!(
            m.abs() < 3e-4 && (sd - 0.02).abs() < 5e-4,
            "mean {m}, std {sd}"
        );
    }

    #[test]
    fn dropouts_happen_at_the_stated_rate_and_read_max_range() {
        let noise = LidarNoise {
            range_std_m: 0.0,
            dropout_probability: 0.05,
            seed: 11,
        };
        let n = 100_000u32;
        let drops = (0..n)
            .filter(|i| noise.apply(3.0, 10.0, *i, 0) == 10.0)
            .count();
        let rate = drops as f64 / n as f64;
        assert!((rate - 0.05).abs() < 0.003, "rate {rate}");
        assert_eq!(noise.apply(3.0, 10.0, 1, 0), noise.apply(3.0, 10.0, 1, 0));
    }
}
