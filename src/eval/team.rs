//! Table I per team size: `huauv eval --vehicles 1,2,3` runs the paired trials of every cell
//! with teams of each size ([`crate::team::TeamEnv`], [`crate::agents::team::TeamPolicy`]) and
//! writes `team_trials.csv` (one row per trial), `team_summary.csv` and `team_table.md` (one
//! row per cell and size: the team's mean uncertainty, its largest, the longest time a target
//! went unwatched, and the share of trials in which a vehicle collided). Trial k of every
//! cell and size has the seed of trial k of `huauv eval`, so a team of one is the single
//! vehicle's trial (the same mean sigma, bit for bit).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use serde::Serialize;

use super::harness::{EvalSpec, trial_seed, with_horizon};
use super::stats::Summary;
use crate::agents::team::TeamPolicy;
use crate::csv_io::Fixed;
use crate::error::{Error, Result};
use crate::physics::VehicleParams;
use crate::scene::Domain;
use crate::team::TeamEnv;

/// Where a team's vehicles start.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TeamStarts {
    /// All in the cell's domain.
    #[default]
    Same,
    /// Vehicle k in the cell's domain when k is even, in the other when k is odd: in a scene
    /// with a water level, one above the surface and one below. The cell reads `air+water`
    /// (or `water+air`).
    Alternate,
}

impl std::str::FromStr for TeamStarts {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim() {
            "same" => Ok(TeamStarts::Same),
            "alternate" => Ok(TeamStarts::Alternate),
            other => Err(Error::Unknown {
                kind: "team starts",
                name: other.into(),
                expected: "same, alternate".into(),
            }),
        }
    }
}

impl TeamStarts {
    /// The start domain of each of `n` vehicles in a cell of `domain`.
    pub fn domains(self, domain: Domain, n: usize) -> Vec<Domain> {
        let other = match domain {
            Domain::Air => Domain::Water,
            Domain::Water => Domain::Air,
        };
        (0..n)
            .map(|k| match self {
                TeamStarts::Alternate if k % 2 == 1 => other,
                _ => domain,
            })
            .collect()
    }

    /// The cell's name in the files: the domain, or both in the vehicles' order.
    pub fn label(self, domain: Domain) -> String {
        match self {
            TeamStarts::Same => domain.as_str().to_string(),
            TeamStarts::Alternate => {
                let d = self.domains(domain, 2);
                format!("{}+{}", d[0].as_str(), d[1].as_str())
            }
        }
    }
}

/// One team trial's outcome (a row of `team_trials.csv`).
#[derive(Clone, Debug, PartialEq)]
pub struct TeamTrialRecord {
    pub policy: String,
    pub scene: String,
    /// Vehicle 0's start domain (the others' follow `starts`).
    pub domain: Domain,
    pub starts: TeamStarts,
    pub vehicles: u32,
    pub trial: u32,
    pub seed: u64,
    pub steps: u32,
    /// Vehicles that collided.
    pub collisions: u32,
    pub mean_sigma: f64,
    pub max_sigma: f64,
    pub longest_gap_s: f64,
    /// Visits to the targets by any vehicle.
    pub visits: u32,
}

#[derive(Serialize)]
struct TrialRow<'a> {
    policy: &'a str,
    scene: &'a str,
    domain: String,
    vehicles: u32,
    trial: u32,
    seed: u64,
    steps: u32,
    collisions: u32,
    mean_sigma: Fixed<6>,
    max_sigma: Fixed<6>,
    longest_gap_s: Fixed<2>,
    visits: u32,
}

const TRIAL_HEADER: [&str; 12] = [
    "policy",
    "scene",
    "domain",
    "vehicles",
    "trial",
    "seed",
    "steps",
    "collisions",
    "mean_sigma",
    "max_sigma",
    "longest_unwatched_s",
    "visits",
];

/// One cell and team size over its trials.
#[derive(Clone, Debug, PartialEq)]
pub struct TeamCellSummary {
    pub scene: String,
    pub domain: Domain,
    pub starts: TeamStarts,
    pub vehicles: u32,
    pub mean_sigma: Summary,
    pub max_sigma: Summary,
    pub longest_gap_s: Summary,
    /// Trials in which a vehicle collided.
    pub trials_with_collision: u32,
    pub trials: u32,
}

#[derive(Serialize)]
struct SummaryRow<'a> {
    policy: &'a str,
    scene: &'a str,
    domain: String,
    vehicles: u32,
    trials: u32,
    mean_sigma: Fixed<4>,
    mean_sigma_ci95: Fixed<4>,
    max_sigma: Fixed<4>,
    max_sigma_ci95: Fixed<4>,
    longest_gap_s: Fixed<1>,
    longest_gap_ci95_s: Fixed<1>,
    trials_with_collision: u32,
}

