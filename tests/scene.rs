//! Scene and vehicle files: the paper's scenes load; every kind of bad input is refused with an
//! error that names the file and the field, and never panics.

mod common;

use huauv::Scene;
use huauv::physics::VehicleParams;
use huauv::scene::{BUILTIN_SCENES, Obstacle};

#[test]
fn builtin_scenes_match_the_files_and_the_paper() {
    for (name, _) in BUILTIN_SCENES {
        let embedded = Scene::builtin(name).unwrap();
        let file = Scene::from_file(std::path::Path::new(&format!("scenes/{name}.toml"))).unwrap();
        assert_eq!(embedded, file);
        assert_eq!(embedded.tank.size_x_m, 10.0);
        assert_eq!(embedded.tank.size_y_m, 10.0);
        assert_eq!(embedded.targets.count, 3);
        assert_eq!(embedded.task.horizon_steps, 5000);
        // lambda dt = 0.001 per step, the paper's rate.
        let per_step = embedded.task.sigma_growth_per_s * embedded.task.control_dt_s();
        assert!((per_step - 0.001).abs() < 1e-9);
    }
    assert!(Scene::builtin("env1").unwrap().obstacles.is_empty());
    let env2 = Scene::builtin("env2").unwrap();
    assert_eq!(env2.obstacles.len(), 4);
    assert!(
        env2.obstacles
            .iter()
            .all(|o| matches!(o, Obstacle::Cylinder { .. }))
    );
}

#[test]
fn load_accepts_names_and_paths() {
    assert_eq!(Scene::load("env2").unwrap().name, "env2");
    assert_eq!(Scene::load("scenes/env1.toml").unwrap().name, "env1");
    let e = Scene::load("env9").unwrap_err().to_string();
    assert!(
        e.contains("env9") && e.contains("env1, env2, crossing"),
        "{e}"
    );
    let e = Scene::load("no/such/file.toml").unwrap_err().to_string();
    assert!(
        e.contains("no/such/file.toml") && e.contains("cannot read"),
        "{e}"
    );
}

/// Asserts that parsing `text` fails with a message holding every `needle`.
fn refused(text: &str, needles: &[&str]) {
    let err = Scene::from_toml_str(text, "bad.toml").expect_err("must be refused");
    let msg = err.to_string();
    assert!(msg.starts_with("bad.toml"), "names the file: {msg}");
    for n in needles {
        assert!(msg.contains(n), "`{msg}` should mention `{n}`");
    }
}

fn env2_with(edit: impl Fn(String) -> String) -> huauv::Result<Scene> {
    common::edited_builtin("env2", edit)
}

const MINIMAL: &str = "name = \"t\"\n[tank]\nsize_x_m = 10.0\nsize_y_m = 10.0\nheight_m = 3.5\n";

#[test]
fn minimal_scene_takes_the_paper_defaults() {
    let s = Scene::from_toml_str(MINIMAL, "minimal").unwrap();
    assert_eq!(s.targets.count, 3);
    assert_eq!(s.task.control_hz, 10.0);
}

#[test]
fn syntax_errors_are_refused() {
    refused("name = \"t\"\n[tank\nsize_x_m = 10.0\n", &["line 2"]);
}

#[test]
fn empty_files_are_refused() {
    refused("", &["empty"]);
    refused("  \n# only a comment\n", &["empty"]);
}

#[test]
fn unknown_fields_are_refused() {
    refused(&format!("{MINIMAL}colour = \"red\"\n"), &["colour"]);
    refused(&MINIMAL.replace("height_m", "heigth_m"), &["heigth_m"]);
    let e = env2_with(|t| t.replacen("radius_m = 0.3", "radus_m = 0.3", 1))
        .unwrap_err()
        .to_string();
    assert!(e.contains("radus_m"), "{e}");
}

#[test]
fn missing_fields_are_refused() {
    refused("name = \"t\"\n", &["tank"]);
    refused(
        "name = \"t\"\n[tank]\nsize_x_m = 10.0\nsize_y_m = 10.0\n",
        &["height_m"],
    );
}

#[test]
fn wrong_types_are_refused() {
    refused(
        &MINIMAL.replace("size_x_m = 10.0", "size_x_m = \"ten\""),
        &["size_x_m"],
    );
    refused(
        &format!("{MINIMAL}[task]\nhorizon_steps = -5\n"),
        &["horizon_steps"],
    );
}

