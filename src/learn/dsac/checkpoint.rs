//! Checkpoints: everything a run needs to continue, written atomically, checked on load.
//!
//! A checkpoint is a folder (`runs/NAME/checkpoint/`):
//! * `actor.bpk`, `critic1.bpk`, `critic2.bpk`, `target1.bpk`, `target2.bpk` (and
//!   `target_actor.bpk` when the run keeps one): the networks (burnpack files);
//! * `actor_optim.bin`, `critic1_optim.bin`, `critic2_optim.bin`: the Adam states;
//! * `replay.bin`: the replay buffer, so that a resumed run learns from the data it had
//!   (without it, a resumed learner would fit a nearly empty buffer of fresh episodes);
//! * `state.json`: the format version, the configuration, the counters (updates, environment
//!   steps, episodes, rounds), log alpha and its Adam state, the shapes, and the size and FNV-1a
//!   hash of every other file, so that a truncated or altered file is named on load instead of
//!   loading garbage.
//!
//! It is written into `checkpoint.partial/` and renamed into place (the previous checkpoint is
//! moved aside first and removed after), so an interrupted write never leaves a half checkpoint
//! under the real name. The random streams are derived from the seed and the counters, so the
//! counters are the RNG state.

//!
//! Acting reads only `state.json`'s header and `actor.bpk`
//! ([`crate::agents::dsac::policy_file`], which also checks the digests); this module holds the
//! whole state, the writers, and the learner's and buffer's readers.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::prelude::*;
use burn::store::{BurnpackStore, ModuleSnapshot};
use serde::{Deserialize, Serialize};

use super::algorithm::{Learner, adam};
use super::params::ScalarAdam;
use super::replay::ReplayBuffer;
use crate::agents::dsac::DsacConfig;
use crate::agents::dsac::nets::Actor;
pub use crate::agents::dsac::policy_file::{CHECKPOINT_DIR, FORMAT_VERSION, STATE_FILE};
use crate::agents::dsac::policy_file::{
    FileDigest, StateHeader, corrupt, io, load_network, parse_state, read_checked, read_state, take,
};
use crate::error::{Error, Result};

const NETWORKS: [&str; 5] = ["actor", "critic1", "critic2", "target1", "target2"];
const OPTIMISERS: [&str; 3] = ["actor_optim", "critic1_optim", "critic2_optim"];

/// Counters of a run at a checkpoint.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    pub updates: u64,
    pub env_steps: u64,
    pub episodes: u64,
    pub rounds: u64,
    /// Episodes started by each worker (their seeds follow from it).
    pub worker_episodes: Vec<u64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct State {
    format_version: u32,
    config: DsacConfig,
    obs_dim: usize,
    action_dim: usize,
    log_alpha: f32,
    alpha_optim: ScalarAdam,
    progress: Progress,
    files: Vec<FileDigest>,
    /// Free-form provenance (command, code revision), not checked.
    #[serde(default)]
    notes: String,
    /// `replay.bin`, checked only when a run resumes (loading an actor does not read it).
    /// Absent in checkpoints written before it was saved, and in exported policies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    replay: Option<FileDigest>,
}

pub const REPLAY_FILE: &str = "replay.bin";

impl StateHeader for State {
    fn format_version(&self) -> u32 {
        self.format_version
    }
    fn files(&self) -> &[FileDigest] {
        &self.files
    }
}

pub(crate) fn network_bytes<M: Module>(m: &M, what: &str) -> Result<Vec<u8>> {
    let mut store = BurnpackStore::from_bytes(None);
    m.save_into(&mut store)
        .map_err(|e| Error::State(format!("cannot encode {what}: {e}")))?;
    let bytes = store
        .get_bytes()
        .map_err(|e| Error::State(format!("cannot encode {what}: {e}")))?;
    Ok(bytes.to_vec())
}

