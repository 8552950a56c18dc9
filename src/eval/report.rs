//! What an evaluation writes: `trials.csv`, `summary.csv`, `table.md` (the paper's Table I
//! layout plus what the paper leaves out), all atomically.

use std::fmt::Write as _;
use std::path::Path;

use super::harness::{Cell, TrialRecord};
use super::stats::{Summary, wilson95};
use crate::config::write_atomically;
use crate::error::{Error, Result};
use crate::scene::Domain;

/// The summary of one (policy, scene, domain) cell.
#[derive(Clone, Debug, PartialEq)]
pub struct CellSummary {
    pub policy: String,
    pub cell: Cell,
    pub trials: usize,
    /// Time to first visit over all (trial, target) pairs; a target never visited counts as
    /// the episode's length (censored).
    pub first_visit_s: Summary,
    pub never_visited: usize,
    /// Mean sigma of each target over trials.
    pub sigma: Vec<Summary>,
    /// Mean sigma over targets, per trial, summarised over trials.
    pub sigma_all: Summary,
    /// Largest gap without a visit (over targets), per trial.
    pub max_revisit_s: Summary,
    pub collisions: usize,
    pub collision_ci95: (f64, f64),
}

impl CellSummary {
    pub fn collision_rate(&self) -> f64 {
        self.collisions as f64 / self.trials.max(1) as f64
    }
}

/// Per-trial time to first visit, averaged over targets; a target never visited counts as
/// visited at the horizon (also when the vehicle was lost before it: colliding early must not
/// look like a short wait).
pub fn trial_first_visit_s(r: &TrialRecord, dt_s: f64) -> f64 {
    let t: f64 = censored_first_visits_s(r, dt_s).sum();
    t / r.first_visit_s.len().max(1) as f64
}

/// Each target's time to first visit (s), a target never visited counting as the horizon.
fn censored_first_visits_s(r: &TrialRecord, dt_s: f64) -> impl Iterator<Item = f64> + '_ {
    let horizon_s = r.horizon_steps.max(r.steps) as f64 * dt_s;
    r.first_visit_s.iter().map(move |v| v.unwrap_or(horizon_s))
}

/// Per-trial mean sigma over targets.
pub fn trial_sigma(r: &TrialRecord) -> f64 {
    r.mean_sigma.iter().sum::<f64>() / r.mean_sigma.len().max(1) as f64
}

/// Summaries per cell, in the order cells first appear in `records`.
pub fn summarise(records: &[TrialRecord], dt_s: f64) -> Vec<CellSummary> {
    let mut cells: Vec<(String, Cell)> = Vec::new();
    for r in records {
        let key = (r.policy.clone(), r.cell());
        if !cells.contains(&key) {
            cells.push(key);
        }
    }
    cells
        .into_iter()
        .map(|(policy, cell)| {
            let rs: Vec<&TrialRecord> = records
                .iter()
                .filter(|r| r.policy == policy && r.cell() == cell)
                .collect();
            let n_targets = rs.first().map_or(0, |r| r.mean_sigma.len());
            let firsts: Vec<f64> = rs
                .iter()
                .flat_map(|r| censored_first_visits_s(r, dt_s))
                .collect();
            let never = rs
                .iter()
                .flat_map(|r| r.first_visit_s.iter())
                .filter(|v| v.is_none())
                .count();
            let sigma = (0..n_targets)
                .map(|i| Summary::of(&rs.iter().map(|r| r.mean_sigma[i]).collect::<Vec<_>>()))
                .collect();
            let collisions = rs.iter().filter(|r| r.collided).count();
            CellSummary {
                policy,
                cell,
                trials: rs.len(),
                first_visit_s: Summary::of(&firsts),
                never_visited: never,
                sigma,
                sigma_all: Summary::of(&rs.iter().map(|r| trial_sigma(r)).collect::<Vec<_>>()),
                max_revisit_s: Summary::of(
                    &rs.iter()
                        .map(|r| r.max_revisit_s.iter().cloned().fold(0.0, f64::max))
                        .collect::<Vec<_>>(),
                ),
                collisions,
                collision_ci95: wilson95(collisions, rs.len()),
            }
        })
        .collect()
}

