//! Pure pursuit of the flagged target, a reference policy not in the paper: full speed ahead,
//! turning onto the bearing of the target the observation flags as pursued (the one with the
//! highest uncertainty). It reads only the observation and knows nothing of obstacles, so
//! bare it drives into them; `guarded:pursuit` runs it under the [`guard`](super::guard).
//!
//! It answers the question a learned policy has to answer for: how much does learning add
//! over the simplest controller that heads for the same target, under the same guard?

use crate::scene::TaskConfig;
use crate::task::{Action, Observation};

use super::safety::SafetyConfig;
use super::{Policy, VerticalPursuit};

/// See the module docs.
#[derive(Clone, Debug)]
pub struct PursuitPolicy {
    v_max_m_s: f32,
    w_max_rad_s: f32,
    /// Yaw-rate set-point per radian of bearing (1/s): Bug2's heading gain.
    heading_gain_per_s: f32,
    /// Diving and surfacing to the pursued target's height in the 3-D task.
    vertical: VerticalPursuit,
}

impl PursuitPolicy {
    /// With the action bounds of `task`.
    pub fn for_task(task: &TaskConfig) -> Self {
        PursuitPolicy {
            v_max_m_s: task.v_max_m_s,
            w_max_rad_s: task.w_max_rad_s,
            heading_gain_per_s: SafetyConfig::for_task(task).heading_gain_per_s,
            vertical: VerticalPursuit::for_task(task),
        }
    }
}

impl Policy for PursuitPolicy {
    fn name(&self) -> &str {
        "pursuit"
    }

    /// Holds still if no target is flagged (an observation without targets).
    fn act(&mut self, observation: &Observation) -> Action {
        let Some(i) = (0..observation.n_targets()).find(|&i| observation.target(i).pursued) else {
            return Action::IDLE;
        };
        let target = observation.target(i);
        Action {
            v_m_s: self.v_max_m_s,
            w_rad_s: (self.heading_gain_per_s * target.bearing_rad)
                .clamp(-self.w_max_rad_s, self.w_max_rad_s),
            climb_m_s: self.vertical.climb_m_s(observation, i),
        }
    }
}