/// Writes `files` and then the `state.json` that `state_json` makes from their digests as the
/// checkpoint of `run_dir`: into `checkpoint.partial/`, then swapped into place (the previous
/// checkpoint moved aside first and removed after), so an interrupted write never leaves a
/// half checkpoint under the real name. Every learner's checkpoints are written by it.
pub(crate) fn write_checkpoint(
    run_dir: &Path,
    files: Vec<(String, Vec<u8>)>,
    state_json: impl FnOnce(Vec<FileDigest>) -> Result<String>,
) -> Result<PathBuf> {
    let final_dir = run_dir.join(CHECKPOINT_DIR);
    let partial = run_dir.join(format!("{CHECKPOINT_DIR}.partial"));
    let old = run_dir.join(format!("{CHECKPOINT_DIR}.old"));
    if partial.exists() {
        std::fs::remove_dir_all(&partial)
            .map_err(io(&partial, "remove a stale partial checkpoint"))?;
    }
    std::fs::create_dir_all(&partial).map_err(io(&partial, "create folder"))?;
    let mut digests = Vec::with_capacity(files.len());
    for (name, bytes) in files {
        let path = partial.join(&name);
        std::fs::write(&path, &bytes).map_err(io(&path, "write file"))?;
        digests.push(FileDigest::of(name, &bytes));
    }
    let json = state_json(digests)?;
    let state_path = partial.join(STATE_FILE);
    std::fs::write(&state_path, json).map_err(io(&state_path, "write file"))?;
    // Swap it in: the old one aside, the new one in, the old one away.
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(io(&old, "remove an old checkpoint"))?;
    }
    if final_dir.exists() {
        std::fs::rename(&final_dir, &old)
            .map_err(io(&final_dir, "move the previous checkpoint aside"))?;
    }
    std::fs::rename(&partial, &final_dir)
        .map_err(io(&final_dir, "move the checkpoint into place"))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(io(&old, "remove the previous checkpoint"))?;
    }
    Ok(final_dir)
}

/// Writes `learner`, `progress` and (when given) the replay buffer as the checkpoint of
/// `run_dir`.
pub fn save(
    run_dir: &Path,
    learner: &Learner,
    progress: &Progress,
    notes: &str,
    replay: Option<&ReplayBuffer>,
) -> Result<PathBuf> {
    let mut files = vec![
        (
            "actor.bpk".to_string(),
            network_bytes(&learner.actor, "the actor")?,
        ),
        (
            "critic1.bpk".into(),
            network_bytes(&learner.critic1, "critic 1")?,
        ),
        (
            "critic2.bpk".into(),
            network_bytes(&learner.critic2, "critic 2")?,
        ),
        (
            "target1.bpk".into(),
            network_bytes(&learner.target1, "target 1")?,
        ),
        (
            "target2.bpk".into(),
            network_bytes(&learner.target2, "target 2")?,
        ),
    ];
    if let Some(target) = &learner.target_actor {
        files.push((
            "target_actor.bpk".into(),
            network_bytes(target, "the target actor")?,
        ));
    }
    let optims = [
        ("actor_optim", &learner.actor_optim),
        ("critic1_optim", &learner.critic1_optim),
        ("critic2_optim", &learner.critic2_optim),
    ];
    for (name, o) in optims {
        let bytes = o
            .clone()
            .into_bytes()
            .map_err(|e| Error::State(format!("cannot encode {name}: {e}")))?;
        files.push((format!("{name}.bin"), bytes.to_vec()));
    }
    let with_replay = replay.is_some();
    if let Some(buffer) = replay {
        files.push((REPLAY_FILE.into(), buffer.to_bytes()));
    }
    write_checkpoint(run_dir, files, |mut files| {
        // The buffer's digest goes in `state.replay`, not `files`: loading an actor must not
        // read it.
        let replay = if with_replay { files.pop() } else { None };
        let state = State {
            format_version: FORMAT_VERSION,
            config: learner.config.clone(),
            obs_dim: learner.obs_dim,
            action_dim: learner.action_dim,
            log_alpha: learner.log_alpha,
            alpha_optim: learner.alpha_optim,
            progress: progress.clone(),
            files,
            notes: notes.to_string(),
            replay,
        };
        serde_json::to_string_pretty(&state)
            .map_err(|e| Error::State(format!("cannot encode the checkpoint state: {e}")))
    })
}

/// The learner and progress of the checkpoint in `dir` (a `checkpoint/` folder), on the CPU.
pub fn load(dir: &Path) -> Result<(Learner, Progress, String)> {
    load_on(dir, Device::flex())
}

