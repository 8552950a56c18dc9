//! Several vehicles on one set of targets: `task.vehicles` vehicles in one tank, each with its
//! own sensor, sharing the targets and their uncertainty.
//!
//! - **One tank.** The vehicles are one team in a shared rapier tank
//!   ([`World::new_in_team`]): one rapier step per substep moves them all, and they touch each
//!   other. A contact between two is a collision of both ([`Contact::Vehicle`]); a vehicle
//!   that collides ends its own episode and leaves the tank, the others go on.
//! - **Seen by each other.** Before each scan every vehicle's ray scene holds the other
//!   running vehicles' hulls as oriented boxes ([`crate::sensors::RayScene::set_movers`]).
//! - **Shared targets.** Every member draws the same targets from the seed. After each step's
//!   physics the team's uncertainty of target i is the least of its members': each member's
//!   grew by the same amount or was reset by its own visit, so that is "reset when any vehicle
//!   visits it". Each member's observation and reward come from it; a member's reward counts
//!   its own visits.
//! - **Starts** are drawn in turn, each `2 footprint + start_clearance_m` from the earlier ones
//!   in the floor plane. Member 0's episode is [`MonitoringEnv::reset`]'s, so one vehicle is
//!   the single-vehicle env bit for bit; the others' streams are their own.
//!
//! The data flow is the single env's, per vehicle: scene -> world (all vehicles) -> sensors
//! (each, seeing the others) -> observations -> actions -> world.

use crate::error::{Error, Result};
use crate::math::{EulerRot, Quat, Vec3};
use crate::physics::{SetPoint, SharedTank, StartPose, StepReport, Tank, VehicleParams, World};
use crate::rng;
use crate::scene::{Domain, Scene};
use crate::sensors::bulk::BackendChoice;
use crate::sensors::{Hull, PoseMovers};
use crate::task::{Action, BatchSensing, MonitoringEnv, Observation, PendingStep, StepResult};

/// A team's step between the physics and the sensing ([`TeamEnv::after_physics`]).
pub(crate) struct TeamPending {
    /// Each member's step (None: its episode had ended).
    pending: Vec<Option<PendingStep>>,
    /// The team's uncertainty after the step.
    sigma: Vec<f32>,
    /// Each still-running member's hull.
    hulls: Vec<Option<Hull>>,
}

impl TeamPending {
    /// The members that sense before observing.
    pub(crate) fn to_sense(&self) -> impl Iterator<Item = usize> + '_ {
        self.pending
            .iter()
            .enumerate()
            .filter(|(_, p)| p.as_ref().is_some_and(|p| p.needs_observation()))
            .map(|(k, _)| k)
    }

    /// The hulls member `k`'s sensor meets: the other still-running members'.
    pub(crate) fn others_of(&self, k: usize) -> impl Iterator<Item = Hull> + '_ {
        self.hulls
            .iter()
            .enumerate()
            .filter(move |(j, _)| *j != k)
            .filter_map(|(_, h)| *h)
    }
}

/// A team of vehicles monitoring one set of targets in one tank.
pub struct TeamEnv {
    tank: SharedTank,
    members: Vec<MonitoringEnv>,
    /// Whether each member's episode runs (its vehicle in the tank).
    running: Vec<bool>,
    stats: Option<TeamStats>,
    /// Each member's set-point and whether its action was clamped, between
    /// [`TeamEnv::begin_step`] and [`TeamEnv::finish_step`] (None: not stepped).
    begun: Vec<Option<(SetPoint, bool)>>,
}

/// The vehicles of a team in `scene`, or why `task.vehicles` is out of range.
fn team_size(scene: &Scene) -> Result<usize> {
    let n = scene.task.vehicles as usize;
    if n == 0 || n > crate::scene::MAX_VEHICLES as usize {
        return Err(Error::invalid(
            &scene.name,
            "task.vehicles",
            format!(
                "must be between 1 and {} (got {n})",
                crate::scene::MAX_VEHICLES
            ),
        ));
    }
    Ok(n)
}