#[test]
fn non_finite_and_negative_sizes_are_refused() {
    refused(
        &MINIMAL.replace("size_x_m = 10.0", "size_x_m = nan"),
        &["tank.size_x_m", "finite"],
    );
    refused(
        &MINIMAL.replace("size_y_m = 10.0", "size_y_m = inf"),
        &["tank.size_y_m"],
    );
    refused(
        &MINIMAL.replace("height_m = 3.5", "height_m = -1.0"),
        &["tank.height_m", "> 0"],
    );
    let e = env2_with(|t| t.replacen("radius_m = 0.3", "radius_m = -0.3", 1))
        .unwrap_err()
        .to_string();
    assert!(e.contains("obstacles[0].radius_m"), "{e}");
    let e = env2_with(|t| t.replacen("radius_m = 0.3", "radius_m = nan", 1))
        .unwrap_err()
        .to_string();
    assert!(e.contains("obstacles[0].radius_m"), "{e}");
    refused(
        &format!("{MINIMAL}[task]\nsense_radius_m = 0.0\n"),
        &["task.sense_radius_m"],
    );
    refused(
        &format!("{MINIMAL}[task]\ncontrol_hz = inf\n"),
        &["task.control_hz"],
    );
}

#[test]
fn obstacles_outside_the_tank_are_refused() {
    let e = env2_with(|t| t.replacen("center_m = [2.5, 2.5]", "center_m = [4.9, 2.5]", 1))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("obstacles[0].center_m") && e.contains("outside the tank"),
        "{e}"
    );
    let text = format!(
        "{MINIMAL}[[obstacles]]\nshape = \"box\"\ncenter_m = [4.0, 0.0]\nhalf_extents_m = [1.5, 0.2]\n"
    );
    refused(&text, &["obstacles[0].center_m", "outside"]);
}

#[test]
fn overlapping_obstacles_are_refused() {
    let e = env2_with(|t| t.replacen("center_m = [-2.5, 2.5]", "center_m = [2.0, 2.5]", 1))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("obstacles[1]") && e.contains("overlaps obstacles[0]"),
        "{e}"
    );
    let boxes = format!(
        "{MINIMAL}[[obstacles]]\nshape = \"box\"\ncenter_m = [0.0, 0.0]\nhalf_extents_m = [1.0, 0.2]\nyaw_rad = 0.785\n\
         [[obstacles]]\nshape = \"box\"\ncenter_m = [0.9, 0.9]\nhalf_extents_m = [0.3, 0.3]\n"
    );
    refused(&boxes, &["obstacles[1]", "overlaps"]);
    // Rotated boxes that only look close are accepted (the test is exact, not a bounding circle).
    let apart = format!(
        "{MINIMAL}[[obstacles]]\nshape = \"box\"\ncenter_m = [0.0, 0.0]\nhalf_extents_m = [1.0, 0.2]\n\
         [[obstacles]]\nshape = \"cylinder\"\ncenter_m = [0.0, 0.6]\nradius_m = 0.3\n"
    );
    Scene::from_toml_str(&apart, "apart").unwrap();
}

#[test]
fn target_paths_leaving_the_tank_are_refused() {
    refused(
        &format!("{MINIMAL}[targets]\namplitude_m = [2.0, 6.0]\n"),
        &["targets.amplitude_m", "leave the tank"],
    );
    refused(
        &format!("{MINIMAL}[targets]\ncenter_m = [1.0, 0.0]\n"),
        &["targets.amplitude_m", "leave the tank"],
    );
    refused(
        &format!("{MINIMAL}[targets]\namplitude_m = [4.0, 3.0]\n"),
        &["targets.amplitude_m"],
    );
    refused(
        &format!("{MINIMAL}[targets]\nfrequency = [2.0, 2.5]\n"),
        &["targets.frequency[1]"],
    );
    refused(
        &format!("{MINIMAL}[targets]\nspeed_m_s = [0.0, 0.25]\n"),
        &["targets.speed_m_s"],
    );
    refused(
        &format!("{MINIMAL}[targets]\ncount = 0\n"),
        &["targets.count"],
    );
}

#[test]
fn domain_settings_are_checked() {
    refused(
        &format!("{MINIMAL}[water]\nsurface_z_m = 5.0\n"),
        &["water.surface_z_m", "overflow"],
    );
    refused(
        &format!("{MINIMAL}[water]\nhold_z_m = 3.2\n"),
        &["water.hold_z_m", "surface"],
    );
    refused(
        &format!("{MINIMAL}[air]\nhold_altitude_m = 4.0\n"),
        &["air.hold_altitude_m"],
    );
    refused(
        &format!(
            "{MINIMAL}[air]\nwind = {{ mean_m_s = [0.0, nan], reversion_per_s = 1.0, std_m_s = 0.1 }}\n"
        ),
        &["air.wind.mean_m_s[1]"],
    );
}

