//! `huauv compare A B`: paired differences and ratios between two evaluations, per cell.

use std::fmt::Write as _;
use std::path::Path;

use super::harness::{Cell, TrialRecord};
use super::report::{
    CellSummary, model_label, read_trials_csv, summarise, table_i_md_with, trial_first_visit_s,
    trial_sigma,
};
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

/// `huauv report BASELINE FOLDER...`: the paper's Table I over every folder (rows by scene, the
/// folders in the order given and the baseline last), then per cell the baseline's mean sigma
/// and each folder's paired ratio to it (95 % bootstrap interval) and its collisions. Made
/// from the folders' `trials.csv` alone, so committed result files regenerate it.
pub fn report_dirs<P: AsRef<Path>>(baseline: &Path, folders: &[P], dt_s: f64) -> Result<String> {
    let folders: Vec<&Path> = folders.iter().map(AsRef::as_ref).collect();
    let read = |dir: &Path| read_trials_csv(&dir.join("trials.csv"));
    let base = read(baseline)?;
    let others: Vec<Vec<TrialRecord>> = folders.iter().map(|d| read(d)).collect::<Result<_>>()?;
    // Each folder's label is its policy's; a label already taken (two runs of one policy) gets
    // the folder's name, so no two folders share a row.
    let mut labels: Vec<String> = Vec::new();
    for (dir, records) in std::iter::once(&baseline)
        .chain(&folders)
        .zip(std::iter::once(&base).chain(&others))
    {
        let mut label = model_label(&records.first().map_or(String::new(), |r| r.policy.clone()));
        if labels.contains(&label) {
            let name = dir.file_name().map_or(dir.display().to_string(), |n| {
                n.to_string_lossy().into_owned()
            });
            label = format!("{label} [{name}]");
        }
        labels.push(label);
    }
    let labelled = |records: &[TrialRecord], label: &str| {
        let mut cells = summarise(records, dt_s);
        for c in &mut cells {
            c.policy = label.to_string();
        }
        cells
    };
    let base_label = &labels[0];
    let base_cells = labelled(&base, base_label);
    let other_cells: Vec<Vec<CellSummary>> = others
        .iter()
        .zip(&labels[1..])
        .map(|(r, l)| labelled(r, l))
        .collect();
    let mut scenes: Vec<&str> = Vec::new();
    for c in &base_cells {
        if !scenes.contains(&c.cell.scene.as_str()) {
            scenes.push(&c.cell.scene);
        }
    }
    let mut table_cells = Vec::new();
    for scene in &scenes {
        for cells in other_cells.iter().chain(std::iter::once(&base_cells)) {
            table_cells.extend(cells.iter().filter(|c| c.cell.scene == *scene).cloned());
        }
    }
    let mut out = table_i_md_with(&table_cells, str::to_string);

    let _ = write!(
        out,
        "\n| scene | domain | {base_label} mean sigma | {base_label} collided |"
    );
    for label in &labels[1..] {
        let _ = write!(
            out,
            " {label} / {base_label} [95 % CI] | {label} collided |"
        );
    }
    out.push_str("\n|---|---|---|---|");
    for _ in &labels[1..] {
        out.push_str("---|---|");
    }
    out.push('\n');
    let comparisons: Vec<Vec<CellComparison>> = others
        .iter()
        .map(|r| compare_records(r, &base, dt_s))
        .collect();
    for b in &base_cells {
        let _ = write!(
            out,
            "| {} | {} | {:.3} | {} / {} |",
            b.cell.scene, b.cell.domain, b.sigma_all.mean, b.collisions, b.trials
        );
        for (cells, rows) in other_cells.iter().zip(&comparisons) {
            match (
                rows.iter().find(|r| r.cell == b.cell),
                cells.iter().find(|c| c.cell == b.cell),
            ) {
                (Some(r), Some(c)) => {
                    let _ = write!(
                        out,
                        " {:.3} [{:.3}, {:.3}] | {} / {} |",
                        r.sigma_ratio,
                        r.sigma_ratio_ci95.0,
                        r.sigma_ratio_ci95.1,
                        c.collisions,
                        c.trials
                    );
                }
                _ => out.push_str(" - | - |"),
            }
        }
        out.push('\n');
    }
    Ok(out)
}
