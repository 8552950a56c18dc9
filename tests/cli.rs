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
fn demo_runs_with_no_arguments() {
    let out = huauv(&[]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stdout.contains("domain air") && stdout.contains("domain water"),
        "{stdout}"
    );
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
