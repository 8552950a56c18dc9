//! The benchmarks behind `huauv bench`: the environment on one thread and where its time goes,
//! the sensors, telemetry, one DSAC update, the vector env and the renderer; [`gpu`] holds the
//! one table of every GPU path against the CPU (`huauv bench gpu`, `benches/gpu.sh`).
//! Benchmarks live here, not in tests: a test never asserts on time.

mod gpu;

pub use gpu::*;

use std::fmt;
use std::hint::black_box;
use std::time::Instant;

use crate::agents::{Policy, policy_by_name};
use crate::error::Result;
use crate::physics::{SetPoint, StartPose, VehicleParams, World};
use crate::scene::{Domain, Scene};
use crate::task::MonitoringEnv;

/// Figures from one benchmark run.
#[derive(Clone, Debug)]
pub struct EnvBenchReport {
    pub scene: String,
    pub domain: Domain,
    pub policy: String,
    pub steps: u64,
    pub episodes: u64,
    /// Full environment steps (physics substeps + sensor + targets + observation) per second.
    pub env_steps_per_s: f64,
    /// Cost of the physics of one control step (all substeps), alone (us).
    pub physics_us_per_step: f64,
    /// Cost of one scan of the domain's sensor, alone (us).
    pub sensor_us_per_scan: f64,
    pub physics_substeps: u32,
    pub control_hz: f32,
}

impl EnvBenchReport {
    /// Simulated seconds per wall-clock second.
    pub fn real_time_factor(&self) -> f64 {
        self.env_steps_per_s / self.control_hz as f64
    }
}

impl fmt::Display for EnvBenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "bench env: scene {} | domain {} | policy {} | {} steps over {} episodes, one thread",
            self.scene, self.domain, self.policy, self.steps, self.episodes
        )?;
        writeln!(
            f,
            "  env steps/s       {:>12.0}   ({:.2} us/step, {:.0}x real time at {} Hz control, {} physics substeps)",
            self.env_steps_per_s,
            1e6 / self.env_steps_per_s,
            self.real_time_factor(),
            self.control_hz,
            self.physics_substeps
        )?;
        writeln!(
            f,
            "  physics alone     {:>12.2} us per control step",
            self.physics_us_per_step
        )?;
        writeln!(
            f,
            "  sensor alone      {:>12.2} us per scan",
            self.sensor_us_per_scan
        )
    }
}

/// Steps the environment `steps` times with `policy_name`, resetting when an episode ends.
pub fn bench_env(
    scene: &Scene,
    domain: Domain,
    vehicle: &VehicleParams,
    policy_name: &str,
    steps: u64,
    seed: u64,
) -> Result<EnvBenchReport> {
    let mut env = MonitoringEnv::new(scene.clone(), domain, vehicle.clone());
    let (env_steps_per_s, episodes) = time_env_steps(&mut env, scene, policy_name, steps, seed)?;

    // Physics alone, hovering in free flight with a gentle turn.
    let task = &scene.task;
    let hold_z_m = scene.hold_z_m(domain);
    let start = StartPose {
        x_m: 0.0,
        y_m: 0.0,
        z_m: hold_z_m,
        yaw_rad: 0.0,
    };
    let mut world = World::new(
        scene,
        domain,
        vehicle,
        start,
        task.physics_dt_s(),
        crate::rng::stream(seed, "flow"),
    );
    let set_point = SetPoint {
        v_m_s: 0.0,
        w_rad_s: 0.2,
        hold_z_m,
        climb_m_s: 0.0,
    };
    let physics_steps = (steps / 4).max(1000);
    let t1 = Instant::now();
    for _ in 0..physics_steps {
        black_box(world.step(&set_point, task.physics_substeps));
    }
    let physics_us_per_step = t1.elapsed().as_secs_f64() * 1e6 / physics_steps as f64;

    // Sensor alone, from the last pose of the benchmark episode.
    env.reset(seed);
    let scans = (steps / 4).max(1000);
    let t2 = Instant::now();
    for _ in 0..scans {
        black_box(env.rescan());
    }
    let sensor_us_per_scan = t2.elapsed().as_secs_f64() * 1e6 / scans as f64;

    Ok(EnvBenchReport {
        scene: scene.name.clone(),
        domain,
        policy: policy_name.to_string(),
        steps,
        episodes,
        env_steps_per_s,
        physics_us_per_step,
        sensor_us_per_scan,
        physics_substeps: task.physics_substeps,
        control_hz: task.control_hz,
    })
}

