//! `huauv`: the command-line shell over the library. Every command is a thin call into it.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Mutex;

use clap::{Parser, Subcommand};

use huauv::agents::policy_by_name;
use huauv::bench::bench_env;
use huauv::demo::{EvalOptions, JobObserver};
use huauv::learn::dsac::train::TrainOptions;
use huauv::physics::VehicleParams;
use huauv::{Domain, MonitoringEnv, Result, Scene};

#[derive(Parser)]
#[command(
    name = "huauv",
    version,
    about = "Simulator and learning stack for hybrid aerial-underwater vehicles",
    long_about = "Persistent monitoring of moving targets by a hybrid aerial-underwater vehicle in a \
                  10 m x 10 m tank, in air (LiDAR) or under water (sonar). With no command, runs \
                  the default demo: one recorded episode of the shipped DSAC policy under its safety \
                  guard in Env 2 under water, then a short evaluation in Env 2 in both domains beside \
                  Bug2, paired trial by trial, with the tables and plots."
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
    /// Train DSAC (in air, on LiDAR, by default) with parallel workers; checkpoints and metrics
    /// go into the run folder.
    ///
    /// `-h` lists the run's own flags; `--help` lists every flag, grouped by concern (episode,
    /// guard, network, schedule, telemetry). A recipe file (`--config FILE`, TOML with any
    /// subset of DSAC's settings) carries the rest; a flag given overrides the file.
    Train(TrainArgs),
    /// Distil a teacher policy (by default the shipped one under its guard) into a bare actor
    /// by DAgger: the actor learns the teacher's commands on the states its own driving reaches.
    ///
    /// `-h` lists the run's own flags; `--help` lists every flag, grouped by concern (schedule,
    /// guard, imitation). A recipe file (`--config FILE`, TOML with any subset of the
    /// distillation's settings) carries the rest; a flag given overrides the file.
    Distill(DistillArgs),
    /// Copy the actor of a training run's latest checkpoint into a policy folder (what
    /// `--policy dsac:FOLDER` loads; assets/policies/ holds the shipped one).
    ExportPolicy {
        /// The run folder (runs/NAME).
        run: PathBuf,
        /// The policy folder to write.
        out: PathBuf,
    },
    /// Paired differences and ratios between two evaluation folders.
    Compare {
        /// The first results folder (A).
        a: PathBuf,
        /// The second results folder (B).
        b: PathBuf,
    },
    /// Table I over evaluation folders, and each folder's paired ratio to a baseline per cell
    /// (from their trials.csv: committed results regenerate the README's tables).
    Report {
        /// The baseline's results folder (Bug2's, say).
        baseline: PathBuf,
        /// The other results folders.
        #[arg(required = true)]
        folders: Vec<PathBuf>,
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
    /// A built-in scene (env1, env2, crossing, crossing3d) or a path to a scene .toml file.
    #[arg(long, default_value = "env2")]
    scene: String,
    /// air or water: sets the medium, its disturbance and its sensor.
    #[arg(long, default_value = "water")]
    domain: String,
    /// Policy: idle, random, bug2, oracle, oracle-pursued, pursuit, distilled and distilled-bare (the shipped
    /// students of a teacher; once dsac, dsac-bare), dsac:PATH (a run or policy folder), dsac-sampled:PATH,
    /// ppo:PATH (a PPO run), or guarded:NAME (any of these under the safety guard).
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
    /// Frames (PNG files and Rerun images) every K control steps, and at the last step.
    #[arg(long, default_value_t = 10)]
    every: u32,
    /// Cameras of the frames: chase, top, both, or none (no frames sent to Rerun).
    #[arg(long, default_value = "both")]
    camera: String,
    /// With --png or --rerun: image size, WIDTHxHEIGHT in pixels.
    #[arg(long, default_value = "640x480")]
    size: String,
    /// A team of this many vehicles on the targets (`task.vehicles`): the policy is then a
    /// team policy (NAME per vehicle, greedy:NAME, team-oracle), and the frames and the
    /// recording show every vehicle in its own colour with its trail and its claim.
    #[arg(long, default_value_t = 1)]
    vehicles: u32,
    /// With --vehicles: where the vehicles start, same or alternate (one above the surface
    /// and one below, in a scene with a water level).
    #[arg(long, default_value = "same")]
    team_starts: String,
    #[command(flatten)]
    rerun: RerunArgs,
    /// Watch the episode live in a desktop window (the renderer's chase camera; C switches
    /// camera, Space pauses, Esc closes).
    #[cfg(feature = "window")]
    #[arg(long)]
    window: bool,
    /// With --window: simulated seconds per wall-clock second (0: as fast as it draws).
    #[cfg(feature = "window")]
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
}

/// Telemetry to Rerun (see the README for the entity paths).
#[derive(clap::Args, Clone)]
struct RerunArgs {
    /// save:PATH.rrd (a recording file) or connect:HOST:PORT (a viewer's gRPC proxy; plain
    /// `connect` is 127.0.0.1:9876). Repeat it to record and stream at once.
    #[arg(long = "rerun", value_name = "SINK")]
    sinks: Vec<String>,
    /// With --rerun, in water: log the sonar image every K steps; 0: never.
    #[arg(long, default_value_t = 10, value_name = "K")]
    rerun_image_every: u32,
}

impl RerunArgs {
    fn sinks(&self) -> Result<Vec<huauv::telemetry::SinkSpec>> {
        self.sinks.iter().map(|s| s.parse()).collect()
    }
}

#[derive(clap::Args)]
struct EvalArgs {
    /// Policy: idle, random, bug2, oracle, oracle-pursued, pursuit, distilled and distilled-bare (the shipped
    /// students of a teacher; once dsac, dsac-bare), dsac:PATH (a run or policy folder), dsac-sampled:PATH,
    /// ppo:PATH (a PPO run), or guarded:NAME (any of these under the safety guard).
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
    /// With --rerun: the trial recorded (rerun after the evaluation, the same episode bit for
    /// bit) in every cell, under eval/<scene>/<domain>/.
    #[arg(long, default_value_t = 0)]
    rerun_trial: u32,
    /// Comma-separated team sizes (1,2,3): Table I per size, with a team of the policy's
    /// vehicles sharing the targets (`greedy:NAME`: with the greedy assignment of the targets);
    /// writes team_trials.csv, team_summary.csv and team_table.md.
    #[arg(long, default_value = "")]
    vehicles: String,
    /// With --vehicles: where the team's vehicles start: same (all in the cell's domain) or
    /// alternate (vehicle k in the cell's domain when k is even, in the other when odd: in a
    /// scene with a water level, one above the surface and one below; the cell reads
    /// air+water).
    #[arg(long, default_value = "same")]
    team_starts: String,
    #[command(flatten)]
    rerun: RerunArgs,
}

impl EvalArgs {
    fn options(&self) -> EvalOptions {
        EvalOptions {
            policy: self.policy.clone(),
            scenes: self.scenes.clone(),
            domains: self.domains.clone(),
            trials: self.trials,
            horizon: self.horizon,
            seed: self.seed,
            out: self.out.clone(),
            force: self.force,
            threads: self.threads,
            rerun_trial: self.rerun_trial,
            sinks: self.rerun.sinks.clone(),
            rerun_image_every: self.rerun.rerun_image_every,
            vehicles: self.vehicles.clone(),
            team_starts: self.team_starts.clone(),
        }
    }
}

