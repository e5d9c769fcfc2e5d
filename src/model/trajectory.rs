//! The paths a platform can follow — the inspection path of the paper's Section 4, or
//! poses sampled over time (a CSV) joined by cubic splines — and the leg set-points
//! they give.
//!
//! The platform holds, sweeps along +x at a constant speed, steps in z to the next scan
//! level, sweeps back along −x, and holds again; orientation stays constant. Each move
//! is a *blended* move: the speed rises from 0 to its cruise value `V` along a raised
//! cosine over the blend time `T_b`, cruises, and falls back the same way,
//!
//! ```text
//! v(τ) = V (1 − cos(π τ / T_b)) / 2,   a(τ) = (π V / 2 T_b) sin(π τ / T_b)   (0 ≤ τ ≤ T_b)
//! ```
//!
//! so acceleration is continuous and the set-point's second derivative exists. A move
//! of length `D` takes `D / V + T_b`.
//!
//! A path of sampled poses ([`PoseSpline`]) interpolates each of the six coordinates
//! by a cubic spline through the samples, clamped to zero rate at the first and the
//! last sample (the platform starts and ends at rest, as a hold does). The kernel needs
//! each leg's `l_d`, `l̇_d` and `l̈_d` at every control step; a cubic spline is the
//! lowest-order interpolant whose second derivative is continuous, so `l̈_d` has no
//! jumps at the samples (only its slope, the jerk, does).
//!
//! Leg set-points follow from inverse kinematics. The leg vector
//! `q = d + R p − b` moves as `q̇ = ḋ + Ṙ p`, `q̈ = d̈ + R̈ p` (Ṙ and R̈ from the
//! Euler-angle rates, [`kinematics::rotation_rates`]; both vanish at constant
//! orientation, as on the inspection path, where `q̇ = ḋ` and `q̈ = d̈`), so
//!
//! ```text
//! l = |q|,   l̇ = q̂ · q̇,   l̈ = (|q̇|² − l̇²) / l + q̂ · q̈ .
//! ```
//!
//! The load each leg carries is computed here too: the platform and camera (mass M,
//! centre of mass `c` in frame P) need the wrench `M [a + g ẑ ; (R c) × (a + g ẑ)]`,
//! which the leg forces `f` supply through `Jᵀ f = w` (J of eq 13). `a = d̈ + R̈ c` is
//! the acceleration of the centre of mass (`d̈` at constant orientation); the payload is
//! a point mass there, its inertia about its own centre left out (a study gives no
//! inertia tensor). The perturbation
//! on actuator i is `p_i = −f_i`: the weight pushes the legs shorter, which helps
//! retraction and impedes extension, as the paper notes.

use crate::model::geometry::{Geometry, Joints};
use crate::model::kinematics::{self, add, cross, dot, mat_vec, norm, rotation, scale, FkOptions, Pose};
use crate::model::linalg::solve6;

/// The most control steps one run may have: the path's duration × the control rate,
/// plus the first set-point. 4,000,000 is 4,000 s at 1 kHz, over 200 times the
/// paper's 18 s path; step indices stay far inside the `u32` the kernels count in.
pub const MAX_CONTROL_STEPS: u64 = 4_000_000;

/// One blended move along one axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Move {
    /// 0 = x, 1 = y, 2 = z.
    pub axis: usize,
    /// Start time (s).
    pub start_s: f64,
    /// Signed distance (m).
    pub distance_m: f64,
    /// Cruise speed (m/s, positive).
    pub speed_m_s: f64,
    /// Blend time (s).
    pub blend_s: f64,
}

impl Move {
    /// Duration of the move (s).
    pub fn duration_s(&self) -> f64 {
        self.distance_m.abs() / self.speed_m_s + self.blend_s
    }

    /// Displacement, velocity and acceleration along the axis at time `t` (s).
    pub fn eval(&self, t: f64) -> (f64, f64, f64) {
        let dir = self.distance_m.signum();
        let d = self.distance_m.abs();
        let v = self.speed_m_s;
        let tb = self.blend_s;
        let total = self.duration_s();
        let tau = t - self.start_s;
        if tau <= 0.0 {
            return (0.0, 0.0, 0.0);
        }
        if tau >= total {
            return (self.distance_m, 0.0, 0.0);
        }
        let w = std::f64::consts::PI / tb;
        // distance covered in a ramp over τ: ∫ V(1 − cos wτ)/2 = V/2 (τ − sin(wτ)/w)
        let ramp = |tau: f64| {
            (
                v / 2.0 * (tau - (w * tau).sin() / w),
                v / 2.0 * (1.0 - (w * tau).cos()),
                v / 2.0 * w * (w * tau).sin(),
            )
        };
        let (s, sv, sa) = if tau < tb {
            ramp(tau)
        } else if tau <= total - tb {
            (v * tb / 2.0 + v * (tau - tb), v, 0.0)
        } else {
            let (r, rv, ra) = ramp(total - tau);
            (d - r, rv, -ra)
        };
        (dir * s, dir * sv, dir * sa)
    }
}

/// The whole path: a start pose and the moves from it.
#[derive(Clone, Debug, PartialEq)]
pub struct Path {
    /// Start pose: metres, radians. Orientation stays at its start value.
    pub start: Pose<f64>,
    pub moves: Vec<Move>,
    /// Total duration (s).
    pub duration_s: f64,
}

/// Parameters of the paper's inspection path.
#[derive(Clone, Debug, PartialEq)]
pub struct InspectionPath {
    pub start: Pose<f64>,
    pub hold_start_s: f64,
    pub sweep_length_m: f64,
    pub sweep_speed_m_s: f64,
    pub sweep_blend_s: f64,
    pub z_step_m: f64,
    pub z_speed_m_s: f64,
    pub z_blend_s: f64,
    pub hold_between_s: f64,
    pub hold_end_s: f64,
}