/// [`load`] onto `device`.
pub fn load_on(dir: &Path, device: Device) -> Result<(Learner, Progress, String)> {
    let (state, mut contents) = read_state::<State>(dir)?;
    state
        .config
        .validate(&dir.join(STATE_FILE).display().to_string())?;
    let mut learner = Learner::new_on(
        state.config.clone(),
        state.obs_dim,
        state.action_dim,
        device,
    );
    for name in NETWORKS {
        let file = format!("{name}.bpk");
        let bytes = take(&mut contents, &file, dir)?;
        let path = dir.join(&file);
        match name {
            "actor" => load_network(&mut learner.actor, bytes, &path)?,
            "critic1" => load_network(&mut learner.critic1, bytes, &path)?,
            "critic2" => load_network(&mut learner.critic2, bytes, &path)?,
            "target1" => load_network(&mut learner.target1, bytes, &path)?,
            _ => load_network(&mut learner.target2, bytes, &path)?,
        }
    }
    if let Some(target) = learner.target_actor.as_mut() {
        let bytes = take(&mut contents, "target_actor.bpk", dir)?;
        load_network(target, bytes, &dir.join("target_actor.bpk"))?;
    }
    for name in OPTIMISERS {
        let file = format!("{name}.bin");
        let bytes = take(&mut contents, &file, dir)?;
        let path = dir.join(&file);
        let optim = adam()
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
            .map_err(|e| corrupt(&path, e))?;
        match name {
            "actor_optim" => learner.actor_optim = optim,
            "critic1_optim" => learner.critic1_optim = optim,
            _ => learner.critic2_optim = optim,
        }
    }
    learner.log_alpha = state.log_alpha;
    learner.alpha_optim = state.alpha_optim;
    learner.updates = state.progress.updates;
    Ok((learner, state.progress, state.notes))
}

/// The replay buffer saved with the checkpoint in `dir`, checked against its size and hash;
/// `None` for a checkpoint saved without one.
pub fn load_replay(dir: &Path) -> Result<Option<ReplayBuffer>> {
    let state_path = dir.join(STATE_FILE);
    let text = crate::config::read_text(&state_path)?;
    let state: State = parse_state(&text, &state_path)?;
    let Some(digest) = state.replay else {
        return Ok(None);
    };
    let path = dir.join(&digest.name);
    let bytes = read_checked(dir, &digest)?;
    let buffer = ReplayBuffer::from_bytes(&bytes).map_err(|why| corrupt(&path, why))?;
    if buffer.obs_dim() != state.obs_dim {
        return Err(corrupt(
            &path,
            format!(
                "its transitions have {} observations, the networks take {}",
                buffer.obs_dim(),
                state.obs_dim
            ),
        ));
    }
    Ok(Some(buffer))
}

/// Writes just the actor and its state (a policy to ship, e.g. in `assets/policies/`).
pub fn export_policy(checkpoint_dir: &Path, out_dir: &Path, notes: &str) -> Result<()> {
    let (mut state, mut contents) = read_state::<State>(checkpoint_dir)?;
    let actor = take(&mut contents, "actor.bpk", checkpoint_dir)?;
    std::fs::create_dir_all(out_dir).map_err(io(out_dir, "create folder"))?;
    state.files.retain(|f| f.name == "actor.bpk");
    state.replay = None;
    state.notes = format!("{}; {notes}", state.notes);
    let actor_path = out_dir.join("actor.bpk");
    crate::config::write_atomically(&actor_path, |tmp| std::fs::write(tmp, &actor))?;
    let json = serde_json::to_string_pretty(&state)
        .map_err(|e| Error::State(format!("cannot encode the policy state: {e}")))?;
    crate::config::write_atomically(&out_dir.join(STATE_FILE), |tmp| std::fs::write(tmp, json))
}

/// Writes `actor` as a policy folder (`actor.bpk` and `state.json`, what `dsac:FOLDER` loads),
/// acting with `config`'s input mapping; for actors trained outside `huauv train` (distillation).
pub fn save_policy(
    out_dir: &Path,
    actor: &Actor,
    config: &DsacConfig,
    obs_dim: usize,
    progress: &Progress,
    notes: &str,
) -> Result<()> {
    std::fs::create_dir_all(out_dir).map_err(io(out_dir, "create folder"))?;
    let bytes = network_bytes(actor, "the actor")?;
    let state = State {
        format_version: FORMAT_VERSION,
        config: config.clone(),
        obs_dim,
        action_dim: actor.action_dim,
        log_alpha: config.initial_alpha.ln(),
        alpha_optim: ScalarAdam::default(),
        progress: progress.clone(),
        files: vec![FileDigest::of("actor.bpk".into(), &bytes)],
        notes: notes.to_string(),
        replay: None,
    };
    let actor_path = out_dir.join("actor.bpk");
    crate::config::write_atomically(&actor_path, |tmp| std::fs::write(tmp, &bytes))?;
    let json = serde_json::to_string_pretty(&state)
        .map_err(|e| Error::State(format!("cannot encode the policy state: {e}")))?;
    crate::config::write_atomically(&out_dir.join(STATE_FILE), |tmp| std::fs::write(tmp, json))
}
