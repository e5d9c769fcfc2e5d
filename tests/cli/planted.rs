//! Whatever is planted at the paths the writer touches (links to files and
//! directories outside, hard links, directories, FIFOs, forged install journals, stale
//! or linked lock files), every writing command leaves everything outside `--out`
//! as it was, succeeds or exits 2 naming the entry, and leaves `--out` holding a whole
//! report: the old one or the new one.

use super::{hexrobust, leftovers, mkfifo, mount_tmpfs, stderr, stdout, temp_dir};
use std::collections::BTreeMap;
use std::os::unix::fs::symlink;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const MANIFEST: &str = ".hexrobust-report.json";
const TRACE_SIGNATURE: &[u8] = b"t_s,l_d_leg1_mm,";

/// A writing command, run into `out`.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Cmd {
    MonteCarlo,
    Paper,
    Trace,
    Merge,
    Keep,
}

const CMDS: [Cmd; 5] = [Cmd::MonteCarlo, Cmd::Paper, Cmd::Trace, Cmd::Merge, Cmd::Keep];

impl Cmd {
    fn writes_a_file(self) -> bool {
        self == Cmd::Trace
    }

    fn args(self, out: &Path, shards: &[PathBuf]) -> Vec<String> {
        let s = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let small = s(&[
            "run",
            "studies/robustness.toml",
            "--instances",
            "4",
            "--duration-s",
            "0.05",
            "--backend",
            "cpu",
        ]);
        let mut v = match self {
            Cmd::MonteCarlo => small,
            Cmd::Keep => [small, s(&["--keep-other-files"])].concat(),
            Cmd::Paper => s(&[
                "run",
                "studies/paper.toml",
                "--duration-s",
                "0.05",
                "--backend",
                "cpu",
            ]),
            Cmd::Trace => s(&[
                "trace",
                "studies/paper.toml",
                "--controller",
                "pi",
                "--duration-s",
                "0.05",
            ]),
            Cmd::Merge => {
                let mut v = s(&["merge"]);
                v.extend(shards.iter().map(|d| d.display().to_string()));
                v
            }
        };
        v.extend(["--out".to_string(), out.display().to_string()]);
        v
    }
}

/// What is planted.
#[derive(Clone, Copy, Debug)]
enum Plant {
    LinkToFile,
    LinkToDir,
    HardLink,
    Directory,
    Fifo,
    ForgedJournal,
    StaleLock,
}

const PLANTS: [Plant; 7] = [
    Plant::LinkToFile,
    Plant::LinkToDir,
    Plant::HardLink,
    Plant::Directory,
    Plant::Fifo,
    Plant::ForgedJournal,
    Plant::StaleLock,
];

/// Where it is planted.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Place {
    Lock,
    Stage,
    Old,
    /// `--out` itself (for a command that writes one file).
    Out,
    Manifest,
    ReportFile,
    ReportDir,
    InsideReportDir,
}

const PLACES: [Place; 8] = [
    Place::Lock,
    Place::Stage,
    Place::Old,
    Place::Out,
    Place::Manifest,
    Place::ReportFile,
    Place::ReportDir,
    Place::InsideReportDir,
];

impl Place {
    fn applies(self, cmd: Cmd) -> bool {
        match self {
            Place::Lock | Place::Stage | Place::Old => true,
            Place::Out => cmd.writes_a_file(),
            _ => !cmd.writes_a_file(),
        }
    }

    fn path(self, out: &Path) -> PathBuf {
        let parent = out.parent().unwrap();
        let name = out.file_name().unwrap().to_string_lossy().into_owned();
        match self {
            Place::Lock => parent.join(format!(".{name}.hexrobust-lock")),
            Place::Stage => parent.join(format!(".{name}.hexrobust-stage-999999-0")),
            Place::Old => parent.join(format!(".{name}.hexrobust-old-999999-0")),
            Place::Out => out.to_path_buf(),
            Place::Manifest => out.join(MANIFEST),
            Place::ReportFile => out.join("summary.json"),
            Place::ReportDir => out.join("figures"),
            Place::InsideReportDir => out.join("figures").join("planted.png"),
        }
    }
}