impl InspectionPath {
    /// The moves: hold, +x sweep, hold, z step, hold, −x sweep, hold.
    pub fn path(&self) -> Path {
        let mut t = self.hold_start_s;
        let mut moves = Vec::new();
        let mut push = |axis, distance_m, speed_m_s, blend_s, t: &mut f64, hold: f64| {
            let m = Move {
                axis,
                start_s: *t,
                distance_m,
                speed_m_s,
                blend_s,
            };
            *t += m.duration_s() + hold;
            moves.push(m);
        };
        push(
            0,
            self.sweep_length_m,
            self.sweep_speed_m_s,
            self.sweep_blend_s,
            &mut t,
            self.hold_between_s,
        );
        push(
            2,
            self.z_step_m,
            self.z_speed_m_s,
            self.z_blend_s,
            &mut t,
            self.hold_between_s,
        );
        push(
            0,
            -self.sweep_length_m,
            self.sweep_speed_m_s,
            self.sweep_blend_s,
            &mut t,
            0.0,
        );
        Path {
            start: self.start,
            moves,
            duration_s: t + self.hold_end_s,
        }
    }
}

impl Path {
    /// Pose, velocity and acceleration of the platform origin at `t` (s).
    pub fn eval(&self, t: f64) -> (Pose<f64>, [f64; 3], [f64; 3]) {
        let mut pose = self.start;
        let mut vel = [0.0; 3];
        let mut acc = [0.0; 3];
        for m in &self.moves {
            let (s, v, a) = m.eval(t);
            pose[m.axis] += s;
            vel[m.axis] += v;
            acc[m.axis] += a;
        }
        (pose, vel, acc)
    }
}

/// What a platform follows: the moves of the inspection path, or sampled poses joined
/// by splines.
#[derive(Clone, Debug, PartialEq)]
pub enum Trajectory {
    Moves(Path),
    Poses(PoseSpline),
}

impl From<Path> for Trajectory {
    fn from(p: Path) -> Trajectory {
        Trajectory::Moves(p)
    }
}

impl Trajectory {
    /// Total duration (s).
    pub fn duration_s(&self) -> f64 {
        match self {
            Trajectory::Moves(p) => p.duration_s,
            Trajectory::Poses(s) => s.duration_s(),
        }
    }

    /// The pose at t = 0 (m, rad).
    pub fn start(&self) -> Pose<f64> {
        match self {
            Trajectory::Moves(p) => p.start,
            Trajectory::Poses(s) => s.eval(0.0).0,
        }
    }

    /// Pose, its rate and its second derivative at `t` (s): `[x y z α β γ]` in m and
    /// rad, per s and per s².
    pub fn eval(&self, t: f64) -> (Pose<f64>, [f64; 6], [f64; 6]) {
        match self {
            Trajectory::Moves(p) => {
                let (pose, v, a) = p.eval(t);
                (
                    pose,
                    [v[0], v[1], v[2], 0.0, 0.0, 0.0],
                    [a[0], a[1], a[2], 0.0, 0.0, 0.0],
                )
            }
            Trajectory::Poses(s) => s.eval(t),
        }
    }

    /// Where `t` falls among the samples of a path of poses, for messages: `" (between
    /// the samples on lines 4 and 5, t = 1.5 and 2 s)"` (the lines of the file the
    /// samples came from); empty for moves.
    pub fn near(&self, t: f64) -> String {
        match self {
            Trajectory::Moves(_) => String::new(),
            Trajectory::Poses(s) => {
                let (i, j) = s.rows_around(t);
                if i == j {
                    format!(" (the sample on line {}, t = {} s)", s.lines[i], s.times[i])
                } else {
                    format!(
                        " (between the samples on lines {} and {}, t = {} and {} s)",
                        s.lines[i], s.lines[j], s.times[i], s.times[j]
                    )
                }
            }
        }
    }
}

/// Poses sampled at times `t_0 = 0 < t_1 < … < t_n`, each coordinate interpolated by a
/// cubic spline with zero slope at both ends (a "clamped" spline): the curve through the
/// samples with continuous first and second derivatives.
///
/// On `[t_i, t_{i+1}]`, with `h = t_{i+1} − t_i` and the second derivatives `M_i` at
/// the samples,
///
/// ```text
/// S(t) = M_i (t_{i+1} − t)³ / 6h + M_{i+1} (t − t_i)³ / 6h
///        + (y_i / h − M_i h / 6)(t_{i+1} − t) + (y_{i+1} / h − M_{i+1} h / 6)(t − t_i)
/// ```
///
/// and the `M_i` solve the tridiagonal system of continuous slopes,
/// `h_{i−1} M_{i−1} + 2 (h_{i−1} + h_i) M_i + h_i M_{i+1} = 6 (Δ_i − Δ_{i−1})`
/// (`Δ_i` the slope of the chord), with `2 h_0 M_0 + h_0 M_1 = 6 Δ_0` and
/// `h_{n−1} M_{n−1} + 2 h_{n−1} M_n = −6 Δ_{n−1}` for the zero end slopes. Past the last
/// sample the pose holds (rate and second derivative 0).
#[derive(Clone, Debug, PartialEq)]
pub struct PoseSpline {
    times: Vec<f64>,
    /// The sampled poses, `[sample][coordinate]`.
    values: Vec<Pose<f64>>,
    /// The spline's second derivatives at the samples, `[sample][coordinate]`.
    second: Vec<[f64; 6]>,
    /// The line of its file each sample came from, for messages (1, 2, … by default).
    lines: Vec<usize>,
}

/// Why samples cannot make a [`PoseSpline`].
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SplineError {
    #[error("{0} samples: a path needs at least 2")]
    TooFew(usize),
    #[error("the first sample is at t = {0} s, not 0")]
    Start(f64),
    #[error("sample {row} (t = {t_s} s) is not after the one before it (t = {before_s} s)")]
    NotIncreasing { row: usize, t_s: f64, before_s: f64 },
    #[error("sample {row} holds a value that is not a finite number")]
    NotFinite { row: usize },
    #[error("sample {row} (t = {t_s} s) is only {step_s:e} s after the one before it; samples must be at least {MIN_POSE_STEP_S:e} s apart")]
    TooClose { row: usize, t_s: f64, step_s: f64 },
}

