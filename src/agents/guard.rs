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
//! - **deflect**: a command that drives on (faster than 0.15 m/s; once deflecting, 0.05 m/s)
//!   towards a direction whose corridor (footprint + margin on either side) is blocked within
//!   0.7 m (Bug2's follow clearance) is turned onto the nearest direction, within the field of
//!   view, whose corridor is free that far, and slowed as Bug2 slows for a heading error. The
//!   direction a command heads for is where its yaw rate turns the bow in 1 s. The search
//!   goes first to the side the command turns to (the side of the last deflection while that
//!   lasts), then to the other. Blocked means by this step's returns, by a tank wall, and,
//!   with the sonar's narrow view, by a remembered return (a riser beside the vehicle is out
//!   of its view). A policy that heads for a target behind a riser thus slides round the
//!   riser instead of stopping in front of it: braking alone held the shipped policy facing a
//!   riser for minutes on end in about one Env 2 episode in ten, pushing towards a target it
//!   could not reach;
//! - **brake**: the forward speed is capped by the braking distance to the first return in
//!   the corridor ahead; at the stop distance the vehicle stops and, unless the command
//!   already turns briskly, turns towards the freer side.
//!
//! The settings are the safety layer's, shared with Bug2 ([`SafetyConfig::for_task`]:
//! footprint 0.36 m, margin 0.2 m, stop 0.12 m, escape 0.5 m in air and 0.6 m under water), so
//! a guarded policy and Bug2 share the same low-level safety and differ in what they decide to do. On the command line a guarded
//! policy is `guarded:NAME`, e.g. `guarded:dsac` or `guarded:dsac:runs/NAME`.
//!
//! A non-finite command is passed on untouched, so that the environment refuses it with its
//! usual error instead of the guard hiding it.

use crate::error::Result;
use crate::physics::vehicle::VehicleParams;
use crate::scene::{Scene, TaskConfig};
use crate::task::{Action, MonitoringEnv, Observation};

use super::Policy;
use super::safety::{
    EscapeRule, MotionLimits, SafetyConfig, SafetyLayer, Surroundings, View, wrap_angle_rad,
};

/// An escape turns on the spot until the nearest return is this far off the bow (rad,
/// 120 deg), then moves off: with a wall abeam, moving off straight (Bug2's 90 deg) would run
/// along it, where a current can push the vehicle the last few centimetres.
const ESCAPE_BEHIND_RAD: f32 = 2.0 * std::f32::consts::PI / 3.0;

/// Deflection: commands slower than this (m/s) are turns or stops, left alone...
const DEFLECT_MIN_SPEED_M_S: f32 = 0.15;
/// ...but a deflection under way goes on down to this speed (m/s): a policy slows as it turns,
/// and dropping the deflection at one speed to take it up again at the next dithers on the
/// spot.
const DEFLECT_HOLD_SPEED_M_S: f32 = 0.05;
/// Deflection: the direction a command heads for is where its yaw rate turns the bow in this
/// long (s), at most 90 deg off.
const DEFLECT_LOOKAHEAD_S: f32 = 1.0;
/// Deflection: the chosen side is forgotten after this many control steps without one.
const DEFLECT_SIDE_MEMORY_STEPS: u32 = 20;

