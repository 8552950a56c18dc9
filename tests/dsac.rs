//! DSAC: the loss against hand-computed values, the target, the soft update, checkpoints bit for
//! bit (and clear errors for bad ones), and a short learning test on a tiny task.

mod common;

use common::random_batch;
use huauv::agents::dsac::nets::InferenceActor;
use huauv::agents::dsac::policy_file::{self, fnv1a64};
use huauv::agents::dsac::{DsacConfig, NetworkInput, QuantileFractions, SectorScale, TargetOrder};
use huauv::learn::dsac::algorithm::{Batch, Learner};
use huauv::learn::dsac::checkpoint::{self, Progress};
use huauv::learn::dsac::params::{ScalarAdam, flat_parameters, soft_update};
use huauv::learn::dsac::quantile::{
    Fractions, quantile_fractions, quantile_huber, quantile_huber_weighted, target_quantiles,
};
use huauv::learn::dsac::replay::{ReplayBuffer, Transition};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

fn tiny_config() -> DsacConfig {
    DsacConfig {
        hidden: 32,
        quantiles: 8,
        batch_size: 32,
        seed: 5,
        ..Default::default()
    }
}

#[test]
fn quantile_huber_matches_hand_computed_values() {
    // One row, N = 2: tau = (0.25, 0.75); z = (0, 1); y = (0.5, 3).
    let taus = quantile_fractions(2);
    assert_eq!(taus, vec![0.25, 0.75]);
    let (loss, grad) = quantile_huber(&[0.0, 1.0], &[0.5, 3.0], &taus, 1.0);
    // Pairs (i, j): u = y_j - z_i.
    // i=0 (tau .25): u = 0.5 -> .25 * .125 = .03125; u = 3 -> .25 * (3 - .5) = .625
    // i=1 (tau .75): u = -0.5 -> .25 * .125 = .03125; u = 2 -> .75 * (2 - .5) = 1.125
    // Sum 1.8125, divided by B * N = 2.
    assert!((loss - 0.90625).abs() < 1e-6, "{loss}");
    // dL/dz_0 = -(.25 * .5 + .25 * 1) / 2 = -0.1875
    // dL/dz_1 = -(.25 * -.5 + .75 * 1) / 2 = -0.3125
    assert!((grad[0] + 0.1875).abs() < 1e-6, "{grad:?}");
    assert!((grad[1] + 0.3125).abs() < 1e-6, "{grad:?}");
    // kappa scales the linear part: with kappa = 2, u = 3 gives 2 * (3 - 1) = 4.
    let (loss2, _) = quantile_huber(&[0.0], &[3.0], &[0.5], 2.0);
    assert!((loss2 - 0.5 * 4.0).abs() < 1e-6, "{loss2}");
}

#[test]
fn quantile_huber_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let n = 16;
    let b = 8;
    let z: Vec<f32> = (0..b * n)
        .map(|_| StandardNormal.sample(&mut rng))
        .collect();
    let y: Vec<f32> = (0..b * n)
        .map(|_| {
            let v: f32 = StandardNormal.sample(&mut rng);
            2.0 * v
        })
        .collect();
    let taus = quantile_fractions(n);
    let (_, grad) = quantile_huber(&z, &y, &taus, 1.0);
    for k in [0, 5, 37, 127] {
        let h = 1e-2f32;
        let mut zp = z.clone();
        zp[k] += h;
        let mut zm = z.clone();
        zm[k] -= h;
        let fd = (quantile_huber(&zp, &y, &taus, 1.0).0 as f64
            - quantile_huber(&zm, &y, &taus, 1.0).0 as f64)
            / (2.0 * h as f64);
        assert!(
            (fd - grad[k] as f64).abs() < 2e-4,
            "{k}: fd {fd} vs {}",
            grad[k]
        );
    }
}

#[test]
fn sampled_fractions_are_ordered_midpoints_of_bins_that_sum_to_one() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let f = Fractions::sampled(3, 8, &mut rng);
    assert_eq!((f.tau_hat.len(), f.width.len()), (24, 24));
    for (taus, widths) in f.tau_hat.chunks(8).zip(f.width.chunks(8)) {
        let total: f32 = widths.iter().sum();
        assert!((total - 1.0).abs() < 1e-5, "{total}");
        // U(0,1) + 0.1 normalised: no bin is narrower than 0.1 / (1.1 N) of the whole.
        assert!(widths.iter().all(|w| *w > 0.1 / (1.1 * 8.0)), "{widths:?}");
        let mut below = 0.0;
        for (t, w) in taus.iter().zip(widths) {
            assert!((t - (below + 0.5 * w)).abs() < 1e-6, "a midpoint");
            below += w;
        }
        assert!(taus.windows(2).all(|p| p[0] < p[1]) && taus[0] > 0.0 && taus[7] < 1.0);
    }
    assert_ne!(
        f.tau_hat[..8],
        f.tau_hat[8..16],
        "rows draw their own fractions"
    );
    let again = Fractions::sampled(3, 8, &mut ChaCha8Rng::seed_from_u64(21));
    assert_eq!(f, again, "the same seed, the same fractions");
    let fixed = Fractions::fixed(4);
    assert_eq!(fixed.tau_hat, vec![0.125, 0.375, 0.625, 0.875]);
    assert_eq!(fixed.width, vec![0.25; 4]);
}

#[test]
fn the_weighted_quantile_loss_matches_hand_values_and_the_fixed_form() {
    // Unit weights and shared fractions: bit for bit the fixed-fraction loss.
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let z: Vec<f32> = (0..4 * 8)
        .map(|_| StandardNormal.sample(&mut rng))
        .collect();
    let y: Vec<f32> = (0..4 * 8)
        .map(|_| StandardNormal.sample(&mut rng))
        .collect();
    let taus = quantile_fractions(8);
    let (l1, g1) = quantile_huber(&z, &y, &taus, 1.0);
    let ones = vec![1.0f32; 32];
    let (l2, g2) = quantile_huber_weighted(&z, &y, 8, &taus, Some(&ones), 1.0);
    assert_eq!(l1.to_bits(), l2.to_bits());
    assert_eq!(g1, g2);
    // One row, two quantiles, per-row fractions (0.2, 0.7), target weights (0.5, 1.5):
    // z = (0, 1), y = (0.5, 3). Pairs (i, j): u = y_j - z_i.
    //   i=0 (tau 0.2): u = 0.5 -> w 0.2, H 0.125; u = 3 -> w 0.2, H 2.5
    //   i=1 (tau 0.7): u = -0.5 -> w 0.3, H 0.125; u = 2 -> w 0.7, H 1.5
    // L = 1/2 [0.5 (0.2*0.125 + 0.3*0.125) + 1.5 (0.2*2.5 + 0.7*1.5)] = 1.1781
    let (loss, grad) = quantile_huber_weighted(
        &[0.0, 1.0],
        &[0.5, 3.0],
        2,
        &[0.2, 0.7],
        Some(&[0.5, 1.5]),
        1.0,
    );
    assert!((loss - 1.178_125).abs() < 1e-6, "{loss}");
    // dL/dz_0 = -1/2 [0.5*0.2*0.5 + 1.5*0.2*1] = -0.175
    // dL/dz_1 = -1/2 [0.5*0.3*(-0.5) + 1.5*0.7*1] = -0.4875
    assert!(
        (grad[0] + 0.175).abs() < 1e-6 && (grad[1] + 0.4875).abs() < 1e-6,
        "{grad:?}"
    );
}

#[test]
fn target_takes_the_quantile_wise_minimum_and_the_entropy_term() {
    // Two rows, N = 3.
    let reward = [1.0, -1.0];
    let done = [0.0, 1.0];
    let z1 = [0.0, 2.0, 4.0, 10.0, 10.0, 10.0];
    let z2 = [1.0, 1.0, 5.0, 0.0, 0.0, 0.0];
    let log_prob = [-2.0, 7.0];
    let y = target_quantiles(&reward, &done, &z1, &z2, &log_prob, 0.5, 0.9);
    // Row 0: min per quantile (0, 1, 4), minus alpha log pi = +1: (1, 2, 5); r + 0.9 * that.
    let want0 = [1.0 + 0.9 * 1.0, 1.0 + 0.9 * 2.0, 1.0 + 0.9 * 5.0];
    for j in 0..3 {
        assert!((y[j] - want0[j]).abs() < 1e-6, "{y:?}");
    }
    // Row 1 is terminal: just the reward.
    assert_eq!(&y[3..], &[-1.0, -1.0, -1.0]);
}

