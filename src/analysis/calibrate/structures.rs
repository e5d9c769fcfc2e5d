//! The model structures a calibration fits: one row each, in one table. A structure is
//! the base model's fitted parameters plus the elements it adds (fitted parameters,
//! switches tried over their values, keys it sets when absent), and the plant that
//! runs it. Adding a structure is adding a row to [`STRUCTURES`].

/// How a fitted value reaches the study.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Edit {
    /// The value is the study key `name` itself (a `[i]` suffix names an array's
    /// element).
    Field,
    /// `friction.breakaway_n = ratio × friction.coulomb_n`: F_s ≥ F_c by construction.
    BreakawayRatio,
    /// `friction.forward_efficiency = η_f` with `friction.backdrive_efficiency` derived
    /// for a sliding screw of lead angle [`FIXED_LEAD_ANGLE_DEG`]: the pair is one
    /// screw's by construction.
    ForwardEfficiency,
}

/// The lead angle of the screw whose efficiencies [`Edit::ForwardEfficiency`] derives
/// when the study gives efficiencies rather than the screw: a 2 mm lead on a 10 mm
/// mean diameter, `atan(2 / (π 10))`.
pub const FIXED_LEAD_ANGLE_DEG: f64 = 3.643;

/// One fitted parameter of a structure.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParamDef {
    /// The study key (`actuator.mass_kg`, `initial.pose_offset_mm[2]`) or, for a
    /// derived parameter, its name (`friction.breakaway_ratio`).
    pub name: &'static str,
    pub edit: Edit,
    /// When the key's array is absent from the study, the array created (zeros) has
    /// this many elements.
    pub array_len: usize,
    /// The range used when the documented physical ranges have none for this name:
    /// `(lo, hi, unit, why)`. Controller settings have no physical range; their
    /// ranges say what is a sensible setting.
    pub fallback: (f64, f64, &'static str, &'static str),
}

/// One element of a structure.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Element {
    Fit(ParamDef),
    /// The first of these alternatives the study accepts (e.g. the screw's physical
    /// quantities, else its efficiencies).
    OneOf(&'static [&'static [Element]]),
    /// A categorical switch: the structure is fitted once per value (TOML literals).
    Choice(&'static str, &'static [&'static str]),
    /// A key set to this TOML literal when the study does not give it.
    Default(&'static str, &'static str),
    /// A key removed from the study (the fitted values derive it).
    Remove(&'static str),
}

/// The plant a structure's runs use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Plant {
    /// The kernel's decoupled legs (`kernel::simulate` in f64).
    Decoupled,
    /// The coupled rigid-body closed loop.
    Coupled,
}

/// One row of the table.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StructureDef {
    pub name: &'static str,
    pub what: &'static str,
    /// What the structure adds to [`BASE`].
    pub adds: &'static [Element],
    pub plant: Plant,
    /// The union of every other structure's elements (those the study accepts).
    pub union: bool,
}

const fn fit(name: &'static str, lo: f64, hi: f64, unit: &'static str, why: &'static str) -> Element {
    Element::Fit(ParamDef {
        name,
        edit: Edit::Field,
        array_len: 0,
        fallback: (lo, hi, unit, why),
    })
}

const SCREW: &[Element] = &[
    Element::Remove("friction.forward_efficiency"),
    Element::Remove("friction.backdrive_efficiency"),
    Element::Remove("friction.screw.mean_diameter_mm"),
    Element::Remove("friction.screw.friction_angle_deg"),
    Element::Default("friction.screw.lead_mm", "2.0"),
    // the lead angle replaces the diameter removed above (5.2 deg: a 2 mm lead on a
    // 7 mm mean diameter), so that the screw is whole before either is fitted
    Element::Default("friction.screw.lead_angle_deg", "5.2"),
    fit(
        "friction.screw.friction_coefficient",
        0.08,
        0.25,
        "1",
        "lubricated steel on bronze or acetal",
    ),
    fit(
        "friction.screw.lead_angle_deg",
        1.5,
        8.0,
        "deg",
        "acme screws of 1-4 mm lead on 6-16 mm diameter",
    ),
];

const EFFICIENCIES: &[Element] = &[Element::Fit(ParamDef {
    name: "friction.forward_efficiency",
    edit: Edit::ForwardEfficiency,
    array_len: 0,
    fallback: (
        0.2,
        0.45,
        "1",
        "a sliding screw of 3.6 deg lead angle with flank friction 0.08-0.25",
    ),
})];

