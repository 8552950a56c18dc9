//! `huauv bench env`: how fast the environment steps on one thread, and where the time goes.
//! Benchmarks live here, not in tests: a test never asserts on time.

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
/// envs stepped on `threads` threads, with pre-drawn uniform actions in [-1, 1]^2.
#[derive(Clone, Debug)]
pub struct VectorBenchRow {
    pub envs: usize,
    /// The threads that stepped envs ([`VectorEnv::active_threads`](crate::vector::VectorEnv::active_threads)).
    pub threads: usize,
    pub env_steps_per_s: f64,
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
            .map(|_| (0..2 * n).map(|_| rng.random_range(-1.0..=1.0)).collect())
            .collect();
        for b in batches.iter().cycle().take(3) {
            venv.step(b, buffers.rows())?;
        }
        let (mut steps, t0) = (0u64, Instant::now());
        for b in batches.iter().cycle() {
            venv.step(b, buffers.rows())?;
            steps += n as u64;
            if t0.elapsed().as_secs_f64() >= seconds {
                break;
            }
        }
        rows.push(VectorBenchRow {
            envs: n,
            threads: venv.active_threads(),
            env_steps_per_s: steps as f64 / t0.elapsed().as_secs_f64(),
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

/// What `huauv bench gpu` measures, and at which sizes.
#[derive(Clone, Debug)]
pub struct GpuBenchPlan {
    pub scene: String,
    /// Poses per call of the bulk LiDAR and sonar (sonar images: at most 64 of them).
    pub sensor_poses: Vec<usize>,
    /// Minimum time per sensor measurement (s), after one untimed call.
    pub sensor_seconds: f64,
    /// Image size of the renderer (px).
    pub render_size: (u32, u32),
    /// Timed and untimed frames per camera.
    pub render_frames: usize,
    pub render_warmup: usize,
    /// The learner updates to time, each on the CPU and on wgpu.
    pub learner: Vec<LearnerCell>,
}

/// One DSAC learner configuration of [`GpuBenchPlan`].
#[derive(Clone, Copy, Debug)]
pub struct LearnerCell {
    pub batch_size: usize,
    pub hidden: usize,
    pub quantiles: usize,
    pub fractions: crate::agents::dsac::QuantileFractions,
    /// Timed updates (after `bench_dsac`'s three warm-up ones).
    pub updates: usize,
}

impl GpuBenchPlan {
    /// The sizes for a machine with a GPU: 1,024 to 65,536 poses, 640 x 480 frames, DSAC's
    /// default update (and its IQN variant). The measurements take about a minute on 16 cores
    /// and a GPU (each cell has a fixed minimum time, and the learner a fixed update count),
    /// so that they fit beside a cold build in a short lease of a GPU machine.
    pub fn full(scene: &str) -> GpuBenchPlan {
        use crate::agents::dsac::QuantileFractions::{Fixed, Iqn};
        GpuBenchPlan {
            scene: scene.to_string(),
            sensor_poses: vec![1024, 4096, 16384, 65536],
            sensor_seconds: 0.3,
            render_size: (640, 480),
            render_frames: 200,
            render_warmup: 10,
            learner: vec![
                LearnerCell {
                    batch_size: 256,
                    hidden: 256,
                    quantiles: 64,
                    fractions: Fixed,
                    updates: 20,
                },
                LearnerCell {
                    batch_size: 256,
                    hidden: 256,
                    quantiles: 64,
                    fractions: Iqn,
                    updates: 5,
                },
            ],
        }
    }

    /// Small sizes that run every path in seconds on a software adapter (lavapipe on 2
    /// cores): a check that each one runs and gives a figure, not a measurement.
    pub fn smoke(scene: &str) -> GpuBenchPlan {
        use crate::agents::dsac::QuantileFractions::{Fixed, Iqn};
        GpuBenchPlan {
            scene: scene.to_string(),
            sensor_poses: vec![64, 1024],
            sensor_seconds: 0.0,
            render_size: (640, 480),
            render_frames: 5,
            render_warmup: 2,
            learner: vec![
                LearnerCell {
                    batch_size: 64,
                    hidden: 64,
                    quantiles: 16,
                    fractions: Fixed,
                    updates: 1,
                },
                LearnerCell {
                    batch_size: 32,
                    hidden: 32,
                    quantiles: 8,
                    fractions: Iqn,
                    updates: 1,
                },
            ],
        }
    }
}

/// The unit of a [`GpuBenchRow`]'s figure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BenchUnit {
    MraysPerS,
    FramesPerS,
    MsPerUpdate,
}

impl BenchUnit {
    pub fn label(self) -> &'static str {
        match self {
            BenchUnit::MraysPerS => "Mrays/s",
            BenchUnit::FramesPerS => "frames/s",
            BenchUnit::MsPerUpdate => "ms/update",
        }
    }

    fn higher_is_faster(self) -> bool {
        !matches!(self, BenchUnit::MsPerUpdate)
    }
}

/// One row of `huauv bench gpu`'s table.
#[derive(Clone, Debug)]
pub struct GpuBenchRow {
    /// What was measured: `lidar`, `sonar first returns`, `sonar image`, `render chase`,
    /// `dsac update fixed`, ...
    pub path: String,
    /// Its size: poses per call, image size, learner shape.
    pub size: String,
    /// `cpu` or `gpu`.
    pub backend: &'static str,
    /// The CPU or the adapter, in words.
    pub adapter: String,
    /// Whether a `gpu` row ran on a software rasteriser (lavapipe, llvmpipe).
    pub software: bool,
    /// NaN when the measurement failed (`error` says why).
    pub figure: f64,
    pub unit: BenchUnit,
    /// Speed against the `cpu` row of the same path and size on this machine (2.0: twice
    /// as fast); `None` for `cpu` rows and for paths without a CPU counterpart.
    pub vs_cpu: Option<f64>,
    pub error: Option<String>,
}

/// `huauv bench gpu`'s table: every row measured, and each failure as a row with its error.
#[derive(Clone, Debug, Default)]
pub struct GpuBenchTable {
    pub rows: Vec<GpuBenchRow>,
    /// Wall time of all the measurements (s).
    pub seconds: f64,
}

impl GpuBenchTable {
    /// The rows that failed or gave no figure (not finite, or not above zero).
    pub fn failures(&self) -> Vec<&GpuBenchRow> {
        self.rows
            .iter()
            .filter(|r| r.error.is_some() || !(r.figure.is_finite() && r.figure > 0.0))
            .collect()
    }

