//! The run configuration: one TOML file, validated as a whole so that every bad field is
//! named at once. The built-in default is the paper's prototype (Table 1), so nothing
//! needs a file to start.

use crate::messages::MAX_JOINTS;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;

/// Everything a run is configured by. Later stages add their own sections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub arm: ArmConfig,
}

/// Geometry of the arm (the paper's Table 1 symbols in brackets) and its joint limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmConfig {
    /// Number of universal joints [N].
    pub joints: usize,
    /// Radius of the cable holes' circle on the tube's end plate [R], m.
    pub tube_radius_m: f64,
    /// Distance from a tube's end plate to the universal joint's centre [D], m.
    pub joint_offset_m: f64,
    /// Length of one tubular link [H], m.
    pub tube_length_m: f64,
    /// Number of holes in each end plate [M]; cable j of joint k uses hole angle
    /// k·360°/M + (j-1)·120°.
    pub holes: usize,
    /// Limits applied to every joint not listed in `joint_limits`.
    pub default_limits: JointLimits,
    /// Per-joint limits, base first. Empty: every joint uses `default_limits`;
    /// otherwise exactly `joints` entries.
    pub joint_limits: Vec<JointLimits>,
}

/// Box limits of one universal joint's two angles, rad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimits {
    pub alpha_min_rad: f64,
    pub alpha_max_rad: f64,
    pub beta_min_rad: f64,
    pub beta_max_rad: f64,
}

impl JointLimits {
    /// The same symmetric range on both axes.
    pub fn symmetric(limit_rad: f64) -> Self {
        Self { alpha_min_rad: -limit_rad, alpha_max_rad: limit_rad, beta_min_rad: -limit_rad, beta_max_rad: limit_rad }
    }
}

/// Default joint range, ±25° on each axis (an estimate: the paper gives none). Two tubes
/// whose plates are 2D apart touch at radius R when the total bend reaches 2·atan(D/R) =
/// 39.1° for the prototype; ±25° on both axes at once bends 34.8° (cos = cos²25°).
pub const DEFAULT_JOINT_LIMIT_RAD: f64 = 25.0 * std::f64::consts::PI / 180.0;

impl Default for ArmConfig {
    /// The prototype of the paper's Table 1.
    fn default() -> Self {
        Self {
            joints: 5,
            tube_radius_m: 0.0338,
            joint_offset_m: 0.012,
            tube_length_m: 0.106,
            holes: 15,
            default_limits: JointLimits::symmetric(DEFAULT_JOINT_LIMIT_RAD),
            joint_limits: Vec::new(),
        }
    }
}

impl ArmConfig {
    /// Limits of joint `k` (0-based).
    pub fn limits(&self, k: usize) -> JointLimits {
        self.joint_limits.get(k).copied().unwrap_or(self.default_limits)
    }

    /// Number of cables, 3N.
    pub fn cables(&self) -> usize {
        3 * self.joints
    }

    /// Length of the straight arm, N·(2D + H), m.
    pub fn straight_length(&self) -> f64 {
        self.joints as f64 * (2.0 * self.joint_offset_m + self.tube_length_m)
    }

    /// The same arm with `joints` joints: M becomes 3N (the prototype's pattern), and
    /// per-joint limits must already match (they cannot be guessed).
    pub fn with_joints(&self, joints: usize) -> Self {
        Self { joints, holes: 3 * joints, ..self.clone() }
    }

    /// Every problem with this arm, each naming its field and value.
    pub fn problems(&self) -> Vec<FieldError> {
        let mut errors = Vec::new();
        let n = self.joints;
        if n == 0 || n > MAX_JOINTS {
            errors.push(FieldError::new("arm.joints", n, format!("must be 1..={MAX_JOINTS}")));
        }
        for (field, value) in [
            ("arm.tube_radius_m", self.tube_radius_m),
            ("arm.joint_offset_m", self.joint_offset_m),
            ("arm.tube_length_m", self.tube_length_m),
        ] {
            if !value.is_finite() || value <= 0.0 {
                errors.push(FieldError::new(field, value, "must be a finite length > 0 m"));
            }
        }
        if self.holes % 3 != 0 {
            errors.push(FieldError::new(
                "arm.holes",
                self.holes,
                "must be a multiple of 3 (each joint's three cables sit 120° apart on holes)",
            ));
        }
        if self.holes < 3 * n {
            errors.push(FieldError::new(
                "arm.holes",
                self.holes,
                format!("must be at least 3·joints = {} so that no two cables share a hole", 3 * n),
            ));
        }
        check_limits("arm.default_limits", &self.default_limits, &mut errors);
        if !self.joint_limits.is_empty() && self.joint_limits.len() != n {
            errors.push(FieldError::new(
                "arm.joint_limits",
                format!("{} entries", self.joint_limits.len()),
                format!("must be empty or have one entry per joint ({n})"),
            ));
        }
        for (k, limits) in self.joint_limits.iter().enumerate() {
            check_limits(&format!("arm.joint_limits[{k}]"), limits, &mut errors);
        }
        errors
    }
}