#[derive(clap::Args)]
struct DistillArgs {
    /// The policy to imitate: any policy name (guarded:distilled, guarded:pursuit, oracle, ...).
    #[arg(help_heading = "Run", long, default_value = "guarded:distilled")]
    teacher: String,
    /// Where the student starts: distilled (the shipped actor; once dsac), dsac:PATH, or new
    /// (fresh weights).
    #[arg(help_heading = "Run", long, default_value = "distilled")]
    student: String,
    /// With --student new: a TOML file of DSAC settings (as `train --config`) whose network
    /// settings the new student takes (hidden, sector_scale, target_order, target_velocity,
    /// range_memory_*, residual).
    #[arg(help_heading = "Run", long)]
    student_config: Option<PathBuf>,
    /// Built-in scenes or scene files, comma-separated (environment i in the (i mod n)-th).
    #[arg(help_heading = "Run", long, default_value = "env1,env2")]
    scene: String,
    /// The domain the student learns in (the paper trains in air only).
    #[arg(help_heading = "Run", long, default_value = "air")]
    domain: String,
    /// The run folder (new); the last round's policy is written in it (`dsac:FOLDER`), each
    /// round's in FOLDER/rounds/NN.
    #[arg(help_heading = "Run", long)]
    out: PathBuf,
    /// A TOML file of distillation settings (any subset; see `DistillConfig`). Flags below
    /// override it.
    #[arg(help_heading = "Run", long)]
    config: Option<PathBuf>,
    /// DAgger rounds (collect, then fit).
    #[arg(help_heading = "Schedule", hide_short_help = true, long)]
    rounds: Option<usize>,
    /// Environment steps gathered per round, over all environments.
    #[arg(help_heading = "Schedule", hide_short_help = true, long)]
    steps_per_round: Option<u64>,
    /// Adam steps on the dataset after each round's collection.
    #[arg(help_heading = "Schedule", hide_short_help = true, long)]
    updates_per_round: Option<usize>,
    /// beta: the teacher drives a step of round r with probability beta^r.
    #[arg(help_heading = "Schedule", hide_short_help = true, long)]
    teacher_share: Option<f32>,
    /// The number of the first round (to go on from an earlier distillation's student, with
    /// `--student dsac:RUN/rounds/NN`, where it ended).
    #[arg(help_heading = "Schedule", hide_short_help = true, long)]
    first_round: Option<usize>,
    /// The weight of a step on which the teacher's guard changed its policy's command.
    #[arg(help_heading = "Guard", hide_short_help = true, long)]
    guard_weight: Option<f32>,
    /// The share of episodes in which the student sees only the sonar's sectors (the teacher
    /// sees them all).
    #[arg(help_heading = "Imitation", hide_short_help = true, long)]
    narrow_view_share: Option<f32>,
    /// In those episodes the teacher sees the narrow view too, and so drives (and its guard
    /// acts) as it would under water.
    #[arg(help_heading = "Imitation", hide_short_help = true, long)]
    narrow_view_teacher: bool,
    /// The share of episodes in which the student drives through a safety guard of its own,
    /// as when it is evaluated guarded (the teacher labels the states it reaches so).
    #[arg(help_heading = "Guard", hide_short_help = true, long)]
    student_guard_share: Option<f32>,
    /// Where the student's own guard (run on every step) changes the student's command, the
    /// label is that guarded command instead of the teacher's: the student learns to correct
    /// its own intent, as its guard would.
    #[arg(help_heading = "Guard", hide_short_help = true, long)]
    own_guard_labels: bool,
    /// Clearance (m) the student's own guard keeps beyond the usual margin.
    #[arg(help_heading = "Guard", hide_short_help = true, long)]
    own_guard_margin: Option<f32>,
    /// In the narrow-view episodes, the clearance (m) the student's own guard keeps beyond the
    /// usual margin, in place of --own-guard-margin.
    #[arg(help_heading = "Guard", hide_short_help = true, long)]
    own_guard_margin_narrow: Option<f32>,
    /// How the student's command is scored against its label: squared (the labels' mean fits
    /// best) or absolute (their median: the majority wins where labels disagree).
    #[arg(help_heading = "Imitation", hide_short_help = true, long)]
    imitation_loss: Option<huauv::learn::distill::ImitationLoss>,
    /// Seeds the episodes, the mixing of teacher and student, the minibatches and a new
    /// student's first weights.
    #[arg(help_heading = "Run", long)]
    seed: Option<u64>,
}

impl DistillArgs {
    fn options(&self) -> Result<huauv::learn::distill::DistillOptions> {
        use huauv::learn::distill::{DistillConfig, DistillOptions};
        let mut config = match &self.config {
            Some(path) => DistillConfig::from_file(path)?,
            None => DistillConfig::default(),
        };
        config.rounds = self.rounds.unwrap_or(config.rounds);
        config.steps_per_round = self.steps_per_round.unwrap_or(config.steps_per_round);
        config.updates_per_round = self.updates_per_round.unwrap_or(config.updates_per_round);
        config.teacher_share = self.teacher_share.unwrap_or(config.teacher_share);
        config.first_round = self.first_round.unwrap_or(config.first_round);
        config.guard_weight = self.guard_weight.unwrap_or(config.guard_weight);
        config.narrow_view_share = self.narrow_view_share.unwrap_or(config.narrow_view_share);
        config.narrow_view_teacher |= self.narrow_view_teacher;
        config.student_guard_share = self
            .student_guard_share
            .unwrap_or(config.student_guard_share);
        config.own_guard_labels |= self.own_guard_labels;
        config.own_guard_margin_m = self.own_guard_margin.unwrap_or(config.own_guard_margin_m);
        config.own_guard_margin_narrow_m = self
            .own_guard_margin_narrow
            .or(config.own_guard_margin_narrow_m);
        config.imitation_loss = self.imitation_loss.unwrap_or(config.imitation_loss);
        config.seed = self.seed.unwrap_or(config.seed);
        config.validate("distill")?;
        Ok(DistillOptions {
            teacher: self.teacher.clone(),
            student: self.student.clone(),
            new_student: match &self.student_config {
                Some(path) => huauv::agents::dsac::DsacConfig::from_file(path)?,
                None => huauv::agents::dsac::DsacConfig::default(),
            },
            scene: self.scene.clone(),
            domain: self.domain.clone(),
            out: self.out.clone(),
            config,
            command: std::env::args().collect::<Vec<_>>().join(" "),
        })
    }
}

fn distill(args: &DistillArgs) -> Result<()> {
    let options = args.options()?;
    let bar = indicatif::ProgressBar::new(options.config.rounds as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "distill {bar:30} {pos}/{len} rounds, {elapsed} elapsed, eta {eta} | {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let outcome = huauv::learn::distill::run(&options, &mut |record| {
        bar.set_position(record.round as u64 + 1);
        bar.set_message(format!(
            "fresh error {:.4}, collisions {}/{}",
            record.fresh_error, record.collisions, record.episodes
        ));
    });
    bar.finish_and_clear();
    print!("{}", outcome?);
    Ok(())
}