impl PoseSpline {
    /// The spline through `poses` (m, rad) at `times` (s), which must start at 0 and
    /// increase strictly.
    pub fn new(times: Vec<f64>, poses: &[Pose<f64>]) -> Result<PoseSpline, SplineError> {
        let n = times.len();
        assert_eq!(n, poses.len(), "one pose per time");
        if n < 2 {
            return Err(SplineError::TooFew(n));
        }
        for (row, (t, p)) in times.iter().zip(poses).enumerate() {
            if !t.is_finite() || p.iter().any(|x| !x.is_finite()) {
                return Err(SplineError::NotFinite { row: row + 1 });
            }
        }
        if times[0] != 0.0 {
            return Err(SplineError::Start(times[0]));
        }
        for k in 1..n {
            if times[k] <= times[k - 1] {
                return Err(SplineError::NotIncreasing {
                    row: k + 1,
                    t_s: times[k],
                    before_s: times[k - 1],
                });
            }
            if times[k] - times[k - 1] < MIN_POSE_STEP_S {
                return Err(SplineError::TooClose {
                    row: k + 1,
                    t_s: times[k],
                    step_s: times[k] - times[k - 1],
                });
            }
        }
        let per_coordinate: [Vec<f64>; 6] = std::array::from_fn(|c| {
            let y: Vec<f64> = poses.iter().map(|p| p[c]).collect();
            clamped_second_derivatives(&times, &y)
        });
        let second = (0..n)
            .map(|k| std::array::from_fn(|c| per_coordinate[c][k]))
            .collect();
        let values = poses.to_vec();
        Ok(PoseSpline {
            lines: (1..=n).collect(),
            times,
            values,
            second,
        })
    }

    /// The same spline, its samples labelled by the lines of the file they came from.
    pub fn with_lines(mut self, lines: Vec<usize>) -> PoseSpline {
        assert_eq!(lines.len(), self.times.len(), "one line per sample");
        self.lines = lines;
        self
    }

    /// The sample times (s).
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// Time of the last sample (s).
    pub fn duration_s(&self) -> f64 {
        *self.times.last().expect("at least two samples")
    }

    /// The 0-based samples that bracket `t`: `(i, i + 1)`, or `(i, i)` at or past an end.
    pub fn rows_around(&self, t: f64) -> (usize, usize) {
        let n = self.times.len();
        if t <= 0.0 {
            return (0, 0);
        }
        if t >= self.times[n - 1] {
            return (n - 1, n - 1);
        }
        let j = self.times.partition_point(|&x| x <= t);
        (j - 1, j)
    }

    /// Pose, rate and second derivative at `t` (s).
    pub fn eval(&self, t: f64) -> (Pose<f64>, [f64; 6], [f64; 6]) {
        let n = self.times.len();
        let past_end = t > self.times[n - 1];
        let t = t.clamp(0.0, self.times[n - 1]);
        let i = (self.times.partition_point(|&x| x <= t).max(1) - 1).min(n - 2);
        let (t0, t1) = (self.times[i], self.times[i + 1]);
        let h = t1 - t0;
        let (a, b) = (t1 - t, t - t0);
        let mut pose = [0.0; 6];
        let mut rate = [0.0; 6];
        let mut acc = [0.0; 6];
        for c in 0..6 {
            let (y0, y1) = (self.values[i][c], self.values[i + 1][c]);
            let (m0, m1) = (self.second[i][c], self.second[i + 1][c]);
            let (c0, c1) = (y0 / h - m0 * h / 6.0, y1 / h - m1 * h / 6.0);
            pose[c] = m0 * a * a * a / (6.0 * h) + m1 * b * b * b / (6.0 * h) + c0 * a + c1 * b;
            rate[c] = -m0 * a * a / (2.0 * h) + m1 * b * b / (2.0 * h) - c0 + c1;
            acc[c] = (m0 * a + m1 * b) / h;
        }
        if past_end {
            // holding the last pose
            rate = [0.0; 6];
            acc = [0.0; 6];
        }
        (pose, rate, acc)
    }
}

/// The columns of a pose CSV, in the order [`read_pose_csv`] gives them: time (s),
/// position of the platform frame's origin in the base frame (mm), Euler angles of
/// eq 8 (degrees).
pub const POSE_CSV_COLUMNS: [&str; 7] = [
    "t_s",
    "x_mm",
    "y_mm",
    "z_mm",
    "alpha_deg",
    "beta_deg",
    "gamma_deg",
];

/// The most samples a pose CSV may hold (one per millisecond of the longest path).
pub const MAX_POSE_ROWS: usize = MAX_CONTROL_STEPS as usize;

/// The least time between two samples of a pose path (s): a microsecond, a thousandth
/// of the control step. Samples closer than this (or subnormal steps such as 1e-320 s)
/// make the spline's second derivatives overflow to NaN.
pub const MIN_POSE_STEP_S: f64 = 1e-6;

/// Why a pose CSV cannot be read. `line` is the line of the file (from 1).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CsvError {
    #[error("the file is empty: it needs a header line ({}) and at least two samples", POSE_CSV_COLUMNS.join(","))]
    Empty,
    #[error("the header has no column `{column}` (it has: {header})")]
    MissingColumn { column: &'static str, header: String },
    #[error("the header's column `{column}` is not one of {}", POSE_CSV_COLUMNS.join(", "))]
    UnknownColumn { column: String },
    #[error("the header names `{column}` twice")]
    DuplicateColumn { column: String },
    /// A header name with a character that cannot be seen (see
    /// [`crate::model::csv_text::invisible`]).
    #[error("line {line}: {what}")]
    Invisible { line: usize, what: String },
    #[error("line {line}: {found} values, the header has {expected}")]
    FieldCount {
        line: usize,
        found: usize,
        expected: usize,
    },
    #[error("line {line}: {column} = `{text}` is not a number")]
    NotANumber {
        line: usize,
        column: &'static str,
        text: String,
    },
    #[error("line {line}: {column} = {value} is not a finite number")]
    NotFinite {
        line: usize,
        column: &'static str,
        value: f64,
    },
    #[error(
        "line {line}: {column} = {value} is outside ±90 degrees, where the Euler angles of eq 8 stay unique"
    )]
    Angle {
        line: usize,
        column: &'static str,
        value: f64,
    },
    #[error("line {line}: t_s = {t_s} is not after the sample before it (t_s = {before_s} on line {before_line}): the samples must be sorted by time, each time once")]
    NotIncreasing {
        line: usize,
        t_s: f64,
        before_s: f64,
        before_line: usize,
    },
    #[error("line {line}: t_s = {t_s:?} is only {step_s:e} s after the sample before it (t_s = {before_s:?} on line {before_line}); samples must be at least {MIN_POSE_STEP_S:e} s apart")]
    TooClose {
        line: usize,
        t_s: f64,
        step_s: f64,
        before_s: f64,
        before_line: usize,
    },
    #[error("line {line}: the first sample is at t_s = {t_s}; the path starts at t_s = 0")]
    Start { line: usize, t_s: f64 },
    #[error("{0} samples: a path needs at least 2 (a start and an end)")]
    TooFew(usize),
    #[error("{0} samples, more than the {MAX_POSE_ROWS} a path may have")]
    TooMany(usize),
}

