//! The Bug2 baseline and the privileged oracle, through the public API: collisions, visits and
//! uncertainty over seeded full episodes, and Bug2's m-line logic on hand-made observations.
//!
//! Episode runs are shared between tests (each (policy, scene, domain) cell runs once per test
//! binary), so that the file stays well under half a minute in release.
//!
//! `cargo test --release --test agents -- --ignored --nocapture report` prints the table of
//! every cell (idle, bug2, oracle x env1, env2 x air, water): collision rate, mean sigma, the
//! share of episodes that visit every target, and each policy's cost per step. The number of
//! seeds is `HUAUV_AGENTS_REPORT_SEEDS` (default 20).

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Instant;

use huauv::agents::bug2::{Bug2Mode, Bug2Policy, MLine, may_leave_boundary};
use huauv::agents::guard::SafetyGuard;
use huauv::agents::oracle::OraclePolicy;
use huauv::agents::pursuit::PursuitPolicy;
use huauv::agents::{POLICY_NAMES, Policy, policy_by_name};
use huauv::eval::report::model_label;
use huauv::eval::{Ending, EpisodeSummary, run_episode};
use huauv::math::Vec2;
use huauv::physics::VehicleParams;
use huauv::task::{Action, Observation};
use huauv::{Domain, MonitoringEnv, Scene};

/// Paired seeds: every policy runs the same episodes (targets, start, wind or current).
const SEEDS: std::ops::Range<u64> = 0..12;
/// The paper's horizon: every run is a full episode unless it ends in a collision.
const HORIZON_STEPS: u32 = 5000;

fn env(scene: &str, domain: Domain) -> MonitoringEnv {
    MonitoringEnv::new(
        Scene::builtin(scene).expect("built-in scene"),
        domain,
        VehicleParams::builtin(),
    )
}

type RunKey = (&'static str, &'static str, Domain);
type RunCell = Arc<OnceLock<Vec<EpisodeSummary>>>;

/// Full episodes of `policy` in `scene` / `domain` over [`SEEDS`], run once per test binary.
fn runs(policy: &'static str, scene: &'static str, domain: Domain) -> RunCell {
    static CACHE: OnceLock<Mutex<HashMap<RunKey, RunCell>>> = OnceLock::new();
    let cell = CACHE
        .get_or_init(Default::default)
        .lock()
        .expect("run cache")
        .entry((policy, scene, domain))
        .or_default()
        .clone();
    cell.get_or_init(|| {
        let mut env = env(scene, domain);
        let mut agent = policy_by_name(policy, &env.scene().task).expect("known policy");
        SEEDS
            .map(|seed| run_episode(&mut env, agent.as_mut(), seed, None).expect("episode runs"))
            .collect()
    });
    cell
}

fn episodes(cell: &RunCell) -> &[EpisodeSummary] {
    cell.get().expect("runs computed")
}

/// Mean over targets of the mean sigma of one episode.
fn sigma(summary: &EpisodeSummary) -> f64 {
    summary.mean_sigma.iter().sum::<f64>() / summary.mean_sigma.len().max(1) as f64
}

fn mean_sigma(episodes: &[EpisodeSummary]) -> f64 {
    episodes.iter().map(sigma).sum::<f64>() / episodes.len().max(1) as f64
}

fn collisions(episodes: &[EpisodeSummary]) -> usize {
    episodes
        .iter()
        .filter(|e| e.ending == Ending::Collision)
        .count()
}

fn assert_full_episodes_without_collision(policy: &'static str, scene: &'static str) {
    for domain in Domain::ALL {
        let cell = runs(policy, scene, domain);
        for e in episodes(&cell) {
            assert_eq!(
                e.ending,
                Ending::Truncated,
                "{policy} in {scene} {domain}, seed {}: ended {:?} after {} steps",
                e.seed,
                e.ending,
                e.steps
            );
            assert_eq!(e.steps, HORIZON_STEPS);
        }
    }
}

#[test]
fn bug2_and_oracle_are_known_policies() {
    let task = Scene::builtin("env1").expect("env1").task;
    for name in ["bug2", "oracle", "oracle-pursued"] {
        assert!(
            POLICY_NAMES.contains(&name),
            "{name} missing from POLICY_NAMES"
        );
        let policy = policy_by_name(name, &task).expect("policy by name");
        assert_eq!(policy.name(), name);
    }
}

#[test]
fn bug2_does_not_collide_in_env1() {
    assert_full_episodes_without_collision("bug2", "env1");
}