#[derive(clap::Args)]
struct TrainArgs {
    /// A built-in scene (env1, env2, crossing, crossing3d) or a path to a scene .toml file; a comma-separated list
    /// trains in several at once (worker i in the (i mod n)-th).
    #[arg(help_heading = "Run", long, default_value = "env1")]
    scene: String,
    /// The training domain (the paper trains in air only).
    #[arg(help_heading = "Run", long, default_value = "air")]
    domain: String,
    /// Stop when this many episodes have finished (all workers together; a resumed run counts
    /// the episodes it already has).
    #[arg(help_heading = "Run", long, default_value_t = 2500)]
    episodes: u64,
    /// The run folder (new); or give --resume instead.
    #[arg(help_heading = "Run", long)]
    out: Option<PathBuf>,
    /// Continue the run in this folder from its checkpoint.
    #[arg(help_heading = "Run", long)]
    resume: Option<PathBuf>,
    /// The learner: dsac (the paper's: K workers sharing one replay buffer) or ppo (on the
    /// native vector env, from the task's reward alone; its --config is a PpoConfig).
    #[arg(help_heading = "Run", long, default_value = "dsac")]
    algo: String,
    /// Environments stepped together on the native vector env: with --algo ppo, or with
    /// --algo dsac (DSAC then collects from the vector env, bare, instead of K workers).
    #[arg(help_heading = "Run", long)]
    envs: Option<usize>,
    /// With --envs: environment steps to train for (whole rollouts or iterations).
    #[arg(help_heading = "Run", long)]
    env_steps: Option<u64>,
    /// With --envs: a policy folder every this many rollouts (--algo ppo) or iterations
    /// (--algo dsac), RUN/snapshots/<env steps>/ (for selection on validation seeds and
    /// learning curves); 0: none.
    #[arg(
        help_heading = "Run",
        hide_short_help = true,
        long,
        default_value_t = 0
    )]
    snapshot_every: u64,
    /// With --algo dsac --envs: the vector env's threads (0: one per core; PPO's is its
    /// config's `threads`).
    #[arg(help_heading = "Run", hide_short_help = true, long)]
    vector_threads: Option<usize>,
    /// A TOML file of DSAC settings (any subset; see `DsacConfig`). Flags below override it.
    #[arg(help_heading = "Run", long)]
    config: Option<PathBuf>,
    /// Parallel workers K.
    #[arg(help_heading = "Run", long)]
    workers: Option<usize>,
    #[arg(help_heading = "Run", long)]
    seed: Option<u64>,
    /// Control steps per training episode (default: the scene's horizon).
    #[arg(help_heading = "Episode", hide_short_help = true, long)]
    episode_steps: Option<u32>,
    /// Updates per environment step (the update-to-data ratio).
    #[arg(help_heading = "Schedule", hide_short_help = true, long)]
    updates_per_step: Option<f32>,
    #[arg(help_heading = "Schedule", hide_short_help = true, long)]
    warmup_steps: Option<u64>,
    #[arg(help_heading = "Schedule", hide_short_help = true, long)]
    batch_size: Option<usize>,
    #[arg(help_heading = "Network", hide_short_help = true, long)]
    hidden: Option<usize>,
    #[arg(help_heading = "Network", hide_short_help = true, long)]
    quantiles: Option<usize>,
    /// Quantile fractions: fixed (midpoints; the default) or iqn (sampled per row).
    #[arg(help_heading = "Network", hide_short_help = true, long)]
    fractions: Option<String>,
    /// Keep a soft-updated target actor for the target's next action.
    #[arg(help_heading = "Network", hide_short_help = true, long)]
    target_actor: bool,
    /// How the networks see the targets: pursued-first (the default: the pursued target's
    /// values first, the others by falling sigma) or given (the environment's order).
    #[arg(help_heading = "Network", hide_short_help = true, long)]
    target_order: Option<String>,
    /// How the range sectors enter the networks: linear (as observed; the default) or sqrt
    /// (more resolution near obstacles).
    #[arg(help_heading = "Network", hide_short_help = true, long)]
    sector_scale: Option<String>,
    /// Give the networks the targets' velocities too (by default they see the paper's
    /// positions-only input).
    #[arg(help_heading = "Network", hide_short_help = true, long)]
    target_velocity: bool,
    /// Train through the safety guard (Bug2's escape reflex, braking cap and deflection) that
    /// the policy will act under (`--policy guarded:dsac:RUN`). The default; the flag is kept
    /// so that older command lines still run.
    #[arg(
        help_heading = "Guard",
        hide_short_help = true,
        long,
        conflicts_with = "unguarded"
    )]
    guarded: bool,
    /// Train the bare network, without the safety guard (`guarded = false`).
    #[arg(help_heading = "Guard", hide_short_help = true, long)]
    unguarded: bool,
    /// Through the guard: which command the buffer holds where the guard overrides the
    /// network: executed (the guard's; the default) or proposed (the network's own, the guard
    /// being part of the environment).
    #[arg(help_heading = "Guard", hide_short_help = true, long)]
    guard_action: Option<String>,
    /// Through the guard: reward added on each step the guard changes the command (negative:
    /// a penalty, so the network learns to need it less; 0 by default).
    #[arg(
        help_heading = "Guard",
        hide_short_help = true,
        long,
        allow_hyphen_values = true
    )]
    guard_penalty: Option<f32>,
    /// Through the guard: weight of an imitation term in the actor's loss that pulls the
    /// network's action towards the guard's command where the guard overrode it (so that it
    /// needs the guard less; 0 by default).
    #[arg(help_heading = "Guard", hide_short_help = true, long)]
    guard_imitation: Option<f32>,
    /// Remember range returns for this long (s; 0, the default: not at all): the networks'
    /// sectors also read the returns seen in the last S seconds, placed in the world frame
    /// from the observation's own pose, so that a riser the sonar has passed is not forgotten
    /// (`range_memory_s`; the policy acts so wherever it is loaded).
    #[arg(help_heading = "Network", hide_short_help = true, long)]
    range_memory: Option<f32>,
    /// With --range-memory: returns nearer than this are remembered (m; 5 by default).
    #[arg(help_heading = "Network", hide_short_help = true, long)]
    range_memory_reach: Option<f32>,
    /// With --range-memory: which sectors read the memory: nearer (every sector, the nearer of
    /// what it sees and what is remembered; the default) or blind (only those that see nothing).
    #[arg(help_heading = "Network", hide_short_help = true, long)]
    range_memory_fill: Option<String>,
    /// When a training episode ends: fixed (after --episode-steps or a collision; the
    /// default), first-visit (at the first uncertainty reset or a collision: the paper's
    /// goal-reaching episodes) or visit-continue (each reset is terminal for the learner, but
    /// the vehicle carries on).
    #[arg(help_heading = "Episode", hide_short_help = true, long)]
    episode_end: Option<String>,
    /// A residual actor: none (the default: the actor's action is the command) or pursuit (the
    /// command is pure pursuit's plus the actor's correction, so learning starts from the
    /// heuristic; the policy acts so wherever it is loaded).
    #[arg(help_heading = "Network", hide_short_help = true, long)]
    residual: Option<String>,
    /// A checkpoint every this many updates.
    #[arg(help_heading = "Run", long)]
    checkpoint_every: Option<u64>,
    /// Reward shaping for training only: this much reward per metre of progress towards the
    /// pursued target (`approach_reward_per_m`, 2 by default; evaluation never shapes).
    #[arg(help_heading = "Episode", hide_short_help = true, long)]
    approach_reward: Option<f32>,
    /// Reward shaping for training only: this much reward per metre that the sensor's nearest
    /// reading is inside --clearance-margin (negative: a penalty; `task.clearance_reward_per_m`).
    #[arg(
        help_heading = "Episode",
        hide_short_help = true,
        long,
        allow_hyphen_values = true
    )]
    clearance_reward: Option<f32>,
    /// The clearance (m) inside which --clearance-reward applies.
    #[arg(help_heading = "Episode", hide_short_help = true, long)]
    clearance_margin: Option<f32>,
    /// With --rerun: record a deterministic episode of the current actor every N episodes.
    #[arg(
        help_heading = "Telemetry",
        hide_short_help = true,
        long,
        default_value_t = 100
    )]
    record_every: u64,
    /// save:PATH.rrd or connect:HOST:PORT (repeatable): training metrics and recorded episodes.
    #[arg(
        help_heading = "Telemetry",
        hide_short_help = true,
        long = "rerun",
        value_name = "SINK"
    )]
    sinks: Vec<String>,
    /// Where the learner runs: cpu (burn flex) or wgpu (needs the `gpu` cargo feature). The
    /// workers act on the CPU either way.
    #[arg(help_heading = "Run", long, default_value = "cpu")]
    device: String,
    /// Start the actor from this policy folder (a distilled student, or a run) instead of fresh
    /// weights, taking its network settings; it acts from the first step (no random warm-up
    /// unless --warmup-steps asks for one).
    #[arg(
        help_heading = "Schedule",
        hide_short_help = true,
        long,
        value_name = "POLICY_DIR"
    )]
    init_actor: Option<PathBuf>,
    /// With --init-actor: the log standard deviation its actor starts with in every state (a
    /// distilled actor was taught only its means).
    #[arg(
        help_heading = "Schedule",
        hide_short_help = true,
        long,
        allow_hyphen_values = true
    )]
    init_log_std: Option<f32>,
    /// The first N updates train the critics only, holding the actor and the temperature (so
    /// that an --init-actor's first steps follow a critic that knows it).
    #[arg(help_heading = "Schedule", hide_short_help = true, long)]
    actor_frozen_updates: Option<u64>,
    /// Weight of a pull of the actor towards the actions its buffer holds (TD3+BC's term), so
    /// that an --init-actor is left only as far as the critic's evidence pulls. 0: off.
    #[arg(help_heading = "Schedule", hide_short_help = true, long)]
    behaviour_imitation: Option<f32>,
}

