//! The paper's behaviour-based baseline: a Bug2-style controller after Marino et al. (2016,
//! minimalistic quadrotor navigation), reading only the [`Observation`] (no ground truth):
//! range sectors for obstacles, the pursued target's range and bearing for the goal.
//!
//! # What it does
//! - **Goal**: the pursued target (the one the observation flags, i.e. the highest sigma), placed
//!   from the vehicle's position plus the target's range and bearing.
//! - **m-line**: the segment from the *anchor* (where the vehicle was when the line was drawn)
//!   to the goal as it was then. It is re-drawn from the current position when the pursued
//!   target changes or when the goal has moved more than
//!   [`Bug2Config::reanchor_distance_m`] from the line's end (targets move). A new line is a
//!   new Bug2 run from here: motion to goal, unless the vehicle is following a boundary and
//!   the way to the goal is still blocked, in which case here is the new line's hit point.
//! - **Motion to goal**: steer at a point a little ahead on the m-line (the goal itself near
//!   the end). When the straight way is blocked within [`Bug2Config::hit_distance_m`] (walls
//!   count, but the way only has to reach the goal's sense radius, so targets by a wall stay
//!   reachable), switch to boundary following and remember the hit point's distance to the
//!   goal.
//! - **Boundary following** on one consistent side ([`Bug2Config::follow_side`]): scanning
//!   from that side's edge of the field of view (at most abeam) towards the other side, the
//!   heading is the first clear direction past the first blocked one, so the obstacle stays on
//!   that side at the corridor's clearance. Under water the sonar sees +-45 deg only, so this
//!   keeps the obstacle at the edge of the field of view. When it drops out of view (past a
//!   riser's far side, or beside the vehicle) the vehicle orbits the last boundary point it saw
//!   at [`Bug2Config::orbit_standoff_m`] until the boundary shows again.
//! - **Leave** the boundary when the m-line is met again (within
//!   [`Bug2Config::m_line_tolerance_m`]) at a point closer to the goal than the hit point (by
//!   [`Bug2Config::leave_progress_m`]) and the way to the goal is not blocked. Where the goal
//!   lies outside the field of view, the way is judged from remembered returns; motion to goal
//!   turns to it and hits again if need be, each hit point closer to the goal than the last
//!   (Bug2's guarantee, for a goal that stays put).
//! - **Safety layer**, over every mode: with anything seen or remembered within
//!   [`MotionLimits::escape_distance_m`] the vehicle turns its stern to it and moves off; speed
//!   is capped by the braking distance to the first obstacle in the corridor ahead, and below
//!   [`Bug2Config::stop_distance_m`] the vehicle stops and turns away.
//!
//! # Obstacles from sectors
//! A sector reading `d` says: nothing in that 15 deg wedge is closer than `d`. A direction is
//! judged by the *free distance* of a corridor of half width footprint + margin along it. Each
//! return is placed where it can be: on the wedge's edge shared with a neighbour that reads as
//! close or closer (the surface runs on into it: a wall, a riser across the boundary), else
//! anywhere in the wedge (taken at its point nearest the corridor). Conservative where it must
//! be, and cheap: a handful of near returns times a few dozen directions.
//!
//! Returns within [`Bug2Config::memory_reach_m`] are also remembered in the world frame for
//! [`Bug2Config::boundary_memory_s`] (at most 48 points): they judge the directions the sensor
//! cannot see, and feed the escape reflex, which matters under water where a riser beside the
//! vehicle is invisible and the current pushes a vehicle that turns on the spot.
//!
//! # Domains
//! Sectors outside the sensor's field of view read 1.0, the same as "nothing in range", so the
//! policy learns its field of view from the observation: the widest sector that has ever
//! returned something this episode (the LiDAR's +-135 deg shows walls at once; the sonar never
//! returns outside +-45 deg). Until it knows better it assumes the narrow one. With a narrow
//! field of view it uses the slower [`Bug2Config::narrow_fov`] limits, which suit the water
//! dynamics; with a wide one, [`Bug2Config::wide_fov`].
//!
//! Cost: about a microsecond per step (no allocation after the first step).

