//! Many environments of one scene and domain stepped in one call, across threads, into
//! caller-owned buffers: the engine under Python's native vector env (EnvPool's design: one
//! call per batch step, nothing per environment in the caller's language).
//!
//! Each environment is a [`SeededEnv`]: a [`MonitoringEnv`] that remembers its seed and how
//! many episodes it has played, so a reset without a new seed (Gymnasium's `reset()`, an
//! autoreset) plays the next episode of a reproducible sequence ([`rng::episode_seed`]). A
//! stand-alone env and env i of a vector env seeded with `seed + i` play the same episodes, bit
//! for bit, whatever the thread count.
//!
//! Actions come in normalised to [-1, 1]^2 ([`Action::from_unit`]), as a Gymnasium `Box` space
//! holds them. A non-finite action anywhere in the batch refuses the whole step, before any
//! env moves.
//!
//! The envs are cut into groups of up to 32 (a thread's share of them), and the vehicles of a
//! group live in one rapier tank ([`SharedTank`]), kept apart by collision groups: one rapier
//! step per substep moves them all ([`World::step_together`]), where each alone would pay the
//! step's fixed cost (the solver's set-up, most of a lone vehicle's substep) for itself. A
//! vehicle enters its tank at its episode's first step and leaves when the episode ends, so
//! each one's motion is the one a tank of its own gives, bit for bit (tested below against
//! stand-alone envs, with collisions and resets, in both domains and both autoreset modes).
//!
//! Autoreset follows Gymnasium's two modes ([`AutoReset`]): `NextStep` (an env whose episode
//! ended is reset by the next call, which ignores its action and returns its first
//! observation with reward 0) and `SameStep` (it is reset in the call where its episode ends:
//! the row holds the first observation of the next episode and the reset's info, and the
//! final observation and info go to the `final_*` buffers).

use std::str::FromStr;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use crate::error::{Error, Result};
use crate::physics::{Contact, SharedTank, Tank, VehicleParams, World};
use crate::rng;
use crate::scene::{Domain, Scene};
use crate::step_pool::StepPool;
use crate::task::{Action, MonitoringEnv, Observation, StepResult};
use crate::team::{TeamEnv, TeamStep};

/// When a vector env resets an env whose episode ended (Gymnasium's `AutoresetMode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AutoReset {
    NextStep,
    SameStep,
}

impl AutoReset {
    /// Gymnasium's name for the mode.
    pub fn as_str(self) -> &'static str {
        match self {
            AutoReset::NextStep => "next_step",
            AutoReset::SameStep => "same_step",
        }
    }
}

impl FromStr for AutoReset {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().replace('-', "_").as_str() {
            "next_step" => Ok(AutoReset::NextStep),
            "same_step" => Ok(AutoReset::SameStep),
            _ => Err(Error::Unknown {
                kind: "autoreset mode",
                name: s.into(),
                expected: "next_step, same_step".into(),
            }),
        }
    }
}

/// The code of a contact in [`InfoRows::contact`]: -1 none, -2 another vehicle (of a team),
/// 0 the floor, 1-4 the walls x-, x+, y-, y+, and 5 + i `obstacles[i]`.
pub fn contact_code(contact: Option<Contact>) -> i32 {
    match contact {
        None => -1,
        Some(Contact::Floor) => 0,
        Some(Contact::WallXMinus) => 1,
        Some(Contact::WallXPlus) => 2,
        Some(Contact::WallYMinus) => 3,
        Some(Contact::WallYPlus) => 4,
        Some(Contact::Obstacle(i)) => 5 + i as i32,
        Some(Contact::Vehicle) => -2,
    }
}

/// The seeds of an env's episodes: the first of a seed's sequence, then the next ones
/// ([`rng::episode_seed`]) on resets without a seed.
#[derive(Clone, Copy, Debug, Default)]
struct SeedSequence {
    base: u64,
    /// Index of the current episode since the seed was last set; None before the first reset.
    episode: Option<u64>,
    /// The current episode's seed.
    seed: u64,
}

impl SeedSequence {
    /// The seed of the next episode: with `Some(seed)` the first of that seed's sequence,
    /// with None the next one of the current sequence (an error before any seed was given).
    fn next(&mut self, seed: Option<u64>) -> Result<u64> {
        let episode = match (seed, self.episode) {
            (Some(s), _) => {
                self.base = s;
                0
            }
            (None, Some(e)) => e + 1,
            (None, None) => {
                return Err(Error::State(
                    "the first reset needs a seed (every episode is seeded)".into(),
                ));
            }
        };
        self.episode = Some(episode);
        self.seed = rng::episode_seed(self.base, episode);
        Ok(self.seed)
    }
}

/// An env that remembers its seed and episode count (see the module docs).
pub struct SeededEnv {
    env: MonitoringEnv,
    seeds: SeedSequence,
}

impl SeededEnv {
    pub fn new(env: MonitoringEnv) -> SeededEnv {
        SeededEnv {
            env,
            seeds: SeedSequence::default(),
        }
    }

    pub fn env(&self) -> &MonitoringEnv {
        &self.env
    }

    /// The seed the current episode was reset with (None before the first reset).
    pub fn episode_seed(&self) -> Option<u64> {
        self.seeds.episode.map(|_| self.seeds.seed)
    }

    /// Starts an episode: with `Some(seed)` the first of that seed's sequence, with None the
    /// next one of the current sequence (an error before any seed was given).
    pub fn reset(&mut self, seed: Option<u64>) -> Result<Observation> {
        let seed = self.seeds.next(seed)?;
        Ok(self.env.reset(seed))
    }

    /// One step with a normalised action in [-1, 1], 2 values or 3 in the 3-D task (see
    /// [`Action::from_unit_for`]).
    pub fn step_unit(&mut self, action: &[f32]) -> Result<StepResult> {
        let action = Action::from_unit_for(action, &self.env.scene().task)?;
        self.env.step(action)
    }
}