/// Warms `env` up, then times `steps` steps with `policy_name`: env steps/s and the episodes
/// played. `huauv bench env`'s headline figure, without its physics-alone and sensor-alone
/// parts, for benchmarks that take it often as a reference.
pub fn time_env_steps(
    env: &mut MonitoringEnv,
    scene: &Scene,
    policy_name: &str,
    steps: u64,
    seed: u64,
) -> Result<(f64, u64)> {
    let mut policy: Box<dyn Policy> = policy_by_name(policy_name, &scene.task)?;
    // Warm up caches and the branch predictor.
    let mut obs = env.reset(seed);
    for _ in 0..200 {
        let action = policy.act_privileged(&obs, env);
        let r = env.step(action)?;
        obs = if r.terminated || r.truncated {
            env.reset(seed)
        } else {
            r.observation
        };
    }

    let mut episodes = 1u64;
    let mut episode_seed = seed;
    obs = env.reset(episode_seed);
    policy.reset(episode_seed);
    let t0 = Instant::now();
    for _ in 0..steps {
        let action = policy.act_privileged(&obs, env);
        let r = env.step(action)?;
        obs = if r.terminated || r.truncated {
            episodes += 1;
            episode_seed += 1;
            policy.reset(episode_seed);
            env.reset(episode_seed)
        } else {
            r.observation
        };
    }
    Ok((steps as f64 / t0.elapsed().as_secs_f64(), episodes))
}

/// Vehicle-steps per second of a team of `vehicles` ([`crate::team::TeamEnv`], one thread) for
/// `steps` team steps of `policy_name` per vehicle (`greedy:NAME` too): a team of N costs about
/// N single vehicles when this is about the single env's steps per second.
pub fn time_team_steps(
    scene: &Scene,
    domain: Domain,
    vehicle: &VehicleParams,
    vehicles: u32,
    policy_name: &str,
    steps: u64,
    seed: u64,
) -> Result<f64> {
    let mut scene = scene.clone();
    scene.task.vehicles = vehicles;
    let mut team = crate::team::TeamEnv::new(scene.clone(), domain, vehicle.clone())?;
    let mut policy =
        crate::agents::team::TeamPolicy::by_name(policy_name, &scene.task, vehicles as usize)?;
    policy.prepare(&scene, vehicle)?;
    let mut episode_seed = seed;
    policy.reset(episode_seed);
    let mut obs = team.reset(episode_seed);
    let mut vehicle_steps = 0u64;
    let t0 = Instant::now();
    for _ in 0..steps {
        let actions = policy.act(&obs, &team);
        let step = team.step(&actions)?;
        for (k, r) in step.results.into_iter().enumerate() {
            if let Some(r) = r {
                vehicle_steps += 1;
                obs[k] = r.observation;
            }
        }
        if step.done {
            episode_seed += 1;
            policy.reset(episode_seed);
            obs = team.reset(episode_seed);
        }
    }
    Ok(vehicle_steps as f64 / t0.elapsed().as_secs_f64())
}

/// One row of `huauv bench sensors`.
#[derive(Clone, Debug)]
pub struct SensorBenchRow {
    pub backend: String,
    pub sensor: &'static str,
    pub poses: usize,
    pub rays_per_pose: usize,
    pub seconds_per_call: f64,
    /// Threads the CPU back end used (1 for a GPU).
    pub threads: usize,
}

impl SensorBenchRow {
    pub fn rays_per_s(&self) -> f64 {
        (self.poses * self.rays_per_pose) as f64 / self.seconds_per_call
    }
}