fn check_limits(prefix: &str, l: &JointLimits, errors: &mut Vec<FieldError>) {
    let half_pi = std::f64::consts::FRAC_PI_2;
    for (axis, min, max) in [("alpha", l.alpha_min_rad, l.alpha_max_rad), ("beta", l.beta_min_rad, l.beta_max_rad)] {
        for (bound, value) in [("min", min), ("max", max)] {
            if !value.is_finite() || value.abs() >= half_pi {
                errors.push(FieldError::new(
                    format!("{prefix}.{axis}_{bound}_rad"),
                    value,
                    "must be finite and inside (-π/2, π/2)",
                ));
            }
        }
        if min.is_finite() && max.is_finite() && min > max {
            errors.push(FieldError::new(
                format!("{prefix}.{axis}_min_rad"),
                min,
                format!("is above {axis}_max_rad = {max}"),
            ));
        }
    }
}

impl Config {
    /// Parse and validate a TOML document. `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let config: Config =
            toml::from_str(text).map_err(|e| ConfigError::Parse { origin: origin.to_string(), message: e.to_string() })?;
        config.validated()
    }

    /// Read, parse and validate a TOML file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError::Io { path: path.display().to_string(), message: e.to_string() })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Self if every field is valid, else every problem found.
    pub fn validated(self) -> Result<Self, ConfigError> {
        let problems = self.arm.problems();
        if problems.is_empty() {
            Ok(self)
        } else {
            Err(ConfigError::Invalid(problems))
        }
    }

    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).expect("a Config always serialises")
    }
}

/// One bad field: where, what it held, and what it must be.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    pub field: String,
    pub value: String,
    pub problem: String,
}

impl FieldError {
    pub fn new(field: impl Into<String>, value: impl fmt::Display, problem: impl Into<String>) -> Self {
        Self { field: field.into(), value: value.to_string(), problem: problem.into() }
    }
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} = {}: {}", self.field, self.value, self.problem)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {message}")]
    Io { path: String, message: String },
    #[error("config {origin} is not valid TOML for cdhrm: {message}")]
    Parse { origin: String, message: String },
    #[error("invalid config: {}", .0.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("; "))]
    Invalid(Vec<FieldError>),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_the_papers_prototype_and_valid() {
        let c = Config::default().validated().unwrap();
        assert_eq!(c.arm.joints, 5);
        assert_eq!(c.arm.holes, 15);
        assert_eq!(c.arm.cables(), 15);
        assert!((c.arm.straight_length() - 0.65).abs() < 1e-12);
    }

    #[test]
    fn toml_round_trip() {
        let c = Config::default();
        let back = Config::from_toml_str(&c.to_toml_string(), "test").unwrap();
        assert_eq!(c, back);
    }

    #[test]
    fn partial_file_keeps_defaults() {
        let c = Config::from_toml_str("[arm]\njoints = 4\nholes = 12\n", "test").unwrap();
        assert_eq!(c.arm.joints, 4);
        assert_eq!(c.arm.tube_radius_m, 0.0338);
    }

    fn problems_of(text: &str) -> Vec<FieldError> {
        match Config::from_toml_str(text, "test") {
            Err(ConfigError::Invalid(p)) => p,
            other => panic!("expected Invalid, got {other:?}"),
        }
    }

    #[test]
    fn every_bad_field_is_named_with_its_value() {
        let p = problems_of(
            "[arm]\njoints = 0\ntube_radius_m = nan\njoint_offset_m = -0.01\ntube_length_m = inf\nholes = 14\n",
        );
        let fields: Vec<&str> = p.iter().map(|e| e.field.as_str()).collect();
        assert!(fields.contains(&"arm.joints"), "{p:?}");
        assert!(fields.contains(&"arm.tube_radius_m"));
        assert!(fields.contains(&"arm.joint_offset_m"));
        assert!(fields.contains(&"arm.tube_length_m"));
        assert!(fields.contains(&"arm.holes"));
        let radius = p.iter().find(|e| e.field == "arm.tube_radius_m").unwrap();
        assert_eq!(radius.value, "NaN");
        let offset = p.iter().find(|e| e.field == "arm.joint_offset_m").unwrap();
        assert_eq!(offset.value, "-0.01");
    }

    #[test]
    fn too_few_holes_and_too_many_joints() {
        let p = problems_of("[arm]\njoints = 6\nholes = 15\n");
        assert_eq!(p.len(), 1);
        assert_eq!(p[0].field, "arm.holes");
        assert_eq!(p[0].value, "15");
        let p = problems_of(&format!("[arm]\njoints = {}\nholes = {}\n", MAX_JOINTS + 1, 3 * (MAX_JOINTS + 1)));
        assert_eq!(p[0].field, "arm.joints");
    }

    #[test]
    fn limits_out_of_order_or_wrong_count() {
        let p = problems_of(
            "[arm]\njoints = 2\nholes = 6\n[[arm.joint_limits]]\nalpha_min_rad = 0.3\nalpha_max_rad = -0.3\nbeta_min_rad = -0.3\nbeta_max_rad = 0.3\n",
        );
        let fields: Vec<&str> = p.iter().map(|e| e.field.as_str()).collect();
        assert!(fields.contains(&"arm.joint_limits"), "{p:?}");
        assert!(fields.contains(&"arm.joint_limits[0].alpha_min_rad"), "{p:?}");
    }

    #[test]
    fn unknown_field_is_a_parse_error_naming_it() {
        match Config::from_toml_str("[arm]\njionts = 5\n", "x.toml") {
            Err(ConfigError::Parse { message, .. }) => assert!(message.contains("jionts"), "{message}"),
            other => panic!("{other:?}"),
        }
    }
}
