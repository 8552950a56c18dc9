//! A privileged reference policy, not in the paper: how well one can do when the true target
//! positions, their future paths, the vehicle's state and the scene are all known.
//!
//! # What it does
//! - **Which target next** (every [`OracleConfig::replan_period_steps`] control steps): for
//!   each order of visiting up to three targets, chained interception times are computed, and
//!   the order with the least uncertainty, integrated over time and summed over all targets
//!   until the last visit of the slowest order, wins; its first target is pursued. A small
//!   hysteresis keeps the current target against near ties.
//! - **Interception**: the earliest `tau` at which the target's future position is within
//!   reach, `|g(t + tau) - p| - r <= v_eff (tau - t_turn)`, with `r` the sense radius less a
//!   margin, `v_eff` what the vehicle really reaches in the domain
//!   ([`OracleConfig::air`], [`OracleConfig::water`]) and `t_turn` the time to turn onto the
//!   line of sight. Found by stepping `tau` by the slack over its largest rate of fall (so
//!   the first root cannot be stepped over), then refined by bisection.
//! - **Route**: the straight line to the interception point if it clears the obstacles
//!   inflated by the footprint and a margin, else grid A* (8-connected, octile heuristic) over
//!   that inflated map, string-pulled to its corners. The map is built once per episode from
//!   the scene's signed clearance, so any obstacle shape works.
//! - **Following**: pure pursuit of the route's next corner (the segment to it was checked at
//!   the last replan; cutting towards a later corner could clip a riser), steering on the
//!   curvature `2 sin(alpha) / L` of a look-ahead circle, turning on the spot when the corner
//!   is well off the bow and slowing in turns. A guard stops forward motion whose arc would
//!   bring the footprint within [`OracleConfig::guard_clearance_m`] of a wall or obstacle
//!   (true clearance, from the same map) and turns towards the freer side; inside the inflation,
//!   A* may cross inflated cells at a cost, so a vehicle pushed close plans its way out.
//!
//! Cost: about 5 us per step on average. A replan (once a second, and after each visit)
//! searches interception times for every order of three targets, about 50 us; A* only runs
//! when the straight line is blocked.
//!
//! Interception times ignore detours around obstacles (the risers are small against the tank)
//! and targets reset on the way (a bonus the plan does not count on).
//!
//! [`Policy::act`] without privileged access returns [`Action::IDLE`]: there is nothing an
//! oracle can do from the observation alone.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use crate::math::{EulerRot, Vec2};
use crate::scene::{Domain, Scene, TaskConfig};
use crate::targets::TargetSet;
use crate::task::{Action, MonitoringEnv, Observation};

use super::safety::wrap_angle_rad;
use super::{Policy, VerticalPursuit};

/// What the vehicle reaches in one domain, and how the oracle drives there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DomainTuning {
    /// Mean speed over a leg, for interception (m/s): below top speed, for acceleration and
    /// turns.
    pub effective_speed_m_s: f32,
    /// Turn rate assumed for interception (rad/s).
    pub effective_turn_rate_rad_s: f32,
    /// Forward-speed set-point when cruising (m/s).
    pub cruise_speed_m_s: f32,
    /// Pure-pursuit look-ahead (m): the radius whose curvature steers onto the next corner.
    pub lookahead_m: f32,
    /// Deceleration assumed by the clearance guard (m/s^2).
    pub brake_decel_m_s2: f32,
}

/// Parameters of [`OraclePolicy`]; defaults documented per field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OracleConfig {
    /// Replan (target order, interception point, route) every this many control steps, and
    /// at once after the pursued target is reset. Default 10 (1 Hz at 10 Hz control: a replan
    /// costs about 50 us, and 2 Hz or 0.2 Hz gave the same mean sigma).
    pub replan_period_steps: u32,
    /// Aim to come this far inside the sense radius (m). Default 0.25 m.
    pub sense_margin_m: f32,
    /// Cell size of the planning map (m). Default 0.1 m.
    pub grid_resolution_m: f32,
    /// Routes keep this much clearance beyond the footprint (m). Default 0.2 m.
    pub inflation_margin_m: f32,
    /// The guard stops forward motion when the footprint would come within this of a wall or
    /// obstacle (m). Default 0.1 m.
    pub guard_clearance_m: f32,
    /// Interception search: smallest step over `tau` (s), refined by bisection after.
    /// Default 1 s.
    pub intercept_step_s: f32,
    /// Interception search: give up beyond this `tau` (s). Default 300 s.
    pub intercept_max_s: f32,
    /// Keep the current target unless another order is better by this fraction. Default 2 %.
    pub switch_hysteresis: f32,
    /// A route corner counts as reached within this distance (m). Default 0.3 m.
    pub corner_capture_m: f32,
    /// Yaw-rate limit used (rad/s). Default 0.5 rad/s (the task's bound).
    pub max_turn_rate_rad_s: f32,
    /// In air. Defaults: 0.45 m/s effective, 0.45 rad/s, cruise 0.5 m/s, 0.6 m look-ahead,
    /// 1.5 m/s^2.
    pub air: DomainTuning,
    /// Under water, where the vehicle tops out near 0.28 m/s. Defaults: 0.25 m/s effective,
    /// 0.4 rad/s, cruise 0.5 m/s (the controller saturates), 0.5 m look-ahead, 0.5 m/s^2.
    pub water: DomainTuning,
    /// Skip the choice of order: always go for the target the task flags as pursued (the one
    /// of highest sigma, as pursuit does), intercepted and routed as the oracle does. What the
    /// oracle adds to pursuit apart from the order of visits (`oracle-pursued`). Default off.
    pub follow_pursued: bool,
}

