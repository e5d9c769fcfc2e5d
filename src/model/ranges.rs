//! Documented physical ranges of the model's parameters, for comparable actuators and
//! platforms: 12 V electromechanical lead-screw linear actuators of about 150 N with an
//! 8-inch (200 mm) stroke, and small hexapods built from six of them.
//!
//! Each [`PhysicalRange`] names the study key it bounds (the dotted key exactly as a
//! study file writes it, in that key's unit) and where the range comes from: a family
//! of data sheets, a handbook, or the derivation from other ranges. `docs/model.md`
//! ("Physical ranges") gives the reasoning of each. A nominal value outside its range is
//! not an error — a study may describe another actuator — but `hexrobust validate` and
//! `hexrobust run` print a notice for it and the report lists it. A value that no
//! actuator can have (a negative mass, a screw whose efficiencies contradict each other)
//! is refused by validation instead; of these ranges, only the lead angle's takes part
//! in that (a pair of efficiencies given directly must come from a screw whose lead
//! angle lies in [`range_of`]`("friction.screw.lead_angle_deg")`).
//!
//! The ranges also serve as the bounds of a constrained calibration, which is why the
//! field names are the study's keys.

/// The documented range of one study key.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhysicalRange {
    /// The study's dotted key, e.g. `friction.coulomb_n`.
    pub field: &'static str,
    /// Lowest documented value, in `unit`.
    pub lo: f64,
    /// Highest documented value, in `unit`.
    pub hi: f64,
    /// The study key's unit.
    pub unit: &'static str,
    /// Where the range comes from.
    pub source: &'static str,
}

impl PhysicalRange {
    /// Whether `v` lies in `[lo, hi]`.
    pub fn contains(&self, v: f64) -> bool {
        (self.lo..=self.hi).contains(&v)
    }

    /// The range in words, e.g. `3–15 N`.
    pub fn words(&self) -> String {
        let unit = if self.unit.is_empty() || self.unit == "1" {
            String::new()
        } else {
            format!(" {}", self.unit)
        };
        format!("{}–{}{unit}", self.lo, self.hi)
    }
}

/// A documented range of the ratio of two study keys.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RatioRange {
    /// The numerator's dotted key.
    pub numerator: &'static str,
    /// The denominator's dotted key.
    pub denominator: &'static str,
    pub lo: f64,
    pub hi: f64,
    pub source: &'static str,
}

const ACTUATOR_SHEETS: &str = "data sheets of 12 V DC linear actuators with an 8-inch stroke rated about 150 N (35 lbf class, acme lead screw behind a spur gearbox)";

