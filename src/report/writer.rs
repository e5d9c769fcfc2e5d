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

use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Seek, Write};
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard};

/// The manifest's file name inside a report directory.
pub const MANIFEST: &str = ".hexrobust-report.json";
/// The install plan inside a staged directory that is being installed file by file.
const JOURNAL: &str = ".hexrobust-installing.json";
/// How a lock file hexrobust wrote begins.
const LOCK_MAGIC: &str = "hexrobust-lock";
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
    /// The token of the run that wrote it, also in that run's lock file.
    #[serde(default)]
    token: String,
    /// Destination the staged report is being installed into.
    out: PathBuf,
    /// The new report's files, moved from the staged directory into the destination.
    #[serde(default)]
    install: Vec<PathBuf>,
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

// ---------------------------------------------------------------------------------
// File-system primitives that never follow a link.

/// What an entry is, looked at without following a link.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Missing,
    /// A regular file and its number of hard links.
    File(u64),
    Dir,
    Link,
    /// A FIFO, socket or device.
    Special,
}

impl Kind {
    fn of(path: &Path) -> io::Result<Kind> {
        match fs::symlink_metadata(path) {
            Ok(m) => Ok(Kind::from_meta(&m)),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(Kind::Missing),
            Err(e) => Err(e),
        }
    }

    fn from_meta(m: &fs::Metadata) -> Kind {
        let t = m.file_type();
        if t.is_symlink() {
            Kind::Link
        } else if t.is_dir() {
            Kind::Dir
        } else if t.is_file() {
            Kind::File(links(m))
        } else {
            Kind::Special
        }
    }

    /// In words, for a message.
    fn describe(self) -> &'static str {
        match self {
            Kind::Missing => "nothing",
            Kind::File(n) if n > 1 => "a file with other hard links",
            Kind::File(_) => "a file",
            Kind::Dir => "a directory",
            Kind::Link => "a symbolic link",
            Kind::Special => "a special file (FIFO, socket or device)",
        }
    }
}

#[cfg(unix)]
fn links(m: &fs::Metadata) -> u64 {
    use std::os::unix::fs::MetadataExt;
    m.nlink()
}

#[cfg(not(unix))]
fn links(_m: &fs::Metadata) -> u64 {
    1
}

#[cfg(unix)]
fn device(m: &fs::Metadata) -> u64 {
    use std::os::unix::fs::MetadataExt;
    m.dev()
}

#[cfg(not(unix))]
fn device(_m: &fs::Metadata) -> u64 {
    0
}

/// Opens without following a link at `path`, and without blocking on a FIFO.
fn no_follow(o: &mut OpenOptions) -> &mut OpenOptions {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::fs::OpenOptionsExt;
        o.custom_flags(libc::O_NOFOLLOW | libc::O_NONBLOCK | libc::O_CLOEXEC);
    }
    o
}

/// Creates a new file at `path`: fails if anything (a link included) is there.
fn create_new(path: &Path) -> io::Result<File> {
    let mut o = OpenOptions::new();
    o.read(true).write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        o.mode(0o644);
    }
    no_follow(&mut o).open(path)
}

/// The bytes of the regular file at `path`; `None` if it is missing, a link, a FIFO or
/// anything else (which is never opened in a way that could block or follow).
fn read_regular(path: &Path) -> Option<Vec<u8>> {
    let mut f = no_follow(OpenOptions::new().read(true)).open(path).ok()?;
    if !f.metadata().ok()?.is_file() {
        return None;
    }
    let mut bytes = Vec::new();
    f.read_to_end(&mut bytes).ok()?;
    Some(bytes)
}

/// Whether `rel` is a plain relative path: no root, no `.`, `..` or empty component.
fn is_plain_relative(rel: &Path) -> bool {
    let text = rel.to_string_lossy();
    !text.is_empty()
        && !rel.is_absolute()
        && text.split('/').all(|c| !c.is_empty() && c != "." && c != "..")
        && rel.components().all(|c| matches!(c, Component::Normal(_)))
}

/// Checks that every directory between `root` and `root/rel` is a real directory (no
/// link); those that are missing are created when `create` is set. Returns the kind
/// of `root/rel` itself.
fn walk_real_dirs(root: &Path, rel: &Path, create: bool) -> Result<Kind> {
    let mut here = root.to_path_buf();
    let parts: Vec<_> = rel.components().collect();
    for (i, part) in parts.iter().enumerate() {
        here.push(part);
        let kind = Kind::of(&here).map_err(WriteError::io(&here))?;
        if i + 1 == parts.len() {
            return Ok(kind);
        }
        match kind {
            Kind::Dir => {}
            Kind::Missing if create => fs::create_dir(&here).map_err(WriteError::io(&here))?,
            Kind::Missing => return Ok(Kind::Missing),
            other => {
                return Err(WriteError::InTheWay {
                    path: here,
                    what: capitalise(other.describe()),
                })
            }
        }
    }
    Kind::of(root).map_err(WriteError::io(root))
}

