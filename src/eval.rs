//! Running policies in the environment and summarising what happened.

use std::fmt;

use crate::agents::Policy;
use crate::error::Result;
use crate::task::MonitoringEnv;

/// How an episode ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Ending {
    /// The horizon (or the step limit) was reached.
    Truncated,
    /// The vehicle touched a wall, the floor or an obstacle.
    Collision,
    /// The physics blew up; the message says how.
    Error(String),
    /// Stopped by the caller's step limit before the horizon.
    StepLimit,
}

/// One episode, summarised.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeSummary {
    pub scene: String,
    pub domain: String,
    pub policy: String,
    pub seed: u64,
    pub steps: u32,
    pub time_s: f64,
    pub collisions: u32,
    pub total_reward: f64,
    pub mean_sigma: Vec<f64>,
    pub first_visit_s: Vec<Option<f64>>,
    pub visits: Vec<u32>,
    pub max_revisit_s: Vec<f64>,
    pub ending: Ending,
}

/// Runs one episode from `reset(seed)` until it ends or `max_steps` control steps have passed.
pub fn run_episode(
    env: &mut MonitoringEnv,
    policy: &mut dyn Policy,
    seed: u64,
    max_steps: Option<u32>,
) -> Result<EpisodeSummary> {
    let mut observation = env.reset(seed);
    policy.reset(seed);
    let limit = max_steps.unwrap_or(u32::MAX);
    let mut ending = Ending::StepLimit;
    for _ in 0..limit {
        let action = policy.act(&observation);
        let result = env.step(action)?;
        observation = result.observation;
        if let Some(e) = result.info.error {
            ending = Ending::Error(e);
            break;
        }
        if result.info.collided {
            ending = Ending::Collision;
            break;
        }
        if result.truncated {
            ending = Ending::Truncated;
            break;
        }
    }
    let stats = env.stats().cloned().expect("reset was called");
    Ok(EpisodeSummary {
        scene: env.scene().name.clone(),
        domain: env.domain().to_string(),
        policy: policy.name().to_string(),
        seed,
        steps: stats.steps,
        time_s: stats.time_s,
        collisions: stats.collisions,
        total_reward: stats.total_reward,
        mean_sigma: stats.mean_sigma(),
        first_visit_s: stats.first_visit_s.clone(),
        visits: stats.visits.clone(),
        max_revisit_s: stats.max_revisit_s.clone(),
        ending,
    })
}

impl fmt::Display for EpisodeSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let ending = match &self.ending {
            Ending::Truncated => "horizon reached (truncated)".to_string(),
            Ending::Collision => "collision (terminated)".to_string(),
            Ending::Error(e) => format!("error: {e}"),
            Ending::StepLimit => "step limit reached".to_string(),
        };
        writeln!(
            f,
            "episode: scene {} | domain {} | policy {} | seed {}",
            self.scene, self.domain, self.policy, self.seed
        )?;
        writeln!(
            f,
            "  steps {} ({:.1} s simulated) | collisions {} | return {:.2} | ended: {ending}",
            self.steps, self.time_s, self.collisions, self.total_reward
        )?;
        writeln!(
            f,
            "  target | mean sigma | first visit (s) | visits | max revisit (s)"
        )?;
        for i in 0..self.mean_sigma.len() {
            let first = self.first_visit_s[i]
                .map(|t| format!("{t:.1}"))
                .unwrap_or_else(|| "never".into());
            writeln!(
                f,
                "  {:>6} | {:>10.4} | {:>15} | {:>6} | {:>15.1}",
                i + 1,
                self.mean_sigma[i],
                first,
                self.visits[i],
                self.max_revisit_s[i]
            )?;
        }
        Ok(())
    }
}
