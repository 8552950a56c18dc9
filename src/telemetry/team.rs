//! Recording a team's episode (`huauv run --vehicles N`): vehicle 0 as a single episode is
//! recorded (its pose, coverage, trail, the targets and the metrics, under the usual paths),
//! and every other vehicle in its own colour ([`crate::render::palette::team_rgb`]):
//!
//! | path | archetype | when |
//! |---|---|---|
//! | `world/teammates/<k>` | `Boxes3D`: vehicle k's hull, labelled with its claim (`V<k> -> T<i>`) | every step it runs |
//! | `world/teammates/<k>/coverage` | `LineStrips3D`: its sensor's wedge (in the world frame) | every step it runs |
//! | `world/teammates/<k>/trail` | `LineStrips3D`: its last positions | every [`crate::render::TRAIL_EVERY_STEPS`] steps |
//! | `world/claims` | `LineStrips3D`: from each vehicle to the target it has claimed, in its colour | every step |
//! | `metrics/team/sigma_mean` | `Scalars`: the team's mean uncertainty | every step |
//!
//! Vehicle numbers in labels count from 1 (vehicle 0 is `V1`), as targets do. Frames (PNG and
//! `camera/<view>`) show the whole team ([`crate::render::frame_from_team`]).

use std::time::Instant;

use super::{EpisodeLogOptions, EpisodeLogger, Telemetry};
use crate::agents::team::TeamPolicy;
use crate::error::{Error, Result};
use crate::math::Vec3;
use crate::render::{FrameSequence, TRAIL_EVERY_STEPS, palette};
use crate::team::{TeamEnv, TeamStats};

/// One team episode, recorded to Rerun and/or rendered as frames.
#[derive(Debug)]
pub struct RecordedTeamEpisode {
    pub stats: TeamStats,
    /// Wall-clock seconds the episode took, recording included.
    pub wall_s: f64,
    /// Why the frames stopped before the episode ended, if they did.
    pub frame_error: Option<Error>,
}

fn color(k: usize) -> rerun::Color {
    let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    let [r, g, b] = palette::team_rgb(k);
    rerun::Color::from_rgb(q(r), q(g), q(b))
}

/// Runs one episode of `policy` on `team` from `reset(seed)` (at most `steps` control steps),
/// logging it into `telemetry` and rendering `frames`, each if given.
pub fn record_team_episode(
    team: &mut TeamEnv,
    policy: &mut TeamPolicy,
    seed: u64,
    steps: Option<u32>,
    mut telemetry: Option<&mut Telemetry>,
    mut frames: Option<&mut FrameSequence>,
) -> Result<RecordedTeamEpisode> {
    let t0 = Instant::now();
    policy.reset(seed);
    let mut observations = team.reset(seed);
    let n = team.len();
    let dt_s = team.scene().task.control_dt_s() as f64;
    let mut logger = telemetry.as_deref_mut().and_then(|t| {
        let first = team.member(0)?;
        Some(EpisodeLogger::begin(t, first, EpisodeLogOptions::default()))
    });
    let mut trails: Vec<Vec<[f32; 3]>> = vec![Vec::new(); n];
    let mut frame_error = None;
    if let Some(f) = frames.as_deref_mut() {
        f.follow_team(team, 0);
    }
    let max_steps = steps.unwrap_or(u32::MAX);
    let mut step = 0u32;
    loop {
        let actions = policy.act(&observations, team);
        if let Some(t) = telemetry.as_deref_mut() {
            t.set_time(step as u64, step as f64 * dt_s);
            log_team(t, team, policy.claims(), &mut trails, step);
        }
        let last = step >= max_steps;
        if let Some(f) = frames.as_deref_mut().filter(|f| f.wants(step, last))
            && frame_error.is_none()
        {
            match f.capture_team(team, Some(policy.claims()), step) {
                Ok(captured) => {
                    if let Some(t) = telemetry.as_deref_mut() {
                        for c in captured {
                            t.png(&format!("camera/{}", c.view.name()), c.png);
                        }
                    }
                }
                Err(e) => frame_error = Some(e),
            }
        }
        if last {
            break;
        }
        if let Some(a) = actions
            .iter()
            .find(|a| !(a.v_m_s.is_finite() && a.w_rad_s.is_finite() && a.climb_m_s.is_finite()))
        {
            return Err(Error::Action(format!(
                "policy {} returned a non-finite action ({a:?}) at step {step}",
                policy.name()
            )));
        }
        let result = team.step(&actions)?;
        step += 1;
        for (k, r) in result.results.into_iter().enumerate() {
            let Some(r) = r else { continue };
            if let Some(e) = &r.info.error {
                return Err(Error::State(format!("vehicle {k} at step {step}: {e}")));
            }
            if k == 0
                && let (Some(t), Some(logger), Some(member)) =
                    (telemetry.as_deref_mut(), logger.as_mut(), team.member(0))
            {
                logger.log_step(t, member, &actions[0], &r);
            }
            observations[k] = r.observation;
        }
        if let Some(f) = frames.as_deref_mut() {
            f.follow_team(team, step);
        }
        if result.done {
            if let Some(f) = frames.as_deref_mut().filter(|_| frame_error.is_none())
                && let Err(e) = f.capture_team(team, Some(policy.claims()), step)
            {
                frame_error = Some(e);
            }
            break;
        }
    }
    let stats = team
        .stats()
        .cloned()
        .ok_or_else(|| Error::State("the team was never reset".into()))?;
    Ok(RecordedTeamEpisode {
        stats,
        wall_s: t0.elapsed().as_secs_f64(),
        frame_error,
    })
}

