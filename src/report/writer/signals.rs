//! What a run leaves while it works, removed on SIGINT/SIGTERM: the registry of live
//! staging paths and locks, and the thread that waits for the signals.

use super::fsx::{remove_own, Kind};
use std::fs;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

/// An entry this process made and removes if it is stopped by a signal.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(super) enum Live {
    Staging(PathBuf),
    Lock(PathBuf),
}

static LIVE: Mutex<Vec<Live>> = Mutex::new(Vec::new());

pub(super) fn live() -> MutexGuard<'static, Vec<Live>> {
    LIVE.lock().unwrap_or_else(|e| e.into_inner())
}

pub(super) fn forget(list: &mut Vec<Live>, entry: &Live) {
    list.retain(|e| e != entry);
}

/// Removes what [`LIVE`] lists: staging entries first, then the locks.
pub(super) fn remove_live(list: &mut Vec<Live>) {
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
