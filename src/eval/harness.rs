//! The evaluation harness: `trials` episodes in every (scene, domain) cell, run in parallel
//! across cores, with trial k of every cell seeded the same for every policy (paired
//! comparisons), and the same command giving the same numbers.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use super::{Ending, EpisodeSummary, run_episode, run_episode_observed};
use crate::agents::Policy;
use crate::error::{Error, Result};
use crate::physics::VehicleParams;
use crate::rng::mix64;
use crate::scene::{Domain, Scene};
use crate::task::{MonitoringEnv, StepResult};

/// What to evaluate.
#[derive(Clone, Debug)]
pub struct EvalSpec {
    /// Policy name as given on the command line (`bug2`, `oracle`, `dsac:runs/NAME`, ...).
    pub policy: String,
    pub scenes: Vec<Scene>,
    pub domains: Vec<Domain>,
    pub trials: u32,
    /// Episode horizon T (control steps); overrides the scenes' own.
    pub horizon_steps: u32,
    pub seed: u64,
    /// Worker threads (0 = one per core).
    pub threads: usize,
}

/// One (scene, domain) cell.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Cell {
    pub scene: String,
    pub domain: Domain,
}

/// One trial's outcome (a row of `trials.csv`).
#[derive(Clone, Debug, PartialEq)]
pub struct TrialRecord {
    pub policy: String,
    pub scene: String,
    pub domain: Domain,
    pub trial: u32,
    pub seed: u64,
    pub steps: u32,
    pub collided: bool,
    pub ending: String,
    /// The steps the trial's statistics stand for ([`EpisodeSummary::horizon_steps`]): T,
    /// also when the vehicle was lost earlier.
    pub horizon_steps: u32,
    /// Time to first visit per target (s); None if never visited.
    pub first_visit_s: Vec<Option<f64>>,
    pub mean_sigma: Vec<f64>,
    /// Longest time without a visit per target (s).
    pub max_revisit_s: Vec<f64>,
    pub visits: Vec<u32>,
    /// In a scene with a water level: surface crossings and the time spent crossing (s)
    /// ([`EpisodeSummary::crossings`]); None in a one-medium scene.
    pub crossings: Option<(u32, f64)>,
}

impl TrialRecord {
    pub fn cell(&self) -> Cell {
        Cell {
            scene: self.scene.clone(),
            domain: self.domain,
        }
    }

    fn from_summary(policy: &str, domain: Domain, trial: u32, s: EpisodeSummary) -> Self {
        let ending = match &s.ending {
            Ending::Truncated => "horizon".to_string(),
            Ending::Collision => "collision".to_string(),
            Ending::Error(_) => "error".to_string(),
            Ending::StepLimit => "step-limit".to_string(),
        };
        TrialRecord {
            policy: policy.to_string(),
            scene: s.scene,
            domain,
            trial,
            seed: s.seed,
            steps: s.steps,
            collided: s.collisions > 0,
            ending,
            horizon_steps: s.horizon_steps,
            first_visit_s: s.first_visit_s,
            mean_sigma: s.mean_sigma,
            max_revisit_s: s.max_revisit_s,
            visits: s.visits,
            crossings: s.crossings,
        }
    }
}

/// The seed of trial `k`: the same in every cell and for every policy, so results pair up.
pub fn trial_seed(base_seed: u64, trial: u32) -> u64 {
    mix64(base_seed ^ mix64(0x7472_6961_6c00_0000 | trial as u64))
}

/// Makes one policy instance for a scene (each worker thread gets its own).
pub type PolicyFactory<'a> = dyn Fn(&Scene) -> Result<Box<dyn Policy>> + Sync + 'a;

/// The scene as evaluated: with the spec's horizon.
pub fn with_horizon(scene: &Scene, horizon_steps: u32) -> Scene {
    let mut s = scene.clone();
    s.task.horizon_steps = horizon_steps;
    s
}

