//! Memory bounded for every count and every input: a count that does not fit the
//! memory budget (the machine's, or `--memory`) is refused before any work with the
//! flag, the estimate and the largest count that fits; a count that streams runs in
//! bounded memory; every file read must be a regular file of bounded size, so that
//! `/dev/zero` or a FIFO is refused by name instead of read until memory runs out or
//! waited on forever. The counts run under an address-space limit (`RLIMIT_AS`), so
//! that an allocation the budget missed aborts the test instead of the machine.

use super::{mkfifo, refused, refused_with, stderr, temp_dir};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The address space each child may take: 2 GiB, far below what the refused counts
/// would need and above what a small run takes (the CPU backend's threads included).
const ADDRESS_SPACE: u64 = 2 << 30;

/// The CPU backend over the first 10 ms of the path.
const CPU: [&str; 4] = ["--duration-s", "0.01", "--backend", "cpu"];

fn command(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_hexrobust"));
    c.args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("SOURCE_DATE_EPOCH", "1766050200")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // SAFETY: setrlimit is async-signal-safe and touches only the child.
        unsafe {
            c.pre_exec(|| {
                let l = libc::rlimit {
                    rlim_cur: ADDRESS_SPACE as libc::rlim_t,
                    rlim_max: ADDRESS_SPACE as libc::rlim_t,
                };
                if libc::setrlimit(libc::RLIMIT_AS, &l) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    c
}

/// Waits for `child` at most `limit`; `None` if it was still running (then killed).
fn wait_for(mut child: Child, limit: Duration) -> Option<Output> {
    let start = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return Some(child.wait_with_output().unwrap());
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Runs the binary under the address-space limit; it must exit within a minute.
fn limited(args: &[&str]) -> Output {
    let child = command(args).spawn().expect("the binary runs");
    wait_for(child, Duration::from_secs(60))
        .unwrap_or_else(|| panic!("hexrobust {args:?} did not finish within a minute"))
}

/// `args` with `--out DIR/out` and the CPU over a short path, refused under the
/// address-space limit with `needle`, leaving nothing in `DIR` (no report, staging
/// directory or lock).
fn refused_leaving_nothing(name: &str, args: &[&str], needle: &str) {
    let dir = temp_dir(name);
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("out");
    let mut all: Vec<&str> = args.to_vec();
    let out_s = out.display().to_string();
    all.extend(["--out", out_s.as_str()]);
    all.extend(CPU);
    let o = limited(&all);
    refused_with(&o, &[needle]);
    let left: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert!(left.is_empty(), "{args:?} left {left:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn run_instances_beyond_memory_are_refused_before_any_work() {
    refused_leaving_nothing(
        "mem-run-instances",
        &["run", "studies/robustness.toml", "--instances", "4000000000"],
        "--instances 4000000000: needs about",
    );
    // the study's own count, named as its field
    refused_leaving_nothing(
        "mem-run-study-instances",
        &[
            "run",
            "studies/robustness.toml",
            "--set",
            "montecarlo.instances=4000000000",
        ],
        "montecarlo.instances = 4000000000: needs about",
    );
    // one shard holds its share of the rows
    refused_leaving_nothing(
        "mem-run-shard",
        &[
            "run",
            "studies/robustness.toml",
            "--instances",
            "4000000000",
            "--shard",
            "0/2",
        ],
        "(shard 0/2: 2000000000 instances): needs about",
    );
    // a gain study holds every point's runs of every instance
    refused_leaving_nothing(
        "mem-run-gain",
        &["run", "studies/switching_gain.toml", "--instances", "100000000"],
        "--instances 100000000: needs about",
    );
}

#[test]
fn a_sweep_beyond_memory_is_refused() {
    let dir = temp_dir("mem-sweep-study");
    std::fs::create_dir_all(&dir).unwrap();
    let robustness = Path::new(env!("CARGO_MANIFEST_DIR")).join("studies/robustness.toml");
    let study = dir.join("sweep.toml");
    std::fs::write(
        &study,
        format!(
            "extends = {}\n\n[sweep]\n\"controllers.smc.eta\" = [0.2, 0.6]\n",
            toml::Value::String(robustness.display().to_string())
        ),
    )
    .unwrap();
    refused_leaving_nothing(
        "mem-sweep",
        &["run", study.to_str().unwrap(), "--instances", "1000000000"],
        "--instances 1000000000: needs about",
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn search_counts_beyond_memory_or_their_caps_are_refused() {
    let cases: [(&str, &[&str], &str); 6] = [
        (
            "mem-per-level",
            &["rare", "studies/robustness.toml", "--per-level", "100000000"],
            "--per-level 100000000: needs about",
        ),
        (
            "mem-max-levels",
            &["rare", "studies/robustness.toml", "--max-levels", "1000"],
            "at most 50",
        ),
        (
            "mem-plain",
            &["rare", "studies/robustness.toml", "--plain", "100000000000"],
            "--plain 100000000000",
        ),
        (
            "mem-population",
            &["worst", "studies/robustness.toml", "--population", "100000000"],
            "--population 100000000: needs about",
        ),
        (
            "mem-generations",
            &["worst", "studies/robustness.toml", "--generations", "100000000"],
            "--generations 100000000: more than the 100,000",
        ),
        (
            "mem-replicates",
            &[
                "worst",
                "studies/robustness.toml",
                "--noise-replicates",
                "100000000",
            ],
            "--noise-replicates 100000000: more than the 10,000",
        ),
    ];
    for (name, args, needle) in cases {
        refused_leaving_nothing(name, args, needle);
    }
}

#[test]
fn sensitivity_counts_beyond_memory_or_their_caps_are_refused() {
    refused_leaving_nothing(
        "mem-bootstrap",
        &[
            "sensitivity",
            "studies/robustness.toml",
            "--bootstrap",
            "100000000000",
        ],
        "--bootstrap 100000000000: more than the 1,000,000",
    );
    refused_leaving_nothing(
        "mem-base-samples",
        &[
            "sensitivity",
            "studies/robustness.toml",
            "--base-samples",
            "16777216",
        ],
        "--base-samples 16777216",
    );
    refused_leaving_nothing(
        "mem-bootstrap-budget",
        &[
            "sensitivity",
            "studies/robustness.toml",
            "--bootstrap",
            "1000000",
            "--memory",
            "300MiB",
        ],
        "--bootstrap 1000000: needs about",
    );
}

#[test]
fn a_low_memory_flag_refuses_a_moderate_count_with_the_largest_that_fits() {
    let cases: [(&str, &[&str], &str); 4] = [
        (
            "mem-flag-run",
            &["run", "studies/robustness.toml", "--instances", "100000"],
            "--instances 100000: needs about",
        ),
        (
            "mem-flag-worst",
            &["worst", "studies/robustness.toml", "--population", "100000"],
            "--population 100000: needs about",
        ),
        (
            "mem-flag-rare",
            &["rare", "studies/robustness.toml", "--per-level", "100000"],
            "--per-level 100000: needs about",
        ),
        (
            "mem-flag-sens",
            &[
                "sensitivity",
                "studies/robustness.toml",
                "--base-samples",
                "65536",
            ],
            "--base-samples 65536",
        ),
    ];
    for (name, args, needle) in cases {
        let mut a = args.to_vec();
        a.extend(["--memory", "300MiB"]);
        refused_leaving_nothing(name, &a, needle);
    }
    let dir = temp_dir("mem-flag-words");
    let o = limited(&[
        "run",
        "studies/robustness.toml",
        "--instances",
        "100000",
        "--memory",
        "300MiB",
        "--out",
        dir.to_str().unwrap(),
    ]);
    refused(&o, "more than the 314.6 MB that --memory gives; give at most");
    assert!(!dir.exists());
    // and a count that fits runs under the same flag
    let o = limited(&[
        "run",
        "studies/robustness.toml",
        "--instances",
        "4",
        "--memory",
        "300MiB",
        "--out",
        dir.to_str().unwrap(),
        "--duration-s",
        "0.01",
        "--backend",
        "cpu",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    std::fs::remove_dir_all(&dir).unwrap();
    let o = limited(&["validate", "studies/robustness.toml", "--memory", "lots"]);
    refused_with(&o, &["--memory"]);
}

/// A count that streams (plain sampling, `run --instances` of a study without
/// `[montecarlo]`) is not refused however large: it runs in one batch's memory, under
/// the address-space limit, until it is stopped.
#[test]
fn streamed_counts_run_in_bounded_memory() {
    for (name, args) in [
        (
            "mem-stream-plain",
            &[
                "rare",
                "studies/robustness.toml",
                "--plain",
                "4000000000",
                "--per-level",
                "100",
                "--max-levels",
                "1",
            ][..],
        ),
        (
            "mem-stream-population",
            &["run", "studies/paper.toml", "--instances", "4000000000"][..],
        ),
    ] {
        let dir = temp_dir(name);
        let out = dir.join("out");
        let mut all = args.to_vec();
        let out_s = out.display().to_string();
        all.extend(["--out", out_s.as_str()]);
        all.extend(CPU);
        let child = command(&all).spawn().unwrap();
        let pid = child.id();
        // still running after some seconds of batches: not refused, not aborted
        std::thread::sleep(Duration::from_secs(4));
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
        match wait_for(child, Duration::from_millis(10)) {
            None => {}
            Some(o) => panic!("{args:?} stopped early: {:?}: {}", o.status, stderr(&o)),
        }
        if let Some(line) = status.lines().find(|l| l.starts_with("VmHWM:")) {
            let kib: u64 = line.split_whitespace().nth(1).unwrap().parse().unwrap();
            assert!(kib < 1 << 20, "{args:?}: {kib} KiB resident");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn a_study_with_more_failure_specs_than_the_cap_is_refused() {
    let dir = temp_dir("mem-specs");
    std::fs::create_dir_all(&dir).unwrap();
    let robustness = Path::new(env!("CARGO_MANIFEST_DIR")).join("studies/robustness.toml");
    let mut text = format!(
        "extends = {}\n",
        toml::Value::String(robustness.display().to_string())
    );
    for i in 0..101 {
        text += &format!(
            "\n[[montecarlo.spec]]\nname = \"spec {i}\"\nmetric = \"peak_leg_error_mm\"\nabove = {}\n",
            1.0 + i as f64
        );
    }
    let study = dir.join("specs.toml");
    std::fs::write(&study, text).unwrap();
    let o = limited(&["validate", study.to_str().unwrap()]);
    refused(
        &o,
        "field `montecarlo.spec`: 101 failure specs, more than the 100",
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

// ------------------------------------------------------------------------ inputs

#[test]
fn dev_zero_and_a_fifo_as_the_study_are_refused_by_name() {
    let dir = temp_dir("mem-fifo-study");
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("study.toml");
    mkfifo(&f);
    let fs = f.display().to_string();
    for (study, kind) in [("/dev/zero", "a character device"), (fs.as_str(), "a FIFO")] {
        let need = format!("{study}: not a regular file ({kind}); give a study file");
        for cmd in [
            vec!["validate", study],
            vec!["run", study, "--out", "/nonexistent/never"],
            vec!["worst", study],
            vec!["rare", study],
            vec!["sensitivity", study],
            vec!["bound", study],
            vec!["margins", study],
            vec!["bench", "--study", study, "--cpu-only"],
            vec!["ik", "--pose", "0,0,0,0,0,0", "--study", study],
            vec![
                "trace",
                study,
                "--controller",
                "pi",
                "--out",
                "/nonexistent/t.csv",
            ],
        ] {
            refused(&limited(&cmd), &need);
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn dev_zero_and_a_fifo_as_a_parent_or_a_trajectory_are_refused_by_name() {
    let dir = temp_dir("mem-fifo-parent");
    std::fs::create_dir_all(&dir).unwrap();
    let pipe = dir.join("parent.toml");
    mkfifo(&pipe);
    for (parent, kind) in [
        ("/dev/zero".to_string(), "a character device"),
        (pipe.display().to_string(), "a FIFO"),
    ] {
        let child = dir.join("child.toml");
        std::fs::write(
            &child,
            format!("extends = {}\n", toml::Value::String(parent.clone())),
        )
        .unwrap();
        let o = limited(&["validate", child.to_str().unwrap()]);
        refused_with(&o, &[&format!("{parent}: not a regular file ({kind})")]);
        // the trajectory CSV
        let set = format!("trajectory.csv={}", toml::Value::String(parent.clone()));
        let o = limited(&["validate", "studies/own_path.toml", "--set", &set]);
        refused(
            &o,
            &format!("{parent}: not a regular file ({kind}); give the trajectory CSV"),
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn dev_zero_and_a_fifo_as_a_design_file_are_refused_by_name() {
    let dir = temp_dir("mem-fifo-design");
    std::fs::create_dir_all(&dir).unwrap();
    let pipe = dir.join("design.csv");
    mkfifo(&pipe);
    for (file, kind) in [
        ("/dev/zero".to_string(), "a character device"),
        (pipe.display().to_string(), "a FIFO"),
    ] {
        let o = limited(&["sensitivity", "--design", &file]);
        refused(
            &o,
            &format!("{file}: not a regular file ({kind}); give a design CSV"),
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Two small shards of the robustness study in `dir` (`s0`, `s1`).
fn two_shards(dir: &Path) -> [PathBuf; 2] {
    let dirs = [dir.join("s0"), dir.join("s1")];
    for (k, d) in dirs.iter().enumerate() {
        let shard = format!("{k}/2");
        let o = limited(&[
            "run",
            "studies/robustness.toml",
            "--instances",
            "6",
            "--shard",
            &shard,
            "--out",
            d.to_str().unwrap(),
            "--duration-s",
            "0.01",
            "--backend",
            "cpu",
        ]);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    }
    dirs
}

#[test]
fn merge_refuses_shard_files_that_are_not_regular_and_a_run_beyond_memory() {
    let dir = temp_dir("mem-merge");
    std::fs::create_dir_all(&dir).unwrap();
    let [s0, s1] = two_shards(&dir);
    let out = dir.join("merged");
    let merge = |extra: &[&str]| {
        let mut a = vec![
            "merge",
            s0.to_str().unwrap(),
            s1.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        a.extend(extra);
        limited(&a)
    };
    // a budget below what the merged rows need
    refused(&merge(&["--memory", "256MiB"]), "merge: 6 instances: needs about");
    assert!(!out.exists());
    // the shard's rows replaced by a FIFO, then by a link to /dev/zero
    let csv = s1.join("instances.csv");
    std::fs::remove_file(&csv).unwrap();
    mkfifo(&csv);
    refused(
        &merge(&[]),
        &format!("{}: not a regular file (a FIFO)", csv.display()),
    );
    std::fs::remove_file(&csv).unwrap();
    std::os::unix::fs::symlink("/dev/zero", &csv).unwrap();
    refused(
        &merge(&[]),
        &format!("{}: not a regular file (a character device)", csv.display()),
    );
    // its metadata
    let json = s0.join("shard.json");
    std::fs::remove_file(&json).unwrap();
    mkfifo(&json);
    refused(
        &merge(&[]),
        &format!("{}: not a regular file (a FIFO)", json.display()),
    );
    assert!(!out.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn worst_against_a_run_whose_rows_are_not_a_regular_file_is_refused_first() {
    let dir = temp_dir("mem-against");
    let against = dir.join("run");
    // a real run of the study, whose rows are then swapped for a FIFO: the summary
    // matches the search, so the rows are what is refused
    let o = limited(&[
        "run",
        "studies/robustness.toml",
        "--instances",
        "4",
        "--duration-s",
        "0.01",
        "--backend",
        "cpu",
        "--out",
        against.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let csv = against.join("instances.csv");
    std::fs::remove_file(&csv).unwrap();
    mkfifo(&csv);
    let out = dir.join("out");
    let o = limited(&[
        "worst",
        "studies/robustness.toml",
        "--against",
        against.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--duration-s",
        "0.01",
        "--backend",
        "cpu",
    ]);
    refused_with(&o, &[&format!("{}: not a regular file (a FIFO)", csv.display())]);
    assert!(!out.exists(), "the report directory was taken");
    std::fs::remove_dir_all(&dir).unwrap();
}

// ------------------------------------------------------------ the estimates

/// The peak resident set of the binary run with `args`, in bytes (`wait4`'s
/// `ru_maxrss`, KiB on Linux); the run must succeed.
fn peak_bytes(args: &[&str]) -> u64 {
    let mut c = command(args);
    c.stdout(Stdio::null()).stderr(Stdio::null());
    let mut child = c.spawn().expect("the binary runs");
    let pid = child.id() as libc::pid_t;
    let mut status = 0;
    // SAFETY: an all-zero rusage is a valid value for wait4 to overwrite.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: waits for our own child, writing the two out-parameters only.
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    assert_eq!(r, pid);
    // already reaped by wait4: this only tells the handle so
    let _ = child.wait();
    assert!(
        libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0,
        "{args:?}: status {status}"
    );
    usage.ru_maxrss as u64 * 1024
}

/// The peak at `small` and at `large` items, and its growth per item between them:
/// what each extra item really holds once the run is past its fixed costs (the
/// engine's batch, the replayed traces of the report).
fn measured(args: impl Fn(&str) -> Vec<String>, small: u64, large: u64) -> (u64, u64, u64) {
    let run = |n: u64| {
        let a = args(&n.to_string());
        peak_bytes(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let (lo, hi) = (run(small), run(large));
    (lo, hi, hi.saturating_sub(lo) / (large - small))
}

/// Each estimate the budget checks is an upper bound of the memory its count really
/// takes: the estimated total (the base, the engine's batch and every item) bounds the
/// measured peak, the estimate's growth bounds the peak's growth between two counts,
/// and the estimate per item is not wild (within 5 times the measured growth per item).
#[test]
fn the_estimates_bound_the_measured_peaks() {
    use hexrobust::analysis::{montecarlo, rare, worst_case};
    use hexrobust::study::budget::Need;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let study = hexrobust::study::Study::load(&root.join("studies/robustness.toml")).unwrap();
    let mc = study.montecarlo.clone().unwrap();
    let dir = temp_dir("mem-estimates");
    let args = |v: &[&str], n: &str, duration: &str| -> Vec<String> {
        let mut a: Vec<String> = v.iter().map(|s| s.to_string()).collect();
        a.push(n.to_string());
        let out = dir.join(format!("{}-{n}", v[0])).display().to_string();
        a.extend([
            "--out".into(),
            out,
            "--duration-s".into(),
            duration.into(),
            "--backend".into(),
            "cpu".into(),
        ]);
        a
    };
    let cases = [
        (
            "run --instances",
            (3000, 9000),
            measured(
                |n| args(&["run", "studies/robustness.toml", "--instances"], n, "0.01"),
                3000,
                9000,
            ),
            Box::new(|n: u64| montecarlo::memory_need(&study, &mc, n, "")) as Box<dyn Fn(u64) -> Need>,
        ),
        (
            "worst --population",
            (1000, 8000),
            measured(
                |n| {
                    args(
                        &[
                            "worst",
                            "studies/robustness.toml",
                            "--generations",
                            "1",
                            "--noise-replicates",
                            "0",
                            "--population",
                        ],
                        n,
                        "0.01",
                    )
                },
                1000,
                8000,
            ),
            Box::new(|n: u64| {
                worst_case::Settings {
                    population: n as usize,
                    generations: 1,
                    noise_replicates: 0,
                    ..worst_case::Settings::default()
                }
                .memory_need(&mc)
            }),
        ),
        (
            "rare --per-level",
            (500, 5000),
            measured(
                |n| {
                    args(
                        &[
                            "rare",
                            "studies/robustness.toml",
                            "--spec",
                            "power over 12 W",
                            "--controller",
                            "pi",
                            "--max-levels",
                            "3",
                            "--per-level",
                        ],
                        n,
                        "0.05",
                    )
                },
                500,
                5000,
            ),
            Box::new(|n: u64| {
                rare::Settings {
                    per_level: n as usize,
                    max_levels: 3,
                    ..rare::Settings::default()
                }
                .memory_need(&mc)
            }),
        ),
    ];
    for (what, (small, large), (lo, hi, per_item), need) in cases {
        for (n, peak) in [(small, lo), (large, hi)] {
            let estimate = need(n).bytes();
            assert!(
                peak <= estimate,
                "{what} {n}: a peak of {peak} bytes, over the estimate of {estimate}"
            );
        }
        let growth = need(large).bytes() - need(small).bytes();
        assert!(
            hi - lo.min(hi) <= growth,
            "{what}: the peak grew {} bytes, over the estimated {growth}",
            hi - lo.min(hi)
        );
        // the base is every command's, whatever its count
        let total = need(large).bytes() - hexrobust::study::budget::BASE_BYTES;
        assert!(total <= 5 * hi, "{what} {large}: the estimate of {total} bytes over the base is over 5 times the peak of {hi} (growth {per_item} per item)");
        assert!(total <= 5 * hi, "{what} {large}: the estimate of {total} bytes is over 5 times the peak of {hi} (growth {per_item} per item)");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_study_file_over_its_size_cap_is_refused_before_it_is_read() {
    let dir = temp_dir("mem-big-study");
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("big.toml");
    let line = "# a comment line that pads the study file out past its cap\n";
    let cap = hexrobust::study::input::MAX_STUDY_BYTES as usize;
    std::fs::write(&f, line.repeat(cap / line.len() + 2)).unwrap();
    let o = limited(&["validate", f.to_str().unwrap()]);
    refused(&o, "allowed for a study file; give a smaller file");
    std::fs::remove_dir_all(&dir).unwrap();
}
