//! The one writer for everything hexrobust leaves on disk: a report directory or a
//! single output file is staged beside its destination and installed whole.
//!
//! For a destination `P/NAME`:
//!
//! ```text
//! P/.NAME.hexrobust-lock              held (flock) by the one run writing P/NAME
//! P/.NAME.hexrobust-stage-<pid>-<n>   the report being written
//! P/.NAME.hexrobust-old-<pid>-<n>     the previous report, moved aside (only where the
//!                                     platform cannot exchange two directories)
//! P/NAME/.hexrobust-report.json       the manifest: every file the report holds
//! ```
//!
//! The rules, and why:
//!
//! - **Checked before computing.** [`ReportDir::prepare`] takes the lock, cleans up
//!   after dead runs, checks the destination and creates the staging directory, so an
//!   unwritable parent, a name that is too long, a file in the way or a directory of
//!   someone else's files is an error before any simulation starts.
//! - **Nothing foreign is lost.** A report directory lists its files in its manifest.
//!   A destination that holds anything else (a user's notes, the study file, the shards
//!   being merged) is refused unless the caller asks to keep such files
//!   ([`ExistingFiles::Keep`]); then they stay, and only the report's own files are
//!   replaced. A foreign file where the report would write one is always refused.
//! - **Whole or not at all.** The new report is complete in its staging directory
//!   before the old one is touched. On Linux the two directories are exchanged in one
//!   `renameat2(RENAME_EXCHANGE)`, so the destination holds the whole old report or the
//!   whole new one at every instant; elsewhere the old report is moved aside and the
//!   next run moves it back if the process died between the two renames. Writing
//!   beside foreign files installs file by file after recording the plan in the staged
//!   directory; a run killed during that install is completed by the next run.
//! - **One writer at a time.** A second run into the same destination is refused while
//!   the first holds the lock, naming the first's process id.
//! - **Leftovers are cleaned.** Whoever takes the lock next removes the staging
//!   directories of runs that died, finishing or undoing their install as above.

use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// The manifest's file name inside a report directory.
pub const MANIFEST: &str = ".hexrobust-report.json";
/// The install plan inside a staged directory that is being installed file by file.
const JOURNAL: &str = ".hexrobust-installing.json";
/// Longest destination name accepted, in bytes: the staging sibling adds about 40 to
/// it and most file systems stop at 255.
pub const MAX_NAME_BYTES: usize = 200;
/// How many foreign paths an error lists.
const LIST_AT_MOST: usize = 5;

/// What to do with files in the destination that hexrobust did not write.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ExistingFiles {
    /// Refuse the destination (the default: nothing of the user's is at risk).
    #[default]
    Refuse,
    /// Keep them and write the report's files beside them.
    Keep,
}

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
    #[error("{}: {reason}; {fix}", path.display())]
    Unusable {
        path: PathBuf,
        reason: String,
        fix: String,
    },
}

