//! The one writer for everything hexrobust leaves on disk: a report directory or a
//! single output file is staged beside its destination and installed whole.
//!
//! For a destination `P/NAME`:
//!
//! ```text
//! P/.NAME.hexrobust-lock              held (flock) by the one run writing P/NAME; holds
//!                                     `hexrobust-lock <pid> <token>…`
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
//!   unwritable parent, a name that is too long, a file in the way, a mount point, or a
//!   directory of someone else's files is an error before any simulation starts. With
//!   [`ExistingFiles::Keep`] every path the report may write ([`Plan`]) is checked
//!   then too: a foreign file, directory, link or special file at one is refused.
//! - **Nothing foreign is lost.** A report directory lists its files in its manifest.
//!   A destination that holds anything else (a user's notes, the study file, the shards
//!   being merged) is refused unless the caller asks to keep such files
//!   ([`ExistingFiles::Keep`]); then they stay, and only the report's own files are
//!   replaced. A foreign file where the report would write one is always refused.
//! - **No link is followed.** Every file the writer creates is created new
//!   (`O_CREAT|O_EXCL|O_NOFOLLOW`); an entry it finds at a path it uses (the lock, a
//!   staging or moved-aside sibling, a directory of the report) is used only if it is
//!   what hexrobust makes there (a regular file with one link, a real directory), and
//!   otherwise refused or left alone with a notice, never written, followed or deleted
//!   through.
//! - **Whole or not at all.** The new report is complete in its staging directory
//!   before the old one is touched. On Linux the two directories are exchanged in one
//!   `renameat2(RENAME_EXCHANGE)`, so the destination holds the whole old report or the
//!   whole new one at every instant; elsewhere the old report is moved aside and the
//!   next run moves it back if the process died between the two renames. Writing
//!   beside foreign files installs file by file after recording the plan (a journal)
//!   in the staged directory: the new files first, then the old report's other files
//!   removed, the manifest last; a run stopped during that install is completed by the
//!   next run.
//! - **A journal is trusted only if it is this writer's.** It must carry the token of
//!   the run that wrote it, found in the lock file that run left, and each path in it
//!   must be relative, normalised, inside the destination, reached through no link and
//!   (for a removal) listed in the destination's manifest. Any other journal is
//!   reported and left in place.
//! - **One writer at a time.** A second run into the same destination is refused while
//!   the first holds the lock, naming the first's process id.
//! - **Leftovers are cleaned.** Whoever takes the lock next removes the staging
//!   directories of runs that died, finishing or undoing their install as above; a run
//!   stopped by SIGINT or SIGTERM removes its own first ([`cleanup_on_signals`]).
//!
//! Its files, each using only those before it: `error` ← `fsx` ← `signals` ← `lock` ← `journal` ← `mod`.

mod error;
mod fsx;
mod journal;
mod lock;
mod signals;
#[cfg(test)]
mod tests;

pub use error::WriteError;
pub use journal::MANIFEST;
pub use lock::MAX_NAME_BYTES;
pub use signals::{cleanup_on_signals, remove_on_signal};

use error::Result;
use fsx::{
    capitalise, create_new, file_name, holds_current_dir, no_follow, refuse_mount_point, remove_own,
    walk_real_dirs, Kind, ParentDir,
};
#[cfg(test)]
use journal::manifest_files;
use journal::{
    contents, crash_point, files_below, install_by_file, read_manifest, write_json, Journal, Manifest, Taken,
    JOURNAL,
};
use lock::{make_staging, sibling, Lock};
#[cfg(test)]
use signals::remove_live;
use signals::{forget, live, Live};
use std::collections::BTreeSet;
use std::fs::{self, OpenOptions};
use std::io::{self, Read};
use std::path::{Component, Path, PathBuf};

/// What to do with files in the destination that hexrobust did not write.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ExistingFiles {
    /// Refuse the destination (the default: nothing of the user's is at risk).
    #[default]
    Refuse,
    /// Keep them and write the report's files beside them.
    Keep,
}

/// The top-level names a report may write in its destination: files, directories, and
/// directories named by a prefix (a sweep's `point-000`, …). Checked at
/// [`ReportDir::prepare`], so that a collision with a foreign entry is refused before
/// the work, not found after it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Plan {
    pub files: Vec<String>,
    pub dirs: Vec<String>,
    pub dir_prefixes: Vec<String>,
}

