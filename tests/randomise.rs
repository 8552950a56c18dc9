//! Domain randomisation of the vehicle (`[randomise]` in a scene): each episode draws its mass,
//! drag and added mass from the seed, the physics simulates the draw, and the low-level
//! controller keeps the nominal model.

use huauv::physics::VehicleParams;
use huauv::scene::{Domain, Scene};
use huauv::task::{Action, MonitoringEnv};

fn randomised(base: &str, mass: f32, drag: f32, added: f32) -> Scene {
    let text = format!(
        "name = \"randomised\"\nextends = \"{base}\"\n[randomise]\nmass_fraction = {mass}\n\
         drag_fraction = {drag}\nadded_mass_fraction = {added}\n"
    );
    Scene::from_toml_str(&text, "randomised.toml").expect("valid scene")
}

#[test]
fn each_episode_draws_its_vehicle_from_its_seed_within_the_fractions() {
    let nominal = VehicleParams::builtin();
    let mut env = MonitoringEnv::new(
        randomised("env2", 0.2, 0.3, 0.25),
        Domain::Water,
        nominal.clone(),
    );
    let mut masses = Vec::new();
    for seed in 0..20 {
        env.reset(seed);
        let v = env.simulated_vehicle();
        let m = v.body.mass_kg / nominal.body.mass_kg;
        let d = v.water.quadratic_drag_n_s2_m2[0] / nominal.water.quadratic_drag_n_s2_m2[0];
        let a = v.water.added_mass_kg[0] / nominal.water.added_mass_kg[0];
        assert!((0.8 - 1e-6..=1.2 + 1e-6).contains(&m), "mass x{m}");
        assert!((0.7 - 1e-6..=1.3 + 1e-6).contains(&d), "drag x{d}");
        assert!((0.75 - 1e-6..=1.25 + 1e-6).contains(&a), "added mass x{a}");
        // One drag factor for every coefficient of both media.
        let d_air = v.air.quadratic_drag_n_s2_m2[2] / nominal.air.quadratic_drag_n_s2_m2[2];
        assert!((d_air - d).abs() < 1e-5);
        masses.push(m);
        assert_eq!(
            env.vehicle(),
            &nominal,
            "the nominal vehicle stays as it was"
        );
    }
    masses.sort_by(f32::total_cmp);
    assert!(masses[19] - masses[0] > 0.2, "{masses:?}");

    // The same seed, the same episode, bit for bit.
    let run = |env: &mut MonitoringEnv| {
        let mut obs = env.reset(7).values;
        for k in 0..200 {
            let a = Action {
                v_m_s: 0.3,
                w_rad_s: 0.2 * (k as f32 * 0.05).sin(),
                climb_m_s: 0.0,
            };
            let r = env.step(a).unwrap();
            obs.extend(r.observation.values);
            if r.terminated || r.truncated {
                break;
            }
        }
        (obs, env.simulated_vehicle().clone())
    };
    let first = run(&mut env);
    env.reset(8);
    assert_eq!(run(&mut env), first);
}

/// A vehicle drawn heavier than nominal, in air: the controller's hover feed-forward is the
/// nominal one, so the vehicle sags below the held height until the integral makes up the
/// difference; the nominal vehicle does not sag.
#[test]
fn the_controller_keeps_the_nominal_model() {
    let nominal = VehicleParams::builtin();
    let scene = randomised("env1", 0.5, 0.0, 0.0);
    let hold = scene.hold_z_m(Domain::Air);
    let mut env = MonitoringEnv::new(scene, Domain::Air, nominal.clone());
    let seed = (0..200)
        .find(|&s| {
            env.reset(s);
            env.simulated_vehicle().body.mass_kg > 1.3 * nominal.body.mass_kg
        })
        .expect("a heavy draw");
    let sag = |env: &mut MonitoringEnv| {
        env.reset(seed);
        let mut lowest = f32::INFINITY;
        for _ in 0..300 {
            env.step(Action::IDLE).unwrap();
            lowest = lowest.min(env.world().unwrap().body_state().position.z);
        }
        let end = env.world().unwrap().body_state().position.z;
        (hold - lowest, (end - hold).abs())
    };
    let (heavy_sag, heavy_end) = sag(&mut env);
    let mut plain = MonitoringEnv::new(
        Scene::builtin("env1").unwrap(),
        Domain::Air,
        nominal.clone(),
    );
    let (plain_sag, _) = sag(&mut plain);
    assert!(
        heavy_sag > plain_sag + 0.02,
        "heavy {heavy_sag} vs {plain_sag}"
    );
    assert!(
        heavy_end < 0.05,
        "the integral recovers the height: {heavy_end}"
    );
}

#[test]
fn fractions_out_of_range_are_refused_naming_the_field() {
    let text = "name = \"x\"\nextends = \"env1\"\n[randomise]\ndrag_fraction = 0.95\n";
    let e = Scene::from_toml_str(text, "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("bad.toml") && e.contains("randomise.drag_fraction"),
        "{e}"
    );
}