/// The team's statistics of an episode: its uncertainty (shared by every member) and the
/// visits by any vehicle.
#[derive(Clone, Debug, PartialEq)]
pub struct TeamStats {
    pub steps: u32,
    pub time_s: f64,
    /// Per target, the team's sigma summed over the steps.
    pub sigma_sum: Vec<f64>,
    /// The largest sigma of any target at any step.
    pub max_sigma: f32,
    /// Per target, its visits by any vehicle.
    pub visits: Vec<u32>,
    /// Per vehicle, its visits.
    pub visits_by_vehicle: Vec<u32>,
    /// Per target, the longest time (s) it went unwatched: from a step at which a vehicle had
    /// it within reach to the next (the stretch before the first and the open one at the end
    /// included). A vehicle that stays with a target keeps it watched, though it visits it only
    /// once.
    pub max_gap_s: Vec<f64>,
    /// Per target, the latest time (s) a vehicle had it within reach (0 before).
    pub last_watched_s: Vec<f64>,
    /// Per vehicle, whether it collided (ending its episode).
    pub collided: Vec<bool>,
}

impl TeamStats {
    fn new(targets: usize, vehicles: usize) -> TeamStats {
        TeamStats {
            steps: 0,
            time_s: 0.0,
            sigma_sum: vec![0.0; targets],
            max_sigma: 0.0,
            visits: vec![0; targets],
            visits_by_vehicle: vec![0; vehicles],
            max_gap_s: vec![0.0; targets],
            last_watched_s: vec![0.0; targets],
            collided: vec![false; vehicles],
        }
    }

    /// The mean over targets and steps of the team's sigma (0 before a step): each target's
    /// mean over the steps, then their mean, as the single vehicle's evaluation takes it.
    pub fn mean_sigma(&self) -> f64 {
        let steps = self.steps.max(1) as f64;
        let per_target = self.sigma_sum.iter().map(|s| s / steps).sum::<f64>();
        per_target / self.sigma_sum.len().max(1) as f64
    }

    /// The longest time any target went unwatched (s).
    pub fn longest_gap_s(&self) -> f64 {
        self.max_gap_s.iter().copied().fold(0.0, f64::max)
    }
}

/// One step of a team: each member's result (None for a member whose episode had ended before
/// it), and whether the team's episode is over (every member's is).
#[derive(Clone, Debug, PartialEq)]
pub struct TeamStep {
    pub results: Vec<Option<StepResult>>,
    pub done: bool,
}

impl TeamEnv {
    /// A team of `scene.task.vehicles` vehicles of `vehicle` in `scene`, starting in `domain`.
    pub fn new(scene: Scene, domain: Domain, vehicle: VehicleParams) -> Result<TeamEnv> {
        let n = team_size(&scene)?;
        TeamEnv::with_domains(scene, &vec![domain; n], vehicle)
    }

    /// A team whose vehicle k starts in `domains[k]` (one per vehicle of `scene.task.vehicles`):
    /// in a scene with a water level some can start above the surface and some below it.
    pub fn with_domains(
        scene: Scene,
        domains: &[Domain],
        vehicle: VehicleParams,
    ) -> Result<TeamEnv> {
        let tank = Tank::shared(&scene, scene.task.physics_dt_s());
        TeamEnv::in_tank(scene, domains, vehicle, tank, 0)
    }

    /// [`TeamEnv::with_domains`] as team `team` of a tank it shares with other teams (a vector
    /// env's group): its vehicles touch each other and no other team's.
    pub(crate) fn in_tank(
        scene: Scene,
        domains: &[Domain],
        vehicle: VehicleParams,
        tank: SharedTank,
        team: u8,
    ) -> Result<TeamEnv> {
        let n = team_size(&scene)?;
        if domains.len() != n {
            return Err(Error::invalid(
                &scene.name,
                "task.vehicles",
                format!(
                    "a team of {n} vehicles needs {n} start domains, got {}",
                    domains.len()
                ),
            ));
        }
        if scene.tank.water_level_m.is_none() && domains.iter().any(|d| *d != domains[0]) {
            return Err(Error::invalid(
                &scene.name,
                "tank.water_level_m",
                "a team with vehicles in air and under water needs a scene with a water level \
                 (one tank holds one medium otherwise)",
            ));
        }
        // One env per start domain; the members are twins of it (sharing its sensor tables).
        let mut firsts: Vec<(Domain, MonitoringEnv)> = Vec::new();
        let mut members = Vec::with_capacity(n);
        for &domain in domains {
            if !firsts.iter().any(|(d, _)| *d == domain) {
                firsts.push((
                    domain,
                    MonitoringEnv::new(scene.clone(), domain, vehicle.clone()),
                ));
            }
            let (_, first) = firsts
                .iter()
                .find(|(d, _)| *d == domain)
                .expect("just added");
            members.push(first.team_member_in(tank.clone(), team));
        }
        Ok(TeamEnv {
            tank,
            members,
            running: vec![false; n],
            stats: None,
            begun: vec![None; n],
        })
    }