impl TrainArgs {
    fn options(&self) -> TrainOptions {
        TrainOptions {
            scene: self.scene.clone(),
            domain: self.domain.clone(),
            episodes: self.episodes,
            out: self.out.clone(),
            resume: self.resume.clone(),
            config: self.config.clone(),
            workers: self.workers,
            seed: self.seed,
            episode_steps: self.episode_steps,
            updates_per_step: self.updates_per_step,
            warmup_steps: self.warmup_steps,
            batch_size: self.batch_size,
            hidden: self.hidden,
            quantiles: self.quantiles,
            fractions: self.fractions.clone(),
            target_actor: self.target_actor,
            target_order: self.target_order.clone(),
            sector_scale: self.sector_scale.clone(),
            target_velocity: self.target_velocity,
            guarded: match (self.guarded, self.unguarded) {
                (true, _) => Some(true),
                (_, true) => Some(false),
                _ => None,
            },
            guard_action: self.guard_action.clone(),
            guard_penalty: self.guard_penalty,
            guard_imitation: self.guard_imitation,
            range_memory: self.range_memory,
            range_memory_reach: self.range_memory_reach,
            range_memory_fill: self.range_memory_fill.clone(),
            episode_end: self.episode_end.clone(),
            residual: self.residual.clone(),
            checkpoint_every: self.checkpoint_every,
            approach_reward: self.approach_reward,
            clearance_reward: self.clearance_reward,
            clearance_margin: self.clearance_margin,
            record_every: self.record_every,
            sinks: self.sinks.clone(),
            device: self.device.clone(),
            command: std::env::args().collect::<Vec<_>>().join(" "),
            init_actor: self.init_actor.clone(),
            init_log_std: self.init_log_std,
            actor_frozen_updates: self.actor_frozen_updates,
            behaviour_imitation: self.behaviour_imitation,
        }
    }
}

#[derive(clap::Args)]
struct SenseArgs {
    /// A built-in scene (env1, env2, crossing, crossing3d) or a path to a scene .toml file.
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
    /// Environment steps per second a whole training loop consumes (rollouts, inference and
    /// updates) against the vector env's own figure at the same envs, from one run.
    Train {
        /// ppo, or dsac (DSAC collecting from the vector env, bare).
        #[arg(long, default_value = "ppo")]
        algo: String,
        #[arg(long, default_value_t = 256)]
        envs: usize,
        /// Timed iterations (rollout and update), after one untimed one.
        #[arg(long, default_value_t = 3)]
        iterations: u64,
        #[arg(long, default_value = "env2")]
        scene: String,
        #[arg(long, default_value = "air")]
        domain: String,
        /// A TOML file of settings (any subset): a `PpoConfig` with --algo ppo (--envs
        /// overrides it), a `DsacConfig` with --algo dsac.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Vector env threads (0: one per core).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// With --algo ppo: the update overlapped with the next rollout (the config's
        /// `overlap_update`).
        #[arg(long)]
        overlap_update: bool,
    },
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
    /// Time of one full DSAC update (batch 256, hidden 256x256, 64 quantiles by default).
    Dsac {
        #[arg(long, default_value_t = 50)]
        updates: usize,
        #[arg(long, default_value_t = 256)]
        batch_size: usize,
        #[arg(long, default_value_t = 256)]
        hidden: usize,
        #[arg(long, default_value_t = 64)]
        quantiles: usize,
        /// cpu or wgpu (`gpu` feature).
        #[arg(long, default_value = "cpu")]
        device: String,
        /// fixed or iqn quantile fractions.
        #[arg(long, default_value = "fixed")]
        fractions: String,
    },
    /// Cost of telemetry per step: the same episodes with it off, then logging to Rerun.
    Telemetry {
        #[arg(long, default_value = "env2")]
        scene: String,
        #[arg(long, default_value = "water")]
        domain: String,
        #[arg(long, default_value = "bug2")]
        policy: String,
        #[arg(long, default_value_t = 5000)]
        steps: u64,
        /// Where to log: save:PATH.rrd or connect:HOST:PORT (repeatable).
        #[arg(
            long = "rerun",
            value_name = "SINK",
            default_value = "save:bench_telemetry.rrd"
        )]
        sinks: Vec<String>,
        /// Sonar images every K steps (water); 0: none.
        #[arg(long, default_value_t = 10)]
        image_every: u32,
    },
    /// Steps per second of the vector env under Python's native vector env, at several sizes.
    Vector {
        #[arg(long, default_value = "env2")]
        scene: String,
        #[arg(long, default_value = "air")]
        domain: String,
        /// Comma-separated env counts.
        #[arg(long, default_value = "1,16,64,256")]
        envs: String,
        /// Worker threads (0: one per core).
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Minimum time per measurement (s).
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Vehicles per team (`task.vehicles`): each env count is then rows, teams of this
        /// many vehicles (a multiple of it).
        #[arg(long, default_value_t = 1)]
        vehicles: u32,
    },
    /// Frames per second of the off-screen renderer (render and read back), per camera.
    Render {
        #[arg(long, default_value = "env2")]
        scene: String,
        #[arg(long, default_value = "water")]
        domain: String,
        /// Image width (px).
        #[arg(long, default_value_t = 640)]
        width: u32,
        /// Image height (px).
        #[arg(long, default_value_t = 480)]
        height: u32,
        /// Timed frames per camera.
        #[arg(long, default_value_t = 200)]
        frames: usize,
        /// Untimed frames per camera before them (first-use costs).
        #[arg(long, default_value_t = 10)]
        warmup: usize,
        /// chase, top or both.
        #[arg(long, default_value = "both")]
        views: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Every GPU path against the CPU on this machine (bulk sensors, renderer, DSAC learner):
    /// one table, also written as CSV. `benches/gpu.sh` builds with the `gpu` feature and runs
    /// it. Fails when any measurement fails or gives no figure.
    Gpu {
        /// Small sizes, seconds on a software adapter: a check that every path runs.
        #[arg(long)]
        smoke: bool,
        /// Folder of gpu_bench.csv (created if missing).
        #[arg(long, default_value = ".")]
        out: std::path::PathBuf,
        #[arg(long, default_value = "env2")]
        scene: String,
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
        /// Also a team of this many vehicles (`task.vehicles`), beside the single vehicle:
        /// vehicle-steps per second and their ratio to the single env's steps per second.
        #[arg(long)]
        vehicles: Option<u32>,
    },
}

