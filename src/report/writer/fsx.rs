//! File-system primitives that never follow a link: what an entry is, creation with
//! `O_CREAT|O_EXCL|O_NOFOLLOW`, per-component checks, the parent directory held open
//! (renames relative to it, `renameat2`), and the removal of the writer's own entries.

use super::error::{Result, WriteError};
use std::fs::{self, File, OpenOptions};
use std::io::{self, Read};
use std::path::{Component, Path, PathBuf};

/// What an entry is, looked at without following a link.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Kind {
    Missing,
    /// A regular file and its number of hard links.
    File(u64),
    Dir,
    Link,
    /// A FIFO, socket or device.
    Special,
}

impl Kind {
    pub(super) fn of(path: &Path) -> io::Result<Kind> {
        match fs::symlink_metadata(path) {
            Ok(m) => Ok(Kind::from_meta(&m)),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(Kind::Missing),
            Err(e) => Err(e),
        }
    }

    pub(super) fn from_meta(m: &fs::Metadata) -> Kind {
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
    pub(super) fn describe(self) -> &'static str {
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
pub(super) fn no_follow(o: &mut OpenOptions) -> &mut OpenOptions {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::fs::OpenOptionsExt;
        o.custom_flags(libc::O_NOFOLLOW | libc::O_NONBLOCK | libc::O_CLOEXEC);
    }
    o
}

/// Creates a new file at `path`: fails if anything (a link included) is there.
pub(super) fn create_new(path: &Path) -> io::Result<File> {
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
pub(super) fn read_regular(path: &Path) -> Option<Vec<u8>> {
    let mut f = no_follow(OpenOptions::new().read(true)).open(path).ok()?;
    if !f.metadata().ok()?.is_file() {
        return None;
    }
    let mut bytes = Vec::new();
    f.read_to_end(&mut bytes).ok()?;
    Some(bytes)
}

/// Whether `rel` is a plain relative path: no root, no `.`, `..` or empty component.
pub(super) fn is_plain_relative(rel: &Path) -> bool {
    let text = rel.to_string_lossy();
    !text.is_empty()
        && !rel.is_absolute()
        && text.split('/').all(|c| !c.is_empty() && c != "." && c != "..")
        && rel.components().all(|c| matches!(c, Component::Normal(_)))
}

/// Checks that every directory between `root` and `root/rel` is a real directory (no
/// link); those that are missing are created when `create` is set. Returns the kind
/// of `root/rel` itself.
pub(super) fn walk_real_dirs(root: &Path, rel: &Path, create: bool) -> Result<Kind> {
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

pub(super) fn capitalise(s: &str) -> String {
    let mut c = s.chars();
    c.next()
        .map(|f| f.to_uppercase().collect::<String>() + c.as_str())
        .unwrap_or_default()
}

/// The directory a destination is in, held open from [`ReportDir::prepare`] to the
/// install: the install's renames are made relative to it, so a parent swapped for a
/// link to elsewhere during the run cannot redirect them, and the swap is noticed.
pub(super) struct ParentDir {
    pub(super) path: PathBuf,
    #[cfg(unix)]
    file: File,
}

impl ParentDir {
    pub(super) fn open(path: &Path) -> Result<ParentDir> {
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
    pub(super) fn check(&self) -> Result<()> {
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
    pub(super) fn exchange(&self, a: &str, b: &str) -> io::Result<()> {
        #[cfg(target_os = "linux")]
        return self.rename(a, b, libc::RENAME_EXCHANGE);
        #[cfg(not(target_os = "linux"))]
        {
            let _ = (a, b);
            Err(io::Error::from(io::ErrorKind::Unsupported))
        }
    }

    /// Renames the entry `a` of this directory to `b`.
    pub(super) fn rename_to(&self, a: &str, b: &str) -> io::Result<()> {
        #[cfg(target_os = "linux")]
        return self.rename(a, b, 0);
        #[cfg(not(target_os = "linux"))]
        fs::rename(self.path.join(a), self.path.join(b))
    }
}

/// Removes an entry this writer made (a directory with everything below it, links not
/// followed, or a file); anything else at `path` (a link, a FIFO) is left.
pub(super) fn remove_own(path: &Path) -> Result<()> {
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

pub(super) fn file_name(p: &Path) -> String {
    p.file_name().unwrap_or_default().to_string_lossy().into_owned()
}

/// Whether `dir` is this process's working directory or one of its ancestors.
pub(super) fn holds_current_dir(dir: &Path) -> bool {
    match (std::env::current_dir(), dir.canonicalize()) {
        (Ok(cwd), Ok(d)) => cwd.starts_with(d),
        _ => false,
    }
}

/// Refuses a destination directory that is a mount point: nothing can be renamed into
/// or over it from beside it.
pub(super) fn refuse_mount_point(parent: &Path, out: &Path) -> Result<()> {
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