use std::f32::consts::{PI, TAU};

use crate::error::{Error, Result};
use crate::math::Vec2;
use crate::scene::{Scene, TaskConfig};
use crate::task::{Action, MonitoringEnv, Observation};

use super::Policy;

/// Which side of the vehicle the obstacle is kept on while following its boundary.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FollowSide {
    /// Obstacle on the left: the vehicle turns right at a hit.
    Left,
    /// Obstacle on the right: the vehicle turns left at a hit.
    Right,
}

impl FollowSide {
    /// Sign of the bearings on this side (counter-clockwise positive).
    fn sign(self) -> f32 {
        match self {
            FollowSide::Left => 1.0,
            FollowSide::Right => -1.0,
        }
    }
}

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

/// Parameters of [`Bug2Policy`]. [`Bug2Config::for_task`] takes the bounds and scales from a
/// scene's task; the other defaults are documented per field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bug2Config {
    /// Half sizes of the tank (m), to turn the observation's normalised position into metres.
    /// Default 5 x 5 m, the paper's 10 m x 10 m tank (the observation does not carry it).
    pub tank_half_size_m: [f32; 2],
    /// Range by which the observation normalises ranges (m); from the task (10 m).
    pub common_max_range_m: f32,
    /// Action bounds (m/s, rad/s); from the task.
    pub v_max_m_s: f32,
    pub w_max_rad_s: f32,
    /// Sense radius of the task (m): a goal this close needs no clear way to it.
    pub sense_radius_m: f32,
    /// Control period (s); from the task (0.1 s).
    pub control_dt_s: f32,
    /// Radius of the vehicle's footprint (m). Default 0.36 m, the 0.5 x 0.5 m box's corner.
    pub footprint_radius_m: f32,
    /// Clearance kept beyond the footprint (m): a corridor is footprint + margin wide on each
    /// side of a path. Default 0.2 m.
    pub clearance_margin_m: f32,
    /// Motion to goal hits an obstacle when the free distance towards the goal is below this
    /// (m). Default 0.6 m.
    pub hit_distance_m: f32,
    /// Boundary following takes the first direction whose corridor is free this far (m).
    /// Default 0.7 m.
    pub follow_clearance_m: f32,
    /// Safety: below this free distance straight ahead (m) the vehicle stops and turns away.
    /// Default 0.12 m (beyond the margin already in the corridor).
    pub stop_distance_m: f32,
    /// Re-draw the m-line when the goal has moved this far from its end (m). Default 0.5 m
    /// (1 m gave a 5-25 % higher mean sigma over 40 seeds in every cell).
    pub reanchor_distance_m: f32,
    /// The m-line counts as met within this distance of it (m). Default 0.15 m.
    pub m_line_tolerance_m: f32,
    /// Leaving needs this much progress towards the goal over the hit point (m). Default
    /// 0.25 m.
    pub leave_progress_m: f32,
    /// Motion to goal steers at the point this far ahead on the m-line (m). Default 1 m.
    pub m_line_lookahead_m: f32,
    /// A boundary followed this long without leaving is given up: the m-line is re-drawn
    /// from where the vehicle is (s). Default 60 s.
    pub max_follow_s: f32,
    /// The side the obstacle is kept on. Default right (turn left at a hit).
    pub follow_side: FollowSide,
    /// When the boundary drops out of view (past a riser's edge, or beside the vehicle where
    /// the sonar cannot look), the vehicle orbits the last boundary point it saw at this
    /// distance (m). Default 0.8 m.
    pub orbit_standoff_m: f32,
    /// Heading change per metre of orbit distance error (rad/m). Default 1.5 rad/m.
    pub orbit_gain_rad_per_m: f32,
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

