//! Runs the real `hexrobust` binary against the fixtures in `studies/`.
//!
//! - this file: the commands and their reports;
//! - `safety`: what no input may do (lose a file, crash, leave a half report);
//! - `planted`: links, FIFOs, forged journals and locks planted where the writer works;
//! - `memory`: every count within the memory budget, every input a regular file;
//! - `mutations`: valid studies mutated at random, each refused cleanly or run;
//! - `baseline`: the recorded numbers of every study kind, unchanged;
//! - `contract`: the conventions of every file a run writes, its schemas and its
//!   dictionary.

mod baseline;
mod calibrate;
mod contract;
#[cfg(target_os = "linux")]
mod memory;
mod messages;
mod mutations;
#[cfg(unix)]
mod planted;
mod safety;
mod screw;
mod search;
mod sensitivity;
mod switching_boxes;
mod verdict;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The time every run's `created_utc` is fixed to, so that the files of two runs of
/// one study are byte for byte the same.
const SOURCE_DATE_EPOCH: &str = "1766050200";

fn hexrobust(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hexrobust"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("SOURCE_DATE_EPOCH", SOURCE_DATE_EPOCH)
        .output()
        .expect("the binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}
fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Refused as bad input: exit code 2, no panic and no allocator abort, the message
/// holding every one of `needles`.
fn refused_with(o: &Output, needles: &[&str]) {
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
    assert!(!e.contains("panicked") && !e.contains("memory allocation"), "{e}");
}

/// Mounts a tmpfs of `size` (`64k`, say) on `dir`: a disk that fills. False where the
/// tests cannot mount (not root), and the caller then skips, saying so.
#[cfg(unix)]
fn mount_tmpfs(dir: &Path, size: &str) -> bool {
    Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
        .arg(dir)
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// [`refused_with`] one needle.
fn refused(o: &Output, needle: &str) {
    refused_with(o, &[needle]);
}

/// Entries beside `out` that a run leaves while it works (staging, moved-aside, lock).
fn leftovers(out: &Path) -> Vec<String> {
    let name = out.file_name().unwrap().to_string_lossy().into_owned();
    let mut v: Vec<String> = std::fs::read_dir(out.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&format!(".{name}.hexrobust-")))
        .collect();
    v.sort();
    v
}

/// A FIFO at `path` (no writer ever opens it: a reader that blocks would hang).
#[cfg(unix)]
fn mkfifo(path: &Path) {
    let ok = Command::new("mkfifo")
        .arg(path)
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(ok, "mkfifo {}", path.display());
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hexrobust-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn rejected(study: &str) -> String {
    let o = hexrobust(&["validate", study]);
    assert!(
        !o.status.success(),
        "{study} should be rejected; stdout: {}",
        stdout(&o)
    );
    let e = stderr(&o);
    assert!(
        e.starts_with(&format!("error: {study}: ")),
        "the message names the file: {e}"
    );
    e
}

#[test]
fn rejected_study_files_say_file_field_and_fix() {
    let e = rejected("studies/invalid/unknown_key.toml");
    assert!(
        e.contains("unknown field `mas_kg`") && e.contains("line 39"),
        "{e}"
    );
    let e = rejected("studies/invalid/negative_mass.toml");
    assert!(
        e.contains("field `actuator.mass_kg`: -40 must be greater than 0 (fix: give a positive value)"),
        "{e}"
    );
    let e = rejected("studies/invalid/platform_larger_than_base.toml");
    assert!(
        e.contains("field `geometry.r_platform_mm`: 190 mm is not smaller than r_base_mm = 170 mm"),
        "{e}"
    );
    let e = rejected("studies/invalid/wrong_type.toml");
    assert!(e.contains("invalid type") && e.contains("substeps"), "{e}");
    let e = rejected("studies/invalid/unreachable_pose.toml");
    assert!(
        e.contains("the trajectory cannot be followed: at t = ") && e.contains("outside the stroke"),
        "{e}"
    );
    let e = rejected("studies/invalid/breakaway_below_coulomb.toml");
    assert!(
        e.contains("field `uncertainty.friction.breakaway_n`: the breakaway_n range [5, 8] N reaches below the top of the coulomb_n range [4, 6] N")
            && e.contains("(fix: raise breakaway_n's range to start at 6 N or more"),
        "{e}"
    );
    let e = rejected("studies/invalid/foreign_controller_gain.toml");
    for want in [
        "field `controllers.pi.eta`: is not a key of the pi law (fix: a pi controller takes p_per_mm, i_per_mm_s, anti_windup, integrator_deadband_mm, integral_leak_per_s, output_deadband)",
        "field `controllers.fast.law`: is missing, and the name is not a law's",
        "field `controllers.stw.k2_per_s`: is missing",
    ] {
        assert!(e.contains(want), "{want}: {e}");
    }
    let o = hexrobust(&["validate", "studies/no_such_study.toml"]);
    assert!(
        stderr(&o).contains("studies/no_such_study.toml: cannot read the study file"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn ik_prints_a_table_and_json_and_fk_inverts_it() {
    let o = hexrobust(&["ik", "--pose", "10,-5,490,2,-1,3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let t = stdout(&o);
    assert!(
        t.contains("length (mm)") && t.lines().filter(|l| l.starts_with('l')).count() >= 6,
        "{t}"
    );
    let o = hexrobust(&["ik", "--pose", "10,-5,490,2,-1,3", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let l: Vec<String> = v["lengths_mm"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| format!("{:.12}", x.as_f64().unwrap()))
        .collect();
    assert_eq!(v["within_stroke"], true);
    let o = hexrobust(&["fk", "--lengths", &l.join(","), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let p: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    for (k, want) in [
        ("x_mm", 10.0),
        ("y_mm", -5.0),
        ("z_mm", 490.0),
        ("alpha_deg", 2.0),
        ("beta_deg", -1.0),
        ("gamma_deg", 3.0),
    ] {
        let got = p["pose"][k].as_f64().unwrap();
        assert!((got - want).abs() < 1e-6, "{k}: {got} vs {want}");
    }
    let o = hexrobust(&["fk", "--lengths", &l.join(",")]);
    assert!(stdout(&o).contains("converged in"), "{}", stdout(&o));
}

#[test]
fn unreachable_pose_and_lengths_are_errors() {
    let o = hexrobust(&["ik", "--pose", "0,0,700,0,0,0"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("the pose is unreachable: leg 1 would be"),
        "{}",
        stderr(&o)
    );
    let o = hexrobust(&["fk", "--lengths", "450,450,450,450,450,700"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("leg 6 would be 700.000 mm, outside the stroke"),
        "{}",
        stderr(&o)
    );
    let o = hexrobust(&["ik", "--pose", "0,0,490"]);
    assert!(
        stderr(&o).contains("expected 6 comma-separated numbers, got 3"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn set_overrides_a_value_and_rejects_a_misspelt_key() {
    let out = temp_dir("set");
    let csv = out.with_extension("csv");
    let o = hexrobust(&[
        "trace",
        "studies/paper.toml",
        "--controller",
        "smc",
        "--out",
        csv.to_str().unwrap(),
        "--set",
        "controllers.smc.switching=\"sign\"",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = hexrobust(&[
        "trace",
        "studies/paper.toml",
        "--controller",
        "smc",
        "--out",
        csv.to_str().unwrap(),
        "--set",
        "controllers.smc.etta=0.5",
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("field `controllers.smc.etta`: is not a key of the smc law")
            && stderr(&o).contains("eta, phi_mm_s"),
        "{}",
        stderr(&o)
    );
    let _ = std::fs::remove_file(csv);
}

#[test]
fn trace_writes_the_full_time_series() {
    let csv = temp_dir("trace").with_extension("csv");
    let o = hexrobust(&[
        "trace",
        "studies/paper.toml",
        "--controller",
        "pi",
        "--out",
        csv.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    for col in [
        "t_s",
        "l_d_leg1_mm",
        "e_leg6_mm",
        "duty_leg3_1",
        "power_leg1_w",
        "s_leg1_mm_s",
        "pose_z_mm",
        "pose_d_gamma_deg",
    ] {
        assert!(header.contains(&col), "missing column {col}");
    }
    let rows: Vec<&str> = lines.collect();
    // the forces on the leg and its true velocity: the weight pushes every leg
    // shorter; the disturbance stays within its amplitude (0.43 N) and reaches it
    // (0.5 Hz over a path of more than 10 s); the true velocity is the derivative of
    // the true length (its backward difference over one step, to within the change
    // of velocity in 1 ms)
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("no column {name}"))
    };
    let (l1, v1, load1, d1) = (
        col("l_leg1_mm"),
        col("v_leg1_mm_s"),
        col("load_leg1_n"),
        col("disturbance_leg1_n"),
    );
    let num = |r: &str, c: usize| -> f64 { r.split(',').nth(c).unwrap().parse().unwrap() };
    assert!(
        rows.iter().all(|r| num(r, load1) < 0.0),
        "the payload pushes leg 1 shorter"
    );
    let d_max = rows.iter().map(|r| num(r, d1).abs()).fold(0.0, f64::max);
    assert!(
        d_max <= 0.43 + 1e-9 && d_max > 0.41,
        "max |disturbance| {d_max} N"
    );
    let worst = rows
        .windows(2)
        .map(|w| {
            let fd = (num(w[1], l1) - num(w[0], l1)) / 1e-3;
            (fd - num(w[1], v1)).abs() - (num(w[1], v1) - num(w[0], v1)).abs()
        })
        .fold(f64::MIN, f64::max);
    assert!(
        worst < 0.01,
        "backward difference of l1 against v1: {worst} mm/s beyond the step's change"
    );
    // 1 kHz over the whole path: one row per control step, t = 0 to the end
    let last_t: f64 = rows.last().unwrap().split(',').next().unwrap().parse().unwrap();
    assert!(last_t > 10.0, "the path lasts {last_t} s");
    assert_eq!(rows.len(), (last_t / 1e-3).round() as usize + 1);
    assert!(rows.iter().all(|r| r.split(',').count() == header.len()));
    let _ = std::fs::remove_file(csv);
}

/// The main job: the paper's study writes its whole report, prints the comparison
/// table, and lands near the paper's headline figures (the calibration's targets).
#[test]
fn run_writes_the_report_and_reproduces_the_headline_figures() {
    let out = temp_dir("run");
    let o = hexrobust(&["run", "studies/paper.toml", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = stdout(&o);
    assert!(table.contains("PI") && table.contains("SMC"), "{table}");
    for f in ["summary.json", "report.html"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    // the paper study's values outside their documented ranges are said beside the
    // targets, not passed off as a physically consistent model
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        html.contains("<b>Not a physically consistent model.</b>")
            && html.contains("lie outside their documented physical ranges")
            && !html.contains("Every value is inside its documented physical range"),
        "the paper page's targets section"
    );
    for fig in [
        "fig7a_trajectory",
        "fig7b_leg_setpoints",
        "fig8a_leg_errors_pi",
        "fig8b_leg_errors_smc",
        "fig8c_pose_errors_pi",
        "fig8d_pose_errors_smc",
        "fig9_accumulated_error",
        "fig10_power",
    ] {
        for ext in ["png", "svg"] {
            let p = out.join("figures").join(format!("{fig}.{ext}"));
            assert!(
                std::fs::metadata(&p).map(|m| m.len() > 1000).unwrap_or(false),
                "{} missing or empty",
                p.display()
            );
        }
    }
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["study"], "paper");
    for k in [
        "r_base_mm",
        "r_platform_mm",
        "theta_base_deg",
        "theta_platform_deg",
        "home_height_mm",
        "stroke_min_mm",
        "stroke_max_mm",
    ] {
        assert!(s["geometry"][k].is_number(), "geometry.{k}");
    }
    let m = |c: &str, k: &str| {
        s["controllers"][c][k]
            .as_f64()
            .unwrap_or_else(|| panic!("controllers.{c}.{k}"))
    };
    for c in ["pi", "smc"] {
        for k in [
            "mean_abs_error_sum_mm",
            "peak_leg_error_mm",
            "mean_power_w",
            "focus_yield_fraction",
        ] {
            m(c, k);
        }
        assert!(s["controllers"][c]["chattering"].is_object());
        for k in ["x_mm", "y_mm", "z_mm", "alpha_deg", "beta_deg", "gamma_deg"] {
            assert!(s["controllers"][c]["max_pose_error"][k].is_number());
        }
    }
    let within = |sim: f64, paper: f64, tol: f64| (sim - paper).abs() <= tol * paper.abs();
    let (e_pi, e_smc) = (
        m("pi", "mean_abs_error_sum_mm"),
        m("smc", "mean_abs_error_sum_mm"),
    );
    // the paper study as it stands (a screw that can exist, the platform started off
    // its first pose): PI 3.49 mm, SMC 1.15 mm (measured); the SMC is 47 % above the
    // paper's 0.78 mm, a miss the report states, so the check is that the figures
    // stay where they were measured, not that they meet the paper
    assert!(
        within(e_pi, 3.488, 0.02) && within(e_smc, 1.148, 0.02),
        "errors {e_pi} / {e_smc}"
    );
    assert!(e_pi / e_smc > 2.0, "ratio {}", e_pi / e_smc);
    // the SMC draws a little more power than the PI (paper: 9.62 against 9.41 W); the
    // PI within the paper's 10 %, the SMC 20 % above it (measured 10.29 and 11.54 W)
    let (p_pi, p_smc) = (m("pi", "mean_power_w"), m("smc", "mean_power_w"));
    assert!(
        p_smc > p_pi && within(p_pi, 10.288, 0.02) && within(p_smc, 11.537, 0.02),
        "powers {p_pi} / {p_smc}"
    );
    // the SMC keeps every leg within the paper's 0.5 mm while the set-points move (a
    // target below); over the whole run its peak is the platform's initial offset, the
    // 1.5 mm of `[initial]` that is 1.489 mm on each leg at t = 0, and the PI's peak is
    // more than twice that (measured 3.63 mm). The PI's peak near 2 mm and the SMC's
    // mean with the initial offset are targets the calibration misses (docs/model.md,
    // "What the calibration meets"), and summary.json says so beside those it meets
    let (peak_pi, peak_smc) = (m("pi", "peak_leg_error_mm"), m("smc", "peak_leg_error_mm"));
    assert!(
        (peak_smc - 1.489).abs() < 1e-3 && peak_pi > 2.0 * peak_smc,
        "peaks {peak_pi} / {peak_smc}"
    );
    let met = |target: &str| {
        s["calibration"]["targets"]
            .as_array()
            .expect("summary.json has calibration.targets")
            .iter()
            .find(|t| t["target"] == target)
            .unwrap_or_else(|| panic!("no calibration target {target:?}"))["met"]
            .as_bool()
            .unwrap()
    };
    // as measured on the paper study as it stands: 5 of 10 (the report states the rest)
    for target in [
        "PI upper error near +2 mm",
        "SMC mean accumulated error",
        "SMC mean power",
        "Accumulated error over every hold (no motion asked for)",
        "SMC within 0.5 mm on every leg while the set-points move",
    ] {
        assert!(!met(target), "{target}");
    }
    for target in [
        "PI mean accumulated error",
        "PI mean power",
        "Accumulated error over the first hold (constant set-point)",
        "PI upper error (shortfall, set-point minus length) larger than its lower",
        "PI lower error near −1.5 mm",
    ] {
        assert!(met(target), "{target}");
    }
    let _ = std::fs::remove_dir_all(out);
}

/// A study may name any number of controllers: the super-twisting study runs PI, the
/// paper's SMC and a super-twisting SMC side by side; the report, the table and
/// summary.json cover all three, and the paper's figures are compared only with its
/// own two controllers. A command naming a controller the study lacks is refused
/// with the names it has.
#[test]
fn a_study_with_three_named_controllers_reports_each() {
    let out = temp_dir("three");
    let o = hexrobust(&[
        "run",
        "studies/super_twisting.toml",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = stdout(&o);
    assert!(
        table.contains("PI paper")
            && table.contains("SMC paper")
            && table.contains("stw (super-twisting SMC) sim"),
        "{table}"
    );
    assert!(!table.contains("stw (super-twisting SMC) paper"), "{table}");
    let s = read_json(&out.join("summary.json"));
    let names: Vec<&String> = s["controllers"].as_object().unwrap().keys().collect();
    assert_eq!(names.len(), 3, "{names:?}");
    let e = |c: &str| s["controllers"][c]["mean_abs_error_sum_mm"].as_f64().unwrap();
    // the same surface and equivalent control as the SMC: it tracks as well, far
    // better than PI, and reports its sliding variable
    assert!(
        e("stw") < 1.5 * e("smc") && e("stw") < 0.5 * e("pi"),
        "{} {} {}",
        e("pi"),
        e("smc"),
        e("stw")
    );
    assert!(s["controllers"]["stw"]["sliding"]["rms_s_mm_s"].is_number());
    assert!(s["controllers"]["pi"]["sliding"].is_null());
    let compared: Vec<&str> = s["comparison"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["controller"].as_str().unwrap())
        .collect();
    assert!(compared.contains(&"pi") && compared.contains(&"smc") && compared.contains(&"pi/smc"));
    assert!(!compared.contains(&"stw"), "{compared:?}");
    for fig in [
        "fig8_leg_errors_stw",
        "fig8_pose_errors_stw",
        "fig8a_leg_errors_pi",
        "fig8b_leg_errors_smc",
    ] {
        assert!(out.join("figures").join(format!("{fig}.png")).is_file(), "{fig}");
    }
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("Super-twisting sliding mode") && html.contains("k₁ = 0.1 duty per √(m/s)"));

    let csv = temp_dir("trace-stw").with_extension("csv");
    let o = hexrobust(&[
        "trace",
        "studies/super_twisting.toml",
        "--controller",
        "stw",
        "--out",
        csv.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = hexrobust(&[
        "trace",
        "studies/paper.toml",
        "--controller",
        "stw",
        "--out",
        csv.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("no controller `stw`") && stderr(&o).contains("pi (pi), smc (smc)"),
        "{}",
        stderr(&o)
    );
    let o = hexrobust(&["bound", "studies/super_twisting.toml", "--controller", "stw"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("is super_twisting, not smc"),
        "{}",
        stderr(&o)
    );
    let _ = std::fs::remove_file(csv);
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn the_report_directory_is_not_left_half_written_on_failure() {
    // The parent of the output is a regular file: nothing can be created there.
    let blocker = temp_dir("blocker");
    std::fs::write(&blocker, b"not a directory").unwrap();
    let out = Path::new(&blocker).join("report");
    let o = hexrobust(&["run", "studies/paper.toml", "--out", out.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(!out.exists());
    let _ = std::fs::remove_file(blocker);
}

fn hexrobust_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_hexrobust"));
    c.args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("SOURCE_DATE_EPOCH", SOURCE_DATE_EPOCH);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("the binary runs")
}

fn gpu_required() -> bool {
    std::env::var("HEXROBUST_REQUIRE_GPU").as_deref() == Ok("1")
}

/// Says that a GPU test skipped, past the test harness's capture of `eprintln!` (the
/// line shows in a plain `cargo test`), and fails instead under HEXROBUST_REQUIRE_GPU=1.
fn skip_without_gpu(test: &str, why: &str) {
    use std::io::Write;
    assert!(!gpu_required(), "{test}: HEXROBUST_REQUIRE_GPU=1 but: {why}");
    let _ = writeln!(
        std::io::stderr().lock(),
        "SKIPPED {test}: no GPU adapter (set HEXROBUST_REQUIRE_GPU=1 to make this a failure): {}",
        why.lines().next().unwrap_or("")
    );
}

/// `--backend gpu` gives the CPU path's summary within the f32-vs-f64 tolerance of
/// the parity tests: 1 % on run averages, 5 % on extremes (see src/gpu/tests.rs).
#[test]
fn gpu_backend_reproduces_the_cpu_summary() {
    let (gpu_out, cpu_out) = (temp_dir("gpu"), temp_dir("cpu"));
    let o = hexrobust(&[
        "run",
        "studies/paper.toml",
        "--backend",
        "gpu",
        "--out",
        gpu_out.to_str().unwrap(),
    ]);
    if !o.status.success() {
        skip_without_gpu("gpu_backend_reproduces_the_cpu_summary", &stderr(&o));
        return;
    }
    assert!(stdout(&o).contains("backend: gpu: "), "{}", stdout(&o));
    let o = hexrobust(&[
        "run",
        "studies/paper.toml",
        "--backend",
        "cpu",
        "--out",
        cpu_out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let read = |d: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(d.join("summary.json")).unwrap()).unwrap()
    };
    let (g, c) = (read(&gpu_out), read(&cpu_out));
    assert!(g["engine"].as_str().unwrap().starts_with("gpu: "));
    for ctrl in ["pi", "smc"] {
        for (k, tol) in [
            ("mean_abs_error_sum_mm", 0.01),
            ("mean_power_w", 0.01),
            ("focus_yield_fraction", 0.01),
            ("peak_leg_error_mm", 0.05),
        ] {
            let (x, y) = (
                g["controllers"][ctrl][k].as_f64().unwrap(),
                c["controllers"][ctrl][k].as_f64().unwrap(),
            );
            assert!((x - y).abs() <= tol * y.abs(), "{ctrl}.{k}: gpu {x} cpu {y}");
        }
    }
    let _ = std::fs::remove_dir_all(&gpu_out);
    let _ = std::fs::remove_dir_all(&cpu_out);

    // The super-twisting controller on the GPU, end to end. The shader is bit-identical
    // with the f32 CPU kernel (the probe and conformance tests); against the f64
    // reference the CPU backend uses here it agrees only loosely, because its
    // integrator switches on sgn(s) every sample: once one sensor count flips, the f32
    // and f64 runs take different (equally valid) paths. Measured on this study: mean
    // error 3.4 %, power 0.4 %, peak error 17 %; the tolerances allow about twice that.
    for args in [["--backend", "gpu"], ["--backend", "cpu"]] {
        let out = if args[1] == "gpu" { &gpu_out } else { &cpu_out };
        let o = hexrobust(&[
            "run",
            "studies/super_twisting.toml",
            args[0],
            args[1],
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let (g, c) = (read(&gpu_out), read(&cpu_out));
    for (k, tol) in [
        ("mean_abs_error_sum_mm", 0.08),
        ("mean_power_w", 0.01),
        ("focus_yield_fraction", 0.01),
        ("peak_leg_error_mm", 0.35),
    ] {
        let (x, y) = (
            g["controllers"]["stw"][k].as_f64().unwrap(),
            c["controllers"]["stw"][k].as_f64().unwrap(),
        );
        assert!((x - y).abs() <= tol * y.abs(), "stw.{k}: gpu {x} cpu {y}");
    }
    let _ = std::fs::remove_dir_all(gpu_out);
    let _ = std::fs::remove_dir_all(cpu_out);
}

/// With no Vulkan driver (the loader pointed at a driver file that does not exist),
/// `auto` says so in one line and runs on the CPU; `gpu` refuses with the fix.
#[test]
fn without_an_adapter_auto_falls_back_and_gpu_refuses() {
    let out = temp_dir("noadapter");
    let env = [
        ("VK_DRIVER_FILES", "/nonexistent/icd.json"),
        ("VK_ICD_FILENAMES", "/nonexistent/icd.json"),
    ];
    let o = hexrobust_env(
        &["run", "studies/paper.toml", "--out", out.to_str().unwrap()],
        &env,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let notices = stderr(&o).lines().filter(|l| l.starts_with("notice:")).count();
    assert_eq!(notices, 1, "one notice line: {}", stderr(&o));
    assert!(
        stderr(&o).contains("notice: running on the CPU: no GPU adapter found"),
        "{}",
        stderr(&o)
    );
    assert!(stdout(&o).contains("backend: cpu (f64)"), "{}", stdout(&o));
    let o = hexrobust_env(
        &[
            "run",
            "studies/paper.toml",
            "--backend",
            "gpu",
            "--out",
            out.to_str().unwrap(),
        ],
        &env,
    );
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("install a Vulkan driver") && stderr(&o).contains("--backend cpu"),
        "{}",
        stderr(&o)
    );
    let o = hexrobust_env(&["devices"], &env);
    assert!(stdout(&o).contains("no GPU adapters found"), "{}", stdout(&o));
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn many_instances_give_the_same_statistics_on_every_backend() {
    let args = |backend: &'static str, out: &Path| -> Vec<String> {
        [
            "run",
            "studies/paper.toml",
            "--instances",
            "300",
            "--spread",
            "0.2",
            "--duration-s",
            "0.5",
            "--backend",
            backend,
            "--out",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([out.to_str().unwrap().to_string()])
        .collect()
    };
    let mut summaries = Vec::new();
    for backend in ["cpu", "gpu"] {
        let out = temp_dir(&format!("many-{backend}"));
        let a = args(backend, &out);
        let o = hexrobust(&a.iter().map(String::as_str).collect::<Vec<_>>());
        if !o.status.success() {
            assert!(backend == "gpu", "{backend}: {}", stderr(&o));
            skip_without_gpu(
                "many_instances_give_the_same_statistics_on_every_backend (gpu)",
                &stderr(&o),
            );
            continue;
        }
        assert!(
            stdout(&o).contains("300 instances over 0.500 s"),
            "{}",
            stdout(&o)
        );
        let s: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
        summaries.push(s);
        let _ = std::fs::remove_dir_all(out);
    }
    let agg =
        |s: &serde_json::Value, c: &str| s["controllers"][c]["aggregate"]["mean_abs_error_sum_mm"].clone();
    if summaries.len() == 2 {
        // lavapipe is bit-identical to the CPU f32 kernel; other GPUs are compared by the parity tests
        for c in ["pi", "smc"] {
            let (x, y) = (
                agg(&summaries[0], c)["mean"].as_f64().unwrap(),
                agg(&summaries[1], c)["mean"].as_f64().unwrap(),
            );
            assert!((x - y).abs() <= 1e-6 * y, "{c}: cpu {x} gpu {y}");
        }
    }
    assert_eq!(summaries[0]["controllers"]["pi"]["aggregate"]["instances"], 300);
    let o = hexrobust(&["run", "studies/paper.toml", "--instances", "0"]);
    assert!(
        stderr(&o).contains("invalid value '0' for '--instances") && stderr(&o).contains("from 1"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn bench_reports_throughput_as_a_table_and_as_json() {
    let o = hexrobust(&["bench", "--seconds", "0.05", "--cpu-only", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let report: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let rows = report["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 4, "single-threaded and all cores, PI and SMC");
    for r in rows {
        let rate = r["actuator_steps_per_s"].as_f64().unwrap();
        assert!(rate > 0.0);
        assert!(r["backend"].as_str().unwrap().starts_with("cpu (f32, "));
        // the flops are counted, the peak measured, the share their ratio
        let flops = r["flops_per_actuator_step"].as_f64().unwrap();
        let peak = r["peak_flops_per_s"].as_f64().unwrap();
        assert!(flops > 100.0 && peak > 1e8, "{r}");
        let share = r["share_of_peak"].as_f64().unwrap();
        assert!(
            (share - rate * flops / peak).abs() <= 1e-9 * share && share < 1.0,
            "{r}"
        );
    }
    // where each controller's step spends its flops: the parts add up to the row's count
    for p in report["profiles"].as_array().unwrap() {
        let total = p["flops_per_actuator_step"].as_f64().unwrap();
        let parts: f64 = p["by_phase"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f["flops_per_actuator_step"].as_f64().unwrap())
            .sum();
        assert!((parts - total).abs() <= 1e-9 * total, "{p}");
        let events = p["event_substep_fraction"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&events), "{p}");
    }
    // the CPU target, judged from the row it names; no GPU timed, so no GPU target
    let targets = report["targets"].as_array().unwrap();
    assert_eq!(targets.len(), 1, "{targets:?}");
    let t = &targets[0];
    let smc = rows
        .iter()
        .filter(|r| r["controller"] == "smc")
        .max_by_key(|r| r["threads"].as_u64().unwrap())
        .unwrap();
    let (measured, required) = (
        t["measured_actuator_steps_per_s"].as_f64().unwrap(),
        t["required_actuator_steps_per_s"].as_f64().unwrap(),
    );
    assert_eq!(measured, smc["actuator_steps_per_s"].as_f64().unwrap());
    assert_eq!(t["met"].as_bool().unwrap(), measured >= required, "{t}");
    let need = required * smc["flops_per_actuator_step"].as_f64().unwrap()
        / smc["peak_flops_per_s"].as_f64().unwrap();
    assert!(
        (t["required_share_of_peak"].as_f64().unwrap() - need).abs() <= 1e-9 * need,
        "{t}"
    );
    assert!(!t["reason"].as_str().unwrap().is_empty());
    let table = hexrobust(&["bench", "--seconds", "0.05", "--profile", "cpu"]);
    assert!(table.status.success(), "{}", stderr(&table));
    for part in [
        "of peak",
        "where an actuator-step's flops go",
        "targets:",
        "plant_events",
    ] {
        assert!(stdout(&table).contains(part), "{part}: {}", stdout(&table));
    }
    assert!(
        stderr(&table).contains("hardware-GPU target was not measured"),
        "{}",
        stderr(&table)
    );
    let both = hexrobust(&["bench", "--cpu-only", "--profile", "gpu"]);
    assert_eq!(both.status.code(), Some(2), "{}", stderr(&both));
}

fn run_ok(args: &[&str]) -> Output {
    let o = hexrobust(args);
    assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    o
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).unwrap()
}

/// The entry of the controller named `name` in a Monte Carlo summary's `controllers`.
fn controller<'a>(summary: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    summary["controllers"]
        .as_array()
        .expect("controllers is a list")
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("no controller {name} in the summary"))
}

/// The robustness study writes its whole report, and its statistics agree with an
/// independent computation from `instances.csv` (plain two-pass sums, sorting, and the
/// closed form of the zero-failure Clopper–Pearson bound).
#[test]
fn robustness_report_statistics_agree_with_instances_csv() {
    let out = temp_dir("robust");
    let o = run_ok(&[
        "run",
        "studies/robustness.toml",
        "--instances",
        "60",
        "--duration-s",
        "1.5",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        stdout(&o).contains("robustness: 60 instances × PI and SMC"),
        "{}",
        stdout(&o)
    );
    for f in ["instances.csv", "summary.json", "report.html"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert!(std::fs::read_dir(out.join("figures")).unwrap().count() >= 10);
    let s = read_json(&out.join("summary.json"));
    let mut rdr = csv::Reader::from_path(out.join("instances.csv")).unwrap();
    let header: Vec<String> = rdr.headers().unwrap().iter().map(String::from).collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name}"))
    };
    let rows: Vec<csv::StringRecord> = rdr.records().map(|r| r.unwrap()).collect();
    assert_eq!(
        rows.len(),
        60 * 2,
        "one row per instance (60) and controller (PI, SMC)"
    );
    let (e, focus, ctrl) = (
        col("mean_abs_error_sum_mm"),
        col("fails_out_of_focus"),
        col("controller"),
    );
    let mut per = std::collections::BTreeMap::new();
    for c in ["pi", "smc"] {
        let xs: Vec<f64> = rows
            .iter()
            .filter(|r| &r[ctrl] == c)
            .map(|r| r[e].parse().unwrap())
            .collect();
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let sd = (xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1.0)).sqrt();
        let mut sorted = xs.clone();
        sorted.sort_by(f64::total_cmp);
        let h = (n - 1.0) * 0.5; // type-7 median
        let p50 = sorted[h.floor() as usize]
            + (h - h.floor()) * (sorted[h.ceil() as usize] - sorted[h.floor() as usize]);
        let m = &controller(&s, c)["metrics"]["mean_abs_error_sum_mm"];
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1e-300);
        assert!(
            close(m["mean"].as_f64().unwrap(), mean),
            "{c} mean {} vs {mean}",
            m["mean"]
        );
        assert!(close(m["sd"].as_f64().unwrap(), sd), "{c} sd {} vs {sd}", m["sd"]);
        assert_eq!(m["min"].as_f64().unwrap(), sorted[0]);
        assert_eq!(m["max"].as_f64().unwrap(), sorted[sorted.len() - 1]);
        let q50 = m["quantiles"]
            .as_array()
            .unwrap()
            .iter()
            .find(|q| q["p"] == 0.5)
            .unwrap();
        assert!(close(q50["value"].as_f64().unwrap(), p50), "{c} p50");
        let k = rows
            .iter()
            .filter(|r| &r[ctrl] == c && &r[focus] == "true")
            .count() as u64;
        let f = &controller(&s, c)["failures"][0];
        assert_eq!(f["failures"].as_u64().unwrap(), k, "{c} out-of-focus count");
        if k == 0 {
            let upper = 1.0 - 0.025f64.powf(1.0 / 60.0);
            assert!(
                (f["ci95"][1].as_f64().unwrap() - upper).abs() < 1e-12,
                "{c} zero-failure bound"
            );
            assert_eq!(f["ci95"][0].as_f64().unwrap(), 0.0);
        }
        per.insert(c, xs);
    }
    let wins = per["pi"].iter().zip(&per["smc"]).filter(|(p, q)| q < p).count() as u64;
    let cmp = &s["comparisons"][0];
    assert_eq!((cmp["a"].as_str(), cmp["b"].as_str()), (Some("pi"), Some("smc")));
    assert_eq!(cmp["b_win_rate"]["wins"].as_u64().unwrap(), wins);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("data:image/png;base64,"));
    let _ = std::fs::remove_dir_all(out);
}

/// A study with uncertain friction and disturbance phases drawn per mirror pair
/// (`tests/fixtures/uncertain_friction.toml`) runs on the CPU: `instances.csv` has a
/// column per leg, pair or shared value of each new parameter, every value inside its
/// range and the one the sampler draws for the instance, and every leg keeps its
/// breakaway friction above its Coulomb friction, and every leg's efficiencies are
/// those of its drawn screw: a pair that validates, in the screw relations' closed form.
#[test]
fn uncertain_friction_and_paired_phases_are_sampled_into_instances_csv() {
    let out = temp_dir("uncertain-friction");
    let fixture = "tests/fixtures/uncertain_friction.toml";
    let o = run_ok(&[
        "run",
        fixture,
        "--instances",
        "5",
        "--duration-s",
        "1",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        stdout(&o).contains("uncertain_friction: 5 instances × PI and SMC"),
        "{}",
        stdout(&o)
    );
    let mut rdr = csv::Reader::from_path(out.join("instances.csv")).unwrap();
    let header: Vec<String> = rdr.headers().unwrap().iter().map(String::from).collect();
    let rows: Vec<csv::StringRecord> = rdr.records().map(|r| r.unwrap()).collect();
    assert_eq!(rows.len(), 5 * 2);
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name} in {header:?}"))
    };
    let value = |r: &csv::StringRecord, name: &str| -> f64 { r[col(name)].parse().unwrap() };
    let legs: Vec<String> = (1..=6).map(|l| format!("_leg{l}")).collect();
    let pairs: Vec<String> = (1..=3).map(|p| format!("_pair{p}")).collect();
    let shared = vec![String::new()];
    // the column: stem, the leg or pair, then the unit
    for ((stem, unit), suffixes, lo, hi) in [
        (("friction_coulomb", "_n"), &legs, 4.0, 6.0),
        (("friction_breakaway", "_n"), &legs, 6.0, 9.0),
        (("friction_stribeck_velocity", "_mm_s"), &shared, 1.0, 4.0),
        (("friction_screw_friction_coefficient", "_1"), &legs, 0.1, 0.2),
        (("friction_screw_lead_angle", "_deg"), &shared, 4.0, 6.0),
        (("disturbance_phase", "_deg"), &pairs, 0.0, 360.0),
    ] {
        let name = format!("{stem}{unit}");
        for sfx in suffixes {
            let c = format!("{stem}{sfx}{unit}");
            for r in &rows {
                let v = value(r, &c);
                assert!(
                    (lo..=hi).contains(&v),
                    "instance {}: {c} = {v} outside [{lo}, {hi}]",
                    &r[0]
                );
            }
        }
        // no column of another spread
        for other in [&legs, &pairs, &shared] {
            if other != suffixes {
                assert!(
                    !header.contains(&format!("{stem}{}{unit}", other[0])),
                    "{name}: {stem}{}{unit}",
                    other[0]
                );
            }
        }
    }
    for r in &rows {
        for l in &legs {
            assert!(
                value(r, &format!("friction_breakaway{l}_n")) >= value(r, &format!("friction_coulomb{l}_n"))
            );
            assert!(value(r, &format!("friction_screw_friction_coefficient{l}_1")) >= 0.0);
        }
    }
    // the values the sampler draws for each instance, the same on its PI and SMC rows
    let study = hexrobust::study::Study::load(Path::new(fixture)).unwrap();
    let mc = study.montecarlo.clone().unwrap();
    let sampler = mc.sampler(5).unwrap();
    let nominal = study.nominal_instance();
    for r in &rows {
        let i: u64 = r[col("instance")].parse().unwrap();
        let (instance, drawn) = mc.instance(&sampler, &nominal, i);
        for (c, v) in mc.csv_columns().iter().zip(&drawn) {
            assert_eq!(r[col(c)], format!("{v:?}"), "instance {i}, {c}");
        }
        // each leg's efficiencies are its drawn screw's (square thread: tan λ / tan(λ +
        // φ), tan(λ − φ) / tan λ), a pair some screw has
        let lam = value(r, "friction_screw_lead_angle_deg").to_radians();
        for (l, leg) in instance.legs.iter().enumerate() {
            let phi = value(r, &format!("friction_screw_friction_coefficient_leg{}_1", l + 1)).atan();
            let f = leg.friction;
            assert!(
                (f.forward_efficiency - lam.tan() / (lam + phi).tan()).abs() < 1e-12,
                "instance {i} leg {l}: {f:?}"
            );
            assert!(
                (f.backdrive_efficiency - (lam - phi).tan() / lam.tan()).abs() < 1e-12,
                "instance {i} leg {l}: {f:?}"
            );
            assert!(f.validate().is_ok(), "instance {i} leg {l}: {f:?}");
        }
        // pair p's phase is the phase of legs p and 7 − p, in radians
        for (p, (a, b)) in [(0, 5), (1, 4), (2, 3)].into_iter().enumerate() {
            let deg = value(r, &format!("disturbance_phase_pair{}_deg", p + 1));
            assert_eq!(instance.legs[a].disturbance_phase_rad, deg.to_radians());
            assert_eq!(instance.legs[b].disturbance_phase_rad, deg.to_radians());
        }
    }
    let s = read_json(&out.join("summary.json"));
    let phase = s["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "disturbance.phase_deg")
        .unwrap();
    assert_eq!(
        (&phase["per_leg"], &phase["per_pair"]),
        (&false.into(), &true.into())
    );
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        html.contains("per mirror pair"),
        "the report says how the phases are drawn"
    );
    let _ = std::fs::remove_dir_all(out);
}

fn as_refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// `--shard K/N` then `merge` gives the unsharded run's report: the same
/// `instances.csv` byte for byte and the same `summary.json` but for the run record.
#[test]
fn four_shards_merged_equal_the_unsharded_run() {
    let whole = temp_dir("whole");
    let base = [
        "run",
        "studies/robustness.toml",
        "--instances",
        "37",
        "--duration-s",
        "0.8",
        "--backend",
        "cpu",
    ];
    let with = |extra: &[&str]| -> Vec<String> { base.iter().chain(extra).map(|s| s.to_string()).collect() };
    run_ok(&as_refs(&with(&["--out", whole.to_str().unwrap()])));
    let shards: Vec<PathBuf> = (0..4).map(|k| temp_dir(&format!("shard{k}"))).collect();
    for (k, d) in shards.iter().enumerate() {
        let o = run_ok(&as_refs(&with(&[
            "--shard",
            &format!("{k}/4"),
            "--out",
            d.to_str().unwrap(),
        ])));
        assert!(stdout(&o).contains(&format!("shard {k}/4")), "{}", stdout(&o));
        assert!(d.join("shard.json").is_file() && d.join("instances.csv").is_file());
    }
    let merged = temp_dir("merged");
    let mut args = vec!["merge".to_string()];
    args.extend(shards.iter().rev().map(|d| d.display().to_string())); // order does not matter
    args.extend(["--out".to_string(), merged.display().to_string()]);
    run_ok(&as_refs(&args));
    assert_eq!(
        std::fs::read(whole.join("instances.csv")).unwrap(),
        std::fs::read(merged.join("instances.csv")).unwrap()
    );
    let (mut a, mut b) = (
        read_json(&whole.join("summary.json")),
        read_json(&merged.join("summary.json")),
    );
    a.as_object_mut().unwrap().remove("run");
    b.as_object_mut().unwrap().remove("run");
    assert_eq!(a, b);
    // a missing shard is an error that names the gap
    let o = hexrobust(&[
        "merge",
        shards[0].to_str().unwrap(),
        shards[2].to_str().unwrap(),
        "--out",
        merged.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("missing"),
        "{}",
        stderr(&o)
    );
    let o = hexrobust(&["run", "studies/robustness.toml", "--shard", "4/4"]);
    assert!(
        stderr(&o).contains("--shard 4/4: K must be below N"),
        "{}",
        stderr(&o)
    );
    for d in shards.iter().chain([&whole, &merged]) {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// A study with a PI under a firmware form (`tests/fixtures/pi_firmware.toml`, the
/// paper study with a third controller) runs it beside the paper's PI: the report's
/// model section describes the form, and over the first 2 s (the first hold and the
/// start of the first move) its run differs from the plain PI's.
#[test]
fn a_pi_with_a_firmware_form_runs_and_is_described() {
    let study = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pi_firmware.toml");
    let out = temp_dir("pi-firmware");
    let o = run_ok(&[
        "run",
        study.to_str().unwrap(),
        "--duration-s",
        "2",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(stdout(&o).contains("Report written"), "{}", stdout(&o));
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    for want in [
        "conditional integration",
        "λ = 0.5 /s",
        "|e_c| &lt; 0.1 mm",
        "|d| &lt; 0.01",
    ] {
        assert!(html.contains(want), "{want} not in the report");
    }
    let s = read_json(&out.join("summary.json"));
    let metric = |name: &str, m: &str| s["controllers"][name][m].as_f64().unwrap();
    for m in ["mean_abs_error_sum_mm", "mean_power_w"] {
        assert!(metric("pi", m) > 0.0, "{m}");
        assert_ne!(metric("pi", m), metric("pi_fw", m), "{m}");
    }
    let _ = std::fs::remove_dir_all(&out);
}

/// A Monte Carlo study of three named controllers (the paper's PI and SMC and a PI
/// with doubled gains, `tests/fixtures/three_controllers.toml`): every instance runs
/// under all three, `instances.csv` keys its rows by name, the summary has the three
/// controllers and the three pairwise comparisons, the report has each controller's
/// figures, and three shards merged give the unsharded report.
#[test]
fn a_study_of_three_controllers_runs_compares_and_merges_them_all() {
    let study = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/three_controllers.toml");
    let base = [
        "run",
        study.to_str().unwrap(),
        "--duration-s",
        "0.5",
        "--backend",
        "cpu",
    ];
    let with = |extra: &[&str]| -> Vec<String> { base.iter().chain(extra).map(|s| s.to_string()).collect() };
    let whole = temp_dir("three-whole");
    let o = run_ok(&as_refs(&with(&["--out", whole.to_str().unwrap()])));
    assert!(
        stdout(&o).contains("three_controllers: 12 instances × PI, SMC and pi_fast (PI)"),
        "{}",
        stdout(&o)
    );
    // instances.csv: three rows per instance, keyed by name, in the study's order
    let mut rdr = csv::Reader::from_path(whole.join("instances.csv")).unwrap();
    let header: Vec<String> = rdr.headers().unwrap().iter().map(String::from).collect();
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let (inst, ctrl, e) = (col("instance"), col("controller"), col("mean_abs_error_sum_mm"));
    let rows: Vec<csv::StringRecord> = rdr.records().map(|r| r.unwrap()).collect();
    assert_eq!(rows.len(), 12 * 3);
    for (j, r) in rows.iter().enumerate() {
        assert_eq!(r[inst].parse::<usize>().unwrap(), j / 3);
        assert_eq!(&r[ctrl], ["pi", "smc", "pi_fast"][j % 3]);
    }
    let error = |name: &str| -> Vec<f64> {
        rows.iter()
            .filter(|r| &r[ctrl] == name)
            .map(|r| r[e].parse().unwrap())
            .collect()
    };
    // the summary: three controllers, every pair compared (b − a, a before b)
    let s = read_json(&whole.join("summary.json"));
    let controllers = s["controllers"].as_array().unwrap();
    let named: Vec<(&str, &str)> = controllers
        .iter()
        .map(|c| (c["name"].as_str().unwrap(), c["law"].as_str().unwrap()))
        .collect();
    assert_eq!(named, [("pi", "pi"), ("smc", "smc"), ("pi_fast", "pi")]);
    let comparisons = s["comparisons"].as_array().unwrap();
    let pairs: Vec<(&str, &str)> = comparisons
        .iter()
        .map(|c| (c["a"].as_str().unwrap(), c["b"].as_str().unwrap()))
        .collect();
    assert_eq!(pairs, [("pi", "smc"), ("pi", "pi_fast"), ("smc", "pi_fast")]);
    for (cmp, (a, b)) in comparisons.iter().zip(pairs) {
        let (xa, xb) = (error(a), error(b));
        let wins = xa.iter().zip(&xb).filter(|(p, q)| q < p).count() as u64;
        assert_eq!(cmp["b_win_rate"]["wins"].as_u64().unwrap(), wins, "{b} over {a}");
        let mean = xa.iter().zip(&xb).map(|(p, q)| q - p).sum::<f64>() / xa.len() as f64;
        let got = cmp["paired_difference_b_minus_a"]["mean_abs_error_sum_mm"]["mean"]
            .as_f64()
            .unwrap();
        assert!(
            (got - mean).abs() <= 1e-12 * mean.abs().max(1e-9),
            "{b} − {a}: {got} vs {mean}"
        );
    }
    for c in ["pi", "smc", "pi_fast"] {
        let mean = error(c).iter().sum::<f64>() / 12.0;
        let got = controller(&s, c)["metrics"]["mean_abs_error_sum_mm"]["mean"]
            .as_f64()
            .unwrap();
        assert!((got - mean).abs() <= 1e-12 * mean, "{c}: {got} vs {mean}");
    }
    // the report: each controller's worst instance, each comparison's paired figures
    let fig = |n: &str| whole.join("figures").join(format!("{n}.png"));
    for n in [
        "worst_pi",
        "worst_smc",
        "worst_pi_fast",
        "paired_mean_abs_error_sum_mm_smc_minus_pi",
        "paired_mean_abs_error_sum_mm_pi_fast_minus_pi",
        "paired_peak_leg_error_mm_pi_fast_minus_smc",
    ] {
        assert!(fig(n).is_file(), "{n}.png missing");
    }
    let html = std::fs::read_to_string(whole.join("report.html")).unwrap();
    for needle in [
        "<h3>pi_fast (PI)</h3>",
        "pi_fast (PI) failures k/n",
        "id=\"win-rate-smc-pi_fast\"",
        "Worst instance under pi_fast (PI)",
    ] {
        assert!(html.contains(needle), "the page lacks {needle:?}");
    }
    // three shards, merged in any order, give the same rows and summary
    let shards: Vec<PathBuf> = (0..3).map(|k| temp_dir(&format!("three-shard{k}"))).collect();
    for (k, d) in shards.iter().enumerate() {
        run_ok(&as_refs(&with(&[
            "--shard",
            &format!("{k}/3"),
            "--out",
            d.to_str().unwrap(),
        ])));
        let text = std::fs::read_to_string(d.join("instances.csv")).unwrap();
        assert_eq!(
            text.lines().count(),
            1 + 4 * 3,
            "shard {k}: 4 instances × 3 controllers"
        );
    }
    let merged = temp_dir("three-merged");
    let mut args = vec!["merge".to_string()];
    args.extend(shards.iter().rev().map(|d| d.display().to_string()));
    args.extend(["--out".to_string(), merged.display().to_string()]);
    run_ok(&as_refs(&args));
    assert_eq!(
        std::fs::read(whole.join("instances.csv")).unwrap(),
        std::fs::read(merged.join("instances.csv")).unwrap()
    );
    let (mut a, mut b) = (s.clone(), read_json(&merged.join("summary.json")));
    a.as_object_mut().unwrap().remove("run");
    b.as_object_mut().unwrap().remove("run");
    assert_eq!(a, b);
    assert!(merged.join("figures/worst_pi_fast.png").is_file());
    for d in shards.iter().chain([&whole, &merged]) {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// A `[sweep]` over two gains runs the Monte Carlo study at every grid point on the
/// same platforms and writes one report per point and the sweep's table.
#[test]
fn a_gain_sweep_runs_every_grid_point() {
    let dir = temp_dir("sweep");
    std::fs::create_dir_all(&dir).unwrap();
    // the robustness study plus a sweep, as a study that extends it
    let robustness = Path::new(env!("CARGO_MANIFEST_DIR")).join("studies/robustness.toml");
    let text = format!(
        "extends = {}\n\n[sweep]\n\"controllers.smc.eta\" = [0.2, 0.6]\n\"controllers.smc.phi_mm_s\" = {{ from = 10.0, to = 40.0, steps = 2, log = true }}\n",
        toml::Value::String(robustness.display().to_string())
    );
    let study = dir.join("sweep.toml");
    std::fs::write(&study, text).unwrap();
    let out = dir.join("out");
    let o = run_ok(&[
        "run",
        study.to_str().unwrap(),
        "--instances",
        "12",
        "--duration-s",
        "0.5",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(stdout(&o).contains("4 sweep points"), "{}", stdout(&o));
    let s = read_json(&out.join("sweep.json"));
    let points = s["points"].as_array().unwrap();
    assert_eq!(points.len(), 4);
    assert_eq!(points[3]["values"]["controllers.smc.eta"], 0.6);
    assert_eq!(points[3]["values"]["controllers.smc.phi_mm_s"], 40.0);
    // typed rows: each controller by name, the comparison naming both
    assert_eq!(points[0]["controllers"][0]["name"], "pi");
    assert_eq!(points[0]["controllers"][1]["name"], "smc");
    assert_eq!(points[0]["comparisons"][0]["a"], "pi");
    assert_eq!(points[0]["comparisons"][0]["b"], "smc");
    assert!(points[0]["comparisons"][0]["b_win_rate"]["rate"].is_number());
    assert_eq!(
        points[2]["controllers"][1]["mean_abs_error_sum_mm"],
        controller(&read_json(&out.join("point-002/summary.json")), "smc")["metrics"]
            ["mean_abs_error_sum_mm"]
    );
    // sweep.csv is long: a row per point and controller
    let table = std::fs::read_to_string(out.join("sweep.csv")).unwrap();
    let header = table.lines().next().unwrap();
    assert!(
        header.starts_with(
            "point,smc_eta_1,smc_phi_mm_s,controller,mean_abs_error_sum_mm,win_rate_vs_pi_fraction,failure_probability_out_of_focus_fraction,"
        ),
        "{header}"
    );
    let rows: Vec<Vec<&str>> = table.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(
        (rows[6][0], rows[6][1], rows[6][2], rows[6][3]),
        ("3", "0.6", "40.0", "pi")
    );
    assert_eq!(rows[6][5], "", "the PI row has no win rate against itself");
    assert_eq!(rows[7][3], "smc");
    assert_eq!(
        rows[7][5].parse::<f64>().unwrap(),
        points[3]["comparisons"][0]["b_win_rate"]["rate"]
            .as_f64()
            .unwrap()
    );
    for k in 0..4 {
        let sub = out.join(format!("point-{k:03}"));
        assert!(sub.join("report.html").is_file() && sub.join("instances.csv").is_file());
        // every point sampled the same platforms: the PI side does not change with SMC gains
        let pi = |k: usize| {
            controller(&read_json(&out.join(format!("point-{k:03}/summary.json"))), "pi")["metrics"]
                ["mean_abs_error_sum_mm"]["mean"]
                .clone()
        };
        assert_eq!(pi(k), pi(0));
    }
    assert_eq!(
        std::fs::read_to_string(out.join("sweep.csv"))
            .unwrap()
            .lines()
            .count(),
        1 + 4 * 2
    );
    let _ = std::fs::remove_dir_all(dir);
}

/// On the paper's study the model of m, b, k and F_max is exact, so |p̃| is the
/// disturbance bound and the friction the controllers do not model, and
/// η_min = (A + F_fr + ε) / F_max = (0.43 + F_fr + 0.5) / 150. The friction allowance
/// is the breakaway force plus the thread's loss on the largest load the screw carries
/// in either direction of power flow, F_fr = F_s + max(1/η_f − 1, 1 − η_b) W = 1.67 +
/// 1.172 W (the paper study's screw, η_f = 0.4604 and η_b = −0.1499: its motor-driving
/// loss, 1.172, is above its load-driving one, 1.150).
/// `margins` prints a row per controller of the paper's study with its margins, and
/// `--json` the same numbers; `--set` reaches it (sgn switching is analysed by its
/// equivalent control alone), and a study that cannot be read exits with 2.
#[test]
fn margins_prints_the_nominal_table_and_its_json() {
    let o = run_ok(&["margins", "studies/paper.toml"]);
    let table = stdout(&o);
    for c in ["pi", "smc"] {
        let row = table
            .lines()
            .find(|l| l.starts_with(&format!("{c} ")))
            .unwrap_or_else(|| panic!("no {c} row: {table}"));
        assert!(row.contains("whole law") && row.contains("stable"), "{row}");
    }
    let o = run_ok(&["margins", "studies/paper.toml", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let rows = v.as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for r in rows {
        assert_eq!(r["stable"], true, "{r}");
        let gm = r["margins"]["gain_margin_db"].as_f64().unwrap();
        assert!(gm > 6.0, "{r}");
        // the printed gain margin is the JSON's, to four significant digits
        let name = r["controller"].as_str().unwrap();
        let row = table
            .lines()
            .find(|l| l.starts_with(&format!("{name} ")))
            .unwrap();
        assert!(row.contains(&format!("{gm:.2} at")), "{row} vs {gm}");
    }
    // every leg at both operating poses, with the payload's reflected mass in kg;
    // a heavier payload (via --set) changes the numbers
    assert!(
        table.contains("m + reflected payload (kg)") && table.contains("weakest"),
        "{table}"
    );
    for r in rows {
        let legs = r["legs"].as_array().unwrap();
        assert_eq!(legs.len(), 12, "{r}");
        for l in legs {
            let (own, refl, eff) = (
                l["actuator_mass_kg"].as_f64().unwrap(),
                l["reflected_mass_kg"].as_f64().unwrap(),
                l["effective_mass_kg"].as_f64().unwrap(),
            );
            assert!(refl > 0.0 && (own + refl - eff).abs() < 1e-12, "{l}");
        }
    }
    let heavy = run_ok(&[
        "margins",
        "studies/paper.toml",
        "--json",
        "--set",
        "payload.mass_kg=6.0",
    ]);
    let h: serde_json::Value = serde_json::from_str(&stdout(&heavy)).unwrap();
    for (a, b) in rows.iter().zip(h.as_array().unwrap()) {
        assert_ne!(a["margins"], b["margins"], "{a} vs {b}");
        let m = |v: &serde_json::Value| v["legs"][0]["reflected_mass_kg"].as_f64().unwrap();
        assert!((m(b) - 2.0 * m(a)).abs() < 1e-9);
    }
    let o = run_ok(&[
        "margins",
        "studies/paper.toml",
        "--set",
        "controllers.smc.switching=\"sign\"",
    ]);
    assert!(stdout(&o).contains("equivalent control only"), "{}", stdout(&o));
    let o = hexrobust(&["margins", "studies/no_such_study.toml"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

#[test]
fn bound_on_the_exact_model_is_disturbance_plus_margin_over_force() {
    let o = run_ok(&["bound", "studies/paper.toml", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let num = |x: &serde_json::Value| x.as_f64().unwrap_or_else(|| panic!("not a number: {x}"));
    let load = num(&v["analysis"]["thread_load_max_n"]);
    let friction = num(&v["analysis"]["friction_uncompensated_n"]);
    assert!(load > 0.0, "{load}");
    let f = hexrobust::study::Study::load(Path::new("studies/paper.toml"))
        .unwrap()
        .friction;
    let c = f.drive_coefficient().max(f.backdrive_coefficient());
    assert!((c - 1.172).abs() < 1e-3 && c == f.drive_coefficient(), "{c}");
    assert!(
        (friction - (1.67 + c * load)).abs() < 1e-9,
        "{friction} N for {load} N"
    );
    // at the worst point: the payload's mismatch, the friction at that point's own
    // thread load (at most the largest), the margin
    let terms = v["bound"]["terms"].as_array().unwrap();
    let force = |name: &str| {
        terms
            .iter()
            .filter(|t| t["term"].as_str().unwrap().starts_with(name))
            .map(|t| num(&t["force_n"]))
            .sum::<f64>()
    };
    let at_point = force("friction");
    let thread = force("friction: thread loss");
    assert!((force("friction: breakaway") - 1.67).abs() < 1e-9);
    assert!(
        thread > 0.0 && thread <= c * load + 1e-9,
        "{thread} vs {}",
        c * load
    );
    assert!((at_point - (1.67 + thread)).abs() < 1e-9 && at_point <= friction + 1e-9);
    let p_tilde = num(&v["bound"]["p_tilde_max_n"]);
    assert!((p_tilde - (0.43 + at_point)).abs() < 1e-9, "{p_tilde}");
    let eta_min = num(&v["bound"]["eta_min"]);
    assert!(
        (eta_min - (0.43 + at_point + 0.5) / 150.0).abs() < 1e-12,
        "{eta_min}"
    );
    // the certified maximum is of the sampled bound: above the enumeration, and close
    let certified = &v["analysis"]["certified"];
    let sampled = num(&v["analysis"]["eta_min_sampled"]);
    let upper = num(&certified["upper"]);
    let tol = if certified["converged"].as_bool().unwrap() {
        1e-5
    } else {
        5e-2
    };
    assert!(
        upper >= sampled && upper <= sampled * (1.0 + tol),
        "{certified} vs {sampled}"
    );
    let o = run_ok(&["bound", "studies/robustness.toml"]);
    assert!(stdout(&o).contains("eta_min = "), "{}", stdout(&o));
}

/// The three gain studies run from the CLI (4 instances per point over the
/// first second of the path, on the CPU) and write their reports whole; the
/// switching-gain summary carries the keys a reader of the verdict needs.
#[test]
fn the_gain_studies_run_and_write_their_reports() {
    let dir = temp_dir("gain-studies");
    for (study, figures) in [
        (
            "switching_gain",
            &[
                "sg_violations",
                "sg_reached",
                "sg_reach_time",
                "sg_p95_error",
                "sg_chattering",
                "sg_power",
                "sg_band_margin",
            ][..],
        ),
        (
            "chattering",
            &["ch_chattering", "ch_error", "ch_power", "ch_sign", "ch_tradeoff"][..],
        ),
        (
            "gain_margin",
            &[
                "gm_p95_error",
                "gm_failure",
                "gm_diverged_or_saturated",
                "gm_tolerance_ranges",
            ][..],
        ),
    ] {
        let out = dir.join(study);
        let o = run_ok(&[
            "run",
            &format!("studies/{study}.toml"),
            "--instances",
            "4",
            "--duration-s",
            "1",
            "--backend",
            "cpu",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(stdout(&o).contains("report: "), "{}", stdout(&o));
        for f in ["summary.json", "points.csv", "instances.csv", "report.html"] {
            assert!(out.join(f).is_file(), "{study}: no {f}");
        }
        for f in figures {
            for ext in ["png", "svg"] {
                let p = out.join("figures").join(format!("{f}.{ext}"));
                assert!(p.is_file(), "{study}: no {}", p.display());
            }
        }
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
        let points = s["points"].as_array().unwrap();
        // the grid the study file asks for, read through the library
        let gs = hexrobust::study::Study::load(Path::new(&format!("studies/{study}.toml")))
            .unwrap()
            .gain_study
            .unwrap();
        use hexrobust::study::gain_study::GainStudy;
        let (tanh, sign) = (
            hexrobust::model::controller::Switching::Tanh,
            hexrobust::model::controller::Switching::Sign,
        );
        let (expected, references) = match &gs {
            // every ratio under each switching function; the PI beside them
            GainStudy::SwitchingGain {
                ratios,
                switching,
                references,
                ..
            } => (ratios.len() * switching.len(), references.len()),
            // the η × φ grid for tanh, η alone for sign (φ plays no part), the
            // super-twisting k₁ × k₂ grid; the PI beside them
            GainStudy::Chattering {
                etas,
                phis_m_s,
                switching,
                super_twisting,
                references,
                ..
            } => (
                etas.len() * phis_m_s.len() * usize::from(switching.contains(&tanh))
                    + etas.len() * usize::from(switching.contains(&sign))
                    + super_twisting.as_ref().map_or(0, |g| g.k1s.len() * g.k2s.len()),
                references.len(),
            ),
            // a scale × scale grid for each controller's pair of gains
            GainStudy::GainMargin {
                scales, controllers, ..
            } => (scales.len() * scales.len() * controllers.len(), 0),
        };
        assert_eq!(points.len(), expected, "{study}: points");
        let refs = s["references"].as_array().map_or(0, |r| r.len());
        assert_eq!(refs, references, "{study}: reference points");
        // the verdict: the page opens with it, and it agrees with the summary's numbers
        let html = std::fs::read_to_string(out.join("report.html")).unwrap();
        let verdict_at = html.find("<section id=\"verdict\"").expect("a verdict box");
        assert!(
            verdict_at < html.find("<h2").unwrap(),
            "{study}: the verdict comes first"
        );
        assert!(
            html.find("<h2 id=\"implementation\">").unwrap() > html.find("Figures</h2>").unwrap(),
            "{study}: the implementation notes are at the end"
        );
        let v = &s["verdict"];
        assert_eq!(v["gate"]["passed"], true, "{study}: no gated spec");
        let spec_rows = v["specs"].as_array().unwrap();
        let n_specs = loaded_specs(study);
        // each spec at each controller's own-gains point, 4 instances each
        assert!(spec_rows.iter().all(|r| r["instances"] == 4), "{study}: {v}");
        assert_eq!(spec_rows.len() % n_specs.max(1), 0, "{study}: {v}");
        if study == "switching_gain" {
            let sg = &v["switching_gain"];
            assert_eq!(sg["eta_min_sampled"], s["eta_min_sampled"]);
            assert_eq!(
                sg["violations_above_bound"], v["above_eta_min_sampled"]["violations"],
                "the tallies stay at the top of the verdict"
            );
            assert_eq!(
                sg["eta_above_eta_min_sampled"],
                sg["eta"].as_f64() > sg["eta_min_sampled"].as_f64()
            );
            assert!(stdout(&o).contains("eta_min (sampled)"), "{}", stdout(&o));
        }
        match study {
            "switching_gain" => {
                assert!(s["eta_min"].as_f64().unwrap() > 0.0);
                for p in points {
                    for k in [
                        "eta_over_eta_min",
                        "violations",
                        "instances",
                        "reached_fraction",
                        "p95_error_sum_mm",
                        "chattering",
                        "mean_power_w",
                    ] {
                        assert!(p.get(k).is_some(), "switching_gain point lacks {k}: {p}");
                    }
                    assert_eq!(p["instances"].as_u64(), Some(4));
                }
            }
            "chattering" => {
                assert!(!s["pareto_front"].as_array().unwrap().is_empty());
                // the SMC's own gains and the super-twisting controller's
                assert_eq!(points.iter().filter(|p| p["paper_gains"] == true).count(), 2);
            }
            _ => {
                for c in ["smc", "pi", "stw"] {
                    assert!(s["gain_tolerance_ranges"][c].get("both").is_some(), "{s}");
                }
            }
        }
        let csv = std::fs::read_to_string(out.join("instances.csv")).unwrap();
        assert_eq!(
            csv.lines().count(),
            1 + 4 * (points.len() + refs),
            "{study}: one row per point and instance"
        );
        // each row carries its instance's sampled parameters under the Monte Carlo
        // CSV's column names: the values the sampler draws for that index (4 in all,
        // the run's seed), the same at every point
        let loaded = hexrobust::study::Study::load(Path::new(&format!("studies/{study}.toml"))).unwrap();
        let mut mc = loaded.montecarlo.clone().unwrap();
        mc.seed = s["seed"].as_u64().unwrap() as u32;
        let sampler = mc.sampler(4).unwrap();
        let nominal = loaded.nominal_instance();
        let drawn: Vec<Vec<f64>> = (0..4).map(|i| mc.instance(&sampler, &nominal, i).1).collect();
        let cols = mc.csv_columns();
        assert!(!cols.is_empty(), "{study}: no sampled parameters");
        let mut rdr = csv::Reader::from_path(out.join("instances.csv")).unwrap();
        let header: Vec<String> = rdr.headers().unwrap().iter().map(String::from).collect();
        let at = |name: &str| {
            header
                .iter()
                .position(|h| h == name)
                .unwrap_or_else(|| panic!("{study}: no {name}"))
        };
        let idx: Vec<usize> = cols.iter().map(|c| at(c)).collect();
        assert_eq!(
            idx,
            (at("instance") + 1..=at("instance") + cols.len()).collect::<Vec<_>>()
        );
        let mut rows = 0;
        for rec in rdr.records() {
            let rec = rec.unwrap();
            let i: usize = rec[at("instance")].parse().unwrap();
            for (c, &k) in idx.iter().enumerate() {
                assert_eq!(
                    rec[k],
                    format!("{:?}", drawn[i][c]),
                    "{study}: instance {i}, {}",
                    cols[c]
                );
            }
            rows += 1;
        }
        assert_eq!(rows, 4 * (points.len() + refs));
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// The number of failure specs of `studies/<study>.toml`.
fn loaded_specs(study: &str) -> usize {
    hexrobust::study::Study::load(Path::new(&format!("studies/{study}.toml")))
        .unwrap()
        .montecarlo
        .map_or(0, |m| m.specs.len())
}

/// `--seed` and `--instances` override a gain study's `[montecarlo]`: the summary says
/// so, and a different seed draws different platforms.
#[test]
fn a_gain_study_takes_the_seed_override() {
    let dir = temp_dir("gain-seed");
    let run = |seed: &str| {
        let out = dir.join(seed);
        run_ok(&[
            "run",
            "studies/chattering.toml",
            "--instances",
            "2",
            "--duration-s",
            "0.3",
            "--seed",
            seed,
            "--backend",
            "cpu",
            "--out",
            out.to_str().unwrap(),
        ]);
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
        assert_eq!(s["seed"].as_u64(), Some(seed.parse().unwrap()));
        assert_eq!(s["instances_per_point"].as_u64(), Some(2));
        std::fs::read_to_string(out.join("instances.csv")).unwrap()
    };
    assert_ne!(run("5"), run("6"), "different seeds, same platforms");
    let _ = std::fs::remove_dir_all(dir);
}

/// The chattering study compares the super-twisting controller with tanh and sign:
/// its k₁ × k₂ grid is in summary.json (labelled by law and controller, with Pareto
/// flags, on the one front with the SMC's points) and in points.csv, and the PI runs
/// at its own gains as a reference point.
#[test]
fn the_chattering_study_runs_the_super_twisting_grid() {
    let dir = temp_dir("chattering-stw");
    let out = dir.join("ch");
    let o = run_ok(&[
        "run",
        "studies/chattering.toml",
        "--instances",
        "2",
        "--duration-s",
        "0.5",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(stdout(&o).contains("stw: "), "{}", stdout(&o));
    let s = read_json(&out.join("summary.json"));
    let points = s["points"].as_array().unwrap();
    let stw: Vec<&serde_json::Value> = points.iter().filter(|p| p["law"] == "super_twisting").collect();
    assert_eq!(stw.len(), 4 * 3, "the k₁ × k₂ grid");
    for p in &stw {
        assert_eq!(p["controller"], "stw");
        assert!(p["k1_per_sqrt_m_s"].as_f64().unwrap() > 0.0, "{p}");
        assert!(p["k2_per_s"].as_f64().unwrap() > 0.0, "{p}");
        assert!(p.get("eta").is_none() && p.get("switching").is_none(), "{p}");
        assert!(p["mean_error_sum_mm"].as_f64().is_some(), "{p}");
        assert!(p["pareto"].is_boolean() && p["pareto_within_controller"].is_boolean());
    }
    let own: Vec<&&serde_json::Value> = stw.iter().filter(|p| p["paper_gains"] == true).collect();
    assert_eq!(own.len(), 1);
    assert_eq!(own[0]["k1_per_sqrt_m_s"].as_f64(), Some(0.1));
    assert_eq!(own[0]["k2_per_s"].as_f64(), Some(1.0));
    // the front is over every point: its indices carry the flag, and the super-twisting
    // grid has a front of its own
    let front: Vec<u64> = s["pareto_front"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i.as_u64().unwrap())
        .collect();
    for (i, p) in points.iter().enumerate() {
        assert_eq!(p["pareto"] == true, front.contains(&(i as u64)), "{i}: {p}");
    }
    assert!(stw.iter().any(|p| p["pareto_within_controller"] == true));
    assert_eq!(s["references"][0]["controller"], "pi");
    assert_eq!(s["settings"]["super_twisting"]["controller"], "stw");
    // points.csv: a row per point, the reference last, the law and the gains as columns
    let csv = std::fs::read_to_string(out.join("points.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |k: &str| {
        header
            .iter()
            .position(|h| *h == k)
            .unwrap_or_else(|| panic!("{k} not in {header:?}"))
    };
    let (law, k1, role) = (col("law"), col("k1_per_sqrt_m_s"), col("role"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), points.len() + 1);
    let stw_rows: Vec<&Vec<&str>> = rows.iter().filter(|r| r[law] == "super_twisting").collect();
    assert_eq!(stw_rows.len(), 12);
    assert!(stw_rows.iter().all(|r| r[k1].parse::<f64>().unwrap() > 0.0));
    assert_eq!(rows.last().unwrap()[role], "reference");
    assert_eq!(rows.last().unwrap()[law], "pi");
    // every point once, numbered as instances.csv numbers it (same controller and law)
    let (point, controller) = (col("point"), col("controller"));
    assert_eq!(point, 0, "points.csv opens with the point number");
    let mut numbers: Vec<usize> = rows.iter().map(|r| r[point].parse().unwrap()).collect();
    numbers.sort();
    assert_eq!(numbers, (0..rows.len()).collect::<Vec<_>>());
    let inst = std::fs::read_to_string(out.join("instances.csv")).unwrap();
    let mut ilines = inst.lines();
    let ih: Vec<&str> = ilines.next().unwrap().split(',').collect();
    let ic = |k: &str| ih.iter().position(|h| *h == k).unwrap();
    let (ip, icontroller, ilaw) = (ic("point"), ic("controller"), ic("law"));
    let mut seen = vec![false; rows.len()];
    for l in ilines {
        let f: Vec<&str> = l.split(',').collect();
        let k: usize = f[ip].parse().unwrap();
        let r = rows.iter().find(|r| r[point] == f[ip]).unwrap();
        assert_eq!((r[controller], r[law]), (f[icontroller], f[ilaw]), "point {k}");
        seen[k] = true;
    }
    assert!(seen.iter().all(|s| *s), "every point has instances");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("super-twisting"), "the page labels the law");
    let _ = std::fs::remove_dir_all(dir);
}

/// A gain-margin study scales every controller it names, here three (PI, SMC and
/// super-twisting), its points and margins keyed by the controllers' names.
#[test]
fn a_gain_margin_study_scales_three_named_controllers() {
    let dir = temp_dir("gain-margin-three");
    let out = dir.join("gm");
    let o = run_ok(&[
        "run",
        "studies/gain_margin.toml",
        "--set",
        "gain_margin.scale=[0.5, 1.0, 2.0]",
        "--instances",
        "2",
        "--duration-s",
        "0.3",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    for name in ["pi", "smc", "stw"] {
        assert!(
            stdout(&o).contains(&format!("{name} gain tolerance range")),
            "{}",
            stdout(&o)
        );
    }
    let s = read_json(&out.join("summary.json"));
    let points = s["points"].as_array().unwrap();
    assert_eq!(points.len(), 3 * 3 * 3);
    for (name, law, axes) in [
        ("pi", "pi", ["p_per_mm", "i_per_mm_s"]),
        ("smc", "smc", ["lambda_p_per_s", "lambda_i_per_s2"]),
        ("stw", "super_twisting", ["lambda_p_per_s", "lambda_i_per_s2"]),
    ] {
        let of: Vec<&serde_json::Value> = points.iter().filter(|p| p["controller"] == name).collect();
        assert_eq!(of.len(), 9, "{name}");
        assert!(of
            .iter()
            .all(|p| p["law"] == law && p["axes"] == serde_json::json!(axes)));
        assert_eq!(of.iter().filter(|p| p["paper_gains"] == true).count(), 1);
        let m = &s["gain_tolerance_ranges"][name];
        assert_eq!(m["law"], law, "{s}");
        assert_eq!(m["axes"], serde_json::json!(axes));
        assert!(
            m["along"].as_array().unwrap().len() == 2 && m.get("both").is_some(),
            "{m}"
        );
        assert!(s["paper_gains"].get(name).is_some());
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// A study that extends another, run from another working directory: `extends` is
/// looked up next to the file that names it, not in the working directory; `validate`
/// and `run` see the merged study, and its shards merge.
#[test]
fn a_study_that_extends_another_validates_and_runs_from_another_directory() {
    let dir = temp_dir("extends");
    let studies = Path::new(env!("CARGO_MANIFEST_DIR")).join("studies");
    std::fs::create_dir_all(dir.join("lib")).unwrap();
    std::fs::create_dir_all(dir.join("mine")).unwrap();
    for f in ["paper.toml", "robustness.toml"] {
        std::fs::copy(studies.join(f), dir.join("lib").join(f)).unwrap();
    }
    std::fs::write(
        dir.join("mine/child.toml"),
        "extends = \"../lib/robustness.toml\"\n\n[study]\nname = \"child\"\n\n[montecarlo]\ninstances = 4\n\n[actuator]\nmass_kg = 45.0\n",
    )
    .unwrap();
    let cli = |cwd: &Path, args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_hexrobust"))
            .args(args)
            .current_dir(cwd)
            .output()
            .expect("the binary runs")
    };
    // from the directory above, and from the study's own directory
    for (cwd, file) in [(dir.clone(), "mine/child.toml"), (dir.join("mine"), "child.toml")] {
        let o = cli(&cwd, &["validate", file]);
        assert!(o.status.success(), "{}: {}", file, stderr(&o));
    }
    // a study of the repository, by absolute path, from elsewhere: its chain resolves
    let chattering = studies.join("chattering.toml");
    let o = cli(&dir, &["validate", chattering.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    // a missing parent names the file, the value and the resolved path
    std::fs::write(dir.join("mine/orphan.toml"), "extends = \"robustness.toml\"\n").unwrap();
    let o = cli(&dir, &["validate", "mine/orphan.toml"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("mine/orphan.toml: `extends = \"robustness.toml\"`: cannot read the parent study mine/robustness.toml"),
        "{}",
        stderr(&o)
    );
    // a short run, whole and in two shards merged
    let run = |out: &str, extra: &[&str]| {
        let mut a = vec![
            "run",
            "mine/child.toml",
            "--duration-s",
            "0.05",
            "--backend",
            "cpu",
            "--out",
            out,
        ];
        a.extend(extra);
        let o = cli(&dir, &a);
        assert!(o.status.success(), "{a:?}: {}", stderr(&o));
    };
    run("whole", &[]);
    assert!(read_json(&dir.join("whole/summary.json")).is_object());
    run("shard0", &["--shard", "0/2"]);
    run("shard1", &["--shard", "1/2"]);
    let shard = std::fs::read_to_string(dir.join("shard0/shard.json")).unwrap();
    assert!(!shard.contains("extends"), "the shard holds the merged study");
    assert!(
        shard.contains("mass_kg = 45.0") && shard.contains("sampler"),
        "{shard}"
    );
    let o = cli(&dir, &["merge", "shard0", "shard1", "--out", "merged"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = |d: &str| std::fs::read_to_string(dir.join(d).join("instances.csv")).unwrap();
    assert_eq!(csv("merged"), csv("whole"));
    let _ = std::fs::remove_dir_all(dir);
}

/// The guide's Slurm job array is `docs/slurm/` as it is: the files that
/// `tests/slurm/run.sh` submits to a real Slurm.
#[test]
fn the_guide_shows_the_slurm_scripts_as_they_are() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let guide = std::fs::read_to_string(root.join("docs/guide.md")).unwrap();
    for f in ["submit.sh", "shards.sbatch", "merge.sbatch"] {
        let text = std::fs::read_to_string(root.join("docs/slurm").join(f)).unwrap();
        let shown = format!("`docs/slurm/{f}`:\n\n```sh\n{text}```\n");
        assert!(
            guide.contains(&shown),
            "docs/guide.md does not show docs/slurm/{f} as it is"
        );
    }
}

/// The super-twisting controller in the Monte Carlo kinds of study, on the CPU and on
/// the GPU backend: a sweep of its k2 (each point a Monte Carlo study of PI, SMC and
/// super-twisting on the same sampled platforms, with an SMC cancelling a nominal
/// Coulomb friction beside them) and the `--instances` population of the paper's
/// experiment. Both backends run the same f32 kernel (the shader is its
/// bit-for-bit twin), so every instance's row of `instances.csv` is the same.
#[test]
fn super_twisting_runs_in_every_monte_carlo_kind_on_both_backends() {
    let study = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/super_twisting_sweep.toml");
    let run = |backend: &str| -> Option<PathBuf> {
        let out = temp_dir(&format!("stw-sweep-{backend}"));
        let o = hexrobust(&[
            "run",
            study.to_str().unwrap(),
            "--duration-s",
            "1.0",
            "--backend",
            backend,
            "--out",
            out.to_str().unwrap(),
        ]);
        if backend == "gpu" && !o.status.success() {
            skip_without_gpu(
                "super_twisting_runs_in_every_monte_carlo_kind_on_both_backends",
                &stderr(&o),
            );
            return None;
        }
        assert!(o.status.success(), "{backend}: {}", stderr(&o));
        Some(out)
    };
    let cpu = run("cpu").unwrap();
    let Some(gpu) = run("gpu") else { return };
    for point in ["point-000", "point-001"] {
        let rows = |d: &Path| std::fs::read_to_string(d.join(point).join("instances.csv")).unwrap();
        let (c, g) = (rows(&cpu), rows(&gpu));
        let stw: Vec<&str> = c.lines().filter(|l| l.contains(",stw,")).collect();
        assert_eq!(stw.len(), 8, "{point}: one super-twisting row per instance");
        assert_eq!(
            c, g,
            "{point}: instances.csv differs between the CPU and GPU backends"
        );
        let s = read_json(&cpu.join(point).join("summary.json"));
        let names: Vec<&str> = s["controllers"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["name"].as_str().unwrap())
            .collect();
        assert_eq!(names, ["pi", "smc", "stw", "smc_coulomb"]);
        let comp: Vec<&str> = c.lines().filter(|l| l.contains(",smc_coulomb,")).collect();
        assert_eq!(comp.len(), 8, "{point}: one Coulomb-term SMC row per instance");
    }
    let table = std::fs::read_to_string(cpu.join("sweep.csv")).unwrap();
    assert!(
        table.lines().any(|l| l.split(',').nth(2) == Some("stw")),
        "{table}"
    );

    // the paper's experiment as a population of jittered platforms
    for backend in ["cpu", "gpu"] {
        let out = temp_dir(&format!("stw-pop-{backend}"));
        let o = hexrobust(&[
            "run",
            "studies/super_twisting.toml",
            "--instances",
            "12",
            "--duration-s",
            "1.0",
            "--backend",
            backend,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{backend}: {}", stderr(&o));
        let s = read_json(&out.join("summary.json"));
        assert!(s.to_string().contains("stw"), "{backend}: {s}");
        let _ = std::fs::remove_dir_all(out);
    }
    let _ = std::fs::remove_dir_all(cpu);
    let _ = std::fs::remove_dir_all(gpu);
}

/// `init` writes a template that runs as written, and never overwrites a file.
#[test]
fn init_writes_a_study_that_runs_and_refuses_to_overwrite() {
    let dir = temp_dir("init");
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("my_rig.toml");
    let o = run_ok(&["init", f.to_str().unwrap()]);
    assert!(
        stdout(&o).contains("study template written (study \"my_rig\")"),
        "{}",
        stdout(&o)
    );
    let text = std::fs::read_to_string(&f).unwrap();
    let out = dir.join("report");
    let o = run_ok(&[
        "run",
        f.to_str().unwrap(),
        "--duration-s",
        "0.5",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    let s = stdout(&o);
    assert!(
        s.contains("Simulation, study \"my_rig\" (no [paper] figures to compare with)"),
        "{s}"
    );
    assert!(!s.to_lowercase().contains("calibrated to the paper"), "{s}");
    assert!(out.join("report.html").is_file());
    let o = hexrobust(&["init", f.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("the file exists") && stderr(&o).contains("never overwrites"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read_to_string(&f).unwrap(), text);
    let _ = std::fs::remove_dir_all(dir);
}

/// The example of one's own hexapod and path validates, and a study that extends the
/// paper's with another actuator says why it is not compared with the paper.
#[test]
fn own_platforms_validate_and_a_changed_experiment_drops_the_papers_claims() {
    let o = run_ok(&["validate", "studies/own_path.toml"]);
    assert!(stdout(&o).contains("stays inside the stroke"), "{}", stdout(&o));
    let o = run_ok(&["validate", "studies/paper.toml", "--set", "actuator.mass_kg=8.0"]);
    assert!(
        stderr(&o).contains("notice: studies/paper.toml states [paper] and study.calibrated")
            && stderr(&o).contains("--set changes actuator.mass_kg"),
        "{}",
        stderr(&o)
    );
    // no claims notice (the range notices of its values outside their documented
    // ranges are another matter, tested with the screw)
    let o = run_ok(&["validate", "studies/paper.toml"]);
    assert!(
        !stderr(&o).lines().any(|l| l.starts_with("notice")),
        "{}",
        stderr(&o)
    );
}
