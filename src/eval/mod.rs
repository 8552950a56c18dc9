//! Running policies in the environment and summarising what happened: single episodes, and
//! the paper's evaluation (trials in parallel over scene x domain cells, Table I, Fig. 3).

pub mod compare;
pub mod harness;
pub mod plots;
pub mod report;
pub mod stats;
pub mod team;

use std::fmt;

use crate::agents::Policy;
use crate::error::Result;
use crate::task::{Action, MonitoringEnv, StepResult};

/// Mean sigma_i over the horizon: the steps taken, plus, after a lost vehicle, the steps it
/// did not live to take, in which every sigma_i grows by lambda dt per step from its last value.
fn mean_sigma_to_horizon(
    env: &MonitoringEnv,
    stats: &crate::task::EpisodeStats,
    ending: &Ending,
) -> Vec<f64> {
    let task = &env.scene().task;
    let horizon = task.horizon_steps;
    let Some(targets) = env
        .targets()
        .filter(|_| ending.is_lost() && stats.steps < horizon)
    else {
        return stats.mean_sigma();
    };
    let growth = (task.sigma_growth_per_s * task.control_dt_s()) as f64;
    let missed = (horizon - stats.steps) as f64;
    stats
        .sigma_sum
        .iter()
        .zip(&targets.sigma)
        .map(|(sum, &last)| {
            // sum over k = 1..=missed of (last + growth k)
            let unmonitored = missed * last as f64 + growth * missed * (missed + 1.0) / 2.0;
            (sum + unmonitored) / horizon as f64
        })
        .collect()
}

/// How an episode ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Ending {
    /// The horizon (or the step limit) was reached.
    Truncated,
    /// The vehicle touched a wall, the floor or an obstacle.
    Collision,
    /// The physics blew up; the message says how.
    Error(String),
    /// Stopped by the caller's step limit before the horizon.
    StepLimit,
}

impl Ending {
    /// The vehicle was lost before the horizon (a collision or a physics failure): its
    /// statistics run on to T as if it had stayed away (the horizon rule).
    pub fn is_lost(&self) -> bool {
        matches!(self, Ending::Collision | Ending::Error(_))
    }
}

/// One episode, summarised.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeSummary {
    pub scene: String,
    pub domain: String,
    pub policy: String,
    pub seed: u64,
    pub steps: u32,
    pub time_s: f64,
    pub collisions: u32,
    pub total_reward: f64,
    /// Mean sigma_i over the horizon T. An episode that ended early because the vehicle was
    /// lost (a collision, a physics failure) counts its targets' uncertainty as growing
    /// unchecked from their values at the end until T: losing the vehicle is not a way to
    /// stop the clock.
    pub mean_sigma: Vec<f64>,
    /// Time to first visit per target (s); None if never visited.
    pub first_visit_s: Vec<Option<f64>>,
    pub visits: Vec<u32>,
    /// Longest time without a visit per target (s); for a lost vehicle, counted to T.
    pub max_revisit_s: Vec<f64>,
    /// The control steps this episode's statistics stand for: the horizon T, also for a vehicle
    /// lost before it (so a target it never reached counts as unvisited until T, as in the
    /// sigma rule); the steps it ran when a step limit cut it.
    pub horizon_steps: u32,
    pub ending: Ending,
    /// In a scene with a water level: surface crossings of the vehicle's centre and the time
    /// (s) its hull spent partly immersed; None in a one-medium scene.
    pub crossings: Option<(u32, f64)>,
}

/// Runs one episode from `reset(seed)` until it ends or `max_steps` control steps have passed.
pub fn run_episode(
    env: &mut MonitoringEnv,
    policy: &mut dyn Policy,
    seed: u64,
    max_steps: Option<u32>,
) -> Result<EpisodeSummary> {
    run_episode_observed(env, policy, seed, max_steps, &mut NoObserver)
}

/// Watches an episode as [`run_episode_observed`] runs it (traces, telemetry, frames).
pub trait EpisodeObserver {
    /// Right after `env.reset`.
    fn on_reset(&mut self, _env: &MonitoringEnv) {}
    /// After every step, with the action that was taken.
    fn on_step(&mut self, env: &MonitoringEnv, action: &Action, result: &StepResult);
    /// Once, after the last step (whatever ended the episode).
    fn on_end(&mut self, _env: &MonitoringEnv) {}
}