impl WriteError {
    fn io(path: &Path) -> impl FnOnce(io::Error) -> WriteError + '_ {
        move |source| WriteError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

type Result<T> = std::result::Result<T, WriteError>;

#[derive(Serialize, Deserialize)]
struct Manifest {
    written_by: String,
    files: Vec<PathBuf>,
}

#[derive(Serialize, Deserialize)]
struct Journal {
    /// Destination the staged report is being installed into.
    out: PathBuf,
    /// Files of the previous report that the new one does not have: removed.
    remove: Vec<PathBuf>,
}

/// Aborts the process at a named point of an install when the environment asks for it,
/// as `kill -9` would: the tests use it to show that every point leaves a whole report.
fn crash_point(point: &str) {
    if std::env::var_os("HEXROBUST_TEST_ABORT_AT").is_some_and(|v| v == point) {
        std::process::abort();
    }
}

/// `P` and `NAME` of a destination, with `.`/`..`/symbolic links resolved.
fn split(out: &Path) -> Result<(PathBuf, String)> {
    let resolved = match fs::symlink_metadata(out) {
        // A link to a directory is written through: the report replaces its target.
        Ok(m) if m.file_type().is_symlink() => out.canonicalize().map_err(WriteError::io(out))?,
        _ if out.file_name().is_none() => out.canonicalize().map_err(WriteError::io(out))?,
        _ => out.to_path_buf(),
    };
    let Some(name) = resolved.file_name() else {
        return Err(WriteError::Unusable {
            path: out.into(),
            reason: "the file system's root cannot be a report directory".into(),
            fix: "give a directory below it".into(),
        });
    };
    let name = name.to_string_lossy().into_owned();
    if name.len() > MAX_NAME_BYTES {
        return Err(WriteError::Unusable {
            path: out.into(),
            reason: format!(
                "the name is {} bytes long, more than the {MAX_NAME_BYTES} allowed",
                name.len()
            ),
            fix: "choose a shorter --out".into(),
        });
    }
    let parent = match resolved.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok((parent, name))
}

/// A name `.NAME.hexrobust-<tag>-<pid>-<n>` beside the destination, unique in this process.
fn sibling(parent: &Path, name: &str, tag: &str) -> PathBuf {
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    parent.join(format!(".{name}.hexrobust-{tag}-{}-{n}", std::process::id()))
}

/// Whether `entry` is a `.NAME.hexrobust-<tag>-<pid>-<n>` of this destination (and not
/// of another destination whose name happens to start the same way).
fn is_sibling_of(entry: &str, name: &str, tag: &str) -> bool {
    let prefix = format!(".{name}.hexrobust-{tag}-");
    entry.strip_prefix(&prefix).is_some_and(|rest| {
        let mut parts = rest.split('-');
        let ok = |p: Option<&str>| p.is_some_and(|s| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()));
        ok(parts.next()) && ok(parts.next()) && parts.next().is_none()
    })
}

/// The exclusive lock on one destination, released (and its file removed) on drop.
struct Lock {
    path: PathBuf,
    file: Option<File>,
}

impl Lock {
    fn take(parent: &Path, name: &str, out: &Path) -> Result<Lock> {
        let path = parent.join(format!(".{name}.hexrobust-lock"));
        loop {
            let mut file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .map_err(|source| WriteError::Unusable {
                    path: out.into(),
                    reason: format!("cannot create files in {}: {source}", parent.display()),
                    fix: "choose an --out in a directory you can write to".into(),
                })?;
            match file.try_lock() {
                Ok(()) => {}
                Err(fs::TryLockError::WouldBlock) => {
                    let mut text = String::new();
                    let _ = file.read_to_string(&mut text);
                    return Err(WriteError::Busy {
                        path: out.into(),
                        holder: text.trim().parse().ok(),
                    });
                }
                Err(fs::TryLockError::Error(source)) => return Err(WriteError::Io { path, source }),
            }
            // The previous holder removes the file as it lets go; a lock taken on a
            // file that is no longer at `path` is no lock: take it again.
            if same_file(&file, &path) {
                file.set_len(0).map_err(WriteError::io(&path))?;
                let _ = write!(file, "{}", std::process::id());
                return Ok(Lock {
                    path,
                    file: Some(file),
                });
            }
        }
    }
}

