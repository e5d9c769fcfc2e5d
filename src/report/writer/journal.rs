//! What a destination holds (the manifest, its reading and the files below a
//! directory), the install file by file and its journal (the rules for trusting one),
//! and the clean-up of what dead runs left when a destination is taken.

use super::error::{Result, WriteError};
use super::fsx::{
    capitalise, create_new, is_plain_relative, read_regular, remove_own, walk_real_dirs, Kind, ParentDir,
};
use super::lock::{is_sibling_of, split, Lock};
use super::signals::live;
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// The manifest's file name inside a report directory.
pub const MANIFEST: &str = ".hexrobust-report.json";
/// The install plan inside a staged directory that is being installed file by file.
pub(super) const JOURNAL: &str = ".hexrobust-installing.json";

#[derive(Serialize, Deserialize)]
pub(super) struct Manifest {
    pub(super) written_by: String,
    pub(super) files: Vec<PathBuf>,
}

#[derive(Serialize, Deserialize)]
pub(super) struct Journal {
    /// The token of the run that wrote it, also in that run's lock file.
    #[serde(default)]
    pub(super) token: String,
    /// Destination the staged report is being installed into.
    pub(super) out: PathBuf,
    /// The new report's files, moved from the staged directory into the destination.
    #[serde(default)]
    pub(super) install: Vec<PathBuf>,
    /// Files of the previous report that the new one does not have: removed.
    pub(super) remove: Vec<PathBuf>,
}

/// Aborts the process at a named point of an install when the environment asks for it,
/// as `kill -9` would: the tests use it to show that every point leaves a whole report.
pub(super) fn crash_point(point: &str) {
    if std::env::var_os("HEXROBUST_TEST_ABORT_AT").is_some_and(|v| v == point) {
        std::process::abort();
    }
}

// ---------------------------------------------------------------------------------
// What a destination holds.

/// Every entry below `dir` that is not a directory (files, links, special files; links
/// are never followed), as paths relative to it, sorted; with `empty_dirs`, empty
/// directories too. `dir` itself must be a real directory.
pub(super) fn files_below(dir: &Path, empty_dirs: bool) -> Result<Vec<PathBuf>> {
    fn walk(root: &Path, rel: &Path, empty_dirs: bool, out: &mut Vec<PathBuf>) -> Result<()> {
        let here = root.join(rel);
        let mut any = false;
        for entry in fs::read_dir(&here).map_err(WriteError::io(&here))? {
            any = true;
            let entry = entry.map_err(WriteError::io(&here))?;
            let rel = rel.join(entry.file_name());
            if entry.file_type().map_err(WriteError::io(&entry.path()))?.is_dir() {
                walk(root, &rel, empty_dirs, out)?;
            } else {
                out.push(rel);
            }
        }
        if !any && empty_dirs && !rel.as_os_str().is_empty() {
            out.push(rel.to_path_buf());
        }
        Ok(())
    }
    match Kind::of(dir).map_err(WriteError::io(dir))? {
        Kind::Dir => {}
        other => {
            return Err(WriteError::Unusable {
                path: dir.into(),
                reason: format!("is {}, not a directory", other.describe()),
                fix: "move it away or choose another --out".into(),
            })
        }
    }
    let mut out = Vec::new();
    walk(dir, Path::new(""), empty_dirs, &mut out)?;
    out.sort();
    Ok(out)
}

/// The files a report directory's manifest lists (empty without a readable manifest;
/// only plain relative paths count).
pub(super) fn manifest_files(dir: &Path) -> BTreeSet<PathBuf> {
    read_manifest(dir)
        .map(|m| m.files.into_iter().filter(|f| is_plain_relative(f)).collect())
        .unwrap_or_default()
}

pub(super) fn read_manifest(dir: &Path) -> Option<Manifest> {
    read_regular(&dir.join(MANIFEST)).and_then(|b| serde_json::from_slice::<Manifest>(&b).ok())
}

/// What an existing destination directory holds: the report's files and the others.
pub(super) struct Contents {
    pub(super) owned: BTreeSet<PathBuf>,
    pub(super) foreign: Vec<PathBuf>,
}

pub(super) fn contents(dir: &Path) -> Result<Contents> {
    let listed = manifest_files(dir);
    let mut owned = BTreeSet::new();
    let mut foreign = Vec::new();
    for rel in files_below(dir, true)? {
        if rel == Path::new(MANIFEST) || listed.contains(&rel) {
            owned.insert(rel);
        } else {
            foreign.push(rel);
        }
    }
    Ok(Contents { owned, foreign })
}

/// Writes `value` as JSON to a new file at `path` (never through a link, never over
/// anything already there).
pub(super) fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_vec_pretty(value).map_err(|e| WriteError::Io {
        path: path.into(),
        source: io::Error::other(e),
    })?;
    create_new(path)
        .and_then(|mut f| f.write_all(&text))
        .map_err(WriteError::io(path))
}