/// Runs every trial of every cell; `on_trial` is called after each (for a progress bar), and
/// `cancel` stops the run early (the partial results are then returned as an error).
/// Results come back sorted by cell and trial, whatever order the threads finished in.
pub fn run_trials(
    spec: &EvalSpec,
    vehicle: &VehicleParams,
    make_policy: &PolicyFactory<'_>,
    on_trial: &(dyn Fn(&TrialRecord) + Sync),
    cancel: &AtomicBool,
) -> Result<Vec<TrialRecord>> {
    check_spec(spec)?;
    let scenes: Vec<Scene> = spec
        .scenes
        .iter()
        .map(|s| with_horizon(s, spec.horizon_steps))
        .collect();
    // Check the policy builds for every scene before starting threads.
    for s in &scenes {
        make_policy(s)?;
    }
    let mut jobs = Vec::new();
    for (si, _) in scenes.iter().enumerate() {
        for &domain in &spec.domains {
            for trial in 0..spec.trials {
                jobs.push((si, domain, trial));
            }
        }
    }
    let threads = if spec.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        spec.threads
    }
    .clamp(1, jobs.len());
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Result<TrialRecord>>> = Mutex::new(Vec::with_capacity(jobs.len()));
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                // One env per cell per thread, one policy per scene per thread, reused.
                let mut envs_by_cell: std::collections::HashMap<(usize, Domain), MonitoringEnv> =
                    Default::default();
                let mut policies: std::collections::HashMap<usize, Box<dyn Policy>> =
                    Default::default();
                loop {
                    if cancel.load(Ordering::Relaxed) {
                        break;
                    }
                    let j = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(si, domain, trial)) = jobs.get(j) else {
                        break;
                    };
                    let scene = &scenes[si];
                    let outcome = (|| -> Result<TrialRecord> {
                        let env = envs_by_cell.entry((si, domain)).or_insert_with(|| {
                            MonitoringEnv::new(scene.clone(), domain, vehicle.clone())
                        });
                        let policy = match policies.entry(si) {
                            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
                            std::collections::hash_map::Entry::Vacant(e) => {
                                e.insert(make_policy(scene)?)
                            }
                        };
                        let seed = trial_seed(spec.seed, trial);
                        let summary = run_episode(env, policy.as_mut(), seed, None)?;
                        Ok(TrialRecord::from_summary(
                            &spec.policy,
                            domain,
                            trial,
                            summary,
                        ))
                    })();
                    if let Ok(r) = &outcome {
                        on_trial(r);
                    }
                    results
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .push(outcome);
                }
            });
        }
    });
    if cancel.load(Ordering::Relaxed) {
        return Err(Error::State(
            "evaluation interrupted; nothing was written".into(),
        ));
    }
    let mut records = Vec::with_capacity(jobs.len());
    for r in results.into_inner().unwrap_or_else(|p| p.into_inner()) {
        records.push(r?);
    }
    sort_records(spec, &mut records);
    Ok(records)
}

/// Refuses a spec with no trials or a zero horizon.
fn check_spec(spec: &EvalSpec) -> Result<()> {
    if spec.trials == 0 {
        return Err(Error::State("--trials must be at least 1".into()));
    }
    if spec.horizon_steps == 0 {
        return Err(Error::State("--horizon must be at least 1".into()));
    }
    Ok(())
}

/// Sorts records by cell (the spec's scene order, then domain) and trial.
fn sort_records(spec: &EvalSpec, records: &mut [TrialRecord]) {
    records.sort_by(|a, b| {
        (
            spec.scenes.iter().position(|s| s.name == a.scene),
            a.domain.as_str(),
            a.trial,
        )
            .cmp(&(
                spec.scenes.iter().position(|s| s.name == b.scene),
                b.domain.as_str(),
                b.trial,
            ))
    });
}

/// One trial of [`run_trials_batched`] in progress.
struct LiveTrial {
    env: MonitoringEnv,
    domain: Domain,
    trial: u32,
    seed: u64,
    observation: Vec<f32>,
    /// Set when the episode ended.
    ending: Option<super::Ending>,
}

