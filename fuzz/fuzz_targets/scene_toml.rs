//! Scene files: parse and validate any text; a scene that passes must also build a world.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(scene) = huauv::Scene::from_toml_str(text, "fuzz.toml") {
        let _ = scene.resolved();
        let mut env = huauv::MonitoringEnv::new(scene, huauv::Domain::Water, huauv::physics::VehicleParams::builtin());
        env.reset(0);
        let _ = env.step(huauv::Action { v_m_s: 0.5, w_rad_s: 0.2, climb_m_s: 0.0 });
    }
});