/// Per-env info of a step, `n` rows (`n * n_targets` for the per-target fields).
pub struct InfoRows<'a> {
    /// Each target's uncertainty after the step.
    pub sigma: &'a mut [f32],
    /// Resets of each target so far this episode.
    pub visit_count: &'a mut [u32],
    /// Whether each target was reset by this step.
    pub visited: &'a mut [bool],
    /// The target with the highest sigma.
    pub pursued: &'a mut [u32],
    pub collided: &'a mut [bool],
    /// The episode ended on the training-only near-miss margin (`task.near_miss_m`).
    pub near_miss: &'a mut [bool],
    /// What was touched ([`contact_code`]).
    pub contact: &'a mut [i32],
    /// A physics blow-up ended the episode (the message is in the env's last step).
    pub error: &'a mut [bool],
    pub action_clamped: &'a mut [bool],
    /// Control steps taken in the episode.
    pub step: &'a mut [u32],
    /// The row's action moved a vehicle in this call: false in a reset's rows (and a
    /// NEXT_STEP autoreset's), and in the rows of a team's vehicles whose episode ended while
    /// the team's goes on (their rows hold their last observation, reward 0, until the team
    /// resets). A learner leaves the inactive rows out.
    pub active: &'a mut [bool],
}

/// What [`VectorEnv::step`] and [`VectorEnv::reset`] write, `n` rows (`n * obs_len` for
/// observations).
pub struct StepRows<'a> {
    pub observations: &'a mut [f32],
    pub rewards: &'a mut [f32],
    pub terminated: &'a mut [bool],
    pub truncated: &'a mut [bool],
    pub info: InfoRows<'a>,
    /// An episode ended in this step (RecordEpisodeStatistics' `_episode` mask); then the
    /// three fields after it hold its return, length (steps) and wall time (s).
    pub episode_done: &'a mut [bool],
    pub episode_return: &'a mut [f64],
    pub episode_length: &'a mut [u32],
    pub episode_time_s: &'a mut [f64],
    /// SameStep only, where `episode_done`: the episode's last observation and info.
    pub final_observations: &'a mut [f32],
    pub final_info: InfoRows<'a>,
}

/// Owned buffers for [`StepRows`], for Rust callers and tests.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepBuffers {
    pub observations: Vec<f32>,
    pub rewards: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub info: InfoBuffers,
    pub episode_done: Vec<bool>,
    pub episode_return: Vec<f64>,
    pub episode_length: Vec<u32>,
    pub episode_time_s: Vec<f64>,
    pub final_observations: Vec<f32>,
    pub final_info: InfoBuffers,
}

/// Owned buffers for [`InfoRows`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct InfoBuffers {
    pub sigma: Vec<f32>,
    pub visit_count: Vec<u32>,
    pub visited: Vec<bool>,
    pub pursued: Vec<u32>,
    pub collided: Vec<bool>,
    pub near_miss: Vec<bool>,
    pub contact: Vec<i32>,
    pub error: Vec<bool>,
    pub action_clamped: Vec<bool>,
    pub step: Vec<u32>,
    pub active: Vec<bool>,
}

impl InfoBuffers {
    fn new(n: usize, targets: usize) -> Self {
        InfoBuffers {
            sigma: vec![0.0; n * targets],
            visit_count: vec![0; n * targets],
            visited: vec![false; n * targets],
            pursued: vec![0; n],
            collided: vec![false; n],
            near_miss: vec![false; n],
            contact: vec![-1; n],
            error: vec![false; n],
            action_clamped: vec![false; n],
            step: vec![0; n],
            active: vec![false; n],
        }
    }
    fn rows(&mut self) -> InfoRows<'_> {
        InfoRows {
            sigma: &mut self.sigma,
            visit_count: &mut self.visit_count,
            visited: &mut self.visited,
            pursued: &mut self.pursued,
            collided: &mut self.collided,
            near_miss: &mut self.near_miss,
            contact: &mut self.contact,
            error: &mut self.error,
            action_clamped: &mut self.action_clamped,
            step: &mut self.step,
            active: &mut self.active,
        }
    }
}

impl StepBuffers {
    /// Buffers sized for `env`.
    pub fn for_env(env: &VectorEnv) -> Self {
        let (n, o, t) = (env.len(), env.observation_len(), env.n_targets());
        StepBuffers {
            observations: vec![0.0; n * o],
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            info: InfoBuffers::new(n, t),
            episode_done: vec![false; n],
            episode_return: vec![0.0; n],
            episode_length: vec![0; n],
            episode_time_s: vec![0.0; n],
            final_observations: vec![0.0; n * o],
            final_info: InfoBuffers::new(n, t),
        }
    }

    pub fn rows(&mut self) -> StepRows<'_> {
        StepRows {
            observations: &mut self.observations,
            rewards: &mut self.rewards,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            info: self.info.rows(),
            episode_done: &mut self.episode_done,
            episode_return: &mut self.episode_return,
            episode_length: &mut self.episode_length,
            episode_time_s: &mut self.episode_time_s,
            final_observations: &mut self.final_observations,
            final_info: self.final_info.rows(),
        }
    }
}

/// Splits each slice at `mid` rows of `per_row` values.
fn split<'a, T>(s: &'a mut [T], mid: usize, per_row: usize) -> (&'a mut [T], &'a mut [T]) {
    s.split_at_mut(mid * per_row)
}

impl<'a> InfoRows<'a> {
    fn split_at(self, mid: usize, t: usize) -> (InfoRows<'a>, InfoRows<'a>) {
        let (sa, sb) = split(self.sigma, mid, t);
        let (va, vb) = split(self.visit_count, mid, t);
        let (da, db) = split(self.visited, mid, t);
        let (pa, pb) = split(self.pursued, mid, 1);
        let (ca, cb) = split(self.collided, mid, 1);
        let (na, nb) = split(self.near_miss, mid, 1);
        let (ka, kb) = split(self.contact, mid, 1);
        let (ea, eb) = split(self.error, mid, 1);
        let (aa, ab) = split(self.action_clamped, mid, 1);
        let (ta, tb) = split(self.step, mid, 1);
        let (active_a, active_b) = split(self.active, mid, 1);
        (
            InfoRows {
                sigma: sa,
                visit_count: va,
                visited: da,
                pursued: pa,
                collided: ca,
                near_miss: na,
                contact: ka,
                error: ea,
                action_clamped: aa,
                step: ta,
                active: active_a,
            },
            InfoRows {
                sigma: sb,
                visit_count: vb,
                visited: db,
                pursued: pb,
                collided: cb,
                near_miss: nb,
                contact: kb,
                error: eb,
                action_clamped: ab,
                step: tb,
                active: active_b,
            },
        )
    }