fn capitalise(s: &str) -> String {
    let mut c = s.chars();
    c.next()
        .map(|f| f.to_uppercase().collect::<String>() + c.as_str())
        .unwrap_or_default()
}

/// A random token, to tell this run's journal from any other.
fn new_token() -> String {
    use std::hash::{BuildHasher, Hasher};
    let mut words = [0u64; 2];
    for (i, w) in words.iter_mut().enumerate() {
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u32(std::process::id());
        h.write_usize(i);
        if let Ok(t) = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH) {
            h.write_u128(t.as_nanos());
        }
        *w = h.finish();
    }
    format!("{:016x}{:016x}", words[0], words[1])
}

// ---------------------------------------------------------------------------------
// What a run leaves while it works, removed on SIGINT/SIGTERM.

/// An entry this process made and removes if it is stopped by a signal.
#[derive(Clone, Debug, PartialEq, Eq)]
enum Live {
    Staging(PathBuf),
    Lock(PathBuf),
}

static LIVE: Mutex<Vec<Live>> = Mutex::new(Vec::new());

fn live() -> MutexGuard<'static, Vec<Live>> {
    LIVE.lock().unwrap_or_else(|e| e.into_inner())
}

fn forget(list: &mut Vec<Live>, entry: &Live) {
    list.retain(|e| e != entry);
}

/// Removes what [`LIVE`] lists: staging entries first, then the locks.
fn remove_live(list: &mut Vec<Live>) {
    for e in list.iter() {
        if let Live::Staging(p) = e {
            let _ = remove_own(p);
        }
    }
    for e in list.iter() {
        if let Live::Lock(p) = e {
            if Kind::of(p).is_ok_and(|k| matches!(k, Kind::File(_))) {
                let _ = fs::remove_file(p);
            }
        }
    }
    list.clear();
}

/// Makes SIGINT and SIGTERM remove this process's staging directories and locks (the
/// destination keeps its previous report, whole) and exit with 130 or 143. An install
/// under way when the signal comes is finished first, so the destination is whole.
///
/// Call it first thing in `main`, before any thread is started: the signals are
/// blocked in the calling thread, which every later thread inherits, and one thread
/// waits for them. (A child process would inherit the blocked mask too: hexrobust
/// starts none.)
#[cfg(target_os = "linux")]
pub fn cleanup_on_signals() -> io::Result<()> {
    // SAFETY: a zeroed sigset_t is a valid argument for sigemptyset, which initialises
    // it; the set only lives on this stack and is copied into the waiting thread.
    let set = unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGINT);
        libc::sigaddset(&mut set, libc::SIGTERM);
        let r = libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
        if r != 0 {
            return Err(io::Error::from_raw_os_error(r));
        }
        set
    };
    std::thread::Builder::new()
        .name("hexrobust-signals".into())
        .spawn(move || loop {
            let mut sig: libc::c_int = 0;
            // SAFETY: `set` is an initialised signal set and `sig` a valid out pointer.
            if unsafe { libc::sigwait(&set, &mut sig) } != 0 {
                continue;
            }
            // Waits for an install in progress: it holds the registry while it runs.
            let mut list = live();
            remove_live(&mut list);
            // SAFETY: _exit ends the process at once; nothing of Rust's is left to run.
            unsafe { libc::_exit(128 + sig) };
        })?;
    Ok(())
}

/// Elsewhere the signals keep their default action.
#[cfg(not(target_os = "linux"))]
pub fn cleanup_on_signals() -> io::Result<()> {
    Ok(())
}

/// Adds a directory of the caller's own to what a SIGINT or SIGTERM removes (see
/// [`cleanup_on_signals`]).
pub fn remove_on_signal(dir: &Path) {
    live().push(Live::Staging(dir.to_path_buf()));
}

// ---------------------------------------------------------------------------------
// Destinations, siblings and the lock.

/// `P` and `NAME` of a destination, with `.`/`..`/symbolic links resolved.
fn split(out: &Path) -> Result<(PathBuf, String)> {
    let resolved = match fs::symlink_metadata(out) {
        // A link to a directory is written through: the report replaces its target.
        Ok(m) if m.file_type().is_symlink() => match out.canonicalize() {
            Ok(p) => p,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                let target = fs::read_link(out).unwrap_or_default();
                return Err(WriteError::Unusable {
                    path: out.into(),
                    reason: format!("is a symbolic link to {}, which does not exist", target.display()),
                    fix: format!(
                        "create {} first, remove the link, or choose another --out",
                        target.display()
                    ),
                });
            }
            Err(e) => return Err(WriteError::io(out)(e)),
        },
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
    /// This run's token, written in the lock file and in any journal it writes.
    token: String,
    /// The tokens the lock file held when it was taken: those of the dead runs whose
    /// journals may be honoured.
    found: Vec<String>,
    /// Left in place on drop (with its tokens) for a journal the next run completes.
    keep_file: bool,
}

