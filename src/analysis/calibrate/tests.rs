use super::*;
use std::path::Path;

fn with_calibration(s: &Study, table: &str) -> Study {
    Study::parse(&format!("{}\n{table}", s.to_toml()), &s.source)
        .expect("the study with [calibration] validates")
}

fn short() -> Study {
    Study::load(Path::new("tests/fixtures/calibrate_short.toml")).expect("the fixture validates")
}

/// The sliding screw's relations: the back-drive efficiency is zero exactly where the
/// friction angle reaches the lead angle, and the pair matches the closed forms of
/// the friction angle it came from.
#[test]
fn backdrive_follows_the_screw_of_the_forward_efficiency() {
    for lambda_deg in [2.0f64, 3.643, 7.0] {
        let l = lambda_deg.to_radians();
        // φ = λ: η_f = tan λ / tan 2λ, η_b = 0
        let eta_f = l.tan() / (2.0 * l).tan();
        assert!(backdrive_of(eta_f, lambda_deg).abs() < 1e-12);
        for mu in [0.05f64, 0.1, 0.2] {
            let phi = mu.atan();
            let f = l.tan() / (l + phi).tan();
            let b = (l - phi).tan() / l.tan();
            assert!(
                (backdrive_of(f, lambda_deg) - b).abs() < 1e-12,
                "λ {lambda_deg}, μ {mu}"
            );
            // self-locking (φ > λ) has η_f < 1/2
            if phi > l {
                assert!(b < 0.0 && f < 0.5);
            }
        }
    }
}

#[test]
fn fields_with_an_index_are_read_set_and_created() {
    let mut t: toml::Table = toml::from_str("[a]\nx = 1\nv = [1.0, 2.0, 3.0]\n").unwrap();
    assert_eq!(number_at(&t, "a.x"), Some(1.0));
    assert_eq!(number_at(&t, "a.v[1]"), Some(2.0));
    assert_eq!(number_at(&t, "a.v[3]"), None);
    set_at(&mut t, "a.v[2]", toml::Value::Float(9.0), 0).unwrap();
    assert_eq!(number_at(&t, "a.v[2]"), Some(9.0));
    set_at(&mut t, "b.c.w[2]", toml::Value::Float(-1.5), 3).unwrap();
    assert_eq!(t["b"]["c"]["w"].as_array().unwrap().len(), 3);
    assert_eq!(number_at(&t, "b.c.w[2]"), Some(-1.5));
    assert_eq!(number_at(&t, "b.c.w[0]"), Some(0.0));
    assert!(set_at(&mut t, "a.v[7]", toml::Value::Float(1.0), 0).is_err());
    assert!(set_at(&mut t, "a.x.y", toml::Value::Float(1.0), 0).is_err());
    remove_at(&mut t, "a.x");
    assert_eq!(number_at(&t, "a.x"), None);
}

#[test]
fn unit_box_maps_linearly_or_by_decades() {
    let mut p = bounded(
        &structures::all_parameters()[0].clone(),
        &Shape {
            only: None,
            bounds: &Default::default(),
        },
        Path::new("x"),
    )
    .unwrap();
    assert!(p.log, "actuator mass spans two decades");
    let mid = p.to_value(0.5);
    assert!((mid - (p.lo * p.hi).sqrt()).abs() < 1e-12);
    assert!((p.to_unit(mid) - 0.5).abs() < 1e-12);
    p.log = false;
    assert_eq!(p.to_value(0.25), p.lo + 0.25 * (p.hi - p.lo));
    assert_eq!(p.to_unit(p.hi * 2.0), 1.0, "outside values clamp onto the box");
}

