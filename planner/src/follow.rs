//! The follow-the-leader task (`follow`): the insertion stage advances from its retracted
//! end until the tip reaches the end of `insertion.path_m`, every joint centre on the
//! tip's path (`cdhrm_kinematics::follow`). The stage moves rest to rest on a quintic at
//! `insertion.speed_m_s` at its peak; the posture at each tick is exact, so the check
//! needs no IK: it refuses a stage the path needs beyond its travel, a posture beyond a
//! joint's limits, and (as for every task) cables too fast, tensions and obstacles.

use crate::trajectory::{CheckReport, Sample, Trajectory};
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
    let dt = followed.traj.dt;
    let (mut peak_v, mut peak_a) = (0.0_f64, 0.0_f64);
    for k in 1..s.len().saturating_sub(1) {
        peak_v = peak_v.max((s[k + 1].position - s[k - 1].position).norm() / (2.0 * dt));
        peak_a = peak_a.max((s[k + 1].position - 2.0 * s[k].position + s[k - 1].position).norm() / (dt * dt));
    }
    CheckReport {
        peak_speed_m_s: peak_v,
        peak_accel_m_s2: peak_a,
        worst_ik_error_m: 0.0,
        duration_s: s.last().map_or(0.0, |x| x.t),
        angles: followed.angles.clone(),
        ik_restarts: 0,
    }
}
