//! Every file hexrobust reads (a study and its `extends` parents, a trajectory CSV, a
//! design CSV, a shard's `instances.csv` and `shard.json`, the `instances.csv` a
//! search is compared with) is read by [`read_input`]: opened without blocking,
//! checked on the opened handle to be a regular file, and read to at most a cap, so
//! that `/dev/zero`, a FIFO or a file that grows while it is read is refused by name
//! instead of being read until memory runs out (or waited on forever).

use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

/// The largest study file (TOML) read, in bytes: 16 MiB, some thousand times the
/// largest real study, and small enough that parsing it stays well within memory.
pub const MAX_STUDY_BYTES: u64 = 16 << 20;

/// The largest trajectory CSV (`[trajectory] csv`) read, in bytes: a quarter of
/// [`crate::study::MAX_PATH_BYTES`]. The parsed poses and their spline take about as
/// much memory as the text, and the path sampled from them is bounded by
/// `MAX_PATH_BYTES` itself, so a larger file could not make a path a study may run.
pub const MAX_TRAJECTORY_CSV_BYTES: u64 = crate::study::MAX_PATH_BYTES / 4;

/// Memory per byte of a trajectory CSV while the study is read: the text, and the
/// poses and their spline parsed from it. A row of seven numbers (some 40 to 60
/// characters) becomes seven `f64` and a cubic's four coefficients for each of six
/// coordinates, about 250 bytes: with the text, at most 6 bytes per byte of the file
/// (from the types' sizes; the path sampled from it is bounded separately by
/// [`crate::study::MAX_PATH_BYTES`]).
pub const TRAJECTORY_BYTES_PER_BYTE: u64 = 6;

/// The largest JSON file read (a shard's `shard.json`, which carries its study's text,
/// escaped): four times [`MAX_STUDY_BYTES`] and a mebibyte for the rest.
pub const MAX_JSON_BYTES: u64 = 4 * MAX_STUDY_BYTES + (1 << 20);

/// Why an input file cannot be read. Each message names the file and the fix.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    #[error("{}: not a regular file ({kind}); give {what}", path.display())]
    NotRegular {
        path: PathBuf,
        kind: &'static str,
        what: String,
    },
    #[error("{}: {size} bytes, more than the {cap} bytes ({}) allowed for {what}; give a smaller file", path.display(), human_bytes(*cap))]
    TooLarge {
        path: PathBuf,
        /// The size seen: the file's length, or `cap + 1` for one that grew past it.
        size: u64,
        cap: u64,
        what: String,
    },
    #[error("{}: is not UTF-8 text; give {what} saved as UTF-8", path.display())]
    NotText { path: PathBuf, what: String },
    #[error("{}: cannot read: {cause}", path.display())]
    Io { path: PathBuf, cause: std::io::Error },
}

impl InputError {
    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            InputError::NotRegular { path, .. }
            | InputError::TooLarge { path, .. }
            | InputError::NotText { path, .. }
            | InputError::Io { path, .. } => path,
        }
    }

    /// The error without the file's name in front (for messages that name it already).
    pub fn reason(&self) -> String {
        let full = self.to_string();
        let prefix = format!("{}: ", self.path().display());
        full.strip_prefix(&prefix).map_or(full.clone(), str::to_string)
    }
}

/// A byte count in words: `16 MiB`, `1.5 GiB`.
pub fn human_bytes(bytes: u64) -> String {
    let b = bytes as f64;
    const KIB: f64 = 1024.0;
    if b >= KIB * KIB * KIB {
        format!("{:.1} GiB", b / (KIB * KIB * KIB))
    } else if b >= KIB * KIB {
        format!("{:.1} MiB", b / (KIB * KIB))
    } else if b >= KIB {
        format!("{:.1} KiB", b / KIB)
    } else {
        format!("{bytes} B")
    }
}

fn kind_of(ft: &std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if ft.is_char_device() {
            return "a character device";
        }
        if ft.is_block_device() {
            return "a block device";
        }
        if ft.is_fifo() {
            return "a FIFO";
        }
        if ft.is_socket() {
            return "a socket";
        }
    }
    if ft.is_dir() {
        "a directory"
    } else if ft.is_symlink() {
        "a symbolic link"
    } else {
        "not a plain file"
    }
}