const SUMMARY_HEADER: [&str; 12] = [
    "policy",
    "scene",
    "domain",
    "vehicles",
    "trials",
    "mean_sigma",
    "mean_sigma_ci95",
    "max_sigma",
    "max_sigma_ci95",
    "longest_unwatched_s",
    "longest_unwatched_ci95_s",
    "trials_with_collision",
];

/// Runs one team trial of `vehicles` vehicles: the scene with the spec's horizon, `seed`.
pub fn run_team_trial(
    spec: &EvalSpec,
    scene: &crate::scene::Scene,
    domain: Domain,
    vehicle: &VehicleParams,
    vehicles: u32,
    starts: TeamStarts,
    trial: u32,
) -> Result<TeamTrialRecord> {
    let mut scene = with_horizon(scene, spec.horizon_steps);
    scene.task.vehicles = vehicles;
    let seed = trial_seed(spec.seed, trial);
    let domains = starts.domains(domain, vehicles as usize);
    let mut team = TeamEnv::with_domains(scene.clone(), &domains, vehicle.clone())?;
    let mut policy = TeamPolicy::by_name(&spec.policy, &scene.task, vehicles as usize)?;
    policy.prepare(&scene, vehicle)?;
    policy.reset(seed);
    let mut observations = team.reset(seed);
    loop {
        let actions = policy.act(&observations, &team);
        if let Some(a) = actions
            .iter()
            .find(|a| !(a.v_m_s.is_finite() && a.w_rad_s.is_finite() && a.climb_m_s.is_finite()))
        {
            return Err(Error::Action(format!(
                "policy {} returned a non-finite action ({a:?}) for trial {trial} of {} {domain}",
                spec.policy, scene.name
            )));
        }
        let step = team.step(&actions)?;
        for (k, r) in step.results.into_iter().enumerate() {
            if let Some(r) = r {
                if let Some(error) = r.info.error {
                    return Err(Error::State(format!(
                        "trial {trial} of {} {domain}, vehicle {k}: {error}",
                        scene.name
                    )));
                }
                observations[k] = r.observation;
            }
        }
        if step.done {
            break;
        }
    }
    let stats = team.stats().expect("the team was reset");
    Ok(TeamTrialRecord {
        policy: spec.policy.clone(),
        scene: scene.name.clone(),
        domain,
        starts,
        vehicles,
        trial,
        seed,
        steps: stats.steps,
        collisions: stats.collided.iter().filter(|c| **c).count() as u32,
        mean_sigma: stats.mean_sigma(),
        max_sigma: stats.max_sigma as f64,
        longest_gap_s: stats.longest_gap_s(),
        visits: stats.visits.iter().sum(),
    })
}

/// Every cell's trials with teams of each of `team_sizes`, on `spec.threads` threads (0: one
/// per core), in (scene, domain, size, trial) order; `on_trial` sees each as it ends.
pub fn run_team_trials(
    spec: &EvalSpec,
    vehicle: &VehicleParams,
    team_sizes: &[u32],
    starts: TeamStarts,
    on_trial: &(dyn Fn(&TeamTrialRecord) + Sync),
    cancel: &AtomicBool,
) -> Result<Vec<TeamTrialRecord>> {
    let mut jobs = Vec::new();
    for scene in &spec.scenes {
        for &domain in &spec.domains {
            for &n in team_sizes {
                for trial in 0..spec.trials {
                    jobs.push((scene, domain, n, trial));
                }
            }
        }
    }
    let threads = if spec.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        spec.threads
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::State(format!("cannot start {threads} worker threads: {e}")))?;
    use rayon::prelude::*;
    let results: Vec<Result<TeamTrialRecord>> = pool.install(|| {
        jobs.par_iter()
            .map(|&(scene, domain, n, trial)| {
                if cancel.load(Ordering::Relaxed) {
                    return Err(Error::State(
                        "evaluation interrupted; nothing was written".into(),
                    ));
                }
                let record = run_team_trial(spec, scene, domain, vehicle, n, starts, trial)?;
                on_trial(&record);
                Ok(record)
            })
            .collect()
    });
    results.into_iter().collect()
}

/// The summaries of `records`, one per (scene, domain, size) in their order.
pub fn summarize(records: &[TeamTrialRecord]) -> Vec<TeamCellSummary> {
    let mut keys: Vec<(String, Domain, TeamStarts, u32)> = Vec::new();
    for r in records {
        let key = (r.scene.clone(), r.domain, r.starts, r.vehicles);
        if !keys.contains(&key) {
            keys.push(key);
        }
    }
    keys.into_iter()
        .map(|(scene, domain, starts, vehicles)| {
            let rs: Vec<&TeamTrialRecord> = records
                .iter()
                .filter(|r| {
                    r.scene == scene
                        && r.domain == domain
                        && r.starts == starts
                        && r.vehicles == vehicles
                })
                .collect();
            let of = |f: fn(&TeamTrialRecord) -> f64| {
                Summary::of(&rs.iter().map(|r| f(r)).collect::<Vec<_>>())
            };
            TeamCellSummary {
                mean_sigma: of(|r| r.mean_sigma),
                max_sigma: of(|r| r.max_sigma),
                longest_gap_s: of(|r| r.longest_gap_s),
                trials_with_collision: rs.iter().filter(|r| r.collisions > 0).count() as u32,
                trials: rs.len() as u32,
                scene,
                domain,
                starts,
                vehicles,
            }
        })
        .collect()
}

