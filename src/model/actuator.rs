//! One leg's electromechanical actuator as the plant and the controllers see it: the
//! moving mass reflected to the rod, the viscous damping (back-EMF and viscous
//! friction), a return stiffness about full retraction and the force at full duty,
//! `m ẍ = F_max d − b ẋ − k x + F_load`. Its own file because both the friction model
//! ([`crate::model::friction`]) and the leg's integrator ([`crate::model::plant`])
//! read it, and neither should import the other for it.

use crate::model::real::Real;

/// Actuator parameters in SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Actuator<T> {
    /// Moving mass m (kg).
    pub m: T,
    /// Viscous friction b (N·s/m).
    pub b: T,
    /// Stiffness k about full retraction (N/m).
    pub k: T,
    /// Force at full duty F_max (N).
    pub f_max: T,
}

impl<T: Real> Actuator<T> {
    /// The same actuator at another precision.
    pub fn cast<U: Real>(&self) -> Actuator<U> {
        Actuator {
            m: U::c(self.m.f64()),
            b: U::c(self.b.f64()),
            k: U::c(self.k.f64()),
            f_max: U::c(self.f_max.f64()),
        }
    }
}