/// Times LiDAR scans, sonar first returns and sonar images on each back end for each batch
/// size; each measurement repeats its call until it has run at least `min_seconds`.
pub fn bench_sensors(
    scene: &Scene,
    backends: &[crate::sensors::bulk::BackendChoice],
    batches: &[usize],
    min_seconds: f64,
) -> Result<Vec<SensorBenchRow>> {
    use crate::sensors::SensorPose;
    use crate::sensors::bulk::{BulkSensors, SensorConfig};
    use rand::RngExt;

    let mut rng = crate::rng::stream(0, "bench/poses");
    let ray_scene = crate::sensors::RayScene::from_scene(scene);
    let max_batch = batches.iter().copied().max().unwrap_or(1);
    let mut poses = Vec::with_capacity(max_batch);
    while poses.len() < max_batch {
        let (hx, hy) = (scene.tank.half_x_m(), scene.tank.half_y_m());
        let p = SensorPose::level(
            rng.random_range(-hx..hx),
            rng.random_range(-hy..hy),
            scene.hold_z_m(Domain::Water),
            rng.random_range(-std::f32::consts::PI..std::f32::consts::PI),
        );
        if ray_scene.is_free(p.position) {
            poses.push(p);
        }
    }
    let config = SensorConfig::paper(0);
    let mut rows = Vec::new();
    for &choice in backends {
        let mut sensors = BulkSensors::new(scene, choice, config)?;
        let threads = if sensors.is_gpu() {
            1
        } else {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        };
        let backend = sensors.description().to_string();
        let time = |f: &mut dyn FnMut() -> Result<()>| -> Result<f64> {
            f()?; // warm-up (and, on a GPU, first-use buffer allocation)
            let t0 = Instant::now();
            let mut calls = 0u32;
            while calls == 0 || t0.elapsed().as_secs_f64() < min_seconds {
                f()?;
                calls += 1;
            }
            Ok(t0.elapsed().as_secs_f64() / calls as f64)
        };
        for &n in batches {
            let batch = &poses[..n];
            let lidar_beams = config.lidar.beams;
            let mut out = vec![0.0; n * lidar_beams];
            let s = time(&mut || sensors.lidar_scans(batch, 0, &mut out))?;
            rows.push(SensorBenchRow {
                backend: backend.clone(),
                sensor: "lidar",
                poses: n,
                rays_per_pose: lidar_beams,
                seconds_per_call: s,
                threads: if n < 16 { 1 } else { threads },
            });
            let sonar_beams = config.sonar.beams;
            let mut out = vec![0.0; n * sonar_beams];
            let s = time(&mut || sensors.sonar_first_returns(batch, &mut out))?;
            rows.push(SensorBenchRow {
                backend: backend.clone(),
                sensor: "sonar first returns",
                poses: n,
                rays_per_pose: sonar_beams * config.sonar.rays_per_beam(),
                seconds_per_call: s,
                threads: if n < 16 { 1 } else { threads },
            });
            // Images are 1 MB each: time them on batches of at most 64 poses, once per size.
            let m = n.min(64);
            if rows.iter().any(|r: &SensorBenchRow| {
                r.backend == backend && r.sensor == "sonar image" && r.poses == m
            }) {
                continue;
            }
            let mut images = Vec::new();
            let s = time(&mut || sensors.sonar_images_into(&poses[..m], 0, &mut images))?;
            rows.push(SensorBenchRow {
                backend: backend.clone(),
                sensor: "sonar image",
                poses: m,
                rays_per_pose: sonar_beams * config.sonar_image.rays_per_beam(),
                seconds_per_call: s,
                threads: if m == 1 { 1 } else { threads },
            });
        }
    }
    Ok(rows)
}

/// Figures of `huauv bench telemetry`.
#[derive(Clone, Debug)]
pub struct TelemetryBenchReport {
    pub scene: String,
    pub domain: Domain,
    pub steps: u64,
    /// Wall time per step with no observer (telemetry off) (us).
    pub off_us_per_step: f64,
    /// Wall time per step logging everything to the sinks (frames excluded) (us).
    pub on_us_per_step: f64,
    pub sinks: String,
    /// Bytes written to `.rrd` files, if any.
    pub file_bytes: u64,
}

impl fmt::Display for TelemetryBenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "bench telemetry: scene {} | domain {} | {} steps | sinks {}",
            self.scene, self.domain, self.steps, self.sinks
        )?;
        writeln!(f, "  telemetry off   {:>9.2} us/step", self.off_us_per_step)?;
        writeln!(
            f,
            "  telemetry on    {:>9.2} us/step   (+{:.2} us/step; {:.1} kB/step written)",
            self.on_us_per_step,
            self.on_us_per_step - self.off_us_per_step,
            self.file_bytes as f64 / self.steps as f64 / 1e3
        )
    }
}

