//! The jobs behind `huauv` with no command (the demo) and `huauv eval`, as library functions:
//! the command line and the Python package both call them, so the two can never disagree.
//!
//! A job tells its caller what it does through a [`JobObserver`]: the text the command prints
//! (the same text, whoever calls), notes for the user, and the progress of its evaluations.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use crate::agents::policy_by_name;
use crate::error::{Error, Result};
use crate::eval::harness::{EvalSpec, with_horizon};
use crate::eval::{EpisodeSummary, EvalOutput};
use crate::physics::VehicleParams;
use crate::render::CameraView;
use crate::scene::{Domain, Scene};
use crate::task::MonitoringEnv;
use crate::telemetry::{
    SinkSpec, Telemetry, TelemetryOptions, TelemetryReport, open_frames, open_telemetry,
    record_episode, record_eval_trials,
};

/// What a job tells its caller as it goes. The command line prints `print` on stdout and
/// `note` on stderr, as given (each text ends its own lines), and draws a progress bar per
/// evaluation. It is shared with the evaluation's worker threads, hence `Sync`.
pub trait JobObserver: Sync {
    /// The job's output: tables, summaries, where the files are.
    fn print(&self, text: &str);
    /// A note or a warning on the side.
    fn note(&self, text: &str);
    /// An evaluation of `policy` over `trials` trials in all begins.
    fn eval_started(&self, _policy: &str, _trials: u64) {}
    /// One more of its trials finished (called from its worker threads).
    fn eval_trial(&self) {}
    /// It finished (before its table is printed).
    fn eval_finished(&self) {}
}

/// A [`JobObserver`] that keeps the text: what the job printed, and its notes.
#[derive(Debug, Default)]
pub struct CollectedOutput {
    pub printed: Mutex<String>,
    pub notes: Mutex<String>,
}

