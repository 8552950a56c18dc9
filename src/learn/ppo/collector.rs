//! PPO's collector: a block of the run's envs (a [`Envs`] of envs `first_env..first_env +
//! envs`), acting with the actor's and the critic's weights of one iteration and filling a
//! [`Rollout`] of its envs, with the critic's values at truncations and after the last step
//! (GAE's bootstrap). The learner's side ([`super::run::PpoRun`]) takes the collectors'
//! rollouts, scales their rewards, and updates. `huauv train --algo ppo` runs one collector of
//! all the envs in its own process; the Python package's Ray trainer runs several, each in a
//! Ray actor, and sends weights and rollouts between them as bytes
//! ([`ActingWeights::to_bytes`], [`CollectedRollout::to_bytes`]).
//!
//! A collector of envs `a..b` is what envs `a..b` of the one-process run are, bit for bit: each
//! env plays the same episodes in a vector env of any size, its episodes' seeds are those of
//! its index in the run, and each step draws the whole run's action noise, in env order, and
//! uses its envs' share of it (a few thousand normal draws a step, against milliseconds of
//! physics), so the noise an env sees does not depend on how the envs are split.

use std::ops::Range;
use std::time::Instant;

use burn::prelude::*;
use rand::RngExt;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use super::{ActerNets, PpoConfig, Rollout, ValueNet, log_prob_of, policy_settings, stream_key};
use crate::agents::dsac::NetworkInput;
use crate::agents::dsac::nets::Actor;
use crate::agents::frame_stack::FrameStack;
use crate::agents::range_memory::RangeMemory;
use crate::error::{Error, Result};
use crate::learn::dsac::checkpoint::network_bytes;
use crate::learn::vector_envs::Envs;
use crate::physics::VehicleParams;
use crate::rng::SimRng;
use crate::scene::{Domain, Scene};

/// What a collector is built from: the run's scenes, domain, vehicle and settings, its block
/// of the run's envs, and the iteration the run starts at (its streams are keyed by it, as a
/// resumed run's are).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CollectorSpec {
    pub scenes: Vec<Scene>,
    pub domain: Domain,
    pub vehicle: VehicleParams,
    pub config: PpoConfig,
    pub first_env: usize,
    pub envs: usize,
    pub start_iteration: u64,
}

impl CollectorSpec {
    /// The spec of each of `collectors` collectors, in env order: the run's envs cut into
    /// equal blocks (equal, so that a batch of any `collectors` rollouts in async mode is one
    /// rollout's worth of envs), or why they do not cut evenly.
    pub fn blocks(
        scenes: &[Scene],
        domain: Domain,
        vehicle: &VehicleParams,
        config: &PpoConfig,
        start_iteration: u64,
        collectors: usize,
    ) -> Result<Vec<CollectorSpec>> {
        let per = collector_envs(config, collectors)?;
        Ok((0..collectors)
            .map(|c| CollectorSpec {
                scenes: scenes.to_vec(),
                domain,
                vehicle: vehicle.clone(),
                config: config.clone(),
                first_env: c * per,
                envs: per,
                start_iteration,
            })
            .collect())
    }

    fn range(&self) -> Range<usize> {
        self.first_env..self.first_env + self.envs
    }
}

/// Envs per collector of `collectors` collectors, or why the run's envs do not split evenly.
pub fn collector_envs(config: &PpoConfig, collectors: usize) -> Result<usize> {
    if collectors == 0 || config.envs % collectors != 0 {
        return Err(Error::Invalid {
            origin: "ppo".into(),
            field: "collectors".into(),
            message: format!(
                "{collectors} collectors do not split the run's {} envs evenly (give a divisor of envs)",
                config.envs
            ),
        });
    }
    Ok(config.envs / collectors)
}

/// An episode that ended in a rollout: the step it ended at, its env (the run's index), its
/// (unscaled) return and whether it ended in a collision or on the training-only near-miss
/// margin (`task.near_miss_m`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeEnd {
    pub step: u32,
    pub env: u32,
    pub episode_return: f64,
    pub collided: bool,
    pub near_miss: bool,
}