    /// Fills `vs_cpu` of every `gpu` row from the `cpu` row of the same path and size.
    fn compare_with_cpu(&mut self) {
        let cpu: Vec<(String, String, f64)> = self
            .rows
            .iter()
            .filter(|r| r.backend == "cpu" && r.error.is_none())
            .map(|r| (r.path.clone(), r.size.clone(), r.figure))
            .collect();
        for r in self.rows.iter_mut().filter(|r| r.backend == "gpu") {
            r.vs_cpu = cpu
                .iter()
                .find(|(p, s, _)| *p == r.path && *s == r.size)
                .map(|&(_, _, c)| {
                    if r.unit.higher_is_faster() {
                        r.figure / c
                    } else {
                        c / r.figure
                    }
                })
                .filter(|v| v.is_finite());
        }
    }

    /// The distinct adapters of the `gpu` rows, in order of appearance, with their software
    /// flag: the legend of the table's `gpu [k]` labels.
    fn adapters(&self) -> Vec<(&str, bool)> {
        let mut seen: Vec<(&str, bool)> = Vec::new();
        for r in self.rows.iter().filter(|r| r.backend == "gpu") {
            if !seen.iter().any(|(a, _)| *a == r.adapter) {
                seen.push((&r.adapter, r.software));
            }
        }
        seen
    }

    fn backend_label(&self, r: &GpuBenchRow) -> String {
        if r.backend != "gpu" {
            return r.adapter.clone();
        }
        let k = self
            .adapters()
            .iter()
            .position(|(a, _)| *a == r.adapter)
            .map_or(0, |i| i + 1);
        if r.software {
            format!("gpu [{k}] SOFTWARE")
        } else {
            format!("gpu [{k}]")
        }
    }

    /// The table as CSV: `path,size,backend,adapter,software,figure,unit,vs_cpu,error`, one
    /// line per row, fields quoted where they hold a comma or a quote (RFC 4180).
    pub fn to_csv(&self) -> Result<String> {
        crate::csv_io::to_text(&GPU_BENCH_HEADER, self.rows.iter().map(GpuBenchRowOut::from))
    }