/// rapier allocates and frees small buffers every physics substep; mimalloc serves them from
/// thread-local pages (about 8 % more env steps per second than glibc's malloc here). The
/// library leaves the allocator to the program that links it.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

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
        Some(Command::Eval(args)) => {
            huauv::demo::run_eval(&args.options(), &Terminal::default()).map(|_| ())
        }
        Some(Command::Compare { a, b }) => compare(&a, &b),
        Some(Command::Report { baseline, folders }) => report(&baseline, &folders),
        Some(Command::Train(args)) => train(&args),
        Some(Command::Distill(args)) => distill(&args),
        Some(Command::ExportPolicy { run, out }) => (|| {
            let dir = huauv::agents::dsac::policy_dir(&run);
            let state = dir.join(huauv::learn::dsac::checkpoint::STATE_FILE);
            let notes = format!("exported from {} by huauv export-policy", run.display());
            match huauv::agents::dsac::policy_file::trained_by(&dir)?.as_str() {
                "ppo" => huauv::learn::ppo::checkpoint::export_policy(&dir, &out, &notes)?,
                _ => huauv::learn::dsac::checkpoint::export_policy(&dir, &out, &notes)?,
            }
            println!("wrote {} (from {})", out.display(), state.display());
            Ok(())
        })(),
        Some(Command::Bench {
            command:
                BenchCommand::Train {
                    algo,
                    envs,
                    iterations,
                    scene,
                    domain,
                    config,
                    threads,
                    overlap_update,
                },
        }) => (|| {
            if algo == "dsac" {
                if overlap_update {
                    return Err(huauv::Error::State(
                        "bench train: --overlap-update is a setting of --algo ppo".into(),
                    ));
                }
                let cfg = match &config {
                    Some(path) => huauv::agents::dsac::DsacConfig::from_file(path)?,
                    None => huauv::agents::dsac::DsacConfig::default(),
                };
                let scene = huauv::Scene::load(&scene)?;
                let report = huauv::bench::bench_train_dsac(
                    &scene,
                    domain.parse()?,
                    &cfg,
                    envs,
                    threads,
                    iterations,
                )?;
                print!("{report}");
                return Ok(());
            }
            if algo != "ppo" {
                return Err(huauv::Error::State(format!(
                    "bench train: unknown --algo {algo} (expected ppo or dsac)"
                )));
            }
            let mut cfg = huauv::learn::ppo::PpoConfig::from_file(config.as_deref())?;
            cfg.envs = envs;
            cfg.threads = threads;
            cfg.overlap_update |= overlap_update;
            cfg.validate("bench train")?;
            let scene = huauv::Scene::load(&scene)?;
            let report = huauv::bench::bench_train_ppo(&scene, domain.parse()?, &cfg, iterations)?;
            print!("{report}");
            Ok(())
        })(),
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
                    vehicles,
                },
        }) => bench(&scene, &domain, &policy, steps, seed, vehicles),
        Some(Command::Bench {
            command:
                BenchCommand::Vector {
                    scene,
                    domain,
                    envs,
                    threads,
                    seconds,
                    seed,
                    vehicles,
                },
        }) => bench_vector(&scene, &domain, &envs, threads, seconds, seed, vehicles),
        Some(Command::Bench {
            command:
                BenchCommand::Telemetry {
                    scene,
                    domain,
                    policy,
                    steps,
                    sinks,
                    image_every,
                },
        }) => (|| {
            let sinks = sinks
                .iter()
                .map(|s| s.parse())
                .collect::<Result<Vec<_>>>()?;
            let report = huauv::bench::bench_telemetry(
                &Scene::load(&scene)?,
                domain.parse()?,
                &VehicleParams::builtin(),
                &policy,
                steps,
                0,
                &sinks,
                image_every,
            )?;
            print!("{report}");
            Ok(())
        })(),
        Some(Command::Bench {
            command:
                BenchCommand::Dsac {
                    updates,
                    batch_size,
                    hidden,
                    quantiles,
                    device,
                    fractions,
                },
        }) => (|| {
            let config = huauv::agents::dsac::DsacConfig {
                batch_size,
                hidden,
                quantiles,
                fractions: fractions.parse()?,
                ..Default::default()
            };
            let device: huauv::learn::dsac::algorithm::LearnerDevice = device.parse()?;
            print!(
                "{}",
                huauv::bench::bench_dsac(&config, 45, updates, device)?
            );
            Ok(())
        })(),
        Some(Command::Bench {
            command:
                BenchCommand::Render {
                    scene,
                    domain,
                    width,
                    height,
                    frames,
                    warmup,
                    views,
                    seed,
                },
        }) => (|| {
            let scene = Scene::load(&scene)?;
            let rows = huauv::bench::bench_render(
                &scene,
                domain.parse()?,
                width,
                height,
                frames,
                warmup,
                &huauv::render::CameraView::parse_list(&views)?,
                seed,
            )?;
            let Some(first) = rows.first() else {
                return Ok(());
            };
            let software = if first.software {
                format!(" ({})", huauv::bench::SOFTWARE_MARK)
            } else {
                String::new()
            };
            println!(
                "bench render: scene {} | domain {domain} | {width}x{height} | {frames} frames \
                 per camera after {warmup} | render + readback on {}{software} | renderer built \
                 in {:.1} ms",
                scene.name,
                first.adapter,
                first.build_seconds * 1e3
            );
            println!("{:<6} {:>10} {:>10}", "camera", "ms/frame", "frames/s");
            for r in rows {
                println!(
                    "{:<6} {:>10.3} {:>10.1}",
                    r.view.name(),
                    r.seconds_per_frame * 1e3,
                    r.frames_per_s()
                );
            }
            Ok(())
        })(),
        Some(Command::Bench {
            command: BenchCommand::Gpu { smoke, out, scene },
        }) => (|| {
            let plan = if smoke {
                huauv::bench::GpuBenchPlan::smoke(&scene)
            } else {
                huauv::bench::GpuBenchPlan::full(&scene)
            };
            std::fs::create_dir_all(&out).map_err(|source| huauv::Error::Io {
                path: out.clone(),
                action: "create folder",
                source,
            })?;
            let table = huauv::bench::bench_gpu(&plan)?;
            print!("{table}");
            let csv = out.join("gpu_bench.csv");
            table.write_csv(&csv)?;
            println!("wrote {}", csv.display());
            let failures = table.failures();
            if !failures.is_empty() {
                return Err(huauv::Error::State(format!(
                    "bench gpu: {} of {} measurements failed or gave no figure (listed above)",
                    failures.len(),
                    table.rows.len()
                )));
            }
            Ok(())
        })(),
        None => huauv::demo::run_demo(&Default::default(), &Terminal::default()).map(|_| ()),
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

fn parse_size(text: &str) -> Result<(u32, u32)> {
    text.split_once('x')
        .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)))
        .filter(|(w, h)| *w > 0 && *h > 0)
        .ok_or_else(|| {
            huauv::Error::State(format!(
                "--size `{text}`: expected WIDTHxHEIGHT, e.g. 640x480"
            ))
        })
}

/// Prints a job's text (stdout) and notes (stderr), and draws its evaluations' progress.
#[derive(Default)]
struct Terminal {
    bar: Mutex<Option<indicatif::ProgressBar>>,
}