/// What a lock file holds, if hexrobust wrote it: the holder's process id and tokens.
/// An empty file (just created by a run that has not written it yet) and a bare process
/// id (older versions) are locks too.
fn parse_lock(text: &str) -> Option<(Option<u32>, Vec<String>)> {
    let t = text.trim();
    if t.is_empty() {
        return Some((None, Vec::new()));
    }
    if t.bytes().all(|b| b.is_ascii_digit()) {
        return Some((t.parse().ok(), Vec::new()));
    }
    let mut words = t.split_ascii_whitespace();
    if words.next() != Some(LOCK_MAGIC) {
        return None;
    }
    let pid = words.next()?.parse().ok()?;
    let tokens: Vec<String> = words.map(str::to_string).collect();
    tokens
        .iter()
        .all(|w| !w.is_empty() && w.bytes().all(|b| b.is_ascii_hexdigit()))
        .then_some((Some(pid), tokens))
}

impl Lock {
    fn take(parent: &Path, name: &str, out: &Path) -> Result<Lock> {
        let path = parent.join(format!(".{name}.hexrobust-lock"));
        let not_a_lock = |path: &Path, what: &str| WriteError::Unusable {
            path: path.into(),
            reason: format!("{what}, not a lock file hexrobust made"),
            fix: format!(
                "remove it (rm {}) if it is not yours, or choose another --out",
                path.display()
            ),
        };
        let cannot_create = |source: io::Error| WriteError::Unusable {
            path: out.into(),
            reason: format!("cannot create files in {}: {source}", parent.display()),
            fix: "choose an --out in a directory you can write to".into(),
        };
        loop {
            let kind = Kind::of(&path).map_err(cannot_create)?;
            let mut file = match kind {
                Kind::Missing => match create_new(&path) {
                    Ok(f) => f,
                    Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
                    Err(e) => return Err(cannot_create(e)),
                },
                Kind::File(1) => match no_follow(OpenOptions::new().read(true).write(true)).open(&path) {
                    Ok(f) => f,
                    Err(e) if e.kind() == io::ErrorKind::NotFound => continue,
                    Err(e) => return Err(WriteError::Io { path, source: e }),
                },
                other => return Err(not_a_lock(&path, &format!("is {}", other.describe()))),
            };
            let meta = file.metadata().map_err(WriteError::io(&path))?;
            if Kind::from_meta(&meta) != Kind::File(1) {
                return Err(not_a_lock(
                    &path,
                    &format!("is {}", Kind::from_meta(&meta).describe()),
                ));
            }
            let read_text = |file: &mut File| {
                let mut text = String::new();
                let _ = file.seek(io::SeekFrom::Start(0));
                let _ = file.take(4096).read_to_string(&mut text);
                text
            };
            match file.try_lock() {
                Ok(()) => {}
                Err(fs::TryLockError::WouldBlock) => {
                    let text = read_text(&mut file);
                    return Err(WriteError::Busy {
                        path: out.into(),
                        holder: parse_lock(&text).and_then(|(pid, _)| pid),
                    });
                }
                Err(fs::TryLockError::Error(source)) => return Err(WriteError::Io { path, source }),
            }
            // The previous holder removes the file as it lets go; a lock taken on a
            // file that is no longer at `path` is no lock: take it again.
            if !same_file(&file, &path) {
                continue;
            }
            let text = read_text(&mut file);
            let Some((_, found)) = parse_lock(&text) else {
                return Err(not_a_lock(&path, "holds something else"));
            };
            let token = new_token();
            let lock = Lock {
                path,
                file: Some(file),
                token,
                found,
                keep_file: false,
            };
            // The dead runs' tokens stay in the file until their journals are dealt
            // with, so that a run stopped while cleaning up leaves them trusted.
            lock.write_tokens(true)?;
            live().push(Live::Lock(lock.path.clone()));
            return Ok(lock);
        }
    }

    /// Writes `hexrobust-lock <pid> <token>` (and the dead runs' tokens, if asked).
    fn write_tokens(&self, with_found: bool) -> Result<()> {
        let Some(mut file) = self.file.as_ref() else {
            return Ok(());
        };
        let mut text = format!("{LOCK_MAGIC} {} {}", std::process::id(), self.token);
        if with_found {
            for t in &self.found {
                text.push(' ');
                text.push_str(t);
            }
        }
        text.push('\n');
        file.set_len(0)
            .and_then(|()| file.seek(io::SeekFrom::Start(0)))
            .and_then(|_| file.write_all(text.as_bytes()))
            .map_err(WriteError::io(&self.path))
    }
}

#[cfg(unix)]
fn same_file(file: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), fs::symlink_metadata(path)) {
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
        let mut list = live();
        forget(&mut list, &Live::Lock(self.path.clone()));
        // Removed while still held, so that a waiting run sees the file gone and retries.
        if cfg!(unix) && !self.keep_file && self.file.as_ref().is_some_and(|f| same_file(f, &self.path)) {
            let _ = fs::remove_file(&self.path);
        }
        drop(self.file.take());
    }
}