impl Plan {
    /// Every name any of hexrobust's reports writes at the top of its directory.
    pub fn any_report() -> Plan {
        let s = |v: &[&str]| v.iter().map(|s| s.to_string()).collect();
        Plan {
            files: s(&[
                "report.html",
                "summary.json",
                "instances.csv",
                "shard.json",
                "design.csv",
                "points.csv",
                "sweep.json",
                "sweep.csv",
            ]),
            dirs: s(&["figures"]),
            dir_prefixes: s(&["point-"]),
        }
    }

    /// Whether the report may write a file at the top-level name `name`.
    pub fn writes_file(&self, name: &str) -> bool {
        self.files.iter().any(|f| f == name)
    }

    /// Whether the report may write below the top-level directory `name`.
    pub fn writes_dir(&self, name: &str) -> bool {
        self.dirs.iter().any(|d| d == name) || self.dir_prefixes.iter().any(|p| name.starts_with(p.as_str()))
    }

    /// Whether a path the report may write begins with `name`.
    pub fn covers(&self, name: &str) -> bool {
        self.writes_file(name) || self.writes_dir(name)
    }

    /// This plan with the top-level names of `files` (relative paths) added.
    fn with(&self, files: &[PathBuf]) -> Plan {
        let mut plan = self.clone();
        for f in files {
            let mut parts = f.components();
            let (Some(Component::Normal(top)), rest) = (parts.next(), parts) else {
                continue;
            };
            let top = top.to_string_lossy().into_owned();
            if plan.covers(&top) {
                continue;
            }
            if rest.as_path().as_os_str().is_empty() {
                plan.files.push(top);
            } else {
                plan.dirs.push(top);
            }
        }
        plan
    }
}

