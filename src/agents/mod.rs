//! Policies: everything that turns an observation into an action. Every controller (idle,
//! random, pursuit, Bug2 and DSAC) reads the same [`Observation`] the learned policy gets.

pub mod bug2;
pub mod dsac;
pub mod frame_stack;
pub mod guard;
pub mod oracle;
pub mod pursuit;
pub mod range_memory;
pub mod safety;
pub mod team;

use rand::RngExt;

use crate::error::{Error, Result};
use crate::physics::vehicle::VehicleParams;
use crate::rng::{self, SimRng};
use crate::scene::{Scene, TaskConfig};
use crate::task::{Action, MonitoringEnv, Observation};

/// A controller for the monitoring task.
pub trait Policy: Send {
    /// Short name, as given on the command line.
    fn name(&self) -> &str;
    /// Called at the start of each episode with the episode's seed.
    fn reset(&mut self, _seed: u64) {}
    /// Readies the policy for episodes in `scene` with `vehicle`, or refuses a scene it cannot
    /// drive (a learned policy checks its input size). The safety layer of Bug2 and the guard
    /// takes the tank's size and the vehicle's footprint from here. The runners call it before
    /// an episode's first step; a policy built by name and never prepared assumes the paper's
    /// 10 m x 10 m tank and the shipped vehicle.
    fn prepare(&mut self, _scene: &Scene, _vehicle: &VehicleParams) -> Result<()> {
        Ok(())
    }
    /// The action for this observation.
    fn act(&mut self, observation: &Observation) -> Action;
    /// The action, for a policy allowed to read the simulator's ground truth (true target
    /// positions and future paths, the scene). Only reference policies such as the oracle
    /// override this; every other policy sees just the observation. The runners call this.
    fn act_privileged(&mut self, observation: &Observation, _env: &MonitoringEnv) -> Action {
        self.act(observation)
    }
}

/// A controller that acts for many environments in one call: a batched network, or a
/// callable from another language (Python's `huauv.evaluate` hands it any function from an
/// observation batch to an action batch), so the call's overhead is paid once per step, not
/// once per environment.
pub trait BatchPolicy: Send {
    /// Name, as the results record it.
    fn name(&self) -> &str;
    /// Actions for `observations` (`rows` rows of `obs_len` values each, row-major), written
    /// into `actions_unit` (`rows` rows of the task's action length: 2, or 3 in the 3-D task),
    /// normalised to [-1, 1] as in [`Action::from_unit_for`].
    fn act_batch(
        &mut self,
        observations: &[f32],
        obs_len: usize,
        actions_unit: &mut [f32],
    ) -> Result<()>;
}

/// A [`BatchPolicy`] acting for one environment at a time, as a [`Policy`] (to rerun one
/// trial). A failure of the batch policy idles the vehicle and is kept in `error`.
pub struct SingleRow<'a> {
    pub policy: &'a mut dyn BatchPolicy,
    /// The task acted in (its bounds and its action's length).
    pub task: &'a crate::scene::TaskConfig,
    pub error: Option<Error>,
}

impl Policy for SingleRow<'_> {
    fn name(&self) -> &str {
        self.policy.name()
    }
    fn act(&mut self, observation: &Observation) -> Action {
        let mut a = [0.0f32; 3];
        let a = &mut a[..self.task.action_len()];
        if self.error.is_some() {
            return Action::IDLE;
        }
        match self
            .policy
            .act_batch(&observation.values, observation.values.len(), a)
        {
            Ok(()) if a.iter().all(|v| v.is_finite()) => {
                match Action::from_unit_for(a, self.task) {
                    Ok(action) => action,
                    Err(e) => {
                        self.error = Some(e);
                        Action::IDLE
                    }
                }
            }
            Ok(()) => {
                self.error = Some(Error::Action(format!(
                    "policy {} returned a non-finite action {a:?}",
                    self.policy.name()
                )));
                Action::IDLE
            }
            Err(e) => {
                self.error = Some(e);
                Action::IDLE
            }
        }
    }
}

/// Holds still: zero speed, zero yaw rate (the controller still holds height and level).
#[derive(Clone, Debug, Default)]
pub struct IdlePolicy;

impl Policy for IdlePolicy {
    fn name(&self) -> &str {
        "idle"
    }
    fn act(&mut self, _observation: &Observation) -> Action {
        Action::IDLE
    }
}

/// Per metre of height to go, the climb asked for (1/s): a proportional dive or climb that
/// reaches the target's height in a few seconds without overshooting it.
const CLIMB_GAIN_PER_S: f32 = 0.8;