#[test]
fn soft_update_is_polyak_averaging() {
    let a = Learner::new(tiny_config(), 6, 2);
    let b = Learner::new(
        DsacConfig {
            seed: 99,
            ..tiny_config()
        },
        6,
        2,
    );
    let online = flat_parameters(&a.critic1);
    let before = flat_parameters(&b.target1);
    assert_ne!(online, before);
    let updated = flat_parameters(&soft_update(&a.critic1, b.target1, 0.1));
    for k in 0..online.len() {
        let want = 0.1 * online[k] + 0.9 * before[k];
        assert!(
            (updated[k] - want).abs() <= 1e-6 * (1.0 + want.abs()),
            "{k}"
        );
    }
    // tau = 1 copies, tau = 0 keeps.
    let c = Learner::new(tiny_config(), 6, 2);
    assert_eq!(
        flat_parameters(&soft_update(&a.critic1, c.target1.clone(), 1.0)),
        online
    );
    let kept = flat_parameters(&c.target1);
    assert_eq!(
        flat_parameters(&soft_update(&a.critic1, c.target1, 0.0)),
        kept
    );
}

#[test]
fn the_target_actor_trails_the_actor_by_polyak_averaging() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let config = DsacConfig {
        target_actor: true,
        soft_update: 0.25,
        ..tiny_config()
    };
    let mut learner = Learner::new(config, 6, 2);
    let start = flat_parameters(learner.target_actor.as_ref().unwrap());
    assert_eq!(start, flat_parameters(&learner.actor), "starts as a copy");
    let batch = random_batch(&mut rng, 32, 6);
    let eps: Vec<f32> = (0..64).map(|_| StandardNormal.sample(&mut rng)).collect();
    learner.update(&batch, &eps, &eps);
    let actor = flat_parameters(&learner.actor);
    let target = flat_parameters(learner.target_actor.as_ref().unwrap());
    assert_ne!(actor, start, "the actor moved");
    for k in 0..actor.len() {
        let want = 0.25 * actor[k] + 0.75 * start[k];
        assert!((target[k] - want).abs() <= 1e-6 * (1.0 + want.abs()), "{k}");
    }
}

/// The hand-made Q and dQ/da of a critic match autodiff's, for the mean of its quantiles and
/// for their CVaR at a quarter (the risk-averse actor's objective).
#[test]
fn the_critics_action_gradient_matches_autodiff() {
    use burn::prelude::*;
    use huauv::learn::dsac::quantile::cvar_weights;
    let learner = Learner::new(tiny_config(), 6, 2);
    let device = learner.device.clone();
    let n = tiny_config().quantiles;
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut normal =
        |n: usize| -> Vec<f32> { (0..n).map(|_| StandardNormal.sample(&mut rng)).collect() };
    let (obs, action) = (normal(5 * 6), normal(5 * 2));
    let plain = device.clone().without_autodiff();
    let t = |v: &[f32], cols: usize, d: &Device| {
        Tensor::<2>::from_data(TensorData::new(v.to_vec(), [v.len() / cols, cols]), d)
    };
    for level in [None, Some(0.25f32)] {
        let weights = level.map(|l| cvar_weights(n, l));
        let (q, grad) = learner.critic1.valid().q_and_action_gradient(
            t(&obs, 6, &plain),
            t(&action, 2, &plain),
            weights.as_ref().map(|w| t(w, 1, &plain)).as_ref(),
        );
        let action_leaf = t(&action, 2, &device).require_grad();
        let z = learner
            .critic1
            .forward(t(&obs, 6, &device), action_leaf.clone());
        let q_auto = match &weights {
            None => z.mean_dim(1),
            // The CVaR at a quarter of N quantiles: the mean of the lowest N / 4 heads.
            Some(_) => z.narrow(1, 0, n / 4).mean_dim(1),
        };
        let grads = q_auto.clone().sum().backward();
        let want = action_leaf.grad(&grads).expect("a gradient for the action");
        let to = |x: Tensor<2>| x.into_data().try_to_vec::<f32>().unwrap();
        let (q, q_auto) = (to(q), to(q_auto.without_autodiff()));
        let (grad, want) = (to(grad), to(want));
        for (a, b) in q.iter().zip(&q_auto) {
            assert!((a - b).abs() < 1e-5, "{level:?}: {a} vs {b}");
        }
        for (a, b) in grad.iter().zip(&want) {
            assert!(
                (a - b).abs() < 1e-5 * (1.0 + b.abs()),
                "{level:?}: {a} vs {b}"
            );
        }
    }
}

/// CVaR weights: the share of each quantile's bin inside [0, level], over the level.
#[test]
fn the_cvar_weights_take_the_lower_tail_of_the_bins() {
    use huauv::learn::dsac::quantile::cvar_weights;
    let close = |a: &[f32], b: &[f32]| {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
    };
    assert!(close(&cvar_weights(4, 1.0), &[0.25; 4]));
    assert!(close(
        &cvar_weights(8, 0.25),
        &[0.5, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    ));
    // 0.35 of 10 bins: three whole bins and half of the fourth.
    let w = cvar_weights(10, 0.35);
    let (whole, half) = (0.1 / 0.35, 0.05 / 0.35);
    assert!(close(&w[..5], &[whole, whole, whole, half, 0.0]), "{w:?}");
    assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
}

/// A risk-averse actor learns differently from the risk-neutral one on the same batch, and the
/// risk level is refused out of (0, 1] or with IQN fractions, by name.
#[test]
fn the_risk_level_changes_the_actor_and_is_checked() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let batch = random_batch(&mut rng, 32, 6);
    let eps: Vec<f32> = (0..64).map(|_| StandardNormal.sample(&mut rng)).collect();
    let actor_after = |risk_cvar: f32| {
        let mut learner = Learner::new(
            DsacConfig {
                risk_cvar,
                ..tiny_config()
            },
            6,
            2,
        );
        for _ in 0..3 {
            learner.update(&batch, &eps, &eps);
        }
        flat_parameters(&learner.actor)
    };
    assert_eq!(actor_after(1.0), actor_after(1.0));
    assert_ne!(actor_after(1.0), actor_after(0.25));
    for (config, field) in [
        (
            DsacConfig {
                risk_cvar: 0.0,
                ..DsacConfig::default()
            },
            "risk_cvar",
        ),
        (
            DsacConfig {
                risk_cvar: 1.5,
                ..DsacConfig::default()
            },
            "risk_cvar",
        ),
        (
            DsacConfig {
                risk_cvar: 0.5,
                fractions: huauv::agents::dsac::QuantileFractions::Iqn,
                ..DsacConfig::default()
            },
            "risk_cvar",
        ),
        (
            DsacConfig {
                collision_reward: Some(f32::NAN),
                ..DsacConfig::default()
            },
            "collision_reward",
        ),
    ] {
        let err = config.validate("test").unwrap_err().to_string();
        assert!(err.contains(field), "{field}: {err}");
    }
}

#[test]
fn the_guard_imitation_term_pulls_the_actor_to_the_guards_commands_where_it_acted() {
    // Every row of the batch is one where the guard overrode the network with (-1, 0.6); with
    // the term on, the actor's mean action moves to it, faster than the critics alone move it.
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut batch = random_batch(&mut rng, 32, 6);
    batch.guard_acted = vec![1.0; 32];
    batch.guard_command = [-1.0f32, 0.6].repeat(32);
    let eps: Vec<f32> = (0..64).map(|_| StandardNormal.sample(&mut rng)).collect();
    let distance = |beta: f32, acted: bool| {
        let config = DsacConfig {
            guard_imitation: beta,
            ..tiny_config()
        };
        let mut learner = Learner::new(config, 6, 2);
        let mut batch = batch.clone();
        if !acted {
            batch.guard_acted = vec![0.0; 32];
        }
        let d = distance_after_updates(&mut learner, &batch, &eps, [-1.0, 0.6]);
        (d, flat_parameters(&learner.actor))
    };
    let (off, off_weights) = distance(0.0, true);
    let (on, _) = distance(5.0, true);
    assert!(on < 0.25 * off && on < 0.1, "imitation on {on}, off {off}");
    // Rows where the guard did not act teach nothing: the same update as with the term off.
    let (_, unacted_weights) = distance(5.0, false);
    assert_eq!(unacted_weights, off_weights);
}

