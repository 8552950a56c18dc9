//! The distillation's settings ([`DistillConfig`], a recipe file or flags) and what
//! `huauv distill` is given ([`DistillOptions`]).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::agents::dsac::DsacConfig;
use crate::error::{Error, Result};

/// The distillation's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DistillConfig {
    /// DAgger rounds (collect, then fit).
    pub rounds: usize,
    /// Environment steps gathered per round, over all environments.
    pub steps_per_round: u64,
    /// Environments driven side by side (environment i in the (i mod n)-th scene).
    pub envs: usize,
    /// Control steps per episode (shorter than the evaluation's 5000, for more starts).
    pub episode_steps: u32,
    /// Adam steps on the dataset after each round's collection.
    pub updates_per_round: usize,
    pub batch_size: usize,
    pub lr: f64,
    /// beta: the teacher drives a step of round r with probability beta^r.
    pub teacher_share: f32,
    /// The number of the first round (0; a distillation that goes on from an earlier one's
    /// student starts where it ended, so that the teacher's share goes on falling).
    pub first_round: usize,
    /// The weight of a step on which the teacher's guard changed its policy's command (1:
    /// every step alike).
    pub guard_weight: f32,
    /// The share of episodes in which the student sees only the range sectors the water
    /// domain's sensor (the forward-looking sonar) covers, the others reading 1.0 as they do
    /// under water, while the teacher still sees them all: so that a student taught in air
    /// also learns to act on the sonar's narrow view. 0 by default.
    pub narrow_view_share: f32,
    /// In those episodes, the teacher sees the narrow view too: its guard then learns the
    /// sonar's field of view and acts as it does under water (its slower narrow-view limits,
    /// its memory of returns the view has passed), and its policy drives on what the sonar
    /// would show, so the student is taught the teacher's under-water way of driving, still
    /// in air. Off by default (the teacher sees everything).
    pub narrow_view_teacher: bool,
    /// The share of episodes in which the student's own commands, on the steps it drives, go
    /// through a safety guard of its own (on the student's view), as they do when it is
    /// evaluated as `guarded:dsac:PATH`: so that the dataset also holds the states a guarded
    /// student reaches, labelled by the teacher. 0 by default (the student drives bare).
    pub student_guard_share: f32,
    /// The student's own guard (on the student's view) runs on every step, driving only in
    /// the `student_guard_share` episodes; where it changes the student's command, that step's
    /// label is the guarded command instead of the teacher's, weighted `guard_weight`. The
    /// teacher's guard corrects the teacher's intent, which the student cannot see (the
    /// oracle knows the targets' paths): near a riser the two disagree on the way round, and
    /// the student learns an average that drives on. Its own guard corrects its own intent,
    /// a label it can fit, so that bare it drives as it does guarded. Off by default.
    pub own_guard_labels: bool,
    /// Clearance (m) that the student's own guard keeps beyond the usual margin (the safety
    /// layer's 0.2 m on each side of a path): with `own_guard_labels`, labels that give the
    /// risers a wider berth than the guard needs, so that a student that fits them only
    /// roughly still keeps clear. 0 by default.
    pub own_guard_margin_m: f32,
    /// In the narrow-view episodes (`narrow_view_share`), the clearance (m) the student's own
    /// guard keeps beyond the usual margin in place of `own_guard_margin_m`: under water the
    /// current carries a vehicle that stands beside a riser into it, where in air nothing
    /// does, so the berth that keeps a roughly fitted student clear there is wider than the
    /// one that lets it drive briskly round the risers in air. Unset, `own_guard_margin_m`
    /// in every episode.
    pub own_guard_margin_narrow_m: Option<f32>,
    /// How the student's mean command is scored against its label: `squared` (the mean of
    /// the labels seen in a state is what fits best) or `absolute` (their median: where one
    /// state is labelled now "stop and turn" and now "drive on", the majority wins instead of
    /// a half-speed average that neither label asked for). `squared` by default.
    pub imitation_loss: ImitationLoss,
    pub seed: u64,
}

/// The imitation loss of [`DistillConfig::imitation_loss`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ImitationLoss {
    /// `sum_b w_b |tanh(mu(s_b)) - a*_b|^2 / sum_b w_b`.
    #[default]
    Squared,
    /// `sum_b w_b |tanh(mu(s_b)) - a*_b|_1 / sum_b w_b`.
    Absolute,
}

impl std::str::FromStr for ImitationLoss {
    type Err = String;

    fn from_str(text: &str) -> std::result::Result<Self, String> {
        match text {
            "squared" => Ok(ImitationLoss::Squared),
            "absolute" => Ok(ImitationLoss::Absolute),
            other => Err(format!(
                "`{other}` is not an imitation loss: squared or absolute"
            )),
        }
    }
}