#[test]
fn bug2_visits_every_target_and_keeps_sigma_well_below_idle() {
    for domain in Domain::ALL {
        let bug2 = runs("bug2", "env1", domain);
        let idle = runs("idle", "env1", domain);
        let (bug2, idle) = (episodes(&bug2), episodes(&idle));
        let all_visited = bug2
            .iter()
            .filter(|e| e.visits.iter().all(|&v| v > 0))
            .count();
        assert!(
            all_visited * 10 >= bug2.len() * 8,
            "{domain}: every target visited in only {all_visited} of {} episodes",
            bug2.len()
        );
        let (b, i) = (mean_sigma(bug2), mean_sigma(idle));
        println!("env1 {domain}: mean sigma bug2 {b:.3}, idle {i:.3}");
        assert!(
            b < 0.5 * i,
            "{domain}: Bug2's mean sigma {b:.3} is not clearly below idle's {i:.3}"
        );
    }
}

/// Env 2's risers leave no room for a collision-free guarantee from sectors alone (the sonar
/// cannot see beside the vehicle, and the current pushes it), so the rate is measured. The
/// bound allows 2 of 12 seeds: slack for rare close calls, and still far below a Bug2 that
/// follows boundaries without remembering them (which collided in every Env 2 water episode
/// during development). Measured: 0 of 150 seeds (0-49, 100-199) in either domain.
#[test]
fn bug2_collision_rate_in_env2_is_low() {
    for domain in Domain::ALL {
        let cell = runs("bug2", "env2", domain);
        let runs = episodes(&cell);
        let rate = collisions(runs) as f64 / runs.len() as f64;
        println!(
            "env2 {domain}: Bug2 collision rate {:.1} % ({} of {}), mean sigma {:.3}",
            100.0 * rate,
            collisions(runs),
            runs.len(),
            mean_sigma(runs)
        );
        assert!(rate <= 0.2, "{domain}: collision rate {rate:.2} above 0.2");
    }
}

#[test]
fn oracle_does_not_collide_in_env1() {
    assert_full_episodes_without_collision("oracle", "env1");
}

#[test]
fn oracle_beats_bug2_on_paired_seeds_in_air() {
    for scene in ["env1", "env2"] {
        let oracle = runs("oracle", scene, Domain::Air);
        let bug2 = runs("bug2", scene, Domain::Air);
        let (oracle, bug2) = (episodes(&oracle), episodes(&bug2));
        let wins = oracle
            .iter()
            .zip(bug2)
            .filter(|(o, b)| sigma(o) < sigma(b))
            .count();
        let (o, b) = (mean_sigma(oracle), mean_sigma(bug2));
        println!(
            "{scene} air: mean sigma oracle {o:.3}, bug2 {b:.3}; oracle lower on {wins} of {} seeds",
            oracle.len()
        );
        assert!(o < b, "{scene}: oracle {o:.3} not below Bug2 {b:.3}");
        assert!(
            wins * 2 > oracle.len(),
            "{scene}: oracle lower on only {wins} of {} seeds",
            oracle.len()
        );
    }
}

/// `oracle-pursued` goes for the target the task flags (highest sigma) at every step, where
/// the oracle's own choice of order often picks another.
#[test]
fn oracle_pursued_goes_for_the_flagged_target_where_the_oracle_picks_its_own() {
    use huauv::agents::oracle::OracleConfig;
    let mut env = env("env1", Domain::Air);
    let task = env.scene().task.clone();
    let mut own = OraclePolicy::for_task(&task);
    let mut flagged = OraclePolicy::new(OracleConfig {
        follow_pursued: true,
        ..OracleConfig::for_task(&task)
    });
    let (mut steps, mut own_elsewhere) = (0, 0);
    let mut observation = env.reset(8);
    for _ in 0..1500 {
        let pursued = env.targets().expect("targets").pursued();
        let action = flagged.act_privileged(&observation, &env);
        own.act_privileged(&observation, &env);
        assert_eq!(flagged.goal_target(), Some(pursued), "step {steps}");
        own_elsewhere += (own.goal_target() != Some(pursued)) as u32;
        steps += 1;
        let result = env.step(action).expect("step");
        assert!(!result.info.collided, "collided at step {steps}");
        observation = result.observation;
    }
    assert!(
        own_elsewhere > 50,
        "the oracle went for another target than the flagged one on only {own_elsewhere} of {steps} steps"
    );
}

#[test]
fn oracle_without_privileged_access_holds_still() {
    let mut env = env("env1", Domain::Air);
    let mut oracle = OraclePolicy::for_task(&env.scene().task);
    let observation = env.reset(3);
    assert_eq!(oracle.act(&observation), Action::IDLE);
    // An env that was never reset has no world to read either.
    let fresh = self::env("env1", Domain::Air);
    assert_eq!(oracle.act_privileged(&observation, &fresh), Action::IDLE);
}

#[test]
fn bug2_reads_only_the_observation() {
    let mut env = env("env2", Domain::Water);
    let mut a = Bug2Policy::for_task(&env.scene().task);
    let mut b = a.clone();
    let mut observation = env.reset(5);
    for _ in 0..300 {
        let action = a.act(&observation);
        assert_eq!(action, b.act_privileged(&observation, &env));
        observation = env.step(action).expect("step").observation;
    }
}

