//! A memory of recent range returns, for a learned policy that must act on a narrow sensor.
//!
//! Under water the sonar fills only the sectors ahead; a riser the vehicle has just passed
//! reads 1.0 ("nothing there") once it is beside it, and a network that sees one observation
//! at a time cannot know it is still there. The safety layer keeps such returns in the world
//! frame ([`super::safety`]); this gives a network the same knowledge as input: every return
//! nearer than [`RangeMemory::reach_m`] is remembered where it was seen (the observation's
//! own position and heading place it), for [`RangeMemory::lifetime_s`], and each sector then
//! reads the nearer of what it sees now and the nearest remembered return within its wedge.
//! Only the observation is read, so a policy that uses it needs nothing a real vehicle lacks
//! (its dead-reckoned pose, which the observation already carries).

use std::f32::consts::{PI, TAU};

use serde::{Deserialize, Serialize};

use crate::math::Vec2;
use crate::scene::{Scene, TaskConfig};
use crate::task::Observation;

/// Most returns remembered at once (the oldest goes first).
const CAPACITY: usize = 128;
/// A return closer than this (m) to a remembered one refreshes it instead of adding another.
const SPACING_M: f32 = 0.15;

/// Recent returns of one episode in the world frame, and the settings to read them.
#[derive(Clone, Debug)]
pub struct RangeMemory {
    /// How long a return is remembered (s).
    pub lifetime_s: f32,
    /// Returns nearer than this (m) are remembered.
    pub reach_m: f32,
    /// Which sectors read the memory: all of them (the nearer of what they see and what is
    /// remembered) or only those that return nothing now.
    pub fill: RangeMemoryFill,
    /// Half sizes of the tank (m), to decode the observation's normalised position.
    tank_half_size_m: [f32; 2],
    /// The range by which the observation normalises ranges (m).
    common_max_range_m: f32,
    /// Control steps a return is kept.
    lifetime_steps: u32,
    /// Remembered returns (world frame, m) and the control steps since each was seen.
    points: Vec<(Vec2, u32)>,
    /// Per sector, whether it returned something this step (with [`RangeMemoryFill::Blind`]).
    returned: Vec<bool>,
}

/// Which sectors a [`RangeMemory`] fills.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RangeMemoryFill {
    /// Every sector reads the nearer of what it sees and the nearest remembered return in its
    /// wedge.
    #[default]
    Nearer,
    /// Only the sectors that return nothing now (outside the sensor's view, or nothing in
    /// range) read the remembered returns; what the sensor sees is taken as it is. In air,
    /// where the LiDAR sees all round, the input is then the observation's own.
    Blind,
}

impl std::str::FromStr for RangeMemoryFill {
    type Err = crate::error::Error;
    fn from_str(s: &str) -> crate::error::Result<Self> {
        match s {
            "nearer" => Ok(RangeMemoryFill::Nearer),
            "blind" => Ok(RangeMemoryFill::Blind),
            _ => Err(crate::error::Error::Unknown {
                kind: "range memory fill",
                name: s.into(),
                expected: "nearer, blind".into(),
            }),
        }
    }
}

impl RangeMemory {
    /// An empty memory for episodes in `scene` (its tank, ranges and control period).
    pub fn new(lifetime_s: f32, reach_m: f32, scene: &Scene) -> RangeMemory {
        let mut memory = RangeMemory::for_task(lifetime_s, reach_m, &scene.task);
        memory.fit(scene);
        memory
    }

    /// An empty memory for `task`'s ranges and control period, in the paper's 10 m x 10 m tank
    /// until [`RangeMemory::fit`] gives it the scene's.
    pub fn for_task(lifetime_s: f32, reach_m: f32, task: &TaskConfig) -> RangeMemory {
        let dt_s = task.control_dt_s().max(1e-3);
        RangeMemory {
            lifetime_s,
            reach_m,
            fill: RangeMemoryFill::Nearer,
            tank_half_size_m: [5.0, 5.0],
            common_max_range_m: task.common_max_range_m,
            lifetime_steps: (lifetime_s / dt_s).round() as u32,
            points: Vec::with_capacity(CAPACITY),
            returned: Vec::new(),
        }
    }