/// Steps episodes of `policy_name` for `steps` steps twice: without an observer, then logging
/// every step to `sinks` (state, sonar images every `image_every` steps; no rendered frames).
pub fn bench_telemetry(
    scene: &Scene,
    domain: Domain,
    vehicle: &VehicleParams,
    policy_name: &str,
    steps: u64,
    seed: u64,
    sinks: &[crate::telemetry::SinkSpec],
    image_every: u32,
) -> Result<TelemetryBenchReport> {
    use crate::eval::{NoObserver, run_episode_observed};
    use crate::telemetry::{EpisodeLogOptions, EpisodeRecorder, SinkSpec, Telemetry};

    let mut env = MonitoringEnv::new(scene.clone(), domain, vehicle.clone());
    let mut policy: Box<dyn Policy> = policy_by_name(policy_name, &scene.task)?;
    let run = |env: &mut MonitoringEnv,
               policy: &mut dyn Policy,
               observer: &mut dyn crate::eval::EpisodeObserver|
     -> Result<f64> {
        let t0 = Instant::now();
        let mut done = 0u64;
        let mut episode_seed = seed;
        while done < steps {
            let left = (steps - done).min(u32::MAX as u64) as u32;
            let s = run_episode_observed(env, policy, episode_seed, Some(left), observer)?;
            done += s.steps.max(1) as u64;
            episode_seed += 1;
        }
        Ok(t0.elapsed().as_secs_f64() * 1e6 / steps as f64)
    };
    // Warm-up, then telemetry off.
    run(&mut env, policy.as_mut(), &mut NoObserver)?;
    let off_us_per_step = run(&mut env, policy.as_mut(), &mut NoObserver)?;

    let mut telemetry = Telemetry::open("bench telemetry", sinks, Default::default())?;
    let on_us_per_step = {
        let mut recorder = EpisodeRecorder::new(
            Some(&mut telemetry),
            None,
            EpisodeLogOptions {
                root: String::new(),
                image_every,
                image_seed: seed,
            },
        );
        run(&mut env, policy.as_mut(), &mut recorder)?
    };
    let report = telemetry.finish()?;
    let file_bytes = report
        .files
        .iter()
        .filter_map(|p| std::fs::metadata(p).ok())
        .map(|m| m.len())
        .sum();
    Ok(TelemetryBenchReport {
        scene: scene.name.clone(),
        domain,
        steps,
        off_us_per_step,
        on_us_per_step,
        sinks: sinks
            .iter()
            .map(SinkSpec::to_string)
            .collect::<Vec<_>>()
            .join(", "),
        file_bytes,
    })
}

/// Figures of `huauv bench dsac`: one full DSAC update (both critics, the actor, the
/// temperature, the target update) on a random batch.
#[derive(Clone, Debug)]
pub struct DsacBenchReport {
    pub batch_size: usize,
    pub hidden: usize,
    pub quantiles: usize,
    pub updates: usize,
    pub device: &'static str,
    /// The adapter that ran the update (for `wgpu`: its name, and whether it is a card or a
    /// software rasteriser), so that a lavapipe figure is never read as a GPU one.
    pub adapter: String,
    /// Whether that adapter is a software rasteriser on the CPU (lavapipe, llvmpipe).
    pub software: bool,
    /// "fixed" or "iqn".
    pub fractions: &'static str,
    pub ms_per_update: f64,
    /// Mean ms of the four phases: target; both critics and the actor (side by side);
    /// temperature; soft update.
    pub phase_ms: [f64; 4],
}

impl fmt::Display for DsacBenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "bench dsac: batch {}, hidden {}x{}, {} {} quantiles, {} updates, on {}: {}",
            self.batch_size,
            self.hidden,
            self.hidden,
            self.quantiles,
            self.fractions,
            self.updates,
            self.device,
            self.adapter
        )?;
        writeln!(
            f,
            "  one update       {:>8.2} ms   ({:.1} updates/s)",
            self.ms_per_update,
            1e3 / self.ms_per_update
        )?;
        let names = ["target", "critics + actor", "temperature", "soft update"];
        for (n, ms) in names.iter().zip(self.phase_ms) {
            writeln!(f, "  {n:<16} {ms:>8.2} ms")?;
        }
        Ok(())
    }
}