impl Bug2Config {
    /// The defaults, with the action bounds, sense radius, ranges and period of `task`.
    pub fn for_task(task: &TaskConfig) -> Self {
        Bug2Config {
            tank_half_size_m: [5.0, 5.0],
            common_max_range_m: task.common_max_range_m,
            v_max_m_s: task.v_max_m_s,
            w_max_rad_s: task.w_max_rad_s,
            sense_radius_m: task.sense_radius_m,
            control_dt_s: task.control_dt_s(),
            footprint_radius_m: 0.36,
            clearance_margin_m: 0.2,
            hit_distance_m: 0.6,
            follow_clearance_m: 0.7,
            stop_distance_m: 0.12,
            reanchor_distance_m: 0.5,
            m_line_tolerance_m: 0.15,
            leave_progress_m: 0.25,
            m_line_lookahead_m: 1.0,
            max_follow_s: 60.0,
            follow_side: FollowSide::Right,
            orbit_standoff_m: 0.8,
            orbit_gain_rad_per_m: 1.5,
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

    /// Refuses a scene whose tank is not the size that positions are decoded for
    /// ([`Bug2Config::tank_half_size_m`]): `what` would place itself and the walls wrongly.
    pub fn check_tank(&self, what: &str, scene: &Scene) -> Result<()> {
        let tank = &scene.tank;
        let [hx, hy] = self.tank_half_size_m;
        if (tank.half_x_m() - hx).abs() > 1e-3 || (tank.half_y_m() - hy).abs() > 1e-3 {
            return Err(Error::State(format!(
                "{what} decodes positions for a {} m x {} m tank \
                 (Bug2Config.tank_half_size_m), scene `{}` has a {} m x {} m one",
                2.0 * hx,
                2.0 * hy,
                scene.name,
                tank.size_x_m,
                tank.size_y_m
            )));
        }
        Ok(())
    }

    /// Half width of the corridor a path needs (m).
    pub(super) fn corridor_half_width_m(&self) -> f32 {
        self.footprint_radius_m + self.clearance_margin_m
    }
}

impl Default for Bug2Config {
    fn default() -> Self {
        Bug2Config::for_task(&TaskConfig::default())
    }
}

/// The m-line: from the anchor to the goal where it was when the line was drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MLine {
    /// Where the vehicle was when the line was drawn (m).
    pub anchor_m: Vec2,
    /// The goal's position then (m).
    pub goal_m: Vec2,
    /// Index of the target it leads to.
    pub target: usize,
}

impl MLine {
    /// Distance (m) from `p_m` to the segment.
    pub fn distance_m(&self, p_m: Vec2) -> f32 {
        p_m.distance(self.closest_point_m(p_m))
    }

    /// The segment's point nearest `p_m`.
    pub fn closest_point_m(&self, p_m: Vec2) -> Vec2 {
        let d = self.goal_m - self.anchor_m;
        let len2 = d.length_squared();
        if len2 <= f32::EPSILON {
            return self.anchor_m;
        }
        let t = ((p_m - self.anchor_m).dot(d) / len2).clamp(0.0, 1.0);
        self.anchor_m + d * t
    }

    /// Whether the line must be re-drawn: another target is pursued, or the goal has moved more
    /// than `reanchor_distance_m` from the line's end.
    pub fn needs_reanchor(&self, target: usize, goal_m: Vec2, reanchor_distance_m: f32) -> bool {
        target != self.target || goal_m.distance(self.goal_m) > reanchor_distance_m
    }