// ---- Bug2's m-line logic on hand-made observations -------------------------------------

/// The tank's half size (m) the policy's defaults assume, and the observation's range scale.
const HALF_M: f32 = 5.0;
const MAX_RANGE_M: f32 = 10.0;

/// A real observation's layout (3 targets, 24 sectors) to write hand-made values into.
fn blank() -> Observation {
    env("env1", Domain::Air).reset(0)
}

/// Writes the vehicle at `p_m` with `yaw_rad`, `pursued` as the pursued target at `goal_m`,
/// the other targets far off, and each sector's range from `sector_m` (None: nothing).
fn observe(
    p_m: Vec2,
    yaw_rad: f32,
    goal_m: Vec2,
    pursued: usize,
    sector_m: impl Fn(usize) -> Option<f32>,
) -> Observation {
    let mut o = blank();
    o.values[..6].copy_from_slice(&[
        p_m.x / HALF_M,
        p_m.y / HALF_M,
        yaw_rad.cos(),
        yaw_rad.sin(),
        0.0,
        0.0,
    ]);
    for i in 0..o.n_targets() {
        let at = if i == pursued {
            goal_m
        } else {
            Vec2::new(-4.0, -4.0 + i as f32)
        };
        let d = at - p_m;
        let bearing = d.y.atan2(d.x) - yaw_rad;
        let k = Observation::VEHICLE_LEN + Observation::TARGET_LEN * i;
        o.values[k..k + 5].copy_from_slice(&[
            d.length() / MAX_RANGE_M,
            bearing.cos(),
            bearing.sin(),
            if i == pursued { 0.5 } else { 0.1 },
            if i == pursued { 1.0 } else { 0.0 },
        ]);
    }
    let start = Observation::VEHICLE_LEN + Observation::TARGET_LEN * o.n_targets();
    for (k, v) in o.values[start..].iter_mut().enumerate() {
        *v = sector_m(k).map_or(1.0, |r| r / MAX_RANGE_M);
    }
    o
}

/// A wall 0.8 m ahead: the front sectors (k = 11, 12 span -15..15 deg) return.
fn wall_ahead(k: usize) -> Option<f32> {
    (k == 11 || k == 12).then_some(0.8)
}

fn clear(_k: usize) -> Option<f32> {
    None
}

fn close(a: Vec2, b: Vec2) -> bool {
    a.distance(b) < 1e-3
}

/// A policy that has hit the wall ahead on its way from (0, 0) to the goal at (4, 0).
fn following() -> Bug2Policy {
    let mut policy = Bug2Policy::for_task(&Scene::builtin("env1").expect("env1").task);
    let goal = Vec2::new(4.0, 0.0);
    let action = policy.act(&observe(Vec2::ZERO, 0.0, goal, 0, wall_ahead));
    match policy.mode() {
        Bug2Mode::FollowBoundary {
            hit_goal_distance_m,
            ..
        } => assert!((hit_goal_distance_m - 4.0).abs() < 1e-3),
        mode => panic!("expected a hit, got {mode:?}"),
    }
    let line = policy.m_line().expect("m-line");
    assert!(close(line.anchor_m, Vec2::ZERO) && close(line.goal_m, goal));
    // Obstacle kept on the right: the vehicle turns left.
    assert!(action.w_rad_s > 0.0, "{action:?}");
    policy
}

#[test]
fn m_line_distance_and_reanchor_rule() {
    let line = MLine {
        anchor_m: Vec2::ZERO,
        goal_m: Vec2::new(4.0, 0.0),
        target: 0,
    };
    assert!((line.distance_m(Vec2::new(2.0, 0.3)) - 0.3).abs() < 1e-6);
    // Beyond the ends the distance is to the end point.
    assert!((line.distance_m(Vec2::new(-3.0, 4.0)) - 5.0).abs() < 1e-6);
    assert!((line.distance_m(Vec2::new(7.0, 4.0)) - 5.0).abs() < 1e-6);
    assert!(!line.needs_reanchor(0, Vec2::new(4.3, 0.0), 0.5));
    assert!(line.needs_reanchor(0, Vec2::new(4.0, 0.6), 0.5));
    assert!(line.needs_reanchor(1, Vec2::new(4.0, 0.0), 0.5));
}

#[test]
fn leave_rule_needs_the_m_line_progress_and_a_clear_way() {
    // On the line, 0.5 m closer than the hit point, clear: leave.
    assert!(may_leave_boundary(0.1, 3.5, 4.0, true, 0.15, 0.25));
    assert!(
        !may_leave_boundary(0.2, 3.5, 4.0, true, 0.15, 0.25),
        "off the line"
    );
    assert!(
        !may_leave_boundary(0.1, 3.9, 4.0, true, 0.15, 0.25),
        "not closer enough"
    );
    assert!(
        !may_leave_boundary(0.1, 3.5, 4.0, false, 0.15, 0.25),
        "way blocked"
    );
}