/// The Markdown table of `summaries`.
pub fn table_md(policy: &str, summaries: &[TeamCellSummary]) -> String {
    let mut out = format!(
        "Teams of `{policy}`: the team's uncertainty (mean over targets and steps, and its \
         largest), the longest time a target went unwatched, and the trials in which a \
         vehicle collided (mean [95 % CI half width] over the trials).\n\n\
         | scene | domain | vehicles | mean sigma | max sigma | longest unwatched (s) | trials with a collision |\n\
         |---|---|---|---|---|---|---|\n"
    );
    for s in summaries {
        out.push_str(&format!(
            "| {} | {} | {} | {:.4} [{:.4}] | {:.3} [{:.3}] | {:.1} [{:.1}] | {} of {} |\n",
            s.scene,
            s.starts.label(s.domain),
            s.vehicles,
            s.mean_sigma.mean,
            s.mean_sigma.ci95,
            s.max_sigma.mean,
            s.max_sigma.ci95,
            s.longest_gap_s.mean,
            s.longest_gap_s.ci95,
            s.trials_with_collision,
            s.trials
        ));
    }
    out
}

/// Runs the team trials and writes `team_trials.csv`, `team_summary.csv` and `team_table.md`
/// into `out_dir` (refusing a folder of other results unless `force`); returns the table and
/// the files.
pub fn evaluate_teams(
    spec: &EvalSpec,
    vehicle: &VehicleParams,
    team_sizes: &[u32],
    starts: TeamStarts,
    out_dir: &Path,
    force: bool,
    on_trial: &(dyn Fn(&TeamTrialRecord) + Sync),
    cancel: &AtomicBool,
) -> Result<(String, Vec<PathBuf>)> {
    if team_sizes.is_empty() || team_sizes.iter().any(|&n| n == 0) {
        return Err(Error::State(
            "--vehicles: give team sizes of at least 1".into(),
        ));
    }
    if out_dir.join("team_trials.csv").exists() && !force {
        return Err(Error::State(format!(
            "{} already holds team results (team_trials.csv); pass --force to replace them",
            out_dir.display()
        )));
    }
    // The policy resolves for every size before any trial runs.
    for &n in team_sizes {
        TeamPolicy::by_name(&spec.policy, &spec.scenes[0].task, n as usize)?;
    }
    let records = run_team_trials(spec, vehicle, team_sizes, starts, on_trial, cancel)?;
    std::fs::create_dir_all(out_dir).map_err(|source| Error::Io {
        path: out_dir.to_path_buf(),
        action: "create folder",
        source,
    })?;
    let trials_path = out_dir.join("team_trials.csv");
    crate::csv_io::write_atomically(
        &trials_path,
        &TRIAL_HEADER,
        records.iter().map(|r| TrialRow {
            policy: &r.policy,
            scene: &r.scene,
            domain: r.starts.label(r.domain),
            vehicles: r.vehicles,
            trial: r.trial,
            seed: r.seed,
            steps: r.steps,
            collisions: r.collisions,
            mean_sigma: Fixed(r.mean_sigma),
            max_sigma: Fixed(r.max_sigma),
            longest_gap_s: Fixed(r.longest_gap_s),
            visits: r.visits,
        }),
    )?;
    let summaries = summarize(&records);
    let summary_path = out_dir.join("team_summary.csv");
    crate::csv_io::write_atomically(
        &summary_path,
        &SUMMARY_HEADER,
        summaries.iter().map(|s| SummaryRow {
            policy: &spec.policy,
            scene: &s.scene,
            domain: s.starts.label(s.domain),
            vehicles: s.vehicles,
            trials: s.trials,
            mean_sigma: Fixed(s.mean_sigma.mean),
            mean_sigma_ci95: Fixed(s.mean_sigma.ci95),
            max_sigma: Fixed(s.max_sigma.mean),
            max_sigma_ci95: Fixed(s.max_sigma.ci95),
            longest_gap_s: Fixed(s.longest_gap_s.mean),
            longest_gap_ci95_s: Fixed(s.longest_gap_s.ci95),
            trials_with_collision: s.trials_with_collision,
        }),
    )?;
    let table = table_md(&spec.policy, &summaries);
    let table_path = out_dir.join("team_table.md");
    crate::config::write_atomically(&table_path, |tmp| std::fs::write(tmp, &table))?;
    Ok((table, vec![trials_path, summary_path, table_path]))
}
