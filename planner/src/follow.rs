//! The follow-the-leader task (`follow`): the insertion stage advances from its retracted
//! end until the tip reaches the end of `insertion.path_m`, every joint centre on the
//! tip's path (`cdhrm_kinematics::follow`). The stage moves rest to rest on a quintic at
//! `insertion.speed_m_s` at its peak; the posture at each tick is exact, so the check
//! needs no IK: it refuses a stage the path needs beyond its travel, a posture beyond a
//! joint's limits, and (as for every task) cables too fast, tensions and obstacles.

use crate::trajectory::{tip_motion, CheckReport, Sample, Trajectory};
use cdhrm_kinematics::follow::FollowTheLeader;
use cdhrm_kinematics::Chain;
use cdhrm_shared::Config;
use nalgebra::Vector3;

/// The trajectory and its postures (one per sample).
pub struct Followed {
    pub traj: Trajectory,
    pub angles: Vec<Vec<f64>>,
}

/// The follow-the-leader of `config`'s `[insertion]`, checked for the stage's travel
/// and the joints' limits.
pub fn follow_trajectory(config: &Config, chain: &Chain) -> Result<Followed, crate::PlanError> {
    let insertion = &config.insertion;
    if !insertion.present {
        return Err(String::from("follow: insertion.present = false, the arm has no insertion stage").into());
    }
    let ftl = FollowTheLeader::of_config(chain.clone(), config).map_err(|e| format!("follow: {e}"))?;
    let full = ftl.full_insertion_m().map_err(|e| format!("follow: {e}"))?;
    if full > insertion.travel_m {
        return Err(format!(
            "follow: the path needs {full:.4} m of insertion, beyond insertion.travel_m = {} m",
            insertion.travel_m
        )
        .into());
    }
    let dt = config.clock.period_s();
    let settle = (config.planner.settle_s / dt).round() as usize;
    // A quintic's peak speed is 1.875 times its mean.
    let moving = ((1.875 * full / insertion.speed_m_s) / dt).ceil().max(1.0) as usize;
    let stage_at = |k: usize| {
        let tau = (k.saturating_sub(settle) as f64 / moving as f64).min(1.0);
        full * tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau)
    };
    let ticks = settle + moving + settle + 1;
    let mut angles = Vec::with_capacity(ticks);
    let mut tips = Vec::with_capacity(ticks);
    for k in 0..ticks {
        let stage = stage_at(k);
        let q = ftl.posture(stage).map_err(|e| format!("follow at t = {:.3} s: {e}", k as f64 * dt))?;
        tips.push(chain.forward(&q).position + Vector3::new(stage, 0.0, 0.0));
        angles.push(q);
    }
    let samples = (0..ticks)
        .map(|k| {
            let (before, after) = (k.saturating_sub(1), (k + 1).min(ticks - 1));
            let span = (after - before).max(1) as f64 * dt;
            Sample {
                t: k as f64 * dt,
                position: tips[k],
                velocity: (tips[after] - tips[before]) / span,
                tool_down: false,
                stage_m: stage_at(k),
            }
        })
        .collect();
    let traj = Trajectory { dt, samples };
    for (k, q) in angles.iter().enumerate() {
        if let Some((m, value, lo, hi)) = chain.first_limit_violation(q) {
            return Err(format!(
                "{}: following the path bends joint {} {} to {:.2}°, beyond its limits [{:.1}°, {:.1}°]: the path bends too sharply for the links (insertion.bend_radius_m)",
                traj.point_name(k),
                m / 2 + 1,
                if m % 2 == 0 { "alpha" } else { "beta" },
                value.to_degrees(),
                lo.to_degrees(),
                hi.to_degrees()
            )
            .into());
        }
    }
    Ok(Followed { traj, angles })
}

/// The check's report of a followed trajectory (its speeds from the samples).
pub fn report(followed: &Followed) -> CheckReport {
    let s = &followed.traj.samples;
    let (peak_v, peak_a) =
        tip_motion(&followed.traj).fold((0.0_f64, 0.0_f64), |(pv, pa), (_, v, a)| (pv.max(v), pa.max(a)));
    CheckReport {
        peak_speed_m_s: peak_v,
        peak_accel_m_s2: peak_a,
        worst_ik_error_m: 0.0,
        duration_s: s.last().map_or(0.0, |x| x.t),
        angles: followed.angles.clone(),
        ik_restarts: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The arm of `joints` on a stage, the tip's path 0.3 m on, a 30° bend of `radius`
    /// sideways, 0.2 m on.
    fn config(joints: usize, radius: f64) -> Config {
        let mut c = Config::default();
        c.arm = c.arm.with_joints(joints);
        let length = c.arm.straight_length();
        c.insertion.present = true;
        c.insertion.speed_m_s = 0.05;
        c.insertion.bend_radius_m = radius;
        let turn = 30f64.to_radians();
        c.insertion.path_m = vec![[length + 0.3, 0.0, 0.0], [length + 0.3 + 0.2 * turn.cos(), 0.2 * turn.sin(), 0.0]];
        c
    }

    #[test]
    fn the_stage_inserts_until_the_tip_reaches_the_paths_end() {
        for joints in [5, 10, 16] {
            let config = config(joints, 0.4);
            let chain = Chain::new(&config.arm);
            let f = follow_trajectory(&config, &chain).unwrap();
            let (first, last) = (f.traj.samples.first().unwrap(), f.traj.samples.last().unwrap());
            assert_eq!(first.stage_m, 0.0);
            assert!((first.position - chain.forward(&vec![0.0; chain.angle_count()]).position).norm() < 1e-12);
            let end = Vector3::from(config.insertion.path_m[1]);
            assert!(
                (last.position - end).norm() < 1e-6,
                "N = {joints}: ends {} from the path's end",
                (last.position - end).norm()
            );
            // The stage never outruns its speed.
            let dt = f.traj.dt;
            let fastest = f.traj.samples.windows(2).map(|w| (w[1].stage_m - w[0].stage_m) / dt).fold(0.0, f64::max);
            assert!(fastest <= config.insertion.speed_m_s * 1.001, "N = {joints}: {fastest} m/s");
            assert!(f.angles.iter().all(|q| chain.first_limit_violation(q).is_none()));
        }
    }

    #[test]
    fn what_the_stage_or_the_joints_cannot_follow_is_refused_naming_why() {
        let chain = Chain::new(&config(5, 0.4).arm);
        let mut short = config(5, 0.4);
        short.insertion.travel_m = 0.3;
        let tight = config(5, 0.1);
        let mut none = config(5, 0.4);
        none.insertion.present = false;
        for (c, needle) in [
            (short, "beyond insertion.travel_m = 0.3 m"),
            (tight, "beyond its limits"),
            (none, "insertion.present = false"),
        ] {
            let err = follow_trajectory(&c, &chain).err().expect(needle).to_string();
            assert!(err.contains(needle), "{needle} in {err}");
        }
    }
}
