//! Distillation by DAgger (Ross, Gordon and Bagnell 2011): a bare actor learns to drive as a
//! teacher does (by default the shipped policy under its safety guard) on the states its own
//! driving reaches, so that it keeps off the walls and risers with no guard between it and the
//! vehicle.
//!
//! Round r drives every environment, step by step, with the teacher's command with probability
//! `teacher_share^r` and the student's otherwise (round 0 is the teacher alone). Each visited
//! observation is labelled with the teacher's command for it (the teacher sees every
//! observation in order, so its guard's memory follows the trajectory actually driven), and
//! joins one growing dataset. The student then takes Adam steps on the weighted mean squared
//! error between its mean action `tanh(mu)` and the labels; the steps where the teacher's guard
//! changed its policy's command, the few that keep the vehicle off an obstacle, weigh
//! `guard_weight` (with `own_guard_labels`, the steps where the student's own guard changes the
//! student's command are labelled with that guarded command instead, weighted so too).
//! Training on the student's own states is what plain imitation lacks: a
//! student that drifts towards a riser is shown what to do from there. A residual student
//! (`residual = "pursuit"` in its settings) is labelled with the correction to its base's
//! command that gives the teacher's, so it starts from the base and learns only what differs.
//!
//! The student is saved as a policy folder after every round (`OUT/rounds/NN/`, for selection
//! on validation seeds) and the last round's in `OUT` itself, so `dsac:OUT` acts as it.

mod config;
mod lanes;

pub use crate::task::{narrow_view, sonar_sectors};
pub use config::{DistillConfig, DistillOptions, ImitationLoss};
use lanes::{Dataset, Lane, Teacher, student_start};

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::prelude::*;
use rand::RngExt;
use serde::Serialize;

use crate::agents::Policy;
use crate::agents::dsac::nets::{Actor, InferenceActor};
use crate::agents::dsac::{DsacPolicy, NetworkInput, ResidualBase};
use crate::csv_io::{Fixed, Shortest};
use crate::error::{Error, Result};
use crate::learn::dsac::algorithm::adam;
use crate::learn::dsac::checkpoint::{self, Progress};
use crate::physics::vehicle::VehicleParams;
use crate::rng::{self};
use crate::scene::{Domain, Scene};
use crate::task::{Action, MonitoringEnv};

/// One round's figures (a row of `rounds.csv`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RoundRecord {
    pub round: usize,
    /// The probability that the teacher drove a step.
    pub teacher_share: f32,
    /// Labelled steps in the dataset after this round.
    pub samples: u64,
    /// Of them, steps labelled by a guard's correction: the teacher's guard changing its
    /// policy's command or, with `own_guard_labels`, the student's changing the student's.
    pub guard_samples: u64,
    /// Steps of this round that the student drove.
    pub student_steps: u64,
    /// Of them, steps whose command the student's own guard changed (or would have, in an
    /// episode it drives bare), where that guard runs: a bare student's brushes with danger.
    pub own_guard_steps: u64,
    /// Episodes that ended this round, and those that ended in a collision.
    pub episodes: u64,
    pub collisions: u64,
    /// The student's weighted squared error against the teacher on this round's new states,
    /// before it trained on them: its error where it drives, on data it has not seen.
    pub fresh_error: f64,
    /// The same error, unweighted, on the new steps where the teacher's guard acted and on
    /// the others.
    pub fresh_error_guard: f64,
    pub fresh_error_free: f64,
    /// The training loss, mean over the round's last tenth of updates.
    pub loss: f64,
    pub seconds: f64,
}

/// What a distillation did.
#[derive(Clone, Debug)]
pub struct DistillOutcome {
    pub out: PathBuf,
    pub rounds: Vec<RoundRecord>,
}