fn opt(v: Option<f64>) -> String {
    v.map(|t| format!("{t:.3}")).unwrap_or_default()
}

/// The columns of `trials.csv` before the per-target ones. Files written before
/// `horizon_steps` existed lack it; they are read with the file's longest trial as T.
const FIXED_COLUMNS: [&str; 9] = [
    "policy",
    "scene",
    "domain",
    "trial",
    "seed",
    "steps",
    "collided",
    "ending",
    "horizon_steps",
];

/// `trials.csv`: one row per trial.
pub fn trials_csv(records: &[TrialRecord]) -> String {
    let n = records.first().map_or(0, |r| r.mean_sigma.len());
    let mut out = String::from(FIXED_COLUMNS.join(","));
    for (name, unit) in [
        ("first_visit", "_s"),
        ("mean_sigma", ""),
        ("max_revisit", "_s"),
        ("visits", ""),
    ] {
        for i in 1..=n {
            let _ = write!(out, ",{name}_{i}{unit}");
        }
    }
    out.push('\n');
    for r in records {
        let _ = write!(
            out,
            "{},{},{},{},{},{},{},{},{}",
            r.policy,
            r.scene,
            r.domain,
            r.trial,
            r.seed,
            r.steps,
            r.collided as u8,
            r.ending,
            r.horizon_steps
        );
        for v in &r.first_visit_s {
            let _ = write!(out, ",{}", opt(*v));
        }
        for v in &r.mean_sigma {
            let _ = write!(out, ",{v:.6}");
        }
        for v in &r.max_revisit_s {
            let _ = write!(out, ",{v:.3}");
        }
        for v in &r.visits {
            let _ = write!(out, ",{v}");
        }
        out.push('\n');
    }
    out
}

/// Reads a `trials.csv` written by [`trials_csv`]; errors name the file and line.
pub fn read_trials_csv(path: &Path) -> Result<Vec<TrialRecord>> {
    let text = crate::config::read_text(path)?;
    parse_trials_csv(&text, &path.display().to_string())
}