    /// Row `i` from the env's state and, after a step, the step's info.
    fn write(&mut self, i: usize, t: usize, env: &MonitoringEnv, step: Option<&StepResult>) {
        let (sigma, visits) = match (env.targets(), env.stats()) {
            (Some(targets), Some(stats)) => (&targets.sigma[..], &stats.visits[..]),
            _ => (&[][..], &[][..]),
        };
        for k in 0..t {
            self.sigma[i * t + k] = sigma.get(k).copied().unwrap_or(0.0);
            self.visit_count[i * t + k] = visits.get(k).copied().unwrap_or(0);
            self.visited[i * t + k] =
                step.is_some_and(|s| s.info.visits.iter().any(|v| v.target == k));
        }
        self.pursued[i] = env.targets().map_or(0, |ts| ts.pursued() as u32);
        self.collided[i] = step.is_some_and(|s| s.info.collided);
        self.near_miss[i] = step.is_some_and(|s| s.info.near_miss);
        self.contact[i] = contact_code(step.and_then(|s| s.info.contact));
        self.error[i] = step.is_some_and(|s| s.info.error.is_some());
        self.action_clamped[i] = step.is_some_and(|s| s.info.action_clamped);
        self.step[i] = env.stats().map_or(0, |s| s.steps);
        self.active[i] = step.is_some();
    }
}

impl<'a> StepRows<'a> {
    fn len(&self) -> usize {
        self.rewards.len()
    }

    fn split_at(self, mid: usize, o: usize, t: usize) -> (StepRows<'a>, StepRows<'a>) {
        let (oa, ob) = split(self.observations, mid, o);
        let (ra, rb) = split(self.rewards, mid, 1);
        let (ta, tb) = split(self.terminated, mid, 1);
        let (ua, ub) = split(self.truncated, mid, 1);
        let (ia, ib) = self.info.split_at(mid, t);
        let (da, db) = split(self.episode_done, mid, 1);
        let (era, erb) = split(self.episode_return, mid, 1);
        let (ela, elb) = split(self.episode_length, mid, 1);
        let (eta, etb) = split(self.episode_time_s, mid, 1);
        let (fa, fb) = split(self.final_observations, mid, o);
        let (fia, fib) = self.final_info.split_at(mid, t);
        (
            StepRows {
                observations: oa,
                rewards: ra,
                terminated: ta,
                truncated: ua,
                info: ia,
                episode_done: da,
                episode_return: era,
                episode_length: ela,
                episode_time_s: eta,
                final_observations: fa,
                final_info: fia,
            },
            StepRows {
                observations: ob,
                rewards: rb,
                terminated: tb,
                truncated: ub,
                info: ib,
                episode_done: db,
                episode_return: erb,
                episode_length: elb,
                episode_time_s: etb,
                final_observations: fb,
                final_info: fib,
            },
        )
    }
}

/// The most envs whose vehicles share one rapier tank. One rapier step's fixed cost is most of
/// a lone vehicle's substep, and a tank of 16 to 64 vehicles steps each for about a quarter of
/// it; beyond a few dozen the gain flattens while the tank's state outgrows the caches.
const MAX_GROUP: usize = 32;

/// The threads a step of `n_envs` uses: `threads`, but a few envs per thread at least (below
/// that a thread costs more than it saves).
fn active_threads(threads: usize, n_envs: usize) -> usize {
    threads.clamp(1, n_envs.div_ceil(4).max(1))
}

/// Envs per group (one tank, one block of work): each thread's share, up to [`MAX_GROUP`]. A
/// thread that falls behind then leaves a whole block to the others (a share of 32 envs, about
/// 0.4 ms of work, at most), which costs less than the smaller tanks that finer blocks would
/// need: against half-shares, 1.21x the steps/s at 16 envs on two threads and 1.04x at 64
/// (medians of 10 interleaved rounds, better in 9 of each).
fn group_size(n_envs: usize, threads: usize) -> usize {
    n_envs.div_ceil(threads).clamp(1, MAX_GROUP)
}

/// How many envs ahead a thread prefetches the state of (see [`crate::prefetch`]): two, so
/// that it arrives while the env in between steps (some 25 us each).
const PREFETCH_AHEAD: usize = 2;

/// The blocks `[front, back)` of one participant not yet taken, packed in one word so that
/// its owner (from the front) and the others (from the back) never take the same block. On a
/// cache line of its own.
#[repr(align(128))]
struct BlockRun(AtomicU64);

impl BlockRun {
    fn new(front: usize, back: usize) -> BlockRun {
        BlockRun(AtomicU64::new(((front as u64) << 32) | back as u64))
    }
    fn take_front(&self) -> Option<usize> {
        self.take(true)
    }
    fn take_back(&self) -> Option<usize> {
        self.take(false)
    }
    fn take(&self, front_end: bool) -> Option<usize> {
        let mut word = self.0.load(Ordering::Relaxed);
        loop {
            let (front, back) = (word >> 32, word & u32::MAX as u64);
            if front >= back {
                return None;
            }
            let (next, taken) = if front_end {
                (((front + 1) << 32) | back, front)
            } else {
                ((front << 32) | (back - 1), back - 1)
            };
            match self
                .0
                .compare_exchange_weak(word, next, Ordering::Relaxed, Ordering::Relaxed)
            {
                Ok(_) => return Some(taken as usize),
                Err(now) => word = now,
            }
        }
    }
}

/// One env of a vector env and its running episode.
struct Slot {
    env: SeededEnv,
    needs_reset: bool,
    episode_return: f64,
    episode_length: u32,
    episode_start: Instant,
}

impl Slot {
    /// Resets and writes row `i`'s observation, zero reward and flags, and the reset's info.
    fn reset_into(
        &mut self,
        seed: Option<u64>,
        i: usize,
        rows: &mut StepRows<'_>,
        o: usize,
        t: usize,
    ) -> Result<()> {
        let obs = self.env.reset(seed)?;
        rows.observations[i * o..(i + 1) * o].copy_from_slice(&obs.values);
        rows.rewards[i] = 0.0;
        rows.terminated[i] = false;
        rows.truncated[i] = false;
        rows.info.write(i, t, self.env.env(), None);
        self.needs_reset = false;
        self.episode_return = 0.0;
        self.episode_length = 0;
        self.episode_start = Instant::now();
        Ok(())
    }