/// The documented ranges, one per study key.
pub const RANGES: &[PhysicalRange] = &[
    PhysicalRange {
        field: "actuator.mass_kg",
        lo: 10.0,
        hi: 1500.0,
        unit: "kg",
        source: "derived: the rotor inertia J reflected through gear ratio N and lead L, m = J (2π N / L)², which equals the motor's mechanical time constant (5–30 ms, small 12 V DC motor data sheets) times the reflected damping b (range of actuator.damping_n_s_per_m)",
    },
    PhysicalRange {
        field: "actuator.damping_n_s_per_m",
        lo: 2500.0,
        hi: 45000.0,
        unit: "N·s/m",
        source: "derived from data sheets of 12 V DC linear actuators with an 8-inch stroke rated about 150 N: b = F_max / v₀, full-duty force 150–450 N over no-load speed 10–60 mm/s (0.4–2.4 in/s)",
    },
    PhysicalRange {
        field: "actuator.force_max_n",
        lo: 150.0,
        hi: 450.0,
        unit: "N",
        source: "data sheets of 12 V DC linear actuators with an 8-inch stroke rated about 150 N: the rated rod force, up to rated / η_f + F_c at the screw's input with η_f ≥ 0.35",
    },
    PhysicalRange {
        field: "actuator.power_max_w",
        lo: 12.0,
        hi: 60.0,
        unit: "W",
        source: "data sheets of 12 V DC linear actuators with an 8-inch stroke rated about 150 N: 12 V times 1–5 A, from the no-load to the stall current",
    },
    PhysicalRange {
        field: "friction.coulomb_n",
        lo: 3.0,
        hi: 15.0,
        unit: "N",
        source: "data sheets of 12 V DC linear actuators with an 8-inch stroke rated about 150 N: no-load current 2–10 % of the stall current, times the full-duty force",
    },
    PhysicalRange {
        field: "friction.breakaway_n",
        lo: 3.6,
        hi: 30.0,
        unit: "N",
        source: "the Coulomb range times the breakaway ratio F_s / F_c = 1.2–2 (Armstrong-Hélouvry, Dupont and Canudas de Wit, survey of friction in machines, Automatica 1994)",
    },
    PhysicalRange {
        field: "friction.stribeck_velocity_mm_s",
        lo: 1.0,
        hi: 5.0,
        unit: "mm/s",
        source: "Armstrong-Hélouvry, Dupont and Canudas de Wit, survey of friction in machines (Automatica 1994): Stribeck velocities of lubricated metal contacts, at the rod of a 2 mm lead",
    },
    PhysicalRange {
        field: "friction.screw.lead_mm",
        lo: 1.0,
        hi: 4.0,
        unit: "mm",
        source: "lead-screw catalogues (metric trapezoidal Tr8–Tr12 and 5/16–1/2 in acme): the single-start leads used in 150 N actuators",
    },
    PhysicalRange {
        field: "friction.screw.mean_diameter_mm",
        lo: 6.0,
        hi: 10.0,
        unit: "mm",
        source: "lead-screw catalogues (metric trapezoidal Tr8–Tr12 and 5/16–1/2 in acme): pitch diameters of the screws in 150 N actuators",
    },
    PhysicalRange {
        field: "friction.screw.lead_angle_deg",
        lo: 1.5,
        hi: 20.0,
        unit: "°",
        source: "Machinery's Handbook (acme and trapezoidal thread tables) and lead-screw catalogues: tan λ = L / (π d_m), from a 1 mm lead on 10 mm (1.8°) to a four-start 8 mm lead on 7 mm (20°)",
    },
    PhysicalRange {
        field: "friction.screw.friction_coefficient",
        lo: 0.08,
        hi: 0.25,
        unit: "1",
        source: "Shigley's Mechanical Engineering Design (power screws, coefficients of friction of threaded pairs) and Machinery's Handbook: lubricated steel on bronze 0.08–0.16, steel on acetal (POM) nuts up to 0.25",
    },
    PhysicalRange {
        field: "friction.screw.friction_angle_deg",
        lo: 4.6,
        hi: 14.0,
        unit: "°",
        source: "the friction coefficient's range as an angle, φ = atan μ",
    },
    PhysicalRange {
        field: "friction.forward_efficiency",
        lo: 0.2,
        hi: 0.5,
        unit: "1",
        source: "lead-screw catalogues' efficiency tables for acme and trapezoidal screws of 1–4 mm lead, and data sheets of 150 N actuators that state them self-locking (a self-locking screw has η_f < 0.5)",
    },
    PhysicalRange {
        field: "friction.backdrive_efficiency",
        lo: -1.0,
        hi: 0.0,
        unit: "1",
        source: "data sheets of 12 V DC linear actuators with an 8-inch stroke rated about 150 N, which state them self-locking (η_b ≤ 0), and the screw relation η_b = tan(λ − φ) / tan λ over the lead and friction ranges of their screws",
    },
    PhysicalRange {
        field: "payload.mass_kg",
        lo: 0.5,
        hi: 10.0,
        unit: "kg",
        source: "data sheets of small hexapods built from six 150 N actuators: top plate and instrument, with the rated payload shared by six legs (about 10 kg at most)",
    },
    PhysicalRange {
        field: "disturbance.amplitude_n",
        lo: 0.0,
        hi: 7.5,
        unit: "N",
        source: "chosen, no data sheet gives it: unmodelled leg forces (cable drag, friction ripple) up to 5 % of a 150 N rated force",
    },
    PhysicalRange {
        field: "sensor.noise_counts",
        lo: 0.2,
        hi: 2.0,
        unit: "counts",
        source: "data sheets of 12-bit ADCs reading an actuator's feedback potentiometer: 10–11.5 effective bits, 0.2–2 counts RMS",
    },
    PhysicalRange {
        field: "sensor.velocity_cutoff_hz",
        lo: 10.0,
        hi: 100.0,
        unit: "Hz",
        source: "chosen by practice: a backward-difference velocity low-passed at 1/100 to 1/10 of a 1 kHz control rate",
    },
    PhysicalRange {
        field: "trajectory.sweep_speed_mm_s",
        lo: 1.0,
        hi: 60.0,
        unit: "mm/s",
        source: ACTUATOR_SHEETS,
    },
    PhysicalRange {
        field: "trajectory.z_speed_mm_s",
        lo: 1.0,
        hi: 60.0,
        unit: "mm/s",
        source: ACTUATOR_SHEETS,
    },
];