impl OracleConfig {
    /// The defaults, with the task's yaw-rate bound.
    pub fn for_task(task: &TaskConfig) -> Self {
        OracleConfig {
            replan_period_steps: 10,
            sense_margin_m: 0.25,
            grid_resolution_m: 0.1,
            inflation_margin_m: 0.2,
            guard_clearance_m: 0.1,
            intercept_step_s: 1.0,
            intercept_max_s: 300.0,
            switch_hysteresis: 0.02,
            corner_capture_m: 0.3,
            max_turn_rate_rad_s: task.w_max_rad_s,
            air: DomainTuning {
                effective_speed_m_s: 0.45,
                effective_turn_rate_rad_s: 0.45,
                cruise_speed_m_s: task.v_max_m_s,
                lookahead_m: 0.6,
                brake_decel_m_s2: 1.5,
            },
            water: DomainTuning {
                effective_speed_m_s: 0.25,
                effective_turn_rate_rad_s: 0.4,
                cruise_speed_m_s: task.v_max_m_s,
                lookahead_m: 0.5,
                brake_decel_m_s2: 0.5,
            },
            follow_pursued: false,
        }
    }

    pub fn tuning(&self, domain: Domain) -> &DomainTuning {
        match domain {
            Domain::Air => &self.air,
            Domain::Water => &self.water,
        }
    }
}

impl Default for OracleConfig {
    fn default() -> Self {
        OracleConfig::for_task(&TaskConfig::default())
    }
}

/// The planning map: per cell, the true clearance (m) from its centre to the nearest wall or
/// obstacle.
#[derive(Clone, Debug)]
struct ClearanceGrid {
    origin_m: Vec2,
    resolution_m: f32,
    nx: usize,
    ny: usize,
    clearance_m: Vec<f32>,
    /// Clearance a route needs: footprint + inflation margin.
    route_clearance_m: f32,
    /// Clearance below which a cell is not entered at all: footprint + guard clearance.
    /// Cells between the two are entered only at a cost, to get out of them.
    hard_clearance_m: f32,
}