/// One collector's rollout of its envs (rewards as the task gave them; the learner scales
/// them), the iteration whose weights acted, its episodes and its time.
#[derive(Debug, Default, PartialEq)]
pub struct CollectedRollout {
    pub first_env: usize,
    /// The iteration whose actor and critic acted (the learner's `iterations` when it
    /// published them): older than the learner's newest in async mode, a stale rollout.
    pub actor_iteration: u64,
    pub rollout: Rollout,
    pub episodes: Vec<EpisodeEnd>,
    /// Steps charged a near miss (`task.near_miss_m`): the episodes that ended on the margin,
    /// or with `near_miss_ends = false` each entry into it.
    pub near_miss_charges: u64,
    /// Wall time (s) stepping the envs, and in network calls.
    pub env_s: f64,
    pub inference_s: f64,
}

/// The acting networks of one iteration as the learner sends them to its collectors.
pub struct ActingWeights {
    pub iteration: u64,
    pub obs_dim: usize,
    /// Values per action (3 in the 3-D task).
    pub action_dim: usize,
    pub hidden: usize,
    /// Burn's records of the actor and the critic.
    pub actor: Vec<u8>,
    pub critic: Vec<u8>,
}

// 02: with the action's length (the 3-D task's climb).
const WEIGHTS_MAGIC: &[u8; 8] = b"HUPPOW02";
// 04: with the steps charged a near miss.
const ROLLOUT_MAGIC: &[u8; 8] = b"HUPPOR04";

