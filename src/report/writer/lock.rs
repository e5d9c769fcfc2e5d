//! Destinations, siblings and the lock: a destination's parent and name, the names
//! staged beside it, and the lock file (taking it, its token, what may be found at its
//! path).

use super::error::{Result, WriteError};
use super::fsx::{create_new, no_follow, Kind};
use super::signals::{forget, live, Live};
use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// How a lock file hexrobust wrote begins.
const LOCK_MAGIC: &str = "hexrobust-lock";
/// Longest destination name accepted, in bytes: the staging sibling adds about 40 to
/// it and most file systems stop at 255.
pub const MAX_NAME_BYTES: usize = 200;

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

/// `P` and `NAME` of a destination, with `.`/`..`/symbolic links resolved.
pub(super) fn split(out: &Path) -> Result<(PathBuf, String)> {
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
pub(super) fn sibling(parent: &Path, name: &str, tag: &str) -> PathBuf {
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    parent.join(format!(".{name}.hexrobust-{tag}-{}-{n}", std::process::id()))
}

/// Whether `entry` is a `.NAME.hexrobust-<tag>-<pid>-<n>` of this destination (and not
/// of another destination whose name happens to start the same way).
pub(super) fn is_sibling_of(entry: &str, name: &str, tag: &str) -> bool {
    let prefix = format!(".{name}.hexrobust-{tag}-");
    entry.strip_prefix(&prefix).is_some_and(|rest| {
        let mut parts = rest.split('-');
        let ok = |p: Option<&str>| p.is_some_and(|s| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()));
        ok(parts.next()) && ok(parts.next()) && parts.next().is_none()
    })
}

/// The exclusive lock on one destination, released (and its file removed) on drop.
pub(super) struct Lock {
    pub(super) path: PathBuf,
    file: Option<File>,
    /// This run's token, written in the lock file and in any journal it writes.
    pub(super) token: String,
    /// The tokens the lock file held when it was taken: those of the dead runs whose
    /// journals may be honoured.
    pub(super) found: Vec<String>,
    /// Left in place on drop (with its tokens) for a journal the next run completes.
    pub(super) keep_file: bool,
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
    pub(super) fn take(parent: &Path, name: &str, out: &Path) -> Result<Lock> {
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
    pub(super) fn write_tokens(&self, with_found: bool) -> Result<()> {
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

/// A fresh staging entry beside the destination `out` in `parent`, made by `create` (a
/// directory or a file, created new): the check that the parent can be written.
pub(super) fn make_staging(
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