/// On this build the study gives efficiencies, and no key of the candidate elements:
/// `base` fits the efficiency with the back-drive derived (or the screw), restart 0
/// starts from the study's values clamped into their ranges, and the coupled
/// structure resolves.
#[test]
fn structures_resolve_against_the_study() {
    let s = short();
    let shape = Shape {
        only: None,
        bounds: &Default::default(),
    };
    let t = s.written_table();
    let base = resolve(structures::structure("base").unwrap(), &s, &shape, &t)
        .unwrap()
        .unwrap();
    assert_eq!(base.len(), 1);
    let names: Vec<&str> = base[0].params.iter().map(|p| p.name.as_str()).collect();
    let has_screw = t["friction"].get("screw").is_some();
    assert_eq!(names.len(), if has_screw { 12 } else { 11 }, "{names:?}");
    assert!(names.contains(&"friction.breakaway_ratio"));
    assert_eq!(names.contains(&"friction.forward_efficiency"), !has_screw);
    for p in &base[0].params {
        assert!(p.lo < p.hi && !p.source.is_empty(), "{p:?}");
    }
    // the study's own values start restart 0
    let mass = base[0]
        .params
        .iter()
        .position(|p| p.name == "actuator.mass_kg")
        .unwrap();
    // (clamped into the documented range: the study's 5 kg lies below it)
    let pm = &base[0].params[mass];
    let expected = 5.0f64.clamp(pm.lo, pm.hi);
    assert!((pm.to_value(base[0].start[mass]) - expected).abs() < 1e-9 * expected);
    // the coupled plant is built in: the structure resolves to one variant
    let coupled = resolve(structures::structure("coupled").unwrap(), &s, &shape, &t).unwrap();
    assert_eq!(coupled.expect("the coupled structure resolves").len(), 1);
}

/// The edited study carries the ratio and the screw's derived pair, and F_s ≥ F_c.
#[test]
fn derived_parameters_are_consistent_by_construction() {
    let s = short();
    let shape = Shape {
        only: None,
        bounds: &Default::default(),
    };
    let v = resolve(
        structures::structure("base").unwrap(),
        &s,
        &shape,
        &s.written_table(),
    )
    .unwrap()
    .unwrap()
    .remove(0);
    let mut values: Vec<f64> = v.params.iter().map(|p| p.to_value(0.3)).collect();
    let ratio = v
        .params
        .iter()
        .position(|p| p.name == "friction.breakaway_ratio")
        .unwrap();
    let coulomb = v
        .params
        .iter()
        .position(|p| p.name == "friction.coulomb_n")
        .unwrap();
    values[ratio] = 1.4;
    values[coulomb] = 6.0;
    let t = edited(&v, &values).unwrap();
    assert!((number_at(&t, "friction.breakaway_n").unwrap() - 8.4).abs() < 1e-12);
    if let Some(i) = v
        .params
        .iter()
        .position(|p| p.name == "friction.forward_efficiency")
    {
        let f = values[i];
        let b = number_at(&t, "friction.backdrive_efficiency").unwrap();
        assert_eq!(b, backdrive_of(f, structures::FIXED_LEAD_ANGLE_DEG));
    }
    study_of(&t, &s.source).expect("the edited study validates");
}

/// The objective's terms from the runs' own figures, recomputed by hand.
#[test]
fn terms_are_the_relative_misses_and_the_violations() {
    let s = short();
    let paper = s.paper.clone().unwrap();
    let runs = paper_runs(&s, Plant::Decoupled).unwrap();
    let count = s.geometry.stroke_m() * 1e3 / 4095.0;
    let sc = score(&paper, (&runs[0].0, &runs[0].1), (&runs[1].0, &runs[1].1), count);
    let pi = runs[0].0.mean_abs_error_sum_mm;
    assert_eq!(sc.figures[0], pi);
    assert!((sc.terms[0] - ((pi - 3.45) / 3.45).powi(2)).abs() < 1e-15);
    let peak = runs[1].1.peak_moving_mm;
    let want = ((peak - 0.5).max(0.0) / 0.5).powi(2);
    assert!((sc.terms[9] - want).abs() < 1e-15);
    // a qualitative term is zero exactly where its target is met
    for i in [4, 5, 9] {
        assert_eq!(sc.terms[i] == 0.0, sc.met[i], "target {i}: {:?}", sc.checks[i]);
    }
    assert_eq!(
        sc.met.to_vec(),
        sc.checks.iter().map(|c| c.met).collect::<Vec<_>>()
    );
}