#[cfg(unix)]
fn same_file(file: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_file(_file: &File, path: &Path) -> bool {
    path.exists()
}

impl Drop for Lock {
    fn drop(&mut self) {
        // Removed while still held, so that a waiting run sees the file gone and retries.
        if cfg!(unix) {
            let _ = fs::remove_file(&self.path);
        }
        drop(self.file.take());
    }
}

/// Every file below `dir` (not following links), as paths relative to it, sorted.
fn files_below(dir: &Path) -> Result<Vec<PathBuf>> {
    fn walk(root: &Path, rel: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
        let here = root.join(rel);
        for entry in fs::read_dir(&here).map_err(WriteError::io(&here))? {
            let entry = entry.map_err(WriteError::io(&here))?;
            let rel = rel.join(entry.file_name());
            if entry.file_type().map_err(WriteError::io(&entry.path()))?.is_dir() {
                walk(root, &rel, out)?;
            } else {
                out.push(rel);
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(dir, Path::new(""), &mut out)?;
    out.sort();
    Ok(out)
}

/// The files a report directory's manifest lists (empty without a readable manifest).
fn manifest_files(dir: &Path) -> BTreeSet<PathBuf> {
    fs::read(dir.join(MANIFEST))
        .ok()
        .and_then(|b| serde_json::from_slice::<Manifest>(&b).ok())
        .map(|m| m.files.into_iter().collect())
        .unwrap_or_default()
}

/// What an existing destination directory holds: the report's files and the others.
struct Contents {
    owned: BTreeSet<PathBuf>,
    foreign: Vec<PathBuf>,
}

fn contents(dir: &Path) -> Result<Contents> {
    let listed = manifest_files(dir);
    let mut owned = BTreeSet::new();
    let mut foreign = Vec::new();
    for rel in files_below(dir)? {
        if rel == Path::new(MANIFEST) || listed.contains(&rel) {
            owned.insert(rel);
        } else {
            foreign.push(rel);
        }
    }
    Ok(Contents { owned, foreign })
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_vec_pretty(value).map_err(|e| WriteError::Io {
        path: path.into(),
        source: io::Error::other(e),
    })?;
    fs::write(path, text).map_err(WriteError::io(path))
}

/// Exchanges two directory entries atomically, where the platform can.
#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> io::Result<()> {
    use std::ffi::CString;
    use std::os::unix::ffi::OsStrExt;
    let ca = CString::new(a.as_os_str().as_bytes()).map_err(io::Error::other)?;
    let cb = CString::new(b.as_os_str().as_bytes()).map_err(io::Error::other)?;
    // SAFETY: both are valid NUL-terminated paths; renameat2 reads them only.
    let r = unsafe {
        libc::renameat2(
            libc::AT_FDCWD,
            ca.as_ptr(),
            libc::AT_FDCWD,
            cb.as_ptr(),
            libc::RENAME_EXCHANGE,
        )
    };
    if r == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

#[cfg(not(target_os = "linux"))]
fn exchange(_a: &Path, _b: &Path) -> io::Result<()> {
    Err(io::Error::from(io::ErrorKind::Unsupported))
}

/// Installs a staged directory into `out` file by file, following its journal; safe to
/// run again on what a killed install left.
fn install_by_file(staging: &Path, out: &Path) -> Result<()> {
    let journal_path = staging.join(JOURNAL);
    let journal: Journal = fs::read(&journal_path)
        .map_err(WriteError::io(&journal_path))
        .and_then(|b| {
            serde_json::from_slice(&b).map_err(|e| WriteError::Io {
                path: journal_path.clone(),
                source: io::Error::other(e),
            })
        })?;
    for rel in &journal.remove {
        match fs::remove_file(out.join(rel)) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => {
                return Err(WriteError::Io {
                    path: out.join(rel),
                    source: e,
                })
            }
        }
    }
    let mut moved = 0;
    for rel in files_below(staging)? {
        if rel == Path::new(JOURNAL) || rel == Path::new(MANIFEST) {
            continue;
        }
        let to = out.join(&rel);
        if let Some(dir) = to.parent() {
            fs::create_dir_all(dir).map_err(WriteError::io(dir))?;
        }
        fs::rename(staging.join(&rel), &to).map_err(WriteError::io(&to))?;
        moved += 1;
        if moved == 1 {
            crash_point("installing");
        }
    }
    // The manifest last: until it is in place the install is not done.
    let manifest = staging.join(MANIFEST);
    if manifest.exists() {
        fs::rename(&manifest, out.join(MANIFEST)).map_err(WriteError::io(&out.join(MANIFEST)))?;
    }
    fs::remove_dir_all(staging).map_err(WriteError::io(staging))
}

/// Removes or completes what dead runs left beside `P/NAME`; the caller holds the lock.
fn clean_up(parent: &Path, name: &str, out: &Path, notices: &mut Vec<String>) -> Result<()> {
    let entries = match fs::read_dir(parent) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(()),
        Err(e) => {
            return Err(WriteError::Io {
                path: parent.into(),
                source: e,
            })
        }
    };
    for entry in entries {
        let entry = entry.map_err(WriteError::io(parent))?;
        let entry_name = entry.file_name().to_string_lossy().into_owned();
        let path = entry.path();
        if is_sibling_of(&entry_name, name, "stage") {
            if path.join(JOURNAL).is_file() {
                install_by_file(&path, out)?;
                notices.push(format!(
                    "notice: {}: finished installing the report of a run that was stopped while installing it",
                    out.display()
                ));
            } else {
                remove_any(&path)?;
            }
        } else if is_sibling_of(&entry_name, name, "old") {
            if fs::symlink_metadata(out).is_err() {
                fs::rename(&path, out).map_err(WriteError::io(out))?;
                notices.push(format!(
                    "notice: {}: restored the previous report, which a stopped run had moved aside",
                    out.display()
                ));
            } else {
                remove_any(&path)?;
            }
        }
    }
    Ok(())
}

fn remove_any(path: &Path) -> Result<()> {
    let r = if fs::symlink_metadata(path).is_ok_and(|m| m.is_dir()) {
        fs::remove_dir_all(path)
    } else {
        fs::remove_file(path)
    };
    match r {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(WriteError::Io {
            path: path.into(),
            source: e,
        }),
    }
}

/// Whether `dir` is this process's working directory or one of its ancestors.
fn holds_current_dir(dir: &Path) -> bool {
    match (std::env::current_dir(), dir.canonicalize()) {
        (Ok(cwd), Ok(d)) => cwd.starts_with(d),
        _ => false,
    }
}

/// A destination taken for one writer: its parent created, the lock held, what dead
/// runs left beside it cleaned up (the notices say what was repaired).
struct Taken {
    parent: PathBuf,
    name: String,
    out: PathBuf,
    lock: Lock,
    notices: Vec<String>,
}

impl Taken {
    fn take(out: &Path) -> Result<Taken> {
        let (parent, name) = split(out)?;
        fs::create_dir_all(&parent).map_err(|source| WriteError::Unusable {
            path: out.into(),
            reason: format!("cannot create the directory {}: {source}", parent.display()),
            fix: "choose an --out whose parent can be created".into(),
        })?;
        let out = parent.join(&name);
        let lock = Lock::take(&parent, &name, &out)?;
        let mut notices = Vec::new();
        clean_up(&parent, &name, &out, &mut notices)?;
        Ok(Taken {
            parent,
            name,
            out,
            lock,
            notices,
        })
    }
}

/// A fresh staging entry beside the destination `out` in `parent`, made by `create` (a
/// directory or a file): the check that the parent can be written.
fn make_staging(
    parent: &Path,
    name: &str,
    out: &Path,
    create: impl FnOnce(&Path) -> io::Result<()>,
) -> Result<PathBuf> {
    let staging = sibling(parent, name, "stage");
    create(&staging).map_err(|source| WriteError::Unusable {
        path: out.to_path_buf(),
        reason: format!("cannot write in {}: {source}", parent.display()),
        fix: "choose an --out in a directory you can write to".into(),
    })?;
    Ok(staging)
}

/// A report directory being written: locked, checked, with an empty staging directory
/// to fill ([`ReportDir::path`]) and install ([`ReportDir::commit`]). Dropped without a
/// commit, it removes the staging directory and leaves the destination as it was.
pub struct ReportDir {
    out: PathBuf,
    staging: PathBuf,
    notices: Vec<String>,
    committed: bool,
    // Dropped last: the staging directory is gone before another run may start.
    _lock: Lock,
}

impl ReportDir {
    /// Takes the destination `out` for one report: everything that can be checked
    /// before the work starts is checked here.
    ///
    /// ```
    /// use hexrobust::report::writer::{ExistingFiles, ReportDir};
    /// let out = std::env::temp_dir().join(format!("hexrobust-doc-{}", std::process::id()));
    /// let dir = ReportDir::prepare(&out, ExistingFiles::Refuse).unwrap();
    /// std::fs::write(dir.path().join("summary.json"), "{}").unwrap();
    /// let files = dir.commit().unwrap();
    /// assert_eq!(files, vec![std::path::PathBuf::from("summary.json")]);
    /// assert!(out.join("summary.json").is_file());
    /// # std::fs::remove_dir_all(&out).unwrap();
    /// ```
    pub fn prepare(out: &Path, existing: ExistingFiles) -> Result<ReportDir> {
        let Taken {
            parent,
            name,
            out,
            lock,
            notices,
        } = Taken::take(out)?;
        match fs::metadata(&out) {
            Ok(m) if !m.is_dir() => {
                return Err(WriteError::Unusable {
                    path: out,
                    reason: "exists and is not a directory".into(),
                    fix: "choose another --out, or move the file away".into(),
                })
            }
            Ok(_) => {
                let c = contents(&out)?;
                if !c.foreign.is_empty() && existing == ExistingFiles::Refuse {
                    return Err(WriteError::Foreign {
                        dir: out,
                        files: c.foreign,
                    });
                }
                if !c.foreign.is_empty() {
                    // Writing beside foreign files: the directory itself must be writable.
                    let probe = sibling(&out, &name, "probe");
                    fs::write(&probe, b"").map_err(|source| WriteError::Unusable {
                        path: out.clone(),
                        reason: format!("cannot write in it: {source}"),
                        fix: "choose an --out you can write to".into(),
                    })?;
                    let _ = fs::remove_file(&probe);
                }
            }
            Err(_) => {}
        }
        let staging = make_staging(&parent, &name, &out, |p| fs::create_dir(p))?;
        Ok(ReportDir {
            out,
            staging,
            notices,
            committed: false,
            _lock: lock,
        })
    }

    /// The staging directory: write the report's files here.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// The destination the report will be installed in.
    pub fn out(&self) -> &Path {
        &self.out
    }

    /// What [`ReportDir::prepare`] found and repaired of dead runs, one line each.
    pub fn notices(&self) -> &[String] {
        &self.notices
    }

    /// Installs the staged report and returns its files, relative to the destination.
    pub fn commit(mut self) -> Result<Vec<PathBuf>> {
        let files = files_below(&self.staging)?;
        if files.is_empty() {
            return Err(WriteError::Io {
                path: self.out.clone(),
                source: io::Error::other("the report has no files"),
            });
        }
        write_json(
            &self.staging.join(MANIFEST),
            &Manifest {
                written_by: format!("hexrobust {}", env!("CARGO_PKG_VERSION")),
                files: files.clone(),
            },
        )?;
        crash_point("staged");
        let current = match fs::symlink_metadata(&self.out) {
            Ok(m) if m.is_dir() => Some(contents(&self.out)?),
            Ok(_) => {
                return Err(WriteError::Unusable {
                    path: self.out.clone(),
                    reason: "exists and is not a directory".into(),
                    fix: "choose another --out, or move the file away".into(),
                })
            }
            Err(_) => None,
        };
        match current {
            None => fs::rename(&self.staging, &self.out).map_err(WriteError::io(&self.out))?,
            // A directory some process works in (this one's, for `--out .`) keeps its
            // inode: exchanging it would leave that process in a deleted directory.
            Some(c) if c.foreign.is_empty() && !holds_current_dir(&self.out) => {
                self.replace_whole(&c.owned, true)?
            }
            Some(c) => {
                // Foreign files (refused at `prepare` unless kept; any that appeared
                // since are kept too, never deleted), or the working directory:
                // installed file by file.
                if let Some(f) = c.foreign.iter().find(|f| files.contains(f)) {
                    return Err(WriteError::WouldOverwrite {
                        path: self.out.join(f),
                    });
                }
                let new: BTreeSet<&PathBuf> = files.iter().collect();
                let remove = c
                    .owned
                    .iter()
                    .filter(|f| !new.contains(f) && f.as_path() != Path::new(MANIFEST))
                    .cloned()
                    .collect();
                write_json(
                    &self.staging.join(JOURNAL),
                    &Journal {
                        out: self.out.clone(),
                        remove,
                    },
                )?;
                crash_point("journaled");
                install_by_file(&self.staging, &self.out)?;
            }
        }
        self.committed = true;
        Ok(files)
    }

    /// Replaces a destination that holds only a previous report.
    fn replace_whole(&self, old_files: &BTreeSet<PathBuf>, try_exchange: bool) -> Result<()> {
        if try_exchange && exchange(&self.staging, &self.out).is_ok() {
            crash_point("exchanged");
            // The previous report is now at the staging path. Anything that is not one
            // of its files arrived during the exchange: move it back.
            for rel in files_below(&self.staging)? {
                if !old_files.contains(&rel) {
                    let to = self.out.join(&rel);
                    if !to.exists() {
                        if let Some(d) = to.parent() {
                            let _ = fs::create_dir_all(d);
                        }
                        let _ = fs::rename(self.staging.join(&rel), &to);
                    }
                }
            }
            return remove_any(&self.staging);
        }
        let (parent, name) = split(&self.out)?;
        let old = sibling(&parent, &name, "old");
        fs::rename(&self.out, &old).map_err(WriteError::io(&self.out))?;
        crash_point("moved-aside");
        if let Err(source) = fs::rename(&self.staging, &self.out) {
            let _ = fs::rename(&old, &self.out);
            return Err(WriteError::Io {
                path: self.out.clone(),
                source,
            });
        }
        remove_any(&old)
    }
}

impl Drop for ReportDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.staging);
        }
    }
}