/// The 3-D task's dive-and-surface manoeuvre for the planar policies (Bug2, pursuit, the
/// oracle): climb at the rate that takes the vehicle to the height of the target it goes for,
/// read from the observation's relative heights, within the task's climb bound; nothing in
/// the 2-D task. The policy plans in the floor plane as before and changes height on the way.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VerticalPursuit {
    common_max_range_m: f32,
    /// 0 in the 2-D task.
    climb_max_m_s: f32,
}

impl VerticalPursuit {
    pub fn for_task(task: &TaskConfig) -> Self {
        VerticalPursuit {
            common_max_range_m: task.common_max_range_m,
            climb_max_m_s: task.climb_bound_m_s(),
        }
    }

    /// The climb (m/s) towards target `target`'s height; 0 in the 2-D task, for an
    /// observation with no vertical block, or for a target with no height.
    pub fn climb_m_s(&self, observation: &Observation, target: usize) -> f32 {
        let block = observation.vertical();
        let Some(dz) = block.get(Observation::VERTICAL_VEHICLE_LEN + target) else {
            return 0.0;
        };
        let dz_m = dz * self.common_max_range_m;
        if !dz_m.is_finite() {
            return 0.0;
        }
        (CLIMB_GAIN_PER_S * dz_m).clamp(-self.climb_max_m_s, self.climb_max_m_s)
    }
}

/// Uniform random set-points within the action bounds, seeded per episode.
#[derive(Clone, Debug)]
pub struct RandomPolicy {
    v_max_m_s: f32,
    w_max_rad_s: f32,
    /// The 3-D task's climb bound (m/s); 0 in the 2-D task, where no climb is drawn.
    climb_max_m_s: f32,
    rng: SimRng,
}

impl RandomPolicy {
    pub fn new(task: &TaskConfig) -> Self {
        RandomPolicy {
            v_max_m_s: task.v_max_m_s,
            w_max_rad_s: task.w_max_rad_s,
            climb_max_m_s: task.climb_bound_m_s(),
            rng: rng::stream(0, "policy/random"),
        }
    }
}

impl Policy for RandomPolicy {
    fn name(&self) -> &str {
        "random"
    }
    fn reset(&mut self, seed: u64) {
        self.rng = rng::stream(seed, "policy/random");
    }
    fn act(&mut self, _observation: &Observation) -> Action {
        Action {
            v_m_s: self.rng.random_range(0.0..=self.v_max_m_s),
            w_rad_s: self.rng.random_range(-self.w_max_rad_s..=self.w_max_rad_s),
            // Drawn only in the 3-D task: the 2-D task's draws stay as they were.
            climb_m_s: if self.climb_max_m_s > 0.0 {
                self.rng
                    .random_range(-self.climb_max_m_s..=self.climb_max_m_s)
            } else {
                0.0
            },
        }
    }
}

/// Names accepted by [`policy_by_name`].
pub const POLICY_NAMES: &[&str] = &[
    "idle",
    "random",
    "bug2",
    "oracle",
    "oracle-pursued",
    "pursuit",
    "distilled",
    "distilled-bare",
    "rl",
    "dsac:PATH",
    "distilled-sampled",
    "dsac-sampled:PATH",
    "ppo:PATH",
    "ppo-sampled:PATH",
    "guarded:NAME",
];

/// Names that still work but are old, with the names they stand for now: the shipped networks
/// are DAgger students of a teacher, named for how they were made.
pub const OLD_POLICY_NAMES: &[(&str, &str)] = &[
    ("dsac", "distilled"),
    ("dsac-bare", "distilled-bare"),
    ("dsac-sampled", "distilled-sampled"),
];

/// The current name of `name`: itself unless it is an old name.
pub fn renamed_policy(name: &str) -> &str {
    OLD_POLICY_NAMES
        .iter()
        .find(|(old, _)| *old == name)
        .map_or(name, |(_, new)| new)
}

/// [`renamed_policy`], saying once per process that an old name was used.
pub fn current_policy_name(name: &str) -> &str {
    let Some(&(old, new)) = OLD_POLICY_NAMES.iter().find(|(old, _)| *old == name) else {
        return name;
    };
    static SAID: std::sync::Mutex<Vec<&str>> = std::sync::Mutex::new(Vec::new());
    let mut said = SAID.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if !said.contains(&old) {
        said.push(old);
        eprintln!(
            "note: `{old}` is the old name of `{new}` (a network distilled from a teacher, not \
             learned by DSAC); it still works"
        );
    }
    new
}