    /// Writes [`GpuBenchTable::to_csv`] to `path` atomically.
    pub fn write_csv(&self, path: &std::path::Path) -> Result<()> {
        crate::csv_io::write_atomically(path, &GPU_BENCH_HEADER, self.rows.iter().map(GpuBenchRowOut::from))
    }
}

const GPU_BENCH_HEADER: [&str; 9] = [
    "path", "size", "backend", "adapter", "software", "figure", "unit", "vs_cpu", "error",
];

/// A row of `gpu_bench.csv`: empty fields where a measurement gave no figure.
#[derive(serde::Serialize)]
struct GpuBenchRowOut<'a> {
    path: &'a str,
    size: &'a str,
    backend: &'a str,
    adapter: &'a str,
    software: bool,
    figure: Option<crate::csv_io::Fixed<4>>,
    unit: &'a str,
    vs_cpu: Option<crate::csv_io::Fixed<3>>,
    error: &'a str,
}

impl<'a> From<&'a GpuBenchRow> for GpuBenchRowOut<'a> {
    fn from(r: &'a GpuBenchRow) -> Self {
        GpuBenchRowOut {
            path: &r.path,
            size: &r.size,
            backend: r.backend,
            adapter: &r.adapter,
            software: r.software,
            figure: r.figure.is_finite().then_some(crate::csv_io::Fixed(r.figure)),
            unit: r.unit.label(),
            vs_cpu: r.vs_cpu.map(crate::csv_io::Fixed),
            error: r.error.as_deref().unwrap_or(""),
        }
    }
}

impl fmt::Display for GpuBenchTable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let adapters = self.adapters();
        writeln!(
            f,
            "bench gpu: {} rows in {:.1} s",
            self.rows.len(),
            self.seconds
        )?;
        for (i, (a, software)) in adapters.iter().enumerate() {
            let kind = if *software {
                format!("SOFTWARE ({SOFTWARE_MARK}: these rows are no GPU figures)")
            } else {
                "hardware".to_string()
            };
            writeln!(f, "  gpu [{}] = {a}: {kind}", i + 1)?;
        }
        writeln!(
            f,
            "  vs CPU: speed against the cpu row of the same path and size (2.00 = twice as fast)"
        )?;
        let labels: Vec<String> = self.rows.iter().map(|r| self.backend_label(r)).collect();
        let w_path = self
            .rows
            .iter()
            .map(|r| r.path.len())
            .chain([4])
            .max()
            .unwrap_or(4);
        let w_size = self
            .rows
            .iter()
            .map(|r| r.size.len())
            .chain([4])
            .max()
            .unwrap_or(4);
        let w_back = labels
            .iter()
            .map(|l| l.len())
            .chain([15])
            .max()
            .unwrap_or(15);
        writeln!(
            f,
            "{:<w_path$}  {:<w_size$}  {:<w_back$}  {:>12}  {:<9}  {:>7}",
            "path", "size", "backend/adapter", "figure", "unit", "vs CPU"
        )?;
        for (r, label) in self.rows.iter().zip(&labels) {
            let figure = match &r.error {
                Some(_) => "FAILED".to_string(),
                None => format!("{:.3}", r.figure),
            };
            let vs = r.vs_cpu.map_or("-".to_string(), |v| format!("{v:.2}"));
            writeln!(
                f,
                "{:<w_path$}  {:<w_size$}  {:<w_back$}  {:>12}  {:<9}  {:>7}",
                r.path,
                r.size,
                label,
                figure,
                r.unit.label(),
                vs
            )?;
        }
        for r in self.failures() {
            writeln!(
                f,
                "FAILED: {} {} on {}: {}",
                r.path,
                r.size,
                r.backend,
                r.error.as_deref().unwrap_or("no figure")
            )?;
        }
        Ok(())
    }
}

/// A failed measurement as a row of the table.
fn failed_row(
    path: &str,
    size: &str,
    backend: &'static str,
    unit: BenchUnit,
    error: String,
) -> GpuBenchRow {
    GpuBenchRow {
        path: path.to_string(),
        size: size.to_string(),
        backend,
        adapter: String::new(),
        software: false,
        figure: f64::NAN,
        unit,
        vs_cpu: None,
        error: Some(error),
    }
}

/// Runs `f`, turning a panic (burn's runtime panics on some device failures) into an error,
/// so that one failing path leaves the others' figures.
fn catching<T>(f: impl FnOnce() -> Result<T>) -> Result<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|panic| {
        let why = panic
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "a panic".to_string());
        Err(crate::Error::State(format!("panicked: {why}")))
    })
}

