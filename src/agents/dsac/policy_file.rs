//! Reading a DSAC policy for acting: the actor and its settings from a checkpoint or policy
//! folder (`state.json` and `actor.bpk`), or from bytes embedded in the binary, each file
//! checked against the size and FNV-1a hash `state.json` records, so a truncated or altered
//! file is named instead of loaded. Only what acting needs is read here; the whole checkpoint
//! (critics, optimisers, replay buffer, counters) and every writer are learning's, in
//! [`crate::learn::dsac::checkpoint`], which describes the format.

use std::path::Path;

use burn::module::Module;
use burn::prelude::*;
use burn::store::{BurnpackStore, ModuleSnapshot};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::DsacConfig;
use super::nets::{Actor, InferenceActor};
use crate::error::{Error, Result};

pub const CHECKPOINT_DIR: &str = "checkpoint";
pub const STATE_FILE: &str = "state.json";
pub const FORMAT_VERSION: u32 = 1;

/// The size and hash of one file of a checkpoint or policy, as `state.json` lists it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct FileDigest {
    pub(crate) name: String,
    pub(crate) bytes: u64,
    pub(crate) fnv1a64: String,
}

impl FileDigest {
    pub(crate) fn of(name: String, bytes: &[u8]) -> FileDigest {
        FileDigest {
            name,
            bytes: bytes.len() as u64,
            fnv1a64: format!("{:016x}", fnv1a64(bytes)),
        }
    }
}

/// What every `state.json` starts with: its format version and the files it vouches for.
pub(crate) trait StateHeader {
    fn format_version(&self) -> u32;
    fn files(&self) -> &[FileDigest];
}

/// The part of `state.json` that acting reads (the rest, the learner's, is ignored here).
#[derive(Clone, Debug, Deserialize)]
struct PolicyState {
    format_version: u32,
    config: DsacConfig,
    obs_dim: usize,
    action_dim: usize,
    files: Vec<FileDigest>,
}

impl StateHeader for PolicyState {
    fn format_version(&self) -> u32 {
        self.format_version
    }
    fn files(&self) -> &[FileDigest] {
        &self.files
    }
}

/// FNV-1a, 64 bits: enough to notice a truncated or altered file.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xCBF2_9CE4_8422_2325u64, |h, b| {
        (h ^ *b as u64).wrapping_mul(0x0100_0000_01B3)
    })
}

pub(crate) fn io<'a>(
    path: &'a Path,
    action: &'static str,
) -> impl FnOnce(std::io::Error) -> Error + 'a {
    move |source| Error::Io {
        path: path.to_path_buf(),
        action,
        source,
    }
}

pub(crate) fn corrupt(path: &Path, why: impl std::fmt::Display) -> Error {
    Error::Parse {
        origin: path.display().to_string(),
        message: format!("corrupt or mismatched checkpoint: {why}"),
    }
}

pub(crate) fn load_network<M: Module>(m: &mut M, bytes: Vec<u8>, path: &Path) -> Result<()> {
    let mut store = BurnpackStore::from_bytes(Some(burn::tensor::Bytes::from_bytes_vec(bytes)));
    let applied = m.load_from(&mut store).map_err(|e| corrupt(path, e))?;
    if !applied.errors.is_empty() || !applied.missing.is_empty() {
        return Err(corrupt(
            path,
            format!(
                "tensors missing or of the wrong shape: {:?} {:?}",
                applied.missing, applied.errors
            ),
        ));
    }
    Ok(())
}

/// The file `digest` names in `dir`, if its size and hash are what `state.json` recorded.
pub(crate) fn read_checked(dir: &Path, digest: &FileDigest) -> Result<Vec<u8>> {
    let path = dir.join(&digest.name);
    let bytes = std::fs::read(&path).map_err(io(&path, "read file"))?;
    let hash = format!("{:016x}", fnv1a64(&bytes));
    if bytes.len() as u64 != digest.bytes || hash != digest.fnv1a64 {
        return Err(corrupt(
            &path,
            format!(
                "{} bytes with hash {hash}, state.json expects {} bytes with hash {} (truncated or altered)",
                bytes.len(),
                digest.bytes,
                digest.fnv1a64
            ),
        ));
    }
    Ok(bytes)
}

/// Settings whose default changed after checkpoints without them were written, with the value
/// such a checkpoint was trained with: every run before `guarded` existed was unguarded, and
/// every run before `approach_reward_per_m` existed took its shaping from the scene.
const LEGACY_SETTINGS: [(&str, serde_json::Value); 2] = [
    ("guarded", serde_json::Value::Bool(false)),
    ("approach_reward_per_m", serde_json::Value::Null),
];

