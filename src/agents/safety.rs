//! The safety layer that Bug2 and the [`SafetyGuard`](super::guard::SafetyGuard) share: what
//! the range sectors say about the surroundings (this step's near returns, and recent returns
//! remembered in the world frame), the escape reflex and the braking cap, with their own
//! settings ([`SafetyConfig`]). Bug2 decides where to go and the guard filters another
//! policy's commands; both make their commands safe here, so neither reaches into the other.
//!
//! # Obstacles from sectors
//! A sector reading `d` says: nothing in that 15 deg wedge is closer than `d`. A direction is
//! judged by the *free distance* of a corridor of half width footprint + margin along it. Each
//! return is placed where it can be: on the wedge's edge shared with a neighbour that reads as
//! close or closer (the surface runs on into it: a wall, a riser across the boundary), else
//! anywhere in the wedge (taken at its point nearest the corridor).
//!
//! Returns within [`SafetyConfig::memory_reach_m`] are also remembered for
//! [`SafetyConfig::boundary_memory_s`] (at most 48 points): they judge the directions the
//! sensor cannot see, and feed the escape reflex, which matters under water where a riser
//! beside the vehicle is invisible and the current pushes a vehicle that turns on the spot.

use std::f32::consts::{PI, TAU};

use crate::math::Vec2;
use crate::physics::vehicle::VehicleParams;
use crate::scene::{Scene, TaskConfig};
use crate::task::Observation;

/// Speed and turn limits for one kind of field of view (and so, one domain).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionLimits {
    /// Forward-speed set-point in motion to goal (m/s).
    pub cruise_speed_m_s: f32,
    /// Forward-speed set-point while following a boundary (m/s).
    pub follow_speed_m_s: f32,
    /// Largest yaw-rate set-point used (rad/s).
    pub max_turn_rate_rad_s: f32,
    /// Deceleration assumed for the braking-distance speed cap (m/s^2).
    pub brake_decel_m_s2: f32,
    /// Radius of the arc flown towards the follow side when the boundary is lost and no
    /// boundary point is remembered (m).
    pub lost_arc_radius_m: f32,
    /// Escape: with any return (seen or remembered) nearer than this (m), the vehicle turns
    /// its stern to it and moves off, before a turn on the spot could sweep a corner into it
    /// or a current push it on.
    pub escape_distance_m: f32,
}