/// [`read_trials_csv`] on text; `origin` names the source in errors.
pub fn parse_trials_csv(text: &str, origin: &str) -> Result<Vec<TrialRecord>> {
    let origin = origin.to_string();
    let err = |line: usize, m: String| Error::Parse {
        origin: format!("{origin} line {line}"),
        message: m,
    };
    let mut lines = text.lines().enumerate();
    let Some((_, header)) = lines.next() else {
        return Err(Error::Parse {
            origin,
            message: "file is empty".into(),
        });
    };
    let cols: Vec<&str> = header.split(',').collect();
    if cols.len() < 8 || cols[..8] != FIXED_COLUMNS[..8] {
        return Err(err(1, "not a huauv trials.csv header".into()));
    }
    let has_horizon = cols.get(8) == Some(&FIXED_COLUMNS[8]);
    let fixed = if has_horizon { 9 } else { 8 };
    let n = (cols.len() - fixed) / 4;
    if n == 0 || fixed + 4 * n != cols.len() {
        return Err(err(1, "the per-target columns do not come in fours".into()));
    }
    let mut records = Vec::new();
    for (i, line) in lines {
        let line_no = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != cols.len() {
            return Err(err(
                line_no,
                format!("{} fields, the header has {}", f.len(), cols.len()),
            ));
        }
        let num = |k: usize| -> Result<f64> {
            f[k].parse::<f64>().map_err(|_| {
                err(
                    line_no,
                    format!("column `{}`: `{}` is not a number", cols[k], f[k]),
                )
            })
        };
        let domain: Domain = f[2]
            .parse()
            .map_err(|e: Error| err(line_no, e.to_string()))?;
        let first_visit_s = (0..n)
            .map(|k| {
                if f[fixed + k].is_empty() {
                    Ok(None)
                } else {
                    num(fixed + k).map(Some)
                }
            })
            .collect::<Result<Vec<_>>>()?;
        let steps = num(5)? as u32;
        records.push(TrialRecord {
            policy: f[0].to_string(),
            scene: f[1].to_string(),
            domain,
            trial: num(3)? as u32,
            seed: f[4]
                .parse()
                .map_err(|_| err(line_no, format!("column `seed`: `{}`", f[4])))?,
            steps,
            collided: f[6] == "1",
            ending: f[7].to_string(),
            horizon_steps: if has_horizon { num(8)? as u32 } else { steps },
            first_visit_s,
            mean_sigma: (0..n).map(|k| num(fixed + n + k)).collect::<Result<_>>()?,
            max_revisit_s: (0..n)
                .map(|k| num(fixed + 2 * n + k))
                .collect::<Result<_>>()?,
            visits: (0..n)
                .map(|k| num(fixed + 3 * n + k).map(|v| v as u32))
                .collect::<Result<_>>()?,
        });
    }
    if !has_horizon {
        // An older file: every trial of an evaluation has the same T, which its longest
        // trial reached (a lost vehicle's cannot be recovered otherwise).
        let horizon = records.iter().map(|r| r.steps).max().unwrap_or(0);
        for r in &mut records {
            r.horizon_steps = horizon;
        }
    }
    Ok(records)
}

/// `summary.csv`: one row per cell.
pub fn summary_csv(cells: &[CellSummary]) -> String {
    let n = cells.first().map_or(0, |c| c.sigma.len());
    let mut out = String::from(
        "policy,scene,domain,trials,first_visit_mean_s,first_visit_std_s,first_visit_ci95_s,never_visited",
    );
    for i in 1..=n {
        let _ = write!(out, ",sigma{i}_mean,sigma{i}_ci95");
    }
    out.push_str(",sigma_mean,sigma_ci95,max_revisit_mean_s,max_revisit_ci95_s,collision_rate,collision_ci95_low,collision_ci95_high\n");
    for c in cells {
        let _ = write!(
            out,
            "{},{},{},{},{:.3},{:.3},{:.3},{}",
            c.policy,
            c.cell.scene,
            c.cell.domain,
            c.trials,
            c.first_visit_s.mean,
            c.first_visit_s.std,
            c.first_visit_s.ci95,
            c.never_visited
        );
        for s in &c.sigma {
            let _ = write!(out, ",{:.4},{:.4}", s.mean, s.ci95);
        }
        let _ = writeln!(
            out,
            ",{:.4},{:.4},{:.2},{:.2},{:.4},{:.4},{:.4}",
            c.sigma_all.mean,
            c.sigma_all.ci95,
            c.max_revisit_s.mean,
            c.max_revisit_s.ci95,
            c.collision_rate(),
            c.collision_ci95.0,
            c.collision_ci95.1
        );
    }
    out
}

fn env_label(scene: &str) -> String {
    match scene {
        "env1" => "Env1".into(),
        "env2" => "Env2".into(),
        other => other.into(),
    }
}

/// `table.md`: the paper's Table I layout (one row per policy and scene, air and water side by
/// side), then the details the paper leaves out.
pub fn table_md(cells: &[CellSummary], title: &str) -> String {
    let mut out = format!("# {title}\n\n");
    out.push_str("Time to first visit: mean +- std over trials and targets (s). Mean uncertainty per target over the horizon T (after a collision, the targets' uncertainty grows unchecked until T).\n\n");
    out.push_str(&table_i_md(cells));
    out.push_str(&details_md(cells));
    out
}