impl ClearanceGrid {
    fn new(
        scene: &Scene,
        resolution_m: f32,
        route_clearance_m: f32,
        hard_clearance_m: f32,
    ) -> Self {
        let (hx, hy) = (scene.tank.half_x_m(), scene.tank.half_y_m());
        let resolution_m = resolution_m.max(0.02);
        let nx = ((2.0 * hx / resolution_m).ceil() as usize).max(1);
        let ny = ((2.0 * hy / resolution_m).ceil() as usize).max(1);
        let origin_m = Vec2::new(-hx, -hy);
        let mut clearance_m = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let c = origin_m + Vec2::new(i as f32 + 0.5, j as f32 + 0.5) * resolution_m;
                clearance_m.push(scene.clearance_m([c.x, c.y]));
            }
        }
        ClearanceGrid {
            origin_m,
            resolution_m,
            nx,
            ny,
            clearance_m,
            route_clearance_m,
            hard_clearance_m,
        }
    }

    fn cell_of(&self, p_m: Vec2) -> (usize, usize) {
        let q = (p_m - self.origin_m) / self.resolution_m;
        let i = (q.x.max(0.0) as usize).min(self.nx - 1);
        let j = (q.y.max(0.0) as usize).min(self.ny - 1);
        (i, j)
    }

    fn center_m(&self, i: usize, j: usize) -> Vec2 {
        self.origin_m + Vec2::new(i as f32 + 0.5, j as f32 + 0.5) * self.resolution_m
    }

    fn index(&self, i: usize, j: usize) -> usize {
        j * self.nx + i
    }

    /// Clearance (m) at a point (its cell's centre value; outside the tank: negative).
    fn clearance_at_m(&self, p_m: Vec2) -> f32 {
        let q = (p_m - self.origin_m) / self.resolution_m;
        if q.x < 0.0 || q.y < 0.0 || q.x >= self.nx as f32 || q.y >= self.ny as f32 {
            return -1.0;
        }
        let (i, j) = self.cell_of(p_m);
        self.clearance_m[self.index(i, j)]
    }

    fn routable(&self, i: usize, j: usize) -> bool {
        self.clearance_m[self.index(i, j)] >= self.route_clearance_m
    }

    /// Cost factor of entering a cell: 1 where routable, [`ESCAPE_COST`] where only the hard
    /// clearance holds (so a vehicle pushed inside the inflation finds the quickest way out),
    /// None where not even that holds.
    fn step_factor(&self, i: usize, j: usize) -> Option<f32> {
        let c = self.clearance_m[self.index(i, j)];
        if c >= self.route_clearance_m {
            Some(1.0)
        } else if c >= self.hard_clearance_m {
            Some(ESCAPE_COST)
        } else {
            None
        }
    }

    /// Whether the segment keeps the route clearance (sampled at half-cell steps).
    fn segment_routable(&self, a_m: Vec2, b_m: Vec2) -> bool {
        let length = a_m.distance(b_m);
        let samples = ((length / (0.5 * self.resolution_m)).ceil() as usize).max(1);
        (0..=samples).all(|k| {
            let p = a_m.lerp(b_m, k as f32 / samples as f32);
            self.clearance_at_m(p) >= self.route_clearance_m
        })
    }

    /// The routable cell centre nearest `p_m` within `radius_m`, or None.
    fn nearest_routable_m(&self, p_m: Vec2, radius_m: f32) -> Option<Vec2> {
        let (ci, cj) = self.cell_of(p_m);
        if self.routable(ci, cj) {
            return Some(p_m);
        }
        let r = (radius_m / self.resolution_m).ceil() as isize;
        let mut best: Option<(f32, Vec2)> = None;
        for dj in -r..=r {
            for di in -r..=r {
                let (i, j) = (ci as isize + di, cj as isize + dj);
                if i < 0 || j < 0 || i >= self.nx as isize || j >= self.ny as isize {
                    continue;
                }
                let (i, j) = (i as usize, j as usize);
                if !self.routable(i, j) {
                    continue;
                }
                let c = self.center_m(i, j);
                let d = c.distance_squared(p_m);
                if d <= radius_m * radius_m && best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, c));
                }
            }
        }
        best.map(|(_, c)| c)
    }

    /// A* from `start_m` to `goal_m` over routable cells, and at a cost through cells that
    /// only keep the hard clearance (the start cell is always allowed), so that a vehicle
    /// pushed close to something still plans its way out.
    /// Returns the string-pulled corners after the start, ending at `goal_m`; None if the
    /// goal cannot be reached.
    fn route(&self, start_m: Vec2, goal_m: Vec2) -> Option<Vec<Vec2>> {
        let (si, sj) = self.cell_of(start_m);
        let (gi, gj) = self.cell_of(goal_m);
        if !self.routable(gi, gj) {
            return None;
        }
        let n = self.nx * self.ny;
        let start = self.index(si, sj);
        let goal = self.index(gi, gj);
        let mut g_cost = vec![f32::INFINITY; n];
        let mut parent = vec![usize::MAX; n];
        let mut closed = vec![false; n];
        let mut open = BinaryHeap::new();
        let h = |i: usize, j: usize| {
            let dx = (i as f32 - gi as f32).abs();
            let dy = (j as f32 - gj as f32).abs();
            dx.max(dy) + (std::f32::consts::SQRT_2 - 1.0) * dx.min(dy)
        };
        g_cost[start] = 0.0;
        open.push(OpenNode {
            f: h(si, sj),
            cell: start,
        });
        while let Some(OpenNode { cell, .. }) = open.pop() {
            if closed[cell] {
                continue;
            }
            closed[cell] = true;
            if cell == goal {
                break;
            }
            let (i, j) = ((cell % self.nx) as isize, (cell / self.nx) as isize);
            for &(di, dj) in &crate::path_length::GRID_MOVES[..8] {
                let (ni, nj) = (i + di, j + dj);
                if ni < 0 || nj < 0 || ni >= self.nx as isize || nj >= self.ny as isize {
                    continue;
                }
                let (ni, nj) = (ni as usize, nj as usize);
                let Some(factor) = self.step_factor(ni, nj) else {
                    continue;
                };
                // No corner cutting: a diagonal step needs both side cells.
                if di != 0
                    && dj != 0
                    && (self.step_factor(ni, j as usize).is_none()
                        || self.step_factor(i as usize, nj).is_none())
                {
                    continue;
                }
                let next = self.index(ni, nj);
                let step = if di != 0 && dj != 0 {
                    std::f32::consts::SQRT_2
                } else {
                    1.0
                };
                let cost = g_cost[cell] + step * factor;
                if cost < g_cost[next] {
                    g_cost[next] = cost;
                    parent[next] = cell;
                    open.push(OpenNode {
                        f: cost + h(ni, nj),
                        cell: next,
                    });
                }
            }
        }
        if !closed[goal] {
            return None;
        }
        let mut cells = vec![goal];
        while let Some(&c) = cells.last() {
            if c == start {
                break;
            }
            cells.push(parent[c]);
        }
        cells.reverse();
        let points: Vec<Vec2> = cells
            .iter()
            .map(|&c| self.center_m(c % self.nx, c / self.nx))
            .collect();
        // String pulling: from each corner, jump to the farthest point still in sight (from a
        // start inside the inflation, nothing is in sight: the path's own cells lead out).
        let mut corners = Vec::new();
        let mut from = start_m;
        let mut k = 0;
        while k + 1 < points.len() {
            let mut far = k + 1;
            while far + 1 < points.len() && self.segment_routable(from, points[far + 1]) {
                far += 1;
            }
            corners.push(points[far]);
            from = points[far];
            k = far;
        }
        if let Some(last) = corners.last_mut() {
            *last = goal_m;
        } else {
            corners.push(goal_m);
        }
        Some(corners)
    }
}