/// Times `updates` DSAC updates (after 3 warm-up ones) on seeded random batches.
pub fn bench_dsac(
    config: &crate::agents::dsac::DsacConfig,
    obs_dim: usize,
    updates: usize,
    device: crate::learn::dsac::algorithm::LearnerDevice,
) -> crate::error::Result<DsacBenchReport> {
    use crate::learn::dsac::algorithm::{Batch, Learner};
    use rand_distr::{Distribution, StandardNormal};

    let b = config.batch_size;
    let mut rng = crate::rng::stream(config.seed, "bench/dsac");
    let mut normal =
        |n: usize| -> Vec<f32> { (0..n).map(|_| StandardNormal.sample(&mut rng)).collect() };
    let batch = Batch {
        obs: normal(b * obs_dim),
        action: normal(b * 2).iter().map(|v| v.tanh()).collect(),
        reward: normal(b),
        next_obs: normal(b * obs_dim),
        done: vec![0.0; b],
        guard_acted: Vec::new(),
        guard_command: Vec::new(),
    };
    let eps: Vec<f32> = normal(b * 2);
    let mut learner = Learner::new_on(config.clone(), obs_dim, 2, device.burn_device()?);
    for _ in 0..3 {
        learner.update(&batch, &eps, &eps);
    }
    let mut phase = [0.0f64; 4];
    let t0 = Instant::now();
    for _ in 0..updates {
        let s = learner.update(&batch, &eps, &eps);
        for (p, ms) in phase.iter_mut().zip(s.phase_ms) {
            *p += ms as f64;
        }
    }
    let ms_per_update = t0.elapsed().as_secs_f64() * 1e3 / updates.max(1) as f64;
    let (adapter, software) = learner_adapter(&learner.device, device);
    Ok(DsacBenchReport {
        batch_size: b,
        hidden: config.hidden,
        quantiles: config.quantiles,
        updates,
        device: device.name(),
        adapter,
        software,
        fractions: match config.fractions {
            crate::agents::dsac::QuantileFractions::Fixed => "fixed",
            crate::agents::dsac::QuantileFractions::Iqn => "iqn",
        },
        ms_per_update,
        phase_ms: phase.map(|p| p / updates.max(1) as f64),
    })
}

/// The adapter behind a learner's device, in words, and whether it is a software rasteriser:
/// the CPU for `cpu`; for `wgpu` the name burn's runtime reports, and whether it is a card on
/// a bus (cubecl reports no card for lavapipe and llvmpipe, nor for a CPU).
#[cfg_attr(not(feature = "gpu"), allow(unused_variables))]
fn learner_adapter(
    burn_device: &burn::prelude::Device,
    device: crate::learn::dsac::algorithm::LearnerDevice,
) -> (String, bool) {
    use crate::learn::dsac::algorithm::LearnerDevice;
    match device {
        LearnerDevice::Cpu => (format!("cpu: {} threads", available_threads()), false),
        #[cfg(feature = "gpu")]
        LearnerDevice::Wgpu => match burn_device.identity() {
            Some(id) if id.physical.is_some() => (format!("{} (hardware)", id.name), false),
            Some(id) => (format!("{} ({SOFTWARE_MARK})", id.name), true),
            // Not knowing, call it software: a GPU figure must be known to be one.
            None => ("an adapter that burn does not name".to_string(), true),
        },
        #[cfg(not(feature = "gpu"))]
        LearnerDevice::Wgpu => ("none (built without the `gpu` feature)".to_string(), false),
    }
}

fn available_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// One row of `huauv bench vector`: a [`VectorEnv`](crate::vector::VectorEnv) of `envs`
/// envs stepped on `threads` threads, with pre-drawn uniform actions in [-1, 1] (2 values, 3
/// in the 3-D task).
#[derive(Clone, Debug)]
pub struct VectorBenchRow {
    pub envs: usize,
    /// The threads that stepped envs ([`VectorEnv::active_threads`](crate::vector::VectorEnv::active_threads)).
    pub threads: usize,
    pub env_steps_per_s: f64,
    /// Env steps per second of the process's CPU time (user and system, all threads): on a
    /// shared host the figure that time stolen by other tenants does not lower.
    pub env_steps_per_cpu_s: f64,
}

/// The process's CPU time so far (s, user and system, all threads); NaN where unknown.
fn process_cpu_s() -> f64 {
    #[cfg(unix)]
    {
        // SAFETY: getrusage writes into the zeroed struct it is given.
        let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
        if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } == 0 {
            let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
            return s(usage.ru_utime) + s(usage.ru_stime);
        }
    }
    f64::NAN
}

impl VectorBenchRow {
    pub fn env_steps_per_s_per_core(&self) -> f64 {
        self.env_steps_per_s / self.threads as f64
    }
}

