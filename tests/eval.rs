//! The evaluation harness: determinism, pairing, outputs, refusals, and `huauv compare`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::AtomicBool;

use huauv::agents::policy_by_name;
use huauv::eval::harness::{EvalSpec, run_trials, trial_seed};
use huauv::eval::report::{read_trials_csv, summarise, trials_csv};
use huauv::physics::VehicleParams;
use huauv::{Domain, Scene};

fn spec(policy: &str, trials: u32, threads: usize) -> EvalSpec {
    EvalSpec {
        policy: policy.into(),
        scenes: vec![
            Scene::builtin("env1").unwrap(),
            Scene::builtin("env2").unwrap(),
        ],
        domains: Domain::ALL.to_vec(),
        trials,
        horizon_steps: 300,
        seed: 11,
        threads,
    }
}

fn run(policy: &str, trials: u32, threads: usize) -> Vec<huauv::eval::harness::TrialRecord> {
    let s = spec(policy, trials, threads);
    run_trials(
        &s,
        &VehicleParams::builtin(),
        &|scene| policy_by_name(policy, &scene.task),
        &|_| {},
        &AtomicBool::new(false),
    )
    .unwrap()
}

#[test]
fn same_spec_gives_the_same_numbers_whatever_the_threads() {
    let a = run("random", 6, 1);
    let b = run("random", 6, 2);
    assert_eq!(trials_csv(&a).unwrap(), trials_csv(&b).unwrap());
    assert_eq!(a.len(), 4 * 6);
}

#[test]
fn trial_k_has_the_same_seed_in_every_cell_and_for_every_policy() {
    let a = run("idle", 3, 0);
    let b = run("random", 3, 0);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(
            (&x.scene, x.domain, x.trial, x.seed),
            (&y.scene, y.domain, y.trial, y.seed)
        );
        assert_eq!(x.seed, trial_seed(11, x.trial));
    }
    let seeds: std::collections::HashSet<u64> = a.iter().map(|r| r.seed).collect();
    assert_eq!(
        seeds.len(),
        3,
        "one seed per trial index, shared by the cells"
    );
}

#[test]
fn trials_csv_round_trips_and_summaries_count_collisions() {
    let records = run("random", 5, 0);
    let dir = tmp("roundtrip");
    std::fs::write(dir.join("trials.csv"), trials_csv(&records).unwrap()).unwrap();
    let back = read_trials_csv(&dir.join("trials.csv")).unwrap();
    assert_eq!(trials_csv(&back).unwrap(), trials_csv(&records).unwrap());
    let cells = summarise(&records, 0.1);
    assert_eq!(cells.len(), 4);
    for c in &cells {
        let collided = records
            .iter()
            .filter(|r| r.cell() == c.cell && r.collided)
            .count();
        assert_eq!(c.collisions, collided);
        assert!(
            c.collision_ci95.0 <= c.collision_rate() && c.collision_rate() <= c.collision_ci95.1
        );
        assert_eq!(c.trials, 5);
    }
    std::fs::remove_dir_all(dir).ok();
}

/// Drives straight ahead at full speed: into a wall, in the end.
struct Ram;

impl huauv::agents::Policy for Ram {
    fn name(&self) -> &str {
        "ram"
    }
    fn act(&mut self, _: &huauv::Observation) -> huauv::Action {
        huauv::Action {
            v_m_s: 0.5,
            w_rad_s: 0.0,
            climb_m_s: 0.0,
        }
    }
}