/// The guard looks this far past the stopping time along the commanded arc (s).
const GUARD_MARGIN_S: f32 = 0.5;
/// Points checked along the guard's arc.
const GUARD_SAMPLES: usize = 8;

/// Cost factor of a step into a cell inside the inflation (see `ClearanceGrid::step_factor`).
const ESCAPE_COST: f32 = 10.0;

/// A* open-list entry, ordered so that the max-heap pops the lowest `f`.
#[derive(Clone, Copy, Debug)]
struct OpenNode {
    f: f32,
    cell: usize,
}

impl PartialEq for OpenNode {
    fn eq(&self, other: &Self) -> bool {
        self.f.total_cmp(&other.f) == Ordering::Equal
    }
}
impl Eq for OpenNode {}
impl PartialOrd for OpenNode {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for OpenNode {
    fn cmp(&self, other: &Self) -> Ordering {
        other.f.total_cmp(&self.f)
    }
}

/// Where and when a leg of a plan ends.
#[derive(Clone, Copy, Debug)]
struct Leg {
    /// Time from now of the visit (s).
    at_s: f32,
    /// Where the target is then (m).
    target_m: Vec2,
    /// Where the vehicle is then, at the rim of the sense disk (m).
    vehicle_m: Vec2,
    /// The vehicle's heading then (rad).
    heading_rad: f32,
}

/// The most maps of a team's vehicles to the targets [`OraclePolicy::joint_assignment`] scores
/// one by one (3 targets: teams of up to 6 vehicles).
pub const JOINT_PLANS_MAX: u64 = 729;

/// An order of visits being built: the targets so far, their visit times (s from now), the
/// last leg, and the first leg's interception point.
#[derive(Clone, Debug)]
struct PartialPlan {
    order: Vec<usize>,
    times_s: Vec<f32>,
    last: Leg,
    first_goal_m: Option<Vec2>,
}

/// The oracle; see the module docs.
#[derive(Clone, Debug)]
pub struct OraclePolicy {
    config: OracleConfig,
    grid: Option<ClearanceGrid>,
    /// The target pursued and where it will be met (m).
    goal: Option<(usize, Vec2)>,
    /// The route's corners to the goal (m).
    route: Vec<Vec2>,
    steps_since_plan: u32,
    /// Sign of the last non-zero yaw-rate command (0 before any).
    last_turn: f32,
    /// The target the latest observation flags as pursued (the task's, or a team's
    /// assignment: [`crate::agents::team`]), which `follow_pursued` goes for.
    flagged: Option<usize>,
}

impl OraclePolicy {
    /// The target it is going for now (after its last `act_privileged`), if any.
    pub fn goal_target(&self) -> Option<usize> {
        self.goal.map(|(i, _)| i)
    }

    pub fn new(config: OracleConfig) -> Self {
        OraclePolicy {
            config,
            grid: None,
            goal: None,
            route: Vec::new(),
            steps_since_plan: 0,
            last_turn: 0.0,
            flagged: None,
        }
    }

    /// With [`OracleConfig::for_task`].
    pub fn for_task(task: &TaskConfig) -> Self {
        OraclePolicy::new(OracleConfig::for_task(task))
    }

    pub fn config(&self) -> &OracleConfig {
        &self.config
    }

    /// The target being pursued and its interception point (m), once planned.
    pub fn goal(&self) -> Option<(usize, Vec2)> {
        self.goal
    }