// ---------------------------------------------------------------------------------
// The install file by file, and its journal.

/// Why a journal found beside the destination is not acted on, if it is not.
fn check_journal(
    journal: &Journal,
    trusted: &[String],
    staging: &Path,
    out: &Path,
) -> std::result::Result<(), String> {
    if journal.token.is_empty() || !trusted.contains(&journal.token) {
        return Err("its token is not in the lock file of the run that wrote it".into());
    }
    if !same_destination(&journal.out, out) {
        return Err(format!("it names another destination, {}", journal.out.display()));
    }
    if let Some(p) = journal
        .install
        .iter()
        .chain(&journal.remove)
        .find(|p| !is_plain_relative(p))
    {
        return Err(format!(
            "it names {}, which is not a plain relative path inside the destination",
            p.display()
        ));
    }
    let old = manifest_files(out);
    // Until the manifest is moved in, the destination's manifest is the old report's.
    let manifest_moved = Kind::of(&staging.join(MANIFEST)).is_ok_and(|k| k == Kind::Missing);
    for rel in &journal.install {
        let to = out.join(rel);
        match walk_real_dirs(out, rel, false) {
            Err(_) => return Err(format!("it would write {} through a link", to.display())),
            Ok(Kind::Missing) => {}
            Ok(Kind::File(_)) if old.contains(rel) || manifest_moved => {}
            Ok(Kind::File(_)) if Kind::of(&staging.join(rel)).is_ok_and(|k| k == Kind::Missing) => {}
            Ok(k) => {
                return Err(format!(
                    "it would replace {}, which is {}",
                    to.display(),
                    k.describe()
                ))
            }
        }
    }
    if !manifest_moved {
        for rel in &journal.remove {
            if !old.contains(rel) {
                return Err(format!(
                    "it would remove {}, which the destination's manifest does not list",
                    out.join(rel).display()
                ));
            }
            if walk_real_dirs(out, rel, false).is_err() {
                return Err(format!(
                    "it would remove {} through a link",
                    out.join(rel).display()
                ));
            }
        }
    }
    Ok(())
}

/// Whether two spellings of a destination name the same one (the journal records the
/// spelling of the run that wrote it; the next run may spell it differently).
fn same_destination(a: &Path, b: &Path) -> bool {
    let parent = |p: &Path| match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.canonicalize().ok(),
        _ => Path::new(".").canonicalize().ok(),
    };
    a == b || (a.file_name() == b.file_name() && parent(a).is_some() && parent(a) == parent(b))
}

/// Installs a staged directory into `out` file by file, as its journal says: the new
/// files first, then the old report's other files removed, the manifest last. Safe to
/// run again on what a stopped install left; never writes or removes through a link.
pub(super) fn install_by_file(staging: &Path, out: &Path, journal: &Journal) -> Result<()> {
    match Kind::of(out).map_err(WriteError::io(out))? {
        Kind::Dir => {}
        Kind::Missing => fs::create_dir(out).map_err(WriteError::io(out))?,
        other => {
            return Err(WriteError::InTheWay {
                path: out.into(),
                what: capitalise(other.describe()),
            })
        }
    }
    let mut moved = 0;
    for rel in &journal.install {
        let from = staging.join(rel);
        if !matches!(Kind::of(&from).map_err(WriteError::io(&from))?, Kind::File(_)) {
            continue; // moved in before the stop
        }
        let to = out.join(rel);
        match walk_real_dirs(out, rel, true)? {
            Kind::Missing | Kind::File(_) => {}
            other => {
                return Err(WriteError::InTheWay {
                    path: to,
                    what: capitalise(other.describe()),
                })
            }
        }
        fs::rename(&from, &to).map_err(WriteError::io(&to))?;
        moved += 1;
        if moved == 1 {
            crash_point("installing");
        }
    }
    let manifest = staging.join(MANIFEST);
    if matches!(Kind::of(&manifest), Ok(Kind::File(_))) {
        for rel in &journal.remove {
            let path = out.join(rel);
            if !matches!(walk_real_dirs(out, rel, false), Ok(Kind::File(_))) {
                continue;
            }
            match fs::remove_file(&path) {
                Ok(()) => {}
                Err(e) if e.kind() == io::ErrorKind::NotFound => {}
                Err(e) => return Err(WriteError::Io { path, source: e }),
            }
            // Directories the removals emptied go too (a non-empty one stays).
            let mut dir = rel.parent();
            while let Some(d) = dir.filter(|d| !d.as_os_str().is_empty()) {
                if fs::remove_dir(out.join(d)).is_err() {
                    break;
                }
                dir = d.parent();
            }
        }
        crash_point("removed-old");
        // The manifest last: until it is in place the install is not done.
        let to = out.join(MANIFEST);
        match Kind::of(&to).map_err(WriteError::io(&to))? {
            Kind::Dir | Kind::Special => {
                return Err(WriteError::InTheWay {
                    path: to,
                    what: "Something other than a manifest".into(),
                })
            }
            _ => fs::rename(&manifest, &to).map_err(WriteError::io(&to))?,
        }
    }
    remove_own(staging)
}

