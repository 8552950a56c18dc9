//! DSAC's learner on burn's wgpu backend (cargo feature `gpu`) against the CPU (`flex`)
//! learner: the same weights, batch and noise give the same update.
//!
//! `cargo test --release --features gpu --test dsac_gpu`. Any wgpu adapter will do, software
//! ones (lavapipe, llvmpipe) included. With none, the test prints why and passes, unless `CI` is
//! `true`. The test command (tests/all.sh, and so CI) builds with the feature; a build without it
//! leaves this file empty.
//!
//! Tolerance: a GPU sums matrix products in another order and may fuse multiply-adds, so the
//! two devices agree to float rounding, not bit for bit. One Adam step moves a weight by about
//! lr, whatever the gradient's size, and a gradient component that is nearly zero can flip its
//! sign under rounding. So a weight may be off by up to 2 lr in a handful of places; the test
//! bounds the typical difference (mean absolute, 1e-3 of lr) and the worst one (2 lr), and the
//! losses to 1e-4 relative.
#![cfg(feature = "gpu")]

mod common;

use common::random_batch;

use huauv::agents::dsac::DsacConfig;
use huauv::learn::dsac::algorithm::{Learner, LearnerDevice};
use huauv::learn::dsac::checkpoint::{self, Progress};
use huauv::learn::dsac::params::flat_parameters;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

fn close(what: &str, a: f32, b: f32, rel: f32) {
    let scale = a.abs().max(b.abs()).max(1e-3);
    assert!(
        (a - b).abs() <= rel * scale,
        "{what}: cpu {a} against wgpu {b} (relative tolerance {rel})"
    );
}

#[test]
fn the_wgpu_learner_makes_the_same_update_as_the_cpu_learner() {
    let device = match LearnerDevice::Wgpu.burn_device() {
        Ok(device) => device,
        Err(e) => {
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "CI=true but the wgpu learner cannot start: {e}"
            );
            eprintln!("skipped: {e}");
            return;
        }
    };
    eprintln!(
        "wgpu adapters here: {:?}",
        huauv::sensors::gpu::available_adapters()
    );
    let config = DsacConfig {
        hidden: 64,
        quantiles: 16,
        batch_size: 64,
        seed: 11,
        ..Default::default()
    };
    let (obs_dim, b) = (12, 64);
    let mut cpu = Learner::new(config.clone(), obs_dim, 2);
    // The same weights on the GPU: through a checkpoint, the way a run would be resumed there.
    let dir = std::env::temp_dir().join(format!("huauv-dsac-gpu-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let progress = Progress {
        updates: 0,
        env_steps: 0,
        episodes: 0,
        rounds: 0,
        worker_episodes: vec![0],
    };
    let ckpt = checkpoint::save(&dir, &cpu, &progress, "gpu parity", None).unwrap();
    let (mut gpu, _, _) = checkpoint::load_on(&ckpt, device).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(flat_parameters(&cpu.critic1), flat_parameters(&gpu.critic1));

    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let lr = config.lr_critic.max(config.lr_actor) as f32;
    for step in 0..3 {
        let batch = random_batch(&mut rng, b, obs_dim);
        let eps: Vec<f32> = (0..b * 2)
            .map(|_| StandardNormal.sample(&mut rng))
            .collect();
        let sc = cpu.update(&batch, &eps, &eps);
        let sg = gpu.update(&batch, &eps, &eps);
        close(
            &format!("critic loss, update {step}"),
            sc.critic_loss,
            sg.critic_loss,
            1e-4,
        );
        close(
            &format!("actor loss, update {step}"),
            sc.actor_loss,
            sg.actor_loss,
            1e-4,
        );
        close(
            &format!("mean Q, update {step}"),
            sc.q_mean,
            sg.q_mean,
            1e-4,
        );
        close(&format!("alpha, update {step}"), sc.alpha, sg.alpha, 1e-5);
    }
    for (what, x, y) in [
        (
            "actor",
            flat_parameters(&cpu.actor),
            flat_parameters(&gpu.actor),
        ),
        (
            "critic 1",
            flat_parameters(&cpu.critic1),
            flat_parameters(&gpu.critic1),
        ),
        (
            "critic 2",
            flat_parameters(&cpu.critic2),
            flat_parameters(&gpu.critic2),
        ),
        (
            "target 1",
            flat_parameters(&cpu.target1),
            flat_parameters(&gpu.target1),
        ),
    ] {
        assert_eq!(x.len(), y.len(), "{what}: parameter count");
        let diffs: Vec<f32> = x.iter().zip(&y).map(|(a, b)| (a - b).abs()).collect();
        let worst = diffs.iter().cloned().fold(0.0f32, f32::max);
        let mean = diffs.iter().sum::<f32>() / diffs.len() as f32;
        eprintln!("{what}: mean |cpu - wgpu| {mean:.3e}, worst {worst:.3e} (lr {lr:.0e})");
        assert!(
            worst <= 2.0 * lr * 3.0,
            "{what}: worst difference {worst} after 3 updates"
        );
        assert!(
            mean <= 1e-3 * lr * 3.0,
            "{what}: mean difference {mean} after 3 updates"
        );
    }
}