    /// Writes a step's result to row `i`, and ends the episode (resetting under SAME_STEP)
    /// if the step did.
    fn record(
        &mut self,
        result: StepResult,
        mode: AutoReset,
        i: usize,
        rows: &mut StepRows<'_>,
        o: usize,
        t: usize,
    ) -> Result<()> {
        rows.observations[i * o..(i + 1) * o].copy_from_slice(&result.observation.values);
        rows.rewards[i] = result.reward;
        rows.terminated[i] = result.terminated;
        rows.truncated[i] = result.truncated;
        rows.info.write(i, t, self.env.env(), Some(&result));
        self.episode_return += result.reward as f64;
        self.episode_length += 1;
        if result.terminated || result.truncated {
            rows.episode_done[i] = true;
            rows.episode_return[i] = self.episode_return;
            rows.episode_length[i] = self.episode_length;
            rows.episode_time_s[i] = self.episode_start.elapsed().as_secs_f64();
            match mode {
                AutoReset::NextStep => self.needs_reset = true,
                AutoReset::SameStep => {
                    rows.final_observations[i * o..(i + 1) * o]
                        .copy_from_slice(&rows.observations[i * o..(i + 1) * o]);
                    rows.final_info.write(i, t, self.env.env(), Some(&result));
                    let (terminated, truncated, reward) =
                        (rows.terminated[i], rows.truncated[i], rows.rewards[i]);
                    self.reset_into(None, i, rows, o, t)?;
                    // The step's reward and flags stand (and its action moved the vehicle);
                    // the observation and info are the next episode's.
                    rows.terminated[i] = terminated;
                    rows.truncated[i] = truncated;
                    rows.info.active[i] = true;
                    rows.rewards[i] = reward;
                }
            }
        }
        Ok(())
    }
}

/// One step of a group of envs whose vehicles share `tank`: each env's action becomes its
/// set-point, one [`World::step_together`] moves all their vehicles, then each env finishes
/// its step (targets, reward, sensor, observation) and writes its row; an env whose episode
/// ended (under NEXT_STEP) resets instead. The results are those of [`SeededEnv::step_unit`]
/// on each env alone, bit for bit.
#[allow(clippy::too_many_arguments)]
fn step_group(
    slots: &mut [Slot],
    actions_unit: &[f32],
    tank: &SharedTank,
    mode: AutoReset,
    rows: &mut StepRows<'_>,
    o: usize,
    t: usize,
) -> Result<()> {
    let mut begun = Vec::with_capacity(slots.len());
    // Values per env's action (2, or 3 in the 3-D task).
    let a = actions_unit.len() / slots.len().max(1);
    for (i, slot) in slots.iter_mut().enumerate() {
        rows.episode_done[i] = false;
        if slot.needs_reset {
            slot.reset_into(None, i, rows, o, t)?;
            begun.push(None);
        } else {
            let task = &slot.env.env().scene().task;
            let action = Action::from_unit_for(&actions_unit[a * i..a * (i + 1)], task)?;
            begun.push(Some(slot.env.env.begin_advance(action)?));
        }
    }
    let substeps = match slots.first() {
        Some(slot) => slot.env.env().scene().task.physics_substeps,
        None => return Ok(()),
    };
    let mut worlds: Vec<_> = slots
        .iter_mut()
        .zip(&begun)
        .filter_map(|(slot, b)| {
            let (set_point, _) = (*b)?;
            Some((slot.env.env.world_mut()?, set_point))
        })
        .collect();
    let mut reports = World::step_together(tank, &mut worlds, substeps)?.into_iter();
    drop(worlds);
    for i in 0..slots.len() {
        if let Some(ahead) = slots.get(i + PREFETCH_AHEAD) {
            ahead.env.env().prefetch();
        }
        let Some((_, action_clamped)) = begun[i] else {
            continue;
        };
        let report = reports.next().expect("one report per world stepped");
        let result = slots[i].env.env.finish_step(report, action_clamped);
        slots[i].record(result, mode, i, rows, o, t)?;
    }
    Ok(())
}

/// A team of a vector env (`task.vehicles` > 1): its vehicles are consecutive rows, its
/// episodes a [`TeamEnv`]'s, seeded as a [`SeededEnv`]'s are.
struct TeamSlot {
    team: TeamEnv,
    seeds: SeedSequence,
    needs_reset: bool,
    /// Per member: its episode's return and length so far.
    episode_return: Vec<f64>,
    episode_length: Vec<u32>,
    episode_start: Instant,
}

impl TeamSlot {
    /// Resets the team and writes its rows `first..first + members` (each member's first
    /// observation, zero reward and flags, the reset's info).
    fn reset_into(
        &mut self,
        seed: Option<u64>,
        first: usize,
        rows: &mut StepRows<'_>,
        o: usize,
        t: usize,
    ) -> Result<()> {
        let seed = self.seeds.next(seed)?;
        let observations = self.team.reset(seed);
        for (k, obs) in observations.iter().enumerate() {
            let i = first + k;
            rows.observations[i * o..(i + 1) * o].copy_from_slice(&obs.values);
            rows.rewards[i] = 0.0;
            rows.terminated[i] = false;
            rows.truncated[i] = false;
            rows.info.write(i, t, self.member(k), None);
        }
        self.needs_reset = false;
        self.episode_return.fill(0.0);
        self.episode_length.fill(0);
        self.episode_start = Instant::now();
        Ok(())
    }

    fn member(&self, k: usize) -> &MonitoringEnv {
        self.team.member(k).expect("a member of the team")
    }

