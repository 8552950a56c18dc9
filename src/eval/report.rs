//! What an evaluation writes: `trials.csv`, `summary.csv`, `table.md` (the paper's Table I
//! layout plus what the paper leaves out), all atomically.

use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::harness::{Cell, TrialRecord};
use super::stats::{Summary, wilson95};
use crate::config::write_atomically;
use crate::csv_io::{self, Fixed, Shortest, Style, Table, ZeroOne};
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

/// A row of `trials.csv` as written: the per-target columns come in four groups (first visit,
/// mean sigma, longest revisit gap, visits), each with one column per target.
#[derive(Serialize)]
struct TrialRowOut<'a> {
    policy: &'a str,
    scene: &'a str,
    domain: Shortest<Domain>,
    trial: u32,
    seed: u64,
    steps: u32,
    collided: ZeroOne,
    ending: &'a str,
    horizon_steps: u32,
    /// Only in an evaluation with a crossing scene: surface crossings and the time spent
    /// crossing (s); empty for a one-medium cell's trials there.
    #[serde(skip_serializing_if = "Option::is_none")]
    crossing_columns: Option<(Option<u32>, Option<Fixed<3>>)>,
    /// Empty for a target never visited.
    first_visit_s: Vec<Option<Fixed<3>>>,
    mean_sigma: Vec<Fixed<6>>,
    max_revisit_s: Vec<Fixed<3>>,
    visits: &'a [u32],
}

impl<'a> TrialRowOut<'a> {
    /// The row of `r`; with `crossing_columns`, the two crossing columns too.
    fn of(r: &'a TrialRecord, crossing_columns: bool) -> Self {
        TrialRowOut {
            crossing_columns: crossing_columns.then(|| match r.crossings {
                Some((n, t)) => (Some(n), Some(Fixed(t))),
                None => (None, None),
            }),
            policy: &r.policy,
            scene: &r.scene,
            domain: Shortest(r.domain),
            trial: r.trial,
            seed: r.seed,
            steps: r.steps,
            collided: ZeroOne(r.collided),
            ending: &r.ending,
            horizon_steps: r.horizon_steps,
            first_visit_s: r.first_visit_s.iter().map(|v| v.map(Fixed)).collect(),
            mean_sigma: r.mean_sigma.iter().map(|&v| Fixed(v)).collect(),
            max_revisit_s: r.max_revisit_s.iter().map(|&v| Fixed(v)).collect(),
            visits: &r.visits,
        }
    }
}

/// The two columns an evaluation with a crossing scene adds after `horizon_steps`.
const CROSSING_COLUMNS: [&str; 2] = ["crossings", "crossing_time_s"];

/// The header of `trials.csv` for `n` targets, with or without the crossing columns.
fn trials_header(n: usize, crossing_columns: bool) -> Vec<String> {
    let mut header: Vec<String> = FIXED_COLUMNS.iter().map(|c| c.to_string()).collect();
    if crossing_columns {
        header.extend(CROSSING_COLUMNS.iter().map(|c| c.to_string()));
    }
    for (name, unit) in [
        ("first_visit", "_s"),
        ("mean_sigma", ""),
        ("max_revisit", "_s"),
        ("visits", ""),
    ] {
        header.extend((1..=n).map(|i| format!("{name}_{i}{unit}")));
    }
    header
}

/// `trials.csv`: one row per trial. An evaluation with a crossing scene (a water level) also
/// has `crossings` and `crossing_time_s` after `horizon_steps`; one without has the columns
/// it always had, so its files stay the same.
pub fn trials_csv(records: &[TrialRecord]) -> Result<String> {
    let n = records.first().map_or(0, |r| r.mean_sigma.len());
    let crossing_columns = records.iter().any(|r| r.crossings.is_some());
    csv_io::to_text(
        &trials_header(n, crossing_columns),
        records.iter().map(|r| TrialRowOut::of(r, crossing_columns)),
    )
}

/// Reads a `trials.csv` written by [`trials_csv`]; errors name the file and line.
pub fn read_trials_csv(path: &Path) -> Result<Vec<TrialRecord>> {
    let text = crate::config::read_text(path)?;
    parse_trials_csv(&text, &path.display().to_string())
}