/// Opens `path` for reading without blocking on a FIFO or a device (on Unix,
/// `O_NONBLOCK`, which a regular file ignores).
fn open(path: &Path) -> std::io::Result<File> {
    let mut o = std::fs::OpenOptions::new();
    o.read(true);
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::fs::OpenOptionsExt;
        o.custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY);
    }
    o.open(path)
}

/// The bytes of the regular file `path`, at most `cap` of them. `what` says what the
/// file should be (`"a study file"`, `"the trajectory CSV"`) for the messages.
///
/// The path is looked at first (a FIFO or a device is refused without opening it),
/// then opened without blocking and checked again on the opened handle (`fstat`), so a
/// file swapped in between is caught; the size is checked before reading, and the read
/// stops at `cap + 1` bytes, so a file that grows meanwhile is bounded too.
pub fn read_input(path: &Path, cap: u64, what: &str) -> Result<Vec<u8>, InputError> {
    let io = |cause| InputError::Io {
        path: path.to_path_buf(),
        cause,
    };
    let regular = |meta: &std::fs::Metadata| -> Result<(), InputError> {
        if meta.is_file() {
            return Ok(());
        }
        Err(InputError::NotRegular {
            path: path.to_path_buf(),
            kind: kind_of(&meta.file_type()),
            what: what.to_string(),
        })
    };
    let too_large = |size| InputError::TooLarge {
        path: path.to_path_buf(),
        size,
        cap,
        what: what.to_string(),
    };
    regular(&std::fs::metadata(path).map_err(io)?)?;
    let file = open(path).map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    regular(&meta)?;
    if meta.len() > cap {
        return Err(too_large(meta.len()));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(cap + 1).read_to_end(&mut bytes).map_err(io)?;
    if bytes.len() as u64 > cap {
        return Err(too_large(bytes.len() as u64));
    }
    Ok(bytes)
}

impl From<InputError> for crate::study::StudyError {
    /// A study file that cannot be opened keeps its own words ("cannot read the study
    /// file"); one that is not a regular file, too large or not text says so.
    fn from(e: InputError) -> Self {
        match e {
            InputError::Io { path, cause } => crate::study::StudyError::Io { path, cause },
            e => crate::study::StudyError::Input(e),
        }
    }
}

/// [`read_input`] as UTF-8 text.
pub fn read_input_text(path: &Path, cap: u64, what: &str) -> Result<String, InputError> {
    String::from_utf8(read_input(path, cap, what)?).map_err(|_| InputError::NotText {
        path: path.to_path_buf(),
        what: what.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_regular_file_is_read_whole() {
        let d = std::env::temp_dir().join(format!("hexrobust-input-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let f = d.join("a.toml");
        std::fs::write(&f, "x = 1\n").unwrap();
        assert_eq!(read_input_text(&f, 100, "a study file").unwrap(), "x = 1\n");
        let e = read_input(&f, 3, "a study file").unwrap_err();
        assert!(matches!(e, InputError::TooLarge { size: 6, cap: 3, .. }), "{e}");
        let e = read_input(&d, 100, "a study file").unwrap_err().to_string();
        assert!(
            e.contains("not a regular file (a directory); give a study file"),
            "{e}"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn a_device_is_refused_by_name() {
        let e = read_input(Path::new("/dev/zero"), 100, "a study file").unwrap_err();
        assert_eq!(
            e.to_string(),
            "/dev/zero: not a regular file (a character device); give a study file"
        );
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_fifo_is_refused_without_waiting_for_a_writer() {
        use std::os::unix::ffi::OsStrExt;
        let d = std::env::temp_dir().join(format!("hexrobust-fifo-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let f = d.join("study.toml");
        let c = std::ffi::CString::new(f.as_os_str().as_bytes()).unwrap();
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let e = read_input(&f, 100, "a study file").unwrap_err().to_string();
        assert!(
            e.ends_with("not a regular file (a FIFO); give a study file"),
            "{e}"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }
}
