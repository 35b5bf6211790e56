//! Where the default board goes on an arm of any size: the prototype's board stands at
//! 89 % of its reach, which a 3-joint arm cannot write on (near its reach it can barely
//! move sideways, and its limits leave no S-bend to shorten it), while a 16-joint arm
//! could write much closer. With `board.auto_place` the planner moves the board along
//! the arm's axis, and shrinks the letters if it must, until the whole writing task
//! passes the whole-trajectory check from the straight arm, with no cable asked to move
//! faster than 60 % of the solver's rate limit.

use crate::trajectory::{board_segments, check, check_cable_motion, time_scale};
use cdhrm_kinematics::{Chain, IkSolver, IkTarget};
use cdhrm_shared::config::{BoardConfig, BOARD_REACH_SHARE};
use cdhrm_shared::Config;
use nalgebra::Vector3;

/// Board distances tried, as shares of the straight reach: the prototype's first, then
/// closer to the reach (short arms), then nearer the base (long ones).
const SHARES: [f64; 16] =
    [BOARD_REACH_SHARE, 0.9, 0.91, 0.92, 0.93, 0.94, 0.95, 0.96, 0.97, 0.87, 0.85, 0.8, 0.75, 0.7, 0.65, 0.6];
/// A placed board's task may ask a cable for this share of the solver's rate limit (the
/// prototype's "ZJU" asks 28 %).
const PLACEMENT_SPEED_SHARE: f64 = 0.6;
/// Letter heights tried, as shares of the configured one.
const LETTER_SHARES: [f64; 3] = [1.0, 0.5, 0.25];

/// The board to write on: `config.board` itself unless `auto_place`; otherwise the first
/// placement whose writing task passes the check, or an error naming the reach.
pub fn place_board(config: &Config, chain: &Chain) -> Result<BoardConfig, crate::PlanError> {
    let board = &config.board;
    if !board.auto_place {
        return Ok(board.clone());
    }
    let reach = chain.straight_length();
    let start = chain.forward(&vec![0.0; chain.angle_count()]).position;
    let mut solver = IkSolver::new(chain.clone());
    // Why the last candidate the quick filter let through was refused.
    let mut last_refusal = None;
    for letter_share in LETTER_SHARES {
        for share in SHARES {
            let candidate = BoardConfig {
                distance_m: round(share * reach),
                letter_height_m: round(board.letter_height_m * letter_share),
                auto_place: false,
                ..board.clone()
            };
            // Quick filter: the text box's corners and the pen-lift plane, by cold IK.
            if !corners_reachable(&candidate, &mut solver) {
                continue;
            }
            let segments = board_segments(&candidate, start)?;
            let traj = time_scale(&segments, &config.planner, config.clock.period_s());
            // Reachable, and along a joint path the servo tracks well: no cable faster
            // than PLACEMENT_SPEED_SHARE of the solver's rate limit (near the edge of a
            // short arm's workspace the joint path races where the pen does not).
            let comfortable = PLACEMENT_SPEED_SHARE * config.hardware.cable_rate_limit_m_s();
            // And no posture restart (a warm solve that missed): its jump is a fast
            // cable transient the arm need not make on a board placed for it.
            let streamable = check(&traj, config, chain)
                .and_then(|r| {
                    if r.ik_restarts == 0 {
                        Ok(r)
                    } else {
                        Err(format!("{} posture restarts", r.ik_restarts).into())
                    }
                })
                .and_then(|r| check_cable_motion(&traj, &r.angles, chain, comfortable));
            match streamable {
                Ok(_) => return Ok(candidate),
                Err(e) => last_refusal = Some((candidate.distance_m, candidate.letter_height_m, e)),
            }
        }
    }
    let why = match last_refusal {
        Some((distance, height, e)) => format!(" (the last tried, at {distance} m with {height} m letters: {e})"),
        None => " (none had every corner of its text within reach)".into(),
    };
    Err(format!(
        "board.auto_place: no board distance within {:.0}-{:.0} % of the reach ({reach:.4} m, {} joints) and no letter height down to {:.4} m lets the arm write {:?}{why}; set [board] distance_m and letter_height_m, or use another task",
        100.0 * SHARES.iter().copied().fold(f64::INFINITY, f64::min),
        100.0 * SHARES.iter().copied().fold(0.0, f64::max),
        chain.joints(),
        board.letter_height_m * LETTER_SHARES[LETTER_SHARES.len() - 1],
        board.text
    ).into())
}

fn round(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

fn corners_reachable(board: &BoardConfig, solver: &mut IkSolver) -> bool {
    let half_width = crate::font::text_width(&board.text) * board.letter_height_m / crate::font::HEIGHT / 2.0;
    let half_height = board.letter_height_m / 2.0;
    let zero = vec![0.0; solver.chain().angle_count()];
    [board.distance_m, board.distance_m - board.pen_lift_m].iter().all(|&x| {
        [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)].iter().all(|(sy, sz)| {
            let p = Vector3::new(x, board.center_y_m + sy * half_width, board.center_z_m + sz * half_height);
            solver.solve(&IkTarget::position(p), &zero).is_ok_and(|s| s.reachable)
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdhrm_shared::ArmConfig;

    fn config(joints: usize) -> Config {
        Config::from_toml_str(&format!("[arm]\njoints = {joints}\n"), "test").unwrap()
    }

    #[test]
    fn the_prototype_keeps_its_board() {
        let c = Config::default();
        let placed = place_board(&c, &Chain::new(&c.arm)).unwrap();
        assert_eq!(placed.distance_m, 0.58);
        assert_eq!(placed.letter_height_m, 0.04);
    }

    #[test]
    fn a_short_arm_gets_a_board_it_can_write_on() {
        for text in ["-", "ZJU"] {
            let mut c = config(3);
            c.board.text = text.into();
            let chain = Chain::new(&c.arm);
            let placed = place_board(&c, &chain).unwrap();
            assert!(placed.distance_m < chain.straight_length(), "{placed:?}");
            let traj =
                time_scale(&board_segments(&placed, chain.forward(&[0.0; 6]).position).unwrap(), &c.planner, 1e-3);
            let report = check(&traj, &c, &chain).unwrap();
            assert_eq!(report.ik_restarts, 0, "{text}: {placed:?}");
            let motion = check_cable_motion(&traj, &report.angles, &chain, f64::INFINITY).unwrap();
            assert!(
                motion.peak_speed_m_s <= PLACEMENT_SPEED_SHARE * c.hardware.cable_rate_limit_m_s(),
                "{text}: {motion:?}"
            );
        }
        // One joint (2 angles) cannot follow a plane at all: refused, naming the reach.
        let one = config(1);
        let e = place_board(&one, &Chain::new(&one.arm)).unwrap_err().to_string();
        assert!(e.contains("0.1300 m, 1 joints") && e.contains("ZJU"), "{e}");
    }

    #[test]
    fn a_given_board_is_left_alone() {
        let c = Config::from_toml_str("[arm]\njoints = 3\n[board]\ndistance_m = 0.3\n", "test").unwrap();
        assert!(!c.board.auto_place);
        assert_eq!(
            place_board(&c, &Chain::new(&ArmConfig { joints: 3, holes: 9, ..ArmConfig::default() }))
                .unwrap()
                .distance_m,
            0.3
        );
    }
}