#[test]
fn practically_the_same_violation_is_zero_inside_the_allowance_and_grows_outside() {
    let paper = PaperFigures {
        pi_mean_abs_error_sum_mm: 3.45,
        smc_mean_abs_error_sum_mm: 0.78,
        pi_peak_leg_error_mm: 2.0,
        smc_peak_leg_error_mm: 0.5,
        pi_mean_power_w: 9.41,
        smc_mean_power_w: 9.62,
    };
    let runs = paper_runs(&short(), Plant::Decoupled).unwrap();
    let (m, f) = (&runs[0].0, runs[0].1);
    let with_holds = |a: f64, b: f64| {
        let (mut fa, mut fb) = (f, f);
        fa.holds_mm = a;
        fb.holds_mm = b;
        score(&paper, (m, &fa), (m, &fb), 0.01).terms[5]
    };
    assert_eq!(with_holds(1.0, 0.8), 0.0);
    // 1.0 against 0.5: allowance 0.25, excess 0.25, over the larger 1.0
    assert!((with_holds(1.0, 0.5) - 0.0625).abs() < 1e-15);
    assert!(with_holds(1.0, 0.2) > with_holds(1.0, 0.5));
}

/// A small fit: every best point inside its bounds, the result the same on a second
/// run, the objective no worse than the study's own start.
#[test]
fn a_small_fit_stays_in_bounds_and_repeats() {
    let s = short();
    let req = Request {
        structures: Some(vec!["base".into(), "pwm".into()]),
        evaluations: Some(16),
        restarts: Some(2),
        seed: Some(3),
    };
    let p = plan(&s, &req).unwrap();
    let a = calibrate(&s, &p, &|_, _| {}).unwrap();
    let b = calibrate(&s, &p, &|_, _| {}).unwrap();
    assert_eq!(a, b);
    // both structures are in this build
    assert!(a.skipped.is_empty(), "{:?}", a.skipped);
    let base = &a.structures[0];
    assert_eq!(base.structure, "base");
    for v in &base.parameters {
        assert!(v.lo <= v.value && v.value <= v.hi, "{v:?}");
    }
    assert!(base.objective <= base.restarts[0].start_objective);
    assert_eq!(base.evaluations_count, 32);
    // the later restart starts round the best point, never from the study again
    assert!(base.restarts[1].start.starts_with("round the best point"));
    // pwm is nested on base: its first point is base's best with no deadband, so it
    // starts where base ended and ends no worse
    let pwm = &a.structures[1];
    assert_eq!(pwm.restarts[0].start, "the best point of base");
    assert_eq!(pwm.restarts[0].start_objective, base.objective);
    assert!(pwm.objective <= base.objective);
    for (q, b) in pwm.parameters.iter().zip(&base.parameters) {
        assert_eq!(q.parameter, b.parameter, "base's parameters come first");
    }
    assert_eq!(base.targets.len(), 10);
    assert_eq!(base.met_count, base.targets.iter().filter(|t| t.met).count());
    let c = &a.compatibility;
    // every point of every structure (base and pwm) counts
    let all: usize = a.structures.iter().map(|s| s.evaluations_count).sum();
    assert_eq!(c.points_count + c.infeasible_points_count, all);
    for i in 0..10 {
        assert_eq!(c.met_together_count[i][i], c.met_alone_count[i]);
    }
    let sens = a.sensitivity.as_ref().unwrap();
    assert_eq!(sens.parameters.len(), base.parameters.len());
    assert_eq!(sens.plus_change.len(), base.parameters.len());
    // the written study validates and carries the best values
    let text = study_with(&s, &a, base).unwrap();
    let again = Study::parse(&text, &s.source).unwrap();
    let t = again.written_table();
    for v in &base.parameters {
        if v.parameter == "friction.breakaway_ratio" {
            continue;
        }
        assert_eq!(number_at(&t, &v.parameter), Some(v.value), "{}", v.parameter);
    }
    assert!(text.contains("CALIBRATION result"));
}

