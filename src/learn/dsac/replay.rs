//! The replay buffer all workers write into: bounded, oldest overwritten first.

use rand::RngExt;

use super::algorithm::Batch;
use crate::rng::SimRng;

/// One transition (observation vectors are the environment's, 45 floats by default).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Transition {
    pub obs: Vec<f32>,
    pub action: [f32; 2],
    pub reward: f32,
    pub next_obs: Vec<f32>,
    /// The episode terminated (a collision); a truncation is not a termination.
    pub done: bool,
    /// Training through the guard: the guard's command (normalised) where it overrode the
    /// network's, None where it let the command through (the target of
    /// [`DsacConfig::guard_imitation`](crate::agents::dsac::DsacConfig::guard_imitation)).
    #[serde(default)]
    pub guard_command: Option<[f32; 2]>,
}

/// A ring buffer of transitions, stored flat.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    /// Values per action: 2, or 3 in the 3-D task.
    action_dim: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    done: Vec<f32>,
    /// 1 where the guard overrode the network's command, 0 elsewhere.
    guard_acted: Vec<f32>,
    /// Two per transition: the guard's command where it acted, 0 elsewhere.
    guard_command: Vec<f32>,
    len: usize,
    /// Where the next transition goes.
    head: usize,
    /// Transitions ever pushed.
    pushed: u64,
}

impl ReplayBuffer {
    /// Memory grows as transitions arrive, up to `capacity` of them.
    pub fn new(capacity: usize, obs_dim: usize) -> Self {
        ReplayBuffer::with_action_dim(capacity, obs_dim, 2)
    }