// ---------------------------------------------------------------------------------
// What a destination holds.

/// Every entry below `dir` that is not a directory (files, links, special files; links
/// are never followed), as paths relative to it, sorted; with `empty_dirs`, empty
/// directories too. `dir` itself must be a real directory.
fn files_below(dir: &Path, empty_dirs: bool) -> Result<Vec<PathBuf>> {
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
fn manifest_files(dir: &Path) -> BTreeSet<PathBuf> {
    read_manifest(dir)
        .map(|m| m.files.into_iter().filter(|f| is_plain_relative(f)).collect())
        .unwrap_or_default()
}

fn read_manifest(dir: &Path) -> Option<Manifest> {
    read_regular(&dir.join(MANIFEST)).and_then(|b| serde_json::from_slice::<Manifest>(&b).ok())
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
    for rel in files_below(dir, true)? {
        if rel == Path::new(MANIFEST) || listed.contains(&rel) {
            owned.insert(rel);
        } else {
            foreign.push(rel);
        }
    }
    Ok(Contents { owned, foreign })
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

/// Writes `value` as JSON to a new file at `path` (never through a link, never over
/// anything already there).
fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_vec_pretty(value).map_err(|e| WriteError::Io {
        path: path.into(),
        source: io::Error::other(e),
    })?;
    create_new(path)
        .and_then(|mut f| f.write_all(&text))
        .map_err(WriteError::io(path))
}

/// The directory a destination is in, held open from [`ReportDir::prepare`] to the
/// install: the install's renames are made relative to it, so a parent swapped for a
/// link to elsewhere during the run cannot redirect them, and the swap is noticed.
struct ParentDir {
    path: PathBuf,
    #[cfg(unix)]
    file: File,
}

impl ParentDir {
    fn open(path: &Path) -> Result<ParentDir> {
        #[cfg(unix)]
        {
            let mut o = OpenOptions::new();
            o.read(true);
            #[cfg(target_os = "linux")]
            {
                use std::os::unix::fs::OpenOptionsExt;
                o.custom_flags(libc::O_DIRECTORY | libc::O_CLOEXEC);
            }
            let file = o.open(path).map_err(WriteError::io(path))?;
            Ok(ParentDir {
                path: path.to_path_buf(),
                file,
            })
        }
        #[cfg(not(unix))]
        Ok(ParentDir {
            path: path.to_path_buf(),
        })
    }

    /// Refuses to go on if the parent's path no longer leads to the directory opened.
    fn check(&self) -> Result<()> {
        #[cfg(unix)]
        {
            use std::os::unix::fs::MetadataExt;
            let same = match (self.file.metadata(), fs::metadata(&self.path)) {
                (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
                _ => false,
            };
            if !same {
                return Err(WriteError::Unusable {
                    path: self.path.clone(),
                    reason: "was replaced during the run: it is no longer the directory the run started in, so nothing was installed".into(),
                    fix: "run again, and keep reports in a directory only you can write".into(),
                });
            }
        }
        Ok(())
    }

    /// Exchanges (or, with `flags` 0, renames) two entries of this directory.
    #[cfg(target_os = "linux")]
    fn rename(&self, a: &str, b: &str, flags: libc::c_uint) -> io::Result<()> {
        use std::ffi::CString;
        use std::os::unix::io::AsRawFd;
        let ca = CString::new(a).map_err(io::Error::other)?;
        let cb = CString::new(b).map_err(io::Error::other)?;
        let fd = self.file.as_raw_fd();
        // SAFETY: `fd` is an open directory and both names are NUL-terminated;
        // renameat2 reads them only.
        let r = unsafe { libc::renameat2(fd, ca.as_ptr(), fd, cb.as_ptr(), flags) };
        if r == 0 {
            Ok(())
        } else {
            Err(io::Error::last_os_error())
        }
    }

    /// Exchanges two entries of this directory atomically, where the platform can.
    fn exchange(&self, a: &str, b: &str) -> io::Result<()> {
        #[cfg(target_os = "linux")]
        return self.rename(a, b, libc::RENAME_EXCHANGE);
        #[cfg(not(target_os = "linux"))]
        {
            let _ = (a, b);
            Err(io::Error::from(io::ErrorKind::Unsupported))
        }
    }

    /// Renames the entry `a` of this directory to `b`.
    fn rename_to(&self, a: &str, b: &str) -> io::Result<()> {
        #[cfg(target_os = "linux")]
        return self.rename(a, b, 0);
        #[cfg(not(target_os = "linux"))]
        fs::rename(self.path.join(a), self.path.join(b))
    }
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
fn install_by_file(staging: &Path, out: &Path, journal: &Journal) -> Result<()> {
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

/// Removes an entry this writer made (a directory with everything below it, links not
/// followed, or a file); anything else at `path` (a link, a FIFO) is left.
fn remove_own(path: &Path) -> Result<()> {
    let r = match Kind::of(path) {
        Ok(Kind::Dir) => fs::remove_dir_all(path),
        Ok(Kind::File(_)) => fs::remove_file(path),
        Ok(_) => Ok(()),
        Err(e) => Err(e),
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

fn file_name(p: &Path) -> String {
    p.file_name().unwrap_or_default().to_string_lossy().into_owned()
}

/// Whether `dir` is this process's working directory or one of its ancestors.
fn holds_current_dir(dir: &Path) -> bool {
    match (std::env::current_dir(), dir.canonicalize()) {
        (Ok(cwd), Ok(d)) => cwd.starts_with(d),
        _ => false,
    }
}

/// A destination taken for one writer: its parent created, the lock held, what dead
/// runs left beside it cleaned up (the notices say what was repaired or left alone).
struct Taken {
    parent: PathBuf,
    dir: ParentDir,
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

/// Refuses a destination directory that is a mount point: nothing can be renamed into
/// or over it from beside it.
fn refuse_mount_point(parent: &Path, out: &Path) -> Result<()> {
    let (Ok(o), Ok(p)) = (fs::symlink_metadata(out), fs::metadata(parent)) else {
        return Ok(());
    };
    if device(&o) == device(&p) {
        return Ok(());
    }
    Err(WriteError::Unusable {
        path: out.into(),
        reason: format!(
            "is a mount point (another file system than its parent {}), so the report cannot be staged beside it and moved in",
            parent.display()
        ),
        fix: format!(
            "give a directory inside it, such as --out {}",
            out.join("report").display()
        ),
    })
}

/// A fresh staging entry beside the destination `out` in `parent`, made by `create` (a
/// directory or a file, created new): the check that the parent can be written.
fn make_staging(
    parent: &Path,
    name: &str,
    out: &Path,
    create: impl FnOnce(&Path) -> io::Result<()>,
) -> Result<PathBuf> {
    let staging = sibling(parent, name, "stage");
    let mut list = live();
    create(&staging).map_err(|source| WriteError::Unusable {
        path: out.to_path_buf(),
        reason: format!("cannot write in {}: {source}", parent.display()),
        fix: "choose an --out in a directory you can write to".into(),
    })?;
    list.push(Live::Staging(staging.clone()));
    Ok(staging)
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
                token: "00ab".into(),
                out: out.clone(),
                install: vec!["a".into(), "b".into()],
                remove: vec!["gone".into()],
            },
        )
        .unwrap();
        // the lock file the stopped run left, with the journal's token
        fs::write(base.join(".r.hexrobust-lock"), "hexrobust-lock 999999 00ab\n").unwrap();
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

    /// A victim outside the destination: a file and a directory with a file, whose
    /// bytes the tests compare before and after.
    fn victims(base: &Path) -> (PathBuf, PathBuf, Vec<(PathBuf, Vec<u8>)>) {
        let file = base.join("victim.txt");
        let dir = base.join("victim-dir");
        fs::create_dir_all(&dir).unwrap();
        fs::write(&file, "precious").unwrap();
        fs::write(dir.join("v.txt"), "precious too").unwrap();
        let snap = vec![
            (file.clone(), fs::read(&file).unwrap()),
            (dir.join("v.txt"), fs::read(dir.join("v.txt")).unwrap()),
        ];
        (file, dir, snap)
    }

    fn unchanged(snap: &[(PathBuf, Vec<u8>)]) {
        for (p, bytes) in snap {
            assert_eq!(&fs::read(p).unwrap(), bytes, "{} changed", p.display());
        }
    }

    #[cfg(unix)]
    fn mkfifo(path: &Path) {
        let ok = std::process::Command::new("mkfifo")
            .arg(path)
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "mkfifo {}", path.display());
    }

    #[cfg(unix)]
    #[test]
    fn an_entry_at_the_lock_path_is_used_only_if_it_is_a_lock_hexrobust_made() {
        use std::os::unix::fs::symlink;
        let base = scratch("lockrules");
        let (victim, victim_dir, snap) = victims(&base);
        let out = base.join("r");
        let lock = base.join(".r.hexrobust-lock");
        type Plant<'a> = Box<dyn Fn() + 'a>;
        let plant: Vec<(&str, Plant)> = vec![
            ("a symbolic link", Box::new(|| symlink(&victim, &lock).unwrap())),
            (
                "a symbolic link",
                Box::new(|| symlink(base.join("missing"), &lock).unwrap()),
            ),
            (
                "a symbolic link",
                Box::new(|| symlink(&victim_dir, &lock).unwrap()),
            ),
            (
                "other hard links",
                Box::new(|| fs::hard_link(&victim, &lock).unwrap()),
            ),
            ("a directory", Box::new(|| fs::create_dir(&lock).unwrap())),
            ("special file", Box::new(|| mkfifo(&lock))),
            (
                "holds something else",
                Box::new(|| fs::write(&lock, "my notes\n").unwrap()),
            ),
        ];
        for (what, plant) in &plant {
            plant();
            let e = report(&out, ExistingFiles::Refuse, &[("a", "1")]).unwrap_err();
            let msg = e.to_string();
            assert!(matches!(e, WriteError::Unusable { .. }), "{msg}");
            assert!(
                msg.contains(&lock.display().to_string()) && msg.contains(what),
                "{what}: {msg}"
            );
            assert!(msg.contains("remove it"), "{msg}");
            assert!(Kind::of(&lock).unwrap() != Kind::Missing, "left in place: {what}");
            unchanged(&snap);
            assert!(!out.exists());
            remove_any_test(&lock);
        }
        assert_eq!(fs::read_to_string(&lock).unwrap_or_default(), "");
        // a lock of a dead run (this format or the older bare process id) is taken over
        for stale in ["hexrobust-lock 999999 00ff\n", "999999", ""] {
            fs::write(&lock, stale).unwrap();
            let d = ReportDir::prepare(&out, ExistingFiles::Refuse).unwrap();
            let text = fs::read_to_string(&lock).unwrap();
            assert!(
                text.starts_with(&format!("hexrobust-lock {} ", std::process::id())),
                "{text}"
            );
            assert!(
                !text.contains("00ff"),
                "the dead run's token is dropped once cleaned: {text}"
            );
            drop(d);
            assert!(!lock.exists(), "removed as it is let go");
        }
        fs::remove_dir_all(&base).unwrap();
    }

    fn remove_any_test(p: &Path) {
        match Kind::of(p).unwrap() {
            Kind::Dir => fs::remove_dir_all(p).unwrap(),
            Kind::Missing => {}
            _ => fs::remove_file(p).unwrap(),
        }
    }

    /// A staged directory with a journal, as a run stopped while installing leaves it.
    fn plant_journal(base: &Path, out: &Path, n: usize, token: &str, remove: &[PathBuf]) -> PathBuf {
        let staged = base.join(format!(".r.hexrobust-stage-999999-{n}"));
        fs::create_dir_all(&staged).unwrap();
        fs::write(staged.join("a"), "forged").unwrap();
        write_json(
            &staged.join(MANIFEST),
            &Manifest {
                written_by: "test".into(),
                files: vec!["a".into()],
            },
        )
        .unwrap();
        write_json(
            &staged.join(JOURNAL),
            &Journal {
                token: token.into(),
                out: out.to_path_buf(),
                install: vec!["a".into()],
                remove: remove.to_vec(),
            },
        )
        .unwrap();
        staged
    }

    #[cfg(unix)]
    #[test]
    fn a_journal_is_acted_on_only_if_it_is_this_writers_and_stays_inside_the_destination() {
        let base = scratch("journalrules");
        let (victim, victim_dir, snap) = victims(&base);
        let out = base.join("r");
        fs::create_dir_all(&out).unwrap();
        fs::write(out.join("notes.txt"), "mine").unwrap();
        report(&out, ExistingFiles::Keep, &[("a", "1"), ("b", "1")]).unwrap();
        std::os::unix::fs::symlink(&victim_dir, out.join("linked")).unwrap();
        // the destination's manifest lists a path through the link (as a forger could)
        let mut listed: Vec<PathBuf> = manifest_files(&out).into_iter().collect();
        listed.push("linked/v.txt".into());
        fs::remove_file(out.join(MANIFEST)).unwrap();
        write_json(
            &out.join(MANIFEST),
            &Manifest {
                written_by: "test".into(),
                files: listed,
            },
        )
        .unwrap();
        let cases: Vec<(&str, &str, Vec<PathBuf>)> = vec![
            ("an absolute path", "00ab", vec![victim.clone()]),
            ("a `..` path", "00ab", vec![PathBuf::from("../victim.txt")]),
            ("a `.` component", "00ab", vec![PathBuf::from("./b")]),
            ("an empty component", "00ab", vec![PathBuf::from("x//b")]),
            ("through a link", "00ab", vec![PathBuf::from("linked/v.txt")]),
            ("not in the manifest", "00ab", vec![PathBuf::from("notes.txt")]),
            ("a wrong token", "00cd", vec![PathBuf::from("b")]),
            ("no token", "", vec![PathBuf::from("b")]),
        ];
        let before_a = fs::read(out.join("a")).unwrap();
        for (n, (case, token, remove)) in cases.iter().enumerate() {
            let staged = plant_journal(&base, &out, n, token, remove);
            fs::write(base.join(".r.hexrobust-lock"), "hexrobust-lock 999999 00ab\n").unwrap();
            let d = ReportDir::prepare(&out, ExistingFiles::Keep).unwrap();
            assert!(
                d.notices()
                    .iter()
                    .any(|m| m.contains("left alone") && m.contains(JOURNAL)),
                "{case}: {:?}",
                d.notices()
            );
            drop(d);
            assert!(staged.join(JOURNAL).is_file(), "{case}: left in place");
            assert_eq!(
                fs::read(out.join("a")).unwrap(),
                before_a,
                "{case}: not installed"
            );
            assert_eq!(
                fs::read_to_string(out.join("notes.txt")).unwrap(),
                "mine",
                "{case}"
            );
            assert!(out.join("b").is_file(), "{case}");
            unchanged(&snap);
            fs::remove_dir_all(&staged).unwrap();
        }
        // a journal for another destination
        let staged = plant_journal(&base, &base.join("other"), 98, "00ab", &[PathBuf::from("b")]);
        fs::write(base.join(".r.hexrobust-lock"), "hexrobust-lock 999999 00ab\n").unwrap();
        let d = ReportDir::prepare(&out, ExistingFiles::Keep).unwrap();
        assert!(
            d.notices().iter().any(|m| m.contains("another destination")),
            "{:?}",
            d.notices()
        );
        drop(d);
        assert!(out.join("b").is_file());
        fs::remove_dir_all(&staged).unwrap();
        // the same journal with the token of the lock file, inside the destination,
        // spelled another way: done
        let staged = plant_journal(
            &base,
            &base.join(".").join("r"),
            99,
            "00ab",
            &[PathBuf::from("b")],
        );
        fs::write(base.join(".r.hexrobust-lock"), "hexrobust-lock 999999 00ab\n").unwrap();
        let d = ReportDir::prepare(&out, ExistingFiles::Keep).unwrap();
        assert!(
            d.notices().iter().any(|m| m.contains("finished installing")),
            "{:?}",
            d.notices()
        );
        drop(d);
        assert!(!staged.exists());
        assert_eq!(fs::read_to_string(out.join("a")).unwrap(), "forged");
        assert!(!out.join("b").exists());
        unchanged(&snap);
        fs::remove_dir_all(&base).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn siblings_that_are_links_or_not_directories_are_left_alone() {
        use std::os::unix::fs::symlink;
        let base = scratch("siblings");
        let (victim, victim_dir, snap) = victims(&base);
        let out = base.join("r");
        report(&out, ExistingFiles::Refuse, &[("a", "1")]).unwrap();
        let planted = [
            base.join(".r.hexrobust-stage-999999-0"),
            base.join(".r.hexrobust-stage-999999-1"),
            base.join(".r.hexrobust-old-999999-2"),
            base.join(".r.hexrobust-old-999999-3"),
            base.join(".r.hexrobust-stage-999999-4"),
            base.join(".r.hexrobust-stage-999999-5"),
        ];
        symlink(&victim_dir, &planted[0]).unwrap();
        symlink(&victim, &planted[1]).unwrap();
        symlink(&victim_dir, &planted[2]).unwrap();
        fs::write(&planted[3], "a file").unwrap();
        mkfifo(&planted[4]);
        fs::hard_link(&victim, &planted[5]).unwrap();
        // the destination gone, so an `old` sibling would be restored if it were trusted
        fs::remove_dir_all(&out).unwrap();
        let d = ReportDir::prepare(&out, ExistingFiles::Refuse).unwrap();
        assert_eq!(
            d.notices().iter().filter(|m| m.contains("left alone")).count(),
            planted.len(),
            "{:?}",
            d.notices()
        );
        fs::write(d.path().join("a"), "2").unwrap();
        d.commit().unwrap();
        for p in &planted {
            assert!(Kind::of(p).unwrap() != Kind::Missing, "{} left", p.display());
        }
        assert!(!fs::symlink_metadata(&out).unwrap().file_type().is_symlink());
        unchanged(&snap);
        fs::remove_dir_all(&base).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn keeping_other_files_refuses_every_collision_before_the_work() {
        use std::os::unix::fs::symlink;
        let base = scratch("plan");
        let (victim, victim_dir, snap) = victims(&base);
        let out = base.join("r");
        let plan = Plan {
            files: vec!["summary.json".into()],
            dirs: vec!["figures".into()],
            dir_prefixes: vec!["point-".into()],
        };
        type Plant<'a> = Box<dyn Fn(&Path) + 'a>;
        let cases: Vec<(&str, &str, Plant)> = vec![
            (
                "a file named like a directory",
                "figures",
                Box::new(|o| fs::write(o.join("figures"), "x").unwrap()),
            ),
            (
                "a directory named like a file",
                "summary.json",
                Box::new(|o| fs::create_dir(o.join("summary.json")).unwrap()),
            ),
            (
                "a file where the report writes",
                "summary.json",
                Box::new(|o| fs::write(o.join("summary.json"), "x").unwrap()),
            ),
            (
                "a linked directory",
                "figures",
                Box::new(|o| symlink(&victim_dir, o.join("figures")).unwrap()),
            ),
            (
                "a link to a file",
                "summary.json",
                Box::new(|o| symlink(&victim, o.join("summary.json")).unwrap()),
            ),
            (
                "a link inside a directory",
                "figures/f.png",
                Box::new(|o| {
                    fs::create_dir(o.join("figures")).unwrap();
                    symlink(&victim, o.join("figures/f.png")).unwrap()
                }),
            ),
            (
                "a FIFO",
                "summary.json",
                Box::new(|o| mkfifo(&o.join("summary.json"))),
            ),
            (
                "a prefixed directory that is a link",
                "point-000",
                Box::new(|o| symlink(&victim_dir, o.join("point-000")).unwrap()),
            ),
        ];
        for (case, name, plant) in &cases {
            let _ = fs::remove_dir_all(&out);
            fs::create_dir_all(&out).unwrap();
            fs::write(out.join("notes.txt"), "mine").unwrap();
            plant(&out);
            let e = ReportDir::prepare_planned(&out, ExistingFiles::Keep, &plan)
                .err()
                .expect(case);
            let msg = e.to_string();
            assert!(
                msg.contains(&out.join(name).display().to_string()),
                "{case}: {msg}"
            );
            unchanged(&snap);
            assert!(siblings(&base).is_empty(), "{case}: {:?}", siblings(&base));
        }
        // names the report does not write are kept, links and FIFOs included
        let _ = fs::remove_dir_all(&out);
        fs::create_dir_all(&out).unwrap();
        symlink(&victim_dir, out.join("elsewhere")).unwrap();
        mkfifo(&out.join("pipe"));
        let d = ReportDir::prepare_planned(&out, ExistingFiles::Keep, &plan).unwrap();
        fs::create_dir(d.path().join("figures")).unwrap();
        fs::write(d.path().join("figures/f.png"), "png").unwrap();
        fs::write(d.path().join("summary.json"), "{}").unwrap();
        d.commit().unwrap();
        assert!(fs::symlink_metadata(out.join("elsewhere"))
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(manifest_files(&out).len(), 2);
        // a second report replaces the first's files, the foreign ones stay
        let d = ReportDir::prepare_planned(&out, ExistingFiles::Keep, &plan).unwrap();
        fs::write(d.path().join("summary.json"), "{\"n\":2}").unwrap();
        d.commit().unwrap();
        assert!(
            !out.join("figures").exists(),
            "the emptied directory of the old report goes"
        );
        assert!(out.join("pipe").exists() && out.join("elsewhere").exists());
        unchanged(&snap);
        assert!(siblings(&base).is_empty(), "{:?}", siblings(&base));
        fs::remove_dir_all(&base).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn a_dangling_link_as_destination_names_its_target() {
        let base = scratch("dangling");
        let out = base.join("r");
        std::os::unix::fs::symlink(base.join("nowhere"), &out).unwrap();
        let e = ReportDir::prepare(&out, ExistingFiles::Refuse).err().unwrap();
        let msg = e.to_string();
        assert!(
            msg.contains("symbolic link") && msg.contains("nowhere") && msg.contains("does not exist"),
            "{msg}"
        );
        assert!(!base.join("nowhere").exists());
        fs::remove_dir_all(&base).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn a_parent_swapped_for_a_link_during_the_run_is_noticed_and_nothing_is_installed() {
        let base = scratch("swapped");
        let (_, victim_dir, snap) = victims(&base);
        let parent = base.join("p");
        let out = parent.join("r");
        report(&out, ExistingFiles::Refuse, &[("a", "1")]).unwrap();
        let d = ReportDir::prepare(&out, ExistingFiles::Refuse).unwrap();
        fs::write(d.path().join("a"), "2").unwrap();
        // while the run works, its parent is moved away and a link to elsewhere put there
        fs::rename(&parent, base.join("moved")).unwrap();
        std::os::unix::fs::symlink(&victim_dir, &parent).unwrap();
        let e = d.commit().unwrap_err();
        assert!(e.to_string().contains("was replaced during the run"), "{e}");
        unchanged(&snap);
        assert_eq!(
            fs::read_dir(&victim_dir).unwrap().count(),
            1,
            "nothing written there"
        );
        assert_eq!(
            fs::read_to_string(base.join("moved/r/a")).unwrap(),
            "1",
            "the old report, whole"
        );
        fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn what_a_signal_removes_is_the_live_staging_and_locks() {
        let base = scratch("signal");
        let out = base.join("r");
        let d = ReportDir::prepare(&out, ExistingFiles::Refuse).unwrap();
        fs::write(d.path().join("a"), "1").unwrap();
        let staging = d.path().to_path_buf();
        let lock = base.join(".r.hexrobust-lock");
        {
            let list = live();
            assert!(
                list.contains(&Live::Staging(staging.clone())) && list.contains(&Live::Lock(lock.clone()))
            );
        }
        // what the signal thread does, for this destination's entries only (the other
        // tests of this binary have theirs in the registry too)
        let mut mine: Vec<Live> = vec![Live::Staging(staging.clone()), Live::Lock(lock.clone())];
        remove_live(&mut mine);
        assert!(!staging.exists() && !lock.exists());
        drop(d);
        assert!(
            !live().contains(&Live::Staging(staging)),
            "forgotten when dropped"
        );
        assert!(siblings(&base).is_empty());
        fs::remove_dir_all(&base).unwrap();
    }
}