    /// The earliest leg to `target` starting where and when `from` ends; None if out of
    /// reach within the search limit.
    fn intercept(
        &self,
        targets: &TargetSet,
        target: usize,
        from: &Leg,
        reach_m: f32,
        tuning: &DomainTuning,
    ) -> Option<Leg> {
        let (from_m, heading_rad, start_s) = (from.vehicle_m, from.heading_rad, from.at_s);
        let t = &targets.targets[target];
        let v = tuning.effective_speed_m_s.max(1e-3);
        let w = tuning.effective_turn_rate_rad_s.max(1e-3);
        // Negative when reachable after `tau` seconds of this leg.
        let slack = |tau: f32| {
            let g = t.position_after_m((start_s + tau) as f64);
            let to = g - from_m;
            let distance = to.length();
            let turn = if distance > reach_m {
                wrap_angle_rad(to.y.atan2(to.x) - heading_rad).abs() / w
            } else {
                0.0
            };
            ((distance - reach_m) - v * (tau - turn).max(0.0), g)
        };
        // The slack falls at most at `rate`: the vehicle's speed, plus the target's, plus the
        // vehicle's speed times the turn time's rate (the line of sight turns at most at
        // v_target / distance). A step of slack / rate cannot jump over the first root, so
        // the search strides while the target is far and takes the minimum step near it.
        let target_speed = t.speed_m_s.max(0.0);
        let rate = v + target_speed + v * target_speed / (reach_m.max(0.1) * w);
        let min_step = self.config.intercept_step_s.max(0.05);
        let (mut slack_s, mut g) = slack(0.0);
        let (mut lo, mut hi) = (0.0f32, 0.0f32);
        while slack_s > 0.0 {
            lo = hi;
            hi += (slack_s / rate).max(min_step);
            if hi > self.config.intercept_max_s {
                return None;
            }
            (slack_s, g) = slack(hi);
        }
        // Refine within the last step (only a minimum step can have overshot the root).
        let mut g_hi = g;
        if hi > 0.0 {
            for _ in 0..4 {
                let mid = 0.5 * (lo + hi);
                let (s, g) = slack(mid);
                if s <= 0.0 {
                    (hi, g_hi) = (mid, g);
                } else {
                    lo = mid;
                }
            }
        }
        let to = g_hi - from_m;
        let distance = to.length();
        let (vehicle_m, heading_rad) = if distance > reach_m {
            let dir = to / distance;
            (g_hi - dir * reach_m, dir.y.atan2(dir.x))
        } else {
            (from_m, heading_rad)
        };
        Some(Leg {
            at_s: start_s + hi,
            target_m: g_hi,
            vehicle_m,
            heading_rad,
        })
    }

