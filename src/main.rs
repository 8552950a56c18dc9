//! `huauv`: the command-line shell over the library. Every command is a thin call into it.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};

use huauv::agents::policy_by_name;
use huauv::bench::bench_env;
use huauv::physics::VehicleParams;
use huauv::{Domain, MonitoringEnv, Result, Scene};

#[derive(Parser)]
#[command(
    name = "huauv",
    version,
    about = "Simulator and learning stack for hybrid aerial-underwater vehicles",
    long_about = "Persistent monitoring of moving targets by a hybrid aerial-underwater vehicle in a \
                  10 m x 10 m tank, in air (LiDAR) or under water (sonar). With no command, runs \
                  the default demo: a short Bug2 evaluation in Env 2 in both domains, with its table and plots."
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Run one episode and print its summary.
    Run(RunArgs),
    /// Inspect scene files.
    Scene {
        #[command(subcommand)]
        command: SceneCommand,
    },
    /// Evaluate a policy over trials in every scene x domain cell (the paper's Table I).
    Eval(EvalArgs),
    /// Paired differences and ratios between two evaluation folders.
    Compare {
        /// The first results folder (A).
        a: PathBuf,
        /// The second results folder (B).
        b: PathBuf,
    },
    /// Bulk sensing: LiDAR scans or sonar frames for many poses at once.
    Sense(SenseArgs),
    /// Benchmarks (figures go in the README; tests never time anything).
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
}

#[derive(clap::Args)]
struct RunArgs {
    /// A built-in scene (env1, env2) or a path to a scene .toml file.
    #[arg(long, default_value = "env2")]
    scene: String,
    /// air or water: sets the medium, its disturbance and its sensor.
    #[arg(long, default_value = "water")]
    domain: String,
    /// Policy: idle, random, bug2, oracle.
    #[arg(long, default_value = "random")]
    policy: String,
    /// Control steps to run at most (the scene's horizon ends the episode earlier).
    #[arg(long)]
    steps: Option<u32>,
    /// Seed of the episode: the same seed gives the same episode, bit for bit.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A vehicle .toml file instead of the embedded assets/vehicle.toml.
    #[arg(long)]
    vehicle: Option<PathBuf>,
    /// Write rendered frames (off-screen, GPU or software adapter) as PNGs into this folder.
    #[arg(long)]
    png: Option<PathBuf>,
    /// With --png: a frame every K control steps.
    #[arg(long, default_value_t = 10)]
    every: u32,
    /// With --png: chase, top or both.
    #[arg(long, default_value = "both")]
    camera: String,
    /// With --png: image size, WIDTHxHEIGHT in pixels.
    #[arg(long, default_value = "640x480")]
    size: String,
}

