//! `huauv`: a simulator and learning stack for hybrid aerial-underwater vehicles (HUAUVs).
//!
//! It implements the persistent-monitoring system of Grando et al., "Cross domain Persistent
//! Monitoring for Hybrid Aerial Underwater Vehicles": one vehicle keeps the uncertainty of
//! moving targets low in a 10 m x 10 m tank, in air (LiDAR) or under water (sonar).
//!
//! Data flows one way, and each stage is a module:
//! [`scene`] (what the world is, immutable) -> [`physics`] (rapier3d world, fluid forces,
//! low-level controller) -> [`sensors`] (LiDAR, sonar) -> [`task`] (observation, reward) ->
//! [`agents`] (policies: what acts) -> action -> [`physics`]. Above them: [`learn`] (what
//! learns a policy: DSAC's learner, replay and training loop; the distillation), [`eval`]
//! (trials, tables, plots), [`render`] (off-screen frames) and [`telemetry`] (Rerun recordings
//! and live streams, and the training observer that feeds them). [`csv_io`] is how every CSV
//! file is read and written.

pub mod agents;
pub mod bench;
mod config;
pub mod csv_io;
pub mod demo;
pub mod error;
pub mod eval;
pub mod learn;
pub mod path_length;
pub mod physics;
mod prefetch;
pub mod render;
pub mod rng;
pub mod scene;
pub mod sensors;
mod step_pool;
pub mod targets;
pub mod task;
pub mod team;
pub mod telemetry;
pub mod vector;

pub use error::{Error, Result};
pub use scene::{Domain, Scene};
pub use task::{Action, MonitoringEnv, Observation, StepInfo, StepResult};

/// The math types rapier3d speaks (glam through glamx); the crate uses no second glam.
pub mod math {
    pub use rapier3d::glamx::{EulerRot, Quat, Vec2, Vec3};
}