/// The documented ratio ranges.
pub const RATIO_RANGES: &[RatioRange] = &[RatioRange {
    numerator: "friction.breakaway_n",
    denominator: "friction.coulomb_n",
    lo: 1.2,
    hi: 2.0,
    source: "Armstrong-Hélouvry, Dupont and Canudas de Wit, survey of friction in machines (Automatica 1994): breakaway 20–100 % above the sliding friction",
}];

/// The documented range of the study key `field`, if there is one.
pub fn range_of(field: &str) -> Option<&'static PhysicalRange> {
    RANGES.iter().find(|r| r.field == field)
}

/// The lead angle's documented range, in radians (`friction.screw.lead_angle_deg`).
pub fn lead_angle_range_rad() -> [f64; 2] {
    let r = range_of("friction.screw.lead_angle_deg").expect("the lead angle has a range");
    [r.lo.to_radians(), r.hi.to_radians()]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every range is a finite, non-empty interval with a unit and a source; each key
    /// appears once.
    #[test]
    fn ranges_are_intervals_with_units_and_sources() {
        for (i, r) in RANGES.iter().enumerate() {
            assert!(r.lo.is_finite() && r.hi.is_finite() && r.lo < r.hi, "{r:?}");
            assert!(!r.unit.is_empty() && !r.source.is_empty(), "{r:?}");
            assert!(r.field.contains('.'), "{r:?}");
            assert!(
                RANGES[..i].iter().all(|o| o.field != r.field),
                "{} twice",
                r.field
            );
            assert_eq!(range_of(r.field), Some(r));
        }
        assert_eq!(range_of("friction.nonsense"), None);
        for r in RATIO_RANGES {
            assert!(range_of(r.numerator).is_some() && range_of(r.denominator).is_some());
            assert!(r.lo < r.hi);
        }
    }

    /// The derived ranges agree with the ranges they come from: the breakaway range is
    /// the Coulomb range times the ratio's; the friction angle's the coefficient's
    /// arctangent (to the rounding of a tenth of a degree); the lead angle's covers the
    /// catalogue leads on the catalogue diameters.
    #[test]
    fn derived_ranges_follow_from_their_sources() {
        let r = |f| range_of(f).unwrap();
        let (c, b, k) = (
            r("friction.coulomb_n"),
            r("friction.breakaway_n"),
            RATIO_RANGES[0],
        );
        assert!((b.lo - c.lo * k.lo).abs() < 1e-12 && (b.hi - c.hi * k.hi).abs() < 1e-12);
        let (mu, phi) = (
            r("friction.screw.friction_coefficient"),
            r("friction.screw.friction_angle_deg"),
        );
        assert!((mu.lo.atan().to_degrees() - phi.lo).abs() < 0.05);
        assert!((mu.hi.atan().to_degrees() - phi.hi).abs() < 0.05);
        let (lead, d, lam) = (
            r("friction.screw.lead_mm"),
            r("friction.screw.mean_diameter_mm"),
            r("friction.screw.lead_angle_deg"),
        );
        let angle = |l: f64, dm: f64| (l / (std::f64::consts::PI * dm)).atan().to_degrees();
        assert!(lam.lo <= angle(lead.lo, d.hi) && angle(lead.hi, d.lo) <= lam.hi);
        // mass = time constant × damping, 5–30 ms
        let (m, bb) = (r("actuator.mass_kg"), r("actuator.damping_n_s_per_m"));
        assert!(m.lo <= 0.005 * bb.lo && 0.03 * bb.hi <= m.hi);
        // damping = force over no-load speed
        let f = r("actuator.force_max_n");
        assert!((bb.lo - f.lo / 0.06).abs() < 1e-9 && (bb.hi - f.hi / 0.01).abs() < 1e-9);
    }
}