impl ActingWeights {
    pub(super) fn of(learner: &super::PpoLearner, iteration: u64) -> Result<ActingWeights> {
        Ok(ActingWeights {
            iteration,
            obs_dim: learner.obs_dim,
            action_dim: learner.action_dim,
            hidden: learner.config.hidden,
            actor: network_bytes(&learner.actor, "the actor")?,
            critic: network_bytes(&learner.critic, "the critic")?,
        })
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let mut w = Writer(Vec::with_capacity(
            self.actor.len() + self.critic.len() + 64,
        ));
        w.0.extend_from_slice(WEIGHTS_MAGIC);
        w.u64(self.iteration);
        w.u64(self.obs_dim as u64);
        w.u64(self.action_dim as u64);
        w.u64(self.hidden as u64);
        w.blob(&self.actor);
        w.blob(&self.critic);
        w.0
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<ActingWeights> {
        let mut r = Reader::new(bytes, WEIGHTS_MAGIC, "PPO weights")?;
        let weights = ActingWeights {
            iteration: r.u64()?,
            obs_dim: r.u64()? as usize,
            action_dim: r.u64()? as usize,
            hidden: r.u64()? as usize,
            actor: r.blob()?.to_vec(),
            critic: r.blob()?.to_vec(),
        };
        r.end()?;
        if !(2..=3).contains(&weights.action_dim) {
            return Err(r.bad("its action length is not 2 or 3"));
        }
        Ok(weights)
    }

    /// The networks to act with, on the plain device.
    pub fn nets(&self) -> Result<ActerNets> {
        let device = Device::flex();
        let mut actor = Actor::new(self.obs_dim, self.hidden, self.action_dim, &device);
        let mut critic = ValueNet::new(self.obs_dim, self.hidden, &device);
        let at = std::path::Path::new("PPO weights");
        crate::agents::dsac::policy_file::load_network(
            &mut actor,
            self.actor.clone(),
            &at.join("actor"),
        )?;
        crate::agents::dsac::policy_file::load_network(
            &mut critic,
            self.critic.clone(),
            &at.join("critic"),
        )?;
        Ok(ActerNets {
            actor,
            critic,
            device,
        })
    }
}

/// A block of the run's envs and the state a rollout leaves for the next: the envs' current
/// inputs and the action noise's stream.
pub struct PpoCollector {
    envs: Envs,
    first_env: usize,
    /// The run's envs: each step draws all their noise.
    run_envs: usize,
    rollout_steps: usize,
    input: NetworkInput,
    obs_dim: usize,
    /// Values per action (3 in the 3-D task).
    action_len: usize,
    noise: SimRng,
    /// The networks' current inputs, every env's (stacked, with `observation_frames`).
    current: Vec<f32>,
    /// With `observation_frames` above 1: each env's last inputs, and one step's frames.
    frames: Option<(FrameStack, Vec<f32>)>,
    /// With `range_memory_s`: each env's memory of its episode's range returns.
    memories: Option<Vec<RangeMemory>>,
    actions: Vec<f32>,
}

impl PpoCollector {
    pub fn new(spec: &CollectorSpec) -> Result<PpoCollector> {
        let cfg = &spec.config;
        cfg.validate("ppo collector")?;
        let mut envs = Envs::block(
            &spec.scenes,
            spec.domain,
            &spec.vehicle,
            &cfg.env_settings(),
            spec.range(),
        )?;
        let settings = policy_settings(cfg);
        let input = envs.shape_of().input_for(NetworkInput::of(&settings));
        let frame_len = input.input_len(envs.observation_len, envs.n_targets);
        let obs_dim = cfg.observation_frames * frame_len;
        let action_len = envs.action_len;
        // Every env's first episode from the seed, its index in the run and the iteration
        // the run starts at: a resumed run is reproducible from its checkpoint.
        let key = stream_key(cfg.seed, spec.start_iteration);
        let seeds: Vec<Option<u64>> = spec
            .range()
            .map(|i| Some(crate::rng::mix64(key ^ crate::rng::mix64(i as u64 ^ 0x990))))
            .collect();
        envs.reset(&seeds)?;
        let mut frames = (cfg.observation_frames > 1).then(|| {
            (
                FrameStack::new(cfg.observation_frames, frame_len, spec.envs),
                Vec::with_capacity(spec.envs * frame_len),
            )
        });
        if settings.range_memory_s > 0.0 && envs.vertical {
            return Err(Error::invalid(
                "ppo",
                "range_memory_s",
                "a range memory acts in the 2-D task only (the policy would refuse the 3-D task)",
            ));
        }
        let mut memories = (settings.range_memory_s > 0.0)
            .then(|| envs.range_memories(settings.range_memory_s, settings.range_memory_reach_m));
        let mut current = Vec::with_capacity(spec.envs * obs_dim);
        let every_env_fresh = vec![true; spec.envs];
        current_inputs(
            &envs,
            &input,
            (frames.as_mut(), memories.as_deref_mut()),
            &every_env_fresh,
            &mut current,
        );
        Ok(PpoCollector {
            envs,
            first_env: spec.first_env,
            run_envs: cfg.envs,
            rollout_steps: cfg.rollout_steps,
            input,
            obs_dim,
            action_len,
            noise: crate::rng::stream(key, "ppo/actions"),
            current,
            frames,
            memories,
            actions: vec![0.0; action_len * spec.envs],
        })
    }

    /// The networks' input length.
    pub fn input_len(&self) -> usize {
        self.obs_dim
    }