impl Terminal {
    fn bar(&self) -> std::sync::MutexGuard<'_, Option<indicatif::ProgressBar>> {
        self.bar.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl JobObserver for Terminal {
    fn print(&self, text: &str) {
        print!("{text}");
    }

    fn note(&self, text: &str) {
        eprint!("{text}");
    }

    fn eval_started(&self, policy: &str, trials: u64) {
        let bar = indicatif::ProgressBar::new(trials);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "eval {msg} {bar:40} {pos}/{len} trials, {elapsed} elapsed, eta {eta}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar.set_message(policy.to_string());
        *self.bar() = Some(bar);
    }

    fn eval_trial(&self) {
        if let Some(bar) = self.bar().as_ref() {
            bar.inc(1);
        }
    }

    fn eval_finished(&self) {
        if let Some(bar) = self.bar().take() {
            bar.finish_and_clear();
        }
    }
}

/// The recording (with its opening note printed) and the frames (for PNG files, for Rerun, or
/// both) that `huauv run` asked for, recording named `name`.
fn open_run_outputs(
    args: &RunArgs,
    scene: &Scene,
    domain: Domain,
    views: Vec<huauv::render::CameraView>,
    name: &str,
) -> Result<(
    Option<huauv::telemetry::Telemetry>,
    Option<huauv::render::FrameSequence>,
)> {
    use huauv::telemetry::{open_frames, open_telemetry};
    let telemetry = open_telemetry(name, &args.rerun.sinks()?)?;
    if let Some(t) = &telemetry {
        eprint!("{}", t.opening_note());
    }
    let want_frames = args.png.is_some() || telemetry.is_some();
    let frames = if want_frames {
        let size = parse_size(&args.size)?;
        let opened = open_frames(scene, domain, views, size, args.every, args.png.clone())?;
        if let Some(note) = &opened.note {
            eprint!("{note}");
        }
        opened.frames
    } else {
        None
    };
    Ok((telemetry, frames))
}

/// The end of `huauv run`: the wall time, the PNG count and the recording's report.
fn finish_run_outputs(
    args: &RunArgs,
    wall_s: f64,
    steps: u32,
    what: &str,
    frames: Option<&huauv::render::FrameSequence>,
    telemetry: Option<huauv::telemetry::Telemetry>,
) -> Result<()> {
    println!(
        "  wall time {wall_s:.3} s ({:.0} {what}/s)",
        steps as f64 / wall_s.max(1e-9)
    );
    if let (Some(dir), Some(f)) = (&args.png, frames) {
        println!("  {} PNG frames in {}", f.written(), dir.display());
    }
    if let Some(report) = huauv::telemetry::finish_telemetry(telemetry)? {
        eprint!("{report}");
    }
    Ok(())
}

fn run(args: &RunArgs) -> Result<()> {
    use huauv::render::CameraView;
    use huauv::telemetry::record_episode;

    let mut scene = Scene::load(&args.scene)?;
    let domain: Domain = args.domain.parse()?;
    let vehicle = load_vehicle(&args.vehicle)?;
    if args.vehicles != 1 {
        scene.task.vehicles = args.vehicles;
        scene.validate("--vehicles")?;
        return run_team(args, scene, domain, vehicle);
    }
    let mut policy = policy_by_name(&args.policy, &scene.task)?;
    let views = match args.camera.as_str() {
        "none" => Vec::new(),
        other => CameraView::parse_list(other)?,
    };
    #[cfg(feature = "window")]
    if args.window {
        use huauv::render::window::{LiveViewOptions, run_live_view};
        let mut env = MonitoringEnv::new(scene, domain, vehicle);
        let steps = run_live_view(
            &mut env,
            policy.as_mut(),
            args.seed,
            LiveViewOptions {
                view: views.first().copied().unwrap_or(CameraView::Chase),
                size: parse_size(&args.size)?,
                speed: args.speed,
                max_steps: args.steps,
            },
        )?;
        println!("live view: {steps} steps");
        return Ok(());
    }
    let name = format!(
        "run {} {domain} {} seed {}",
        scene.name, args.policy, args.seed
    );
    let (mut telemetry, mut frames) = open_run_outputs(args, &scene, domain, views, &name)?;
    let mut env = MonitoringEnv::new(scene, domain, vehicle);
    let recorded = record_episode(
        &mut env,
        policy.as_mut(),
        args.seed,
        args.steps,
        telemetry.as_mut(),
        frames.as_mut(),
        "",
        args.rerun.rerun_image_every,
    )?;
    if let Some(w) = recorded.frame_warning() {
        eprint!("{w}");
    }
    let summary = &recorded.summary;
    print!("{summary}");
    finish_run_outputs(
        args,
        recorded.wall_s,
        summary.steps,
        "steps",
        frames.as_ref(),
        telemetry,
    )
}

/// `huauv run --vehicles N`: one team episode, its frames and recording.
fn run_team(args: &RunArgs, scene: Scene, domain: Domain, vehicle: VehicleParams) -> Result<()> {
    use huauv::agents::team::TeamPolicy;
    use huauv::eval::team::TeamStarts;
    use huauv::render::CameraView;
    use huauv::telemetry::record_team_episode;
    let n = scene.task.vehicles as usize;
    let starts: TeamStarts = args.team_starts.parse()?;
    let mut policy = TeamPolicy::by_name(&args.policy, &scene.task, n)?;
    policy.prepare(&scene, &vehicle)?;
    let mut team =
        huauv::team::TeamEnv::with_domains(scene.clone(), &starts.domains(domain, n), vehicle)?;
    let views = match args.camera.as_str() {
        "none" => Vec::new(),
        other => CameraView::parse_list(other)?,
    };
    let name = format!(
        "run {} {} {} vehicles {} seed {}",
        scene.name,
        starts.label(domain),
        n,
        args.policy,
        args.seed
    );
    let (mut telemetry, mut frames) = open_run_outputs(args, &scene, domain, views, &name)?;
    let recorded = record_team_episode(
        &mut team,
        &mut policy,
        args.seed,
        args.steps,
        telemetry.as_mut(),
        frames.as_mut(),
    )?;
    if let Some(e) = &recorded.frame_error {
        eprintln!("warning: frames stopped early: {e}");
    }
    let s = &recorded.stats;
    println!(
        "team of {n} ({}) in {} {}: {} steps ({:.1} s), mean sigma {:.4}, largest {:.3}, longest unwatched {:.1} s, visits {:?} (by vehicle {:?}), collided {:?}",
        args.policy,
        scene.name,
        starts.label(domain),
        s.steps,
        s.time_s,
        s.mean_sigma(),
        s.max_sigma,
        s.longest_gap_s(),
        s.visits,
        s.visits_by_vehicle,
        s.collided
    );
    finish_run_outputs(
        args,
        recorded.wall_s,
        s.steps,
        "team steps",
        frames.as_ref(),
        telemetry,
    )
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

fn bench(
    scene: &str,
    domain: &str,
    policy: &str,
    steps: u64,
    seed: u64,
    vehicles: Option<u32>,
) -> Result<()> {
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
        if let Some(n) = vehicles {
            let team_steps = steps.div_ceil(n.max(1) as u64);
            let per_vehicle =
                huauv::bench::time_team_steps(&scene, d, &vehicle, n, policy, team_steps, seed)?;
            println!(
                "  team of {n}: {per_vehicle:.0} vehicle-steps/s ({:.0} % of the single env's {:.0} steps/s)",
                100.0 * per_vehicle / report.env_steps_per_s,
                report.env_steps_per_s
            );
        }
    }
    Ok(())
}

fn sense(args: &SenseArgs) -> Result<()> {
    use huauv::sensors::bulk::{SenseOptions, SensorKind, sense_poses};
    use huauv::sensors::io;

    let scene = Scene::load(&args.scene)?;
    let kind: SensorKind = args.sensor.parse()?;
    if kind == SensorKind::Lidar && args.images.is_some() {
        return Err(huauv::Error::State("--images is for --sensor sonar".into()));
    }
    let options = SenseOptions {
        backend: args.backend.parse()?,
        lidar_noise: args.noise,
        sonar_noiseless: args.noiseless,
        seed: args.seed,
    };
    let poses = io::read_poses_csv(&args.poses, &scene)?;
    if let Some(dir) = &args.images {
        std::fs::create_dir_all(dir).map_err(|source| huauv::Error::Io {
            path: dir.clone(),
            action: "create folder",
            source,
        })?;
    }
    let bar = indicatif::ProgressBar::new(poses.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} poses, {per_sec}, eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let digits = poses.len().to_string().len().max(5);
    let mut write_png = |i: usize, img: &huauv::sensors::SonarImage| -> Result<()> {
        match &args.images {
            Some(dir) => img.write_png(&dir.join(format!("sonar_{i:0digits$}.png"))),
            None => Ok(()),
        }
    };
    let sensed = sense_poses(
        &scene,
        kind,
        &poses,
        &options,
        Some(&mut write_png),
        &mut |done| bar.set_position(done as u64),
    )?;
    bar.finish_and_clear();
    eprintln!(
        "sense: {} poses, {} on {}",
        poses.len(),
        args.sensor,
        sensed.backend
    );
    if args.out.extension().is_some_and(|e| e == "npy") {
        io::write_npy(&args.out, &sensed.ranges_m, poses.len(), sensed.beams)?;
    } else {
        io::write_rows_csv(&args.out, &sensed.ranges_m, sensed.beams)?;
    }
    println!(
        "wrote {} x {} ranges (m) to {}{}",
        poses.len(),
        sensed.beams,
        args.out.display(),
        args.images
            .as_ref()
            .map(|d| format!(" and {} PNG images to {}", poses.len(), d.display()))
            .unwrap_or_default()
    );
    Ok(())
}

/// A comma-separated list of positive whole numbers (`flag` names it in the error).
fn positive_list(list: &str, flag: &str) -> Result<Vec<usize>> {
    list.split(',')
        .map(|b| {
            b.trim()
                .parse::<usize>()
                .ok()
                .filter(|n| *n > 0)
                .ok_or_else(|| {
                    huauv::Error::State(format!("{flag}: `{b}` is not a positive whole number"))
                })
        })
        .collect()
}

fn bench_vector(
    scene: &str,
    domain: &str,
    envs: &str,
    threads: usize,
    seconds: f64,
    seed: u64,
    vehicles: u32,
) -> Result<()> {
    let mut scene = Scene::load(scene)?;
    scene.task.vehicles = vehicles;
    scene.validate("--vehicles")?;
    let domain: Domain = domain.parse()?;
    let envs = positive_list(envs, "--envs")?;
    let rows = huauv::bench::bench_vector_env(
        &scene,
        domain,
        &VehicleParams::builtin(),
        &envs,
        threads,
        seconds,
        seed,
    )?;
    println!(
        "bench vector: scene {} | domain {domain} | {} | uniform actions in [-1, 1] | env steps are vehicle-steps simulated",
        scene.name,
        if vehicles == 1 {
            "one vehicle per env".to_string()
        } else {
            format!("teams of {vehicles} vehicles")
        }
    );
    println!(
        "{:>6} {:>8} {:>14} {:>18} {:>18}",
        "envs", "threads", "env steps/s", "env steps/s/core", "env steps/CPU-s"
    );
    for r in rows {
        println!(
            "{:>6} {:>8} {:>14.0} {:>18.0} {:>18.0}",
            r.envs,
            r.threads,
            r.env_steps_per_s,
            r.env_steps_per_s_per_core(),
            r.env_steps_per_cpu_s
        );
    }
    Ok(())
}

fn bench_sensors(scene: &str, backends: &str, batches: &str, seconds: f64) -> Result<()> {
    use huauv::sensors::bulk::BackendChoice;
    let scene = Scene::load(scene)?;
    let backends: Vec<BackendChoice> = backends
        .split(',')
        .map(|b| b.parse())
        .collect::<Result<_>>()?;
    let batches = positive_list(batches, "--batches")?;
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

fn train(args: &TrainArgs) -> Result<()> {
    match args.algo.as_str() {
        "dsac" => {}
        "ppo" => return train_ppo(args),
        other => {
            return Err(huauv::Error::State(format!(
                "train: unknown --algo `{other}` (expected dsac or ppo)"
            )));
        }
    }
    if args.envs.is_some() {
        return train_dsac_vector(args);
    }
    if args.snapshot_every != 0 || args.vector_threads.is_some() {
        return Err(huauv::Error::State(
            "train: --snapshot-every and --vector-threads are settings of a run on the native vector env (--envs N); the K workers' run keeps its checkpoint (export one with `huauv export-policy`)".into(),
        ));
    }
    if args.env_steps.is_some() {
        return Err(huauv::Error::State(
            "train: --env-steps sizes a run on the native vector env: give --envs N too (without --envs, DSAC's run is sized by --workers and --episodes)".into(),
        ));
    }
    let bar = indicatif::ProgressBar::new(args.episodes);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "train {bar:30} {pos}/{len} episodes, {elapsed} elapsed, eta {eta} | {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut observer = TrainProgress {
        bar: &bar,
        last_return: f64::NAN,
        last_sigma: f64::NAN,
    };
    let outcome = huauv::learn::dsac::train::run(&args.options(), &mut observer);
    bar.finish_and_clear();
    let outcome = outcome?;
    print!("{outcome}");
    if let Some(report) = &outcome.telemetry {
        eprint!("{report}");
    }
    Ok(())
}

/// `huauv train --algo dsac --envs N`: DSAC collecting from the native vector env
/// (`learn::dsac::vector`), bare. It takes DSAC's settings (--config, the schedule and network
/// flags); what only the workers' path has is refused, not ignored.
fn train_dsac_vector(args: &TrainArgs) -> Result<()> {
    use huauv::learn::dsac::train::TrainOptions;
    use huauv::learn::dsac::vector::{VectorOptions, train};
    let options = args.options();
    let defaults = TrainOptions::default();
    let refused = [
        (
            "--resume (this path does not resume yet)",
            options.resume.is_some(),
        ),
        (
            "--workers (the envs replace them)",
            options.workers.is_some(),
        ),
        (
            "--episodes (the run is sized by --env-steps)",
            options.episodes != defaults.episodes,
        ),
        (
            "--guarded (this path trains the bare network)",
            options.guarded == Some(true),
        ),
        ("--guard-action", options.guard_action.is_some()),
        ("--guard-penalty", options.guard_penalty.is_some()),
        ("--init-actor", options.init_actor.is_some()),
        ("--init-log-std", options.init_log_std.is_some()),
        ("--rerun", options.sinks != defaults.sinks),
        (
            "--device (the learner runs on the CPU here)",
            options.device != defaults.device,
        ),
    ];
    let given: Vec<&str> = refused.iter().filter(|r| r.1).map(|r| r.0).collect();
    if !given.is_empty() {
        return Err(huauv::Error::State(format!(
            "train --algo dsac --envs: not offered on the vector env: {}",
            given.join(", ")
        )));
    }
    let out = options.out.clone().ok_or_else(|| {
        huauv::Error::State("train --algo dsac --envs: give the run folder with --out".into())
    })?;
    let spec = options.spec()?;
    let envs = args.envs.unwrap_or(256);
    let env_steps = args.env_steps.unwrap_or(1_000_000);
    let mut vector = VectorOptions::new(spec.scenes, spec.domain, spec.config, envs, env_steps);
    vector.out = Some(out.clone());
    vector.snapshot_every = args.snapshot_every;
    vector.threads = args.vector_threads.unwrap_or(0);
    vector.notes = spec.notes;
    vector.check()?;
    let per_iteration = vector.iteration_env_steps();
    let iterations = env_steps.div_ceil(per_iteration).max(1);
    let bar = indicatif::ProgressBar::new(iterations);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "train dsac {bar:30} {pos}/{len} iterations, {elapsed} elapsed, eta {eta} | {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let outcome = train(&vector, &mut |r| {
        bar.set_position(r.iteration + 1);
        bar.set_message(format!(
            "return {:.1}, {} collisions, {} updates, {:.0} steps/s",
            r.mean_return,
            r.collisions,
            r.updates,
            r.consumed_per_s(per_iteration)
        ));
    });
    bar.finish_and_clear();
    let outcome = outcome?;
    let last = outcome.iterations.last().copied().unwrap_or_default();
    println!(
        "dsac on the vector env: {} env steps, {} updates in {} iterations; last iteration: mean return {:.2} over {} episodes, {} collisions",
        outcome.progress.env_steps,
        outcome.progress.updates,
        outcome.iterations.len(),
        last.mean_return,
        last.episodes,
        last.collisions
    );
    println!(
        "policy: {} (evaluate with --policy dsac:{}); per-iteration log in iterations.csv; a checkpoint every {} iterations",
        out.display(),
        out.display(),
        vector.checkpoint_every
    );
    Ok(())
}