/// Settings of the safety layer. [`SafetyConfig::for_scene`] takes the bounds and scales from
/// a scene's task, the tank's size from the scene and the footprint from the vehicle; the other
/// defaults are documented per field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyConfig {
    /// Half sizes of the tank (m), to turn the observation's normalised position into metres
    /// (the observation does not carry them). From the scene ([`SafetyConfig::fit`]); 5 x 5 m,
    /// the paper's 10 m x 10 m tank, until then.
    pub tank_half_size_m: [f32; 2],
    /// Range by which the observation normalises ranges (m); from the task (10 m).
    pub common_max_range_m: f32,
    /// Action bounds (m/s, rad/s); from the task.
    pub v_max_m_s: f32,
    pub w_max_rad_s: f32,
    /// Control period (s); from the task (0.1 s).
    pub control_dt_s: f32,
    /// Radius of the vehicle's footprint (m): at least the vehicle's own ([`SafetyConfig::fit`]
    /// raises it to that). Default 0.36 m, the shipped 0.5 x 0.5 m box's corner (0.354 m)
    /// rounded up.
    pub footprint_radius_m: f32,
    /// Clearance kept beyond the footprint (m): a corridor is footprint + margin wide on each
    /// side of a path. Default 0.2 m.
    pub clearance_margin_m: f32,
    /// Boundary following takes the first direction whose corridor is free this far (m).
    /// Default 0.7 m.
    pub follow_clearance_m: f32,
    /// Safety: below this free distance straight ahead (m) the vehicle stops and turns away.
    /// Default 0.12 m (beyond the margin already in the corridor).
    pub stop_distance_m: f32,
    /// Remembered returns (the last boundary point, and the recent returns used outside the
    /// field of view) are trusted for this long after they were seen (s); after that a lost
    /// boundary is searched for with an arc. Default 20 s.
    pub boundary_memory_s: f32,
    /// Returns nearer than this (m) are remembered, in the world frame, to judge directions the
    /// sensor cannot see (the sonar's flanks). Default 1.5 m.
    pub memory_reach_m: f32,
    /// A remembered return stands for an obstacle this wide around it (m): it is a single
    /// sector's closest point, and the obstacle extends beside it. Default 0.3 m.
    pub memory_point_radius_m: f32,
    /// An escape, once begun, goes on until the nearest return is this much further than the
    /// escape distance (m). Default 0.15 m.
    pub escape_hysteresis_m: f32,
    /// Yaw-rate set-point per radian of heading error (1/s). Default 1.5 /s.
    pub heading_gain_per_s: f32,
    /// Angular step of the boundary-following scan (deg). Default 5 deg.
    pub scan_step_deg: f32,
    /// Free distances are not looked at beyond this (m); returns farther than this plus the
    /// corridor's half width are ignored. Default 3 m.
    pub lookahead_cap_m: f32,
    /// Field of view assumed until a sector outside it returns (half angle, deg). Default 45.
    pub assumed_fov_half_deg: f32,
    /// A field of view up to this half angle (deg) counts as narrow (the sonar). Default 90.
    pub narrow_fov_max_half_deg: f32,
    /// Limits with a wide field of view (the LiDAR, in air). Defaults: cruise 0.5 m/s, follow
    /// 0.3 m/s, turns up to 0.5 rad/s, 1 m/s^2 braking, 0.6 m lost arc, escape within 0.5 m.
    pub wide_fov: MotionLimits,
    /// Limits with a narrow field of view (the sonar, under water, where the vehicle tops out
    /// near 0.27 m/s and turns and stops more slowly). Defaults: cruise 0.3 m/s, follow
    /// 0.2 m/s, turns up to 0.4 rad/s, 0.3 m/s^2 braking, 0.4 m lost arc, escape within
    /// 0.6 m (the sonar cannot see a riser beside the vehicle while the current pushes it:
    /// 0.5 m let one of 50 Env 2 episodes drift into a riser; 0.6 m costs about 15 % in mean
    /// sigma there, which is why air keeps 0.5 m).
    pub narrow_fov: MotionLimits,
}

impl SafetyConfig {
    /// The defaults, with the action bounds, ranges and period of `task`.
    pub fn for_task(task: &TaskConfig) -> Self {
        SafetyConfig {
            tank_half_size_m: [5.0, 5.0],
            common_max_range_m: task.common_max_range_m,
            v_max_m_s: task.v_max_m_s,
            w_max_rad_s: task.w_max_rad_s,
            control_dt_s: task.control_dt_s(),
            footprint_radius_m: 0.36,
            clearance_margin_m: 0.2,
            follow_clearance_m: 0.7,
            stop_distance_m: 0.12,
            boundary_memory_s: 20.0,
            memory_reach_m: 1.5,
            memory_point_radius_m: 0.3,
            escape_hysteresis_m: 0.15,
            heading_gain_per_s: 1.5,
            scan_step_deg: 5.0,
            lookahead_cap_m: 3.0,
            assumed_fov_half_deg: 45.0,
            narrow_fov_max_half_deg: 90.0,
            wide_fov: MotionLimits {
                cruise_speed_m_s: 0.5,
                follow_speed_m_s: 0.3,
                max_turn_rate_rad_s: 0.5,
                brake_decel_m_s2: 1.0,
                lost_arc_radius_m: 0.6,
                escape_distance_m: 0.5,
            },
            narrow_fov: MotionLimits {
                cruise_speed_m_s: 0.3,
                follow_speed_m_s: 0.2,
                max_turn_rate_rad_s: 0.4,
                brake_decel_m_s2: 0.3,
                lost_arc_radius_m: 0.4,
                escape_distance_m: 0.6,
            },
        }
    }