/// The paper's Table I: one row per (policy, scene), in the order the cells come.
pub fn table_i_md(cells: &[CellSummary]) -> String {
    table_i_md_with(cells, model_label)
}

/// [`table_i_md`] with each row named by `label(policy)`.
pub fn table_i_md_with(cells: &[CellSummary], label: impl Fn(&str) -> String) -> String {
    let n = cells.first().map_or(0, |c| c.sigma.len());
    let mut out = String::new();
    out.push_str("| Model | t_air (s) | t_water (s) |");
    for d in ["air", "water"] {
        for i in 1..=n {
            let _ = write!(out, " sigma{i} {d} |");
        }
    }
    out.push_str("\n|---|---|---|");
    for _ in 0..2 * n {
        out.push_str("---|");
    }
    out.push('\n');
    let mut rows: Vec<(String, String)> = Vec::new();
    for c in cells {
        let key = (c.policy.clone(), c.cell.scene.clone());
        if !rows.contains(&key) {
            rows.push(key);
        }
    }
    let find = |p: &str, s: &str, d: Domain| {
        cells
            .iter()
            .find(|c| c.policy == p && c.cell.scene == s && c.cell.domain == d)
    };
    for (policy, scene) in &rows {
        let _ = write!(out, "| {} ({}) |", label(policy), env_label(scene));
        for d in Domain::ALL {
            match find(policy, scene, d) {
                Some(c) => {
                    let _ = write!(
                        out,
                        " {:.2} +- {:.2} |",
                        c.first_visit_s.mean, c.first_visit_s.std
                    );
                }
                None => out.push_str(" - |"),
            }
        }
        for d in Domain::ALL {
            for i in 0..n {
                match find(policy, scene, d) {
                    Some(c) => {
                        let _ = write!(out, " {:.3} |", c.sigma[i].mean);
                    }
                    None => out.push_str(" - |"),
                }
            }
        }
        out.push('\n');
    }
    out
}

/// Per cell: mean sigma, longest revisit gap and collision rate with their intervals.
fn details_md(cells: &[CellSummary]) -> String {
    let mut out = String::new();
    out.push_str("\n## Details per cell\n\n");
    out.push_str("| Model | scene | domain | trials | mean sigma [95 % CI] | max revisit (s) [95 % CI] | collision rate [95 % CI] | targets never visited |\n");
    out.push_str("|---|---|---|---|---|---|---|---|\n");
    for c in cells {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {:.3} [{:.3}, {:.3}] | {:.1} [{:.1}, {:.1}] | {:.1} % [{:.1}, {:.1}] | {} of {} |",
            model_label(&c.policy),
            c.cell.scene,
            c.cell.domain,
            c.trials,
            c.sigma_all.mean,
            c.sigma_all.mean - c.sigma_all.ci95,
            c.sigma_all.mean + c.sigma_all.ci95,
            c.max_revisit_s.mean,
            c.max_revisit_s.mean - c.max_revisit_s.ci95,
            c.max_revisit_s.mean + c.max_revisit_s.ci95,
            100.0 * c.collision_rate(),
            100.0 * c.collision_ci95.0,
            100.0 * c.collision_ci95.1,
            c.never_visited,
            c.trials * c.sigma.len()
        );
    }
    out
}

/// Writes `text` to `dir/name` atomically.
pub fn write_text(dir: &Path, name: &str, text: &str) -> Result<()> {
    write_atomically(&dir.join(name), |tmp| std::fs::write(tmp, text))
}

/// A policy's name in tables: upper case, without the path of a `dsac:PATH` policy; a
/// guarded policy (`guarded:NAME`) reads `NAME+GUARD`.
pub fn model_label(policy: &str) -> String {
    if let Some(inner) = policy.strip_prefix(crate::agents::guard::GUARDED_PREFIX) {
        return format!("{}+GUARD", model_label(inner));
    }
    policy.split(':').next().unwrap_or(policy).to_uppercase()
}
