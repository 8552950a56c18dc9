//! `huauv`: the command-line shell over the library. Every command is a thin call into it.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};

use huauv::agents::policy_by_name;
use huauv::bench::bench_env;
use huauv::eval::run_episode;
use huauv::physics::VehicleParams;
use huauv::{Domain, MonitoringEnv, Result, Scene};

#[derive(Parser)]
#[command(
    name = "huauv",
    version,
    about = "Simulator and learning stack for hybrid aerial-underwater vehicles",
    long_about = "Persistent monitoring of moving targets by a hybrid aerial-underwater vehicle in a \
                  10 m x 10 m tank, in air (LiDAR) or under water (sonar). With no command, runs \
                  the default demo: one episode in Env 2 in each domain, with its summary."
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
    /// Policy: idle or random.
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
    let cli = Cli::parse();
    let outcome = match cli.command {
        Some(Command::Run(args)) => run(&args),
        Some(Command::Scene {
            command: SceneCommand::Check { file, json },
        }) => scene_check(&file, json),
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
    let scene = Scene::load(&args.scene)?;
    let domain: Domain = args.domain.parse()?;
    let vehicle = load_vehicle(&args.vehicle)?;
    let mut policy = policy_by_name(&args.policy, &scene.task)?;
    let mut env = MonitoringEnv::new(scene, domain, vehicle);
    let t0 = Instant::now();
    let summary = run_episode(&mut env, policy.as_mut(), args.seed, args.steps)?;
    let wall = t0.elapsed().as_secs_f64();
    print!("{summary}");
    println!(
        "  wall time {:.3} s ({:.0} steps/s)",
        wall,
        summary.steps as f64 / wall.max(1e-9)
    );
    Ok(())
}

/// The default job: one episode of Env 2 in each domain, summarised.
fn demo() -> Result<()> {
    println!(
        "huauv demo: Env 2 (four risers), the vehicle hovering in place (idle policy), seed 0, \
         in air and under water (where the current makes it drift)"
    );
    println!(
        "(see `huauv --help`; `huauv run --scene env1 --domain air --policy random` runs another episode)\n"
    );
    for domain in ["air", "water"] {
        run(&RunArgs {
            scene: "env2".into(),
            domain: domain.into(),
            policy: "idle".into(),
            steps: None,
            seed: 0,
            vehicle: None,
        })?;
        println!();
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
