//! Learning: what turns experience into a policy's weights. It sits above the policies
//! ([`crate::agents`], which act), the task, the evaluation and the telemetry, and uses them;
//! none of them uses it (the telemetry only implements the training loop's observer,
//! [`dsac::train::TrainObserver`]).
//!
//! * [`dsac`]: distributional soft actor-critic: the update, the replay buffer, checkpoints,
//!   and the training loop with its parallel workers (`huauv train`).
//! * [`distill`]: DAgger distillation of a teacher policy into a DSAC-architecture actor
//!   (`huauv distill`).
//! * [`ppo`]: proximal policy optimisation on the native vector env, from the task's reward
//!   alone (`huauv train --algo ppo`).
//! * `vector_envs`: the batch of native vector envs (one per scene) that PPO and DSAC's
//!   vector collector step.

pub mod distill;
pub mod dsac;
pub mod ppo;
pub(crate) mod vector_envs;

use std::path::{Path, PathBuf};

/// A run folder's snapshots (PPO's and DSAC's on the vector env): one policy folder per
/// `snapshot_every` rollouts or iterations, named by the environment steps done.
pub const SNAPSHOTS_DIR: &str = "snapshots";

/// The snapshot of `run` at `env_steps`: `RUN/snapshots/<env steps>/`, zero-padded so that
/// the folders sort by steps.
pub fn snapshot_dir(run: &Path, env_steps: u64) -> PathBuf {
    run.join(SNAPSHOTS_DIR).join(format!("{env_steps:012}"))
}

/// Refuses the 3-D task (a climb in the action, the vertical block in the observation) for a
/// learner that acts in the plane only (`who`), naming the learners that take it.
pub(crate) fn refuse_3d_task(
    scenes: &[crate::scene::Scene],
    who: &str,
) -> crate::error::Result<()> {
    match scenes.iter().find(|s| s.task.vertical) {
        Some(scene) => Err(crate::error::Error::State(format!(
            "{who}: scene `{}` is the 3-D task (task.vertical), which this learner does not take; \
             train on it with PPO (`--algo ppo`) or DSAC on the vector env (`--algo dsac --envs N`)",
            scene.name
        ))),
        None => Ok(()),
    }
}
