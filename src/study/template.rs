//! `hexrobust init`: a commented study file to start a platform of one's own from.
//!
//! The template gives every section and key with its unit and a working value (the
//! paper's platform, without the paper's figures or calibration claims); the optional
//! parts — dry friction, the explicit joint form, a CSV path, a Monte Carlo study —
//! are there commented out. It runs as written.

use crate::model::geometry::{Geometry, JointLayout};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// Why `init` wrote nothing.
#[derive(Debug, thiserror::Error)]
pub enum InitError {
    #[error("{0}: the file exists; give another path, or remove it first (init never overwrites a file)")]
    Exists(PathBuf),
    #[error("{0}: the directory it would be written in does not exist; create it first, or give a path in an existing directory")]
    NoDirectory(PathBuf),
    #[error("{path}: cannot write the study template: {cause}")]
    Io { path: PathBuf, cause: std::io::Error },
}

/// The symmetric layout the template starts from (the paper's, mm and degrees).
const R_BASE_MM: f64 = 170.0;
const R_PLATFORM_MM: f64 = 130.0;
const THETA_BASE_DEG: f64 = 96.0;
const THETA_PLATFORM_DEG: f64 = 23.0;

/// The name a study written to `path` gets: the file's stem where it is a valid study
/// name, else `my_hexapod`.
pub fn name_for(path: &Path) -> String {
    path.file_stem()
        .and_then(|s| s.to_str())
        .filter(|s| super::study_name_problem(s).is_none())
        .unwrap_or("my_hexapod")
        .to_string()
}

/// The template's joints in the explicit form: those of its symmetric layout (mm,
/// to the micrometre).
fn explicit_joints() -> (String, String) {
    let g = Geometry {
        layout: JointLayout::Symmetric {
            r_base_m: R_BASE_MM * 1e-3,
            r_platform_m: R_PLATFORM_MM * 1e-3,
            theta_base_rad: THETA_BASE_DEG.to_radians(),
            theta_platform_rad: THETA_PLATFORM_DEG.to_radians(),
        },
        home_height_m: 0.48,
        stroke_min_m: 0.3948,
        stroke_max_m: 0.598,
    };
    let j = g.joints::<f64>();
    let list = |pts: &[[f64; 3]; 6]| {
        pts.iter()
            .map(|p| {
                format!(
                    "[{:.3}, {:.3}, {:.3}]",
                    p[0] * 1e3 + 0.0,
                    p[1] * 1e3 + 0.0,
                    p[2] * 1e3 + 0.0
                )
            })
            .collect::<Vec<_>>()
            .join(", ")
    };
    (list(&j.base), list(&j.platform))
}