/// Steps per second of the vector env that Python's native vector env wraps, for each count
/// in `envs`: the Rust side of `benches/python_env.py`, so the two figures separate Python's
/// overhead from the cost of many worlds (each env's physics, sensor and targets fall out of
/// the core's caches between its steps once there are a few dozen).
pub fn bench_vector_env(
    scene: &Scene,
    domain: Domain,
    vehicle: &VehicleParams,
    envs: &[usize],
    threads: usize,
    seconds: f64,
    seed: u64,
) -> Result<Vec<VectorBenchRow>> {
    use crate::vector::{AutoReset, StepBuffers, VectorEnv};
    use rand::RngExt;
    let mut rows = Vec::with_capacity(envs.len());
    for &n in envs {
        let mut venv = VectorEnv::new(scene, domain, vehicle, n, AutoReset::NextStep, threads)?;
        let mut buffers = StepBuffers::for_env(&venv);
        let seeds: Vec<Option<u64>> = (0..n).map(|i| Some(seed + i as u64)).collect();
        venv.reset(&seeds, buffers.rows())?;
        let mut rng = crate::rng::stream(seed, "bench/vector");
        let batches: Vec<Vec<f32>> = (0..16)
            .map(|_| {
                (0..venv.action_len() * n)
                    .map(|_| rng.random_range(-1.0..=1.0))
                    .collect()
            })
            .collect();
        for b in batches.iter().cycle().take(3) {
            venv.step(b, buffers.rows())?;
        }
        let (mut steps, t0, cpu0) = (0u64, Instant::now(), process_cpu_s());
        for b in batches.iter().cycle() {
            venv.step(b, buffers.rows())?;
            // Vehicle-steps simulated: not the rows of resets or of a team's vehicles out of
            // their episode.
            steps += buffers.info.active.iter().filter(|a| **a).count() as u64;
            if t0.elapsed().as_secs_f64() >= seconds {
                break;
            }
        }
        let (wall_s, cpu_s) = (t0.elapsed().as_secs_f64(), process_cpu_s() - cpu0);
        rows.push(VectorBenchRow {
            envs: n,
            threads: venv.active_threads(),
            env_steps_per_s: steps as f64 / wall_s,
            env_steps_per_cpu_s: steps as f64 / cpu_s,
        });
    }
    Ok(rows)
}

/// Marks a figure from an adapter that rasterises on the CPU (lavapipe, llvmpipe), so that it
/// is never read as a GPU's.
pub const SOFTWARE_MARK: &str = "software, not a GPU";

/// One row of `huauv bench render`: one camera's frames at one image size.
#[derive(Clone, Debug)]
pub struct RenderBenchRow {
    pub view: crate::render::CameraView,
    pub width: u32,
    pub height: u32,
    /// Timed frames (after the warm-up).
    pub frames: usize,
    pub adapter: String,
    /// Whether the adapter is a software rasteriser on the CPU (lavapipe, llvmpipe).
    pub software: bool,
    /// Rendering one frame and reading it back (s).
    pub seconds_per_frame: f64,
    /// Building the renderer (adapter, device, pipelines) (s); the same for every view.
    pub build_seconds: f64,
}

impl RenderBenchRow {
    pub fn frames_per_s(&self) -> f64 {
        1.0 / self.seconds_per_frame
    }
}

/// `count` frames of an episode of the random policy in `scene` and `domain` (reset when it
/// ends), so that every frame moves the vehicle and the targets as a video does.
fn episode_frames(
    scene: &Scene,
    domain: Domain,
    count: usize,
    seed: u64,
) -> Result<Vec<crate::render::FrameState>> {
    let mut env = MonitoringEnv::new(scene.clone(), domain, VehicleParams::builtin());
    let mut policy: Box<dyn Policy> = policy_by_name("random", &scene.task)?;
    let mut obs = env.reset(seed);
    policy.reset(seed);
    let mut frames = Vec::with_capacity(count);
    while frames.len() < count {
        frames.push(crate::render::frame_from_env(&env).ok_or_else(|| {
            crate::Error::State("bench render: the episode has no frame after its reset".into())
        })?);
        let r = env.step(policy.act_privileged(&obs, &env))?;
        obs = if r.terminated || r.truncated {
            env.reset(seed + frames.len() as u64)
        } else {
            r.observation
        };
    }
    Ok(frames)
}

