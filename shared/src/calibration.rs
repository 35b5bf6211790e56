//! `[calibration]`: what `cdhrm-calibrate` identified of the arm as built, in the
//! drawing's terms: each part's deviation from `[arm]`. The controller (the solver's
//! setpoints and pose estimate, the planner's checks) builds its arm from `[arm]` with
//! these applied; absent, from the drawing alone. Lengths in mm and angles in degrees,
//! as the tolerances are given.

use crate::config::{ArmConfig, FieldError};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// What it was identified from (runs, tool version): for the reader, never read.
    pub source: String,
    /// Per cable: where its encoder reads zero off the straight arm's slider position.
    pub encoder_zero_mm: Vec<f64>,
    /// Per cable: its axial stiffness over `mechanics.cable_axial_stiffness_n`.
    pub stiffness_factor: Vec<f64>,
    /// Per tube: its length off `arm.tube_length_m`.
    pub tube_length_mm: Vec<f64>,
    /// Per plate (2N + 1, the base's first): its offset from its joint's centre off
    /// `arm.joint_offset_m`.
    pub plate_offset_mm: Vec<f64>,
    /// Per plate, per cable: its hole's radius off `arm.tube_radius_m` and its angle
    /// off eq (3)'s.
    pub hole_radius_mm: Vec<Vec<f64>>,
    pub hole_angle_deg: Vec<Vec<f64>>,
}

impl CalibrationConfig {
    /// Every list the size `arm` needs, every value finite and within what leaves the
    /// part a part (the bounds the tolerances have).
    pub(crate) fn problems(&self, arm: &ArmConfig, errors: &mut Vec<FieldError>) {
        let (cables, plates) = (arm.cables(), 2 * arm.joints + 1);
        let length_bound = 0.5 * arm.joint_offset_m.min(arm.tube_length_m) * 1e3;
        let lists: [(&str, &[f64], usize, f64); 4] = [
            ("calibration.encoder_zero_mm", &self.encoder_zero_mm, cables, 10.0),
            ("calibration.stiffness_factor", &self.stiffness_factor, cables, f64::INFINITY),
            ("calibration.tube_length_mm", &self.tube_length_mm, arm.joints, length_bound),
            ("calibration.plate_offset_mm", &self.plate_offset_mm, plates, length_bound),
        ];
        for (field, values, want, bound) in lists {
            check_list(field, values, want, bound, errors);
        }
        for (m, v) in self.stiffness_factor.iter().enumerate() {
            if v.is_finite() && !(0.5..=1.5).contains(v) {
                errors.push(FieldError::new(
                    format!("calibration.stiffness_factor[{m}]"),
                    v,
                    "must be within 0.5..=1.5",
                ));
            }
        }
        let tables = [
            ("calibration.hole_radius_mm", &self.hole_radius_mm, 0.5 * arm.tube_radius_m * 1e3),
            ("calibration.hole_angle_deg", &self.hole_angle_deg, 10.0),
        ];
        for (field, table, bound) in tables {
            if table.len() != plates {
                errors.push(FieldError::new(field, table.len(), format!("must have {plates} plates (2N + 1)")));
                continue;
            }
            for (p, row) in table.iter().enumerate() {
                check_list(&format!("{field}[{p}]"), row, cables, bound, errors);
            }
        }
    }
}

fn check_list(field: &str, values: &[f64], want: usize, bound: f64, errors: &mut Vec<FieldError>) {
    if values.len() != want {
        errors.push(FieldError::new(field, values.len(), format!("must have {want} values")));
        return;
    }
    for (m, v) in values.iter().enumerate() {
        if !v.is_finite() || v.abs() > bound {
            errors.push(FieldError::new(format!("{field}[{m}]"), v, format!("must be finite and within ±{bound}")));
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::{Config, ConfigError};

    /// The fields a config's `[calibration]` is refused for (none: accepted).
    fn refused(text: &str) -> Vec<String> {
        match Config::from_toml_str(text, "test") {
            Ok(_) => Vec::new(),
            Err(ConfigError::Invalid(p)) => p.iter().map(|e| e.field.clone()).collect(),
            Err(e) => vec![e.to_string()],
        }
    }

    /// `[calibration]` for the prototype, its first zero and stiffness factor given.
    fn prototype(zero: &str, factor: &str) -> String {
        format!(
            "[calibration]\nencoder_zero_mm = [{zero}, {z}]\nstiffness_factor = [{factor}, {f}]\n\
             tube_length_mm = [0, 0, 0, 0, 0]\nplate_offset_mm = [{p}]\nhole_radius_mm = [{h}]\nhole_angle_deg = [{h}]\n",
            z = ["0"; 14].join(", "),
            f = ["1.0"; 14].join(", "),
            p = ["0"; 11].join(", "),
            h = vec![format!("[{}]", ["0"; 15].join(", ")); 11].join(", "),
        )
    }

    #[test]
    fn a_calibration_of_the_arms_size_is_accepted_and_a_wrong_one_named() {
        assert_eq!(refused(&prototype("0.05", "1.02")), Vec::<String>::new());
        let wrong = refused("[calibration]\nencoder_zero_mm = [0.0, 0.1]\nstiffness_factor = []\n");
        for field in [
            "calibration.encoder_zero_mm",
            "calibration.stiffness_factor",
            "calibration.tube_length_mm",
            "calibration.hole_radius_mm",
        ] {
            assert!(wrong.iter().any(|f| f == field), "{field} not named in {wrong:?}");
        }
    }

    #[test]
    fn a_value_out_of_its_bounds_is_named_with_its_index() {
        assert_eq!(refused(&prototype("12.5", "1.0")), vec!["calibration.encoder_zero_mm[0]"]);
        assert_eq!(refused(&prototype("0", "2.0")), vec!["calibration.stiffness_factor[0]"]);
        assert_eq!(refused(&prototype("nan", "1.0")), vec!["calibration.encoder_zero_mm[0]"]);
    }
}