    /// The oracle planning a team's interceptions jointly ([`crate::agents::team`]): each
    /// running vehicle's target (`members[k]`, None for a vehicle out of its episode, whose
    /// entry is 0, unused). Every map of the vehicles to the targets (each vehicle one target;
    /// up to [`JOINT_PLANS_MAX`] maps, else each vehicle in turn takes the target whose
    /// interception costs least given the others') is scored by the team's uncertainty
    /// integrated until each target's visit, `sum_i (sigma_i T_i + g T_i^2 / 2)`: a target's
    /// `T_i` is its earliest interception by a vehicle sent to it, and the targets no vehicle
    /// is sent to are met on later legs, each in turn by the vehicle that can reach one soonest
    /// after its last visit; a vehicle sent to a target within its reach now stays with it and
    /// makes no later leg. The map of least cost wins (a change of plan must gain `switch_hysteresis`).
    pub(crate) fn joint_assignment(
        &self,
        members: &[Option<&MonitoringEnv>],
        current: Option<&[usize]>,
    ) -> Vec<usize> {
        let n_vehicles = members.len();
        let Some(first) = members.iter().flatten().next() else {
            return vec![0; n_vehicles];
        };
        let Some(targets) = first.targets() else {
            return vec![0; n_vehicles];
        };
        let n = targets.targets.len();
        if n == 0 {
            return vec![0; n_vehicles];
        }
        let task = &first.scene().task;
        let reach_m = (task.sense_radius_m - self.config.sense_margin_m).max(0.05);
        let growth = task.sigma_growth_per_s;
        // First legs (vehicle k to target i), and each vehicle's tuning for later legs.
        let horizon_s = self.config.intercept_max_s;
        let mut first_legs: Vec<Vec<Option<Leg>>> = vec![vec![None; n]; n_vehicles];
        let mut tunings = vec![*self.config.tuning(Domain::Air); n_vehicles];
        for (k, env) in members.iter().enumerate() {
            let Some((env, world)) = env.and_then(|e| Some((e, e.world()?))) else {
                continue;
            };
            let body = world.body_state();
            let (yaw_rad, _, _) = body.rotation.to_euler(EulerRot::ZYX);
            let p_m = Vec2::new(body.position.x, body.position.y);
            let here = Leg {
                at_s: 0.0,
                target_m: p_m,
                vehicle_m: p_m,
                heading_rad: yaw_rad,
            };
            tunings[k] = *self.config.tuning(env.domain());
            for i in 0..n {
                first_legs[k][i] = self.intercept(targets, i, &here, reach_m, &tunings[k]);
            }
        }
        let running: Vec<usize> = (0..n_vehicles).filter(|&k| members[k].is_some()).collect();
        // A map's score: each target's visit time `T_i`, the targets no vehicle is sent to
        // taken in turn by whichever vehicle reaches one soonest after its last visit.
        let cost = |map: &[usize]| -> f32 {
            let mut visit_s = vec![f32::INFINITY; n];
            let mut ends: Vec<Option<Leg>> = Vec::with_capacity(map.len());
            for (&k, &i) in running.iter().zip(map) {
                let leg = first_legs[k][i];
                if let Some(leg) = &leg {
                    visit_s[i] = visit_s[i].min(leg.at_s);
                }
                // A vehicle sent to a target already within its reach stays with it (the
                // pursued-following oracle holds on to its claim): it makes no later leg.
                ends.push(leg.filter(|l| l.at_s > 0.0));
            }
            loop {
                let mut next: Option<(usize, usize, Leg)> = None;
                for (d, end) in ends.iter().enumerate() {
                    let Some(end) = end else { continue };
                    for j in (0..n).filter(|&j| !visit_s[j].is_finite()) {
                        let tuning = &tunings[running[d]];
                        if let Some(leg) = self.intercept(targets, j, end, reach_m, tuning)
                            && next.as_ref().is_none_or(|(_, _, l)| leg.at_s < l.at_s)
                        {
                            next = Some((d, j, leg));
                        }
                    }
                }
                let Some((d, j, leg)) = next else { break };
                visit_s[j] = leg.at_s;
                ends[d] = Some(leg);
            }
            (0..n)
                .map(|i| {
                    let t_s = visit_s[i].min(horizon_s);
                    targets.sigma[i] * t_s + 0.5 * growth * t_s * t_s
                })
                .sum()
        };
        let m = running.len();
        let mut best: Option<(f32, Vec<usize>)> = None;
        if (n as u64)
            .checked_pow(m as u32)
            .is_some_and(|c| c <= JOINT_PLANS_MAX)
        {
            let mut map = vec![0usize; m];
            loop {
                let c = cost(&map);
                if best.as_ref().is_none_or(|(b, _)| c < *b) {
                    best = Some((c, map.clone()));
                }
                // The next map, as an odometer in base n.
                let mut d = 0;
                while d < m {
                    map[d] += 1;
                    if map[d] < n {
                        break;
                    }
                    map[d] = 0;
                    d += 1;
                }
                if d == m {
                    break;
                }
            }
        } else {
            let mut map = vec![0usize; m];
            for d in 0..m {
                map[d] = (0..n)
                    .min_by(|&a, &b| {
                        let mut with = |t: usize| {
                            map[d] = t;
                            cost(&map[..=d])
                        };
                        with(a).total_cmp(&with(b))
                    })
                    .unwrap_or(0);
            }
            best = Some((cost(&map), map));
        }
        let (mut best_cost, mut map) = best.unwrap_or((0.0, vec![0; m]));
        if let Some(current) = current {
            let kept: Vec<usize> = running.iter().map(|&k| current[k].min(n - 1)).collect();
            let kept_cost = cost(&kept);
            if kept_cost <= best_cost * (1.0 + self.config.switch_hysteresis) {
                (best_cost, map) = (kept_cost, kept);
            }
        }
        let _ = best_cost;
        let mut out = vec![0usize; n_vehicles];
        for (&k, &t) in running.iter().zip(&map) {
            out[k] = t;
        }
        out
    }

