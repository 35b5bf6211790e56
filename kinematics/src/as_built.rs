//! The arm as built: every part off its drawing by its own deviation, drawn from
//! tolerances with a seed (`[plant.as_built]`). The simulated plant is built from these;
//! the controller is told only the drawing (or a calibrated copy of it), so whatever the
//! deviations cost at the tip is measured against the truth, not assumed.
//!
//! Plates are numbered from the base: plate 0 is the base's, tube i has plate 2i + 1 at
//! its start and 2i + 2 at its end; joint i lies between plates 2i and 2i + 1.

use cdhrm_shared::calibration::CalibrationConfig;
use cdhrm_shared::config::{AsBuiltConfig, Tolerances};
use cdhrm_shared::ArmConfig;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Every part's deviation from the drawing (SI units).
#[derive(Debug, Clone, PartialEq)]
pub struct Deviations {
    /// Per plate (2N + 1) and cable (3N): the hole's radius off R, m, and its angle off
    /// eq (3)'s phi, rad. A cable's hole is drilled in every plate it crosses.
    pub hole_radius_m: Vec<Vec<f64>>,
    pub hole_angle_rad: Vec<Vec<f64>>,
    /// Per plate: its distance from its joint's centre off D, m (the last plate, the
    /// tip's, has no joint beyond it: unused).
    pub plate_offset_m: Vec<f64>,
    /// Per tube: its length off H, m.
    pub tube_length_m: Vec<f64>,
    /// Per cable: where its encoder reads zero off the straight arm's slider position, m.
    pub encoder_zero_m: Vec<f64>,
    /// Per cable: its axial stiffness over the drawing's EA.
    pub stiffness_factor: Vec<f64>,
}

impl Deviations {
    /// None: the arm exactly as drawn.
    pub fn none(arm: &ArmConfig) -> Self {
        let (n, plates, cables) = (arm.joints, 2 * arm.joints + 1, arm.cables());
        Self {
            hole_radius_m: vec![vec![0.0; cables]; plates],
            hole_angle_rad: vec![vec![0.0; cables]; plates],
            plate_offset_m: vec![0.0; plates],
            tube_length_m: vec![0.0; n],
            encoder_zero_m: vec![0.0; cables],
            stiffness_factor: vec![1.0; cables],
        }
    }

    /// Every deviation drawn uniformly within ± its tolerance, from `seed`: the same arm
    /// for the same seed, tolerances and N.
    pub fn draw(arm: &ArmConfig, tolerances: &Tolerances, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut within = |band: f64| if band > 0.0 { rng.random_range(-band..=band) } else { 0.0 };
        let mut d = Self::none(arm);
        let t = tolerances;
        for plate in 0..d.hole_radius_m.len() {
            for r in 0..arm.cables() {
                d.hole_radius_m[plate][r] = within(t.hole_mm * 1e-3);
                d.hole_angle_rad[plate][r] = within(t.angle_deg.to_radians());
            }
        }
        d.plate_offset_m.iter_mut().for_each(|v| *v = within(t.length_mm * 1e-3));
        d.tube_length_m.iter_mut().for_each(|v| *v = within(t.length_mm * 1e-3));
        d.encoder_zero_m.iter_mut().for_each(|v| *v = within(t.zero_mm * 1e-3));
        d.stiffness_factor.iter_mut().for_each(|v| *v = 1.0 + within(t.ea_percent * 1e-2));
        d
    }

    /// The deviations `[plant.as_built]` gives for `arm`.
    pub fn of(arm: &ArmConfig, config: &AsBuiltConfig) -> Self {
        Self::draw(arm, &config.tolerances, config.seed)
    }

    /// The deviations a validated `[calibration]` gives (mm and degrees to SI).
    pub fn from_calibration(c: &CalibrationConfig) -> Self {
        let mm = |v: &[f64]| v.iter().map(|x| x * 1e-3).collect::<Vec<f64>>();
        Self {
            hole_radius_m: c.hole_radius_mm.iter().map(|row| mm(row)).collect(),
            hole_angle_rad: c.hole_angle_deg.iter().map(|row| row.iter().map(|d| d.to_radians()).collect()).collect(),
            plate_offset_m: mm(&c.plate_offset_mm),
            tube_length_m: mm(&c.tube_length_mm),
            encoder_zero_m: mm(&c.encoder_zero_mm),
            stiffness_factor: c.stiffness_factor.clone(),
        }
    }

    /// These deviations as a `[calibration]` section.
    pub fn to_calibration(&self, source: impl Into<String>) -> CalibrationConfig {
        let mm = |v: &[f64]| v.iter().map(|x| x * 1e3).collect::<Vec<f64>>();
        CalibrationConfig {
            source: source.into(),
            encoder_zero_mm: mm(&self.encoder_zero_m),
            stiffness_factor: self.stiffness_factor.clone(),
            tube_length_mm: mm(&self.tube_length_m),
            plate_offset_mm: mm(&self.plate_offset_m),
            hole_radius_mm: self.hole_radius_m.iter().map(|row| mm(row)).collect(),
            hole_angle_deg: self
                .hole_angle_rad
                .iter()
                .map(|row| row.iter().map(|r| r.to_degrees()).collect())
                .collect(),
        }
    }