/// Removes or completes what dead runs left beside `P/NAME`; the caller holds the lock.
/// `trusted`: the tokens the lock file held (a journal with one of them may be acted on).
fn clean_up(
    parent: &Path,
    name: &str,
    out: &Path,
    trusted: &[String],
    notices: &mut Vec<String>,
) -> Result<()> {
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
    let left_alone = |notices: &mut Vec<String>, path: &Path, why: &str| {
        notices.push(format!(
            "notice: left alone: {}: {why}; hexrobust does not act on it (remove it if it is not yours)",
            path.display()
        ))
    };
    for entry in entries {
        let entry = entry.map_err(WriteError::io(parent))?;
        let entry_name = entry.file_name().to_string_lossy().into_owned();
        let path = entry.path();
        let is_stage = is_sibling_of(&entry_name, name, "stage");
        let is_old = is_sibling_of(&entry_name, name, "old");
        if !is_stage && !is_old {
            continue;
        }
        let kind = Kind::of(&path).map_err(WriteError::io(&path))?;
        match kind {
            Kind::Missing => continue,
            Kind::Dir => {}
            // A dead run's staged trace.
            Kind::File(1) if is_stage => {
                remove_own(&path)?;
                continue;
            }
            other => {
                left_alone(
                    notices,
                    &path,
                    &format!("is {}, not a directory hexrobust made", other.describe()),
                );
                continue;
            }
        }
        if is_old {
            if Kind::of(out).is_ok_and(|k| k == Kind::Missing) {
                fs::rename(&path, out).map_err(WriteError::io(out))?;
                notices.push(format!(
                    "notice: {}: restored the previous report, which a stopped run had moved aside",
                    out.display()
                ));
            } else {
                remove_own(&path)?;
            }
            continue;
        }
        let journal_path = path.join(JOURNAL);
        match Kind::of(&journal_path).map_err(WriteError::io(&journal_path))? {
            Kind::Missing => remove_own(&path)?,
            Kind::File(1) => {
                let journal =
                    read_regular(&journal_path).and_then(|b| serde_json::from_slice::<Journal>(&b).ok());
                let Some(journal) = journal else {
                    left_alone(
                        notices,
                        &journal_path,
                        "is not an install journal hexrobust can read",
                    );
                    continue;
                };
                if let Err(why) = check_journal(&journal, trusted, &path, out) {
                    left_alone(
                        notices,
                        &journal_path,
                        &format!("an install journal that is not acted on: {why}"),
                    );
                    continue;
                }
                install_by_file(&path, out, &journal)?;
                notices.push(format!(
                    "notice: {}: finished installing the report of a run that was stopped while installing it",
                    out.display()
                ));
            }
            other => left_alone(
                notices,
                &journal_path,
                &format!("is {}, not an install journal", other.describe()),
            ),
        }
    }
    Ok(())
}

/// A destination taken for one writer: its parent created, the lock held, what dead
/// runs left beside it cleaned up (the notices say what was repaired or left alone).
pub(super) struct Taken {
    pub(super) parent: PathBuf,
    pub(super) dir: ParentDir,
    pub(super) name: String,
    pub(super) out: PathBuf,
    pub(super) lock: Lock,
    pub(super) notices: Vec<String>,
}

impl Taken {
    pub(super) fn take(out: &Path) -> Result<Taken> {
        let (parent, name) = split(out)?;
        fs::create_dir_all(&parent).map_err(|source| WriteError::Unusable {
            path: out.into(),
            reason: format!("cannot create the directory {}: {source}", parent.display()),
            fix: "choose an --out whose parent can be created".into(),
        })?;
        let out = parent.join(&name);
        let dir = ParentDir::open(&parent)?;
        let mut lock = Lock::take(&parent, &name, &out)?;
        let mut notices = Vec::new();
        // A signal waits for the clean-up, which may be finishing a dead run's install.
        let list = live();
        if let Err(e) = clean_up(&parent, &name, &out, &lock.found, &mut notices) {
            // The dead runs' tokens stay in the lock file for the next try.
            lock.keep_file = true;
            drop(list);
            return Err(e);
        }
        lock.write_tokens(false)?;
        drop(list);
        Ok(Taken {
            parent,
            dir,
            name,
            out,
            lock,
            notices,
        })
    }
}
