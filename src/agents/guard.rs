//! A safety guard over any policy: Bug2's safety layer (the escape reflex and the braking
//! cap, see [`bug2`](super::bug2)) applied to another policy's commands.
//!
//! A learned policy that pursues well can still drive into a riser now and then, and over a
//! 5000-step episode "now and then" is most episodes: a collision ends the episode and leaves
//! the targets' uncertainty growing to the horizon. The guard reads the same observation as
//! the policy (range sectors, the vehicle's pose; no ground truth) and only ever lowers the
//! forward speed or turns the vehicle:
//! - **escape**: with a return seen or remembered (world frame, the last 20 s, within 1.5 m),
//!   or a tank wall, nearer than the escape distance, the vehicle turns on the spot until
//!   that return is at least 120 deg off the bow, then moves off straight. The walls are
//!   known from the observation's position, which is normalised by the tank's half size;
//!   under water the sonar never sees a wall the vehicle runs along;
//! - **brake**: the forward speed is capped by the braking distance to the first return in
//!   the corridor ahead (footprint + margin on either side); at the stop distance the vehicle
//!   stops and, unless the command already turns briskly, turns towards the freer side.
//!
//! The settings are Bug2's ([`Bug2Config::for_task`]: footprint 0.36 m, margin 0.2 m, stop
//! 0.12 m, escape 0.5 m in air and 0.6 m under water), so a guarded policy and Bug2 share the
//! same low-level safety and differ in what they decide to do. On the command line a guarded
//! policy is `guarded:NAME`, e.g. `guarded:dsac` or `guarded:dsac:runs/NAME`.
//!
//! A non-finite command is passed on untouched, so that the environment refuses it with its
//! usual error instead of the guard hiding it.

use crate::error::{Error, Result};
use crate::scene::TaskConfig;
use crate::task::{Action, MonitoringEnv, Observation};

use super::Policy;
use super::bug2::{Bug2Config, EscapeRule, SafetyLayer, Surroundings, View, wrap_angle_rad};

/// An escape turns on the spot until the nearest return is this far off the bow (rad,
/// 120 deg), then moves off: with a wall abeam, moving off straight (Bug2's 90 deg) would run
/// along it, where a current can push the vehicle the last few centimetres.
const ESCAPE_BEHIND_RAD: f32 = 2.0 * std::f32::consts::PI / 3.0;

/// The nearest tank wall as (bearing relative to the heading (rad), distance (m)). The
/// observation's position is normalised by the tank's half size, so the walls are where it
/// reads +-1: known without sensing them, which matters under water, where the sonar never
/// sees a wall the vehicle runs along.
fn nearest_wall(cfg: &Bug2Config, view: &View) -> (f32, f32) {
    let [hx, hy] = cfg.tank_half_size_m;
    let p = view.position_m;
    // (distance, world direction of the wall's foot point)
    let walls = [
        (hx - p.x, 0.0f32),
        (hx + p.x, std::f32::consts::PI),
        (hy - p.y, 0.5 * std::f32::consts::PI),
        (hy + p.y, -0.5 * std::f32::consts::PI),
    ];
    let (distance_m, direction) = walls
        .into_iter()
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .unwrap_or((f32::INFINITY, 0.0));
    (
        wrap_angle_rad(direction - view.yaw_rad),
        distance_m.max(0.0),
    )
}

/// The prefix that wraps a policy's command-line name in the guard.
pub const GUARDED_PREFIX: &str = "guarded:";

/// The guard's state: what it has seen this episode, and its escape in progress. Filters
/// the commands of a [`SafetyGuard`]'s policy, and those of DSAC's training workers with
/// `guarded = true`.
#[derive(Clone, Debug)]
pub struct Guard {
    config: Bug2Config,
    surroundings: Surroundings,
    safety: SafetyLayer,
    /// Steps this episode whose command the guard changed.
    interventions: u64,
}

impl Guard {
    /// With the safety settings of Bug2 for `task`.
    pub fn for_task(task: &TaskConfig) -> Self {
        Guard::new(Bug2Config::for_task(task))
    }

    pub fn new(config: Bug2Config) -> Self {
        Guard {
            surroundings: Surroundings::new(&config),
            config,
            safety: SafetyLayer::default(),
            interventions: 0,
        }
    }