    /// The defaults for `scene`'s task and tank and `vehicle`'s footprint.
    pub fn for_scene(scene: &Scene, vehicle: &VehicleParams) -> Self {
        let mut config = SafetyConfig::for_task(&scene.task);
        config.fit(scene, vehicle);
        config
    }

    /// Takes the tank's half sizes from `scene` (positions are decoded with them) and widens
    /// the footprint to `vehicle`'s where that is larger (corridors must fit the vehicle);
    /// keeps every other setting.
    pub fn fit(&mut self, scene: &Scene, vehicle: &VehicleParams) {
        self.tank_half_size_m = [scene.tank.half_x_m(), scene.tank.half_y_m()];
        self.footprint_radius_m = self.footprint_radius_m.max(vehicle.footprint_radius_m());
    }

    /// Half width of the corridor a path needs (m).
    pub fn corridor_half_width_m(&self) -> f32 {
        self.footprint_radius_m + self.clearance_margin_m
    }
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig::for_task(&TaskConfig::default())
    }
}

/// A sector's return near enough to matter, with its wedge's edge points (vehicle frame, m).
///
/// Where a neighbouring sector reads as close or closer, the surface runs on into that
/// neighbour, so this wedge's closest point lies on the shared edge (a wall, or a riser across
/// the boundary): the return is placed there. Otherwise (the wedge holds the nearest point of
/// a surface, or a small object) it may be anywhere in the wedge.
#[derive(Clone, Copy, Debug)]
pub(crate) struct NearReturn {
    pub(crate) lo_rad: f32,
    pub(crate) hi_rad: f32,
    pub(crate) range_m: f32,
    lo_point: Vec2,
    hi_point: Vec2,
    /// The closest point is on the low (high) edge; neither: anywhere in the wedge.
    at_lo: bool,
    at_hi: bool,
}

/// Most returns remembered at once (the oldest goes first).
const MEMORY_POINTS: usize = 48;
/// Returns closer than this (m) to a remembered one refresh it instead of adding another.
const MEMORY_SPACING_M: f32 = 0.15;

/// What the range sectors say about the vehicle's surroundings, this step and remembered:
/// the field of view learnt so far, the near returns, and recent returns in the world frame.
/// Shared by Bug2 and the [`SafetyGuard`](super::guard::SafetyGuard).
#[derive(Clone, Debug)]
pub(crate) struct Surroundings {
    /// Half angle of the field of view learnt so far this episode (rad).
    pub(crate) fov_half_rad: f32,
    /// Recent near returns in the world frame (m) and the control steps since each was seen,
    /// at most [`MEMORY_POINTS`].
    pub(crate) memory: Vec<(Vec2, u32)>,
    /// This step's near returns.
    pub(crate) near: Vec<NearReturn>,
}

impl Surroundings {
    pub(crate) fn new(cfg: &SafetyConfig) -> Self {
        Surroundings {
            fov_half_rad: cfg.assumed_fov_half_deg.to_radians(),
            memory: Vec::with_capacity(MEMORY_POINTS),
            near: Vec::with_capacity(32),
        }
    }

    /// Forgets everything, for a new episode.
    pub(crate) fn reset(&mut self, cfg: &SafetyConfig) {
        self.memory.clear();
        self.near.clear();
        self.fov_half_rad = cfg.assumed_fov_half_deg.to_radians();
    }