#[test]
fn bug2_leaves_the_boundary_only_on_the_m_line_closer_to_the_goal() {
    let goal = Vec2::new(4.0, 0.0);
    // Off the m-line, though closer and clear: keeps following.
    let mut policy = following();
    policy.act(&observe(Vec2::new(2.0, 1.0), 0.0, goal, 0, clear));
    assert!(matches!(policy.mode(), Bug2Mode::FollowBoundary { .. }));
    // On the m-line but not closer than the hit point by the progress margin: keeps following.
    let mut policy = following();
    policy.act(&observe(Vec2::new(0.1, 0.0), 0.0, goal, 0, clear));
    assert!(matches!(policy.mode(), Bug2Mode::FollowBoundary { .. }));
    // On the m-line, 2 m closer, the way clear: leaves for the goal.
    let mut policy = following();
    policy.act(&observe(Vec2::new(2.0, 0.05), 0.0, goal, 0, clear));
    assert_eq!(policy.mode(), Bug2Mode::MotionToGoal);
    // The m-line is kept when leaving.
    let line = policy.m_line().expect("m-line");
    assert!(close(line.anchor_m, Vec2::ZERO) && close(line.goal_m, goal));
    // On the m-line and closer, but the way blocked: keeps following.
    let mut policy = following();
    policy.act(&observe(Vec2::new(2.0, 0.05), 0.0, goal, 0, wall_ahead));
    assert!(matches!(policy.mode(), Bug2Mode::FollowBoundary { .. }));
}

#[test]
fn bug2_reanchors_when_the_goal_moves_or_the_target_changes() {
    let p = Vec2::new(1.0, 0.0);
    let reanchor_m = Bug2Policy::for_task(&Scene::builtin("env1").expect("env1").task)
        .config()
        .reanchor_distance_m;
    // A goal that moved less than the re-anchor distance keeps the line.
    let mut policy = following();
    let nudged = Vec2::new(4.0, 0.5 * reanchor_m);
    policy.act(&observe(p, 0.0, nudged, 0, wall_ahead));
    let line = *policy.m_line().expect("m-line");
    assert!(close(line.anchor_m, Vec2::ZERO) && close(line.goal_m, Vec2::new(4.0, 0.0)));

    // Moved further, the way still blocked: a new line from here, still following, with
    // here as its hit point.
    let moved = Vec2::new(4.0, 2.0 * reanchor_m);
    policy.act(&observe(p, 0.0, moved, 0, wall_ahead));
    let line = *policy.m_line().expect("m-line");
    assert!(close(line.anchor_m, p) && close(line.goal_m, moved));
    match policy.mode() {
        Bug2Mode::FollowBoundary {
            hit_goal_distance_m,
            ..
        } => assert!((hit_goal_distance_m - p.distance(moved)).abs() < 1e-3),
        mode => panic!("expected to keep following, got {mode:?}"),
    }

    // Moved, the way clear: a new run from here, in motion to goal.
    let mut policy = following();
    policy.act(&observe(p, 0.0, moved, 0, clear));
    assert_eq!(policy.mode(), Bug2Mode::MotionToGoal);
    assert!(close(policy.m_line().expect("m-line").anchor_m, p));

    // Another target pursued: a new line to it, in motion to goal even with the wall ahead
    // (the new goal lies behind, away from it).
    let mut policy = following();
    let other = Vec2::new(-2.0, -3.0);
    policy.act(&observe(Vec2::ZERO, 0.0, other, 1, wall_ahead));
    let line = *policy.m_line().expect("m-line");
    assert_eq!(line.target, 1);
    assert!(close(line.anchor_m, Vec2::ZERO) && close(line.goal_m, other));
    assert_eq!(policy.mode(), Bug2Mode::MotionToGoal);
}

// ---- The measurements behind the report -------------------------------------------------