impl Default for DistillConfig {
    fn default() -> Self {
        DistillConfig {
            rounds: 12,
            steps_per_round: 40_000,
            envs: 8,
            episode_steps: 2000,
            updates_per_round: 2000,
            batch_size: 256,
            lr: 3e-4,
            teacher_share: 0.5,
            first_round: 0,
            guard_weight: 4.0,
            narrow_view_share: 0.0,
            narrow_view_teacher: false,
            student_guard_share: 0.0,
            own_guard_labels: false,
            own_guard_margin_m: 0.0,
            own_guard_margin_narrow_m: None,
            imitation_loss: ImitationLoss::Squared,
            seed: 0,
        }
    }
}

impl DistillConfig {
    /// Reads a TOML file of settings (any subset; the rest keep their defaults).
    pub fn from_file(path: &Path) -> Result<DistillConfig> {
        let text = crate::config::read_text(path)?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// [`DistillConfig::from_file`] on text; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<DistillConfig> {
        let config: DistillConfig = crate::config::parse_settings(text, origin)?;
        config.validate(origin)?;
        Ok(config)
    }

    pub fn validate(&self, origin: &str) -> Result<()> {
        let bad = |field: &str, message: String| {
            Err(Error::Invalid {
                origin: origin.into(),
                field: field.into(),
                message,
            })
        };
        let positive = [
            ("rounds", self.rounds as u64),
            ("steps_per_round", self.steps_per_round),
            ("envs", self.envs as u64),
            ("episode_steps", self.episode_steps as u64),
            ("batch_size", self.batch_size as u64),
        ];
        for (field, value) in positive {
            if value == 0 {
                return bad(field, "must be at least 1".into());
            }
        }
        if self.steps_per_round < self.envs as u64 {
            return bad(
                "steps_per_round",
                format!(
                    "{} is fewer than one per environment ({})",
                    self.steps_per_round, self.envs
                ),
            );
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", format!("{} is not a positive number", self.lr));
        }
        if !(0.0..=1.0).contains(&self.teacher_share) {
            return bad(
                "teacher_share",
                format!("{} is outside [0, 1]", self.teacher_share),
            );
        }
        if !(0.0..=1.0).contains(&self.student_guard_share) {
            return bad(
                "student_guard_share",
                format!("{} is outside [0, 1]", self.student_guard_share),
            );
        }
        if !(0.0..=1.0).contains(&self.narrow_view_share) {
            return bad(
                "narrow_view_share",
                format!("{} is outside [0, 1]", self.narrow_view_share),
            );
        }
        if self.narrow_view_teacher && self.narrow_view_share == 0.0 {
            return bad(
                "narrow_view_teacher",
                "applies to the narrow-view episodes only: give narrow_view_share > 0".into(),
            );
        }
        if !(0.0..=1.0).contains(&self.own_guard_margin_m) {
            return bad(
                "own_guard_margin_m",
                format!("{} is not a distance in [0, 1] m", self.own_guard_margin_m),
            );
        }
        if let Some(margin) = self.own_guard_margin_narrow_m {
            if !(0.0..=1.0).contains(&margin) {
                return bad(
                    "own_guard_margin_narrow_m",
                    format!("{margin} is not a distance in [0, 1] m"),
                );
            }
            if self.narrow_view_share == 0.0 {
                return bad(
                    "own_guard_margin_narrow_m",
                    "applies to the narrow-view episodes only: give narrow_view_share > 0".into(),
                );
            }
        }
        if !(self.guard_weight.is_finite() && self.guard_weight >= 0.0) {
            return bad(
                "guard_weight",
                format!("{} is not a number >= 0", self.guard_weight),
            );
        }
        Ok(())
    }
}

/// What to distil, from what, where: everything `huauv distill` is given.
#[derive(Clone, Debug)]
pub struct DistillOptions {
    /// The policy imitated, by its command-line name (`guarded:dsac`, `guarded:pursuit`,
    /// `oracle`, ...).
    pub teacher: String,
    /// Where the student starts: `dsac` (the shipped actor), `dsac:PATH` (a trained one, whose
    /// input mapping it keeps), or `new` (fresh weights, with `new_student`'s width and input
    /// mapping).
    pub student: String,
    /// The settings of a `new` student that decide its network: `hidden`, `sector_scale`,
    /// `target_order`, `target_velocity`, `range_memory_*`, `residual` (its first weights come
    /// from `config.seed`).
    pub new_student: DsacConfig,
    /// Built-in scenes or scene files, comma-separated.
    pub scene: String,
    pub domain: String,
    /// The run folder (new).
    pub out: PathBuf,
    pub config: DistillConfig,
    /// The command line, for the policy's notes.
    pub command: String,
}