/// [`run_trials`] for a policy that acts for every trial at once: all trials of all cells run
/// in lock step, and each step the policy gets one batch holding the observations of the
/// trials still running (in job order: scene, domain, trial). The envs step across threads.
/// The records are the same as [`run_trials`] gives for a policy that acts the same.
pub fn run_trials_batched(
    spec: &EvalSpec,
    vehicle: &VehicleParams,
    policy: &mut dyn crate::agents::BatchPolicy,
    on_trial: &(dyn Fn(&TrialRecord) + Sync),
    cancel: &AtomicBool,
) -> Result<Vec<TrialRecord>> {
    check_spec(spec)?;
    let mut live: Vec<LiveTrial> = Vec::new();
    for scene in &spec.scenes {
        let scene = with_horizon(scene, spec.horizon_steps);
        for &domain in &spec.domains {
            for trial in 0..spec.trials {
                let mut env = MonitoringEnv::new(scene.clone(), domain, vehicle.clone());
                let seed = trial_seed(spec.seed, trial);
                let observation = env.reset(seed).values;
                live.push(LiveTrial {
                    env,
                    domain,
                    trial,
                    seed,
                    observation,
                    ending: None,
                });
            }
        }
    }
    let obs_len = live[0].observation.len();
    let action_len = live[0].env.action_len();
    if let Some(t) = live.iter().find(|t| t.env.action_len() != action_len) {
        return Err(Error::State(format!(
            "a batched policy needs one action size in every cell: {} {} takes {}, {} {} takes {action_len}",
            t.env.scene().name,
            t.domain,
            t.env.action_len(),
            live[0].env.scene().name,
            live[0].domain
        )));
    }
    if let Some(t) = live.iter().find(|t| t.observation.len() != obs_len) {
        return Err(Error::State(format!(
            "a batched policy needs one observation size in every cell: {} {} has {}, {} {} has {obs_len}",
            t.env.scene().name,
            t.domain,
            t.observation.len(),
            live[0].env.scene().name,
            live[0].domain
        )));
    }
    let threads = if spec.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        spec.threads
    };
    // Workers kept for the run: a thread spawned per step costs more than a step of a few envs.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| Error::State(format!("cannot start {threads} worker threads: {e}")))?;
    let mut records = Vec::with_capacity(live.len());
    let mut observations = Vec::new();
    let mut actions = Vec::new();
    loop {
        if cancel.load(Ordering::Relaxed) {
            return Err(Error::State(
                "evaluation interrupted; nothing was written".into(),
            ));
        }
        let running: Vec<&mut LiveTrial> = live.iter_mut().filter(|t| t.ending.is_none()).collect();
        if running.is_empty() {
            break;
        }
        observations.clear();
        for t in &running {
            observations.extend_from_slice(&t.observation);
        }
        actions.clear();
        actions.resize(action_len * running.len(), 0.0f32);
        policy.act_batch(&observations, obs_len, &mut actions)?;
        if let Some(k) = actions.iter().position(|a| !a.is_finite()) {
            let t = &running[k / action_len];
            return Err(Error::Action(format!(
                "policy {} returned a non-finite action ({}) for trial {} of {} {}",
                policy.name(),
                actions[k],
                t.trial,
                t.env.scene().name,
                t.domain
            )));
        }
        let mut running = running;
        let per_thread = running.len().div_ceil(threads.max(1)).max(8);
        let step_all = |chunk: &mut [&mut LiveTrial], actions: &[f32]| -> Result<()> {
            for (t, a) in chunk.iter_mut().zip(actions.chunks(action_len)) {
                let action = crate::task::Action::from_unit_for(a, &t.env.scene().task)?;
                let result = t.env.step(action)?;
                t.ending = super::ending_of(&result);
                t.observation = result.observation.values;
            }
            Ok(())
        };
        let outcomes: Vec<Result<()>> = pool.install(|| {
            use rayon::prelude::*;
            running
                .par_chunks_mut(per_thread)
                .zip(actions.par_chunks(action_len * per_thread))
                .map(|(chunk, a)| step_all(chunk, a))
                .collect()
        });
        for o in outcomes {
            o?;
        }
        for t in running.iter().filter(|t| t.ending.is_some()) {
            let summary = super::EpisodeSummary::of(
                &t.env,
                policy.name(),
                t.seed,
                t.ending.clone().unwrap_or(super::Ending::StepLimit),
            );
            let record = TrialRecord::from_summary(&spec.policy, t.domain, t.trial, summary);
            on_trial(&record);
            records.push(record);
        }
    }
    sort_records(spec, &mut records);
    Ok(records)
}

/// What one trial looked like step by step, for the plots.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trace {
    /// sigma_i per step, one inner vector per target.
    pub sigma: Vec<Vec<f32>>,
    /// Vehicle position (m) per step.
    pub vehicle_xy: Vec<[f32; 2]>,
    /// Target positions (m) per step, one inner vector per target.
    pub targets_xy: Vec<Vec<[f32; 2]>>,
}

/// Reruns one trial (deterministically) and records its trace.
pub fn trace_trial(
    scene: &Scene,
    domain: Domain,
    vehicle: &VehicleParams,
    policy: &mut dyn Policy,
    seed: u64,
) -> Result<(EpisodeSummary, Trace)> {
    let mut env = MonitoringEnv::new(scene.clone(), domain, vehicle.clone());
    let n = scene.targets.count;
    let mut trace = Trace {
        sigma: vec![Vec::new(); n],
        vehicle_xy: Vec::new(),
        targets_xy: vec![Vec::new(); n],
    };
    let summary = run_episode_observed(
        &mut env,
        policy,
        seed,
        None,
        &mut |env: &MonitoringEnv, _: &StepResult| {
            if let (Some(world), Some(targets)) = (env.world(), env.targets()) {
                let p = world.body_state().position;
                trace.vehicle_xy.push([p.x, p.y]);
                for (i, t) in targets.targets.iter().enumerate() {
                    trace.sigma[i].push(targets.sigma[i]);
                    trace.targets_xy[i].push(t.position_m.to_array());
                }
            }
        },
    )?;
    Ok((summary, trace))
}