    /// Cable `r`'s hole in plate `plate`, in the plate's frame.
    pub fn hole(&self, arm: &ArmConfig, plate: usize, r: usize) -> Vector3<f64> {
        let drawn = crate::chain::nominal_hole(arm, r);
        let (radius, phi) = (drawn.y.hypot(drawn.z), (-drawn.z).atan2(drawn.y));
        let (radius, phi) = (radius + self.hole_radius_m[plate][r], phi + self.hole_angle_rad[plate][r]);
        Vector3::new(0.0, radius * phi.cos(), -radius * phi.sin())
    }
}

/// The deviations of the simulated arm: `[plant.as_built]`'s, or none (as drawn).
pub fn plant_deviations(config: &cdhrm_shared::Config) -> Option<Deviations> {
    config.plant.as_built.as_ref().map(|b| Deviations::of(&config.arm, b))
}

/// The chain of `arm` built with `deviations`, or exactly as drawn without.
pub fn chain_of(arm: &ArmConfig, deviations: Option<&Deviations>) -> crate::Chain {
    match deviations {
        Some(d) => crate::Chain::as_built(arm, d),
        None => crate::Chain::new(arm),
    }
}

/// The deviations the controller knows of: `[calibration]`'s, or none (the drawing).
pub fn controller_deviations(config: &cdhrm_shared::Config) -> Option<Deviations> {
    config.calibration.as_ref().map(Deviations::from_calibration)
}

/// The chain the controller plans and estimates on: calibrated, or as drawn.
pub fn controller_chain(config: &cdhrm_shared::Config) -> crate::Chain {
    chain_of(&config.arm, controller_deviations(config).as_ref())
}

/// The chain the simulated arm is: as built when `[plant.as_built]` says so, else as drawn.
pub fn plant_chain(config: &cdhrm_shared::Config) -> crate::Chain {
    chain_of(&config.arm, plant_deviations(config).as_ref())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Chain;

    #[test]
    fn an_arm_built_without_deviations_is_the_drawing_to_rounding() {
        for arm in [ArmConfig::default(), ArmConfig::default().with_joints(8)] {
            let (drawn, built) = (Chain::new(&arm), Chain::as_built(&arm, &Deviations::none(&arm)));
            let q: Vec<f64> = (0..drawn.angle_count()).map(|m| 0.3 * ((m as f64) * 0.7).sin()).collect();
            let (a, b) = (drawn.frames(&q), built.frames(&q));
            assert!((a.end().position - b.end().position).norm() < 1e-15);
            for (x, y) in drawn.cable_displacements(&q).iter().zip(built.cable_displacements(&q)) {
                assert!((x - y).abs() < 1e-15, "{x} {y}");
            }
            for r in 0..drawn.cable_count() {
                assert!((drawn.straight_cable_length(r) - built.straight_cable_length(r)).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn deviations_written_as_a_calibration_read_back_as_themselves_and_build_the_controllers_arm() {
        let arm = ArmConfig::default().with_joints(7);
        let d = Deviations::draw(&arm, &Tolerances::default(), 11);
        let back = Deviations::from_calibration(&d.to_calibration("test"));
        let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-15);
        assert!(close(&back.encoder_zero_m, &d.encoder_zero_m) && close(&back.tube_length_m, &d.tube_length_m));
        assert!(back.hole_angle_rad.iter().zip(&d.hole_angle_rad).all(|(a, b)| close(a, b)));
        let config = cdhrm_shared::Config {
            arm: arm.clone(),
            calibration: Some(d.to_calibration("test")),
            ..Default::default()
        };
        let config = config.validated().expect("a drawn arm's deviations are a valid calibration");
        let q: Vec<f64> = (0..arm.joints * 2).map(|m| 0.2 * (m as f64).sin()).collect();
        let (controller, built) = (controller_chain(&config), Chain::as_built(&arm, &d));
        assert!((controller.forward(&q).position - built.forward(&q).position).norm() < 1e-12);
    }

    #[test]
    fn the_same_seed_builds_the_same_arm_and_another_seed_another_within_the_tolerances() {
        let arm = ArmConfig::default();
        let t = Tolerances::default();
        let (a, b, c) = (Deviations::draw(&arm, &t, 7), Deviations::draw(&arm, &t, 7), Deviations::draw(&arm, &t, 8));
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.tube_length_m.iter().all(|v| v.abs() <= t.length_mm * 1e-3));
        assert!(a.encoder_zero_m.iter().any(|v| v.abs() > 0.1 * t.zero_mm * 1e-3), "drawn, not zero");
    }

    #[test]
    fn a_built_arm_is_off_the_drawing_by_about_its_tolerances_and_straight_displacements_are_zero() {
        let arm = ArmConfig::default();
        let built = Chain::as_built(&arm, &Deviations::draw(&arm, &Tolerances::default(), 7));
        let drawn = Chain::new(&arm);
        let zero = vec![0.0; arm.joints * 2];
        // Straight, every cable reads zero displacement on either arm (eq (6) from the
        // straight pose), but the tip is where the built tubes put it.
        assert!(built.cable_displacements(&zero).iter().all(|d| d.abs() < 1e-15));
        let off = (built.forward(&zero).position - drawn.forward(&zero).position).norm();
        assert!(off > 1e-6 && off < 5.0 * 2.0 * arm.joints as f64 * 0.1e-3, "tip {off} m off the drawing");
        // Bent, the same angles pull the cables by slightly other amounts.
        let q: Vec<f64> = (0..10).map(|m| 0.2 * (m as f64).cos()).collect();
        let worst = drawn
            .cable_displacements(&q)
            .iter()
            .zip(built.cable_displacements(&q))
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst > 1e-7 && worst < 1e-3, "cables {worst} m apart");
    }
}