#[test]
fn a_lost_vehicle_leaves_its_targets_uncertainty_growing_to_the_horizon() {
    let horizon = 2000;
    let mut scene = Scene::builtin("env1").unwrap();
    scene.task.horizon_steps = horizon;
    let growth = (scene.task.sigma_growth_per_s / scene.task.control_hz) as f64;
    let mut env = huauv::MonitoringEnv::new(scene, Domain::Air, VehicleParams::builtin());
    let summary = huauv::eval::run_episode(&mut env, &mut Ram, 3, None).unwrap();
    assert_eq!(summary.ending, huauv::eval::Ending::Collision);
    let stats = env.stats().unwrap();
    let steps = stats.steps as f64;
    assert!(
        stats.steps < horizon / 2,
        "it hits a wall early: {steps} steps"
    );
    for (i, mean) in summary.mean_sigma.iter().enumerate() {
        // By hand: the steps it ran, then sigma growing by lambda dt per step for the rest.
        let last = env.targets().unwrap().sigma[i] as f64;
        let mut sum = stats.sigma_sum[i];
        let mut sigma = last;
        for _ in stats.steps..horizon {
            sigma += growth;
            sum += sigma;
        }
        let expected = sum / horizon as f64;
        // (equal to the f32 rounding of lambda dt)
        assert!(
            (mean - expected).abs() < 1e-6,
            "target {i}: {mean} vs {expected}"
        );
        // Far above the mean over the steps it ran.
        assert!(*mean > stats.mean_sigma()[i] + 0.5 * growth * (horizon as f64 - steps));
    }
    // An episode that reaches the horizon keeps the plain mean.
    let mut idle = huauv::agents::policy_by_name("idle", &env.scene().task).unwrap();
    let summary = huauv::eval::run_episode(&mut env, idle.as_mut(), 3, None).unwrap();
    assert_eq!(summary.ending, huauv::eval::Ending::Truncated);
    assert_eq!(summary.mean_sigma, env.stats().unwrap().mean_sigma());
}