    /// Writes a team step's rows `first..`: each stepped member's result (its episode's end
    /// where it ended), the inactive members' last observation with reward 0; then, where the
    /// whole team's episode ended, resets it under SAME_STEP.
    fn record(
        &mut self,
        step: TeamStep,
        mode: AutoReset,
        first: usize,
        rows: &mut StepRows<'_>,
        o: usize,
        t: usize,
    ) -> Result<()> {
        for (k, result) in step.results.iter().enumerate() {
            let i = first + k;
            let Some(result) = result else {
                let last = self.member(k).last_observation();
                rows.observations[i * o..(i + 1) * o].copy_from_slice(&last.values);
                rows.rewards[i] = 0.0;
                rows.terminated[i] = false;
                rows.truncated[i] = false;
                rows.info.write(i, t, self.member(k), None);
                continue;
            };
            rows.observations[i * o..(i + 1) * o].copy_from_slice(&result.observation.values);
            rows.rewards[i] = result.reward;
            rows.terminated[i] = result.terminated;
            rows.truncated[i] = result.truncated;
            rows.info.write(i, t, self.member(k), Some(result));
            self.episode_return[k] += result.reward as f64;
            self.episode_length[k] += 1;
            if result.terminated || result.truncated {
                rows.episode_done[i] = true;
                rows.episode_return[i] = self.episode_return[k];
                rows.episode_length[i] = self.episode_length[k];
                rows.episode_time_s[i] = self.episode_start.elapsed().as_secs_f64();
                if mode == AutoReset::SameStep {
                    rows.final_observations[i * o..(i + 1) * o]
                        .copy_from_slice(&result.observation.values);
                    rows.final_info.write(i, t, self.member(k), Some(result));
                }
            }
        }
        if step.done {
            match mode {
                AutoReset::NextStep => self.needs_reset = true,
                AutoReset::SameStep => {
                    let n = step.results.len();
                    let kept: Vec<(bool, bool, f32, bool)> = (first..first + n)
                        .map(|i| {
                            (
                                rows.terminated[i],
                                rows.truncated[i],
                                rows.rewards[i],
                                rows.info.active[i],
                            )
                        })
                        .collect();
                    self.reset_into(None, first, rows, o, t)?;
                    // The step's reward and flags stand; the observations and info are the
                    // next episode's.
                    for (i, (terminated, truncated, reward, active)) in (first..).zip(kept) {
                        rows.terminated[i] = terminated;
                        rows.truncated[i] = truncated;
                        rows.rewards[i] = reward;
                        rows.info.active[i] = active;
                    }
                }
            }
        }
        Ok(())
    }
}

/// [`step_group`] for a group of teams (rows `m k..m (k + 1)` are team k's `m` vehicles): each
/// team's set-points, one [`World::step_together`] of every team's vehicles in the tank, then
/// each team finishes its step ([`TeamEnv::step`]'s, bit for bit) and writes its rows.
#[allow(clippy::too_many_arguments)]
fn step_team_group(
    teams: &mut [TeamSlot],
    actions_unit: &[f32],
    tank: &SharedTank,
    mode: AutoReset,
    rows: &mut StepRows<'_>,
    o: usize,
    t: usize,
) -> Result<()> {
    let Some(first) = teams.first() else {
        return Ok(());
    };
    let m = first.team.len();
    let task = first.team.scene().task.clone();
    let a = task.action_len();
    let mut stepped = Vec::with_capacity(teams.len());
    for (u, slot) in teams.iter_mut().enumerate() {
        for k in 0..m {
            rows.episode_done[u * m + k] = false;
        }
        if slot.needs_reset {
            slot.reset_into(None, u * m, rows, o, t)?;
            stepped.push(false);
            continue;
        }
        let actions = (0..m)
            .map(|k| {
                let i = u * m + k;
                Action::from_unit_for(&actions_unit[a * i..a * (i + 1)], &task)
            })
            .collect::<Result<Vec<_>>>()?;
        slot.team.begin_step(&actions)?;
        stepped.push(true);
    }
    let mut worlds: Vec<_> = teams
        .iter_mut()
        .zip(&stepped)
        .filter(|(_, s)| **s)
        .flat_map(|(slot, _)| slot.team.worlds_to_step())
        .collect();
    let mut reports = World::step_together(tank, &mut worlds, task.physics_substeps)?.into_iter();
    drop(worlds);
    for (u, slot) in teams.iter_mut().enumerate() {
        if stepped[u] {
            let step = slot.team.finish_step(&mut reports);
            slot.record(step, mode, u * m, rows, o, t)?;
        }
    }
    Ok(())
}

/// A vector env's envs: one vehicle each, or teams of `task.vehicles` (see [`VectorEnv`]).
enum Units {
    Single(Vec<Slot>),
    Teams(Vec<TeamSlot>),
}

/// Runs `f(units, rows_of_block, first_row, tank)` for every group of `units` (one block of
/// work each, the units whose vehicles share `tank`; a unit is `rows_per_unit` rows). Each
/// thread (the caller and the workers) owns a contiguous run of blocks and, when done with
/// it, takes what is left of the others' from their back ends: a thread that wakes late or is
/// descheduled for a while (a VM's vCPU often is) leaves its blocks to the others instead of
/// holding up the whole call. Each unit writes only its own rows, so which thread steps it
/// changes nothing in the results. The first error (by row) wins.
#[allow(clippy::too_many_arguments)]
fn parallel<T, F>(
    pool: Option<&mut StepPool>,
    threads: usize,
    tanks: &[SharedTank],
    units: &mut [T],
    group: usize,
    rows_per_unit: usize,
    rows: StepRows<'_>,
    (o, t): (usize, usize),
    f: F,
) -> Result<()>
where
    T: Send,
    F: Fn(&mut [T], &mut StepRows<'_>, usize, &SharedTank) -> Result<()> + Sync,
{
    let mut blocks = Vec::with_capacity(tanks.len());
    let mut rest_units: &mut [T] = units;
    let mut rest_rows = rows;
    let mut first = 0;
    while !rest_units.is_empty() {
        let take = group.min(rest_units.len());
        let (u, u_rest) = rest_units.split_at_mut(take);
        let (r, r_rest) = rest_rows.split_at(take * rows_per_unit, o, t);
        // The block's work until a thread takes it, then its result.
        blocks.push(Mutex::new((Some((u, r, first)), Ok(()))));
        rest_units = u_rest;
        rest_rows = r_rest;
        first += take * rows_per_unit;
    }
    let run_block = |k: usize| {
        let mut cell = blocks[k].lock().unwrap_or_else(|e| e.into_inner());
        if let Some((u, mut r, first)) = cell.0.take() {
            cell.1 = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                f(u, &mut r, first, &tanks[k])
            }))
            .unwrap_or_else(|_| Err(Error::State("a vector env worker thread panicked".into())));
        }
    };
    let Some(pool) = pool.filter(|_| threads > 1) else {
        (0..blocks.len()).for_each(run_block);
        return blocks
            .into_iter()
            .map(|m| m.into_inner().unwrap_or_else(|e| e.into_inner()).1)
            .collect();
    };
    // Each participant (the caller first) owns a contiguous run of blocks and takes them
    // from its front; one whose run is done takes from the back of another's. So each
    // thread writes its own stretch of the output rows (two threads writing rows side by
    // side would fight over the cache lines that hold both), and where the runs meet, as
    // a late or descheduled worker leaves its run to the others, the blocks are still
    // small.
    let participants = pool.participants();
    let runs: Vec<BlockRun> = (0..participants)
        .map(|p| {
            BlockRun::new(
                p * blocks.len() / participants,
                (p + 1) * blocks.len() / participants,
            )
        })
        .collect();
    let take_blocks = |participant: usize| {
        let own = &runs[participant % participants];
        while let Some(k) = own.take_front() {
            run_block(k);
        }
        for other in 1..participants {
            let theirs = &runs[(participant + other) % participants];
            while let Some(k) = theirs.take_back() {
                run_block(k);
            }
        }
    };
    pool.run(&take_blocks);
    blocks
        .into_iter()
        .map(|m| m.into_inner().unwrap_or_else(|e| e.into_inner()).1)
        .collect()
}