/// One output file being written (a trace): locked, checked, staged beside its
/// destination and renamed over it on [`OutputFile::commit`]. An existing file is
/// replaced only if it begins with `signature` (a previous output of the same kind).
pub struct OutputFile {
    out: PathBuf,
    staging: PathBuf,
    committed: bool,
    _lock: Lock,
}

impl OutputFile {
    pub fn prepare(out: &Path, signature: &[u8]) -> Result<OutputFile> {
        if out.file_name().is_none() || out.as_os_str().to_string_lossy().ends_with('/') {
            return Err(WriteError::Unusable {
                path: out.into(),
                reason: "names a directory, not a file".into(),
                fix: "give a file name such as trace.csv".into(),
            });
        }
        let Taken {
            parent,
            name,
            out,
            lock,
            ..
        } = Taken::take(out)?;
        if let Ok(m) = fs::metadata(&out) {
            if m.is_dir() {
                return Err(WriteError::Unusable {
                    path: out,
                    reason: "is a directory".into(),
                    fix: "give a file name such as trace.csv".into(),
                });
            }
            let mut head = vec![0; signature.len()];
            let ours = File::open(&out)
                .and_then(|mut f| f.read_exact(&mut head))
                .is_ok_and(|()| head == signature);
            if !ours {
                return Err(WriteError::WouldOverwrite { path: out });
            }
        }
        let staging = make_staging(&parent, &name, &out, |p| File::create(p).map(drop))?;
        Ok(OutputFile {
            out,
            staging,
            committed: false,
            _lock: lock,
        })
    }

