//! Distillation (DAgger): a fresh student learns its teacher's commands, the policy it writes
//! loads and acts as the trained student, a run repeats bit for bit, a guarded teacher's
//! interventions are counted, and bad settings are refused with the field named.

use std::path::Path;

use huauv::agents::Policy;
use huauv::agents::dsac::{DsacConfig, DsacPolicy};
use huauv::learn::distill::{self, DistillConfig, DistillOptions};
use huauv::scene::Scene;
use huauv::task::MonitoringEnv;

/// A fresh scratch folder for one test.
fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("huauv-distill-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn options(out: &Path, teacher: &str, scene: &str, config: DistillConfig) -> DistillOptions {
    DistillOptions {
        teacher: teacher.into(),
        student: "new".into(),
        new_student: DsacConfig {
            hidden: 32,
            seed: 3,
            ..DsacConfig::default()
        },
        scene: scene.into(),
        domain: "air".into(),
        out: out.to_path_buf(),
        config,
        command: "test".into(),
    }
}

/// The rounds of a distillation in Env 2 in `dir/name`.
fn rounds_in(
    dir: &Path,
    name: &str,
    teacher: &str,
    config: DistillConfig,
) -> Vec<distill::RoundRecord> {
    let o = options(&dir.join(name), teacher, "env2", config);
    distill::run(&o, &mut |_| {}).unwrap().rounds
}

/// Two rounds of 6000 steps, the student driving every step of the second, barely trained.
fn student_driving() -> DistillConfig {
    DistillConfig {
        rounds: 2,
        steps_per_round: 6000,
        updates_per_round: 3,
        teacher_share: 0.0,
        ..small()
    }
}

fn small() -> DistillConfig {
    DistillConfig {
        rounds: 3,
        steps_per_round: 3000,
        envs: 2,
        episode_steps: 1500,
        updates_per_round: 400,
        batch_size: 64,
        lr: 1e-3,
        seed: 11,
        ..DistillConfig::default()
    }
}

/// The mean squared difference (unit action space) between `student`'s commands and pure
/// pursuit's over `steps` steps that `student` drives in air (a new episode after one ends);
/// `each` sees every observation and the student's command for it.
fn error_to_pursuit(
    student: &mut dyn Policy,
    scene: &Scene,
    seed: u64,
    steps: usize,
    each: &mut dyn FnMut(&huauv::task::Observation, huauv::task::Action),
) -> f32 {
    let task = &scene.task;
    let mut pursuit = huauv::agents::policy_by_name("pursuit", task).unwrap();
    let mut env = MonitoringEnv::new(
        scene.clone(),
        "air".parse().unwrap(),
        huauv::physics::vehicle::VehicleParams::builtin(),
    );
    let mut obs = env.reset(seed);
    let mut sum = 0.0f32;
    for _ in 0..steps {
        let action = student.act(&obs);
        each(&obs, action);
        let (s, t) = (
            action.to_unit(task.v_max_m_s, task.w_max_rad_s),
            pursuit.act(&obs).to_unit(task.v_max_m_s, task.w_max_rad_s),
        );
        sum += (s[0] - t[0]).powi(2) + (s[1] - t[1]).powi(2);
        let result = env.step(action).unwrap();
        obs = if result.terminated || result.truncated {
            env.reset(seed + 1)
        } else {
            result.observation
        };
    }
    sum / steps as f32
}