/// The commented study template, its study named `name`.
pub fn template(name: &str) -> String {
    let (base, platform) = explicit_joints();
    let mut t = String::new();
    let _ = write!(
        t,
        r#"# A hexrobust study: one Stewart platform, its leg actuators, a path and the leg
# controllers to compare. Units are in the key names (_mm, _deg, _kg, _n, _s, _hz, _w).
# Every value below is the paper's platform (hexrobust's first subject) as a starting
# point: replace them with your own. Lines starting with `# ` and a key are optional
# parts; remove the `# ` to use them.
#
#   hexrobust validate {name}.toml     # checks the file and that the path stays in the stroke
#   hexrobust run {name}.toml          # runs every controller, writes reports/{name}/

[study]
name = "{name}"                        # names the report directory, reports/<name>/
description = "My hexapod on its inspection path"
# calibrated = ["actuator.damping_n_s_per_m"]   # fields you fitted to measurements; the report marks them

[geometry]
# The joints, in one of two forms.
# (1) Symmetric: joints in pairs on two circles (the paper's eqs 3-6).
r_base_mm = {R_BASE_MM:.1}                # radius of the base joint circle
r_platform_mm = {R_PLATFORM_MM:.1}            # radius of the platform joint circle (smaller than the base's)
theta_base_deg = {THETA_BASE_DEG:.1}            # angle between the two joints of a base pair, in (0, 120)
theta_platform_deg = {THETA_PLATFORM_DEG:.1}        # angle between the two joints of a platform pair, in (0, 120)
# (2) Any layout: six [x, y, z] base joints in the base frame and six platform joints in
#     the platform frame (mm), leg 1 first; remove the four keys above to use it. These
#     are the symmetric form's joints:
# base_joints_mm = [{base}]
# platform_joints_mm = [{platform}]
home_height_mm = 480.0                 # platform frame above the base frame at home, pose (0, 0, h, 0, 0, 0)
stroke_min_mm = 394.8                  # leg length fully retracted (joint to joint)
stroke_max_mm = 598.0                  # leg length fully extended

[actuator]                             # one leg's electromechanical actuator, m x'' + b x' + k x = F_max d + p
mass_kg = 5.0                          # moving mass reflected to the rod
damping_n_s_per_m = 1020.0             # viscous friction and back-EMF; F_max / b is the no-load speed
stiffness_n_per_m = 0.0                # return spring (0 for a lead screw)
force_max_n = 150.0                    # force at full duty
power_max_w = 23.5                     # electrical power at full duty
# pwm_deadband = 0.0                   # optional: fraction of full duty the PWM stage loses, in [0, 1)
# electrical_time_constant_ms = 0.0    # optional: the motor's L/R (0: instantaneous)
# backlash_mm = 0.0                    # optional: lost motion between screw and nut

[payload]
mass_kg = 3.0                          # top plate and what it carries
com_offset_mm = [0.0, 0.0, 40.0]       # its centre of mass in the platform frame
gravity_m_s2 = 9.81

[disturbance]                          # an unmodelled force on every leg, A sin(2 pi f t + phase)
amplitude_n = 0.43
frequency_hz = 0.5

# [friction]                           # optional: dry friction and the lead screw (without it the plant is only viscous)
# coulomb_n = 1.0                      # sliding friction
# breakaway_n = 1.67                   # static friction, at least coulomb_n
# stribeck_velocity_mm_s = 2.0         # speed below which friction rises to breakaway
# [friction.screw]                     # the lead screw as its data sheet gives it; its efficiencies are derived
# lead_mm = 2.0                        # advance per turn
# mean_diameter_mm = 7.0               # pitch diameter (or lead_angle_deg)
# friction_coefficient = 0.1014        # flank friction, about 0.1 for lubricated steel on bronze (or friction_angle_deg)
# thread_half_angle_deg = 14.5         # 14.5 acme, 15 metric trapezoidal, 0 square

# [initial]                          # optional: where the legs stand at t = 0 (without it: on the first set-point)
# pose_offset_mm = [0.0, 0.0, 1.5]     # the platform's initial position minus the path's first
# pose_offset_deg = [0.0, 0.0, 0.0]    # and its orientation (alpha, beta, gamma)
# leg_offsets_mm = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # each leg's extension minus its first set-point (adds)

[sensor]
resolution_bits = 12                   # leg extension read as counts over the stroke
noise_counts = 0.5                     # RMS noise, counts
velocity_cutoff_hz = 30.0              # low-pass of the velocity estimate, below half the control rate

[simulation]
control_rate_hz = 1000.0               # the controllers' rate
log_rate_hz = 50.0                     # pose frames (forward kinematics) per second; divides the control rate
substeps = 2                           # RK4 steps per control period
seed = 1                               # sensor noise key

[trajectory]
# The path, in one of two forms.
# (1) The inspection path: hold, sweep +x, step in z, sweep -x, hold.
start_x_mm = -50.0                     # start pose of the platform frame in the base frame
start_y_mm = 0.0
start_z_mm = 480.0
orientation_deg = [0.0, 0.0, 0.0]      # alpha, beta, gamma (R = Rz(alpha) Ry(beta) Rx(gamma)), held
hold_start_s = 0.5
sweep_length_mm = 100.0
sweep_speed_mm_s = 20.3
sweep_blend_s = 0.5                    # raised-cosine speed ramps at each end of a move
z_step_mm = 40.0
z_speed_mm_s = 4.0
z_blend_s = 1.0
hold_between_s = 0.5
hold_end_s = 0.5
# (2) Your own path: a CSV of poses over time, relative to this file, with the header
#     t_s,x_mm,y_mm,z_mm,alpha_deg,beta_deg,gamma_deg (first t_s = 0, increasing),
#     joined by cubic splines; remove the inspection keys above to use it.
# csv = "{name}.csv"

[controllers.pi]                       # the vendor's PI on each leg (law = "pi" by the table's name)
p_per_mm = 0.04                        # duty per mm of error
i_per_mm_s = 0.02                      # duty per mm s of integrated error
# The firmware's form (optional; these are the defaults, the law as the paper is run):
# anti_windup = "clamp"                # or "conditional" (no integration while saturated further), "none"
# integrator_deadband_mm = 0.0         # no integration while |error| is below it
# integral_leak_per_s = 0.0            # leaky integrator: d(integral)/dt = e - leak * integral
# output_deadband = 0.0                # a command below this fraction of full duty is sent as 0

[controllers.smc]                      # sliding mode control on each leg
lambda_p_per_s = 400.0                 # s = e' + lambda_p e + lambda_i integral(e)
lambda_i_per_s2 = 20.0
eta = 0.13                             # switching gain, fraction of full duty
phi_mm_s = 250.0                       # boundary layer of tanh(s / phi)
switching = "tanh"                     # or "sign"

[focus]
z_tolerance_mm = 1.0                   # a frame is in focus while |z error| is within this

# A robustness study: sample platforms from tolerances and run each under every controller.
# [montecarlo]
# instances = 200
# sampler = "latin_hypercube"
# seed = 7
# [[montecarlo.spec]]
# name = "out of focus"
# metric = "focus_yield_fraction"
# below = 0.99
# [uncertainty.actuator]
# mass_kg = {{ percent = 10 }}
# [uncertainty.payload]
# mass_kg = {{ range = [2.0, 4.0] }}
"#
    );
    t
}