/// Prints, per cell, collision rate, mean sigma (+- std over episodes), the share of episodes
/// that visit every target, and the policy's and the whole step's cost.
#[test]
#[ignore]
fn report() {
    let n: u64 = std::env::var("HUAUV_AGENTS_REPORT_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    println!(
        "{:<6} {:<6} {:<7} {:>9} {:>16} {:>11} {:>14} {:>13}",
        "scene",
        "domain",
        "policy",
        "collided",
        "mean sigma",
        "all visited",
        "policy us/step",
        "step us/step"
    );
    for scene in ["env1", "env2"] {
        for domain in Domain::ALL {
            for name in ["idle", "bug2", "oracle"] {
                let mut env = env(scene, domain);
                let mut policy = policy_by_name(name, &env.scene().task).expect("policy");
                let (mut policy_s, mut total_s, mut steps) = (0.0f64, 0.0f64, 0u64);
                let mut sigmas = Vec::new();
                let (mut collided, mut all_visited) = (0, 0);
                for seed in 0..n {
                    let t0 = Instant::now();
                    let mut observation = env.reset(seed);
                    policy.reset(seed);
                    loop {
                        let t = Instant::now();
                        let action = policy.act_privileged(&observation, &env);
                        policy_s += t.elapsed().as_secs_f64();
                        let r = env.step(action).expect("step");
                        steps += 1;
                        observation = r.observation;
                        if r.terminated || r.truncated {
                            break;
                        }
                    }
                    total_s += t0.elapsed().as_secs_f64();
                    let stats = env.stats().expect("stats");
                    collided += (stats.collisions > 0) as u32;
                    all_visited += stats.visits.iter().all(|&v| v > 0) as u32;
                    sigmas.push(stats.mean_sigma().iter().sum::<f64>() / 3.0);
                }
                let mean = sigmas.iter().sum::<f64>() / n as f64;
                let std = (sigmas.iter().map(|s| (s - mean).powi(2)).sum::<f64>()
                    / (n as f64 - 1.0).max(1.0))
                .sqrt();
                println!(
                    "{scene:<6} {domain:<6} {name:<7} {:>8.0}% {:>8.3} +- {:.3} {:>10.0}% {:>14.2} {:>13.1}",
                    100.0 * collided as f64 / n as f64,
                    mean,
                    std,
                    100.0 * all_visited as f64 / n as f64,
                    1e6 * policy_s / steps as f64,
                    1e6 * total_s / steps as f64
                );
            }
        }
    }
}

/// A fixed command, whatever it sees.
struct Fixed(Action);

impl Policy for Fixed {
    fn name(&self) -> &str {
        "fixed"
    }
    fn act(&mut self, _observation: &Observation) -> Action {
        self.0
    }
}

fn guarded_fixed(action: Action) -> SafetyGuard {
    let task = Scene::builtin("env1").expect("env1").task;
    SafetyGuard::new(Box::new(Fixed(action)), &task)
}

#[test]
fn guarded_policies_are_named_on_the_command_line_and_in_tables() {
    let task = Scene::builtin("env2").expect("env2").task;
    assert!(POLICY_NAMES.contains(&"guarded:NAME"));
    for inner in ["bug2", "random", "distilled"] {
        let name = format!("guarded:{inner}");
        let policy = policy_by_name(&name, &task).expect("guarded policy by name");
        assert_eq!(policy.name(), name);
    }
    assert!(policy_by_name("guarded:nonsense", &task).is_err());
    assert_eq!(model_label("guarded:distilled"), "DISTILLED+GUARD");
    assert_eq!(model_label("guarded:dsac:runs/x"), "DSAC+GUARD");
    assert_eq!(model_label("dsac:runs/x"), "DSAC");
}

#[test]
fn the_guard_leaves_commands_alone_with_nothing_near_and_stops_short_of_a_wall() {
    let cruise = Action {
        v_m_s: 0.4,
        w_rad_s: 0.1,
        climb_m_s: 0.0,
    };
    let goal = Vec2::new(4.0, 0.0);
    let mut guard = guarded_fixed(cruise);
    for _ in 0..5 {
        let a = guard.act(&observe(Vec2::ZERO, 0.0, goal, 0, clear));
        assert_eq!(a, cruise);
    }
    assert_eq!(guard.interventions(), 0);
    // A wall 2 m ahead caps nothing at 0.4 m/s (its braking distance is 0.08 m).
    let far = |k: usize| (k == 11 || k == 12).then_some(2.0);
    assert_eq!(guard.act(&observe(Vec2::ZERO, 0.0, goal, 0, far)), cruise);
    // 0.6 m ahead, inside footprint + margin + stop distance: stop and turn on the spot.
    guard.reset(0);
    let near = |k: usize| (k == 11 || k == 12).then_some(0.6);
    let a = guard.act(&observe(Vec2::ZERO, 0.0, goal, 0, near));
    assert_eq!(a.v_m_s, 0.0, "{a:?}");
    assert!(a.w_rad_s.abs() >= 0.25, "turns away: {a:?}");
    assert_eq!(guard.interventions(), 1);
    // A return beside the vehicle within the escape distance (0.5 m in air) and ahead of
    // abeam: turn the stern to it, away from its side.
    guard.reset(0);
    let left = |k: usize| (k == 14).then_some(0.4); // 30..45 deg, on the left
    let a = guard.act(&observe(Vec2::ZERO, 0.0, goal, 0, left));
    assert_eq!(a.v_m_s, 0.0, "{a:?}");
    assert!(a.w_rad_s < 0.0, "turns right, away from it: {a:?}");
}

