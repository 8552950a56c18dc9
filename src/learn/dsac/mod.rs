//! DSAC's learning side: distributional soft actor-critic with quantile critics (Ma et al.
//! 2020), trained in air on LiDAR by parallel workers feeding one replay buffer. The networks'
//! settings ([`crate::agents::dsac::DsacConfig`]) and the actor that acts live with the policy.
//!
//! * [`algorithm`]: one update, the math in the paper's order.
//! * [`quantile`]: the quantile fractions, the quantile Huber loss and the target quantiles.
//! * [`critic`]: the quantile critic network.
//! * [`replay`]: the bounded replay buffer.
//! * [`train`]: workers, the learner, metrics and checkpoints (`huauv train`).
//! * [`checkpoint`]: saving and loading everything a run needs to continue.
//! * [`vector`]: DSAC collecting from the native vector env (hundreds of envs, one actor call
//!   per step; `huauv train --algo dsac --envs N`).

pub mod algorithm;
pub mod checkpoint;
pub mod critic;
pub mod params;
pub mod quantile;
pub mod replay;
pub mod train;
pub mod vector;
