//! Policies for a team ([`crate::team::TeamEnv`]): one single-vehicle [`Policy`] per vehicle,
//! each acting on its own observation, alone (`NAME`: every vehicle pursues the target its
//! observation flags, the team's most uncertain one) or with a greedy assignment of the targets
//! (`greedy:NAME`).
//!
//! The greedy assignment, every step, from the observations alone: the targets in order of
//! falling uncertainty (ties by index), each to the nearest vehicle not yet given one; a vehicle
//! left over (more vehicles than targets) takes the most uncertain target. Each vehicle's
//! observation then flags its own target as the pursued one, which Bug2, pursuit and the
//! pursued-following oracle (`oracle-pursued`) chase, so `greedy:bug2` is independent Bug2 per
//! vehicle with each on the most uncertain target no nearer vehicle has claimed.
//!
//! `team-oracle` is the oracle planning the team's interceptions jointly
//! ([`crate::agents::oracle::OraclePolicy::joint_assignment`], privileged: the targets' paths
//! and every vehicle's state): each vehicle's target from the map of vehicles to targets that
//! keeps the team's integrated uncertainty lowest, replanned on the oracle's clock and at once
//! after a visit or when a vehicle leaves, each vehicle driven there by the pursued-following
//! oracle.

use super::oracle::OraclePolicy;
use super::{Policy, policy_by_name};
use crate::error::Result;
use crate::physics::VehicleParams;
use crate::scene::{Scene, TaskConfig};
use crate::task::{Action, Observation};
use crate::team::TeamEnv;

/// The prefix of a team policy with the greedy assignment.
pub const GREEDY_PREFIX: &str = "greedy:";
/// The oracle planning the team's interceptions jointly.
pub const TEAM_ORACLE: &str = "team-oracle";

/// The joint planner of `team-oracle` and its current plan.
struct JointPlan {
    planner: OraclePolicy,
    claims: Option<Vec<usize>>,
    running: Vec<bool>,
    steps_since_plan: u32,
}

/// One policy per vehicle, with or without the greedy assignment or the joint plan.
pub struct TeamPolicy {
    name: String,
    members: Vec<Box<dyn Policy>>,
    greedy: bool,
    joint: Option<JointPlan>,
    /// Each vehicle's target after the last `act`: its assignment, or the target its own
    /// observation flags.
    claims: Vec<usize>,
}