/// Observes nothing.
pub struct NoObserver;

impl EpisodeObserver for NoObserver {
    fn on_step(&mut self, _: &MonitoringEnv, _: &Action, _: &StepResult) {}
}

/// A closure observes the steps.
impl<F: FnMut(&MonitoringEnv, &StepResult)> EpisodeObserver for F {
    fn on_step(&mut self, env: &MonitoringEnv, _action: &Action, result: &StepResult) {
        self(env, result)
    }
}

/// [`run_episode`], with `observer` told of the reset, every step and the end.
pub fn run_episode_observed(
    env: &mut MonitoringEnv,
    policy: &mut dyn Policy,
    seed: u64,
    max_steps: Option<u32>,
    observer: &mut dyn EpisodeObserver,
) -> Result<EpisodeSummary> {
    let mut observation = env.reset(seed);
    policy.prepare(env.scene(), env.vehicle())?;
    policy.reset(seed);
    observer.on_reset(env);
    let limit = max_steps.unwrap_or(u32::MAX);
    let mut ending = Ending::StepLimit;
    for _ in 0..limit {
        let action = policy.act_privileged(&observation, env);
        let result = env.step(action)?;
        observer.on_step(env, &action, &result);
        if let Some(end) = ending_of(&result) {
            ending = end;
            break;
        }
        observation = result.observation;
    }
    observer.on_end(env);
    Ok(EpisodeSummary::of(env, policy.name(), seed, ending))
}

/// How a step ended the episode, if it did.
fn ending_of(result: &StepResult) -> Option<Ending> {
    if let Some(e) = &result.info.error {
        Some(Ending::Error(e.clone()))
    } else if result.info.collided {
        Some(Ending::Collision)
    } else if result.truncated {
        Some(Ending::Truncated)
    } else {
        None
    }
}

impl EpisodeSummary {
    /// The summary of `env`'s episode (reset with `seed`), ended by `ending`.
    fn of(env: &MonitoringEnv, policy: &str, seed: u64, ending: Ending) -> EpisodeSummary {
        let stats = env
            .stats()
            .cloned()
            .unwrap_or_else(|| crate::task::EpisodeStats::new(env.scene().targets.count));
        let task = &env.scene().task;
        let horizon_steps = if ending.is_lost() {
            stats.steps.max(task.horizon_steps)
        } else {
            stats.steps
        };
        let horizon_s = horizon_steps as f64 * task.control_dt_s() as f64;
        let max_revisit_s = stats
            .max_revisit_s
            .iter()
            .zip(&stats.last_reset_s)
            .map(|(&longest, &last)| longest.max(horizon_s - last))
            .collect();
        EpisodeSummary {
            scene: env.scene().name.clone(),
            domain: env.domain().to_string(),
            policy: policy.to_string(),
            seed,
            steps: stats.steps,
            time_s: stats.time_s,
            collisions: stats.collisions,
            total_reward: stats.total_reward,
            mean_sigma: mean_sigma_to_horizon(env, &stats, &ending),
            first_visit_s: stats.first_visit_s.clone(),
            visits: stats.visits.clone(),
            max_revisit_s,
            horizon_steps,
            ending,
            crossings: env
                .scene()
                .tank
                .water_level_m
                .map(|_| (stats.crossings, stats.crossing_time_s)),
        }
    }
}

