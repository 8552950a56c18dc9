//! The run's CSV logs (`episodes.csv`, `updates.csv`): appended row by row as training goes, and
//! cut back to the checkpoint when a run resumes.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Appends lines to a CSV file, writing the header when the file is new.
pub(super) struct CsvLog {
    file: std::fs::File,
    path: PathBuf,
}

impl CsvLog {
    pub(super) fn open(path: PathBuf, header: &str) -> Result<CsvLog> {
        let new = !path.exists();
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|source| Error::Io {
                path: path.clone(),
                action: "open for appending",
                source,
            })?;
        if new {
            writeln!(file, "{header}").map_err(|source| Error::Io {
                path: path.clone(),
                action: "write file",
                source,
            })?;
        }
        Ok(CsvLog { file, path })
    }

    /// Drops the rows written after the checkpoint a run resumes from (their first column, an
    /// episode or update number, is `>= first_dropped`): they are done again, and a log must
    /// not hold two versions of one episode.
    pub(super) fn truncate_after_checkpoint(path: &Path, first_dropped: u64) -> Result<()> {
        let Ok(text) = std::fs::read_to_string(path) else {
            return Ok(()); // no log yet
        };
        let mut kept = String::with_capacity(text.len());
        for (i, line) in text.lines().enumerate() {
            let number = line.split(',').next().and_then(|f| f.parse::<u64>().ok());
            if i == 0 || number.is_some_and(|n| n < first_dropped) {
                kept.push_str(line);
                kept.push('\n');
            }
        }
        if kept.len() == text.len() {
            return Ok(());
        }
        crate::config::write_atomically(path, |tmp| std::fs::write(tmp, &kept))
    }

    pub(super) fn line(&mut self, text: String) -> Result<()> {
        writeln!(self.file, "{text}").map_err(|source| Error::Io {
            path: self.path.clone(),
            action: "write file",
            source,
        })
    }
}