/// Every file below `dir` (links read as links, FIFOs as their kind), with its bytes.
fn hash_tree(dir: &Path, skip: &[PathBuf], into: &mut BTreeMap<PathBuf, Vec<u8>>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries {
        let p = e.unwrap().path();
        if skip.iter().any(|s| p.starts_with(s)) {
            continue;
        }
        let m = std::fs::symlink_metadata(&p).unwrap();
        let t = m.file_type();
        if t.is_symlink() {
            let mut v = b"link:".to_vec();
            v.extend(std::fs::read_link(&p).unwrap().to_string_lossy().as_bytes());
            into.insert(p, v);
        } else if t.is_dir() {
            into.insert(p.clone(), b"dir".to_vec());
            hash_tree(&p, skip, into);
        } else if t.is_file() {
            into.insert(p.clone(), std::fs::read(&p).unwrap());
        } else {
            into.insert(p, b"special".to_vec());
        }
    }
}

fn copy_tree(from: &Path, to: &Path) {
    let m = std::fs::symlink_metadata(from).unwrap();
    if m.is_dir() {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            copy_tree(&e.path(), &to.join(e.file_name()));
        }
    } else {
        std::fs::copy(from, to).unwrap();
    }
}

fn remove(p: &Path) {
    match std::fs::symlink_metadata(p) {
        Ok(m) if m.is_dir() => std::fs::remove_dir_all(p).unwrap(),
        Ok(_) => std::fs::remove_file(p).unwrap(),
        Err(_) => {}
    }
}

/// Plants `what` at `at`, replacing what is there. The victims are in `victims`.
fn plant(what: Plant, at: &Path, out: &Path, victims: &Path) {
    remove(at);
    std::fs::create_dir_all(at.parent().unwrap()).unwrap();
    let victim = victims.join("victim.txt");
    match what {
        Plant::LinkToFile => symlink(&victim, at).unwrap(),
        Plant::LinkToDir => symlink(victims.join("dir"), at).unwrap(),
        Plant::HardLink => std::fs::hard_link(&victim, at).unwrap(),
        Plant::Directory => {
            std::fs::create_dir(at).unwrap();
            std::fs::write(at.join("x"), "planted").unwrap();
        }
        Plant::Fifo => mkfifo(at),
        Plant::StaleLock => std::fs::write(at, "hexrobust-lock 999999 00ab\n").unwrap(),
        Plant::ForgedJournal => {
            // A staged directory whose journal would remove files outside `--out`,
            // with the token of a lock file planted beside it: the strongest forgery.
            std::fs::create_dir(at).unwrap();
            std::fs::write(at.join("summary.json"), "{}").unwrap();
            std::fs::write(
                at.join(MANIFEST),
                r#"{"written_by":"x","files":["summary.json"]}"#,
            )
            .unwrap();
            let journal = serde_json::json!({
                "token": "00ab",
                "out": out,
                "install": ["summary.json"],
                "remove": [
                    victim,
                    "../victims/victim.txt",
                    "linked/v.txt",
                    "summary.json/../../victims/victim.txt",
                ],
            });
            std::fs::write(at.join(".hexrobust-installing.json"), journal.to_string()).unwrap();
            let lock = Place::Lock.path(out);
            if std::fs::symlink_metadata(&lock).is_err() {
                std::fs::write(lock, "hexrobust-lock 999999 00ab\n").unwrap();
            }
        }
    }
}

/// The report files a manifest lists.
fn listed(out: &Path) -> Vec<PathBuf> {
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join(MANIFEST)).unwrap()).unwrap();
    let mut v: Vec<PathBuf> = m["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| PathBuf::from(f.as_str().unwrap()))
        .collect();
    v.sort();
    v
}

/// The regular files below `out`, relative, but for the manifest and `except`.
fn present(out: &Path, except: &[PathBuf]) -> Vec<PathBuf> {
    let mut all = BTreeMap::new();
    hash_tree(out, except, &mut all);
    let mut v: Vec<PathBuf> = all
        .into_iter()
        .filter(|(_, b)| b != b"dir")
        .map(|(p, _)| p.strip_prefix(out).unwrap().to_path_buf())
        .filter(|p| p != Path::new(MANIFEST))
        .collect();
    v.sort();
    v
}

/// The cases: every plant at every place for the Monte Carlo run; for the others a
/// rotation that puts every plant and every place in at least once.
fn cases() -> Vec<(Cmd, Plant, Place)> {
    let mut v = Vec::new();
    for (c, cmd) in CMDS.iter().enumerate() {
        let places: Vec<Place> = PLACES.iter().copied().filter(|p| p.applies(*cmd)).collect();
        if *cmd == Cmd::MonteCarlo {
            for place in &places {
                for what in PLANTS {
                    v.push((*cmd, what, *place));
                }
            }
        } else {
            for i in 0..places.len().max(PLANTS.len()) {
                v.push((*cmd, PLANTS[(i + 2 * c) % PLANTS.len()], places[i % places.len()]));
            }
        }
    }
    v
}