impl fmt::Display for EpisodeSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let ending = match &self.ending {
            Ending::Truncated => "horizon reached (truncated)".to_string(),
            Ending::Collision => "collision (terminated)".to_string(),
            Ending::Error(e) => format!("error: {e}"),
            Ending::StepLimit => "step limit reached".to_string(),
        };
        writeln!(
            f,
            "episode: scene {} | domain {} | policy {} | seed {}",
            self.scene, self.domain, self.policy, self.seed
        )?;
        writeln!(
            f,
            "  steps {} ({:.1} s simulated) | collisions {} | return {:.2} | ended: {ending}",
            self.steps, self.time_s, self.collisions, self.total_reward
        )?;
        writeln!(
            f,
            "  target | mean sigma | first visit (s) | visits | max revisit (s)"
        )?;
        for i in 0..self.mean_sigma.len() {
            let first = self.first_visit_s[i]
                .map(|t| format!("{t:.1}"))
                .unwrap_or_else(|| "never".into());
            writeln!(
                f,
                "  {:>6} | {:>10.4} | {:>15} | {:>6} | {:>15.1}",
                i + 1,
                self.mean_sigma[i],
                first,
                self.visits[i],
                self.max_revisit_s[i]
            )?;
        }
        Ok(())
    }
}

/// What [`evaluate`] produced.
#[derive(Clone, Debug, Default)]
pub struct EvalOutput {
    pub records: Vec<harness::TrialRecord>,
    pub cells: Vec<report::CellSummary>,
    /// The Markdown table (also in `table.md`).
    pub table_md: String,
    /// Every file written, inside the output folder.
    pub files: Vec<std::path::PathBuf>,
}

/// Runs an evaluation and writes its results into `out_dir`: `trials.csv`, `summary.csv`,
/// `table.md`, and per cell the uncertainty plot and top view of its median trial.
///
/// Everything is written into a temporary folder beside `out_dir` that is renamed into place
/// at the end, so an interrupted run leaves no half-written results. A folder that already
/// holds results is refused unless `force`.
pub fn evaluate(
    spec: &harness::EvalSpec,
    vehicle: &crate::physics::VehicleParams,
    make_policy: &harness::PolicyFactory<'_>,
    out_dir: &std::path::Path,
    force: bool,
    on_trial: &(dyn Fn(&harness::TrialRecord) + Sync),
    cancel: &std::sync::atomic::AtomicBool,
) -> Result<EvalOutput> {
    check_out_dir(out_dir, force)?;
    let records = harness::run_trials(spec, vehicle, make_policy, on_trial, cancel)?;
    write_results(spec, records, out_dir, &mut |scene, domain, seed| {
        let mut policy = make_policy(scene)?;
        harness::trace_trial(scene, domain, vehicle, policy.as_mut(), seed)
    })
}

/// [`evaluate`] for a policy that acts for every trial at once ([`BatchPolicy`]): the same
/// trials, seeds, records and files. `spec.policy` names it in the results.
///
/// [`BatchPolicy`]: crate::agents::BatchPolicy
pub fn evaluate_batched(
    spec: &harness::EvalSpec,
    vehicle: &crate::physics::VehicleParams,
    policy: &mut dyn crate::agents::BatchPolicy,
    out_dir: &std::path::Path,
    force: bool,
    on_trial: &(dyn Fn(&harness::TrialRecord) + Sync),
    cancel: &std::sync::atomic::AtomicBool,
) -> Result<EvalOutput> {
    check_out_dir(out_dir, force)?;
    let records = harness::run_trials_batched(spec, vehicle, policy, on_trial, cancel)?;
    write_results(spec, records, out_dir, &mut |scene, domain, seed| {
        let mut single = crate::agents::SingleRow {
            policy: &mut *policy,
            task: &scene.task,
            error: None,
        };
        let traced = harness::trace_trial(scene, domain, vehicle, &mut single, seed)?;
        match single.error {
            Some(e) => Err(e),
            None => Ok(traced),
        }
    })
}

/// Refuses an output folder that holds results (unless `force`) or that is not ours.
fn check_out_dir(out_dir: &std::path::Path, force: bool) -> Result<()> {
    use crate::error::Error;
    if out_dir.join("trials.csv").exists() {
        if !force {
            return Err(Error::State(format!(
                "{} already holds results (trials.csv); pass --force to replace them",
                out_dir.display()
            )));
        }
    } else if out_dir.is_file() || std::fs::read_dir(out_dir).is_ok_and(|mut d| d.next().is_some())
    {
        // Never replace a folder that is not ours, even with --force.
        return Err(Error::State(format!(
            "{} exists and is not an evaluation folder (no trials.csv); choose another --out",
            out_dir.display()
        )));
    }
    Ok(())
}

