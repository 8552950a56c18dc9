//! What a training run tells its caller as it goes: finished episodes, updates, checkpoints and
//! rounds. The progress bars (the CLI) and the Rerun telemetry
//! ([`crate::telemetry::TrainingTelemetry`], which lives with the telemetry) implement it.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::agents::dsac::DsacConfig;
use crate::agents::dsac::nets::InferenceActor;
use crate::learn::dsac::algorithm::UpdateStats;
use crate::learn::dsac::checkpoint::Progress;

/// One finished training episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub episode: u64,
    pub worker: usize,
    pub seed: u64,
    pub steps: u32,
    pub episode_return: f64,
    pub mean_sigma: f64,
    pub collided: bool,
}

/// What the caller is told as training goes (progress bars, telemetry).
pub trait TrainObserver {
    fn on_episode(&mut self, _record: &EpisodeRecord, _progress: &Progress) {}
    fn on_update(&mut self, _stats: &UpdateStats, _progress: &Progress) {}
    /// After each checkpoint is written.
    fn on_checkpoint(&mut self, _dir: &Path, _progress: &Progress) {}
    /// Once per round, with the actor the workers act with and the run's settings (which say
    /// how it sees observations and what it corrects).
    fn on_round(&mut self, _actor: &InferenceActor, _config: &DsacConfig, _progress: &Progress) {}
}

pub struct NoTrainObserver;
impl TrainObserver for NoTrainObserver {}

/// Tells two observers the same thing, in order.
pub(super) struct Both<'a>(
    pub(super) &'a mut dyn TrainObserver,
    pub(super) Option<&'a mut dyn TrainObserver>,
);

impl TrainObserver for Both<'_> {
    fn on_episode(&mut self, record: &EpisodeRecord, progress: &Progress) {
        self.0.on_episode(record, progress);
        if let Some(o) = self.1.as_deref_mut() {
            o.on_episode(record, progress);
        }
    }
    fn on_update(&mut self, stats: &UpdateStats, progress: &Progress) {
        self.0.on_update(stats, progress);
        if let Some(o) = self.1.as_deref_mut() {
            o.on_update(stats, progress);
        }
    }
    fn on_checkpoint(&mut self, dir: &Path, progress: &Progress) {
        self.0.on_checkpoint(dir, progress);
        if let Some(o) = self.1.as_deref_mut() {
            o.on_checkpoint(dir, progress);
        }
    }
    fn on_round(&mut self, actor: &InferenceActor, config: &DsacConfig, progress: &Progress) {
        self.0.on_round(actor, config, progress);
        if let Some(o) = self.1.as_deref_mut() {
            o.on_round(actor, config, progress);
        }
    }
}
