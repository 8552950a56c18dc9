//! Reading TOML configuration files (scenes, vehicles) with errors that name the file.

use std::path::Path;

use serde::de::DeserializeOwned;

use crate::error::{Error, Result};

/// Parses `text`; `origin` names the source and `needs` says what a minimal file holds.
pub(crate) fn parse_toml<T: DeserializeOwned>(text: &str, origin: &str, needs: &str) -> Result<T> {
    // A file with no keys at all (empty, blank, only comments) gets its own message rather
    // than serde's "missing field" for the first required key.
    if toml::from_str::<toml::Table>(text).is_ok_and(|t| t.is_empty()) {
        return Err(Error::Parse {
            origin: origin.into(),
            message: format!("file is empty: no keys ({needs})"),
        });
    }
    toml::from_str(text).map_err(|e| Error::Parse {
        origin: origin.into(),
        message: e.to_string().trim_end().replace('\n', " | "),
    })
}

/// Parses a file of settings in which every key is optional (an empty file keeps the
/// defaults); `origin` names the source.
pub(crate) fn parse_settings<T: DeserializeOwned>(text: &str, origin: &str) -> Result<T> {
    toml::from_str(text).map_err(|e| Error::Parse {
        origin: origin.into(),
        message: e.to_string().trim_end().replace('\n', " | "),
    })
}

/// Reads a whole text file, naming it in the error.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        action: "read file",
        source,
    })
}

/// Writes a file atomically: `write` fills a temporary file beside `path`, which is then
/// renamed over it, so a reader (or an interrupted run) never sees a half-written file.
pub(crate) fn write_atomically(
    path: &Path,
    write: impl FnOnce(&Path) -> std::io::Result<()>,
) -> Result<()> {
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let tmp = path.with_file_name(format!(".{file_name}.tmp-{}", std::process::id()));
    let io_err = |source| Error::Io {
        path: path.to_path_buf(),
        action: "write file",
        source,
    };
    if let Err(e) = write(&tmp) {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err(e));
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io_err(e)
    })
}