    /// Chooses the next target and its interception point.
    fn choose_goal(
        &self,
        env: &MonitoringEnv,
        p_m: Vec2,
        yaw_rad: f32,
        reach_m: f32,
    ) -> Option<(usize, Vec2)> {
        let targets = env.targets()?;
        let n = targets.targets.len();
        if n == 0 {
            return None;
        }
        let tuning = self.config.tuning(env.domain());
        if self.config.follow_pursued {
            let pursued = self.flagged.unwrap_or_else(|| targets.pursued());
            let here = Leg {
                at_s: 0.0,
                target_m: p_m,
                vehicle_m: p_m,
                heading_rad: yaw_rad,
            };
            // Out of reach within the search's horizon: head for where it is now.
            let goal_m = self
                .intercept(targets, pursued, &here, reach_m, tuning)
                .map_or(targets.targets[pursued].position_m, |leg| leg.target_m);
            return Some((pursued, goal_m));
        }
        let growth = env.scene().task.sigma_growth_per_s;
        // Orders of up to three targets (two beyond six targets), depth first; an order that
        // cannot be extended (a target out of reach) is a plan as it stands.
        let depth = if n > 6 { 2 } else { n.min(3) };
        let mut plans: Vec<PartialPlan> = Vec::new();
        let mut stack = vec![PartialPlan {
            order: Vec::new(),
            times_s: Vec::new(),
            last: Leg {
                at_s: 0.0,
                target_m: p_m,
                vehicle_m: p_m,
                heading_rad: yaw_rad,
            },
            first_goal_m: None,
        }];
        while let Some(plan) = stack.pop() {
            let mut extended = false;
            if plan.order.len() < depth {
                for next in (0..n).filter(|i| !plan.order.contains(i)) {
                    let Some(leg) = self.intercept(targets, next, &plan.last, reach_m, tuning)
                    else {
                        continue;
                    };
                    let mut order = plan.order.clone();
                    order.push(next);
                    let mut times_s = plan.times_s.clone();
                    times_s.push(leg.at_s);
                    stack.push(PartialPlan {
                        order,
                        times_s,
                        first_goal_m: plan.first_goal_m.or(Some(leg.target_m)),
                        last: leg,
                    });
                    extended = true;
                }
            }
            if !extended && plan.first_goal_m.is_some() {
                plans.push(plan);
            }
        }
        // Integrated uncertainty of every target up to a common horizon: the slowest plan's
        // last visit.
        let horizon_s = plans
            .iter()
            .filter_map(|plan| plan.times_s.last().copied())
            .fold(0.0f32, f32::max)
            .max(1.0);
        let area = |plan: &PartialPlan| {
            (0..n)
                .map(|j| {
                    let sigma = targets.sigma[j];
                    match plan.order.iter().position(|&o| o == j) {
                        Some(k) => {
                            let t = plan.times_s[k];
                            sigma * t
                                + 0.5 * growth * t * t
                                + 0.5 * growth * (horizon_s - t) * (horizon_s - t)
                        }
                        None => sigma * horizon_s + 0.5 * growth * horizon_s * horizon_s,
                    }
                })
                .sum::<f32>()
        };
        let current = self.goal.map(|(i, _)| i);
        plans
            .iter()
            .filter_map(|plan| {
                let first = *plan.order.first()?;
                let mut cost = area(plan);
                if Some(first) != current {
                    cost *= 1.0 + self.config.switch_hysteresis;
                }
                Some((cost, first, plan.first_goal_m?))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, i, g)| (i, g))
    }

    /// Replans the goal and the route to it.
    fn replan(&mut self, env: &MonitoringEnv, p_m: Vec2, yaw_rad: f32) {
        let task = &env.scene().task;
        let reach_m = (task.sense_radius_m - self.config.sense_margin_m).max(0.05);
        self.goal = self.choose_goal(env, p_m, yaw_rad, reach_m);
        self.route.clear();
        let (Some((_, goal_m)), Some(grid)) = (self.goal, self.grid.as_ref()) else {
            return;
        };
        // The interception point may be by a wall or on a riser: aim at the nearest point a
        // route can reach, which is still within the sense radius of it.
        let Some(aim_m) = grid.nearest_routable_m(goal_m, reach_m) else {
            self.route.push(goal_m);
            return;
        };
        if grid.segment_routable(p_m, aim_m) {
            self.route.push(aim_m);
        } else if let Some(route) = grid.route(p_m, aim_m) {
            self.route = route;
        } else {
            // No route found (the vehicle is boxed in): head straight; the guard keeps it
            // off the obstacle.
            self.route.push(aim_m);
        }
    }

    /// The point to steer at: the route's first corner, dropped once within `capture_m` (the
    /// segment from the vehicle to it was checked at the last replan, which is at most a
    /// replan period old; cutting towards a later corner could clip an obstacle).
    fn pursuit_point_m(&mut self, p_m: Vec2, capture_m: f32) -> Option<Vec2> {
        while self.route.len() > 1 && self.route[0].distance(p_m) < capture_m {
            self.route.remove(0);
        }
        self.route.first().copied()
    }
}

impl Policy for OraclePolicy {
    fn name(&self) -> &str {
        if self.config.follow_pursued {
            "oracle-pursued"
        } else {
            "oracle"
        }
    }

    fn reset(&mut self, _seed: u64) {
        self.grid = None;
        self.goal = None;
        self.route.clear();
        self.steps_since_plan = 0;
        self.last_turn = 0.0;
        self.flagged = None;
    }

    /// Without the simulator's ground truth there is nothing to plan with: holds still.
    fn act(&mut self, _observation: &Observation) -> Action {
        Action::IDLE
    }