/// Writes the template for a study named after `path` ([`name_for`]) to `path`,
/// refusing a file that exists. Returns the study's name.
///
/// The text goes to a temporary sibling first (created new, never an existing file),
/// which takes the name `path` only once it is whole and on disk, and only if `path`
/// is still free: a full disk or a crash leaves no half study that the next `init`
/// would refuse as existing, and the temporary is removed on failure.
pub fn init(path: &Path) -> Result<String, InitError> {
    let name = name_for(path);
    let io = |cause| InitError::Io {
        path: path.into(),
        cause,
    };
    let exists = |e: &std::io::Error| e.kind() == std::io::ErrorKind::AlreadyExists;
    if std::fs::symlink_metadata(path).is_ok() {
        return Err(InitError::Exists(path.into()));
    }
    let (tmp, mut f) = temporary_sibling(path).map_err(|e| {
        let dir = path
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        if e.kind() == std::io::ErrorKind::NotFound && !dir.is_dir() {
            InitError::NoDirectory(path.into())
        } else {
            io(e)
        }
    })?;
    let written = f
        .write_all(template(&name).as_bytes())
        .and_then(|()| f.sync_all());
    drop(f);
    let placed = written.and_then(|()| place_new(&tmp, path));
    let _ = std::fs::remove_file(&tmp);
    match placed {
        Ok(()) => Ok(name),
        Err(e) if exists(&e) => Err(InitError::Exists(path.into())),
        Err(e) => Err(io(e)),
    }
}