    /// Vehicles in the team.
    pub fn len(&self) -> usize {
        self.members.len()
    }
    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    /// Member `k`'s env (its world, targets, statistics and bounds).
    pub fn member(&self, k: usize) -> Option<&MonitoringEnv> {
        self.members.get(k)
    }

    pub fn scene(&self) -> &Scene {
        self.members[0].scene()
    }

    /// Values of each member's observation and action.
    pub fn observation_len(&self) -> usize {
        self.members[0].observation_len()
    }
    pub fn action_len(&self) -> usize {
        self.members[0].action_len()
    }

    /// Whether member `k`'s episode runs.
    pub fn is_running(&self, k: usize) -> bool {
        self.running.get(k).copied().unwrap_or(false)
    }

    /// The team's statistics of the running (or last) episode; None before the first reset.
    pub fn stats(&self) -> Option<&TeamStats> {
        self.stats.as_ref()
    }

    /// Starts an episode from `seed`: every member's observation.
    pub fn reset(&mut self, seed: u64) -> Vec<Observation> {
        let n = self.members.len();
        let first = &self.members[0];
        let apart_m =
            2.0 * first.vehicle().footprint_radius_m() + first.scene().task.start_clearance_m;
        let mut starts: Vec<StartPose> = Vec::with_capacity(n);
        for k in 0..n {
            let name = if k == 0 {
                "start".to_string()
            } else {
                format!("start/{k}")
            };
            let taken: Vec<[f32; 2]> = starts.iter().map(|s| [s.x_m, s.y_m]).collect();
            let start =
                self.members[k].sample_start_apart(&mut rng::stream(seed, &name), &taken, apart_m);
            starts.push(start);
        }
        let half = first.vehicle().body.half_extents_m;
        let mut observations = Vec::with_capacity(n);
        for k in 0..n {
            if n > 1 {
                // The others as they start: level, at their start heights.
                let others = starts
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| *j != k)
                    .map(|(_, s)| {
                        (
                            Vec3::new(s.x_m, s.y_m, s.z_m),
                            Quat::from_euler(EulerRot::ZYX, s.yaw_rad, 0.0, 0.0),
                            half,
                        )
                    });
                self.members[k].set_other_hulls(others);
            }
            observations.push(self.members[k].reset_as(seed, k, Some(starts[k])));
        }
        self.running = vec![true; n];
        let targets = self.members[0].scene().targets.count;
        self.stats = Some(TeamStats::new(targets, n));
        observations
    }

    /// Steps every running member with its action (`actions[k]` for member k; those of members
    /// whose episode is over are ignored) in one physics step of the tank.
    pub fn step(&mut self, actions: &[Action]) -> Result<TeamStep> {
        let pending = self.step_to_sensing(actions)?;
        for k in pending.to_sense() {
            self.members[k].sense();
        }
        Ok(self.complete_step(pending))
    }

    /// A step up to the sensing, in the team's own tank: the actions, the physics and
    /// [`TeamEnv::after_physics`].
    pub(crate) fn step_to_sensing(&mut self, actions: &[Action]) -> Result<TeamPending> {
        self.begin_step(actions)?;
        let substeps = self.members[0].scene().task.physics_substeps;
        let tank = self.tank.clone();
        let mut worlds: Vec<(&mut World, SetPoint)> = self.worlds_to_step().collect();
        let reports = World::step_together(&tank, &mut worlds, substeps)?;
        drop(worlds);
        Ok(self.after_physics(&mut reports.into_iter()))
    }

    /// The first part of [`TeamEnv::step`]: every running member's set-point from its action
    /// (every action checked before any member moves).
    pub(crate) fn begin_step(&mut self, actions: &[Action]) -> Result<()> {
        let n = self.members.len();
        if actions.len() != n {
            return Err(Error::Action(format!(
                "a team of {n} vehicles takes {n} actions, got {}",
                actions.len()
            )));
        }
        if self.stats.is_none() {
            return Err(Error::State("step called before reset".into()));
        }
        if !self.running.iter().any(|r| *r) {
            return Err(Error::State(
                "the team's episode is over (every vehicle's ended); call reset".into(),
            ));
        }
        for k in 0..n {
            self.begun[k] = if self.running[k] {
                Some(self.members[k].begin_advance(actions[k])?)
            } else {
                None
            };
        }
        Ok(())
    }

    /// The worlds [`TeamEnv::begin_step`] set going and their set-points, in member order: one
    /// [`World::step_together`] of the tank moves them (with other teams' in a shared tank).
    pub(crate) fn worlds_to_step(&mut self) -> impl Iterator<Item = (&mut World, SetPoint)> {
        self.members
            .iter_mut()
            .zip(&self.begun)
            .filter_map(|(member, begun)| Some((member.world_mut()?, begun.as_ref()?.0)))
    }

    /// The rest of [`TeamEnv::step`] after the physics, with the stepped worlds' reports in
    /// the order of [`TeamEnv::worlds_to_step`].
    pub(crate) fn finish_step(
        &mut self,
        reports: &mut impl Iterator<Item = StepReport>,
    ) -> TeamStep {
        let pending = self.after_physics(reports);
        for k in pending.to_sense() {
            self.members[k].sense();
        }
        self.complete_step(pending)
    }

    /// Steps 3 and 4 of a step, after the physics: each member's targets, the team's
    /// uncertainty, and the others' hulls in every still-running member's ray scene. The
    /// members of [`TeamPending::to_sense`] then sense (here, or in a batch with
    /// [`MonitoringEnv::set_ranges`]) before [`TeamEnv::complete_step`].
    pub(crate) fn after_physics(
        &mut self,
        reports: &mut impl Iterator<Item = StepReport>,
    ) -> TeamPending {
        let n = self.members.len();
        let set_points = std::mem::replace(&mut self.begun, vec![None; n]);
        // 3. Targets, uncertainty, rewards, each member's own.
        let mut pending = Vec::with_capacity(n);
        for k in 0..n {
            pending.push(match set_points[k] {
                Some((_, clamped)) => {
                    let report = reports.next().expect("one report per running member");
                    Some(self.members[k].finish_advance(report, clamped))
                }
                None => None,
            });
        }
        // 4. The team's uncertainty: the least of the members' (see the module docs).
        let targets = self.members[0].scene().targets.count;
        let mut sigma = vec![f32::INFINITY; targets];
        for k in (0..n).filter(|&k| pending[k].is_some()) {
            if let Some(t) = self.members[k].targets_mut() {
                for (s, own) in sigma.iter_mut().zip(&t.sigma) {
                    *s = s.min(*own);
                }
            }
        }
        for k in (0..n).filter(|&k| pending[k].is_some()) {
            if let Some(t) = self.members[k].targets_mut() {
                t.sigma.copy_from_slice(&sigma);
            }
        }
        // Each still-running member's scene holds the others' hulls for its scan.
        let still: Vec<bool> = pending
            .iter()
            .map(|p| p.as_ref().is_some_and(|p| !p.is_done()))
            .collect();
        let hulls: Vec<Option<Hull>> = (0..n)
            .map(|k| {
                let m = &self.members[k];
                let body = m.world().filter(|_| still[k])?.body_state();
                Some((
                    body.position,
                    body.rotation,
                    m.vehicle().body.half_extents_m,
                ))
            })
            .collect();
        if n > 1 {
            for k in (0..n).filter(|&k| pending[k].is_some()) {
                let others = hulls
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| *j != k)
                    .filter_map(|(_, h)| *h);
                self.members[k].set_other_hulls(others);
            }
        }
        TeamPending {
            pending,
            sigma,
            hulls,
        }
    }

    /// Steps 5 and 6 of a step, once [`TeamPending::to_sense`]'s members have sensed: each
    /// member's observation and the team's statistics.
    pub(crate) fn complete_step(&mut self, pending: TeamPending) -> TeamStep {
        let n = self.members.len();
        let targets = self.members[0].scene().targets.count;
        let TeamPending { pending, sigma, .. } = pending;
        // 5. Each member observes.
        let mut results = Vec::with_capacity(n);
        for (k, p) in pending.into_iter().enumerate() {
            results.push(p.map(|p| self.members[k].complete(p)));
        }
        // 6. The team's statistics.
        let dt = self.members[0].scene().task.control_dt_s() as f64;
        let stats = self.stats.as_mut().expect("checked above");
        stats.steps += 1;
        stats.time_s = stats.steps as f64 * dt;
        for (i, s) in sigma.iter().enumerate() {
            if s.is_finite() {
                stats.sigma_sum[i] += *s as f64;
                stats.max_sigma = stats.max_sigma.max(*s);
                // Reset this step or held at 0: within a vehicle's reach.
                if *s == 0.0 {
                    stats.last_watched_s[i] = stats.time_s;
                }
                stats.max_gap_s[i] = stats.max_gap_s[i].max(stats.time_s - stats.last_watched_s[i]);
            }
        }
        let mut visited = vec![false; targets];
        for (k, r) in results.iter().enumerate() {
            let Some(r) = r else { continue };
            stats.visits_by_vehicle[k] += r.info.visits.len() as u32;
            stats.collided[k] |= r.info.collided;
            for v in &r.info.visits {
                visited[v.target] = true;
            }
        }
        for (i, &v) in visited.iter().enumerate() {
            stats.visits[i] += v as u32;
        }
        for (k, r) in results.iter().enumerate() {
            if let Some(r) = r {
                self.running[k] = !(r.terminated || r.truncated);
            }
        }
        let done = !self.running.iter().any(|r| *r);
        TeamStep { results, done }
    }
}