    /// [`ReplayBuffer::new`] for actions of `action_dim` values (3 in the 3-D task).
    pub fn with_action_dim(capacity: usize, obs_dim: usize, action_dim: usize) -> Self {
        ReplayBuffer {
            capacity: capacity.max(1),
            obs_dim,
            action_dim,
            obs: Vec::new(),
            next_obs: Vec::new(),
            action: Vec::new(),
            reward: Vec::new(),
            done: Vec::new(),
            guard_acted: Vec::new(),
            guard_command: Vec::new(),
            len: 0,
            head: 0,
            pushed: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    pub fn pushed(&self) -> u64 {
        self.pushed
    }

    pub fn push(&mut self, t: &Transition) {
        self.push_row(
            &t.obs,
            &t.action,
            t.reward,
            &t.next_obs,
            t.done,
            t.guard_command,
        );
    }

    /// [`Self::push`] from borrowed parts (a vector env's rows, without a `Transition` per
    /// step); `action` holds the buffer's `action_dim` values.
    pub fn push_row(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        done: bool,
        guard_command: Option<[f32; 2]>,
    ) {
        debug_assert_eq!(obs.len(), self.obs_dim);
        debug_assert_eq!(action.len(), self.action_dim);
        let (d, a) = (self.obs_dim, self.action_dim);
        if self.len < self.capacity {
            self.obs.extend_from_slice(obs);
            self.next_obs.extend_from_slice(next_obs);
            self.action.extend_from_slice(action);
            self.reward.push(reward);
            self.done.push(done as u8 as f32);
            self.guard_acted.push(guard_command.is_some() as u8 as f32);
            self.guard_command
                .extend_from_slice(&guard_command.unwrap_or_default());
            self.len += 1;
        } else {
            let i = self.head;
            self.obs[i * d..(i + 1) * d].copy_from_slice(obs);
            self.next_obs[i * d..(i + 1) * d].copy_from_slice(next_obs);
            self.action[i * a..(i + 1) * a].copy_from_slice(action);
            self.reward[i] = reward;
            self.done[i] = done as u8 as f32;
            self.guard_acted[i] = guard_command.is_some() as u8 as f32;
            self.guard_command[i * 2..(i + 1) * 2]
                .copy_from_slice(&guard_command.unwrap_or_default());
        }
        self.head = (self.head + 1) % self.capacity;
        self.pushed += 1;
    }

    /// `size` transitions drawn uniformly with replacement.
    pub fn sample(&self, size: usize, rng: &mut SimRng) -> Batch {
        let (d, a) = (self.obs_dim, self.action_dim);
        let mut b = Batch {
            obs: Vec::with_capacity(size * d),
            action: Vec::with_capacity(size * a),
            reward: Vec::with_capacity(size),
            next_obs: Vec::with_capacity(size * d),
            done: Vec::with_capacity(size),
            guard_acted: Vec::with_capacity(size),
            guard_command: Vec::with_capacity(size * 2),
        };
        if self.len == 0 {
            return b;
        }
        for _ in 0..size {
            let i = rng.random_range(0..self.len);
            b.obs.extend_from_slice(&self.obs[i * d..(i + 1) * d]);
            b.next_obs
                .extend_from_slice(&self.next_obs[i * d..(i + 1) * d]);
            b.action.extend_from_slice(&self.action[i * a..(i + 1) * a]);
            b.reward.push(self.reward[i]);
            b.done.push(self.done[i]);
            b.guard_acted.push(self.guard_acted[i]);
            b.guard_command
                .extend_from_slice(&self.guard_command[i * 2..(i + 1) * 2]);
        }
        b
    }
}

/// The first bytes of a saved buffer (`replay.bin` in a checkpoint).
const REPLAY_MAGIC: &[u8; 8] = b"HUAUVRB2";
/// A buffer saved before the guard's commands were kept (read with none).
const REPLAY_MAGIC_V1: &[u8; 8] = b"HUAUVRB1";
/// A buffer of actions other than 2 values long: the header ends with `action_dim`.
const REPLAY_MAGIC_V3: &[u8; 8] = b"HUAUVRB3";

impl ReplayBuffer {
    /// The buffer as bytes: a header (magic, capacity, obs_dim, len, head, pushed as u64 LE,
    /// then action_dim where it is not 2, under its own magic), then the stored observations, next observations, actions, rewards, done flags, the
    /// guard's flags and its commands as f32 LE. A run resumed from it samples the same transitions it would
    /// have sampled.
    pub fn to_bytes(&self) -> Vec<u8> {
        let floats = self.obs.len()
            + self.next_obs.len()
            + self.action.len()
            + 3 * self.len
            + self.guard_command.len();
        let mut out = Vec::with_capacity(8 + 6 * 8 + 4 * floats);
        let two = self.action_dim == 2;
        out.extend_from_slice(if two { REPLAY_MAGIC } else { REPLAY_MAGIC_V3 });
        for v in [
            self.capacity as u64,
            self.obs_dim as u64,
            self.len as u64,
            self.head as u64,
            self.pushed,
        ] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        if !two {
            out.extend_from_slice(&(self.action_dim as u64).to_le_bytes());
        }
        for part in [
            &self.obs,
            &self.next_obs,
            &self.action,
            &self.reward,
            &self.done,
            &self.guard_acted,
            &self.guard_command,
        ] {
            for x in part.iter() {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
        out
    }

    /// Reads [`ReplayBuffer::to_bytes`]; the error says what does not fit.
    pub fn from_bytes(bytes: &[u8]) -> std::result::Result<ReplayBuffer, String> {
        let magic = bytes.get(..8).unwrap_or_default();
        let v3 = magic == REPLAY_MAGIC_V3;
        let header = 8 + if v3 { 6 } else { 5 } * 8;
        if bytes.len() < header || (magic != REPLAY_MAGIC && magic != REPLAY_MAGIC_V1 && !v3) {
            return Err("not a replay buffer (bad magic or too short)".into());
        }
        let with_guard = magic != REPLAY_MAGIC_V1;
        let word = |i: usize| {
            let at = 8 + 8 * i;
            u64::from_le_bytes(bytes[at..at + 8].try_into().expect("8 bytes"))
        };
        let (capacity, obs_dim, len, head, pushed) = (word(0), word(1), word(2), word(3), word(4));
        let action_dim = if v3 { word(5) } else { 2 };
        if capacity == 0
            || len > capacity
            || head >= capacity
            || pushed < len
            || obs_dim == 0
            || !(1..=8).contains(&action_dim)
        {
            return Err(format!(
                "inconsistent header: capacity {capacity}, obs_dim {obs_dim}, len {len}, head {head}, pushed {pushed}, action_dim {action_dim}"
            ));
        }
        let (len_u, d, a) = (len as usize, obs_dim as usize, action_dim as usize);
        let per_transition = 2 * d + a + 2 + if with_guard { 3 } else { 0 };
        let floats = len_u
            .checked_mul(per_transition)
            .ok_or("the header's sizes overflow")?;
        if bytes.len() != header + 4 * floats {
            return Err(format!(
                "{} bytes, the header's sizes need {}",
                bytes.len(),
                header + 4 * floats
            ));
        }
        let mut at = header;
        let mut read = |n: usize| -> Vec<f32> {
            let v = bytes[at..at + 4 * n]
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect();
            at += 4 * n;
            v
        };
        Ok(ReplayBuffer {
            capacity: capacity as usize,
            obs_dim: d,
            action_dim: a,
            obs: read(len_u * d),
            next_obs: read(len_u * d),
            action: read(len_u * a),
            reward: read(len_u),
            done: read(len_u),
            guard_acted: if with_guard {
                read(len_u)
            } else {
                vec![0.0; len_u]
            },
            guard_command: if with_guard {
                read(len_u * 2)
            } else {
                vec![0.0; len_u * 2]
            },
            len: len_u,
            head: head as usize,
            pushed,
        })
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
}