#[test]
fn vehicle_file_ships_valid_and_bad_vehicles_are_refused() {
    let v = VehicleParams::from_file(std::path::Path::new("assets/vehicle.toml")).unwrap();
    assert_eq!(v, VehicleParams::builtin());
    let text = huauv::physics::vehicle::BUILTIN_VEHICLE;
    let bad = |t: String, needles: &[&str]| {
        let e = VehicleParams::from_toml_str(&t, "veh.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("veh.toml"), "{e}");
        for n in needles {
            assert!(e.contains(n), "`{e}` should mention `{n}`");
        }
    };
    bad(String::new(), &["empty"]);
    bad(
        text.replace("mass_kg = 2.0", "mass_kg = -2.0"),
        &["body.mass_kg"],
    );
    bad(
        text.replace("volume_m3 = 0.002", "volume_m3 = nan"),
        &["body.volume_m3"],
    );
    bad(text.replace("mass_kg = 2.0", "mas_kg = 2.0"), &["mas_kg"]);
    bad(
        text.replace("[water.controller]", "[water.controler]"),
        &["controler"],
    );
    bad(
        text.replace(
            "vertical_force_range_n = [0.0, 40.0]",
            "vertical_force_range_n = [40.0, 0.0]",
        ),
        &["air.vertical_force_range_n"],
    );
    bad(
        text.replace(
            "center_of_buoyancy_m = [0.0, 0.0, 0.02]",
            "center_of_buoyancy_m = [0.0, 0.0, 2.0]",
        ),
        &["body.center_of_buoyancy_m[2]"],
    );
    let e = VehicleParams::from_file(std::path::Path::new("assets/missing.toml")).unwrap_err();
    assert!(e.to_string().contains("assets/missing.toml"));
}

/// A scene may extend an embedded one and state only what differs: `crossing3d` is the
/// crossing scene with the 3-D task, its other tables and keys the base's.
#[test]
fn a_scene_extends_an_embedded_one_key_by_key() {
    let base = Scene::builtin("crossing").unwrap();
    let variant = Scene::builtin("crossing3d").unwrap();
    assert!(variant.task.vertical && !base.task.vertical);
    let mut expected = base.clone();
    expected.name = "crossing3d".into();
    expected.description = variant.description.clone();
    expected.task.vertical = true;
    assert_eq!(variant, expected);

    // One key of one table: the rest of the table is the base's.
    let s = Scene::from_toml_str(
        "name = \"deeper\"\nextends = \"crossing\"\n[tank]\nwater_level_m = 2.0\n",
        "deeper.toml",
    )
    .unwrap();
    assert_eq!(s.tank.water_level_m, Some(2.0));
    assert_eq!(s.water.surface_z_m, 2.0);
    assert_eq!((s.tank.size_x_m, s.tank.height_m), (10.0, 3.5));
    assert_eq!(s.obstacles, base.obstacles);

    refused(
        "name = \"x\"\nextends = \"env9\"\n",
        &["env9", "env1, env2, crossing"],
    );
    refused(
        "name = \"x\"\nextends = 3\n",
        &["extends", "embedded scene"],
    );
    // The merged scene is validated as any other, naming the file.
    refused(
        "name = \"x\"\nextends = \"env2\"\n[tank]\nheight_m = -1.0\n",
        &["tank.height_m"],
    );
}

/// Every scene file shipped under `scenes/` (the embedded ones and the variants) parses and
/// validates; the outdoor variant's breeze, current and randomisation are as documented.
#[test]
fn every_scene_file_shipped_parses() {
    let mut seen = 0;
    for dir in ["scenes", "scenes/variants"] {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                Scene::from_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                seen += 1;
            }
        }
    }
    assert!(seen >= 5, "{seen} scene files");
    let outdoor = Scene::load("scenes/variants/crossing_outdoor.toml").unwrap();
    assert_eq!(outdoor.air.wind.mean_m_s, [2.5, 0.0]);
    assert_eq!(outdoor.water.current.mean_m_s, [0.15, 0.0]);
    assert_eq!(outdoor.randomise.drag_fraction, 0.2);
    assert_eq!(outdoor.tank.water_level_m, Some(1.5));
}