    /// The point `lookahead_m` further along the line than the point nearest `p_m`, clamped
    /// to the line's end.
    fn lookahead_point_m(&self, p_m: Vec2, lookahead_m: f32) -> Vec2 {
        let d = self.goal_m - self.anchor_m;
        let len = d.length();
        if len <= f32::EPSILON {
            return self.goal_m;
        }
        let t = (p_m - self.anchor_m).dot(d) / len;
        let s = (t + lookahead_m).clamp(0.0, len);
        self.anchor_m + d * (s / len)
    }
}

/// Bug2's leave rule: on the m-line (within `tolerance_m`), closer to the goal than the hit
/// point by `progress_m`, and the way to the goal not seen blocked.
pub fn may_leave_boundary(
    m_line_distance_m: f32,
    goal_distance_m: f32,
    hit_goal_distance_m: f32,
    way_clear: bool,
    tolerance_m: f32,
    progress_m: f32,
) -> bool {
    m_line_distance_m <= tolerance_m
        && goal_distance_m <= hit_goal_distance_m - progress_m
        && way_clear
}

/// What the controller is doing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Bug2Mode {
    /// Heading for the goal along the m-line.
    MotionToGoal,
    /// Following an obstacle's boundary since it was hit.
    FollowBoundary {
        /// Distance from the hit point to the goal (m).
        hit_goal_distance_m: f32,
        /// Control steps spent following.
        steps: u32,
    },
}

/// A sector's return near enough to matter, with its wedge's edge points (vehicle frame, m).
///
/// Where a neighbouring sector reads as close or closer, the surface runs on into that
/// neighbour, so this wedge's closest point lies on the shared edge (a wall, or a riser across
/// the boundary): the return is placed there. Otherwise (the wedge holds the nearest point of
/// a surface, or a small object) it may be anywhere in the wedge.
#[derive(Clone, Copy, Debug)]
struct NearReturn {
    lo_rad: f32,
    hi_rad: f32,
    range_m: f32,
    lo_point: Vec2,
    hi_point: Vec2,
    /// The closest point is on the low (high) edge; neither: anywhere in the wedge.
    at_lo: bool,
    at_hi: bool,
}

/// A bearing beyond this (rad, 150 deg) counts as behind (see `steer`).
const BEHIND_RAD: f32 = 5.0 * PI / 6.0;

/// Most returns remembered at once (the oldest goes first).
const MEMORY_POINTS: usize = 48;
/// Returns closer than this (m) to a remembered one refresh it instead of adding another.
const MEMORY_SPACING_M: f32 = 0.15;

/// Bug2 over the observation; see the module docs.
#[derive(Clone, Debug)]
pub struct Bug2Policy {
    config: Bug2Config,
    mode: Bug2Mode,
    m_line: Option<MLine>,
    /// The last boundary point seen on the follow side (world frame, m) and the control
    /// steps since.
    boundary: Option<(Vec2, u32)>,
    /// The sectors read this step and the returns remembered.
    surroundings: Surroundings,
    /// The escape reflex and the braking cap.
    safety: SafetyLayer,
    /// Sign of the last non-zero yaw-rate command (0 before any).
    last_turn: f32,
}

impl Bug2Policy {
    pub fn new(config: Bug2Config) -> Self {
        Bug2Policy {
            surroundings: Surroundings::new(&config),
            config,
            mode: Bug2Mode::MotionToGoal,
            m_line: None,
            boundary: None,
            safety: SafetyLayer::default(),
            last_turn: 0.0,
        }
    }

    /// With [`Bug2Config::for_task`].
    pub fn for_task(task: &TaskConfig) -> Self {
        Bug2Policy::new(Bug2Config::for_task(task))
    }

    pub fn config(&self) -> &Bug2Config {
        &self.config
    }

    /// The current mode.
    pub fn mode(&self) -> Bug2Mode {
        self.mode
    }

    /// The current m-line (None before the first step of an episode).
    pub fn m_line(&self) -> Option<&MLine> {
        self.m_line.as_ref()
    }

    /// Half angle (rad) of the field of view learnt from the observations so far.
    pub fn fov_half_rad(&self) -> f32 {
        self.surroundings.fov_half_rad
    }