/// `state.json` text as `S` (a checkpoint's whole state, or a policy's header), reading an older checkpoint's settings as it was trained.
pub(crate) fn parse_state<S: DeserializeOwned>(text: &str, origin: &Path) -> Result<S> {
    let mut value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| corrupt(origin, e))?;
    if let Some(config) = value.get_mut("config").and_then(|c| c.as_object_mut()) {
        for (field, trained_with) in LEGACY_SETTINGS {
            config.entry(field).or_insert(trained_with);
        }
    }
    serde_json::from_value(value).map_err(|e| corrupt(origin, e))
}

/// The learner that wrote the policy or checkpoint in `dir`: its `state.json`'s `algo`
/// (`ppo`), or `dsac` where it names none (DSAC's runs and the distilled students, which
/// predate the field).
pub fn trained_by(dir: &Path) -> Result<String> {
    let state_path = dir.join(STATE_FILE);
    let text = crate::config::read_text(&state_path)?;
    let value: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| corrupt(&state_path, e))?;
    Ok(value
        .get("algo")
        .and_then(|a| a.as_str())
        .unwrap_or("dsac")
        .to_string())
}

/// Reads `state.json` and checks every file it lists (size and hash).
pub(crate) fn read_state<S: DeserializeOwned + StateHeader>(
    dir: &Path,
) -> Result<(S, Vec<(String, Vec<u8>)>)> {
    let state_path = dir.join(STATE_FILE);
    let text = crate::config::read_text(&state_path)?;
    let state: S = parse_state(&text, &state_path)?;
    if state.format_version() != FORMAT_VERSION {
        return Err(corrupt(
            &state_path,
            format!(
                "format version {} (this build reads {FORMAT_VERSION})",
                state.format_version()
            ),
        ));
    }
    let mut contents = Vec::new();
    for f in state.files() {
        let bytes = read_checked(dir, f)?;
        contents.push((f.name.clone(), bytes));
    }
    Ok((state, contents))
}

pub(crate) fn take(
    contents: &mut Vec<(String, Vec<u8>)>,
    name: &str,
    dir: &Path,
) -> Result<Vec<u8>> {
    let i = contents
        .iter()
        .position(|(n, _)| n == name)
        .ok_or_else(|| corrupt(&dir.join(STATE_FILE), format!("it lists no {name}")))?;
    Ok(contents.swap_remove(i).1)
}

/// Only the actor of the checkpoint or policy folder `dir`, ready to act.
pub fn load_actor(dir: &Path) -> Result<InferenceActor> {
    Ok(load_policy(dir)?.0)
}

/// The actor of the checkpoint or policy folder `dir` and the settings it was trained with
/// (which say how it sees the observation).
pub fn load_policy(dir: &Path) -> Result<(InferenceActor, DsacConfig)> {
    let (state, mut contents) = read_state::<PolicyState>(dir)?;
    let bytes = take(&mut contents, "actor.bpk", dir)?;
    Ok((actor_from(&state, bytes, dir)?, state.config))
}

/// The actor of a policy held in memory (`state.json` text and `actor.bpk` bytes), e.g. the
/// one embedded in the binary; `origin` names it in errors.
pub fn load_actor_from_bytes(
    state_json: &str,
    actor_bpk: &[u8],
    origin: &Path,
) -> Result<InferenceActor> {
    Ok(load_policy_from_bytes(state_json, actor_bpk, origin)?.0)
}

/// [`load_policy`] from memory, as [`load_actor_from_bytes`].
pub fn load_policy_from_bytes(
    state_json: &str,
    actor_bpk: &[u8],
    origin: &Path,
) -> Result<(InferenceActor, DsacConfig)> {
    let state: PolicyState = parse_state(state_json, origin)?;
    let digest = state
        .files
        .iter()
        .find(|f| f.name == "actor.bpk")
        .ok_or_else(|| corrupt(origin, "it lists no actor.bpk"))?;
    if digest.fnv1a64 != format!("{:016x}", fnv1a64(actor_bpk)) {
        return Err(corrupt(origin, "actor.bpk does not match its hash"));
    }
    Ok((
        actor_from(&state, actor_bpk.to_vec(), origin)?,
        state.config,
    ))
}

fn actor_from(state: &PolicyState, bytes: Vec<u8>, dir: &Path) -> Result<InferenceActor> {
    let device = Device::flex();
    let mut actor = Actor::new(
        state.obs_dim,
        state.config.hidden,
        state.action_dim,
        &device,
    );
    load_network(&mut actor, bytes, &dir.join("actor.bpk"))?;
    Ok(InferenceActor::from_actor(&actor))
}