#[test]
fn the_guard_deflects_a_command_towards_the_side_it_turns_to() {
    // A return 0.9 m dead ahead (sectors 11 and 12: -15..15 deg): the corridor is blocked
    // within the 0.7 m the deflection asks for, but the brake does not bind yet. A far return
    // behind (sector 0) shows the LiDAR's all-round view.
    let ahead = |k: usize| match k {
        11 | 12 => Some(0.9),
        0 => Some(5.0),
        _ => None,
    };
    let goal = Vec2::new(4.0, 0.0);
    for turn in [0.2f32, -0.2] {
        let command = Action {
            v_m_s: 0.4,
            w_rad_s: turn,
            climb_m_s: 0.0,
        };
        let mut guard = guarded_fixed(command);
        let a = guard.act(&observe(Vec2::ZERO, 0.0, goal, 0, ahead));
        assert!(
            a.w_rad_s * turn.signum() > turn.abs(),
            "turns harder the way it was turning ({turn}): {a:?}"
        );
        assert!(a.v_m_s < command.v_m_s, "slows for the turn: {a:?}");
        assert_eq!(guard.interventions(), 1);
    }
    // Slow commands are turns, left alone while nothing is within the stop distance.
    let slow = Action {
        v_m_s: 0.1,
        w_rad_s: 0.2,
        climb_m_s: 0.0,
    };
    let mut guard = guarded_fixed(slow);
    assert_eq!(guard.act(&observe(Vec2::ZERO, 0.0, goal, 0, ahead)), slow);
    // With braking alone, the same fast command goes on as it was (the brake does not bind).
    let command = Action {
        v_m_s: 0.4,
        w_rad_s: 0.2,
        climb_m_s: 0.0,
    };
    let mut braked = guarded_fixed(command).without_deflection();
    assert_eq!(
        braked.act(&observe(Vec2::ZERO, 0.0, goal, 0, ahead)),
        command
    );
}

#[test]
fn a_non_finite_command_passes_the_guard_and_the_environment_refuses_it() {
    let mut guard = guarded_fixed(Action {
        v_m_s: f32::NAN,
        w_rad_s: 0.0,
        climb_m_s: 0.0,
    });
    let mut env = env("env1", Domain::Air);
    let observation = env.reset(3);
    let action = guard.act(&observation);
    assert!(action.v_m_s.is_nan());
    let err = env.step(action).expect_err("a NaN command is refused");
    assert!(err.to_string().contains("non-finite"), "{err}");
}