    /// Boundary following: the bearing to steer at, or None when no obstacle is seen on the
    /// follow side (the boundary is lost). Scans from the follow side's edge of the field of
    /// view (at most abeam) towards the other side and takes the first clear direction past
    /// the first blocked one; if none is clear, the far edge (turn away on the spot).
    fn follow_bearing_rad(&self) -> Option<f32> {
        let side = self.config.follow_side.sign();
        let edge = self.surroundings.fov_half_rad.min(0.5 * PI);
        let far = self.surroundings.fov_half_rad;
        let step = self.config.scan_step_deg.to_radians().max(1e-3);
        let steps = ((edge + far) / step).ceil() as usize;
        let mut seen_blocked = false;
        for i in 0..=steps {
            let bearing = side * (edge - (i as f32 * step).min(edge + far));
            let clear = self.surroundings.free_distance_m(&self.config, bearing)
                >= self.config.follow_clearance_m;
            if !clear {
                seen_blocked = true;
            } else if seen_blocked {
                return Some(bearing);
            }
        }
        // Nothing blocked in the scan: lost. Everything blocked past the first block: turn
        // towards the far side.
        seen_blocked.then_some(-side * far)
    }

    /// Remembers the closest return on the follow side (or ahead) within following reach, in
    /// the world frame, and ages the memory otherwise.
    fn remember_boundary(&mut self, view: &View) {
        let side = self.config.follow_side.sign();
        let reach_m = self.config.corridor_half_width_m() + self.config.follow_clearance_m;
        let ahead_rad = 15f32.to_radians();
        let closest = self
            .surroundings
            .near
            .iter()
            .filter(|r| r.range_m < reach_m)
            .map(|r| (r, 0.5 * (r.lo_rad + r.hi_rad)))
            .filter(|(_, mid)| mid * side > 0.0 || mid.abs() < ahead_rad)
            .min_by(|a, b| a.0.range_m.total_cmp(&b.0.range_m));
        match closest {
            Some((r, mid)) => {
                let heading = view.yaw_rad + mid;
                let point = view.position_m + Vec2::new(heading.cos(), heading.sin()) * r.range_m;
                self.boundary = Some((point, 0));
            }
            None => {
                if let Some((_, age)) = self.boundary.as_mut() {
                    *age = age.saturating_add(1);
                }
            }
        }
    }

    /// Lost boundary: orbit the remembered boundary point at the standoff distance, keeping
    /// it on the follow side; None when nothing recent is remembered.
    fn orbit_bearing_rad(&self, view: &View) -> Option<f32> {
        let cfg = &self.config;
        let (point, age) = self.boundary?;
        if age as f32 * cfg.control_dt_s > cfg.boundary_memory_s {
            return None;
        }
        let to = point - view.position_m;
        let distance_m = to.length();
        let bearing = wrap_angle_rad(to.y.atan2(to.x) - view.yaw_rad);
        // Tangent (90 deg off the point) at the standoff; nearer turns away, farther towards.
        let offset = (0.5 * PI + cfg.orbit_gain_rad_per_m * (cfg.orbit_standoff_m - distance_m))
            .clamp(PI / 6.0, 2.0 * PI / 3.0);
        Some(wrap_angle_rad(bearing - cfg.follow_side.sign() * offset))
    }

    /// Whether the way along `bearing_rad` (relative) is blocked short of `needed_m`: by the
    /// sectors inside the field of view; outside it, by the remembered returns, each standing
    /// for an obstacle [`Bug2Config::memory_point_radius_m`] wide (what was followed is still
    /// there when it drops out of the sonar's view).
    fn way_blocked(&self, view: &View, bearing_rad: f32, needed_m: f32) -> bool {
        if bearing_rad.abs() <= self.surroundings.fov_half_rad {
            return self.surroundings.free_distance_m(&self.config, bearing_rad) < needed_m;
        }
        self.surroundings
            .remembered_free_distance_m(&self.config, view, bearing_rad)
            < needed_m
    }

    /// Re-draws the m-line from `p_m` to `goal_m`.
    fn anchor(&mut self, p_m: Vec2, goal_m: Vec2, target: usize) {
        self.m_line = Some(MLine {
            anchor_m: p_m,
            goal_m,
            target,
        });
    }
}