    /// The motion limits for the field of view learnt so far.
    pub(crate) fn limits(&self, cfg: &SafetyConfig) -> MotionLimits {
        if self.fov_half_rad <= cfg.narrow_fov_max_half_deg.to_radians() + 1e-3 {
            cfg.narrow_fov
        } else {
            cfg.wide_fov
        }
    }
    /// Widens the learnt field of view to every sector that returns something, and collects
    /// the returns near enough to matter.
    pub(crate) fn read_sectors(&mut self, cfg: &SafetyConfig, sectors: &[f32]) {
        let n = sectors.len();
        let width = TAU / n as f32;
        let max_m = cfg.common_max_range_m;
        let near_m = cfg.lookahead_cap_m + cfg.corridor_half_width_m();
        // 1.0 is "nothing in range" or "outside the field of view": no return.
        let returns = |value: f32| value.is_finite() && value < 1.0 - 1e-6;
        self.near.clear();
        for (k, &value) in sectors.iter().enumerate() {
            if !returns(value) {
                continue;
            }
            let lo = -PI + k as f32 * width;
            let hi = lo + width;
            let outer = lo.abs().max(hi.abs());
            if outer > self.fov_half_rad {
                self.fov_half_rad = outer;
            }
            let range_m = value.max(0.0) * max_m;
            if range_m < near_m {
                let below = sectors[(k + n - 1) % n];
                let above = sectors[(k + 1) % n];
                self.near.push(NearReturn {
                    lo_rad: lo,
                    hi_rad: hi,
                    range_m,
                    lo_point: Vec2::new(lo.cos(), lo.sin()) * range_m,
                    hi_point: Vec2::new(hi.cos(), hi.sin()) * range_m,
                    at_lo: n > 2 && returns(below) && below <= value,
                    at_hi: n > 2 && returns(above) && above <= value,
                });
            }
        }
    }
    /// Free distance (m, at most the look-ahead cap) of the corridor along `bearing_rad`
    /// (relative to the heading), against this step's near returns.
    pub(crate) fn free_distance_m(&self, cfg: &SafetyConfig, bearing_rad: f32) -> f32 {
        let half = cfg.corridor_half_width_m();
        let dir = Vec2::new(bearing_rad.cos(), bearing_rad.sin());
        // Where the corridor first comes within reach of a point (m), if it does.
        let blocked_by = |point: Vec2| {
            let along = point.dot(dir);
            let lateral = point.perp_dot(dir).abs();
            (along > 0.0 && lateral < half)
                .then(|| along - (half * half - lateral * lateral).sqrt())
        };
        let mut free = cfg.lookahead_cap_m;
        for r in &self.near {
            let blocked_at = if r.at_lo || r.at_hi {
                let lo = r.at_lo.then(|| blocked_by(r.lo_point)).flatten();
                let hi = r.at_hi.then(|| blocked_by(r.hi_point)).flatten();
                match (lo, hi) {
                    (Some(a), Some(b)) => a.min(b),
                    (Some(a), None) | (None, Some(a)) => a,
                    (None, None) => continue,
                }
            } else if bearing_rad >= r.lo_rad && bearing_rad < r.hi_rad {
                // The return may lie on the ray itself.
                r.range_m - half
            } else {
                // Anywhere in the wedge: the edge nearer the ray is the worst place.
                let nearer_lo = wrap_angle_rad(bearing_rad - r.lo_rad).abs()
                    <= wrap_angle_rad(bearing_rad - r.hi_rad).abs();
                match blocked_by(if nearer_lo { r.lo_point } else { r.hi_point }) {
                    Some(a) => a,
                    None => continue,
                }
            };
            free = free.min(blocked_at.max(0.0));
        }
        free
    }
    /// Adds this step's near returns (at their wedge's middle) to the memory, ages the rest
    /// and forgets what is too old.
    pub(crate) fn remember_returns(&mut self, cfg: &SafetyConfig, view: &View) {
        let max_age = (cfg.boundary_memory_s / cfg.control_dt_s.max(1e-3)) as u32;
        for (_, age) in self.memory.iter_mut() {
            *age = age.saturating_add(1);
        }
        self.memory.retain(|(_, age)| *age <= max_age);
        for r in &self.near {
            if r.range_m >= cfg.memory_reach_m {
                continue;
            }
            let heading = view.yaw_rad + 0.5 * (r.lo_rad + r.hi_rad);
            let point = view.position_m + Vec2::new(heading.cos(), heading.sin()) * r.range_m;
            if let Some(slot) = self
                .memory
                .iter_mut()
                .find(|(q, _)| q.distance_squared(point) < MEMORY_SPACING_M * MEMORY_SPACING_M)
            {
                *slot = (point, 0);
            } else {
                if self.memory.len() == MEMORY_POINTS
                    && let Some(oldest) = (0..self.memory.len()).max_by_key(|&i| self.memory[i].1)
                {
                    self.memory.swap_remove(oldest);
                }
                self.memory.push((point, 0));
            }
        }
    }
    /// Free distance (m; infinite when nothing blocks it) of the corridor along `bearing_rad`
    /// (relative to the heading) against the remembered returns, each standing for an
    /// obstacle [`SafetyConfig::memory_point_radius_m`] wide.
    pub(crate) fn remembered_free_distance_m(
        &self,
        cfg: &SafetyConfig,
        view: &View,
        bearing_rad: f32,
    ) -> f32 {
        let half = cfg.corridor_half_width_m() + cfg.memory_point_radius_m;
        let heading = view.yaw_rad + bearing_rad;
        let dir = Vec2::new(heading.cos(), heading.sin());
        self.memory
            .iter()
            .filter_map(|(point, _)| {
                let to = *point - view.position_m;
                let along = to.dot(dir);
                let lateral = to.perp_dot(dir).abs();
                (along > 0.0 && lateral < half)
                    .then(|| along - (half * half - lateral * lateral).sqrt())
            })
            .fold(f32::INFINITY, f32::min)
    }