/// Every GPU path against its CPU counterpart on this machine, at `plan`'s sizes: the bulk
/// LiDAR and sonar (rays/s), the off-screen renderer (frames/s; it has no CPU counterpart) and
/// the DSAC learner (ms per update, on burn's `flex` CPU backend and on wgpu). A path that
/// fails becomes a row with its error and the others still run; [`GpuBenchTable::failures`]
/// lists them. Each row is also reported on stderr as it is measured.
pub fn bench_gpu(plan: &GpuBenchPlan) -> Result<GpuBenchTable> {
    use crate::learn::dsac::algorithm::LearnerDevice;
    use crate::render::CameraView;
    use crate::sensors::bulk::{BackendChoice, SensorConfig};

    let scene = Scene::load(&plan.scene)?;
    let t0 = Instant::now();
    let mut table = GpuBenchTable::default();
    let push = |table: &mut GpuBenchTable, row: GpuBenchRow| {
        match &row.error {
            None => eprintln!(
                "  [{:6.1} s] {} | {} | {} | {:.3} {}",
                t0.elapsed().as_secs_f64(),
                row.path,
                row.size,
                row.adapter,
                row.figure,
                row.unit.label()
            ),
            Some(e) => eprintln!(
                "  [{:6.1} s] {} | {} | {} | FAILED: {e}",
                t0.elapsed().as_secs_f64(),
                row.path,
                row.size,
                row.backend
            ),
        }
        table.rows.push(row);
    };

    // Bulk sensors: the CPU back end on every core, then the GPU one.
    let config = SensorConfig::paper(0);
    for (backend, choice) in [("cpu", BackendChoice::Cpu), ("gpu", BackendChoice::Gpu)] {
        eprintln!(
            "bench gpu: bulk sensors on {backend}, {:?} poses",
            plan.sensor_poses
        );
        let measured = catching(|| {
            let adapter = if backend == "gpu" {
                // The adapter `BulkSensors` picks: the same ranking, asked once more for its kind.
                let probe = crate::sensors::gpu::GpuSensors::new(
                    &crate::sensors::RayScene::from_scene(&scene),
                    config.lidar,
                    config.sonar,
                    config.sonar_image,
                )?;
                Some((probe.adapter_description(), probe.is_software()))
            } else {
                None
            };
            let rows = bench_sensors(&scene, &[choice], &plan.sensor_poses, plan.sensor_seconds)?;
            Ok((adapter, rows))
        });
        match measured {
            Ok((adapter, rows)) => {
                for r in rows {
                    let (adapter, software) = adapter
                        .clone()
                        .unwrap_or_else(|| (r.backend.clone(), false));
                    let images = if r.sensor == "sonar image" {
                        " (images)"
                    } else {
                        ""
                    };
                    push(
                        &mut table,
                        GpuBenchRow {
                            path: r.sensor.to_string(),
                            size: format!("{} poses{images}", r.poses),
                            backend,
                            adapter,
                            software,
                            figure: r.rays_per_s() / 1e6,
                            unit: BenchUnit::MraysPerS,
                            vs_cpu: None,
                            error: None,
                        },
                    );
                }
            }
            Err(e) => push(
                &mut table,
                failed_row(
                    "bulk sensors",
                    "all sizes",
                    backend,
                    BenchUnit::MraysPerS,
                    e.to_string(),
                ),
            ),
        }
    }

    // The off-screen renderer (wgpu only), both cameras, in water (the translucent surface
    // is drawn there).
    let (w, h) = plan.render_size;
    eprintln!(
        "bench gpu: renderer, {w}x{h}, {} frames per camera",
        plan.render_frames
    );
    match catching(|| {
        bench_render(
            &scene,
            Domain::Water,
            w,
            h,
            plan.render_frames,
            plan.render_warmup,
            &[CameraView::Chase, CameraView::Top],
            0,
        )
    }) {
        Ok(rows) => {
            for r in rows {
                push(
                    &mut table,
                    GpuBenchRow {
                        path: format!("render {}", r.view.name()),
                        size: format!("{}x{}", r.width, r.height),
                        backend: "gpu",
                        adapter: r.adapter.clone(),
                        software: r.software,
                        figure: r.frames_per_s(),
                        unit: BenchUnit::FramesPerS,
                        vs_cpu: None,
                        error: None,
                    },
                );
            }
        }
        Err(e) => push(
            &mut table,
            failed_row(
                "render",
                &format!("{w}x{h}"),
                "gpu",
                BenchUnit::FramesPerS,
                e.to_string(),
            ),
        ),
    }

    // The DSAC learner: one full update on a random batch, CPU then wgpu.
    for cell in &plan.learner {
        let fractions = match cell.fractions {
            crate::agents::dsac::QuantileFractions::Fixed => "fixed",
            crate::agents::dsac::QuantileFractions::Iqn => "iqn",
        };
        let path = format!("dsac update {fractions}");
        let size = format!(
            "batch {}, hidden {}, {} quantiles",
            cell.batch_size, cell.hidden, cell.quantiles
        );
        let config = crate::agents::dsac::DsacConfig {
            batch_size: cell.batch_size,
            hidden: cell.hidden,
            quantiles: cell.quantiles,
            fractions: cell.fractions,
            ..Default::default()
        };
        for (backend, device) in [("cpu", LearnerDevice::Cpu), ("gpu", LearnerDevice::Wgpu)] {
            eprintln!(
                "bench gpu: {path} ({size}) on {}, {} updates",
                device.name(),
                cell.updates
            );
            match catching(|| bench_dsac(&config, 45, cell.updates, device)) {
                Ok(report) => {
                    let software = report.software;
                    push(
                        &mut table,
                        GpuBenchRow {
                            path: path.clone(),
                            size: size.clone(),
                            backend,
                            adapter: report.adapter,
                            software: backend == "gpu" && software,
                            figure: report.ms_per_update,
                            unit: BenchUnit::MsPerUpdate,
                            vs_cpu: None,
                            error: None,
                        },
                    );
                }
                Err(e) => push(
                    &mut table,
                    failed_row(&path, &size, backend, BenchUnit::MsPerUpdate, e.to_string()),
                ),
            }
        }
    }
    table.compare_with_cpu();
    table.seconds = t0.elapsed().as_secs_f64();
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(path: &str, backend: &'static str, figure: f64, unit: BenchUnit) -> GpuBenchRow {
        GpuBenchRow {
            path: path.into(),
            size: "1024 poses".into(),
            backend,
            adapter: if backend == "cpu" {
                "cpu: 16 threads".into()
            } else {
                "llvmpipe (LLVM 15.0.6, 256 bits) (vulkan, Cpu)".into()
            },
            software: backend == "gpu",
            figure,
            unit,
            vs_cpu: None,
            error: None,
        }
    }

    #[test]
    fn the_gpu_rows_are_compared_with_the_cpu_row_of_their_path_and_size() {
        let mut t = GpuBenchTable {
            rows: vec![
                row("lidar", "cpu", 100.0, BenchUnit::MraysPerS),
                row("lidar", "gpu", 400.0, BenchUnit::MraysPerS),
                row("dsac update fixed", "cpu", 8.0, BenchUnit::MsPerUpdate),
                row("dsac update fixed", "gpu", 2.0, BenchUnit::MsPerUpdate),
                row("render chase", "gpu", 150.0, BenchUnit::FramesPerS),
            ],
            seconds: 1.0,
        };
        t.compare_with_cpu();
        let vs: Vec<Option<f64>> = t.rows.iter().map(|r| r.vs_cpu).collect();
        // Rays/s: more is faster; ms/update: less is faster; the renderer has no CPU row.
        assert_eq!(vs, [None, Some(4.0), None, Some(4.0), None]);
        assert!(t.failures().is_empty());
        let text = t.to_string();
        assert!(text.contains("gpu [1] SOFTWARE"), "{text}");
        assert!(text.contains(SOFTWARE_MARK), "{text}");
    }

    #[test]
    fn a_failed_or_empty_measurement_is_a_failure_and_a_csv_row_with_its_error() {
        let mut t = GpuBenchTable {
            rows: vec![
                row("lidar", "cpu", 100.0, BenchUnit::MraysPerS),
                failed_row(
                    "bulk sensors",
                    "all sizes",
                    "gpu",
                    BenchUnit::MraysPerS,
                    "no adapter, \"none\"".into(),
                ),
                row("render top", "gpu", 0.0, BenchUnit::FramesPerS),
            ],
            seconds: 1.0,
        };
        t.compare_with_cpu();
        let failed: Vec<&str> = t.failures().iter().map(|r| r.path.as_str()).collect();
        assert_eq!(failed, ["bulk sensors", "render top"]);
        let csv = t.to_csv().unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "path,size,backend,adapter,software,figure,unit,vs_cpu,error"
        );
        assert_eq!(
            lines[1],
            "lidar,1024 poses,cpu,cpu: 16 threads,false,100.0000,Mrays/s,,"
        );
        // A comma or a quote in a field quotes it; a failed row has no figure.
        assert_eq!(
            lines[2],
            "bulk sensors,all sizes,gpu,,false,,Mrays/s,,\"no adapter, \"\"none\"\"\""
        );
        assert!(
            t.to_string()
                .contains("FAILED: bulk sensors all sizes on gpu")
        );
    }
}