/// What the range sectors say about the vehicle's surroundings, this step and remembered:
/// the field of view learnt so far, the near returns, and recent returns in the world frame.
/// Shared by Bug2 and the [`SafetyGuard`](super::guard::SafetyGuard).
#[derive(Clone, Debug)]
pub(super) struct Surroundings {
    /// Half angle of the field of view learnt so far this episode (rad).
    pub(super) fov_half_rad: f32,
    /// Recent near returns in the world frame (m) and the control steps since each was seen,
    /// at most [`MEMORY_POINTS`].
    pub(super) memory: Vec<(Vec2, u32)>,
    /// This step's near returns.
    near: Vec<NearReturn>,
}

impl Surroundings {
    pub(super) fn new(cfg: &Bug2Config) -> Self {
        Surroundings {
            fov_half_rad: cfg.assumed_fov_half_deg.to_radians(),
            memory: Vec::with_capacity(MEMORY_POINTS),
            near: Vec::with_capacity(32),
        }
    }

    /// Forgets everything, for a new episode.
    pub(super) fn reset(&mut self, cfg: &Bug2Config) {
        self.memory.clear();
        self.near.clear();
        self.fov_half_rad = cfg.assumed_fov_half_deg.to_radians();
    }

    /// The motion limits for the field of view learnt so far.
    pub(super) fn limits(&self, cfg: &Bug2Config) -> MotionLimits {
        if self.fov_half_rad <= cfg.narrow_fov_max_half_deg.to_radians() + 1e-3 {
            cfg.narrow_fov
        } else {
            cfg.wide_fov
        }
    }
    /// Widens the learnt field of view to every sector that returns something, and collects
    /// the returns near enough to matter.
    pub(super) fn read_sectors(&mut self, cfg: &Bug2Config, sectors: &[f32]) {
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
    pub(super) fn free_distance_m(&self, cfg: &Bug2Config, bearing_rad: f32) -> f32 {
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
    pub(super) fn remember_returns(&mut self, cfg: &Bug2Config, view: &View) {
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
    /// obstacle [`Bug2Config::memory_point_radius_m`] wide.
    pub(super) fn remembered_free_distance_m(
        &self,
        cfg: &Bug2Config,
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
    pub(super) fn nearest_return(&self, view: &View) -> Option<(f32, f32)> {
        self.memory
            .iter()
            .map(|(q, _)| *q - view.position_m)
            .min_by(|a, b| a.length_squared().total_cmp(&b.length_squared()))
            .map(|to| (wrap_angle_rad(to.y.atan2(to.x) - view.yaw_rad), to.length()))
    }
}

/// How the escape reflex of [`SafetyLayer::apply`] judges the nearest return.
#[derive(Clone, Copy, Debug)]
pub(super) struct EscapeRule {
    pub(super) also_near: Option<(f32, f32)>,
    pub(super) behind_rad: f32,
}

impl EscapeRule {
    /// Bug2's: the sensed and remembered returns only; moves off once the return is abeam.
    pub(super) const BUG2: EscapeRule = EscapeRule {
        also_near: None,
        behind_rad: 0.5 * PI,
    };
}

/// The escape reflex and the braking cap, applied over any command: Bug2's own, and any
/// policy's through the [`SafetyGuard`](super::guard::SafetyGuard).
#[derive(Clone, Debug, Default)]
pub(super) struct SafetyLayer {
    /// While escaping, the sign of the turn chosen when the escape began.
    escape_turn: Option<f32>,
}

impl SafetyLayer {
    /// The command `(v, w)` made safe. `away_when_stopped` is the turn's sign when the way
    /// ahead is blocked and the command turns too slowly; None: towards the freer side.
    /// `escape.also_near` is a return known besides the sensed and remembered ones (bearing
    /// relative to the heading (rad), distance (m)), and an escape turns on the spot until
    /// the nearest return lies at least `escape.behind_rad` off the bow, then moves off.
    pub(super) fn apply(
        &mut self,
        surroundings: &Surroundings,
        cfg: &Bug2Config,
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
pub(super) fn wrap_angle_rad(a: f32) -> f32 {
    let mut a = a % TAU;
    if a > PI {
        a -= TAU;
    } else if a <= -PI {
        a += TAU;
    }
    a
}

/// The vehicle and goal as the observation shows them (metres, radians).
pub(super) struct View {
    pub(super) position_m: Vec2,
    pub(super) yaw_rad: f32,
    goal_index: usize,
    goal_m: Vec2,
}

impl View {
    /// None if the observation is too short for its layout (a broken caller).
    pub(super) fn decode(observation: &Observation, config: &Bug2Config) -> Option<View> {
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

impl Policy for Bug2Policy {
    fn name(&self) -> &str {
        "bug2"
    }

    /// Refuses a tank of another size than the configured one (see
    /// [`Bug2Config::check_tank`]).
    fn check(&self, env: &MonitoringEnv) -> Result<()> {
        self.config.check_tank("policy bug2", env.scene())
    }

    fn reset(&mut self, _seed: u64) {
        self.mode = Bug2Mode::MotionToGoal;
        self.m_line = None;
        self.boundary = None;
        self.surroundings.reset(&self.config);
        self.safety = SafetyLayer::default();
        self.last_turn = 0.0;
    }

    /// Bug2's action; `Action::IDLE` for an observation too short for its layout.
    fn act(&mut self, observation: &Observation) -> Action {
        let Some(view) = View::decode(observation, &self.config) else {
            return Action::IDLE;
        };
        self.surroundings
            .read_sectors(&self.config, observation.sectors());
        self.remember_boundary(&view);
        self.surroundings.remember_returns(&self.config, &view);
        // A copy (plain numbers) so that the state can change below.
        let cfg = self.config;
        let limits = self.surroundings.limits(&self.config);
        let p = view.position_m;
        let goal_distance_m = p.distance(view.goal_m);

        // Re-anchor on a new target or a goal that has moved away from the line's end.
        let target_changed = self.m_line.is_none_or(|l| l.target != view.goal_index);
        let reanchor = self.m_line.is_none_or(|l| {
            l.needs_reanchor(view.goal_index, view.goal_m, cfg.reanchor_distance_m)
        });
        if reanchor {
            self.anchor(p, view.goal_m, view.goal_index);
        }
        let Some(line) = self.m_line else {
            return Action::IDLE;
        };

        // Where motion to goal steers: along the m-line, at the goal itself near its end.
        let aim_m = if goal_distance_m <= cfg.m_line_lookahead_m
            || line.goal_m.distance(line.closest_point_m(p)) <= cfg.m_line_lookahead_m
        {
            view.goal_m
        } else {
            line.lookahead_point_m(p, cfg.m_line_lookahead_m)
        };
        let aim = aim_m - p;
        let aim_bearing = wrap_angle_rad(aim.y.atan2(aim.x) - view.yaw_rad);
        let goal = view.goal_m - p;
        let goal_bearing = wrap_angle_rad(goal.y.atan2(goal.x) - view.yaw_rad);
        // The free distance a way needs: up to the hit distance, and no further than where the
        // goal comes within the sense radius.
        let needed_m = (goal_distance_m - 0.8 * cfg.sense_radius_m)
            .max(0.0)
            .min(cfg.hit_distance_m);

        // Mode changes. A new line is a new Bug2 run from here: motion to goal, unless the
        // vehicle is following and the way is still blocked, in which case here is the new
        // line's hit point.
        if reanchor {
            self.mode = match self.mode {
                Bug2Mode::FollowBoundary { steps, .. }
                    if !target_changed && self.way_blocked(&view, goal_bearing, needed_m) =>
                {
                    Bug2Mode::FollowBoundary {
                        hit_goal_distance_m: goal_distance_m,
                        steps,
                    }
                }
                _ => Bug2Mode::MotionToGoal,
            };
        }
        self.mode = match self.mode {
            Bug2Mode::MotionToGoal if self.way_blocked(&view, aim_bearing, needed_m) => {
                Bug2Mode::FollowBoundary {
                    hit_goal_distance_m: goal_distance_m,
                    steps: 0,
                }
            }
            Bug2Mode::MotionToGoal => Bug2Mode::MotionToGoal,
            Bug2Mode::FollowBoundary {
                hit_goal_distance_m,
                steps,
            } => {
                if may_leave_boundary(
                    line.distance_m(p),
                    goal_distance_m,
                    hit_goal_distance_m,
                    !self.way_blocked(&view, goal_bearing, needed_m),
                    cfg.m_line_tolerance_m,
                    cfg.leave_progress_m,
                ) {
                    Bug2Mode::MotionToGoal
                } else if (steps + 1) as f32 * cfg.control_dt_s > cfg.max_follow_s {
                    // Given up: a fresh line from here; motion to goal hits again if need be.
                    self.anchor(p, view.goal_m, view.goal_index);
                    Bug2Mode::MotionToGoal
                } else {
                    Bug2Mode::FollowBoundary {
                        hit_goal_distance_m,
                        steps: steps + 1,
                    }
                }
            }
        };

        // The command for the mode.
        let side = cfg.follow_side.sign();
        let (mut v, mut w) = match self.mode {
            Bug2Mode::MotionToGoal => steer(
                aim_bearing,
                limits.cruise_speed_m_s,
                self.last_turn,
                &cfg,
                &limits,
            ),
            Bug2Mode::FollowBoundary { .. } => match self
                .follow_bearing_rad()
                .or_else(|| self.orbit_bearing_rad(&view))
            {
                Some(bearing) => steer(
                    bearing,
                    limits.follow_speed_m_s,
                    self.last_turn,
                    &cfg,
                    &limits,
                ),
                None => {
                    // Lost: arc towards the follow side to find the boundary again.
                    let v = limits.follow_speed_m_s;
                    let w =
                        (v / limits.lost_arc_radius_m.max(1e-3)).min(limits.max_turn_rate_rad_s);
                    (v, side * w)
                }
            },
        };

        // The safety layer, over every mode; stopped for what is ahead, a boundary follower
        // turns away from its follow side, motion to goal towards the freer side.
        let away_when_stopped = match self.mode {
            Bug2Mode::FollowBoundary { .. } => Some(-side),
            Bug2Mode::MotionToGoal => None,
        };
        (v, w) = self.safety.apply(
            &self.surroundings,
            &cfg,
            &limits,
            &view,
            (v, w),
            away_when_stopped,
            EscapeRule::BUG2,
        );
        if w != 0.0 {
            self.last_turn = w.signum();
        }
        Action {
            v_m_s: v.clamp(0.0, cfg.v_max_m_s),
            w_rad_s: w.clamp(-cfg.w_max_rad_s, cfg.w_max_rad_s),
        }
    }
}

/// Speed and yaw rate to turn onto `bearing_rad` (relative): proportional turn, and a speed
/// that falls with the heading error so that the vehicle turns before it moves off the
/// corridor it checked (nearly on the spot past 90 deg).
/// Past [`BEHIND_RAD`] the bearing flips between about +pi and -pi from step to step; there
/// the turn goes on in the direction of `last_turn` (the sign of the last yaw-rate command),
/// so that the vehicle does not dither on the spot.
fn steer(
    bearing_rad: f32,
    speed_m_s: f32,
    last_turn: f32,
    cfg: &Bug2Config,
    limits: &MotionLimits,
) -> (f32, f32) {
    let w = if bearing_rad.abs() > BEHIND_RAD && last_turn != 0.0 {
        last_turn.signum() * limits.max_turn_rate_rad_s
    } else {
        (cfg.heading_gain_per_s * bearing_rad)
            .clamp(-limits.max_turn_rate_rad_s, limits.max_turn_rate_rad_s)
    };
    let c = bearing_rad.cos().max(0.0);
    (speed_m_s * c * c, w)
}