/// Frames per second of the off-screen renderer at `width` x `height` for each of `views`:
/// `warmup` untimed frames first (first-use costs), then `frames` timed ones, each rendered and
/// read back into one reused image, as a video loop does. The frames come from an episode of
/// the random policy, drawn before the clock starts.
#[allow(clippy::too_many_arguments)]
pub fn bench_render(
    scene: &Scene,
    domain: Domain,
    width: u32,
    height: u32,
    frames: usize,
    warmup: usize,
    views: &[crate::render::CameraView],
    seed: u64,
) -> Result<Vec<RenderBenchRow>> {
    use crate::render::Renderer;
    if frames == 0 {
        return Err(crate::Error::State(
            "bench render: --frames must be at least 1".into(),
        ));
    }
    let states = episode_frames(scene, domain, frames.max(warmup), seed)?;
    let t0 = Instant::now();
    let mut renderer = Renderer::new(scene, domain, width, height)?;
    let build_seconds = t0.elapsed().as_secs_f64();
    let mut image = image::RgbaImage::new(width, height);
    let mut rows = Vec::with_capacity(views.len());
    for &view in views {
        for frame in states.iter().cycle().take(warmup) {
            renderer.render_into(frame, view, &mut image)?;
        }
        let t = Instant::now();
        for frame in &states[..frames] {
            renderer.render_into(frame, view, &mut image)?;
        }
        rows.push(RenderBenchRow {
            view,
            width,
            height,
            frames,
            adapter: renderer.adapter_description(),
            software: renderer.is_software(),
            seconds_per_frame: t.elapsed().as_secs_f64() / frames as f64,
            build_seconds,
        });
    }
    Ok(rows)
}

/// What `huauv bench train --algo ppo` measured: the environment steps per second the whole
/// training loop consumed (rollouts and updates), against the vector env's own figure at the
/// same envs, measured in the same run.
#[derive(Clone, Debug)]
pub struct TrainBenchReport {
    pub algo: &'static str,
    pub envs: usize,
    /// Iterations timed (after one untimed warm-up iteration).
    pub iterations: u64,
    pub env_steps: u64,
    pub env_s: f64,
    pub inference_s: f64,
    pub update_s: f64,
    /// The loop's wall time over the timed iterations (s): the phases' sum, or less where
    /// they overlap.
    pub wall_s: f64,
    /// The vector env alone, random actions, at the same envs and threads.
    pub vector_env_steps_per_s: f64,
    /// The loop's settings that set its speed, printed under the first line (may be empty).
    pub settings: String,
}

impl TrainBenchReport {
    pub fn consumed_per_s(&self) -> f64 {
        self.env_steps as f64 / self.wall_s.max(1e-9)
    }

    /// The timed iterations of a training loop, `per_iteration` env steps each, their phases
    /// (environment, inference, update; s) and wall times summed; the vector env's figure
    /// still to measure.
    fn timed(
        algo: &'static str,
        envs: usize,
        per_iteration: u64,
        phases: impl Iterator<Item = (f64, f64, f64, f64)>,
        settings: String,
    ) -> TrainBenchReport {
        let mut report = TrainBenchReport {
            algo,
            envs,
            iterations: 0,
            env_steps: 0,
            env_s: 0.0,
            inference_s: 0.0,
            update_s: 0.0,
            wall_s: 0.0,
            vector_env_steps_per_s: 0.0,
            settings,
        };
        for (env_s, inference_s, update_s, wall_s) in phases {
            report.iterations += 1;
            report.env_s += env_s;
            report.inference_s += inference_s;
            report.update_s += update_s;
            report.wall_s += wall_s;
        }
        report.env_steps = per_iteration * report.iterations;
        report
    }

    /// Adds the vector env alone (random actions) in `scene` at the loop's envs and threads,
    /// for about as long as the loop was timed (1 to 10 s), in the same run.
    fn with_vector_env(
        mut self,
        scene: &Scene,
        domain: Domain,
        threads: usize,
        seed: u64,
    ) -> Result<TrainBenchReport> {
        let seconds = self.wall_s.clamp(1.0, 10.0);
        let rows = bench_vector_env(
            scene,
            domain,
            &VehicleParams::builtin(),
            &[self.envs],
            threads,
            seconds,
            seed,
        )?;
        self.vector_env_steps_per_s = rows.first().map_or(f64::NAN, |r| r.env_steps_per_s);
        Ok(self)
    }
}