/// The nearest tank wall as (bearing relative to the heading (rad), distance (m)). The
/// observation's position is normalised by the tank's half size, so the walls are where it
/// reads +-1: known without sensing them, which matters under water, where the sonar never
/// sees a wall the vehicle runs along.
fn nearest_wall(cfg: &SafetyConfig, view: &View) -> (f32, f32) {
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

/// Free distance (m; infinite when it meets no wall) of the corridor along `bearing_rad`
/// (relative to the heading) before its edge, footprint + margin to the side, reaches a
/// tank wall.
fn wall_free_distance_m(cfg: &SafetyConfig, view: &View, bearing_rad: f32) -> f32 {
    let half = cfg.corridor_half_width_m();
    let heading = view.yaw_rad + bearing_rad;
    let dir = [heading.cos(), heading.sin()];
    let p = [view.position_m.x, view.position_m.y];
    let mut free = f32::INFINITY;
    for axis in 0..2 {
        let limit = cfg.tank_half_size_m[axis] - half;
        if dir[axis].abs() > 1e-6 {
            let wall = limit * dir[axis].signum();
            free = free.min(((wall - p[axis]) / dir[axis]).max(0.0));
        }
    }
    free
}

/// The prefix that wraps a policy's command-line name in the guard.
pub const GUARDED_PREFIX: &str = "guarded:";

/// The guard's state: what it has seen this episode, and its escape in progress. Filters
/// the commands of a [`SafetyGuard`]'s policy, and those of DSAC's training workers with
/// `guarded = true`.
#[derive(Clone, Debug)]
pub struct Guard {
    config: SafetyConfig,
    surroundings: Surroundings,
    safety: SafetyLayer,
    /// Whether the deflection runs (see the module docs); off, only escape and brake.
    deflects: bool,
    /// The side (+1 left, -1 right) of the last deflection and the control steps since it.
    deflect_side: Option<(f32, u32)>,
    /// Steps this episode whose command the guard changed.
    interventions: u64,
}

impl Guard {
    pub fn new(config: SafetyConfig) -> Self {
        Guard {
            surroundings: Surroundings::new(&config),
            config,
            safety: SafetyLayer::default(),
            deflects: true,
            deflect_side: None,
            interventions: 0,
        }
    }

    /// Without the deflection: escape and brake only, the guard before the deflection was
    /// added (for comparisons; the shipped policy was trained through this one).
    pub fn without_deflection(mut self) -> Self {
        self.deflects = false;
        self
    }

    /// Forgets the last episode.
    pub fn reset(&mut self) {
        self.surroundings.reset(&self.config);
        self.safety = SafetyLayer::default();
        self.deflect_side = None;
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
        let (deflected_v, deflected_w) = if self.deflects {
            self.deflect(&view, &limits, (v, w))
        } else {
            (v, w)
        };
        let escape = EscapeRule {
            also_near: Some(nearest_wall(&cfg, &view)),
            behind_rad: ESCAPE_BEHIND_RAD,
        };
        let (safe_v, safe_w) = self.safety.apply(
            &self.surroundings,
            &cfg,
            &limits,
            &view,
            (deflected_v, deflected_w),
            None,
            escape,
        );
        let safe = Action {
            v_m_s: safe_v.clamp(0.0, cfg.v_max_m_s),
            w_rad_s: safe_w.clamp(-cfg.w_max_rad_s, cfg.w_max_rad_s),
            // The guard works in the plane: the height is the policy's.
            climb_m_s: action.climb_m_s,
        };
        if safe.v_m_s != v || safe.w_rad_s != w {
            self.interventions += 1;
        }
        safe
    }

    /// The deflection of the module docs: `(v, w)` turned onto the free direction nearest the
    /// one it heads for, or unchanged when that one is free (or the command does not drive on).
    fn deflect(&mut self, view: &View, limits: &MotionLimits, (v, w): (f32, f32)) -> (f32, f32) {
        let cfg = &self.config;
        let under_way = self.deflect_side.is_some_and(|(_, age)| age == 0);
        if let Some((_, age)) = &mut self.deflect_side {
            *age += 1;
            if *age > DEFLECT_SIDE_MEMORY_STEPS {
                self.deflect_side = None;
            }
        }
        let min_speed = if under_way {
            DEFLECT_HOLD_SPEED_M_S
        } else {
            DEFLECT_MIN_SPEED_M_S
        };
        if v < min_speed {
            return (v, w);
        }
        let needed_m = cfg.follow_clearance_m;
        let half_pi = 0.5 * std::f32::consts::PI;
        let wanted = (w * DEFLECT_LOOKAHEAD_S).clamp(-half_pi, half_pi);
        // Free: against this step's returns, the tank walls and, with a narrow field of view
        // (the sonar), the remembered returns: a riser beside the vehicle is out of view, and
        // the sonar's view of one at its edge is coarse. With the LiDAR's all-round view they
        // would only widen what is seen.
        let narrow = limits == &cfg.narrow_fov;
        let free = |bearing: f32| {
            self.surroundings.free_distance_m(cfg, bearing) >= needed_m
                && wall_free_distance_m(cfg, view, bearing) >= needed_m
                && (!narrow
                    || self
                        .surroundings
                        .remembered_free_distance_m(cfg, view, bearing)
                        >= needed_m)
        };
        if free(wanted) {
            return (v, w);
        }
        // The nearest free direction within the field of view, searched first on the side
        // kept from the last deflection, else on the side the command turns to: round the
        // obstacle the way the policy was turning, and without swapping sides in front of it.
        let step = cfg.scan_step_deg.to_radians().max(1e-3);
        let reach = self.surroundings.fov_half_rad.min(std::f32::consts::PI);
        let first_side = match self.deflect_side {
            Some((side, _)) => side,
            None if w < 0.0 => -1.0,
            None => 1.0,
        };
        let mut found: Option<(f32, f32)> = None; // (bearing, side)
        'sides: for side in [first_side, -first_side] {
            let mut offset = step;
            loop {
                let bearing = wanted + side * offset;
                if bearing.abs() > reach {
                    break;
                }
                if free(bearing) {
                    found = Some((bearing, side));
                    break 'sides;
                }
                offset += step;
            }
        }
        let Some((bearing, side)) = found else {
            // Boxed in: the brake and the escape reflex decide.
            return (v, w);
        };
        self.deflect_side = Some((side, 0));
        let turn = (cfg.heading_gain_per_s * bearing)
            .clamp(-limits.max_turn_rate_rad_s, limits.max_turn_rate_rad_s);
        let c = bearing.cos().max(0.0);
        (v * c * c, turn)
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
        SafetyGuard::with_config(inner, SafetyConfig::for_task(task))
    }

    pub fn with_config(inner: Box<dyn Policy>, config: SafetyConfig) -> Self {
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

    /// See [`Guard::without_deflection`].
    pub fn without_deflection(mut self) -> Self {
        self.guard = self.guard.without_deflection();
        self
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

    /// Fits the guard to the tank (where it places the walls) and the vehicle, then readies
    /// the inner policy.
    fn prepare(&mut self, scene: &Scene, vehicle: &VehicleParams) -> Result<()> {
        self.guard.config.fit(scene, vehicle);
        self.inner.prepare(scene, vehicle)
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