    /// One rollout of `rollout_steps` steps of every env, acting with `nets`, the weights of
    /// iteration `actor_iteration`.
    pub fn collect(&mut self, nets: &ActerNets, actor_iteration: u64) -> Result<CollectedRollout> {
        let n = self.envs.len();
        let (d, a) = (self.obs_dim, self.action_len);
        let own = a * self.first_env..a * (self.first_env + n);
        let mut out = CollectedRollout {
            first_env: self.first_env,
            actor_iteration,
            ..Default::default()
        };
        let rollout = &mut out.rollout;
        rollout.clear(n);
        let mut eps = vec![0.0f32; a * self.run_envs];
        for step in 0..self.rollout_steps {
            let clock = Instant::now();
            let acted = nets.act(&self.current, n);
            for e in eps.iter_mut() {
                *e = self.noise.sample(StandardNormal);
            }
            let own_eps = &eps[own.clone()];
            let mut pre = [0.0f32; 3];
            for i in 0..n {
                let row = i * a..(i + 1) * a;
                for k in 0..a {
                    pre[k] =
                        acted.mean[i * a + k] + acted.log_std[i * a + k].exp() * own_eps[i * a + k];
                    self.actions[i * a + k] = pre[k].tanh();
                }
                let pre = &pre[..a];
                let lp = log_prob_of(&acted.mean[row.clone()], &acted.log_std[row], pre);
                rollout.pre_tanh.extend_from_slice(pre);
                rollout.log_probs.push(lp);
            }
            rollout.inputs.extend_from_slice(&self.current);
            rollout.values.extend_from_slice(&acted.values);
            out.inference_s += clock.elapsed().as_secs_f64();

            let clock = Instant::now();
            self.envs.step(&self.actions)?;
            out.env_s += clock.elapsed().as_secs_f64();

            let clock = Instant::now();
            let mut cut_off = Vec::new();
            let mut fresh = vec![false; n];
            for i in 0..n {
                let (rows, j) = self.envs.row(i);
                let ended = rows.terminated[j] || rows.truncated[j];
                let reward = rows.rewards[j];
                if !reward.is_finite() {
                    return Err(Error::State(format!(
                        "ppo: env {} gave a non-finite reward ({reward}) in iteration {actor_iteration}",
                        self.first_env + i
                    )));
                }
                rollout.rewards.push(reward);
                rollout.ended.push(ended);
                rollout.inactive.push(!rows.info.active[j]);
                rollout.end_values.push(0.0);
                // The env was reset after this step: its next input starts a new episode.
                fresh[i] = rows.episode_done[j];
                let info = if rows.episode_done[j] {
                    &rows.final_info
                } else {
                    &rows.info
                };
                out.near_miss_charges += info.near_miss[j] as u64;
                if rows.truncated[j] && !rows.terminated[j] {
                    cut_off.push(i);
                }
                if rows.episode_done[j] {
                    out.episodes.push(EpisodeEnd {
                        step: step as u32,
                        env: (self.first_env + i) as u32,
                        episode_return: rows.episode_return[j],
                        collided: rows.final_info.collided[j],
                        near_miss: rows.final_info.near_miss[j],
                    });
                }
            }
            if !cut_off.is_empty() {
                let obs_len = self.envs.observation_len;
                let mut finals = Vec::with_capacity(cut_off.len() * d);
                let mut frame = Vec::new();
                for &i in &cut_off {
                    let (rows, j) = self.envs.row(i);
                    frame.clear();
                    // The episode's own memory, left as it is for the reset below to forget.
                    let mut memory = self.memories.as_ref().map(|m| m[i].clone());
                    self.envs.network_inputs(
                        i,
                        &rows.final_observations[j * obs_len..(j + 1) * obs_len],
                        &self.input,
                        memory.as_mut().map(std::slice::from_mut),
                        &mut frame,
                    );
                    // The last observation over the episode's last inputs (the stack still
                    // holds them: it takes the next episode's first input below).
                    match &self.frames {
                        Some((stack, _)) => stack.peek(i, &frame, &mut finals),
                        None => finals.extend_from_slice(&frame),
                    }
                }
                let values = nets.values(&finals, cut_off.len());
                let base = rollout.end_values.len() - n;
                for (&i, v) in cut_off.iter().zip(values) {
                    rollout.end_values[base + i] = v;
                }
            }
            current_inputs(
                &self.envs,
                &self.input,
                (self.frames.as_mut(), self.memories.as_deref_mut()),
                &fresh,
                &mut self.current,
            );
            out.inference_s += clock.elapsed().as_secs_f64();
        }
        let clock = Instant::now();
        out.rollout.last_values = nets.values(&self.current, n);
        out.inference_s += clock.elapsed().as_secs_f64();
        Ok(out)
    }
}

/// Every env's network input into `out`: its own step's, or with `frames` its stack, and
/// with `memories` its sectors filled from its memory; the envs marked `fresh` (an
/// episode's first step) start their stack and memory anew.
fn current_inputs(
    envs: &Envs,
    input: &NetworkInput,
    (frames, mut memories): (
        Option<&mut (FrameStack, Vec<f32>)>,
        Option<&mut [RangeMemory]>,
    ),
    fresh: &[bool],
    out: &mut Vec<f32>,
) {
    if let Some(memories) = memories.as_deref_mut() {
        for (memory, _) in memories.iter_mut().zip(fresh).filter(|(_, f)| **f) {
            memory.reset();
        }
    }
    let Some((stack, step)) = frames else {
        envs.current_inputs(input, memories, out);
        return;
    };
    envs.current_inputs(input, memories, step);
    let frame_len = step.len() / fresh.len().max(1);
    out.clear();
    for (i, frame) in step.chunks_exact(frame_len).enumerate() {
        stack.push(i, frame, fresh[i]);
        out.extend_from_slice(stack.row(i));
    }
}

impl CollectedRollout {
    /// Adds `extra` to the reward of each step on which an episode ended in a collision or a
    /// near miss (the collision penalty's ramp, `PpoConfig::collision_reward_final`).
    pub fn add_to_collision_rewards(&mut self, extra: f32) {
        if extra == 0.0 {
            return;
        }
        let envs = self.rollout.envs;
        for e in self.episodes.iter().filter(|e| e.collided || e.near_miss) {
            let k = e.step as usize * envs + (e.env as usize - self.first_env);
            self.rollout.rewards[k] += extra;
        }
    }

