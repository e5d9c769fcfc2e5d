//! What a user reads when something is wrong: a failed write to standard output or to
//! a full disk is an error with exit code 1; wrong input is refused with exit code 2,
//! its message naming the file, the line or field, and the fix.

use super::{hexrobust, mount_tmpfs, refused_with, stderr, temp_dir};
use std::path::Path;
use std::process::{Command, Output, Stdio};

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
    let mounted = mount_tmpfs(dir, "64k");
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

#[test]
fn a_set_value_is_one_toml_value_and_its_key_plain_dotted() {
    for (set, needles) in [
        (
            "actuator.mass_kg=5\n[x]\ny = 1",
            &[
                "--set `actuator.mass_kg=",
                "spans more than one line",
                "fix: give exactly one TOML value",
            ][..],
        ),
        ("actuator.mass_kg=5 # 6", &["a `#` starts a comment", "fix:"][..]),
        ("actuator.mass_kg=5, 6", &["is not one TOML value", "fix:"][..]),
        ("actuator.mass_kg=", &["no value after `=`"][..]),
        (
            "actuator..mass_kg=5",
            &["--set `actuator..mass_kg`: segment 2 of the key is empty", "fix:"][..],
        ),
        ("\"actuator\".mass_kg=5", &["a quote", "fix:"][..]),
        ("=5", &["the key before `=` is empty"][..]),
        ("actuator=5", &["is a table, not a value", "actuator.mass_kg"][..]),
        (
            "actuator.mas_kg=5",
            &["no field `actuator.mas_kg`", "mass_kg"][..],
        ),
    ] {
        let o = hexrobust(&["validate", "studies/paper.toml", "--set", set]);
        refused_with(&o, needles);
        assert!(
            stderr(&o).starts_with("error: studies/paper.toml: --set `"),
            "{}",
            stderr(&o)
        );
    }
    // a bare word is still read as a string, a quoted one as written
    let o = hexrobust(&[
        "validate",
        "studies/paper.toml",
        "--set",
        "controllers.smc.switching=sign",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn a_toml_error_says_its_cause_on_the_first_line() {
    let dir = temp_dir("toml-first-line");
    std::fs::create_dir_all(&dir).unwrap();
    let paper = std::fs::read_to_string("studies/paper.toml").unwrap();
    let first = |name: &str, text: &str| -> String {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        let o = hexrobust(&["validate", p.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        stderr(&o).lines().next().unwrap().to_string()
    };
    let l = first(
        "unknown.toml",
        &paper.replacen("mass_kg = 5.0", "mas_kg = 5.0", 1),
    );
    assert!(
        l.contains("unknown.toml: line ")
            && l.contains("unknown field `mas_kg`, expected one of `mass_kg`")
            && l.contains("(fix: "),
        "{l}"
    );
    let l = first(
        "type.toml",
        &paper.replacen("substeps = 2", "substeps = \"two\"", 1),
    );
    assert!(l.contains("expected a whole number (fix: "), "{l}");
    let l = first("missing.toml", "[study]\nname = \"x\"\n");
    for key in ["`geometry`", "`actuator`", "`controllers`", "`focus`"] {
        assert!(l.contains(key), "{key}: {l}");
    }
    // a bad value in a merged study names its field and the allowed values
    let robustness = std::fs::read_to_string("studies/robustness.toml").unwrap();
    std::fs::copy("studies/paper.toml", dir.join("paper.toml")).unwrap();
    let l = first(
        "sampler.toml",
        &robustness.replacen("sampler = \"latin_hypercube\"", "sampler = \"latinx\"", 1),
    );
    assert!(
        l.contains("field `montecarlo.sampler`: unknown variant `latinx`, expected one of `random`, `latin_hypercube`, `sobol` (fix: give one of those values)"),
        "{l}"
    );
    let _ = std::fs::remove_dir_all(dir);
}

/// A copy of `studies/own_path.toml` in `dir` whose pose CSV is `csv`.
fn own_path_with(dir: &Path, csv: &str) -> String {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::copy("studies/own_path.toml", dir.join("own_path.toml")).unwrap();
    std::fs::write(dir.join("own_path.csv"), csv).unwrap();
    dir.join("own_path.toml").to_str().unwrap().to_string()
}

#[test]
fn a_pose_csv_takes_a_byte_order_mark_and_names_invisible_characters_and_tiny_steps() {
    let dir = temp_dir("pose-csv");
    let text = std::fs::read_to_string("studies/own_path.csv").unwrap();
    // Excel's "CSV UTF-8": a byte-order mark and CRLF line endings
    let study = own_path_with(&dir, &format!("\u{feff}{}", text.replace('\n', "\r\n")));
    let o = hexrobust(&["validate", &study]);
    assert!(o.status.success(), "{}", stderr(&o));
    let header = "t_s,x_mm,y_mm,z_mm,alpha_deg,beta_deg,gamma_deg";
    for (csv, needles) in [
        (
            format!("{header}\n0,0,0,470,0,0,0\n1e-320,0,0,470,0,0,0\n1,0,0,470,0,0,0\n"),
            &[
                "own_path.csv: line 3: t_s = 1e-320 is only 1e-320 s after",
                "at least 1e-6 s apart",
                "fix: ",
            ][..],
        ),
        (
            format!("{header}\r0,0,0,470,0,0,0\r1,0,0,470,0,0,0\r"),
            &[
                "own_path.csv: line 1: column `gamma_deg\\r0",
                "carriage return (CR)",
                "line endings",
            ][..],
        ),
        (
            format!(
                "{}\n0,0,0,470,0,0,0\n1,0,0,470,0,0,0\n",
                header.replace("x_mm", "x\u{a0}mm")
            ),
            &[
                "column `x\\u{a0}mm` holds a non-breaking space",
                "retype the column's name",
            ][..],
        ),
        (
            format!(
                "{}\n0,0,0,470,0,0,0\n1,0,0,470,0,0,0\n",
                header.replace("t_s,", "t_s,\u{feff}")
            ),
            &["byte-order mark"][..],
        ),
    ] {
        let study = own_path_with(&dir, &csv);
        let o = hexrobust(&["validate", &study]);
        refused_with(&o, needles);
        assert!(stderr(&o).contains("field `trajectory.csv`"), "{}", stderr(&o));
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_joint_that_is_no_number_or_joints_on_a_line_are_named_on_their_own_field() {
    let o = hexrobust(&[
        "validate",
        "studies/own_path.toml",
        "--set",
        "geometry.base_joints_mm=[[122.1, nan, 0.0], [65.0, 178.5, 0.0], [-181.1, 29.0, 3.0], [-187.1, -33.0, 0.0], [65.0, -178.5, 0.0], [122.1, -145.5, 0.0]]",
    ]);
    refused_with(
        &o,
        &["field `geometry.base_joints_mm[0][1]`: NaN is not a finite number"],
    );
    assert!(!stderr(&o).contains("apart"), "{}", stderr(&o));
    let o = hexrobust(&[
        "validate",
        "studies/own_path.toml",
        "--set",
        "geometry.base_joints_mm=[[0.0, 0.0, 0.0], [40.0, 0.0, 0.0], [80.0, 0.0, 0.0], [120.0, 0.0, 0.0], [160.0, 0.0, 0.0], [200.0, 0.0, 0.0]]",
    ]);
    refused_with(
        &o,
        &[
            "field `geometry.base_joints_mm`: the six base joints lie on one line",
            "fix: spread the base joints",
        ],
    );
    assert!(!stderr(&o).contains("platform_joints_mm"), "{}", stderr(&o));
}

#[test]
fn a_design_file_refuses_bad_column_names_and_outputs_beyond_what_the_statistics_hold() {
    let dir = temp_dir("design-names");
    std::fs::create_dir_all(&dir).unwrap();
    let good = "matrix,x1,g[1],g[2],y:out\nA,0.1,0.2,0.3,1\nAB:x1,0.9,0.2,0.3,2\nAB:g,0.1,0.8,0.7,3\nB,0.9,0.8,0.7,4\n\
                A,0.4,0.5,0.6,1\nAB:x1,0.6,0.5,0.6,5\nAB:g,0.4,0.1,0.2,3\nB,0.6,0.1,0.2,2\n";
    let run = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        (hexrobust(&["sensitivity", "--design", p.to_str().unwrap()]), p)
    };
    // Excel's byte-order mark and CRLF line endings are read as the plain file
    let (o, _) = run("bom.csv", &format!("\u{feff}{}", good.replace('\n', "\r\n")));
    assert!(o.status.success(), "{}", stderr(&o));
    let add = |col: &str, v: &str| {
        good.lines()
            .enumerate()
            .map(|(i, l)| format!("{l},{}\n", if i == 0 { col } else { v }))
            .collect::<String>()
    };
    for (name, text, needles) in [
        (
            "two_outputs.csv",
            add("y:out", "1"),
            &[
                "line 1, column 6: output column `y:out` appears twice (also column 5)",
                "fix:",
            ][..],
        ),
        (
            "empty_output.csv",
            add("y:", "1"),
            &[
                "line 1, column 6: output column `y:` has no name after `y:`",
                "fix: name it",
            ][..],
        ),
        (
            "blank_output.csv",
            add("y:  ", "1"),
            &["line 1, column 6", "has no name", "fix:"][..],
        ),
        (
            "two_inputs.csv",
            good.replacen("g[2]", "g[1]", 1),
            &["line 1, column 4: input column `g[1]` appears twice (also column 3)"][..],
        ),
        (
            "two_matrices.csv",
            add("matrix", "A"),
            &["line 1, column 6: the matrix column `matrix` appears twice"][..],
        ),
        (
            "blank_name.csv",
            add("   ", "1"),
            &["line 1, column 6: the column has no name", "fix:"][..],
        ),
        (
            "zero_width.csv",
            good.replacen("x1", "x1\u{200b}", 1),
            &[
                "line 1, column 2: column `x1\\u{200b}` holds a zero-width character (U+200B)",
                "fix: retype",
            ][..],
        ),
        (
            "stray.csv",
            good.replacen("g[2]", "h", 1),
            &["input column `h` belongs to no factor"][..],
        ),
        (
            "huge.csv",
            good.replacen(",1\n", ",1e308\n", 1),
            &[
                "line 2, column `y:out`: `1e308` is beyond ±1e150",
                "fix: give the output in a larger unit",
            ][..],
        ),
        (
            "infinite.csv",
            good.replacen(",1\n", ",inf\n", 1),
            &["line 2, column `y:out`: `inf` is not a finite number"][..],
        ),
    ] {
        let (o, p) = run(name, &text);
        refused_with(&o, needles);
        assert!(
            stderr(&o).contains(&format!("{}: line", p.display())),
            "{name}: {}",
            stderr(&o)
        );
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn rare_and_worst_name_their_settings_as_the_flags_are_typed() {
    let o = hexrobust(&[
        "rare",
        "studies/robustness.toml",
        "--per-level",
        "3",
        "--p0",
        "0.1",
        "--backend",
        "cpu",
    ]);
    refused_with(&o, &["--per-level 3 with --p0 0.1"]);
    assert!(!stderr(&o).contains("per_level"), "{}", stderr(&o));
    let o = hexrobust(&[
        "rare",
        "studies/robustness.toml",
        "--p0",
        "0.7",
        "--backend",
        "cpu",
    ]);
    refused_with(&o, &["--p0 0.7:"]);
    let o = hexrobust(&[
        "rare",
        "studies/robustness.toml",
        "--max-levels",
        "0",
        "--backend",
        "cpu",
    ]);
    refused_with(&o, &["--max-levels 0: give at least 1"]);
    let o = hexrobust(&[
        "worst",
        "studies/robustness.toml",
        "--population",
        "2",
        "--backend",
        "cpu",
    ]);
    refused_with(&o, &["--population 2:"]);
}

#[test]
fn worst_against_a_run_of_another_study_duration_or_seed_is_refused_naming_the_difference() {
    let base = temp_dir("against");
    let run = base.join("run");
    let o = hexrobust(&[
        "run",
        "studies/robustness.toml",
        "--instances",
        "4",
        "--duration-s",
        "0.05",
        "--backend",
        "cpu",
        "--out",
        run.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let paper = base.join("paper");
    let o = hexrobust(&[
        "run",
        "studies/paper.toml",
        "--duration-s",
        "0.05",
        "--backend",
        "cpu",
        "--out",
        paper.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = base.join("worst");
    let worst = |against: &Path, extra: &[&str]| {
        let mut a = vec![
            "worst",
            "studies/robustness.toml",
            "--population",
            "4",
            "--generations",
            "1",
            "--backend",
            "cpu",
            "--out",
            out.to_str().unwrap(),
            "--against",
            against.to_str().unwrap(),
        ];
        a.extend(extra);
        hexrobust(&a)
    };
    let against = format!("--against {}: ", run.display());
    let o = worst(&run, &["--duration-s", "0.1"]);
    refused_with(
        &o,
        &[
            &against,
            "its run lasted 0.05 s of the path, the search 0.1 s",
            "fix: give the search --duration-s 0.05",
        ],
    );
    let o = worst(&paper, &["--duration-s", "0.05"]);
    refused_with(&o, &["is a run of study `paper`, not of `robustness`", "fix:"]);
    let o = worst(&run, &["--duration-s", "0.05", "--set", "montecarlo.seed=9"]);
    refused_with(
        &o,
        &[
            &against,
            "its run used seed 7, the search's study has seed 9",
            "fix: give the search --set montecarlo.seed=7",
        ],
    );
    let o = worst(&run, &["--duration-s", "0.05", "--set", "actuator.mass_kg=6.0"]);
    refused_with(
        &o,
        &[
            &against,
            "another version of study `robustness`",
            "SHA-256",
            "fix:",
        ],
    );
    let o = worst(&base.join("nowhere"), &["--duration-s", "0.05"]);
    refused_with(&o, &["summary.json", "fix:"]);
    assert!(!out.exists(), "nothing is written for a refused --against");
    // the same run, flags matching: the search runs
    let o = worst(&run, &["--duration-s", "0.05"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(base);
}

#[test]
fn instances_csv_with_an_invisible_header_character_is_named() {
    let base = temp_dir("against-header");
    let run = base.join("run");
    let o = hexrobust(&[
        "run",
        "studies/robustness.toml",
        "--instances",
        "4",
        "--duration-s",
        "0.05",
        "--backend",
        "cpu",
        "--out",
        run.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = run.join("instances.csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    let (head, rest) = text.split_once('\n').unwrap();
    std::fs::write(&csv, format!("{}\u{a0}\n{rest}", head)).unwrap();
    let o = hexrobust(&[
        "worst",
        "studies/robustness.toml",
        "--duration-s",
        "0.05",
        "--backend",
        "cpu",
        "--out",
        base.join("w").to_str().unwrap(),
        "--against",
        run.to_str().unwrap(),
    ]);
    refused_with(
        &o,
        &[
            "instances.csv: line 1: column `diverged\\u{a0}` holds a non-breaking space",
            "fix: retype",
        ],
    );
    let _ = std::fs::remove_dir_all(base);
}

#[test]
fn init_into_a_directory_that_does_not_exist_is_refused_naming_it() {
    let dir = temp_dir("init-nowhere");
    let f = dir.join("missing").join("rig.toml");
    let o = hexrobust(&["init", f.to_str().unwrap()]);
    refused_with(&o, &[f.to_str().unwrap(), "does not exist", "create it first"]);
    assert!(!dir.exists());
}

/// A disk that fills while the report's figures are written: the error names the file
/// and says "No space left on device" in words, never a library's debug text.
#[test]
fn a_full_disk_while_writing_figures_names_the_file_in_words() {
    let base = temp_dir("figures-full");
    std::fs::create_dir_all(&base).unwrap();
    for size in ["200k", "400k", "800k"] {
        let mounted = mount_tmpfs(&base, size);
        if !mounted {
            eprintln!("SKIPPED a_full_disk_while_writing_figures_names_the_file_in_words: cannot mount a tmpfs here (needs root)");
            return;
        }
        let out = base.join("r");
        let o = hexrobust(&[
            "run",
            "studies/paper.toml",
            "--duration-s",
            "0.5",
            "--backend",
            "cpu",
            "--out",
            out.to_str().unwrap(),
        ]);
        let left = std::fs::read_dir(&base).unwrap().count();
        let _ = Command::new("umount").arg(&base).status();
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{size}: {e}");
        assert!(
            e.contains("No space left on device") && e.contains(base.to_str().unwrap()),
            "{size}: {e}"
        );
        for debug in ["IoError(", "ImageError(", "Custom {", "Os {", "kind:"] {
            assert!(!e.contains(debug), "{size}: debug text `{debug}` in: {e}");
        }
        assert_eq!(left, 0, "{size}: nothing left on the full disk");
    }
    let _ = std::fs::remove_dir_all(&base);
}