/// Refuses anything at a path the report may write (by `plan`) that is not one of the
/// previous report's regular files, `owned`: a foreign file, directory, link or special
/// file there, or at a directory the report would descend into.
fn check_plan(out: &Path, plan: &Plan, owned: &BTreeSet<PathBuf>) -> Result<()> {
    fn inside(root: &Path, rel: &Path, owned: &BTreeSet<PathBuf>) -> Result<()> {
        let here = root.join(rel);
        for entry in fs::read_dir(&here).map_err(WriteError::io(&here))? {
            let entry = entry.map_err(WriteError::io(&here))?;
            let rel = rel.join(entry.file_name());
            let path = root.join(&rel);
            match Kind::of(&path).map_err(WriteError::io(&path))? {
                Kind::Dir => inside(root, &rel, owned)?,
                Kind::File(_) if owned.contains(&rel) => {}
                Kind::Missing => {}
                other => {
                    return Err(WriteError::InTheWay {
                        path,
                        what: capitalise(other.describe()),
                    })
                }
            }
        }
        Ok(())
    }
    for entry in fs::read_dir(out).map_err(WriteError::io(out))? {
        let entry = entry.map_err(WriteError::io(out))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let path = out.join(&name);
        let kind = Kind::of(&path).map_err(WriteError::io(&path))?;
        let in_the_way = |kind: Kind| WriteError::InTheWay {
            path: path.clone(),
            what: capitalise(kind.describe()),
        };
        if name == MANIFEST {
            if !matches!(kind, Kind::File(_) | Kind::Missing) {
                return Err(in_the_way(kind));
            }
        } else if plan.writes_file(&name) {
            match kind {
                Kind::File(_) if owned.contains(Path::new(&name)) => {}
                Kind::Missing => {}
                Kind::File(_) => return Err(WriteError::WouldOverwrite { path }),
                other => return Err(in_the_way(other)),
            }
        } else if plan.writes_dir(&name) {
            match kind {
                Kind::Dir => inside(out, Path::new(&name), owned)?,
                Kind::Missing => {}
                other => return Err(in_the_way(other)),
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------
// The two writers.

/// A report directory being written: locked, checked, with an empty staging directory
/// to fill ([`ReportDir::path`]) and install ([`ReportDir::commit`]). Dropped without a
/// commit, it removes the staging directory and leaves the destination as it was.
pub struct ReportDir {
    out: PathBuf,
    staging: PathBuf,
    dir: ParentDir,
    name: String,
    notices: Vec<String>,
    plan: Plan,
    committed: bool,
    /// A journal is in the staged directory: it stays for the next run to complete.
    journaled: bool,
    // Dropped last: the staging directory is gone before another run may start.
    lock: Lock,
}

impl ReportDir {
    /// Takes the destination `out` for one report: everything that can be checked
    /// before the work starts is checked here. The report may write any of the names
    /// of [`Plan::any_report`]; [`ReportDir::prepare_planned`] names them.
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
        Self::prepare_planned(out, existing, &Plan::any_report())
    }

    /// [`ReportDir::prepare`] for a report that writes only what `plan` names at the top
    /// of its directory: with [`ExistingFiles::Keep`], any foreign entry at one of those
    /// paths (a file, a directory, a link, a FIFO), or inside one of its directories, is
    /// refused now, before the work.
    pub fn prepare_planned(out: &Path, existing: ExistingFiles, plan: &Plan) -> Result<ReportDir> {
        let Taken {
            parent,
            dir,
            name,
            out,
            lock,
            notices,
        } = Taken::take(out)?;
        match Kind::of(&out).map_err(WriteError::io(&out))? {
            Kind::Missing => {}
            Kind::Dir => {
                refuse_mount_point(&parent, &out)?;
                let manifest = out.join(MANIFEST);
                match Kind::of(&manifest).map_err(WriteError::io(&manifest))? {
                    Kind::Missing => {}
                    Kind::File(_) if read_manifest(&out).is_some() => {}
                    Kind::File(_) => {
                        return Err(WriteError::Unusable {
                            path: manifest,
                            reason: "is not a manifest hexrobust can read, so it cannot tell the report's files from others".into(),
                            fix: "remove it if the directory holds a report you want replaced, or choose another --out".into(),
                        })
                    }
                    other => {
                        return Err(WriteError::InTheWay {
                            path: manifest,
                            what: capitalise(other.describe()),
                        })
                    }
                }
                let c = contents(&out)?;
                if !c.foreign.is_empty() && existing == ExistingFiles::Refuse {
                    return Err(WriteError::Foreign {
                        dir: out,
                        files: c.foreign,
                    });
                }
                check_plan(&out, plan, &c.owned)?;
                if !c.foreign.is_empty() {
                    // Writing beside foreign files: the directory itself must be writable.
                    let probe = sibling(&out, &name, "probe");
                    create_new(&probe).map_err(|source| WriteError::Unusable {
                        path: out.clone(),
                        reason: format!("cannot write in it: {source}"),
                        fix: "choose an --out you can write to".into(),
                    })?;
                    let _ = fs::remove_file(&probe);
                }
            }
            other => {
                return Err(WriteError::Unusable {
                    path: out,
                    reason: format!("exists and is not a directory (it is {})", other.describe()),
                    fix: "choose another --out, or move it away".into(),
                })
            }
        }
        let staging = make_staging(&parent, &name, &out, |p| fs::create_dir(p))?;
        Ok(ReportDir {
            out,
            staging,
            dir,
            name,
            notices,
            plan: plan.clone(),
            committed: false,
            journaled: false,
            lock,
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
    /// A signal that comes during the install is handled after it.
    pub fn commit(mut self) -> Result<Vec<PathBuf>> {
        self.dir.check()?;
        let files = files_below(&self.staging, false)?;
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
        let mut list = live();
        self.dir.check()?;
        let current = match Kind::of(&self.out).map_err(WriteError::io(&self.out))? {
            Kind::Dir => Some(contents(&self.out)?),
            Kind::Missing => None,
            other => {
                return Err(WriteError::Unusable {
                    path: self.out.clone(),
                    reason: format!("exists and is not a directory (it is {})", other.describe()),
                    fix: "choose another --out, or move it away".into(),
                })
            }
        };
        match current {
            None => self
                .dir
                .rename_to(&self.staging_name(), &self.name)
                .map_err(WriteError::io(&self.out))?,
            // A directory some process works in (this one's, for `--out .`) keeps its
            // inode: exchanging it would leave that process in a deleted directory.
            Some(c) if c.foreign.is_empty() && !holds_current_dir(&self.out) => {
                self.replace_whole(&c.owned, true)?
            }
            Some(c) => {
                // Foreign files (refused at `prepare` unless kept; any that appeared
                // since are kept too, never deleted), or the working directory:
                // installed file by file, after the plan is checked again.
                check_plan(&self.out, &self.plan.with(&files), &c.owned)?;
                let new: BTreeSet<&PathBuf> = files.iter().collect();
                let remove = c
                    .owned
                    .iter()
                    .filter(|f| !new.contains(f) && f.as_path() != Path::new(MANIFEST))
                    .cloned()
                    .collect();
                let journal = Journal {
                    token: self.lock.token.clone(),
                    out: self.out.clone(),
                    install: files.clone(),
                    remove,
                };
                write_json(&self.staging.join(JOURNAL), &journal)?;
                // From here on the staged directory and the lock file with this run's
                // token are the record the next run completes the install from.
                self.journaled = true;
                self.lock.keep_file = true;
                crash_point("journaled");
                if let Err(e) = install_by_file(&self.staging, &self.out, &journal) {
                    forget(&mut list, &Live::Staging(self.staging.clone()));
                    forget(&mut list, &Live::Lock(self.lock.path.clone()));
                    return Err(WriteError::Unusable {
                        path: self.out.clone(),
                        reason: format!("the install stopped half-way ({e})"),
                        fix: "fix the cause and run any hexrobust command into this --out again: it finishes the install first".into(),
                    });
                }
                self.journaled = false;
                self.lock.keep_file = false;
            }
        }
        forget(&mut list, &Live::Staging(self.staging.clone()));
        drop(list);
        self.committed = true;
        Ok(files)
    }

    fn staging_name(&self) -> String {
        file_name(&self.staging)
    }

    /// Replaces a destination that holds only a previous report.
    fn replace_whole(&self, old_files: &BTreeSet<PathBuf>, try_exchange: bool) -> Result<()> {
        if try_exchange && self.dir.exchange(&self.staging_name(), &self.name).is_ok() {
            crash_point("exchanged");
            // The previous report is now at the staging path. Anything that is not one
            // of its files arrived during the exchange: move it back.
            for rel in files_below(&self.staging, false)? {
                if !old_files.contains(&rel)
                    && matches!(walk_real_dirs(&self.out, &rel, true), Ok(Kind::Missing))
                {
                    let _ = fs::rename(self.staging.join(&rel), self.out.join(&rel));
                }
            }
            return remove_own(&self.staging);
        }
        let old = sibling(&self.dir.path, &self.name, "old");
        let old_name = file_name(&old);
        self.dir
            .rename_to(&self.name, &old_name)
            .map_err(WriteError::io(&self.out))?;
        crash_point("moved-aside");
        if let Err(source) = self.dir.rename_to(&self.staging_name(), &self.name) {
            let _ = self.dir.rename_to(&old_name, &self.name);
            return Err(WriteError::Io {
                path: self.out.clone(),
                source,
            });
        }
        remove_own(&old)
    }
}

impl Drop for ReportDir {
    fn drop(&mut self) {
        if !self.committed && !self.journaled {
            let mut list = live();
            let _ = remove_own(&self.staging);
            forget(&mut list, &Live::Staging(self.staging.clone()));
        }
    }
}

/// One output file being written (a trace): locked, checked, staged beside its
/// destination and renamed over it on [`OutputFile::commit`]. An existing file is
/// replaced only if it is a regular file that begins with `signature` (a previous
/// output of the same kind).
pub struct OutputFile {
    out: PathBuf,
    staging: PathBuf,
    dir: ParentDir,
    name: String,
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
        if Kind::of(out).is_ok_and(|k| k == Kind::Link) {
            // A file is replaced by renaming over it: through a link, that would
            // replace the link's target, wherever it is.
            let target = fs::read_link(out).unwrap_or_default();
            return Err(WriteError::Unusable {
                path: out.into(),
                reason: format!("is a symbolic link (to {})", target.display()),
                fix: "give the path of the file itself, or remove the link".into(),
            });
        }
        let Taken {
            parent,
            dir,
            name,
            out,
            lock,
            ..
        } = Taken::take(out)?;
        match Kind::of(&out).map_err(WriteError::io(&out))? {
            Kind::Missing => {}
            Kind::Dir => {
                return Err(WriteError::Unusable {
                    path: out,
                    reason: "is a directory".into(),
                    fix: "give a file name such as trace.csv".into(),
                })
            }
            Kind::File(_) => {
                let mut head = vec![0; signature.len()];
                let ours = no_follow(OpenOptions::new().read(true))
                    .open(&out)
                    .and_then(|mut f| f.read_exact(&mut head))
                    .is_ok_and(|()| head == signature);
                if !ours {
                    return Err(WriteError::WouldOverwrite { path: out });
                }
                refuse_mount_point(&parent, &out)?;
            }
            other => {
                return Err(WriteError::Unusable {
                    path: out,
                    reason: format!("is {}, not a file hexrobust wrote", other.describe()),
                    fix: "remove it or give another file name".into(),
                })
            }
        }
        let staging = make_staging(&parent, &name, &out, |p| create_new(p).map(drop))?;
        Ok(OutputFile {
            out,
            staging,
            dir,
            name,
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
        let mut list = live();
        self.dir.check()?;
        self.dir
            .rename_to(&file_name(&self.staging), &self.name)
            .map_err(WriteError::io(&self.out))?;
        forget(&mut list, &Live::Staging(self.staging.clone()));
        self.committed = true;
        Ok(())
    }
}

impl Drop for OutputFile {
    fn drop(&mut self) {
        if !self.committed {
            let mut list = live();
            let _ = remove_own(&self.staging);
            forget(&mut list, &Live::Staging(self.staging.clone()));
        }
    }
}