impl CsvError {
    /// How to mend the file.
    pub fn fix(&self) -> String {
        let columns = POSE_CSV_COLUMNS.join(",");
        match self {
            CsvError::Empty
            | CsvError::MissingColumn { .. }
            | CsvError::UnknownColumn { .. }
            | CsvError::DuplicateColumn { .. } => {
                format!("start the file with the header line `{columns}`")
            }
            CsvError::FieldCount { .. } => format!("give one value per column on every line ({columns})"),
            CsvError::NotANumber { .. } | CsvError::NotFinite { .. } => {
                "give a finite number (mm, degrees, seconds as the column's name says)".into()
            }
            CsvError::Angle { .. } => "give the angle in degrees, within ±90".into(),
            CsvError::Invisible { .. } => crate::model::csv_text::INVISIBLE_FIX.into(),
            CsvError::NotIncreasing { .. } => "sort the lines by t_s and remove repeated times".into(),
            CsvError::TooClose { .. } => format!(
                "remove the sample or space the samples at least {MIN_POSE_STEP_S:e} s apart (the spline joins coarser samples smoothly)"
            ),
            CsvError::Start { .. } => "shift the times so that the first sample is at t_s = 0".into(),
            CsvError::TooFew(_) => "give the start pose at t_s = 0 and at least one later sample".into(),
            CsvError::TooMany(_) => {
                "sample the path more coarsely: the spline joins the samples smoothly".into()
            }
        }
    }
}

/// Reads a pose CSV: a header naming the [`POSE_CSV_COLUMNS`] (in any order, each
/// once), then one sample per line, comma-separated; blank lines and lines starting
/// with `#` are skipped. Returns the spline through the samples (SI units inside),
/// its samples labelled by their lines.
pub fn read_pose_csv(text: &str) -> Result<PoseSpline, CsvError> {
    let mut lines = crate::model::csv_text::strip_bom(text)
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let (header_line, header) = lines.next().ok_or(CsvError::Empty)?;
    let names: Vec<String> = header.split(',').map(|h| h.trim().to_string()).collect();
    for (k, n) in names.iter().enumerate() {
        if let Some(what) = crate::model::csv_text::invisible(n) {
            return Err(CsvError::Invisible {
                line: header_line,
                what,
            });
        }
        if !POSE_CSV_COLUMNS.contains(&n.as_str()) {
            return Err(CsvError::UnknownColumn { column: n.clone() });
        }
        if names[..k].contains(n) {
            return Err(CsvError::DuplicateColumn { column: n.clone() });
        }
    }
    let mut index = [0usize; 7];
    for (c, col) in POSE_CSV_COLUMNS.iter().enumerate() {
        index[c] = names
            .iter()
            .position(|n| n == col)
            .ok_or_else(|| CsvError::MissingColumn {
                column: col,
                header: names.join(", "),
            })?;
    }
    let mut times = Vec::new();
    let mut poses = Vec::new();
    let mut at = Vec::new();
    for (line, text) in lines {
        if times.len() == MAX_POSE_ROWS {
            return Err(CsvError::TooMany(MAX_POSE_ROWS + 1));
        }
        let fields: Vec<&str> = text.split(',').map(str::trim).collect();
        if fields.len() != names.len() {
            return Err(CsvError::FieldCount {
                line,
                found: fields.len(),
                expected: names.len(),
            });
        }
        let mut row = [0.0; 7];
        for (c, column) in POSE_CSV_COLUMNS.iter().enumerate() {
            let f = fields[index[c]];
            let v: f64 = f.parse().map_err(|_| CsvError::NotANumber {
                line,
                column,
                text: crate::model::csv_text::shown(f),
            })?;
            if !v.is_finite() {
                return Err(CsvError::NotFinite {
                    line,
                    column,
                    value: v,
                });
            }
            if c >= 4 && v.abs() > 90.0 {
                return Err(CsvError::Angle {
                    line,
                    column,
                    value: v,
                });
            }
            row[c] = v;
        }
        if let (Some(&before_s), Some(&before_line)) = (times.last(), at.last()) {
            if row[0] <= before_s {
                return Err(CsvError::NotIncreasing {
                    line,
                    t_s: row[0],
                    before_s,
                    before_line,
                });
            }
            if row[0] - before_s < MIN_POSE_STEP_S {
                return Err(CsvError::TooClose {
                    line,
                    t_s: row[0],
                    step_s: row[0] - before_s,
                    before_s,
                    before_line,
                });
            }
        } else if row[0] != 0.0 {
            return Err(CsvError::Start { line, t_s: row[0] });
        }
        times.push(row[0]);
        poses.push([
            row[1] * 1e-3,
            row[2] * 1e-3,
            row[3] * 1e-3,
            row[4].to_radians(),
            row[5].to_radians(),
            row[6].to_radians(),
        ]);
        at.push(line);
    }
    if times.len() < 2 {
        return Err(CsvError::TooFew(times.len()));
    }
    let spline = PoseSpline::new(times, &poses).expect("the samples were checked above");
    Ok(spline.with_lines(at))
}