/// The mean squared distance of the actor's mean action from `to` over the batch's states,
/// after 60 updates on the batch.
fn distance_after_updates(learner: &mut Learner, batch: &Batch, eps: &[f32], to: [f32; 2]) -> f32 {
    for _ in 0..60 {
        learner.update(batch, eps, eps);
    }
    let actor = InferenceActor::from_actor(&learner.actor);
    let rows = batch.obs.chunks(learner.obs_dim);
    let n = rows.len() as f32;
    rows.map(|row| {
        let a = actor.act_mean(row);
        (a[0] - to[0]).powi(2) + (a[1] - to[1]).powi(2)
    })
    .sum::<f32>()
        / n
}

#[test]
fn seeded_learners_are_identical_and_targets_start_as_copies() {
    let a = Learner::new(tiny_config(), 6, 2);
    let b = Learner::new(tiny_config(), 6, 2);
    assert_eq!(flat_parameters(&a.actor), flat_parameters(&b.actor));
    assert_eq!(flat_parameters(&a.critic1), flat_parameters(&a.target1));
    assert_ne!(flat_parameters(&a.critic1), flat_parameters(&a.critic2));
}

#[test]
fn scalar_adam_takes_a_learning_rate_sized_first_step() {
    let mut adam = ScalarAdam::default();
    // Bias correction makes the first step lr * sign(g).
    assert!((adam.step(3.0, 0.01) - 0.01).abs() < 1e-9);
    assert!((adam.step(-3.0, 0.01)).abs() < 0.01);
}

#[test]
fn checkpoint_round_trip_is_bit_for_bit_and_training_continues_identically() {
    round_trip(false, QuantileFractions::Fixed);
}

#[test]
fn checkpoint_round_trip_with_a_target_actor_and_iqn_critics() {
    round_trip(true, QuantileFractions::Iqn);
}