    /// The staged file: write the output here.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    pub fn out(&self) -> &Path {
        &self.out
    }

    pub fn commit(mut self) -> Result<()> {
        crash_point("staged");
        fs::rename(&self.staging, &self.out).map_err(WriteError::io(&self.out))?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for OutputFile {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_file(&self.staging);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("hexrobust-writer-{tag}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    fn report(out: &Path, existing: ExistingFiles, files: &[(&str, &str)]) -> Result<Vec<PathBuf>> {
        let dir = ReportDir::prepare(out, existing)?;
        for (rel, text) in files {
            let p = dir.path().join(rel);
            fs::create_dir_all(p.parent().unwrap()).unwrap();
            fs::write(p, text).unwrap();
        }
        dir.commit()
    }

    fn siblings(parent: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(parent)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains(".hexrobust-"))
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_new_report_is_installed_with_its_manifest_and_nothing_left_beside_it() {
        let base = scratch("new");
        let out = base.join("r");
        let files = report(
            &out,
            ExistingFiles::Refuse,
            &[("a.txt", "1"), ("figures/f.svg", "2")],
        )
        .unwrap();
        assert_eq!(
            files,
            vec![PathBuf::from("a.txt"), PathBuf::from("figures/f.svg")]
        );
        assert_eq!(fs::read_to_string(out.join("a.txt")).unwrap(), "1");
        assert_eq!(manifest_files(&out), files.iter().cloned().collect());
        assert!(siblings(&base).is_empty(), "{:?}", siblings(&base));
        fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn replacing_a_report_drops_files_the_new_one_lacks() {
        let base = scratch("replace");
        let out = base.join("r");
        report(&out, ExistingFiles::Refuse, &[("a.txt", "1"), ("old.txt", "x")]).unwrap();
        report(&out, ExistingFiles::Refuse, &[("a.txt", "2")]).unwrap();
        assert_eq!(fs::read_to_string(out.join("a.txt")).unwrap(), "2");
        assert!(!out.join("old.txt").exists());
        assert!(siblings(&base).is_empty());
        fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn foreign_files_are_refused_by_default_and_kept_when_asked() {
        let base = scratch("foreign");
        let out = base.join("r");
        fs::create_dir_all(out.join("sub")).unwrap();
        fs::write(out.join("notes.txt"), "mine").unwrap();
        fs::write(out.join("sub/study.toml"), "mine too").unwrap();
        let e = report(&out, ExistingFiles::Refuse, &[("a.txt", "1")]).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, WriteError::Foreign { .. }), "{msg}");
        assert!(
            msg.contains("notes.txt") && msg.contains("--keep-other-files"),
            "{msg}"
        );
        assert_eq!(fs::read_to_string(out.join("notes.txt")).unwrap(), "mine");
        // kept, twice over (the second run replaces the first report's files only)
        report(&out, ExistingFiles::Keep, &[("a.txt", "1"), ("b.txt", "1")]).unwrap();
        report(&out, ExistingFiles::Keep, &[("a.txt", "2")]).unwrap();
        assert_eq!(fs::read_to_string(out.join("notes.txt")).unwrap(), "mine");
        assert_eq!(
            fs::read_to_string(out.join("sub/study.toml")).unwrap(),
            "mine too"
        );
        assert_eq!(fs::read_to_string(out.join("a.txt")).unwrap(), "2");
        assert!(
            !out.join("b.txt").exists(),
            "the first report's b.txt is the report's, removed"
        );
        // a foreign file where the report writes one is never overwritten
        fs::write(out.join("c.txt"), "mine").unwrap();
        let e = report(&out, ExistingFiles::Keep, &[("c.txt", "report")]).unwrap_err();
        assert!(matches!(e, WriteError::WouldOverwrite { .. }), "{e}");
        assert_eq!(fs::read_to_string(out.join("c.txt")).unwrap(), "mine");
        assert!(siblings(&base).is_empty());
        fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn a_second_writer_is_refused_while_the_first_holds_the_lock() {
        let base = scratch("lock");
        let out = base.join("r");
        let first = ReportDir::prepare(&out, ExistingFiles::Refuse).unwrap();
        let e = ReportDir::prepare(&out, ExistingFiles::Refuse)
            .err()
            .expect("refused");
        let msg = e.to_string();
        assert!(
            matches!(e, WriteError::Busy { holder: Some(p), .. } if p == std::process::id()),
            "{msg}"
        );
        // the same destination spelled differently is the same lock
        let e = ReportDir::prepare(&base.join(".").join("r"), ExistingFiles::Refuse).err();
        assert!(matches!(e, Some(WriteError::Busy { .. })));
        fs::write(first.path().join("a"), "1").unwrap();
        first.commit().unwrap();
        // released: the next one goes ahead
        report(&out, ExistingFiles::Refuse, &[("a", "2")]).unwrap();
        assert!(siblings(&base).is_empty(), "{:?}", siblings(&base));
        fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn a_dropped_report_leaves_the_old_one_and_no_staging() {
        let base = scratch("drop");
        let out = base.join("r");
        report(&out, ExistingFiles::Refuse, &[("a", "1")]).unwrap();
        {
            let d = ReportDir::prepare(&out, ExistingFiles::Refuse).unwrap();
            fs::write(d.path().join("a"), "2").unwrap();
        }
        assert_eq!(fs::read_to_string(out.join("a")).unwrap(), "1");
        assert!(siblings(&base).is_empty());
        fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn leftovers_of_dead_runs_are_cleaned_or_completed_by_the_next_run() {
        let base = scratch("leftovers");
        let out = base.join("r");
        report(&out, ExistingFiles::Refuse, &[("a", "1")]).unwrap();
        // a staging directory of a run that died while simulating
        let dead = base.join(".r.hexrobust-stage-999999-0");
        fs::create_dir_all(dead.join("figures")).unwrap();
        fs::write(dead.join("figures/x.png"), "half").unwrap();
        // a directory of another destination whose name starts the same way
        let other = base.join(".r.hexrobust-stage-9.hexrobust-stage-1-0");
        fs::create_dir_all(&other).unwrap();
        let d = ReportDir::prepare(&out, ExistingFiles::Refuse).unwrap();
        assert!(!dead.exists());
        assert!(other.exists(), "not this destination's");
        drop(d);
        // a previous report moved aside by a run that died before moving the new one in
        fs::rename(&out, base.join(".r.hexrobust-old-999999-3")).unwrap();
        let d = ReportDir::prepare(&out, ExistingFiles::Refuse).unwrap();
        assert_eq!(d.notices().len(), 1, "{:?}", d.notices());
        assert_eq!(fs::read_to_string(out.join("a")).unwrap(), "1", "restored whole");
        drop(d);
        fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn the_fallback_swap_replaces_the_report() {
        let base = scratch("fallback");
        let out = base.join("r");
        report(&out, ExistingFiles::Refuse, &[("a", "1")]).unwrap();
        let mut d = ReportDir::prepare(&out, ExistingFiles::Refuse).unwrap();
        fs::write(d.path().join("a"), "2").unwrap();
        let old = contents(&out).unwrap().owned;
        // the path taken where two directories cannot be exchanged
        d.replace_whole(&old, false).unwrap();
        d.committed = true;
        drop(d);
        assert_eq!(fs::read_to_string(out.join("a")).unwrap(), "2");
        assert!(siblings(&base).is_empty(), "{:?}", siblings(&base));
        fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn an_install_stopped_half_way_is_finished_by_the_next_run() {
        let base = scratch("journal");
        let out = base.join("r");
        fs::create_dir_all(&out).unwrap();
        fs::write(out.join("notes.txt"), "mine").unwrap();
        report(&out, ExistingFiles::Keep, &[("a", "1"), ("gone", "1")]).unwrap();
        // stage a new report and record its plan, then stop after one file moved
        let staged = base.join(".r.hexrobust-stage-999999-1");
        fs::create_dir_all(&staged).unwrap();
        fs::write(staged.join("a"), "2").unwrap();
        fs::write(staged.join("b"), "2").unwrap();
        write_json(
            &staged.join(MANIFEST),
            &Manifest {
                written_by: "test".into(),
                files: vec!["a".into(), "b".into()],
            },
        )
        .unwrap();
        write_json(
            &staged.join(JOURNAL),
            &Journal {
                out: out.clone(),
                remove: vec!["gone".into()],
            },
        )
        .unwrap();
        fs::rename(staged.join("a"), out.join("a")).unwrap();
        let d = ReportDir::prepare(&out, ExistingFiles::Keep).unwrap();
        assert_eq!(d.notices().len(), 1);
        drop(d);
        assert_eq!(fs::read_to_string(out.join("a")).unwrap(), "2");
        assert_eq!(fs::read_to_string(out.join("b")).unwrap(), "2");
        assert!(!out.join("gone").exists());
        assert_eq!(fs::read_to_string(out.join("notes.txt")).unwrap(), "mine");
        assert_eq!(manifest_files(&out).len(), 2);
        assert!(!staged.exists());
        fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn destinations_that_cannot_work_are_refused_before_anything_is_written() {
        let base = scratch("unusable");
        fs::write(base.join("file"), "x").unwrap();
        let e = ReportDir::prepare(&base.join("file"), ExistingFiles::Refuse)
            .err()
            .unwrap();
        assert!(e.to_string().contains("not a directory"), "{e}");
        let long = base.join("n".repeat(MAX_NAME_BYTES + 1));
        let e = ReportDir::prepare(&long, ExistingFiles::Refuse).err().unwrap();
        assert!(e.to_string().contains("bytes long"), "{e}");
        let e = ReportDir::prepare(Path::new("/"), ExistingFiles::Refuse)
            .err()
            .unwrap();
        assert!(e.to_string().contains("root"), "{e}");
        let e = ReportDir::prepare(&base.join("file/below"), ExistingFiles::Refuse)
            .err()
            .unwrap();
        assert!(e.to_string().contains("cannot create"), "{e}");
        assert_eq!(fs::read_to_string(base.join("file")).unwrap(), "x");
        fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn an_output_file_replaces_only_its_own_kind() {
        let base = scratch("file");
        let out = base.join("t.csv");
        let f = OutputFile::prepare(&out, b"t_s,").unwrap();
        fs::write(f.path(), "t_s,x\n1,2\n").unwrap();
        f.commit().unwrap();
        let f = OutputFile::prepare(&out, b"t_s,").unwrap();
        fs::write(f.path(), "t_s,x\n3,4\n").unwrap();
        f.commit().unwrap();
        assert_eq!(fs::read_to_string(&out).unwrap(), "t_s,x\n3,4\n");
        fs::write(base.join("mine.csv"), "a,b\n").unwrap();
        let e = OutputFile::prepare(&base.join("mine.csv"), b"t_s,")
            .err()
            .unwrap();
        assert!(matches!(e, WriteError::WouldOverwrite { .. }), "{e}");
        let e = OutputFile::prepare(&base, b"t_s,").err().unwrap();
        assert!(e.to_string().contains("directory"), "{e}");
        {
            let _f = OutputFile::prepare(&out, b"t_s,").unwrap();
        }
        assert_eq!(siblings(&base), Vec::<String>::new());
        fs::remove_dir_all(&base).unwrap();
    }
}