#[derive(clap::Args)]
struct EvalArgs {
    /// Policy: idle, random, bug2, oracle.
    #[arg(long, default_value = "bug2")]
    policy: String,
    /// Comma-separated scenes: built-in names or .toml paths.
    #[arg(long, default_value = "env1,env2")]
    scenes: String,
    /// Comma-separated domains: air, water.
    #[arg(long, default_value = "air,water")]
    domains: String,
    /// Trials per cell.
    #[arg(long, default_value_t = 100)]
    trials: u32,
    /// Episode horizon T (control steps).
    #[arg(long, default_value_t = 5000)]
    horizon: u32,
    /// Base seed: trial k of every cell and every policy uses the same seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Replace the results already in the output folder.
    #[arg(long)]
    force: bool,
    /// Worker threads (0 = one per core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

#[derive(clap::Args)]
struct SenseArgs {
    /// A built-in scene (env1, env2) or a path to a scene .toml file.
    #[arg(long, default_value = "env2")]
    scene: String,
    /// lidar or sonar.
    #[arg(long)]
    sensor: String,
    /// CSV with the header `x,y,z,yaw` (m, m, m, rad; the sensor's pose in the scene frame).
    #[arg(long)]
    poses: PathBuf,
    /// Output: a CSV (one row per pose, one column per beam, ranges in m) or a `.npy` file.
    #[arg(long)]
    out: PathBuf,
    /// Sonar only: also write one PNG of the intensity image per pose into this folder.
    #[arg(long)]
    images: Option<PathBuf>,
    /// cpu, gpu or auto (a hardware GPU when present, else the CPU).
    #[arg(long, default_value = "auto")]
    backend: String,
    /// LiDAR only: add the UST-10LX range noise (20 mm) and 0.1 % dropouts.
    #[arg(long)]
    noise: bool,
    /// Sonar only: no speckle and no noise floor.
    #[arg(long)]
    noiseless: bool,
    /// Seed of the sensor noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Subcommand)]
enum SceneCommand {
    /// Validate a scene (a file or a built-in name) and print what it holds.
    Check {
        /// Path to a scene .toml file, or env1 / env2.
        file: String,
        /// Print the resolved scene as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Rays per second of each sensor on each back end, for batches of 1 to 8192 poses.
    Sensors {
        #[arg(long, default_value = "env2")]
        scene: String,
        /// Comma-separated back ends: cpu, gpu, auto.
        #[arg(long, default_value = "cpu,gpu")]
        backends: String,
        /// Comma-separated batch sizes (poses per call).
        #[arg(long, default_value = "1,64,1024,8192")]
        batches: String,
        /// Minimum time per measurement (s).
        #[arg(long, default_value_t = 0.5)]
        seconds: f64,
    },
    /// Environment steps per second on one thread: physics + sensor + targets + observation.
    Env {
        #[arg(long, default_value = "env2")]
        scene: String,
        /// air, water, or both.
        #[arg(long, default_value = "both")]
        domain: String,
        #[arg(long, default_value = "random")]
        policy: String,
        #[arg(long, default_value_t = 100_000)]
        steps: u64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

fn main() -> ExitCode {
    // Rust ignores SIGPIPE, which turns `huauv ... | head` into a panic on the next print;
    // the default action ends the process quietly, as command-line tools do.
    #[cfg(unix)]
    // SAFETY: called first thing in main, before any other thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // Probing GPU adapters loads the Wayland client library, which prints a spurious
    // "XDG_RUNTIME_DIR is invalid or not set" on headless hosts: give it a directory.
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        // SAFETY: still single-threaded here; nothing else reads the environment yet.
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir()) };
    }
    let cli = Cli::parse();
    let outcome = match cli.command {
        Some(Command::Run(args)) => run(&args),
        Some(Command::Scene {
            command: SceneCommand::Check { file, json },
        }) => scene_check(&file, json),
        Some(Command::Sense(args)) => sense(&args),
        Some(Command::Eval(args)) => eval(&args).map(|_| ()),
        Some(Command::Compare { a, b }) => compare(&a, &b),
        Some(Command::Bench {
            command:
                BenchCommand::Sensors {
                    scene,
                    backends,
                    batches,
                    seconds,
                },
        }) => bench_sensors(&scene, &backends, &batches, seconds),
        Some(Command::Bench {
            command:
                BenchCommand::Env {
                    scene,
                    domain,
                    policy,
                    steps,
                    seed,
                },
        }) => bench(&scene, &domain, &policy, steps, seed),
        None => demo(),
    };
    match outcome {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn load_vehicle(path: &Option<PathBuf>) -> Result<VehicleParams> {
    match path {
        Some(p) => VehicleParams::from_file(p),
        None => Ok(VehicleParams::builtin()),
    }
}

fn run(args: &RunArgs) -> Result<()> {
    use huauv::render::{CameraView, Renderer, frame_from_env, write_png};

    let scene = Scene::load(&args.scene)?;
    let domain: Domain = args.domain.parse()?;
    let vehicle = load_vehicle(&args.vehicle)?;
    let mut policy = policy_by_name(&args.policy, &scene.task)?;
    let views: Vec<(CameraView, &str)> = match args.camera.as_str() {
        "chase" => vec![(CameraView::Chase, "chase")],
        "top" => vec![(CameraView::Top, "top")],
        "both" => vec![(CameraView::Chase, "chase"), (CameraView::Top, "top")],
        other => {
            return Err(huauv::Error::Unknown {
                kind: "camera",
                name: other.into(),
                expected: "chase, top, both".into(),
            });
        }
    };
    let (width, height) = args
        .size
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)))
        .filter(|(w, h)| *w > 0 && *h > 0)
        .ok_or_else(|| {
            huauv::Error::State(format!(
                "--size `{}`: expected WIDTHxHEIGHT, e.g. 640x480",
                args.size
            ))
        })?;
    if args.every == 0 {
        return Err(huauv::Error::State("--every must be at least 1".into()));
    }
    // Frames are optional: with no adapter at all, say so and run the episode anyway.
    let mut renderer = match &args.png {
        None => None,
        Some(dir) => {
            std::fs::create_dir_all(dir).map_err(|source| huauv::Error::Io {
                path: dir.clone(),
                action: "create folder",
                source,
            })?;
            match Renderer::new(&scene, domain, width, height) {
                Ok(r) => {
                    eprintln!(
                        "render: {} frames every {} steps on {}",
                        args.camera,
                        args.every,
                        r.adapter_description()
                    );
                    Some(r)
                }
                Err(e) => {
                    eprintln!("warning: no frames will be written: {e}");
                    None
                }
            }
        }
    };
    let mut env = MonitoringEnv::new(scene, domain, vehicle);
    let mut frame_error: Option<huauv::Error> = None;
    let mut frames = 0usize;
    let t0 = Instant::now();
    let summary = huauv::eval::run_episode_observed(
        &mut env,
        policy.as_mut(),
        args.seed,
        args.steps,
        &mut |env, step| {
            let (Some(r), Some(dir), None) =
                (renderer.as_mut(), args.png.as_ref(), frame_error.as_ref())
            else {
                return;
            };
            if step.info.step % args.every != 0 && !(step.terminated || step.truncated) {
                return;
            }
            let Some(frame) = frame_from_env(env) else {
                return;
            };
            for (view, name) in &views {
                let written = r.render(&frame, *view).and_then(|img| {
                    write_png(&img, &dir.join(format!("{name}_{:06}.png", step.info.step)))
                });
                match written {
                    Ok(()) => frames += 1,
                    Err(e) => frame_error = Some(e),
                }
            }
        },
    )?;
    let wall = t0.elapsed().as_secs_f64();
    print!("{summary}");
    println!(
        "  wall time {:.3} s ({:.0} steps/s)",
        wall,
        summary.steps as f64 / wall.max(1e-9)
    );
    if let Some(dir) = &args.png {
        println!("  {frames} PNG frames in {}", dir.display());
    }
    if let Some(e) = frame_error {
        eprintln!("warning: frames stopped early: {e}");
    }
    Ok(())
}

/// The default job: one episode of Env 2 in each domain, summarised.
fn demo() -> Result<()> {
    println!(
        "huauv demo: a short evaluation of the Bug2 baseline in Env 2 (four risers), in air \
         (LiDAR) and under water (sonar), 10 paired trials of T = 5000 steps each.\n\
         The full paper evaluation: huauv eval --policy bug2 --trials 100 --out results/bug2\n"
    );
    let out = PathBuf::from("results/demo");
    let output = eval(&EvalArgs {
        policy: "bug2".into(),
        scenes: "env2".into(),
        domains: "air,water".into(),
        trials: 10,
        horizon: 5000,
        seed: 0,
        out: out.clone(),
        // results/demo is the demo's own folder: rerunning the demo replaces it.
        force: true,
        threads: 0,
    })?;
    println!("\nplots (uncertainty through time, like the paper's Fig. 3, and top views):");
    for f in output
        .files
        .iter()
        .filter(|f| f.extension().is_some_and(|e| e == "png"))
    {
        println!("  {}", f.display());
    }
    Ok(())
}

fn scene_check(file: &str, json: bool) -> Result<()> {
    let scene = Scene::load(file)?;
    let resolved = scene.resolved();
    if json {
        let text = serde_json::to_string_pretty(&resolved).map_err(|e| huauv::Error::Parse {
            origin: file.into(),
            message: format!("cannot encode as JSON: {e}"),
        })?;
        println!("{text}");
        return Ok(());
    }
    let t = &resolved.tank;
    println!("scene `{}`: ok — {}", scene.name, scene.description);
    println!(
        "  tank: x [{}, {}] m, y [{}, {}] m, walls {} m high (Z up, origin at the floor's centre)",
        t.x_min_m, t.x_max_m, t.y_min_m, t.y_max_m, t.z_max_m
    );
    println!("  obstacles: {}", resolved.obstacles.len());
    for (i, o) in resolved.obstacles.iter().enumerate() {
        let size = match (o.radius_m, o.half_extents_m) {
            (Some(r), _) => format!("radius {r} m"),
            (_, Some(h)) => format!(
                "half extents {} x {} m, yaw {} rad",
                h[0],
                h[1],
                o.yaw_rad.unwrap_or(0.0)
            ),
            _ => String::new(),
        };
        println!(
            "    [{i}] {} at ({}, {}) m, {size}, {} m high",
            o.shape, o.center_m[0], o.center_m[1], o.height_m
        );
    }
    let g = &scene.targets;
    println!(
        "  targets: {} on Lissajous paths, amplitudes U[{}, {}] m, frequencies a = {}, b = {}, speeds U({}, {}) m/s",
        g.count,
        g.amplitude_m[0],
        g.amplitude_m[1],
        g.frequency[0],
        g.frequency[1],
        g.speed_m_s[0],
        g.speed_m_s[1]
    );
    let k = &scene.task;
    println!(
        "  task: {} Hz control x {} physics substeps, horizon {} steps, sense radius {} m, lambda {} /s ({} per step)",
        k.control_hz,
        k.physics_substeps,
        k.horizon_steps,
        k.sense_radius_m,
        k.sigma_growth_per_s,
        k.sigma_growth_per_s * k.control_dt_s()
    );
    println!(
        "  air: hold {} m, wind OU mean {:?} m/s, std {} m/s; water: surface {} m, hold {} m, current OU mean {:?} m/s, std {} m/s",
        scene.air.hold_altitude_m,
        scene.air.wind.mean_m_s,
        scene.air.wind.std_m_s,
        scene.water.surface_z_m,
        scene.water.hold_z_m,
        scene.water.current.mean_m_s,
        scene.water.current.std_m_s
    );
    Ok(())
}

fn bench(scene: &str, domain: &str, policy: &str, steps: u64, seed: u64) -> Result<()> {
    let scene = Scene::load(scene)?;
    let domains: Vec<Domain> = if domain == "both" {
        Domain::ALL.to_vec()
    } else {
        vec![domain.parse()?]
    };
    let vehicle = VehicleParams::builtin();
    for d in domains {
        let report = bench_env(&scene, d, &vehicle, policy, steps, seed)?;
        print!("{report}");
    }
    Ok(())
}

fn sense(args: &SenseArgs) -> Result<()> {
    use huauv::sensors::bulk::{BackendChoice, BulkSensors, SensorConfig};
    use huauv::sensors::{LidarNoise, io};

    let scene = Scene::load(&args.scene)?;
    let lidar = match args.sensor.as_str() {
        "lidar" => true,
        "sonar" => false,
        other => {
            return Err(huauv::Error::Unknown {
                kind: "sensor",
                name: other.into(),
                expected: "lidar, sonar".into(),
            });
        }
    };
    if lidar && args.images.is_some() {
        return Err(huauv::Error::State("--images is for --sensor sonar".into()));
    }
    let backend: BackendChoice = args.backend.parse()?;
    let poses = io::read_poses_csv(&args.poses, &scene)?;
    let mut config = SensorConfig::paper(args.seed);
    if args.noise {
        config.lidar_noise = Some(LidarNoise::ust10lx(args.seed));
    }
    if args.noiseless {
        config.sonar_image = config.sonar_image.noiseless();
    }
    let mut sensors = BulkSensors::new(&scene, backend, config)?;
    eprintln!(
        "sense: {} poses, {} on {}",
        poses.len(),
        args.sensor,
        sensors.description()
    );
    if let Some(dir) = &args.images {
        std::fs::create_dir_all(dir).map_err(|source| huauv::Error::Io {
            path: dir.clone(),
            action: "create folder",
            source,
        })?;
    }

    let beams = if lidar {
        config.lidar.beams
    } else {
        config.sonar.beams
    };
    let batch = if lidar { 1024 } else { 64 };
    let mut ranges = vec![0.0f32; poses.len() * beams];
    let bar = indicatif::ProgressBar::new(poses.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} poses, {per_sec}, eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let digits = poses.len().to_string().len().max(5);
    for (k, chunk) in poses.chunks(batch).enumerate() {
        let first = k * batch;
        let out = &mut ranges[first * beams..(first + chunk.len()) * beams];
        if lidar {
            sensors.lidar_scans(chunk, first as u32, out)?;
        } else {
            let images = sensors.sonar_images(chunk, first as u32)?;
            for (i, img) in images.iter().enumerate() {
                out[i * beams..(i + 1) * beams].copy_from_slice(&img.first_return_m);
                if let Some(dir) = &args.images {
                    img.write_png(&dir.join(format!("sonar_{:0digits$}.png", first + i)))?;
                }
            }
        }
        bar.inc(chunk.len() as u64);
    }
    bar.finish_and_clear();
    if args.out.extension().is_some_and(|e| e == "npy") {
        io::write_npy(&args.out, &ranges, poses.len(), beams)?;
    } else {
        io::write_rows_csv(&args.out, &ranges, beams)?;
    }
    println!(
        "wrote {} x {} ranges (m) to {}{}",
        poses.len(),
        beams,
        args.out.display(),
        args.images
            .as_ref()
            .map(|d| format!(" and {} PNG images to {}", poses.len(), d.display()))
            .unwrap_or_default()
    );
    Ok(())
}

fn bench_sensors(scene: &str, backends: &str, batches: &str, seconds: f64) -> Result<()> {
    use huauv::sensors::bulk::BackendChoice;
    let scene = Scene::load(scene)?;
    let backends: Vec<BackendChoice> = backends
        .split(',')
        .map(|b| b.parse())
        .collect::<Result<_>>()?;
    let batches: Vec<usize> = batches
        .split(',')
        .map(|b| {
            b.trim()
                .parse::<usize>()
                .ok()
                .filter(|n| *n > 0)
                .ok_or_else(|| {
                    huauv::Error::State(format!("--batches: `{b}` is not a positive whole number"))
                })
        })
        .collect::<Result<_>>()?;
    let rows = huauv::bench::bench_sensors(&scene, &backends, &batches, seconds)?;
    println!(
        "{:<44} {:<20} {:>6} {:>12} {:>14} {:>16}",
        "backend", "sensor", "poses", "ms/call", "Mrays/s", "Mrays/s/thread"
    );
    for r in rows {
        println!(
            "{:<44} {:<20} {:>6} {:>12.4} {:>14.1} {:>16.1}",
            r.backend,
            r.sensor,
            r.poses,
            r.seconds_per_call * 1e3,
            r.rays_per_s() / 1e6,
            r.rays_per_s() / 1e6 / r.threads as f64
        );
    }
    Ok(())
}

fn parse_list<T>(what: &str, text: &str, parse: impl Fn(&str) -> Result<T>) -> Result<Vec<T>> {
    let items: Vec<T> = text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(parse)
        .collect::<Result<_>>()?;
    if items.is_empty() {
        return Err(huauv::Error::State(format!("--{what}: give at least one")));
    }
    Ok(items)
}

fn eval(args: &EvalArgs) -> Result<huauv::eval::EvalOutput> {
    use huauv::eval::harness::EvalSpec;
    use std::sync::atomic::AtomicBool;

    let scenes = parse_list("scenes", &args.scenes, Scene::load)?;
    let domains = parse_list("domains", &args.domains, |d| d.parse())?;
    if args.trials == 0 {
        return Err(huauv::Error::State("--trials must be at least 1".into()));
    }
    // Fail on an unknown policy before any work.
    policy_by_name(&args.policy, &scenes[0].task)?;
    let spec = EvalSpec {
        policy: args.policy.clone(),
        scenes,
        domains,
        trials: args.trials,
        horizon_steps: args.horizon,
        seed: args.seed,
        threads: args.threads,
    };
    let cells = spec.scenes.len() * spec.domains.len();
    let total = cells as u64 * spec.trials as u64;
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "eval {msg} {bar:40} {pos}/{len} trials, {elapsed} elapsed, eta {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message(args.policy.clone());
    let t0 = Instant::now();
    let cancel = AtomicBool::new(false);
    let output = huauv::eval::evaluate(
        &spec,
        &VehicleParams::builtin(),
        &|scene| policy_by_name(&args.policy, &scene.task),
        &args.out,
        args.force,
        &|_| bar.inc(1),
        &cancel,
    )?;
    bar.finish_and_clear();
    println!("{}", output.table_md);
    println!(
        "{} trials in {:.1} s; results in {}/ (trials.csv, summary.csv, table.md, {} plots)",
        total,
        t0.elapsed().as_secs_f64(),
        args.out.display(),
        output
            .files
            .iter()
            .filter(|f| f.extension().is_some_and(|e| e == "png"))
            .count()
    );
    Ok(output)
}

fn compare(a: &std::path::Path, b: &std::path::Path) -> Result<()> {
    let dt_s = Scene::builtin("env1")?.task.control_dt_s() as f64;
    print!("{}", huauv::eval::compare::compare_dirs(a, b, dt_s)?);
    Ok(())
}