fn round_trip(target_actor: bool, fractions: QuantileFractions) {
    let dir =
        std::env::temp_dir().join(format!("huauv-ckpt-{}-{target_actor}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let config = DsacConfig {
        target_actor,
        fractions,
        ..tiny_config()
    };
    let mut a = Learner::new(config, 6, 2);
    assert_eq!(a.critic1.is_iqn(), fractions == QuantileFractions::Iqn);
    let batches: Vec<Batch> = (0..6).map(|_| random_batch(&mut rng, 32, 6)).collect();
    let eps: Vec<f32> = (0..64).map(|_| StandardNormal.sample(&mut rng)).collect();
    for b in &batches[..3] {
        a.update(b, &eps, &eps);
    }
    let progress = Progress {
        updates: a.updates,
        env_steps: 1234,
        episodes: 7,
        rounds: 3,
        worker_episodes: vec![4, 3],
    };
    let ckpt = checkpoint::save(&dir, &a, &progress, "test", None).unwrap();
    let (mut b, p, notes) = checkpoint::load(&ckpt).unwrap();
    assert_eq!(p, progress);
    assert_eq!(notes, "test");
    assert_eq!(b.log_alpha.to_bits(), a.log_alpha.to_bits());
    for (x, y) in [
        (flat_parameters(&a.actor), flat_parameters(&b.actor)),
        (flat_parameters(&a.critic1), flat_parameters(&b.critic1)),
        (flat_parameters(&a.critic2), flat_parameters(&b.critic2)),
        (flat_parameters(&a.target1), flat_parameters(&b.target1)),
        (flat_parameters(&a.target2), flat_parameters(&b.target2)),
    ] {
        assert_eq!(x, y);
    }
    assert_eq!(a.target_actor.is_some(), target_actor);
    assert_eq!(
        a.target_actor.as_ref().map(flat_parameters),
        b.target_actor.as_ref().map(flat_parameters)
    );
    // Optimiser states too: the next updates are the same bit for bit.
    for batch in &batches[3..] {
        let sa = a.update(batch, &eps, &eps);
        let sb = b.update(batch, &eps, &eps);
        assert_eq!(sa.critic_loss.to_bits(), sb.critic_loss.to_bits());
        assert_eq!(sa.actor_loss.to_bits(), sb.actor_loss.to_bits());
    }
    assert_eq!(flat_parameters(&a.actor), flat_parameters(&b.actor));
    // The actor alone, for acting, matches the burn actor.
    let actor = policy_file::load_actor(&ckpt).unwrap();
    let direct = InferenceActor::from_actor(&b.actor);
    assert_eq!(actor.layers[0].weight.len(), direct.layers[0].weight.len());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_replay_buffer_is_saved_with_the_checkpoint_and_read_back_exactly() {
    let dir = std::env::temp_dir().join(format!("huauv-replay-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    // A buffer that has wrapped around: capacity 5, 8 pushed.
    let mut buffer = ReplayBuffer::new(5, 3);
    for i in 0..8 {
        let obs: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
        buffer.push(&Transition {
            next_obs: obs.iter().map(|x| x + 0.5).collect(),
            obs,
            action: [i as f32 * 0.1, -0.2],
            reward: i as f32,
            done: i % 3 == 0,
            guard_command: (i % 2 == 0).then_some([-1.0, i as f32 * 0.05]),
        });
    }
    let learner = Learner::new(tiny_config(), 3, 2);
    let ckpt = checkpoint::save(&dir, &learner, &Progress::default(), "", Some(&buffer)).unwrap();
    let back = checkpoint::load_replay(&ckpt)
        .unwrap()
        .expect("a saved buffer");
    assert_eq!(back, buffer);
    assert_eq!((back.len(), back.pushed()), (5, 8));
    // Both sample the same minibatch from the same stream.
    let mut r1 = huauv::rng::stream(3, "test");
    let mut r2 = huauv::rng::stream(3, "test");
    assert_eq!(back.sample(4, &mut r1).obs, buffer.sample(4, &mut r2).obs);
    // Loading the actor does not need the buffer.
    std::fs::remove_file(ckpt.join(checkpoint::REPLAY_FILE)).unwrap();
    assert!(policy_file::load_actor(&ckpt).is_ok());
    let err = checkpoint::load_replay(&ckpt).unwrap_err().to_string();
    assert!(err.contains("replay.bin"), "{err}");
    // A truncated buffer is named.
    let ckpt = checkpoint::save(&dir, &learner, &Progress::default(), "", Some(&buffer)).unwrap();
    let path = ckpt.join(checkpoint::REPLAY_FILE);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 4]).unwrap();
    let err = checkpoint::load_replay(&ckpt).unwrap_err().to_string();
    assert!(
        err.contains("replay.bin") && err.contains("truncated"),
        "{err}"
    );
    // Bytes that are not a buffer are refused by the reader itself.
    assert!(ReplayBuffer::from_bytes(b"HUAUVRB1 too short").is_err());
    let mut forged = bytes.clone();
    forged[8 + 16..8 + 24].copy_from_slice(&9u64.to_le_bytes()); // len > capacity
    assert!(ReplayBuffer::from_bytes(&forged).is_err());
    // A buffer saved before the guard's commands were kept reads with none.
    let mut unguarded = ReplayBuffer::new(4, 3);
    for i in 0..3 {
        unguarded.push(&Transition {
            obs: vec![i as f32; 3],
            action: [0.1, 0.2],
            reward: 1.0,
            next_obs: vec![0.5; 3],
            done: false,
            guard_command: None,
        });
    }
    let mut v1 = unguarded.to_bytes();
    v1.truncate(v1.len() - 4 * 3 * 3);
    v1[..8].copy_from_slice(b"HUAUVRB1");
    assert_eq!(ReplayBuffer::from_bytes(&v1).unwrap(), unguarded);
    // A checkpoint saved without a buffer (an older run) has none.
    let ckpt = checkpoint::save(&dir, &learner, &Progress::default(), "", None).unwrap();
    assert!(checkpoint::load_replay(&ckpt).unwrap().is_none());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn corrupt_truncated_or_mismatched_checkpoints_are_named_errors() {
    let dir = std::env::temp_dir().join(format!("huauv-ckpt-bad-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let a = Learner::new(tiny_config(), 6, 2);
    let ckpt = checkpoint::save(&dir, &a, &Progress::default(), "", None).unwrap();
    // Truncate a network file.
    let critic = ckpt.join("critic1.bpk");
    let bytes = std::fs::read(&critic).unwrap();
    std::fs::write(&critic, &bytes[..bytes.len() / 2]).unwrap();
    let e = checkpoint::load(&ckpt).err().unwrap().to_string();
    assert!(e.contains("critic1.bpk") && e.contains("truncated"), "{e}");
    std::fs::write(&critic, &bytes).unwrap();
    // Flip a byte in the actor.
    let actor = ckpt.join("actor.bpk");
    let mut abytes = std::fs::read(&actor).unwrap();
    let mid = abytes.len() / 2;
    abytes[mid] ^= 0x55;
    std::fs::write(&actor, &abytes).unwrap();
    let e = policy_file::load_actor(&ckpt).err().unwrap().to_string();
    assert!(e.contains("actor.bpk") && e.contains("altered"), "{e}");
    abytes[mid] ^= 0x55;
    std::fs::write(&actor, &abytes).unwrap();
    // Garbage state.
    let state = ckpt.join("state.json");
    let text = std::fs::read_to_string(&state).unwrap();
    std::fs::write(&state, "{ not json").unwrap();
    let e = checkpoint::load(&ckpt).err().unwrap().to_string();
    assert!(e.contains("state.json"), "{e}");
    // A missing folder.
    let e = checkpoint::load(&dir.join("nope"))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("nope"), "{e}");
    // A network of the wrong shape, with matching hashes (a mismatched, not a damaged, file).
    std::fs::write(&state, text).unwrap();
    let other = Learner::new(
        DsacConfig {
            hidden: 16,
            ..tiny_config()
        },
        6,
        2,
    );
    let dir2 = dir.join("other");
    let ckpt2 = checkpoint::save(&dir2, &other, &Progress::default(), "", None).unwrap();
    std::fs::copy(ckpt2.join("actor.bpk"), &actor).unwrap();
    let mut st = read_json(&state);
    let bytes = std::fs::read(&actor).unwrap();
    for f in st["files"].as_array_mut().unwrap() {
        if f["name"] == "actor.bpk" {
            f["bytes"] = bytes.len().into();
            f["fnv1a64"] = format!("{:016x}", fnv1a64(&bytes)).into();
        }
    }
    std::fs::write(&state, serde_json::to_string(&st).unwrap()).unwrap();
    let e = checkpoint::load(&ckpt).err().unwrap().to_string();
    assert!(e.contains("actor.bpk"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

/// A tiny task: a point on a line starts at a random x in [-1, 1] and must reach x = 0.5;
/// the action moves it by 0.1 a per step; the reward is -|x - 0.5|; episodes last 20 steps.
/// DSAC must learn to go to the goal and stay: its greedy return beats a do-nothing policy's
/// by far within 1500 updates.
#[test]
fn dsac_learns_a_tiny_reaching_task() {
    learns_a_tiny_reaching_task(QuantileFractions::Fixed, false);
}

#[test]
fn dsac_with_iqn_fractions_and_a_target_actor_learns_the_tiny_task() {
    learns_a_tiny_reaching_task(QuantileFractions::Iqn, true);
}

fn learns_a_tiny_reaching_task(fractions: QuantileFractions, target_actor: bool) {
    let config = DsacConfig {
        fractions,
        target_actor,
        hidden: 64,
        quantiles: 16,
        batch_size: 64,
        lr_actor: 3e-3,
        lr_critic: 3e-3,
        lr_alpha: 3e-3,
        gamma: 0.9,
        seed: 11,
        ..Default::default()
    };
    let obs_dim = 2; // x, and a constant 1
    let mut learner = Learner::new(config.clone(), obs_dim, 2);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut replay = huauv::learn::dsac::replay::ReplayBuffer::new(100_000, obs_dim);
    let goal = 0.5f32;
    let episode = |actor: Option<&InferenceActor>,
                   rng: &mut ChaCha8Rng,
                   replay: Option<&mut huauv::learn::dsac::replay::ReplayBuffer>|
     -> f32 {
        let mut x: f32 = rng.random_range(-1.0..=1.0);
        let mut ret = 0.0;
        let mut replay = replay;
        for _ in 0..20 {
            let obs = vec![x, 1.0];
            let a: [f32; 2] = match actor {
                None => [rng.random_range(-1.0..=1.0), rng.random_range(-1.0..=1.0)],
                Some(act) if replay.is_some() => {
                    let eps: Vec<f32> = (0..2).map(|_| StandardNormal.sample(rng)).collect();
                    let a = act.act_sample(&obs, &eps);
                    [a[0], a[1]]
                }
                Some(act) => {
                    let a = act.act_mean(&obs);
                    [a[0], a[1]]
                }
            };
            let nx = (x + 0.1 * a[0]).clamp(-1.5, 1.5);
            let r = -(nx - goal).abs();
            ret += r;
            if let Some(rb) = replay.as_deref_mut() {
                rb.push(&huauv::learn::dsac::replay::Transition {
                    obs,
                    action: a,
                    reward: r,
                    next_obs: vec![nx, 1.0],
                    done: false,
                    guard_command: None,
                });
            }
            x = nx;
        }
        ret
    };
    // The do-nothing baseline from the same starts.
    let mut eval_rng = ChaCha8Rng::seed_from_u64(77);
    let idle: f32 = (0..50)
        .map(|_| {
            let x: f32 = eval_rng.random_range(-1.0..=1.0);
            -20.0 * (x - goal).abs()
        })
        .sum::<f32>()
        / 50.0;
    for _ in 0..10 {
        episode(None, &mut rng, Some(&mut replay));
    }
    let mut sampler = ChaCha8Rng::seed_from_u64(9);
    let mut greedy = f32::NEG_INFINITY;
    for round in 0..75 {
        let actor = InferenceActor::from_actor(&learner.actor);
        episode(Some(&actor), &mut rng, Some(&mut replay));
        for _ in 0..20 {
            let batch = replay.sample(config.batch_size, &mut sampler);
            let e1: Vec<f32> = (0..config.batch_size * 2)
                .map(|_| StandardNormal.sample(&mut sampler))
                .collect();
            let e2: Vec<f32> = (0..config.batch_size * 2)
                .map(|_| StandardNormal.sample(&mut sampler))
                .collect();
            let s = learner.update(&batch, &e1, &e2);
            assert!(s.critic_loss.is_finite() && s.actor_loss.is_finite());
        }
        if round % 15 == 14 {
            let actor = InferenceActor::from_actor(&learner.actor);
            let mut eval_rng = ChaCha8Rng::seed_from_u64(77);
            greedy = (0..50)
                .map(|_| episode(Some(&actor), &mut eval_rng, None))
                .sum::<f32>()
                / 50.0;
            if greedy > 0.35 * idle {
                break;
            }
        }
    }
    // idle is about -11; reaching the goal in a few steps and staying costs about -2.
    assert!(
        greedy > 0.35 * idle,
        "greedy return {greedy} vs idle {idle}"
    );
}

/// A JSON file (a checkpoint's `state.json`) as a value to look into or edit.
fn read_json(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn huauv(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_huauv"))
        .args(args)
        .output()
        .expect("the binary runs")
}

/// `huauv train` end to end on a tiny network: metrics, a checkpoint, `--resume` continuing
/// the counts, refusing to overwrite a run, and `eval --policy dsac:RUN`.
#[test]
fn train_resume_and_evaluate_from_the_command_line() {
    let dir = std::env::temp_dir().join(format!("huauv-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = dir.join("run");
    let r = run.to_str().unwrap();
    let small = [
        "--episode-steps",
        "40",
        "--warmup-steps",
        "60",
        "--workers",
        "2",
        "--hidden",
        "16",
        "--quantiles",
        "4",
        "--batch-size",
        "16",
        "--checkpoint-every",
        "50",
    ];
    let mut args = vec!["train", "--episodes", "4", "--out", r];
    args.extend(small);
    let out = huauv(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let episodes = std::fs::read_to_string(run.join("episodes.csv")).unwrap();
    let first = episodes.lines().count() - 1;
    assert!(first >= 4, "{episodes}");
    assert!(run.join("checkpoint/state.json").is_file());
    // The checkpoint holds every transition so far (the buffer has not wrapped).
    let (_, progress, _) = checkpoint::load(&run.join("checkpoint")).unwrap();
    let saved = checkpoint::load_replay(&run.join("checkpoint"))
        .unwrap()
        .expect("the run's buffer");
    assert_eq!(saved.len() as u64, progress.env_steps);
    // The same --out again is refused.
    let again = huauv(&args);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--resume"));
    // A run stopped after its last checkpoint logged episodes that the resumed run does again:
    // they go, so that no episode is in the log twice.
    let mut log = episodes.clone();
    log.push_str(&format!("{first},0,777,40,0,0,0,0,0\n"));
    std::fs::write(run.join("episodes.csv"), log).unwrap();
    // Resume to 8 episodes, now in both scenes side by side: the log goes on from where it was.
    // The schedule may change on resume: here, longer episodes.
    let out = huauv(&[
        "train",
        "--episodes",
        "8",
        "--resume",
        r,
        "--scene",
        "env2,env1",
        "--episode-steps",
        "45",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let episodes = std::fs::read_to_string(run.join("episodes.csv")).unwrap();
    let rows: Vec<&str> = episodes.lines().skip(1).collect();
    assert!(rows.len() >= 8 && rows.len() > first, "{episodes}");
    assert!(
        !episodes.contains(",777,"),
        "the stale row is gone: {episodes}"
    );
    let numbers: Vec<u64> = rows
        .iter()
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert!(
        numbers.windows(2).all(|w| w[1] == w[0] + 1),
        "episode numbers continue: {numbers:?}"
    );
    // A setting given with --resume would be ignored: it is refused, by name.
    let out = huauv(&[
        "train",
        "--episodes",
        "9",
        "--resume",
        r,
        "--batch-size",
        "8",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("--batch-size"),
        "{stderr}"
    );
    // So is the controller a residual actor corrects: the actor's meaning would change.
    let out = huauv(&[
        "train",
        "--episodes",
        "9",
        "--resume",
        r,
        "--residual",
        "pursuit",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("--residual"),
        "{stderr}"
    );
    // Evaluate the run's actor through the harness.
    let policy = format!("dsac:{r}");
    let results = dir.join("results");
    let out = huauv(&[
        "eval",
        "--policy",
        &policy,
        "--scenes",
        "env1",
        "--domains",
        "air,water",
        "--trials",
        "2",
        "--horizon",
        "50",
        "--out",
        results.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(results.join("table.md").is_file());
    // A damaged checkpoint is a clear error, not a panic.
    std::fs::write(run.join("checkpoint/actor.bpk"), b"junk").unwrap();
    let out = huauv(&["train", "--episodes", "9", "--resume", r]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("actor.bpk"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_policy_for_another_observation_size_is_refused_with_a_clear_error() {
    let scene = huauv::Scene::from_toml_str(
        &huauv::scene::BUILTIN_SCENES
            .iter()
            .find(|(n, _)| *n == "env1")
            .unwrap()
            .1
            .replace("count = 3", "count = 4"),
        "four targets",
    )
    .unwrap();
    assert_eq!(scene.targets.count, 4, "the edit took");
    let mut policy = huauv::agents::policy_by_name("dsac", &scene.task).unwrap();
    let mut env = huauv::MonitoringEnv::new(
        scene,
        huauv::Domain::Air,
        huauv::physics::VehicleParams::builtin(),
    );
    let e = huauv::eval::run_episode(&mut env, policy.as_mut(), 0, Some(10))
        .err()
        .expect("refused")
        .to_string();
    // Four targets with their velocities: 6 + 4 x 7 + 24 = 58 inputs, not the 51 it takes.
    assert!(
        e.contains("takes 51 inputs") && e.contains("gives 58"),
        "{e}"
    );
}

#[test]
fn sampled_dsac_actions_are_seeded_per_episode() {
    let dir = std::env::temp_dir().join(format!("huauv-sampled-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let trials = |policy: &str, name: &str| -> String {
        let out_dir = dir.join(name);
        let out = huauv(&[
            "eval",
            "--policy",
            policy,
            "--scenes",
            "env1",
            "--domains",
            "air",
            "--trials",
            "2",
            "--horizon",
            "60",
            "--out",
            out_dir.to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::fs::read_to_string(out_dir.join("trials.csv")).unwrap()
    };
    let a = trials("distilled-sampled", "a");
    let b = trials("distilled-sampled", "b");
    let deterministic = trials("distilled", "c");
    assert_eq!(a, b, "the same seeds, the same sampled episodes");
    let numbers = |t: &str| -> Vec<String> {
        t.lines()
            .skip(1)
            .map(|l| l.split(',').skip(3).collect::<Vec<_>>().join(","))
            .collect()
    };
    assert_ne!(
        numbers(&a),
        numbers(&deterministic),
        "sampled actions are not the mean actions"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn pursued_first_puts_the_pursued_target_first_and_the_rest_by_falling_sigma() {
    use huauv::scene::{Domain, Scene};
    use huauv::task::{MonitoringEnv, Observation};
    let mut env = MonitoringEnv::new(
        Scene::builtin("env1").unwrap(),
        Domain::Air,
        huauv::physics::VehicleParams::builtin(),
    );
    let observation = env.reset(4);
    let (v, t) = (Observation::VEHICLE_LEN, Observation::TARGET_LEN);
    let n = observation.n_targets();
    assert_eq!(n, 3);
    // A hand-made observation: target 1 pursued, sigmas 0.3, 0.2, 0.5.
    let mut values = observation.values.clone();
    for (i, (sigma, pursued)) in [(0.3, 0.0), (0.2, 1.0), (0.5, 0.0)].iter().enumerate() {
        let block = &mut values[v + i * t..v + (i + 1) * t];
        block.copy_from_slice(&[0.1 * (i + 1) as f32, 1.0, 0.0, *sigma, *pursued, 0.1, -0.2]);
    }
    let original = values.clone();
    TargetOrder::Given.apply(&mut values, n);
    assert_eq!(values, original);
    TargetOrder::PursuedFirst.apply(&mut values, n);
    let ranges: Vec<f32> = (0..n).map(|i| values[v + i * t]).collect();
    assert_eq!(
        ranges,
        vec![0.2, 0.3, 0.1],
        "pursued (1), then sigma 0.5 (2), then 0.3 (0)"
    );
    assert_eq!(values[..v], original[..v], "the vehicle's values stay");
    assert_eq!(
        values[v + n * t..],
        original[v + n * t..],
        "the sectors stay"
    );
    // Applying it again changes nothing (it is a canonical order).
    let once = values.clone();
    TargetOrder::PursuedFirst.apply(&mut values, n);
    assert_eq!(values, once);
    // Equal sigmas keep the environment's order.
    let mut tied = original.clone();
    for i in 0..n {
        tied[v + i * t + 3] = 0.25;
        tied[v + i * t + 4] = 0.0;
    }
    let before = tied.clone();
    TargetOrder::PursuedFirst.apply(&mut tied, n);
    assert_eq!(tied, before);
    // An environment observation: the pursued flag is on the first block afterwards.
    let input = NetworkInput {
        target_order: TargetOrder::PursuedFirst,
        sector_scale: SectorScale::Linear,
        target_velocity: true,
        vertical: false,
        teammates: 0,
    }
    .input(&observation);
    assert_eq!(input.len(), observation.values.len());
    assert_eq!(input[v + 4], 1.0);
    assert!((1..n).all(|i| input[v + i * t + 4] == 0.0), "{input:?}");
    assert!(input[v + t + 3] >= input[v + 2 * t + 3], "{input:?}");
    // The sectors on a square-root scale: only they change, and only in value.
    let sqrt = NetworkInput {
        target_order: TargetOrder::PursuedFirst,
        sector_scale: SectorScale::Sqrt,
        target_velocity: true,
        vertical: false,
        teammates: 0,
    };
    let mapped = sqrt.input(&observation);
    let start = v + n * t;
    assert_eq!(mapped[..start], input[..start]);
    for (m, o) in mapped[start..].iter().zip(&observation.values[start..]) {
        assert_eq!(m.to_bits(), o.sqrt().to_bits());
        assert!((0.0..=1.0).contains(m));
    }
    let mut near = observation.values.clone();
    near[start] = 0.03; // 0.3 m of the 10 m common maximum
    sqrt.apply(&mut near, n);
    assert!((near[start] - 0.1732).abs() < 1e-3, "{}", near[start]);
    assert_eq!("sqrt".parse::<SectorScale>().unwrap(), SectorScale::Sqrt);
    assert!("log".parse::<SectorScale>().is_err());
    // New runs order the targets (policies trained before the option did not).
    assert_eq!(
        DsacConfig::default().target_order,
        TargetOrder::PursuedFirst
    );
    assert_eq!("given".parse::<TargetOrder>().unwrap(), TargetOrder::Given);
    assert!("sorted".parse::<TargetOrder>().is_err());
}

#[test]
fn without_target_velocity_the_input_is_the_positions_only_layout() {
    use huauv::scene::{Domain, Scene};
    use huauv::task::{MonitoringEnv, Observation};
    let mut env = MonitoringEnv::new(
        Scene::builtin("env2").unwrap(),
        Domain::Air,
        huauv::physics::VehicleParams::builtin(),
    );
    let observation = env.reset(8);
    let (v, t, n) = (Observation::VEHICLE_LEN, Observation::TARGET_LEN, 3);
    for order in [TargetOrder::Given, TargetOrder::PursuedFirst] {
        for sector_scale in [SectorScale::Linear, SectorScale::Sqrt] {
            let with = NetworkInput {
                target_order: order,
                sector_scale,
                target_velocity: true,
                vertical: false,
                teammates: 0,
            };
            let without = NetworkInput {
                target_velocity: false,
                vertical: false,
                teammates: 0,
                ..with
            };
            let full = with.input(&observation);
            let short = without.input(&observation);
            assert_eq!(full.len(), observation.values.len());
            assert_eq!(short.len(), full.len() - 2 * n);
            assert_eq!(short.len(), without.input_len(observation.values.len(), n));
            // The same vehicle values, each target's first five values in the same order,
            // then the same sectors: only the velocities are gone.
            let mut expected = full[..v].to_vec();
            for i in 0..n {
                expected.extend_from_slice(&full[v + i * t..v + i * t + 5]);
            }
            expected.extend_from_slice(&full[v + n * t..]);
            assert_eq!(short, expected, "{order:?} {sector_scale:?}");
        }
    }
    // By default the networks see the paper's positions-only input; the shipped policy, a
    // distilled student, sees the targets' velocities too.
    assert!(!DsacConfig::default().target_velocity);
    let mut shipped = huauv::agents::dsac::DsacPolicy::shipped(&env.scene().task).unwrap();
    use huauv::agents::Policy;
    shipped.prepare(env.scene(), env.vehicle()).unwrap();
    assert_eq!(
        shipped.actor().obs_dim(),
        env.observation_len(),
        "the shipped actor takes the whole observation"
    );
}

#[test]
fn a_loaded_policy_acts_on_the_input_its_networks_were_trained_on() {
    use huauv::agents::Policy;
    use huauv::scene::{Domain, Scene};
    use huauv::task::{Action, MonitoringEnv};
    let dir = std::env::temp_dir().join(format!("huauv-input-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let scene = Scene::builtin("env2").unwrap();
    let mut env = MonitoringEnv::new(
        scene.clone(),
        Domain::Air,
        huauv::physics::VehicleParams::builtin(),
    );
    let observation = env.reset(9);
    let config = DsacConfig {
        sector_scale: SectorScale::Sqrt,
        ..tiny_config()
    };
    let inputs = NetworkInput::of(&config).input_len(env.observation_len(), 3);
    let learner = Learner::new(config.clone(), inputs, 2);
    let ckpt = checkpoint::save(&dir, &learner, &Progress::default(), "", None).unwrap();
    let mut policy = huauv::agents::dsac::DsacPolicy::load(&dir, &scene.task).unwrap();
    assert!(ckpt.is_dir());
    let actor = InferenceActor::from_actor(&learner.actor);
    let unit = actor.act_mean(&NetworkInput::of(&config).input(&observation));
    let expected = Action::from_unit(
        [unit[0], unit[1]],
        scene.task.v_max_m_s,
        scene.task.w_max_rad_s,
    );
    let acted = policy.act(&observation);
    assert_eq!(acted.v_m_s.to_bits(), expected.v_m_s.to_bits());
    assert_eq!(acted.w_rad_s.to_bits(), expected.w_rad_s.to_bits());
    // The sectors as observed would give another action: the mapping is not a no-op here.
    let linear = NetworkInput {
        sector_scale: SectorScale::Linear,
        ..NetworkInput::of(&config)
    };
    assert_ne!(actor.act_mean(&linear.input(&observation)), unit);
    std::fs::remove_dir_all(&dir).ok();
}

/// `huauv train` arguments for a tiny run in Env 2 that acts at random throughout (its
/// warm-up is longer than the run), into `out`.
fn random_actions_in_env2<'a>(
    out: &'a str,
    episodes: &'a str,
    episode_steps: &'a str,
    seed: &'a str,
) -> Vec<&'a str> {
    vec![
        "train",
        "--scene",
        "env2",
        "--episodes",
        episodes,
        "--out",
        out,
        "--episode-steps",
        episode_steps,
        "--warmup-steps",
        "100000",
        "--workers",
        "2",
        "--hidden",
        "16",
        "--quantiles",
        "4",
        "--batch-size",
        "16",
        "--seed",
        seed,
    ]
}

#[test]
fn a_policy_with_a_range_memory_acts_on_the_returns_it_remembers_and_forgets_them_each_episode() {
    use huauv::agents::Policy;
    use huauv::agents::pursuit::PursuitPolicy;
    use huauv::agents::range_memory::RangeMemory;
    use huauv::scene::{Domain, Scene};
    use huauv::task::{Action, MonitoringEnv};
    let dir = std::env::temp_dir().join(format!("huauv-memory-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let scene = Scene::builtin("env2").unwrap();
    let vehicle = huauv::physics::VehicleParams::builtin();
    let mut env = MonitoringEnv::new(scene.clone(), Domain::Water, vehicle.clone());
    let config = DsacConfig {
        range_memory_s: 20.0,
        ..tiny_config()
    };
    let input = NetworkInput::of(&config);
    let learner = Learner::new(config.clone(), input.input_len(env.observation_len(), 3), 2);
    checkpoint::save(&dir, &learner, &Progress::default(), "", None).unwrap();
    let mut policy = huauv::agents::dsac::DsacPolicy::load(&dir, &scene.task).unwrap();
    policy.prepare(&scene, &vehicle).unwrap();
    let actor = InferenceActor::from_actor(&learner.actor);
    // What the policy must do: the actor on the sectors filled from a memory of this episode.
    let expected = |memory: &mut RangeMemory, observation: &huauv::task::Observation| {
        let mut values = observation.values.clone();
        memory.fill(&mut values, observation.n_targets());
        input.apply(&mut values, observation.n_targets());
        let unit = actor.act_mean(&values);
        Action::from_unit(
            [unit[0], unit[1]],
            scene.task.v_max_m_s,
            scene.task.w_max_rad_s,
        )
    };
    let same = |a: Action, b: Action| {
        a.v_m_s.to_bits() == b.v_m_s.to_bits() && a.w_rad_s.to_bits() == b.w_rad_s.to_bits()
    };
    let mut memory = RangeMemory::new(20.0, 5.0, &scene);
    let mut pursuit = PursuitPolicy::for_task(&scene.task);
    let mut observation = env.reset(4);
    policy.reset(4);
    let mut remembered = 0;
    for step in 0..800 {
        let want = expected(&mut memory, &observation);
        assert!(same(policy.act(&observation), want), "step {step}");
        let unit = actor.act_mean(&input.input(&observation));
        let forgetful = Action::from_unit(
            [unit[0], unit[1]],
            scene.task.v_max_m_s,
            scene.task.w_max_rad_s,
        );
        remembered += usize::from(!same(forgetful, want));
        let result = env.step(pursuit.act(&observation)).unwrap();
        if result.terminated || result.truncated || result.info.error.is_some() {
            break;
        }
        observation = result.observation;
    }
    assert!(
        remembered > 10,
        "the memory changed the action on {remembered} steps"
    );
    // A new episode starts from an empty memory.
    let observation = env.reset(5);
    policy.reset(5);
    let mut fresh = RangeMemory::new(20.0, 5.0, &scene);
    assert!(same(
        policy.act(&observation),
        expected(&mut fresh, &observation)
    ));
    // The settings parse, and are refused where they make no sense, naming the field.
    let blind = DsacConfig::from_toml_str("range_memory_fill = \"blind\"", "run.toml").unwrap();
    assert_eq!(
        blind.range_memory_fill,
        huauv::agents::range_memory::RangeMemoryFill::Blind
    );
    for bad in [
        "range_memory_s = -1.0",
        "range_memory_reach_m = 0.0",
        "range_memory_fill = \"always\"",
    ] {
        let err = DsacConfig::from_toml_str(bad, "run.toml")
            .unwrap_err()
            .to_string();
        let field = bad.split(' ').next().unwrap();
        assert!(
            err.contains("run.toml") && err.contains(field),
            "{bad}: {err}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn training_with_a_range_memory_stores_what_the_sonar_no_longer_sees() {
    let dir = std::env::temp_dir().join(format!("huauv-memory-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = |name: &str, memory: Option<&str>| {
        let out_dir = dir.join(name);
        let o = out_dir.to_str().unwrap().to_string();
        let mut args = random_actions_in_env2(&o, "2", "600", "3");
        args.extend(["--domain", "water"]);
        if let Some(s) = memory {
            args.extend(["--range-memory", s]);
        }
        let out = huauv(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let ckpt = out_dir.join("checkpoint");
        let (learner, _, _) = checkpoint::load(&ckpt).unwrap();
        let replay = checkpoint::load_replay(&ckpt).unwrap().expect("buffer");
        let mut rng = huauv::rng::stream(1, "test");
        let batch = replay.sample(replay.len().min(2000), &mut rng);
        let width = batch.obs.len() / batch.len();
        // Under water the sonar fills the sectors 45 deg either side of the bow (9 to 14 of
        // 24, the last values of each row); any other sector below 1.0 is remembered.
        let remembered = batch
            .obs
            .chunks(width)
            .filter(|row| {
                let sectors = &row[width - 24..];
                (0..24).any(|k| !(9..15).contains(&k) && sectors[k] < 1.0)
            })
            .count();
        (learner.config, remembered, out_dir)
    };
    let (config, remembered, _) = run("none", None);
    assert_eq!(config.range_memory_s, 0.0);
    assert_eq!(
        remembered, 0,
        "without a memory only the sonar's sectors return"
    );
    let (config, remembered, with_memory) = run("memory", Some("20"));
    assert_eq!(
        config.range_memory_s, 20.0,
        "the setting is kept with the run"
    );
    assert!(
        remembered > 0,
        "the workers fill the sectors the sonar cannot see"
    );
    // It is what the networks learn on: refused on resume.
    let m = with_memory.to_str().unwrap();
    let out = huauv(&[
        "train",
        "--resume",
        m,
        "--episodes",
        "3",
        "--range-memory",
        "5",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--range-memory"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn guarded_training_keeps_random_exploration_off_the_risers_and_stores_the_guards_commands() {
    let dir = std::env::temp_dir().join(format!("huauv-guarded-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // Random actions throughout (warm-up longer than the run), in Env 2: bare, they hit a
    // wall or a riser within a few hundred steps.
    let run = |name: &str, guarded: bool| {
        let out_dir = dir.join(name);
        let o = out_dir.to_str().unwrap().to_string();
        let mut args = random_actions_in_env2(&o, "4", "1500", "5");
        args.push(if guarded { "--guarded" } else { "--unguarded" });
        let out = huauv(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let episodes = std::fs::read_to_string(out_dir.join("episodes.csv")).unwrap();
        let collisions = episodes
            .lines()
            .skip(1)
            .filter(|l| l.split(',').nth(6) == Some("1"))
            .count();
        (out_dir, collisions)
    };
    let (_, bare) = run("bare", false);
    assert!(bare >= 2, "random exploration without the guard collides");
    let (guarded_dir, guarded) = run("guarded", true);
    assert_eq!(guarded, 0, "no collision through the guard");
    let ckpt = guarded_dir.join("checkpoint");
    let (learner, _, _) = checkpoint::load(&ckpt).unwrap();
    assert!(learner.config.guarded, "the setting is kept with the run");
    // The buffer holds the guard's commands: a stop is exactly v = 0, unit -1, which uniform
    // random actions never give.
    let replay = checkpoint::load_replay(&ckpt).unwrap().expect("buffer");
    let mut rng = huauv::rng::stream(1, "test");
    let batch = replay.sample(replay.len().min(4000), &mut rng);
    let stops = batch.action.chunks(2).filter(|a| a[0] == -1.0).count();
    assert!(stops > 0, "some stored commands are the guard's stops");
    // Where the guard acted, the buffer flags it and keeps its command (here also the action:
    // the default stores what was executed).
    let acted: Vec<usize> = (0..batch.len())
        .filter(|&r| batch.guard_acted[r] == 1.0)
        .collect();
    assert!(
        !acted.is_empty() && acted.len() < batch.len(),
        "{} of {}",
        acted.len(),
        batch.len()
    );
    for r in acted {
        assert_eq!(
            batch.guard_command[2 * r..2 * r + 2],
            batch.action[2 * r..2 * r + 2]
        );
    }
    // And it is a setting of the run, not of its schedule: refused on resume.
    let g = guarded_dir.to_str().unwrap();
    let out = huauv(&["train", "--resume", g, "--episodes", "5", "--guarded"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--guarded"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_defaults_are_the_papers_hyper_parameters_with_the_recipe_that_beat_bug2() {
    let d = DsacConfig::default();
    assert_eq!(
        (
            d.lr_actor,
            d.lr_critic,
            d.batch_size,
            d.quantiles,
            d.workers,
            d.hidden
        ),
        (1e-3, 1e-3, 256, 64, 5, 128)
    );
    assert!(d.guarded);
    assert_eq!(d.updates_per_step, 0.5);
    assert_eq!(d.episode_steps, Some(2000));
    assert_eq!(d.approach_reward_per_m, Some(2.0));
}

#[test]
fn the_shipped_recipe_file_gives_the_shipped_policys_settings() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let recipe =
        DsacConfig::from_file(&root.join("assets/distill/shipped.toml")).expect("the recipe reads");
    let policy = root.join("assets/policies/dsac_air");
    let (_, shipped) = policy_file::load_policy(&policy).expect("the shipped policy loads");
    let state = read_json(&policy.join("state.json"));
    let notes = state["notes"].as_str().unwrap();
    for flag in [
        "--teacher guarded:oracle-pursued",
        "--student-guard-share 1.0",
        "--narrow-view-share 0.5",
        "--imitation-loss absolute",
        "--seed 1",
    ] {
        assert!(notes.contains(flag), "{flag} missing from {notes}");
    }
    assert_eq!(recipe, shipped);
    // The policy shipped before it keeps its recipe.
    let previous = DsacConfig::from_file(&root.join("assets/train/previous_dsac_air.toml"))
        .expect("the previous recipe reads");
    assert_eq!((previous.seed, previous.hidden), (3, 256));
}

#[test]
fn an_older_checkpoint_reads_with_the_settings_it_was_trained_with() {
    let dir = std::env::temp_dir().join(format!("huauv-legacy-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let learner = Learner::new(tiny_config(), 6, 2);
    let ckpt = checkpoint::save(&dir, &learner, &Progress::default(), "", None).unwrap();
    let state = ckpt.join("state.json");
    let mut st = read_json(&state);
    assert_eq!(st["config"]["guarded"], true, "written in full");
    // Written before these settings existed: unguarded, the scene's shaping.
    let config = st["config"].as_object_mut().unwrap();
    config.remove("guarded");
    config.remove("approach_reward_per_m");
    std::fs::write(&state, serde_json::to_string(&st).unwrap()).unwrap();
    let (old, _, _) = checkpoint::load(&ckpt).unwrap();
    assert!(!old.config.guarded);
    assert_eq!(old.config.approach_reward_per_m, None);
    assert_eq!(
        DsacConfig {
            guarded: true,
            approach_reward_per_m: Some(2.0),
            ..old.config.clone()
        },
        learner.config
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// log(1 - tanh(x)^2) in f64, in a form that is exact for any |x|.
fn log_tanh_derivative_f64(x: f64) -> f64 {
    2.0 * (std::f64::consts::LN_2 - x.abs() - (-2.0 * x.abs()).exp().ln_1p())
}

#[test]
fn the_squashed_log_probability_stays_exact_where_tanh_saturates() {
    use burn::prelude::*;
    use huauv::agents::dsac::nets::{Actor, log_tanh_derivative};
    let device = Device::flex();
    let xs: Vec<f32> = vec![
        -30.0, -12.0, -9.0, -3.0, -0.5, 0.0, 0.7, 4.0, 9.5, 15.0, 40.0,
    ];
    let t = Tensor::<2>::from_data(TensorData::new(xs.clone(), [1, xs.len()]), &device);
    let got = log_tanh_derivative(t)
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    for (x, g) in xs.iter().zip(&got) {
        let want = log_tanh_derivative_f64(*x as f64);
        assert!(
            (*g as f64 - want).abs() <= 1e-5 * (1.0 + want.abs()),
            "log(1 - tanh^2({x})) = {g}, want {want}"
        );
    }
    // Through the actor: observations scaled up push the pre-squash values far past the
    // saturation of f32 tanh; the log-probability must still be the exact Gaussian one minus
    // the exact log-Jacobian (the old `log(1 - tanh^2 + 1e-6)` floored it at log(1e-6)).
    let actor =
        huauv::learn::dsac::params::seeded_parameters(Actor::new(6, 16, 2, &device), 3, "t");
    let obs: Vec<f32> = (0..4 * 6)
        .map(|i| ((i * 7 % 11) as f32 - 5.0) * 40.0)
        .collect();
    let eps: Vec<f32> = (0..4 * 2).map(|i| (i as f32 - 3.5) * 0.3).collect();
    let obs_t = Tensor::<2>::from_data(TensorData::new(obs.clone(), [4, 6]), &device);
    let eps_t = Tensor::<2>::from_data(TensorData::new(eps.clone(), [4, 2]), &device);
    let (mean, log_std) = actor.forward(obs_t.clone());
    let (_, log_prob) = actor.sample(obs_t, eps_t);
    let mean = mean.into_data().try_to_vec::<f32>().unwrap();
    let log_std = log_std.into_data().try_to_vec::<f32>().unwrap();
    let log_prob = log_prob.into_data().try_to_vec::<f32>().unwrap();
    let mut saturated = 0;
    for row in 0..4 {
        let mut want = 0.0f64;
        for k in 0..2 {
            let i = row * 2 + k;
            let (m, s, e) = (mean[i] as f64, log_std[i] as f64, eps[i] as f64);
            let pre = m + s.exp() * e;
            saturated += (pre.abs() > 9.0) as usize;
            want += -0.5 * e * e
                - s
                - 0.5 * (2.0 * std::f64::consts::PI).ln()
                - log_tanh_derivative_f64(pre);
        }
        assert!(
            (log_prob[row] as f64 - want).abs() <= 1e-4 * (1.0 + want.abs()),
            "row {row}: log pi = {}, want {want}",
            log_prob[row]
        );
    }
    assert!(saturated >= 2, "the test must reach tanh's saturation");
}

#[test]
fn learners_built_at_once_in_many_threads_get_their_seeds_networks() {
    use burn::nn::LinearConfig;
    use burn::prelude::*;
    // Other threads keep drawing from burn's process-wide generator meanwhile (as other tests
    // and burn's own initialisers do): a learner's networks must depend on its seed alone.
    let reference = Learner::new(tiny_config(), 6, 2);
    let want = (
        flat_parameters(&reference.actor),
        flat_parameters(&reference.critic1),
        flat_parameters(&reference.critic2),
    );
    let stop = std::sync::atomic::AtomicBool::new(false);
    let built: Vec<_> = std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| {
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    let noise = LinearConfig::new(8, 8).init(&Device::flex());
                    let _ = flat_parameters(&noise);
                }
            });
        }
        let builders: Vec<_> = (0..4)
            .map(|_| {
                s.spawn(|| {
                    (0..5)
                        .map(|_| {
                            let l = Learner::new(tiny_config(), 6, 2);
                            (
                                flat_parameters(&l.actor),
                                flat_parameters(&l.critic1),
                                flat_parameters(&l.critic2),
                            )
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        let built = builders
            .into_iter()
            .flat_map(|b| b.join().unwrap())
            .collect();
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        built
    });
    let differing = built.iter().filter(|got| **got != want).count();
    assert_eq!(
        differing,
        0,
        "{differing} of {} learners' networks changed with what other threads drew",
        built.len()
    );
}

#[test]
fn episode_end_and_guard_settings_parse_and_bad_combinations_are_refused() {
    use huauv::agents::dsac::{EpisodeEnd, GuardAction};
    let c = DsacConfig::from_toml_str(
        "episode_end = \"visit-continue\"\nguard_action = \"proposed\"\nguard_penalty = -0.5\n",
        "run.toml",
    )
    .unwrap();
    assert_eq!(c.episode_end, EpisodeEnd::VisitContinue);
    assert_eq!(
        (c.guard_action, c.guard_penalty),
        (GuardAction::Proposed, -0.5)
    );
    for bad in ["guard_penalty = -1.0", "guard_imitation = 1.0"] {
        let err = DsacConfig::from_toml_str(&format!("guarded = false\n{bad}\n"), "run.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("run.toml") && err.contains("guarded training only"),
            "{bad}: {err}"
        );
    }
    let err = DsacConfig::from_toml_str("guard_imitation = -1.0\n", "run.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("guard_imitation"), "{err}");
    let err = DsacConfig::from_toml_str("episode_end = \"sometimes\"\n", "run.toml")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("run.toml") && err.contains("episode_end"),
        "{err}"
    );
    assert!("first-visit".parse::<EpisodeEnd>().is_ok());
    assert!("sometimes".parse::<EpisodeEnd>().is_err());
}

#[test]
fn an_actor_held_for_its_first_updates_keeps_its_weights_and_temperature_while_the_critics_learn() {
    let mut rng = ChaCha8Rng::seed_from_u64(33);
    let batch = random_batch(&mut rng, 32, 6);
    let eps: Vec<f32> = (0..64).map(|_| StandardNormal.sample(&mut rng)).collect();
    let config = DsacConfig {
        actor_frozen_updates: 3,
        ..tiny_config()
    };
    let mut learner = Learner::new(config, 6, 2);
    let (actor0, alpha0) = (flat_parameters(&learner.actor), learner.alpha());
    let critic0 = flat_parameters(&learner.critic1);
    for _ in 0..3 {
        let stats = learner.update(&batch, &eps, &eps);
        assert!(
            stats.entropy.is_finite() && stats.actor_loss.is_finite(),
            "{stats:?}"
        );
    }
    assert_eq!(flat_parameters(&learner.actor), actor0);
    assert_eq!(learner.alpha(), alpha0);
    assert_ne!(flat_parameters(&learner.critic1), critic0);
    // The fourth update moves them.
    learner.update(&batch, &eps, &eps);
    assert_ne!(flat_parameters(&learner.actor), actor0);
    assert_ne!(learner.alpha(), alpha0);
}

#[test]
fn an_actors_spread_can_be_set_without_touching_its_means() {
    let learner = Learner::new(tiny_config(), 6, 2);
    let actor = InferenceActor::from_actor(&learner.actor);
    let spread = actor.clone().with_log_std(-3.0);
    let mut rng = ChaCha8Rng::seed_from_u64(34);
    for _ in 0..20 {
        let obs: Vec<f32> = (0..6).map(|_| rng.random_range(-2.0..2.0)).collect();
        let (before, log_std_before) = actor.forward(&obs);
        let (after, log_std) = spread.forward(&obs);
        assert_eq!(before[..2], after[..2]);
        assert_eq!(log_std, vec![-3.0, -3.0]);
        assert_ne!(log_std_before, log_std);
    }
}

#[test]
fn the_behaviour_term_pulls_the_actor_to_the_buffers_actions() {
    // Every row of the batch holds the action (0.7, -0.4); with the term on, the actor's mean
    // action moves to it, where the critics alone do not take it.
    let mut rng = ChaCha8Rng::seed_from_u64(35);
    let mut batch = random_batch(&mut rng, 32, 6);
    batch.action = [0.7f32, -0.4].repeat(32);
    let eps: Vec<f32> = (0..64).map(|_| StandardNormal.sample(&mut rng)).collect();
    let distance = |lambda: f32| {
        let config = DsacConfig {
            behaviour_imitation: lambda,
            ..tiny_config()
        };
        let mut learner = Learner::new(config, 6, 2);
        distance_after_updates(&mut learner, &batch, &eps, [0.7, -0.4])
    };
    let (off, on) = (distance(0.0), distance(5.0));
    assert!(
        on < 0.25 * off && on < 0.1,
        "behaviour term on {on}, off {off}"
    );
}