    /// The nearest remembered return (this step's included) as (bearing relative to the
    /// heading (rad), distance (m)).
    pub(crate) fn nearest_return(&self, view: &View) -> Option<(f32, f32)> {
        self.memory
            .iter()
            .map(|(q, _)| *q - view.position_m)
            .min_by(|a, b| a.length_squared().total_cmp(&b.length_squared()))
            .map(|to| (wrap_angle_rad(to.y.atan2(to.x) - view.yaw_rad), to.length()))
    }
}

/// How the escape reflex of [`SafetyLayer::apply`] judges the nearest return.
#[derive(Clone, Copy, Debug)]
pub(crate) struct EscapeRule {
    pub(crate) also_near: Option<(f32, f32)>,
    pub(crate) behind_rad: f32,
}

impl EscapeRule {
    /// Bug2's: the sensed and remembered returns only; moves off once the return is abeam.
    pub(crate) const BUG2: EscapeRule = EscapeRule {
        also_near: None,
        behind_rad: 0.5 * PI,
    };
}

/// The escape reflex and the braking cap, applied over any command: Bug2's own, and any
/// policy's through the [`SafetyGuard`](super::guard::SafetyGuard).
#[derive(Clone, Debug, Default)]
pub(crate) struct SafetyLayer {
    /// While escaping, the sign of the turn chosen when the escape began.
    escape_turn: Option<f32>,
}