impl std::fmt::Display for DistillOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "round  teacher share  samples  guard samples  collisions/episodes  fresh error  loss"
        )?;
        for r in &self.rounds {
            writeln!(
                f,
                "{:>5}  {:>13.3}  {:>7}  {:>13}  {:>10}/{:<8}  {:>11.4}  {:.4}",
                r.round,
                r.teacher_share,
                r.samples,
                r.guard_samples,
                r.collisions,
                r.episodes,
                r.fresh_error,
                r.loss
            )?;
        }
        writeln!(
            f,
            "policy: {} (each round's in rounds/)",
            self.out.display()
        )
    }
}

/// Runs the distillation; `on_round` sees every round's figures as it ends.
pub fn run(
    options: &DistillOptions,
    on_round: &mut dyn FnMut(&RoundRecord),
) -> Result<DistillOutcome> {
    let cfg = &options.config;
    cfg.validate("distill")?;
    let domain: Domain = options.domain.parse()?;
    let mut scenes = options
        .scene
        .split(',')
        .map(|name| Scene::load(name.trim()))
        .collect::<Result<Vec<Scene>>>()?;
    for scene in &mut scenes {
        scene.task.horizon_steps = cfg.episode_steps;
    }
    crate::learn::refuse_3d_task(&scenes, "distill")?;
    let out = &options.out;
    if out.join("rounds.csv").exists() {
        return Err(Error::State(format!(
            "distill: {} already holds a distillation (rounds.csv); give a new folder",
            out.display()
        )));
    }
    let vehicle = VehicleParams::builtin();
    let obs_len = MonitoringEnv::new(scenes[0].clone(), domain, vehicle.clone()).observation_len();
    let (start, student_config) = student_start(options, obs_len, scenes[0].targets.count)?;
    let input = NetworkInput::of(&student_config);
    let input_len = start.obs_dim();
    // The student acts on its mean action (a residual one through its lane's base), so each
    // step maps the observation once, for acting and for the dataset alike.
    // Its input must fit every scene (the check `dsac:PATH` gets everywhere).
    let mut fit = DsacPolicy::trained(
        start.clone(),
        &student_config,
        &scenes[0].task,
        options.student.clone(),
    );
    for scene in &scenes {
        fit.prepare(scene, &vehicle)?;
    }
    let mut lanes = Vec::with_capacity(cfg.envs);
    for id in 0..cfg.envs {
        let scene = &scenes[id % scenes.len()];
        let mut teacher = Teacher::by_name(&options.teacher, scene)?;
        teacher.policy().prepare(scene, &vehicle)?;
        let env = MonitoringEnv::new(scene.clone(), domain, vehicle.clone());
        lanes.push(Lane::new(id, env, teacher, cfg, &student_config));
    }
    let mut student = start.clone();
    std::fs::create_dir_all(out.join("rounds")).map_err(|source| Error::Io {
        path: out.join("rounds"),
        action: "create folder",
        source,
    })?;

    let device = Device::flex().autodiff();
    let mut actor = Actor::from_inference(&start, &device);
    let mut optim = adam();
    let mut batches = rng::stream(cfg.seed, "distill/batches");
    let mut data = Dataset::default();
    let mut records = Vec::new();
    let mut progress = Progress::default();
    let steps_per_lane = cfg.steps_per_round.div_ceil(cfg.envs as u64);
    let sonar = sonar_sectors(&scenes[0], &vehicle);
    let (v_max, w_max) = (scenes[0].task.v_max_m_s, scenes[0].task.w_max_rad_s);
    for round in cfg.first_round..cfg.first_round + cfg.rounds {
        let clock = Instant::now();
        let share = cfg.teacher_share.powi(round as i32);
        let (mut student_steps, mut episodes, mut collisions) = (0u64, 0u64, 0u64);
        let mut own_guard_steps = 0u64;
        let (mut fresh_error, mut fresh_weight) = (0.0f64, 0.0f64);
        // (sum, count) of the unweighted error where the guard acted, and elsewhere.
        let mut split = [(0.0f64, 0u64); 2];
        for lane in &mut lanes {
            for _ in 0..steps_per_lane {
                let narrowed = lane.narrow.then(|| narrow_view(&lane.observation, &sonar));
                let view = narrowed.as_ref().unwrap_or(&lane.observation);
                let teacher_view = if cfg.narrow_view_teacher {
                    view
                } else {
                    &lane.observation
                };
                let (teacher_command, teacher_guard_acted) =
                    lane.teacher.act(teacher_view, &lane.env);
                let mut student_input = view.values.clone();
                let n_targets = view.n_targets();
                input.apply_remembering(lane.memory.as_mut(), &mut student_input, n_targets);
                let a = student.act_mean(&student_input);
                // A residual student's action corrects its base's command, so its label is
                // the correction that gives the teacher's command (exact: the scale covers
                // every command from any base).
                let base = lane.base.as_mut().map(|b| b.base_unit(view));
                let command = match base {
                    Some(base) => ResidualBase::compose(base, [a[0], a[1]]),
                    None => [a[0], a[1]],
                };
                let task = &lane.env.scene().task;
                let own = Action::from_unit(command, task.v_max_m_s, task.w_max_rad_s);
                // Where its guard runs, it sees every step in order (its memory of returns
                // follows the trajectory), and changes only what the student drives.
                let guard_runs = lane.guarded || cfg.own_guard_labels;
                let before = lane.student_guard.interventions();
                let own_safe = if guard_runs {
                    lane.student_guard.filter(view, own)
                } else {
                    own
                };
                let own_guard_acted = lane.student_guard.interventions() > before;
                let own_driven = if lane.guarded { own_safe } else { own };
                let (label, guard_acted) = if cfg.own_guard_labels && own_guard_acted {
                    (own_safe, true)
                } else {
                    (teacher_command, teacher_guard_acted)
                };
                let label_unit = label.to_unit(v_max, w_max);
                let own_unit = own.to_unit(v_max, w_max);
                let weight = if guard_acted { cfg.guard_weight } else { 1.0 };
                let error: f32 = (0..2).map(|k| (own_unit[k] - label_unit[k]).powi(2)).sum();
                fresh_error += (weight * error) as f64;
                fresh_weight += weight as f64;
                let part = &mut split[guard_acted as usize];
                part.0 += error as f64;
                part.1 += 1;
                data.inputs.extend(student_input);
                data.labels.extend(match base {
                    Some(base) => ResidualBase::decompose(base, label_unit),
                    None => label_unit,
                });
                data.weights.push(weight);
                data.guard_samples += guard_acted as u64;
                let teacher_drives = share >= 1.0 || lane.mix.random::<f32>() < share;
                student_steps += !teacher_drives as u64;
                own_guard_steps += (!teacher_drives && own_guard_acted) as u64;
                let result = lane.env.step(if teacher_drives {
                    teacher_command
                } else {
                    own_driven
                })?;
                progress.env_steps += 1;
                if result.terminated || result.truncated || result.info.error.is_some() {
                    episodes += 1;
                    collisions += result.info.collided as u64;
                    lane.start_episode(cfg.seed);
                } else {
                    lane.observation = result.observation;
                }
            }
        }
        let mut last_losses = Vec::new();
        for update in 0..cfg.updates_per_round {
            let b = cfg.batch_size;
            let (mut obs, mut y, mut w) = (
                Vec::with_capacity(b * input_len),
                Vec::with_capacity(b * 2),
                Vec::with_capacity(b),
            );
            for _ in 0..b {
                let i = batches.random_range(0..data.len());
                obs.extend_from_slice(&data.inputs[i * input_len..(i + 1) * input_len]);
                y.extend_from_slice(&data.labels[i * 2..i * 2 + 2]);
                w.push(data.weights[i]);
            }
            let weight_sum: f32 = w.iter().sum::<f32>().max(f32::MIN_POSITIVE);
            let obs = Tensor::<2>::from_data(TensorData::new(obs, [b, input_len]), &device);
            let y = Tensor::<2>::from_data(TensorData::new(y, [b, 2]), &device);
            let w = Tensor::<2>::from_data(TensorData::new(w, [b, 1]), &device);
            let loss = imitation_loss(cfg.imitation_loss, &actor, obs, y, w, weight_sum);
            if update * 10 >= cfg.updates_per_round * 9 {
                last_losses.push(loss.clone().into_scalar::<f32>() as f64);
            }
            let grads = GradientsParams::from_grads(loss.backward(), &actor);
            actor = optim.step(cfg.lr, actor, grads);
            progress.updates += 1;
        }
        student = InferenceActor::from_actor(&actor);
        progress.episodes += episodes;
        progress.rounds += 1;
        let record = RoundRecord {
            round,
            teacher_share: share,
            samples: data.len() as u64,
            guard_samples: data.guard_samples,
            student_steps,
            own_guard_steps,
            episodes,
            collisions,
            fresh_error: fresh_error / fresh_weight.max(f64::MIN_POSITIVE),
            fresh_error_guard: split[1].0 / split[1].1.max(1) as f64,
            fresh_error_free: split[0].0 / split[0].1.max(1) as f64,
            loss: last_losses.iter().sum::<f64>() / last_losses.len().max(1) as f64,
            seconds: clock.elapsed().as_secs_f64(),
        };
        let notes = format!(
            "huauv {} ({}); distilled from {} (student started from {}), round {} of {}; \
             command: {}",
            env!("CARGO_PKG_VERSION"),
            option_env!("HUAUV_GIT_REVISION").unwrap_or("revision not recorded"),
            options.teacher,
            options.student,
            round + 1,
            cfg.first_round + cfg.rounds,
            options.command
        );
        let plain = actor.valid();
        checkpoint::save_policy(
            &out.join("rounds").join(format!("{round:02}")),
            &plain,
            &student_config,
            input_len,
            &progress,
            &notes,
        )?;
        checkpoint::save_policy(out, &plain, &student_config, input_len, &progress, &notes)?;
        records.push(record);
        write_rounds_csv(&out.join("rounds.csv"), &records)?;
        on_round(records.last().expect("just pushed"));
    }
    Ok(DistillOutcome {
        out: out.clone(),
        rounds: records,
    })
}

