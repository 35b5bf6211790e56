//! `[insertion]`: a linear stage under the arm's base, and the path its tip leads the body
//! along (follow-the-leader).
//!
//! The stage carries the base (and the cable drives with it) along the base's own x axis,
//! the straight arm's axis: stage position s puts the base's origin at (s, 0, 0) of the
//! world frame, which is the base frame with the stage at its retracted end (s = 0, where
//! it homes). Its drive train is one more drive like the cables' ([hardware]: the same
//! ESCON, EC-max 30, GP 32 C, lead screw and LM10), with its own travel.
//!
//! With a stage, every position the controller exchanges (task points, the pose estimate,
//! the simulator's tip, the obstacles) is in the world frame.

use crate::config::FieldError;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InsertionConfig {
    pub present: bool,
    /// The stage's stroke from its retracted end, m: the servo refuses a setpoint beyond
    /// it, and the simulated stage meets its end stops `END_STOP_MARGIN_M` past either end.
    pub travel_m: f64,
    /// The stage's speed in a follow-the-leader task, m/s (its peak: the insertion is a
    /// rest-to-rest quintic).
    pub speed_m_s: f64,
    /// The tip's path for follow-the-leader, world frame, m: waypoints after the straight
    /// arm's tip (N·(2D + H), 0, 0), its corners rounded to `bend_radius_m`. The body
    /// follows it from the straight arm on: behind the first waypoint it is the x axis.
    pub path_m: Vec<[f64; 3]>,
    /// Radius the path's corners are rounded to, m.
    pub bend_radius_m: f64,
    /// The speed an EtherCAT stage drive homes at, m/s: out to its limit switch at the
    /// stage's retracted end at this speed, back off it at a hundredth of it (CiA 402
    /// homing mode, before the run).
    pub homing_speed_m_s: f64,
}

/// How far past either end of its travel the simulated stage meets a hard stop, m.
pub const END_STOP_MARGIN_M: f64 = 0.005;

impl Default for InsertionConfig {
    fn default() -> Self {
        Self {
            present: false,
            travel_m: 0.6,
            speed_m_s: 0.02,
            path_m: Vec::new(),
            bend_radius_m: 0.4,
            homing_speed_m_s: 0.02,
        }
    }
}

impl InsertionConfig {
    /// Every problem, naming its field; `max_speed_m_s` is the drive train's top speed.
    pub fn problems(&self, straight_length_m: f64, max_speed_m_s: f64, errors: &mut Vec<FieldError>) {
        let field = |name: &str| format!("insertion.{name}");
        if !(self.travel_m.is_finite() && self.travel_m > 0.0) {
            errors.push(FieldError::new(field("travel_m"), self.travel_m, "must be finite and > 0"));
        }
        for (name, value) in [("speed_m_s", self.speed_m_s), ("homing_speed_m_s", self.homing_speed_m_s)] {
            if !(value.is_finite() && value > 0.0 && value <= 0.9 * max_speed_m_s) {
                errors.push(FieldError::new(
                    field(name),
                    value,
                    format!(
                        "must be > 0 and at most 90 % of the drive train's top speed, {:.4} m/s",
                        0.9 * max_speed_m_s
                    ),
                ));
            }
        }
        if !(self.bend_radius_m.is_finite() && self.bend_radius_m > 0.0) {
            errors.push(FieldError::new(field("bend_radius_m"), self.bend_radius_m, "must be finite and > 0"));
        }
        let mut previous = [straight_length_m, 0.0, 0.0];
        for (i, p) in self.path_m.iter().enumerate() {
            let name = field(&format!("path_m[{i}]"));
            let shown = format!("{p:?}");
            if p.iter().any(|v| !v.is_finite()) {
                errors.push(FieldError::new(name, shown, "must be finite"));
                continue;
            }
            let step =
                ((p[0] - previous[0]).powi(2) + (p[1] - previous[1]).powi(2) + (p[2] - previous[2]).powi(2)).sqrt();
            if step < 1e-3 {
                let from = if i == 0 { "the straight arm's tip" } else { "the point before it" };
                errors.push(FieldError::new(name, shown, format!("is {step:.4} m from {from}: at least 1 mm apart")));
            }
            previous = *p;
        }
        if self.present && self.path_m.is_empty() {
            errors.push(FieldError::new(field("path_m"), "[]", "a stage needs the tip's path (at least one point)"));
        }
    }
}
