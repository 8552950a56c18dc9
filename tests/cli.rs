//! The command-line shell: summaries, scene checks, clear errors and non-zero exits.

use std::process::{Command, Output};

fn huauv(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_huauv"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("the binary runs")
}

fn text(out: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn run_prints_a_summary() {
    let out = huauv(&[
        "run", "--scene", "env2", "--domain", "water", "--policy", "idle", "--steps", "300",
        "--seed", "4",
    ]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    for needle in [
        "scene env2",
        "domain water",
        "policy idle",
        "seed 4",
        "steps 300",
        "collisions 0",
        "mean sigma",
        "first visit",
    ] {
        assert!(stdout.contains(needle), "missing `{needle}` in:\n{stdout}");
    }
    // Three targets, one row each.
    assert_eq!(
        stdout
            .lines()
            .filter(|l| l.trim_start().starts_with(['1', '2', '3']))
            .count(),
        3,
        "{stdout}"
    );
}

#[test]
fn run_is_reproducible_from_the_command_line() {
    let args = [
        "run", "--scene", "env1", "--domain", "air", "--policy", "random", "--steps", "400",
        "--seed", "9",
    ];
    let strip = |s: String| {
        s.lines()
            .filter(|l| !l.contains("wall time"))
            .collect::<Vec<_>>()
            .join("\n")
    };
    let a = strip(text(&huauv(&args)).0);
    let b = strip(text(&huauv(&args)).0);
    assert_eq!(a, b);
}

#[test]
fn demo_runs_the_shipped_policy_beside_bug2_with_no_arguments() {
    // The demo writes into results/demo under the working directory: run it in a scratch one.
    let dir = std::env::temp_dir().join(format!("huauv-demo-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_huauv"))
        .current_dir(&dir)
        .output()
        .unwrap();
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("| DISTILLED+GUARD (Env2) |"), "{stdout}");
    assert!(stdout.contains("| BUG2 (Env2) |"), "{stdout}");
    for f in [
        "trials.csv",
        "summary.csv",
        "table.md",
        "uncertainty_env2_air.png",
        "topview_env2_water.png",
    ] {
        assert!(dir.join("results/demo").join(f).is_file(), "{f}");
        assert!(dir.join("results/demo_bug2").join(f).is_file(), "{f}");
    }
    // The paired comparison, one row per cell.
    assert!(stdout.contains("ratio A / B"), "{stdout}");
    for cell in ["| env2 | air | 10 |", "| env2 | water | 10 |"] {
        assert!(stdout.contains(cell), "{cell}: {stdout}");
    }
    assert!(
        stdout.contains("results/demo/uncertainty_env2_air.png"),
        "the demo says where the plots are"
    );
    // The recorded episode and its frames, and how to look at them.
    assert!(dir.join("demo.rrd").is_file(), "{stdout}");
    assert!(!dir.join("demo.rrd.partial").exists());
    assert!(stdout.contains("rerun demo.rrd"), "{stdout}");
    assert!(stdout.contains("--rerun connect:HOST:PORT"), "{stdout}");
    let frames = dir.join("results/demo_episode/frames");
    if !stderr.contains("no frames will be rendered") {
        assert!(frames.join("top_000000.png").is_file(), "{stderr}");
        assert!(frames.join("chase_005000.png").is_file(), "{stderr}");
    }
    // Running it again replaces its own results.
    let again = Command::new(env!("CARGO_BIN_EXE_huauv"))
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(again.status.success(), "{}", text(&again).1);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn scene_check_prints_what_the_scene_holds() {
    let out = huauv(&["scene", "check", "scenes/env2.toml"]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stdout.contains("obstacles: 4")
            && stdout.contains("cylinder at (2.5, 2.5) m, radius 0.3 m"),
        "{stdout}"
    );
}

#[test]
fn scene_check_json_gives_the_resolved_geometry() {
    let out = huauv(&["scene", "check", "env2", "--json"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("stdout is JSON");
    assert_eq!(v["tank"]["x_min_m"], -5.0);
    assert_eq!(v["tank"]["x_max_m"], 5.0);
    assert_eq!(v["tank"]["z_max_m"], 3.5);
    let obstacles = v["obstacles"].as_array().unwrap();
    assert_eq!(obstacles.len(), 4);
    assert_eq!(obstacles[0]["shape"], "cylinder");
    assert_eq!(obstacles[0]["radius_m"], 0.3);
    assert_eq!(obstacles[0]["height_m"], 3.5);
    assert_eq!(obstacles[0]["center_m"][0], 2.5);
    assert_eq!(obstacles[0]["center_m"][2], 1.75);
}

#[test]
fn bad_inputs_fail_with_clear_errors() {
    let dir = std::env::temp_dir().join(format!("huauv-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        "name = \"bad\"\n[tank]\nsize_x_m = 10.0\nsize_y_m = -3.0\nheight_m = 3.5\n",
    )
    .unwrap();
    let bad = bad.to_str().unwrap();
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (
            vec!["scene", "check", bad],
            vec!["bad.toml", "tank.size_y_m"],
        ),
        (
            vec!["run", "--scene", bad],
            vec!["bad.toml", "tank.size_y_m"],
        ),
        (
            vec!["run", "--domain", "space"],
            vec!["unknown domain `space`", "air, water"],
        ),
        (
            vec!["run", "--policy", "genius"],
            vec!["unknown policy `genius`"],
        ),
        (vec!["run", "--scene", "env7"], vec!["unknown scene `env7`"]),
        (
            vec!["run", "--vehicle", "nope.toml"],
            vec!["nope.toml", "cannot read"],
        ),
        (
            vec!["scene", "check", "missing/file.toml"],
            vec!["missing/file.toml"],
        ),
    ];
    for (args, needles) in cases {
        let out = huauv(&args);
        let (_, stderr) = text(&out);
        assert!(!out.status.success(), "{args:?} should fail");
        assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
        for n in needles {
            assert!(stderr.contains(n), "{args:?}: `{n}` not in: {stderr}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn run_writes_png_sequences_of_the_episode() {
    let dir = std::env::temp_dir().join(format!("huauv-png-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_str().unwrap();
    let out = huauv(&[
        "run", "--scene", "env2", "--domain", "air", "--policy", "idle", "--steps", "40", "--png",
        d, "--every", "20", "--size", "160x120",
    ]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    let names: Vec<String> = std::fs::read_dir(&dir)
        .map(|r| {
            r.map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    if stderr.contains("no frames will be rendered") {
        // No adapter at all: the run still works and says why (CI always has lavapipe).
        assert_ne!(
            std::env::var("CI").as_deref(),
            Ok("true"),
            "CI must render: {stderr}"
        );
        assert!(names.is_empty());
    } else {
        let mut names = names;
        names.sort();
        assert_eq!(
            names,
            [
                "chase_000000.png",
                "chase_000020.png",
                "chase_000040.png",
                "top_000000.png",
                "top_000020.png",
                "top_000040.png"
            ],
            "{stdout}"
        );
        let img = image::open(dir.join("top_000040.png")).unwrap();
        assert_eq!((img.width(), img.height()), (160, 120));
    }
    let bad = huauv(&["run", "--steps", "5", "--png", d, "--camera", "side"]);
    assert!(!bad.status.success() && text(&bad).1.contains("unknown camera `side`"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn run_records_to_rerun_files_and_names_bad_sinks() {
    let dir = std::env::temp_dir().join(format!("huauv-rrd-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let rrd = dir.join("sub/run.rrd");
    let sink = format!("save:{}", rrd.display());
    let out = huauv(&[
        "run", "--scene", "env2", "--domain", "water", "--policy", "bug2", "--steps", "30",
        "--rerun", &sink, "--camera", "none",
    ]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("steps 30"), "{stdout}");
    assert!(rrd.is_file(), "{stderr}");
    assert!(!dir.join("sub/run.rrd.partial").exists());
    assert!(stderr.contains("rerun: wrote"), "{stderr}");
    for (bad, needle) in [
        ("save:x.txt", "must end in .rrd"),
        ("connect:host", "no port"),
        ("viewer", "unknown sink"),
    ] {
        let out = huauv(&["run", "--steps", "5", "--rerun", bad]);
        let (_, stderr) = text(&out);
        assert!(!out.status.success(), "{bad}");
        assert!(
            stderr.contains(needle) && stderr.contains("--rerun"),
            "{bad}: {stderr}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_unreachable_viewer_does_not_stop_a_run() {
    // A port with nothing behind it.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let sink = format!("connect:127.0.0.1:{port}");
    let out = huauv(&[
        "run", "--scene", "env1", "--domain", "air", "--policy", "bug2", "--steps", "200",
        "--rerun", &sink, "--camera", "none",
    ]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("steps 200"), "{stdout}");
    assert!(stderr.contains("slow or unreachable"), "{stderr}");
}

#[test]
fn a_policy_trained_through_the_guard_says_once_when_it_runs_without_it() {
    let dir = std::env::temp_dir().join(format!("huauv-note-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let eval = |policy: &str, out: &str| {
        let out_dir = dir.join(out);
        huauv(&[
            "eval",
            "--policy",
            policy,
            "--scenes",
            "env1",
            "--domains",
            "air",
            "--trials",
            "4",
            "--horizon",
            "200",
            "--out",
            out_dir.to_str().unwrap(),
        ])
    };
    // A policy folder whose settings say it was trained through the guard: the shipped
    // actor with `guarded = true` in its state.json (the check reads the settings only).
    let trained_guarded = dir.join("trained_guarded");
    std::fs::create_dir_all(&trained_guarded).unwrap();
    let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/policies/dsac_air");
    std::fs::copy(shipped.join("actor.bpk"), trained_guarded.join("actor.bpk")).unwrap();
    let state = std::fs::read_to_string(shipped.join("state.json")).unwrap();
    assert!(state.contains("\"guarded\": false"), "{state}");
    std::fs::write(
        trained_guarded.join("state.json"),
        state.replace("\"guarded\": false", "\"guarded\": true"),
    )
    .unwrap();
    let name = format!("dsac:{}", trained_guarded.display());
    let bare = eval(&name, "bare");
    let (_, stderr) = text(&bare);
    assert!(bare.status.success(), "{stderr}");
    assert_eq!(
        stderr.matches("trained through the safety guard").count(),
        1,
        "{stderr}"
    );
    assert!(stderr.contains(&format!("`guarded:{name}`")), "{stderr}");
    let guarded = eval(&format!("guarded:{name}"), "guarded");
    let (_, stderr) = text(&guarded);
    assert!(guarded.status.success(), "{stderr}");
    assert!(
        !stderr.contains("trained through the safety guard"),
        "{stderr}"
    );
    let table = std::fs::read_to_string(dir.join("guarded/table.md")).unwrap();
    assert!(table.contains("DSAC+GUARD (Env1)"), "{table}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bench_vector_prints_a_row_per_size_and_refuses_a_bad_list() {
    let out = huauv(&[
        "bench",
        "vector",
        "--envs",
        "1,5",
        "--threads",
        "2",
        "--seconds",
        "0.05",
    ]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    let rows: Vec<Vec<&str>> = stdout
        .lines()
        .map(|l| l.split_whitespace().collect::<Vec<_>>())
        .filter(|c| c.len() == 5 && c[0].parse::<usize>().is_ok())
        .collect();
    assert_eq!(rows.len(), 2, "{stdout}");
    // One env runs on one thread; five split over two.
    assert_eq!((rows[0][0], rows[0][1]), ("1", "1"));
    assert_eq!((rows[1][0], rows[1][1]), ("5", "2"));
    // Per second of wall time, and per second of the process's CPU time.
    assert!(rows.iter().all(|r| r[2].parse::<f64>().unwrap() > 0.0));
    assert!(rows.iter().all(|r| r[4].parse::<f64>().unwrap() > 0.0));

    let out = huauv(&["bench", "vector", "--envs", "4,0"]);
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(stderr.contains("--envs: `0`"), "{stderr}");
}

#[test]
fn distill_writes_each_rounds_student_and_refuses_a_bad_setting_by_name() {
    let dir = std::env::temp_dir().join(format!("huauv-cli-distill-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out_dir = dir.join("run");
    let out_arg = out_dir.to_string_lossy().into_owned();
    let ok = huauv(&[
        "distill",
        "--teacher",
        "guarded:pursuit",
        "--student",
        "new",
        "--scene",
        "env2",
        "--rounds",
        "2",
        "--steps-per-round",
        "400",
        "--updates-per-round",
        "3",
        "--narrow-view-share",
        "0.5",
        "--out",
        &out_arg,
    ]);
    let (stdout, stderr) = text(&ok);
    assert!(ok.status.success(), "{stderr}");
    assert!(stdout.contains("fresh error"), "{stdout}");
    for round in ["00", "01"] {
        assert!(
            out_dir
                .join("rounds")
                .join(round)
                .join("state.json")
                .is_file()
        );
    }
    // The last round's student acts as `dsac:FOLDER`.
    let run = huauv(&[
        "run",
        "--scene",
        "env1",
        "--domain",
        "air",
        "--policy",
        &format!("dsac:{out_arg}"),
        "--steps",
        "50",
    ]);
    assert!(run.status.success(), "{}", text(&run).1);
    let bad = huauv(&[
        "distill",
        "--teacher-share",
        "2",
        "--out",
        &dir.join("bad").to_string_lossy(),
    ]);
    let (_, stderr) = text(&bad);
    assert!(!bad.status.success());
    assert!(stderr.contains("teacher_share"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `train` and `distill` have dozens of research knobs: `-h` shows a run's own flags in one
/// screen, `--help` every flag under a heading per concern, each group one screen or less, and
/// both name the recipe file that carries the rest.
#[test]
fn train_and_distill_help_is_grouped_by_concern() {
    let groups: [(&str, &[&str]); 2] = [
        (
            "train",
            &["Episode", "Guard", "Network", "Schedule", "Telemetry"],
        ),
        ("distill", &["Schedule", "Guard", "Imitation"]),
    ];
    for (command, headings) in groups {
        let short = huauv(&[command, "-h"]);
        let (short_text, stderr) = text(&short);
        assert!(short.status.success(), "{stderr}");
        let long = huauv(&[command, "--help"]);
        let (long_text, stderr) = text(&long);
        assert!(long.status.success(), "{stderr}");
        for help in [&short_text, &long_text] {
            assert!(help.contains("Run:"), "{command}: no Run group in\n{help}");
            assert!(
                help.contains("--config"),
                "{command}: no recipe file in\n{help}"
            );
            assert!(
                help.contains("--out"),
                "{command}: no run folder in\n{help}"
            );
        }
        assert!(
            short_text.lines().count() <= 50,
            "{command} -h is longer than a screen:\n{short_text}"
        );
        // The group headings start a line of their own, as clap writes them.
        let sections: Vec<(&str, usize)> = long_text
            .lines()
            .enumerate()
            .filter(|(_, line)| line.ends_with(':') && !line.starts_with(' '))
            .map(|(i, line)| (line.trim_end_matches(':'), i))
            .collect();
        for heading in headings {
            assert!(
                !short_text.contains(&format!("\n{heading}:\n")),
                "{command} -h shows the {heading} group"
            );
            let at = sections
                .iter()
                .position(|(name, _)| name == heading)
                .unwrap_or_else(|| panic!("{command} --help has no {heading} group:\n{long_text}"));
            let start = sections[at].1;
            let end = sections
                .get(at + 1)
                .map_or(long_text.lines().count(), |s| s.1);
            assert!(
                end - start <= 60,
                "{command} --help: the {heading} group is {} lines",
                end - start
            );
        }
    }
}

/// `huauv run --vehicles N`: a team episode from the command line, its summary, its frames
/// and its recording; alternating starts need a scene with a water level.
#[test]
fn run_records_a_team_episode() {
    let dir = std::env::temp_dir().join(format!("huauv-team-run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_str().unwrap();
    let rrd = dir.join("team.rrd");
    let sink = format!("save:{}", rrd.display());
    let out = huauv(&[
        "run",
        "--scene",
        "env1",
        "--domain",
        "air",
        "--vehicles",
        "2",
        "--policy",
        "greedy:bug2",
        "--steps",
        "30",
        "--png",
        d,
        "--every",
        "15",
        "--camera",
        "top",
        "--size",
        "160x120",
        "--rerun",
        &sink,
    ]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stdout.contains("team of 2 (greedy:bug2) in env1 air: 30 steps"),
        "{stdout}"
    );
    assert!(
        std::fs::metadata(&rrd).is_ok_and(|m| m.len() > 1000),
        "{stderr}"
    );
    if !stderr.contains("no frames will be rendered") {
        assert!(dir.join("top_000030.png").exists(), "{stdout}");
    }
    let again = huauv(&[
        "run",
        "--scene",
        "env1",
        "--domain",
        "air",
        "--vehicles",
        "2",
        "--policy",
        "greedy:bug2",
        "--steps",
        "30",
    ]);
    let line = |s: &str| s.lines().next().unwrap_or_default().to_string();
    assert_eq!(
        line(&text(&again).0),
        line(&stdout),
        "the same team episode from the seed"
    );
    let bad = huauv(&[
        "run",
        "--scene",
        "env2",
        "--vehicles",
        "2",
        "--team-starts",
        "alternate",
    ]);
    assert!(!bad.status.success() && text(&bad).1.contains("water_level_m"));
    std::fs::remove_dir_all(&dir).ok();
}
