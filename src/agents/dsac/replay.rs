//! The replay buffer all workers write into: bounded, oldest overwritten first.

use rand::RngExt;

use super::algorithm::Batch;
use crate::rng::SimRng;

/// One transition (observation vectors are the environment's, 45 floats by default).
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    pub obs: Vec<f32>,
    pub action: [f32; 2],
    pub reward: f32,
    pub next_obs: Vec<f32>,
    /// The episode terminated (a collision); a truncation is not a termination.
    pub done: bool,
}

/// A ring buffer of transitions, stored flat.
#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    done: Vec<f32>,
    len: usize,
    /// Where the next transition goes.
    head: usize,
    /// Transitions ever pushed.
    pushed: u64,
}

impl ReplayBuffer {
    /// Memory grows as transitions arrive, up to `capacity` of them.
    pub fn new(capacity: usize, obs_dim: usize) -> Self {
        ReplayBuffer {
            capacity: capacity.max(1),
            obs_dim,
            obs: Vec::new(),
            next_obs: Vec::new(),
            action: Vec::new(),
            reward: Vec::new(),
            done: Vec::new(),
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
        debug_assert_eq!(t.obs.len(), self.obs_dim);
        let d = self.obs_dim;
        if self.len < self.capacity {
            self.obs.extend_from_slice(&t.obs);
            self.next_obs.extend_from_slice(&t.next_obs);
            self.action.extend_from_slice(&t.action);
            self.reward.push(t.reward);
            self.done.push(t.done as u8 as f32);
            self.len += 1;
        } else {
            let i = self.head;
            self.obs[i * d..(i + 1) * d].copy_from_slice(&t.obs);
            self.next_obs[i * d..(i + 1) * d].copy_from_slice(&t.next_obs);
            self.action[i * 2..(i + 1) * 2].copy_from_slice(&t.action);
            self.reward[i] = t.reward;
            self.done[i] = t.done as u8 as f32;
        }
        self.head = (self.head + 1) % self.capacity;
        self.pushed += 1;
    }

    /// `size` transitions drawn uniformly with replacement.
    pub fn sample(&self, size: usize, rng: &mut SimRng) -> Batch {
        let d = self.obs_dim;
        let mut b = Batch {
            obs: Vec::with_capacity(size * d),
            action: Vec::with_capacity(size * 2),
            reward: Vec::with_capacity(size),
            next_obs: Vec::with_capacity(size * d),
            done: Vec::with_capacity(size),
        };
        if self.len == 0 {
            return b;
        }
        for _ in 0..size {
            let i = rng.random_range(0..self.len);
            b.obs.extend_from_slice(&self.obs[i * d..(i + 1) * d]);
            b.next_obs
                .extend_from_slice(&self.next_obs[i * d..(i + 1) * d]);
            b.action.extend_from_slice(&self.action[i * 2..(i + 1) * 2]);
            b.reward.push(self.reward[i]);
            b.done.push(self.done[i]);
        }
        b
    }
}
