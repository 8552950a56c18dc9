//! `huauv compare A B`: paired differences and ratios between two evaluations, per cell.

use std::fmt::Write as _;
use std::path::Path;

use super::harness::{Cell, TrialRecord};
use super::report::{read_trials_csv, trial_first_visit_s, trial_sigma};
use super::stats::{Summary, paired_ratio_ci95};
use crate::error::{Error, Result};

/// One cell of a comparison: A against B on the trials both ran with the same seed.
#[derive(Clone, Debug, PartialEq)]
pub struct CellComparison {
    pub cell: Cell,
    pub pairs: usize,
    pub policy_a: String,
    pub policy_b: String,
    /// Mean sigma (over targets), A - B, paired.
    pub sigma_diff: Summary,
    pub sigma_ratio: f64,
    pub sigma_ratio_ci95: (f64, f64),
    /// Time to first visit (over targets, censored at the episode's length), A - B, paired.
    pub first_visit_diff_s: Summary,
    pub first_visit_ratio: f64,
    pub first_visit_ratio_ci95: (f64, f64),
}

/// Pairs the trials of `a` and `b` by (scene, domain, seed) and compares each cell.
pub fn compare_records(a: &[TrialRecord], b: &[TrialRecord], dt_s: f64) -> Vec<CellComparison> {
    let mut cells: Vec<Cell> = Vec::new();
    for r in a {
        if !cells.contains(&r.cell()) {
            cells.push(r.cell());
        }
    }
    let mut out = Vec::new();
    for cell in cells {
        let mut pairs = Vec::new();
        for ra in a.iter().filter(|r| r.cell() == cell) {
            if let Some(rb) = b.iter().find(|r| r.cell() == cell && r.seed == ra.seed) {
                pairs.push((ra, rb));
            }
        }
        if pairs.is_empty() {
            continue;
        }
        let sa: Vec<f64> = pairs.iter().map(|(x, _)| trial_sigma(x)).collect();
        let sb: Vec<f64> = pairs.iter().map(|(_, y)| trial_sigma(y)).collect();
        let fa: Vec<f64> = pairs
            .iter()
            .map(|(x, _)| trial_first_visit_s(x, dt_s))
            .collect();
        let fb: Vec<f64> = pairs
            .iter()
            .map(|(_, y)| trial_first_visit_s(y, dt_s))
            .collect();
        let diff = |x: &[f64], y: &[f64]| {
            Summary::of(&x.iter().zip(y).map(|(p, q)| p - q).collect::<Vec<_>>())
        };
        let ratio = |x: &[f64], y: &[f64]| x.iter().sum::<f64>() / y.iter().sum::<f64>();
        out.push(CellComparison {
            pairs: pairs.len(),
            policy_a: pairs[0].0.policy.clone(),
            policy_b: pairs[0].1.policy.clone(),
            sigma_diff: diff(&sa, &sb),
            sigma_ratio: ratio(&sa, &sb),
            sigma_ratio_ci95: paired_ratio_ci95(&sa, &sb, 2000, 1),
            first_visit_diff_s: diff(&fa, &fb),
            first_visit_ratio: ratio(&fa, &fb),
            first_visit_ratio_ci95: paired_ratio_ci95(&fa, &fb, 2000, 2),
            cell,
        });
    }
    out
}

/// Reads `A/trials.csv` and `B/trials.csv` and renders the comparison as a Markdown table.
pub fn compare_dirs(a: &Path, b: &Path, dt_s: f64) -> Result<String> {
    let ra = read_trials_csv(&a.join("trials.csv"))?;
    let rb = read_trials_csv(&b.join("trials.csv"))?;
    let rows = compare_records(&ra, &rb, dt_s);
    if rows.is_empty() {
        return Err(Error::State(format!(
            "{} and {} share no (scene, domain, seed) trials to pair",
            a.display(),
            b.display()
        )));
    }
    let mut out = format!(
        "A = {} ({}), B = {} ({}); paired by trial seed; 95 % intervals (t for differences, bootstrap for ratios)\n\n",
        a.display(),
        rows[0].policy_a,
        b.display(),
        rows[0].policy_b
    );
    out.push_str("| scene | domain | pairs | mean sigma A - B | ratio A / B | first visit A - B (s) | ratio A / B |\n");
    out.push_str("|---|---|---|---|---|---|---|\n");
    for r in &rows {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {:+.3} [{:+.3}, {:+.3}] | {:.3} [{:.3}, {:.3}] | {:+.1} [{:+.1}, {:+.1}] | {:.3} [{:.3}, {:.3}] |",
            r.cell.scene,
            r.cell.domain,
            r.pairs,
            r.sigma_diff.mean,
            r.sigma_diff.mean - r.sigma_diff.ci95,
            r.sigma_diff.mean + r.sigma_diff.ci95,
            r.sigma_ratio,
            r.sigma_ratio_ci95.0,
            r.sigma_ratio_ci95.1,
            r.first_visit_diff_s.mean,
            r.first_visit_diff_s.mean - r.first_visit_diff_s.ci95,
            r.first_visit_diff_s.mean + r.first_visit_diff_s.ci95,
            r.first_visit_ratio,
            r.first_visit_ratio_ci95.0,
            r.first_visit_ratio_ci95.1
        );
    }
    Ok(out)
}
