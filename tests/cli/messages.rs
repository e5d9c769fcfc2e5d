//! What a user reads when something is wrong: a failed write to standard output or to
//! a full disk is an error with exit code 1; wrong input is refused with exit code 2,
//! its message naming the file, the line or field, and the fix.

use super::{hexrobust, stderr, stdout, temp_dir};
use std::path::Path;
use std::process::{Command, Output, Stdio};

/// Refused as bad input: exit code 2, no panic, the message holding every `needle`.
fn refused(o: &Output, needles: &[&str]) {
    let e = stderr(o);
    assert_eq!(
        o.status.code(),
        Some(2),
        "exit code 2 expected; stderr: {e}; stdout: {}",
        stdout(o)
    );
    for n in needles {
        assert!(e.contains(n), "expected `{n}` in: {e}");
    }
    assert!(!e.contains("panicked"), "{e}");
}

/// The command with standard output sent to `/dev/full`.
fn to_dev_full(args: &[&str]) -> Output {
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .expect("/dev/full");
    Command::new(env!("CARGO_BIN_EXE_hexrobust"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::from(full))
        .stderr(Stdio::piped())
        .output()
        .expect("the binary runs")
}

#[test]
fn a_failed_write_to_standard_output_exits_1_naming_it() {
    let out = temp_dir("stdout-full");
    let out_s = out.to_str().unwrap().to_string();
    for args in [
        vec!["bound", "studies/switching_gain.toml", "--json"],
        vec!["bound", "studies/switching_gain.toml"],
        vec!["validate", "studies/paper.toml"],
        vec!["ik", "--pose", "0,0,480,0,0,0"],
        vec!["ik", "--pose", "0,0,480,0,0,0", "--json"],
        vec!["devices", "--json"],
        vec!["devices"],
        vec!["margins", "studies/paper.toml", "--json"],
        vec!["--help"],
        vec!["--version"],
        vec![
            "run",
            "studies/robustness.toml",
            "--instances",
            "4",
            "--duration-s",
            "0.05",
            "--backend",
            "cpu",
            "--out",
            &out_s,
        ],
    ] {
        let o = to_dev_full(&args);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {e}");
        assert!(
            e.contains("error: cannot write to standard output: No space left on device"),
            "{args:?}: {e}"
        );
        assert_eq!(
            e.matches("cannot write to standard output").count(),
            1,
            "said once: {e}"
        );
        assert!(!e.contains("panicked"), "{args:?}: {e}");
    }
    // the run's report is written all the same: only its table is lost
    assert!(out.join("summary.json").is_file());
    let _ = std::fs::remove_dir_all(out);
}

/// Mounts a 64 KiB tmpfs on `dir` and fills it; false (said so) where it cannot mount.
fn full_tmpfs(dir: &Path, test: &str) -> bool {
    std::fs::create_dir_all(dir).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=64k", "tmpfs"])
        .arg(dir)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        eprintln!("SKIPPED {test}: cannot mount a tmpfs here (needs root)");
        return false;
    }
    use std::io::Write as _;
    let mut f = std::fs::File::create(dir.join("filler")).unwrap();
    while f.write_all(&[0u8; 4096]).is_ok() {}
    true
}

#[test]
fn init_on_a_full_disk_leaves_no_file_and_can_be_retried() {
    let base = temp_dir("init-full");
    if !full_tmpfs(&base, "init_on_a_full_disk_leaves_no_file_and_can_be_retried") {
        return;
    }
    let f = base.join("rig.toml");
    let o = hexrobust(&["init", f.to_str().unwrap()]);
    let e = stderr(&o);
    let mut left: Vec<String> = std::fs::read_dir(&base)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    // room again: the same init now succeeds (nothing was left that it would refuse)
    std::fs::remove_file(base.join("filler")).unwrap();
    let again = hexrobust(&["init", f.to_str().unwrap()]);
    let written = std::fs::read_to_string(&f).unwrap_or_default();
    let _ = Command::new("umount").arg(&base).status();
    let _ = std::fs::remove_dir_all(&base);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains(f.to_str().unwrap()) && e.contains("No space left on device"),
        "{e}"
    );
    assert_eq!(left, ["filler"], "no study and no temporary is left");
    assert!(again.status.success(), "{}", stderr(&again));
    assert!(written.contains("name = \"rig\""), "{written}");
}