#[test]
fn bad_settings_are_refused_with_the_fix() {
    let s = short();
    let e = |r: Request| plan(&s, &r).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(e(Request {
        structures: Some(vec!["nope".into()]),
        ..Request::default()
    })
    .contains("`nope` is not a model structure"));
    assert!(e(Request {
        evaluations: Some(0),
        ..Request::default()
    })
    .contains("--evaluations 0"));
    assert!(e(Request {
        restarts: Some(MAX_RESTARTS + 1),
        ..Request::default()
    })
    .contains("--restarts"));
    let narrow = with_calibration(&s, "[calibration.bounds]\n\"friction.coulomb_n\" = [1.0, 8.0]\n");
    let r = calibrate(&narrow, &plan(&narrow, &Request::default()).unwrap(), &|_, _| {});
    assert!(r
        .unwrap_err()
        .to_string()
        .contains("calibration.bounds.\"friction.coulomb_n\""));
}

#[test]
fn the_studys_calibration_table_sets_weights_and_parameters() {
    let s = with_calibration(
        &short(),
        "[calibration]\nstructures = [\"base\"]\nparameters = [\"friction.coulomb_n\", \"controllers.smc.eta\"]\nevaluations = 6\nrestarts = 1\n[calibration.weights]\npi_mean_error_mm = 0.0\n",
    );
    let p = plan(&s, &Request::default()).unwrap();
    assert_eq!((p.evaluations, p.restarts), (6, 1));
    assert_eq!(p.weights[0], 0.0);
    assert!(p.weights[1..].iter().all(|w| *w == 1.0));
    let r = calibrate(&s, &p, &|_, _| {}).unwrap();
    assert_eq!(r.structures.len(), 1);
    let names: Vec<&str> = r.structures[0]
        .parameters
        .iter()
        .map(|v| v.parameter.as_str())
        .collect();
    assert_eq!(names, ["friction.coulomb_n", "controllers.smc.eta"]);
    assert!(r.structures[0].feasible, "{:?}", r.structures[0].missed);
    assert_eq!(r.structures[0].targets[0].weighted_term, 0.0);
    let bad = with_calibration(&short(), "[calibration.weights]\nnot_a_target = 1.0\n");
    assert!(plan(&bad, &Request::default())
        .err()
        .unwrap()
        .to_string()
        .contains("calibration.weights.not_a_target"));
}

/// The derived efficiencies' penalty: zero for the paper's self-locking screw, and for
/// a back-drivable one (a 2 mm lead on a 3 mm diameter, λ = 12°) the squared distance
/// outside each documented range in units of its width.
#[test]
fn a_screw_whose_derived_efficiencies_leave_their_ranges_is_penalised() {
    let paper = Study::load(Path::new("studies/paper.toml")).unwrap();
    assert_eq!(derived_violation(&paper), 0.0);
    let text = std::fs::read_to_string("studies/paper.toml")
        .unwrap()
        .replace("mean_diameter_mm = 7.0", "mean_diameter_mm = 3.0");
    let s = Study::parse(&text, &paper.source).unwrap();
    let (f, b) = (s.friction.forward_efficiency, s.friction.backdrive_efficiency);
    assert!(b > 0.0, "λ = 12° back-drives: η_b {b}");
    let rf = range_of("friction.forward_efficiency").unwrap();
    let rb = range_of("friction.backdrive_efficiency").unwrap();
    let out = |v: f64, lo: f64, hi: f64| ((lo - v).max(v - hi).max(0.0) / (hi - lo)).powi(2);
    let expected = out(f, rf.lo, rf.hi) + out(b, rb.lo, rb.hi);
    assert!(expected > 0.0);
    assert!((derived_violation(&s) - expected).abs() < 1e-15);
}
