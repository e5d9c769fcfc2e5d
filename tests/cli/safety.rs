//! What no input may do: delete or overwrite a file hexrobust did not write, leave a
//! half report, let two runs lose each other's result, crash, hang, or run on a value
//! that makes no sense. Every refusal exits with 2 and names the flag, file or field.

use super::{
    hexrobust, hexrobust_env, leftovers, mount_tmpfs, read_json, refused, refused_with, stderr, stdout,
    temp_dir,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// A small robustness run: 4 paired platforms over the first 50 ms of the path.
const SMALL: [&str; 8] = [
    "run",
    "studies/robustness.toml",
    "--instances",
    "4",
    "--duration-s",
    "0.05",
    "--backend",
    "cpu",
];

fn small(out: &Path, extra: &[&str]) -> Vec<String> {
    SMALL
        .iter()
        .map(|s| s.to_string())
        .chain(["--out".to_string(), out.display().to_string()])
        .chain(extra.iter().map(|s| s.to_string()))
        .collect()
}

fn refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

fn code(o: &std::process::Output) -> Option<i32> {
    o.status.code()
}

/// Every file below `dir` with its bytes.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, d: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    let mut m = BTreeMap::new();
    walk(dir, dir, &mut m);
    m
}

/// A report directory is whole: its manifest lists exactly the files it holds, and the
/// summary and page are there.
fn assert_whole(dir: &Path) {
    let manifest = read_json(&dir.join(".hexrobust-report.json"));
    let listed: Vec<PathBuf> = manifest["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| PathBuf::from(f.as_str().unwrap()))
        .collect();
    let mut present: Vec<PathBuf> = snapshot(dir).into_keys().collect();
    present.retain(|p| p != Path::new(".hexrobust-report.json"));
    assert_eq!(present, listed, "{}", dir.display());
    assert!(
        listed.contains(&PathBuf::from("summary.json")) && listed.contains(&PathBuf::from("report.html"))
    );
    read_json(&dir.join("summary.json"));
}

#[test]
fn a_report_never_deletes_files_it_did_not_write() {
    let base = temp_dir("foreign");
    let out = base.join("mine");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("notes.txt"), "my notes").unwrap();
    std::fs::copy("studies/robustness.toml", out.join("robustness.toml")).unwrap();
    let before = snapshot(&out);
    // Monte Carlo, sweep-free gain study and the paper report: each refuses …
    let o = hexrobust(&refs(&small(&out, &[])));
    refused(&o, "--keep-other-files");
    assert!(stderr(&o).contains("notes.txt"), "{}", stderr(&o));
    let o = hexrobust(&[
        "run",
        "studies/paper.toml",
        "--duration-s",
        "0.05",
        "--out",
        out.to_str().unwrap(),
    ]);
    refused(&o, "did not write");
    let o = hexrobust(&[
        "run",
        "studies/chattering.toml",
        "--instances",
        "2",
        "--duration-s",
        "0.02",
        "--out",
        out.to_str().unwrap(),
    ]);
    refused(&o, "did not write");
    assert_eq!(snapshot(&out), before, "nothing touched");
    // … and with --keep-other-files writes beside them, twice.
    for _ in 0..2 {
        let o = hexrobust(&refs(&small(&out, &["--keep-other-files"])));
        assert!(o.status.success(), "{}", stderr(&o));
    }
    assert_eq!(std::fs::read(out.join("notes.txt")).unwrap(), b"my notes");
    assert_eq!(
        std::fs::read(out.join("robustness.toml")).unwrap(),
        std::fs::read("studies/robustness.toml").unwrap()
    );
    assert!(out.join("summary.json").is_file() && out.join("instances.csv").is_file());
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn merge_never_deletes_its_shards() {
    let base = temp_dir("merge-parent");
    let shards: Vec<PathBuf> = (0..2).map(|k| base.join(format!("shard{k}"))).collect();
    for (k, d) in shards.iter().enumerate() {
        let o = hexrobust(&refs(&small(d, &["--shard", &format!("{k}/2")])));
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let before = snapshot(&base);
    let args = |out: &Path, extra: &[&str]| -> Vec<String> {
        let mut v = vec!["merge".to_string()];
        v.extend(shards.iter().map(|d| d.display().to_string()));
        v.extend(["--out".to_string(), out.display().to_string()]);
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    // the shards' parent holds them: refused
    refused(&hexrobust(&refs(&args(&base, &[]))), "did not write");
    // a shard itself: refused
    refused(&hexrobust(&refs(&args(&shards[1], &[]))), "is the shard");
    assert_eq!(snapshot(&base), before);
    // into the parent beside them when asked: the shards stay
    let o = hexrobust(&refs(&args(&base, &["--keep-other-files"])));
    assert!(o.status.success(), "{}", stderr(&o));
    for (k, v) in &before {
        assert_eq!(&std::fs::read(base.join(k)).unwrap(), v, "{}", k.display());
    }
    assert!(base.join("report.html").is_file());
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn unsafe_study_names_are_refused_before_anything_is_written() {
    let base = temp_dir("names");
    std::fs::create_dir_all(&base).unwrap();
    let study = std::fs::canonicalize("studies/robustness.toml").unwrap();
    for name in [
        "\"\"",
        "\"..\"",
        "\"../escape\"",
        "\"/tmp/abs\"",
        "\"a/b\"",
        "\".hidden\"",
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_hexrobust"))
            .args([
                "run",
                study.to_str().unwrap(),
                "--instances",
                "2",
                "--duration-s",
                "0.02",
            ])
            .args(["--backend", "cpu", "--set", &format!("study.name={name}")])
            .current_dir(&base)
            .output()
            .unwrap();
        refused(&o, "study.name");
        assert_eq!(
            std::fs::read_dir(&base).unwrap().count(),
            0,
            "{name}: nothing created"
        );
    }
    let _ = std::fs::remove_dir_all(&base);
}

/// The replacement is killed (abort, as `kill -9`) at each point of the install; the
/// destination holds a whole report at every one, and the next run cleans up.
#[test]
fn a_run_killed_while_replacing_its_report_leaves_a_whole_report() {
    let base = temp_dir("kill");
    let out = base.join("r");
    let o = hexrobust(&refs(&small(&out, &[])));
    assert!(o.status.success(), "{}", stderr(&o));
    assert_whole(&out);
    let first = snapshot(&out);
    let run_killed_at = |point: &str, extra: &[&str]| {
        let mut args = small(&out, extra);
        args.extend(["--seed".to_string(), "99".to_string()]); // a different report
        let o = hexrobust_env(&refs(&args), &[("HEXROBUST_TEST_ABORT_AT", point)]);
        assert!(!o.status.success(), "{point}: the run should have been killed");
    };
    // before the old report is touched: the old one, byte for byte
    run_killed_at("staged", &[]);
    assert_eq!(snapshot(&out), first);
    assert!(!leftovers(&out).is_empty(), "the dead run's staging is left …");
    // the directories exchanged, the old one not yet removed: the new one, whole
    run_killed_at("exchanged", &[]);
    assert_whole(&out);
    assert_ne!(snapshot(&out), first);
    // the next run removes what the dead ones left
    let o = hexrobust(&refs(&small(&out, &[])));
    assert!(o.status.success(), "{}", stderr(&o));
    assert_whole(&out);
    assert_eq!(
        std::fs::read(out.join("instances.csv")).unwrap(),
        first[Path::new("instances.csv")],
        "the same study and seed give the same rows"
    );
    assert!(
        leftovers(&out).is_empty(),
        "… and cleaned by the next run: {:?}",
        leftovers(&out)
    );
    // beside foreign files the install goes file by file: killed half-way, the next
    // run completes it
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    run_killed_at("installing", &["--keep-other-files"]);
    let o = hexrobust(&refs(&small(&out, &["--keep-other-files"])));
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("finished installing"), "{}", stderr(&o));
    assert_eq!(std::fs::read(out.join("notes.txt")).unwrap(), b"mine");
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn a_second_run_into_the_same_directory_is_refused_while_the_first_writes() {
    let base = temp_dir("concurrent");
    let out = base.join("r");
    // long enough that the second starts while the first is simulating
    let mut args = small(&out, &[]);
    args[3] = "400".into();
    args[5] = "2".into();
    let mut first = Command::new(env!("CARGO_BIN_EXE_hexrobust"))
        .args(&args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lock = base.join(".r.hexrobust-lock");
    let started = std::time::Instant::now();
    while !lock.exists() {
        assert!(
            started.elapsed().as_secs() < 60,
            "the first run never took the lock"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let second = hexrobust(&refs(&small(&out, &[])));
    let status = first.wait().unwrap();
    assert!(status.success(), "the first run completes");
    refused(&second, "another hexrobust run (process");
    assert!(
        stderr(&second).contains(&first.id().to_string()),
        "{}",
        stderr(&second)
    );
    assert_whole(&out);
    assert_eq!(read_json(&out.join("summary.json"))["instances"], 400);
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn an_unusable_out_is_refused_before_the_simulation() {
    let base = temp_dir("unusable");
    std::fs::create_dir_all(&base).unwrap();
    let file = base.join("a-file");
    std::fs::write(&file, "x").unwrap();
    for (out, needle) in [
        (file.clone(), "not a directory"),
        (file.join("below"), "cannot create"),
        (base.join("n".repeat(240)), "bytes long"),
        // not writable even by root
        (
            PathBuf::from("/proc/hexrobust-cannot-write-here"),
            "/proc/hexrobust-cannot-write-here",
        ),
    ] {
        for study in [
            "studies/paper.toml",
            "studies/robustness.toml",
            "studies/gain_margin.toml",
        ] {
            let o = hexrobust(&[
                "run",
                study,
                "--duration-s",
                "0.02",
                "--backend",
                "cpu",
                "--out",
                out.to_str().unwrap(),
            ]);
            refused(&o, needle);
            assert!(
                stdout(&o).is_empty(),
                "nothing computed or printed: {}",
                stdout(&o)
            );
        }
    }
    assert_eq!(std::fs::read(&file).unwrap(), b"x");
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn trace_replaces_only_a_trace_and_leaves_no_temporary_file() {
    let base = temp_dir("trace");
    std::fs::create_dir_all(&base).unwrap();
    let out = base.join("t.csv");
    let args = |out: &Path| {
        vec![
            "trace".to_string(),
            "studies/paper.toml".into(),
            "--controller".into(),
            "smc".into(),
            "--set".into(),
            "trajectory.hold_end_s=0.1".into(),
            "--out".into(),
            out.display().to_string(),
        ]
    };
    for _ in 0..2 {
        let o = hexrobust(&refs(&args(&out)));
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let names: Vec<String> = std::fs::read_dir(&base)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec!["t.csv".to_string()]);
    let mine = base.join("mine.csv");
    std::fs::write(&mine, "a,b\n1,2\n").unwrap();
    refused(&hexrobust(&refs(&args(&mine))), "not written by hexrobust");
    assert_eq!(std::fs::read(&mine).unwrap(), b"a,b\n1,2\n");
    refused(&hexrobust(&refs(&args(&base))), "directory");
    let _ = std::fs::remove_dir_all(&base);
}

/// Shards are checked before merging: an edited row, an edited seed, a row cut off, a
/// shard given twice or missing; each named with the right shard and instance.
#[test]
fn merge_refuses_edited_cut_duplicated_and_missing_shards() {
    let base = temp_dir("merge-checks");
    let shards: Vec<PathBuf> = (0..3).map(|k| base.join(format!("s{k}"))).collect();
    for (k, d) in shards.iter().enumerate() {
        let mut args = small(d, &["--shard", &format!("{k}/3")]);
        args[3] = "9".into();
        let o = hexrobust(&refs(&args));
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let merged = base.join("merged");
    let merge = |dirs: &[&PathBuf]| {
        let mut v = vec!["merge".to_string()];
        v.extend(dirs.iter().map(|d| d.display().to_string()));
        v.extend(["--out".to_string(), merged.display().to_string()]);
        hexrobust(&refs(&v))
    };
    let all: Vec<&PathBuf> = shards.iter().collect();
    let o = merge(&all);
    assert!(o.status.success(), "{}", stderr(&o));
    // given twice, and missing
    refused(
        &merge(&[&shards[0], &shards[1], &shards[1], &shards[2]]),
        "shard 1/3 is given twice",
    );
    refused(
        &merge(&[&shards[0], &shards[2]]),
        "shard 1/3 (instances 3..6) missing",
    );
    // an edited metric value
    let csv = shards[1].join("instances.csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut cells: Vec<String> = lines[1].split(',').map(String::from).collect();
    let last_metric = cells.len() - 6;
    cells[last_metric] = "0.123".into();
    lines[1] = cells.join(",");
    std::fs::write(&csv, lines.join("\n") + "\n").unwrap();
    refused(&merge(&all), "s1/instances.csv: edited or cut after shard 1/3");
    // cut at a row boundary: a pi row without its smc row
    let cut: Vec<&str> = text.lines().take(text.lines().count() - 1).collect();
    std::fs::write(&csv, cut.join("\n") + "\n").unwrap();
    refused(&merge(&all), "edited or cut");
    std::fs::write(&csv, &text).unwrap();
    // the same edited seed in every shard.json
    for d in &shards {
        let p = d.join("shard.json");
        let mut m = read_json(&p);
        m["seed"] = serde_json::json!(m["seed"].as_u64().unwrap() + 1);
        std::fs::write(&p, serde_json::to_string_pretty(&m).unwrap()).unwrap();
    }
    refused(&merge(&all), "edited after the shard was written");
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn a_closed_stdout_ends_the_printing_quietly() {
    for args in [
        vec!["bound", "studies/switching_gain.toml"],
        vec!["ik", "--pose", "0,0,480,0,0,0"],
        vec!["validate", "studies/paper.toml"],
        vec!["devices"],
        vec!["--help"],
    ] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_hexrobust"))
            .args(&args)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take()); // the reader is gone, as after `| head -0`
        let o = child.wait_with_output().unwrap();
        assert_eq!(o.status.code(), Some(0), "{args:?}: {}", stderr(&o));
        assert!(!stderr(&o).contains("panicked"), "{args:?}: {}", stderr(&o));
    }
}

#[test]
fn flags_out_of_range_are_refused_naming_the_flag() {
    for (args, needle) in [
        (
            vec!["run", "studies/robustness.toml", "--instances", "-1"],
            "--instances",
        ),
        (
            vec!["run", "studies/paper.toml", "--instances", "4294967296"],
            "--instances",
        ),
        (
            vec!["run", "studies/robustness.toml", "--shard", "-1/4"],
            "--shard -1/4",
        ),
        (vec!["run", "studies/robustness.toml", "--seed", "-3"], "--seed"),
        (
            vec!["run", "studies/paper.toml", "--duration-s", "-1"],
            "--duration-s -1",
        ),
        (
            vec!["run", "studies/paper.toml", "--duration-s", "inf"],
            "--duration-s inf",
        ),
        (
            vec!["run", "studies/paper.toml", "--duration-s", "NaN"],
            "--duration-s NaN",
        ),
        (
            vec!["run", "studies/paper.toml", "--duration-s", "1e300"],
            "longer than the study's path",
        ),
        (
            vec!["run", "studies/paper.toml", "--duration-s", "0.0001"],
            "at least one control step",
        ),
        (
            vec!["run", "studies/robustness.toml", "--spread", "0.1"],
            "--spread",
        ),
        (
            vec![
                "run",
                "studies/paper.toml",
                "--instances",
                "2",
                "--spread",
                "-0.5",
            ],
            "--spread -0.5",
        ),
        (
            vec!["bound", "studies/switching_gain.toml", "--epsilon-n", "NaN"],
            "--epsilon-n NaN",
        ),
        (
            vec!["bound", "studies/switching_gain.toml", "--epsilon-n", "-1"],
            "--epsilon-n -1",
        ),
        (vec!["bench", "--seconds", "NaN"], "--seconds NaN"),
        (vec!["bench", "--seconds", "-2"], "--seconds -2"),
        (vec!["fk", "--lengths", "-1,450,450,450,450,450"], "--lengths"),
        (vec!["ik", "--pose", "0,0,1e400,0,0,0"], "--pose"),
    ] {
        let o = hexrobust(&args);
        refused(&o, needle);
        assert!(
            !stderr(&o).contains("unexpected argument"),
            "{args:?}: {}",
            stderr(&o)
        );
    }
}

#[test]
fn bound_takes_the_studys_epsilon() {
    let json = |extra: &[&str]| {
        let mut a = vec!["bound", "studies/switching_gain.toml", "--json"];
        a.extend(extra);
        let o = hexrobust(&a);
        assert!(o.status.success(), "{}", stderr(&o));
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()
    };
    let study_eps: f64 = std::fs::read_to_string("studies/switching_gain.toml")
        .unwrap()
        .lines()
        .find_map(|l| l.trim().strip_prefix("epsilon_n = "))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
        .expect("the study gives epsilon_n");
    assert_eq!(json(&[])["epsilon_n"], study_eps);
    assert_eq!(json(&["--epsilon-n", "0.75"])["epsilon_n"], 0.75);
}

#[test]
fn the_cpu_notice_prints_once_and_the_vulkan_loader_stays_quiet() {
    let base = temp_dir("notice");
    let o = Command::new(env!("CARGO_BIN_EXE_hexrobust"))
        .args([
            "run",
            "studies/paper.toml",
            "--instances",
            "3",
            "--duration-s",
            "0.02",
            "--out",
        ])
        .arg(base.join("r"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env_remove("XDG_RUNTIME_DIR")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    // the CPU notice at most once (the study's range notices are lines of their own)
    assert!(e.lines().filter(|l| l.starts_with("notice:")).count() <= 1, "{e}");
    assert!(!e.contains("XDG_RUNTIME_DIR"), "{e}");
    let o = Command::new(env!("CARGO_BIN_EXE_hexrobust"))
        .args(["devices"])
        .env("XDG_RUNTIME_DIR", "/nonexistent-runtime-dir")
        .output()
        .unwrap();
    assert!(!stderr(&o).contains("XDG_RUNTIME_DIR"), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&base);
}

/// A full disk, as a 64 KiB tmpfs (mounted where the tests run as root; skipped, and
/// said so, where they cannot mount): the error names the file, nothing is left.
#[test]
fn a_full_disk_is_an_error_naming_the_file() {
    let base = temp_dir("full");
    std::fs::create_dir_all(&base).unwrap();
    let mounted = mount_tmpfs(&base, "64k");
    if !mounted {
        eprintln!("SKIPPED a_full_disk_is_an_error_naming_the_file: cannot mount a tmpfs here (needs root)");
        return;
    }
    let out = base.join("t.csv");
    let o = hexrobust(&[
        "trace",
        "studies/paper.toml",
        "--controller",
        "pi",
        "--out",
        out.to_str().unwrap(),
    ]);
    let e = stderr(&o);
    assert_eq!(code(&o), Some(1), "{e}");
    assert!(
        e.contains(out.to_str().unwrap()) && e.contains("No space left"),
        "{e}"
    );
    let o = hexrobust(&[
        "run",
        "studies/paper.toml",
        "--out",
        base.join("r").to_str().unwrap(),
    ]);
    let e = stderr(&o);
    assert_eq!(code(&o), Some(1), "{e}");
    assert_eq!(e.matches("No space left").count(), 1, "said once: {e}");
    let left = std::fs::read_dir(&base).unwrap().count();
    let _ = Command::new("umount").arg(&base).status();
    assert_eq!(left, 0, "nothing left on the full disk");
    let _ = std::fs::remove_dir_all(&base);
}

/// Each broken fixture is refused by `validate` and `run` alike, naming its field.
#[test]
fn every_invalid_fixture_is_refused_naming_its_field() {
    for (file, field) in [
        ("nan_threshold", "montecarlo.spec[0].below"),
        ("infinite_stroke", "geometry.stroke_max_mm"),
        ("huge_control_rate", "simulation.control_rate_hz"),
        ("long_hold", "trajectory.hold_end_s"),
        ("huge_sweep_axis", "sweep.\"controllers.smc.eta\".steps"),
        ("duplicate_spec_name", "montecarlo.spec[2].name"),
        ("study_name_path", "study.name"),
        ("coincident_joints", "geometry.theta_base_deg"),
        ("empty_truncation_window", "uncertainty.payload.mass_kg.truncate"),
        ("negative_mass", "actuator.mass_kg"),
        ("breakaway_below_coulomb", "uncertainty.friction.breakaway_n"),
    ] {
        let path = format!("studies/invalid/{file}.toml");
        for cmd in ["validate", "run"] {
            let o = hexrobust(&[cmd, &path]);
            refused(&o, &format!("error: {path}: "));
            refused(&o, &format!("field `{field}`"));
        }
    }
}

/// The report kept in the repository carries its manifest, so the README's first
/// command on a fresh clone replaces it rather than refusing it as foreign files.
#[test]
fn the_committed_paper_report_can_be_rewritten_in_place() {
    let base = temp_dir("committed");
    let out = base.join("paper");
    std::fs::create_dir_all(out.join("figures")).unwrap();
    for rel in snapshot(Path::new("reports/paper")).keys() {
        std::fs::copy(Path::new("reports/paper").join(rel), out.join(rel)).unwrap();
    }
    let o = hexrobust(&[
        "run",
        "studies/paper.toml",
        "--duration-s",
        "0.5",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_whole(&out);
    let _ = std::fs::remove_dir_all(&base);
}

/// `--out .`: the working directory is written in place, never swapped for another
/// directory (the shell that ran the command would be left in a deleted one).
#[cfg(unix)]
#[test]
fn the_working_directory_keeps_its_identity() {
    use std::os::unix::fs::MetadataExt;
    let base = temp_dir("cwd");
    std::fs::create_dir_all(&base).unwrap();
    let study = std::fs::canonicalize("studies/paper.toml").unwrap();
    let ino = std::fs::metadata(&base).unwrap().ino();
    for _ in 0..2 {
        let o = Command::new(env!("CARGO_BIN_EXE_hexrobust"))
            .args([
                "run",
                study.to_str().unwrap(),
                "--duration-s",
                "0.05",
                "--out",
                ".",
            ])
            .current_dir(&base)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
    }
    assert_eq!(std::fs::metadata(&base).unwrap().ino(), ino, "the same directory");
    assert_whole(&base);
    let _ = std::fs::remove_dir_all(&base);
}

/// The PI's firmware keys are checked like every gain: `validate` and `run` refuse a
/// word that is not an anti-windup (listing those that are), a negative deadband or
/// leak and an output deadband of full duty, each by its field with its fix, exit 2.
#[test]
fn the_pi_firmware_keys_are_refused_naming_field_and_fix() {
    let path = "studies/invalid/pi_firmware_form.toml";
    for cmd in ["validate", "run"] {
        let o = hexrobust(&[cmd, path]);
        refused_with(
            &o,
            &[
                &format!("error: {path}: "),
                "field `controllers.pi.anti_windup`: \"back_calculation\" is not one of \"clamp\" or \"conditional\" or \"none\" (fix: give the anti-windup",
                "field `controllers.pi.integrator_deadband_mm`: -0.1 must not be negative (fix: give 0 or a positive value)",
                "field `controllers.pi.integral_leak_per_s`: -0.5 must not be negative (fix: give 0 or a positive value)",
                "field `controllers.pi.output_deadband`: 1 is not a fraction of full duty in [0, 1) (fix: give 0 (none) or a fraction below 1",
            ],
        );
    }
}

/// The drive's elements and the initial condition out of range are refused by
/// `validate` and `run` with exit code 2, naming the file, the field and the fix; in
/// range, a short run with all of them succeeds.
#[test]
fn bad_drive_elements_and_initial_offsets_are_refused_naming_field_and_fix() {
    let base = temp_dir("drive");
    std::fs::create_dir_all(&base).unwrap();
    let paper = std::fs::read_to_string("studies/paper.toml").unwrap();
    let cases = [
        (
            "electrical_time_constant_ms = -1.0",
            "actuator.electrical_time_constant_ms",
            "give the motor's L/R in ms, 0 or more",
        ),
        ("pwm_deadband = 1.0", "actuator.pwm_deadband", "in [0, 1)"),
        ("backlash_mm = -0.1", "actuator.backlash_mm", "0 or more"),
    ];
    for (n, (line, field, fix)) in cases.iter().enumerate() {
        let file = base.join(format!("bad{n}.toml"));
        std::fs::write(
            &file,
            paper.replacen("[actuator]", &format!("[actuator]\n{line}"), 1),
        )
        .unwrap();
        let path = file.to_str().unwrap();
        for args in [
            vec!["validate", path],
            vec!["run", path, "--duration-s", "0.05", "--backend", "cpu"],
        ] {
            let o = hexrobust(&args);
            super::refused_with(
                &o,
                &[&format!("error: {path}: "), &format!("field `{field}`"), fix],
            );
        }
    }
    let o = hexrobust(&[
        "validate",
        "studies/paper.toml",
        "--set",
        "initial.pose_offset_mm=[0.0, 0.0, 80.0]",
    ]);
    super::refused_with(&o, &["field `initial.pose_offset_mm[2]`", "fix: "]);
    let good = base.join("good.toml");
    let text = paper.replacen(
        "[actuator]",
        "[actuator]\npwm_deadband = 0.05\nelectrical_time_constant_ms = 1.0\nbacklash_mm = 0.2",
        1,
    );
    std::fs::write(&good, text).unwrap();
    let out = base.join("report");
    let o = hexrobust(&[
        "run",
        good.to_str().unwrap(),
        "--duration-s",
        "0.05",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&base);
}

/// A switching-gain study's start that the bound cannot cover, or that names no side,
/// is refused before any work, naming the field and the fix.
#[test]
fn an_impossible_switching_gain_start_is_refused_naming_the_field() {
    let dir = temp_dir("switching_start");
    std::fs::create_dir_all(&dir).unwrap();
    let root = env!("CARGO_MANIFEST_DIR");
    let study = |name: &str, body: &str| {
        let p = dir.join(format!("{name}.toml"));
        std::fs::write(
            &p,
            format!("extends = \"{root}/studies/switching_gain.toml\"\n{body}"),
        )
        .unwrap();
        hexrobust(&["validate", p.to_str().unwrap()])
    };
    refused_with(
        &study("sideways", "[switching_gain]\nstart_sign = \"sideways\"\n"),
        &["switching_gain.start_sign", "sideways", "alternate"],
    );
    refused_with(
        &study(
            "negative_speed",
            "[switching_gain]\ninitial_velocity_error_mm_s = -20.0\n",
        ),
        &[
            "switching_gain.initial_velocity_error_mm_s",
            "-20 mm/s is negative",
            "switching_gain.start_sign",
        ],
    );
    refused_with(
        &study(
            "offset",
            "[initial]\nleg_offsets_mm = [0.0, 0.5, 0.0, 0.0, 0.0, 0.0]\n",
        ),
        &[
            "initial",
            "leg 2 0.500 mm off its set-point",
            "its own start set only",
            "switching_gain.initial_offset_stroke_fraction",
        ],
    );
    refused_with(
        &study(
            "drawn_offset",
            "[uncertainty.initial]\nleg_offset_mm = { range = [-0.5, 0.5] }\n",
        ),
        &[
            "uncertainty.initial.leg_offset_mm",
            "its own start set only",
            "switching_gain.initial_offset_stroke_fraction",
        ],
    );
    for sign in ["alternate", "random", "positive", "negative"] {
        let o = study(sign, &format!("[switching_gain]\nstart_sign = \"{sign}\"\n"));
        assert!(o.status.success(), "{sign}: {}", stderr(&o));
    }
    refused_with(
        &study(
            "offset_too_far",
            "[switching_gain]\ninitial_offset_stroke_fraction = 0.25\n",
        ),
        &["switching_gain.initial_offset_stroke_fraction", "0.25", "from 0"],
    );
    let _ = std::fs::remove_dir_all(&dir);
}
