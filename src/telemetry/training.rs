//! A training run's telemetry: its metrics, and now and then an episode of the current actor.

use super::{Telemetry, record_episode};
use crate::agents::dsac::nets::InferenceActor;
use crate::agents::dsac::{DsacConfig, DsacPolicy};
use crate::learn::dsac::algorithm::UpdateStats;
use crate::learn::dsac::checkpoint::Progress;
use crate::learn::dsac::train::{EpisodeRecord, TrainObserver};
use crate::physics::VehicleParams;
use crate::scene::{Domain, Scene};
use crate::task::MonitoringEnv;

/// Logs a training run into a [`Telemetry`]: per episode its return and mean sigma (on the
/// `episode` timeline, under `train/episode/`), every 10th update its losses (on `update`,
/// under `train/`), and every `record_every` episodes one deterministic episode of the current
/// actor, seed 0, under `train/episodes/<episodes so far>/`.
pub struct TrainingTelemetry<'a> {
    telemetry: &'a mut Telemetry,
    scene: Scene,
    domain: Domain,
    vehicle: VehicleParams,
    record_every: u64,
    last_recorded: u64,
}

impl<'a> TrainingTelemetry<'a> {
    /// Episodes are recorded in `scene` and `domain` (the first training scene's, say).
    pub fn new(
        telemetry: &'a mut Telemetry,
        scene: Scene,
        domain: Domain,
        vehicle: VehicleParams,
        record_every: u64,
    ) -> Self {
        TrainingTelemetry {
            telemetry,
            scene,
            domain,
            vehicle,
            record_every: record_every.max(1),
            last_recorded: 0,
        }
    }
}

impl TrainObserver for TrainingTelemetry<'_> {
    fn on_episode(&mut self, record: &EpisodeRecord, progress: &Progress) {
        let t = &*self.telemetry;
        t.stream()
            .set_time_sequence("episode", progress.episodes as i64);
        t.scalar("train/episode/return", record.episode_return);
        t.scalar("train/episode/mean_sigma", record.mean_sigma);
    }

    fn on_update(&mut self, stats: &UpdateStats, progress: &Progress) {
        if progress.updates % 10 != 0 {
            return;
        }
        let t = &*self.telemetry;
        t.stream()
            .set_time_sequence("update", progress.updates as i64);
        t.scalar("train/loss/critic", stats.critic_loss as f64);
        t.scalar("train/loss/actor", stats.actor_loss as f64);
        t.scalar("train/alpha", stats.alpha as f64);
        t.scalar("train/q_mean", stats.q_mean as f64);
        t.scalar("train/quantile_spread", stats.quantile_spread as f64);
        t.scalar("train/entropy", stats.entropy as f64);
    }

    fn on_round(&mut self, actor: &InferenceActor, config: &DsacConfig, progress: &Progress) {
        let due = progress.episodes / self.record_every;
        if due == self.last_recorded || progress.updates == 0 {
            return;
        }
        self.last_recorded = due;
        // The current actor, deterministic, on a fixed seed: comparable across the run.
        let mut policy = DsacPolicy::trained(
            actor.clone(),
            config,
            &self.scene.task,
            "dsac (training)".into(),
        );
        let mut env = MonitoringEnv::new(self.scene.clone(), self.domain, self.vehicle.clone());
        let root = format!("train/episodes/{}/", progress.episodes);
        let recorded = record_episode(
            &mut env,
            &mut policy,
            0,
            None,
            Some(&mut *self.telemetry),
            None,
            &root,
            0,
        );
        if let Err(e) = recorded {
            // A recording is a view of the run, not part of it: the training goes on.
            eprintln!("warning: recording a training episode failed: {e}");
        }
    }
}