#[test]
fn a_lost_vehicle_waits_for_its_unvisited_targets_until_the_horizon() {
    let horizon = 2000;
    let mut scene = Scene::builtin("env1").unwrap();
    scene.task.horizon_steps = horizon;
    let dt = scene.task.control_dt_s() as f64;
    let mut env = huauv::MonitoringEnv::new(scene.clone(), Domain::Air, VehicleParams::builtin());
    let summary = huauv::eval::run_episode(&mut env, &mut Ram, 3, None).unwrap();
    assert_eq!(summary.ending, huauv::eval::Ending::Collision);
    assert!(summary.steps < horizon / 2);
    assert_eq!(summary.horizon_steps, horizon);
    let never: Vec<usize> = (0..3)
        .filter(|&i| summary.first_visit_s[i].is_none())
        .collect();
    assert!(
        !never.is_empty(),
        "ramming a wall at once leaves a target unvisited"
    );
    // Its longest wait without a visit runs to T as well.
    let t_s = horizon as f64 * dt;
    for i in &never {
        assert!(
            (summary.max_revisit_s[*i] - t_s).abs() < 1e-6,
            "{:?}",
            summary.max_revisit_s
        );
    }
    // Through the harness and trials.csv: a never-visited target counts as T, not as the
    // collision's step, so losing the vehicle early cannot shorten the time to first visit.
    let spec = EvalSpec {
        policy: "ram".into(),
        scenes: vec![scene],
        domains: vec![Domain::Air],
        trials: 4,
        horizon_steps: horizon,
        seed: 2,
        threads: 1,
    };
    let records = run_trials(
        &spec,
        &VehicleParams::builtin(),
        &|_| Ok(Box::new(Ram)),
        &|_| {},
        &AtomicBool::new(false),
    )
    .unwrap();
    assert!(
        records
            .iter()
            .all(|r| r.collided && r.horizon_steps == horizon)
    );
    let dir = tmp("lost_first_visit");
    std::fs::write(dir.join("trials.csv"), trials_csv(&records).unwrap()).unwrap();
    let back = read_trials_csv(&dir.join("trials.csv")).unwrap();
    assert_eq!(trials_csv(&back).unwrap(), trials_csv(&records).unwrap());
    for r in &back {
        let want: f64 = r
            .first_visit_s
            .iter()
            .map(|v| v.unwrap_or(t_s))
            .sum::<f64>()
            / 3.0;
        let got = huauv::eval::report::trial_first_visit_s(r, dt);
        assert!((got - want).abs() < 1e-9, "{got} vs {want}");
        assert!(got > r.steps as f64 * dt, "counted past the collision");
    }
    let cell = &summarise(&back, dt)[0];
    let all: Vec<f64> = back
        .iter()
        .flat_map(|r| r.first_visit_s.iter().map(|v| v.unwrap_or(t_s)))
        .collect();
    let mean = all.iter().sum::<f64>() / all.len() as f64;
    assert!((cell.first_visit_s.mean - mean).abs() < 1e-9);
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn trials_csv_from_before_the_horizon_column_still_reads() {
    // Two trials of an older file: one reached T = 300, one collided at step 40.
    let old = "policy,scene,domain,trial,seed,steps,collided,ending,first_visit_1_s,first_visit_2_s,\
               mean_sigma_1,mean_sigma_2,max_revisit_1_s,max_revisit_2_s,visits_1,visits_2\n\
               bug2,env1,air,0,5,300,0,horizon,3.500,,0.1,0.2,20.0,30.0,1,0\n\
               bug2,env1,air,1,6,40,1,collision,,,0.3,0.4,4.0,4.0,0,0\n";
    let records = huauv::eval::report::parse_trials_csv(old, "old.csv").unwrap();
    assert_eq!(records.len(), 2);
    assert!(records.iter().all(|r| r.horizon_steps == 300));
    assert_eq!(records[0].first_visit_s, vec![Some(3.5), None]);
    let f = huauv::eval::report::trial_first_visit_s(&records[1], 0.1);
    assert!((f - 30.0).abs() < 1e-9, "{f}");
}

/// Two hand-made trials and one hand-made cell, written as the files have always been
/// written: a change of columns, number format, quoting or line ending fails here.
#[test]
fn trials_and_summary_csv_keep_their_format() {
    use huauv::eval::harness::{Cell, TrialRecord};
    use huauv::eval::report::{CellSummary, summary_csv};
    use huauv::eval::stats::Summary;
    let records = vec![
        TrialRecord {
            policy: "bug2".into(),
            scene: "env1".into(),
            domain: Domain::Air,
            trial: 0,
            seed: 12345678901234567890,
            steps: 300,
            collided: false,
            ending: "horizon".into(),
            horizon_steps: 300,
            first_visit_s: vec![Some(3.25), None],
            mean_sigma: vec![0.1234567, 2.0],
            max_revisit_s: vec![20.0, 29.9996],
            visits: vec![3, 0],
            crossings: None,
        },
        TrialRecord {
            policy: "dsac:runs/a".into(),
            scene: "env1".into(),
            domain: Domain::Water,
            trial: 1,
            seed: 7,
            steps: 40,
            collided: true,
            ending: "collision".into(),
            horizon_steps: 300,
            first_visit_s: vec![None, Some(0.1)],
            mean_sigma: vec![1.5, 0.0000004],
            max_revisit_s: vec![4.0, 4.0006],
            visits: vec![0, 1],
            crossings: None,
        },
    ];
    let text = trials_csv(&records).unwrap();
    assert_eq!(
        text,
        "policy,scene,domain,trial,seed,steps,collided,ending,horizon_steps,\
         first_visit_1_s,first_visit_2_s,mean_sigma_1,mean_sigma_2,max_revisit_1_s,max_revisit_2_s,\
         visits_1,visits_2\n\
         bug2,env1,air,0,12345678901234567890,300,0,horizon,300,3.250,,0.123457,2.000000,20.000,30.000,3,0\n\
         dsac:runs/a,env1,water,1,7,40,1,collision,300,,0.100,1.500000,0.000000,4.000,4.001,0,1\n"
    );
    let back = huauv::eval::report::parse_trials_csv(&text, "t.csv").unwrap();
    assert_eq!(back[0].first_visit_s, vec![Some(3.25), None]);
    assert_eq!(back[1].visits, vec![0, 1]);
    assert!(back[1].collided && !back[0].collided);
    assert_eq!(trials_csv(&back).unwrap(), text);

    // With a crossing scene among the cells: two more columns after horizon_steps, empty for
    // the one-medium cell's trials, and read back.
    let mut mixed = records.clone();
    mixed[1].scene = "crossing".into();
    mixed[1].crossings = Some((4, 1.25));
    let text = trials_csv(&mixed).unwrap();
    let mut lines = text.lines();
    assert!(
        lines
            .next()
            .unwrap()
            .starts_with("policy,scene,domain,trial,seed,steps,collided,ending,horizon_steps,crossings,crossing_time_s,first_visit_1_s")
    );
    assert!(
        lines
            .next()
            .unwrap()
            .starts_with("bug2,env1,air,0,12345678901234567890,300,0,horizon,300,,,3.250,")
    );
    assert!(
        lines
            .next()
            .unwrap()
            .starts_with("dsac:runs/a,crossing,water,1,7,40,1,collision,300,4,1.250,,0.100,")
    );
    let back = huauv::eval::report::parse_trials_csv(&text, "t.csv").unwrap();
    assert_eq!(back[0].crossings, None);
    assert_eq!(back[1].crossings, Some((4, 1.25)));
    assert_eq!(back[1].visits, vec![0, 1]);
    assert_eq!(trials_csv(&back).unwrap(), text);

    let s = |mean: f64, std: f64, ci95: f64| Summary {
        n: 2,
        mean,
        std,
        ci95,
    };
    let cell = CellSummary {
        policy: "bug2".into(),
        cell: Cell {
            scene: "env1".into(),
            domain: Domain::Water,
        },
        trials: 2,
        first_visit_s: s(12.3456, 1.0, f64::NAN),
        never_visited: 1,
        sigma: vec![s(0.12346, 0.0, 0.5), s(1.0, 0.0, f64::NAN)],
        sigma_all: s(0.5, 0.0, 0.25),
        max_revisit_s: s(100.126, 0.0, 3.0),
        collisions: 1,
        collision_ci95: (0.09453, 0.90547),
    };
    assert_eq!(
        summary_csv(&[cell]).unwrap(),
        "policy,scene,domain,trials,first_visit_mean_s,first_visit_std_s,first_visit_ci95_s,\
         never_visited,sigma1_mean,sigma1_ci95,sigma2_mean,sigma2_ci95,sigma_mean,sigma_ci95,\
         max_revisit_mean_s,max_revisit_ci95_s,collision_rate,collision_ci95_low,collision_ci95_high\n\
         bug2,env1,water,2,12.346,1.000,NaN,1,0.1235,0.5000,1.0000,NaN,0.5000,0.2500,100.13,3.00,\
         0.5000,0.0945,0.9055\n"
    );
}

#[test]
fn trials_csv_errors_name_the_file_line_and_column() {
    let header = "policy,scene,domain,trial,seed,steps,collided,ending,horizon_steps,\
                  first_visit_1_s,mean_sigma_1,max_revisit_1_s,visits_1\n";
    let good = "bug2,env1,air,0,5,300,0,horizon,300,3.5,0.1,20.0,1\n";
    let bad = |text: &str, needles: &[&str]| {
        let e = huauv::eval::report::parse_trials_csv(text, "t.csv")
            .unwrap_err()
            .to_string();
        for n in needles {
            assert!(e.contains(n), "`{e}` should mention `{n}`");
        }
    };
    bad("", &["t.csv", "file is empty"]);
    bad(
        "policy,scene\nbug2,env1\n",
        &["t.csv line 1", "not a huauv trials.csv header"],
    );
    bad(
        "policy,scene,domain,trial,seed,steps,collided,ending,horizon_steps,a,b\n",
        &["t.csv line 1", "do not come in fours"],
    );
    let with = |row: &str| format!("{header}{good}\n{row}\n");
    bad(
        &with("bug2,env1,air,1,5,300,0,horizon,300,3.5,0.1,20.0"),
        &["t.csv line 4", "12 fields, the header has 13"],
    );
    bad(
        &with("bug2,env1,fire,1,5,300,0,horizon,300,3.5,0.1,20.0,1"),
        &["t.csv line 4", "unknown domain `fire`"],
    );
    bad(
        &with("bug2,env1,air,x,5,300,0,horizon,300,3.5,0.1,20.0,1"),
        &["t.csv line 4", "column `trial`: `x` is not a number"],
    );
    bad(
        &with("bug2,env1,air,1,s33d,300,0,horizon,300,3.5,0.1,20.0,1"),
        &["t.csv line 4", "column `seed`: `s33d`"],
    );
    bad(
        &with("bug2,env1,air,1,5,2.5,0,horizon,300,3.5,0.1,20.0,1"),
        &[
            "t.csv line 4",
            "column `steps`: `2.5` is not a whole number",
        ],
    );
    bad(
        &with("bug2,env1,air,1,5,300,2,horizon,300,3.5,0.1,20.0,1"),
        &["t.csv line 4", "column `collided`: `2` is not 0 or 1"],
    );
    bad(
        &with("bug2,env1,air,1,5,300,0,horizon,3x0,3.5,0.1,20.0,1"),
        &[
            "t.csv line 4",
            "column `horizon_steps`: `3x0` is not a number",
        ],
    );
    bad(
        &with("bug2,env1,air,1,5,300,0,horizon,300,soon,0.1,20.0,1"),
        &[
            "t.csv line 4",
            "column `first_visit_1_s`: `soon` is not a number",
        ],
    );
    bad(
        &with("bug2,env1,air,1,5,300,0,horizon,300,3.5,,20.0,1"),
        &["t.csv line 4", "column `mean_sigma_1`: `` is not a number"],
    );
    bad(
        &with("bug2,env1,air,1,5,300,0,horizon,300,3.5,0.1,20.0,1.5"),
        &[
            "t.csv line 4",
            "column `visits_1`: `1.5` is not a whole number",
        ],
    );
    // Blank lines are skipped; CRLF line ends read as LF ones.
    let records = huauv::eval::report::parse_trials_csv(
        &format!("{header}\n{good}").replace('\n', "\r\n"),
        "t.csv",
    )
    .unwrap();
    assert_eq!(records.len(), 1);
    assert_eq!(records[0].max_revisit_s, vec![20.0]);
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("huauv-eval-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn huauv(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_huauv"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// How many pixels of a PNG differ from white.
fn inked(path: &Path) -> usize {
    image::open(path)
        .unwrap()
        .to_rgb8()
        .pixels()
        .filter(|p| p.0 != [255, 255, 255])
        .count()
}

#[test]
fn eval_command_writes_results_and_refuses_to_overwrite() {
    let base = tmp("cli");
    let out = base.join("idle");
    let o = out.to_str().unwrap();
    let args = [
        "eval",
        "--policy",
        "idle",
        "--scenes",
        "env1,env2",
        "--domains",
        "air,water",
        "--trials",
        "3",
        "--horizon",
        "200",
        "--seed",
        "5",
        "--out",
        o,
    ];
    let first = huauv(&args);
    assert!(first.status.success(), "{}", stderr(&first));
    let stdout = String::from_utf8_lossy(&first.stdout);
    assert!(
        stdout.contains("| IDLE (Env1) |") && stdout.contains("| IDLE (Env2) |"),
        "{stdout}"
    );
    for f in [
        "trials.csv",
        "summary.csv",
        "table.md",
        "uncertainty_env2_water.png",
        "topview_env1_air.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert_eq!(
        std::fs::read_to_string(out.join("trials.csv"))
            .unwrap()
            .lines()
            .count(),
        1 + 4 * 3
    );
    assert!(
        inked(&out.join("uncertainty_env1_air.png")) > 5000,
        "the plot has content"
    );
    assert!(inked(&out.join("topview_env2_air.png")) > 5000);
    // No staging folders left behind.
    assert!(
        std::fs::read_dir(&base).unwrap().all(|e| !e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .starts_with('.'))
    );

    let again = huauv(&args);
    assert!(
        !again.status.success() && stderr(&again).contains("--force"),
        "{}",
        stderr(&again)
    );
    let mut forced = args.to_vec();
    forced.push("--force");
    assert!(huauv(&forced).status.success());

    // A folder that is not ours is never replaced, even with --force.
    let foreign = base.join("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("notes.txt"), "mine").unwrap();
    let f = foreign.to_str().unwrap();
    let o2 = huauv(&[
        "eval",
        "--policy",
        "idle",
        "--trials",
        "1",
        "--horizon",
        "10",
        "--out",
        f,
        "--force",
    ]);
    assert!(!o2.status.success() && stderr(&o2).contains("not an evaluation folder"));
    assert!(foreign.join("notes.txt").is_file());

    // Compare against a second policy on the same seeds.
    let rand_out = base.join("random");
    let r = rand_out.to_str().unwrap();
    let mut rargs = args.to_vec();
    rargs[2] = "random";
    let last = rargs.len() - 1;
    rargs[last] = r;
    assert!(huauv(&rargs).status.success());
    let cmp = huauv(&["compare", o, r]);
    let text = String::from_utf8_lossy(&cmp.stdout);
    assert!(cmp.status.success(), "{}", stderr(&cmp));
    assert!(
        text.contains("| env1 | air | 3 |") && text.contains("| env2 | water | 3 |"),
        "{text}"
    );
    std::fs::remove_dir_all(base).ok();
}

#[test]
fn eval_refuses_bad_input() {
    let base = tmp("bad");
    let o = base.join("x");
    let o = o.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["eval", "--policy", "genius", "--out", o],
            "unknown policy `genius`",
        ),
        (
            vec!["eval", "--scenes", "env1,env9", "--out", o],
            "unknown scene `env9`",
        ),
        (
            vec!["eval", "--domains", "air,space", "--out", o],
            "unknown domain `space`",
        ),
        (
            vec!["eval", "--trials", "0", "--out", o],
            "--trials must be at least 1",
        ),
        (
            vec!["compare", "/no/such/a", "/no/such/b"],
            "/no/such/a/trials.csv",
        ),
    ];
    for (args, needle) in cases {
        let out = huauv(&args);
        assert!(!out.status.success(), "{args:?}");
        assert!(stderr(&out).contains(needle), "{args:?}: {}", stderr(&out));
        assert!(!stderr(&out).contains("panicked"));
    }
    assert!(!Path::new(o).exists(), "nothing written on refusal");
    std::fs::remove_dir_all(base).ok();
}

/// Full speed, turning towards the pursued target: a stateless map to a normalised action.
fn steer(obs: &huauv::Observation) -> [f32; 2] {
    let i = (0..obs.n_targets())
        .find(|&i| obs.target(i).pursued)
        .unwrap_or(0);
    [
        1.0,
        (1.5 * obs.target(i).bearing_rad.sin()).clamp(-1.0, 1.0),
    ]
}

/// [`steer`] as a per-trial policy.
struct Steer {
    v_max_m_s: f32,
    w_max_rad_s: f32,
}

impl huauv::agents::Policy for Steer {
    fn name(&self) -> &str {
        "steer"
    }
    fn act(&mut self, observation: &huauv::Observation) -> huauv::Action {
        huauv::Action::from_unit(steer(observation), self.v_max_m_s, self.w_max_rad_s)
    }
}

/// [`steer`] on a batch, row by row.
struct BatchedSteer {
    n_targets: usize,
    calls: usize,
}

impl huauv::agents::BatchPolicy for BatchedSteer {
    fn name(&self) -> &str {
        "steer"
    }
    fn act_batch(
        &mut self,
        observations: &[f32],
        obs_len: usize,
        actions_unit: &mut [f32],
    ) -> huauv::Result<()> {
        self.calls += 1;
        for (row, out) in observations.chunks(obs_len).zip(actions_unit.chunks_mut(2)) {
            let obs = huauv::Observation::from_values(row.to_vec(), self.n_targets)?;
            out.copy_from_slice(&steer(&obs));
        }
        Ok(())
    }
}

#[test]
fn a_batched_policy_gets_the_same_records_as_the_same_policy_run_trial_by_trial() {
    let scene = Scene::builtin("env1").unwrap();
    let s = spec("steer", 3, 2);
    let task = scene.task.clone();
    let per_trial = run_trials(
        &s,
        &VehicleParams::builtin(),
        &|_| {
            Ok(Box::new(Steer {
                v_max_m_s: task.v_max_m_s,
                w_max_rad_s: task.w_max_rad_s,
            }))
        },
        &|_| {},
        &AtomicBool::new(false),
    )
    .unwrap();
    let mut batched = BatchedSteer {
        n_targets: scene.targets.count,
        calls: 0,
    };
    let seen = std::sync::atomic::AtomicUsize::new(0);
    let records = huauv::eval::harness::run_trials_batched(
        &s,
        &VehicleParams::builtin(),
        &mut batched,
        &|_| {
            seen.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        },
        &AtomicBool::new(false),
    )
    .unwrap();
    assert_eq!(records, per_trial);
    assert_eq!(seen.into_inner(), records.len());
    assert!(
        records.iter().any(|r| r.collided),
        "some trial collides (ends early)"
    );
    // One call per step for all 12 trials together, not one per trial and step.
    let longest = records.iter().map(|r| r.steps).max().unwrap() as usize;
    assert_eq!(batched.calls, longest);
}

#[test]
fn a_batched_policy_that_returns_nan_is_refused_by_name() {
    struct Nan;
    impl huauv::agents::BatchPolicy for Nan {
        fn name(&self) -> &str {
            "nan"
        }
        fn act_batch(&mut self, _: &[f32], _: usize, a: &mut [f32]) -> huauv::Result<()> {
            a.fill(f32::NAN);
            Ok(())
        }
    }
    let err = huauv::eval::harness::run_trials_batched(
        &spec("nan", 2, 1),
        &VehicleParams::builtin(),
        &mut Nan,
        &|_| {},
        &AtomicBool::new(false),
    )
    .unwrap_err();
    assert!(err.to_string().contains("non-finite action"), "{err}");
}

#[test]
fn report_gives_table_i_and_each_folders_paired_ratio_to_the_baseline() {
    let dir = std::env::temp_dir().join(format!("huauv-report-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let write = |name: &str, policy: &str| {
        let folder = dir.join(name);
        std::fs::create_dir_all(&folder).unwrap();
        std::fs::write(
            folder.join("trials.csv"),
            trials_csv(&run(policy, 3, 0)).unwrap(),
        )
        .unwrap();
        folder
    };
    let (idle, random) = (write("idle", "idle"), write("random", "random"));
    let again = write("idle_again", "idle");
    let text = huauv::demo::report_results(&idle, &[random.as_path(), again.as_path()]).unwrap();
    // Table I: per scene, the folders in order and the baseline last; a second folder of one
    // policy is told apart by its name.
    let models: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with("| RANDOM") || l.starts_with("| IDLE"))
        .map(|l| l.split(" |").next().unwrap())
        .collect();
    assert_eq!(
        models,
        [
            "| RANDOM (Env1)",
            "| IDLE [idle_again] (Env1)",
            "| IDLE (Env1)",
            "| RANDOM (Env2)",
            "| IDLE [idle_again] (Env2)",
            "| IDLE (Env2)"
        ],
        "{text}"
    );
    // Ratios: a folder against the same runs is exactly 1 in every cell.
    let rows: Vec<&str> = text.lines().filter(|l| l.starts_with("| env")).collect();
    assert_eq!(rows.len(), 4, "{text}");
    for row in rows {
        let cols: Vec<&str> = row.split(" | ").collect();
        assert!(cols[6].starts_with("1.000 [1.000, 1.000]"), "{row}");
        assert!(cols[3].ends_with(" / 3"), "collided, of 3 trials: {row}");
    }
    assert!(text.contains("RANDOM / IDLE [95 % CI]"), "{text}");
    // A folder without results is named.
    let err = huauv::demo::report_results(&idle, &[dir.join("missing").as_path()])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("missing") && err.contains("trials.csv"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
