//! One error type for the library: every failure names what was wrong and where.

use std::path::PathBuf;

/// Errors raised while loading inputs or running the simulator.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file or folder could not be read, written or created.
    #[error("{path}: cannot {action}: {source}")]
    Io {
        path: PathBuf,
        /// What was attempted ("read file", "write file", "create folder", ...).
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// A configuration file is syntactically wrong or has unknown, missing or mistyped fields.
    #[error("{origin}: {message}")]
    Parse { origin: String, message: String },
    /// A configuration value is out of its allowed range.
    #[error("{origin}: field `{field}`: {message}")]
    Invalid {
        origin: String,
        field: String,
        message: String,
    },
    /// A name given on the command line or in a file does not exist (scene, domain, policy).
    #[error("unknown {kind} `{name}` (expected one of: {expected})")]
    Unknown {
        kind: &'static str,
        name: String,
        expected: String,
    },
    /// An action that cannot be simulated (NaN or infinite set-points).
    #[error("{0}")]
    Action(String),
    /// A call was made in a state that does not allow it (for example `step` before `reset`).
    #[error("{0}")]
    State(String),
    /// The GPU back end failed: no adapter, no device, a shader or pipeline that did not
    /// build, a lost device, a failed readback. The message names the step that failed.
    #[error("GPU: {0}")]
    Gpu(String),
}

/// Convenience alias used across the crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn invalid(
        origin: &str,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Error::Invalid {
            origin: origin.to_string(),
            field: field.into(),
            message: message.into(),
        }
    }
}