    /// Takes the tank, ranges and control period of `scene` (a policy built before it knew
    /// its scene), keeping the settings; forgets what it remembered.
    pub fn fit(&mut self, scene: &Scene) {
        let tank_half_size_m = [scene.tank.half_x_m(), scene.tank.half_y_m()];
        *self = RangeMemory {
            tank_half_size_m,
            fill: self.fill,
            ..RangeMemory::for_task(self.lifetime_s, self.reach_m, &scene.task)
        };
    }

    /// This memory filling `fill`'s sectors.
    pub fn filling(mut self, fill: RangeMemoryFill) -> RangeMemory {
        self.fill = fill;
        self
    }

    /// Forgets everything, for a new episode.
    pub fn reset(&mut self) {
        self.points.clear();
    }

    /// Returns remembered now.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Remembers the returns of a flat observation of `n_targets` targets (this step's, in
    /// order) and fills its sectors from the memory, in place. Does nothing to values too
    /// short for the layout (a broken caller; the policy's own checks refuse those).
    pub fn fill(&mut self, values: &mut [f32], n_targets: usize) {
        let start = Observation::VEHICLE_LEN + n_targets * Observation::TARGET_LEN;
        if values.len() <= start {
            return;
        }
        let position_m = Vec2::new(
            values[0] * self.tank_half_size_m[0],
            values[1] * self.tank_half_size_m[1],
        );
        let yaw_rad = values[3].atan2(values[2]);
        if !(position_m.x.is_finite() && position_m.y.is_finite() && yaw_rad.is_finite()) {
            return;
        }
        let sectors = &mut values[start..];
        let n = sectors.len();
        let width_rad = TAU / n as f32;
        let max_m = self.common_max_range_m;

        for (_, age) in self.points.iter_mut() {
            *age = age.saturating_add(1);
        }
        let lifetime = self.lifetime_steps;
        self.points.retain(|(_, age)| *age <= lifetime);
        self.returned.clear();
        for (k, &value) in sectors.iter().enumerate() {
            let range_m = value * max_m;
            // 1.0 is "nothing in range" or "outside the field of view": no return.
            let returned = value.is_finite() && value < 1.0 - 1e-6;
            self.returned.push(returned);
            if !(returned && range_m < self.reach_m) {
                continue;
            }
            let heading = yaw_rad - PI + (k as f32 + 0.5) * width_rad;
            let point = position_m + Vec2::new(heading.cos(), heading.sin()) * range_m.max(0.0);
            self.remember(point);
        }

        for (point, _) in &self.points {
            let to = *point - position_m;
            let bearing = (to.y.atan2(to.x) - yaw_rad + PI).rem_euclid(TAU);
            let k = ((bearing / width_rad) as usize).min(n - 1);
            if self.fill == RangeMemoryFill::Blind && self.returned[k] {
                continue;
            }
            sectors[k] = sectors[k].min(to.length() / max_m);
        }
    }