/// A policy from its command-line name.
pub fn policy_by_name(name: &str, task: &TaskConfig) -> Result<Box<dyn Policy>> {
    if let Some(policy) = dsac_by_name(name, task)? {
        if policy.trained_guarded() {
            note_unguarded(name);
        }
        return Ok(Box::new(policy));
    }
    match name {
        "idle" => Ok(Box::new(IdlePolicy)),
        "random" => Ok(Box::new(RandomPolicy::new(task))),
        "bug2" => Ok(Box::new(bug2::Bug2Policy::for_task(task))),
        "oracle" => Ok(Box::new(oracle::OraclePolicy::for_task(task))),
        // The oracle's interception and routing, on the target pursuit would pick.
        "oracle-pursued" => Ok(Box::new(oracle::OraclePolicy::new(oracle::OracleConfig {
            follow_pursued: true,
            ..oracle::OracleConfig::for_task(task)
        }))),
        "pursuit" => Ok(Box::new(pursuit::PursuitPolicy::for_task(task))),
        // Any of these under Bug2's safety layer (see `guard`).
        _ if name.starts_with(guard::GUARDED_PREFIX) => Ok(Box::new(
            guarded_by_name(name, task)?.expect("a guarded name"),
        )),
        _ => Err(Error::Unknown {
            kind: "policy",
            name: name.into(),
            expected: POLICY_NAMES.join(", "),
        }),
    }
}

/// `guarded:NAME` as the guard it is (so that a caller can count its interventions); None for
/// a name without the prefix.
pub fn guarded_by_name(name: &str, task: &TaskConfig) -> Result<Option<guard::SafetyGuard>> {
    let Some(inner_name) = name.strip_prefix(guard::GUARDED_PREFIX) else {
        return Ok(None);
    };
    let inner: Box<dyn Policy> = match dsac_by_name(inner_name, task)? {
        Some(policy) => Box::new(policy),
        None => policy_by_name(inner_name, task)?,
    };
    Ok(Some(guard::SafetyGuard::new(inner, task)))
}

/// Says once per process and name that a policy trained through the guard runs without it
/// (the evaluation builds one policy per worker thread).
fn note_unguarded(name: &str) {
    static NOTED: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());
    let mut noted = NOTED
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    if !noted.iter().any(|n| n == name) {
        noted.push(name.to_string());
        eprintln!(
            "note: {name} was trained through the safety guard and runs without it here; \
             `guarded:{name}` runs it as it learned"
        );
    }
}

/// The network forms of [`policy_by_name`]; None for any other name. `distilled`: the shipped
/// student (embedded; best under the guard, as `guarded:distilled`); `distilled-bare`: the
/// shipped bare student (embedded; best without the guard); both were `dsac` and `dsac-bare`,
/// names that still work; `rl`: the shipped reward-only policy (embedded; bare); `dsac:PATH`: a trained actor, from a run folder (its
/// latest checkpoint) or a policy folder; `distilled-sampled`, `dsac-sampled:PATH`: the same actors acting as
/// trained, with sampled actions (seeded per episode); `ppo:PATH`: an actor trained by PPO
/// (`huauv train --algo ppo`, the same network), `ppo-sampled:PATH` the same with sampled
/// actions, as PPO acts while it trains.
fn dsac_by_name(name: &str, task: &TaskConfig) -> Result<Option<dsac::DsacPolicy>> {
    use std::path::Path;
    Ok(Some(match current_policy_name(name) {
        "distilled" => dsac::DsacPolicy::shipped(task)?,
        "distilled-bare" => dsac::DsacPolicy::shipped_bare(task)?,
        "rl" => dsac::DsacPolicy::shipped_rl(task)?,
        "distilled-sampled" => dsac::DsacPolicy::shipped(task)?.into_sampled(),
        _ if name.starts_with("dsac:") => {
            dsac::DsacPolicy::load(Path::new(&name["dsac:".len()..]), task)?
        }
        _ if name.starts_with("ppo:") => {
            dsac::DsacPolicy::load_as(Path::new(&name["ppo:".len()..]), task, "ppo")?
        }
        _ if name.starts_with("ppo-sampled:") => {
            let path = Path::new(&name["ppo-sampled:".len()..]);
            dsac::DsacPolicy::load_as(path, task, "ppo")?.into_sampled()
        }
        _ if name.starts_with("dsac-sampled:") => {
            dsac::DsacPolicy::load(Path::new(&name["dsac-sampled:".len()..]), task)?.into_sampled()
        }
        _ => return Ok(None),
    }))
}
