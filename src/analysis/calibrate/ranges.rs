//! STAND-IN, TO BE REPLACED AT MERGE by the model's table of documented physical
//! ranges (`crate::model::ranges`, same names and signatures): change the one `use`
//! line in `calibrate/mod.rs` and delete this file. The ranges below are plausible
//! values for a ~150 N, 12 V lead-screw linear actuator, not the documented table.

/// A documented physical range of one study key.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhysicalRange {
    /// The study's dotted key, e.g. `friction.coulomb_n`.
    pub field: &'static str,
    pub lo: f64,
    pub hi: f64,
    /// The key's unit.
    pub unit: &'static str,
    pub source: &'static str,
}

pub const RANGES: &[PhysicalRange] = &[
    PhysicalRange {
        field: "actuator.mass_kg",
        lo: 0.5,
        hi: 50.0,
        unit: "kg",
        source: "stand-in: rotor inertia reflected through gearbox and screw",
    },
    PhysicalRange {
        field: "actuator.damping_n_s_per_m",
        lo: 500.0,
        hi: 15000.0,
        unit: "N s/m",
        source: "stand-in: stall force over no-load speed (150 N, 10-300 mm/s)",
    },
    PhysicalRange {
        field: "actuator.power_max_w",
        lo: 12.0,
        hi: 60.0,
        unit: "W",
        source: "stand-in: 12 V at 1-5 A",
    },
    PhysicalRange {
        field: "friction.coulomb_n",
        lo: 3.0,
        hi: 15.0,
        unit: "N",
        source: "stand-in: docs/model.md, Friction",
    },
    PhysicalRange {
        field: "friction.breakaway_ratio",
        lo: 1.0,
        hi: 2.0,
        unit: "1",
        source: "stand-in: static over sliding friction of lubricated contacts",
    },
    PhysicalRange {
        field: "friction.forward_efficiency",
        lo: 0.2,
        hi: 0.45,
        unit: "1",
        source: "stand-in: acme screws, docs/model.md, Friction",
    },
    PhysicalRange {
        field: "friction.screw.friction_coefficient",
        lo: 0.08,
        hi: 0.25,
        unit: "1",
        source: "stand-in: lubricated steel on bronze or acetal",
    },
    PhysicalRange {
        field: "friction.screw.lead_angle_deg",
        lo: 1.5,
        hi: 8.0,
        unit: "deg",
        source: "stand-in: acme screws of 1-4 mm lead on 6-16 mm diameter",
    },
    PhysicalRange {
        field: "disturbance.amplitude_n",
        lo: 0.0,
        hi: 5.0,
        unit: "N",
        source: "stand-in: cable drag and seal variation",
    },
    PhysicalRange {
        field: "trajectory.sweep_speed_mm_s",
        lo: 5.0,
        hi: 50.0,
        unit: "mm/s",
        source: "stand-in: inspection sweeps",
    },
    PhysicalRange {
        field: "trajectory.z_speed_mm_s",
        lo: 1.0,
        hi: 20.0,
        unit: "mm/s",
        source: "stand-in: inspection steps",
    },
];

/// The documented range of the dotted study key `field`.
pub fn range_of(field: &str) -> Option<&'static PhysicalRange> {
    RANGES.iter().find(|r| r.field == field)
}