/// Several teams of one scene stepped together, their sensing done in one batch through
/// [`BulkSensors`] (on the CPU's cores or a GPU), each vehicle's sensor meeting its own
/// teammates' hulls ([`PoseMovers`]): the team counterpart of
/// [`crate::task::VecMonitoringEnv`]. Each team has its own tank; on the CPU back end every
/// team plays what a stand-alone [`TeamEnv`] of its seed plays, bit for bit.
pub struct VecTeamEnv {
    teams: Vec<TeamEnv>,
    sensing: BatchSensing,
}

impl VecTeamEnv {
    /// `n_teams` teams of `scene.task.vehicles` vehicles, every vehicle starting in `domain`.
    pub fn new(
        scene: Scene,
        domain: Domain,
        vehicle: VehicleParams,
        n_teams: usize,
        backend: BackendChoice,
    ) -> Result<VecTeamEnv> {
        if n_teams == 0 {
            return Err(Error::State(
                "a vector environment of teams needs at least one team".into(),
            ));
        }
        let sensing = BatchSensing::new(&scene, backend)?;
        let teams = (0..n_teams)
            .map(|_| TeamEnv::new(scene.clone(), domain, vehicle.clone()))
            .collect::<Result<Vec<_>>>()?;
        Ok(VecTeamEnv { teams, sensing })
    }

