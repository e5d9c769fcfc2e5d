//! The writer's unit tests, run on scratch directories below the system's temporary one.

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
        assert!(list.contains(&Live::Staging(staging.clone())) && list.contains(&Live::Lock(lock.clone())));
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
