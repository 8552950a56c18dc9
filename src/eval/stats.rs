//! Small statistics for the evaluation tables: means, spreads and 95 % intervals. The t and
//! normal quantiles come from statrs.

use statrs::distribution::{ContinuousCDF, Normal, StudentsT};

/// Mean, sample standard deviation and the half width of the 95 % confidence interval of the
/// mean (Student's t).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Summary {
    pub n: usize,
    pub mean: f64,
    pub std: f64,
    pub ci95: f64,
}

impl Summary {
    /// Sum and divide, written out: statrs' `Statistics::mean` and `variance` update a running
    /// mean, whose rounding differs in the last bits from the sum over n that every committed
    /// figure was made with, for no gain at these sizes (a few hundred values).
    pub fn of(values: &[f64]) -> Summary {
        let n = values.len();
        if n == 0 {
            return Summary {
                n: 0,
                mean: f64::NAN,
                std: f64::NAN,
                ci95: f64::NAN,
            };
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        if n == 1 {
            return Summary {
                n,
                mean,
                std: 0.0,
                ci95: f64::NAN,
            };
        }
        let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1) as f64;
        let std = var.sqrt();
        Summary {
            n,
            mean,
            std,
            ci95: t95(n - 1) * std / (n as f64).sqrt(),
        }
    }
}

/// The two-sided 95 % quantile of Student's t with `dof` degrees of freedom (NaN for none).
pub fn t95(dof: usize) -> f64 {
    if dof == 0 {
        return f64::NAN;
    }
    StudentsT::new(0.0, 1.0, dof as f64).map_or(f64::NAN, |t| t.inverse_cdf(0.975))
}

/// The two-sided 95 % quantile of the standard normal, 1.959964.
pub fn z95() -> f64 {
    Normal::standard().inverse_cdf(0.975)
}

/// Wilson score interval (95 %) of a proportion `k / n`: (low, high). Written out because
/// statrs has no interval for a proportion; the formula is three lines.
pub fn wilson95(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let z = z95();
    let n = n as f64;
    let p = k as f64 / n;
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    // At k = 0 or k = n the bounds equal p exactly in real numbers; rounding may put them a
    // hair on the wrong side of it.
    ((centre - half).clamp(0.0, p), (centre + half).clamp(p, 1.0))
}

/// Percentile bootstrap (95 %) of the ratio of means `mean(a) / mean(b)` over paired samples,
/// with a fixed seed so that the same data give the same interval.
pub fn paired_ratio_ci95(a: &[f64], b: &[f64], resamples: usize, seed: u64) -> (f64, f64) {
    use rand::RngExt;
    let n = a.len().min(b.len());
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mut rng = crate::rng::stream(seed, "compare/bootstrap");
    let mut ratios = Vec::with_capacity(resamples);
    for _ in 0..resamples {
        let (mut sa, mut sb) = (0.0, 0.0);
        for _ in 0..n {
            let i = rng.random_range(0..n);
            sa += a[i];
            sb += b[i];
        }
        if sb != 0.0 {
            ratios.push(sa / sb);
        }
    }
    if ratios.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    ratios.sort_by(f64::total_cmp);
    // The nearest-rank percentile, written out: statrs' `OrderStatistics::quantile`
    // interpolates between ranks (its own estimator), which would move every committed
    // interval. (statrs has no bootstrap; the resampling above draws from the project's
    // seeded stream, so the same data give the same interval bit for bit.)
    let at =
        |q: f64| ratios[((q * (ratios.len() - 1) as f64).round() as usize).min(ratios.len() - 1)];
    (at(0.025), at(0.975))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_matches_hand_computed_values() {
        let s = Summary::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(s.mean, 2.5);
        assert!((s.std - 1.2909944).abs() < 1e-6);
        assert!((s.ci95 - 3.182446305 * 1.2909944 / 2.0).abs() < 1e-6);
        assert!(Summary::of(&[]).mean.is_nan());
        assert!(Summary::of(&[1.0]).ci95.is_nan());
    }

    /// The quantiles the project used before statrs: a table to three decimals up to 30
    /// degrees of freedom, then a Cornish-Fisher expansion within 1e-3.
    fn t95_before_statrs(dof: usize) -> f64 {
        const TABLE: [f64; 30] = [
            12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
            2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
            2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
        ];
        match dof {
            1..=30 => TABLE[dof - 1],
            _ => {
                let d = dof as f64;
                1.959964 + 2.372 / d + 2.82 / (d * d)
            }
        }
    }

    #[test]
    fn t_quantiles_match_closed_forms_and_the_old_table() {
        // dof 1: tan(0.475 pi); dof 2: (2p - 1) / sqrt(2 p (1 - p)) at p = 0.975.
        assert!((t95(1) - (0.475 * std::f64::consts::PI).tan()).abs() < 1e-9);
        assert!((t95(2) - 0.95 / (2.0f64 * 0.975 * 0.025).sqrt()).abs() < 1e-9);
        assert!(t95(0).is_nan());
        // The old table is rounded to three decimals: within half a unit of its last digit.
        for dof in 1..=30 {
            let (new, old) = (t95(dof), t95_before_statrs(dof));
            assert!(
                (new - old).abs() <= 5e-4 + 1e-12,
                "dof {dof}: {new} against {old}"
            );
        }
        for dof in [31, 40, 60, 99, 120, 299, 1000, 100_000] {
            let (new, old) = (t95(dof), t95_before_statrs(dof));
            assert!((new - old).abs() < 1e-3, "dof {dof}: {new} against {old}");
        }
        assert!((t95(99) - 1.984217).abs() < 1e-6);
        // Against the expansion of t in 1/dof around z (exact to 1e-8 here). statrs' inverse
        // loses digits far beyond any evaluation's trial count: 7e-6 low at 100,000 degrees
        // of freedom, 1.2e-4 at a million.
        let z = z95();
        let series = |d: f64| {
            z + (z.powi(3) + z) / (4.0 * d)
                + (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / (96.0 * d * d)
        };
        for dof in [1000, 10_000] {
            assert!((t95(dof) - series(dof as f64)).abs() < 1e-6, "dof {dof}");
        }
        assert!((t95(100_000) - series(1e5)).abs() < 1e-5);
        assert!((z95() - 1.959964).abs() < 1e-6);
    }

    #[test]
    fn wilson_intervals() {
        let (lo, hi) = wilson95(0, 100);
        assert_eq!(lo, 0.0);
        assert!((hi - 0.037).abs() < 1e-3);
        let (lo, hi) = wilson95(50, 100);
        assert!((lo - 0.4038).abs() < 1e-3 && (hi - 0.5962).abs() < 1e-3);
        assert!(wilson95(0, 0).0.is_nan());
    }

    #[test]
    fn bootstrap_ratio_brackets_the_true_ratio() {
        let b: Vec<f64> = (0..200).map(|i| 1.0 + (i % 7) as f64).collect();
        let a: Vec<f64> = b.iter().map(|v| 0.5 * v).collect();
        let (lo, hi) = paired_ratio_ci95(&a, &b, 500, 1);
        assert!((lo - 0.5).abs() < 1e-9 && (hi - 0.5).abs() < 1e-9);
        let noisy: Vec<f64> = b
            .iter()
            .enumerate()
            .map(|(i, v)| 0.5 * v + 0.3 * ((i * 37 % 11) as f64 - 5.0) / 5.0)
            .collect();
        let (lo, hi) = paired_ratio_ci95(&noisy, &b, 1000, 2);
        assert!(lo < 0.52 && hi > 0.48 && hi - lo < 0.1, "[{lo}, {hi}]");
    }
}