/// A rerun of one trial (scene with the spec's horizon, domain, seed) with its trace.
type TraceTrial<'a> = dyn FnMut(
        &crate::scene::Scene,
        crate::scene::Domain,
        u64,
    ) -> Result<(EpisodeSummary, harness::Trace)>
    + 'a;

/// Writes the results of `records` into `out_dir` (see [`evaluate`]); `trace` reruns a
/// cell's median trial for its plots.
fn write_results(
    spec: &harness::EvalSpec,
    records: Vec<harness::TrialRecord>,
    out_dir: &std::path::Path,
    trace: &mut TraceTrial<'_>,
) -> Result<EvalOutput> {
    use crate::error::Error;
    let io_err = |path: &std::path::Path, source| Error::Io {
        path: path.to_path_buf(),
        action: "write results in",
        source,
    };
    let dt_s = spec
        .scenes
        .first()
        .map_or(0.1, |s| s.task.control_dt_s() as f64);
    let cells = report::summarise(&records, dt_s);
    let title = format!(
        "{} over {} trials, T = {} steps, seed {}",
        spec.policy, spec.trials, spec.horizon_steps, spec.seed
    );
    let table_md = report::table_md(&cells, &title);

    let name = out_dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "results".into());
    let parent = out_dir
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(std::path::Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| io_err(parent, e))?;
    let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
    if staging.exists() {
        std::fs::remove_dir_all(&staging).map_err(|e| io_err(&staging, e))?;
    }
    std::fs::create_dir_all(&staging).map_err(|e| io_err(&staging, e))?;
    let written = (|| -> Result<Vec<String>> {
        let mut files = vec![
            "trials.csv".to_string(),
            "summary.csv".into(),
            "table.md".into(),
        ];
        report::write_text(&staging, "trials.csv", &report::trials_csv(&records)?)?;
        report::write_text(&staging, "summary.csv", &report::summary_csv(&cells)?)?;
        report::write_text(&staging, "table.md", &table_md)?;
        for cell in &cells {
            let scene = spec
                .scenes
                .iter()
                .find(|s| s.name == cell.cell.scene)
                .map(|s| harness::with_horizon(s, spec.horizon_steps))
                .ok_or_else(|| Error::State(format!("scene {} vanished", cell.cell.scene)))?;
            // The median trial by mean sigma stands for the cell.
            let mut rs: Vec<&harness::TrialRecord> =
                records.iter().filter(|r| r.cell() == cell.cell).collect();
            rs.sort_by(|a, b| report::trial_sigma(a).total_cmp(&report::trial_sigma(b)));
            let Some(median) = rs.get(rs.len() / 2) else {
                continue;
            };
            let (_, median_trace) = trace(&scene, cell.cell.domain, median.seed)?;
            let stem = format!("{}_{}", cell.cell.scene, cell.cell.domain);
            let label = format!(
                "{} {} {}, trial {} (median mean sigma {:.3})",
                report::model_label(&spec.policy),
                cell.cell.scene,
                cell.cell.domain,
                median.trial,
                report::trial_sigma(median)
            );
            plots::uncertainty_png(
                &staging.join(format!("uncertainty_{stem}.png")),
                &label,
                &median_trace,
            )?;
            plots::top_view_png(
                &staging.join(format!("topview_{stem}.png")),
                &label,
                &scene,
                &median_trace,
            )?;
            files.push(format!("uncertainty_{stem}.png"));
            files.push(format!("topview_{stem}.png"));
        }
        Ok(files)
    })();
    let files = match written {
        Ok(f) => f,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&staging);
            return Err(e);
        }
    };
    // Swap the finished folder into place.
    if out_dir.exists() {
        std::fs::remove_dir_all(out_dir).map_err(|e| io_err(out_dir, e))?;
    }
    std::fs::rename(&staging, out_dir).map_err(|e| io_err(out_dir, e))?;
    Ok(EvalOutput {
        records,
        cells,
        table_md,
        files: files.into_iter().map(|f| out_dir.join(f)).collect(),
    })
}