    /// Little-endian: a magic, the counts, then each array whole (f32s; each step's flags as a
    /// byte, bit 0 ended and bit 1 inactive; the episodes as step, env, return, and a byte: bit 0
    /// collided, bit 1 near miss).
    pub fn to_bytes(&self) -> Vec<u8> {
        let r = &self.rollout;
        let mut w = Writer(Vec::with_capacity(
            64 + 4 * (r.inputs.len() + r.pre_tanh.len() + 5 * r.rewards.len()),
        ));
        w.0.extend_from_slice(ROLLOUT_MAGIC);
        let steps = r.rewards.len() / r.envs.max(1);
        let d = r.inputs.len() / r.rewards.len().max(1);
        let a = r.pre_tanh.len() / r.rewards.len().max(1);
        for v in [
            self.first_env as u64,
            r.envs as u64,
            steps as u64,
            d as u64,
            a as u64,
            self.actor_iteration,
            self.episodes.len() as u64,
        ] {
            w.u64(v);
        }
        w.f64(self.env_s);
        w.f64(self.inference_s);
        w.u64(self.near_miss_charges);
        for array in [
            &r.inputs,
            &r.pre_tanh,
            &r.log_probs,
            &r.values,
            &r.rewards,
            &r.end_values,
            &r.last_values,
        ] {
            w.f32s(array);
        }
        // Bit 0: the episode ended; bit 1: the row was inactive.
        w.0.extend(
            r.ended
                .iter()
                .zip(&r.inactive)
                .map(|(&e, &i)| e as u8 | (i as u8) << 1),
        );
        for e in &self.episodes {
            w.0.extend_from_slice(&e.step.to_le_bytes());
            w.0.extend_from_slice(&e.env.to_le_bytes());
            w.f64(e.episode_return);
            w.0.push(e.collided as u8 | (e.near_miss as u8) << 1);
        }
        w.0
    }