/// The student's mean action `tanh(mu(s))` against the labels a*, per
/// [`ImitationLoss`], weighted by `w` and divided by the weights' sum.
fn imitation_loss(
    kind: ImitationLoss,
    actor: &Actor,
    obs: Tensor<2>,
    labels: Tensor<2>,
    weights: Tensor<2>,
    weight_sum: f32,
) -> Tensor<1> {
    let (mean, _log_std) = actor.forward(obs);
    let diff = mean.tanh() - labels;
    let per_row = match kind {
        ImitationLoss::Squared => (diff.clone() * diff).sum_dim(1),
        ImitationLoss::Absolute => diff.abs().sum_dim(1),
    };
    (per_row * weights).sum().div_scalar(weight_sum)
}

const ROUNDS_HEADER: [&str; 13] = [
    "round",
    "teacher_share",
    "samples",
    "guard_samples",
    "student_steps",
    "own_guard_steps",
    "episodes",
    "collisions",
    "fresh_error",
    "fresh_error_guard",
    "fresh_error_free",
    "loss",
    "seconds",
];

/// A row of `rounds.csv`, in the number formats the file has always had.
#[derive(Serialize)]
struct RoundRow {
    round: usize,
    teacher_share: Shortest<f32>,
    samples: u64,
    guard_samples: u64,
    student_steps: u64,
    own_guard_steps: u64,
    episodes: u64,
    collisions: u64,
    fresh_error: Fixed<6>,
    fresh_error_guard: Fixed<6>,
    fresh_error_free: Fixed<6>,
    loss: Fixed<6>,
    seconds: Fixed<2>,
}