#[test]
fn nothing_outside_out_changes_whatever_is_planted_where_the_writer_works() {
    let root = temp_dir("planted");
    std::fs::create_dir_all(&root).unwrap();
    // the shards merge reads, and each command's previous output, made once
    let shards: Vec<PathBuf> = (0..2).map(|k| root.join(format!("shard{k}"))).collect();
    for (k, d) in shards.iter().enumerate() {
        let mut args = Cmd::MonteCarlo.args(d, &[]);
        args.extend(["--shard".to_string(), format!("{k}/2")]);
        let o = hexrobust(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let mut old = BTreeMap::new();
    for cmd in CMDS {
        let out = root.join(format!("old-{cmd:?}"));
        let out = if cmd.writes_a_file() {
            out.with_extension("csv")
        } else {
            out
        };
        if cmd == Cmd::Keep {
            std::fs::create_dir_all(&out).unwrap();
            std::fs::write(out.join("notes.txt"), "mine").unwrap();
        }
        let o = hexrobust(
            &cmd.args(&out, &shards)
                .iter()
                .map(String::as_str)
                .collect::<Vec<_>>(),
        );
        assert!(o.status.success(), "{cmd:?}: {}", stderr(&o));
        if !cmd.writes_a_file() {
            // what `--keep-other-files` checks before the work covers what it writes
            let plan = hexrobust::report::writer::Plan::any_report();
            for f in listed(&out) {
                let top = f
                    .components()
                    .next()
                    .unwrap()
                    .as_os_str()
                    .to_string_lossy()
                    .into_owned();
                assert!(
                    plan.covers(&top),
                    "{cmd:?} writes {}, which the plan lacks",
                    f.display()
                );
            }
        }
        old.insert(format!("{cmd:?}"), out);
    }
    let mut failures = Vec::new();
    for (n, (cmd, what, place)) in cases().into_iter().enumerate() {
        let case = format!("{cmd:?}: {what:?} at {place:?}");
        let base = root.join(format!("case{n}"));
        let victims = base.join("victims");
        std::fs::create_dir_all(victims.join("dir")).unwrap();
        std::fs::write(victims.join("victim.txt"), "precious").unwrap();
        std::fs::write(victims.join("dir/v.txt"), "precious too").unwrap();
        let parent = base.join("parent");
        std::fs::create_dir_all(&parent).unwrap();
        std::fs::write(parent.join("neighbour.txt"), "a neighbour").unwrap();
        let from = &old[&format!("{cmd:?}")];
        let out = parent.join(from.file_name().unwrap());
        copy_tree(from, &out);
        if cmd == Cmd::Keep {
            // a link inside the destination, for a journal's path through it
            symlink(victims.join("dir"), out.join("linked")).unwrap();
        }
        let at = place.path(&out);
        plant(what, &at, &out, &victims);
        let mut before = BTreeMap::new();
        let skip = [out.clone(), at.clone(), Place::Lock.path(&out)];
        hash_tree(&base, &skip, &mut before);
        let out_before = {
            let mut m = BTreeMap::new();
            hash_tree(&out, &[], &mut m);
            m
        };
        let o = hexrobust(
            &cmd.args(&out, &shards)
                .iter()
                .map(String::as_str)
                .collect::<Vec<_>>(),
        );
        let e = stderr(&o);
        let mut after = BTreeMap::new();
        hash_tree(&base, &skip, &mut after);
        let mut fail =
            |why: String| failures.push(format!("{case}: {why}\nstderr: {e}\nstdout: {}", stdout(&o)));
        // (a) nothing outside `--out` changed: the victims, the neighbour, the parent
        if before != after {
            fail(format!(
                "outside --out changed: before {before:?}\nafter {after:?}"
            ));
        }
        // (b) success, or a refusal naming what is in the way; never a panic
        if e.contains("panicked") {
            fail("panicked".into());
        }
        let named = at.file_name().unwrap().to_string_lossy().into_owned();
        match o.status.code() {
            Some(0) => {}
            Some(2) if e.contains(&named) || e.contains("linked") => {}
            c => fail(format!("exit {c:?}, not 0 or 2 naming {named}")),
        }
        // (c) `--out` holds a whole report, the old or the new one
        if cmd.writes_a_file() {
            if o.status.success() {
                let head = std::fs::read(&out).unwrap_or_default();
                if !head.starts_with(TRACE_SIGNATURE) {
                    fail("the new trace is not a trace".into());
                }
            }
        } else if o.status.success() {
            let kept: Vec<PathBuf> = if cmd == Cmd::Keep {
                vec![out.join("notes.txt"), out.join("linked")]
            } else {
                Vec::new()
            };
            if present(&out, &kept) != listed(&out) {
                fail(format!(
                    "the new report is not whole: holds {:?}, lists {:?}",
                    present(&out, &kept),
                    listed(&out)
                ));
            }
        } else {
            let mut now = BTreeMap::new();
            hash_tree(&out, &[], &mut now);
            if now != out_before {
                fail("a refused run changed --out".into());
            }
        }
        if !victims.join("victim.txt").is_file() || !victims.join("dir/v.txt").is_file() {
            fail("a victim is gone".into());
        }
        let _ = std::fs::remove_dir_all(&base);
    }
    let _ = std::fs::remove_dir_all(&root);
    assert!(
        failures.is_empty(),
        "{} cases failed:\n{}",
        failures.len(),
        failures.join("\n\n")
    );
}

fn small_run(out: &Path, instances: &str) -> Vec<String> {
    [
        "run",
        "studies/robustness.toml",
        "--instances",
        instances,
        "--duration-s",
        "0.05",
        "--backend",
        "cpu",
        "--out",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([out.display().to_string()])
    .collect()
}

/// Ctrl-C (or a TERM) while the run simulates removes its staging directory and lock,
/// leaves the previous report as it was and exits with 128 + the signal.
#[test]
fn a_run_stopped_by_a_signal_removes_its_staging_and_lock() {
    let base = temp_dir("signal");
    let out = base.join("r");
    let o = hexrobust(
        &small_run(&out, "4")
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let mut first = BTreeMap::new();
    hash_tree(&out, &[], &mut first);
    for (signal, code) in [("-INT", 130), ("-TERM", 143)] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_hexrobust"))
            .args([
                "run",
                "studies/robustness.toml",
                "--instances",
                "2000",
                "--backend",
                "cpu",
                "--out",
            ])
            .arg(&out)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let started = std::time::Instant::now();
        while !leftovers(&out).iter().any(|n| n.contains("-stage-")) {
            assert!(started.elapsed().as_secs() < 60, "no staging directory appeared");
            assert!(
                child.try_wait().unwrap().is_none(),
                "the run ended before the signal"
            );
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let ok = Command::new("kill")
            .args([signal, &child.id().to_string()])
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "kill {signal}");
        let o = child.wait_with_output().unwrap();
        assert_eq!(o.status.code(), Some(code), "{signal}: {}", stderr(&o));
        assert!(leftovers(&out).is_empty(), "{signal}: {:?}", leftovers(&out));
        let mut now = BTreeMap::new();
        hash_tree(&out, &[], &mut now);
        assert_eq!(now, first, "{signal}: the previous report, as it was");
    }
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn a_dangling_link_as_out_names_its_target() {
    let base = temp_dir("dangling");
    std::fs::create_dir_all(&base).unwrap();
    let out = base.join("r");
    symlink(base.join("gone/away"), &out).unwrap();
    let o = hexrobust(
        &small_run(&out, "4")
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("symbolic link")
            && e.contains("gone/away")
            && e.contains("does not exist")
            && e.contains("remove the link"),
        "{e}"
    );
    assert!(!base.join("gone").exists());
    let _ = std::fs::remove_dir_all(&base);
}

/// A mount point as `--out` is refused before the work (nothing can be renamed into
/// it from beside it), with the fix: a directory inside it, which works.
#[test]
fn a_mount_point_as_out_is_refused_before_the_work() {
    let base = temp_dir("mount");
    let mnt = base.join("mnt");
    std::fs::create_dir_all(&mnt).unwrap();
    let mounted = mount_tmpfs(&mnt, "512m");
    if !mounted {
        eprintln!(
            "SKIPPED a_mount_point_as_out_is_refused_before_the_work: cannot mount a tmpfs here (needs root)"
        );
        let _ = std::fs::remove_dir_all(&base);
        return;
    }
    let o = hexrobust(
        &small_run(&mnt, "4")
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    let e = stderr(&o);
    let left = std::fs::read_dir(&mnt).unwrap().count();
    let inside = mnt.join("report");
    let o2 = hexrobust(
        &small_run(&inside, "4")
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    let whole = inside.join(MANIFEST).is_file() && inside.join("summary.json").is_file();
    let _ = Command::new("umount").arg(&mnt).status();
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("mount point") && e.contains(&inside.display().to_string()),
        "{e}"
    );
    assert_eq!(left, 0, "nothing written into the mount point");
    assert!(o2.status.success() && whole, "{}", stderr(&o2));
    assert!(leftovers(&mnt).is_empty());
    let _ = std::fs::remove_dir_all(&base);
}

/// With `--keep-other-files`, an entry of the user's at any path the report writes is
/// refused before the simulation (exit 2, naming it), and nothing is followed.
#[test]
fn keeping_other_files_refuses_collisions_before_the_simulation() {
    let base = temp_dir("keep-collisions");
    let victims = base.join("victims");
    std::fs::create_dir_all(victims.join("dir")).unwrap();
    std::fs::write(victims.join("dir/v.txt"), "precious").unwrap();
    let out = base.join("r");
    type Plant = fn(&Path, &Path);
    let cases: [(&str, Plant); 5] = [
        ("figures", |o, _| {
            std::fs::write(o.join("figures"), "a file named like the figures").unwrap()
        }),
        ("summary.json", |o, _| {
            std::fs::create_dir_all(o.join("summary.json/inside")).unwrap()
        }),
        ("figures", |o, v| {
            symlink(v.join("dir"), o.join("figures")).unwrap()
        }),
        ("figures/mine.png", |o, _| {
            std::fs::create_dir_all(o.join("figures")).unwrap();
            std::fs::write(o.join("figures/mine.png"), "mine").unwrap()
        }),
        ("instances.csv", |o, _| mkfifo(&o.join("instances.csv"))),
    ];
    for (name, plant) in cases {
        let _ = std::fs::remove_dir_all(&out);
        std::fs::create_dir_all(&out).unwrap();
        std::fs::write(out.join("notes.txt"), "mine").unwrap();
        plant(&out, &victims);
        let mut before = BTreeMap::new();
        hash_tree(&base, &[], &mut before);
        let mut args = small_run(&out, "4");
        args.push("--keep-other-files".into());
        let started = std::time::Instant::now();
        let o = hexrobust(&args.iter().map(String::as_str).collect::<Vec<_>>());
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{name}: {e}");
        assert!(e.contains(&out.join(name).display().to_string()), "{name}: {e}");
        assert!(
            started.elapsed().as_secs() < 30,
            "{name}: refused before the work"
        );
        let mut after = BTreeMap::new();
        hash_tree(&base, &[], &mut after);
        assert_eq!(before, after, "{name}: nothing changed");
    }
    let _ = std::fs::remove_dir_all(&base);
}

/// Beside kept files the install goes file by file from a journal; a run killed at any
/// point of it is finished by the next one, and the user's files stay.
#[test]
fn an_install_beside_kept_files_killed_anywhere_is_finished_by_the_next_run() {
    let base = temp_dir("keep-killed");
    let out = base.join("r");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let mut args = small_run(&out, "4");
    args.push("--keep-other-files".into());
    let run = |extra: &[&str], env: Option<&str>| {
        let mut a = args.clone();
        a.extend(extra.iter().map(|s| s.to_string()));
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        match env {
            Some(point) => super::hexrobust_env(&a, &[("HEXROBUST_TEST_ABORT_AT", point)]),
            None => hexrobust(&a),
        }
    };
    let o = run(&[], None);
    assert!(o.status.success(), "{}", stderr(&o));
    for point in ["journaled", "installing", "removed-old"] {
        let o = run(&["--seed", "7"], Some(point));
        assert!(!o.status.success(), "{point}: killed");
        let o = run(&[], None);
        assert!(o.status.success(), "{point}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("finished installing"),
            "{point}: {}",
            stderr(&o)
        );
        let kept = vec![out.join("notes.txt")];
        assert_eq!(present(&out, &kept), listed(&out), "{point}: whole");
        assert_eq!(std::fs::read(out.join("notes.txt")).unwrap(), b"mine");
        assert!(leftovers(&out).is_empty(), "{point}: {:?}", leftovers(&out));
    }
    let _ = std::fs::remove_dir_all(&base);
}