    /// The rollout [`CollectedRollout::to_bytes`] wrote, or why these bytes are not one.
    pub fn from_bytes(bytes: &[u8]) -> Result<CollectedRollout> {
        let mut r = Reader::new(bytes, ROLLOUT_MAGIC, "a PPO rollout")?;
        let first_env = r.u64()? as usize;
        let envs = r.u64()? as usize;
        let steps = r.u64()? as usize;
        let d = r.u64()? as usize;
        let a = r.u64()? as usize;
        if !(2..=3).contains(&a) {
            return Err(r.bad("its action length is not 2 or 3"));
        }
        let actor_iteration = r.u64()?;
        let episodes = r.u64()? as usize;
        let env_s = r.f64()?;
        let inference_s = r.f64()?;
        let near_miss_charges = r.u64()?;
        let (Some(k), Some(kd)) = (
            envs.checked_mul(steps),
            envs.checked_mul(steps).and_then(|k| k.checked_mul(d)),
        ) else {
            return Err(r.bad("its counts overflow"));
        };
        let mut rollout = Rollout {
            envs,
            inputs: r.f32s(kd)?,
            pre_tanh: r.f32s(a * k)?,
            log_probs: r.f32s(k)?,
            values: r.f32s(k)?,
            rewards: r.f32s(k)?,
            end_values: r.f32s(k)?,
            last_values: r.f32s(envs)?,
            ended: Vec::new(),
            inactive: Vec::new(),
        };
        let flags = r.take(k)?;
        if flags.iter().any(|&b| b > 3) {
            return Err(r.bad("a step's flags are not 0 to 3"));
        }
        rollout.ended = flags.iter().map(|&b| b & 1 != 0).collect();
        rollout.inactive = flags.iter().map(|&b| b & 2 != 0).collect();
        let mut ends = Vec::with_capacity(episodes.min(k));
        for _ in 0..episodes {
            let step = u32::from_le_bytes(r.array()?);
            let env = u32::from_le_bytes(r.array()?);
            let episode_return = r.f64()?;
            let end = r.take(1)?[0];
            if end > 3 {
                return Err(r.bad("an episode's end flags are not 0 to 3"));
            }
            ends.push(EpisodeEnd {
                step,
                env,
                episode_return,
                collided: end & 1 != 0,
                near_miss: end & 2 != 0,
            });
        }
        r.end()?;
        Ok(CollectedRollout {
            first_env,
            actor_iteration,
            rollout,
            episodes: ends,
            near_miss_charges,
            env_s,
            inference_s,
        })
    }
}

struct Writer(Vec<u8>);

impl Writer {
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f32s(&mut self, v: &[f32]) {
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }
    fn blob(&mut self, v: &[u8]) {
        self.u64(v.len() as u64);
        self.0.extend_from_slice(v);
    }
}

/// Reads what a [`Writer`] wrote, refusing truncated or foreign bytes by name.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
    what: &'static str,
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8], magic: &[u8; 8], what: &'static str) -> Result<Reader<'a>> {
        let r = Reader {
            bytes,
            at: magic.len(),
            what,
        };
        if bytes.get(..magic.len()) != Some(magic.as_slice()) {
            return Err(r.bad("they do not start with its magic"));
        }
        Ok(r)
    }

    fn bad(&self, why: &str) -> Error {
        Error::State(format!(
            "{} bytes are not one ({} bytes): {why}",
            self.what,
            self.bytes.len()
        ))
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.bytes.len())
            .ok_or_else(|| self.bad("they end early"))?;
        let out = &self.bytes[self.at..end];
        self.at = end;
        Ok(out)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N]> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }

    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.array()?))
    }

    fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_le_bytes(self.array()?))
    }

    fn f32s(&mut self, n: usize) -> Result<Vec<f32>> {
        let Some(len) = n.checked_mul(4) else {
            return Err(self.bad("its counts overflow"));
        };
        let bytes = self.take(len)?;
        Ok(bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    fn blob(&mut self) -> Result<&'a [u8]> {
        let n = self.u64()? as usize;
        self.take(n)
    }

    fn end(&self) -> Result<()> {
        if self.at != self.bytes.len() {
            return Err(self.bad("bytes are left over after it"));
        }
        Ok(())
    }
}
