//! The run's CSV logs (`episodes.csv`, `updates.csv`): appended row by row as training goes, and
//! cut back to the checkpoint when a run resumes. Rows are serde records written through
//! [`crate::csv_io`], in the number formats the logs have always had.

use std::path::Path;

use serde::Serialize;

use super::EpisodeRecord;
use crate::csv_io::{self, Appender, Fixed, Shortest, ZeroOne};
use crate::error::Result;
use crate::learn::dsac::algorithm::UpdateStats;

pub(super) const EPISODES_FILE: &str = "episodes.csv";
pub(super) const UPDATES_FILE: &str = "updates.csv";

const EPISODES_HEADER: [&str; 9] = [
    "episode",
    "worker",
    "seed",
    "steps",
    "return",
    "mean_sigma",
    "collided",
    "env_steps",
    "updates",
];

const UPDATES_HEADER: [&str; 9] = [
    "update",
    "env_steps",
    "critic_loss",
    "actor_loss",
    "alpha",
    "alpha_loss",
    "q_mean",
    "quantile_spread",
    "entropy",
];

/// One finished episode, with the run's totals when it was logged.
#[derive(Serialize)]
struct EpisodeRow {
    episode: u64,
    worker: usize,
    seed: u64,
    steps: u32,
    episode_return: Fixed<4>,
    mean_sigma: Fixed<6>,
    collided: ZeroOne,
    env_steps: u64,
    updates: u64,
}

/// One update's statistics (every 100th update is logged).
#[derive(Serialize)]
struct UpdateRow {
    update: u64,
    env_steps: u64,
    critic_loss: Shortest<f32>,
    actor_loss: Shortest<f32>,
    alpha: Shortest<f32>,
    alpha_loss: Shortest<f32>,
    q_mean: Shortest<f32>,
    quantile_spread: Shortest<f32>,
    entropy: Shortest<f32>,
}

/// The two logs of a run.
pub(super) struct TrainLogs {
    episodes: Appender,
    updates: Appender,
}

impl TrainLogs {
    /// Opens (or creates, with their headers) the logs in `out`.
    pub(super) fn open(out: &Path) -> Result<TrainLogs> {
        Ok(TrainLogs {
            episodes: Appender::open(out.join(EPISODES_FILE), &EPISODES_HEADER)?,
            updates: Appender::open(out.join(UPDATES_FILE), &UPDATES_HEADER)?,
        })
    }

    /// Drops the rows a resumed run does again: episodes from `episodes` on, updates from
    /// `first_update` on (a log must not hold two versions of one episode).
    pub(super) fn truncate_after_checkpoint(
        out: &Path,
        episodes: u64,
        first_update: u64,
    ) -> Result<()> {
        csv_io::truncate_log(&out.join(EPISODES_FILE), episodes)?;
        csv_io::truncate_log(&out.join(UPDATES_FILE), first_update)
    }

    pub(super) fn episode(
        &mut self,
        e: &EpisodeRecord,
        env_steps: u64,
        updates: u64,
    ) -> Result<()> {
        self.episodes.append(&EpisodeRow {
            episode: e.episode,
            worker: e.worker,
            seed: e.seed,
            steps: e.steps,
            episode_return: Fixed(e.episode_return),
            mean_sigma: Fixed(e.mean_sigma),
            collided: ZeroOne(e.collided),
            env_steps,
            updates,
        })
    }

    pub(super) fn update(&mut self, update: u64, env_steps: u64, s: &UpdateStats) -> Result<()> {
        self.updates.append(&UpdateRow {
            update,
            env_steps,
            critic_loss: Shortest(s.critic_loss),
            actor_loss: Shortest(s.actor_loss),
            alpha: Shortest(s.alpha),
            alpha_loss: Shortest(s.alpha_loss),
            q_mean: Shortest(s.q_mean),
            quantile_spread: Shortest(s.quantile_spread),
            entropy: Shortest(s.entropy),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(episode: u64) -> EpisodeRecord {
        EpisodeRecord {
            episode,
            worker: 1,
            seed: 77,
            steps: 300,
            episode_return: -12.345678,
            mean_sigma: 0.5,
            collided: episode == 2,
        }
    }

    /// The logs keep the format they always had, and a resume drops the rows done again.
    #[test]
    fn logs_are_written_as_before_and_cut_back_on_resume() {
        let dir = std::env::temp_dir().join(format!("huauv_train_logs_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut logs = TrainLogs::open(&dir).unwrap();
        for episode in 0..4 {
            logs.episode(&record(episode), 300 * (episode + 1), 0)
                .unwrap();
        }
        let stats = UpdateStats {
            critic_loss: 0.25,
            actor_loss: -1.5,
            alpha: 0.1,
            ..Default::default()
        };
        logs.update(100, 1200, &stats).unwrap();
        drop(logs);
        let episodes = std::fs::read_to_string(dir.join(EPISODES_FILE)).unwrap();
        assert_eq!(
            episodes.lines().take(4).collect::<Vec<_>>(),
            [
                "episode,worker,seed,steps,return,mean_sigma,collided,env_steps,updates",
                "0,1,77,300,-12.3457,0.500000,0,300,0",
                "1,1,77,300,-12.3457,0.500000,0,600,0",
                "2,1,77,300,-12.3457,0.500000,1,900,0",
            ]
        );
        assert_eq!(
            std::fs::read_to_string(dir.join(UPDATES_FILE)).unwrap(),
            "update,env_steps,critic_loss,actor_loss,alpha,alpha_loss,q_mean,quantile_spread,entropy\n\
             100,1200,0.25,-1.5,0.1,0,0,0,0\n"
        );
        // A line cut short by a kill, then a resume from the checkpoint after episode 1.
        std::fs::write(dir.join(EPISODES_FILE), format!("{episodes}4,1,7")).unwrap();
        TrainLogs::truncate_after_checkpoint(&dir, 2, 101).unwrap();
        let kept = std::fs::read_to_string(dir.join(EPISODES_FILE)).unwrap();
        assert_eq!(kept.lines().count(), 3, "{kept}");
        assert!(
            kept.ends_with("1,1,77,300,-12.3457,0.500000,0,600,0\n"),
            "{kept}"
        );
        let updates = std::fs::read_to_string(dir.join(UPDATES_FILE)).unwrap();
        assert_eq!(
            updates.lines().count(),
            2,
            "update 100 is before the checkpoint"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
