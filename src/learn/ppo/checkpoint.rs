//! PPO's checkpoints: a run's `checkpoint/` folder, written by the same atomic writer as DSAC's
//! ([`crate::learn::dsac::checkpoint`]). Its `state.json` carries the policy header the
//! policy reader takes (DSAC's settings that describe the actor, the shapes, the files), so a
//! PPO run folder is a `ppo:FOLDER` policy as a DSAC run is a `dsac:` one; the rest is PPO's: its settings,
//! its counters and the reward scale's running statistics. The random streams are derived
//! from the seed and the iteration a run starts at, so the counters are the RNG state.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{PpoConfig, PpoLearner, RewardScale, adam, policy_settings};
use crate::agents::dsac::DsacConfig;
use crate::agents::dsac::policy_file::{
    FORMAT_VERSION, FileDigest, STATE_FILE, StateHeader, corrupt, load_network, read_state, take,
    trained_by,
};
use crate::error::{Error, Result};
use crate::learn::dsac::checkpoint::{network_bytes, write_checkpoint};

const ALGO: &str = "ppo";

/// How far a run is.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PpoProgress {
    /// Rollouts done (each followed by its update).
    pub iterations: u64,
    pub env_steps: u64,
    pub episodes: u64,
}

#[derive(Serialize, Deserialize)]
struct PpoState {
    format_version: u32,
    /// The actor as the policy reader sees it.
    config: DsacConfig,
    obs_dim: usize,
    action_dim: usize,
    files: Vec<FileDigest>,
    notes: String,
    algo: String,
    ppo: PpoConfig,
    progress: PpoProgress,
    reward_scale: RewardScale,
    /// PPO-Lagrangian's multiplier (absent in checkpoints from before it, which had none).
    #[serde(default)]
    collision_multiplier: f32,
}

impl StateHeader for PpoState {
    fn format_version(&self) -> u32 {
        self.format_version
    }
    fn files(&self) -> &[FileDigest] {
        &self.files
    }
}

/// Writes the checkpoint of `run_dir`.
pub(super) fn save(
    run_dir: &Path,
    learner: &PpoLearner,
    progress: PpoProgress,
    reward_scale: &RewardScale,
    collision_multiplier: f32,
    notes: &str,
) -> Result<PathBuf> {
    let optim = |name: &str, o: &burn::optim::ModuleOptimizer| {
        o.clone()
            .into_bytes()
            .map(|b| b.to_vec())
            .map_err(|e| Error::State(format!("cannot encode {name}: {e}")))
    };
    let mut files = vec![
        (
            "actor.bpk".to_string(),
            network_bytes(&learner.actor, "the actor")?,
        ),
        (
            "critic.bpk".into(),
            network_bytes(&learner.critic, "the critic")?,
        ),
        (
            "actor_optim.bin".into(),
            optim("actor_optim", &learner.actor_optim)?,
        ),
        (
            "critic_optim.bin".into(),
            optim("critic_optim", &learner.critic_optim)?,
        ),
    ];
    if let (Some(critic), Some(o)) = (&learner.cost_critic, &learner.cost_critic_optim) {
        files.push((
            "cost_critic.bpk".into(),
            network_bytes(critic, "the cost critic")?,
        ));
        files.push((
            "cost_critic_optim.bin".into(),
            optim("cost_critic_optim", o)?,
        ));
    }
    write_checkpoint(run_dir, files, |files| {
        let state = PpoState {
            format_version: FORMAT_VERSION,
            config: policy_settings(&learner.config),
            obs_dim: learner.obs_dim,
            action_dim: learner.action_dim,
            files,
            notes: notes.to_string(),
            algo: ALGO.into(),
            ppo: learner.config.clone(),
            progress,
            reward_scale: reward_scale.clone(),
            collision_multiplier,
        };
        serde_json::to_string_pretty(&state)
            .map_err(|e| Error::State(format!("cannot encode the checkpoint state: {e}")))
    })
}

