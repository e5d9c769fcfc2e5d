//! `hexrobust sensitivity`: a study's Sobol' indices through the real CLI, the design
//! file it writes read back, thread independence, and the errors of bad input.

use super::{hexrobust, hexrobust_env, read_json, stderr, stdout, temp_dir};

/// The outputs of a summary without its timing record, for comparing two runs.
fn outputs(summary: &serde_json::Value) -> serde_json::Value {
    summary["outputs"].clone()
}

fn output<'a>(summary: &'a serde_json::Value, controller: &str, name: &str) -> &'a serde_json::Value {
    summary["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|o| o["controller"] == controller && o["output"] == name)
        .unwrap_or_else(|| panic!("no output {controller} {name}"))
}

/// A small design on the robustness study (N = 8, the first second of the path): the
/// report is written whole, the design has N (k + 2) rows for the eight grouped
/// parameters and the noise draw, `--design` on the written `design.csv` gives the
/// same indices and intervals (same seed), and one thread gives what two give.
#[test]
fn sensitivity_writes_its_report_and_its_design_file_reproduces_it() {
    let out = temp_dir("sobol");
    let args = [
        "sensitivity",
        "studies/robustness.toml",
        "--base-samples",
        "8",
        "--duration-s",
        "1",
        "--bootstrap",
        "200",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ];
    let o = hexrobust(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("9 factors, N = 8 base rows: 88 parameter points under 2 controllers"),
        "{}",
        stdout(&o)
    );
    let s = read_json(&out.join("summary.json"));
    assert_eq!(s["evaluations"], 88);
    let factors: Vec<&str> = s["factors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    // the study's parameters in its order (sections and keys sorted), then the noise draw
    assert_eq!(
        factors,
        [
            "actuator.damping_n_s_per_m",
            "actuator.force_max_n",
            "actuator.mass_kg",
            "actuator.power_max_w",
            "disturbance.amplitude_n",
            "disturbance.frequency_hz",
            "payload.mass_kg",
            "sensor.noise_counts",
            "sensor.noise_realisation"
        ]
    );
    // 2 controllers × (5 headline metrics + 4 specs)
    assert_eq!(s["outputs"].as_array().unwrap().len(), 18);
    let smc = output(&s, "smc", "mean_abs_error_sum_mm");
    assert_eq!(smc["factors"].as_array().unwrap().len(), 9);
    assert!(smc["no_indices"].is_null());
    // the SMC is never out of focus: no variance, no indices, said so
    let focus = output(&s, "smc", "fails: out of focus");
    assert!(
        focus["no_indices"].as_str().unwrap().contains("does not vary"),
        "{focus}"
    );
    for f in [
        "report.html",
        "design.csv",
        "figures/tornado_smc_mean_abs_error_sum_mm.png",
        "figures/tornado_smc_mean_abs_error_sum_mm.svg",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let csv = std::fs::read_to_string(out.join("design.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 88);
    // the design file, read back: the same indices, bit for bit (the seed is the study's, 7)
    let o = hexrobust(&[
        "sensitivity",
        "--design",
        out.join("design.csv").to_str().unwrap(),
        "--seed",
        "7",
        "--bootstrap",
        "200",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let d: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let from_file = d["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|o| o["output"] == "smc:mean_abs_error_sum_mm")
        .expect("the output column y:smc:mean_abs_error_sum_mm");
    assert_eq!(from_file["factors"], smc["factors"]);
    assert_eq!(from_file["interaction_share"], smc["interaction_share"]);
    // one thread: the same numbers
    let out1 = temp_dir("sobol-one-thread");
    let mut one = args.to_vec();
    *one.last_mut().unwrap() = out1.to_str().unwrap();
    let o = hexrobust_env(&one, &[("RAYON_NUM_THREADS", "1")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s1 = read_json(&out1.join("summary.json"));
    assert!(
        s1["run"]["engine"].as_str().unwrap().contains("1 threads"),
        "{}",
        s1["run"]
    );
    assert_eq!(outputs(&s1), outputs(&s));
    let _ = std::fs::remove_dir_all(out);
    let _ = std::fs::remove_dir_all(out1);
}

#[test]
fn sensitivity_refuses_bad_input_naming_it() {
    let o = hexrobust(&["sensitivity", "studies/robustness.toml", "--base-samples", "100"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("--base-samples") && stderr(&o).contains("power of two"),
        "{}",
        stderr(&o)
    );
    let o = hexrobust(&["sensitivity", "studies/paper.toml"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("studies/paper.toml: the study has no [montecarlo] table"),
        "{}",
        stderr(&o)
    );
    let dir = temp_dir("sobol-bad");
    std::fs::create_dir_all(&dir).unwrap();
    let good = "matrix,x1,g[1],g[2],y:out\nA,0.1,0.2,0.3,1\nAB:x1,0.9,0.2,0.3,2\nAB:g,0.1,0.8,0.7,3\nB,0.9,0.8,0.7,4\n\
                A,0.4,0.5,0.6,1\nAB:x1,0.6,0.5,0.6,5\nAB:g,0.4,0.1,0.2,3\nB,0.6,0.1,0.2,2\n";
    let check = |name: &str, text: &str, expect: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        let o = hexrobust(&["sensitivity", "--design", p.to_str().unwrap()]);
        let e = stderr(&o);
        if expect.is_empty() {
            assert!(o.status.success(), "{name}: {e}");
        } else {
            assert_eq!(o.status.code(), Some(2), "{name}: {}", stdout(&o));
            assert!(e.contains(&format!("{}: {expect}", p.display())), "{name}: {e}");
        }
    };
    check("good.csv", good, "");
    check(
        "no_matrix.csv",
        &good.replace("matrix", "role"),
        "line 1: no `matrix` column",
    );
    check(
        "no_output.csv",
        &good.replace("y:out", "out"),
        "line 1: no output column",
    );
    check(
        "stray_input.csv",
        &good.replace("g[2]", "h"),
        "line 1: input column `h` belongs to no factor",
    );
    check(
        "bad_number.csv",
        &good.replace("0.5,0.6,1", "0.5,zero,1"),
        "line 6, column `g[2]`: `zero` is not a finite number",
    );
    check(
        "wrong_swap.csv",
        &good.replace("AB:g,0.1,0.8,0.7,3", "AB:g,0.1,0.8,0.75,3"),
        "line 4, column `g[2]`: the `AB:g` row must hold its block's B value 0.7 (line 5), but holds 0.75",
    );
    check(
        "kept_a.csv",
        &good.replace("AB:x1,0.9,0.2,0.3", "AB:x1,0.9,0.25,0.3"),
        "line 3, column `g[1]`: the `AB:x1` row must hold its block's A value 0.2 (line 2), but holds 0.25",
    );
    check(
        "order.csv",
        &good.replace(
            "AB:x1,0.6,0.5,0.6,5\nAB:g,0.4,0.1,0.2,3",
            "AB:g,0.4,0.1,0.2,3\nAB:x1,0.6,0.5,0.6,5",
        ),
        "line 7, column `matrix`: expected `AB:x1`",
    );
    check(
        "cut.csv",
        &good[..good.len() - "B,0.6,0.1,0.2,2\n".len()],
        "7 rows do not make whole blocks of 4",
    );
    check(
        "orphan.csv",
        &good.replace("AB:g", "AB:h"),
        "line 4: factor `h` owns no input column",
    );
    let _ = std::fs::remove_dir_all(dir);
}

fn factor<'a>(o: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    o["factors"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["factor"] == name)
        .unwrap_or_else(|| panic!("no factor {name} in {o}"))
}

/// The measurement behind docs/guide.md's "Sensitivity" (docs/measurements.md#sensitivity): the
/// robustness study at N = 64 over its whole path (64 × 11 = 704 parameter points,
/// 1408 runs: 98 s with the release build on 2 cores here, several times that in a
/// debug build, so it is ignored by default; run it with
/// `cargo test --release --test cli -- --ignored sensitivity_of_the_robustness`).
///
/// - The payload's mass leads the SMC's mean error on the total index (measured
///   0.62 [0.47, 0.84]) as on Spearman ρ (+0.70): a monotonic effect, on which the two
///   agree.
/// - The per-leg force and disturbance amplitude, grouped over the six legs, carry
///   much of the SMC's peak leg error (S_T 0.59 [0.38, 0.95] and 0.45 [0.28, 0.70])
///   while no single leg's ρ reaches 0.25 in magnitude: the effect the Monte Carlo
///   report's per-column rank correlations miss (the peak is the worst of six legs,
///   and each leg's share is diluted over six columns and their interactions).
#[test]
#[ignore = "minutes: 1408 runs of the whole path"]
fn sensitivity_of_the_robustness_study_sees_what_spearman_misses() {
    let out = temp_dir("sobol-robustness");
    let o = hexrobust(&[
        "sensitivity",
        "studies/robustness.toml",
        "--base-samples",
        "64",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = read_json(&out.join("summary.json"));
    let lo = |f: &serde_json::Value| f["total"]["ci95"][0].as_f64().unwrap();
    let rho = |f: &serde_json::Value| f["spearman_rho"].as_f64().unwrap();
    let mean = output(&s, "smc", "mean_abs_error_sum_mm");
    let payload = factor(mean, "payload.mass_kg");
    // a total index whose interval starts above 0.4, and a rank correlation above 0.5
    assert!(lo(payload) > 0.4 && rho(payload) > 0.5, "{payload}");
    let peak = output(&s, "smc", "peak_leg_error_mm");
    for name in ["actuator.force_max_n", "disturbance.amplitude_n"] {
        let f = factor(peak, name);
        // an interval above 0.2 where |ρ| stays under 0.35 (0.35² = 12 % of the variance)
        assert!(lo(f) > 0.2 && rho(f).abs() < 0.35, "{name}: {f}");
    }
    let _ = std::fs::remove_dir_all(out);
}