/// `n` envs of one scene and domain, stepped together (see the module docs).
///
/// With `task.vehicles = m > 1` the envs are teams ([`TeamEnv`]): `n` (a multiple of `m`)
/// rows, rows `m k..m (k + 1)` the vehicles of team k, which share its targets and touch each
/// other (and no other team's vehicles: the teams of a tank have their own collision groups).
/// A team's episode is seeded by its first row's seed. A vehicle whose episode ends while its
/// team's goes on (it collided) reports its end as a single env's row does; its row is then
/// inactive (`info.active` false, its last observation, reward 0) until the team's episode
/// ends and the team resets (all its rows at once, by the autoreset mode). Each team plays
/// what a [`TeamEnv`] of its seed plays, bit for bit.
pub struct VectorEnv {
    units: Units,
    /// Rows per unit: 1, or the team's vehicles.
    rows_per_unit: usize,
    rows: usize,
    /// Units `g * group_size ..` have their vehicles in `tanks[g]`; a group is one block of
    /// work, stepped by one thread.
    tanks: Vec<SharedTank>,
    group_size: usize,
    autoreset: AutoReset,
    threads: usize,
    /// `threads - 1` workers kept for the env's life (None for one thread).
    pool: Option<StepPool>,
    observation_len: usize,
    action_len: usize,
    n_targets: usize,
}