/// The learner, progress, reward scale and collision multiplier of the checkpoint in `dir`
/// (a `checkpoint/` folder).
pub(super) fn load(dir: &Path) -> Result<(PpoLearner, PpoProgress, RewardScale, f32)> {
    let origin = dir.join(STATE_FILE);
    if trained_by(dir)? != ALGO {
        return Err(corrupt(
            &origin,
            "not a PPO checkpoint (a DSAC run resumes with `huauv train --resume` alone)",
        ));
    }
    let (state, mut contents) = read_state::<PpoState>(dir)?;
    state.ppo.validate(&origin.display().to_string())?;
    if state.reward_scale.returns.len() != state.ppo.envs {
        return Err(corrupt(
            &origin,
            format!(
                "its reward scale holds {} envs' returns, its settings {} envs",
                state.reward_scale.returns.len(),
                state.ppo.envs
            ),
        ));
    }
    if !(2..=3).contains(&state.action_dim) {
        return Err(corrupt(
            &origin,
            format!("action_dim {} is not 2 or 3", state.action_dim),
        ));
    }
    let mut learner = PpoLearner::new(state.ppo.clone(), state.obs_dim, state.action_dim);
    let bytes = take(&mut contents, "actor.bpk", dir)?;
    load_network(&mut learner.actor, bytes, &dir.join("actor.bpk"))?;
    let bytes = take(&mut contents, "critic.bpk", dir)?;
    load_network(&mut learner.critic, bytes, &dir.join("critic.bpk"))?;
    if let Some(critic) = learner.cost_critic.as_mut() {
        let bytes = take(&mut contents, "cost_critic.bpk", dir)?;
        load_network(critic, bytes, &dir.join("cost_critic.bpk"))?;
    }
    let mut names = vec!["actor_optim", "critic_optim"];
    if learner.cost_critic.is_some() {
        names.push("cost_critic_optim");
    }
    for name in names {
        let file = format!("{name}.bin");
        let bytes = take(&mut contents, &file, dir)?;
        let optim = adam(state.ppo.max_grad_norm)
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
            .map_err(|e| corrupt(&dir.join(&file), e))?;
        match name {
            "actor_optim" => learner.actor_optim = optim,
            "critic_optim" => learner.critic_optim = optim,
            _ => learner.cost_critic_optim = Some(optim),
        }
    }
    if !(state.collision_multiplier.is_finite() && state.collision_multiplier >= 0.0) {
        return Err(corrupt(
            &origin,
            format!(
                "collision_multiplier {} is not a finite number >= 0",
                state.collision_multiplier
            ),
        ));
    }
    Ok((
        learner,
        state.progress,
        state.reward_scale,
        state.collision_multiplier,
    ))
}

/// The settings of the PPO checkpoint in `dir` (what a resumed run trains with).
pub(super) fn settings(dir: &Path) -> Result<PpoConfig> {
    let origin = dir.join(STATE_FILE);
    if trained_by(dir)? != ALGO {
        return Err(corrupt(&origin, "not a PPO checkpoint"));
    }
    let (state, _) = read_state::<PpoState>(dir)?;
    state.ppo.validate(&origin.display().to_string())?;
    Ok(state.ppo)
}

/// Writes just the actor and the policy header of the checkpoint in `checkpoint_dir` (a
/// policy to ship, e.g. in `assets/policies/`): PPO's settings and counters stay, saying how
/// it was made; the critic, the optimisers and the reward scale, which only a resumed run
/// needs, do not.
pub fn export_policy(checkpoint_dir: &Path, out_dir: &Path, notes: &str) -> Result<()> {
    let origin = checkpoint_dir.join(STATE_FILE);
    if trained_by(checkpoint_dir)? != ALGO {
        return Err(corrupt(&origin, "not a PPO checkpoint"));
    }
    let (state, mut contents) = read_state::<PpoState>(checkpoint_dir)?;
    let actor = take(&mut contents, "actor.bpk", checkpoint_dir)?;
    let mut header = serde_json::to_value(&state)
        .map_err(|e| Error::State(format!("cannot encode the policy state: {e}")))?;
    let files: Vec<&FileDigest> = state
        .files
        .iter()
        .filter(|f| f.name == "actor.bpk")
        .collect();
    header["files"] = serde_json::to_value(files)
        .map_err(|e| Error::State(format!("cannot encode the policy state: {e}")))?;
    header["notes"] = format!("{}; {notes}", state.notes).into();
    if let Some(map) = header.as_object_mut() {
        map.remove("reward_scale");
    }
    std::fs::create_dir_all(out_dir).map_err(|source| Error::Io {
        path: out_dir.to_path_buf(),
        action: "create folder",
        source,
    })?;
    crate::config::write_atomically(&out_dir.join("actor.bpk"), |tmp| {
        std::fs::write(tmp, &actor)
    })?;
    let json = serde_json::to_string_pretty(&header)
        .map_err(|e| Error::State(format!("cannot encode the policy state: {e}")))?;
    crate::config::write_atomically(&out_dir.join(STATE_FILE), |tmp| std::fs::write(tmp, json))
}