    fn act_privileged(&mut self, observation: &Observation, env: &MonitoringEnv) -> Action {
        let Some(world) = env.world() else {
            return Action::IDLE;
        };
        let body = world.body_state();
        let p_m = Vec2::new(body.position.x, body.position.y);
        let (yaw_rad, _, _) = body.rotation.to_euler(EulerRot::ZYX);
        let (sin_yaw, cos_yaw) = yaw_rad.sin_cos();
        let speed_m_s = body.linvel_m_s.x * cos_yaw + body.linvel_m_s.y * sin_yaw;
        let tuning = *self.config.tuning(env.domain());
        let footprint_m = env.vehicle().footprint_radius_m();
        if self.grid.is_none() {
            self.grid = Some(ClearanceGrid::new(
                env.scene(),
                self.config.grid_resolution_m,
                footprint_m + self.config.inflation_margin_m,
                footprint_m + self.config.guard_clearance_m,
            ));
        }
        // Replan on the clock, and at once when the pursued target has just been reset.
        let visited = self
            .goal
            .zip(env.targets())
            .is_some_and(|((i, _), t)| t.sigma.get(i).is_some_and(|s| *s == 0.0));
        // Following the flag, replan at once when the flag moves to another target.
        self.flagged = (0..observation.n_targets()).find(|&i| observation.target(i).pursued);
        let flag_moved = self.config.follow_pursued
            && self
                .goal
                .zip(env.targets())
                .is_some_and(|((i, _), t)| self.flagged.unwrap_or_else(|| t.pursued()) != i);
        if self.goal.is_none()
            || visited
            || flag_moved
            || self.steps_since_plan >= self.config.replan_period_steps
        {
            self.replan(env, p_m, yaw_rad);
            self.steps_since_plan = 0;
        }
        self.steps_since_plan += 1;
        let Some(aim_m) = self.pursuit_point_m(p_m, self.config.corner_capture_m) else {
            return Action::IDLE;
        };

        // Pure pursuit: curvature 2 sin(alpha) / L towards the look-ahead point; turn on the
        // spot when it is well off the bow, and slow in turns so that the arc stays tight.
        let to = aim_m - p_m;
        let alpha = wrap_angle_rad(to.y.atan2(to.x) - yaw_rad);
        let w_max = self.config.max_turn_rate_rad_s;
        let (mut v, mut w) = if alpha.abs() > 1.0 {
            // Behind, alpha flips between about +pi and -pi from step to step: keep turning the
            // way the vehicle already turns.
            let turn = if alpha.abs() > 2.6 && self.last_turn != 0.0 {
                self.last_turn
            } else {
                alpha.signum()
            };
            (0.0, turn * w_max)
        } else {
            let c = alpha.cos();
            let v = tuning.cruise_speed_m_s * c * c;
            let v_ref = speed_m_s.max(0.15);
            // The look-ahead, not the distance: a far point is steered at as if it were on
            // the look-ahead circle, so the vehicle turns onto the line instead of arcing.
            let curvature = 2.0 * alpha.sin() / tuning.lookahead_m.max(0.1);
            (v, (v_ref * curvature).clamp(-w_max, w_max))
        };

        // Guard: no forward motion whose arc (at the commanded yaw rate, over the stopping
        // time plus a margin) would bring the footprint within the guard clearance, unless the
        // vehicle is already closer and the arc takes it away.
        if let Some(grid) = &self.grid {
            let limit_m = footprint_m + self.config.guard_clearance_m;
            // A team's other vehicles are obstacles too (their footprints as discs); alone,
            // the map's clearance.
            let others = env.teammates_m();
            let clearance_at_m = |q: Vec2| {
                others
                    .iter()
                    .map(|o| (q - Vec2::new(o.x, o.y)).length() - footprint_m)
                    .fold(grid.clearance_at_m(q), f32::min)
            };
            let here_m = clearance_at_m(p_m);
            let moving_m_s = speed_m_s.max(v).max(0.0);
            let horizon_s = moving_m_s / tuning.brake_decel_m_s2 + GUARD_MARGIN_S;
            let dt_s = horizon_s / GUARD_SAMPLES as f32;
            let (mut q, mut heading) = (p_m, yaw_rad);
            let mut blocked = false;
            for _ in 0..GUARD_SAMPLES {
                heading += w * dt_s;
                q += Vec2::new(heading.cos(), heading.sin()) * (moving_m_s * dt_s);
                let c = clearance_at_m(q);
                if c < limit_m && c < here_m - 0.005 {
                    blocked = true;
                    break;
                }
            }
            if blocked {
                v = 0.0;
                // Turn towards the freer side rather than wait (a current would push the
                // stopped vehicle on).
                let side = |angle: f32| {
                    let d = Vec2::new((yaw_rad + angle).cos(), (yaw_rad + angle).sin());
                    clearance_at_m(p_m + d * 0.3)
                };
                if w.abs() < 0.5 * w_max {
                    w = if side(0.8) >= side(-0.8) {
                        w_max
                    } else {
                        -w_max
                    };
                }
            }
        }
        if w != 0.0 {
            self.last_turn = w.signum();
        }
        // In the 3-D task, dive or surface to the planned target's height on the way.
        let climb_m_s = self.goal.map_or(0.0, |(i, _)| {
            VerticalPursuit::for_task(&env.scene().task).climb_m_s(observation, i)
        });
        Action {
            v_m_s: v.max(0.0),
            w_rad_s: w,
            climb_m_s,
        }
    }
}