impl VectorEnv {
    /// `threads` = 0: one per core. `n_envs` counts rows (vehicles; a multiple of a team's
    /// vehicles).
    pub fn new(
        scene: &Scene,
        domain: Domain,
        vehicle: &VehicleParams,
        n_envs: usize,
        autoreset: AutoReset,
        threads: usize,
    ) -> Result<VectorEnv> {
        if n_envs == 0 {
            return Err(Error::State(
                "a vector environment needs at least one env (num_envs >= 1)".into(),
            ));
        }
        let threads = if threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            threads
        };
        let m = (scene.task.vehicles as usize).max(1);
        if n_envs % m != 0 {
            return Err(Error::invalid(
                &scene.name,
                "task.vehicles",
                format!(
                    "{n_envs} envs are not whole teams of {m} vehicles (num_envs must be a multiple of {m})"
                ),
            ));
        }
        let n_units = n_envs / m;
        let dt_s = scene.task.physics_dt_s();
        let (units, group_size, observation_len, action_len) = if m == 1 {
            let group_size = group_size(n_envs, active_threads(threads, n_envs));
            let first = MonitoringEnv::new(scene.clone(), domain, vehicle.clone());
            let tanks: Vec<SharedTank> = (0..n_envs.div_ceil(group_size))
                .map(|_| Tank::shared(scene, dt_s))
                .collect();
            let slots: Vec<Slot> = (0..n_envs)
                .map(|i| Slot {
                    env: SeededEnv::new(first.fresh_twin_in(tanks[i / group_size].clone())),
                    needs_reset: false,
                    episode_return: 0.0,
                    episode_length: 0,
                    episode_start: Instant::now(),
                })
                .collect();
            let (o, a) = (first.observation_len(), first.action_len());
            (Units::Single(slots), (group_size, tanks), o, a)
        } else {
            // Whole teams per group: a thread's share of the rows, up to MAX_GROUP rows and
            // as many teams as a tank keeps apart.
            let share = group_size(n_envs, active_threads(threads, n_envs));
            let group = (share / m)
                .clamp(1, (MAX_GROUP / m).max(1))
                .min(crate::physics::MAX_TEAMS_PER_TANK as usize);
            let tanks: Vec<SharedTank> = (0..n_units.div_ceil(group))
                .map(|_| Tank::shared(scene, dt_s))
                .collect();
            let domains = vec![domain; m];
            let teams = (0..n_units)
                .map(|u| {
                    let team = TeamEnv::in_tank(
                        scene.clone(),
                        &domains,
                        vehicle.clone(),
                        tanks[u / group].clone(),
                        (u % group) as u8,
                    )?;
                    Ok(TeamSlot {
                        team,
                        seeds: SeedSequence::default(),
                        needs_reset: false,
                        episode_return: vec![0.0; m],
                        episode_length: vec![0; m],
                        episode_start: Instant::now(),
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            let (o, a) = (teams[0].team.observation_len(), teams[0].team.action_len());
            (Units::Teams(teams), (group, tanks), o, a)
        };
        let (group_size, tanks) = group_size;
        let pool = if threads > 1 {
            Some(
                // The calling thread takes blocks too (see `parallel`).
                StepPool::new(threads - 1, "huauv-vector").map_err(|e| {
                    Error::State(format!("cannot start {threads} worker threads: {e}"))
                })?,
            )
        } else {
            None
        };
        Ok(VectorEnv {
            units,
            rows_per_unit: m,
            rows: n_envs,
            observation_len,
            action_len,
            n_targets: scene.targets.count,
            tanks,
            group_size,
            autoreset,
            threads,
            pool,
        })
    }

    pub fn len(&self) -> usize {
        self.rows
    }
    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }
    /// Vehicles per team (1: single-vehicle envs).
    pub fn vehicles_per_team(&self) -> usize {
        self.rows_per_unit
    }
    pub fn observation_len(&self) -> usize {
        self.observation_len
    }
    pub fn n_targets(&self) -> usize {
        self.n_targets
    }
    /// Values per env's action: 2, or 3 in the 3-D task.
    pub fn action_len(&self) -> usize {
        self.action_len
    }
    pub fn autoreset(&self) -> AutoReset {
        self.autoreset
    }
    pub fn threads(&self) -> usize {
        self.threads
    }
    /// Env `i` (for its scene, its bounds, its last episode's statistics): in a vector env of
    /// teams, the vehicle of row `i`.
    pub fn env(&self, i: usize) -> Option<&MonitoringEnv> {
        match &self.units {
            Units::Single(slots) => slots.get(i).map(|s| s.env.env()),
            Units::Teams(teams) => teams
                .get(i / self.rows_per_unit)?
                .team
                .member(i % self.rows_per_unit),
        }
    }

    /// Team `k` of a vector env of teams (None otherwise), for its statistics.
    pub fn team(&self, k: usize) -> Option<&TeamEnv> {
        match &self.units {
            Units::Single(_) => None,
            Units::Teams(teams) => teams.get(k).map(|t| &t.team),
        }
    }

    /// Resets every env: env i with `seeds[i]`, or with None to its next episode (a team with
    /// its first row's). Writes the observations and the resets' info; the other fields are
    /// zeroed.
    pub fn reset(&mut self, seeds: &[Option<u64>], rows: StepRows<'_>) -> Result<()> {
        self.check_rows(&rows)?;
        if seeds.len() != self.rows {
            return Err(Error::State(format!(
                "reset: {} seeds for {} envs",
                seeds.len(),
                self.rows
            )));
        }
        let (o, t) = (self.observation_len, self.n_targets);
        let m = self.rows_per_unit;
        let threads = self.active_threads();
        match &mut self.units {
            Units::Single(slots) => parallel(
                self.pool.as_mut(),
                threads,
                &self.tanks,
                slots,
                self.group_size,
                1,
                rows,
                (o, t),
                |slots, rows, first, _| {
                    for (i, slot) in slots.iter_mut().enumerate() {
                        rows.episode_done[i] = false;
                        slot.reset_into(seeds[first + i], i, rows, o, t)?;
                    }
                    Ok(())
                },
            ),
            Units::Teams(teams) => parallel(
                self.pool.as_mut(),
                threads,
                &self.tanks,
                teams,
                self.group_size,
                m,
                rows,
                (o, t),
                |teams, rows, first, _| {
                    for (u, team) in teams.iter_mut().enumerate() {
                        for k in 0..m {
                            rows.episode_done[u * m + k] = false;
                        }
                        team.reset_into(seeds[first + u * m], u * m, rows, o, t)?;
                    }
                    Ok(())
                },
            ),
        }
    }

    /// Steps every env with its row of `actions_unit` (`n * action_len` values in [-1, 1];
    /// values outside are clamped by the env, which flags it; a non-finite value refuses the
    /// whole step before any env moves).
    pub fn step(&mut self, actions_unit: &[f32], rows: StepRows<'_>) -> Result<()> {
        self.check_rows(&rows)?;
        let (n, a) = (self.rows, self.action_len);
        if actions_unit.len() != a * n {
            return Err(Error::State(format!(
                "step: {} action values for {n} envs (expected shape ({n}, {a}))",
                actions_unit.len()
            )));
        }
        if let Some(k) = actions_unit.iter().position(|a| !a.is_finite()) {
            return Err(Error::Action(format!(
                "non-finite action {} for env {} (component {}); nothing was simulated",
                actions_unit[k],
                k / a,
                k % a
            )));
        }
        let never_reset = match &self.units {
            Units::Single(slots) => slots.iter().position(|s| s.env.seeds.episode.is_none()),
            Units::Teams(teams) => teams
                .iter()
                .position(|t| t.seeds.episode.is_none())
                .map(|u| u * self.rows_per_unit),
        };
        if let Some(i) = never_reset {
            return Err(Error::State(format!(
                "step called before reset (env {i} has never been reset)"
            )));
        }
        let (o, t, mode) = (self.observation_len, self.n_targets, self.autoreset);
        let threads = self.active_threads();
        let m = self.rows_per_unit;
        match &mut self.units {
            Units::Single(slots) => parallel(
                self.pool.as_mut(),
                threads,
                &self.tanks,
                slots,
                self.group_size,
                1,
                rows,
                (o, t),
                |slots, rows, first, tank| {
                    let actions = &actions_unit[a * first..a * (first + slots.len())];
                    step_group(slots, actions, tank, mode, rows, o, t)
                },
            ),
            Units::Teams(teams) => parallel(
                self.pool.as_mut(),
                threads,
                &self.tanks,
                teams,
                self.group_size,
                m,
                rows,
                (o, t),
                |teams, rows, first, tank| {
                    let actions = &actions_unit[a * first..a * (first + m * teams.len())];
                    step_team_group(teams, actions, tank, mode, rows, o, t)
                },
            ),
        }
    }

    fn check_rows(&self, rows: &StepRows<'_>) -> Result<()> {
        let (n, o, t) = (self.rows, self.observation_len, self.n_targets);
        let ok = rows.len() == n
            && rows.observations.len() == n * o
            && rows.final_observations.len() == n * o
            && [
                rows.terminated.len(),
                rows.truncated.len(),
                rows.episode_done.len(),
            ]
            .iter()
            .all(|l| *l == n)
            && rows.episode_return.len() == n
            && rows.episode_length.len() == n
            && rows.episode_time_s.len() == n
            && [&rows.info, &rows.final_info].iter().all(|info| {
                info.sigma.len() == n * t
                    && info.visit_count.len() == n * t
                    && info.visited.len() == n * t
                    && [info.pursued.len(), info.step.len()]
                        .iter()
                        .all(|l| *l == n)
                    && [
                        info.collided.len(),
                        info.error.len(),
                        info.action_clamped.len(),
                    ]
                    .iter()
                    .all(|l| *l == n)
                    && info.contact.len() == n
                    && info.active.len() == n
            });
        if ok {
            Ok(())
        } else {
            Err(Error::State(format!(
                "the output buffers are not sized for {n} envs with {o} observation values and {t} targets"
            )))
        }
    }

    /// The threads a step uses: `threads`, but a few envs per thread at least (below that a
    /// thread costs more than it saves).
    pub fn active_threads(&self) -> usize {
        active_threads(self.threads, self.rows)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> Scene {
        let mut s = Scene::builtin("env2").unwrap();
        s.task.horizon_steps = 40;
        s
    }

    /// Steps `n` stand-alone envs with the same actions as the vector env and compares.
    fn compare(mode: AutoReset, threads: usize, domain: Domain) {
        // 13 envs: one group of 13 on one thread, groups of 7 and 6 on two, of 5, 5 and 3 on
        // three.
        let (n, steps) = (13, 300);
        // Long enough episodes for the vehicles to reach the walls and obstacles.
        let mut scene = scene();
        scene.task.horizon_steps = 150;
        let vehicle = VehicleParams::builtin();
        let mut venv = VectorEnv::new(&scene, domain, &vehicle, n, mode, threads).unwrap();
        let mut buf = StepBuffers::for_env(&venv);
        let seeds: Vec<Option<u64>> = (0..n as u64).map(|i| Some(100 + i)).collect();
        venv.reset(&seeds, buf.rows()).unwrap();
        let mut singles: Vec<SeededEnv> = (0..n)
            .map(|_| SeededEnv::new(MonitoringEnv::new(scene.clone(), domain, vehicle.clone())))
            .collect();
        let o = venv.observation_len();
        let mut pending_reset = vec![false; n];
        for (i, s) in singles.iter_mut().enumerate() {
            let obs = s.reset(Some(100 + i as u64)).unwrap();
            assert_eq!(obs.values, buf.observations[i * o..(i + 1) * o]);
        }
        let (mut ends, mut collisions) = (0, 0);
        for k in 0..steps {
            // Mostly full ahead, so that vehicles reach the walls and obstacles.
            let actions: Vec<f32> = (0..2 * n)
                .map(|j| {
                    if j % 2 == 0 && (k + j) % 5 != 0 {
                        1.0
                    } else {
                        ((k * 7 + j * 13) % 17) as f32 / 8.0 - 1.0
                    }
                })
                .collect();
            venv.step(&actions, buf.rows()).unwrap();
            for (i, s) in singles.iter_mut().enumerate() {
                let row = &buf.observations[i * o..(i + 1) * o];
                if pending_reset[i] {
                    let obs = s.reset(None).unwrap();
                    assert_eq!(obs.values, row, "env {i} step {k}: next-step reset");
                    assert_eq!(buf.rewards[i], 0.0);
                    pending_reset[i] = false;
                    continue;
                }
                let r = s.step_unit(&actions[2 * i..2 * i + 2]).unwrap();
                assert_eq!(r.reward, buf.rewards[i], "env {i} step {k}");
                collisions += r.info.collided as usize;
                assert_eq!(r.terminated, buf.terminated[i]);
                assert_eq!(r.truncated, buf.truncated[i]);
                if r.terminated || r.truncated {
                    ends += 1;
                    assert!(buf.episode_done[i]);
                    match mode {
                        AutoReset::NextStep => {
                            assert_eq!(r.observation.values, row);
                            pending_reset[i] = true;
                        }
                        AutoReset::SameStep => {
                            assert_eq!(
                                r.observation.values,
                                buf.final_observations[i * o..(i + 1) * o]
                            );
                            let obs = s.reset(None).unwrap();
                            assert_eq!(obs.values, row);
                        }
                    }
                } else {
                    assert!(!buf.episode_done[i]);
                    assert_eq!(r.observation.values, row, "env {i} step {k}");
                }
            }
        }
        assert!(ends >= n, "every env ended an episode or more ({ends})");
        assert!(
            collisions >= 3,
            "vehicles hit walls and obstacles ({collisions})"
        );
    }

    #[test]
    fn vector_env_equals_single_envs_in_both_modes_both_domains_and_any_thread_count() {
        for domain in [Domain::Air, Domain::Water] {
            for mode in [AutoReset::NextStep, AutoReset::SameStep] {
                for threads in [1, 2, 3] {
                    compare(mode, threads, domain);
                }
            }
        }
    }

    #[test]
    fn a_nan_action_refuses_the_whole_step() {
        let scene = scene();
        let mut venv = VectorEnv::new(
            &scene,
            Domain::Water,
            &VehicleParams::builtin(),
            3,
            AutoReset::NextStep,
            2,
        )
        .unwrap();
        let mut buf = StepBuffers::for_env(&venv);
        venv.reset(&[Some(1), Some(2), Some(3)], buf.rows())
            .unwrap();
        let before = buf.clone();
        let err = venv
            .step(&[0.0, 0.0, 0.5, f32::NAN, 0.0, 0.0], buf.rows())
            .unwrap_err();
        assert!(err.to_string().contains("env 1"), "{err}");
        assert_eq!(buf, before);
        for i in 0..3 {
            assert_eq!(venv.env(i).unwrap().stats().unwrap().steps, 0);
        }
        assert!(venv.step(&[0.0; 4], buf.rows()).is_err(), "wrong length");
    }

    #[test]
    fn observations_stay_within_their_bounds() {
        let scene = scene();
        let mut venv = VectorEnv::new(
            &scene,
            Domain::Air,
            &VehicleParams::builtin(),
            4,
            AutoReset::SameStep,
            1,
        )
        .unwrap();
        let (low, high) = venv.env(0).unwrap().observation_bounds();
        let mut buf = StepBuffers::for_env(&venv);
        venv.reset(&[Some(5), Some(6), Some(7), Some(8)], buf.rows())
            .unwrap();
        let o = venv.observation_len();
        for k in 0..200 {
            let a: Vec<f32> = (0..8)
                .map(|j| if (k + j) % 3 == 0 { 1.0 } else { -0.3 })
                .collect();
            venv.step(&a, buf.rows()).unwrap();
            for (j, v) in buf.observations.iter().enumerate() {
                let (k, l, h) = (j % o, low[j % o], high[j % o]);
                assert!(*v >= l && *v <= h, "value {k} = {v} outside [{l}, {h}]");
            }
        }
    }
}
