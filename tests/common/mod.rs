//! Helpers shared by the integration tests.
#![allow(dead_code)]

use huauv::Scene;

/// A large, calm, empty tank: room to reach terminal speed without walls, no wind or current.
pub fn open_water_scene() -> Scene {
    Scene::from_toml_str(
        r#"
name = "open"
[tank]
size_x_m = 2000.0
size_y_m = 2000.0
height_m = 10.0
[air]
hold_altitude_m = 3.0
wind = { mean_m_s = [0.0, 0.0], reversion_per_s = 1.0, std_m_s = 0.0 }
[water]
surface_z_m = 8.0
hold_z_m = 3.0
current = { mean_m_s = [0.0, 0.0], reversion_per_s = 1.0, std_m_s = 0.0 }
"#,
        "open-water test scene",
    )
    .expect("test scene is valid")
}

/// The text of a built-in scene with `edit` applied to it, parsed.
pub fn edited_builtin(name: &str, edit: impl Fn(String) -> String) -> huauv::Result<Scene> {
    let text = huauv::scene::BUILTIN_SCENES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| t.to_string())
        .expect("built-in scene exists");
    Scene::from_toml_str(&edit(text), "edited")
}

/// A minibatch of standard-normal observations, rewards and tanh-squashed actions, not done.
pub fn random_batch(
    rng: &mut rand_chacha::ChaCha8Rng,
    b: usize,
    obs: usize,
) -> huauv::learn::dsac::algorithm::Batch {
    use rand_distr::{Distribution, StandardNormal};
    let mut n = |k: usize| -> Vec<f32> { (0..k).map(|_| StandardNormal.sample(rng)).collect() };
    huauv::learn::dsac::algorithm::Batch {
        obs: n(b * obs),
        action: n(b * 2).iter().map(|v| v.tanh()).collect(),
        reward: n(b),
        next_obs: n(b * obs),
        done: vec![0.0; b],
        guard_acted: Vec::new(),
        guard_command: Vec::new(),
    }
}

/// Mean of a training run's per-iteration mean returns over the iterations in which an episode
/// ended (the others read NaN), and their collisions; each item is (mean return, collisions).
pub fn returns_and_collisions(records: impl Iterator<Item = (f64, u64)>) -> (f64, u64) {
    let (mut sum, mut finished, mut collisions) = (0.0, 0usize, 0);
    for (mean_return, hits) in records {
        if mean_return.is_finite() {
            sum += mean_return;
            finished += 1;
        }
        collisions += hits;
    }
    (sum / finished.max(1) as f64, collisions)
}
