//! The writer's error: what cannot be written, and why.

use std::io;
use std::path::{Path, PathBuf};

/// How many foreign paths an error lists.
const LIST_AT_MOST: usize = 5;

/// A destination that cannot be written, or a write that failed.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: io::Error },
    #[error(
        "{}: another hexrobust run{} is writing there; wait for it to finish or choose another --out",
        path.display(),
        holder.map(|p| format!(" (process {p})")).unwrap_or_default()
    )]
    Busy { path: PathBuf, holder: Option<u32> },
    #[error(
        "{}: holds {} that hexrobust did not write ({}{}); choose a new or empty --out, move them away, or pass --keep-other-files to write the report beside them (they are kept)",
        dir.display(),
        if files.len() == 1 { "a file".to_string() } else { format!("{} files", files.len()) },
        files.iter().take(LIST_AT_MOST).map(|f| f.display().to_string()).collect::<Vec<_>>().join(", "),
        if files.len() > LIST_AT_MOST { ", …" } else { "" }
    )]
    Foreign { dir: PathBuf, files: Vec<PathBuf> },
    #[error(
        "{}: this file was not written by hexrobust and the report would overwrite it; move it away or choose another --out",
        path.display()
    )]
    WouldOverwrite { path: PathBuf },
    #[error(
        "{}: {what} that hexrobust did not write is where the report writes its files; move it away or choose another --out",
        path.display()
    )]
    InTheWay { path: PathBuf, what: String },
    #[error("{}: {reason}; {fix}", path.display())]
    Unusable {
        path: PathBuf,
        reason: String,
        fix: String,
    },
}

impl WriteError {
    pub(super) fn io(path: &Path) -> impl FnOnce(io::Error) -> WriteError + '_ {
        move |source| WriteError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

pub(super) type Result<T> = std::result::Result<T, WriteError>;
