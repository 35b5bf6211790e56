//! The body's contact with an obstacle the planner was not told of: the "-" task with a
//! sphere in the plant's world alone (`[[plant.obstacle]]`), which the body reaches near
//! the stroke's end. hal-sim must open its emergency stop on the first tick of the touch
//! and the launcher end the run naming the part and the obstacle; the judge checks the
//! touch independently, from the log's true angles through the plant's own chain.

use super::{Exit, Judged, Outcome, MAX_SAFE_STOP_EXCURSION_M};
use crate::log::{self, Record};
use cdhrm_kinematics::clearance::{least_clearance, part_name};
use cdhrm_launcher::supervision::EventKind;

/// The obstacle, given to the plant alone: 47 mm beyond the stroke's end in y, so that the
/// body's 38.8 mm surface reaches its 10 mm radius with the tip about 11 mm short of the
/// end (about t = 2.95 s, well after the pen is on the board).
pub(super) const HIDDEN_OBSTACLE: &str =
    "[[plant.obstacle]]\nkind = \"sphere\"\nname = \"hidden rock\"\ncentre_m = [0.60, -0.062, 0.0]\nradius_m = 0.01\n";

/// The deepest the true body may go into the obstacle: the drives disabled on the tick of
/// the touch, the motors coast to rest on their screws' friction.
const MAX_CONTACT_DEPTH_M: f64 = 0.5e-3;

/// Where the true body first touched an obstacle of the plant's world, and how deep it
/// went: from the log's true angles, not from what hal-sim said.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Touch {
    pub first_tick: u64,
    pub part: usize,
    pub obstacle: String,
    pub deepest_m: f64,
}

/// The true body's first touch in `log`, if it touched anything.
pub(super) fn true_touch(log: &log::Log) -> Option<Touch> {
    let config = log.header.config().ok()?;
    let world = config.world_obstacles();
    let chain = cdhrm_kinematics::as_built::plant_chain(&config);
    let mut frames = cdhrm_kinematics::Frames::default();
    let mut touch: Option<Touch> = None;
    for r in &log.records {
        let Record::Truth { tick, angles, .. } = r else { continue };
        if angles.len() != chain.angle_count() {
            continue;
        }
        chain.frames_into(angles, &mut frames);
        let Some(c) = least_clearance(&frames, config.body_radius_m(), &world).filter(|c| c.metres <= 0.0) else {
            continue;
        };
        match &mut touch {
            None => {
                let obstacle = world[c.obstacle].name().to_string();
                touch = Some(Touch { first_tick: *tick, part: c.part, obstacle, deepest_m: -c.metres })
            }
            Some(t) => t.deepest_m = t.deepest_m.max(-c.metres),
        }
    }
    touch
}

impl Judged {
    /// Stopped on the tick the body first touched, the stop named for the part and the
    /// obstacle, every drive off from the next sample, the cables still within the safe
    /// stop's excursion and the body barely into the obstacle.
    pub(super) fn judge_contact(&self, o: &mut Outcome, touch: Option<&Touch>) {
        o.detected_by = "hal-sim (true body against its world) → emergency stop, launcher".into();
        let Some(t) = touch else {
            o.detail = "the true body never touched the obstacle: nothing to detect".into();
            return;
        };
        let stop = self.events.iter().find(|e| e.process == "hal-sim" && e.event == EventKind::SafeStop);
        let Some(stop) = stop else {
            o.detail = format!("touched at tick {}, but no safe stop by hal-sim was recorded", t.first_tick);
            return;
        };
        let named = format!("contact: {} with obstacle '{}'", part_name(t.part), t.obstacle);
        o.detected = stop.detail == named;
        o.detected_after(stop.tick.saturating_sub(t.first_tick), self.dt);
        o.max_excursion_m = self.a.true_excursion_from(stop.tick);
        let disabled = self.a.disabled_at(stop.tick + 1);
        o.pass = o.detected
            && stop.tick == t.first_tick
            && disabled
            && self.exit == Some(Exit::Faults)
            && o.frames_lost == 0
            && o.max_excursion_m <= MAX_SAFE_STOP_EXCURSION_M
            && t.deepest_m <= MAX_CONTACT_DEPTH_M;
        o.detail = format!(
            "named: '{}' (the truth: '{named}', first touch at tick {}, stopped at tick {}); drives off at the next \
             sample: {disabled}; deepest {:.3} mm into it",
            stop.detail,
            t.first_tick,
            stop.tick,
            t.deepest_m * 1e3
        );
    }
}