impl TeamPolicy {
    /// `NAME` or `greedy:NAME` (NAME any single-vehicle policy name) for `vehicles` vehicles.
    pub fn by_name(name: &str, task: &TaskConfig, vehicles: usize) -> Result<TeamPolicy> {
        let (greedy, inner) = match name.strip_prefix(GREEDY_PREFIX) {
            Some(inner) => (true, inner),
            None if name == TEAM_ORACLE => (false, "oracle-pursued"),
            None => (false, name),
        };
        let members = (0..vehicles)
            .map(|_| policy_by_name(inner, task))
            .collect::<Result<Vec<_>>>()?;
        let joint = (name == TEAM_ORACLE).then(|| JointPlan {
            planner: OraclePolicy::for_task(task),
            claims: None,
            running: Vec::new(),
            steps_since_plan: 0,
        });
        Ok(TeamPolicy {
            name: name.to_string(),
            members,
            greedy,
            joint,
            claims: Vec::new(),
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Each vehicle's target as the last [`TeamPolicy::act`] had it (its assignment under
    /// `greedy:` and `team-oracle`, else the target its observation flags); empty before.
    pub fn claims(&self) -> &[usize] {
        &self.claims
    }

    /// Readies every member's policy for `scene` (see [`Policy::prepare`]).
    pub fn prepare(&mut self, scene: &Scene, vehicle: &VehicleParams) -> Result<()> {
        self.members
            .iter_mut()
            .try_for_each(|m| m.prepare(scene, vehicle))
    }

    /// Resets every member's policy with the episode's seed.
    pub fn reset(&mut self, seed: u64) {
        for m in &mut self.members {
            m.reset(seed);
        }
        if let Some(joint) = &mut self.joint {
            joint.claims = None;
            joint.running.clear();
        }
    }

    /// Each running vehicle's action from its observation (`observations[k]`, the latest of
    /// vehicle k; a finished vehicle's is ignored and it idles), privileged policies reading
    /// their vehicle's env.
    pub fn act(&mut self, observations: &[Observation], team: &TeamEnv) -> Vec<Action> {
        let running: Vec<bool> = (0..team.len()).map(|k| team.is_running(k)).collect();
        let claims = match &mut self.joint {
            Some(joint) => Some(joint.claims_for(team, &running)),
            None => self.greedy.then(|| {
                greedy_assignment(observations, &running, team.scene().task.common_max_range_m)
            }),
        };
        self.claims = match &claims {
            Some(c) => c.clone(),
            None => observations
                .iter()
                .map(|o| {
                    (0..o.n_targets())
                        .find(|&i| o.target(i).pursued)
                        .unwrap_or(0)
                })
                .collect(),
        };
        self.members
            .iter_mut()
            .zip(observations)
            .enumerate()
            .map(|(k, (policy, obs))| match (running[k], team.member(k)) {
                (true, Some(env)) => match &claims {
                    Some(claims) => policy.act_privileged(&with_pursued(obs, claims[k]), env),
                    None => policy.act_privileged(obs, env),
                },
                _ => Action::IDLE,
            })
            .collect()
    }
}

impl JointPlan {
    /// The plan's claims, replanned on the oracle's clock, after a claimed target's visit and
    /// when a vehicle has left.
    fn claims_for(&mut self, team: &TeamEnv, running: &[bool]) -> Vec<usize> {
        let visited = self.claims.as_ref().is_some_and(|claims| {
            team.member(0).and_then(|m| m.targets()).is_some_and(|t| {
                claims
                    .iter()
                    .zip(running)
                    .any(|(&i, &r)| r && t.sigma.get(i).is_some_and(|s| *s == 0.0))
            })
        });
        let due = self.steps_since_plan >= self.planner.config().replan_period_steps;
        if self.claims.is_none() || visited || due || self.running != running {
            let members: Vec<Option<&crate::task::MonitoringEnv>> = (0..team.len())
                .map(|k| team.member(k).filter(|_| running[k]))
                .collect();
            let current = self.claims.take();
            self.claims = Some(self.planner.joint_assignment(&members, current.as_deref()));
            self.running = running.to_vec();
            self.steps_since_plan = 0;
        }
        self.steps_since_plan += 1;
        self.claims.clone().unwrap_or_default()
    }
}

/// Each vehicle's target under the greedy assignment (see the module docs), from the
/// observations' ranges (`range / common_max`) and uncertainties; a finished vehicle claims
/// none (its entry is the most uncertain target, unused).
pub fn greedy_assignment(
    observations: &[Observation],
    running: &[bool],
    common_max_m: f32,
) -> Vec<usize> {
    let Some(first) = observations
        .iter()
        .zip(running)
        .find(|(_, r)| **r)
        .map(|(o, _)| o)
    else {
        return vec![0; observations.len()];
    };
    let n_targets = first.n_targets();
    let mut order: Vec<usize> = (0..n_targets).collect();
    // Falling sigma; a stable sort keeps ties in index order.
    order.sort_by(|&a, &b| first.target(b).sigma.total_cmp(&first.target(a).sigma));
    let most_uncertain = order.first().copied().unwrap_or(0);
    let mut claim: Vec<Option<usize>> = vec![None; observations.len()];
    for &target in &order {
        let nearest = (0..observations.len())
            .filter(|&k| running[k] && claim[k].is_none())
            .min_by(|&a, &b| {
                let d = |k: usize| observations[k].target(target).range_norm * common_max_m;
                d(a).total_cmp(&d(b)).then(a.cmp(&b))
            });
        match nearest {
            Some(k) => claim[k] = Some(target),
            None => break,
        }
    }
    claim
        .into_iter()
        .map(|c| c.unwrap_or(most_uncertain))
        .collect()
}

/// `observation` flagging `target` as the pursued one.
fn with_pursued(observation: &Observation, target: usize) -> Observation {
    let mut o = observation.clone();
    for i in 0..o.n_targets() {
        let at = Observation::VEHICLE_LEN + Observation::TARGET_LEN * i + 4;
        o.values[at] = (i == target) as u8 as f32;
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An observation of 3 targets at `ranges` (normalised) with uncertainties `sigma`.
    fn obs(ranges: [f32; 3], sigma: [f32; 3]) -> Observation {
        let mut v = vec![0.0f32; Observation::len_for(3, 4)];
        for i in 0..3 {
            let at = Observation::VEHICLE_LEN + Observation::TARGET_LEN * i;
            v[at] = ranges[i];
            v[at + 1] = 1.0;
            v[at + 3] = sigma[i];
        }
        Observation::from_values(v, 3).unwrap()
    }

    #[test]
    fn the_most_uncertain_target_goes_to_the_nearest_vehicle_and_so_on() {
        let sigma = [0.2, 0.5, 0.1];
        // Target 1 (most uncertain) goes to vehicle 2, the nearest; target 0 to vehicle 0, the
        // nearer of the others; target 2 to vehicle 1.
        let o = [
            obs([0.3, 0.6, 0.2], sigma),
            obs([0.5, 0.5, 0.1], sigma),
            obs([0.1, 0.1, 0.9], sigma),
        ];
        let all = [true, true, true];
        assert_eq!(greedy_assignment(&o, &all, 10.0), [0, 2, 1]);
        // A finished vehicle claims nothing: vehicle 1 (nearer) takes target 1, vehicle 0
        // target 0.
        assert_eq!(
            greedy_assignment(&o, &[true, true, false], 10.0)[..2],
            [0, 1]
        );
        // More vehicles than targets: the one left over takes the most uncertain target.
        let four = [
            o[0].clone(),
            o[1].clone(),
            o[2].clone(),
            obs([0.9, 0.9, 0.9], sigma),
        ];
        assert_eq!(greedy_assignment(&four, &[true; 4], 10.0), [0, 2, 1, 1]);
        // The flag follows the claim.
        let flagged = with_pursued(&o[0], 2);
        assert!((0..3).all(|i| flagged.target(i).pursued == (i == 2)));
    }
    /// The joint plan spreads three vehicles over the targets, and a lone vehicle within reach
    /// of one target goes on to the others rather than stay; a team of the joint oracle plays
    /// the same episode from a seed, its vehicles clear of each other.
    #[test]
    fn the_team_oracle_plans_jointly() {
        use crate::physics::VehicleParams;
        use crate::scene::Domain;
        let mut scene = crate::scene::Scene::builtin("env1").unwrap();
        scene.task.vehicles = 3;
        scene.task.horizon_steps = 400;
        let vehicle = VehicleParams::builtin();
        let planner = OraclePolicy::for_task(&scene.task);
        for seed in 0..5 {
            let mut team = TeamEnv::new(scene.clone(), Domain::Air, vehicle.clone()).unwrap();
            team.reset(seed);
            let members: Vec<_> = (0..3).map(|k| team.member(k)).collect();
            let mut claims = planner.joint_assignment(&members, None);
            claims.sort();
            claims.dedup();
            assert!(claims.len() >= 2, "seed {seed}: {claims:?}");
        }
        let run = |seed: u64, vehicles: u32| {
            let mut scene = scene.clone();
            scene.task.vehicles = vehicles;
            // Long enough for one vehicle to go round the three targets.
            scene.task.horizon_steps = 1200 / vehicles;
            let mut team = TeamEnv::new(scene.clone(), Domain::Air, vehicle.clone()).unwrap();
            let mut policy =
                TeamPolicy::by_name(TEAM_ORACLE, &scene.task, vehicles as usize).unwrap();
            policy.prepare(&scene, &vehicle).unwrap();
            policy.reset(seed);
            let mut obs = team.reset(seed);
            let mut bits = Vec::new();
            loop {
                let actions = policy.act(&obs, &team);
                bits.extend(
                    actions
                        .iter()
                        .map(|a| (a.v_m_s.to_bits(), a.w_rad_s.to_bits())),
                );
                let step = team.step(&actions).unwrap();
                for (k, r) in step.results.into_iter().enumerate() {
                    if let Some(r) = r {
                        obs[k] = r.observation;
                    }
                }
                if step.done {
                    break;
                }
            }
            (bits, team.stats().unwrap().clone())
        };
        let (a, stats) = run(9, 3);
        assert_eq!(a, run(9, 3).0);
        assert!(stats.collided.iter().all(|c| !c), "{:?}", stats.collided);
        assert!(stats.visits.iter().all(|v| *v > 0), "{:?}", stats.visits);
        let (_, alone) = run(9, 1);
        assert!(alone.visits.iter().all(|v| *v > 0), "{:?}", alone.visits);
    }
}