/// The columns every `trials.csv` starts with.
#[derive(Deserialize)]
struct TrialColumnsIn {
    policy: String,
    scene: String,
    /// Parsed afterwards (by `Domain`'s `FromStr`), for its error message.
    domain: String,
    trial: u32,
    seed: u64,
    steps: u32,
    collided: u8,
    ending: String,
}

/// A row of `trials.csv` as read (the per-target columns checked afterwards, by group).
#[derive(Deserialize)]
struct TrialRowIn {
    start: TrialColumnsIn,
    horizon_steps: u32,
    per_target: Vec<Option<f64>>,
}

/// A row of a `trials.csv` with the crossing columns.
#[derive(Deserialize)]
struct TrialRowCrossingIn {
    start: TrialColumnsIn,
    horizon_steps: u32,
    crossings: Option<u32>,
    crossing_time_s: Option<f64>,
    per_target: Vec<Option<f64>>,
}

/// A row of a `trials.csv` from before the `horizon_steps` column.
#[derive(Deserialize)]
struct TrialRowBeforeHorizonIn {
    start: TrialColumnsIn,
    per_target: Vec<Option<f64>>,
}

/// [`read_trials_csv`] on text; `origin` names the source in errors.
pub fn parse_trials_csv(text: &str, origin: &str) -> Result<Vec<TrialRecord>> {
    let Some(table) = Table::parse(text, origin, Style::default())? else {
        return Err(Error::Parse {
            origin: origin.to_string(),
            message: "file is empty".into(),
        });
    };
    let cols = table.header();
    if cols.len() < 8 || cols.iter().take(8).ne(FIXED_COLUMNS[..8].iter().copied()) {
        return Err(table.header_error("not a huauv trials.csv header"));
    }
    let has_horizon = cols.get(8) == Some(FIXED_COLUMNS[8]);
    let has_crossings = has_horizon
        && cols.get(9) == Some(CROSSING_COLUMNS[0])
        && cols.get(10) == Some(CROSSING_COLUMNS[1]);
    let fixed = match (has_horizon, has_crossings) {
        (true, true) => 11,
        (true, false) => 9,
        _ => 8,
    };
    let n = (cols.len() - fixed) / 4;
    if n == 0 || fixed + 4 * n != cols.len() {
        return Err(table.header_error("the per-target columns do not come in fours"));
    }
    let mut records = Vec::new();
    for row in table.rows() {
        if row.fields().len() != cols.len() {
            return Err(row.error(format_args!(
                "{} fields, the header has {}",
                row.fields().len(),
                cols.len()
            )));
        }
        let (start, horizon_steps, crossings, per_target) = if has_crossings {
            let r: TrialRowCrossingIn = row.deserialize()?;
            let crossings = match (r.crossings, r.crossing_time_s) {
                (Some(n), Some(t)) => Some((n, t)),
                (None, None) => None,
                _ => {
                    return Err(
                        row.error("crossings and crossing_time_s are both given or both empty")
                    );
                }
            };
            (r.start, Some(r.horizon_steps), crossings, r.per_target)
        } else if has_horizon {
            let r: TrialRowIn = row.deserialize()?;
            (r.start, Some(r.horizon_steps), None, r.per_target)
        } else {
            let r: TrialRowBeforeHorizonIn = row.deserialize()?;
            (r.start, None, None, r.per_target)
        };
        let domain: Domain = start.domain.parse().map_err(|e: Error| row.error(e))?;
        if start.collided > 1 {
            return Err(row.column_error(6, format_args!("`{}` is not 0 or 1", start.collided)));
        }
        // Group g's value for target k, which must be there (only a first visit may be empty).
        let value = |g: usize, k: usize| -> Result<f64> {
            per_target[g * n + k]
                .ok_or_else(|| row.column_error(fixed + g * n + k, "`` is not a number"))
        };
        let visits = |k: usize| -> Result<u32> {
            let v = value(3, k)?;
            if v.fract() != 0.0 || !(0.0..=u32::MAX as f64).contains(&v) {
                let raw = &row.fields()[fixed + 3 * n + k];
                return Err(row.column_error(
                    fixed + 3 * n + k,
                    format_args!("`{raw}` is not a whole number >= 0"),
                ));
            }
            Ok(v as u32)
        };
        records.push(TrialRecord {
            policy: start.policy,
            scene: start.scene,
            domain,
            trial: start.trial,
            seed: start.seed,
            steps: start.steps,
            collided: start.collided == 1,
            ending: start.ending,
            horizon_steps: horizon_steps.unwrap_or(start.steps),
            first_visit_s: per_target[..n].to_vec(),
            mean_sigma: (0..n).map(|k| value(1, k)).collect::<Result<_>>()?,
            max_revisit_s: (0..n).map(|k| value(2, k)).collect::<Result<_>>()?,
            visits: (0..n).map(visits).collect::<Result<_>>()?,
            crossings,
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

/// A row of `summary.csv`.
#[derive(Serialize)]
struct SummaryRowOut<'a> {
    policy: &'a str,
    scene: &'a str,
    domain: Shortest<Domain>,
    trials: usize,
    first_visit_mean_s: Fixed<3>,
    first_visit_std_s: Fixed<3>,
    first_visit_ci95_s: Fixed<3>,
    never_visited: usize,
    /// Per target: mean, ci95.
    sigma: Vec<(Fixed<4>, Fixed<4>)>,
    sigma_mean: Fixed<4>,
    sigma_ci95: Fixed<4>,
    max_revisit_mean_s: Fixed<2>,
    max_revisit_ci95_s: Fixed<2>,
    collision_rate: Fixed<4>,
    collision_ci95_low: Fixed<4>,
    collision_ci95_high: Fixed<4>,
}

impl<'a> From<&'a CellSummary> for SummaryRowOut<'a> {
    fn from(c: &'a CellSummary) -> Self {
        SummaryRowOut {
            policy: &c.policy,
            scene: &c.cell.scene,
            domain: Shortest(c.cell.domain),
            trials: c.trials,
            first_visit_mean_s: Fixed(c.first_visit_s.mean),
            first_visit_std_s: Fixed(c.first_visit_s.std),
            first_visit_ci95_s: Fixed(c.first_visit_s.ci95),
            never_visited: c.never_visited,
            sigma: c
                .sigma
                .iter()
                .map(|s| (Fixed(s.mean), Fixed(s.ci95)))
                .collect(),
            sigma_mean: Fixed(c.sigma_all.mean),
            sigma_ci95: Fixed(c.sigma_all.ci95),
            max_revisit_mean_s: Fixed(c.max_revisit_s.mean),
            max_revisit_ci95_s: Fixed(c.max_revisit_s.ci95),
            collision_rate: Fixed(c.collision_rate()),
            collision_ci95_low: Fixed(c.collision_ci95.0),
            collision_ci95_high: Fixed(c.collision_ci95.1),
        }
    }
}

/// `summary.csv`: one row per cell.
pub fn summary_csv(cells: &[CellSummary]) -> Result<String> {
    let n = cells.first().map_or(0, |c| c.sigma.len());
    let mut header: Vec<String> = [
        "policy",
        "scene",
        "domain",
        "trials",
        "first_visit_mean_s",
        "first_visit_std_s",
        "first_visit_ci95_s",
        "never_visited",
    ]
    .map(String::from)
    .into();
    for i in 1..=n {
        header.push(format!("sigma{i}_mean"));
        header.push(format!("sigma{i}_ci95"));
    }
    header.extend(
        [
            "sigma_mean",
            "sigma_ci95",
            "max_revisit_mean_s",
            "max_revisit_ci95_s",
            "collision_rate",
            "collision_ci95_low",
            "collision_ci95_high",
        ]
        .map(String::from),
    );
    csv_io::to_text(&header, cells.iter().map(SummaryRowOut::from))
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
/// guarded policy (`guarded:NAME`) reads `NAME+GUARD`; an old name (results written before
/// the shipped students were renamed) reads as the new one.
pub fn model_label(policy: &str) -> String {
    if let Some(inner) = policy.strip_prefix(crate::agents::guard::GUARDED_PREFIX) {
        return format!("{}+GUARD", model_label(inner));
    }
    let policy = crate::agents::renamed_policy(policy);
    if policy == "rl" {
        // Named for how it was made: the learner beside the slot's name.
        return format!(
            "RL-{}",
            crate::agents::dsac::shipped_rl_algo().to_uppercase()
        );
    }
    policy.split(':').next().unwrap_or(policy).to_uppercase()
}
