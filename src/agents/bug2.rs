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
//!   [`SafetyConfig::stop_distance_m`] the vehicle stops and turns away.
//!
//! # Obstacles from sectors
//! The sectors are read, and near returns remembered, by the safety layer that Bug2 shares with
//! the guard ([`safety`](super::safety)), which also holds the escape reflex and the braking
//! cap; Bug2's own part is the m-line, the modes and the boundary following.
//!
//! # Domains
//! Sectors outside the sensor's field of view read 1.0, the same as "nothing in range", so the
//! policy learns its field of view from the observation: the widest sector that has ever
//! returned something this episode (the LiDAR's +-135 deg shows walls at once; the sonar never
//! returns outside +-45 deg). Until it knows better it assumes the narrow one. With a narrow
//! field of view it uses the slower [`SafetyConfig::narrow_fov`] limits, which suit the water
//! dynamics; with a wide one, [`SafetyConfig::wide_fov`].
//!
//! Cost: about a microsecond per step (no allocation after the first step).

use std::f32::consts::PI;

use crate::error::Result;
use crate::math::Vec2;
use crate::physics::vehicle::VehicleParams;
use crate::scene::{Scene, TaskConfig};
use crate::task::{Action, Observation};

use super::safety::{EscapeRule, SafetyLayer, Surroundings, View, wrap_angle_rad};
pub use super::safety::{MotionLimits, SafetyConfig};
use super::{Policy, VerticalPursuit};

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

/// Parameters of [`Bug2Policy`]. [`Bug2Config::for_task`] takes the bounds and scales from a
/// scene's task; the other defaults are documented per field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bug2Config {
    /// The safety layer's settings (shared with the guard): the tank, the vehicle's
    /// footprint and clearances, what is remembered, the motion limits.
    pub safety: SafetyConfig,
    /// Sense radius of the task (m): a goal this close needs no clear way to it.
    pub sense_radius_m: f32,
    /// Motion to goal hits an obstacle when the free distance towards the goal is below this
    /// (m). Default 0.6 m.
    pub hit_distance_m: f32,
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
    /// In the 3-D task, diving and surfacing to the goal's height (none in the 2-D task).
    pub vertical: VerticalPursuit,
}

impl Bug2Config {
    /// The defaults, with the action bounds, sense radius, ranges and period of `task`.
    pub fn for_task(task: &TaskConfig) -> Self {
        Bug2Config {
            safety: SafetyConfig::for_task(task),
            sense_radius_m: task.sense_radius_m,
            hit_distance_m: 0.6,
            reanchor_distance_m: 0.5,
            m_line_tolerance_m: 0.15,
            leave_progress_m: 0.25,
            m_line_lookahead_m: 1.0,
            max_follow_s: 60.0,
            follow_side: FollowSide::Right,
            orbit_standoff_m: 0.8,
            orbit_gain_rad_per_m: 1.5,
            vertical: VerticalPursuit::for_task(task),
        }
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

/// A bearing beyond this (rad, 150 deg) counts as behind (see `steer`).
const BEHIND_RAD: f32 = 5.0 * PI / 6.0;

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
            surroundings: Surroundings::new(&config.safety),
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
        let step = self.config.safety.scan_step_deg.to_radians().max(1e-3);
        let steps = ((edge + far) / step).ceil() as usize;
        let mut seen_blocked = false;
        for i in 0..=steps {
            let bearing = side * (edge - (i as f32 * step).min(edge + far));
            let clear = self
                .surroundings
                .free_distance_m(&self.config.safety, bearing)
                >= self.config.safety.follow_clearance_m;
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
        let reach_m =
            self.config.safety.corridor_half_width_m() + self.config.safety.follow_clearance_m;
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
        if age as f32 * cfg.safety.control_dt_s > cfg.safety.boundary_memory_s {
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
    /// for an obstacle [`SafetyConfig::memory_point_radius_m`] wide (what was followed is still
    /// there when it drops out of the sonar's view).
    fn way_blocked(&self, view: &View, bearing_rad: f32, needed_m: f32) -> bool {
        if bearing_rad.abs() <= self.surroundings.fov_half_rad {
            return self
                .surroundings
                .free_distance_m(&self.config.safety, bearing_rad)
                < needed_m;
        }
        self.surroundings
            .remembered_free_distance_m(&self.config.safety, view, bearing_rad)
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

impl Policy for Bug2Policy {
    fn name(&self) -> &str {
        "bug2"
    }

    /// Fits the safety layer to the tank and the vehicle ([`SafetyConfig::fit`]).
    fn prepare(&mut self, scene: &Scene, vehicle: &VehicleParams) -> Result<()> {
        self.config.safety.fit(scene, vehicle);
        Ok(())
    }

    fn reset(&mut self, _seed: u64) {
        self.mode = Bug2Mode::MotionToGoal;
        self.m_line = None;
        self.boundary = None;
        self.surroundings.reset(&self.config.safety);
        self.safety = SafetyLayer::default();
        self.last_turn = 0.0;
    }

    /// Bug2's action; `Action::IDLE` for an observation too short for its layout.
    fn act(&mut self, observation: &Observation) -> Action {
        let Some(view) = View::decode(observation, &self.config.safety) else {
            return Action::IDLE;
        };
        self.surroundings
            .read_sectors(&self.config.safety, observation.sectors());
        self.remember_boundary(&view);
        self.surroundings
            .remember_returns(&self.config.safety, &view);
        // A copy (plain numbers) so that the state can change below.
        let cfg = self.config;
        let limits = self.surroundings.limits(&self.config.safety);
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
                } else if (steps + 1) as f32 * cfg.safety.control_dt_s > cfg.max_follow_s {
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
            &cfg.safety,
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
            v_m_s: v.clamp(0.0, cfg.safety.v_max_m_s),
            w_rad_s: w.clamp(-cfg.safety.w_max_rad_s, cfg.safety.w_max_rad_s),
            climb_m_s: cfg.vertical.climb_m_s(observation, view.goal_index),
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
        (cfg.safety.heading_gain_per_s * bearing_rad)
            .clamp(-limits.max_turn_rate_rad_s, limits.max_turn_rate_rad_s)
    };
    let c = bearing_rad.cos().max(0.0);
    (speed_m_s * c * c, w)
}