impl SafetyLayer {
    /// The command `(v, w)` made safe. `away_when_stopped` is the turn's sign when the way
    /// ahead is blocked and the command turns too slowly; None: towards the freer side.
    /// `escape.also_near` is a return known besides the sensed and remembered ones (bearing
    /// relative to the heading (rad), distance (m)), and an escape turns on the spot until
    /// the nearest return lies at least `escape.behind_rad` off the bow, then moves off.
    pub(crate) fn apply(
        &mut self,
        surroundings: &Surroundings,
        cfg: &SafetyConfig,
        limits: &MotionLimits,
        view: &View,
        (mut v, mut w): (f32, f32),
        away_when_stopped: Option<f32>,
        escape: EscapeRule,
    ) -> (f32, f32) {
        // Escape: something (seen or remembered) too close: turn the stern to it, then move
        // off. Turning on the spot is still safe this far out (the footprint's corners sweep
        // a circle smaller than the escape distance).
        // The turn's direction is kept until the escape is over, so that two close returns on
        // either side cannot make it dither on the spot.
        let escape_until_m = match self.escape_turn {
            Some(_) => limits.escape_distance_m + cfg.escape_hysteresis_m,
            None => limits.escape_distance_m,
        };
        let nearest = match (surroundings.nearest_return(view), escape.also_near) {
            (Some(a), Some(b)) => Some(if b.1 < a.1 { b } else { a }),
            (a, b) => a.or(b),
        };
        match nearest {
            Some((bearing, distance_m)) if distance_m < escape_until_m => {
                let turn = *self.escape_turn.get_or_insert(-bearing.signum());
                if bearing.abs() >= escape.behind_rad {
                    (v, w) = (limits.follow_speed_m_s, 0.0);
                } else {
                    (v, w) = (0.0, turn * limits.max_turn_rate_rad_s);
                }
            }
            _ => self.escape_turn = None,
        }

        // Safety layer: brake for what is straight ahead; stop and turn away when close.
        let ahead_m = surroundings.free_distance_m(cfg, 0.0) - cfg.stop_distance_m;
        if ahead_m <= 0.0 {
            v = 0.0;
            if w.abs() < 0.5 * limits.max_turn_rate_rad_s {
                let away = away_when_stopped.unwrap_or_else(|| {
                    let left = surroundings.free_distance_m(cfg, 0.5);
                    let right = surroundings.free_distance_m(cfg, -0.5);
                    if left >= right { 1.0 } else { -1.0 }
                });
                w = away * limits.max_turn_rate_rad_s;
            }
        } else {
            v = v.min((2.0 * limits.brake_decel_m_s2 * ahead_m).sqrt());
        }
        (v, w)
    }
}

/// Wraps an angle (rad) to (-pi, pi]; shared with the oracle.
pub(crate) fn wrap_angle_rad(a: f32) -> f32 {
    let mut a = a % TAU;
    if a > PI {
        a -= TAU;
    } else if a <= -PI {
        a += TAU;
    }
    a
}

/// The vehicle and goal as the observation shows them (metres, radians).
pub(crate) struct View {
    pub(crate) position_m: Vec2,
    pub(crate) yaw_rad: f32,
    pub(crate) goal_index: usize,
    pub(crate) goal_m: Vec2,
}

impl View {
    /// None if the observation is too short for its layout (a broken caller).
    pub(crate) fn decode(observation: &Observation, config: &SafetyConfig) -> Option<View> {
        let n = observation.n_targets();
        if n == 0 || observation.values.len() < Observation::len_for(n, 1) {
            return None;
        }
        let v = observation.vehicle();
        let position_m = Vec2::new(
            v[0] * config.tank_half_size_m[0],
            v[1] * config.tank_half_size_m[1],
        );
        let yaw_rad = v[3].atan2(v[2]);
        // The flagged target; the highest sigma if none is flagged.
        let targets = (0..n).map(|i| observation.target(i));
        let goal_index = targets
            .clone()
            .position(|t| t.pursued)
            .or_else(|| {
                targets
                    .enumerate()
                    .max_by(|a, b| a.1.sigma.total_cmp(&b.1.sigma))
                    .map(|(i, _)| i)
            })
            .unwrap_or(0);
        let t = observation.target(goal_index);
        let range_m = t.range_norm * config.common_max_range_m;
        let heading = yaw_rad + t.bearing_rad;
        let goal_m = position_m + Vec2::new(heading.cos(), heading.sin()) * range_m;
        Some(View {
            position_m,
            yaw_rad,
            goal_index,
            goal_m,
        })
    }
}