/// A new file beside `path`, hidden and named after it (`.NAME.hexrobust-init-PID-N`),
/// created with `O_CREAT|O_EXCL` so that no existing file is ever opened.
fn temporary_sibling(path: &Path) -> std::io::Result<(PathBuf, std::fs::File)> {
    let file = path
        .file_name()
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, "the path names no file"))?;
    let dir = path.parent().unwrap_or(Path::new(""));
    let mut n = 0u32;
    loop {
        let mut tmp_name = std::ffi::OsString::from(".");
        tmp_name.push(file);
        tmp_name.push(format!(".hexrobust-init-{}-{n}", std::process::id()));
        let tmp = dir.join(tmp_name);
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
        {
            Ok(f) => return Ok((tmp, f)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && n < 100 => n += 1,
            Err(e) => return Err(e),
        }
    }
}

/// Gives the whole file `tmp` the name `path`, failing with `AlreadyExists` rather
/// than replacing a file that appeared there meanwhile (a hard link never replaces;
/// where the file system has none, a rename after a last check).
fn place_new(tmp: &Path, path: &Path) -> std::io::Result<()> {
    match std::fs::hard_link(tmp, path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Err(e),
        Err(_) if std::fs::symlink_metadata(path).is_ok() => Err(std::io::ErrorKind::AlreadyExists.into()),
        Err(_) => std::fs::rename(tmp, path),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::Study;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("hexrobust-init-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn the_template_is_a_valid_study_whose_path_stays_in_the_stroke() {
        let s = Study::parse(&template("mine"), Path::new("mine.toml")).unwrap();
        assert_eq!(s.name, "mine");
        assert!(s.paper.is_none() && s.calibrated.is_empty());
        assert!(s.montecarlo.is_none());
        s.setpoints().unwrap();
    }

    /// Every key of the paper's study is in the template, given or commented out, so
    /// that the template documents the whole file format.
    #[test]
    fn the_template_names_every_key_of_a_study() {
        let t = template("mine");
        let paper: toml::Table = toml::from_str(include_str!("../../studies/paper.toml")).unwrap();
        for (section, body) in &paper {
            if section == "paper" {
                continue; // the paper's own figures: not a user's
            }
            let toml::Value::Table(body) = body else { continue };
            for (key, v) in body {
                if let toml::Value::Table(inner) = v {
                    // a table of its own (a controller) is given; the optional screw of
                    // the optional [friction] is commented out with it
                    for k in inner.keys() {
                        assert!(
                            t.contains(&format!("\n{k} = "))
                                || (section == "friction" && t.contains(&format!("\n# {k} = "))),
                            "{section}.{key}.{k}"
                        );
                    }
                } else {
                    assert!(
                        t.contains(&format!("\n{key} = ")) || t.contains(&format!("\n# {key} = ")),
                        "{section}.{key}"
                    );
                }
            }
        }
        for k in ["base_joints_mm", "platform_joints_mm", "csv"] {
            assert!(t.contains(&format!("\n# {k} = ")), "{k}");
        }
    }

    /// The PI's firmware keys are in the template, commented out at their defaults:
    /// uncommented, the study's PI is the one without them.
    #[test]
    fn the_templates_pi_firmware_keys_are_the_defaults() {
        let t = template("mine");
        let keys = [
            "anti_windup",
            "integrator_deadband_mm",
            "integral_leak_per_s",
            "output_deadband",
        ];
        let mut given = 0;
        let uncommented: String = t
            .lines()
            .map(|line| match line.strip_prefix("# ") {
                Some(rest) if keys.iter().any(|k| rest.starts_with(&format!("{k} ="))) => {
                    given += 1;
                    format!("{rest}\n")
                }
                _ => format!("{line}\n"),
            })
            .collect();
        assert_eq!(given, keys.len());
        let pi = |s: &Study| {
            s.controllers
                .iter()
                .find(|c| c.name == "pi")
                .map(|c| c.controller)
                .unwrap()
        };
        let a = Study::parse(&t, Path::new("mine.toml")).unwrap();
        let b = Study::parse(&uncommented, Path::new("mine.toml")).unwrap();
        assert_eq!(pi(&a), pi(&b));
        for k in keys {
            assert!(
                crate::model::controller::pi::KEYS.iter().any(|key| key.name == k),
                "{k}"
            );
        }
    }

    /// The template's optional parts are valid too: the explicit joints (the symmetric
    /// form's, to the micrometre), dry friction, and the Monte Carlo study.
    #[test]
    fn the_templates_optional_parts_work_when_uncommented() {
        let t = template("mine");
        let symmetric = Study::parse(&t, Path::new("mine.toml")).unwrap();
        let mut explicit = String::new();
        for line in t.lines() {
            let l = if line.starts_with("r_") || line.starts_with("theta_") {
                format!("# {line}")
            } else if let Some(rest) = line.strip_prefix("# ").filter(|r| {
                r.starts_with("base_joints_mm")
                    || r.starts_with("platform_joints_mm")
                    || r.starts_with("[friction]")
                    || r.starts_with("[friction.screw]")
                    || [
                        "coulomb_n",
                        "breakaway_n",
                        "stribeck",
                        "lead_mm",
                        "mean_diameter_mm",
                        "friction_coefficient",
                        "thread_half_angle",
                    ]
                    .iter()
                    .any(|k| r.starts_with(k))
                    || r.starts_with("[montecarlo]")
                    || r.starts_with("[[montecarlo.spec]]")
                    || r.starts_with("[uncertainty")
                    || [
                        "instances",
                        "sampler",
                        "seed",
                        "name",
                        "metric",
                        "below",
                        "mass_kg",
                    ]
                    .iter()
                    .any(|k| r.starts_with(&format!("{k} =")))
            }) {
                rest.to_string()
            } else {
                line.to_string()
            };
            explicit.push_str(&l);
            explicit.push('\n');
        }
        let s = Study::parse(&explicit, Path::new("mine.toml")).unwrap();
        assert!(matches!(s.geometry.layout, JointLayout::Explicit { .. }));
        assert!(s.friction.coulomb_n > 0.0 && s.montecarlo.is_some());
        // the screw is the paper study's: self-locking, η_b = −0.15
        assert!(s.screw.is_some() && (s.friction.backdrive_efficiency + 0.15).abs() < 1e-3);
        let (a, b) = (s.geometry.joints::<f64>(), symmetric.geometry.joints::<f64>());
        for leg in 0..6 {
            for k in 0..3 {
                assert!((a.base[leg][k] - b.base[leg][k]).abs() <= 0.5e-6);
                assert!((a.platform[leg][k] - b.platform[leg][k]).abs() <= 0.5e-6);
            }
        }
    }

    #[test]
    fn init_writes_the_template_once_and_never_overwrites() {
        let d = scratch("once");
        let f = d.join("bench_rig.toml");
        assert_eq!(init(&f).unwrap(), "bench_rig");
        let s = Study::load(&f).unwrap();
        assert_eq!(s.name, "bench_rig");
        std::fs::write(&f, "mine").unwrap();
        let e = init(&f).unwrap_err();
        assert!(matches!(e, InitError::Exists(_)), "{e}");
        assert!(e.to_string().contains("never overwrites"), "{e}");
        assert_eq!(std::fs::read_to_string(&f).unwrap(), "mine");
        // no temporary is left beside it
        let left: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(left, [std::ffi::OsString::from("bench_rig.toml")]);
        // a dangling link is a file that exists too: init writes nothing through it
        let link = d.join("link.toml");
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(d.join("nowhere.toml"), &link).unwrap();
            assert!(matches!(init(&link).unwrap_err(), InitError::Exists(_)));
            assert!(!d.join("nowhere.toml").exists());
        }
        // a directory that does not exist is named as such
        let e = init(&d.join("no_such_dir").join("x.toml")).unwrap_err();
        assert!(matches!(e, InitError::NoDirectory(_)), "{e}");
        // a file name that is no study name gives the default one
        assert_eq!(name_for(Path::new(".hidden.toml")), "my_hexapod");
        let _ = std::fs::remove_dir_all(d);
    }
}