    fn remember(&mut self, point: Vec2) {
        let near = SPACING_M * SPACING_M;
        if let Some(slot) = self
            .points
            .iter_mut()
            .find(|(q, _)| q.distance_squared(point) < near)
        {
            *slot = (point, 0);
            return;
        }
        if self.points.len() == CAPACITY
            && let Some(oldest) = (0..self.points.len()).max_by_key(|&i| self.points[i].1)
        {
            self.points.swap_remove(oldest);
        }
        self.points.push((point, 0));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::VehicleParams;
    use crate::scene::Domain;
    use crate::task::{Action, MonitoringEnv, narrow_view, sonar_sectors};

    #[test]
    fn a_return_seen_ahead_is_still_read_once_it_is_beside_the_vehicle() {
        let scene = Scene::builtin("env1").unwrap();
        let mut memory = RangeMemory::new(20.0, 2.0, &scene);
        let n_targets = scene.targets.count;
        let n = scene.task.range_sectors;
        let start = Observation::VEHICLE_LEN + n_targets * Observation::TARGET_LEN;
        let width = TAU / n as f32;
        // At the tank's centre heading +x, a return 1 m dead ahead (the sector holding 0 rad).
        let mut values = vec![0.0; start + n];
        values[2] = 1.0;
        let ahead = ((PI / width) as usize).min(n - 1);
        values[start..].fill(1.0);
        values[start + ahead] = 1.0 / scene.task.common_max_range_m;
        memory.fill(&mut values, n_targets);
        assert_eq!(memory.len(), 1);
        // Turned by +90 deg on the spot, the sensor sees nothing: the return is now at -90 deg.
        let mut blank_turned = vec![0.0; start + n];
        blank_turned[3] = 1.0;
        blank_turned[start..].fill(1.0);
        let mut turned = blank_turned.clone();
        memory.fill(&mut turned, n_targets);
        let right = ((PI / 2.0 / width) as usize).min(n - 1);
        let read = turned[start + right] * scene.task.common_max_range_m;
        assert!((read - 1.0).abs() < 1e-4, "sector {right} reads {read} m");
        let others = (0..n)
            .filter(|&k| k != right && turned[start + k] < 1.0)
            .count();
        assert_eq!(others, 0, "only the sector holding the return changes");
        // Filling blind sectors only, a sector that sees something keeps its own reading,
        // and one that sees nothing reads the memory.
        let mut blind = RangeMemory::new(20.0, 2.0, &scene).filling(RangeMemoryFill::Blind);
        blind.fill(&mut values.clone(), n_targets);
        let mut sees = blank_turned.clone();
        sees[start + right] = 0.5;
        blind.fill(&mut sees, n_targets);
        assert_eq!(
            sees[start + right],
            0.5,
            "a seeing sector is taken as it is"
        );
        let mut sees_nothing = blank_turned.clone();
        blind.fill(&mut sees_nothing, n_targets);
        assert!((sees_nothing[start + right] * scene.task.common_max_range_m - 1.0).abs() < 1e-4);
        // Returns beyond the reach are not kept, and the memory forgets after its lifetime.
        let mut far = values.clone();
        far[start + ahead] = 3.0 / scene.task.common_max_range_m;
        memory.reset();
        memory.fill(&mut far, n_targets);
        assert!(memory.is_empty());
        let steps = (20.0 / scene.task.control_dt_s()).round() as usize;
        memory.fill(&mut values.clone(), n_targets);
        for _ in 0..steps {
            memory.fill(&mut blank_turned.clone(), n_targets);
        }
        assert_eq!(memory.len(), 1);
        memory.fill(&mut blank_turned.clone(), n_targets);
        assert!(memory.is_empty());
    }

    #[test]
    fn under_the_narrow_view_the_memory_recovers_risers_the_sonar_has_passed() {
        // Along a driven trajectory in Env 2, the memory-filled narrow view must never read a
        // sector farther than it does (no return forgotten within its life is lost) and must
        // read a near return where the narrow view alone reads nothing, beside the vehicle
        // (84 of 87 such readings here; 18 with a 2 m reach, which misses the returns a wall
        // or riser gives at the sonar's edge before it comes abeam).
        let scene = Scene::builtin("env2").unwrap();
        let vehicle = VehicleParams::builtin();
        let sonar = sonar_sectors(&scene, &vehicle);
        let mut env = MonitoringEnv::new(scene.clone(), Domain::Air, vehicle);
        let mut memory = RangeMemory::new(20.0, 5.0, &scene);
        let mut pursuit = crate::agents::pursuit::PursuitPolicy::for_task(&scene.task);
        let mut obs = env.reset(11);
        let start = obs.values.len() - sonar.len();
        let (mut recovered, mut unseen_near) = (0usize, 0usize);
        for _ in 0..1500 {
            let narrowed = narrow_view(&obs, &sonar);
            let mut filled = narrowed.values.clone();
            memory.fill(&mut filled, obs.n_targets());
            for k in 0..sonar.len() {
                let (full, narrow, with_memory) = (
                    obs.values[start + k],
                    narrowed.values[start + k],
                    filled[start + k],
                );
                assert!(with_memory <= narrow);
                if !sonar[k] && full * scene.task.common_max_range_m < 1.0 {
                    unseen_near += 1;
                    recovered += usize::from(with_memory < 1.0);
                }
            }
            let action: Action = crate::agents::Policy::act(&mut pursuit, &obs);
            let result = env.step(action).unwrap();
            if result.terminated || result.truncated || result.info.error.is_some() {
                break;
            }
            obs = result.observation;
        }
        assert!(
            unseen_near > 50,
            "the trajectory passed too few obstacles: {unseen_near}"
        );
        assert!(
            recovered * 4 > unseen_near * 3,
            "memory recovered {recovered} of {unseen_near} near returns the sonar cannot see"
        );
    }
}