impl fmt::Display for TrainBenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let total = (self.env_s + self.inference_s + self.update_s).max(1e-9);
        writeln!(
            f,
            "bench train --algo {}: {} envs, {} iterations, {} env steps in {:.2} s",
            self.algo, self.envs, self.iterations, self.env_steps, self.wall_s
        )?;
        if self.wall_s < 0.95 * total {
            writeln!(
                f,
                "  overlapped: the phases sum to {total:.2} s, {:.0} % of them hidden",
                100.0 * (1.0 - self.wall_s / total)
            )?;
        }
        if !self.settings.is_empty() {
            writeln!(f, "  {}", self.settings)?;
        }
        for (name, s) in [
            ("environment", self.env_s),
            ("inference", self.inference_s),
            ("update", self.update_s),
        ] {
            writeln!(f, "  {name:<12} {:>8.3} s  {:>5.1} %", s, 100.0 * s / total)?;
        }
        let consumed = self.consumed_per_s();
        writeln!(
            f,
            "consumed: {:.0} env steps/s, {:.0} % of the vector env's {:.0}",
            consumed,
            100.0 * consumed / self.vector_env_steps_per_s.max(1e-9),
            self.vector_env_steps_per_s
        )
    }
}

/// Times PPO's training loop for `iterations` iterations (after one untimed warm-up), then the
/// vector env alone at the same envs and threads for about as long.
pub fn bench_train_ppo(
    scene: &Scene,
    domain: Domain,
    config: &crate::learn::ppo::PpoConfig,
    iterations: u64,
) -> Result<TrainBenchReport> {
    use crate::learn::ppo::{PpoOptions, train};
    let per_iteration = config.batch_size() as u64;
    let options = PpoOptions {
        scenes: vec![scene.clone()],
        domain,
        vehicle: VehicleParams::builtin(),
        config: config.clone(),
        env_steps: per_iteration * (iterations.max(1) + 1),
        out: None,
        resume: false,
        checkpoint_every: 0,
        snapshot_every: 0,
    };
    let outcome = train(&options, &mut |_| {})?;
    let timed = &outcome.iterations[1..];
    let report = TrainBenchReport::timed(
        "ppo",
        config.envs,
        per_iteration,
        timed
            .iter()
            .map(|r| (r.env_s, r.inference_s, r.update_s, r.wall_s)),
        format!(
            "{} epochs x {} minibatches of a {}-step rollout{}",
            config.epochs,
            config.minibatches,
            config.rollout_steps,
            if config.overlap_update {
                ", the update overlapped with the next rollout"
            } else {
                ""
            }
        ),
    );
    let mut scene = scene.clone();
    scene.task.horizon_steps = config.episode_steps;
    report.with_vector_env(&scene, domain, config.threads, config.seed)
}

/// Times DSAC's vector collector ([`crate::learn::dsac::vector`]) for `iterations` iterations
/// after the untimed ones that fill the buffer (the warm-up is set to one iteration's steps, or
/// a batch where that is more), so every timed iteration updates at the settings' ratio; then
/// the vector env alone at the same envs and threads for about as long.
pub fn bench_train_dsac(
    scene: &Scene,
    domain: Domain,
    config: &crate::agents::dsac::DsacConfig,
    envs: usize,
    threads: usize,
    iterations: u64,
) -> Result<TrainBenchReport> {
    use crate::learn::dsac::vector::{VectorOptions, train};
    let mut options = VectorOptions::new(vec![scene.clone()], domain, config.clone(), envs, 0);
    options.threads = threads;
    options.checkpoint_every = 0;
    let per_iteration = options.iteration_env_steps();
    options.config.warmup_steps = per_iteration;
    let learn_from = per_iteration.max(options.config.batch_size as u64);
    let untimed = learn_from.div_ceil(per_iteration) as usize;
    options.env_steps = per_iteration * (untimed as u64 + iterations.max(1));
    let outcome = train(&options, &mut |_| {})?;
    let timed = &outcome.iterations[untimed..];
    let report = TrainBenchReport::timed(
        "dsac",
        envs,
        per_iteration,
        timed.iter().map(|r| {
            (
                r.env_s,
                r.inference_s,
                r.update_s,
                r.env_s + r.inference_s + r.update_s,
            )
        }),
        format!(
            "batch {}, {} updates per env step ({} updates timed), hidden {}, {} vector steps per iteration",
            options.config.batch_size,
            options.config.updates_per_step,
            timed.last().map_or(0, |r| r.updates) - outcome.iterations[untimed - 1].updates,
            options.config.hidden,
            options.iteration_steps
        ),
    );
    let mut scene = scene.clone();
    if let Some(steps) = options.config.episode_steps {
        scene.task.horizon_steps = steps;
    }
    report.with_vector_env(&scene, domain, threads, options.config.seed)
}