/// The second derivatives at the knots of the cubic spline through `(t, y)` with zero
/// slope at both ends, by the Thomas algorithm (the system is strictly diagonally
/// dominant, so no pivoting is needed).
fn clamped_second_derivatives(t: &[f64], y: &[f64]) -> Vec<f64> {
    let n = t.len();
    let h: Vec<f64> = (0..n - 1).map(|i| t[i + 1] - t[i]).collect();
    let chord: Vec<f64> = (0..n - 1).map(|i| (y[i + 1] - y[i]) / h[i]).collect();
    // sub-, main and super-diagonal, right-hand side
    let mut lower = vec![0.0; n];
    let mut diag = vec![0.0; n];
    let mut upper = vec![0.0; n];
    let mut rhs = vec![0.0; n];
    diag[0] = 2.0 * h[0];
    upper[0] = h[0];
    rhs[0] = 6.0 * chord[0];
    for i in 1..n - 1 {
        lower[i] = h[i - 1];
        diag[i] = 2.0 * (h[i - 1] + h[i]);
        upper[i] = h[i];
        rhs[i] = 6.0 * (chord[i] - chord[i - 1]);
    }
    lower[n - 1] = h[n - 2];
    diag[n - 1] = 2.0 * h[n - 2];
    rhs[n - 1] = -6.0 * chord[n - 2];
    for i in 1..n {
        let w = lower[i] / diag[i - 1];
        diag[i] -= w * upper[i - 1];
        rhs[i] -= w * rhs[i - 1];
    }
    let mut m = vec![0.0; n];
    m[n - 1] = rhs[n - 1] / diag[n - 1];
    for i in (0..n - 1).rev() {
        m[i] = (rhs[i] - upper[i] * m[i + 1]) / diag[i];
    }
    m
}

/// Leg set-points and loads sampled at the control rate, shared by every instance of
/// a study (they depend on the path and the geometry only).
#[derive(Clone, Debug, Default)]
pub struct Setpoints {
    /// Control period (s).
    pub dt_s: f64,
    /// Desired leg *extension* `l_d − l_min` (m), `[step][leg]`.
    pub x_d: Vec<[f64; 6]>,
    /// `l̇_d` (m/s).
    pub v_d: Vec<[f64; 6]>,
    /// `l̈_d` (m/s²).
    pub a_d: Vec<[f64; 6]>,
    /// Leg load per kilogram of payload, `p_i / M` (N/kg): weight and inertia.
    pub load_per_kg: Vec<[f64; 6]>,
    /// Desired pose (m, rad).
    pub pose: Vec<Pose<f64>>,
}

impl Setpoints {
    pub fn len(&self) -> usize {
        self.x_d.len()
    }
    pub fn is_empty(&self) -> bool {
        self.x_d.is_empty()
    }

    /// The first `steps` control steps only: a shorter run of the same path, for
    /// tests and for studies shortened on purpose.
    pub fn truncated(&self, steps: usize) -> Setpoints {
        let n = steps.min(self.len());
        Setpoints {
            dt_s: self.dt_s,
            x_d: self.x_d[..n].to_vec(),
            v_d: self.v_d[..n].to_vec(),
            a_d: self.a_d[..n].to_vec(),
            load_per_kg: self.load_per_kg[..n].to_vec(),
            pose: self.pose[..n].to_vec(),
        }
    }
}

/// Why a path cannot be followed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PathError {
    #[error("at t = {t_s:.3} s{near}, pose (x, y, z) = ({x_mm:.2}, {y_mm:.2}, {z_mm:.2}) mm: {cause}")]
    OutOfStroke {
        t_s: f64,
        /// Where `t_s` falls among a sampled path's rows (empty for moves).
        near: String,
        x_mm: f64,
        y_mm: f64,
        z_mm: f64,
        cause: kinematics::OutOfStroke,
    },
    #[error("at t = {t_s:.3} s{near}, pose (x, y, z) = ({x_mm:.2}, {y_mm:.2}, {z_mm:.2}) mm: {cause}")]
    Fk {
        t_s: f64,
        near: String,
        x_mm: f64,
        y_mm: f64,
        z_mm: f64,
        cause: kinematics::FkError,
    },
    #[error(
        "a path of {duration_s} s at a control period of {dt_s} s has {steps:e} set-points, not between 1 and {max} (MAX_CONTROL_STEPS)"
    )]
    StepCount {
        duration_s: f64,
        dt_s: f64,
        steps: f64,
        max: u64,
    },
    #[error(
        "at t = {t_s:.3} s the leg forces that carry the payload are undefined: the Jacobian is singular"
    )]
    SingularLoad { t_s: f64 },
}