impl CollectedOutput {
    /// What was printed so far.
    pub fn printed(&self) -> String {
        self.printed
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// The notes so far.
    pub fn notes(&self) -> String {
        self.notes.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

impl JobObserver for CollectedOutput {
    fn print(&self, text: &str) {
        self.printed
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push_str(text);
    }
    fn note(&self, text: &str) {
        self.notes
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push_str(text);
    }
}

/// Everything `huauv eval` takes, as plain data.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalOptions {
    /// A policy name (see [`policy_by_name`]).
    pub policy: String,
    /// Comma-separated scenes: built-in names or `.toml` paths.
    pub scenes: String,
    /// Comma-separated domains: `air`, `water`.
    pub domains: String,
    /// Trials per cell.
    pub trials: u32,
    /// Episode horizon T (control steps).
    pub horizon: u32,
    /// Base seed: trial k of every cell and every policy uses the same seed.
    pub seed: u64,
    /// The results folder.
    pub out: PathBuf,
    /// Replace the results already in `out`.
    pub force: bool,
    /// Worker threads (0 = one per core).
    pub threads: usize,
    /// With `sinks`: the trial of every cell recorded (again, after the evaluation).
    pub rerun_trial: u32,
    /// Telemetry sinks, `save:PATH.rrd` or `connect:HOST:PORT`.
    pub sinks: Vec<String>,
    /// With `sinks`, in water: a sonar image every this many steps (0: none).
    pub rerun_image_every: u32,
    /// Comma-separated team sizes (`1,2,3`): Table I per size with teams of the policy
    /// ([`crate::eval::team`]) instead of the single vehicle's; empty: the single vehicle.
    pub vehicles: String,
    /// With `vehicles`: where the team's vehicles start, `same` (the cell's domain) or
    /// `alternate` ([`crate::eval::team::TeamStarts`]).
    pub team_starts: String,
}

impl EvalOptions {
    /// `huauv eval --policy POLICY --out OUT` with every other flag at its default.
    pub fn new(policy: &str, out: impl Into<PathBuf>) -> EvalOptions {
        EvalOptions {
            policy: policy.into(),
            scenes: "env1,env2".into(),
            domains: "air,water".into(),
            trials: 100,
            horizon: 5000,
            seed: 0,
            out: out.into(),
            force: false,
            threads: 0,
            rerun_trial: 0,
            sinks: Vec::new(),
            rerun_image_every: 10,
            vehicles: String::new(),
            team_starts: "same".into(),
        }
    }

    /// The team sizes of `--vehicles`, empty without it.
    pub fn team_sizes(&self) -> Result<Vec<u32>> {
        if self.vehicles.trim().is_empty() {
            return Ok(Vec::new());
        }
        parse_list("vehicles", &self.vehicles, |n| {
            n.parse::<u32>()
                .ok()
                .filter(|n| (1..=crate::scene::MAX_VEHICLES).contains(n))
                .ok_or_else(|| {
                    Error::State(format!(
                        "--vehicles: `{n}` is not a team size from 1 to {}",
                        crate::scene::MAX_VEHICLES
                    ))
                })
        })
    }

    /// What to evaluate, checked before any work: the scenes and domains parse, there is a
    /// trial, the policy and the sinks resolve, and the trial to record is one of the trials.
    pub fn spec(&self) -> Result<EvalSpec> {
        let scenes = parse_list("scenes", &self.scenes, Scene::load)?;
        let domains = parse_list("domains", &self.domains, |d| d.parse())?;
        if self.trials == 0 {
            return Err(Error::State("--trials must be at least 1".into()));
        }
        if self.team_sizes()?.is_empty() {
            policy_by_name(&self.policy, &scenes[0].task)?;
        } else {
            crate::agents::team::TeamPolicy::by_name(&self.policy, &scenes[0].task, 1)?;
            if !self.sinks.is_empty() {
                return Err(Error::State(
                    "--vehicles: the teams' trials are not recorded yet; drop --save/--connect"
                        .into(),
                ));
            }
        }
        if !self.sink_specs()?.is_empty() && self.rerun_trial >= self.trials {
            return Err(Error::State(format!(
                "--rerun-trial {} is not one of the {} trials (0 to {})",
                self.rerun_trial,
                self.trials,
                self.trials - 1
            )));
        }
        Ok(EvalSpec {
            policy: self.policy.clone(),
            scenes,
            domains,
            trials: self.trials,
            horizon_steps: self.horizon,
            seed: self.seed,
            threads: self.threads,
        })
    }

    fn sink_specs(&self) -> Result<Vec<SinkSpec>> {
        self.sinks.iter().map(|s| s.parse()).collect()
    }
}

/// A comma-separated list of at least one item, each parsed.
fn parse_list<T>(what: &str, text: &str, parse: impl Fn(&str) -> Result<T>) -> Result<Vec<T>> {
    let items: Vec<T> = text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(parse)
        .collect::<Result<_>>()?;
    if items.is_empty() {
        return Err(Error::State(format!("--{what}: give at least one")));
    }
    Ok(items)
}

/// The result of [`run_eval`].
#[derive(Debug)]
pub struct EvalOutcome {
    pub output: EvalOutput,
    /// With sinks: what the recording of the chosen trials wrote and streamed.
    pub telemetry: Option<TelemetryReport>,
}

/// The job behind `huauv eval`: checks `options` ([`EvalOptions::spec`]), runs the trials
/// ([`crate::eval::evaluate`]) and writes the results folder, records the chosen trial of
/// every cell when there are sinks ([`record_eval_trials`]), and prints the table and where
/// the results are.
pub fn run_eval(options: &EvalOptions, observer: &dyn JobObserver) -> Result<EvalOutcome> {
    let spec = options.spec()?;
    let sizes = options.team_sizes()?;
    if !sizes.is_empty() {
        return run_team_eval(options, &spec, &sizes, observer);
    }
    let total = (spec.scenes.len() * spec.domains.len()) as u64 * spec.trials as u64;
    observer.eval_started(&options.policy, total);
    let t0 = Instant::now();
    let cancel = AtomicBool::new(false);
    let vehicle = VehicleParams::builtin();
    let output = crate::eval::evaluate(
        &spec,
        &vehicle,
        &|scene| policy_by_name(&options.policy, &scene.task),
        &options.out,
        options.force,
        &|_| observer.eval_trial(),
        &cancel,
    );
    observer.eval_finished();
    let output = output?;
    let name = format!("eval {} trial {}", options.policy, options.rerun_trial);
    let telemetry = match open_telemetry(&name, &options.sink_specs()?)? {
        None => None,
        Some(mut t) => {
            observer.note(&t.opening_note());
            record_eval_trials(
                &mut t,
                &spec,
                &vehicle,
                options.rerun_trial,
                options.rerun_image_every,
            )?;
            let report = t.finish()?;
            observer.note(&report.to_string());
            Some(report)
        }
    };
    observer.print(&format!(
        "{}\n{} trials in {:.1} s; results in {}/ (trials.csv, summary.csv, table.md, {} plots)\n",
        output.table_md,
        total,
        t0.elapsed().as_secs_f64(),
        options.out.display(),
        png_files(&output).count()
    ));
    Ok(EvalOutcome { output, telemetry })
}

/// `huauv eval --vehicles N,...`: the team trials of every cell and size, their files, the
/// table printed.
fn run_team_eval(
    options: &EvalOptions,
    spec: &EvalSpec,
    sizes: &[u32],
    observer: &dyn JobObserver,
) -> Result<EvalOutcome> {
    let total = (spec.scenes.len() * spec.domains.len() * sizes.len()) as u64 * spec.trials as u64;
    observer.eval_started(&options.policy, total);
    let t0 = Instant::now();
    let cancel = AtomicBool::new(false);
    let outcome = crate::eval::team::evaluate_teams(
        spec,
        &VehicleParams::builtin(),
        sizes,
        options.team_starts.parse()?,
        &options.out,
        options.force,
        &|_| observer.eval_trial(),
        &cancel,
    );
    observer.eval_finished();
    let (table, files) = outcome?;
    observer.print(&format!(
        "{table}\n{total} team trials in {:.1} s; results in {}/ (team_trials.csv, team_summary.csv, team_table.md)\n",
        t0.elapsed().as_secs_f64(),
        options.out.display(),
    ));
    Ok(EvalOutcome {
        output: EvalOutput {
            table_md: table,
            files,
            ..Default::default()
        },
        telemetry: None,
    })
}

fn png_files(output: &EvalOutput) -> impl Iterator<Item = &PathBuf> {
    output
        .files
        .iter()
        .filter(|f| f.extension().is_some_and(|e| e == "png"))
}

/// The paired comparison of two results folders (`huauv compare A B`), as text.
pub fn compare_results(a: &Path, b: &Path) -> Result<String> {
    let dt_s = Scene::builtin("env1")?.task.control_dt_s() as f64;
    crate::eval::compare::compare_dirs(a, b, dt_s)
}

/// `huauv report BASELINE FOLDER...` (see [`crate::eval::compare::report_dirs`]).
pub fn report_results<P: AsRef<Path>>(baseline: &Path, folders: &[P]) -> Result<String> {
    let dt_s = Scene::builtin("env1")?.task.control_dt_s() as f64;
    crate::eval::compare::report_dirs(baseline, folders, dt_s)
}

/// What the demo does; the defaults are `huauv` with no command.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoOptions {
    /// The folder that receives `demo.rrd` and `results/` (empty: the current folder).
    pub dir: PathBuf,
    /// Paired trials per cell of the short evaluation.
    pub trials: u32,
    /// Their horizon T, and the recorded episode's length at most.
    pub horizon: u32,
}

impl Default for DemoOptions {
    fn default() -> Self {
        DemoOptions {
            dir: PathBuf::new(),
            trials: 10,
            horizon: 5000,
        }
    }
}

/// The result of [`run_demo`].
#[derive(Debug)]
pub struct DemoOutcome {
    /// The recorded episode.
    pub episode: EpisodeSummary,
    /// Its recording (`demo.rrd`).
    pub recording: TelemetryReport,
    /// PNG frames of the episode written (none without an adapter).
    pub frames_written: usize,
    /// The learned policy's evaluation (`results/demo/`) and the baseline's
    /// (`results/demo_bug2/`).
    pub policy: EvalOutput,
    pub baseline: EvalOutput,
}

/// The default job: an episode of the shipped learned policy (under its guard) in Env 2 under
/// water, recorded to `demo.rrd` and rendered as a PNG sequence, then a short evaluation in Env
/// 2 in air and water beside Bug2's on the same trials, and their paired comparison.
pub fn run_demo(options: &DemoOptions, observer: &dyn JobObserver) -> Result<DemoOutcome> {
    let policy_name = "guarded:distilled";
    let baseline_name = "bug2";
    let dir = &options.dir;
    let out = dir.join("results/demo");
    let baseline_out = dir.join("results/demo_bug2");
    let rrd = dir.join("demo.rrd");
    // Not inside results/demo: the evaluation replaces that folder as a whole.
    let frames_dir = dir.join("results/demo_episode/frames");
    observer.print(&format!(
        "huauv demo: one episode of the {policy_name} policy (the shipped DSAC policy, trained \
         in air, under its safety guard) in Env 2 (four risers) under water (sonar), recorded \
         to {} with rendered frames in {}/, then a short evaluation in air (LiDAR) and water \
         beside {baseline_name}: {} paired trials of T = {} steps per cell.\n\n",
        rrd.display(),
        frames_dir.display(),
        options.trials,
        options.horizon
    ));
    let scene = Scene::builtin("env2")?;
    let domain = Domain::Water;
    let mut telemetry = Telemetry::open(
        &format!("demo: {policy_name} in env2 water, seed 0"),
        &[SinkSpec::Save(rrd.clone())],
        TelemetryOptions::default(),
    )?;
    // Start the frames from a clean folder, so that no frame of an older run is left in it.
    if frames_dir.is_dir() {
        std::fs::remove_dir_all(&frames_dir).map_err(|source| Error::Io {
            path: frames_dir.clone(),
            action: "clear the old frames",
            source,
        })?;
    }
    let opened = open_frames(
        &scene,
        domain,
        vec![CameraView::Chase, CameraView::Top],
        (640, 480),
        25,
        Some(frames_dir.clone()),
    )?;
    if let Some(note) = &opened.note {
        observer.note(note);
    }
    let mut frames = opened.frames;
    let mut policy = policy_by_name(policy_name, &scene.task)?;
    let mut env = MonitoringEnv::new(
        with_horizon(&scene, options.horizon),
        domain,
        VehicleParams::builtin(),
    );
    let recorded = record_episode(
        &mut env,
        policy.as_mut(),
        0,
        None,
        Some(&mut telemetry),
        frames.as_mut(),
        "",
        // A sonar frame every 5 s keeps the recording near 50 MB.
        50,
    )?;
    if let Some(w) = recorded.frame_warning() {
        observer.note(&w);
    }
    observer.print(&format!(
        "{}  recorded in {:.1} s\n",
        recorded.summary, recorded.wall_s
    ));
    let recording = telemetry.finish()?;
    let frames_written = frames.as_ref().map_or(0, |f| f.written());
    if frames.is_some() {
        observer.print(&format!(
            "  {frames_written} PNG frames in {}/\n",
            frames_dir.display()
        ));
    }
    observer.print("\n");
    let short_eval = |policy: &str, out: &PathBuf| {
        let eval_options = EvalOptions {
            scenes: "env2".into(),
            domains: "air,water".into(),
            trials: options.trials,
            horizon: options.horizon,
            // The demo's own folders: rerunning the demo replaces them.
            force: true,
            ..EvalOptions::new(policy, out.clone())
        };
        run_eval(&eval_options, observer).map(|o| o.output)
    };
    let policy_output = short_eval(policy_name, &out)?;
    observer.print("\n");
    let baseline_output = short_eval(baseline_name, &baseline_out)?;
    let mut text =
        String::from("\npaired by trial (A / B below 1: A keeps the uncertainty lower):\n\n");
    text += &compare_results(&out, &baseline_out)?;
    text += "\nplots (uncertainty through time, like the paper's Fig. 3, and top views):\n";
    for f in png_files(&policy_output) {
        text += &format!("  {}\n", f.display());
    }
    text += "\nlook at the episode:\n";
    for f in &recording.files {
        text += &format!(
            "  rerun {}                 (a local viewer: pip install rerun-sdk==0.36.3)\n",
            f.display()
        );
    }
    text += &format!(
        "  huauv run --scene env2 --domain water --policy {policy_name} --rerun connect:HOST:PORT\n\
         \x20                                 (streams live to a viewer started with `rerun` on HOST, port 9876)\n"
    );
    observer.print(&text);
    Ok(DemoOutcome {
        episode: recorded.summary,
        recording,
        frames_written,
        policy: policy_output,
        baseline: baseline_output,
    })
}