fn write_rounds_csv(path: &Path, records: &[RoundRecord]) -> Result<()> {
    let rows = records.iter().map(|r| RoundRow {
        round: r.round,
        teacher_share: Shortest(r.teacher_share),
        samples: r.samples,
        guard_samples: r.guard_samples,
        student_steps: r.student_steps,
        own_guard_steps: r.own_guard_steps,
        episodes: r.episodes,
        collisions: r.collisions,
        fresh_error: Fixed(r.fresh_error),
        fresh_error_guard: Fixed(r.fresh_error_guard),
        fresh_error_free: Fixed(r.fresh_error_free),
        loss: Fixed(r.loss),
        seconds: Fixed(r.seconds),
    });
    crate::csv_io::write_atomically(path, &ROUNDS_HEADER, rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One input, labelled (0.8, 0) three times in four and (-0.8, 0) once: the squared loss
    /// fits the labels' mean (0.4), the absolute loss their median (0.8).
    #[test]
    fn the_absolute_loss_fits_the_labels_median_and_the_squared_their_mean() {
        let fit = |kind: ImitationLoss| {
            let start = crate::learn::dsac::params::seeded_parameters(
                Actor::new(3, 16, 2, &Device::flex()),
                5,
                "test/absolute loss",
            );
            let device = Device::flex().autodiff();
            let mut actor = Actor::from_inference(&InferenceActor::from_actor(&start), &device);
            let mut optim = adam();
            let obs = Tensor::<2>::from_data(TensorData::new(vec![0.5f32; 12], [4, 3]), &device);
            let labels = vec![0.8f32, 0.0, 0.8, 0.0, 0.8, 0.0, -0.8, 0.0];
            let y = Tensor::<2>::from_data(TensorData::new(labels, [4, 2]), &device);
            let w = Tensor::<2>::from_data(TensorData::new(vec![1.0f32; 4], [4, 1]), &device);
            for _ in 0..1500 {
                let loss = imitation_loss(kind, &actor, obs.clone(), y.clone(), w.clone(), 4.0);
                let grads = GradientsParams::from_grads(loss.backward(), &actor);
                actor = optim.step(1e-2, actor, grads);
            }
            let (mean, _) = actor.forward(obs.clone());
            mean.tanh().into_data().try_to_vec::<f32>().unwrap()[0]
        };
        let squared = fit(ImitationLoss::Squared);
        let absolute = fit(ImitationLoss::Absolute);
        assert!(
            (squared - 0.4).abs() < 0.03,
            "squared loss fits {squared}, not the mean 0.4"
        );
        assert!(
            (absolute - 0.8).abs() < 0.03,
            "absolute loss fits {absolute}, not the median 0.8"
        );
        assert_eq!(
            "absolute".parse::<ImitationLoss>(),
            Ok(ImitationLoss::Absolute)
        );
        let refused = DistillConfig::from_toml_str("imitation_loss = \"huber\"\n", "d.toml");
        assert!(refused.unwrap_err().to_string().contains("d.toml"));
    }

    #[test]
    fn the_narrow_view_keeps_just_the_sectors_the_sonar_fills_as_under_water() {
        let scene = Scene::builtin("env2").unwrap();
        let vehicle = VehicleParams::builtin();
        let sonar = sonar_sectors(&scene, &vehicle);
        let n = scene.task.range_sectors;
        // Sector k spans [-180 + 15 k, -165 + 15 k) deg: the sonar looks ahead, not behind.
        assert!(sonar[n / 2] && sonar[n / 2 - 1], "{sonar:?}");
        assert!(!sonar[0] && !sonar[n - 1], "{sonar:?}");
        let mut air = MonitoringEnv::new(scene.clone(), Domain::Air, vehicle.clone());
        let mut water = MonitoringEnv::new(scene, Domain::Water, vehicle);
        let (a, w) = (air.reset(7), water.reset(7));
        let narrowed = narrow_view(&a, &sonar);
        for (k, &seen) in sonar.iter().enumerate() {
            if seen {
                assert_eq!(narrowed.sectors()[k], a.sectors()[k]);
            } else {
                assert_eq!(narrowed.sectors()[k], 1.0);
                assert_eq!(w.sectors()[k], 1.0, "under water sector {k} reads 1.0 too");
            }
        }
        assert_eq!(narrowed.values[..27], a.values[..27]);
    }
}