#[test]
fn guarded_policies_that_crash_bare_do_not_collide() {
    // Full speed straight on, and uniformly random commands: both hit walls and risers
    // without the guard, in every cell.
    let straight = || {
        Box::new(Fixed(Action {
            v_m_s: 0.5,
            w_rad_s: 0.0,
            climb_m_s: 0.0,
        })) as Box<dyn Policy>
    };
    let mut failures = Vec::new();
    for scene in ["env1", "env2"] {
        for domain in Domain::ALL {
            let mut env = env(scene, domain);
            let task = env.scene().task.clone();
            let random = || policy_by_name("random", &task).expect("random");
            let mut bare_collisions = 0;
            for (what, make) in [
                ("straight", &straight as &dyn Fn() -> Box<dyn Policy>),
                ("random", &random),
            ] {
                for seed in 0..3u64 {
                    let mut bare = make();
                    let e = run_episode(&mut env, bare.as_mut(), seed, Some(3000)).expect("runs");
                    bare_collisions += (e.ending == Ending::Collision) as usize;
                    let mut guarded = SafetyGuard::new(make(), &task);
                    let e = run_episode(&mut env, &mut guarded, seed, Some(3000)).expect("runs");
                    if e.ending != Ending::StepLimit {
                        failures.push(format!(
                            "guarded {what} in {scene} {domain}, seed {seed}: {:?} after {} steps",
                            e.ending, e.steps
                        ));
                    }
                    assert!(guarded.interventions() > 0);
                }
            }
            assert!(
                bare_collisions >= 3,
                "{scene} {domain}: the bare policies hit something"
            );
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn the_shipped_dsac_policy_runs_under_the_guard_through_env2() {
    // A student distilled from the guarded oracle-pursued (assets/policies/dsac_air/README.md):
    // trained by imitation, not through the guard, and best under it.
    let task = Scene::builtin("env2").expect("env2").task;
    let shipped = huauv::agents::dsac::DsacPolicy::shipped(&task).expect("shipped policy");
    assert!(
        !shipped.trained_guarded(),
        "its state.json says guarded = false"
    );
    let mut guarded = policy_by_name("guarded:distilled", &task).expect("guarded:distilled");
    assert_eq!(guarded.name(), "guarded:distilled");
    for domain in Domain::ALL {
        let mut env = env("env2", domain);
        let mut sigmas = Vec::new();
        for seed in 0..4u64 {
            let e = run_episode(&mut env, guarded.as_mut(), seed, Some(2000)).expect("runs");
            assert_eq!(
                e.ending,
                Ending::StepLimit,
                "guarded:dsac in env2 {domain}, seed {seed}: {:?} after {} steps",
                e.ending,
                e.steps
            );
            sigmas.push(sigma(&e));
        }
        // Over episodes: one can go badly (seed 0 under water chases a target round the tank
        // at its own top speed, 0.86), the policy as a whole monitors (0.1-0.3 otherwise).
        let mean = sigmas.iter().sum::<f64>() / sigmas.len() as f64;
        assert!(
            mean < 0.5,
            "it monitors in env2 {domain}: mean sigmas {sigmas:?}"
        );
    }
}

#[test]
fn the_shipped_bare_policy_keeps_off_the_risers_without_the_guard() {
    // `distilled-bare` (assets/policies/dsac_bare/README.md) is meant to act bare: through
    // env2, in both domains, its episodes run to the step limit, where the guarded policy's
    // actor run bare (`distilled`) hits a riser in some of the same episodes.
    let task = Scene::builtin("env2").expect("env2").task;
    let mut bare = policy_by_name("distilled-bare", &task).expect("distilled-bare");
    assert_eq!(bare.name(), "distilled-bare");
    let mut guarded_actor = policy_by_name("distilled", &task).expect("distilled");
    let mut guarded_actor_collided = 0;
    for domain in Domain::ALL {
        let mut env = env("env2", domain);
        for seed in 0..4u64 {
            let e = run_episode(&mut env, bare.as_mut(), seed, Some(2000)).expect("runs");
            assert_eq!(
                e.ending,
                Ending::StepLimit,
                "dsac-bare in env2 {domain}, seed {seed}: {:?} after {} steps",
                e.ending,
                e.steps
            );
            assert!(sigma(&e) < 0.5, "it monitors: {}", sigma(&e));
            let e = run_episode(&mut env, guarded_actor.as_mut(), seed, Some(2000)).expect("runs");
            guarded_actor_collided += (e.ending != Ending::StepLimit) as u32;
        }
    }
    assert!(
        guarded_actor_collided > 0,
        "the seeds should tell the two policies apart"
    );
}

#[test]
fn the_safety_layer_takes_the_tank_from_the_scene_and_the_footprint_from_the_vehicle() {
    use huauv::agents::safety::SafetyConfig;
    let mut scene = Scene::builtin("env2").expect("env2");
    scene.tank.size_x_m = 12.0;
    let shipped = VehicleParams::builtin();
    let config = SafetyConfig::for_scene(&scene, &shipped);
    assert_eq!(config.tank_half_size_m, [6.0, 5.0]);
    // The shipped box's 0.354 m corner stays at the rounded-up default; a wider box widens it.
    assert_eq!(config.footprint_radius_m, 0.36);
    let mut wide = shipped.clone();
    wide.body.half_extents_m = [0.4, 0.3, 0.1];
    let config = SafetyConfig::for_scene(&scene, &wide);
    assert!((config.footprint_radius_m - 0.5).abs() < 1e-6);
    assert_eq!(config.v_max_m_s, scene.task.v_max_m_s);
}

#[test]
fn the_guard_and_bug2_drive_a_tank_of_another_size() {
    // An 8 m x 8 m tank with the risers (the targets' paths shrunk to fit) and a 12 m x 10 m
    // one: the safety layer decodes positions and places the walls with the scene's tank (it
    // once refused any tank but the paper's 10 m x 10 m).
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/env2.toml"))
        .expect("env2.toml");
    let small = text
        .replace("size_x_m = 10.0", "size_x_m = 8.0")
        .replace("size_y_m = 10.0", "size_y_m = 8.0")
        .replace("amplitude_m = [2.0, 5.0]", "amplitude_m = [1.5, 3.5]");
    let wide = text.replace("size_x_m = 10.0", "size_x_m = 12.0");
    for (text, origin) in [(small, "small.toml"), (wide, "wide.toml")] {
        let scene = Scene::from_toml_str(&text, origin).expect(origin);
        for domain in [Domain::Air, Domain::Water] {
            let mut env = MonitoringEnv::new(scene.clone(), domain, VehicleParams::builtin());
            for name in ["guarded:pursuit", "bug2"] {
                for seed in 0..3 {
                    let mut policy = policy_by_name(name, &scene.task).expect(name);
                    let summary = run_episode(&mut env, policy.as_mut(), seed, Some(2000))
                        .expect("the tank is driven");
                    assert_eq!(
                        summary.collisions, 0,
                        "{origin} {name} {domain} seed {seed}: {summary:?}"
                    );
                    assert!(
                        summary.visits.iter().sum::<u32>() > 0,
                        "{origin} {name} {domain} seed {seed} reaches a target: {summary:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn pursuit_drives_at_full_speed_onto_the_flagged_target() {
    let task = Scene::builtin("env1").expect("env1").task;
    let mut pursuit = policy_by_name("pursuit", &task).expect("pursuit");
    assert_eq!(pursuit.name(), "pursuit");
    assert!(POLICY_NAMES.contains(&"pursuit"));
    let clear = |_: usize| None;
    // Target 1 flagged, 15 deg to the left: full speed, turning left at 1.5 /s x 15 deg.
    let left = 15f32.to_radians();
    let goal = Vec2::new(left.cos(), left.sin()) * 2.0;
    let a = pursuit.act(&observe(Vec2::ZERO, 0.0, goal, 1, clear));
    assert_eq!(a.v_m_s, task.v_max_m_s);
    assert!((a.w_rad_s - 1.5 * left).abs() < 1e-4, "{a:?}");
    // Far to the right: the turn is clamped to the bound.
    let a = pursuit.act(&observe(Vec2::ZERO, 0.0, Vec2::new(0.0, -3.0), 2, clear));
    assert_eq!(a.w_rad_s, -task.w_max_rad_s);
    assert_eq!(model_label("guarded:pursuit"), "PURSUIT+GUARD");
}

#[test]
fn the_guard_deflects_round_a_riser_where_braking_alone_stalls() {
    // Pursuit in Env 2: braking alone holds the vehicle in front of a riser while the
    // target it heads for is behind it; the deflection slides it round. Worst gap between
    // visits (s) over the targets, per episode.
    let worst_gap = |deflects: bool, domain: Domain| {
        let mut env = env("env2", domain);
        let task = env.scene().task.clone();
        (0..4u64)
            .map(|seed| {
                let mut guarded = SafetyGuard::new(Box::new(PursuitPolicy::for_task(&task)), &task);
                if !deflects {
                    guarded = guarded.without_deflection();
                }
                let e = run_episode(&mut env, &mut guarded, seed, Some(4000)).expect("runs");
                assert_eq!(
                    e.ending,
                    Ending::StepLimit,
                    "guarded pursuit (deflects {deflects}) in env2 {domain}, seed {seed}"
                );
                e.max_revisit_s.iter().copied().fold(0.0f64, f64::max)
            })
            .collect::<Vec<f64>>()
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    for domain in Domain::ALL {
        let braked = worst_gap(false, domain);
        let deflected = worst_gap(true, domain);
        let report =
            format!("env2 {domain}: worst gaps (s) braked {braked:?}, deflected {deflected:?}");
        // Measured: air 152-213 s braked, 42-77 s deflected; water 96-297 s and 101-134 s.
        assert!(mean(&deflected) < 0.75 * mean(&braked), "{report}");
        if domain == Domain::Air {
            assert!(deflected.iter().all(|&gap| gap < 100.0), "{report}");
            assert!(
                braked.iter().all(|&gap| gap > 100.0),
                "braking alone stalls: {report}"
            );
        }
    }
}

#[test]
fn the_old_names_of_the_shipped_policies_still_work_and_give_the_new_ones() {
    // `dsac` and `dsac-bare` were the shipped students' names before they were named for how
    // they were made; scripts that use them keep working, and the tables say what they are.
    let task = Scene::builtin("env2").expect("env2").task;
    for (old, new) in huauv::agents::OLD_POLICY_NAMES {
        assert_eq!(huauv::agents::current_policy_name(old), *new);
        assert!(POLICY_NAMES.contains(new), "{new}");
        assert!(!POLICY_NAMES.contains(old), "{old} is not offered any more");
        let by_old = policy_by_name(old, &task).expect("the old name");
        assert_eq!(by_old.name(), *new);
        let guarded = policy_by_name(&format!("guarded:{old}"), &task).expect("guarded old name");
        assert_eq!(guarded.name(), format!("guarded:{new}"));
    }
    assert_eq!(huauv::agents::current_policy_name("bug2"), "bug2");
}

#[test]
fn the_shipped_rl_policy_loads_acts_and_is_labelled_with_its_learner() {
    // `rl` (assets/policies/rl/README.md): learned from the task's reward alone, bare.
    let scene = Scene::builtin("env2").expect("env2");
    let mut policy = policy_by_name("rl", &scene.task).expect("rl");
    assert_eq!(policy.name(), "rl");
    let algo = huauv::agents::dsac::shipped_rl_algo();
    assert!(["ppo", "dsac"].contains(&algo.as_str()), "{algo}");
    assert_eq!(model_label("rl"), format!("RL-{}", algo.to_uppercase()));
    let readme = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/policies/rl/README.md"),
    )
    .expect("the rl policy's README");
    assert!(readme.contains("no teacher, no guard"), "{readme}");
    policy
        .prepare(&scene, &huauv::physics::VehicleParams::builtin())
        .unwrap();
    let mut env = env("env2", Domain::Air);
    let mut obs = env.reset(1);
    policy.reset(1);
    for _ in 0..20 {
        let action = policy.act(&obs);
        assert!(action.v_m_s.is_finite() && action.w_rad_s.is_finite());
        obs = env.step(action).unwrap().observation;
    }
}