/// `huauv train --algo ppo`: the PPO settings from --config (a PpoConfig) and the flags PPO
/// shares with DSAC's run; a DSAC-only flag is refused, not ignored.
fn train_ppo(args: &TrainArgs) -> Result<()> {
    use huauv::learn::dsac::train::TrainOptions;
    use huauv::learn::ppo::PpoSettings;
    if args.vector_threads.is_some() {
        return Err(huauv::Error::State(
            "train --algo ppo: --vector-threads is --algo dsac's; PPO's vector env threads are its config's `threads`".into(),
        ));
    }
    let mut others = args.options();
    let defaults = TrainOptions::default();
    others.scene = defaults.scene.clone();
    others.domain = defaults.domain.clone();
    others.out = defaults.out.clone();
    others.config = defaults.config.clone();
    others.seed = defaults.seed;
    others.episode_steps = defaults.episode_steps;
    others.hidden = defaults.hidden;
    others.command = defaults.command.clone();
    others.resume = defaults.resume.clone();
    if others != defaults {
        return Err(huauv::Error::State(
            "train --algo ppo: a DSAC-only flag was given; PPO takes --scene (one or a comma-separated list), --domain, --out, --config (PPO settings), --seed, --episode-steps, --hidden, --envs and --env-steps (see `huauv train --help`)".into(),
        ));
    }
    let options = PpoSettings {
        scene: Some(args.scene.clone()),
        domain: Some(args.domain.clone()),
        out: args.out.clone(),
        resume: args.resume.clone(),
        config: args.config.clone(),
        envs: args.envs,
        seed: args.seed,
        episode_steps: args.episode_steps,
        hidden: args.hidden,
        env_steps: args.env_steps,
        snapshot_every: Some(args.snapshot_every),
        checkpoint_every: None,
    }
    .options()?;
    let (config, env_steps) = (options.config.clone(), options.env_steps);
    let out = options.out.clone().unwrap_or_default();
    let iterations = env_steps.div_ceil(config.batch_size() as u64).max(1);
    let bar = indicatif::ProgressBar::new(iterations);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "train ppo {bar:30} {pos}/{len} rollouts, {elapsed} elapsed, eta {eta} | {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let outcome = huauv::learn::ppo::train(&options, &mut |r| {
        bar.set_position(r.iteration + 1);
        bar.set_message(format!(
            "return {:.1}, {} collisions, {:.0} steps/s",
            r.mean_return,
            r.collisions,
            r.consumed_per_s(config.batch_size() as u64)
        ));
    });
    bar.finish_and_clear();
    let outcome = outcome?;
    let last = outcome.iterations.last().copied().unwrap_or_default();
    println!(
        "ppo: {} env steps in {} rollouts ({} in this call); last rollout: mean return {:.2} over {} episodes, {} collisions",
        outcome.progress.env_steps,
        outcome.progress.iterations,
        outcome.iterations.len(),
        last.mean_return,
        last.episodes,
        last.collisions
    );
    println!(
        "policy: {} (evaluate with --policy ppo:{}); per-rollout log in iterations.csv; a checkpoint every 10 rollouts (--resume goes on)",
        out.display(),
        out.display()
    );
    Ok(())
}