    /// How many teams.
    pub fn len(&self) -> usize {
        self.teams.len()
    }

    pub fn is_empty(&self) -> bool {
        self.teams.is_empty()
    }

    pub fn teams(&self) -> &[TeamEnv] {
        &self.teams
    }

    /// The sensor back end, in words.
    pub fn backend_description(&self) -> &str {
        self.sensing.description()
    }

    /// Resets team t with `seeds[t]`: every team's members' observations.
    pub fn reset(&mut self, seeds: &[u64]) -> Result<Vec<Vec<Observation>>> {
        if seeds.len() != self.teams.len() {
            return Err(Error::State(format!(
                "reset: {} seeds for {} teams",
                seeds.len(),
                self.teams.len()
            )));
        }
        Ok(self
            .teams
            .iter_mut()
            .zip(seeds)
            .map(|(t, s)| t.reset(*s))
            .collect())
    }

    /// Steps team t with `actions[t]` (one per member); a team whose step is refused gets its
    /// error in its slot and the others go on.
    pub fn step(&mut self, actions: &[Vec<Action>]) -> Result<Vec<Result<TeamStep>>> {
        if actions.len() != self.teams.len() {
            return Err(Error::State(format!(
                "step: actions for {} teams, there are {}",
                actions.len(),
                self.teams.len()
            )));
        }
        let pending: Vec<Result<TeamPending>> = self
            .teams
            .iter_mut()
            .zip(actions)
            .map(|(t, a)| t.step_to_sensing(a))
            .collect();
        // Every vehicle that senses: its team, its index, its pose and its medium; then one
        // sensor call per medium, each pose meeting its teammates' hulls.
        let mut to_sense = Vec::new();
        for (t, p) in pending.iter().enumerate() {
            let Ok(p) = p else { continue };
            for k in p.to_sense() {
                let member = &self.teams[t].members[k];
                if let Some(pose) = member.sensor_pose() {
                    let medium = member.scene().medium_at(member.domain(), pose.position.z);
                    to_sense.push(((t, k), pose, medium));
                }
            }
        }
        let others = |(t, k): (usize, usize), movers: &mut PoseMovers| {
            let Ok(p) = &pending[t] else {
                unreachable!("only stepped teams sense")
            };
            movers.push_pose(p.others_of(k));
        };
        let teams = &mut self.teams;
        self.sensing
            .sense(&to_sense, Some(&others), |(t, k), ranges| {
                teams[t].members[k].set_ranges(ranges)
            })?;
        Ok(self
            .teams
            .iter_mut()
            .zip(pending)
            .map(|(t, p)| p.map(|p| t.complete_step(p)))
            .collect())
    }
}