    /// Forgets the last episode.
    pub fn reset(&mut self) {
        self.surroundings.reset(&self.config);
        self.safety = SafetyLayer::default();
        self.interventions = 0;
    }

    /// Steps of the current episode whose command the guard changed.
    pub fn interventions(&self) -> u64 {
        self.interventions
    }

    /// `action`, made safe for what `observation` (the environment's, unmapped) shows; once
    /// per control step, in order.
    pub fn filter(&mut self, observation: &Observation, action: Action) -> Action {
        if !action.v_m_s.is_finite() || !action.w_rad_s.is_finite() {
            return action;
        }
        let Some(view) = View::decode(observation, &self.config) else {
            return action;
        };
        let cfg = self.config;
        self.surroundings.read_sectors(&cfg, observation.sectors());
        self.surroundings.remember_returns(&cfg, &view);
        let limits = self.surroundings.limits(&cfg);
        // Within the action bounds first, so that only the guard's own changes count.
        let (v, w) = (
            action.v_m_s.clamp(0.0, cfg.v_max_m_s),
            action.w_rad_s.clamp(-cfg.w_max_rad_s, cfg.w_max_rad_s),
        );
        let escape = EscapeRule {
            also_near: Some(nearest_wall(&cfg, &view)),
            behind_rad: ESCAPE_BEHIND_RAD,
        };
        let (safe_v, safe_w) = self.safety.apply(
            &self.surroundings,
            &cfg,
            &limits,
            &view,
            (v, w),
            None,
            escape,
        );
        let safe = Action {
            v_m_s: safe_v.clamp(0.0, cfg.v_max_m_s),
            w_rad_s: safe_w.clamp(-cfg.w_max_rad_s, cfg.w_max_rad_s),
        };
        if safe.v_m_s != v || safe.w_rad_s != w {
            self.interventions += 1;
        }
        safe
    }
}

/// `inner`'s commands, made safe; see the module docs.
pub struct SafetyGuard {
    inner: Box<dyn Policy>,
    name: String,
    guard: Guard,
}

impl SafetyGuard {
    /// Guards `inner` with the safety settings of Bug2 for `task`.
    pub fn new(inner: Box<dyn Policy>, task: &TaskConfig) -> Self {
        SafetyGuard::with_config(inner, Bug2Config::for_task(task))
    }

    pub fn with_config(inner: Box<dyn Policy>, config: Bug2Config) -> Self {
        SafetyGuard {
            name: format!("{GUARDED_PREFIX}{}", inner.name()),
            inner,
            guard: Guard::new(config),
        }
    }

    /// Steps of the current episode whose command the guard changed.
    pub fn interventions(&self) -> u64 {
        self.guard.interventions()
    }
}

impl Policy for SafetyGuard {
    fn name(&self) -> &str {
        &self.name
    }

    fn reset(&mut self, seed: u64) {
        self.inner.reset(seed);
        self.guard.reset();
    }

    /// Also refuses a scene whose tank is not the size the guard places the walls for: it
    /// would stop at walls that are not there, or miss those that are.
    fn check(&self, env: &MonitoringEnv) -> Result<()> {
        let tank = &env.scene().tank;
        let [hx, hy] = self.guard.config.tank_half_size_m;
        if (tank.half_x_m() - hx).abs() > 1e-3 || (tank.half_y_m() - hy).abs() > 1e-3 {
            return Err(Error::State(format!(
                "policy {}: the safety guard places the walls of a {} m x {} m tank \
                 (Bug2Config.tank_half_size_m), scene `{}` has a {} m x {} m one",
                self.name,
                2.0 * hx,
                2.0 * hy,
                env.scene().name,
                tank.size_x_m,
                tank.size_y_m
            )));
        }
        self.inner.check(env)
    }

    fn act(&mut self, observation: &Observation) -> Action {
        let action = self.inner.act(observation);
        self.guard.filter(observation, action)
    }

    fn act_privileged(&mut self, observation: &Observation, env: &MonitoringEnv) -> Action {
        let action = self.inner.act_privileged(observation, env);
        self.guard.filter(observation, action)
    }
}