/// The progress bar of a training run.
struct TrainProgress<'a> {
    bar: &'a indicatif::ProgressBar,
    last_return: f64,
    last_sigma: f64,
}

impl huauv::learn::dsac::train::TrainObserver for TrainProgress<'_> {
    fn on_episode(
        &mut self,
        record: &huauv::learn::dsac::train::EpisodeRecord,
        progress: &huauv::learn::dsac::checkpoint::Progress,
    ) {
        self.bar.set_position(progress.episodes);
        self.last_return = record.episode_return;
        self.last_sigma = record.mean_sigma;
    }

    fn on_update(
        &mut self,
        stats: &huauv::learn::dsac::algorithm::UpdateStats,
        progress: &huauv::learn::dsac::checkpoint::Progress,
    ) {
        if progress.updates % 10 != 0 {
            return;
        }
        self.bar.set_message(format!(
            "return {:.1}, sigma {:.3} | critic {:.3}, actor {:.2}, alpha {:.3}, spread {:.2} | {} updates",
            self.last_return,
            self.last_sigma,
            stats.critic_loss,
            stats.actor_loss,
            stats.alpha,
            stats.quantile_spread,
            progress.updates
        ));
    }
}

fn compare(a: &std::path::Path, b: &std::path::Path) -> Result<()> {
    print!("{}", huauv::demo::compare_results(a, b)?);
    Ok(())
}

fn report(baseline: &std::path::Path, folders: &[PathBuf]) -> Result<()> {
    print!("{}", huauv::demo::report_results(baseline, folders)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The flags' defaults are the library's: Python and the command line train and
    /// evaluate alike when given nothing.
    #[test]
    fn flag_defaults_are_the_library_defaults() {
        let Some(Command::Train(train)) = Cli::parse_from(["huauv", "train"]).command else {
            panic!("not train");
        };
        let options = train.options();
        assert_eq!(
            options,
            TrainOptions {
                command: options.command.clone(),
                ..TrainOptions::default()
            }
        );
        let Some(Command::Eval(eval)) = Cli::parse_from(["huauv", "eval", "--out", "r"]).command
        else {
            panic!("not eval");
        };
        assert_eq!(eval.options(), EvalOptions::new("bug2", "r"));
    }

    #[test]
    fn guarded_and_unguarded_map_to_the_guard_setting() {
        for (flag, guarded) in [("--guarded", Some(true)), ("--unguarded", Some(false))] {
            let Some(Command::Train(train)) =
                Cli::parse_from(["huauv", "train", "--out", "r", flag]).command
            else {
                panic!("not train");
            };
            assert_eq!(train.options().guarded, guarded, "{flag}");
        }
    }
}