/// Samples the path at `dt_s`, computes leg set-points and loads, and checks that every
/// set-point (one per control step) is inside the stroke and that forward kinematics
/// recovers every pose sampled at `check_every` steps (the 50 Hz frames).
pub fn setpoints(
    geometry: &Geometry,
    path: &Trajectory,
    dt_s: f64,
    com_offset_m: [f64; 3],
    gravity_m_s2: f64,
    check_every: usize,
) -> Result<Setpoints, PathError> {
    let joints: Joints<f64> = geometry.joints();
    // checked before anything is allocated (a validated study never fails this)
    let duration_s = path.duration_s();
    let steps = (duration_s / dt_s).round() + 1.0;
    let max = MAX_CONTROL_STEPS;
    if !(steps >= 1.0 && steps <= max as f64) {
        return Err(PathError::StepCount {
            duration_s,
            dt_s,
            steps,
            max,
        });
    }
    let n = steps as usize;
    let mut sp = Setpoints {
        dt_s,
        ..Default::default()
    };
    let mut fk_guess = path.start();
    for k in 0..n {
        let t = k as f64 * dt_s;
        let (pose, rate, acc6) = path.eval(t);
        let vel = [rate[0], rate[1], rate[2]];
        let acc = [acc6[0], acc6[1], acc6[2]];
        let at = |p: &Pose<f64>| (t, p[0] * 1e3, p[1] * 1e3, p[2] * 1e3);
        let l = kinematics::inverse(&joints, &pose).map_err(|cause| {
            let (t_s, x_mm, y_mm, z_mm) = at(&pose);
            PathError::OutOfStroke {
                t_s,
                near: path.near(t_s),
                x_mm,
                y_mm,
                z_mm,
                cause,
            }
        })?;
        if k % check_every == 0 {
            let (got, _) = kinematics::forward(&joints, &l, &fk_guess, FkOptions::for_precision::<f64>())
                .map_err(|cause| {
                    let (t_s, x_mm, y_mm, z_mm) = at(&pose);
                    PathError::Fk {
                        t_s,
                        near: path.near(t_s),
                        x_mm,
                        y_mm,
                        z_mm,
                        cause,
                    }
                })?;
            fk_guess = got;
        }
        // Ṙ and R̈ where the orientation moves; at constant orientation the leg vectors
        // move with the origin (and the arithmetic is that of the inspection path's)
        let turning = rate[3..].iter().chain(&acc6[3..]).any(|x| *x != 0.0);
        let rates = turning.then(|| {
            kinematics::rotation_rates(
                [pose[3], pose[4], pose[5]],
                [rate[3], rate[4], rate[5]],
                [acc6[3], acc6[4], acc6[5]],
            )
        });
        let (q, _) = kinematics::leg_vectors(&joints, &pose);
        let mut x_d = [0.0; 6];
        let mut v_d = [0.0; 6];
        let mut a_d = [0.0; 6];
        for i in 0..6 {
            let u = scale(q[i], 1.0 / norm(q[i]));
            let (qd, qdd) = match &rates {
                None => (vel, acc),
                Some([_, r1, r2]) => (
                    add(vel, mat_vec(r1, joints.platform[i])),
                    add(acc, mat_vec(r2, joints.platform[i])),
                ),
            };
            let ld = dot(u, qd);
            x_d[i] = l[i] - geometry.stroke_min_m;
            v_d[i] = ld;
            a_d[i] = (dot(qd, qd) - ld * ld) / l[i] + dot(u, qdd);
        }
        // Wrench per kg of payload that the legs must supply, and the leg forces.
        let r = rotation(pose[3], pose[4], pose[5]);
        let c = kinematics::mat_vec(&r, com_offset_m);
        let a_com = match &rates {
            None => acc,
            Some([_, _, r2]) => add(acc, mat_vec(r2, com_offset_m)),
        };
        let f = [a_com[0], a_com[1], a_com[2] + gravity_m_s2];
        let tau = cross(c, f);
        let w = [f[0], f[1], f[2], tau[0], tau[1], tau[2]];
        let jac = kinematics::jacobian(&joints, &pose);
        let mut jt = [[0.0; 6]; 6];
        for i in 0..6 {
            for j in 0..6 {
                jt[i][j] = jac[j][i];
            }
        }
        let legs = solve6(jt, w).map_err(|_| PathError::SingularLoad { t_s: t })?;
        sp.x_d.push(x_d);
        sp.v_d.push(v_d);
        sp.a_d.push(a_d);
        sp.load_per_kg.push(legs.map(|fi| -fi));
        sp.pose.push(pose);
    }
    Ok(sp)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::geometry::paper_geometry;

    #[test]
    fn an_uncountable_path_is_an_error_not_an_allocation() {
        let g = paper_geometry();
        for (hold_end_s, dt_s) in [
            (1e7, 1e-3),
            (0.5, 1e-308),
            (f64::INFINITY, 1e-3),
            (f64::NAN, 1e-3),
        ] {
            let p = InspectionPath { hold_end_s, ..path() }.path();
            let e = setpoints(&g, &p.into(), dt_s, [0.0; 3], 9.81, 20).unwrap_err();
            assert!(matches!(e, PathError::StepCount { .. }), "{e}");
            assert!(e.to_string().contains("set-points, not between 1 and"), "{e}");
        }
    }

    fn path() -> InspectionPath {
        InspectionPath {
            start: [-0.05, 0.0, 0.48, 0.0, 0.0, 0.0],
            hold_start_s: 0.5,
            sweep_length_m: 0.1,
            sweep_speed_m_s: 0.02,
            sweep_blend_s: 0.5,
            z_step_m: 0.04,
            z_speed_m_s: 0.01,
            z_blend_s: 1.0,
            hold_between_s: 0.2,
            hold_end_s: 0.5,
        }
    }

    #[test]
    fn blended_move_reaches_its_distance_with_continuous_speed() {
        let m = Move {
            axis: 0,
            start_s: 1.0,
            distance_m: -0.1,
            speed_m_s: 0.02,
            blend_s: 0.5,
        };
        assert!((m.duration_s() - 5.5).abs() < 1e-12);
        assert_eq!(m.eval(0.5), (0.0, 0.0, 0.0));
        let (s, v, a) = m.eval(1.0 + m.duration_s());
        assert_eq!((s, v, a), (-0.1, 0.0, 0.0));
        // velocity and acceleration are the derivatives of the displacement
        let h = 1e-6;
        for &t in &[1.1, 1.49, 1.51, 3.0, 6.2, 6.45] {
            let (s1, v1, _) = m.eval(t + h);
            let (s0, v0, _) = m.eval(t - h);
            let (_, v, a) = m.eval(t);
            assert!(((s1 - s0) / (2.0 * h) - v).abs() < 1e-8, "v at {t}");
            assert!(((v1 - v0) / (2.0 * h) - a).abs() < 1e-6, "a at {t}");
        }
        // cruise speed in the middle
        assert!((m.eval(3.0).1 + 0.02).abs() < 1e-15);
    }

    #[test]
    fn leg_rates_match_finite_differences_of_the_lengths() {
        let g = paper_geometry();
        let dt = 1e-3;
        let sp = setpoints(&g, &path().path().into(), dt, [0.0, 0.0, 0.05], 9.81, 20).unwrap();
        for k in (1..sp.len() - 1).step_by(97) {
            for i in 0..6 {
                let fd_v = (sp.x_d[k + 1][i] - sp.x_d[k - 1][i]) / (2.0 * dt);
                let fd_a = (sp.v_d[k + 1][i] - sp.v_d[k - 1][i]) / (2.0 * dt);
                assert!(
                    (fd_v - sp.v_d[k][i]).abs() < 1e-7,
                    "step {k} leg {i}: l̇ {} vs {}",
                    sp.v_d[k][i],
                    fd_v
                );
                assert!(
                    (fd_a - sp.a_d[k][i]).abs() < 2e-4,
                    "step {k} leg {i}: l̈ {} vs {}",
                    sp.a_d[k][i],
                    fd_a
                );
            }
        }
    }

    #[test]
    fn static_leg_loads_carry_the_weight_and_pair_by_mirror() {
        let g = paper_geometry();
        let sp = setpoints(&g, &path().path().into(), 1e-3, [0.0, 0.0, 0.0], 9.81, 20).unwrap();
        let joints = g.joints::<f64>();
        let k = 100; // holding still at the start
        let (q, _) = kinematics::leg_vectors(&joints, &sp.pose[k]);
        let fz: f64 = (0..6).map(|i| -sp.load_per_kg[k][i] * q[i][2] / norm(q[i])).sum();
        assert!((fz - 9.81).abs() < 1e-9, "legs carry {fz} N/kg vertically");
        for (a, b) in [(0, 5), (1, 4), (2, 3)] {
            assert!((sp.load_per_kg[k][a] - sp.load_per_kg[k][b]).abs() < 1e-9);
            assert!(sp.load_per_kg[k][a] < 0.0, "weight pushes the legs shorter");
        }
    }

    #[test]
    fn a_path_out_of_the_stroke_names_time_pose_and_leg() {
        let g = paper_geometry();
        let mut p = path();
        p.z_step_m = 0.2;
        let err = setpoints(&g, &p.path().into(), 1e-3, [0.0; 3], 9.81, 20).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, PathError::OutOfStroke { .. }), "{msg}");
        assert!(
            msg.contains("t = ") && msg.contains("outside the stroke"),
            "{msg}"
        );
    }

    /// A smooth test path with zero rates at both ends: each coordinate moves by
    /// `amp (1 − cos 2πt/T) / 2` (and so is at rest at 0 and T).
    fn bump(t: f64, period: f64, amp: f64) -> (f64, f64, f64) {
        let w = 2.0 * std::f64::consts::PI / period;
        (
            amp * (1.0 - (w * t).cos()) / 2.0,
            amp * w * (w * t).sin() / 2.0,
            amp * w * w * (w * t).cos() / 2.0,
        )
    }

    fn bump_spline(samples: usize) -> PoseSpline {
        let times: Vec<f64> = (0..samples)
            .map(|k| 2.0 * k as f64 / (samples - 1) as f64)
            .collect();
        let amps = [0.01, -0.02, 0.015, 0.1, -0.05, 0.08];
        let poses: Vec<Pose<f64>> = times
            .iter()
            .map(|&t| std::array::from_fn(|c| bump(t, 2.0, amps[c]).0 + if c == 2 { 0.48 } else { 0.0 }))
            .collect();
        PoseSpline::new(times, &poses).unwrap()
    }

    #[test]
    fn the_spline_passes_through_its_samples_and_converges_at_fourth_order() {
        let amps = [0.01, -0.02, 0.015, 0.1, -0.05, 0.08];
        let worst = |s: &PoseSpline| {
            let mut e = [0.0f64; 3];
            for k in 0..=2000 {
                let t = k as f64 * 1e-3;
                let (p, v, a) = s.eval(t);
                for c in 0..6 {
                    let (y, dy, ddy) = bump(t, 2.0, amps[c]);
                    let y = y + if c == 2 { 0.48 } else { 0.0 };
                    e[0] = e[0].max((p[c] - y).abs() / amps[c].abs());
                    e[1] = e[1].max((v[c] - dy).abs() / amps[c].abs());
                    e[2] = e[2].max((a[c] - ddy).abs() / amps[c].abs());
                }
            }
            e
        };
        let coarse = bump_spline(21);
        for (k, t) in coarse.times().iter().enumerate() {
            let (p, _, _) = coarse.eval(*t);
            assert!((p[0] - coarse.values[k][0]).abs() < 1e-17, "sample {k}");
        }
        let (e1, e2) = (worst(&coarse), worst(&bump_spline(41)));
        // halving the spacing divides the errors of the value, the rate and the second
        // derivative by about 2⁴, 2³ and 2² (the clamped spline's orders)
        for (d, want) in [(0, 16.0), (1, 8.0), (2, 4.0)] {
            let ratio = e1[d] / e2[d];
            assert!(
                ratio > 0.8 * want && ratio < 1.3 * want,
                "derivative {d}: {e1:?} / {e2:?} = {ratio}"
            );
        }
        assert!(e2[0] < 1e-4 && e2[2] < 0.05, "{e2:?}");
        // the clamped ends start and stop at rest, and the last pose holds
        assert!(coarse.eval(0.0).1.iter().all(|v| v.abs() < 1e-15));
        let (end, v, a) = coarse.eval(5.0);
        assert_eq!(end, coarse.eval(2.0).0);
        assert!(v.iter().chain(&a).all(|x| *x == 0.0));
    }

    #[test]
    fn the_spline_rates_are_its_derivatives() {
        let s = bump_spline(9);
        let h = 1e-6;
        for &t in &[0.1, 0.25, 0.26, 0.9, 1.51, 1.99] {
            let (p1, v1, _) = s.eval(t + h);
            let (p0, v0, _) = s.eval(t - h);
            let (_, v, a) = s.eval(t);
            for c in 0..6 {
                assert!(((p1[c] - p0[c]) / (2.0 * h) - v[c]).abs() < 1e-8, "v at {t}");
                assert!(((v1[c] - v0[c]) / (2.0 * h) - a[c]).abs() < 1e-5, "a at {t}");
            }
        }
        // with two samples it is the smooth step between them
        let two = PoseSpline::new(vec![0.0, 2.0], &[[0.0; 6], [0.02, 0.0, 0.0, 0.0, 0.0, 0.0]]).unwrap();
        let (p, v, _) = two.eval(1.0);
        assert!(
            (p[0] - 0.01).abs() < 1e-15 && (v[0] - 0.015).abs() < 1e-15,
            "{p:?} {v:?}"
        );
    }

    #[test]
    fn a_turning_path_gives_leg_rates_and_loads_that_match_finite_differences() {
        let g = paper_geometry();
        let dt = 1e-3;
        let com = [0.01, -0.005, 0.04];
        let path = Trajectory::Poses(bump_spline(21));
        let sp = setpoints(&g, &path, dt, com, 9.81, 20).unwrap();
        let joints = g.joints::<f64>();
        let com_at = |k: usize| {
            let p = sp.pose[k];
            let r = rotation(p[3], p[4], p[5]);
            add([p[0], p[1], p[2]], mat_vec(&r, com))
        };
        for k in (1..sp.len() - 1).step_by(89) {
            for i in 0..6 {
                let fd_v = (sp.x_d[k + 1][i] - sp.x_d[k - 1][i]) / (2.0 * dt);
                let fd_a = (sp.v_d[k + 1][i] - sp.v_d[k - 1][i]) / (2.0 * dt);
                assert!(
                    (fd_v - sp.v_d[k][i]).abs() < 1e-7,
                    "step {k} leg {i}: l̇ {} vs {fd_v}",
                    sp.v_d[k][i]
                );
                assert!(
                    (fd_a - sp.a_d[k][i]).abs() < 2e-4,
                    "step {k} leg {i}: l̈ {} vs {fd_a}",
                    sp.a_d[k][i]
                );
            }
            // the leg forces sum to the payload's weight and the acceleration of its
            // centre of mass (per kg), which finite differences of its position give
            let (c0, c1, c2) = (com_at(k - 1), com_at(k), com_at(k + 1));
            let a_com: [f64; 3] = std::array::from_fn(|d| (c2[d] - 2.0 * c1[d] + c0[d]) / (dt * dt));
            let (q, _) = kinematics::leg_vectors(&joints, &sp.pose[k]);
            for d in 0..3 {
                let total: f64 = (0..6).map(|i| -sp.load_per_kg[k][i] * q[i][d] / norm(q[i])).sum();
                let want = a_com[d] + if d == 2 { 9.81 } else { 0.0 };
                assert!(
                    (total - want).abs() < 1e-3,
                    "step {k} axis {d}: {total} vs {want}"
                );
            }
        }
    }

    #[test]
    fn a_pose_csv_is_read_in_any_column_order_and_bad_ones_are_refused() {
        let good = "# a comment\nx_mm,t_s,y_mm,z_mm,alpha_deg,beta_deg,gamma_deg\n0,0,0,480,0,0,0\n\n10,1.5,0,480,0,2,0\n";
        let s = read_pose_csv(good).unwrap();
        assert_eq!(s.times(), &[0.0, 1.5]);
        // a leading byte-order mark (Excel's "CSV UTF-8"), CRLF line endings and white
        // space around the names (a non-breaking space too) are read as the plain file
        let excel = format!(
            "\u{feff}{}",
            good.replace('\n', "\r\n").replace("t_s,", "t_s\u{a0} , ")
        );
        assert_eq!(read_pose_csv(&excel).unwrap().times(), &[0.0, 1.5]);
        assert_eq!(s.lines, vec![3, 5]);
        assert!((s.eval(1.5).0[0] - 0.01).abs() < 1e-15);
        assert!((s.eval(1.5).0[4] - 2f64.to_radians()).abs() < 1e-15);
        let path = Trajectory::Poses(s);
        assert_eq!(
            path.near(0.7),
            " (between the samples on lines 3 and 5, t = 0 and 1.5 s)"
        );
        let h = "t_s,x_mm,y_mm,z_mm,alpha_deg,beta_deg,gamma_deg\n";
        for (text, want) in [
            ("", "the file is empty"),
            (
                "t_s,x_mm,y_mm,z_mm,alpha_deg,beta_deg\n0,0,0,0,0,0\n",
                "no column `gamma_deg`",
            ),
            (
                "t_s,x_mm,y_mm,z_mm,alpha_deg,beta_deg,gamma_deg,w\n",
                "column `w` is not one of",
            ),
            ("t_s,t_s,x_mm\n", "names `t_s` twice"),
            (
                &format!("{h}0,0,0,480,0,0,0\n1,0,0,480,0\n"),
                "line 3: 5 values, the header has 7",
            ),
            (
                &format!("{h}0,0,0,480,0,0,0\n1,x,0,480,0,0,0\n"),
                "line 3: x_mm = `x` is not a number",
            ),
            (
                &format!("{h}0,0,0,480,0,0,0\n1,0,NaN,480,0,0,0\n"),
                "line 3: y_mm = NaN is not a finite number",
            ),
            (
                &format!("{h}0,0,0,480,0,0,0\n1,0,0,inf,0,0,0\n"),
                "line 3: z_mm = inf is not a finite number",
            ),
            (
                &format!("{h}0,0,0,480,0,0,0\n2,0,0,480,0,0,0\n1,0,0,480,0,0,0\n"),
                "line 4: t_s = 1 is not after the sample before it (t_s = 2 on line 3)",
            ),
            (
                &format!("{h}0,0,0,480,0,0,0\n0,0,0,480,0,0,0\n"),
                "line 3: t_s = 0 is not after",
            ),
            (
                &format!("{h}0,0,0,480,0,0,0\n1e-320,0,0,480,0,0,0\n"),
                "line 3: t_s = 1e-320 is only 1e-320 s after the sample before it (t_s = 0.0 on line 2); samples must be at least 1e-6 s apart",
            ),
            (
                &format!("{h}0,0,0,480,0,0,0\n1,0,0,480,0,0,0\n1.0000001,0,0,480,0,0,0\n"),
                "samples must be at least 1e-6 s apart",
            ),
            (
                "t_s,x_mm,y_mm,z_mm,alpha_deg,beta_deg,gamma_deg\r0,0,0,480,0,0,0\r1,0,0,480,0,0,0\r",
                "line 1: column `gamma_deg\\r0` holds a carriage return (CR)",
            ),
            (
                "t\u{a0}s,x_mm,y_mm,z_mm,alpha_deg,beta_deg,gamma_deg\n",
                "column `t\\u{a0}s` holds a non-breaking space",
            ),
            (
                &format!("{h}0,0,0,480,0,0,0\n1,0\u{200b},0,480,0,0,0\n"),
                "x_mm = `0\\u{200b}` is not a number",
            ),
            (
                &format!("{h}0.5,0,0,480,0,0,0\n1,0,0,480,0,0,0\n"),
                "line 2: the first sample is at t_s = 0.5",
            ),
            (
                &format!("{h}0,0,0,480,0,0,0\n"),
                "1 samples: a path needs at least 2",
            ),
            (
                &format!("{h}0,0,0,480,0,95,0\n1,0,0,480,0,0,0\n"),
                "line 2: beta_deg = 95 is outside ±90 degrees",
            ),
        ] {
            let e = read_pose_csv(text).unwrap_err();
            assert!(e.to_string().contains(want), "{text:?}: {e}");
            assert!(!e.fix().is_empty());
        }
    }
}