#[test]
fn a_fresh_student_learns_its_teachers_commands_and_its_policy_folder_acts_as_it() {
    let dir = scratch("learns");
    let out = dir.join("d");
    let outcome = distill::run(&options(&out, "pursuit", "env1", small()), &mut |_| {}).unwrap();
    let rounds = &outcome.rounds;
    assert_eq!(rounds.len(), 3);
    // Round r's error is measured on states the student of round r-1 has not trained on.
    let (first, last) = (rounds[0].fresh_error, rounds[2].fresh_error);
    assert!(
        last < 0.3 * first,
        "the student's error on new states fell from {first} to only {last}"
    );
    assert_eq!(
        rounds[0].student_steps, 0,
        "the teacher alone drives round 0"
    );
    assert!(rounds[2].student_steps > 0);
    assert_eq!(rounds[2].samples, 9000);
    for r in 0..3 {
        assert!(
            out.join("rounds")
                .join(format!("{r:02}"))
                .join("actor.bpk")
                .is_file()
        );
    }
    let csv = std::fs::read_to_string(out.join("rounds.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4, "{csv}");

    // `dsac:OUT` is the last round's student; it drives as pursuit does, closely.
    let scene = Scene::builtin("env1").unwrap();
    let mut student = DsacPolicy::load(&out, &scene.task).unwrap();
    let mut last_round = DsacPolicy::load(&out.join("rounds").join("02"), &scene.task).unwrap();
    assert_eq!(student.actor(), last_round.actor());
    let error = error_to_pursuit(&mut student, &scene, 424_242, 300, &mut |obs, a| {
        assert_eq!(a, last_round.act(obs))
    });
    assert!(error < 0.1, "mean squared error {error}");

    // A folder that holds a distillation is not written over.
    let again = distill::run(&options(&out, "pursuit", "env1", small()), &mut |_| {}).unwrap_err();
    assert!(again.to_string().contains("rounds.csv"), "{again}");
}

#[test]
fn a_distillation_repeats_bit_for_bit_and_counts_a_guarded_teachers_interventions() {
    let dir = scratch("repeat");
    let config = DistillConfig {
        rounds: 2,
        steps_per_round: 2000,
        updates_per_round: 50,
        ..small()
    };
    let run = |name: &str| {
        let out = dir.join(name);
        // A student with a memory of returns, on the narrow view half the time: its memory
        // is per environment and per episode, and repeats too.
        let mut options = options(&out, "guarded:pursuit", "env2", config.clone());
        options.new_student.range_memory_s = 20.0;
        options.config.narrow_view_share = 0.5;
        let outcome = distill::run(&options, &mut |_| {}).unwrap();
        let (_, saved) = huauv::agents::dsac::policy_file::load_policy(&out).unwrap();
        assert_eq!(
            saved.range_memory_s, 20.0,
            "the student's memory is saved with it"
        );
        // The weights (the burnpack file also holds per-process parameter ids).
        let actor = huauv::agents::dsac::policy_file::load_actor(&out).unwrap();
        (outcome, actor)
    };
    let (a, actor_a) = run("a");
    let (b, actor_b) = run("b");
    assert!(actor_a == actor_b, "the two runs' actors differ");
    let strip = |o: &distill::DistillOutcome| {
        o.rounds
            .iter()
            .map(|r| {
                (
                    r.samples,
                    r.guard_samples,
                    r.collisions,
                    r.fresh_error.to_bits(),
                )
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(strip(&a), strip(&b));
    // Among the risers the guard turns pursuit aside now and then, never always.
    let guard = a.rounds[1].guard_samples;
    assert!(guard > 0 && guard < a.rounds[1].samples, "{guard}");
}

#[test]
fn a_teacher_given_the_narrow_view_drives_as_under_water() {
    // Round 0 is the teacher alone. On the sonar's view its guard keeps the narrow field of
    // view's limits (0.3 m/s^2 of braking, not 1.0), so it caps pursuit's full-speed commands
    // more often than on the whole view (27 % of the steps against 20 % here).
    let dir = scratch("narrow-teacher");
    let config = DistillConfig {
        rounds: 1,
        steps_per_round: 4000,
        updates_per_round: 5,
        narrow_view_share: 1.0,
        ..small()
    };
    let guard_share = |name: &str, narrow_view_teacher: bool| {
        let config = DistillConfig {
            narrow_view_teacher,
            ..config.clone()
        };
        let r = rounds_in(&dir, name, "guarded:pursuit", config)[0].clone();
        r.guard_samples as f64 / r.samples as f64
    };
    let (whole, narrow) = (guard_share("whole", false), guard_share("narrow", true));
    assert!(
        narrow > 1.15 * whole,
        "the guard acted on {narrow} of the steps with the narrow view, {whole} with the whole"
    );
}

#[test]
fn a_residual_student_learns_the_correction_to_its_base_and_acts_through_it() {
    // Taught by pursuit itself, a residual student on top of pursuit has only to learn a
    // correction of zero: with the small budget that leaves a plain student well off its
    // teacher, the residual one drives as pursuit almost exactly (labelled with the command
    // instead of the correction, its commands would be pursuit's plus twice pursuit's).
    let dir = scratch("residual");
    let config = DistillConfig {
        rounds: 2,
        steps_per_round: 2000,
        updates_per_round: 150,
        ..small()
    };
    let run = |name: &str, residual: &str| {
        let out = dir.join(name);
        let mut o = options(&out, "pursuit", "env1", config.clone());
        o.new_student.residual = residual.parse().unwrap();
        let outcome = distill::run(&o, &mut |_| {}).unwrap();
        (out, outcome.rounds[1].fresh_error)
    };
    let (plain_out, plain) = run("plain", "none");
    let (residual_out, residual) = run("residual", "pursuit");
    assert!(
        residual < 0.02 && residual < 0.2 * plain,
        "fresh error: residual {residual}, plain {plain}"
    );
    let (_, saved) = huauv::agents::dsac::policy_file::load_policy(&residual_out).unwrap();
    assert_eq!(
        saved.residual,
        huauv::agents::dsac::Residual::Pursuit,
        "saved with its base"
    );
    // Its policy folder acts through the base: as pursuit, where the plain one does not.
    let scene = Scene::builtin("env1").unwrap();
    let task = &scene.task;
    let error = |out: &Path| {
        let mut student = DsacPolicy::load(out, task).unwrap();
        error_to_pursuit(&mut student, &scene, 5150, 200, &mut |_, _| {})
    };
    let (residual_drive, plain_drive) = (error(&residual_out), error(&plain_out));
    assert!(
        residual_drive < 0.02 && residual_drive < plain_drive,
        "driving: residual {residual_drive}, plain {plain_drive}"
    );
}

#[test]
fn a_student_driving_through_its_own_guard_collides_less_and_learns_on_those_states() {
    // A student given almost no training drives into the risers; through its own guard (in
    // every episode here) it does so far less, and the steps it drives still join the data.
    let dir = scratch("student-guard");
    let run = |name: &str, share: f32| {
        let config = DistillConfig {
            student_guard_share: share,
            ..student_driving()
        };
        let r = rounds_in(&dir, name, "guarded:pursuit", config)[1].clone();
        assert_eq!(
            r.student_steps, 6000,
            "the student drives every step of round 1"
        );
        assert_eq!(r.samples, 12000);
        r.collisions
    };
    let (bare, guarded) = (run("bare", 0.0), run("guarded", 1.0));
    assert!(
        bare >= 2 && guarded * 2 < bare,
        "collisions in round 1: {bare} bare, {guarded} through the student's guard"
    );
}

#[test]
fn with_own_guard_labels_the_students_guard_corrects_its_own_commands_into_the_labels() {
    // The teacher (plain pursuit) has no guard, so every guard-made label is the student's own
    // guard correcting the student's command: exactly the steps it drove whose command that
    // guard changed, although it drives bare (the guard runs in the shadow).
    let dir = scratch("own-guard-labels");
    let plain = rounds_in(&dir, "plain", "pursuit", student_driving());
    let own_labels = DistillConfig {
        own_guard_labels: true,
        ..student_driving()
    };
    let own = rounds_in(&dir, "own", "pursuit", own_labels.clone());
    assert_eq!(
        plain[1].guard_samples, 0,
        "no guard labels without the option"
    );
    assert_eq!(plain[1].own_guard_steps, 0, "nor a guard running");
    // Round 0: the teacher drives, and the guard corrects the student's unused commands.
    assert_eq!(own[0].student_steps, 0);
    assert!(own[0].guard_samples > 0, "{:?}", own[0]);
    let round1 = own[1].guard_samples - own[0].guard_samples;
    assert!(round1 > 0, "{:?}", own[1]);
    assert_eq!(round1, own[1].own_guard_steps, "{:?}", own[1]);
    // Bare, the student drove the same steps as without the option (labels differ, not
    // driving): the same collisions in round 0, where the teacher drives.
    assert_eq!(own[0].collisions, plain[0].collisions);
    assert!(own[1].fresh_error_guard > 0.0);
    // A wider berth: the guard corrects more of the same commands in round 0 (the teacher
    // drives, so the states are the same).
    let wide = DistillConfig {
        own_guard_margin_m: 0.3,
        ..own_labels
    };
    let wide = rounds_in(&dir, "wide", "pursuit", wide);
    assert!(
        wide[0].guard_samples > own[0].guard_samples,
        "{} against {}",
        wide[0].guard_samples,
        own[0].guard_samples
    );
}

#[test]
fn the_narrow_view_margin_applies_in_the_narrow_view_episodes_only() {
    // Every episode narrow, round 0 only (the teacher drives, so the states are the same
    // whatever the margins): the own guard corrects exactly as many commands with the narrow
    // margin set to M as with M everywhere, and ignores the full-view margin.
    let dir = scratch("narrow-margin");
    let narrow = |name: &str, margin_m: f32, narrow_m: Option<f32>| {
        let config = DistillConfig {
            rounds: 1,
            own_guard_labels: true,
            narrow_view_share: 1.0,
            own_guard_margin_m: margin_m,
            own_guard_margin_narrow_m: narrow_m,
            ..student_driving()
        };
        rounds_in(&dir, name, "pursuit", config)[0].guard_samples
    };
    let wide_everywhere = narrow("wide", 0.3, None);
    let usual_everywhere = narrow("usual", 0.0, None);
    assert!(wide_everywhere > usual_everywhere);
    assert_eq!(narrow("wide-narrow", 0.0, Some(0.3)), wide_everywhere);
    assert_eq!(narrow("usual-narrow", 0.3, Some(0.0)), usual_everywhere);
}

#[test]
fn bad_distillation_settings_are_refused_with_the_field_named() {
    let dir = scratch("refused");
    let out = dir.join("d");
    let refused = |config: DistillConfig, teacher: &str, student: &str| {
        let mut o = options(&out, teacher, "env1", config);
        o.student = student.into();
        distill::run(&o, &mut |_| {}).unwrap_err().to_string()
    };
    let share = DistillConfig {
        teacher_share: 1.5,
        ..small()
    };
    assert!(refused(share, "pursuit", "new").contains("teacher_share"));
    let none = DistillConfig {
        rounds: 0,
        ..small()
    };
    assert!(refused(none, "pursuit", "new").contains("rounds"));
    let teacher_only = DistillConfig {
        narrow_view_teacher: true,
        ..small()
    };
    assert!(refused(teacher_only, "pursuit", "new").contains("narrow_view_teacher"));
    let guard_share = DistillConfig {
        student_guard_share: -0.1,
        ..small()
    };
    assert!(refused(guard_share, "pursuit", "new").contains("student_guard_share"));
    let margin = DistillConfig {
        own_guard_margin_m: f32::NAN,
        ..small()
    };
    assert!(refused(margin, "pursuit", "new").contains("own_guard_margin_m"));
    let narrow_margin = DistillConfig {
        own_guard_margin_narrow_m: Some(0.2),
        ..small()
    };
    assert!(refused(narrow_margin, "pursuit", "new").contains("own_guard_margin_narrow_m"));
    assert!(refused(small(), "pursuit", "nobody").contains("student"));
    assert!(refused(small(), "no-such-policy", "new").contains("no-such-policy"));
    let toml = DistillConfig::from_toml_str("rounds = 2\nbeta = 1\n", "d.toml").unwrap_err();
    assert!(toml.to_string().contains("d.toml"), "{toml}");
    assert!(!out.join("rounds.csv").exists());
}

#[test]
fn a_distillation_that_goes_on_from_an_earlier_student_numbers_its_rounds_on() {
    let dir = scratch("first-round");
    let first = dir.join("first");
    let config = DistillConfig {
        rounds: 1,
        steps_per_round: 600,
        updates_per_round: 5,
        ..small()
    };
    distill::run(
        &options(&first, "pursuit", "env1", config.clone()),
        &mut |_| {},
    )
    .unwrap();
    let mut on = options(
        &dir.join("on"),
        "pursuit",
        "env1",
        DistillConfig {
            first_round: 3,
            ..config
        },
    );
    on.student = format!("dsac:{}", first.join("rounds").join("00").display());
    let outcome = distill::run(&on, &mut |_| {}).unwrap();
    let record = &outcome.rounds[0];
    assert_eq!(record.round, 3);
    assert_eq!(record.teacher_share, 0.125, "beta^3 of the teacher's steps");
    assert!(record.student_steps > 0);
    assert!(
        dir.join("on")
            .join("rounds")
            .join("03")
            .join("actor.bpk")
            .is_file()
    );
}
