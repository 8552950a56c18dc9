//! The jobs behind `huauv train`, `eval` and the demo, called as library functions (what the
//! Python package does), and what the command prints when a Rerun server is not there.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU64, Ordering};

use huauv::agents::policy_by_name;
use huauv::demo::{CollectedOutput, DemoOptions, EvalOptions, JobObserver, run_demo, run_eval};
use huauv::learn::dsac::algorithm::UpdateStats;
use huauv::learn::dsac::checkpoint::Progress;
use huauv::learn::dsac::train::{self, EpisodeRecord, TrainObserver, TrainOptions};
use huauv::physics::VehicleParams;
use huauv::{Domain, MonitoringEnv, Scene};

fn tmp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("huauv-jobs-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Counts what a training run reports.
#[derive(Default)]
struct Counts {
    episodes: u64,
    updates: u64,
    checkpoints: Vec<PathBuf>,
}

impl TrainObserver for Counts {
    fn on_episode(&mut self, _record: &EpisodeRecord, progress: &Progress) {
        self.episodes += 1;
        assert_eq!(progress.episodes, self.episodes);
    }
    fn on_update(&mut self, _stats: &UpdateStats, _progress: &Progress) {
        self.updates += 1;
    }
    fn on_checkpoint(&mut self, dir: &Path, _progress: &Progress) {
        self.checkpoints.push(dir.to_path_buf());
    }
}

/// A tiny run: a few hundred environment steps on a small network.
fn tiny_run(out: &Path) -> TrainOptions {
    TrainOptions {
        episodes: 4,
        out: Some(out.to_path_buf()),
        episode_steps: Some(40),
        warmup_steps: Some(60),
        workers: Some(2),
        hidden: Some(16),
        quantiles: Some(4),
        batch_size: Some(16),
        checkpoint_every: Some(50),
        command: "library_jobs test".into(),
        ..TrainOptions::default()
    }
}

/// Counts the trials an evaluation reports, and keeps its text.
#[derive(Default)]
struct EvalCounts {
    text: CollectedOutput,
    started: AtomicU64,
    trials: AtomicU64,
    finished: AtomicU64,
}

impl JobObserver for EvalCounts {
    fn print(&self, text: &str) {
        self.text.print(text);
    }
    fn note(&self, text: &str) {
        self.text.note(text);
    }
    fn eval_started(&self, _policy: &str, trials: u64) {
        self.started.fetch_add(trials, Ordering::Relaxed);
    }
    fn eval_trial(&self) {
        self.trials.fetch_add(1, Ordering::Relaxed);
    }
    fn eval_finished(&self) {
        self.finished.fetch_add(1, Ordering::Relaxed);
    }
}

#[test]
fn a_run_trained_through_the_library_loads_as_a_policy_and_evaluates() {
    let dir = tmp_dir("train");
    let run = dir.join("run");
    let rrd = dir.join("train.rrd");
    let mut counts = Counts::default();
    let options = TrainOptions {
        sinks: vec![format!("save:{}", rrd.display())],
        record_every: 4,
        ..tiny_run(&run)
    };
    let outcome = train::run(&options, &mut counts).unwrap();
    let p = &outcome.summary.progress;
    assert!(p.episodes >= 4, "{p:?}");
    assert!(p.env_steps >= 160 && p.updates > 0, "{p:?}");
    assert_eq!(counts.episodes, p.episodes);
    assert_eq!(counts.updates, p.updates);
    assert_eq!(counts.checkpoints.last(), Some(&outcome.summary.checkpoint));
    assert!(run.join("checkpoint/state.json").is_file());
    assert!(run.join("episodes.csv").is_file() && run.join("config.toml").is_file());
    // The settings are the options' over the defaults, and the notes say how it was started.
    let config = &outcome.summary.config;
    assert_eq!(
        (config.workers, config.hidden, config.quantiles),
        (2, 16, 4)
    );
    assert_eq!(config.episode_steps, Some(40));
    let state = std::fs::read_to_string(run.join("checkpoint/state.json")).unwrap();
    assert!(state.contains("library_jobs test"), "{state}");
    // And the code it was built from (the build script's git revision), when built from git.
    let head = Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    if let Some(head) = head {
        assert!(state.contains(&head), "revision {head} not in {state}");
        assert!(!state.contains("revision not recorded"), "{state}");
    }
    // The closing lines name the checkpoint and the policy that evaluates it (the guard is on
    // by default).
    assert_eq!(
        outcome.policy_name(),
        format!("guarded:dsac:{}", run.display())
    );
    let text = outcome.to_string();
    assert!(
        text.starts_with(&format!("trained {} episodes", p.episodes)),
        "{text}"
    );
    assert!(
        text.contains(&format!(
            "evaluate it: huauv eval --policy guarded:dsac:{} ",
            run.display()
        )),
        "{text}"
    );
    // The recording of the metrics is finished and in place.
    let report = outcome.telemetry.as_ref().expect("a telemetry report");
    assert_eq!(report.files, vec![rrd.clone()]);
    assert!(rrd.is_file() && !dir.join("train.rrd.partial").exists());

    // The checkpoint loads by name and acts.
    let scene = Scene::builtin("env1").unwrap();
    let name = format!("dsac:{}", run.display());
    let mut policy = policy_by_name(&name, &scene.task).unwrap();
    let mut env = MonitoringEnv::new(scene.clone(), Domain::Air, VehicleParams::builtin());
    let summary = huauv::eval::run_episode(&mut env, policy.as_mut(), 3, Some(30)).unwrap();
    assert_eq!(summary.steps, 30);

    // The evaluation job runs it, records the chosen trial, and prints its table.
    let eval_rrd = dir.join("eval.rrd");
    let observer = EvalCounts::default();
    let eval = EvalOptions {
        scenes: "env1".into(),
        domains: "air,water".into(),
        trials: 2,
        horizon: 30,
        rerun_trial: 1,
        sinks: vec![format!("save:{}", eval_rrd.display())],
        ..EvalOptions::new(&outcome.policy_name(), dir.join("results"))
    };
    let evaluated = run_eval(&eval, &observer).unwrap();
    assert_eq!(evaluated.output.records.len(), 4);
    assert_eq!(observer.started.load(Ordering::Relaxed), 4);
    assert_eq!(observer.trials.load(Ordering::Relaxed), 4);
    assert_eq!(observer.finished.load(Ordering::Relaxed), 1);
    let printed = observer.text.printed();
    assert!(printed.starts_with(&evaluated.output.table_md), "{printed}");
    assert!(printed.contains("4 trials in"), "{printed}");
    let notes = observer.text.notes();
    assert!(notes.contains("rerun: recording to save:"), "{notes}");
    assert!(notes.contains("rerun: wrote"), "{notes}");
    assert!(eval_rrd.is_file());
    assert!(dir.join("results/trials.csv").is_file());

    // A resumed run refuses settings it would ignore, by name; a run needs a folder.
    let resumed = TrainOptions {
        resume: Some(run.clone()),
        batch_size: Some(8),
        ..TrainOptions::default()
    };
    let err = train::run(&resumed, &mut Counts::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("--batch-size"), "{err}");
    let err = train::run(&TrainOptions::default(), &mut Counts::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("--out NEW_FOLDER or --resume RUN_FOLDER"),
        "{err}"
    );
    // The same folder again is refused.
    let err = train::run(&tiny_run(&run), &mut Counts::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("--resume"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_evaluation_job_checks_its_options_before_any_work() {
    let dir = tmp_dir("eval-checks");
    let out = dir.join("results");
    let base = EvalOptions {
        scenes: "env1".into(),
        domains: "air".into(),
        trials: 2,
        horizon: 10,
        ..EvalOptions::new("bug2", &out)
    };
    let with_sink = EvalOptions {
        sinks: vec![format!("save:{}", dir.join("x.rrd").display())],
        rerun_trial: 2,
        ..base.clone()
    };
    for (options, needle) in [
        (
            EvalOptions {
                trials: 0,
                ..base.clone()
            },
            "--trials must be at least 1",
        ),
        (
            EvalOptions {
                policy: "nobody".into(),
                ..base.clone()
            },
            "nobody",
        ),
        (
            EvalOptions {
                scenes: " , ".into(),
                ..base.clone()
            },
            "--scenes: give at least one",
        ),
        (
            with_sink,
            "--rerun-trial 2 is not one of the 2 trials (0 to 1)",
        ),
        (
            EvalOptions {
                sinks: vec!["viewer".into()],
                ..base.clone()
            },
            "unknown sink",
        ),
    ] {
        let observer = CollectedOutput::default();
        let err = run_eval(&options, &observer).unwrap_err().to_string();
        assert!(err.contains(needle), "{needle}: {err}");
        assert!(observer.printed().is_empty());
        assert!(!out.exists(), "{needle}: nothing is written");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_demo_job_writes_its_recording_results_and_comparison_into_its_folder() {
    let dir = tmp_dir("demo");
    let output = CollectedOutput::default();
    let options = DemoOptions {
        dir: dir.clone(),
        trials: 2,
        horizon: 200,
    };
    let outcome = run_demo(&options, &output).unwrap();
    let printed = output.printed();
    assert!(printed.starts_with("huauv demo: "), "{printed}");
    for needle in [
        "one episode of the guarded:distilled policy",
        "2 paired trials of T = 200 steps per cell",
        "| DISTILLED+GUARD (Env2) |",
        "| BUG2 (Env2) |",
        // The paired comparison, one row per cell.
        "ratio A / B",
        "| env2 | air | 2 |",
        "| env2 | water | 2 |",
    ] {
        assert!(printed.contains(needle), "{needle}: {printed}");
    }
    assert_eq!(outcome.episode.steps, 200);
    assert_eq!(outcome.policy.records.len(), 4);
    assert_eq!(outcome.baseline.records.len(), 4);
    let rrd = dir.join("demo.rrd");
    assert_eq!(outcome.recording.files, vec![rrd.clone()]);
    assert!(rrd.is_file() && !dir.join("demo.rrd.partial").exists());
    assert!(
        printed.contains(&format!("rerun {}", rrd.display())),
        "{printed}"
    );
    for f in [
        "trials.csv",
        "summary.csv",
        "table.md",
        "uncertainty_env2_air.png",
    ] {
        assert!(dir.join("results/demo").join(f).is_file(), "{f}");
        assert!(dir.join("results/demo_bug2").join(f).is_file(), "{f}");
    }
    let plot = dir.join("results/demo/uncertainty_env2_air.png");
    assert!(printed.contains(&plot.display().to_string()), "{printed}");
    if !output.notes().contains("no frames will be rendered") {
        let frames = dir.join("results/demo_episode/frames");
        assert!(
            frames.join("top_000000.png").is_file(),
            "{}",
            output.notes()
        );
        assert!(
            frames.join("chase_000200.png").is_file(),
            "{}",
            output.notes()
        );
        assert!(outcome.frames_written > 0);
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// What a new user tries: a viewer address with nothing behind it. The episode runs, the
/// command says the stream was not delivered, and it exits successfully (how long it waits
/// at the end is measured by hand; tests time nothing).
#[test]
fn run_with_an_unreachable_viewer_says_so_and_succeeds() {
    let out = Command::new(env!("CARGO_BIN_EXE_huauv"))
        .args(["run", "--steps", "5", "--rerun", "connect:127.0.0.1:1"])
        .output()
        .expect("the binary runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("steps 5"), "{stdout}");
    for needle in [
        "rerun: recording to connect:127.0.0.1:1",
        "warning: rerun: rerun+http://127.0.0.1:1/proxy was slow or unreachable",
        "the rest abandoned at the end",
    ] {
        assert!(stderr.contains(needle), "{needle}: {stderr}");
    }
}

#[test]
fn training_through_the_guard_fits_the_guard_to_a_tank_of_another_size() {
    let dir = tmp_dir("guard_tank");
    let scene = dir.join("wide.toml");
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/env1.toml"))
        .unwrap()
        .replace("size_x_m = 10.0", "size_x_m = 14.0")
        .replace("name = \"env1\"", "name = \"wide\"");
    std::fs::write(&scene, text).unwrap();
    let options = TrainOptions {
        scene: scene.display().to_string(),
        ..tiny_run(&dir.join("run"))
    };
    let outcome = train::run(&options, &mut Counts::default()).unwrap();
    assert!(
        outcome.summary.config.guarded,
        "the default trains through the guard"
    );
    assert!(dir.join("run/checkpoint").exists());
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn clearance_shaping_is_saved_with_the_run_and_refused_on_resume() {
    let dir = tmp_dir("clearance_spec");
    let run = dir.join("run");
    let options = TrainOptions {
        clearance_reward: Some(-0.5),
        clearance_margin: Some(0.8),
        episodes: 2,
        ..tiny_run(&run)
    };
    let outcome = train::run(&options, &mut Counts::default()).unwrap();
    let config = &outcome.summary.config;
    assert_eq!(config.clearance_reward_per_m, Some(-0.5));
    assert_eq!(config.clearance_margin_m, Some(0.8));
    let saved = huauv::agents::dsac::DsacConfig::from_file(&run.join("config.toml")).unwrap();
    assert_eq!(saved.clearance_reward_per_m, Some(-0.5));
    assert_eq!(saved.clearance_margin_m, Some(0.8));

    // A resumed run keeps the shaping it trained with; changing it is refused by name.
    for (flag, resumed) in [
        (
            "--clearance-reward",
            TrainOptions {
                resume: Some(run.clone()),
                clearance_reward: Some(0.0),
                ..TrainOptions::default()
            },
        ),
        (
            "--clearance-margin",
            TrainOptions {
                resume: Some(run.clone()),
                clearance_margin: Some(2.0),
                ..TrainOptions::default()
            },
        ),
    ] {
        let err = train::run(&resumed, &mut Counts::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains(flag), "{err}");
    }
    let resumed = TrainOptions {
        resume: Some(run.clone()),
        episodes: outcome.summary.progress.episodes + 1,
        ..TrainOptions::default()
    };
    let mut counts = Counts {
        episodes: outcome.summary.progress.episodes,
        ..Counts::default()
    };
    let outcome = train::run(&resumed, &mut counts).unwrap();
    assert_eq!(outcome.summary.config.clearance_reward_per_m, Some(-0.5));
    // A bad value names the setting.
    let bad = TrainOptions {
        clearance_margin: Some(-1.0),
        ..tiny_run(&dir.join("bad"))
    };
    let err = train::run(&bad, &mut Counts::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("clearance_margin_m"), "{err}");
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn a_run_started_from_a_policy_acts_with_its_actor_and_takes_its_network_settings() {
    let dir = tmp_dir("init_actor");
    let first = dir.join("first");
    train::run(&tiny_run(&first), &mut Counts::default()).unwrap();
    let (taught, _) =
        huauv::agents::dsac::policy_file::load_policy(&first.join("checkpoint")).unwrap();

    // Held for its whole run, the second run's actor is the first's with the spread asked for;
    // it takes the first's 16-wide network although the defaults are wider, and acts with it
    // from its first step (no random warm-up).
    let second = dir.join("second");
    let options = TrainOptions {
        init_actor: Some(first.clone()),
        init_log_std: Some(-3.0),
        actor_frozen_updates: Some(1_000_000),
        hidden: None,
        warmup_steps: None,
        episodes: 2,
        ..tiny_run(&second)
    };
    let outcome = train::run(&options, &mut Counts::default()).unwrap();
    let config = &outcome.summary.config;
    assert_eq!((config.hidden, config.warmup_steps), (16, 0));
    assert!(outcome.summary.progress.updates > 0);
    let (started, _) =
        huauv::agents::dsac::policy_file::load_policy(&second.join("checkpoint")).unwrap();
    let scene = Scene::load("env1").unwrap();
    let mut env = MonitoringEnv::new(scene, Domain::Air, VehicleParams::builtin());
    let obs = env.reset(3);
    let input = huauv::agents::dsac::NetworkInput::of(config).input(&obs);
    let (mean_taught, _) = taught.forward(&input);
    let (mean_started, log_std) = started.forward(&input);
    assert_eq!(mean_taught, mean_started);
    assert_eq!(log_std, vec![-3.0, -3.0]);

    // Network flags beside it, a folder that holds no policy, and a resumed run are refused
    // by name.
    let err = train::run(
        &TrainOptions {
            init_actor: Some(first.clone()),
            hidden: Some(32),
            ..tiny_run(&dir.join("wide"))
        },
        &mut Counts::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("--hidden") && err.contains("first"), "{err}");
    let missing = dir.join("nothing");
    let err = train::run(
        &TrainOptions {
            init_actor: Some(missing.clone()),
            hidden: None,
            ..tiny_run(&dir.join("none"))
        },
        &mut Counts::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("nothing"), "{err}");
    let err = train::run(
        &TrainOptions {
            resume: Some(second.clone()),
            init_actor: Some(first.clone()),
            ..TrainOptions::default()
        },
        &mut Counts::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("--init-actor"), "{err}");
    std::fs::remove_dir_all(dir).ok();
}