/// The other vehicles, the claims and the team's uncertainty at `step`.
fn log_team(
    t: &mut Telemetry,
    team: &TeamEnv,
    claims: &[usize],
    trails: &mut [Vec<[f32; 3]>],
    step: u32,
) {
    let Some(targets) = team.member(0).and_then(|m| m.targets()) else {
        return;
    };
    let mut claim_lines = Vec::new();
    let mut claim_colors = Vec::new();
    for k in 0..team.len() {
        let Some(member) = team.member(k).filter(|_| team.is_running(k)) else {
            continue;
        };
        let Some(world) = member.world() else {
            continue;
        };
        let body = world.body_state();
        let p = body.position;
        let claim = claims.get(k).copied();
        if let Some(target) = claim.and_then(|i| targets.targets.get(i)) {
            let z = target.height_m.unwrap_or(p.z);
            claim_lines.push(vec![
                p.to_array(),
                [target.position_m.x, target.position_m.y, z],
            ]);
            claim_colors.push(color(k));
        }
        if step.is_multiple_of(TRAIL_EVERY_STEPS) {
            let trail = &mut trails[k];
            if trail.len() == crate::render::MAX_TRAIL_POINTS {
                trail.remove(0);
            }
            trail.push(p.to_array());
            if k > 0 {
                t.log(
                    &format!("world/teammates/{k}/trail"),
                    &rerun::LineStrips3D::new([trail.clone()])
                        .with_colors([color(k)])
                        .with_radii([0.01]),
                );
            }
        }
        if k == 0 {
            continue;
        }
        let q = body.rotation;
        let label = match claim {
            Some(i) => format!("V{} -> T{}", k + 1, i + 1),
            None => format!("V{}", k + 1),
        };
        t.log(
            &format!("world/teammates/{k}"),
            &rerun::Boxes3D::from_centers_and_half_sizes(
                [p.to_array()],
                [member.vehicle().body.half_extents_m],
            )
            .with_quaternions([rerun::Quaternion::from_xyzw([q.x, q.y, q.z, q.w])])
            .with_colors([color(k)])
            .with_labels([label]),
        );
        let heading = q * Vec3::X;
        let yaw = heading.y.atan2(heading.x);
        let (half_fov, range) = crate::telemetry::episode::sensor_wedge(member.sensing_medium());
        t.log(
            &format!("world/teammates/{k}/coverage"),
            &rerun::LineStrips3D::new([crate::telemetry::episode::wedge_points(
                p, yaw, half_fov, range,
            )])
            .with_colors([color(k)]),
        );
    }
    t.log(
        "world/claims",
        &rerun::LineStrips3D::new(claim_lines)
            .with_colors(claim_colors)
            .with_radii([0.015]),
    );
    let n = targets.sigma.len().max(1) as f64;
    t.scalar(
        "metrics/team/sigma_mean",
        targets.sigma.iter().map(|s| *s as f64).sum::<f64>() / n,
    );
}