/// The present model's fitted parameters.
pub const BASE: &[Element] = &[
    fit("actuator.mass_kg", 0.5, 50.0, "kg", "reflected rotor inertia"),
    fit(
        "actuator.damping_n_s_per_m",
        500.0,
        15000.0,
        "N s/m",
        "stall force over no-load speed",
    ),
    fit("actuator.power_max_w", 12.0, 60.0, "W", "12 V at 1-5 A"),
    fit(
        "friction.coulomb_n",
        3.0,
        15.0,
        "N",
        "sliding friction of motor, gearbox and seals",
    ),
    Element::Fit(ParamDef {
        name: "friction.breakaway_ratio",
        edit: Edit::BreakawayRatio,
        array_len: 0,
        fallback: (
            1.0,
            2.0,
            "1",
            "static over sliding friction of lubricated contacts",
        ),
    }),
    Element::OneOf(&[SCREW, EFFICIENCIES]),
    fit("disturbance.amplitude_n", 0.0, 5.0, "N", "unmodelled leg force"),
    fit(
        "trajectory.sweep_speed_mm_s",
        5.0,
        50.0,
        "mm/s",
        "inspection sweep speeds",
    ),
    fit(
        "trajectory.z_speed_mm_s",
        1.0,
        20.0,
        "mm/s",
        "inspection step speeds",
    ),
    fit(
        "controllers.smc.eta",
        0.02,
        1.0,
        "1",
        "a setting: switching gain as a fraction of full duty",
    ),
    fit(
        "controllers.smc.phi_mm_s",
        10.0,
        1000.0,
        "mm/s",
        "a setting: boundary layer of tanh(s/phi)",
    ),
];

/// Every structure, in the order they are fitted and reported.
pub const STRUCTURES: &[StructureDef] = &[
    StructureDef {
        name: "base",
        what: "the present model",
        adds: &[],
        plant: Plant::Decoupled,
        union: false,
    },
    StructureDef {
        name: "initial",
        what: "the platform starts off its first pose (a z offset), so the first hold has an error",
        adds: &[Element::Fit(ParamDef {
            name: "initial.pose_offset_mm[2]",
            edit: Edit::Field,
            array_len: 3,
            fallback: (
                -5.0,
                5.0,
                "mm",
                "a positioning move's residual error before the run",
            ),
        })],
        plant: Plant::Decoupled,
        union: false,
    },
    StructureDef {
        name: "pwm",
        what: "a PWM deadband: the first part of every duty does not drive the motor",
        adds: &[fit(
            "actuator.pwm_deadband",
            0.0,
            0.15,
            "1",
            "H-bridge dead time and the motor's minimum voltage",
        )],
        plant: Plant::Decoupled,
        union: false,
    },
    StructureDef {
        name: "electrical",
        what: "the motor's electrical lag L/R",
        adds: &[fit(
            "actuator.electrical_time_constant_ms",
            0.05,
            5.0,
            "ms",
            "L/R of small brushed DC motors",
        )],
        plant: Plant::Decoupled,
        union: false,
    },
    StructureDef {
        name: "backlash",
        what: "backlash between screw and nut",
        adds: &[fit(
            "actuator.backlash_mm",
            0.0,
            0.5,
            "mm",
            "acme nuts without preload",
        )],
        plant: Plant::Decoupled,
        union: false,
    },
    StructureDef {
        name: "pi_form",
        what: "the vendor PI's form: anti-windup, integrator deadband, leak, output deadband",
        adds: &[
            Element::Choice(
                "controllers.pi.anti_windup",
                &["\"clamp\"", "\"conditional\"", "\"none\""],
            ),
            fit(
                "controllers.pi.integrator_deadband_mm",
                0.0,
                1.0,
                "mm",
                "a setting: a position tolerance of a few sensor counts",
            ),
            fit(
                "controllers.pi.integral_leak_per_s",
                0.0,
                5.0,
                "1/s",
                "a setting: forgetting time from 0.2 s up",
            ),
            fit(
                "controllers.pi.output_deadband",
                0.0,
                0.1,
                "1",
                "a setting: commands below a tenth of full duty dropped at most",
            ),
        ],
        plant: Plant::Decoupled,
        union: false,
    },
    StructureDef {
        name: "coupled",
        what: "the coupled rigid-body platform as the true plant",
        adds: &[],
        plant: Plant::Coupled,
        union: false,
    },
    StructureDef {
        name: "all",
        what: "every element the study accepts, together",
        adds: &[],
        plant: Plant::Decoupled,
        union: true,
    },
];

/// The row named `name`.
pub fn structure(name: &str) -> Option<&'static StructureDef> {
    STRUCTURES.iter().find(|s| s.name == name)
}

/// Every parameter any structure may fit (each once), in table order.
pub fn all_parameters() -> Vec<&'static ParamDef> {
    fn walk(es: &'static [Element], out: &mut Vec<&'static ParamDef>) {
        for e in es {
            match e {
                Element::Fit(p) if !out.iter().any(|q| q.name == p.name) => out.push(p),
                Element::OneOf(alts) => alts.iter().for_each(|a| walk(a, out)),
                _ => {}
            }
        }
    }
    let mut out = Vec::new();
    walk(BASE, &mut out);
    for s in STRUCTURES {
        walk(s.adds, &mut out);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_every_range_is_ordered() {
        for (i, s) in STRUCTURES.iter().enumerate() {
            assert!(STRUCTURES[..i].iter().all(|t| t.name != s.name), "{}", s.name);
        }
        for p in all_parameters() {
            let (lo, hi, unit, why) = p.fallback;
            assert!(lo < hi && !unit.is_empty() && !why.is_empty(), "{}", p.name);
        }
    }

    /// The fixed lead angle is the stated screw's.
    #[test]
    fn the_fixed_lead_angle_is_a_2_mm_lead_on_10_mm() {
        let lambda = (2.0f64 / (std::f64::consts::PI * 10.0)).atan().to_degrees();
        assert!((lambda - FIXED_LEAD_ANGLE_DEG).abs() < 1e-3, "{lambda}");
    }
}
